//! Classical fourth-order Runge–Kutta with the actuator commands held over the step.

use super::dynamics::{Actuators, EulerTrig, VehicleModel, VehicleState};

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
    rk4_step_carrying(model, state, &EulerTrig::of(&state.eta), act, dt_s).0
}

/// [`rk4_step`] given the trig of `state`'s attitude, returning the trig of the new state's
/// as well: a caller that steps the same vehicle again saves the three `sin_cos` calls that
/// would otherwise start every step (~13 % of it). The new trig comes from the angle-sum
/// formulas of `EulerTrig::shifted`, so it equals a fresh `EulerTrig::of` to a few units in
/// the last place; a caller that carries it for many steps refreshes it now and then (see
/// `World::step`) so that those roundings cannot accumulate.
///
/// On an x86-64 CPU with AVX2 the step runs as a copy compiled for it (VEX three-operand
/// instructions: fewer register moves, ~20 % fewer instructions). Rust never fuses a multiply
/// and an add, and vectorising never reorders float sums, so both copies give the same bits.
#[inline(always)]
pub fn rk4_step_carrying(
    model: &VehicleModel,
    state: &VehicleState,
    t1: &EulerTrig,
    act: &Actuators,
    dt_s: f64,
) -> (VehicleState, EulerTrig) {
    let step = Step { model, state, t1, act, dt_s };
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, just checked.
        return unsafe { rk4_step_avx2(step) };
    }
    rk4_step_portable(step)
}

/// The arguments of [`rk4_step_carrying`], for the copies of its code.
#[derive(Clone, Copy)]
struct Step<'a> {
    model: &'a VehicleModel,
    state: &'a VehicleState,
    /// Trig of `state`'s attitude.
    t1: &'a EulerTrig,
    act: &'a Actuators,
    dt_s: f64,
}

/// [`rk4_step_carrying`] for any CPU of the target (out of line: the caller stays small).
#[inline(never)]
fn rk4_step_portable(step: Step) -> (VehicleState, EulerTrig) {
    rk4_step_dispatch(step)
}

/// [`rk4_step_carrying`] compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline(never)]
fn rk4_step_avx2(step: Step) -> (VehicleState, EulerTrig) {
    rk4_step_dispatch(step)
}

/// One branch per step picks the right-hand side, rather than one per evaluation.
#[inline(always)]
fn rk4_step_dispatch(step: Step) -> (VehicleState, EulerTrig) {
    if step.model.off_axis() { rk4_step_in::<true>(step) } else { rk4_step_in::<false>(step) }
}

/// [`rk4_step_carrying`] with the right-hand side's off-axis terms kept (`OFF_AXIS`) or
/// left out (`VehicleModel::state_dot_trig`).
#[inline(always)]
fn rk4_step_in<const OFF_AXIS: bool>(step: Step) -> (VehicleState, EulerTrig) {
    let Step { model, state, t1, act, dt_s } = step;
    let h = dt_s;
    let k1 = model.state_dot_trig::<OFF_AXIS>(state, t1, act);
    let s2 = axpy(state, 0.5 * h, &k1);
    let t2 = t1.shifted(&s2.eta, angle_step(0.5 * h, &k1));
    let k2 = model.state_dot_trig::<OFF_AXIS>(&s2, &t2, act);
    let s3 = axpy(state, 0.5 * h, &k2);
    let t3 = t1.shifted(&s3.eta, angle_step(0.5 * h, &k2));
    let k3 = model.state_dot_trig::<OFF_AXIS>(&s3, &t3, act);
    let s4 = axpy(state, h, &k3);
    let t4 = t1.shifted(&s4.eta, angle_step(h, &k3));
    let k4 = model.state_dot_trig::<OFF_AXIS>(&s4, &t4, act);
    let out = combine(state, h, &k1, &k2, &k3, &k4);
    let d = [out.eta[3] - state.eta[3], out.eta[4] - state.eta[4], out.eta[5] - state.eta[5]];
    let t_out = t1.shifted(&out.eta, d);
    (out, t_out)
}

/// The change of (φ, θ, ψ) over `a` seconds at the rates of `k`.
#[inline(always)]
fn angle_step(a: f64, k: &VehicleState) -> [f64; 3] {
    [a * k.eta[3], a * k.eta[4], a * k.eta[5]]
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
    combine(state, h, &k1, &k2, &k3, &k4)
}

