//! Typed numerical errors: each carries the numbers that show why.

use thiserror::Error;

/// Errors of the numerical core.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Error {
    /// The input does not determine the unknowns (too few points, coincident
    /// or collinear points, ...).
    #[error("degenerate points: {reason}")]
    Degenerate { reason: String },
    /// A linear system or a parameterisation is singular at this point.
    #[error("singular: {reason}")]
    Singular { reason: String },
    /// An iteration stopped before meeting its tolerance.
    #[error("not converged after {iterations} iterations (residual {residual:e}, tolerance {tolerance:e})")]
    NotConverged {
        iterations: usize,
        residual: f64,
        tolerance: f64,
    },
    /// A value is out of its domain (non-finite number, zero-norm
    /// quaternion, wrong length, ...). `field` names the offending input.
    #[error("{field}: {reason}")]
    InvalidInput { field: String, reason: String },
    /// A pose cannot be reached by the chain; `sample` names the trajectory
    /// sample when the pose was one of a path.
    #[error("unreachable{}: position error {position_error:e} mm, orientation error {orientation_error:e} rad", sample.map(|k| format!(" at sample {k}")).unwrap_or_default())]
    Unreachable {
        sample: Option<usize>,
        position_error: f64,
        orientation_error: f64,
    },
}

impl Error {
    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidInput {
            field: field.into(),
            reason: reason.into(),
        }
    }
    /// Shorthand for [`Error::Degenerate`].
    pub fn degenerate(reason: impl Into<String>) -> Self {
        Error::Degenerate {
            reason: reason.into(),
        }
    }
    /// Shorthand for [`Error::Singular`].
    pub fn singular(reason: impl Into<String>) -> Self {
        Error::Singular {
            reason: reason.into(),
        }
    }
}

/// Result of the numerical core.
pub type Result<T> = std::result::Result<T, Error>;

/// Fails with [`Error::InvalidInput`] unless every value is finite.
pub fn ensure_finite(field: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::invalid(
            format!("{field}[{i}]"),
            "must be a finite number",
        )),
    }
}

/// [`ensure_finite`] on item `i` of the list `name` (field `name[i]`); the
/// field name is only formatted when the check fails, so it can run in
/// per-point loops.
pub fn ensure_finite_at(name: &str, i: usize, values: &[f64]) -> Result<()> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        ensure_finite(&format!("{name}[{i}]"), values)
    }
}
