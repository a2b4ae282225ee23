//! Error rates of the robust classification without a noise model, over
//! many seeded random scenes: clean data at n from the minimum up to 50
//! and several noise levels (false alarms), and 10–40% gross outliers of
//! 10σ to 50σ (misses, by size). Deterministic (fixed seeds); the figures
//! are in docs/results.md. `RECAL_SWEEP_TRIALS=K` runs K trials per cell
//! instead of the default and prints the table (`--nocapture`);
//! `RECAL_SWEEP_SCALE=F` multiplies every outlier's size by F (so `5`
//! sweeps 50σ–250σ) and `RECAL_SWEEP_ALPHA=A` sets the family-wise level
//! of the classification (default [`FAMILY_ALPHA`]); with any of the three
//! set the run only measures and prints.

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::tests::look_at;
use super::*;
use crate::core::calib::camera::CameraOptions;
use crate::core::rotation;

/// What a sweep runs: trials per cell, a factor on every outlier's size,
/// the classification's family-wise level.
#[derive(Debug, Clone, Copy)]
struct Settings {
    per_cell: usize,
    scale: f64,
    alpha: f64,
    groups: bool,
}

impl Settings {
    /// `per_cell` trials of outliers `scale` · (10σ–50σ) at
    /// [`FAMILY_ALPHA`], unless `RECAL_SWEEP_TRIALS`, `RECAL_SWEEP_SCALE`
    /// or `RECAL_SWEEP_ALPHA` say otherwise.
    fn from_env(per_cell: usize, scale: f64) -> Self {
        let var = |name: &str| std::env::var(name).ok().and_then(|v| v.parse::<f64>().ok());
        Self {
            per_cell: var("RECAL_SWEEP_TRIALS").map_or(per_cell, |v| v as usize),
            scale: var("RECAL_SWEEP_SCALE").unwrap_or(scale),
            alpha: var("RECAL_SWEEP_ALPHA").unwrap_or(FAMILY_ALPHA),
            groups: var("RECAL_SWEEP_GROUPS") != Some(0.0),
        }
    }
}

