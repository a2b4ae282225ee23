//! `/v1/cells`: cells and their tokens, admin only (API.md "Cells and
//! tokens"). A token's secret is in the answer that makes it and nowhere
//! else; the database keeps its SHA-256.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::auth::{self, Caller};
use super::dto::MAX_NAME;
use super::extract::ApiJson;
use super::{rfc3339, ApiError, AppState, Problem};
use crate::db::cells::{CellRecord, TokenRecord};
use crate::db::{self};

/// `POST /v1/cells`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"name": "cell-7"}))]
pub struct CreateCell {
    /// A name for people, 1 to 200 characters.
    pub name: String,
}

/// A cell: one robot cell's sessions, robots and tokens.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CellOut {
    /// `cel_…`.
    pub id: String,
    pub name: String,
    /// RFC 3339.
    pub created_at: String,
}

/// All cells, oldest first.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CellList {
    pub cells: Vec<CellOut>,
}

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TokenScopeDto {
    /// Read the cell's data (and run kinematics and trajectory planning).
    Read,
    /// Read and write the cell's data.
    Write,
}

impl TokenScopeDto {
    fn as_str(self) -> &'static str {
        match self {
            TokenScopeDto::Read => "read",
            TokenScopeDto::Write => "write",
        }
    }
}

/// `POST /v1/cells/{id}/tokens`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"scope": "write", "label": "cell-7 controller"}))]
pub struct CreateToken {
    pub scope: TokenScopeDto,
    /// Free text for people (at most 200 characters).
    #[serde(default)]
    pub label: Option<String>,
}

/// A new token. `token` is the secret: shown here once, never again.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenCreated {
    /// `tok_…`, recorded as `created_by` on the writes it makes.
    pub id: String,
    /// The secret, for `Authorization: Bearer <token>`.
    pub token: String,
    pub scope: TokenScopeDto,
    /// The cell it belongs to.
    pub cell: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// RFC 3339.
    pub created_at: String,
}

fn require_admin(caller: &Caller) -> Result<(), ApiError> {
    if caller.is_admin() {
        Ok(())
    } else {
        Err(ApiError::Forbidden(
            "cells and tokens are managed with the admin token".into(),
        ))
    }
}

fn cell_out(c: CellRecord) -> CellOut {
    CellOut {
        id: c.id,
        name: c.name,
        created_at: rfc3339(c.created_at),
    }
}

fn check_name(field: &str, v: &str) -> Result<(), ApiError> {
    if v.trim().is_empty() || v.chars().count() > MAX_NAME {
        return Err(ApiError::invalid(
            field,
            format!("must be 1 to {MAX_NAME} characters, not all blank"),
        ));
    }
    Ok(())
}

/// Create a cell (admin only).
#[utoipa::path(post, path = "/v1/cells", tag = "cells", request_body = CreateCell,
    responses((status = 201, description = "Created", body = CellOut)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<CreateCell>,
) -> Result<(StatusCode, Json<CellOut>), ApiError> {
    require_admin(&caller)?;
    check_name("name", &req.name)?;
    let rec = CellRecord {
        id: db::new_id("cel"),
        name: req.name,
        created_at: db::now_ms(),
        created_by: caller.created_by(),
    };
    state.db.insert_cell(&rec).await?;
    Ok(super::created(cell_out(rec)))
}

/// List cells (admin only).
#[utoipa::path(get, path = "/v1/cells", tag = "cells",
    responses((status = 200, description = "All cells", body = CellList)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<CellList>, ApiError> {
    require_admin(&caller)?;
    let cells = state
        .db
        .list_cells()
        .await?
        .into_iter()
        .map(cell_out)
        .collect();
    Ok(Json(CellList { cells }))
}

/// Make a token for a cell (admin only); its secret is shown once.
#[utoipa::path(post, path = "/v1/cells/{id}/tokens", tag = "cells", request_body = CreateToken,
    params(("id" = String, Path, description = "Cell id")),
    responses((status = 201, description = "Created; `token` is shown only here", body = TokenCreated),
              (status = 404, description = "Unknown cell", body = Problem, content_type = "application/problem+json")))]
pub async fn create_token(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<CreateToken>,
) -> Result<(StatusCode, Json<TokenCreated>), ApiError> {
    require_admin(&caller)?;
    if state.db.get_cell(&id).await?.is_none() {
        return Err(ApiError::NotFound { what: "cell", id });
    }
    if let Some(label) = &req.label {
        if label.chars().count() > MAX_NAME {
            return Err(ApiError::invalid(
                "label",
                format!("at most {MAX_NAME} characters"),
            ));
        }
    }
    let t = auth::new_token();
    let rec = TokenRecord {
        id: t.id.clone(),
        cell_id: id.clone(),
        scope: req.scope.as_str().to_string(),
        label: req.label.clone(),
        hash: t.hash,
        created_at: db::now_ms(),
        created_by: caller.created_by(),
        revoked_at: None,
    };
    state.db.insert_token(&rec).await?;
    Ok(super::created(TokenCreated {
        id: t.id,
        token: t.secret,
        scope: req.scope,
        cell: id,
        label: req.label,
        created_at: rfc3339(rec.created_at),
    }))
}

/// Revoke a token (admin only): it is refused from the next request on.
#[utoipa::path(delete, path = "/v1/cells/{id}/tokens/{token_id}", tag = "cells",
    params(("id" = String, Path, description = "Cell id"),
           ("token_id" = String, Path, description = "Token id (`tok_…`)")),
    responses((status = 204, description = "Revoked"),
              (status = 404, description = "Unknown cell or token", body = Problem, content_type = "application/problem+json")))]
pub async fn revoke_token(
    State(state): State<AppState>,
    caller: Caller,
    Path((id, token_id)): Path<(String, String)>,
) -> Result<StatusCode, ApiError> {
    require_admin(&caller)?;
    if state.db.revoke_token(&id, &token_id, db::now_ms()).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::NotFound {
            what: "token",
            id: token_id,
        })
    }
}
