//! Conversions between the API's DTOs and the session's domain types:
//! request DTOs into options (bad input becomes a 4xx naming the field),
//! domain results and stored records into answers. No flow decisions and
//! no storage here.

use super::dto::*;
use super::dto_estimate::*;
use super::estimates::EstimateSummary;
use super::replans::{ReplanRequest, ReplanResponse, MAX_DT};
use super::{rfc3339, ApiError};
use crate::core::calib::points::{self, Parameterization, Solver};
use crate::core::calib::velocity::VelocityOptions;
use crate::core::chain::Chain;
use crate::core::lsq::Stopping;
use crate::core::motion::{plan, replan};
use crate::db::records::{StoredJoint, StoredPose};
use crate::db::{
    Counts, EstimateRecord, ReplanRecord, ReplanSummaryRecord, StoredCamera, StoredRobot,
};
use crate::session::replan::Planned;
use crate::session::{
    self, Acceptance, CameraVariant, EstimateOptions, EstimateResult, Estimator, Method,
    NamedEstimator, NoiseModel, RobustSettings, SessionSpec,
};

fn positive(field: &str, v: f64) -> Result<f64, ApiError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(ApiError::invalid(field, "must be a finite number > 0"))
    }
}

fn non_negative(field: &str, v: f64) -> Result<f64, ApiError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(ApiError::invalid(field, "must be a finite number >= 0"))
    }
}

/// Estimate options of a request, read against the session (its robot's
/// joints and its method); errors name the request's field.
impl TryFrom<(&EstimateRequest, &SessionSpec)> for EstimateOptions {
    type Error = ApiError;

