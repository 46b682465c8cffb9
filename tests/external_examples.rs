//! The Python examples over the service's `/control` WebSocket: `examples/leader_follower.py
//! --ws URL` flies `remus-realistic-external` on a session, and the session's trajectory is
//! the CLI run's (the same controller over stdin/stdout) byte for byte: the transport adds
//! nothing. Needs Python's `websockets` (`.ci/test` provides it); without it the test says so
//! and passes, unless `SHOAL_REQUIRE_WEBSOCKETS` is set.

mod common;

use common::Served;
use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn has_websockets() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import websockets"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok && std::env::var_os("SHOAL_REQUIRE_WEBSOCKETS").is_some() {
        panic!("SHOAL_REQUIRE_WEBSOCKETS is set but python3 cannot import websockets");
    }
    if !ok {
        eprintln!("skipped: python3 has no `websockets` (pip install websockets)");
    }
    ok
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shoal-examples-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_leader_follower_over_the_websocket_gives_the_cli_run_byte_for_byte() {
    if !has_websockets() {
        return;
    }
    let dir = temp_dir("lf");
    let scenario = repo().join("examples/remus-realistic-external.json");
    let script = repo().join("examples/leader_follower.py");

    // The CLI run: the same controller over stdin/stdout.
    let cli_csv = dir.join("cli.csv");
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_shoal"))
        .arg("run")
        .arg(&scenario)
        .arg("--controller")
        .arg(format!("python3 {}", script.display()))
        .arg("--out")
        .arg(&cli_csv)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let server = Served::start(&dir.join("data"), &[]);
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&scenario).unwrap()).unwrap();
    let r = server.http.post(format!("{}/api/v1/sessions", server.base)).json(&doc).send().await;
    let r = r.unwrap();
    assert_eq!(r.status(), 201);
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let url = format!("{}/api/v1/sessions/{id}/control", server.base.replacen("http", "ws", 1));
    let started = Instant::now();
    let out = tokio::task::spawn_blocking(move || {
        Command::new("python3").arg(&script).arg("--ws").arg(&url).output().unwrap()
    })
    .await
    .unwrap();
    let wall = started.elapsed();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let end: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(end["status"], "completed", "{end}");
    eprintln!(
        "remus-realistic-external (300 s) over the WebSocket: {:.2} s of wall time",
        wall.as_secs_f64()
    );

    // The session is completed once the controller has seen `end`; its CSV is the CLI's.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let s: Value = server
            .http
            .get(format!("{}/api/v1/sessions/{id}", server.base))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if s["status"] == "completed" {
            break;
        }
        assert!(Instant::now() < deadline, "{s}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let csv = server
        .http
        .get(format!("{}/api/v1/sessions/{id}/trajectory?format=csv", server.base))
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    let cli = std::fs::read(&cli_csv).unwrap();
    assert!(csv.as_ref() == cli.as_slice(), "the service's CSV differs from the CLI's");
    server.stop();
    let _ = std::fs::remove_dir_all(&dir);
}
