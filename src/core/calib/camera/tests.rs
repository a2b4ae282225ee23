use nalgebra::{SMatrix, SVector, Vector2, Vector3, Vector6};

use super::refine::{retract_left, PnpProblem};
use super::*;
use crate::core::calib::points;
use crate::core::error::Error;
use crate::core::lsq::{Normal, Problem};
use crate::core::pose::Pose;
use crate::core::rotation;
use crate::core::test_support::{camera_axes, reference, vec3};
use proptest::prelude::*;

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap()
}

fn vec2(v: &serde_json::Value) -> Vector2<f64> {
    Vector2::new(f(&v[0]), f(&v[1]))
}

fn pose(v: &serde_json::Value) -> Pose {
    let p = vec3(&v["position"]);
    let q = &v["quaternion"];
    Pose::from_quaternion([p.x, p.y, p.z], [f(&q[0]), f(&q[1]), f(&q[2]), f(&q[3])]).unwrap()
}

fn camera(v: &serde_json::Value) -> Camera {
    Camera::new(
        f(&v["focal_length"]),
        [f(&v["scale"][0]), f(&v["scale"][1])],
        [f(&v["principal_point"][0]), f(&v["principal_point"][1])],
        pose(&v["pose"]),
    )
    .unwrap()
}

fn list<T>(v: &serde_json::Value, g: impl Fn(&serde_json::Value) -> T) -> Vec<T> {
    v.as_array().unwrap().iter().map(g).collect()
}

/// The thesis' default camera (projection.json).
fn thesis_camera() -> Camera {
    camera(&reference("projection.json")["camera"])
}

#[test]
fn projection_matches_opencv() {
    let r = reference("projection.json");
    let cam = camera(&r["camera"]);
    let points = list(&r["points"], vec3);
    let image = list(&r["image"], vec2);
    let depth = list(&r["depth"], f);
    assert!(points.len() >= 10);
    for ((p, m), z) in points.iter().zip(&image).zip(&depth) {
        let uv = cam.project(p).unwrap();
        assert!((uv - m).amax() < 1e-6, "{uv} vs {m}");
        assert!((cam.depth(p) - z).abs() < 1e-6);
        let (uv2, _) = cam.project_with_jacobian(p).unwrap();
        assert_eq!(uv, uv2);
        let back = cam.lift(m, *z).unwrap();
        assert!((back - p).amax() < 1e-6, "{back} vs {p}");
    }
}

/// A camera with a principal point, seeing the points below it obliquely.
fn oblique_camera() -> Camera {
    Camera::new(
        8.0,
        [120.0, 90.0],
        [320.0, 240.0],
        Pose::from_euler_zyz([100.0, -50.0, 900.0], [0.3, 2.5, -1.0]).unwrap(),
    )
    .unwrap()
}

#[test]
fn projection_jacobian_matches_finite_differences() {
    let cam = oblique_camera();
    let p = cam.lift(&Vector2::new(200.0, 300.0), 700.0).unwrap();
    let (_, j) = cam.project_with_jacobian(&p).unwrap();
    let h = 1e-4;
    for k in 0..3 {
        let mut dp = Vector3::zeros();
        dp[k] = h;
        let fd = (cam.project(&(p + dp)).unwrap() - cam.project(&(p - dp)).unwrap()) / (2.0 * h);
        assert!((fd - j.column(k)).amax() < 1e-7, "{fd} vs {}", j.column(k));
    }
}

