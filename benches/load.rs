//! Load benchmark of the service: N sessions started at once against a real `shoal serve`
//! process on 127.0.0.1, each with its own WebSocket client reading every frame.
//!
//! ```sh
//! cargo bench --bench load -- --sessions 500 --realtime-factor 1
//! cargo bench --bench load -- --sessions 100            # as fast as possible
//! ```
//!
//! Reports sessions/s, frames/s delivered, frame latency (paced sessions: arrival minus the
//! instant the frame was due, `started_at + t / realtime_factor`), whether every frame arrived
//! in order, and the server's peak RSS (VmHWM). Bounded: it stops on its own after `--timeout`.

use futures_util::StreamExt;
use serde::Deserialize;
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};
use tokio_tungstenite::tungstenite::Message;

#[derive(Debug, Clone)]
struct Args {
    sessions: usize,
    preset: String,
    duration_s: f64,
    record_every_s: f64,
    realtime_factor: Option<f64>,
    workers: Option<usize>,
    timeout_s: u64,
}

fn parse_args() -> Args {
    let mut a = Args {
        sessions: 100,
        preset: "paper-fig1".into(),
        duration_s: 60.0,
        record_every_s: 0.1,
        realtime_factor: None,
        workers: None,
        timeout_s: 600,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().unwrap_or_else(|| panic!("{flag} needs a value"));
        match flag.as_str() {
            "--sessions" | "-n" => a.sessions = value().parse().expect("--sessions N"),
            "--preset" => a.preset = value(),
            "--duration" => a.duration_s = value().parse().expect("--duration SECONDS"),
            "--record-every" => a.record_every_s = value().parse().expect("--record-every SECONDS"),
            "--realtime-factor" => {
                a.realtime_factor = Some(value().parse().expect("--realtime-factor F"))
            }
            "--workers" => a.workers = Some(value().parse().expect("--workers N")),
            "--timeout" => a.timeout_s = value().parse().expect("--timeout SECONDS"),
            "--bench" => {}
            other => panic!("unknown flag {other}"),
        }
    }
    a
}

#[derive(Deserialize)]
struct Msg {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    step: u64,
    #[serde(default)]
    t_s: f64,
    #[serde(default)]
    status: Option<String>,
}

struct SessionResult {
    frames: usize,
    in_order: bool,
    gaps: usize,
    status: String,
    /// (t_s, arrival [s since the epoch]) of every frame.
    arrivals: Vec<(f64, f64)>,
    started_at_unix_s: f64,
}

fn unix_now() -> f64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap().as_secs_f64()
}

async fn run_session(
    http: reqwest::Client,
    base: String,
    scenario: Arc<Value>,
) -> Result<SessionResult, String> {
    let r = http
        .post(format!("http://{base}/api/v1/sessions"))
        .json(&*scenario)
        .send()
        .await
        .map_err(|e| e.to_string())?;
    if r.status() != 201 {
        return Err(format!("POST: {} {}", r.status(), r.text().await.unwrap_or_default()));
    }
    let info: Value = r.json().await.map_err(|e| e.to_string())?;
    let id = info["id"].as_str().ok_or("no id")?.to_string();
    let (mut ws, _) =
        tokio_tungstenite::connect_async(format!("ws://{base}/api/v1/sessions/{id}/stream"))
            .await
            .map_err(|e| e.to_string())?;
    let mut res = SessionResult {
        frames: 0,
        in_order: true,
        gaps: 0,
        status: String::new(),
        arrivals: Vec::with_capacity(1024),
        started_at_unix_s: 0.0,
    };
    let mut last_step = None;
    while let Some(msg) = ws.next().await {
        let text = match msg.map_err(|e| e.to_string())? {
            Message::Text(t) => t,
            Message::Close(_) => break,
            _ => continue,
        };
        let arrival = unix_now();
        let m: Msg = serde_json::from_str(text.as_str()).map_err(|e| e.to_string())?;
        match m.kind.as_str() {
            "frame" => {
                res.frames += 1;
                if last_step.is_some_and(|s| m.step <= s) {
                    res.in_order = false;
                }
                last_step = Some(m.step);
                res.arrivals.push((m.t_s, arrival));
            }
            "gap" => res.gaps += 1,
            "end" => {
                res.status = m.status.unwrap_or_default();
                break;
            }
            _ => {}
        }
    }
    let info: Value = http
        .get(format!("http://{base}/api/v1/sessions/{id}"))
        .send()
        .await
        .map_err(|e| e.to_string())?
        .json()
        .await
        .map_err(|e| e.to_string())?;
    res.started_at_unix_s = info["started_at_unix_s"].as_f64().unwrap_or(0.0);
    Ok(res)
}

