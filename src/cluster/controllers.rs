//! External controllers in cluster mode: the controller connects to any API node's
//! `/sessions/{id}/control`; the session runs on a worker. The exchange is relayed over core
//! NATS, and the worker runs it exactly as the embedded server does (the same driver,
//! `wire::controller_link`, over the same pool): the API node is a pipe.
//!
//! - **Attach** (request `shoal.controller.<session>.attach`, body `{"link": <uuid>}`): the
//!   worker running the session subscribes to it while the session lives (not for a replay).
//!   It answers `{"ok": true}` (attached: the link's subjects are live) or `{"refused": ...,
//!   "message": ...}`. No responder: no worker holds the session yet (it is queued); the API
//!   node asks again every [`ATTACH_RETRY`] until one does or the session ends.
//! - **Link** (`shoal.controller.<session>.<link>.out` and `.in`): the worker publishes each
//!   protocol message for the controller on `.out` (header `Shoal-Kind: message`), then
//!   `close` with the close code. The API node sends each controller message on `.in` as a
//!   request (`text` or `binary`), answered with the `error` to send back or nothing (taken):
//!   one message in flight, as on the embedded server. It publishes `ping` every
//!   [`PING_EVERY`] and `gone` when the controller's socket closes.
//! - **Loss**: a worker that hears nothing on `.in` for [`SILENCE_LIMIT`] (the API node is
//!   gone) treats the controller as disconnected: the session ends `failed`. An API node whose
//!   session ended (the worker's `end` came through the run stream) but whose link said
//!   nothing within [`END_GRACE`] (the worker is gone) sends `end` itself. A session under an
//!   external controller is not moved to another worker (`worker.rs`): the controller's state
//!   is not ours to rewind.

use super::KIND_HEADER;
use super::codec::SessionWork;
use crate::engine::local::LocalPool;
use crate::engine::{AttachError, Controllers, FrameLog, Registry, Session};
use crate::sim::control::CommandError;
use crate::sim::world::CommandRecord;
use crate::store::{PgStore, RunStore, records};
use crate::wire::control as protocol;
use crate::wire::controller_link::{ControllerTransport, Gone, Incoming, drive_controller};
use async_nats::{Client, HeaderMap, Subscriber, subject::Subject};
use futures_util::StreamExt;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;
use uuid::Uuid;

/// How often an API node with no worker holding its session asks again.
pub const ATTACH_RETRY: Duration = Duration::from_millis(200);
/// How long an attach or a relayed message waits for the worker's answer.
const ANSWER_WAIT: Duration = Duration::from_secs(5);
/// How often the API node tells the worker its controller is still there.
pub const PING_EVERY: Duration = Duration::from_secs(2);
/// Silence on `.in` after which the worker takes the controller for gone.
pub const SILENCE_LIMIT: Duration = Duration::from_secs(10);
/// How long an ended session's API node waits for the worker's own `end`.
pub const END_GRACE: Duration = Duration::from_secs(2);

/// Subject of attach requests for `session`.
pub fn attach_subject(session: &Uuid) -> String {
    format!("shoal.controller.{session}.attach")
}

fn link_subject(session: &Uuid, link: &Uuid, side: &str) -> String {
    format!("shoal.controller.{session}.{link}.{side}")
}

#[derive(Debug, Serialize, Deserialize)]
struct AttachRequest {
    link: Uuid,
}

/// The worker's answer to an attach.
#[derive(Debug, Serialize, Deserialize)]
#[serde(untagged)]
enum AttachAnswer {
    Attached { ok: bool },
    Refused { refused: Refusal, message: String },
}

/// Why the worker refused an attach.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// A controller is attached already.
    Attached,
    /// The session has ended.
    Ended,
    /// Not under external control, or replaying.
    NotExternal,
}

/// Why an attach through the relay did not happen.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    /// The worker refused it.
    #[error("{message}")]
    Refused {
        /// Why.
        refusal: Refusal,
        /// Said to the client.
        message: String,
    },
    /// The broker failed, or the worker did not answer.
    #[error("the broker: {0}")]
    Broker(String),
}

/// The API node's side: attaches controllers to sessions running on workers.
#[derive(Debug, Clone)]
pub struct ControllerRelay {
    client: Client,
}

/// What one attach request found.
pub enum Attach {
    /// Attached: pipe the controller through it.
    Linked(Box<RemoteLink>),
    /// No worker holds the session yet.
    NotRunning,
}

impl ControllerRelay {
    /// A relay over the broker connection `client`.
    pub fn new(client: Client) -> Self {
        Self { client }
    }

