//! Sweeps and Monte Carlo: many variants of one scenario, each with some numeric fields set by
//! JSON path, run to a summary and reduced to one row of metrics.
//!
//! A sweep document (contract names: `base`, `vary`, `path`, `values`, `uniform`, `normal`,
//! `offset`, `samples`, `seed`):
//!
//! ```json
//! { "base": { ...scenario... } | "preset-name",
//!   "vary": [ { "path": "control.gains.k_R", "values": [0.5, 1.0, 1.7] },
//!             { "path": "vehicles[*].initial.position_m[0]",
//!               "normal": { "mean": 0, "std": 2 }, "offset": true },
//!             { "path": "...", "uniform": [lo, hi] } ],
//!   "samples": 10, "seed": 1 }
//! ```
//!
//! - `values` axes form a grid (the first axis varies slowest); every random axis is drawn
//!   `samples` times per grid point. Variant `k` is grid point `k / samples`, sample
//!   `k % samples`.
//! - A value replaces the field, or is added to it with `"offset": true`. `[*]` applies to every
//!   element; a random axis draws each element independently.
//! - Draws come from ChaCha8 seeded by `seed`, one stream per sample index: every grid point
//!   sees the same draws (common random numbers), so differences between grid points are the
//!   varied values' doing, not the luck of the draw. `"common_random_numbers": false` gives
//!   each variant its own stream instead.
//! - If the base has `disturbances` and no axis sets `disturbances.seed`, each sample gets its
//!   own disturbance seed (derived from `seed` and the sample index the same way).
//!
//! A variant is built on demand from `(base, vary, seed, k)`: nothing holds all of them, and any
//! one can be rebuilt later (to watch it as a session).

mod outcome;
mod path;

pub use outcome::{
    Aggregate, GridAggregate, MetricStats, VariantOutcome, VariantRun, VariantStatus, aggregate,
    aggregate_by_grid, metric_names,
};
pub use path::{JsonPath, Segment};

use crate::sim::control::format_path;
use crate::sim::scenario::{FieldError, Limits, Scenario, ScenarioError, parse_scenario, preset};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// Most variants one sweep may have unless the caller sets its own bound.
pub const DEFAULT_MAX_VARIANTS: u64 = 100_000;

/// A sweep document as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepDocument {
    /// Name of the sweep (default: the base scenario's name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The scenario document every variant starts from, or a preset's name.
    pub base: Value,
    /// The axes: what to vary and how.
    #[serde(default)]
    pub vary: Vec<Axis>,
    /// Random draws per grid point (absent: 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u64>,
    /// Seed of every random draw.
    #[serde(default)]
    pub seed: u64,
    /// Whether every grid point sees the same draws (default true; see the module docs).
    #[serde(default = "yes")]
    pub common_random_numbers: bool,
}

fn yes() -> bool {
    true
}

/// One varied field (or set of fields, with `[*]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    /// JSON path of a numeric field of the base scenario (or, with `values` of strings, of a
    /// string-valued one such as `control.leader_prediction`).
    pub path: String,
    /// Grid values: numbers, or strings (a mode's names).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<GridValues>,
    /// Uniform draws in [lo, hi].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uniform: Option<[f64; 2]>,
    /// Normal draws.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<NormalSpec>,
    /// Add the value to the base value instead of replacing it.
    #[serde(default)]
    pub offset: bool,
}

/// A grid axis's values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum GridValues {
    /// Numbers, set as they are.
    Numbers(Vec<f64>),
    /// Strings (the names of a mode); the axis's column holds the value's index in the list,
    /// and the CSV the string.
    Labels(Vec<String>),
}

/// Parameters of a normal draw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalSpec {
    /// Mean.
    pub mean: f64,
    /// Standard deviation (≥ 0).
    pub std: f64,
}

/// How an axis picks its value.
#[derive(Debug, Clone, PartialEq)]
enum Draw {
    Grid(Vec<f64>),
    /// Strings, as [`GridValues::Labels`].
    Labels(Vec<String>),
    Uniform(f64, f64),
    Normal(f64, f64),
}

