//! A run's results as clients see them: the summary, the events, a sweep's rows and its
//! statistics. Each type mirrors a core type field by field and is built from it with `From`;
//! the core's types carry no serde derives, so renaming a core field is a compile error here,
//! not a silent change of the REST bodies, the stream or the CLI's output.
//! `tests/wire_shapes.rs` pins the JSON each of these gives.

use crate::sim::sweep::{self, Sweep, VariantOutcome};
use crate::sim::world;
use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

// ---------------------------------------------------------------------------------------------
// Summary
// ---------------------------------------------------------------------------------------------

/// A run's summary (so far): the `summary` message, `SessionInfo.summary`, `shoal run`'s output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// Steps taken.
    pub steps: u64,
    /// Simulated time [s].
    pub simulated_s: f64,
    /// Whether any vehicle's fins ever saturated.
    pub any_fin_saturated: bool,
    /// Per vehicle, in scenario order.
    pub vehicles: Vec<VehicleSummary>,
    /// λ of Eq. (30) for the gains in force at t = 0 [1/s]; formation runs only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda_per_s: Option<f64>,
    /// Exponential-rate fit of the total V₂ (Eq. 25); formation runs only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v2_rate: Option<RateFit>,
    /// What the acoustic link carried; formation runs behind a link only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<LinkSummary>,
}

/// The acoustic link's packet counts over all vehicles.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// Samples sent after the launch one.
    pub packets_sent: u64,
    /// Of them, lost (`loss_probability`, or beyond the samples-in-flight cap).
    pub packets_lost: u64,
}

/// One vehicle's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub formation: Option<FormationSummary>,
}

/// A vehicle's state at the end of a run (radians).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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

/// One vehicle's formation results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FormationSummary {
    /// Time to converge from t = 0 [s]; null if not converged by the leaders' first change of
    /// motion (or the end).
    pub converged_s: Option<f64>,
    /// For each later change of the leaders' motion, the time after it to converge again [s].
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
    /// `null` for an obstacle that was never in the water (an operator's, added for a step
    /// the run did not reach).
    pub min_clearance_m: Vec<Option<f64>>,
    /// Whether the vehicle ever touched an obstacle.
    pub collided: bool,
    /// Time the u^D clamp was active [s].
    pub u_d_clamped_s: f64,
    /// Whether Assumption 3 declared the vehicle trapped.
    pub trapped: bool,
    /// When it was declared trapped [s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trapped_s: Option<f64>,
    /// When, recalled (`trapped.policy: surface`), it reached the surface [s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surfaced_s: Option<f64>,
    /// When, re-planned (`trapped.policy: replan`), it rejoined its node [s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rejoined_s: Option<f64>,
    /// When the operator recalled it (`recall` command) [s].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recalled_s: Option<f64>,
    /// Exponential-rate fit of this vehicle's V₂ (compare with `lambda_per_s`).
    pub v2_rate: Option<RateFit>,
}

/// A least-squares fit of ln V₂(t) = ln V₀ − rate·t.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RateFit {
    /// Fitted decay rate [1/s].
    pub rate_per_s: f64,
    /// Window start [s].
    pub from_s: f64,
    /// Window end [s].
    pub to_s: f64,
    /// Samples in the window.
    pub samples: usize,
}

impl From<&world::Summary> for Summary {
    fn from(s: &world::Summary) -> Self {
        Self {
            scenario: s.scenario.clone(),
            steps: s.steps,
            simulated_s: s.simulated_s,
            any_fin_saturated: s.any_fin_saturated,
            vehicles: s.vehicles.iter().map(VehicleSummary::from).collect(),
            lambda_per_s: s.lambda_per_s,
            v2_rate: s.v2_rate.as_ref().map(RateFit::from),
            link: s.link.map(|l| LinkSummary {
                packets_sent: l.packets_sent,
                packets_lost: l.packets_lost,
            }),
        }
    }
}

impl From<&world::VehicleSummary> for VehicleSummary {
    fn from(v: &world::VehicleSummary) -> Self {
        Self {
            vehicle: v.vehicle,
            final_state: FinalState::from(&v.final_state),
            fin_saturated: v.fin_saturated,
            stern_saturated_s: v.stern_saturated_s,
            rudder_saturated_s: v.rudder_saturated_s,
            thrust_saturated_s: v.thrust_saturated_s,
            peak_speed_mps: v.peak_speed_mps,
            formation: v.formation.as_ref().map(FormationSummary::from),
        }
    }
}

impl From<&world::FinalState> for FinalState {
    fn from(f: &world::FinalState) -> Self {
        Self {
            position_m: f.position_m,
            attitude_rad: f.attitude_rad,
            velocity_mps: f.velocity_mps,
            rates_radps: f.rates_radps,
        }
    }
}

