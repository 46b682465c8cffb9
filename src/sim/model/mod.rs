//! Vehicle dynamics: parameters, the 6-DOF model and its integrator.
//!
//! Reference: T. Prestero, *Verification of a Six-Degree of Freedom Simulation Model for the
//! REMUS Autonomous Underwater Vehicle*, MSc thesis, MIT/WHOI Joint Program, 2001.

mod dynamics;
mod integrator;
mod params;
mod plant;

pub use dynamics::{
    Actuators, EulerTrig, ModelError, VehicleModel, VehicleState, eta_dot, rotation_zyx,
};
pub use integrator::{FLUSH_TO_ZERO_BELOW, rk4_step, rk4_step_carrying, rk4_step_with};
pub use params::{ParamError, VEHICLE_PRESETS, VehicleParams};
pub use plant::{DESIGN_MODEL_FIN_SPEED_MPS, Plant, PlantKind};
