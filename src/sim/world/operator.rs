//! The vessel operator, live: commands sent to a running formation (Remark 4's vessel, with a
//! person at its console). Each command is scheduled for a step boundary — the next step, or
//! the first step at or after its `at_s` — and applied there, before the controllers compute
//! that step's commands; the world keeps every command it took with its step
//! ([`OperatorRecord`]), so that a run fed the same records is the same run, bit for bit.
//!
//! What each does (under formation control; under external or autopilot control with a
//! structure all but `recall`, on the observer that holds the structure and the obstacles):
//! - `recall`: the vessel takes the vehicle over and brings it to the surface on the autopilot,
//!   as `trapped.policy: "surface"` does for a trapped vehicle (`world::recovery`);
//! - `set_node`: the vehicle's node (its offset in the virtual structure) moves; its leader
//!   jumps there and the law closes the gap;
//! - `append_motion`: the structure flies a new segment from the command's step on; segments
//!   the plan had from then on are dropped;
//! - `add_obstacle` / `remove_obstacle`: an obstacle appears (it gets the next index: indices
//!   stay stable) or disappears; the vehicles' sonars find new ones as they find any.

use super::obstacles::Obstacle;
use super::structure::MotionSegment;
use crate::sim::control::format_path;
use crate::sim::scenario::{FieldError, ScenarioError, name_the_field, obstacle_errors};
use serde::{Deserialize, Serialize};

/// Most operator commands one run takes (each is kept with the run).
pub const MAX_OPERATOR_COMMANDS: usize = 1000;

/// One operator command, as a client sends it (`type` names it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum OperatorCommand {
    /// Bring a vehicle to the surface (the others carry on).
    Recall(Recall),
    /// Move a vehicle's node.
    SetNode(SetNode),
    /// Fly a new motion segment from the command's step on (replacing the plan from there).
    AppendMotion(AppendMotion),
    /// Add an obstacle.
    AddObstacle(AddObstacle),
    /// Remove an obstacle.
    RemoveObstacle(RemoveObstacle),
}

/// `recall`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Recall {
    /// Vehicle index, from 0.
    pub vehicle: usize,
}

/// `set_node`: vehicle `vehicle`'s node moves to `offset_m` from the structure's reference
/// point (the centroid of `structure.leaders_m`), in the frame `leaders_m` are given in [m].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetNode {
    /// Vehicle index, from 0.
    pub vehicle: usize,
    /// The node's new offset [m].
    pub offset_m: [f64; 3],
}

/// `append_motion`: the fields of a `structure.motion` entry but `from_s` (the segment starts
/// at the command's step).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AppendMotion {
    /// Speed u_ld [m/s] > 0.
    pub speed_mps: f64,
    /// Flight-path pitch θ_ld [deg], |θ| < 90; absent: 0.
    #[serde(default)]
    pub pitch_deg: f64,
    /// Course at the segment's start [deg]; absent: the course the plan has then.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_deg: Option<f64>,
    /// Yaw rate [deg/s]; absent: 0 (a straight line).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_rate_dps: Option<f64>,
}

/// `add_obstacle`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AddObstacle {
    /// The shape, as an entry of the scenario's `obstacles`.
    pub obstacle: Obstacle,
}

/// `remove_obstacle`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoveObstacle {
    /// Obstacle index: the scenario's first, then the added ones.
    pub obstacle: usize,
}

/// The commands' `type`s.
pub const OPERATOR_TYPES: [&str; 5] =
    ["recall", "set_node", "append_motion", "add_obstacle", "remove_obstacle"];

impl OperatorCommand {
    /// The command's `type`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Recall(_) => "recall",
            Self::SetNode(_) => "set_node",
            Self::AppendMotion(_) => "append_motion",
            Self::AddObstacle(_) => "add_obstacle",
            Self::RemoveObstacle(_) => "remove_obstacle",
        }
    }

    /// The vehicle it is about (0 for the formation as a whole, as events file them).
    pub fn vehicle(&self) -> usize {
        match self {
            Self::Recall(Recall { vehicle }) | Self::SetNode(SetNode { vehicle, .. }) => *vehicle,
            _ => 0,
        }
    }

    /// The motion segment of an `append_motion` starting at `from_s`.
    pub(super) fn segment(&self, from_s: f64) -> Option<MotionSegment> {
        match self {
            Self::AppendMotion(m) => Some(MotionSegment {
                from_s,
                speed_mps: m.speed_mps,
                pitch_deg: m.pitch_deg,
                yaw_deg: m.yaw_deg,
                yaw_rate_dps: m.yaw_rate_dps,
            }),
            _ => None,
        }
    }
}

/// A command the world took: when it applies and in which order it came.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatorRecord {
    /// Order of arrival, from 0.
    pub seq: u64,
    /// The step at whose boundary it applies (t = step · dt).
    pub step: u64,
    /// For `add_obstacle`: the index the obstacle gets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<usize>,
    /// The command.
    pub command: OperatorCommand,
}

