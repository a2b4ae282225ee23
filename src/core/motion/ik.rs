//! Closed-loop inverse kinematics (SPEC §7, thesis eq. 2.29).
//!
//! The CLIK law `θ̇ = J⁻¹(θ)(ẋ_d + K e)`, `e = x_d − k(θ)`, integrated for a
//! fixed target with `K·Δt = 1`, is Newton's method on `k(θ) = x_d`:
//! `θ ← θ + J⁺ e`. Here:
//!
//! - `e = [e_p; e_o]` is the full pose error of [`Pose::error_to`]:
//!   position difference (mm) and rotation vector of `R_d Rᵀ` (rad), both in
//!   the base frame, matching the geometric Jacobian's rows
//!   `vx vy vz wx wy wz` (its orientation rows are exact to first order in
//!   `e_o`, so convergence stays quadratic);
//! - rows are weighted `[e_p; L e_o]`, `[J_v; L J_ω]` with the chain's
//!   length scale `L` ([`length_scale`], mm/rad) so that mm and rad are
//!   comparable where the problem is not square;
//! - the step is the damped least-squares (Levenberg–Marquardt) one:
//!   `Δθ = Jᵀ(JJᵀ + λ²I)⁻¹ e` for n ≥ 6 (minimum norm when redundant),
//!   `Δθ = (JᵀJ + λ²I)⁻¹Jᵀ e` for n < 6, and for n = 6 undamped the plain
//!   LU solve of `J Δθ = e`. The damping `λ² = μ·tr(A)/dim` starts at zero
//!   (pure Newton); it is switched on only when the undamped step fails
//!   (singular system, or no decrease of `‖e‖`), raised ×10 until a step
//!   decreases the error and lowered ÷10 after each success, back to zero
//!   below 1e-6: away from singularities it vanishes, so the final
//!   convergence is exact Newton, to machine precision;
//! - steps are capped at [`IkOptions::max_step`] rad per joint (mm: times
//!   `L`) and projected into the joint limits: a joint at a limit that the
//!   step pushes outward is frozen and the step recomputed without it, the
//!   rest is clamped. A target reachable only outside the limits is thus
//!   unreachable;
//! - the iteration stops as soon as both tolerances are met, or when the
//!   error stops decreasing (or the iteration cap is hit): then the target
//!   is [`Error::Unreachable`] with the remaining errors.
//!
//! Manipulability ([`manipulability`]): Yoshikawa's `√det(J Jᵀ)` of the
//! unweighted geometric Jacobian (rows mm and rad as they are), the product
//! of its singular values; for n < 6, where `J Jᵀ` is always singular,
//! `√det(JᵀJ)` (the same product over the n singular values). Zero at a
//! singularity.

use nalgebra::{DMatrix, DVector, Matrix6, Matrix6xX, Vector6};

use crate::core::chain::{Chain, JointKind, MAX_JOINTS};
use crate::core::error::{Error, Result};
use crate::core::pose::Pose;

/// Options of [`inverse`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Most Newton / LM iterations (linearisations), ≥ 1.
    pub max_iterations: usize,
    /// Position tolerance (mm), ≥ 0.
    pub position_tolerance: f64,
    /// Orientation tolerance (rad), ≥ 0.
    pub orientation_tolerance: f64,
    /// Largest change of a revolute joint per iteration (rad); prismatic
    /// joints get `max_step · L` mm. > 0.
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            position_tolerance: 1e-9,
            orientation_tolerance: 1e-12,
            max_step: 0.5,
        }
    }
}

impl IkOptions {
    /// Checks the options' domains.
    pub fn validate(&self) -> Result<()> {
        if self.max_iterations == 0 {
            return Err(Error::invalid("max_iterations", "must be at least 1"));
        }
        for (name, v) in [
            ("position_tolerance", self.position_tolerance),
            ("orientation_tolerance", self.orientation_tolerance),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(Error::invalid(name, "must be a finite number ≥ 0"));
            }
        }
        if !self.max_step.is_finite() || self.max_step <= 0.0 {
            return Err(Error::invalid(
                "max_step",
                "must be a finite number > 0 (rad)",
            ));
        }
        Ok(())
    }
}

