//! External-controller round trips per second on loopback: a 4-vehicle session at
//! `period_s = dt_s` (one observation and one command per step), with the minimal controller
//! in Rust (`examples/minimal_controller.rs`) and in Python (`examples/minimal_controller.py`),
//! over stdin/stdout (`shoal run --controller`) and over the WebSocket (`/control` of a
//! `shoal serve`). Targets (issue 17): ≥ 20 000/s stdin/stdout with Rust, ≥ 5 000/s with
//! Python, ≥ 3 000/s WebSocket with Python. Then where the time goes: the simulation alone,
//! and Shoal's JSON work per round trip (encode the observation, parse the command).
//!
//! `cargo bench --bench control` (needs `python3`; the WebSocket rows need the `websockets`
//! package and are skipped without it). `CONTROL_BENCH_REPEATS` (default 3) sets the repeats;
//! medians are printed.

use serde_json::{Value, json};
use shoal::sim::control::Level;
use shoal::sim::scenario::{Limits, parse_scenario};
use shoal::sim::world::World;
use shoal::wire::control::{observation_json, parse_command};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

fn shoal() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_shoal"))
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Four REMUS 100s cruising side by side, 0.01 s steps, `duration_s`, under `control`.
fn scenario(duration_s: f64, control: Value) -> Value {
    let vehicles: Vec<Value> = (0..4)
        .map(|i| {
            json!({"initial": {"position_m": [0.0, 10.0 * i as f64, 5.0],
                               "velocity_mps": [1.5, 0.0, 0.0]}})
        })
        .collect();
    json!({"name": "control-bench", "duration_s": duration_s, "dt_s": 0.01,
           "record_every_s": 0.1, "vehicles": vehicles, "control": control})
}

