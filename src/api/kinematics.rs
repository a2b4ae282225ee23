//! `/v1/kinematics`: forward kinematics and Jacobians
//! (`POST /v1/kinematics/forward`) and inverse kinematics
//! (`POST /v1/kinematics/inverse`).

use axum::extract::State;
use axum::Json;

use super::dto::motion::{InverseRequest, InverseResponse};
use super::dto::{ForwardRequest, ForwardResponse, PoseOut};
use super::error::{ApiError, Problem};
use super::extract::ApiJson;
use super::load::JsonBytes;
use super::responses::{InvalidInput, UnknownRobot};
use super::state::AppState;
use crate::app::{self, Caller};

/// Tool poses and geometric Jacobians for joint vectors.
#[utoipa::path(post, path = "/v1/kinematics/forward", tag = "kinematics", request_body = ForwardRequest,
    responses((status = 200, description = "Poses in E_b and 6 x n Jacobians", body = ForwardResponse), UnknownRobot, InvalidInput))]
pub async fn forward(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<ForwardRequest>,
) -> Result<JsonBytes, ApiError> {
    let robot = req.robot.to_source("robot")?;
    app::kinematics::forward(&state.app, &caller, robot, req.joints, |out| {
        let mut poses = Vec::with_capacity(out.len());
        let mut jacobians = Vec::with_capacity(out.len());
        for (pose, jac) in &out {
            poses.push(PoseOut::from(pose));
            jacobians.push(
                (0..6)
                    .map(|r| (0..jac.ncols()).map(|c| jac[(r, c)]).collect())
                    .collect(),
            );
        }
        // Serialized here, on the blocking pool (megabytes at most).
        JsonBytes::of(&ForwardResponse { poses, jacobians })
            .map_err(|e| app::Error::Internal(e.to_string()))
    })
    .await
    .map_err(ApiError::from)
}

/// Inverse kinematics by closed-loop iteration (SPEC §7, 2.29).
#[utoipa::path(post, path = "/v1/kinematics/inverse", tag = "kinematics", request_body = InverseRequest,
    responses((status = 200, description = "Joints reaching the pose", body = InverseResponse), UnknownRobot,
              (status = 422, description = "Invalid input, or `unreachable` with the remaining error", body = Problem, content_type = "application/problem+json")))]
pub async fn inverse(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<InverseRequest>,
) -> Result<Json<InverseResponse>, ApiError> {
    let robot = req.robot.to_source("robot")?;
    let solution = app::kinematics::inverse(
        &state.app,
        &caller,
        robot,
        req.pose.parts(),
        req.seed,
        req.max_iterations,
    )
    .await?;
    Ok(Json(solution.into()))
}