/// A converged inverse kinematics solution.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// Joint values (rad / mm), within the limits.
    pub joints: Vec<f64>,
    /// Remaining position error (mm).
    pub position_error: f64,
    /// Remaining orientation error (rad).
    pub orientation_error: f64,
    /// Iterations used.
    pub iterations: usize,
    /// Yoshikawa manipulability at the solution (see the module doc).
    pub manipulability: f64,
}

/// The chain's length scale `L` (mm/rad) that weights orientation errors
/// against position errors: the sum of its link lengths and offsets
/// `Σ(|a_i| + |d_i|)` plus the tool offset, at least 1 mm.
pub fn length_scale(chain: &Chain) -> f64 {
    let links: f64 = chain.joints.iter().map(|j| j.a.abs() + j.d.abs()).sum();
    (links + chain.flange_from_tool.translation.norm()).max(1.0)
}

/// Yoshikawa's manipulability `√det(J Jᵀ)` of a 6 x n geometric Jacobian
/// (`√det(JᵀJ)` when n < 6); see the module doc.
pub fn manipulability(jac: &Matrix6xX<f64>) -> f64 {
    let n = jac.ncols();
    let det = if n >= 6 {
        (jac * jac.transpose()).determinant()
    } else {
        (jac.transpose() * jac).determinant()
    };
    det.max(0.0).sqrt()
}

/// The tool pose and Jacobian at some joint values.
#[derive(Debug, Clone)]
pub(crate) struct State {
    pub q: Vec<f64>,
    pub pose: Pose,
    pub jac: Matrix6xX<f64>,
}

/// Outcome of one solve.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Outcome {
    /// Final weighted error `[e_p; L e_o]`.
    pub error: Vector6<f64>,
    pub position_error: f64,
    pub orientation_error: f64,
    pub iterations: usize,
}

const MU_START: f64 = 1e-6;
const MU_MAX: f64 = 1e8;

/// The iteration of the module doc, reusable along a path.
#[derive(Debug, Clone)]
pub(crate) struct Solver<'a> {
    chain: &'a Chain,
    opts: IkOptions,
    scale: f64,
    caps: Vec<f64>,
    free: Vec<bool>,
    dq: Vec<f64>,
    trial: Vec<f64>,
    spare: Option<State>,
}

impl<'a> Solver<'a> {
    pub fn new(chain: &'a Chain, opts: &IkOptions) -> Result<Self> {
        opts.validate()?;
        let scale = length_scale(chain);
        let caps = chain
            .joints
            .iter()
            .map(|j| match j.kind {
                JointKind::Revolute => opts.max_step,
                JointKind::Prismatic => opts.max_step * scale,
            })
            .collect();
        let n = chain.dof();
        Ok(Self {
            chain,
            opts: *opts,
            scale,
            caps,
            free: vec![true; n],
            dq: vec![0.0; n],
            trial: vec![0.0; n],
            spare: None,
        })
    }

    /// Clamps `q` into the joint limits.
    pub fn clamp(&self, q: &mut [f64]) {
        for (v, j) in q.iter_mut().zip(&self.chain.joints) {
            if let Some([lo, hi]) = j.limits {
                *v = v.clamp(lo, hi);
            }
        }
    }

    /// FK and Jacobian at `q` (length already checked).
    pub fn state(&self, q: Vec<f64>) -> State {
        let mut st = State {
            q,
            pose: Pose::identity(),
            jac: Matrix6xX::zeros(self.chain.dof()),
        };
        self.evaluate(&mut st);
        st
    }

    /// Recomputes `st.pose` and `st.jac` at `st.q`, in place.
    #[inline]
    pub fn evaluate(&self, st: &mut State) {
        st.pose = forward_and_jacobian_into(self.chain, &st.q, &mut st.jac);
    }

    /// Weighted error `[e_p; L e_o]` and its parts' norms.
    #[inline]
    pub fn weighted_error(&self, pose: &Pose, target: &Pose) -> (Vector6<f64>, f64, f64) {
        let mut e = pose.error_to(target);
        let ep = e.fixed_rows::<3>(0).norm();
        let eo = e.fixed_rows::<3>(3).norm();
        for k in 3..6 {
            e[k] *= self.scale;
        }
        (e, ep, eo)
    }

