//! Sessions read back from the durable store: at start-up (ended ones as they ended, queued
//! ones queued again, running ones `interrupted` or followed as the executor says), and, on a
//! cluster's API node, one that another node admitted, found when a client asks for it.
//! Nothing stored stops a start: a row that does not read is quarantined (named in the log and
//! the store's `quarantine` table, left unchanged, kept out of the registry).

use super::Engine;
use super::admission::{Admission, estimate_log_bytes};
use super::budget::MemoryShare;
use super::errors::SubmitError;
use super::executor::StoredRunning;
use super::log::EndInfo;
use super::registry::Registry;
use super::session::{Identity, Session, SessionFacts, StoredEnd};
use crate::lifecycle::{SessionStatus, from_unix_s, unix_now_s};
use crate::sim::scenario::{Scenario, parse_scenario};
use crate::store::{Quarantined, RunEnd, RunStore, StoreError, StoredSession, codec, records};
use std::sync::Arc;
use uuid::Uuid;

/// The facts of a stored scenario (as admission computed them).
fn facts_of(scenario: &Scenario) -> SessionFacts {
    let n_vehicles = scenario.vehicles.len();
    let (n_steps, every) = (scenario.n_steps(), scenario.record_every_steps());
    SessionFacts {
        scenario_name: scenario.name.clone(),
        n_vehicles,
        n_steps,
        dt_s: scenario.dt_s,
        record_every_steps: every,
        realtime_factor: scenario.realtime_factor,
        reserved_bytes: estimate_log_bytes(n_steps, every, n_vehicles),
    }
}

/// What start-up does with one stored session.
enum Recovered {
    /// Ended: back in the registry, its log in the store until opened.
    Ended(Arc<Session>),
    /// Queued (or running elsewhere): to be admitted again.
    Live(StoredSession, Box<Scenario>),
    /// Queued, but its document no longer validates (e.g. a cap was lowered): it fails, and is
    /// listed as failed.
    Invalid(StoredSession, String, Arc<Session>),
    /// Its document does not parse as a scenario: quarantined.
    Quarantined(Quarantined),
}

/// Sorts a stored session into what start-up does with it; `running` says what a session
/// stored as running is.
fn recover_one(stored: StoredSession, registry: &Registry, running: StoredRunning) -> Recovered {
    let scenario = match parse_scenario(&stored.document) {
        Ok(s) => s,
        Err(e) => {
            return Recovered::Quarantined(Quarantined {
                kind: "session",
                id: stored.id.to_string(),
                reason: format!("its stored scenario does not parse: {e}"),
            });
        }
    };
    let live = match stored.status {
        SessionStatus::Queued => true,
        SessionStatus::Running => running == StoredRunning::Followed,
        _ => false,
    };
    if live {
        let Err(e) = registry.check(&scenario) else {
            return Recovered::Live(stored, Box::new(scenario));
        };
        let reason = format!("stored scenario no longer valid: {e}");
        let mut failed = stored.clone();
        failed.status = SessionStatus::Failed;
        failed.reason = Some(reason.clone());
        let Recovered::Ended(session) = recover_one(failed, registry, running) else {
            unreachable!("a failed session is recovered as ended")
        };
        return Recovered::Invalid(stored, reason, session);
    }
    let summary = stored.summary_json.as_deref().and_then(|j| records::summary_from_json(j).ok());
    let facts = facts_of(&scenario);
    let status = if stored.status.is_final() { stored.status } else { SessionStatus::Interrupted };
    let identity = Identity {
        id: stored.id,
        seq: stored.seq,
        created: from_unix_s(stored.created_unix_s),
        scenario: Arc::new(scenario),
        document: stored.document.into(),
        owner: stored.owner,
    };
    let end = StoredEnd {
        end: EndInfo { status, reason: stored.reason, summary },
        started: stored.started_unix_s.map(from_unix_s),
        finished: stored.finished_unix_s.map(from_unix_s),
        wall_s: stored.wall_s,
        step: stored.step,
        n_frames: stored.n_frames,
    };
    Recovered::Ended(Arc::new(Session::ended(identity, facts, end)))
}

/// Stores the failure of a stored session whose scenario no longer validates.
fn store_failure(store: &dyn RunStore, s: &StoredSession, reason: &str) {
    let end = RunEnd {
        status: SessionStatus::Failed,
        reason: Some(reason),
        step: s.step,
        started_unix_s: s.started_unix_s,
        finished_unix_s: unix_now_s(),
        wall_s: s.wall_s,
        summary_json: None,
        events_json: "[]".into(),
        events_dropped: 0,
        n_frames: 0,
        trajectory: codec::encode(&[] as &[crate::sim::world::Frame]),
        commands_json: None,
    };
    if let Err(e) = store.finish(&s.id, &end) {
        // Still queued in the store: the next start fails it again.
        tracing::warn!(session = %s.id, "could not store its failure: {e}");
    }
}

