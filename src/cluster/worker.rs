//! The worker role: pulls sessions and variants from the work stream, runs them, and reports.
//!
//! A session runs on the worker's own local pool (the same stepping, pacing, pause and
//! divergence handling as the embedded server), over a registry of its own that keeps it in
//! memory only, under the id its API node gave it; a relay task publishes its frame log to the
//! session's run subject, stores the run when it ends, publishes `end`, and only then acks. A
//! variant runs on a blocking thread (the engine's one variant loop) and its row is stored
//! (once per variant) before the ack. Sessions are pulled while fewer than `max_running` run
//! here; variants by `workers` pullers, each taking one only when no session of this worker is
//! waiting for a thread. A worker that stops hands back what it holds: its sessions end
//! `interrupted` here and their messages are redelivered at once to other workers.

use super::codec::{
    self, ControlMessage, RunEndMessage, RunStart, SessionWork, VariantWork, split_batches,
};
use super::controllers;
use super::{ClusterConfig, Connection, KIND_HEADER, STEP_HEADER, blocking, run_subject};
use crate::engine::local::{LocalPool, VariantEnd, run_variant};
use crate::engine::{
    Admission, EngineConfig, Executor, Identity, MemoryShare, Registry, SubmitError, Work, lock,
};
use crate::lifecycle::{SessionStatus, SweepStatus, from_unix_s};
use crate::sim::control::Control;
use crate::sim::scenario::{Limits, parse_scenario};
use crate::sim::sweep::{Sweep, parse_sweep};
use crate::store::{PgStore, RunEnd, RunStore, StoredRow};
use async_nats::jetstream::{AckKind, Message};
use futures_util::StreamExt;
use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::Semaphore;
use uuid::Uuid;

/// How long one pull waits for a message.
const PULL_WAIT: Duration = Duration::from_secs(1);

/// How often a running session's step is written to the store.
const PROGRESS_EVERY: Duration = Duration::from_secs(1);

/// Sweep plans kept (each is one base document and its axes).
const PLAN_CACHE: usize = 64;

/// Counters for the worker's `/metrics`.
#[derive(Debug, Default)]
pub struct WorkerMetrics {
    /// Sessions run to an end here (any status).
    pub sessions_ended: AtomicU64,
    /// Variants whose row this worker stored.
    pub variants_done: AtomicU64,
    /// Messages given up after too many deliveries.
    pub given_up: AtomicU64,
    /// Messages handed back (shutdown).
    pub handed_back: AtomicU64,
}

/// A running worker.
#[derive(Debug, Clone)]
pub struct Worker {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    conn: Connection,
    store: Arc<PgStore>,
    /// The sessions running here (in memory only), the settings, the counters, and whether
    /// the worker is stopping.
    registry: Arc<Registry>,
    /// Steps the sessions.
    pool: Arc<LocalPool>,
    config: ClusterConfig,
    /// Threads that step variants (and the pool's workers).
    workers: usize,
    /// Most sessions run at once.
    max_running: usize,
    metrics: WorkerMetrics,
    cancelled_sweeps: Mutex<HashSet<Uuid>>,
    plans: Mutex<HashMap<Uuid, Arc<Sweep>>>,
    /// Takes the controllers relayed to its sessions.
    controllers: controllers::WorkerSide,
}

impl Worker {
    /// Connects to the broker and the store, and starts a local pool under `engine`'s
    /// settings to run the sessions (in memory).
    pub async fn start(
        config: ClusterConfig,
        engine: EngineConfig,
        store: Arc<PgStore>,
    ) -> Result<Self, super::BrokerError> {
        let conn = Connection::open(&config).await?;
        conn.ensure_consumers(&config).await?;
        let workers = engine.workers.max(1);
        let max_running = engine.max_running.max(1);
        let registry = Arc::new(Registry::new(engine, None));
        let pool = LocalPool::start(registry.clone());
        let controllers =
            controllers::WorkerSide::new(conn.client.clone(), &registry, pool.clone());
        Ok(Self {
            inner: Arc::new(Inner {
                conn,
                store,
                registry,
                pool,
                config,
                workers,
                max_running,
                metrics: WorkerMetrics::default(),
                cancelled_sweeps: Mutex::default(),
                plans: Mutex::default(),
                controllers,
            }),
        })
    }

