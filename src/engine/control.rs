//! External controllers (`control.kind = "external"`). When the world wants a command the
//! worker stops the chunk before recording the frame (`ChunkEnd::AwaitCommand`) and the
//! session *waits*: it keeps its running slot but sits on no worker and in no queue, only in
//! the timer, which holds its deadline (now + `timeout_s`). The controller attached over
//! `GET /sessions/{id}/control` is woken (`ControlPort::changed`), reads the observation
//! ([`Controllers::pending_observation`]) and answers; [`Controllers::supply`] takes the command
//! under the session's lock (pure and cheap, no store), records the frame and the step's events
//! as the chunk would have, and makes the session ready. At the deadline a worker holds the
//! command (`on_timeout: hold`) or ends the session `failed`. A rerun of an ended session
//! replays its command log (kept in the store with its end) instead of waiting.

use super::Engine;
use super::errors::ControlError;
use super::executor::Executor;
use super::log::Pending;
use super::registry::Registry;
use super::session::{Inner, Session};
use crate::lifecycle::SessionStatus;
use crate::sim::control::{CommandError, VehicleCommand};
use crate::sim::world::{CommandRecord, Event, Observation, World};
use crate::store::{StoreError, records};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// The session's side of its controller link; present only under external control.
#[derive(Debug)]
pub(crate) struct ControlPort {
    /// Bumped when a command falls due: the controller's connection waits on it.
    changed: watch::Sender<u64>,
    /// Bumped when a wait starts or ends: a timer entry of an earlier wait is stale.
    pub wait_seq: AtomicU64,
}

impl ControlPort {
    pub fn new() -> Self {
        Self { changed: watch::Sender::new(0), wait_seq: AtomicU64::new(0) }
    }

    /// Wakes the controller's connection.
    pub fn notify(&self) {
        self.changed.send_modify(|v| *v += 1);
    }

    /// A new wait's sequence number (the old one's timer entry is stale from now on).
    pub fn next_wait(&self) -> u64 {
        self.wait_seq.fetch_add(1, Ordering::Relaxed) + 1
    }
}

/// A command due: for which step, until when.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Awaiting {
    pub step: u64,
    pub deadline: Instant,
}

/// A command log fed back in place of a controller (a rerun's replay).
#[derive(Debug, Clone)]
pub(crate) struct Replay {
    pub records: Arc<[CommandRecord]>,
    pub next: usize,
}

/// What a chunk needs of the control state while the world is on a worker.
#[derive(Debug, Default)]
pub(crate) struct ChunkControl {
    /// Events of the step that made the command due (recorded after its frame).
    pub step_events: Vec<Event>,
    pub replay: Option<Replay>,
}

/// The mutable control state, in the session's `Inner`.
#[derive(Debug, Default)]
pub(crate) struct ControlState {
    /// A controller's connection is open.
    pub attached: bool,
    /// A controller attached at least once.
    pub ever_attached: bool,
    /// The command due, while the session waits.
    pub awaiting: Option<Awaiting>,
    pub chunk: ChunkControl,
    /// The command log, kept at the end for the store.
    pub final_log: Option<Arc<[CommandRecord]>>,
    /// Cluster mode, on the API node: the session runs on a worker and its controller's
    /// exchange is relayed (`cluster::controllers`); the view is the relay's.
    pub relayed: bool,
}

/// The control part of a session's view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlView {
    /// A controller is connected.
    pub attached: bool,
    /// The session waits for a command.
    pub waiting: bool,
    /// The step the command is due for, while waiting.
    pub step: Option<u64>,
    /// The session replays a stored command log (no controller needed).
    pub replay: bool,
}

/// Why a controller could not attach.
#[derive(Debug, thiserror::Error)]
pub enum AttachError {
    /// No such session, or it has ended.
    #[error(transparent)]
    Control(ControlError),
    /// The session is not under external control, or replays a command log.
    #[error("{0}")]
    NotExternal(&'static str),
    /// A controller is attached already.
    #[error("a controller is attached to this session already")]
    AlreadyAttached,
}

/// Records what taking (or holding, or replaying) a command made of the step: its frame if it
/// is recorded, the step's own events, then the command's.
pub(crate) fn record_taken(world: &World, step_events: &mut Vec<Event>, out: &mut Vec<Pending>) {
    if world.is_record_step() {
        out.push(Pending::Frame(world.frame().clone()));
    }
    out.extend(step_events.drain(..).map(Pending::Event));
    out.extend(world.events().iter().cloned().map(Pending::Event));
}

/// Feeds the next replayed command to `world`; `Err`: the end's reason.
pub(crate) fn replay_next(world: &mut World, replay: &mut Replay) -> Result<(), String> {
    let step = world.frame().step;
    let Some(record) = replay.records.get(replay.next) else {
        return Err(format!("replay: the command log has no command for step {step}"));
    };
    world.replay_command(record).map_err(|e| format!("replay: {e}"))?;
    replay.next += 1;
    Ok(())
}

impl ControlState {
    /// The state of a session about to step `world`, replaying `replay` if given.
    pub fn new(replay: Option<Arc<[CommandRecord]>>) -> Self {
        let replay = replay.map(|records| Replay { records, next: 0 });
        Self { chunk: ChunkControl { replay, ..ChunkControl::default() }, ..Self::default() }
    }

