//! The SQLite adapter: embedded, the default, one process per file.
//!
//! Every connection runs in WAL mode with `synchronous=FULL`, foreign keys
//! on and a busy timeout (the pragmas are set by the connect options, so on
//! every connection), except the write connection's commits, which leave
//! the sync of the WAL to the writer's sync thread. All writes go through
//! the single [`writer::Writer`]: one task owning the only write
//! connection, which commits every write waiting in one transaction (group
//! commit, each write in its own savepoint) and answers each once its WAL
//! frames are synced to disk; see [`writer`] for how to add a write. Reads
//! use a separate pool of read-only connections and, with WAL, never wait
//! for the writer; the few indexed reads of a session's view run on the
//! caller's thread on read-only connections of their own (see
//! [`readers`]).
//!
//! The WAL is checkpointed by a task on a connection of its own, not by
//! the commit that fills it (see `checkpoint`).
//!
//! The single writer lives in one process, so one process serves one file:
//! [`lock`] holds an exclusive lock on a file beside the database for the
//! process's life, and a second process refuses to start. Being the only
//! writer is also what lets the token rows be cached ([`tokens`]).

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::ConnectOptions;

use super::rows::{self, Columns};
use super::{
    acceptance_json, Counts, OpenError, Options, Result, SessionRecord, SessionView, Stored,
};
use crate::session::Sample;

mod cells;
mod checkpoint;
mod estimates;
mod ingest;
mod lock;
pub(crate) mod readers;
mod tokens;
pub mod writer;

use readers::{InlineReaders, ReadError};
pub(crate) use writer::sqlite_error;
use writer::Writer;

/// Connections of the read pool.
pub const READERS: u32 = 8;

/// The SQLite database: a pool of read-only connections, the single
/// writer, the checkpointer, and the lock that keeps other processes off
/// the file.
#[derive(Debug)]
pub struct SqliteStore {
    pool: SqlitePool,
    /// Short reads on the caller's thread (see [`readers`]).
    inline: InlineReaders,
    writer: Writer,
    checkpointer: checkpoint::Checkpointer,
    /// Token rows recently read (see [`tokens`]).
    tokens: tokens::TokenCache,
    /// Held until [`SqliteStore::close`] (or the process's end).
    lock: lock::FileLock,
}

super::port::storage_by_inherent_methods!(SqliteStore, "sqlite");

/// The session, its counters and its latest estimate's answer, by id.
const SESSION_VIEW: &str = "SELECT s.id, s.method, s.label, s.robot_id, s.robot, s.grid, s.camera,
            s.created_at, s.cell_id, s.created_by, s.acceptance, s.setup,
            c.batches, c.original, c.current, c.pairs,
            (SELECT e.answer FROM estimates e WHERE e.session_id = s.id
             ORDER BY e.seq DESC LIMIT 1)
     FROM sessions s LEFT JOIN session_counters c ON c.session_id = s.id
     WHERE s.id = ?";

/// The batches holding a session's latest sample of some point and frame,
/// in order (see [`SqliteStore::latest_samples`]).
const LATEST_BATCHES: &str = "SELECT samples FROM batches
     WHERE session_id = ?1 AND seq IN (
         SELECT original_seq FROM session_points WHERE session_id = ?1
         UNION
         SELECT current_seq FROM session_points WHERE session_id = ?1)
     ORDER BY seq";

/// A row of [`SESSION_VIEW`], without the replans.
fn session_view_row(r: &impl Columns) -> Result<SessionView> {
    Ok(SessionView {
        counts: Counts {
            batches: r.opt_int(12)?.unwrap_or(0),
            original: r.opt_int(13)?.unwrap_or(0),
            current: r.opt_int(14)?.unwrap_or(0),
            pairs: r.opt_int(15)?.unwrap_or(0),
        },
        latest_estimate: r.opt_text(16)?,
        replans: Vec::new(),
        record: rows::session_row(r)?,
    })
}

/// [`SqliteStore::session_view`] on a `rusqlite` connection.
fn session_view_on(
    c: &rusqlite::Connection,
    id: &str,
) -> std::result::Result<Option<SessionView>, ReadError> {
    // One read transaction: the replans are those of the same commit.
    let tx = c.unchecked_transaction()?;
    let mut view = {
        let mut st = tx.prepare_cached(SESSION_VIEW)?;
        let mut rows = st.query([id])?;
        match rows.next()? {
            Some(r) => session_view_row(r)?,
            None => return Ok(None),
        }
    };
    view.replans = estimates::replans_on(&tx, id)?;
    Ok(Some(view))
}

/// Syncs the directory holding the database file at `path` (its entries:
/// the database, its WAL).
fn sync_dir_of(path: &Path) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::File::open(dir)?.sync_all()?;
    Ok(())
}

impl SqliteStore {
    /// Takes the file's lock (refusing a file another process serves),
    /// opens (creating if missing) the database at `path`, runs the
    /// migrations on the write connection, starts the writer and opens the
    /// read pool.
    pub async fn open(
        path: &Path,
        options: Options,
    ) -> std::result::Result<SqliteStore, OpenError> {
        SqliteStore::open_with(path, options, checkpoint::WalLimits::default()).await
    }

