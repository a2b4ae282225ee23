//! Groups of points that fail together: the step against masking.
//!
//! The one-point loop of [`robust_fit`](super::robust_fit) stops at a set
//! S in which every point passes its own deleted-residual test. Several
//! outliers inside S can pass that way together: each inflates σ̂ and pulls
//! the fit towards the others (masking). Their *joint* deleted residual
//! does not hide them. For a group G ⊂ S of k points (`d` residual
//! components each), from the fit on S with `H = J (JᵀJ)⁻¹ Jᵀ`:
//!
//! ```text
//! Q_G = r_Gᵀ (I − H_GG)⁻¹ r_G                 (the linear downdate)
//! F_G = (Q_G / (d k)) / ((RSS − Q_G) / (ν − d k))   ~ F(d k, ν − d k)
//! ```
//!
//! for Gaussian noise when G holds no outlier (ν = d·|S| − 6). Which group
//! to test is chosen from the data (greedily: each size adds the point that
//! raises `Q_G` most), so the level is corrected by Bonferroni over *every*
//! group of that size and over the sizes tried: a group of size k is
//! declared failing when `P(F > F_G) · C(|S|, k) · K < α`. With no
//! outlier in S, that happens with probability at most α whichever group
//! the search picks.
//!
//! A clean point can ride along in a group that fails because of the
//! outliers in it (swamping). So every member must earn its place: given
//! the other members out, its own deleted residual, `(Q_G − Q_{G∖g}) / d`
//! over the group-free σ̂², must exceed the F(d, ν − d k) quantile at
//! [`MEMBER_P`]; the members that do not leave the group together, every
//! one judged against the fit without the whole candidate, and the group
//! that is left is tested again. A masked outlier is far past that
//! quantile even when it passes the per-point test at `α / n`; a clean
//! point is past it with probability 10⁻⁵. (Until 24 Dec the weakest
//! member left one at a time and the rest were judged again with it back
//! in the fit: a weak outlier just past the quantile, put back, lifted σ̂
//! for the next, and a group of 7 outliers of 18 fell apart member by
//! member; docs/results.md.)
//!
//! Cost: the greedy path downdates the fit once per size (6 × 6), each
//! candidate costing one 3 × 3 solve (`Q_{G+c} = Q_G + e_cᵀ (I − J_c N_G
//! J_cᵀ)⁻¹ e_c`, `N_G` the inverse normal matrix without G); with at most
//! [`MAX_GROUP_SIZE`](super::MAX_GROUP_SIZE) sizes that is O(12 m).

use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector3, Vector6};

use super::{f_survival, f_upper_quantile, ln_gamma, quadratic, RobustProblem};

/// Level below which a member's conditional statistic must fall for it
/// to stay in a failing group: given the other members out, its own
/// deleted residual must be at least this unlikely for a clean point (the
/// family level [`FAMILY_ALPHA`](super::FAMILY_ALPHA), without the
/// per-point Bonferroni factor). Measured (docs/results.md): at 10⁻⁴ the
/// group step flagged 3 clean points of 524 300 that 10⁻⁵ does not.
pub const MEMBER_P: f64 = 1e-5;

/// A group of points of the fit that fail the joint test together.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupTest {
    /// Indices into the problem's points, ascending.
    pub members: Vec<usize>,
    /// Points of the fit the group was taken from (|S|).
    pub among: usize,
    /// `F_G` of the group (module doc).
    pub statistic: f64,
    /// The cut on `F_G`: the F(d k, ν − d k) quantile at the corrected
    /// level `α / (C(|S|, k) · K)`.
    pub cut: f64,
}

/// `(num / d1) / (den / d2)`, infinite when `den` is not positive (a fit
/// with nothing left over).
fn f_ratio(num: f64, d1: f64, den: f64, d2: f64) -> f64 {
    if den > 0.0 {
        (num / d1) / (den / d2)
    } else {
        f64::INFINITY
    }
}

/// `ln C(m, k)`.
fn ln_binomial(m: usize, k: usize) -> f64 {
    ln_gamma(m as f64 + 1.0) - ln_gamma(k as f64 + 1.0) - ln_gamma((m - k) as f64 + 1.0)
}

/// The linearised fit on a set S: per point its residual and Jacobian
/// (rows past the residual's dimension zero), `A = Σ JᵀJ` and the RSS.
struct Linear {
    rows: Vec<(Vector3<f64>, Matrix3x6<f64>)>,
    a: Matrix6<f64>,
    rss: f64,
}

impl Linear {
    /// The fit on S without the positions `group`: its inverse normal
    /// matrix, its parameter step from the fit on S, and `Q_G`, by how
    /// much the RSS drops (`RSS_S − RSS_{S∖G}`, the joint deleted residual
    /// `r_Gᵀ (I − H_GG)⁻¹ r_G` of a linear fit).
    fn without(&self, group: &[usize]) -> Option<(Matrix6<f64>, Vector6<f64>, f64)> {
        let mut a = self.a;
        let mut g = Vector6::zeros();
        for (p, (v, j)) in self.rows.iter().enumerate() {
            if group.contains(&p) {
                a -= j.transpose() * j;
            } else {
                g += j.transpose() * v;
            }
        }
        let n = a.try_inverse()?;
        let step = -(n * g);
        let rest: f64 = self
            .rows
            .iter()
            .enumerate()
            .filter(|(p, _)| !group.contains(p))
            .map(|(_, (v, j))| (v + j * step).norm_squared())
            .sum();
        Some((n, step, self.rss - rest))
    }
}

