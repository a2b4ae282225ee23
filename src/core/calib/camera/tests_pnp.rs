//! Method 2 through the general camera: PnP with distortion and flat
//! ports, several cameras, and the weighted and robust variants on them.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scenes::*;
use super::*;
use crate::core::calib::weighted::{self, ImagePoint, WeightedOptions};
use crate::core::error::Error;
use crate::core::pose::Pose;

/// A random camera of any model, maybe behind a port, 1 to 1.6 m from the
/// grid centre at the origin of E_b.
fn random_camera(rng: &mut ChaCha8Rng) -> Camera {
    let lens: Lens = match rng.gen_range(0..3) {
        0 => ThesisLens {
            focal_length: 8.0,
            scale: [100.0, 100.0],
            principal_point: [640.0, 480.0],
        }
        .into(),
        1 => PinholeLens::new(
            rng.gen_range(600.0..1200.0),
            rng.gen_range(600.0..1200.0),
            640.0,
            480.0,
            &[rng.gen_range(-0.3..0.1), 0.05, 0.001, -0.001, 0.0],
        )
        .unwrap()
        .into(),
        _ => FisheyeLens::new(500.0, 500.0, 640.0, 480.0, &[0.02, -0.01, 0.0, 0.0])
            .unwrap()
            .into(),
    };
    let port = match rng.gen_range(0..3) {
        0 => None,
        1 => Some(water_port(
            rng.gen_range(5.0..40.0),
            0.0,
            rng.gen_range(-0.1..0.1),
        )),
        _ => Some(water_port(
            rng.gen_range(5.0..40.0),
            rng.gen_range(5.0..20.0),
            rng.gen_range(-0.1..0.1),
        )),
    };
    let dir = Vector3::new(
        rng.gen_range(-1.0..1.0),
        rng.gen_range(-1.0..1.0),
        rng.gen_range(0.3..1.0),
    )
    .normalize();
    look_at(
        lens,
        port,
        dir * rng.gen_range(1000.0..1600.0),
        Vector3::zeros(),
    )
}

#[test]
fn pnp_recovers_t_bb1_through_any_lens_and_port() {
    let mut rng = ChaCha8Rng::seed_from_u64(34);
    let mut ported = 0;
    for trial in 0..40 {
        let cam = random_camera(&mut rng);
        ported += cam.port.is_some() as usize;
        let truth = random_pose(&mut rng, 60.0, 0.15);
        let grid = box_points(
            &mut rng,
            20,
            Vector3::zeros(),
            Vector3::new(250.0, 250.0, 150.0),
        );
        let current: Vec<_> = grid
            .iter()
            .map(|p| truth.inverse().transform_point(p))
            .collect();
        let image: Vec<_> = grid.iter().map(|p| cam.image(p).unwrap()).collect();
        let e = estimate_pnp(&cam, &current, &image, &CameraOptions::default()).unwrap();
        let (dp, dr) = e.estimate.base_from_current.distance(&truth);
        assert!(
            dp < 1e-6 && dr < 1e-9,
            "trial {trial} {} port {:?}: {dp} mm {dr} rad",
            cam.lens.name(),
            cam.port
        );
        assert!(e.estimate.quality.residual_rms < 1e-6);
    }
    assert!(ported > 15, "{ported}");
}

