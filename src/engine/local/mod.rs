//! The local pool: sessions and variants run on this process's worker threads. Admitted
//! sessions wait for one of `max_running` slots (`queued`), then go round a FIFO: a worker
//! takes one, steps one chunk (`stepping.rs`) and puts it back, or, if paced and ahead of its
//! pace, in the timer (`timer.rs`) until its next frame is due. A worker with no session ready
//! runs a sweep's variant (`variants.rs`). The threads are plain threads: nothing here runs on
//! the async runtime.
//!
//! The pool is the embedded server's [`Executor`]; a cluster worker uses it directly, over a
//! registry of its own.

mod scheduler;
mod stepping;
mod timer;
mod variants;

pub(crate) use variants::{VariantEnd, run_variant};

use super::executor::{Executor, ExecutorStats, Start, StoredRunning};
use super::lock;
use super::log::EndInfo;
use super::registry::Registry;
use super::session::Session;
use super::sweep_job::SweepJob;
use crate::lifecycle::SessionStatus;
use crate::sim::world::World;
use crate::store::{StoreError, StoredSession, StoredSweep};
use scheduler::{Job, Scheduler};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use uuid::Uuid;

/// Longest `shutdown` waits for the sessions on workers to end.
const SHUTDOWN_WAIT: Duration = Duration::from_secs(2);

/// Worker threads and a timer thread over a registry.
pub(crate) struct LocalPool {
    registry: Arc<Registry>,
    scheduler: Scheduler,
    threads: Mutex<Vec<JoinHandle<()>>>,
}

impl std::fmt::Debug for LocalPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocalPool").field("workers", &lock(&self.threads).len()).finish()
    }
}

impl LocalPool {
    /// Starts `registry.config.workers` worker threads and the timer thread.
    pub fn start(registry: Arc<Registry>) -> Arc<Self> {
        let workers = registry.config.workers.max(1);
        let pool = Arc::new(Self {
            scheduler: Scheduler::new(registry.config.max_running.max(1)),
            registry,
            threads: Mutex::new(Vec::new()),
        });
        let mut threads = Vec::with_capacity(workers + 1);
        for i in 0..workers {
            let pool = pool.clone();
            let handle = std::thread::Builder::new()
                .name(format!("shoal-worker-{i}"))
                .spawn(move || pool.work())
                .expect("spawn a worker thread");
            threads.push(handle);
        }
        let timer = pool.clone();
        threads.push(
            std::thread::Builder::new()
                .name("shoal-timer".into())
                .spawn(move || timer.scheduler.timer.run(&timer.scheduler))
                .expect("spawn the timer thread"),
        );
        *lock(&pool.threads) = threads;
        pool
    }

    /// One worker thread: steps sessions (and variants when no session is ready) until shut
    /// down.
    fn work(&self) {
        while let Some(job) = self.scheduler.next_job() {
            match job {
                Job::Session(session) => stepping::step_session(self, session),
                Job::Variant(sweep, work, claim) => variants::run_claimed(self, sweep, work, claim),
            }
        }
    }

    /// Stops every live session of the registry with `status` and `reason`.
    pub fn stop_all(&self, status: SessionStatus, reason: &str) {
        for s in self.registry.list() {
            self.stop_session(&s, status, reason);
        }
    }
}

impl Executor for LocalPool {
    fn start_session(&self, session: &Arc<Session>, _start: Start) -> Result<(), String> {
        // Whatever ran before under this id is gone: the session runs from its world here.
        let mut sched = self.scheduler.lock();
        self.scheduler.admit(&mut sched, session.clone());
        Ok(())
    }

    fn stop_session(&self, session: &Arc<Session>, status: SessionStatus, reason: &str) {
        session.cancel_requested.store(true, Ordering::Relaxed);
        let mut inner = session.lock();
        if inner.has_ended() {
            return;
        }
        if inner.on_worker {
            // The worker sees the flag at its next check and ends the session so.
            inner.reason = Some(reason.to_string());
            inner.cancel_status = status;
            return;
        }
        let summary = inner.world.as_ref().map(World::summary);
        let was_queued = inner.status == SessionStatus::Queued;
        // A session waiting for its controller is in the timer only (its entry goes stale).
        let was_waiting = inner.control.as_ref().is_some_and(|c| c.awaiting.is_some());
        let was_parked = std::mem::take(&mut inner.parked) || was_waiting;
        let end = EndInfo { status, reason: Some(reason.to_string()), summary };
        session.finish_locked(&mut inner, end, self.registry.durable.as_ref());
        drop(inner);
        if was_queued {
            self.scheduler.lock().waiting.retain(|s| !Arc::ptr_eq(s, session));
        }
        if was_parked {
            self.scheduler.release_slot(session);
        }
        // Otherwise it is in the ready FIFO or the timer: its slot is freed when it surfaces.
    }

    fn pause(&self, _session: &Arc<Session>) {
        // A worker parks it at its next turn.
    }

    fn resume(&self, session: &Arc<Session>) {
        let was_parked = std::mem::take(&mut session.lock().parked);
        if was_parked {
            self.scheduler.make_ready(session.clone());
        }
    }

    fn start_sweep(&self, job: &Arc<SweepJob>, _start: Start) -> Result<(), String> {
        // A restored sweep carries on with the variants it has no row for.
        self.scheduler.offer_sweep(job.clone());
        Ok(())
    }

    fn sweep_unblocked(&self, job: &Arc<SweepJob>) {
        self.scheduler.offer_sweep(job.clone());
    }

    fn cancel_sweep(&self, _id: &Uuid) {
        // The sweep's flag is up: no variant is handed out, running ones stop within a chunk.
    }

    fn stored_running(&self) -> StoredRunning {
        StoredRunning::Interrupted
    }

    fn session_elsewhere(&self, _id: &Uuid) -> Result<Option<StoredSession>, StoreError> {
        Ok(None)
    }

    fn sweep_elsewhere(&self, _id: &Uuid) -> Result<Option<StoredSweep>, StoreError> {
        Ok(None)
    }

    fn begin_shutdown(&self) {
        // Stored: running sessions become `interrupted` (re-runnable), queued ones stay queued
        // in the store and run at the next start. In memory only they are cancelled.
        let status = if self.registry.durable.is_some() {
            SessionStatus::Interrupted
        } else {
            SessionStatus::Cancelled
        };
        self.stop_all(status, "server shutting down");
    }

    fn shutdown(&self) {
        let deadline = Instant::now() + SHUTDOWN_WAIT;
        while Instant::now() < deadline
            && self.registry.list().iter().any(|s| !s.status().is_final())
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.scheduler.shutdown();
        let threads = std::mem::take(&mut *lock(&self.threads));
        for t in threads {
            let _ = t.join();
        }
    }

    fn is_ready(&self) -> bool {
        !self.scheduler.lock().shutdown && lock(&self.threads).iter().all(|t| !t.is_finished())
    }

    fn stats(&self) -> ExecutorStats {
        let sched = self.scheduler.lock();
        let stats = ExecutorStats {
            queue_depth: sched.waiting.len(),
            ready_depth: sched.ready.len(),
            sleeping: 0,
            slots_used: sched.slots_used,
        };
        drop(sched);
        ExecutorStats { sleeping: self.scheduler.timer.len(), ..stats }
    }

    fn command_taken(&self, session: &Arc<Session>) {
        self.scheduler.make_ready(session.clone());
    }

    fn restart_wait(&self, session: &Arc<Session>, due: std::time::Instant) {
        if let Some(port) = &session.control {
            let wait = port.next_wait();
            self.scheduler.timer.schedule_deadline(due, session.clone(), wait);
        }
    }
}
