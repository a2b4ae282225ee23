//! The general camera: a lens model ([`Lens`]), an optional flat port
//! ([`FlatPort`]) and the camera's pose in E_b (`base_from_camera`; camera
//! frame x right, y down, z along the optical axis, as OpenCV). The
//! thesis' camera (3.13–3.19) is the [`ThesisLens`] without a port,
//! [`Camera::new`].
//!
//! A point `p_b` in E_b has camera coordinates `p_c = R_cb (p_b − P_bc)`
//! (3.13); without a port the lens projects `p_c`, with one it projects
//! the inside direction `d_in(p_c)` of the refracted ray through it
//! ([`super::port`]). Derivatives ([`Camera::derivatives`]):
//!
//! ```text
//! ∂uv/∂p_c   = L (∂d_in/∂p_c)                   (L = ∂uv/∂d of the lens)
//! ∂uv/∂p_b   = ∂uv/∂p_c · R_cb
//! ∂uv/∂[δp; δr] = ∂uv/∂p_c · [−R_cb, R_cb [p_b − P_bc]×]
//! ```
//!
//! the last for the camera's pose perturbed on the left in E_b,
//! `R_bc' = exp([δr]×) R_bc`, `P_bc' = P_bc + δp`. Units: mm, rad, px.

use nalgebra::{Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};

use super::lens::{Lens, LensModel, ParameterJacobian, ThesisLens, MIN_DEPTH_MM};
use super::port::{FlatPort, Ray};
use crate::core::error::{ensure_finite, Error, Result};
use crate::core::pose::Pose;
use crate::core::rotation;

/// What [`Camera::derivatives_in_camera`] gives: the image (px), then
/// `∂/∂p_c`, `∂/∂(lens parameters)`, `∂/∂[d, n_x, n_y]` and `∂/∂μ_w`.
pub type InCameraDerivatives = (
    Vector2<f64>,
    Matrix2x3<f64>,
    ParameterJacobian,
    Matrix2x3<f64>,
    Vector2<f64>,
);

/// A camera fixed in the workspace: lens, optional flat port, pose in E_b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// The lens model (intrinsics and distortion).
    pub lens: Lens,
    /// The housing's flat window, in camera coordinates; `None`: the camera
    /// sees the points through one medium.
    pub port: Option<FlatPort>,
    /// The camera's pose in E_b: `p_b = R_bc p_c + P_bc` (mm).
    pub base_from_camera: Pose,
}

/// `∂[u, v]` of one point with respect to everything a camera depends on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraDerivatives {
    /// `[u, v]` (px).
    pub image: Vector2<f64>,
    /// `∂[u, v]/∂p_b` (px/mm).
    pub point: Matrix2x3<f64>,
    /// `∂[u, v]/∂[δp; δr]` of the camera's pose (left perturbation in E_b;
    /// px/mm, px/rad).
    pub pose: SMatrix<f64, 2, 6>,
    /// `∂[u, v]/∂θ` of the lens parameters ([`LensModel::parameter_names`]).
    pub lens: ParameterJacobian,
    /// `∂[u, v]/∂[d, n_x, n_y]` of the port (px/mm, px, px); zero without.
    pub port: Matrix2x3<f64>,
    /// `∂[u, v]/∂μ_w`, the water's index (px); zero without a port.
    pub outside_index: Vector2<f64>,
}

impl Camera {
    /// The thesis' camera, validated: finite numbers, `focal_length > 0`
    /// (mm), scales > 0 (pixel/mm), principal point (px), and an
    /// orthonormal rotation (to 1e-6).
    pub fn new(
        focal_length: f64,
        scale: [f64; 2],
        principal_point: [f64; 2],
        base_from_camera: Pose,
    ) -> Result<Camera> {
        Self::with_lens(
            ThesisLens {
                focal_length,
                scale,
                principal_point,
            },
            None,
            base_from_camera,
        )
    }

    /// A validated camera of any lens model, with or without a port.
    pub fn with_lens(
        lens: impl Into<Lens>,
        port: Option<FlatPort>,
        base_from_camera: Pose,
    ) -> Result<Camera> {
        let camera = Camera {
            lens: lens.into(),
            port,
            base_from_camera,
        };
        camera.validate()?;
        Ok(camera)
    }

