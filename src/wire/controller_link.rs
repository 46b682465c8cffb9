//! One controller's exchange with a session, whatever carries it: the `/control` WebSocket of
//! the embedded server, or the broker between a cluster's API node and the worker that runs
//! the session (`crate::cluster::controllers`): the protocol of `control.rs` in motion. The driver sends `hello`, an `observation`
//! each time a command falls due, an `error` for each refused message (the session keeps
//! waiting, same deadline) and `end`; it reads the controller only between sends, so one
//! message is in flight each way. The bytes are `wire::control`'s, the same as `shoal run
//! --controller`'s.

use super::control as protocol;
use crate::engine::{Controllers, FrameLog, Session};
use crate::sim::control::{CommandError, Control};
use std::future::Future;
use std::sync::Arc;
use tokio::sync::watch;

/// The controller is gone: closed, failed, or took nothing in time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Gone;

/// One message from the controller.
#[derive(Debug)]
pub(crate) enum Incoming {
    /// A text message (a `command`, or something to refuse).
    Text(String),
    /// A binary message (refused: commands are JSON text).
    Binary,
    /// Nothing for the protocol (a ping).
    Other,
    /// The controller closed or its connection failed.
    Gone,
}

/// What carries the exchange.
pub(crate) trait ControllerTransport: Send {
    /// Sends one protocol message to the controller.
    fn send(&mut self, text: String) -> impl Future<Output = Result<(), Gone>> + Send;

    /// The controller's next message. Cancel-safe: the driver waits on it beside the session.
    fn recv(&mut self) -> impl Future<Output = Incoming> + Send;

    /// The answer to the message just received: the `error` to send back, or `None` (taken).
    fn answer(&mut self, error: Option<String>) -> impl Future<Output = Result<(), Gone>> + Send;
}

/// Drives the exchange until the session ends (`Ok`: the WebSocket close code to end with,
/// 1000, or 1001 when `shutdown` turns true first) or the controller is gone. The controller
/// must be attached already; detaching is the caller's.
pub(crate) async fn drive_controller(
    controllers: &Controllers,
    session: &Arc<Session>,
    log: &FrameLog,
    mut shutdown: watch::Receiver<bool>,
    transport: &mut impl ControllerTransport,
) -> Result<u16, Gone> {
    let Control::External(external) = &session.scenario.control else { return Ok(1000) };
    let (level, n) = (external.level, session.facts.n_vehicles);
    let hello = protocol::Hello::new(Some(session.id.to_string()), &session.scenario);
    transport.send(protocol::hello_json(&hello)).await?;
    let mut log_changes = log.subscribe();
    let Some(mut due_changes) = session.control_changes() else { return Ok(1000) };
    let waiting_step = || session.view().control.and_then(|c| c.step);
    let mut sent: Option<u64> = None;
    loop {
        log_changes.borrow_and_update();
        due_changes.borrow_and_update();
        if let Some(end) = log.end() {
            transport.send(protocol::end_json(end.status.as_str(), end.reason.as_deref())).await?;
            return Ok(1000);
        }
        if *shutdown.borrow() {
            return Ok(1001);
        }
        // The world's observation under the session's lock: no store.
        if let Some(obs) = controllers.pending_observation(session)
            && sent != Some(obs.step)
        {
            sent = Some(obs.step);
            transport.send(protocol::observation_json(&obs)).await?;
        }
        tokio::select! {
            _ = log_changes.changed() => {}
            _ = due_changes.changed() => {}
            _ = shutdown.changed() => {}
            message = transport.recv() => {
                let refused = match message {
                    Incoming::Gone => return Err(Gone),
                    Incoming::Other => continue,
                    Incoming::Binary => Some(CommandError::new(
                        "(root)",
                        "a command is a JSON text message, not binary",
                    )),
                    // Pure and cheap, under the session's lock: no store.
                    Incoming::Text(text) => protocol::parse_command(&text, level, n)
                        .and_then(|c| controllers.supply(session, c.step, &c.vehicles, c.log))
                        .err(),
                };
                let error = refused.map(|e| protocol::error_json(waiting_step(), &e));
                transport.answer(error).await?;
            }
        }
    }
}
