//! Geometry shared by every calibration method (points, camera, velocity,
//! weighted, robust): centring and scatter of point sets, their principal
//! axes and singular values, the degeneracy checks (too few, coincident,
//! collinear points) and the quality block of an estimate (covariance,
//! standard deviations, condition number) from its normal equations.
//!
//! Units: mm for points and singular values, rad for rotations.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use crate::core::error::{ensure_finite_at, Error, Result};
use crate::core::lsq::Normal;

/// RMS spread (mm) of a point set about its centroid below which its points
/// are taken as coincident.
pub const COINCIDENT_TOLERANCE_MM: f64 = 1e-6;

/// Ratio `s₂ / s₁` of the second to the first singular value of the centred
/// point set below which the points are taken as collinear: they then lie
/// within 1% of their extent from one line, and the rotation about that line
/// is determined no better than the measurement noise over 1% of the extent.
pub const COLLINEAR_RATIO: f64 = 1e-2;

/// Centroid of a point set (mm); the origin for an empty one.
pub fn centroid(points: &[Vector3<f64>]) -> Vector3<f64> {
    let n = points.len().max(1) as f64;
    points.iter().fold(Vector3::zeros(), |a, p| a + p) / n
}

/// Scatter matrix `Σ (p_i − c)(p_i − c)ᵀ` (mm²) of a point set about `c`.
pub fn scatter(points: &[Vector3<f64>], centre: &Vector3<f64>) -> Matrix3<f64> {
    let mut s = Matrix3::zeros();
    for p in points {
        let d = p - centre;
        s += d * d.transpose();
    }
    s
}

/// Principal axes of a point set: centroid, scatter matrix, its eigenvalues
/// (descending, clamped at 0; the squares of the singular values of the
/// centred set) and the matching unit eigenvectors as columns, made
/// right-handed (`e3 = e1 × e2`).
#[derive(Debug, Clone, Copy)]
pub struct PrincipalAxes {
    pub centroid: Vector3<f64>,
    /// `Σ (p_i − c)(p_i − c)ᵀ` (mm²).
    pub scatter: Matrix3<f64>,
    /// Eigenvalues of the scatter (mm²), descending.
    pub eigenvalues: [f64; 3],
    /// The unit eigenvectors, in the order of `eigenvalues`.
    pub vectors: Matrix3<f64>,
}

/// [`PrincipalAxes`] by the symmetric eigendecomposition of the scatter
/// (accurate also for clustered eigenvalues; [`geometry`] is the faster
/// closed form when only the singular values are needed).
pub fn principal_axes(points: &[Vector3<f64>]) -> PrincipalAxes {
    let centroid = centroid(points);
    let scatter = scatter(points, &centroid);
    let eig = nalgebra::linalg::SymmetricEigen::new(scatter);
    let (eigenvalues, eigenvectors) = jacobi_polish(&scatter, eig.eigenvectors);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eigenvalues[b].total_cmp(&eigenvalues[a]));
    let e1 = eigenvectors.column(order[0]).into_owned();
    let e2 = eigenvectors.column(order[1]).into_owned();
    let e3 = e1.cross(&e2);
    PrincipalAxes {
        centroid,
        scatter,
        eigenvalues: order.map(|k| eigenvalues[k].max(0.0)),
        vectors: Matrix3::from_columns(&[e1, e2, e3]),
    }
}