impl From<&world::FormationSummary> for FormationSummary {
    fn from(f: &world::FormationSummary) -> Self {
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
            v2_rate: f.v2_rate.as_ref().map(RateFit::from),
        }
    }
}

impl From<&world::RateFit> for RateFit {
    fn from(r: &world::RateFit) -> Self {
        Self { rate_per_s: r.rate_per_s, from_s: r.from_s, to_s: r.to_s, samples: r.samples }
    }
}

// ---------------------------------------------------------------------------------------------
// Events
// ---------------------------------------------------------------------------------------------

/// An event at step `step` (time `t_s`) of vehicle `vehicle`: the `event` message's fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Step index.
    pub step: u64,
    /// Time [s].
    pub t_s: f64,
    /// Vehicle index.
    pub vehicle: usize,
    /// What happened: `kind`, and its fields.
    #[serde(flatten)]
    pub kind: EventKind,
}

/// What happened (`kind`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// An actuator command reached its limit.
    SaturationStart {
        /// Which actuator.
        actuator: Actuator,
    },
    /// An actuator command came back inside its limit.
    SaturationEnd {
        /// Which actuator.
        actuator: Actuator,
    },
    /// The vehicle's sonar saw an obstacle for the first time.
    ObstacleDetected {
        /// Obstacle index, in scenario order.
        obstacle: usize,
    },
    /// The vehicle touched or entered an obstacle.
    CollisionStart,
    /// The vehicle is clear of every obstacle again.
    CollisionEnd,
    /// The clamp u_min ≤ u^D ≤ u_max became active.
    ClampStart,
    /// The clamp released.
    ClampEnd,
    /// Assumption 3: the vehicle is declared trapped.
    Trapped,
    /// A recalled vehicle (`trapped.policy: surface`) reached the surface.
    Surfaced,
    /// A re-planned vehicle (`trapped.policy: replan`) is back with its node's leader.
    Rejoined,
    /// No external command came in time (`on_timeout: hold`): the last one stays in force.
    CommandHeld,
    /// A sample of the acoustic link due for this vehicle was lost; it keeps the last one.
    PacketLost,
    /// The external controller's `log` object sent with a command (filed under vehicle 0).
    ControllerLog {
        /// The object as the controller sent it.
        log: serde_json::Value,
    },
    /// An operator's command took effect at this step (filed under the vehicle it is about,
    /// 0 for the formation as a whole).
    Operator {
        /// Its order of arrival, from 0.
        seq: u64,
        /// For `add_obstacle`: the new obstacle's index.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        obstacle: Option<usize>,
        /// The command, as sent (without `at_s`).
        command: serde_json::Value,
    },
}

/// One of a vehicle's three actuators.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Actuator {
    /// Propeller thrust.
    Thrust,
    /// Stern plane.
    Stern,
    /// Rudder.
    Rudder,
}

impl From<&world::Event> for Event {
    fn from(e: &world::Event) -> Self {
        Self { step: e.step, t_s: e.t_s, vehicle: e.vehicle, kind: EventKind::from(&e.kind) }
    }
}

impl From<&world::EventKind> for EventKind {
    fn from(k: &world::EventKind) -> Self {
        use world::EventKind as K;
        match k {
            K::SaturationStart { actuator } => {
                Self::SaturationStart { actuator: (*actuator).into() }
            }
            K::SaturationEnd { actuator } => Self::SaturationEnd { actuator: (*actuator).into() },
            K::ObstacleDetected { obstacle } => Self::ObstacleDetected { obstacle: *obstacle },
            K::CollisionStart => Self::CollisionStart,
            K::CollisionEnd => Self::CollisionEnd,
            K::ClampStart => Self::ClampStart,
            K::ClampEnd => Self::ClampEnd,
            K::Trapped => Self::Trapped,
            K::Surfaced => Self::Surfaced,
            K::Rejoined => Self::Rejoined,
            K::CommandHeld => Self::CommandHeld,
            K::PacketLost => Self::PacketLost,
            K::ControllerLog { log } => {
                Self::ControllerLog { log: serde_json::from_str(log).unwrap_or_default() }
            }
            K::Operator { seq, obstacle, command } => Self::Operator {
                seq: *seq,
                obstacle: *obstacle,
                command: serde_json::to_value(command).unwrap_or_default(),
            },
        }
    }
}

