//! The HTTP and WebSocket service over the engine (axum + tower-http). `app(state)` builds the
//! router (tests drive it directly); `serve` binds and runs it until a shutdown signal.
//!
//! Connections are accepted by `listener::serve` (header-read timeout, a connection cap below
//! the descriptor limit). Layers, outermost first: a client request id that is not plain is
//! dropped (`head`), request id (set, then echoed in `x-request-id`), tracing (one INFO line per
//! request), CORS (only with `cors_origins`), metrics, problem details (every error leaves as
//! `application/problem+json`), request-head limits (`head`), the `Host`/`Origin`/JSON-body
//! policy (`origin`), panic catching; on the REST routes only (not the stream), a request
//! timeout; and with auth on, on every route but health, readiness and the dashboard's files,
//! the bearer check (`auth::require`; the stream's `auth::require_stream` also takes tickets).

mod admission;
pub mod auth;
mod control;
mod error;
mod extract;
mod head;
pub mod listener;
mod metrics;
mod openapi;
mod operator;
mod ops;
pub mod origin;
mod scenarios;
mod sessions;
pub mod static_files;
mod sweeps;
mod trajectory;
mod ws;

pub use error::{ApiError, PROBLEM_JSON};
pub use metrics::ServerMetrics;
pub use openapi::{ApiDoc, openapi_json};

use crate::engine::{Engine, EngineConfig};
use axum::Json;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{HeaderName, HeaderValue, Method, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultOnFailure, DefaultOnResponse, TraceLayer};

/// Service settings (from `shoal serve`'s flags).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Address to listen on. Default `127.0.0.1:8080`.
    pub bind: SocketAddr,
    /// The engine's settings.
    pub engine: EngineConfig,
    /// Largest request body [bytes]. Default 1 MiB.
    pub body_limit_bytes: usize,
    /// Time limit of a REST request (not of a stream). Default 30 s.
    pub request_timeout: Duration,
    /// Frames a stream client may fall behind before frames are skipped. Default 1000.
    pub default_max_lag: u64,
    /// How long shutdown waits for streams to close. Default 5 s.
    pub shutdown_grace: Duration,
    /// Directory of the SQLite store (`shoal.db`); `None`: sessions live in memory only.
    pub data_dir: Option<std::path::PathBuf>,
    /// Bearer tokens (`--auth-tokens`); `None`: no authentication, every caller sees all.
    pub auth_tokens: Option<Arc<auth::Tokens>>,
    /// Origins allowed cross-origin requests (CORS) and WebSockets; empty: CORS off, and a
    /// WebSocket whose `Origin` is not the server's own is refused.
    pub cors_origins: Vec<String>,
    /// Serve `/metrics` on this address instead of the main one.
    pub metrics_bind: Option<SocketAddr>,
    /// Extra `Host` names served (`--allowed-host`); on a loopback bind only `localhost`,
    /// `127.0.0.1` and `[::1]` are served without them (see `origin`).
    pub allowed_hosts: Vec<String>,
    /// A request head must arrive in full within this time of the connection opening or of
    /// the previous response (also the keep-alive idle time). Default 10 s.
    pub header_timeout: Duration,
    /// A stream client whose socket takes no message for this long is closed. Default 30 s.
    pub stream_write_timeout: Duration,
    /// Open client connections at most; `None`: from `RLIMIT_NOFILE` less a reserve.
    pub max_connections: Option<usize>,
    /// What this process does (`all`: everything, the default).
    pub role: Role,
    /// The broker and the shared store of a cluster; `None`: embedded (in-process queue,
    /// SQLite). Required for the `api` and `worker` roles.
    pub cluster: Option<crate::cluster::ClusterConfig>,
}

