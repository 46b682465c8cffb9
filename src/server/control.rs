//! External controllers over the service. `GET /api/v1/sessions/{id}/control` is a WebSocket
//! for one controller of a session under `control.kind = "external"`: the server sends `hello`,
//! then an `observation` each time a command is due, `error` for a refused command (the session
//! keeps waiting, same deadline), and `end` when the session ends, then closes. The protocol's
//! messages are `wire::control`'s, the same bytes as `shoal run --controller`'s. Attaching is
//! refused with 409 while a controller is attached; a controller that goes away ends a live
//! session `failed`. `GET /api/v1/sessions/{id}/commands` is an ended session's command log
//! (JSON lines), what `POST /api/v1/sessions/{id}/rerun` replays.
//!
//! The exchange itself is `wire::controller_link`'s, over this socket; in cluster mode the
//! socket is piped to the worker that runs the session (`cluster::controllers`), which drives
//! it. Bounded like `/stream`: a controller message is at most `MAX_CONTROL_MESSAGE_BYTES`,
//! one message is sent at a time, each within `--stream-write-timeout-s` (else the controller
//! is dropped: the session fails as if it had disconnected), and the socket is read only
//! between sends.

use super::auth::Caller;
use super::error::ApiError;
use super::extract::SessionId;
use super::{AppState, blocking};
use crate::cluster::ControllerRelay;
use crate::cluster::controllers::{Attach, RelayError, RemoteLink};
use crate::engine::{AttachError, ControlError, Controllers, FrameLog, Session};
use crate::sim::control::{CommandError, Control};
use crate::wire::controller_link::{ControllerTransport, Gone, Incoming, drive_controller};
use crate::wire::{self, control as protocol};
use axum::extract::State;
use axum::extract::ws::{
    CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade,
    rejection::WebSocketUpgradeRejection,
};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{SinkExt, StreamExt};
use std::sync::Arc;
use std::time::Duration;

/// Detaches the controller when dropped (the connection ended, or never upgraded).
struct Attached {
    controllers: Controllers,
    session: Arc<Session>,
}

impl Drop for Attached {
    fn drop(&mut self) {
        let (controllers, session) = (self.controllers.clone(), self.session.clone());
        // Ending the session writes the store: off the async threads.
        if let Ok(rt) = tokio::runtime::Handle::try_current() {
            rt.spawn_blocking(move || controllers.detach(&session));
        } else {
            std::thread::spawn(move || controllers.detach(&session));
        }
    }
}

