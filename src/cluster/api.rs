//! The API node's side: [`Broker`] is the engine's executor on a cluster. It publishes work,
//! follows each session's run subject into the session's frame log, follows each sweep's rows
//! in the store, and passes cancel, pause and resume on.

use super::codec::{self, ControlMessage, RunEndMessage, RunStart, SessionWork, VariantWork};
use super::{
    Connection, KIND_HEADER, SESSION_WORK, STEP_HEADER, run_subject, session_control_subject,
    sweep_control_subject, variant_subject,
};
use crate::engine::{
    EndInfo, Executor, ExecutorStats, OperateError, Registry, Session, Start, StoredRunning,
    SweepJob,
};
use crate::lifecycle::{SessionStatus, SweepStatus};
use crate::sim::control::Control;
use crate::sim::world::{OperatorCommand, OperatorRecord};
use crate::store::{PgStore, RunStore, StoreError, StoredSession, StoredSweep};
use async_nats::jetstream::consumer;
use futures_util::StreamExt;
use std::sync::Arc;
use std::time::Duration;
use uuid::Uuid;

/// How long a cancelled running session waits for its worker's end before it is ended here.
const CANCEL_ANSWER_WAIT: Duration = Duration::from_secs(5);

/// How often a followed sweep's new rows are read from the store.
const ROWS_POLL: Duration = Duration::from_millis(200);

/// Pause before a lost run subscription is opened again.
const RESUBSCRIBE_AFTER: Duration = Duration::from_secs(1);

/// Variant messages published before their acks are awaited.
const PUBLISH_WINDOW: usize = 1024;

/// The engine's executor on a cluster: the broker and the shared store. Nothing is stepped
/// here: the registry keeps each session's log, fed from its run subject.
#[derive(Debug, Clone)]
pub struct Broker {
    conn: Connection,
    store: Arc<PgStore>,
    runtime: tokio::runtime::Handle,
    /// The engine's registry: where a session ended here (cancelled while queued, or with no
    /// worker to answer) is written through.
    registry: Arc<Registry>,
}

/// Whether a variant message carries the id that lets the stream drop a second copy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MessageIds {
    /// `<sweep>.<k>`: a second publication within the stream's window is dropped.
    Deduplicated,
    /// None: every message is new (a re-publication after a loss, whose ids the stream may
    /// still hold).
    Fresh,
}

impl Broker {
    /// A broker on an open connection over `registry`; its tasks run on `runtime`.
    pub(crate) fn new(
        conn: Connection,
        store: Arc<PgStore>,
        runtime: tokio::runtime::Handle,
        registry: Arc<Registry>,
    ) -> Self {
        Self { conn, store, runtime, registry }
    }

    fn publish_control(&self, subject: String, message: &ControlMessage) {
        let client = self.conn.client.clone();
        let body = serde_json::to_vec(message).unwrap_or_default();
        self.runtime.spawn(async move {
            if let Err(e) = client.publish(subject, body.into()).await {
                tracing::error!("could not publish a control message: {e}");
            }
        });
    }

    /// Publishes a session's work message (a re-run: after purging its old run's messages,
    /// which would replay into the new one).
    fn publish_session(&self, id: Uuid, start: Start, replay: bool) -> Result<(), String> {
        let conn = self.conn.clone();
        self.runtime.block_on(async move {
            if start == Start::Rerun {
                conn.runs.purge().filter(run_subject(&id)).await.map_err(|e| e.to_string())?;
            }
            let mut headers = async_nats::HeaderMap::new();
            // The same id twice within the stream's window is dropped (a retry); a re-run is
            // a new message.
            let msg_id = match start {
                Start::Rerun => format!("{id}.{}", Uuid::new_v4()),
                Start::New | Start::Follow => id.to_string(),
            };
            headers.insert("Nats-Msg-Id", msg_id.as_str());
            let body =
                serde_json::to_vec(&SessionWork { id, replay }).map_err(|e| e.to_string())?;
            conn.js
                .publish_with_headers(SESSION_WORK, headers, body.into())
                .await
                .map_err(|e| e.to_string())?
                .await
                .map_err(|e| e.to_string())?;
            Ok::<_, String>(())
        })
    }

