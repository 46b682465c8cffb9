//! External controllers over the service. `GET /api/v1/sessions/{id}/control` is a WebSocket
//! for one controller of a session under `control.kind = "external"`: the server sends `hello`,
//! then an `observation` each time a command is due, `error` for a refused command (the session
//! keeps waiting, same deadline), and `end` when the session ends, then closes. The protocol's
//! messages are `wire::control`'s, the same bytes as `shoal run --controller`'s. Attaching is
//! refused with 409 while a controller is attached; a controller that goes away ends a live
//! session `failed`. `GET /api/v1/sessions/{id}/commands` is an ended session's command log
//! (JSON lines), what `POST /api/v1/sessions/{id}/rerun` replays.
//!
//! Bounded like `/stream`: a controller message is at most `MAX_CONTROL_MESSAGE_BYTES`, one
//! message is sent at a time, each within `--stream-write-timeout-s` (else the controller is
//! dropped: the session fails as if it had disconnected), and the socket is read only between
//! sends.

use super::auth::Caller;
use super::error::ApiError;
use super::extract::SessionId;
use super::{AppState, blocking};
use crate::engine::{AttachError, ControlError, Engine, FrameLog, Session};
use crate::sim::control::{CommandError, Control, Level};
use crate::wire::{self, control as protocol};
use axum::extract::State;
use axum::extract::ws::{
    CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade,
    rejection::WebSocketUpgradeRejection,
};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::stream::SplitSink;
use futures_util::{SinkExt, StreamExt};
use std::sync::Arc;
use std::time::Duration;

/// Detaches the controller when dropped (the connection ended, or never upgraded).
struct Attached {
    engine: Engine,
    session: Arc<Session>,
}

impl Drop for Attached {
    fn drop(&mut self) {
        let (engine, session) = (self.engine.clone(), self.session.clone());
        // Ending the session writes the store: off the async threads.
        if let Ok(rt) = tokio::runtime::Handle::try_current() {
            rt.spawn_blocking(move || engine.detach_controller(&session));
        } else {
            std::thread::spawn(move || engine.detach_controller(&session));
        }
    }
}

/// Drive a session under external control over a WebSocket (messages in api/README.md).
#[utoipa::path(get, path = "/api/v1/sessions/{id}/control", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 101, description = "Switching to the WebSocket protocol: `hello`, then an `observation` per command due, `error` for a refused command, `end`; the controller sends `command`s (api/README.md)"),
        (status = 400, description = "Not a WebSocket upgrade", body = wire::Problem, content_type = "application/problem+json"),
        (status = 401, description = "Auth on, and no valid token or ticket", body = wire::Problem, content_type = "application/problem+json"),
        (status = 403, description = "`Origin` neither the server's own nor allowed by `--cors-origin`", body = wire::Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session", body = wire::Problem, content_type = "application/problem+json"),
        (status = 409, description = "Ended, not under external control, replaying a command log, or a controller is attached already", body = wire::Problem, content_type = "application/problem+json"),
        (status = 503, description = "Cluster mode: controllers are not relayed", body = wire::Problem, content_type = "application/problem+json"),
    ))]
pub async fn control(
    State(state): State<AppState>,
    caller: Caller,
    headers: HeaderMap,
    SessionId(id): SessionId,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    super::origin::check_origin(&headers, &state.config.cors_origins)?;
    let session = super::sessions::find(&state, &caller, &id).await?;
    let upgrade = upgrade.map_err(|e| {
        ApiError::BadRequest(format!("this route needs a WebSocket upgrade: {}", e.body_text()))
    })?;
    let Control::External(external) = &session.scenario.control else {
        return Err(ApiError::Conflict(format!("session `{id}` is not under external control")));
    };
    let level = external.level;
    // Flags under the session's lock: no store.
    state.engine.attach_controller(&session).map_err(|e| match e {
        AttachError::Control(c) => ApiError::control(c, &id.to_string()),
        AttachError::NotHere => ApiError::Unavailable(e.to_string()),
        AttachError::NotExternal(_) | AttachError::AlreadyAttached => {
            ApiError::Conflict(format!("session `{id}`: {e}"))
        }
    })?;
    let attached = Attached { engine: state.engine.clone(), session: session.clone() };
    let Some(log) = session.log() else {
        return Err(ApiError::control(ControlError::Ended, &id.to_string()));
    };
    let upgrade = upgrade
        .max_message_size(protocol::MAX_CONTROL_MESSAGE_BYTES)
        .max_frame_size(protocol::MAX_CONTROL_MESSAGE_BYTES)
        .read_buffer_size(super::ws::READ_BUFFER_BYTES)
        .write_buffer_size(super::ws::WRITE_BUFFER_BYTES)
        .max_write_buffer_size(super::ws::MAX_WRITE_BUFFER_BYTES);
    Ok(upgrade.on_upgrade(move |socket| async move {
        let link = Link { state: &state, session: &session, log: &log, level };
        link.run(socket).await;
        drop(attached);
    }))
}