#[test]
fn normal_equations_match_finite_differences() {
    let cam = oblique_camera();
    let in_base: Vec<Vector3<f64>> = [
        [200.0, 300.0, 700.0],
        [50.0, 400.0, 650.0],
        [400.0, 120.0, 800.0],
        [300.0, 300.0, 600.0],
        [120.0, 80.0, 750.0],
    ]
    .iter()
    .map(|&[u, v, z]| cam.lift(&Vector2::new(u, v), z).unwrap())
    .collect();
    let truth = Pose::from_euler_zyz([30.0, -20.0, 10.0], [0.2, 0.4, -0.3]).unwrap();
    let current: Vec<_> = in_base
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let image: Vec<_> = in_base.iter().map(|p| cam.project(p).unwrap()).collect();
    let problem = PnpProblem::new(&cam, &current, &image, 250.0);
    // away from the solution, so the residuals are not zero
    let x = Pose::from_euler_zyz([33.0, -18.0, 12.0], [0.21, 0.38, -0.31]).unwrap();
    let residuals = |x: &Pose| -> SVector<f64, 10> {
        let m = cam.camera_from_base().compose(x);
        SVector::from_iterator(current.iter().zip(&image).flat_map(|(c, uv)| {
            let r = problem.proj.image_of(&m.transform_point(c)) - uv;
            [r.x, r.y]
        }))
    };
    let h = 1e-6;
    // solver parameters (camera frame, rotation scaled), then E_b unscaled
    let solver = |d: &Vector6<f64>| problem.retract(&x, d);
    let base = |d: &Vector6<f64>| retract_left(&x, d);
    type Step<'a> = &'a dyn Fn(&Vector6<f64>) -> Pose;
    let cases: [(Step, Normal<6>); 2] = [
        (&solver, problem.linearize(&x).unwrap()),
        (&base, problem.normal(&x, 1.0).unwrap()),
    ];
    for (step, ne) in cases {
        let mut j = SMatrix::<f64, 10, 6>::zeros();
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            j.set_column(
                k,
                &((residuals(&step(&d)) - residuals(&step(&-d))) / (2.0 * h)),
            );
        }
        let r = residuals(&x);
        let jtj = j.transpose() * j;
        let jtf = j.transpose() * r;
        assert!(
            (jtj - ne.jtj).amax() < 1e-6 * jtj.amax(),
            "{jtj} vs {}",
            ne.jtj
        );
        assert!(
            (jtf - ne.jtf).amax() < 1e-6 * jtf.amax(),
            "{jtf} vs {}",
            ne.jtf
        );
        assert!((r.norm_squared() - ne.cost).abs() < 1e-9 * ne.cost);
    }
}

#[test]
fn behind_the_camera_and_bad_cameras_are_errors() {
    let cam = thesis_camera();
    // the camera is at x = 1200 looking along −x: x > 1200 is behind it
    let behind = Vector3::new(1300.0, 0.0, 280.0);
    assert!(matches!(
        cam.project(&behind),
        Err(Error::InvalidInput { .. })
    ));
    assert!(matches!(
        cam.project(&Vector3::new(1200.0, 10.0, 0.0)),
        Err(Error::InvalidInput { .. })
    ));
    assert!(cam.project_with_jacobian(&behind).is_err());
    assert!(cam.lift(&Vector2::new(1.0, 2.0), -5.0).is_err());
    assert!(cam.lift(&Vector2::new(1.0, 2.0), 0.0).is_err());
    let p = cam.base_from_camera;
    assert!(Camera::new(0.0, [1.0, 1.0], [0.0, 0.0], p).is_err());
    assert!(Camera::new(6.0, [1.0, -1.0], [0.0, 0.0], p).is_err());
    assert!(Camera::new(6.0, [1.0, 1.0], [f64::NAN, 0.0], p).is_err());
    let mut skewed = p;
    skewed.rotation[(0, 0)] += 0.1;
    assert!(Camera::new(6.0, [1.0, 1.0], [0.0, 0.0], skewed).is_err());
}

struct Case {
    camera: Camera,
    current: Vec<Vector3<f64>>,
    image: Vec<Vector2<f64>>,
    sigma: f64,
    truth: Pose,
    opencv: Pose,
}

fn pnp_cases() -> Vec<Case> {
    let r = reference("pnp.json");
    list(&r["cases"], |c| Case {
        camera: camera(&c["camera"]),
        current: list(&c["current_points"], vec3),
        image: list(&c["image"], vec2),
        sigma: f(&c["image_noise_sigma_px"]),
        truth: pose(&c["truth"]),
        opencv: pose(&c["opencv_estimate"]),
    })
}

