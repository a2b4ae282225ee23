//! Benchmarks: method 3, velocity space (SPEC §6), on the thesis' 18-point
//! grid (Table 3.2) displaced by the true T_bb1 (Table 3.3), M = 10 steps.
//!
//! `cargo bench --bench velocity -- --warm-up-time 1 --measurement-time 3`
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{DVector, Vector3};
use rand::{Rng, SeedableRng};
use recal::core::calib::{points, velocity};
use recal::core::pose::Pose;

include!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/support/reference_path.rs"
));

fn thesis_scenario() -> (Vec<Vector3<f64>>, Pose) {
    let path = reference_path("zebra_zero.json");
    let text = std::fs::read_to_string(path).expect("zebra_zero.json");
    let z: serde_json::Value = serde_json::from_str(&text).expect("valid JSON");
    let f = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect()
    };
    let grid = z["grid"]
        .as_array()
        .expect("grid")
        .iter()
        .map(|p| Vector3::from_vec(f(p)))
        .collect();
    let p = f(&z["truth"]["position"]);
    let e = f(&z["truth"]["euler_zyz"]);
    let truth = Pose::from_euler_zyz([p[0], p[1], p[2]], [e[0], e[1], e[2]]).expect("truth");
    (grid, truth)
}

fn bench(c: &mut Criterion) {
    let (grid, truth) = thesis_scenario();
    let inv = truth.inverse();
    let current: Vec<_> = grid.iter().map(|l| inv.transform_point(l)).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2005);
    let noisy: Vec<_> = current
        .iter()
        .map(|c| c + Vector3::new(rng.gen(), rng.gen(), rng.gen()))
        .collect();
    let opts = velocity::VelocityOptions::default();
    let thesis = velocity::VelocityOptions {
        alpha: 0.75,
        backtracking: false,
        ..Default::default()
    };

    let mut g = c.benchmark_group("velocity");
    g.bench_function("estimate_18pt_noise_free", |b| {
        b.iter(|| velocity::estimate(black_box(&grid), black_box(&current), &opts).unwrap())
    });
    g.bench_function("estimate_18pt_noisy", |b| {
        b.iter(|| velocity::estimate(black_box(&grid), black_box(&noisy), &opts).unwrap())
    });
    g.bench_function("estimate_18pt_noisy_thesis_alpha_0.75", |b| {
        b.iter(|| velocity::estimate(black_box(&grid), black_box(&noisy), &thesis).unwrap())
    });
    g.bench_function("estimate_18pt_noisy_M100", |b| {
        let o = velocity::VelocityOptions {
            steps: 100,
            ..Default::default()
        };
        b.iter(|| velocity::estimate(black_box(&grid), black_box(&noisy), &o).unwrap())
    });
    // For comparison: one dense Newton step, D (54 x 60) and its SVD
    // pseudo-inverse, as (4.7) reads literally.
    let profile = velocity::estimate(&grid, &noisy, &thesis_one_step())
        .map(|e| e.profile)
        .unwrap_or_else(|_| velocity::VelocityProfile::zero(1.0, 10));
    g.bench_function("dense_step_D_54x60_svd_pinv", |b| {
        b.iter(|| {
            let d = velocity::jacobian(black_box(&profile), &noisy);
            let e = velocity::residuals(&profile, &grid, &noisy);
            let e = DVector::from_iterator(3 * e.len(), e.iter().flat_map(|x| [x.x, x.y, x.z]));
            d.pseudo_inverse(1e-9).unwrap() * e
        })
    });
    g.bench_function("method1_points_estimate_18pt_noisy", |b| {
        b.iter(|| {
            points::estimate(
                black_box(&grid),
                black_box(&noisy),
                &points::Options::default(),
            )
            .unwrap()
        })
    });
    g.finish();

    let est = velocity::estimate(&grid, &noisy, &opts).unwrap();
    let est_t = velocity::estimate(&grid, &noisy, &thesis).unwrap();
    let m1 = points::estimate(&grid, &noisy, &points::Options::default()).unwrap();
    let (dp, dr) = est.base_from_current.distance(&m1.base_from_current);
    println!(
        "iterations: alpha=1 {} / thesis alpha=0.75 {}; |method3 - method1| = {dp:.2e} mm, {dr:.2e} rad",
        est.iterations, est_t.iterations
    );
}

/// A mid-iteration profile (not the zero one) for the dense step.
fn thesis_one_step() -> velocity::VelocityOptions {
    velocity::VelocityOptions {
        alpha: 0.5,
        backtracking: false,
        tolerance: 1e-3,
        ..Default::default()
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