/// A validated axis with its concrete paths.
#[derive(Debug, Clone)]
struct PlannedAxis {
    /// The path as written (the column name of a grid axis).
    path: String,
    draw: Draw,
    offset: bool,
    /// The concrete fields it sets, and their base values (for offsets).
    targets: Vec<(JsonPath, f64)>,
}

/// A validated sweep: the base, the axes, and how variants are numbered.
#[derive(Debug, Clone)]
pub struct Sweep {
    name: String,
    base: Value,
    axes: Vec<PlannedAxis>,
    samples: u64,
    seed: u64,
    common_random_numbers: bool,
    reseed_disturbances: bool,
    /// Grid size of each grid axis, in axis order.
    grid_dims: Vec<u64>,
    total: u64,
    columns: Vec<String>,
    n_vehicles: usize,
    metric_names: Vec<String>,
    /// The base has an acoustic link: its rows end with the link's metrics.
    with_link: bool,
}

/// One variant: its number, the value of each column, and its scenario document.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Variant number, from 0.
    pub index: u64,
    /// One value per [`Sweep::columns`] entry.
    pub values: Vec<f64>,
    /// The scenario document.
    pub document: Value,
}

/// Parses a sweep document from JSON text, with the JSON path of every type error.
pub fn parse_sweep(json: &str) -> Result<SweepDocument, ScenarioError> {
    let mut de = serde_json::Deserializer::from_str(json);
    let doc: SweepDocument = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = format_path(e.path());
        let message = e.inner().to_string();
        let field = message
            .strip_prefix("missing field `")
            .and_then(|r| r.split('`').next())
            .map(|f| if path == "(root)" { f.to_string() } else { format!("{path}.{f}") });
        ScenarioError::single(field.unwrap_or(path), message)
    })?;
    de.end().map_err(|e| ScenarioError::single("(root)", e.to_string()))?;
    Ok(doc)
}

