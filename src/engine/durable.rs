//! The engine's side of the durable store: the store with the count of writes it could not take
//! yet, what a session writes at its end, how an ended session's log is read back when a client
//! opens it, and the thread that writes again what the store could not take (a full disk).

use super::executor::Executor;
use super::log::{EndInfo, FrameLog};
use super::registry::Registry;
use super::session::{Inner, Session};
use crate::lifecycle::unix_s;
use crate::store::{RunEnd, RunStore, StoreError, codec, records};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// How often what the store could not take (sessions' ends, sweeps' rows) is written again.
pub(crate) const RETRY_EVERY: Duration = Duration::from_secs(1);

/// Largest raw (decompressed) trajectory a stored blob may expand to [bytes]: far above what
/// admission lets a session record (`max_session_log_bytes`), so that only a corrupt blob hits it.
const MAX_RAW_TRAJECTORY_BYTES: usize = 4 << 30;

/// Where an engine's sessions outlive the process, and what waits to be written there.
#[derive(Debug)]
pub(crate) struct Durable {
    store: Arc<dyn RunStore>,
    /// Sessions' ends and sweeps' batches of rows of this engine waiting to be written again.
    pub unwritten: Unwritten,
}

impl Durable {
    /// Writes through `store`.
    pub fn new(store: Arc<dyn RunStore>) -> Self {
        Self { store, unwritten: Unwritten::default() }
    }

    /// The store.
    pub fn store(&self) -> &dyn RunStore {
        self.store.as_ref()
    }

    /// The store, shared.
    pub fn shared_store(&self) -> Arc<dyn RunStore> {
        self.store.clone()
    }
}

/// A count of writes the store could not take yet: while it is 0 the writer thread looks at
/// nothing.
#[derive(Debug, Default)]
pub(crate) struct Unwritten(AtomicUsize);

impl Unwritten {
    /// One more write waits (a session's end, or a sweep's first unwritten row).
    pub fn add(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }

    /// One write is done (or dropped: its session or sweep is gone).
    pub fn remove(&self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }

    /// Writes waiting now.
    pub fn count(&self) -> usize {
        self.0.load(Ordering::Relaxed)
    }
}

/// A session's end as it is written to the store.
pub(crate) struct RunRecord<'a> {
    pub session: &'a Session,
    pub log: &'a FrameLog,
    pub inner: &'a Inner,
    pub end: &'a EndInfo,
}

impl RunRecord<'_> {
    /// Encodes the run and commits it.
    pub fn write(&self, store: &dyn RunStore) -> Result<(), StoreError> {
        let frames = self.log.frames();
        let events = self.log.events();
        let summary_json = self.end.summary.as_ref().map(records::summary_json);
        let started = self.inner.started;
        let finished = self.inner.finished;
        let end = RunEnd {
            status: self.end.status,
            reason: self.end.reason.as_deref(),
            step: self.session.progress_step.load(Ordering::Relaxed),
            started_unix_s: started.map(|(t, _)| unix_s(t)),
            finished_unix_s: finished.map_or(0.0, |(t, _)| unix_s(t)),
            wall_s: started
                .zip(finished)
                .map(|((_, t0), (_, t1))| t1.saturating_duration_since(t0).as_secs_f64()),
            summary_json,
            events_json: records::events_json(events.iter().map(|e| e.as_ref())),
            events_dropped: self.log.events_dropped(),
            n_frames: frames.len() as u64,
            trajectory: codec::encode(&frames),
            commands_json: Session::commands_json(self.inner),
        };
        store.finish(&self.session.id, &end)
    }
}

impl Session {
    /// Writes this ended session's run (status, summary, events, trajectory) to `store`: for a
    /// cluster worker, whose registry keeps nothing once the run is stored.
    pub(crate) fn write_run(&self, store: &dyn RunStore) -> Result<(), StoreError> {
        let log = self.log().ok_or_else(|| StoreError::Corrupt("a run without its log".into()))?;
        let inner = self.lock();
        let end = EndInfo {
            status: inner.status,
            reason: inner.reason.clone(),
            summary: inner.summary.clone(),
        };
        RunRecord { session: self, log: &log, inner: &inner, end: &end }.write(store)
    }
}

/// Reads an ended session's log back from the store.
pub(crate) fn load_log(
    store: &dyn RunStore,
    session: &Session,
    end: EndInfo,
) -> Result<FrameLog, StoreError> {
    let Some(run) = store.load_run(&session.id)? else {
        // Ended without a stored run (interrupted by a crash): an empty, ended log.
        return Ok(FrameLog::ended(Vec::new(), Vec::new(), 0, end));
    };
    let frames = codec::decode(&run.trajectory, MAX_RAW_TRAJECTORY_BYTES)?;
    let events = records::events_from_json(&run.events_json)?;
    Ok(FrameLog::ended(frames, events, run.events_dropped, end))
}

/// The writer thread and its stop signal.
#[derive(Debug, Default)]
pub(crate) struct Rewriter {
    stopped: Mutex<bool>,
    cv: Condvar,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Rewriter {
    /// Starts the writer thread of `registry` (if it has a durable store): every
    /// `RETRY_EVERY` it writes again the sessions' ends and sweeps' rows that the store could
    /// not take, until it is stopped; a sweep whose rows are all written goes back to
    /// `executor`.
    pub fn start(registry: Arc<Registry>, executor: Arc<dyn Executor>) -> Arc<Self> {
        let rewriter = Arc::new(Self::default());
        if registry.durable.is_some() {
            let me = rewriter.clone();
            let handle = std::thread::Builder::new()
                .name("shoal-rewriter".into())
                .spawn(move || me.run(&registry, executor.as_ref()))
                .expect("spawn the store's rewriter thread");
            *super::lock(&rewriter.thread) = Some(handle);
        }
        rewriter
    }

    /// Whether the thread (if any) is alive.
    pub fn is_alive(&self) -> bool {
        super::lock(&self.thread).as_ref().is_none_or(|t| !t.is_finished())
    }

    /// Stops the writer thread (at shutdown, after the last ends were attempted) and waits
    /// for it.
    pub fn stop(&self) {
        *super::lock(&self.stopped) = true;
        self.cv.notify_all();
        if let Some(thread) = super::lock(&self.thread).take() {
            let _ = thread.join();
        }
    }

    /// Waits `RETRY_EVERY`; false once stopped.
    fn wait(&self) -> bool {
        let stopped = super::lock(&self.stopped);
        let (stopped, _) = self
            .cv
            .wait_timeout_while(stopped, RETRY_EVERY, |s| !*s)
            .unwrap_or_else(|e| e.into_inner());
        !*stopped
    }

    fn run(&self, registry: &Registry, executor: &dyn Executor) {
        let Some(durable) = registry.durable.as_ref() else { return };
        while self.wait() {
            if durable.unwritten.count() == 0 {
                continue;
            }
            let mut ended = false;
            for session in registry.sessions.list() {
                if session.has_unwritten_end() && session.retry_end(durable) {
                    ended = true;
                }
            }
            for job in registry.write_unwritten_rows() {
                executor.sweep_unblocked(&job);
            }
            if ended {
                registry.enforce_retention();
            }
        }
    }
}