/// The most significant group of at most `max_size` points of `set`
/// (ascending) against `model`, the ordinary fit on `set`, when it fails
/// at the family-wise level `alpha` (module doc); `None` when no group of
/// two or more does, or the fit's leverages cannot be formed. A point whose
/// residual is at most `floor` (rounding, on noise-free data) is never a
/// member.
pub fn failing_group<P: RobustProblem>(
    problem: &P,
    model: &P::Model,
    set: &[usize],
    alpha: f64,
    max_size: usize,
    floor: f64,
) -> Option<GroupTest> {
    let d = problem.residual_dof();
    let m = set.len();
    let nu = (d * m).checked_sub(6)?;
    let mut lin = Linear {
        rows: Vec::with_capacity(m),
        a: Matrix6::zeros(),
        rss: 0.0,
    };
    for &i in set {
        let (v, j) = problem.linearize(model, i)?;
        lin.a += j.transpose() * j;
        lin.rss += v.norm_squared();
        lin.rows.push((v, j));
    }
    // sizes tried: the fit keeps its minimum and one residual degree of
    // freedom
    let max_k = max_size
        .min(m.saturating_sub(problem.min_fit_points()))
        .min(nu.saturating_sub(1) / d);
    if max_k < 2 {
        return None;
    }
    let sizes = max_k as f64;
    // `ln P(F > F_G)` corrected over every group of that size and the sizes
    let ln_p = |k: usize, q: f64| -> (f64, f64) {
        let (d1, d2) = ((d * k) as f64, (nu - d * k) as f64);
        let f = f_ratio(q, d1, lin.rss - q, d2);
        (
            f_survival(d1, d2, f).ln() + ln_binomial(m, k) + sizes.ln(),
            f,
        )
    };
    // greedy path (positions into `set`): each size adds the point whose
    // deleted residual in the fit without the group so far is largest,
    // `Q_{G+c} = Q_G + e_cᵀ (I − J_c N_G J_cᵀ)⁻¹ e_c`
    let mut group: Vec<usize> = Vec::new();
    let (mut n_g, mut step) = (lin.a.try_inverse()?, Vector6::zeros());
    let mut best: Option<(f64, Vec<usize>)> = None;
    for k in 1..=max_k {
        let mut pick: Option<(usize, f64)> = None;
        for (c, (v, j)) in lin.rows.iter().enumerate() {
            if group.contains(&c) || v.norm() <= floor {
                continue;
            }
            let e = v + j * step;
            let Some(w) = quadratic(&(Matrix3::identity() - j * n_g * j.transpose()), &e) else {
                continue;
            };
            if pick.map_or(true, |(_, bw)| w > bw) {
                pick = Some((c, w));
            }
        }
        let (c, _) = pick?;
        group.push(c);
        let q_g;
        (n_g, step, q_g) = lin.without(&group)?;
        if k >= 2 {
            let (lp, _) = ln_p(k, q_g);
            if best.as_ref().map_or(true, |b| lp < b.0) {
                best = Some((lp, group.clone()));
            }
        }
    }
    let (_, candidate) = best?;
    // every member must add to the group: one that, given the others out,
    // is an ordinary point of the fit (its conditional statistic below the
    // MEMBER_P quantile) leaves it. All are judged against the fit without
    // the whole candidate, so that a weak outlier put back does not lift
    // σ̂ for the next (one at a time, a member just past the quantile
    // returned and took the others with it).
    let k = candidate.len();
    let (_, _, q) = lin.without(&candidate)?;
    let d2 = (nu - d * k) as f64;
    let rest = lin.rss - q;
    let mut positions = Vec::with_capacity(k);
    for g in 0..k {
        let mut others = candidate.clone();
        others.remove(g);
        let (_, _, q_others) = lin.without(&others)?;
        let f = f_ratio(q - q_others, d as f64, rest, d2);
        if f_survival(d as f64, d2, f) <= MEMBER_P {
            positions.push(candidate[g]);
        }
    }
    if positions.len() < 2 {
        return None;
    }
    let k = positions.len();
    let (_, _, q) = lin.without(&positions)?;
    let (lp, statistic) = ln_p(k, q);
    if lp >= alpha.ln() {
        return None;
    }
    let level = (alpha.ln() - (ln_binomial(m, k) + sizes.ln())).exp();
    let cut = f_upper_quantile((d * k) as f64, (nu - d * k) as f64, level);
    let mut members: Vec<usize> = positions.iter().map(|&p| set[p]).collect();
    members.sort_unstable();
    Some(GroupTest {
        members,
        among: m,
        statistic,
        cut,
    })
}
