//! Levenberg–Marquardt over a problem with a run-time number of parameters
//! (the camera calibration's 6 to 30-odd), with Marquardt's scaling:
//! `(JᵀJ + λ D) δ = −Jᵀr`, `D = diag(JᵀJ)` (so the damping is invariant to
//! the parameters' units: mm, rad, px, dimensionless coefficients), λ
//! lowered after a step whose gain ratio is positive (Nielsen's rule) and
//! raised and the step retried otherwise. It stops when the undamped
//! (Gauss–Newton) step is below the tolerance relative to each parameter's
//! magnitude, or its predicted decrease of the cost is below rounding, or
//! no damped step decreases the cost any more.

use nalgebra::{DMatrix, DVector};

use crate::core::error::{Error, Result};
use crate::core::lsq::Stopping;

/// A least-squares problem `‖r(x)‖²` with a local parameterisation.
pub(crate) trait DenseProblem {
    type State: Clone;
    /// Number of local parameters.
    fn parameters(&self) -> usize;
    /// Number of scalar residuals.
    fn residual_count(&self) -> usize;
    /// `r(x)`; `Err` with the reason where it is not defined (a point
    /// without an image).
    fn residuals(&self, x: &Self::State, r: &mut DVector<f64>) -> std::result::Result<(), String>;
    /// `r(x)` and `J = ∂r/∂δ` at `δ = 0`.
    fn linearize(&self, x: &Self::State, r: &mut DVector<f64>, j: &mut DMatrix<f64>) -> Result<()>;
    /// `x ⊞ δ`; `Err` with the reason where that leaves the parameters'
    /// domain.
    fn retract(
        &self,
        x: &Self::State,
        delta: &DVector<f64>,
    ) -> std::result::Result<Self::State, String>;
    /// Each parameter's magnitude, for the relative step test.
    fn magnitudes(&self, x: &Self::State) -> DVector<f64>;
}

/// A converged (or stopped) run, with the residuals and Jacobian at `x`.
#[derive(Debug, Clone)]
pub(crate) struct DenseSolution<S> {
    pub x: S,
    pub cost: f64,
    pub residuals: DVector<f64>,
    pub jacobian: DMatrix<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// Set when the run ended against the edge of the parameters' domain:
    /// the undamped step still promised a decrease of the cost (by more
    /// than 1e-6 of it) but every step toward it left the domain; the
    /// reason of the last such step.
    pub blocked: Option<String>,
}

/// `A δ = −b` for symmetric positive semi-definite `A` (Cholesky, with a
/// tiny ridge when it fails).
fn solve(a: &DMatrix<f64>, b: &DVector<f64>) -> Option<DVector<f64>> {
    if let Some(ch) = a.clone().cholesky() {
        let x = -ch.solve(b);
        if x.iter().all(|v| v.is_finite()) {
            return Some(x);
        }
    }
    let scale = a.diagonal().amax().max(f64::MIN_POSITIVE);
    let mut r = a.clone();
    for k in 0..r.nrows() {
        r[(k, k)] += 1e-12 * scale;
    }
    let x = -r.cholesky()?.solve(b);
    x.iter().all(|v| v.is_finite()).then_some(x)
}

pub(crate) fn levenberg_marquardt<P: DenseProblem>(
    problem: &P,
    x0: P::State,
    stop: Stopping,
) -> Result<DenseSolution<P::State>> {
    let n = problem.parameters();
    let m = problem.residual_count();
    let mut r = DVector::zeros(m);
    let mut j = DMatrix::zeros(m, n);
    let mut x = x0;
    problem.linearize(&x, &mut r, &mut j)?;
    let mut cost = r.norm_squared();
    if !cost.is_finite() {
        return Err(Error::invalid(
            "initial",
            "the cost at the start is not finite",
        ));
    }
    let mut lambda = 1e-3;
    let mut nu = 2.0;
    let mut iterations = 1;
    let mut converged = false;
    let mut blocked = None;
    let mut trial = DVector::zeros(m);
    'outer: while iterations <= stop.max_iterations {
        let a = j.transpose() * &j;
        let g = j.transpose() * &r;
        let dmax = a.diagonal().amax().max(f64::MIN_POSITIVE);
        let d: Vec<f64> = a.diagonal().iter().map(|v| v.max(1e-12 * dmax)).collect();
        // the undamped step: the stopping test
        let mut promised = 0.0;
        if let Some(gn) = solve(&a, &g) {
            let mag = problem.magnitudes(&x);
            let small = (0..n).all(|k| gn[k].abs() <= stop.tolerance * (1.0 + mag[k].abs()));
            let predicted = -gn.dot(&g);
            promised = predicted;
            if small || cost == 0.0 || predicted <= 1e-15 * cost {
                if let Ok(xg) = problem.retract(&x, &gn) {
                    if problem.residuals(&xg, &mut trial).is_ok() && trial.norm_squared() <= cost {
                        x = xg;
                        problem.linearize(&x, &mut r, &mut j)?;
                        cost = r.norm_squared();
                    }
                }
                converged = true;
                break;
            }
        }
        let mut outside: Option<String> = None;
        for _ in 0..60 {
            let mut damped = a.clone();
            for k in 0..n {
                damped[(k, k)] += lambda * d[k];
            }
            let accepted = solve(&damped, &g).and_then(|delta| {
                let xn = match problem.retract(&x, &delta) {
                    Ok(xn) => xn,
                    Err(why) => {
                        outside = Some(why);
                        return None;
                    }
                };
                if let Err(why) = problem.residuals(&xn, &mut trial) {
                    outside = Some(why);
                    return None;
                }
                let c_new = trial.norm_squared();
                let predicted = -(2.0 * delta.dot(&g) + delta.dot(&(&a * &delta)));
                let rho = if predicted > 0.0 {
                    (cost - c_new) / predicted
                } else {
                    -1.0
                };
                (c_new.is_finite() && rho > 0.0).then_some((xn, rho))
            });
            match accepted {
                Some((xn, rho)) => {
                    x = xn;
                    problem.linearize(&x, &mut r, &mut j)?;
                    cost = r.norm_squared();
                    lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                    nu = 2.0;
                    iterations += 1;
                    continue 'outer;
                }
                None => {
                    lambda *= nu;
                    nu *= 2.0;
                    if lambda.partial_cmp(&1e16) != Some(std::cmp::Ordering::Less) {
                        // no damped step decreases the cost: a stationary
                        // point to working precision, unless the undamped
                        // step still promised a real decrease and the
                        // steps were refused for leaving the domain
                        if promised > 1e-6 * cost {
                            blocked = outside.take();
                        }
                        converged = blocked.is_none();
                        break 'outer;
                    }
                }
            }
        }
        converged = true;
        break;
    }
    Ok(DenseSolution {
        x,
        cost,
        residuals: r,
        jacobian: j,
        iterations: iterations.min(stop.max_iterations),
        converged,
        blocked,
    })
}
