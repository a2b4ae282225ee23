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
use sqlx::Row;

use super::readers::{bad, json, required, Columns, ReadError};
use super::records::{StoredCalibration, StoredCamera, StoredRobot};
use super::writer::{insert_row, Lane};
use super::{Db, Result};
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

/// The columns [`estimate_row`] reads, in its order.
macro_rules! estimate_columns {
    () => {
        "id, session_id, created_at, created_by, request, answer,
    method, solver, parameterization, estimator, base_from_current, points, iterations,
    converged, residual_rms, residuals, covariance, std_position, std_rotation,
    condition_number, accepted, rejections, velocity_dt, velocity_linear, velocity_angular,
    underdetermined, calibration"
    };
}
const ESTIMATE_COLUMNS: &str = estimate_columns!();

/// The session's latest estimate.
const LATEST_ESTIMATE: &str = concat!(
    "SELECT ",
    estimate_columns!(),
    " FROM estimates WHERE session_id = ? ORDER BY seq DESC LIMIT 1"
);

/// The estimate's row, one `?` per column of [`ESTIMATE_COLUMNS`].
static INSERT_ESTIMATE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    let n = ESTIMATE_COLUMNS.split(',').count();
    format!(
        "INSERT INTO estimates ({ESTIMATE_COLUMNS}) VALUES ({})",
        vec!["?"; n].join(", ")
    )
});