#[test]
fn pnp_through_a_port_with_noise_is_near_the_truth_and_its_std_is_honest() {
    // a 10 mm acrylic window 15 mm in front of a k1 = −0.21 lens
    let cam = look_at(
        lens_k(-0.21, 0.0),
        Some(water_port(15.0, 10.0, 0.0)),
        Vector3::new(0.0, -300.0, 1300.0),
        Vector3::zeros(),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let truth = random_pose(&mut rng, 50.0, 0.1);
    let grid = box_points(
        &mut rng,
        20,
        Vector3::zeros(),
        Vector3::new(300.0, 300.0, 200.0),
    );
    let current: Vec<_> = grid
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let sigma = 0.3;
    let mut z = Vec::new();
    for _ in 0..200 {
        let image: Vec<_> = grid
            .iter()
            .map(|p| cam.image(p).unwrap() + noise(&mut rng, sigma))
            .collect();
        let o = CameraOptions {
            image_sigma: Some(sigma),
            ..CameraOptions::default()
        };
        let e = estimate_pnp(&cam, &current, &image, &o).unwrap();
        let d = e.estimate.base_from_current.translation - truth.translation;
        let std = e.estimate.quality.std_position;
        z.push(Vector3::new(d.x / std[0], d.y / std[1], d.z / std[2]));
    }
    // the normalised errors have unit variance (to sampling error)
    for k in 0..3 {
        let var = z.iter().map(|v| v[k] * v[k]).sum::<f64>() / z.len() as f64;
        assert!((0.75..1.3).contains(&var), "axis {k}: {var}");
    }
}

#[test]
fn several_cameras_are_fitted_jointly() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for trial in 0..20 {
        let cams: Vec<Camera> = (0..3).map(|_| random_camera(&mut rng)).collect();
        let truth = random_pose(&mut rng, 60.0, 0.15);
        let grid = box_points(
            &mut rng,
            18,
            Vector3::zeros(),
            Vector3::new(250.0, 250.0, 150.0),
        );
        let mut views = Vec::new();
        for (i, p) in grid.iter().enumerate() {
            // camera 0 sees only 3 points, the others overlap
            let seen: &[usize] = match i % 6 {
                0 if i < 18 && views.iter().filter(|v: &&View| v.camera == 0).count() < 3 => {
                    &[0, 1]
                }
                1 | 2 => &[1],
                3 => &[1, 2],
                _ => &[2],
            };
            for &k in seen {
                views.push(View {
                    camera: k,
                    current: truth.inverse().transform_point(p),
                    image: cams[k].image(p).unwrap(),
                });
            }
        }
        let e = estimate_pnp_multi(&cams, &views, &CameraOptions::default()).unwrap();
        let (dp, dr) = e.estimate.base_from_current.distance(&truth);
        assert!(dp < 1e-6 && dr < 1e-9, "trial {trial}: {dp} {dr}");
        assert_eq!(
            e.residual_cameras,
            views.iter().map(|v| v.camera).collect::<Vec<_>>()
        );
        assert_eq!(e.estimate.quality.residuals.len(), views.len());
    }
}

#[test]
fn several_cameras_beat_each_one_alone_and_report_one_covariance() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let cams = [
        look_at(
            lens_k(-0.1, 0.0),
            None,
            Vector3::new(1200.0, 0.0, 300.0),
            Vector3::zeros(),
        ),
        look_at(
            lens_k(-0.1, 0.0),
            Some(water_port(20.0, 8.0, 0.0)),
            Vector3::new(0.0, 1200.0, 300.0),
            Vector3::zeros(),
        ),
    ];
    let truth = random_pose(&mut rng, 50.0, 0.1);
    let grid = box_points(
        &mut rng,
        16,
        Vector3::zeros(),
        Vector3::new(200.0, 200.0, 200.0),
    );
    let sigma = 0.5;
    let views: Vec<View> = grid
        .iter()
        .flat_map(|p| {
            let c = truth.inverse().transform_point(p);
            cams.iter()
                .enumerate()
                .map(move |(k, cam)| (k, c, cam.image(p).unwrap()))
        })
        .map(|(k, c, m)| View {
            camera: k,
            current: c,
            image: m + noise(&mut rng, sigma),
        })
        .collect();
    let o = CameraOptions {
        image_sigma: Some(sigma),
        ..CameraOptions::default()
    };
    let joint = estimate_pnp_multi(&cams, &views, &o).unwrap();
    let det = |m: &nalgebra::Matrix6<f64>| m.determinant();
    for (k, cam) in cams.iter().enumerate() {
        let mine: Vec<&View> = views.iter().filter(|v| v.camera == k).collect();
        let c: Vec<_> = mine.iter().map(|v| v.current).collect();
        let m: Vec<_> = mine.iter().map(|v| v.image).collect();
        let alone = estimate_pnp(cam, &c, &m, &o).unwrap();
        // the joint covariance is smaller than either camera's own
        assert!(det(&joint.estimate.quality.covariance) < det(&alone.estimate.quality.covariance));
        let (pj, _) = weighted::bound_norms(&joint.estimate.quality.covariance);
        let (pa, _) = weighted::bound_norms(&alone.estimate.quality.covariance);
        assert!(pj < pa, "{pj} vs {pa}");
    }
    let (dp, _) = joint.estimate.base_from_current.distance(&truth);
    let (pj, _) = weighted::bound_norms(&joint.estimate.quality.covariance);
    assert!(dp < 4.0 * pj, "{dp} vs std {pj}");
}

