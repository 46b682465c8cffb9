//! Cluster mode: the same binary as API nodes and workers over NATS JetStream (the broker) and
//! PostgreSQL (the store, [`crate::store::PgStore`]). Nothing here is a protocol of our own:
//! delivery, redelivery and ordering are JetStream's.
//!
//! - **Work** (stream `SHOAL_WORK`, work-queue retention): one message per session
//!   (`shoal.work.session`) and one per sweep variant (`shoal.work.variant.<sweep>`), pulled
//!   by workers through two durable consumers with explicit acks. A worker that stops acking
//!   (killed) has its message redelivered after `ack_wait`; a running session or variant sends
//!   progress acks. A message delivered more than `max_deliveries` times is given up: the
//!   session ends `failed`, the variant gets a `failed` row, both with the reason.
//! - **Runs** (stream `SHOAL_RUNS`, limits retention, one subject `shoal.run.<session>` per
//!   session): the worker publishes `start`, then batches of recorded frames and events, then
//!   `end` (after the run is stored). Any API node follows a session with an ordered consumer
//!   from the stream's start, so a late joiner gets everything, and a run redelivered to a
//!   second worker (which starts again from step 0: runs are deterministic) is deduplicated by
//!   step: entries up to the last step applied are skipped.
//! - **Control** (core NATS, `shoal.control.session.<id>`, `shoal.control.sweep.<id>`):
//!   cancel, pause and resume reach whichever worker holds the work. Not yet-started variants
//!   of a cancelled sweep are purged from the work stream.
//! - **Controllers** (core NATS, `shoal.controller.<id>.…`, `controllers.rs`): an external
//!   controller attached to any API node is relayed to the worker running its session, which
//!   drives it as the embedded server does.
//!
//! The Debian `nats-server` 2.9 has streams and consumers but no key-value buckets; none are
//! used. Sweep rows go to PostgreSQL (once per variant), where API nodes read them.

pub mod api;
pub mod codec;
pub mod controllers;
pub mod operator;
pub mod worker;

use async_nats::jetstream::{self, consumer, stream};
use std::time::Duration;

pub use api::Broker;
pub use controllers::ControllerRelay;

/// Settings shared by API nodes and workers.
#[derive(Debug, Clone)]
pub struct ClusterConfig {
    /// NATS server, e.g. `nats://127.0.0.1:4222`.
    pub nats_url: String,
    /// PostgreSQL, e.g. `postgres://shoal:secret@127.0.0.1:5432/shoal`.
    pub database_url: String,
    /// How long a worker may go without acking before its work is redelivered.
    pub ack_wait: Duration,
    /// Deliveries of one message before it is given up (`failed`).
    pub max_deliveries: u32,
    /// How long a session's frames stay in the runs stream (late joiners after that read the
    /// stored run).
    pub runs_max_age: Duration,
}

impl ClusterConfig {
    /// Defaults: ack wait 30 s, 3 deliveries, runs kept 1 h.
    pub fn new(nats_url: impl Into<String>, database_url: impl Into<String>) -> Self {
        Self {
            nats_url: nats_url.into(),
            database_url: database_url.into(),
            ack_wait: Duration::from_secs(30),
            max_deliveries: 3,
            runs_max_age: Duration::from_secs(3600),
        }
    }
}

/// Stream of work messages.
pub const WORK_STREAM: &str = "SHOAL_WORK";
/// Stream of run messages.
pub const RUNS_STREAM: &str = "SHOAL_RUNS";
/// Subject of session work.
pub const SESSION_WORK: &str = "shoal.work.session";
/// Durable consumer of session work.
const SESSIONS_CONSUMER: &str = "sessions";
/// Durable consumer of variant work.
const VARIANTS_CONSUMER: &str = "variants";

/// Subject of a sweep's variants.
pub fn variant_subject(sweep: &uuid::Uuid) -> String {
    format!("shoal.work.variant.{sweep}")
}

/// Subject of a session's run.
pub fn run_subject(session: &uuid::Uuid) -> String {
    format!("shoal.run.{session}")
}

/// Subject of requests on a session.
pub fn session_control_subject(session: &uuid::Uuid) -> String {
    format!("shoal.control.session.{session}")
}

/// Subject of requests on a sweep.
pub fn sweep_control_subject(sweep: &uuid::Uuid) -> String {
    format!("shoal.control.sweep.{sweep}")
}

/// Header naming a run message's kind: `start`, `batch` or `end`.
pub const KIND_HEADER: &str = "Shoal-Kind";
/// Header of a batch: the last step it holds.
pub const STEP_HEADER: &str = "Shoal-Step";