    /// [`SqliteStore::open`] with other limits on the WAL (tests).
    pub(crate) async fn open_with(
        path: &Path,
        options: Options,
        wal: checkpoint::WalLimits,
    ) -> std::result::Result<SqliteStore, OpenError> {
        let lock = lock::FileLock::acquire(path)?;
        let opts = SqliteConnectOptions::from_str("sqlite:")?
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        let mut conn = opts.connect().await?;
        sqlx::migrate!("./migrations/sqlite").run(&mut conn).await?;
        // Checkpoints run on their own connection (see [`checkpoint`]).
        // The writer keeps the savepoints' sub-journals in memory (each
        // job of a group has one; on disk, every page a job first touches
        // is written to a temporary file: the writer's pwrite calls in a
        // profile). Its page cache is SQLite's default of ~2 MiB: with
        // 64 MiB, 4.8 % of the server's CPU (64 clients uploading) went to
        // `pcache1TruncateUnsafe` scanning the whole cache at the end of
        // every transaction (b-tree balancing leaves a page keyed past the
        // end of the file, so the truncate cannot take its short path), and
        // 0.3 % with 2 MiB; pages it no longer holds are read back from the
        // OS's cache, and a group larger than it spills into the WAL before
        // its commit, which is still one transaction.
        // Its commits do not wait for the disk (`synchronous = NORMAL`):
        // the writer's sync thread syncs the WAL after each group, while
        // the next one runs, and answers a write only then (see
        // [`writer`]).
        // When the WAL starts over (see [`checkpoint`]), a file grown past
        // `kept_bytes` in a burst is truncated to that.
        sqlx::query(&format!(
            "PRAGMA wal_autocheckpoint = 0; PRAGMA temp_store = MEMORY;
             PRAGMA synchronous = NORMAL; PRAGMA journal_size_limit = {}",
            wal.kept_bytes()
        ))
        .execute(&mut conn)
        .await?;
        // The WAL file was made by the migrations: its directory entry is
        // made durable once, before any write is acknowledged.
        sync_dir_of(path)?;
        let writer = Writer::start(conn, writer::sync_wal_of(path))?;
        let checkpointer = checkpoint::Checkpointer::start(
            opts.connect().await?,
            writer.committed(),
            writer.wal_restart(),
            wal,
        );
        let pool = SqlitePoolOptions::new()
            .max_connections(READERS)
            .acquire_timeout(options.timeout)
            .connect_with(opts.create_if_missing(false).read_only(true))
            .await?;
        Ok(SqliteStore {
            pool,
            inline: InlineReaders::new(path),
            writer,
            checkpointer,
            tokens: tokens::TokenCache::default(),
            lock,
        })
    }

    /// Groups and jobs the writer has committed since the database was
    /// opened.
    #[cfg(test)]
    pub(crate) fn writer_stats(&self) -> writer::WriterStats {
        self.writer.stats()
    }

    /// The single writer, for the write jobs of this adapter's modules.
    pub(crate) fn writer(&self) -> &Writer {
        &self.writer
    }

    /// Reads from now on go through the pool (tests of that path).
    #[cfg(test)]
    pub(crate) fn close_inline_readers(&self) {
        self.inline.close();
    }

    /// Whether the database answers.
    pub async fn ping(&self) -> Result<()> {
        sqlx::query("SELECT 1")
            .execute(&self.pool)
            .await
            .map(|_| ())
    }

    /// Finishes the writes sent, closes the writer (checkpointing the WAL)
    /// and the read pool, and lets another process open the file.
    pub async fn close(&self) {
        self.inline.close();
        self.pool.close().await;
        self.checkpointer.stop().await;
        self.writer.close().await;
        self.lock.release();
    }

    // ------------------------------------------------------------ robots

    pub async fn insert_robot(&self, r: &super::RobotRecord) -> Result<()> {
        let r = r.clone();
        self.writer
            .write(move |c| {
                writer::insert_row(
                    c,
                    "INSERT INTO robots (id, name, model, created_at, cell_id, created_by)
                     VALUES (?, ?, ?, ?, ?, ?)",
                    (
                        &r.id,
                        &r.name,
                        r.model.json(),
                        r.created_at,
                        &r.cell_id,
                        &r.created_by,
                    ),
                )
            })
            .await
    }

