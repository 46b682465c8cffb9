//! [`RunStore`] on PostgreSQL (sqlx), the store of a cluster: API nodes and workers share it.
//! It differs from the embedded store where many processes write at once:
//! - `finish` and `mark_running` only move a session that has not ended (the first end wins:
//!   a cancel from an API node and the worker's own end may race);
//! - `recover` marks nothing `interrupted`: a running session belongs to a worker, and a
//!   worker that dies has its work redelivered by the broker;
//! - sweep rows carry a sequence number so that API nodes can follow them
//!   ([`PgStore::rows_after`]), and a cancelled sweep takes no more rows.
//!
//! The trait is blocking; each call runs on the store's own small runtime and waits for it,
//! so it may be called from any thread that is not itself polling a future.

use super::{
    NewSession, NewSweep, Quarantined, RunEnd, RunStore, StoreError, StoredRow, StoredRun,
    StoredSession, StoredSweep, WriteHealth,
};
use crate::lifecycle::{SessionStatus, SweepStatus};
use sqlx::postgres::{PgPool, PgPoolOptions, PgRow};
use sqlx::{Executor, Row};
use std::future::Future;
use uuid::Uuid;

/// The schema, applied once under an advisory lock (several processes may start together).
const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS sessions (
    id              TEXT PRIMARY KEY,
    seq             BIGINT NOT NULL,
    owner           TEXT,
    document        TEXT NOT NULL,
    status          TEXT NOT NULL,
    reason          TEXT,
    step            BIGINT NOT NULL DEFAULT 0,
    created_unix_s  DOUBLE PRECISION NOT NULL,
    started_unix_s  DOUBLE PRECISION,
    finished_unix_s DOUBLE PRECISION,
    wall_s          DOUBLE PRECISION,
    summary_json    TEXT
);
CREATE TABLE IF NOT EXISTS runs (
    session_id     TEXT PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
    n_frames       BIGINT NOT NULL,
    trajectory     BYTEA NOT NULL,
    events_json    TEXT NOT NULL,
    events_dropped BIGINT NOT NULL
);
CREATE TABLE IF NOT EXISTS sweeps (
    id              TEXT PRIMARY KEY,
    owner           TEXT,
    document        TEXT NOT NULL,
    status          TEXT NOT NULL,
    created_unix_s  DOUBLE PRECISION NOT NULL,
    started_unix_s  DOUBLE PRECISION,
    finished_unix_s DOUBLE PRECISION
);
CREATE TABLE IF NOT EXISTS sweep_rows (
    seq      BIGSERIAL,
    sweep_id TEXT NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    variant  BIGINT NOT NULL,
    row_json TEXT NOT NULL,
    PRIMARY KEY (sweep_id, variant)
);
CREATE INDEX IF NOT EXISTS sweep_rows_by_seq ON sweep_rows(sweep_id, seq);
CREATE TABLE IF NOT EXISTS quarantine (
    kind      TEXT NOT NULL,
    id        TEXT NOT NULL,
    reason    TEXT NOT NULL,
    at_unix_s DOUBLE PRECISION NOT NULL,
    PRIMARY KEY (kind, id)
);
CREATE TABLE IF NOT EXISTS store_probe (
    id        BIGINT PRIMARY KEY,
    at_unix_s DOUBLE PRECISION NOT NULL
);
CREATE TABLE IF NOT EXISTS session_commands (
    session_id TEXT PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
    body       TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS session_operator_commands (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    seq        BIGINT NOT NULL,
    body       TEXT NOT NULL,
    PRIMARY KEY (session_id, seq)
);
";

/// Key of the advisory lock that serialises schema set-up between processes.
const SCHEMA_LOCK: i64 = 0x0053_484f_414c;

/// A sweep's columns: id, owner, document, status, created, started, finished.
type SweepHead = (String, Option<String>, String, String, f64, Option<f64>, Option<f64>);

/// The PostgreSQL store.
#[derive(Debug)]
pub struct PgStore {
    pool: PgPool,
    /// The store's own runtime: blocking callers wait on it from any thread. (An `Option`
    /// only so that `drop` can shut it down without blocking, whatever thread drops it.)
    runtime: Option<tokio::runtime::Runtime>,
    health: WriteHealth,
}

impl Drop for PgStore {
    fn drop(&mut self) {
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_background();
        }
    }
}

