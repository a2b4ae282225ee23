//! The model check of an estimate made with a declared noise (API "Model
//! check"): is the fit consistent with that noise, and if not, which
//! structure do its residuals show?
//!
//! # The χ² test
//!
//! With residuals whitened by their predicted noise (`r̃ = W r`, `WᵀW =
//! C⁻¹`, as the weighted fit uses them) and `p` parameters estimated from
//! `m` scalar residuals, a correct model gives `χ² = ‖r̃‖²` distributed as
//! χ² with `dof = m − p` degrees of freedom (to first order in the noise).
//! The upper-tail p-value is the regularised upper incomplete gamma
//! function, `p = Q(dof/2, χ²/2)` ([`upper_gamma`]): a series for the lower
//! function `P = 1 − Q` when `x < a + 1`, the continued fraction of `Q`
//! (modified Lentz) otherwise, both in logarithms so that tail values
//! down to 1e-300 and below keep their relative precision ([`ln_upper_gamma`]).
//!
//! # The pattern of a failing fit (score tests)
//!
//! A candidate cause `c` is, to first order, a set of extra columns `A_c`
//! (whitened, like
//! the Jacobian `J̃` of the fitted parameters): the first-order change of
//! the predictions that the unmodelled effect would make (radial
//! distortion terms, a flat port's refraction, a configuration-dependent
//! offset). Adding them to the fit would lower χ² by the squared norm of
//! the projection of `r̃` onto the part of their span that `J̃` cannot
//! already produce,
//!
//! ```text
//! A⊥ = (I − Q Qᵀ) A_c  (Q an orthonormal basis of J̃),   Δχ²_c = ‖U_cᵀ r̃‖²
//! ```
//!
//! (`U_c` an orthonormal basis of `A⊥`): the score (Lagrange multiplier)
//! statistic of the extended model, χ² with `k_c = rank A⊥` dof under the
//! null. (By Frisch–Waugh–Lovell the coefficients of that projected fit
//! are those of the joint fit of `[J̃, A_c]`; a candidate whose effect has a
//! known sign is fitted with non-negative coefficients, and its p-value
//! taken from χ² on all its columns, a conservative bound.) An effect too
//! large for the first order (a window into water changes the image by a
//! third) comes instead as the drop of χ² of a refit with the effect in
//! the model, a likelihood ratio ([`Evidence::Refit`]). Of the candidates that are themselves significant, the one with
//! the largest `Δχ²_c − 2 k_c` (the least χ² left, its extra dof counted as
//! Akaike's criterion counts parameters) names the likely cause when it
//! explains at least [`MIN_EXPLAINED`] of χ²; otherwise the pattern is
//! `none` and the reason says that no structure was found (noise larger
//! than declared, or outliers). A runner-up that also explains most of χ²
//! is named in the reason.

use nalgebra::{DMatrix, DVector};

use crate::core::error::{Error, Result};

/// The structures a failing fit's residuals may show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// No structure (or the fit passes).
    None,
    /// Growing with the image radius: unmodelled (or wrong) distortion.
    Radial,
    /// Growing with the angle to a port's normal: an unmodelled or
    /// mis-modelled flat port.
    Port,
    /// Following the robot's configuration: kinematic error, a wrong
    /// marker or tool offset.
    PoseDependent,
}

impl Pattern {
    /// The API's name: `none`, `radial`, `port`, `pose-dependent`.
    pub fn as_str(self) -> &'static str {
        match self {
            Pattern::None => "none",
            Pattern::Radial => "radial",
            Pattern::Port => "port",
            Pattern::PoseDependent => "pose-dependent",
        }
    }
}

/// The evidence for a candidate cause.
#[derive(Debug, Clone)]
pub enum Evidence {
    /// Extra whitened columns, one row per scalar residual: the linear
    /// score test. With `nonnegative` the effect's coefficients on them
    /// are physically non-negative and the candidate is fitted by
    /// non-negative least squares.
    Columns {
        columns: DMatrix<f64>,
        nonnegative: bool,
    },
    /// The drop of χ² when the fit is redone with the candidate's effect
    /// in the model (a likelihood ratio, for effects too large for the
    /// first order), and the number of parameters or choices it adds.
    Refit { delta_chi2: f64, dof: usize },
}

/// A candidate cause: its pattern, its evidence and the words for the
/// reason.
#[derive(Debug, Clone)]
pub struct Candidate {
    pub pattern: Pattern,
    pub evidence: Evidence,
    /// What the evidence is (e.g. "radial terms r³, r⁵, r⁷ about the
    /// principal point").
    pub what: String,
    /// The cause and what to do (e.g. "unmodelled lens distortion: give
    /// the lens' coefficients or refine \"distortion\"").
    pub cause: String,
}