/// Cyclic Jacobi rotations from the eigenvectors `v` of the symmetric `a`
/// until `D = Vᵀ A V` is diagonal to rounding (|D_pq| ≤ 4ε·max|D_ii|, at
/// most 8 sweeps; from a good start one or two): the eigenvalues (diagonal
/// of D) and the rotated eigenvectors. nalgebra's `SymmetricEigen` stops
/// early on some 3×3 scatters (VᵀAV off-diagonal at ~4e-9 of λ_max, found
/// by the property test below); the rotations take that to rounding.
fn jacobi_polish(a: &Matrix3<f64>, mut v: Matrix3<f64>) -> ([f64; 3], Matrix3<f64>) {
    let mut d = v.transpose() * a * v;
    for _ in 0..8 {
        let scale = d[(0, 0)].abs().max(d[(1, 1)].abs()).max(d[(2, 2)].abs());
        let tol = 4.0 * f64::EPSILON * scale;
        if d[(0, 1)].abs() <= tol && d[(0, 2)].abs() <= tol && d[(1, 2)].abs() <= tol {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            let apq = d[(p, q)];
            if apq.abs() <= tol {
                continue;
            }
            // The rotation P (P_pp = P_qq = c, P_pq = s, P_qp = −s) with
            // (PᵀDP)_pq = 0: t = s/c the smaller root of t² + 2θt − 1 = 0.
            let theta = (d[(q, q)] - d[(p, p)]) / (2.0 * apq);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            let mut r = Matrix3::identity();
            r[(p, p)] = c;
            r[(q, q)] = c;
            r[(p, q)] = s;
            r[(q, p)] = -s;
            d = r.transpose() * d * r;
            v *= r;
        }
    }
    ([d[(0, 0)], d[(1, 1)], d[(2, 2)]], v)
}

/// Shape of a point set: centroid and singular values of the centred set.
#[derive(Debug, Clone, Copy)]
pub struct Geometry {
    pub centroid: Vector3<f64>,
    /// Singular values of the 3 x n centred point matrix, descending (mm).
    pub singular_values: [f64; 3],
    /// RMS distance from the centroid (mm).
    pub rms_radius: f64,
}

/// Centroid and singular values of a point set.
pub fn geometry(points: &[Vector3<f64>]) -> Geometry {
    let n = points.len().max(1) as f64;
    let centroid = centroid(points);
    let scatter = scatter(points, &centroid);
    let l = symmetric3_eigenvalues(&scatter);
    let s = [
        l[0].max(0.0).sqrt(),
        l[1].max(0.0).sqrt(),
        l[2].max(0.0).sqrt(),
    ];
    Geometry {
        centroid,
        singular_values: s,
        rms_radius: (scatter.trace() / n).sqrt(),
    }
}

/// Eigenvalues of a symmetric 3x3 matrix, descending, in closed form
/// (the trigonometric solution of the characteristic cubic, O. K. Smith
/// 1961), free of iteration. The largest is exact to rounding; clustered
/// ones (two near zero for collinear points) only to about √ε·λ_max, ample
/// for the thresholds on their ratios ([`COLLINEAR_RATIO`] = 1e-2), so an
/// error message recomputes them by Jacobi iteration.
pub fn symmetric3_eigenvalues(a: &Matrix3<f64>) -> [f64; 3] {
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let q = a.trace() / 3.0;
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
    if p2 <= f64::MIN_POSITIVE {
        return [q, q, q];
    }
    let p = (p2 / 6.0).sqrt();
    let b = (a - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l1 = q + 2.0 * p * phi.cos();
    let l3 = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let l2 = 3.0 * q - l1 - l3;
    [l1, l2, l3]
}

/// Refuses point sets that do not determine a rigid transform: fewer than
/// `min_points`, non-finite coordinates, coincident points (RMS spread below
/// [`COINCIDENT_TOLERANCE_MM`]) or collinear ones (`s₂/s₁` below
/// [`COLLINEAR_RATIO`]). `name` says which set in the message.
pub fn check_geometry(name: &str, points: &[Vector3<f64>], min_points: usize) -> Result<Geometry> {
    if points.len() < min_points {
        return Err(Error::too_few(
            format!(
                "{name}: {} point pairs given, at least {min_points} non-collinear points are needed",
                points.len()
            ),
            points.len(),
            min_points,
        ));
    }
    if let Some(i) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        ensure_finite_at(name, i, points[i].as_slice())?;
    }
    let g = geometry(points);
    let [s1, s2, _] = g.singular_values;
    if g.rms_radius < COINCIDENT_TOLERANCE_MM {
        return Err(Error::degenerate_shape(
            format!(
                "{name}: the points coincide (RMS spread {:.3e} mm)",
                g.rms_radius
            ),
            g.singular_values,
        ));
    }
    if s2 < COLLINEAR_RATIO * s1 {
        // the message reports accurate singular values
        let sv = principal_axes(points).eigenvalues.map(f64::sqrt);
        let (s1, s2) = (sv[0], sv[1]);
        return Err(Error::degenerate_shape(
            format!(
                "{name}: the points are collinear (singular values {s1:.4e}, {s2:.4e} mm; ratio {:.3e} < {COLLINEAR_RATIO}), so the rotation about their line is not observable",
                s2 / s1
            ),
            sv,
        ));
    }
    Ok(g)
}

