//! Wire types of motion: inverse kinematics, trajectory planning and
//! replanning (API.md "Kinematics", "Trajectories", step 4 of a session),
//! with their conversions.
//!
//! Units: mm, rad, s.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{PoseIn, PoseOut, RobotRef};
use crate::session::motion::{JointPlanRequest, JointProfile, JointTrajectory};
use crate::session::replan::ReplanParams;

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
    #[serde(default, deserialize_with = "super::whole::opt")]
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

/// `POST /v1/trajectories`, as read: every member of every profile. Its
/// schema is [`TrajectoryPlan`], one schema per profile selected by
/// `kind`; the planner refuses a member the profile does not take, and a
/// test holds the two to each other.
#[derive(Debug, Clone, Serialize, Deserialize)]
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

/// `POST /v1/trajectories/cartesian`, as read. Its schema is
/// [`CartesianPath`], one schema per kind selected by `kind`.
#[derive(Debug, Clone, Serialize, Deserialize)]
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

/// A trajectory planned in E_b: joint samples or tool poses, `dt` apart.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannedTrajectory {
    /// Sample step (s), > 0.
    pub dt: f64,
    /// Joint samples of the robot planned at E_b (rad / mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<Vec<f64>>>,
    /// Tool poses in E_b (instead of `joints`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poses: Option<Vec<PoseIn>>,
}

/// `POST /v1/sessions/{id}/replan`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"trajectory": {"dt": 0.01, "joints": [[0, 0.5, -0.5, 0, 0, 0], [0.01, 0.5, -0.5, 0, 0, 0]]}, "gain": 50.0}))]
#[serde(deny_unknown_fields)]
pub struct ReplanRequest {
    pub trajectory: PlannedTrajectory,
    /// CLIK gain K (1/s), >= 0; default 50.
    #[serde(default)]
    pub gain: Option<f64>,
    /// Joints to start the first sample from (rad / mm); for joint
    /// trajectories the planned first sample by default, required for
    /// poses.
    #[serde(default)]
    pub seed: Option<Vec<f64>>,
    /// Id of the estimate to use (`est_…`, one of this session's); the
    /// latest by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<String>,
    /// Use the estimate even if it failed the session's acceptance
    /// criteria; default false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force: Option<bool>,
}

/// A replanned trajectory for the robot at E_b1.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ReplanResponse {
    /// Id of the stored replan.
    pub id: String,
    /// Id of the estimate used.
    pub estimate: String,
    pub created_at: String,
    /// Sample step (s).
    pub dt: f64,
    /// Joint samples for the robot at E_b1 (rad / mm).
    pub joints: Vec<Vec<f64>>,
    /// Worst position error of the replanned tool path, mapped by the
    /// estimated T_bb1 into E_b, against the planned one (mm).
    pub max_position_error: f64,
    /// Worst orientation error, likewise (rad).
    pub max_orientation_error: f64,
    /// How far the tool may really be from each planned point because
    /// T_bb1 is uncertain: `√trace(G Σ Gᵀ)`, `G = [I, −[x − P̂]×]` (mm),
    /// one per sample; empty when the estimate has no covariance.
    #[serde(default)]
    pub position_sigma: Vec<f64>,
    /// The largest of `position_sigma` (mm); null without a covariance.
    #[serde(default)]
    pub max_position_sigma: Option<f64>,
}

impl From<crate::session::motion::IkSolution> for InverseResponse {
    fn from(s: crate::session::motion::IkSolution) -> Self {
        InverseResponse {
            joints: s.joints,
            position_error: s.position_error,
            orientation_error: s.orientation_error,
            iterations: s.iterations,
            manipulability: s.manipulability,
        }
    }
}

