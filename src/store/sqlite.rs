//! [`RunStore`] on an embedded SQLite database (rusqlite, SQLite compiled in): one file, WAL
//! journal, schema versions applied in order at open (`PRAGMA user_version`).
//!
//! A full disk is survivable: new work is refused while less than [`RESERVE_BYTES`] is free on
//! the store's file system (that room is kept for the ends of work already accepted), a write
//! that fails for want of space is `StoreError::Full`, and a store whose schema is current
//! opens on a full disk (reads only, until space returns).

use super::{
    NewSession, NewSweep, Quarantined, RunEnd, RunStore, StoreError, StoredRow, StoredRun,
    StoredSession, StoredSweep, WriteHealth,
};
use crate::lifecycle::{SessionStatus, SweepStatus};
use rusqlite::types::ValueRef;
use rusqlite::{Connection, OptionalExtension, Transaction, params};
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
    // 3: the rows start-up could not read (named here; the rows stay where they are), and the
    // one row that probe writes touch.
    "CREATE TABLE quarantine (
         kind      TEXT NOT NULL,
         id        TEXT NOT NULL,
         reason    TEXT NOT NULL,
         at_unix_s REAL NOT NULL,
         PRIMARY KEY (kind, id)
     );
     CREATE TABLE store_probe (
         id        INTEGER PRIMARY KEY,
         at_unix_s REAL NOT NULL
     );",
    // 4: the command log of a run under external control (what a rerun replays).
    "CREATE TABLE session_commands (
         session_id TEXT PRIMARY KEY REFERENCES sessions(id) ON DELETE CASCADE,
         body       TEXT NOT NULL
     );",
    // 5: the operator's commands to a session, one row each, written as they are taken.
    "CREATE TABLE session_operator_commands (
         session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
         seq        INTEGER NOT NULL,
         body       TEXT NOT NULL,
         PRIMARY KEY (session_id, seq)
     );",
];

/// Free space [bytes] the store keeps for the ends (status, events, trajectory) of work it has
/// accepted: below it, new sessions and sweeps are refused (`StoreError::Full`) and the store
/// reports it cannot write. 16 MiB holds the ends of thousands of typical runs (a 4-vehicle,
/// 300 s run stores ~2 MB); a disk filled past it by something else is still survived (ends
/// wait in memory until they can be written).
pub const RESERVE_BYTES: u64 = 16 << 20;

/// The SQLite store. One connection behind a mutex: writes are short and SQLite serialises
/// writers anyway.
#[derive(Debug)]
pub struct SqliteStore {
    conn: Mutex<Connection>,
    path: PathBuf,
    health: WriteHealth,
}

fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn id_of(text: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(text).map_err(|_| StoreError::Corrupt(format!("session id `{text}`")))
}

/// `path` with `suffix` appended to its file name (`shoal.db` → `shoal.db-wal`).
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    path.with_file_name(name)
}

/// Opens the connection and sets it up. `exclusive`: SQLite's exclusive locking mode, whose
/// WAL index lives in this process's memory instead of the `-shm` file (for a full disk,
/// where that file cannot be created or grown; no other process can then open the store).
fn connect(path: &Path, exclusive: bool) -> Result<Connection, StoreError> {
    let conn = Connection::open(path)?;
    if exclusive {
        conn.pragma_update(None, "locking_mode", "EXCLUSIVE")?;
    }
    // WAL: readers never block the writer; NORMAL sync is durable across process crashes
    // (a power cut may lose the last transactions, never corrupt the file).
    conn.pragma_update(None, "journal_mode", "WAL")?;
    conn.pragma_update(None, "synchronous", "NORMAL")?;
    conn.pragma_update(None, "foreign_keys", "ON")?;
    conn.busy_timeout(std::time::Duration::from_secs(5))?;
    // A first read opens the WAL and its index now, so that a failure shows here.
    conn.query_row("SELECT count(*) FROM sqlite_master", [], |r| r.get::<_, i64>(0))?;
    Ok(conn)
}

/// Applies the migrations `conn` lacks. Writes nothing when the schema is current (so a
/// current store opens on a full disk).
fn migrate(conn: &mut Connection, path: &Path) -> Result<(), StoreError> {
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
    Ok(())
}

