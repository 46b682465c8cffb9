//! External controllers over the service, against the real binary: a controller in this test
//! drives a session over `GET /api/v1/sessions/{id}/control` and gets the trajectory `shoal run`
//! gives for the same actuator schedule as open loop; a second controller, one that never
//! attaches, one that goes away, bad commands, holds, the command log and its replay.

mod common;

use common::Served;
use common::controller::{Ws, command, drive, external_doc, next, open_loop_doc, schedule, send};
use futures_util::SinkExt;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::{self, Message};

impl Served {
    async fn submit(&self, doc: &Value) -> String {
        let r = self.post("/api/v1/sessions", doc).await;
        assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
        r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
    }

    async fn session(&self, id: &str) -> Value {
        self.get(&format!("/api/v1/sessions/{id}")).await.json().await.unwrap()
    }

    async fn wait_for(&self, id: &str, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let s = self.session(id).await;
            if done(&s) {
                return s;
            }
            assert!(Instant::now() < deadline, "waited too long: {s}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn wait_ended(&self, id: &str) -> Value {
        self.wait_for(id, |s| {
            ["completed", "failed", "cancelled", "interrupted"]
                .contains(&s["status"].as_str().unwrap())
        })
        .await
    }

    async fn csv(&self, id: &str) -> Vec<u8> {
        let r = self.get(&format!("/api/v1/sessions/{id}/trajectory?format=csv")).await;
        assert_eq!(r.status(), 200);
        r.bytes().await.unwrap().to_vec()
    }

    async fn controller(&self, id: &str) -> Result<Ws, tungstenite::Error> {
        common::controller::connect(&self.base, id).await
    }
}

fn server(dir: &std::path::Path) -> Served {
    Served::start(dir, &[])
}

/// A fresh directory for one test.
fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("shoal-external-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[tokio::test]
async fn a_controller_over_the_socket_gives_the_open_loop_run_and_its_replay_the_same_bytes() {
    let tmp = temp_dir("replay");
    let reference = common::cli_trajectory(&open_loop_doc(), &tmp.as_path().join("cli"), "csv");
    let served = server(&tmp.as_path().join("data"));
    let id = served.submit(&external_doc(json!({}))).await;
    // Waiting for its controller: running, not attached, the command for step 0 due.
    let s = served.wait_for(&id, |s| s["control"]["waiting"] == true).await;
    assert_eq!(s["status"], "running", "{s}");
    assert_eq!(s["control"]["attached"], false);
    assert_eq!(s["control"]["step"], 0);

    let mut ws = served.controller(&id).await.unwrap();
    let hello = next(&mut ws).await;
    assert_eq!(hello["type"], "hello", "{hello}");
    assert_eq!(hello["session"], id.as_str());
    assert_eq!(hello["n_vehicles"], 1);
    // A second controller while one is attached: 409.
    match served.controller(&id).await {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 409),
        other => panic!("a second controller: {:?}", other.map(|_| ())),
    }
    let s = served.session(&id).await;
    assert_eq!(s["control"]["attached"], true, "{s}");
    let end = drive(&mut ws, &schedule()).await;
    assert_eq!(end["status"], "completed", "{end}");
    let s = served.wait_ended(&id).await;
    assert_eq!(s["status"], "completed", "{s}");
    let csv = served.csv(&id).await;
    assert!(csv == reference, "the controlled run differs from `shoal run` of the open loop");

    // The command log: one line per control period (12 s / 0.1 s), the last step's included.
    let r = served.get(&format!("/api/v1/sessions/{id}/commands")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["content-type"], "application/x-ndjson");
    let log = r.text().await.unwrap();
    let lines: Vec<Value> = log.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 121, "{}", &log[..log.len().min(500)]);
    assert_eq!(lines[0]["step"], 0);
    assert_eq!(lines[1]["step"], 10);

    // A rerun replays the log: no controller, the same bytes.
    let r = served
        .http
        .post(format!("{}/api/v1/sessions/{id}/rerun", served.base))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
    let s = served.wait_ended(&id).await;
    assert_eq!(s["status"], "completed", "{s}");
    assert!(served.csv(&id).await == reference, "the replay differs");
    let again = served.get(&format!("/api/v1/sessions/{id}/commands")).await.text().await.unwrap();
    assert_eq!(again, log, "the replay's command log");

