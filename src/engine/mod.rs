//! The simulation engine: what a session *is* — the registry of sessions and sweeps, each
//! session's frame log, admission under the memory budget, the writes through the durable
//! store — and, behind the `Executor` trait (`executor.rs`), where it *runs*: the local pool of
//! worker threads (`local/`) or a cluster's broker (`crate::cluster::Broker`). No HTTP here
//! (see `server`), and no simulation on the async runtime's threads: the pool's workers are
//! plain threads.
//!
//! Life of a session: `submit` validates the scenario, builds its `World`, records frame 0 and
//! admits it (`admission.rs`; or refuses it: queue full, memory budget spent), then hands it to
//! the executor, which steps it in chunks and appends what it records to the session's log
//! (`log.rs`), read by every client at its own pace. Its end is written to the store before the
//! log shows it (`durable.rs`).
//!
//! Map: `config.rs` (settings), `errors.rs` (refusals), `registry.rs` (the shared core),
//! `store.rs` (the session map), `session.rs`, `log.rs`, `budget.rs` (the memory budget),
//! `admission.rs`, `executor.rs` (the trait), `local/` (the pool), `followed.rs` (work that
//! runs elsewhere, fed back), `durable.rs`, `recovery.rs` (start-up), `sweep_job.rs` (a
//! sweep's state), `sweeps.rs` (sweeps' admission and control), `control.rs` (external
//! controllers: what their links do to sessions).

mod admission;
mod budget;
mod config;
mod control;
mod durable;
mod errors;
mod executor;
mod followed;
pub(crate) mod local;
mod log;
mod operator;
mod recovery;
mod registry;
mod session;
mod store;
mod sweep_job;
mod sweeps;

pub(crate) use admission::Admission;
pub use admission::estimate_log_bytes;
pub use budget::MemoryShare;
pub use config::EngineConfig;
pub(crate) use control::Controllers;
pub use control::{AttachError, ControlView};
pub use errors::{ControlError, RerunError, SubmitError, SweepError, mib};
pub(crate) use executor::{Executor, ExecutorStats, Start, StoredRunning};
pub(crate) use log::Pending;
pub use log::{EndInfo, Entry, FrameLog, LogRead};
pub use operator::{MAX_WAITING_COMMANDS, OperateError};
pub(crate) use operator::{OperatorState, operate_on, take_waiting};
pub use registry::EngineMetrics;
pub(crate) use registry::Registry;
pub(crate) use session::Identity;
pub use session::{Session, SessionFacts, SessionView};
pub(crate) use sweep_job::Work;
pub use sweep_job::{SweepJob, SweepView};

use crate::lifecycle::{SessionCounts, SessionStatus};
use crate::sim::scenario::{Scenario, ScenarioError};
use crate::store::{RunStore, StoreError};
use local::LocalPool;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, RwLock, RwLockReadGuard, RwLockWriteGuard};
use uuid::Uuid;

/// A point-in-time view of the engine for `/metrics` and `/readyz`.
#[derive(Debug, Clone, Default)]
pub struct EngineStats {
    /// Sessions in the registry, by status.
    pub by_status: SessionCounts,
    /// Sessions waiting for a slot.
    pub queue_depth: usize,
    /// Sessions ready to step, waiting for a worker.
    pub ready_depth: usize,
    /// Paced sessions asleep until their next frame.
    pub sleeping: usize,
    /// Running slots in use.
    pub slots_used: usize,
    /// Memory reserved for frame logs [bytes].
    pub reserved_bytes: usize,
    /// Sessions' ends and sweeps' batches of rows waiting for the store (this engine's).
    pub unwritten: usize,
    /// Stored rows that start-up quarantined.
    pub quarantined: usize,
}

/// The engine: cheap to clone, shared by every request handler.
#[derive(Clone)]
pub struct Engine {
    registry: Arc<Registry>,
    executor: Arc<dyn Executor>,
    /// Writes again what the store could not take.
    rewriter: Arc<durable::Rewriter>,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("config", &self.registry.config)
            .field("executor", &self.executor)
            .finish_non_exhaustive()
    }
}

impl Engine {
    /// Starts the worker pool and the timer thread, keeping sessions in memory only.
    pub fn start(config: EngineConfig) -> Self {
        let registry = Arc::new(Registry::new(config, None));
        let executor: Arc<dyn Executor> = LocalPool::start(registry.clone());
        let rewriter = durable::Rewriter::start(registry.clone(), executor.clone());
        Self { registry, executor, rewriter }
    }

