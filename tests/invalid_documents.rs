//! Bad scenario documents are refused, and every error names the JSON path of the offending
//! field (`docs/contracts.md`, "The scenario document"): through the library and through the CLI.
//!
//! Missing and duplicate fields are reported at the field's own path (serde raises them at the
//! parent object), and syntax errors never carry serde_path_to_error's `?` placeholder.

use Doc::{Edit, Text};
use serde_json::{Value, json};
use shoal::sim::scenario::{Limits, preset, scenario_from_json};
use std::path::PathBuf;
use std::process::{Command, Output};

/// The valid `remus-turn` preset as a JSON value.
fn base() -> Value {
    serde_json::to_value(preset("remus-turn").expect("preset remus-turn exists"))
        .expect("a preset serializes")
}

/// The valid `remus-turn` preset as JSON text.
fn base_text() -> String {
    serde_json::to_string_pretty(&base()).expect("a value serializes")
}

/// The valid preset's text cut just after the first occurrence of `marker`.
fn truncated_after(marker: &str) -> String {
    let t = base_text();
    let end = t.find(marker).expect("marker in the preset") + marker.len();
    t[..end].to_string()
}

/// Sets the value at JSON `pointer` (RFC 6901), creating missing objects on the way; an
/// array index must exist.
fn set(doc: &mut Value, pointer: &str, value: Value) {
    let (parent, key) = pointer.rsplit_once('/').expect("pointer starts with /");
    let mut at = doc;
    for seg in parent.split('/').skip(1) {
        at = match at {
            Value::Array(items) => &mut items[seg.parse::<usize>().expect("array index")],
            Value::Object(map) => map.entry(seg).or_insert_with(|| json!({})),
            other => panic!("cannot descend into {other} at `{seg}` of {pointer}"),
        };
    }
    match at {
        Value::Array(items) => items[key.parse::<usize>().expect("array index")] = value,
        Value::Object(map) => {
            map.insert(key.to_string(), value);
        }
        other => panic!("cannot set `{key}` in {other} ({pointer})"),
    }
}

/// Removes the object member at JSON `pointer`, which must exist.
fn remove(doc: &mut Value, pointer: &str) {
    let (parent, key) = pointer.rsplit_once('/').expect("pointer starts with /");
    let removed =
        doc.pointer_mut(parent).and_then(Value::as_object_mut).and_then(|m| m.shift_remove(key));
    assert!(removed.is_some(), "nothing to remove at {pointer}");
}

/// How a case makes its bad document.
enum Doc {
    /// Edit the valid preset.
    Edit(fn(&mut Value)),
    /// Raw text (for syntax errors).
    Text(fn() -> String),
}

struct Case {
    name: &'static str,
    doc: Doc,
    /// Expected `FieldError.path`, exactly.
    path: &'static str,
    /// Expected substring of that error's message.
    message: &'static str,
}

impl Case {
    fn text(&self) -> String {
        match self.doc {
            Doc::Text(make) => make(),
            Doc::Edit(edit) => {
                let mut doc = base();
                edit(&mut doc);
                serde_json::to_string_pretty(&doc).expect("a value serializes")
            }
        }
    }
}

const fn case(name: &'static str, doc: Doc, path: &'static str, message: &'static str) -> Case {
    Case { name, doc, path, message }
}

