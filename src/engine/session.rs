//! One session: its scenario, its world between chunks, its status and its frame log.

use super::control::{ControlPort, ControlState, ControlView};
use super::durable::{Durable, RETRY_EVERY, RunRecord};
use super::errors::ControlError;
use super::log::{EndInfo, FrameLog};
use crate::lifecycle::SessionStatus;
use crate::sim::scenario::Scenario;
use crate::sim::world::{Summary, World};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant, SystemTime};
use uuid::Uuid;

/// Facts about a session fixed at admission.
#[derive(Debug, Clone)]
pub struct SessionFacts {
    /// Scenario name.
    pub scenario_name: String,
    /// Number of vehicles.
    pub n_vehicles: usize,
    /// Total steps.
    pub n_steps: u64,
    /// Integration step [s].
    pub dt_s: f64,
    /// Steps between recorded frames.
    pub record_every_steps: u64,
    /// Pace as a multiple of real time; `None`: as fast as possible.
    pub realtime_factor: Option<f64>,
    /// Memory reserved for the frame log [bytes] (admission control's estimate).
    pub reserved_bytes: usize,
}

/// Mutable state, behind one lock.
#[derive(Debug)]
pub(crate) struct Inner {
    pub status: SessionStatus,
    /// The world between chunks; `None` while a worker steps it, or after the end.
    pub world: Option<World>,
    /// Whether a worker holds the world now.
    pub on_worker: bool,
    /// Paused by a client: the scheduler parks the session instead of stepping it.
    pub paused: bool,
    /// Parked (paused and out of every queue); resuming re-queues it.
    pub parked: bool,
    pub started: Option<(SystemTime, Instant)>,
    pub finished: Option<(SystemTime, Instant)>,
    /// Instant that simulated t = 0 corresponds to, for paced sessions.
    pub pace_anchor: Option<Instant>,
    pub reason: Option<String>,
    /// The status a cancel ends the session with (`cancelled`; `interrupted` at shutdown).
    pub cancel_status: SessionStatus,
    pub summary: Option<Summary>,
    /// When the step reached was last written to the durable store.
    pub progress_written: Option<Instant>,
    /// An end the durable store could not take yet (see [`UnwrittenEnd`]).
    pub unwritten_end: Option<UnwrittenEnd>,
    /// Under external control: the controller link's state (`control.rs`).
    pub control: Option<ControlState>,
    /// The operator's commands taken, and those waiting for the worker (`operator.rs`).
    pub operator: super::OperatorState,
}

impl Inner {
    /// Whether the session has ended, its end durable or not.
    pub fn has_ended(&self) -> bool {
        self.status.is_final() || self.unwritten_end.is_some()
    }
}

/// An end that the durable store could not take (a full disk, an I/O error): kept here and
/// written again every `durable::RETRY_EVERY` until it is durable. Until then the session
/// shows the status it had, and its stream says nothing of the end: a client never sees an
/// end that a crash could undo.
#[derive(Debug)]
pub(crate) struct UnwrittenEnd {
    /// Status, reason and summary.
    pub end: EndInfo,
    /// Whether the store's disk was full at the last attempt.
    pub disk_full: bool,
}

/// A session of the registry.
#[derive(Debug)]
pub struct Session {
    /// Session id.
    pub id: Uuid,
    /// Creation order.
    pub(crate) seq: u64,
    /// The scenario as parsed.
    pub scenario: Arc<Scenario>,
    /// The scenario document exactly as submitted (JSON text).
    pub document: Arc<str>,
    /// The user who submitted it (`None` without authentication).
    pub owner: Option<String>,
    /// Facts fixed at admission.
    pub facts: SessionFacts,
    /// When the session was created.
    pub created: SystemTime,
    pub(crate) cancel_requested: AtomicBool,
    pub(crate) progress_step: AtomicU64,
    /// Whether the session occupies a running slot of the scheduler.
    pub(crate) holds_slot: AtomicBool,
    /// An operator's command waits for the worker stepping the session: it ends its chunk at
    /// the next step.
    pub(crate) operator_waiting: AtomicBool,
    pub(crate) inner: Mutex<Inner>,
    /// The frame log every client reads; `None` for an ended session whose log is only in the
    /// durable store (restored at start-up, or unloaded to free memory): see `Engine::log_of`.
    pub(crate) log: RwLock<Option<Arc<FrameLog>>>,
    /// Frames recorded, for a session whose log is not loaded.
    pub(crate) stored_frames: u64,
    /// Memory counted against the engine's budget for this session's log [bytes].
    pub(crate) reserved: AtomicUsize,
    /// Under external control: how the controller's connection is woken.
    pub(crate) control: Option<ControlPort>,
}

