//! Admission: a session is built and its log's size checked, room is made for it under the
//! memory budget (which refuses it: queue full, memory spent, shutting down), it is written
//! through the durable store, registered, and handed to the executor — in that order, each a
//! step below, the last four under the admission lock.

use super::budget::{MemoryShare, Reservation};
use super::control::Replay;
use super::errors::SubmitError;
use super::executor::{Executor, Start};
use super::log::{EndInfo, Entry, Pending};
use super::registry::Registry;
use super::session::{Identity, Session, SessionFacts};
use crate::lifecycle::{SessionStatus, unix_s};
use crate::sim::scenario::{FieldError, Scenario, ScenarioError};
use crate::sim::world::{CommandRecord, Frame, OperatorRecord, VehicleFrame, World};
use crate::store::NewSession;
use std::sync::Arc;
use std::sync::atomic::Ordering;

/// How a session comes to be admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Admission {
    /// Submitted now: written to the store as new.
    Submitted,
    /// An ended session run again: the store re-queues it.
    Rerun,
    /// Held by the store already as queued (start-up, or a cluster worker taking what an API
    /// node stored): nothing to write.
    Stored,
    /// Stored and on a cluster's broker already (running there, or admitted by another API
    /// node): only followed here.
    Adopted,
}

impl Admission {
    /// How the executor takes it.
    fn start(self) -> Start {
        match self {
            Self::Submitted | Self::Stored => Start::New,
            Self::Rerun => Start::Rerun,
            Self::Adopted => Start::Follow,
        }
    }

    /// Whether the store holds it already: admitted whatever the queue's length.
    fn is_stored(self) -> bool {
        matches!(self, Self::Stored | Self::Adopted)
    }
}

/// A session built and checked, not yet admitted.
struct Built {
    session: Arc<Session>,
    /// Frame 0 and the events of step 0, for its log.
    first: Vec<Pending>,
}

/// Estimated memory of a session's frame log [bytes]: every recorded frame, its entry and
/// its index.
pub fn estimate_log_bytes(n_steps: u64, record_every_steps: u64, n_vehicles: usize) -> usize {
    let n_frames = (n_steps / record_every_steps.max(1)).saturating_add(2) as usize;
    let per_frame = size_of::<Entry>()
        + size_of::<usize>() * 3
        + size_of::<Frame>()
        + n_vehicles.saturating_mul(size_of::<VehicleFrame>());
    n_frames.saturating_mul(per_frame)
}

impl Registry {
    /// Admits a session within `share` of the memory budget and hands it to `executor`. With
    /// a durable store the session is committed before this returns. CPU work (validation and
    /// the world's construction) and a database write: call it off the async threads.
    pub fn admit(
        &self,
        identity: Identity,
        admission: Admission,
        share: MemoryShare,
        executor: &dyn Executor,
    ) -> Result<Arc<Session>, SubmitError> {
        self.admit_replaying(identity, admission, share, executor, None, &[])
    }

    /// [`Self::admit`], a session under external control fed `replay` (a stored command log)
    /// in place of a controller, and its world fed the operator's commands `operator` (those
    /// kept for it: a rerun's, a recovered queued session's).
    pub fn admit_replaying(
        &self,
        identity: Identity,
        admission: Admission,
        share: MemoryShare,
        executor: &dyn Executor,
        replay: Option<Arc<[CommandRecord]>>,
        operator: &[OperatorRecord],
    ) -> Result<Arc<Session>, SubmitError> {
        let built = self.build(identity, replay, operator)?;
        let mut budget = self.budget.lock();
        self.make_room(&mut budget, &built.session, admission, share, executor)?;
        self.write_through(&built.session, admission)?;
        let session = self.register(&mut budget, built);
        self.hand_over(&session, admission.start(), executor)?;
        Ok(session)
    }

    /// Validates the scenario, builds its world (recording frame 0) and checks the size its log
    /// will reach.
    fn build(
        &self,
        identity: Identity,
        replay: Option<Arc<[CommandRecord]>>,
        operator: &[OperatorRecord],
    ) -> Result<Built, SubmitError> {
        let invalid = |e| {
            self.metrics.rejected_invalid.fetch_add(1, Ordering::Relaxed);
            SubmitError::Invalid(e)
        };
        let scenario = &identity.scenario;
        let mut world = World::new(scenario, &self.config.limits).map_err(invalid)?;
        for (k, record) in operator.iter().enumerate() {
            world.replay_operator(record).map_err(|e| {
                invalid(ScenarioError {
                    errors: e
                        .errors
                        .into_iter()
                        .map(|f| FieldError::new(format!("operator[{k}].{}", f.path), f.message))
                        .collect(),
                })
            })?;
        }
        let n_vehicles = world.n_vehicles();
        let reserved_bytes = self
            .check_log_size(world.n_steps(), world.record_every_steps(), n_vehicles)
            .map_err(invalid)?;
        let facts = SessionFacts {
            scenario_name: scenario.name.clone(),
            n_vehicles,
            n_steps: world.n_steps(),
            dt_s: world.dt_s(),
            record_every_steps: world.record_every_steps(),
            realtime_factor: scenario.realtime_factor,
            reserved_bytes,
        };
        // Under external control frame 0 carries the first command: it is recorded once the
        // command is taken (`control.rs`), with the events of step 0.
        let awaiting = world.awaiting_command();
        let step0_events = world.events().to_vec();
        let max_events = self.config.max_events_per_session;
        let session = Arc::new(Session::new(identity, facts, world, max_events));
        let mut first = Vec::new();
        let mut inner = session.lock();
        match inner.control.as_mut() {
            Some(c) if awaiting => {
                c.chunk.step_events = step0_events;
                c.chunk.replay = replay.map(|records| Replay { records, next: 0 });
            }
            _ => {
                if let Some(world) = &inner.world {
                    first.push(Pending::Frame(world.frame().clone()));
                }
                first.extend(step0_events.into_iter().map(Pending::Event));
            }
        }
        drop(inner);
        Ok(Built { session, first })
    }

