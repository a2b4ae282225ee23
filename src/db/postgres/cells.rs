//! Cells, tokens and owners on PostgreSQL (the records:
//! [`crate::db::cells`]). Token rows are read on every call: another
//! instance may have revoked the token a moment ago.

use super::PgStore;
use crate::db::cells::{CellRecord, Owner, TokenRecord};
use crate::db::rows::{self, Columns};
use crate::db::Result;

impl PgStore {
    pub async fn insert_cell(&self, c: &CellRecord) -> Result<()> {
        self.bounded(async {
            sqlx::query(
                "INSERT INTO cells (id, name, created_at, created_by) VALUES ($1, $2, $3, $4)",
            )
            .bind(&c.id)
            .bind(&c.name)
            .bind(c.created_at)
            .bind(&c.created_by)
            .execute(&self.pool)
            .await
            .map(|_| ())
        })
        .await
    }

    pub async fn get_cell(&self, id: &str) -> Result<Option<CellRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {} FROM cells WHERE id = $1",
                rows::CELL_COLUMNS
            ))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(rows::cell_row).transpose()
        })
        .await
    }

    pub async fn list_cells(&self) -> Result<Vec<CellRecord>> {
        self.bounded(async {
            let rows = sqlx::query(&format!(
                "SELECT {} FROM cells ORDER BY created_at, seq",
                rows::CELL_COLUMNS
            ))
            .fetch_all(&self.pool)
            .await?;
            rows.iter().map(rows::cell_row).collect()
        })
        .await
    }

    pub async fn insert_token(&self, t: &TokenRecord) -> Result<()> {
        self.bounded(async {
            sqlx::query(
                "INSERT INTO tokens (id, cell_id, scope, label, hash, created_at, created_by, revoked_at)
                 VALUES ($1, $2, $3, $4, $5, $6, $7, NULL)",
            )
            .bind(&t.id)
            .bind(&t.cell_id)
            .bind(&t.scope)
            .bind(&t.label)
            .bind(&t.hash)
            .bind(t.created_at)
            .bind(&t.created_by)
            .execute(&self.pool)
            .await
            .map(|_| ())
        })
        .await
    }

    /// A token by id, read now (one indexed row).
    pub async fn token(&self, id: &str) -> Result<Option<TokenRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {} FROM tokens WHERE id = $1",
                rows::TOKEN_COLUMNS
            ))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(rows::token_row).transpose()
        })
        .await
    }

    pub async fn revoke_token(&self, cell_id: &str, token_id: &str, now: i64) -> Result<bool> {
        self.bounded(async {
            let done = sqlx::query(
                "UPDATE tokens SET revoked_at = COALESCE(revoked_at, $1) WHERE id = $2 AND cell_id = $3",
            )
            .bind(now)
            .bind(token_id)
            .bind(cell_id)
            .execute(&self.pool)
            .await?;
            Ok(done.rows_affected() > 0)
        })
        .await
    }

    pub async fn session_owner(&self, id: &str) -> Result<Owner> {
        self.bounded(async {
            let row = sqlx::query("SELECT cell_id FROM sessions WHERE id = $1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
            row.map(|r| r.opt_text(0)).transpose()
        })
        .await
    }

    pub async fn robot_owner(&self, id: &str) -> Result<Owner> {
        self.bounded(async {
            let row = sqlx::query("SELECT cell_id FROM robots WHERE id = $1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
            row.map(|r| r.opt_text(0)).transpose()
        })
        .await
    }
}