/// What a `shoal serve` process does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Role {
    /// The API and the workers in one process: embedded without a cluster, both roles of
    /// one with it.
    #[default]
    All,
    /// REST, WebSocket and dashboard; work goes to the broker.
    Api,
    /// Runs work from the broker; serves only `/healthz`, `/readyz` and `/metrics`.
    Worker,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            engine: EngineConfig::default(),
            body_limit_bytes: 1 << 20,
            request_timeout: Duration::from_secs(30),
            default_max_lag: 1000,
            shutdown_grace: Duration::from_secs(5),
            data_dir: None,
            auth_tokens: None,
            cors_origins: Vec::new(),
            metrics_bind: None,
            allowed_hosts: Vec::new(),
            header_timeout: Duration::from_secs(10),
            stream_write_timeout: Duration::from_secs(30),
            max_connections: None,
            role: Role::All,
            cluster: None,
        }
    }
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    /// The engine.
    pub engine: Engine,
    /// Settings.
    pub config: Arc<ServerConfig>,
    /// HTTP and stream counters.
    pub metrics: Arc<ServerMetrics>,
    /// Becomes `true` when the server begins to shut down; streams close on it.
    pub shutdown: Arc<watch::Sender<bool>>,
    /// Tokens and stream tickets; `None` with auth off.
    pub auth: Option<Arc<auth::Auth>>,
    /// The `Host` names served.
    pub hosts: Arc<origin::HostPolicy>,
    /// Cluster mode (an API node): how controllers reach the workers running their sessions.
    pub controller_relay: Option<crate::cluster::ControllerRelay>,
}

impl AppState {
    /// State over a running engine.
    pub fn new(engine: Engine, config: ServerConfig) -> Self {
        let auth = config.auth_tokens.clone().map(|t| Arc::new(auth::Auth::new(t)));
        let hosts = Arc::new(origin::HostPolicy::new(config.bind, &config.allowed_hosts));
        Self {
            engine,
            auth,
            hosts,
            config: Arc::new(config),
            metrics: Arc::new(ServerMetrics::default()),
            controller_relay: None,
            shutdown: Arc::new(watch::Sender::new(false)),
        }
    }

    /// Whether shutdown has begun.
    pub fn is_shutting_down(&self) -> bool {
        *self.shutdown.borrow()
    }
}

/// Runs `f` off the async threads: CPU work, and every engine call that can write or read
/// the store (submit, rerun, cancel, delete, loading a run, the sweeps' writes), so that no
/// store call runs on the async runtime.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError::Internal(format!("blocking task failed: {e}")))
}

/// `201 Created` with `Location: location` and `body` as JSON (a new session or sweep).
fn created(location: &str, body: impl serde::Serialize) -> Result<Response, ApiError> {
    let location = HeaderValue::from_str(location)
        .map_err(|e| ApiError::Internal(format!("location header: {e}")))?;
    Ok((StatusCode::CREATED, [(header::LOCATION, location)], Json(body)).into_response())
}