    /// Starts the engine over a durable store: sessions the store holds come back (ended
    /// ones as they ended, queued ones queued again, running ones `interrupted`), and every
    /// session from now on is written through it.
    pub fn open(config: EngineConfig, durable: Arc<dyn RunStore>) -> Result<Self, StoreError> {
        Self::open_on(config, durable, |registry| LocalPool::start(registry.clone()))
    }

    /// [`Engine::open`] with the executor `executor` builds over the registry (a cluster's
    /// broker on an API node: sessions the store holds as running are then followed, not
    /// interrupted).
    pub(crate) fn open_on(
        config: EngineConfig,
        durable: Arc<dyn RunStore>,
        executor: impl FnOnce(&Arc<Registry>) -> Arc<dyn Executor>,
    ) -> Result<Self, StoreError> {
        let registry = Arc::new(Registry::new(config, Some(durable.clone())));
        let executor = executor(&registry);
        let rewriter = durable::Rewriter::start(registry.clone(), executor.clone());
        let engine = Self { registry, executor, rewriter };
        engine.recover(durable.as_ref())?;
        Ok(engine)
    }

    /// The settings in force.
    pub fn config(&self) -> &EngineConfig {
        &self.registry.config
    }

    /// The engine's counters.
    pub fn metrics(&self) -> &EngineMetrics {
        &self.registry.metrics
    }

    /// Validates `scenario`, builds its world and admits it within `share` of the memory
    /// budget; `document` is the JSON text it was parsed from, kept as submitted, and `owner`
    /// the user submitting it. With a durable store the session is committed before this
    /// returns. CPU work (validation and the world's construction) and a database write: call
    /// it off the async threads.
    pub fn submit(
        &self,
        scenario: Scenario,
        document: Arc<str>,
        owner: Option<String>,
        share: MemoryShare,
    ) -> Result<Arc<Session>, SubmitError> {
        let identity = Identity {
            id: Uuid::new_v4(),
            seq: self.registry.next_seq(),
            created: std::time::SystemTime::now(),
            scenario: Arc::new(scenario),
            document,
            owner,
        };
        self.registry.admit(identity, Admission::Submitted, share, self.executor.as_ref())
    }

    /// Runs an ended session again from the start, under the same id (determinism makes the
    /// result that of an uninterrupted run), within `share` of the memory budget. Its old log
    /// is dropped; streams opened from now on see the new run.
    pub fn rerun(&self, id: &Uuid, share: MemoryShare) -> Result<Arc<Session>, RerunError> {
        self.rerun_replaying(id, share, true)
    }

    /// [`Self::rerun`]; a session under external control replays its stored command log if
    /// `replay` (and it has one), else waits for a new controller. Blocking I/O.
    pub fn rerun_replaying(
        &self,
        id: &Uuid,
        share: MemoryShare,
        replay: bool,
    ) -> Result<Arc<Session>, RerunError> {
        let old = self.get(id).ok_or(RerunError::Control(ControlError::NotFound))?;
        if !old.status().is_final() {
            return Err(RerunError::Control(ControlError::NotEnded));
        }
        let external = matches!(old.scenario.control, crate::sim::control::Control::External(_));
        let operator = self.operator_commands(&old).map_err(|e| {
            tracing::warn!(session = %id, "could not load its operator commands: {e}");
            RerunError::Control(ControlError::Storage)
        })?;
        let log = match external && replay {
            true => self.commands(&old).map_err(|e| {
                tracing::warn!(session = %id, "could not load the command log: {e}");
                RerunError::Control(ControlError::Storage)
            })?,
            false => None,
        };
        self.registry
            .admit_replaying(
                old.identity(),
                Admission::Rerun,
                share,
                self.executor.as_ref(),
                log.map(Into::into),
                &operator,
            )
            .map_err(RerunError::Submit)
    }

    /// The frame log of a session, read back from the durable store if it is not in memory
    /// (an ended session restored at start-up, or unloaded to free memory). Blocking I/O.
    pub fn log_of(&self, session: &Session) -> Result<Arc<FrameLog>, StoreError> {
        self.registry.log_of(session)
    }

