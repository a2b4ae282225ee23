//! The Monte Carlo of `recal simulate`: seeded trials of one setting
//! (scenario, method, estimator, noise, subset), their error statistics and
//! the Cramér–Rao bound of the setting.
//!
//! Reproducibility: trial `k` draws from its own stream,
//! `ChaCha8Rng::seed_from_u64(seed)` with `set_stream(k)`, in a fixed order
//! (every joint of every original reading, point by point, then every joint
//! of every current reading, then `u, v` of every image point of E_b, then of E_b1), whatever the
//! method; so results do not depend on how trials are split over threads,
//! and different methods see the same joint noise (common random numbers).

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::noise::NoiseModel;
use super::scenario::Scenario;
use super::stats::{angle_difference, Summary};
use crate::core::calib::{camera, points, robust, velocity, weighted};
use crate::core::pose::Pose;
use crate::core::rotation;
use crate::core::Error;

/// Calibration method simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Method 1, internal sensors (SPEC §4).
    Internal,
    /// Method 2 as the thesis does it (3.27)–(3.30): both frames' touched
    /// points are projected by the camera, image noise added, lifted back
    /// with their known depth, then method 1.
    CameraDepth,
    /// Method 2 as a real camera allows (SPEC §5): perspective-n-point from
    /// the image points and the points known in E_b1.
    Camera,
    /// Method 3, velocity space (SPEC §6).
    Velocity,
}

/// Estimator used on each trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// The thesis' unweighted least squares (method 1, closed form then
    /// Levenberg–Marquardt), or the method's own estimator.
    LeastSquares,
    /// Maximum likelihood with the propagated covariances
    /// ([`weighted::estimate_weighted`]).
    Weighted,
    /// Consensus over minimal sets, then least squares on the inliers
    /// ([`robust::robust_fit`]); internal and camera (PnP) methods.
    Robust,
}

/// One setting of the simulation.
#[derive(Debug, Clone)]
pub struct Setting<'a> {
    pub scenario: &'a Scenario,
    pub method: Method,
    pub estimator: EstimatorKind,
    /// Joint noise from `noise.joints`, image noise from `image`.
    pub noise: NoiseModel,
    /// Subtract the known mean of the noise from every reading.
    pub known_mean: bool,
    /// The first `points` grid points are used (the thesis' subsets).
    pub points: usize,
    pub trials: usize,
    pub seed: u64,
}

/// Errors of one trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialErrors {
    /// `P_est − P_true` (mm).
    pub position: Vector3<f64>,
    /// Rotation vector of `R_est R_trueᵀ` (rad, E_b).
    pub rotation: Vector3<f64>,
    /// `ZYZ_est − ZYZ_true`, wrapped (rad).
    pub euler: [f64; 3],
    /// RMS over all grid points of `|T_est c_i − T_true c_i|` (mm).
    pub grid_rms: f64,
    pub converged: bool,
}

/// Outcome of one trial.
#[derive(Debug, Clone, PartialEq)]
pub enum Trial {
    Ok(TrialErrors),
    /// The estimator refused the data as degenerate.
    Degenerate(String),
    /// Any other error of the estimator.
    Failed(String),
}

/// The noise drawn for one trial, in the documented order.
struct Draw {
    original: Vec<Vec<f64>>,
    current: Vec<Vec<f64>>,
    image: Vec<Vector2<f64>>,
}

fn draw(setting: &Setting, trial: usize) -> Draw {
    let s = setting.scenario;
    let n = setting.points;
    let mut rng = ChaCha8Rng::seed_from_u64(setting.seed);
    rng.set_stream(trial as u64);
    let jd = setting.noise.joints;
    let jm = if setting.known_mean { jd.mean() } else { 0.0 };
    let mut read = |q: &Vec<f64>| q.iter().map(|v| v + jd.sample(&mut rng) - jm).collect();
    let original = s.joints_original[..n].iter().map(&mut read).collect();
    let current = s.joints_current[..n].iter().map(&mut read).collect();
    let id = setting.noise.image;
    let im = if setting.known_mean { id.mean() } else { 0.0 };
    let image = (0..2 * n)
        .map(|_| {
            let u = id.sample(&mut rng) - im;
            let v = id.sample(&mut rng) - im;
            Vector2::new(u, v)
        })
        .collect();
    Draw {
        original,
        current,
        image,
    }
}

