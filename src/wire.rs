//! Everything the service puts on the wire or takes from it: the WebSocket stream's messages
//! (JSON text and the binary frame encoding), the REST bodies and the problem details. The only
//! place that serializes frames for clients; `api/README.md` documents each message. A run's
//! results (summary, events, sweep rows and statistics) have their own types here
//! (`wire/results.rs`), mapped from the core's: nothing the core derives reaches a client.

pub mod control;
pub(crate) mod controller_link;
mod results;

pub use results::{
    Actuator, Aggregate, Event, EventKind, FinalState, FormationSummary, GridAggregate,
    MetricStats, Named, RateFit, Summary, SweepRow, VariantStatus, VehicleSummary,
};

use crate::engine::SessionView;
use crate::sim::world::{self, FormationFrame, Frame, VehicleFrame};
use serde::{Deserialize, Serialize};
use std::time::SystemTime;
use utoipa::ToSchema;
use uuid::Uuid;

// ---------------------------------------------------------------------------------------------
// Statuses
// ---------------------------------------------------------------------------------------------

/// Where a session is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SessionStatus {
    /// Admitted, waiting for a worker slot.
    Queued,
    /// Being stepped (or paced, or paused).
    Running,
    /// Reached its duration.
    Completed,
    /// Cancelled by a client, deleted, or stopped by a shutdown.
    Cancelled,
    /// Diverged, or the simulation failed.
    Failed,
    /// The server stopped while it ran; `POST .../rerun` runs it again from the start.
    Interrupted,
}

impl From<crate::lifecycle::SessionStatus> for SessionStatus {
    fn from(s: crate::lifecycle::SessionStatus) -> Self {
        use crate::lifecycle::SessionStatus as S;
        match s {
            S::Queued => Self::Queued,
            S::Running => Self::Running,
            S::Completed => Self::Completed,
            S::Cancelled => Self::Cancelled,
            S::Failed => Self::Failed,
            S::Interrupted => Self::Interrupted,
        }
    }
}

impl From<SessionStatus> for crate::lifecycle::SessionStatus {
    fn from(s: SessionStatus) -> Self {
        match s {
            SessionStatus::Queued => Self::Queued,
            SessionStatus::Running => Self::Running,
            SessionStatus::Completed => Self::Completed,
            SessionStatus::Cancelled => Self::Cancelled,
            SessionStatus::Failed => Self::Failed,
            SessionStatus::Interrupted => Self::Interrupted,
        }
    }
}

/// Where a sweep is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SweepStatus {
    /// Admitted; no variant started yet.
    Queued,
    /// Variants running.
    Running,
    /// Every variant has its row.
    Completed,
    /// Cancelled by a client (the rows so far are kept).
    Cancelled,
}

impl From<crate::lifecycle::SweepStatus> for SweepStatus {
    fn from(s: crate::lifecycle::SweepStatus) -> Self {
        use crate::lifecycle::SweepStatus as S;
        match s {
            S::Queued => Self::Queued,
            S::Running => Self::Running,
            S::Completed => Self::Completed,
            S::Cancelled => Self::Cancelled,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Stream: server → client
// ---------------------------------------------------------------------------------------------

/// Frame encodings a stream offers (`?encoding=`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// `frame` messages as JSON text (the default).
    #[default]
    Json,
    /// Frames as binary messages (`SHF1`, see [`encode_frame_binary`]); the other messages
    /// stay JSON text.
    Binary,
}

/// First message of a stream.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct HelloMsg {
    /// Always `hello`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Session id.
    pub session_id: Uuid,
    /// Scenario name.
    pub scenario: String,
    /// Status when the client connected.
    pub status: SessionStatus,
    /// Vehicles per frame.
    pub n_vehicles: usize,
    /// Integration step [s].
    pub dt_s: f64,
    /// Steps of the whole run.
    pub n_steps: u64,
    /// Steps between recorded frames (the scenario's `record_every_s` / `dt_s`).
    pub record_every_steps: u64,
    /// Recorded frames per frame sent (`?every=`).
    pub every: u64,
    /// Steps between frames sent: `record_every_steps × every` (the last frame of a run is
    /// always sent).
    pub decimation: u64,
    /// First step sent (`?from=`).
    pub from_step: u64,
    /// Frame encoding.
    pub encoding: Encoding,
    /// Version of the binary frame encoding (when `encoding` is `binary`).
    pub binary_version: u16,
    /// Most recorded frames the client may fall behind the live session before frames are
    /// skipped (`?max_lag=`).
    pub max_lag: u64,
}

/// Frames were skipped because the client fell behind.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct GapMsg {
    /// Always `gap`.
    #[serde(rename = "type")]
    pub kind: String,
    /// First skipped step.
    pub from_step: u64,
    /// Last skipped step.
    pub to_step: u64,
    /// Recorded frames skipped.
    pub skipped_frames: u64,
    /// Events skipped.
    pub skipped_events: u64,
}

