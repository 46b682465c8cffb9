//! Controllers from outside the core: `"kind": "external"` (a controller process or
//! WebSocket client answers each observation with a command) and `"kind": "autopilot"` (a
//! schedule of set-points flown by Shoal's REMUS 100 autopilot). The core stays pure: the world
//! asks for a command at each control period (`World::awaiting_command`) and takes one
//! (`World::supply_command`); the transports live in the CLI and the service.

use super::autopilot::{AutopilotGains, Lateral, Setpoint, Vertical, check_setpoint};
use crate::sim::model::Actuators;
use serde::{Deserialize, Serialize};

/// What an external controller commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    /// Thrust and fin angles, as the paper's controller commands them.
    #[default]
    Actuators,
    /// Set-points (speed, depth or pitch, heading or yaw rate) flown by the autopilot.
    Autopilot,
}

/// What happens when no command arrives within `timeout_s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnTimeout {
    /// The run ends `failed`, with the reason.
    #[default]
    Fail,
    /// The last command stays in force (zero thrust and fins before the first) and a
    /// `command_held` event is recorded.
    Hold,
}

/// `"control": {"kind": "external", ...}` (contract).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct External {
    /// `actuators` (default) or `autopilot`.
    #[serde(default)]
    pub level: Level,
    /// Control period [s], a whole multiple of `dt_s`; commands hold in between. Absent: `dt_s`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period_s: Option<f64>,
    /// Wall-clock time to wait for each command [s], in (0, 3600]. Default 10.
    #[serde(default = "default_timeout_s")]
    pub timeout_s: f64,
    /// `fail` (default) or `hold`.
    #[serde(default)]
    pub on_timeout: OnTimeout,
    /// Service sessions: wall-clock time for a controller to attach once the session runs
    /// [s], in (0, 3600]; a session none attaches to ends `failed` (whatever `on_timeout`
    /// says). Default 60. The CLI starts its controller itself and ignores it.
    #[serde(default = "default_attach_timeout_s")]
    pub attach_timeout_s: f64,
    /// Autopilot gains (level `autopilot`); every one has a documented default.
    #[serde(default, skip_serializing_if = "is_default_gains")]
    pub autopilot: AutopilotGains,
}

fn default_timeout_s() -> f64 {
    10.0
}

fn default_attach_timeout_s() -> f64 {
    60.0
}

fn is_default_gains(g: &AutopilotGains) -> bool {
    *g == AutopilotGains::default()
}

impl External {
    /// Steps per control period for integration step `dt_s` (validated: a whole multiple).
    pub fn period_steps(&self, dt_s: f64) -> u64 {
        self.period_s.map_or(1, |p| ((p / dt_s).round() as u64).max(1))
    }
}

/// `"control": {"kind": "autopilot", "schedule": [...]}` (contract): set-points from a
/// schedule, no external process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotSchedule {
    /// Entries by non-decreasing `from_s`; for every vehicle, the first entry that addresses
    /// it starts at 0.
    pub schedule: Vec<SetpointEntry>,
    /// Autopilot gains; every one has a documented default.
    #[serde(default, skip_serializing_if = "is_default_gains")]
    pub autopilot: AutopilotGains,
}

/// Set-points held from `from_s` until the next entry for the same vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetpointEntry {
    /// Start of this entry [s].
    pub from_s: f64,
    /// The vehicle it addresses (index in `vehicles`); absent: every vehicle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<usize>,
    /// Speed through the water [m/s].
    pub speed_mps: f64,
    /// Depth [m] (one of `depth_m`, `pitch_deg`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_m: Option<f64>,
    /// Pitch [deg], positive nose up (one of `depth_m`, `pitch_deg`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pitch_deg: Option<f64>,
    /// Heading [deg] from north, clockwise (one of `heading_deg`, `yaw_rate_dps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// Yaw rate [deg/s], positive clockwise seen from above (one of `heading_deg`,
    /// `yaw_rate_dps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_rate_dps: Option<f64>,
}