/// How much of χ² a candidate explains (its score test).
#[derive(Debug, Clone, PartialEq)]
pub struct Explained {
    pub pattern: Pattern,
    /// `Δχ²`, the drop of χ² the candidate's terms would give.
    pub delta_chi2: f64,
    /// The rank of its columns beyond the fitted ones.
    pub dof: usize,
    /// Upper-tail p-value of `Δχ²` on `dof`.
    pub p_value: f64,
    /// `Δχ² / χ²`.
    pub fraction: f64,
}

/// The verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCheck {
    /// `Σ r̃²` of the whitened residuals.
    pub chi2: f64,
    /// Scalar residuals minus estimated parameters.
    pub dof: usize,
    /// `Q(dof/2, χ²/2)`.
    pub p_value: f64,
    /// `ln p` (finite where `p` underflows to 0).
    pub ln_p_value: f64,
    /// The significance level the test was run at.
    pub significance: f64,
    /// `p ≥ significance`.
    pub passed: bool,
    pub pattern: Pattern,
    pub reason: String,
    /// Every candidate's score test, in the order given.
    pub candidates: Vec<Explained>,
}

/// A candidate names the cause when it explains at least this fraction of
/// χ².
pub const MIN_EXPLAINED: f64 = 0.5;

/// The default significance of the test (API `min_model_p`).
pub const DEFAULT_SIGNIFICANCE: f64 = 0.001;

