//! Where to measure next in a kinematic calibration: greedy D-optimal
//! choice among candidate joint configurations, and the observability
//! index of a set of configurations.
//!
//! Parameters: those the model's structure identifies among the refined
//! ones ([`super::structure`]), evaluated at the given model (the latest
//! estimate's robot, or the nominal one). Units are made comparable by a
//! fixed scaling, the same for every configuration set: a length stays in
//! mm, an angle is counted in units of 1/L rad (L the chain's length
//! scale, [`crate::core::motion::ik::length_scale`]), so each scaled unit
//! moves the tool by about 1 mm. With `J_k` (3 x p, scaled) the
//! identification Jacobian of configuration k, the information of a set is
//! `A = Σ J_kᵀ J_k` and, with instrument noise σ, the covariance
//! `σ² A⁻¹`.
//!
//! - [`advise`]: each greedy step adds the candidate maximising
//!   `det(A₀ + A + J_cᵀ J_c)`, through `det(I₃ + J_c (A₀ + A)⁻¹ J_cᵀ)`
//!   (the D-optimal choice: the smallest confidence ellipsoid), over the
//!   measured configurations and the suggestions before it. `A₀ = ε I`,
//!   ε = [`PRIOR_INFORMATION`], is a vague prior (1000 scaled units of
//!   std) that only ranks the first picks while the data do not yet
//!   determine every parameter; the predicted std after each pick is that
//!   of `σ² A⁻¹` without it, reported once A is nonsingular.
//! - [`observability_index`]: Borm & Menq's O1 = `(σ_1 ⋯ σ_p)^{1/p} / √N`
//!   over the singular values of the stacked scaled Jacobian of N
//!   configurations (larger is better; 0 when some combination is not
//!   observed).

use nalgebra::{DMatrix, Matrix3, Matrix3xX};

use super::structure;
use crate::core::chain::identification::Parameter;
use crate::core::chain::Chain;
use crate::core::error::{Error, Result};
use crate::core::motion::ik::length_scale;

/// The prior information ε of [`advise`] (scaled units⁻²).
pub const PRIOR_INFORMATION: f64 = 1e-6;

/// One suggestion.
#[derive(Debug, Clone, PartialEq)]
pub struct Suggestion {
    /// Index into the candidates.
    pub candidate: usize,
    /// `ln det(A₀ + A)` after adding it (scaled units).
    pub log_det: f64,
    /// Predicted std per parameter of [`Advice::parameters`] after adding
    /// it (mm or rad), once the information is nonsingular.
    pub predicted_std: Option<Vec<f64>>,
}

/// The result of [`advise`].
#[derive(Debug, Clone, PartialEq)]
pub struct Advice {
    /// The parameters the information is over (the structurally
    /// identifiable refined ones).
    pub parameters: Vec<Parameter>,
    /// Their predicted std from the measured configurations alone, when
    /// those determine them.
    pub current_std: Option<Vec<f64>>,
    /// Observability index O1 of the measured configurations, and of them
    /// with every suggestion.
    pub observability_before: f64,
    pub observability_after: f64,
    pub suggestions: Vec<Suggestion>,
}

/// The fixed scale per parameter: 1 for lengths, L for angles.
fn scales(chain: &Chain, params: &[Parameter]) -> Vec<f64> {
    let l = length_scale(chain);
    params
        .iter()
        .map(|p| if p.is_angle(chain) { l } else { 1.0 })
        .collect()
}

/// Scaled 3 x p Jacobian blocks of each configuration.
fn blocks(chain: &Chain, params: &[Parameter], configs: &[Vec<f64>]) -> Vec<DMatrix<f64>> {
    let layout = chain.identification_parameters();
    let cols: Vec<usize> = params
        .iter()
        .map(|p| {
            layout
                .iter()
                .position(|x| x == p)
                .expect("a chain parameter")
        })
        .collect();
    let d = scales(chain, params);
    let mut full = Matrix3xX::zeros(layout.len());
    configs
        .iter()
        .map(|q| {
            chain.tool_position_and_identification_jacobian(q, &mut full);
            DMatrix::from_fn(3, cols.len(), |r, c| full[(r, cols[c])] / d[c])
        })
        .collect()
}

fn check_configs(chain: &Chain, name: &str, configs: &[Vec<f64>]) -> Result<()> {
    for (i, q) in configs.iter().enumerate() {
        chain.check_joints(&format!("{name}[{i}]"), q)?;
    }
    Ok(())
}

