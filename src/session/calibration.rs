//! What an estimate finds, by kind: a T_bb1 (methods `internal`, `camera`,
//! `velocity`), the robot's own geometry (method `kinematic`), or its tool
//! point (method `tcp`), with how good each is.
//!
//! The core's results are re-exported here so that the layers above name
//! the product's words, not the core's modules.
//!
//! Units: mm and rad.

pub use crate::core::calib::camera::CameraCalibration as CameraFit;
pub use crate::core::calib::kinematic::{
    Estimate as RobotFit, Fit, ParameterEstimate, Unidentifiable, Warning,
};
pub use crate::core::calib::model_check::{Explained, ModelCheck, Pattern};
pub use crate::core::calib::tcp::TcpEstimate as ToolFit;
pub use crate::core::chain::identification::Parameter;

use super::acceptance::{Judged, Measured};
use super::estimate::{EstimateResult, Estimator, ValidationReport};
use super::Method;

/// An estimate of any kind.
#[allow(clippy::large_enum_variant)] // one per request
#[derive(Debug, Clone)]
pub enum Estimated {
    /// T_bb1.
    Transform(EstimateResult),
    /// The robot's geometry (`kinematic`).
    Kinematic(KinematicResult),
    /// The tool point from touches (`tcp`).
    Tcp(TcpResult),
    /// The cameras (and the marker) from a robot holding a marker
    /// (`camera-calibration`).
    Cameras(CameraCalibrationResult),
}

impl Estimated {
    /// The method that made it.
    pub fn method(&self) -> Method {
        match self {
            Estimated::Transform(r) => r.method,
            Estimated::Kinematic(_) => Method::Kinematic,
            Estimated::Tcp(_) => Method::Tcp,
            Estimated::Cameras(_) => Method::CameraCalibration,
        }
    }

    fn judged(&self) -> &dyn Judged {
        match self {
            Estimated::Transform(r) => r,
            Estimated::Kinematic(r) => r,
            Estimated::Tcp(r) => r,
            Estimated::Cameras(r) => r,
        }
    }
}

impl Judged for Estimated {
    fn residual_rms(&self) -> Option<f64> {
        self.judged().residual_rms()
    }
    fn max_length_std(&self) -> Measured {
        self.judged().max_length_std()
    }
    fn max_angle_std(&self) -> Measured {
        self.judged().max_angle_std()
    }
    fn condition_number(&self) -> Option<f64> {
        self.judged().condition_number()
    }
    fn points_used(&self) -> usize {
        self.judged().points_used()
    }
    fn model_check(&self) -> Option<(f64, String)> {
        self.judged().model_check()
    }
}

