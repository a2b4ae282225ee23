//! The storage port: what the rest of the program may ask of a database.
//!
//! [`Storage`] is implemented by the two adapters, `sqlite::SqliteStore`
//! (embedded; the single writer with group commit) and
//! `postgres::PgStore` (a connection pool; any number of recal instances
//! on one database). [`super::Db`] is a thin, cheap to clone handle over
//! one of them, and the only type the rest of the program holds; nothing
//! outside `db` knows which adapter runs.
//!
//! # What every adapter guarantees
//!
//! - A write is answered only once it is durable (SQLite: its WAL frames
//!   synced; PostgreSQL: committed with `synchronous_commit` as the
//!   server has it, `on` by default), and it is seen by every later read,
//!   of any instance.
//! - A batch ([`Storage::store_batch`]) is stored all or nothing, in one
//!   transaction with the session's counters and per-point state; its
//!   idempotency key is unique per session in the database (a unique
//!   constraint), so the same key and body stored twice at once, through
//!   one instance or two, stores one batch and answers both with the first
//!   answer, and the same key with another body is
//!   [`super::BatchOutcome::Conflict`].
//! - A session's batches are numbered in the order they were stored (its
//!   samples are read back in that order).
//! - [`Storage::token`] never answers a row older than a revocation
//!   answered before the call (see [`super::cells`]).
//! - A database that cannot be reached is answered within the configured
//!   timeout with [`sqlx::Error::PoolTimedOut`] or [`sqlx::Error::Io`],
//!   which the API answers 503 `database_unavailable`; never a hang.
//!
//! Methods return boxed futures so that the port is one object
//! (`Arc<dyn Storage>`); [`super::Db`] wraps each in an `async fn` of the
//! same name.

use futures_util::future::BoxFuture;

use super::cells::{CellRecord, Owner, TokenRecord};
use super::ingest::NewBatch;
use super::{
    BatchOutcome, Counts, EstimateRecord, ReplanRecord, ReplanSummaryRecord, Result, RobotRecord,
    SessionRecord, SessionView,
};
use crate::session::Sample;

/// A storage engine's adapter (see the module docs for what it must
/// guarantee).
pub trait Storage: Send + Sync + std::fmt::Debug {
    /// `sqlite` or `postgres`, as `GET /health` names it.
    fn engine(&self) -> &'static str;

    /// Whether the database answers, within the configured timeout.
    fn ping(&self) -> BoxFuture<'_, Result<()>>;

    /// Finishes the writes sent and closes every connection (and, on
    /// SQLite, releases the database file for another process).
    fn close(&self) -> BoxFuture<'_, ()>;

    // ------------------------------------------------------------ robots

    fn insert_robot<'a>(&'a self, r: &'a RobotRecord) -> BoxFuture<'a, Result<()>>;
    fn get_robot<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Option<RobotRecord>>>;
    /// Stored robots by creation time: all (`cell` `None`) or one cell's.
    fn list_robots<'a>(&'a self, cell: Option<&'a str>) -> BoxFuture<'a, Result<Vec<RobotRecord>>>;
    fn robot_owner<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Owner>>;

    // ------------------------------------------------------------ sessions