    /// Checks the lens, the port and the pose (the fields are public, so
    /// the estimators check again).
    pub fn validate(&self) -> Result<()> {
        self.lens.validate()?;
        if let Some(p) = &self.port {
            p.validate()?;
        }
        ensure_finite(
            "pose.position",
            self.base_from_camera.translation.as_slice(),
        )?;
        ensure_finite("pose.rotation", self.base_from_camera.rotation.as_slice())?;
        let e = rotation::orthonormality_error(&self.base_from_camera.rotation);
        if e > 1e-6 {
            return Err(Error::invalid(
                "pose.rotation",
                format!("is not a rotation (orthonormality error {e:.3e})"),
            ));
        }
        Ok(())
    }

    /// The same lens and port at another pose.
    pub fn at(&self, base_from_camera: Pose) -> Camera {
        Camera {
            base_from_camera,
            ..*self
        }
    }

    /// The same camera without its port.
    pub fn without_port(&self) -> Camera {
        Camera {
            port: None,
            ..*self
        }
    }

    /// `camera_from_base = (R_cb, −R_cb P_bc)`.
    pub fn camera_from_base(&self) -> Pose {
        self.base_from_camera.inverse()
    }

    /// Whether the camera is central (no port): every ray passes through
    /// the camera centre.
    pub fn is_central(&self) -> bool {
        self.port.is_none()
    }

    pub(crate) fn projector(&self) -> Projector {
        Projector {
            camera: *self,
            camera_from_base: self.camera_from_base(),
        }
    }

    // ---------------------------------------------------- camera frame

    /// Image `[u, v]` (px) of a point in camera coordinates (mm), `None`
    /// where it has none (the estimators' inner loops).
    #[inline]
    pub fn try_image_in_camera(&self, pc: &Vector3<f64>) -> Option<Vector2<f64>> {
        match &self.port {
            None => self.lens.try_project(pc),
            Some(port) => self.lens.try_project(&port.inside_direction(pc).ok()?),
        }
    }

    /// Image and `∂[u, v]/∂p_c` (px/mm), `None` where it has none.
    #[inline]
    pub fn try_jacobian_in_camera(
        &self,
        pc: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        match &self.port {
            None => self.lens.try_project_jacobian(pc),
            Some(port) => {
                let s = port.inside_direction_derivatives(pc).ok()?;
                let (uv, l) = self.lens.try_project_jacobian(&s.direction)?;
                Some((uv, l * s.d_point))
            }
        }
    }

    /// Why a point in camera coordinates has no image.
    #[cold]
    #[inline(never)]
    fn why_not_visible(&self, pc: &Vector3<f64>) -> Error {
        match &self.port {
            None => self.lens.why_not_visible(pc),
            Some(port) => match port.inside_direction(pc) {
                Err(e) => e,
                Ok(d) => outside_field(self.lens.why_not_visible(&d), &d),
            },
        }
    }

    /// Image `[u, v]` (px) of a point in camera coordinates (mm);
    /// [`Error::NotVisible`] on `point` when it has none.
    #[inline]
    pub fn image_in_camera(&self, pc: &Vector3<f64>) -> Result<Vector2<f64>> {
        self.try_image_in_camera(pc)
            .ok_or_else(|| self.why_not_visible(pc))
    }

    /// Image and `∂[u, v]/∂p_c` (px/mm) of a point in camera coordinates.
    #[inline]
    pub fn jacobian_in_camera(&self, pc: &Vector3<f64>) -> Result<(Vector2<f64>, Matrix2x3<f64>)> {
        self.try_jacobian_in_camera(pc)
            .ok_or_else(|| self.why_not_visible(pc))
    }