/// Creates a new store at `path` whole or not at all: built under a temporary name and renamed
/// into place, so that `path` is never an empty or half-made database (an empty `shoal.db`
/// then always means a damaged store, see [`SqliteStore::open`]).
fn create(path: &Path) -> Result<(), StoreError> {
    let building = sibling(path, ".new");
    for leftover in [building.clone(), sibling(&building, "-journal")] {
        match std::fs::remove_file(&leftover) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e.into()),
            _ => {}
        }
    }
    {
        let mut conn = Connection::open(&building)?;
        migrate(&mut conn, &building)?;
    }
    std::fs::File::open(&building)?.sync_all()?;
    std::fs::rename(&building, path)?;
    if let Some(dir) = path.parent() {
        // The rename is durable once the directory is.
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
}

/// Why an empty `shoal.db` is refused, and what to do.
fn empty_store_message(path: &Path) -> String {
    format!(
        "{} is empty (0 bytes). Shoal never leaves its store empty (a new one is created whole), \
         so this is a damaged store (truncated by a failed copy, a restore or a full disk), and \
         starting on it would show an empty service while its sessions are lost. Restore the \
         file from a backup; or, to start a new, empty store, delete it (`rm {}`) and start \
         again.",
        path.display(),
        path.display()
    )
}

impl SqliteStore {
    /// Opens (creating if needed) `dir/shoal.db` and brings its schema up to date.
    pub fn open_dir(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir)?;
        Self::open(&dir.join("shoal.db"))
    }

    /// Opens (creating if needed) the database file at `path`. An empty (0-byte) file is
    /// refused with a message that names it and says what to do: this store is never empty
    /// (created whole; in WAL mode its first page is written at once).
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        match std::fs::metadata(path) {
            Ok(m) if m.len() == 0 => return Err(StoreError::Corrupt(empty_store_message(path))),
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => create(path)?,
            Err(e) => return Err(e.into()),
        }
        let mut conn = match connect(path, false) {
            Ok(conn) => conn,
            Err(e) if e.is_unwritable() => {
                tracing::warn!(
                    path = %path.display(),
                    "cannot open the store's shared-memory index ({e}); opened in exclusive \
                     mode instead (no other process can open the store while this one runs)"
                );
                connect(path, true)?
            }
            Err(e) => return Err(e),
        };
        migrate(&mut conn, path)?;
        Ok(Self {
            conn: Mutex::new(conn),
            path: path.to_path_buf(),
            health: WriteHealth::default(),
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        self.conn.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Runs `f` in one write transaction and commits it. The outcome tells the store's health
    /// whether it can write, when the transaction changed anything (one that changed nothing
    /// proves nothing: SQLite wrote nothing).
    fn write<T>(
        &self,
        f: impl FnOnce(&Transaction<'_>) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        let mut conn = self.conn();
        let before = conn.total_changes();
        let result = (|| {
            let tx = conn.transaction()?;
            let out = f(&tx)?;
            tx.commit()?;
            Ok(out)
        })();
        let changed = conn.total_changes() != before;
        drop(conn);
        match result {
            Ok(out) if !changed => Ok(out),
            other => self.health.observe(other),
        }
    }

    /// Refuses new work while less than [`RESERVE_BYTES`] is free where the store lives.
    fn check_reserve(&self) -> Result<(), StoreError> {
        let dir =
            self.path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        let Ok(fs) = rustix::fs::statvfs(dir) else { return Ok(()) };
        let free = fs.f_bavail.saturating_mul(fs.f_frsize);
        if free < RESERVE_BYTES {
            return Err(StoreError::Full(format!(
                "{free} bytes free on the file system of {}, less than the {} MiB kept for the \
                 ends of accepted work",
                dir.display(),
                RESERVE_BYTES >> 20
            )));
        }
        Ok(())
    }
}

fn history(conn: &Connection, id: &str, status: SessionStatus, step: u64) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO status_history (session_id, at_unix_s, status, step) VALUES (?1, ?2, ?3, ?4)",
        params![id, now_unix_s(), status.as_str(), step as i64],
    )?;
    Ok(())
}