fn status_of(text: &str) -> Result<SessionStatus, StoreError> {
    SessionStatus::parse(text).ok_or_else(|| {
        StoreError::Corrupt(format!("status `{text}` is not one this version knows"))
    })
}

fn id_of(text: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(text).map_err(|_| StoreError::Corrupt(format!("id `{text}`")))
}

fn session_of(r: &PgRow) -> Result<StoredSession, StoreError> {
    Ok(StoredSession {
        id: id_of(&r.try_get::<String, _>("id")?)?,
        seq: r.try_get::<i64, _>("seq")? as u64,
        owner: r.try_get("owner")?,
        document: r.try_get("document")?,
        status: status_of(&r.try_get::<String, _>("status")?)?,
        reason: r.try_get("reason")?,
        step: r.try_get::<i64, _>("step")? as u64,
        created_unix_s: r.try_get("created_unix_s")?,
        started_unix_s: r.try_get("started_unix_s")?,
        finished_unix_s: r.try_get("finished_unix_s")?,
        wall_s: r.try_get("wall_s")?,
        summary_json: r.try_get("summary_json")?,
        n_frames: r.try_get::<i64, _>("n_frames")? as u64,
        trajectory_bytes: r.try_get::<i64, _>("trajectory_bytes")? as u64,
    })
}

const SESSION_COLUMNS: &str = "s.id, s.seq, s.owner, s.document, s.status, s.reason, s.step,
    s.created_unix_s, s.started_unix_s, s.finished_unix_s, s.wall_s, s.summary_json,
    coalesce(r.n_frames, 0) AS n_frames,
    coalesce(octet_length(r.trajectory), 0)::BIGINT AS trajectory_bytes";