fn cases() -> Vec<Case> {
    vec![
        // Syntax.
        case(
            "syntax error",
            Text(|| r#"{"name": "x", "duration_s": 60,, }"#.into()),
            "(root)",
            "line 1 column",
        ),
        case(
            "missing colon",
            Text(|| r#"{"name": "x", "duration_s" 60}"#.into()),
            "(root)",
            "expected `:`",
        ),
        case(
            "trailing comma in a schedule entry",
            Text(|| base_text().replace("\"rudder_deg\": 10.0", "\"rudder_deg\": 10.0,")),
            "control.schedule[0]",
            "trailing comma",
        ),
        case(
            "truncated after a root member",
            Text(|| truncated_after("\"duration_s\": 60.0,")),
            "(root)",
            "EOF while parsing",
        ),
        case(
            "truncated inside the schedule",
            Text(|| truncated_after("\"schedule\": [")),
            "control.schedule",
            "EOF while parsing a list",
        ),
        case("empty document", Text(String::new), "(root)", "EOF while parsing"),
        case("trailing garbage", Text(|| base_text() + "\n{}"), "(root)", "trailing characters"),
        case("root is null", Text(|| "null".into()), "(root)", "invalid type: null"),
        case("root is an empty array", Text(|| "[]".into()), "(root)", "expected struct Scenario"),
        case("root is a string", Text(|| r#""remus-turn""#.into()), "(root)", "invalid type"),
        // Missing required fields.
        case("missing name", Edit(|d| remove(d, "/name")), "name", "missing field `name`"),
        case(
            "missing duration_s",
            Edit(|d| remove(d, "/duration_s")),
            "duration_s",
            "missing field `duration_s`",
        ),
        case("missing dt_s", Edit(|d| remove(d, "/dt_s")), "dt_s", "missing field `dt_s`"),
        case(
            "missing vehicles",
            Edit(|d| remove(d, "/vehicles")),
            "vehicles",
            "missing field `vehicles`",
        ),
        case(
            "missing control",
            Edit(|d| remove(d, "/control")),
            "control",
            "missing field `control`",
        ),
        case(
            "missing control.kind",
            Edit(|d| remove(d, "/control/kind")),
            "control.kind",
            "missing field `kind`",
        ),
        case(
            "missing control.schedule",
            Edit(|d| remove(d, "/control/schedule")),
            "control.schedule",
            "missing field `schedule`",
        ),
        case(
            "missing initial",
            Edit(|d| remove(d, "/vehicles/0/initial")),
            "vehicles[0].initial",
            "missing field `initial`",
        ),
        case(
            "missing position_m",
            Edit(|d| remove(d, "/vehicles/0/initial/position_m")),
            "vehicles[0].initial.position_m",
            "missing field `position_m`",
        ),
        case(
            "missing thrust_n in a schedule entry",
            Edit(|d| remove(d, "/control/schedule/0/thrust_n")),
            "control.schedule[0].thrust_n",
            "missing field `thrust_n`",
        ),
        // Unknown fields.
        case(
            "unknown field at the root",
            Edit(|d| set(d, "/colour", json!("yellow"))),
            "colour",
            "unknown field `colour`",
        ),
        case(
            "unknown field in a vehicle",
            Edit(|d| set(d, "/vehicles/0/colour", json!("yellow"))),
            "vehicles[0].colour",
            "unknown field `colour`",
        ),
        case(
            "unknown field in initial",
            Edit(|d| set(d, "/vehicles/0/initial/positon_m", json!([0, 0, 0]))),
            "vehicles[0].initial.positon_m",
            "unknown field `positon_m`",
        ),
        case(
            "unknown field in a schedule entry",
            Edit(|d| set(d, "/control/schedule/0/ruder_deg", json!(10))),
            "control.schedule[0].ruder_deg",
            "unknown field `ruder_deg`",
        ),
        case(
            "unknown field in open_loop control",
            Edit(|d| set(d, "/control/gains", json!({}))),
            "control.gains",
            "unknown field `gains`",
        ),
        case(
            "unknown field in divergence",
            Edit(|d| set(d, "/divergence/max_speed", json!(5))),
            "divergence.max_speed",
            "unknown field `max_speed`",
        ),
        // Keys that are not plain names are quoted in paths (found by tests/fuzz_scenarios.rs:
        // an empty key at the root was reported at `(root)`, naming no field).
        case(
            "empty key at the root",
            Edit(|d| set(d, "/", json!(1))),
            "[\"\"]",
            "unknown field ``",
        ),
        case(
            "key `?` at the root",
            Edit(|d| set(d, "/?", json!(1))),
            "[\"?\"]",
            "unknown field `?`",
        ),
        case(
            "key with a dot in a vehicle",
            Edit(|d| set(d, "/vehicles/0/a.b", json!(1))),
            "vehicles[0][\"a.b\"]",
            "unknown field `a.b`",
        ),
        case(
            "parameter name with a dot",
            Edit(|d| set(d, "/vehicles/0/params/x.y", json!(1))),
            "vehicles[0].params[\"x.y\"]",
            "unknown parameter",
        ),
        case(
            "empty key in control",
            Edit(|d| set(d, "/control/", json!(1))),
            "control[\"\"]",
            "unknown field ``",
        ),
        case(
            "key holding control characters in control",
            Edit(|d| set(d, "/control/\u{1}x\u{1}y", json!(1))),
            "control[\"\\u0001x\\u0001y\"]",
            "unknown field `\u{1}x\u{1}y`",
        ),
        // Control kind.
        case(
            "unknown control kind",
            Edit(|d| set(d, "/control/kind", json!("pid"))),
            "control.kind",
            "unknown kind `pid`",
        ),
        case(
            "control kind not a string",
            Edit(|d| set(d, "/control/kind", json!(1))),
            "control.kind",
            "expected a string",
        ),
        case(
            "control not an object",
            Edit(|d| set(d, "/control", json!("open_loop"))),
            "control",
            "invalid type",
        ),
        // Wrong types.
        case(
            "string instead of a number",
            Edit(|d| set(d, "/duration_s", json!("60"))),
            "duration_s",
            "invalid type: string",
        ),
        case(
            "\"NaN\" as a string",
            Edit(|d| set(d, "/dt_s", json!("NaN"))),
            "dt_s",
            "invalid type: string \"NaN\"",
        ),
        case(
            "null for a required number",
            Edit(|d| set(d, "/duration_s", Value::Null)),
            "duration_s",
            "invalid type: null",
        ),
        case(
            "string in position_m",
            Edit(|d| set(d, "/vehicles/0/initial/position_m/1", json!("1"))),
            "vehicles[0].initial.position_m[1]",
            "invalid type: string",
        ),
        case(
            "string thrust in a schedule entry",
            Edit(|d| set(d, "/control/schedule/0/thrust_n", json!("3.86"))),
            "control.schedule[0].thrust_n",
            "invalid type: string",
        ),
        case(
            "vehicles not a list",
            Edit(|d| set(d, "/vehicles", json!({}))),
            "vehicles",
            "invalid type: map",
        ),
        case(
            "params value is a string",
            Edit(|d| set(d, "/vehicles/0/params/buoyancy_n", json!("300"))),
            "vehicles[0].params.buoyancy_n",
            "invalid type: string",
        ),
        case(
            "position_m with 2 numbers",
            Edit(|d| set(d, "/vehicles/0/initial/position_m", json!([0, 0]))),
            "vehicles[0].initial.position_m",
            "invalid length 2",
        ),
        case(
            "position_m with 4 numbers",
            Edit(|d| set(d, "/vehicles/0/initial/position_m", json!([0, 0, 0, 0]))),
            "vehicles[0].initial.position_m",
            // The message says "trailing characters", not "invalid length"; see the report.
            "trailing characters",
        ),
        case(
            "number out of range (1e400)",
            Text(|| base_text().replace("\"dt_s\": 0.01", "\"dt_s\": 1e400")),
            "dt_s",
            "number out of range",
        ),
        case(
            "number out of range inside control",
            Text(|| base_text().replace("\"rudder_deg\": 10.0", "\"rudder_deg\": -1e400")),
            "control.schedule[0].rudder_deg",
            "number out of range",
        ),
        case(
            "duplicate field",
            Text(|| base_text().replacen("\"dt_s\"", "\"dt_s\": 0.02, \"dt_s\"", 1)),
            "dt_s",
            "duplicate field `dt_s`",
        ),
        // Time ranges.
        case("dt_s = 0", Edit(|d| set(d, "/dt_s", json!(0))), "dt_s", "(0, 1]"),
        case("negative dt_s", Edit(|d| set(d, "/dt_s", json!(-0.01))), "dt_s", "(0, 1]"),
        case("dt_s = 2", Edit(|d| set(d, "/dt_s", json!(2))), "dt_s", "(0, 1]"),
        case("duration_s = 0", Edit(|d| set(d, "/duration_s", json!(0))), "duration_s", "> 0"),
        case(
            "negative duration_s",
            Edit(|d| set(d, "/duration_s", json!(-5))),
            "duration_s",
            "> 0",
        ),
        case(
            "steps over the cap",
            Edit(|d| {
                set(d, "/duration_s", json!(1e9));
                set(d, "/dt_s", json!(0.01));
            }),
            "duration_s",
            "exceeds the limit",
        ),
        case(
            "record_every_s not a multiple of dt_s",
            Edit(|d| set(d, "/record_every_s", json!(0.015))),
            "record_every_s",
            "whole multiple",
        ),
        case(
            "record_every_s smaller than dt_s",
            Edit(|d| set(d, "/record_every_s", json!(0.005))),
            "record_every_s",
            "≥ dt_s",
        ),
        case(
            "realtime_factor = 0",
            Edit(|d| set(d, "/realtime_factor", json!(0))),
            "realtime_factor",
            "> 0",
        ),
        case(
            "negative realtime_factor",
            Edit(|d| set(d, "/realtime_factor", json!(-1))),
            "realtime_factor",
            "> 0",
        ),
        case("empty name", Edit(|d| set(d, "/name", json!("  "))), "name", "must not be empty"),
        case(
            "divergence pitch limit at 90",
            Edit(|d| set(d, "/divergence/max_pitch_deg", json!(90))),
            "divergence.max_pitch_deg",
            "(0, 90)",
        ),
        // Vehicles.
        case(
            "|pitch| = 90",
            Edit(|d| set(d, "/vehicles/0/initial/attitude_deg/1", json!(90))),
            "vehicles[0].initial.attitude_deg[1]",
            "|θ| < 90",
        ),
        case(
            "pitch -120",
            Edit(|d| set(d, "/vehicles/0/initial/attitude_deg/1", json!(-120))),
            "vehicles[0].initial.attitude_deg[1]",
            "|θ| < 90",
        ),
        case(
            "empty vehicles list",
            Edit(|d| set(d, "/vehicles", json!([]))),
            "vehicles",
            "at least one vehicle",
        ),
        case(
            "too many vehicles",
            Edit(|d| {
                let one = d["vehicles"][0].clone();
                d["vehicles"] = Value::Array(vec![one; Limits::default().max_vehicles + 1]);
            }),
            "vehicles",
            "exceed the limit",
        ),
        case(
            "unknown model",
            Edit(|d| set(d, "/vehicles/0/model", json!("remus600"))),
            "vehicles[0].model",
            "unknown model `remus600`",
        ),
        case(
            "unknown param name",
            Edit(|d| set(d, "/vehicles/0/params/bouyancy_n", json!(300))),
            "vehicles[0].params.bouyancy_n",
            "unknown parameter",
        ),
        case(
            "unknown param in the second vehicle",
            Edit(|d| {
                let one = d["vehicles"][0].clone();
                d["vehicles"].as_array_mut().expect("vehicles is a list").push(one);
                set(d, "/vehicles/1/params/bouyancy_n", json!(300));
            }),
            "vehicles[1].params.bouyancy_n",
            "unknown parameter",
        ),
        case(
            "negative fin_limit_deg",
            Edit(|d| set(d, "/vehicles/0/params/fin_limit_deg", json!(-20))),
            "vehicles[0].params.fin_limit_deg",
            "(0, 90]",
        ),
        case(
            "null for a non-optional param (weight_n)",
            Edit(|d| set(d, "/vehicles/0/params/weight_n", Value::Null)),
            "vehicles[0].params.weight_n",
            "cannot be null",
        ),
        case(
            "negative buoyancy",
            Edit(|d| set(d, "/vehicles/0/params/buoyancy_n", json!(-1))),
            "vehicles[0].params.buoyancy_n",
            "≥ 0",
        ),
        case(
            "zero weight",
            Edit(|d| set(d, "/vehicles/0/params/weight_n", json!(0))),
            "vehicles[0].params.weight_n",
            "positive",
        ),
        // Open-loop schedule.
        case(
            "schedule empty",
            Edit(|d| set(d, "/control/schedule", json!([]))),
            "control.schedule",
            "at least one entry",
        ),
        case(
            "schedule not sorted",
            Edit(|d| {
                set(
                    d,
                    "/control/schedule",
                    json!([
                        {"from_s": 0, "thrust_n": 3.86},
                        {"from_s": 20, "thrust_n": 3.86},
                        {"from_s": 10, "thrust_n": 3.86},
                    ]),
                )
            }),
            "control.schedule[2].from_s",
            "strictly increasing",
        ),
        case(
            "schedule with a repeated from_s",
            Edit(|d| {
                set(
                    d,
                    "/control/schedule",
                    json!([{"from_s": 0, "thrust_n": 3.86}, {"from_s": 0, "thrust_n": 1}]),
                )
            }),
            "control.schedule[1].from_s",
            "strictly increasing",
        ),
        case(
            "schedule first entry not at 0",
            Edit(|d| set(d, "/control/schedule/0/from_s", json!(5))),
            "control.schedule[0].from_s",
            "start at 0",
        ),
        case(
            "rudder_deg beyond 90",
            Edit(|d| set(d, "/control/schedule/0/rudder_deg", json!(95))),
            "control.schedule[0].rudder_deg",
            "±90",
        ),
        case(
            "stern_deg beyond -90",
            Edit(|d| set(d, "/control/schedule/0/stern_deg", json!(-91))),
            "control.schedule[0].stern_deg",
            "±90",
        ),
        // Command filter (formation control): found by tests/fuzz_scenarios.rs, ζ = 1e62 made
        // World::new loop forever in the filter's matrix exponential.
        case(
            "command filter damping beyond the cap",
            Edit(|d| {
                *d = serde_json::to_value(preset("paper-fig1").expect("preset paper-fig1"))
                    .expect("a preset serializes");
                set(d, "/control/command_filter/zeta", json!(1e62));
            }),
            "control.command_filter.zeta",
            "at most 100",
        ),
        // Structure (formation control).
        case(
            "more motion segments than the cap",
            Edit(|d| {
                *d = serde_json::to_value(preset("paper-fig1").expect("preset paper-fig1"))
                    .expect("a preset serializes");
                let segments: Vec<Value> =
                    (0..1001).map(|i| json!({"from_s": f64::from(i), "speed_mps": 3.0})).collect();
                set(d, "/structure/motion", Value::Array(segments));
            }),
            "structure.motion",
            "at most 1000 segments",
        ),
        // Disturbances (README, "Disturbances").
        case(
            "unknown field in disturbances",
            Edit(|d| set(d, "/disturbances/wind", json!({}))),
            "disturbances.wind",
            "unknown field `wind`",
        ),
        case(
            "unknown field in the current",
            Edit(|d| set(d, "/disturbances/current/speed_knots", json!(1))),
            "disturbances.current.speed_knots",
            "unknown field `speed_knots`",
        ),
        case(
            "a current speed without its direction",
            Edit(|d| set(d, "/disturbances/current/speed_mps", json!(0.3))),
            "disturbances.current.direction_deg",
            "is required with speed_mps",
        ),
        case(
            "a negative current speed",
            Edit(|d| {
                set(d, "/disturbances/current/speed_mps", json!(-0.3));
                set(d, "/disturbances/current/direction_deg", json!(90));
            }),
            "disturbances.current.speed_mps",
            "must be a finite number ≥ 0, got -0.3",
        ),
        case(
            "an unknown leader prediction",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/control/leader_prediction", json!("kalman"));
            }),
            "control.leader_prediction",
            "unknown variant `kalman`",
        ),
        case(
            "an unknown velocity source",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/control/velocity_source", json!("dvl"));
            }),
            "control.velocity_source",
            "unknown variant `dvl`",
        ),
        case(
            "seed is negative",
            Edit(|d| set(d, "/disturbances/seed", json!(-1))),
            "disturbances.seed",
            "invalid value",
        ),
        case(
            "seed is not an integer",
            Edit(|d| set(d, "/disturbances/seed", json!(1.5))),
            "disturbances.seed",
            "invalid type",
        ),
        case(
            "current velocity beyond f64 (JSON has no infinity)",
            Text(|| {
                let mut doc = base();
                set(&mut doc, "/disturbances/current/velocity_mps", json!([123456789, 0, 0]));
                serde_json::to_string(&doc).unwrap().replace("123456789", "1e999")
            }),
            "disturbances.current.velocity_mps[0]",
            "number out of range",
        ),
        case(
            "current velocity with two numbers",
            Edit(|d| set(d, "/disturbances/current/velocity_mps", json!([0.5, 0]))),
            "disturbances.current.velocity_mps",
            "expected an array of length 3",
        ),
        case(
            "random current with a negative std",
            Edit(|d| {
                set(d, "/disturbances/current/random/std_mps", json!([0.1, -0.1, 0]));
                set(d, "/disturbances/current/random/time_constant_s", json!(300));
            }),
            "disturbances.current.random.std_mps[1]",
            "≥ 0",
        ),
        case(
            "random current with a zero time constant",
            Edit(|d| {
                set(d, "/disturbances/current/random/std_mps", json!([0.1, 0.1, 0]));
                set(d, "/disturbances/current/random/time_constant_s", json!(0));
            }),
            "disturbances.current.random.time_constant_s",
            "> 0",
        ),
        case(
            "random current without a time constant",
            Edit(|d| set(d, "/disturbances/current/random/std_mps", json!([0.1, 0.1, 0]))),
            "disturbances.current.random.time_constant_s",
            "missing field `time_constant_s`",
        ),
        case(
            "initial dispersion with a negative std",
            Edit(|d| {
                set(d, "/disturbances/initial_dispersion/position_std_m", json!([1, 1, -0.5]))
            }),
            "disturbances.initial_dispersion.position_std_m[2]",
            "≥ 0",
        ),
        case(
            "initial dispersion of the attitude beyond the cap",
            Edit(|d| {
                set(d, "/disturbances/initial_dispersion/attitude_std_deg", json!([0, 45, 0]))
            }),
            "disturbances.initial_dispersion.attitude_std_deg[1]",
            "at most 30",
        ),
        case(
            "position fixes under open-loop control",
            Edit(|d| set(d, "/disturbances/position_fix/std_m", json!(0.5))),
            "disturbances.position_fix",
            "only formation control",
        ),
        case(
            "an acoustic link under open-loop control",
            Edit(|d| set(d, "/disturbances/acoustic_link/period_s", json!(1.0))),
            "disturbances.acoustic_link",
            "only formation control",
        ),
        case(
            "position fix with a negative std",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/position_fix/std_m", json!(-0.5));
            }),
            "disturbances.position_fix.std_m",
            "≥ 0",
        ),
        case(
            "position fix std not a number",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/position_fix/std_m", json!("half a metre"));
            }),
            "disturbances.position_fix.std_m",
            "invalid type",
        ),
        case(
            "acoustic link period zero",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/period_s", json!(0));
            }),
            "disturbances.acoustic_link.period_s",
            "> 0",
        ),
        case(
            "acoustic link period not a multiple of dt",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/period_s", json!(0.015));
            }),
            "disturbances.acoustic_link.period_s",
            "whole multiple of dt_s",
        ),
        case(
            "acoustic link latency negative",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/period_s", json!(1));
                set(d, "/disturbances/acoustic_link/latency_s", json!(-0.5));
            }),
            "disturbances.acoustic_link.latency_s",
            "≥ 0",
        ),
        case(
            "acoustic link latency not a multiple of dt",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/period_s", json!(1));
                set(d, "/disturbances/acoustic_link/latency_s", json!(0.505));
            }),
            "disturbances.acoustic_link.latency_s",
            "whole multiple of dt_s",
        ),
        case(
            "acoustic link with too many samples in flight",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/period_s", json!(0.01));
                set(d, "/disturbances/acoustic_link/latency_s", json!(100));
            }),
            "disturbances.acoustic_link.latency_s",
            "samples in flight",
        ),
        case(
            "acoustic link with an unknown dead reckoning",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/period_s", json!(1));
                set(d, "/disturbances/acoustic_link/dead_reckoning", json!("compass"));
            }),
            "disturbances.acoustic_link.dead_reckoning",
            "unknown variant `compass`",
        ),
        case(
            "acoustic link without a period",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/disturbances/acoustic_link/latency_s", json!(1));
            }),
            "disturbances.acoustic_link.period_s",
            "missing field `period_s`",
        ),
        case(
            "an acoustic link with the differentiated verification mode",
            Edit(|d| {
                *d = paper_fig1();
                set(d, "/control/derivatives", json!("differentiated"));
                set(d, "/disturbances/acoustic_link/period_s", json!(1));
            }),
            "disturbances.acoustic_link",
            "differentiated",
        ),
    ]
}