    fn try_from((req, spec): (&EstimateRequest, &SessionSpec)) -> Result<Self, ApiError> {
        let solver = match req.solver.unwrap_or(SolverDto::LevenbergMarquardt) {
            SolverDto::GaussNewton => Solver::GaussNewton,
            SolverDto::LevenbergMarquardt => Solver::LevenbergMarquardt,
            SolverDto::ClosedForm => Solver::ClosedForm,
        };
        let parameterization = match req
            .parameterization
            .unwrap_or(ParameterizationDto::Quaternion)
        {
            ParameterizationDto::EulerZyz => Parameterization::EulerZyz,
            ParameterizationDto::Quaternion => Parameterization::Quaternion,
        };
        let step = match req.step {
            None => 1.0,
            Some(s) if s.is_finite() && s > 0.0 && s <= 1.0 => s,
            Some(_) => return Err(ApiError::invalid("step", "must be in (0, 1]")),
        };
        let max_iterations = match req.max_iterations {
            None => 100,
            Some(n) if (1..=10_000).contains(&n) => n as usize,
            Some(_) => return Err(ApiError::invalid("max_iterations", "must be 1 to 10000")),
        };
        let tolerance = match req.tolerance {
            None => 1e-12,
            Some(t) => positive("tolerance", t)?,
        };
        let initial = req
            .initial
            .as_ref()
            .map(|p| p.to_pose("initial"))
            .transpose()?;
        let noise = match &req.noise {
            None => None,
            Some(n) => {
                let joints_sigma = match &n.joints_sigma {
                    None => None,
                    Some(Sigmas::All(s)) => Some(vec![
                        non_negative("noise.joints_sigma", *s)?;
                        spec.chain.dof()
                    ]),
                    Some(Sigmas::PerJoint(v)) => {
                        if v.len() != spec.chain.dof() {
                            return Err(ApiError::invalid(
                                "noise.joints_sigma",
                                format!(
                                    "has {} values, the robot has {} joints",
                                    v.len(),
                                    spec.chain.dof()
                                ),
                            ));
                        }
                        for (i, s) in v.iter().enumerate() {
                            non_negative(&format!("noise.joints_sigma[{i}]"), *s)?;
                        }
                        Some(v.clone())
                    }
                };
                Some(NoiseModel {
                    joints_sigma,
                    position_sigma: n
                        .position_sigma
                        .map(|s| positive("noise.position_sigma", s))
                        .transpose()?,
                    image_sigma: n
                        .image_sigma
                        .map(|s| positive("noise.image_sigma", s))
                        .transpose()?,
                })
            }
        };
        let robust = match (req.estimator, req.outlier_threshold) {
            (Some(EstimatorDto::Robust), t) => Some(RobustSettings {
                threshold: t.map(|t| positive("outlier_threshold", t)).transpose()?,
            }),
            (_, Some(_)) => {
                return Err(ApiError::invalid(
                    "outlier_threshold",
                    "only the robust estimator takes it (\"estimator\": \"robust\")",
                ))
            }
            (_, None) => None,
        };
        let exclude = req.exclude.clone().unwrap_or_default();
        for (i, x) in exclude.iter().enumerate() {
            if exclude[..i].contains(x) {
                return Err(ApiError::invalid(
                    format!("exclude[{i}]"),
                    format!("point {x} is listed twice"),
                ));
            }
        }
        let named = req.estimator.map(|e| match e {
            EstimatorDto::LeastSquares => NamedEstimator::LeastSquares,
            EstimatorDto::Weighted => NamedEstimator::Weighted,
            EstimatorDto::Robust => NamedEstimator::Robust,
        });
        let estimator = Estimator::for_request(named, noise.is_some()).ok_or_else(|| {
            ApiError::invalid("noise", "the weighted estimator needs a noise model")
        })?;
        let camera_variant = match req.camera_estimator {
            None | Some(CameraEstimatorDto::Reprojection) => CameraVariant::Reprojection,
            Some(CameraEstimatorDto::Depth) => CameraVariant::Depth,
        };
        if req.camera_estimator.is_some() && spec.method != Method::Camera {
            return Err(ApiError::invalid(
                "camera_estimator",
                "only camera sessions take it",
            ));
        }
        let mut velocity = VelocityOptions::default();
        if let Some(v) = &req.velocity {
            if spec.method != Method::Velocity {
                return Err(ApiError::invalid(
                    "velocity",
                    "only velocity sessions take it",
                ));
            }
            velocity.horizon = v.horizon.unwrap_or(velocity.horizon);
            velocity.steps = v.steps.unwrap_or(velocity.steps);
            velocity.alpha = v.alpha.unwrap_or(velocity.alpha);
            velocity.backtracking = v.backtracking.unwrap_or(velocity.backtracking);
            velocity.tolerance = v.tolerance.unwrap_or(velocity.tolerance);
            velocity.max_iterations = v.max_iterations.unwrap_or(velocity.max_iterations);
            velocity
                .validate()
                .map_err(|e| ApiError::from(e).within("velocity"))?;
        }
        let opts = EstimateOptions {
            points: points::Options {
                solver,
                parameterization,
                step,
                armijo: req.armijo.unwrap_or(false),
                stopping: Stopping {
                    max_iterations,
                    tolerance,
                },
                initial,
            },
            estimator,
            noise,
            camera_variant,
            velocity,
            robust,
            exclude,
        };
        session::check_options(spec.method, &opts)?;
        Ok(opts)
    }
}

