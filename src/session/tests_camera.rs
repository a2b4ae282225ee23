//! Session tests of camera sessions with a noise model: the E_b1 points
//! measured by joint readings carry the joints' noise into the image, and
//! the weighted estimate and its covariance must say so.

use nalgebra::{Matrix6, Vector2, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use super::*;
use crate::core::calib::camera::Camera;
use crate::core::calib::robust;
use crate::core::pose::Pose;
use crate::sim::Scenario;

/// A camera session of the thesis set-up: every grid point touched in
/// E_b1 (joint readings with Gaussian noise `joints_sigma`, rad) and seen
/// by the thesis camera (its true image plus Gaussian noise `image_sigma`,
/// px).
fn camera_session(seed: u64, joints_sigma: f64, image_sigma: f64) -> (SessionSpec, Vec<Sample>) {
    let s = Scenario::thesis().unwrap();
    let cam = s.camera.unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0xca3e + seed);
    let mut gauss = move || -> f64 { StandardNormal.sample(&mut rng) };
    let samples = s
        .joints_current
        .iter()
        .zip(&s.original_points)
        .enumerate()
        .map(|(i, (q, p))| {
            let read: Vec<f64> = q.iter().map(|v| v + joints_sigma * gauss()).collect();
            let uv = cam.project(p).unwrap() + Vector2::new(gauss(), gauss()) * image_sigma;
            Sample {
                frame: Frame::Current,
                point: i as i64,
                joints: Some(read),
                position: None,
                image: Some([uv.x, uv.y]),
                depth: None,
                camera: None,
                tool_pose: None,
            }
        })
        .collect();
    let spec = SessionSpec {
        method: Method::Camera,
        chain: s.chain.clone(),
        grid: None,
        cameras: vec![crate::session::cameras::SessionCamera {
            camera: cam,
            image_size: None,
            pose_given: true,
        }],
        setup: Default::default(),
    };
    (spec, samples)
}

fn weighted(joints_sigma: Option<f64>, image_sigma: f64, dof: usize) -> EstimateOptions {
    EstimateOptions {
        estimator: Estimator::Weighted,
        noise: Some(NoiseModel {
            joints_sigma: joints_sigma.map(|s| vec![s; dof]),
            image_sigma: Some(image_sigma),
            ..NoiseModel::default()
        }),
        ..EstimateOptions::default()
    }
}

/// The covariance of T_bb1 from the image points (px) of points read
/// by joints: `(Σ G_iᵀ C_i⁻¹ G_i)⁻¹` with `C_i = σ² I + H_i Σ_i H_iᵀ`, the
/// point's covariance `Σ_i = J Σ_θ Jᵀ` in E_b1 carried into the image by
/// `H_i = ∂m/∂c`, and `G_i = ∂m/∂(δP, δθ)` (left perturbation), every
/// derivative by central differences of the projection and the forward
/// kinematics (an independent computation of the estimator's bound).
fn bound_by_differences(
    cam: &Camera,
    spec: &SessionSpec,
    samples: &[Sample],
    pose: &Pose,
    joints_sigma: f64,
    image_sigma: f64,
) -> Matrix6<f64> {
    let h = 1e-6;
    let image_of = |pose: &Pose, c: &Vector3<f64>| cam.project(&pose.transform_point(c)).unwrap();
    let mut info = Matrix6::zeros();
    for s in samples {
        let q = s.joints.as_ref().unwrap();
        let c = spec.chain.forward(q).unwrap().translation;
        // ∂m/∂q: the joints' noise in px
        let mut dm_dq = nalgebra::DMatrix::zeros(2, q.len());
        for j in 0..q.len() {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[j] += h;
            qm[j] -= h;
            let cp = spec.chain.forward(&qp).unwrap().translation;
            let cm = spec.chain.forward(&qm).unwrap().translation;
            let d = (image_of(pose, &cp) - image_of(pose, &cm)) / (2.0 * h);
            dm_dq.set_column(j, &d);
        }
        let c_img = nalgebra::Matrix2::identity() * image_sigma.powi(2)
            + (&dm_dq * dm_dq.transpose()).fixed_view::<2, 2>(0, 0) * joints_sigma.powi(2);
        let mut g = nalgebra::Matrix2x6::zeros();
        for k in 0..6 {
            let mut d = nalgebra::Vector6::zeros();
            d[k] = h;
            let moved = |d: nalgebra::Vector6<f64>| {
                let w = Vector3::new(d[3], d[4], d[5]);
                Pose::new(
                    crate::core::rotation::exp_so3(&w) * pose.rotation,
                    pose.translation + Vector3::new(d[0], d[1], d[2]),
                )
            };
            let col = (image_of(&moved(d), &c) - image_of(&moved(-d), &c)) / (2.0 * h);
            g.set_column(k, &col);
        }
        info += g.transpose() * c_img.try_inverse().unwrap() * g;
    }
    info.try_inverse().unwrap()
}

