//! Robot calibration (SPEC §10 "Robot calibration (identification)", API
//! v1.2 method `kinematic`): the base, the tool point and the joints' DH
//! parameters from tool positions measured by an external instrument.
//!
//! A sample is a joint vector `q_i` and the tool point's position `m_i`
//! (mm) in the instrument's frame. The model predicts
//! `m̂_i = B · A_1 ⋯ A_n(q_i; φ) · p_t` with B the robot base in the
//! instrument's frame (the fitted chain's `base_from_link0`), φ the joints'
//! parameters and p_t the tool point in the flange frame; the residual is
//! `r_i = m̂_i − m_i` and the fit minimises `Σ ‖r_i‖²`.
//!
//! Parameters ([`Parameter`], names as in API.md):
//! - `joints[i].a`, `.alpha`, `.d` (revolute) or `.theta` (prismatic),
//!   `.offset`, and `.beta` on the joints whose model gives a β (mm, rad);
//! - `base.position.x|y|z`: the base's origin in the instrument's frame
//!   (mm); `base.rotation.x|y|z`: a rotation of the base about the
//!   instrument's x, y, z axes, `R' = exp([δ]×) R` (rad). The `estimated`
//!   value reported for them is the rotation vector of R (`log R`), their
//!   std and covariance are those of δ, as for the camera pose of method
//!   `camera-calibration`;
//! - `tool.position.x|y|z`: the tool point in the flange frame (mm); the
//!   tool's orientation is not observable from positions and stays
//!   nominal.
//!
//! [`parse_refine`] reads the `refine` list (`joints`, `base`, `tool`, or
//! single names). The estimator ([`estimate`]):
//!
//! 1. starts from the nominal joints and tool, and (when all of the base is
//!    refined) the base from the closed form of method 1 between the
//!    nominal model's tool positions and the measured ones;
//! 2. the model's structure ([`structure`]): the identifiability analysis
//!    ([`analysis`]: the SVD of the column-scaled identification Jacobian)
//!    of the model at a generic point near nominal ([`generic_model`]) over
//!    generic configurations; each direction without any effect drops one
//!    parameter by [`drop_order`] (base and tool absorb first: of a joint
//!    parameter and the base or tool it is redundant with, the joint's is
//!    dropped; of a redundant pair of joint parameters one is kept). What
//!    is left bounds what any data can identify: the samples must give more
//!    coordinates ([`Error::Degenerate`] otherwise);
//! 3. a first Levenberg–Marquardt fit of those, then the same analysis on
//!    the samples' own Jacobian at that fit, now with the noise term of the
//!    tolerance (σ given, or from the first fit's residuals): the
//!    parameters it drops are left at nominal and reported with the reason
//!    (the combination they trade against; whether the model's structure or
//!    these samples are to blame). Analysing at the fit rather than at the
//!    start keeps an accident of the nominal values (a tool point exactly
//!    on the last axis makes two wrist parameters agree to first order)
//!    from dropping a parameter the data do determine;
//! 4. Levenberg–Marquardt on the identified parameters with the analytic
//!    Jacobian ([`crate::core::chain::identification`]), columns scaled to
//!    unit norm; no regularisation: a step is the damped Gauss–Newton one,
//!    the damping vanishes at convergence, and the covariance is the
//!    undamped one;
//! 5. the covariance `σ² (JᵀJ)⁻¹` over the identified parameters, σ² the
//!    given instrument variance or `Σ‖r_i‖² / (3N − p)`; the condition
//!    number of the scaled J;
//!    before (nominal joints, base and tool fitted as `refine` allows) and
//!    after RMS / max of `‖r_i‖` on the samples and on validation samples;
//!    leave-one-out prediction errors in the linearised (hat-matrix) form
//!    `e_k = (I − H_kk)⁻¹ r_k`, `H_kk = J_k (JᵀJ)⁻¹ J_kᵀ`.
//!
//! Lengths in mm, angles in rad.

pub mod advice;
pub mod analysis;
pub mod check;
#[cfg(test)]
mod tests;

use nalgebra::{DMatrix, DVector, Matrix3, Matrix3xX, Vector3};

use super::geometry::check_geometry;
use super::points;
use super::validation::Validation;
use crate::core::chain::identification::{JointParameter, Parameter};
use crate::core::chain::{Chain, Convention, Joint, JointKind};
use crate::core::error::{ensure_finite, Error, Result};
use crate::core::pose::Pose;
use crate::core::rotation;

pub use analysis::{RESOLUTION_MM, ROUNDING_TOLERANCE};

/// One measurement: the joint vector and the tool point's position in the
/// instrument's frame (mm).
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub joints: Vec<f64>,
    pub position: Vector3<f64>,
}

/// The default `refine` list.
pub const DEFAULT_REFINE: [&str; 3] = ["joints", "base", "tool"];

/// β on a joint whose two axes (the pair its link relates) are further
/// than this from parallel (rad) is warned about: standard DH already
/// describes such a pair, and β is then redundant with the others.
pub const FAR_FROM_PARALLEL_RAD: f64 = 0.1;

