//! Running one variant to its summary, the row of metrics it gives, and statistics over rows.

use super::Sweep;
use crate::sim::scenario::{Limits, Scenario};
use crate::sim::world::{SimError, Summary, World};

/// How a variant ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VariantStatus {
    /// Ran to its duration.
    Completed,
    /// Diverged; the metrics are those of the run up to then.
    Failed,
    /// Its scenario did not validate (a draw left the valid range); no metrics.
    Invalid,
}

impl VariantStatus {
    /// The name used in the CSV rows.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Failed => "failed",
            Self::Invalid => "invalid",
        }
    }
}

/// One row of results.
#[derive(Debug, Clone, PartialEq)]
pub struct VariantOutcome {
    /// Variant number.
    pub variant: u64,
    /// The value of each varied column ([`Sweep::columns`]).
    pub values: Vec<f64>,
    /// How it ended.
    pub status: VariantStatus,
    /// Why it failed or was invalid.
    pub reason: Option<String>,
    /// One entry per [`Sweep::metric_names`]; `None` where a metric does not apply (no
    /// obstacles, open loop) or was not reached (a vehicle that never converged).
    pub metrics: Vec<Option<f64>>,
}

/// Per-run metrics, then per-vehicle ones (prefixed `v{i}_`).
const RUN_METRICS: [&str; 17] = [
    "steps",
    "simulated_s",
    "converged_vehicles",
    "max_converged_s",
    "max_abs_final_range_error_m",
    "max_abs_final_u_le_mps",
    "max_abs_final_theta_le_rad",
    "max_abs_final_psi_le_rad",
    "min_clearance_m",
    "collisions",
    "max_stern_saturated_s",
    "max_rudder_saturated_s",
    "max_thrust_saturated_s",
    "max_u_d_clamped_s",
    "max_peak_speed_mps",
    "v2_rate_per_s",
    "lambda_per_s",
];

const VEHICLE_METRICS: [&str; 12] = [
    "converged_s",
    "final_range_error_m",
    "final_u_le_mps",
    "final_theta_le_rad",
    "final_psi_le_rad",
    "min_clearance_m",
    "collided",
    "stern_saturated_s",
    "rudder_saturated_s",
    "thrust_saturated_s",
    "peak_speed_mps",
    "v2_rate_per_s",
];

/// The acoustic link's metrics, after the per-vehicle ones, in sweeps whose base has a link
/// (other sweeps keep their columns).
const LINK_METRICS: [&str; 2] = ["packets_sent", "packets_lost"];

/// The metric names of a sweep with `n_vehicles` vehicles, in row order; `with_link`: the base
/// has an acoustic link.
pub fn metric_names(n_vehicles: usize, with_link: bool) -> Vec<String> {
    let mut names: Vec<String> = RUN_METRICS.iter().map(|s| s.to_string()).collect();
    for i in 0..n_vehicles {
        names.extend(VEHICLE_METRICS.iter().map(|m| format!("v{i}_{m}")));
    }
    if with_link {
        names.extend(LINK_METRICS.iter().map(|s| s.to_string()));
    }
    names
}

/// A summary's metrics, in [`metric_names`] order.
fn metrics_of(s: &Summary, with_link: bool) -> Vec<Option<f64>> {
    let f = |x: f64| Some(x);
    let flag = |b: bool| Some(if b { 1.0 } else { 0.0 });
    let forms: Vec<_> = s.vehicles.iter().filter_map(|v| v.formation.as_ref()).collect();
    let formation = !forms.is_empty();
    let max_of = |xs: &mut dyn Iterator<Item = f64>| {
        xs.fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))))
    };
    let max_abs = |g: fn(&crate::sim::world::FormationSummary) -> f64| {
        if formation { max_of(&mut forms.iter().map(|fs| g(fs).abs())) } else { None }
    };
    let converged: Vec<Option<f64>> = forms.iter().map(|fs| fs.converged_s).collect();
    let clearance = forms
        .iter()
        .flat_map(|fs| fs.min_clearance_m.iter().copied())
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))));
    let mut out = vec![
        f(s.steps as f64),
        f(s.simulated_s),
        formation.then(|| converged.iter().filter(|c| c.is_some()).count() as f64),
        if formation && converged.iter().all(Option::is_some) {
            max_of(&mut converged.iter().flatten().copied())
        } else {
            None
        },
        max_abs(|fs| fs.final_range_error_m),
        max_abs(|fs| fs.final_u_le_mps),
        max_abs(|fs| fs.final_theta_le_rad),
        max_abs(|fs| fs.final_psi_le_rad),
        clearance,
        formation.then(|| forms.iter().filter(|fs| fs.collided).count() as f64),
        max_of(&mut s.vehicles.iter().map(|v| v.stern_saturated_s)),
        max_of(&mut s.vehicles.iter().map(|v| v.rudder_saturated_s)),
        max_of(&mut s.vehicles.iter().map(|v| v.thrust_saturated_s)),
        if formation { max_of(&mut forms.iter().map(|fs| fs.u_d_clamped_s)) } else { None },
        max_of(&mut s.vehicles.iter().map(|v| v.peak_speed_mps)),
        s.v2_rate.as_ref().map(|r| r.rate_per_s),
        s.lambda_per_s,
    ];
    for v in &s.vehicles {
        let fs = v.formation.as_ref();
        out.extend([
            fs.and_then(|x| x.converged_s),
            fs.map(|x| x.final_range_error_m),
            fs.map(|x| x.final_u_le_mps),
            fs.map(|x| x.final_theta_le_rad),
            fs.map(|x| x.final_psi_le_rad),
            fs.and_then(|x| x.min_clearance_m.iter().copied().reduce(f64::min)),
            fs.and_then(|x| flag(x.collided)),
            f(v.stern_saturated_s),
            f(v.rudder_saturated_s),
            f(v.thrust_saturated_s),
            f(v.peak_speed_mps),
            fs.and_then(|x| x.v2_rate.as_ref().map(|r| r.rate_per_s)),
        ]);
    }
    if with_link {
        out.push(s.link.map(|l| l.packets_sent as f64));
        out.push(s.link.map(|l| l.packets_lost as f64));
    }
    out
}

