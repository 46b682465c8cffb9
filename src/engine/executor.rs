//! Where sessions and sweeps' variants run. The engine keeps what a session *is* (the registry,
//! frame logs, admission, the memory budget, durable writes); an [`Executor`] says where it
//! *runs*. Two implement it: the local pool (`local/`, worker threads of this process) and a
//! cluster's broker (`crate::cluster::Broker`, workers elsewhere, whose frames, ends and rows
//! come back through `followed.rs`). Neither holds the engine: each holds the shared
//! [`Registry`](super::Registry) at most, so there is no reference cycle.

use super::operator::OperateError;
use super::session::Session;
use super::sweep_job::SweepJob;
use crate::lifecycle::SessionStatus;
use crate::sim::world::{OperatorCommand, OperatorRecord};
use crate::store::{StoreError, StoredSession, StoredSweep};
use std::sync::Arc;
use uuid::Uuid;

/// How work comes to an executor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Start {
    /// Admitted now, or queued in the store from before this process: run it.
    New,
    /// A session that ran before under this id (`POST .../rerun`): what is left of the old
    /// run is dropped first.
    Rerun,
    /// Started before this process knew it — running on a cluster's worker, admitted by
    /// another API node, a sweep restored at start-up —: carry on with it. The local pool
    /// runs what is left; the broker follows it without publishing it again.
    Follow,
}

/// What a session the store holds as `running` is when an engine starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StoredRunning {
    /// It ran in this process, which stopped: it ends `interrupted` (re-runnable).
    Interrupted,
    /// It runs on a worker still: it is followed, like a queued one.
    Followed,
}

/// An executor's queues, for `/metrics` and `/readyz`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct ExecutorStats {
    /// Sessions waiting for a running slot.
    pub queue_depth: usize,
    /// Sessions ready to step, waiting for a worker thread.
    pub ready_depth: usize,
    /// Paced sessions asleep until their next frame.
    pub sleeping: usize,
    /// Running slots in use.
    pub slots_used: usize,
}

/// Where sessions and variants run. Calls may block on I/O (the broker's): the engine makes
/// them off the async threads, except `pause` and `resume`, which never block.
pub(crate) trait Executor: Send + Sync + std::fmt::Debug {
    /// Runs an admitted session (stored already, with a durable store). Called under the
    /// admission lock, so that what `stats` counts as queued is exact. `Err` says why it could
    /// not (the broker unreachable); the engine then ends the session `failed`.
    fn start_session(&self, session: &Arc<Session>, start: Start) -> Result<(), String>;

    /// Ends a live session with `status` (`cancelled`, or `interrupted` at shutdown) and
    /// `reason`: at once if nothing steps it now, else where it runs, within a chunk.
    fn stop_session(&self, session: &Arc<Session>, status: SessionStatus, reason: &str);

    /// The session was paused (its flag is set): tell whoever steps it.
    fn pause(&self, session: &Arc<Session>);

    /// The session's pause was lifted: step it again.
    fn resume(&self, session: &Arc<Session>);

    /// Runs an admitted sweep's variants (stored already, with a durable store).
    fn start_sweep(&self, job: &Arc<SweepJob>, start: Start) -> Result<(), String>;

    /// A sweep whose variants were held back (its rows waited for the store) may run on.
    fn sweep_unblocked(&self, job: &Arc<SweepJob>);

    /// Drops a cancelled sweep's variants not yet started and stops those running.
    fn cancel_sweep(&self, id: &Uuid);

    /// What a session the store holds as `running` is at start-up.
    fn stored_running(&self) -> StoredRunning;

    /// A session not in the registry that another node admitted to a store shared with it
    /// (a cluster's API nodes), to be followed from here on. Blocking I/O; `Ok(None)` where
    /// the registry holds every session there is (the local pool).
    fn session_elsewhere(&self, id: &Uuid) -> Result<Option<StoredSession>, StoreError>;

    /// A sweep another node admitted, as [`Executor::session_elsewhere`].
    fn sweep_elsewhere(&self, id: &Uuid) -> Result<Option<StoredSweep>, StoreError>;

    /// The engine stops admitting: stop what runs here (not what runs elsewhere).
    fn begin_shutdown(&self);

    /// After `begin_shutdown`: waits (a little) for what runs here to end, and stops the
    /// threads.
    fn shutdown(&self);

    /// Whether work can run (the threads alive).
    fn is_ready(&self) -> bool;

    /// The queues now.
    fn stats(&self) -> ExecutorStats;

    /// A waiting session's command was taken (`Controllers::supply`): step it on. Never
    /// blocks.
    fn command_taken(&self, session: &Arc<Session>);

    /// A controller attached while `session` waits: its wait restarts with deadline `due`
    /// (the attach timeout gives way to the command timeout). Never blocks.
    fn restart_wait(&self, session: &Arc<Session>, due: std::time::Instant);

    /// An operator's command for `session` where it runs elsewhere (a cluster's worker):
    /// `None` where the engine's own world takes it (the local pool). Blocking.
    fn relay_operator(
        &self,
        _session: &Arc<Session>,
        _command: &OperatorCommand,
        _at_s: Option<f64>,
    ) -> Option<Result<OperatorRecord, OperateError>> {
        None
    }
}
