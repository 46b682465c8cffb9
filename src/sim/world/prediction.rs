//! Leader prediction (`control.leader_prediction`): a vehicle behind an acoustic link holds a
//! virtual-leader sample taken at t_s and received at t_s + L; at time t the sample is
//! τ = t − t_s old (L ≤ τ < L + T). Used as received, the formation trails its leader by the
//! distance it covered in τ (README, "What latency costs"). The sample carries its own rates,
//! and the vessel sends the structure's motion plan too, so the vehicle can bring it to t:
//!
//! - `extrapolate`: P̂_d(t) = P_d + Ṗ_d τ + ½ P̈_d τ², Ṗ̂_d = Ṗ_d + P̈_d τ, P̈̂_d = P̈_d, and the
//!   spherical (u, θ, ψ) and (θ̇, ψ̇) of that velocity and acceleration. Exact for a leader of
//!   constant acceleration; on a helix of yaw rate ω its error grows like u ω² τ³ / 6.
//! - `motion_plan`: P̂_d(t) = P_d(t_s) + (P_plan(t) − P_plan(t_s)), the rest of the plan's
//!   motion at t: exact whenever the plan the vehicle knows is the one being flown (and the
//!   sample's offset from it is kept).

use super::structure::{VirtualStructure, spherical};
use crate::sim::control::formation::{LeaderMotion, LeaderPrediction, wrap_angle};

/// Vehicle `i`'s leader sample `sample`, taken at `taken_s`, brought to `t_s` by `mode`.
pub(super) fn predict(
    mode: LeaderPrediction,
    structure: &VirtualStructure,
    i: usize,
    sample: &LeaderMotion,
    taken_s: f64,
    t_s: f64,
) -> LeaderMotion {
    let tau = t_s - taken_s;
    if tau == 0.0 {
        return *sample;
    }
    match mode {
        LeaderPrediction::None => *sample,
        LeaderPrediction::MotionPlan => {
            let then = structure.leader(i, taken_s);
            let now = structure.leader(i, t_s);
            LeaderMotion { position: sample.position + (now.position - then.position), ..now }
        }
        LeaderPrediction::Extrapolate => {
            let a = sample.acceleration;
            let velocity = sample.velocity + a * tau;
            let position = sample.position + sample.velocity * tau + a * (0.5 * tau * tau);
            let (u, theta, psi_raw, theta_dot, psi_dot) = spherical(&velocity, &a);
            let psi = sample.psi + wrap_angle(psi_raw - sample.psi);
            LeaderMotion { position, velocity, acceleration: a, u, theta, psi, theta_dot, psi_dot }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::preset;

    /// On the paper's structure (a straight leg, then a climbing helix): `motion_plan` gives
    /// the exact leader for any age; `extrapolate` is exact on the straight leg and within
    /// u ω² τ³ / 6 (+ rounding) on the helix; `none` is the sample.
    #[test]
    fn predictions_against_the_exact_leader() {
        let s = preset("paper-no-obstacles").unwrap();
        let structure = VirtualStructure::new(s.structure.as_ref().unwrap());
        for (taken, tau) in [(50.0, 1.0), (200.0, 0.5), (200.0, 2.0)] {
            let sample = structure.leader(1, taken);
            let truth = structure.leader(1, taken + tau);
            let plan =
                predict(LeaderPrediction::MotionPlan, &structure, 1, &sample, taken, taken + tau);
            assert!((plan.position - truth.position).amax() < 1e-9);
            assert!((plan.velocity - truth.velocity).amax() < 1e-12);
            let ex =
                predict(LeaderPrediction::Extrapolate, &structure, 1, &sample, taken, taken + tau);
            let omega = sample.psi_dot.abs().max(sample.theta_dot.abs());
            let bound = sample.u * omega * omega * tau.powi(3) / 6.0 * 1.01 + 1e-9;
            let err = (ex.position - truth.position).norm();
            assert!(err <= bound, "t_s={taken} τ={tau}: {err} m beyond {bound} m");
            // Its speed: |Ṗ_d + P̈_d τ| = u √(1 + (ω τ)²) when P̈_d ⊥ Ṗ_d.
            let speed_bound = sample.u * ((1.0 + (omega * tau).powi(2)).sqrt() - 1.0) + 1e-9;
            assert!((ex.u - truth.u).abs() <= speed_bound, "t_s={taken} τ={tau}: speed");
            let none = predict(LeaderPrediction::None, &structure, 1, &sample, taken, taken + tau);
            assert_eq!(none, sample);
            // The leader moved u τ: the hold is that far off.
            assert!(((none.position - truth.position).norm() - sample.u * tau).abs() < 0.05);
        }
    }
}