impl Sweep {
    /// Validates `doc`: the base scenario (errors prefixed with `base.`), every axis, the
    /// variant count against `max_variants`, and variant 0 as a whole scenario.
    pub fn new(
        doc: SweepDocument,
        limits: &Limits,
        max_variants: u64,
    ) -> Result<Self, ScenarioError> {
        let base = match doc.base {
            Value::String(name) => {
                let s = preset(&name).ok_or_else(|| {
                    ScenarioError::single("base", format!("no preset named `{name}`"))
                })?;
                serde_json::to_value(&s)
                    .map_err(|e| ScenarioError::single("base", e.to_string()))?
            }
            v @ Value::Object(_) => v,
            _ => {
                return Err(ScenarioError::single(
                    "base",
                    "expected a scenario document or a preset name",
                ));
            }
        };
        let base_scenario = scenario_of(&base, limits).map_err(|e| prefixed("base", e))?;
        let mut errors = Vec::new();
        let mut axes = Vec::new();
        for (i, axis) in doc.vary.iter().enumerate() {
            match plan_axis(axis, &base) {
                Ok(a) => axes.push(a),
                Err(e) => errors.push(FieldError::new(format!("vary[{i}]{}", e.0), e.1)),
            }
        }
        let samples = doc.samples.unwrap_or(1);
        if samples == 0 {
            errors.push(FieldError::new("samples", "must be at least 1"));
        }
        if !errors.is_empty() {
            return Err(ScenarioError { errors });
        }
        // The same field twice would make one axis silently overwrite another.
        let mut seen: Vec<String> = Vec::new();
        for (i, a) in axes.iter().enumerate() {
            for (p, _) in &a.targets {
                let name = p.to_string();
                if seen.contains(&name) {
                    errors.push(FieldError::new(
                        format!("vary[{i}].path"),
                        format!("{name} is already varied by an earlier axis"),
                    ));
                }
                seen.push(name);
            }
        }
        let grid_dims: Vec<u64> = axes
            .iter()
            .filter_map(|a| match &a.draw {
                Draw::Grid(v) => Some(v.len() as u64),
                Draw::Labels(v) => Some(v.len() as u64),
                _ => None,
            })
            .collect();
        let total = grid_dims.iter().try_fold(samples, |acc, &d| acc.checked_mul(d));
        match total {
            Some(t) if t <= max_variants => {}
            _ => errors.push(FieldError::new(
                "samples",
                format!(
                    "the sweep has {} variants (grid points × samples); at most {max_variants} are allowed",
                    total.map_or("more than 2^64".to_string(), |t| t.to_string())
                ),
            )),
        }
        if !errors.is_empty() {
            return Err(ScenarioError { errors });
        }
        let mut columns = Vec::new();
        for a in &axes {
            match a.draw {
                Draw::Grid(_) | Draw::Labels(_) => columns.push(a.path.clone()),
                _ => columns.extend(a.targets.iter().map(|(p, _)| p.to_string())),
            }
        }
        let reseed_disturbances = base.get("disturbances").is_some_and(Value::is_object)
            && !seen.iter().any(|p| p == "disturbances.seed");
        let n_vehicles = base_scenario.vehicles.len();
        let with_link =
            base_scenario.disturbances.as_ref().is_some_and(|d| d.acoustic_link.is_some());
        let sweep = Self {
            name: doc.name.unwrap_or_else(|| base_scenario.name.clone()),
            base,
            axes,
            samples,
            seed: doc.seed,
            common_random_numbers: doc.common_random_numbers,
            reseed_disturbances,
            grid_dims,
            total: total.unwrap_or(0),
            columns,
            n_vehicles,
            metric_names: metric_names(n_vehicles, with_link),
            with_link,
        };
        // Variant 0 stands for the rest: a path into the wrong kind of field (a name, say)
        // shows here. Draws that leave the valid range later make `invalid` rows, not errors.
        sweep.scenario(0, limits).map_err(|e| prefixed("variant 0", e))?;
        // Each string of a string axis must be a value its field takes (a mode's name): a
        // misspelt one would otherwise fail every variant that holds it.
        for (i, a) in sweep.axes.iter().enumerate() {
            let Draw::Labels(labels) = &a.draw else { continue };
            for (j, label) in labels.iter().enumerate() {
                let mut document = sweep.base.clone();
                for (p, _) in &a.targets {
                    p.set(&mut document, Value::String(label.clone()));
                }
                scenario_of(&document, limits).map_err(|e| ScenarioError {
                    errors: e
                        .errors
                        .into_iter()
                        .map(|f| {
                            let path = format!("vary[{i}].values[{j}]");
                            FieldError::new(path, format!("`{label}`: {}: {}", f.path, f.message))
                        })
                        .collect(),
                })?;
            }
        }
        Ok(sweep)
    }

    /// Name of the sweep.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of variants.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Draws per grid point.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Number of grid points.
    pub fn grid_points(&self) -> u64 {
        self.total / self.samples.max(1)
    }

    /// Names of the varied columns: a grid axis's path as written; one concrete path per
    /// element for a random axis.
    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Variant `k`'s row when it could not run to an end of its own (its simulation
    /// panicked, its workers kept dying): `failed`, with `reason` and no metrics.
    pub fn failed_row(&self, k: u64, reason: String) -> VariantOutcome {
        VariantOutcome {
            variant: k,
            values: self.variant(k).values,
            status: VariantStatus::Failed,
            reason: Some(reason),
            metrics: vec![None; self.metric_names.len()],
        }
    }

    /// Names of the metrics of each row.
    pub fn metric_names(&self) -> &[String] {
        &self.metric_names
    }

    /// Whether the base has an acoustic link (its rows end with `packets_sent`,
    /// `packets_lost`).
    pub fn has_link(&self) -> bool {
        self.with_link
    }

    /// Vehicles in every variant.
    pub fn n_vehicles(&self) -> usize {
        self.n_vehicles
    }

    /// The base scenario document (presets resolved).
    pub fn base(&self) -> &Value {
        &self.base
    }

