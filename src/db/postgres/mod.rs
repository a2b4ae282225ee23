//! The PostgreSQL adapter: a connection pool on one database that any
//! number of recal instances share.
//!
//! Nothing an answer depends on is kept in the process: every read goes to
//! the database, and every write is one transaction there, answered once
//! committed. What must hold across instances is the database's to hold:
//!
//! - an idempotency key is unique per session (constraint
//!   `batches_session_key`), and a batch is stored in one statement with
//!   the session's counters and points, guarded by the counters it was
//!   computed from; two instances storing into one session at once are
//!   ordered by the counters' row lock, and the one that computed from
//!   counters that changed meanwhile computes again (see [`ingest`]). An
//!   instance stores the batches waiting at it in groups, one statement
//!   and one commit for all of them, under the same guard per session
//!   ([`group`]); its queue holds batches not yet answered, never state
//!   read from the database between groups;
//! - token rows are read on every request (no cache may outlive a
//!   revocation made through another instance);
//! - ids are UUID v7 with 74 random bits, unique across instances without
//!   asking the database; order within a session comes from identity
//!   columns (`seq`).
//!
//! Migrations (`migrations/postgres`) run at start under sqlx's session
//! advisory lock (`pg_advisory_lock`, keyed by the database's name): of
//! several instances starting at once, one migrates and the others wait
//! for it, then find every migration applied. Each migration runs in its
//! own transaction, so an instance killed while migrating leaves nothing
//! half done (and its lock goes with its connection).
//!
//! # When the database cannot be reached
//!
//! The pool waits at most [`Options::timeout`] for a connection (a new one
//! included) and then answers [`sqlx::Error::PoolTimedOut`]; a connection
//! that breaks mid-query answers at once. Errors that mean "the database
//! is not there" (connection failures, a server shutting down or starting
//! up, too many connections, a read-only standby) are answered as
//! [`sqlx::Error::Io`] ([`classify`]), which the API answers 503
//! `database_unavailable`. sqlx tests every connection when it is given
//! back to the pool and closes a broken one; a connection idle for more
//! than a second is tested before it is handed out, so after an outage
//! the pool reconnects by itself. An operation that has its connection
//! but gets no answer (a network partition) is cut after
//! [`STATEMENT_TIME`] more.

use std::str::FromStr;
use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions};
use sqlx::Connection;

use super::rows::{self, Columns};
use super::{
    acceptance_json, Counts, OpenError, Options, Result, SessionRecord, SessionView, Stored,
};
use crate::session::Sample;

mod cells;
mod estimates;
mod group;
mod ingest;

/// How long an operation may take once it has its connection before it is
/// answered as unavailable (a database that stopped answering on an open
/// connection).
pub const STATEMENT_TIME: Duration = Duration::from_secs(30);

/// A connection idle longer than this is tested before it is handed out.
const TEST_IDLE: Duration = Duration::from_secs(1);

/// A PostgreSQL database through a pool.
#[derive(Debug)]
pub struct PgStore {
    pool: PgPool,
    /// Longest an operation may take, its wait for a connection included.
    deadline: Duration,
    /// This instance's queue of measurement batches for group commit.
    groups: group::Groups,
}

super::port::storage_by_inherent_methods!(PgStore, "postgres");

/// Whether a PostgreSQL error means the database cannot serve now, rather
/// than something wrong with the request (SQLSTATE classes 08 connection
/// exception, 53 insufficient resources, 57P operator intervention
/// (shutdown, starting up), 58 system error; 25006 a read-only
/// transaction (a standby); 40001/40P01, which a retry may pass).
fn unavailable_code(code: &str) -> bool {
    code.starts_with("08")
        || code.starts_with("53")
        || code.starts_with("57P")
        || code.starts_with("58")
        || matches!(code, "25006" | "40001" | "40P01")
}

/// An error of the driver as the storage layer answers it: "cannot be
/// reached now" as [`sqlx::Error::Io`] (or the pool's own
/// `PoolTimedOut`/`PoolClosed`), anything else as it is.
pub(crate) fn classify(e: sqlx::Error) -> sqlx::Error {
    match e {
        sqlx::Error::Database(db) => {
            let code = db.code().map(|c| c.to_string()).unwrap_or_default();
            if unavailable_code(&code) {
                sqlx::Error::Io(std::io::Error::other(format!(
                    "postgres: {} (SQLSTATE {code})",
                    db.message()
                )))
            } else {
                sqlx::Error::Database(db)
            }
        }
        sqlx::Error::Tls(e) => sqlx::Error::Io(std::io::Error::other(format!("postgres TLS: {e}"))),
        sqlx::Error::WorkerCrashed => sqlx::Error::Io(std::io::Error::other(
            "postgres: the connection's worker stopped",
        )),
        other => other,
    }
}

/// The SQLSTATE of a database error.
fn sqlstate(e: &sqlx::Error) -> Option<String> {
    match e {
        sqlx::Error::Database(db) => db.code().map(|c| c.to_string()),
        _ => None,
    }
}

