//! Cells and their tokens (API.md "Cells and tokens"), and the owner
//! lookups the auth layer needs.
//!
//! A token is stored only as the hex SHA-256 of its secret; the secret is
//! never written. Revocation sets `revoked_at`; the auth layer keeps the
//! rows of tokens in use and forgets one when it is revoked (see
//! `api::auth`), so a revoked token is refused from the next request on.

use sqlx::Row;

use super::{Db, Result};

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

impl Db {
    pub async fn insert_cell(&self, c: &CellRecord) -> Result<()> {
        let c = c.clone();
        self.writer()
            .write(move |conn| {
                super::writer::insert_row(
                    conn,
                    "INSERT INTO cells (id, name, created_at, created_by) VALUES (?, ?, ?, ?)",
                    (&c.id, &c.name, c.created_at, &c.created_by),
                )
            })
            .await
    }

    fn cell_row(r: sqlx::sqlite::SqliteRow) -> CellRecord {
        CellRecord {
            id: r.get(0),
            name: r.get(1),
            created_at: r.get(2),
            created_by: r.get(3),
        }
    }

    pub async fn get_cell(&self, id: &str) -> Result<Option<CellRecord>> {
        let row = sqlx::query("SELECT id, name, created_at, created_by FROM cells WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(Self::cell_row))
    }

    /// Cells, oldest first.
    pub async fn list_cells(&self) -> Result<Vec<CellRecord>> {
        let rows = sqlx::query(
            "SELECT id, name, created_at, created_by FROM cells ORDER BY created_at, rowid",
        )
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.into_iter().map(Self::cell_row).collect())
    }

    pub async fn insert_token(&self, t: &TokenRecord) -> Result<()> {
        let t = t.clone();
        self.writer()
            .write(move |conn| {
                super::writer::insert_row(
                    conn,
                    "INSERT INTO tokens (id, cell_id, scope, label, hash, created_at, created_by, revoked_at)
                     VALUES (?, ?, ?, ?, ?, ?, ?, NULL)",
                    (
                        &t.id,
                        &t.cell_id,
                        &t.scope,
                        &t.label,
                        &t.hash,
                        t.created_at,
                        &t.created_by,
                    ),
                )
            })
            .await
    }

    /// A token by id (revoked or not).
    pub async fn token(&self, id: &str) -> Result<Option<TokenRecord>> {
        let row = sqlx::query(
            "SELECT id, cell_id, scope, label, hash, created_at, created_by, revoked_at
             FROM tokens WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|r| TokenRecord {
            id: r.get(0),
            cell_id: r.get(1),
            scope: r.get(2),
            label: r.get(3),
            hash: r.get(4),
            created_at: r.get(5),
            created_by: r.get(6),
            revoked_at: r.get(7),
        }))
    }

    /// Revokes a token of a cell; false when the cell has no such token.
    /// Revoking twice is not an error (the first time stays recorded).
    pub async fn revoke_token(&self, cell_id: &str, token_id: &str, now: i64) -> Result<bool> {
        let (cell_id, token_id) = (cell_id.to_string(), token_id.to_string());
        self.writer()
            .write(move |conn| {
                conn.prepare_cached(
                    "UPDATE tokens SET revoked_at = COALESCE(revoked_at, ?) WHERE id = ? AND cell_id = ?",
                )
                .and_then(|mut st| st.execute((now, &token_id, &cell_id)))
                .map(|n| n > 0)
                .map_err(super::writer::sqlite_error)
            })
            .await
    }

    /// Owner of a session.
    pub async fn session_owner(&self, id: &str) -> Result<Owner> {
        let row = sqlx::query("SELECT cell_id FROM sessions WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| r.get(0)))
    }

    /// Owner of a stored robot.
    pub async fn robot_owner(&self, id: &str) -> Result<Owner> {
        let row = sqlx::query("SELECT cell_id FROM robots WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| r.get(0)))
    }
}
