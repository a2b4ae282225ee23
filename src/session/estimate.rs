//! The estimate of T_bb1 shared by the methods that estimate it
//! (`internal`, `camera`, `velocity`): the options, the result, and the
//! pipeline every such method runs on its observations ([`run`]): the
//! ordinary fit, or the robust one (classification, then the ordinary fit
//! on the inliers), its leave-one-out validation and weakest directions.
//! What differs by method (how samples become observations, which
//! estimator fits them, how a robust cut is chosen) is the method's
//! [`Observations`], in `session/methods/`.

use nalgebra::Matrix3;

pub use crate::core::calib::model_check::{ModelCheck, Pattern as ModelPattern};
use crate::core::calib::points::{self, Parameterization, Quality, Solver};
use crate::core::calib::robust;
use crate::core::calib::validation;
use crate::core::calib::velocity::{VelocityOptions, VelocityProfile};
use crate::core::calib::weakest::{self, Weakest};
use crate::core::calib::weighted::{self, WeightedPair};
use crate::core::pose::Pose;

use super::{Error, Method, Pairs, Result, Sample, SessionSpec};

/// Unweighted least squares (the thesis') or maximum likelihood with the
/// propagated measurement covariances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Estimator {
    #[default]
    LeastSquares,
    Weighted,
}

/// The estimator a request names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NamedEstimator {
    LeastSquares,
    Weighted,
    /// Classification into inliers and outliers on top of the ordinary fit.
    Robust,
}

impl Estimator {
    /// The ordinary fit that runs for what a request names (`None`: nothing
    /// named), with or without a noise model: the weighted (maximum
    /// likelihood) fit whenever a noise model is given, unless least
    /// squares is named; the robust estimator classifies on top of that
    /// same fit. `None` when the weighted fit is named without a noise
    /// model.
    pub fn for_request(named: Option<NamedEstimator>, has_noise: bool) -> Option<Estimator> {
        match named {
            Some(NamedEstimator::LeastSquares) => Some(Estimator::LeastSquares),
            Some(NamedEstimator::Weighted) if !has_noise => None,
            _ if has_noise => Some(Estimator::Weighted),
            _ => Some(Estimator::LeastSquares),
        }
    }

    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Estimator::LeastSquares => "least-squares",
            Estimator::Weighted => "weighted",
        }
    }
}

/// Which camera estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CameraVariant {
    /// Minimise the reprojection error (PnP).
    #[default]
    Reprojection,
    /// The thesis': lift image points with their `depth` and run method 1.
    Depth,
}

impl CameraVariant {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            CameraVariant::Reprojection => "reprojection",
            CameraVariant::Depth => "depth",
        }
    }
}

/// Measurement noise model for the weighted estimator and for bounds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NoiseModel {
    /// Standard deviation of each joint reading (rad, or mm for prismatic
    /// joints), one per joint.
    pub joints_sigma: Option<Vec<f64>>,
    /// Standard deviation of each coordinate of a `position` sample (mm).
    pub position_sigma: Option<f64>,
    /// Standard deviation of each image coordinate (px).
    pub image_sigma: Option<f64>,
}

/// Options of an estimate.
#[derive(Debug, Clone)]
pub struct EstimateOptions {
    pub points: points::Options,
    pub estimator: Estimator,
    pub noise: Option<NoiseModel>,
    pub camera_variant: CameraVariant,
    pub velocity: VelocityOptions,
    /// `Some` for the robust estimator (which refits `estimator` on the
    /// inliers).
    pub robust: Option<RobustSettings>,
    /// Point labels left out of any estimator.
    pub exclude: Vec<i64>,
    /// Point labels held out of the fit as validation samples (method
    /// `kinematic`): the estimate predicts them.
    pub validation: Vec<i64>,
    /// The p-value below which the model check of an estimate made with
    /// a noise model fails (the session's `min_model_p`, else
    /// [`crate::session::acceptance::DEFAULT_MIN_MODEL_P`]).
    pub model_level: f64,
}

impl EstimateOptions {
    /// The level of the model check when none is set.
    pub fn default_model_level() -> f64 {
        super::acceptance::DEFAULT_MIN_MODEL_P
    }
}

