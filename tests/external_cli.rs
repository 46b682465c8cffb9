//! External controllers from the CLI: `shoal run --controller CMD` in lockstep with a child
//! process over JSON lines, `--commands-out` and `--replay`, and every way a controller can
//! misbehave (each ends as documented in api/README.md, "External controllers").

mod common;

use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A fresh directory for one test.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("shoal-external-cli-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn preset(name: &str) -> Value {
    let out = Command::new(env!("CARGO_BIN_EXE_shoal")).args(["preset", name]).output().unwrap();
    assert!(out.status.success());
    serde_json::from_slice(&out.stdout).unwrap()
}

/// An open-loop scenario with three schedule entries (switches at 5.0 s and 12.34 s), 20 s.
fn open_loop_steps() -> Value {
    let mut s = preset("remus-turn");
    s["name"] = "open-loop-steps".into();
    s["duration_s"] = 20.0.into();
    s["record_every_s"] = 0.1.into();
    s["control"]["schedule"] = json!([
        {"from_s": 0, "thrust_n": 3.86, "stern_deg": 0, "rudder_deg": 0},
        {"from_s": 5.0, "thrust_n": 5.5, "stern_deg": -3.3, "rudder_deg": 7.7},
        {"from_s": 12.34, "thrust_n": 2.0, "stern_deg": 4.1, "rudder_deg": -11.0}
    ]);
    s
}

fn external(mut doc: Value, control: Value) -> Value {
    doc["control"] = control;
    doc
}

fn write(dir: &Path, name: &str, doc: &Value) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string_pretty(doc).unwrap()).unwrap();
    p
}

fn shoal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_shoal")).args(args).output().unwrap()
}

fn summary(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)))
}

