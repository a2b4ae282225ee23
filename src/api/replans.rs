//! Replans, a resource of a session: the planned trajectory replanned for
//! the displaced base, `POST /v1/sessions/{id}/replan` and
//! `GET /v1/sessions/{id}/replans/{replan_id}`.

use axum::extract::{Path, State};
use axum::Json;

use super::dto::motion::{ReplanRequest, ReplanResponse};
use super::error::{ApiError, Problem};
use super::extract::ApiJson;
use super::responses::{NoEstimate, UnknownSession};
use super::state::AppState;
use crate::app::{self, Caller};

/// Replan a trajectory planned in E_b for the robot at E_b1 with the
/// session's latest estimate; stored with the session.
#[utoipa::path(post, path = "/v1/sessions/{id}/replan", tag = "sessions", request_body = ReplanRequest,
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "Replanned joints and their error against the plan", body = ReplanResponse), UnknownSession, NoEstimate,
              (status = 422, description = "Invalid input, or a sample `unreachable` (named)", body = Problem, content_type = "application/problem+json")))]
pub async fn replan_session(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<ReplanRequest>,
) -> Result<Json<ReplanResponse>, ApiError> {
    let record = app::replans::replan(&state.app, &caller, &id, (&req).into()).await?;
    Ok(Json(ReplanResponse::from(record)))
}

/// One stored replan with its joints.
#[utoipa::path(get, path = "/v1/sessions/{id}/replans/{replan_id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id"), ("replan_id" = String, Path, description = "Replan id")),
    responses((status = 200, description = "The replan", body = ReplanResponse),
              (status = 404, description = "Unknown session or replan", body = Problem, content_type = "application/problem+json")))]
pub async fn get_replan(
    State(state): State<AppState>,
    Path((id, replan_id)): Path<(String, String)>,
) -> Result<Json<ReplanResponse>, ApiError> {
    let record = app::replans::get(&state.app, &id, &replan_id).await?;
    Ok(Json(ReplanResponse::from(record)))
}
