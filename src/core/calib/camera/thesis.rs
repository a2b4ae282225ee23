//! The thesis' camera model (3.15–3.19): a distortion-free pinhole with
//! focal length `f` (mm), pixel scales `α1, α2` (pixel/mm) and a principal
//! point `[u0, v0]` (px):
//!
//! ```text
//! [u, v] = f / z_c · diag(α1, α2) · [x_c, y_c] + [u0, v0]
//! ```
//!
//! As a [`LensModel`] its parameters are the matrix `fx = f α1`,
//! `fy = f α2`, `cx = u0`, `cy = v0`; `f` itself is kept (a change of the
//! matrix changes the scales), so the model stays what the user gave.

use nalgebra::{Matrix2x3, Vector2, Vector3};

use super::lens::{LensModel, ParameterJacobian, MATRIX_NAMES, MIN_DEPTH_MM};
use crate::core::error::{ensure_finite, Error, Result};

/// The thesis' lens: focal length, pixel scales and principal point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThesisLens {
    /// Focal length `f` (mm), > 0.
    pub focal_length: f64,
    /// Pixel scales `[α1, α2]` (pixel/mm), > 0.
    pub scale: [f64; 2],
    /// Principal point `[u0, v0]` (px).
    pub principal_point: [f64; 2],
}

impl ThesisLens {
    /// `fx = f α1` (px).
    #[inline]
    pub fn fx(&self) -> f64 {
        self.focal_length * self.scale[0]
    }

    /// `fy = f α2` (px).
    #[inline]
    pub fn fy(&self) -> f64 {
        self.focal_length * self.scale[1]
    }
}

impl LensModel for ThesisLens {
    fn name(&self) -> &'static str {
        "thesis"
    }

    fn validate(&self) -> Result<()> {
        ensure_finite("focal_length", &[self.focal_length])?;
        if self.focal_length <= 0.0 {
            return Err(Error::invalid("focal_length", "must be > 0 mm"));
        }
        ensure_finite("scale", &self.scale)?;
        for (k, s) in self.scale.iter().enumerate() {
            if *s <= 0.0 {
                return Err(Error::invalid(
                    format!("scale[{k}]"),
                    "must be > 0 pixel/mm",
                ));
            }
        }
        ensure_finite("principal_point", &self.principal_point)
    }

    fn parameter_names(&self) -> &'static [&'static str] {
        &MATRIX_NAMES
    }

    fn parameters(&self) -> Vec<f64> {
        vec![
            self.fx(),
            self.fy(),
            self.principal_point[0],
            self.principal_point[1],
        ]
    }

    fn with_parameters(&self, v: &[f64]) -> Self {
        ThesisLens {
            focal_length: self.focal_length,
            scale: [v[0] / self.focal_length, v[1] / self.focal_length],
            principal_point: [v[2], v[3]],
        }
    }

    #[inline]
    fn try_project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z.is_nan() || p.z <= MIN_DEPTH_MM {
            return None;
        }
        let iz = 1.0 / p.z;
        Some(Vector2::new(
            self.fx() * p.x * iz + self.principal_point[0],
            self.fy() * p.y * iz + self.principal_point[1],
        ))
    }

    /// `∂[u, v]/∂p = [[fx/z, 0, −fx x/z²], [0, fy/z, −fy y/z²]]`.
    #[inline]
    fn try_project_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let uv = self.try_project(p)?;
        let (fx, fy) = (self.fx(), self.fy());
        let iz = 1.0 / p.z;
        let j = Matrix2x3::new(
            fx * iz,
            0.0,
            -fx * p.x * iz * iz,
            0.0,
            fy * iz,
            -fy * p.y * iz * iz,
        );
        Some((uv, j))
    }

    /// `∂u/∂fx = x/z`, `∂v/∂fy = y/z`, `∂u/∂cx = ∂v/∂cy = 1`.
    fn project_derivatives(
        &self,
        p: &Vector3<f64>,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>, ParameterJacobian)> {
        let (uv, j) = self.project_jacobian(p)?;
        let mut d = ParameterJacobian::zeros();
        d[(0, 0)] = p.x / p.z;
        d[(1, 1)] = p.y / p.z;
        d[(0, 2)] = 1.0;
        d[(1, 3)] = 1.0;
        Ok((uv, j, d))
    }

    /// `[(u − u0)/(f α1), (v − v0)/(f α2)]`.
    #[inline]
    fn normalised(&self, m: &Vector2<f64>) -> Result<Vector2<f64>> {
        Ok(Vector2::new(
            (m.x - self.principal_point[0]) / self.fx(),
            (m.y - self.principal_point[1]) / self.fy(),
        ))
    }
}
