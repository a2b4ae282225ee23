//! Robust estimation: which measurements are gross outliers.
//!
//! The estimators of methods 1 and 2 are least squares, so one bad pair (a
//! probe that slipped off its grid point, a detection on a reflection) pulls
//! T_bb1 by as much as it is wrong. [`robust_fit`] separates the pairs into
//! inliers and outliers and returns the session's *ordinary* fit on the
//! inliers alone, so the answer is exactly that fit on the clean subset:
//!
//! 1. **Consensus over minimal sets.** Deterministically seeded random
//!    minimal sets (3 pairs for method 1, 4 image points for PnP: P3P on
//!    three, the fourth choosing among its roots). Each hypothesis is
//!    scored by the MSAC cost `Σ min(r_i², t²)` when the threshold `t` is
//!    known, else by the median of `r_i²` (least median of squares, which
//!    needs no scale and breaks down only at 50% outliers). The number of
//!    sets adapts to the best inlier ratio `w` found so far:
//!    `N = log(1 − p) / log(1 − w^s)` with `p = 1 − 10⁻⁶`, between
//!    [`MIN_SAMPLES`] and `max_samples`. When `N` reaches the number of
//!    sets `C(n, s)` (after [`MIN_SAMPLES`] draws, or from the start when
//!    there are no more sets than that), every set is tried instead, and
//!    the hypothesis is the exact consensus optimum. Without a threshold
//!    each new best hypothesis is locally optimised (LO-RANSAC) by up to
//!    three C-steps of least trimmed squares: the ordinary fit on the
//!    `⌈(n + s) / 2⌉` points it fits best, kept while the median falls. A
//!    minimal set of clean points close together fits the rest badly (the
//!    camera seen from 1.2 m), and from such a start the median can rank
//!    a contaminated set first; exhaustive search found the well-spread
//!    clean sets by trying them all. (Trying every set whenever
//!    `C(n, s) ≤ max_samples`, as until 23 Dec, cost 44 ms for 18 image
//!    points, 3 060 sets, where about 100 random ones do at 40% outliers;
//!    random sets without the C-steps missed 15 of 1 400 outliers of
//!    10–20 px at 40% where the exhaustive search missed 1; docs/results.md.)
//! 2. **Initial set.** With no threshold given, an LTS step refits on the
//!    half of the points the best hypothesis fits best, and a first scale
//!    is the median residual norm against that fit divided by the median
//!    norm of unit Gaussian noise in `dof` dimensions (`√χ²_dof(½)`), with
//!    the small-sample factor `1 + 5 / (n − s)` of Rousseeuw & Leroy; the
//!    initial inliers are within [`SCALE_SIGMAS`] `= 5` of it. (Only a
//!    start: a MAD-like scale from a few points is itself noisy, and used
//!    as the final cut it flagged clean points 1.5–3.7σ out at small n.)
//! 3. **Refit and reclassify**, one point per round, until the set is
//!    stable: the ordinary fit on the inliers S (m points), then every
//!    point is judged by its *prediction error against a fit made without
//!    it*, normalised by that error's covariance from the linearisation
//!    (`J` the 6-column Jacobian of the residuals, `H = J_i (JᵀJ)⁻¹ J_iᵀ`
//!    over S): a point of S by its deleted residual, `rᵀ (I − H)⁻¹ r` (the
//!    exact leave-one-out error of a linear fit), a point outside by
//!    `rᵀ (I + H)⁻¹ r`. The worst point of S that fails leaves, else the
//!    best point outside that passes joins; a point is an outlier only if
//!    it is inconsistent with the fit on the others.
//!    - **No threshold given** (no noise model): the scale is the unbiased
//!      σ̂² = Σ_S r² / ν with the residual degrees of freedom ν = dof·m − 6
//!      (3m − 6 for pairs, 2m − 6 for PnP), and without the tested point
//!      when it is in S (ν − dof); the statistic, over `dof · σ̂²`, is
//!      F(dof, ν)-distributed for Gaussian noise of one σ, and the cut is
//!      its upper `α/n` quantile with [`FAMILY_ALPHA`] `α = 10⁻⁵`
//!      (Bonferroni over the n points): clean data are left whole with
//!      probability ≥ 1 − 10⁻⁵ for a linear model with every clean point
//!      in the fit — the quantile grows as ν shrinks, which is what a
//!      scale from few points deserves. The search's start (step 2) can
//!      leave two clean points out together, each then judged without the
//!      other: measured at α = 10⁻² and 10⁻³ (docs/results.md) the rate
//!      of flagged clean datasets was 1.5–3 times α, mostly at n ≤ 8.
//!      The reported `threshold` is `critical · σ̂`, the cut on the
//!      residual norm of a point of zero leverage outside the fit; every
//!      outlier found by its own test has its residual above it
//!      (`(I + H)⁻¹ ≤ I`).
//!    - **Threshold t given** (the caller's, or [`THRESHOLD_SIGMAS`] `= 5`
//!      σ of a noise model): the same normalised errors against `t²`, so
//!      `t` itself for a point of zero leverage; an outlier's residual is
//!      above `t`, an inlier's at most `t`. With a noise model of pairs
//!      whose covariances differ (joint readings: `J_p Σ_θ J_pᵀ`, up to
//!      3.5 times larger along one axis of one point than along another's
//!      on the thesis grid) the residuals are whitened first
//!      ([`WeightedPairs`]) and `t = 5` σ of each point's own covariance
//!      (one cut in mm at 5σ of the noisiest point missed 93 of 800
//!      outliers of 10–20 mm with the thesis noise where this misses 1;
//!      docs/results.md). Image points whose E_b1 points carry noise are
//!      whitened likewise by their covariance in the image,
//!      `σ² I + H R Σ_c Rᵀ Hᵀ` ([`WeightedImagePoints`]).
//! 4. **Groups that fail together** (no threshold given; [`groups`]).
//!    Outliers inside the stable set can pass one by one while together
//!    they inflate σ̂ and pull the fit (masking). The set's most
//!    significant group (greedy, by the joint deleted residual
//!    `r_Gᵀ (I − H_GG)⁻¹ r_G`) is tested by F(d k, ν − d k) at α over
//!    every group of its size k; a member stays in the group only if,
//!    given the others out, its own deleted residual is below the
//!    [`groups::MEMBER_P`] `= 10⁻⁵` quantile of a clean point. A failing
//!    group leaves for good and step 3 runs again, at most
//!    [`MAX_GROUPS`] times. Its members are outliers whose own residual
//!    may be under `threshold`; [`Outlier::group`] says so.
//!
//! **What "gross" means.** Without a noise model an outlier is found by
//! its own test when its displacement clears `critical · σ̂` (times
//! `√(1 + leverage)`) plus the noise. `critical` in units of σ̂ with 40%
//! outliers, method 1: 25.5 at n = 6 (ν = 6), 11.4 at n = 10, 7.7 at
//! n = 18, 6.4 at n = 50 (clean data: 10.9, 7.8, 6.7, 6.2); PnP: 1095 at
//! n = 6 (ν = 2), 24.4 at n = 10, 9.0 at n = 18, 6.5 at n = 50. σ̂ from ν
//! degrees of freedom is itself uncertain, so at small n the found size
//! varies. The sweep in `robust_sweep.rs` measures the error rates
//! (docs/results.md): outliers of 50σ–250σ are all found from 8 pairs
//! (10 image points) on; of 10σ–50σ, all but a few of 10–15σ from 20
//! pairs (25 image points) on, with the group step finding most of what
//! masking hid below that. A known noise model (`noise`, or `outlier_threshold`) removes the
//! scale's uncertainty and finds anything past 5σ at any n.
//!
//! **Joint readings without a noise model** ([`shape`]): one σ̂ for every
//! pair is the wrong model for noise that reaches each point through the
//! arm; method 1 from joint readings classifies both with one σ̂ and in
//! the readings' own noise shape `J_p J_pᵀ`, and a point is an outlier
//! only where both say so (or where the data clearly favour one of them).
//!
//! The core knows nothing of what a hypothesis is: the caller gives the
//! minimal solver, the residuals and the ordinary fit as closures.

use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector2, Vector3};

use crate::core::calib::camera::{self, Camera};
use crate::core::calib::points;
use crate::core::calib::weighted::{self, WeightedPair};
use crate::core::error::{Error, Result};
use crate::core::pose::Pose;

/// Threshold in standard deviations of the per-axis noise, for a known
/// noise model (the largest per-axis σ of any point).
pub const THRESHOLD_SIGMAS: f64 = 5.0;

/// Cut of the *initial* inlier set in units of the robust (median) scale,
/// when no threshold is given; the final classification is the studentised
/// one at [`FAMILY_ALPHA`].
pub const SCALE_SIGMAS: f64 = 5.0;

/// Family-wise false-alarm level of the classification (no known noise
/// model): each of the n points is tested at `FAMILY_ALPHA / n`
/// (Bonferroni), and a group of k of the m points of the fit at
/// `FAMILY_ALPHA / (C(m, k) · K)`, so clean data with Gaussian noise of
/// one σ come out with no outlier at all with probability at least
/// `1 − 2 · FAMILY_ALPHA` for a linear model (the measured rate: module
/// doc, step 3).
pub const FAMILY_ALPHA: f64 = 1e-5;

/// Fewest minimal sets drawn (unless all sets are fewer).
pub const MIN_SAMPLES: usize = 30;

/// Default most minimal sets drawn.
pub const MAX_SAMPLES: usize = 5000;

/// Most groups taken out together ([`groups`]).
pub const MAX_GROUPS: usize = 3;

/// Largest group tested together ([`groups`]).
pub const MAX_GROUP_SIZE: usize = 12;

/// Most refit/reclassify rounds (plus two per point).
pub const MAX_ROUNDS: usize = 30;

