//! What an estimate request asks for, as given ([`EstimateParams`]), and
//! its reading against the session (its robot's joints and its method)
//! into the [`EstimateOptions`] the estimators run with. Every check names
//! the request's field; they run in the order of the request's members.
//!
//! Units: mm, rad, px.

use crate::core::calib::velocity::VelocityOptions;
use crate::core::lsq::Stopping;
use crate::core::pose::PoseParts;

pub use crate::core::calib::points::{Options as PointsOptions, Parameterization, Solver};
pub use crate::core::calib::velocity::{
    MAX_ITERATIONS as VELOCITY_MAX_ITERATIONS, MAX_STEPS as VELOCITY_MAX_STEPS,
};

/// Most iterations an estimate may be given (`max_iterations`).
pub const MAX_ITERATIONS: u32 = 10_000;

use super::estimate::{
    CameraVariant, EstimateOptions, Estimator, NamedEstimator, NoiseModel, RobustSettings,
};
use super::{Error, Method, Result, SessionSpec};

/// One noise value for every joint, or one per joint (rad; mm for
/// prismatic joints).
#[derive(Debug, Clone, PartialEq)]
pub enum JointSigmas {
    All(f64),
    PerJoint(Vec<f64>),
}

/// The noise model as given (standard deviations).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NoiseParams {
    pub joints_sigma: Option<JointSigmas>,
    /// mm.
    pub position_sigma: Option<f64>,
    /// px.
    pub image_sigma: Option<f64>,
}

/// Parameters of the velocity-space iteration as given; each has a default
/// ([`VelocityOptions::default`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VelocityParams {
    pub horizon: Option<f64>,
    pub steps: Option<usize>,
    pub alpha: Option<f64>,
    pub backtracking: Option<bool>,
    pub tolerance: Option<f64>,
    pub max_iterations: Option<usize>,
}

/// An estimate request as given: every member optional.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EstimateParams {
    pub solver: Option<Solver>,
    pub parameterization: Option<Parameterization>,
    pub step: Option<f64>,
    pub armijo: Option<bool>,
    pub max_iterations: Option<u32>,
    pub tolerance: Option<f64>,
    pub initial: Option<PoseParts>,
    pub estimator: Option<NamedEstimator>,
    pub noise: Option<NoiseParams>,
    pub camera_estimator: Option<CameraVariant>,
    pub velocity: Option<VelocityParams>,
    pub outlier_threshold: Option<f64>,
    pub exclude: Option<Vec<i64>>,
    /// Point labels held out as validation samples (method `kinematic`).
    pub validation: Option<Vec<i64>>,
}

fn positive(field: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Error::invalid(field, "must be a finite number > 0"))
    }
}

fn non_negative(field: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(Error::invalid(field, "must be a finite number >= 0"))
    }
}

/// The methods that take a method-specific option, for its error: `only
/// camera sessions take it`.
fn only_for(option: &str, method: Method) -> Result<()> {
    if method.module().takes_option(option) {
        return Ok(());
    }
    let takers: Vec<&str> = Method::ALL
        .iter()
        .filter(|m| m.module().takes_option(option))
        .map(|m| m.as_str())
        .collect();
    Err(Error::invalid(
        option,
        format!("only {} sessions take it", takers.join(" and ")),
    ))
}

