//! Hostile and careless clients against the real `shoal serve` binary: the network edge of
//! issue 15 (bounded memory per stream client, idle and slow connections, cross-site and
//! rebinding writes, stream tickets, the token file's `#`, request logs and request ids).
//!
//! Each test is one finding. `SHOAL_TEST_BINARY=/path/to/shoal` runs them against another
//! build (one from before the fix, to see them fail there); flags that build does not know
//! are left out.

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use shoal::sim::scenario::preset;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;

/// Tests that load the machine (a flood, a thousand sockets) take this, so that they do not
/// disturb each other's measurements.
static HEAVY: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const TOKENS: &str = "ana ana-0123456789abcdef#part-of-it   # a comment\n";
const ANA: &str = "ana-0123456789abcdef#part-of-it";

fn binary() -> String {
    std::env::var("SHOAL_TEST_BINARY").unwrap_or_else(|_| env!("CARGO_BIN_EXE_shoal").into())
}

/// Whether the binary under test knows `serve`'s `flag`.
fn knows(flag: &str) -> bool {
    let help = Command::new(binary()).args(["serve", "--help"]).output().expect("shoal --help");
    String::from_utf8_lossy(&help.stdout).contains(flag)
}

/// `[flag, value]` if the binary knows the flag, else nothing.
fn flag(flag: &str, value: &str) -> Vec<String> {
    if knows(flag) { vec![flag.to_string(), value.to_string()] } else { Vec::new() }
}

/// A `shoal serve --ephemeral` child on a free loopback port, at `RUST_LOG=info`, its stderr
/// kept line by line.
struct Shoal {
    child: Child,
    addr: SocketAddr,
    logs: Arc<Mutex<Vec<String>>>,
    http: reqwest::Client,
}

impl Shoal {
    fn start(args: &[String], env: &[(&str, &str)]) -> Self {
        Self::spawn(args, env, None)
    }

    /// Started with both descriptor limits (soft and hard) set to `nofile`.
    fn start_with_nofile(args: &[String], nofile: u64) -> Self {
        Self::spawn(args, &[], Some(nofile))
    }

    fn spawn(args: &[String], env: &[(&str, &str)], nofile: Option<u64>) -> Self {
        let mut all: Vec<String> =
            ["serve", "--bind", "127.0.0.1:0", "--workers", "2", "--ephemeral"]
                .map(String::from)
                .to_vec();
        all.extend_from_slice(args);
        let mut command = match nofile {
            Some(n) => {
                let mut c = Command::new("sh");
                c.arg("-c").arg(format!("ulimit -n {n} && exec \"$0\" \"$@\"")).arg(binary());
                c
            }
            None => Command::new(binary()),
        };
        command.args(&all).env("RUST_LOG", "info").env_remove("SHOAL_AUTH_TOKENS");
        for (k, v) in env {
            command.env(k, v);
        }
        let mut child = command.stderr(Stdio::piped()).spawn().expect("start shoal");
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let logs = Arc::new(Mutex::new(Vec::new()));
        let addr = loop {
            let line = lines.next().expect("shoal exited before listening").unwrap();
            let listening = line.strip_prefix("shoal: listening on http://").map(str::to_string);
            logs.lock().unwrap().push(line);
            if let Some(addr) = listening {
                break addr.parse().unwrap();
            }
        };
        let kept = logs.clone();
        std::thread::spawn(move || {
            for line in lines.map_while(Result::ok) {
                kept.lock().unwrap().push(line);
            }
        });
        Self { child, addr, logs, http: reqwest::Client::new() }
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }

    fn logs(&self) -> Vec<String> {
        self.logs.lock().unwrap().clone()
    }

