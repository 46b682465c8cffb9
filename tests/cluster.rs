//! Cluster mode end to end: a real `nats-server` (JetStream, started here per test on a free
//! loopback port) and a real PostgreSQL (`.ci/services.sh` starts one; each test gets its own
//! database), with several real `shoal serve --role api|worker` processes on loopback. Clients
//! use HTTP and real WebSockets through the API nodes.
//!
//! Needs `SHOAL_TEST_DATABASE_URL` (an admin URL of the server) and `SHOAL_TEST_NATS_SERVER`
//! (the binary), which `. .ci/services.sh` sets. Without them the tests say so and pass,
//! unless `SHOAL_REQUIRE_CLUSTER=1` (set by `.ci/test`, so CI cannot skip them).

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

mod common;
use common::Served;

/// Seconds a worker may go silent before its work is redelivered, in these tests.
const ACK_WAIT_S: &str = "2";

struct Services {
    nats: Child,
    nats_url: String,
    database_url: String,
    dir: PathBuf,
}

impl Drop for Services {
    fn drop(&mut self) {
        let _ = self.nats.kill();
        let _ = self.nats.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A fresh nats-server and a fresh database, or `None` (skipped) when the environment has
/// neither.
fn services(tag: &str) -> Option<Services> {
    let (Ok(admin_url), Ok(nats_bin)) =
        (std::env::var("SHOAL_TEST_DATABASE_URL"), std::env::var("SHOAL_TEST_NATS_SERVER"))
    else {
        assert!(
            std::env::var("SHOAL_REQUIRE_CLUSTER").is_err(),
            "SHOAL_REQUIRE_CLUSTER is set but SHOAL_TEST_DATABASE_URL / SHOAL_TEST_NATS_SERVER \
             are not: source .ci/services.sh first"
        );
        eprintln!("cluster test `{tag}` skipped: source .ci/services.sh to run it");
        return None;
    };
    let dir = std::env::temp_dir().join(format!("shoal-cluster-{tag}-{}", uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&dir).unwrap();
    let port = free_port();
    let nats = Command::new(nats_bin)
        .args(["-js", "-a", "127.0.0.1", "-p", &port.to_string(), "-sd"])
        .arg(dir.join("nats"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start nats-server");
    let deadline = Instant::now() + Duration::from_secs(10);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "nats-server did not listen");
        std::thread::sleep(Duration::from_millis(20));
    }
    let db = format!("shoal_{}_{}", tag, uuid::Uuid::new_v4().simple());
    let made = Command::new("psql")
        .arg(&admin_url)
        .args(["-q", "-c", &format!("CREATE DATABASE {db}")])
        .status()
        .expect("run psql");
    assert!(made.success(), "could not create the test database");
    let base = admin_url.rsplit_once('/').map_or(admin_url.as_str(), |(b, _)| b).to_string();
    Some(Services {
        nats,
        nats_url: format!("nats://127.0.0.1:{port}"),
        database_url: format!("{base}/{db}"),
        dir,
    })
}

impl Services {
    fn node(&self, role: &str, extra: &[&str]) -> Served {
        let mut args = vec![
            "serve",
            "--role",
            role,
            "--bind",
            "127.0.0.1:0",
            "--nats",
            &self.nats_url,
            "--database",
            &self.database_url,
            "--ack-wait-s",
            ACK_WAIT_S,
        ];
        args.extend_from_slice(extra);
        Served::spawn(&args)
    }
}

impl Served {
    async fn json(&self, path: &str) -> Value {
        let r = self.get(path).await;
        assert_eq!(r.status(), 200, "GET {path}");
        r.json().await.unwrap()
    }

    async fn text(&self, path: &str) -> String {
        let r = self.get(path).await;
        assert_eq!(r.status(), 200, "GET {path}");
        r.text().await.unwrap()
    }

    async fn created(&self, path: &str, body: &Value) -> String {
        let r = self.post(path, body).await;
        assert_eq!(r.status(), 201, "POST {path}");
        let v: Value = r.json().await.unwrap();
        v["id"].as_str().unwrap().to_string()
    }

    async fn wait_for(&self, path: &str, secs: u64, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let v = self.json(path).await;
            if done(&v) {
                return v;
            }
            assert!(Instant::now() < deadline, "timed out waiting on {path}: {v}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// A counter of the worker's `/metrics`.
    async fn counter(&self, name: &str) -> f64 {
        let text = self.text("/metrics").await;
        text.lines()
            .find_map(|l| l.strip_prefix(name).and_then(|v| v.trim().parse().ok()))
            .unwrap_or_else(|| panic!("no {name} in {text}"))
    }
}

/// A whole stream, read through the API node's WebSocket: every frame's step, the `end`.
async fn stream(base: &str, id: &str) -> (Vec<u64>, Value) {
    let url = format!("{}/api/v1/sessions/{id}/stream", base.replace("http://", "ws://"));
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.expect("WebSocket");
    let mut steps = Vec::new();
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(120), ws.next())
            .await
            .expect("the stream stalled")
            .expect("the stream closed before `end`")
            .expect("WebSocket error");
        let Message::Text(t) = msg else { continue };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        match v["type"].as_str() {
            Some("frame") => steps.push(v["step"].as_u64().unwrap()),
            Some("end") => return (steps, v),
            _ => {}
        }
    }
}

/// The paper scenario cut to `duration_s`, paced at `rtf` times real time.
fn session_doc(duration_s: f64, rtf: f64) -> Value {
    let out =
        Command::new(env!("CARGO_BIN_EXE_shoal")).args(["preset", "paper-fig1"]).output().unwrap();
    let mut doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    doc["duration_s"] = json!(duration_s);
    doc["realtime_factor"] = json!(rtf);
    doc
}

/// 2 gains × `samples` draws of the start, the paper scenario cut to 30 s.
fn sweep_doc(samples: u64) -> Value {
    json!({
        "base": "paper-fig1",
        "vary": [
            {"path": "duration_s", "values": [30.0]},
            {"path": "control.gains.k_R", "values": [1.0, 1.7]},
            {"path": "vehicles[*].initial.position_m[0]", "normal": {"mean": 0, "std": 2}, "offset": true}
        ],
        "samples": samples,
        "seed": 11
    })
}

/// `shoal run` on `doc`: the trajectory CSV.
fn cli_run(doc: &Value, dir: &Path) -> String {
    String::from_utf8(common::cli_trajectory(doc, dir, "csv")).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_worker_loses_nothing_and_the_results_are_the_single_node_ones() {
    let Some(svc) = services("kill") else { return };
    let api = svc.node("api", &[]);
    let a = svc.node("worker", &["--workers", "1"]);
    let b = svc.node("worker", &["--workers", "1"]);

    // 200 variants and 10 live sessions (paced at 10× real time: 40 s take 4 s).
    let sweep = sweep_doc(100);
    let sweep_id = api.created("/api/v1/sweeps", &sweep).await;
    let session = session_doc(40.0, 10.0);
    let mut ids = Vec::new();
    for _ in 0..10 {
        ids.push(api.created("/api/v1/sessions", &session).await);
    }
    let streams: Vec<_> = ids
        .iter()
        .map(|id| {
            let (base, id) = (api.base.clone(), id.clone());
            tokio::spawn(async move { stream(&base, &id).await })
        })
        .collect();

    // Kill worker A while it runs sessions and the sweep is part done.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let done = api.json(&format!("/api/v1/sweeps/{sweep_id}")).await["done"].as_u64().unwrap();
        let running_on_a = a.counter("shoal_worker_sessions_running").await;
        if done >= 20 && running_on_a >= 1.0 {
            eprintln!(
                "killing worker A: {done} rows stored, {running_on_a} sessions running on it"
            );
            break;
        }
        assert!(Instant::now() < deadline, "worker A never held a session mid-sweep");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let a_running_before = a.counter("shoal_worker_sessions_running").await;
    let a_ended_before = a.counter("shoal_worker_sessions_ended_total").await;
    a.kill_9();

    // Every stream: frames from step 0, strictly increasing (ordered, no duplicates), all of
    // them, and one `end`: completed.
    let expected_frames = 40.0 / 0.1 + 1.0;
    for (id, s) in ids.iter().zip(streams) {
        let (steps, end) = s.await.unwrap();
        assert_eq!(end["status"], "completed", "session {id}: {end}");
        assert_eq!(steps.first(), Some(&0), "session {id} starts at step 0");
        assert!(steps.windows(2).all(|w| w[0] < w[1]), "session {id}: steps out of order");
        assert_eq!(steps.len() as f64, expected_frames, "session {id}: every frame once");
    }
    // The sessions A held were redelivered to B and run there. A may still have ended some
    // of the `a_running_before` it held between the counters' read and the kill (seen on a
    // loaded machine): each of those ended on A, uncounted here, and not again on B.
    let b_ended = b.counter("shoal_worker_sessions_ended_total").await;
    let counted = b_ended + a_ended_before;
    assert!(
        counted <= 10.0 && counted >= 10.0 - a_running_before,
        "every session ended once on a live worker: {b_ended} on B, {a_ended_before} on A \
         before the kill, {a_running_before} running on A then"
    );

    let info = api
        .wait_for(&format!("/api/v1/sweeps/{sweep_id}"), 180, |v| v["status"] == "completed")
        .await;
    assert_eq!(info["done"], 200);

    // Results equal a single-node run of the same inputs, byte for byte.
    let csv = api.text(&format!("/api/v1/sweeps/{sweep_id}/results?format=csv")).await;
    let variants: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(variants.len(), 200, "no variant missing or twice");
    let want: Vec<String> = (0..200).map(|k| k.to_string()).collect();
    assert_eq!(variants, want);
    assert_eq!(csv, common::cli_sweep_csv(&sweep, &svc.dir), "the cluster's results are the CLI's");
    let mut unpaced = session.clone();
    unpaced["realtime_factor"] = Value::Null;
    let reference = cli_run(&unpaced, &svc.dir);
    for id in &ids {
        let v = api.json(&format!("/api/v1/sessions/{id}")).await;
        assert_eq!(v["status"], "completed");
        let traj = api.text(&format!("/api/v1/sessions/{id}/trajectory")).await;
        assert_eq!(traj, reference, "session {id}'s stored run is the CLI's");
    }
    b.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn any_api_node_serves_any_session_or_sweep_and_cancel_reaches_the_worker() {
    let Some(svc) = services("nodes") else { return };
    let first = svc.node("api", &[]);
    let second = svc.node("api", &[]);
    let worker = svc.node("worker", &["--workers", "1"]);

    // Started through the first node, streamed (from step 0) through the second.
    let doc = session_doc(20.0, 10.0);
    let id = first.created("/api/v1/sessions", &doc).await;
    let (via_second, via_first) = tokio::join!(stream(&second.base, &id), stream(&first.base, &id));
    assert_eq!(via_second.1["status"], "completed");
    assert_eq!(via_second.0.first(), Some(&0));
    assert_eq!(via_second.0, via_first.0, "both nodes stream the same frames");
    assert_eq!(via_second.0.len(), 201);
    let on_second = second.json(&format!("/api/v1/sessions/{id}")).await;
    assert_eq!(on_second["status"], "completed");
    // A late joiner on the second node after the end gets the whole run too.
    let (late, end) = stream(&second.base, &id).await;
    assert_eq!(late, via_first.0);
    assert_eq!(end["status"], "completed");

    // A sweep admitted by the first node is found, followed and read through the second.
    let sweep_id = first.created("/api/v1/sweeps", &sweep_doc(3)).await;
    let on_second = second
        .wait_for(&format!("/api/v1/sweeps/{sweep_id}"), 60, |v| v["status"] == "completed")
        .await;
    assert_eq!(on_second["done"], 6);
    // The first node reads the rows on its own poll: compare once it has them all too.
    first.wait_for(&format!("/api/v1/sweeps/{sweep_id}"), 10, |v| v["status"] == "completed").await;
    let results = format!("/api/v1/sweeps/{sweep_id}/results?format=csv");
    assert_eq!(second.text(&results).await, first.text(&results).await);

    // Cancel through the second node reaches the worker, which ends the run with its summary.
    let slow = session_doc(600.0, 5.0);
    let id = first.created("/api/v1/sessions", &slow).await;
    second.wait_for(&format!("/api/v1/sessions/{id}"), 30, |v| v["status"] == "running").await;
    let t0 = Instant::now();
    let r = second.post(&format!("/api/v1/sessions/{id}/cancel"), &json!({})).await;
    assert_eq!(r.status(), 200);
    let v =
        first.wait_for(&format!("/api/v1/sessions/{id}"), 10, |v| v["status"] == "cancelled").await;
    assert!(t0.elapsed() < Duration::from_secs(3), "cancel took {:?}", t0.elapsed());
    assert!(v["summary"].is_object(), "the worker's summary came back: {v}");
    worker.stop();
    second.stop();
    first.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn work_whose_workers_keep_dying_fails_with_a_reason() {
    let Some(svc) = services("poison") else { return };
    let api = svc.node("api", &[]);
    // One delivery allowed: the worker that gets it a second time gives it up.
    let doc = session_doc(600.0, 1.0);
    let id = api.created("/api/v1/sessions", &doc).await;
    let doomed = svc.node("worker", &["--workers", "1", "--max-deliveries", "1"]);
    api.wait_for(&format!("/api/v1/sessions/{id}"), 30, |v| v["status"] == "running").await;
    doomed.kill_9();
    let heir = svc.node("worker", &["--workers", "1", "--max-deliveries", "1"]);
    let v = api.wait_for(&format!("/api/v1/sessions/{id}"), 30, |v| v["status"] == "failed").await;
    let reason = v["reason"].as_str().unwrap();
    assert!(reason.contains("worker was lost 1 times"), "{reason}");
    assert_eq!(heir.counter("shoal_worker_given_up_total").await, 1.0);
    heir.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_api_node_killed_mid_run_follows_its_work_again_after_a_restart() {
    let Some(svc) = services("restart") else { return };
    let api = svc.node("api", &[]);
    let worker = svc.node("worker", &["--workers", "1"]);
    let doc = session_doc(20.0, 5.0);
    let mut ids = Vec::new();
    for _ in 0..3 {
        ids.push(api.created("/api/v1/sessions", &doc).await);
    }
    let sweep = sweep_doc(10);
    let sweep_id = api.created("/api/v1/sweeps", &sweep).await;
    api.wait_for(&format!("/api/v1/sessions/{}", ids[0]), 30, |v| v["status"] == "running").await;
    api.kill_9();

    // The work went on meanwhile; the new node follows it from the broker and the store.
    let api = svc.node("api", &[]);
    for id in &ids {
        let (steps, end) = stream(&api.base, id).await;
        assert_eq!(end["status"], "completed", "session {id}: {end}");
        assert_eq!(steps, (0..=200).map(|k| k * 10).collect::<Vec<u64>>(), "session {id}");
    }
    api.wait_for(&format!("/api/v1/sweeps/{sweep_id}"), 60, |v| v["status"] == "completed").await;
    let csv = api.text(&format!("/api/v1/sweeps/{sweep_id}/results?format=csv")).await;
    assert_eq!(csv, common::cli_sweep_csv(&sweep, &svc.dir));
    worker.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restored_sweep_whose_variants_were_lost_is_published_again() {
    let Some(svc) = services("republish") else { return };
    let api = svc.node("api", &[]);
    let sweep = sweep_doc(5);
    let sweep_id = api.created("/api/v1/sweeps", &sweep).await;
    api.kill_9();
    // As if the node had died before its messages reached the stream: none are left.
    let config = shoal::cluster::ClusterConfig::new(&svc.nats_url, &svc.database_url);
    let conn = shoal::cluster::Connection::open(&config).await.expect("nats");
    let subject = shoal::cluster::variant_subject(&sweep_id.parse().unwrap());
    let purged = conn.work.purge().filter(subject).await.expect("purge");
    assert_eq!(purged.purged, 10, "the 10 variants were on the stream");

    let api = svc.node("api", &[]);
    let worker = svc.node("worker", &["--workers", "1"]);
    api.wait_for(&format!("/api/v1/sweeps/{sweep_id}"), 60, |v| v["status"] == "completed").await;
    let csv = api.text(&format!("/api/v1/sweeps/{sweep_id}/results?format=csv")).await;
    assert_eq!(csv, common::cli_sweep_csv(&sweep, &svc.dir));
    worker.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_cancel_is_stored_before_its_answer_and_survives_a_killed_api_node() {
    let Some(svc) = services("cancel") else { return };
    let api = svc.node("api", &[]);
    let worker = svc.node("worker", &["--workers", "1"]);
    let id = api.created("/api/v1/sweeps", &sweep_doc(200)).await; // 400 variants
    let path = format!("/api/v1/sweeps/{id}");
    api.wait_for(&path, 60, |v| v["done"].as_u64() >= Some(2)).await;
    let r = api.post(&format!("{path}/cancel"), &json!({})).await;
    assert_eq!(r.status(), 200);
    let answer: Value = r.json().await.unwrap();
    assert_eq!(answer["status"], "cancelled", "the answer shows the sweep cancelled: {answer}");
    api.kill_9();

    // The worker may finish the variant it holds: the store refuses its row.
    let api = svc.node("api", &[]);
    let after = api.json(&path).await;
    assert_eq!(after["status"], "cancelled", "after the API node's kill -9: {after}");
    let done = after["done"].as_u64().unwrap();
    assert!(done < 400, "{after}");
    tokio::time::sleep(Duration::from_secs(2)).await;
    let again = svc.node("api", &[]);
    assert_eq!(again.json(&path).await["done"].as_u64(), Some(done), "no row after the cancel");
    again.stop();
    worker.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_worker_hands_its_sessions_back_and_another_runs_them_whole() {
    let Some(svc) = services("handback") else { return };
    let api = svc.node("api", &[]);
    let leaving = svc.node("worker", &["--workers", "1"]);
    // 20 s at 5× real time: 4 s, so that it is mid-run when its worker stops.
    let doc = session_doc(20.0, 5.0);
    let id = api.created("/api/v1/sessions", &doc).await;
    let streamed = {
        let (base, id) = (api.base.clone(), id.clone());
        tokio::spawn(async move { stream(&base, &id).await })
    };
    api.wait_for(&format!("/api/v1/sessions/{id}"), 30, |v| v["status"] == "running").await;
    let heir = svc.node("worker", &["--workers", "1"]);
    // SIGTERM: a clean stop, which hands the session back rather than ending it.
    leaving.stop();

    let (steps, end) = streamed.await.unwrap();
    assert_eq!(end["status"], "completed", "{end}");
    assert_eq!(steps, (0..=200).map(|k| k * 10).collect::<Vec<u64>>(), "every frame once");
    assert_eq!(heir.counter("shoal_worker_sessions_ended_total").await, 1.0);
    let mut unpaced = doc.clone();
    unpaced["realtime_factor"] = Value::Null;
    let traj = api.text(&format!("/api/v1/sessions/{id}/trajectory")).await;
    assert_eq!(traj, cli_run(&unpaced, &svc.dir), "the stored run is the CLI's");
    heir.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_external_controller_on_any_api_node_drives_the_worker_and_its_run_replays() {
    use common::controller::{connect, drive, external_doc, next, open_loop_doc, schedule};
    let Some(svc) = services("controller") else { return };
    let reference = cli_run(&open_loop_doc(), &svc.dir.join("cli"));
    let first = svc.node("api", &[]);
    let second = svc.node("api", &[]);

    // Admitted through the first node while no worker runs: the controller attached to the
    // second node waits (upgraded) until a worker takes the session, then gets its hello.
    let id = first.created("/api/v1/sessions", &external_doc(json!({}))).await;
    let mut ws = connect(&second.base, &id).await.expect("the controller's socket");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let worker = svc.node("worker", &["--workers", "1"]);
    let hello = next(&mut ws).await;
    assert_eq!(hello["type"], "hello", "{hello}");
    assert_eq!(hello["session"], id.as_str());
    // A second controller, through the other node: the worker refuses it, 409.
    match connect(&first.base, &id).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 409),
        other => panic!("a second controller: {:?}", other.map(|_| ())),
    }
    let path = format!("/api/v1/sessions/{id}");
    let view = second.json(&path).await;
    assert_eq!(view["control"]["attached"], true, "{view}");
    let end = drive(&mut ws, &schedule()).await;
    assert_eq!(end["status"], "completed", "{end}");
    first.wait_for(&path, 30, |v| v["status"] == "completed").await;
    let csv = first.text(&format!("{path}/trajectory?format=csv")).await;
    assert!(csv == reference, "the relayed run differs from `shoal run` of the open loop");
    let log = second.text(&format!("{path}/commands")).await;
    assert_eq!(log.lines().count(), 121, "one command per control period");

    // A rerun through the second node replays the stored log on the worker: the same bytes.
    let r = second.post(&format!("{path}/rerun"), &json!({})).await;
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
    second.wait_for(&path, 30, |v| v["status"] == "completed").await;
    assert!(second.text(&format!("{path}/trajectory?format=csv")).await == reference);
    assert_eq!(second.text(&format!("{path}/commands")).await, log, "the replay's log");

    // A controller that goes away mid-run (a rerun that waits for a new one): the session
    // fails with the reason.
    let r = second.post(&format!("{path}/rerun"), &json!({"replay": false})).await;
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
    let mut ws = connect(&second.base, &id).await.expect("the controller's socket");
    assert_eq!(next(&mut ws).await["type"], "hello");
    assert_eq!(next(&mut ws).await["type"], "observation");
    drop(ws);
    let v = second.wait_for(&path, 30, |v| v["status"] == "failed").await;
    let reason = v["reason"].as_str().unwrap_or_default();
    assert!(reason.contains("controller disconnected at step 0"), "{v}");
    worker.stop();
    second.stop();
    first.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_under_an_external_controller_whose_worker_dies_fails_and_the_controller_hears_it() {
    use common::controller::{command, connect, external_doc, next, schedule, send};
    let Some(svc) = services("controller_lost") else { return };
    let api = svc.node("api", &[]);
    let doomed = svc.node("worker", &["--workers", "1"]);
    let id = api.created("/api/v1/sessions", &external_doc(json!({}))).await;
    let mut ws = connect(&api.base, &id).await.expect("the controller's socket");
    assert_eq!(next(&mut ws).await["type"], "hello");
    let ol = schedule();
    for _ in 0..3 {
        let m = next(&mut ws).await;
        assert_eq!(m["type"], "observation", "{m}");
        send(&mut ws, command(&ol, m["step"].as_u64().unwrap(), m["t_s"].as_f64().unwrap())).await;
    }
    assert_eq!(next(&mut ws).await["type"], "observation");
    doomed.kill_9();
    // Its message goes to the next worker after the ack wait, which does not run it again.
    let heir = svc.node("worker", &["--workers", "1"]);
    let end = loop {
        let m = tokio::time::timeout(Duration::from_secs(30), next(&mut ws)).await.unwrap();
        if m["type"] == "end" {
            break m;
        }
    };
    assert_eq!(end["status"], "failed", "{end}");
    let reason = end["reason"].as_str().unwrap_or_default();
    assert!(reason.contains("does not move to another worker"), "{end}");
    let v = api.json(&format!("/api/v1/sessions/{id}")).await;
    assert_eq!(v["status"], "failed", "{v}");
    heir.stop();
    api.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_commands_through_any_api_node_reach_the_worker_and_survive_its_loss() {
    let Some(svc) = services("operator") else { return };
    let first = svc.node("api", &[]);
    let second = svc.node("api", &[]);
    // 60 s at 10× real time: 6 s, live while the test talks to it.
    let doc = session_doc(60.0, 10.0);
    let id = first.created("/api/v1/sessions", &doc).await;
    let path = format!("/api/v1/sessions/{id}");
    // No worker yet: the command waits for one, then is refused as busy (503), not lost.
    let r = first.post(&format!("{path}/commands"), &json!({"type": "recall", "vehicle": 0})).await;
    assert_eq!(r.status(), 503, "{}", r.text().await.unwrap());
    let doomed = svc.node("worker", &["--workers", "1"]);
    first.wait_for(&path, 30, |v| v["status"] == "running").await;

    let post = |node: &Served, c: Value| {
        let (url, http) = (format!("{}{path}/commands", node.base), node.http.clone());
        async move {
            let r = http.post(url).json(&c).send().await.unwrap();
            (r.status().as_u16(), r.json::<Value>().await.unwrap())
        }
    };
    let (status, set) =
        post(&first, json!({"type": "set_node", "vehicle": 3, "offset_m": [-10.0, 5.0, 4.0]}))
            .await;
    assert_eq!(status, 202, "{set}");
    let (status, added) = post(
        &second,
        json!({"type": "add_obstacle", "at_s": 45.0,
               "obstacle": {"sphere": {"center_m": [250.0, 40.0, 10.0], "radius_m": 3.0}}}),
    )
    .await;
    assert_eq!(
        (status, added["step"].as_u64(), added["obstacle"].as_u64()),
        (202, Some(4500), Some(3)),
        "{added}"
    );
    let (status, bad) = post(&second, json!({"type": "recall", "vehicle": 7})).await;
    assert_eq!((status, bad["errors"][0]["path"].as_str()), (422, Some("vehicle")), "{bad}");
    // Over the second node's stream socket: a recall at 50 s.
    let url = format!("{}{path}/stream", second.base.replace("http://", "ws://"));
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    ws.send(Message::Text(
        json!({"type": "recall", "vehicle": 1, "at_s": 50.0}).to_string().into(),
    ))
    .await
    .unwrap();
    let ack = loop {
        let Message::Text(t) = ws.next().await.unwrap().unwrap() else { continue };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        if v["type"] == "ack" || v["type"] == "error" {
            break v;
        }
    };
    assert_eq!((ack["type"].as_str(), ack["step"].as_u64()), (Some("ack"), Some(5000)), "{ack}");

    // The worker dies; another runs the session again from the start with every command kept.
    let heir = svc.node("worker", &["--workers", "1"]);
    doomed.kill_9();
    let done =
        first.wait_for(&path, 90, |v| v["status"] == "completed" || v["status"] == "failed").await;
    assert_eq!(done["status"], "completed", "{done}");
    let listed = second.json(&format!("{path}/operator-commands")).await;
    let steps: Vec<u64> =
        listed.as_array().unwrap().iter().map(|c| c["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, [set["step"].as_u64().unwrap(), 4500, 5000], "{listed}");
    let csv = first.text(&format!("{path}/trajectory?format=csv")).await;
    // A rerun through the other node replays them on the worker: the same bytes.
    let r = second.post(&format!("{path}/rerun"), &json!(null)).await;
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
    second.wait_for(&path, 90, |v| v["status"] == "completed").await;
    assert!(
        second.text(&format!("{path}/trajectory?format=csv")).await == csv,
        "the rerun differs"
    );
    let s = first.json(&path).await;
    assert_eq!(s["summary"]["vehicles"][1]["formation"]["recalled_s"], 50.0, "{s}");
    heir.stop();
    second.stop();
    first.stop();
}
