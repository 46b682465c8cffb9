//! Remark 4's recall (`control.trapped.policy: "surface"`): once Assumption 3 declares a
//! vehicle trapped, the vessel stops sending it a virtual leader and commands it to the
//! surface, where it waits to be picked up; the others carry on.
//!
//! The manoeuvre, on the REMUS 100 autopilot (`control::autopilot`, default gains):
//! 1. *Climb*: speed `RECALL_SPEED_MPS`, depth 0, heading away from the nearest point of the
//!    obstacles the vehicle knows (horizontally, at the moment it was trapped) — it turns its
//!    back on what held it rather than climbing along its face.
//! 2. *At the surface* (depth ≤ `SURFACED_DEPTH_M`): thrust and fins to zero. The vehicle is
//!    neutrally buoyant in this model, so it stays at the surface, slowing to a stop; the
//!    `surfaced` event and the summary's `surfaced_s` say when.

use crate::sim::control::autopilot::{Autopilot, AutopilotGains, Lateral, Setpoint, Vertical};
use crate::sim::model::{Actuators, Plant, VehicleState};
use nalgebra::Vector3;

/// Speed of the climb to the surface [m/s]: slow, well inside the autopilot's 1–3 m/s range.
pub(crate) const RECALL_SPEED_MPS: f64 = 1.0;
/// Depth at which a recalled vehicle counts as surfaced [m].
pub(crate) const SURFACED_DEPTH_M: f64 = 0.5;

/// A trapped vehicle's way up.
#[derive(Debug, Clone)]
pub(super) struct Recall {
    autopilot: Autopilot,
    heading_rad: f64,
    surfaced: bool,
}

impl Recall {
    /// The recall of a vehicle at `p_m` heading `psi_rad`, trapped by the obstacles whose
    /// closest points are `known_m` (empty: it keeps its heading).
    pub(super) fn new(
        p_m: &Vector3<f64>,
        psi_rad: f64,
        known_m: &[Vector3<f64>],
        dt_s: f64,
    ) -> Self {
        let nearest = known_m.iter().min_by(|a, b| (*a - p_m).norm().total_cmp(&(*b - p_m).norm()));
        let heading_rad = match nearest {
            Some(q) if (p_m.x - q.x).hypot(p_m.y - q.y) > 1e-9 => (p_m.y - q.y).atan2(p_m.x - q.x),
            _ => psi_rad,
        };
        Self {
            autopilot: Autopilot::new(&AutopilotGains::default(), dt_s),
            heading_rad,
            surfaced: false,
        }
    }

    /// The command for this step; `true` in the second place when the vehicle has just
    /// reached the surface.
    pub(super) fn command(&mut self, plant: &Plant, state: &VehicleState) -> (Actuators, bool) {
        if self.surfaced {
            return (Actuators::default(), false);
        }
        if state.eta[2] <= SURFACED_DEPTH_M {
            self.surfaced = true;
            return (Actuators::default(), true);
        }
        let sp = Setpoint {
            speed_mps: RECALL_SPEED_MPS,
            vertical: Vertical::DepthM(0.0),
            lateral: Lateral::HeadingRad(self.heading_rad),
        };
        (self.autopilot.command(plant, state, &sp), false)
    }
}