/// The text of column `i`, whatever its type (for naming a row that does not read).
fn text_of(r: &rusqlite::Row<'_>, i: usize) -> String {
    match r.get_ref(i) {
        Ok(ValueRef::Text(t)) => String::from_utf8_lossy(t).into_owned(),
        Ok(ValueRef::Integer(n)) => n.to_string(),
        Ok(ValueRef::Real(x)) => x.to_string(),
        Ok(ValueRef::Blob(b)) => format!("<{} bytes>", b.len()),
        Ok(ValueRef::Null) => "NULL".into(),
        Err(e) => format!("<{e}>"),
    }
}

/// One row of [`read_sessions`]'s query, or why it does not read.
fn session_of(r: &rusqlite::Row<'_>) -> Result<StoredSession, String> {
    let col = |e: rusqlite::Error| e.to_string();
    let id: String = r.get(0).map_err(col)?;
    let status: String = r.get(4).map_err(col)?;
    Ok(StoredSession {
        id: Uuid::parse_str(&id).map_err(|_| format!("id `{id}` is not a UUID"))?,
        seq: r.get::<_, i64>(1).map_err(col)? as u64,
        owner: r.get(2).map_err(col)?,
        document: r.get(3).map_err(col)?,
        status: SessionStatus::parse(&status)
            .ok_or_else(|| format!("status `{status}` is not one this version knows"))?,
        reason: r.get(5).map_err(col)?,
        step: r.get::<_, i64>(6).map_err(col)? as u64,
        created_unix_s: r.get(7).map_err(col)?,
        started_unix_s: r.get(8).map_err(col)?,
        finished_unix_s: r.get(9).map_err(col)?,
        wall_s: r.get(10).map_err(col)?,
        summary_json: r.get(11).map_err(col)?,
        n_frames: r.get::<_, i64>(12).map_err(col)? as u64,
        trajectory_bytes: r.get::<_, i64>(13).map_err(col)? as u64,
    })
}

/// Every stored session, oldest first; a row that does not read is named, not returned.
fn read_sessions(conn: &Connection) -> Result<Vec<Result<StoredSession, Quarantined>>, StoreError> {
    let mut stmt = conn.prepare(
        "SELECT s.id, s.seq, s.owner, s.document, s.status, s.reason, s.step,
                    s.created_unix_s, s.started_unix_s, s.finished_unix_s, s.wall_s,
                    s.summary_json, coalesce(r.n_frames, 0), coalesce(length(r.trajectory), 0)
             FROM sessions s LEFT JOIN runs r ON r.session_id = s.id ORDER BY s.seq, s.rowid",
    )?;
    let rows = stmt.query_map([], |r| {
        Ok(session_of(r).map_err(|reason| Quarantined {
            kind: "session",
            id: text_of(r, 0),
            reason,
        }))
    })?;
    Ok(rows.collect::<Result<_, _>>()?)
}

/// The reason a session left `running` by a stopped server is given (`recover`), around the
/// step it reached.
const INTERRUPTED_REASON: [&str; 2] =
    ["the server stopped while it ran (at step ", "); POST its rerun link to run it again"];

impl RunStore for SqliteStore {
    fn insert(&self, s: &NewSession<'_>) -> Result<(), StoreError> {
        self.check_reserve()?;
        self.write(|tx| {
            let id = s.id.to_string();
            tx.execute(
                "INSERT INTO sessions (id, seq, owner, document, status, created_unix_s)
                 VALUES (?1, ?2, ?3, ?4, 'queued', ?5)",
                params![id, s.seq as i64, s.owner, s.document, s.created_unix_s],
            )?;
            history(tx, &id, SessionStatus::Queued, 0)?;
            Ok(())
        })
    }

    fn mark_running(&self, id: &Uuid, started_unix_s: f64) -> Result<(), StoreError> {
        self.write(|tx| {
            let id = id.to_string();
            let updated = tx.execute(
                "UPDATE sessions SET status = 'running', started_unix_s = ?2
                 WHERE id = ?1 AND status IN ('queued', 'running')",
                params![id, started_unix_s],
            )?;
            if updated > 0 {
                history(tx, &id, SessionStatus::Running, 0)?;
            }
            Ok(())
        })
    }

    fn record_progress(&self, id: &Uuid, step: u64) -> Result<(), StoreError> {
        self.write(|tx| {
            tx.execute(
                "UPDATE sessions SET step = ?2 WHERE id = ?1 AND status = 'running'",
                params![id.to_string(), step as i64],
            )?;
            Ok(())
        })
    }