#[test]
fn pnp_reference_cases() {
    let cases = pnp_cases();
    assert!(cases.iter().any(|c| c.sigma == 0.0) && cases.iter().any(|c| c.sigma > 0.0));
    for c in &cases {
        let e = estimate_pnp(&c.camera, &c.current, &c.image, &CameraOptions::default()).unwrap();
        let est = e.estimate.base_from_current;
        let (dp, dr) = est.distance(&c.truth);
        if c.sigma == 0.0 {
            assert!(dp < 1e-6 && dr < 1e-9, "noise-free: {dp} mm {dr} rad");
            assert!(e.estimate.quality.residual_rms < 1e-6);
        } else {
            let (op, or) = c.opencv.distance(&c.truth);
            // The same optimum as OpenCV's, so no farther from the truth
            // than OpenCV's stopping tolerance: its estimate is ~1.6e-5 mm
            // from the optimum (its gradient is not zero, its cost higher).
            assert!(dp <= op + 1e-4, "{dp} mm vs OpenCV {op} mm");
            assert!(dr <= or + 1e-7, "{dr} rad vs OpenCV {or} rad");
            let problem = PnpProblem::new(&c.camera, &c.current, &c.image, 1.0);
            assert!(problem.cost(&est).unwrap() <= problem.cost(&c.opencv).unwrap());
            let rms = e.estimate.quality.residual_rms;
            assert!(rms > 0.1 * c.sigma && rms < 10.0 * c.sigma, "rms {rms}");
            // the truth lies within a few standard deviations
            let with_sigma = estimate_pnp(
                &c.camera,
                &c.current,
                &c.image,
                &CameraOptions {
                    image_sigma: Some(c.sigma),
                    ..Default::default()
                },
            )
            .unwrap();
            let std = with_sigma.estimate.quality.std_position;
            let err = c.truth.translation - est.translation;
            for k in 0..3 {
                assert!(
                    err[k].abs() < 5.0 * std[k],
                    "{k}: {} vs σ {}",
                    err[k],
                    std[k]
                );
            }
        }
        assert!(e.estimate.converged);
        assert!(e.estimate.quality.condition_number.is_finite());
    }
}

#[test]
fn covariance_scales_with_given_sigma() {
    let c = &pnp_cases()[0];
    let a = estimate_pnp(
        &c.camera,
        &c.current,
        &c.image,
        &CameraOptions {
            image_sigma: Some(1.0),
            ..Default::default()
        },
    )
    .unwrap();
    let b = estimate_pnp(
        &c.camera,
        &c.current,
        &c.image,
        &CameraOptions {
            image_sigma: Some(0.5),
            ..Default::default()
        },
    )
    .unwrap();
    let ca = a.estimate.quality.covariance;
    let cb = b.estimate.quality.covariance;
    assert!((ca * 0.25 - cb).amax() <= 1e-9 * ca.amax());
    assert!(ca[(0, 0)] > 0.0);
    assert!(estimate_pnp(
        &c.camera,
        &c.current,
        &c.image,
        &CameraOptions {
            image_sigma: Some(-1.0),
            ..Default::default()
        }
    )
    .is_err());
}

#[test]
fn degenerate_inputs_are_refused() {
    let c = &pnp_cases()[0];
    let opts = CameraOptions::default();
    // three points
    let e = estimate_pnp(&c.camera, &c.current[..3], &c.image[..3], &opts);
    assert!(matches!(e, Err(Error::Degenerate { .. })), "{e:?}");
    // collinear points
    let line: Vec<_> = (0..6)
        .map(|i| Vector3::new(10.0 * i as f64, 5.0 * i as f64, 100.0))
        .collect();
    let e = estimate_pnp(&c.camera, &line, &c.image[..6], &opts);
    assert!(matches!(e, Err(Error::Degenerate { .. })), "{e:?}");
    // mismatched lengths, non-finite image
    assert!(matches!(
        estimate_pnp(&c.camera, &c.current, &c.image[..5], &opts),
        Err(Error::InvalidInput { .. })
    ));
    let mut bad = c.image.clone();
    bad[1].x = f64::INFINITY;
    assert!(matches!(
        estimate_pnp(&c.camera, &c.current, &bad, &opts),
        Err(Error::InvalidInput { .. })
    ));
    // a start that puts the points behind the camera
    let behind = Pose::from_translation(Vector3::new(3000.0, 0.0, 0.0));
    let e = estimate_pnp(
        &c.camera,
        &c.current,
        &c.image,
        &CameraOptions {
            initial: Some(behind),
            ..opts
        },
    );
    assert!(
        matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "initial"),
        "{e:?}"
    );
}

