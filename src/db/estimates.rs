//! Estimates and replans as domain records (migration 0005): every value
//! the service computes with has its own column, in SPEC's units, and is
//! read back into session and core types ([`Pose`], [`Matrix6`],
//! [`VelocityProfile`], [`Rejection`]). Nothing here knows the API's DTOs.
//!
//! An estimate also keeps `answer`, the JSON its `POST .../estimate` was
//! answered with, because API.md promises `GET .../estimates/{id}` returns
//! it "exactly as it was answered": a cache of the rendering, stored and
//! served as bytes, never parsed. A change of the wire format changes what
//! new answers look like; it never changes how a stored estimate is read.

use nalgebra::{Matrix3, Matrix6, Vector3};

use super::records::{StoredCalibration, StoredCamera, StoredRobot};
use super::rows::{bad, json, required, Columns};
use super::Result;
use crate::core::calib::velocity::VelocityProfile;
use crate::core::pose::Pose;
use crate::session::advice::Latest;
use crate::session::replan::ChosenEstimate;
use crate::session::{self, Estimated, Method, Rejection};

/// What an estimate found, as stored: what ran, T_bb1 (or, for a
/// calibration of the robot or its tool, what it found instead) and its
/// quality, and the session's verdict. `None` members are values the
/// estimate does not have (an underdetermined fit has no covariance; a
/// non-finite value is stored as none).
#[derive(Debug, Clone, PartialEq)]
pub struct StoredEstimate {
    pub method: Method,
    /// Wire names of what really ran.
    pub solver: String,
    pub parameterization: String,
    pub estimator: String,
    /// T_bb1 (`p_b = base_from_current * p_b1`, mm); `None` for a
    /// calibration of the robot or its tool.
    pub base_from_current: Option<Pose>,
    /// Labels of the points fitted, in the order of `residuals`.
    pub points: Vec<i64>,
    pub iterations: usize,
    pub converged: bool,
    /// mm (px for camera sessions).
    pub residual_rms: Option<f64>,
    pub residuals: Vec<f64>,
    /// Over [position mm; rotation rad], left perturbation.
    pub covariance: Option<Matrix6<f64>>,
    /// mm.
    pub std_position: Option<[f64; 3]>,
    /// rad.
    pub std_rotation: Option<[f64; 3]>,
    pub condition_number: Option<f64>,
    /// Whether it met the session's acceptance criteria; `None` for an
    /// estimate stored before criteria existed (it counts as accepted).
    pub accepted: Option<bool>,
    /// The criteria it failed.
    pub rejections: Vec<Rejection>,
    /// Velocity estimates: the velocity profile.
    pub velocity: Option<VelocityProfile>,
    /// Velocity estimates: the points did not determine the pose.
    pub underdetermined: bool,
    /// A calibration of the robot or its tool: what it found.
    pub calibration: Option<StoredCalibration>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn finite3(v: [f64; 3]) -> Option<[f64; 3]> {
    v.iter().all(|x| x.is_finite()).then_some(v)
}

impl StoredEstimate {
    /// The record of an estimate judged by the session's criteria;
    /// `robot_name` names a calibrated robot.
    pub fn of(r: &Estimated, rejections: &[Rejection], robot_name: &str) -> StoredEstimate {
        let verdict = |mut e: StoredEstimate| {
            e.accepted = Some(rejections.is_empty());
            e.rejections = rejections.to_vec();
            e
        };
        let fit = |v: &session::calibration::Fit| [v.rms, v.max];
        match r {
            Estimated::Transform(r) => {
                let q = r.quality.as_ref();
                // Both std vectors, or neither (as the answer shows them).
                let std = q.filter(|q| {
                    finite3(q.std_position).is_some() && finite3(q.std_rotation).is_some()
                });
                verdict(StoredEstimate {
                    method: r.method,
                    solver: r.solver.to_string(),
                    parameterization: r.parameterization.to_string(),
                    estimator: r.estimator_name().to_string(),
                    base_from_current: Some(r.base_from_current),
                    points: r.labels.clone(),
                    iterations: r.iterations,
                    converged: r.converged,
                    residual_rms: q.and_then(|q| finite(q.residual_rms)),
                    residuals: q.map(|q| q.residuals.clone()).unwrap_or_default(),
                    covariance: q
                        .map(|q| q.covariance)
                        .filter(|c| c.iter().all(|v| v.is_finite())),
                    std_position: std.map(|q| q.std_position),
                    std_rotation: std.map(|q| q.std_rotation),
                    condition_number: q.and_then(|q| finite(q.condition_number)),
                    accepted: None,
                    rejections: Vec::new(),
                    velocity: r.velocity.as_ref().map(|v| v.profile.clone()),
                    underdetermined: r.velocity.as_ref().is_some_and(|v| v.underdetermined),
                    calibration: None,
                })
            }
            Estimated::Kinematic(k) => {
                let f = &k.fit;
                verdict(StoredEstimate {
                    method: Method::Kinematic,
                    solver: KINEMATIC_SOLVER.to_string(),
                    parameterization: "none".to_string(),
                    estimator: k.estimator.as_str().to_string(),
                    base_from_current: None,
                    points: k.labels.clone(),
                    iterations: f.iterations,
                    converged: true,
                    residual_rms: finite(f.after.rms),
                    residuals: f.residuals.clone(),
                    covariance: None,
                    std_position: None,
                    std_rotation: None,
                    condition_number: finite(f.condition_number),
                    accepted: None,
                    rejections: Vec::new(),
                    velocity: None,
                    underdetermined: false,
                    calibration: Some(StoredCalibration::Kinematic {
                        robot: StoredRobot::of_chain(robot_name, &f.robot),
                        sigma: f.sigma,
                        sigma_given: f.sigma_given,
                        identified: f.parameters.len(),
                        unidentifiable: f.unidentifiable.len(),
                        before: fit(&f.before),
                        after: fit(&f.after),
                        validation_after: f.validation_after.as_ref().map(fit),
                    }),
                })
            }
            Estimated::Cameras(c) => {
                let f = &c.fit;
                verdict(StoredEstimate {
                    method: Method::CameraCalibration,
                    solver: CAMERA_CALIBRATION_SOLVER.to_string(),
                    parameterization: "rotation-vector".to_string(),
                    estimator: c.estimator.as_str().to_string(),
                    base_from_current: None,
                    points: c.labels.clone(),
                    iterations: f.iterations,
                    converged: f.converged,
                    residual_rms: finite(f.residual_rms),
                    residuals: f.residuals.clone(),
                    covariance: None,
                    std_position: None,
                    std_rotation: None,
                    condition_number: finite(f.condition_number),
                    accepted: None,
                    rejections: Vec::new(),
                    velocity: None,
                    underdetermined: false,
                    calibration: Some(StoredCalibration::Cameras {
                        cameras: c.cameras.iter().map(StoredCamera::of).collect(),
                        several: c.several,
                        marker: f.marker_in_tool.into(),
                        parameters: f.parameters.clone(),
                        sigma: f.sigma,
                        sigma_given: !f.sigma_estimated,
                    }),
                })
            }
            Estimated::Tcp(t) => {
                let f = &t.fit;
                verdict(StoredEstimate {
                    method: Method::Tcp,
                    solver: TCP_SOLVER.to_string(),
                    parameterization: "none".to_string(),
                    estimator: t.estimator.as_str().to_string(),
                    base_from_current: None,
                    points: vec![0; f.residuals.len()],
                    iterations: 1,
                    converged: true,
                    residual_rms: finite(f.residual_rms),
                    residuals: f.residuals.clone(),
                    covariance: None,
                    std_position: None,
                    std_rotation: None,
                    condition_number: finite(f.condition_number),
                    accepted: None,
                    rejections: Vec::new(),
                    velocity: None,
                    underdetermined: false,
                    calibration: Some(StoredCalibration::Tcp {
                        tool_position: f.tool_position.into(),
                        point: f.point.into(),
                        sigma: f.sigma,
                        sigma_given: f.sigma_given,
                    }),
                })
            }
        }
    }