    /// The worker's counters.
    pub fn metrics(&self) -> &WorkerMetrics {
        &self.inner.metrics
    }

    /// Whether the broker connection is up and the worker is not stopping.
    pub fn is_ready(&self) -> bool {
        !self.is_closing()
            && self.inner.conn.client.connection_state() == async_nats::connection::State::Connected
            && self.inner.pool.is_ready()
    }

    fn is_closing(&self) -> bool {
        self.inner.registry.is_closing()
    }

    /// Pulls and runs work until `stop` resolves, then hands back what it holds (its
    /// sessions and variants are redelivered at once to other workers) and returns.
    pub async fn run(
        self,
        stop: impl std::future::Future<Output = ()>,
    ) -> Result<(), super::BrokerError> {
        let inner = &self.inner;
        let sessions = inner.conn.sessions().await?;
        let variants = inner.conn.variants().await?;
        let mut control = inner.conn.client.subscribe("shoal.control.>").await?;
        let ctl = self.clone();
        let control_task = tokio::spawn(async move {
            while let Some(m) = control.next().await {
                ctl.on_control(&m.subject, &m.payload);
            }
        });
        let mut tasks = Vec::new();
        let slots = Arc::new(Semaphore::new(inner.max_running));
        let (me, permits) = (self.clone(), slots.clone());
        tasks.push(tokio::spawn(async move { me.pull_sessions(sessions, permits).await }));
        for _ in 0..inner.workers {
            let (me, variants) = (self.clone(), variants.clone());
            tasks.push(tokio::spawn(async move { me.pull_variants(variants).await }));
        }
        tracing::info!(workers = inner.workers, max_running = inner.max_running, "worker pulling");
        stop.await;
        tracing::info!("worker stopping: handing back its work");
        inner.registry.close();
        // Pulling stops first (within a pull's wait), so that what is handed back goes to
        // another worker.
        let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
        for t in tasks {
            let _ = tokio::time::timeout_at(deadline, t).await;
        }
        // Sessions end `interrupted` here; their relays hand them back instead of storing,
        // and each gives back its slot once its message is answered.
        let pool = inner.pool.clone();
        let _ = tokio::task::spawn_blocking(move || {
            pool.stop_all(SessionStatus::Interrupted, "the worker is stopping")
        })
        .await;
        inner.controllers.stopped();
        let all = u32::try_from(inner.max_running).unwrap_or(u32::MAX);
        let _ = tokio::time::timeout_at(deadline, slots.acquire_many(all)).await;
        control_task.abort();
        let pool = inner.pool.clone();
        let _ = tokio::task::spawn_blocking(move || pool.shutdown()).await;
        Ok(())
    }

    fn on_control(&self, subject: &str, body: &[u8]) {
        let Ok(message) = serde_json::from_slice::<ControlMessage>(body) else { return };
        let (kind, id) =
            match subject.strip_prefix("shoal.control.").and_then(|s| s.split_once('.')) {
                Some((kind, id)) => (kind, id),
                None => return,
            };
        let Ok(id) = Uuid::parse_str(id) else { return };
        let (registry, pool) = (&self.inner.registry, &self.inner.pool);
        let session = || registry.get(&id);
        match (kind, message) {
            ("session", ControlMessage::Cancel { reason }) => {
                if let Some(s) = session() {
                    pool.stop_session(&s, SessionStatus::Cancelled, &reason);
                }
            }
            ("session", ControlMessage::Pause) => {
                if let Some(s) = session().filter(|s| s.pause().is_ok()) {
                    pool.pause(&s);
                }
            }
            ("session", ControlMessage::Resume) => {
                if let Some(s) = session().filter(|s| s.unpause().is_ok()) {
                    pool.resume(&s);
                }
            }
            ("sweep", ControlMessage::Cancel { .. }) => {
                lock(&self.inner.cancelled_sweeps).insert(id);
            }
            _ => {}
        }
    }

