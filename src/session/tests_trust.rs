//! Session tests of whole calibrations with the trust features: robust
//! estimates, exclusion, validation, acceptance, the estimate chosen for a
//! replan, and the solver reported.

use nalgebra::Vector3;

use super::replan::{transform_for, ChosenEstimate};
use super::*;
use crate::core::calib::points;
use crate::core::chain::zebra_zero;
use crate::core::pose::Pose;

fn grid_session(n: usize, bad: &[usize]) -> (SessionSpec, Vec<Sample>, Pose) {
    let t = Pose::from_euler_zyz([8.0, -4.0, 3.0], [0.04, -0.02, 0.03]).unwrap();
    let current: Vec<Vector3<f64>> = (0..n)
        .map(|i| {
            let a = i as f64;
            Vector3::new(
                200.0 + 150.0 * ((a * 0.618) % 1.0),
                -100.0 + 200.0 * ((a * 0.414) % 1.0),
                50.0 + 120.0 * ((a * 0.732) % 1.0),
            )
        })
        .collect();
    let grid = current
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let wiggle = Vector3::new(
                (i as f64).sin(),
                (2.0 * i as f64).cos(),
                (0.5 * i as f64).sin(),
            ) * 0.03;
            let off = if bad.contains(&i) {
                Vector3::new(4.0, -3.0, 2.0)
            } else {
                Vector3::zeros()
            };
            t.transform_point(c) + wiggle + off
        })
        .collect();
    let (spec, samples) = pairs_session(grid, &current);
    (spec, samples, t)
}

/// The robust estimate with the default settings.
fn robust_estimate(spec: &SessionSpec, samples: &[Sample]) -> EstimateResult {
    estimate(
        spec,
        samples,
        &EstimateOptions {
            robust: Some(RobustSettings::default()),
            ..EstimateOptions::default()
        },
    )
    .unwrap()
}

/// A method-1 session of the grid `grid` (E_b, mm) and one sample per
/// point, its position `current` (E_b1, mm) given directly.
fn pairs_session(grid: Vec<Vector3<f64>>, current: &[Vector3<f64>]) -> (SessionSpec, Vec<Sample>) {
    let spec = SessionSpec {
        method: Method::Internal,
        chain: zebra_zero(),
        grid: Some(grid),
        cameras: Vec::new(),
        setup: Default::default(),
    };
    let samples = current
        .iter()
        .enumerate()
        .map(|(i, c)| Sample {
            frame: Frame::Current,
            point: i as i64,
            joints: None,
            position: Some([c.x, c.y, c.z]),
            image: None,
            depth: None,
            camera: None,
            tool_pose: None,
        })
        .collect();
    (spec, samples)
}

#[test]
fn robust_calibration_equals_the_fit_without_the_outliers() {
    let (spec, samples, _) = grid_session(15, &[4, 10]);
    let robust = robust_estimate(&spec, &samples);
    let r = robust.robust.as_ref().unwrap();
    assert_eq!(
        r.outliers.iter().map(|o| o.point).collect::<Vec<_>>(),
        vec![4, 10]
    );
    assert_eq!(robust.estimator_name(), "robust");
    assert_eq!(robust.labels, r.inliers);
    let excluded = estimate(
        &spec,
        &samples,
        &EstimateOptions {
            exclude: vec![4, 10],
            ..EstimateOptions::default()
        },
    )
    .unwrap();
    assert_eq!(robust.base_from_current, excluded.base_from_current);
    assert_eq!(excluded.estimator_name(), "least-squares");
    assert_eq!(
        (excluded.solver, excluded.parameterization),
        ("levenberg-marquardt", "quaternion")
    );
    // validation over the fitted points, worst point among them
    let v = robust.validation.unwrap();
    assert!(robust.labels.contains(&v.worst_point) && v.loo_rms > 0.0);
    let w = robust.weakest.unwrap();
    assert!((w.position.direction.norm() - 1.0).abs() < 1e-12);
    // closed form reports no parameterisation
    let cf = estimate(
        &spec,
        &samples,
        &EstimateOptions {
            points: points::Options {
                solver: points::Solver::ClosedForm,
                ..points::Options::default()
            },
            ..EstimateOptions::default()
        },
    )
    .unwrap();
    assert_eq!((cf.solver, cf.parameterization), ("closed-form", "none"));
    // an unknown label cannot be excluded
    let e = estimate(
        &spec,
        &samples,
        &EstimateOptions {
            exclude: vec![3, 77],
            ..EstimateOptions::default()
        },
    );
    assert!(matches!(e, Err(Error::Invalid { field, .. }) if field == "exclude[1]"));
}