/// The answer of `POST .../estimate`.
pub fn estimate_out(
    id: String,
    created_at: i64,
    r: &EstimateResult,
    rejections: &[session::Rejection],
) -> EstimateResponse {
    let q = r.quality.as_ref();
    EstimateResponse {
        id,
        created_at: rfc3339(created_at),
        method: r.method.into(),
        solver: r.solver.to_string(),
        parameterization: r.parameterization.to_string(),
        estimator: r.estimator_name().to_string(),
        transform: PoseOut::from(&r.base_from_current),
        points: r.labels.clone(),
        points_used: r.points_used(),
        iterations: r.iterations,
        converged: r.converged,
        residual_rms: q.and_then(|q| finite(q.residual_rms)),
        residuals: q.map(|q| q.residuals.clone()).unwrap_or_default(),
        covariance: q.and_then(|q| matrix6_rows(&q.covariance)),
        std: q.and_then(|q| {
            let ok = q
                .std_position
                .iter()
                .chain(&q.std_rotation)
                .all(|v| v.is_finite());
            ok.then_some(StdDto {
                position: q.std_position,
                rotation: q.std_rotation,
            })
        }),
        condition_number: q.and_then(|q| finite(q.condition_number)),
        camera: r.camera.as_ref().map(|c| CameraReportDto {
            estimator: match c.variant {
                CameraVariant::Reprojection => CameraEstimatorDto::Reprojection,
                CameraVariant::Depth => CameraEstimatorDto::Depth,
            },
            coplanar: c.coplanar,
            ambiguous: c.ambiguous,
            alternative: c.alternative.as_ref().map(|(p, rms)| AlternativeDto {
                transform: PoseOut::from(p),
                residual_rms: *rms,
            }),
            internal: c.internal.as_ref().map(|i| InternalCheckDto {
                transform: PoseOut::from(&i.estimate.base_from_current),
                points_used: i.estimate.points_used,
                residual_rms: i.estimate.quality.residual_rms,
                disagreement: DisagreementDto {
                    position: i.position_disagreement,
                    rotation: i.rotation_disagreement,
                },
            }),
        }),
        velocity: r.velocity.as_ref().map(|v| VelocityDto {
            dt: v.profile.dt,
            linear: v.profile.linear.iter().map(|x| [x.x, x.y, x.z]).collect(),
            angular: v.profile.angular.iter().map(|x| [x.x, x.y, x.z]).collect(),
            horizon: v.options.horizon,
            steps: v.options.steps,
            alpha: v.options.alpha,
            backtracking: v.options.backtracking,
            tolerance: v.options.tolerance,
            max_iterations: v.options.max_iterations,
            final_error: v.final_error,
            underdetermined: v.underdetermined,
        }),
        inliers: r.robust.as_ref().map(|x| x.inliers.clone()),
        outlier_threshold: r.robust.as_ref().map(|x| x.threshold),
        outlier_scale: r.robust.as_ref().and_then(|x| x.scale),
        outliers: r.robust.as_ref().map(|x| {
            x.outliers
                .iter()
                .map(|o| OutlierDto {
                    point: o.point,
                    residual: o.residual,
                    reason: o.reason.clone(),
                })
                .collect()
        }),
        validation: r.validation.map(|v| ValidationDto {
            loo_rms: v.loo_rms,
            worst_point: v.worst_point,
            worst_error: v.worst_error,
        }),
        weakest: r.weakest.map(|w| WeakestDto {
            position: WeakPositionDto {
                direction: w.position.direction.into(),
                std: w.position.std,
            },
            rotation: WeakRotationDto {
                axis: w.rotation.direction.into(),
                std: w.rotation.std,
            },
        }),
        accepted: rejections.is_empty(),
        rejections: rejections_out(rejections),
    }
}

impl From<&Acceptance> for AcceptanceDto {
    fn from(a: &Acceptance) -> Self {
        AcceptanceDto {
            max_residual_rms: a.max_residual_rms,
            max_position_std: a.max_position_std,
            max_rotation_std: a.max_rotation_std,
            max_condition_number: a.max_condition_number,
            min_points: a.min_points.map(|n| n as u64),
        }
    }
}

impl From<&EstimateRecord> for EstimateSummary {
    fn from(r: &EstimateRecord) -> Self {
        let e = &r.estimate;
        EstimateSummary {
            id: r.id.clone(),
            created_at: rfc3339(r.created_at),
            method: e.method.into(),
            solver: e.solver.clone(),
            estimator: e.estimator.clone(),
            transform: PoseOut::from(&e.base_from_current),
            points_used: e.points.len(),
            converged: e.converged,
            residual_rms: e.residual_rms,
            condition_number: e.condition_number,
            accepted: e.accepted,
        }
    }
}