    /// Refuses the session if the engine is closing, the executor's queue is full (for a
    /// session not stored yet), or its log does not fit its owner's share or the budget once
    /// ended sessions are evicted.
    fn make_room(
        &self,
        budget: &mut Reservation<'_>,
        session: &Session,
        admission: Admission,
        share: MemoryShare,
        executor: &dyn Executor,
    ) -> Result<(), SubmitError> {
        if self.is_closing() {
            return Err(SubmitError::ShuttingDown);
        }
        let queued = executor.stats().queue_depth;
        if !admission.is_stored() && queued >= self.config.max_queued {
            self.metrics.rejected_queue_full.fetch_add(1, Ordering::Relaxed);
            return Err(SubmitError::QueueFull { queued, retry_after_s: 5 });
        }
        let needed = session.facts.reserved_bytes;
        let owner = session.owner.as_deref();
        budget.make_room(self.sessions.as_ref(), owner, needed, share).inspect_err(|e| {
            let refused = match e {
                SubmitError::UserMemoryFull { .. } => &self.metrics.rejected_user_memory,
                _ => &self.metrics.rejected_memory,
            };
            refused.fetch_add(1, Ordering::Relaxed);
        })
    }

    /// Writes the session through the durable store as `admission` says: inserted when
    /// submitted, re-queued when re-run, nothing when the store holds it already.
    fn write_through(&self, session: &Session, admission: Admission) -> Result<(), SubmitError> {
        let Some(store) = self.store() else { return Ok(()) };
        let written = match admission {
            Admission::Submitted => store.insert(&NewSession {
                id: session.id,
                seq: session.seq,
                owner: session.owner.as_deref(),
                created_unix_s: unix_s(session.created),
                document: &session.document,
            }),
            Admission::Rerun => store.requeue(&session.id),
            Admission::Stored | Admission::Adopted => Ok(()),
        };
        written.map_err(|e| {
            tracing::warn!(session = %session.id, "could not store the session: {e}");
            SubmitError::from(e)
        })
    }

    /// Reserves the session's memory, puts frame 0 in its log and lists it (a re-run replaces
    /// its ended predecessor).
    fn register(&self, budget: &mut Reservation<'_>, built: Built) -> Arc<Session> {
        let Built { session, first } = built;
        budget.take(&session);
        if let Some(log) = session.log() {
            log.append(first);
        }
        if let Some(old) = self.sessions.insert(session.clone()) {
            budget.release(&old);
        }
        self.metrics.sessions_created.fetch_add(1, Ordering::Relaxed);
        session
    }

    /// Hands the session to the executor; one it cannot take ends `failed`.
    fn hand_over(
        &self,
        session: &Arc<Session>,
        start: Start,
        executor: &dyn Executor,
    ) -> Result<(), SubmitError> {
        let Err(e) = executor.start_session(session, start) else { return Ok(()) };
        tracing::error!(session = %session.id, "could not start the session: {e}");
        let mut inner = session.lock();
        let end = EndInfo {
            status: SessionStatus::Failed,
            reason: Some(format!("internal error: {e}")),
            summary: None,
        };
        session.finish_locked(&mut inner, end, self.durable.as_ref());
        Err(SubmitError::Storage(e))
    }

    /// Checks a scenario as admission would (validation and the frame log's size), without
    /// admitting it.
    pub fn check(&self, scenario: &Scenario) -> Result<(), ScenarioError> {
        scenario.validate(&self.config.limits)?;
        self.check_log_size(
            scenario.n_steps(),
            scenario.record_every_steps(),
            scenario.vehicles.len(),
        )
        .map(|_| ())
    }

    /// The memory a session's frame log will take [bytes], if within the per-session cap.
    fn check_log_size(
        &self,
        n_steps: u64,
        record_every_steps: u64,
        n_vehicles: usize,
    ) -> Result<usize, ScenarioError> {
        let bytes = estimate_log_bytes(n_steps, record_every_steps, n_vehicles);
        let cap = self.config.max_session_log_bytes;
        if bytes > cap {
            return Err(ScenarioError::single(
                "record_every_s",
                format!(
                    "recording {} frames of {n_vehicles} vehicles needs about {} MiB, more than \
                     the {} MiB a session may use; record less often or shorten duration_s",
                    n_steps / record_every_steps.max(1) + 1,
                    bytes >> 20,
                    cap >> 20
                ),
            ));
        }
        Ok(bytes)
    }
}
