//! Which parameters the data can separate: the SVD of the column-scaled
//! identification Jacobian (Borm & Menq 1991; Hollerbach & Wampler 1996).
//!
//! With `J` (3N x p) the identification Jacobian over the candidate
//! parameters and `D = diag(1/‖J_j‖)`, the scaled `J_s = J D` has unit
//! columns, so a unit change of scaled parameter j alone moves the stacked
//! predictions by 1 mm (Euclidean norm over the 3N coordinates), whatever
//! its unit. A right singular vector `v_k` of `J_s` with singular value
//! `σ_k` is a combination of parameters that moves the predictions by only
//! `σ_k` per unit; with instrument noise σ (mm per coordinate) least
//! squares determines its coefficient to `σ / σ_k`.
//!
//! A direction is *unidentifiable* when `σ_k ≤ τ`,
//!
//! ```text
//! τ = max(ε_r σ_1,  σ / (r_mm √(3N)))
//! ```
//!
//! - `ε_r` = [`ROUNDING_TOLERANCE`]: the combination has no effect at all
//!   to working precision (a redundancy of the model's structure, or of
//!   configurations that never move some joint);
//! - the noise term: the data leave the combination uncertain (1σ) by more
//!   than a change that, applied to any one of its members alone, would
//!   move the tool by [`RESOLUTION_MM`] RMS over the samples
//!   (`r_mm √(3N)` in scaled units). It falls with the noise and with the
//!   number of samples; without noise it is 0.
//!
//! Each unidentifiable direction drops one parameter. The candidates are
//! tried in a fixed preference order (most droppable first, see
//! [`super::drop_order`]); a candidate is dropped when its row of the null
//! basis `V_0` (the `v_k` under τ) is independent of the rows already
//! dropped, until as many are dropped as there are directions. Then the
//! remaining columns have full rank: a null vector of theirs would be a
//! combination `V_0 c` vanishing on the dropped rows, whose block of `V_0`
//! is nonsingular, so `c = 0`. For each dropped parameter j the reason
//! names the kept parameters of the combination `n = V_0 c` with `n_j = 1`
//! and `n = 0` on the other dropped ones: what it trades against.

use nalgebra::{DMatrix, DVector};

/// Singular values below this fraction of the largest are zero to
/// working precision (the model's or the configurations' redundancies).
pub const ROUNDING_TOLERANCE: f64 = 1e-9;

/// The noise term of the tolerance (module doc): a combination determined
/// more loosely than a change moving the tool this far (mm RMS over the
/// samples) through one of its members alone is not identified.
pub const RESOLUTION_MM: f64 = 0.1;

/// Rows of `V_0` whose part independent of the rows already dropped is at
/// least this long are dropped in preference order; if that finds too few,
/// the longest remaining rows are taken.
const ROW_THRESHOLD: f64 = 0.05;

/// One dropped candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Dropped {
    /// Index into the candidates.
    pub index: usize,
    /// Kept candidates of its combination with their weights in scaled
    /// units (its own weight 1), largest first.
    pub partners: Vec<(usize, f64)>,
    /// `‖J_s n‖ / (‖n‖ σ_1)`: how much the combination moves the
    /// predictions, relative to the best determined direction.
    pub relative_effect: f64,
    /// Whether it is a redundancy to working precision (no effect at all),
    /// rather than one under the noise term.
    pub exact: bool,
}

/// The outcome of [`analyse`].
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    /// Candidates kept, ascending.
    pub identified: Vec<usize>,
    /// Candidates dropped, in the order they were chosen.
    pub dropped: Vec<Dropped>,
    /// Singular values of the scaled Jacobian over the candidates with an
    /// effect, descending, relative to the largest.
    pub relative_singular_values: Vec<f64>,
    /// The tolerance τ relative to σ_1.
    pub relative_tolerance: f64,
}

/// Column norms of `j`.
pub fn column_norms(j: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_iterator(j.ncols(), j.column_iter().map(|c| c.norm()))
}

/// Singular values (descending) and right singular vectors (columns of
/// `V`, same order) of a tall matrix, through its QR factor: the same
/// values as the SVD of `a` (Householder QR is backward stable), on a
/// p x p matrix.
pub fn right_svd(a: &DMatrix<f64>) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let p = a.ncols();
    let r = if a.nrows() > p {
        a.clone().qr().r()
    } else {
        a.clone()
    };
    let svd = nalgebra::linalg::SVD::try_new(r, false, true, f64::EPSILON, 1000)?;
    let vt = svd.v_t?;
    let s = svd.singular_values;
    let mut order: Vec<usize> = (0..s.len()).collect();
    order.sort_by(|&x, &y| s[y].total_cmp(&s[x]));
    let values = DVector::from_iterator(s.len(), order.iter().map(|&k| s[k]));
    let mut v = DMatrix::zeros(p, s.len());
    for (c, &k) in order.iter().enumerate() {
        v.set_column(c, &vt.row(k).transpose());
    }
    Some((values, v))
}

