//! Rotations (SPEC §3): ZYZ Euler angles, unit quaternions, rotation vectors
//! and the projection of a near-rotation onto SO(3).
//!
//! Conventions:
//! - ZYZ Euler angles `[φ, ϑ, ψ]`: `R = Rz(φ) · Ry(ϑ) · Rz(ψ)` (2.9–2.10);
//!   from a matrix ϑ ∈ [0, π], φ, ψ ∈ (−π, π].
//! - Quaternions `[w, x, y, z]` = `(cos σ/2, sin σ/2 · v)` (2.15–2.17),
//!   returned normalised with `w >= 0`.
//! - Rotation vectors `ω = σ v` (axis times angle, rad), `R = exp([ω]×)`.

use nalgebra::{Matrix3, Vector3};

use super::error::{ensure_finite, Error, Result};

/// ϑ (or π − ϑ) below which the ZYZ decomposition is treated as singular:
/// only φ ± ψ is defined there, so ψ = 0 is returned and the whole turn about
/// z goes into φ. The same threshold as SciPy's `Rotation.as_euler`.
pub const ZYZ_SINGULAR_EPS: f64 = 1e-7;

/// Skew-symmetric matrix `[v]×` with `[v]× w = v × w`.
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Elementary rotation about x by `angle` rad.
#[inline]
pub fn rot_x(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

/// Elementary rotation about y by `angle` rad.
#[inline]
pub fn rot_y(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Elementary rotation about z by `angle` rad.
#[inline]
pub fn rot_z(angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// `R = Rz(φ) Ry(ϑ) Rz(ψ)` from ZYZ Euler angles `[φ, ϑ, ψ]` in rad (2.10).
pub fn matrix_from_euler_zyz(e: [f64; 3]) -> Matrix3<f64> {
    let (s1, c1) = e[0].sin_cos();
    let (s2, c2) = e[1].sin_cos();
    let (s3, c3) = e[2].sin_cos();
    Matrix3::new(
        c1 * c2 * c3 - s1 * s3,
        -c1 * c2 * s3 - s1 * c3,
        c1 * s2,
        s1 * c2 * c3 + c1 * s3,
        -s1 * c2 * s3 + c1 * c3,
        s1 * s2,
        -s2 * c3,
        s2 * s3,
        c2,
    )
}

/// Partial derivatives `(∂R/∂φ, ∂R/∂ϑ, ∂R/∂ψ)` of [`matrix_from_euler_zyz`]
/// (used by the Jacobian 3.11).
pub fn euler_zyz_derivatives(e: [f64; 3]) -> [Matrix3<f64>; 3] {
    let rz1 = rot_z(e[0]);
    let ry = rot_y(e[1]);
    let rz2 = rot_z(e[2]);
    let ez = skew(&Vector3::z());
    let ey = skew(&Vector3::y());
    [
        ez * rz1 * ry * rz2,
        rz1 * ey * ry * rz2,
        rz1 * ry * rz2 * ez,
    ]
}

/// ZYZ Euler angles `[φ, ϑ, ψ]` of a rotation matrix (2.12–2.14):
/// φ = atan2(r23, r13), ϑ = atan2(√(r13² + r23²), r33), ψ = atan2(r32, −r31).
///
/// Within [`ZYZ_SINGULAR_EPS`] of ϑ = 0 or ϑ = π, ψ = 0 and φ carries the
/// whole turn about z (φ + ψ at ϑ ≈ 0, φ − ψ at ϑ ≈ π), taken from the
/// upper-left block so it stays accurate there.
pub fn euler_zyz_from_matrix(r: &Matrix3<f64>) -> [f64; 3] {
    let s = (r[(0, 2)] * r[(0, 2)] + r[(1, 2)] * r[(1, 2)]).sqrt();
    let theta = s.atan2(r[(2, 2)]);
    if theta < ZYZ_SINGULAR_EPS {
        // R ≈ Rz(φ + ψ) Ry(ϑ): φ + ψ from the 2x2 block.
        let phi = (r[(1, 0)] - r[(0, 1)]).atan2(r[(0, 0)] + r[(1, 1)]);
        [phi, theta, 0.0]
    } else if std::f64::consts::PI - theta < ZYZ_SINGULAR_EPS {
        // R ≈ Rz(φ − ψ) Ry(π) = [[-c, -s, 0], [-s, c, 0], [0, 0, -1]].
        let phi = (-(r[(0, 1)] + r[(1, 0)])).atan2(r[(1, 1)] - r[(0, 0)]);
        [phi, theta, 0.0]
    } else {
        let phi = r[(1, 2)].atan2(r[(0, 2)]);
        let psi = r[(2, 1)].atan2(-r[(2, 0)]);
        [phi, theta, psi]
    }
}

/// Rotation matrix of a quaternion `[w, x, y, z]` (2.18). The quaternion is
/// normalised first; a zero-norm or non-finite one is an error.
pub fn matrix_from_quaternion(q: [f64; 4]) -> Result<Matrix3<f64>> {
    ensure_finite("quaternion", &q)?;
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    if n < 1e-12 {
        return Err(Error::invalid("quaternion", "has zero norm"));
    }
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    Ok(Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ))
}

/// Unit quaternion `[w, x, y, z]` (w >= 0) of a rotation matrix, by
/// Shepperd's method: the component of largest magnitude is taken from the
/// diagonal and the others from off-diagonal sums, so no precision is lost
/// near σ = π (the thesis' formula 2.20–2.21 is not robust there).
pub fn quaternion_from_matrix(r: &Matrix3<f64>) -> [f64; 4] {
    let (r11, r22, r33) = (r[(0, 0)], r[(1, 1)], r[(2, 2)]);
    let tr = r11 + r22 + r33;
    let q = if tr >= r11 && tr >= r22 && tr >= r33 {
        let s = 2.0 * (1.0 + tr).max(0.0).sqrt();
        [
            0.25 * s,
            (r[(2, 1)] - r[(1, 2)]) / s,
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(1, 0)] - r[(0, 1)]) / s,
        ]
    } else if r11 >= r22 && r11 >= r33 {
        let s = 2.0 * (1.0 + r11 - r22 - r33).max(0.0).sqrt();
        [
            (r[(2, 1)] - r[(1, 2)]) / s,
            0.25 * s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
        ]
    } else if r22 >= r33 {
        let s = 2.0 * (1.0 - r11 + r22 - r33).max(0.0).sqrt();
        [
            (r[(0, 2)] - r[(2, 0)]) / s,
            (r[(0, 1)] + r[(1, 0)]) / s,
            0.25 * s,
            (r[(1, 2)] + r[(2, 1)]) / s,
        ]
    } else {
        let s = 2.0 * (1.0 - r11 - r22 + r33).max(0.0).sqrt();
        [
            (r[(1, 0)] - r[(0, 1)]) / s,
            (r[(0, 2)] + r[(2, 0)]) / s,
            (r[(1, 2)] + r[(2, 1)]) / s,
            0.25 * s,
        ]
    };
    canonical_quaternion(q)
}

