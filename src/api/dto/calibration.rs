//! The answers of estimates that are not a T_bb1 (API.md v1.2 "Calibrating
//! the robot: methods `kinematic` and `tcp`", "Model check"), and the
//! kinds of answer an estimate has: [`EstimateResponse`] and
//! [`EstimateSummary`] are `oneOf` the T_bb1 answer
//! ([`super::TransformEstimate`], unchanged), the robot's calibration
//! ([`RobotCalibrationEstimate`]) and the tool point's
//! ([`ToolCalibrationEstimate`]). The one place the API lists what
//! answers exist.
//!
//! Units: mm and rad.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::trust::{rejections_out, ModelCheckDto, RejectionDto, ValidationDto};
use super::CameraDto;
use super::{rfc3339, MethodDto, RobotModel, TransformEstimate, TransformSummary};
use crate::api::error::ApiError;
use crate::app::sessions::Rendering;
use crate::session::calibration::{
    self as cal, CameraCalibrationResult, KinematicResult, TcpResult,
};
use crate::session::{self, Estimated};

/// RMS and largest of the per-sample residual norms.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
pub struct FitDto {
    /// mm.
    pub rms: f64,
    /// mm.
    pub max: f64,
}

impl From<&cal::Fit> for FitDto {
    fn from(f: &cal::Fit) -> Self {
        FitDto {
            rms: f.rms,
            max: f.max,
        }
    }
}

/// One identified parameter.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ParameterDto {
    /// `joints[i].a`, `.alpha`, `.d` or `.theta`, `.offset`, `.beta`;
    /// `base.position.x|y|z`, `base.rotation.x|y|z`; `tool.position.x|y|z`.
    pub name: String,
    /// In the nominal model (mm or rad; base rotation: the rotation vector
    /// of the nominal model's base).
    pub nominal: f64,
    /// Fitted (base rotation: the rotation vector of the fitted base).
    pub estimated: f64,
    /// Standard deviation (mm or rad; base rotation: of a rotation about
    /// the instrument's axes, `R' = exp([δ]×) R`).
    pub std: f64,
}

/// A refined parameter the data or the model's geometry cannot separate
/// from others, left at nominal.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct UnidentifiableDto {
    pub name: String,
    /// Why, naming what it trades against.
    pub reason: String,
    /// The kept parameters it trades against, largest share first.
    pub partners: Vec<String>,
    /// A redundancy of the model itself (in every configuration), not only
    /// of these samples.
    pub structural: bool,
}

/// A warning: the estimate is made, but an input is questionable.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct WarningDto {
    /// The field it concerns (`robot.joints[3].beta`).
    pub field: String,
    pub reason: String,
}

/// A calibration of the robot (method `kinematic`).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RobotCalibrationEstimate {
    /// Id of the stored estimate.
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    /// `weighted` with `noise.position_sigma` given (every coordinate has
    /// that σ, so the fit is least squares; the covariance and the model
    /// check use the given σ), else `least-squares`.
    pub estimator: String,
    /// The calibrated robot, complete and valid for `POST /v1/robots` as
    /// it is: the fitted joints, its `base` the robot's base frame in the
    /// instrument's frame (so its forward kinematics gives instrument
    /// positions), its `tool` with the fitted position and the nominal
    /// orientation.
    pub robot: RobotModel,
    /// The identified parameters, in the order of the robot's joints,
    /// then base and tool.
    pub parameters: Vec<ParameterDto>,
    /// Refined parameters left at nominal: those the data or the model's
    /// geometry cannot separate (of a redundant pair one is kept).
    pub unidentifiable: Vec<UnidentifiableDto>,
    /// On the samples: the nominal joints, with base and tool fitted as
    /// `refine` allows.
    pub before: FitDto,
    /// On the samples, calibrated.
    pub after: FitDto,
    /// On the validation samples, nominal joints (base and tool as in
    /// `before`); with validation samples only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_before: Option<FitDto>,
    /// On the validation samples, calibrated; with validation samples only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_after: Option<FitDto>,
    /// Labels of the samples fitted, in the order of `residuals`.
    pub points: Vec<i64>,
    pub points_used: usize,
    /// `after.rms` (mm).
    pub residual_rms: f64,
    /// Per sample, `‖predicted − measured‖` (mm).
    pub residuals: Vec<f64>,
    /// Labels of the validation samples, in the order of
    /// `validation_residuals`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_points: Option<Vec<i64>>,
    /// Per validation sample, `‖predicted − measured‖` with the
    /// calibrated robot (mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_residuals: Option<Vec<f64>>,
    /// Over `parameters`, in that order (mm², mm·rad, rad²).
    pub covariance: Vec<Vec<f64>>,
    /// Condition number of the column-scaled identification Jacobian at
    /// the solution.
    pub condition_number: f64,
    /// σ of the instrument the covariance used (mm per coordinate): the
    /// given `noise.position_sigma`, or from the residuals
    /// (`Σ‖r_i‖² / (3N − p)`).
    pub sigma: f64,
    /// Whether `sigma` was given.
    pub sigma_given: bool,
    /// Levenberg–Marquardt linearisations of the final fit.
    pub iterations: usize,
    pub converged: bool,
    /// Leave-one-out prediction error over the samples fitted (the
    /// linearised form, agreeing with refits to first order; mm).
    #[serde(default)]
    pub validation: Option<ValidationDto>,
    /// With `noise` given: the χ² test of the residuals and their pattern
    /// (`pose-dependent`: a kinematic error the model does not hold).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_check: Option<ModelCheckDto>,
    /// Questionable input the estimate was made with (a β on a joint
    /// whose axes are far from parallel in the nominal model).
    pub warnings: Vec<WarningDto>,
    /// Whether the estimate meets the session's acceptance criteria.
    pub accepted: bool,
    /// The criteria it fails.
    pub rejections: Vec<RejectionDto>,
}

