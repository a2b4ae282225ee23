//! The lens model interface: one trait, [`LensModel`], and the registry
//! enum [`Lens`] that the camera and every estimator hold. A lens maps a
//! point in camera coordinates (x right, y down, z along the optical axis,
//! mm; only its direction matters) to pixels, gives the Jacobians of that
//! map with respect to the point and to each of its intrinsic parameters,
//! and maps a pixel back to its ray.
//!
//! The parameters of every model start with the matrix `[fx, fy, cx, cy]`
//! (px) and continue with its distortion coefficients in the model's own
//! order, so that `refine: "matrix"` is always columns 0..4 and
//! `"distortion"` columns 4.. of [`LensModel::project_derivatives`].
//!
//! Adding a model: a file with a type implementing [`LensModel`] and one
//! line in the [`lens_registry!`] invocation below. Nothing else names the
//! models.

use nalgebra::{Matrix2x3, SMatrix, Vector2, Vector3};

use crate::core::error::{Error, Result};

pub use super::fisheye::FisheyeLens;
pub use super::pinhole::PinholeLens;
pub use super::thesis::ThesisLens;

/// Most intrinsic parameters a model has: the matrix (4) and OpenCV's 14
/// distortion coefficients.
pub const MAX_LENS_PARAMETERS: usize = 18;

/// `∂[u, v]/∂θ_k` (px per unit of parameter `k`), column `k` for parameter
/// `k`; the columns past the model's parameter count are zero.
pub type ParameterJacobian = SMatrix<f64, 2, MAX_LENS_PARAMETERS>;

/// The names of the matrix parameters, the first four of every model.
pub const MATRIX_NAMES: [&str; 4] = ["fx", "fy", "cx", "cy"];

/// A lens: the map from camera coordinates to pixels and back.
pub trait LensModel: Copy + std::fmt::Debug + PartialEq {
    /// The model's name in the API (`"thesis"`, `"pinhole"`, `"fisheye"`).
    fn name(&self) -> &'static str;

    /// Checks the parameters (finite, `fx, fy > 0`, the model's own
    /// constraints); [`Error::InvalidInput`] naming the field otherwise.
    fn validate(&self) -> Result<()>;

    /// The names of the intrinsic parameters, `fx, fy, cx, cy` first and
    /// then the distortion coefficients (e.g. `k1`, `p1`, `tau_x`).
    fn parameter_names(&self) -> &'static [&'static str];

    /// How many intrinsic parameters there are.
    fn parameter_count(&self) -> usize {
        self.parameter_names().len()
    }

    /// The values of [`LensModel::parameter_names`], in that order.
    fn parameters(&self) -> Vec<f64>;

    /// The same model with the parameters `values` (all of them, in the
    /// order of [`LensModel::parameter_names`]); not validated.
    fn with_parameters(&self, values: &[f64]) -> Self;

    /// The image `[u, v]` (px) of a point `p` in camera coordinates, `None`
    /// when `p` is not in front of the camera (`z ≤` [`MIN_DEPTH_MM`]) or
    /// outside the model's domain (the estimators' inner loops).
    fn try_project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>>;

    /// The image and its Jacobian `∂[u, v]/∂p` (px per mm), `None` as
    /// [`LensModel::try_project`].
    fn try_project_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)>;

    /// Why `p` has no image ([`Error::NotVisible`] on field `point`).
    fn why_not_visible(&self, p: &Vector3<f64>) -> Error {
        match in_front(p) {
            Err(e) => e,
            Ok(()) => Error::not_visible("point", "is outside the lens model's domain"),
        }
    }

    /// The image `[u, v]` (px) of a point `p` in camera coordinates.
    /// [`Error::NotVisible`] on field `point` when `p` is not in front of
    /// the camera (`z ≤ 0`) or outside the model's domain.
    #[inline]
    fn project(&self, p: &Vector3<f64>) -> Result<Vector2<f64>> {
        self.try_project(p).ok_or_else(|| self.why_not_visible(p))
    }

    /// The image and its Jacobian `∂[u, v]/∂p` (px per mm).
    #[inline]
    fn project_jacobian(&self, p: &Vector3<f64>) -> Result<(Vector2<f64>, Matrix2x3<f64>)> {
        self.try_project_jacobian(p)
            .ok_or_else(|| self.why_not_visible(p))
    }

    /// The image, `∂[u, v]/∂p` and `∂[u, v]/∂θ` (every intrinsic
    /// parameter, in the order of [`LensModel::parameter_names`]).
    fn project_derivatives(
        &self,
        p: &Vector3<f64>,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>, ParameterJacobian)>;

    /// The normalised coordinates `[x/z, y/z]` of the ray that the pixel
    /// `image` sees (the inverse of the distortion; iterative where it has
    /// no closed form). [`Error::NotConverged`] when the inverse is not
    /// found to 1e-12, [`Error::NotVisible`] on field `image` when the
    /// pixel has no ray in front of the camera.
    fn normalised(&self, image: &Vector2<f64>) -> Result<Vector2<f64>>;

    /// The unit direction (camera coordinates, `z > 0`) of the ray the
    /// pixel `image` sees.
    fn unproject(&self, image: &Vector2<f64>) -> Result<Vector3<f64>> {
        let m = self.normalised(image)?;
        Ok(Vector3::new(m.x, m.y, 1.0).normalize())
    }

    /// The matrix `[fx, fy, cx, cy]` (px).
    fn matrix(&self) -> [f64; 4] {
        let p = self.parameters();
        [p[0], p[1], p[2], p[3]]
    }
}

