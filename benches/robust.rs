//! Benchmarks of robust estimation (`"estimator": "robust"`): the whole
//! classification and refit ([`robust_fit`]) on seeded synthetic scenes.
//!
//! - method 1: 50 point pairs, 0.1 mm Gaussian noise, 40% of them gross
//!   outliers (5 to 25 mm off), refit by least squares (LM from the closed
//!   form, as the service does);
//! - method 1 with its noise model: the same pairs, each judged in σ of
//!   its own covariance ([`WeightedPairs`], cut at 5σ), refit by the
//!   weighted estimator;
//! - PnP: 50 image points, 0.5 px noise, 20% on reflections (20 to 120 px
//!   off), refit by the service's PnP;
//! - PnP with its noise model: the same points, known in E_b1 to 0.3 mm
//!   per axis, each judged in σ of its own image covariance
//!   ([`WeightedImagePoints`], cut at 5σ), refit by the weighted PnP.
//!
//! - method 1 from joint readings without a noise model: the same
//!   points, each pair's noise drawn in a shape of its own (up to 3 times
//!   larger along one axis than another, as `J_p J_pᵀ` is on the thesis
//!   grid), classified both with one σ and in those shapes
//!   ([`robust_fit_shaped`], what a session of joint readings runs), refit
//!   by least squares.
//!
//! Each at 50 points (the benchmark) and at 18 (the thesis grid's
//! size; 40% is then 7 pairs and 20% 4 image points; until 23 Dec the
//! consensus tried every minimal set there, 816 of 3 pairs and 3 060 of 4
//! image points, and now draws them at random as at 50).
//!
//! Run: `cargo bench --bench robust -- --warm-up-time 1 --measurement-time 3`.
//! Goal: under 1 ms each.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use recal::core::calib::camera::{estimate_pnp, Camera, CameraOptions};
use recal::core::calib::points;
use recal::core::calib::robust::shape::robust_fit_shaped;
use recal::core::calib::robust::{
    robust_fit, ImagePoints, PointPairs, RobustOptions, WeightedImagePoints, WeightedPairs,
    THRESHOLD_SIGMAS,
};
use recal::core::calib::weighted::{
    estimate_pnp_weighted, estimate_weighted, ImagePoint, WeightedOptions, WeightedPair,
};
use recal::core::pose::Pose;
use recal::core::rotation;

fn unit(rng: &mut impl Rng) -> Vector3<f64> {
    let v: Vector3<f64> = Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    );
    v.normalize()
}

/// `base_from_current` of [`pairs_scene`].
fn pairs_pose() -> Pose {
    Pose::new(
        rotation::exp_so3(&Vector3::new(0.1, -0.2, 0.3)),
        Vector3::new(40.0, -25.0, 10.0),
    )
}

fn pairs_scene(n: usize) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let t = pairs_pose();
    let current: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                rng.gen_range(100.0..600.0),
                rng.gen_range(-300.0..300.0),
                rng.gen_range(0.0..400.0),
            )
        })
        .collect();
    let original = current
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let noise: Vector3<f64> = Vector3::new(
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            ) * 0.1;
            let mut p = t.transform_point(c) + noise;
            // 40%: two of every five, the first round(0.4 n) of them
            if i % 5 < 2 && (i / 5) * 2 + i % 5 < (2 * n + 2) / 5 {
                p += unit(&mut rng) * rng.gen_range(5.0..25.0);
            }
            p
        })
        .collect();
    (original, current)
}

fn pnp_scene(n: usize) -> (Camera, Vec<Vector3<f64>>, Vec<Vector2<f64>>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let t = Pose::new(
        rotation::exp_so3(&Vector3::new(0.02, -0.03, 0.05)),
        Vector3::new(10.0, -5.0, 3.0),
    );
    let current: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            Vector3::new(
                rng.gen_range(100.0..500.0),
                rng.gen_range(-200.0..200.0),
                rng.gen_range(0.0..300.0),
            )
        })
        .collect();
    let target = t.transform_point(&Vector3::new(300.0, 0.0, 150.0));
    let from = target + Vector3::new(1.0, 0.5, 0.8).normalize() * 1500.0;
    let z = (target - from).normalize();
    let x = Vector3::z().cross(&z).normalize();
    let y = z.cross(&x);
    let cam = Camera::new(
        8.0,
        [120.0, 120.0],
        [320.0, 240.0],
        Pose::new(Matrix3::from_columns(&[x, y, z]), from),
    )
    .expect("camera");
    let image = current
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut m = cam.project(&t.transform_point(c)).expect("in front")
                + Vector2::new(
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                ) * 0.5;
            if i % 5 == 0 {
                let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                m += Vector2::new(a.cos(), a.sin()) * rng.gen_range(20.0..120.0);
            }
            m
        })
        .collect();
    (cam, current, image)
}

/// The pairs of [`pairs_scene`] with each pair's noise (0.1 mm per axis on
/// average) drawn from a covariance of its own, `A Aᵀ` with `A` 1 plus up
/// to ±0.5 in each entry, given as the pair's shape on the E_b side.
fn shaped_scene(n: usize) -> Vec<WeightedPair> {
    let (o, cur) = pairs_scene(n);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let t = pairs_pose();
    o.iter()
        .zip(&cur)
        .map(|(a, c)| {
            let m = Matrix3::from_fn(|i, j| f64::from(u8::from(i == j)) + rng.gen_range(-0.5..0.5));
            let z: Vector3<f64> = Vector3::new(
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            );
            // an outlier of pairs_scene stays one: its displacement kept
            let planted = a - t.transform_point(c);
            let gross = if planted.norm() > 2.0 {
                planted
            } else {
                Vector3::zeros()
            };
            WeightedPair {
                original: t.transform_point(c) + gross + m * z * 0.1,
                original_cov: m * m.transpose(),
                current: *c,
                current_cov: Matrix3::zeros(),
            }
        })
        .collect()
}