    async fn pull_sessions(
        &self,
        consumer: async_nats::jetstream::consumer::PullConsumer,
        slots: Arc<Semaphore>,
    ) {
        while !self.is_closing() {
            // A free slot, waited for a pull's time at most (then the loop looks at closing).
            let permit = match tokio::time::timeout(PULL_WAIT, slots.clone().acquire_owned()).await
            {
                Ok(Ok(permit)) => permit,
                Ok(Err(_)) => return,
                Err(_) => continue,
            };
            let Some(message) = pull_one(&consumer).await else { continue };
            let me = self.clone();
            tokio::spawn(async move {
                let id = message_id(&message);
                if let Err(e) = me.run_session(message).await {
                    tracing::error!(session = ?id, "session work failed: {e}");
                }
                drop(permit);
            });
        }
    }

    async fn pull_variants(&self, consumer: async_nats::jetstream::consumer::PullConsumer) {
        while !self.is_closing() {
            // Sessions first: a variant waits while one of ours waits for a thread.
            if self.inner.pool.stats().ready_depth > 0 {
                tokio::time::sleep(Duration::from_millis(10)).await;
                continue;
            }
            let Some(message) = pull_one(&consumer).await else { continue };
            if let Err(e) = self.run_variant(message).await {
                tracing::error!("variant work failed: {e}");
            }
        }
    }