/// `ln Γ(a)` for `a > 0` (Lanczos, g = 7, 9 terms; relative error ~1e-15).
pub fn ln_gamma(a: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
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
    if a < 0.5 {
        // reflection
        let pi = std::f64::consts::PI;
        return (pi / (pi * a).sin()).ln() - ln_gamma(1.0 - a);
    }
    let x = a - 1.0;
    let mut s = C[0];
    for (k, c) in C.iter().enumerate().skip(1) {
        s += c / (x + k as f64);
    }
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

/// Iterations of the series and the continued fraction at most (enough for
/// `a` up to ~1e6).
const GAMMA_ITERATIONS: usize = 100_000;

/// `ln Q(a, x)`, the logarithm of the regularised upper incomplete gamma
/// function, `a > 0`, `x ≥ 0`.
pub fn ln_upper_gamma(a: f64, x: f64) -> Result<f64> {
    if !(a > 0.0 && a.is_finite() && x >= 0.0) {
        return Err(Error::invalid(
            "upper_gamma",
            format!("needs a > 0 and x >= 0 (a = {a}, x = {x})"),
        ));
    }
    if x == 0.0 {
        return Ok(0.0);
    }
    if x == f64::INFINITY {
        return Ok(f64::NEG_INFINITY);
    }
    let ln_front = ln_prefactor(a, x);
    let eps = f64::EPSILON;
    if x < a + 1.0 {
        // P = prefactor · Σ xⁿ / (a (a+1) … (a+n)); Q = 1 − P
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut ap = a;
        for _ in 0..GAMMA_ITERATIONS {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * eps {
                let p = (ln_front + sum.ln()).exp();
                return Ok((-p).ln_1p());
            }
        }
        Err(not_converged(a, x))
    } else {
        // Q = prefactor / (x + 1 − a − 1(1 − a)/(x + 3 − a − 2(2 − a)/(…)))
        let tiny = f64::MIN_POSITIVE / eps;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..GAMMA_ITERATIONS {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < eps {
                return Ok(ln_front + h.ln());
            }
        }
        Err(not_converged(a, x))
    }
}

/// `ln(e^{−x} x^a / Γ(a))`. For `a ≥ 10` through Stirling's series,
/// `a (ln(1 + t) − t) + ½ ln(a / 2π) − s(a)`, `t = x/a − 1`,
/// `s(a) = 1/(12a) − 1/(360a³) + 1/(1260a⁵) − 1/(1680a⁷)`, which avoids
/// the cancellation of `a ln x − x − ln Γ(a)` (terms of size `a ln a`).
fn ln_prefactor(a: f64, x: f64) -> f64 {
    if a < 10.0 {
        return -x + a * x.ln() - ln_gamma(a);
    }
    let t = (x - a) / a;
    // ln(1 + t) − t, by its series where |t| is small
    let l = if t.abs() < 0.1 {
        let mut term = t;
        let mut sum = 0.0;
        for k in 2..40 {
            term *= -t;
            let add = term / k as f64;
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum
    } else {
        t.ln_1p() - t
    };
    let a2 = a * a;
    let s = (1.0 / 12.0 - (1.0 / 360.0 - (1.0 / 1260.0 - 1.0 / (1680.0 * a2)) / a2) / a2) / a;
    a * l + 0.5 * (a / (2.0 * std::f64::consts::PI)).ln() - s
}

fn not_converged(a: f64, x: f64) -> Error {
    Error::NotConverged {
        iterations: GAMMA_ITERATIONS,
        residual: x - a,
        tolerance: f64::EPSILON,
    }
}

/// `Q(a, x)`.
pub fn upper_gamma(a: f64, x: f64) -> Result<f64> {
    Ok(ln_upper_gamma(a, x)?.exp())
}

/// Upper-tail probability of χ² with `dof` degrees of freedom.
pub fn chi2_sf(chi2: f64, dof: usize) -> Result<f64> {
    if dof == 0 {
        return Err(Error::invalid("dof", "must be > 0"));
    }
    upper_gamma(dof as f64 / 2.0, chi2 / 2.0)
}

/// An orthonormal basis (columns) of the span of `a`, rank by the
/// singular values above `1e-10` of the largest.
fn basis(a: &DMatrix<f64>) -> DMatrix<f64> {
    if a.ncols() == 0 || a.nrows() == 0 {
        return DMatrix::zeros(a.nrows(), 0);
    }
    let svd = a.clone().svd(true, false);
    let u = svd.u.expect("u was asked for");
    let smax = svd.singular_values.max();
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&k| smax > 0.0 && svd.singular_values[k] > 1e-10 * smax)
        .collect();
    DMatrix::from_fn(a.nrows(), keep.len(), |i, j| u[(i, keep[j])])
}

/// The χ² test and the pattern of its residuals. `residuals` and
/// `jacobian` are whitened (the fitted parameters' columns); `dof` is
/// `residuals.len() − jacobian.ncols()` unless given.
pub fn check(
    residuals: &DVector<f64>,
    jacobian: &DMatrix<f64>,
    candidates: &[Candidate],
    significance: f64,
) -> Result<ModelCheck> {
    if !(significance > 0.0 && significance < 1.0) {
        return Err(Error::invalid(
            "significance",
            "must be a probability in (0, 1)",
        ));
    }
    let m = residuals.len();
    let p = jacobian.ncols();
    if jacobian.nrows() != m {
        return Err(Error::invalid(
            "jacobian",
            format!("has {} rows for {m} residuals", jacobian.nrows()),
        ));
    }
    if m <= p {
        return Err(Error::too_few(
            format!("the model check needs more scalar residuals ({m}) than parameters ({p})"),
            m,
            p + 1,
        ));
    }
    if !residuals.iter().all(|v| v.is_finite()) || !jacobian.iter().all(|v| v.is_finite()) {
        return Err(Error::invalid("residuals", "must be finite"));
    }
    let dof = m - p;
    let chi2 = residuals.norm_squared();
    let ln_p = ln_upper_gamma(dof as f64 / 2.0, chi2 / 2.0)?;
    let p_value = ln_p.exp();
    let passed = p_value >= significance;
    let q = basis(jacobian);
    // the residual part that no change of the fitted parameters produces
    let r_perp = residuals - &q * (q.transpose() * residuals);
    let mut explained = Vec::with_capacity(candidates.len());
    for c in candidates {
        let (delta, k) = match &c.evidence {
            Evidence::Refit { delta_chi2, dof } => (delta_chi2.max(0.0), *dof),
            Evidence::Columns {
                columns,
                nonnegative,
            } => {
                if columns.nrows() != m {
                    return Err(Error::invalid(
                        "candidates",
                        format!("{}: {} rows for {m} residuals", c.what, columns.nrows()),
                    ));
                }
                let a_perp = columns - &q * (q.transpose() * columns);
                // drop columns J̃ already spans (relative to their own size)
                let size = columns.norm().max(f64::MIN_POSITIVE);
                let u = if a_perp.norm() <= 1e-9 * size {
                    DMatrix::zeros(m, 0)
                } else {
                    basis(&a_perp)
                };
                if u.ncols() == 0 {
                    (0.0, 0)
                } else if *nonnegative {
                    (nonnegative_fit(&a_perp, &r_perp), columns.ncols())
                } else {
                    ((u.transpose() * &r_perp).norm_squared(), u.ncols())
                }
            }
        };
        let pc = if k > 0 {
            upper_gamma(k as f64 / 2.0, delta / 2.0)?
        } else {
            1.0
        };
        explained.push(Explained {
            pattern: c.pattern,
            delta_chi2: delta,
            dof: k,
            p_value: pc,
            fraction: if chi2 > 0.0 { delta / chi2 } else { 0.0 },
        });
    }
    let head = format!(
        "χ² = {} on {dof} dof (p = {})",
        short(chi2),
        p_text(p_value, ln_p)
    );
    let (pattern, reason) = if passed {
        (
            Pattern::None,
            format!(
                "{head} ≥ {significance}: the residuals are consistent with the declared noise"
            ),
        )
    } else {
        // the candidate that leaves the least χ², its dof counted as
        // Akaike's criterion counts parameters (Δχ² − 2k)
        let score = |i: usize| explained[i].delta_chi2 - 2.0 * explained[i].dof as f64;
        let mut order: Vec<usize> = (0..explained.len())
            .filter(|&i| explained[i].dof > 0 && explained[i].p_value < significance)
            .collect();
        order.sort_by(|&a, &b| score(b).total_cmp(&score(a)));
        let best = order.first().copied();
        match best {
            Some(i) if explained[i].fraction >= MIN_EXPLAINED => {
                let runner_up = order
                    .get(1)
                    .filter(|&&k| explained[k].fraction >= MIN_EXPLAINED)
                    .map(|&k| {
                        format!(
                            "; next, {}: {:.1}%",
                            candidates[k].what,
                            100.0 * explained[k].fraction
                        )
                    })
                    .unwrap_or_default();
                (
                    candidates[i].pattern,
                    format!(
                        "{head} < {significance}: the residuals are not the declared noise. Best explanation, {}: {:.1}% of χ² (Δχ² = {} on {} dof){runner_up}. {}",
                        candidates[i].what,
                        100.0 * explained[i].fraction,
                        short(explained[i].delta_chi2),
                        explained[i].dof,
                        candidates[i].cause
                    ),
                )
            }
            other => {
                let best_text = match other {
                    Some(i) => format!(
                        " (the best, {}, accounts for {:.0}% of χ²)",
                        candidates[i].what,
                        100.0 * explained[i].fraction
                    ),
                    None => String::new(),
                };
                (
                    Pattern::None,
                    format!(
                        "{head} < {significance}: the residuals are not the declared noise, and no modelled structure explains them{best_text}: the noise may be larger than declared, or some observations are outliers"
                    ),
                )
            }
        }
    };
    Ok(ModelCheck {
        chi2,
        dof,
        p_value,
        ln_p_value: ln_p,
        significance,
        passed,
        pattern,
        reason,
        candidates: explained,
    })
}

/// The largest `‖A c‖²` over `c ≥ 0` with `A c` the least-squares fit of
/// `r` on a subset of the columns (every subset tried: the candidates have
/// a few columns), i.e. the drop of `‖r − A c‖²` by non-negative least
/// squares.
fn nonnegative_fit(a: &DMatrix<f64>, r: &DVector<f64>) -> f64 {
    let k = a.ncols().min(8);
    let mut best = 0.0f64;
    for mask in 1u32..(1 << k) {
        let cols: Vec<usize> = (0..k).filter(|j| mask & (1 << j) != 0).collect();
        let sub = DMatrix::from_fn(a.nrows(), cols.len(), |i, j| a[(i, cols[j])]);
        let ata = sub.transpose() * &sub;
        let atr = sub.transpose() * r;
        let Some(ch) = ata.cholesky() else {
            continue;
        };
        let c = ch.solve(&atr);
        if c.iter().all(|v| *v >= 0.0) {
            best = best.max(c.dot(&atr));
        }
    }
    best
}

fn short(x: f64) -> String {
    if x.abs() >= 1e5 || (x != 0.0 && x.abs() < 1e-3) {
        format!("{x:.3e}")
    } else {
        format!("{x:.2}")
    }
}

fn p_text(p: f64, ln_p: f64) -> String {
    if p > 0.0 {
        format!("{p:.3e}")
    } else {
        format!("e^{ln_p:.1}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vectors() -> serde_json::Value {
        let path = format!(
            "{}/tests/data/camera/gamma.json",
            env!("CARGO_MANIFEST_DIR")
        );
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    #[test]
    fn upper_gamma_matches_mpmath_and_scipy_in_both_tails() {
        let v = vectors();
        let mut n = 0;
        for c in v["cases"]["gammaincc"].as_array().unwrap() {
            let (a, x) = (c["a"].as_f64().unwrap(), c["x"].as_f64().unwrap());
            // the reference is mpmath's (40 digits); scipy's beside it
            let q = c["q"].as_f64().unwrap();
            let got = upper_gamma(a, x).unwrap();
            if q > 1e-300 {
                assert!(
                    (got - q).abs() <= 1e-12 * q,
                    "Q({a}, {x}) = {got}, mpmath {q}"
                );
                let qs = c["q_scipy"].as_f64().unwrap();
                assert!(
                    (got - qs).abs() <= 1e-10 * q,
                    "Q({a}, {x}) = {got}, scipy {qs}"
                );
            }
            if let Some(lq) = c["log_q"].as_f64() {
                let got = ln_upper_gamma(a, x).unwrap();
                assert!(
                    (got - lq).abs() <= 1e-11 * (1.0 + lq.abs()),
                    "{got} vs {lq}"
                );
            }
            n += 1;
        }
        assert!(n > 100);
        for c in v["cases"]["chi2_sf"].as_array().unwrap() {
            let (x, dof) = (c["chi2"].as_f64().unwrap(), c["dof"].as_u64().unwrap());
            let p = c["p"].as_f64().unwrap();
            let got = chi2_sf(x, dof as usize).unwrap();
            if p > 1e-300 {
                assert!((got - p).abs() <= 1e-12 * p, "{x} {dof}: {got} vs {p}");
                let ps = c["p_scipy"].as_f64().unwrap();
                assert!(
                    (got - ps).abs() <= 1e-10 * p,
                    "{x} {dof}: {got} vs scipy {ps}"
                );
            }
            let lp = c["log_p"].as_f64().unwrap();
            let got = ln_upper_gamma(dof as f64 / 2.0, x / 2.0).unwrap();
            assert!(
                (got - lp).abs() <= 1e-11 * (1.0 + lp.abs()),
                "{got} vs {lp}"
            );
        }
    }

    #[test]
    fn bad_arguments_are_errors() {
        assert!(upper_gamma(0.0, 1.0).is_err());
        assert!(upper_gamma(1.0, -1.0).is_err());
        assert!(upper_gamma(1.0, f64::NAN).is_err());
        assert_eq!(upper_gamma(2.0, 0.0).unwrap(), 1.0);
        assert!(chi2_sf(1.0, 0).is_err());
    }

    #[test]
    fn a_candidate_that_made_the_residuals_is_named_and_one_the_fit_spans_is_not() {
        // 40 residuals, a fitted column of ones, noise plus a linear trend
        let m = 40;
        let mut r = DVector::from_fn(m, |i, _| ((i * 7919) % 13) as f64 / 13.0 - 0.5);
        let j = DMatrix::from_element(m, 1, 1.0);
        let trend = DMatrix::from_fn(m, 1, |i, _| i as f64 / m as f64);
        r += trend.column(0) * 30.0;
        let r = &r - DVector::from_element(m, r.mean());
        let cands = [
            Candidate {
                pattern: Pattern::Radial,
                evidence: Evidence::Columns {
                    columns: trend.clone(),
                    nonnegative: false,
                },
                what: "a trend".into(),
                cause: "the trend".into(),
            },
            Candidate {
                pattern: Pattern::Port,
                evidence: Evidence::Columns {
                    columns: j.clone() * 2.0,
                    nonnegative: false,
                },
                what: "a constant".into(),
                cause: "nothing".into(),
            },
        ];
        let c = check(&r, &j, &cands, 0.001).unwrap();
        assert!(!c.passed);
        assert_eq!(c.pattern, Pattern::Radial, "{}", c.reason);
        assert!(c.candidates[0].fraction > 0.9);
        assert_eq!(c.candidates[1].dof, 0);
        assert!(c.reason.contains("the trend"), "{}", c.reason);
        // the same trend with the sign a non-negative candidate forbids
        let r2 = -&r;
        let signed = [Candidate {
            evidence: Evidence::Columns {
                columns: trend.clone(),
                nonnegative: true,
            },
            ..cands[0].clone()
        }];
        let c = check(&r2, &j, &signed, 0.001).unwrap();
        assert!(c.candidates[0].fraction < 1e-12, "{:?}", c.candidates);
        assert_eq!(c.pattern, Pattern::None);
        let c = check(&r, &j, &signed, 0.001).unwrap();
        assert_eq!(c.pattern, Pattern::Radial);
        // a refit's likelihood ratio counts as given
        let refit = [Candidate {
            evidence: Evidence::Refit {
                delta_chi2: 0.9 * r.norm_squared(),
                dof: 1,
            },
            pattern: Pattern::Port,
            ..cands[1].clone()
        }];
        let c = check(&r, &j, &refit, 0.001).unwrap();
        assert_eq!(c.pattern, Pattern::Port);
        assert!((c.candidates[0].fraction - 0.9).abs() < 1e-12);
    }
}
