//! The plant a controller acts on, and the quantities of it the formation controller uses:
//! the drift f (ν̇ with the fins at zero) and the input gains b_u, b_q, b_r of [Li2020, Eq. (2)].
//!
//! - `six_dof`: the full REMUS 100 of `dynamics` (the paper's simulation plant). Fin lift also
//!   enters v̇ and ẇ, and b_q, b_r vary as u².
//! - `design_model`: the paper's 5-DOF design model (1)–(2) built from the same hydrodynamics:
//!   φ = p = 0, f = the 6-DOF drift with the fins at zero, and the inputs entering only u̇, q̇,
//!   ṙ through constant gains (b_q, b_r evaluated at 3 m/s). Theorem 1 holds exactly on it.

use super::dynamics::{Actuators, EulerTrig, VehicleModel, VehicleState, eta_dot};
use super::integrator::{rk4_step, rk4_step_carrying, rk4_step_with};
use nalgebra::Vector6;
use serde::{Deserialize, Serialize};

/// `plant` in a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantKind {
    /// The 6-DOF model (default).
    #[default]
    SixDof,
    /// The paper's 5-DOF design model: for checking the theorem.
    DesignModel,
}

/// Speed at which the design model's constant fin gains are evaluated [m/s].
pub const DESIGN_MODEL_FIN_SPEED_MPS: f64 = 3.0;

/// A vehicle model in the role of a plant.
#[derive(Debug, Clone)]
pub struct Plant {
    /// The hydrodynamic model.
    pub model: VehicleModel,
    /// Which plant.
    pub kind: PlantKind,
    /// ν̇ per newton of thrust, M⁻¹ (1, 0, 0, K_prop/X_prop, 0, 0): thrust enters linearly.
    thrust_column: Vector6<f64>,
    /// Design model's constant (b_q, b_r) [rad/s² per rad].
    design_fin_gains: (f64, f64),
}

impl Plant {
    /// Wraps `model` as a plant of `kind`.
    pub fn new(model: VehicleModel, kind: PlantKind) -> Self {
        let k = model.params.prop_torque_per_thrust_m;
        let thrust_column = model.mass_matrix_inv * Vector6::new(1.0, 0.0, 0.0, k, 0.0, 0.0);
        let design_fin_gains = six_dof_fin_gains(&model, DESIGN_MODEL_FIN_SPEED_MPS);
        Self { model, kind, thrust_column, design_fin_gains }
    }

    /// b_u: u̇ per newton of thrust [1/kg] (M⁻¹ₓₓ; within 0.2 % of 1/(m − X_u̇) for REMUS).
    pub fn b_u(&self) -> f64 {
        self.thrust_column[0]
    }

    /// (b_q, b_r): q̇ per radian of stern plane and ṙ per radian of rudder at surge speed
    /// `u_mps` [rad/s² per rad]. On the 6-DOF plant b_q(u) = u² ([M⁻¹]_qw Z_uuδs + [M⁻¹]_qq M_uuδs)
    /// (≈ −0.71 u² for REMUS), b_r likewise.
    pub fn fin_gains(&self, u_mps: f64) -> (f64, f64) {
        match self.kind {
            PlantKind::SixDof => six_dof_fin_gains(&self.model, u_mps),
            PlantKind::DesignModel => self.design_fin_gains,
        }
    }

    /// The drift ν̇ with the fins at zero and the given thrust [SI]: f + thrust_column · X_prop.
    pub fn drift(&self, state: &VehicleState, thrust_n: f64) -> Vector6<f64> {
        self.drift_without_thrust(state) + self.thrust_column() * thrust_n
    }

    /// The drift f with the fins and the thrust at zero.
    pub fn drift_without_thrust(&self, state: &VehicleState) -> Vector6<f64> {
        self.drift_without_thrust_trig(state, &EulerTrig::of(&state.eta))
    }

    /// [`Self::drift_without_thrust`] with the attitude's trig given.
    pub fn drift_without_thrust_trig(
        &self,
        state: &VehicleState,
        trig: &EulerTrig,
    ) -> Vector6<f64> {
        let f = self.model.forces_without_fins_trig(state, trig, 0.0);
        let mut d = self.model.apply_mass_inverse(&f);
        if self.kind == PlantKind::DesignModel {
            d[3] = 0.0;
        }
        d
    }

    /// ν̇ per newton of thrust: M⁻¹ (1, 0, 0, K_prop/X_prop, 0, 0) on the 6-DOF plant;
    /// (b_u, 0, 0, 0, 0, 0) on the design model (Eq. 2: thrust enters u̇ only).
    pub fn thrust_column(&self) -> Vector6<f64> {
        match self.kind {
            PlantKind::SixDof => self.thrust_column,
            PlantKind::DesignModel => Vector6::new(self.b_u(), 0.0, 0.0, 0.0, 0.0, 0.0),
        }
    }