/// The valid `paper-fig1` preset (formation control) as a JSON value.
fn paper_fig1() -> Value {
    serde_json::to_value(preset("paper-fig1").expect("preset paper-fig1")).expect("serializes")
}

/// `None` if `case` is refused with an error at its path; otherwise what went wrong.
fn check(case: &Case) -> Option<String> {
    let errors = match scenario_from_json(&case.text(), &Limits::default()) {
        Ok(_) => return Some("accepted".to_string()),
        Err(e) => e.errors,
    };
    let found = errors.iter().any(|e| e.path == case.path && e.message.contains(case.message));
    (!found).then(|| {
        let got: Vec<String> =
            errors.iter().map(|e| format!("`{}`: {}", e.path, e.message)).collect();
        format!("got [{}]", got.join("; "))
    })
}

/// Checks the cases `select` picks; panics naming every case that fails.
fn check_cases(select: impl Fn(&Case) -> bool) {
    let mut failures = Vec::new();
    let mut n = 0;
    for case in cases().iter().filter(|c| select(c)) {
        n += 1;
        if let Some(problem) = check(case) {
            failures.push(format!(
                "case `{}`: expected an error at `{}` containing {:?}; {problem}",
                case.name, case.path, case.message
            ));
        }
    }
    assert!(n > 0, "no cases selected");
    assert!(
        failures.is_empty(),
        "{} of {n} cases failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn the_base_document_is_valid() {
    scenario_from_json(&base_text(), &Limits::default()).expect("remus-turn is valid");
}

#[test]
fn the_table_has_enough_distinct_cases() {
    let cases = cases();
    assert!(cases.len() >= 30, "only {} cases", cases.len());
    let mut names: Vec<&str> = cases.iter().map(|c| c.name).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), cases.len(), "case names must be unique");
}

