//! The registry: what every part of the engine shares — the settings, the sessions this process
//! knows (with their frame logs), the durable store, the memory budget, the sweeps, the
//! counters, and whether the engine is closing. The [`Engine`](super::Engine) facade and the
//! local pool's threads hold it; it holds neither.

use super::budget::{Eviction, MemoryBudget};
use super::config::EngineConfig;
use super::durable::{self, Durable};
use super::log::{EndInfo, FrameLog};
use super::session::Session;
use super::store::{MemoryStore, SessionStore};
use super::sweeps::SweepRegistry;
use super::{estimate_log_bytes, lock, write};
use crate::lifecycle::SessionCounts;
use crate::store::{RunStore, StoreError};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use uuid::Uuid;

/// Counters the engine keeps for `/metrics`.
#[derive(Debug, Default)]
pub struct EngineMetrics {
    /// Integration steps taken, all sessions.
    pub steps: AtomicU64,
    /// Vehicle-steps taken (steps × vehicles).
    pub vehicle_steps: AtomicU64,
    /// Frames recorded into logs.
    pub frames_recorded: AtomicU64,
    /// Sessions admitted.
    pub sessions_created: AtomicU64,
    /// Submissions refused because the queue was full.
    pub rejected_queue_full: AtomicU64,
    /// Submissions refused because the memory budget was spent.
    pub rejected_memory: AtomicU64,
    /// Submissions refused because their owner's share of the memory budget was spent.
    pub rejected_user_memory: AtomicU64,
    /// Submissions refused as invalid.
    pub rejected_invalid: AtomicU64,
}

/// The engine's shared core (see the module's documentation).
pub(crate) struct Registry {
    /// The settings in force.
    pub config: EngineConfig,
    /// The sessions this process knows, live and ended.
    pub sessions: Box<dyn SessionStore>,
    /// Where sessions and sweeps outlive the process; `None`: in memory only.
    pub durable: Option<Durable>,
    /// Memory reserved for frame logs; its lock serializes admission.
    pub budget: MemoryBudget,
    /// The sweeps this process knows.
    pub sweeps: SweepRegistry,
    /// Counters for `/metrics`.
    pub metrics: EngineMetrics,
    /// Stored rows that start-up quarantined.
    pub quarantined: AtomicUsize,
    /// Set once the engine stops admitting (shutdown).
    closing: AtomicBool,
    next_seq: AtomicU64,
    /// Held while an ended session's log is read back from the store: concurrent readers of
    /// a run not in memory load it once, and loads never pile up in memory.
    log_loads: Mutex<()>,
}

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registry")
            .field("sessions", &self.sessions.len())
            .field("durable", &self.durable.is_some())
            .finish_non_exhaustive()
    }
}

impl Registry {
    /// An empty registry writing through `durable` (if any).
    pub fn new(config: EngineConfig, durable: Option<Arc<dyn RunStore>>) -> Self {
        // With a store an ended run is there: only its log need leave memory.
        let eviction = if durable.is_some() { Eviction::Log } else { Eviction::Session };
        Self {
            budget: MemoryBudget::new(&config, eviction),
            config,
            sessions: Box::new(MemoryStore::default()),
            durable: durable.map(Durable::new),
            sweeps: SweepRegistry::default(),
            metrics: EngineMetrics::default(),
            quarantined: AtomicUsize::new(0),
            closing: AtomicBool::new(false),
            next_seq: AtomicU64::new(0),
            log_loads: Mutex::new(()),
        }
    }

    /// The durable store, if any.
    pub fn store(&self) -> Option<&dyn RunStore> {
        self.durable.as_ref().map(Durable::store)
    }

    /// The durable store, shared (`None`: memory only).
    pub fn shared_store(&self) -> Option<Arc<dyn RunStore>> {
        self.durable.as_ref().map(Durable::shared_store)
    }

    /// The creation order of the next session.
    pub fn next_seq(&self) -> u64 {
        self.next_seq.fetch_add(1, Ordering::Relaxed)
    }

    /// Sessions created from now on come after `seq - 1` (the stored ones, at start-up).
    pub fn start_seq_at(&self, seq: u64) {
        self.next_seq.store(seq, Ordering::Relaxed);
    }

    /// No more admissions.
    pub fn close(&self) {
        self.closing.store(true, Ordering::Relaxed);
    }

    /// Whether admissions have stopped.
    pub fn is_closing(&self) -> bool {
        self.closing.load(Ordering::Relaxed)
    }

    /// The session with this id.
    pub fn get(&self, id: &Uuid) -> Option<Arc<Session>> {
        self.sessions.get(id)
    }

    /// Every session, oldest first.
    pub fn list(&self) -> Vec<Arc<Session>> {
        self.sessions.list()
    }

    /// Sessions by status now.
    pub fn counts(&self) -> SessionCounts {
        let mut counts = SessionCounts::default();
        for s in self.sessions.list() {
            counts.add(s.status());
        }
        counts
    }

    /// Removes a session from the registry (leaving the store alone) and gives back its part
    /// of the memory budget.
    pub fn remove(&self, id: &Uuid) -> Option<Arc<Session>> {
        let mut budget = self.budget.lock();
        let session = self.sessions.remove(id)?;
        budget.release(&session);
        Some(session)
    }

    /// Deletes the oldest ended runs beyond the store's retention caps (registry included).
    pub fn enforce_retention(&self) {
        let Some(store) = self.store() else { return };
        match store.enforce_retention(self.config.retain_runs, self.config.retain_bytes) {
            Ok(ids) => {
                let mut budget = self.budget.lock();
                for id in ids {
                    if let Some(s) = self.sessions.remove(&id) {
                        budget.release(&s);
                    }
                }
            }
            Err(e) => tracing::error!("retention: {e}"),
        }
    }

    /// The frame log of a session, read back from the durable store if it is not in memory
    /// (an ended session restored at start-up, or unloaded to free memory). Blocking I/O.
    pub fn log_of(&self, session: &Session) -> Result<Arc<FrameLog>, StoreError> {
        if let Some(log) = session.log() {
            return Ok(log);
        }
        let Some(store) = self.store() else {
            return Err(StoreError::Corrupt("a session without its log".into()));
        };
        let _loading = lock(&self.log_loads);
        if let Some(log) = session.log() {
            return Ok(log); // loaded while this reader waited
        }
        let end = {
            let inner = session.lock();
            EndInfo {
                status: inner.status,
                reason: inner.reason.clone(),
                summary: inner.summary.clone(),
            }
        };
        let log = Arc::new(durable::load_log(store, session, end)?);
        let mut slot = write(&session.log);
        if let Some(loaded) = slot.as_ref() {
            return Ok(loaded.clone()); // another reader loaded it first
        }
        *slot = Some(log.clone());
        drop(slot);
        let facts = &session.facts;
        let bytes = estimate_log_bytes(facts.n_steps, facts.record_every_steps, facts.n_vehicles);
        let mut budget = self.budget.lock();
        let total = budget.total();
        budget.evict_for(self.sessions.as_ref(), bytes, total);
        session.reserved.store(bytes, Ordering::Relaxed);
        budget.take(session);
        Ok(log)
    }
}