/// Depth `z_c` (mm) at or below which a point is taken as behind the camera
/// or on its plane: it has no image.
pub const MIN_DEPTH_MM: f64 = 1e-6;

/// Checks `z > MIN_DEPTH_MM` of a point in camera coordinates for a central
/// lens ([`Error::NotVisible`] on `point` otherwise).
#[inline]
pub(crate) fn in_front(p: &Vector3<f64>) -> Result<()> {
    if p.z > MIN_DEPTH_MM && p.iter().all(|v| v.is_finite()) {
        Ok(())
    } else if !p.iter().all(|v| v.is_finite()) {
        Err(Error::invalid("point", "must be finite"))
    } else {
        Err(Error::not_visible(
            "point",
            format!(
                "is at depth z_c = {:.6e} mm, behind the camera or on its plane (depth must exceed {MIN_DEPTH_MM:e} mm)",
                p.z
            ),
        ))
    }
}

/// Checks the matrix part of a model: finite, `fx, fy > 0`.
pub(crate) fn check_matrix(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<()> {
    for (name, v) in [("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)] {
        if !v.is_finite() {
            return Err(Error::invalid(
                format!("matrix.{name}"),
                "must be a finite number (px)",
            ));
        }
    }
    for (name, v) in [("fx", fx), ("fy", fy)] {
        if v <= 0.0 {
            return Err(Error::invalid(format!("matrix.{name}"), "must be > 0 px"));
        }
    }
    Ok(())
}

/// Builds the registry enum [`Lens`] and its [`LensModel`] implementation,
/// which forwards every method to the model it holds.
macro_rules! lens_registry {
    ($($variant:ident($ty:ty),)*) => {
        /// One of the lens models (the registry: one line per model).
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub enum Lens {
            $($variant($ty),)*
        }

        $(impl From<$ty> for Lens {
            fn from(m: $ty) -> Lens {
                Lens::$variant(m)
            }
        })*

        impl LensModel for Lens {
            fn name(&self) -> &'static str {
                match self { $(Lens::$variant(m) => m.name(),)* }
            }
            fn validate(&self) -> Result<()> {
                match self { $(Lens::$variant(m) => m.validate(),)* }
            }
            fn parameter_names(&self) -> &'static [&'static str] {
                match self { $(Lens::$variant(m) => m.parameter_names(),)* }
            }
            fn parameters(&self) -> Vec<f64> {
                match self { $(Lens::$variant(m) => m.parameters(),)* }
            }
            fn with_parameters(&self, values: &[f64]) -> Self {
                match self { $(Lens::$variant(m) => Lens::$variant(m.with_parameters(values)),)* }
            }
            #[inline]
            fn try_project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
                match self { $(Lens::$variant(m) => m.try_project(p),)* }
            }
            #[inline]
            fn try_project_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
                match self { $(Lens::$variant(m) => m.try_project_jacobian(p),)* }
            }
            fn why_not_visible(&self, p: &Vector3<f64>) -> Error {
                match self { $(Lens::$variant(m) => m.why_not_visible(p),)* }
            }
            fn project_derivatives(
                &self,
                p: &Vector3<f64>,
            ) -> Result<(Vector2<f64>, Matrix2x3<f64>, ParameterJacobian)> {
                match self { $(Lens::$variant(m) => m.project_derivatives(p),)* }
            }
            fn normalised(&self, image: &Vector2<f64>) -> Result<Vector2<f64>> {
                match self { $(Lens::$variant(m) => m.normalised(image),)* }
            }
            fn unproject(&self, image: &Vector2<f64>) -> Result<Vector3<f64>> {
                match self { $(Lens::$variant(m) => m.unproject(image),)* }
            }
            fn matrix(&self) -> [f64; 4] {
                match self { $(Lens::$variant(m) => m.matrix(),)* }
            }
        }
    };
}

lens_registry! {
    Thesis(ThesisLens),
    Pinhole(PinholeLens),
    Fisheye(FisheyeLens),
}
