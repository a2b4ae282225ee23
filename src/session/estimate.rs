//! Picking and running the estimator for a session's method.
//!
//! - `internal`: method 1 on the pairs ([`points::estimate`]), or maximum
//!   likelihood with propagated covariances ([`weighted::estimate_weighted`]);
//! - `camera`: perspective-n-point on the current samples' image points
//!   ([`camera::estimate_pnp`]; weighted, with the points' own noise
//!   carried into the image when the noise model gives it,
//!   [`weighted::estimate_pnp_weighted`]) or the thesis' lifted variant
//!   ([`camera::estimate_lifted`]), with method 1 alongside when the
//!   samples also give pairs;
//! - `velocity`: the Newton iteration in velocity space ([`velocity::estimate`]).

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::core::calib::camera::{self, Camera};
use crate::core::calib::points::{self, Parameterization, Quality, Solver};
use crate::core::calib::robust;
use crate::core::calib::validation;
use crate::core::calib::velocity::{self, VelocityOptions, VelocityProfile};
use crate::core::calib::weakest::{self, Weakest};
use crate::core::calib::weighted::{self, WeightedPair};
use crate::core::pose::Pose;

use super::{Error, Frame, Method, Pairs, Result, Sample, SessionSpec};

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
#[derive(Debug, Clone, Default)]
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