    // After a restart the log is still there, and a rerun still replays it (here with the body
    // `null`, which the OpenAPI document allows: no options).
    served.stop();
    let served = server(&tmp.as_path().join("data"));
    let r = served.get(&format!("/api/v1/sessions/{id}/commands")).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.text().await.unwrap(), log);
    for not_options in ["[]", "[true]", "3"] {
        let r = served
            .http
            .post(format!("{}/api/v1/sessions/{id}/rerun", served.base))
            .header("content-type", "application/json")
            .body(not_options)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 400, "{not_options}: {}", r.text().await.unwrap());
    }
    let r = served
        .http
        .post(format!("{}/api/v1/sessions/{id}/rerun", served.base))
        .header("content-type", "application/json")
        .body("null")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(served.wait_ended(&id).await["status"], "completed");
    assert!(served.csv(&id).await == reference, "the replay after a restart differs");

    // `{"replay": false}`: the rerun waits for a new controller.
    let r = served.post(&format!("/api/v1/sessions/{id}/rerun"), &json!({"replay": false})).await;
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
    served.wait_for(&id, |s| s["control"]["waiting"] == true).await;
    let mut ws = served.controller(&id).await.unwrap();
    assert_eq!(next(&mut ws).await["type"], "hello");
    assert_eq!(drive(&mut ws, &schedule()).await["status"], "completed");
    served.wait_ended(&id).await;
    assert!(served.csv(&id).await == reference, "the second controller's run differs");
}

#[tokio::test]
async fn bad_commands_get_an_error_with_a_path_and_the_run_goes_on() {
    let tmp = temp_dir("errors");
    let served = server(tmp.as_path());
    let id = served.submit(&external_doc(json!({}))).await;
    let mut ws = served.controller(&id).await.unwrap();
    assert_eq!(next(&mut ws).await["type"], "hello");
    let obs = next(&mut ws).await;
    assert_eq!(obs["type"], "observation", "{obs}");
    assert_eq!(obs["step"], 0);
    let cases = [
        ("{not json".to_string(), "(root)"),
        (json!({"type": "command", "step": 5, "vehicles": [{"thrust_n": 1.0, "stern_rad": 0.0, "rudder_rad": 0.0}]}).to_string(), "step"),
        (json!({"type": "command", "step": 0, "vehicles": []}).to_string(), "vehicles"),
        (r#"{"type":"command","step":0,"vehicles":[{"thrust_n":1e999,"stern_rad":0,"rudder_rad":0}]}"#.to_string(), "vehicles[0].thrust_n"),
    ];
    for (text, path) in cases {
        send(&mut ws, text.clone()).await;
        let e = next(&mut ws).await;
        assert_eq!(e["type"], "error", "{text}: {e}");
        assert_eq!(e["path"], path, "{text}: {e}");
        assert_eq!(e["step"], 0, "{e}");
    }
    ws.send(Message::Binary(vec![1, 2, 3].into())).await.unwrap();
    let e = next(&mut ws).await;
    assert_eq!((e["type"].as_str(), e["path"].as_str()), (Some("error"), Some("(root)")), "{e}");
    // A good command now: the run goes on to its end.
    send(&mut ws, command(&schedule(), 0, 0.0)).await;
    let obs = next(&mut ws).await;
    assert_eq!(
        (obs["type"].as_str(), obs["step"].as_u64()),
        (Some("observation"), Some(10)),
        "{obs}"
    );
    send(&mut ws, command(&schedule(), 10, obs["t_s"].as_f64().unwrap())).await;
    assert_eq!(drive(&mut ws, &schedule()).await["status"], "completed");
}

#[tokio::test]
async fn a_controller_that_never_attaches_or_goes_away_fails_the_session() {
    let tmp = temp_dir("fails");
    let served = server(tmp.as_path());
    // Never attaches (even with `hold`): failed at the attach timeout.
    let doc = json!({"timeout_s": 30, "attach_timeout_s": 0.5, "on_timeout": "hold"});
    let id = served.submit(&external_doc(doc)).await;
    let s = served.wait_ended(&id).await;
    assert_eq!(s["status"], "failed");
    assert_eq!(s["reason"], "no controller attached within 0.5 s", "{s}");

    // Goes away mid-run.
    let id = served.submit(&external_doc(json!({}))).await;
    let mut ws = served.controller(&id).await.unwrap();
    assert_eq!(next(&mut ws).await["type"], "hello");
    let obs = next(&mut ws).await;
    send(&mut ws, command(&schedule(), 0, obs["t_s"].as_f64().unwrap())).await;
    assert_eq!(next(&mut ws).await["step"], 10);
    drop(ws);
    let s = served.wait_ended(&id).await;
    assert_eq!(s["status"], "failed");
    assert_eq!(s["reason"], "external controller disconnected at step 10", "{s}");
    let r = served.get(&format!("/api/v1/sessions/{id}/commands")).await;
    assert_eq!(r.text().await.unwrap().lines().count(), 1);

    // Attached but silent under `fail`: failed with the step.
    let id = served.submit(&external_doc(json!({"timeout_s": 0.5}))).await;
    let mut ws = served.controller(&id).await.unwrap();
    assert_eq!(next(&mut ws).await["type"], "hello");
    assert_eq!(next(&mut ws).await["type"], "observation");
    let end = next(&mut ws).await;
    assert_eq!(end["type"], "end", "{end}");
    assert_eq!(end["status"], "failed");
    assert_eq!(end["reason"], "external controller: no command for step 0 within 0.5 s", "{end}");

    // Cancelled while it waits: ends at once, and the controller is told.
    let id = served.submit(&external_doc(json!({}))).await;
    let mut ws = served.controller(&id).await.unwrap();
    assert_eq!(next(&mut ws).await["type"], "hello");
    assert_eq!(next(&mut ws).await["type"], "observation");
    let t0 = Instant::now();
    let r = served.post(&format!("/api/v1/sessions/{id}/cancel"), &json!({})).await;
    assert_eq!(r.status(), 200);
    let end = next(&mut ws).await;
    assert_eq!((end["type"].as_str(), end["status"].as_str()), (Some("end"), Some("cancelled")));
    assert!(t0.elapsed() < Duration::from_secs(2));
    // An ended session takes no controller.
    match served.controller(&id).await {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 409),
        other => panic!("attach to an ended session: {:?}", other.map(|_| ())),
    }
}