    /// Keeps the world's command log for the end's record (before the world is dropped).
    pub fn keep_log(&mut self, world: Option<&World>) {
        if let Some(w) = world {
            self.final_log = Some(w.command_log().into());
        }
    }
}

impl Session {
    /// The control part of the view (`None`: not under external control); `frames` in the
    /// session's log so far.
    pub(crate) fn control_view(inner: &Inner, frames: u64) -> Option<ControlView> {
        inner.control.as_ref().map(|c| {
            let replay = c.chunk.replay.is_some();
            // Relayed and running, with no frame yet (frame 0 follows the first command) and
            // no controller through this node: the worker holds step 0 for a controller.
            let first = c.relayed
                && !c.ever_attached
                && !replay
                && frames == 0
                && inner.status == crate::lifecycle::SessionStatus::Running;
            let step = c.awaiting.map(|a| a.step).or(first.then_some(0));
            ControlView { attached: c.attached, waiting: step.is_some(), step, replay }
        })
    }

    /// Cluster mode, on the API node: this session's controller, if any, is relayed to the
    /// worker running it (its view follows the relay: [`Self::set_relayed_attached`],
    /// [`Self::set_relayed_awaiting`]).
    pub(crate) fn mark_relayed(&self) {
        if let Some(c) = self.lock().control.as_mut() {
            c.relayed = true;
        }
    }

    /// Cluster mode, on the API node: a controller is (or is no longer) linked to the worker
    /// running the session (the view's `control.attached`).
    pub(crate) fn set_relayed_attached(&self, attached: bool) {
        if let Some(c) = self.lock().control.as_mut() {
            c.attached = attached;
            c.ever_attached |= attached;
            if !attached {
                c.awaiting = None;
            }
        }
    }

    /// Cluster mode, on the API node: the relayed controller was sent the observation of
    /// `step` and owes its command (`Some`), or its command was taken (`None`). The deadline
    /// is the worker's; here it only fills the view.
    pub(crate) fn set_relayed_awaiting(&self, step: Option<u64>) {
        if let Some(c) = self.lock().control.as_mut() {
            c.awaiting = step.map(|step| Awaiting { step, deadline: Instant::now() });
        }
    }

    /// Whether it replays a stored command log (a rerun) instead of waiting for a controller.
    pub(crate) fn replays(&self) -> bool {
        self.lock().control.as_ref().is_some_and(|c| c.chunk.replay.is_some())
    }

    /// Wakes on every command due (`None`: not under external control).
    pub fn control_changes(&self) -> Option<watch::Receiver<u64>> {
        self.control.as_ref().map(|p| p.changed.subscribe())
    }

    /// The command log kept at the end, as the store keeps it.
    pub(crate) fn commands_json(inner: &Inner) -> Option<String> {
        let c = inner.control.as_ref()?;
        Some(records::commands_json(c.final_log.as_deref().unwrap_or(&[])))
    }
}

/// What a controller's link does to a session: the engine's, or a cluster worker's over its
/// own registry and pool. Cheap to clone.
#[derive(Clone, Debug)]
pub(crate) struct Controllers {
    registry: Arc<Registry>,
    executor: Arc<dyn Executor>,
}

impl Controllers {
    /// The link of sessions that `executor` steps over `registry`.
    pub fn new(registry: Arc<Registry>, executor: Arc<dyn Executor>) -> Self {
        Self { registry, executor }
    }