fn pairs_for(spec: &SessionSpec, samples: &[Sample]) -> Result<Pairs> {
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

fn points_solver(o: &points::Options) -> (&'static str, &'static str) {
    (
        solver_name(o.solver),
        match (o.solver, o.parameterization) {
            (Solver::ClosedForm, _) => "none",
            (_, Parameterization::EulerZyz) => "euler-zyz",
            (_, Parameterization::Quaternion) => "quaternion",
        },
    )
}

/// The data an estimator runs on, by method.
enum Data {
    /// Method 1 pairs (λ_i, c_i), with their covariances for the weighted fit.
    Pairs {
        original: Vec<Vector3<f64>>,
        current: Vec<Vector3<f64>>,
        weighted: Option<Vec<WeightedPair>>,
    },
    /// Image points of the current samples.
    Image {
        camera: Camera,
        current: Vec<Vector3<f64>>,
        image: Vec<Vector2<f64>>,
        /// Lifted points (E_b, mm) for the depth variant.
        lifted: Option<Vec<Vector3<f64>>>,
        /// The depth variant's pairs (lifted, current) with their
        /// covariances, for its weighted fit.
        lifted_pairs: Option<Vec<WeightedPair>>,
        image_sigma: Option<f64>,
        /// For the weighted fit, when the noise model also gives the
        /// noise of the points in E_b1: each point with its covariance.
        weighted: Option<Vec<weighted::ImagePoint>>,
    },
    Velocity {
        original: Vec<Vector3<f64>>,
        current: Vec<Vector3<f64>>,
    },
}

/// One ordinary fit.
struct Fit {
    pose: Pose,
    iterations: usize,
    converged: bool,
    quality: Option<Quality>,
    camera: Option<CameraReport>,
    velocity: Option<VelocityReport>,
}

impl Fit {
    fn of(e: points::Estimate) -> Fit {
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

fn pick<T: Clone>(v: &[T], idx: &[usize]) -> Vec<T> {
    idx.iter().map(|&i| v[i].clone()).collect()
}

/// A session's points prepared for its estimator.
struct Prepared<'o> {
    labels: Vec<i64>,
    data: Data,
    opts: &'o EstimateOptions,
    /// Method 1 without a noise model, every point from joint readings (or
    /// the grid): each pair's noise shape `J_p J_pᵀ` at 1 rad on every
    /// joint, for the robust classification ([`robust::shape`]).
    shapes: Option<Vec<WeightedPair>>,
}

impl Prepared<'_> {
    fn len(&self) -> usize {
        self.labels.len()
    }

    /// The solver and parameterisation that the ordinary fit runs.
    fn solver(&self) -> (&'static str, &'static str) {
        match &self.data {
            Data::Velocity { .. } => ("newton", "velocity-space"),
            Data::Pairs {
                weighted: Some(_), ..
            } => ("levenberg-marquardt", "quaternion"),
            Data::Pairs { .. } => points_solver(&self.opts.points),
            Data::Image {
                lifted_pairs: Some(_),
                ..
            } => ("levenberg-marquardt", "quaternion"),
            Data::Image {
                lifted: Some(_), ..
            } => points_solver(&self.opts.points),
            // the PnP refinement: Gauss–Newton with the Armijo rule, then
            // Levenberg–Marquardt where Gauss–Newton does not converge
            Data::Image { .. } => ("gauss-newton+levenberg-marquardt", "quaternion"),
        }
    }

    /// The ordinary estimator on the points `idx` (ascending).
    fn fit(&self, idx: &[usize]) -> crate::core::Result<Fit> {
        let opts = self.opts;
        match &self.data {
            Data::Pairs {
                original,
                current,
                weighted: None,
            } => Ok(Fit::of(points::estimate(
                &pick(original, idx),
                &pick(current, idx),
                &opts.points,
            )?)),
            Data::Pairs {
                weighted: Some(wp), ..
            }
            | Data::Image {
                lifted_pairs: Some(wp),
                ..
            } => Ok(Fit::of(weighted::estimate_weighted(
                &pick(wp, idx),
                &weighted::WeightedOptions {
                    stopping: opts.points.stopping,
                    initial: opts.points.initial,
                },
            )?)),
            Data::Image {
                current,
                lifted: Some(lifted),
                ..
            } => Ok(Fit::of(points::estimate(
                &pick(lifted, idx),
                &pick(current, idx),
                &opts.points,
            )?)),
            Data::Image {
                camera: cam,
                current,
                image,
                image_sigma,
                lifted: None,
                weighted: pts,
                ..
            } => {
                let e = camera::estimate_pnp(
                    cam,
                    &pick(current, idx),
                    &pick(image, idx),
                    &camera::CameraOptions {
                        stopping: opts.points.stopping,
                        initial: opts.points.initial,
                        image_sigma: *image_sigma,
                    },
                )?;
                let mut f = match (pts, image_sigma) {
                    // the PnP fit starts the weighted one, which carries
                    // the points' own noise into the image
                    (Some(pts), Some(sigma)) => {
                        let w = weighted::estimate_pnp_weighted(
                            cam,
                            &pick(pts, idx),
                            *sigma,
                            &weighted::WeightedOptions {
                                stopping: opts.points.stopping,
                                initial: Some(e.estimate.base_from_current),
                            },
                        )?;
                        let iterations = e.estimate.iterations + w.iterations;
                        let mut f = Fit::of(w);
                        f.iterations = iterations;
                        f
                    }
                    _ => Fit::of(e.estimate),
                };
                f.camera = Some(CameraReport {
                    variant: CameraVariant::Reprojection,
                    coplanar: e.coplanar,
                    ambiguous: e.ambiguous,
                    alternative: e.alternative.map(|a| (a.base_from_current, a.residual_rms)),
                    internal: None,
                });
                Ok(f)
            }
            Data::Velocity { original, current } => {
                let v =
                    velocity::estimate(&pick(original, idx), &pick(current, idx), &opts.velocity)?;
                Ok(Fit {
                    pose: v.base_from_current,
                    iterations: v.iterations,
                    converged: v.converged,
                    quality: v.quality,
                    camera: None,
                    velocity: Some(VelocityReport {
                        profile: v.profile,
                        options: opts.velocity,
                        final_error: v.final_error,
                        underdetermined: v.underdetermined,
                    }),
                })
            }
        }
    }

    /// Prediction error of point k against `pose` (mm; px for the
    /// reprojection estimator).
    fn error(&self, pose: &Pose, k: usize) -> f64 {
        match &self.data {
            Data::Pairs {
                original, current, ..
            }
            | Data::Velocity { original, current } => {
                (original[k] - pose.transform_point(&current[k])).norm()
            }
            Data::Image {
                current,
                lifted: Some(lifted),
                ..
            } => (lifted[k] - pose.transform_point(&current[k])).norm(),
            Data::Image {
                camera: cam,
                current,
                image,
                ..
            } => cam
                .project(&pose.transform_point(&current[k]))
                .map(|m| (m - image[k]).norm())
                .unwrap_or(f64::INFINITY),
        }
    }

    /// The outlier threshold implied by the noise model, if any: K times
    /// the largest per-axis standard deviation of a residual
    /// (`√(λ_max(Σ_λ) + λ_max(Σ_c))` for pairs, σ_image for image points).
    fn noise_threshold(&self) -> Option<f64> {
        match &self.data {
            Data::Pairs {
                weighted: Some(wp), ..
            }
            | Data::Image {
                lifted_pairs: Some(wp),
                ..
            } => {
                let lmax =
                    |m: &Matrix3<f64>| nalgebra::SymmetricEigen::new(*m).eigenvalues.max().max(0.0);
                let worst = wp
                    .iter()
                    .map(|p| (lmax(&p.original_cov) + lmax(&p.current_cov)).sqrt())
                    .fold(0.0, f64::max);
                (worst > 0.0).then_some(robust::THRESHOLD_SIGMAS * worst)
            }
            Data::Image {
                lifted: None,
                image_sigma: Some(s),
                ..
            } => Some(robust::THRESHOLD_SIGMAS * s),
            _ => None,
        }
    }

    /// Robust classification, where its cut came from ([`Cut`]) and the
    /// threshold to report.
    fn robust(&self, settings: &RobustSettings) -> Result<Classification> {
        let (threshold, source, reported) =
            match (settings.threshold, self.noise_threshold(), &self.data) {
                (Some(t), ..) => (Some(t), Cut::Given, None),
                (
                    None,
                    Some(t),
                    Data::Pairs {
                        weighted: Some(_), ..
                    }
                    | Data::Image {
                        lifted_pairs: Some(_),
                        ..
                    },
                ) => (Some(robust::THRESHOLD_SIGMAS), Cut::OwnNoise, Some(t)),
                (
                    None,
                    Some(_),
                    Data::Image {
                        weighted: Some(_), ..
                    },
                ) => (Some(robust::THRESHOLD_SIGMAS), Cut::OwnNoise, None),
                (None, Some(t), _) => (Some(t), Cut::Noise, None),
                (None, None, _) => (None, Cut::Residuals, None),
            };
        let ropts = robust::RobustOptions {
            threshold,
            ..robust::RobustOptions::default()
        };
        let fit = |idx: &[usize]| self.fit(idx).map(|f| f.pose);
        if let (Cut::Residuals, Data::Pairs { weighted: None, .. }, Some(shapes)) =
            (source, &self.data, &self.shapes)
        {
            let shaped = robust::shape::robust_fit_shaped(shapes, fit, &ropts)?;
            let threshold = shaped.fit.threshold;
            return Ok(Classification {
                fit: shaped.fit,
                cut: Cut::Shaped(shaped.structure, shaped.log_likelihood_ratio),
                threshold,
                shape_studentized: shaped.shape_studentized,
            });
        }
        let out = match &self.data {
            Data::Pairs {
                original,
                current,
                weighted: Some(wp),
            } if source == Cut::OwnNoise => robust::robust_fit(
                &robust::WeightedPairs::new(wp, original, current, fit),
                &ropts,
            )?,
            Data::Pairs {
                original, current, ..
            } => robust::robust_fit(
                &robust::PointPairs {
                    original,
                    current,
                    fit,
                },
                &ropts,
            )?,
            Data::Image {
                current,
                lifted: Some(lifted),
                lifted_pairs: Some(wp),
                ..
            } if source == Cut::OwnNoise => robust::robust_fit(
                &robust::WeightedPairs::new(wp, lifted, current, fit),
                &ropts,
            )?,
            Data::Image {
                current,
                lifted: Some(lifted),
                ..
            } => robust::robust_fit(
                &robust::PointPairs {
                    original: lifted,
                    current,
                    fit,
                },
                &ropts,
            )?,
            Data::Image {
                camera: cam,
                current,
                image,
                lifted: None,
                weighted: Some(pts),
                image_sigma: Some(sigma),
                ..
            } if source == Cut::OwnNoise => robust::robust_fit(
                &robust::WeightedImagePoints::new(cam, pts, current, image, *sigma, fit),
                &ropts,
            )?,
            Data::Image {
                camera: cam,
                current,
                image,
                lifted: None,
                ..
            } => robust::robust_fit(&robust::ImagePoints::new(cam, current, image, fit), &ropts)?,
            Data::Velocity { .. } => {
                return Err(Error::invalid(
                    "estimator",
                    "the robust estimator is for internal and camera sessions",
                ))
            }
        };
        let reported = match (reported, &self.data) {
            (Some(t), _) => t,
            // image points judged by their own noise: the cut in px along
            // the noisiest direction of the noisiest point, at the fit
            (
                None,
                Data::Image {
                    camera: cam,
                    weighted: Some(pts),
                    image_sigma: Some(sigma),
                    ..
                },
            ) if source == Cut::OwnNoise => {
                let mut worst: f64 = 0.0;
                for p in pts {
                    let (_, c) = weighted::image_residual(cam, p, &out.model, *sigma)?;
                    let l = nalgebra::SymmetricEigen::new(c).eigenvalues.max();
                    worst = worst.max(l.max(0.0).sqrt());
                }
                robust::THRESHOLD_SIGMAS * worst
            }
            (None, _) => out.threshold,
        };
        Ok(Classification {
            fit: out,
            cut: source,
            threshold: reported,
            shape_studentized: Vec::new(),
        })
    }
}

/// A robust classification and how to report it.
struct Classification {
    fit: robust::RobustFit<Pose>,
    /// Where its cut came from.
    cut: Cut,
    /// The threshold to report (mm or px; for [`Cut::OwnNoise`] the cut
    /// along the noisiest direction of the noisiest point).
    threshold: f64,
    /// [`Cut::Shaped`]: per outlier index, its studentised prediction
    /// error in the joint readings' noise shape (σ̂ units).
    shape_studentized: Vec<(usize, f64)>,
}

/// Where the robust estimator's cut came from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Cut {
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

/// The session's points for its method, without the excluded labels.
fn prepare<'o>(
    spec: &SessionSpec,
    samples: &[Sample],
    opts: &'o EstimateOptions,
) -> Result<Prepared<'o>> {
    let mut shapes = None;
    let (labels, data) = match spec.method {
        Method::Internal | Method::Velocity => {
            let pairs = pairs_for(spec, samples)?;
            if spec.method == Method::Internal
                && opts.noise.is_none()
                && matches!(&opts.robust, Some(r) if r.threshold.is_none())
            {
                shapes = noise_shapes(spec, &pairs)?;
            }
            let weighted = match (spec.method, opts.estimator) {
                (Method::Internal, Estimator::Weighted) => {
                    let noise = opts.noise.as_ref().ok_or_else(|| {
                        Error::invalid("noise", "the weighted estimator needs a noise model")
                    })?;
                    Some(weighted_pairs(spec, &pairs, noise)?)
                }
                _ => None,
            };
            let data = if spec.method == Method::Velocity {
                Data::Velocity {
                    original: pairs.original,
                    current: pairs.current,
                }
            } else {
                Data::Pairs {
                    original: pairs.original,
                    current: pairs.current,
                    weighted,
                }
            };
            (pairs.labels, data)
        }
        Method::Camera => {
            let cam: Camera = spec
                .camera
                .ok_or_else(|| Error::invalid("camera", "a camera session needs a camera"))?;
            let latest = spec.latest(samples);
            let mut labels = Vec::new();
            let mut current = Vec::new();
            let mut image = Vec::new();
            let mut depth = Vec::new();
            let mut used = Vec::new();
            for ((frame, point), s) in &latest {
                let (Frame::Current, Some(im)) = (frame, s.image) else {
                    continue;
                };
                labels.push(*point);
                used.push(*s);
                current.push(spec.point_of(s)?);
                image.push(Vector2::from(im));
                depth.push(s.depth);
            }
            let lifted = match opts.camera_variant {
                CameraVariant::Reprojection => None,
                CameraVariant::Depth => Some(
                    depth
                        .iter()
                        .zip(&labels)
                        .zip(&image)
                        .map(|((d, l), m)| {
                            let d = d.ok_or_else(|| {
                                Error::invalid(
                                    "camera_estimator",
                                    format!("the depth variant needs `depth` on every image sample; point {l} has none"),
                                )
                            })?;
                            Ok(cam.lift(m, d)?)
                        })
                        .collect::<Result<Vec<_>>>()?,
                ),
            };
            let image_sigma = match (opts.camera_variant, opts.estimator) {
                (CameraVariant::Reprojection, Estimator::Weighted) => Some(
                    opts.noise
                        .as_ref()
                        .and_then(|n| n.image_sigma)
                        .ok_or_else(|| {
                            Error::invalid(
                                "noise.image_sigma",
                                "the weighted camera estimator needs the image noise (px)",
                            )
                        })?,
                ),
                _ => None,
            };
            // the points' own noise, when the model gives any: then every
            // point's kind needs it (as in internal sessions); an image
            // noise model alone keeps the points exact
            let weighted = match (image_sigma, opts.noise.as_ref()) {
                (Some(_), Some(n)) if n.joints_sigma.is_some() || n.position_sigma.is_some() => {
                    Some(
                        used.iter()
                            .zip(&current)
                            .zip(&image)
                            .map(|((s, c), m)| {
                                Ok(weighted::ImagePoint {
                                    image: *m,
                                    current: *c,
                                    current_cov: sample_covariance(spec, s, n)?.1,
                                })
                            })
                            .collect::<Result<Vec<_>>>()?,
                    )
                }
                _ => None,
            };
            // the depth variant's weighted fit: each lifted point's image
            // noise (zero along the optical axis, the depth being exact)
            // and its E_b1 point's own noise
            let lifted_pairs = match (&lifted, opts.estimator) {
                (Some(l), Estimator::Weighted) => {
                    let n = opts.noise.as_ref().ok_or_else(|| {
                        Error::invalid("noise", "the weighted estimator needs a noise model")
                    })?;
                    let sigma = n.image_sigma.ok_or_else(|| {
                        Error::invalid(
                            "noise.image_sigma",
                            "the weighted depth variant needs the image noise (px)",
                        )
                    })?;
                    if n.joints_sigma.is_none() && n.position_sigma.is_none() {
                        return Err(Error::invalid(
                            "noise.joints_sigma",
                            "the weighted depth variant also needs the noise of the points in E_b1 (joints_sigma, or position_sigma for positions): a lifted point's depth is exact, so the image noise alone leaves each pair's covariance singular along the camera's axis",
                        ));
                    }
                    let pairs = l
                        .iter()
                        .zip(&depth)
                        .zip(used.iter().zip(&current))
                        .map(|((lp, d), (s, c))| {
                            // every depth is there: the points were lifted
                            let d = d.ok_or_else(|| {
                                Error::invalid("camera_estimator", "a depth is missing")
                            })?;
                            Ok(WeightedPair {
                                original: *lp,
                                original_cov: cam.lift_covariance(d, sigma),
                                current: *c,
                                current_cov: sample_covariance(spec, s, n)?.1,
                            })
                        })
                        .collect::<Result<Vec<_>>>()?;
                    Some(pairs)
                }
                _ => None,
            };
            (
                labels,
                Data::Image {
                    camera: cam,
                    current,
                    image,
                    lifted,
                    lifted_pairs,
                    image_sigma,
                    weighted,
                },
            )
        }
    };
    // leave out the excluded points
    for (i, x) in opts.exclude.iter().enumerate() {
        if !labels.contains(x) {
            return Err(Error::invalid(
                format!("exclude[{i}]"),
                format!("point {x} is not among the session's usable points"),
            ));
        }
    }
    let keep: Vec<usize> = (0..labels.len())
        .filter(|&i| !opts.exclude.contains(&labels[i]))
        .collect();
    let labels = pick(&labels, &keep);
    let shapes = shapes.map(|w| pick(&w, &keep));
    let data = match data {
        Data::Pairs {
            original,
            current,
            weighted,
        } => Data::Pairs {
            original: pick(&original, &keep),
            current: pick(&current, &keep),
            weighted: weighted.map(|w| pick(&w, &keep)),
        },
        Data::Velocity { original, current } => Data::Velocity {
            original: pick(&original, &keep),
            current: pick(&current, &keep),
        },
        Data::Image {
            camera,
            current,
            image,
            lifted,
            lifted_pairs,
            image_sigma,
            weighted,
        } => Data::Image {
            camera,
            current: pick(&current, &keep),
            image: pick(&image, &keep),
            lifted: lifted.map(|l| pick(&l, &keep)),
            lifted_pairs: lifted_pairs.map(|l| pick(&l, &keep)),
            image_sigma,
            weighted: weighted.map(|w| pick(&w, &keep)),
        },
    };
    if let Data::Image { .. } = data {
        if labels.len() < 4 {
            return Err(Error::Core(crate::core::Error::degenerate(format!(
                "{} current samples with an image point, at least 4 non-collinear are needed",
                labels.len()
            ))));
        }
    }
    if labels.is_empty() {
        return Err(Error::Core(crate::core::Error::degenerate(
            "every point is excluded",
        )));
    }
    // As for the other methods: fewer than 3 pairs, or coincident or
    // collinear points, do not determine T_bb1 (the velocity iteration
    // would answer a minimum-norm guess).
    if let Data::Velocity { original, current } = &data {
        crate::core::calib::geometry::check_pairs(original, current)?;
    }
    Ok(Prepared {
        labels,
        data,
        opts,
        shapes,
    })
}