/// Outliers that mask each other (4 of 10 pairs, 10σ–50σ at σ = 0.1 mm):
/// in the seeded scenes where some leave as a group, their reason says so
/// and names the group, and the estimate is the fit without them.
#[test]
fn outliers_that_left_as_a_group_say_so() {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};
    let t = Pose::from_euler_zyz([8.0, -4.0, 3.0], [0.3, -0.2, 0.1]).unwrap();
    let mut seen = 0;
    for seed in 0..300u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
        let noise: Vec<Vector3<f64>> = (0..10)
            .map(|_| Vector3::new(normal(), normal(), normal()) * 0.1)
            .collect();
        let current: Vec<Vector3<f64>> = (0..10)
            .map(|_| {
                Vector3::new(
                    rng.gen_range(100.0..500.0),
                    rng.gen_range(-200.0..200.0),
                    rng.gen_range(0.0..240.0),
                )
            })
            .collect();
        let bad = [1usize, 4, 6, 8];
        let grid: Vec<Vector3<f64>> = current
            .iter()
            .zip(&noise)
            .enumerate()
            .map(|(i, (c, e))| {
                let mut p = t.transform_point(c) + e;
                if bad.contains(&i) {
                    let d = Vector3::new(
                        rng.gen_range(-1.0..1.0),
                        rng.gen_range(-1.0..1.0),
                        rng.gen_range(-1.0..1.0),
                    );
                    p += d.normalize() * rng.gen_range(1.0..5.0);
                }
                p
            })
            .collect();
        let (spec, samples) = pairs_session(grid, &current);
        let robust = robust_estimate(&spec, &samples);
        let r = robust.robust.as_ref().unwrap();
        let grouped: Vec<&OutlierReport> = r
            .outliers
            .iter()
            .filter(|o| o.reason.contains("joint F-test"))
            .collect();
        if grouped.is_empty() {
            continue;
        }
        seen += 1;
        let out: Vec<i64> = r.outliers.iter().map(|o| o.point).collect();
        for o in &grouped {
            let list = o
                .reason
                .strip_prefix("left the fit with points [")
                .and_then(|rest| rest.split_once(']'))
                .map(|(list, _)| list)
                .unwrap_or_else(|| panic!("{}", o.reason));
            let members: Vec<i64> = list.split(", ").map(|x| x.parse().unwrap()).collect();
            assert!(
                members.len() >= 2 && members.contains(&o.point),
                "{}",
                o.reason
            );
            assert!(members.iter().all(|m| out.contains(m)), "{}", o.reason);
        }
        let excluded = estimate(
            &spec,
            &samples,
            &EstimateOptions {
                exclude: out,
                ..EstimateOptions::default()
            },
        )
        .unwrap();
        assert_eq!(robust.base_from_current, excluded.base_from_current);
    }
    eprintln!("{seen} scenes had a group");
    assert!(seen >= 3, "only {seen} scenes had a group");
}

#[test]
fn acceptance_names_each_failed_criterion() {
    let (spec, samples, _) = grid_session(12, &[3]);
    let r = estimate(&spec, &samples, &EstimateOptions::default()).unwrap();
    let q = r.quality.as_ref().unwrap();
    let a = Acceptance {
        max_residual_rms: Some(q.residual_rms * 0.5),
        max_position_std: Some(1e3),
        min_points: Some(20),
        ..Acceptance::default()
    };
    let rej = a.judge(&r);
    assert_eq!(rej.len(), 2);
    assert_eq!(rej[0].criterion, "max_residual_rms");
    assert_eq!(rej[0].value, Some(q.residual_rms));
    assert_eq!(rej[1].criterion, "min_points");
    assert_eq!(rej[1].value, Some(12.0));
    assert!(Acceptance::default().judge(&r).is_empty());
}

