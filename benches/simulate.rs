//! Benchmarks of `recal simulate`: a 1000-trial Monte Carlo of the thesis
//! scenario (internal sensors, gaussian:0.003, N = 18), with the thesis'
//! unweighted least squares and with the weighted ML estimator.
use criterion::{criterion_group, criterion_main, Criterion};
use recal::sim::{simulate, EstimatorKind, Scenario, SimulateArgs};

fn thousand_trials(c: &mut Criterion) {
    let scenario = Scenario::thesis().expect("built-in scenario");
    let mut g = c.benchmark_group("simulate");
    g.sample_size(10);
    for (name, estimator) in [
        ("internal_least_squares_1000", EstimatorKind::LeastSquares),
        ("internal_weighted_1000", EstimatorKind::Weighted),
    ] {
        let args = SimulateArgs {
            noise: "gaussian:0.003".into(),
            points: Some(18),
            trials: 1000,
            estimator,
            ..SimulateArgs::default()
        };
        for threads in [1, 2] {
            g.bench_function(format!("{name}_threads{threads}"), |b| {
                b.iter(|| simulate(&scenario, &args, threads, &|| {}).expect("runs"))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, thousand_trials);
criterion_main!(benches);