/// Each pair's noise shape for the robust classification without a noise
/// model: `J_p J_pᵀ` of its readings at 1 rad on every joint (mm² per
/// rad²), zero for a grid point; `None` when a point was given as a
/// position (whose noise has no shape the session knows).
fn noise_shapes(spec: &SessionSpec, pairs: &Pairs) -> Result<Option<Vec<WeightedPair>>> {
    let unit = vec![1.0; spec.chain.dof()];
    let shape = |s: &Sample| -> Result<Option<Matrix3<f64>>> {
        match &s.joints {
            Some(q) => Ok(Some(weighted::point_covariance(&spec.chain, q, &unit)?.1)),
            None => Ok(None),
        }
    };
    let mut out = Vec::with_capacity(pairs.labels.len());
    for i in 0..pairs.labels.len() {
        let original_cov = match &pairs.original_sample[i] {
            Some(s) => match shape(s)? {
                Some(c) => c,
                None => return Ok(None),
            },
            None => Matrix3::zeros(),
        };
        let Some(current_cov) = shape(&pairs.current_sample[i])? else {
            return Ok(None);
        };
        out.push(WeightedPair {
            original: pairs.original[i],
            original_cov,
            current: pairs.current[i],
            current_cov,
        });
    }
    Ok(Some(out))
}

