//! `GET /api/v1/sessions/{id}/stream`: a session's frames, events, summary and end over a
//! WebSocket. The socket is split: a reader task takes the client's control messages (pause,
//! resume, cancel) while the writer walks the session's frame log at the client's pace. A client
//! that falls more than `max_lag` frames behind the live session skips to the newest frame and
//! is told with a `gap`; the simulation never waits for a client.
//!
//! Every buffer of a connection is bounded. While the writer waits for the client's socket,
//! it reads no control replies, so the reader, whose reply queue holds at most
//! [`MAX_QUEUED_REPLIES`], stops reading the client: a client that sends without reading is
//! held back by its own TCP window. The writer's batch is at most [`BATCH_BYTES`] (plus one
//! message), the WebSocket write buffer [`WRITE_BUFFER_BYTES`] (plus one message), the read
//! buffer [`READ_BUFFER_BYTES`], a client message [`MAX_CLIENT_MESSAGE_BYTES`]. A client
//! whose socket accepts nothing for `--stream-write-timeout-s` is closed (code 1008, logged).

use super::AppState;
use super::auth::Caller;
use super::error::ApiError;
use super::extract::{ApiQuery, SessionId};
use crate::engine::{ControlError, Engine, Entry, FrameLog, Session};
use crate::wire::{self, ClientMsg, Encoding};
use axum::extract::State;
use axum::extract::ws::{
    CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade,
    rejection::WebSocketUpgradeRejection,
};
use axum::http::{HeaderMap, header};
use axum::response::Response;
use futures_util::stream::{SplitSink, SplitStream};
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot};
use utoipa::IntoParams;
use uuid::Uuid;

/// Log entries read per batch.
const BATCH_ENTRIES: usize = 128;
/// Bytes of messages per batch before a flush.
pub const BATCH_BYTES: usize = 256 << 10;
/// Control replies queued for the writer; beyond, the reader stops reading the client.
pub const MAX_QUEUED_REPLIES: usize = 16;
/// Largest message (and frame) a client may send [bytes].
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 64 << 10;
/// The WebSocket write buffer: written to the socket once it holds this much [bytes].
pub const WRITE_BUFFER_BYTES: usize = 64 << 10;
/// Hard cap of the WebSocket write buffer [bytes]: above the largest message the server sends
/// (a JSON frame of 256 vehicles) plus [`WRITE_BUFFER_BYTES`]; never reached, since the writer
/// waits for the socket before it adds a message to a full buffer.
pub(super) const MAX_WRITE_BUFFER_BYTES: usize = 8 << 20;
/// The WebSocket read buffer [bytes] (control messages are a few dozen bytes).
pub const READ_BUFFER_BYTES: usize = 16 << 10;
/// Close code for a client that reads nothing (policy violation).
const CLOSE_NOT_READING: u16 = 1008;

/// Query of the stream.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct StreamParams {
    /// Send every N-th recorded frame (default 1; the run's last frame is always sent).
    pub every: Option<u64>,
    /// Start at this step (default 0: everything from the start).
    pub from: Option<u64>,
    /// `json` (default) or `binary` frames.
    pub encoding: Option<Encoding>,
    /// Recorded frames a client may fall behind the live session before frames are skipped
    /// (default 1000; at least 1).
    pub max_lag: Option<u64>,
    /// With auth on and no `Authorization` header: a ticket from `POST /api/v1/stream-tickets`.
    #[expect(dead_code, reason = "`auth::require_stream` reads it from the raw query")]
    pub ticket: Option<String>,
}

/// Stream a session over a WebSocket (see api/README.md for the messages).
#[utoipa::path(get, path = "/api/v1/sessions/{id}/stream", tag = "sessions",
    params(("id" = String, Path, description = "Session id (UUID)"), StreamParams),
    responses(
        (status = 101, description = "Switching to the WebSocket protocol; messages in api/README.md"),
        (status = 400, description = "Not a WebSocket upgrade, or bad query", body = wire::Problem, content_type = "application/problem+json"),
        (status = 401, description = "Auth on, and no valid token or ticket", body = wire::Problem, content_type = "application/problem+json"),
        (status = 403, description = "`Origin` neither the server's own nor allowed by `--cors-origin`", body = wire::Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session", body = wire::Problem, content_type = "application/problem+json"),
    ))]