impl From<TrajectoryRequest> for JointPlanRequest {
    fn from(req: TrajectoryRequest) -> Self {
        JointPlanRequest {
            kind: match req.kind {
                ProfileDto::Cubic => JointProfile::Cubic,
                ProfileDto::Quintic => JointProfile::Quintic,
                ProfileDto::Trapezoidal => JointProfile::Trapezoidal,
                ProfileDto::Spline => JointProfile::Spline,
            },
            waypoints: req.waypoints,
            times: req.times,
            dt: req.dt,
            velocities: req.velocities,
            accelerations: req.accelerations,
            max_velocity: req.max_velocity,
            max_acceleration: req.max_acceleration,
        }
    }
}

impl From<JointTrajectory> for TrajectoryResponse {
    fn from(t: JointTrajectory) -> Self {
        TrajectoryResponse {
            t: t.t,
            positions: t.positions,
            velocities: t.velocities,
            accelerations: t.accelerations,
        }
    }
}

impl From<&CartesianRequest> for crate::app::trajectories::CartesianRequest {
    fn from(req: &CartesianRequest) -> Self {
        crate::app::trajectories::CartesianRequest {
            poses: req.poses.iter().map(PoseIn::parts).collect(),
            arc: req.kind == PathKindDto::Arc,
            via: req.via,
            duration: req.duration,
            dt: req.dt,
        }
    }
}

/// The request as given; read against the session's robot by
/// [`ReplanParams::resolve`].
impl From<&ReplanRequest> for ReplanParams {
    fn from(req: &ReplanRequest) -> Self {
        ReplanParams {
            dt: req.trajectory.dt,
            joints: req.trajectory.joints.clone(),
            poses: req
                .trajectory
                .poses
                .as_ref()
                .map(|p| p.iter().map(PoseIn::parts).collect()),
            gain: req.gain,
            seed: req.seed.clone(),
            estimate: req.estimate.clone(),
            force: req.force,
        }
    }
}

impl From<crate::db::ReplanRecord> for ReplanResponse {
    fn from(r: crate::db::ReplanRecord) -> Self {
        let s = r.summary;
        ReplanResponse {
            id: s.id,
            estimate: s.estimate_id,
            created_at: super::rfc3339(s.created_at),
            dt: s.dt,
            joints: r.joints,
            max_position_error: s.max_position_error,
            max_orientation_error: s.max_orientation_error,
            position_sigma: r.position_sigma,
            max_position_sigma: r.max_position_sigma,
        }
    }
}

// ------------------------------------------------- one schema per profile

/// Declares a one-valued string enum for a `kind` member of a schema.
macro_rules! kind {
    ($name:ident, $value:literal) => {
        #[doc = concat!("`", $value, "`.")]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
        pub enum $name {
            #[serde(rename = $value)]
            #[schema(rename = $value)]
            Only,
        }
    };
}

kind!(CubicKind, "cubic");
kind!(QuinticKind, "quintic");
kind!(TrapezoidalKind, "trapezoidal");
kind!(SplineKind, "spline");
kind!(LineKind, "line");
kind!(ArcKind, "arc");

/// A piecewise cubic through the waypoints, with boundary positions and
/// velocities (2.35–2.37).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "cubic", "waypoints": [[0, 0, 0, 0, 0, 0], [0.5, 0.3, -0.2, 0.1, 0.4, 0]], "times": [0, 2], "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct CubicTrajectory {
    pub kind: CubicKind,
    /// At least 2 joint vectors (rad / mm), all of one length.
    pub waypoints: Vec<Vec<f64>>,
    /// Time of each waypoint (s), strictly increasing.
    pub times: Vec<f64>,
    /// Sampling step (s), > 0.
    pub dt: f64,
    /// One velocity row per waypoint (rad/s; default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocities: Option<Vec<Vec<f64>>>,
}

