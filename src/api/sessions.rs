//! `/v1/sessions`: calibration sessions, their measurements and estimates.

use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use sha2::{Digest, Sha256};

use super::dto::*;
use super::error::{ApiError, Problem};
use super::extract::{ApiJson, ApiJsonOrEmpty, IdempotencyKey};
use super::load::IngestTurn;
use super::responses::{InvalidInput, UnknownRobot, UnknownSession};
use super::state::AppState;
use crate::app::{self, Caller};
use crate::db::BatchOutcome;

fn to_json<T: serde::Serialize>(v: &T) -> Result<String, ApiError> {
    serde_json::to_string(v).map_err(|e| ApiError::Internal(format!("serialising: {e}")))
}

/// Create a calibration session.
#[utoipa::path(post, path = "/v1/sessions", tag = "sessions", request_body = CreateSession,
    responses((status = 201, description = "Created", body = SessionOut), UnknownRobot, InvalidInput))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<CreateSession>,
) -> Result<(StatusCode, Json<SessionOut>), ApiError> {
    let view = app::sessions::create(&state.app, &caller, req.to_new()?).await?;
    Ok((StatusCode::CREATED, Json(session_out(view)?)))
}

/// Query of the session list.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Most sessions returned (1 to 1000, default 100), newest first.
    #[param(minimum = 1, maximum = 1000, nullable = false)]
    #[serde(default, deserialize_with = "super::dto::whole::query_opt")]
    pub limit: Option<i64>,
}

/// List sessions, newest first.
#[utoipa::path(get, path = "/v1/sessions", tag = "sessions", params(ListQuery),
    responses((status = 200, description = "Sessions", body = SessionList)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    query: Result<Query<ListQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<SessionList>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::invalid("limit", e.body_text()))?;
    let rows = app::sessions::list(&state.app, &caller, q.limit.unwrap_or(100)).await?;
    let sessions = rows
        .into_iter()
        .map(|r| {
            let robot = r
                .robot_id
                .clone()
                .unwrap_or_else(|| r.robot.get("robot").map(|m| m.name).unwrap_or_default());
            Ok(SessionListItem {
                method: r.method()?.into(),
                id: r.id,
                label: r.label,
                robot,
                created_at: rfc3339(r.created_at),
            })
        })
        .collect::<Result<Vec<_>, ApiError>>()?;
    Ok(Json(SessionList { sessions }))
}

/// One session with its measurement counts, latest estimate and replans.
#[utoipa::path(get, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "The session", body = SessionOut), UnknownSession))]
pub async fn get_one(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let view = app::sessions::view(&state.app, &id).await?;
    Ok((
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        session_json(&view)?,
    )
        .into_response())
}

/// Upload a batch of measurements; all samples are stored or none.
///
/// With `Idempotency-Key`, a retry with the same key and body returns the
/// first answer (status 201, header `Idempotent-Replayed: true`) and stores
/// nothing; the same key with another body is 422 `idempotency_conflict`.
///
/// A few uploads are in work at once; the others wait their turn, the most
/// urgent first (`Priority: u=0`…`7`, RFC 9218; default 3), then by
/// session in turn, a session's share in bytes. When too many wait, 503
/// `overloaded` with `Retry-After`.
#[utoipa::path(post, path = "/v1/sessions/{id}/measurements", tag = "sessions", request_body = MeasurementBatch,
    params(("id" = String, Path, description = "Session id"),
           ("Idempotency-Key" = Option<String>, Header, description = "Structured-field string (\"batch-0001\") or bare token, at most 255 characters, scoped to the session"),
           ("Priority" = Option<String>, Header, description = "RFC 9218 priority; its urgency `u` (0 most urgent … 7, default 3) orders the uploads waiting for a turn, e.g. `u=1` for a control loop's")),
    responses((status = 201, description = "Stored (or replayed)", body = BatchResponse),
              (status = 400, description = "Malformed JSON or header", body = Problem, content_type = "application/problem+json"),
              (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
              (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
              (status = 422, description = "Invalid sample or idempotency conflict", body = Problem, content_type = "application/problem+json")))]
pub async fn measurements(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    IdempotencyKey(key): IdempotencyKey,
    turn: IngestTurn,
    ApiJson(batch): ApiJson<MeasurementBatch>,
) -> Result<Response, ApiError> {
    let (frame, samples) = batch.samples()?;
    // The fingerprint is over the parsed body re-serialised, so formatting
    // and key order do not matter.
    let fingerprint = hex(&Sha256::digest(to_json(&batch)?.as_bytes()));
    let accepted = samples.len();
    let upload = app::sessions::Upload {
        key,
        fingerprint,
        frame,
        samples,
        lane: turn.lane(),
    };
    let outcome =
        app::sessions::upload(&state.app, &caller, &id, upload, move |batch_id, counts| {
            serde_json::to_string(&BatchResponse {
                batch: batch_id.to_string(),
                accepted,
                pairs: counts.pairs as usize,
            })
            .unwrap_or_default()
        })
        .await?;
    let (body, replayed) = match outcome {
        BatchOutcome::Stored(b) => (b, false),
        BatchOutcome::Replayed(b) => (b, true),
        BatchOutcome::Conflict => {
            return Err(ApiError::Internal(
                "a conflicting batch was not refused".into(),
            ))
        }
    };
    let mut resp = (
        StatusCode::CREATED,
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        body,
    )
        .into_response();
    if replayed {
        resp.headers_mut()
            .insert("idempotent-replayed", HeaderValue::from_static("true"));
    }
    Ok(resp)
}

fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(DIGITS[usize::from(b >> 4)] as char);
        s.push(DIGITS[usize::from(b & 15)] as char);
    }
    s
}

/// Estimate from the session's measurements: T_bb1 (methods internal,
/// camera, velocity), the robot's geometry (kinematic) or its tool point
/// (tcp); the estimate is stored.
#[utoipa::path(post, path = "/v1/sessions/{id}/estimate", tag = "sessions", request_body(content = EstimateRequest, description = "Options; the body may be empty"),
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "The estimate (stored with the session)", body = EstimateResponse), UnknownSession,
              (status = 422, description = "Invalid options, degenerate points or too few samples for what is refined (`degenerate_points`), not converged", body = Problem, content_type = "application/problem+json")))]
pub async fn estimate(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    ApiJsonOrEmpty(req): ApiJsonOrEmpty<EstimateRequest>,
) -> Result<Response, ApiError> {
    let answer = app::sessions::estimate(
        &state.app,
        &caller,
        &id,
        (&req).into(),
        to_json(&req)?,
        estimate_json,
    )
    .await?;
    Ok((
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        answer,
    )
        .into_response())
}
