//! Durable storage of sessions and sweeps: what was submitted, by whom, what happened to it, and the
//! recorded run. The engine writes through [`RunStore`] at admission, at start, now and then
//! while running (the step reached) and at the end (status, summary, events, trajectory), and
//! reads it back at start-up (restart safety) and when a client opens an old run. A sweep is its
//! document, its status and one row per finished variant.
//!
//! [`SqliteStore`] is the embedded implementation (one file, WAL); [`PgStore`] the shared one of
//! a cluster (PostgreSQL), where API nodes and workers write the same tables.

pub mod codec;
mod postgres;
pub mod records;
mod sqlite;

pub use postgres::PgStore;
pub use sqlite::SqliteStore;

use crate::lifecycle::{SessionStatus, SweepStatus};
use uuid::Uuid;

/// Why the store could not do what was asked.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The disk (or quota) under the store is full: nothing more can be written until space
    /// is freed (SQLite's `SQLITE_FULL`, `ENOSPC`, PostgreSQL's `disk_full`), or less than the
    /// reserve for the ends of accepted work is free and new work is refused.
    #[error("the store's disk is full: {0}")]
    Full(String),
    /// The store cannot write now for another reason (an I/O error, a read-only file system, a
    /// database that does not answer).
    #[error("the store cannot write: {0}")]
    Unavailable(String),
    /// The database refused or failed.
    #[error("database: {0}")]
    Database(rusqlite::Error),
    /// PostgreSQL refused or failed.
    #[error("postgres: {0}")]
    Postgres(sqlx::Error),
    /// The data directory or file could not be used.
    #[error("data directory: {0}")]
    Io(std::io::Error),
    /// A stored trajectory could not be decoded.
    #[error(transparent)]
    Codec(#[from] codec::CodecError),
    /// A stored value is not what this version writes.
    #[error("stored data: {0}")]
    Corrupt(String),
}

impl From<rusqlite::Error> for StoreError {
    fn from(e: rusqlite::Error) -> Self {
        match e.sqlite_error_code() {
            Some(rusqlite::ErrorCode::DiskFull) => Self::Full(e.to_string()),
            _ => Self::Database(e),
        }
    }
}

impl From<sqlx::Error> for StoreError {
    fn from(e: sqlx::Error) -> Self {
        // SQLSTATE 53100: disk_full.
        match &e {
            sqlx::Error::Database(d) if d.code().as_deref() == Some("53100") => {
                Self::Full(e.to_string())
            }
            _ => Self::Postgres(e),
        }
    }
}

impl From<std::io::Error> for StoreError {
    fn from(e: std::io::Error) -> Self {
        match e.kind() {
            std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded => {
                Self::Full(e.to_string())
            }
            _ => Self::Io(e),
        }
    }
}

impl StoreError {
    /// Whether the disk under the store is full (a client is told `507`).
    pub fn is_full(&self) -> bool {
        matches!(self, Self::Full(_))
    }

    /// Whether the error says the store cannot write now, rather than that one request or
    /// one stored value is wrong: a full disk, an I/O error, a database that is locked,
    /// read-only, damaged or unreachable (a client is told `503`, or `507` when full).
    pub fn is_unwritable(&self) -> bool {
        use rusqlite::ErrorCode as C;
        match self {
            Self::Full(_) | Self::Unavailable(_) | Self::Io(_) => true,
            Self::Database(e) => matches!(
                e.sqlite_error_code(),
                Some(
                    C::SystemIoFailure
                        | C::CannotOpen
                        | C::ReadOnly
                        | C::DatabaseBusy
                        | C::DatabaseLocked
                        | C::DatabaseCorrupt
                        | C::NotADatabase
                        | C::OutOfMemory
                )
            ),
            Self::Postgres(e) => match e {
                sqlx::Error::Database(d) => {
                    // Classes 08 (connection), 53 (insufficient resources), 57 (operator
                    // intervention, e.g. shutting down), 58 (system error).
                    d.code()
                        .is_some_and(|c| ["08", "53", "57", "58"].iter().any(|k| c.starts_with(k)))
                }
                sqlx::Error::Io(_)
                | sqlx::Error::Tls(_)
                | sqlx::Error::PoolTimedOut
                | sqlx::Error::PoolClosed
                | sqlx::Error::WorkerCrashed => true,
                _ => false,
            },
            Self::Codec(_) | Self::Corrupt(_) => false,
        }
    }
}