/// The session, its counters, its latest estimate's answer and its
/// replans (one JSON array of `[id, session_id, estimate_id, created_at,
/// dt, samples, max_position_error, max_orientation_error]`, oldest first),
/// in one statement: one snapshot.
const SESSION_VIEW: &str = "SELECT s.id, s.method, s.label, s.robot_id, s.robot, s.grid, s.camera,
            s.created_at, s.cell_id, s.created_by, s.acceptance, s.setup,
            c.batches, c.original, c.current, c.pairs,
            (SELECT e.answer FROM estimates e WHERE e.session_id = s.id
             ORDER BY e.seq DESC LIMIT 1),
            (SELECT json_agg(json_build_array(r.id, r.session_id, r.estimate_id, r.created_at,
                                              r.dt, r.samples, r.max_position_error,
                                              r.max_orientation_error) ORDER BY r.seq)::text
             FROM replans r WHERE r.session_id = s.id)
     FROM sessions s LEFT JOIN session_counters c ON c.session_id = s.id
     WHERE s.id = $1";

/// A replan summary as [`SESSION_VIEW`] aggregates it.
type ReplanSummaryJson = (String, String, String, i64, f64, i64, f64, f64);

/// The batches holding a session's latest sample of some point and frame,
/// in order: for each frame and point, the session's last batch of that
/// frame naming the point (a batch's samples are all of its frame), found
/// from the `points` of the session's batches (migration 0003).
const LATEST_BATCHES: &str = "SELECT samples FROM batches
     WHERE session_id = $1 AND seq IN (
         SELECT max(b.seq) FROM batches b CROSS JOIN LATERAL unnest(b.points) AS p(point)
         WHERE b.session_id = $1
         GROUP BY b.frame, p.point)
     ORDER BY seq";

impl PgStore {
    /// Opens the pool on the database at `url` (which must exist) and runs
    /// the migrations under the migrator's advisory lock.
    pub async fn connect(url: &str, options: Options) -> std::result::Result<PgStore, OpenError> {
        let connect = PgConnectOptions::from_str(url)?.application_name("recal");
        let pool = PgPoolOptions::new()
            .max_connections(options.pool.max(2))
            .min_connections(0)
            .acquire_timeout(options.timeout)
            // Tested on release by sqlx; before use only after an idle
            // spell (a round trip saved on every query under load).
            .test_before_acquire(false)
            .before_acquire(|conn, meta| {
                Box::pin(async move {
                    if meta.idle_for >= TEST_IDLE {
                        conn.ping().await?;
                    }
                    Ok(true)
                })
            })
            .connect_with(connect)
            .await
            .map_err(classify)?;
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        Ok(PgStore {
            groups: group::Groups::start(pool.clone()),
            pool,
            deadline: options.timeout + STATEMENT_TIME,
        })
    }

