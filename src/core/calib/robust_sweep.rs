//! Error rates of the robust classification without a noise model, over
//! many seeded random scenes: clean data at n from the minimum up to 50
//! and several noise levels (false alarms), and 10–40% gross outliers of
//! 10σ to 50σ (misses, by size). Deterministic (fixed seeds); the figures
//! are in docs/results.md. `RECAL_SWEEP_TRIALS=K` runs K trials per cell
//! instead of the default and prints the table (`--nocapture`).

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::tests::look_at;
use super::*;
use crate::core::calib::camera::CameraOptions;
use crate::core::rotation;

fn trials(default: usize) -> usize {
    std::env::var("RECAL_SWEEP_TRIALS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

fn unit3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    normal3(rng).normalize()
}

/// Outlier sizes in units of σ: `[10, 15), [15, 20), [20, 30), [30, 50]`.
const BUCKETS: [f64; 5] = [10.0, 15.0, 20.0, 30.0, 50.0];

#[derive(Default, Debug, Clone)]
struct Tally {
    trials: usize,
    clean_points: usize,
    false_alarms: usize,
    /// Trials of clean data (no outlier) with any flag.
    clean_trials: usize,
    clean_trials_flagged: usize,
    outliers: [usize; 4],
    missed: [usize; 4],
    exact: usize,
    failed: usize,
    /// Outliers the studentised test misses even from the fit on the true
    /// inliers (the test's power, not the search's).
    oracle_missed: usize,
    /// Trials whose set differs from the true one although the test on the
    /// true inliers' fit would have found exactly it.
    search_failures: usize,
    /// Outliers the search kept that the oracle finds.
    search_missed: usize,
    /// Trials with such a miss whose oracle set (the points the oracle
    /// keeps) is itself stable under the per-point test: every point of it
    /// passes against the fit on it, every other point fails. Only these
    /// could a better search over stable sets recover; in the others the
    /// oracle's finds hold only while its own misses stay out of the fit.
    oracle_set_stable: usize,
}

impl Tally {
    /// Records the oracle: the classification from the fit on the true
    /// inliers.
    fn oracle<P: RobustProblem>(&mut self, problem: &P, bad: &[(usize, f64)], found: &[usize]) {
        let n = problem.len();
        let truth: Vec<usize> = (0..n)
            .filter(|i| !bad.iter().any(|(b, _)| b == i))
            .collect();
        let Ok(m) = problem.fit(&truth) else { return };
        let mut r = vec![0.0; n];
        problem.residuals(&m, &mut r);
        let mut q = QuantileCache::new(problem.residual_dof(), FAMILY_ALPHA / n as f64);
        let Some(c) = judge(problem, &m, &truth, &r, None, &mut q, 1e-6) else {
            return;
        };
        let kept = |i: usize| c.ratio[i] <= 1.0;
        let missed = bad.iter().filter(|(b, _)| kept(*b)).count();
        self.oracle_missed += missed;
        let search_missed = bad
            .iter()
            .filter(|(b, _)| !kept(*b) && !found.contains(b))
            .count();
        self.search_missed += search_missed;
        if search_missed > 0 {
            let set: Vec<usize> = (0..n).filter(|&i| kept(i)).collect();
            let stable = problem.fit(&set).ok().and_then(|m| {
                problem.residuals(&m, &mut r);
                judge(problem, &m, &set, &r, None, &mut q, 1e-6)
            });
            let stable = stable.is_some_and(|j| {
                (0..n).all(|i| (j.ratio[i] <= 1.0) == set.binary_search(&i).is_ok())
            });
            self.oracle_set_stable += usize::from(stable);
        }
        let mut want: Vec<usize> = bad.iter().map(|x| x.0).collect();
        want.sort_unstable();
        let oracle_out: Vec<usize> = (0..n).filter(|&i| !kept(i)).collect();
        if oracle_out == want && found != want {
            self.search_failures += 1;
        }
    }

    fn add(&mut self, bad: &[(usize, f64)], found: &[usize], n: usize) {
        self.trials += 1;
        self.clean_points += n - bad.len();
        let fa = found
            .iter()
            .filter(|i| !bad.iter().any(|(b, _)| b == *i))
            .count();

        self.false_alarms += fa;
        if bad.is_empty() {
            self.clean_trials += 1;
            self.clean_trials_flagged += usize::from(fa > 0);
        }
        for &(b, size) in bad {
            let k = BUCKETS.windows(2).position(|w| size < w[1]).unwrap_or(3);
            self.outliers[k] += 1;
            self.missed[k] += usize::from(!found.contains(&b));
        }
        let mut want: Vec<usize> = bad.iter().map(|x| x.0).collect();
        want.sort_unstable();
        self.exact += usize::from(want == found);
    }
    /// Classifies the `n` points of `problem` and records the outcome
    /// against the true outliers `bad`.
    fn classify<P: RobustProblem>(&mut self, problem: &P, bad: &[(usize, f64)], n: usize) {
        match robust_fit(problem, &RobustOptions::default()) {
            Ok(r) => {
                let found: Vec<usize> = r.outliers.iter().map(|x| x.index).collect();
                self.add(bad, &found, n);
                self.oracle(problem, bad, &found);
            }
            Err(_) => self.failed += 1,
        }
    }

    fn merge(&mut self, o: &Tally) {
        self.trials += o.trials;
        self.clean_points += o.clean_points;
        self.false_alarms += o.false_alarms;
        self.clean_trials += o.clean_trials;
        self.clean_trials_flagged += o.clean_trials_flagged;
        for k in 0..4 {
            self.outliers[k] += o.outliers[k];
            self.missed[k] += o.missed[k];
        }
        self.exact += o.exact;
        self.failed += o.failed;
        self.oracle_missed += o.oracle_missed;
        self.search_failures += o.search_failures;
        self.search_missed += o.search_missed;
        self.oracle_set_stable += o.oracle_set_stable;
    }
}

fn print(name: &str, rows: &[(usize, Tally)]) {
    eprintln!("{name}");
    eprintln!("n | trials | clean datasets flagged | false alarms / clean points | missed 10-15σ | 15-20σ | 20-30σ | 30-50σ | exact | failed | oracle missed | search failures | missed, oracle found | oracle set stable");
    let mut all = Tally::default();
    for (n, t) in rows {
        all.merge(t);
        eprintln!(
            "{n} | {} | {}/{} | {}/{} | {}/{} | {}/{} | {}/{} | {}/{} | {}/{} | {} | {} | {} | {} | {}",
            t.trials,
            t.clean_trials_flagged,
            t.clean_trials,
            t.false_alarms,
            t.clean_points,
            t.missed[0],
            t.outliers[0],
            t.missed[1],
            t.outliers[1],
            t.missed[2],
            t.outliers[2],
            t.missed[3],
            t.outliers[3],
            t.exact,
            t.trials,
            t.failed,
            t.oracle_missed,
            t.search_failures,
            t.search_missed,
            t.oracle_set_stable
        );
    }
    eprintln!("all: {all:?}");
}

/// Corrupted indices: `round(frac · n)` distinct points, sizes 10σ–50σ.
fn corrupt(rng: &mut ChaCha8Rng, n: usize, frac: f64) -> Vec<(usize, f64)> {
    let k = (frac * n as f64).round() as usize;
    let mut order: Vec<usize> = (0..n).collect();
    for i in 0..k {
        let j = rng.gen_range(i..n);
        order.swap(i, j);
    }
    order[..k]
        .iter()
        .map(|&i| (i, rng.gen_range(BUCKETS[0]..=BUCKETS[4])))
        .collect()
}

const SIZES: [usize; 10] = [6, 7, 8, 10, 12, 15, 20, 25, 35, 50];
const FRACTIONS: [f64; 5] = [0.0, 0.1, 0.2, 0.3, 0.4];

/// Runs `trial` `per_cell` times for each size, noise level σ and
/// outlier fraction, each time on a generator of its own seed (`salt`
/// tells the sweeps apart); one tally per size.
fn sweep(
    sigmas: &[f64],
    per_cell: usize,
    salt: u64,
    mut trial: impl FnMut(&mut ChaCha8Rng, usize, f64, f64, &mut Tally),
) -> Vec<(usize, Tally)> {
    let mut rows = Vec::new();
    for (a, &n) in SIZES.iter().enumerate() {
        let mut tally = Tally::default();
        for (b, &sigma) in sigmas.iter().enumerate() {
            for (c, frac) in FRACTIONS.into_iter().enumerate() {
                for t in 0..per_cell {
                    let seed = (((a * 10 + b) * 10 + c) * 100_000 + t) as u64;
                    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ salt);
                    trial(&mut rng, n, sigma, frac, &mut tally);
                }
            }
        }
        rows.push((n, tally));
    }
    rows
}

