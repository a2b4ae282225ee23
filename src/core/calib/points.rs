//! Method 1, internal sensors (SPEC §4): T_bb1 = `base_from_current` from
//! pairs of points, `λ_i` in E_b (original) and `c_i` in E_b1 (current),
//! by least squares on the residual (3.8)
//!
//! ```text
//! f_i = λ_i − P_bb1 − R_bb1 c_i,     F = Σ ‖f_i‖²
//! ```
//!
//! - `closed-form`: the global optimum without a start (Kabsch/Umeyama
//!   without scale): `R = polar(Σ (λ_i − λ̄)(c_i − c̄)ᵀ)`, `P = λ̄ − R c̄`;
//! - `gauss-newton` (3.12) and `levenberg-marquardt` (Appendix A), started
//!   from the closed form unless an initial value is given, over either the
//!   thesis' ZYZ Euler angles (Jacobian 3.11) or a singularity-free
//!   rotation-vector perturbation on the left, `R ← exp([δ]×) R`
//!   (`quaternion`: the rotation is stored as a unit quaternion).
//!
//! Degenerate input is refused before solving (see [`check_geometry`]; the
//! checks, the point-set geometry and the quality block live in
//! [`super::geometry`] and are re-exported here).
//! Every estimate reports per-point residuals, the covariance over
//! [position (mm); rotation vector (rad), left perturbation in E_b] and the
//! condition number (see [`Quality`]).

use nalgebra::{Matrix3, Matrix6, SVector, Vector3, Vector6};

use super::geometry::centroid;
pub use super::geometry::{
    check_geometry, check_pairs, geometry, quality_from_normal, symmetric3_eigenvalues, Geometry,
    Quality, COINCIDENT_TOLERANCE_MM, COLLINEAR_RATIO,
};
use crate::core::error::{Error, Result};
use crate::core::lsq::{self, Normal, Problem, Stopping};
use crate::core::pose::Pose;
use crate::core::rotation;

/// Estimation algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Solver {
    /// Closed-form global optimum (SVD), no iteration.
    ClosedForm,
    /// Gauss–Newton (3.12).
    GaussNewton,
    /// Levenberg–Marquardt (Appendix A).
    #[default]
    LevenbergMarquardt,
}

/// How the iterative solvers parameterise the rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Parameterization {
    /// `[P; φ, ϑ, ψ]`, the thesis' (singular at ϑ = 0, π).
    EulerZyz,
    /// Unit quaternion with a rotation-vector update on the left
    /// (singularity-free).
    #[default]
    Quaternion,
}

/// Solver options.
#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub solver: Solver,
    pub parameterization: Parameterization,
    /// Gauss–Newton step α ∈ (0, 1].
    pub step: f64,
    /// Choose α by the Armijo rule (Gauss–Newton).
    pub armijo: bool,
    pub stopping: Stopping,
    /// Start of the iterative solvers; the closed form when `None`.
    pub initial: Option<Pose>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            solver: Solver::default(),
            parameterization: Parameterization::default(),
            step: 1.0,
            armijo: false,
            stopping: Stopping::default(),
            initial: None,
        }
    }
}

/// An estimate of T_bb1 with its quality.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// T_bb1: `p_b = R p_b1 + t`.
    pub base_from_current: Pose,
    pub points_used: usize,
    pub iterations: usize,
    pub converged: bool,
    pub quality: Quality,
}

/// Closed-form least-squares T_bb1 (no initial guess): the rotation nearest
/// to the cross-covariance `Σ (λ_i − λ̄)(c_i − c̄)ᵀ` and `P = λ̄ − R c̄`.
/// Inputs are assumed checked ([`check_pairs`]).
pub fn closed_form(original: &[Vector3<f64>], current: &[Vector3<f64>]) -> Result<Pose> {
    let lc = centroid(original);
    let cc = centroid(current);
    let mut m = Matrix3::zeros();
    for (l, c) in original.iter().zip(current) {
        m += (l - lc) * (c - cc).transpose();
    }
    let r = rotation::project_to_so3(&m)?;
    Ok(Pose::new(r, lc - r * cc))
}

