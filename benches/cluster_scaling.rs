//! Sweep throughput of cluster mode with 1, 2 and 3 worker processes (one simulation thread
//! each), against the embedded mode (`shoal sweep --workers 1` and `--workers 2`) on the same
//! variants: variants per second, efficiency, and the per-variant overhead cluster mode adds.
//!
//! Needs the services of `.ci/services.sh` (`. .ci/services.sh && cargo bench --bench
//! cluster_scaling`); without them it says so and exits. Medians of `SHOAL_BENCH_REPEATS`
//! (default 3) runs of `SHOAL_BENCH_VARIANTS` (default 400) variants.

use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_shoal");

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `shoal` with `args`; returns it and its base URL once it listens.
fn shoal(args: &[&str]) -> (Proc, String) {
    let mut child = Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .stderr(Stdio::piped())
        .spawn()
        .expect("start shoal");
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let base = loop {
        let line = lines.next().expect("shoal exited").unwrap();
        if let Some(url) = line.strip_prefix("shoal: listening on ") {
            break url.to_string();
        }
        if let Some(url) = line.strip_prefix("shoal: worker; health on ") {
            break url.trim_end_matches("/healthz").to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    (Proc(child), base)
}

fn sweep_doc(variants: u64) -> Value {
    json!({
        "base": "paper-fig1",
        "vary": [
            {"path": "duration_s", "values": [30.0]},
            {"path": "control.gains.k_R", "values": [1.0, 1.7]},
            {"path": "vehicles[*].initial.position_m[0]", "normal": {"mean": 0, "std": 2}, "offset": true}
        ],
        "samples": variants / 2,
        "seed": 5
    })
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// Wall time of `shoal sweep --workers N` [s].
fn embedded(doc: &Value, workers: usize, dir: &std::path::Path) -> f64 {
    let file = dir.join("sweep.json");
    std::fs::write(&file, doc.to_string()).unwrap();
    let t0 = Instant::now();
    let out = Command::new(BIN)
        .arg("sweep")
        .arg(&file)
        .args(["--workers", &workers.to_string(), "--out"])
        .arg(dir.join("out.csv"))
        .output()
        .unwrap();
    assert!(out.status.success());
    t0.elapsed().as_secs_f64()
}

/// Wall time from POST to `completed` of the sweep on a fresh cluster with `workers` worker
/// processes [s].
async fn cluster(doc: &Value, workers: usize, nats_bin: &str, admin_url: &str) -> f64 {
    let dir = std::env::temp_dir().join(format!("shoal-bench-{}", uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let _nats = Proc(
        Command::new(nats_bin)
            .args(["-js", "-a", "127.0.0.1", "-p", &port.to_string(), "-sd"])
            .arg(dir.join("nats"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        std::thread::sleep(Duration::from_millis(20));
    }
    let db = format!("shoal_bench_{}", uuid::Uuid::new_v4().simple());
    assert!(
        Command::new("psql")
            .arg(admin_url)
            .args(["-q", "-c", &format!("CREATE DATABASE {db}")])
            .status()
            .unwrap()
            .success()
    );
    let base = admin_url.rsplit_once('/').map_or(admin_url, |(b, _)| b);
    let (nats, database) = (format!("nats://127.0.0.1:{port}"), format!("{base}/{db}"));
    let common = ["--bind", "127.0.0.1:0", "--nats", &nats, "--database", &database];
    let (_api, url) = shoal(&[&["serve", "--role", "api"][..], &common].concat());
    let _workers: Vec<_> = (0..workers)
        .map(|_| shoal(&[&["serve", "--role", "worker", "--workers", "1"][..], &common].concat()))
        .collect();
    let http = reqwest::Client::new();
    let t0 = Instant::now();
    let r = http.post(format!("{url}/api/v1/sweeps")).json(doc).send().await.unwrap();
    assert_eq!(r.status(), 201);
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    loop {
        let v: Value = http
            .get(format!("{url}/api/v1/sweeps/{id}"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if v["status"] == "completed" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let wall = t0.elapsed().as_secs_f64();
    let _ = std::fs::remove_dir_all(&dir);
    wall
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let (Ok(admin_url), Ok(nats_bin)) =
        (std::env::var("SHOAL_TEST_DATABASE_URL"), std::env::var("SHOAL_TEST_NATS_SERVER"))
    else {
        eprintln!(
            "cluster_scaling: source .ci/services.sh first (needs PostgreSQL and nats-server)"
        );
        return;
    };
    if std::env::args().any(|a| a == "--list" || a == "--test") {
        return; // `cargo test --benches` / `cargo bench -- --list`
    }
    let variants: u64 =
        std::env::var("SHOAL_BENCH_VARIANTS").ok().and_then(|v| v.parse().ok()).unwrap_or(400);
    let repeats: usize =
        std::env::var("SHOAL_BENCH_REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let doc = sweep_doc(variants);
    let dir = std::env::temp_dir().join(format!("shoal-bench-cli-{}", uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&dir).unwrap();
    let n = variants as f64;
    println!("{variants} variants (paper-fig1, 30 s), median of {repeats} runs");
    println!("| mode | processes | wall [s] | variants/s | speed-up | efficiency |");
    println!("|---|---|---|---|---|---|");
    let e1 = median((0..repeats).map(|_| embedded(&doc, 1, &dir)).collect());
    let e2 = median((0..repeats).map(|_| embedded(&doc, 2, &dir)).collect());
    println!(
        "| embedded (`shoal sweep --workers 1`) | 1 | {e1:.2} | {:.1} | 1.00 | 1.00 |",
        n / e1
    );
    println!(
        "| embedded (`shoal sweep --workers 2`) | 1 | {e2:.2} | {:.1} | {:.2} | {:.2} |",
        n / e2,
        e1 / e2,
        e1 / e2 / 2.0
    );
    let mut c1 = 0.0;
    for workers in 1..=3 {
        let mut walls = Vec::new();
        for _ in 0..repeats {
            walls.push(cluster(&doc, workers, &nats_bin, &admin_url).await);
        }
        let w = median(walls);
        if workers == 1 {
            c1 = w;
        }
        println!(
            "| cluster | api + {workers} worker{} | {w:.2} | {:.1} | {:.2} | {:.2} |",
            if workers == 1 { "" } else { "s" },
            n / w,
            c1 / w,
            c1 / w / workers as f64
        );
    }
    println!(
        "per-variant overhead of cluster mode (1 worker against embedded 1 thread): {:.2} ms",
        (c1 - e1) / n * 1e3
    );
    let _ = std::fs::remove_dir_all(&dir);
}
