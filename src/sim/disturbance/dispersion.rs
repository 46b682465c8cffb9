//! Initial dispersion: each vehicle's initial position, attitude and (water-relative) velocity
//! perturbed by independent Gaussians, drawn once from the vehicle's own stream.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | σ_p, σ_Θ, σ_v | std of position, attitude, velocity, per axis | m, rad, m/s | NED, –, body |
//!
//! η₀ ← η₀ + (σ_p ∘ n₁, σ_Θ ∘ n₂), ν₀ ← ν₀ + (σ_v ∘ n₃, 0), n_k ~ N(0, I₃), the nine draws in
//! this order whatever the stds (a zero std changes nothing, and no other draw).

use super::{InitialDispersionSpec, Purpose, rng_stream, standard_normal3};
use crate::sim::model::VehicleState;

/// Perturbs vehicle `vehicle`'s initial `state` as `spec` says, from `seed`.
pub(crate) fn disperse(
    state: &mut VehicleState,
    spec: &InitialDispersionSpec,
    seed: u64,
    vehicle: usize,
) {
    let mut rng = rng_stream(seed, Purpose::Dispersion, vehicle);
    let n_position = standard_normal3(&mut rng);
    let n_attitude = standard_normal3(&mut rng);
    let n_velocity = standard_normal3(&mut rng);
    for k in 0..3 {
        state.eta[k] += spec.position_std_m[k] * n_position[k];
        state.eta[3 + k] += spec.attitude_std_deg[k].to_radians() * n_attitude[k];
        state.nu[k] += spec.velocity_std_mps[k] * n_velocity[k];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Over many vehicles, the perturbations have the stated std: the sample variance of N
    /// Gaussians has relative std √(2/N) (0.9 % at N = 25 000); the bound is 5 of those.
    #[test]
    fn perturbations_have_the_stated_std() {
        let spec = InitialDispersionSpec {
            position_std_m: [1.0, 2.0, 0.5],
            attitude_std_deg: [0.0, 1.0, 5.0],
            velocity_std_mps: [0.1, 0.0, 0.0],
        };
        let n = 25_000;
        let mut sum_sq = [0.0f64; 9];
        for vehicle in 0..n {
            let mut s = VehicleState::default();
            disperse(&mut s, &spec, 11, vehicle);
            let components = s.eta.iter().chain(s.nu.iter().take(3));
            for (acc, x) in sum_sq.iter_mut().zip(components) {
                *acc += x * x;
            }
        }
        let expected = [
            spec.position_std_m.to_vec(),
            spec.attitude_std_deg.map(f64::to_radians).to_vec(),
            spec.velocity_std_mps.to_vec(),
        ]
        .concat();
        let tolerance = 5.0 * (2.0 / n as f64).sqrt();
        for (k, (&ss, &sigma)) in sum_sq.iter().zip(&expected).enumerate() {
            let var = ss / n as f64;
            if sigma == 0.0 {
                assert_eq!(var, 0.0, "component {k}: a zero std perturbs nothing");
            } else {
                let ratio = var / (sigma * sigma);
                assert!((ratio - 1.0).abs() < tolerance, "component {k}: var/σ² = {ratio}");
            }
        }
    }
}