#[test]
fn lifted_variant_recovers_the_thesis_transform() {
    let r = reference("zebra_zero.json");
    let grid = list(&r["grid"], vec3);
    let truth = Pose::from_euler_zyz([50.0, 100.0, 150.0], [-0.7835, 0.1233, 0.7873]).unwrap();
    let cam = thesis_camera();
    let current: Vec<_> = grid
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let image: Vec<_> = grid.iter().map(|p| cam.project(p).unwrap()).collect();
    let depth: Vec<_> = grid.iter().map(|p| cam.depth(p)).collect();
    let e = estimate_lifted(&cam, &current, &image, &depth, &points::Options::default()).unwrap();
    let (dp, dr) = e.base_from_current.distance(&truth);
    assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
    let e = estimate_pnp(&cam, &current, &image, &CameraOptions::default()).unwrap();
    let (dp, dr) = e.estimate.base_from_current.distance(&truth);
    assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
    // a negative depth names its index
    let mut d = depth.clone();
    d[4] = -1.0;
    let e = estimate_lifted(&cam, &current, &image, &d, &points::Options::default());
    assert!(
        matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "depth[4]"),
        "{e:?}"
    );
    assert!(estimate_lifted(
        &cam,
        &current,
        &image,
        &depth[..5],
        &points::Options::default()
    )
    .is_err());
}

#[test]
fn planar_target_seen_obliquely_is_flagged_ambiguous() {
    // A small square seen from far away and tilted: the two planar
    // solutions have nearly the same reprojection error.
    let square: Vec<_> = [
        (-1.0, -1.0),
        (1.0, -1.0),
        (1.0, 1.0),
        (-1.0, 1.0),
        (0.3, -0.2),
    ]
    .iter()
    .map(|&(a, b)| Vector3::new(20.0 * a, 20.0 * b, 0.0))
    .collect();
    let cam = Camera::new(6.0, [100.0, 100.0], [0.0, 0.0], Pose::identity()).unwrap();
    let truth = Pose::new(rotation::rot_x(0.5), Vector3::new(0.0, 0.0, 2000.0));
    let mut image: Vec<_> = square
        .iter()
        .map(|c| cam.project(&truth.transform_point(c)).unwrap())
        .collect();
    // deterministic small noise
    for (i, m) in image.iter_mut().enumerate() {
        *m += Vector2::new(
            0.05 * ((i * 7) % 5) as f64 - 0.1,
            0.05 * ((i * 3) % 4) as f64 - 0.075,
        );
    }
    let e = estimate_pnp(&cam, &square, &image, &CameraOptions::default()).unwrap();
    assert!(e.coplanar);
    assert!(e.ambiguous, "{:?}", e.alternative);
    let alt = e.alternative.unwrap();
    // the two are mirror images: tilted either way
    let (_, dr) = alt
        .base_from_current
        .distance(&e.estimate.base_from_current);
    assert!(dr > 0.3, "{dr}");
    // noise-free and closer, the same target is not ambiguous
    let truth = Pose::new(rotation::rot_x(0.5), Vector3::new(0.0, 0.0, 200.0));
    let image: Vec<_> = square
        .iter()
        .map(|c| cam.project(&truth.transform_point(c)).unwrap())
        .collect();
    let e = estimate_pnp(&cam, &square, &image, &CameraOptions::default()).unwrap();
    assert!(e.coplanar && !e.ambiguous);
    let (dp, dr) = e.estimate.base_from_current.distance(&truth);
    assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
}

/// The pose in E_b of a camera at `distance` from `target` looking at it
/// from the direction given by two angles, with a roll about its axis.
fn pose_looking_at(
    target: Vector3<f64>,
    distance: f64,
    azimuth: f64,
    elevation: f64,
    roll: f64,
) -> Pose {
    let dir = Vector3::new(
        elevation.cos() * azimuth.cos(),
        elevation.cos() * azimuth.sin(),
        elevation.sin(),
    );
    let position = target + dir * distance;
    // The optical axis towards the target.
    Pose::new(camera_axes(-dir) * rotation::rot_z(roll), position)
}