#[test]
fn bad_documents_are_refused_with_their_path() {
    check_cases(|_| true);
}

/// Fails until the bugs marked in the table are fixed in src/.

#[test]
fn independent_problems_are_all_reported() {
    let mut doc = base();
    set(&mut doc, "/dt_s", json!(0));
    set(&mut doc, "/realtime_factor", json!(-1));
    set(&mut doc, "/vehicles/0/initial/attitude_deg/1", json!(95));
    set(&mut doc, "/vehicles/0/params/bouyancy_n", json!(300));
    set(&mut doc, "/control/schedule/0/rudder_deg", json!(100));
    let text = serde_json::to_string(&doc).expect("a value serializes");
    let errors = scenario_from_json(&text, &Limits::default()).expect_err("refused").errors;
    for e in &errors {
        assert!(!e.path.is_empty(), "empty path in {e:?}");
    }
    let mut paths: Vec<&str> = errors.iter().map(|e| e.path.as_str()).collect();
    paths.sort_unstable();
    paths.dedup();
    for want in [
        "dt_s",
        "realtime_factor",
        "vehicles[0].initial.attitude_deg[1]",
        "vehicles[0].params.bouyancy_n",
        "control.schedule[0].rudder_deg",
    ] {
        assert!(paths.contains(&want), "no error at `{want}` in {errors:?}");
    }
    assert!(paths.len() >= 3, "{errors:?}");
}

