//! The store's own formats for what it keeps as JSON text: a run's summary, its events and a
//! sweep's result rows. Each record is mapped to and from the core's type field by field, so a
//! change to the core cannot change what is stored without a change here; and each carries a
//! format version, `"v"`, so that a later build can read what an earlier one wrote.
//!
//! Version 1 is the JSON this service stored before records had a version, plus `"v": 1`: a
//! text without `"v"` (written by an older build) reads as version 1. A version this build
//! does not know is refused as [`StoreError::Corrupt`] naming it. The cluster's messages carry
//! the same records (`cluster::codec`).

use super::StoreError;
use crate::sim::control::{Lateral, Setpoint, VehicleCommand, Vertical};
use crate::sim::model::Actuators;
use crate::sim::sweep::{VariantOutcome, VariantStatus};
use crate::sim::world::{
    Actuator, CommandRecord, Event, EventKind, FinalState, FormationSummary, LinkSummary,
    OperatorRecord, RateFit, Summary, VehicleSummary,
};
use serde::{Deserialize, Serialize};

/// The format version this build writes (and the only one it reads).
pub const FORMAT_VERSION: u32 = 1;

fn version_1() -> u32 {
    1
}

/// Just the version of a stored text, whatever else it holds (absent: 1).
#[derive(Deserialize)]
struct Version {
    #[serde(default = "version_1")]
    v: u32,
}

/// Parses `text` as a `T` of the current version; `what` names it in errors.
fn parse<'a, T: Deserialize<'a>>(text: &'a str, what: &str) -> Result<T, StoreError> {
    let corrupt = |e: serde_json::Error| StoreError::Corrupt(format!("stored {what}: {e}"));
    let v = serde_json::from_str::<Version>(text).map_err(corrupt)?.v;
    if v != FORMAT_VERSION {
        return Err(StoreError::Corrupt(format!(
            "stored {what} has format version {v}; this build reads version {FORMAT_VERSION}"
        )));
    }
    serde_json::from_str(text).map_err(corrupt)
}

fn write(value: &impl Serialize) -> String {
    // These records hold no maps with non-string keys: serializing cannot fail.
    serde_json::to_string(value).unwrap_or_default()
}

// ---------------------------------------------------------------------------------------------
// Summary
// ---------------------------------------------------------------------------------------------