/// The protocol adds nothing: a Python controller that sends the open-loop schedule's commands
/// gives the open-loop run's CSV byte for byte, and replaying its command log gives it again.
#[test]
fn an_external_open_loop_replica_equals_the_built_in_run_byte_for_byte() {
    let dir = TempDir::new("replica");
    let ol = open_loop_steps();
    let ol_path = write(dir.path(), "ol.json", &ol);
    let ext = external(ol.clone(), json!({"kind": "external", "level": "actuators"}));
    let ext_path = write(dir.path(), "ext.json", &ext);
    let reference = common::cli_trajectory(&ol, &dir.path().join("ref"), "csv");

    let script = repo().join("examples/open_loop_replica.py");
    let controller = format!("python3 {} {}", script.display(), ol_path.display());
    let (csv, cmds) = (dir.path().join("ext.csv"), dir.path().join("cmds.jsonl"));
    let out = shoal(&[
        "run",
        ext_path.to_str().unwrap(),
        "--controller",
        &controller,
        "--out",
        csv.to_str().unwrap(),
        "--commands-out",
        cmds.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&out)["status"], "completed");
    let got = std::fs::read(&csv).unwrap();
    assert!(got == reference, "the external run's CSV differs from the open-loop run's");
    // One command per step (period = dt): 2000 steps of 0.01 s and the final instant (whose
    // command the last row records, as the open-loop run's does).
    let log = std::fs::read_to_string(&cmds).unwrap();
    assert_eq!(log.lines().count(), 2001);

    let replayed = dir.path().join("replay.csv");
    let out = shoal(&[
        "run",
        ext_path.to_str().unwrap(),
        "--replay",
        cmds.to_str().unwrap(),
        "--out",
        replayed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read(&replayed).unwrap() == reference, "the replay differs");
}

/// A controller script written inline: `body` is Python run once per observation with
/// `msg` (the observation), `hello`, `n` (count of observations so far), and `send(obj)`.
fn python_controller(dir: &Path, body: &str) -> String {
    let script = format!(
        r#"
import json, sys
hello = None
n = 0
seen = open({seen:?}, "w")
def send(obj):
    sys.stdout.write(json.dumps(obj) + "\n"); sys.stdout.flush()
def ok(msg):
    return {{"type": "command", "step": msg["step"],
             "vehicles": [{{"thrust_n": 3.86, "stern_rad": 0.0, "rudder_rad": 0.0}}
                          for _ in msg["vehicles"]]}}
for line in sys.stdin:
    msg = json.loads(line)
    seen.write(line); seen.flush()
    if msg["type"] == "hello":
        hello = msg
        continue
    if msg["type"] != "observation":
        continue
    n += 1
{body}
"#,
        seen = dir.join("seen.jsonl").to_str().unwrap(),
        body = body.lines().map(|l| format!("    {l}\n")).collect::<String>()
    );
    let path = dir.join("controller.py");
    std::fs::write(&path, script).unwrap();
    format!("python3 {}", path.display())
}

fn seen(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("seen.jsonl"))
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// `duration_s` of `open_loop_steps` under external control at 0.1 s periods. Timeouts are
/// ≥ 1 s: the first one includes the controller's start-up (Python's, on a loaded machine).
fn short_external(on_timeout: &str, timeout_s: f64, duration_s: f64) -> Value {
    let mut s = open_loop_steps();
    s["duration_s"] = duration_s.into();
    external(
        s,
        json!({"kind": "external", "level": "actuators", "period_s": 0.1,
               "timeout_s": timeout_s, "on_timeout": on_timeout}),
    )
}

/// Every bad command gets an `error` naming the field, the step waits for a good one, and
/// the run completes.
#[test]
fn bad_commands_get_an_error_with_the_path_and_the_run_goes_on() {
    let dir = TempDir::new("bad");
    let doc = write(dir.path(), "ext.json", &short_external("fail", 10.0, 1.0));
    let body = r#"
if n == 1:
    sys.stdout.write("{not json\n")
    send({"type": "command", "step": msg["step"] + 1, "vehicles": ok(msg)["vehicles"]})
    send({"type": "command", "step": msg["step"], "vehicles": []})
    send({"type": "command", "step": msg["step"], "vehicles": [{"thrust_n": 1, "stern_rad": 0}]})
    send({"type": "command", "step": msg["step"], "vehicles": [{"thrust_n": 1, "stern_rad": 0, "rudder_rad": 0, "flap": 1}]})
    sys.stdout.write('{"type":"command","step":%d,"vehicles":[{"thrust_n":1e999,"stern_rad":0,"rudder_rad":0}]}\n' % msg["step"])
    send({"type": "command", "step": msg["step"], "vehicles": [{"speed_mps": 1.5, "depth_m": 5, "heading_rad": 0}]})
    print("a line on stderr", file=sys.stderr)
send(ok(msg))
"#;
    let controller = python_controller(dir.path(), body);
    let out = shoal(&["run", doc.to_str().unwrap(), "--controller", &controller]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&out)["status"], "completed");
    assert!(String::from_utf8_lossy(&out.stderr).contains("controller: a line on stderr"));
    let errors: Vec<Value> =
        seen(dir.path()).into_iter().filter(|m| m["type"] == "error").collect();
    let paths: Vec<&str> = errors.iter().map(|e| e["path"].as_str().unwrap()).collect();
    assert_eq!(
        paths,
        [
            "(root)",
            "step",
            "vehicles",
            "vehicles[0]",
            "vehicles[0].flap",
            "vehicles[0].thrust_n",
            "vehicles[0].speed_mps"
        ],
        "{errors:#?}"
    );
    assert!(errors.iter().all(|e| e["step"] == 0 && !e["message"].as_str().unwrap().is_empty()));
    let msgs = seen(dir.path());
    assert_eq!(msgs[0]["type"], "hello");
    assert_eq!(msgs[0]["n_vehicles"], 1);
    assert_eq!(msgs.last().unwrap()["type"], "end");
    assert_eq!(msgs.last().unwrap()["status"], "completed");
    // 10 control periods of 0.1 s in 1 s, and the final instant.
    assert_eq!(msgs.iter().filter(|m| m["type"] == "observation").count(), 11);
}