/// The whole router. With auth on, every route but `/healthz`, `/readyz` and the dashboard's
/// files passes `auth::require`.
pub fn app(state: AppState) -> Router {
    let x_request_id = HeaderName::from_static("x-request-id");
    let require = axum::middleware::from_fn_with_state(state.clone(), auth::require);
    let require_stream = axum::middleware::from_fn_with_state(state.clone(), auth::require_stream);
    let timeout =
        TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, state.config.request_timeout);
    let mut rest = Router::new()
        .route("/api/v1/sessions", post(sessions::create_session).get(sessions::list_sessions))
        .route("/api/v1/sessions/{id}", get(sessions::get_session).delete(sessions::delete_session))
        .route("/api/v1/sessions/{id}/scenario", get(sessions::get_session_scenario))
        .route("/api/v1/sessions/{id}/cancel", post(sessions::cancel_session))
        .route("/api/v1/sessions/{id}/rerun", post(sessions::rerun_session))
        .route("/api/v1/sessions/{id}/pause", post(sessions::pause_session))
        .route("/api/v1/sessions/{id}/resume", post(sessions::resume_session))
        .route("/api/v1/sessions/{id}/trajectory", get(trajectory::get_trajectory))
        .route(
            "/api/v1/sessions/{id}/commands",
            get(control::get_commands).post(operator::post_command),
        )
        .route("/api/v1/sessions/{id}/operator-commands", get(operator::get_operator_commands))
        .route("/api/v1/sweeps", post(sweeps::create_sweep).get(sweeps::list_sweeps))
        .route("/api/v1/sweeps/{id}", get(sweeps::get_sweep).delete(sweeps::delete_sweep))
        .route("/api/v1/sweeps/{id}/results", get(sweeps::get_results))
        .route("/api/v1/sweeps/{id}/aggregate", get(sweeps::get_aggregate))
        .route("/api/v1/sweeps/{id}/cancel", post(sweeps::cancel_sweep))
        .route("/api/v1/sweeps/{id}/variants/{k}", get(sweeps::get_variant))
        .route("/api/v1/sweeps/{id}/variants/{k}/session", post(sweeps::create_variant_session))
        .route("/api/v1/stream-tickets", post(auth::create_stream_ticket))
        .route("/api/v1/presets", get(scenarios::list_presets))
        .route("/api/v1/presets/{name}", get(scenarios::get_preset))
        .route("/api/v1/scenarios/validate", post(scenarios::validate_scenario))
        .route("/api/v1/openapi.json", get(openapi_handler));
    if state.config.metrics_bind.is_none() {
        rest = rest.route("/metrics", get(ops::metrics));
    }
    let rest = rest.route_layer(require.clone()).layer(timeout);
    let ops = Router::new()
        .route("/healthz", get(ops::healthz))
        .route("/readyz", get(ops::readyz))
        .layer(timeout);
    let streams = Router::new()
        .route("/api/v1/sessions/{id}/stream", get(ws::stream))
        .route("/api/v1/sessions/{id}/control", get(control::control))
        .route_layer(require_stream);
    let dashboard = Router::new()
        .route("/", get(static_files::index))
        .route("/web/{*path}", get(static_files::file))
        .route("/static/{*path}", get(static_files::file));
    let router = rest
        .merge(ops)
        .merge(streams)
        .merge(dashboard)
        .fallback(ops::not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(state.config.body_limit_bytes))
        .layer(CatchPanicLayer::new())
        .layer(axum::middleware::from_fn_with_state(state.clone(), origin::guard))
        .layer(axum::middleware::from_fn(head::limit))
        .layer(axum::middleware::from_fn(error::problem_details))
        .layer(axum::middleware::from_fn_with_state(state.clone(), metrics::track));
    let router = match cors_layer(&state.config.cors_origins) {
        Some(cors) => router.layer(cors),
        None => router,
    };
    router
        // Spans name the method and path only: never headers, never the query (a stream
        // ticket travels in it). Each response is one INFO line with status and latency.
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|r: &axum::extract::Request| {
                    let id =
                        r.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("");
                    let path = head::for_log(r.uri().path());
                    tracing::info_span!("request", method = %r.method(), path, request_id = %id)
                })
                .on_response(
                    DefaultOnResponse::new()
                        .level(tracing::Level::INFO)
                        .latency_unit(tower_http::LatencyUnit::Micros),
                )
                .on_failure(DefaultOnFailure::new().level(tracing::Level::WARN)),
        )
        .layer(PropagateRequestIdLayer::new(x_request_id.clone()))
        .layer(SetRequestIdLayer::new(x_request_id, MakeRequestUuid))
        .layer(tower::util::MapRequestLayer::new(head::drop_unplain_request_id))
        .with_state(state)
}

/// CORS for the allowed origins; `None` (no CORS headers at all) when there are none.
fn cors_layer(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let origins: Vec<HeaderValue> =
        origins.iter().filter_map(|o| HeaderValue::from_str(o).ok()).collect();
    Some(
        CorsLayer::new()
            .allow_origin(AllowOrigin::list(origins))
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
            .expose_headers([
                header::LOCATION,
                header::RETRY_AFTER,
                HeaderName::from_static("x-request-id"),
            ])
            .max_age(Duration::from_secs(600)),
    )
}

/// The router of the separate metrics listener (`--metrics-bind`): `/metrics` only, no token;
/// its `Host` is checked as the main listener's (a loopback bind serves loopback names only).
pub fn metrics_app(state: AppState) -> Router {
    let bind = state.config.metrics_bind.unwrap_or(state.config.bind);
    let hosts = origin::HostPolicy::new(bind, &state.config.allowed_hosts);
    let state = AppState { hosts: Arc::new(hosts), ..state };
    Router::new()
        .route("/metrics", get(ops::metrics))
        .layer(axum::middleware::from_fn_with_state(state.clone(), origin::guard))
        .layer(axum::middleware::from_fn(error::problem_details))
        .with_state(state)
}

async fn openapi_handler() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], openapi_json())
}

async fn method_not_allowed() -> impl IntoResponse {
    StatusCode::METHOD_NOT_ALLOWED
}

/// A server bound to its address, not yet running.
pub struct Server {
    listener: TcpListener,
    metrics_listener: Option<TcpListener>,
    connections: Arc<listener::Connections>,
    state: AppState,
}

