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
//! # The shared channel
//!
//! - **TDMA** (`slot_s` = S): the vessel serves one vehicle per slot, in order, so vehicle i is
//!   sampled at t = i·S + k·T_i with T_i = max(T, n·S): with n vehicles the channel, not the
//!   vessel's wish, sets the update period once n·S > T.
//! - **Propagation** (`vessel`): a sample also takes r(t_s) / c to arrive, r the range from the
//!   vessel to the vehicle when it was taken, c = `sound_speed_mps`; it arrives at the first
//!   step at or after t_s + L + r/c. The vessel is fixed or at the surface above the virtual
//!   leaders' centroid.
//! - **Loss** (`loss_probability` = p): each sample after the launch one is lost with
//!   probability p, one uniform draw per sample from the vehicle's own stream
//!   (`Purpose::PacketLoss`), so loss never changes the fix-noise draws, nor they it. A lost
//!   sample is counted and raises a `packet_lost` event; the vehicle keeps the last one it got.
//!
//! Storage: per vehicle, a queue of the samples in flight, grown only while the propagation
//! delay grows and capped at `MAX_SAMPLES_IN_FLIGHT` (a sample that would exceed it is dropped
//! and counted lost: a hostile document cannot make it grow without bound).

use super::{DeadReckoning, Disturbances, Purpose, rng_stream, standard_normal3, uniform01};
use crate::sim::control::formation::LeaderMotion;
use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

/// Most samples one vehicle may have in flight (the validation bounds L / T below it; a long
/// propagation delay could exceed it).
pub const MAX_SAMPLES_IN_FLIGHT: usize = 1000;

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
    /// The first step at which the vehicle has it.
    arrival_step: u64,
    t_s: f64,
    fix_m: Vector3<f64>,
    true_m: Vector3<f64>,
    water_m: Vector3<f64>,
    leader: LeaderMotion,
}

/// The link between the vessel and every vehicle.
#[derive(Debug, Clone)]
pub(crate) struct AcousticLink {
    /// Each vehicle's update period T_i in steps, and the step of its first slot.
    cycle_steps: u64,
    slot_steps: u64,
    latency_steps: u64,
    dt_s: f64,
    dead_reckoning: DeadReckoning,
    /// σ_p [m]; `None`: exact fixes (no draws).
    fix_std_m: Option<f64>,
    /// c [m/s] when the vessel's range delays the samples; `None`: no propagation delay.
    sound_speed_mps: Option<f64>,
    /// Where the vessel is, with `sound_speed_mps`.
    vessel: Option<Vessel>,
    /// p; 0: no draws.
    loss_probability: f64,
    /// Per vehicle, the samples in flight, oldest first.
    in_flight: Vec<VecDeque<Sample>>,
    /// The newest received sample per vehicle; `None` before the first.
    held: Vec<Option<Sample>>,
    rngs: Vec<ChaCha8Rng>,
    loss_rngs: Vec<ChaCha8Rng>,
    nav: Vec<Navigation>,
    /// Per vehicle: samples sent (after the launch one) and lost.
    sent: Vec<u64>,
    lost: Vec<u64>,
}

/// Where the surface vessel is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Vessel {
    /// Fixed [m], NED.
    Fixed(Vector3<f64>),
    /// At the surface above the virtual leaders' centroid.
    Centroid,
}

/// What one vehicle's link gives its controller at a step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Perceived {
    /// The held leader sample.
    pub leader: LeaderMotion,
    /// δ = p̂ − p, the error of the position estimate [m].
    pub delta_m: Vector3<f64>,
    /// Whether a sample due at this step was lost.
    pub lost: bool,
}