/// No wrong minimum over varied scenes: random, thin and planar sets of
/// 5 to 18 points, seen from 0.6 to 20 set sizes away within ±56° of the
/// optical axis, with 0.5 or 2 px noise. A wrong minimum is an estimate
/// that fits worse than the truth; a degenerate (collinear) draw is not
/// counted. (The same check over 5000 trials per setting, up to 50
/// points and 40 set sizes away, found none either.)
#[test]
fn no_wrong_minima_over_varied_scenes() {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal as Gaussian};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20261213);
    let u = |rng: &mut rand_chacha::ChaCha8Rng| rng.gen::<f64>();
    let mut trials = 0;
    let mut wrong = Vec::new();
    for &flat in &[1.0, 0.2, 0.05, 0.0] {
        for &n in &[5usize, 8, 18] {
            for &(near, far, sigma) in &[(0.6, 1.0, 0.5), (1.0, 5.0, 0.5), (10.0, 20.0, 2.0)] {
                let noise = Gaussian::new(0.0, sigma).unwrap();
                let mut done = 0;
                while done < 12 {
                    let size = 100.0 + 900.0 * u(&mut rng);
                    let in_base: Vec<Vector3<f64>> = (0..n)
                        .map(|_| {
                            Vector3::new(
                                u(&mut rng) - 0.5,
                                u(&mut rng) - 0.5,
                                (u(&mut rng) - 0.5) * flat,
                            ) * size
                        })
                        .collect();
                    let pose = pose_looking_at(
                        Vector3::zeros(),
                        size * (near + (far - near) * u(&mut rng)),
                        6.3 * u(&mut rng),
                        0.2 + 1.2 * u(&mut rng),
                        6.3 * u(&mut rng),
                    );
                    let cam = Camera::new(
                        4.0 + 20.0 * u(&mut rng),
                        [100.0 + 200.0 * u(&mut rng), 100.0 + 200.0 * u(&mut rng)],
                        [320.0, 240.0],
                        pose,
                    )
                    .unwrap();
                    let cfb = cam.camera_from_base();
                    let visible = in_base.iter().all(|p| {
                        let q = cfb.transform_point(p);
                        q.z > 0.0 && (q.x / q.z).abs() < 1.5 && (q.y / q.z).abs() < 1.5
                    });
                    if !visible {
                        continue;
                    }
                    let truth = Pose::from_euler_zyz(
                        [
                            u(&mut rng) * 1000.0 - 500.0,
                            u(&mut rng) * 1000.0 - 500.0,
                            u(&mut rng) * 1000.0 - 500.0,
                        ],
                        [6.3 * u(&mut rng), 3.1 * u(&mut rng), 6.3 * u(&mut rng)],
                    )
                    .unwrap();
                    let current: Vec<_> = in_base
                        .iter()
                        .map(|p| truth.inverse().transform_point(p))
                        .collect();
                    let image: Vec<_> = in_base
                        .iter()
                        .map(|p| {
                            cam.project(p).unwrap()
                                + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng))
                        })
                        .collect();
                    done += 1;
                    trials += 1;
                    let problem = PnpProblem::new(&cam, &current, &image, 1.0);
                    let at_truth = problem.cost(&truth).unwrap();
                    match estimate_pnp(&cam, &current, &image, &CameraOptions::default()) {
                        Ok(e) => {
                            let fit = problem.cost(&e.estimate.base_from_current).unwrap();
                            if fit > at_truth * (1.0 + 1e-4) + 1e-9 {
                                wrong.push(format!(
                                    "flat {flat}, n {n}, {near}-{far}: {fit} > {at_truth} px²"
                                ));
                            }
                        }
                        Err(Error::Degenerate { .. })
                            if points::check_geometry("p", &current, 4).is_err() => {}
                        Err(e) => wrong.push(format!("flat {flat}, n {n}, {near}-{far}: {e}")),
                    }
                }
            }
        }
    }
    assert_eq!(trials, 4 * 3 * 3 * 12);
    assert!(wrong.is_empty(), "{} of {trials}: {wrong:#?}", wrong.len());
}

