//! The reprojection problem of [`super::estimate_pnp`] over T_bb1 =
//! `base_from_current`: its cost, normal equations (in the camera frame,
//! where the projection Jacobian is sparse) and retraction, and the
//! refinement of one start.

use nalgebra::{Matrix3, Matrix6, SVector, Vector2, Vector3, Vector6};

use super::model::{as_invalid, Camera, Projector};
use crate::core::error::{Error, Result};
use crate::core::lsq::{self, Normal, Problem, Stopping};
use crate::core::pose::Pose;
use crate::core::rotation;

/// The reprojection problem over T_bb1 = `base_from_current` (pixels).
///
/// The solver's rotation parameters are `ρ δ_r` (mm), `ρ` the RMS radius of
/// the points, so that both blocks of the Jacobian have the same units and
/// size and Levenberg–Marquardt's damping `μ I` treats them alike; the
/// quality is computed in the unscaled `[δ_p; δ_r]`.
pub(crate) struct PnpProblem<'a> {
    pub(crate) proj: Projector,
    pub(crate) current: &'a [Vector3<f64>],
    pub(crate) image: &'a [Vector2<f64>],
    /// `ρ` (mm).
    pub(crate) rot_scale: f64,
}

impl<'a> PnpProblem<'a> {
    pub(crate) fn new(
        camera: &Camera,
        current: &'a [Vector3<f64>],
        image: &'a [Vector2<f64>],
        rot_scale: f64,
    ) -> Self {
        Self {
            proj: camera.projector(),
            current,
            image,
            rot_scale,
        }
    }

    /// Camera-frame coordinates of a point `c` of E_b1 under T_bb1 = `x`.
    #[inline]
    pub(crate) fn camera_point(&self, x: &Pose, c: &Vector3<f64>) -> Vector3<f64> {
        self.proj
            .camera_from_base
            .transform_point(&x.transform_point(c))
    }

    /// Reprojection residual norms (pixels); `None` when a point is behind
    /// the camera.
    pub(crate) fn residuals(&self, x: &Pose) -> std::result::Result<Vec<f64>, usize> {
        self.current
            .iter()
            .zip(self.image)
            .enumerate()
            .map(|(i, (c, m))| {
                let pc = self.camera_point(x, c);
                match self.proj.try_image(&pc) {
                    Some(uv) => Ok((uv - m).norm()),
                    None => Err(i),
                }
            })
            .collect()
    }

    /// Index of the first point without an image (at or behind the camera
    /// plane, or not beyond the port).
    pub(crate) fn first_behind(&self, x: &Pose) -> Option<usize> {
        self.current
            .iter()
            .position(|c| !self.proj.visible(&self.camera_point(x, c)))
    }
}

impl Problem<6> for PnpProblem<'_> {
    type Params = Pose;

    /// `Σ ‖r_i‖²` (pixel²), +∞ when a point is at or behind the camera plane
    /// (so the solvers reject such steps).
    fn cost(&self, x: &Pose) -> Result<f64> {
        let m = self.proj.camera_from_base.compose(x);
        let mut cost = 0.0;
        for (c, uv) in self.current.iter().zip(self.image) {
            let pc = m.rotation * c + m.translation;
            let Some(im) = self.proj.try_image(&pc) else {
                return Ok(f64::INFINITY);
            };
            cost += (im - uv).norm_squared();
        }
        Ok(cost)
    }

    /// The normal equations in the solver's parameters, the camera-frame
    /// perturbation `[ε_p; s ε_r]` ([`PnpProblem::normal_in_camera`]).
    fn linearize(&self, x: &Pose) -> Result<Normal<6>> {
        self.normal_in_camera(x, self.rot_scale)
    }

    /// `x ⊞ [ε_p; s ε_r]`: the base-frame perturbation `δ = R_bc ε`.
    fn retract(&self, x: &Pose, d: &SVector<f64, 6>) -> Pose {
        let rcb = &self.proj.camera_from_base.rotation;
        let dp = rcb.tr_mul(&Vector3::new(d[0], d[1], d[2]));
        let dr = rcb.tr_mul(&Vector3::new(d[3], d[4], d[5])) / self.rot_scale;
        retract_left(x, &Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z))
    }

    fn scale(&self, x: &Pose) -> f64 {
        x.translation.amax()
    }
}