impl PgStore {
    /// Connects to `url` (`postgres://user:password@host:port/db`) and creates the schema if
    /// it is missing.
    pub fn connect(url: &str) -> Result<Self, StoreError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("shoal-postgres")
            .enable_all()
            .build()?;
        let pool = runtime.block_on(async {
            let pool = PgPoolOptions::new()
                .max_connections(8)
                .acquire_timeout(std::time::Duration::from_secs(10))
                .connect(url)
                .await?;
            let mut tx = pool.begin().await?;
            sqlx::query("SELECT pg_advisory_xact_lock($1)")
                .bind(SCHEMA_LOCK)
                .execute(&mut *tx)
                .await?;
            // Tables that exist already are no news (every process runs this at start).
            tx.execute("SET LOCAL client_min_messages = warning").await?;
            tx.execute(SCHEMA).await?;
            tx.commit().await?;
            Ok::<_, sqlx::Error>(pool)
        })?;
        Ok(Self { pool, runtime: Some(runtime), health: WriteHealth::default() })
    }

    /// Runs `f` on the store's runtime and waits for it.
    fn run<T, F>(&self, f: F) -> Result<T, StoreError>
    where
        T: Send + 'static,
        F: Future<Output = Result<T, sqlx::Error>> + Send + 'static,
    {
        let Some(runtime) = &self.runtime else {
            return Err(StoreError::Corrupt("the store is closed".into()));
        };
        let handle = runtime.spawn(f);
        match futures_executor_block_on(handle) {
            Ok(r) => r.map_err(StoreError::from),
            Err(e) => Err(StoreError::Corrupt(format!("store task: {e}"))),
        }
    }

    /// [`PgStore::run`] for a write: its outcome tells the store's health whether it can write.
    fn write<T, F>(&self, f: F) -> Result<T, StoreError>
    where
        T: Send + 'static,
        F: Future<Output = Result<T, sqlx::Error>> + Send + 'static,
    {
        self.health.observe(self.run(f))
    }

    /// A session's status, if it exists.
    pub fn session_status(&self, id: &Uuid) -> Result<Option<SessionStatus>, StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let status: Option<String> = self.run(async move {
            sqlx::query_scalar("SELECT status FROM sessions WHERE id = $1")
                .bind(id)
                .fetch_optional(&pool)
                .await
        })?;
        status.as_deref().map(status_of).transpose()
    }

    /// A sweep's document and status, if it exists.
    pub fn sweep_head(&self, id: &Uuid) -> Result<Option<(String, SweepStatus)>, StoreError> {
        let pool = self.pool.clone();
        let key = id.to_string();
        let head: Option<(String, String)> = self.run(async move {
            sqlx::query_as("SELECT document, status FROM sweeps WHERE id = $1")
                .bind(key)
                .fetch_optional(&pool)
                .await
        })?;
        head.map(|(document, status)| {
            let status = SweepStatus::parse(&status).ok_or_else(|| {
                StoreError::Corrupt(format!(
                    "sweep {id}: status `{status}` is not one this version knows"
                ))
            })?;
            Ok((document, status))
        })
        .transpose()
    }

    /// The rows of a sweep stored after sequence number `after`, in that order, with their
    /// sequence numbers (start from 0).
    pub fn rows_after(&self, id: &Uuid, after: i64) -> Result<Vec<(i64, StoredRow)>, StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let rows: Vec<(i64, i64, String)> = self.run(async move {
            sqlx::query_as(
                "SELECT seq, variant, row_json FROM sweep_rows WHERE sweep_id = $1 AND seq > $2
                 ORDER BY seq LIMIT 5000",
            )
            .bind(id)
            .bind(after)
            .fetch_all(&pool)
            .await
        })?;
        Ok(rows
            .into_iter()
            .map(|(seq, variant, row_json)| (seq, StoredRow { variant: variant as u64, row_json }))
            .collect())
    }
}

/// Waits for a future on the calling thread (the store's runtime does the work).
fn futures_executor_block_on<F: Future>(f: F) -> F::Output {
    use std::sync::Arc;
    use std::task::{Context, Poll, Wake, Waker};
    struct Unpark(std::thread::Thread);
    impl Wake for Unpark {
        fn wake(self: Arc<Self>) {
            self.0.unpark();
        }
    }
    let waker = Waker::from(Arc::new(Unpark(std::thread::current())));
    let mut cx = Context::from_waker(&waker);
    let mut f = std::pin::pin!(f);
    loop {
        match f.as_mut().poll(&mut cx) {
            Poll::Ready(v) => return v,
            Poll::Pending => std::thread::park(),
        }
    }
}