/// Options of [`estimate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// The instrument's noise, std per coordinate (mm); `None`: σ from the
    /// residuals.
    pub noise: Option<f64>,
    /// Most linearisations of one Levenberg–Marquardt run.
    pub max_iterations: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            noise: None,
            max_iterations: 100,
        }
    }
}

/// One identified parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterEstimate {
    pub parameter: Parameter,
    /// Its name (`joints[1].a`, ...).
    pub name: String,
    /// In the nominal model (mm or rad; base rotation: `log R`).
    pub nominal: f64,
    /// Fitted (base rotation: `log R` of the fitted base).
    pub estimated: f64,
    /// Standard deviation (mm or rad; base rotation: of δ).
    pub std: f64,
}

/// A parameter left at nominal.
#[derive(Debug, Clone, PartialEq)]
pub struct Unidentifiable {
    pub parameter: Parameter,
    pub name: String,
    /// Why, in words, naming what it trades against.
    pub reason: String,
    /// The kept parameters of its combination (names), largest first.
    pub partners: Vec<String>,
    /// The combination's effect relative to the best determined direction
    /// (0 for a parameter without any effect).
    pub relative_effect: f64,
    /// A redundancy of the model itself (in generic configurations), not
    /// only of these samples.
    pub structural: bool,
}

/// RMS and largest of the position residual norms (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub rms: f64,
    pub max: f64,
}

impl Fit {
    /// Of a list of residual norms (0 for an empty list).
    pub fn of(residuals: &[f64]) -> Fit {
        let n = residuals.len().max(1) as f64;
        Fit {
            rms: (residuals.iter().map(|r| r * r).sum::<f64>() / n).sqrt(),
            max: residuals.iter().copied().fold(0.0, f64::max),
        }
    }
}

/// A warning: the estimate is made, but the input is questionable.
#[derive(Debug, Clone, PartialEq)]
pub struct Warning {
    /// The field it concerns (`joints[3].beta`).
    pub field: String,
    pub reason: String,
}

/// The result of [`estimate`].
#[derive(Debug, Clone)]
pub struct Estimate {
    /// The calibrated robot: fitted joints, `base_from_link0` the robot
    /// base in the instrument's frame, tool with the fitted position and
    /// the nominal orientation; valid as a robot model as it is.
    pub robot: Chain,
    /// The nominal joints with base and tool fitted as `refine` allows
    /// (what `before` describes).
    pub before_robot: Chain,
    /// The identified parameters, in [`Chain::identification_parameters`]
    /// order.
    pub parameters: Vec<ParameterEstimate>,
    /// The refined parameters left at nominal, in the order dropped.
    pub unidentifiable: Vec<Unidentifiable>,
    /// `σ² (JᵀJ)⁻¹` over `parameters`, in that order.
    pub covariance: DMatrix<f64>,
    /// Condition number of the column-scaled Jacobian at the solution
    /// (σ_max / σ_min).
    pub condition_number: f64,
    /// Singular values of the scaled Jacobian over the refined parameters
    /// at the first fit (where identifiability is decided), relative to the
    /// largest (descending).
    pub relative_singular_values: Vec<f64>,
    /// The identifiability tolerance τ relative to the largest.
    pub relative_tolerance: f64,
    /// σ used for the covariance (mm).
    pub sigma: f64,
    /// Whether σ is the given instrument noise (else from the residuals).
    pub sigma_given: bool,
    /// `Σ ‖r_i‖² / σ²` and its degrees of freedom `3N − p` (the model
    /// check's statistic when σ is given).
    pub chi2: f64,
    pub dof: usize,
    /// `‖r_i‖` per sample after the fit (mm).
    pub residuals: Vec<f64>,
    pub before: Fit,
    pub after: Fit,
    /// On the validation samples, when given.
    pub validation_before: Option<Fit>,
    pub validation_after: Option<Fit>,
    /// `‖r‖` per validation sample after the fit (mm).
    pub validation_residuals: Vec<f64>,
    /// Leave-one-out prediction errors (linearised; mm).
    pub leave_one_out: Validation,
    /// Levenberg–Marquardt linearisations of the final fit.
    pub iterations: usize,
    pub warnings: Vec<Warning>,
}