fn any_pose() -> impl Strategy<Value = Pose> {
    crate::core::test_support::any_pose(300.0, 3.0)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn noise_free_motions_are_recovered(
        truth in any_pose(),
        raw in proptest::collection::vec(proptest::array::uniform3(-150.0..150.0f64), 4..14),
        flatness in 0..4usize,
        distance in 400.0..2500.0f64,
        azimuth in -std::f64::consts::PI..std::f64::consts::PI,
        elevation in -1.2..1.2f64,
        roll in -std::f64::consts::PI..std::f64::consts::PI,
        focal in 2.0..20.0f64,
        scale in proptest::array::uniform2(50.0..200.0f64),
        pp in proptest::array::uniform2(-400.0..400.0f64),
    ) {
        // planar, flagged coplanar but not planar, thin (EPnP's domain),
        // and fully three-dimensional sets
        let thickness = [0.0, 0.003, 0.04, 1.0][flatness];
        let current: Vec<Vector3<f64>> = raw
            .iter()
            .map(|p| Vector3::new(p[0], p[1], thickness * p[2]))
            .collect();
        let g = points::geometry(&current);
        let [s1, s2, s3] = g.singular_values;
        prop_assume!(s2 > 0.2 * s1);
        match flatness {
            1 => prop_assume!(s3 > 1e-3 * s1),
            2 => prop_assume!(s3 > 1.5e-2 * s1 && s3 < 4e-2 * s1),
            3 => prop_assume!(s3 > 0.2 * s1),
            _ => {}
        }
        let planar = flatness < 2;
        let in_base: Vec<_> = current.iter().map(|c| truth.transform_point(c)).collect();
        let centroid = in_base.iter().fold(Vector3::zeros(), |a, p| a + p) / in_base.len() as f64;
        let pose = pose_looking_at(centroid, distance, azimuth, elevation, roll);
        let cam = Camera::new(focal, scale, pp, pose).unwrap();
        let image: Vec<_> = in_base.iter().map(|p| cam.project(p).unwrap()).collect();
        let e = estimate_pnp(&cam, &current, &image, &CameraOptions::default()).unwrap();
        prop_assert_eq!(e.coplanar, planar);
        prop_assert!(!e.ambiguous);
        let (dp, dr) = e.estimate.base_from_current.distance(&truth);
        prop_assert!(dp < 1e-6 && dr < 1e-9, "{} mm {} rad, rms {}", dp, dr, e.estimate.quality.residual_rms);
    }

    /// With 0.5 px noise the estimate must fit the image at least as
    /// well as the truth does (else a wrong local minimum was found).
    #[test]
    fn noisy_estimates_fit_better_than_the_truth(
        truth in any_pose(),
        raw in proptest::collection::vec(proptest::array::uniform3(-150.0..150.0f64), 4..14),
        planar in any::<bool>(),
        noise in proptest::collection::vec(proptest::array::uniform2(-0.5..0.5f64), 14),
        distance in 400.0..1500.0f64,
        azimuth in -std::f64::consts::PI..std::f64::consts::PI,
        elevation in -1.2..1.2f64,
    ) {
        let current: Vec<Vector3<f64>> = raw
            .iter()
            .map(|p| Vector3::new(p[0], p[1], if planar { 0.0 } else { p[2] }))
            .collect();
        let g = points::geometry(&current);
        let [s1, s2, s3] = g.singular_values;
        prop_assume!(s2 > 0.2 * s1 && (planar || s3 > 0.2 * s1));
        let in_base: Vec<_> = current.iter().map(|c| truth.transform_point(c)).collect();
        let centroid = in_base.iter().fold(Vector3::zeros(), |a, p| a + p) / in_base.len() as f64;
        let pose = pose_looking_at(centroid, distance, azimuth, elevation, 0.3);
        let cam = Camera::new(6.0, [100.0, 100.0], [0.0, 0.0], pose).unwrap();
        let image: Vec<_> = in_base
            .iter()
            .zip(&noise)
            .map(|(p, n)| cam.project(p).unwrap() + Vector2::new(n[0], n[1]))
            .collect();
        let e = estimate_pnp(&cam, &current, &image, &CameraOptions::default()).unwrap();
        let problem = PnpProblem::new(&cam, &current, &image, 1.0);
        let fit = problem.cost(&e.estimate.base_from_current).unwrap();
        let at_truth = problem.cost(&truth).unwrap();
        prop_assert!(fit <= at_truth * (1.0 + 1e-9), "{} > {}", fit, at_truth);
    }

    #[test]
    fn project_and_lift_round_trip(
        p in proptest::array::uniform3(-200.0..200.0f64),
        // beyond the cube's circumradius (346 mm), so p is in front
        distance in 400.0..2000.0f64,
        azimuth in -std::f64::consts::PI..std::f64::consts::PI,
        elevation in -1.2..1.2f64,
        roll in -std::f64::consts::PI..std::f64::consts::PI,
    ) {
        let pose = pose_looking_at(Vector3::zeros(), distance, azimuth, elevation, roll);
        let cam = Camera::new(6.0, [100.0, 80.0], [10.0, -20.0], pose).unwrap();
        let p = Vector3::from(p);
        let m = cam.project(&p).unwrap();
        let back = cam.lift(&m, cam.depth(&p)).unwrap();
        prop_assert!((back - p).amax() < 1e-9);
    }
}