    /// Runs one session message to its acknowledgement.
    async fn run_session(&self, message: Message) -> Result<(), super::BrokerError> {
        let inner = &self.inner;
        let work: SessionWork = serde_json::from_slice(&message.payload)?;
        let id = work.id;
        if self.is_closing() {
            // Pulled as this worker stops: another one runs it.
            return self.hand_back(&message).await;
        }
        let delivered = message.info().map_or(1, |i| i.delivered);
        let store = inner.store.clone();
        let status = blocking(move || store.session_status(&id)).await??;
        match status {
            // Deleted, ended (cancelled while queued), or a second copy of work running
            // elsewhere: nothing to do.
            None => return ack(&message).await,
            Some(s) if s.is_final() => return ack(&message).await,
            Some(SessionStatus::Running) if delivered <= 1 => return ack(&message).await,
            _ => {}
        }
        if delivered > i64::from(inner.config.max_deliveries) {
            inner.metrics.given_up.fetch_add(1, Ordering::Relaxed);
            let reason = format!(
                "its worker was lost {} times (the most deliveries allowed); not run again",
                inner.config.max_deliveries
            );
            return self.fail_session(&message, id, reason).await;
        }
        let store = inner.store.clone();
        let Some(stored) = blocking(move || store.load_session(&id)).await?? else {
            return ack(&message).await;
        };
        let scenario = match parse_scenario(&stored.document) {
            Ok(s) => s,
            Err(e) => {
                return self.fail_session(&message, id, format!("invalid scenario: {e}")).await;
            }
        };
        let external = matches!(scenario.control, Control::External(_));
        // Every command the operator gave it (a worker lost mid-run, a rerun): the same run.
        let operator = super::operator::stored_for(&inner.store, id, &scenario).await?;
        let to_replay = controllers::replay_for(&inner.store, id, external, &work, delivered);
        let replay = match to_replay.await? {
            Ok(replay) => replay,
            Err(reason) => return self.fail_session(&message, id, reason).await,
        };
        let identity = Identity {
            id,
            seq: inner.registry.next_seq(),
            created: from_unix_s(stored.created_unix_s),
            scenario: Arc::new(scenario),
            document: stored.document.into(),
            owner: stored.owner,
        };
        // Admitted as its API node stored it (nothing is written here), within the memory
        // budget of this worker's registry.
        let (registry, pool) = (inner.registry.clone(), inner.pool.clone());
        let submitted = blocking(move || {
            let (admission, share) = (Admission::Stored, MemoryShare::WHOLE);
            registry.admit_replaying(identity, admission, share, pool.as_ref(), replay, &operator)
        })
        .await?;
        let session = match submitted {
            Ok(s) => s,
            Err(SubmitError::ShuttingDown) => return self.hand_back(&message).await,
            Err(e) => return self.fail_session(&message, id, format!("refused: {e}")).await,
        };
        let log = session.log().ok_or("a new session without its log")?;
        if external && !work.replay {
            inner.controllers.serve(&session, &log);
        }
        super::operator::serve(inner.conn.client.clone(), inner.store.clone(), &session, &log);
        let started = crate::lifecycle::unix_now_s();
        let store = inner.store.clone();
        blocking(move || store.mark_running(&id, started)).await??;
        let subject = run_subject(&id);
        let start = serde_json::to_vec(&RunStart { started_unix_s: started })?;
        publish_run(&inner.conn, &subject, "start", None, start).await?;

        let mut version = log.subscribe();
        let mut pos = 0usize;
        let ack_every = inner.config.ack_wait / 3;
        let (mut acked, mut progressed) = (Instant::now(), Instant::now());
        let end = loop {
            let read = log.read(pos, usize::MAX);
            pos += read.entries.len();
            for batch in split_batches(&read.entries) {
                let step = codec::last_step(batch).unwrap_or(0);
                let body = codec::encode_batch(batch);
                publish_run(&inner.conn, &subject, "batch", Some(step), body).await?;
            }
            if let Some(end) = read.end {
                break end;
            }
            if acked.elapsed() >= ack_every {
                message.ack_with(AckKind::Progress).await?;
                acked = Instant::now();
            }
            if progressed.elapsed() >= PROGRESS_EVERY {
                progressed = Instant::now();
                let (store, step) = (inner.store.clone(), session.view().step);
                blocking(move || store.record_progress(&id, step)).await??;
            }
            let _ = tokio::time::timeout(Duration::from_millis(250), version.changed()).await;
        };
        if end.status == SessionStatus::Interrupted {
            // This worker is stopping: another one runs it (from the start).
            inner.registry.remove(&id);
            return self.hand_back(&message).await;
        }
        let (store, s) = (inner.store.clone(), session.clone());
        blocking(move || s.write_run(store.as_ref())).await??;
        let body = serde_json::to_vec(&RunEndMessage::new(
            end.status,
            end.reason.clone(),
            end.summary.as_ref(),
        ))?;
        publish_run(&inner.conn, &subject, "end", None, body).await?;
        inner.registry.remove(&id);
        inner.metrics.sessions_ended.fetch_add(1, Ordering::Relaxed);
        message.double_ack().await?;
        Ok(())
    }

    /// Gives a message back to the stream, to be delivered at once to another worker (this
    /// one is stopping).
    async fn hand_back(&self, message: &Message) -> Result<(), super::BrokerError> {
        self.inner.metrics.handed_back.fetch_add(1, Ordering::Relaxed);
        message.ack_with(AckKind::Nak(None)).await?;
        Ok(())
    }