fn joint_sigmas(setting: &Setting) -> Vec<f64> {
    vec![setting.noise.joints.sigma(); setting.scenario.chain.dof()]
}

fn camera_of<'a>(setting: &Setting<'a>) -> Result<&'a camera::Camera, String> {
    setting
        .scenario
        .camera
        .as_ref()
        .ok_or_else(|| format!("method {:?} needs a camera in the scenario", setting.method))
}

/// Checks that the setting can run at all (before any trial).
pub fn validate(setting: &Setting) -> Result<(), String> {
    let s = setting.scenario;
    if setting.points == 0 || setting.points > s.len() {
        return Err(format!(
            "points: {} is not in 1..={} (the scenario's grid)",
            setting.points,
            s.len()
        ));
    }
    if setting.trials == 0 {
        return Err("trials: must be at least 1".into());
    }
    match setting.method {
        Method::CameraDepth | Method::Camera => {
            camera_of(setting)?;
        }
        Method::Internal | Method::Velocity => {}
    }
    if setting.estimator == EstimatorKind::Weighted {
        if setting.method == Method::Velocity {
            return Err(
                "estimator weighted: not available for the velocity method (use internal)".into(),
            );
        }
        if setting.noise.joints.sigma() == 0.0 {
            return Err("estimator weighted: the joint noise has zero variance, so there is nothing to weight by".into());
        }
    }
    if setting.estimator == EstimatorKind::Robust
        && !matches!(setting.method, Method::Internal | Method::Camera)
    {
        return Err("estimator robust: only for the internal and camera methods".into());
    }
    if setting.method == Method::Camera {
        camera_of(setting)?;
    }
    Ok(())
}

fn outcome(r: crate::core::Result<Pose>, converged: bool, setting: &Setting) -> Trial {
    match r {
        Ok(pose) => Trial::Ok(errors_of(&pose, setting, converged)),
        Err(Error::Degenerate { reason, .. }) => Trial::Degenerate(reason),
        Err(e) => Trial::Failed(e.to_string()),
    }
}

fn errors_of(est: &Pose, setting: &Setting, converged: bool) -> TrialErrors {
    let s = setting.scenario;
    let truth = &s.base_from_current;
    let e_est = est.euler_zyz();
    let e_true = truth.euler_zyz();
    let grid_sq: f64 = s
        .current_points
        .iter()
        .map(|c| (est.transform_point(c) - truth.transform_point(c)).norm_squared())
        .sum();
    TrialErrors {
        position: est.translation - truth.translation,
        rotation: rotation::log_so3(&(est.rotation * truth.rotation.transpose())),
        euler: [0, 1, 2].map(|k| angle_difference(e_est[k], e_true[k])),
        grid_rms: (grid_sq / s.len() as f64).sqrt(),
        converged,
    }
}