impl Default for EstimateOptions {
    fn default() -> Self {
        EstimateOptions {
            points: Default::default(),
            estimator: Default::default(),
            noise: None,
            camera_variant: Default::default(),
            velocity: Default::default(),
            robust: None,
            exclude: Vec::new(),
            validation: Vec::new(),
            model_level: super::acceptance::DEFAULT_MIN_MODEL_P,
        }
    }
}

/// Method 1 run alongside a camera estimate, and how far the two disagree.
#[derive(Debug, Clone)]
pub struct InternalCheck {
    pub estimate: points::Estimate,
    /// `|P_camera − P_internal|` (mm).
    pub position_disagreement: f64,
    /// Angle of `R_cameraᵀ R_internal` (rad).
    pub rotation_disagreement: f64,
}

/// What a camera estimate adds.
#[derive(Debug, Clone)]
pub struct CameraReport {
    pub variant: CameraVariant,
    /// The points lie nearly in a plane.
    pub coplanar: bool,
    /// A second local minimum nearly as good exists.
    pub ambiguous: bool,
    /// The other local minimum, with its reprojection RMS (px).
    pub alternative: Option<(Pose, f64)>,
    /// Method 1 on the same session's pairs, when there are enough.
    pub internal: Option<InternalCheck>,
}

/// What a velocity estimate adds.
#[derive(Debug, Clone)]
pub struct VelocityReport {
    pub profile: VelocityProfile,
    pub options: VelocityOptions,
    /// `‖e‖` at the end (mm).
    pub final_error: f64,
    /// The points do not determine the pose: minimum-norm velocities.
    pub underdetermined: bool,
}

/// Robust estimation settings (`"estimator": "robust"`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RobustSettings {
    /// Residual norm above which a point is an outlier (mm; px for the
    /// camera's reprojection estimator); from the noise model if given,
    /// else the robust scale, when `None`.
    pub threshold: Option<f64>,
}

/// One outlier of a robust estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct OutlierReport {
    pub point: i64,
    /// Residual norm against the final transform (mm, px for camera).
    pub residual: f64,
    pub reason: String,
}

/// What a robust estimate adds.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustReport {
    /// Labels of the inliers (the points the transform is fitted on).
    pub inliers: Vec<i64>,
    pub outliers: Vec<OutlierReport>,
    /// The threshold used (mm, px for camera); with a noise model of
    /// pairs, 5σ along the noisiest direction of the noisiest pair (each
    /// pair is judged at 5σ of its own covariance).
    pub threshold: f64,
    /// The residual scale σ̂ the threshold came from (per axis; mm, px for
    /// camera); `None` when it came from the caller or the noise model.
    pub scale: Option<f64>,
}

/// Leave-one-out validation of an estimate (see [`validation`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationReport {
    /// RMS prediction error (mm, px for camera).
    pub loo_rms: f64,
    pub worst_point: i64,
    pub worst_error: f64,
}

/// An estimate of T_bb1 for a session, with how good it is.
#[derive(Debug, Clone)]
pub struct EstimateResult {
    pub method: Method,
    pub estimator: Estimator,
    /// Whether the robust estimator chose the points.
    pub robust: Option<RobustReport>,
    /// The solver that really ran (wire name).
    pub solver: &'static str,
    /// The rotation parameterisation that really ran (wire name).
    pub parameterization: &'static str,
    /// T_bb1 (`p_b = R p_b1 + t`, mm).
    pub base_from_current: Pose,
    /// Point labels in the order of the residuals (the points fitted).
    pub labels: Vec<i64>,
    pub iterations: usize,
    pub converged: bool,
    /// Residuals, covariance and condition; `None` when the data leave the
    /// problem underdetermined (minimum-norm velocity solutions).
    pub quality: Option<Quality>,
    /// Leave-one-out prediction error over the fitted points; `None` when
    /// no refit without a point exists.
    pub validation: Option<ValidationReport>,
    /// Worst-observed position direction and rotation axis.
    pub weakest: Option<Weakest>,
    pub camera: Option<CameraReport>,
    pub velocity: Option<VelocityReport>,
    /// The model check of a fit made with a noise model (API "Model
    /// check"); `None` without one.
    pub model_check: Option<ModelCheck>,
    /// A camera session with several cameras: the camera of each
    /// residual (in the order of `labels`).
    pub residual_cameras: Option<Vec<usize>>,
}