/// The commands a run took, in order of arrival, and those still to apply.
#[derive(Debug, Clone)]
pub(super) struct OperatorLog {
    records: Vec<OperatorRecord>,
    /// Indices into `records` not applied yet, latest (step, seq) first: the next is last.
    pending: Vec<usize>,
    /// The step of the next to apply (`u64::MAX`: none), so that a step checks one number.
    pub next_step: u64,
}

impl Default for OperatorLog {
    fn default() -> Self {
        Self { records: Vec::new(), pending: Vec::new(), next_step: u64::MAX }
    }
}

impl OperatorLog {
    pub fn records(&self) -> &[OperatorRecord] {
        &self.records
    }

    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Keeps `record` (its `seq` is the log's length) to apply at its step.
    pub fn push(&mut self, record: OperatorRecord) {
        let key = (record.step, record.seq);
        let at = self.pending.partition_point(|&k| {
            let r = &self.records[k];
            (r.step, r.seq) > key
        });
        self.pending.insert(at, self.records.len());
        self.records.push(record);
        self.update_next();
    }

    /// Drops the latest record if it has not been applied; returns it.
    pub fn pop_unapplied(&mut self) -> Option<OperatorRecord> {
        let last = self.records.len().checked_sub(1)?;
        let at = self.pending.iter().position(|&k| k == last)?;
        self.pending.remove(at);
        self.update_next();
        self.records.pop()
    }

    /// The next record due at `step`, taken off the pending list.
    pub fn take_due(&mut self, step: u64) -> Option<OperatorRecord> {
        let &k = self.pending.last()?;
        if self.records[k].step != step {
            return None;
        }
        self.pending.pop();
        self.update_next();
        Some(self.records[k].clone())
    }

    fn update_next(&mut self) {
        self.next_step = self.pending.last().map_or(u64::MAX, |&k| self.records[k].step);
    }
}

/// Parses a command object with its optional `at_s` [s]; type errors name their JSON paths.
pub fn parse_operator(json: &str) -> Result<(OperatorCommand, Option<f64>), ScenarioError> {
    let mut value: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| ScenarioError::single("(root)", format!("not JSON: {e}")))?;
    let Some(object) = value.as_object_mut() else {
        return Err(ScenarioError::single("(root)", "expected a JSON object with a `type`"));
    };
    let at_s = match object.remove("at_s") {
        None | Some(serde_json::Value::Null) => None,
        Some(v) => match v.as_f64() {
            Some(t) => Some(t),
            None => return Err(ScenarioError::single("at_s", "expected a number of seconds")),
        },
    };
    let kind = match object.remove("type") {
        Some(serde_json::Value::String(k)) => k,
        _ => {
            return Err(ScenarioError::single(
                "type",
                format!("missing or not a string: one of {}", OPERATOR_TYPES.join(", ")),
            ));
        }
    };
    // Each command's fields are read on their own, so that an error names its field's path
    // (an internally tagged enum would lose it).
    fn fields<T: serde::de::DeserializeOwned>(v: serde_json::Value) -> Result<T, ScenarioError> {
        serde_path_to_error::deserialize(v).map_err(|e| {
            let message = e.inner().to_string();
            ScenarioError::single(name_the_field(format_path(e.path()), &message), message)
        })
    }
    let rest = value;
    let command = match kind.as_str() {
        "recall" => OperatorCommand::Recall(fields(rest)?),
        "set_node" => OperatorCommand::SetNode(fields(rest)?),
        "append_motion" => OperatorCommand::AppendMotion(fields(rest)?),
        "add_obstacle" => OperatorCommand::AddObstacle(fields(rest)?),
        "remove_obstacle" => OperatorCommand::RemoveObstacle(fields(rest)?),
        other => {
            return Err(ScenarioError::single(
                "type",
                format!("unknown command `{other}`: one of {}", OPERATOR_TYPES.join(", ")),
            ));
        }
    };
    Ok((command, at_s))
}

