//! Tests of `recal simulate` (through [`super::run`] and [`super::simulate`]).

use super::*;

fn args(noise: &str, points: usize, trials: usize, estimator: EstimatorKind) -> SimulateArgs {
    SimulateArgs {
        noise: noise.into(),
        points: Some(points),
        trials,
        estimator,
        format: Format::Json,
        threads: 1,
        ..SimulateArgs::default()
    }
}

fn json_of(a: &SimulateArgs) -> serde_json::Value {
    let mut out = Vec::new();
    run(a, &mut out).unwrap();
    serde_json::from_slice(&out).unwrap()
}

#[test]
fn same_seed_same_numbers_any_thread_count() {
    let a = args("thesis", 10, 40, EstimatorKind::LeastSquares);
    let one = json_of(&a);
    let again = json_of(&a);
    assert_eq!(one, again);
    let two = json_of(&SimulateArgs {
        threads: 2,
        ..a.clone()
    });
    assert_eq!(one, two);
    let other = json_of(&SimulateArgs { seed: 2, ..a });
    assert_ne!(one["position_rms"], other["position_rms"]);
    for key in ["position_rms", "rotation_rms"] {
        assert!(one[key].as_f64().unwrap() > 0.0);
    }
    assert!(one["crlb"]["position"].as_f64().unwrap() > 0.0);
    assert!(one["crlb"]["rotation"].as_f64().unwrap() > 0.0);
}

#[test]
fn collinear_subset_is_reported_as_degenerate() {
    let a = args("thesis", 3, 30, EstimatorKind::LeastSquares);
    let v = json_of(&a);
    assert_eq!(v["degenerate"], true);
    assert!(v["degenerate_reason"]
        .as_str()
        .unwrap()
        .contains("collinear"));
    assert!(v["position_rms"].is_null());
    assert!(v["crlb"].is_null());
    // the estimator itself refuses (nearly) every noisy trial as well
    assert!(
        v["rejected_trials"].as_u64().unwrap() >= 25,
        "{}",
        v["rejected_trials"]
    );
    let mut out = Vec::new();
    run(
        &SimulateArgs {
            format: Format::Table,
            ..a
        },
        &mut out,
    )
    .unwrap();
    assert!(String::from_utf8(out).unwrap().contains("DEGENERATE"));
}

#[test]
fn noise_free_runs_are_exact() {
    let v = json_of(&args("none", 18, 3, EstimatorKind::LeastSquares));
    assert!(v["position_rms"].as_f64().unwrap() < 1e-8);
    assert!(v["crlb"].is_null(), "zero noise has no bound");
}

#[test]
fn bad_flags_are_refused_with_a_reason() {
    for (a, needle) in [
        (
            args("gauss:1", 18, 1, EstimatorKind::LeastSquares),
            "unknown model",
        ),
        (args("thesis", 19, 1, EstimatorKind::LeastSquares), "points"),
        (
            args("none", 18, 1, EstimatorKind::Weighted),
            "zero variance",
        ),
        (
            SimulateArgs {
                scenario: "/nonexistent.json".into(),
                ..SimulateArgs::default()
            },
            "nonexistent",
        ),
        (
            SimulateArgs {
                known_noise: true,
                ..args("gaussian:0.001", 18, 1, EstimatorKind::Robust)
            },
            "--known-noise: only with --outliers",
        ),
        (
            SimulateArgs {
                known_noise: true,
                outliers: Some("0.2:5".into()),
                ..args("gaussian:0.001", 18, 1, EstimatorKind::LeastSquares)
            },
            "--known-noise: only with --estimator robust",
        ),
        (
            SimulateArgs {
                known_noise: true,
                outliers: Some("0.2:5".into()),
                ..args("none", 18, 1, EstimatorKind::Robust)
            },
            "must not be zero",
        ),
        (
            SimulateArgs {
                method: Method::Camera,
                known_noise: true,
                outliers: Some("0.2:5".into()),
                image_noise: Some("none".into()),
                ..args("gaussian:0.001", 18, 1, EstimatorKind::Robust)
            },
            "the image noise must not be zero",
        ),
        (
            SimulateArgs {
                method: Method::Velocity,
                outliers: Some("0.2:5".into()),
                ..args("gaussian:0.001", 18, 1, EstimatorKind::LeastSquares)
            },
            "only for --method internal or camera",
        ),
    ] {
        let mut out = Vec::new();
        let e = run(&a, &mut out).unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
    }
}