/// One controller's connection.
struct Link<'a> {
    state: &'a AppState,
    session: &'a Arc<Session>,
    log: &'a FrameLog,
    level: Level,
}

type Sink = SplitSink<WebSocket, Message>;

/// Why the connection stops.
enum Stop {
    /// Closed by the controller, or its socket failed or took nothing in time.
    Gone,
}

impl Link<'_> {
    async fn send(&self, sink: &mut Sink, text: String) -> Result<(), Stop> {
        let timeout = self.state.config.stream_write_timeout;
        match tokio::time::timeout(timeout, sink.send(Message::Text(Utf8Bytes::from(text)))).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(Stop::Gone),
            Err(_) => {
                tracing::warn!(
                    session = %self.session.id,
                    "controller dropped: its socket took nothing for {timeout:?}"
                );
                Err(Stop::Gone)
            }
        }
    }

    async fn close(sink: &mut Sink, code: u16, reason: &'static str) {
        let frame = CloseFrame { code, reason: Utf8Bytes::from_static(reason) };
        let _ =
            tokio::time::timeout(Duration::from_secs(1), sink.send(Message::Close(Some(frame))))
                .await;
    }

    async fn run(&self, socket: WebSocket) {
        let (mut sink, mut source) = socket.split();
        match self.exchange(&mut sink, &mut source).await {
            Ok(code) => Self::close(&mut sink, code, "").await,
            Err(Stop::Gone) => {}
        }
    }

    /// The exchange until the session ends (`Ok`: the close code to send).
    async fn exchange(
        &self,
        sink: &mut Sink,
        source: &mut futures_util::stream::SplitStream<WebSocket>,
    ) -> Result<u16, Stop> {
        let s = self.session;
        let hello = protocol::Hello::new(Some(s.id.to_string()), &s.scenario);
        self.send(sink, protocol::hello_json(&hello)).await?;
        let mut log_changes = self.log.subscribe();
        let Some(mut due_changes) = s.control_changes() else { return Ok(1000) };
        let mut shutdown = self.state.shutdown.subscribe();
        let mut sent: Option<u64> = None;
        loop {
            log_changes.borrow_and_update();
            due_changes.borrow_and_update();
            if let Some(end) = self.log.end() {
                let text = protocol::end_json(end.status.as_str(), end.reason.as_deref());
                self.send(sink, text).await?;
                return Ok(1000);
            }
            if *shutdown.borrow() {
                return Ok(1001);
            }
            // The world's observation under the session's lock: no store.
            if let Some(obs) = self.state.engine.pending_observation(s)
                && sent != Some(obs.step)
            {
                sent = Some(obs.step);
                self.send(sink, protocol::observation_json(&obs)).await?;
            }
            tokio::select! {
                _ = log_changes.changed() => {}
                _ = due_changes.changed() => {}
                _ = shutdown.changed() => {}
                message = source.next() => {
                    let reply = match message {
                        None | Some(Err(_)) | Some(Ok(Message::Close(_))) => return Err(Stop::Gone),
                        Some(Ok(Message::Text(text))) => self.take(text.as_str()),
                        Some(Ok(Message::Binary(_))) => Some(protocol::error_json(
                            self.waiting_step(),
                            &CommandError::new("(root)", "a command is a JSON text message, not binary"),
                        )),
                        Some(Ok(Message::Ping(_) | Message::Pong(_))) => None,
                    };
                    if let Some(reply) = reply {
                        self.send(sink, reply).await?;
                    }
                }
            }
        }
    }

    /// The step a command is due for now.
    fn waiting_step(&self) -> Option<u64> {
        self.session.view().control.and_then(|c| c.step)
    }

    /// Takes one command message; `Some`: the `error` to send back.
    fn take(&self, text: &str) -> Option<String> {
        let n = self.session.facts.n_vehicles;
        let taken = protocol::parse_command(text, self.level, n).and_then(|c| {
            // Pure and cheap, under the session's lock: no store.
            self.state.engine.supply_command(self.session, c.step, &c.vehicles, c.log)
        });
        taken.err().map(|e| protocol::error_json(self.waiting_step(), &e))
    }
}

/// An ended session's command log, one JSON object per line (what a rerun replays).
#[utoipa::path(get, path = "/api/v1/sessions/{id}/commands", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 200, description = "The command log: one `command` line per control period (JSON lines; `held: true` where the last command was held)", content_type = "application/x-ndjson", body = String),
        (status = 404, description = "No such session, or no command log (not under external control, or not ended)", body = wire::Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_commands(
    State(state): State<AppState>,
    caller: Caller,
    SessionId(id): SessionId,
) -> Result<Response, ApiError> {
    let session = super::sessions::find(&state, &caller, &id).await?;
    let engine = state.engine.clone();
    let log = blocking(move || engine.commands(&session))
        .await?
        .map_err(|e| ApiError::Internal(format!("loading the command log: {e}")))?;
    let Some(log) = log else {
        return Err(ApiError::NotFound(format!("session `{id}` has no command log")));
    };
    let body = protocol::command_log_jsonl(&log);
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "application/x-ndjson")], body).into_response())
}
