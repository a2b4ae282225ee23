//! The model check of a robot or tool calibration made with a declared
//! instrument noise (API v1.2 "Model check"): is the fit consistent with
//! that noise, and if not, do its residuals follow the robot's
//! configuration?
//!
//! # The χ² test
//!
//! With σ the declared noise of each coordinate (mm), the whitened
//! residuals `r̃ = r / σ` of a correct model give `χ² = ‖r̃‖²`, distributed
//! (to first order in the noise) as χ² with `dof = m − p` degrees of
//! freedom (`m` scalar residuals, `p` fitted parameters). Its upper-tail
//! p-value is the regularised upper incomplete gamma function
//! `Q(dof/2, χ²/2)` ([`chi2_sf`]): the series of the lower function
//! `P = 1 − Q` for `x < a + 1`, the continued fraction of `Q` (modified
//! Lentz) otherwise, both with the prefactor `e^{−x} x^a / Γ(a)` in
//! logarithms so that tails far below 1e-100 keep their relative
//! precision ([`ln_chi2_sf`]); Γ by Lanczos' approximation ([`ln_gamma`]).
//!
//! # Pose-dependent residuals (a score test)
//!
//! A kinematic error the model does not hold moves the tool as a function
//! of the configuration. The candidates are, for every joint j, a reading
//! error `δq_j = c₀ + c₁ q_j + c₂ sin q_j + c₃ cos q_j` (a zero error, a
//! gain error, a once-per-turn transmission error; for a prismatic joint
//! the first two): each term moves sample i by `f(q_ij) ∂m̂_i/∂q_j`, one
//! column `A_c` (whitened like the Jacobian `J̃` of the fitted parameters).
//! Adding them to the fit would lower χ² by the squared norm of the
//! projection of `r̃` onto the part of their span `J̃` cannot produce,
//!
//! ```text
//! A⊥ = (I − Q Qᵀ) A    (Q an orthonormal basis of J̃),   Δχ² = ‖U₊ᵀ r̃‖²
//! ```
//!
//! (`U₊` the left singular vectors of `A⊥` above a rank tolerance): the
//! score statistic of the extended model, χ² with `k = rank A⊥` dof under
//! the null. The pattern is `pose-dependent` when the fit fails the test
//! at the session's level, the candidates are significant at that level
//! and they explain at least [`MIN_EXPLAINED`] of the excess `χ² − dof`
//! (noise merely larger than declared, or outliers, spread over every
//! direction and leave it unexplained: the pattern is then `none`, and
//! the reason says so). The joints whose own columns explain most are
//! named. For the tool point from touches (method `tcp`) the candidates
//! are the joints' zero errors alone (`δq_j` constant), the classic cause
//! of touches that disagree, since a few touches leave little room for
//! more.
//!
//! Units: mm and rad.

use nalgebra::{DMatrix, DVector, Matrix3xX, Matrix6xX, Vector3};

use super::{Estimate, Sample};
use crate::core::calib::tcp::TcpEstimate;
use crate::core::chain::{Chain, JointKind};
use crate::core::error::{Error, Result};
use crate::core::pose::Pose;

/// The share of the excess `χ² − dof` the configuration-dependent
/// candidates must explain (beyond their own dof) to name the pattern.
pub const MIN_EXPLAINED: f64 = 0.5;

/// Relative rank tolerance of the projected candidate columns: a column
/// direction whose singular value is below this fraction of the largest
/// candidate column norm is what `J̃` already produces.
pub const CANDIDATE_RANK_TOLERANCE: f64 = 1e-8;

/// The structure a failing fit's residuals show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// None found (or the fit passes).
    None,
    /// They follow the robot's configuration: kinematic error.
    PoseDependent,
}

impl Pattern {
    /// The wire name (`none`, `pose-dependent`).
    pub fn as_str(self) -> &'static str {
        match self {
            Pattern::None => "none",
            Pattern::PoseDependent => "pose-dependent",
        }
    }
}