/// The efficiency check of the issue: gaussian:0.003 on the thesis grid.
/// The weighted ML is at the bound, the unweighted least squares above it.
/// 1000 trials, as the acceptance criterion: the relative standard error of
/// an RMS over m trials of a roughly chi-distributed error (3 dof) is
/// between 1/sqrt(3m) and 1/sqrt(2m), about 2%, so 5% is 2.5 standard
/// errors; the unweighted estimator sits at 1.12–1.15 here.
#[test]
fn weighted_reaches_the_bound_and_least_squares_does_not() {
    let s = Scenario::thesis().unwrap();
    for n in [18, 10] {
        let w = simulate(
            &s,
            &args("gaussian:0.003", n, 1000, EstimatorKind::Weighted),
            2,
            &|| {},
        )
        .unwrap();
        let u = simulate(
            &s,
            &args("gaussian:0.003", n, 1000, EstimatorKind::LeastSquares),
            2,
            &|| {},
        )
        .unwrap();
        let [wp, wr] = w.efficiency.unwrap();
        let [up, ur] = u.efficiency.unwrap();
        assert!(
            (wp - 1.0).abs() < 0.05 && (wr - 1.0).abs() < 0.05,
            "N={n} weighted {wp} {wr}"
        );
        // same noise draws (same seed): the comparison is paired
        assert!(
            up > wp * 1.07 && ur > wr * 1.07,
            "N={n} unweighted {up} {ur} vs weighted {wp} {wr}"
        );
        assert_eq!(w.accepted_trials, 1000);
        assert_eq!(w.not_converged, 0);
    }
}