/// Most C-steps of the local optimisation of a new best hypothesis.
const LO_STEPS: usize = 3;

/// Probability that an all-inlier minimal set is drawn at least once.
const CONFIDENCE: f64 = 1.0 - 1e-6;

/// `√χ²_k(½)`: median of the norm of a k-dimensional unit Gaussian.
pub fn median_norm_of_unit_gaussian(dof: usize) -> f64 {
    match dof {
        1 => 0.674_489_750_196_081_7,
        2 => (2.0 * std::f64::consts::LN_2).sqrt(),
        // χ²₃ median 2.365_973_884_375_338
        3 => 2.365_973_884_375_338_f64.sqrt(),
        // Wilson–Hilferty approximation otherwise
        k => {
            let k = k as f64;
            (k * (1.0 - 2.0 / (9.0 * k)).powi(3)).sqrt()
        }
    }
}

/// Options of [`robust_fit`].
#[derive(Debug, Clone, Copy)]
pub struct RobustOptions {
    /// Residual norm above which a point is an outlier (mm, or px); from
    /// the robust scale when `None`.
    pub threshold: Option<f64>,
    /// Smallest threshold the robust scale may give (mm, or px), so that
    /// noise-free data do not turn rounding into outliers.
    pub min_threshold: f64,
    /// Seed of the deterministic sampler.
    pub seed: u64,
    /// Most minimal sets drawn.
    pub max_samples: usize,
    /// Family-wise false-alarm level of the classification without a
    /// threshold (see [`FAMILY_ALPHA`], the default); each of the n points
    /// is tested at `family_alpha / n`. Ignored when `threshold` is given.
    pub family_alpha: f64,
    /// Whether groups of points that fail together are looked for once the
    /// one-point loop is stable (without a threshold; [`groups`]).
    pub groups: bool,
}

impl Default for RobustOptions {
    fn default() -> Self {
        Self {
            threshold: None,
            min_threshold: 1e-6,
            seed: 0x5eed_1234_abcd_0001,
            max_samples: MAX_SAMPLES,
            family_alpha: FAMILY_ALPHA,
            groups: true,
        }
    }
}

/// The problem a robust fit works on.
pub trait RobustProblem {
    /// A hypothesis (a pose).
    type Model: Clone;
    /// Number of points.
    fn len(&self) -> usize;
    /// Whether there are no points.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Points in a minimal set.
    fn sample_size(&self) -> usize;
    /// Dimension of one residual (3 for points, 2 for image points).
    fn residual_dof(&self) -> usize;
    /// Fewest points the ordinary fit accepts.
    fn min_fit_points(&self) -> usize;
    /// The hypothesis of a minimal set, `None` when it is degenerate.
    fn minimal(&self, set: &[usize]) -> Option<Self::Model>;
    /// Residual norm of every point against `m` (into `out`, length
    /// [`RobustProblem::len`]); infinite where undefined (behind the camera).
    fn residuals(&self, m: &Self::Model, out: &mut [f64]);
    /// The session's ordinary fit on the points `subset` (ascending).
    fn fit(&self, subset: &[usize]) -> Result<Self::Model>;
    /// Residual vector of point `i` against `m` (its norm is the residual
    /// of [`RobustProblem::residuals`]; the rows past
    /// [`RobustProblem::residual_dof`] zero) and its Jacobian with respect
    /// to a local perturbation of `m` (6 parameters, any parameterisation:
    /// only the leverages `J (JᵀJ)⁻¹ Jᵀ` are used); `None` where undefined.
    fn linearize(&self, m: &Self::Model, i: usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)>;
}

/// Why a point is an outlier.
#[derive(Debug, Clone, PartialEq)]
pub struct Outlier {
    /// Index into the problem's points.
    pub index: usize,
    /// Residual norm against the final fit (mm, or px).
    pub residual: f64,
    /// Without a given threshold: its studentised prediction error against
    /// the final fit (`√(rᵀ (I + H)⁻¹ r) / σ̂`, in units of σ̂).
    pub studentized: Option<f64>,
    /// The group it left the fit with (an index into
    /// [`RobustFit::groups`]), when that is why it is out; such a point
    /// may pass the per-point test against the final fit.
    pub group: Option<usize>,
}

/// The outcome of [`robust_fit`].
#[derive(Debug, Clone)]
pub struct RobustFit<M> {
    /// The ordinary fit on `inliers`.
    pub model: M,
    /// Indices of the inliers, ascending.
    pub inliers: Vec<usize>,
    /// The outliers with their residual against `model`, ascending index.
    pub outliers: Vec<Outlier>,
    /// The threshold used (mm, or px).
    pub threshold: f64,
    /// Whether the threshold came from the caller (else the robust scale).
    pub threshold_given: bool,
    /// Without a given threshold: σ̂, the per-axis residual scale of the
    /// final fit (`√(Σ_inliers r² / (dof·m − 6))`, mm or px).
    pub scale: Option<f64>,
    /// Without a given threshold: the cut on a point's studentised
    /// prediction error, in units of σ̂ (`√(dof · F_{dof, ν}(1 − α/n))`);
    /// `threshold = critical · scale`.
    pub critical: Option<f64>,
    /// Minimal sets drawn.
    pub samples_drawn: usize,
    /// Refit rounds.
    pub rounds: usize,
    /// Groups taken out together, in the order found ([`groups`]); their
    /// members are among `outliers`.
    pub groups: Vec<groups::GroupTest>,
}

/// SplitMix64, a small deterministic generator for the sampler.
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (n > 0), by rejection.
    fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let v = self.next();
            if v < zone {
                return (v % n) as usize;
            }
        }
    }
}

/// Number of k-subsets of n, saturating.
fn binomial(n: usize, k: usize) -> usize {
    let mut c: u128 = 1;
    for i in 0..k {
        c = c * (n - i) as u128 / (i + 1) as u128;
        if c > usize::MAX as u128 {
            return usize::MAX;
        }
    }
    c as usize
}

/// Next k-subset of 0..n in lexicographic order; false after the last.
fn next_combination(c: &mut [usize], n: usize) -> bool {
    let k = c.len();
    let mut i = k;
    while i > 0 {
        i -= 1;
        if c[i] < n - k + i {
            c[i] += 1;
            for j in i + 1..k {
                c[j] = c[j - 1] + 1;
            }
            return true;
        }
    }
    false
}