/// A consistent snapshot of a session for the REST API.
#[derive(Debug, Clone)]
pub struct SessionView {
    /// Session id.
    pub id: Uuid,
    /// Status now.
    pub status: SessionStatus,
    /// Whether a client paused it.
    pub paused: bool,
    /// Facts fixed at admission.
    pub facts: SessionFacts,
    /// Steps done.
    pub step: u64,
    /// Recorded frames so far.
    pub frames_recorded: u64,
    /// Creation time.
    pub created: SystemTime,
    /// Start of the first chunk.
    pub started: Option<SystemTime>,
    /// End time.
    pub finished: Option<SystemTime>,
    /// Wall time from start to end (or to now while running) [s].
    pub wall_s: Option<f64>,
    /// Why it failed or was cancelled.
    pub reason: Option<String>,
    /// The summary, once the session has ended.
    pub summary: Option<Summary>,
    /// Under external control: the controller link.
    pub control: Option<ControlView>,
}

/// What a session is from its admission on: who submitted what, when, under which id.
#[derive(Debug, Clone)]
pub(crate) struct Identity {
    /// Session id.
    pub id: Uuid,
    /// Creation order.
    pub seq: u64,
    /// When the session was created.
    pub created: SystemTime,
    /// The scenario as parsed.
    pub scenario: Arc<Scenario>,
    /// The scenario document exactly as submitted (JSON text).
    pub document: Arc<str>,
    /// The user who submitted it.
    pub owner: Option<String>,
}

/// How a session read back from the durable store ended.
#[derive(Debug)]
pub(crate) struct StoredEnd {
    /// Its status, reason and summary.
    pub end: EndInfo,
    /// Start of its run, if it started.
    pub started: Option<SystemTime>,
    /// End of its run.
    pub finished: Option<SystemTime>,
    /// Wall time of its run [s].
    pub wall_s: Option<f64>,
    /// Steps done.
    pub step: u64,
    /// Frames recorded (its log is in the store).
    pub n_frames: u64,
}

impl Session {
    /// A session admitted now, about to step `world` (which has recorded frame 0).
    pub(crate) fn new(
        identity: Identity,
        facts: SessionFacts,
        world: World,
        max_events: usize,
    ) -> Self {
        let Identity { id, seq, created, scenario, document, owner } = identity;
        let reserved = facts.reserved_bytes;
        let external = world.external().is_some();
        let operator = super::OperatorState::replayed(world.operator_log().to_vec());
        Self {
            id,
            seq,
            scenario,
            document,
            owner,
            facts,
            created,
            cancel_requested: AtomicBool::new(false),
            progress_step: AtomicU64::new(0),
            holds_slot: AtomicBool::new(false),
            operator_waiting: AtomicBool::new(false),
            inner: Mutex::new(Inner {
                status: SessionStatus::Queued,
                world: Some(world),
                on_worker: false,
                paused: false,
                parked: false,
                started: None,
                finished: None,
                pace_anchor: None,
                reason: None,
                cancel_status: SessionStatus::Cancelled,
                summary: None,
                progress_written: None,
                unwritten_end: None,
                control: external.then(|| ControlState::new(None)),
                operator,
            }),
            log: RwLock::new(Some(Arc::new(FrameLog::new(max_events)))),
            stored_frames: 0,
            reserved: AtomicUsize::new(reserved),
            control: external.then(ControlPort::new),
        }
    }