/// The mean over `trials` seeded estimates of `eᵀ Σ⁻¹ e`, `e` the error
/// of T_bb1 against the thesis' truth and `Σ` its reported covariance
/// (6 when the covariance is right).
fn mean_nees(trials: u64, estimate_of: impl Fn(u64) -> EstimateResult) -> f64 {
    let truth = Scenario::thesis().unwrap().base_from_current;
    let total: f64 = (0..trials)
        .map(|seed| {
            let e = estimate_of(seed);
            let cov = e.quality.as_ref().unwrap().covariance;
            let err = e.base_from_current.error_to(&truth);
            (err.transpose() * cov.try_inverse().unwrap() * err)[0]
        })
        .sum();
    total / trials as f64
}

/// With the joints' noise in the model, the covariance is the bound of
/// the image and joint noise together, computed independently, to 1e-6
/// (relative); the image noise alone would claim less (here 0.002 rad of
/// joint noise adds about 30 % to the covariance's trace).
#[test]
fn the_camera_covariance_carries_the_joint_noise_of_the_touched_points() {
    let (js, is) = (0.002, 0.5);
    let (spec, samples) = camera_session(1, js, is);
    let cam = spec.cameras[0].camera;
    let dof = spec.chain.dof();
    let e = estimate(&spec, &samples, &weighted(Some(js), is, dof)).unwrap();
    assert_eq!(e.estimator_name(), "weighted");
    let cov = e.quality.as_ref().unwrap().covariance;
    let want = bound_by_differences(&cam, &spec, &samples, &e.base_from_current, js, is);
    let rel = (cov - want).norm() / want.norm();
    assert!(rel < 1e-6, "relative difference {rel:e}");
    let image_only = estimate(&spec, &samples, &weighted(None, is, dof)).unwrap();
    let io = image_only.quality.as_ref().unwrap().covariance;
    assert!(
        cov.trace() > 1.2 * io.trace(),
        "joint noise {:.3e}, image alone {:.3e}",
        cov.trace(),
        io.trace()
    );
}

/// Over many sessions the reported covariance matches the spread of the
/// errors: the mean of `eᵀ Σ⁻¹ e` (6 dof) is 6 within its sampling error.
#[test]
fn the_camera_covariance_matches_the_errors_it_claims() {
    let (js, is) = (0.002, 0.5);
    let trials = 300;
    let mean = mean_nees(trials, |seed| {
        let (spec, samples) = camera_session(100 + seed, js, is);
        let dof = spec.chain.dof();
        estimate(&spec, &samples, &weighted(Some(js), is, dof)).unwrap()
    });
    eprintln!("mean NEES over {trials} sessions: {mean:.3}");
    // χ²(6) has variance 12: the mean of 300 has a standard deviation of
    // 0.2; the first-order bound holds to a few percent at this noise
    assert!((5.2..6.8).contains(&mean), "mean NEES {mean}");
}

/// Without the points' noise in the model the points are taken as exact:
/// the fit is the PnP fit and the covariance is σ² (JᵀJ)⁻¹, as before; a
/// model of the points' noise that misses their kind is refused.
#[test]
fn an_image_noise_model_alone_keeps_the_pnp_fit() {
    let (spec, samples) = camera_session(7, 0.0, 0.5);
    let dof = spec.chain.dof();
    let w = estimate(&spec, &samples, &weighted(None, 0.5, dof)).unwrap();
    let ls = estimate(&spec, &samples, &EstimateOptions::default()).unwrap();
    let (dp, dr) = w.base_from_current.distance(&ls.base_from_current);
    assert!(dp < 1e-6 && dr < 1e-9, "{dp:e} mm, {dr:e} rad");
    assert!(w.camera.is_some(), "the camera report is kept");
    // a model of the points' noise must cover their kind: positions'
    // noise for joint readings is refused by name, not taken as exact
    let mut wrong_kind = weighted(None, 0.5, dof);
    wrong_kind.noise.as_mut().unwrap().position_sigma = Some(0.2);
    let e = estimate(&spec, &samples, &wrong_kind).unwrap_err();
    assert!(e.to_string().contains("noise.joints_sigma"), "{e}");
}