#[tokio::test]
async fn on_timeout_hold_keeps_the_command_and_completes() {
    let tmp = temp_dir("hold");
    let served = server(tmp.as_path());
    let mut doc = external_doc(json!({"timeout_s": 0.2, "on_timeout": "hold", "period_s": 1.0}));
    doc["duration_s"] = json!(3.0);
    let id = served.submit(&doc).await;
    let mut ws = served.controller(&id).await.unwrap();
    assert_eq!(next(&mut ws).await["type"], "hello");
    let obs = next(&mut ws).await;
    send(&mut ws, command(&schedule(), 0, obs["t_s"].as_f64().unwrap())).await;
    // Says nothing more: every later command is held.
    let end = loop {
        let m = next(&mut ws).await;
        if m["type"] == "end" {
            break m;
        }
    };
    assert_eq!(end["status"], "completed", "{end}");
    let log = served.get(&format!("/api/v1/sessions/{id}/commands")).await.text().await.unwrap();
    let held = log.lines().filter(|l| l.contains("\"held\":true")).count();
    assert_eq!(held, 3, "{log}");
    // The stream's viewers see `command_held` events.
    let url = format!("{}/api/v1/sessions/{id}/stream", served.base.replace("http://", "ws://"));
    let (mut viewer, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let mut n_held = 0;
    loop {
        let m = next(&mut viewer).await;
        if m["type"] == "event" && m["event"]["kind"] == "command_held"
            || m["kind"] == "command_held"
        {
            n_held += 1;
        }
        if m["type"] == "end" {
            break;
        }
    }
    assert_eq!(n_held, 3, "command_held events on the stream");
}

#[tokio::test]
async fn a_service_sweep_of_an_external_scenario_is_refused_with_its_path() {
    let tmp = temp_dir("sweep");
    let served = server(&tmp.as_path().join("data"));
    let sweep = json!({"base": external_doc(json!({})),
                       "vary": [{"path": "duration_s", "values": [5.0, 6.0]}]});
    let r = served.post("/api/v1/sweeps", &sweep).await;
    assert_eq!(r.status(), 422);
    let p: Value = r.json().await.unwrap();
    assert_eq!(p["errors"][0]["path"], "base.control.kind", "{p}");
    assert!(p["errors"][0]["message"].as_str().unwrap().contains("--controller"), "{p}");
    let listed: Value = served.get("/api/v1/sweeps").await.json().await.unwrap();
    assert_eq!(listed["sweeps"], json!([]), "nothing was admitted: {listed}");
}
