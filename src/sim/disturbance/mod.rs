//! Disturbances of an otherwise ideal run: ocean current, noisy and late position fixes over an
//! acoustic link, and dispersed initial states. All off by default; a scenario without a
//! `disturbances` object runs bit-identically to one written before they existed.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | v_c | current (water velocity over ground) | m/s | NED |
//! | ν_r = ν − [Rᵀ v_c; 0] | velocity relative to the water | m/s, rad/s | body |
//! | σ_c, T_c | std and time constant of the current's random part | m/s, s | NED, per axis |
//! | σ_p | std of a position fix, per axis | m | NED |
//! | T, L | acoustic link period and latency | s | |
//!
//! One concept per module: `current` (the water and the relative-velocity step), `link` (what
//! the vehicles know: sampled, late, noisy), `dispersion` (initial states).
//!
//! Randomness is seeded (`disturbances.seed`) and split into independent streams, one per
//! purpose and vehicle (`rng_stream`), so that turning one disturbance on never changes the
//! draws of another.
//!
//! [Fossen2011]: T. I. Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*,
//! Wiley, 2011.

pub(crate) mod current;
pub(crate) mod dispersion;
pub(crate) mod link;

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

pub use current::Current;
pub use link::Navigation;

/// The `disturbances` object of a scenario document.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbances {
    /// Seed of every random draw (a u64). Default 0.
    #[serde(default)]
    pub seed: u64,
    /// Ocean current; absent: still water.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current: Option<CurrentSpec>,
    /// Noise of the vessel's position fixes; absent: exact fixes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_fix: Option<PositionFixSpec>,
    /// The acoustic link from vessel to vehicles; absent: every step, no delay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acoustic_link: Option<AcousticLinkSpec>,
    /// Gaussian perturbation of every vehicle's initial state; absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_dispersion: Option<InitialDispersionSpec>,
}

impl Disturbances {
    /// Whether the vehicles' controllers see anything but the true state and leader.
    pub fn perturbs_navigation(&self) -> bool {
        self.position_fix.is_some() || self.acoustic_link.is_some()
    }
}

/// `disturbances.current`: a uniform, irrotational current, the same for every vehicle.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurrentSpec {
    /// Mean current (north, east, down) [m/s], NED. Default 0.
    #[serde(default)]
    pub velocity_mps: [f64; 3],
    /// A horizontal mean current by speed [m/s], ≥ 0, added to `velocity_mps`; with
    /// `direction_deg`. Absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_mps: Option<f64>,
    /// The direction that current flows toward [deg], clockwise from north (90: toward east).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction_deg: Option<f64>,
    /// Slowly varying random part; absent: constant current.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random: Option<RandomCurrentSpec>,
}

impl CurrentSpec {
    /// The mean current v̄_c [m/s], NED: `velocity_mps` plus the horizontal
    /// `speed_mps` · (cos, sin, 0)(`direction_deg`).
    pub fn mean_mps(&self) -> [f64; 3] {
        let mut v = self.velocity_mps;
        if let (Some(speed), Some(direction)) = (self.speed_mps, self.direction_deg) {
            let (s, c) = direction.to_radians().sin_cos();
            v[0] += speed * c;
            v[1] += speed * s;
        }
        v
    }
}

/// `disturbances.current.random`: a first-order Gauss–Markov process per NED axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomCurrentSpec {
    /// Stationary standard deviation σ_c per axis (north, east, down) [m/s], each ≥ 0.
    pub std_mps: [f64; 3],
    /// Correlation time T_c [s], > 0: the autocorrelation is σ_c² e^{−|τ|/T_c}.
    pub time_constant_s: f64,
}

/// `disturbances.position_fix`: Gaussian noise on every fix of a vehicle's position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionFixSpec {
    /// Standard deviation σ_p per NED axis [m], ≥ 0; i.i.d. per axis and fix.
    pub std_m: f64,
}

/// `disturbances.acoustic_link`: the vessel samples every vehicle's position fix and its
/// virtual leader every `period_s`; each sample reaches the vehicle `latency_s` later.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcousticLinkSpec {
    /// Update period T [s]: a whole multiple of `dt_s`, > 0.
    pub period_s: f64,
    /// Latency L [s]: a whole multiple of `dt_s`, ≥ 0. Default 0.
    #[serde(default)]
    pub latency_s: f64,
    /// How a vehicle estimates its position between fixes. Default `ground_velocity`.
    #[serde(default)]
    pub dead_reckoning: DeadReckoning,
    /// Where the surface vessel is; absent: no propagation delay (as if at every vehicle).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vessel: Option<VesselSpec>,
    /// Speed of sound c [m/s], > 0: a sample also takes range / c to arrive (with `vessel`).
    /// Default 1500.
    #[serde(default = "default_sound_speed", skip_serializing_if = "is_default_sound_speed")]
    pub sound_speed_mps: f64,
    /// TDMA: the vessel serves one vehicle per slot, in vehicle order, so each vehicle's
    /// update period is max(`period_s`, n · `slot_s`) and vehicle i's samples are i · `slot_s`
    /// later than vehicle 0's. A whole multiple of `dt_s`, > 0; absent: every vehicle at once.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slot_s: Option<f64>,
    /// Probability p that a sample is lost, independently per sample, in [0, 1). Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub loss_probability: f64,
}