/// A variant being run: its world, stepped in pieces so that a runner can set it aside.
#[derive(Debug, Clone)]
pub struct VariantRun {
    variant: u64,
    values: Vec<f64>,
    world: World,
    scenario: Scenario,
    /// The sweep's rows carry the link's metrics.
    with_link: bool,
}

impl VariantRun {
    /// Builds variant `k`'s world; an invalid variant gives its row at once.
    #[allow(
        clippy::result_large_err,
        reason = "the error is the variant's row, the result a caller keeps; built once per \
                  variant, never on a hot path"
    )]
    pub fn start(sweep: &Sweep, k: u64, limits: &Limits) -> Result<Self, VariantOutcome> {
        let v = sweep.variant(k);
        let invalid = |reason: String| VariantOutcome {
            variant: k,
            values: v.values.clone(),
            status: VariantStatus::Invalid,
            reason: Some(reason),
            metrics: vec![None; sweep.metric_names().len()],
        };
        let scenario =
            super::scenario_of(&v.document, limits).map_err(|e| invalid(e.to_string()))?;
        let world = World::new(&scenario, limits).map_err(|e| invalid(e.to_string()))?;
        let with_link = sweep.has_link();
        Ok(Self { variant: k, values: v.values, world, scenario, with_link })
    }

    /// The variant's scenario document.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The row of a variant that could not run (its controller would not start).
    pub fn failed(&self, reason: String) -> VariantOutcome {
        self.outcome(VariantStatus::Failed, Some(reason))
    }

    /// [`Self::advance`] with `answer` giving the world each command it asks for (under
    /// external control); an error ends the variant `failed` with it as the reason.
    pub fn advance_with(
        &mut self,
        max_steps: u64,
        answer: &mut dyn FnMut(&mut World) -> Result<(), SimError>,
    ) -> Option<VariantOutcome> {
        let target = self.world.frame().step.saturating_add(max_steps);
        loop {
            if self.world.awaiting_command()
                && let Err(e) = answer(&mut self.world)
            {
                return Some(self.outcome(VariantStatus::Failed, Some(e.to_string())));
            }
            if self.world.is_done() {
                return Some(self.outcome(VariantStatus::Completed, None));
            }
            if self.world.frame().step >= target {
                return None;
            }
            if let Err(e) = self.world.step() {
                return Some(self.outcome(VariantStatus::Failed, Some(e.to_string())));
            }
        }
    }

    /// Variant number.
    pub fn variant(&self) -> u64 {
        self.variant
    }

    /// Steps at most `max_steps` more; the row once the run has ended.
    pub fn advance(&mut self, max_steps: u64) -> Option<VariantOutcome> {
        let target = self.world.frame().step.saturating_add(max_steps);
        while !self.world.is_done() {
            if self.world.frame().step >= target {
                return None;
            }
            if let Err(e) = self.world.step() {
                return Some(self.outcome(VariantStatus::Failed, Some(e.to_string())));
            }
        }
        Some(self.outcome(VariantStatus::Completed, None))
    }

    /// Runs to the end.
    pub fn run_to_end(mut self) -> VariantOutcome {
        loop {
            if let Some(o) = self.advance(u64::MAX) {
                return o;
            }
        }
    }

    fn outcome(&self, status: VariantStatus, reason: Option<String>) -> VariantOutcome {
        VariantOutcome {
            variant: self.variant,
            values: self.values.clone(),
            status,
            reason,
            metrics: metrics_of(&self.world.summary(), self.with_link),
        }
    }
}