/// The parameters a `refine` list names, in
/// [`Chain::identification_parameters`] order: each entry is `joints`
/// (every joint parameter, β where the model gives one), `base` (its six),
/// `tool` (its three) or one parameter's name. An unknown name is
/// [`Error::InvalidInput`] on `refine[i]` saying why.
pub fn parse_refine<S: AsRef<str>>(chain: &Chain, refine: &[S]) -> Result<Vec<Parameter>> {
    if refine.is_empty() {
        return Err(Error::invalid("refine", "must name at least one parameter"));
    }
    let all = chain.identification_parameters();
    let mut on = vec![false; all.len()];
    for (i, name) in refine.iter().enumerate() {
        let name = name.as_ref();
        let pick = |f: &dyn Fn(&Parameter) -> bool, on: &mut Vec<bool>| {
            for (k, p) in all.iter().enumerate() {
                if f(p) {
                    on[k] = true;
                }
            }
        };
        match name {
            "joints" => pick(&|p| matches!(p, Parameter::Joint { .. }), &mut on),
            "base" => pick(
                &|p| matches!(p, Parameter::BasePosition(_) | Parameter::BaseRotation(_)),
                &mut on,
            ),
            "tool" => pick(&|p| matches!(p, Parameter::ToolPosition(_)), &mut on),
            _ => match Parameter::parse(name, chain) {
                Some(p) => pick(&|x| *x == p, &mut on),
                None => return Err(Error::invalid(format!("refine[{i}]"), unknown(chain, name))),
            },
        }
    }
    Ok(all
        .into_iter()
        .zip(on)
        .filter_map(|(p, o)| o.then_some(p))
        .collect())
}

/// Why `name` is not a parameter of `chain`.
fn unknown(chain: &Chain, name: &str) -> String {
    let n = chain.dof();
    let expected = format!(
        "expected `joints`, `base`, `tool` or one parameter: `joints[i].a`, `.alpha`, \
         `.d` (revolute) or `.theta` (prismatic), `.offset`, `.beta` (where the model gives \
         one), i in 0..{n}; `base.position.x|y|z`, `base.rotation.x|y|z`, `tool.position.x|y|z`"
    );
    if let Some(rest) = name.strip_prefix("joints[") {
        if let Some((index, field)) = rest.split_once("].") {
            if let (Ok(i), Some(p)) = (index.parse::<usize>(), JointParameter::parse(field)) {
                if i >= n {
                    return format!("unknown parameter `{name}`: the robot has {n} joints");
                }
                let j = &chain.joints[i];
                return match (p, j.kind) {
                    (JointParameter::Beta, _) => format!(
                        "unknown parameter `{name}`: joints[{i}] has no `beta` in the model \
                         (give it one, 0 allowed, to fit it)"
                    ),
                    (JointParameter::D, JointKind::Prismatic) => format!(
                        "unknown parameter `{name}`: joints[{i}] is prismatic, its d is the \
                         joint value plus `offset` (refine `joints[{i}].offset`)"
                    ),
                    (JointParameter::Theta, JointKind::Revolute) => format!(
                        "unknown parameter `{name}`: joints[{i}] is revolute, its θ is the \
                         joint value plus `offset` (refine `joints[{i}].offset`)"
                    ),
                    _ => format!("unknown parameter `{name}`: {expected}"),
                };
            }
        }
    }
    format!("unknown parameter `{name}`: {expected}")
}

/// The drop preference (module doc): joint parameters first, by kind (β,
/// then d or θ, offset, a, α), later joints before earlier ones; then the
/// tool point; then the base (position, then rotation). Returns the
/// indices of `candidates` in that order.
pub fn drop_order(chain: &Chain, candidates: &[Parameter]) -> Vec<usize> {
    let n = chain.dof();
    let key = |p: &Parameter| match *p {
        Parameter::Joint { joint, parameter } => {
            let kind = match parameter {
                JointParameter::Beta => 0,
                JointParameter::D | JointParameter::Theta => 1,
                JointParameter::Offset => 2,
                JointParameter::A => 3,
                JointParameter::Alpha => 4,
            };
            (0, kind, n - 1 - joint)
        }
        Parameter::ToolPosition(k) => (1, 0, k),
        Parameter::BasePosition(k) => (2, 0, k),
        Parameter::BaseRotation(k) => (2, 1, k),
    };
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by_key(|&i| key(&candidates[i]));
    order
}

/// Warnings on β given where the link's two axes are far from parallel in
/// the nominal model (see [`FAR_FROM_PARALLEL_RAD`]).
pub fn beta_warnings(chain: &Chain) -> Vec<Warning> {
    let n = chain.dof();
    let mut out = Vec::new();
    for (i, j) in chain.joints.iter().enumerate() {
        let Some(beta) = j.beta else { continue };
        let field = format!("joints[{i}].beta");
        let (first, second) = match chain.convention {
            Convention::Standard if i + 1 == n => {
                out.push(Warning {
                    field,
                    reason: "β on the last joint of a standard-DH chain only tilts the flange; \
                             there is no next axis for it to align, and the tool point absorbs it"
                        .into(),
                });
                continue;
            }
            Convention::Modified if i == 0 => {
                out.push(Warning {
                    field,
                    reason: "β on the first joint of a modified-DH chain tilts the first axis \
                             against frame 0, which the base absorbs"
                        .into(),
                });
                continue;
            }
            Convention::Standard => (i + 1, i + 2),
            Convention::Modified => (i, i + 1),
        };
        // the angle between the two axes: z' = Rx(α) Ry(β) e_z in both
        // conventions, so cos γ = cos α cos β (as lines, mod π)
        let c = (j.alpha.cos() * beta.cos()).abs().min(1.0);
        let gamma = c.acos();
        if gamma > FAR_FROM_PARALLEL_RAD {
            out.push(Warning {
                field,
                reason: format!(
                    "the axes of joints {first} and {second} are {gamma:.3} rad from parallel \
                     in the nominal model (more than {FAR_FROM_PARALLEL_RAD} rad): β is meant \
                     for near-parallel axes, and here it is redundant with the other parameters"
                ),
            });
        }
    }
    out
}

