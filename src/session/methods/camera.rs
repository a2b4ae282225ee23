//! Method 2, a fixed external camera (SPEC §5): perspective-n-point on the
//! current samples' image points ([`camera::estimate_pnp`]; weighted, with
//! the points' own noise carried into the image when the noise model gives
//! it, [`weighted::estimate_pnp_weighted`]) or the thesis' lifted variant
//! (image points lifted with their known depth, then method 1), with
//! method 1 alongside when the samples also give pairs.
//!
//! A session created with `cameras` fits T_bb1 jointly over the views of
//! every camera ([`camera::estimate_pnp_multi`], the model check by
//! [`camera::multi_pnp_model_check`]): each sample names its camera, the
//! latest sample of each point and camera is one view, and the answer
//! gives each residual's camera. The depth variant, the robust estimator
//! and the points' own noise carried into the image take one camera.

use std::collections::BTreeMap;

use nalgebra::{Vector2, Vector3};

use crate::core::calib::camera::{self, Camera as FixedCamera};
use crate::core::calib::points;
use crate::core::calib::robust;
use crate::core::calib::weighted::{self, WeightedPair};
use crate::core::pose::Pose;
use crate::session::estimate::{
    classify_pairs, kept, pick, points_solver, run, sample_covariance, CameraReport, CameraVariant,
    Classification, Cut, EstimateOptions, Estimator, Fit, InternalCheck, ModelCheck, Observations,
    RobustSettings,
};
use crate::session::{Error, Frame, Method, Result, Sample, SessionSpec};

use super::{MethodModule, Pairing};

/// Method `camera`.
pub struct Camera;

impl MethodModule for Camera {
    fn name(&self) -> &'static str {
        "camera"
    }

    fn summary(&self) -> &'static str {
        "A fixed camera (SPEC §5): image points of the points touched from E_b1"
    }

    fn takes(&self) -> &'static [&'static str] {
        &["cameras"]
    }

    fn needs(&self) -> &'static [(&'static str, &'static str)] {
        &[(
            "camera|cameras",
            r#"{"type": "object", "required": ["pose"], "properties": {"pose": {"type": "object"}}}"#,
        )]
    }

    fn check_session(&self, spec: &SessionSpec) -> Result<()> {
        if spec.cameras.is_empty() {
            return Err(Error::invalid(
                "camera",
                "is required for sessions of method `camera` (or `cameras`)",
            ));
        }
        for (i, c) in spec.cameras.iter().enumerate() {
            if !c.pose_given {
                let member = if spec.setup.several_cameras {
                    format!("cameras[{i}].pose")
                } else {
                    "camera.pose".to_string()
                };
                return Err(Error::invalid(
                    member,
                    "is required for sessions of method `camera` (a camera-calibration session finds it)",
                ));
            }
        }
        Ok(())
    }

    fn check_sample(&self, _spec: &SessionSpec, _field: &str, _s: &Sample) -> Result<()> {
        Ok(())
    }

    fn count_pairs(&self, _spec: &SessionSpec, latest: &BTreeMap<(Frame, i64), &Sample>) -> usize {
        latest
            .iter()
            .filter(|((frame, _), s)| *frame == Frame::Current && s.image.is_some())
            .count()
    }

    fn pairing(&self, spec: &SessionSpec) -> Pairing {
        Pairing {
            current_image_only: true,
            grid_points: spec.grid.as_ref().map_or(0, |g| g.len() as i64),
            ..Pairing::default()
        }
    }

    fn takes_option(&self, option: &str) -> bool {
        option == "camera_estimator"
    }

    fn every_sample(&self, spec: &SessionSpec) -> bool {
        // the views of one point by several cameras share its label
        spec.cameras.len() > 1
    }

    fn check_options(&self, opts: &EstimateOptions) -> Result<()> {
        if opts.camera_variant == CameraVariant::Reprojection
            && opts.points.solver == points::Solver::ClosedForm
        {
            return Err(Error::invalid(
                "solver",
                "the camera's reprojection estimator has no closed form; it refines a closed-form start by Gauss–Newton, then Levenberg–Marquardt where that does not converge (leave `solver` out, or use camera_estimator `depth`)",
            ));
        }
        Ok(())
    }

    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<crate::session::Estimated> {
        let obs = ImageObservations::prepare(spec, samples, opts)?;
        run(Method::Camera, spec, samples, opts, &obs)
    }
}