/// Median of a slice (reorders it).
fn median(v: &mut [f64]) -> f64 {
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    let mid = n / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
    let upper = *m;
    if n % 2 == 1 {
        upper
    } else {
        let lower = v[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

/// The inlier cut of a hypothesis of score `sc`: the threshold, or
/// without one [`SCALE_SIGMAS`] robust σ (from the median of r²).
fn consensus_cut(sc: f64, opts: &RobustOptions, dof: usize) -> f64 {
    match opts.threshold {
        Some(t) => t,
        None => {
            let sigma = sc.sqrt() / median_norm_of_unit_gaussian(dof);
            (SCALE_SIGMAS * sigma).max(opts.min_threshold)
        }
    }
}

/// The number of random minimal sets that draws an all-inlier one with
/// probability [`CONFIDENCE`], from the inlier ratio `w` of the best
/// hypothesis so far (its residuals `r`, its inliers within `cut`):
/// `log(1 − p) / log(1 − w^s)`, between [`MIN_SAMPLES`] and `cap`.
fn adaptive_count(r: &[f64], cut: f64, s: usize, cap: usize) -> usize {
    let w = r.iter().filter(|x| **x <= cut).count() as f64 / r.len() as f64;
    let ws = w.powi(s as i32);
    let k = if ws >= 1.0 {
        0.0
    } else if ws <= 0.0 {
        f64::INFINITY
    } else {
        (1.0 - CONFIDENCE).ln() / (1.0 - ws).ln()
    };
    let k = if k.is_finite() && k < cap as f64 {
        k.ceil() as usize
    } else {
        cap
    };
    k.clamp(MIN_SAMPLES, cap)
}

/// The `h` points of smallest residual in `r`, ascending by index, into
/// `out` (ties in index order).
fn best_fitting(r: &[f64], h: usize, out: &mut Vec<usize>) {
    out.clear();
    out.extend(0..r.len());
    if h < out.len() {
        // the h first in the order (r, index): those a stable sort by r
        // puts first
        if h > 0 {
            out.select_nth_unstable_by(h - 1, |&a, &b| r[a].total_cmp(&r[b]).then(a.cmp(&b)));
        }
        out.truncate(h);
    }
    out.sort_unstable();
}

/// Buffers of [`c_steps`], kept across the consensus loop.
struct CStepWork {
    subset: Vec<usize>,
    residuals: Vec<f64>,
    scratch: Vec<f64>,
}

impl CStepWork {
    fn new(n: usize) -> Self {
        Self {
            subset: Vec::with_capacity(n),
            residuals: vec![0.0; n],
            scratch: Vec::with_capacity(n),
        }
    }
}

/// Local optimisation of a new best hypothesis `(score, model)` without a
/// threshold: up to [`LO_STEPS`] C-steps of least trimmed squares, each
/// the ordinary fit on the `⌈(n + s) / 2⌉` points of smallest residual,
/// kept while the median of r² falls. `r` holds the hypothesis' residuals
/// on entry and the returned one's on exit.
fn c_steps<P: RobustProblem>(
    problem: &P,
    start: (f64, P::Model),
    r: &mut Vec<f64>,
    work: &mut CStepWork,
) -> (f64, P::Model) {
    let s = problem.sample_size();
    let h = (problem.len() + s).div_ceil(2);
    let mut best = start;
    for _ in 0..LO_STEPS {
        best_fitting(r, h, &mut work.subset);
        if work.subset.len() <= s || work.subset.len() < problem.min_fit_points() {
            break;
        }
        let Ok(m) = problem.fit(&work.subset) else {
            break;
        };
        problem.residuals(&m, &mut work.residuals);
        let sc = score(&work.residuals, None, &mut work.scratch);
        if !(sc.is_finite() && sc < best.0) {
            break;
        }
        best = (sc, m);
        std::mem::swap(r, &mut work.residuals);
    }
    best
}

/// Score of a hypothesis: MSAC with a threshold, else the median of r².
fn score(r: &[f64], threshold: Option<f64>, scratch: &mut Vec<f64>) -> f64 {
    match threshold {
        Some(t) => {
            let t2 = t * t;
            r.iter().map(|x| (x * x).min(t2)).sum()
        }
        None => {
            scratch.clear();
            scratch.extend(r.iter().map(|x| x * x));
            median(scratch)
        }
    }
}

/// Classifies the points of `problem` into inliers and outliers and fits
/// the ordinary estimator on the inliers (see the module doc).
///
/// Errors: `Degenerate` when no minimal set gives a hypothesis or fewer
/// inliers remain than the ordinary fit needs; the ordinary fit's own
/// errors on the inlier set.
pub fn robust_fit<P: RobustProblem>(
    problem: &P,
    opts: &RobustOptions,
) -> Result<RobustFit<P::Model>> {
    check(problem, opts)?;
    let (hypothesis, drawn) = consensus(problem, opts)?;
    classify_from(problem, opts, hypothesis, drawn)
}

/// Steps 2–4 of [`robust_fit`] (module doc) from a hypothesis found
/// elsewhere instead of the consensus: for a second classification of the
/// same points under another noise model ([`shape`]), started from the
/// first one's fit. `samples_drawn` is 0.
pub fn robust_fit_from<P: RobustProblem>(
    problem: &P,
    opts: &RobustOptions,
    hypothesis: P::Model,
) -> Result<RobustFit<P::Model>> {
    check(problem, opts)?;
    classify_from(problem, opts, hypothesis, 0)
}

/// The options and the number of points, checked.
fn check<P: RobustProblem>(problem: &P, opts: &RobustOptions) -> Result<()> {
    let n = problem.len();
    let s = problem.sample_size();
    if let Some(t) = opts.threshold {
        if !(t.is_finite() && t > 0.0) {
            return Err(Error::invalid(
                "outlier_threshold",
                "must be a finite number > 0",
            ));
        }
    }
    if !(opts.family_alpha > 0.0 && opts.family_alpha < 1.0) {
        return Err(Error::invalid("family_alpha", "must be in (0, 1)"));
    }
    if n < problem.min_fit_points().max(s) {
        return Err(Error::degenerate(format!(
            "{n} points; the robust estimator needs at least {}",
            problem.min_fit_points().max(s)
        )));
    }
    Ok(())
}

/// Step 1: the best hypothesis over minimal sets, and how many were drawn.
fn consensus<P: RobustProblem>(problem: &P, opts: &RobustOptions) -> Result<(P::Model, usize)> {
    let n = problem.len();
    let s = problem.sample_size();
    let dof = problem.residual_dof();
    // 1. consensus over minimal sets
    let mut rng = SplitMix(opts.seed ^ (n as u64).wrapping_mul(0x2545_f491_4f6c_dd1d));
    let total = binomial(n, s);
    let cap = opts.max_samples.max(MIN_SAMPLES);
    // every set from the start when they are fewer than the fewest draws
    let mut exhaustive = total <= MIN_SAMPLES;
    let mut comb: Vec<usize> = (0..s).collect();
    let mut set = vec![0usize; s];
    let mut r = vec![0.0; n];
    let mut scratch = Vec::with_capacity(n);
    let mut work = CStepWork::new(n);
    let mut best: Option<(f64, P::Model)> = None;
    let mut needed = if exhaustive { total } else { cap };
    let mut drawn = 0usize;
    let mut exhausted = false;
    while drawn < needed && !exhausted {
        if exhaustive {
            set.copy_from_slice(&comb);
            exhausted = !next_combination(&mut comb, n);
        } else {
            let mut k = 0;
            while k < s {
                let i = rng.below(n);
                if !set[..k].contains(&i) {
                    set[k] = i;
                    k += 1;
                }
            }
        }
        drawn += 1;
        if let Some(m) = problem.minimal(&set) {
            problem.residuals(&m, &mut r);
            let sc = score(&r, opts.threshold, &mut scratch);
            if sc.is_finite() && !matches!(&best, Some((b, _)) if *b <= sc) {
                // a random best is refined (no threshold) and sets the count
                let (sc, m) = if !exhaustive && opts.threshold.is_none() {
                    c_steps(problem, (sc, m), &mut r, &mut work)
                } else {
                    (sc, m)
                };
                if !exhaustive {
                    needed = adaptive_count(&r, consensus_cut(sc, opts, dof), s, cap);
                }
                best = Some((sc, m));
            }
        }
        // Random draws that would need as many sets as there are: try
        // every set instead (after the fewest draws, so the count comes
        // from a fair estimate of the inlier ratio), which is then the
        // exact consensus optimum.
        if !exhaustive && drawn >= MIN_SAMPLES && needed >= total && total <= cap {
            exhaustive = true;
            needed = drawn + total;
        }
    }
    match best {
        Some((_, hypothesis)) => Ok((hypothesis, drawn)),
        None => Err(Error::degenerate(
            "no minimal set of the points determines a pose",
        )),
    }
}

/// Steps 2–4 from `hypothesis`, `drawn` minimal sets having been tried.
fn classify_from<P: RobustProblem>(
    problem: &P,
    opts: &RobustOptions,
    hypothesis: P::Model,
    drawn: usize,
) -> Result<RobustFit<P::Model>> {
    let n = problem.len();
    let s = problem.sample_size();
    let dof = problem.residual_dof();
    let mut r = vec![0.0; n];
    let mut scratch = Vec::with_capacity(n);
    problem.residuals(&hypothesis, &mut r);

    // 2. initial threshold and inlier set
    let min_fit = problem.min_fit_points();
    let (mut threshold, given) = match opts.threshold {
        Some(t) => (t, true),
        None => {
            // LTS step: refit on the better half, robust scale against it
            let h = (n / 2 + 1).max(min_fit).min(n);
            let mut half = Vec::with_capacity(h);
            best_fitting(&r, h, &mut half);
            if let Ok(m) = problem.fit(&half) {
                problem.residuals(&m, &mut r);
            }
            scratch.clear();
            scratch.extend_from_slice(&r);
            let med = median(&mut scratch);
            let correction = 1.0 + 5.0 / (n.saturating_sub(s).max(1)) as f64;
            let sigma = correction * med / median_norm_of_unit_gaussian(dof);
            ((SCALE_SIGMAS * sigma).max(opts.min_threshold), false)
        }
    };
    let classify = |r: &[f64], t: f64| -> Vec<usize> { (0..n).filter(|&i| r[i] <= t).collect() };
    let mut inliers = classify(&r, threshold);

    // 3. refit and reclassify, one point at a time, until stable
    let mut seen: Vec<Vec<usize>> = Vec::new();
    let mut rounds = 0;
    let mut quantiles = QuantileCache::new(dof, opts.family_alpha / n as f64);
    let fixed = given.then_some(threshold);
    let mut judged: Option<Judgement>;
    let max_rounds = MAX_ROUNDS + 2 * n;
    // points out as members of a failing group: they never rejoin
    let mut barred: Vec<usize> = Vec::new();
    let mut groups_found: Vec<groups::GroupTest> = Vec::new();
    // the classification before the last group left, should the fit
    // without it fail
    let mut before_group: Option<Classified<P::Model>> = None;
    let model = 'groups: loop {
        let m = loop {
            let m = if inliers.len() < min_fit {
                Err(Error::degenerate(format!(
                    "only {} of {n} points are inliers at the threshold {threshold:.6e}; the fit needs {min_fit}",
                    inliers.len()
                )))
            } else {
                problem.fit(&inliers)
            };
            let m = match m {
                Ok(m) => m,
                Err(e) => match before_group.take() {
                    // the fit without the last group failed: keep the
                    // classification it was found in
                    Some((m, set, res, t, j)) => {
                        barred.retain(|i| set.binary_search(i).is_err());
                        groups_found.pop();
                        (inliers, r, threshold, judged) = (set, res, t, j);
                        break 'groups m;
                    }
                    None => return Err(e),
                },
            };
            rounds += 1;
            problem.residuals(&m, &mut r);
            let j = judge(
                problem,
                &m,
                &inliers,
                &r,
                fixed,
                &mut quantiles,
                opts.min_threshold,
            );
            let mut next = inliers.clone();
            if let Some(j) = &j {
                threshold = j.threshold;
                // the worst point of the fit out, else the best point outside in
                let worst_in = inliers
                    .iter()
                    .copied()
                    .filter(|&i| j.ratio[i] > 1.0)
                    .max_by(|&a, &b| j.ratio[a].total_cmp(&j.ratio[b]));
                let best_out = (0..n)
                    .filter(|i| {
                        inliers.binary_search(i).is_err()
                            && j.ratio[*i] <= 1.0
                            && !barred.contains(i)
                    })
                    .min_by(|&a, &b| j.ratio[a].total_cmp(&j.ratio[b]));
                if let Some(i) = worst_in {
                    next.retain(|&k| k != i);
                } else if let Some(i) = best_out {
                    let at = next.binary_search(&i).unwrap_err();
                    next.insert(at, i);
                }
            } else if given {
                // no leverages: the plain cut on the residual norm
                next = classify(&r, threshold);
            }
            judged = j;
            if next == inliers || rounds >= max_rounds || seen.contains(&next) {
                // stable, a cycle or the cap: keep the set the fit was made on
                break m;
            }
            seen.push(std::mem::replace(&mut inliers, next));
        };
        if given || !opts.groups || rounds >= max_rounds || groups_found.len() >= MAX_GROUPS {
            break 'groups m;
        }
        match groups::failing_group(
            problem,
            &m,
            &inliers,
            opts.family_alpha,
            (n / 2).min(MAX_GROUP_SIZE),
            opts.min_threshold,
        ) {
            Some(g) => {
                before_group = Some((m, inliers.clone(), r.clone(), threshold, judged.take()));
                barred.extend_from_slice(&g.members);
                inliers.retain(|i| g.members.binary_search(i).is_err());
                seen.clear();
                groups_found.push(g);
            }
            None => break 'groups m,
        }
    };
    let (scale, critical, studentized) = match judged {
        Some(j) => (j.scale, j.critical, j.studentized),
        None => (None, None, vec![None; n]),
    };
    let outliers = (0..n)
        .filter(|i| inliers.binary_search(i).is_err())
        .map(|index| Outlier {
            index,
            residual: r[index],
            studentized: studentized[index],
            group: groups_found
                .iter()
                .position(|g| g.members.binary_search(&index).is_ok()),
        })
        .collect();
    Ok(RobustFit {
        model,
        inliers,
        outliers,
        threshold,
        threshold_given: given,
        scale,
        critical,
        samples_drawn: drawn,
        rounds,
        groups: groups_found,
    })
}

// ------------------------------------------------------ the classification

/// A classification: the fit, its inliers, every point's residual against
/// it, the threshold and the judgement.
type Classified<M> = (M, Vec<usize>, Vec<f64>, f64, Option<Judgement>);

/// How every point compares with the fit on the inliers.
struct Judgement {
    /// Per point: its test statistic over the cut; above 1 an outlier.
    ratio: Vec<f64>,
    /// σ̂ (per axis) of the inliers' fit; `None` with a given threshold.
    scale: Option<f64>,
    /// The cut on the studentised residual of a point out of the fit, in σ̂.
    critical: Option<f64>,
    /// The cut on a residual norm: the given one, else `critical · σ̂`
    /// (at least the floor).
    threshold: f64,
    /// Per point, without a given threshold: the studentised residual (σ̂
    /// units) it was judged by.
    studentized: Vec<Option<f64>>,
}

/// Upper quantiles `F_{d, ν}(1 − α)` of one classification run, by ν.
struct QuantileCache {
    d: usize,
    alpha: f64,
    by_nu: Vec<(usize, f64)>,
}

impl QuantileCache {
    fn new(d: usize, alpha: f64) -> Self {
        Self {
            d,
            alpha,
            by_nu: Vec::new(),
        }
    }
    fn get(&mut self, nu: usize) -> f64 {
        if let Some(&(_, q)) = self.by_nu.iter().find(|(v, _)| *v == nu) {
            return q;
        }
        let q = f_upper_quantile(self.d as f64, nu as f64, self.alpha);
        self.by_nu.push((nu, q));
        q
    }
}

/// Judges every point against `m`, the ordinary fit on `set` (see the
/// module doc, step 3): a point of the fit by its deleted residual (the
/// prediction error of the fit without it), a point outside by its
/// prediction error, each normalised by its covariance. With a given
/// threshold `t` (= K σ) the cut is `t²` on that Mahalanobis norm (in
/// units of σ, so `t` for a point of zero leverage); without one, the
/// `F_{d, ν}(1 − α/n)` quantile of the externally studentised statistic.
/// `None` when the fit has no redundancy (`dof·m ≤ 6`, unknown scale) or
/// its leverages cannot be formed.
fn judge<P: RobustProblem>(
    problem: &P,
    m: &P::Model,
    set: &[usize],
    r: &[f64],
    fixed: Option<f64>,
    quantiles: &mut QuantileCache,
    floor: f64,
) -> Option<Judgement> {
    let n = problem.len();
    let d = problem.residual_dof();
    let df = d as f64;
    let lin: Vec<Option<(Vector3<f64>, Matrix3x6<f64>)>> =
        (0..n).map(|i| problem.linearize(m, i)).collect();
    let mut a = Matrix6::zeros();
    let mut rss = 0.0;
    for &i in set {
        let (v, j) = lin[i].as_ref()?;
        a += j.transpose() * j;
        rss += v.norm_squared();
    }
    let a_inv = a.try_inverse()?;
    // without a given threshold: ν, σ̂² and the two cuts
    let (nu, s2, f_out, f_in) = match fixed {
        Some(_) => (0, 0.0, 0.0, None),
        None => {
            let nu = (d * set.len()).checked_sub(6).filter(|&v| v > 0)?;
            let f_in = (nu > d).then(|| quantiles.get(nu - d));
            (nu, rss / nu as f64, quantiles.get(nu), f_in)
        }
    };
    let mut ratio = vec![0.0; n];
    let mut studentized = vec![None; n];
    for i in 0..n {
        if r[i] <= floor {
            continue;
        }
        let Some((v, j)) = &lin[i] else {
            ratio[i] = f64::INFINITY;
            continue;
        };
        let h = j * a_inv * j.transpose();
        if set.binary_search(&i).is_ok() {
            // deleted residual e = (I − H)⁻¹ r, Cov(e) = σ² (I − H)⁻¹:
            // eᵀ Cov(e)⁻¹ e σ² = rᵀ (I − H)⁻¹ r
            let Some(w) = quadratic(&(Matrix3::identity() - h), v) else {
                // leverage 1: the others cannot predict it; it stays
                continue;
            };
            ratio[i] = match fixed {
                Some(t) => w / (t * t),
                None => {
                    // untestable without redundancy left: it stays
                    let Some(f_in) = f_in else { continue };
                    let s2_without = (rss - w).max(0.0) / (nu - d) as f64;
                    let stat = if s2_without > 0.0 {
                        w / (df * s2_without)
                    } else {
                        f64::INFINITY
                    };
                    studentized[i] = Some((df * stat).sqrt());
                    stat / f_in
                }
            };
        } else {
            // prediction error of a point outside the fit: Cov = σ² (I + H)
            let w = quadratic(&(Matrix3::identity() + h), v).unwrap_or(f64::INFINITY);
            ratio[i] = match fixed {
                Some(t) => w / (t * t),
                None => {
                    let stat = if s2 > 0.0 {
                        w / (df * s2)
                    } else {
                        f64::INFINITY
                    };
                    studentized[i] = Some((df * stat).sqrt());
                    stat / f_out
                }
            };
        }
    }
    let (scale, critical, threshold) = match fixed {
        Some(t) => (None, None, t),
        None => {
            let scale = s2.sqrt();
            let critical = (df * f_out).sqrt();
            (Some(scale), Some(critical), (critical * scale).max(floor))
        }
    };
    Some(Judgement {
        ratio,
        scale,
        critical,
        threshold,
        studentized,
    })
}

/// `vᵀ M⁻¹ v` for a symmetric positive definite `M`; `None` when `M` is
/// not (numerically) positive definite.
fn quadratic(m: &Matrix3<f64>, v: &Vector3<f64>) -> Option<f64> {
    let c = m.cholesky()?;
    let l = c.l();
    if (0..3).any(|k| l[(k, k)] < 1e-7) {
        return None;
    }
    Some(c.solve(v).dot(v))
}

// ----------------------------------------------------------- distributions

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; ~1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = G[0];
    let t = x + 7.5;
    for (k, g) in G.iter().enumerate().skip(1) {
        a += g / (x + k as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Continued fraction of the incomplete beta function (modified Lentz).
fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        // One Lentz step for the coefficient `aa`: updates d and c and
        // returns the factor d c that multiplies h.
        let mut step = |aa: f64| {
            d = 1.0 + aa * d;
            if d.abs() < TINY {
                d = TINY;
            }
            c = 1.0 + aa / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            d * c
        };
        h *= step(m * (b - m) * x / ((qam + m2) * (a + m2)));
        let del = step(-(a + m) * (qab + m) * x / ((a + m2) * (qap + m2)));
        h *= del;
        if (del - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The regularised incomplete beta function `I_x(a, b)`.
fn beta_inc(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (-x).ln_1p();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(a, b, x) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(b, a, 1.0 - x) / b
    }
}

/// `P(F > f)` for `F ~ F(d1, d2)`.
pub fn f_survival(d1: f64, d2: f64, f: f64) -> f64 {
    if f <= 0.0 {
        return 1.0;
    }
    beta_inc(0.5 * d2, 0.5 * d1, d2 / (d2 + d1 * f))
}

/// The upper `alpha` quantile of `F(d1, d2)`: `f` with `P(F > f) = alpha`
/// (bisection on the log of `d2 / (d2 + d1 f)`; ~1e-12 relative).
pub fn f_upper_quantile(d1: f64, d2: f64, alpha: f64) -> f64 {
    // y = d2 / (d2 + d1 f) in (0, 1); P(F > f) = I_y(d2/2, d1/2) rises with y
    let (mut lo, mut hi) = (-700.0_f64, 0.0_f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if beta_inc(0.5 * d2, 0.5 * d1, mid.exp()) < alpha {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-13 {
            break;
        }
    }
    let y = (0.5 * (lo + hi)).exp();
    d2 * (1.0 - y) / (d1 * y)
}

// ---------------------------------------------------------------- problems

/// Method 1 (point pairs): minimal sets of 3 pairs solved in closed form,
/// residual `‖λ_i − T c_i‖` (mm); `fit` is the session's ordinary estimator
/// on a subset (least squares or weighted).
pub struct PointPairs<'a, F> {
    /// λ_i in E_b (mm).
    pub original: &'a [Vector3<f64>],
    /// c_i in E_b1 (mm).
    pub current: &'a [Vector3<f64>],
    pub fit: F,
}

impl<F: Fn(&[usize]) -> Result<Pose>> RobustProblem for PointPairs<'_, F> {
    type Model = Pose;
    fn len(&self) -> usize {
        self.original.len()
    }
    fn sample_size(&self) -> usize {
        3
    }
    fn residual_dof(&self) -> usize {
        3
    }
    fn min_fit_points(&self) -> usize {
        3
    }
    fn minimal(&self, set: &[usize]) -> Option<Pose> {
        self.minimal_pose(set)
    }
    fn residuals(&self, m: &Pose, out: &mut [f64]) {
        for ((o, c), r) in self.original.iter().zip(self.current).zip(out.iter_mut()) {
            *r = (o - m.transform_point(c)).norm();
        }
    }
    fn fit(&self, subset: &[usize]) -> Result<Pose> {
        (self.fit)(subset)
    }
    fn linearize(&self, m: &Pose, i: usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)> {
        Some(self.linearized(m, i))
    }
}

impl<F> PointPairs<'_, F> {
    /// The pose of a minimal set of 3 pairs (closed form), `None` when a
    /// triple spans no triangle in either frame.
    fn minimal_pose(&self, set: &[usize]) -> Option<Pose> {
        let o: Vec<Vector3<f64>> = set.iter().map(|&i| self.original[i]).collect();
        let c: Vec<Vector3<f64>> = set.iter().map(|&i| self.current[i]).collect();
        // a triple must span a triangle in both frames
        let area = |p: &[Vector3<f64>]| (p[1] - p[0]).cross(&(p[2] - p[0])).norm();
        let size = |p: &[Vector3<f64>]| {
            (p[1] - p[0]).norm_squared()
                + (p[2] - p[0]).norm_squared()
                + (p[2] - p[1]).norm_squared()
        };
        if !(area(&o) > 1e-6 * size(&o) && area(&c) > 1e-6 * size(&c)) {
            return None;
        }
        points::closed_form(&o, &c).ok()
    }
    /// Residual of pair i against `m` and its Jacobian (left perturbation).
    fn linearized(&self, m: &Pose, i: usize) -> (Vector3<f64>, Matrix3x6<f64>) {
        // λ − (exp(δθ) R c + t + δt) ≈ r + [R c]× δθ − δt
        let q = m.rotation * self.current[i];
        let r = self.original[i] - (q + m.translation);
        let mut j = Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&q.cross_matrix());
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-Matrix3::identity()));
        (r, j)
    }
}