/// Last message of a stream.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct EndMsg {
    /// Always `end`.
    #[serde(rename = "type")]
    pub kind: String,
    /// `completed`, `cancelled` or `failed`.
    pub status: SessionStatus,
    /// Why, when not completed.
    pub reason: Option<String>,
}

/// Reply to a client's control message.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct AckMsg {
    /// `ack` when done, `error` when refused.
    #[serde(rename = "type")]
    pub kind: String,
    /// The action acknowledged (`pause`, `resume`, `cancel`), if the message was understood.
    pub action: Option<String>,
    /// What went wrong (for `error`).
    pub detail: Option<String>,
    /// An operator's command taken: its order of arrival.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seq: Option<u64>,
    /// An operator's command taken: the step it applies at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<u64>,
    /// An operator's command taken: the time of that step [s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t_s: Option<f64>,
    /// An `add_obstacle` taken: the obstacle's index.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<usize>,
    /// An operator's command refused: each problem with its path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub errors: Option<Vec<FieldProblem>>,
}

#[derive(Serialize)]
struct EventMsg {
    #[serde(rename = "type")]
    kind: &'static str,
    #[serde(flatten)]
    event: Event,
}

#[derive(Serialize)]
struct SummaryMsg {
    #[serde(rename = "type")]
    kind: &'static str,
    summary: Summary,
}

/// A control message from a client.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum ClientMsg {
    /// Pause the session (every client of it sees it stop).
    Pause,
    /// Resume a paused session.
    Resume,
    /// Cancel the session; its stream ends with `end`/`cancelled`.
    Cancel,
}

impl ClientMsg {
    /// The message's `type`.
    pub fn action(self) -> &'static str {
        match self {
            Self::Pause => "pause",
            Self::Resume => "resume",
            Self::Cancel => "cancel",
        }
    }
}

/// The `hello` message.
pub fn hello(
    view: &SessionView,
    every: u64,
    from_step: u64,
    encoding: Encoding,
    max_lag: u64,
) -> String {
    let f = &view.facts;
    to_json(&HelloMsg {
        kind: "hello".into(),
        session_id: view.id,
        scenario: f.scenario_name.clone(),
        status: view.status.into(),
        n_vehicles: f.n_vehicles,
        dt_s: f.dt_s,
        n_steps: f.n_steps,
        record_every_steps: f.record_every_steps,
        every,
        decimation: f.record_every_steps.saturating_mul(every),
        from_step,
        encoding,
        binary_version: BINARY_VERSION,
        max_lag,
    })
}

/// An `event` message: the event's fields beside `"type": "event"`.
pub fn event(event: &world::Event) -> String {
    to_json(&EventMsg { kind: "event", event: event.into() })
}

/// The `summary` message: `{"type": "summary", "summary": {...}}`.
pub fn summary(summary: &world::Summary) -> String {
    to_json(&SummaryMsg { kind: "summary", summary: summary.into() })
}

/// The `gap` message.
pub fn gap(from_step: u64, to_step: u64, skipped_frames: u64, skipped_events: u64) -> String {
    to_json(&GapMsg { kind: "gap".into(), from_step, to_step, skipped_frames, skipped_events })
}

/// The `end` message.
pub fn end(status: crate::lifecycle::SessionStatus, reason: Option<&str>) -> String {
    let reason = reason.map(str::to_string);
    to_json(&EndMsg { kind: "end".into(), status: status.into(), reason })
}

/// An `ack` (or, with `detail`, an `error`) reply to a control message.
pub fn ack(action: Option<&str>, detail: Option<String>) -> String {
    let kind = if detail.is_some() { "error" } else { "ack" };
    to_json(&AckMsg {
        kind: kind.into(),
        action: action.map(str::to_string),
        detail,
        seq: None,
        step: None,
        t_s: None,
        obstacle: None,
        errors: None,
    })
}

/// The `ack` of an operator's command taken over the stream.
pub fn operator_ack(accepted: &OperatorAccepted) -> String {
    to_json(&AckMsg {
        kind: "ack".into(),
        action: Some(accepted.command_type.clone()),
        detail: None,
        seq: Some(accepted.seq),
        step: Some(accepted.step),
        t_s: Some(accepted.t_s),
        obstacle: accepted.obstacle,
        errors: None,
    })
}

