//! Classical fourth-order Runge–Kutta with the actuator commands held over the step.

use super::dynamics::{Actuators, VehicleModel, VehicleState};

/// States smaller than this in magnitude are set to zero after each step [SI units].
///
/// Exponentially decaying states would otherwise reach subnormal floats, where arithmetic is
/// 35–60× slower. 1e-100 m/s (or rad) is physically nothing, and cubes of it stay normal.
pub const FLUSH_TO_ZERO_BELOW: f64 = 1e-100;

/// Advances `state` by `dt_s` seconds under constant `act` (classical RK4).
#[inline]
pub fn rk4_step(
    model: &VehicleModel,
    state: &VehicleState,
    act: &Actuators,
    dt_s: f64,
) -> VehicleState {
    rk4_step_with(state, dt_s, |s| model.state_dot(s, act))
}

/// Classical RK4 on any right-hand side `f(state) -> state_dot`, with the flush of
/// [`FLUSH_TO_ZERO_BELOW`] applied to the result.
#[inline]
pub fn rk4_step_with(
    state: &VehicleState,
    dt_s: f64,
    f: impl Fn(&VehicleState) -> VehicleState,
) -> VehicleState {
    let h = dt_s;
    let k1 = f(state);
    let k2 = f(&axpy(state, 0.5 * h, &k1));
    let k3 = f(&axpy(state, 0.5 * h, &k2));
    let k4 = f(&axpy(state, h, &k3));
    let sixth = h / 6.0;
    let mut out = VehicleState {
        eta: state.eta + (k1.eta + (k2.eta + k3.eta) * 2.0 + k4.eta) * sixth,
        nu: state.nu + (k1.nu + (k2.nu + k3.nu) * 2.0 + k4.nu) * sixth,
    };
    for x in out.eta.iter_mut().chain(out.nu.iter_mut()) {
        if x.abs() < FLUSH_TO_ZERO_BELOW {
            *x = 0.0;
        }
    }
    out
}

#[inline]
fn axpy(x: &VehicleState, a: f64, d: &VehicleState) -> VehicleState {
    VehicleState { eta: x.eta + d.eta * a, nu: x.nu + d.nu * a }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector6;

    /// RK4 is fourth order: on ẋ = −x the one-step error is ≈ h⁵/120.
    #[test]
    fn rk4_has_fourth_order_local_error() {
        let s = VehicleState { eta: Vector6::repeat(1.0), nu: Vector6::repeat(1.0) };
        for h in [0.1, 0.05] {
            let out = rk4_step_with(&s, h, |x| VehicleState { eta: -x.eta, nu: -x.nu });
            let err = (out.eta[0] - (-h as f64).exp()).abs();
            let expected = h.powi(5) / 120.0;
            assert!((err / expected - 1.0).abs() < 0.1, "h={h}: err {err:e} vs {expected:e}");
        }
    }

    #[test]
    fn tiny_states_are_flushed_not_left_subnormal() {
        let s = VehicleState { eta: Vector6::repeat(1e-120), nu: Vector6::repeat(1.0) };
        let out = rk4_step_with(&s, 0.01, |_| VehicleState::default());
        assert_eq!(out.eta, Vector6::zeros());
        assert_eq!(out.nu, Vector6::repeat(1.0));
    }
}