/// The checks that need no state: indices in range, numbers finite and within bounds.
/// `n_obstacles` counts every index given so far (the scenario's and the added ones).
pub(super) fn check(
    command: &OperatorCommand,
    n_vehicles: usize,
    n_obstacles: usize,
) -> Result<(), ScenarioError> {
    let mut errors = Vec::new();
    let mut err = |path: &str, message: String| errors.push(FieldError::new(path, message));
    let vehicle = |err: &mut dyn FnMut(&str, String), i: usize| {
        if i >= n_vehicles {
            err("vehicle", format!("no vehicle {i}: the run has {n_vehicles} (from 0)"));
        }
    };
    match command {
        OperatorCommand::Recall(Recall { vehicle: i }) => vehicle(&mut err, *i),
        OperatorCommand::SetNode(SetNode { vehicle: i, offset_m }) => {
            vehicle(&mut err, *i);
            if !offset_m.iter().all(|x| x.is_finite()) {
                err("offset_m", "expected 3 finite numbers".into());
            }
        }
        OperatorCommand::AppendMotion(AppendMotion {
            speed_mps,
            pitch_deg,
            yaw_deg,
            yaw_rate_dps,
        }) => {
            if !(speed_mps.is_finite() && *speed_mps > 0.0) {
                err("speed_mps", format!("expected a finite number > 0, got {speed_mps}"));
            }
            if !(pitch_deg.is_finite() && pitch_deg.abs() < 90.0) {
                err("pitch_deg", "must satisfy |pitch| < 90 deg".into());
            }
            for (path, x) in [("yaw_deg", yaw_deg), ("yaw_rate_dps", yaw_rate_dps)] {
                if x.is_some_and(|x| !x.is_finite()) {
                    err(path, "expected a finite number".into());
                }
            }
        }
        OperatorCommand::AddObstacle(AddObstacle { obstacle }) => {
            if n_obstacles >= crate::sim::scenario::MAX_OBSTACLES {
                err(
                    "obstacle",
                    format!(
                        "at most {} obstacles in a run, counting removed ones",
                        crate::sim::scenario::MAX_OBSTACLES
                    ),
                );
            }
            errors.extend(obstacle_errors("obstacle", obstacle));
        }
        OperatorCommand::RemoveObstacle(RemoveObstacle { obstacle }) => {
            if *obstacle >= n_obstacles {
                err("obstacle", format!("no obstacle {obstacle}: the run has {n_obstacles}"));
            }
        }
    }
    if errors.is_empty() { Ok(()) } else { Err(ScenarioError { errors }) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse_with_their_time_and_errors_name_their_paths() {
        let (c, at) = parse_operator(r#"{"type": "recall", "vehicle": 2, "at_s": 30}"#).unwrap();
        assert_eq!((c, at), (OperatorCommand::Recall(Recall { vehicle: 2 }), Some(30.0)));
        let (c, _) = parse_operator(
            r#"{"type": "add_obstacle", "obstacle": {"sphere": {"center_m": [1, 2, 3], "radius_m": 4}}}"#,
        )
        .unwrap();
        assert_eq!(c.kind(), "add_obstacle");
        let path = |json: &str| parse_operator(json).unwrap_err().errors[0].path.clone();
        assert_eq!(path(r#"{"type": "recall", "vehicle": -1}"#), "vehicle");
        assert_eq!(path(r#"{"type": "recall"}"#), "vehicle");
        assert_eq!(path(r#"{"type": "recall", "vehicle": 1, "speed": 3}"#), "speed");
        assert_eq!(path(r#"{"type": "launch"}"#), "type");
        assert_eq!(path(r#"{"vehicle": 1}"#), "type");
        assert_eq!(path(r#"{"type": "recall", "vehicle": 1, "at_s": "soon"}"#), "at_s");
        assert_eq!(path(r#"[1]"#), "(root)");
        assert_eq!(path(r#"{"type": "set_node", "vehicle": 0, "offset_m": [1, 2]}"#), "offset_m");
        assert_eq!(
            path(r#"{"type": "add_obstacle", "obstacle": {"sphere": {"center_m": [0, 0, 0]}}}"#),
            "obstacle.sphere.radius_m"
        );
    }

    #[test]
    fn checks_name_the_field_out_of_range() {
        let paths = |c: &OperatorCommand| {
            check(c, 4, 2).err().map(|e| e.errors.into_iter().map(|f| f.path).collect::<Vec<_>>())
        };
        let recall = |vehicle| OperatorCommand::Recall(Recall { vehicle });
        assert_eq!(paths(&recall(4)), Some(vec!["vehicle".into()]));
        assert_eq!(paths(&recall(3)), None);
        let bad_motion = OperatorCommand::AppendMotion(AppendMotion {
            speed_mps: 0.0,
            pitch_deg: 95.0,
            yaw_deg: Some(f64::NAN),
            yaw_rate_dps: None,
        });
        assert_eq!(
            paths(&bad_motion),
            Some(vec!["speed_mps".into(), "pitch_deg".into(), "yaw_deg".into()])
        );
        assert_eq!(
            paths(&OperatorCommand::RemoveObstacle(RemoveObstacle { obstacle: 2 })),
            Some(vec!["obstacle".into()])
        );
        let sphere =
            serde_json::from_str(r#"{"sphere": {"center_m": [0, 0, 0], "radius_m": -1}}"#).unwrap();
        assert_eq!(
            paths(&OperatorCommand::AddObstacle(AddObstacle { obstacle: sphere })),
            Some(vec!["obstacle.sphere.radius_m".into()])
        );
    }
}