/// Runs trial `k` of a validated setting.
pub fn run_trial(setting: &Setting, k: usize) -> Trial {
    let s = setting.scenario;
    let chain = &s.chain;
    let d = draw(setting, k);
    let sig = joint_sigmas(setting);
    // the robust estimator of method 1 classifies in the covariances' shape
    let shaped = setting.estimator == EstimatorKind::Robust && setting.method == Method::Internal;
    let covariances = setting.estimator == EstimatorKind::Weighted || shaped;
    // points (and covariances) from forward kinematics of the noisy readings
    let fk = |qs: &[Vec<f64>]| -> crate::core::Result<Vec<(Vector3<f64>, Matrix3<f64>)>> {
        qs.iter()
            .map(|q| {
                if covariances {
                    weighted::point_covariance(chain, q, &sig)
                } else {
                    chain.forward(q).map(|p| (p.translation, Matrix3::zeros()))
                }
            })
            .collect()
    };
    let (orig, cur) = match (fk(&d.original), fk(&d.current)) {
        (Ok(o), Ok(c)) => (o, c),
        (Err(e), _) | (_, Err(e)) => return Trial::Failed(e.to_string()),
    };
    let (orig, cur) = match setting.method {
        Method::CameraDepth => {
            let Some(cam) = s.camera.as_ref() else {
                return Trial::Failed("no camera".into());
            };
            let sigma = setting.noise.image.sigma();
            // image noise: points 0..n for E_b, n..2n for E_b1
            let lifted = |pts: &[(Vector3<f64>, Matrix3<f64>)], offset: usize| {
                pts.iter()
                    .enumerate()
                    .map(|(i, (p, c))| {
                        let uv = cam.project(p).ok()?;
                        let z = cam.depth(p);
                        let noisy = uv + d.image[offset + i];
                        Some((cam.lift(&noisy, z).ok()?, c + cam.lift_covariance(z, sigma)))
                    })
                    .collect::<Option<Vec<_>>>()
            };
            match (lifted(&orig, 0), lifted(&cur, orig.len())) {
                (Some(o), Some(c)) => (o, c),
                _ => return Trial::Failed("a point is behind the camera".into()),
            }
        }
        _ => (orig, cur),
    };
    let o: Vec<_> = orig.iter().map(|p| p.0).collect();
    let c: Vec<_> = cur.iter().map(|p| p.0).collect();
    if setting.method == Method::Camera {
        return camera_trial(setting, &cur, &d);
    }
    match (setting.method, setting.estimator) {
        (Method::Velocity, _) => {
            match velocity::estimate(&o, &c, &velocity::VelocityOptions::default()) {
                Ok(v) if v.underdetermined => Trial::Degenerate(
                    "the points do not determine the rotation (fewer than 3, coincident or collinear)".into(),
                ),
                Ok(v) => outcome(Ok(v.base_from_current), v.converged, setting),
                Err(e) => outcome(Err(e), false, setting),
            }
        }
        (_, EstimatorKind::LeastSquares) => {
            match points::estimate(&o, &c, &points::Options::default()) {
                Ok(e) => outcome(Ok(e.base_from_current), e.converged, setting),
                Err(e) => outcome(Err(e), false, setting),
            }
        }
        (Method::Internal, EstimatorKind::Robust) => {
            match robust_shaped_report(&with_covariances(&orig, &cur), &o, &c) {
                Ok(r) => outcome(Ok(r.model), true, setting),
                Err(e) => outcome(Err(e), false, setting),
            }
        }
        (_, EstimatorKind::Robust) => match robust_pairs(&o, &c) {
            Ok(p) => outcome(Ok(p), true, setting),
            Err(e) => outcome(Err(e), false, setting),
        },
        (_, EstimatorKind::Weighted) => {
            let pairs = with_covariances(&orig, &cur);
            match weighted::estimate_weighted(&pairs, &weighted::WeightedOptions::default()) {
                Ok(e) => outcome(Ok(e.base_from_current), e.converged, setting),
                Err(e) => outcome(Err(e), false, setting),
            }
        }
    }
}

/// Method-1 pairs from points with their covariances, E_b and E_b1.
fn with_covariances(
    orig: &[(Vector3<f64>, Matrix3<f64>)],
    cur: &[(Vector3<f64>, Matrix3<f64>)],
) -> Vec<weighted::WeightedPair> {
    orig.iter()
        .zip(cur)
        .map(|(a, b)| weighted::WeightedPair {
            original: a.0,
            original_cov: a.1,
            current: b.0,
            current_cov: b.1,
        })
        .collect()
}

/// Least squares on a subset of pairs.
pub(crate) fn least_squares_on(
    o: &[Vector3<f64>],
    c: &[Vector3<f64>],
    idx: &[usize],
) -> crate::core::Result<Pose> {
    let oo: Vec<_> = idx.iter().map(|&i| o[i]).collect();
    let cc: Vec<_> = idx.iter().map(|&i| c[i]).collect();
    points::estimate(&oo, &cc, &points::Options::default()).map(|e| e.base_from_current)
}

/// The weighted (maximum-likelihood) fit on a subset of pairs.
pub(crate) fn weighted_on(
    pairs: &[weighted::WeightedPair],
    idx: &[usize],
) -> crate::core::Result<Pose> {
    let sub: Vec<_> = idx.iter().map(|&i| pairs[i]).collect();
    weighted::estimate_weighted(&sub, &weighted::WeightedOptions::default())
        .map(|e| e.base_from_current)
}

