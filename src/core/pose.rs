//! Rigid transforms. A [`Pose`] named `a_from_b` maps coordinates in frame
//! `b` to frame `a`: `p_a = a_from_b * p_b = R · p_b + t` (lengths in mm).
//! It is also the pose of frame `b` expressed in frame `a`.
//!
//! T_bb1 of SPEC (3.2) is `base_from_current`: `p_b = P_bb1 + R_bb1 · p_b1`.

use std::ops::Mul;

use nalgebra::{Matrix3, Matrix4, Vector3};

use super::error::{ensure_finite, Error, Result};
use super::rotation;

/// A rigid transform: rotation `R` (orthonormal, det +1) and translation `t`
/// in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation block `R`.
    pub rotation: Matrix3<f64>,
    /// Translation `t` in mm.
    pub translation: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From a rotation matrix (assumed orthonormal) and a translation in mm.
    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Pure translation.
    pub fn from_translation(t: Vector3<f64>) -> Self {
        Self::new(Matrix3::identity(), t)
    }

    /// From a translation and a quaternion `[w, x, y, z]` (normalised here;
    /// zero norm is an error).
    pub fn from_quaternion(t: [f64; 3], q: [f64; 4]) -> Result<Self> {
        ensure_finite("position", &t)?;
        Ok(Self::new(
            rotation::matrix_from_quaternion(q)?,
            Vector3::from(t),
        ))
    }

    /// From a translation and ZYZ Euler angles `[φ, ϑ, ψ]`.
    pub fn from_euler_zyz(t: [f64; 3], e: [f64; 3]) -> Result<Self> {
        ensure_finite("position", &t)?;
        ensure_finite("euler_zyz", &e)?;
        Ok(Self::new(
            rotation::matrix_from_euler_zyz(e),
            Vector3::from(t),
        ))
    }

    /// From a homogeneous 4x4 matrix; the rotation block must be orthonormal
    /// to `tol` (it is then re-orthonormalised) and the last row `[0 0 0 1]`.
    pub fn from_matrix4(m: &Matrix4<f64>, tol: f64) -> Result<Self> {
        ensure_finite("matrix", m.as_slice())?;
        let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)] - 1.0];
        if last.iter().any(|v| v.abs() > tol) {
            return Err(super::Error::invalid(
                "matrix",
                "last row must be [0, 0, 0, 1]",
            ));
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let r = rotation::rotation_from_near_orthonormal("matrix", &r, tol)?;
        Ok(Self::new(r, m.fixed_view::<3, 1>(0, 3).into_owned()))
    }

    /// Homogeneous 4x4 matrix.
    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// Rows of the homogeneous matrix.
    pub fn matrix_rows(&self) -> [[f64; 4]; 4] {
        let m = self.to_matrix4();
        let mut out = [[0.0; 4]; 4];
        for (i, row) in out.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = m[(i, j)];
            }
        }
        out
    }

    /// Unit quaternion `[w, x, y, z]`, `w >= 0`.
    pub fn quaternion(&self) -> [f64; 4] {
        rotation::quaternion_from_matrix(&self.rotation)
    }

    /// ZYZ Euler angles `[φ, ϑ, ψ]` (rad).
    pub fn euler_zyz(&self) -> [f64; 3] {
        rotation::euler_zyz_from_matrix(&self.rotation)
    }

    /// Translation as an array (mm).
    pub fn position(&self) -> [f64; 3] {
        [self.translation.x, self.translation.y, self.translation.z]
    }

    /// The inverse transform: `b_from_a` from `a_from_b`.
    #[inline]
    pub fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self::new(rt, -(rt * self.translation))
    }

    /// Maps a point: `R p + t`.
    #[inline]
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p + self.translation
    }

    /// Maps a direction: `R v`.
    #[inline]
    pub fn transform_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v
    }

    /// Composition `self * other` (`a_from_b * b_from_c = a_from_c`).
    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::new(
            self.rotation * other.rotation,
            self.rotation * other.translation + self.translation,
        )
    }

    /// Position distance (mm) and rotation angle (rad) between two poses.
    pub fn distance(&self, other: &Pose) -> (f64, f64) {
        (
            (self.translation - other.translation).norm(),
            rotation::angle_between(&self.rotation, &other.rotation),
        )
    }

    /// Pose error `[e_p; e_o]` from `self` (actual) to `target`, both in the
    /// same frame: position difference (mm) and the rotation vector of
    /// `R_target R_selfᵀ` (rad, in that frame).
    pub fn error_to(&self, target: &Pose) -> nalgebra::Vector6<f64> {
        let ep = target.translation - self.translation;
        let eo = rotation::log_so3(&(target.rotation * self.rotation.transpose()));
        nalgebra::Vector6::new(ep.x, ep.y, ep.z, eo.x, eo.y, eo.z)
    }
}