    /// An ended session read back from the durable store; its log loads on first use.
    pub(crate) fn ended(identity: Identity, facts: SessionFacts, stored: StoredEnd) -> Self {
        let Identity { id, seq, created, scenario, document, owner } = identity;
        let StoredEnd { end, started, finished, wall_s, step, n_frames } = stored;
        let finished = finished.unwrap_or(SystemTime::UNIX_EPOCH);
        // Instants for the wall time: only differences matter.
        let end_instant = Instant::now();
        let start_instant =
            end_instant.checked_sub(Duration::from_secs_f64(wall_s.unwrap_or(0.0).max(0.0)));
        Self {
            id,
            seq,
            scenario,
            document,
            owner,
            facts,
            created,
            cancel_requested: AtomicBool::new(false),
            progress_step: AtomicU64::new(step),
            holds_slot: AtomicBool::new(false),
            operator_waiting: AtomicBool::new(false),
            inner: Mutex::new(Inner {
                status: end.status,
                world: None,
                on_worker: false,
                paused: false,
                parked: false,
                started: started.zip(start_instant.or(Some(end_instant))),
                finished: Some((finished, end_instant)),
                pace_anchor: None,
                reason: end.reason,
                cancel_status: SessionStatus::Cancelled,
                summary: end.summary,
                progress_written: None,
                unwritten_end: None,
                control: None,
                operator: super::OperatorState::default(),
            }),
            log: RwLock::new(None),
            stored_frames: n_frames,
            reserved: AtomicUsize::new(0),
            control: None,
        }
    }

    /// Who submitted what, when, under which id.
    pub(crate) fn identity(&self) -> Identity {
        Identity {
            id: self.id,
            seq: self.seq,
            created: self.created,
            scenario: self.scenario.clone(),
            document: self.document.clone(),
            owner: self.owner.clone(),
        }
    }

    /// The frame log, if it is in memory (always, while the session is live).
    pub fn log(&self) -> Option<Arc<FrameLog>> {
        super::read(&self.log).clone()
    }

    pub(crate) fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Status now.
    pub fn status(&self) -> SessionStatus {
        self.lock().status
    }

    /// A snapshot for the API. A session whose end waits for the store shows as it was, with
    /// a reason that says so.
    pub fn view(&self) -> SessionView {
        let inner = self.lock();
        let wall_s = inner.started.map(|(_, t0)| match inner.finished {
            Some((_, t1)) => t1.duration_since(t0).as_secs_f64(),
            None => t0.elapsed().as_secs_f64(),
        });
        let reason = match &inner.unwritten_end {
            Some(end) => Some(format!(
                "ended `{}`; its end waits for the store, which cannot write it now{}; it is \
                 shown once it is durable",
                end.end.status.as_str(),
                if end.disk_full { " (its disk is full)" } else { "" }
            )),
            None => inner.reason.clone(),
        };
        let frames_recorded = self.log().map_or(self.stored_frames, |l| l.n_frames());
        SessionView {
            id: self.id,
            status: inner.status,
            paused: inner.paused,
            facts: self.facts.clone(),
            step: self.progress_step.load(Ordering::Relaxed),
            frames_recorded,
            created: self.created,
            started: inner.started.map(|(s, _)| s),
            finished: inner.finished.filter(|_| inner.unwritten_end.is_none()).map(|(s, _)| s),
            wall_s,
            reason,
            summary: inner.summary.clone(),
            control: Self::control_view(&inner, frames_recorded),
        }
    }

    /// Pauses the session: it keeps its place but is not stepped until resumed.
    pub(crate) fn pause(&self) -> Result<(), ControlError> {
        let mut inner = self.lock();
        if inner.has_ended() {
            return Err(ControlError::Ended);
        }
        inner.paused = true;
        Ok(())
    }