    /// Variant `k` (`k < total`).
    pub fn variant(&self, k: u64) -> Variant {
        let (grid, sample) = (k / self.samples, k % self.samples);
        let stream = if self.common_random_numbers { sample } else { k };
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(stream);
        let coords = self.grid_coords(grid);
        let mut document = self.base.clone();
        let mut values = Vec::with_capacity(self.columns.len());
        let mut grid_axis = 0;
        for a in &self.axes {
            match &a.draw {
                Draw::Grid(v) => {
                    let x = v[coords[grid_axis] as usize];
                    grid_axis += 1;
                    values.push(x);
                    for (p, base) in &a.targets {
                        p.set(&mut document, number(if a.offset { base + x } else { x }));
                    }
                }
                Draw::Labels(v) => {
                    let j = coords[grid_axis] as usize;
                    grid_axis += 1;
                    values.push(j as f64);
                    for (p, _) in &a.targets {
                        p.set(&mut document, Value::String(v[j].clone()));
                    }
                }
                draw => {
                    for (p, base) in &a.targets {
                        let x = match *draw {
                            Draw::Uniform(lo, hi) => lo + (hi - lo) * unit(&mut rng),
                            Draw::Normal(mean, std) => mean + std * standard_normal(&mut rng),
                            Draw::Grid(_) | Draw::Labels(_) => {
                                unreachable!("grid axes are handled above")
                            }
                        };
                        values.push(x);
                        p.set(&mut document, number(if a.offset { base + x } else { x }));
                    }
                }
            }
        }
        if self.reseed_disturbances
            && let Some(d) = document.get_mut("disturbances").and_then(Value::as_object_mut)
        {
            let seed = splitmix64(self.seed ^ splitmix64(stream.wrapping_add(0x5eed)));
            d.insert("seed".into(), Value::from(seed));
        }
        Variant { index: k, values, document }
    }

    /// Variant `k`'s scenario, validated.
    pub fn scenario(&self, k: u64, limits: &Limits) -> Result<Scenario, ScenarioError> {
        scenario_of(&self.variant(k).document, limits)
    }

    /// The grid values of grid point `g`, one per grid axis (the grid part of the columns).
    /// A string axis's value is its index in `values`.
    pub fn grid_values(&self, g: u64) -> Vec<f64> {
        let grids = self.axes.iter().filter(|a| matches!(a.draw, Draw::Grid(_) | Draw::Labels(_)));
        grids
            .zip(self.grid_coords(g))
            .map(|(a, c)| match &a.draw {
                Draw::Grid(v) => v[c as usize],
                _ => c as f64,
            })
            .collect()
    }

    /// Per column, the strings of a string axis (`None`: a number column).
    pub fn column_labels(&self) -> Vec<Option<&[String]>> {
        let mut out = Vec::with_capacity(self.columns.len());
        for a in &self.axes {
            match &a.draw {
                Draw::Labels(v) => out.push(Some(v.as_slice())),
                Draw::Grid(_) => out.push(None),
                _ => out.extend(a.targets.iter().map(|_| None)),
            }
        }
        out
    }

    /// Grid point `g`'s index along each grid axis, the first axis varying slowest.
    fn grid_coords(&self, g: u64) -> Vec<u64> {
        let mut coords = vec![0u64; self.grid_dims.len()];
        let mut rest = g;
        for (c, &d) in coords.iter_mut().zip(&self.grid_dims).rev() {
            *c = rest % d;
            rest /= d;
        }
        coords
    }

    /// Whether each column comes from a grid axis.
    pub fn column_is_grid(&self) -> Vec<bool> {
        let mut out = Vec::with_capacity(self.columns.len());
        for a in &self.axes {
            match a.draw {
                Draw::Grid(_) | Draw::Labels(_) => out.push(true),
                _ => out.extend(std::iter::repeat_n(false, a.targets.len())),
            }
        }
        out
    }
}

/// Parses and validates a scenario held as a JSON value.
fn scenario_of(doc: &Value, limits: &Limits) -> Result<Scenario, ScenarioError> {
    let text =
        serde_json::to_string(doc).map_err(|e| ScenarioError::single("(root)", e.to_string()))?;
    let s = parse_scenario(&text)?;
    s.validate(limits)?;
    Ok(s)
}