    /// Checks a scenario as `submit` would (validation and the frame log's size), without
    /// admitting it.
    pub fn check(&self, scenario: &Scenario) -> Result<(), ScenarioError> {
        self.registry.check(scenario)
    }

    /// The session with this id.
    pub fn get(&self, id: &Uuid) -> Option<Arc<Session>> {
        self.registry.get(id)
    }

    /// Every session, oldest first.
    pub fn list(&self) -> Vec<Arc<Session>> {
        self.registry.list()
    }

    /// Cancels a session (no-op if it has ended). `reason` becomes the end's reason.
    pub fn cancel(&self, id: &Uuid, reason: &str) -> Result<Arc<Session>, ControlError> {
        let session = self.get(id).ok_or(ControlError::NotFound)?;
        self.executor.stop_session(&session, SessionStatus::Cancelled, reason);
        Ok(session)
    }

    /// Pauses a session: it keeps its slot but is not stepped until resumed.
    pub fn pause(&self, id: &Uuid) -> Result<Arc<Session>, ControlError> {
        let session = self.get(id).ok_or(ControlError::NotFound)?;
        session.pause()?;
        self.executor.pause(&session);
        Ok(session)
    }

    /// Resumes a paused session; a paced one keeps its pace from where it stopped.
    pub fn resume(&self, id: &Uuid) -> Result<Arc<Session>, ControlError> {
        let session = self.get(id).ok_or(ControlError::NotFound)?;
        session.unpause()?;
        self.executor.resume(&session);
        Ok(session)
    }

    /// Cancels the session if it runs, and removes it from the registry. Clients streaming it
    /// still receive its end.
    pub fn delete(&self, id: &Uuid) -> Result<(), ControlError> {
        let session = self.get(id).ok_or(ControlError::NotFound)?;
        self.executor.stop_session(&session, SessionStatus::Cancelled, "deleted");
        if let Some(durable) = &self.registry.durable {
            durable.store().delete(id).map_err(|e| {
                tracing::warn!(session = %id, "could not delete the stored session: {e}");
                if e.is_full() { ControlError::StoreFull } else { ControlError::Storage }
            })?;
            // Deleted: an end still waiting for the store has nothing left to end.
            session.drop_unwritten_end(durable);
        }
        self.registry.remove(id);
        Ok(())
    }

    /// Counts for `/metrics` and `/readyz`.
    pub fn stats(&self) -> EngineStats {
        let ExecutorStats { queue_depth, ready_depth, sleeping, slots_used } =
            self.executor.stats();
        EngineStats {
            by_status: self.registry.counts(),
            queue_depth,
            ready_depth,
            sleeping,
            slots_used,
            reserved_bytes: self.registry.budget.reserved_bytes(),
            unwritten: self.registry.durable.as_ref().map_or(0, |d| d.unwritten.count()),
            quarantined: self.registry.quarantined.load(Ordering::Relaxed),
        }
    }

    /// Whether the durable store can take writes now (`Err` says why not; always `Ok` in
    /// memory only): its last write, a small probe write at most every
    /// [`crate::store::PROBE_EVERY`], and (SQLite) the free space left. For readiness.
    /// Blocking I/O: call it off the async threads.
    pub fn store_writable(&self) -> Result<(), StoreError> {
        self.registry.store().map_or(Ok(()), |s| s.writable())
    }

    /// Whether the engine accepts work (not shutting down, its threads alive).
    pub fn is_ready(&self) -> bool {
        !self.registry.is_closing() && self.executor.is_ready() && self.rewriter.is_alive()
    }

    /// Stops accepting sessions and stops every live one that runs here: their streams end
    /// with `end`/`cancelled` (`interrupted` with a durable store) and the reason `server
    /// shutting down`. Sessions on a worker end at its next cancel check (within one chunk).
    /// Work on a cluster's workers goes on (another API node, or this one restarted, follows
    /// it).
    pub fn begin_shutdown(&self) {
        self.registry.close();
        self.executor.begin_shutdown();
    }

    /// `begin_shutdown`, then waits (at most 2 s) for the sessions on workers to end and stops
    /// the threads.
    pub fn shutdown(&self) {
        self.begin_shutdown();
        self.executor.shutdown();
        self.rewriter.stop();
    }
}

pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

pub(crate) fn read<T>(l: &RwLock<T>) -> RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|e| e.into_inner())
}

pub(crate) fn write<T>(l: &RwLock<T>) -> RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|e| e.into_inner())
}