    fn finish(&self, id: &Uuid, end: &RunEnd<'_>) -> Result<(), StoreError> {
        self.write(|tx| {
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
            // A run without a log drops the previous run's (kept through the rerun's requeue).
            match &end.commands_json {
                Some(body) => tx.execute(
                    "INSERT OR REPLACE INTO session_commands (session_id, body) VALUES (?1, ?2)",
                    params![id, body],
                )?,
                None => tx
                    .execute("DELETE FROM session_commands WHERE session_id = ?1", params![id])?,
            };
            history(tx, &id, end.status, end.step)?;
            Ok(())
        })
    }

    fn requeue(&self, id: &Uuid) -> Result<(), StoreError> {
        self.check_reserve()?;
        self.write(|tx| {
            let id = id.to_string();
            tx.execute("DELETE FROM runs WHERE session_id = ?1", params![id])?;
            tx.execute(
                "UPDATE sessions SET status = 'queued', reason = NULL, step = 0,
                     started_unix_s = NULL, finished_unix_s = NULL, wall_s = NULL,
                     summary_json = NULL WHERE id = ?1",
                params![id],
            )?;
            history(tx, &id, SessionStatus::Queued, 0)?;
            Ok(())
        })
    }

    fn recover(&self) -> Result<Vec<Result<StoredSession, Quarantined>>, StoreError> {
        let now = now_unix_s();
        let marked = self.write(|tx| {
            tx.execute(
                "INSERT INTO status_history (session_id, at_unix_s, status, step)
                 SELECT id, ?1, 'interrupted', step FROM sessions WHERE status = 'running'",
                params![now],
            )?;
            tx.execute(
                "UPDATE sessions SET status = 'interrupted', finished_unix_s = ?1,
                     reason = ?2 || step || ?3 WHERE status = 'running'",
                params![now, INTERRUPTED_REASON[0], INTERRUPTED_REASON[1]],
            )?;
            Ok(())
        });
        if let Err(e) = &marked {
            if !e.is_unwritable() {
                return Err(marked.unwrap_err());
            }
            tracing::warn!(
                "could not mark the sessions left running as interrupted ({e}): they are shown \
                 interrupted, and the next start that can write marks them"
            );
        }
        let mut sessions = read_sessions(&self.conn())?;
        if marked.is_err() {
            for s in sessions.iter_mut().flatten() {
                if s.status == SessionStatus::Running {
                    s.status = SessionStatus::Interrupted;
                    s.finished_unix_s = Some(now);
                    let [before, after] = INTERRUPTED_REASON;
                    s.reason = Some(format!("{before}{}{after}", s.step));
                }
            }
        }
        Ok(sessions)
    }

    fn quarantine(&self, rows: &[Quarantined]) -> Result<(), StoreError> {
        let now = now_unix_s();
        self.write(|tx| {
            // Entries of rows that read again (fixed by hand) go; the others are rewritten
            // only if they changed.
            let mut keep = tx.prepare_cached(
                "INSERT INTO quarantine (kind, id, reason, at_unix_s) VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (kind, id) DO UPDATE SET reason = excluded.reason,
                     at_unix_s = excluded.at_unix_s WHERE reason <> excluded.reason",
            )?;
            for q in rows {
                keep.execute(params![q.kind, q.id, q.reason, now])?;
            }
            let listed: Vec<(String, String)> = {
                let mut stmt = tx.prepare("SELECT kind, id FROM quarantine")?;
                stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?.collect::<Result<_, _>>()?
            };
            for (kind, id) in listed {
                if !rows.iter().any(|q| q.kind == kind && q.id == id) {
                    tx.execute("DELETE FROM quarantine WHERE kind = ?1 AND id = ?2", [kind, id])?;
                }
            }
            Ok(())
        })
    }

    fn writable(&self) -> Result<(), StoreError> {
        self.check_reserve()?;
        if self.health.probe_due() {
            // Its outcome goes to the health (a failure is logged there).
            let _ = self.write(|tx| {
                tx.execute(
                    "INSERT OR REPLACE INTO store_probe (id, at_unix_s) VALUES (1, ?1)",
                    params![now_unix_s()],
                )?;
                Ok(())
            });
        }
        self.health.failure().map_or(Ok(()), Err)
    }