fn peak_rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args = parse_args();
    let mut command = Command::new(env!("CARGO_BIN_EXE_shoal"));
    command.args(["serve", "--bind", "127.0.0.1:0"]).stderr(Stdio::piped()).stdout(Stdio::null());
    command.env("RUST_LOG", "warn");
    if let Some(w) = args.workers {
        command.args(["--workers", &w.to_string()]);
    }
    let mut child = command.spawn().expect("start shoal serve");
    let pid = child.id();
    let mut stderr = BufReader::new(child.stderr.take().expect("stderr"));
    let mut line = String::new();
    let base = loop {
        line.clear();
        if stderr.read_line(&mut line).unwrap_or(0) == 0 {
            let _ = child.kill();
            panic!("shoal serve exited before listening");
        }
        if let Some(rest) = line.trim().strip_prefix("shoal: listening on http://") {
            break rest.to_string();
        }
    };
    // Keep draining the server's stderr so that it never blocks on a full pipe.
    std::thread::spawn(move || {
        let mut sink = String::new();
        while stderr.read_line(&mut sink).unwrap_or(0) > 0 {
            sink.clear();
        }
    });

    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let outcome = runtime.block_on(async {
        let http = reqwest::Client::builder().pool_max_idle_per_host(64).build().unwrap();
        let mut scenario: Value = http
            .get(format!("http://{base}/api/v1/presets/{}", args.preset))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        scenario["duration_s"] = json!(args.duration_s);
        scenario["record_every_s"] = json!(args.record_every_s);
        scenario["realtime_factor"] = json!(args.realtime_factor);
        let n_vehicles = scenario["vehicles"].as_array().map_or(0, Vec::len);
        let scenario = Arc::new(scenario);
        let started = Instant::now();
        let tasks: Vec<_> = (0..args.sessions)
            .map(|_| tokio::spawn(run_session(http.clone(), base.clone(), scenario.clone())))
            .collect();
        let mut results = Vec::new();
        let deadline = Duration::from_secs(args.timeout_s);
        for t in tasks {
            match tokio::time::timeout(deadline.saturating_sub(started.elapsed()), t).await {
                Ok(Ok(r)) => results.push(r),
                Ok(Err(e)) => results.push(Err(e.to_string())),
                Err(_) => results.push(Err("timed out".into())),
            }
        }
        (started.elapsed(), results, n_vehicles)
    });
    let rss_kib = peak_rss_kib(pid);
    let _ = Command::new("kill").args(["-TERM", &pid.to_string()]).status();
    let _ = child.wait();

    let (wall, results, n_vehicles) = outcome;
    let expected_frames = ((args.duration_s / args.record_every_s).round() as usize) + 1;
    let mut errors = 0;
    let mut complete = 0;
    let mut total_frames = 0usize;
    let mut all_delivered = true;
    let mut latencies = Vec::new();
    for r in &results {
        match r {
            Ok(r) => {
                total_frames += r.frames;
                if r.status == "completed" {
                    complete += 1;
                }
                if r.frames != expected_frames
                    || !r.in_order
                    || r.gaps > 0
                    || r.status != "completed"
                {
                    all_delivered = false;
                }
                if let Some(rtf) = args.realtime_factor {
                    for &(t, arrival) in &r.arrivals {
                        latencies.push(arrival - (r.started_at_unix_s + t / rtf));
                    }
                }
            }
            Err(e) => {
                errors += 1;
                all_delivered = false;
                if errors <= 3 {
                    eprintln!("session error: {e}");
                }
            }
        }
    }
    latencies.sort_by(|a, b| a.total_cmp(b));
    let wall_s = wall.as_secs_f64();
    println!(
        "sessions={} preset={} vehicles={} duration_s={} record_every_s={} realtime_factor={:?}",
        args.sessions,
        args.preset,
        n_vehicles,
        args.duration_s,
        args.record_every_s,
        args.realtime_factor
    );
    println!("completed={complete} errors={errors} wall_s={wall_s:.2}");
    println!("sessions_per_s={:.1}", complete as f64 / wall_s);
    println!("frames_delivered={total_frames} frames_per_s={:.0}", total_frames as f64 / wall_s);
    println!(
        "every_frame_delivered_in_order={all_delivered} (expected {expected_frames} per session)"
    );
    if !latencies.is_empty() {
        println!(
            "frame_latency_ms p50={:.2} p99={:.2} max={:.2}",
            percentile(&latencies, 0.5) * 1e3,
            percentile(&latencies, 0.99) * 1e3,
            latencies.last().copied().unwrap_or(f64::NAN) * 1e3
        );
    }
    match rss_kib {
        Some(kib) => println!("server_peak_rss_mib={:.1}", kib as f64 / 1024.0),
        None => println!("server_peak_rss_mib=unknown"),
    }
}
