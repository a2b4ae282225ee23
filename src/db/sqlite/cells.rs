//! Cells, tokens and owners on SQLite (the records: [`crate::db::cells`]).

use super::{writer, SqliteStore};
use crate::db::cells::{CellRecord, Owner, TokenRecord};
use crate::db::rows::{self, Columns};
use crate::db::Result;

impl SqliteStore {
    pub async fn insert_cell(&self, c: &CellRecord) -> Result<()> {
        let c = c.clone();
        self.writer()
            .write(move |conn| {
                writer::insert_row(
                    conn,
                    "INSERT INTO cells (id, name, created_at, created_by) VALUES (?, ?, ?, ?)",
                    (&c.id, &c.name, c.created_at, &c.created_by),
                )
            })
            .await
    }

    pub async fn get_cell(&self, id: &str) -> Result<Option<CellRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {} FROM cells WHERE id = ?",
            rows::CELL_COLUMNS
        ))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(rows::cell_row).transpose()
    }

    pub async fn list_cells(&self) -> Result<Vec<CellRecord>> {
        let rows = sqlx::query(&format!(
            "SELECT {} FROM cells ORDER BY created_at, rowid",
            rows::CELL_COLUMNS
        ))
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(rows::cell_row).collect()
    }

    pub async fn insert_token(&self, t: &TokenRecord) -> Result<()> {
        let t = t.clone();
        self.writer()
            .write(move |conn| {
                writer::insert_row(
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

    /// A token by id (revoked or not): from the cache of rows in use, else
    /// read (see `super::tokens`).
    pub async fn token(&self, id: &str) -> Result<Option<TokenRecord>> {
        let epoch = match self.tokens.get(id) {
            Ok(row) => return Ok(Some(row)),
            Err(epoch) => epoch,
        };
        let row = sqlx::query(&format!(
            "SELECT {} FROM tokens WHERE id = ?",
            rows::TOKEN_COLUMNS
        ))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        let rec = row.as_ref().map(rows::token_row).transpose()?;
        if let Some(rec) = &rec {
            self.tokens.keep(epoch, rec);
        }
        Ok(rec)
    }

    /// Revokes a token of a cell, and forgets its cached row whatever the
    /// answer (a write that failed may still have landed).
    pub async fn revoke_token(&self, cell_id: &str, token_id: &str, now: i64) -> Result<bool> {
        let (cell_id, id) = (cell_id.to_string(), token_id.to_string());
        let revoked = self
            .writer()
            .write(move |conn| {
                conn.prepare_cached(
                    "UPDATE tokens SET revoked_at = COALESCE(revoked_at, ?) WHERE id = ? AND cell_id = ?",
                )
                .and_then(|mut st| st.execute((now, &id, &cell_id)))
                .map(|n| n > 0)
                .map_err(writer::sqlite_error)
            })
            .await;
        self.tokens.forget(token_id);
        revoked
    }

    pub async fn session_owner(&self, id: &str) -> Result<Owner> {
        let row = sqlx::query("SELECT cell_id FROM sessions WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| r.opt_text(0)).transpose()
    }

    pub async fn robot_owner(&self, id: &str) -> Result<Owner> {
        let row = sqlx::query("SELECT cell_id FROM robots WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.map(|r| r.opt_text(0)).transpose()
    }
}