/// The points problem in a given parameterisation.
struct PointsProblem<'a> {
    original: &'a [Vector3<f64>],
    current: &'a [Vector3<f64>],
}

/// Normal equations of `f_i = λ_i − P − R c_i` given per-point blocks
/// `B_i = ∂f_i/∂(rotation parameters)` (so `J_i = [−I, B_i]`).
#[inline]
fn accumulate(ne: &mut Normal<6>, f: &Vector3<f64>, b: &Matrix3<f64>) {
    let bt = b.transpose();
    let mut block = Matrix6::zeros();
    block
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    block.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-b));
    block.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-bt));
    block.fixed_view_mut::<3, 3>(3, 3).copy_from(&(bt * b));
    ne.jtj += block;
    let g_p = -f;
    let g_r = bt * f;
    ne.jtf += Vector6::new(g_p.x, g_p.y, g_p.z, g_r.x, g_r.y, g_r.z);
    ne.cost += f.norm_squared();
}

fn empty_normal() -> Normal<6> {
    Normal {
        jtj: Matrix6::zeros(),
        jtf: Vector6::zeros(),
        cost: 0.0,
    }
}

impl PointsProblem<'_> {
    fn cost_of(&self, pose: &Pose) -> f64 {
        self.original
            .iter()
            .zip(self.current)
            .map(|(l, c)| (l - pose.transform_point(c)).norm_squared())
            .sum()
    }

    /// Normal equations for the left rotation-vector perturbation.
    fn linearize_left(&self, pose: &Pose) -> Normal<6> {
        normal_left(pose, self.original, self.current)
    }
}

/// `x ⊞ δ = (exp([δ_r]×) R, t + δ_p)`, the rotation re-orthonormalised
/// cheaply through the quaternion: the update of every pose problem over
/// [`normal_left`]'s parameters.
pub fn retract_left(x: &Pose, d: &SVector<f64, 6>) -> Pose {
    let r = rotation::exp_so3(&Vector3::new(d[3], d[4], d[5])) * x.rotation;
    let q = rotation::quaternion_from_matrix(&r);
    let r = rotation::matrix_from_quaternion(q).unwrap_or(r);
    Pose::new(r, x.translation + Vector3::new(d[0], d[1], d[2]))
}

/// Normal equations of method 1's residual `f_i = λ_i − P − R c_i` at
/// `pose` for the left rotation-vector perturbation (`J_i = [−I, [R c_i]×]`):
/// the quality block of every estimator of T_bb1 from point pairs.
pub fn normal_left(pose: &Pose, original: &[Vector3<f64>], current: &[Vector3<f64>]) -> Normal<6> {
    let mut ne = empty_normal();
    for (l, c) in original.iter().zip(current) {
        let rc = pose.rotation * c;
        let f = l - pose.translation - rc;
        // ∂f/∂δ of −exp([δ]×) R c = [R c]×
        accumulate(&mut ne, &f, &rotation::skew(&rc));
    }
    ne
}

/// Pose stored with its rotation; update on the left.
struct LeftProblem<'a>(PointsProblem<'a>);

impl Problem<6> for LeftProblem<'_> {
    type Params = Pose;
    fn cost(&self, x: &Pose) -> Result<f64> {
        Ok(self.0.cost_of(x))
    }
    fn linearize(&self, x: &Pose) -> Result<Normal<6>> {
        Ok(self.0.linearize_left(x))
    }
    fn retract(&self, x: &Pose, d: &SVector<f64, 6>) -> Pose {
        retract_left(x, d)
    }
    fn scale(&self, x: &Pose) -> f64 {
        x.translation.amax()
    }
}

/// `[P; φ, ϑ, ψ]` with additive update (3.11).
struct EulerProblem<'a>(PointsProblem<'a>);

fn euler_pose(x: &Vector6<f64>) -> Pose {
    Pose::new(
        rotation::matrix_from_euler_zyz([x[3], x[4], x[5]]),
        Vector3::new(x[0], x[1], x[2]),
    )
}