/// [`Error::InvalidInput`] on `current` unless it pairs with `original`
/// (the same number of points).
pub fn check_same_length(original: &[Vector3<f64>], current: &[Vector3<f64>]) -> Result<()> {
    if original.len() == current.len() {
        Ok(())
    } else {
        Err(Error::invalid(
            "current",
            format!(
                "has {} points, original has {}",
                current.len(),
                original.len()
            ),
        ))
    }
}

/// Checks a set of pairs: equal lengths, at least 3, finite, neither set
/// coincident nor collinear.
pub fn check_pairs(original: &[Vector3<f64>], current: &[Vector3<f64>]) -> Result<Geometry> {
    check_same_length(original, current)?;
    check_geometry("original", original, 3)?;
    check_geometry("current", current, 3)
}

/// How good an estimate is.
#[derive(Debug, Clone, PartialEq)]
pub struct Quality {
    /// Per-point residual norms (mm for points, px for images).
    pub residuals: Vec<f64>,
    /// `sqrt(Σ residual² / n)`.
    pub residual_rms: f64,
    /// 6x6 covariance over [position (mm); rotation vector (rad)] in E_b,
    /// left perturbation `R = exp([δ]×) R̂`.
    pub covariance: Matrix6<f64>,
    /// Square roots of the position diagonal (mm).
    pub std_position: [f64; 3],
    /// Square roots of the rotation diagonal (rad).
    pub std_rotation: [f64; 3],
    /// Condition number of the Jacobian with its rotation columns scaled by
    /// the RMS distance ρ of the points from their centroid (so both blocks
    /// are in mm): `sqrt(λ_max / λ_min)` of `S JᵀJ S`, `S = diag(1,1,1,1/ρ,1/ρ,1/ρ)`.
    pub condition_number: f64,
}

