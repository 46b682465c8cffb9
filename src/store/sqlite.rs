//! [`RunStore`] on an embedded SQLite database (rusqlite, SQLite compiled in): one file, WAL
//! journal, schema versions applied in order at open (`PRAGMA user_version`).

use super::{
    NewSession, NewSweep, RunEnd, RunStore, StoreError, StoredRow, StoredRun, StoredSession,
    StoredSweep,
};
use crate::engine::SessionStatus;
use rusqlite::{Connection, OptionalExtension, params};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use uuid::Uuid;

/// The schema, one entry per version; version N is `MIGRATIONS[..N]` applied. Append only.
const MIGRATIONS: &[&str] = &[
    // 1: sessions, their status history and their recorded runs.
    "CREATE TABLE sessions (
         id              TEXT PRIMARY KEY,
         seq             INTEGER NOT NULL UNIQUE,
         owner           TEXT,
         document        TEXT NOT NULL,
         status          TEXT NOT NULL,
         reason          TEXT,
         step            INTEGER NOT NULL DEFAULT 0,
         created_unix_s  REAL NOT NULL,
         started_unix_s  REAL,
         finished_unix_s REAL,
         wall_s          REAL,
         summary_json    TEXT
     );
     CREATE TABLE status_history (
         session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
         at_unix_s  REAL NOT NULL,
         status     TEXT NOT NULL,
         step       INTEGER NOT NULL
     );
     CREATE INDEX status_history_by_session ON status_history(session_id);
     CREATE TABLE runs (
         session_id     TEXT PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
         n_frames       INTEGER NOT NULL,
         trajectory     BLOB NOT NULL,
         events_json    TEXT NOT NULL,
         events_dropped INTEGER NOT NULL
     );",
    // 2: sweeps and their result rows (one per finished variant, in completion order).
    "CREATE TABLE sweeps (
         id              TEXT PRIMARY KEY,
         owner           TEXT,
         document        TEXT NOT NULL,
         status          TEXT NOT NULL,
         created_unix_s  REAL NOT NULL,
         started_unix_s  REAL,
         finished_unix_s REAL
     );
     CREATE TABLE sweep_rows (
         sweep_id TEXT NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
         variant  INTEGER NOT NULL,
         row_json TEXT NOT NULL,
         PRIMARY KEY (sweep_id, variant)
     );",
];

/// The SQLite store. One connection behind a mutex: writes are short and SQLite serialises
/// writers anyway.
#[derive(Debug)]
pub struct SqliteStore {
    conn: Mutex<Connection>,
    path: PathBuf,
}

fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn status_of(text: &str) -> Result<SessionStatus, StoreError> {
    SessionStatus::parse(text).ok_or_else(|| StoreError::Corrupt(format!("status `{text}`")))
}

fn id_of(text: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(text).map_err(|_| StoreError::Corrupt(format!("session id `{text}`")))
}

impl SqliteStore {
    /// Opens (creating if needed) `dir/shoal.db` and brings its schema up to date.
    pub fn open_dir(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir)?;
        Self::open(&dir.join("shoal.db"))
    }

    /// Opens (creating if needed) the database file at `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        let mut conn = Connection::open(path)?;
        // WAL: readers never block the writer; NORMAL sync is durable across process crashes
        // (a power cut may lose the last transactions, never corrupt the file).
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        let version: i64 = conn.pragma_query_value(None, "user_version", |r| r.get(0))?;
        let version = usize::try_from(version).unwrap_or(usize::MAX);
        if version > MIGRATIONS.len() {
            return Err(StoreError::Corrupt(format!(
                "{} has schema version {version}; this build knows up to {}",
                path.display(),
                MIGRATIONS.len()
            )));
        }
        for (i, sql) in MIGRATIONS.iter().enumerate().skip(version) {
            let tx = conn.transaction()?;
            tx.execute_batch(sql)?;
            tx.pragma_update(None, "user_version", (i + 1) as i64)?;
            tx.commit()?;
        }
        Ok(Self { conn: Mutex::new(conn), path: path.to_path_buf() })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        self.conn.lock().unwrap_or_else(|e| e.into_inner())
    }
}

fn history(conn: &Connection, id: &str, status: SessionStatus, step: u64) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO status_history (session_id, at_unix_s, status, step) VALUES (?1, ?2, ?3, ?4)",
        params![id, now_unix_s(), status.as_str(), step as i64],
    )?;
    Ok(())
}