/// The state of a fit: joints, base (in the instrument's frame) and tool
/// point.
#[derive(Debug, Clone)]
struct State {
    joints: Vec<Joint>,
    base: Pose,
    tool: Vector3<f64>,
}

impl State {
    fn of(chain: &Chain) -> State {
        State {
            joints: chain.joints.clone(),
            base: chain.base_from_link0,
            tool: chain.flange_from_tool.translation,
        }
    }

    /// `x ⊞ δ` over the parameters `params` (base rotation on the left).
    fn retract(&self, params: &[Parameter], delta: &[f64]) -> State {
        let mut s = self.clone();
        let mut w = Vector3::zeros();
        for (p, d) in params.iter().zip(delta) {
            match *p {
                Parameter::Joint { joint, parameter } => {
                    let v = s.joints[joint].parameter(parameter);
                    s.joints[joint].set_parameter(parameter, v + d);
                }
                Parameter::BasePosition(k) => s.base.translation[k] += d,
                Parameter::BaseRotation(k) => w[k] += d,
                Parameter::ToolPosition(k) => s.tool[k] += d,
            }
        }
        if w != Vector3::zeros() {
            s.base.rotation = rotation::exp_so3(&w) * s.base.rotation;
        }
        s
    }

    /// A parameter's value (base rotation: component of `log R`).
    fn value(&self, p: Parameter) -> f64 {
        match p {
            Parameter::Joint { joint, parameter } => self.joints[joint].parameter(parameter),
            Parameter::BasePosition(k) => self.base.translation[k],
            Parameter::BaseRotation(k) => rotation::log_so3(&self.base.rotation)[k],
            Parameter::ToolPosition(k) => self.tool[k],
        }
    }
}

/// The fixed parts of the problem.
struct Problem<'a> {
    nominal: &'a Chain,
    /// [`Chain::identification_parameters`] of the nominal chain.
    layout: Vec<Parameter>,
}

impl Problem<'_> {
    fn chain(&self, s: &State) -> Result<Chain> {
        self.nominal.with(
            s.joints.clone(),
            s.base,
            Pose::new(self.nominal.flange_from_tool.rotation, s.tool),
        )
    }

    /// Residuals `m̂_i − m_i` (3N) and, when `cols` is given, the Jacobian
    /// over those layout columns (3N x cols).
    fn evaluate(
        &self,
        s: &State,
        samples: &[Sample],
        cols: Option<&[usize]>,
    ) -> Result<(DVector<f64>, Option<DMatrix<f64>>)> {
        let chain = self.chain(s)?;
        let mut r = DVector::zeros(3 * samples.len());
        let Some(cols) = cols else {
            for (i, smp) in samples.iter().enumerate() {
                let m = chain.forward_unchecked(&smp.joints).translation;
                r.fixed_rows_mut::<3>(3 * i).copy_from(&(m - smp.position));
            }
            return Ok((r, None));
        };
        let mut full = Matrix3xX::zeros(self.layout.len());
        let mut j = DMatrix::zeros(3 * samples.len(), cols.len());
        for (i, smp) in samples.iter().enumerate() {
            let m = chain.tool_position_and_identification_jacobian(&smp.joints, &mut full);
            r.fixed_rows_mut::<3>(3 * i).copy_from(&(m - smp.position));
            for (c, &k) in cols.iter().enumerate() {
                j.fixed_view_mut::<3, 1>(3 * i, c)
                    .copy_from(&full.column(k));
            }
        }
        Ok((r, Some(j)))
    }

    fn params(&self, cols: &[usize]) -> Vec<Parameter> {
        cols.iter().map(|&k| self.layout[k]).collect()
    }
}

/// Norms `‖r_i‖` of the stacked residual.
fn norms3(r: &DVector<f64>) -> Vec<f64> {
    (0..r.len() / 3)
        .map(|i| r.fixed_rows::<3>(3 * i).norm())
        .collect()
}

/// Outcome of [`levenberg_marquardt`].
struct Solved {
    state: State,
    cost: f64,
    iterations: usize,
    /// Whether the stopping test was met (else the iteration cap came
    /// first).
    converged: bool,
}

impl Solved {
    /// This, or [`Error::NotConverged`].
    fn require(self) -> Result<Solved> {
        if self.converged {
            Ok(self)
        } else {
            Err(Error::NotConverged {
                iterations: self.iterations,
                residual: self.cost.sqrt(),
                tolerance: STEP_TOLERANCE,
            })
        }
    }
}

/// Scaled steps (a unit moves the stacked predictions by 1 mm) below this
/// end the iteration.
const STEP_TOLERANCE: f64 = 1e-10;