/// A calibration of the robot (method `kinematic`).
#[derive(Debug, Clone)]
pub struct KinematicResult {
    /// The fit: the calibrated robot (its base the robot base in the
    /// instrument's frame), the parameters, what the data cannot
    /// identify, before/after, covariance, leave-one-out.
    pub fit: RobotFit,
    /// The labels of the samples fitted, in the order of the residuals.
    pub labels: Vec<i64>,
    /// The labels of the validation samples, in the order of
    /// `fit.validation_residuals`.
    pub validation_labels: Vec<i64>,
    /// `weighted` when the instrument noise was given (every coordinate
    /// has the same σ, so the fit is that of least squares; the
    /// covariance and the model check use the given σ), else
    /// `least-squares`.
    pub estimator: Estimator,
    /// Leave-one-out over the fitted samples (linearised), by label.
    pub validation: Option<ValidationReport>,
    /// With the instrument noise given.
    pub model_check: Option<ModelCheck>,
    /// Whether the parameter is an angle (rad), per `fit.parameters`.
    pub angle: Vec<bool>,
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The largest of `values` where `pick`, or [`Measured::NotApplicable`]
/// when none is picked.
fn largest(values: impl Iterator<Item = (bool, f64)>) -> Measured {
    let mut out = Measured::NotApplicable;
    for (picked, v) in values {
        if !picked {
            continue;
        }
        if !v.is_finite() {
            return Measured::Missing;
        }
        out = match out {
            Measured::Value(m) => Measured::Value(m.max(v)),
            _ => Measured::Value(v),
        };
    }
    out
}

impl Judged for KinematicResult {
    fn residual_rms(&self) -> Option<f64> {
        finite(self.fit.after.rms)
    }
    fn max_length_std(&self) -> Measured {
        largest(
            self.fit
                .parameters
                .iter()
                .zip(&self.angle)
                .map(|(p, a)| (!a, p.std)),
        )
    }
    fn max_angle_std(&self) -> Measured {
        largest(
            self.fit
                .parameters
                .iter()
                .zip(&self.angle)
                .map(|(p, a)| (*a, p.std)),
        )
    }
    fn condition_number(&self) -> Option<f64> {
        finite(self.fit.condition_number)
    }
    fn points_used(&self) -> usize {
        self.labels.len()
    }
    fn model_check(&self) -> Option<(f64, String)> {
        self.model_check
            .as_ref()
            .map(|c| (c.p_value, c.reason.clone()))
    }
}

/// The tool point from touches (method `tcp`).
#[derive(Debug, Clone)]
pub struct TcpResult {
    /// Tool point (flange frame), touched point (E_b), covariance over
    /// both, residuals.
    pub fit: ToolFit,
    /// `weighted` with the touch noise given, else `least-squares` (as
    /// for [`KinematicResult::estimator`]).
    pub estimator: Estimator,
    /// Leave-one-out over the touches (refits without each), `worst_point`
    /// the index of the touch in the session's order.
    pub validation: Option<ValidationReport>,
    /// With the touch noise given.
    pub model_check: Option<ModelCheck>,
}

impl Judged for TcpResult {
    fn residual_rms(&self) -> Option<f64> {
        finite(self.fit.residual_rms)
    }
    fn max_length_std(&self) -> Measured {
        largest(self.fit.std.iter().map(|s| (true, *s)))
    }
    fn max_angle_std(&self) -> Measured {
        Measured::NotApplicable
    }
    fn condition_number(&self) -> Option<f64> {
        finite(self.fit.condition_number)
    }
    fn points_used(&self) -> usize {
        self.fit.residuals.len()
    }
    fn model_check(&self) -> Option<(f64, String)> {
        self.model_check
            .as_ref()
            .map(|c| (c.p_value, c.reason.clone()))
    }
}

/// A calibration of the cameras (method `camera-calibration`).
#[derive(Debug, Clone)]
pub struct CameraCalibrationResult {
    /// The fit: the cameras (complete), the marker, the parameters with
    /// their covariance, the residuals, leave-one-out, the model check.
    pub fit: CameraFit,
    /// The session's cameras as calibrated, each with its image size.
    pub cameras: Vec<super::cameras::SessionCamera>,
    /// The label of each sample fitted, in the order of the residuals.
    pub labels: Vec<i64>,
    /// Whether the session was created with `cameras` (the answer then
    /// gives `cameras`, else `camera`).
    pub several: bool,
    /// `weighted` with the image noise given, else `least-squares`.
    pub estimator: Estimator,
    /// Leave-one-out over the samples (px), `worst_point` a label.
    pub validation: Option<ValidationReport>,
}

/// Whether a camera calibration's parameter is a length (mm): a
/// position, a port's distance, the marker.
pub fn is_length(name: &str) -> bool {
    name.contains("pose.position.")
        || name.ends_with("port.distance")
        || name.starts_with("marker.")
}

/// Whether a camera calibration's parameter is an angle (rad): the
/// rotation of a camera's pose.
pub fn is_angle(name: &str) -> bool {
    name.contains("pose.rotation.")
}

impl Judged for CameraCalibrationResult {
    fn residual_rms(&self) -> Option<f64> {
        finite(self.fit.residual_rms)
    }
    fn max_length_std(&self) -> Measured {
        largest(
            self.fit
                .parameters
                .iter()
                .zip(&self.fit.std)
                .map(|(n, s)| (is_length(n), *s)),
        )
    }
    fn max_angle_std(&self) -> Measured {
        largest(
            self.fit
                .parameters
                .iter()
                .zip(&self.fit.std)
                .map(|(n, s)| (is_angle(n), *s)),
        )
    }
    fn condition_number(&self) -> Option<f64> {
        finite(self.fit.condition_number)
    }
    fn points_used(&self) -> usize {
        self.fit.residuals.len()
    }
    fn model_check(&self) -> Option<(f64, String)> {
        self.fit
            .model_check
            .as_ref()
            .map(|c| (c.p_value, c.reason.clone()))
    }
}
