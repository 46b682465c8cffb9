//! The JSON shape of everything Shoal tells the outside world, pinned: every REST response
//! body, every stream message, every record the store keeps as JSON (and the SQLite schema),
//! every cluster message body and the CLI's JSON output. A shape is each key path (`.key`,
//! `[]` for array elements) with the JSON types seen there; renaming, adding or removing a
//! field, or changing its type, changes a shape, and this test fails naming the key, until the
//! golden file under `tests/data/shapes/` is regenerated (`UPDATE_SHAPES=1`) — a visible,
//! deliberate change in review.
//!
//! The values are real: the real `shoal serve` binary runs formation and open-loop sessions and
//! sweeps, a real WebSocket client reads their streams, and the SQLite file the server wrote is
//! read with rusqlite. Samples of a type are merged, so the sessions are chosen to show every
//! optional field both ways (e.g. a session held `queued` shows `started_at_unix_s: null`).

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use shoal::sim::scenario::{Limits, preset, preset_names};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

mod common;
use common::Served;

// ---------------------------------------------------------------------------------------------
// Shapes
// ---------------------------------------------------------------------------------------------

/// Keys whose string values are part of the shape (message and event tags): renaming a tag
/// breaks clients as surely as renaming a field.
const TAG_KEYS: [&str; 4] = ["type", "kind", "actuator", "op"];

/// The merged shape of some JSON values: per key path, in first-seen order, the JSON types seen
/// there (`integer` is a number written without a fraction or exponent, as Rust's integers are;
/// `number` one written as a float; `absent` a key some objects at that path lack).
#[derive(Default)]
struct Shape {
    order: Vec<String>,
    types: BTreeMap<String, BTreeSet<String>>,
    /// Objects seen at a path; per key path, its object's path and how many of them had it.
    objects: BTreeMap<String, usize>,
    keys: BTreeMap<String, (String, usize)>,
}

impl Shape {
    fn of<'a>(values: impl IntoIterator<Item = &'a Value>) -> Self {
        let mut s = Self::default();
        for v in values {
            s.add("", "", v);
        }
        s
    }

    fn note(&mut self, path: &str, ty: String) {
        if !self.types.contains_key(path) {
            self.order.push(path.to_string());
        }
        self.types.entry(path.to_string()).or_default().insert(ty);
    }

    /// Adds `v`, found at `path` (under key `key` of its object, if in one).
    fn add(&mut self, path: &str, key: &str, v: &Value) {
        let ty = match v {
            Value::Null => "null".to_string(),
            Value::Bool(_) => "bool".to_string(),
            Value::Number(n) if n.is_f64() => "number".to_string(),
            Value::Number(_) => "integer".to_string(),
            Value::String(s) if TAG_KEYS.contains(&key) => format!("{s:?}"),
            Value::String(_) => "string".to_string(),
            Value::Array(_) => "array".to_string(),
            Value::Object(_) => "object".to_string(),
        };
        self.note(path, ty);
        match v {
            Value::Array(items) => {
                for item in items {
                    self.add(&format!("{path}[]"), "", item);
                }
            }
            Value::Object(map) => {
                *self.objects.entry(path.to_string()).or_default() += 1;
                for (k, item) in map {
                    let child = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                    self.keys.entry(child.clone()).or_insert_with(|| (path.to_string(), 0)).1 += 1;
                    self.add(&child, k, item);
                }
            }
            _ => {}
        }
    }

    /// One line per path: `summary.vehicles[].formation.converged_s: number|null`.
    fn render(&self) -> String {
        let mut out = String::new();
        for path in &self.order {
            let mut types: Vec<&str> = self.types[path].iter().map(String::as_str).collect();
            if self.keys.get(path).is_some_and(|(parent, n)| *n < self.objects[parent]) {
                types.push("absent");
            }
            let name = if path.is_empty() { "(root)" } else { path };
            out.push_str(&format!("{name}: {}\n", types.join("|")));
        }
        out
    }
}

/// Golden shapes under `tests/data/shapes/`: each check compares (or, with `UPDATE_SHAPES`,
/// writes) one file; failures are collected so that one run names every change.
struct Golden {
    dir: PathBuf,
    /// The golden files this check owns: names with these prefixes.
    prefixes: &'static [&'static str],
    update: bool,
    checked: BTreeSet<String>,
    failures: Vec<String>,
}