/// Quality of a pose estimate from its left-perturbation normal equations
/// (residual variance `σ² = F / (m − 6)` times `(JᵀJ)⁻¹`, or `(JᵀJ)⁻¹`
/// alone when `unit_variance` is set because the residuals are already
/// whitened), per-point residual norms and the scaled condition number.
pub fn quality_from_normal(
    ne: &Normal<6>,
    residuals: Vec<f64>,
    scalar_residuals: usize,
    rms_radius: f64,
    unit_variance: bool,
) -> Result<Quality> {
    let n = residuals.len().max(1) as f64;
    let residual_rms = (residuals.iter().map(|r| r * r).sum::<f64>() / n).sqrt();
    // The condition number from the eigenvalues of the scaled normal matrix
    // A = S JᵀJ S, and (JᵀJ)⁻¹ = S A⁻¹ S through the Cholesky factor of A.
    let rho = rms_radius.max(f64::MIN_POSITIVE);
    let sd = Vector6::new(1.0, 1.0, 1.0, 1.0 / rho, 1.0 / rho, 1.0 / rho);
    let s = Matrix6::from_diagonal(&sd);
    let a = s * ne.jtj * s;
    if !a.iter().all(|v| v.is_finite()) {
        return Err(Error::singular("JᵀJ is not finite"));
    }
    let eigenvalues = a.symmetric_eigenvalues();
    let (lmax, lmin) = (eigenvalues.max(), eigenvalues.min());
    let singular = |lmin: f64| {
        let c = if lmin > 0.0 {
            lmax / lmin
        } else {
            f64::INFINITY
        };
        Error::ill_conditioned(format!("JᵀJ is singular (condition number {c:.3e})"), c)
    };
    if lmin.is_nan() || lmin <= 1e-15 * lmax {
        return Err(singular(lmin));
    }
    let condition_number = (lmax / lmin).sqrt();
    let inv_a = a.cholesky().ok_or_else(|| singular(lmin))?.inverse();
    let inv = s * inv_a * s;
    let sigma2 = if unit_variance {
        1.0
    } else if scalar_residuals > 6 {
        ne.cost / (scalar_residuals - 6) as f64
    } else {
        // exactly determined: no redundancy to estimate the noise from
        f64::NAN
    };
    let covariance = inv * sigma2;
    Ok(Quality {
        residuals,
        residual_rms,
        std_position: [0, 1, 2].map(|k| covariance[(k, k)].max(0.0).sqrt()),
        std_rotation: [3, 4, 5].map(|k| covariance[(k, k)].max(0.0).sqrt()),
        covariance,
        condition_number,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pose::Pose;
    use crate::core::test_support::{any_pose, cube_points};
    use proptest::prelude::*;

    fn cloud() -> impl Strategy<Value = Vec<Vector3<f64>>> {
        proptest::collection::vec(proptest::array::uniform3(-400.0..400.0f64), 3..30)
            .prop_map(|v| v.into_iter().map(Vector3::from).collect())
    }

    #[test]
    fn too_few_coincident_and_collinear_carry_their_numbers() {
        let two = [Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.0, 2.0, 3.0)];
        match check_geometry("current", &two, 3) {
            Err(Error::Degenerate {
                reason,
                given,
                needed,
                singular_values,
            }) => {
                assert!(reason.contains("2 point pairs given"), "{reason}");
                assert_eq!((given, needed, singular_values), (Some(2), Some(3), None));
            }
            other => panic!("{other:?}"),
        }
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 4];
        match check_geometry("original", &same, 3) {
            Err(Error::Degenerate {
                reason,
                singular_values: Some(s),
                ..
            }) => {
                assert!(reason.contains("coincide"), "{reason}");
                assert!(s.iter().all(|v| *v < COINCIDENT_TOLERANCE_MM), "{s:?}");
            }
            other => panic!("{other:?}"),
        }
        let line: Vec<_> = (0..5)
            .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 0.0))
            .collect();
        match check_geometry("current", &line, 3) {
            Err(Error::Degenerate {
                reason,
                singular_values: Some(s),
                ..
            }) => {
                assert!(reason.contains("collinear"), "{reason}");
                // the spread along the line: sqrt(Σ |p_i − c̄|²) = sqrt(50) mm
                assert!((s[0] - 50f64.sqrt()).abs() < 1e-12, "{s:?}");
                assert!(s[1] < 1e-12 && s[2] < 1e-12, "{s:?}");
            }
            other => panic!("{other:?}"),
        }
        let mut bad = cube_points();
        bad[2].y = f64::INFINITY;
        assert!(matches!(
            check_geometry("current", &bad, 3),
            Err(Error::InvalidInput { ref field, .. }) if field == "current[2][1]"
        ));
        assert!(matches!(
            check_same_length(&cube_points(), &cube_points()[1..]),
            Err(Error::InvalidInput { ref field, .. }) if field == "current"
        ));
    }

    #[test]
    fn singular_normal_equations_carry_the_condition_number() {
        // a rotation about an axis the points do not observe: JᵀJ of three
        // collinear points
        let line: Vec<_> = (0..3)
            .map(|i| Vector3::new(100.0 * i as f64, 0.0, 0.0))
            .collect();
        let ne = crate::core::calib::points::normal_left(&Pose::identity(), &line, &line);
        match quality_from_normal(&ne, vec![0.0; 3], 9, 100.0, false) {
            Err(Error::Singular {
                condition_number: Some(c),
                ..
            }) => assert!(c >= 1e15, "{c}"),
            other => panic!("{other:?}"),
        }
    }

    proptest! {
        #[test]
        fn shape_is_invariant_under_rigid_motion(points in cloud(), t in any_pose(500.0, 3.0)) {
            let moved: Vec<_> = points.iter().map(|p| t.transform_point(p)).collect();
            let (g, h) = (geometry(&points), geometry(&moved));
            prop_assert!((t.transform_point(&g.centroid) - h.centroid).amax() < 1e-9);
            prop_assert!((g.rms_radius - h.rms_radius).abs() < 1e-9 * (1.0 + g.rms_radius));
            for k in 0..3 {
                prop_assert!((g.singular_values[k] - h.singular_values[k]).abs() < 1e-6 * (1.0 + g.singular_values[0]));
            }
        }

        #[test]
        fn principal_axes_diagonalise_the_scatter(points in cloud()) {
            let a = principal_axes(&points);
            let c = centroid(&points);
            prop_assert!((a.centroid - c).amax() < 1e-12 * (1.0 + c.amax()));
            // the scatter is Σ (p − c)(p − c)ᵀ
            let direct = points.iter().fold(Matrix3::zeros(), |m, p| m + (p - c) * (p - c).transpose());
            prop_assert!((a.scatter - direct).amax() <= 1e-9 * (1.0 + direct.amax()));
            // V is a rotation and Vᵀ S V = diag(λ), λ descending and ≥ 0
            let v = a.vectors;
            prop_assert!((v.transpose() * v - Matrix3::identity()).amax() < 1e-9);
            prop_assert!((v.determinant() - 1.0).abs() < 1e-9);
            let d = v.transpose() * a.scatter * v;
            let scale = 1.0 + a.eigenvalues[0];
            for i in 0..3 {
                prop_assert!((d[(i, i)] - a.eigenvalues[i]).abs() < 1e-9 * scale);
                for j in 0..3 {
                    if i != j {
                        prop_assert!(d[(i, j)].abs() < 1e-9 * scale);
                    }
                }
            }
            prop_assert!(a.eigenvalues[0] >= a.eigenvalues[1] && a.eigenvalues[1] >= a.eigenvalues[2] && a.eigenvalues[2] >= 0.0);
            // and the closed form of `geometry` agrees with it
            let g = geometry(&points);
            for k in 0..3 {
                prop_assert!((g.singular_values[k].powi(2) - a.eigenvalues[k]).abs() < 1e-6 * scale);
            }
            prop_assert!((g.rms_radius.powi(2) * points.len() as f64 - a.scatter.trace()).abs() < 1e-9 * scale);
        }

        #[test]
        fn points_on_a_line_are_collinear_and_a_box_is_not(
            start in proptest::array::uniform3(-300.0..300.0f64),
            dir in proptest::array::uniform3(-1.0..1.0f64),
            n in 3..20usize,
            t in any_pose(500.0, 3.0),
        ) {
            let d = Vector3::from(dir);
            prop_assume!(d.norm() > 1e-2);
            let line: Vec<_> = (0..n).map(|i| Vector3::from(start) + d * (10.0 * i as f64)).collect();
            let is_collinear = matches!(
                check_geometry("p", &line, 3),
                Err(Error::Degenerate { singular_values: Some(_), .. })
            );
            prop_assert!(is_collinear);
            let moved: Vec<_> = cube_points().iter().map(|p| t.transform_point(p)).collect();
            prop_assert!(check_geometry("p", &moved, 3).is_ok());
        }

        #[test]
        fn quality_of_exact_pairs_matches_the_direct_inverse(t in any_pose(500.0, 3.0)) {
            // noise-free pairs: zero residuals, σ² = 0 from the residuals, so
            // ask for the unit-variance covariance (JᵀJ)⁻¹ and compare
            let current = cube_points();
            let original: Vec<_> = current.iter().map(|c| t.transform_point(c)).collect();
            let ne = crate::core::calib::points::normal_left(&t, &original, &current);
            let g = geometry(&current);
            let q = quality_from_normal(&ne, vec![0.0; 8], 24, g.rms_radius, true).unwrap();
            let inv = ne.jtj.try_inverse().unwrap();
            prop_assert!((q.covariance - inv).amax() < 1e-9 * inv.amax());
            for k in 0..3 {
                prop_assert!((q.std_position[k] - inv[(k, k)].sqrt()).abs() < 1e-9);
                prop_assert!((q.std_rotation[k] - inv[(k + 3, k + 3)].sqrt()).abs() < 1e-9);
            }
            prop_assert!(q.condition_number >= 1.0 && q.condition_number.is_finite());
            prop_assert_eq!(q.residual_rms, 0.0);
        }
    }
}