    /// The server's resident memory [KiB] (`VmRSS`).
    fn rss_kib(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).unwrap();
        let line = status.lines().find(|l| l.starts_with("VmRSS:")).expect("VmRSS");
        line.split_whitespace().nth(1).unwrap().parse().unwrap()
    }

    /// The `shoal serve` process (not the `sh` that started it: it `exec`s).
    fn pid(&self) -> u32 {
        self.child.id()
    }

    /// A gauge or counter of `/metrics`.
    async fn metric(&self, name: &str) -> f64 {
        let text = self.http.get(self.url("/metrics")).send().await.unwrap().text().await.unwrap();
        text.lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in /metrics"))
    }

    /// Submits `scenario` (as JSON, the way curl -H json, Python `requests` and the dashboard
    /// do) and returns its id.
    async fn submit(&self, scenario: &Value) -> String {
        let r = self.http.post(self.url("/api/v1/sessions")).json(scenario).send().await.unwrap();
        assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
        r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()
    }

    async fn wait_ended(&self, id: &str) {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let s: Value = self
                .http
                .get(self.url(&format!("/api/v1/sessions/{id}")))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if s["status"] == "completed" {
                return;
            }
            assert!(Instant::now() < deadline, "session {id} did not complete: {s}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

impl Drop for Shoal {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One raw HTTP/1.1 exchange (`Connection: close`): status, head, body.
fn raw(addr: SocketAddr, request: &str) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, head.to_ascii_lowercase(), body.to_string())
}

/// A GET with these extra header lines.
fn get(addr: SocketAddr, path: &str, host: &str, extra: &str) -> (u16, String, String) {
    raw(addr, &format!("GET {path} HTTP/1.1\r\nHost: {host}\r\n{extra}Connection: close\r\n\r\n"))
}

/// A POST of `body` with this content type and extra header lines.
fn post(addr: SocketAddr, path: &str, host: &str, ctype: &str, extra: &str, body: &str) -> u16 {
    let request = format!(
        "POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: {ctype}\r\n{extra}\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    raw(addr, &request).0
}

/// A WebSocket upgrade request with this `Host` and `Origin`: the answer's status.
fn upgrade_status(addr: SocketAddr, path: &str, host: &str, origin: &str) -> u16 {
    let request = format!(
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nOrigin: {origin}\r\nConnection: Upgrade\r\n\
         Upgrade: websocket\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
    );
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.write_all(request.as_bytes()).unwrap();
    let mut head = [0u8; 64];
    let n = s.read(&mut head).unwrap_or(0);
    let text = String::from_utf8_lossy(&head[..n]).into_owned();
    text.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
}

fn assert_problem(status: u16, head: &str, body: &str, want: u16) -> Value {
    assert_eq!(status, want, "{head}\n{body}");
    assert!(head.contains("content-type: application/problem+json"), "{head}");
    let problem: Value = serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"));
    assert_eq!(problem["status"], want, "{problem}");
    problem
}

/// A small open-loop scenario: `n` vehicles for `duration_s`, recorded every `record_s`.
fn turn(n: usize, duration_s: f64, record_s: f64, paced: bool) -> Value {
    let mut s = serde_json::to_value(preset("remus-turn").unwrap()).unwrap();
    s["duration_s"] = json!(duration_s);
    s["record_every_s"] = json!(record_s);
    let v = s["vehicles"][0].clone();
    s["vehicles"] = Value::Array(vec![v; n]);
    if paced {
        s["realtime_factor"] = json!(1.0);
    }
    s
}

/// A WebSocket client over a socket with a 4 KiB receive buffer, so that what it does not read
/// backs up to the server quickly.
async fn small_window_stream(
    addr: SocketAddr,
    id: &str,
) -> tokio_tungstenite::WebSocketStream<tokio::net::TcpStream> {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(4096).unwrap();
    let tcp = socket.connect(addr).await.unwrap();
    let url = format!("ws://{addr}/api/v1/sessions/{id}/stream");
    let (ws, _) = tokio_tungstenite::client_async(url, tcp).await.expect("websocket");
    ws
}

fn lift_own_fd_limit(at_least: u64) {
    use rustix::process::{Resource, Rlimit, getrlimit, setrlimit};
    let now = getrlimit(Resource::Nofile);
    let hard = now.maximum.map_or(at_least, |h| h.max(at_least));
    let _ = setrlimit(Resource::Nofile, Rlimit { current: Some(hard), maximum: Some(hard) });
    let now = getrlimit(Resource::Nofile);
    assert!(
        now.current.is_none_or(|c| c >= at_least),
        "this test needs {at_least} descriptors; the limit is {now:?}"
    );
}

// ---------------------------------------------------------------------------------------------
// 1. Stream clients that send but never read
// ---------------------------------------------------------------------------------------------

/// Ten clients with a 4 KiB receive window send 1-byte text frames as fast as they can to the
/// stream of a finished run (tens of MB to replay) and never read, for 30 s: the server must
/// grow by at most 64 MiB (it used to queue every reply in memory: GiBs).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn send_only_stream_clients_do_not_grow_the_server() {
    let _heavy = HEAVY.lock().await;
    // The write timeout is set past the test, so that it is backpressure that holds them.
    let s = Shoal::start(&flag("--stream-write-timeout-s", "600"), &[]);
    let id = s.submit(&turn(16, 300.0, 0.1, false)).await;
    s.wait_ended(&id).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before_kib = s.rss_kib();
    let flood = Duration::from_secs(30);
    let sent = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut clients = Vec::new();
    for _ in 0..10 {
        let (addr, id, sent) = (s.addr, id.clone(), sent.clone());
        clients.push(tokio::spawn(async move {
            let ws = small_window_stream(addr, &id).await;
            let (mut sink, unread) = ws.split();
            let _ = tokio::time::timeout(flood, async {
                loop {
                    for _ in 0..64 {
                        if sink.feed(Message::text("x")).await.is_err() {
                            return;
                        }
                    }
                    if sink.flush().await.is_err() {
                        return;
                    }
                    sent.fetch_add(64, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .await;
            (sink, unread) // kept open until the test ends
        }));
    }
    let started = Instant::now();
    let mut peak_growth_kib = 0u64;
    let mut sent_at_half = None;
    while started.elapsed() < flood {
        tokio::time::sleep(Duration::from_millis(250)).await;
        if sent_at_half.is_none() && started.elapsed() >= flood / 2 {
            sent_at_half = Some(sent.load(std::sync::atomic::Ordering::Relaxed));
        }
        peak_growth_kib = peak_growth_kib.max(s.rss_kib().saturating_sub(before_kib));
        // Stop early when the bound is broken: no need to let an old build eat the machine.
        assert!(
            peak_growth_kib <= 64 << 10,
            "RSS grew by {} MiB after {:.1} s ({} messages sent)",
            peak_growth_kib >> 10,
            started.elapsed().as_secs_f64(),
            sent.load(std::sync::atomic::Ordering::Relaxed)
        );
    }
    let mut held = Vec::new();
    for c in clients {
        held.push(c.await.unwrap());
    }
    // The clients are still connected, their streams held by backpressure, not closed: once
    // the socket buffers are full the server reads nothing more from them.
    assert_eq!(s.metric("shoal_ws_clients").await, 10.0);
    let (half, total) = (sent_at_half.unwrap(), sent.load(std::sync::atomic::Ordering::Relaxed));
    eprintln!(
        "RSS {} MiB before, peak growth {:.1} MiB; {half} messages sent in the first half, \
         {total} in all",
        before_kib >> 10,
        peak_growth_kib as f64 / 1024.0,
    );
    assert!(total - half <= half / 100, "still reading: {half} sent by half-time, {total} in all");
}

/// A stream client whose socket takes nothing is closed after the write timeout, and the
/// server says so in its log.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_client_that_reads_nothing_is_closed_after_the_write_timeout() {
    let s = Shoal::start(&flag("--stream-write-timeout-s", "2"), &[]);
    let id = s.submit(&turn(16, 300.0, 0.1, false)).await;
    s.wait_ended(&id).await;
    let ws = small_window_stream(s.addr, &id).await;
    let started = Instant::now();
    // The stream is counted once its handler runs, just after the upgrade.
    while s.metric("shoal_ws_clients").await == 0.0 {
        assert!(started.elapsed() < Duration::from_secs(5), "the stream never started");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    loop {
        let n = s.metric("shoal_ws_clients").await;
        if n == 0.0 {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(15),
            "a client that reads nothing is still streamed to after {:?}",
            started.elapsed()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(started.elapsed() >= Duration::from_millis(1500), "closed before the timeout");
    assert!(s.logs().iter().any(|l| l.contains("the client read nothing")), "{:#?}", s.logs());
    drop(ws);
}

// ---------------------------------------------------------------------------------------------
// 2. Idle and slow connections
// ---------------------------------------------------------------------------------------------

/// Under `ulimit -n 1024`, 1 100 TCP connections that send nothing do not keep `/healthz`
/// from answering: new connections shed the longest-idle ones.
#[test]
fn idle_connections_do_not_keep_healthz_from_answering() {
    let _heavy = HEAVY.blocking_lock();
    lift_own_fd_limit(4096);
    // A long header timeout, so that it is the connection cap that serves the probes.
    let s = Shoal::start_with_nofile(&flag("--header-timeout-s", "60"), 1024);
    let mut idle = Vec::new();
    for _ in 0..1100 {
        if let Ok(c) = TcpStream::connect_timeout(&s.addr, Duration::from_secs(2)) {
            idle.push(c);
        }
    }
    assert_eq!(idle.len(), 1100, "the kernel took every connection");
    std::thread::sleep(Duration::from_millis(200));
    let probe = || -> Duration {
        let started = Instant::now();
        let request = "GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
        let answered = (|| -> std::io::Result<bool> {
            let mut c = TcpStream::connect_timeout(&s.addr, Duration::from_secs(3))?;
            c.set_read_timeout(Some(Duration::from_secs(3)))?;
            c.write_all(request.as_bytes())?;
            let mut head = [0u8; 16];
            let n = c.read(&mut head)?;
            Ok(head[..n].starts_with(b"HTTP/1.1 200"))
        })();
        match answered {
            Ok(true) => started.elapsed(),
            _ => Duration::from_secs(3), // no answer in 3 s counts as 3 s
        }
    };
    let mut latencies: Vec<Duration> = (0..9)
        .map(|_| {
            let l = probe();
            std::thread::sleep(Duration::from_millis(50));
            l
        })
        .collect();
    latencies.sort();
    let median = latencies[latencies.len() / 2];
    eprintln!("healthz with 1 100 idle connections: {latencies:?}");
    assert!(median <= Duration::from_millis(100), "median {median:?} of {latencies:?}");
    // Each probe: the issue's 100 ms, with room for a loaded 2-core machine.
    assert!(latencies.iter().all(|l| *l <= Duration::from_secs(1)), "{latencies:?}");
    let logs = s.logs();
    assert!(!logs.iter().any(|l| l.contains("Too many open files")), "{logs:#?}");
    drop(idle);
}

/// A client that sends `GET / HTTP/1.1` and then one header byte a second is cut at the
/// documented header timeout (10 s by default).
#[test]
fn a_slow_header_client_is_cut_at_the_header_timeout() {
    let s = Shoal::start(&[], &[]);
    let mut c = TcpStream::connect(s.addr).unwrap();
    let started = Instant::now();
    c.write_all(b"GET / HTTP/1.1\r\n").unwrap();
    let mut reader = c.try_clone().unwrap();
    let closed = std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        // Returns when the server closes (0 bytes or an error), or after 25 s.
        reader.set_read_timeout(Some(Duration::from_secs(25))).unwrap();
        let r = reader.read(&mut buf);
        (started.elapsed(), r.map_err(|e| e.kind()))
    });
    while !closed.is_finished() && started.elapsed() < Duration::from_secs(25) {
        std::thread::sleep(Duration::from_secs(1));
        if c.write_all(b"X").is_err() {
            break;
        }
    }
    let (cut_after, read) = closed.join().unwrap();
    assert!(
        !matches!(read, Err(std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut)),
        "still connected after {cut_after:?}"
    );
    assert!(
        cut_after >= Duration::from_secs(9) && cut_after <= Duration::from_millis(12_500),
        "cut after {cut_after:?}, the header timeout is 10 s"
    );
}

// ---------------------------------------------------------------------------------------------
// 7. Cross-site writes and DNS rebinding
// ---------------------------------------------------------------------------------------------

/// A web page's `text/plain` (or form) POST, with or without its foreign `Origin`, creates
/// nothing; nor can it cancel or delete.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cross_site_text_plain_post_is_refused() {
    let s = Shoal::start(&[], &[]);
    let host = s.addr.to_string();
    let scenario = turn(1, 30.0, 1.0, true).to_string();
    let evil = "Origin: http://evil.example\r\n";
    let path = "/api/v1/sessions";
    assert_eq!(post(s.addr, path, &host, "text/plain", evil, &scenario), 403);
    assert_eq!(post(s.addr, path, &host, "text/plain", "", &scenario), 415);
    assert_eq!(post(s.addr, path, &host, "application/x-www-form-urlencoded", "", &scenario), 415);
    assert_eq!(post(s.addr, path, &host, "application/json", evil, &scenario), 403);
    let id = s.submit(&turn(1, 30.0, 1.0, true)).await;
    let cancel = format!("/api/v1/sessions/{id}/cancel");
    assert_eq!(post(s.addr, &cancel, &host, "text/plain", evil, ""), 403);
    let delete = format!(
        "DELETE /api/v1/sessions/{id} HTTP/1.1\r\nHost: {host}\r\n{evil}Connection: close\r\n\r\n"
    );
    assert_problem_status(raw(s.addr, &delete), 403);
    let list: Value =
        s.http.get(s.url("/api/v1/sessions")).send().await.unwrap().json().await.unwrap();
    assert_eq!(list["total"], 1, "only the JSON submission exists: {list}");
    // Neither cancelled nor deleted (queued still, on a loaded machine, or running).
    let status = list["sessions"][0]["status"].as_str().unwrap_or_default();
    assert!(["queued", "running"].contains(&status), "{list}");
}

fn assert_problem_status((status, head, body): (u16, String, String), want: u16) -> Value {
    assert_problem(status, &head, &body, want)
}

/// A DNS-rebinding page (`Host: evil.example:PORT`, same-origin to itself) reaches neither
/// the REST API nor the stream of a loopback server; `--allowed-host` names a host to serve.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dns_rebinding_page_cannot_reach_a_loopback_server() {
    let s = Shoal::start(&[], &[]);
    let id = s.submit(&turn(1, 30.0, 1.0, false)).await;
    let evil_host = format!("evil.example:{}", s.addr.port());
    let evil_origin = format!("Origin: http://{evil_host}\r\n");
    let problem =
        assert_problem_status(get(s.addr, "/api/v1/sessions", &evil_host, &evil_origin), 421);
    assert_eq!(problem["type"], "urn:shoal:problem:misdirected-request");
    let scenario = turn(1, 30.0, 1.0, false).to_string();
    let path = "/api/v1/sessions";
    assert_eq!(post(s.addr, path, &evil_host, "application/json", &evil_origin, &scenario), 421);
    let stream = format!("/api/v1/sessions/{id}/stream");
    let origin = format!("http://{evil_host}");
    assert_eq!(upgrade_status(s.addr, &stream, &evil_host, &origin), 421);
    // The loopback names are served, the probes by any name.
    let own = format!("http://localhost:{}", s.addr.port());
    let localhost = format!("localhost:{}", s.addr.port());
    assert_eq!(upgrade_status(s.addr, &stream, &localhost, &own), 101);
    assert_eq!(get(s.addr, "/healthz", &evil_host, "").0, 200);
    drop(s);

    let named = Shoal::start(&flag("--allowed-host", "evil.example"), &[]);
    assert_eq!(get(named.addr, "/api/v1/sessions", &evil_host, "").0, 200);
}

/// What must keep working: curl and Python `requests` (JSON, no `Origin`), the dashboard
/// (same origin: JSON posts, a body-less cancel, its WebSocket).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn curl_python_clients_and_the_dashboard_still_work() {
    let s = Shoal::start(&[], &[]);
    let host = s.addr.to_string();
    let own = format!("Origin: http://{host}\r\n");
    let scenario = turn(1, 30.0, 1.0, true).to_string();
    let path = "/api/v1/sessions";
    // Python `requests.post(url, json=...)`: reqwest's `.json` sends the same.
    let id = s.submit(&turn(1, 30.0, 1.0, true)).await;
    assert_eq!(post(s.addr, path, &host, "application/json", &own, &scenario), 201);
    let ctype = "application/json; charset=utf-8";
    assert_eq!(post(s.addr, "/api/v1/scenarios/validate", &host, ctype, &own, &scenario), 200);
    let cancel = format!(
        "POST /api/v1/sessions/{id}/cancel HTTP/1.1\r\nHost: {host}\r\n{own}\
         Content-Length: 0\r\nConnection: close\r\n\r\n"
    );
    assert_eq!(raw(s.addr, &cancel).0, 200);
    let localhost = format!("localhost:{}", s.addr.port());
    let own_local = format!("Origin: http://{localhost}\r\n");
    assert_eq!(post(s.addr, path, &localhost, "application/json", &own_local, &scenario), 201);
    let stream = format!("/api/v1/sessions/{id}/stream");
    assert_eq!(upgrade_status(s.addr, &stream, &host, &format!("http://{host}")), 101);
    // curl itself, as the README shows it, where it is installed.
    if let Ok(out) = Command::new("curl")
        .args(["-s", "-o", "/dev/null", "-w", "%{http_code}", "-X", "POST"])
        .args(["-H", "content-type: application/json", "-d", &scenario, &s.url(path)])
        .output()
    {
        assert_eq!(String::from_utf8_lossy(&out.stdout), "201");
    }
}

// ---------------------------------------------------------------------------------------------
// 9, 10. Stream tickets and the token file
// ---------------------------------------------------------------------------------------------

/// A stream ticket is taken only by the stream route: another path ending in `/stream`, or a
/// request that is not a WebSocket upgrade, neither accepts nor spends it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_ticket_is_spent_only_by_the_stream_route() {
    let s = Shoal::start(&[], &[("SHOAL_AUTH_TOKENS_TEXT", TOKENS)]);
    let r = s
        .http
        .post(s.url("/api/v1/sessions"))
        .bearer_auth(ANA)
        .json(&turn(1, 30.0, 1.0, false))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let id = r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string();
    let r = s.http.post(s.url("/api/v1/stream-tickets")).bearer_auth(ANA).send().await.unwrap();
    let ticket = r.json::<Value>().await.unwrap()["ticket"].as_str().unwrap().to_string();
    let host = s.addr.to_string();
    let presets = format!("/api/v1/presets/stream?ticket={ticket}");
    assert_problem_status(get(s.addr, &presets, &host, ""), 401);
    let stream = format!("/api/v1/sessions/{id}/stream?ticket={ticket}");
    assert_eq!(get(s.addr, &stream, &host, "").0, 400, "not an upgrade");
    assert_eq!(upgrade_status(s.addr, &stream, &host, &format!("http://{host}")), 101);
    assert_eq!(upgrade_status(s.addr, &stream, &host, &format!("http://{host}")), 401, "spent");
}

/// `#` inside a token is part of it; only a field that begins with `#` starts a comment.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hash_inside_a_token_is_part_of_it() {
    let s = Shoal::start(&[], &[("SHOAL_AUTH_TOKENS_TEXT", TOKENS)]);
    let list =
        |token: &'static str| s.http.get(s.url("/api/v1/sessions")).bearer_auth(token).send();
    assert_eq!(list(ANA).await.unwrap().status(), 200);
    assert_eq!(list("ana-0123456789abcdef").await.unwrap().status(), 401, "the part before #");
}

