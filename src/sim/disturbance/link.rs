//! What the vehicles know: position fixes and virtual-leader data from the surface vessel,
//! sampled every T seconds and received L seconds later, the fixes with Gaussian noise.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | t_s | when a sample was taken (a multiple of T) | s | |
//! | p̃ = p(t_s) + σ_p n | the fix in the sample, n ~ N(0, I₃) | m | NED |
//! | P_d(t_s) | the virtual leader in the sample (with its rates) | m, m/s | NED |
//! | p̂ | the vehicle's position estimate | m | NED |
//!
//! At t = k·T the vessel measures every vehicle's position (USBL-like) and reads the virtual
//! structure; the sample reaches the vehicle at t_s + L. A vehicle's controller acts on the
//! newest sample it has received, held until the next (zero-order hold): the leader as sent
//! (position, velocity, acceleration, attitude, all as of t_s), and its position estimate
//!
//! - `ground_velocity` (default): p̂ = p̃ + (p(t) − p(t_s)), dead reckoning from a DVL in
//!   bottom lock and the vehicle's attitude, exact between fixes (noise-free onboard sensors);
//! - `water_velocity`: p̂ = p̃ + (p(t) − p(t_s)) − (D(t) − D(t_s)), dead reckoning through the
//!   water, which misses the current's drift D since the fix;
//! - `none`: p̂ = p̃.
//!
//! The sample taken at t = 0 is known from the start (loaded before launch). Obstacle sensing
//! (the sonar) is onboard and undelayed; it measures obstacles relative to the vehicle, so the
//! controller places them at p̂ + (point − p).
//!
//! Storage: per vehicle, a ring of the samples in flight, sized once (⌊L/T⌋ + 1); no
//! allocation per step.

use super::{DeadReckoning, Disturbances, Purpose, rng_stream, standard_normal3};
use crate::sim::control::formation::LeaderMotion;
use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;

/// A vehicle's navigation at the last control update: what its controller used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Navigation {
    /// Position estimate p̂ [m], NED.
    pub position_m: Vector3<f64>,
    /// The virtual leader's position as last received, P_d(t_s) [m], NED.
    pub leader_m: Vector3<f64>,
    /// Its velocity Ṗ_d(t_s) [m/s], NED.
    pub leader_velocity_mps: Vector3<f64>,
    /// Its flight-path angles (θ_ld, ψ_ld)(t_s) [rad].
    pub leader_angles_rad: (f64, f64),
    /// When the sample in use was taken, t_s [s].
    pub sample_taken_s: f64,
    /// The fix p̃ of that sample [m], NED.
    pub fix_m: Vector3<f64>,
    /// The true position p(t_s) when that fix was taken [m], NED (for checks of the noise).
    pub fix_true_m: Vector3<f64>,
}

/// One sample of the link: taken at `step`, for one vehicle.
#[derive(Debug, Clone, Copy)]
struct Sample {
    step: u64,
    t_s: f64,
    fix_m: Vector3<f64>,
    true_m: Vector3<f64>,
    water_m: Vector3<f64>,
    leader: LeaderMotion,
}

/// The link between the vessel and every vehicle.
#[derive(Debug, Clone)]
pub(crate) struct AcousticLink {
    period_steps: u64,
    latency_steps: u64,
    dead_reckoning: DeadReckoning,
    /// σ_p [m]; `None`: exact fixes (no draws).
    fix_std_m: Option<f64>,
    /// Ring slots per vehicle.
    capacity: usize,
    /// Vehicle i's ring is `ring[i·capacity .. (i+1)·capacity]`.
    ring: Vec<Sample>,
    head: Vec<usize>,
    len: Vec<usize>,
    /// The newest received sample per vehicle; `None` before the first.
    held: Vec<Option<Sample>>,
    rngs: Vec<ChaCha8Rng>,
    nav: Vec<Navigation>,
}