/// Whether the options fit the session's method: the camera's reprojection
/// estimator has no closed form, velocity sessions have no weighted or
/// robust estimator. Errors name the option.
pub fn check_options(method: Method, opts: &EstimateOptions) -> Result<()> {
    if method == Method::Camera
        && opts.camera_variant == CameraVariant::Reprojection
        && opts.points.solver == Solver::ClosedForm
    {
        return Err(Error::invalid(
            "solver",
            "the camera's reprojection estimator has no closed form; it refines a closed-form start by Gauss–Newton, then Levenberg–Marquardt where that does not converge (leave `solver` out, or use camera_estimator `depth`)",
        ));
    }
    if method == Method::Velocity && opts.robust.is_some() {
        return Err(Error::invalid(
            "estimator",
            "the robust estimator is for internal and camera sessions",
        ));
    }
    if method == Method::Velocity && opts.estimator == Estimator::Weighted {
        return Err(Error::invalid(
            "estimator",
            "velocity sessions have no weighted estimator",
        ));
    }
    Ok(())
}

/// Runs the session's estimator on its samples: the ordinary fit, or the
/// robust one (classification, then the ordinary fit on the inliers), with
/// its leave-one-out validation and weakest directions.
pub fn estimate(
    spec: &SessionSpec,
    samples: &[Sample],
    opts: &EstimateOptions,
) -> Result<EstimateResult> {
    check_options(spec.method, opts)?;
    let prepared = prepare(spec, samples, opts)?;
    let all: Vec<usize> = (0..prepared.len()).collect();
    let (fitted, robust_report) = match &opts.robust {
        None => (all, None),
        Some(settings) => {
            let c = prepared.robust(settings)?;
            (c.fit.inliers.clone(), Some(c))
        }
    };
    let fit = prepared.fit(&fitted)?;
    let robust = robust_report.map(|c| {
        let Classification {
            fit: out,
            cut: source,
            threshold,
            shape_studentized,
        } = c;
        // each pair's residual in σ of its own covariance, against the fit
        let own_sigmas = match (&prepared.data, source) {
            (
                Data::Pairs {
                    weighted: Some(wp), ..
                }
                | Data::Image {
                    lifted_pairs: Some(wp),
                    ..
                },
                Cut::OwnNoise,
            ) => weighted::mahalanobis(wp, &fit.pose).ok(),
            (
                Data::Image {
                    camera: cam,
                    weighted: Some(pts),
                    image_sigma: Some(sigma),
                    ..
                },
                Cut::OwnNoise,
            ) => weighted::image_mahalanobis(cam, pts, &fit.pose, *sigma).ok(),
            _ => None,
        };
        let unit = match &prepared.data {
            Data::Image { lifted: None, .. } => "px",
            _ => "mm",
        };
        let why = |o: Option<&robust::Outlier>| match (source, out.scale, out.critical) {
            (Cut::Given, ..) => "the given outlier_threshold".to_string(),
            (Cut::Noise | Cut::OwnNoise, ..) => {
                format!("{} σ of the noise model", robust::THRESHOLD_SIGMAS)
            }
            (_, Some(scale), Some(critical)) => {
                let off = o
                    .and_then(|o| o.studentized)
                    .map_or(String::new(), |z| format!("{z:.1} σ̂ off the fit on the inliers, "));
                format!(
                    "{off}cut {critical:.2} σ̂ with σ̂ = {scale:.6} {unit} from {} inliers: the F-test at {:e} over {} points",
                    fitted.len(),
                    robust::FAMILY_ALPHA,
                    prepared.len()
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
            inliers: pick(&prepared.labels, &fitted),
            outliers: (0..prepared.len())
                .filter(|i| fitted.binary_search(i).is_err())
                .map(|i| {
                    let r = prepared.error(&fit.pose, i);
                    let o = out.outliers.iter().find(|o| o.index == i);
                    let group = o.and_then(|o| o.group).and_then(|g| out.groups.get(g));
                    let reason = match group {
                        Some(g) => {
                            let mut text = format!(
                            "left the fit with points {:?}: together they fail the joint F-test (F = {:.1}, cut {:.1}: the level {:e} over every group of {} of those {} points); residual {r:.6} {unit}, per-point threshold {threshold:.6} {unit} ({})",
                            pick(&prepared.labels, &g.members),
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
                        point: prepared.labels[i],
                        residual: r,
                        reason,
                    }
                })
                .collect(),
            threshold,
            scale: out.scale,
        }
    });
    // leave-one-out over the fitted points
    let validation = validation::leave_one_out(
        fitted.len(),
        |others| {
            let idx: Vec<usize> = others.iter().map(|&j| fitted[j]).collect();
            prepared.fit(&idx).map(|f| f.pose)
        },
        |pose, k| prepared.error(pose, fitted[k]),
    )
    .map(|v| ValidationReport {
        loo_rms: v.loo_rms,
        worst_point: prepared.labels[fitted[v.worst]],
        worst_error: v.worst_error,
    });
    let weakest = fit
        .quality
        .as_ref()
        .and_then(|q| weakest::weakest(&q.covariance));
    let (solver, parameterization) = prepared.solver();
    let mut camera_report = fit.camera;
    if let Data::Image { lifted, .. } = &prepared.data {
        let mut c = camera_report.unwrap_or(CameraReport {
            variant: CameraVariant::Depth,
            coplanar: false,
            ambiguous: false,
            alternative: None,
            internal: None,
        });
        if lifted.is_some() {
            c.variant = CameraVariant::Depth;
        }
        // Method 1 alongside, when the session's samples also give pairs.
        if let Ok(pairs) = spec.pairs(samples) {
            if let Ok(e) =
                points::estimate(&pairs.original, &pairs.current, &points::Options::default())
            {
                let (dp, dr) = fit.pose.distance(&e.base_from_current);
                c.internal = Some(InternalCheck {
                    estimate: e,
                    position_disagreement: dp,
                    rotation_disagreement: dr,
                });
            }
        }
        camera_report = Some(c);
    }
    let estimator = match &prepared.data {
        Data::Image {
            lifted: Some(_),
            lifted_pairs: None,
            ..
        }
        | Data::Velocity { .. } => Estimator::LeastSquares,
        _ => opts.estimator,
    };
    Ok(EstimateResult {
        method: spec.method,
        estimator,
        robust,
        solver,
        parameterization,
        base_from_current: fit.pose,
        labels: pick(&prepared.labels, &fitted),
        iterations: fit.iterations,
        converged: fit.converged,
        quality: fit.quality,
        validation,
        weakest,
        camera: camera_report,
        velocity: fit.velocity,
    })
}

/// Covariance (mm²) of the point a sample measures: `J_p Σ_θ J_pᵀ` for
/// joint readings, `σ² I` for positions.
fn sample_covariance(
    spec: &SessionSpec,
    s: &Sample,
    noise: &NoiseModel,
) -> Result<(Vector3<f64>, Matrix3<f64>)> {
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
            Ok((Vector3::from(*p), Matrix3::identity() * (sig * sig)))
        }
        (None, None) => Err(Error::invalid(
            "samples",
            "a sample has neither joints nor position",
        )),
    }
}

fn weighted_pairs(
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
