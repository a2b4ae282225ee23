//! The camera calibration with the robot holding a marker.

use nalgebra::{Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::scenes::*;
use super::*;
use crate::core::calib::model_check::Pattern;
use crate::core::error::Error;
use crate::core::pose::Pose;

const MARKER: Vector3<f64> = Vector3::new(10.0, -20.0, 80.0);
const CENTRE: Vector3<f64> = Vector3::new(0.0, 0.0, 300.0);
const HALF: Vector3<f64> = Vector3::new(250.0, 250.0, 200.0);

/// The true camera: a distorting lens behind a slightly tilted 8 mm
/// acrylic window, 1.2 m from the work volume.
fn true_camera() -> Camera {
    let lens =
        PinholeLens::new(820.0, 815.0, 645.0, 470.0, &[-0.18, 0.06, 0.0008, -0.0005]).unwrap();
    look_at(
        lens,
        Some(water_port(25.0, 8.0, 0.03)),
        Vector3::new(300.0, -900.0, 1100.0),
        CENTRE,
    )
}

/// The start the user knows: the nominal lens (no distortion yet, the
/// matrix off by ~2%), the port's distance off by 5 mm and its normal
/// along the axis, no pose, the marker off by a few mm.
fn rough(c: &Camera) -> (CalibrationCamera, Vector3<f64>) {
    let lens = PinholeLens::new(800.0, 800.0, 640.0, 480.0, &[0.0, 0.0, 0.0, 0.0]).unwrap();
    let port = FlatPort {
        distance: c.port.unwrap().distance + 5.0,
        normal: Vector3::z(),
        ..c.port.unwrap()
    };
    (
        CalibrationCamera {
            lens: lens.into(),
            port: Some(port),
            base_from_camera: None,
        },
        MARKER + Vector3::new(3.0, -2.0, 4.0),
    )
}

fn all() -> Refine {
    Refine {
        pose: true,
        matrix: true,
        distortion: true,
        port: true,
        marker: true,
    }
}

#[test]
fn exact_samples_give_back_every_parameter() {
    let truth = true_camera();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let samples = robot_samples(&mut rng, 80, &[truth], &MARKER, CENTRE, HALF, 0.7, 0.0);
    let (start, marker) = rough(&truth);
    let opts = CalibrationOptions {
        refine: all(),
        ..CalibrationOptions::default()
    };
    let c = calibrate_cameras(&[start], marker, &samples, &opts).unwrap();
    assert!(c.converged);
    assert_eq!(c.started_poses, vec![0]);
    assert_eq!(c.parameters.len(), 6 + 4 + 4 + 3 + 3);
    assert_eq!(c.parameters[0], "camera.pose.position.x");
    assert_eq!(c.parameters[5], "camera.pose.rotation.z");
    assert_eq!(c.parameters[6], "camera.matrix.fx");
    assert_eq!(c.parameters[10], "camera.distortion.k1");
    assert_eq!(c.parameters[14], "camera.port.distance");
    assert_eq!(c.parameters[16], "camera.port.normal.y");
    assert_eq!(c.parameters[19], "marker.z");
    let got = &c.cameras[0];
    let (dp, dr) = got.base_from_camera.distance(&truth.base_from_camera);
    assert!(dp < 1e-5 && dr < 1e-8, "{dp} {dr}");
    let (a, b) = (got.lens.parameters(), truth.lens.parameters());
    for k in 0..a.len() {
        assert!(
            (a[k] - b[k]).abs() < 1e-6 * (1.0 + b[k].abs()),
            "{k}: {a:?} vs {b:?}"
        );
    }
    let (pa, pb) = (got.port.unwrap(), truth.port.unwrap());
    assert!(
        (pa.distance - pb.distance).abs() < 1e-5,
        "{} {}",
        pa.distance,
        pb.distance
    );
    assert!((pa.normal - pb.normal).amax() < 1e-8);
    assert!((c.marker_in_tool - MARKER).amax() < 1e-6);
    assert!(c.residual_rms < 1e-6, "{}", c.residual_rms);
    assert!(c.condition_number.is_finite() && c.condition_number > 1.0);
}

#[test]
fn the_std_predicts_the_scatter_over_noise_draws() {
    let truth = true_camera();
    let sigma = 0.3;
    let mut geo = ChaCha8Rng::seed_from_u64(2);
    let exact = robot_samples(&mut geo, 60, &[truth], &MARKER, CENTRE, HALF, 0.7, 0.0);
    let (start, marker) = rough(&truth);
    let opts = CalibrationOptions {
        refine: Refine {
            port: false,
            ..all()
        },
        image_sigma: Some(sigma),
        leave_one_out: false,
        ..CalibrationOptions::default()
    };
    let start = CalibrationCamera {
        port: truth.port,
        ..start
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let draws = 300;
    let mut z2 = [0.0; 17];
    for _ in 0..draws {
        let samples: Vec<CalibrationSample> = exact
            .iter()
            .map(|s| CalibrationSample {
                image: s.image + noise(&mut rng, sigma),
                ..*s
            })
            .collect();
        let c = calibrate_cameras(&[start], marker, &samples, &opts).unwrap();
        let got = &c.cameras[0];
        // errors in the parameters' own coordinates
        let mut e = [0.0; 17];
        let dt = got.base_from_camera.translation - truth.base_from_camera.translation;
        let dr = rotation::log_so3(
            &(got.base_from_camera.rotation * truth.base_from_camera.rotation.transpose()),
        );
        for k in 0..3 {
            e[k] = dt[k];
            e[3 + k] = dr[k];
        }
        let (a, b) = (got.lens.parameters(), truth.lens.parameters());
        for k in 0..8 {
            e[6 + k] = a[k] - b[k];
        }
        let dm = c.marker_in_tool - MARKER;
        for k in 0..3 {
            e[14 + k] = dm[k];
        }
        for k in 0..17 {
            z2[k] += (e[k] / c.std[k]).powi(2) / draws as f64;
        }
    }
    // the mean squared normalised error is 1 to sampling error (χ²₃₀₀/300
    // has sd 0.082: 0.7 to 1.35 is ~4σ for each of the 17)
    for (k, v) in z2.iter().enumerate() {
        assert!((0.7..1.35).contains(v), "parameter {k}: {v}");
    }
}

use crate::core::rotation;

#[test]
fn leave_one_out_agrees_with_real_refits() {
    let truth = true_camera();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let samples = robot_samples(&mut rng, 40, &[truth], &MARKER, CENTRE, HALF, 0.7, 0.3);
    let opts = CalibrationOptions {
        refine: Refine {
            pose: true,
            matrix: true,
            distortion: true,
            port: false,
            marker: true,
        },
        ..CalibrationOptions::default()
    };
    let start = CalibrationCamera {
        lens: truth.lens,
        port: truth.port,
        base_from_camera: None,
    };
    let full = calibrate_cameras(&[start], MARKER, &samples, &opts).unwrap();
    let loo = full.leave_one_out.as_ref().unwrap();
    for i in 0..12 {
        let rest: Vec<CalibrationSample> = samples
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != i)
            .map(|(_, s)| *s)
            .collect();
        let without = calibrate_cameras(
            &[CalibrationCamera {
                base_from_camera: Some(full.cameras[0].base_from_camera),
                lens: full.cameras[0].lens,
                ..start
            }],
            full.marker_in_tool,
            &rest,
            &CalibrationOptions {
                leave_one_out: false,
                ..opts
            },
        )
        .unwrap();
        let s = &samples[i];
        let predicted = without.cameras[0]
            .image(&s.base_from_tool.transform_point(&without.marker_in_tool))
            .unwrap();
        let real = (predicted - s.image).norm();
        assert!(
            (real - loo.errors[i]).abs() < 0.02 * real + 1e-3,
            "sample {i}: refit {real} px, hat matrix {} px",
            loo.errors[i]
        );
        // without the sample, it is predicted worse than it is fitted
        assert!(loo.errors[i] >= full.residuals[i] - 1e-12);
    }
}

#[test]
fn several_cameras_are_calibrated_together_with_their_names() {
    let a = true_camera();
    let b = look_at(
        PinholeLens::new(600.0, 600.0, 640.0, 480.0, &[-0.05, 0.01, 0.0, 0.0]).unwrap(),
        None,
        Vector3::new(-1000.0, 500.0, 900.0),
        CENTRE,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let samples = robot_samples(&mut rng, 60, &[a, b], &MARKER, CENTRE, HALF, 0.7, 0.0);
    let cams = [a, b].map(|c| CalibrationCamera {
        lens: c.lens,
        port: c.port,
        base_from_camera: None,
    });
    let opts = CalibrationOptions {
        refine: Refine {
            marker: true,
            ..Refine::pose()
        },
        naming: Naming::Cameras,
        ..CalibrationOptions::default()
    };
    let c = calibrate_cameras(
        &cams,
        MARKER + Vector3::new(2.0, 2.0, -3.0),
        &samples,
        &opts,
    )
    .unwrap();
    assert_eq!(c.parameters.len(), 15);
    assert_eq!(c.parameters[0], "cameras[0].pose.position.x");
    assert_eq!(c.parameters[6], "cameras[1].pose.position.x");
    assert_eq!(c.parameters[12], "marker.x");
    assert_eq!(c.residual_cameras[1], 1);
    for (got, want) in c.cameras.iter().zip([a, b]) {
        let (dp, dr) = got.base_from_camera.distance(&want.base_from_camera);
        assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
    }
    assert!((c.marker_in_tool - MARKER).amax() < 1e-6);
    // several cameras need the cameras[i] names
    let e = calibrate_cameras(
        &cams,
        MARKER,
        &samples,
        &CalibrationOptions {
            naming: Naming::Camera,
            ..opts
        },
    );
    assert!(matches!(e, Err(Error::InvalidInput { .. })));
}

fn degenerate_reason<T: std::fmt::Debug>(e: crate::core::error::Result<T>) -> String {
    match e {
        Err(Error::Degenerate { reason, .. }) => reason,
        other => panic!("expected degenerate_points, got {other:?}"),
    }
}

#[test]
fn what_the_data_cannot_observe_is_a_typed_degenerate_error() {
    let truth = true_camera();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let samples = robot_samples(&mut rng, 40, &[truth], &MARKER, CENTRE, HALF, 0.7, 0.0);
    let known = CalibrationCamera {
        lens: truth.lens,
        port: truth.port,
        base_from_camera: Some(truth.base_from_camera),
    };
    // too few samples for the parameter count
    let opts = CalibrationOptions {
        refine: all(),
        ..CalibrationOptions::default()
    };
    let r = degenerate_reason(calibrate_cameras(&[known], MARKER, &samples[..10], &opts));
    assert!(
        r.contains("10 samples") && r.contains("20 parameters"),
        "{r}"
    );
    assert!(matches!(
        calibrate_cameras(&[known], MARKER, &samples[..10], &opts),
        Err(Error::Degenerate {
            given: Some(10),
            needed: Some(11),
            ..
        })
    ));

    // the matrix with the pose from coplanar marker points: the tool
    // moves in a plane and keeps its orientation
    let flat = robot_samples(
        &mut rng,
        40,
        &[truth],
        &Vector3::zeros(),
        CENTRE,
        Vector3::new(250.0, 250.0, 1e-9),
        0.0,
        0.0,
    );
    let opts = CalibrationOptions {
        refine: Refine {
            pose: true,
            matrix: true,
            ..Refine::default()
        },
        ..CalibrationOptions::default()
    };
    let r = degenerate_reason(calibrate_cameras(&[known], Vector3::zeros(), &flat, &opts));
    assert!(r.contains("coplanar") && r.contains("matrix"), "{r}");

    // the marker with the pose when the tool never rotated
    let still = robot_samples(&mut rng, 40, &[truth], &MARKER, CENTRE, HALF, 0.0, 0.0);
    let opts = CalibrationOptions {
        refine: Refine {
            pose: true,
            marker: true,
            ..Refine::default()
        },
        ..CalibrationOptions::default()
    };
    let r = degenerate_reason(calibrate_cameras(&[known], MARKER, &still, &opts));
    assert!(r.contains("never rotated"), "{r}");
    // ... but with the pose known, the marker is observable from
    // translations alone
    let c = calibrate_cameras(
        &[known],
        MARKER + Vector3::new(1.0, 1.0, 1.0),
        &still,
        &CalibrationOptions {
            refine: Refine {
                marker: true,
                ..Refine::default()
            },
            ..CalibrationOptions::default()
        },
    )
    .unwrap();
    assert!((c.marker_in_tool - MARKER).amax() < 1e-6);

    // the tool turning about one axis only: the marker's component along
    // it moves every point alike; the rank test names the parameters
    let mut turning = samples.clone();
    let axis = Vector3::new(0.0, 0.0, 1.0);
    for (k, s) in turning.iter_mut().enumerate() {
        let r = rotation::exp_so3(&(axis * (0.3 * k as f64).sin()));
        s.base_from_tool = Pose::new(r, s.base_from_tool.translation);
        s.image = truth
            .image(&s.base_from_tool.transform_point(&MARKER))
            .unwrap();
    }
    let r = degenerate_reason(calibrate_cameras(&[known], MARKER, &turning, &opts));
    assert!(
        r.contains("marker.z") && r.contains("camera.pose.position"),
        "{r}"
    );
}

#[test]
fn bad_input_names_its_field() {
    let truth = true_camera();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let samples = robot_samples(&mut rng, 30, &[truth], &MARKER, CENTRE, HALF, 0.7, 0.0);
    let no_port = CalibrationCamera {
        lens: truth.lens,
        port: None,
        base_from_camera: Some(truth.base_from_camera),
    };
    let field_of = |e: crate::core::error::Result<CameraCalibration>| match e {
        Err(Error::InvalidInput { field, .. }) => field,
        other => panic!("{other:?}"),
    };
    let o = |refine| CalibrationOptions {
        refine,
        ..CalibrationOptions::default()
    };
    let port = Refine {
        port: true,
        ..Refine::default()
    };
    assert_eq!(
        field_of(calibrate_cameras(&[no_port], MARKER, &samples, &o(port))),
        "refine"
    );
    let absent = CalibrationCamera {
        base_from_camera: None,
        ..no_port
    };
    let matrix = Refine {
        matrix: true,
        ..Refine::default()
    };
    assert_eq!(
        field_of(calibrate_cameras(&[absent], MARKER, &samples, &o(matrix))),
        "camera.pose"
    );
    let mut bad = samples.clone();
    bad[3].camera = 2;
    assert_eq!(
        field_of(calibrate_cameras(
            &[no_port],
            MARKER,
            &bad,
            &o(Refine::pose())
        )),
        "samples[3].camera"
    );
    let mut bad = samples.clone();
    bad[4].base_from_tool.rotation[(0, 0)] = 2.0;
    assert_eq!(
        field_of(calibrate_cameras(
            &[no_port],
            MARKER,
            &bad,
            &o(Refine::pose())
        )),
        "samples[4].tool_pose"
    );
    let mut bad = samples.clone();
    bad[5].image = Vector2::new(f64::NAN, 1.0);
    assert!(field_of(calibrate_cameras(
        &[no_port],
        MARKER,
        &bad,
        &o(Refine::pose())
    ))
    .starts_with("samples[5].image"));
    // a marker the start puts behind the window is not visible, named
    let far = calibrate_cameras(
        &[CalibrationCamera {
            port: truth.port,
            ..no_port
        }],
        Vector3::new(0.0, 0.0, 5000.0),
        &samples,
        &o(Refine::pose()),
    );
    assert!(
        matches!(far, Err(Error::NotVisible { ref field, .. }) if field.starts_with("samples[")),
        "{far:?}"
    );
}

#[test]
fn the_model_check_names_unmodelled_distortion_and_ports_and_passes_the_truth() {
    let truth = true_camera();
    let sigma = 0.1;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let samples = robot_samples(&mut rng, 60, &[truth], &MARKER, CENTRE, HALF, 0.7, sigma);
    let opts = CalibrationOptions {
        refine: Refine {
            pose: true,
            matrix: true,
            ..Refine::default()
        },
        image_sigma: Some(sigma),
        ..CalibrationOptions::default()
    };
    // the right model passes
    let right = CalibrationCamera {
        lens: truth.lens,
        port: truth.port,
        base_from_camera: None,
    };
    let c = calibrate_cameras(&[right], MARKER, &samples, &opts).unwrap();
    let m = c.model_check.unwrap();
    assert!(m.passed, "{}", m.reason);
    // the lens without its distortion behind its (modelled, not refined)
    // port: a wrong port distance makes nearly the same field as k1 when
    // the depths vary little, and the reason says both
    let no_distortion = CalibrationCamera {
        lens: PinholeLens::new(820.0, 815.0, 645.0, 470.0, &[])
            .unwrap()
            .into(),
        ..right
    };
    let c = calibrate_cameras(&[no_distortion], MARKER, &samples, &opts).unwrap();
    let m = c.model_check.unwrap();
    assert!(!m.passed, "{}", m.reason);
    assert!(
        matches!(m.pattern, Pattern::Radial | Pattern::Port),
        "{}",
        m.reason
    );
    assert!(
        m.reason.contains("radial terms") && m.reason.contains("port"),
        "{}",
        m.reason
    );
    // the same without a port in the cell: radial
    let dry = Camera {
        port: None,
        ..truth
    };
    let dry_samples = robot_samples(&mut rng, 60, &[dry], &MARKER, CENTRE, HALF, 0.7, sigma);
    let c = calibrate_cameras(
        &[CalibrationCamera {
            port: None,
            ..no_distortion
        }],
        MARKER,
        &dry_samples,
        &opts,
    )
    .unwrap();
    let m = c.model_check.unwrap();
    assert!(!m.passed, "{}", m.reason);
    assert_eq!(m.pattern, Pattern::Radial, "{}", m.reason);
    // the lens without the port: port
    let no_port = CalibrationCamera {
        port: None,
        ..right
    };
    let c = calibrate_cameras(&[no_port], MARKER, &samples, &opts).unwrap();
    let m = c.model_check.unwrap();
    assert!(!m.passed, "{}", m.reason);
    assert_eq!(m.pattern, Pattern::Port, "{}", m.reason);
    // a wrong marker offset, not refined: pose-dependent
    let c = calibrate_cameras(
        &[right],
        MARKER + Vector3::new(0.0, 0.0, 3.0),
        &samples,
        &opts,
    )
    .unwrap();
    let m = c.model_check.unwrap();
    assert!(!m.passed, "{}", m.reason);
    assert_eq!(m.pattern, Pattern::PoseDependent, "{}", m.reason);
}