    /// Image, `∂/∂p_c`, `∂/∂(lens parameters)`, `∂/∂[d, n_x, n_y]` and
    /// `∂/∂μ_w` of a point in camera coordinates.
    pub fn derivatives_in_camera(&self, pc: &Vector3<f64>) -> Result<InCameraDerivatives> {
        match &self.port {
            None => {
                let (uv, j, t) = self.lens.project_derivatives(pc)?;
                Ok((uv, j, t, Matrix2x3::zeros(), Vector2::zeros()))
            }
            Some(port) => {
                let s = port.inside_direction_derivatives(pc)?;
                let (uv, l, t) = self
                    .lens
                    .project_derivatives(&s.direction)
                    .map_err(|e| outside_field(e, &s.direction))?;
                Ok((uv, l * s.d_point, t, l * s.d_port, l * s.d_outside_index))
            }
        }
    }

    /// The ray (camera coordinates) that the pixel `image` sees: from the
    /// centre without a port, from the window's outer surface in the water
    /// with one; unit direction.
    pub fn unproject_in_camera(&self, image: &Vector2<f64>) -> Result<Ray> {
        let d = self.lens.unproject(image)?;
        match &self.port {
            None => Ok(Ray {
                origin: Vector3::zeros(),
                direction: d,
            }),
            Some(port) => port.trace(&d),
        }
    }

    // ---------------------------------------------------- E_b

    /// Camera coordinates (mm) of a point given in E_b.
    #[inline]
    pub fn in_camera(&self, point_in_base: &Vector3<f64>) -> Vector3<f64> {
        self.base_from_camera
            .rotation
            .tr_mul(&(point_in_base - self.base_from_camera.translation))
    }

    /// Image `[u, v]` (px) of a point given in E_b (mm);
    /// [`Error::NotVisible`] on `point` when it has none (behind the camera,
    /// or not beyond the port's outer surface).
    pub fn image(&self, point_in_base: &Vector3<f64>) -> Result<Vector2<f64>> {
        ensure_finite("point", point_in_base.as_slice())?;
        self.image_in_camera(&self.in_camera(point_in_base))
    }

    /// Image `[u, v]` (pixels) of a point given in E_b (mm), (3.13–3.19) for
    /// the thesis model. A point without an image is
    /// [`Error::InvalidInput`] on `point` (v1's error; [`Camera::image`]
    /// gives [`Error::NotVisible`]).
    #[inline]
    pub fn project(&self, point_in_base: &Vector3<f64>) -> Result<Vector2<f64>> {
        let pc = self.in_camera(point_in_base);
        match self.try_image_in_camera(&pc) {
            Some(uv) => Ok(uv),
            None => Err(as_invalid(self.why_not_visible(&pc))),
        }
    }

    /// Image `[u, v]` (pixels) and its 2x3 Jacobian `∂[u, v]/∂p_b`
    /// (pixel/mm); for the thesis model `f diag(α1, α2) [[1/z, 0, −x/z²],
    /// [0, 1/z, −y/z²]] R_cb`. Errors as [`Camera::project`].
    pub fn project_with_jacobian(
        &self,
        point_in_base: &Vector3<f64>,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>)> {
        let pc = self.in_camera(point_in_base);
        match self.try_jacobian_in_camera(&pc) {
            Some((uv, j)) => Ok((uv, j * self.base_from_camera.rotation.transpose())),
            None => Err(as_invalid(self.why_not_visible(&pc))),
        }
    }