/// Image points of the current samples.
struct ImageObservations<'o> {
    labels: Vec<i64>,
    camera: FixedCamera,
    /// Every camera of the session, and the camera of each observation
    /// (`None` with one camera).
    cameras: Vec<FixedCamera>,
    view_camera: Option<Vec<usize>>,
    current: Vec<Vector3<f64>>,
    image: Vec<Vector2<f64>>,
    /// Lifted points (E_b, mm) for the depth variant.
    lifted: Option<Vec<Vector3<f64>>>,
    /// The depth variant's pairs (lifted, current) with their
    /// covariances, for its weighted fit.
    lifted_pairs: Option<Vec<WeightedPair>>,
    image_sigma: Option<f64>,
    /// For the weighted fit, when the noise model also gives the noise of
    /// the points in E_b1: each point with its covariance.
    weighted: Option<Vec<weighted::ImagePoint>>,
    opts: &'o EstimateOptions,
}

impl<'o> ImageObservations<'o> {
    fn prepare(
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &'o EstimateOptions,
    ) -> Result<ImageObservations<'o>> {
        let cam: FixedCamera = spec
            .cameras
            .first()
            .map(|c| c.camera)
            .ok_or_else(|| Error::invalid("camera", "a camera session needs a camera"))?;
        let several = spec.setup.several_cameras || spec.cameras.len() > 1;
        if several {
            one_camera_only(spec, opts)?;
        }
        // the latest current sample of each point and camera is a view
        let mut latest: BTreeMap<(i64, usize), &Sample> = BTreeMap::new();
        for s in samples.iter().filter(|s| s.frame == Frame::Current) {
            latest.insert((s.point, s.camera_index()), s);
        }
        let mut labels = Vec::new();
        let mut current = Vec::new();
        let mut image = Vec::new();
        let mut depth = Vec::new();
        let mut used = Vec::new();
        let mut view_camera = Vec::new();
        for ((point, k), s) in &latest {
            let Some(im) = s.image else {
                continue;
            };
            labels.push(*point);
            used.push(*s);
            current.push(spec.point_of(s)?);
            image.push(Vector2::from(im));
            depth.push(s.depth);
            view_camera.push(*k);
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
        // point's kind needs it (as in internal sessions); an image noise
        // model alone keeps the points exact
        let weighted = match (image_sigma, opts.noise.as_ref()) {
            (Some(_), Some(n)) if n.joints_sigma.is_some() || n.position_sigma.is_some() => Some(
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
            ),
            _ => None,
        };
        // the depth variant's weighted fit: each lifted point's image noise
        // (zero along the optical axis, the depth being exact) and its E_b1
        // point's own noise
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
        // leave out the excluded points
        let keep = kept(&labels, &opts.exclude)?;
        let labels = pick(&labels, &keep);
        if labels.len() < 4 {
            return Err(Error::Core(crate::core::Error::degenerate(format!(
                "{} current samples with an image point, at least 4 non-collinear are needed",
                labels.len()
            ))));
        }
        Ok(ImageObservations {
            labels,
            camera: cam,
            cameras: spec.cameras.iter().map(|c| c.camera).collect(),
            view_camera: several.then(|| pick(&view_camera, &keep)),
            current: pick(&current, &keep),
            image: pick(&image, &keep),
            lifted: lifted.map(|l| pick(&l, &keep)),
            lifted_pairs: lifted_pairs.map(|l| pick(&l, &keep)),
            image_sigma,
            weighted: weighted.map(|w| pick(&w, &keep)),
            opts,
        })
    }

