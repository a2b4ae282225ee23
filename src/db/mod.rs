//! SQLite storage through sqlx: robots, sessions, measurement batches and
//! their samples, estimates and replans, and the idempotency records of
//! batches.
//!
//! Every connection runs in WAL mode with `synchronous=FULL`, foreign keys
//! on and a busy timeout (the pragmas are set by the connect options, so on
//! every connection), except the write connection's commits, which leave
//! the sync of the WAL to the writer's sync thread. All writes go through
//! the single [`writer::Writer`]: one task owning the only write
//! connection, which commits every write waiting in one transaction (group
//! commit, each write in its own savepoint) and answers each once its WAL
//! frames are synced to disk; see
//! [`writer`] for how to add a write. Reads use a separate pool of
//! read-only connections and, with WAL, never wait for the writer; the
//! few indexed reads of a session's view run on the caller's thread on
//! read-only connections of their own (see [`readers`]).
//!
//! The WAL is checkpointed by a task on a connection of its own, not by
//! the commit that fills it (see `checkpoint`).
//!
//! A session's measurement counts (batches, samples per frame, pairs) are
//! counters kept with the session (`session_counters`, with the per-point
//! state behind the pairs in `session_points`), updated in the same
//! transaction as the batch; nothing reads the samples back to count them.
//! A batch's samples are one JSON text in its own row (`batches.samples`,
//! migration 0007): an upload inserts one row, not one per sample, and a
//! session's samples are its batches' in order.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::{ConnectOptions, Row};

use crate::session::{Acceptance, Method, Sample, SessionSpec};

pub mod cells;
mod checkpoint;
mod estimates;
mod ingest;
pub mod readers;
pub mod records;
pub mod writer;

pub use estimates::{EstimateRecord, ReplanRecord, ReplanSummaryRecord, StoredEstimate};
pub use ingest::Pairing;
use readers::{Columns, InlineReaders, ReadError};
pub use records::{Stored, StoredCalibration, StoredCamera, StoredGrid, StoredRobot, StoredSetup};
use writer::Writer;

/// Result of the storage layer.
pub type Result<T> = std::result::Result<T, sqlx::Error>;

/// A stored robot.
#[derive(Debug, Clone)]
pub struct RobotRecord {
    pub id: String,
    pub name: String,
    /// The model as given.
    pub model: Stored<StoredRobot>,
    pub created_at: i64,
    /// Owning cell (`None`: the admin's, or made in open mode).
    pub cell_id: Option<String>,
    /// Id of the token that stored it.
    pub created_by: Option<String>,
}

/// A stored session.
#[derive(Debug, Clone)]
pub struct SessionRecord {
    pub id: String,
    pub method: String,
    pub label: Option<String>,
    pub robot_id: Option<String>,
    /// The robot model, a snapshot taken at creation.
    pub robot: Stored<StoredRobot>,
    /// Grid points in E_b (mm).
    pub grid: Option<Stored<StoredGrid>>,
    /// The camera of a camera session.
    pub camera: Option<Stored<StoredCamera>>,
    pub created_at: i64,
    /// Owning cell (`None`: the admin's, or made in open mode).
    pub cell_id: Option<String>,
    /// Id of the token that stored it.
    pub created_by: Option<String>,
    /// Acceptance criteria set at creation, if any (stored as the JSON
    /// object of migration 0004).
    pub acceptance: Option<Acceptance>,
    /// The members only some methods take (`refine`), if any given
    /// (migration 0008).
    pub setup: Option<Stored<StoredSetup>>,
}

fn stored_error(what: &str, e: impl std::fmt::Display) -> sqlx::Error {
    sqlx::Error::Decode(format!("stored {what}: {e}").into())
}

impl SessionRecord {
    /// The session's method.
    pub fn method(&self) -> Result<Method> {
        Method::parse(&self.method).ok_or_else(|| stored_error("method", &self.method))
    }