/// A piecewise quintic through the waypoints, adding boundary
/// accelerations (2.38).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "quintic", "waypoints": [[0, 0, 0, 0, 0, 0], [0.5, 0.3, -0.2, 0.1, 0.4, 0]], "times": [0, 2], "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct QuinticTrajectory {
    pub kind: QuinticKind,
    /// At least 2 joint vectors (rad / mm), all of one length.
    pub waypoints: Vec<Vec<f64>>,
    /// Time of each waypoint (s), strictly increasing.
    pub times: Vec<f64>,
    /// Sampling step (s), > 0.
    pub dt: f64,
    /// One velocity row per waypoint (rad/s; default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocities: Option<Vec<Vec<f64>>>,
    /// One acceleration row per waypoint (rad/s²; default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accelerations: Option<Vec<Vec<f64>>>,
}

/// A trapezoidal velocity profile with per-joint limits, all joints
/// synchronised; it starts at 0 and takes the least time.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "trapezoidal", "waypoints": [[0, 0], [1, -0.5]], "dt": 0.01, "max_velocity": [1, 1], "max_acceleration": [2, 2]}))]
#[serde(deny_unknown_fields)]
pub struct TrapezoidalTrajectory {
    pub kind: TrapezoidalKind,
    /// At least 2 joint vectors (rad / mm), all of one length.
    pub waypoints: Vec<Vec<f64>>,
    /// Sampling step (s), > 0.
    pub dt: f64,
    /// Per-joint velocity limit (rad/s or mm/s), > 0.
    pub max_velocity: Vec<f64>,
    /// Per-joint acceleration limit (rad/s² or mm/s²), > 0.
    pub max_acceleration: Vec<f64>,
}

/// A C2 cubic spline through the via points.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "spline", "waypoints": [[0, 0], [0.5, 0.2], [1, -0.5]], "times": [0, 1, 2], "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct SplineTrajectory {
    pub kind: SplineKind,
    /// At least 2 joint vectors (rad / mm), all of one length.
    pub waypoints: Vec<Vec<f64>>,
    /// Time of each waypoint (s), strictly increasing.
    pub times: Vec<f64>,
    /// Sampling step (s), > 0.
    pub dt: f64,
    /// Two rows, the start and end velocities (rad/s; default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocities: Option<Vec<Vec<f64>>>,
}

/// `POST /v1/trajectories`: one schema per profile, selected by `kind`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
#[schema(discriminator(property_name = "kind", mapping(
    ("cubic" = "#/components/schemas/CubicTrajectory"),
    ("quintic" = "#/components/schemas/QuinticTrajectory"),
    ("trapezoidal" = "#/components/schemas/TrapezoidalTrajectory"),
    ("spline" = "#/components/schemas/SplineTrajectory"),
)))]
pub enum TrajectoryPlan {
    Cubic(CubicTrajectory),
    Quintic(QuinticTrajectory),
    Trapezoidal(TrapezoidalTrajectory),
    Spline(SplineTrajectory),
}

impl utoipa::PartialSchema for TrajectoryRequest {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        TrajectoryPlan::schema()
    }
}

impl ToSchema for TrajectoryRequest {
    fn name() -> std::borrow::Cow<'static, str> {
        std::borrow::Cow::Borrowed("TrajectoryRequest")
    }

    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        <TrajectoryPlan as ToSchema>::schemas(schemas);
    }
}

/// A straight line between two poses.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "line", "poses": [{"position": [300, 0, 300]}, {"position": [300, 0, 100]}], "duration": 2.0, "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct LinePath {
    pub kind: LineKind,
    /// Start and end poses in E_b.
    pub poses: Vec<PoseIn>,
    /// Duration (s), > 0; the time law is a quintic in time (zero velocity
    /// and acceleration at both ends); orientation by slerp.
    pub duration: f64,
    /// Sampling step (s), > 0.
    pub dt: f64,
}