    /// Everything about one point's image: the image and its derivatives
    /// with respect to the point (E_b), the camera's pose, the lens
    /// parameters and the port ([`CameraDerivatives`]).
    pub fn derivatives(&self, point_in_base: &Vector3<f64>) -> Result<CameraDerivatives> {
        ensure_finite("point", point_in_base.as_slice())?;
        let rcb = self.base_from_camera.rotation.transpose();
        let rel = point_in_base - self.base_from_camera.translation;
        let pc = rcb * rel;
        let (image, jc, lens, port, outside_index) = self.derivatives_in_camera(&pc)?;
        let point = jc * rcb;
        let mut pose = SMatrix::<f64, 2, 6>::zeros();
        pose.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-point));
        pose.fixed_view_mut::<2, 3>(0, 3)
            .copy_from(&(point * rotation::skew(&rel)));
        Ok(CameraDerivatives {
            image,
            point,
            pose,
            lens,
            port,
            outside_index,
        })
    }

    /// The ray in E_b that the pixel `image` sees: in the outside medium
    /// (unit direction; origin on the window's outer surface, or the camera
    /// centre without a port).
    pub fn unproject(&self, image: &Vector2<f64>) -> Result<Ray> {
        let r = self.unproject_in_camera(image)?;
        Ok(Ray {
            origin: self.base_from_camera.transform_point(&r.origin),
            direction: self.base_from_camera.transform_vector(&r.direction),
        })
    }

    /// Depth `z_c` (mm) of a point given in E_b (3.20): positive in front of
    /// the camera.
    pub fn depth(&self, point_in_base: &Vector3<f64>) -> f64 {
        self.camera_from_base().transform_point(point_in_base).z
    }

    /// The point in E_b (mm) with image `[u, v]` (pixels) and depth `z_c`
    /// (mm): on the pixel's ray ([`Camera::unproject_in_camera`]) where its
    /// camera z is `z_c`; for the thesis model (3.27–3.29)
    /// `p_c = [z (u − u0)/(f α1), z (v − v0)/(f α2), z]`,
    /// `p_b = R_cbᵀ p_c + P_bc`. A depth at or below [`MIN_DEPTH_MM`] (or,
    /// with a port, not beyond the ray's start) is an error on `depth`.
    pub fn lift(&self, image: &Vector2<f64>, depth_z_c: f64) -> Result<Vector3<f64>> {
        ensure_finite("image", image.as_slice())?;
        ensure_finite("depth", &[depth_z_c])?;
        check_depth("depth", depth_z_c)?;
        let pc = match (&self.lens, &self.port) {
            (Lens::Thesis(t), None) => Vector3::new(
                depth_z_c * (image.x - t.principal_point[0]) / t.fx(),
                depth_z_c * (image.y - t.principal_point[1]) / t.fy(),
                depth_z_c,
            ),
            (lens, None) => {
                let m = lens.normalised(image)?;
                Vector3::new(depth_z_c * m.x, depth_z_c * m.y, depth_z_c)
            }
            (_, Some(_)) => {
                let r = self.unproject_in_camera(image)?;
                let lambda = (depth_z_c - r.origin.z) / r.direction.z;
                if !(lambda >= 0.0 && lambda.is_finite()) {
                    return Err(Error::invalid(
                        "depth",
                        format!(
                            "is not beyond the window: the pixel's ray leaves the port at z_c = {:.6} mm",
                            r.origin.z
                        ),
                    ));
                }
                r.origin + r.direction * lambda
            }
        };
        Ok(self.base_from_camera.transform_point(&pc))
    }

    /// Covariance (mm², E_b) of a point lifted from an image point with
    /// pixel noise σ (px per coordinate) at a known depth `z_c` (mm):
    /// `R_bc diag((z σ / fx)², (z σ / fy)², 0) R_bcᵀ` (for the thesis model
    /// `fx = f α₁`, `fy = f α₂`), zero along the optical axis (the depth is
    /// taken as exact). The matrix only: exact for distortion-free lenses
    /// without a port; [`Camera::lift_covariance_at`] for any model.
    pub fn lift_covariance(&self, depth_z_c: f64, image_sigma: f64) -> Matrix3<f64> {
        let (fx, fy) = match &self.lens {
            Lens::Thesis(t) => (t.focal_length * t.scale[0], t.focal_length * t.scale[1]),
            lens => {
                let m = lens.matrix();
                (m[0], m[1])
            }
        };
        let sx = depth_z_c * image_sigma / fx;
        let sy = depth_z_c * image_sigma / fy;
        let d = Matrix3::from_diagonal(&Vector3::new(sx * sx, sy * sy, 0.0));
        let r = self.base_from_camera.rotation;
        r * d * r.transpose()
    }

    /// Covariance (mm², E_b) of the point lifted from `image` at depth
    /// `z_c`, for any model: `σ² A Aᵀ` with `A = ∂(x_c, y_c)/∂(u, v)` at
    /// fixed `z_c`, the inverse of the 2x2 block of `∂[u, v]/∂(x_c, y_c)`.
    pub fn lift_covariance_at(
        &self,
        image: &Vector2<f64>,
        depth_z_c: f64,
        image_sigma: f64,
    ) -> Result<Matrix3<f64>> {
        let pb = self.lift(image, depth_z_c)?;
        let pc = self.camera_from_base().transform_point(&pb);
        let (_, j) = self.jacobian_in_camera(&pc)?;
        let jxy = j.fixed_view::<2, 2>(0, 0).into_owned();
        let a = jxy
            .try_inverse()
            .ok_or_else(|| Error::singular("the projection is singular at this point"))?;
        let c2 = a * a.transpose() * (image_sigma * image_sigma);
        let mut c = Matrix3::zeros();
        c.fixed_view_mut::<2, 2>(0, 0).copy_from(&c2);
        let r = self.base_from_camera.rotation;
        Ok(r * c * r.transpose())
    }
}

