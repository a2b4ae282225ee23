//! Benchmarks: replanning a 1000-sample 6-DOF trajectory for the thesis'
//! base displacement (SPEC §7). Target: under 2 ms per call.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use recal::core::chain::zebra_zero;
use recal::core::motion::replan::{replan_joints, replan_poses, ReplanOptions};
use recal::core::Pose;

fn smooth_path(q0: &[f64; 6], samples: usize) -> Vec<Vec<f64>> {
    (0..samples)
        .map(|k| {
            let s = k as f64 / (samples - 1) as f64;
            q0.iter()
                .enumerate()
                .map(|(i, v)| v + 0.3 * (2.0 * std::f64::consts::PI * s + i as f64).sin())
                .collect()
        })
        .collect()
}

fn replan(c: &mut Criterion) {
    let chain = zebra_zero();
    let t = Pose::from_euler_zyz([50.0, 100.0, 150.0], [-0.7835, 0.1233, 0.7873]).unwrap();
    let q0 = [0.2, 0.5, -0.9, 0.4, 0.8, -0.3];
    let planned = smooth_path(&q0, 1000);
    let opts = ReplanOptions::default();
    c.bench_function("replan_joints zebra 1000 samples", |b| {
        b.iter(|| replan_joints(&chain, black_box(&t), black_box(&planned), 0.01, &opts).unwrap())
    });
    let poses: Vec<Pose> = planned.iter().map(|q| chain.forward(q).unwrap()).collect();
    c.bench_function("replan_poses zebra 1000 samples", |b| {
        b.iter(|| replan_poses(&chain, black_box(&t), black_box(&poses), 0.01, &q0, &opts).unwrap())
    });
}

criterion_group!(benches, replan);
criterion_main!(benches);