#[test]
fn replanning_refuses_unaccepted_and_underdetermined_estimates() {
    let mut e = ChosenEstimate {
        id: "est_1".into(),
        accepted: false,
        base_from_current: Pose::from_translation(Vector3::new(1.0, 2.0, 3.0)),
        velocity: None,
        underdetermined: false,
        covariance: None,
    };
    assert!(matches!(transform_for(&e, false), Err(Error::NotAccepted { id }) if id == "est_1"));
    assert_eq!(transform_for(&e, true).unwrap(), e.base_from_current);
    e.accepted = true;
    e.underdetermined = true;
    assert!(matches!(
        transform_for(&e, true),
        Err(Error::Core(crate::core::Error::Degenerate { .. }))
    ));
}

/// Joint readings with a known noise model: every pair is judged in σ of
/// its own covariance `J_p Σ_θ J_pᵀ` (`robust::WeightedPairs`), not against
/// 5σ of the noisiest point. The thesis robot and grid, the E_b1 touches
/// read with Gaussian noise of 0.0005 rad on every joint; in 100 seeded
/// sessions 2–7 of the 18 grid points are displaced by 8–15 times the
/// largest σ of their own covariance (so at least 8σ of it), in a random
/// direction. Every outlier set is exactly the displaced one, the estimate
/// is the weighted fit without them, and in some sessions an outlier's
/// residual is under the reported threshold (5σ of the noisiest point's
/// noisiest direction), which judging every point by that one cut would
/// have kept. With no point displaced, nothing is flagged.
#[test]
fn with_a_joint_noise_model_each_pair_is_judged_by_its_own_covariance() {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    let scenario = crate::sim::Scenario::thesis().unwrap();
    let sigma = 5e-4;
    let sigmas = vec![sigma; scenario.chain.dof()];
    let noise = NoiseModel {
        joints_sigma: Some(sigmas.clone()),
        ..NoiseModel::default()
    };
    let opts = EstimateOptions {
        estimator: Estimator::Weighted,
        noise: Some(noise),
        robust: Some(RobustSettings::default()),
        ..EstimateOptions::default()
    };
    let (mut under_threshold, mut outliers_seen) = (0, 0);
    for seed in 0..120u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x3a11 + seed);
        let n = scenario.original_points.len();
        let k = if seed < 100 { rng.gen_range(2..=7) } else { 0 };
        let mut bad: Vec<usize> = rand::seq::index::sample(&mut rng, n, k).into_vec();
        bad.sort_unstable();
        let mut grid = scenario.original_points.clone();
        let mut samples = Vec::new();
        for (i, q) in scenario.joints_current.iter().enumerate() {
            let read: Vec<f64> = q
                .iter()
                .map(|v| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    v + sigma * z
                })
                .collect();
            if bad.contains(&i) {
                let (_, cov) =
                    crate::core::calib::weighted::point_covariance(&scenario.chain, q, &sigmas)
                        .unwrap();
                let largest = nalgebra::SymmetricEigen::new(cov).eigenvalues.max().sqrt();
                let d = Vector3::new(
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                )
                .normalize();
                grid[i] += d * largest * rng.gen_range(8.0..15.0);
            }
            samples.push(Sample {
                frame: Frame::Current,
                point: i as i64,
                joints: Some(read),
                position: None,
                image: None,
                depth: None,
                camera: None,
                tool_pose: None,
            });
        }
        let spec = SessionSpec {
            method: Method::Internal,
            chain: scenario.chain.clone(),
            grid: Some(grid),
            cameras: Vec::new(),
            setup: Default::default(),
        };
        let robust = estimate(&spec, &samples, &opts).unwrap();
        let r = robust.robust.as_ref().unwrap();
        let found: Vec<i64> = r.outliers.iter().map(|o| o.point).collect();
        let want: Vec<i64> = bad.iter().map(|&i| i as i64).collect();
        assert_eq!(found, want, "seed {seed}");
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
        assert_eq!(excluded.estimator_name(), "weighted");
        assert_eq!(
            robust.base_from_current, excluded.base_from_current,
            "seed {seed}"
        );
        for o in &r.outliers {
            assert!(o.reason.contains("σ of its own noise"), "{}", o.reason);
            outliers_seen += 1;
            under_threshold += usize::from(o.residual <= r.threshold);
        }
    }
    assert!(outliers_seen > 300, "{outliers_seen}");
    assert!(under_threshold > 0, "every outlier was past the one cut");
    eprintln!("{under_threshold} of {outliers_seen} outliers under the one cut");
}