fn external() -> Value {
    json!({"kind": "external", "level": "actuators", "timeout_s": 30})
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// The Rust minimal controller, built with the same profile as this bench.
fn rust_controller() -> PathBuf {
    let exe = shoal();
    let dir = exe.parent().expect("the binary has a directory");
    let profile = dir.file_name().and_then(|n| n.to_str()).unwrap_or("release").to_string();
    let target_dir = dir.parent().expect("target/<profile>");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .args(["build", "--quiet", "--profile", &profile, "--example", "minimal_controller"])
        .env("CARGO_TARGET_DIR", target_dir)
        .current_dir(repo())
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building examples/minimal_controller.rs failed");
    dir.join("examples/minimal_controller")
}

/// `shoal run` of `doc` with `controller`: round trips per second of the run's wall time.
fn stdio_rate(dir: &Path, doc: &Value, controller: &str) -> f64 {
    let path = dir.join("bench.json");
    std::fs::write(&path, doc.to_string()).expect("write the scenario");
    let out = Command::new(shoal())
        .arg("run")
        .arg(&path)
        .args(["--controller", controller])
        .stderr(Stdio::null())
        .output()
        .expect("shoal runs");
    let summary: Value = serde_json::from_slice(&out.stdout).expect("a summary");
    assert_eq!(summary["status"], "completed", "{summary}");
    let round_trips = summary["steps"].as_f64().expect("steps") + 1.0;
    round_trips / summary["wall_s"].as_f64().expect("wall_s")
}

/// Vehicle-steps of the same scenario without a controller (open loop): the simulation alone.
fn simulation_only_s_per_step(duration_s: f64) -> f64 {
    let doc = scenario(
        duration_s,
        json!({"kind": "open_loop", "schedule": [{"from_s": 0, "thrust_n": 3.86}]}),
    );
    let s = parse_scenario(&doc.to_string()).expect("valid");
    let mut world = World::new(&s, &Limits::default()).expect("valid");
    let t = Instant::now();
    while !world.is_done() {
        world.step().expect("no divergence");
    }
    t.elapsed().as_secs_f64() / s.n_steps() as f64
}

/// Shoal's JSON work per round trip: one observation encoded, one command parsed.
fn json_s_per_round_trip() -> f64 {
    let s = parse_scenario(&scenario(1.0, external()).to_string()).expect("valid");
    let world = World::new(&s, &Limits::default()).expect("valid");
    let obs = world.observation();
    let cmd = r#"{"type":"command","step":0,"vehicles":[{"thrust_n":3.86,"stern_rad":0.0,"rudder_rad":0.0},{"thrust_n":3.86,"stern_rad":0.0,"rudder_rad":0.0},{"thrust_n":3.86,"stern_rad":0.0,"rudder_rad":0.0},{"thrust_n":3.86,"stern_rad":0.0,"rudder_rad":0.0}]}"#;
    let n = 20_000;
    let t = Instant::now();
    let mut bytes = 0;
    for _ in 0..n {
        bytes += std::hint::black_box(observation_json(&obs)).len();
        let c = parse_command(std::hint::black_box(cmd), Level::Actuators, 4).expect("valid");
        std::hint::black_box(c);
    }
    std::hint::black_box(bytes);
    t.elapsed().as_secs_f64() / n as f64
}

fn has_websockets() -> bool {
    Command::new("python3")
        .args(["-c", "import websockets"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A `shoal serve` on a free port; killed on drop.
struct Server {
    child: std::process::Child,
    base: String,
}

impl Server {
    fn start(dir: &Path) -> Self {
        use std::io::{BufRead, BufReader};
        let mut child = Command::new(shoal())
            .args(["serve", "--bind", "127.0.0.1:0", "--workers", "2", "--data-dir"])
            .arg(dir)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("shoal serve starts");
        let stderr = child.stderr.take().expect("piped");
        let mut lines = BufReader::new(stderr).lines();
        let base = loop {
            let line = lines.next().expect("serve logs where it listens").expect("utf-8");
            if let Some(url) = line.strip_prefix("shoal: listening on ") {
                break url.trim().to_string();
            }
        };
        std::thread::spawn(move || for _ in lines {});
        Self { child, base }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Submits `doc` (Python's standard library), attaches the Python minimal controller over the
/// WebSocket, and returns round trips per second over the controller's whole attachment
/// (connect to `end`).
fn websocket_rate(server: &Server, doc: &Value) -> f64 {
    let script = format!(
        r#"
import json, sys, time, urllib.request
sys.path.insert(0, {examples:?})
import minimal_controller, shoal_control
base = {base:?}
req = urllib.request.Request(base + "/api/v1/sessions", data=json.dumps({doc}).encode(),
                             headers={{"content-type": "application/json"}})
sid = json.load(urllib.request.urlopen(req))["id"]
url = base.replace("http", "ws", 1) + "/api/v1/sessions/" + sid + "/control"
t = time.perf_counter()
end = shoal_control.run_websocket(url, minimal_controller.decide)
wall = time.perf_counter() - t
s = json.load(urllib.request.urlopen(base + "/api/v1/sessions/" + sid))
print(json.dumps({{"end": end, "wall_s": wall, "steps": s["progress"]["step"]}}))
"#,
        examples = repo().join("examples").to_str().expect("utf-8"),
        base = server.base,
        doc = doc,
    );
    let out = Command::new("python3").args(["-c", &script]).output().expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let r: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!("{e}: {text} {}", String::from_utf8_lossy(&out.stderr));
    });
    assert_eq!(r["end"]["status"], "completed", "{r}");
    (r["steps"].as_f64().expect("steps") + 1.0) / r["wall_s"].as_f64().expect("wall_s")
}

/// Wall time [s] of `examples/leader_follower.py --ws` flying the 300 s
/// `examples/remus-realistic-external.json` on a session (period 0.1 s: 3001 round trips).
fn leader_follower_ws_wall_s(server: &Server) -> f64 {
    let script = format!(
        r#"
import json, subprocess, sys, time, urllib.request
base = {base:?}
doc = open({scenario:?}).read().encode()
req = urllib.request.Request(base + "/api/v1/sessions", data=doc,
                             headers={{"content-type": "application/json"}})
sid = json.load(urllib.request.urlopen(req))["id"]
url = base.replace("http", "ws", 1) + "/api/v1/sessions/" + sid + "/control"
t = time.perf_counter()
out = subprocess.run([sys.executable, {lf:?}, "--ws", url], capture_output=True, text=True)
wall = time.perf_counter() - t
print(json.dumps({{"end": json.loads(out.stdout), "wall_s": wall}}))
"#,
        base = server.base,
        scenario = repo().join("examples/remus-realistic-external.json").to_str().expect("utf-8"),
        lf = repo().join("examples/leader_follower.py").to_str().expect("utf-8"),
    );
    let out = Command::new("python3").args(["-c", &script]).output().expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let r: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!("{e}: {text} {}", String::from_utf8_lossy(&out.stderr));
    });
    assert_eq!(r["end"]["status"], "completed", "{r}");
    r["wall_s"].as_f64().expect("wall_s")
}

fn main() {
    let repeats: usize =
        std::env::var("CONTROL_BENCH_REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let dir = std::env::temp_dir().join(format!("shoal-control-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let rust = rust_controller();
    let python = format!("python3 {}", repo().join("examples/minimal_controller.py").display());

    println!("control round trips per second, 4 vehicles, period_s = dt_s = 0.01 s");
    println!("(median of {repeats}; each row its own run)");
    println!("| transport | controller | round trips/s | target |");
    println!("|---|---|---|---|");
    let rows: [(&str, &str, f64, f64); 2] = [
        ("stdin/stdout", rust.to_str().expect("utf-8"), 200.0, 20_000.0),
        ("stdin/stdout", &python, 100.0, 5_000.0),
    ];
    for (transport, controller, duration_s, target) in rows {
        let doc = scenario(duration_s, external());
        let rate = median((0..repeats).map(|_| stdio_rate(&dir, &doc, controller)).collect());
        let name = if controller.starts_with("python3") { "Python" } else { "Rust" };
        println!("| {transport} | {name} | {rate:.0} | ≥ {target:.0} |");
    }
    if has_websockets() {
        let server = Server::start(&dir.join("data"));
        let doc = scenario(100.0, external());
        let rate = median((0..repeats).map(|_| websocket_rate(&server, &doc)).collect());
        println!("| WebSocket | Python | {rate:.0} | ≥ 3000 |");
        let wall = median((0..repeats).map(|_| leader_follower_ws_wall_s(&server)).collect());
        println!();
        println!(
            "examples/leader_follower.py over the WebSocket, remus-realistic-external (300 s, \
             period 0.1 s): {wall:.2} s of wall time (target < 10 s)"
        );
    } else {
        println!("| WebSocket | Python | skipped: `pip install websockets` | ≥ 3000 |");
    }

    let sim = median((0..repeats).map(|_| simulation_only_s_per_step(100.0)).collect());
    let json = median((0..repeats).map(|_| json_s_per_round_trip()).collect());
    println!();
    println!("where a round trip's time goes on Shoal's side:");
    println!("- simulation (4 vehicles, one step, no controller): {:.1} µs", sim * 1e6);
    println!("- JSON (encode one observation, parse one command): {:.1} µs", json * 1e6);
    println!("- the rest of 1/rate: the pipe or socket both ways, the controller's own work, and");
    println!("  the two context switches per round trip");
    let _ = std::fs::remove_dir_all(&dir);
}