impl AcousticLink {
    /// The link `d` describes for `n_vehicles` at step `dt_s`; `None` if `d` leaves the
    /// vehicles perfectly informed. Without `acoustic_link`, a noisy fix every step, on time.
    pub(crate) fn new(d: &Disturbances, dt_s: f64, n_vehicles: usize) -> Option<Self> {
        if !d.perturbs_navigation() {
            return None;
        }
        let steps = |s: f64| (s / dt_s).round() as u64;
        let (period_steps, latency_steps, dead_reckoning) = match &d.acoustic_link {
            Some(l) => (steps(l.period_s).max(1), steps(l.latency_s), l.dead_reckoning),
            None => (1, 0, DeadReckoning::default()),
        };
        let capacity = (latency_steps / period_steps) as usize + 1;
        let unset = Sample {
            step: 0,
            t_s: 0.0,
            fix_m: Vector3::zeros(),
            true_m: Vector3::zeros(),
            water_m: Vector3::zeros(),
            leader: LeaderMotion {
                position: Vector3::zeros(),
                velocity: Vector3::zeros(),
                acceleration: Vector3::zeros(),
                u: 0.0,
                theta: 0.0,
                psi: 0.0,
                theta_dot: 0.0,
                psi_dot: 0.0,
            },
        };
        let nav = Navigation {
            position_m: Vector3::zeros(),
            leader_m: Vector3::zeros(),
            leader_velocity_mps: Vector3::zeros(),
            leader_angles_rad: (0.0, 0.0),
            sample_taken_s: 0.0,
            fix_m: Vector3::zeros(),
            fix_true_m: Vector3::zeros(),
        };
        Some(Self {
            period_steps,
            latency_steps,
            dead_reckoning,
            fix_std_m: d.position_fix.as_ref().map(|f| f.std_m),
            capacity,
            ring: vec![unset; capacity * n_vehicles],
            head: vec![0; n_vehicles],
            len: vec![0; n_vehicles],
            held: vec![None; n_vehicles],
            rngs: (0..n_vehicles).map(|i| rng_stream(d.seed, Purpose::PositionFix, i)).collect(),
            nav: vec![nav; n_vehicles],
        })
    }

    /// Vehicle `i`'s navigation at the last update.
    pub(crate) fn navigation(&self, i: usize) -> Navigation {
        self.nav[i]
    }

    /// Vehicle `i` at `step` (time `t_s`), truly at `p_m` with its true virtual leader
    /// `leader`, the water displaced by `water_m` since t = 0: takes a sample if one is due,
    /// delivers what has arrived, and returns what the controller uses: the held leader and
    /// δ = p̂ − p, the error of the position estimate [m].
    pub(crate) fn perceive(
        &mut self,
        i: usize,
        step: u64,
        t_s: f64,
        p_m: &Vector3<f64>,
        leader: &LeaderMotion,
        water_m: &Vector3<f64>,
    ) -> (LeaderMotion, Vector3<f64>) {
        let base = i * self.capacity;
        if step.is_multiple_of(self.period_steps) {
            let fix_m = match self.fix_std_m {
                Some(std) => p_m + Vector3::from(standard_normal3(&mut self.rngs[i])) * std,
                None => *p_m,
            };
            let sample =
                Sample { step, t_s, fix_m, true_m: *p_m, water_m: *water_m, leader: *leader };
            debug_assert!(self.len[i] < self.capacity, "ring sized for ⌊L/T⌋ + 1 samples");
            let slot = (self.head[i] + self.len[i]) % self.capacity;
            self.ring[base + slot] = sample;
            self.len[i] += 1;
            if self.held[i].is_none() {
                // The launch sample is known from the start.
                self.held[i] = Some(sample);
            }
        }
        while self.len[i] > 0 {
            let front = self.ring[base + self.head[i]];
            if front.step + self.latency_steps > step {
                break;
            }
            self.held[i] = Some(front);
            self.head[i] = (self.head[i] + 1) % self.capacity;
            self.len[i] -= 1;
        }
        let held = self.held[i].expect("a sample is taken at step 0");
        let position_m = match self.dead_reckoning {
            DeadReckoning::GroundVelocity => held.fix_m + (p_m - held.true_m),
            DeadReckoning::WaterVelocity => {
                held.fix_m + (p_m - held.true_m) - (water_m - held.water_m)
            }
            DeadReckoning::None => held.fix_m,
        };
        self.nav[i] = Navigation {
            position_m,
            leader_m: held.leader.position,
            leader_velocity_mps: held.leader.velocity,
            leader_angles_rad: (held.leader.theta, held.leader.psi),
            sample_taken_s: held.t_s,
            fix_m: held.fix_m,
            fix_true_m: held.true_m,
        };
        (held.leader, position_m - p_m)
    }
}