impl From<&ReplanSummaryRecord> for ReplanSummary {
    fn from(r: &ReplanSummaryRecord) -> Self {
        ReplanSummary {
            id: r.id.clone(),
            estimate: r.estimate_id.clone(),
            created_at: rfc3339(r.created_at),
            samples: r.samples,
            dt: r.dt,
            max_position_error: r.max_position_error,
            max_orientation_error: r.max_orientation_error,
        }
    }
}

impl From<ReplanRecord> for ReplanResponse {
    fn from(r: ReplanRecord) -> Self {
        let s = r.summary;
        ReplanResponse {
            id: s.id,
            estimate: s.estimate_id,
            created_at: rfc3339(s.created_at),
            dt: s.dt,
            joints: r.joints,
            max_position_error: s.max_position_error,
            max_orientation_error: s.max_orientation_error,
            position_sigma: r.position_sigma,
            max_position_sigma: r.max_position_sigma,
        }
    }
}

/// A replan request read against the session's robot.
pub struct ReplanInput {
    /// The trajectory planned in E_b.
    pub planned: Planned,
    /// The request member holding it (`trajectory.joints` or
    /// `trajectory.poses`), for errors at a sample.
    pub member: &'static str,
    /// Sample step (s).
    pub dt: f64,
    /// Joints to start from (rad / mm).
    pub seed: Option<Vec<f64>>,
    pub options: replan::ReplanOptions,
}

impl TryFrom<(&ReplanRequest, &Chain)> for ReplanInput {
    type Error = ApiError;

    fn try_from((req, chain): (&ReplanRequest, &Chain)) -> Result<Self, ApiError> {
        let mut opts = replan::ReplanOptions::default();
        if let Some(g) = req.gain {
            if !(g.is_finite() && g >= 0.0) {
                return Err(ApiError::invalid(
                    "gain",
                    "must be a finite number >= 0 (1/s)",
                ));
            }
            opts.gain = g;
        }
        let dt = req.trajectory.dt;
        if !(dt.is_finite() && dt > 0.0 && dt <= MAX_DT) {
            return Err(ApiError::invalid(
                "trajectory.dt",
                format!("must be a number of seconds in (0, {MAX_DT}]"),
            ));
        }
        if let Some(seed) = &req.seed {
            chain.check_joints("seed", seed)?;
        }
        let (planned, member) = match (&req.trajectory.joints, &req.trajectory.poses) {
            (Some(_), Some(_)) => {
                return Err(ApiError::invalid(
                    "trajectory",
                    "give either `joints` or `poses`, not both",
                ))
            }
            (None, None) => {
                return Err(ApiError::invalid("trajectory", "give `joints` or `poses`"))
            }
            (Some(j), None) => {
                if j.is_empty() {
                    return Err(ApiError::invalid(
                        "trajectory.joints",
                        "must hold at least one sample",
                    ));
                }
                if j.len() > plan::MAX_SAMPLES {
                    return Err(ApiError::invalid(
                        "trajectory.joints",
                        format!("at most {} samples", plan::MAX_SAMPLES),
                    ));
                }
                for (k, q) in j.iter().enumerate() {
                    chain.check_joints(&format!("trajectory.joints[{k}]"), q)?;
                }
                (Planned::Joints(j.clone()), "trajectory.joints")
            }
            (None, Some(p)) => {
                if p.is_empty() {
                    return Err(ApiError::invalid(
                        "trajectory.poses",
                        "must hold at least one sample",
                    ));
                }
                if p.len() > plan::MAX_SAMPLES {
                    return Err(ApiError::invalid(
                        "trajectory.poses",
                        format!("at most {} samples", plan::MAX_SAMPLES),
                    ));
                }
                if req.seed.is_none() {
                    return Err(ApiError::invalid(
                        "seed",
                        "is required to replan a path given as poses",
                    ));
                }
                let poses = p
                    .iter()
                    .enumerate()
                    .map(|(k, x)| x.to_pose(&format!("trajectory.poses[{k}]")))
                    .collect::<Result<Vec<_>, _>>()?;
                (Planned::Poses(poses), "trajectory.poses")
            }
        };
        Ok(ReplanInput {
            planned,
            member,
            dt,
            seed: req.seed.clone(),
            options: opts,
        })
    }
}

