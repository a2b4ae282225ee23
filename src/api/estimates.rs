//! `GET /v1/sessions/{id}/estimates` (summaries, newest first, rendered
//! from the stored records) and `GET /v1/sessions/{id}/estimates/{estimate_id}`
//! (the stored answer, byte for byte as it was given: the record's
//! `answer`, see [`crate::db::EstimateRecord`]).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::dto::{EstimateResponse, MethodDto, PoseOut};
use super::responses::UnknownSession;
use super::{sessions, ApiError, AppState, Problem};
use crate::db::EstimateRecord;

/// An estimate in the session's list: what it is and how good, without
/// residuals and covariance (`GET .../estimates/{estimate_id}` has them).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct EstimateSummary {
    /// Id of the stored estimate.
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    /// Solver used.
    pub solver: String,
    /// Estimator used (`least-squares`, `weighted`, ...).
    pub estimator: String,
    /// T_bb1, the pose of E_b1 in E_b (mm; quaternion `[w, x, y, z]`).
    pub transform: PoseOut,
    pub points_used: usize,
    pub converged: bool,
    /// RMS of the per-point residuals (mm; px for camera sessions).
    pub residual_rms: Option<f64>,
    /// Condition number of the scaled Jacobian (dimensionless).
    pub condition_number: Option<f64>,
    /// Whether the estimate met the session's acceptance criteria, where the
    /// stored answer says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<bool>,
}

/// A session's estimates, newest first.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct EstimateList {
    pub estimates: Vec<EstimateSummary>,
}

/// An estimate of the session, or 404 naming it.
pub async fn load_estimate(
    state: &AppState,
    session_id: &str,
    estimate_id: &str,
) -> Result<EstimateRecord, ApiError> {
    state
        .db
        .get_estimate(session_id, estimate_id)
        .await?
        .ok_or_else(|| ApiError::NotFound {
            what: "estimate",
            id: estimate_id.to_string(),
        })
}

/// Query of the estimate list.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Most estimates returned (1 to 1000, default 100), newest first.
    pub limit: Option<i64>,
}

/// The session's estimates, newest first.
#[utoipa::path(get, path = "/v1/sessions/{id}/estimates", operation_id = "list_estimates", tag = "sessions",
    params(("id" = String, Path, description = "Session id"), ListQuery),
    responses((status = 200, description = "Summaries of the session's estimates, newest first", body = EstimateList), UnknownSession,
              (status = 422, description = "`limit` out of range or not an integer (`invalid_input`)", body = Problem, content_type = "application/problem+json")))]
pub async fn list(
    State(state): State<AppState>,
    Path(id): Path<String>,
    query: Result<Query<ListQuery>, QueryRejection>,
) -> Result<Json<EstimateList>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::invalid("limit", e.body_text()))?;
    let limit = q.limit.unwrap_or(100);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::invalid("limit", "must be 1 to 1000"));
    }
    sessions::load(&state, &id).await?;
    let records = state.db.list_estimates(&id, limit).await?;
    let estimates = records.iter().map(EstimateSummary::from).collect();
    Ok(Json(EstimateList { estimates }))
}

/// One stored estimate, exactly as it was answered.
#[utoipa::path(get, path = "/v1/sessions/{id}/estimates/{estimate_id}", operation_id = "get_estimate", tag = "sessions",
    params(("id" = String, Path, description = "Session id"),
           ("estimate_id" = String, Path, description = "Estimate id")),
    responses((status = 200, description = "The estimate as it was answered", body = EstimateResponse),
              (status = 404, description = "Unknown session, or not an estimate of this session", body = Problem, content_type = "application/problem+json")))]
pub async fn get_one(
    State(state): State<AppState>,
    Path((id, estimate_id)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    sessions::load(&state, &id).await?;
    let r = load_estimate(&state, &id, &estimate_id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], r.answer).into_response())
}