/// Method 1 with a known noise model: every pair has its own covariance
/// (for joint readings `J_p Σ_θ J_pᵀ` of each touch, [`weighted`]), and
/// every residual is whitened at the hypothesis' rotation, `A_i (λ_i − T
/// c_i)` with `A_iᵀ A_i = (Σ_λi + R Σ_ci Rᵀ)⁻¹`
/// ([`weighted::whitening`]), so a point is judged against its own noise
/// (a Mahalanobis norm, in σ) and not against the noisiest point's. With
/// the threshold [`THRESHOLD_SIGMAS`] a point is an outlier when its
/// prediction error is more than 5σ of its own covariance (with the
/// fit's leverage added). `fit` must be the weighted fit on a subset (it
/// minimises the sum of these squared norms), for the leverages to be
/// those of the fit; minimal sets are solved as in [`PointPairs`].
/// Residuals are in σ; a pair whose covariance is singular has an infinite
/// one (the weighted fit refuses it too). The Jacobian leaves out how `A_i`
/// turns with the rotation, as the weighted fit's covariance (its normal
/// equations without the weight's gradient) does; it is exact where
/// `Σ_c = 0`. Each `A_i` is prepared once where one of the two covariances
/// is zero ([`weighted::Whitener`]).
///
/// [`weighted`]: crate::core::calib::weighted
/// [`weighted::whitening`]: crate::core::calib::weighted::whitening
/// [`weighted::Whitener`]: crate::core::calib::weighted::Whitener
pub struct WeightedPairs<'a, F> {
    pub pairs: &'a [WeightedPair],
    pub fit: F,
    points: PointPairs<'a, ()>,
    whiteners: Vec<weighted::Whitener>,
}