/// A stored row that start-up could not read: left unchanged where it is (nothing is deleted),
/// named in the store's `quarantine` table and in the log, and kept out of the registry.
#[derive(Debug, Clone, PartialEq)]
pub struct Quarantined {
    /// `session` or `sweep`.
    pub kind: &'static str,
    /// The row's id as stored (it may not be a valid UUID).
    pub id: String,
    /// Why it does not read.
    pub reason: String,
}

/// How often a store that reported a failed write is probed by a small write of its own when
/// asked whether it can write (`RunStore::writable`), and how long a failure stands unprobed.
pub const PROBE_EVERY: std::time::Duration = std::time::Duration::from_secs(2);

/// Whether a store's writes go through, as its own writes and probes found: the last failure
/// stands until a write succeeds. Logged once when it starts failing and once when it recovers.
#[derive(Debug, Default)]
pub(crate) struct WriteHealth {
    state: std::sync::Mutex<HealthState>,
}

#[derive(Debug, Default)]
struct HealthState {
    /// The last failure (full disk?, what it said), until a write succeeds.
    failure: Option<(bool, String)>,
    /// When a write last succeeded or failed.
    last_write: Option<std::time::Instant>,
}

impl WriteHealth {
    fn lock(&self) -> std::sync::MutexGuard<'_, HealthState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Notes the outcome of a write and passes it on.
    pub(crate) fn observe<T>(&self, result: Result<T, StoreError>) -> Result<T, StoreError> {
        let mut st = self.lock();
        match &result {
            Ok(_) => {
                if let Some((_, was)) = st.failure.take() {
                    tracing::info!("the store can write again (it failed with: {was})");
                }
                st.last_write = Some(std::time::Instant::now());
            }
            Err(e) if e.is_unwritable() => {
                if st.failure.is_none() {
                    tracing::warn!(
                        "the store cannot write: {e}; new sessions and sweeps are refused and \
                         /readyz answers 503 until a write succeeds"
                    );
                }
                st.failure = Some((e.is_full(), e.to_string()));
                st.last_write = Some(std::time::Instant::now());
            }
            Err(_) => {}
        }
        result
    }

    /// The standing failure as an error, if any.
    pub(crate) fn failure(&self) -> Option<StoreError> {
        self.lock().failure.as_ref().map(|(full, what)| {
            if *full {
                StoreError::Full(what.clone())
            } else {
                StoreError::Unavailable(what.clone())
            }
        })
    }

    /// Whether no write has succeeded or failed for `PROBE_EVERY`: time to probe.
    pub(crate) fn probe_due(&self) -> bool {
        self.lock().last_write.is_none_or(|t| t.elapsed() >= PROBE_EVERY)
    }
}

/// A session as admitted: written before the client hears `201 Created`.
#[derive(Debug, Clone)]
pub struct NewSession<'a> {
    /// Session id.
    pub id: Uuid,
    /// Creation order (continues across restarts).
    pub seq: u64,
    /// The user who submitted it (`None` without authentication).
    pub owner: Option<&'a str>,
    /// Creation time [s since the Unix epoch].
    pub created_unix_s: f64,
    /// The scenario document as submitted.
    pub document: &'a str,
}

/// How a session ended, with its recorded run.
#[derive(Debug, Clone)]
pub struct RunEnd<'a> {
    /// `completed`, `cancelled`, `failed` or `interrupted`.
    pub status: SessionStatus,
    /// Why, when it did not complete.
    pub reason: Option<&'a str>,
    /// Steps done.
    pub step: u64,
    /// Start and end [s since the Unix epoch] and wall time [s].
    pub started_unix_s: Option<f64>,
    /// End time [s since the Unix epoch].
    pub finished_unix_s: f64,
    /// Wall time from start to end [s].
    pub wall_s: Option<f64>,
    /// The summary as JSON ([`records::summary_json`]; absent when the simulation panicked).
    pub summary_json: Option<String>,
    /// The events kept, as JSON ([`records::events_json`]).
    pub events_json: String,
    /// Events raised but not kept (beyond the per-session cap).
    pub events_dropped: u64,
    /// Recorded frames in `trajectory`.
    pub n_frames: u64,
    /// The recorded frames, as [`codec::encode`] writes them.
    pub trajectory: Vec<u8>,
    /// Under external control, the command log ([`records::commands_json`]), written in the
    /// same transaction; `None` drops a log a previous run of the session left.
    pub commands_json: Option<String>,
}