impl RunStore for PgStore {
    fn insert(&self, s: &NewSession<'_>) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let (id, seq, owner, doc, created) = (
            s.id.to_string(),
            s.seq as i64,
            s.owner.map(str::to_string),
            s.document.to_string(),
            s.created_unix_s,
        );
        self.write(async move {
            sqlx::query(
                "INSERT INTO sessions (id, seq, owner, document, status, created_unix_s)
                 VALUES ($1, $2, $3, $4, 'queued', $5)",
            )
            .bind(id)
            .bind(seq)
            .bind(owner)
            .bind(doc)
            .bind(created)
            .execute(&pool)
            .await
        })?;
        Ok(())
    }

    fn mark_running(&self, id: &Uuid, started_unix_s: f64) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        self.write(async move {
            sqlx::query(
                "UPDATE sessions SET status = 'running', started_unix_s = $2
                 WHERE id = $1 AND status IN ('queued', 'running')",
            )
            .bind(id)
            .bind(started_unix_s)
            .execute(&pool)
            .await
        })?;
        Ok(())
    }

    fn record_progress(&self, id: &Uuid, step: u64) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        self.write(async move {
            sqlx::query("UPDATE sessions SET step = $2 WHERE id = $1 AND status = 'running'")
                .bind(id)
                .bind(step as i64)
                .execute(&pool)
                .await
        })?;
        Ok(())
    }

    fn finish(&self, id: &Uuid, end: &RunEnd<'_>) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let e = (
            end.status.as_str(),
            end.reason.map(str::to_string),
            end.step as i64,
            end.started_unix_s,
            end.finished_unix_s,
            end.wall_s,
            end.summary_json.clone(),
        );
        let run = (
            end.n_frames as i64,
            end.trajectory.clone(),
            end.events_json.clone(),
            end.events_dropped as i64,
        );
        let commands = end.commands_json.clone();
        self.write(async move {
            let mut tx = pool.begin().await?;
            let updated = sqlx::query(
                "UPDATE sessions SET status = $2, reason = $3, step = $4,
                     started_unix_s = coalesce($5, started_unix_s), finished_unix_s = $6,
                     wall_s = $7, summary_json = $8
                 WHERE id = $1 AND status IN ('queued', 'running')",
            )
            .bind(&id)
            .bind(e.0)
            .bind(e.1)
            .bind(e.2)
            .bind(e.3)
            .bind(e.4)
            .bind(e.5)
            .bind(e.6)
            .execute(&mut *tx)
            .await?;
            if updated.rows_affected() == 0 {
                // Ended already (the first end wins) or deleted while it ran.
                return tx.rollback().await;
            }
            sqlx::query(
                "INSERT INTO runs (session_id, n_frames, trajectory, events_json, events_dropped)
                 VALUES ($1, $2, $3, $4, $5)
                 ON CONFLICT (session_id) DO UPDATE SET n_frames = $2, trajectory = $3,
                     events_json = $4, events_dropped = $5",
            )
            .bind(&id)
            .bind(run.0)
            .bind(run.1)
            .bind(run.2)
            .bind(run.3)
            .execute(&mut *tx)
            .await?;
            // A run without a log drops the previous run's (kept through the rerun's requeue).
            match commands {
                Some(body) => {
                    sqlx::query(
                        "INSERT INTO session_commands (session_id, body) VALUES ($1, $2)
                         ON CONFLICT (session_id) DO UPDATE SET body = $2",
                    )
                    .bind(&id)
                    .bind(body)
                    .execute(&mut *tx)
                    .await?;
                }
                None => {
                    sqlx::query("DELETE FROM session_commands WHERE session_id = $1")
                        .bind(&id)
                        .execute(&mut *tx)
                        .await?;
                }
            }
            tx.commit().await
        })
    }

    fn requeue(&self, id: &Uuid) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        self.write(async move {
            let mut tx = pool.begin().await?;
            sqlx::query("DELETE FROM runs WHERE session_id = $1")
                .bind(&id)
                .execute(&mut *tx)
                .await?;
            sqlx::query(
                "UPDATE sessions SET status = 'queued', reason = NULL, step = 0,
                     started_unix_s = NULL, finished_unix_s = NULL, wall_s = NULL,
                     summary_json = NULL WHERE id = $1",
            )
            .bind(&id)
            .execute(&mut *tx)
            .await?;
            tx.commit().await
        })
    }

    fn recover(&self) -> Result<Vec<Result<StoredSession, Quarantined>>, StoreError> {
        let pool = self.pool.clone();
        let rows = self.run(async move {
            sqlx::query(sqlx::AssertSqlSafe(format!(
                "SELECT {SESSION_COLUMNS} FROM sessions s LEFT JOIN runs r ON r.session_id = s.id
                 ORDER BY s.created_unix_s, s.seq"
            )))
            .fetch_all(&pool)
            .await
        })?;
        Ok(rows
            .iter()
            .map(|r| {
                session_of(r).map_err(|e| Quarantined {
                    kind: "session",
                    id: r.try_get::<String, _>("id").unwrap_or_else(|e| format!("<{e}>")),
                    reason: e.to_string(),
                })
            })
            .collect())
    }

    fn quarantine(&self, rows: &[Quarantined]) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let rows: Vec<(String, String, String)> =
            rows.iter().map(|q| (q.kind.to_string(), q.id.clone(), q.reason.clone())).collect();
        let now = crate::lifecycle::unix_now_s();
        self.write(async move {
            let mut tx = pool.begin().await?;
            let listed: Vec<(String, String)> =
                sqlx::query_as("SELECT kind, id FROM quarantine").fetch_all(&mut *tx).await?;
            for (kind, id) in listed {
                if !rows.iter().any(|(k, i, _)| *k == kind && *i == id) {
                    sqlx::query("DELETE FROM quarantine WHERE kind = $1 AND id = $2")
                        .bind(kind)
                        .bind(id)
                        .execute(&mut *tx)
                        .await?;
                }
            }
            for (kind, id, reason) in rows {
                sqlx::query(
                    "INSERT INTO quarantine (kind, id, reason, at_unix_s) VALUES ($1, $2, $3, $4)
                     ON CONFLICT (kind, id) DO UPDATE SET reason = excluded.reason,
                         at_unix_s = excluded.at_unix_s
                     WHERE quarantine.reason <> excluded.reason",
                )
                .bind(kind)
                .bind(id)
                .bind(reason)
                .bind(now)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await
        })
    }

    fn writable(&self) -> Result<(), StoreError> {
        if self.health.probe_due() {
            let pool = self.pool.clone();
            let now = crate::lifecycle::unix_now_s();
            // Its outcome goes to the health (a failure is logged there).
            let _ = self.write(async move {
                sqlx::query(
                    "INSERT INTO store_probe (id, at_unix_s) VALUES (1, $1)
                     ON CONFLICT (id) DO UPDATE SET at_unix_s = excluded.at_unix_s",
                )
                .bind(now)
                .execute(&pool)
                .await
            });
        }
        self.health.failure().map_or(Ok(()), Err)
    }

    fn load_session(&self, id: &Uuid) -> Result<Option<StoredSession>, StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let row = self.run(async move {
            sqlx::query(sqlx::AssertSqlSafe(format!(
                "SELECT {SESSION_COLUMNS} FROM sessions s LEFT JOIN runs r ON r.session_id = s.id
                 WHERE s.id = $1"
            )))
            .bind(id)
            .fetch_optional(&pool)
            .await
        })?;
        row.as_ref().map(session_of).transpose()
    }

    fn load_run(&self, id: &Uuid) -> Result<Option<StoredRun>, StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let row: Option<(Vec<u8>, String, i64)> = self.run(async move {
            sqlx::query_as(
                "SELECT trajectory, events_json, events_dropped FROM runs WHERE session_id = $1",
            )
            .bind(id)
            .fetch_optional(&pool)
            .await
        })?;
        Ok(row.map(|(trajectory, events_json, dropped)| StoredRun {
            trajectory,
            events_json,
            events_dropped: dropped as u64,
        }))
    }

    fn load_commands(&self, id: &Uuid) -> Result<Option<String>, StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let row: Option<(String,)> = self.run(async move {
            sqlx::query_as("SELECT body FROM session_commands WHERE session_id = $1")
                .bind(id)
                .fetch_optional(&pool)
                .await
        })?;
        Ok(row.map(|(body,)| body))
    }

    fn add_operator_command(&self, id: &Uuid, seq: u64, body: &str) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let (id, body) = (id.to_string(), body.to_string());
        self.write(async move {
            sqlx::query(
                "INSERT INTO session_operator_commands (session_id, seq, body) VALUES ($1, $2, $3)
                 ON CONFLICT (session_id, seq) DO UPDATE SET body = $3",
            )
            .bind(id)
            .bind(seq as i64)
            .bind(body)
            .execute(&pool)
            .await
            .map(|_| ())
        })
    }

    fn load_operator_commands(&self, id: &Uuid) -> Result<Vec<String>, StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let rows: Vec<(String,)> = self.run(async move {
            sqlx::query_as(
                "SELECT body FROM session_operator_commands WHERE session_id = $1 ORDER BY seq",
            )
            .bind(id)
            .fetch_all(&pool)
            .await
        })?;
        Ok(rows.into_iter().map(|(body,)| body).collect())
    }

    fn delete(&self, id: &Uuid) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        self.write(async move {
            sqlx::query("DELETE FROM sessions WHERE id = $1").bind(id).execute(&pool).await
        })?;
        Ok(())
    }

    fn enforce_retention(&self, max_runs: u64, max_bytes: u64) -> Result<Vec<Uuid>, StoreError> {
        let pool = self.pool.clone();
        let ids: Vec<String> = self.write(async move {
            let ended: Vec<(String, i64)> = sqlx::query_as(
                "SELECT s.id, coalesce(octet_length(r.trajectory), 0)::BIGINT FROM sessions s
                 LEFT JOIN runs r ON r.session_id = s.id
                 WHERE s.status IN ('completed', 'cancelled', 'failed', 'interrupted')
                   AND s.id NOT IN (SELECT id FROM quarantine WHERE kind = 'session')
                 ORDER BY s.created_unix_s, s.seq",
            )
            .fetch_all(&pool)
            .await?;
            let mut runs = ended.len() as u64;
            let mut bytes: u64 = ended.iter().map(|(_, b)| *b as u64).sum();
            let mut deleted = Vec::new();
            for (id, b) in ended {
                if runs <= max_runs && bytes <= max_bytes {
                    break;
                }
                sqlx::query("DELETE FROM sessions WHERE id = $1").bind(&id).execute(&pool).await?;
                runs -= 1;
                bytes -= b as u64;
                deleted.push(id);
            }
            Ok(deleted)
        })?;
        ids.iter().map(|s| id_of(s)).collect()
    }

    fn insert_sweep(&self, s: &NewSweep<'_>) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let (id, owner, doc, created) = (
            s.id.to_string(),
            s.owner.map(str::to_string),
            s.document.to_string(),
            s.created_unix_s,
        );
        self.write(async move {
            sqlx::query(
                "INSERT INTO sweeps (id, owner, document, status, created_unix_s)
                 VALUES ($1, $2, $3, 'queued', $4)",
            )
            .bind(id)
            .bind(owner)
            .bind(doc)
            .bind(created)
            .execute(&pool)
            .await
        })?;
        Ok(())
    }

    fn mark_sweep(&self, id: &Uuid, status: SweepStatus, at_unix_s: f64) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        self.write(async move {
            // An ended sweep stays ended (API nodes may race to mark the end).
            let sql = match status {
                SweepStatus::Running => {
                    "UPDATE sweeps SET status = $2, started_unix_s = coalesce(started_unix_s, $3)
                     WHERE id = $1 AND status IN ('queued', 'running')"
                }
                SweepStatus::Queued => {
                    "UPDATE sweeps SET status = $2, finished_unix_s = NULL
                     WHERE id = $1 AND status IN ('queued', 'running') AND $3 = $3"
                }
                SweepStatus::Completed | SweepStatus::Cancelled => {
                    "UPDATE sweeps SET status = $2, finished_unix_s = $3
                     WHERE id = $1 AND status IN ('queued', 'running')"
                }
            };
            sqlx::query(sql).bind(id).bind(status.as_str()).bind(at_unix_s).execute(&pool).await
        })?;
        Ok(())
    }

    fn record_sweep_rows(&self, id: &Uuid, rows: &[StoredRow]) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        let rows: Vec<(i64, String)> =
            rows.iter().map(|r| (r.variant as i64, r.row_json.clone())).collect();
        self.write(async move {
            let mut tx = pool.begin().await?;
            for (variant, json) in rows {
                // Once per variant (a redelivered variant adds nothing), and none once the
                // sweep is cancelled or deleted.
                sqlx::query(
                    "INSERT INTO sweep_rows (sweep_id, variant, row_json)
                     SELECT $1, $2, $3 WHERE EXISTS
                         (SELECT 1 FROM sweeps WHERE id = $1 AND status <> 'cancelled')
                     ON CONFLICT (sweep_id, variant) DO NOTHING",
                )
                .bind(&id)
                .bind(variant)
                .bind(json)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await
        })
    }

    fn load_sweeps(&self) -> Result<Vec<Result<StoredSweep, Quarantined>>, StoreError> {
        let pool = self.pool.clone();
        let (heads, rows) = self.run(async move {
            let heads: Vec<SweepHead> = sqlx::query_as(
                "SELECT id, owner, document, status, created_unix_s, started_unix_s,
                            finished_unix_s FROM sweeps ORDER BY created_unix_s, id",
            )
            .fetch_all(&pool)
            .await?;
            let rows: Vec<(String, i64, String)> = sqlx::query_as(
                "SELECT sweep_id, variant, row_json FROM sweep_rows ORDER BY sweep_id, seq",
            )
            .fetch_all(&pool)
            .await?;
            Ok((heads, rows))
        })?;
        let mut by_sweep: std::collections::HashMap<String, Vec<StoredRow>> = Default::default();
        for (sweep, variant, row_json) in rows {
            by_sweep
                .entry(sweep)
                .or_default()
                .push(StoredRow { variant: variant as u64, row_json });
        }
        heads
            .into_iter()
            .map(|(id, owner, document, status, created, started, finished)| {
                let rows = by_sweep.remove(&id).unwrap_or_default();
                let Ok(uuid) = Uuid::parse_str(&id) else {
                    let reason = format!("id `{id}` is not a UUID");
                    return Ok(Err(Quarantined { kind: "sweep", id, reason }));
                };
                let Some(status) = SweepStatus::parse(&status) else {
                    let reason = format!("status `{status}` is not one this version knows");
                    return Ok(Err(Quarantined { kind: "sweep", id, reason }));
                };
                Ok(Ok(StoredSweep {
                    rows,
                    id: uuid,
                    owner,
                    document,
                    status,
                    created_unix_s: created,
                    started_unix_s: started,
                    finished_unix_s: finished,
                }))
            })
            .collect()
    }

    fn load_sweep(&self, id: &Uuid) -> Result<Option<StoredSweep>, StoreError> {
        let pool = self.pool.clone();
        let key = id.to_string();
        let (head, rows) = self.run(async move {
            let head: Option<SweepHead> = sqlx::query_as(
                "SELECT id, owner, document, status, created_unix_s, started_unix_s,
                        finished_unix_s FROM sweeps WHERE id = $1",
            )
            .bind(&key)
            .fetch_optional(&pool)
            .await?;
            let rows: Vec<(i64, String)> = sqlx::query_as(
                "SELECT variant, row_json FROM sweep_rows WHERE sweep_id = $1 ORDER BY seq",
            )
            .bind(&key)
            .fetch_all(&pool)
            .await?;
            Ok((head, rows))
        })?;
        let Some((_, owner, document, status, created, started, finished)) = head else {
            return Ok(None);
        };
        let status = SweepStatus::parse(&status).ok_or_else(|| {
            StoreError::Corrupt(format!(
                "sweep {id}: status `{status}` is not one this version knows"
            ))
        })?;
        Ok(Some(StoredSweep {
            id: *id,
            owner,
            document,
            status,
            created_unix_s: created,
            started_unix_s: started,
            finished_unix_s: finished,
            rows: rows
                .into_iter()
                .map(|(variant, row_json)| StoredRow { variant: variant as u64, row_json })
                .collect(),
        }))
    }

    fn delete_sweep(&self, id: &Uuid) -> Result<(), StoreError> {
        let pool = self.pool.clone();
        let id = id.to_string();
        self.write(async move {
            sqlx::query("DELETE FROM sweeps WHERE id = $1").bind(id).execute(&pool).await
        })?;
        Ok(())
    }
}
