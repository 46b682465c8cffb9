//! Range checks that make a run meaningful and safe; every problem is reported with its path.

use super::{Disturbances, FieldError, Scenario, ScenarioError};
use crate::sim::control::formation::{Derivatives, GainSchedule, TrappedPolicy};
use crate::sim::control::{AutopilotGains, AutopilotSchedule, External};
use crate::sim::control::{Control, Formation, OpenLoop, push_key};
use crate::sim::model::PlantKind;
use crate::sim::model::{ParamError, VEHICLE_PRESETS, VehicleModel, VehicleParams};
use crate::sim::world::{Obstacle, Structure};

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
            Control::OpenLoop(ol) => {
                check_open_loop(&mut c, ol);
                if self.structure.is_some() {
                    c.err("structure", "only formation control uses a structure");
                }
                if !self.obstacles.is_empty() {
                    c.err("obstacles", "only formation control uses obstacles");
                }
            }
            Control::Formation(f) => {
                check_formation(&mut c, f, self.dt_s);
                match &self.structure {
                    None => c.err("structure", "formation control needs a structure"),
                    Some(s) => check_structure(&mut c, s, self.vehicles.len()),
                }
            }
            Control::External(e) => {
                check_external(&mut c, e, self.dt_s, dt_ok);
                if let Some(s) = &self.structure {
                    check_structure(&mut c, s, self.vehicles.len());
                }
            }
            Control::Autopilot(a) => {
                check_autopilot_schedule(&mut c, a, self.vehicles.len());
                if let Some(s) = &self.structure {
                    check_structure(&mut c, s, self.vehicles.len());
                }
            }
        }
        check_obstacles(&mut c, &self.obstacles);
        if let Some(sonar) = &self.sonar {
            c.positive("sonar.range_m", sonar.range_m);
            if !(sonar.azimuth_deg > 0.0 && sonar.azimuth_deg <= 180.0) {
                c.err("sonar.azimuth_deg", "must be in (0, 180] deg");
            }
            if !(sonar.elevation_deg > 0.0 && sonar.elevation_deg <= 90.0) {
                c.err("sonar.elevation_deg", "must be in (0, 90] deg");
            }
        }
        if self.plant == PlantKind::DesignModel {
            for (i, v) in self.vehicles.iter().enumerate() {
                if v.initial.attitude_deg[0] != 0.0 || v.initial.rates_dps[0] != 0.0 {
                    c.err(
                        format!("vehicles[{i}].initial"),
                        "the design model has no roll: φ and p must start at 0",
                    );
                }
            }
        }
        if let Some(d) = &self.disturbances {
            check_disturbances(&mut c, d, self, dt_ok);
        }
        if c.errors.is_empty() { Ok(()) } else { Err(ScenarioError { errors: c.errors }) }
    }
}

/// Most acoustic-link samples in flight per vehicle, ⌊latency_s / period_s⌋ + 1: each vehicle
/// keeps a ring of them, allocated when the world is built.
pub const MAX_SAMPLES_IN_FLIGHT: f64 = 1000.0;

/// Largest initial attitude dispersion per axis [deg]: the Euler kinematics are singular at
/// |θ| = 90°, and a drawn pitch beyond the divergence bound is refused when the world is built.
pub const MAX_ATTITUDE_STD_DEG: f64 = 30.0;