fn method_1_sweep(per_cell: usize) -> Vec<(usize, Tally)> {
    sweep(
        &[0.02, 0.1, 0.5, 1.0],
        per_cell,
        0x00de_7ec7,
        |rng, n, sigma, frac, tally| {
            let t = Pose::new(
                rotation::exp_so3(&(normal3(rng) * 0.8)),
                normal3(rng) * 200.0,
            );
            let size = rng.gen_range(150.0..800.0);
            let current: Vec<Vector3<f64>> = (0..n)
                .map(|_| {
                    Vector3::new(
                        rng.gen_range(0.0..size),
                        rng.gen_range(-0.5 * size..0.5 * size),
                        rng.gen_range(0.0..0.6 * size),
                    )
                })
                .collect();
            let mut original: Vec<Vector3<f64>> = current
                .iter()
                .map(|c| t.transform_point(c) + normal3(rng) * sigma)
                .collect();
            let bad = corrupt(rng, n, frac);
            for &(i, s) in &bad {
                original[i] += unit3(rng) * s * sigma;
            }
            let o = &original;
            let cu = &current;
            let fit = move |idx: &[usize]| {
                let oo: Vec<_> = idx.iter().map(|&i| o[i]).collect();
                let cc: Vec<_> = idx.iter().map(|&i| cu[i]).collect();
                points::estimate(&oo, &cc, &points::Options::default()).map(|e| e.base_from_current)
            };
            let problem = PointPairs {
                original: o,
                current: cu,
                fit,
            };
            tally.classify(&problem, &bad, n);
        },
    )
}

