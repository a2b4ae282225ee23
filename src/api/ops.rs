//! Operations: `GET /health`.

use std::time::Duration;

use axum::extract::State;
use axum::Json;

use super::error::{ApiError, Problem};
use super::state::AppState;

/// `GET /health`: 200 when the database answers.
#[utoipa::path(get, path = "/health", tag = "operations",
    responses((status = 200, description = "The service and its database answer", body = Health),
              (status = 503, description = "The database does not answer", body = Problem, content_type = "application/problem+json")))]
pub async fn health(State(state): State<AppState>) -> Result<Json<Health>, ApiError> {
    match tokio::time::timeout(Duration::from_secs(5), state.db().ping()).await {
        Ok(Ok(())) => Ok(Json(Health {
            status: "ok".into(),
            version: env!("CARGO_PKG_VERSION").into(),
        })),
        _ => Err(ApiError::Unavailable),
    }
}

/// Health answer.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok`.
    pub status: String,
    /// Service version.
    pub version: String,
}
