//! The real `shoal serve` binary as a test server: started on a free port over a data
//! directory, stopped with SIGTERM or killed with SIGKILL. Shared by the end-to-end tests
//! (`durability.rs`, `sweeps.rs`, `cluster.rs`, ...); each adds the requests it needs in its own
//! `impl Served`. Also the CLI reference run those tests compare with, and the small sweep they
//! submit.

#![allow(dead_code)] // each test crate uses part of it

pub mod controller;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

/// The `shoal` binary under test: `SHOAL_TEST_BINARY` if set (to run a test against another
/// build, e.g. the one before a fix), else the one cargo built.
pub fn shoal_binary() -> PathBuf {
    std::env::var_os("SHOAL_TEST_BINARY")
        .map_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_shoal")), PathBuf::from)
}

/// `shoal run DOC --out run.EXT` in `dir` (created if need be): the trajectory file's bytes,
/// the reference a service's stored or downloaded run must equal. Always the binary cargo
/// built, also when `SHOAL_TEST_BINARY` points the server elsewhere.
pub fn cli_trajectory(doc: &serde_json::Value, dir: &Path, ext: &str) -> Vec<u8> {
    std::fs::create_dir_all(dir).unwrap();
    let (file, out) = (dir.join("scenario.json"), dir.join(format!("run.{ext}")));
    std::fs::write(&file, serde_json::to_string(doc).unwrap()).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    std::fs::read(out).unwrap()
}

/// `shoal sweep DOC --out results.csv --workers 1` in `dir` (created if need be): the results
/// CSV.
pub fn cli_sweep_csv(doc: &serde_json::Value, dir: &Path) -> String {
    std::fs::create_dir_all(dir).unwrap();
    let (file, out) = (dir.join("sweep.json"), dir.join("results.csv"));
    std::fs::write(&file, doc.to_string()).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .arg("sweep")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .args(["--workers", "1"])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    std::fs::read_to_string(out).unwrap()
}

/// 2 gains × `samples` draws of the four vehicles' start, the paper scenario cut to
/// `duration_s`.
pub fn small_sweep(duration_s: f64, samples: u64) -> serde_json::Value {
    serde_json::json!({
        "base": "paper-fig1",
        "vary": [
            {"path": "duration_s", "values": [duration_s]},
            {"path": "control.gains.k_R", "values": [1.0, 1.7]},
            {"path": "vehicles[*].initial.position_m[0]", "normal": {"mean": 0, "std": 2}, "offset": true}
        ],
        "samples": samples,
        "seed": 11
    })
}

/// A `shoal serve` process on a free port over `data_dir`.
pub struct Served {
    child: Child,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// A client for it.
    pub http: reqwest::Client,
    /// Every line it has written to stderr so far (at `RUST_LOG=warn`).
    log: Arc<Mutex<Vec<String>>>,
}

impl Served {
    /// Starts `shoal serve` with 2 workers over `data_dir`, with `extra` arguments, and waits
    /// until it listens.
    pub fn start(data_dir: &Path, extra: &[&str]) -> Self {
        let data_dir = data_dir.to_str().expect("a UTF-8 temporary path");
        let mut args =
            vec!["serve", "--bind", "127.0.0.1:0", "--workers", "2", "--data-dir", data_dir];
        args.extend_from_slice(extra);
        Self::spawn(&args)
    }

    /// Starts `shoal` with `args` (any `serve` role) and waits until it listens.
    pub fn spawn(args: &[&str]) -> Self {
        let mut child = Command::new(shoal_binary())
            .args(args)
            .env("RUST_LOG", "warn")
            .stderr(Stdio::piped())
            .spawn()
            .expect("start shoal");
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let log = Arc::new(Mutex::new(Vec::new()));
        let base = loop {
            let line = lines.next().expect("shoal exited before listening").unwrap();
            if std::env::var_os("SHOAL_TEST_LOGS").is_some() {
                eprintln!("[shoal] {line}");
            }
            log.lock().unwrap().push(line.clone());
            if let Some(url) = line.strip_prefix("shoal: listening on ") {
                break url.to_string();
            }
            if let Some(url) = line.strip_prefix("shoal: worker; health on ") {
                break url.trim_end_matches("/healthz").to_string();
            }
        };
        let collected = log.clone();
        std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                if std::env::var_os("SHOAL_TEST_LOGS").is_some() {
                    eprintln!("[shoal] {line}");
                }
                collected.lock().unwrap().push(line);
            }
        });
        Self { child, base, http: reqwest::Client::new(), log }
    }

    /// The lines the server has written to stderr so far.
    pub fn log_lines(&self) -> Vec<String> {
        self.log.lock().unwrap().clone()
    }

    /// SIGTERM, then wait for a clean exit.
    pub fn stop(mut self) {
        let pid = self.child.id().to_string();
        assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
        let status = self.child.wait().unwrap();
        assert!(status.success(), "shoal serve exited with {status}");
    }

    /// SIGKILL: no chance to write anything more.
    pub fn kill_9(mut self) {
        self.child.kill().unwrap();
        let _ = self.child.wait();
    }

    /// The server's process id (for `/proc/PID/...`).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// GET `path`.
    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.http.get(format!("{}{path}", self.base)).send().await.unwrap()
    }

    /// POST `body` as JSON to `path`.
    pub async fn post(&self, path: &str, body: &serde_json::Value) -> reqwest::Response {
        self.http.post(format!("{}{path}", self.base)).json(body).send().await.unwrap()
    }
}

impl Drop for Served {
    /// A test that fails half-way leaves no server behind.
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