fn bench_n(c: &mut Criterion, n: usize) {
    let (o, cur) = pairs_scene(n);
    let fit = |idx: &[usize]| {
        let oo: Vec<_> = idx.iter().map(|&i| o[i]).collect();
        let cc: Vec<_> = idx.iter().map(|&i| cur[i]).collect();
        points::estimate(&oo, &cc, &points::Options::default()).map(|e| e.base_from_current)
    };
    let problem = PointPairs {
        original: &o,
        current: &cur,
        fit,
    };
    let r = robust_fit(&problem, &RobustOptions::default()).expect("robust");
    assert_eq!(
        r.outliers.len(),
        (2 * n + 2) / 5,
        "the corrupted pairs are found"
    );
    c.bench_function(&format!("robust method 1, {n} pairs, 40% outliers"), |b| {
        b.iter(|| robust_fit(black_box(&problem), &RobustOptions::default()).expect("robust"))
    });

    // the same pairs with their noise model (0.1 mm on the E_b points):
    // every residual whitened by its pair's covariance, the weighted fit
    let pairs: Vec<WeightedPair> = o
        .iter()
        .zip(&cur)
        .map(|(a, b)| WeightedPair {
            original: *a,
            original_cov: Matrix3::identity() * 0.01,
            current: *b,
            current_cov: Matrix3::zeros(),
        })
        .collect();
    let fit = |idx: &[usize]| {
        let sub: Vec<_> = idx.iter().map(|&i| pairs[i]).collect();
        estimate_weighted(&sub, &WeightedOptions::default()).map(|e| e.base_from_current)
    };
    let problem = WeightedPairs::new(&pairs, &o, &cur, fit);
    let opts = RobustOptions {
        threshold: Some(THRESHOLD_SIGMAS),
        ..RobustOptions::default()
    };
    let r = robust_fit(&problem, &opts).expect("robust");
    assert_eq!(
        r.outliers.len(),
        (2 * n + 2) / 5,
        "the corrupted pairs are found"
    );
    c.bench_function(
        &format!("robust method 1 with a noise model, {n} pairs, 40% outliers"),
        |b| b.iter(|| robust_fit(black_box(&problem), &opts).expect("robust")),
    );

    // joint readings: each pair's noise in a shape of its own
    let shapes = shaped_scene(n);
    let fit = |idx: &[usize]| {
        let oo: Vec<_> = idx.iter().map(|&i| shapes[i].original).collect();
        let cc: Vec<_> = idx.iter().map(|&i| shapes[i].current).collect();
        points::estimate(&oo, &cc, &points::Options::default()).map(|e| e.base_from_current)
    };
    let r = robust_fit_shaped(&shapes, fit, &RobustOptions::default()).expect("robust");
    assert_eq!(
        r.fit.outliers.len(),
        (2 * n + 2) / 5,
        "the corrupted pairs are found"
    );
    c.bench_function(
        &format!("robust method 1 from joint readings, {n} pairs, 40% outliers"),
        |b| {
            b.iter(|| {
                robust_fit_shaped(black_box(&shapes), fit, &RobustOptions::default())
                    .expect("robust")
            })
        },
    );

    let (cam, cur, image) = pnp_scene(n);
    let fit = |idx: &[usize]| {
        let cc: Vec<_> = idx.iter().map(|&i| cur[i]).collect();
        let mm: Vec<_> = idx.iter().map(|&i| image[i]).collect();
        estimate_pnp(&cam, &cc, &mm, &CameraOptions::default())
            .map(|e| e.estimate.base_from_current)
    };
    let problem = ImagePoints::new(&cam, &cur, &image, fit);
    let r = robust_fit(&problem, &RobustOptions::default()).expect("robust");
    assert_eq!(
        r.outliers.len(),
        n.div_ceil(5),
        "the corrupted points are found"
    );
    c.bench_function(&format!("robust PnP, {n} points, 20% outliers"), |b| {
        b.iter(|| robust_fit(black_box(&problem), &RobustOptions::default()).expect("robust"))
    });

    // the same image points with their noise model: 0.5 px, and the
    // points in E_b1 known to 0.3 mm per axis
    let pts: Vec<ImagePoint> = cur
        .iter()
        .zip(&image)
        .map(|(c, m)| ImagePoint {
            image: *m,
            current: *c,
            current_cov: Matrix3::identity() * 0.09,
        })
        .collect();
    let fit = |idx: &[usize]| {
        let sub: Vec<_> = idx.iter().map(|&i| pts[i]).collect();
        estimate_pnp_weighted(&cam, &sub, 0.5, &WeightedOptions::default())
            .map(|e| e.base_from_current)
    };
    let problem = WeightedImagePoints::new(&cam, &pts, &cur, &image, 0.5, fit);
    let r = robust_fit(&problem, &opts).expect("robust");
    assert_eq!(
        r.outliers.len(),
        n.div_ceil(5),
        "the corrupted points are found"
    );
    c.bench_function(
        &format!("robust PnP with a noise model, {n} points, 20% outliers"),
        |b| b.iter(|| robust_fit(black_box(&problem), &opts).expect("robust")),
    );
}

fn bench(c: &mut Criterion) {
    // 50 points: the benchmark; 18: the thesis grid's size
    bench_n(c, 50);
    bench_n(c, 18);
}

criterion_group!(benches, bench);
criterion_main!(benches);