impl Golden {
    fn new(prefixes: &'static [&'static str]) -> Self {
        Self {
            dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/shapes"),
            prefixes,
            update: std::env::var_os("UPDATE_SHAPES").is_some(),
            checked: BTreeSet::new(),
            failures: Vec::new(),
        }
    }

    /// Checks the shape of `samples` (at least one) against `name.shape`.
    fn json(&mut self, name: &str, samples: &[Value]) {
        assert!(!samples.is_empty(), "no sample of {name}");
        self.text(name, &Shape::of(samples).render());
    }

    /// Checks `text` (already a shape: one line per key) against `name.shape`.
    fn text(&mut self, name: &str, text: &str) {
        assert!(self.prefixes.iter().any(|p| name.starts_with(p)), "{name} is not this check's");
        assert!(self.checked.insert(name.to_string()), "{name} checked twice");
        let path = self.dir.join(format!("{name}.shape"));
        if self.update {
            std::fs::create_dir_all(&self.dir).unwrap();
            std::fs::write(&path, text).unwrap();
            return;
        }
        let Ok(want) = std::fs::read_to_string(&path) else {
            self.failures.push(format!("{name}: no golden file {}", path.display()));
            return;
        };
        if want != text {
            self.failures.push(format!("{name} ({}):\n{}", path.display(), diff(&want, text)));
        }
    }

    /// Fails with every difference; also when a golden file of this check's is not checked.
    fn finish(mut self) {
        if !self.update {
            for entry in std::fs::read_dir(&self.dir).unwrap() {
                let file = entry.unwrap().file_name().into_string().unwrap();
                if let Some(name) = file.strip_suffix(".shape") {
                    let ours = self.prefixes.iter().any(|p| name.starts_with(p));
                    if ours && !self.checked.contains(name) {
                        self.failures.push(format!("{file}: golden file of nothing checked"));
                    }
                }
            }
        }
        assert!(
            self.failures.is_empty(),
            "the wire changed shape:\n\n{}\n\nIf the change is deliberate, regenerate the golden \
             files with `UPDATE_SHAPES=1 cargo test --release --test wire_shapes` and review \
             the diff of tests/data/shapes/ (and api/README.md).",
            self.failures.join("\n\n")
        );
    }
}

/// What changed between two renders, key by key.
fn diff(want: &str, got: &str) -> String {
    let parse = |text: &str| -> Vec<(String, String)> {
        text.lines()
            .filter_map(|l| l.split_once(": "))
            .map(|(k, t)| (k.to_string(), t.to_string()))
            .collect()
    };
    let (want, got) = (parse(want), parse(got));
    let w: BTreeMap<_, _> = want.iter().cloned().collect();
    let g: BTreeMap<_, _> = got.iter().cloned().collect();
    let mut out = Vec::new();
    for (k, t) in &want {
        match g.get(k) {
            None => out.push(format!("  key `{k}` ({t}) is gone")),
            Some(u) if u != t => out.push(format!("  key `{k}` was {t}, is now {u}")),
            Some(_) => {}
        }
    }
    for (k, t) in &got {
        if !w.contains_key(k) {
            out.push(format!("  new key `{k}` ({t})"));
        }
    }
    if out.is_empty() {
        out.push("  the same keys in a different order".into());
    }
    out.join("\n")
}

// ---------------------------------------------------------------------------------------------
// The service, driven for samples
// ---------------------------------------------------------------------------------------------

const TOKEN: &str = "root-0123456789abcdef";

struct Api {
    served: Served,
}

impl Api {
    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.served.base)
    }

    async fn call(&self, method: &str, path: &str, body: Option<&Value>) -> (u16, String) {
        let http = &self.served.http;
        let req = match method {
            "GET" => http.get(self.url(path)),
            "POST" => http.post(self.url(path)),
            "DELETE" => http.delete(self.url(path)),
            _ => unreachable!("{method}"),
        };
        let req = req.bearer_auth(TOKEN);
        let req = match body {
            Some(b) => req.json(b),
            None => req,
        };
        let r = req.send().await.unwrap();
        (r.status().as_u16(), r.text().await.unwrap())
    }

    /// `method path` answered `status` with a JSON body: the body.
    async fn json(&self, method: &str, path: &str, body: Option<&Value>, status: u16) -> Value {
        let (got, text) = self.call(method, path, body).await;
        assert_eq!(got, status, "{method} {path}: {text}");
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{method} {path}: {e}: {text}"))
    }

    async fn get(&self, path: &str) -> Value {
        self.json("GET", path, None, 200).await
    }

    async fn submit(&self, doc: &Value, sessions: &mut Vec<Value>) -> String {
        let info = self.json("POST", "/api/v1/sessions", Some(doc), 201).await;
        let id = info["id"].as_str().unwrap().to_string();
        sessions.push(info);
        id
    }

    async fn wait(&self, path: &str, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let v = self.get(path).await;
            if done(&v) {
                return v;
            }
            assert!(Instant::now() < deadline, "timed out waiting on {path}: {v}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    async fn wait_status(&self, id: &str, wanted: &[&str]) -> Value {
        self.wait(&format!("/api/v1/sessions/{id}"), |v| {
            wanted.contains(&v["status"].as_str().unwrap_or(""))
        })
        .await
    }

    async fn stream(
        &self,
        id: &str,
        query: &str,
    ) -> tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>
    {
        let url = format!("{}/api/v1/sessions/{id}/stream{query}", self.served.base)
            .replacen("http://", "ws://", 1);
        let mut req = url.into_client_request().unwrap();
        req.headers_mut().insert("authorization", format!("Bearer {TOKEN}").parse().unwrap());
        tokio_tungstenite::connect_async(req).await.unwrap().0
    }
}