/// The identifiability analysis of the candidates (the columns of `j`):
/// `noise_term` is `σ / (r_mm √(3N))` in scaled units (0 without noise),
/// `preference` the candidate indices, most droppable first (all of them).
pub fn analyse(j: &DMatrix<f64>, noise_term: f64, preference: &[usize]) -> Option<Analysis> {
    let p = j.ncols();
    let norms = column_norms(j);
    let max_norm = norms.max();
    // candidates without any effect are dropped first, alone
    let mut dropped: Vec<Dropped> = Vec::new();
    let effective: Vec<usize> = (0..p)
        .filter(|&c| {
            let none = norms[c].is_nan() || norms[c] <= 1e-12 * max_norm;
            if none {
                dropped.push(Dropped {
                    index: c,
                    partners: Vec::new(),
                    relative_effect: 0.0,
                    exact: true,
                });
            }
            !none
        })
        .collect();
    if effective.is_empty() {
        return Some(Analysis {
            identified: Vec::new(),
            dropped,
            relative_singular_values: Vec::new(),
            relative_tolerance: 1.0,
        });
    }
    let mut js = DMatrix::zeros(j.nrows(), effective.len());
    for (k, &c) in effective.iter().enumerate() {
        js.set_column(k, &(j.column(c) / norms[c]));
    }
    let (s, v) = right_svd(&js)?;
    let s1 = s[0];
    let tol = (ROUNDING_TOLERANCE * s1).max(noise_term);
    let null: Vec<usize> = (0..s.len()).filter(|&k| s[k] <= tol).collect();
    // a tall J with fewer rows than columns has p - rows zero values the
    // SVD of R does not list
    let missing = effective.len().saturating_sub(s.len());
    let pe = effective.len();
    let mut v0 = DMatrix::zeros(pe, null.len() + missing);
    for (c, &k) in null.iter().enumerate() {
        v0.set_column(c, &v.column(k));
    }
    if missing > 0 {
        // complete the basis: the orthogonal complement of V's columns
        let basis = complement(&v, missing);
        for c in 0..missing {
            v0.set_column(null.len() + c, &basis.column(c));
        }
    }
    let r = v0.ncols();
    let pref: Vec<usize> = preference
        .iter()
        .filter_map(|c| effective.iter().position(|e| e == c))
        .collect();
    let chosen = choose_rows(&v0, &pref, r);
    // combinations: V0 c with n_j = 1 and n = 0 on the other chosen rows
    let mut block = DMatrix::zeros(r, r);
    for (a, &row) in chosen.iter().enumerate() {
        block.set_row(a, &v0.row(row));
    }
    let lu = block.lu();
    for (a, &row) in chosen.iter().enumerate() {
        let mut e = DVector::zeros(r);
        e[a] = 1.0;
        let c = lu.solve(&e).unwrap_or_else(|| DVector::zeros(r));
        let n = &v0 * c;
        let nmax = n.amax().max(f64::MIN_POSITIVE);
        let mut partners: Vec<(usize, f64)> = (0..pe)
            .filter(|k| !chosen.contains(k) && n[*k].abs() > 1e-4 * nmax)
            .map(|k| (effective[k], n[k] / n[row]))
            .collect();
        partners.sort_by(|x, y| y.1.abs().total_cmp(&x.1.abs()));
        let effect = (&js * &n).norm() / (n.norm() * s1);
        dropped.push(Dropped {
            index: effective[row],
            partners,
            relative_effect: effect,
            exact: effect <= 10.0 * ROUNDING_TOLERANCE,
        });
    }
    let gone: Vec<usize> = dropped.iter().map(|d| d.index).collect();
    Some(Analysis {
        identified: (0..p).filter(|c| !gone.contains(c)).collect(),
        dropped,
        relative_singular_values: s.iter().map(|x| x / s1).collect(),
        relative_tolerance: tol / s1,
    })
}

/// `count` orthonormal columns orthogonal to the columns of `v`.
fn complement(v: &DMatrix<f64>, count: usize) -> DMatrix<f64> {
    let p = v.nrows();
    let mut out: Vec<DVector<f64>> = Vec::new();
    for e in 0..p {
        if out.len() == count {
            break;
        }
        let mut x = DVector::zeros(p);
        x[e] = 1.0;
        for _ in 0..2 {
            for c in v.column_iter() {
                let d = c.dot(&x);
                x -= c * d;
            }
            for b in &out {
                let d = b.dot(&x);
                x -= b * d;
            }
        }
        let nx = x.norm();
        if nx > 1e-6 {
            out.push(x / nx);
        }
    }
    DMatrix::from_columns(&out)
}

/// `r` rows of `v0` (p x r) forming a nonsingular block: in `pref` order
/// those with an independent part of at least [`ROW_THRESHOLD`], then the
/// longest independent parts.
fn choose_rows(v0: &DMatrix<f64>, pref: &[usize], r: usize) -> Vec<usize> {
    let mut chosen: Vec<usize> = Vec::new();
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let residual = |row: usize, basis: &[DVector<f64>]| {
        let mut x = v0.row(row).transpose();
        for _ in 0..2 {
            for b in basis {
                let d = b.dot(&x);
                x -= b * d;
            }
        }
        x
    };
    for &row in pref {
        if chosen.len() == r {
            break;
        }
        let x = residual(row, &basis);
        let n = x.norm();
        if n >= ROW_THRESHOLD {
            chosen.push(row);
            basis.push(x / n);
        }
    }
    while chosen.len() < r {
        let best = pref
            .iter()
            .copied()
            .filter(|row| !chosen.contains(row))
            .map(|row| (row, residual(row, &basis)))
            .max_by(|a, b| a.1.norm().total_cmp(&b.1.norm()));
        let Some((row, x)) = best else { break };
        let n = x.norm();
        if n <= 1e-12 {
            break;
        }
        chosen.push(row);
        basis.push(x / n);
    }
    chosen
}