/// The `error` of an operator's command refused over the stream (`action`: its `type`, when
/// it had one).
pub fn operator_refused(
    action: Option<&str>,
    detail: String,
    errors: Option<Vec<FieldProblem>>,
) -> String {
    to_json(&AckMsg {
        kind: "error".into(),
        action: action.map(str::to_string),
        detail: Some(detail),
        seq: None,
        step: None,
        t_s: None,
        obstacle: None,
        errors,
    })
}

/// `202 Accepted` of `POST /api/v1/sessions/{id}/commands`, and an entry of
/// `GET /api/v1/sessions/{id}/operator-commands`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct OperatorAccepted {
    /// Order of arrival, from 0 (a rerun's replayed commands keep theirs).
    pub seq: u64,
    /// The step at whose boundary it applies.
    pub step: u64,
    /// That step's time, step · dt [s].
    pub t_s: f64,
    /// For `add_obstacle`: the index the obstacle gets.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<usize>,
    /// The command's `type`.
    #[serde(skip)]
    pub command_type: String,
    /// The command as taken (without `at_s`), in the form it is sent.
    #[schema(value_type = Object)]
    pub command: serde_json::Value,
}

impl OperatorAccepted {
    /// The wire form of a record of a run stepped at `dt_s`. The command's JSON form is the
    /// contract itself (what `parse_operator` reads), so it is written as the core writes it.
    pub fn new(r: &crate::sim::world::OperatorRecord, dt_s: f64) -> Self {
        Self {
            seq: r.seq,
            step: r.step,
            t_s: r.step as f64 * dt_s,
            obstacle: r.obstacle,
            command_type: r.command.kind().to_string(),
            command: serde_json::to_value(&r.command).unwrap_or_default(),
        }
    }
}

fn to_json(value: &impl Serialize) -> String {
    // Serializing these types cannot fail (no maps with non-string keys); NaN becomes null.
    serde_json::to_string(value).unwrap_or_else(|_| String::from("{}"))
}

// ---------------------------------------------------------------------------------------------
// Frames as JSON
// ---------------------------------------------------------------------------------------------

#[derive(Serialize)]
struct FrameMsg {
    #[serde(rename = "type")]
    kind: &'static str,
    step: u64,
    t_s: f64,
    vehicles: Vec<VehicleMsg>,
}

/// One vehicle of a `frame` message.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct VehicleMsg {
    /// (x, y, z) [m], NED.
    pub position_m: [f64; 3],
    /// (φ, θ, ψ) [rad], z-y-x; ψ unwrapped.
    pub attitude_rad: [f64; 3],
    /// (u, v, w) [m/s], body.
    pub velocity_mps: [f64; 3],
    /// (p, q, r) [rad/s], body.
    pub rates_radps: [f64; 3],
    /// Virtual leader position P_d [m]; null under open-loop control.
    pub leader_m: Option<[f64; 3]>,
    /// Tracking errors; null under open-loop control.
    pub errors: Option<ErrorsMsg>,
    /// Commands in force from this instant, after the limits.
    pub actuators: ActuatorsMsg,
    /// Leader speed and angles (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub leader: Option<LeaderMsg>,
    /// Vehicle speed u_l [m/s] (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_l_mps: Option<f64>,
    /// Vehicle flight-path pitch θ_l [rad] (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_l_rad: Option<f64>,
    /// Vehicle course ψ_l [rad] (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub psi_l_rad: Option<f64>,
    /// Speed command u^D [m/s] (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_d_mps: Option<f64>,
    /// Smallest clearance to an obstacle [m]; null without obstacles (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clearance_m: Option<Option<f64>>,
    /// Indices of the obstacles in this vehicle's sonar memory (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detected: Option<Vec<u32>>,
    /// Whether the speed clamp is active (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub u_d_clamped: Option<bool>,
    /// Whether the vehicle is declared trapped (formation runs only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trapped: Option<bool>,
}

/// Formation tracking errors of one vehicle.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
pub struct ErrorsMsg {
    /// Range to the leader r_e [m].
    pub r_e_m: f64,
    /// Range error r_e − c [m].
    pub range_error_m: f64,
    /// Speed error u_le [m/s].
    pub u_le_mps: f64,
    /// Pitch error θ_le [rad].
    pub theta_le_rad: f64,
    /// Course error ψ_le [rad].
    pub psi_le_rad: f64,
    /// Pitch-rate error e_q [rad/s].
    pub e_q_radps: f64,
    /// Yaw-rate error e_r [rad/s].
    pub e_r_radps: f64,
    /// This vehicle's share of V₂.
    pub v2: f64,
}

