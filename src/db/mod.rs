//! Storage: robots, sessions, measurement batches and their samples,
//! estimates and replans, cells and token hashes, and the idempotency
//! records of batches, as domain records (never the API's JSON).
//!
//! Storage is a port ([`Storage`], in [`port`]) with two adapters:
//!
//! - `sqlite` (the default, embedded, nothing to install): one process
//!   serves one file, through the single writer with group commit (see
//!   `sqlite::writer`); a second process on the same file refuses to
//!   start ([`OpenError::InUse`]).
//! - `postgres`: a connection pool on one PostgreSQL database, which any
//!   number of recal instances may share; everything that must hold across
//!   them lives in the database under unique constraints and transactions
//!   (see `postgres`).
//!
//! [`Db`] is the handle the rest of the program holds: cheap to clone, the
//! same methods whichever adapter runs. [`Db::connect`] opens the one a
//! [`Location`] names and runs its migrations (`migrations/sqlite`,
//! `migrations/postgres`).
//!
//! A session's measurement counts (batches, samples per frame, pairs) are
//! counters kept with the session (`session_counters`, with the per-point
//! state behind the pairs in `session_points`), updated in the same
//! transaction as the batch; nothing reads the samples back to count them.
//! A batch's samples are one JSON text in its own row (`batches.samples`):
//! an upload inserts one row, not one per sample, and a session's samples
//! are its batches' in order.

use std::sync::Arc;
use std::time::Duration;

use crate::session::{Acceptance, Frame, Method, Sample, SessionSpec};

pub mod cells;
mod estimates;
mod ingest;
mod location;
pub mod port;
mod postgres;
pub mod records;
mod rows;
mod sqlite;

pub use estimates::{EstimateRecord, ReplanRecord, ReplanSummaryRecord, StoredEstimate};
pub use ingest::{NewBatch, Pairing, Respond};
pub use location::{Location, DEFAULT as DEFAULT_LOCATION};
pub use port::Storage;
pub use records::{Stored, StoredCalibration, StoredCamera, StoredGrid, StoredRobot, StoredSetup};
/// The SQLite adapter's single writer (its lanes, [`Lane`], are also how
/// an upload says how urgent it is, whichever the engine).
pub use sqlite::writer;

/// Result of the storage layer.
pub type Result<T> = std::result::Result<T, sqlx::Error>;

/// Which line a write waits in on the SQLite adapter's single writer:
/// with the measurement batches, or ahead of them. PostgreSQL has no
/// single writer: there a short batch is stored alone at once, the others
/// in the instance's next group, and every other write is sent at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lane {
    /// With the measurement batches, in order; groups as large as what
    /// waits.
    Bulk,
    /// Ahead of the batches, as a short write: in the next group, which
    /// stays short. For the single rows a client waits on (an estimate, a
    /// replan) and a control loop's urgent batches.
    Short,
}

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

/// What `GET /v1/sessions/{id}` shows of a session, read in one snapshot.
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

/// A new id with a readable prefix, e.g. `ses_0193c1…`: a UUID v7 (RFC
/// 9562), whose first 48 bits are the time in milliseconds and the rest
/// random bits (and the uuid crate's counter within a millisecond). New
/// ids sort after older ones, so each table's index of ids grows at its
/// end: a measurement batch's id no longer dirties a page of its own
/// somewhere in the batches' index, and the WAL written per upload (64
/// clients) fell from 40–42 kB to 35–37 kB. Ids name records; nothing
/// secret is made of them (tokens are drawn from the OS's generator in
/// `api::auth`). Unique across instances: 74 random bits per millisecond.
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}_{}", uuid::Uuid::now_v7().simple())
}

/// Default of [`Options::timeout`].
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(2);

/// Default of [`Options::pool`].
pub const DEFAULT_POOL: u32 = 16;

/// How to open a database.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Options {
    /// Longest wait for a connection of the pool, a new connection
    /// included (`--database-timeout`): a database that cannot be reached
    /// is answered 503 within it.
    pub timeout: Duration,
    /// Most connections to PostgreSQL this instance opens
    /// (`--database-pool`); SQLite's are fixed (the writer's and
    /// [`sqlite::READERS`] readers).
    pub pool: u32,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            timeout: DEFAULT_TIMEOUT,
            pool: DEFAULT_POOL,
        }
    }
}