impl EstimateResult {
    /// Number of points the estimate used.
    pub fn points_used(&self) -> usize {
        self.labels.len()
    }

    /// The wire name of the estimator: `robust`, else the ordinary one.
    pub fn estimator_name(&self) -> &'static str {
        if self.robust.is_some() {
            "robust"
        } else {
            self.estimator.as_str()
        }
    }
}
/// The method's pairs, or a `degenerate_points` error when there are none.
pub(crate) fn pairs_for(spec: &SessionSpec, samples: &[Sample]) -> Result<Pairs> {
    let pairs = spec.pairs(samples)?;
    if pairs.labels.is_empty() {
        return Err(Error::Core(crate::core::Error::degenerate(
            "no point has both an original (sample or grid point) and a current measurement",
        )));
    }
    Ok(pairs)
}

fn solver_name(s: Solver) -> &'static str {
    match s {
        Solver::ClosedForm => "closed-form",
        Solver::GaussNewton => "gauss-newton",
        Solver::LevenbergMarquardt => "levenberg-marquardt",
    }
}

/// Wire names of the solver and parameterisation of method 1's options.
pub(crate) fn points_solver(o: &points::Options) -> (&'static str, &'static str) {
    (
        solver_name(o.solver),
        match (o.solver, o.parameterization) {
            (Solver::ClosedForm, _) => "none",
            (_, Parameterization::EulerZyz) => "euler-zyz",
            (_, Parameterization::Quaternion) => "quaternion",
        },
    )
}

/// One ordinary fit.
pub(crate) struct Fit {
    pub(crate) pose: Pose,
    pub(crate) iterations: usize,
    pub(crate) converged: bool,
    pub(crate) quality: Option<Quality>,
    pub(crate) camera: Option<CameraReport>,
    pub(crate) velocity: Option<VelocityReport>,
}

impl Fit {
    pub(crate) fn of(e: points::Estimate) -> Fit {
        Fit {
            pose: e.base_from_current,
            iterations: e.iterations,
            converged: e.converged,
            quality: Some(e.quality),
            camera: None,
            velocity: None,
        }
    }
}

/// The elements `idx` of `v`.
pub(crate) fn pick<T: Clone>(v: &[T], idx: &[usize]) -> Vec<T> {
    idx.iter().map(|&i| v[i].clone()).collect()
}

/// The indices of `labels` that `exclude` does not name (ascending);
/// an excluded label that is not among them is an error on `exclude[i]`.
pub(crate) fn kept(labels: &[i64], exclude: &[i64]) -> Result<Vec<usize>> {
    for (i, x) in exclude.iter().enumerate() {
        if !labels.contains(x) {
            return Err(Error::invalid(
                format!("exclude[{i}]"),
                format!("point {x} is not among the session's usable points"),
            ));
        }
    }
    Ok((0..labels.len())
        .filter(|&i| !exclude.contains(&labels[i]))
        .collect())
}

/// A session's points prepared for its method's estimator of T_bb1 (the
/// excluded labels already left out): what [`run`] needs of a method.
pub(crate) trait Observations {
    /// Point labels, in the order of the observations.
    fn labels(&self) -> &[i64];

    /// The solver and parameterisation that the ordinary fit runs (wire
    /// names).
    fn solver(&self) -> (&'static str, &'static str);

    /// The ordinary estimator on the points `idx` (ascending).
    fn fit(&self, idx: &[usize]) -> crate::core::Result<Fit>;

    /// The camera of each observation, for sessions with several cameras.
    fn cameras_of(&self) -> Option<&[usize]> {
        None
    }

    /// Prediction error of point k against `pose` (mm; px for the
    /// reprojection estimator).
    fn error(&self, pose: &Pose, k: usize) -> f64;