/// The tool point found.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ToolPointDto {
    /// In the flange frame (the last joint's; the model's own `tool` is
    /// not applied), mm.
    pub position: [f64; 3],
}

/// Standard deviations of the tool point and the touched point.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ToolStdDto {
    /// Of `tool.position` (mm).
    pub tool: [f64; 3],
    /// Of `point` (mm).
    pub point: [f64; 3],
}

/// The tool point from touches (method `tcp`).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ToolCalibrationEstimate {
    /// Id of the stored estimate.
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    /// `weighted` with `noise.position_sigma` given, else `least-squares`.
    pub estimator: String,
    pub tool: ToolPointDto,
    /// The touched point in E_b (the model's `base` applied), mm.
    pub point: [f64; 3],
    /// Touches used.
    pub points_used: usize,
    /// RMS of `residuals` (mm).
    pub residual_rms: f64,
    /// Per touch, in the order stored, the distance of its tool point from
    /// `point` (mm).
    pub residuals: Vec<f64>,
    pub std: ToolStdDto,
    /// Over [tool.position x, y, z (flange frame); point x, y, z (E_b)]
    /// (mm²).
    pub covariance: Vec<Vec<f64>>,
    /// √(λ_max / λ_min) of the normal matrix.
    pub condition_number: f64,
    /// σ of a touch the covariance used (mm per coordinate): the given
    /// `noise.position_sigma`, or from the residuals.
    pub sigma: f64,
    pub sigma_given: bool,
    /// Leave-one-out over the touches (refits without each; mm);
    /// `worst_point` is the index of the touch in the order stored.
    #[serde(default)]
    pub validation: Option<ValidationDto>,
    /// With `noise` given: the χ² test of the touches' residuals and their
    /// pattern.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_check: Option<ModelCheckDto>,
    pub accepted: bool,
    pub rejections: Vec<RejectionDto>,
}