    /// Stores a session with its (zero) counters.
    fn insert_session<'a>(&'a self, s: &'a SessionRecord) -> BoxFuture<'a, Result<()>>;
    fn get_session<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Option<SessionRecord>>>;
    /// A session with its counters, latest estimate and replan summaries,
    /// all of one snapshot.
    fn session_view<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Option<SessionView>>>;
    /// Sessions, newest first, at most `limit`: all (`cell` `None`) or one
    /// cell's.
    fn list_sessions<'a>(
        &'a self,
        limit: i64,
        cell: Option<&'a str>,
    ) -> BoxFuture<'a, Result<Vec<SessionRecord>>>;
    fn session_owner<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Owner>>;

    // ------------------------------------------------------------ samples

    /// Every sample of a session in the order stored.
    fn samples<'a>(&'a self, session_id: &'a str) -> BoxFuture<'a, Result<Vec<Sample>>>;
    /// The latest sample of each point and frame, in the order stored.
    fn latest_samples<'a>(&'a self, session_id: &'a str) -> BoxFuture<'a, Result<Vec<Sample>>>;
    fn counts<'a>(&'a self, session_id: &'a str) -> BoxFuture<'a, Result<Counts>>;
    /// Stores a batch (see the module docs).
    fn store_batch(&self, batch: NewBatch) -> BoxFuture<'_, Result<BatchOutcome>>;

    // ------------------------------------------------------------ estimates

    fn insert_estimate<'a>(&'a self, e: &'a EstimateRecord) -> BoxFuture<'a, Result<()>>;
    fn latest_estimate<'a>(
        &'a self,
        session_id: &'a str,
    ) -> BoxFuture<'a, Result<Option<EstimateRecord>>>;
    /// Newest first, at most `limit`.
    fn list_estimates<'a>(
        &'a self,
        session_id: &'a str,
        limit: i64,
    ) -> BoxFuture<'a, Result<Vec<EstimateRecord>>>;
    fn get_estimate<'a>(
        &'a self,
        session_id: &'a str,
        id: &'a str,
    ) -> BoxFuture<'a, Result<Option<EstimateRecord>>>;
    fn insert_replan<'a>(&'a self, r: &'a ReplanRecord) -> BoxFuture<'a, Result<()>>;
    /// Oldest first.
    fn replans<'a>(
        &'a self,
        session_id: &'a str,
    ) -> BoxFuture<'a, Result<Vec<ReplanSummaryRecord>>>;
    fn get_replan<'a>(
        &'a self,
        session_id: &'a str,
        id: &'a str,
    ) -> BoxFuture<'a, Result<Option<ReplanRecord>>>;

    // ------------------------------------------------------------ cells

    fn insert_cell<'a>(&'a self, c: &'a CellRecord) -> BoxFuture<'a, Result<()>>;
    fn get_cell<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Option<CellRecord>>>;
    /// Oldest first.
    fn list_cells(&self) -> BoxFuture<'_, Result<Vec<CellRecord>>>;
    fn insert_token<'a>(&'a self, t: &'a TokenRecord) -> BoxFuture<'a, Result<()>>;
    /// A token by id (revoked or not), never older than a revocation
    /// answered before the call.
    fn token<'a>(&'a self, id: &'a str) -> BoxFuture<'a, Result<Option<TokenRecord>>>;
    /// Revokes a token of a cell; false when the cell has no such token.
    /// Revoking twice is not an error (the first time stays recorded).
    fn revoke_token<'a>(
        &'a self,
        cell_id: &'a str,
        token_id: &'a str,
        now: i64,
    ) -> BoxFuture<'a, Result<bool>>;
}