/// What the configuration-dependent candidates explain (the score test).
#[derive(Debug, Clone, PartialEq)]
pub struct Explained {
    /// The drop of χ² a fit with them would give.
    pub delta_chi2: f64,
    /// Their rank beyond what the fitted parameters produce.
    pub columns: usize,
    /// Upper-tail p-value of `delta_chi2` on `columns` dof.
    pub p_value: f64,
    /// Per joint (index, its columns' Δχ² alone), largest first.
    pub joints: Vec<(usize, f64)>,
}

/// The model check of one estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCheck {
    pub chi2: f64,
    pub dof: usize,
    /// Upper-tail p-value of `chi2` on `dof`.
    pub p_value: f64,
    pub pattern: Pattern,
    /// In words: the test, and what the residuals show.
    pub reason: String,
    /// The score test of the configuration-dependent candidates.
    pub explained: Option<Explained>,
}

// ------------------------------------------------------------ χ² tail

/// Lanczos' coefficients (g = 7, n = 9).
const LANCZOS: [f64; 9] = [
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

/// `ln Γ(a)` for `a > 0` (Lanczos, g = 7; relative error near 1e-15).
pub fn ln_gamma(a: f64) -> f64 {
    if a < 0.5 {
        // reflection: Γ(a) Γ(1 − a) = π / sin(πa)
        return (std::f64::consts::PI / (std::f64::consts::PI * a).sin()).ln() - ln_gamma(1.0 - a);
    }
    let x = a - 1.0;
    let mut s = LANCZOS[0];
    for (k, c) in LANCZOS.iter().enumerate().skip(1) {
        s += c / (x + k as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + s.ln()
}

/// `ln Q(a, x)`, the regularised upper incomplete gamma function, for
/// `a > 0`, `x ≥ 0` (module doc).
fn ln_upper_gamma(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let prefactor = -x + a * x.ln() - ln_gamma(a);
    const EPS: f64 = 1e-16;
    const MAX_TERMS: usize = 100_000;
    if x < a + 1.0 {
        // P = e^{−x} x^a / Γ(a + 1) · Σ x^n / ((a + 1) ⋯ (a + n))
        let (mut term, mut sum) = (1.0 / a, 1.0 / a);
        for n in 1..MAX_TERMS {
            term *= x / (a + n as f64);
            sum += term;
            if term.abs() < sum.abs() * EPS {
                break;
            }
        }
        let ln_p = prefactor + sum.ln();
        // Q = 1 − P
        (-ln_p.exp_m1()).ln()
    } else {
        // Q = e^{−x} x^a / Γ(a) · 1 / (x + 1 − a − 1·(1 − a) / (x + 3 − a − ...))
        const TINY: f64 = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..MAX_TERMS {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < TINY {
                d = TINY;
            }
            c = b + an / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < EPS {
                break;
            }
        }
        prefactor + h.ln()
    }
}

/// `ln` of the upper-tail probability of χ² with `dof` degrees of freedom
/// at `chi2` (`−∞` for `dof = 0` and `chi2 > 0`).
pub fn ln_chi2_sf(chi2: f64, dof: usize) -> f64 {
    if chi2.is_nan() {
        return f64::NAN;
    }
    if dof == 0 {
        return if chi2 > 0.0 { f64::NEG_INFINITY } else { 0.0 };
    }
    ln_upper_gamma(dof as f64 / 2.0, chi2.max(0.0) / 2.0)
}

/// The upper-tail probability of χ² with `dof` degrees of freedom at
/// `chi2` (scipy's `chi2.sf`).
pub fn chi2_sf(chi2: f64, dof: usize) -> f64 {
    ln_chi2_sf(chi2, dof).exp()
}

// ------------------------------------------------------------ the score test

/// The score test of `candidates` (m x k, whitened) against the whitened
/// residuals `r` (m) of a fit whose whitened Jacobian is `fitted` (m x p);
/// `groups[c]` is the joint of candidate column c. `None` when the
/// candidates add nothing to `fitted`'s span.
pub fn score_test(
    r: &DVector<f64>,
    fitted: &DMatrix<f64>,
    candidates: &DMatrix<f64>,
    groups: &[usize],
) -> Result<Option<Explained>> {
    let (m, p) = fitted.shape();
    if r.len() != m || candidates.nrows() != m || groups.len() != candidates.ncols() {
        return Err(Error::invalid("candidates", "shapes do not agree"));
    }
    if m <= p {
        return Ok(None);
    }
    let q = fitted.clone().qr().q();
    let project = |a: &DMatrix<f64>| -> DMatrix<f64> {
        let qta = q.transpose() * a;
        a - &q * qta
    };
    // Δχ² of a set of columns, and its rank
    let explain = |a: &DMatrix<f64>| -> (f64, usize) {
        if a.ncols() == 0 {
            return (0.0, 0);
        }
        let scale = a.column_iter().map(|c| c.norm()).fold(0.0, f64::max);
        if scale == 0.0 {
            return (0.0, 0);
        }
        let perp = project(a);
        let svd = perp.svd(true, false);
        let Some(u) = svd.u else { return (0.0, 0) };
        let mut delta = 0.0;
        let mut rank = 0;
        for (k, s) in svd.singular_values.iter().enumerate() {
            if *s > CANDIDATE_RANK_TOLERANCE * scale {
                rank += 1;
                delta += u.column(k).dot(r).powi(2);
            }
        }
        (delta, rank)
    };
    let (delta_chi2, columns) = explain(candidates);
    if columns == 0 {
        return Ok(None);
    }
    let mut joints: Vec<(usize, f64)> = Vec::new();
    let mut seen: Vec<usize> = groups.to_vec();
    seen.sort_unstable();
    seen.dedup();
    for j in seen {
        let cols: Vec<usize> = (0..groups.len()).filter(|&c| groups[c] == j).collect();
        let a = candidates.select_columns(cols.iter());
        let (d, rank) = explain(&a);
        if rank > 0 {
            joints.push((j, d));
        }
    }
    joints.sort_by(|a, b| b.1.total_cmp(&a.1));
    Ok(Some(Explained {
        delta_chi2,
        columns,
        p_value: chi2_sf(delta_chi2, columns),
        joints,
    }))
}

/// The verdict: pattern and reason from the χ² test and the score test at
/// `level`. `what` names the data (`samples`, `touches`), `candidates`
/// what was tried, in words.
fn verdict(
    chi2: f64,
    dof: usize,
    level: f64,
    explained: Option<Explained>,
    what: &str,
    candidates: &str,
) -> ModelCheck {
    let p_value = chi2_sf(chi2, dof);
    let head = format!("χ² {chi2:.1} on {dof} dof, p-value {p_value:.3e}");
    if p_value >= level {
        return ModelCheck {
            chi2,
            dof,
            p_value,
            pattern: Pattern::None,
            reason: format!(
                "{head}: the {what}' residuals are consistent with the given noise (the test \
                 fails below {level:e})"
            ),
            explained,
        };
    }
    let excess = (chi2 - dof as f64).max(0.0);
    let named = |e: &Explained| {
        let top: Vec<String> = e
            .joints
            .iter()
            .filter(|(_, d)| *d >= 0.2 * e.delta_chi2)
            .take(3)
            .map(|(j, d)| format!("joints[{j}] ({d:.1})"))
            .collect();
        if top.is_empty() {
            String::new()
        } else {
            format!("; most of it from {}", top.join(", "))
        }
    };
    let (pattern, reason) = match &explained {
        Some(e)
            if e.p_value < level && e.delta_chi2 - e.columns as f64 >= MIN_EXPLAINED * excess =>
        {
            (
                Pattern::PoseDependent,
                format!(
                    "{head}: the fit fails the test at {level:e}, and the residuals follow the \
                 robot's configuration: {candidates} would lower χ² by {:.1} on {} dof (p-value \
                 {:.3e}){}. The robot has a kinematic error the model does not hold (a joint's \
                 zero, gain or transmission error, compliance, or a parameter not refined)",
                    e.delta_chi2,
                    e.columns,
                    e.p_value,
                    named(e)
                ),
            )
        }
        Some(e) => (
            Pattern::None,
            format!(
                "{head}: the fit fails the test at {level:e}, but the residuals show no \
                 structure: {candidates} would lower χ² by only {:.1} on {} dof of the excess \
                 {excess:.1}; the noise is larger than declared, or some {what} are outliers",
                e.delta_chi2, e.columns
            ),
        ),
        None => (
            Pattern::None,
            format!(
                "{head}: the fit fails the test at {level:e}; the {what} leave no room to test \
                 for structure; the noise is larger than declared, or some {what} are outliers"
            ),
        ),
    };
    ModelCheck {
        chi2,
        dof,
        p_value,
        pattern,
        reason,
        explained,
    }
}

/// `f(q)` of the reading-error terms of one joint (module doc).
fn reading_terms(kind: JointKind, q: f64) -> Vec<f64> {
    match kind {
        JointKind::Revolute => vec![1.0, q, q.sin(), q.cos()],
        JointKind::Prismatic => vec![1.0, q],
    }
}

/// The model check of a robot calibration ([`super::estimate`]) made with
/// the instrument noise σ given: `samples` are the ones it fitted, `level`
/// the p-value below which the fit fails (the session's `min_model_p`).
/// `None` when σ was not given (then χ² says nothing).
pub fn kinematic(
    estimate: &Estimate,
    samples: &[Sample],
    level: f64,
) -> Result<Option<ModelCheck>> {
    if !estimate.sigma_given {
        return Ok(None);
    }
    let sigma = estimate.sigma;
    let robot = &estimate.robot;
    let layout = robot.identification_parameters();
    let cols: Vec<usize> = estimate
        .parameters
        .iter()
        .map(|p| {
            layout
                .iter()
                .position(|x| *x == p.parameter)
                .ok_or_else(|| {
                    Error::invalid(
                        "parameters",
                        format!("{} is not a parameter of the robot", p.name),
                    )
                })
        })
        .collect::<Result<_>>()?;
    let m = 3 * samples.len();
    let mut r = DVector::zeros(m);
    let mut fitted = DMatrix::zeros(m, cols.len());
    let kinds: Vec<JointKind> = robot.joints.iter().map(|j| j.kind).collect();
    let width: usize = kinds.iter().map(|k| reading_terms(*k, 0.0).len()).sum();
    let mut candidates = DMatrix::zeros(m, width);
    let mut groups = Vec::with_capacity(width);
    for (j, k) in kinds.iter().enumerate() {
        groups.extend(std::iter::repeat(j).take(reading_terms(*k, 0.0).len()));
    }
    let mut jac = Matrix3xX::zeros(layout.len());
    for (i, s) in samples.iter().enumerate() {
        robot.check_joints(&format!("samples[{i}].joints"), &s.joints)?;
        let predicted = robot.tool_position_and_identification_jacobian(&s.joints, &mut jac);
        r.rows_mut(3 * i, 3)
            .copy_from(&((predicted - s.position) / sigma));
        for (c, &k) in cols.iter().enumerate() {
            fitted
                .view_mut((3 * i, c), (3, 1))
                .copy_from(&(jac.column(k) / sigma));
        }
        let (_, geometric) = robot.forward_and_jacobian_unchecked(&s.joints);
        let mut c = 0;
        for (j, k) in kinds.iter().enumerate() {
            let v: Vector3<f64> = geometric.fixed_view::<3, 1>(0, j).into_owned();
            for f in reading_terms(*k, s.joints[j]) {
                candidates
                    .view_mut((3 * i, c), (3, 1))
                    .copy_from(&(v * (f / sigma)));
                c += 1;
            }
        }
    }
    let explained = score_test(&r, &fitted, &candidates, &groups)?;
    Ok(Some(verdict(
        estimate.chi2,
        estimate.dof,
        level,
        explained,
        "samples",
        "a zero, gain and once-per-turn reading error of each joint",
    )))
}

/// The model check of a tool point from touches ([`crate::core::calib::tcp`])
/// made with the touch noise σ given: `chain` the session's robot (its
/// tool not applied), `touches` the joint vectors, `level` as in
/// [`kinematic`]. `None` when σ was not given.
pub fn tcp(
    chain: &Chain,
    touches: &[Vec<f64>],
    estimate: &TcpEstimate,
    level: f64,
) -> Result<Option<ModelCheck>> {
    if !estimate.sigma_given {
        return Ok(None);
    }
    let sigma = estimate.sigma;
    let n = touches.len();
    let m = 3 * n;
    if m <= 6 {
        return Ok(None);
    }
    let at_tool = chain.with(
        chain.joints.clone(),
        chain.base_from_link0,
        Pose::new(nalgebra::Matrix3::identity(), estimate.tool_position),
    )?;
    let dof = chain.dof();
    let mut r = DVector::zeros(m);
    let mut fitted = DMatrix::zeros(m, 6);
    let mut candidates = DMatrix::zeros(m, dof);
    let mut jac = Matrix6xX::zeros(dof);
    for (i, q) in touches.iter().enumerate() {
        chain.check_joints(&format!("samples[{i}].joints"), q)?;
        let tool = at_tool.forward_and_jacobian_into(q, &mut jac);
        r.rows_mut(3 * i, 3)
            .copy_from(&((tool.translation - estimate.point) / sigma));
        // d/d[p_t; P] of R_i p_t + o_i − P
        fitted
            .view_mut((3 * i, 0), (3, 3))
            .copy_from(&(tool.rotation / sigma));
        fitted
            .view_mut((3 * i, 3), (3, 3))
            .copy_from(&(-nalgebra::Matrix3::identity() / sigma));
        for j in 0..dof {
            candidates
                .view_mut((3 * i, j), (3, 1))
                .copy_from(&(jac.fixed_view::<3, 1>(0, j) / sigma));
        }
    }
    let chi2 = r.norm_squared();
    let groups: Vec<usize> = (0..dof).collect();
    let explained = score_test(&r, &fitted, &candidates, &groups)?;
    Ok(Some(verdict(
        chi2,
        m - 6,
        level,
        explained,
        "touches",
        "a zero error of each joint",
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::chain::tests::kinematic_vectors;

    /// The upper tail against scipy's `chi2.sf` and `chi2.logsf`
    /// (`tests/data/kinematic/make_chi2.py`), from p ≈ 1 to p ≈ 1e-300, at
    /// 1 to 100000 degrees of freedom.
    #[test]
    fn chi2_tail_matches_scipy() {
        let v = kinematic_vectors("chi2.json");
        let mut worst: f64 = 0.0;
        for c in v["cases"].as_array().unwrap() {
            let dof = c["dof"].as_u64().unwrap() as usize;
            let x = c["chi2"].as_f64().unwrap();
            let sf = c["sf"].as_f64().unwrap();
            let logsf = c["logsf"].as_f64().unwrap();
            let ours = ln_chi2_sf(x, dof);
            // relative error of the probability: |Δ ln p|
            let err = (ours - logsf).abs();
            worst = worst.max(err);
            assert!(err < 1e-9, "dof {dof} χ² {x}: ln p {ours} vs scipy {logsf}");
            let p = chi2_sf(x, dof);
            assert!(
                (p - sf).abs() <= 1e-9 * sf,
                "dof {dof} χ² {x}: {p:e} vs {sf:e}"
            );
        }
        println!("worst |Δ ln p| {worst:e}");
        assert_eq!(chi2_sf(0.0, 3), 1.0);
        assert_eq!(chi2_sf(5.0, 0), 0.0);
        assert!(chi2_sf(f64::NAN, 3).is_nan());
    }

    #[test]
    fn ln_gamma_at_known_values() {
        // Γ(1) = Γ(2) = 1, Γ(1/2) = √π, Γ(10) = 9!, Γ(0.1)
        assert!(ln_gamma(1.0).abs() < 1e-14);
        assert!(ln_gamma(2.0).abs() < 1e-14);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-14);
        assert!((ln_gamma(10.0) - 362_880f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.1) - 9.513_507_698_668_732f64.ln()).abs() < 1e-13);
    }

    /// The true arm of the noisy vectors, in the instrument's frame, with
    /// a gain error `gain` on joint 1's reading; tracker positions of its
    /// 100 configurations with `noise` mm (seeded).
    fn tracker_data(gain: f64, noise: f64, seed: u64) -> (Chain, Vec<Sample>) {
        use crate::core::chain::tests::robot_of;
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let v = kinematic_vectors("kinematic_noisy.json");
        let nominal = robot_of(&v["nominal"]);
        let truth = robot_of(&v["truth"]);
        let rows: Vec<Vec<f64>> = v["instrument_from_base"]
            .as_array()
            .unwrap()
            .iter()
            .map(crate::core::test_support::floats)
            .collect();
        let base = Pose::new(
            nalgebra::Matrix3::from_fn(|i, k| rows[i][k]),
            Vector3::new(rows[0][3], rows[1][3], rows[2][3]),
        );
        let tool = crate::core::test_support::vec3(&v["true_tool"]);
        let truth = truth
            .with(
                truth.joints.clone(),
                base,
                Pose::new(nalgebra::Matrix3::identity(), tool),
            )
            .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let samples = v["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let q = crate::core::test_support::floats(&s["joints"]);
                let mut read = q.clone();
                read[1] = q[1] / (1.0 + gain);
                let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
                let e = Vector3::new(n(), n(), n()) * noise;
                Sample {
                    joints: read,
                    position: truth.forward(&q).unwrap().translation + e,
                }
            })
            .collect();
        (nominal, samples)
    }

    fn check_of(gain: f64, true_noise: f64, declared: f64, seed: u64) -> ModelCheck {
        let (nominal, samples) = tracker_data(gain, true_noise, seed);
        let refine = super::super::parse_refine(&nominal, &super::super::DEFAULT_REFINE).unwrap();
        let e = super::super::estimate(
            &nominal,
            &samples,
            &[],
            &refine,
            &super::super::Options {
                noise: Some(declared),
                max_iterations: 100,
            },
        )
        .unwrap();
        kinematic(&e, &samples, 1e-3).unwrap().unwrap()
    }

    /// Clean data at the declared noise pass (at most one of 20 draws
    /// below the 1e-3 level, as chance allows); a joint's gain error is
    /// named pose-dependent, with the joint; noise larger than declared
    /// fails without a pattern.
    #[test]
    fn kinematic_model_check_tells_a_kinematic_error_from_noise() {
        let mut failed = 0;
        for seed in 0..20 {
            let c = check_of(0.0, 0.02, 0.02, seed);
            assert_eq!(c.dof, 300 - 27);
            if c.p_value < 1e-3 {
                failed += 1;
            }
            if c.p_value >= 1e-3 {
                assert_eq!(c.pattern, Pattern::None, "{}", c.reason);
            }
        }
        assert!(failed <= 1, "{failed} of 20 clean draws failed");

        let c = check_of(2e-4, 0.02, 0.02, 7);
        println!("gain error: {}", c.reason);
        assert!(c.p_value < 1e-10, "{}", c.reason);
        assert_eq!(c.pattern, Pattern::PoseDependent, "{}", c.reason);
        let e = c.explained.as_ref().unwrap();
        assert_eq!(e.joints[0].0, 1, "{:?}", e.joints);
        assert!(c.reason.contains("joints[1]"), "{}", c.reason);

        let c = check_of(0.0, 0.02, 0.01, 7);
        println!("noise under-declared: {}", c.reason);
        assert!(c.p_value < 1e-10);
        assert_eq!(c.pattern, Pattern::None, "{}", c.reason);
        assert!(c.reason.contains("larger than declared"), "{}", c.reason);
    }

    /// Touches of a robot with a zero error on one joint, seen through the
    /// nominal model, are named pose-dependent; exact touches with the
    /// declared noise pass.
    #[test]
    fn tcp_model_check_names_a_joint_zero_error() {
        use crate::core::calib::tcp;
        use crate::core::chain::zebra_zero;
        use crate::core::motion::ik;
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let chain = zebra_zero();
        let tool = Vector3::new(10.0, -5.0, 80.0);
        let point = Vector3::new(300.0, 60.0, 150.0);
        let at_tool = chain
            .with(
                chain.joints.clone(),
                chain.base_from_link0,
                Pose::new(nalgebra::Matrix3::identity(), tool),
            )
            .unwrap();
        // orientations about two axes, the tool tip on the point moved by
        // an isotropic touch noise σ
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let sigma = 0.02;
        let mut touches = Vec::new();
        let mut seed = vec![0.2, 0.6, -0.6, 0.1, 0.8, 0.1];
        for k in 0..12 {
            let a = k as f64;
            let w = Vector3::new(
                0.35 * (a * 0.9).sin(),
                0.35 * (a * 1.7).cos(),
                0.3 * (a * 0.4).sin(),
            );
            let r = crate::core::rotation::exp_so3(&w)
                * crate::core::rotation::exp_so3(&Vector3::new(std::f64::consts::PI, 0.0, 0.0));
            let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
            let e = Vector3::new(n(), n(), n()) * sigma;
            let target = Pose::new(r, point + e);
            let q = ik::inverse(&at_tool, &target, &seed, &ik::IkOptions::default())
                .unwrap()
                .joints;
            seed = q.clone();
            touches.push(q);
        }
        // the readings, and with a zero error of 2 mrad on joint 4
        let noisy = |zero: f64, _rng: &mut rand_chacha::ChaCha8Rng| -> Vec<Vec<f64>> {
            touches
                .iter()
                .map(|q| {
                    let mut q = q.clone();
                    q[4] -= zero;
                    q
                })
                .collect()
        };
        let good = noisy(0.0, &mut rng);
        let e = tcp::estimate(&chain, &good, Some(sigma)).unwrap();
        let c = super::tcp(&chain, &good, &e, 1e-3).unwrap().unwrap();
        println!("clean touches: {}", c.reason);
        assert_eq!(c.dof, 3 * 12 - 6);
        assert_eq!(c.pattern, Pattern::None);
        let bad = noisy(2e-3, &mut rng);
        let e = tcp::estimate(&chain, &bad, Some(sigma)).unwrap();
        let c = super::tcp(&chain, &bad, &e, 1e-3).unwrap().unwrap();
        println!("joint zero error: {}", c.reason);
        assert!(c.p_value < 1e-6, "{}", c.reason);
        assert_eq!(c.pattern, Pattern::PoseDependent, "{}", c.reason);
        assert_eq!(c.explained.as_ref().unwrap().joints[0].0, 4);
    }

    /// The score test finds a planted column outside the fitted span, and
    /// finds nothing in a column the fit already has.
    #[test]
    fn score_test_sees_what_the_fit_cannot_produce() {
        let m = 60;
        let fitted = DMatrix::from_fn(m, 2, |i, j| ((i + 1) as f64 * (j as f64 + 0.7)).sin());
        let extra = DMatrix::from_fn(m, 1, |i, _| ((i as f64) * 0.37).cos());
        let noise = DVector::from_fn(m, |i, _| ((i as f64) * 12.9898).sin() * 0.5);
        // residuals of a fit: orthogonal to `fitted`
        let q = fitted.clone().qr().q();
        let raw = &noise + extra.column(0) * 20.0;
        let r = &raw - &q * (q.transpose() * &raw);
        let e = score_test(&r, &fitted, &extra, &[0]).unwrap().unwrap();
        assert_eq!(e.columns, 1);
        assert!(e.delta_chi2 > 100.0, "{e:?}");
        // a candidate inside the span adds nothing
        let inside = fitted.columns(0, 1).into_owned() * 3.0;
        assert!(score_test(&r, &fitted, &inside, &[0]).unwrap().is_none());
    }
}