/// A calibration of fixed cameras (method `camera-calibration`).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CameraCalibrationEstimate {
    /// Id of the stored estimate.
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    /// `weighted` with `noise.image_sigma` given (every coordinate has
    /// that σ; the covariance and the model check use it), else
    /// `least-squares`.
    pub estimator: String,
    /// Sessions created with `camera`: the calibrated camera, complete
    /// and valid as it is in a `camera` session.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraDto>,
    /// Sessions created with `cameras`: every camera, calibrated, in the
    /// order given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cameras: Option<Vec<CameraDto>>,
    /// The marker in the tool frame (mm): fitted when `refine` includes
    /// `marker`, else as given.
    pub marker: [f64; 3],
    /// The estimated parameters, the order of `covariance` and `std`:
    /// `camera.pose.position.x|y|z` (mm, E_b), `camera.pose.rotation.x|y|z`
    /// (rad, a rotation vector of a perturbation in E_b, R' = exp([δ]×) R),
    /// `camera.matrix.fx|fy|cx|cy` (px), `camera.distortion.k1` … (1),
    /// `camera.port.distance` (mm), `camera.port.normal.x|y` (1),
    /// `marker.x|y|z` (mm); `cameras[i].` for sessions created with
    /// `cameras`.
    pub parameters: Vec<String>,
    /// Over `parameters`, in that order.
    pub covariance: Vec<Vec<f64>>,
    /// √ of the covariance's diagonal, per parameter.
    pub std: Vec<f64>,
    /// Labels of the samples fitted, in the order of `residuals`.
    pub points: Vec<i64>,
    /// Samples fitted.
    pub points_used: usize,
    /// √(mean of the residuals' squares) (px).
    pub residual_rms: f64,
    /// Per sample, |observed − projected| (px).
    pub residuals: Vec<f64>,
    /// Per residual, the index of the camera that saw it.
    pub residual_cameras: Vec<usize>,
    /// s_max / s_min of the column-scaled Jacobian at the solution.
    pub condition_number: f64,
    /// σ of an image coordinate the covariance used (px): the given
    /// `noise.image_sigma`, or from the residuals (‖r‖² / (2n − p)).
    pub sigma: f64,
    /// Whether `sigma` was given.
    pub sigma_given: bool,
    /// Image coordinates minus parameters (2n − p).
    pub dof: usize,
    /// Indices of the cameras whose pose was started from the samples
    /// (PnP), having none at creation.
    pub started_from_samples: Vec<usize>,
    /// Levenberg–Marquardt iterations of the final fit.
    pub iterations: usize,
    pub converged: bool,
    /// Leave-one-out prediction error over the samples (the linearised
    /// form; px); `worst_point` is a label.
    #[serde(default)]
    pub validation: Option<ValidationDto>,
    /// With `noise.image_sigma` given: the χ² test of the whitened image
    /// residuals and their pattern (radial: unmodelled distortion; port:
    /// a mis-modelled window; pose-dependent: a marker offset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_check: Option<ModelCheckDto>,
    /// Whether the estimate meets the session's acceptance criteria.
    pub accepted: bool,
    /// The criteria it fails.
    pub rejections: Vec<RejectionDto>,
}

/// An estimate, by what it found: a T_bb1 (methods `internal`, `camera`,
/// `velocity`), the robot's geometry (`kinematic`), its tool point
/// (`tcp`) or fixed cameras (`camera-calibration`). The kinds are told
/// apart by their required members (`transform`, `robot`, `tool`,
/// `marker`).
#[allow(clippy::large_enum_variant)] // one per answer
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum EstimateResponse {
    Transform(TransformEstimate),
    RobotCalibration(RobotCalibrationEstimate),
    ToolCalibration(ToolCalibrationEstimate),
    CameraCalibration(CameraCalibrationEstimate),
}

/// A calibration of the robot in the session's list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RobotCalibrationSummary {
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    pub solver: String,
    pub estimator: String,
    /// Samples fitted.
    pub points_used: usize,
    pub converged: bool,
    /// mm.
    pub residual_rms: Option<f64>,
    pub condition_number: Option<f64>,
    /// Parameters identified, and left at nominal.
    pub identified: usize,
    pub unidentifiable: usize,
    /// On the samples, nominal joints and calibrated.
    pub before: FitDto,
    pub after: FitDto,
    /// On the validation samples, calibrated, when there were some.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_after: Option<FitDto>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<bool>,
}

/// A tool point from touches in the session's list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ToolCalibrationSummary {
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    pub solver: String,
    pub estimator: String,
    /// Touches used.
    pub points_used: usize,
    pub converged: bool,
    pub residual_rms: Option<f64>,
    pub condition_number: Option<f64>,
    pub tool: ToolPointDto,
    /// The touched point in E_b (mm).
    pub point: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<bool>,
}

/// A calibration of cameras in the session's list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CameraCalibrationSummary {
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    pub solver: String,
    pub estimator: String,
    /// Samples fitted.
    pub points_used: usize,
    pub converged: bool,
    /// px.
    pub residual_rms: Option<f64>,
    pub condition_number: Option<f64>,
    /// Sessions created with `camera`: the calibrated camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraDto>,
    /// Sessions created with `cameras`: the calibrated cameras.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cameras: Option<Vec<CameraDto>>,
    /// The marker in the tool frame (mm).
    pub marker: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<bool>,
}

/// An estimate in the session's list, by kind (as [`EstimateResponse`]):
/// what it is and how good, without residuals and covariance.
#[allow(clippy::large_enum_variant)] // one per item of a list
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum EstimateSummary {
    Transform(TransformSummary),
    RobotCalibration(RobotCalibrationSummary),
    ToolCalibration(ToolCalibrationSummary),
    CameraCalibration(CameraCalibrationSummary),
}