    /// Weighted Jacobian column `i`.
    #[inline]
    fn column(&self, jac: &Matrix6xX<f64>, i: usize) -> Vector6<f64> {
        let c = jac.column(i);
        let l = self.scale;
        Vector6::new(c[0], c[1], c[2], l * c[3], l * c[4], l * c[5])
    }

    /// Least-squares step for the free joints, written into `self.dq`;
    /// `false` when the system is singular.
    fn direction(&mut self, jac: &Matrix6xX<f64>, e: &Vector6<f64>, mu: f64) -> bool {
        let n = jac.ncols();
        let mut idx = [0usize; MAX_JOINTS];
        let mut m = 0;
        for i in 0..n {
            if self.free[i] {
                idx[m] = i;
                m += 1;
            }
        }
        let free = &idx[..m];
        self.dq.iter_mut().for_each(|v| *v = 0.0);
        if m == 0 {
            return false;
        }
        if m == 6 && mu == 0.0 {
            let mut a = Matrix6::zeros();
            for (k, i) in free.iter().enumerate() {
                a.set_column(k, &self.column(jac, *i));
            }
            let Some(x) = a.lu().solve(e) else {
                return false;
            };
            if !x.iter().all(|v| v.is_finite()) {
                return false;
            }
            for (k, i) in free.iter().enumerate() {
                self.dq[*i] = x[k];
            }
        } else if m >= 6 {
            let mut a = Matrix6::zeros();
            for i in free {
                let c = self.column(jac, *i);
                a += c * c.transpose();
            }
            let lambda2 = mu * a.trace() / 6.0;
            for k in 0..6 {
                a[(k, k)] += lambda2;
            }
            let Some(ch) = a.cholesky() else {
                return false;
            };
            let y = ch.solve(e);
            for i in free {
                self.dq[*i] = self.column(jac, *i).dot(&y);
            }
        } else {
            let mut a = DMatrix::zeros(m, m);
            let mut g = DVector::zeros(m);
            let cols: Vec<Vector6<f64>> = free.iter().map(|i| self.column(jac, *i)).collect();
            for r in 0..m {
                g[r] = cols[r].dot(e);
                for c in 0..m {
                    a[(r, c)] = cols[r].dot(&cols[c]);
                }
            }
            let lambda2 = mu * a.trace() / m as f64;
            for k in 0..m {
                a[(k, k)] += lambda2;
            }
            let Some(ch) = a.cholesky() else {
                return false;
            };
            let x = ch.solve(&g);
            for (k, i) in free.iter().enumerate() {
                self.dq[*i] = x[k];
            }
        }
        if !self.dq.iter().all(|v| v.is_finite()) {
            return false;
        }
        // cap the step
        let ratio = self
            .dq
            .iter()
            .zip(&self.caps)
            .map(|(d, c)| d.abs() / c)
            .fold(0.0, f64::max);
        if ratio > 1.0 {
            self.dq.iter_mut().for_each(|d| *d /= ratio);
        }
        true
    }