pub async fn stream(
    State(state): State<AppState>,
    caller: Caller,
    headers: HeaderMap,
    SessionId(id): SessionId,
    ApiQuery(q): ApiQuery<StreamParams>,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    super::origin::check_origin(&headers, &state.config.cors_origins)?;
    let session = super::sessions::find(&state, &caller, &id).await?;
    let every = q.every.unwrap_or(1);
    if every == 0 {
        return Err(ApiError::BadRequest("every must be at least 1".into()));
    }
    let max_lag = q.max_lag.unwrap_or(state.config.default_max_lag);
    if max_lag == 0 {
        return Err(ApiError::BadRequest("max_lag must be at least 1".into()));
    }
    let upgrade = upgrade.map_err(|e| {
        ApiError::BadRequest(format!("this route needs a WebSocket upgrade: {}", e.body_text()))
    })?;
    // An ended session restored from the store reads its log back first (blocking I/O).
    let log = match session.log() {
        Some(log) => log,
        None => {
            let (engine, s) = (state.engine.clone(), session.clone());
            tokio::task::spawn_blocking(move || engine.log_of(&s))
                .await
                .map_err(|e| ApiError::Internal(format!("loading the run: {e}")))?
                .map_err(|e| ApiError::Internal(format!("loading the run: {e}")))?
        }
    };
    let params = Params {
        every,
        from: q.from.unwrap_or(0),
        encoding: q.encoding.unwrap_or_default(),
        max_lag,
    };
    let upgrade = upgrade
        .max_message_size(MAX_CLIENT_MESSAGE_BYTES)
        .max_frame_size(MAX_CLIENT_MESSAGE_BYTES)
        .read_buffer_size(READ_BUFFER_BYTES)
        .write_buffer_size(WRITE_BUFFER_BYTES)
        .max_write_buffer_size(MAX_WRITE_BUFFER_BYTES);
    Ok(upgrade.on_upgrade(move |socket| async move {
        state.metrics.ws_clients.fetch_add(1, Ordering::Relaxed);
        run_stream(socket, &state, session, log, params).await;
        state.metrics.ws_clients.fetch_sub(1, Ordering::Relaxed);
    }))
}

/// Whether a request asks for a WebSocket (`Upgrade: websocket`).
pub fn is_upgrade(headers: &HeaderMap) -> bool {
    headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
}

#[derive(Debug, Clone, Copy)]
struct Params {
    every: u64,
    from: u64,
    encoding: Encoding,
    max_lag: u64,
}

/// Why the writer stopped early.
enum Stop {
    /// The client went away (closed, or the socket failed).
    ClientGone,
    /// The server is shutting down.
    Shutdown,
    /// The client's socket accepted nothing for the write timeout.
    NotReading,
}

type Sink = SplitSink<WebSocket, Message>;

struct Writer<'a> {
    sink: Sink,
    state: &'a AppState,
    controls: mpsc::Receiver<String>,
    /// Resolves when the reader has stopped (the client closed or the socket failed).
    reader_gone: oneshot::Receiver<()>,
    shutdown: tokio::sync::watch::Receiver<bool>,
    pending: Vec<Message>,
    pending_bytes: usize,
    /// Control replies taken while waiting for the log (at most [`MAX_QUEUED_REPLIES`] + 1).
    replies: Vec<String>,
    /// Longest wait for the client's socket to take one message.
    write_timeout: Duration,
}

impl Writer<'_> {
    fn push_text(&mut self, text: String) {
        self.pending_bytes += text.len();
        self.pending.push(Message::Text(Utf8Bytes::from(text)));
    }

    fn push_binary(&mut self, bytes: Vec<u8>) {
        self.pending_bytes += bytes.len();
        self.pending.push(Message::Binary(bytes.into()));
    }

    /// Sends what is pending, staying responsive to the client leaving and to shutdown. Reads
    /// no control replies meanwhile: that is what holds a client that does not read back.
    async fn flush(&mut self) -> Result<(), Stop> {
        for reply in std::mem::take(&mut self.replies) {
            self.push_text(reply);
        }
        if self.pending.is_empty() {
            return Ok(());
        }
        let n = self.pending.len() as u64;
        let messages = std::mem::take(&mut self.pending);
        self.pending_bytes = 0;
        let (sink, timeout) = (&mut self.sink, self.write_timeout);
        let send = async move {
            // The timeout is of progress: each message (and the final flush) must be taken by
            // the socket within it.
            for message in messages {
                match tokio::time::timeout(timeout, sink.feed(message)).await {
                    Ok(r) => r.map_err(|_| Stop::ClientGone)?,
                    Err(_) => return Err(Stop::NotReading),
                }
            }
            match tokio::time::timeout(timeout, sink.flush()).await {
                Ok(r) => r.map_err(|_| Stop::ClientGone),
                Err(_) => Err(Stop::NotReading),
            }
        };
        tokio::select! {
            r = send => {
                r?;
                self.state.metrics.messages_sent.fetch_add(n, Ordering::Relaxed);
                Ok(())
            }
            _ = &mut self.reader_gone => Err(Stop::ClientGone),
            _ = self.shutdown.changed() => Err(Stop::Shutdown),
        }
    }

    async fn close(mut self, code: u16, reason: &'static str) {
        let frame =
            Message::Close(Some(CloseFrame { code, reason: Utf8Bytes::from_static(reason) }));
        let _ = tokio::time::timeout(Duration::from_secs(1), async {
            let _ = self.sink.send(frame).await;
            let _ = self.sink.close().await;
        })
        .await;
    }
}