    /// Attaches a controller to a live session under external control. No store.
    pub fn attach(&self, session: &Arc<Session>) -> Result<(), AttachError> {
        let mut inner = session.lock();
        if inner.has_ended() {
            return Err(AttachError::Control(ControlError::Ended));
        }
        let Some(c) = inner.control.as_mut() else {
            return Err(AttachError::NotExternal("this session is not under external control"));
        };
        if c.chunk.replay.is_some() {
            return Err(AttachError::NotExternal("this session replays a stored command log"));
        }
        if c.attached {
            return Err(AttachError::AlreadyAttached);
        }
        c.attached = true;
        let first = !std::mem::replace(&mut c.ever_attached, true);
        // Waiting for this attach (under `attach_timeout_s`): the command timeout runs from now.
        let timeout_s = inner.world.as_ref().and_then(World::external).map(|e| e.timeout_s);
        let restarted = match (inner.control.as_mut().and_then(|c| c.awaiting.as_mut()), timeout_s)
        {
            (Some(due), Some(t)) if first => {
                let timeout = Duration::try_from_secs_f64(t).unwrap_or(Duration::MAX);
                due.deadline = Instant::now().checked_add(timeout).unwrap_or(due.deadline);
                Some(due.deadline)
            }
            _ => None,
        };
        drop(inner);
        if let Some(deadline) = restarted {
            self.executor.restart_wait(session, deadline);
        }
        Ok(())
    }

    /// The controller's connection closed: a session still live ends `failed`. Writes the end
    /// through the store: call it off the async threads.
    pub fn detach(&self, session: &Arc<Session>) {
        let mut inner = session.lock();
        let Some(c) = inner.control.as_mut() else { return };
        c.attached = false;
        if inner.has_ended() {
            return;
        }
        let step = session.progress_step.load(Ordering::Relaxed);
        drop(inner);
        let reason = format!("external controller disconnected at step {step}");
        self.executor.stop_session(session, SessionStatus::Failed, &reason);
    }

    /// The observation for the command due now, if one is due.
    pub fn pending_observation(&self, session: &Session) -> Option<Observation> {
        let inner = session.lock();
        inner.control.as_ref()?.awaiting?;
        inner.world.as_ref().map(World::observation)
    }

    /// Takes the controller's command for `step`: refused (nothing changed) when no command
    /// is due, for another step, or the world refuses it; else the step's frame and events
    /// are recorded and the session steps on. Pure and cheap, no store.
    pub fn supply(
        &self,
        session: &Arc<Session>,
        step: u64,
        vehicles: &[VehicleCommand],
        log: Option<String>,
    ) -> Result<(), CommandError> {
        let mut inner = session.lock();
        let Inner { world, control, .. } = &mut *inner;
        let (Some(world), Some(c)) = (world.as_mut(), control.as_mut()) else {
            return Err(CommandError::new("(root)", "the session has ended"));
        };
        let Some(due) = c.awaiting else {
            return Err(CommandError::new("(root)", "no command is due now"));
        };
        if step != due.step {
            return Err(CommandError::new(
                "step",
                format!("the command is for step {step}; the run waits for step {}", due.step),
            ));
        }
        world.supply_command(vehicles, log)?;
        let mut batch = Vec::new();
        record_taken(world, &mut c.chunk.step_events, &mut batch);
        c.awaiting = None;
        if let Some(port) = &session.control {
            port.next_wait();
        }
        let n_frames = batch.iter().filter(|p| matches!(p, Pending::Frame(_))).count();
        self.registry.metrics.frames_recorded.fetch_add(n_frames as u64, Ordering::Relaxed);
        if let Some(log) = session.log() {
            log.append(batch);
        }
        if inner.paused {
            inner.parked = true;
            return Ok(());
        }
        drop(inner);
        self.executor.command_taken(session);
        Ok(())
    }
}

impl Engine {
    /// What controllers' links do to this engine's sessions (in cluster mode they step on
    /// the workers, and the server relays controllers there instead).
    pub(crate) fn controllers(&self) -> Controllers {
        Controllers::new(self.registry.clone(), self.executor.clone())
    }

    /// A session's stored command log (`None`: no such session or no log stored). Blocking
    /// I/O.
    pub fn commands(&self, session: &Session) -> Result<Option<Vec<CommandRecord>>, StoreError> {
        {
            let inner = session.lock();
            if !inner.status.is_final() {
                // The store may hold the previous run's log until this one ends.
                return Ok(None);
            }
            if let Some(log) = inner.control.as_ref().and_then(|c| c.final_log.clone()) {
                return Ok(Some(log.to_vec()));
            }
        }
        match self.registry.store() {
            Some(store) => store
                .load_commands(&session.id)?
                .map(|text| records::commands_from_json(&text))
                .transpose(),
            None => Ok(None),
        }
    }
}