/// Levenberg–Marquardt over the layout columns `cols` (module doc, step 3):
/// `(A_s + μ I) u = −g_s` with `A_s = S JᵀJ S`, `g_s = S Jᵀr`,
/// `S = diag(1/‖J_j‖)` (the largest norm seen so far per column), δ = S u;
/// μ₀ = 10⁻⁴ max diag A_s, Nielsen's update. Converged when the undamped
/// scaled step is below [`STEP_TOLERANCE`] or no damped step lowers the
/// cost (a stationary point to working precision).
fn levenberg_marquardt(
    problem: &Problem,
    samples: &[Sample],
    start: State,
    cols: &[usize],
    max_iterations: usize,
) -> Result<Solved> {
    let params = problem.params(cols);
    let p = cols.len();
    let (mut r, j) = problem.evaluate(&start, samples, Some(cols))?;
    let mut j = j.expect("asked for");
    let mut x = start;
    let mut cost = r.norm_squared();
    if p == 0 {
        return Ok(Solved {
            state: x,
            cost,
            iterations: 0,
            converged: true,
        });
    }
    let mut scale = DVector::<f64>::from_element(p, 0.0);
    let mut mu = -1.0;
    let mut nu = 2.0;
    let mut iterations = 1;
    let mut rejections = 0;
    loop {
        for c in 0..p {
            scale[c] = scale[c].max(j.column(c).norm());
        }
        let s = scale.map(|v| if v > 0.0 { 1.0 / v } else { 1.0 });
        let mut js = j.clone();
        for c in 0..p {
            js.column_mut(c).scale_mut(s[c]);
        }
        let a = js.transpose() * &js;
        let g = js.transpose() * &r;
        if mu < 0.0 {
            mu = 1e-4 * a.diagonal().max().max(f64::MIN_POSITIVE);
        }
        // the undamped step: converged when it is negligible
        if let Some(ch) = a.clone().cholesky() {
            let gn = -ch.solve(&g);
            if gn.amax() <= STEP_TOLERANCE || cost == 0.0 {
                let delta: Vec<f64> = gn.iter().zip(s.iter()).map(|(u, s)| u * s).collect();
                let x_gn = x.retract(&params, &delta);
                let (r_gn, _) = problem.evaluate(&x_gn, samples, None)?;
                let c_gn = r_gn.norm_squared();
                if c_gn <= cost {
                    return Ok(Solved {
                        state: x_gn,
                        cost: c_gn,
                        iterations,
                        converged: true,
                    });
                }
                return Ok(Solved {
                    state: x,
                    cost,
                    iterations,
                    converged: true,
                });
            }
        }
        if iterations > max_iterations {
            return Ok(Solved {
                state: x,
                cost,
                iterations: max_iterations,
                converged: false,
            });
        }
        let mut damped = a.clone();
        for k in 0..p {
            damped[(k, k)] += mu;
        }
        let u = match damped.cholesky() {
            Some(ch) => -ch.solve(&g),
            None => {
                mu *= nu;
                nu *= 2.0;
                continue;
            }
        };
        let delta: Vec<f64> = u.iter().zip(s.iter()).map(|(u, s)| u * s).collect();
        let x_new = x.retract(&params, &delta);
        let (r_new, _) = problem.evaluate(&x_new, samples, None)?;
        let c_new = r_new.norm_squared();
        // predicted decrease of ‖r‖² by the linear model
        let predicted = -(2.0 * u.dot(&g) + (u.transpose() * &a * &u)[(0, 0)]);
        let rho = if predicted > 0.0 {
            (cost - c_new) / predicted
        } else {
            -1.0
        };
        if c_new.is_finite() && rho > 0.0 {
            x = x_new;
            mu *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
            nu = 2.0;
            rejections = 0;
            let (r2, j2) = problem.evaluate(&x, samples, Some(cols))?;
            r = r2;
            j = j2.expect("asked for");
            cost = c_new;
            iterations += 1;
        } else {
            mu *= nu;
            nu *= 2.0;
            rejections += 1;
            if rejections > 60 || !mu.is_finite() {
                return Ok(Solved {
                    state: x,
                    cost,
                    iterations,
                    converged: true,
                });
            }
        }
    }
}

/// Deterministic generic configurations of `chain` (a Halton sequence over
/// each joint's limits, or ±π for revolute and ±L for prismatic joints
/// without limits, L the chain's length scale): what the model's structure
/// allows, independently of any data.
pub fn generic_configurations(chain: &Chain, count: usize) -> Vec<Vec<f64>> {
    const PRIMES: [u32; 32] = [
        2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79, 83, 89,
        97, 101, 103, 107, 109, 113, 127, 131,
    ];
    let length = crate::core::motion::ik::length_scale(chain);
    let halton = |mut i: u32, b: u32| {
        let (mut f, mut x) = (1.0, 0.0);
        while i > 0 {
            f /= b as f64;
            x += f * (i % b) as f64;
            i /= b;
        }
        x
    };
    (1..=count as u32)
        .map(|k| {
            chain
                .joints
                .iter()
                .enumerate()
                .map(|(i, j)| {
                    let [lo, hi] = j.limits.unwrap_or(match j.kind {
                        JointKind::Revolute => [-std::f64::consts::PI, std::f64::consts::PI],
                        JointKind::Prismatic => [-length, length],
                    });
                    lo + (hi - lo) * halton(k, PRIMES[i % 32])
                })
                .collect()
        })
        .collect()
}