async fn run_stream(
    socket: WebSocket,
    state: &AppState,
    session: Arc<Session>,
    log: Arc<FrameLog>,
    p: Params,
) {
    let (sink, source) = socket.split();
    let (control_tx, controls) = mpsc::channel(MAX_QUEUED_REPLIES);
    let (gone_tx, reader_gone) = oneshot::channel();
    let (engine, id) = (state.engine.clone(), session.id);
    let reader = tokio::spawn(async move {
        read_client(source, engine, id, control_tx).await;
        drop(gone_tx);
    });
    let mut w = Writer {
        sink,
        state,
        controls,
        reader_gone,
        shutdown: state.shutdown.subscribe(),
        pending: Vec::new(),
        pending_bytes: 0,
        replies: Vec::new(),
        write_timeout: state.config.stream_write_timeout,
    };
    let outcome = write_log(&mut w, &session, &log, p).await;
    reader.abort();
    match outcome {
        Ok(()) => w.close(1000, "").await,
        Err(Stop::Shutdown) => w.close(1001, "server shutting down").await,
        Err(Stop::NotReading) => {
            tracing::warn!(
                session = %session.id,
                "stream closed: the client read nothing for {:?}",
                w.write_timeout
            );
            w.close(CLOSE_NOT_READING, "not reading").await;
        }
        Err(Stop::ClientGone) => {}
    }
}

async fn write_log(
    w: &mut Writer<'_>,
    session: &Session,
    log: &FrameLog,
    p: Params,
) -> Result<(), Stop> {
    let mut changes = log.subscribe();
    w.push_text(wire::hello(&session.view(), p.every, p.from, p.encoding, p.max_lag));
    w.flush().await?;
    if *w.shutdown.borrow() {
        return Err(Stop::Shutdown);
    }
    // Entries that existed at connect time are replayed in full (the client asked for them);
    // the lag rule applies to what is recorded after.
    let replay_end = log.read(0, 0).len;
    let mut cursor = 0usize;
    let mut frames_passed = 0u64;
    loop {
        changes.borrow_and_update();
        let read = log.read(cursor, BATCH_ENTRIES);
        if cursor >= replay_end && read.n_frames.saturating_sub(frames_passed) > p.max_lag {
            // Skip to the newest frame: tell the client what it missed.
            let newest = read.n_frames - 1;
            let (Some(resume_at), Some(last_skipped_at)) =
                (log.frame_position(newest), log.frame_position(newest.saturating_sub(1)))
            else {
                continue;
            };
            let step_of = |pos: usize| match log.read(pos, 1).entries.first() {
                Some(Entry::Frame { frame, .. }) => frame.step,
                Some(Entry::Event(e)) => e.step,
                None => 0,
            };
            let skipped_frames = newest - frames_passed;
            let skipped_events = (resume_at - cursor) as u64 - skipped_frames;
            let first = log.read(cursor, 1);
            let from_step = match first.entries.first() {
                Some(Entry::Frame { frame, .. }) => frame.step,
                Some(Entry::Event(e)) => e.step,
                None => 0,
            };
            w.push_text(wire::gap(
                from_step,
                step_of(last_skipped_at),
                skipped_frames,
                skipped_events,
            ));
            w.state.metrics.frames_dropped.fetch_add(skipped_frames, Ordering::Relaxed);
            cursor = resume_at;
            frames_passed = newest;
            continue;
        }
        if read.entries.is_empty() {
            if let Some(end) = read.end {
                // Replies to control messages already answered come before the end.
                while let Ok(reply) = w.controls.try_recv() {
                    w.replies.push(reply);
                }
                for reply in std::mem::take(&mut w.replies) {
                    w.push_text(reply);
                }
                if let Some(summary) = &end.summary {
                    w.push_text(wire::summary(summary));
                }
                w.push_text(wire::end(end.status, end.reason.as_deref()));
                return w.flush().await;
            }
            w.flush().await?;
            tokio::select! {
                r = changes.changed() => { let _ = r; }
                c = w.controls.recv() => match c {
                    Some(reply) => w.replies.push(reply),
                    None => return Err(Stop::ClientGone),
                },
                _ = w.shutdown.changed() => return Err(Stop::Shutdown),
            }
            continue;
        }
        let last_frame = read.end.as_ref().map(|_| read.n_frames - 1);
        for entry in &read.entries {
            cursor += 1;
            match entry {
                Entry::Frame { index, frame } => {
                    frames_passed += 1;
                    let wanted = frame.step >= p.from
                        && (index % p.every == 0 || Some(*index) == last_frame);
                    if !wanted {
                        continue;
                    }
                    match p.encoding {
                        Encoding::Json => w.push_text(wire::frame_json(frame)),
                        Encoding::Binary => w.push_binary(wire::encode_frame_binary(frame)),
                    }
                    w.state.metrics.frames_sent.fetch_add(1, Ordering::Relaxed);
                }
                Entry::Event(e) => {
                    if e.step >= p.from {
                        w.push_text(wire::event(e));
                    }
                }
            }
            if w.pending_bytes >= BATCH_BYTES {
                w.flush().await?;
            }
        }
        w.flush().await?;
    }
}