#[test]
fn known_mean_removes_the_bias_of_thesis_noise() {
    let s = Scenario::thesis().unwrap();
    let raw = simulate(
        &s,
        &args("thesis", 18, 300, EstimatorKind::LeastSquares),
        2,
        &|| {},
    )
    .unwrap();
    let fixed = simulate(
        &s,
        &SimulateArgs {
            known_mean: true,
            ..args("thesis", 18, 300, EstimatorKind::LeastSquares)
        },
        2,
        &|| {},
    )
    .unwrap();
    let norm = |b: [f64; 3]| (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
    let braw = norm(raw.errors.as_ref().unwrap().position_bias);
    let bfix = norm(fixed.errors.as_ref().unwrap().position_bias);
    // standard error of the mean over 300 trials ≈ crlb / sqrt(300)
    let se = fixed.crlb.as_ref().unwrap().position / 300f64.sqrt();
    assert!(braw > 10.0 * se, "bias {braw} vs se {se}");
    assert!(
        bfix < 4.0 * se,
        "bias after subtracting the mean {bfix} vs se {se}"
    );
    assert!(raw.position_rms.unwrap() > fixed.position_rms.unwrap());
}

#[test]
fn camera_depth_and_velocity_run() {
    let s = Scenario::thesis().unwrap();
    for method in [Method::CameraDepth, Method::Camera, Method::Velocity] {
        let a = SimulateArgs {
            method,
            ..args("gaussian:0.003", 18, 20, EstimatorKind::LeastSquares)
        };
        let r = simulate(&s, &a, 1, &|| {}).unwrap();
        assert_eq!(r.accepted_trials, 20, "{method:?} {:?}", r.first_failure);
        assert!(r.position_rms.unwrap() < 10.0);
    }
    // velocity must agree with method 1 on the same draws
    let a = args("gaussian:0.003", 10, 10, EstimatorKind::LeastSquares);
    let m1 = simulate(&s, &a, 1, &|| {}).unwrap();
    let m3 = simulate(
        &s,
        &SimulateArgs {
            method: Method::Velocity,
            ..a
        },
        1,
        &|| {},
    )
    .unwrap();
    assert!((m1.position_rms.unwrap() - m3.position_rms.unwrap()).abs() < 1e-6);
}

#[test]
fn weighted_camera_reaches_its_bound() {
    let s = Scenario::thesis().unwrap();
    let a = SimulateArgs {
        method: Method::Camera,
        image_noise: Some("gaussian:0.5".into()),
        ..args("gaussian:0.003", 18, 400, EstimatorKind::Weighted)
    };
    let w = simulate(&s, &a, 2, &|| {}).unwrap();
    let u = simulate(
        &s,
        &SimulateArgs {
            estimator: EstimatorKind::LeastSquares,
            ..a.clone()
        },
        2,
        &|| {},
    )
    .unwrap();
    let [wp, wr] = w.efficiency.unwrap();
    let [up, _] = u.efficiency.unwrap();
    // 400 trials: ~3% standard error; 10% is > 3 of them
    assert!(
        (wp - 1.0).abs() < 0.1 && (wr - 1.0).abs() < 0.1,
        "{wp} {wr}"
    );
    assert!(up >= wp, "{up} {wp}");
    // PnP needs 4 points: N = 3 is degenerate for the camera too
    let d = simulate(
        &s,
        &SimulateArgs {
            points: Some(3),
            trials: 5,
            ..a.clone()
        },
        1,
        &|| {},
    )
    .unwrap();
    assert!(d.degenerate);
}

#[test]
fn golden_registration_with_isotropic_weights() {
    // Equal isotropic covariances: the weighted ML estimate is the
    // least-squares optimum of ../shared/reference/registration.json (SciPy).
    use crate::core::calib::weighted::{estimate_weighted, WeightedOptions, WeightedPair};
    use crate::core::pose::Pose;
    use nalgebra::{Matrix3, Vector3};
    let v = crate::core::test_support::reference("registration.json");
    let vec3 = |x: &serde_json::Value| {
        Vector3::new(
            x[0].as_f64().unwrap(),
            x[1].as_f64().unwrap(),
            x[2].as_f64().unwrap(),
        )
    };
    let mut checked = 0;
    for case in v["cases"].as_array().unwrap() {
        let pairs: Vec<_> = case["original"]
            .as_array()
            .unwrap()
            .iter()
            .zip(case["current"].as_array().unwrap())
            .map(|(o, c)| WeightedPair {
                original: vec3(o),
                original_cov: Matrix3::identity() * 0.25,
                current: vec3(c),
                current_cov: Matrix3::identity() * 0.25,
            })
            .collect();
        let e = estimate_weighted(&pairs, &WeightedOptions::default()).unwrap();
        let opt = &case["least_squares_optimum"];
        let pos = vec3(&opt["position"]);
        let q = opt["quaternion"].as_array().unwrap();
        let q = [0, 1, 2, 3].map(|k| q[k].as_f64().unwrap());
        let expect = Pose::from_quaternion([pos.x, pos.y, pos.z], q).unwrap();
        let (dp, dr) = e.base_from_current.distance(&expect);
        assert!(dp < 1e-6 && dr < 1e-9, "{}: {dp} {dr}", case["label"]);
        checked += 1;
    }
    assert!(checked >= 3);
    // and the degenerate case is refused
    let d = &v["degenerate"][0];
    let pairs: Vec<_> = d["original"]
        .as_array()
        .unwrap()
        .iter()
        .zip(d["current"].as_array().unwrap())
        .map(|(o, c)| WeightedPair {
            original: vec3(o),
            original_cov: Matrix3::identity(),
            current: vec3(c),
            current_cov: Matrix3::identity(),
        })
        .collect();
    assert!(estimate_weighted(&pairs, &WeightedOptions::default()).is_err());
}

/// `--outliers` with `--known-noise`: the robust estimator given the joint
/// noise judges each pair in σ of its own covariance. Outliers of 1.5–3 mm
/// at 0.0005 rad (each pair's σ 0.1–0.33 mm along its axes) are mostly
/// kept by the scale estimated from the residuals, and found with the
/// noise model, with no clean pair flagged. 40 trials, seed 1.
#[test]
fn known_noise_finds_outliers_the_residual_scale_cannot() {
    let run_with = |known_noise: bool| {
        json_of(&SimulateArgs {
            estimator: EstimatorKind::Robust,
            outliers: Some("0.4:3".into()),
            known_noise,
            ..args("gaussian:0.0005", 18, 40, EstimatorKind::Robust)
        })
    };
    let (without, with) = (run_with(false), run_with(true));
    assert_eq!(with["known_noise"], true);
    let n = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap();
    assert_eq!(n(&with, "false_alarms"), 0, "{with}");
    assert!(
        n(&with, "missed") * 10 < n(&without, "missed"),
        "missed {} with the noise model, {} without",
        n(&with, "missed"),
        n(&without, "missed")
    );
    assert!(n(&with, "exact_recoveries") >= 38, "{with}");
    assert!(n(&without, "exact_recoveries") < n(&with, "exact_recoveries"));
}

/// `--outliers` for the camera: image points displaced by 10–20 px (about
/// 11–22 times the per-axis σ of a point at 0.003 rad and 0.5 px) are
/// found, every set exactly, and the robust estimate is the clean-data fit;
/// at 5–10 px the noise model finds most of what the residuals' scale
/// misses. 40 trials, seed 1.
#[test]
fn camera_outliers_are_found_in_the_image() {
    let run_with = |o: &str, known_noise: bool| {
        json_of(&SimulateArgs {
            method: Method::Camera,
            image_noise: Some("gaussian:0.5".into()),
            outliers: Some(o.into()),
            known_noise,
            ..args("gaussian:0.003", 18, 40, EstimatorKind::Robust)
        })
    };
    let n = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap();
    for known_noise in [false, true] {
        let gross = run_with("0.2:20", known_noise);
        assert_eq!(gross["size_px"], 20.0, "{gross}");
        assert!(gross.get("size_mm").is_none(), "{gross}");
        assert_eq!(n(&gross, "exact_recoveries"), 40, "{gross}");
        assert_eq!(gross["estimator_vs_clean"]["position_max"], 0.0, "{gross}");
    }
    let (without, with) = (run_with("0.4:10", false), run_with("0.4:10", true));
    assert!(
        n(&with, "missed") * 4 < n(&without, "missed"),
        "missed {} with the noise model, {} without",
        n(&with, "missed"),
        n(&without, "missed")
    );
}