impl<'a, F> WeightedPairs<'a, F> {
    /// The problem for the pairs, `original` and `current` being their
    /// points (the same as in `pairs`, for the minimal solver).
    pub fn new(
        pairs: &'a [WeightedPair],
        original: &'a [Vector3<f64>],
        current: &'a [Vector3<f64>],
        fit: F,
    ) -> Self {
        Self {
            pairs,
            fit,
            points: PointPairs {
                original,
                current,
                fit: (),
            },
            whiteners: pairs.iter().map(weighted::Whitener::new).collect(),
        }
    }
}

impl<F: Fn(&[usize]) -> Result<Pose>> RobustProblem for WeightedPairs<'_, F> {
    type Model = Pose;
    fn len(&self) -> usize {
        self.pairs.len()
    }
    fn sample_size(&self) -> usize {
        3
    }
    fn residual_dof(&self) -> usize {
        3
    }
    fn min_fit_points(&self) -> usize {
        3
    }
    fn minimal(&self, set: &[usize]) -> Option<Pose> {
        self.points.minimal_pose(set)
    }
    fn residuals(&self, m: &Pose, out: &mut [f64]) {
        for (i, (p, r)) in self.pairs.iter().zip(out.iter_mut()).enumerate() {
            *r = self.whiteners[i]
                .at(i, p, &m.rotation)
                .map_or(f64::INFINITY, |a| {
                    (a * (p.original - m.transform_point(&p.current))).norm()
                });
        }
    }
    fn fit(&self, subset: &[usize]) -> Result<Pose> {
        (self.fit)(subset)
    }
    fn linearize(&self, m: &Pose, i: usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)> {
        let (r, j) = self.points.linearized(m, i);
        let a = self.whiteners[i].at(i, &self.pairs[i], &m.rotation).ok()?;
        Some((a * r, a * j))
    }
}

/// Method 2 (PnP): minimal sets of 4 image points (P3P on three, the
/// fourth choosing among its roots), residual the reprojection error
/// `‖project(T c_i) − m_i‖` (px); `fit` is the session's ordinary PnP on a
/// subset.
pub struct ImagePoints<'a, F> {
    pub camera: &'a Camera,
    /// c_i in E_b1 (mm).
    pub current: &'a [Vector3<f64>],
    /// m_i (px).
    pub image: &'a [Vector2<f64>],
    pub fit: F,
    camera_from_base: Pose,
    /// The bearings of the images for the minimal solver (normalised
    /// coordinates; NaN where a pixel has no ray).
    normalised: Vec<Vector2<f64>>,
}

impl<'a, F> ImagePoints<'a, F> {
    /// The problem for a camera (any lens model, with or without a port),
    /// its points and their images.
    pub fn new(
        camera: &'a Camera,
        current: &'a [Vector3<f64>],
        image: &'a [Vector2<f64>],
        fit: F,
    ) -> Self {
        let proj = camera.projector();
        let normalised = image
            .iter()
            .map(|m| {
                proj.bearing(m)
                    .unwrap_or_else(|_| Vector2::new(f64::NAN, f64::NAN))
            })
            .collect();
        Self {
            camera,
            current,
            image,
            fit,
            camera_from_base: camera.camera_from_base(),
            normalised,
        }
    }
}

impl<F: Fn(&[usize]) -> Result<Pose>> RobustProblem for ImagePoints<'_, F> {
    type Model = Pose;
    fn len(&self) -> usize {
        self.current.len()
    }
    fn sample_size(&self) -> usize {
        4
    }
    fn residual_dof(&self) -> usize {
        2
    }
    fn min_fit_points(&self) -> usize {
        4
    }
    fn minimal(&self, set: &[usize]) -> Option<Pose> {
        self.minimal_pose(set)
    }
    fn residuals(&self, m: &Pose, out: &mut [f64]) {
        let camera_from_current = self.camera_from_base.compose(m);
        for ((c, im), r) in self.current.iter().zip(self.image).zip(out.iter_mut()) {
            let pc = camera_from_current.transform_point(c);
            *r = match self.camera.image_in_camera(&pc) {
                Ok(uv) => ((uv.x - im.x).powi(2) + (uv.y - im.y).powi(2)).sqrt(),
                Err(_) => f64::INFINITY,
            };
        }
    }
    fn fit(&self, subset: &[usize]) -> Result<Pose> {
        (self.fit)(subset)
    }
    fn linearize(&self, m: &Pose, i: usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)> {
        self.linearized(m, i)
    }
}

impl<F> ImagePoints<'_, F> {
    /// P3P on the set's first three points, the fourth choosing the root.
    fn minimal_pose(&self, set: &[usize]) -> Option<Pose> {
        let c: Vec<Vector3<f64>> = set.iter().map(|&i| self.current[i]).collect();
        let m: Vec<Vector2<f64>> = set.iter().map(|&i| self.normalised[i]).collect();
        if m.iter().any(|v| !(v.x.is_finite() && v.y.is_finite())) {
            return None;
        }
        let camera_from_current = camera::p3p_triple(&c, &m, [0, 1, 2])?;
        Some(self.camera.base_from_camera.compose(&camera_from_current))
    }

    /// The residual `m_i − project(T c_i)` (px, third row 0) and its
    /// Jacobian in the left perturbation, or `None` where the point has no
    /// image.
    fn linearized(&self, m: &Pose, i: usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)> {
        // p = C (exp(δθ) R c + t + δt) ≈ p₀ + C_R ([R c]ᵀ× δθ + δt); the
        // residual m − π(p), π the camera's projection (lens and port)
        let q = m.rotation * self.current[i];
        let pc = self.camera_from_base.transform_point(&(q + m.translation));
        let (uv, a) = self.camera.jacobian_in_camera(&pc).ok()?;
        let im = self.image[i];
        let r = Vector3::new(im.x - uv.x, im.y - uv.y, 0.0);
        let mut dpi = Matrix3::zeros();
        dpi.fixed_view_mut::<2, 3>(0, 0).copy_from(&a);
        let mut dp = Matrix3x6::zeros();
        dp.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-q.cross_matrix()));
        dp.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        // dr = −dπ · C_R · dp
        let j = -(dpi * self.camera_from_base.rotation * dp);
        Some((r, j))
    }
}