    /// Asks the worker running `session` to attach a controller (once).
    pub async fn attach(&self, session: Uuid) -> Result<Attach, RelayError> {
        let broker = |e: &dyn std::fmt::Display| RelayError::Broker(e.to_string());
        let link = Uuid::new_v4();
        // Subscribed before the worker can publish on it.
        let out = self
            .client
            .subscribe(link_subject(&session, &link, "out"))
            .await
            .map_err(|e| broker(&e))?;
        let body = serde_json::to_vec(&AttachRequest { link }).map_err(|e| broker(&e))?;
        let asked = self.client.request(attach_subject(&session), body.into());
        let answer = match tokio::time::timeout(ANSWER_WAIT, asked).await {
            Err(_) => {
                return Err(RelayError::Broker("the worker did not answer the attach".into()));
            }
            Ok(Err(e)) if e.kind() == async_nats::client::RequestErrorKind::NoResponders => {
                return Ok(Attach::NotRunning);
            }
            Ok(Err(e)) => return Err(broker(&e)),
            Ok(Ok(m)) => m,
        };
        match serde_json::from_slice(&answer.payload).map_err(|e| broker(&e))? {
            AttachAnswer::Attached { .. } => Ok(Attach::Linked(Box::new(RemoteLink {
                client: self.client.clone(),
                inbound: link_subject(&session, &link, "in").into(),
                out,
                said_gone: false,
            }))),
            AttachAnswer::Refused { refused, message } => {
                Err(RelayError::Refused { refusal: refused, message })
            }
        }
    }

    /// [`Self::attach`], asked again while no worker holds the session, until one attaches
    /// or `log` ends (`None`).
    pub async fn attach_when_running(
        &self,
        session: Uuid,
        log: &FrameLog,
    ) -> Result<Option<Box<RemoteLink>>, RelayError> {
        let mut changes = log.subscribe();
        loop {
            if log.end().is_some() {
                return Ok(None);
            }
            if let Attach::Linked(link) = self.attach(session).await? {
                return Ok(Some(link));
            }
            let _ = tokio::time::timeout(ATTACH_RETRY, changes.changed()).await;
        }
    }
}

/// An attached controller's link, on the API node.
pub struct RemoteLink {
    client: Client,
    inbound: Subject,
    out: Subscriber,
    said_gone: bool,
}

impl RemoteLink {
    async fn tell(&self, kind: &str) {
        let mut headers = HeaderMap::new();
        headers.insert(KIND_HEADER, kind);
        let _ = self.client.publish_with_headers(self.inbound.clone(), headers, "".into()).await;
    }

    /// Relays one controller message; the worker's answer (`None`: taken).
    async fn relay(&self, kind: &str, text: String) -> Option<String> {
        let mut headers = HeaderMap::new();
        headers.insert(KIND_HEADER, kind);
        let asked = self.client.request_with_headers(self.inbound.clone(), headers, text.into());
        match tokio::time::timeout(ANSWER_WAIT, asked).await {
            Ok(Ok(m)) if m.payload.is_empty() => None,
            Ok(Ok(m)) => Some(String::from_utf8_lossy(&m.payload).into_owned()),
            Ok(Err(e)) => Some(relay_error(&e.to_string())),
            Err(_) => Some(relay_error("the worker did not answer in time")),
        }
    }

    /// Pipes the controller on `transport` to the worker and back until the link closes
    /// (`Ok`: the close code), the controller is gone, or this node shuts down (1001).
    ///
    /// `session` (this node's copy) shows the exchange in its view: which step's command the
    /// controller owes.
    pub(crate) async fn pipe(
        mut self,
        transport: &mut impl ControllerTransport,
        session: &Session,
        log: &FrameLog,
        mut shutdown: watch::Receiver<bool>,
    ) -> Result<u16, Gone> {
        let mut ping = tokio::time::interval(PING_EVERY);
        let mut log_changes = log.subscribe();
        let mut ended_by: Option<Instant> = None;
        let code = loop {
            log_changes.borrow_and_update();
            if ended_by.is_none() && log.end().is_some() {
                ended_by = Some(Instant::now() + END_GRACE);
            }
            if *shutdown.borrow() {
                break Ok(1001);
            }
            let grace = async {
                match ended_by {
                    Some(t) => tokio::time::sleep_until(t).await,
                    None => std::future::pending().await,
                }
            };
            tokio::select! {
                message = self.out.next() => {
                    let Some(message) = message else { break Err(Gone) };
                    let kind = message.headers.as_ref().and_then(|h| h.get(KIND_HEADER));
                    let text = String::from_utf8_lossy(&message.payload).into_owned();
                    match kind.map(|k| k.as_str()) {
                        Some("close") => break Ok(text.parse().unwrap_or(1000)),
                        _ => {
                            if let Some(step) = observation_step(&text) {
                                session.set_relayed_awaiting(Some(step));
                            }
                            if transport.send(text).await.is_err() {
                                break Err(Gone);
                            }
                        }
                    }
                }
                incoming = transport.recv() => {
                    let answer = match incoming {
                        Incoming::Gone => break Err(Gone),
                        Incoming::Other => continue,
                        Incoming::Binary => self.relay("binary", String::new()).await,
                        Incoming::Text(text) => self.relay("text", text).await,
                    };
                    if answer.is_none() {
                        session.set_relayed_awaiting(None); // The command was taken.
                    }
                    if transport.answer(answer).await.is_err() {
                        break Err(Gone);
                    }
                }
                _ = ping.tick() => self.tell("ping").await,
                _ = log_changes.changed() => {}
                _ = shutdown.changed() => {}
                () = grace => {
                    // The worker's link said nothing: the end is the run stream's.
                    if let Some(end) = log.end() {
                        let text = protocol::end_json(end.status.as_str(), end.reason.as_deref());
                        if transport.send(text).await.is_err() {
                            break Err(Gone);
                        }
                    }
                    break Ok(1000);
                }
            }
        };
        self.tell("gone").await;
        self.said_gone = true;
        code
    }
}