/// x + h/6 (k1 + 2 k2 + 2 k3 + k4), then the flush of [`FLUSH_TO_ZERO_BELOW`].
#[inline(always)]
fn combine(
    state: &VehicleState,
    h: f64,
    k1: &VehicleState,
    k2: &VehicleState,
    k3: &VehicleState,
    k4: &VehicleState,
) -> VehicleState {
    let sixth = h / 6.0;
    let mut out = VehicleState {
        eta: state.eta + (k1.eta + (k2.eta + k3.eta) * 2.0 + k4.eta) * sixth,
        nu: state.nu + (k1.nu + (k2.nu + k3.nu) * 2.0 + k4.nu) * sixth,
    };
    for i in 0..6 {
        out.eta[i] = flush(out.eta[i]);
        out.nu[i] = flush(out.nu[i]);
    }
    out
}

#[inline(always)]
fn flush(x: f64) -> f64 {
    if x.abs() < FLUSH_TO_ZERO_BELOW { 0.0 } else { x }
}

#[inline(always)]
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
            let err = (out.eta[0] - (-h).exp()).abs();
            let expected = h.powi(5) / 120.0;
            assert!((err / expected - 1.0).abs() < 0.1, "h={h}: err {err:e} vs {expected:e}");
        }
    }

    /// The carried trig matches a fresh one to rounding, over a step and over many.
    #[test]
    fn carried_trig_matches_fresh_trig() {
        use crate::sim::model::{VehicleParams, VehicleState};
        let model = VehicleModel::new(VehicleParams::remus100()).unwrap();
        let act = Actuators { thrust_n: 9.0, stern_rad: 0.1, rudder_rad: -0.17 };
        let mut s = VehicleState {
            eta: Vector6::new(0.0, 0.0, 0.0, 0.2, -0.3, 3.0),
            nu: Vector6::new(1.5, 0.1, 0.05, 0.3, -0.2, 0.4),
        };
        let mut t = EulerTrig::of(&s.eta);
        let mut fresh = s;
        let (mut worst, mut state_gap) = (0.0f64, 0.0f64);
        for k in 0..64 {
            let (next, t_next) = rk4_step_carrying(&model, &s, &t, &act, 0.01);
            fresh = rk4_step(&model, &fresh, &act, 0.01);
            if k == 0 {
                assert_eq!(next, fresh, "with the same trig, the same step as rk4_step");
            }
            worst = worst.max(t_next.max_difference(&EulerTrig::of(&next.eta)));
            state_gap =
                state_gap.max((next.eta - fresh.eta).amax()).max((next.nu - fresh.nu).amax());
            (s, t) = (next, t_next);
        }
        assert!(state_gap < 1e-13, "carried and fresh trig runs differ by {state_gap:e}");
        assert!(worst < 1e-14, "carried trig off by {worst:e} after 64 steps");
    }

    /// The AVX2 copy of the step and the portable one give the same bits, for a vehicle with
    /// and without the off-axis terms, over many steps.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_and_portable_steps_agree_bit_for_bit() {
        use crate::sim::model::VehicleParams;
        use crate::sim::model::dynamics::tests::busy_states;
        if !std::is_x86_feature_detected!("avx2") {
            return; // No AVX2 copy can run on this CPU: nothing to compare.
        }
        let mut off = VehicleParams::remus100();
        (off.y_g_m, off.x_b_m, off.buoyancy_n) = (0.002, -0.01, 305.0);
        let models = [VehicleParams::remus100(), off].map(|p| VehicleModel::new(p).unwrap());
        assert!(!models[0].off_axis() && models[1].off_axis());
        let act = Actuators { thrust_n: 9.0, stern_rad: 0.1, rudder_rad: -0.17 };
        let bits = |s: &VehicleState| -> Vec<u64> {
            s.eta.iter().chain(&s.nu).map(|x| x.to_bits()).collect()
        };
        for model in &models {
            for start in busy_states() {
                let (mut a, mut b) = (start, start);
                let (mut ta, mut tb) = (EulerTrig::of(&a.eta), EulerTrig::of(&b.eta));
                for _ in 0..200 {
                    let on_a = Step { model, state: &a, t1: &ta, act: &act, dt_s: 0.01 };
                    let on_b = Step { state: &b, t1: &tb, ..on_a };
                    let next_a = rk4_step_portable(on_a);
                    // SAFETY: AVX2 is present, checked above.
                    (b, tb) = unsafe { rk4_step_avx2(on_b) };
                    (a, ta) = next_a;
                }
                assert_eq!(bits(&a), bits(&b));
                assert_eq!(ta.max_difference(&tb), 0.0);
            }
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