    /// The unit of [`Observations::error`] (`mm` or `px`).
    fn unit(&self) -> &'static str {
        "mm"
    }

    /// Robust classification, where its cut came from and the threshold
    /// to report.
    fn classify(&self, settings: &RobustSettings) -> Result<Classification> {
        let _ = settings;
        Err(Error::invalid(
            "estimator",
            "the robust estimator is for internal and camera sessions",
        ))
    }

    /// Each point's residual in σ of its own covariance against `pose`,
    /// where the cut was [`Cut::OwnNoise`].
    fn own_sigmas(&self, pose: &Pose) -> Option<Vec<f64>> {
        let _ = pose;
        None
    }

    /// The estimator that really ran, for the one the options name.
    fn estimator(&self, named: Estimator) -> Estimator {
        named
    }

    /// What the method adds to the final fit (the camera's report and its
    /// method-1 cross-check).
    fn finish(&self, spec: &SessionSpec, samples: &[Sample], fit: &mut Fit) {
        let _ = (spec, samples, fit);
    }

    /// The model check of the fit `pose` on the points `fitted` against the
    /// declared noise, at `significance`; `None` when the fit was made
    /// without a noise model.
    fn model_check(
        &self,
        spec: &SessionSpec,
        pose: &Pose,
        fitted: &[usize],
        significance: f64,
    ) -> Option<crate::core::Result<ModelCheck>> {
        let _ = (spec, pose, fitted, significance);
        None
    }
}

/// A robust classification and how to report it.
pub(crate) struct Classification {
    pub(crate) fit: robust::RobustFit<Pose>,
    /// Where its cut came from.
    pub(crate) cut: Cut,
    /// The threshold to report (mm or px; for [`Cut::OwnNoise`] the cut
    /// along the noisiest direction of the noisiest point).
    pub(crate) threshold: f64,
    /// [`Cut::Shaped`]: per outlier index, its studentised prediction
    /// error in the joint readings' noise shape (σ̂ units).
    pub(crate) shape_studentized: Vec<(usize, f64)>,
}

/// Where the robust estimator's cut came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Cut {
    /// The caller's `outlier_threshold` (mm, or px).
    Given,
    /// 5σ of a noise model of image points alone (px), the same for every
    /// point.
    Noise,
    /// A noise model giving every pair or image point a covariance of its
    /// own: each judged at 5σ of it ([`robust::WeightedPairs`],
    /// [`robust::WeightedImagePoints`]; the fit's `threshold` is then in σ).
    OwnNoise,
    /// No noise model: the residuals' scale (the F-test).
    Residuals,
    /// No noise model, method 1 from joint readings: the F-test in the
    /// noise structure the data favour, or in both (isotropic and the
    /// readings' shape `J_p J_pᵀ`) when they do not decide; with the
    /// log-likelihood ratio of the two ([`robust::shape`]).
    Shaped(robust::shape::Structure, Option<f64>),
}

/// Robust classification of pairs (method 1, or the camera's lifted
/// points): judged at 5σ of each pair's own covariance with a noise model
/// (`weighted`), at the given threshold, or by the residuals' scale; with
/// `shapes` and no noise model, in the joint readings' noise shape too.
pub(crate) fn classify_pairs<F>(
    original: &[nalgebra::Vector3<f64>],
    current: &[nalgebra::Vector3<f64>],
    weighted: Option<&[WeightedPair]>,
    shapes: Option<&[WeightedPair]>,
    settings: &RobustSettings,
    fit: F,
) -> Result<Classification>
where
    F: Fn(&[usize]) -> crate::core::Result<Pose>,
{
    // With a noise model of pairs: 5σ along the noisiest direction of the
    // noisiest pair, reported (each pair is judged at 5σ of its own).
    let noise = weighted.and_then(|wp| {
        let lmax = |m: &Matrix3<f64>| nalgebra::SymmetricEigen::new(*m).eigenvalues.max().max(0.0);
        let worst = wp
            .iter()
            .map(|p| (lmax(&p.original_cov) + lmax(&p.current_cov)).sqrt())
            .fold(0.0, f64::max);
        (worst > 0.0).then_some(robust::THRESHOLD_SIGMAS * worst)
    });
    let (threshold, source, reported) = match (settings.threshold, noise) {
        (Some(t), _) => (Some(t), Cut::Given, None),
        (None, Some(t)) => (Some(robust::THRESHOLD_SIGMAS), Cut::OwnNoise, Some(t)),
        (None, None) => (None, Cut::Residuals, None),
    };
    let ropts = robust::RobustOptions {
        threshold,
        ..robust::RobustOptions::default()
    };
    if let (Cut::Residuals, None, Some(shapes)) = (source, weighted, shapes) {
        let shaped = robust::shape::robust_fit_shaped(shapes, fit, &ropts)?;
        let threshold = shaped.fit.threshold;
        return Ok(Classification {
            fit: shaped.fit,
            cut: Cut::Shaped(shaped.structure, shaped.log_likelihood_ratio),
            threshold,
            shape_studentized: shaped.shape_studentized,
        });
    }
    let out = match weighted {
        Some(wp) if source == Cut::OwnNoise => robust::robust_fit(
            &robust::WeightedPairs::new(wp, original, current, fit),
            &ropts,
        )?,
        _ => robust::robust_fit(
            &robust::PointPairs {
                original,
                current,
                fit,
            },
            &ropts,
        )?,
    };
    let threshold = reported.unwrap_or(out.threshold);
    Ok(Classification {
        fit: out,
        cut: source,
        threshold,
        shape_studentized: Vec::new(),
    })
}