impl From<world::Actuator> for Actuator {
    fn from(a: world::Actuator) -> Self {
        match a {
            world::Actuator::Thrust => Self::Thrust,
            world::Actuator::Stern => Self::Stern,
            world::Actuator::Rudder => Self::Rudder,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Sweeps: rows and statistics
// ---------------------------------------------------------------------------------------------

/// Values by name: a JSON object whose keys keep the order they are given in (a sweep's
/// columns, its metrics).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Named<T>(pub Vec<(String, T)>);

impl<T: Serialize> Serialize for Named<T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Named<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Entries<T>(std::marker::PhantomData<T>);
        impl<'de, T: Deserialize<'de>> Visitor<'de> for Entries<T> {
            type Value = Named<T>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Named<T>, A::Error> {
                let mut out = Vec::new();
                while let Some(entry) = map.next_entry()? {
                    out.push(entry);
                }
                Ok(Named(out))
            }
        }
        d.deserialize_map(Entries(std::marker::PhantomData))
    }
}

/// How a variant ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VariantStatus {
    /// Ran to its duration.
    Completed,
    /// Diverged; the metrics are those of the run up to then.
    Failed,
    /// Its scenario did not validate; no metrics.
    Invalid,
}

impl From<sweep::VariantStatus> for VariantStatus {
    fn from(s: sweep::VariantStatus) -> Self {
        match s {
            sweep::VariantStatus::Completed => Self::Completed,
            sweep::VariantStatus::Failed => Self::Failed,
            sweep::VariantStatus::Invalid => Self::Invalid,
        }
    }
}

/// One row of a sweep's results with names: a page of `GET /api/v1/sweeps/{id}/results?format=json`
/// and each line of `shoal sweep --out x.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// Variant number.
    pub variant: u64,
    /// The value of each varied column, by column name.
    pub values: Named<f64>,
    /// How it ended.
    pub status: VariantStatus,
    /// Each metric by name; null where it does not apply or was not reached.
    pub metrics: Named<Option<f64>>,
    /// Why it failed or was invalid (null otherwise).
    pub reason: Option<String>,
}

impl SweepRow {
    /// `row` of `sweep`, its values and metrics named by the sweep's columns and metric names.
    pub fn new(sweep: &Sweep, row: &VariantOutcome) -> Self {
        fn named<T: Copy>(names: &[String], values: &[T]) -> Named<T> {
            Named(names.iter().cloned().zip(values.iter().copied()).collect())
        }
        Self {
            variant: row.variant,
            values: named(sweep.columns(), &row.values),
            status: row.status.into(),
            metrics: named(sweep.metric_names(), &row.metrics),
            reason: row.reason.clone(),
        }
    }
}

/// Statistics of one metric over the rows that have it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricStats {
    /// Metric name.
    pub metric: String,
    /// Rows with a value.
    pub n: u64,
    /// Mean (null when n = 0).
    pub mean: Option<f64>,
    /// Sample standard deviation (null when n < 2).
    pub std: Option<f64>,
    /// Smallest value.
    pub min: Option<f64>,
    /// Median.
    pub median: Option<f64>,
    /// Largest value.
    pub max: Option<f64>,
}

/// Counts and statistics over a set of rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Aggregate {
    /// Rows counted.
    pub variants: u64,
    /// Rows that ran to their end.
    pub completed: u64,
    /// Rows that diverged.
    pub failed: u64,
    /// Rows whose scenario was invalid.
    pub invalid: u64,
    /// Per metric, over completed and failed rows.
    pub metrics: Vec<MetricStats>,
}

/// Statistics at one grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridAggregate {
    /// Grid point number (variant / samples).
    pub grid_point: u64,
    /// The grid axes' values there: `[column, value]` pairs.
    pub values: Vec<(String, f64)>,
    /// Statistics of its samples.
    pub aggregate: Aggregate,
}

impl From<&sweep::MetricStats> for MetricStats {
    fn from(m: &sweep::MetricStats) -> Self {
        Self {
            metric: m.metric.clone(),
            n: m.n,
            mean: m.mean,
            std: m.std,
            min: m.min,
            median: m.median,
            max: m.max,
        }
    }
}

impl From<&sweep::Aggregate> for Aggregate {
    fn from(a: &sweep::Aggregate) -> Self {
        Self {
            variants: a.variants,
            completed: a.completed,
            failed: a.failed,
            invalid: a.invalid,
            metrics: a.metrics.iter().map(MetricStats::from).collect(),
        }
    }
}

impl From<&sweep::GridAggregate> for GridAggregate {
    fn from(g: &sweep::GridAggregate) -> Self {
        Self {
            grid_point: g.grid_point,
            values: g.values.clone(),
            aggregate: Aggregate::from(&g.aggregate),
        }
    }
}