/// Every stored session, oldest first.
fn read_sessions(conn: &Connection) -> Result<Vec<StoredSession>, StoreError> {
    let mut stmt = conn.prepare(
        "SELECT s.id, s.seq, s.owner, s.document, s.status, s.reason, s.step,
                    s.created_unix_s, s.started_unix_s, s.finished_unix_s, s.wall_s,
                    s.summary_json, coalesce(r.n_frames, 0), coalesce(length(r.trajectory), 0)
             FROM sessions s LEFT JOIN runs r ON r.session_id = s.id ORDER BY s.seq",
    )?;
    let rows = stmt.query_map([], |r| {
        Ok((
            r.get::<_, String>(0)?,
            r.get::<_, i64>(1)?,
            r.get::<_, Option<String>>(2)?,
            r.get::<_, String>(3)?,
            r.get::<_, String>(4)?,
            r.get::<_, Option<String>>(5)?,
            r.get::<_, i64>(6)?,
            r.get::<_, f64>(7)?,
            r.get::<_, Option<f64>>(8)?,
            r.get::<_, Option<f64>>(9)?,
            r.get::<_, Option<f64>>(10)?,
            r.get::<_, Option<String>>(11)?,
            r.get::<_, i64>(12)?,
            r.get::<_, i64>(13)?,
        ))
    })?;
    let mut out = Vec::new();
    for row in rows {
        let (id, seq, owner, document, status, reason, step, c, st, fi, wall, summary, nf, nb) =
            row?;
        out.push(StoredSession {
            id: id_of(&id)?,
            seq: seq as u64,
            owner,
            document,
            status: status_of(&status)?,
            reason,
            step: step as u64,
            created_unix_s: c,
            started_unix_s: st,
            finished_unix_s: fi,
            wall_s: wall,
            summary_json: summary,
            n_frames: nf as u64,
            trajectory_bytes: nb as u64,
        });
    }
    Ok(out)
}

impl RunStore for SqliteStore {
    fn insert(&self, s: &NewSession<'_>) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let id = s.id.to_string();
        tx.execute(
            "INSERT INTO sessions (id, seq, owner, document, status, created_unix_s)
             VALUES (?1, ?2, ?3, ?4, 'queued', ?5)",
            params![id, s.seq as i64, s.owner, s.document, s.created_unix_s],
        )?;
        history(&tx, &id, SessionStatus::Queued, 0)?;
        tx.commit()?;
        Ok(())
    }

