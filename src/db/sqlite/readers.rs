//! Short reads on the caller's thread.
//!
//! A query through the sqlx pool is sent to the thread sqlx keeps for
//! that connection, and its rows come back through a channel: two thread
//! wake-ups per query, on top of the query itself. For the few indexed
//! reads of `GET /v1/sessions/{id}` (two queries, a few pages each) that
//! hand-over was most of the cost: in a profile of the server under 64
//! clients reading one session, a third of the server's samples were on
//! sqlx's threads and about a tenth in the kernel's `try_to_wake_up`,
//! against 1.6 % in SQLite's `sqlite3VdbeExec` (`perf record -g` on the
//! load bench's `GET` phase, 22 Dec).
//!
//! [`InlineReaders`] runs such reads with `rusqlite` on the thread that
//! asks, on read-only connections of its own (opened on first use and
//! kept idle, at most [`IDLE`]). A read here must be short: a few indexed
//! lookups, never a scan that grows with a session's samples. With WAL a
//! reader does not wait for the writer; the one wait SQLite may still ask
//! for (`SQLITE_BUSY` while the WAL index is being rebuilt or the WAL
//! starts over) is not waited for here: these connections have no busy
//! timeout, and [`InlineReaders::read`] answers `None` so the caller reads
//! through the pool instead, which waits off this thread.
//!
//! `db::rows::Columns` lets one function parse a record from a row of
//! either library.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use super::writer::sqlite_error;
use super::Result;

/// Idle connections kept for the next reads (more are opened while more
/// threads read at once, and closed after).
pub const IDLE: usize = 8;

/// Read-only `rusqlite` connections for reads on the caller's thread.
#[derive(Debug)]
pub struct InlineReaders {
    path: PathBuf,
    idle: Mutex<Vec<rusqlite::Connection>>,
    closed: AtomicBool,
}

impl InlineReaders {
    /// Readers of the database at `path` (opened when first used).
    pub fn new(path: &Path) -> InlineReaders {
        InlineReaders {
            path: path.to_owned(),
            idle: Mutex::new(Vec::new()),
            closed: AtomicBool::new(false),
        }
    }

    fn open(&self) -> rusqlite::Result<rusqlite::Connection> {
        use rusqlite::OpenFlags as F;
        let conn = rusqlite::Connection::open_with_flags(
            &self.path,
            F::SQLITE_OPEN_READ_ONLY | F::SQLITE_OPEN_NO_MUTEX,
        )?;
        // rusqlite's default is 5 s; a busy database is read through the
        // pool instead (module doc).
        conn.busy_timeout(std::time::Duration::ZERO)?;
        Ok(conn)
    }

    /// Runs `f` on an idle connection (or a new one). `None` when the read
    /// should go through the pool instead: the database was busy, no
    /// connection could be opened, or [`InlineReaders::close`] was called
    /// (the pool, closed too, then answers so). A connection that answered
    /// an error is closed rather than kept.
    pub fn read<T>(
        &self,
        f: impl FnOnce(&rusqlite::Connection) -> std::result::Result<T, ReadError>,
    ) -> Option<Result<T>> {
        if self.closed.load(Ordering::Acquire) {
            return None;
        }
        let idle = self.idle.lock().ok().and_then(|mut idle| idle.pop());
        let conn = match idle {
            Some(c) => c,
            None => match self.open() {
                Ok(c) => c,
                Err(e) => {
                    tracing::debug!(error = %e, "opening an inline reader; reading through the pool");
                    return None;
                }
            },
        };
        match f(&conn) {
            Ok(v) => {
                if let Ok(mut idle) = self.idle.lock() {
                    if idle.len() < IDLE && !self.closed.load(Ordering::Acquire) {
                        idle.push(conn);
                    }
                }
                Some(Ok(v))
            }
            Err(ReadError::Sqlite(e))
                if e.sqlite_error_code() == Some(rusqlite::ErrorCode::DatabaseBusy) =>
            {
                None
            }
            Err(ReadError::Sqlite(e)) => Some(Err(sqlite_error(e))),
            Err(ReadError::Decode(e)) => Some(Err(e)),
        }
    }