/// The robust estimator of method 1 with least squares on the inliers.
pub(crate) fn robust_pairs_report(
    o: &[Vector3<f64>],
    c: &[Vector3<f64>],
) -> crate::core::Result<robust::RobustFit<Pose>> {
    let problem = robust::PointPairs {
        original: o,
        current: c,
        fit: |idx: &[usize]| least_squares_on(o, c, idx),
    };
    robust::robust_fit(&problem, &robust::RobustOptions::default())
}

/// The robust estimator of method 1 given the noise model, as a session
/// with `noise` runs it: every pair judged in σ of its own covariance, cut
/// at [`robust::THRESHOLD_SIGMAS`], the weighted fit on the inliers.
pub(crate) fn robust_weighted_report(
    pairs: &[weighted::WeightedPair],
    o: &[Vector3<f64>],
    c: &[Vector3<f64>],
) -> crate::core::Result<robust::RobustFit<Pose>> {
    let problem = robust::WeightedPairs::new(pairs, o, c, |idx: &[usize]| weighted_on(pairs, idx));
    let opts = robust::RobustOptions {
        threshold: Some(robust::THRESHOLD_SIGMAS),
        ..robust::RobustOptions::default()
    };
    robust::robust_fit(&problem, &opts)
}

/// The robust estimator of method 1 without a noise model, as a session
/// with joint readings runs it: the classification in the covariances'
/// shape (`pairs`' covariances, any common scale; [`robust::shape`]),
/// least squares on the inliers.
pub(crate) fn robust_shaped_report(
    pairs: &[weighted::WeightedPair],
    o: &[Vector3<f64>],
    c: &[Vector3<f64>],
) -> crate::core::Result<robust::RobustFit<Pose>> {
    let fit = |idx: &[usize]| least_squares_on(o, c, idx);
    robust::shape::robust_fit_shaped(pairs, fit, &robust::RobustOptions::default()).map(|r| r.fit)
}

fn robust_pairs(o: &[Vector3<f64>], c: &[Vector3<f64>]) -> crate::core::Result<Pose> {
    robust_pairs_report(o, c).map(|r| r.model)
}

/// Points in E_b and in E_b1 (mm), pair by pair.
pub(crate) type PointPairSets = (Vec<Vector3<f64>>, Vec<Vector3<f64>>);

/// Covariances (mm²) of the method-1 points in E_b and in E_b1, pair by
/// pair.
pub(crate) type PointCovariances = (Vec<Matrix3<f64>>, Vec<Matrix3<f64>>);

/// The method-1 points of trial `k` (E_b and E_b1, mm): forward kinematics
/// of its noisy joint readings, and their covariances `J_p Σ_θ J_pᵀ` at
/// those readings (mm², the setting's joint σ on every joint) when
/// `with_covariances`, as a session computes them from its noise model.
pub(crate) fn noisy_points(
    setting: &Setting,
    k: usize,
    with_covariances: bool,
) -> crate::core::Result<(PointPairSets, Option<PointCovariances>)> {
    let chain = &setting.scenario.chain;
    let d = draw(setting, k);
    let sig = joint_sigmas(setting);
    // a point and its covariance (zero unless asked for)
    let fk = |q: &Vec<f64>| -> crate::core::Result<(Vector3<f64>, Matrix3<f64>)> {
        if with_covariances {
            weighted::point_covariance(chain, q, &sig)
        } else {
            Ok((chain.forward(q)?.translation, Matrix3::zeros()))
        }
    };
    let original = d
        .original
        .iter()
        .map(fk)
        .collect::<crate::core::Result<Vec<_>>>()?;
    let current = d
        .current
        .iter()
        .map(fk)
        .collect::<crate::core::Result<Vec<_>>>()?;
    let (o, co): (Vec<_>, Vec<_>) = original.into_iter().unzip();
    let (c, cc): (Vec<_>, Vec<_>) = current.into_iter().unzip();
    Ok(((o, c), with_covariances.then_some((co, cc))))
}

