//! Remark 4: what the vessel does with a trapped vehicle beyond Assumption 3's coasting.
//!
//! **Recall** (`control.trapped.policy: "surface"`): once Assumption 3 declares a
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

use super::obstacles::Obstacle;
use super::structure::spherical;
use crate::sim::control::autopilot::{Autopilot, AutopilotGains, Lateral, Setpoint, Vertical};
use crate::sim::control::formation::{LeaderMotion, wrap_angle};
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
    speed_mps: f64,
    surfaced: bool,
}

impl Recall {
    /// The recall of a vehicle at `p_m` heading `psi_rad`, away from `nearest_m`, the closest
    /// point of the nearest obstacle it knows (`None`: it keeps its heading).
    pub(super) fn new(
        p_m: &Vector3<f64>,
        psi_rad: f64,
        nearest_m: Option<&Vector3<f64>>,
        dt_s: f64,
    ) -> Self {
        Self::away(p_m, psi_rad, nearest_m.unwrap_or(p_m), RECALL_SPEED_MPS, dt_s)
    }

    /// The autopilot turned away from `q_m` (horizontally; on `psi_rad` if `q_m` is straight
    /// above or below), at `speed_mps`.
    fn away(
        p_m: &Vector3<f64>,
        psi_rad: f64,
        q_m: &Vector3<f64>,
        speed_mps: f64,
        dt_s: f64,
    ) -> Self {
        let heading_rad = if (p_m.x - q_m.x).hypot(p_m.y - q_m.y) > 1e-9 {
            (p_m.y - q_m.y).atan2(p_m.x - q_m.x)
        } else {
            psi_rad
        };
        Self {
            autopilot: Autopilot::new(&AutopilotGains::default(), dt_s),
            heading_rad,
            speed_mps,
            surfaced: false,
        }
    }

    /// The autopilot's command on this heading and speed, holding `depth_m`.
    fn command_at_depth(&mut self, plant: &Plant, state: &VehicleState, depth_m: f64) -> Actuators {
        let sp = Setpoint {
            speed_mps: self.speed_mps,
            vertical: Vertical::DepthM(depth_m),
            lateral: Lateral::HeadingRad(self.heading_rad),
        };
        self.autopilot.command(plant, state, &sp)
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
        (self.command_at_depth(plant, state, 0.0), false)
    }
}

/// Remark 4's re-plan (`control.trapped.policy: "replan"`): the vessel leads a trapped
/// vehicle around the obstacle it knows, then back to its node.
///
/// 1. *Back off*: held at the obstacle's face with almost no speed, a torpedo cannot turn on
///    the spot, so the autopilot (as for the recall) turns it away from the nearest point of the
///    obstacle and runs it out at `BACK_OFF_SPEED_MPS`, holding its depth, until its clearance
///    is the potential's reach + `DETOUR_MARGIN_M`.
/// 2. *Detour*: [`plan_detour`] picks one waypoint beside the obstacle; a new virtual leader
///    starts c (the formation range) ahead of the vehicle toward it, moves to it at the
///    structure's speed u_ld, then chases the vehicle's node straight toward it at
///    `CHASE_FACTOR` · u_ld. The vehicle flies the law behind it. Assumption 3's trigger is
///    suspended meanwhile (the vessel is steering it).
/// 3. *Rejoin*: when the new leader reaches the node, the vehicle has its own leader again
///    (event `rejoined`, summary `rejoined_s`). No waypoint possible: it coasts, trapped.
#[derive(Debug, Clone)]
pub(super) struct Replan {
    /// The obstacle it goes around.
    pub obstacle: usize,
    speed_mps: f64,
    range_m: f64,
    back_off: Option<Recall>,
    position_m: Vector3<f64>,
    waypoint_m: Vector3<f64>,
    to_waypoint: bool,
}

/// Clearance beyond the potential's reach at the end of the back-off and at the detour
/// waypoint [m].
pub(crate) const DETOUR_MARGIN_M: f64 = 3.0;
/// Speed of the back-off [m/s].
pub(crate) const BACK_OFF_SPEED_MPS: f64 = 1.0;
/// Shallowest and deepest detour waypoint [m].
pub(crate) const MIN_DETOUR_DEPTH_M: f64 = 2.0;
/// See [`MIN_DETOUR_DEPTH_M`].
pub(crate) const MAX_DETOUR_DEPTH_M: f64 = 100.0;
/// The chase's speed over the structure's.
pub(crate) const CHASE_FACTOR: f64 = 1.6;