/// Normalises `q` and flips its sign so that `w >= 0`; for `w == 0` the
/// component of largest magnitude is made positive (what Shepperd's method
/// gives, and SciPy's output here).
pub fn canonical_quaternion(q: [f64; 4]) -> [f64; 4] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let mut out = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    let flip = if out[0] != 0.0 {
        out[0] < 0.0
    } else {
        let big = out[1..]
            .iter()
            .copied()
            .fold(0.0f64, |a, c| if c.abs() > a.abs() { c } else { a });
        big < 0.0
    };
    if flip {
        for c in &mut out {
            *c = -*c;
        }
    }
    // no negative zero in w
    out[0] = out[0].abs();
    out
}

/// Quaternion product `a ⊗ b` (2.23), `[w, x, y, z]`.
pub fn quaternion_multiply(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// Inverse (conjugate) of a unit quaternion (2.22).
pub fn quaternion_conjugate(q: [f64; 4]) -> [f64; 4] {
    [q[0], -q[1], -q[2], -q[3]]
}

/// `exp([ω]×)`: rotation by |ω| rad about ω (Rodrigues), accurate for small
/// angles through the Taylor series of the coefficients.
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = w.norm_squared();
    let (a, b) = if t2 < 1e-8 {
        // sin t / t and (1 - cos t) / t² to O(t⁴).
        (
            1.0 - t2 / 6.0 + t2 * t2 / 120.0,
            0.5 - t2 / 24.0 + t2 * t2 / 720.0,
        )
    } else {
        let t = t2.sqrt();
        (t.sin() / t, (1.0 - t.cos()) / t2)
    };
    let k = skew(w);
    Matrix3::identity() + k * a + k * k * b
}

/// Rotation vector ω (|ω| ∈ [0, π]) with `exp([ω]×) = R`, through the robust
/// quaternion so that angles near π stay accurate.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let q = quaternion_from_matrix(r);
    rotation_vector_from_quaternion(q)
}

/// Rotation vector of a unit quaternion `[w, x, y, z]` (angle in [0, π]).
pub fn rotation_vector_from_quaternion(q: [f64; 4]) -> Vector3<f64> {
    let q = canonical_quaternion(q);
    let v = Vector3::new(q[1], q[2], q[3]);
    let s = v.norm();
    if s < 1e-12 {
        // angle ≈ 2 s, axis v / s: ω ≈ 2 v (first order, exact to O(s³)).
        return v * 2.0;
    }
    let angle = 2.0 * s.atan2(q[0]);
    v * (angle / s)
}

