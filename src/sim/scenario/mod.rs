//! Scenario documents: the serde types of the contract in `docs/contracts.md`, parsing with the
//! JSON path of every error, validation, and the built-in presets.
//!
//! Documents take angles in degrees (`_deg`, `_dps`); everything built from them inside the core
//! is in radians. Unknown fields are refused everywhere, so a typo never becomes a default.

mod parse;
mod presets;
mod validate;

pub(crate) use parse::name_the_field;
pub use parse::parse_scenario;
pub use presets::{PRESET_NAMES, preset, preset_names};
pub use validate::{
    Limits, MAX_MOTION_SEGMENTS, MAX_OBSTACLES, obstacle_errors, scenario_from_json,
};

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

pub use crate::sim::control::{Control, Formation, OpenLoop, OpenLoopEntry};
pub use crate::sim::disturbance::{
    AcousticLinkSpec, CurrentSpec, DeadReckoning, Disturbances, InitialDispersionSpec,
    PositionFixSpec, RandomCurrentSpec,
};
pub use crate::sim::model::PlantKind;
pub use crate::sim::world::{Cuboid, Cylinder, MotionSegment, Obstacle, Sonar, Sphere, Structure};

/// A whole scenario document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name (a preset's name for presets).
    pub name: String,
    /// What this scenario is and how it departs from the paper.
    #[serde(default)]
    pub description: String,
    /// Simulated time [s].
    pub duration_s: f64,
    /// Integration and control step [s], in (0, 1].
    pub dt_s: f64,
    /// Recording interval [s], a whole multiple of `dt_s`. Absent: the smallest multiple of
    /// `dt_s` that is at least 0.1 s (10 Hz).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record_every_s: Option<f64>,
    /// Pace of a service session as a multiple of real time (1 = real time); absent or null:
    /// as fast as possible. The CLI ignores it.
    #[serde(default)]
    pub realtime_factor: Option<f64>,
    /// The vehicles, numbered from 0 in this order.
    pub vehicles: Vec<VehicleSpec>,
    /// How the vehicles are driven.
    pub control: Control,
    /// The virtual structure (one leader per vehicle); required by formation control.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub structure: Option<Structure>,
    /// Fixed obstacles (at most 64).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obstacles: Vec<Obstacle>,
    /// The forward-looking sonar; absent: range 50 m, ±60° azimuth, ±20° elevation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sonar: Option<Sonar>,
    /// The plant: `six_dof` (default) or the paper's 5-DOF `design_model` (theorem checks).
    #[serde(default, skip_serializing_if = "is_default_plant")]
    pub plant: PlantKind,
    /// When a run counts as diverged.
    #[serde(default, skip_serializing_if = "DivergenceLimits::is_default")]
    pub divergence: DivergenceLimits,
    /// Ocean current, position-fix noise, acoustic link, initial dispersion (README,
    /// "Disturbances"); absent: none, and the run is exactly the undisturbed one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub disturbances: Option<Disturbances>,
}

/// One vehicle: a model preset, parameter overrides, and its initial state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Vehicle preset name (`remus100`).
    #[serde(default = "default_model")]
    pub model: String,
    /// Overrides of the preset's parameters by name; `null` clears an optional limit.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub params: BTreeMap<String, Option<f64>>,
    /// Initial state.
    pub initial: InitialState,
}

fn is_default_plant(p: &PlantKind) -> bool {
    *p == PlantKind::SixDof
}

fn default_model() -> String {
    "remus100".to_string()
}

/// Initial state of one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    /// (x, y, z) [m], NED.
    pub position_m: [f64; 3],
    /// (φ, θ, ψ) [deg], z-y-x Euler angles; |θ| < 90°.
    #[serde(default)]
    pub attitude_deg: [f64; 3],
    /// (u, v, w) [m/s], body frame, relative to the water (over ground too without a current).
    #[serde(default)]
    pub velocity_mps: [f64; 3],
    /// (p, q, r) [deg/s], body frame.
    #[serde(default)]
    pub rates_dps: [f64; 3],
}

/// Sanity bounds beyond which a run is declared diverged (and ends as failed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DivergenceLimits {
    /// Largest allowed ‖(u, v, w)‖ [m/s].
    #[serde(default = "default_max_speed")]
    pub max_speed_mps: f64,
    /// Largest allowed |θ| [deg]; the Euler kinematics are singular at 90°.
    #[serde(default = "default_max_pitch")]
    pub max_pitch_deg: f64,
    /// Largest allowed |p|, |q|, |r| [deg/s].
    #[serde(default = "default_max_rate")]
    pub max_rate_dps: f64,
}

fn default_max_speed() -> f64 {
    20.0
}
fn default_max_pitch() -> f64 {
    85.0
}
fn default_max_rate() -> f64 {
    3600.0
}

impl Default for DivergenceLimits {
    fn default() -> Self {
        Self {
            max_speed_mps: default_max_speed(),
            max_pitch_deg: default_max_pitch(),
            max_rate_dps: default_max_rate(),
        }
    }
}

impl DivergenceLimits {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl Scenario {
    /// Number of integration steps, ⌈duration / dt⌉ (with a tolerance for float rounding).
    pub fn n_steps(&self) -> u64 {
        let ratio = self.duration_s / self.dt_s;
        let rounded = ratio.round();
        if (ratio - rounded).abs() < 1e-9 * ratio.max(1.0) {
            rounded as u64
        } else {
            ratio.ceil() as u64
        }
    }

    /// Steps between recorded frames.
    pub fn record_every_steps(&self) -> u64 {
        match self.record_every_s {
            Some(r) => ((r / self.dt_s).round() as u64).max(1),
            None => ((0.1 / self.dt_s - 1e-9).ceil() as u64).max(1),
        }
    }

    /// Serializes the document (pretty JSON); presets print this way.
    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// One problem with a document: the JSON path of the offending field and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldError {
    /// JSON path, e.g. `vehicles[1].initial.position_m`; `(root)` for the whole document.
    pub path: String,
    /// What is wrong, in words a user can act on.
    pub message: String,
}

impl FieldError {
    /// A new error at `path`.
    pub fn new(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self { path: path.into(), message: message.into() }
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path, self.message)
    }
}

/// Why a document was refused: every problem found, each with its path.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct ScenarioError {
    /// The problems, in document order where possible; never empty.
    pub errors: Vec<FieldError>,
}

impl ScenarioError {
    /// An error with a single problem.
    pub fn single(path: impl Into<String>, message: impl Into<String>) -> Self {
        Self { errors: vec![FieldError::new(path, message)] }
    }
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = self.errors.iter().map(|e| e.to_string()).collect();
        write!(f, "{}", parts.join("; "))
    }
}
