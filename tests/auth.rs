//! Team access end to end: bearer tokens over every route of the OpenAPI document, sessions
//! private to their owner, per-user limits, stream tickets, CORS and the WebSocket `Origin`
//! check, the separate metrics listener. A real server on 127.0.0.1:0, real clients.

use serde_json::{Value, json};
use shoal::engine::EngineConfig;
use shoal::server::auth::Tokens;
use shoal::server::{Server, ServerConfig};
use shoal::sim::scenario::preset;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const ANA: &str = "ana-0123456789abcdef";
const BEN: &str = "ben-0123456789abcdef";
const ROOT: &str = "root-0123456789abcdef";
const CAPPED: &str = "cap-0123456789abcdef";

const TOKENS: &str = "\
# test users
ana   ana-0123456789abcdef
ben   ben-0123456789abcdef
root  root-0123456789abcdef  admin
cap   cap-0123456789abcdef   max_active=1 max_vehicles=2 max_steps=100000
sw    sw-0123456789abcdef    max_steps=5000 max_sweep_variants=10
";
const SWEEPER: &str = "sw-0123456789abcdef";

/// A small open-loop scenario; `paced` runs it at real time (it stays running for a while).
fn turn(n_vehicles: usize, paced: bool) -> Value {
    let mut s = serde_json::to_value(preset("remus-turn").unwrap()).unwrap();
    s["duration_s"] = json!(30.0);
    s["record_every_s"] = json!(1.0);
    let v = s["vehicles"][0].clone();
    s["vehicles"] = Value::Array(vec![v; n_vehicles]);
    if paced {
        s["realtime_factor"] = json!(1.0);
    }
    s
}

struct TestServer {
    addr: SocketAddr,
    metrics_addr: Option<SocketAddr>,
    http: reqwest::Client,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    done: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

impl TestServer {
    async fn start(configure: impl FnOnce(&mut ServerConfig)) -> Self {
        let mut config = ServerConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            engine: EngineConfig { workers: 2, ..EngineConfig::default() },
            shutdown_grace: Duration::from_secs(2),
            ..ServerConfig::default()
        };
        configure(&mut config);
        let server = Server::bind(config).await.unwrap();
        let addr = server.local_addr().unwrap();
        let metrics_addr = server.metrics_addr();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let done = tokio::spawn(server.run(async move {
            let _ = stopped.await;
        }));
        Self {
            addr,
            metrics_addr,
            http: reqwest::Client::new(),
            stop: Some(stop),
            done: Some(done),
        }
    }

    async fn with_auth() -> Self {
        Self::start(|c| c.auth_tokens = Some(Arc::new(Tokens::parse(TOKENS).unwrap()))).await
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    async fn call(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<&Value>,
    ) -> reqwest::Response {
        let method = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
        let mut r = self.http.request(method, self.url(path));
        if let Some(t) = token {
            r = r.bearer_auth(t);
        }
        if let Some(b) = body {
            r = r.json(b);
        }
        r.send().await.unwrap()
    }

    async fn submit(&self, token: &str, scenario: &Value) -> String {
        let r = self.call("post", "/api/v1/sessions", Some(token), Some(scenario)).await;
        assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
        r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
    }

    /// Opens the stream of `id` with these extra headers; the HTTP status of a refusal.
    async fn connect(&self, id: &str, query: &str, headers: &[(&str, &str)]) -> Result<(), u16> {
        let url = format!("ws://{}/api/v1/sessions/{id}/stream{query}", self.addr);
        let mut request = url.into_client_request().unwrap();
        for (k, v) in headers {
            request.headers_mut().insert(
                reqwest::header::HeaderName::from_bytes(k.as_bytes()).unwrap(),
                v.parse().unwrap(),
            );
        }
        match tokio_tungstenite::connect_async(request).await {
            Ok((mut ws, _)) => {
                let _ = ws.close(None).await;
                Ok(())
            }
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) => Err(r.status().as_u16()),
            Err(e) => panic!("websocket: {e}"),
        }
    }

    async fn stop(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(done) = self.done.take() {
            tokio::time::timeout(Duration::from_secs(10), done).await.unwrap().unwrap().unwrap();
        }
    }
}