// ------------------------------------------------- stored models and cameras

impl From<&RobotModel> for StoredRobot {
    fn from(m: &RobotModel) -> Self {
        StoredRobot {
            name: m.name.clone(),
            convention: m.convention.into(),
            joints: m.joints.iter().map(|j| StoredJoint(j.into())).collect(),
            base: m.base.as_ref().map(|p| StoredPose(p.parts())),
            tool: m.tool.as_ref().map(|p| StoredPose(p.parts())),
        }
    }
}

impl From<&StoredRobot> for RobotModel {
    fn from(r: &StoredRobot) -> Self {
        RobotModel {
            name: r.name.clone(),
            convention: r.convention.into(),
            joints: r.joints.iter().map(|j| JointDto::from(&j.0)).collect(),
            base: r.base.map(|p| p.0.into()),
            tool: r.tool.map(|p| p.0.into()),
        }
    }
}

impl From<&CameraDto> for StoredCamera {
    fn from(c: &CameraDto) -> Self {
        StoredCamera {
            focal_length: c.focal_length,
            scale: c.scale,
            principal_point: c.principal_point,
            pose: StoredPose(c.pose.parts()),
        }
    }
}

impl From<&StoredCamera> for CameraDto {
    fn from(c: &StoredCamera) -> Self {
        CameraDto {
            focal_length: c.focal_length,
            scale: c.scale,
            principal_point: c.principal_point,
            pose: c.pose.0.into(),
        }
    }
}

impl From<Counts> for MeasurementCounts {
    fn from(c: Counts) -> Self {
        MeasurementCounts {
            batches: c.batches,
            original: c.original,
            current: c.current,
            pairs: c.pairs as usize,
        }
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;
    use crate::db::Stored;

    /// A stored model or camera is the JSON of its wire type byte for byte
    /// (`GET /v1/sessions/{id}` passes it on as it is), reads back into
    /// the same wire value and into the same domain value.
    #[test]
    fn stored_models_and_cameras_are_written_as_their_wire_types() {
        let model: RobotModel = serde_json::from_value(json!({
            "name": "two-link \"t\"", "convention": "modified",
            "joints": [
                {"type": "revolute", "a": 0.0, "alpha": 0.5, "d": 12.5, "limits": [-1.0, 1.0]},
                {"type": "prismatic", "a": 300.25, "alpha": -std::f64::consts::FRAC_PI_2,
                 "theta": 0.1, "offset": 2.0}],
            "base": {"position": [1.0, 2.0, 3.0], "euler_zyz": [0.1, 0.2, 0.3]},
            "tool": {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 100], [0, 0, 0, 1]]}
        }))
        .unwrap();
        for model in [model, RobotModel::zebra_zero()] {
            let wire = serde_json::to_string(&model).unwrap();
            let stored = Stored::new(&StoredRobot::from(&model)).unwrap();
            assert_eq!(stored.json(), wire);
            let back = stored.get("robot").unwrap();
            assert_eq!(
                serde_json::to_string(&RobotModel::from(&back)).unwrap(),
                wire
            );
            assert_eq!(back.chain().unwrap(), model.to_chain("").unwrap());
        }
        let camera: CameraDto = serde_json::from_value(json!({
            "focal_length": 6.0, "scale": [100.0, 100.5],
            "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}
        }))
        .unwrap();
        let wire = serde_json::to_string(&camera).unwrap();
        let stored = Stored::new(&StoredCamera::from(&camera)).unwrap();
        assert_eq!(stored.json(), wire);
        let back = stored.get("camera").unwrap();
        assert_eq!(
            serde_json::to_string(&CameraDto::from(&back)).unwrap(),
            wire
        );
        assert_eq!(
            back.camera().unwrap(),
            super::super::sessions::camera_of(&camera, "camera").unwrap()
        );
    }
}