/// Lengths (mm) and angles (rad) by which [`structure`] moves every
/// joint parameter and the tool point away from the nominal values, in a
/// fixed pattern, so that what it finds is the model's structure and not an
/// accident of round nominal numbers (a tool point on the last axis, α = 0
/// exactly).
pub const GENERIC_LENGTH_MM: f64 = 2.0;
pub const GENERIC_ANGLE_RAD: f64 = 0.02;

/// The model moved to a generic point near `chain` ([`GENERIC_LENGTH_MM`],
/// [`GENERIC_ANGLE_RAD`]; the k-th parameter by `(2 frac(k φ) − 1)` of
/// them, φ the golden ratio).
pub fn generic_model(chain: &Chain) -> Result<Chain> {
    let layout = chain.identification_parameters();
    let golden = 0.618_033_988_749_894_9;
    let delta: Vec<f64> = layout
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let v = 2.0 * ((k as f64 + 1.0) * golden).fract() - 1.0;
            match p {
                Parameter::Joint { .. } | Parameter::ToolPosition(_) => {
                    v * if p.is_angle(chain) {
                        GENERIC_ANGLE_RAD
                    } else {
                        GENERIC_LENGTH_MM
                    }
                }
                _ => 0.0,
            }
        })
        .collect();
    let s = State::of(chain).retract(&layout, &delta);
    chain.with(
        s.joints,
        s.base,
        Pose::new(chain.flange_from_tool.rotation, s.tool),
    )
}

/// The identifiability analysis of `candidates` for the model's structure
/// alone: at [`generic_model`] over [`generic_configurations`], without
/// noise. What it drops no data can identify; what it keeps, enough
/// generic samples can.
pub fn structure(chain: &Chain, candidates: &[Parameter]) -> Result<analysis::Analysis> {
    let generic = generic_model(chain)?;
    let layout = chain.identification_parameters();
    let cols: Vec<usize> = candidates
        .iter()
        .map(|p| {
            layout
                .iter()
                .position(|x| x == p)
                .expect("a chain parameter")
        })
        .collect();
    let configs = generic_configurations(chain, candidates.len().max(12) + 6);
    let problem = Problem {
        nominal: &generic,
        layout,
    };
    let samples: Vec<Sample> = configs
        .into_iter()
        .map(|joints| Sample {
            joints,
            position: Vector3::zeros(),
        })
        .collect();
    let (_, j) = problem.evaluate(&State::of(&generic), &samples, Some(&cols))?;
    analysis::analyse(&j.expect("asked for"), 0.0, &drop_order(chain, candidates))
        .ok_or_else(|| Error::singular("the SVD of the identification Jacobian did not converge"))
}

fn check_samples(chain: &Chain, name: &str, samples: &[Sample]) -> Result<()> {
    for (i, s) in samples.iter().enumerate() {
        chain.check_joints(&format!("{name}[{i}].joints"), &s.joints)?;
        ensure_finite(&format!("{name}[{i}].position"), s.position.as_slice())?;
    }
    Ok(())
}

/// The reason text of a dropped parameter.
fn reason(partners: &[String], d: &analysis::Dropped, structural: bool, tolerance: f64) -> String {
    let list = |v: &[String]| match v.len() {
        0 => String::new(),
        1 => v[0].clone(),
        _ => format!("{} and {}", v[..v.len() - 1].join(", "), v[v.len() - 1]),
    };
    if partners.is_empty() {
        return if structural {
            "has no effect on the tool position in any configuration".into()
        } else {
            "has no effect on the tool position in these samples' configurations".into()
        };
    }
    let what = if partners.len() == 1 {
        format!("moves the tool exactly as {} does", partners[0])
    } else {
        format!(
            "moves the tool exactly as a combination of {} does",
            list(partners)
        )
    };
    if d.exact && structural {
        format!("{what} (in every configuration: the model's structure)")
    } else if d.exact {
        format!("{what} in these samples' configurations (they never separate them)")
    } else {
        format!(
            "the samples cannot separate it from {}: the combination's relative singular \
             value {:.2e} is under the tolerance {tolerance:.2e} set by the noise and the \
             number of samples",
            list(partners),
            d.relative_effect
        )
    }
}