impl Server {
    /// Starts the engine and binds `config.bind` (port 0 picks a free port).
    pub async fn bind(config: ServerConfig) -> std::io::Result<Self> {
        let listener = TcpListener::bind(config.bind).await?;
        let metrics_listener = match config.metrics_bind {
            Some(addr) => Some(TcpListener::bind(addr).await?),
            None => None,
        };
        let mut controller_relay = None;
        let engine = match (&config.cluster, &config.data_dir) {
            (Some(cluster), _) => {
                let (cluster, engine_config) = (cluster.clone(), config.engine.clone());
                let conn = crate::cluster::Connection::open(&cluster)
                    .await
                    .map_err(|e| std::io::Error::other(format!("nats: {e}")))?;
                controller_relay = Some(crate::cluster::ControllerRelay::new(conn.client.clone()));
                let runtime = tokio::runtime::Handle::current();
                tokio::task::spawn_blocking(move || -> Result<Engine, crate::store::StoreError> {
                    let store = Arc::new(crate::store::PgStore::connect(&cluster.database_url)?);
                    tracing::info!("cluster API node: work goes to the broker");
                    Engine::open_on(engine_config, store.clone(), |registry| {
                        Arc::new(crate::cluster::Broker::new(
                            conn,
                            store,
                            runtime,
                            registry.clone(),
                        ))
                    })
                })
                .await
                .map_err(std::io::Error::other)?
                .map_err(std::io::Error::other)?
            }
            (None, None) => Engine::start(config.engine.clone()),
            (None, Some(dir)) => {
                let (dir, engine_config) = (dir.clone(), config.engine.clone());
                tokio::task::spawn_blocking(move || -> Result<Engine, crate::store::StoreError> {
                    let store = crate::store::SqliteStore::open_dir(&dir)?;
                    tracing::info!(path = %store.path().display(), "session store");
                    Engine::open(engine_config, Arc::new(store))
                })
                .await
                .map_err(std::io::Error::other)?
                .map_err(std::io::Error::other)?
            }
        };
        let connections = connections_of(&config);
        let state = AppState { controller_relay, ..AppState::new(engine, config) };
        Ok(Self { listener, metrics_listener, connections, state })
    }

    /// The bound address.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// The bound address of the metrics listener, if `metrics_bind` was set.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.metrics_listener.as_ref().and_then(|l| l.local_addr().ok())
    }

    /// The shared state (engine, metrics).
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// Serves until `signal` completes, then shuts down gracefully: stop admitting and cancel
    /// the live sessions (their streams send `summary` and `end`/`cancelled`, then close
    /// normally), give streams the grace period to finish, close the rest with 1001 (going
    /// away), wait for in-flight requests (at most the grace period), stop the workers.
    pub async fn run(
        self,
        signal: impl Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let Self { listener, metrics_listener, connections, state } = self;
        let app = app(state.clone());
        let metrics_server = metrics_listener.map(|l| {
            let router = metrics_app(state.clone());
            let connections = connections.clone();
            tokio::spawn(async move {
                let forever = std::future::pending::<()>();
                if let Err(e) = listener::serve(l, router, connections, forever).await {
                    tracing::error!("metrics listener failed: {e}");
                }
            })
        });
        let (done_tx, done_rx) = tokio::sync::oneshot::channel::<()>();
        let st = state.clone();
        let grace = state.config.shutdown_grace;
        let graceful = async move {
            signal.await;
            tracing::info!("shutting down");
            let engine = st.engine.clone();
            let _ = tokio::task::spawn_blocking(move || engine.begin_shutdown()).await;
            let deadline = tokio::time::Instant::now() + grace;
            while st.metrics.ws_clients.load(Ordering::Relaxed) > 0
                && tokio::time::Instant::now() < deadline
            {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            st.shutdown.send_replace(true);
            let _ = done_tx.send(());
        };
        let server = listener::serve(listener, app, connections, graceful);
        let hard_stop = async move {
            let _ = done_rx.await;
            tokio::time::sleep(grace).await;
        };
        tokio::select! {
            r = server => r?,
            () = hard_stop => tracing::warn!("connections still open after {grace:?}; stopping anyway"),
        }
        let deadline = tokio::time::Instant::now() + Duration::from_secs(1);
        while state.metrics.ws_clients.load(Ordering::Relaxed) > 0
            && tokio::time::Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        if let Some(m) = metrics_server {
            m.abort();
        }
        let engine = state.engine.clone();
        let _ = tokio::task::spawn_blocking(move || engine.shutdown()).await;
        Ok(())
    }
}

