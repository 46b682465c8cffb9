//! The operator's commands to live sessions (`world::operator`). A command is taken by the
//! session's world at a step boundary: at once when the world is between chunks (queued,
//! paused, paced and asleep), else by the worker stepping it, which ends its chunk at the next
//! step when a command waits ([`Session::operator_waiting`]). Either way it is taken under the
//! session's lock and written to the durable store before anyone hears it was accepted (a
//! command the store could not keep is taken back). A rerun, and a queued session recovered
//! at start-up, replay every command kept.

use super::Engine;
use super::session::{Inner, Session};
use crate::sim::scenario::ScenarioError;
use crate::sim::world::{OperatorCommand, OperatorRecord, World};
use crate::store::{RunStore, StoreError, records};
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::Duration;

/// Commands waiting for one session's worker at once; beyond, [`OperateError::Busy`].
pub const MAX_WAITING_COMMANDS: usize = 16;
/// Longest wait for the worker stepping a session to take a command (it does at its next step;
/// this bounds a stuck one).
const TAKE_TIMEOUT: Duration = Duration::from_secs(5);

/// Why a command was refused.
#[derive(Debug, thiserror::Error)]
pub enum OperateError {
    /// No such session.
    #[error("no such session")]
    NotFound,
    /// The session has ended (or reached its last step).
    #[error("the session has already ended")]
    Ended,
    /// The command does not apply (each problem with its path).
    #[error("{0}")]
    Invalid(ScenarioError),
    /// Too many commands wait for this session, or its worker did not take one in time.
    #[error("{0}")]
    Busy(String),
    /// The durable store's disk is full.
    #[error("the session store's disk is full")]
    StoreFull,
    /// The durable store failed.
    #[error("the session store failed")]
    Storage,
}

/// A command waiting for the worker that steps its session.
#[derive(Debug)]
pub(crate) struct Waiting {
    /// Where the command is kept (the caller's store: a cluster worker's is not its registry's).
    store: Option<Arc<dyn RunStore>>,
    command: OperatorCommand,
    at_s: Option<f64>,
    reply: mpsc::SyncSender<Result<OperatorRecord, OperateError>>,
}

/// A session's operator state, in its `Inner`.
#[derive(Debug, Default)]
pub(crate) struct OperatorState {
    /// Every command taken, in order (replayed ones first).
    pub log: Vec<OperatorRecord>,
    /// Commands waiting for the worker.
    waiting: Vec<Waiting>,
}

impl OperatorState {
    /// The state of a session whose world was fed `replayed`.
    pub fn replayed(replayed: Vec<OperatorRecord>) -> Self {
        Self { log: replayed, waiting: Vec::new() }
    }
}

/// `world` takes the command; the store keeps it (or it is taken back).
fn take(
    store: Option<&dyn RunStore>,
    session: &Session,
    state: &mut OperatorState,
    world: &mut World,
    command: OperatorCommand,
    at_s: Option<f64>,
) -> Result<OperatorRecord, OperateError> {
    if world.is_done() {
        return Err(OperateError::Ended);
    }
    let record = world.schedule_operator(command, at_s).map_err(OperateError::Invalid)?;
    if let Some(store) = store {
        let body = records::operator_record_json(&record);
        if let Err(e) = store.add_operator_command(&session.id, record.seq, &body) {
            world.unschedule_last_operator();
            tracing::warn!(session = %session.id, "could not store an operator command: {e}");
            return Err(if e.is_full() { OperateError::StoreFull } else { OperateError::Storage });
        }
    }
    state.log.push(record.clone());
    Ok(record)
}

/// The worker stepping `session` hands it `world` between two chunks: the waiting commands
/// are taken (the session's lock held as `inner`).
pub(crate) fn take_waiting(session: &Session, inner: &mut Inner, world: &mut World) {
    session.operator_waiting.store(false, Ordering::Relaxed);
    for w in std::mem::take(&mut inner.operator.waiting) {
        let store = w.store.as_deref();
        let result = take(store, session, &mut inner.operator, world, w.command, w.at_s);
        let _ = w.reply.send(result);
    }
}

impl Engine {
    /// Gives a live session an operator's command (`at_s`: when; `None`: the next step) and
    /// returns its record once it is durable. Blocking: a store write, and possibly a wait of
    /// one step for the worker stepping the session (in a cluster: a request to the worker
    /// process running it).
    pub fn operate(
        &self,
        session: &Arc<Session>,
        command: OperatorCommand,
        at_s: Option<f64>,
    ) -> Result<OperatorRecord, OperateError> {
        if session.lock().has_ended() {
            return Err(OperateError::Ended);
        }
        if let Some(relayed) = self.executor.relay_operator(session, &command, at_s) {
            return relayed;
        }
        operate_on(self.registry.shared_store(), session, command, at_s)
    }
}

/// [`Engine::operate`] where the world is: taken by `session`'s world, kept in `store`. A
/// cluster's worker calls it for the sessions it runs.
pub(crate) fn operate_on(
    store: Option<Arc<dyn RunStore>>,
    session: &Session,
    command: OperatorCommand,
    at_s: Option<f64>,
) -> Result<OperatorRecord, OperateError> {
    let received = {
        let mut inner = session.lock();
        if inner.has_ended() {
            return Err(OperateError::Ended);
        }
        let Inner { world, operator, on_worker, .. } = &mut *inner;
        match world.as_mut() {
            Some(world) => {
                return take(store.as_deref(), session, operator, world, command, at_s);
            }
            None if !*on_worker => return Err(OperateError::Ended),
            None => {}
        }
        if operator.waiting.len() >= MAX_WAITING_COMMANDS {
            return Err(OperateError::Busy(format!(
                "{MAX_WAITING_COMMANDS} commands wait for this session already"
            )));
        }
        let (reply, received) = mpsc::sync_channel(1);
        operator.waiting.push(Waiting { store, command, at_s, reply });
        session.operator_waiting.store(true, Ordering::Relaxed);
        received
    };
    match received.recv_timeout(TAKE_TIMEOUT) {
        Ok(result) => result,
        Err(mpsc::RecvTimeoutError::Timeout) => {
            Err(OperateError::Busy("the session's worker did not take the command".into()))
        }
        // The session ended with the command still waiting.
        Err(mpsc::RecvTimeoutError::Disconnected) => Err(OperateError::Ended),
    }
}

impl Engine {
    /// The operator's commands a session took, in order: the store's, which holds every one
    /// taken (in a cluster the API node's copy of the session knows only those replayed into
    /// it at admission); without a store, the session's own. Blocking I/O.
    pub fn operator_commands(&self, session: &Session) -> Result<Vec<OperatorRecord>, StoreError> {
        match self.registry.store() {
            Some(store) => stored_operator_commands(Some(store), session),
            None => Ok(session.lock().operator.log.clone()),
        }
    }
}

/// The commands the store keeps for `session` (none without a store).
pub(crate) fn stored_operator_commands(
    store: Option<&dyn RunStore>,
    session: &Session,
) -> Result<Vec<OperatorRecord>, StoreError> {
    let Some(store) = store else { return Ok(Vec::new()) };
    store
        .load_operator_commands(&session.id)?
        .iter()
        .map(|body| records::operator_record_from_json(body))
        .collect()
}