impl Drop for RemoteLink {
    fn drop(&mut self) {
        if self.said_gone {
            return;
        }
        // Dropped mid-pipe (the connection task was cancelled): the worker hears it now
        // rather than after `SILENCE_LIMIT`.
        let (client, subject) = (self.client.clone(), self.inbound.clone());
        if let Ok(rt) = tokio::runtime::Handle::try_current() {
            rt.spawn(async move {
                let mut headers = HeaderMap::new();
                headers.insert(KIND_HEADER, "gone");
                let _ = client.publish_with_headers(subject, headers, "".into()).await;
            });
        }
    }
}

/// The step of an `observation` message for the controller; `None` for any other message.
fn observation_step(text: &str) -> Option<u64> {
    #[derive(Deserialize)]
    struct Head<'a> {
        #[serde(rename = "type", borrow)]
        kind: &'a str,
        step: Option<u64>,
    }
    let head: Head = serde_json::from_str(text).ok()?;
    (head.kind == "observation").then_some(head.step).flatten()
}

fn relay_error(why: &str) -> String {
    let e = CommandError::new("(root)", format!("not relayed to the session's worker: {why}"));
    protocol::error_json(None, &e)
}

/// A command log to replay (a rerun's), shared by the session that replays it.
pub(crate) type Replay = Option<Arc<[CommandRecord]>>;

/// The worker's side: takes the controllers relayed to the sessions it runs.
#[derive(Debug)]
pub(crate) struct WorkerSide {
    client: Client,
    controllers: Controllers,
    /// Turns true once the worker's sessions have been stopped.
    stopped: watch::Sender<bool>,
}

impl WorkerSide {
    /// Controllers of the sessions `pool` steps over `registry`.
    pub fn new(client: Client, registry: &Arc<Registry>, pool: Arc<LocalPool>) -> Self {
        let controllers = Controllers::new(registry.clone(), pool);
        Self { client, controllers, stopped: watch::Sender::new(false) }
    }

    /// Takes attaches for `session` (under external control, not replaying) until it ends.
    pub fn serve(&self, session: &Arc<Session>, log: &Arc<FrameLog>) {
        let (client, controllers) = (self.client.clone(), self.controllers.clone());
        let (session, log, stopped) = (session.clone(), log.clone(), self.stopped.subscribe());
        tokio::spawn(serve_attaches(client, controllers, session, log, stopped));
    }

    /// The worker's sessions have been stopped: links still open close (1001).
    pub fn stopped(&self) {
        self.stopped.send_replace(true);
    }
}

/// Answers attach requests for `session` (run on the worker's pool) until
/// its log ends, and drives each attached controller over the broker.
async fn serve_attaches(
    client: Client,
    controllers: Controllers,
    session: Arc<Session>,
    log: Arc<FrameLog>,
    shutdown: watch::Receiver<bool>,
) {
    let subject = attach_subject(&session.id);
    super::answer_while_live(&client, subject, &log, "controllers", |payload| {
        let (client, controllers) = (client.clone(), controllers.clone());
        let (session, log, shutdown) = (session.clone(), log.clone(), shutdown.clone());
        async move {
            let answer = match serde_json::from_slice::<AttachRequest>(&payload) {
                Err(e) => AttachAnswer::Refused {
                    refused: Refusal::NotExternal,
                    message: format!("a malformed attach request: {e}"),
                },
                Ok(AttachRequest { link }) => {
                    match attach_here(&client, &controllers, &session, &log, link, &shutdown).await
                    {
                        Ok(()) => AttachAnswer::Attached { ok: true },
                        Err((refused, message)) => AttachAnswer::Refused { refused, message },
                    }
                }
            };
            serde_json::to_vec(&answer).unwrap_or_default()
        }
    })
    .await;
}