    /// Closes the idle connections; a read running now closes its own when
    /// it ends, and later reads go to the pool.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Release);
        if let Ok(mut idle) = self.idle.lock() {
            idle.clear();
        }
    }

    /// Idle connections now (tests).
    #[cfg(test)]
    pub fn idle(&self) -> usize {
        self.idle.lock().map(|i| i.len()).unwrap_or(0)
    }
}

/// Why an inline read failed: SQLite's answer (a busy database among
/// them), or a row that does not parse.
#[derive(Debug)]
pub enum ReadError {
    Sqlite(rusqlite::Error),
    Decode(sqlx::Error),
}

impl From<rusqlite::Error> for ReadError {
    fn from(e: rusqlite::Error) -> ReadError {
        ReadError::Sqlite(e)
    }
}

impl From<sqlx::Error> for ReadError {
    fn from(e: sqlx::Error) -> ReadError {
        ReadError::Decode(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::db::rows::Columns;

    fn readers() -> (tempfile::TempDir, InlineReaders) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.db");
        let c = rusqlite::Connection::open(&path).unwrap();
        c.execute_batch(
            "PRAGMA journal_mode = WAL; CREATE TABLE t (x INTEGER); INSERT INTO t VALUES (7);",
        )
        .unwrap();
        (dir, InlineReaders::new(&path))
    }

    fn busy() -> rusqlite::Error {
        rusqlite::Error::SqliteFailure(rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_BUSY), None)
    }

    #[test]
    fn a_read_keeps_its_connection_for_the_next() {
        let (_dir, r) = readers();
        let x = r.read(|c| Ok(c.query_row("SELECT x FROM t", [], |row| row.get::<_, i64>(0))?));
        assert_eq!(x.unwrap().unwrap(), 7);
        assert_eq!(r.idle(), 1);
        let again =
            r.read(|c| Ok(c.query_row("SELECT x + 1 FROM t", [], |row| row.get::<_, i64>(0))?));
        assert_eq!(again.unwrap().unwrap(), 8);
        assert_eq!(r.idle(), 1, "the same connection, not a second one");
    }

    #[test]
    fn a_busy_database_is_left_to_the_pool_and_an_error_is_answered() {
        let (_dir, r) = readers();
        assert!(r.read::<()>(|_| Err(busy().into())).is_none());
        let failed = r.read::<i64>(|c| Ok(c.query_row("SELECT y FROM t", [], |row| row.get(0))?));
        assert!(matches!(failed, Some(Err(_))));
        let bad = r.read::<()>(|_| Err(sqlx::Error::Decode("column x: bad".into()).into()));
        assert!(matches!(bad, Some(Err(sqlx::Error::Decode(_)))));
        assert_eq!(r.idle(), 0, "a connection that failed is not kept");
    }

    #[test]
    fn closed_readers_keep_no_connection_and_leave_reads_to_the_pool() {
        let (_dir, r) = readers();
        assert!(r.read(|_| Ok(())).is_some());
        assert_eq!(r.idle(), 1);
        r.close();
        assert_eq!(r.idle(), 0);
        assert!(r.read(|_| Ok(())).is_none());
        assert_eq!(r.idle(), 0);
    }

    #[test]
    fn the_connections_are_read_only() {
        let (_dir, r) = readers();
        let wrote = r.read(|c| Ok(c.execute("INSERT INTO t VALUES (8)", [])?));
        assert!(matches!(wrote, Some(Err(_))));
    }

    #[test]
    fn a_database_that_cannot_be_opened_is_left_to_the_pool() {
        let dir = tempfile::tempdir().unwrap();
        let r = InlineReaders::new(&dir.path().join("missing.db"));
        assert!(r.read(|_| Ok(())).is_none());
    }

    #[test]
    fn columns_of_a_null_are_missing_when_required() {
        let (_dir, r) = readers();
        let row = r.read(|c| {
            let mut st = c.prepare("SELECT NULL, 'a', 2, 2.5")?;
            let mut rows = st.query([])?;
            let row = rows.next()?.expect("a row");
            Ok((
                row.opt_text(0)?,
                row.text(0, "n").is_err(),
                row.text(1, "a")?,
                row.int(2, "i")?,
                row.real(3, "r")?,
                row.real(2, "i as real")?,
            ))
        });
        assert_eq!(
            row.unwrap().unwrap(),
            (None, true, "a".to_string(), 2, 2.5, 2.0)
        );
    }
}