    /// ν̇ per radian of stern plane and per radian of rudder (the fin input columns).
    pub fn fin_columns(&self, u_mps: f64) -> (Vector6<f64>, Vector6<f64>) {
        match self.kind {
            PlantKind::SixDof => {
                let m = &self.model;
                (
                    m.apply_mass_inverse(&m.fin_forces(u_mps, 1.0, 0.0)),
                    m.apply_mass_inverse(&m.fin_forces(u_mps, 0.0, 1.0)),
                )
            }
            PlantKind::DesignModel => {
                let (bq, br) = self.design_fin_gains;
                (
                    Vector6::new(0.0, 0.0, 0.0, 0.0, bq, 0.0),
                    Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, br),
                )
            }
        }
    }

    /// The time derivative of the state under `act`.
    pub fn state_dot(&self, state: &VehicleState, act: &Actuators) -> VehicleState {
        match self.kind {
            PlantKind::SixDof => self.model.state_dot(state, act),
            PlantKind::DesignModel => {
                let (cs, cr) = self.fin_columns(state.nu[0]);
                let nu_dot =
                    self.drift(state, act.thrust_n) + cs * act.stern_rad + cr * act.rudder_rad;
                // Eq. (1): φ ≡ 0, p ≡ 0, θ̇ = q, ψ̇ = r / cos θ.
                let mut eta_d = eta_dot(&state.eta, &state.nu);
                eta_d[3] = 0.0;
                VehicleState { eta: eta_d, nu: nu_dot }
            }
        }
    }

    /// [`Self::step`] given the trig of `state`'s attitude; returns the new state's trig too
    /// (see `integrator::rk4_step_carrying`).
    #[inline(always)]
    pub fn step_carrying(
        &self,
        state: &VehicleState,
        trig: &EulerTrig,
        act: &Actuators,
        dt_s: f64,
    ) -> (VehicleState, EulerTrig) {
        match self.kind {
            PlantKind::SixDof => rk4_step_carrying(&self.model, state, trig, act, dt_s),
            PlantKind::DesignModel => {
                let next = rk4_step_with(state, dt_s, |s| self.state_dot(s, act));
                (next, EulerTrig::of(&next.eta))
            }
        }
    }

    /// One RK4 step of `dt_s` with `act` held.
    #[inline]
    pub fn step(&self, state: &VehicleState, act: &Actuators, dt_s: f64) -> VehicleState {
        match self.kind {
            PlantKind::SixDof => rk4_step(&self.model, state, act, dt_s),
            PlantKind::DesignModel => rk4_step_with(state, dt_s, |s| self.state_dot(s, act)),
        }
    }
}

fn six_dof_fin_gains(model: &VehicleModel, u_mps: f64) -> (f64, f64) {
    let s = model.apply_mass_inverse(&model.fin_forces(u_mps, 1.0, 0.0));
    let r = model.apply_mass_inverse(&model.fin_forces(u_mps, 0.0, 1.0));
    (s[4], r[5])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::model::VehicleParams;

    #[test]
    fn remus_fin_gains_are_about_minus_0_71_u_squared() {
        let p =
            Plant::new(VehicleModel::new(VehicleParams::remus100()).unwrap(), PlantKind::SixDof);
        let (bq, br) = p.fin_gains(3.0);
        assert!((bq / 9.0 + 0.71).abs() < 0.01, "b_q(3)/9 = {}", bq / 9.0);
        assert!((br / 9.0 + 0.71).abs() < 0.02, "b_r(3)/9 = {}", br / 9.0);
        assert!((p.b_u() * (30.479 + 0.93) - 1.0).abs() < 0.002);
    }

    #[test]
    fn drift_plus_inputs_is_the_model() {
        let p =
            Plant::new(VehicleModel::new(VehicleParams::remus100()).unwrap(), PlantKind::SixDof);
        let s = VehicleState {
            eta: Vector6::new(0.0, 0.0, 0.0, 0.1, -0.2, 1.0),
            nu: Vector6::new(2.0, 0.1, -0.05, 0.02, 0.03, -0.04),
        };
        let act = Actuators { thrust_n: 7.0, stern_rad: 0.1, rudder_rad: -0.2 };
        let (cs, cr) = p.fin_columns(s.nu[0]);
        let composed = p.drift(&s, 7.0) + cs * 0.1 + cr * -0.2;
        assert!((composed - p.state_dot(&s, &act).nu).amax() < 1e-12);
    }
}