/// A robust camera estimate with the joints' noise in its model judges
/// each image point in σ of its own noise: 2–7 of the 18 points displaced
/// by 12–20 times their own largest σ in the image are found exactly, the
/// estimate is the weighted fit without them, and clean sessions keep every
/// point, although a cut of 5 σ of the pixel noise alone would flag some.
#[test]
fn a_robust_camera_estimate_judges_each_point_by_its_own_noise() {
    use rand::Rng;

    let (js, is) = (0.005, 0.5);
    let s = Scenario::thesis().unwrap();
    let cam = s.camera.unwrap();
    let n = s.original_points.len();
    let opts = EstimateOptions {
        robust: Some(RobustSettings::default()),
        ..weighted(Some(js), is, s.chain.dof())
    };
    let (mut flagged_by_pixels_alone, mut outliers_seen) = (0, 0);
    for seed in 0..60u64 {
        let (spec, mut samples) = camera_session(500 + seed, js, is);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x0b5e + seed);
        let k = if seed < 50 { rng.gen_range(2..=7) } else { 0 };
        let mut bad: Vec<usize> = rand::seq::index::sample(&mut rng, n, k).into_vec();
        bad.sort_unstable();
        let pts: Vec<_> = samples
            .iter()
            .map(|x| {
                let q = x.joints.as_ref().unwrap();
                let (c, cov) = crate::core::calib::weighted::point_covariance(
                    &spec.chain,
                    q,
                    &vec![js; q.len()],
                )
                .unwrap();
                let im = x.image.unwrap();
                crate::core::calib::weighted::ImagePoint {
                    image: Vector2::new(im[0], im[1]),
                    current: c,
                    current_cov: cov,
                }
            })
            .collect();
        for &i in &bad {
            let (_, c) = crate::core::calib::weighted::image_residual(
                &cam,
                &pts[i],
                &s.base_from_current,
                is,
            )
            .unwrap();
            let largest = nalgebra::SymmetricEigen::new(c).eigenvalues.max().sqrt();
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            let d = Vector2::new(a.cos(), a.sin()) * largest * rng.gen_range(12.0..20.0);
            let im = samples[i].image.as_mut().unwrap();
            im[0] += d.x;
            im[1] += d.y;
        }
        let robust = estimate(&spec, &samples, &opts).unwrap();
        let r = robust.robust.as_ref().unwrap();
        let found: Vec<i64> = r.outliers.iter().map(|o| o.point).collect();
        let want: Vec<i64> = bad.iter().map(|&i| i as i64).collect();
        let excluded = estimate(
            &spec,
            &samples,
            &EstimateOptions {
                robust: None,
                exclude: want.clone(),
                ..opts.clone()
            },
        )
        .unwrap();
        assert_eq!(found, want, "seed {seed}");
        assert_eq!(excluded.estimator_name(), "weighted");
        let (dp, dr) = robust
            .base_from_current
            .distance(&excluded.base_from_current);
        assert!(dp < 1e-6 && dr < 1e-9, "seed {seed}: {dp:e} mm, {dr:e} rad");
        for o in &r.outliers {
            assert!(o.reason.contains("σ of its own noise"), "{}", o.reason);
            assert!(o.reason.contains(" px"), "{}", o.reason);
            outliers_seen += 1;
        }
        // the clean points a cut of 5 σ of the pixel noise would flag
        let inliers = robust.quality.as_ref().unwrap();
        flagged_by_pixels_alone += inliers
            .residuals
            .iter()
            .filter(|&&res| res > robust::THRESHOLD_SIGMAS * is)
            .count();
        assert!(
            r.threshold > robust::THRESHOLD_SIGMAS * is,
            "{}",
            r.threshold
        );
    }
    assert!(outliers_seen > 150, "{outliers_seen}");
    assert!(
        flagged_by_pixels_alone > 0,
        "no clean point past 5 σ of the pixel noise"
    );
    eprintln!(
        "{outliers_seen} outliers found; {flagged_by_pixels_alone} clean points past 5 σ of the pixel noise alone"
    );
}