/// Whether this run only measures (any sweep variable set).
fn measuring() -> bool {
    [
        "RECAL_SWEEP_TRIALS",
        "RECAL_SWEEP_SCALE",
        "RECAL_SWEEP_ALPHA",
        "RECAL_SWEEP_GROUPS",
    ]
    .iter()
    .any(|v| std::env::var(v).is_ok())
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
    fn oracle<P: RobustProblem>(
        &mut self,
        problem: &P,
        bad: &[(usize, f64)],
        found: &[usize],
        alpha: f64,
    ) {
        let n = problem.len();
        let truth: Vec<usize> = (0..n)
            .filter(|i| !bad.iter().any(|(b, _)| b == i))
            .collect();
        let Ok(m) = problem.fit(&truth) else { return };
        let mut r = vec![0.0; n];
        problem.residuals(&m, &mut r);
        let mut q = QuantileCache::new(problem.residual_dof(), alpha / n as f64);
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

    fn add(&mut self, bad: &[(usize, f64)], found: &[usize], n: usize, scale: f64) {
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
            let k = BUCKETS
                .windows(2)
                .position(|w| size < w[1] * scale)
                .unwrap_or(3);
            self.outliers[k] += 1;
            self.missed[k] += usize::from(!found.contains(&b));
        }
        let mut want: Vec<usize> = bad.iter().map(|x| x.0).collect();
        want.sort_unstable();
        self.exact += usize::from(want == found);
    }
    /// Classifies the `n` points of `problem` and records the outcome
    /// against the true outliers `bad`.
    fn classify<P: RobustProblem>(
        &mut self,
        problem: &P,
        bad: &[(usize, f64)],
        n: usize,
        s: &Settings,
    ) {
        let opts = RobustOptions {
            family_alpha: s.alpha,
            groups: s.groups,
            ..RobustOptions::default()
        };
        match robust_fit(problem, &opts) {
            Ok(r) => {
                let found: Vec<usize> = r.outliers.iter().map(|x| x.index).collect();
                self.add(bad, &found, n, s.scale);
                self.oracle(problem, bad, &found, s.alpha);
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

fn print(name: &str, rows: &[(usize, Tally)], s: &Settings) {
    eprintln!("{name}");
    let b = BUCKETS.map(|x| x * s.scale);
    eprintln!(
        "family-wise level {:e}; outliers {}σ to {}σ",
        s.alpha, b[0], b[4]
    );
    eprintln!("n | trials | clean datasets flagged | false alarms / clean points | missed {}-{}σ | {}-{}σ | {}-{}σ | {}-{}σ | exact | failed | oracle missed | search failures | missed, oracle found | oracle set stable", b[0], b[1], b[1], b[2], b[2], b[3], b[3], b[4]);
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

/// Corrupted indices: `round(frac · n)` distinct points, sizes 10σ–50σ
/// (times `scale`).
fn corrupt(rng: &mut ChaCha8Rng, n: usize, frac: f64, scale: f64) -> Vec<(usize, f64)> {
    let k = (frac * n as f64).round() as usize;
    let mut order: Vec<usize> = (0..n).collect();
    for i in 0..k {
        let j = rng.gen_range(i..n);
        order.swap(i, j);
    }
    order[..k]
        .iter()
        .map(|&i| (i, scale * rng.gen_range(BUCKETS[0]..=BUCKETS[4])))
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

/// A method-1 scene: a random pose, n points in a box of 150–800 mm,
/// noise σ (mm) on every point, `round(frac · n)` outliers of `scale` ·
/// (10σ–50σ); the original points, the current ones, the outliers.
type PairsScene = (Vec<Vector3<f64>>, Vec<Vector3<f64>>, Vec<(usize, f64)>);

fn pairs_trial(rng: &mut ChaCha8Rng, n: usize, sigma: f64, frac: f64, scale: f64) -> PairsScene {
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
    let bad = corrupt(rng, n, frac, scale);
    for &(i, s) in &bad {
        original[i] += unit3(rng) * s * sigma;
    }
    (original, current, bad)
}

/// The session's ordinary fit of method 1 on a subset.
fn pairs_fit<'a>(
    o: &'a [Vector3<f64>],
    cu: &'a [Vector3<f64>],
) -> impl Fn(&[usize]) -> crate::core::error::Result<Pose> + 'a {
    move |idx: &[usize]| {
        let oo: Vec<_> = idx.iter().map(|&i| o[i]).collect();
        let cc: Vec<_> = idx.iter().map(|&i| cu[i]).collect();
        points::estimate(&oo, &cc, &points::Options::default()).map(|e| e.base_from_current)
    }
}

fn method_1_sweep(s: &Settings) -> Vec<(usize, Tally)> {
    sweep(
        &[0.02, 0.1, 0.5, 1.0],
        s.per_cell,
        0x00de_7ec7,
        |rng, n, sigma, frac, tally| {
            let (original, current, bad) = pairs_trial(rng, n, sigma, frac, s.scale);
            let problem = PointPairs {
                original: &original,
                current: &current,
                fit: pairs_fit(&original, &current),
            };
            tally.classify(&problem, &bad, n, s);
        },
    )
}

fn pnp_sweep(s: &Settings) -> Vec<(usize, Tally)> {
    sweep(
        &[0.1, 0.5, 1.0],
        s.per_cell,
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
            let bad = corrupt(rng, n, frac, s.scale);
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
            tally.classify(&problem, &bad, n, s);
        },
    )
}

/// No clean point flagged in any trial; from `full_power` points on
/// (enough redundancy that the cut is a few σ̂) every outlier found. On
/// the default seeds; a longer measurement run (`RECAL_SWEEP_TRIALS`)
/// only prints its table (it meets the rare miss of a 10σ outlier that
/// the noise pulls under the cut).
fn check(rows: &[(usize, Tally)], full_power: usize) {
    if measuring() {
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

/// Runs `sweep` (`per_cell` trials, outliers `scale` · (10σ–50σ) unless
/// the environment says otherwise), prints its table and checks it.
fn run(
    name: &str,
    sweep: fn(&Settings) -> Vec<(usize, Tally)>,
    per_cell: usize,
    scale: f64,
    full_power: usize,
) {
    let s = Settings::from_env(per_cell, scale);
    let rows = sweep(&s);
    print(name, &rows, &s);
    check(&rows, full_power);
}

#[test]
fn method_1_error_rates() {
    run("method 1", method_1_sweep, 3, 1.0, 25);
}

#[test]
fn pnp_error_rates() {
    run("PnP", pnp_sweep, 2, 1.0, 35);
}

/// Outliers of 50σ–250σ (a slipped probe, a detection on a reflection,
/// at a noise of a tenth of a millimetre or pixel): no clean point
/// flagged, and every outlier found from 8 pairs and from 10 image points
/// on; below that the scale from 2–4 redundant observations cannot prove
/// even these (module doc of `robust`).
#[test]
fn gross_outliers_are_found_from_few_points() {
    run("method 1", method_1_sweep, 3, 5.0, 8);
    run("PnP", pnp_sweep, 2, 5.0, 10);
}

/// Outliers that mask each other: 4 of 10 pairs at 10σ–50σ. The group
/// step finds sets the one-point loop cannot (seeded scenes, the same for
/// both), and flags no clean pair doing it.
#[test]
fn groups_find_outliers_that_mask_each_other() {
    let (mut exact, mut missed, mut false_alarms) = ([0usize; 2], [0usize; 2], [0usize; 2]);
    for seed in 0..200u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9a0c_0e5d);
        let (original, current, bad) = pairs_trial(&mut rng, 10, 0.1, 0.4, 1.0);
        let problem = PointPairs {
            original: &original,
            current: &current,
            fit: pairs_fit(&original, &current),
        };
        let mut want: Vec<usize> = bad.iter().map(|b| b.0).collect();
        want.sort_unstable();
        for (k, groups) in [false, true].into_iter().enumerate() {
            let opts = RobustOptions {
                groups,
                ..RobustOptions::default()
            };
            let r = robust_fit(&problem, &opts).unwrap();
            let found: Vec<usize> = r.outliers.iter().map(|o| o.index).collect();
            exact[k] += usize::from(found == want);
            missed[k] += want.iter().filter(|i| !found.contains(i)).count();
            false_alarms[k] += found.iter().filter(|i| !want.contains(i)).count();
            for o in &r.outliers {
                // every outlier is out by its own test or by its group's
                assert!(
                    o.residual > r.threshold || o.group.is_some(),
                    "{o:?} {}",
                    r.threshold
                );
            }
            if groups {
                for g in &r.groups {
                    assert!(g.members.len() >= 2 && g.statistic > g.cut, "{g:?}");
                }
            }
        }
    }
    eprintln!("exact {exact:?}, missed {missed:?}, false alarms {false_alarms:?}");
    assert_eq!(false_alarms, [0, 0]);
    assert!(missed[1] < missed[0], "missed {missed:?}");
    assert!(exact[1] > exact[0], "exact {exact:?}");
}

/// When the fit without a failing group fails (here: any subset without
/// the group's members), the classification the group was found in is
/// kept, as without the group step.
#[test]
fn a_group_whose_refit_fails_is_put_back() {
    let mut checked = 0;
    for seed in 0..200u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9a0c_0e5d);
        let (original, current, _) = pairs_trial(&mut rng, 10, 0.1, 0.4, 1.0);
        let fit = pairs_fit(&original, &current);
        let problem = PointPairs {
            original: &original,
            current: &current,
            fit: &fit,
        };
        let with = robust_fit(&problem, &RobustOptions::default()).unwrap();
        let Some(group) = with.groups.first() else {
            continue;
        };
        let members = group.members.clone();
        let failing = |idx: &[usize]| {
            if members.iter().all(|g| !idx.contains(g)) {
                Err(crate::core::error::Error::degenerate(
                    "test: no member of the group",
                ))
            } else {
                fit(idx)
            }
        };
        let problem = PointPairs {
            original: &original,
            current: &current,
            fit: failing,
        };
        let no_groups = RobustOptions {
            groups: false,
            ..RobustOptions::default()
        };
        let Ok(without) = robust_fit(&problem, &no_groups) else {
            continue;
        };
        let back = robust_fit(&problem, &RobustOptions::default()).unwrap();
        assert_eq!(back.inliers, without.inliers, "seed {seed}");
        assert!(back.groups.is_empty(), "seed {seed}: {:?}", back.groups);
        let (dp, dr) = back.model.distance(&without.model);
        assert!(dp < 1e-9 && dr < 1e-12, "seed {seed}: {dp} {dr}");
        checked += 1;
    }
    eprintln!("{checked} scenes put back");
    assert!(
        checked >= 5,
        "only {checked} scenes had a group to put back"
    );
}