/// A stored session without its recorded run (what start-up and listings need).
#[derive(Debug, Clone)]
pub struct StoredSession {
    /// Session id.
    pub id: Uuid,
    /// Creation order.
    pub seq: u64,
    /// Who submitted it.
    pub owner: Option<String>,
    /// The scenario document as submitted.
    pub document: String,
    /// Status at the last write (after [`RunStore::recover`]: never `running`).
    pub status: SessionStatus,
    /// Why it did not complete.
    pub reason: Option<String>,
    /// Steps done at the last write.
    pub step: u64,
    /// Creation, start and end times [s since the Unix epoch].
    pub created_unix_s: f64,
    /// Start time.
    pub started_unix_s: Option<f64>,
    /// End time.
    pub finished_unix_s: Option<f64>,
    /// Wall time from start to end [s].
    pub wall_s: Option<f64>,
    /// The summary as JSON ([`records::summary_json`]).
    pub summary_json: Option<String>,
    /// Recorded frames stored.
    pub n_frames: u64,
    /// Bytes of the stored trajectory blob.
    pub trajectory_bytes: u64,
}

/// A stored session's recorded run.
#[derive(Debug, Clone)]
pub struct StoredRun {
    /// The trajectory blob ([`codec::encode`]).
    pub trajectory: Vec<u8>,
    /// The events as JSON ([`records::events_json`]).
    pub events_json: String,
    /// Events raised but not kept.
    pub events_dropped: u64,
}

/// A sweep as admitted: written before the client hears `201 Created`.
#[derive(Debug, Clone)]
pub struct NewSweep<'a> {
    /// Sweep id.
    pub id: Uuid,
    /// Who submitted it.
    pub owner: Option<&'a str>,
    /// Creation time [s since the Unix epoch].
    pub created_unix_s: f64,
    /// The sweep document as submitted.
    pub document: &'a str,
}

/// One stored result row of a sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredRow {
    /// Variant number.
    pub variant: u64,
    /// The row as JSON ([`records::row_json`]).
    pub row_json: String,
}

/// A stored sweep with its rows, in the order they finished.
#[derive(Debug, Clone)]
pub struct StoredSweep {
    /// Sweep id.
    pub id: Uuid,
    /// Who submitted it.
    pub owner: Option<String>,
    /// The sweep document as submitted.
    pub document: String,
    /// `queued`, `running`, `completed` or `cancelled`.
    pub status: SweepStatus,
    /// Creation, start and end [s since the Unix epoch].
    pub created_unix_s: f64,
    /// Start time.
    pub started_unix_s: Option<f64>,
    /// End time.
    pub finished_unix_s: Option<f64>,
    /// The rows so far, in completion order.
    pub rows: Vec<StoredRow>,
}