impl EstimateParams {
    /// The options for the session `spec`: defaults filled in, every value
    /// checked, the noise model read against the robot's joints, and the
    /// whole checked against the session's method.
    pub fn resolve(&self, spec: &SessionSpec) -> Result<EstimateOptions> {
        let solver = self.solver.unwrap_or(Solver::LevenbergMarquardt);
        let parameterization = self
            .parameterization
            .unwrap_or(Parameterization::Quaternion);
        let step = match self.step {
            None => 1.0,
            Some(s) if s.is_finite() && s > 0.0 && s <= 1.0 => s,
            Some(_) => return Err(Error::invalid("step", "must be in (0, 1]")),
        };
        let max_iterations = match self.max_iterations {
            None => 100,
            Some(n) if (1..=MAX_ITERATIONS).contains(&n) => n as usize,
            Some(_) => {
                return Err(Error::invalid(
                    "max_iterations",
                    format!("must be 1 to {MAX_ITERATIONS}"),
                ))
            }
        };
        let tolerance = match self.tolerance {
            None => 1e-12,
            Some(t) => positive("tolerance", t)?,
        };
        let initial = self
            .initial
            .as_ref()
            .map(|p| p.to_pose("initial"))
            .transpose()?;
        let noise = match &self.noise {
            None => None,
            Some(n) => {
                let dof = spec.chain.dof();
                let joints_sigma = match &n.joints_sigma {
                    None => None,
                    Some(JointSigmas::All(s)) => {
                        Some(vec![non_negative("noise.joints_sigma", *s)?; dof])
                    }
                    Some(JointSigmas::PerJoint(v)) => {
                        if v.len() != dof {
                            return Err(Error::invalid(
                                "noise.joints_sigma",
                                format!("has {} values, the robot has {} joints", v.len(), dof),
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
        let robust = match (self.estimator, self.outlier_threshold) {
            (Some(NamedEstimator::Robust), t) => Some(RobustSettings {
                threshold: t.map(|t| positive("outlier_threshold", t)).transpose()?,
            }),
            (_, Some(_)) => {
                return Err(Error::invalid(
                    "outlier_threshold",
                    "only the robust estimator takes it (\"estimator\": \"robust\")",
                ))
            }
            (_, None) => None,
        };
        let exclude = self.exclude.clone().unwrap_or_default();
        for (i, x) in exclude.iter().enumerate() {
            if exclude[..i].contains(x) {
                return Err(Error::invalid(
                    format!("exclude[{i}]"),
                    format!("point {x} is listed twice"),
                ));
            }
        }
        let validation = self.validation.clone().unwrap_or_default();
        if self.validation.is_some() {
            only_for("validation", spec.method)?;
        }
        for (i, x) in validation.iter().enumerate() {
            if validation[..i].contains(x) {
                return Err(Error::invalid(
                    format!("validation[{i}]"),
                    format!("point {x} is listed twice"),
                ));
            }
            if exclude.contains(x) {
                return Err(Error::invalid(
                    format!("validation[{i}]"),
                    format!("point {x} is also excluded; a validation sample is predicted, an excluded one is left out"),
                ));
            }
        }
        let estimator = Estimator::for_request(self.estimator, noise.is_some())
            .ok_or_else(|| Error::invalid("noise", "the weighted estimator needs a noise model"))?;
        let camera_variant = self.camera_estimator.unwrap_or_default();
        if self.camera_estimator.is_some() {
            only_for("camera_estimator", spec.method)?;
        }
        let mut velocity = VelocityOptions::default();
        if let Some(v) = &self.velocity {
            only_for("velocity", spec.method)?;
            velocity.horizon = v.horizon.unwrap_or(velocity.horizon);
            velocity.steps = v.steps.unwrap_or(velocity.steps);
            velocity.alpha = v.alpha.unwrap_or(velocity.alpha);
            velocity.backtracking = v.backtracking.unwrap_or(velocity.backtracking);
            velocity.tolerance = v.tolerance.unwrap_or(velocity.tolerance);
            velocity.max_iterations = v.max_iterations.unwrap_or(velocity.max_iterations);
            velocity
                .validate()
                .map_err(|e| Error::Core(e).within("velocity"))?;
        }
        let opts = EstimateOptions {
            points: PointsOptions {
                solver,
                parameterization,
                step,
                armijo: self.armijo.unwrap_or(false),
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
            validation,
            model_level: EstimateOptions::default_model_level(),
        };
        spec.method.module().check_options(&opts)?;
        Ok(opts)
    }
}
