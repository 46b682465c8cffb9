//! A vehicle's estimate of the ocean current, for `control.velocity_source: "estimated"`: what
//! a vehicle without water track can still know, from its bottom-lock velocity and its own
//! model.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | v, ω | velocity over ground (DVL bottom lock) and body rates, measured | m/s, rad/s | body |
//! | v̂_r | the model's prediction of the velocity through the water | m/s | body |
//! | v̂_c | the current estimate | m/s | NED |
//! | T_o | the observer's time constant (`OBSERVER_TIME_CONSTANT_S`) | s | |
//!
//! Each step h (a model-aided estimate, in the manner of model-aided inertial navigation):
//!
//! 1. v̂_r ← v̂_r + h · [M⁻¹(F(ν̂_r, η) + B(û_r) δ)]_lin, with ν̂_r = (v̂_r, ω) and δ the
//!    command held over the step: the vehicle's own equations of motion through the water,
//!    driven by its measured rates (the current is irrotational: ω_r = ω). The linear part is
//!    damped (surge ≈ 6 s, sway and heave ≈ 1–2 s for a REMUS 100 at 1.5 m/s), so an error in
//!    v̂_r dies out at the vehicle's own rate.
//! 2. v̂_c ← v̂_c + (h / T_o) (R (v − v̂_r) − v̂_c): a first-order low-pass of what the ground and
//!    the water velocities disagree by.
//!
//! The law is then fed ν̂_r = (v − Rᵀ v̂_c, ω). It starts from v̂_r = v and v̂_c = 0 (still
//! water assumed at launch); a steady current is learned within a few T_o + 6 s.
//! The model the observer runs is the plant's own (Shoal's model is exact): its only error is
//! the transient and the Euler step's O(h). A real vehicle's model mismatch would bias v̂_c by
//! the error of its predicted speed through the water.

use crate::sim::model::{Actuators, EulerTrig, Plant, VehicleState};
use nalgebra::{Vector3, Vector6};

/// T_o [s]: long against the 1–6 s of the velocity transient, short against the 120 s legs.
pub(crate) const OBSERVER_TIME_CONSTANT_S: f64 = 10.0;

/// One vehicle's observer.
#[derive(Debug, Clone, Default)]
pub(super) struct CurrentObserver {
    /// v̂_r [m/s], body.
    v_r_mps: Vector3<f64>,
    /// v̂_c [m/s], NED.
    v_c_mps: Vector3<f64>,
    /// The measured state at the previous update (η, and ω in ν).
    previous: Option<VehicleState>,
}

impl CurrentObserver {
    /// Advances to the present, `state` measured (η, ν over ground) with its attitude's trig,
    /// `held` the command in force since the previous update, `dt_s` apart; returns ν̂_r.
    pub(super) fn update(
        &mut self,
        plant: &Plant,
        state: &VehicleState,
        trig: &EulerTrig,
        held: &Actuators,
        dt_s: f64,
    ) -> Vector6<f64> {
        let v = Vector3::new(state.nu[0], state.nu[1], state.nu[2]);
        let r_nb = trig.rotation();
        match self.previous {
            None => self.v_r_mps = v,
            Some(prev) => {
                let mut nu_r = prev.nu;
                nu_r.fixed_rows_mut::<3>(0).copy_from(&self.v_r_mps);
                let nu_dot = plant.state_dot(&VehicleState { eta: prev.eta, nu: nu_r }, held).nu;
                self.v_r_mps += nu_dot.fixed_rows::<3>(0) * dt_s;
                let disagreement = r_nb * (v - self.v_r_mps) - self.v_c_mps;
                self.v_c_mps += disagreement * (dt_s / OBSERVER_TIME_CONSTANT_S);
            }
        }
        self.previous = Some(*state);
        let v_r = v - r_nb.transpose() * self.v_c_mps;
        Vector6::new(v_r.x, v_r.y, v_r.z, state.nu[3], state.nu[4], state.nu[5])
    }

    /// v̂_c [m/s], NED.
    pub(super) fn current_mps(&self) -> Vector3<f64> {
        self.v_c_mps
    }
}