/// The virtual leader's motion.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
pub struct LeaderMsg {
    /// Leader speed u_ld [m/s].
    pub u_mps: f64,
    /// Leader pitch θ_ld [rad].
    pub theta_rad: f64,
    /// Leader course ψ_ld [rad].
    pub psi_rad: f64,
}

/// Actuator commands of one vehicle.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
pub struct ActuatorsMsg {
    /// Propeller thrust [N].
    pub thrust_n: f64,
    /// Stern plane [rad]; positive dives.
    pub stern_rad: f64,
    /// Rudder [rad]; positive turns to port.
    pub rudder_rad: f64,
    /// Which commands were limited.
    pub saturated: SaturatedMsg,
}

/// Which actuator commands were limited.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
pub struct SaturatedMsg {
    /// Thrust at its limit.
    pub thrust: bool,
    /// Stern plane at its limit.
    pub stern: bool,
    /// Rudder at its limit.
    pub rudder: bool,
}

/// A `frame` message as the client receives it (for clients written in Rust and the schema).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct FrameMsgOwned {
    /// Always `frame`.
    #[serde(rename = "type")]
    pub kind: String,
    /// Step index k; t = k·dt.
    pub step: u64,
    /// Time [s].
    pub t_s: f64,
    /// Per vehicle, in scenario order.
    pub vehicles: Vec<VehicleMsg>,
}

/// The stream's view of one vehicle.
pub fn vehicle_msg(v: &VehicleFrame) -> VehicleMsg {
    let (e, n) = (&v.state.eta, &v.state.nu);
    let f = v.formation.as_ref();
    VehicleMsg {
        position_m: [e[0], e[1], e[2]],
        attitude_rad: [e[3], e[4], e[5]],
        velocity_mps: [n[0], n[1], n[2]],
        rates_radps: [n[3], n[4], n[5]],
        leader_m: f.map(|f| f.leader_m),
        errors: f.map(|f| ErrorsMsg {
            r_e_m: f.r_e_m,
            range_error_m: f.range_error_m,
            u_le_mps: f.u_le_mps,
            theta_le_rad: f.theta_le_rad,
            psi_le_rad: f.psi_le_rad,
            e_q_radps: f.e_q_radps,
            e_r_radps: f.e_r_radps,
            v2: f.v2,
        }),
        actuators: ActuatorsMsg {
            thrust_n: v.command.thrust_n,
            stern_rad: v.command.stern_rad,
            rudder_rad: v.command.rudder_rad,
            saturated: SaturatedMsg {
                thrust: v.saturated[0],
                stern: v.saturated[1],
                rudder: v.saturated[2],
            },
        },
        leader: f.map(|f| LeaderMsg {
            u_mps: f.leader_u_mps,
            theta_rad: f.leader_theta_rad,
            psi_rad: f.leader_psi_rad,
        }),
        u_l_mps: f.map(|f| f.u_l_mps),
        theta_l_rad: f.map(|f| f.theta_l_rad),
        psi_l_rad: f.map(|f| f.psi_l_rad),
        u_d_mps: f.map(|f| f.u_d_mps),
        clearance_m: f.map(|f| f.clearance_m.is_finite().then_some(f.clearance_m)),
        detected: f.map(|f| (0..64).filter(|k| f.detected_mask >> k & 1 == 1).collect()),
        u_d_clamped: f.map(|f| f.u_d_clamped),
        trapped: f.map(|f| f.trapped),
    }
}

/// A `frame` message as JSON text. Numbers are f64 in shortest round-trip form, so a client
/// parsing them exactly gets the simulation's floats bit for bit.
pub fn frame_json(frame: &Frame) -> String {
    to_json(&FrameMsg {
        kind: "frame",
        step: frame.step,
        t_s: frame.t_s,
        vehicles: frame.vehicles.iter().map(vehicle_msg).collect(),
    })
}

// ---------------------------------------------------------------------------------------------
// Frames as binary (SHF1)
// ---------------------------------------------------------------------------------------------

