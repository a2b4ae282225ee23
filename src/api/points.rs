//! `GET /v1/sessions/{id}/points`: the session's paired points, each in
//! its own frame (mm), as the estimators see them. The operator page draws
//! them beside the grid; mapping the current points into E_b with an
//! estimate is left to the reader of the answer.

use axum::extract::{Path, State};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::responses::UnknownSession;
use super::sessions::load;
use super::{ApiError, AppState};

/// Where a point's original position (in E_b) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum OriginalSource {
    /// The session's grid point of that index.
    Grid,
    /// A sample measured in the original frame.
    Measured,
}

/// One paired point.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PointPair {
    /// Grid index or client label.
    pub point: i64,
    /// The point in the planned base E_b (mm).
    pub original: [f64; 3],
    pub original_source: OriginalSource,
    /// The point measured in the installed base E_b1 (mm): forward
    /// kinematics of its joint readings, or its given position.
    pub current: [f64; 3],
    /// Camera sessions: the image point of the current sample (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<[f64; 2]>,
}

/// The paired points of a session, by ascending label (the latest sample of
/// each point and frame counts, as for the estimators).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionPoints {
    pub points: Vec<PointPair>,
}

/// The session's paired points (original in E_b, current in E_b1; mm).
#[utoipa::path(get, path = "/v1/sessions/{id}/points", operation_id = "list_points", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "Paired points", body = SessionPoints), UnknownSession))]
pub async fn list(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SessionPoints>, ApiError> {
    let loaded = load(&state, &id).await?;
    let samples = state.db.samples(&id).await?;
    let spec = loaded.spec;
    // Forward kinematics per sample: CPU work, on the bounded pool.
    let pairs = state
        .compute(move || spec.pairs(&samples).map_err(ApiError::from))
        .await?;
    let points = pairs
        .labels
        .iter()
        .enumerate()
        .map(|(i, &point)| PointPair {
            point,
            original: pairs.original[i].into(),
            original_source: if pairs.original_sample[i].is_some() {
                OriginalSource::Measured
            } else {
                OriginalSource::Grid
            },
            current: pairs.current[i].into(),
            image: pairs.current_sample[i].image,
        })
        .collect();
    Ok(Json(SessionPoints { points }))
}