    /// Follows a session's run into it from the run stream's start, until it ends.
    fn follow(&self, session: &Arc<Session>) {
        let (runs, session) = (self.conn.runs.clone(), session.clone());
        let registry = self.registry.clone();
        self.runtime.spawn(async move {
            // Step 0 is in the log from admission (not under external control, where frame 0
            // waits for the first command); a redelivered run repeats the steps before the last
            // applied, and so does a replay after a lost subscription.
            let external = matches!(session.scenario.control, Control::External(_));
            if external {
                session.mark_relayed();
            }
            let mut applied = (!external).then_some(0u64);
            loop {
                match follow_session(&runs, &registry, &session, &mut applied).await {
                    Ok(()) => return,
                    Err(e) if session.status().is_final() => {
                        tracing::warn!(session = %session.id, "run stream: {e}");
                        return;
                    }
                    Err(e) => {
                        tracing::warn!(session = %session.id, "lost the run stream, replaying: {e}");
                        tokio::time::sleep(RESUBSCRIBE_AFTER).await;
                    }
                }
            }
        });
    }
}

impl Executor for Broker {
    fn start_session(&self, session: &Arc<Session>, start: Start) -> Result<(), String> {
        session.drop_world();
        if start != Start::Follow {
            self.publish_session(session.id, start, session.replays())
                .map_err(|e| format!("the broker refused it: {e}"))?;
        }
        self.follow(session);
        Ok(())
    }

    fn stop_session(&self, session: &Arc<Session>, status: SessionStatus, reason: &str) {
        // A running one is ended by its worker (with the summary) and the relay closes it
        // here; the relay ends it itself if no worker answers.
        if session.stop_followed(status, reason, self.registry.durable.as_ref()) {
            let message = ControlMessage::Cancel { reason: reason.to_string() };
            self.publish_control(session_control_subject(&session.id), &message);
        }
    }

    fn pause(&self, session: &Arc<Session>) {
        self.publish_control(session_control_subject(&session.id), &ControlMessage::Pause);
    }

    fn resume(&self, session: &Arc<Session>) {
        self.publish_control(session_control_subject(&session.id), &ControlMessage::Resume);
    }

    fn start_sweep(&self, job: &Arc<SweepJob>, start: Start) -> Result<(), String> {
        match start {
            Start::New | Start::Rerun => {
                let all: Vec<u64> = (0..job.sweep.total()).collect();
                let (js, ids) = (self.conn.js.clone(), MessageIds::Deduplicated);
                self.runtime
                    .block_on(publish_variants(js, job.clone(), all, ids))
                    .map_err(|e| format!("the broker refused it: {e}"))?;
            }
            Start::Follow => {
                // Restored after a restart: if variants were lost (the node died while
                // publishing them), those without a row are published again.
                let (work, js, job) = (self.conn.work.clone(), self.conn.js.clone(), job.clone());
                self.runtime.spawn(async move {
                    if let Err(e) = republish_missing(work, js, job.clone()).await {
                        tracing::error!(sweep = %job.id, "could not check the sweep's variants: {e}");
                    }
                });
            }
        }
        let (store, job) = (self.store.clone(), job.clone());
        self.runtime.spawn(async move { follow_sweep(store, job).await });
        Ok(())
    }

    fn sweep_unblocked(&self, _job: &Arc<SweepJob>) {
        // Its rows are stored by the workers: none waits here.
    }

    fn cancel_sweep(&self, id: &Uuid) {
        let work = self.conn.work.clone();
        let subject = variant_subject(id);
        self.runtime.spawn(async move {
            if let Err(e) = work.purge().filter(subject).await {
                tracing::error!("could not purge a cancelled sweep's variants: {e}");
            }
        });
        let message = ControlMessage::Cancel { reason: "cancelled by a client".into() };
        self.publish_control(sweep_control_subject(id), &message);
    }

    fn stored_running(&self) -> StoredRunning {
        StoredRunning::Followed
    }

    fn session_elsewhere(&self, id: &Uuid) -> Result<Option<StoredSession>, StoreError> {
        self.store.load_session(id)
    }

