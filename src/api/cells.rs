//! `/v1/cells`: cells and their tokens, admin only (API.md "Cells and
//! tokens"). A token's secret is in the answer that makes it and nowhere
//! else; the database keeps its SHA-256.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::Json;

use super::dto::cells::{CellList, CellOut, CreateCell, CreateToken, TokenCreated};
use super::dto::rfc3339;
use super::error::{ApiError, Problem};
use super::extract::ApiJson;
use super::state::AppState;
use crate::app::{self, Caller};

/// Create a cell (admin only).
#[utoipa::path(post, path = "/v1/cells", tag = "cells", request_body = CreateCell,
    responses((status = 201, description = "Created", body = CellOut)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<CreateCell>,
) -> Result<(StatusCode, Json<CellOut>), ApiError> {
    let rec = app::cells::create(&state.app, &caller, req.name).await?;
    Ok((StatusCode::CREATED, Json(CellOut::from(rec))))
}

/// List cells (admin only).
#[utoipa::path(get, path = "/v1/cells", tag = "cells",
    responses((status = 200, description = "All cells", body = CellList)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<CellList>, ApiError> {
    let cells = app::cells::list(&state.app, &caller).await?;
    Ok(Json(CellList {
        cells: cells.into_iter().map(CellOut::from).collect(),
    }))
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
    let (rec, token) = app::cells::create_token(
        &state.app,
        &caller,
        &id,
        req.scope.as_str(),
        req.label.clone(),
    )
    .await?;
    Ok((
        StatusCode::CREATED,
        Json(TokenCreated {
            id: token.id,
            token: token.secret,
            scope: req.scope,
            cell: id,
            label: req.label,
            created_at: rfc3339(rec.created_at),
        }),
    ))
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
    app::cells::revoke_token(&state.app, &caller, &id, &token_id).await?;
    Ok(StatusCode::NO_CONTENT)
}