    /// Ends a session `failed` without running it (stored first), and acks its message.
    async fn fail_session(
        &self,
        message: &Message,
        id: Uuid,
        reason: String,
    ) -> Result<(), super::BrokerError> {
        let now = crate::lifecycle::unix_now_s();
        let store = self.inner.store.clone();
        let why = reason.clone();
        blocking(move || {
            store.finish(
                &id,
                &RunEnd {
                    status: SessionStatus::Failed,
                    reason: Some(&why),
                    step: 0,
                    started_unix_s: None,
                    finished_unix_s: now,
                    wall_s: None,
                    summary_json: None,
                    events_json: crate::store::records::events_json([]),
                    events_dropped: 0,
                    n_frames: 0,
                    trajectory: crate::store::codec::encode(&[] as &[crate::sim::world::Frame]),
                    commands_json: None,
                },
            )
        })
        .await??;
        let body =
            serde_json::to_vec(&RunEndMessage::new(SessionStatus::Failed, Some(reason), None))?;
        publish_run(&self.inner.conn, &run_subject(&id), "end", None, body).await?;
        ack(message).await
    }

    /// The plan of a sweep (cached), or `None` if it was deleted or cancelled.
    async fn plan(&self, id: Uuid) -> Result<Option<Arc<Sweep>>, super::BrokerError> {
        if let Some(p) = lock(&self.inner.plans).get(&id) {
            return Ok(Some(p.clone()));
        }
        let store = self.inner.store.clone();
        let Some((document, status)) = blocking(move || store.sweep_head(&id)).await?? else {
            return Ok(None);
        };
        if status == SweepStatus::Cancelled {
            lock(&self.inner.cancelled_sweeps).insert(id);
            return Ok(None);
        }
        let limits = self.inner.registry.config.limits;
        let plan = blocking(move || {
            parse_sweep(&document).and_then(|doc| Sweep::new(doc, &limits, u64::MAX))
        })
        .await?
        .map_err(|e| format!("stored sweep {id} no longer valid: {e}"))?;
        let plan = Arc::new(plan);
        let mut plans = lock(&self.inner.plans);
        if plans.len() >= PLAN_CACHE {
            plans.clear();
        }
        plans.insert(id, plan.clone());
        Ok(Some(plan))
    }

    /// Runs one variant message to its acknowledgement.
    async fn run_variant(&self, message: Message) -> Result<(), super::BrokerError> {
        let inner = &self.inner;
        let work: VariantWork = serde_json::from_slice(&message.payload)?;
        let (id, k) = (work.sweep, work.k);
        if lock(&inner.cancelled_sweeps).contains(&id) {
            return ack(&message).await;
        }
        let Some(plan) = self.plan(id).await? else { return ack(&message).await };
        let delivered = message.info().map_or(1, |i| i.delivered);
        let row = if delivered > i64::from(inner.config.max_deliveries) {
            inner.metrics.given_up.fetch_add(1, Ordering::Relaxed);
            Some(plan.failed_row(
                k,
                format!(
                    "its worker was lost {} times (the most deliveries allowed)",
                    inner.config.max_deliveries
                ),
            ))
        } else {
            let limits = Limits { max_steps: work.max_steps, max_vehicles: work.max_vehicles };
            let chunk_vehicle_steps = inner.registry.config.chunk_vehicle_steps;
            let stop = Arc::new(AtomicBool::new(false));
            let (me, p, halt) = (self.clone(), plan.clone(), stop.clone());
            let mut run = tokio::task::spawn_blocking(move || {
                let stop = || {
                    halt.load(Ordering::Relaxed)
                        || me.is_closing()
                        || lock(&me.inner.cancelled_sweeps).contains(&id)
                };
                // Nothing else waits for this thread: a variant runs to its end here.
                match run_variant(&p, Work::New(k), &limits, chunk_vehicle_steps, stop, |_| false) {
                    VariantEnd::Row(row) => Some(row),
                    VariantEnd::Stopped | VariantEnd::SetAside(_) => None,
                }
            });
            let mut progress = tokio::time::interval(inner.config.ack_wait / 3);
            progress.tick().await;
            loop {
                tokio::select! {
                    r = &mut run => break r?,
                    _ = progress.tick() => {
                        if message.ack_with(AckKind::Progress).await.is_err() {
                            stop.store(true, Ordering::Relaxed);
                        }
                    }
                }
            }
        };
        let Some(row) = row else {
            // Stopped: cancelled (drop it) or this worker is closing (hand it back).
            if self.is_closing() {
                return self.hand_back(&message).await;
            }
            return ack(&message).await;
        };
        let stored =
            StoredRow { variant: row.variant, row_json: crate::store::records::row_json(&row) };
        let store = inner.store.clone();
        blocking(move || store.record_sweep_rows(&id, &[stored])).await??;
        inner.metrics.variants_done.fetch_add(1, Ordering::Relaxed);
        message.double_ack().await?;
        Ok(())
    }