/// The camera points of trial `k`, as [`camera_trial`] draws them: each
/// point in E_b1 (forward kinematics of the noisy current reading, mm)
/// with its covariance `J_p Σ_θ J_pᵀ` when `with_covariances` (else zero),
/// and its image, the true E_b point projected plus the trial's image
/// noise (px).
pub(crate) fn noisy_images(
    setting: &Setting,
    k: usize,
    with_covariances: bool,
) -> Result<Vec<weighted::ImagePoint>, String> {
    let s = setting.scenario;
    let cam = camera_of(setting)?;
    let d = draw(setting, k);
    let sig = joint_sigmas(setting);
    d.current
        .iter()
        .zip(&s.original_points)
        .enumerate()
        .map(|(i, (q, p))| {
            let (current, current_cov) = if with_covariances {
                weighted::point_covariance(&s.chain, q, &sig)
            } else {
                s.chain
                    .forward(q)
                    .map(|t| (t.translation, Matrix3::zeros()))
            }
            .map_err(|e| e.to_string())?;
            let image = cam.project(p).map_err(|e| e.to_string())? + d.image[i];
            Ok(weighted::ImagePoint {
                image,
                current,
                current_cov,
            })
        })
        .collect()
}

/// PnP on a subset of image points: the weighted fit (the points' own
/// noise carried into the image, pixel noise `image_sigma`) when given
/// `Some`, else the ordinary one.
pub(crate) fn pnp_on(
    cam: &camera::Camera,
    pts: &[weighted::ImagePoint],
    idx: &[usize],
    image_sigma: Option<f64>,
) -> crate::core::Result<Pose> {
    let sub: Vec<_> = idx.iter().map(|&i| pts[i]).collect();
    match image_sigma {
        Some(sigma) => {
            weighted::estimate_pnp_weighted(cam, &sub, sigma, &weighted::WeightedOptions::default())
                .map(|e| e.base_from_current)
        }
        None => {
            let c: Vec<_> = sub.iter().map(|p| p.current).collect();
            let m: Vec<_> = sub.iter().map(|p| p.image).collect();
            camera::estimate_pnp(cam, &c, &m, &camera::CameraOptions::default())
                .map(|e| e.estimate.base_from_current)
        }
    }
}

/// The robust PnP estimator as a camera session runs it: without a noise
/// model (`image_sigma` `None`) the residuals' scale and the ordinary fit;
/// with one, the weighted fit on the inliers and a cut of
/// [`robust::THRESHOLD_SIGMAS`], in σ of each point's own covariance when
/// the points have one ([`robust::WeightedImagePoints`]), else in σ of
/// the pixel noise.
pub(crate) fn robust_images_report(
    cam: &camera::Camera,
    pts: &[weighted::ImagePoint],
    image_sigma: Option<f64>,
) -> crate::core::Result<robust::RobustFit<Pose>> {
    let current: Vec<_> = pts.iter().map(|p| p.current).collect();
    let image: Vec<_> = pts.iter().map(|p| p.image).collect();
    let fit = |idx: &[usize]| pnp_on(cam, pts, idx, image_sigma);
    let point_noise = pts.iter().any(|p| p.current_cov != Matrix3::zeros());
    match image_sigma {
        Some(sigma) if point_noise => {
            let problem = robust::WeightedImagePoints::new(cam, pts, &current, &image, sigma, fit);
            let opts = robust::RobustOptions {
                threshold: Some(robust::THRESHOLD_SIGMAS),
                ..robust::RobustOptions::default()
            };
            robust::robust_fit(&problem, &opts)
        }
        _ => {
            let problem = robust::ImagePoints::new(cam, &current, &image, fit);
            let opts = robust::RobustOptions {
                threshold: image_sigma.map(|s| robust::THRESHOLD_SIGMAS * s),
                ..robust::RobustOptions::default()
            };
            robust::robust_fit(&problem, &opts)
        }
    }
}