    /// Whether the estimate may drive motion without `force`.
    pub fn is_accepted(&self) -> bool {
        self.accepted.unwrap_or(true)
    }

    /// T_bb1, or the refusal of `what` (`replanning`, `an export`) for
    /// a calibration of the robot or its tool.
    pub fn transform(&self, id: &str, what: &'static str) -> session::Result<Pose> {
        self.base_from_current
            .ok_or_else(|| session::Error::NotATransform {
                id: id.to_string(),
                method: self.method.as_str(),
                what,
            })
    }

    /// What replanning needs of this estimate; refused for a calibration
    /// of the robot or its tool.
    pub fn chosen(&self, id: &str) -> session::Result<ChosenEstimate> {
        Ok(ChosenEstimate {
            id: id.to_string(),
            accepted: self.is_accepted(),
            base_from_current: self.transform(id, "replanning")?,
            velocity: self.velocity.clone(),
            underdetermined: self.underdetermined,
            covariance: self.covariance,
        })
    }

    /// What advice stands on: T_bb1 with the points it was fitted on, or
    /// the calibrated robot with its σ and samples.
    pub fn latest(&self, id: &str) -> session::Result<Latest> {
        if let Some(pose) = self.base_from_current {
            return Ok(Latest::Transform {
                base_from_current: pose,
                labels: self.points.clone(),
            });
        }
        match &self.calibration {
            Some(StoredCalibration::Kinematic { robot, sigma, .. }) => Ok(Latest::Robot {
                robot: robot.chain().map_err(session::Error::Core)?,
                sigma: *sigma,
                labels: self.points.clone(),
            }),
            _ => Err(session::Error::NotATransform {
                id: id.to_string(),
                method: self.method.as_str(),
                what: "advice",
            }),
        }
    }
}

/// The solver a kinematic estimate records.
pub const KINEMATIC_SOLVER: &str = "levenberg-marquardt";
/// The solver a tcp estimate records (linear least squares).
pub const TCP_SOLVER: &str = "linear-least-squares";

/// What fits a camera calibration.
pub const CAMERA_CALIBRATION_SOLVER: &str = "levenberg-marquardt";

/// A stored estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateRecord {
    pub id: String,
    pub session_id: String,
    pub created_at: i64,
    /// Id of the token that stored it.
    pub created_by: Option<String>,
    /// The options as given (JSON), for the record; never read back.
    pub request: String,
    /// The JSON answered (see the module docs): served as bytes, never
    /// parsed.
    pub answer: String,
    pub estimate: StoredEstimate,
}