/// The thesis' depth variant: each current sample's image point lifted at
/// its known depth. A session of it with both noises.
fn depth_session(seed: u64, joints_sigma: f64, image_sigma: f64) -> (SessionSpec, Vec<Sample>) {
    let (spec, mut samples) = camera_session(seed, joints_sigma, image_sigma);
    let s = Scenario::thesis().unwrap();
    let cam = spec.cameras[0].camera;
    for (x, p) in samples.iter_mut().zip(&s.original_points) {
        x.depth = Some(cam.depth(p));
    }
    (spec, samples)
}

fn weighted_depth(joints_sigma: Option<f64>, image_sigma: f64, dof: usize) -> EstimateOptions {
    EstimateOptions {
        camera_variant: CameraVariant::Depth,
        ..weighted(joints_sigma, image_sigma, dof)
    }
}

/// The depth variant's weighted fit: its covariance is
/// `(Σ A_iᵀ (Σ_λi + R Σ_ci Rᵀ)⁻¹ A_i)⁻¹`, `A_i = [I, −[R c_i]×]`, with the
/// lifted point's covariance from central differences of the lift in the
/// image coordinates and the touched point's from central differences of
/// the forward kinematics (computed here), to 1e-6; over 300 sessions its
/// errors have a mean `eᵀ Σ⁻¹ e` of 6 within the sampling error. Without
/// the points' own noise in the model the request is refused by name.
#[test]
fn the_weighted_depth_variant_carries_both_noises() {
    let (js, is) = (0.002, 0.5);
    let (spec, samples) = depth_session(3, js, is);
    let cam = spec.cameras[0].camera;
    let dof = spec.chain.dof();
    let e = estimate(&spec, &samples, &weighted_depth(Some(js), is, dof)).unwrap();
    assert_eq!(e.estimator_name(), "weighted");
    assert_eq!(e.camera.as_ref().unwrap().variant, CameraVariant::Depth);
    let pose = e.base_from_current;
    let h = 1e-6;
    let mut info = Matrix6::zeros();
    for x in &samples {
        let q = x.joints.as_ref().unwrap();
        let c = spec.chain.forward(q).unwrap().translation;
        let mut sc = nalgebra::Matrix3::zeros();
        for j in 0..q.len() {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[j] += h;
            qm[j] -= h;
            let d = (spec.chain.forward(&qp).unwrap().translation
                - spec.chain.forward(&qm).unwrap().translation)
                / (2.0 * h);
            sc += d * d.transpose() * js * js;
        }
        let im = x.image.unwrap();
        let z = x.depth.unwrap();
        let mut sl = nalgebra::Matrix3::zeros();
        for k in 0..2 {
            let mut du = Vector2::zeros();
            du[k] = 1e-3;
            let m = Vector2::new(im[0], im[1]);
            let d = (cam.lift(&(m + du), z).unwrap() - cam.lift(&(m - du), z).unwrap()) / 2e-3;
            sl += d * d.transpose() * is * is;
        }
        let rc = pose.rotation * c;
        let mut a = nalgebra::Matrix3x6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&nalgebra::Matrix3::identity());
        a.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-crate::core::rotation::skew(&rc)));
        let w = (sl + pose.rotation * sc * pose.rotation.transpose())
            .try_inverse()
            .unwrap();
        info += a.transpose() * w * a;
    }
    let want = info.try_inverse().unwrap();
    let got = e.quality.as_ref().unwrap().covariance;
    let rel = (got - want).norm() / want.norm();
    assert!(rel < 1e-6, "relative difference {rel:e}");

    let trials = 300;
    let mean = mean_nees(trials, |seed| {
        let (spec, samples) = depth_session(1000 + seed, js, is);
        estimate(&spec, &samples, &weighted_depth(Some(js), is, dof)).unwrap()
    });
    eprintln!("depth variant: mean NEES over {trials} sessions: {mean:.3}");
    assert!((5.2..6.8).contains(&mean), "mean NEES {mean}");

    let refused = estimate(&spec, &samples, &weighted_depth(None, is, dof)).unwrap_err();
    assert!(
        refused.to_string().contains("noise.joints_sigma"),
        "{refused}"
    );
}