/// Magic bytes opening a binary frame.
pub const BINARY_MAGIC: [u8; 4] = *b"SHF1";
/// Version of the binary frame layout.
pub const BINARY_VERSION: u16 = 1;
/// Bytes of the binary header.
pub const BINARY_HEADER_BYTES: usize = 24;
/// Number of f32 per vehicle after its flags (state 12, actuators 3, formation 19).
pub const BINARY_F32_PER_VEHICLE: usize = 12 + 3 + FormationFrame::N_QUANTITIES;
/// Bytes per vehicle: flags u32, 34 f32, detected mask u64.
pub const BINARY_VEHICLE_BYTES: usize = 4 + 4 * BINARY_F32_PER_VEHICLE + 8;

/// Flag bits of a vehicle record.
pub mod flags {
    /// Thrust at its limit.
    pub const THRUST_SATURATED: u32 = 1 << 0;
    /// Stern plane at its limit.
    pub const STERN_SATURATED: u32 = 1 << 1;
    /// Rudder at its limit.
    pub const RUDDER_SATURATED: u32 = 1 << 2;
    /// Formation fields present (else they are NaN).
    pub const HAS_FORMATION: u32 = 1 << 3;
    /// Speed clamp active.
    pub const U_D_CLAMPED: u32 = 1 << 4;
    /// Vehicle declared trapped.
    pub const TRAPPED: u32 = 1 << 5;
}

/// Encodes a frame in the compact binary layout, all little-endian:
///
/// | offset | type | field |
/// |---|---|---|
/// | 0 | `[u8; 4]` | magic `SHF1` |
/// | 4 | u16 | version (1) |
/// | 6 | u16 | n_vehicles |
/// | 8 | u64 | step |
/// | 16 | f64 | t_s |
/// | 24 + 148·i | vehicle record i | |
///
/// A vehicle record: u32 flags (see [`flags`]); f32 × 34: x, y, z, φ, θ, ψ, u, v, w, p, q, r,
/// thrust_n, stern_rad, rudder_rad, leader x, y, z, leader u, θ, ψ, u_l, θ_l, ψ_l, u_d, r_e,
/// range_error, u_le, θ_le, ψ_le, e_q, e_r, v2, clearance (NaN when absent; +∞ without
/// obstacles); u64 detected-obstacle mask.
pub fn encode_frame_binary(frame: &Frame) -> Vec<u8> {
    let n = frame.vehicles.len();
    let mut out = Vec::with_capacity(BINARY_HEADER_BYTES + n * BINARY_VEHICLE_BYTES);
    out.extend_from_slice(&BINARY_MAGIC);
    out.extend_from_slice(&BINARY_VERSION.to_le_bytes());
    out.extend_from_slice(&(n.min(u16::MAX as usize) as u16).to_le_bytes());
    out.extend_from_slice(&frame.step.to_le_bytes());
    out.extend_from_slice(&frame.t_s.to_le_bytes());
    for v in frame.vehicles.iter().take(u16::MAX as usize) {
        let f = v.formation.as_ref();
        let mut fl = 0u32;
        for (bit, sat) in [flags::THRUST_SATURATED, flags::STERN_SATURATED, flags::RUDDER_SATURATED]
            .into_iter()
            .zip(v.saturated)
        {
            if sat {
                fl |= bit;
            }
        }
        if let Some(f) = f {
            fl |= flags::HAS_FORMATION;
            if f.u_d_clamped {
                fl |= flags::U_D_CLAMPED;
            }
            if f.trapped {
                fl |= flags::TRAPPED;
            }
        }
        out.extend_from_slice(&fl.to_le_bytes());
        let mut put = |x: f64| out.extend_from_slice(&(x as f32).to_le_bytes());
        v.state.eta.iter().chain(v.state.nu.iter()).for_each(|&x| put(x));
        put(v.command.thrust_n);
        put(v.command.stern_rad);
        put(v.command.rudder_rad);
        let formation = match f {
            Some(f) => f.quantities(),
            None => [f64::NAN; FormationFrame::N_QUANTITIES],
        };
        formation.into_iter().for_each(&mut put);
        out.extend_from_slice(&f.map_or(0, |f| f.detected_mask).to_le_bytes());
    }
    out
}

/// A binary frame decoded (for Rust clients, tests and the load tool).
#[derive(Debug, Clone, PartialEq)]
pub struct BinaryFrame {
    /// Step index.
    pub step: u64,
    /// Time [s].
    pub t_s: f64,
    /// Per vehicle: flags, the 34 f32 values, the detected mask.
    pub vehicles: Vec<(u32, [f32; BINARY_F32_PER_VEHICLE], u64)>,
}