/// Method 2 (PnP) with a noise model of the points in E_b1: as
/// [`ImagePoints`], but each reprojection error is whitened by its own
/// covariance at the hypothesis' pose,
/// `C_i = σ² I + H_i R Σ_ci Rᵀ H_iᵀ` ([`weighted::image_residual`]): the
/// residual is `√(r_iᵀ C_i⁻¹ r_i)`, in σ of the point's own noise, and
/// the linearisation is `(A_i r_i, A_i J_i)` with `A_iᵀ A_i = C_i⁻¹`
/// ([`weighted::image_whitening`]; `C_i` held, as the weighted fit does).
/// `fit` is the session's weighted PnP on a subset.
pub struct WeightedImagePoints<'a, F> {
    pub points: &'a [weighted::ImagePoint],
    /// The pixel noise σ (px).
    pub image_sigma: f64,
    pub fit: F,
    image: ImagePoints<'a, ()>,
}

impl<'a, F> WeightedImagePoints<'a, F> {
    /// The problem for a camera, its points (`current` and `image` as in
    /// `points`, for the minimal solver) and the pixel noise (px).
    pub fn new(
        camera: &'a Camera,
        points: &'a [weighted::ImagePoint],
        current: &'a [Vector3<f64>],
        image: &'a [Vector2<f64>],
        image_sigma: f64,
        fit: F,
    ) -> Self {
        Self {
            points,
            image_sigma,
            fit,
            image: ImagePoints::new(camera, current, image, ()),
        }
    }
}

impl<F: Fn(&[usize]) -> Result<Pose>> RobustProblem for WeightedImagePoints<'_, F> {
    type Model = Pose;
    fn len(&self) -> usize {
        self.points.len()
    }
    fn sample_size(&self) -> usize {
        4
    }
    fn residual_dof(&self) -> usize {
        2
    }
    fn min_fit_points(&self) -> usize {
        4
    }
    fn minimal(&self, set: &[usize]) -> Option<Pose> {
        self.image.minimal_pose(set)
    }
    fn residuals(&self, m: &Pose, out: &mut [f64]) {
        for (i, (p, r)) in self.points.iter().zip(out.iter_mut()).enumerate() {
            // a point behind the camera (or a singular covariance) is out
            *r = weighted::image_mahalanobis_at(i, self.image.camera, p, m, self.image_sigma)
                .unwrap_or(f64::INFINITY);
        }
    }
    fn fit(&self, subset: &[usize]) -> Result<Pose> {
        (self.fit)(subset)
    }
    fn linearize(&self, m: &Pose, i: usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)> {
        let (r, j) = self.image.linearized(m, i)?;
        let (_, c) =
            weighted::image_residual(self.image.camera, &self.points[i], m, self.image_sigma)
                .ok()?;
        let a = weighted::image_whitening(i, &c).ok()?;
        let ar = a * r.fixed_rows::<2>(0);
        let aj = a * j.fixed_rows::<2>(0);
        let mut jw = Matrix3x6::zeros();
        jw.fixed_rows_mut::<2>(0).copy_from(&aj);
        Some((Vector3::new(ar.x, ar.y, 0.0), jw))
    }
}

#[path = "robust_groups.rs"]
pub mod groups;

#[path = "robust_shape.rs"]
pub mod shape;