// ---- CLI ----

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let dir = std::env::temp_dir()
            .join(format!("shoal-invalid-documents-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("create temp dir");
        Self(dir)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, text).expect("write temp file");
        path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn shoal(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shoal")).args(args).output().expect("run shoal")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A document that parses but fails validation at `dt_s`.
fn bad_dt_text() -> String {
    let mut doc = base();
    set(&mut doc, "/dt_s", json!(0));
    serde_json::to_string_pretty(&doc).expect("a value serializes")
}

/// A document that does not parse, with an error at `vehicles[0].initial.position_m`.
fn bad_position_text() -> String {
    let mut doc = base();
    set(&mut doc, "/vehicles/0/initial/position_m", json!([0, 0]));
    serde_json::to_string_pretty(&doc).expect("a value serializes")
}

#[test]
fn cli_validate_refuses_a_bad_file_with_its_path() {
    let dir = TempDir::new("validate-bad");
    for (name, text, path) in [
        ("bad_dt.json", bad_dt_text(), "dt_s"),
        ("bad_position.json", bad_position_text(), "vehicles[0].initial.position_m"),
    ] {
        let file = dir.write(name, &text);
        let out = shoal(&["validate".as_ref(), file.as_os_str()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {out:?}");
        assert!(stderr(&out).contains(path), "{name}: no `{path}` in stderr: {}", stderr(&out));
    }
}

#[test]
fn cli_validate_accepts_a_good_file() {
    let dir = TempDir::new("validate-good");
    let file = dir.write("good.json", &base_text());
    let out = shoal(&["validate".as_ref(), file.as_os_str()]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert!(stdout(&out).contains("valid"), "{}", stdout(&out));
}

#[test]
fn cli_run_refuses_a_bad_file_with_its_path() {
    let dir = TempDir::new("run-bad");
    for (name, text, path) in [
        ("bad_dt.json", bad_dt_text(), "dt_s"),
        ("bad_position.json", bad_position_text(), "vehicles[0].initial.position_m"),
    ] {
        let file = dir.write(name, &text);
        let out = shoal(&["run".as_ref(), file.as_os_str()]);
        assert_eq!(out.status.code(), Some(2), "{name}: {out:?}");
        assert!(stderr(&out).contains(path), "{name}: no `{path}` in stderr: {}", stderr(&out));
        assert!(stdout(&out).is_empty(), "{name}: printed a summary: {}", stdout(&out));
    }
}

#[test]
fn cli_preset_output_validates() {
    let out = shoal(&["preset".as_ref(), "remus-turn".as_ref()]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    let text = stdout(&out);
    serde_json::from_str::<Value>(&text).expect("preset prints JSON");
    let dir = TempDir::new("preset");
    let file = dir.write("remus-turn.json", &text);
    let out = shoal(&["validate".as_ref(), file.as_os_str()]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
}

#[test]
fn cli_presets_lists_remus_turn() {
    let out = shoal(&["presets".as_ref()]);
    assert_eq!(out.status.code(), Some(0), "{out:?}");
    assert!(
        stdout(&out).lines().any(|l| l.split_whitespace().next() == Some("remus-turn")),
        "{}",
        stdout(&out)
    );
}

#[test]
fn cli_run_unknown_preset_lists_the_available_ones() {
    let out = shoal(&["run".as_ref(), "--preset".as_ref(), "nope".as_ref()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = stderr(&out);
    assert!(err.contains("nope"), "{err}");
    for name in shoal::sim::scenario::preset_names() {
        assert!(err.contains(name), "no `{name}` in: {err}");
    }
}

#[test]
fn cli_run_refuses_an_out_file_that_is_not_csv_or_json() {
    let dir = TempDir::new("out-txt");
    let target = dir.0.join("x.txt");
    let out = shoal(&[
        "run".as_ref(),
        "--preset".as_ref(),
        "remus-turn".as_ref(),
        "--out".as_ref(),
        target.as_os_str(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(stderr(&out).contains(".txt"), "{}", stderr(&out));
    assert!(!target.exists(), "x.txt was written");
}