#[test]
fn a_controller_that_stops_answering_fails_the_run_or_is_held() {
    let dir = TempDir::new("timeout");
    let body = "if n <= 3:\n    send(ok(msg))";
    let controller = python_controller(dir.path(), body);
    let doc = write(dir.path(), "fail.json", &short_external("fail", 1.0, 0.5));
    let out = shoal(&["run", doc.to_str().unwrap(), "--controller", &controller]);
    assert_eq!(out.status.code(), Some(1));
    let s = summary(&out);
    assert_eq!(s["status"], "failed");
    assert!(s["reason"].as_str().unwrap().contains("no command for step 30 within 1 s"), "{s}");

    let doc = write(dir.path(), "hold.json", &short_external("hold", 1.0, 0.5));
    let (csv, cmds) = (dir.path().join("hold.csv"), dir.path().join("cmds.jsonl"));
    let out = shoal(&[
        "run",
        doc.to_str().unwrap(),
        "--controller",
        &controller,
        "--out",
        csv.to_str().unwrap(),
        "--commands-out",
        cmds.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(summary(&out)["status"], "completed");
    let log: Vec<Value> = std::fs::read_to_string(&cmds)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(log.len(), 6);
    assert!(log[..3].iter().all(|r| r.get("held").is_none()));
    assert!(log[3..].iter().all(|r| r["held"] == true && r["vehicles"][0]["thrust_n"] == 3.86));
    // The held run replays too, to the byte.
    let replayed = dir.path().join("replay.csv");
    let out = shoal(&[
        "run",
        doc.to_str().unwrap(),
        "--replay",
        cmds.to_str().unwrap(),
        "--out",
        replayed.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(std::fs::read(&replayed).unwrap() == std::fs::read(&csv).unwrap());
}

#[test]
fn a_controller_that_exits_or_is_missing_fails_the_run_with_the_reason() {
    let dir = TempDir::new("exit");
    let controller = python_controller(dir.path(), "if n == 4:\n    sys.exit(3)\nsend(ok(msg))");
    let doc = write(dir.path(), "ext.json", &short_external("hold", 10.0, 1.0));
    let out = shoal(&["run", doc.to_str().unwrap(), "--controller", &controller]);
    assert_eq!(out.status.code(), Some(1));
    let reason = summary(&out)["reason"].as_str().unwrap().to_string();
    assert!(reason.contains("exited (exit status: 3) waiting for step 30"), "{reason}");

    // No controller at all: refused before the run, with the flags to use.
    let out = shoal(&["run", doc.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--controller CMD or --replay FILE"));
    // A command that cannot start.
    let out = shoal(&["run", doc.to_str().unwrap(), "--controller", "/nonexistent/ctl"]);
    assert_eq!(out.status.code(), Some(1));
    let reason = summary(&out)["reason"].as_str().unwrap().to_string();
    assert!(reason.contains("exit status: 127"), "{reason}");
}

/// The guidance-level example holds the formation of remus-realistic through the autopilot.
#[test]
fn the_leader_follower_example_holds_the_realistic_formation() {
    let dir = TempDir::new("leader");
    let doc = repo().join("examples/remus-realistic-external.json");
    let script = repo().join("examples/leader_follower.py");
    let csv = dir.path().join("lf.csv");
    let out = shoal(&[
        "run",
        doc.to_str().unwrap(),
        "--controller",
        &format!("python3 {}", script.display()),
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let s = summary(&out);
    assert_eq!(s["status"], "completed");
    let text = std::fs::read_to_string(&csv).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (r, sp) = (col("range_error_m"), col("sp_speed_mps"));
    assert!(header.contains(&"sp_heading_rad") && header.contains(&"leader_x_m"));
    let last: Vec<Vec<&str>> = text.lines().rev().take(4).map(|l| l.split(',').collect()).collect();
    for row in &last {
        let range_error: f64 = row[r].parse().unwrap();
        assert!(range_error.abs() < 5.0, "final range error {range_error} m");
        assert!(!row[sp].is_empty());
        assert!(row[col("sp_pitch_rad")].is_empty(), "pitch is unused: empty");
    }
}

/// `shoal sweep --controller`: one controller process per running variant; every variant
/// completes, and a variant whose controller fails says why in its row.
#[test]
fn a_sweep_runs_one_controller_per_variant() {
    let dir = TempDir::new("sweep");
    let base = short_external("fail", 10.0, 1.0);
    let sweep = json!({
        "base": base,
        "vary": [{"path": "control.period_s", "values": [0.01, 0.05, 0.1, 0.2]}]
    });
    let doc = write(dir.path(), "sweep.json", &sweep);
    let out_csv = dir.path().join("rows.csv");
    // Fails the variant at period 0.2 s (a controller that exits at once there).
    let body = "if hello['period_s'] == 0.2:\n    sys.exit(5)\nsend(ok(msg))";
    // (Its processes share one `seen.jsonl`; this test does not read it.)
    let controller = python_controller(dir.path(), body);
    let out = shoal(&[
        "sweep",
        doc.to_str().unwrap(),
        "--workers",
        "2",
        "--controller",
        &controller,
        "--out",
        out_csv.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows = std::fs::read_to_string(&out_csv).unwrap();
    let lines: Vec<&str> = rows.lines().collect();
    assert_eq!(lines.len(), 5, "{rows}");
    for line in &lines[1..4] {
        assert!(line.contains(",completed,"), "{line}");
    }
    assert!(lines[4].contains(",failed,") && lines[4].contains("exit status: 5"), "{}", lines[4]);
}

/// `kind: "autopilot"`: the schedule's set-points are flown, and recorded as columns.
#[test]
fn an_autopilot_mission_flies_its_schedule() {
    let dir = TempDir::new("mission");
    let doc = repo().join("examples/autopilot-mission.json");
    let csv = dir.path().join("mission.csv");
    let out = shoal(&["run", doc.to_str().unwrap(), "--out", csv.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&csv).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    assert!(!header.contains(&"leader_x_m"), "no structure, no formation columns");
    let col = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let rows: Vec<Vec<String>> =
        text.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect();
    let at = |t: f64, v: usize| {
        rows.iter()
            .find(|r| (r[0].parse::<f64>().unwrap() - t).abs() < 1e-9 && r[1] == v.to_string())
            .unwrap()
            .clone()
    };
    let num = |r: &[String], c: &str| r[col(c)].parse::<f64>().unwrap();
    // Vehicle 0 at 115 s: 20 m deep, heading 045; at 200 s: heading 180 (ψ unwrapped).
    let r = at(115.0, 0);
    assert!((num(&r, "z_m") - 20.0).abs() < 0.5, "depth {}", num(&r, "z_m"));
    assert!((num(&r, "psi_rad").to_degrees() - 45.0).abs() < 2.0);
    assert_eq!(num(&r, "sp_depth_m"), 20.0);
    assert!(r[col("sp_pitch_rad")].is_empty() && r[col("sp_yaw_rate_radps")].is_empty());
    let r = at(200.0, 0);
    let psi = num(&r, "psi_rad").to_degrees().rem_euclid(360.0);
    assert!((psi - 180.0).abs() < 2.0, "heading {psi}");
    // Vehicle 1 until 120 s: pitch and yaw-rate set-points, depth and heading columns empty.
    let r = at(100.0, 1);
    assert!(r[col("sp_depth_m")].is_empty() && r[col("sp_heading_rad")].is_empty());
    assert!((num(&r, "sp_yaw_rate_radps") - 3f64.to_radians()).abs() < 1e-12);
    assert!((num(&r, "r_radps").to_degrees() - 3.0).abs() < 0.5, "{}", num(&r, "r_radps"));
}