/// A stored replan without its samples (what a session lists).
#[derive(Debug, Clone, PartialEq)]
pub struct ReplanSummaryRecord {
    pub id: String,
    pub session_id: String,
    /// The estimate it used.
    pub estimate_id: String,
    pub created_at: i64,
    /// Sample step (s).
    pub dt: f64,
    /// Number of samples.
    pub samples: usize,
    /// mm.
    pub max_position_error: f64,
    /// rad.
    pub max_orientation_error: f64,
}

/// A stored replan.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplanRecord {
    pub summary: ReplanSummaryRecord,
    /// Id of the token that stored it (not read back).
    pub created_by: Option<String>,
    /// Joint samples for the robot at E_b1 (rad / mm).
    pub joints: Vec<Vec<f64>>,
    /// Per sample (mm); empty when the estimate had no covariance.
    pub position_sigma: Vec<f64>,
    pub max_position_sigma: Option<f64>,
}

fn to_json<T: serde::Serialize>(v: &T) -> String {
    // Vectors of numbers and plain records always serialise.
    serde_json::to_string(v).unwrap_or_default()
}

fn rows3(v: &[Vector3<f64>]) -> Vec<[f64; 3]> {
    v.iter().map(|x| [x.x, x.y, x.z]).collect()
}

fn vectors(v: Vec<[f64; 3]>) -> Vec<Vector3<f64>> {
    v.into_iter().map(Vector3::from).collect()
}

/// A rejection as stored (the member names of migration 0005).
#[derive(serde::Serialize, serde::Deserialize)]
struct RejectionRow {
    criterion: String,
    limit: f64,
    value: Option<f64>,
    /// Added with the model check (migration 0008's release); absent in
    /// older rows and for the criteria that are only a number.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
}

/// The columns [`estimate_row`] reads, in its order (also the order of
/// [`EstimateValues`]).
pub(crate) const ESTIMATE_COLUMNS: &str = "id, session_id, created_at, created_by, request, answer,
    method, solver, parameterization, estimator, base_from_current, points, iterations,
    converged, residual_rms, residuals, covariance, std_position, std_rotation,
    condition_number, accepted, rejections, velocity_dt, velocity_linear, velocity_angular,
    underdetermined, calibration";

