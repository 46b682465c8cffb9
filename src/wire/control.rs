//! The external-controller protocol: JSON objects with a `type`, one per line over a child's
//! stdin/stdout and one per text message over `GET /api/v1/sessions/{id}/control`. The same
//! bytes either way; `api/README.md` ("External controllers") documents a whole exchange.
//!
//! Server → controller: `hello`, then one `observation` per control period, `error` for a
//! refused command, `end`. Controller → server: `command`. A command log (what a replay feeds
//! back) is JSON lines of [`CommandLine`]: floats print shortest-round-trip and parse exactly
//! (`serde_json`'s `float_roundtrip`), so a replay applies the very same bits.

use crate::sim::control::{CommandError, Lateral, Level, Setpoint, VehicleCommand, Vertical};
use crate::sim::model::Actuators;
use crate::sim::scenario::Scenario;
use crate::sim::world::{CommandRecord, Observation};
use serde::{Deserialize, Serialize};

/// Longest controller message accepted [bytes] (a 64-vehicle command with a log is ~10 KiB).
pub const MAX_CONTROL_MESSAGE_BYTES: usize = 1 << 20;

/// Longest `log` object, as compact JSON [bytes]: logs are stored as events.
pub const MAX_LOG_BYTES: usize = 4096;

/// `hello`: the first message to a controller.
#[derive(Debug, Serialize)]
pub struct Hello<'a> {
    /// `"hello"`.
    #[serde(rename = "type")]
    pub kind: &'static str,
    /// The session's id; `null` from the CLI.
    pub session: Option<String>,
    /// Number of vehicles.
    pub n_vehicles: usize,
    /// Integration step [s].
    pub dt_s: f64,
    /// Control period [s].
    pub period_s: f64,
    /// `actuators` or `autopilot`.
    pub level: Level,
    /// The scenario document.
    pub scenario: &'a Scenario,
}

impl<'a> Hello<'a> {
    /// The hello for `scenario` (under external control: `level` and `period_s` from it).
    pub fn new(session: Option<String>, scenario: &'a Scenario) -> Self {
        let (level, period_s) = match &scenario.control {
            crate::sim::control::Control::External(e) => {
                (e.level, e.period_s.unwrap_or(scenario.dt_s))
            }
            _ => (Level::Actuators, scenario.dt_s),
        };
        Self {
            kind: "hello",
            session,
            n_vehicles: scenario.vehicles.len(),
            dt_s: scenario.dt_s,
            period_s,
            level,
            scenario,
        }
    }
}

/// `observation`.
#[derive(Debug, Serialize)]
struct ObservationMessage {
    #[serde(rename = "type")]
    kind: &'static str,
    step: u64,
    t_s: f64,
    vehicles: Vec<VehicleObservation>,
}

#[derive(Debug, Serialize)]
struct VehicleObservation {
    position_m: [f64; 3],
    attitude_rad: [f64; 3],
    velocity_mps: [f64; 3],
    #[serde(skip_serializing_if = "Option::is_none")]
    velocity_water_mps: Option<[f64; 3]>,
    rates_radps: [f64; 3],
    leader: Option<Leader>,
    detections: Vec<Detection>,
}

#[derive(Debug, Serialize)]
struct Leader {
    position_m: [f64; 3],
    velocity_mps: [f64; 3],
    attitude_rad: [f64; 3],
    age_s: f64,
}

#[derive(Debug, Serialize)]
struct Detection {
    obstacle: usize,
    point_m: [f64; 3],
    range_m: f64,
}

/// The `observation` message for `obs`, as one line of JSON (no newline).
pub fn observation_json(obs: &Observation) -> String {
    let vehicles = obs
        .vehicles
        .iter()
        .map(|v| VehicleObservation {
            position_m: v.position_m,
            attitude_rad: v.attitude_rad,
            velocity_mps: v.velocity_mps,
            velocity_water_mps: v.velocity_water_mps,
            rates_radps: v.rates_radps,
            leader: v.leader.map(|l| Leader {
                position_m: l.position_m,
                velocity_mps: l.velocity_mps,
                attitude_rad: l.attitude_rad,
                age_s: l.age_s,
            }),
            detections: v
                .detections
                .iter()
                .map(|d| Detection { obstacle: d.obstacle, point_m: d.point_m, range_m: d.range_m })
                .collect(),
        })
        .collect();
    let msg = ObservationMessage { kind: "observation", step: obs.step, t_s: obs.t_s, vehicles };
    serde_json::to_string(&msg).unwrap_or_default()
}

/// `hello` as one line of JSON.
pub fn hello_json(hello: &Hello<'_>) -> String {
    serde_json::to_string(hello).unwrap_or_default()
}

/// `error`: a refused command (`step` is the step still waiting for one).
pub fn error_json(step: Option<u64>, e: &CommandError) -> String {
    serde_json::json!({"type": "error", "step": step, "path": e.path, "message": e.message})
        .to_string()
}

/// `end`: the run is over (`status` as the session's; `reason` why, if not completed).
pub fn end_json(status: &str, reason: Option<&str>) -> String {
    serde_json::json!({"type": "end", "status": status, "reason": reason}).to_string()
}