/// Drive a session under external control over a WebSocket (messages in api/README.md).
#[utoipa::path(get, path = "/api/v1/sessions/{id}/control", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)")),
    responses(
        (status = 101, description = "Switching to the WebSocket protocol: `hello`, then an `observation` per command due, `error` for a refused command, `end`; the controller sends `command`s (api/README.md). In cluster mode the exchange is relayed to the worker running the session"),
        (status = 400, description = "Not a WebSocket upgrade", body = wire::Problem, content_type = "application/problem+json"),
        (status = 401, description = "Auth on, and no valid token or ticket", body = wire::Problem, content_type = "application/problem+json"),
        (status = 403, description = "`Origin` neither the server's own nor allowed by `--cors-origin`", body = wire::Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session", body = wire::Problem, content_type = "application/problem+json"),
        (status = 409, description = "Ended, not under external control, replaying a command log, or a controller is attached already", body = wire::Problem, content_type = "application/problem+json"),
        (status = 503, description = "Cluster mode: the broker failed or the session's worker did not answer", body = wire::Problem, content_type = "application/problem+json"),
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
    if !matches!(session.scenario.control, Control::External(_)) {
        return Err(ApiError::Conflict(format!("session `{id}` is not under external control")));
    }
    let upgrade = upgrade
        .max_message_size(protocol::MAX_CONTROL_MESSAGE_BYTES)
        .max_frame_size(protocol::MAX_CONTROL_MESSAGE_BYTES)
        .read_buffer_size(super::ws::READ_BUFFER_BYTES)
        .write_buffer_size(super::ws::WRITE_BUFFER_BYTES)
        .max_write_buffer_size(super::ws::MAX_WRITE_BUFFER_BYTES);
    let ended = || ApiError::control(ControlError::Ended, &id.to_string());
    let write_timeout = state.config.stream_write_timeout;
    match state.controller_relay.clone() {
        None => {
            let controllers = state.engine.controllers();
            // Flags under the session's lock: no store.
            controllers.attach(&session).map_err(|e| attach_refused(e, &id.to_string()))?;
            let attached = Attached { controllers: controllers.clone(), session: session.clone() };
            let log = session.log().ok_or_else(ended)?;
            Ok(upgrade.on_upgrade(move |socket| async move {
                let mut socket = Socket::new(socket, write_timeout, id);
                let shutdown = state.shutdown.subscribe();
                let ended =
                    drive_controller(&controllers, &session, &log, shutdown, &mut socket).await;
                socket.finish(ended).await;
                drop(attached);
            }))
        }
        Some(relay) => {
            if session.status().is_final() {
                return Err(ended());
            }
            if session.view().control.is_some_and(|c| c.replay) {
                let why = "this session replays a stored command log";
                return Err(ApiError::Conflict(format!("session `{id}`: {why}")));
            }
            let log = session.log().ok_or_else(ended)?;
            let first = relay.attach(id).await.map_err(|e| relay_refused(e, &id.to_string()))?;
            Ok(upgrade.on_upgrade(move |socket| async move {
                let mut socket = Socket::new(socket, write_timeout, id);
                let link = match first {
                    Attach::Linked(link) => link,
                    Attach::NotRunning => match socket.wait_for_worker(&relay, id, &log).await {
                        Some(link) => link,
                        None => return,
                    },
                };
                session.set_relayed_attached(true);
                let ended =
                    link.pipe(&mut socket, &session, &log, state.shutdown.subscribe()).await;
                session.set_relayed_attached(false);
                socket.finish(ended).await;
            }))
        }
    }
}

fn attach_refused(e: AttachError, id: &str) -> ApiError {
    match e {
        AttachError::Control(c) => ApiError::control(c, id),
        AttachError::NotExternal(_) | AttachError::AlreadyAttached => {
            ApiError::Conflict(format!("session `{id}`: {e}"))
        }
    }
}

fn relay_refused(e: RelayError, id: &str) -> ApiError {
    match e {
        RelayError::Refused { .. } => ApiError::Conflict(format!("session `{id}`: {e}")),
        RelayError::Broker(_) => ApiError::Unavailable(format!("session `{id}`: {e}")),
    }
}

/// A controller's WebSocket: bounded like `/stream` (one message sent at a time, each within
/// `--stream-write-timeout-s`, else the controller is dropped: the session fails as if it had
/// disconnected).
struct Socket {
    sink: SplitSink<WebSocket, Message>,
    source: SplitStream<WebSocket>,
    write_timeout: Duration,
    session: uuid::Uuid,
}

impl Socket {
    fn new(socket: WebSocket, write_timeout: Duration, session: uuid::Uuid) -> Self {
        let (sink, source) = socket.split();
        Self { sink, source, write_timeout, session }
    }

    /// Closes with the exchange's code (`Err`: the controller is gone already).
    async fn finish(mut self, ended: Result<u16, Gone>) {
        if let Ok(code) = ended {
            self.close(code, "").await;
        }
    }

    async fn close(&mut self, code: u16, reason: &'static str) {
        let frame = CloseFrame { code, reason: Utf8Bytes::from_static(reason) };
        let closing = self.sink.send(Message::Close(Some(frame)));
        let _ = tokio::time::timeout(Duration::from_secs(1), closing).await;
    }

    /// Cluster mode, the session queued: asks for its worker until one attaches. `None`: the
    /// session ended, the controller left, or the relay refused (said, and closed).
    async fn wait_for_worker(
        &mut self,
        relay: &ControllerRelay,
        id: uuid::Uuid,
        log: &FrameLog,
    ) -> Option<Box<RemoteLink>> {
        let attached = {
            let attaching = relay.attach_when_running(id, log);
            tokio::pin!(attaching);
            loop {
                tokio::select! {
                    attached = &mut attaching => break attached,
                    incoming = self.recv() => match incoming {
                        Incoming::Gone => return None,
                        Incoming::Other => {}
                        Incoming::Binary | Incoming::Text(_) => {
                            let e = CommandError::new("(root)", "no command is due now");
                            self.answer(Some(protocol::error_json(None, &e))).await.ok()?;
                        }
                    },
                }
            }
        };
        match attached {
            Ok(Some(link)) => Some(link),
            Ok(None) => {
                let end = log.end()?;
                let text = protocol::end_json(end.status.as_str(), end.reason.as_deref());
                self.send(text).await.ok()?;
                self.close(1000, "").await;
                None
            }
            Err(e) => {
                let e = CommandError::new("(root)", e.to_string());
                self.send(protocol::error_json(None, &e)).await.ok()?;
                self.close(1008, "refused").await;
                None
            }
        }
    }
}

impl ControllerTransport for Socket {
    async fn send(&mut self, text: String) -> Result<(), Gone> {
        let timeout = self.write_timeout;
        let sending = self.sink.send(Message::Text(Utf8Bytes::from(text)));
        match tokio::time::timeout(timeout, sending).await {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(Gone),
            Err(_) => {
                tracing::warn!(
                    session = %self.session,
                    "controller dropped: its socket took nothing for {timeout:?}"
                );
                Err(Gone)
            }
        }
    }

    async fn recv(&mut self) -> Incoming {
        match self.source.next().await {
            None | Some(Err(_)) | Some(Ok(Message::Close(_))) => Incoming::Gone,
            Some(Ok(Message::Text(text))) => Incoming::Text(text.as_str().to_owned()),
            Some(Ok(Message::Binary(_))) => Incoming::Binary,
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => Incoming::Other,
        }
    }

    async fn answer(&mut self, error: Option<String>) -> Result<(), Gone> {
        match error {
            Some(text) => self.send(text).await,
            None => Ok(()),
        }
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
