//! `GET /v1/sessions/{id}/estimates` (summaries, newest first, rendered
//! from the stored records) and `GET /v1/sessions/{id}/estimates/{estimate_id}`
//! (the stored answer, byte for byte as it was given: the record's
//! `answer`, see [`crate::db::EstimateRecord`]).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Deserialize;
use utoipa::IntoParams;

use super::dto::{EstimateList, EstimateResponse, EstimateSummary};
use super::error::{ApiError, Problem};
use super::responses::UnknownSession;
use super::state::AppState;
use crate::app;

/// Query of the estimate list.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Most estimates returned (1 to 1000, default 100), newest first.
    #[serde(default, deserialize_with = "super::dto::whole::query_opt")]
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
    let records = app::estimates::list(&state.app, &id, q.limit.unwrap_or(100)).await?;
    let estimates = records
        .iter()
        .map(EstimateSummary::of)
        .collect::<Result<Vec<_>, ApiError>>()?;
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
    let r = app::estimates::get(&state.app, &id, &estimate_id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], r.answer).into_response())
}