/// Decodes a binary frame; `None` if the bytes are not a version-1 `SHF1` frame.
pub fn decode_frame_binary(bytes: &[u8]) -> Option<BinaryFrame> {
    if bytes.len() < BINARY_HEADER_BYTES || bytes[0..4] != BINARY_MAGIC {
        return None;
    }
    let u16_at = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
    if u16_at(4) != BINARY_VERSION {
        return None;
    }
    let n = u16_at(6) as usize;
    if bytes.len() != BINARY_HEADER_BYTES + n * BINARY_VEHICLE_BYTES {
        return None;
    }
    let step = u64::from_le_bytes(bytes[8..16].try_into().ok()?);
    let t_s = f64::from_le_bytes(bytes[16..24].try_into().ok()?);
    let mut vehicles = Vec::with_capacity(n);
    for i in 0..n {
        let r = &bytes[BINARY_HEADER_BYTES + i * BINARY_VEHICLE_BYTES..][..BINARY_VEHICLE_BYTES];
        let fl = u32::from_le_bytes(r[0..4].try_into().ok()?);
        let mut values = [0f32; BINARY_F32_PER_VEHICLE];
        for (k, v) in values.iter_mut().enumerate() {
            *v = f32::from_le_bytes(r[4 + 4 * k..8 + 4 * k].try_into().ok()?);
        }
        let mask = u64::from_le_bytes(r[BINARY_VEHICLE_BYTES - 8..].try_into().ok()?);
        vehicles.push((fl, values, mask));
    }
    Some(BinaryFrame { step, t_s, vehicles })
}

// ---------------------------------------------------------------------------------------------
// REST bodies
// ---------------------------------------------------------------------------------------------

/// A session's progress.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Progress {
    /// Steps done.
    pub step: u64,
    /// Steps of the whole run.
    pub n_steps: u64,
    /// step / n_steps, in [0, 1].
    pub fraction: f64,
    /// Simulated time so far [s].
    pub simulated_s: f64,
    /// Frames recorded so far.
    pub frames_recorded: u64,
}

/// Where to find a session's parts.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionLinks {
    /// This resource.
    #[serde(rename = "self")]
    pub self_: String,
    /// The WebSocket stream.
    pub stream: String,
    /// The recorded trajectory (`?format=csv|json`).
    pub trajectory: String,
    /// Cancel it.
    pub cancel: String,
    /// The scenario document as submitted.
    pub scenario: String,
    /// Run it again (`POST`, once ended).
    pub rerun: String,
}

/// A session as the REST API shows it.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionInfo {
    /// Session id.
    pub id: Uuid,
    /// `queued`, `running`, `completed`, `cancelled` or `failed`.
    pub status: SessionStatus,
    /// Whether a client paused it.
    pub paused: bool,
    /// Scenario name.
    pub scenario: String,
    /// Vehicles.
    pub n_vehicles: usize,
    /// Integration step [s].
    pub dt_s: f64,
    /// Pace (multiple of real time); null: as fast as possible.
    pub realtime_factor: Option<f64>,
    /// Progress.
    pub progress: Progress,
    /// Creation time [s since the Unix epoch].
    pub created_at_unix_s: f64,
    /// Start of the first chunk [s since the Unix epoch].
    pub started_at_unix_s: Option<f64>,
    /// End [s since the Unix epoch].
    pub finished_at_unix_s: Option<f64>,
    /// Wall time from start to end, or to now while running [s].
    pub wall_s: Option<f64>,
    /// Why it failed or was cancelled.
    pub reason: Option<String>,
    /// The run's summary (as `shoal run` prints it), once the session has ended.
    #[schema(value_type = Option<Object>)]
    pub summary: Option<Summary>,
    /// Links.
    pub links: SessionLinks,
    /// Under external control (`control.kind = "external"`): the controller link. Absent
    /// otherwise, and for an ended session read back from the store.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<ControlInfo>,
}

/// A session's external-controller link (`GET /api/v1/sessions/{id}/control`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ControlInfo {
    /// A controller is connected.
    pub attached: bool,
    /// The session waits for a command.
    pub waiting: bool,
    /// The step the command is due for, while it waits.
    pub step: Option<u64>,
    /// The session replays a stored command log (a rerun): no controller attaches.
    pub replay: bool,
}

/// How much of a session its REST view shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Detail {
    /// With the summary once the session has ended (one session's `GET`, the cancel's answer).
    Full,
    /// Without the summary (lists, and the answers to submit, rerun, pause and resume).
    Brief,
}