/// Three points in front of a camera: their unit rays and their positions
/// in E_b1 (mm), from directions `[x, y, 1]` at depths `z` (mm).
fn p3p_scene(
    camera_from_current: &Pose,
    dirs: [[f64; 2]; 3],
    z: [f64; 3],
) -> ([Vector3<f64>; 3], [Vector3<f64>; 3], [f64; 3]) {
    let in_camera = [0, 1, 2].map(|k| Vector3::new(dirs[k][0], dirs[k][1], 1.0) * z[k]);
    let current_from_camera = camera_from_current.inverse();
    let rays = in_camera.map(|p| p.normalize());
    let world = in_camera.map(|p| current_from_camera.transform_point(&p));
    (rays, world, in_camera.map(|p| p.norm()))
}

#[test]
fn p3p_depths_of_a_known_triangle() {
    // an equilateral triangle of side 100 mm, 500 mm straight ahead
    let world = [
        Vector3::new(0.0, 57.735026918962575, 500.0),
        Vector3::new(-50.0, -28.867513459481287, 500.0),
        Vector3::new(50.0, -28.867513459481287, 500.0),
    ];
    let rays = world.map(|p| p.normalize());
    let t = starts::P3pTriple::new(&rays, &world);
    let (depths, n) = starts::p3p_depths(&t);
    let truth = world.map(|p| p.norm());
    assert!(
        depths[..n]
            .iter()
            .any(|s| starts::same_depths(s, &truth, 1e-12)),
        "{:?} vs {truth:?}",
        &depths[..n]
    );
    // the camera itself gives the same pose
    let x = starts::p3p_triple(
        &world,
        &world.map(|p| Vector2::new(p.x / p.z, p.y / p.z)),
        [0, 1, 2],
    )
    .unwrap();
    assert!(x.distance(&Pose::identity()).0 < 1e-9);
    // a triangle of zero size has no solution
    let t0 = starts::P3pTriple::new(&rays, &[world[0]; 3]);
    assert_eq!(starts::p3p_depths(&t0).1, 0);
}

proptest! {
    /// The closed-form P3P finds the true depths, every solution the
    /// search finds, and nothing that does not solve the equations.
    #[test]
    fn p3p_closed_form_finds_every_solution(
        camera_from_current in crate::core::test_support::any_pose(2000.0, 3.0),
        dirs in proptest::array::uniform3(proptest::array::uniform2(-0.6f64..0.6)),
        z in proptest::array::uniform3(200.0f64..3000.0),
    ) {
        let (rays, world, truth) = p3p_scene(&camera_from_current, dirs, z);
        // a triangle of some size, seen at some angle
        let area = (world[1] - world[0]).cross(&(world[2] - world[0])).norm();
        prop_assume!(area > 100.0);
        let t = starts::P3pTriple::new(&rays, &world);
        let (depths, n) = starts::p3p_depths(&t);
        let found = &depths[..n];
        prop_assert!(found.iter().any(|s| starts::same_depths(s, &truth, 1e-8)),
            "truth {:?} not in {:?}", truth, found);
        // each solution is a pose that puts the points on their rays (the
        // pose of a needle-like triangle turns about its long side with
        // the depths' last digits: checked on the others)
        let longest2 = (0..3).map(|k| t.d[k]).fold(0.0, f64::max);
        let well_shaped = area >= 1e-3 * longest2;
        for s in found {
            prop_assert!(s.iter().all(|x| *x > 0.0));
            if !well_shaped {
                continue;
            }
            let in_camera = [rays[0] * s[0], rays[1] * s[1], rays[2] * s[2]];
            let x = points::closed_form(&in_camera, &world).unwrap();
            for (r, w) in rays.iter().zip(&world) {
                let seen = x.transform_point(w).normalize();
                prop_assert!((seen - r).norm() < 1e-7, "{:?}: {}", s, (seen - r).norm());
            }
        }
        for s in starts::p3p_depths_bracketed(&t) {
            // the search's roots are bisected in s_1 alone; its s_2, s_3
            // follow through a square root that loses digits near its
            // branch point
            if t.relative_error(&s) < 1e-8 {
                prop_assert!(found.iter().any(|f| starts::same_depths(f, &s, 1e-6)),
                    "searched {:?} not in {:?}", s, found);
            }
        }
    }
}
