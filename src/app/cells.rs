//! Cells and their tokens, admin only (API.md "Cells and tokens"). A
//! token's secret is in the answer that makes it and nowhere else; the
//! database keeps its SHA-256.

use crate::db::cells::{CellRecord, TokenRecord};
use crate::db::{self};

use super::caller::Caller;
use super::tokens::{self, NewToken};
use super::{App, Error, Result};

pub use crate::session::MAX_NAME;

fn require_admin(caller: &Caller) -> Result<()> {
    if caller.is_admin() {
        Ok(())
    } else {
        Err(Error::Forbidden(
            "cells and tokens are managed with the admin token".into(),
        ))
    }
}

fn check_name(field: &str, v: &str) -> Result<()> {
    if v.trim().is_empty() || v.chars().count() > MAX_NAME {
        return Err(Error::invalid(
            field,
            format!("must be 1 to {MAX_NAME} characters, not all blank"),
        ));
    }
    Ok(())
}

/// Creates a cell.
pub async fn create(app: &App, caller: &Caller, name: String) -> Result<CellRecord> {
    require_admin(caller)?;
    check_name("name", &name)?;
    let rec = CellRecord {
        id: db::new_id("cel"),
        name,
        created_at: db::now_ms(),
        created_by: caller.created_by(),
    };
    app.db.insert_cell(&rec).await?;
    Ok(rec)
}

/// Every cell, oldest first.
pub async fn list(app: &App, caller: &Caller) -> Result<Vec<CellRecord>> {
    require_admin(caller)?;
    Ok(app.db.list_cells().await?)
}

/// Makes a token of `scope` (`read` or `write`) for the cell `id`: its
/// stored row and the secret, shown once.
pub async fn create_token(
    app: &App,
    caller: &Caller,
    id: &str,
    scope: &str,
    label: Option<String>,
) -> Result<(TokenRecord, NewToken)> {
    require_admin(caller)?;
    if app.db.get_cell(id).await?.is_none() {
        return Err(Error::NotFound {
            what: "cell",
            id: id.to_string(),
        });
    }
    if let Some(label) = &label {
        if label.chars().count() > MAX_NAME {
            return Err(Error::invalid(
                "label",
                format!("at most {MAX_NAME} characters"),
            ));
        }
    }
    let t = tokens::new_token();
    let rec = TokenRecord {
        id: t.id.clone(),
        cell_id: id.to_string(),
        scope: scope.to_string(),
        label,
        hash: t.hash.clone(),
        created_at: db::now_ms(),
        created_by: caller.created_by(),
        revoked_at: None,
    };
    app.db.insert_token(&rec).await?;
    Ok((rec, t))
}

/// Revokes a token of the cell: it is refused from the next request on.
pub async fn revoke_token(app: &App, caller: &Caller, id: &str, token_id: &str) -> Result<()> {
    require_admin(caller)?;
    if app.db.revoke_token(id, token_id, db::now_ms()).await? {
        Ok(())
    } else {
        Err(Error::NotFound {
            what: "token",
            id: token_id.to_string(),
        })
    }
}