/// Tolerance (mm, and on the rotation matrix entries) to which several
/// orientations of one pose, or a matrix's orthonormality, must agree.
pub const POSE_AGREEMENT_TOL: f64 = 1e-6;

/// Largest translation component (mm) a pose may have: 10⁹ mm (1000 km) is
/// beyond any robot cell, and keeps what is computed from a pose (points,
/// sums of squares of residuals) within double precision.
pub const MAX_TRANSLATION_MM: f64 = 1e9;

/// The parts in which a pose may be given (API.md "Poses"): `position` (mm)
/// and one or more of a unit quaternion `[w, x, y, z]`, ZYZ Euler angles
/// `[φ, ϑ, ψ]` (rad) or a row-major 4x4 homogeneous `matrix`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PoseParts {
    pub position: Option<[f64; 3]>,
    pub quaternion: Option<[f64; 4]>,
    pub euler_zyz: Option<[f64; 3]>,
    pub matrix: Option<[[f64; 4]; 4]>,
}

impl PoseParts {
    /// The pose, or [`Error::InvalidInput`] naming `field.member`: numbers
    /// must be finite, the translation within ±[`MAX_TRANSLATION_MM`], a
    /// matrix a rigid transform, several orientations (and
    /// a matrix's translation and `position`) must agree to
    /// [`POSE_AGREEMENT_TOL`]. Without any orientation the rotation is the
    /// identity; `position` may be left out when `matrix` is given.
    pub fn to_pose(&self, field: &str) -> Result<Pose> {
        let f = |m: &str| format!("{field}.{m}");
        let at = |m: &str| {
            let name = f(m);
            move |e: Error| match e {
                Error::InvalidInput { reason, .. } => Error::invalid(name.clone(), reason),
                other => other,
            }
        };
        let mut rotations: Vec<(&str, Matrix3<f64>)> = Vec::new();
        let mut position: Option<Vector3<f64>> = None;
        if let Some(p) = self.position {
            ensure_finite(&f("position"), &p)?;
            position = Some(Vector3::from(p));
        }
        if let Some(m) = self.matrix {
            let m4 = Matrix4::from_fn(|i, j| m[i][j]);
            let pose = Pose::from_matrix4(&m4, POSE_AGREEMENT_TOL).map_err(at("matrix"))?;
            if let Some(p) = position {
                if (p - pose.translation).amax() > POSE_AGREEMENT_TOL {
                    return Err(Error::invalid(
                        f("matrix"),
                        "its translation disagrees with `position` by more than 1e-6 mm",
                    ));
                }
            }
            position = Some(pose.translation);
            rotations.push(("matrix", pose.rotation));
        }
        if let Some(q) = self.quaternion {
            let r = rotation::matrix_from_quaternion(q).map_err(at("quaternion"))?;
            rotations.push(("quaternion", r));
        }
        if let Some(e) = self.euler_zyz {
            ensure_finite(&f("euler_zyz"), &e)?;
            rotations.push(("euler_zyz", rotation::matrix_from_euler_zyz(e)));
        }
        let Some(position) = position else {
            return Err(Error::invalid(
                f("position"),
                "is required (or give `matrix`)",
            ));
        };
        if position.amax() > MAX_TRANSLATION_MM {
            let member = if self.position.is_some() {
                "position"
            } else {
                "matrix"
            };
            return Err(Error::invalid(
                f(member),
                format!("a translation is limited to {MAX_TRANSLATION_MM:.0e} mm per coordinate"),
            ));
        }
        let r = match rotations.first() {
            None => Matrix3::identity(),
            Some((_, r0)) => {
                for (name, r) in &rotations[1..] {
                    if (r - r0).amax() > POSE_AGREEMENT_TOL {
                        return Err(Error::invalid(
                            f(name),
                            format!("disagrees with `{}` by more than 1e-6", rotations[0].0),
                        ));
                    }
                }
                *r0
            }
        };
        Ok(Pose::new(r, position))
    }

