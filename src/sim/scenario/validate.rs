//! Range checks that make a run meaningful and safe; every problem is reported with its path.

use super::{FieldError, Scenario, ScenarioError};
use crate::sim::control::{Control, OpenLoop};
use crate::sim::model::{ParamError, VEHICLE_PRESETS, VehicleModel, VehicleParams};

/// Caps a server or CLI puts on a document, beyond the physics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Most integration steps one run may take.
    pub max_steps: u64,
    /// Most vehicles in one scenario.
    pub max_vehicles: usize,
}

impl Default for Limits {
    /// 10 million steps (27.8 h at dt = 0.01 s) and 256 vehicles.
    fn default() -> Self {
        Self { max_steps: 10_000_000, max_vehicles: 256 }
    }
}

struct Checker {
    errors: Vec<FieldError>,
}

impl Checker {
    fn err(&mut self, path: impl Into<String>, message: impl Into<String>) {
        self.errors.push(FieldError::new(path, message));
    }

    /// A finite number; returns whether it was.
    fn finite(&mut self, path: &str, x: f64) -> bool {
        if x.is_finite() {
            true
        } else {
            self.err(path, "expected a finite number");
            false
        }
    }

    fn finite3(&mut self, path: &str, v: &[f64; 3]) -> bool {
        if v.iter().all(|x| x.is_finite()) {
            true
        } else {
            self.err(path, "expected 3 finite numbers");
            false
        }
    }

    fn positive(&mut self, path: &str, x: f64) -> bool {
        if x.is_finite() && x > 0.0 {
            true
        } else {
            self.err(path, format!("expected a finite number > 0, got {x}"));
            false
        }
    }
}

impl Scenario {
    /// Checks every range; `Ok` means the scenario can be built and run.
    pub fn validate(&self, limits: &Limits) -> Result<(), ScenarioError> {
        let mut c = Checker { errors: Vec::new() };
        if self.name.trim().is_empty() {
            c.err("name", "must not be empty");
        } else if self.name.chars().count() > 200 {
            c.err("name", "must be at most 200 characters");
        }
        if self.description.chars().count() > 10_000 {
            c.err("description", "must be at most 10000 characters");
        }
        let dt_ok = if !(self.dt_s.is_finite() && self.dt_s > 0.0 && self.dt_s <= 1.0) {
            c.err("dt_s", format!("must be in (0, 1] s, got {}", self.dt_s));
            false
        } else {
            true
        };
        let duration_ok = c.positive("duration_s", self.duration_s);
        if dt_ok && duration_ok {
            let steps = self.duration_s / self.dt_s;
            if steps > limits.max_steps as f64 {
                c.err(
                    "duration_s",
                    format!(
                        "duration_s / dt_s = {steps:.0} steps exceeds the limit of {}",
                        limits.max_steps
                    ),
                );
            }
        }
        if let Some(r) = self.record_every_s
            && dt_ok
        {
            let ratio = r / self.dt_s;
            if !(r.is_finite() && r >= self.dt_s * (1.0 - 1e-9)) {
                c.err("record_every_s", format!("must be ≥ dt_s ({} s), got {r}", self.dt_s));
            } else if (ratio - ratio.round()).abs() > 1e-6 * ratio {
                c.err(
                    "record_every_s",
                    format!("must be a whole multiple of dt_s ({} s)", self.dt_s),
                );
            }
        }
        if let Some(f) = self.realtime_factor {
            c.positive("realtime_factor", f);
        }
        let d = &self.divergence;
        c.positive("divergence.max_speed_mps", d.max_speed_mps);
        c.positive("divergence.max_rate_dps", d.max_rate_dps);
        if !(d.max_pitch_deg.is_finite() && d.max_pitch_deg > 0.0 && d.max_pitch_deg < 90.0) {
            c.err("divergence.max_pitch_deg", "must be in (0, 90) deg");
        }

        if self.vehicles.is_empty() {
            c.err("vehicles", "must list at least one vehicle");
        } else if self.vehicles.len() > limits.max_vehicles {
            c.err(
                "vehicles",
                format!(
                    "{} vehicles exceed the limit of {}",
                    self.vehicles.len(),
                    limits.max_vehicles
                ),
            );
        }
        for (i, v) in self.vehicles.iter().enumerate().take(limits.max_vehicles) {
            check_vehicle(&mut c, i, v);
        }
        match &self.control {
            Control::OpenLoop(ol) => check_open_loop(&mut c, ol),
        }
        if c.errors.is_empty() { Ok(()) } else { Err(ScenarioError { errors: c.errors }) }
    }
}