impl PnpProblem<'_> {
    /// Normal equations in the base-frame perturbation `[δ_p; s δ_r]`
    /// (`p_b = exp([δ_r]×) R c_i + t + δ_p`): `J = J_c B`, `B = diag(R_cb,
    /// R_cb)`, from [`PnpProblem::normal_in_camera`].
    pub(crate) fn normal(&self, x: &Pose, s: f64) -> Result<Normal<6>> {
        let ne = self.normal_in_camera(x, s)?;
        let rcb = &self.proj.camera_from_base.rotation;
        let mut b = Matrix6::zeros();
        b.fixed_view_mut::<3, 3>(0, 0).copy_from(rcb);
        b.fixed_view_mut::<3, 3>(3, 3).copy_from(rcb);
        Ok(Normal {
            jtj: b.transpose() * ne.jtj * b,
            jtf: b.transpose() * ne.jtf,
            cost: ne.cost,
        })
    }

    /// Normal equations in the camera-frame perturbation `[ε_p; s ε_r]`,
    /// `ε = R_cb δ`: with `w_i = R_cb R c_i` and `p_c = w_i + t_c`, `p_c`
    /// moves by `ε_p − w_i × ε_r`, so row k of the Jacobian is
    /// `[a_k, (w_i × a_k)/s]` with `a_k` row k of `∂[u, v]/∂p_c`, the
    /// camera's Jacobian (lens and port) at the point.
    pub(crate) fn normal_in_camera(&self, x: &Pose, s: f64) -> Result<Normal<6>> {
        let m = self.proj.camera_from_base.compose(x);
        let q = 1.0 / s;
        // the blocks of JᵀJ = [[AᵀA, AᵀB], [BᵀA, BᵀB]] (rows of B: the
        // scaled w × a_k), accumulated on their upper triangles
        let mut aa = [0.0f64; 6];
        let mut ab = Matrix3::zeros();
        let mut bb = [0.0f64; 6];
        let mut g = [0.0f64; 6];
        let mut cost = 0.0;
        for (i, (c, uv)) in self.current.iter().zip(self.image).enumerate() {
            let w = m.rotation * c;
            let pc = w + m.translation;
            let Some((im, a)) = self.proj.try_jacobian(&pc) else {
                let e = self
                    .proj
                    .camera
                    .jacobian_in_camera(&pc)
                    .err()
                    .unwrap_or_else(|| {
                        crate::core::error::Error::not_visible("point", "has no image")
                    });
                return Err(as_invalid(e).at_field(format!("points_in_current[{i}]")));
            };
            let (r1, r2) = (im.x - uv.x, im.y - uv.y);
            let a1 = Vector3::new(a[(0, 0)], a[(0, 1)], a[(0, 2)]);
            let a2 = Vector3::new(a[(1, 0)], a[(1, 1)], a[(1, 2)]);
            let u = w.cross(&a1) * q;
            let v = w.cross(&a2) * q;
            sym_add(&mut aa, &a1, &a2);
            sym_add(&mut bb, &u, &v);
            ab += a1 * u.transpose() + a2 * v.transpose();
            for k in 0..3 {
                g[k] += a1[k] * r1 + a2[k] * r2;
                g[3 + k] += u[k] * r1 + v[k] * r2;
            }
            cost += r1 * r1 + r2 * r2;
        }
        let mut jtj = Matrix6::zeros();
        jtj.fixed_view_mut::<3, 3>(0, 0).copy_from(&sym(&aa));
        jtj.fixed_view_mut::<3, 3>(0, 3).copy_from(&ab);
        jtj.fixed_view_mut::<3, 3>(3, 0).copy_from(&ab.transpose());
        jtj.fixed_view_mut::<3, 3>(3, 3).copy_from(&sym(&bb));
        Ok(Normal {
            jtj,
            jtf: Vector6::from_column_slice(&g),
            cost,
        })
    }
}

/// Adds `p pᵀ + q qᵀ` to the upper triangle `[00, 01, 02, 11, 12, 22]`.
#[inline]
fn sym_add(t: &mut [f64; 6], p: &Vector3<f64>, q: &Vector3<f64>) {
    t[0] += p.x * p.x + q.x * q.x;
    t[1] += p.x * p.y + q.x * q.y;
    t[2] += p.x * p.z + q.x * q.z;
    t[3] += p.y * p.y + q.y * q.y;
    t[4] += p.y * p.z + q.y * q.z;
    t[5] += p.z * p.z + q.z * q.z;
}

/// The symmetric matrix of an upper triangle.
#[inline]
fn sym(t: &[f64; 6]) -> Matrix3<f64> {
    Matrix3::new(t[0], t[1], t[2], t[1], t[3], t[4], t[2], t[4], t[5])
}

/// `(exp([δ_r]×) R, t + δ_p)`. The product of two rotations is orthonormal
/// to rounding, so the drift over a refinement stays near 1e-15; the answer
/// is re-orthonormalised once ([`orthonormalised`]).
pub(crate) fn retract_left(x: &Pose, d: &SVector<f64, 6>) -> Pose {
    let r = rotation::exp_so3(&Vector3::new(d[3], d[4], d[5])) * x.rotation;
    Pose::new(r, x.translation + Vector3::new(d[0], d[1], d[2]))
}

/// `x` with its rotation re-orthonormalised through the quaternion.
pub(crate) fn orthonormalised(x: &Pose) -> Pose {
    let q = rotation::quaternion_from_matrix(&x.rotation);
    let r = rotation::matrix_from_quaternion(q).unwrap_or(x.rotation);
    Pose::new(r, x.translation)
}

/// Gauss–Newton iterations (Armijo rule) tried before Levenberg–Marquardt.
const GAUSS_NEWTON_ITERATIONS: usize = 10;

/// Refines a start: a few Gauss–Newton steps with the Armijo rule (fast from
/// the good starts above, where LM's initial damping μ₀ = 10⁻⁴·tr(JᵀJ) only
/// slows it); when they meet the stopping test that is the answer (the same
/// test on the undamped step ends Levenberg–Marquardt), otherwise
/// Levenberg–Marquardt from the start. The reported iterations are the
/// linearisations of both.
pub(crate) fn refine(
    problem: &impl Problem<6, Params = Pose>,
    start: Pose,
    stop: Stopping,
) -> Result<lsq::Solution<Pose>> {
    let gn_stop = Stopping {
        max_iterations: GAUSS_NEWTON_ITERATIONS.min(stop.max_iterations),
        ..stop
    };
    let done = match lsq::gauss_newton(problem, start, 1.0, true, gn_stop) {
        Ok(g) if g.converged() && g.cost.is_finite() => return Ok(g),
        Ok(g) if g.reason != lsq::Reason::NonFinite => g.iterations,
        // a run that hit a non-finite cost counts as no run (as an error did)
        _ => 0,
    };
    let mut s = lsq::levenberg_marquardt(problem, start, stop)?;
    s.iterations += done;
    if s.cost.is_finite() {
        Ok(s)
    } else {
        Err(Error::NotConverged {
            iterations: s.iterations,
            residual: s.cost,
            tolerance: stop.tolerance,
        })
    }
}