/// Method 2 by perspective-n-point: the camera sees the true points in E_b
/// (plus image noise); the points in E_b1 come from the noisy readings.
fn camera_trial(setting: &Setting, cur: &[(Vector3<f64>, Matrix3<f64>)], d: &Draw) -> Trial {
    let s = setting.scenario;
    let Some(cam) = s.camera else {
        return Trial::Failed("no camera".into());
    };
    let mut image = Vec::with_capacity(cur.len());
    for (i, p) in s.original_points[..cur.len()].iter().enumerate() {
        match cam.project(p) {
            Ok(uv) => image.push(uv + d.image[i]),
            Err(e) => return Trial::Failed(e.to_string()),
        }
    }
    let sigma = setting.noise.image.sigma();
    let r = match setting.estimator {
        EstimatorKind::LeastSquares => {
            let c: Vec<_> = cur.iter().map(|p| p.0).collect();
            let o = camera::CameraOptions {
                image_sigma: (sigma > 0.0).then_some(sigma),
                ..camera::CameraOptions::default()
            };
            camera::estimate_pnp(&cam, &c, &image, &o).map(|e| e.estimate)
        }
        EstimatorKind::Robust => {
            let c: Vec<_> = cur.iter().map(|p| p.0).collect();
            let fit = |idx: &[usize]| {
                let cc: Vec<_> = idx.iter().map(|&i| c[i]).collect();
                let mm: Vec<_> = idx.iter().map(|&i| image[i]).collect();
                camera::estimate_pnp(&cam, &cc, &mm, &camera::CameraOptions::default())
                    .map(|e| e.estimate.base_from_current)
            };
            let problem = robust::ImagePoints::new(&cam, &c, &image, fit);
            let r = robust::robust_fit(&problem, &robust::RobustOptions::default());
            return match r {
                Ok(r) => outcome(Ok(r.model), true, setting),
                Err(e) => outcome(Err(e), false, setting),
            };
        }
        EstimatorKind::Weighted => {
            let pts: Vec<_> = cur
                .iter()
                .zip(&image)
                .map(|(p, m)| weighted::ImagePoint {
                    image: *m,
                    current: p.0,
                    current_cov: p.1,
                })
                .collect();
            weighted::estimate_pnp_weighted(
                &cam,
                &pts,
                sigma,
                &weighted::WeightedOptions::default(),
            )
        }
    };
    match r {
        Ok(e) => outcome(Ok(e.base_from_current), e.converged, setting),
        Err(e) => outcome(Err(e), false, setting),
    }
}

/// Runs every trial of a validated setting on `threads` threads (1 or more;
/// results are identical for any count), calling `tick` after each trial.
pub fn run_trials(setting: &Setting, threads: usize, tick: &(dyn Fn() + Sync)) -> Vec<Trial> {
    let n = setting.trials;
    let threads = threads.clamp(1, n.max(1));
    if threads == 1 {
        return (0..n)
            .map(|k| {
                let t = run_trial(setting, k);
                tick();
                t
            })
            .collect();
    }
    let chunk = n.div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let range = (t * chunk)..((t + 1) * chunk).min(n);
                scope.spawn(move || {
                    range
                        .map(|k| {
                            let r = run_trial(setting, k);
                            tick();
                            r
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| match h.join() {
                Ok(v) => v,
                Err(_) => vec![Trial::Failed("a worker thread panicked".into())],
            })
            .collect()
    })
}

/// The Cramér–Rao bound of a setting, at the true values.
#[derive(Debug, Clone, Serialize)]
pub struct Bound {
    /// `sqrt(tr C_pp)` (mm).
    pub position: f64,
    /// `sqrt(tr C_rr)` (rad), rotation vector on the left in E_b.
    pub rotation: f64,
    /// Per-axis standard deviations: position (mm), rotation vector (rad).
    pub std_position: [f64; 3],
    pub std_rotation: [f64; 3],
    /// The 6x6 bound over [position; rotation vector], row-major.
    pub covariance: [[f64; 6]; 6],
    /// Whether the noise is Gaussian; otherwise this is the bound of the
    /// Gaussian noise with the same covariance (the best any estimator that
    /// uses only second moments can do).
    pub exact: bool,
}

/// The Cramér–Rao bound of the setting's data (the same for every
/// estimator), or why there is none.
pub fn bound(setting: &Setting) -> Result<Bound, String> {
    let s = setting.scenario;
    let n = setting.points;
    let sig = joint_sigmas(setting);
    let pc =
        |q: &Vec<f64>| weighted::point_covariance(&s.chain, q, &sig).map_err(|e| e.to_string());
    let mut pairs = Vec::with_capacity(n);
    for i in 0..n {
        let (_, co) = pc(&s.joints_original[i])?;
        let (_, cc) = pc(&s.joints_current[i])?;
        pairs.push(weighted::WeightedPair {
            original: s.original_points[i],
            original_cov: co,
            current: s.current_points[i],
            current_cov: cc,
        });
    }
    let mut exact = setting.noise.joints.is_gaussian();
    if setting.method == Method::CameraDepth {
        let cam = camera_of(setting)?;
        let sigma = setting.noise.image.sigma();
        exact &= setting.noise.image.is_gaussian();
        for p in pairs.iter_mut() {
            let behind = |_| "a grid point is behind the camera";
            cam.project(&p.original).map_err(behind)?;
            let zo = cam.depth(&p.original);
            // the current point is projected as if in E_b, as the thesis does
            cam.project(&p.current).map_err(behind)?;
            let zc = cam.depth(&p.current);
            p.original_cov += cam.lift_covariance(zo, sigma);
            p.current_cov += cam.lift_covariance(zc, sigma);
        }
    }
    let cov = if setting.method == Method::Camera {
        let cam = *camera_of(setting)?;
        exact &= setting.noise.image.is_gaussian();
        let c: Vec<_> = pairs.iter().map(|p| p.current).collect();
        let covs: Vec<_> = pairs.iter().map(|p| p.current_cov).collect();
        weighted::camera_crlb(
            &cam,
            &c,
            &covs,
            &s.base_from_current,
            setting.noise.image.sigma(),
        )
    } else {
        weighted::crlb(&pairs, &s.base_from_current)
    }
    .map_err(|e| e.to_string())?;
    let (position, rotation) = weighted::bound_norms(&cov);
    let mut rows = [[0.0; 6]; 6];
    for (i, row) in rows.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = cov[(i, j)];
        }
    }
    Ok(Bound {
        position,
        rotation,
        std_position: [0, 1, 2].map(|k| cov[(k, k)].max(0.0).sqrt()),
        std_rotation: [3, 4, 5].map(|k| cov[(k, k)].max(0.0).sqrt()),
        covariance: rows,
        exact,
    })
}