async fn assert_problem(r: reqwest::Response, status: u16, kind: &str) -> Value {
    let what = format!("{} {}", r.url(), r.status());
    assert_eq!(r.status(), status, "{what}");
    assert_eq!(r.headers()["content-type"], "application/problem+json", "{what}");
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["type"], format!("urn:shoal:problem:{kind}"), "{what}: {body}");
    assert_eq!(body["status"], status, "{what}");
    body
}

#[tokio::test]
async fn every_route_of_the_openapi_document_is_refused_without_a_token() {
    let s = TestServer::with_auth().await;
    let id = s.submit(ANA, &turn(1, true)).await;
    let spec: Value =
        serde_json::from_str(&std::fs::read_to_string("api/openapi.json").unwrap()).unwrap();
    assert!(spec["components"]["securitySchemes"]["bearer"].is_object());
    let mut walked = 0;
    for (path, item) in spec["paths"].as_object().unwrap() {
        let concrete = path.replace("{id}", &id).replace("{name}", "remus-turn");
        for method in item.as_object().unwrap().keys() {
            let public = path == "/healthz" || path == "/readyz";
            for token in [None, Some("not-a-valid-token-at-all"), Some("")] {
                let r = s.call(method, &concrete, token, Some(&turn(1, false))).await;
                if public {
                    assert_eq!(r.status(), 200, "{method} {path} is public");
                    continue;
                }
                let www = r.headers().get("www-authenticate").cloned();
                assert_problem(r, 401, "unauthorized").await;
                assert_eq!(www.unwrap(), "Bearer realm=\"shoal\"", "{method} {path}");
            }
            walked += 1;
        }
    }
    assert!(walked >= 15, "walked only {walked} operations");
    // The document itself and the stream's WebSocket handshake, too.
    assert_problem(s.call("get", "/api/v1/openapi.json", None, None).await, 401, "unauthorized")
        .await;
    assert_eq!(s.connect(&id, "", &[]).await, Err(401));
    assert_eq!(s.connect(&id, "?ticket=made-up", &[]).await, Err(401));
    // The dashboard's page stays public (it asks for a token itself).
    assert_eq!(s.call("get", "/", None, None).await.status(), 200);
    // With a token the same routes answer.
    assert_eq!(s.call("get", "/api/v1/sessions", Some(ANA), None).await.status(), 200);
    assert_eq!(s.call("get", "/api/v1/openapi.json", Some(BEN), None).await.status(), 200);
    assert_eq!(s.call("get", "/metrics", Some(BEN), None).await.status(), 200);
    let bearer = format!("Bearer {ANA}");
    assert_eq!(s.connect(&id, "", &[("authorization", &bearer)]).await, Ok(()));
    s.stop().await;
}