    /// Whether an orientation (quaternion, Euler angles or matrix) is given.
    pub fn has_orientation(&self) -> bool {
        self.quaternion.is_some() || self.euler_zyz.is_some() || self.matrix.is_some()
    }
}

/// [`Error::InvalidInput`] on `field` unless every entry of the pose is
/// finite.
pub fn check_pose(field: &str, p: &Pose) -> Result<()> {
    if p.rotation
        .iter()
        .chain(p.translation.iter())
        .all(|v| v.is_finite())
    {
        Ok(())
    } else {
        Err(Error::invalid(field, "has a non-finite number"))
    }
}

impl Mul for Pose {
    type Output = Pose;
    #[inline]
    fn mul(self, rhs: Pose) -> Pose {
        self.compose(&rhs)
    }
}

impl Mul<&Pose> for &Pose {
    type Output = Pose;
    #[inline]
    fn mul(self, rhs: &Pose) -> Pose {
        self.compose(rhs)
    }
}

impl Mul<Vector3<f64>> for &Pose {
    type Output = Vector3<f64>;
    #[inline]
    fn mul(self, rhs: Vector3<f64>) -> Vector3<f64> {
        self.transform_point(&rhs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn a_translation_beyond_the_bound_is_refused_by_member() {
        let at = |position: Option<[f64; 3]>, matrix: Option<[[f64; 4]; 4]>| {
            PoseParts {
                position,
                matrix,
                ..Default::default()
            }
            .to_pose("initial")
        };
        assert!(at(Some([MAX_TRANSLATION_MM, -MAX_TRANSLATION_MM, 0.0]), None).is_ok());
        match at(Some([0.0, 2.9e298, 0.0]), None) {
            Err(Error::InvalidInput { field, reason }) => {
                assert_eq!(field, "initial.position");
                assert!(reason.contains("1e9 mm"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        let mut m = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        m[2][3] = -1.5e9;
        match at(None, Some(m)) {
            Err(Error::InvalidInput { field, .. }) => assert_eq!(field, "initial.matrix"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn thesis_worked_example() {
        // SPEC §1: P_bλ = P_bb1 + R_bb1 P_b1λ with the thesis' T_bb1.
        let base_from_current =
            Pose::from_euler_zyz([50.0, 100.0, 150.0], [-0.7835, 0.1233, 0.7873]).unwrap();
        let point_in_base = Vector3::new(228.6, 0.0, 379.4);
        let point_in_current = base_from_current.inverse().transform_point(&point_in_base);
        let expected = Vector3::new(157.251, -79.630, 251.900);
        assert!((point_in_current - expected).amax() < 0.01);
    }

    #[test]
    fn inverse_composes_to_identity() {
        let p = Pose::from_euler_zyz([1.0, -2.0, 3.0], [0.4, 1.2, -2.9]).unwrap();
        let i = p * p.inverse();
        assert_relative_eq!(i.rotation, Matrix3::identity(), epsilon = 1e-15);
        assert!(i.translation.norm() < 1e-14);
        let m = Pose::from_matrix4(&p.to_matrix4(), 1e-9).unwrap();
        assert_relative_eq!(m.rotation, p.rotation, epsilon = 1e-15);
    }

    #[test]
    fn bad_matrices_are_rejected() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0;
        assert!(Pose::from_matrix4(&m, 1e-6).is_err());
        let mut m = Matrix4::identity();
        m[(3, 0)] = 1.0;
        assert!(Pose::from_matrix4(&m, 1e-6).is_err());
    }
}
