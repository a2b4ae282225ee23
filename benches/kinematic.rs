//! Robot calibration (method `kinematic`): a KUKA-like 6R arm, 100 tool
//! positions with 0.02 mm instrument noise (tests/data/kinematic/
//! kinematic_noisy.json), 34 parameters refined (joints with β on joint
//! 2, base, tool point), 27 of them identifiable.
//!
//! `cargo bench --bench kinematic`

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Matrix3xX, Vector3};
use recal::core::calib::kinematic::{self, Options, Sample};
use recal::core::chain::{Chain, Convention, Joint, JointKind};
use recal::core::pose::Pose;
use serde_json::Value;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn robot(v: &Value) -> Chain {
    let conv = if v["convention"] == "standard" {
        Convention::Standard
    } else {
        Convention::Modified
    };
    let joints = v["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| Joint {
            kind: JointKind::Revolute,
            a: j["a"].as_f64().unwrap(),
            alpha: j["alpha"].as_f64().unwrap(),
            d: j["d"].as_f64().unwrap(),
            theta: 0.0,
            offset: j["offset"].as_f64().unwrap(),
            beta: j.get("beta").and_then(|b| b.as_f64()),
            limits: None,
        })
        .collect();
    let pose = |m: &Value| {
        let r: Vec<Vec<f64>> = m.as_array().unwrap().iter().map(floats).collect();
        Pose::new(
            Matrix3::from_fn(|i, k| r[i][k]),
            Vector3::new(r[0][3], r[1][3], r[2][3]),
        )
    };
    Chain::new(conv, joints, pose(&v["base"]), pose(&v["tool"])).unwrap()
}

fn samples(v: &Value) -> Vec<Sample> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let p = floats(&s["position"]);
            Sample {
                joints: floats(&s["joints"]),
                position: Vector3::new(p[0], p[1], p[2]),
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/kinematic/kinematic_noisy.json"
    ))
    .unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    let nominal = robot(&v["nominal"]);
    let samples = samples(&v["samples"]);
    assert_eq!(samples.len(), 100);
    let refine = kinematic::parse_refine(&nominal, &kinematic::DEFAULT_REFINE).unwrap();
    let e = kinematic::estimate(&nominal, &samples, &[], &refine, &Options::default()).unwrap();
    eprintln!(
        "{} parameters refined, {} identified, {} unidentifiable",
        refine.len(),
        e.parameters.len(),
        e.unidentifiable.len()
    );
    let mut g = c.benchmark_group("kinematic");
    g.bench_function("identify_6dof_100_samples", |b| {
        b.iter(|| {
            kinematic::estimate(
                black_box(&nominal),
                black_box(&samples),
                &[],
                &refine,
                &Options::default(),
            )
            .unwrap()
        })
    });
    g.bench_function("structure_6dof", |b| {
        b.iter(|| kinematic::structure(black_box(&nominal), &refine).unwrap())
    });
    let mut jac = Matrix3xX::zeros(nominal.identification_parameters().len());
    let q = samples[0].joints.clone();
    g.bench_function("identification_jacobian_6dof", |b| {
        b.iter(|| nominal.tool_position_and_identification_jacobian(black_box(&q), &mut jac))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