fn default_sound_speed() -> f64 {
    1500.0
}
fn is_default_sound_speed(c: &f64) -> bool {
    *c == default_sound_speed()
}
fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// `disturbances.acoustic_link.vessel`: the surface vessel, fixed or following the formation.
/// Exactly one field.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VesselSpec {
    /// A fixed position [m], NED.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_m: Option<[f64; 3]>,
    /// `"centroid"`: at the surface (z = 0) above the centroid of the virtual leaders.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub follow: Option<VesselFollow>,
}

/// What a moving vessel follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VesselFollow {
    /// The centroid of the virtual leaders, at the surface.
    Centroid,
}

/// How a vehicle propagates its last received fix to the present.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeadReckoning {
    /// Integrates its velocity over ground (a DVL in bottom lock, and its attitude): exact
    /// between fixes, so its only error is the fix's (noise, and nothing from the latency).
    /// The default, because a REMUS 100 navigates this way between acoustic fixes.
    #[default]
    GroundVelocity,
    /// Integrates its velocity through the water (DVL in water track): drifts with the current
    /// by ∫ v_c dt since the fix was taken.
    WaterVelocity,
    /// None: the last received fix is taken as the present position (zero-order hold).
    None,
}

/// `disturbances.initial_dispersion`: std per axis of a Gaussian added to each vehicle's
/// initial state (drawn once, at the world's construction).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialDispersionSpec {
    /// Position std (x, y, z) [m], NED. Default 0.
    #[serde(default)]
    pub position_std_m: [f64; 3],
    /// Attitude std (φ, θ, ψ) [deg]. Default 0.
    #[serde(default)]
    pub attitude_std_deg: [f64; 3],
    /// Velocity std (u, v, w) [m/s], body frame, through the water. Default 0.
    #[serde(default)]
    pub velocity_std_mps: [f64; 3],
}

/// What a random stream is for; with the vehicle index it names one independent stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub(crate) enum Purpose {
    /// The current's Gauss–Markov process (one stream for the water, vehicle 0).
    Current = 0,
    /// A vehicle's initial dispersion.
    Dispersion = 1,
    /// A vehicle's position-fix noise.
    PositionFix = 2,
    /// Whether each of a vehicle's link samples is lost.
    PacketLoss = 3,
}

/// Number of purposes a vehicle's block of streams holds.
const PURPOSES: u64 = 4;

/// The random stream for `purpose` and `vehicle` under `seed`: ChaCha8 with the seed expanded
/// by `seed_from_u64` and the stream number `vehicle · 4 + purpose`, so every (purpose,
/// vehicle) pair draws from its own sequence, unaffected by any other's use.
pub(crate) fn rng_stream(seed: u64, purpose: Purpose, vehicle: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(vehicle as u64 * PURPOSES + purpose as u64);
    rng
}

/// One uniform draw in [0, 1) from the top 53 bits of a u64.
#[inline]
pub(crate) fn uniform01(rng: &mut ChaCha8Rng) -> f64 {
    use rand_chacha::rand_core::RngCore;
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// One standard normal draw.
#[inline]
pub(crate) fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// Three standard normal draws (always three, so that a zero std shifts no later draw).
#[inline]
pub(crate) fn standard_normal3(rng: &mut ChaCha8Rng) -> [f64; 3] {
    [standard_normal(rng), standard_normal(rng), standard_normal(rng)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_independent() {
        let a: Vec<f64> =
            (0..4).map(|_| standard_normal(&mut rng_stream(7, Purpose::Current, 0))).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]), "same seed and stream: same draw");
        let mut draws = Vec::new();
        for seed in [7, 8] {
            for purpose in
                [Purpose::Current, Purpose::Dispersion, Purpose::PositionFix, Purpose::PacketLoss]
            {
                for vehicle in [0, 1, 100] {
                    draws.push(standard_normal(&mut rng_stream(seed, purpose, vehicle)));
                }
            }
        }
        let n = draws.len();
        draws.sort_by(f64::total_cmp);
        draws.dedup();
        assert_eq!(draws.len(), n, "every (seed, purpose, vehicle) starts a different sequence");
    }

    #[test]
    fn an_empty_object_is_all_off() {
        let d: Disturbances = serde_json::from_str("{}").unwrap();
        assert_eq!(d, Disturbances::default());
        assert!(!d.perturbs_navigation());
    }
}
