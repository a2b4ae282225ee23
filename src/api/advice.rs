//! `POST /v1/sessions/{id}/advice`: where to measure next.

use axum::extract::{Path, State};
use axum::Json;

use super::dto::{AdviceRequest, AdviceResponse};
use super::error::{ApiError, Problem};
use super::extract::ApiJson;
use super::responses::{NoEstimate, UnknownSession};
use super::state::AppState;
use crate::app;

/// Rank candidates by greedy D-optimal design at the latest estimate, with
/// the std each would leave: grid points for internal sessions (those out
/// of the robot's reach from the estimated E_b1 listed apart), joint
/// configurations for kinematic sessions (those outside the joint limits
/// listed apart).
#[utoipa::path(post, path = "/v1/sessions/{id}/advice", tag = "sessions", request_body = AdviceRequest,
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "Suggestions in order of choice", body = AdviceResponse), UnknownSession, NoEstimate,
              (status = 422, description = "Invalid input, or not an internal or kinematic session", body = Problem, content_type = "application/problem+json")))]
pub async fn advise(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<AdviceRequest>,
) -> Result<Json<AdviceResponse>, ApiError> {
    let advice = app::advice::advise(&state.app, &id, req.candidates, req.count).await?;
    Ok(Json(AdviceResponse::from(&advice)))
}