impl Problem<6> for EulerProblem<'_> {
    type Params = Vector6<f64>;
    fn cost(&self, x: &Vector6<f64>) -> Result<f64> {
        Ok(self.0.cost_of(&euler_pose(x)))
    }
    fn linearize(&self, x: &Vector6<f64>) -> Result<Normal<6>> {
        let pose = euler_pose(x);
        let d = rotation::euler_zyz_derivatives([x[3], x[4], x[5]]);
        let mut ne = empty_normal();
        for (l, c) in self.0.original.iter().zip(self.0.current) {
            let f = l - pose.translation - pose.rotation * c;
            let b = Matrix3::from_columns(&[-(d[0] * c), -(d[1] * c), -(d[2] * c)]);
            accumulate(&mut ne, &f, &b);
        }
        Ok(ne)
    }
    fn retract(&self, x: &Vector6<f64>, d: &SVector<f64, 6>) -> Vector6<f64> {
        x + d
    }
    fn scale(&self, x: &Vector6<f64>) -> f64 {
        x.fixed_rows::<3>(0).amax()
    }
}

/// Estimates T_bb1 from point pairs (method 1). `original[i]` (E_b) and
/// `current[i]` (E_b1) are the same physical point.
pub fn estimate(
    original: &[Vector3<f64>],
    current: &[Vector3<f64>],
    opts: &Options,
) -> Result<Estimate> {
    let current_geometry = check_pairs(original, current)?;
    if !(opts.step > 0.0 && opts.step <= 1.0) {
        return Err(Error::invalid("step", "must be in (0, 1]"));
    }
    let problem = PointsProblem { original, current };
    let start = match (opts.initial, opts.solver) {
        (Some(p), s) if s != Solver::ClosedForm => p,
        _ => closed_form(original, current)?,
    };
    let (pose, iterations, converged) = match (opts.solver, opts.parameterization) {
        (Solver::ClosedForm, _) => (start, 0, true),
        (solver, Parameterization::Quaternion) => {
            let p = LeftProblem(problem);
            let s = match solver {
                Solver::GaussNewton => {
                    lsq::gauss_newton(&p, start, opts.step, opts.armijo, opts.stopping)?
                }
                _ => lsq::levenberg_marquardt(&p, start, opts.stopping)?,
            }
            .finite(opts.stopping.tolerance)?;
            (s.x, s.iterations, s.converged())
        }
        (solver, Parameterization::EulerZyz) => {
            let e = start.euler_zyz();
            let x0 = Vector6::new(
                start.translation.x,
                start.translation.y,
                start.translation.z,
                e[0],
                e[1],
                e[2],
            );
            let p = EulerProblem(problem);
            let s = match solver {
                Solver::GaussNewton => {
                    lsq::gauss_newton(&p, x0, opts.step, opts.armijo, opts.stopping)?
                }
                _ => lsq::levenberg_marquardt(&p, x0, opts.stopping)?,
            }
            .finite(opts.stopping.tolerance)?;
            (euler_pose(&s.x), s.iterations, s.converged())
        }
    };
    let problem = PointsProblem { original, current };
    let ne = problem.linearize_left(&pose);
    let residuals = original
        .iter()
        .zip(current)
        .map(|(l, c)| (l - pose.transform_point(c)).norm())
        .collect();
    let quality = quality_from_normal(
        &ne,
        residuals,
        3 * original.len(),
        current_geometry.rms_radius,
        false,
    )?;
    Ok(Estimate {
        base_from_current: pose,
        points_used: original.len(),
        iterations,
        converged,
        quality,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::test_support::cube_points;
    use proptest::prelude::*;

    #[test]
    fn collinear_and_coincident_are_rejected() {
        let line: Vec<_> = (0..5)
            .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 0.0))
            .collect();
        assert!(matches!(
            check_pairs(&line, &line),
            Err(Error::Degenerate { .. })
        ));
        let same = vec![Vector3::new(1.0, 2.0, 3.0); 4];
        assert!(matches!(
            check_pairs(&same, &same),
            Err(Error::Degenerate { .. })
        ));
        let two = vec![Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.0, 2.0, 3.0)];
        assert!(matches!(
            check_pairs(&two, &two),
            Err(Error::Degenerate { .. })
        ));
        let mut bad = cube_points();
        bad[2].x = f64::NAN;
        assert!(matches!(
            check_pairs(&bad, &bad),
            Err(Error::InvalidInput { .. })
        ));
    }

    #[test]
    fn closed_form_eigenvalues_match_nalgebra() {
        let pts = cube_points();
        let mut m = Matrix3::zeros();
        for p in &pts {
            m += p * p.transpose();
        }
        m[(0, 1)] += 3.0;
        m[(1, 0)] += 3.0;
        let ours = symmetric3_eigenvalues(&m);
        let mut theirs: Vec<f64> = nalgebra::linalg::SymmetricEigen::new(m)
            .eigenvalues
            .iter()
            .copied()
            .collect();
        theirs.sort_by(|a, b| b.total_cmp(a));
        for k in 0..3 {
            assert!(
                (ours[k] - theirs[k]).abs() < 1e-9 * theirs[0],
                "{ours:?} {theirs:?}"
            );
        }
        assert_eq!(
            symmetric3_eigenvalues(&Matrix3::identity()),
            [1.0, 1.0, 1.0]
        );
        let d = symmetric3_eigenvalues(&Matrix3::from_diagonal(&Vector3::new(2.0, 5.0, 0.0)));
        assert!((d[0] - 5.0).abs() < 1e-14 && (d[1] - 2.0).abs() < 1e-14 && d[2].abs() < 1e-14);
    }

    #[test]
    fn planar_points_are_fine() {
        let plane: Vec<_> = cube_points().into_iter().filter(|p| p.z < 100.0).collect();
        let t = Pose::from_euler_zyz([1.0, 2.0, 3.0], [0.3, 0.4, 0.5]).unwrap();
        let orig: Vec<_> = plane.iter().map(|c| t.transform_point(c)).collect();
        let e = estimate(&orig, &plane, &Options::default()).unwrap();
        assert!((e.base_from_current.translation - t.translation).amax() < 1e-9);
    }

    fn any_pose() -> impl Strategy<Value = Pose> {
        crate::core::test_support::any_pose(500.0, 3.2)
    }

    proptest! {
        #[test]
        fn noise_free_motions_are_recovered(t in any_pose(), euler in any::<bool>(), solver in 0..3usize) {
            let current = cube_points();
            let original: Vec<_> = current.iter().map(|c| t.transform_point(c)).collect();
            let opts = Options {
                solver: [Solver::ClosedForm, Solver::GaussNewton, Solver::LevenbergMarquardt][solver],
                parameterization: if euler { Parameterization::EulerZyz } else { Parameterization::Quaternion },
                ..Options::default()
            };
            let e = estimate(&original, &current, &opts).unwrap();
            let (dp, dr) = e.base_from_current.distance(&t);
            prop_assert!(dp < 1e-9 && dr < 1e-9, "{} {}", dp, dr);
        }

        #[test]
        fn all_solvers_reach_the_same_optimum(t in any_pose(), noise in proptest::collection::vec(-1.0..1.0f64, 24)) {
            let current = cube_points();
            let original = crate::core::test_support::moved_with_noise(&t, &current, &noise);
            let cf = estimate(&original, &current, &Options { solver: Solver::ClosedForm, ..Options::default() }).unwrap();
            // start away from the optimum so the iterations do real work
            let start = Pose::new(rotation::exp_so3(&Vector3::new(0.2, -0.1, 0.15)) * t.rotation, t.translation + Vector3::new(5.0, -3.0, 2.0));
            for solver in [Solver::GaussNewton, Solver::LevenbergMarquardt] {
                for par in [Parameterization::EulerZyz, Parameterization::Quaternion] {
                    let e = estimate(&original, &current, &Options { solver, parameterization: par, initial: Some(start), ..Options::default() }).unwrap();
                    let (dp, dr) = e.base_from_current.distance(&cf.base_from_current);
                    // the iterations stop on a step of 1e-12 relative to the
                    // pose's scale (translations up to 500 mm): 1e-10 rad is
                    // 1.4e-8 mm at the cube's RMS radius of 138 mm (1.13e-11
                    // rad was seen, the regression file's third case)
                    prop_assert!(dp < 1e-9 && dr < 1e-10, "{:?} {:?} {} {} it={} conv={}", solver, par, dp, dr, e.iterations, e.converged);
                }
            }
        }
    }
}