/// Unit quaternion of a rotation vector.
pub fn quaternion_from_rotation_vector(w: &Vector3<f64>) -> [f64; 4] {
    let t = w.norm();
    let half = 0.5 * t;
    let k = if t < 1e-8 {
        0.5 - t * t / 48.0
    } else {
        half.sin() / t
    };
    canonical_quaternion([half.cos(), w.x * k, w.y * k, w.z * k])
}

/// Angle (rad, in [0, π]) of the relative rotation `aᵀ b`.
pub fn angle_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    log_so3(&(a.transpose() * b)).norm()
}

/// Largest deviation of a 3x3 matrix from orthonormality with det +1:
/// `max |RᵀR − I|` plus `|det R − 1|`.
pub fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
    let e = r.transpose() * r - Matrix3::identity();
    e.amax() + (r.determinant() - 1.0).abs()
}

/// The rotation nearest to `m` in the Frobenius norm (polar decomposition by
/// SVD, `U diag(1, 1, det(UVᵀ)) Vᵀ`). Non-finite input, a zero or rank-1
/// matrix, and an SVD that does not converge in a bounded number of sweeps
/// are errors; it never loops without bound.
pub fn project_to_so3(m: &Matrix3<f64>) -> Result<Matrix3<f64>> {
    ensure_finite("matrix", m.as_slice())?;
    let scale = m.amax();
    if scale == 0.0 {
        return Err(Error::invalid("matrix", "is zero, not a rotation"));
    }
    let svd = nalgebra::linalg::SVD::try_new_unordered(m / scale, true, true, f64::EPSILON, 200)
        .ok_or_else(|| Error::singular("SVD of the rotation block did not converge"))?;
    let (u, v_t) = match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => (u, v_t),
        _ => return Err(Error::singular("SVD of the rotation block failed")),
    };
    let sv = svd.singular_values;
    // The order of the singular values is not relied on.
    let imin = sv.imin();
    let (smax, smin) = (sv.max(), sv.min());
    let smid = sv.sum() - smax - smin;
    if smid <= 1e-9 * smax {
        return Err(Error::invalid(
            "matrix",
            "has rank below 2, no nearest rotation is defined",
        ));
    }
    let d = (u * v_t).determinant();
    let mut s = Matrix3::identity();
    s[(imin, imin)] = d.signum();
    Ok(u * s * v_t)
}