    fn load_session(&self, id: &Uuid) -> Result<Option<StoredSession>, StoreError> {
        // Rare (a cluster's API nodes use it; the embedded server holds every session):
        // reuse the full read.
        Ok(read_sessions(&self.conn())?.into_iter().flatten().find(|s| s.id == *id))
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

    fn load_commands(&self, id: &Uuid) -> Result<Option<String>, StoreError> {
        Ok(self
            .conn()
            .query_row(
                "SELECT body FROM session_commands WHERE session_id = ?1",
                params![id.to_string()],
                |r| r.get(0),
            )
            .optional()?)
    }

    fn add_operator_command(&self, id: &Uuid, seq: u64, body: &str) -> Result<(), StoreError> {
        self.write(|tx| {
            tx.execute(
                "INSERT OR REPLACE INTO session_operator_commands (session_id, seq, body)
                 VALUES (?1, ?2, ?3)",
                params![id.to_string(), seq as i64, body],
            )?;
            Ok(())
        })
    }

    fn load_operator_commands(&self, id: &Uuid) -> Result<Vec<String>, StoreError> {
        let conn = self.conn();
        let mut stmt = conn.prepare(
            "SELECT body FROM session_operator_commands WHERE session_id = ?1 ORDER BY seq",
        )?;
        let rows = stmt.query_map(params![id.to_string()], |r| r.get(0))?;
        Ok(rows.collect::<Result<_, _>>()?)
    }

    fn delete(&self, id: &Uuid) -> Result<(), StoreError> {
        self.write(|tx| {
            tx.execute("DELETE FROM sessions WHERE id = ?1", params![id.to_string()])?;
            Ok(())
        })
    }

    fn enforce_retention(&self, max_runs: u64, max_bytes: u64) -> Result<Vec<Uuid>, StoreError> {
        self.write(|tx| {
            let ended: Vec<(String, i64)> = {
                let mut stmt = tx.prepare(
                    "SELECT s.id, coalesce(length(r.trajectory), 0) FROM sessions s
                     LEFT JOIN runs r ON r.session_id = s.id
                     WHERE s.status IN ('completed', 'cancelled', 'failed', 'interrupted')
                       AND s.id NOT IN (SELECT id FROM quarantine WHERE kind = 'session')
                     ORDER BY s.seq",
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
            Ok(deleted)
        })
    }

    fn insert_sweep(&self, s: &NewSweep<'_>) -> Result<(), StoreError> {
        self.check_reserve()?;
        self.write(|tx| {
            tx.execute(
                "INSERT INTO sweeps (id, owner, document, status, created_unix_s)
                 VALUES (?1, ?2, ?3, 'queued', ?4)",
                params![s.id.to_string(), s.owner, s.document, s.created_unix_s],
            )?;
            Ok(())
        })
    }

    fn mark_sweep(&self, id: &Uuid, status: SweepStatus, at_unix_s: f64) -> Result<(), StoreError> {
        let id = id.to_string();
        // An ended sweep stays ended: a late `running` (its first variant's start) cannot
        // undo a cancel.
        let sql = match status {
            SweepStatus::Running => {
                "UPDATE sweeps SET status = ?2, started_unix_s = coalesce(started_unix_s, ?3)
                 WHERE id = ?1 AND status IN ('queued', 'running')"
            }
            SweepStatus::Queued => {
                "UPDATE sweeps SET status = ?2, finished_unix_s = NULL
                 WHERE id = ?1 AND status IN ('queued', 'running') AND ?3 = ?3"
            }
            SweepStatus::Completed | SweepStatus::Cancelled => {
                "UPDATE sweeps SET status = ?2, finished_unix_s = ?3
                 WHERE id = ?1 AND status IN ('queued', 'running')"
            }
        };
        self.write(|tx| {
            tx.execute(sql, params![id, status.as_str(), at_unix_s])?;
            Ok(())
        })
    }

    fn record_sweep_rows(&self, id: &Uuid, rows: &[StoredRow]) -> Result<(), StoreError> {
        self.write(|tx| {
            // rowid order is insertion order: the completion order, read back by load_sweeps.
            // Once per variant, and none for a sweep cancelled or deleted meanwhile.
            let mut stmt = tx.prepare_cached(
                "INSERT OR IGNORE INTO sweep_rows (sweep_id, variant, row_json)
                 SELECT ?1, ?2, ?3 WHERE EXISTS
                     (SELECT 1 FROM sweeps WHERE id = ?1 AND status <> 'cancelled')",
            )?;
            let id = id.to_string();
            for r in rows {
                stmt.execute(params![id, r.variant as i64, r.row_json])?;
            }
            Ok(())
        })
    }

    fn load_sweeps(&self) -> Result<Vec<Result<StoredSweep, Quarantined>>, StoreError> {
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
                let Ok(uuid) = Uuid::parse_str(&id) else {
                    let reason = format!("id `{id}` is not a UUID");
                    sweeps.push(Err(Quarantined { kind: "sweep", id, reason }));
                    continue;
                };
                let Some(status) = SweepStatus::parse(&status) else {
                    let reason = format!("status `{status}` is not one this version knows");
                    sweeps.push(Err(Quarantined { kind: "sweep", id, reason }));
                    continue;
                };
                let rows = rows_stmt
                    .query_map([&id], |r| {
                        Ok(StoredRow { variant: r.get::<_, i64>(0)? as u64, row_json: r.get(1)? })
                    })?
                    .collect::<Result<Vec<_>, _>>()?;
                sweeps.push(Ok(StoredSweep {
                    id: uuid,
                    owner,
                    document,
                    status,
                    created_unix_s: created,
                    started_unix_s: started,
                    finished_unix_s: finished,
                    rows,
                }));
            }
        }
        tx.commit()?;
        Ok(sweeps)
    }

    fn delete_sweep(&self, id: &Uuid) -> Result<(), StoreError> {
        self.write(|tx| {
            tx.execute("DELETE FROM sweeps WHERE id = ?1", [id.to_string()])?;
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_store() -> (SqliteStore, PathBuf) {
        let dir = std::env::temp_dir().join(format!("shoal-store-{}", Uuid::new_v4()));
        (SqliteStore::open_dir(&dir).unwrap(), dir)
    }

    fn recovered(store: &SqliteStore) -> Vec<StoredSession> {
        store.recover().unwrap().into_iter().map(Result::unwrap).collect()
    }

    fn sweeps(store: &SqliteStore) -> Vec<StoredSweep> {
        store.load_sweeps().unwrap().into_iter().map(Result::unwrap).collect()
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
            commands_json: None,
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
        store.mark_sweep(&id, SweepStatus::Running, 2.0).unwrap();
        let row = |k: u64| StoredRow { variant: k, row_json: format!("{{\"v\": {k}}}") };
        store.record_sweep_rows(&id, &[row(3), row(0)]).unwrap();
        // A variant re-run after a crash writes its row again: kept once.
        store.record_sweep_rows(&id, &[row(0), row(1)]).unwrap();
        drop(store);
        let store = SqliteStore::open_dir(&dir).unwrap();
        let all = sweeps(&store);
        assert_eq!(all.len(), 1);
        let s = &all[0];
        assert_eq!((s.id, s.status, s.started_unix_s), (id, SweepStatus::Running, Some(2.0)));
        assert_eq!((s.owner.as_deref(), s.document.as_str()), (Some("ana"), doc));
        assert_eq!(s.rows, [row(3), row(0), row(1)]);
        store.mark_sweep(&id, SweepStatus::Completed, 5.0).unwrap();
        assert_eq!(sweeps(&store)[0].finished_unix_s, Some(5.0));
        store.delete_sweep(&id).unwrap();
        assert!(sweeps(&store).is_empty());
        let n: i64 =
            store.conn().query_row("SELECT count(*) FROM sweep_rows", [], |r| r.get(0)).unwrap();
        assert_eq!(n, 0, "rows go with their sweep");
    }

    #[test]
    fn a_cancelled_or_deleted_sweep_takes_no_row_and_stays_cancelled() {
        let (store, _) = temp_store();
        let id = Uuid::new_v4();
        let doc = r#"{"base": "paper-fig1"}"#;
        store
            .insert_sweep(&NewSweep { id, owner: None, created_unix_s: 1.0, document: doc })
            .unwrap();
        let row = |k: u64| StoredRow { variant: k, row_json: format!("{{\"v\": {k}}}") };
        store.record_sweep_rows(&id, &[row(0)]).unwrap();
        store.mark_sweep(&id, SweepStatus::Cancelled, 3.0).unwrap();
        // A variant that was in flight, and its sweep's first start written late.
        store.record_sweep_rows(&id, &[row(1)]).unwrap();
        store.mark_sweep(&id, SweepStatus::Running, 4.0).unwrap();
        let s = &sweeps(&store)[0];
        assert_eq!((s.status, s.finished_unix_s), (SweepStatus::Cancelled, Some(3.0)));
        assert_eq!(s.rows, [row(0)]);
        store.delete_sweep(&id).unwrap();
        store.record_sweep_rows(&id, &[row(2)]).unwrap();
        assert!(sweeps(&store).is_empty(), "rows of a deleted sweep are dropped, no error");
    }

    #[test]
    fn rows_that_do_not_read_come_back_as_errors_and_retention_keeps_quarantined_ones() {
        let (store, _) = temp_store();
        let ids: Vec<Uuid> = (0..3).map(|i| admit(&store, i)).collect();
        for id in &ids {
            store.finish(id, &end(SessionStatus::Completed, 10)).unwrap();
        }
        store
            .conn()
            .execute("UPDATE sessions SET status = 'archived' WHERE id = ?1", [ids[0].to_string()])
            .unwrap();
        let all = store.recover().unwrap();
        let Err(q) = &all[0] else { panic!("an unknown status reads: {:?}", all[0]) };
        assert_eq!((q.kind, q.id.as_str()), ("session", ids[0].to_string().as_str()));
        assert!(q.reason.contains("status `archived`"), "{}", q.reason);
        assert!(all[1].is_ok() && all[2].is_ok());
        let other = Quarantined { kind: "session", id: ids[1].to_string(), reason: "x".into() };
        store.quarantine(&[q.clone(), other.clone()]).unwrap();
        // Retention to zero ended runs: only the one neither quarantined nor unknown goes.
        assert_eq!(store.enforce_retention(0, 0).unwrap(), vec![ids[2]]);
        // A row that reads again leaves the list.
        store.quarantine(std::slice::from_ref(q)).unwrap();
        let n: i64 =
            store.conn().query_row("SELECT count(*) FROM quarantine", [], |r| r.get(0)).unwrap();
        assert_eq!(n, 1);
        assert_eq!(store.enforce_retention(0, 0).unwrap(), vec![ids[1]]);
    }

    #[test]
    fn an_empty_file_is_refused_and_a_new_store_is_created_whole() {
        let dir = std::env::temp_dir().join(format!("shoal-store-{}", Uuid::new_v4()));
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("shoal.db");
        std::fs::File::create(&db).unwrap();
        let e = SqliteStore::open(&db).unwrap_err().to_string();
        assert!(e.contains(&db.display().to_string()) && e.contains("0 bytes"), "{e}");
        assert_eq!(std::fs::metadata(&db).unwrap().len(), 0, "left as it was");
        std::fs::remove_file(&db).unwrap();
        let store = SqliteStore::open(&db).unwrap();
        assert!(!dir.join("shoal.db.new").exists());
        let version: i64 =
            store.conn().pragma_query_value(None, "user_version", |r| r.get(0)).unwrap();
        assert_eq!(version, MIGRATIONS.len() as i64);
        store.writable().unwrap();
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn the_end_of_a_session_deleted_while_it_ran_is_not_an_error() {
        let (store, _) = temp_store();
        let id = admit(&store, 0);
        store.mark_running(&id, 2.0).unwrap();
        store.delete(&id).unwrap();
        store.finish(&id, &end(SessionStatus::Cancelled, 10)).unwrap();
        assert!(recovered(&store).is_empty());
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
        let all = recovered(&store);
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
        let all = recovered(&store);
        assert_eq!(all[0].status, SessionStatus::Interrupted);
        assert_eq!(all[0].step, 1234);
        assert!(all[0].reason.as_deref().unwrap().contains("step 1234"));
        assert_eq!(all[1].id, queued);
        assert_eq!(all[1].status, SessionStatus::Queued);
        store.requeue(&running).unwrap();
        assert_eq!(recovered(&store)[0].status, SessionStatus::Queued);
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
        let left = recovered(&store);
        assert_eq!(left.len(), 1);
        assert_eq!(left[0].id, ids[4]);
        assert!(store.load_run(&ids[0]).unwrap().is_none(), "runs go with their sessions");
    }
}