/// `σ √diag(A⁻¹) / D` when A is positive definite and not singular to
/// working precision.
fn predicted_std(a: &DMatrix<f64>, d: &[f64], sigma: f64) -> Option<Vec<f64>> {
    let e = a.clone().symmetric_eigenvalues();
    let (lmin, lmax) = (e.min(), e.max());
    if lmin.is_nan() || lmin <= 1e-12 * lmax {
        return None;
    }
    let inv = a.clone().cholesky()?.inverse();
    Some(
        (0..d.len())
            .map(|k| sigma * inv[(k, k)].max(0.0).sqrt() / d[k])
            .collect(),
    )
}

/// Greedy D-optimal choice of up to `count` of `candidates` (joint
/// vectors) to measure next, given the configurations already measured;
/// `sigma` the instrument noise (mm, std per coordinate). See the module
/// doc. Stops early when the candidates run out.
pub fn advise(
    model: &Chain,
    refine: &[Parameter],
    measured: &[Vec<f64>],
    candidates: &[Vec<f64>],
    count: usize,
    sigma: f64,
) -> Result<Advice> {
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(Error::invalid("sigma", "must be a finite number > 0 (mm)"));
    }
    if refine.is_empty() {
        return Err(Error::invalid("refine", "must name at least one parameter"));
    }
    check_configs(model, "samples", measured)?;
    check_configs(model, "candidates", candidates)?;
    let an = structure(model, refine)?;
    let params: Vec<Parameter> = an.identified.iter().map(|&c| refine[c]).collect();
    let p = params.len();
    let d = scales(model, &params);
    let mut a = DMatrix::zeros(p, p);
    for b in blocks(model, &params, measured) {
        a += b.transpose() * &b;
    }
    let current_std = predicted_std(&a, &d, sigma);
    let cand = blocks(model, &params, candidates);
    let mut taken = vec![false; candidates.len()];
    let mut chosen: Vec<Vec<f64>> = measured.to_vec();
    let mut suggestions = Vec::new();
    let prior = DMatrix::<f64>::identity(p, p) * PRIOR_INFORMATION;
    while suggestions.len() < count {
        let reg = &a + &prior;
        let Some(ch) = reg.clone().cholesky() else {
            break;
        };
        let log_det0: f64 = ch.l().diagonal().iter().map(|x| 2.0 * x.ln()).sum();
        let inv = ch.inverse();
        let mut best: Option<(usize, f64)> = None;
        for (i, b) in cand.iter().enumerate() {
            if taken[i] {
                continue;
            }
            let m = Matrix3::identity() + {
                let x = b * &inv * b.transpose();
                Matrix3::from_fn(|r, c| x[(r, c)])
            };
            let gain = m.determinant().ln();
            if gain.is_finite() && best.map_or(true, |(_, g)| gain > g) {
                best = Some((i, gain));
            }
        }
        let Some((i, gain)) = best else { break };
        taken[i] = true;
        a += cand[i].transpose() * &cand[i];
        chosen.push(candidates[i].clone());
        suggestions.push(Suggestion {
            candidate: i,
            log_det: log_det0 + gain,
            predicted_std: predicted_std(&a, &d, sigma),
        });
    }
    Ok(Advice {
        observability_before: o1(model, &params, measured),
        observability_after: o1(model, &params, &chosen),
        parameters: params,
        current_std,
        suggestions,
    })
}

fn o1(chain: &Chain, params: &[Parameter], configs: &[Vec<f64>]) -> f64 {
    let p = params.len();
    if configs.is_empty() || 3 * configs.len() < p || p == 0 {
        return 0.0;
    }
    let mut j = DMatrix::zeros(3 * configs.len(), p);
    for (k, b) in blocks(chain, params, configs).into_iter().enumerate() {
        j.rows_mut(3 * k, 3).copy_from(&b);
    }
    match super::analysis::right_svd(&j) {
        Some((s, _)) => {
            let log_mean = s.iter().map(|x| x.max(0.0).ln()).sum::<f64>() / p as f64;
            log_mean.exp() / (configs.len() as f64).sqrt()
        }
        None => 0.0,
    }
}

/// Borm & Menq's observability index O1 of `configurations` for the
/// parameters `params` of `chain` (module doc).
pub fn observability_index(
    chain: &Chain,
    params: &[Parameter],
    configurations: &[Vec<f64>],
) -> Result<f64> {
    check_configs(chain, "configurations", configurations)?;
    Ok(o1(chain, params, configurations))
}