    /// Runs `op` within the deadline, its errors classified.
    async fn bounded<T>(&self, op: impl std::future::Future<Output = Result<T>>) -> Result<T> {
        match tokio::time::timeout(self.deadline, op).await {
            Ok(r) => r.map_err(classify),
            Err(_) => Err(sqlx::Error::Io(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!(
                    "postgres: no answer within {} s",
                    self.deadline.as_secs_f64()
                ),
            ))),
        }
    }

    /// Whether the database answers, within the pool's timeout.
    pub async fn ping(&self) -> Result<()> {
        let deadline = self.deadline - STATEMENT_TIME;
        match tokio::time::timeout(deadline, sqlx::query("SELECT 1").execute(&self.pool)).await {
            Ok(r) => r.map(|_| ()).map_err(classify),
            Err(_) => Err(sqlx::Error::PoolTimedOut),
        }
    }

    pub async fn close(&self) {
        self.groups.close().await;
        self.pool.close().await;
    }

    // ------------------------------------------------------------ robots

    pub async fn insert_robot(&self, r: &super::RobotRecord) -> Result<()> {
        self.bounded(async {
            sqlx::query(
                "INSERT INTO robots (id, name, model, created_at, cell_id, created_by)
                 VALUES ($1, $2, $3, $4, $5, $6)",
            )
            .bind(&r.id)
            .bind(&r.name)
            .bind(r.model.json())
            .bind(r.created_at)
            .bind(&r.cell_id)
            .bind(&r.created_by)
            .execute(&self.pool)
            .await
            .map(|_| ())
        })
        .await
    }

    pub async fn get_robot(&self, id: &str) -> Result<Option<super::RobotRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {} FROM robots WHERE id = $1",
                rows::ROBOT_COLUMNS
            ))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(rows::robot_row).transpose()
        })
        .await
    }

    pub async fn list_robots(&self, cell: Option<&str>) -> Result<Vec<super::RobotRecord>> {
        self.bounded(async {
            let q = match cell {
                None => format!(
                    "SELECT {} FROM robots ORDER BY created_at, id",
                    rows::ROBOT_COLUMNS
                ),
                Some(_) => format!(
                    "SELECT {} FROM robots WHERE cell_id = $1 ORDER BY created_at, id",
                    rows::ROBOT_COLUMNS
                ),
            };
            let mut q = sqlx::query(&q);
            if let Some(c) = cell {
                q = q.bind(c);
            }
            let rows = q.fetch_all(&self.pool).await?;
            rows.iter().map(rows::robot_row).collect()
        })
        .await
    }

    // ------------------------------------------------------------ sessions

    pub async fn insert_session(&self, s: &SessionRecord) -> Result<()> {
        let acceptance = s.acceptance.as_ref().map(acceptance_json);
        self.bounded(async {
            // The session and its counters in one statement.
            sqlx::query(
                "WITH s AS (
                     INSERT INTO sessions (id, method, label, robot_id, robot, grid, camera,
                                           created_at, cell_id, created_by, acceptance, setup)
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)
                     RETURNING id)
                 INSERT INTO session_counters (session_id) SELECT id FROM s",
            )
            .bind(&s.id)
            .bind(&s.method)
            .bind(&s.label)
            .bind(&s.robot_id)
            .bind(s.robot.json())
            .bind(s.grid.as_ref().map(Stored::json))
            .bind(s.camera.as_ref().map(Stored::json))
            .bind(s.created_at)
            .bind(&s.cell_id)
            .bind(&s.created_by)
            .bind(acceptance)
            .bind(s.setup.as_ref().map(Stored::json))
            .execute(&self.pool)
            .await
            .map(|_| ())
        })
        .await
    }

    pub async fn get_session(&self, id: &str) -> Result<Option<SessionRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {} FROM sessions WHERE id = $1",
                rows::SESSION_COLUMNS
            ))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(rows::session_row).transpose()
        })
        .await
    }

    pub async fn session_view(&self, id: &str) -> Result<Option<SessionView>> {
        self.bounded(async {
            let Some(r) = sqlx::query(SESSION_VIEW)
                .bind(id)
                .fetch_optional(&self.pool)
                .await?
            else {
                return Ok(None);
            };
            let replans: Vec<ReplanSummaryJson> =
                rows::json("replans", r.opt_text(17)?)?.unwrap_or_default();
            Ok(Some(SessionView {
                counts: Counts {
                    batches: r.opt_int(12)?.unwrap_or(0),
                    original: r.opt_int(13)?.unwrap_or(0),
                    current: r.opt_int(14)?.unwrap_or(0),
                    pairs: r.opt_int(15)?.unwrap_or(0),
                },
                latest_estimate: r.opt_text(16)?,
                replans: replans
                    .into_iter()
                    .map(
                        |(id, session_id, estimate_id, created_at, dt, samples, pe, oe)| {
                            super::ReplanSummaryRecord {
                                id,
                                session_id,
                                estimate_id,
                                created_at,
                                dt,
                                samples: samples as usize,
                                max_position_error: pe,
                                max_orientation_error: oe,
                            }
                        },
                    )
                    .collect(),
                record: rows::session_row(&r)?,
            }))
        })
        .await
    }

    pub async fn list_sessions(
        &self,
        limit: i64,
        cell: Option<&str>,
    ) -> Result<Vec<SessionRecord>> {
        self.bounded(async {
            // One statement per case, so each has its index.
            let q = match cell {
                None => format!(
                    "SELECT {} FROM sessions ORDER BY created_at DESC, seq DESC LIMIT $1",
                    rows::SESSION_COLUMNS
                ),
                Some(_) => format!(
                    "SELECT {} FROM sessions WHERE cell_id = $2
                     ORDER BY created_at DESC, seq DESC LIMIT $1",
                    rows::SESSION_COLUMNS
                ),
            };
            let mut q = sqlx::query(&q).bind(limit);
            if let Some(c) = cell {
                q = q.bind(c);
            }
            let rows = q.fetch_all(&self.pool).await?;
            rows.iter().map(rows::session_row).collect()
        })
        .await
    }

    // ------------------------------------------------------------ samples

    pub async fn samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        self.bounded(async {
            let rows: Vec<(String,)> =
                sqlx::query_as("SELECT samples FROM batches WHERE session_id = $1 ORDER BY seq")
                    .bind(session_id)
                    .fetch_all(&self.pool)
                    .await?;
            super::ingest::batch_samples(rows.into_iter().map(|(t,)| t))
        })
        .await
    }

    pub async fn latest_samples(&self, session_id: &str) -> Result<Vec<Sample>> {
        self.bounded(async {
            let rows: Vec<(String,)> = sqlx::query_as(LATEST_BATCHES)
                .bind(session_id)
                .fetch_all(&self.pool)
                .await?;
            Ok(super::ingest::latest_of(super::ingest::batch_samples(
                rows.into_iter().map(|(t,)| t),
            )?))
        })
        .await
    }

    pub async fn counts(&self, session_id: &str) -> Result<Counts> {
        self.bounded(async {
            let row = sqlx::query(
                "SELECT batches, original, current, pairs FROM session_counters WHERE session_id = $1",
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
        })
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outages_are_told_from_bad_requests() {
        for code in [
            "08006", "08001", "57P01", "57P03", "53300", "58030", "25006", "40001",
        ] {
            assert!(unavailable_code(code), "{code}");
        }
        for code in ["23505", "23503", "42P01", "22P02", ""] {
            assert!(!unavailable_code(code), "{code}");
        }
    }
}