/// Attaches a controller on link `link` and starts driving it.
async fn attach_here(
    client: &Client,
    controllers: &Controllers,
    session: &Arc<Session>,
    log: &Arc<FrameLog>,
    link: Uuid,
    shutdown: &watch::Receiver<bool>,
) -> Result<(), (Refusal, String)> {
    let refused = |r, m: String| (r, m);
    // Subscribed before the attach is answered: the API node sends only after the answer.
    let inbound = client
        .subscribe(link_subject(&session.id, &link, "in"))
        .await
        .map_err(|e| refused(Refusal::Ended, format!("the worker's broker: {e}")))?;
    controllers.attach(session).map_err(|e| match e {
        AttachError::AlreadyAttached => refused(Refusal::Attached, e.to_string()),
        AttachError::Control(_) => refused(Refusal::Ended, e.to_string()),
        AttachError::NotExternal(_) => refused(Refusal::NotExternal, e.to_string()),
    })?;
    let mut transport = BrokerTransport {
        client: client.clone(),
        out: link_subject(&session.id, &link, "out").into(),
        inbound,
        reply: None,
        heard: Instant::now(),
    };
    let (client, controllers, session, log, shutdown) =
        (client.clone(), controllers.clone(), session.clone(), log.clone(), shutdown.clone());
    tokio::spawn(async move {
        let ended = drive_controller(&controllers, &session, &log, shutdown, &mut transport).await;
        if let Ok(code) = ended {
            let mut headers = HeaderMap::new();
            headers.insert(KIND_HEADER, "close");
            let out = transport.out.clone();
            let _ = client.publish_with_headers(out, headers, code.to_string().into()).await;
        }
        // Ending the session may write: off the async threads.
        let _ = tokio::task::spawn_blocking(move || controllers.detach(&session)).await;
    });
    Ok(())
}

/// The worker's end of a link.
struct BrokerTransport {
    client: Client,
    out: Subject,
    inbound: Subscriber,
    /// Where the answer to the message just received goes.
    reply: Option<Subject>,
    /// When the API node last said anything.
    heard: Instant,
}

impl ControllerTransport for BrokerTransport {
    async fn send(&mut self, text: String) -> Result<(), Gone> {
        let mut headers = HeaderMap::new();
        headers.insert(KIND_HEADER, "message");
        self.client.publish_with_headers(self.out.clone(), headers, text.into()).await.map_err(
            |e| {
                tracing::warn!("controller link: {e}");
                Gone
            },
        )
    }

    async fn recv(&mut self) -> Incoming {
        loop {
            let silent_until = self.heard + SILENCE_LIMIT;
            let message = match tokio::time::timeout_at(silent_until, self.inbound.next()).await {
                Err(_) | Ok(None) => return Incoming::Gone,
                Ok(Some(m)) => m,
            };
            self.heard = Instant::now();
            let kind = message.headers.as_ref().and_then(|h| h.get(KIND_HEADER));
            match kind.map(|k| k.as_str()) {
                Some("ping") => continue,
                Some("text") => {
                    self.reply = message.reply;
                    return Incoming::Text(String::from_utf8_lossy(&message.payload).into_owned());
                }
                Some("binary") => {
                    self.reply = message.reply;
                    return Incoming::Binary;
                }
                _ => return Incoming::Gone,
            }
        }
    }

    async fn answer(&mut self, error: Option<String>) -> Result<(), Gone> {
        let Some(reply) = self.reply.take() else { return Ok(()) };
        let body = error.unwrap_or_default();
        self.client.publish(reply, body.into()).await.map_err(|_| Gone)
    }
}

/// The command log a worker replays for a session it pulled (loaded from the store for a
/// replay rerun), or `Err` the reason the session ends `failed` instead: a run under an
/// external controller delivered again lost its worker, and the controller's state cannot be
/// rewound.
pub(crate) async fn replay_for(
    store: &Arc<PgStore>,
    id: Uuid,
    external: bool,
    work: &SessionWork,
    delivered: i64,
) -> Result<Result<Replay, String>, super::BrokerError> {
    let (replay, store) = (work.replay, store.clone());
    if external && !replay && delivered > 1 {
        return Ok(Err("its worker was lost mid-run; a run under an external controller does \
                       not move to another worker (the controller's state cannot be rewound): \
                       rerun it"
            .into()));
    }
    if !replay {
        return Ok(Ok(None));
    }
    Ok(match tokio::task::spawn_blocking(move || store.load_commands(&id)).await?? {
        Some(text) => Ok(Some(records::commands_from_json(&text)?.into())),
        None => Err("replay: the store holds no command log for it".into()),
    })
}