/// Covariance (mm²) of the point a sample measures: `J_p Σ_θ J_pᵀ` for
/// joint readings, `σ² I` for positions.
pub(crate) fn sample_covariance(
    spec: &SessionSpec,
    s: &Sample,
    noise: &NoiseModel,
) -> Result<(nalgebra::Vector3<f64>, Matrix3<f64>)> {
    match (&s.joints, &s.position) {
        (Some(q), _) => {
            let sig = noise.joints_sigma.as_ref().ok_or_else(|| {
                Error::invalid(
                    "noise.joints_sigma",
                    "joint samples need the joint noise for the weighted estimator",
                )
            })?;
            Ok(weighted::point_covariance(&spec.chain, q, sig)?)
        }
        (None, Some(p)) => {
            let sig = noise.position_sigma.ok_or_else(|| {
                Error::invalid(
                    "noise.position_sigma",
                    "position samples need the position noise (mm) for the weighted estimator",
                )
            })?;
            Ok((
                nalgebra::Vector3::from(*p),
                Matrix3::identity() * (sig * sig),
            ))
        }
        (None, None) => Err(Error::invalid(
            "samples",
            "a sample has neither joints nor position",
        )),
    }
}

/// The pairs with their covariances from the noise model (a grid point is
/// exact).
pub(crate) fn weighted_pairs(
    spec: &SessionSpec,
    pairs: &Pairs,
    noise: &NoiseModel,
) -> Result<Vec<WeightedPair>> {
    (0..pairs.labels.len())
        .map(|i| {
            let (original, original_cov) = match &pairs.original_sample[i] {
                Some(s) => sample_covariance(spec, s, noise)?,
                // a grid point is known exactly
                None => (pairs.original[i], Matrix3::zeros()),
            };
            let (current, current_cov) = sample_covariance(spec, &pairs.current_sample[i], noise)?;
            Ok(WeightedPair {
                original,
                original_cov,
                current,
                current_cov,
            })
        })
        .collect()
}

