//! `GET /v1/sessions/{id}/points`: the session's paired points, each in
//! its own frame (mm), as the estimators see them. The operator page draws
//! them beside the grid; mapping the current points into E_b with an
//! estimate is left to the reader of the answer.

use axum::extract::{Path, State};
use axum::Json;

use super::dto::points::SessionPoints;
use super::error::ApiError;
use super::responses::UnknownSession;
use super::state::AppState;
use crate::app;

/// The session's paired points (original in E_b, current in E_b1; mm).
#[utoipa::path(get, path = "/v1/sessions/{id}/points", operation_id = "list_points", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "Paired points", body = SessionPoints), UnknownSession))]
pub async fn list(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SessionPoints>, ApiError> {
    let pairs = app::points::list(&state.app, &id).await?;
    Ok(Json(SessionPoints::from(&pairs)))
}