impl Sweep {
    /// Runs variant `k` to its row (invalid variants included).
    pub fn run_variant(&self, k: u64, limits: &Limits) -> VariantOutcome {
        match VariantRun::start(self, k, limits) {
            Ok(run) => run.run_to_end(),
            Err(row) => row,
        }
    }

    /// The CSV header: `variant`, the varied columns, `status`, the metrics, `reason`.
    pub fn csv_header(&self) -> String {
        let mut cols = vec!["variant".to_string()];
        cols.extend(self.columns().iter().map(|c| csv_field(c)));
        cols.push("status".into());
        cols.extend(self.metric_names().iter().cloned());
        cols.push("reason".into());
        cols.join(",") + "\n"
    }

    /// One CSV line (with its newline) for `row`; empty cells where a metric is `None`.
    pub fn csv_row(&self, row: &VariantOutcome) -> String {
        let mut s = row.variant.to_string();
        for (v, labels) in row.values.iter().zip(self.column_labels()) {
            s.push(',');
            match labels.and_then(|l| l.get(*v as usize)) {
                Some(label) => s.push_str(&csv_field(label)),
                None => s.push_str(&v.to_string()),
            }
        }
        s.push(',');
        s.push_str(row.status.as_str());
        for m in &row.metrics {
            s.push(',');
            if let Some(x) = m {
                s.push_str(&x.to_string());
            }
        }
        s.push(',');
        if let Some(r) = &row.reason {
            s.push_str(&csv_field(r));
        }
        s.push('\n');
        s
    }
}

/// Quotes a CSV field when it needs it (RFC 4180).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Statistics of one metric over rows that have it.
#[derive(Debug, Clone, PartialEq)]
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
#[derive(Debug, Clone, PartialEq)]
pub struct Aggregate {
    /// Rows counted.
    pub variants: u64,
    /// Rows per status.
    pub completed: u64,
    /// Rows that diverged.
    pub failed: u64,
    /// Rows whose scenario was invalid.
    pub invalid: u64,
    /// Per metric, over completed and failed rows.
    pub metrics: Vec<MetricStats>,
}

/// Statistics at one grid point.
#[derive(Debug, Clone, PartialEq)]
pub struct GridAggregate {
    /// Grid point number (variant / samples).
    pub grid_point: u64,
    /// The grid axes' values there, by column name.
    pub values: Vec<(String, f64)>,
    /// Statistics of its samples.
    pub aggregate: Aggregate,
}

/// Statistics over `rows` (any order), metric by metric.
pub fn aggregate<'a>(
    names: &[String],
    rows: impl IntoIterator<Item = &'a VariantOutcome>,
) -> Aggregate {
    let mut columns: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    let (mut variants, mut completed, mut failed, mut invalid) = (0, 0, 0, 0);
    for r in rows {
        variants += 1;
        match r.status {
            VariantStatus::Completed => completed += 1,
            VariantStatus::Failed => failed += 1,
            VariantStatus::Invalid => invalid += 1,
        }
        for (col, m) in columns.iter_mut().zip(&r.metrics) {
            if let Some(x) = m.filter(|x| x.is_finite()) {
                col.push(x);
            }
        }
    }
    let metrics = names
        .iter()
        .zip(columns)
        .map(|(name, mut xs)| {
            let n = xs.len();
            xs.sort_by(f64::total_cmp);
            let mean = (n > 0).then(|| xs.iter().sum::<f64>() / n as f64);
            let std = mean.filter(|_| n > 1).map(|m| {
                (xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64).sqrt()
            });
            let median = (n > 0)
                .then(|| if n % 2 == 1 { xs[n / 2] } else { 0.5 * (xs[n / 2 - 1] + xs[n / 2]) });
            MetricStats {
                metric: name.clone(),
                n: n as u64,
                mean,
                std,
                min: xs.first().copied(),
                median,
                max: xs.last().copied(),
            }
        })
        .collect();
    Aggregate { variants, completed, failed, invalid, metrics }
}

/// Statistics per grid point, over its samples.
pub fn aggregate_by_grid(sweep: &Sweep, rows: &[VariantOutcome]) -> Vec<GridAggregate> {
    let samples = sweep.samples().max(1);
    let mut sorted: Vec<&VariantOutcome> = rows.iter().collect();
    sorted.sort_by_key(|r| r.variant);
    let grid_columns: Vec<String> = sweep
        .columns()
        .iter()
        .zip(sweep.column_is_grid())
        .filter(|(_, g)| *g)
        .map(|(c, _)| c.clone())
        .collect();
    sorted
        .chunk_by(|a, b| a.variant / samples == b.variant / samples)
        .map(|group| {
            let g = group[0].variant / samples;
            GridAggregate {
                grid_point: g,
                values: grid_columns.iter().cloned().zip(sweep.grid_values(g)).collect(),
                aggregate: aggregate(sweep.metric_names(), group.iter().copied()),
            }
        })
        .collect()
}