/// The detour waypoint for a vehicle at `p_m` whose node is at `node_m`, around `obstacle`
/// with the potential reaching `reach_m`; `None` if every direction is refused.
///
/// Of the four directions perpendicular to the line from the vehicle to its node (left, right,
/// over, under), each gives the point beside the obstacle at its extent in that direction plus
/// `reach_m` + `DETOUR_MARGIN_M` (out of the potential's reach, so that it does not hold the
/// vehicle again); a lateral one keeps the vehicle's depth. Waypoints shallower than
/// `MIN_DETOUR_DEPTH_M` or deeper than `MAX_DETOUR_DEPTH_M` (the REMUS 100's rating) are
/// refused, and of the rest the shortest path vehicle → waypoint → node wins.
pub(super) fn plan_detour(
    p_m: &Vector3<f64>,
    node_m: &Vector3<f64>,
    obstacle: &Obstacle,
    reach_m: f64,
) -> Option<Vector3<f64>> {
    let ahead = (node_m - p_m).try_normalize(1e-9).unwrap_or_else(Vector3::x);
    let down = Vector3::z();
    let side = ahead.cross(&down).try_normalize(1e-9).unwrap_or_else(Vector3::y);
    let vertical = (down - ahead * ahead.dot(&down)).try_normalize(1e-9).unwrap_or(down);
    let margin = reach_m + DETOUR_MARGIN_M;
    [side, -side, vertical, -vertical]
        .into_iter()
        .filter_map(|d| {
            let (centre, extent) = obstacle.centre_and_extent(p_m.z, &d);
            if !extent.is_finite() {
                return None;
            }
            let mut w = centre + d * (extent + margin);
            if d.z.abs() < 1e-9 {
                w.z = p_m.z;
            }
            let depth_ok = (MIN_DETOUR_DEPTH_M..=MAX_DETOUR_DEPTH_M).contains(&w.z);
            depth_ok.then(|| ((w - p_m).norm() + (node_m - w).norm(), w))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, w)| w)
}

impl Replan {
    /// The re-plan of a vehicle at `p_m` heading `psi_rad`, trapped in front of obstacle
    /// `obstacle` whose nearest point is `nearest_m`; `(u_ld, c)` the structure's speed [m/s]
    /// and the formation range [m].
    pub(super) fn new(
        obstacle: usize,
        p_m: &Vector3<f64>,
        psi_rad: f64,
        nearest_m: &Vector3<f64>,
        (speed_mps, range_m): (f64, f64),
        dt_s: f64,
    ) -> Self {
        let back_off = Recall::away(p_m, psi_rad, nearest_m, BACK_OFF_SPEED_MPS, dt_s);
        Self {
            obstacle,
            speed_mps,
            range_m,
            back_off: Some(back_off),
            position_m: *p_m,
            waypoint_m: *p_m,
            to_waypoint: true,
        }
    }

    /// While it backs off: the autopilot's command for this step, holding its depth.
    pub(super) fn back_off_command(
        &mut self,
        plant: &Plant,
        state: &VehicleState,
    ) -> Option<Actuators> {
        let depth_m = state.eta[2];
        self.back_off.as_mut().map(|b| b.command_at_depth(plant, state, depth_m))
    }

    /// Ends the back-off of a vehicle at `p_m` with the detour to `waypoint_m`.
    pub(super) fn begin_detour(&mut self, p_m: &Vector3<f64>, waypoint_m: Vector3<f64>) {
        let toward = (waypoint_m - p_m).try_normalize(1e-9).unwrap_or_else(Vector3::x);
        self.back_off = None;
        self.position_m = p_m + toward * self.range_m;
        self.waypoint_m = waypoint_m;
        self.to_waypoint = true;
    }

    /// Whether it is still backing off.
    pub(super) fn backing_off(&self) -> bool {
        self.back_off.is_some()
    }

    /// Moves the new leader on by `dt_s` toward the waypoint, then toward `node` (the vehicle's
    /// leader in the structure); `None` once it has reached the node.
    pub(super) fn advance(&mut self, dt_s: f64, node: &LeaderMotion) -> Option<LeaderMotion> {
        let (target, speed) = if self.to_waypoint {
            (self.waypoint_m, self.speed_mps)
        } else {
            (node.position, self.speed_mps * CHASE_FACTOR)
        };
        let gap = target - self.position_m;
        let step = speed * dt_s;
        if gap.norm() <= step {
            if !self.to_waypoint {
                return None;
            }
            self.to_waypoint = false;
        }
        let dir = gap.try_normalize(1e-12).unwrap_or_else(Vector3::x);
        self.position_m += dir * step.min(gap.norm());
        let velocity = dir * speed;
        let (u, theta, psi, _, _) = spherical(&velocity, &Vector3::zeros());
        Some(LeaderMotion {
            position: self.position_m,
            velocity,
            acceleration: Vector3::zeros(),
            u,
            theta,
            psi: node.psi + wrap_angle(psi - node.psi),
            theta_dot: 0.0,
            psi_dot: 0.0,
        })
    }
}