    fn mark_running(&self, id: &Uuid, started_unix_s: f64) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let id = id.to_string();
        tx.execute(
            "UPDATE sessions SET status = 'running', started_unix_s = ?2 WHERE id = ?1",
            params![id, started_unix_s],
        )?;
        history(&tx, &id, SessionStatus::Running, 0)?;
        tx.commit()?;
        Ok(())
    }

    fn record_progress(&self, id: &Uuid, step: u64) -> Result<(), StoreError> {
        self.conn().execute(
            "UPDATE sessions SET step = ?2 WHERE id = ?1 AND status = 'running'",
            params![id.to_string(), step as i64],
        )?;
        Ok(())
    }

    fn finish(&self, id: &Uuid, end: &RunEnd<'_>) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let id = id.to_string();
        let updated = tx.execute(
            "UPDATE sessions SET status = ?2, reason = ?3, step = ?4, started_unix_s = ?5,
                 finished_unix_s = ?6, wall_s = ?7, summary_json = ?8 WHERE id = ?1",
            params![
                id,
                end.status.as_str(),
                end.reason,
                end.step as i64,
                end.started_unix_s,
                end.finished_unix_s,
                end.wall_s,
                end.summary_json,
            ],
        )?;
        if updated == 0 {
            // Deleted while it ran (DELETE of a live session): nothing is left to end.
            return Ok(());
        }
        tx.execute(
            "INSERT OR REPLACE INTO runs (session_id, n_frames, trajectory, events_json, events_dropped)
             VALUES (?1, ?2, ?3, ?4, ?5)",
            params![
                id,
                end.n_frames as i64,
                end.trajectory,
                end.events_json,
                end.events_dropped as i64
            ],
        )?;
        history(&tx, &id, end.status, end.step)?;
        tx.commit()?;
        Ok(())
    }

    fn requeue(&self, id: &Uuid) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let id = id.to_string();
        tx.execute("DELETE FROM runs WHERE session_id = ?1", params![id])?;
        tx.execute(
            "UPDATE sessions SET status = 'queued', reason = NULL, step = 0, started_unix_s = NULL,
                 finished_unix_s = NULL, wall_s = NULL, summary_json = NULL WHERE id = ?1",
            params![id],
        )?;
        history(&tx, &id, SessionStatus::Queued, 0)?;
        tx.commit()?;
        Ok(())
    }

    fn recover(&self) -> Result<Vec<StoredSession>, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let now = now_unix_s();
        tx.execute(
            "INSERT INTO status_history (session_id, at_unix_s, status, step)
             SELECT id, ?1, 'interrupted', step FROM sessions WHERE status = 'running'",
            params![now],
        )?;
        tx.execute(
            "UPDATE sessions SET status = 'interrupted', finished_unix_s = ?1,
                 reason = 'the server stopped while it ran (at step ' || step || '); \
                 POST its rerun link to run it again'
             WHERE status = 'running'",
            params![now],
        )?;
        let sessions = read_sessions(&tx)?;
        tx.commit()?;
        Ok(sessions)
    }

    fn load_session(&self, id: &Uuid) -> Result<Option<StoredSession>, StoreError> {
        // Rare (a cluster's API nodes use it; the embedded server holds every session):
        // reuse the full read.
        Ok(read_sessions(&self.conn())?.into_iter().find(|s| s.id == *id))
    }

    fn load_run(&self, id: &Uuid) -> Result<Option<StoredRun>, StoreError> {
        let conn = self.conn();
        Ok(conn
            .query_row(
                "SELECT trajectory, events_json, events_dropped FROM runs WHERE session_id = ?1",
                params![id.to_string()],
                |r| {
                    Ok(StoredRun {
                        trajectory: r.get(0)?,
                        events_json: r.get(1)?,
                        events_dropped: r.get::<_, i64>(2)? as u64,
                    })
                },
            )
            .optional()?)
    }

    fn delete(&self, id: &Uuid) -> Result<(), StoreError> {
        self.conn().execute("DELETE FROM sessions WHERE id = ?1", params![id.to_string()])?;
        Ok(())
    }

    fn insert_sweep(&self, s: &NewSweep<'_>) -> Result<(), StoreError> {
        self.conn().execute(
            "INSERT INTO sweeps (id, owner, document, status, created_unix_s)
             VALUES (?1, ?2, ?3, 'queued', ?4)",
            params![s.id.to_string(), s.owner, s.document, s.created_unix_s],
        )?;
        Ok(())
    }

    fn mark_sweep(&self, id: &Uuid, status: &str, at_unix_s: f64) -> Result<(), StoreError> {
        let id = id.to_string();
        let conn = self.conn();
        match status {
            "running" => conn.execute(
                "UPDATE sweeps SET status = ?2, started_unix_s = coalesce(started_unix_s, ?3)
                 WHERE id = ?1",
                params![id, status, at_unix_s],
            )?,
            "queued" => conn.execute(
                "UPDATE sweeps SET status = ?2, finished_unix_s = NULL WHERE id = ?1",
                params![id, status],
            )?,
            _ => conn.execute(
                "UPDATE sweeps SET status = ?2, finished_unix_s = ?3 WHERE id = ?1",
                params![id, status, at_unix_s],
            )?,
        };
        Ok(())
    }

    fn record_sweep_rows(&self, id: &Uuid, rows: &[StoredRow]) -> Result<(), StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        {
            // rowid order is insertion order: the completion order, read back by load_sweeps.
            let mut stmt = tx.prepare_cached(
                "INSERT OR IGNORE INTO sweep_rows (sweep_id, variant, row_json) VALUES (?1, ?2, ?3)",
            )?;
            let id = id.to_string();
            for r in rows {
                stmt.execute(params![id, r.variant as i64, r.row_json])?;
            }
        }
        tx.commit()?;
        Ok(())
    }

    fn load_sweeps(&self) -> Result<Vec<StoredSweep>, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let mut sweeps = Vec::new();
        {
            let mut stmt = tx.prepare(
                "SELECT id, owner, document, status, created_unix_s, started_unix_s, finished_unix_s
                 FROM sweeps ORDER BY created_unix_s, rowid",
            )?;
            let mut rows_stmt = tx.prepare(
                "SELECT variant, row_json FROM sweep_rows WHERE sweep_id = ?1 ORDER BY rowid",
            )?;
            let heads = stmt
                .query_map([], |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, Option<String>>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, String>(3)?,
                        r.get::<_, f64>(4)?,
                        r.get::<_, Option<f64>>(5)?,
                        r.get::<_, Option<f64>>(6)?,
                    ))
                })?
                .collect::<Result<Vec<_>, _>>()?;
            for (id, owner, document, status, created, started, finished) in heads {
                let rows = rows_stmt
                    .query_map([&id], |r| {
                        Ok(StoredRow { variant: r.get::<_, i64>(0)? as u64, row_json: r.get(1)? })
                    })?
                    .collect::<Result<Vec<_>, _>>()?;
                sweeps.push(StoredSweep {
                    id: id_of(&id)?,
                    owner,
                    document,
                    status,
                    created_unix_s: created,
                    started_unix_s: started,
                    finished_unix_s: finished,
                    rows,
                });
            }
        }
        tx.commit()?;
        Ok(sweeps)
    }

    fn delete_sweep(&self, id: &Uuid) -> Result<(), StoreError> {
        self.conn().execute("DELETE FROM sweeps WHERE id = ?1", [id.to_string()])?;
        Ok(())
    }

    fn enforce_retention(&self, max_runs: u64, max_bytes: u64) -> Result<Vec<Uuid>, StoreError> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let ended: Vec<(String, i64)> = {
            let mut stmt = tx.prepare(
                "SELECT s.id, coalesce(length(r.trajectory), 0) FROM sessions s
                 LEFT JOIN runs r ON r.session_id = s.id
                 WHERE s.status NOT IN ('queued', 'running') ORDER BY s.seq",
            )?;
            stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?.collect::<Result<_, _>>()?
        };
        let mut runs = ended.len() as u64;
        let mut bytes: u64 = ended.iter().map(|(_, b)| *b as u64).sum();
        let mut deleted = Vec::new();
        for (id, b) in &ended {
            if runs <= max_runs && bytes <= max_bytes {
                break;
            }
            tx.execute("DELETE FROM sessions WHERE id = ?1", params![id])?;
            runs -= 1;
            bytes -= *b as u64;
            deleted.push(id_of(id)?);
        }
        tx.commit()?;
        Ok(deleted)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_store() -> (SqliteStore, PathBuf) {
        let dir = std::env::temp_dir().join(format!("shoal-store-{}", Uuid::new_v4()));
        (SqliteStore::open_dir(&dir).unwrap(), dir)
    }

    fn admit(store: &SqliteStore, seq: u64) -> Uuid {
        let id = Uuid::new_v4();
        let doc = format!("{{\"n\": {seq}}}");
        let s = NewSession { id, seq, owner: Some("ana"), created_unix_s: 1.0, document: &doc };
        store.insert(&s).unwrap();
        id
    }

    fn end(status: SessionStatus, bytes: usize) -> RunEnd<'static> {
        RunEnd {
            status,
            reason: None,
            step: 10,
            started_unix_s: Some(2.0),
            finished_unix_s: 3.0,
            wall_s: Some(1.0),
            summary_json: Some("{}".into()),
            events_json: "[]".into(),
            events_dropped: 0,
            n_frames: 2,
            trajectory: vec![7; bytes],
        }
    }

    #[test]
    fn a_sweep_keeps_its_rows_once_each_in_completion_order() {
        let (store, dir) = temp_store();
        let id = Uuid::new_v4();
        let doc = r#"{"base": "paper-fig1"}"#;
        store
            .insert_sweep(&NewSweep { id, owner: Some("ana"), created_unix_s: 1.0, document: doc })
            .unwrap();
        store.mark_sweep(&id, "running", 2.0).unwrap();
        let row = |k: u64| StoredRow { variant: k, row_json: format!("{{\"v\": {k}}}") };
        store.record_sweep_rows(&id, &[row(3), row(0)]).unwrap();
        // A variant re-run after a crash writes its row again: kept once.
        store.record_sweep_rows(&id, &[row(0), row(1)]).unwrap();
        drop(store);
        let store = SqliteStore::open_dir(&dir).unwrap();
        let all = store.load_sweeps().unwrap();
        assert_eq!(all.len(), 1);
        let s = &all[0];
        assert_eq!((s.id, s.status.as_str(), s.started_unix_s), (id, "running", Some(2.0)));
        assert_eq!((s.owner.as_deref(), s.document.as_str()), (Some("ana"), doc));
        assert_eq!(s.rows, [row(3), row(0), row(1)]);
        store.mark_sweep(&id, "completed", 5.0).unwrap();
        assert_eq!(store.load_sweeps().unwrap()[0].finished_unix_s, Some(5.0));
        store.delete_sweep(&id).unwrap();
        assert!(store.load_sweeps().unwrap().is_empty());
        let n: i64 =
            store.conn().query_row("SELECT count(*) FROM sweep_rows", [], |r| r.get(0)).unwrap();
        assert_eq!(n, 0, "rows go with their sweep");
    }

    #[test]
    fn the_end_of_a_session_deleted_while_it_ran_is_not_an_error() {
        let (store, _) = temp_store();
        let id = admit(&store, 0);
        store.mark_running(&id, 2.0).unwrap();
        store.delete(&id).unwrap();
        store.finish(&id, &end(SessionStatus::Cancelled, 10)).unwrap();
        assert!(store.recover().unwrap().is_empty());
        assert!(store.load_run(&id).unwrap().is_none());
    }

    #[test]
    fn a_session_lives_through_queued_running_and_its_end() {
        let (store, dir) = temp_store();
        let id = admit(&store, 0);
        store.mark_running(&id, 2.0).unwrap();
        store.record_progress(&id, 5).unwrap();
        store.finish(&id, &end(SessionStatus::Completed, 100)).unwrap();
        drop(store);
        // Reopened: the schema is not applied twice and the data is there.
        let store = SqliteStore::open_dir(&dir).unwrap();
        let all = store.recover().unwrap();
        assert_eq!(all.len(), 1);
        let s = &all[0];
        assert_eq!(
            (s.id, s.status, s.step, s.n_frames, s.trajectory_bytes),
            (id, SessionStatus::Completed, 10, 2, 100)
        );
        assert_eq!(s.owner.as_deref(), Some("ana"));
        assert_eq!(s.document, "{\"n\": 0}");
        assert_eq!(store.load_run(&id).unwrap().unwrap().trajectory, vec![7; 100]);
        let n: i64 = store
            .conn()
            .query_row(
                "SELECT count(*) FROM status_history WHERE session_id = ?1",
                [id.to_string()],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(n, 3, "queued, running, completed");
    }

    #[test]
    fn recover_marks_running_sessions_interrupted_and_keeps_queued_ones() {
        let (store, _) = temp_store();
        let running = admit(&store, 0);
        let queued = admit(&store, 1);
        store.mark_running(&running, 2.0).unwrap();
        store.record_progress(&running, 1234).unwrap();
        let all = store.recover().unwrap();
        assert_eq!(all[0].status, SessionStatus::Interrupted);
        assert_eq!(all[0].step, 1234);
        assert!(all[0].reason.as_deref().unwrap().contains("step 1234"));
        assert_eq!(all[1].id, queued);
        assert_eq!(all[1].status, SessionStatus::Queued);
        store.requeue(&running).unwrap();
        assert_eq!(store.recover().unwrap()[0].status, SessionStatus::Queued);
    }

    #[test]
    fn retention_drops_the_oldest_ended_runs_never_live_ones() {
        let (store, _) = temp_store();
        let ids: Vec<Uuid> = (0..5).map(|i| admit(&store, i)).collect();
        for id in &ids[..4] {
            store.finish(id, &end(SessionStatus::Completed, 1000)).unwrap();
        }
        // ids[4] stays queued. At most 2 ended runs: the two oldest go.
        assert_eq!(store.enforce_retention(2, u64::MAX).unwrap(), ids[..2].to_vec());
        // At most 1500 bytes: one more goes.
        assert_eq!(store.enforce_retention(10, 1500).unwrap(), vec![ids[2]]);
        // Nothing ended may remain: the queued one stays.
        assert_eq!(store.enforce_retention(0, 0).unwrap(), vec![ids[3]]);
        let left = store.recover().unwrap();
        assert_eq!(left.len(), 1);
        assert_eq!(left[0].id, ids[4]);
        assert!(store.load_run(&ids[0]).unwrap().is_none(), "runs go with their sessions");
    }
}