#[tokio::test]
async fn a_user_cannot_read_stream_or_control_another_users_session() {
    let s = TestServer::with_auth().await;
    let a = s.submit(ANA, &turn(1, true)).await;
    let a_done = s.submit(ANA, &turn(1, false)).await;
    let b = s.submit(BEN, &turn(1, true)).await;
    // Wait for the unpaced one to end (so that rerun would apply to it).
    for _ in 0..500 {
        let v: Value = s
            .call("get", &format!("/api/v1/sessions/{a_done}"), Some(ANA), None)
            .await
            .json()
            .await
            .unwrap();
        if v["status"] == "completed" {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    for id in [&a, &a_done] {
        for (method, suffix) in [
            ("get", ""),
            ("get", "/scenario"),
            ("get", "/trajectory"),
            ("get", "/stream"),
            ("post", "/pause"),
            ("post", "/resume"),
            ("post", "/cancel"),
            ("post", "/rerun"),
            ("post", "/commands"),
            ("get", "/operator-commands"),
            ("delete", ""),
        ] {
            let r =
                s.call(method, &format!("/api/v1/sessions/{id}{suffix}"), Some(BEN), None).await;
            let body = assert_problem(r, 404, "not-found").await;
            assert_eq!(body["detail"], format!("no session `{id}`"), "as for an unknown id");
        }
        let bearer = format!("Bearer {BEN}");
        assert_eq!(s.connect(id, "", &[("authorization", &bearer)]).await, Err(404));
        // A ticket carries its user: Ben's ticket does not open Ana's stream.
        let t: Value =
            s.call("post", "/api/v1/stream-tickets", Some(BEN), None).await.json().await.unwrap();
        let q = format!("?ticket={}", t["ticket"].as_str().unwrap());
        assert_eq!(s.connect(id, &q, &[]).await, Err(404));
    }
    // Nothing of Ana's changed: still there, the paced one still running.
    let v: Value = s
        .call("get", &format!("/api/v1/sessions/{a}"), Some(ANA), None)
        .await
        .json()
        .await
        .unwrap();
    assert!(v["status"] == "running" || v["status"] == "queued", "{v}");
    assert_eq!(v["paused"], false);
    // Lists are filtered by owner; the admin sees all.
    let ids = |v: Value| -> Vec<String> {
        v["sessions"].as_array().unwrap().iter().map(|s| s["id"].as_str().unwrap().into()).collect()
    };
    let sr = &s;
    let list = |t: &'static str| async move {
        sr.call("get", "/api/v1/sessions", Some(t), None).await.json::<Value>().await.unwrap()
    };
    let ben = list(BEN).await;
    assert_eq!(ben["total"], 1);
    assert_eq!(ids(ben), vec![b.clone()]);
    let mut ana = ids(list(ANA).await);
    ana.sort();
    let mut want = vec![a.clone(), a_done.clone()];
    want.sort();
    assert_eq!(ana, want);
    assert_eq!(list(ROOT).await["total"], 3);
    // The owner and the admin control the session.
    let bearer = format!("Bearer {ANA}");
    assert_eq!(s.connect(&a, "", &[("authorization", &bearer)]).await, Ok(()));
    let r = s.call("post", &format!("/api/v1/sessions/{a}/pause"), Some(ANA), None).await;
    assert_eq!(r.status(), 200);
    let r = s.call("post", &format!("/api/v1/sessions/{a}/cancel"), Some(ROOT), None).await;
    assert_eq!(r.status(), 200);
    let r = s.call("get", &format!("/api/v1/sessions/{b}"), Some(ROOT), None).await;
    assert_eq!(r.status(), 200);
    let r = s.call("delete", &format!("/api/v1/sessions/{a}"), Some(ANA), None).await;
    assert_eq!(r.status(), 204);
    s.stop().await;
}

#[tokio::test]
async fn stream_tickets_are_single_use_and_need_a_token() {
    let s = TestServer::with_auth().await;
    let id = s.submit(ANA, &turn(1, false)).await;
    let r = s.call("post", "/api/v1/stream-tickets", Some(ANA), None).await;
    assert_eq!(r.status(), 201);
    let t: Value = r.json().await.unwrap();
    assert_eq!(t["expires_in_s"], 30);
    let q = format!("?ticket={}", t["ticket"].as_str().unwrap());
    assert_eq!(s.connect(&id, &q, &[]).await, Ok(()));
    assert_eq!(s.connect(&id, &q, &[]).await, Err(401), "a ticket opens one stream");
    // A ticket is for the stream only, not for REST.
    let t: Value =
        s.call("post", "/api/v1/stream-tickets", Some(ANA), None).await.json().await.unwrap();
    let r = s
        .call(
            "get",
            &format!("/api/v1/sessions/{id}?ticket={}", t["ticket"].as_str().unwrap()),
            None,
            None,
        )
        .await;
    assert_problem(r, 401, "unauthorized").await;
    s.stop().await;
    // Without auth, there are no tickets (and streams need none).
    let open = TestServer::start(|_| {}).await;
    let r = open.call("post", "/api/v1/stream-tickets", None, None).await;
    assert_problem(r, 404, "not-found").await;
    open.stop().await;
}

#[tokio::test]
async fn per_user_limits_give_429_problem_json() {
    let s = TestServer::with_auth().await;
    // Vehicles and steps per scenario.
    let r = s.call("post", "/api/v1/sessions", Some(CAPPED), Some(&turn(3, false))).await;
    let body = assert_problem(r, 429, "quota-exceeded").await;
    assert!(body["detail"].as_str().unwrap().contains("at most 2"), "{body}");
    let mut long = turn(1, false);
    long["duration_s"] = json!(100_000.0);
    let r = s.call("post", "/api/v1/sessions", Some(CAPPED), Some(&long)).await;
    let body = assert_problem(r, 429, "quota-exceeded").await;
    assert!(body["detail"].as_str().unwrap().contains("steps"), "{body}");
    // Sessions at once: the second live one is refused, with Retry-After.
    let first = s.submit(CAPPED, &turn(2, true)).await;
    let r = s.call("post", "/api/v1/sessions", Some(CAPPED), Some(&turn(1, true))).await;
    assert_eq!(r.headers()["retry-after"], "5");
    let body = assert_problem(r, 429, "too-many-requests").await;
    assert!(body["detail"].as_str().unwrap().contains("queued or running"), "{body}");
    // Other users are not affected.
    s.submit(ANA, &turn(3, true)).await;
    // Once the first ends, the user may submit again.
    let r = s.call("post", &format!("/api/v1/sessions/{first}/cancel"), Some(CAPPED), None).await;
    assert_eq!(r.status(), 200);
    s.submit(CAPPED, &turn(1, false)).await;
    s.stop().await;
}

#[tokio::test]
async fn cors_is_off_by_default_and_allows_only_listed_origins() {
    let preflight = |s: &TestServer, origin: &str| {
        s.http
            .request(reqwest::Method::OPTIONS, s.url("/api/v1/sessions"))
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .header("access-control-request-headers", "authorization, content-type")
            .send()
    };
    let off = TestServer::start(|_| {}).await;
    let r = preflight(&off, "https://ops.example.org").await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    let r = off.http.get(off.url("/healthz")).header("origin", "https://ops.example.org");
    let r = r.send().await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    // WebSockets: no Origin (not a browser) and the server's own pass, others are refused.
    let id = {
        let r = off.call("post", "/api/v1/sessions", None, Some(&turn(1, false))).await;
        r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
    };
    let own = format!("http://{}", off.addr);
    assert_eq!(off.connect(&id, "", &[]).await, Ok(()));
    assert_eq!(off.connect(&id, "", &[("origin", &own)]).await, Ok(()));
    assert_eq!(off.connect(&id, "", &[("origin", "https://evil.example")]).await, Err(403));
    off.stop().await;

    let on = TestServer::start(|c| c.cors_origins = vec!["https://ops.example.org".into()]).await;
    let r = preflight(&on, "https://ops.example.org").await.unwrap();
    assert_eq!(r.headers()["access-control-allow-origin"], "https://ops.example.org");
    let methods = r.headers()["access-control-allow-methods"].to_str().unwrap().to_string();
    assert!(methods.contains("POST"), "{methods}");
    let r = preflight(&on, "https://evil.example").await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    let r = on.call("post", "/api/v1/sessions", None, Some(&turn(1, false))).await;
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    assert_eq!(on.connect(&id, "", &[("origin", "https://ops.example.org")]).await, Ok(()));
    assert_eq!(on.connect(&id, "", &[("origin", "https://evil.example")]).await, Err(403));
    on.stop().await;
}

#[tokio::test]
async fn metrics_can_move_to_their_own_listener() {
    let s = TestServer::start(|c| {
        c.auth_tokens = Some(Arc::new(Tokens::parse(TOKENS).unwrap()));
        c.metrics_bind = Some("127.0.0.1:0".parse().unwrap());
    })
    .await;
    let maddr = s.metrics_addr.expect("a metrics listener");
    let r = s.http.get(format!("http://{maddr}/metrics")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    assert!(r.text().await.unwrap().contains("shoal_"));
    // Gone from the main listener (with a token too), which serves the rest as before.
    let r = s.call("get", "/metrics", Some(ROOT), None).await;
    assert_problem(r, 404, "not-found").await;
    assert_eq!(s.call("get", "/api/v1/sessions", Some(ROOT), None).await.status(), 200);
    let r = s.http.get(format!("http://{maddr}/api/v1/sessions")).send().await.unwrap();
    assert_eq!(r.status(), 404);
    s.stop().await;
}

#[tokio::test]
async fn a_users_queued_sessions_are_capped() {
    let s = TestServer::start(|c| {
        c.engine.max_running = 1;
        c.auth_tokens = Some(Arc::new(
            Tokens::parse("q q-0123456789abcdef max_queued=1\nana ana-0123456789abcdef").unwrap(),
        ));
    })
    .await;
    let q = "q-0123456789abcdef";
    let first = s.submit(q, &turn(1, true)).await;
    // The first must hold the one running slot before the second queues: until a worker takes
    // it, it is queued itself and the second would be the user's second queued session.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let r = s.call("get", &format!("/api/v1/sessions/{first}"), Some(q), None).await;
        let info: Value = r.json().await.unwrap();
        if info["status"] == "running" {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "never started: {info}");
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    s.submit(q, &turn(1, true)).await; // waits
    let r = s.call("post", "/api/v1/sessions", Some(q), Some(&turn(1, true))).await;
    assert_eq!(r.headers()["retry-after"], "5");
    let body = assert_problem(r, 429, "too-many-requests").await;
    assert!(body["detail"].as_str().unwrap().contains("1 sessions queued"), "{body}");
    // Another user may still queue.
    s.submit(ANA, &turn(1, true)).await;
    s.stop().await;
}

#[tokio::test]
async fn a_users_sweeps_are_held_to_their_caps_and_hidden_from_others() {
    let s = TestServer::with_auth().await;
    // Steps: the 100 s variant (10 000 steps) is beyond the user's 5000 and gets an invalid
    // row; the 10 s one runs.
    let doc = json!({"base": "remus-turn", "vary": [{"path": "duration_s", "values": [10, 100]}]});
    let r = s.call("post", "/api/v1/sweeps", Some(SWEEPER), Some(&doc)).await;
    assert_eq!(r.status(), 201);
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    let info = loop {
        let r = s.call("get", &format!("/api/v1/sweeps/{id}"), Some(SWEEPER), None).await;
        let info: Value = r.json().await.unwrap();
        if info["status"] == "completed" || std::time::Instant::now() > deadline {
            break info;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    };
    assert_eq!(
        (info["completed"].as_u64(), info["invalid"].as_u64()),
        (Some(1), Some(1)),
        "{info}"
    );
    let r = s
        .call("get", &format!("/api/v1/sweeps/{id}/results?format=json"), Some(SWEEPER), None)
        .await;
    let rows: Value = r.json().await.unwrap();
    let invalid = rows["rows"].as_array().unwrap().iter().find(|r| r["variant"] == 1).unwrap();
    assert_eq!(invalid["status"], "invalid");
    assert!(invalid["reason"].as_str().unwrap().contains("5000"), "{invalid}");
    // Variants of live sweeps: 20 alone is beyond the user's 10.
    let big = json!({"base": "remus-turn", "vary": [{"path": "duration_s", "values": [1]},
        {"path": "vehicles[0].initial.position_m[0]", "uniform": [0, 1]}], "samples": 20});
    let r = s.call("post", "/api/v1/sweeps", Some(SWEEPER), Some(&big)).await;
    let body = assert_problem(r, 429, "quota-exceeded").await;
    assert!(body["detail"].as_str().unwrap().contains("at most 10"), "{body}");
    // Another user sees none of it.
    for path in [format!("/api/v1/sweeps/{id}"), format!("/api/v1/sweeps/{id}/results")] {
        let r = s.call("get", &path, Some(BEN), None).await;
        assert_problem(r, 404, "not-found").await;
    }
    let r = s.call("get", "/api/v1/sweeps", Some(BEN), None).await;
    assert_eq!(r.json::<Value>().await.unwrap()["sweeps"], json!([]));
    let r =
        s.call("post", &format!("/api/v1/sweeps/{id}/variants/0/session"), Some(BEN), None).await;
    assert_problem(r, 404, "not-found").await;
    s.stop().await;
}