impl SessionInfo {
    /// The REST view of a session, with its summary or without (`detail`).
    pub fn from_view(v: &SessionView, detail: Detail) -> Self {
        let f = &v.facts;
        let base = format!("/api/v1/sessions/{}", v.id);
        Self {
            id: v.id,
            status: v.status.into(),
            paused: v.paused,
            scenario: f.scenario_name.clone(),
            n_vehicles: f.n_vehicles,
            dt_s: f.dt_s,
            realtime_factor: f.realtime_factor,
            progress: Progress {
                step: v.step,
                n_steps: f.n_steps,
                fraction: if f.n_steps == 0 { 1.0 } else { v.step as f64 / f.n_steps as f64 },
                simulated_s: v.step as f64 * f.dt_s,
                frames_recorded: v.frames_recorded,
            },
            created_at_unix_s: crate::lifecycle::unix_s(v.created),
            started_at_unix_s: v.started.map(crate::lifecycle::unix_s),
            finished_at_unix_s: v.finished.map(crate::lifecycle::unix_s),
            wall_s: v.wall_s,
            reason: v.reason.clone(),
            summary: match detail {
                Detail::Full => v.summary.as_ref().map(Summary::from),
                Detail::Brief => None,
            },
            links: SessionLinks {
                stream: format!("{base}/stream"),
                trajectory: format!("{base}/trajectory"),
                cancel: format!("{base}/cancel"),
                scenario: format!("{base}/scenario"),
                rerun: format!("{base}/rerun"),
                self_: base,
            },
            control: v.control.map(|c| ControlInfo {
                attached: c.attached,
                waiting: c.waiting,
                step: c.step,
                replay: c.replay,
            }),
        }
    }
}

/// A page of sessions.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionPage {
    /// The sessions of this page, oldest first (without summaries).
    pub sessions: Vec<SessionInfo>,
    /// Sessions matching the filter.
    pub total: usize,
    /// Offset of this page.
    pub offset: usize,
    /// Page size asked for.
    pub limit: usize,
    /// Offset of the next page, if any.
    pub next_offset: Option<usize>,
}

/// A built-in preset in the list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PresetItem {
    /// Preset name (`GET /api/v1/presets/{name}` gives the document).
    pub name: String,
    /// What it is.
    pub description: String,
}

/// The list of presets.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PresetList {
    /// Every preset.
    pub presets: Vec<PresetItem>,
}

/// Result of a successful validation.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ValidationOk {
    /// Always true (an invalid document gets a 422 problem).
    pub valid: bool,
    /// Scenario name.
    pub scenario: String,
    /// Vehicles.
    pub n_vehicles: usize,
    /// Integration steps.
    pub n_steps: u64,
    /// Steps between recorded frames.
    pub record_every_steps: u64,
    /// Frames a session of it records.
    pub recorded_frames: u64,
}

/// A liveness or readiness answer.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// `ok`, or why not.
    pub status: String,
}

/// One problem with a document.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct FieldProblem {
    /// JSON path of the offending field, e.g. `vehicles[1].initial.position_m`.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

/// An RFC 9457 problem (`application/problem+json`).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    /// A URI naming the kind of problem.
    #[serde(rename = "type")]
    pub kind: String,
    /// Short summary of the kind.
    pub title: String,
    /// HTTP status.
    pub status: u16,
    /// What happened, for a person.
    pub detail: String,
    /// The request path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    /// The request's id (also in the `x-request-id` header); quote it when reporting.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
    /// For invalid documents: every problem with its JSON path.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub errors: Option<Vec<FieldProblem>>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::scenario::{Limits, preset};
    use crate::sim::world::World;

    #[test]
    fn binary_frame_round_trips_at_f32_precision() {
        let world = World::new(&preset("remus-turn").unwrap(), &Limits::default()).unwrap();
        let frame = world.frame();
        let bytes = encode_frame_binary(frame);
        assert_eq!(bytes.len(), BINARY_HEADER_BYTES + BINARY_VEHICLE_BYTES);
        let back = decode_frame_binary(&bytes).unwrap();
        assert_eq!(back.step, 0);
        assert_eq!(back.vehicles.len(), 1);
        let (fl, values, _) = back.vehicles[0];
        assert_eq!(fl & flags::HAS_FORMATION, 0);
        assert_eq!(values[6], frame.vehicles[0].state.nu[0] as f32);
        assert!(values[15].is_nan());
    }

    #[test]
    fn open_loop_frames_have_null_leader_and_errors() {
        let world = World::new(&preset("remus-turn").unwrap(), &Limits::default()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&frame_json(world.frame())).unwrap();
        assert_eq!(v["type"], "frame");
        assert!(v["vehicles"][0]["leader_m"].is_null());
        assert!(v["vehicles"][0]["errors"].is_null());
        assert_eq!(v["vehicles"][0]["actuators"]["saturated"]["rudder"], false);
    }
}