/// A circular arc from the first pose through `via` to the second.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "arc", "poses": [{"position": [300, 0, 300]}, {"position": [300, 0, 100]}], "via": [400, 0, 200], "duration": 2.0, "dt": 0.01}))]
#[serde(deny_unknown_fields)]
pub struct ArcPath {
    pub kind: ArcKind,
    /// Start and end poses in E_b.
    pub poses: Vec<PoseIn>,
    /// A point the arc passes through (mm), off the line of the two poses.
    pub via: [f64; 3],
    /// Duration (s), > 0; the time law is a quintic in time (zero velocity
    /// and acceleration at both ends); orientation by slerp.
    pub duration: f64,
    /// Sampling step (s), > 0.
    pub dt: f64,
}

/// `POST /v1/trajectories/cartesian`: one schema per kind, selected by
/// `kind`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
#[schema(discriminator(property_name = "kind", mapping(
    ("line" = "#/components/schemas/LinePath"),
    ("arc" = "#/components/schemas/ArcPath"),
)))]
pub enum CartesianPath {
    Line(LinePath),
    Arc(ArcPath),
}

impl utoipa::PartialSchema for CartesianRequest {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        CartesianPath::schema()
    }
}

impl ToSchema for CartesianRequest {
    fn name() -> std::borrow::Cow<'static, str> {
        std::borrow::Cow::Borrowed("CartesianRequest")
    }

    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        <CartesianPath as ToSchema>::schemas(schemas);
    }
}

#[cfg(test)]
mod tests {
    use serde_json::{json, Value};

    use super::*;
    use crate::session::motion::plan_joints;

    /// The members of a profile's schema.
    fn members<T: ToSchema>() -> Vec<String> {
        let RefOr::T(Schema::Object(o)) = T::schema() else {
            panic!("{} is not an object schema", T::name());
        };
        o.properties.keys().cloned().collect()
    }

    use utoipa::openapi::schema::Schema;
    use utoipa::openapi::RefOr;

    /// Every profile's schema holds exactly the members the planner takes
    /// for it: its example plans; any other member of the request is
    /// refused by name.
    #[test]
    fn each_profile_schema_is_what_the_planner_takes() {
        let all = [
            "kind",
            "waypoints",
            "times",
            "dt",
            "velocities",
            "accelerations",
            "max_velocity",
            "max_acceleration",
        ];
        // a valid value of each member for two waypoints of two joints
        let value = |m: &str| -> Value {
            match m {
                "times" => json!([0.0, 1.0]),
                "velocities" | "accelerations" => json!([[0.0, 0.0], [0.0, 0.0]]),
                "max_velocity" | "max_acceleration" => json!([1.0, 1.0]),
                _ => unreachable!(),
            }
        };
        let profiles = [
            ("cubic", members::<CubicTrajectory>()),
            ("quintic", members::<QuinticTrajectory>()),
            ("trapezoidal", members::<TrapezoidalTrajectory>()),
            ("spline", members::<SplineTrajectory>()),
        ];
        for (kind, taken) in &profiles {
            for m in taken {
                assert!(
                    all.contains(&m.as_str()),
                    "{kind}: {m} is not a request member"
                );
            }
            let mut body = json!({"kind": kind, "waypoints": [[0.0, 0.0], [1.0, -1.0]], "dt": 0.1});
            for m in taken {
                if !["kind", "waypoints", "dt"].contains(&m.as_str()) {
                    body[m] = value(m);
                }
            }
            let req: TrajectoryRequest = serde_json::from_value(body.clone()).unwrap();
            plan_joints(&req.into()).unwrap_or_else(|e| panic!("{kind}: {body}: {e}"));
            for other in all.iter().filter(|m| !taken.iter().any(|t| t == *m)) {
                let mut bad = body.clone();
                bad[*other] = value(other);
                let req: TrajectoryRequest = serde_json::from_value(bad.clone()).unwrap();
                match plan_joints(&req.into()) {
                    Err(crate::core::Error::InvalidInput { field, .. }) => {
                        assert_eq!(field, *other, "{kind}: {bad}")
                    }
                    other_result => panic!("{kind}: {bad} gave {other_result:?}"),
                }
            }
        }
    }
}