/// Implements [`Storage`] for an adapter by its inherent `async fn`s of
/// the same names and arguments (each adapter writes its methods as plain
/// `async fn`s; this boxes them).
macro_rules! storage_by_inherent_methods {
    ($ty:ty, $engine:literal) => {
        impl $crate::db::port::Storage for $ty {
            fn engine(&self) -> &'static str {
                $engine
            }
            fn ping(&self) -> futures_util::future::BoxFuture<'_, $crate::db::Result<()>> {
                Box::pin(<$ty>::ping(self))
            }
            fn close(&self) -> futures_util::future::BoxFuture<'_, ()> {
                Box::pin(<$ty>::close(self))
            }
            fn insert_robot<'a>(
                &'a self,
                r: &'a $crate::db::RobotRecord,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<()>> {
                Box::pin(<$ty>::insert_robot(self, r))
            }
            fn get_robot<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Option<$crate::db::RobotRecord>>>
            {
                Box::pin(<$ty>::get_robot(self, id))
            }
            fn list_robots<'a>(
                &'a self,
                cell: Option<&'a str>,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Vec<$crate::db::RobotRecord>>> {
                Box::pin(<$ty>::list_robots(self, cell))
            }
            fn robot_owner<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<$crate::db::cells::Owner>> {
                Box::pin(<$ty>::robot_owner(self, id))
            }
            fn insert_session<'a>(
                &'a self,
                s: &'a $crate::db::SessionRecord,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<()>> {
                Box::pin(<$ty>::insert_session(self, s))
            }
            fn get_session<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Option<$crate::db::SessionRecord>>>
            {
                Box::pin(<$ty>::get_session(self, id))
            }
            fn session_view<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Option<$crate::db::SessionView>>>
            {
                Box::pin(<$ty>::session_view(self, id))
            }
            fn list_sessions<'a>(
                &'a self,
                limit: i64,
                cell: Option<&'a str>,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Vec<$crate::db::SessionRecord>>>
            {
                Box::pin(<$ty>::list_sessions(self, limit, cell))
            }
            fn session_owner<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<$crate::db::cells::Owner>> {
                Box::pin(<$ty>::session_owner(self, id))
            }
            fn samples<'a>(
                &'a self,
                session_id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Vec<$crate::session::Sample>>>
            {
                Box::pin(<$ty>::samples(self, session_id))
            }
            fn latest_samples<'a>(
                &'a self,
                session_id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Vec<$crate::session::Sample>>>
            {
                Box::pin(<$ty>::latest_samples(self, session_id))
            }
            fn counts<'a>(
                &'a self,
                session_id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<$crate::db::Counts>> {
                Box::pin(<$ty>::counts(self, session_id))
            }
            fn store_batch(
                &self,
                batch: $crate::db::NewBatch,
            ) -> futures_util::future::BoxFuture<'_, $crate::db::Result<$crate::db::BatchOutcome>> {
                Box::pin(<$ty>::store_batch(self, batch))
            }
            fn insert_estimate<'a>(
                &'a self,
                e: &'a $crate::db::EstimateRecord,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<()>> {
                Box::pin(<$ty>::insert_estimate(self, e))
            }
            fn latest_estimate<'a>(
                &'a self,
                session_id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Option<$crate::db::EstimateRecord>>>
            {
                Box::pin(<$ty>::latest_estimate(self, session_id))
            }
            fn list_estimates<'a>(
                &'a self,
                session_id: &'a str,
                limit: i64,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Vec<$crate::db::EstimateRecord>>>
            {
                Box::pin(<$ty>::list_estimates(self, session_id, limit))
            }
            fn get_estimate<'a>(
                &'a self,
                session_id: &'a str,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Option<$crate::db::EstimateRecord>>>
            {
                Box::pin(<$ty>::get_estimate(self, session_id, id))
            }
            fn insert_replan<'a>(
                &'a self,
                r: &'a $crate::db::ReplanRecord,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<()>> {
                Box::pin(<$ty>::insert_replan(self, r))
            }
            fn replans<'a>(
                &'a self,
                session_id: &'a str,
            ) -> futures_util::future::BoxFuture<
                'a,
                $crate::db::Result<Vec<$crate::db::ReplanSummaryRecord>>,
            > {
                Box::pin(<$ty>::replans(self, session_id))
            }
            fn get_replan<'a>(
                &'a self,
                session_id: &'a str,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<Option<$crate::db::ReplanRecord>>>
            {
                Box::pin(<$ty>::get_replan(self, session_id, id))
            }
            fn insert_cell<'a>(
                &'a self,
                c: &'a $crate::db::cells::CellRecord,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<()>> {
                Box::pin(<$ty>::insert_cell(self, c))
            }
            fn get_cell<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<
                'a,
                $crate::db::Result<Option<$crate::db::cells::CellRecord>>,
            > {
                Box::pin(<$ty>::get_cell(self, id))
            }
            fn list_cells(
                &self,
            ) -> futures_util::future::BoxFuture<'_, $crate::db::Result<Vec<$crate::db::cells::CellRecord>>>
            {
                Box::pin(<$ty>::list_cells(self))
            }
            fn insert_token<'a>(
                &'a self,
                t: &'a $crate::db::cells::TokenRecord,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<()>> {
                Box::pin(<$ty>::insert_token(self, t))
            }
            fn token<'a>(
                &'a self,
                id: &'a str,
            ) -> futures_util::future::BoxFuture<
                'a,
                $crate::db::Result<Option<$crate::db::cells::TokenRecord>>,
            > {
                Box::pin(<$ty>::token(self, id))
            }
            fn revoke_token<'a>(
                &'a self,
                cell_id: &'a str,
                token_id: &'a str,
                now: i64,
            ) -> futures_util::future::BoxFuture<'a, $crate::db::Result<bool>> {
                Box::pin(<$ty>::revoke_token(self, cell_id, token_id, now))
            }
        }
    };
}
pub(crate) use storage_by_inherent_methods;
