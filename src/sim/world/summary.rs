//! The end-of-run summary: per-vehicle final state and statistics.

use super::Frame;
use super::metrics::{FormationMetrics, RateFit};

/// A vehicle's state in the units of the stream (radians).
#[derive(Debug, Clone, PartialEq)]
pub struct FinalState {
    /// (x, y, z) [m], NED.
    pub position_m: [f64; 3],
    /// (φ, θ, ψ) [rad]; ψ unwrapped.
    pub attitude_rad: [f64; 3],
    /// (u, v, w) [m/s], body.
    pub velocity_mps: [f64; 3],
    /// (p, q, r) [rad/s], body.
    pub rates_radps: [f64; 3],
}

/// One vehicle's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleSummary {
    /// Vehicle index.
    pub vehicle: usize,
    /// State at the end of the run.
    pub final_state: FinalState,
    /// Whether either fin ever hit its limit.
    pub fin_saturated: bool,
    /// Time the stern plane was at its limit [s].
    pub stern_saturated_s: f64,
    /// Time the rudder was at its limit [s].
    pub rudder_saturated_s: f64,
    /// Time the thrust was at its limit [s].
    pub thrust_saturated_s: f64,
    /// Largest ‖(u, v, w)‖ seen [m/s].
    pub peak_speed_mps: f64,
    /// Formation results; absent under open loop.
    pub formation: Option<FormationSummary>,
}

/// One vehicle's formation results.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationSummary {
    /// Time to converge from t = 0 [s]: the first instant after which |r_e − c| < 0.1 m and
    /// |θ_le|, |ψ_le| < 1° held until the leaders' motion first changed (or the end); null if
    /// not converged then.
    pub converged_s: Option<f64>,
    /// For each later change of the leaders' motion, the time after it to converge again [s]
    /// (same rule, to the next change or the end).
    pub reconverged_s: Vec<Option<f64>>,
    /// r_e − c at the end [m].
    pub final_range_error_m: f64,
    /// u_le at the end [m/s].
    pub final_u_le_mps: f64,
    /// θ_le at the end [rad].
    pub final_theta_le_rad: f64,
    /// ψ_le at the end [rad].
    pub final_psi_le_rad: f64,
    /// e_q at the end [rad/s].
    pub final_e_q_radps: f64,
    /// e_r at the end [rad/s].
    pub final_e_r_radps: f64,
    /// Smallest clearance to each obstacle, in scenario order [m] (negative: it went inside).
    pub min_clearance_m: Vec<f64>,
    /// Whether the vehicle ever touched an obstacle.
    pub collided: bool,
    /// Time the u^D clamp was active [s].
    pub u_d_clamped_s: f64,
    /// Whether Assumption 3 declared the vehicle trapped.
    pub trapped: bool,
    /// When it was declared trapped [s].
    pub trapped_s: Option<f64>,
    /// When, recalled (`trapped.policy: surface`), it reached the surface [s].
    pub surfaced_s: Option<f64>,
    /// When, re-planned (`trapped.policy: replan`), it rejoined its node [s].
    pub rejoined_s: Option<f64>,
    /// When the operator recalled it [s] (it surfaces as under `trapped.policy: surface`).
    pub recalled_s: Option<f64>,
    /// Exponential-rate fit of this vehicle's V₂ (compare with `lambda_per_s`).
    pub v2_rate: Option<RateFit>,
}

/// Summary of a run (so far).
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Steps taken.
    pub steps: u64,
    /// Simulated time [s].
    pub simulated_s: f64,
    /// Whether any vehicle's fins ever saturated.
    pub any_fin_saturated: bool,
    /// Per vehicle.
    pub vehicles: Vec<VehicleSummary>,
    /// λ of Eq. (30) for the gains in force at t = 0 [1/s]; formation runs only.
    pub lambda_per_s: Option<f64>,
    /// Exponential-rate fit of the total V₂ (Eq. 25); formation runs only.
    pub v2_rate: Option<RateFit>,
    /// The acoustic link's packet counts; formation runs behind a link only.
    pub link: Option<LinkSummary>,
}

/// What the acoustic link carried, over all vehicles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkSummary {
    /// Samples sent after the launch one.
    pub packets_sent: u64,
    /// Of them, lost.
    pub packets_lost: u64,
}

impl Summary {
    pub(super) fn new(
        name: &str,
        frame: &Frame,
        stats: impl Iterator<Item = ([f64; 3], f64)>,
        metrics: Option<&FormationMetrics>,
        dt_s: f64,
    ) -> Self {
        let vehicles: Vec<VehicleSummary> = frame
            .vehicles
            .iter()
            .zip(stats)
            .enumerate()
            .map(|(vehicle, (vf, (sat, peak)))| {
                let (e, n) = (&vf.state.eta, &vf.state.nu);
                VehicleSummary {
                    vehicle,
                    final_state: FinalState {
                        position_m: [e[0], e[1], e[2]],
                        attitude_rad: [e[3], e[4], e[5]],
                        velocity_mps: [n[0], n[1], n[2]],
                        rates_radps: [n[3], n[4], n[5]],
                    },
                    fin_saturated: sat[1] > 0.0
                        || sat[2] > 0.0
                        || vf.saturated[1]
                        || vf.saturated[2],
                    thrust_saturated_s: sat[0],
                    stern_saturated_s: sat[1],
                    rudder_saturated_s: sat[2],
                    peak_speed_mps: peak,
                    formation: metrics.map(|m| {
                        let last = &m.vehicles[vehicle].last;
                        let converged = m.converged_s(vehicle, dt_s);
                        FormationSummary {
                            converged_s: converged[0],
                            reconverged_s: converged[1..].to_vec(),
                            final_range_error_m: last.range_error_m,
                            final_u_le_mps: last.u_le_mps,
                            final_theta_le_rad: last.theta_le_rad,
                            final_psi_le_rad: last.psi_le_rad,
                            final_e_q_radps: last.e_q_radps,
                            final_e_r_radps: last.e_r_radps,
                            min_clearance_m: m.vehicles[vehicle].min_clearance_m.clone(),
                            collided: m.vehicles[vehicle].collided,
                            u_d_clamped_s: m.vehicles[vehicle].clamped_s,
                            trapped: last.trapped,
                            trapped_s: None,
                            surfaced_s: None,
                            rejoined_s: None,
                            recalled_s: None,
                            v2_rate: m.vehicle_fit(vehicle),
                        }
                    }),
                }
            })
            .collect();
        Self {
            scenario: name.to_string(),
            steps: frame.step,
            simulated_s: frame.t_s,
            any_fin_saturated: vehicles.iter().any(|v| v.fin_saturated),
            vehicles,
            lambda_per_s: metrics.map(|m| m.lambda_per_s),
            v2_rate: metrics.and_then(|m| m.total_fit()),
            link: None,
        }
    }
}
