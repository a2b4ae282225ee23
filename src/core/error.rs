//! Typed numerical errors: each carries the numbers that show why.

use thiserror::Error;

/// Errors of the numerical core.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Error {
    /// The input does not determine the unknowns (too few points, coincident
    /// or collinear points, ...). The numbers that show why are fields, as
    /// far as the check that failed knows them; `reason` says it in words.
    #[error("degenerate points: {reason}")]
    Degenerate {
        reason: String,
        /// How many points (pairs, image points) were given, when too few.
        given: Option<usize>,
        /// How many are needed at least, when too few.
        needed: Option<usize>,
        /// Singular values (mm, descending) of the centred point set, when
        /// its shape (coincident, collinear) is the reason.
        singular_values: Option<[f64; 3]>,
    },
    /// A linear system or a parameterisation is singular at this point.
    #[error("singular: {reason}")]
    Singular {
        reason: String,
        /// Condition number `λ_max / λ_min` of the matrix found singular
        /// (∞ when exactly singular), when one was computed.
        condition_number: Option<f64>,
        /// The item (pair, image point, trajectory sample) at which it is
        /// singular, when it is one item's.
        index: Option<usize>,
    },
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
    /// A point has no image: behind the camera (`z_c ≤ 0` without a port),
    /// or not beyond a flat port's outer surface (between the centre and
    /// the window, or inside the glass), or its ray leaves the lens model's
    /// domain. `field` names the point (`point`, `points[i]`,
    /// `samples[i]`); `reason` gives the numbers.
    #[error("{field}: not visible: {reason}")]
    NotVisible { field: String, reason: String },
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
    /// Shorthand for [`Error::NotVisible`].
    pub fn not_visible(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::NotVisible {
            field: field.into(),
            reason: reason.into(),
        }
    }
    /// The same error with its `field` (of [`Error::InvalidInput`] or
    /// [`Error::NotVisible`]) replaced by `field`; other errors unchanged.
    /// Lets a per-point routine report `point` and its caller `points[i]`.
    pub fn at_field(self, field: impl Into<String>) -> Self {
        match self {
            Error::InvalidInput { reason, .. } => Error::InvalidInput {
                field: field.into(),
                reason,
            },
            Error::NotVisible { reason, .. } => Error::NotVisible {
                field: field.into(),
                reason,
            },
            other => other,
        }
    }
    /// [`Error::Degenerate`] with no numbers beyond the message.
    pub fn degenerate(reason: impl Into<String>) -> Self {
        Error::Degenerate {
            reason: reason.into(),
            given: None,
            needed: None,
            singular_values: None,
        }
    }
    /// [`Error::Degenerate`]: `given` points where `needed` are required.
    pub fn too_few(reason: impl Into<String>, given: usize, needed: usize) -> Self {
        Error::Degenerate {
            reason: reason.into(),
            given: Some(given),
            needed: Some(needed),
            singular_values: None,
        }
    }
    /// [`Error::Degenerate`] for the shape of a point set, with the
    /// singular values (mm, descending) of its centred points.
    pub fn degenerate_shape(reason: impl Into<String>, singular_values: [f64; 3]) -> Self {
        Error::Degenerate {
            reason: reason.into(),
            given: None,
            needed: None,
            singular_values: Some(singular_values),
        }
    }
    /// [`Error::Singular`] with no numbers beyond the message.
    pub fn singular(reason: impl Into<String>) -> Self {
        Error::Singular {
            reason: reason.into(),
            condition_number: None,
            index: None,
        }
    }
    /// [`Error::Singular`] of a matrix with this condition number.
    pub fn ill_conditioned(reason: impl Into<String>, condition_number: f64) -> Self {
        Error::Singular {
            reason: reason.into(),
            condition_number: Some(condition_number),
            index: None,
        }
    }
    /// [`Error::Singular`] at item `index` (pair, image point, sample).
    pub fn singular_at(reason: impl Into<String>, index: usize) -> Self {
        Error::Singular {
            reason: reason.into(),
            condition_number: None,
            index: Some(index),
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
