//! `POST /v1/sessions/{id}/advice`: where to measure next.

use axum::extract::{Path, State};
use axum::Json;

use super::dto::grid_points;
use super::dto_estimate::{
    AdviceRequest, AdviceResponse, PredictedStdDto, SuggestionDto, MAX_CANDIDATES,
};
use super::extract::ApiJson;
use super::responses::{NoEstimate, UnknownSession};
use super::{sessions, ApiError, AppState, Problem};
use crate::session::{self, Method};

/// Rank candidate grid points by greedy D-optimal design at the latest
/// estimate (internal sessions), with the std each would leave; candidates
/// out of the robot's reach from the estimated E_b1 are listed apart.
#[utoipa::path(post, path = "/v1/sessions/{id}/advice", tag = "sessions", request_body = AdviceRequest,
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "Suggestions in order of choice", body = AdviceResponse), UnknownSession, NoEstimate,
              (status = 422, description = "Invalid input, or not an internal session", body = Problem, content_type = "application/problem+json")))]
pub async fn advise(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<AdviceRequest>,
) -> Result<Json<AdviceResponse>, ApiError> {
    let loaded = sessions::load(&state, &id).await?;
    if loaded.spec.method != Method::Internal {
        return Err(ApiError::invalid(
            "candidates",
            "advice is for sessions of method `internal`",
        ));
    }
    if req.candidates.is_empty() || req.candidates.len() > MAX_CANDIDATES {
        return Err(ApiError::invalid(
            "candidates",
            format!("give 1 to {MAX_CANDIDATES} points"),
        ));
    }
    let candidates = grid_points("candidates", &req.candidates)?;
    let count = match req.count {
        None => 1,
        Some(n) if n >= 1 && n as usize <= candidates.len() => n as usize,
        Some(_) => {
            return Err(ApiError::invalid(
                "count",
                format!(
                    "must be 1 to the number of candidates ({})",
                    candidates.len()
                ),
            ))
        }
    };
    let stored = state
        .db
        .latest_estimate(&id)
        .await?
        .ok_or_else(|| ApiError::NoEstimate(id.clone()))?;
    let pose = stored.estimate.base_from_current;
    let labels = stored.estimate.points;
    let samples = state.db.samples(&id).await?;
    let spec = loaded.spec;
    let advice = state
        .compute(move || {
            Ok(session::advice::advise(
                &spec,
                &samples,
                &pose,
                &labels,
                &candidates,
                count,
            )?)
        })
        .await?;
    Ok(Json(AdviceResponse {
        suggestions: advice
            .suggestions
            .iter()
            .map(|s| SuggestionDto {
                candidate: s.candidate,
                position: s.position.into(),
                predicted_std: PredictedStdDto {
                    position: s.std_position,
                    rotation: s.std_rotation,
                },
            })
            .collect(),
        unreachable: advice.unreachable,
    }))
}