/// A lens error on the inside direction of a port's ray, reworded for the
/// point.
fn outside_field(e: Error, d: &Vector3<f64>) -> Error {
    match e {
        Error::NotVisible { .. } => Error::not_visible(
            "point",
            format!(
                "its refracted ray inside the housing runs {:.3}° from the optical axis, outside the lens model's field of view",
                d.z.clamp(-1.0, 1.0).acos().to_degrees()
            ),
        ),
        other => other,
    }
}

/// [`Error::NotVisible`] as v1's [`Error::InvalidInput`].
pub(crate) fn as_invalid(e: Error) -> Error {
    match e {
        Error::NotVisible { field, reason } => Error::InvalidInput { field, reason },
        other => other,
    }
}

pub(crate) fn check_depth(field: &str, z: f64) -> Result<()> {
    if z > MIN_DEPTH_MM {
        Ok(())
    } else {
        Err(Error::invalid(
            field,
            format!(
                "is at depth z_c = {z:.6e} mm, behind the camera or on its plane (depth must exceed {MIN_DEPTH_MM:e} mm)"
            ),
        ))
    }
}

/// The camera with its `camera_from_base`, what the inner loops need.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    pub(crate) camera: Camera,
    pub(crate) camera_from_base: Pose,
}

impl Projector {
    /// Image of a point in camera coordinates, NaN where it has none.
    #[cfg(test)]
    pub(crate) fn image_of(&self, pc: &Vector3<f64>) -> Vector2<f64> {
        self.camera
            .try_image_in_camera(pc)
            .unwrap_or_else(|| Vector2::new(f64::NAN, f64::NAN))
    }

    /// Image of a point in camera coordinates, `None` where it has none.
    #[inline]
    pub(crate) fn try_image(&self, pc: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.camera.try_image_in_camera(pc)
    }

    /// Image and `∂[u, v]/∂p_c`, `None` where it has none.
    #[inline]
    pub(crate) fn try_jacobian(&self, pc: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        self.camera.try_jacobian_in_camera(pc)
    }

    /// Image and `∂[u, v]/∂p_c`.
    #[inline]
    pub(crate) fn jacobian(&self, pc: &Vector3<f64>) -> Result<(Vector2<f64>, Matrix2x3<f64>)> {
        self.camera.jacobian_in_camera(pc)
    }

    /// The bearing of pixel `m` in normalised coordinates `[x/z, y/z]` of
    /// camera coordinates, for the closed-form starts: the lens' inverse
    /// without a port; with one, the direction of the ray in the water
    /// (the camera treated as central at its centre, a start only).
    pub(crate) fn bearing(&self, m: &Vector2<f64>) -> Result<Vector2<f64>> {
        match &self.camera.port {
            None => self.camera.lens.normalised(m),
            Some(_) => {
                let r = self.camera.unproject_in_camera(m)?;
                let d = r.direction;
                if d.z > 0.0 {
                    Ok(Vector2::new(d.x / d.z, d.y / d.z))
                } else {
                    Err(Error::not_visible(
                        "image",
                        "its ray in the water does not point in front of the camera",
                    ))
                }
            }
        }
    }

    /// Whether a point in camera coordinates has an image.
    #[inline]
    pub(crate) fn visible(&self, pc: &Vector3<f64>) -> bool {
        match (&self.camera.lens, &self.camera.port) {
            (Lens::Thesis(_), None) => pc.z > MIN_DEPTH_MM,
            _ => self.try_image(pc).is_some(),
        }
    }
}
