//! Forward kinematics, Jacobian (the Zebra Zero, and with a β on joint 2)
//! and method 1 on the thesis grid.
//!
//! `cargo bench --bench kinematics`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use recal::core::calib::points::{self, Options, Parameterization, Solver};
use recal::core::chain::zebra_zero;

fn thesis_pairs() -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/data/zebra_zero.json"))
            .unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let chain = zebra_zero();
    let pts = |key: &str| -> Vec<Vector3<f64>> {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|q| {
                let q: Vec<f64> = q
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                chain.forward(&q).unwrap().translation
            })
            .collect()
    };
    // deterministic ±0.5 mm perturbation so the solvers have work to do
    let mut original = pts("joints_original");
    for (i, p) in original.iter_mut().enumerate() {
        let s = (i as f64 * 1.7).sin() * 0.5;
        *p += Vector3::new(s, -s * 0.7, s * 0.3);
    }
    (original, pts("joints_current"))
}

fn bench(c: &mut Criterion) {
    let chain = zebra_zero();
    let q = [0.3, -0.5, 0.9, 1.1, -0.4, 2.0];
    c.bench_function("fk_6dof", |b| {
        b.iter(|| chain.forward_unchecked(black_box(&q)))
    });
    c.bench_function("fk_jacobian_6dof", |b| {
        b.iter(|| chain.forward_and_jacobian_unchecked(black_box(&q)))
    });
    // the same arm with a β on joint 2 (what a β costs when a model has one)
    let mut joints = chain.joints.clone();
    joints[1].beta = Some(1e-3);
    let tilted = chain
        .with(joints, chain.base_from_link0, chain.flange_from_tool)
        .unwrap();
    c.bench_function("fk_6dof_beta", |b| {
        b.iter(|| tilted.forward_unchecked(black_box(&q)))
    });
    c.bench_function("fk_jacobian_6dof_beta", |b| {
        b.iter(|| tilted.forward_and_jacobian_unchecked(black_box(&q)))
    });
    let (original, current) = thesis_pairs();
    let mut g = c.benchmark_group("method1_18_points");
    let cases = [
        (
            "closed-form",
            Solver::ClosedForm,
            Parameterization::Quaternion,
        ),
        (
            "gauss-newton-quaternion",
            Solver::GaussNewton,
            Parameterization::Quaternion,
        ),
        (
            "gauss-newton-euler",
            Solver::GaussNewton,
            Parameterization::EulerZyz,
        ),
        (
            "levenberg-marquardt-quaternion",
            Solver::LevenbergMarquardt,
            Parameterization::Quaternion,
        ),
        (
            "levenberg-marquardt-euler",
            Solver::LevenbergMarquardt,
            Parameterization::EulerZyz,
        ),
    ];
    for (name, solver, parameterization) in cases {
        let o = Options {
            solver,
            parameterization,
            ..Options::default()
        };
        g.bench_function(name, |b| {
            b.iter(|| points::estimate(black_box(&original), black_box(&current), &o).unwrap())
        });
    }
    g.finish();
    // the parts of an estimate
    let mut g = c.benchmark_group("method1_parts");
    g.bench_function("check_pairs", |b| {
        b.iter(|| points::check_pairs(black_box(&original), black_box(&current)))
    });
    g.bench_function("closed_form", |b| {
        b.iter(|| points::closed_form(black_box(&original), black_box(&current)))
    });
    let e = points::estimate(&original, &current, &Options::default()).unwrap();
    let m = e.quality.covariance;
    g.bench_function("symmetric_eigen_6x6", |b| {
        b.iter(|| nalgebra::linalg::SymmetricEigen::try_new(black_box(m), f64::EPSILON, 1000))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
