//! Operations: `GET /health`.

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::error::{ApiError, DATABASE_RETRY_AFTER};
use super::state::AppState;

/// `GET /health`: 200 when the database answers (naming its engine),
/// else 503 with `"database": "unreachable"`, within the database timeout.
#[utoipa::path(get, path = "/health", tag = "operations",
    responses((status = 200, description = "The service and its database answer", body = Health),
              (status = 503, description = "The database cannot be reached (`database_unavailable`, `\"database\": \"unreachable\"`); retry after `Retry-After` s",
               body = HealthUnavailable, content_type = "application/problem+json",
               headers(("Retry-After" = u32, description = "Seconds to wait before asking again")))))]
pub async fn health(State(state): State<AppState>) -> Response {
    match state.db().ping().await {
        Ok(()) => Json(Health {
            status: "ok".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            database: state.db().engine().into(),
        })
        .into_response(),
        Err(e) => {
            tracing::warn!(error = %e, "health: the database does not answer");
            let problem = ApiError::Unavailable.problem();
            let body = HealthUnavailable {
                kind: problem.kind,
                title: problem.title,
                status: problem.status,
                detail: problem.detail,
                code: problem.code,
                database: "unreachable".into(),
                version: env!("CARGO_PKG_VERSION").into(),
            };
            let mut resp = (
                StatusCode::SERVICE_UNAVAILABLE,
                serde_json::to_vec(&body).unwrap_or_default(),
            )
                .into_response();
            let h = resp.headers_mut();
            h.insert(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/problem+json"),
            );
            h.insert(header::RETRY_AFTER, HeaderValue::from(DATABASE_RETRY_AFTER));
            resp
        }
    }
}

/// Health answer.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok`.
    pub status: String,
    /// Service version.
    pub version: String,
    /// The storage engine, which answered: `sqlite` or `postgres`.
    #[schema(example = "sqlite")]
    pub database: String,
}

/// Health answer while the database cannot be reached: a problem
/// (`database_unavailable`) with the database's state.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct HealthUnavailable {
    /// `urn:recal:problem:database_unavailable`.
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    /// 503.
    pub status: u16,
    pub detail: String,
    /// `database_unavailable`.
    pub code: String,
    /// `unreachable`.
    #[schema(example = "unreachable")]
    pub database: String,
    /// Service version.
    pub version: String,
}
