//! The operator, live, over the service (against the real binary): commands sent during a
//! session over REST and over the stream socket show in its trajectory at their steps, are
//! kept with the run (also across a restart), and a rerun repeats the run byte for byte.

mod common;

use common::Served;
use common::controller::{Ws, next, send};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("shoal-operator-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

impl Served {
    async fn submit(&self, doc: &Value) -> String {
        let r = self.post("/api/v1/sessions", doc).await;
        assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
        r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
    }

    async fn command(&self, id: &str, c: &Value) -> (u16, Value) {
        let r = self.post(&format!("/api/v1/sessions/{id}/commands"), c).await;
        (r.status().as_u16(), r.json().await.unwrap())
    }

    async fn wait_ended(&self, id: &str) -> Value {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let s: Value = self.get(&format!("/api/v1/sessions/{id}")).await.json().await.unwrap();
            if ["completed", "failed", "cancelled", "interrupted"]
                .contains(&s["status"].as_str().unwrap())
            {
                return s;
            }
            assert!(Instant::now() < deadline, "waited too long: {s}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn csv(&self, id: &str) -> String {
        let r = self.get(&format!("/api/v1/sessions/{id}/trajectory?format=csv")).await;
        assert_eq!(r.status(), 200);
        r.text().await.unwrap()
    }

    async fn stream(&self, id: &str) -> Ws {
        let url = format!("{}/api/v1/sessions/{id}/stream", self.base.replace("http://", "ws://"));
        tokio_tungstenite::connect_async(url).await.unwrap().0
    }
}

/// The paper's formation, paced at 60× so that it is live while the test talks to it.
fn paced_paper() -> Value {
    let mut doc =
        serde_json::to_value(shoal::sim::scenario::preset("paper-no-obstacles").unwrap()).unwrap();
    doc["duration_s"] = json!(240.0);
    doc["realtime_factor"] = json!(60.0);
    doc
}

/// (t_s, vehicle) → the row's fields, from a trajectory CSV.
fn rows(csv: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = csv.lines();
    let header = lines.next().unwrap().split(',').map(str::to_string).collect();
    (header, lines.map(|l| l.split(',').map(str::to_string).collect()).collect())
}

/// Vehicle `vehicle`'s leader position at the first recorded time at or after `t_s`.
fn leader_at(csv: &str, vehicle: usize, t_s: f64) -> [f64; 3] {
    let (header, rows) = rows(csv);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (t, v) = (col("t_s"), col("vehicle"));
    let row = rows
        .iter()
        .find(|r| r[v] == vehicle.to_string() && r[t].parse::<f64>().unwrap() >= t_s - 1e-9)
        .unwrap();
    ["leader_x_m", "leader_y_m", "leader_z_m"].map(|c| row[col(c)].parse().unwrap())
}

#[tokio::test]
async fn commands_over_rest_and_the_socket_shape_the_run_and_a_rerun_repeats_it() {
    let dir = temp_dir("live");
    let served = Served::start(&dir.join("data"), &[]);
    let doc = paced_paper();
    let id = served.submit(&doc).await;
    let mut ws = served.stream(&id).await;
    assert_eq!(next(&mut ws).await["type"], "hello");

    // Over REST: vehicle 1's node moves at the next step; an obstacle appears at 100 s.
    let (status, set) = served
        .command(&id, &json!({"type": "set_node", "vehicle": 1, "offset_m": [0.0, -15.0, -9.0]}))
        .await;
    assert_eq!(status, 202, "{set}");
    let set_step = set["step"].as_u64().unwrap();
    assert_eq!(set["seq"], 0);
    let (status, added) = served
        .command(
            &id,
            &json!({"type": "add_obstacle", "at_s": 100.0,
                    "obstacle": {"sphere": {"center_m": [420.0, 60.0, 40.0], "radius_m": 4.0}}}),
        )
        .await;
    assert_eq!(
        (status, added["step"].as_u64(), added["obstacle"].as_u64()),
        (202, Some(10_000), Some(0)),
        "{added}"
    );
    // Over the socket: a new segment at 90 s and vehicle 2's recall at 120 s.
    send(
        &mut ws,
        json!({"type": "append_motion", "speed_mps": 2.0, "yaw_deg": 45.0, "at_s": 90.0})
            .to_string(),
    )
    .await;
    send(&mut ws, json!({"type": "recall", "vehicle": 2, "at_s": 120.0}).to_string()).await;
    send(&mut ws, json!({"type": "recall", "vehicle": 9}).to_string()).await;
    let mut acks = Vec::new();
    let mut operator_events = Vec::new();
    let end = loop {
        let m = next(&mut ws).await;
        match m["type"].as_str().unwrap() {
            "ack" | "error" => acks.push(m),
            "event" if m["kind"] == "operator" => operator_events.push(m),
            "end" => break m,
            _ => {}
        }
    };
    assert_eq!(end["status"], "completed", "{end}");
    assert_eq!(acks.len(), 3, "{acks:?}");
    assert_eq!(
        (acks[0]["type"].as_str(), acks[0]["action"].as_str(), acks[0]["step"].as_u64()),
        (Some("ack"), Some("append_motion"), Some(9000))
    );
    assert_eq!(
        (acks[1]["action"].as_str(), acks[1]["step"].as_u64(), acks[1]["seq"].as_u64()),
        (Some("recall"), Some(12_000), Some(3))
    );
    assert_eq!(acks[2]["type"], "error");
    assert_eq!(acks[2]["errors"][0]["path"], "vehicle", "{}", acks[2]);
    // Each applied at its step, in step order, as an `operator` event.
    let steps: Vec<u64> = operator_events.iter().map(|e| e["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [set_step, 9000, 10_000, 12_000], "{operator_events:?}");
    assert_eq!(operator_events[3]["vehicle"], 2);
    assert_eq!(operator_events[3]["command"], json!({"type": "recall", "vehicle": 2}));
    assert_eq!(operator_events[2]["obstacle"], 0);

    // The trajectory shows each: against the same document run without commands (`shoal
    // run`), vehicle 1's leader moved by the offset change from the set_node's step on.
    let csv = served.csv(&id).await;
    let plain = String::from_utf8(common::cli_trajectory(&doc, &dir.join("plain"), "csv")).unwrap();
    let set_t = set_step as f64 * 0.01;
    let leaders = doc["structure"]["leaders_m"].as_array().unwrap();
    let centroid: Vec<f64> =
        (0..3).map(|k| leaders.iter().map(|l| l[k].as_f64().unwrap()).sum::<f64>() / 4.0).collect();
    let was: Vec<f64> = (0..3).map(|k| leaders[1][k].as_f64().unwrap() - centroid[k]).collect();
    let (moved, base) = (leader_at(&csv, 1, set_t + 0.1), leader_at(&plain, 1, set_t + 0.1));
    for (k, want) in [0.0, -15.0, -9.0].iter().enumerate() {
        assert!(
            (moved[k] - base[k] - (want - was[k])).abs() < 1e-6,
            "axis {k}: {moved:?} vs {base:?}"
        );
    }
    assert_eq!(
        leader_at(&csv, 0, set_t + 0.1),
        leader_at(&plain, 0, set_t + 0.1),
        "vehicle 0's leader unmoved"
    );
    // From 90 s the structure flies north-east at 2 m/s: 10 s later it has gone 20 m.
    let (a, b) = (leader_at(&csv, 0, 90.0), leader_at(&csv, 0, 100.0));
    assert!(
        ((b[0] - a[0]) - 20.0 * 0.5f64.sqrt()).abs() < 1e-3
            && ((b[1] - a[1]) - 20.0 * 0.5f64.sqrt()).abs() < 1e-3,
        "{a:?} → {b:?}"
    );
    // The obstacle is in the water from 100 s: every clearance is `inf` before, a distance after.
    let (header, all) = rows(&csv);
    let [t, c, v, z] = ["t_s", "clearance_m", "vehicle", "z_m"]
        .map(|n| header.iter().position(|h| h == n).unwrap());
    let time = |r: &Vec<String>| r[t].parse::<f64>().unwrap();
    assert!(all.iter().filter(|r| time(r) < 100.0 - 1e-9).all(|r| r[c] == "inf"));
    assert!(
        all.iter()
            .filter(|r| time(r) >= 100.0 - 1e-9)
            .all(|r| r[c].parse::<f64>().unwrap().is_finite())
    );
    // Recalled at 120 s, vehicle 2 climbs from its 27 m node to the surface; the plain run's stays deep.
    let depth = |csv: &str, at: f64| {
        let (_, rs) = rows(csv);
        rs.iter().find(|r| r[v] == "2" && (time(r) - at).abs() < 1e-6).unwrap()[z]
            .parse::<f64>()
            .unwrap()
    };
    assert!(
        (depth(&csv, 119.9) - depth(&plain, 119.9)).abs() < 1.0,
        "the same dive until the recall"
    );
    assert!(
        depth(&csv, 240.0) <= 0.5 && depth(&plain, 240.0) > 20.0,
        "{} vs {}",
        depth(&csv, 240.0),
        depth(&plain, 240.0)
    );
    // Vehicle 2 surfaced after its recall.
    let s: Value = served.get(&format!("/api/v1/sessions/{id}")).await.json().await.unwrap();
    let v2 = &s["summary"]["vehicles"][2]["formation"];
    assert_eq!(v2["recalled_s"], 120.0, "{v2}");
    assert!(v2["surfaced_s"].as_f64().is_some_and(|t| t > 120.0), "{v2}");

    // Kept with the run: listed in order, and a rerun (replaying them) gives the same bytes.
    let listed: Value =
        served.get(&format!("/api/v1/sessions/{id}/operator-commands")).await.json().await.unwrap();
    let kinds: Vec<&str> =
        listed.as_array().unwrap().iter().map(|c| c["command"]["type"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["set_node", "add_obstacle", "append_motion", "recall"], "{listed}");
    let r = served.post(&format!("/api/v1/sessions/{id}/rerun"), &json!(null)).await;
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
    served.wait_ended(&id).await;
    assert!(served.csv(&id).await == csv, "the rerun is the same run");

    // A command to an ended session is a conflict; the store keeps them across a restart.
    let (status, _) = served.command(&id, &json!({"type": "recall", "vehicle": 0})).await;
    assert_eq!(status, 409);
    served.stop();
    let served = Served::start(&dir.join("data"), &[]);
    let again: Value =
        served.get(&format!("/api/v1/sessions/{id}/operator-commands")).await.json().await.unwrap();
    assert_eq!(again, listed);
    let r = served.post(&format!("/api/v1/sessions/{id}/rerun"), &json!(null)).await;
    assert_eq!(r.status(), 200);
    served.wait_ended(&id).await;
    assert!(served.csv(&id).await == csv, "the rerun after a restart is the same run");
}

#[tokio::test]
async fn bad_commands_are_refused_with_their_paths() {
    let dir = temp_dir("bad");
    let served = Served::start(&dir.join("data"), &[]);
    let id = served.submit(&paced_paper()).await;
    let r = served.post(&format!("/api/v1/sessions/{id}/pause"), &json!(null)).await;
    assert_eq!(r.status(), 200);
    for (c, path) in [
        (json!({"type": "recall", "vehicle": 4}), "vehicle"),
        (json!({"type": "recall"}), "vehicle"),
        (json!({"type": "recall", "vehicle": 0, "at_s": 0.0}), "at_s"),
        (json!({"type": "recall", "vehicle": 0, "at_s": 1000.0}), "at_s"),
        (json!({"type": "append_motion", "speed_mps": 1.0, "pitch_deg": 120.0}), "pitch_deg"),
        (
            json!({"type": "add_obstacle", "obstacle": {"sphere": {"center_m": [0, 0, 0], "radius_m": 0}}}),
            "obstacle.sphere.radius_m",
        ),
        (json!({"type": "remove_obstacle", "obstacle": 0}), "obstacle"),
        (json!({"type": "teleport"}), "type"),
        (json!([1, 2]), "(root)"),
    ] {
        let (status, p) = served.command(&id, &c).await;
        assert_eq!(status, 422, "{c}: {p}");
        assert_eq!(p["errors"][0]["path"], path, "{c}: {p}");
    }
    let listed: Value =
        served.get(&format!("/api/v1/sessions/{id}/operator-commands")).await.json().await.unwrap();
    assert_eq!(listed, json!([]), "nothing refused is kept");
    // Open loop has no formation to command.
    let open = serde_json::to_value(shoal::sim::scenario::preset("remus-turn").unwrap()).unwrap();
    let other = served.submit(&open).await;
    let (status, p) = served.command(&other, &json!({"type": "recall", "vehicle": 0})).await;
    assert!(status == 422 && p["errors"][0]["path"] == "type" || status == 409, "{status} {p}");
    let (status, _) = served
        .command("00000000-0000-0000-0000-000000000000", &json!({"type": "recall", "vehicle": 0}))
        .await;
    assert_eq!(status, 404);
}

#[tokio::test]
async fn a_command_reaches_a_session_a_worker_is_stepping() {
    // Unpaced and long: the session is on a worker nearly all the time, which hands its world
    // over at the next step.
    let dir = temp_dir("worker");
    let served = Served::start(&dir.join("data"), &[]);
    let mut doc = paced_paper();
    doc["realtime_factor"] = Value::Null;
    doc["duration_s"] = json!(3000.0);
    doc["record_every_s"] = json!(1.0);
    let id = served.submit(&doc).await;
    let mut taken = Vec::new();
    for k in 0..5 {
        let (status, r) = served
            .command(
                &id,
                &json!({"type": "set_node", "vehicle": 0, "offset_m": [0.0, k as f64, 0.0]}),
            )
            .await;
        if status == 409 {
            break;
        }
        assert_eq!(status, 202, "{r}");
        taken.push(r["step"].as_u64().unwrap());
    }
    assert!(!taken.is_empty());
    assert!(taken.windows(2).all(|w| w[0] <= w[1]), "{taken:?}");
    served.wait_ended(&id).await;
    let listed: Value =
        served.get(&format!("/api/v1/sessions/{id}/operator-commands")).await.json().await.unwrap();
    assert_eq!(listed.as_array().unwrap().len(), taken.len());
}