/// What a controller sent, once parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct Command {
    /// The step it answers.
    pub step: u64,
    /// Per vehicle.
    pub vehicles: Vec<VehicleCommand>,
    /// Its `log` object as compact JSON.
    pub log: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandBody {
    #[serde(rename = "type")]
    kind: String,
    step: u64,
    vehicles: Vec<serde_json::Value>,
    #[serde(default)]
    log: Option<serde_json::Map<String, serde_json::Value>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ActuatorBody {
    thrust_n: f64,
    stern_rad: f64,
    rudder_rad: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SetpointBody {
    speed_mps: f64,
    #[serde(default)]
    depth_m: Option<f64>,
    #[serde(default)]
    pitch_rad: Option<f64>,
    #[serde(default)]
    heading_rad: Option<f64>,
    #[serde(default)]
    yaw_rate_radps: Option<f64>,
}

fn path_error(prefix: &str, e: serde_path_to_error::Error<serde_json::Error>) -> CommandError {
    let inner = crate::sim::control::format_path(e.path());
    let path = match (prefix.is_empty(), inner.as_str()) {
        (true, _) => inner.clone(),
        (false, "(root)") => prefix.to_string(),
        (false, _) => format!("{prefix}.{inner}"),
    };
    CommandError::new(path, e.into_inner().to_string())
}

/// Parses a `command` message for a run of `n_vehicles` at `level`. Checks the shape (every
/// field known, the right ones for the level, no pair given twice); the world checks the
/// values (finite, in range) and the step.
pub fn parse_command(text: &str, level: Level, n_vehicles: usize) -> Result<Command, CommandError> {
    if text.len() > MAX_CONTROL_MESSAGE_BYTES {
        return Err(CommandError::new(
            "(root)",
            format!("message of {} bytes exceeds {MAX_CONTROL_MESSAGE_BYTES}", text.len()),
        ));
    }
    let de = &mut serde_json::Deserializer::from_str(text);
    let body: CommandBody = serde_path_to_error::deserialize(de).map_err(|e| path_error("", e))?;
    if body.kind != "command" {
        return Err(CommandError::new("type", format!("expected `command`, got `{}`", body.kind)));
    }
    if body.vehicles.len() != n_vehicles {
        return Err(CommandError::new(
            "vehicles",
            format!("expected {n_vehicles} vehicles, got {}", body.vehicles.len()),
        ));
    }
    let mut vehicles = Vec::with_capacity(n_vehicles);
    for (i, v) in body.vehicles.into_iter().enumerate() {
        let prefix = format!("vehicles[{i}]");
        vehicles.push(vehicle_command(v, level, &prefix)?);
    }
    let log = match body.log {
        None => None,
        Some(map) => {
            let text = serde_json::to_string(&map).unwrap_or_default();
            if text.len() > MAX_LOG_BYTES {
                return Err(CommandError::new(
                    "log",
                    format!("{} bytes of log exceed {MAX_LOG_BYTES}", text.len()),
                ));
            }
            Some(text)
        }
    };
    Ok(Command { step: body.step, vehicles, log })
}

fn vehicle_command(
    v: serde_json::Value,
    level: Level,
    prefix: &str,
) -> Result<VehicleCommand, CommandError> {
    match level {
        Level::Actuators => {
            let a: ActuatorBody =
                serde_path_to_error::deserialize(v).map_err(|e| path_error(prefix, e))?;
            Ok(VehicleCommand::Actuators(Actuators {
                thrust_n: a.thrust_n,
                stern_rad: a.stern_rad,
                rudder_rad: a.rudder_rad,
            }))
        }
        Level::Autopilot => {
            let s: SetpointBody =
                serde_path_to_error::deserialize(v).map_err(|e| path_error(prefix, e))?;
            let at = |f: &str| format!("{prefix}.{f}");
            let vertical = match (s.depth_m, s.pitch_rad) {
                (Some(d), None) => Vertical::DepthM(d),
                (None, Some(p)) => Vertical::PitchRad(p),
                (Some(_), Some(_)) => {
                    return Err(CommandError::new(
                        at("pitch_rad"),
                        "give depth_m or pitch_rad, not both",
                    ));
                }
                (None, None) => {
                    return Err(CommandError::new(at("depth_m"), "give one of depth_m, pitch_rad"));
                }
            };
            let lateral = match (s.heading_rad, s.yaw_rate_radps) {
                (Some(h), None) => Lateral::HeadingRad(h),
                (None, Some(r)) => Lateral::YawRateRadps(r),
                (Some(_), Some(_)) => {
                    return Err(CommandError::new(
                        at("yaw_rate_radps"),
                        "give heading_rad or yaw_rate_radps, not both",
                    ));
                }
                (None, None) => {
                    return Err(CommandError::new(
                        at("heading_rad"),
                        "give one of heading_rad, yaw_rate_radps",
                    ));
                }
            };
            Ok(VehicleCommand::Setpoint(Setpoint { speed_mps: s.speed_mps, vertical, lateral }))
        }
    }
}

/// One line of a command log: a [`CommandRecord`] as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandLine {
    /// The step the command was taken at.
    pub step: u64,
    /// Per vehicle: the command's fields as the controller sent them.
    pub vehicles: Vec<serde_json::Map<String, serde_json::Value>>,
    /// Whether the last command was held (no command in time).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub held: bool,
    /// The controller's `log`, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log: Option<serde_json::Value>,
}

fn vehicle_fields(c: &VehicleCommand) -> serde_json::Map<String, serde_json::Value> {
    let mut m = serde_json::Map::new();
    match c {
        VehicleCommand::Actuators(a) => {
            m.insert("thrust_n".into(), a.thrust_n.into());
            m.insert("stern_rad".into(), a.stern_rad.into());
            m.insert("rudder_rad".into(), a.rudder_rad.into());
        }
        VehicleCommand::Setpoint(s) => {
            m.insert("speed_mps".into(), s.speed_mps.into());
            match s.vertical {
                Vertical::DepthM(d) => m.insert("depth_m".into(), d.into()),
                Vertical::PitchRad(p) => m.insert("pitch_rad".into(), p.into()),
            };
            match s.lateral {
                Lateral::HeadingRad(h) => m.insert("heading_rad".into(), h.into()),
                Lateral::YawRateRadps(r) => m.insert("yaw_rate_radps".into(), r.into()),
            };
        }
    }
    m
}

/// A record as one line of JSON (no newline).
pub fn command_line_json(r: &CommandRecord) -> String {
    let line = CommandLine {
        step: r.step,
        vehicles: r.vehicles.iter().map(vehicle_fields).collect(),
        held: r.held,
        log: r.log.as_deref().and_then(|l| serde_json::from_str(l).ok()),
    };
    serde_json::to_string(&line).unwrap_or_default()
}

/// Every record as JSON lines.
pub fn command_log_jsonl(records: &[CommandRecord]) -> String {
    let mut out = String::new();
    for r in records {
        out.push_str(&command_line_json(r));
        out.push('\n');
    }
    out
}

/// Parses a command log (JSON lines) for a run of `n_vehicles` at `level`; the error names
/// the line (from 1).
pub fn parse_command_log(
    text: &str,
    level: Level,
    n_vehicles: usize,
) -> Result<Vec<CommandRecord>, String> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let fail = |e: &dyn std::fmt::Display| format!("line {}: {e}", k + 1);
        let parsed: CommandLine = serde_json::from_str(line).map_err(|e| fail(&e))?;
        if parsed.vehicles.len() != n_vehicles {
            return Err(fail(&format!(
                "{} vehicles, the scenario has {n_vehicles}",
                parsed.vehicles.len()
            )));
        }
        let mut vehicles = Vec::with_capacity(n_vehicles);
        for (i, v) in parsed.vehicles.into_iter().enumerate() {
            let c = vehicle_command(serde_json::Value::Object(v), level, &format!("vehicles[{i}]"))
                .map_err(|e| fail(&e))?;
            vehicles.push(c);
        }
        let log = parsed.log.map(|l| l.to_string());
        out.push(CommandRecord { step: parsed.step, vehicles, held: parsed.held, log });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_names_the_offending_field() {
        let e = parse_command(
            r#"{"type":"command","step":3,"vehicles":[{"thrust_n":1,"stern_rad":0,"rudder":0}]}"#,
            Level::Actuators,
            1,
        )
        .unwrap_err();
        assert!(e.path.starts_with("vehicles[0]"), "{e}");
        let e = parse_command(r#"{"type":"command","step":3,"vehicles":[]}"#, Level::Actuators, 1)
            .unwrap_err();
        assert_eq!(e.path, "vehicles");
        let e = parse_command(
            r#"{"type":"command","step":0,"vehicles":[{"speed_mps":1,"depth_m":5,"pitch_rad":0,"heading_rad":0}]}"#,
            Level::Autopilot,
            1,
        )
        .unwrap_err();
        assert_eq!(e.path, "vehicles[0].pitch_rad");
        assert!(parse_command("{not json", Level::Actuators, 1).is_err());
    }

    /// The log's floats come back with the same bits: a replay applies what was applied.
    #[test]
    fn a_command_log_round_trips_bit_for_bit() {
        let odd = [0.1 + 0.2, 1.0 / 3.0, -2.5e-300, 123456.789e10, f64::MIN_POSITIVE];
        let records: Vec<CommandRecord> = odd
            .iter()
            .enumerate()
            .map(|(k, &x)| CommandRecord {
                step: k as u64 * 10,
                vehicles: vec![VehicleCommand::Actuators(Actuators {
                    thrust_n: x,
                    stern_rad: -x,
                    rudder_rad: x * 7.0,
                })],
                held: k == 2,
                log: (k == 1).then(|| r#"{"a":1}"#.to_string()),
            })
            .collect();
        let text = command_log_jsonl(&records);
        let back = parse_command_log(&text, Level::Actuators, 1).unwrap();
        assert_eq!(back, records);
    }
}