/// The reader half: control messages in, replies out to the writer.
async fn read_client(
    mut source: SplitStream<WebSocket>,
    engine: Engine,
    id: Uuid,
    replies: mpsc::Sender<String>,
) {
    while let Some(Ok(message)) = source.next().await {
        let reply = match message {
            Message::Text(text) if is_operator_command(text.as_str()) => {
                operator_reply(&engine, &id, text.as_bytes()).await
            }
            Message::Text(text) => match serde_json::from_str::<ClientMsg>(text.as_str()) {
                Ok(ClientMsg::Cancel) => {
                    // Acknowledge first, so that the ack reaches the client before the `end`
                    // the cancel causes.
                    let ended = engine.get(&id).is_none_or(|s| s.status().is_final());
                    let detail = ended.then(|| ControlError::Ended.to_string());
                    if replies.send(wire::ack(Some("cancel"), detail)).await.is_err() {
                        break;
                    }
                    if !ended {
                        // Ending a session writes its end to the store: off the async threads,
                        // as the REST cancel does.
                        let engine = engine.clone();
                        let _ =
                            super::blocking(move || engine.cancel(&id, "cancelled by a client"))
                                .await;
                    }
                    continue;
                }
                Ok(m) => {
                    // Pause and resume set flags (and pass the request on to a cluster's
                    // worker without waiting): no store call.
                    let result = match m {
                        ClientMsg::Pause => engine.pause(&id).map(|_| ()),
                        _ => engine.resume(&id).map(|_| ()),
                    };
                    wire::ack(Some(m.action()), result.err().map(|e| e.to_string()))
                }
                Err(e) => wire::ack(
                    None,
                    Some(format!(
                        "expected {{\"type\": \"pause\" | \"resume\" | \"cancel\"}} or an \
                         operator's command: {e}"
                    )),
                ),
            },
            Message::Binary(_) => {
                wire::ack(None, Some("binary messages are not understood".into()))
            }
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => continue,
        };
        if replies.send(reply).await.is_err() {
            break;
        }
    }
}

/// Whether a client's message is an operator's command (by its `type`).
fn is_operator_command(text: &str) -> bool {
    #[derive(Deserialize)]
    struct Typed<'a> {
        #[serde(rename = "type", borrow)]
        kind: Option<std::borrow::Cow<'a, str>>,
    }
    serde_json::from_str::<Typed<'_>>(text)
        .ok()
        .and_then(|t| t.kind)
        .is_some_and(|k| crate::sim::world::OPERATOR_TYPES.contains(&k.as_ref()))
}

/// Takes an operator's command sent over the stream: its `ack` (step, seq) or `error` (with
/// the problems' paths), as `POST .../commands` would answer.
async fn operator_reply(engine: &Engine, id: &Uuid, body: &[u8]) -> String {
    let kind = serde_json::from_slice::<serde_json::Value>(body)
        .ok()
        .and_then(|v| v.get("type").and_then(|t| t.as_str()).map(str::to_string));
    let Some(session) = engine.get(id) else {
        return wire::operator_refused(kind.as_deref(), "no such session".into(), None);
    };
    let (engine, body) = (engine.clone(), body.to_vec());
    match super::blocking(move || super::operator::operate(&engine, &session, &body)).await {
        Ok(Ok(accepted)) => wire::operator_ack(&accepted),
        Ok(Err(e)) | Err(e) => {
            let problems = super::operator::problems(&e);
            wire::operator_refused(kind.as_deref(), e.problem().detail, problems)
        }
    }
}