// ---------------------------------------------------------------------------------------------
// Sweeps (REST)
// ---------------------------------------------------------------------------------------------

/// A sweep as the REST API shows it.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepInfo {
    /// Sweep id.
    pub id: Uuid,
    /// Sweep name (the base scenario's unless the document names it).
    pub name: String,
    /// `queued`, `running`, `completed` or `cancelled`.
    pub status: SweepStatus,
    /// Variants in all.
    pub total: u64,
    /// Variants with a row.
    pub done: u64,
    /// Rows of variants that ran to their end.
    pub completed: u64,
    /// Rows of variants that diverged.
    pub failed: u64,
    /// Rows of variants whose scenario did not validate.
    pub invalid: u64,
    /// Draws per grid point.
    pub samples: u64,
    /// Grid points.
    pub grid_points: u64,
    /// The varied columns, in row order.
    pub columns: Vec<String>,
    /// Per column: whether it is a grid axis (else a random draw).
    pub grid_columns: Vec<bool>,
    /// The metrics of each row, in row order.
    pub metrics: Vec<String>,
    /// Creation time [s since the Unix epoch].
    pub created_at_unix_s: f64,
    /// When its first variant started [s since the Unix epoch].
    pub started_at_unix_s: Option<f64>,
    /// When it ended [s since the Unix epoch].
    pub finished_at_unix_s: Option<f64>,
    /// Wall time from start to end, or to now while running [s].
    pub wall_s: Option<f64>,
    /// Links.
    pub links: SweepLinks,
}

/// Where a sweep's parts are.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepLinks {
    /// This resource.
    #[serde(rename = "self")]
    pub self_: String,
    /// The rows as CSV (`shoal sweep --out`'s file).
    pub results_csv: String,
    /// The rows as JSON, in completion order (`?since=` for new ones).
    pub results: String,
    /// Statistics, overall and per grid point.
    pub aggregate: String,
    /// POST: cancel.
    pub cancel: String,
}

impl SweepInfo {
    /// The REST view of a sweep.
    pub fn of(job: &crate::engine::SweepJob) -> Self {
        let v = job.view();
        let s = &job.sweep;
        let base = format!("/api/v1/sweeps/{}", job.id);
        let now = crate::lifecycle::unix_s(SystemTime::now());
        Self {
            id: job.id,
            name: s.name().to_string(),
            status: v.status.into(),
            total: s.total(),
            done: v.done,
            completed: v.counts.completed,
            failed: v.counts.failed,
            invalid: v.counts.invalid,
            samples: s.samples(),
            grid_points: s.grid_points(),
            columns: s.columns().to_vec(),
            grid_columns: s.column_is_grid(),
            metrics: s.metric_names().to_vec(),
            created_at_unix_s: job.created_unix_s,
            started_at_unix_s: v.started_unix_s,
            finished_at_unix_s: v.finished_unix_s,
            wall_s: v.started_unix_s.map(|t| v.finished_unix_s.unwrap_or(now) - t),
            links: SweepLinks {
                results_csv: format!("{base}/results?format=csv"),
                results: format!("{base}/results?format=json"),
                aggregate: format!("{base}/aggregate"),
                cancel: format!("{base}/cancel"),
                self_: base,
            },
        }
    }
}

/// Sweeps, newest first.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepList {
    /// The sweeps.
    pub sweeps: Vec<SweepInfo>,
}

/// A page of result rows in completion order.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepRows {
    /// Rows: `{variant, values: {column: value}, status, metrics: {name: value|null}, reason}`.
    #[schema(value_type = Vec<Object>)]
    pub rows: Vec<SweepRow>,
    /// Pass as `since` to get the rows after these.
    pub next_since: u64,
    /// Variants with a row.
    pub done: u64,
    /// Variants in all.
    pub total: u64,
    /// The sweep's status.
    pub status: SweepStatus,
}

/// Statistics of a sweep's rows.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SweepAggregates {
    /// Over every row: counts per status and, per metric, n, mean, std, min, median, max.
    #[schema(value_type = Object)]
    pub overall: Aggregate,
    /// The same per grid point, with the grid values there.
    #[schema(value_type = Vec<Object>)]
    pub grid: Vec<GridAggregate>,
}
