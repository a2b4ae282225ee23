//! Reading records out of rows, whichever engine and library read them.
//!
//! [`Columns`] is one row's columns by index: implemented for sqlx's
//! SQLite and PostgreSQL rows and for `rusqlite`'s (the SQLite adapter's
//! writer and inline readers), so each record is parsed by one function
//! here ([`session_row`], [`robot_row`], ...) for both adapters, from the
//! same column order in their queries.
//!
//! The two schemas keep the same values in the same units: text, 64-bit
//! integers (times in Unix milliseconds), doubles (mm, rad, px, s) and
//! flags (SQLite's 0/1 integers, PostgreSQL's booleans; [`Columns::opt_bool`]
//! reads either). JSON columns are text on both engines, so what was
//! written is read back byte for byte.

use super::cells::{CellRecord, TokenRecord};
use super::{AcceptanceRow, Result, RobotRecord, SessionRecord, Stored};
use crate::session::Acceptance;

/// The columns of one row, whichever library read it.
pub trait Columns {
    fn opt_text(&self, i: usize) -> Result<Option<String>>;
    fn opt_int(&self, i: usize) -> Result<Option<i64>>;
    fn opt_real(&self, i: usize) -> Result<Option<f64>>;

    /// A flag: SQLite's 0/1 integer (the default), PostgreSQL's boolean.
    fn opt_bool(&self, i: usize) -> Result<Option<bool>> {
        Ok(self.opt_int(i)?.map(|v| v != 0))
    }

    /// A column that is never NULL.
    fn text(&self, i: usize, col: &str) -> Result<String> {
        required(col, self.opt_text(i)?)
    }

    /// A column that is never NULL.
    fn int(&self, i: usize, col: &str) -> Result<i64> {
        required(col, self.opt_int(i)?)
    }

    /// A column that is never NULL.
    fn real(&self, i: usize, col: &str) -> Result<f64> {
        required(col, self.opt_real(i)?)
    }

    /// A flag that is never NULL.
    fn flag(&self, i: usize, col: &str) -> Result<bool> {
        required(col, self.opt_bool(i)?)
    }
}

/// A stored column that does not hold what its record needs.
pub(crate) fn bad(col: &str, e: impl std::fmt::Display) -> sqlx::Error {
    sqlx::Error::Decode(format!("column {col}: {e}").into())
}

/// A column every record has (SQLite would read NULL as 0 or "").
pub(crate) fn required<T>(col: &str, v: Option<T>) -> Result<T> {
    v.ok_or_else(|| bad(col, "missing"))
}

/// A JSON column, parsed.
pub(crate) fn json<T: serde::de::DeserializeOwned>(
    col: &str,
    s: Option<String>,
) -> Result<Option<T>> {
    s.map(|s| serde_json::from_str(&s).map_err(|e| bad(col, e)))
        .transpose()
}

impl Columns for sqlx::sqlite::SqliteRow {
    fn opt_text(&self, i: usize) -> Result<Option<String>> {
        sqlx::Row::try_get(self, i)
    }
    fn opt_int(&self, i: usize) -> Result<Option<i64>> {
        sqlx::Row::try_get(self, i)
    }
    fn opt_real(&self, i: usize) -> Result<Option<f64>> {
        sqlx::Row::try_get(self, i)
    }
}

impl Columns for sqlx::postgres::PgRow {
    fn opt_text(&self, i: usize) -> Result<Option<String>> {
        sqlx::Row::try_get(self, i)
    }
    fn opt_int(&self, i: usize) -> Result<Option<i64>> {
        sqlx::Row::try_get(self, i)
    }
    fn opt_real(&self, i: usize) -> Result<Option<f64>> {
        sqlx::Row::try_get(self, i)
    }
    fn opt_bool(&self, i: usize) -> Result<Option<bool>> {
        sqlx::Row::try_get(self, i)
    }
}

impl Columns for rusqlite::Row<'_> {
    fn opt_text(&self, i: usize) -> Result<Option<String>> {
        self.get(i).map_err(super::sqlite::sqlite_error)
    }
    fn opt_int(&self, i: usize) -> Result<Option<i64>> {
        self.get(i).map_err(super::sqlite::sqlite_error)
    }
    fn opt_real(&self, i: usize) -> Result<Option<f64>> {
        self.get(i).map_err(super::sqlite::sqlite_error)
    }
}

/// The columns [`robot_row`] reads, in its order.
pub(crate) const ROBOT_COLUMNS: &str = "id, name, model, created_at, cell_id, created_by";

pub(crate) fn robot_row(r: &impl Columns) -> Result<RobotRecord> {
    Ok(RobotRecord {
        id: r.text(0, "id")?,
        name: r.text(1, "name")?,
        model: Stored::from_column(r.text(2, "model")?),
        created_at: r.int(3, "created_at")?,
        cell_id: r.opt_text(4)?,
        created_by: r.opt_text(5)?,
    })
}

/// The columns [`session_row`] reads, in its order.
pub(crate) const SESSION_COLUMNS: &str =
    "id, method, label, robot_id, robot, grid, camera, created_at, cell_id, created_by, acceptance,
     setup";

pub(crate) fn session_row(r: &impl Columns) -> Result<SessionRecord> {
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
        acceptance: json::<AcceptanceRow>("acceptance", r.opt_text(10)?)?.map(Acceptance::from),
        setup: r.opt_text(11)?.map(Stored::from_column),
    })
}

/// The columns [`cell_row`] reads, in its order.
pub(crate) const CELL_COLUMNS: &str = "id, name, created_at, created_by";

pub(crate) fn cell_row(r: &impl Columns) -> Result<CellRecord> {
    Ok(CellRecord {
        id: r.text(0, "id")?,
        name: r.text(1, "name")?,
        created_at: r.int(2, "created_at")?,
        created_by: r.opt_text(3)?,
    })
}

/// The columns [`token_row`] reads, in its order.
pub(crate) const TOKEN_COLUMNS: &str =
    "id, cell_id, scope, label, hash, created_at, created_by, revoked_at";

pub(crate) fn token_row(r: &impl Columns) -> Result<TokenRecord> {
    Ok(TokenRecord {
        id: r.text(0, "id")?,
        cell_id: r.text(1, "cell_id")?,
        scope: r.text(2, "scope")?,
        label: r.opt_text(3)?,
        hash: r.text(4, "hash")?,
        created_at: r.int(5, "created_at")?,
        created_by: r.opt_text(6)?,
        revoked_at: r.opt_int(7)?,
    })
}