    /// Lifts a pause; a paced session keeps its pace from where it stopped.
    pub(crate) fn unpause(&self) -> Result<(), ControlError> {
        let mut inner = self.lock();
        if inner.has_ended() {
            return Err(ControlError::Ended);
        }
        if std::mem::take(&mut inner.paused) {
            inner.pace_anchor = None;
        }
        Ok(())
    }

    /// Records the end under the held lock, makes it durable (with `durable`), and closes the
    /// log: a client reads `end` only after the run is committed. If the store cannot take
    /// it, the end is kept as an [`UnwrittenEnd`] and written again later (`retry_end`).
    /// Returns whether this call ended the session (false if it had already ended).
    pub(crate) fn finish_locked(
        &self,
        inner: &mut Inner,
        end: EndInfo,
        durable: Option<&Durable>,
    ) -> bool {
        if inner.has_ended() {
            return false;
        }
        let was_queued = inner.status == SessionStatus::Queued;
        if let Inner { control: Some(c), world, .. } = &mut *inner {
            c.keep_log(world.as_ref());
            c.awaiting = None;
        }
        if let Some(port) = &self.control {
            port.next_wait();
            port.notify();
        }
        inner.world = None;
        let now = (SystemTime::now(), Instant::now());
        inner.finished = Some(now);
        if inner.started.is_none() {
            inner.started = Some(now);
        }
        if let Some(s) = &end.summary {
            self.progress_step.store(s.steps, Ordering::Relaxed);
        }
        let Some(log) = self.log() else {
            // Cannot happen: a live session's log is never unloaded.
            inner.status = end.status;
            return true;
        };
        // A queued session stopped by a shutdown stays `queued` in the store: it runs at the
        // next start.
        let keep_queued = end.status == SessionStatus::Interrupted && was_queued;
        if let Some(durable) = durable.filter(|_| !keep_queued) {
            let record = RunRecord { session: self, log: &log, inner, end: &end };
            if let Err(e) = record.write(durable.store()) {
                tracing::warn!(
                    session = %self.id,
                    "its end (`{}`) waits for the store: {e}; written again every {:?} until \
                     it is durable",
                    end.status.as_str(),
                    RETRY_EVERY
                );
                inner.unwritten_end = Some(UnwrittenEnd { end, disk_full: e.is_full() });
                durable.unwritten.add();
                return true;
            }
        }
        Self::close(inner, &log, end);
        true
    }

    /// Shows the end: status, reason, summary, and `end` in the log.
    fn close(inner: &mut Inner, log: &FrameLog, end: EndInfo) {
        inner.status = end.status;
        inner.reason = end.reason.clone();
        inner.summary = end.summary.clone();
        log.finish(end);
    }

    /// Writes an [`UnwrittenEnd`] again; once it is durable the session shows its end. Returns
    /// whether the session now has no unwritten end.
    pub(crate) fn retry_end(&self, durable: &Durable) -> bool {
        let mut inner = self.lock();
        let Some(unwritten) = inner.unwritten_end.take() else { return true };
        let log = self.log().unwrap_or_else(|| Arc::new(FrameLog::new(0)));
        let record = RunRecord { session: self, log: &log, inner: &inner, end: &unwritten.end };
        match record.write(durable.store()) {
            Ok(()) => {
                durable.unwritten.remove();
                let status = unwritten.end.status;
                tracing::info!(session = %self.id, "its end (`{}`) is written", status.as_str());
                Self::close(&mut inner, &log, unwritten.end);
                true
            }
            Err(e) => {
                inner.unwritten_end = Some(UnwrittenEnd { disk_full: e.is_full(), ..unwritten });
                false
            }
        }
    }

    /// Forgets an unwritten end (the session is deleted: there is nothing left to end).
    pub(crate) fn drop_unwritten_end(&self, durable: &Durable) {
        if self.lock().unwritten_end.take().is_some() {
            durable.unwritten.remove();
        }
    }

    /// Whether the session has an end the store has not taken yet.
    pub(crate) fn has_unwritten_end(&self) -> bool {
        self.lock().unwritten_end.is_some()
    }
}