/// A connection to the broker with its streams in place.
#[derive(Clone, Debug)]
pub struct Connection {
    /// Core NATS (control messages).
    pub client: async_nats::Client,
    /// JetStream.
    pub js: jetstream::Context,
    /// The work stream.
    pub work: stream::Stream,
    /// The runs stream.
    pub runs: stream::Stream,
}

/// Why the broker could not be used.
pub type BrokerError = Box<dyn std::error::Error + Send + Sync>;

impl Connection {
    /// Connects and creates the streams if they are missing (every process does; creation is
    /// idempotent).
    pub async fn open(config: &ClusterConfig) -> Result<Self, BrokerError> {
        let client = async_nats::ConnectOptions::new()
            .name("shoal")
            .retry_on_initial_connect()
            .connection_timeout(Duration::from_secs(5))
            .connect(&config.nats_url)
            .await?;
        let js = jetstream::new(client.clone());
        let work = js
            .get_or_create_stream(stream::Config {
                name: WORK_STREAM.into(),
                subjects: vec!["shoal.work.>".into()],
                retention: stream::RetentionPolicy::WorkQueue,
                storage: stream::StorageType::File,
                // Re-publication within this window (an API node's retry) is dropped.
                duplicate_window: Duration::from_secs(120),
                ..Default::default()
            })
            .await?;
        let runs = js
            .get_or_create_stream(stream::Config {
                name: RUNS_STREAM.into(),
                subjects: vec!["shoal.run.>".into()],
                retention: stream::RetentionPolicy::Limits,
                storage: stream::StorageType::File,
                max_age: config.runs_max_age,
                ..Default::default()
            })
            .await?;
        Ok(Self { client, js, work, runs })
    }

    /// Creates the work consumers if they are missing (workers do, at start). Their ack wait
    /// and delivery cap are those of the worker that created them: give every worker the same.
    pub async fn ensure_consumers(&self, config: &ClusterConfig) -> Result<(), BrokerError> {
        for (name, filter) in [
            (SESSIONS_CONSUMER, SESSION_WORK.to_string()),
            (VARIANTS_CONSUMER, "shoal.work.variant.>".into()),
        ] {
            self.work
                .get_or_create_consumer(
                    name,
                    consumer::pull::Config {
                        durable_name: Some(name.into()),
                        filter_subject: filter,
                        ack_policy: consumer::AckPolicy::Explicit,
                        ack_wait: config.ack_wait,
                        // One delivery beyond the allowed ones: the worker that gets it records
                        // the failure instead of running it.
                        max_deliver: i64::from(config.max_deliveries) + 1,
                        max_ack_pending: 100_000,
                        ..Default::default()
                    },
                )
                .await?;
        }
        Ok(())
    }

    /// The durable consumer of session work.
    pub async fn sessions(&self) -> Result<consumer::PullConsumer, BrokerError> {
        self.work.get_consumer(SESSIONS_CONSUMER).await
    }

    /// The durable consumer of variant work.
    pub async fn variants(&self) -> Result<consumer::PullConsumer, BrokerError> {
        self.work.get_consumer(VARIANTS_CONSUMER).await
    }
}

/// Answers the requests on `subject` (the reply body `answer` makes of each payload, one at a
/// time) until `log` ends: how a worker serves a session it runs (controllers' attaches,
/// operator commands). `what` names them in the log.
pub(crate) async fn answer_while_live<F>(
    client: &async_nats::Client,
    subject: String,
    log: &crate::engine::FrameLog,
    what: &str,
    mut answer: impl FnMut(bytes::Bytes) -> F,
) where
    F: std::future::Future<Output = Vec<u8>>,
{
    use futures_util::StreamExt;
    let mut requests = match client.subscribe(subject.clone()).await {
        Ok(s) => s,
        Err(e) => {
            tracing::error!(subject, "cannot take {what}: {e}");
            return;
        }
    };
    let mut changes = log.subscribe();
    loop {
        changes.borrow_and_update();
        if log.end().is_some() {
            return;
        }
        tokio::select! {
            _ = changes.changed() => {}
            request = requests.next() => {
                let Some(request) = request else { return };
                let Some(reply) = request.reply.clone() else { continue };
                let body = answer(request.payload.clone()).await;
                if let Err(e) = client.publish(reply, body.into()).await {
                    tracing::warn!(subject, "could not answer one of the {what}: {e}");
                }
            }
        }
    }
}

/// Runs blocking work (a store call) off the async threads.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, BrokerError> {
    Ok(tokio::task::spawn_blocking(f).await?)
}
