//! `/v1/trajectories`: joint-space trajectories and Cartesian lines and
//! arcs planned in E_b (SPEC §8): `POST /v1/trajectories`,
//! `POST /v1/trajectories/cartesian`.

use axum::extract::State;
use axum::Json;

use super::dto::motion::{
    CartesianRequest, CartesianResponse, TrajectoryRequest, TrajectoryResponse,
};
use super::dto::PoseOut;
use super::error::ApiError;
use super::extract::ApiJson;
use super::responses::InvalidField;
use super::state::AppState;
use crate::app;

/// Plan a joint-space trajectory (SPEC §8).
#[utoipa::path(post, path = "/v1/trajectories", tag = "trajectories", request_body = TrajectoryRequest,
    responses((status = 200, description = "Sampled trajectory", body = TrajectoryResponse), InvalidField))]
pub async fn trajectory(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<TrajectoryRequest>,
) -> Result<Json<TrajectoryResponse>, ApiError> {
    let t = app::trajectories::plan(&state.app, req.into()).await?;
    Ok(Json(t.into()))
}

/// Plan a Cartesian line or arc in E_b.
#[utoipa::path(post, path = "/v1/trajectories/cartesian", tag = "trajectories", request_body = CartesianRequest,
    responses((status = 200, description = "Sampled path", body = CartesianResponse), InvalidField))]
pub async fn cartesian_path(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<CartesianRequest>,
) -> Result<Json<CartesianResponse>, ApiError> {
    let (t, poses) = app::trajectories::cartesian(&state.app, (&req).into()).await?;
    Ok(Json(CartesianResponse {
        t,
        poses: poses.iter().map(PoseOut::from).collect(),
    }))
}