/// The connection registry of a server's listeners: the cap from `max_connections`, else from
/// the descriptor limit (raised to the hard limit first).
fn connections_of(config: &ServerConfig) -> Arc<listener::Connections> {
    let max_connections = config.max_connections.unwrap_or_else(|| {
        let fd_limit = listener::raise_fd_limit();
        let cap = listener::connection_cap(fd_limit);
        tracing::info!(
            fd_limit = fd_limit.map_or("unlimited".to_string(), |l| l.to_string()),
            max_connections = cap,
            "connections capped below the descriptor limit"
        );
        cap
    });
    listener::Connections::new(listener::ConnectionLimits {
        header_timeout: config.header_timeout,
        max_connections,
    })
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}

/// `shoal serve`: builds the async runtime, serves until SIGINT/SIGTERM.
pub fn serve_blocking(config: ServerConfig) -> std::io::Result<()> {
    let runtime =
        tokio::runtime::Builder::new_multi_thread().enable_all().thread_name("shoal-io").build()?;
    runtime.block_on(async move {
        match (config.role, config.cluster.is_some()) {
            (Role::All, false) => {}
            (_, false) => {
                return Err(std::io::Error::other(
                    "the api and worker roles need --nats and --database",
                ));
            }
            (Role::Worker, true) => {
                let worker = start_worker(&config).await?;
                let connections = connections_of(&config);
                return serve_worker(config.bind, worker, connections, shutdown_signal()).await;
            }
            (Role::Api, true) => {}
            (Role::All, true) => {
                // Both roles of a cluster in one process: the worker stops with the API.
                let (stop_tx, stop_rx) = watch::channel(false);
                let worker = start_worker(&config).await?;
                let handle = tokio::spawn(async move {
                    let mut rx = stop_rx;
                    let _ = worker
                        .run(async move {
                            let _ = rx.wait_for(|s| *s).await;
                        })
                        .await;
                });
                let server = Server::bind(config).await?;
                let addr = server.local_addr()?;
                eprintln!("shoal: listening on http://{addr}");
                eprintln!("shoal: a worker runs in this process too");
                let r = server.run(shutdown_signal()).await;
                let _ = stop_tx.send(true);
                let _ = handle.await;
                return r;
            }
        }
        let server = Server::bind(config).await?;
        let addr = server.local_addr()?;
        tracing::info!(%addr, workers = server.state().engine.config().workers, "listening");
        eprintln!("shoal: listening on http://{addr}");
        if let Some(m) = server.metrics_addr() {
            eprintln!("shoal: metrics on http://{m}/metrics");
        }
        server.run(shutdown_signal()).await
    })
}

/// Connects a worker: its own local pool (sessions in memory), the shared store and the
/// broker.
async fn start_worker(config: &ServerConfig) -> std::io::Result<crate::cluster::worker::Worker> {
    let cluster = config.cluster.clone().ok_or_else(|| std::io::Error::other("no cluster"))?;
    let url = cluster.database_url.clone();
    let store = tokio::task::spawn_blocking(move || crate::store::PgStore::connect(&url))
        .await
        .map_err(std::io::Error::other)?
        .map_err(std::io::Error::other)?;
    crate::cluster::worker::Worker::start(cluster, config.engine.clone(), Arc::new(store))
        .await
        .map_err(|e| std::io::Error::other(format!("nats: {e}")))
}

/// The worker role: runs work until `signal`, serving only health, readiness and metrics.
async fn serve_worker(
    bind: SocketAddr,
    worker: crate::cluster::worker::Worker,
    connections: Arc<listener::Connections>,
    signal: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let listener = TcpListener::bind(bind).await?;
    let addr = listener.local_addr()?;
    eprintln!("shoal: worker; health on http://{addr}/healthz");
    let router = Router::new()
        .route("/healthz", get(ops::healthz))
        .route("/readyz", get(ops::worker_ready))
        .route("/metrics", get(ops::worker_metrics))
        .with_state(worker.clone());
    let http = tokio::spawn(async move {
        let forever = std::future::pending::<()>();
        if let Err(e) = listener::serve(listener, router, connections, forever).await {
            tracing::error!("worker health listener failed: {e}");
        }
    });
    let r = worker.run(signal).await.map_err(|e| std::io::Error::other(e.to_string()));
    http.abort();
    r
}