impl Engine {
    /// Start-up: brings back what `store` holds into the registry and hands what is live to
    /// the executor. Writes that a full disk refuses are logged (the server then starts
    /// read-only: it serves what it holds, refuses new work and is not ready).
    pub(super) fn recover(&self, store: &dyn RunStore) -> Result<(), StoreError> {
        let mut quarantined = Vec::new();
        let stored: Vec<_> = store
            .recover()?
            .into_iter()
            .filter_map(|s| s.map_err(|q| quarantined.push(q)).ok())
            .collect();
        let next_seq = stored.iter().map(|s| s.seq + 1).max().unwrap_or(0);
        self.registry.start_seq_at(next_seq);
        let running = self.executor.stored_running();
        let (mut ended, mut requeued, mut invalid) = (0usize, 0usize, 0usize);
        for s in stored {
            match recover_one(s, &self.registry, running) {
                Recovered::Ended(session) => {
                    ended += 1;
                    self.registry.sessions.insert(session);
                }
                Recovered::Live(s, scenario) => {
                    let admission = if s.status == SessionStatus::Running {
                        Admission::Adopted
                    } else {
                        Admission::Stored
                    };
                    let id = s.id;
                    match self.admit_stored(s, *scenario, admission) {
                        Ok(_) => requeued += 1,
                        Err(e) => tracing::error!(session = %id, "could not re-queue: {e}"),
                    }
                }
                Recovered::Invalid(s, reason, session) => {
                    invalid += 1;
                    tracing::warn!(session = %s.id, "{reason}");
                    store_failure(store, &s, &reason);
                    self.registry.sessions.insert(session);
                }
                Recovered::Quarantined(q) => quarantined.push(q),
            }
        }
        tracing::info!(ended, requeued, invalid, "sessions recovered from the store");
        quarantined.extend(self.recover_sweeps()?);
        for q in &quarantined {
            tracing::warn!(
                "{} {} quarantined: {}; its row is kept unchanged in the store (listed in its \
                 `quarantine` table) and is not served",
                q.kind,
                q.id,
                q.reason
            );
        }
        self.registry.quarantined.store(quarantined.len(), std::sync::atomic::Ordering::Relaxed);
        if let Err(e) = store.quarantine(&quarantined) {
            tracing::warn!("could not list the quarantined rows in the store: {e}");
        }
        if let Err(e) = store.writable() {
            tracing::warn!(
                "{e}: new sessions and sweeps are refused ({}) and /readyz answers 503 until \
                 the store can write; stored runs are served meanwhile",
                if e.is_full() { "507" } else { "503" }
            );
        }
        Ok(())
    }

    /// Admits a session the store already holds as queued (at start-up), or that runs on a
    /// cluster's broker already (`Admission::Adopted`).
    fn admit_stored(
        &self,
        s: StoredSession,
        scenario: Scenario,
        admission: Admission,
    ) -> Result<Arc<Session>, SubmitError> {
        let identity = Identity {
            id: s.id,
            seq: s.seq,
            created: from_unix_s(s.created_unix_s),
            scenario: Arc::new(scenario),
            document: s.document.into(),
            owner: s.owner,
        };
        // A queued session may have taken operator commands before the restart.
        let operator = match self.registry.store() {
            Some(store) => store
                .load_operator_commands(&s.id)
                .and_then(|bodies| {
                    bodies
                        .iter()
                        .map(|b| crate::store::records::operator_record_from_json(b))
                        .collect()
                })
                .map_err(|e| {
                    tracing::warn!(session = %s.id, "could not load its operator commands: {e}");
                    SubmitError::from(e)
                })?,
            None => Vec::new(),
        };
        self.registry.admit_replaying(
            identity,
            admission,
            MemoryShare::WHOLE,
            self.executor.as_ref(),
            None,
            &operator,
        )
    }

    /// The session with this id; one that another node admitted to a shared store (a
    /// cluster's API nodes) is looked up there and followed from here on. Blocking I/O on a
    /// miss: call it off the async threads.
    pub fn find(&self, id: &Uuid) -> Result<Option<Arc<Session>>, StoreError> {
        if let Some(s) = self.get(id) {
            return Ok(Some(s));
        }
        let Some(stored) = self.executor.session_elsewhere(id)? else { return Ok(None) };
        let running = self.executor.stored_running();
        match recover_one(stored, &self.registry, running) {
            Recovered::Ended(session) | Recovered::Invalid(_, _, session) => {
                if let Some(existing) = self.get(id) {
                    return Ok(Some(existing));
                }
                self.registry.sessions.insert(session.clone());
                Ok(Some(session))
            }
            Recovered::Quarantined(q) => {
                tracing::warn!("{} {} quarantined: {}", q.kind, q.id, q.reason);
                Ok(None)
            }
            Recovered::Live(s, scenario) => {
                if let Some(existing) = self.get(id) {
                    return Ok(Some(existing));
                }
                self.admit_stored(s, *scenario, Admission::Adopted)
                    .map(Some)
                    .map_err(|e| StoreError::Corrupt(format!("cannot follow session {id}: {e}")))
            }
        }
    }
}