    /// The reprojection estimator (PnP, then the weighted fit when the
    /// image noise is given) on the points `idx`.
    fn fit_reprojection(&self, idx: &[usize]) -> crate::core::Result<Fit> {
        let opts = self.opts;
        if let Some(views) = self.views(idx) {
            let e = camera::estimate_pnp_multi(
                &self.cameras,
                &views,
                &camera::CameraOptions {
                    stopping: opts.points.stopping,
                    initial: opts.points.initial,
                    image_sigma: self.image_sigma,
                },
            )?;
            let mut f = Fit::of(e.estimate);
            f.camera = Some(CameraReport {
                variant: CameraVariant::Reprojection,
                coplanar: false,
                ambiguous: false,
                alternative: None,
                internal: None,
            });
            return Ok(f);
        }
        let cam = &self.camera;
        let e = camera::estimate_pnp(
            cam,
            &pick(&self.current, idx),
            &pick(&self.image, idx),
            &camera::CameraOptions {
                stopping: opts.points.stopping,
                initial: opts.points.initial,
                image_sigma: self.image_sigma,
            },
        )?;
        let mut f = match (&self.weighted, self.image_sigma) {
            // the PnP fit starts the weighted one, which carries the
            // points' own noise into the image
            (Some(pts), Some(sigma)) => {
                let w = weighted::estimate_pnp_weighted(
                    cam,
                    &pick(pts, idx),
                    sigma,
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
}

impl ImageObservations<'_> {
    /// With several cameras, the views of the observations `idx`.
    fn views(&self, idx: &[usize]) -> Option<Vec<camera::View>> {
        let cams = self.view_camera.as_ref()?;
        Some(
            idx.iter()
                .map(|&i| camera::View {
                    camera: cams[i],
                    current: self.current[i],
                    image: self.image[i],
                })
                .collect(),
        )
    }

    /// The camera of observation `k`.
    fn camera_of(&self, k: usize) -> &FixedCamera {
        match &self.view_camera {
            Some(c) => &self.cameras[c[k]],
            None => &self.camera,
        }
    }
}

/// What takes one camera: the depth variant, the robust estimator, the
/// points' own noise carried into the image.
fn one_camera_only(spec: &SessionSpec, opts: &EstimateOptions) -> Result<()> {
    let n = spec.cameras.len();
    if opts.camera_variant == CameraVariant::Depth {
        return Err(Error::invalid(
            "camera_estimator",
            format!("the depth variant lifts the points of one camera; with several cameras ({n}) use `reprojection`"),
        ));
    }
    if opts.robust.is_some() {
        return Err(Error::invalid(
            "estimator",
            format!("the robust estimator classifies the points of one camera; with several cameras ({n}) use `least-squares` or `weighted`"),
        ));
    }
    if let Some(noise) = &opts.noise {
        for (given, member) in [
            (noise.joints_sigma.is_some(), "noise.joints_sigma"),
            (noise.position_sigma.is_some(), "noise.position_sigma"),
        ] {
            if given {
                return Err(Error::invalid(
                    member,
                    format!("the points' own noise is carried into the image of one camera; with several cameras ({n}) the weighted estimator takes `noise.image_sigma` alone"),
                ));
            }
        }
    }
    Ok(())
}

impl Observations for ImageObservations<'_> {
    fn labels(&self) -> &[i64] {
        &self.labels
    }

    fn cameras_of(&self) -> Option<&[usize]> {
        self.view_camera.as_deref()
    }

    fn solver(&self) -> (&'static str, &'static str) {
        match (&self.lifted, &self.lifted_pairs) {
            (_, Some(_)) => ("levenberg-marquardt", "quaternion"),
            (Some(_), None) => points_solver(&self.opts.points),
            // the PnP refinement: Gauss–Newton with the Armijo rule, then
            // Levenberg–Marquardt where Gauss–Newton does not converge
            (None, None) => ("gauss-newton+levenberg-marquardt", "quaternion"),
        }
    }

    fn fit(&self, idx: &[usize]) -> crate::core::Result<Fit> {
        let opts = self.opts;
        match (&self.lifted, &self.lifted_pairs) {
            (_, Some(wp)) => Ok(Fit::of(weighted::estimate_weighted(
                &pick(wp, idx),
                &weighted::WeightedOptions {
                    stopping: opts.points.stopping,
                    initial: opts.points.initial,
                },
            )?)),
            (Some(lifted), None) => Ok(Fit::of(points::estimate(
                &pick(lifted, idx),
                &pick(&self.current, idx),
                &opts.points,
            )?)),
            (None, None) => self.fit_reprojection(idx),
        }
    }

    fn error(&self, pose: &Pose, k: usize) -> f64 {
        match &self.lifted {
            Some(lifted) => (lifted[k] - pose.transform_point(&self.current[k])).norm(),
            None => self
                .camera_of(k)
                .project(&pose.transform_point(&self.current[k]))
                .map(|m| (m - self.image[k]).norm())
                .unwrap_or(f64::INFINITY),
        }
    }

    fn unit(&self) -> &'static str {
        match &self.lifted {
            Some(_) => "mm",
            None => "px",
        }
    }

    fn classify(&self, settings: &RobustSettings) -> Result<Classification> {
        let fit = |idx: &[usize]| self.fit(idx).map(|f| f.pose);
        if let Some(lifted) = &self.lifted {
            return classify_pairs(
                lifted,
                &self.current,
                self.lifted_pairs.as_deref(),
                None,
                settings,
                fit,
            );
        }
        let cam = &self.camera;
        let own = match (&self.weighted, self.image_sigma) {
            (Some(pts), Some(sigma)) => Some((pts, sigma)),
            _ => None,
        };
        let (threshold, source) = match (settings.threshold, self.image_sigma, own) {
            (Some(t), ..) => (Some(t), Cut::Given),
            (None, Some(_), Some(_)) => (Some(robust::THRESHOLD_SIGMAS), Cut::OwnNoise),
            (None, Some(s), None) => (Some(robust::THRESHOLD_SIGMAS * s), Cut::Noise),
            (None, None, _) => (None, Cut::Residuals),
        };
        let ropts = robust::RobustOptions {
            threshold,
            ..robust::RobustOptions::default()
        };
        let out = match own {
            Some((pts, sigma)) if source == Cut::OwnNoise => robust::robust_fit(
                &robust::WeightedImagePoints::new(cam, pts, &self.current, &self.image, sigma, fit),
                &ropts,
            )?,
            _ => robust::robust_fit(
                &robust::ImagePoints::new(cam, &self.current, &self.image, fit),
                &ropts,
            )?,
        };
        let threshold = match own {
            // image points judged by their own noise: the cut in px along
            // the noisiest direction of the noisiest point, at the fit
            Some((pts, sigma)) if source == Cut::OwnNoise => {
                let mut worst: f64 = 0.0;
                for p in pts {
                    let (_, c) = weighted::image_residual(cam, p, &out.model, sigma)?;
                    let l = nalgebra::SymmetricEigen::new(c).eigenvalues.max();
                    worst = worst.max(l.max(0.0).sqrt());
                }
                robust::THRESHOLD_SIGMAS * worst
            }
            _ => out.threshold,
        };
        Ok(Classification {
            fit: out,
            cut: source,
            threshold,
            shape_studentized: Vec::new(),
        })
    }

    fn own_sigmas(&self, pose: &Pose) -> Option<Vec<f64>> {
        match (&self.lifted_pairs, &self.weighted, self.image_sigma) {
            (Some(wp), ..) => weighted::mahalanobis(wp, pose).ok(),
            (None, Some(pts), Some(sigma)) => {
                weighted::image_mahalanobis(&self.camera, pts, pose, sigma).ok()
            }
            _ => None,
        }
    }

    fn model_check(
        &self,
        spec: &SessionSpec,
        pose: &Pose,
        fitted: &[usize],
        significance: f64,
    ) -> Option<crate::core::Result<ModelCheck>> {
        if let Some(wp) = &self.lifted_pairs {
            // the depth variant's weighted pairs: χ² of the lifted pairs
            let joints = vec![(None, None); wp.len()];
            return Some(super::internal::pairs_model_check(
                spec,
                wp,
                &joints,
                pose,
                fitted,
                significance,
            ));
        }
        let sigma = self.image_sigma?;
        if let Some(views) = self.views(fitted) {
            return Some(camera::multi_pnp_model_check(
                &self.cameras,
                &views,
                pose,
                sigma,
                significance,
            ));
        }
        let current = pick(&self.current, fitted);
        let image = pick(&self.image, fitted);
        Some(match &self.weighted {
            // the image noise alone: the check of the PnP estimate, with its
            // radial and port candidates
            None => {
                camera::pnp_model_check(&self.camera, &current, &image, pose, sigma, significance)
            }
            // the points' own noise carried into the image too: each
            // residual whitened by its own covariance
            Some(pts) => {
                image_model_check(&self.camera, &pick(pts, fitted), pose, sigma, significance)
            }
        })
    }

    fn estimator(&self, named: Estimator) -> Estimator {
        match (&self.lifted, &self.lifted_pairs) {
            (Some(_), None) => Estimator::LeastSquares,
            _ => named,
        }
    }

    fn finish(&self, spec: &SessionSpec, samples: &[Sample], fit: &mut Fit) {
        let mut c = fit.camera.take().unwrap_or(CameraReport {
            variant: CameraVariant::Depth,
            coplanar: false,
            ambiguous: false,
            alternative: None,
            internal: None,
        });
        if self.lifted.is_some() {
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
        fit.camera = Some(c);
    }
}

/// The model check of a weighted PnP fit whose points carry their own
/// noise: each image residual whitened by `C_i = σ² I + H_i R Σ_i Rᵀ H_iᵀ`
/// (as the weighted fit uses it), the pose Jacobian alike, dof `2n − 6`,
/// and the radial and port candidates whitened the same way.
fn image_model_check(
    camera: &FixedCamera,
    pts: &[weighted::ImagePoint],
    pose: &Pose,
    sigma: f64,
    significance: f64,
) -> crate::core::Result<ModelCheck> {
    use crate::core::calib::camera::check::{camera_candidates, Fitted, Row};
    use crate::core::calib::model_check::{self, Evidence};
    use crate::core::rotation::skew;
    use nalgebra::{DMatrix, DVector, Matrix2};
    let n = pts.len();
    let mut res = DVector::zeros(2 * n);
    let mut jac = DMatrix::zeros(2 * n, 6);
    let mut whiten = Vec::with_capacity(n);
    let mut rows = Vec::with_capacity(n);
    let cb = camera.camera_from_base();
    for (i, p) in pts.iter().enumerate() {
        let (r, c) = weighted::image_residual(camera, p, pose, sigma)?;
        let l = c.cholesky().ok_or_else(|| {
            crate::core::Error::singular_at(
                format!("image point {i}: its covariance is not positive definite"),
                i,
            )
        })?;
        let w: Matrix2<f64> = l
            .l()
            .solve_lower_triangular(&Matrix2::identity())
            .ok_or_else(|| {
                crate::core::Error::singular_at(format!("image point {i}: no whitening"), i)
            })?;
        let pb = pose.transform_point(&p.current);
        let (_, h) = camera.project_with_jacobian(&pb)?;
        let rc = pose.rotation * p.current;
        let jp = w * h;
        let jr = -(w * h * skew(&rc));
        let rw = w * r;
        for k in 0..2 {
            res[2 * i + k] = rw[k];
            for c in 0..3 {
                jac[(2 * i + k, c)] = jp[(k, c)];
                jac[(2 * i + k, 3 + c)] = jr[(k, c)];
            }
        }
        whiten.push(w);
        rows.push(Row {
            camera: 0,
            pc: cb.transform_point(&pb),
        });
    }
    // the candidates' columns in pixels (σ = 1), whitened per point
    let mut candidates =
        camera_candidates(std::slice::from_ref(camera), &rows, 1.0, Fitted::default())?;
    for c in &mut candidates {
        if let Evidence::Columns { columns, .. } = &mut c.evidence {
            for (i, w) in whiten.iter().enumerate() {
                let block = w * columns.rows(2 * i, 2);
                columns.rows_mut(2 * i, 2).copy_from(&block);
            }
        }
    }
    model_check::check(&res, &jac, &candidates, significance)
}
