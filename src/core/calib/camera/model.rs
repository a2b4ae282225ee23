//! The pinhole camera model (3.13–3.19): projection, its Jacobian, depth
//! and the lift back to E_b (3.27–3.29). Units: mm, rad, pixels.

use nalgebra::{Matrix2x3, Matrix3, Vector2, Vector3};

use crate::core::error::{ensure_finite, Error, Result};
use crate::core::pose::Pose;
use crate::core::rotation;

/// Depth `z_c` (mm) at or below which a point is taken as behind the camera
/// or on its plane: it has no image.
pub const MIN_DEPTH_MM: f64 = 1e-6;

/// A pinhole camera fixed in the workspace (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length `f` (mm), > 0.
    pub focal_length: f64,
    /// Pixel scales `[α1, α2]` (pixel/mm), > 0.
    pub scale: [f64; 2],
    /// Principal point `[u0, v0]` (pixels).
    pub principal_point: [f64; 2],
    /// The camera's pose in E_b: `p_b = R_bc p_c + P_bc` (mm).
    pub base_from_camera: Pose,
}

impl Camera {
    /// A validated camera: finite numbers, `focal_length > 0`, scales > 0,
    /// and an orthonormal rotation (to 1e-6).
    pub fn new(
        focal_length: f64,
        scale: [f64; 2],
        principal_point: [f64; 2],
        base_from_camera: Pose,
    ) -> Result<Camera> {
        let camera = Camera {
            focal_length,
            scale,
            principal_point,
            base_from_camera,
        };
        camera.validate()?;
        Ok(camera)
    }

    /// Checks the invariants of [`Camera::new`] (the fields are public, so
    /// the estimators check again).
    pub fn validate(&self) -> Result<()> {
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
        ensure_finite("principal_point", &self.principal_point)?;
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

    /// `camera_from_base = (R_cb, −R_cb P_bc)`.
    pub fn camera_from_base(&self) -> Pose {
        self.base_from_camera.inverse()
    }

    pub(crate) fn projector(&self) -> Projector {
        Projector {
            camera_from_base: self.camera_from_base(),
            fx: self.focal_length * self.scale[0],
            fy: self.focal_length * self.scale[1],
            cx: self.principal_point[0],
            cy: self.principal_point[1],
        }
    }

    /// Image `[u, v]` (pixels) of a point given in E_b (mm), (3.13–3.19).
    /// A point with `z_c <= MIN_DEPTH_MM` is [`Error::InvalidInput`] on
    /// `point`, with its depth.
    pub fn project(&self, point_in_base: &Vector3<f64>) -> Result<Vector2<f64>> {
        let pr = self.projector();
        let pc = pr.camera_from_base.transform_point(point_in_base);
        check_depth("point", pc.z)?;
        Ok(pr.image_of(&pc))
    }

    /// Image `[u, v]` (pixels) and its 2x3 Jacobian `∂[u, v]/∂p_b`
    /// (pixel/mm): `f diag(α1, α2) [[1/z, 0, −x/z²], [0, 1/z, −y/z²]] R_cb`.
    pub fn project_with_jacobian(
        &self,
        point_in_base: &Vector3<f64>,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>)> {
        let pr = self.projector();
        let pc = pr.camera_from_base.transform_point(point_in_base);
        check_depth("point", pc.z)?;
        Ok((pr.image_of(&pc), pr.jacobian_in_base(&pc)))
    }

    /// Depth `z_c` (mm) of a point given in E_b (3.20): positive in front of
    /// the camera.
    pub fn depth(&self, point_in_base: &Vector3<f64>) -> f64 {
        self.camera_from_base().transform_point(point_in_base).z
    }

    /// The point in E_b (mm) with image `[u, v]` (pixels) and depth `z_c`
    /// (mm), inverting (3.27–3.28) and going back to the base by (3.29):
    /// `p_c = [z (u − u0)/(f α1), z (v − v0)/(f α2), z]`, `p_b = R_cbᵀ p_c + P_bc`.
    /// A depth at or below [`MIN_DEPTH_MM`] is an error on `depth`.
    pub fn lift(&self, image: &Vector2<f64>, depth_z_c: f64) -> Result<Vector3<f64>> {
        ensure_finite("image", image.as_slice())?;
        ensure_finite("depth", &[depth_z_c])?;
        check_depth("depth", depth_z_c)?;
        let pr = self.projector();
        let pc = Vector3::new(
            depth_z_c * (image.x - pr.cx) / pr.fx,
            depth_z_c * (image.y - pr.cy) / pr.fy,
            depth_z_c,
        );
        Ok(self.base_from_camera.transform_point(&pc))
    }

    /// Covariance (mm², E_b) of a point lifted from an image point with
    /// pixel noise σ (px per coordinate) at a known depth `z_c` (mm):
    /// `R_bc diag((z σ / f α₁)², (z σ / f α₂)², 0) R_bcᵀ`, zero along the
    /// camera's optical axis (the depth is taken as exact).
    pub fn lift_covariance(&self, depth_z_c: f64, image_sigma: f64) -> Matrix3<f64> {
        let sx = depth_z_c * image_sigma / (self.focal_length * self.scale[0]);
        let sy = depth_z_c * image_sigma / (self.focal_length * self.scale[1]);
        let d = Matrix3::from_diagonal(&Vector3::new(sx * sx, sy * sy, 0.0));
        let r = self.base_from_camera.rotation;
        r * d * r.transpose()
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

/// The camera reduced to what the inner loops need.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Projector {
    pub(crate) camera_from_base: Pose,
    pub(crate) fx: f64,
    pub(crate) fy: f64,
    pub(crate) cx: f64,
    pub(crate) cy: f64,
}

impl Projector {
    /// Image of a point in camera coordinates (depth assumed checked).
    #[inline]
    pub(crate) fn image_of(&self, pc: &Vector3<f64>) -> Vector2<f64> {
        let iz = 1.0 / pc.z;
        Vector2::new(self.fx * pc.x * iz + self.cx, self.fy * pc.y * iz + self.cy)
    }

    /// `∂[u, v]/∂p_c`.
    #[inline]
    pub(crate) fn jacobian_in_camera(&self, pc: &Vector3<f64>) -> Matrix2x3<f64> {
        let iz = 1.0 / pc.z;
        Matrix2x3::new(
            self.fx * iz,
            0.0,
            -self.fx * pc.x * iz * iz,
            0.0,
            self.fy * iz,
            -self.fy * pc.y * iz * iz,
        )
    }

    /// `∂[u, v]/∂p_b = ∂[u, v]/∂p_c · R_cb`.
    #[inline]
    pub(crate) fn jacobian_in_base(&self, pc: &Vector3<f64>) -> Matrix2x3<f64> {
        self.jacobian_in_camera(pc) * self.camera_from_base.rotation
    }

    /// Normalised image coordinates `[(u − u0)/(f α1), (v − v0)/(f α2)]`,
    /// i.e. `[x_c/z_c, y_c/z_c]`.
    #[inline]
    pub(crate) fn normalise(&self, m: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new((m.x - self.cx) / self.fx, (m.y - self.cy) / self.fy)
    }
}