/// Why a database could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The SQLite file is served by another process.
    #[error("{0}")]
    InUse(String),
    #[error(transparent)]
    Database(#[from] sqlx::Error),
    #[error("migrating the database: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
}

impl From<OpenError> for sqlx::Error {
    fn from(e: OpenError) -> sqlx::Error {
        match e {
            OpenError::InUse(why) => sqlx::Error::Configuration(why.into()),
            OpenError::Database(e) => e,
            OpenError::Migrate(e) => sqlx::Error::Migrate(Box::new(e)),
        }
    }
}

/// The database: a handle over one adapter of the storage port.
#[derive(Debug, Clone)]
pub struct Db {
    store: Arc<dyn Storage>,
}

impl Db {
    /// Opens (creating if missing) the SQLite database at `path`, runs the
    /// migrations, starts the writer and opens the read pool.
    pub async fn open(path: &std::path::Path) -> Result<Db> {
        Ok(Db::connect(&Location::Sqlite(path.to_path_buf()), Options::default()).await?)
    }

    /// Opens the database at `location` and runs its migrations (on
    /// PostgreSQL under the migrator's advisory lock: of several instances
    /// starting at once, one migrates and the others wait).
    pub async fn connect(
        location: &Location,
        options: Options,
    ) -> std::result::Result<Db, OpenError> {
        let store: Arc<dyn Storage> = match location {
            Location::Sqlite(path) => Arc::new(sqlite::SqliteStore::open(path, options).await?),
            Location::Postgres(url) => Arc::new(postgres::PgStore::connect(url, options).await?),
        };
        Ok(Db { store })
    }

    /// A handle over an adapter (tests of the port).
    pub fn from_store(store: Arc<dyn Storage>) -> Db {
        Db { store }
    }