fn check_vehicle(c: &mut Checker, i: usize, v: &super::VehicleSpec) {
    let base = format!("vehicles[{i}]");
    match VehicleParams::preset(&v.model) {
        None => c.err(
            format!("{base}.model"),
            format!("unknown model `{}`, expected one of {}", v.model, VEHICLE_PRESETS.join(", ")),
        ),
        Some(preset) => {
            let mut overrides_ok = true;
            for (name, value) in &v.params {
                let path = format!("{base}.params.{name}");
                if !VehicleParams::names().iter().any(|n| n == name) {
                    c.err(path, format!("unknown parameter of model `{}`", v.model));
                    overrides_ok = false;
                } else if let Some(x) = value {
                    overrides_ok &= c.finite(&path, *x);
                }
            }
            if overrides_ok {
                match preset.with_overrides(&v.params) {
                    Err(
                        ref e @ (ParamError::Unknown(ref name) | ParamError::NotOptional(ref name)),
                    ) => c.err(format!("{base}.params.{name}"), e.to_string()),
                    Err(e) => c.err(format!("{base}.params"), e.to_string()),
                    Ok(params) => {
                        if let Err(crate::sim::model::ModelError::Param { name, reason }) =
                            VehicleModel::new(params.clone())
                        {
                            c.err(format!("{base}.params.{name}"), reason);
                        } else if VehicleModel::new(params).is_err() {
                            c.err(format!("{base}.params"), "mass matrix is not positive definite");
                        }
                    }
                }
            }
        }
    }
    let init = &v.initial;
    c.finite3(&format!("{base}.initial.position_m"), &init.position_m);
    if c.finite3(&format!("{base}.initial.attitude_deg"), &init.attitude_deg)
        && init.attitude_deg[1].abs() >= 90.0
    {
        c.err(
            format!("{base}.initial.attitude_deg[1]"),
            format!("pitch must satisfy |θ| < 90 deg, got {}", init.attitude_deg[1]),
        );
    }
    c.finite3(&format!("{base}.initial.velocity_mps"), &init.velocity_mps);
    c.finite3(&format!("{base}.initial.rates_dps"), &init.rates_dps);
}

fn check_open_loop(c: &mut Checker, ol: &OpenLoop) {
    if ol.schedule.is_empty() {
        c.err("control.schedule", "must have at least one entry");
        return;
    }
    for (k, e) in ol.schedule.iter().enumerate() {
        let p = format!("control.schedule[{k}]");
        if c.finite(&format!("{p}.from_s"), e.from_s) {
            if k == 0 && e.from_s != 0.0 {
                c.err(format!("{p}.from_s"), "the first entry must start at 0 s");
            }
            if k > 0 && e.from_s <= ol.schedule[k - 1].from_s {
                c.err(
                    format!("{p}.from_s"),
                    "schedule must be sorted by strictly increasing from_s",
                );
            }
        }
        c.finite(&format!("{p}.thrust_n"), e.thrust_n);
        for (name, x) in [("stern_deg", e.stern_deg), ("rudder_deg", e.rudder_deg)] {
            if c.finite(&format!("{p}.{name}"), x) && x.abs() > 90.0 {
                c.err(format!("{p}.{name}"), format!("must be within ±90 deg, got {x}"));
            }
        }
    }
}

/// Parses and validates in one go.
pub fn scenario_from_json(json: &str, limits: &Limits) -> Result<Scenario, ScenarioError> {
    let s = super::parse_scenario(json)?;
    s.validate(limits)?;
    Ok(s)
}