/// Statistics of the accepted trials.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorStats {
    /// `|P_est − P_true|` (mm).
    pub position: Summary,
    /// Angle of `R_estᵀ R_true` (rad).
    pub rotation: Summary,
    /// `|ΔP_x|, |ΔP_y|, |ΔP_z|` (mm).
    pub position_x: Summary,
    pub position_y: Summary,
    pub position_z: Summary,
    /// `|Δφ|, |Δϑ|, |Δψ|` of the ZYZ angles (rad).
    pub phi: Summary,
    pub theta: Summary,
    pub psi: Summary,
    /// RMS error over the grid points, `|T_est c_i − T_true c_i|` (mm).
    pub grid: Summary,
    /// Mean of `P_est − P_true` (mm): the bias.
    pub position_bias: [f64; 3],
    /// Mean rotation vector of `R_est R_trueᵀ` (rad).
    pub rotation_bias: [f64; 3],
}

/// Summarises accepted trials.
pub fn error_stats(trials: &[TrialErrors]) -> ErrorStats {
    let col = |f: &dyn Fn(&TrialErrors) -> f64| trials.iter().map(f).collect::<Vec<_>>();
    let n = trials.len().max(1) as f64;
    let mean3 = |f: &dyn Fn(&TrialErrors) -> Vector3<f64>| {
        let m = trials.iter().fold(Vector3::zeros(), |a, t| a + f(t)) / n;
        [m.x, m.y, m.z]
    };
    ErrorStats {
        position: Summary::of(&col(&|t| t.position.norm())),
        rotation: Summary::of(&col(&|t| t.rotation.norm())),
        position_x: Summary::of(&col(&|t| t.position.x.abs())),
        position_y: Summary::of(&col(&|t| t.position.y.abs())),
        position_z: Summary::of(&col(&|t| t.position.z.abs())),
        phi: Summary::of(&col(&|t| t.euler[0].abs())),
        theta: Summary::of(&col(&|t| t.euler[1].abs())),
        psi: Summary::of(&col(&|t| t.euler[2].abs())),
        grid: Summary::of(&col(&|t| t.grid_rms)),
        position_bias: mean3(&|t| t.position),
        rotation_bias: mean3(&|t| t.rotation),
    }
}