    /// A step from `q` projected into the limits, written into
    /// `self.trial`; `false` when there is none.
    fn projected_step(&mut self, st: &State, e: &Vector6<f64>, mu: f64) -> bool {
        self.free.iter_mut().for_each(|f| *f = true);
        loop {
            if !self.direction(&st.jac, e, mu) {
                return false;
            }
            let mut changed = false;
            for (i, j) in self.chain.joints.iter().enumerate() {
                if let (true, Some([lo, hi])) = (self.free[i], j.limits) {
                    let eps = 1e-12 * (1.0 + lo.abs().max(hi.abs()));
                    let q = st.q[i];
                    if (q <= lo + eps && self.dq[i] < 0.0) || (q >= hi - eps && self.dq[i] > 0.0) {
                        self.free[i] = false;
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
        for i in 0..st.q.len() {
            self.trial[i] = st.q[i] + self.dq[i];
        }
        let mut trial = std::mem::take(&mut self.trial);
        self.clamp(&mut trial);
        self.trial = trial;
        self.trial != st.q
    }

    /// Writes into `out` the joints after one least-squares step `J⁺ rhs`
    /// from `st` (weighted rows, projected into the limits), undamped
    /// unless singular; `st.q` when no step exists.
    pub fn predict_into(&mut self, st: &State, rhs: &Vector6<f64>, out: &mut [f64]) {
        let mut mu = 0.0;
        while mu <= MU_MAX {
            if self.projected_step(st, rhs, mu) {
                out.copy_from_slice(&self.trial);
                return;
            }
            mu = if mu == 0.0 { MU_START } else { mu * 10.0 };
        }
        out.copy_from_slice(&st.q);
    }

    /// Iterates from `st` (FK and Jacobian at a point within the limits)
    /// towards `target`; on return `st` holds the best point reached. Fails
    /// with `Unreachable { sample: None, .. }` when the tolerances are not
    /// met.
    pub fn solve(&mut self, st: &mut State, target: &Pose) -> Result<Outcome> {
        let (mut e, mut ep, mut eo) = self.weighted_error(&st.pose, target);
        let mut cost = e.norm_squared();
        let mut mu = 0.0;
        let mut iterations = 0;
        let mut slow = 0;
        loop {
            if ep <= self.opts.position_tolerance && eo <= self.opts.orientation_tolerance {
                return Ok(Outcome {
                    error: e,
                    position_error: ep,
                    orientation_error: eo,
                    iterations,
                });
            }
            if iterations >= self.opts.max_iterations || slow >= 3 {
                break;
            }
            iterations += 1;
            let mut accepted = false;
            while mu <= MU_MAX {
                if self.projected_step(st, &e, mu) {
                    let mut next = self.spare.take().unwrap_or_else(|| st.clone());
                    next.q.copy_from_slice(&self.trial);
                    self.evaluate(&mut next);
                    let (e2, ep2, eo2) = self.weighted_error(&next.pose, target);
                    let cost2 = e2.norm_squared();
                    if cost2 >= cost {
                        self.spare = Some(next);
                    } else {
                        slow = if cost2 > cost * (1.0 - 1e-10) {
                            slow + 1
                        } else {
                            0
                        };
                        std::mem::swap(st, &mut next);
                        self.spare = Some(next);
                        (e, ep, eo, cost) = (e2, ep2, eo2, cost2);
                        mu = if mu < 10.0 * MU_START { 0.0 } else { mu / 10.0 };
                        accepted = true;
                        break;
                    }
                }
                mu = if mu == 0.0 { MU_START } else { mu * 10.0 };
            }
            if !accepted {
                break; // the error no longer decreases
            }
        }
        Err(Error::Unreachable {
            sample: None,
            position_error: ep,
            orientation_error: eo,
        })
    }
}

/// Inverse kinematics: joints (rad / mm) whose tool pose `base_from_tool`
/// equals `target_base_from_tool` to the tolerances, found by the CLIK /
/// damped Newton iteration of the module doc from `seed` (clamped into the
/// joint limits first). Errors: `InvalidInput` for a seed of the wrong
/// length or with non-finite values, a non-finite target or bad options;
/// `Unreachable { sample: None, .. }` with the remaining errors when the
/// target cannot be reached within the limits.
pub fn inverse(
    chain: &Chain,
    target_base_from_tool: &Pose,
    seed: &[f64],
    opts: &IkOptions,
) -> Result<IkSolution> {
    chain.check_joints("seed", seed)?;
    check_pose("pose", target_base_from_tool)?;
    let mut solver = Solver::new(chain, opts)?;
    let mut q = seed.to_vec();
    solver.clamp(&mut q);
    let mut st = solver.state(q);
    let out = solver.solve(&mut st, target_base_from_tool)?;
    Ok(IkSolution {
        manipulability: manipulability(&st.jac),
        joints: st.q,
        position_error: out.position_error,
        orientation_error: out.orientation_error,
        iterations: out.iterations,
    })
}

/// The tool pose `base_from_tool` at `q`, and the geometric Jacobian
/// written into `jac` ([`Chain::forward_and_jacobian_into`]).
#[inline]
pub(crate) fn forward_and_jacobian_into(
    chain: &Chain,
    q: &[f64],
    jac: &mut Matrix6xX<f64>,
) -> Pose {
    chain.forward_and_jacobian_into(q, jac)
}

pub(crate) use crate::core::pose::check_pose;

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::core::chain::{zebra_zero, Convention, Joint};
    use crate::core::rotation::exp_so3;
    use crate::core::test_support::{floats, reference};
    use nalgebra::Vector3;
    use proptest::prelude::*;
    use std::f64::consts::FRAC_PI_2;

    /// The PUMA 560 of fk_puma560.json, written out by hand.
    pub(crate) fn puma560() -> Chain {
        // (a mm, α rad, d mm, limits in degrees) per joint
        let table = [
            (0.0, FRAC_PI_2, 671.83, (-160.0, 160.0)),
            (431.8, 0.0, 0.0, (-45.0, 225.0)),
            (20.3, -FRAC_PI_2, 150.05, (-225.0, 45.0)),
            (0.0, FRAC_PI_2, 431.8, (-110.0, 170.0)),
            (0.0, -FRAC_PI_2, 0.0, (-100.0, 100.0)),
            (0.0, 0.0, 0.0, (-266.0, 266.0)),
        ];
        let j = table
            .iter()
            .map(
                |&(a, alpha, d, (lo, hi)): &(f64, f64, f64, (f64, f64))| Joint {
                    limits: Some([lo.to_radians(), hi.to_radians()]),
                    ..Joint::revolute(a, alpha, d)
                },
            )
            .collect();
        Chain::new(Convention::Standard, j, Pose::identity(), Pose::identity()).unwrap()
    }

    /// A 6R robot in modified (Craig) DH with base and tool offsets.
    pub(crate) fn modified_robot() -> Chain {
        let j = vec![
            Joint::revolute(0.0, 0.0, 400.0),
            Joint::revolute(25.0, -FRAC_PI_2, 0.0),
            Joint::revolute(455.0, 0.0, 0.0),
            Joint::revolute(35.0, -FRAC_PI_2, 420.0),
            Joint::revolute(0.0, FRAC_PI_2, 0.0),
            Joint::revolute(0.0, -FRAC_PI_2, 80.0),
        ];
        let base = Pose::new(
            exp_so3(&Vector3::new(0.0, 0.0, 0.3)),
            Vector3::new(10.0, 20.0, 0.0),
        );
        let tool = Pose::new(
            exp_so3(&Vector3::new(0.1, 0.0, 0.0)),
            Vector3::new(0.0, 10.0, 120.0),
        );
        Chain::new(Convention::Modified, j, base, tool).unwrap()
    }

    /// The Stanford arm (standard DH, joint 3 prismatic, 0..800 mm).
    pub(crate) fn stanford() -> Chain {
        let mut p = Joint::prismatic(0.0, 0.0, 0.0);
        p.limits = Some([0.0, 800.0]);
        let j = vec![
            Joint::revolute(0.0, -FRAC_PI_2, 412.0),
            Joint::revolute(0.0, FRAC_PI_2, 154.0),
            p,
            Joint::revolute(0.0, -FRAC_PI_2, 0.0),
            Joint::revolute(0.0, FRAC_PI_2, 0.0),
            Joint::revolute(0.0, 0.0, 263.0),
        ];
        Chain::new(Convention::Standard, j, Pose::identity(), Pose::identity()).unwrap()
    }

    /// Whether `q` is away from singularities: the weighted Jacobian's
    /// singular values within a factor 100 of each other.
    fn well_conditioned(chain: &Chain, q: &[f64]) -> bool {
        let (_, mut jac) = chain.forward_and_jacobian(q).unwrap();
        let l = length_scale(chain);
        for r in 3..6 {
            for c in 0..jac.ncols() {
                jac[(r, c)] *= l;
            }
        }
        let sv = jac.svd(false, false).singular_values;
        sv.min() > 1e-2 * sv.max()
    }

    fn check_round_trip(chain: &Chain, q: &[f64], seed: &[f64]) -> IkSolution {
        let target = chain.forward(q).unwrap();
        let sol = inverse(chain, &target, seed, &IkOptions::default())
            .unwrap_or_else(|e| panic!("q {q:?} seed {seed:?}: {e}"));
        let (dp, dr) = chain.forward(&sol.joints).unwrap().distance(&target);
        assert!(dp <= 1e-9, "position error {dp:e}");
        assert!(dr <= 1e-12, "orientation error {dr:e}");
        assert!(sol.position_error <= 1e-9 && sol.orientation_error <= 1e-12);
        assert!(chain.limit_violation(&sol.joints, 0.0).is_none());
        sol
    }

    #[test]
    fn puma_golden_poses() {
        let chain = puma560();
        let data = reference("fk_puma560.json");
        let cases = data["cases"].as_array().unwrap();
        assert!(!cases.is_empty());
        let mut reached = 0;
        for c in cases {
            let q = floats(&c["joints"]);
            let p = floats(&c["pose"]["position"]);
            let w = floats(&c["pose"]["quaternion"]);
            let target =
                Pose::from_quaternion([p[0], p[1], p[2]], [w[0], w[1], w[2], w[3]]).unwrap();
            // the hand-built model agrees with the reference
            let (dp, dr) = chain.forward(&q).unwrap().distance(&target);
            assert!(dp < 1e-6 && dr < 1e-9, "model mismatch {dp} {dr}");
            if chain.limit_violation(&q, 0.0).is_some() {
                continue;
            }
            let seed: Vec<f64> = q
                .iter()
                .enumerate()
                .map(|(i, v)| v + 0.15 * ((i as f64) - 2.5).signum())
                .collect();
            let sol = inverse(&chain, &target, &seed, &IkOptions::default()).unwrap();
            let (dp, dr) = chain.forward(&sol.joints).unwrap().distance(&target);
            // the reference pose has 1e-12 digits: reach it to that
            assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
            assert!(sol.manipulability > 0.0);
            reached += 1;
        }
        assert!(reached > 0);
    }

    #[test]
    fn zebra_golden_poses() {
        let chain = zebra_zero();
        let data = reference("fk_zebra_zero.json");
        for c in data["cases"].as_array().unwrap() {
            let q = floats(&c["joints"]);
            let p = floats(&c["pose"]["position"]);
            let w = floats(&c["pose"]["quaternion"]);
            let target =
                Pose::from_quaternion([p[0], p[1], p[2]], [w[0], w[1], w[2], w[3]]).unwrap();
            let seed: Vec<f64> = q.iter().map(|v| v + 0.1).collect();
            let sol = inverse(&chain, &target, &seed, &IkOptions::default()).unwrap();
            let (dp, dr) = chain.forward(&sol.joints).unwrap().distance(&target);
            assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
        }
    }

    #[test]
    fn in_place_jacobian_matches_the_chain() {
        for chain in [zebra_zero(), puma560(), modified_robot(), stanford()] {
            let q = [0.3, -0.5, 250.0, 0.2, 0.9, -1.1];
            let (p, j) = chain.forward_and_jacobian(&q).unwrap();
            let mut jac = Matrix6xX::from_element(6, f64::NAN);
            let p2 = forward_and_jacobian_into(&chain, &q, &mut jac);
            assert!((p.translation - p2.translation).amax() < 1e-12);
            assert!((p.rotation - p2.rotation).amax() < 1e-15);
            assert!((&j - &jac).amax() < 1e-12, "{}", &j - &jac);
        }
    }

    #[test]
    fn from_a_singular_seed() {
        // the Zebra Zero's home is a wrist singularity (q5 = 0)
        let chain = zebra_zero();
        let (_, jac) = chain.forward_and_jacobian(&[0.0; 6]).unwrap();
        assert!(manipulability(&jac) < 1e-9);
        let q = [0.3, 0.4, -0.6, 0.5, 0.7, -0.2];
        let sol = check_round_trip(&chain, &q, &[0.0; 6]);
        assert!(sol.manipulability > 1.0);
    }

    #[test]
    fn manipulability_is_the_product_of_singular_values() {
        for chain in [zebra_zero(), puma560(), stanford()] {
            let mut q = [0.3, 0.5, 0.4, 0.2, 0.9, 0.1];
            if chain.joints[2].kind == JointKind::Prismatic {
                q[2] = 300.0;
            }
            let (_, jac) = chain.forward_and_jacobian(&q).unwrap();
            let sv = jac.clone().svd(false, false).singular_values;
            let prod: f64 = sv.iter().product();
            let m = manipulability(&jac);
            assert!((m - prod).abs() < 1e-9 * prod, "{m} {prod}");
        }
    }

    #[test]
    fn unreachable_targets() {
        let chain = zebra_zero();
        let far = Pose::from_translation(Vector3::new(1000.0, 0.0, 0.0));
        match inverse(
            &chain,
            &far,
            &[0.1, 0.2, -0.3, 0.1, 0.5, 0.1],
            &IkOptions::default(),
        ) {
            Err(Error::Unreachable {
                sample: None,
                position_error,
                ..
            }) => {
                // the reach is l1 + l2 = 508 mm
                assert!(
                    (position_error - (1000.0 - 508.0)).abs() < 1e-3,
                    "{position_error}"
                );
            }
            other => panic!("{other:?}"),
        }
        // a pose reachable only with joint 1 outside [−0.5, 0.5]
        let mut limited = zebra_zero();
        limited.joints[0].limits = Some([-0.5, 0.5]);
        let limited = Chain::new(
            limited.convention,
            limited.joints,
            limited.base_from_link0,
            limited.flange_from_tool,
        )
        .unwrap();
        let target = chain.forward(&[1.0, 0.3, -0.4, 0.2, 0.8, 0.0]).unwrap();
        match inverse(
            &limited,
            &target,
            &[0.4, 0.3, -0.4, 0.2, 0.8, 0.0],
            &IkOptions::default(),
        ) {
            Err(Error::Unreachable { position_error, .. }) => assert!(position_error > 1.0),
            other => panic!("{other:?}"),
        }
        // with the same limits, a pose with q1 inside them is reached
        let sol = check_round_trip(
            &limited,
            &[0.45, 0.3, -0.4, 0.2, 0.8, 0.0],
            &[0.0, 0.5, -0.2, 0.0, 0.6, 0.3],
        );
        assert!(sol.joints[0] <= 0.5);
    }

    #[test]
    fn bad_input() {
        let chain = zebra_zero();
        let t = chain.forward(&[0.1; 6]).unwrap();
        let field = |r: Result<IkSolution>| match r {
            Err(Error::InvalidInput { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            field(inverse(&chain, &t, &[0.0; 5], &IkOptions::default())),
            "seed"
        );
        assert_eq!(
            field(inverse(
                &chain,
                &t,
                &[0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0],
                &IkOptions::default()
            )),
            "seed[3]"
        );
        let mut bad = t;
        bad.translation.x = f64::NAN;
        assert_eq!(
            field(inverse(&chain, &bad, &[0.0; 6], &IkOptions::default())),
            "pose"
        );
        let opts = IkOptions {
            max_step: 0.0,
            ..Default::default()
        };
        assert_eq!(field(inverse(&chain, &t, &[0.0; 6], &opts)), "max_step");
    }

    #[test]
    fn redundant_and_underactuated() {
        // 7R: the Zebra Zero with an extra roll joint at the flange
        let mut j = zebra_zero().joints;
        j.push(Joint::revolute(0.0, FRAC_PI_2, 50.0));
        let seven =
            Chain::new(Convention::Standard, j, Pose::identity(), Pose::identity()).unwrap();
        let q = [0.2, 0.5, -0.4, 0.3, 0.9, -0.5, 0.4];
        let seed = [0.1, 0.4, -0.3, 0.4, 0.8, -0.4, 0.3];
        let sol = check_round_trip(&seven, &q, &seed);
        // the minimum-norm steps stay near the seed
        let moved: f64 = sol
            .joints
            .iter()
            .zip(&seed)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let direct: f64 = q
            .iter()
            .zip(&seed)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(moved <= direct * 1.01, "{moved} {direct}");

        // 3R planar arm: reachable poses (in the plane, rotation about z) converge
        let planar = Chain::new(
            Convention::Standard,
            vec![
                Joint::revolute(300.0, 0.0, 0.0),
                Joint::revolute(250.0, 0.0, 0.0),
                Joint::revolute(100.0, 0.0, 0.0),
            ],
            Pose::identity(),
            Pose::identity(),
        )
        .unwrap();
        check_round_trip(&planar, &[0.4, -0.8, 1.1], &[0.3, -0.6, 0.9]);
        // a pose out of its plane is not
        let mut target = planar.forward(&[0.4, -0.8, 1.1]).unwrap();
        target.translation.z = 5.0;
        assert!(matches!(
            inverse(&planar, &target, &[0.3, -0.6, 0.9], &IkOptions::default()),
            Err(Error::Unreachable { .. })
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn round_trip_zebra(
            q in proptest::collection::vec(-1.2..1.2f64, 6),
            d in proptest::collection::vec(-0.2..0.2f64, 6),
            wrist in 0.3..2.0f64,
        ) {
            let mut q = q;
            q[4] = wrist; // keep away from the wrist singularity q5 = 0
            q[2] = q[2].abs() * 0.8 + 0.2; // and from the stretched elbow
            prop_assume!(well_conditioned(&zebra_zero(), &q));
            let seed: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + b).collect();
            check_round_trip(&zebra_zero(), &q, &seed);
        }

        /// IK through chains with Hayati's β (tilted parallel axes 2-3
        /// of the PUMA in standard DH, of the modified robot's 2-3, and a
        /// β on the Stanford arm's prismatic joint).
        #[test]
        fn round_trip_with_beta(
            q in proptest::collection::vec(-1.0..1.0f64, 6),
            d in proptest::collection::vec(-0.15..0.15f64, 6),
            beta in -0.01..0.01f64,
        ) {
            let tilt = |c: Chain, i: usize| {
                let mut j = c.joints.clone();
                j[i].beta = Some(beta);
                c.with(j, c.base_from_link0, c.flange_from_tool).unwrap()
            };
            let seed: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + b).collect();
            let mut qm = q.clone();
            qm[4] = 0.4 + qm[4].abs();
            let mut sm = seed.clone();
            sm[4] = qm[4] + d[4];
            let modified = tilt(modified_robot(), 2);
            prop_assume!(well_conditioned(&modified, &qm));
            check_round_trip(&modified, &qm, &sm);
            let puma = tilt(puma560(), 1);
            let mut qp = qm.clone();
            qp[2] = -1.2 + 0.3 * q[2];
            let sp: Vec<f64> = qp.iter().zip(&d).map(|(a, b)| a + b).collect();
            if puma.limit_violation(&qp, 0.0).is_none()
                && puma.limit_violation(&sp, 0.0).is_none()
                && well_conditioned(&puma, &qp)
            {
                check_round_trip(&puma, &qp, &sp);
            }
            let stanford = tilt(stanford(), 2);
            let mut qs = qm.clone();
            qs[2] = 400.0;
            let mut ss = sm.clone();
            ss[2] = 400.0 + 50.0 * d[2];
            if well_conditioned(&stanford, &qs) {
                check_round_trip(&stanford, &qs, &ss);
            }
        }

        #[test]
        fn round_trip_modified_and_prismatic(
            q in proptest::collection::vec(-1.0..1.0f64, 6),
            d in proptest::collection::vec(-0.15..0.15f64, 6),
            ext in 200.0..600.0f64,
        ) {
            let seed: Vec<f64> = q.iter().zip(&d).map(|(a, b)| a + b).collect();
            let mut qm = q.clone();
            qm[4] = 0.4 + qm[4].abs(); // wrist away from singular
            let mut sm = seed.clone();
            sm[4] = qm[4] + d[4];
            prop_assume!(well_conditioned(&modified_robot(), &qm));
            check_round_trip(&modified_robot(), &qm, &sm);
            let mut qs = qm.clone();
            qs[2] = ext;
            let mut ss = sm.clone();
            ss[2] = ext + 50.0 * d[2];
            if well_conditioned(&stanford(), &qs) {
                check_round_trip(&stanford(), &qs, &ss);
            }
            let puma = puma560();
            let mut qp = qm.clone();
            qp[2] = -1.2 + 0.3 * q[2]; // elbow bent, inside the limits
            let sp: Vec<f64> = qp.iter().zip(&d).map(|(a, b)| a + b).collect();
            if puma.limit_violation(&qp, 0.0).is_none()
                && puma.limit_violation(&sp, 0.0).is_none()
                && well_conditioned(&puma, &qp)
            {
                check_round_trip(&puma, &qp, &sp);
            }
        }
    }
}