impl EstimateSummary {
    /// The summary of a stored estimate, or an error for a record that
    /// has neither a T_bb1 nor a calibration.
    pub fn of(r: &crate::db::EstimateRecord) -> Result<Self, ApiError> {
        use crate::db::StoredCalibration as C;
        let e = &r.estimate;
        let head = (
            r.id.clone(),
            rfc3339(r.created_at),
            MethodDto::from(e.method),
            e.solver.clone(),
            e.estimator.clone(),
        );
        Ok(match (&e.base_from_current, &e.calibration) {
            (Some(t), _) => EstimateSummary::Transform(TransformSummary::of(r, t)),
            (
                None,
                Some(C::Kinematic {
                    identified,
                    unidentifiable,
                    before,
                    after,
                    validation_after,
                    ..
                }),
            ) => {
                let fit = |f: &[f64; 2]| FitDto {
                    rms: f[0],
                    max: f[1],
                };
                EstimateSummary::RobotCalibration(RobotCalibrationSummary {
                    id: head.0,
                    created_at: head.1,
                    method: head.2,
                    solver: head.3,
                    estimator: head.4,
                    points_used: e.points.len(),
                    converged: e.converged,
                    residual_rms: e.residual_rms,
                    condition_number: e.condition_number,
                    identified: *identified,
                    unidentifiable: *unidentifiable,
                    before: fit(before),
                    after: fit(after),
                    validation_after: validation_after.as_ref().map(fit),
                    accepted: e.accepted,
                })
            }
            (
                None,
                Some(C::Tcp {
                    tool_position,
                    point,
                    ..
                }),
            ) => EstimateSummary::ToolCalibration(ToolCalibrationSummary {
                id: head.0,
                created_at: head.1,
                method: head.2,
                solver: head.3,
                estimator: head.4,
                points_used: e.points.len(),
                converged: e.converged,
                residual_rms: e.residual_rms,
                condition_number: e.condition_number,
                tool: ToolPointDto {
                    position: *tool_position,
                },
                point: *point,
                accepted: e.accepted,
            }),
            (
                None,
                Some(C::Cameras {
                    cameras,
                    several,
                    marker,
                    ..
                }),
            ) => {
                let list: Vec<CameraDto> = cameras.iter().map(CameraDto::from).collect();
                let (camera, cameras) = one_or_list(list, *several);
                EstimateSummary::CameraCalibration(CameraCalibrationSummary {
                    id: head.0,
                    created_at: head.1,
                    method: head.2,
                    solver: head.3,
                    estimator: head.4,
                    points_used: e.points.len(),
                    converged: e.converged,
                    residual_rms: e.residual_rms,
                    condition_number: e.condition_number,
                    camera,
                    cameras,
                    marker: *marker,
                    accepted: e.accepted,
                })
            }
            (None, None) => {
                return Err(ApiError::Internal(format!(
                    "stored estimate {} has neither a T_bb1 nor a calibration",
                    r.id
                )))
            }
        })
    }
}

fn rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

fn validation_of(v: &Option<session::ValidationReport>) -> Option<ValidationDto> {
    v.map(|v| ValidationDto {
        loo_rms: v.loo_rms,
        worst_point: v.worst_point,
        worst_error: v.worst_error,
    })
}

/// The answer of a robot calibration.
pub fn robot_calibration_out(
    at: &Rendering<'_>,
    k: &KinematicResult,
    rejections: &[session::Rejection],
) -> RobotCalibrationEstimate {
    let f = &k.fit;
    let has_validation = !k.validation_labels.is_empty();
    RobotCalibrationEstimate {
        id: at.id.to_string(),
        created_at: rfc3339(at.created_at),
        method: MethodDto(session::Method::Kinematic),
        estimator: k.estimator.as_str().to_string(),
        robot: RobotModel::from(&crate::db::StoredRobot::of_chain(at.robot_name, &f.robot)),
        parameters: f
            .parameters
            .iter()
            .map(|p| ParameterDto {
                name: p.name.clone(),
                nominal: p.nominal,
                estimated: p.estimated,
                std: p.std,
            })
            .collect(),
        unidentifiable: f
            .unidentifiable
            .iter()
            .map(|u| UnidentifiableDto {
                name: u.name.clone(),
                reason: u.reason.clone(),
                partners: u.partners.clone(),
                structural: u.structural,
            })
            .collect(),
        before: (&f.before).into(),
        after: (&f.after).into(),
        validation_before: f.validation_before.as_ref().map(FitDto::from),
        validation_after: f.validation_after.as_ref().map(FitDto::from),
        points: k.labels.clone(),
        points_used: k.labels.len(),
        residual_rms: f.after.rms,
        residuals: f.residuals.clone(),
        validation_points: has_validation.then(|| k.validation_labels.clone()),
        validation_residuals: has_validation.then(|| f.validation_residuals.clone()),
        covariance: rows(&f.covariance),
        condition_number: f.condition_number,
        sigma: f.sigma,
        sigma_given: f.sigma_given,
        iterations: f.iterations,
        converged: true,
        validation: validation_of(&k.validation),
        model_check: k.model_check.as_ref().map(ModelCheckDto::from),
        warnings: f
            .warnings
            .iter()
            .map(|w| WarningDto {
                field: super::super::error::join_field("robot", &w.field),
                reason: w.reason.clone(),
            })
            .collect(),
        accepted: rejections.is_empty(),
        rejections: rejections_out(rejections),
    }
}