impl AcousticLink {
    /// The link `d` describes for `n_vehicles` at step `dt_s`; `None` if `d` leaves the
    /// vehicles perfectly informed. Without `acoustic_link`, a noisy fix every step, on time.
    pub(crate) fn new(d: &Disturbances, dt_s: f64, n_vehicles: usize) -> Option<Self> {
        if !d.perturbs_navigation() {
            return None;
        }
        let steps = |s: f64| (s / dt_s).round() as u64;
        let link = d.acoustic_link.as_ref();
        let (period_steps, latency_steps, dead_reckoning) = match link {
            Some(l) => (steps(l.period_s).max(1), steps(l.latency_s), l.dead_reckoning),
            None => (1, 0, DeadReckoning::default()),
        };
        let slot_steps = link.and_then(|l| l.slot_s).map_or(0, |s| steps(s).max(1));
        let cycle_steps = period_steps.max(slot_steps * n_vehicles as u64);
        let capacity = ((latency_steps / period_steps) as usize + 1).min(MAX_SAMPLES_IN_FLIGHT);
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
            cycle_steps,
            slot_steps,
            latency_steps,
            dt_s,
            dead_reckoning,
            fix_std_m: d.position_fix.as_ref().map(|f| f.std_m),
            sound_speed_mps: link.filter(|l| l.vessel.is_some()).map(|l| l.sound_speed_mps),
            vessel: link.and_then(|l| l.vessel.as_ref()).map(|v| match v.position_m {
                Some(p) => Vessel::Fixed(Vector3::from(p)),
                None => Vessel::Centroid,
            }),
            loss_probability: link.map_or(0.0, |l| l.loss_probability),
            in_flight: (0..n_vehicles).map(|_| VecDeque::with_capacity(capacity)).collect(),
            held: vec![None; n_vehicles],
            rngs: (0..n_vehicles).map(|i| rng_stream(d.seed, Purpose::PositionFix, i)).collect(),
            loss_rngs: (0..n_vehicles)
                .map(|i| rng_stream(d.seed, Purpose::PacketLoss, i))
                .collect(),
            nav: vec![nav; n_vehicles],
            sent: vec![0; n_vehicles],
            lost: vec![0; n_vehicles],
        })
    }

    /// Where the vessel is, when its range delays the samples.
    pub(crate) fn vessel(&self) -> Option<Vessel> {
        self.vessel
    }

    /// Samples sent after the launch one and lost, summed over the vehicles.
    pub(crate) fn packet_counts(&self) -> (u64, u64) {
        (self.sent.iter().sum(), self.lost.iter().sum())
    }

    /// Vehicle `i`'s navigation at the last update.
    pub(crate) fn navigation(&self, i: usize) -> Navigation {
        self.nav[i]
    }

    /// Vehicle `i` at `step` (time `t_s`), truly at `p_m` with its true virtual leader
    /// `leader`, the water displaced by `water_m` since t = 0, the vessel at `vessel_m`: takes
    /// a sample if one is due (and not lost), delivers what has arrived, and returns what the
    /// controller uses.
    #[allow(clippy::too_many_arguments, reason = "one call site, each a distinct input")]
    pub(crate) fn perceive(
        &mut self,
        i: usize,
        step: u64,
        t_s: f64,
        p_m: &Vector3<f64>,
        leader: &LeaderMotion,
        water_m: &Vector3<f64>,
        vessel_m: &Vector3<f64>,
    ) -> Perceived {
        let first_slot = self.slot_steps * i as u64;
        let due = step >= first_slot && (step - first_slot).is_multiple_of(self.cycle_steps);
        let mut lost = false;
        if due || step == 0 {
            let fix_m = match self.fix_std_m {
                Some(std) => p_m + Vector3::from(standard_normal3(&mut self.rngs[i])) * std,
                None => *p_m,
            };
            let propagation_steps = self.sound_speed_mps.map_or(0, |c| {
                let seconds = (p_m - vessel_m).norm() / c;
                (seconds / self.dt_s - 1e-9).ceil().max(0.0) as u64
            });
            let sample = Sample {
                arrival_step: step + self.latency_steps + propagation_steps,
                t_s,
                fix_m,
                true_m: *p_m,
                water_m: *water_m,
                leader: *leader,
            };
            if self.held[i].is_none() {
                // The launch sample is known from the start.
                self.held[i] = Some(sample);
            }
            if due && step > 0 {
                self.sent[i] += 1;
                let dropped = self.loss_probability > 0.0
                    && uniform01(&mut self.loss_rngs[i]) < self.loss_probability;
                let full = self.in_flight[i].len() >= MAX_SAMPLES_IN_FLIGHT;
                lost = dropped || full;
                if lost {
                    self.lost[i] += 1;
                } else {
                    self.in_flight[i].push_back(sample);
                }
            } else if due {
                self.in_flight[i].push_back(sample);
            }
        }
        while let Some(front) = self.in_flight[i].front() {
            if front.arrival_step > step {
                break;
            }
            self.held[i] = self.in_flight[i].pop_front();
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
        Perceived { leader: held.leader, delta_m: position_m - p_m, lost }
    }
}