/// An estimate's columns as they are written, in the order of
/// [`ESTIMATE_COLUMNS`]: vectors and matrices as JSON text, flags as
/// booleans (SQLite stores them as 0/1).
pub(crate) struct EstimateValues {
    pub id: String,
    pub session_id: String,
    pub created_at: i64,
    pub created_by: Option<String>,
    pub request: String,
    pub answer: String,
    pub method: &'static str,
    pub solver: String,
    pub parameterization: String,
    pub estimator: String,
    pub base_from_current: Option<String>,
    pub points: String,
    pub iterations: i64,
    pub converged: bool,
    pub residual_rms: Option<f64>,
    pub residuals: String,
    pub covariance: Option<String>,
    pub std_position: Option<String>,
    pub std_rotation: Option<String>,
    pub condition_number: Option<f64>,
    pub accepted: Option<bool>,
    pub rejections: String,
    pub velocity_dt: Option<f64>,
    pub velocity_linear: Option<String>,
    pub velocity_angular: Option<String>,
    pub underdetermined: bool,
    pub calibration: Option<String>,
}

impl EstimateValues {
    /// The columns of `e`.
    pub(crate) fn of(e: &EstimateRecord) -> EstimateValues {
        let s = &e.estimate;
        let rejections: Vec<RejectionRow> = s
            .rejections
            .iter()
            .map(|x| RejectionRow {
                criterion: x.criterion.to_string(),
                limit: x.limit,
                value: x.value,
                reason: x.reason.clone(),
            })
            .collect();
        let covariance = s.covariance.as_ref().map(|c| {
            to_json(
                &(0..6)
                    .map(|i| (0..6).map(|j| c[(i, j)]).collect::<Vec<_>>())
                    .collect::<Vec<_>>(),
            )
        });
        EstimateValues {
            id: e.id.clone(),
            session_id: e.session_id.clone(),
            created_at: e.created_at,
            created_by: e.created_by.clone(),
            request: e.request.clone(),
            answer: e.answer.clone(),
            method: s.method.as_str(),
            solver: s.solver.clone(),
            parameterization: s.parameterization.clone(),
            estimator: s.estimator.clone(),
            base_from_current: s
                .base_from_current
                .as_ref()
                .map(|p| to_json(&p.matrix_rows())),
            points: to_json(&s.points),
            iterations: s.iterations as i64,
            converged: s.converged,
            residual_rms: s.residual_rms,
            residuals: to_json(&s.residuals),
            covariance,
            std_position: s.std_position.as_ref().map(to_json),
            std_rotation: s.std_rotation.as_ref().map(to_json),
            condition_number: s.condition_number,
            accepted: s.accepted,
            rejections: to_json(&rejections),
            velocity_dt: s.velocity.as_ref().map(|v| v.dt),
            velocity_linear: s.velocity.as_ref().map(|v| to_json(&rows3(&v.linear))),
            velocity_angular: s.velocity.as_ref().map(|v| to_json(&rows3(&v.angular))),
            underdetermined: s.underdetermined,
            calibration: s.calibration.as_ref().map(to_json),
        }
    }
}

/// A replan's columns as they are written: its samples and sigmas as JSON
/// text.
pub(crate) struct ReplanValues {
    pub joints: String,
    pub position_sigma: String,
}

impl ReplanValues {
    pub(crate) fn of(r: &ReplanRecord) -> ReplanValues {
        ReplanValues {
            joints: to_json(&r.joints),
            position_sigma: to_json(&r.position_sigma),
        }
    }
}

/// The replan columns read after [`SUMMARY_COLUMNS`] for a whole replan
/// ([`replan_row`]).
pub(crate) const REPLAN_DETAIL_COLUMNS: &str =
    "created_by, joints, position_sigma, max_position_sigma";

/// A whole replan: [`SUMMARY_COLUMNS`], then [`REPLAN_DETAIL_COLUMNS`].
pub(crate) fn replan_row(r: &impl Columns) -> Result<ReplanRecord> {
    Ok(ReplanRecord {
        summary: summary_row(r)?,
        created_by: r.opt_text(8)?,
        joints: required("joints", json("joints", r.opt_text(9)?)?)?,
        position_sigma: json("position_sigma", r.opt_text(10)?)?.unwrap_or_default(),
        max_position_sigma: r.opt_real(11)?,
    })
}

