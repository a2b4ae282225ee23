//! `/v1/trajectories`: joint-space trajectories and Cartesian lines and
//! arcs planned in E_b (SPEC §8): `POST /v1/trajectories`,
//! `POST /v1/trajectories/cartesian`.

use axum::extract::State;
use axum::Json;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::dto::{PoseIn, PoseOut};
use super::extract::ApiJson;
use super::responses::InvalidField;
use super::{ApiError, AppState};
use crate::core::motion::{cartesian, plan};

/// Joint-space profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ProfileDto {
    /// Piecewise cubic: boundary positions and velocities (2.35–2.37).
    Cubic,
    /// Piecewise quintic: adds boundary accelerations (2.38).
    Quintic,
    /// Trapezoidal velocity with per-joint limits, all joints synchronised.
    Trapezoidal,
    /// C2 cubic spline through the via points.
    Spline,
}

/// `POST /v1/trajectories`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "quintic", "waypoints": [[0, 0, 0, 0, 0, 0], [0.5, 0.3, -0.2, 0.1, 0.4, 0]], "times": [0, 2], "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct TrajectoryRequest {
    pub kind: ProfileDto,
    /// At least 2 joint vectors (rad / mm), all of one length.
    pub waypoints: Vec<Vec<f64>>,
    /// Time of each waypoint (s), strictly increasing; required except for
    /// `trapezoidal` (which starts at 0 and takes the least time).
    #[serde(default)]
    pub times: Option<Vec<f64>>,
    /// Sampling step (s), > 0.
    pub dt: f64,
    /// Cubic / quintic: one velocity row per waypoint (rad/s; default 0).
    /// Spline: two rows, start and end velocity (default 0).
    #[serde(default)]
    pub velocities: Option<Vec<Vec<f64>>>,
    /// Quintic: one acceleration row per waypoint (rad/s²; default 0).
    #[serde(default)]
    pub accelerations: Option<Vec<Vec<f64>>>,
    /// Trapezoidal: per-joint velocity limit (rad/s or mm/s), > 0.
    #[serde(default)]
    pub max_velocity: Option<Vec<f64>>,
    /// Trapezoidal: per-joint acceleration limit (rad/s² or mm/s²), > 0.
    #[serde(default)]
    pub max_acceleration: Option<Vec<f64>>,
}

/// A sampled joint trajectory; first and last samples at the start and
/// end times.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TrajectoryResponse {
    /// Sample times (s).
    pub t: Vec<f64>,
    /// Joint positions per sample (rad / mm).
    pub positions: Vec<Vec<f64>>,
    /// Joint velocities per sample (rad/s / mm/s).
    pub velocities: Vec<Vec<f64>>,
    /// Joint accelerations per sample (rad/s² / mm/s²).
    pub accelerations: Vec<Vec<f64>>,
}

/// Cartesian path kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum PathKindDto {
    /// Straight line between two poses.
    Line,
    /// Circular arc from the first pose through `via` to the second.
    Arc,
}

/// `POST /v1/trajectories/cartesian`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "arc", "poses": [{"position": [300, 0, 300]}, {"position": [300, 0, 100]}], "via": [400, 0, 200], "duration": 2.0, "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct CartesianRequest {
    pub kind: PathKindDto,
    /// Start and end poses in E_b.
    pub poses: Vec<PoseIn>,
    /// Arc: a point the arc passes through (mm).
    #[serde(default)]
    pub via: Option<[f64; 3]>,
    /// Duration (s), > 0; the time law is a quintic in time (zero velocity
    /// and acceleration at both ends); orientation by slerp.
    pub duration: f64,
    /// Sampling step (s), > 0.
    pub dt: f64,
}

/// A sampled Cartesian path.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CartesianResponse {
    /// Sample times (s).
    pub t: Vec<f64>,
    /// Tool poses in E_b.
    pub poses: Vec<PoseOut>,
}

/// Plan a joint-space trajectory (SPEC §8).
#[utoipa::path(post, path = "/v1/trajectories", tag = "trajectories", request_body = TrajectoryRequest,
    responses((status = 200, description = "Sampled trajectory", body = TrajectoryResponse), InvalidField))]
pub async fn trajectory(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<TrajectoryRequest>,
) -> Result<Json<TrajectoryResponse>, ApiError> {
    let core_req = plan::JointPlanRequest {
        kind: match req.kind {
            ProfileDto::Cubic => plan::JointProfile::Cubic,
            ProfileDto::Quintic => plan::JointProfile::Quintic,
            ProfileDto::Trapezoidal => plan::JointProfile::Trapezoidal,
            ProfileDto::Spline => plan::JointProfile::Spline,
        },
        waypoints: req.waypoints,
        times: req.times,
        dt: req.dt,
        velocities: req.velocities,
        accelerations: req.accelerations,
        max_velocity: req.max_velocity,
        max_acceleration: req.max_acceleration,
    };
    state
        .compute(move || {
            let t = plan::plan_joints(&core_req)?;
            Ok(Json(TrajectoryResponse {
                t: t.t,
                positions: t.positions,
                velocities: t.velocities,
                accelerations: t.accelerations,
            }))
        })
        .await
}

/// Plan a Cartesian line or arc in E_b.
#[utoipa::path(post, path = "/v1/trajectories/cartesian", tag = "trajectories", request_body = CartesianRequest,
    responses((status = 200, description = "Sampled path", body = CartesianResponse), InvalidField))]
pub async fn cartesian_path(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<CartesianRequest>,
) -> Result<Json<CartesianResponse>, ApiError> {
    if req.poses.len() != 2 {
        return Err(ApiError::invalid(
            "poses",
            "give exactly two poses: start and end",
        ));
    }
    let start = req.poses[0].to_pose("poses[0]")?;
    let end = req.poses[1].to_pose("poses[1]")?;
    let via = match (req.kind, req.via) {
        (PathKindDto::Arc, None) => {
            return Err(ApiError::invalid(
                "via",
                "an arc needs a point to pass through",
            ))
        }
        (PathKindDto::Arc, Some(v)) => Some(Vector3::from(v)),
        (PathKindDto::Line, Some(_)) => {
            return Err(ApiError::invalid("via", "a line takes no via point"))
        }
        (PathKindDto::Line, None) => None,
    };
    let (duration, dt) = (req.duration, req.dt);
    state
        .compute(move || {
            let (t, poses) = match via {
                None => cartesian::line(&start, &end, duration, dt)?,
                Some(v) => cartesian::arc(&start, &v, &end, duration, dt)?,
            };
            Ok(Json(CartesianResponse {
                t,
                poses: poses.iter().map(PoseOut::from).collect(),
            }))
        })
        .await
}