/// The identification (module doc). `nominal` is the robot's nominal model
/// (its base is used as the start when the base is not all refined),
/// `samples` the measurements, `validation` measurements kept out of the
/// fit (may be empty), `refine` from [`parse_refine`].
pub fn estimate(
    nominal: &Chain,
    samples: &[Sample],
    validation: &[Sample],
    refine: &[Parameter],
    opts: &Options,
) -> Result<Estimate> {
    check_samples(nominal, "samples", samples)?;
    check_samples(nominal, "validation", validation)?;
    if let Some(s) = opts.noise {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid("noise", "must be a finite number > 0 (mm)"));
        }
    }
    if opts.max_iterations == 0 {
        return Err(Error::invalid("max_iterations", "must be at least 1"));
    }
    let layout = nominal.identification_parameters();
    let mut refined: Vec<Parameter> = Vec::new();
    for p in refine {
        if !layout.contains(p) {
            return Err(Error::invalid(
                "refine",
                format!("`{}` is not a parameter of this robot", p.name()),
            ));
        }
        if !refined.contains(p) {
            refined.push(*p);
        }
    }
    if refined.is_empty() {
        return Err(Error::invalid("refine", "must name at least one parameter"));
    }
    refined.sort_by_key(|p| layout.iter().position(|x| x == p));
    let warnings = beta_warnings(nominal);

    // the model's structure: how many parameters any data could identify
    let structural = structure(nominal, &refined)?;
    let identifiable = structural.identified.len();
    if 3 * samples.len() <= identifiable {
        let needed = identifiable / 3 + 1;
        return Err(Error::too_few(
            format!(
                "{} samples give {} coordinates for {identifiable} identifiable parameters \
                 (and one more to estimate the noise): at least {needed} samples are needed",
                samples.len(),
                3 * samples.len()
            ),
            samples.len(),
            needed,
        ));
    }
    let structural_dropped: Vec<Parameter> = structural
        .dropped
        .iter()
        .map(|d| refined[d.index])
        .collect();

    // the start
    let problem = Problem {
        nominal,
        layout: layout.clone(),
    };
    let mut start = State::of(nominal);
    let all_base = (0..3).all(|k| {
        refined.contains(&Parameter::BasePosition(k))
            && refined.contains(&Parameter::BaseRotation(k))
    });
    if all_base {
        let measured: Vec<Vector3<f64>> = samples.iter().map(|s| s.position).collect();
        check_geometry("samples", &measured, 3)?;
        let mut own = start.clone();
        own.base = Pose::identity();
        let model: Vec<Vector3<f64>> = {
            let c = problem.chain(&own)?;
            samples
                .iter()
                .map(|s| c.forward_unchecked(&s.joints).translation)
                .collect()
        };
        start.base = points::closed_form(&measured, &model)?;
    }
    let cols_of = |ps: &[Parameter]| -> Vec<usize> {
        ps.iter()
            .map(|p| layout.iter().position(|x| x == p).expect("in layout"))
            .collect()
    };
    let refined_cols = cols_of(&refined);

    // before: nominal joints, base and tool as refine allows
    let outer: Vec<usize> = refined_cols
        .iter()
        .copied()
        .filter(|&k| !matches!(layout[k], Parameter::Joint { .. }))
        .collect();
    let before_state = levenberg_marquardt(
        &problem,
        samples,
        start.clone(),
        &outer,
        opts.max_iterations,
    )?
    .state;

    // round 0: every parameter the structure allows, from the start (the
    // start may sit where some are redundant to first order, e.g. a tool
    // point on the last axis; the damped steps cross it)
    let rows = 3 * samples.len();
    let order = drop_order(nominal, &refined);
    let round0: Vec<usize> = structural
        .identified
        .iter()
        .map(|&c| refined_cols[c])
        .collect();
    let first = levenberg_marquardt(
        &problem,
        samples,
        start.clone(),
        &round0,
        opts.max_iterations,
    )?;
    let sigma0 = opts
        .noise
        .unwrap_or_else(|| (first.cost / rows.saturating_sub(round0.len()).max(1) as f64).sqrt());
    // identifiability where the data put the model: rounding and noise
    let (_, j1) = problem.evaluate(&first.state, samples, Some(&refined_cols))?;
    let noise_term = sigma0 / (RESOLUTION_MM * (rows as f64).sqrt());
    let an = analysis::analyse(&j1.expect("asked for"), noise_term, &order).ok_or_else(|| {
        Error::singular("the SVD of the identification Jacobian did not converge")
    })?;
    let cols: Vec<usize> = an.identified.iter().map(|&c| refined_cols[c]).collect();
    let solved = match (cols == round0, first.converged) {
        (true, true) => first,
        (true, false) => {
            levenberg_marquardt(&problem, samples, first.state, &cols, opts.max_iterations)?
        }
        (false, _) => {
            levenberg_marquardt(&problem, samples, start.clone(), &cols, opts.max_iterations)?
        }
    }
    .require()?;
    let params = problem.params(&cols);
    let p = cols.len();
    if rows <= p {
        return Err(Error::too_few(
            format!(
                "{} samples give {rows} coordinates for {p} parameters",
                samples.len()
            ),
            samples.len(),
            p / 3 + 1,
        ));
    }

    // quality at the solution
    let (r, j) = problem.evaluate(&solved.state, samples, Some(&cols))?;
    let j = j.expect("asked for");
    let dof = rows - p;
    let (sigma, sigma_given) = match opts.noise {
        Some(s) => (s, true),
        None => ((r.norm_squared() / dof as f64).sqrt(), false),
    };
    let norms = analysis::column_norms(&j);
    let mut js = j.clone();
    for c in 0..p {
        let n = norms[c];
        if n > 0.0 {
            js.column_mut(c).unscale_mut(n);
        }
    }
    let (sv, _) = analysis::right_svd(&js).ok_or_else(|| {
        Error::singular("the SVD of the identification Jacobian did not converge")
    })?;
    let smin = sv.min();
    let condition_number = if smin > 0.0 {
        sv.max() / smin
    } else {
        f64::INFINITY
    };
    let a = js.transpose() * &js;
    let inv_s = a
        .cholesky()
        .filter(|_| condition_number.is_finite() && condition_number < 1e12)
        .ok_or_else(|| {
            Error::ill_conditioned(
                format!(
                    "the identified parameters' scaled Jacobian is singular at the solution \
                     (condition number {condition_number:.3e})"
                ),
                condition_number,
            )
        })?
        .inverse();
    // (JᵀJ)⁻¹ = S (S JᵀJ S)⁻¹ S
    let mut inv = inv_s;
    for a_ in 0..p {
        for b in 0..p {
            inv[(a_, b)] /= norms[a_] * norms[b];
        }
    }
    let covariance = &inv * (sigma * sigma);

    // leave-one-out in the linearised form
    let mut loo = Vec::with_capacity(samples.len());
    for k in 0..samples.len() {
        let jk = j.rows(3 * k, 3);
        let h = jk * &inv * jk.transpose();
        let i_h = Matrix3::identity() - Matrix3::from_fn(|a_, b| h[(a_, b)]);
        let rk = r.fixed_rows::<3>(3 * k).into_owned();
        loo.push(i_h.try_inverse().map(|m| (m * rk).norm()));
    }
    let leave_one_out = loo_summary(loo);

    let robot = problem.chain(&solved.state)?;
    let before_robot = problem.chain(&before_state)?;
    let residuals = norms3(&r);
    let (r_before, _) = problem.evaluate(&before_state, samples, None)?;
    let validation_fit = |c: &Chain| -> Vec<f64> {
        validation
            .iter()
            .map(|s| (c.forward_unchecked(&s.joints).translation - s.position).norm())
            .collect()
    };
    let validation_residuals = validation_fit(&robot);
    let (validation_before, validation_after) = if validation.is_empty() {
        (None, None)
    } else {
        (
            Some(Fit::of(&validation_fit(&before_robot))),
            Some(Fit::of(&validation_residuals)),
        )
    };
    let nominal_state = State::of(nominal);
    let parameters = params
        .iter()
        .enumerate()
        .map(|(k, p)| ParameterEstimate {
            parameter: *p,
            name: p.name(),
            nominal: nominal_state.value(*p),
            estimated: solved.state.value(*p),
            std: covariance[(k, k)].max(0.0).sqrt(),
        })
        .collect();
    let unidentifiable = an
        .dropped
        .iter()
        .map(|d| {
            let parameter = refined[d.index];
            let partners: Vec<String> =
                d.partners.iter().map(|(c, _)| refined[*c].name()).collect();
            let is_structural = structural_dropped.contains(&parameter);
            Unidentifiable {
                parameter,
                name: parameter.name(),
                reason: reason(&partners, d, is_structural, an.relative_tolerance),
                partners,
                relative_effect: d.relative_effect,
                structural: is_structural,
            }
        })
        .collect();
    Ok(Estimate {
        robot,
        before_robot,
        parameters,
        unidentifiable,
        covariance,
        condition_number,
        relative_singular_values: an.relative_singular_values.clone(),
        relative_tolerance: an.relative_tolerance,
        sigma,
        sigma_given,
        chi2: r.norm_squared() / (sigma * sigma),
        dof,
        residuals: residuals.clone(),
        before: Fit::of(&norms3(&r_before)),
        after: Fit::of(&residuals),
        validation_before,
        validation_after,
        validation_residuals,
        leave_one_out,
        iterations: solved.iterations,
        warnings,
    })
}

/// [`Validation`] from per-sample prediction errors.
fn loo_summary(errors: Vec<Option<f64>>) -> Validation {
    let (mut ss, mut count, mut worst, mut worst_error) = (0.0, 0usize, 0usize, f64::NEG_INFINITY);
    for (k, e) in errors.iter().enumerate() {
        if let Some(e) = e {
            ss += e * e;
            count += 1;
            if *e > worst_error {
                worst_error = *e;
                worst = k;
            }
        }
    }
    Validation {
        loo_rms: if count > 0 {
            (ss / count as f64).sqrt()
        } else {
            f64::NAN
        },
        worst,
        worst_error: worst_error.max(0.0),
        errors,
    }
}