/// Accepts a matrix given as a rotation when it is orthonormal to `tol`, and
/// returns it re-orthonormalised; otherwise an error naming `field`.
pub fn rotation_from_near_orthonormal(
    field: &str,
    m: &Matrix3<f64>,
    tol: f64,
) -> Result<Matrix3<f64>> {
    ensure_finite(field, m.as_slice())?;
    let err = orthonormality_error(m);
    if err > tol {
        return Err(Error::invalid(
            field,
            format!("is not a rotation (orthonormality error {err:.3e} > {tol:e})"),
        ));
    }
    project_to_so3(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn any_euler() -> impl Strategy<Value = [f64; 3]> {
        (
            -std::f64::consts::PI..std::f64::consts::PI,
            0.0..std::f64::consts::PI,
            -std::f64::consts::PI..std::f64::consts::PI,
        )
            .prop_map(|(a, b, c)| [a, b, c])
    }

    fn any_rotvec() -> impl Strategy<Value = Vector3<f64>> {
        (-4.0..4.0f64, -4.0..4.0f64, -4.0..4.0f64).prop_map(|(a, b, c)| Vector3::new(a, b, c))
    }

    #[test]
    fn elementary_rotations_match_euler() {
        let e = [0.3, -1.1, 2.2];
        let r = rot_z(e[0]) * rot_y(e[1]) * rot_z(e[2]);
        assert_relative_eq!(r, matrix_from_euler_zyz(e), epsilon = 1e-15);
    }

    #[test]
    fn singular_euler_returns_psi_zero() {
        let r = matrix_from_euler_zyz([0.3, 0.0, 0.2]);
        let e = euler_zyz_from_matrix(&r);
        assert_relative_eq!(e[0], 0.5, epsilon = 1e-15);
        assert_eq!(e[2], 0.0);
        let r = matrix_from_euler_zyz([0.3, std::f64::consts::PI, -0.2]);
        let e = euler_zyz_from_matrix(&r);
        assert_relative_eq!(e[0], 0.5, epsilon = 1e-15);
        assert_eq!(e[2], 0.0);
    }

    #[test]
    fn quaternion_near_pi_is_accurate() {
        let w = Vector3::new(1.0, -2.0, 0.5).normalize() * (std::f64::consts::PI - 1e-12);
        let r = exp_so3(&w);
        let q = quaternion_from_matrix(&r);
        let r2 = matrix_from_quaternion(q).unwrap();
        assert_relative_eq!(r, r2, epsilon = 1e-14);
    }

    #[test]
    fn zero_quaternion_is_an_error() {
        assert!(matrix_from_quaternion([0.0; 4]).is_err());
        assert!(matrix_from_quaternion([f64::NAN, 0.0, 0.0, 1.0]).is_err());
    }

    #[test]
    fn projection_rejects_bad_input_and_fixes_reflections() {
        assert!(project_to_so3(&Matrix3::zeros()).is_err());
        assert!(project_to_so3(&Matrix3::from_element(f64::INFINITY)).is_err());
        assert!(project_to_so3(&Matrix3::from_element(1.0)).is_err());
        let refl = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        let r = project_to_so3(&refl).unwrap();
        assert!(orthonormality_error(&r) < 1e-14);
        let noisy = exp_so3(&Vector3::new(0.2, 0.3, -0.1)) + Matrix3::from_element(1e-4);
        let r = project_to_so3(&noisy).unwrap();
        assert!(orthonormality_error(&r) < 1e-14);
        assert!(angle_between(&r, &exp_so3(&Vector3::new(0.2, 0.3, -0.1))) < 1e-3);
    }

    proptest! {
        #[test]
        fn euler_matrix_euler_round_trip(e in any_euler()) {
            let r = matrix_from_euler_zyz(e);
            let e2 = euler_zyz_from_matrix(&r);
            let r2 = matrix_from_euler_zyz(e2);
            prop_assert!((r - r2).amax() < 1e-12);
            if e[1] > 1e-6 && e[1] < std::f64::consts::PI - 1e-6 {
                prop_assert!((e[1] - e2[1]).abs() < 1e-9);
            }
        }

        #[test]
        fn near_singular_euler_round_trip(phi in -3.0..3.0f64, psi in -3.0..3.0f64, k in -12i32..-3, flip in any::<bool>()) {
            let small = 10f64.powi(k);
            let theta = if flip { std::f64::consts::PI - small } else { small };
            let r = matrix_from_euler_zyz([phi, theta, psi]);
            let e2 = euler_zyz_from_matrix(&r);
            let r2 = matrix_from_euler_zyz(e2);
            // Below ZYZ_SINGULAR_EPS ψ = 0 is returned (SciPy's convention),
            // which is exact to the order of the distance to the singularity.
            let tol = if small < 1.01 * ZYZ_SINGULAR_EPS { 2.0 * small + 1e-12 } else { 1e-9 };
            prop_assert!((r - r2).amax() < tol, "{:?} -> {:?}", [phi, theta, psi], e2);
        }

        #[test]
        fn quaternion_matrix_round_trip(w in any_rotvec()) {
            let r = exp_so3(&w);
            let q = quaternion_from_matrix(&r);
            prop_assert!(q[0] >= 0.0);
            let r2 = matrix_from_quaternion(q).unwrap();
            prop_assert!((r - r2).amax() < 1e-13);
            let q2 = quaternion_from_rotation_vector(&w);
            let d = (0..4).map(|i| (q[i] - q2[i]).abs()).fold(0.0, f64::max);
            prop_assert!(d < 1e-12 || (q[0].abs() < 1e-9));
        }

        #[test]
        fn exp_log_round_trip(w in any_rotvec()) {
            let r = exp_so3(&w);
            let w2 = log_so3(&r);
            prop_assert!((exp_so3(&w2) - r).amax() < 1e-13);
            prop_assert!(w2.norm() <= std::f64::consts::PI + 1e-12);
        }

        #[test]
        fn quaternion_product_is_matrix_product(a in any_rotvec(), b in any_rotvec()) {
            let qa = quaternion_from_rotation_vector(&a);
            let qb = quaternion_from_rotation_vector(&b);
            let r = matrix_from_quaternion(quaternion_multiply(qa, qb)).unwrap();
            prop_assert!((r - exp_so3(&a) * exp_so3(&b)).amax() < 1e-13);
            let ri = matrix_from_quaternion(quaternion_conjugate(qa)).unwrap();
            prop_assert!((ri - exp_so3(&a).transpose()).amax() < 1e-13);
        }

        #[test]
        fn euler_derivatives_match_finite_differences(e in any_euler()) {
            let d = euler_zyz_derivatives(e);
            for k in 0..3 {
                let h = 1e-6;
                let mut ep = e; ep[k] += h;
                let mut em = e; em[k] -= h;
                let fd = (matrix_from_euler_zyz(ep) - matrix_from_euler_zyz(em)) / (2.0 * h);
                prop_assert!((fd - d[k]).amax() < 1e-8);
            }
        }
    }
}