/// Durable storage of sessions. Every call blocks on I/O: call it from worker threads or
/// `spawn_blocking`, never on the async runtime's threads. Each call is one transaction.
pub trait RunStore: Send + Sync + std::fmt::Debug {
    /// Records a newly admitted session as `queued`. New work: refused with
    /// [`StoreError::Full`] while less than the store's reserve of free space is left.
    fn insert(&self, session: &NewSession<'_>) -> Result<(), StoreError>;
    /// Records that a worker began the session.
    fn mark_running(&self, id: &Uuid, started_unix_s: f64) -> Result<(), StoreError>;
    /// Records the step a running session has reached (for `interrupted` after a crash).
    fn record_progress(&self, id: &Uuid, step: u64) -> Result<(), StoreError>;
    /// Records the end of a session with its run; returns once it is durable.
    fn finish(&self, id: &Uuid, end: &RunEnd<'_>) -> Result<(), StoreError>;
    /// Makes an ended session `queued` again (its old run is dropped), for a re-run. New
    /// work, as `insert`. Its command log stays until the new run's end replaces it: a
    /// cluster's worker replays it from here.
    fn requeue(&self, id: &Uuid) -> Result<(), StoreError>;
    /// At start-up: marks sessions left `running` by the previous process as `interrupted`,
    /// then returns every session, oldest first; a row that does not read (an unknown status,
    /// an id that is not a UUID) comes back as `Err`, to be quarantined. If the marking cannot
    /// be written (a full disk), such sessions are still returned `interrupted` (the store
    /// keeps `running`, which the next start marks): a full disk does not stop start-up.
    fn recover(&self) -> Result<Vec<Result<StoredSession, Quarantined>>, StoreError>;
    /// Names `rows` as the store's quarantined rows (replacing the previous list): the rows
    /// themselves stay unchanged, retention leaves them alone, and an operator finds them in
    /// the `quarantine` table.
    fn quarantine(&self, rows: &[Quarantined]) -> Result<(), StoreError>;
    /// Whether the store can take writes now (`Err` says why not): the last write's outcome,
    /// a small probe write when none went through for [`PROBE_EVERY`], and (SQLite) the free
    /// space left. For readiness; cheap enough to ask at every `/readyz`.
    fn writable(&self) -> Result<(), StoreError>;
    /// One stored session (`None`: no such session).
    fn load_session(&self, id: &Uuid) -> Result<Option<StoredSession>, StoreError>;
    /// The recorded run of an ended session (`None`: no such session or no run stored).
    fn load_run(&self, id: &Uuid) -> Result<Option<StoredRun>, StoreError>;
    /// The command log of an ended session under external control (`None`: none stored).
    fn load_commands(&self, id: &Uuid) -> Result<Option<String>, StoreError>;
    /// Keeps an operator's command to a session (`body`: [`records::operator_record_json`]) as
    /// its `seq`-th; returns once it is durable. A rerun replays every command kept.
    fn add_operator_command(&self, id: &Uuid, seq: u64, body: &str) -> Result<(), StoreError>;
    /// The operator's commands kept for a session, in order (empty: none).
    fn load_operator_commands(&self, id: &Uuid) -> Result<Vec<String>, StoreError>;
    /// Deletes a session and its run.
    fn delete(&self, id: &Uuid) -> Result<(), StoreError>;
    /// Deletes the oldest ended sessions until at most `max_runs` ended sessions and
    /// `max_bytes` of stored trajectories remain; never a queued or running one, nor a
    /// quarantined one. Returns the ids deleted.
    fn enforce_retention(&self, max_runs: u64, max_bytes: u64) -> Result<Vec<Uuid>, StoreError>;

    /// Records a newly admitted sweep as `queued`. New work, as `insert`.
    fn insert_sweep(&self, sweep: &NewSweep<'_>) -> Result<(), StoreError>;
    /// Records a sweep's status (`running` sets its start, `completed`/`cancelled` its end). An
    /// ended sweep stays ended: only a `queued` or `running` one changes.
    fn mark_sweep(&self, id: &Uuid, status: SweepStatus, at_unix_s: f64) -> Result<(), StoreError>;
    /// Appends result rows (a row already stored for its variant is kept, not duplicated). The
    /// rows of a sweep that is cancelled or deleted are dropped quietly.
    fn record_sweep_rows(&self, id: &Uuid, rows: &[StoredRow]) -> Result<(), StoreError>;
    /// One sweep with its rows (`None`: no such sweep).
    fn load_sweep(&self, id: &Uuid) -> Result<Option<StoredSweep>, StoreError> {
        Ok(self.load_sweeps()?.into_iter().filter_map(Result::ok).find(|s| s.id == *id))
    }
    /// Every sweep with its rows, oldest first; a sweep whose id does not read comes back as
    /// `Err`, to be quarantined.
    fn load_sweeps(&self) -> Result<Vec<Result<StoredSweep, Quarantined>>, StoreError>;
    /// Deletes a sweep and its rows.
    fn delete_sweep(&self, id: &Uuid) -> Result<(), StoreError>;
}