/// Reads a stream's text messages to its `end`.
async fn read_stream<S>(ws: &mut S) -> Vec<Value>
where
    S: StreamExt<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    let mut out = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, ws.next()).await.expect("stream timed out") {
            Some(Ok(Message::Text(t))) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                let end = v["type"] == "end";
                out.push(v);
                if end {
                    return out;
                }
            }
            Some(Ok(Message::Close(_))) | None => return out,
            Some(Ok(_)) => {}
            Some(Err(e)) => panic!("stream error: {e}"),
        }
    }
}

/// Reads one text message.
async fn next_text<S>(ws: &mut S) -> Value
where
    S: StreamExt<Item = Result<Message, tokio_tungstenite::tungstenite::Error>> + Unpin,
{
    loop {
        let msg = tokio::time::timeout(Duration::from_secs(20), ws.next()).await;
        if let Some(Ok(Message::Text(t))) = msg.expect("no message") {
            return serde_json::from_str(t.as_str()).unwrap();
        }
    }
}

/// Stream messages by `type`.
#[derive(Default)]
struct Messages(BTreeMap<String, Vec<Value>>);

impl Messages {
    fn add(&mut self, messages: Vec<Value>) {
        for m in messages {
            let ty = m["type"].as_str().unwrap().to_string();
            self.0.entry(ty).or_default().push(m);
        }
    }
}

fn remus_turn(duration_s: f64, n_vehicles: usize, record_every_s: f64) -> Value {
    let mut s = serde_json::to_value(preset("remus-turn").unwrap()).unwrap();
    s["duration_s"] = json!(duration_s);
    s["record_every_s"] = json!(record_every_s);
    let v = s["vehicles"][0].clone();
    s["vehicles"] = Value::Array(vec![v; n_vehicles]);
    s
}