    /// What the session is, read back from its record.
    pub fn spec(&self) -> Result<SessionSpec> {
        fn stored(what: &str) -> impl Fn(crate::core::Error) -> sqlx::Error + '_ {
            move |e| stored_error(what, e)
        }
        Ok(SessionSpec {
            method: self.method()?,
            chain: self.robot.get("robot")?.chain().map_err(stored("robot"))?,
            grid: match &self.grid {
                Some(g) => Some(
                    g.get("grid")?
                        .into_iter()
                        .map(nalgebra::Vector3::from)
                        .collect(),
                ),
                None => None,
            },
            cameras: {
                let several = match &self.setup {
                    Some(s) => s.get("setup")?.cameras,
                    None => None,
                };
                match (&self.camera, several) {
                    (Some(c), _) => vec![c
                        .get("camera")?
                        .camera_or_unposed()
                        .map_err(stored("camera"))?],
                    (None, Some(list)) => list
                        .iter()
                        .map(|c| c.camera_or_unposed().map_err(stored("cameras")))
                        .collect::<Result<Vec<_>>>()?,
                    (None, None) => Vec::new(),
                }
            },
            setup: match &self.setup {
                Some(s) => s.get("setup")?.into(),
                None => Default::default(),
            },
        })
    }
}

/// Outcome of storing a batch.
#[derive(Debug, Clone, PartialEq)]
pub enum BatchOutcome {
    /// Stored now; the JSON answer.
    Stored(String),
    /// The key was used before with the same body: the first answer.
    Replayed(String),
    /// The key was used before with another body.
    Conflict,
}

/// Counts of a session's measurements.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub batches: i64,
    pub original: i64,
    pub current: i64,
    /// Points usable by the session's method (see [`Pairing`]).
    pub pairs: i64,
}

/// What `GET /v1/sessions/{id}` shows of a session, read in one query.
#[derive(Debug, Clone)]
pub struct SessionView {
    pub record: SessionRecord,
    pub counts: Counts,
    /// The latest estimate's answer, as answered (JSON; never parsed).
    pub latest_estimate: Option<String>,
    /// The replans, oldest first.
    pub replans: Vec<ReplanSummaryRecord>,
}

/// Acceptance criteria as stored (the JSON object of migration 0004).
#[derive(serde::Serialize, serde::Deserialize)]
struct AcceptanceRow {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_residual_rms: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_position_std: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_rotation_std: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max_condition_number: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    min_points: Option<usize>,
    /// Added with the model check (API v1.2); absent in older rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    min_model_p: Option<f64>,
}

impl From<AcceptanceRow> for Acceptance {
    fn from(a: AcceptanceRow) -> Self {
        Acceptance {
            max_residual_rms: a.max_residual_rms,
            max_position_std: a.max_position_std,
            max_rotation_std: a.max_rotation_std,
            max_condition_number: a.max_condition_number,
            min_points: a.min_points,
            min_model_p: a.min_model_p,
        }
    }
}

fn acceptance_json(a: &Acceptance) -> String {
    serde_json::to_string(&AcceptanceRow {
        max_residual_rms: a.max_residual_rms,
        max_position_std: a.max_position_std,
        max_rotation_std: a.max_rotation_std,
        max_condition_number: a.max_condition_number,
        min_points: a.min_points,
        min_model_p: a.min_model_p,
    })
    .unwrap_or_default()
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// Connections of the read pool.
pub const READERS: u32 = 8;

/// The database: a pool of read-only connections and the single writer.
#[derive(Debug, Clone)]
pub struct Db {
    pool: SqlitePool,
    /// Short reads on the caller's thread (see [`readers`]).
    inline: std::sync::Arc<InlineReaders>,
    writer: Writer,
    checkpointer: std::sync::Arc<checkpoint::Checkpointer>,
}

/// The session, its counters and its latest estimate's answer, by id.
const SESSION_VIEW: &str = "SELECT s.id, s.method, s.label, s.robot_id, s.robot, s.grid, s.camera,
            s.created_at, s.cell_id, s.created_by, s.acceptance, s.setup,
            c.batches, c.original, c.current, c.pairs,
            (SELECT e.answer FROM estimates e WHERE e.session_id = s.id
             ORDER BY e.seq DESC LIMIT 1)
     FROM sessions s LEFT JOIN session_counters c ON c.session_id = s.id
     WHERE s.id = ?";

/// The batches holding a session's latest sample of some point and frame,
/// in order (see [`Db::latest_samples`]).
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
        record: Db::session_row(r)?,
    })
}

/// [`Db::session_view`] on a `rusqlite` connection.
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