fn check_disturbances(c: &mut Checker, d: &Disturbances, s: &Scenario, dt_ok: bool) {
    let nonnegative3 = |c: &mut Checker, path: &str, v: &[f64; 3]| {
        if c.finite3(path, v) {
            for (k, x) in v.iter().enumerate() {
                if *x < 0.0 {
                    c.err(format!("{path}[{k}]"), format!("must be ≥ 0, got {x}"));
                }
            }
        }
    };
    if let Some(cur) = &d.current {
        c.finite3("disturbances.current.velocity_mps", &cur.velocity_mps);
        match (cur.speed_mps, cur.direction_deg) {
            (None, None) => {}
            (Some(speed), Some(direction)) => {
                if !(speed.is_finite() && speed >= 0.0) {
                    c.err(
                        "disturbances.current.speed_mps",
                        format!("must be a finite number ≥ 0, got {speed}"),
                    );
                }
                if !direction.is_finite() {
                    c.err(
                        "disturbances.current.direction_deg",
                        format!("must be a finite number, got {direction}"),
                    );
                }
            }
            (Some(_), None) => c.err(
                "disturbances.current.direction_deg",
                "is required with speed_mps (degrees clockwise from north, toward which it flows)",
            ),
            (None, Some(_)) => {
                c.err("disturbances.current.speed_mps", "is required with direction_deg")
            }
        }
        if let Some(r) = &cur.random {
            nonnegative3(c, "disturbances.current.random.std_mps", &r.std_mps);
            c.positive("disturbances.current.random.time_constant_s", r.time_constant_s);
        }
    }
    if let Some(f) = &d.position_fix
        && !(f.std_m.is_finite() && f.std_m >= 0.0)
    {
        c.err(
            "disturbances.position_fix.std_m",
            format!("must be a finite number ≥ 0, got {}", f.std_m),
        );
    }
    if let Some(l) = &d.acoustic_link {
        let multiple = |c: &mut Checker, path: &str, x: f64| {
            let ratio = x / s.dt_s;
            if dt_ok && (ratio - ratio.round()).abs() > 1e-6 * ratio.max(1.0) {
                c.err(path, format!("must be a whole multiple of dt_s ({} s), got {x}", s.dt_s));
            }
        };
        let period_ok = c.positive("disturbances.acoustic_link.period_s", l.period_s);
        if period_ok {
            multiple(c, "disturbances.acoustic_link.period_s", l.period_s);
        }
        if let Some(slot) = l.slot_s
            && c.positive("disturbances.acoustic_link.slot_s", slot)
        {
            multiple(c, "disturbances.acoustic_link.slot_s", slot);
        }
        c.positive("disturbances.acoustic_link.sound_speed_mps", l.sound_speed_mps);
        if !(l.loss_probability.is_finite() && (0.0..1.0).contains(&l.loss_probability)) {
            c.err(
                "disturbances.acoustic_link.loss_probability",
                format!("must be in [0, 1), got {}", l.loss_probability),
            );
        }
        if let Some(v) = &l.vessel {
            match (&v.position_m, &v.follow) {
                (Some(p), None) => {
                    c.finite3("disturbances.acoustic_link.vessel.position_m", p);
                }
                (None, Some(_)) => {}
                _ => c.err(
                    "disturbances.acoustic_link.vessel",
                    "needs exactly one of position_m (fixed) and follow (\"centroid\")",
                ),
            }
            if v.follow.is_some() && s.structure.is_none() {
                c.err("disturbances.acoustic_link.vessel.follow", "needs a structure to follow");
            }
        }
        if !(l.latency_s.is_finite() && l.latency_s >= 0.0) {
            c.err(
                "disturbances.acoustic_link.latency_s",
                format!("must be a finite number ≥ 0, got {}", l.latency_s),
            );
        } else {
            multiple(c, "disturbances.acoustic_link.latency_s", l.latency_s);
            if period_ok && l.latency_s / l.period_s + 1.0 > MAX_SAMPLES_IN_FLIGHT {
                c.err(
                    "disturbances.acoustic_link.latency_s",
                    format!(
                        "at most {MAX_SAMPLES_IN_FLIGHT} samples in flight: latency_s / period_s \
                         must be below {}",
                        MAX_SAMPLES_IN_FLIGHT - 1.0
                    ),
                );
            }
        }
    }
    match &s.control {
        Control::OpenLoop(_) => {
            for (present, path) in [
                (d.position_fix.is_some(), "disturbances.position_fix"),
                (d.acoustic_link.is_some(), "disturbances.acoustic_link"),
            ] {
                if present {
                    c.err(path, "only formation control uses position fixes and the acoustic link");
                }
            }
        }
        // Outside control: the navigation perturbations act on the observations (and on the
        // formation observer), which need a structure to carry the leader.
        Control::External(_) | Control::Autopilot(_) => {
            if s.structure.is_none() && d.acoustic_link.is_some() {
                c.err(
                    "disturbances.acoustic_link",
                    "the acoustic link carries the virtual \
                       leaders: it needs a structure",
                );
            }
        }
        Control::Formation(f) => {
            if f.derivatives == Derivatives::Differentiated && d.perturbs_navigation() {
                let path = if d.acoustic_link.is_some() {
                    "disturbances.acoustic_link"
                } else {
                    "disturbances.position_fix"
                };
                c.err(
                    path,
                    "not with control.derivatives = differentiated (a verification mode on \
                     exact states)",
                );
            }
        }
    }
    if let Some(disp) = &d.initial_dispersion {
        let p = "disturbances.initial_dispersion";
        nonnegative3(c, &format!("{p}.position_std_m"), &disp.position_std_m);
        nonnegative3(c, &format!("{p}.velocity_std_mps"), &disp.velocity_std_mps);
        let path = format!("{p}.attitude_std_deg");
        nonnegative3(c, &path, &disp.attitude_std_deg);
        for (k, x) in disp.attitude_std_deg.iter().enumerate() {
            if *x > MAX_ATTITUDE_STD_DEG {
                c.err(
                    format!("{path}[{k}]"),
                    format!("must be at most {MAX_ATTITUDE_STD_DEG} deg"),
                );
            }
        }
        if s.plant == PlantKind::DesignModel && disp.attitude_std_deg[0] != 0.0 {
            c.err(format!("{path}[0]"), "the design model has no roll: φ must start at 0");
        }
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
            // Serializes the whole parameter set: once per vehicle, not once per override.
            let known = VehicleParams::names();
            for (name, value) in &v.params {
                let path = param_path(&base, name);
                if !known.iter().any(|n| n == name) {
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
                    ) => c.err(param_path(&base, name), e.to_string()),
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

/// The path of parameter `name` of the vehicle at `base`; a name that is not a plain key is
/// quoted, as the parser's paths quote it.
fn param_path(base: &str, name: &str) -> String {
    let mut path = format!("{base}.params");
    push_key(&mut path, name);
    path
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

/// Longest wait for an external command [s].
pub const MAX_CONTROL_TIMEOUT_S: f64 = 3600.0;

fn check_gains(c: &mut Checker, gains: &AutopilotGains) {
    for (field, message) in gains.problems() {
        c.err(format!("control.autopilot.{field}"), message);
    }
}

fn check_external(c: &mut Checker, e: &External, dt_s: f64, dt_ok: bool) {
    if let Some(p) = e.period_s
        && c.positive("control.period_s", p)
        && dt_ok
    {
        let ratio = p / dt_s;
        if ratio < 1.0 - 1e-9 || (ratio - ratio.round()).abs() > 1e-6 * ratio.max(1.0) {
            c.err(
                "control.period_s",
                format!("must be a whole multiple of dt_s ({dt_s} s), got {p}"),
            );
        }
    }
    for (path, t) in
        [("control.timeout_s", e.timeout_s), ("control.attach_timeout_s", e.attach_timeout_s)]
    {
        if !(t.is_finite() && t > 0.0 && t <= MAX_CONTROL_TIMEOUT_S) {
            c.err(path, format!("must be in (0, {MAX_CONTROL_TIMEOUT_S}] s, got {t}"));
        }
    }
    check_gains(c, &e.autopilot);
}

fn check_autopilot_schedule(c: &mut Checker, a: &AutopilotSchedule, n_vehicles: usize) {
    check_gains(c, &a.autopilot);
    if a.schedule.is_empty() {
        c.err("control.schedule", "must have at least one entry");
        return;
    }
    for (k, e) in a.schedule.iter().enumerate() {
        let p = format!("control.schedule[{k}]");
        if c.finite(&format!("{p}.from_s"), e.from_s) {
            if e.from_s < 0.0 {
                c.err(format!("{p}.from_s"), "must be ≥ 0");
            }
            if k > 0 && e.from_s < a.schedule[k - 1].from_s {
                c.err(format!("{p}.from_s"), "schedule must be sorted by non-decreasing from_s");
            }
        }
        if let Some(v) = e.vehicle
            && v >= n_vehicles
        {
            c.err(format!("{p}.vehicle"), format!("no vehicle {v}: there are {n_vehicles}"));
        }
        if let Err((field, message)) = e.setpoint() {
            c.err(format!("{p}.{field}"), message);
        }
    }
    for i in 0..n_vehicles {
        let first = a.schedule.iter().find(|e| e.vehicle.is_none_or(|v| v == i));
        if first.is_none_or(|e| e.from_s != 0.0) {
            c.err("control.schedule", format!("vehicle {i} has no entry from 0 s"));
        }
    }
}

/// Largest damping ratio of the command filter (1 is critical damping).
pub const MAX_FILTER_ZETA: f64 = 100.0;

fn check_formation(c: &mut Checker, f: &Formation, dt_s: f64) {
    let g = &f.gains;
    let named = [
        ("k_R", g.k_range),
        ("k_u", g.k_u),
        ("k_theta", g.k_theta),
        ("k_psi", g.k_psi),
        ("k_q", g.k_q),
        ("k_r", g.k_r),
        ("c_m", g.c_m),
        ("gamma_R", g.gamma_range),
        ("gamma_u", g.gamma_u),
        ("gamma_theta", g.gamma_theta),
        ("gamma_psi", g.gamma_psi),
        ("gamma_q", g.gamma_q),
        ("gamma_r", g.gamma_r),
    ];
    for (name, x) in named {
        c.positive(&format!("control.gains.{name}"), x);
    }
    if !(g.gamma_gamma.is_finite() && g.gamma_gamma >= 0.0) {
        c.err("control.gains.gamma_gamma", "must be a finite number ≥ 0");
    }
    if let Some(rule) = &f.trapped
        && rule.policy == TrappedPolicy::Replan
        && f.derivatives == Derivatives::Differentiated
    {
        c.err(
            "control.trapped.policy",
            "`replan` needs derivatives `command_filter` (the verification mode differentiates \
             the structure's own leaders)",
        );
    }
    let p = &f.potential;
    if c.positive("control.potential.a_m", p.a_m) && !(p.b_m.is_finite() && p.b_m >= p.a_m) {
        c.err("control.potential.b_m", format!("must be ≥ a_m ({})", p.a_m));
    }
    c.positive("control.potential.c", p.c);
    if !(p.h > 0.0 && p.h < 1.0) {
        c.err("control.potential.h", "must be in (0, 1)");
    }
    if let GainSchedule::Factor(s) = f.gain_schedule {
        c.positive("control.gain_schedule", s);
    }
    if let Some(u) = f.u_min_mps
        && !(u.is_finite() && u >= 0.0)
    {
        c.err("control.u_min_mps", "must be a finite number ≥ 0 or null");
    }
    if let Some(u) = f.u_max_mps
        && c.positive("control.u_max_mps", u)
        && f.u_min_mps.is_some_and(|lo| lo >= u)
    {
        c.err("control.u_max_mps", "must be greater than u_min_mps");
    }
    if c.positive("control.command_filter.omega_radps", f.command_filter.omega_radps)
        && f.command_filter.omega_radps * dt_s > 10.0
    {
        c.err(
            "control.command_filter.omega_radps",
            "ω·dt beyond 10: the filter cannot be sampled at this dt",
        );
    }
    // The filter's step matrix is e^{A dt}, A = [[0, 1], [−ω², −2ζω]]; with ω·dt ≤ 10 its
    // eigenvalues grow with ζ only. At ζ = 1e62 the norm estimate of nalgebra's scaling and
    // squaring overflowed, its squaring loop never ended, and World::new never returned
    // (found by tests/fuzz_scenarios.rs).
    if c.positive("control.command_filter.zeta", f.command_filter.zeta)
        && f.command_filter.zeta > MAX_FILTER_ZETA
    {
        c.err("control.command_filter.zeta", format!("must be at most {MAX_FILTER_ZETA}"));
    }
    if let Some(t) = &f.trapped {
        c.positive("control.trapped.range_m", t.range_m);
        c.positive("control.trapped.duration_s", t.duration_s);
    }
}

/// Most motion segments a structure may have. A run keeps convergence counters per vehicle
/// and segment, and the summary reports a reconvergence time for each, so memory grows with
/// vehicles × segments: without a cap, a 1.8 MB document (128 vehicles, 30 813 segments) grew
/// the heap by 136 MB while its world was built and stepped (found by tests/fuzz_scenarios.rs).
pub const MAX_MOTION_SEGMENTS: usize = 1000;

fn check_structure(c: &mut Checker, s: &Structure, n_vehicles: usize) {
    if s.leaders_m.len() != n_vehicles {
        c.err(
            "structure.leaders_m",
            format!(
                "needs one leader per vehicle: {} leaders for {n_vehicles} vehicles",
                s.leaders_m.len()
            ),
        );
    }
    for (i, l) in s.leaders_m.iter().enumerate() {
        c.finite3(&format!("structure.leaders_m[{i}]"), l);
    }
    if s.motion.is_empty() {
        c.err("structure.motion", "must have at least one segment");
    }
    if s.motion.len() > MAX_MOTION_SEGMENTS {
        c.err(
            "structure.motion",
            format!("at most {MAX_MOTION_SEGMENTS} segments, got {}", s.motion.len()),
        );
        return;
    }
    for (k, m) in s.motion.iter().enumerate() {
        let p = format!("structure.motion[{k}]");
        if c.finite(&format!("{p}.from_s"), m.from_s) {
            if k == 0 && m.from_s != 0.0 {
                c.err(format!("{p}.from_s"), "the first segment must start at 0 s");
            }
            if k > 0 && m.from_s <= s.motion[k - 1].from_s {
                c.err(format!("{p}.from_s"), "motion must be sorted by strictly increasing from_s");
            }
        }
        c.positive(&format!("{p}.speed_mps"), m.speed_mps);
        if !(m.pitch_deg.is_finite() && m.pitch_deg.abs() < 90.0) {
            c.err(format!("{p}.pitch_deg"), "must satisfy |pitch| < 90 deg");
        }
        if let Some(y) = m.yaw_deg {
            c.finite(&format!("{p}.yaw_deg"), y);
        }
        if let Some(r) = m.yaw_rate_dps {
            c.finite(&format!("{p}.yaw_rate_dps"), r);
        }
    }
}

/// Most obstacles a scenario may hold (each vehicle's sonar memory is a 64-bit set).
pub const MAX_OBSTACLES: usize = 64;

fn check_obstacles(c: &mut Checker, obstacles: &[Obstacle]) {
    if obstacles.len() > MAX_OBSTACLES {
        c.err("obstacles", format!("at most {MAX_OBSTACLES} obstacles"));
        return;
    }
    for (k, o) in obstacles.iter().enumerate() {
        check_obstacle(c, &format!("obstacles[{k}]"), o);
    }
}

/// The range errors of one obstacle at `path` (an operator's `add_obstacle`, say).
pub fn obstacle_errors(path: &str, o: &Obstacle) -> Vec<FieldError> {
    let mut c = Checker { errors: Vec::new() };
    check_obstacle(&mut c, path, o);
    c.errors
}

fn check_obstacle(c: &mut Checker, path: &str, o: &Obstacle) {
    match o {
        Obstacle::Sphere(s) => {
            let p = format!("{path}.sphere");
            c.finite3(&format!("{p}.center_m"), &s.center_m);
            c.positive(&format!("{p}.radius_m"), s.radius_m);
        }
        Obstacle::Cylinder(cy) => {
            let p = format!("{path}.cylinder");
            if !cy.center_m.iter().all(|x| x.is_finite()) {
                c.err(format!("{p}.center_m"), "expected 2 finite numbers");
            }
            c.positive(&format!("{p}.radius_m"), cy.radius_m);
            // Written so that NaN also fails.
            if let (Some(top), Some(bottom)) = (cy.z_min_m, cy.z_max_m)
                && top.partial_cmp(&bottom) != Some(std::cmp::Ordering::Less)
            {
                c.err(format!("{p}.z_max_m"), "must be greater than z_min_m");
            }
        }
        Obstacle::Box(b) => {
            let p = format!("{path}.box");
            if c.finite3(&format!("{p}.min_m"), &b.min_m)
                && c.finite3(&format!("{p}.max_m"), &b.max_m)
                && !(0..3).all(|j| b.min_m[j] < b.max_m[j])
            {
                c.err(format!("{p}.max_m"), "every coordinate must exceed min_m's");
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