/// One vehicle behind a wall it cannot pass, declared trapped (Assumption 3).
fn trapped_scenario() -> Value {
    let mut s = preset("paper-no-obstacles").unwrap();
    s.vehicles.truncate(1);
    let st = s.structure.as_mut().unwrap();
    st.leaders_m.truncate(1);
    st.motion.truncate(1);
    s.duration_s = 60.0;
    s.record_every_s = Some(1.0);
    s.obstacles = vec![shoal::sim::world::Obstacle::Box(shoal::sim::world::Cuboid {
        min_m: [150.0, -60.0, -40.0],
        max_m: [155.0, 120.0, 80.0],
    })];
    if let shoal::sim::control::Control::Formation(f) = &mut s.control {
        f.gains.gamma_gamma = 1000.0;
        f.trapped = Some(shoal::sim::control::formation::TrappedRule {
            range_m: 30.0,
            duration_s: 20.0,
            ..Default::default()
        });
    }
    serde_json::to_value(&s).unwrap()
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("shoal-shapes-{tag}-{}", uuid::Uuid::new_v4()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The columns of a CSV body's header, one line each: `name[i]: column`.
fn csv_header(name: &str, text: &str) -> String {
    let header = text.lines().next().unwrap();
    header.split(',').enumerate().map(|(i, c)| format!("{name}[{i}]: {c}\n")).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_message_body_and_record_keeps_its_shape() {
    let dir = temp_dir("serve");
    let tokens = dir.join("tokens");
    std::fs::write(&tokens, format!("root {TOKEN} admin\n")).unwrap();
    // One worker and two session slots: a busy unpaced session keeps sweeps and further
    // sessions `queued` for as long as the test needs to see them so.
    let data = dir.join("data");
    let served = Served::spawn(&[
        "serve",
        "--bind",
        "127.0.0.1:0",
        "--data-dir",
        data.to_str().unwrap(),
        "--workers",
        "1",
        "--max-running",
        "2",
        "--auth-tokens",
        tokens.to_str().unwrap(),
    ]);
    let api = Api { served };
    let mut golden = Golden::new(&["rest.", "stream.", "store."]);
    let mut sessions = Vec::new(); // SessionInfo bodies
    let mut problems = Vec::new();
    let mut scenarios = Vec::new();
    let mut streams = Messages::default();

    // Operations, presets, validation, problems.
    let health = vec![api.get("/healthz").await, api.get("/readyz").await];
    golden.json("rest.health", &health);
    golden.json("rest.preset-list", &[api.get("/api/v1/presets").await]);
    for name in preset_names() {
        scenarios.push(api.get(&format!("/api/v1/presets/{name}")).await);
    }
    let fig1 = scenarios[0].clone();
    let ok = api.json("POST", "/api/v1/scenarios/validate", Some(&fig1), 200).await;
    golden.json("rest.validation-ok", &[ok]);
    let mut bad = fig1.clone();
    bad["dt_s"] = json!(-1);
    problems.push(api.json("POST", "/api/v1/scenarios/validate", Some(&bad), 422).await);
    let nobody = uuid::Uuid::new_v4();
    problems.push(api.json("GET", &format!("/api/v1/sessions/{nobody}"), None, 404).await);
    problems.push(api.json("GET", "/api/v1/sessions?limit=0", None, 400).await);
    let ticket = api.json("POST", "/api/v1/stream-tickets", None, 201).await;
    golden.json("rest.stream-ticket", &[ticket]);

    // A paced session and a busy one fill both slots; the next session and a sweep wait.
    let mut paced_doc = remus_turn(600.0, 1, 1.0);
    paced_doc["realtime_factor"] = json!(1.0);
    let paced = api.submit(&paced_doc, &mut sessions).await;
    let busy = api.submit(&remus_turn(3600.0, 100, 10.0), &mut sessions).await;
    api.wait_status(&paced, &["running"]).await;
    sessions.push(api.wait_status(&busy, &["running"]).await);
    let waiting = api.submit(&remus_turn(5.0, 1, 0.1), &mut sessions).await;
    sessions.push(api.wait_status(&waiting, &["queued"]).await);
    let mut sweeps = Vec::new(); // SweepInfo bodies
    let doc = json!({"base": "remus-turn", "vary": [{"path": "duration_s", "values": [1.0]}]});
    let queued_sweep = api.json("POST", "/api/v1/sweeps", Some(&doc), 201).await;
    let queued_sweep_id = queued_sweep["id"].as_str().unwrap().to_string();
    assert_eq!(queued_sweep["status"], "queued");
    sweeps.push(queued_sweep);
    let path = format!("/api/v1/sweeps/{queued_sweep_id}/cancel");
    sweeps.push(api.json("POST", &path, None, 200).await);
    let path = format!("/api/v1/sessions/{waiting}/cancel");
    sessions.push(api.json("POST", &path, None, 200).await);
    let page = |q: &str| format!("/api/v1/sessions{q}");
    let pages = vec![api.get(&page("?limit=1")).await, api.get(&page("")).await];
    golden.json("rest.session-page", &pages);
    for action in ["pause", "resume", "cancel"] {
        let path = format!("/api/v1/sessions/{busy}/{action}");
        sessions.push(api.json("POST", &path, None, 200).await);
    }

    // The paced session's stream: control messages, their replies, a cancelled end.
    let mut ws = api.stream(&paced, "").await;
    let hello = next_text(&mut ws).await;
    let mut replies = vec![hello];
    for msg in [r#"{"type":"pause"}"#, r#"{"type":"resume"}"#, r#"{"type":"dance"}"#] {
        ws.send(Message::Text(msg.into())).await.unwrap();
        loop {
            let m = next_text(&mut ws).await;
            let reply = m["type"] == "ack" || m["type"] == "error";
            replies.push(m);
            if reply {
                break;
            }
        }
    }
    ws.send(Message::Text(r#"{"type":"cancel"}"#.into())).await.unwrap();
    replies.extend(read_stream(&mut ws).await);
    streams.add(replies);
    sessions.push(api.wait_status(&paced, &["cancelled"]).await);

    // Runs to their end: formation (every event kind), the trapped vehicle, a formation without
    // obstacles (no clearance), open loop.
    let formation = api.submit(&fig1, &mut sessions).await;
    let trapped = api.submit(&trapped_scenario(), &mut sessions).await;
    let mut free = serde_json::to_value(preset("paper-no-obstacles").unwrap()).unwrap();
    free["duration_s"] = json!(5.0);
    let free = api.submit(&free, &mut sessions).await;
    let open_loop = api.submit(&remus_turn(10.0, 2, 0.5), &mut sessions).await;
    for (id, every) in [(&formation, 100), (&trapped, 10), (&free, 10), (&open_loop, 1)] {
        sessions.push(api.wait_status(id, &["completed"]).await);
        let mut ws = api.stream(id, &format!("?every={every}")).await;
        streams.add(read_stream(&mut ws).await);
        scenarios.push(api.get(&format!("/api/v1/sessions/{id}/scenario")).await);
    }
    let kinds: BTreeSet<&str> =
        streams.0["event"].iter().map(|e| e["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds.len(), 8, "every event kind is seen: {kinds:?}");

    // A client that falls behind a live session is told with a `gap`.
    let mut fast = remus_turn(120.0, 1, 0.01);
    fast["realtime_factor"] = json!(40.0);
    let mut gapped = Vec::new();
    for _ in 0..3 {
        let id = api.submit(&fast, &mut sessions).await;
        let mut ws = api.stream(&id, "?max_lag=1").await;
        gapped = read_stream(&mut ws).await;
        if gapped.iter().any(|m| m["type"] == "gap") {
            break;
        }
    }
    assert!(gapped.iter().any(|m| m["type"] == "gap"), "no gap in 3 tries");
    streams.add(gapped);

    // The operator: commands over REST (`202` bodies) and over the stream (`ack`s), applied as
    // `operator` events, listed by `GET .../operator-commands`. Paced at 2× so that it is live.
    let mut commanded = serde_json::to_value(preset("paper-no-obstacles").unwrap()).unwrap();
    commanded["duration_s"] = json!(6.0);
    commanded["realtime_factor"] = json!(2.0);
    let id = api.submit(&commanded, &mut sessions).await;
    let path = format!("/api/v1/sessions/{id}/commands");
    let sphere = json!({"sphere": {"center_m": [80.0, 0.0, 1.0], "radius_m": 2.0}});
    let mut accepted = Vec::new();
    for c in [
        json!({"type": "set_node", "vehicle": 1, "offset_m": [0.0, -10.0, -5.0], "at_s": 2.0}),
        json!({"type": "add_obstacle", "obstacle": sphere, "at_s": 2.5}),
        json!({"type": "append_motion", "speed_mps": 2.0, "yaw_deg": 10.0, "at_s": 3.0}),
    ] {
        accepted.push(api.json("POST", &path, Some(&c), 202).await);
    }
    problems
        .push(api.json("POST", &path, Some(&json!({"type": "recall", "vehicle": 9})), 422).await);
    let mut ws = api.stream(&id, "?every=10").await;
    let mut messages = vec![next_text(&mut ws).await];
    for msg in [
        json!({"type": "recall", "vehicle": 2, "at_s": 4.0}),
        json!({"type": "recall", "vehicle": 7}),
    ] {
        ws.send(Message::Text(msg.to_string().into())).await.unwrap();
    }
    messages.extend(read_stream(&mut ws).await);
    assert_eq!(messages.iter().filter(|m| m["type"] == "ack" || m["type"] == "error").count(), 2);
    streams.add(messages);
    golden.json("rest.operator-accepted", &accepted);
    golden.json(
        "rest.operator-commands",
        &[api.get(&format!("/api/v1/sessions/{id}/operator-commands")).await],
    );
    sessions.push(api.wait_status(&id, &["completed"]).await);

    // Trajectories.
    let mut trajectories = Vec::new();
    let mut csv_headers = String::new();
    for (id, name) in [(&formation, "formation"), (&open_loop, "open_loop")] {
        trajectories.push(api.get(&format!("/api/v1/sessions/{id}/trajectory?format=json")).await);
        let (status, csv) =
            api.call("GET", &format!("/api/v1/sessions/{id}/trajectory?format=csv"), None).await;
        assert_eq!(status, 200);
        csv_headers.push_str(&csv_header(name, &csv));
    }
    golden.json("rest.trajectory-json", &trajectories);
    golden.text("rest.trajectory-csv", &csv_headers);

    // Re-run, delete.
    let path = format!("/api/v1/sessions/{open_loop}/rerun");
    sessions.push(api.json("POST", &path, None, 200).await);
    api.wait_status(&open_loop, &["completed"]).await;
    let (status, _) = api.call("DELETE", &format!("/api/v1/sessions/{trapped}"), None).await;
    assert_eq!(status, 204);

    // A sweep with a grid axis, a random one and an invalid variant; the valid variants run
    // long enough to converge.
    let doc = json!({
        "base": "paper-fig1",
        "vary": [
            {"path": "duration_s", "values": [300.0, -1.0]},
            {"path": "vehicles[*].initial.position_m[0]", "normal": {"mean": 0, "std": 2}, "offset": true}
        ],
        "samples": 2,
        "seed": 5
    });
    let sweep = api.json("POST", "/api/v1/sweeps", Some(&doc), 201).await;
    let sweep_id = sweep["id"].as_str().unwrap().to_string();
    sweeps.push(sweep);
    let base = format!("/api/v1/sweeps/{sweep_id}");
    sweeps.push(api.wait(&base, |v| v["status"] == "completed").await);
    let rows = vec![
        api.get(&format!("{base}/results?format=json&limit=2")).await,
        api.get(&format!("{base}/results?format=json&since=2")).await,
    ];
    golden.json("rest.sweep-rows", &rows);
    let (status, csv) = api.call("GET", &format!("{base}/results?format=csv"), None).await;
    assert_eq!(status, 200);
    golden.text("rest.sweep-results-csv", &csv_header("columns", &csv));
    golden.json("rest.sweep-aggregates", &[api.get(&format!("{base}/aggregate")).await]);
    scenarios.push(api.get(&format!("{base}/variants/0")).await);
    let path = format!("{base}/variants/0/session");
    let variant_session = api.json("POST", &path, None, 201).await;
    let variant_session_id = variant_session["id"].as_str().unwrap().to_string();
    sessions.push(variant_session);
    sessions.push(api.wait_status(&variant_session_id, &["completed"]).await);
    problems.push(api.json("POST", &format!("{base}/cancel"), None, 409).await);
    golden.json("rest.sweep-list", &[api.get("/api/v1/sweeps").await]);
    let (status, _) = api.call("DELETE", &format!("/api/v1/sweeps/{queued_sweep_id}"), None).await;
    assert_eq!(status, 204);

    golden.json("rest.session", &sessions);
    golden.json("rest.sweep", &sweeps);
    golden.json("rest.problem", &problems);
    golden.json("rest.scenario-document", &scenarios);
    for (ty, messages) in &streams.0 {
        let name = match ty.as_str() {
            "error" => continue, // an `ack` of type `error`: checked with the acks
            "ack" => {
                let mut all = messages.clone();
                all.extend(streams.0.get("error").into_iter().flatten().cloned());
                golden.json("stream.ack", &all);
                continue;
            }
            other => format!("stream.{other}"),
        };
        golden.json(&name, messages);
    }
    for ty in ["hello", "frame", "event", "summary", "gap", "end", "ack", "error"] {
        assert!(streams.0.contains_key(ty), "no `{ty}` message seen");
    }
    api.served.stop();

    // What the server stored.
    let db = rusqlite::Connection::open(dir.join("data/shoal.db")).unwrap();
    let column = |sql: &str| -> Vec<Value> {
        let mut stmt = db.prepare(sql).unwrap();
        let texts: Vec<String> =
            stmt.query_map([], |r| r.get(0)).unwrap().map(Result::unwrap).collect();
        texts.iter().map(|t| serde_json::from_str(t).unwrap()).collect()
    };
    let summaries = column("SELECT summary_json FROM sessions WHERE summary_json IS NOT NULL");
    golden.json("store.summary", &summaries);
    golden.json("store.events", &column("SELECT events_json FROM runs"));
    golden.json("store.sweep-row", &column("SELECT row_json FROM sweep_rows"));
    golden.text("store.sqlite-schema", &sqlite_schema(&db));
    drop(db);
    std::fs::remove_dir_all(&dir).unwrap();
    golden.finish();
}

/// Every table's columns (`table.column: TYPE [not null] [primary key]`) and the schema
/// version, as SQLite reports them.
fn sqlite_schema(db: &rusqlite::Connection) -> String {
    let version: i64 = db.query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap();
    let mut out = format!("user_version: {version}\n");
    let mut tables =
        db.prepare("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name").unwrap();
    let tables: Vec<String> =
        tables.query_map([], |r| r.get(0)).unwrap().map(Result::unwrap).collect();
    for table in tables {
        let mut info = db.prepare(&format!("PRAGMA table_info({table})")).unwrap();
        let columns = info
            .query_map([], |r| {
                let (name, ty): (String, String) = (r.get(1)?, r.get(2)?);
                let (not_null, pk): (bool, i64) = (r.get(3)?, r.get(5)?);
                Ok(format!(
                    "{table}.{name}: {ty}{}{}\n",
                    if not_null { " not null" } else { "" },
                    if pk > 0 { " primary key" } else { "" }
                ))
            })
            .unwrap();
        for c in columns {
            out.push_str(&c.unwrap());
        }
    }
    out
}

// ---------------------------------------------------------------------------------------------
// The CLI and the cluster's message bodies
// ---------------------------------------------------------------------------------------------

#[test]
fn the_cli_json_and_the_cluster_messages_keep_their_shape() {
    let mut golden = Golden::new(&["cli.", "cluster."]);
    let dir = temp_dir("cli");
    let shoal = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_shoal")).args(args).output().unwrap();
        assert!(
            out.status.code().is_some_and(|c| c <= 1),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    // `shoal run`: formation, open loop, and a run that fails (exit 1, with its reason).
    let mut runs = Vec::new();
    for (name, duration) in
        [("paper-fig1", 300.0), ("remus-turn", 5.0), ("paper-as-printed", 300.0)]
    {
        let mut s = preset(name).unwrap();
        s.duration_s = duration;
        let file = dir.join(format!("{name}.json"));
        std::fs::write(&file, s.to_json_pretty()).unwrap();
        runs.push(serde_json::from_slice(&shoal(&["run", file.to_str().unwrap()])).unwrap());
    }
    assert!(runs.iter().any(|r: &Value| r["status"] == "failed"), "a failed run is seen");
    golden.json("cli.run", &runs);
    // `shoal sweep`: its stdout and its JSON rows file.
    let doc = json!({
        "base": "paper-fig1",
        "vary": [
            {"path": "duration_s", "values": [300.0, -1.0]},
            {"path": "control.gains.k_R", "uniform": [1.0, 2.0]}
        ],
        "samples": 2,
        "seed": 5
    });
    let file = dir.join("sweep.json");
    std::fs::write(&file, doc.to_string()).unwrap();
    let out = dir.join("rows.json");
    let stdout = shoal(&["sweep", file.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    golden.json("cli.sweep", &[serde_json::from_slice(&stdout).unwrap()]);
    let rows: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    golden.json("cli.sweep-rows-json", &rows);

    // Cluster message bodies, as the worker and the API node build them, from a real run.
    use shoal::cluster::codec::{
        ControlMessage, RunEndMessage, RunStart, SessionWork, VariantWork, encode_batch,
        split_batches,
    };
    use shoal::engine::Entry;
    use shoal::lifecycle::SessionStatus;
    use std::sync::Arc;
    let s = preset("paper-fig1").unwrap();
    let mut world = shoal::sim::world::World::new(&s, &Limits::default()).unwrap();
    let mut entries = vec![Entry::Frame { index: 0, frame: Arc::new(world.frame().clone()) }];
    while !world.is_done() {
        world.step().unwrap();
        if world.is_record_step() {
            let index = entries.len() as u64;
            entries.push(Entry::Frame { index, frame: Arc::new(world.frame().clone()) });
        }
        entries.extend(world.events().iter().cloned().map(|e| Entry::Event(Arc::new(e))));
    }
    let summary = world.summary();
    fn body(message: &impl serde::Serialize) -> Value {
        serde_json::from_slice(&serde_json::to_vec(message).unwrap()).unwrap()
    }
    let id = uuid::Uuid::new_v4();
    golden.json("cluster.session-work", &[body(&SessionWork { id, replay: false })]);
    let work = VariantWork { sweep: id, k: 3, max_steps: 1000, max_vehicles: 4 };
    golden.json("cluster.variant-work", &[body(&work)]);
    let controls = [
        ControlMessage::Cancel { reason: "cancelled by a client".into() },
        ControlMessage::Pause,
        ControlMessage::Resume,
    ];
    let controls: Vec<Value> = controls.iter().map(body).collect();
    golden.json("cluster.control", &controls);
    golden.json("cluster.run-start", &[body(&RunStart { started_unix_s: 1.5 })]);
    let ends = [
        RunEndMessage::new(SessionStatus::Completed, None, Some(&summary)),
        RunEndMessage::new(SessionStatus::Failed, Some("diverged".into()), None),
    ];
    let ends: Vec<Value> = ends.iter().map(body).collect();
    golden.json("cluster.run-end", &ends);
    // A batch: u32 length of the frames blob, the blob, then the events as JSON.
    let batches: Vec<Value> = split_batches(&entries)
        .into_iter()
        .map(|b| {
            let bytes = encode_batch(b);
            let len = u32::from_le_bytes(bytes[..4].try_into().unwrap()) as usize;
            serde_json::from_slice(&bytes[4 + len..]).unwrap()
        })
        .collect();
    golden.json("cluster.batch-events", &batches);
    std::fs::remove_dir_all(&dir).unwrap();
    golden.finish();
}

// ---------------------------------------------------------------------------------------------
// Stored records across builds
// ---------------------------------------------------------------------------------------------

/// `tests/data/shapes/unversioned/` holds what the build before format versions stored for
/// these runs (copied from its `shoal.db`): version 1 is that text with `"v": 1`, and a store
/// holding the old texts still serves the same summaries, events and rows.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn records_an_older_build_stored_still_read_and_version_1_is_their_format() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/shapes/unversioned");
    let old = |file: &str| {
        let text = std::fs::read_to_string(fixtures.join(file)).unwrap();
        text.trim_end().to_string()
    };
    // The runs the older build stored.
    let mut fig1 = serde_json::to_value(preset("paper-fig1").unwrap()).unwrap();
    fig1["duration_s"] = json!(3.0);
    fig1["name"] = json!("old-fig1");
    let mut turn = serde_json::to_value(preset("remus-turn").unwrap()).unwrap();
    turn["duration_s"] = json!(2.0);
    turn["name"] = json!("old-turn");
    let sweep = json!({
        "base": "remus-turn",
        "vary": [
            {"path": "duration_s", "values": [3.0, -1.0]},
            {"path": "vehicles[0].initial.position_m[1]", "uniform": [0, 5]}
        ],
        "samples": 2,
        "seed": 3
    });

    let dir = temp_dir("old");
    let served = Served::start(&dir.join("data"), &[]);
    let api = Api { served };
    let mut sessions = Vec::new();
    let fig1_id = api.submit(&fig1, &mut sessions).await;
    let turn_id = api.submit(&turn, &mut sessions).await;
    let info = api.json("POST", "/api/v1/sweeps", Some(&sweep), 201).await;
    let sweep_id = info["id"].as_str().unwrap().to_string();
    let sweep_path = format!("/api/v1/sweeps/{sweep_id}");
    api.wait(&sweep_path, |v| v["status"] == "completed").await;
    for id in [&fig1_id, &turn_id] {
        api.wait_status(id, &["completed"]).await;
    }
    let csv_path = format!("{sweep_path}/results?format=csv");
    let (_, csv_before) = api.call("GET", &csv_path, None).await;
    api.served.stop();

    // This build writes the old text with its version in front.
    let db = rusqlite::Connection::open(dir.join("data/shoal.db")).unwrap();
    let text = |sql: &str, id: &str| -> String { db.query_row(sql, [id], |r| r.get(0)).unwrap() };
    let summary_sql = "SELECT summary_json FROM sessions WHERE id = ?1";
    let events_sql = "SELECT events_json FROM runs WHERE session_id = ?1";
    let with_v = |old: &str| format!("{{\"v\":1,{}", &old[1..]);
    let fixture_summary = old("summary-formation.json");
    assert_eq!(text(summary_sql, &fig1_id), with_v(&fixture_summary));
    assert_eq!(text(summary_sql, &turn_id), with_v(&old("summary-open-loop.json")));
    assert_eq!(
        text(events_sql, &fig1_id),
        format!("{{\"v\":1,\"events\":{}}}", old("events.json"))
    );
    let row_sql = "SELECT row_json FROM sweep_rows WHERE sweep_id = ?1 AND variant = ?2";
    let row = |k: i64| -> String {
        db.query_row(row_sql, rusqlite::params![sweep_id, k], |r| r.get(0)).unwrap()
    };
    assert_eq!(row(0), with_v(&old("row-completed.json")));
    assert_eq!(row(2), with_v(&old("row-invalid.json")));

    // The store as the older build left it: the same answers after a restart.
    let set_summary = "UPDATE sessions SET summary_json = ?2 WHERE id = ?1";
    db.execute(set_summary, [&fig1_id, &fixture_summary]).unwrap();
    db.execute(set_summary, [&turn_id, &old("summary-open-loop.json")]).unwrap();
    let set_events = "UPDATE runs SET events_json = ?2 WHERE session_id = ?1";
    db.execute(set_events, [&fig1_id, &old("events.json")]).unwrap();
    let set_row = "UPDATE sweep_rows SET row_json = ?3 WHERE sweep_id = ?1 AND variant = ?2";
    db.execute(set_row, rusqlite::params![sweep_id, 0, old("row-completed.json")]).unwrap();
    db.execute(set_row, rusqlite::params![sweep_id, 2, old("row-invalid.json")]).unwrap();
    drop(db);
    let served = Served::start(&dir.join("data"), &[]);
    let api = Api { served };
    let parsed = |t: &str| -> Value { serde_json::from_str(t).unwrap() };
    let info = api.get(&format!("/api/v1/sessions/{fig1_id}")).await;
    assert_eq!(info["summary"], parsed(&fixture_summary));
    let info = api.get(&format!("/api/v1/sessions/{turn_id}")).await;
    assert_eq!(info["summary"], parsed(&old("summary-open-loop.json")));
    let mut ws = api.stream(&fig1_id, "").await;
    let events: Vec<Value> = read_stream(&mut ws)
        .await
        .into_iter()
        .filter(|m| m["type"] == "event")
        .map(|mut m| {
            m.as_object_mut().unwrap().remove("type");
            m
        })
        .collect();
    assert_eq!(Value::Array(events), parsed(&old("events.json")));
    let (_, csv_after) = api.call("GET", &csv_path, None).await;
    assert_eq!(csv_after, csv_before, "the rows read back are the rows written");
    api.served.stop();
    std::fs::remove_dir_all(&dir).unwrap();
}