impl Db {
    /// Opens (creating if missing) the database at `path`, runs the
    /// migrations on the write connection, starts the writer and opens the
    /// read pool.
    pub async fn open(path: &Path) -> Result<Db> {
        Db::open_with(path, checkpoint::WalLimits::default()).await
    }

    /// [`Db::open`] with other limits on the WAL (tests).
    pub(crate) async fn open_with(path: &Path, wal: checkpoint::WalLimits) -> Result<Db> {
        let opts = SqliteConnectOptions::from_str("sqlite:")?
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(10));
        let mut conn = opts.connect().await?;
        sqlx::migrate!("./migrations").run(&mut conn).await?;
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
        let checkpointer = std::sync::Arc::new(checkpoint::Checkpointer::start(
            opts.connect().await?,
            writer.committed(),
            writer.wal_restart(),
            wal,
        ));
        let pool = SqlitePoolOptions::new()
            .max_connections(READERS)
            .acquire_timeout(Duration::from_secs(15))
            .connect_with(opts.create_if_missing(false).read_only(true))
            .await?;
        Ok(Db {
            pool,
            inline: std::sync::Arc::new(InlineReaders::new(path)),
            writer,
            checkpointer,
        })
    }

    /// Groups and jobs the writer has committed since the database was
    /// opened.
    pub fn writer_stats(&self) -> writer::WriterStats {
        self.writer.stats()
    }

    /// The single writer, for write jobs of other modules (see [`writer`]).
    pub fn writer(&self) -> &Writer {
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
    /// and the read pool.
    pub async fn close(&self) {
        self.inline.close();
        self.pool.close().await;
        self.checkpointer.stop().await;
        self.writer.close().await;
    }

    // ------------------------------------------------------------ robots

    pub async fn insert_robot(&self, r: &RobotRecord) -> Result<()> {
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

    pub async fn get_robot(&self, id: &str) -> Result<Option<RobotRecord>> {
        let row = sqlx::query(
            "SELECT id, name, model, created_at, cell_id, created_by FROM robots WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(Self::robot_row))
    }

    fn robot_row(r: sqlx::sqlite::SqliteRow) -> RobotRecord {
        RobotRecord {
            id: r.get(0),
            name: r.get(1),
            model: Stored::from_column(r.get(2)),
            created_at: r.get(3),
            cell_id: r.get(4),
            created_by: r.get(5),
        }
    }

    /// Stored robots by creation time: all of them (`cell` `None`), or
    /// those of one cell.
    pub async fn list_robots(&self, cell: Option<&str>) -> Result<Vec<RobotRecord>> {
        let rows = sqlx::query(
            "SELECT id, name, model, created_at, cell_id, created_by FROM robots
             WHERE ?1 IS NULL OR cell_id = ?1 ORDER BY created_at, id",
        )
        .bind(cell)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.into_iter().map(Self::robot_row).collect())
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

    fn session_row(r: &impl Columns) -> Result<SessionRecord> {
        Ok(SessionRecord {
            id: r.text(0, "id")?,
            method: r.text(1, "method")?,
            label: r.opt_text(2)?,
            robot_id: r.opt_text(3)?,
            robot: Stored::from_column(r.text(4, "robot")?),
            grid: r.opt_text(5)?.map(Stored::from_column),
            camera: r.opt_text(6)?.map(Stored::from_column),
            created_at: r.int(7, "created_at")?,
            cell_id: r.opt_text(8)?,
            created_by: r.opt_text(9)?,
            acceptance: readers::json::<AcceptanceRow>("acceptance", r.opt_text(10)?)?
                .map(Acceptance::from),
            setup: r.opt_text(11)?.map(Stored::from_column),
        })
    }

    pub async fn get_session(&self, id: &str) -> Result<Option<SessionRecord>> {
        let row = sqlx::query(
            "SELECT id, method, label, robot_id, robot, grid, camera, created_at, cell_id, created_by,
                    acceptance, setup
             FROM sessions WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(Self::session_row).transpose()
    }

    /// A session with its counters and latest estimate (one query of
    /// indexed reads) and its replan summaries (a second, from the replans'
    /// columns): on the caller's thread (see [`readers`]), or through the
    /// pool when the database is busy.
    pub async fn session_view(&self, id: &str) -> Result<Option<SessionView>> {
        match self.inline.read(|c| session_view_on(c, id)) {
            Some(view) => view,
            None => self.session_view_pooled(id).await,
        }
    }

    /// [`Db::session_view`] through the pool.
    pub(crate) async fn session_view_pooled(&self, id: &str) -> Result<Option<SessionView>> {
        let row = sqlx::query(SESSION_VIEW)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        let Some(r) = row else { return Ok(None) };
        let mut view = session_view_row(&r)?;
        view.replans = self.replans(id).await?;
        Ok(Some(view))
    }

    /// Sessions, newest first, at most `limit`: of every cell (`cell`
    /// `None`) or of one.
    pub async fn list_sessions(
        &self,
        limit: i64,
        cell: Option<&str>,
    ) -> Result<Vec<SessionRecord>> {
        let rows = sqlx::query(
            "SELECT id, method, label, robot_id, robot, grid, camera, created_at, cell_id, created_by,
                    acceptance, setup
             FROM sessions WHERE ?2 IS NULL OR cell_id = ?2
             ORDER BY created_at DESC, rowid DESC LIMIT ?1",
        )
        .bind(limit)
        .bind(cell)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(Self::session_row).collect()
    }

    // ------------------------------------------------------------ samples

    /// The samples of batch rows (their `samples` text), in the rows'
    /// order.
    fn batch_samples(rows: Vec<(String,)>) -> Result<Vec<Sample>> {
        let mut out = Vec::new();
        for (text,) in rows {
            ingest::decode_samples(&text, &mut out)?;
        }
        Ok(out)
    }

    /// All samples of a session in the order they were stored: its
    /// batches in order, each batch's samples in theirs.
    pub async fn samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        let rows = sqlx::query_as("SELECT samples FROM batches WHERE session_id = ? ORDER BY seq")
            .bind(session_id)
            .fetch_all(&self.pool)
            .await?;
        Self::batch_samples(rows)
    }

    /// The latest sample of each point in each frame, in the order they
    /// were stored: what [`crate::session::SessionSpec::latest`] keeps of
    /// [`Db::samples`], read in one query through the per-point state:
    /// only the batches that hold a point's latest sample (one per point
    /// and frame at most, however many the session holds). Of their
    /// samples, the last of each point and frame is kept: the pointer of
    /// session_points names it, as no later sample of that point and frame
    /// exists in any batch.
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
                texts.push((r.text(0, "samples")?,));
            }
            Ok(texts)
        });
        let rows = match inline {
            Some(rows) => rows?,
            None => {
                sqlx::query_as(LATEST_BATCHES)
                    .bind(session_id)
                    .fetch_all(&self.pool)
                    .await?
            }
        };
        let all = Self::batch_samples(rows)?;
        let mut seen = std::collections::BTreeSet::new();
        let mut latest: Vec<Sample> = all
            .into_iter()
            .rev()
            .filter(|s| seen.insert((s.point, s.frame)))
            .collect();
        latest.reverse();
        Ok(latest)
    }

    /// Batch, sample and pair counts of a session, from its counters (one
    /// indexed read; zeros for a session without measurements).
    pub async fn counts(&self, session_id: &str) -> Result<Counts> {
        let row = sqlx::query(
            "SELECT batches, original, current, pairs FROM session_counters WHERE session_id = ?",
        )
        .bind(session_id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row
            .map(|r| Counts {
                batches: r.get(0),
                original: r.get(1),
                current: r.get(2),
                pairs: r.get(3),
            })
            .unwrap_or_default())
    }
}

#[cfg(test)]
mod tests;

/// A new id with a readable prefix, e.g. `ses_0193c1…`: a UUID v7 (RFC
/// 9562), whose first 48 bits are the time in milliseconds and the rest
/// random bits (and the uuid crate's counter within a millisecond). New
/// ids sort after older ones, so each table's index of ids grows at its
/// end: a measurement batch's id no longer dirties a page of its own
/// somewhere in the batches' index, and the WAL written per upload (64
/// clients) fell from 40–42 kB to 35–37 kB. Ids name records; nothing
/// secret is made of them (tokens are drawn from the OS's generator in
/// `api::auth`).
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}_{}", uuid::Uuid::now_v7().simple())
}