    /// `sqlite` or `postgres`.
    pub fn engine(&self) -> &'static str {
        self.store.engine()
    }

    /// Whether the database answers.
    pub async fn ping(&self) -> Result<()> {
        self.store.ping().await
    }

    /// Finishes the writes sent and closes the database.
    pub async fn close(&self) {
        self.store.close().await
    }

    // ------------------------------------------------------------ robots

    pub async fn insert_robot(&self, r: &RobotRecord) -> Result<()> {
        self.store.insert_robot(r).await
    }

    pub async fn get_robot(&self, id: &str) -> Result<Option<RobotRecord>> {
        self.store.get_robot(id).await
    }

    /// Stored robots by creation time: all of them (`cell` `None`), or
    /// those of one cell.
    pub async fn list_robots(&self, cell: Option<&str>) -> Result<Vec<RobotRecord>> {
        self.store.list_robots(cell).await
    }

    /// Owner of a stored robot.
    pub async fn robot_owner(&self, id: &str) -> Result<cells::Owner> {
        self.store.robot_owner(id).await
    }

    // ------------------------------------------------------------ sessions

    pub async fn insert_session(&self, s: &SessionRecord) -> Result<()> {
        self.store.insert_session(s).await
    }

    pub async fn get_session(&self, id: &str) -> Result<Option<SessionRecord>> {
        self.store.get_session(id).await
    }

    /// A session with its counters, latest estimate and replan summaries,
    /// read in one snapshot.
    pub async fn session_view(&self, id: &str) -> Result<Option<SessionView>> {
        self.store.session_view(id).await
    }

    /// Sessions, newest first, at most `limit`: of every cell (`cell`
    /// `None`) or of one.
    pub async fn list_sessions(
        &self,
        limit: i64,
        cell: Option<&str>,
    ) -> Result<Vec<SessionRecord>> {
        self.store.list_sessions(limit, cell).await
    }

    /// Owner of a session.
    pub async fn session_owner(&self, id: &str) -> Result<cells::Owner> {
        self.store.session_owner(id).await
    }

    // ------------------------------------------------------------ samples

    /// All samples of a session in the order they were stored: its
    /// batches in order, each batch's samples in theirs.
    pub async fn samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        self.store.samples(session_id).await
    }

    /// The latest sample of each point in each frame, in the order they
    /// were stored: what [`crate::session::SessionSpec::latest`] keeps of
    /// [`Db::samples`], read through the per-point state (only the batches
    /// that hold a point's latest sample, however many the session holds).
    pub async fn latest_samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        self.store.latest_samples(session_id).await
    }

    /// Batch, sample and pair counts of a session, from its counters (zeros
    /// for a session without measurements).
    pub async fn counts(&self, session_id: &str) -> Result<Counts> {
        self.store.counts(session_id).await
    }

    /// Stores a batch of samples (all of them or none), with its
    /// idempotency record. With `key`, a batch already stored under the
    /// same key is replayed (same `fingerprint`) or refused (another
    /// fingerprint), and nothing is written. `respond(batch_id, counts
    /// after the batch)` makes the JSON answer, stored with the batch (it
    /// may be called more than once; see [`Respond`]); the counts' `pairs`
    /// follow `pairing`. `lane` says whether it waits with the other
    /// batches or ahead of them.
    #[allow(clippy::too_many_arguments)]
    pub async fn store_batch(
        &self,
        lane: Lane,
        session_id: &str,
        key: Option<&str>,
        fingerprint: &str,
        frame: Frame,
        samples: &[Sample],
        pairing: Pairing,
        created_by: Option<String>,
        respond: impl Fn(&str, Counts) -> String + Send + Sync + 'static,
    ) -> Result<BatchOutcome> {
        let batch = NewBatch::new(
            lane,
            session_id,
            key,
            fingerprint,
            frame,
            samples,
            pairing,
            created_by,
            Box::new(respond),
        );
        self.store.store_batch(batch).await
    }

    // ------------------------------------------------------------ estimates

    /// Stores an estimate.
    pub async fn insert_estimate(&self, e: &EstimateRecord) -> Result<()> {
        self.store.insert_estimate(e).await
    }

    /// The session's latest estimate.
    pub async fn latest_estimate(&self, session_id: &str) -> Result<Option<EstimateRecord>> {
        self.store.latest_estimate(session_id).await
    }

    /// The session's estimates, newest first (by insertion order), at most
    /// `limit`.
    pub async fn list_estimates(
        &self,
        session_id: &str,
        limit: i64,
    ) -> Result<Vec<EstimateRecord>> {
        self.store.list_estimates(session_id, limit).await
    }

    /// One estimate of the session, `None` when `id` is not one of its
    /// estimates (another session's estimate is not found either).
    pub async fn get_estimate(&self, session_id: &str, id: &str) -> Result<Option<EstimateRecord>> {
        self.store.get_estimate(session_id, id).await
    }

    /// Stores a replan.
    pub async fn insert_replan(&self, r: &ReplanRecord) -> Result<()> {
        self.store.insert_replan(r).await
    }

    /// Replan summaries of a session, oldest first.
    pub async fn replans(&self, session_id: &str) -> Result<Vec<ReplanSummaryRecord>> {
        self.store.replans(session_id).await
    }

    /// One replan of the session with its samples.
    pub async fn get_replan(&self, session_id: &str, id: &str) -> Result<Option<ReplanRecord>> {
        self.store.get_replan(session_id, id).await
    }

    // ------------------------------------------------------------ cells

    pub async fn insert_cell(&self, c: &cells::CellRecord) -> Result<()> {
        self.store.insert_cell(c).await
    }

    pub async fn get_cell(&self, id: &str) -> Result<Option<cells::CellRecord>> {
        self.store.get_cell(id).await
    }

    /// Cells, oldest first.
    pub async fn list_cells(&self) -> Result<Vec<cells::CellRecord>> {
        self.store.list_cells().await
    }

    pub async fn insert_token(&self, t: &cells::TokenRecord) -> Result<()> {
        self.store.insert_token(t).await
    }

    /// A token by id (revoked or not); never a row older than a revocation
    /// answered before the call, on any instance.
    pub async fn token(&self, id: &str) -> Result<Option<cells::TokenRecord>> {
        self.store.token(id).await
    }

    /// Revokes a token of a cell; false when the cell has no such token.
    /// Revoking twice is not an error (the first time stays recorded).
    pub async fn revoke_token(&self, cell_id: &str, token_id: &str, now: i64) -> Result<bool> {
        self.store.revoke_token(cell_id, token_id, now).await
    }
}