// ---------------------------------------------------------------------------------------------
// 11. Logs, errors below the router, request ids
// ---------------------------------------------------------------------------------------------

/// At `RUST_LOG=info` each request is one log line with method, path, status, latency and
/// request id; stderr that is not a terminal gets no colour codes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_request_is_one_plain_info_line() {
    let s = Shoal::start(&[], &[]);
    let r = s
        .http
        .get(s.url("/api/v1/presets"))
        .header("x-request-id", "probe-7f3a")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.headers()["x-request-id"], "probe-7f3a");
    let deadline = Instant::now() + Duration::from_secs(5);
    let line = loop {
        let mine: Vec<String> = s.logs().into_iter().filter(|l| l.contains("probe-7f3a")).collect();
        if !mine.is_empty() {
            assert_eq!(mine.len(), 1, "{mine:#?}");
            break mine[0].clone();
        }
        assert!(Instant::now() < deadline, "no log line for the request: {:#?}", s.logs());
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    for part in ["INFO", "GET", "/api/v1/presets", "status=200", "latency="] {
        assert!(line.contains(part), "`{part}` missing from {line}");
    }
    assert!(!s.logs().iter().any(|l| l.contains('\x1b')), "colour codes in a pipe");
}

/// A request target over 8 KiB is `414`, headers over 32 KiB (or over 100 lines) are `431`,
/// both as problem+json with the request id; what the HTTP layer refuses before any route
/// (a malformed request line or header, a head over 64 KiB) is problem+json too.
#[test]
fn oversized_uri_and_headers_get_problem_json() {
    let s = Shoal::start(&[], &[]);
    let host = s.addr.to_string();
    let long_path = format!("/api/v1/presets/{}", "a".repeat(10_000));
    let problem = assert_problem_status(get(s.addr, &long_path, &host, ""), 414);
    assert!(problem["request_id"].is_string(), "{problem}");
    let big = format!("X-Big: {}\r\n", "b".repeat(40_000));
    assert_problem_status(get(s.addr, "/healthz", &host, &big), 431);
    let many: String = (0..150).map(|i| format!("X-H{i}: v\r\n")).collect();
    assert_problem_status(get(s.addr, "/healthz", &host, &many), 431);
    // Below the router: hyper itself refuses these; they leave as problem+json all the same.
    let problem = assert_problem_status(raw(s.addr, "GARBAGE\r\n\r\n"), 400);
    assert_eq!(problem["type"], "urn:shoal:problem:bad-request");
    let bad_header = format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\nNo colon here\r\n\r\n");
    assert_problem_status(raw(s.addr, &bad_header), 400);
    let huge = format!("X-Huge: {}\r\n", "h".repeat(70_000));
    let problem = assert_problem_status(get(s.addr, "/healthz", &host, &huge), 431);
    assert_eq!(problem["type"], "urn:shoal:problem:headers-too-large");
}

/// A client `x-request-id` that is long or not plain (`<script>`) is replaced by a fresh
/// UUID: never echoed into the headers, the problem body or the log.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hostile_request_id_is_replaced_not_echoed() {
    let s = Shoal::start(&[], &[]);
    let long = "r".repeat(4000);
    for hostile in [long.as_str(), "<script>alert(1)</script>"] {
        let r = s
            .http
            .get(s.url("/api/v1/no-such-route"))
            .header("x-request-id", hostile)
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 404);
        let echoed = r.headers()["x-request-id"].to_str().unwrap().to_string();
        assert!(uuid::Uuid::parse_str(&echoed).is_ok(), "`{echoed}` is not a fresh UUID");
        let problem: Value = r.json().await.unwrap();
        assert_eq!(problem["request_id"], echoed.as_str());
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let logs = s.logs();
    assert!(!logs.iter().any(|l| l.contains("<script>") || l.contains(&long)), "{logs:#?}");
}