    pub async fn get_robot(&self, id: &str) -> Result<Option<super::RobotRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {} FROM robots WHERE id = ?",
            rows::ROBOT_COLUMNS
        ))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(rows::robot_row).transpose()
    }

    pub async fn list_robots(&self, cell: Option<&str>) -> Result<Vec<super::RobotRecord>> {
        let rows = sqlx::query(&format!(
            "SELECT {} FROM robots WHERE ?1 IS NULL OR cell_id = ?1 ORDER BY created_at, id",
            rows::ROBOT_COLUMNS
        ))
        .bind(cell)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(rows::robot_row).collect()
    }

    // ------------------------------------------------------------ sessions

    pub async fn insert_session(&self, s: &SessionRecord) -> Result<()> {
        let s = s.clone();
        self.writer
            .write(move |c| {
                let acceptance = s.acceptance.as_ref().map(acceptance_json);
                writer::insert_row(
                    c,
                    "INSERT INTO sessions (id, method, label, robot_id, robot, grid, camera, created_at,
                                           cell_id, created_by, acceptance, setup)
                     VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    rusqlite::params![
                        &s.id,
                        &s.method,
                        &s.label,
                        &s.robot_id,
                        s.robot.json(),
                        s.grid.as_ref().map(Stored::json),
                        s.camera.as_ref().map(Stored::json),
                        s.created_at,
                        &s.cell_id,
                        &s.created_by,
                        acceptance,
                        s.setup.as_ref().map(Stored::json),
                    ],
                )?;
                writer::insert_row(
                    c,
                    "INSERT INTO session_counters (session_id) VALUES (?)",
                    [&s.id],
                )
            })
            .await
    }

    pub async fn get_session(&self, id: &str) -> Result<Option<SessionRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {} FROM sessions WHERE id = ?",
            rows::SESSION_COLUMNS
        ))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(rows::session_row).transpose()
    }

    /// A session with its counters and latest estimate (one query of
    /// indexed reads) and its replan summaries (a second, from the replans'
    /// columns), in one read transaction: on the caller's thread (see
    /// [`readers`]), or through the pool when the database is busy.
    pub async fn session_view(&self, id: &str) -> Result<Option<SessionView>> {
        match self.inline.read(|c| session_view_on(c, id)) {
            Some(view) => view,
            None => self.session_view_pooled(id).await,
        }
    }

    /// [`SqliteStore::session_view`] through the pool.
    pub(crate) async fn session_view_pooled(&self, id: &str) -> Result<Option<SessionView>> {
        let mut tx = self.pool.begin().await?;
        let row = sqlx::query(SESSION_VIEW)
            .bind(id)
            .fetch_optional(&mut *tx)
            .await?;
        let Some(r) = row else { return Ok(None) };
        let mut view = session_view_row(&r)?;
        view.replans = estimates::replans_in(&mut tx, id).await?;
        Ok(Some(view))
    }

    pub async fn list_sessions(
        &self,
        limit: i64,
        cell: Option<&str>,
    ) -> Result<Vec<SessionRecord>> {
        let rows = sqlx::query(&format!(
            "SELECT {} FROM sessions WHERE ?2 IS NULL OR cell_id = ?2
             ORDER BY created_at DESC, rowid DESC LIMIT ?1",
            rows::SESSION_COLUMNS
        ))
        .bind(limit)
        .bind(cell)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(rows::session_row).collect()
    }

    // ------------------------------------------------------------ samples

    pub async fn samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        let rows: Vec<(String,)> =
            sqlx::query_as("SELECT samples FROM batches WHERE session_id = ? ORDER BY seq")
                .bind(session_id)
                .fetch_all(&self.pool)
                .await?;
        super::ingest::batch_samples(rows.into_iter().map(|(t,)| t))
    }

    /// The latest sample of each point and frame: only the batches that
    /// hold a point's latest sample (one per point and frame at most,
    /// however many the session holds), by the pointers of
    /// `session_points`; of their samples the last of each point and
    /// frame, which the pointer names, as no later sample of that point
    /// and frame exists in any batch.
    ///
    /// The batches are at most two per point (its latest sample in each
    /// frame), however many the session holds, so the read is short and
    /// runs on the caller's thread (see [`readers`]).
    pub async fn latest_samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        let inline = self.inline.read(|c| {
            let mut st = c.prepare_cached(LATEST_BATCHES)?;
            let mut rows = st.query([session_id])?;
            let mut texts = Vec::new();
            while let Some(r) = rows.next()? {
                texts.push(r.text(0, "samples")?);
            }
            Ok(texts)
        });
        let texts = match inline {
            Some(rows) => rows?,
            None => {
                let rows: Vec<(String,)> = sqlx::query_as(LATEST_BATCHES)
                    .bind(session_id)
                    .fetch_all(&self.pool)
                    .await?;
                rows.into_iter().map(|(t,)| t).collect()
            }
        };
        Ok(super::ingest::latest_of(super::ingest::batch_samples(
            texts,
        )?))
    }

    pub async fn counts(&self, session_id: &str) -> Result<Counts> {
        let row = sqlx::query(
            "SELECT batches, original, current, pairs FROM session_counters WHERE session_id = ?",
        )
        .bind(session_id)
        .fetch_optional(&self.pool)
        .await?;
        row.map(|r| {
            Ok(Counts {
                batches: r.int(0, "batches")?,
                original: r.int(1, "original")?,
                current: r.int(2, "current")?,
                pairs: r.int(3, "pairs")?,
            })
        })
        .transpose()
        .map(Option::unwrap_or_default)
    }
}

#[cfg(test)]
mod tests;