/// Runs a method's estimator of T_bb1 on its observations: the ordinary
/// fit, or the robust one (classification, then the ordinary fit on the
/// inliers), with its leave-one-out validation and weakest directions.
pub(crate) fn run(
    method: Method,
    spec: &SessionSpec,
    samples: &[Sample],
    opts: &EstimateOptions,
    obs: &dyn Observations,
) -> Result<super::Estimated> {
    let labels = obs.labels();
    let n = labels.len();
    let all: Vec<usize> = (0..n).collect();
    let (fitted, robust_report) = match &opts.robust {
        None => (all, None),
        Some(settings) => {
            let c = obs.classify(settings)?;
            (c.fit.inliers.clone(), Some(c))
        }
    };
    let mut fit = obs.fit(&fitted)?;
    let robust = robust_report.map(|c| robust_report_of(obs, c, &fitted, &fit.pose));
    // leave-one-out over the fitted points
    let validation = validation::leave_one_out(
        fitted.len(),
        |others| {
            let idx: Vec<usize> = others.iter().map(|&j| fitted[j]).collect();
            obs.fit(&idx).map(|f| f.pose)
        },
        |pose, k| obs.error(pose, fitted[k]),
    )
    .map(|v| ValidationReport {
        loo_rms: v.loo_rms,
        worst_point: labels[fitted[v.worst]],
        worst_error: v.worst_error,
    });
    let weakest = fit
        .quality
        .as_ref()
        .and_then(|q| weakest::weakest(&q.covariance));
    let (solver, parameterization) = obs.solver();
    let model_check = obs
        .model_check(spec, &fit.pose, &fitted, opts.model_level)
        .transpose()?;
    obs.finish(spec, samples, &mut fit);
    Ok(super::Estimated::Transform(EstimateResult {
        method,
        estimator: obs.estimator(opts.estimator),
        robust,
        solver,
        parameterization,
        base_from_current: fit.pose,
        labels: pick(labels, &fitted),
        iterations: fit.iterations,
        converged: fit.converged,
        quality: fit.quality,
        validation,
        weakest,
        camera: fit.camera,
        velocity: fit.velocity,
        model_check,
        residual_cameras: obs.cameras_of().map(|c| pick(c, &fitted)),
    }))
}

/// The robust report of a classification against the final fit `pose` on
/// the inliers `fitted`: each outlier with its residual and the reason.
fn robust_report_of(
    obs: &dyn Observations,
    c: Classification,
    fitted: &[usize],
    pose: &Pose,
) -> RobustReport {
    let Classification {
        fit: out,
        cut: source,
        threshold,
        shape_studentized,
    } = c;
    let labels = obs.labels();
    let n = labels.len();
    // each pair's residual in σ of its own covariance, against the fit
    let own_sigmas = match source {
        Cut::OwnNoise => obs.own_sigmas(pose),
        _ => None,
    };
    let unit = obs.unit();
    let why = |o: Option<&robust::Outlier>| match (source, out.scale, out.critical) {
        (Cut::Given, ..) => "the given outlier_threshold".to_string(),
        (Cut::Noise | Cut::OwnNoise, ..) => {
            format!("{} σ of the noise model", robust::THRESHOLD_SIGMAS)
        }
        (_, Some(scale), Some(critical)) => {
            let off = o.and_then(|o| o.studentized).map_or(String::new(), |z| {
                format!("{z:.1} σ̂ off the fit on the inliers, ")
            });
            format!(
                "{off}cut {critical:.2} σ̂ with σ̂ = {scale:.6} {unit} from {} inliers: the F-test at {:e} over {} points",
                fitted.len(),
                robust::FAMILY_ALPHA,
                n
            )
        }
        _ => "the inliers' residual scale".to_string(),
    };
    // method 1 from joint readings without a noise model: which noise
    // structure judged the point
    let structure = |i: usize| -> Option<String> {
        let Cut::Shaped(structure, lr) = source else {
            return None;
        };
        let lr = lr.map_or(String::new(), |l| format!("{l:.1}"));
        let in_shape = shape_studentized
            .iter()
            .find(|(k, _)| *k == i)
            .map_or(String::new(), |(_, z)| format!("{z:.1} σ̂ "));
        Some(match structure {
            robust::shape::Structure::JointShape => format!(
                "the noise taken in the shape of each point's joint readings (J_p J_pᵀ, one σ for every joint), which the data favour over one σ for every direction (log-likelihood ratio {lr}); σ̂ is the per-axis σ of an average pair, and the threshold the cut along the noisiest direction of the noisiest pair"
            ),
            robust::shape::Structure::Both => format!(
                "also an outlier with the noise in the shape of its joint readings (J_p J_pᵀ, one σ for every joint: {in_shape}off the fit in that shape); the data do not tell that shape from one σ for every direction (log-likelihood ratio {lr}), so a point is an outlier only if it is one in both"
            ),
            robust::shape::Structure::Isotropic if lr.is_empty() => {
                "the joint readings' noise shapes could not be compared with one σ for every direction (no shape, or no weighted fit on the inliers), so one σ judged".to_string()
            }
            robust::shape::Structure::Isotropic => format!(
                "the data favour one σ for every direction over the shape of the joint readings (log-likelihood ratio {lr})"
            ),
        })
    };
    RobustReport {
        inliers: pick(labels, fitted),
        outliers: (0..n)
            .filter(|i| fitted.binary_search(i).is_err())
            .map(|i| {
                let r = obs.error(pose, i);
                let o = out.outliers.iter().find(|o| o.index == i);
                let group = o.and_then(|o| o.group).and_then(|g| out.groups.get(g));
                let reason = match group {
                    Some(g) => {
                        let mut text = format!(
                        "left the fit with points {:?}: together they fail the joint F-test (F = {:.1}, cut {:.1}: the level {:e} over every group of {} of those {} points); residual {r:.6} {unit}, per-point threshold {threshold:.6} {unit} ({})",
                        pick(labels, &g.members),
                        g.statistic,
                        g.cut,
                        robust::FAMILY_ALPHA,
                        g.members.len(),
                        g.among,
                        why(o)
                        );
                        if let Some(x) = structure(i) {
                            text = format!("{text}; {x}");
                        }
                        text
                    }
                    None if matches!(source, Cut::Shaped(..)) => format!(
                        "residual {r:.6} {unit}, threshold {threshold:.6} {unit} ({}; {})",
                        why(o),
                        structure(i).unwrap_or_default()
                    ),
                    None => match own_sigmas.as_ref().and_then(|z| z.get(i)) {
                        Some(z) => format!(
                            "residual {r:.6} {unit} is {z:.1} σ of its own noise (the Mahalanobis norm of its covariance from the noise model); the cut is {} σ of each point's own noise, and the threshold {threshold:.6} {unit} is that cut along the noisiest direction of the noisiest point",
                            robust::THRESHOLD_SIGMAS
                        ),
                        None => format!(
                            "residual {r:.6} {unit} exceeds the threshold {threshold:.6} {unit} ({})",
                            why(o)
                        ),
                    },
                };
                OutlierReport {
                    point: labels[i],
                    residual: r,
                    reason,
                }
            })
            .collect(),
        threshold,
        scale: out.scale,
    }
}