    fn sweep_elsewhere(&self, id: &Uuid) -> Result<Option<StoredSweep>, StoreError> {
        self.store.load_sweep(id)
    }

    fn begin_shutdown(&self) {
        // Their workers go on; another API node (or this one, restarted) follows them.
    }

    fn shutdown(&self) {}

    fn is_ready(&self) -> bool {
        true
    }

    fn stats(&self) -> ExecutorStats {
        // Nothing queues here: the work stream is the queue.
        ExecutorStats::default()
    }

    fn command_taken(&self, _session: &Arc<Session>) {
        // Never called: controllers attach on the worker (`controller_relay`).
    }

    fn relay_operator(
        &self,
        session: &Arc<Session>,
        command: &OperatorCommand,
        at_s: Option<f64>,
    ) -> Option<Result<OperatorRecord, OperateError>> {
        let client = self.conn.client.clone();
        Some(self.runtime.block_on(super::operator::relay(&client, session, command, at_s)))
    }

    fn restart_wait(&self, _session: &Arc<Session>, _due: std::time::Instant) {
        // Never called, as `command_taken`.
    }
}

/// Publishes variants `ks` of `job`, `PUBLISH_WINDOW` acks in flight at a time, with message
/// ids as `ids` says.
async fn publish_variants(
    js: async_nats::jetstream::Context,
    job: Arc<SweepJob>,
    ks: Vec<u64>,
    ids: MessageIds,
) -> Result<(), String> {
    let (id, limits) = (job.id, job.limits);
    let subject = variant_subject(&id);
    let mut pending = Vec::with_capacity(PUBLISH_WINDOW);
    let n = ks.len();
    for (i, k) in ks.into_iter().enumerate() {
        let mut headers = async_nats::HeaderMap::new();
        if ids == MessageIds::Deduplicated {
            headers.insert("Nats-Msg-Id", format!("{id}.{k}").as_str());
        }
        let work = VariantWork {
            sweep: id,
            k,
            max_steps: limits.max_steps,
            max_vehicles: limits.max_vehicles,
        };
        let body = serde_json::to_vec(&work).map_err(|e| e.to_string())?;
        let ack = js
            .publish_with_headers(subject.clone(), headers, body.into())
            .await
            .map_err(|e| e.to_string())?;
        pending.push(ack);
        if pending.len() == PUBLISH_WINDOW || i + 1 == n {
            for ack in pending.drain(..) {
                ack.await.map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(())
}

/// Publishes again the variants of a restored sweep that have neither a row nor a message.
async fn republish_missing(
    work: async_nats::jetstream::stream::Stream,
    js: async_nats::jetstream::Context,
    job: Arc<SweepJob>,
) -> Result<(), super::BrokerError> {
    let subject = variant_subject(&job.id);
    let mut counts = work.info_with_subjects(&subject).await?;
    let mut queued = 0usize;
    while let Some(entry) = counts.next().await {
        queued += entry?.1;
    }
    let done: std::collections::HashSet<u64> =
        job.rows_by_variant().into_iter().map(|r| r.variant).collect();
    let total = job.sweep.total();
    if done.len() as u64 + queued as u64 >= total {
        return Ok(());
    }
    // Which of them are still queued is not known: each not done is published again (a
    // variant run twice is stored once).
    let missing: Vec<u64> = (0..total).filter(|k| !done.contains(k)).collect();
    tracing::warn!(sweep = %job.id, queued, done = done.len(), "publishing its variants again");
    publish_variants(js, job, missing, MessageIds::Fresh).await.map_err(Into::into)
}

/// Follows a session's run subject from its first message into the session, until the run
/// ends (here or on its worker).
async fn follow_session(
    runs: &async_nats::jetstream::stream::Stream,
    registry: &Arc<Registry>,
    session: &Arc<Session>,
    applied: &mut Option<u64>,
) -> Result<(), super::BrokerError> {
    let consumer = runs
        .create_consumer(consumer::pull::OrderedConfig {
            filter_subject: run_subject(&session.id),
            deliver_policy: consumer::DeliverPolicy::All,
            ..Default::default()
        })
        .await?;
    let mut messages = consumer.messages().await?;
    let mut cancel_deadline = None;
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    loop {
        tokio::select! {
            next = messages.next() => {
                let Some(message) = next else { return Err("the run stream closed".into()) };
                let message = message?;
                let kind = message
                    .headers
                    .as_ref()
                    .and_then(|h| h.get(KIND_HEADER))
                    .map(|v| v.as_str().to_string())
                    .unwrap_or_default();
                match kind.as_str() {
                    "start" => {
                        let start: RunStart = serde_json::from_slice(&message.payload)?;
                        session.follow_started(crate::lifecycle::from_unix_s(start.started_unix_s));
                    }
                    "batch" => {
                        let step = message
                            .headers
                            .as_ref()
                            .and_then(|h| h.get(STEP_HEADER))
                            .and_then(|v| v.as_str().parse::<u64>().ok())
                            .unwrap_or(0);
                        if applied.is_none_or(|a| step > a) {
                            let batch = codec::decode_batch(&message.payload, *applied)?;
                            session.follow_append(batch, step);
                            *applied = Some(step);
                        }
                    }
                    "end" => {
                        let end: RunEndMessage = serde_json::from_slice(&message.payload)?;
                        let (status, reason) = (end.status, end.reason.clone());
                        session.follow_finish(EndInfo { status, reason, summary: end.summary()? });
                        return Ok(());
                    }
                    other => tracing::warn!(session = %session.id, "unknown run message `{other}`"),
                }
            }
            _ = tick.tick() => {
                if session.status().is_final() {
                    return Ok(()); // ended here (cancelled while queued, deleted)
                }
                if session.cancel_was_requested() {
                    let deadline = *cancel_deadline
                        .get_or_insert_with(|| tokio::time::Instant::now() + CANCEL_ANSWER_WAIT);
                    if tokio::time::Instant::now() >= deadline {
                        // No worker answered (it died meanwhile): end it here and in the store.
                        let (session, registry) = (session.clone(), registry.clone());
                        tokio::task::spawn_blocking(move || {
                            let Some(durable) = registry.durable.as_ref() else { return };
                            session.abandon_followed(
                                SessionStatus::Cancelled,
                                "cancelled by a client (no worker answered)".into(),
                                durable,
                            );
                        })
                        .await?;
                        return Ok(());
                    }
                }
            }
        }
    }
}

/// Follows a sweep's rows in the store into the job until it ends.
async fn follow_sweep(store: Arc<PgStore>, job: Arc<SweepJob>) {
    let mut after = 0i64;
    let mut started = false;
    loop {
        if job.view().status.is_final() {
            return;
        }
        let (s, id) = (store.clone(), job.id);
        let rows = match tokio::task::spawn_blocking(move || s.rows_after(&id, after)).await {
            Ok(Ok(rows)) => rows,
            Ok(Err(e)) => {
                tracing::warn!(sweep = %job.id, "could not read rows: {e}");
                Vec::new()
            }
            Err(e) => {
                tracing::error!(sweep = %job.id, "row reader failed: {e}");
                return;
            }
        };
        let full = rows.len() >= 5000;
        let mut ended = None;
        for (seq, row) in rows {
            after = seq;
            match crate::store::records::row_from_json(&row.row_json) {
                Ok(outcome) => ended = ended.or(job.follow_record(outcome)),
                Err(e) => tracing::error!(sweep = %job.id, "bad stored row: {e}"),
            }
        }
        let now = crate::lifecycle::unix_now_s();
        if !started && after > 0 {
            started = true;
            let (s, id) = (store.clone(), job.id);
            let _ =
                tokio::task::spawn_blocking(move || s.mark_sweep(&id, SweepStatus::Running, now))
                    .await;
        }
        if let Some(status) = ended {
            let (s, id) = (store.clone(), job.id);
            let _ = tokio::task::spawn_blocking(move || s.mark_sweep(&id, status, now)).await;
            return;
        }
        if !full {
            tokio::time::sleep(ROWS_POLL).await;
        }
    }
}