fn pnp_sweep(per_cell: usize) -> Vec<(usize, Tally)> {
    sweep(
        &[0.1, 0.5, 1.0],
        per_cell,
        0x0c0a_3e7a,
        |rng, n, sigma, frac, tally| {
            let t = Pose::new(
                rotation::exp_so3(&(normal3(rng) * 0.05)),
                normal3(rng) * 10.0,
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
            let centre = Vector3::new(300.0, 0.0, 150.0);
            let dist = rng.gen_range(900.0..2500.0);
            let az: f64 = rng.gen_range(-3.0..3.0);
            let target = t.transform_point(&centre);
            let cam = look_at(
                target,
                target + Vector3::new(az.cos(), az.sin(), 0.7).normalize() * dist,
            );
            let mut image: Vec<Vector2<f64>> = current
                .iter()
                .map(|c| {
                    cam.project(&t.transform_point(c)).unwrap()
                        + Vector2::new(StandardNormal.sample(rng), StandardNormal.sample(rng))
                            * sigma
                })
                .collect();
            let bad = corrupt(rng, n, frac);
            for &(i, s) in &bad {
                let ang: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                image[i] += Vector2::new(ang.cos(), ang.sin()) * s * sigma;
            }
            let (cam_r, cu, im) = (&cam, &current, &image);
            let fit = move |idx: &[usize]| {
                let cc: Vec<_> = idx.iter().map(|&i| cu[i]).collect();
                let mm: Vec<_> = idx.iter().map(|&i| im[i]).collect();
                camera::estimate_pnp(cam_r, &cc, &mm, &CameraOptions::default())
                    .map(|e| e.estimate.base_from_current)
            };
            let problem = ImagePoints::new(cam_r, cu, im, fit);
            tally.classify(&problem, &bad, n);
        },
    )
}

/// No clean point flagged in any trial; from `full_power` points on
/// (enough redundancy that the cut is a few σ̂) every outlier found. On
/// the default seeds; a longer measurement run (`RECAL_SWEEP_TRIALS`)
/// only prints its table (it meets the rare miss of a 10σ outlier that
/// the noise pulls under the cut).
fn check(rows: &[(usize, Tally)], full_power: usize) {
    if std::env::var("RECAL_SWEEP_TRIALS").is_ok() {
        return;
    }
    for (n, t) in rows {
        assert_eq!(t.false_alarms, 0, "n = {n}: {t:?}");
        assert_eq!(t.failed, 0, "n = {n}: {t:?}");
        if *n >= full_power {
            assert_eq!(t.missed, [0; 4], "n = {n}: {t:?}");
            assert_eq!(t.exact, t.trials, "n = {n}: {t:?}");
        }
    }
}

#[test]
fn method_1_error_rates() {
    let rows = method_1_sweep(trials(3));
    print("method 1", &rows);
    check(&rows, 25);
}

#[test]
fn pnp_error_rates() {
    let rows = pnp_sweep(trials(2));
    print("PnP", &rows);
    check(&rows, 35);
}