/// The answer of a tool point from touches.
pub fn tool_calibration_out(
    at: &Rendering<'_>,
    t: &TcpResult,
    rejections: &[session::Rejection],
) -> ToolCalibrationEstimate {
    let f = &t.fit;
    ToolCalibrationEstimate {
        id: at.id.to_string(),
        created_at: rfc3339(at.created_at),
        method: MethodDto(session::Method::Tcp),
        estimator: t.estimator.as_str().to_string(),
        tool: ToolPointDto {
            position: f.tool_position.into(),
        },
        point: f.point.into(),
        points_used: f.residuals.len(),
        residual_rms: f.residual_rms,
        residuals: f.residuals.clone(),
        std: ToolStdDto {
            tool: [f.std[0], f.std[1], f.std[2]],
            point: [f.std[3], f.std[4], f.std[5]],
        },
        covariance: (0..6)
            .map(|i| (0..6).map(|j| f.covariance[(i, j)]).collect())
            .collect(),
        condition_number: f.condition_number,
        sigma: f.sigma,
        sigma_given: f.sigma_given,
        validation: validation_of(&t.validation),
        model_check: t.model_check.as_ref().map(ModelCheckDto::from),
        accepted: rejections.is_empty(),
        rejections: rejections_out(rejections),
    }
}

/// `camera` (a session created with one) or `cameras`.
fn one_or_list(list: Vec<CameraDto>, several: bool) -> (Option<CameraDto>, Option<Vec<CameraDto>>) {
    if several {
        (None, Some(list))
    } else {
        (list.into_iter().next(), None)
    }
}

/// The answer of a camera calibration.
pub fn camera_calibration_out(
    at: &Rendering<'_>,
    c: &CameraCalibrationResult,
    rejections: &[session::Rejection],
) -> CameraCalibrationEstimate {
    let f = &c.fit;
    let list: Vec<CameraDto> = c.cameras.iter().map(CameraDto::of).collect();
    let (camera, cameras) = one_or_list(list, c.several);
    CameraCalibrationEstimate {
        id: at.id.to_string(),
        created_at: rfc3339(at.created_at),
        method: MethodDto(session::Method::CameraCalibration),
        estimator: c.estimator.as_str().to_string(),
        camera,
        cameras,
        marker: f.marker_in_tool.into(),
        parameters: f.parameters.clone(),
        covariance: rows(&f.covariance),
        std: f.std.clone(),
        points: c.labels.clone(),
        points_used: f.residuals.len(),
        residual_rms: f.residual_rms,
        residuals: f.residuals.clone(),
        residual_cameras: f.residual_cameras.clone(),
        condition_number: f.condition_number,
        sigma: f.sigma,
        sigma_given: !f.sigma_estimated,
        dof: f.dof,
        started_from_samples: f.started_poses.clone(),
        iterations: f.iterations,
        converged: f.converged,
        validation: validation_of(&c.validation),
        model_check: f.model_check.as_ref().map(ModelCheckDto::from),
        accepted: rejections.is_empty(),
        rejections: rejections_out(rejections),
    }
}

/// The JSON answer of `POST .../estimate`, by the estimate's kind.
pub fn estimate_json(
    at: &Rendering<'_>,
    r: &Estimated,
    rejections: &[session::Rejection],
) -> crate::app::Result<String> {
    match r {
        Estimated::Transform(r) => crate::app::sessions::json(&super::estimate_out(
            at.id.to_string(),
            at.created_at,
            r,
            rejections,
        )),
        Estimated::Kinematic(k) => {
            crate::app::sessions::json(&robot_calibration_out(at, k, rejections))
        }
        Estimated::Tcp(t) => crate::app::sessions::json(&tool_calibration_out(at, t, rejections)),
        Estimated::Cameras(c) => {
            crate::app::sessions::json(&camera_calibration_out(at, c, rejections))
        }
    }
}