#[cfg(test)]
#[path = "robust_sweep.rs"]
mod sweep;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combinations_enumerate_every_subset_once() {
        let mut c = vec![0, 1, 2];
        let mut count = 1;
        while next_combination(&mut c, 6) {
            assert!(c.windows(2).all(|w| w[0] < w[1]) && c[2] < 6);
            count += 1;
        }
        assert_eq!(count, binomial(6, 3));
        assert_eq!(binomial(50, 3), 19600);
    }

    #[test]
    fn best_fitting_is_the_first_h_of_a_stable_sort() {
        // residuals with ties (the same value at several indices), and h
        // over the whole range
        let mut rng = SplitMix(7);
        for n in [0usize, 1, 2, 5, 17, 50] {
            let r: Vec<f64> = (0..n).map(|_| rng.below(6) as f64).collect();
            for h in 0..=n + 1 {
                let mut want: Vec<usize> = (0..n).collect();
                want.sort_by(|&a, &b| r[a].total_cmp(&r[b]));
                want.truncate(h);
                want.sort_unstable();
                let mut got = Vec::new();
                best_fitting(&r, h, &mut got);
                assert_eq!(got, want, "n {n}, h {h}, r {r:?}");
            }
        }
    }

    #[test]
    fn adaptive_count_is_the_ransac_formula_within_its_bounds() {
        // 12 of 20 residuals within the cut: w = 0.6, w⁴ = 0.1296,
        // log(10⁻⁶) / log(1 − 0.1296) = 99.5…
        let r: Vec<f64> = (0..20).map(|i| if i < 12 { 0.5 } else { 9.0 }).collect();
        assert_eq!(adaptive_count(&r, 1.0, 4, 5000), 100);
        // every point within: the fewest draws; none: the cap
        assert_eq!(adaptive_count(&r, 10.0, 4, 5000), MIN_SAMPLES);
        assert_eq!(adaptive_count(&r, 0.1, 4, 5000), 5000);
        // w = 0.6 with 3-point sets: log(10⁻⁶) / log(0.784) = 56.9…
        assert_eq!(adaptive_count(&r, 1.0, 3, 5000), 57);
        assert_eq!(adaptive_count(&r, 1.0, 3, 40), 40);
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
    }

    #[test]
    fn unit_gaussian_norm_medians() {
        // P(χ²₂ ≤ x) = 1 − exp(−x/2) = ½ at x = 2 ln 2
        let m2 = median_norm_of_unit_gaussian(2);
        assert!((1.0 - (-m2 * m2 / 2.0).exp() - 0.5).abs() < 1e-15);
        // P(χ²₃ ≤ x) = erf(√(x/2)) − √(2x/π) e^{−x/2}; evaluated by series
        let x = median_norm_of_unit_gaussian(3).powi(2);
        let erf = |z: f64| {
            // Maclaurin series, converges well for z < 2
            let mut sum = 0.0;
            let mut term = z;
            for k in 0..60 {
                sum += term / (2 * k + 1) as f64;
                term *= -z * z / (k + 1) as f64;
            }
            2.0 / std::f64::consts::PI.sqrt() * sum
        };
        let cdf =
            erf((x / 2.0).sqrt()) - (2.0 * x / std::f64::consts::PI).sqrt() * (-x / 2.0).exp();
        assert!((cdf - 0.5).abs() < 1e-12, "{cdf}");
    }

    use crate::core::rotation;
    use proptest::prelude::*;

    #[test]
    fn ln_gamma_at_known_points() {
        assert!((ln_gamma(0.5) - 0.5 * std::f64::consts::PI.ln()).abs() < 1e-14);
        assert!((ln_gamma(10.0) - 362_880.0_f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(1.5) - (0.5 * std::f64::consts::PI.sqrt()).ln()).abs() < 1e-14);
    }

    #[test]
    fn f_quantiles_match_the_closed_form_and_tables() {
        // F(2, ν): P(F > f) = (1 + 2f/ν)^(−ν/2) exactly
        for nu in [1.0, 2.0, 5.0, 12.0, 44.0, 144.0] {
            for alpha in [0.05_f64, 1e-3, 1e-6, 2e-9] {
                let exact = nu / 2.0 * (alpha.powf(-2.0 / nu) - 1.0);
                let q = f_upper_quantile(2.0, nu, alpha);
                assert!(
                    (q - exact).abs() < 1e-9 * exact,
                    "{nu} {alpha}: {q} {exact}"
                );
                assert!((f_survival(2.0, nu, q) - alpha).abs() < 1e-9 * alpha);
            }
        }
        // F tables (Abramowitz & Stegun 26.9)
        for (d1, d2, alpha, table) in [
            (3.0, 10.0, 0.01, 6.5523),
            (3.0, 12.0, 0.001, 10.804),
            (5.0, 20.0, 0.05, 2.7109),
            (3.0, 60.0, 0.01, 4.1259),
        ] {
            let q = f_upper_quantile(d1, d2, alpha);
            assert!(
                (q - table).abs() < 1e-4 * table,
                "F({d1}, {d2}; {alpha}) = {q}, table {table}"
            );
        }
        // d1 · F(d1, ∞) is χ²(d1): χ²₃ upper 1e-4 is 21.108
        let q = 3.0 * f_upper_quantile(3.0, 1e7, 1e-4);
        assert!((q - 21.108).abs() < 2e-3, "{q}");
    }

    /// The linearisations agree with central differences of the residual
    /// vector under the perturbation they state.
    #[test]
    fn linearizations_match_numerical_derivatives() {
        let t = Pose::new(
            rotation::exp_so3(&Vector3::new(0.1, -0.2, 0.3)),
            Vector3::new(40.0, -25.0, 10.0),
        );
        let current: Vec<Vector3<f64>> = (0..6)
            .map(|i| {
                Vector3::new(
                    100.0 + 50.0 * i as f64,
                    -80.0 + 31.0 * (i * i) as f64,
                    20.0 * i as f64,
                )
            })
            .collect();
        let original: Vec<Vector3<f64>> = current
            .iter()
            .map(|c| t.transform_point(c) + Vector3::new(0.3, -0.2, 0.1))
            .collect();
        let perturbed = |x: &[f64; 6]| {
            Pose::new(
                rotation::exp_so3(&Vector3::new(x[0], x[1], x[2])) * t.rotation,
                t.translation + Vector3::new(x[3], x[4], x[5]),
            )
        };
        type Linearization<'a> = &'a dyn Fn(&Pose, usize) -> Option<(Vector3<f64>, Matrix3x6<f64>)>;
        let check = |lin: Linearization| {
            for i in 0..current.len() {
                let (_, j) = lin(&t, i).unwrap();
                for k in 0..6 {
                    let h = if k < 3 { 1e-6 } else { 1e-4 };
                    let mut x = [0.0; 6];
                    x[k] = h;
                    let plus = lin(&perturbed(&x), i).unwrap().0;
                    x[k] = -h;
                    let minus = lin(&perturbed(&x), i).unwrap().0;
                    let num = (plus - minus) / (2.0 * h);
                    let col = j.column(k).into_owned();
                    assert!(
                        (num - col).norm() < 1e-5 * (1.0 + col.norm()),
                        "{i} {k}: {num} {col}"
                    );
                }
            }
        };
        let pairs = PointPairs {
            original: &original,
            current: &current,
            fit: lsq_fit(&original, &current),
        };
        assert_eq!(pairs.linearize(&t, 2).unwrap().0.norm(), {
            let mut r = vec![0.0; 6];
            pairs.residuals(&t, &mut r);
            r[2]
        });
        check(&|m, i| pairs.linearize(m, i));
        let target = t.transform_point(&Vector3::new(300.0, 0.0, 60.0));
        let cam = look_at(
            target,
            target + Vector3::new(1.0, 0.5, 0.8).normalize() * 1500.0,
        );
        let image: Vec<Vector2<f64>> = current
            .iter()
            .map(|c| cam.project(&t.transform_point(c)).unwrap() + Vector2::new(0.5, -0.3))
            .collect();
        let pnp = ImagePoints::new(&cam, &current, &image, pnp_fit(&cam, &current, &image));
        let mut r = vec![0.0; 6];
        pnp.residuals(&t, &mut r);
        for (i, ri) in r.iter().enumerate() {
            assert!((pnp.linearize(&t, i).unwrap().0.norm() - ri).abs() < 1e-12);
        }
        check(&|m, i| pnp.linearize(m, i));
        // pairs with covariances: whitened residuals are the Mahalanobis
        // norms of `weighted`; with Σ_c = 0 the whitening does not depend
        // on the rotation and the Jacobian is exact
        let cov = |i: usize| {
            let a = Matrix3::new(
                1.0,
                0.2 * i as f64,
                0.0,
                0.0,
                0.5 + 0.1 * i as f64,
                0.3,
                0.1,
                0.0,
                2.0 - 0.2 * i as f64,
            );
            a * a.transpose()
        };
        // (Σ_λ, Σ_c) non-zero: both, only Σ_λ, only Σ_c (a grid point)
        for (original_cov, current_cov) in [(true, true), (true, false), (false, true)] {
            let wp: Vec<WeightedPair> = (0..current.len())
                .map(|i| WeightedPair {
                    original: original[i],
                    original_cov: if original_cov {
                        cov(i)
                    } else {
                        Matrix3::zeros()
                    },
                    current: current[i],
                    current_cov: if current_cov {
                        cov(5 - i)
                    } else {
                        Matrix3::zeros()
                    },
                })
                .collect();
            let fit = |_: &[usize]| -> Result<Pose> { Ok(t) };
            let problem = WeightedPairs::new(&wp, &original, &current, fit);
            let mut r = vec![0.0; 6];
            problem.residuals(&t, &mut r);
            let want = weighted::mahalanobis(&wp, &t).unwrap();
            for i in 0..6 {
                assert!((r[i] - want[i]).abs() < 1e-12 * want[i], "{i}");
                assert!((problem.linearize(&t, i).unwrap().0.norm() - r[i]).abs() < 1e-12 * r[i]);
            }
            for (i, p) in wp.iter().enumerate() {
                // the prepared whitening is the factorised one up to an
                // orthogonal factor: the same weight AᵀA
                let a = weighted::Whitener::new(p).at(i, p, &t.rotation).unwrap();
                let b = weighted::whitening(i, p, &t.rotation).unwrap();
                let (wa, wb) = (a.transpose() * a, b.transpose() * b);
                assert!((wa - wb).norm() < 1e-12 * wb.norm(), "{i}: {wa} {wb}");
            }
            if !current_cov {
                check(&|m, i| problem.linearize(m, i));
            }
        }
        // image points with covariances: whitened residuals are the
        // Mahalanobis norms of `weighted`, AᵀA is C⁻¹; with Σ_c = 0 the
        // whitening is constant and the Jacobian is exact
        for with_cov in [true, false] {
            let pts: Vec<weighted::ImagePoint> = (0..current.len())
                .map(|i| weighted::ImagePoint {
                    image: image[i],
                    current: current[i],
                    current_cov: if with_cov { cov(i) } else { Matrix3::zeros() },
                })
                .collect();
            let fit = |_: &[usize]| -> Result<Pose> { Ok(t) };
            let problem = WeightedImagePoints::new(&cam, &pts, &current, &image, 0.4, fit);
            let mut r = vec![0.0; 6];
            problem.residuals(&t, &mut r);
            let want = weighted::image_mahalanobis(&cam, &pts, &t, 0.4).unwrap();
            for i in 0..6 {
                assert!((r[i] - want[i]).abs() < 1e-12 * want[i], "{i}");
                let (ar, _) = problem.linearize(&t, i).unwrap();
                assert!((ar.norm() - r[i]).abs() < 1e-12 * r[i], "{i}");
                let (_, c) = weighted::image_residual(&cam, &pts[i], &t, 0.4).unwrap();
                let a = weighted::image_whitening(i, &c).unwrap();
                let w = c.try_inverse().unwrap();
                assert!((a.transpose() * a - w).norm() < 1e-12 * w.norm(), "{i}");
            }
            if !with_cov {
                check(&|m, i| problem.linearize(m, i));
            }
        }
    }

    /// Gaussian draws from uniform ones (Box–Muller), truncated at a
    /// radius of 3σ per pair, so every clean point is within the noise (an
    /// untruncated tail point 7σ out is an outlier by any rule, and
    /// proptest's shrinking towards u = 0 produces exactly those).
    fn gauss(u: &[f64]) -> Vec<f64> {
        u.chunks(2)
            .flat_map(|c| {
                let (a, b) = (0.0111 + 0.9889 * c[0], c[1]);
                let r = (-2.0 * a.ln()).sqrt();
                let t = 2.0 * std::f64::consts::PI * b;
                [r * t.cos(), r * t.sin()]
            })
            .collect()
    }

    fn unit(a: f64, b: f64) -> Vector3<f64> {
        let z = 2.0 * a - 1.0;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let t = 2.0 * std::f64::consts::PI * b;
        Vector3::new(r * t.cos(), r * t.sin(), z)
    }

    fn lsq_fit<'a>(
        o: &'a [Vector3<f64>],
        c: &'a [Vector3<f64>],
    ) -> impl Fn(&[usize]) -> Result<Pose> + 'a {
        move |idx: &[usize]| {
            let oo: Vec<_> = idx.iter().map(|&i| o[i]).collect();
            let cc: Vec<_> = idx.iter().map(|&i| c[i]).collect();
            points::estimate(&oo, &cc, &points::Options::default()).map(|e| e.base_from_current)
        }
    }

    /// Point `i` of `n` in the unit cube: its own cell of an `m × m × m`
    /// lattice (`m³ ≥ n`), jittered by `v` (3 draws in 0..1) within the
    /// middle half of the cell.
    fn lattice_point(n: usize, i: usize, v: &[f64]) -> Vector3<f64> {
        let m = (1..).find(|m| m * m * m >= n).unwrap();
        let at = |c: usize, v: f64| (c as f64 + 0.25 + 0.5 * v) / m as f64;
        Vector3::new(
            at(i % m, v[0]),
            at((i / m) % m, v[1]),
            at(i / (m * m), v[2]),
        )
    }

    /// A random method-1 scene with `k` gross outliers.
    type Scene = (Vec<Vector3<f64>>, Vec<Vector3<f64>>, Vec<usize>);

    /// A random method-1 scene with `k` gross outliers: (original, current,
    /// truth of which are outliers). The points are a jittered lattice, as a
    /// real calibration grid is well spread: point `i` lies in its own cell
    /// of an `m × m × m` lattice (`m³ ≥ n`), jittered within the middle half
    /// of the cell, so any two points are at least half a cell apart and the
    /// set is never coincident or collinear (free uniform positions shrink
    /// to u = 0, which put every point on one spot: no pose is determined).
    fn pairs_scene(n: usize, k: usize, sigma: f64, size: f64, u: &[f64], t: &Pose) -> Scene {
        let g = gauss(&u[..6 * n]);
        let current: Vec<Vector3<f64>> = (0..n)
            .map(|i| {
                let p = lattice_point(n, i, &u[6 * n + 3 * i..6 * n + 3 * i + 3]);
                Vector3::new(p.x * size, p.y * size, p.z * size * 0.6)
                    + Vector3::new(200.0, -100.0, 50.0)
            })
            .collect();
        let mut original: Vec<Vector3<f64>> = current
            .iter()
            .enumerate()
            .map(|(i, c)| {
                t.transform_point(c) + Vector3::new(g[3 * i], g[3 * i + 1], g[3 * i + 2]) * sigma
            })
            .collect();
        // outliers: every (n / k)-th point, displaced by 2 mm + 40σ to 20 mm + 40σ
        let mut bad: Vec<usize> = (0..k).map(|j| (j * n) / k.max(1)).collect();
        bad.dedup();
        for (j, &i) in bad.iter().enumerate() {
            let d = unit(u[9 * n + 3 * j], u[9 * n + 3 * j + 1]);
            let m = 2.0 + 18.0 * u[9 * n + 3 * j + 2] + 40.0 * sigma;
            original[i] += d * m;
        }
        (original, current, bad)
    }

    fn any_pose() -> impl Strategy<Value = Pose> {
        (
            proptest::array::uniform3(-300.0..300.0f64),
            proptest::array::uniform3(-1.5..1.5f64),
        )
            .prop_map(|(t, w)| Pose::new(rotation::exp_so3(&Vector3::from(w)), Vector3::from(t)))
    }

    proptest! {
        /// Up to 40% gross outliers on random grids and noise: the outlier
        /// set is exactly the corrupted one and the pose equals least
        /// squares on the true inliers.
        #[test]
        fn method_1_finds_exactly_the_corrupted_pairs(
            t in any_pose(),
            n in 6usize..60,
            frac in 0.0..0.4f64,
            sigma in prop_oneof![Just(0.0), 0.01..0.5f64],
            size in 50.0..800.0f64,
            u in proptest::collection::vec(0.0..1.0f64, 12 * 60),
        ) {
            let k = ((n as f64) * frac).floor() as usize;
            let (o, c, bad) = pairs_scene(n, k, sigma, size, &u, &t);
            let problem = PointPairs { original: &o, current: &c, fit: lsq_fit(&o, &c) };
            let r = robust_fit(&problem, &RobustOptions::default()).unwrap();
            let found: Vec<usize> = r.outliers.iter().map(|x| x.index).collect();
            prop_assert_eq!(&found, &bad, "threshold {}", r.threshold);
            let inliers: Vec<usize> = (0..n).filter(|i| !bad.contains(i)).collect();
            prop_assert_eq!(&r.inliers, &inliers);
            let clean = lsq_fit(&o, &c)(&inliers).unwrap();
            let (dp, dr) = r.model.distance(&clean);
            prop_assert!(dp < 1e-6 && dr < 1e-9, "{} {}", dp, dr);
            for x in &r.outliers {
                prop_assert!(x.residual > r.threshold || x.group.is_some());
                prop_assert!((x.residual - (o[x.index] - clean.transform_point(&c[x.index])).norm()).abs() < 1e-9);
            }
        }

        /// With a known threshold (the noise model's), likewise.
        #[test]
        fn method_1_with_a_given_threshold(
            t in any_pose(),
            n in 6usize..40,
            frac in 0.0..0.4f64,
            u in proptest::collection::vec(0.0..1.0f64, 12 * 40),
        ) {
            let sigma = 0.1;
            let k = ((n as f64) * frac).floor() as usize;
            let (o, c, bad) = pairs_scene(n, k, sigma, 400.0, &u, &t);
            let problem = PointPairs { original: &o, current: &c, fit: lsq_fit(&o, &c) };
            let opts = RobustOptions { threshold: Some(THRESHOLD_SIGMAS * sigma), ..RobustOptions::default() };
            let r = robust_fit(&problem, &opts).unwrap();
            let found: Vec<usize> = r.outliers.iter().map(|x| x.index).collect();
            prop_assert_eq!(&found, &bad);
            prop_assert!(r.threshold_given && r.threshold == THRESHOLD_SIGMAS * sigma);
        }

        /// With a noise model whose covariances are all `σ² I`, judging
        /// every pair by its own covariance ([`WeightedPairs`], 5σ) is the
        /// one cut at 5σ: the same outliers, and the weighted fit on the
        /// true inliers.
        #[test]
        fn method_1_with_equal_covariances_is_the_one_cut(
            t in any_pose(),
            n in 6usize..40,
            frac in 0.0..0.4f64,
            u in proptest::collection::vec(0.0..1.0f64, 12 * 40),
        ) {
            let sigma = 0.1;
            let k = ((n as f64) * frac).floor() as usize;
            let (o, c, bad) = pairs_scene(n, k, sigma, 400.0, &u, &t);
            let wp: Vec<WeightedPair> = o
                .iter()
                .zip(&c)
                .map(|(a, b)| WeightedPair {
                    original: *a,
                    original_cov: Matrix3::identity() * (sigma * sigma),
                    current: *b,
                    current_cov: Matrix3::zeros(),
                })
                .collect();
            let weighted_fit = |idx: &[usize]| {
                let sub: Vec<_> = idx.iter().map(|&i| wp[i]).collect();
                weighted::estimate_weighted(&sub, &weighted::WeightedOptions::default())
                    .map(|e| e.base_from_current)
            };
            let problem = WeightedPairs::new(&wp, &o, &c, weighted_fit);
            let opts = RobustOptions { threshold: Some(THRESHOLD_SIGMAS), ..RobustOptions::default() };
            let r = robust_fit(&problem, &opts).unwrap();
            let found: Vec<usize> = r.outliers.iter().map(|x| x.index).collect();
            prop_assert_eq!(&found, &bad);
            let inliers: Vec<usize> = (0..n).filter(|i| !bad.contains(i)).collect();
            let (dp, dr) = r.model.distance(&weighted_fit(&inliers).unwrap());
            prop_assert!(dp < 1e-6 && dr < 1e-9, "{} {}", dp, dr);
            // residuals in σ
            for x in &r.outliers {
                let mm = (o[x.index] - r.model.transform_point(&c[x.index])).norm();
                prop_assert!((x.residual * sigma - mm).abs() < 1e-9 * mm);
            }
        }
    }

    #[test]
    fn no_outliers_gives_the_ordinary_estimate() {
        let t = Pose::from_euler_zyz([5.0, -3.0, 2.0], [0.2, 0.1, -0.3]).unwrap();
        let u: Vec<f64> = (1..=12 * 30)
            .map(|i| (i as f64 * 0.618_033_988_75) % 1.0 * 0.98 + 0.01)
            .collect();
        let (o, c, bad) = pairs_scene(30, 0, 0.2, 300.0, &u, &t);
        assert!(bad.is_empty());
        let problem = PointPairs {
            original: &o,
            current: &c,
            fit: lsq_fit(&o, &c),
        };
        let r = robust_fit(&problem, &RobustOptions::default()).unwrap();
        assert!(r.outliers.is_empty(), "{:?}", r.outliers);
        let all = lsq_fit(&o, &c)(&(0..30).collect::<Vec<_>>()).unwrap();
        assert_eq!(r.model, all);
    }

    /// A camera at `from` looking at `target` (also used by the sweep).
    pub(super) fn look_at(target: Vector3<f64>, from: Vector3<f64>) -> Camera {
        let axes = crate::core::test_support::camera_axes((target - from).normalize());
        Camera::new(8.0, [120.0, 120.0], [320.0, 240.0], Pose::new(axes, from)).unwrap()
    }

    fn pnp_fit<'a>(
        cam: &'a Camera,
        c: &'a [Vector3<f64>],
        m: &'a [Vector2<f64>],
    ) -> impl Fn(&[usize]) -> Result<Pose> + 'a {
        move |idx: &[usize]| {
            let cc: Vec<_> = idx.iter().map(|&i| c[i]).collect();
            let mm: Vec<_> = idx.iter().map(|&i| m[i]).collect();
            camera::estimate_pnp(cam, &cc, &mm, &camera::CameraOptions::default())
                .map(|e| e.estimate.base_from_current)
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]
        /// PnP with up to 40% of the image points on reflections (20 to
        /// 120 px off): the outlier set is exact and the pose equals PnP
        /// on the true inliers.
        #[test]
        fn pnp_finds_exactly_the_corrupted_image_points(
            n in 8usize..50,
            frac in 0.0..0.4f64,
            sigma in prop_oneof![Just(0.0), 0.05..1.0f64],
            dist in 800.0..3000.0f64,
            az in -3.0..3.0f64,
            u in proptest::collection::vec(0.0..1.0f64, 12 * 50),
        ) {
            let t = Pose::new(rotation::exp_so3(&Vector3::new(0.02, -0.03, 0.05)), Vector3::new(10.0, -5.0, 3.0));
            let current: Vec<Vector3<f64>> = (0..n)
                .map(|i| {
                    let p = lattice_point(n, i, &u[3 * i..3 * i + 3]);
                    Vector3::new(p.x * 400.0 + 100.0, p.y * 400.0 - 200.0, p.z * 300.0)
                })
                .collect();
            let centre = current.iter().fold(Vector3::zeros(), |a, p| a + p) / n as f64;
            let cam = look_at(t.transform_point(&centre), t.transform_point(&centre) + Vector3::new(az.cos(), az.sin(), 0.7).normalize() * dist);
            let g = gauss(&u[3 * n..5 * n]);
            let k = ((n as f64) * frac).floor() as usize;
            let mut bad: Vec<usize> = (0..k).map(|j| (j * n) / k.max(1)).collect();
            bad.dedup();
            let mut image = Vec::new();
            for (i, c) in current.iter().enumerate() {
                let m = cam.project(&t.transform_point(c)).unwrap();
                image.push(m + Vector2::new(g[2 * i], g[2 * i + 1]) * sigma);
            }
            for (j, &i) in bad.iter().enumerate() {
                let a = 2.0 * std::f64::consts::PI * u[5 * n + 2 * j];
                let mag = 20.0 + 100.0 * u[5 * n + 2 * j + 1] + 40.0 * sigma;
                image[i] += Vector2::new(a.cos(), a.sin()) * mag;
            }
            let problem = ImagePoints::new(&cam, &current, &image, pnp_fit(&cam, &current, &image));
            let r = robust_fit(&problem, &RobustOptions { min_threshold: 1e-6, ..RobustOptions::default() }).unwrap();
            let found: Vec<usize> = r.outliers.iter().map(|x| x.index).collect();
            prop_assert_eq!(&found, &bad, "threshold {}", r.threshold);
            let inliers: Vec<usize> = (0..n).filter(|i| !bad.contains(i)).collect();
            let clean = pnp_fit(&cam, &current, &image)(&inliers).unwrap();
            let (dp, dr) = r.model.distance(&clean);
            prop_assert!(dp < 1e-6 && dr < 1e-9, "{} {}", dp, dr);
        }
    }
}
