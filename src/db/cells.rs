//! Cells and their tokens (API.md "Cells and tokens"): the records, and
//! the owner lookups the auth layer needs.
//!
//! A token is stored only as the hex SHA-256 of its secret; the secret is
//! never written. Revocation sets `revoked_at`, and a revoked token is
//! refused from the next request on, on every instance: [`super::Db::token`]
//! reads the row on every call on a database other processes may write
//! (PostgreSQL), and on SQLite, which one process serves, from a cache the
//! revocation itself clears (see `sqlite::tokens`).

/// A stored cell.
#[derive(Debug, Clone)]
pub struct CellRecord {
    pub id: String,
    pub name: String,
    pub created_at: i64,
    pub created_by: Option<String>,
}

/// A stored token (its hash, never its secret).
#[derive(Debug, Clone)]
pub struct TokenRecord {
    pub id: String,
    pub cell_id: String,
    /// `read` or `write`.
    pub scope: String,
    pub label: Option<String>,
    /// Hex SHA-256 of the secret.
    pub hash: String,
    pub created_at: i64,
    pub created_by: Option<String>,
    pub revoked_at: Option<i64>,
}

/// Whether a row exists and, if so, the cell owning it (`None`: the admin's
/// or made in open mode).
pub type Owner = Option<Option<String>>;