pub(crate) fn estimate_row(r: &impl Columns) -> Result<EstimateRecord> {
    let method: String = r.text(6, "method")?;
    let calibration: Option<StoredCalibration> = json("calibration", r.opt_text(26)?)?;
    // every estimate has a T_bb1 but a calibration of the robot or its tool
    let m: Option<[[f64; 4]; 4]> = json("base_from_current", r.opt_text(10)?)?;
    if m.is_none() && calibration.is_none() {
        return Err(bad("base_from_current", "missing"));
    }
    let rejections: Vec<RejectionRow> = json("rejections", r.opt_text(21)?)?.unwrap_or_default();
    let rejections = rejections
        .into_iter()
        .map(|x| {
            Ok(Rejection {
                criterion: session::acceptance::criterion(&x.criterion)
                    .ok_or_else(|| bad("rejections", format!("criterion {:?}", x.criterion)))?,
                limit: x.limit,
                value: x.value,
                reason: x.reason,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let covariance: Option<Vec<Vec<f64>>> = json("covariance", r.opt_text(16)?)?;
    let covariance = match covariance {
        None => None,
        Some(rows) if rows.len() == 6 && rows.iter().all(|x| x.len() == 6) => {
            Some(Matrix6::from_fn(|i, j| rows[i][j]))
        }
        Some(_) => return Err(bad("covariance", "not 6x6")),
    };
    let velocity = match r.opt_real(22)? {
        None => None,
        Some(dt) => Some(VelocityProfile {
            dt,
            linear: vectors(required(
                "velocity_linear",
                json("velocity_linear", r.opt_text(23)?)?,
            )?),
            angular: vectors(required(
                "velocity_angular",
                json("velocity_angular", r.opt_text(24)?)?,
            )?),
        }),
    };
    let estimate = StoredEstimate {
        method: Method::parse(&method).ok_or_else(|| bad("method", &method))?,
        solver: r.text(7, "solver")?,
        parameterization: r.text(8, "parameterization")?,
        estimator: r.text(9, "estimator")?,
        base_from_current: m.map(|m| {
            Pose::new(
                Matrix3::from_fn(|i, j| m[i][j]),
                Vector3::new(m[0][3], m[1][3], m[2][3]),
            )
        }),
        points: json("points", r.opt_text(11)?)?.unwrap_or_default(),
        iterations: r.int(12, "iterations")? as usize,
        converged: r.flag(13, "converged")?,
        residual_rms: r.opt_real(14)?,
        residuals: json("residuals", r.opt_text(15)?)?.unwrap_or_default(),
        covariance,
        std_position: json("std_position", r.opt_text(17)?)?,
        std_rotation: json("std_rotation", r.opt_text(18)?)?,
        condition_number: r.opt_real(19)?,
        accepted: r.opt_bool(20)?,
        rejections,
        velocity,
        underdetermined: r.opt_bool(25)?.unwrap_or(false),
        calibration,
    };
    Ok(EstimateRecord {
        id: r.text(0, "id")?,
        session_id: r.text(1, "session_id")?,
        created_at: r.int(2, "created_at")?,
        created_by: r.opt_text(3)?,
        request: r.text(4, "request")?,
        answer: r.text(5, "answer")?,
        estimate,
    })
}

/// The columns [`summary_row`] reads, in its order.
pub(crate) const SUMMARY_COLUMNS: &str =
    "id, session_id, estimate_id, created_at, dt, samples, max_position_error, max_orientation_error";

pub(crate) fn summary_row(r: &impl Columns) -> Result<ReplanSummaryRecord> {
    Ok(ReplanSummaryRecord {
        id: r.text(0, "id")?,
        session_id: r.text(1, "session_id")?,
        estimate_id: r.text(2, "estimate_id")?,
        created_at: r.int(3, "created_at")?,
        dt: r.real(4, "dt")?,
        samples: r.int(5, "samples")? as usize,
        max_position_error: r.real(6, "max_position_error")?,
        max_orientation_error: r.real(7, "max_orientation_error")?,
    })
}