impl SetpointEntry {
    /// The set-point, or the field that is wrong and why (both or neither of a pair, a value
    /// out of range).
    pub fn setpoint(&self) -> Result<Setpoint, (&'static str, String)> {
        let vertical = match (self.depth_m, self.pitch_deg) {
            (Some(d), None) => Vertical::DepthM(d),
            (None, Some(p)) => Vertical::PitchRad(p.to_radians()),
            (Some(_), Some(_)) => {
                return Err(("pitch_deg", "give depth_m or pitch_deg, not both".into()));
            }
            (None, None) => return Err(("depth_m", "give one of depth_m, pitch_deg".into())),
        };
        let lateral = match (self.heading_deg, self.yaw_rate_dps) {
            (Some(h), None) => Lateral::HeadingRad(h.to_radians()),
            (None, Some(r)) => Lateral::YawRateRadps(r.to_radians()),
            (Some(_), Some(_)) => {
                return Err(("yaw_rate_dps", "give heading_deg or yaw_rate_dps, not both".into()));
            }
            (None, None) => {
                return Err(("heading_deg", "give one of heading_deg, yaw_rate_dps".into()));
            }
        };
        let sp = Setpoint { speed_mps: self.speed_mps, vertical, lateral };
        // Range messages name the document's fields (degrees), not the protocol's.
        check_setpoint(&sp).map_err(|(field, message)| (document_field(field), message))?;
        Ok(sp)
    }
}

/// The schedule field for a protocol field name of [`check_setpoint`].
fn document_field(protocol: &'static str) -> &'static str {
    match protocol {
        "pitch_rad" => "pitch_deg",
        "heading_rad" => "heading_deg",
        "yaw_rate_radps" => "yaw_rate_dps",
        other => other,
    }
}

impl AutopilotSchedule {
    /// Vehicle `i`'s set-point at `t_s`: its last entry (addressed to it or to all) that has
    /// started. Validation makes sure one has.
    pub fn setpoint_at(&self, i: usize, t_s: f64) -> Option<Setpoint> {
        self.schedule
            .iter()
            .rfind(|e| e.vehicle.is_none_or(|v| v == i) && super::starts_by(e.from_s, t_s))
            .and_then(|e| e.setpoint().ok())
    }
}

/// A set-point as the trajectory's set-point columns: (speed [m/s], depth [m], pitch [rad],
/// heading [rad], yaw rate [rad/s]), NaN for the one of each pair not in use.
pub fn setpoint_columns(sp: &Setpoint) -> [f64; 5] {
    let (depth, pitch) = match sp.vertical {
        Vertical::DepthM(d) => (d, f64::NAN),
        Vertical::PitchRad(p) => (f64::NAN, p),
    };
    let (heading, yaw_rate) = match sp.lateral {
        Lateral::HeadingRad(h) => (h, f64::NAN),
        Lateral::YawRateRadps(r) => (f64::NAN, r),
    };
    [sp.speed_mps, depth, pitch, heading, yaw_rate]
}

/// One vehicle's part of a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleCommand {
    /// Level `actuators`: thrust and fin angles (before the model's limits).
    Actuators(Actuators),
    /// Level `autopilot`: set-points.
    Setpoint(Setpoint),
}

/// A command refused by the core: the path of the offending field inside the command message
/// (`vehicles[2].depth_m`) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{path}: {message}")]
pub struct CommandError {
    /// JSON path inside the `command` message.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

impl CommandError {
    /// An error at `path`.
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self { path: path.into(), message: message.into() }
    }
}

/// Checks one vehicle's command against `level`: the right kind, every number finite, a
/// set-point in range. `i` is the vehicle's index, for the path.
pub fn check_command(level: Level, i: usize, command: &VehicleCommand) -> Result<(), CommandError> {
    let at = |field: &str| format!("vehicles[{i}].{field}");
    match (level, command) {
        (Level::Actuators, VehicleCommand::Actuators(a)) => {
            for (field, value) in
                [("thrust_n", a.thrust_n), ("stern_rad", a.stern_rad), ("rudder_rad", a.rudder_rad)]
            {
                if !value.is_finite() {
                    return Err(CommandError::new(at(field), "must be a finite number"));
                }
            }
            Ok(())
        }
        (Level::Autopilot, VehicleCommand::Setpoint(sp)) => {
            check_setpoint(sp).map_err(|(field, message)| CommandError::new(at(field), message))
        }
        (Level::Actuators, VehicleCommand::Setpoint(_)) => Err(CommandError::new(
            format!("vehicles[{i}]"),
            "level is `actuators`: expected thrust_n, stern_rad, rudder_rad",
        )),
        (Level::Autopilot, VehicleCommand::Actuators(_)) => Err(CommandError::new(
            format!("vehicles[{i}]"),
            "level is `autopilot`: expected speed_mps, depth_m or pitch_rad, heading_rad or \
             yaw_rate_radps",
        )),
    }
}