fn prefixed(prefix: &str, e: ScenarioError) -> ScenarioError {
    ScenarioError {
        errors: e
            .errors
            .into_iter()
            .map(|f| {
                let path = match f.path.as_str() {
                    "(root)" => prefix.to_string(),
                    p if prefix.contains(' ') => format!("{prefix}: {p}"),
                    p => format!("{prefix}.{p}"),
                };
                FieldError::new(path, f.message)
            })
            .collect(),
    }
}

/// Validates one axis against the base; errors are (suffix of `vary[i]`, message).
fn plan_axis(axis: &Axis, base: &Value) -> Result<PlannedAxis, (String, String)> {
    let err = |field: &str, m: String| (field.to_string(), m);
    let finite = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
    let draw = match (&axis.values, axis.uniform, axis.normal) {
        (Some(GridValues::Labels(v)), None, None) => {
            if v.is_empty() {
                return Err(err(".values", "must hold at least one value".into()));
            }
            if axis.offset {
                return Err(err(".offset", "strings cannot be offset".into()));
            }
            Draw::Labels(v.clone())
        }
        (Some(GridValues::Numbers(v)), None, None) => {
            if v.is_empty() {
                return Err(err(".values", "must hold at least one value".into()));
            }
            if !finite(v) {
                return Err(err(".values", "every value must be a finite number".into()));
            }
            Draw::Grid(v.clone())
        }
        (None, Some([lo, hi]), None) => {
            if !finite(&[lo, hi]) || lo > hi {
                return Err(err(".uniform", "expected [lo, hi], finite, lo ≤ hi".into()));
            }
            Draw::Uniform(lo, hi)
        }
        (None, None, Some(NormalSpec { mean, std })) => {
            if !mean.is_finite() {
                return Err(err(".normal.mean", "must be a finite number".into()));
            }
            if !(std.is_finite() && std >= 0.0) {
                return Err(err(".normal.std", "must be a finite number ≥ 0".into()));
            }
            Draw::Normal(mean, std)
        }
        _ => {
            return Err(err("", "give exactly one of `values`, `uniform` or `normal`".into()));
        }
    };
    let path = JsonPath::parse(&axis.path).map_err(|m| err(".path", m))?;
    let concrete = path.expand(base).map_err(|m| err(".path", m))?;
    let mut targets = Vec::with_capacity(concrete.len());
    for p in concrete {
        if matches!(draw, Draw::Labels(_)) {
            match p.get(base) {
                None | Some(Value::Null | Value::String(_)) => targets.push((p, 0.0)),
                Some(other) => {
                    return Err(err(".path", format!("{p} is {}, not a string", kind_of(other))));
                }
            }
            continue;
        }
        let base_value = match p.get(base) {
            Some(Value::Number(n)) => n.as_f64().unwrap_or(0.0),
            None | Some(Value::Null) if !axis.offset => 0.0,
            None | Some(Value::Null) => {
                return Err(err(
                    ".path",
                    format!(
                        "{p} has no value in the base to offset; give it one, or drop `offset`"
                    ),
                ));
            }
            Some(other) => {
                return Err(err(".path", format!("{p} is {}, not a number", kind_of(other))));
            }
        };
        targets.push((p, base_value));
    }
    Ok(PlannedAxis { path: axis.path.clone(), draw, offset: axis.offset, targets })
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// A JSON number for `x`: an integer when `x` is one (so integer fields such as seeds take it).
fn number(x: f64) -> Value {
    if x.fract() == 0.0 && x.abs() < 9.007_199_254_740_992e15 {
        Value::from(x as i64)
    } else {
        Value::from(x)
    }
}

/// A uniform draw in [0, 1) from the top 53 bits (exact, and the same in every version).
fn unit(rng: &mut ChaCha8Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// A standard normal draw by Box–Muller (two uniforms per draw; the cosine branch).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1 = 1.0 - unit(rng); // (0, 1]: ln is finite
    let u2 = unit(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// SplitMix64's finaliser: spreads a seed's bits (for derived seeds).
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests;