/// A run's summary as stored (`sessions.summary_json`) and sent in a cluster's `end` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SummaryRecord {
    /// Format version.
    #[serde(default = "version_1")]
    pub v: u32,
    scenario: String,
    steps: u64,
    simulated_s: f64,
    any_fin_saturated: bool,
    vehicles: Vec<VehicleRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    lambda_per_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    v2_rate: Option<RateFitRecord>,
    /// Packets sent and lost over the acoustic link; absent without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    link: Option<[u64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct VehicleRecord {
    vehicle: usize,
    final_state: FinalStateRecord,
    fin_saturated: bool,
    stern_saturated_s: f64,
    rudder_saturated_s: f64,
    thrust_saturated_s: f64,
    peak_speed_mps: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    formation: Option<FormationRecord>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FinalStateRecord {
    position_m: [f64; 3],
    attitude_rad: [f64; 3],
    velocity_mps: [f64; 3],
    rates_radps: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FormationRecord {
    converged_s: Option<f64>,
    reconverged_s: Vec<Option<f64>>,
    final_range_error_m: f64,
    final_u_le_mps: f64,
    final_theta_le_rad: f64,
    final_psi_le_rad: f64,
    final_e_q_radps: f64,
    final_e_r_radps: f64,
    /// `null` for an obstacle never in the water (an operator's, added after the end).
    min_clearance_m: Vec<Option<f64>>,
    collided: bool,
    u_d_clamped_s: f64,
    trapped: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    trapped_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    surfaced_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rejoined_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    recalled_s: Option<f64>,
    v2_rate: Option<RateFitRecord>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct RateFitRecord {
    rate_per_s: f64,
    from_s: f64,
    to_s: f64,
    samples: usize,
}

impl From<&Summary> for SummaryRecord {
    fn from(s: &Summary) -> Self {
        Self {
            v: FORMAT_VERSION,
            scenario: s.scenario.clone(),
            steps: s.steps,
            simulated_s: s.simulated_s,
            any_fin_saturated: s.any_fin_saturated,
            vehicles: s.vehicles.iter().map(VehicleRecord::from).collect(),
            lambda_per_s: s.lambda_per_s,
            v2_rate: s.v2_rate.as_ref().map(RateFitRecord::from),
            link: s.link.map(|l| [l.packets_sent, l.packets_lost]),
        }
    }
}

impl From<SummaryRecord> for Summary {
    fn from(r: SummaryRecord) -> Self {
        Self {
            scenario: r.scenario,
            steps: r.steps,
            simulated_s: r.simulated_s,
            any_fin_saturated: r.any_fin_saturated,
            vehicles: r.vehicles.into_iter().map(Into::into).collect(),
            lambda_per_s: r.lambda_per_s,
            v2_rate: r.v2_rate.map(Into::into),
            link: r
                .link
                .map(|[packets_sent, packets_lost]| LinkSummary { packets_sent, packets_lost }),
        }
    }
}

impl From<&VehicleSummary> for VehicleRecord {
    fn from(v: &VehicleSummary) -> Self {
        let f = &v.final_state;
        Self {
            vehicle: v.vehicle,
            final_state: FinalStateRecord {
                position_m: f.position_m,
                attitude_rad: f.attitude_rad,
                velocity_mps: f.velocity_mps,
                rates_radps: f.rates_radps,
            },
            fin_saturated: v.fin_saturated,
            stern_saturated_s: v.stern_saturated_s,
            rudder_saturated_s: v.rudder_saturated_s,
            thrust_saturated_s: v.thrust_saturated_s,
            peak_speed_mps: v.peak_speed_mps,
            formation: v.formation.as_ref().map(FormationRecord::from),
        }
    }
}

impl From<VehicleRecord> for VehicleSummary {
    fn from(r: VehicleRecord) -> Self {
        let f = r.final_state;
        Self {
            vehicle: r.vehicle,
            final_state: FinalState {
                position_m: f.position_m,
                attitude_rad: f.attitude_rad,
                velocity_mps: f.velocity_mps,
                rates_radps: f.rates_radps,
            },
            fin_saturated: r.fin_saturated,
            stern_saturated_s: r.stern_saturated_s,
            rudder_saturated_s: r.rudder_saturated_s,
            thrust_saturated_s: r.thrust_saturated_s,
            peak_speed_mps: r.peak_speed_mps,
            formation: r.formation.map(Into::into),
        }
    }
}

impl From<&FormationSummary> for FormationRecord {
    fn from(f: &FormationSummary) -> Self {
        Self {
            converged_s: f.converged_s,
            reconverged_s: f.reconverged_s.clone(),
            final_range_error_m: f.final_range_error_m,
            final_u_le_mps: f.final_u_le_mps,
            final_theta_le_rad: f.final_theta_le_rad,
            final_psi_le_rad: f.final_psi_le_rad,
            final_e_q_radps: f.final_e_q_radps,
            final_e_r_radps: f.final_e_r_radps,
            min_clearance_m: f
                .min_clearance_m
                .iter()
                .map(|c| c.is_finite().then_some(*c))
                .collect(),
            collided: f.collided,
            u_d_clamped_s: f.u_d_clamped_s,
            trapped: f.trapped,
            trapped_s: f.trapped_s,
            surfaced_s: f.surfaced_s,
            rejoined_s: f.rejoined_s,
            recalled_s: f.recalled_s,
            v2_rate: f.v2_rate.as_ref().map(RateFitRecord::from),
        }
    }
}

impl From<FormationRecord> for FormationSummary {
    fn from(r: FormationRecord) -> Self {
        Self {
            converged_s: r.converged_s,
            reconverged_s: r.reconverged_s,
            final_range_error_m: r.final_range_error_m,
            final_u_le_mps: r.final_u_le_mps,
            final_theta_le_rad: r.final_theta_le_rad,
            final_psi_le_rad: r.final_psi_le_rad,
            final_e_q_radps: r.final_e_q_radps,
            final_e_r_radps: r.final_e_r_radps,
            min_clearance_m: r.min_clearance_m.iter().map(|c| c.unwrap_or(f64::INFINITY)).collect(),
            collided: r.collided,
            u_d_clamped_s: r.u_d_clamped_s,
            trapped: r.trapped,
            trapped_s: r.trapped_s,
            surfaced_s: r.surfaced_s,
            rejoined_s: r.rejoined_s,
            recalled_s: r.recalled_s,
            v2_rate: r.v2_rate.map(Into::into),
        }
    }
}

impl From<&RateFit> for RateFitRecord {
    fn from(r: &RateFit) -> Self {
        Self { rate_per_s: r.rate_per_s, from_s: r.from_s, to_s: r.to_s, samples: r.samples }
    }
}

impl From<RateFitRecord> for RateFit {
    fn from(r: RateFitRecord) -> Self {
        Self { rate_per_s: r.rate_per_s, from_s: r.from_s, to_s: r.to_s, samples: r.samples }
    }
}

/// `summary` as the store keeps it.
pub fn summary_json(summary: &Summary) -> String {
    write(&SummaryRecord::from(summary))
}

/// A stored summary.
pub fn summary_from_json(text: &str) -> Result<Summary, StoreError> {
    parse::<SummaryRecord>(text, "summary").map(Into::into)
}

impl SummaryRecord {
    /// The summary, if this build reads the record's version.
    pub fn into_summary(self) -> Result<Summary, StoreError> {
        if self.v != FORMAT_VERSION {
            return Err(StoreError::Corrupt(format!(
                "summary has format version {}; this build reads version {FORMAT_VERSION}",
                self.v
            )));
        }
        Ok(self.into())
    }
}

// ---------------------------------------------------------------------------------------------
// Events
// ---------------------------------------------------------------------------------------------

/// A run's events as stored (`runs.events_json`) and sent in a cluster's batch:
/// `{"v": 1, "events": [...]}` (an older build wrote the bare array).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct EventsRecord {
    v: u32,
    events: Vec<EventRecord>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct EventRecord {
    step: u64,
    t_s: f64,
    vehicle: usize,
    #[serde(flatten)]
    kind: EventKindRecord,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum EventKindRecord {
    SaturationStart {
        actuator: ActuatorRecord,
    },
    SaturationEnd {
        actuator: ActuatorRecord,
    },
    ObstacleDetected {
        obstacle: usize,
    },
    CollisionStart,
    CollisionEnd,
    ClampStart,
    ClampEnd,
    Trapped,
    Surfaced,
    Rejoined,
    CommandHeld,
    PacketLost,
    ControllerLog {
        log: String,
    },
    /// An operator's command, in the contract's JSON form (`docs/contracts.md`).
    Operator {
        seq: u64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        obstacle: Option<usize>,
        command: serde_json::Value,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum ActuatorRecord {
    Thrust,
    Stern,
    Rudder,
}

impl From<&Event> for EventRecord {
    fn from(e: &Event) -> Self {
        use EventKind as K;
        let kind = match &e.kind {
            K::SaturationStart { actuator } => {
                EventKindRecord::SaturationStart { actuator: (*actuator).into() }
            }
            K::SaturationEnd { actuator } => {
                EventKindRecord::SaturationEnd { actuator: (*actuator).into() }
            }
            K::ObstacleDetected { obstacle } => {
                EventKindRecord::ObstacleDetected { obstacle: *obstacle }
            }
            K::CollisionStart => EventKindRecord::CollisionStart,
            K::CollisionEnd => EventKindRecord::CollisionEnd,
            K::ClampStart => EventKindRecord::ClampStart,
            K::ClampEnd => EventKindRecord::ClampEnd,
            K::Trapped => EventKindRecord::Trapped,
            K::Surfaced => EventKindRecord::Surfaced,
            K::Rejoined => EventKindRecord::Rejoined,
            K::CommandHeld => EventKindRecord::CommandHeld,
            K::PacketLost => EventKindRecord::PacketLost,
            K::ControllerLog { log } => EventKindRecord::ControllerLog { log: log.clone() },
            K::Operator { seq, obstacle, command } => EventKindRecord::Operator {
                seq: *seq,
                obstacle: *obstacle,
                command: serde_json::to_value(command).unwrap_or_default(),
            },
        };
        Self { step: e.step, t_s: e.t_s, vehicle: e.vehicle, kind }
    }
}

impl TryFrom<EventRecord> for Event {
    type Error = StoreError;

    fn try_from(r: EventRecord) -> Result<Self, StoreError> {
        use EventKindRecord as R;
        let kind = match r.kind {
            R::SaturationStart { actuator } => {
                EventKind::SaturationStart { actuator: actuator.into() }
            }
            R::SaturationEnd { actuator } => EventKind::SaturationEnd { actuator: actuator.into() },
            R::ObstacleDetected { obstacle } => EventKind::ObstacleDetected { obstacle },
            R::CollisionStart => EventKind::CollisionStart,
            R::CollisionEnd => EventKind::CollisionEnd,
            R::ClampStart => EventKind::ClampStart,
            R::ClampEnd => EventKind::ClampEnd,
            R::Trapped => EventKind::Trapped,
            R::Surfaced => EventKind::Surfaced,
            R::Rejoined => EventKind::Rejoined,
            R::CommandHeld => EventKind::CommandHeld,
            R::PacketLost => EventKind::PacketLost,
            R::ControllerLog { log } => EventKind::ControllerLog { log },
            R::Operator { seq, obstacle, command } => EventKind::Operator {
                seq,
                obstacle,
                command: serde_json::from_value(command)
                    .map_err(|e| StoreError::Corrupt(format!("stored operator event: {e}")))?,
            },
        };
        Ok(Self { step: r.step, t_s: r.t_s, vehicle: r.vehicle, kind })
    }
}

impl From<Actuator> for ActuatorRecord {
    fn from(a: Actuator) -> Self {
        match a {
            Actuator::Thrust => Self::Thrust,
            Actuator::Stern => Self::Stern,
            Actuator::Rudder => Self::Rudder,
        }
    }
}

impl From<ActuatorRecord> for Actuator {
    fn from(a: ActuatorRecord) -> Self {
        match a {
            ActuatorRecord::Thrust => Self::Thrust,
            ActuatorRecord::Stern => Self::Stern,
            ActuatorRecord::Rudder => Self::Rudder,
        }
    }
}

/// `events` as the store keeps them.
pub fn events_json<'a>(events: impl IntoIterator<Item = &'a Event>) -> String {
    let events = events.into_iter().map(EventRecord::from).collect();
    write(&EventsRecord { v: FORMAT_VERSION, events })
}

/// Stored events (either form: the versioned object, or an older build's bare array).
pub fn events_from_json(text: &str) -> Result<Vec<Event>, StoreError> {
    let records: Vec<EventRecord> = if text.trim_start().starts_with('[') {
        serde_json::from_str(text)
            .map_err(|e| StoreError::Corrupt(format!("stored events: {e}")))?
    } else {
        parse::<EventsRecord>(text, "events")?.events
    };
    records.into_iter().map(Event::try_from).collect()
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct OperatorCommandRecord {
    seq: u64,
    step: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    obstacle: Option<usize>,
    /// The contract's JSON form of the command.
    command: serde_json::Value,
}

/// One operator command as the store keeps it (a row per command, written when it is taken).
pub fn operator_record_json(r: &OperatorRecord) -> String {
    write(&OperatorCommandRecord {
        seq: r.seq,
        step: r.step,
        obstacle: r.obstacle,
        command: serde_json::to_value(&r.command).unwrap_or_default(),
    })
}

/// A stored operator command.
pub fn operator_record_from_json(text: &str) -> Result<OperatorRecord, StoreError> {
    let r: OperatorCommandRecord = serde_json::from_str(text)
        .map_err(|e| StoreError::Corrupt(format!("stored operator command: {e}")))?;
    Ok(OperatorRecord {
        seq: r.seq,
        step: r.step,
        obstacle: r.obstacle,
        command: serde_json::from_value(r.command)
            .map_err(|e| StoreError::Corrupt(format!("stored operator command: {e}")))?,
    })
}

// ---------------------------------------------------------------------------------------------
// Sweep rows
// ---------------------------------------------------------------------------------------------

/// A sweep's result row as stored (`sweep_rows.row_json`): values and metrics by position, in
/// the sweep's column and metric order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RowRecord {
    #[serde(default = "version_1")]
    v: u32,
    variant: u64,
    values: Vec<f64>,
    status: RowStatusRecord,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
    metrics: Vec<Option<f64>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum RowStatusRecord {
    Completed,
    Failed,
    Invalid,
}

/// `row` as the store keeps it.
pub fn row_json(row: &VariantOutcome) -> String {
    write(&RowRecord {
        v: FORMAT_VERSION,
        variant: row.variant,
        values: row.values.clone(),
        status: match row.status {
            VariantStatus::Completed => RowStatusRecord::Completed,
            VariantStatus::Failed => RowStatusRecord::Failed,
            VariantStatus::Invalid => RowStatusRecord::Invalid,
        },
        reason: row.reason.clone(),
        metrics: row.metrics.clone(),
    })
}

/// A stored row.
pub fn row_from_json(text: &str) -> Result<VariantOutcome, StoreError> {
    let r: RowRecord = parse(text, "sweep row")?;
    Ok(VariantOutcome {
        variant: r.variant,
        values: r.values,
        status: match r.status {
            RowStatusRecord::Completed => VariantStatus::Completed,
            RowStatusRecord::Failed => VariantStatus::Failed,
            RowStatusRecord::Invalid => VariantStatus::Invalid,
        },
        reason: r.reason,
        metrics: r.metrics,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::{Limits, preset};
    use crate::sim::world::World;

    /// A short formation run: its summary and events (clamp and saturation among them).
    fn run() -> (Summary, Vec<Event>) {
        let mut s = preset("paper-fig1").expect("preset");
        s.duration_s = 3.0;
        let mut world = World::new(&s, &Limits::default()).expect("world");
        let mut events = world.events().to_vec();
        while !world.is_done() {
            world.step().expect("step");
            events.extend(world.events().iter().cloned());
        }
        (world.summary(), events)
    }

    #[test]
    fn records_round_trip_and_carry_their_version() {
        let (summary, events) = run();
        assert!(!events.is_empty());
        let text = summary_json(&summary);
        assert!(text.starts_with(r#"{"v":1,"scenario":"paper-fig1","#), "{text}");
        assert_eq!(summary_from_json(&text).unwrap(), summary);
        let text = events_json(&events);
        assert!(text.starts_with(r#"{"v":1,"events":[{"step":0,"#), "{text}");
        assert_eq!(events_from_json(&text).unwrap(), events);
        let row = VariantOutcome {
            variant: 7,
            values: vec![1.5, -2.0],
            status: VariantStatus::Failed,
            reason: Some("diverged".into()),
            metrics: vec![Some(3.0), None],
        };
        let text = row_json(&row);
        assert_eq!(
            text,
            r#"{"v":1,"variant":7,"values":[1.5,-2.0],"status":"failed","reason":"diverged","metrics":[3.0,null]}"#
        );
        assert_eq!(row_from_json(&text).unwrap(), row);
    }

    #[test]
    fn a_text_without_a_version_is_version_1_and_a_newer_one_is_refused() {
        let (summary, events) = run();
        let unversioned = summary_json(&summary).replacen(r#""v":1,"#, "", 1);
        assert_eq!(summary_from_json(&unversioned).unwrap(), summary);
        let newer = summary_json(&summary).replacen(r#""v":1,"#, r#""v":2,"#, 1);
        let err = summary_from_json(&newer).unwrap_err().to_string();
        assert!(err.contains("format version 2"), "{err}");

        // An older build stored the bare array; an empty run stored `[]`.
        let bare = events_json(&events).replacen(r#"{"v":1,"events":"#, "", 1);
        let bare = bare.strip_suffix('}').unwrap();
        assert_eq!(events_from_json(bare).unwrap(), events);
        assert_eq!(events_from_json("[]").unwrap(), Vec::new());
        let err = events_from_json(r#"{"v":3,"events":[]}"#).unwrap_err().to_string();
        assert!(err.contains("format version 3"), "{err}");

        let old_row = r#"{"variant":2,"values":[-1.0],"status":"invalid","reason":"duration_s: expected a finite number > 0, got -1","metrics":[null]}"#;
        let row = row_from_json(old_row).unwrap();
        assert_eq!((row.variant, row.status, row.metrics), (2, VariantStatus::Invalid, vec![None]));
        assert!(row_from_json(r#"{"v":9,"variant":0}"#).is_err());
    }
}

// ---------------------------------------------------------------------------------------------
// Command log
// ---------------------------------------------------------------------------------------------

/// An external-control run's command log as stored (`session_commands.body`): what a replay
/// feeds back. Floats round-trip exactly (`serde_json`'s `float_roundtrip`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CommandLogRecord {
    #[serde(default = "version_1")]
    v: u32,
    commands: Vec<CommandRecordRow>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CommandRecordRow {
    step: u64,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    held: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    log: Option<String>,
    vehicles: Vec<VehicleCommandRecord>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum VehicleCommandRecord {
    Actuators {
        thrust_n: f64,
        stern_rad: f64,
        rudder_rad: f64,
    },
    Setpoint {
        speed_mps: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        depth_m: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pitch_rad: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        heading_rad: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        yaw_rate_radps: Option<f64>,
    },
}

impl From<&VehicleCommand> for VehicleCommandRecord {
    fn from(c: &VehicleCommand) -> Self {
        match c {
            VehicleCommand::Actuators(a) => Self::Actuators {
                thrust_n: a.thrust_n,
                stern_rad: a.stern_rad,
                rudder_rad: a.rudder_rad,
            },
            VehicleCommand::Setpoint(sp) => {
                let (depth_m, pitch_rad) = match sp.vertical {
                    Vertical::DepthM(d) => (Some(d), None),
                    Vertical::PitchRad(p) => (None, Some(p)),
                };
                let (heading_rad, yaw_rate_radps) = match sp.lateral {
                    Lateral::HeadingRad(h) => (Some(h), None),
                    Lateral::YawRateRadps(r) => (None, Some(r)),
                };
                Self::Setpoint {
                    speed_mps: sp.speed_mps,
                    depth_m,
                    pitch_rad,
                    heading_rad,
                    yaw_rate_radps,
                }
            }
        }
    }
}

impl TryFrom<VehicleCommandRecord> for VehicleCommand {
    type Error = StoreError;

    fn try_from(r: VehicleCommandRecord) -> Result<Self, StoreError> {
        let corrupt = |what: &str| StoreError::Corrupt(format!("stored command log: {what}"));
        Ok(match r {
            VehicleCommandRecord::Actuators { thrust_n, stern_rad, rudder_rad } => {
                Self::Actuators(Actuators { thrust_n, stern_rad, rudder_rad })
            }
            VehicleCommandRecord::Setpoint {
                speed_mps,
                depth_m,
                pitch_rad,
                heading_rad,
                yaw_rate_radps,
            } => {
                let vertical = match (depth_m, pitch_rad) {
                    (Some(d), None) => Vertical::DepthM(d),
                    (None, Some(p)) => Vertical::PitchRad(p),
                    _ => return Err(corrupt("a set-point needs one of depth_m, pitch_rad")),
                };
                let lateral = match (heading_rad, yaw_rate_radps) {
                    (Some(h), None) => Lateral::HeadingRad(h),
                    (None, Some(r)) => Lateral::YawRateRadps(r),
                    _ => {
                        return Err(corrupt(
                            "a set-point needs one of heading_rad, yaw_rate_radps",
                        ));
                    }
                };
                Self::Setpoint(Setpoint { speed_mps, vertical, lateral })
            }
        })
    }
}

/// A command log as the store keeps it.
pub fn commands_json(records: &[CommandRecord]) -> String {
    let commands = records
        .iter()
        .map(|r| CommandRecordRow {
            step: r.step,
            held: r.held,
            log: r.log.clone(),
            vehicles: r.vehicles.iter().map(Into::into).collect(),
        })
        .collect();
    write(&CommandLogRecord { v: FORMAT_VERSION, commands })
}

/// A stored command log.
pub fn commands_from_json(text: &str) -> Result<Vec<CommandRecord>, StoreError> {
    parse::<CommandLogRecord>(text, "command log")?
        .commands
        .into_iter()
        .map(|row| {
            Ok(CommandRecord {
                step: row.step,
                held: row.held,
                log: row.log,
                vehicles: row
                    .vehicles
                    .into_iter()
                    .map(VehicleCommand::try_from)
                    .collect::<Result<_, _>>()?,
            })
        })
        .collect()
}