/// Runs the session's estimator on its samples (its method's
/// [`MethodModule::estimate`](super::methods::MethodModule::estimate)),
/// after checking that the options fit the method: a T_bb1, or a
/// calibration of the robot or its tool.
pub fn estimate_any(
    spec: &SessionSpec,
    samples: &[Sample],
    opts: &EstimateOptions,
) -> Result<super::Estimated> {
    let m = spec.method.module();
    m.check_options(opts)?;
    m.estimate(spec, samples, opts)
}

/// [`estimate_any`] for the methods that estimate T_bb1 (`internal`,
/// `camera`, `velocity`); another method's session is bad input.
pub fn estimate(
    spec: &SessionSpec,
    samples: &[Sample],
    opts: &EstimateOptions,
) -> Result<EstimateResult> {
    match estimate_any(spec, samples, opts)? {
        super::Estimated::Transform(r) => Ok(r),
        _ => Err(Error::invalid(
            "method",
            format!("sessions of method `{}` do not estimate T_bb1", spec.method),
        )),
    }
}

/// Whether the options fit the session's method; errors name the option.
pub fn check_options(method: Method, opts: &EstimateOptions) -> Result<()> {
    method.module().check_options(opts)
}
#[cfg(test)]
mod estimator_choice {
    use super::{Estimator, NamedEstimator};

    #[test]
    fn a_noise_model_makes_the_fit_weighted_unless_least_squares_is_named() {
        use NamedEstimator::*;
        let cases = [
            (None, false, Some(Estimator::LeastSquares)),
            (None, true, Some(Estimator::Weighted)),
            (Some(LeastSquares), true, Some(Estimator::LeastSquares)),
            (Some(LeastSquares), false, Some(Estimator::LeastSquares)),
            (Some(Weighted), true, Some(Estimator::Weighted)),
            (Some(Weighted), false, None),
            (Some(Robust), true, Some(Estimator::Weighted)),
            (Some(Robust), false, Some(Estimator::LeastSquares)),
        ];
        for (named, noise, want) in cases {
            assert_eq!(
                Estimator::for_request(named, noise),
                want,
                "{named:?}, noise {noise}"
            );
        }
    }
}
