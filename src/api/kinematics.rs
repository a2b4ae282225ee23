//! `/v1/kinematics`: forward kinematics and Jacobians
//! (`POST /v1/kinematics/forward`) and inverse kinematics
//! (`POST /v1/kinematics/inverse`).

use axum::extract::State;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::dto::{ForwardRequest, ForwardResponse, PoseIn, PoseOut, RobotRef};
use super::extract::ApiJson;
use super::load::JsonBytes;
use super::responses::{InvalidInput, UnknownRobot};
use super::{robots, ApiError, AppState, Problem};
use crate::core::motion::ik;

/// Most joint vectors in one forward request.
pub const MAX_FORWARD: usize = 100_000;

/// Tool poses and geometric Jacobians for joint vectors.
#[utoipa::path(post, path = "/v1/kinematics/forward", tag = "kinematics", request_body = ForwardRequest,
    responses((status = 200, description = "Poses in E_b and 6 x n Jacobians", body = ForwardResponse), UnknownRobot, InvalidInput))]
pub async fn forward(
    State(state): State<AppState>,
    caller: super::auth::Caller,
    ApiJson(req): ApiJson<ForwardRequest>,
) -> Result<JsonBytes, ApiError> {
    let robot = robots::resolve(&state, &caller, &req.robot, "robot").await?;
    if req.joints.is_empty() {
        return Err(ApiError::invalid(
            "joints",
            "give at least one joint vector",
        ));
    }
    if req.joints.len() > MAX_FORWARD {
        return Err(ApiError::invalid(
            "joints",
            format!("at most {MAX_FORWARD} joint vectors per request"),
        ));
    }
    for (i, q) in req.joints.iter().enumerate() {
        robot.chain.check_joints(&format!("joints[{i}]"), q)?;
    }
    let chain = robot.chain;
    let joints = req.joints;
    state
        .compute(move || {
            let mut poses = Vec::with_capacity(joints.len());
            let mut jacobians = Vec::with_capacity(joints.len());
            for q in &joints {
                let (pose, jac) = chain.forward_and_jacobian_unchecked(q);
                poses.push(PoseOut::from(&pose));
                jacobians.push(
                    (0..6)
                        .map(|r| (0..jac.ncols()).map(|c| jac[(r, c)]).collect())
                        .collect(),
                );
            }
            // Serialized here, on the blocking pool (megabytes at most).
            JsonBytes::of(&ForwardResponse { poses, jacobians })
        })
        .await
}

/// `POST /v1/kinematics/inverse`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"robot": "zebra-zero", "pose": {"position": [250.0, 50.0, 300.0], "euler_zyz": [0.2, 0.5, -0.1]}, "seed": [0.1, 0.3, -0.2, 0.0, 0.2, 0.0]}))]
#[serde(deny_unknown_fields)]
pub struct InverseRequest {
    pub robot: RobotRef,
    /// Wanted tool pose in E_b (mm).
    pub pose: PoseIn,
    /// Start of the iteration (rad / mm); zeros clamped into the limits by
    /// default. The solution found is the one the iteration reaches from
    /// here.
    #[serde(default)]
    pub seed: Option<Vec<f64>>,
    /// Iteration cap, 1 to 10000 (default 200).
    #[serde(default)]
    pub max_iterations: Option<usize>,
}

/// An inverse-kinematics solution.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct InverseResponse {
    /// Joint values (rad / mm), within the limits.
    pub joints: Vec<f64>,
    /// Remaining position error (mm).
    pub position_error: f64,
    /// Remaining orientation error (rad).
    pub orientation_error: f64,
    pub iterations: usize,
    /// Yoshikawa manipulability sqrt(det(J Jᵀ)) at the solution (0 at a
    /// singularity).
    pub manipulability: f64,
}

/// Inverse kinematics by closed-loop iteration (SPEC §7, 2.29).
#[utoipa::path(post, path = "/v1/kinematics/inverse", tag = "kinematics", request_body = InverseRequest,
    responses((status = 200, description = "Joints reaching the pose", body = InverseResponse), UnknownRobot,
              (status = 422, description = "Invalid input, or `unreachable` with the remaining error", body = Problem, content_type = "application/problem+json")))]
pub async fn inverse(
    State(state): State<AppState>,
    caller: super::auth::Caller,
    ApiJson(req): ApiJson<InverseRequest>,
) -> Result<Json<InverseResponse>, ApiError> {
    let robot = robots::resolve(&state, &caller, &req.robot, "robot").await?;
    let target = req.pose.to_pose("pose")?;
    let chain = robot.chain;
    let seed = match req.seed {
        Some(s) => s,
        None => vec![0.0; chain.dof()],
    };
    chain.check_joints("seed", &seed)?;
    let mut opts = ik::IkOptions::default();
    if let Some(n) = req.max_iterations {
        if !(1..=10_000).contains(&n) {
            return Err(ApiError::invalid("max_iterations", "must be 1 to 10000"));
        }
        opts.max_iterations = n;
    }
    state
        .compute(move || {
            let s = ik::inverse(&chain, &target, &seed, &opts)?;
            Ok(Json(InverseResponse {
                joints: s.joints,
                position_error: s.position_error,
                orientation_error: s.orientation_error,
                iterations: s.iterations,
                manipulability: s.manipulability,
            }))
        })
        .await
}