fn estimate_row(r: &impl Columns) -> Result<EstimateRecord> {
    let method: String = r.text(6, "method")?;
    let calibration: Option<StoredCalibration> = json("calibration", r.opt_text(26)?)?;
    // every estimate has a T_bb1 but a calibration of the robot or its tool
    let m: Option<[[f64; 4]; 4]> = json("base_from_current", r.opt_text(10)?)?;
    let m = match (m, &calibration) {
        (None, None) => return Err(bad("base_from_current", "missing")),
        (m, _) => m,
    };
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
        converged: r.int(13, "converged")? != 0,
        residual_rms: r.opt_real(14)?,
        residuals: json("residuals", r.opt_text(15)?)?.unwrap_or_default(),
        covariance,
        std_position: json("std_position", r.opt_text(17)?)?,
        std_rotation: json("std_rotation", r.opt_text(18)?)?,
        condition_number: r.opt_real(19)?,
        accepted: r.opt_int(20)?.map(|v| v != 0),
        rejections,
        velocity,
        underdetermined: r.opt_int(25)?.is_some_and(|v| v != 0),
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
macro_rules! summary_columns {
    () => {
        "id, session_id, estimate_id, created_at, dt, samples, max_position_error, \
         max_orientation_error"
    };
}
const SUMMARY_COLUMNS: &str = summary_columns!();

fn summary_row(r: &impl Columns) -> Result<ReplanSummaryRecord> {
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

/// The replans of a session, oldest first.
const REPLANS: &str = concat!(
    "SELECT ",
    summary_columns!(),
    " FROM replans WHERE session_id = ? ORDER BY seq"
);

/// [`Db::replans`] on a `rusqlite` connection.
pub(super) fn replans_on(
    c: &rusqlite::Connection,
    session_id: &str,
) -> std::result::Result<Vec<ReplanSummaryRecord>, ReadError> {
    let mut st = c.prepare_cached(REPLANS)?;
    let mut rows = st.query([session_id])?;
    let mut out = Vec::new();
    while let Some(r) = rows.next()? {
        out.push(summary_row(r)?);
    }
    Ok(out)
}

impl Db {
    /// Stores an estimate.
    pub async fn insert_estimate(&self, e: &EstimateRecord) -> Result<()> {
        let e = e.clone();
        // A short direct job: the caller waits on it (see `writer`).
        self.writer
            .write_direct(Lane::Short, move |c| {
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
                insert_row(
                    c,
                    &INSERT_ESTIMATE,
                    rusqlite::params![
                        e.id,
                        e.session_id,
                        e.created_at,
                        e.created_by,
                        e.request,
                        e.answer,
                        s.method.as_str(),
                        s.solver,
                        s.parameterization,
                        s.estimator,
                        s.base_from_current
                            .as_ref()
                            .map(|p| to_json(&p.matrix_rows())),
                        to_json(&s.points),
                        s.iterations as i64,
                        s.converged as i64,
                        s.residual_rms,
                        to_json(&s.residuals),
                        covariance,
                        s.std_position.as_ref().map(to_json),
                        s.std_rotation.as_ref().map(to_json),
                        s.condition_number,
                        s.accepted.map(i64::from),
                        to_json(&rejections),
                        s.velocity.as_ref().map(|v| v.dt),
                        s.velocity.as_ref().map(|v| to_json(&rows3(&v.linear))),
                        s.velocity.as_ref().map(|v| to_json(&rows3(&v.angular))),
                        s.underdetermined as i64,
                        s.calibration.as_ref().map(to_json),
                    ],
                )
            })
            .await
    }

    /// The session's latest estimate.
    pub async fn latest_estimate(&self, session_id: &str) -> Result<Option<EstimateRecord>> {
        // One indexed row: on the caller's thread (see `readers`).
        let inline = self.inline.read(|c| {
            let mut st = c.prepare_cached(LATEST_ESTIMATE)?;
            let mut rows = st.query([session_id])?;
            Ok(rows.next()?.map(estimate_row).transpose()?)
        });
        if let Some(r) = inline {
            return r;
        }
        let row = sqlx::query(LATEST_ESTIMATE)
            .bind(session_id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(estimate_row).transpose()
    }

    /// The session's estimates, newest first (by insertion order), at most
    /// `limit`.
    pub async fn list_estimates(
        &self,
        session_id: &str,
        limit: i64,
    ) -> Result<Vec<EstimateRecord>> {
        let rows = sqlx::query(&format!(
            "SELECT {ESTIMATE_COLUMNS} FROM estimates
             WHERE session_id = ? ORDER BY seq DESC LIMIT ?"
        ))
        .bind(session_id)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(estimate_row).collect()
    }

    /// One estimate of the session, `None` when `id` is not one of its
    /// estimates (another session's estimate is not found either).
    pub async fn get_estimate(&self, session_id: &str, id: &str) -> Result<Option<EstimateRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {ESTIMATE_COLUMNS} FROM estimates WHERE session_id = ? AND id = ?"
        ))
        .bind(session_id)
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(estimate_row).transpose()
    }

    /// Stores a replan.
    pub async fn insert_replan(&self, r: &ReplanRecord) -> Result<()> {
        let r = r.clone();
        // A short direct job: the caller waits on it (see `writer`).
        self.writer
            .write_direct(Lane::Short, move |c| {
                let s = &r.summary;
                insert_row(
                    c,
                    "INSERT INTO replans (id, session_id, estimate_id, created_at, created_by,
                                          dt, samples, joints, max_position_error,
                                          max_orientation_error, position_sigma,
                                          max_position_sigma)
                     VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    rusqlite::params![
                        s.id,
                        s.session_id,
                        s.estimate_id,
                        s.created_at,
                        r.created_by,
                        s.dt,
                        s.samples as i64,
                        to_json(&r.joints),
                        s.max_position_error,
                        s.max_orientation_error,
                        to_json(&r.position_sigma),
                        r.max_position_sigma,
                    ],
                )
            })
            .await
    }

    /// Replan summaries of a session, oldest first.
    pub async fn replans(&self, session_id: &str) -> Result<Vec<ReplanSummaryRecord>> {
        let rows = sqlx::query(REPLANS)
            .bind(session_id)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(summary_row).collect()
    }

    /// One replan of the session with its samples.
    pub async fn get_replan(&self, session_id: &str, id: &str) -> Result<Option<ReplanRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {SUMMARY_COLUMNS}, created_by, joints, position_sigma, max_position_sigma
             FROM replans WHERE session_id = ? AND id = ?"
        ))
        .bind(session_id)
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.map(|r| {
            Ok(ReplanRecord {
                summary: summary_row(&r)?,
                created_by: r.try_get(8)?,
                joints: required("joints", json("joints", r.try_get(9)?)?)?,
                position_sigma: json("position_sigma", r.try_get(10)?)?.unwrap_or_default(),
                max_position_sigma: r.try_get(11)?,
            })
        })
        .transpose()
    }
}

#[cfg(test)]
mod tests;