#[test]
fn several_cameras_refuse_bad_indices_and_too_little_data() {
    let cam = look_at(
        lens_k(0.0, 0.0),
        None,
        Vector3::new(0.0, 0.0, 1000.0),
        Vector3::zeros(),
    );
    let v = |camera: usize, c: [f64; 3]| View {
        camera,
        current: Vector3::from(c),
        image: Vector2::new(600.0, 500.0),
    };
    let e = estimate_pnp_multi(
        &[cam],
        &[v(0, [0.0; 3]), v(1, [1.0, 0.0, 0.0])],
        &CameraOptions::default(),
    );
    assert!(
        matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "views[1].camera"),
        "{e:?}"
    );
    let e = estimate_pnp_multi(
        &[cam],
        &[v(0, [0.0; 3]), v(0, [1.0, 0.0, 0.0])],
        &CameraOptions::default(),
    );
    assert!(matches!(e, Err(Error::Degenerate { .. })), "{e:?}");
    assert!(estimate_pnp_multi(&[], &[], &CameraOptions::default()).is_err());
}

#[test]
fn weighted_pnp_works_for_any_model_behind_a_port() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..10 {
        let cam = random_camera(&mut rng);
        let truth = random_pose(&mut rng, 40.0, 0.1);
        let grid = box_points(
            &mut rng,
            15,
            Vector3::zeros(),
            Vector3::new(250.0, 250.0, 150.0),
        );
        let pts: Vec<ImagePoint> = grid
            .iter()
            .map(|p| ImagePoint {
                image: cam.image(p).unwrap(),
                current: truth.inverse().transform_point(p),
                current_cov: Matrix3::identity() * 0.01,
            })
            .collect();
        let e =
            weighted::estimate_pnp_weighted(&cam, &pts, 0.3, &WeightedOptions::default()).unwrap();
        let (dp, dr) = e.base_from_current.distance(&truth);
        assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
        let c: Vec<_> = pts.iter().map(|p| p.current).collect();
        let covs: Vec<_> = pts.iter().map(|p| p.current_cov).collect();
        let bound = weighted::camera_crlb(&cam, &c, &covs, &truth, 0.3).unwrap();
        assert!((bound - e.quality.covariance).amax() < 1e-6 * bound.amax());
    }
}

#[test]
fn robust_image_problems_see_the_model() {
    use crate::core::calib::robust::{self, RobustProblem};
    let cam = look_at(
        lens_k(-0.25, 0.05),
        Some(water_port(12.0, 10.0, 0.05)),
        Vector3::new(200.0, -400.0, 1200.0),
        Vector3::zeros(),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let truth = random_pose(&mut rng, 40.0, 0.1);
    let grid = box_points(
        &mut rng,
        12,
        Vector3::zeros(),
        Vector3::new(250.0, 250.0, 150.0),
    );
    let current: Vec<_> = grid
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let image: Vec<_> = grid.iter().map(|p| cam.image(p).unwrap()).collect();
    let problem =
        robust::ImagePoints::new(&cam, &current, &image, |_: &[usize]| Ok(Pose::identity()));
    let mut r = vec![0.0; current.len()];
    problem.residuals(&truth, &mut r);
    assert!(r.iter().all(|x| *x < 1e-6), "{r:?}");
    // the minimal solver's start from bearings of the water rays is near
    let m = problem.minimal(&[0, 3, 6, 9]).unwrap();
    let (dp, _) = m.distance(&truth);
    assert!(dp < 30.0, "{dp}");
    // the linearisation matches central differences of the residual
    let (res, j) = problem.linearize(&truth, 2).unwrap();
    assert!(res.amax() < 1e-6);
    let h = 1e-6;
    for k in 0..6 {
        let mut d = nalgebra::Vector6::zeros();
        d[k] = h;
        let plus = super::refine::retract_left(&truth, &(rot_first(&d)));
        let minus = super::refine::retract_left(&truth, &(-rot_first(&d)));
        let f = |x: &Pose| image[2] - cam.image(&x.transform_point(&current[2])).unwrap();
        let fd = (f(&plus) - f(&minus)) / (2.0 * h);
        assert!(
            (fd.x - j[(0, k)]).abs() < 1e-4 * (1.0 + j.amax()),
            "{k}: {fd} vs {j}"
        );
        assert!((fd.y - j[(1, k)]).abs() < 1e-4 * (1.0 + j.amax()));
    }
}

/// The robust problems order their perturbation `[δ_r; δ_p]`; `retract_left`
/// takes `[δ_p; δ_r]`.
fn rot_first(d: &nalgebra::Vector6<f64>) -> nalgebra::Vector6<f64> {
    nalgebra::Vector6::new(d[3], d[4], d[5], d[0], d[1], d[2])
}