    /// The worker's counters in Prometheus text format.
    pub fn render_metrics(&self) -> String {
        let m = &self.inner.metrics;
        let e = &self.inner.registry.metrics;
        format!(
            "# HELP shoal_worker_sessions_ended_total Sessions run to an end by this worker.\n\
             # TYPE shoal_worker_sessions_ended_total counter\n\
             shoal_worker_sessions_ended_total {}\n\
             # HELP shoal_worker_variants_done_total Sweep variants whose row this worker stored.\n\
             # TYPE shoal_worker_variants_done_total counter\n\
             shoal_worker_variants_done_total {}\n\
             # HELP shoal_worker_given_up_total Messages given up after too many deliveries.\n\
             # TYPE shoal_worker_given_up_total counter\n\
             shoal_worker_given_up_total {}\n\
             # HELP shoal_worker_handed_back_total Messages handed back at shutdown.\n\
             # TYPE shoal_worker_handed_back_total counter\n\
             shoal_worker_handed_back_total {}\n\
             # HELP shoal_worker_sessions_running Sessions running on this worker now.\n\
             # TYPE shoal_worker_sessions_running gauge\n\
             shoal_worker_sessions_running {}\n\
             # HELP shoal_vehicle_steps_total Vehicle-steps of sessions integrated here.\n\
             # TYPE shoal_vehicle_steps_total counter\n\
             shoal_vehicle_steps_total {}\n",
            m.sessions_ended.load(Ordering::Relaxed),
            m.variants_done.load(Ordering::Relaxed),
            m.given_up.load(Ordering::Relaxed),
            m.handed_back.load(Ordering::Relaxed),
            self.inner.registry.counts().running,
            e.vehicle_steps.load(Ordering::Relaxed),
        )
    }
}

/// One message from a pull consumer, or `None` after [`PULL_WAIT`] without one.
async fn pull_one(consumer: &async_nats::jetstream::consumer::PullConsumer) -> Option<Message> {
    let mut batch = match consumer.fetch().max_messages(1).expires(PULL_WAIT).messages().await {
        Ok(b) => b,
        Err(e) => {
            tracing::warn!("pull failed: {e}");
            tokio::time::sleep(PULL_WAIT).await;
            return None;
        }
    };
    match batch.next().await {
        Some(Ok(m)) => Some(m),
        Some(Err(e)) => {
            tracing::warn!("pull failed: {e}");
            None
        }
        None => None,
    }
}

fn message_id(message: &Message) -> Option<Uuid> {
    serde_json::from_slice::<SessionWork>(&message.payload).ok().map(|w| w.id)
}

async fn ack(message: &Message) -> Result<(), super::BrokerError> {
    message.double_ack().await?;
    Ok(())
}

/// Publishes one run message and waits for the stream to store it.
async fn publish_run(
    conn: &Connection,
    subject: &str,
    kind: &str,
    step: Option<u64>,
    body: Vec<u8>,
) -> Result<(), super::BrokerError> {
    let mut headers = async_nats::HeaderMap::new();
    headers.insert(KIND_HEADER, kind);
    if let Some(step) = step {
        headers.insert(STEP_HEADER, step.to_string().as_str());
    }
    conn.js.publish_with_headers(subject.to_string(), headers, body.into()).await?.await?;
    Ok(())
}
