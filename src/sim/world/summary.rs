//! The end-of-run summary: per-vehicle final state and statistics.

use super::Frame;
use serde::Serialize;

/// A vehicle's state in the units of the stream (radians).
#[derive(Debug, Clone, PartialEq, Serialize)]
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
#[derive(Debug, Clone, PartialEq, Serialize)]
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
}

/// Summary of a run (so far).
#[derive(Debug, Clone, PartialEq, Serialize)]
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
}

impl Summary {
    pub(super) fn new(
        name: &str,
        frame: &Frame,
        _dt_s: f64,
        stats: impl Iterator<Item = ([f64; 3], f64)>,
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
                }
            })
            .collect();
        Self {
            scenario: name.to_string(),
            steps: frame.step,
            simulated_s: frame.t_s,
            any_fin_saturated: vehicles.iter().any(|v| v.fin_saturated),
            vehicles,
        }
    }
}
