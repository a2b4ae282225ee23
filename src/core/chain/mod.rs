//! Serial chains in Denavit–Hartenberg parameters (SPEC §2): forward
//! kinematics `x = k(θ)` (2.25) and the geometric Jacobian (4.2).
//!
//! - standard (Sciavicco–Siciliano / Corke): `A_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`;
//! - modified (Craig): `A_i = Rx(α_{i−1}) Tx(a_{i−1}) Rz(θ_i) Tz(d_i)`, the
//!   `a`, `alpha` of joint i being those of the link before it.
//!
//! Revolute joints: θ = q + offset, `d` fixed. Prismatic joints:
//! d = q + offset, `theta` fixed. The tool pose in the base frame E_b is
//! `base · A_1 ⋯ A_n · tool`. Lengths in mm, angles in rad.

use nalgebra::{Matrix3, Matrix6xX, Vector3};

use super::error::{ensure_finite, ensure_finite_at, Error, Result};
use super::pose::Pose;

/// Most joints a chain may have.
pub const MAX_JOINTS: usize = 32;

/// DH convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Convention {
    /// `A_i = Rz(θ) Tz(d) Tx(a) Rx(α)`.
    Standard,
    /// `A_i = Rx(α) Tx(a) Rz(θ) Tz(d)` (Craig).
    Modified,
}

/// Joint kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// θ = q + offset.
    Revolute,
    /// d = q + offset.
    Prismatic,
}

/// One joint and its link.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub kind: JointKind,
    /// Link length a (mm).
    pub a: f64,
    /// Link twist α (rad).
    pub alpha: f64,
    /// Link offset d (mm); the fixed part for revolute joints.
    pub d: f64,
    /// Joint angle θ (rad); the fixed part for prismatic joints.
    pub theta: f64,
    /// Added to the joint coordinate q (rad or mm).
    pub offset: f64,
    /// Joint limits on q `[lower, upper]` (rad or mm), if any.
    pub limits: Option<[f64; 2]>,
}

impl Joint {
    /// A revolute joint with the given a (mm), α (rad), d (mm).
    pub fn revolute(a: f64, alpha: f64, d: f64) -> Self {
        Self {
            kind: JointKind::Revolute,
            a,
            alpha,
            d,
            theta: 0.0,
            offset: 0.0,
            limits: None,
        }
    }

    /// A prismatic joint with the given a (mm), α (rad), θ (rad).
    pub fn prismatic(a: f64, alpha: f64, theta: f64) -> Self {
        Self {
            kind: JointKind::Prismatic,
            a,
            alpha,
            d: 0.0,
            theta,
            offset: 0.0,
            limits: None,
        }
    }

    /// (θ, d) for joint coordinate q.
    #[inline]
    fn theta_d(&self, q: f64) -> (f64, f64) {
        match self.kind {
            JointKind::Revolute => (q + self.offset, self.d),
            JointKind::Prismatic => (self.theta, q + self.offset),
        }
    }
}

/// A serial chain with base and tool transforms.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    pub convention: Convention,
    pub joints: Vec<Joint>,
    /// Where the chain's frame 0 sits in the robot base frame E_b
    /// (`p_base = base_from_link0 * p_link0`, mm); the model's `base`.
    pub base_from_link0: Pose,
    /// The tool point and orientation in the last link's frame (the flange):
    /// `p_flange = flange_from_tool * p_tool` (mm); the model's `tool`.
    pub flange_from_tool: Pose,
    /// cached (sin α, cos α) per joint
    trig_alpha: Vec<(f64, f64)>,
}

impl Chain {
    /// Builds and validates a chain: 1..=[`MAX_JOINTS`] joints, finite
    /// parameters, limits with lower < upper.
    pub fn new(convention: Convention, joints: Vec<Joint>, base: Pose, tool: Pose) -> Result<Self> {
        if joints.is_empty() {
            return Err(Error::invalid("joints", "a chain needs at least one joint"));
        }
        if joints.len() > MAX_JOINTS {
            return Err(Error::invalid(
                "joints",
                format!("at most {MAX_JOINTS} joints are supported"),
            ));
        }
        for (i, j) in joints.iter().enumerate() {
            ensure_finite_at("joints", i, &[j.a, j.alpha, j.d, j.theta, j.offset])?;
            if let Some([lo, hi]) = j.limits {
                ensure_finite(&format!("joints[{i}].limits"), &[lo, hi])?;
                if lo >= hi {
                    return Err(Error::invalid(
                        format!("joints[{i}].limits"),
                        "lower limit must be below the upper limit",
                    ));
                }
            }
        }
        for (name, p) in [("base", &base), ("tool", &tool)] {
            ensure_finite(name, p.rotation.as_slice())?;
            ensure_finite(name, p.translation.as_slice())?;
        }
        let trig_alpha = joints.iter().map(|j| j.alpha.sin_cos()).collect();
        Ok(Self {
            convention,
            joints,
            base_from_link0: base,
            flange_from_tool: tool,
            trig_alpha,
        })
    }

    /// Number of joints.
    #[inline]
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Checks a joint vector's length and finiteness.
    pub fn check_joints(&self, field: &str, q: &[f64]) -> Result<()> {
        if q.len() != self.dof() {
            return Err(Error::invalid(
                field,
                format!(
                    "has {} values, the robot has {} joints",
                    q.len(),
                    self.dof()
                ),
            ));
        }
        ensure_finite(field, q)
    }

    /// `Some(i)` for the first joint outside its limits (with `slack`).
    pub fn limit_violation(&self, q: &[f64], slack: f64) -> Option<usize> {
        self.joints.iter().zip(q).position(|(j, v)| {
            j.limits
                .is_some_and(|[lo, hi]| *v < lo - slack || *v > hi + slack)
        })
    }

    /// Link transform `A_i(q_i)`.
    #[inline]
    pub fn link(&self, i: usize, q: f64) -> Pose {
        let j = &self.joints[i];
        let (theta, d) = j.theta_d(q);
        let (st, ct) = theta.sin_cos();
        let (sa, ca) = self.trig_alpha[i];
        match self.convention {
            Convention::Standard => Pose::new(
                Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca),
                Vector3::new(j.a * ct, j.a * st, d),
            ),
            Convention::Modified => Pose::new(
                Matrix3::new(ct, -st, 0.0, st * ca, ct * ca, -sa, st * sa, ct * sa, ca),
                Vector3::new(j.a, -sa * d, ca * d),
            ),
        }
    }

    /// `t ← t · A_i(q)`, multiplied out column by column so the zeros and
    /// ones of the elementary rotations cost nothing:
    /// standard: `R' = R Rz(θ) Rx(α)`, `t' = t + R [a cθ, a sθ, d]`;
    /// modified: `R' = R Rx(α) Rz(θ)`, `t' = t + a R e_x + d R Rx(α) e_z`.
    #[inline]
    fn apply_link(&self, t: &mut Pose, i: usize, q: f64) {
        let j = &self.joints[i];
        let (theta, d) = j.theta_d(q);
        let (st, ct) = theta.sin_cos();
        let (sa, ca) = self.trig_alpha[i];
        let c0 = t.rotation.column(0).into_owned();
        let c1 = t.rotation.column(1).into_owned();
        let c2 = t.rotation.column(2).into_owned();
        let (n0, n1, n2, dt) = match self.convention {
            Convention::Standard => {
                let u0 = c0 * ct + c1 * st;
                let u1 = c1 * ct - c0 * st;
                (u0, u1 * ca + c2 * sa, c2 * ca - u1 * sa, u0 * j.a + c2 * d)
            }
            Convention::Modified => {
                let w1 = c1 * ca + c2 * sa;
                let w2 = c2 * ca - c1 * sa;
                (c0 * ct + w1 * st, w1 * ct - c0 * st, w2, c0 * j.a + w2 * d)
            }
        };
        t.rotation = Matrix3::from_columns(&[n0, n1, n2]);
        t.translation += dt;
    }

    /// Forward kinematics: the tool pose in E_b, `base_from_tool`. `q` must
    /// have [`Chain::dof`] values (unchecked here: see [`Chain::forward`]).
    #[inline]
    pub fn forward_unchecked(&self, q: &[f64]) -> Pose {
        let mut t = self.base_from_link0;
        for (i, qi) in q.iter().enumerate() {
            self.apply_link(&mut t, i, *qi);
        }
        t.compose(&self.flange_from_tool)
    }

    /// Forward kinematics with the joint vector checked.
    pub fn forward(&self, q: &[f64]) -> Result<Pose> {
        self.check_joints("joints", q)?;
        Ok(self.forward_unchecked(q))
    }

    /// The tool pose and the geometric Jacobian (6 x n, rows vx vy vz wx wy
    /// wz in E_b, linear velocity of the tool origin), unchecked length.
    pub fn forward_and_jacobian_unchecked(&self, q: &[f64]) -> (Pose, Matrix6xX<f64>) {
        let mut jac = Matrix6xX::zeros(self.dof());
        let end = self.forward_and_jacobian_into(q, &mut jac);
        (end, jac)
    }

    /// [`Chain::forward_and_jacobian_unchecked`] writing the Jacobian into
    /// `jac` (6 x n, every entry overwritten), so iterations need not
    /// allocate; returns the tool pose `base_from_tool`.
    pub fn forward_and_jacobian_into(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Pose {
        // axis z and point o of each joint, in E_b
        let mut axes = [(Vector3::zeros(), Vector3::zeros()); MAX_JOINTS];
        let mut t = self.base_from_link0;
        for (i, qi) in q.iter().enumerate() {
            match self.convention {
                Convention::Standard => {
                    axes[i] = (t.rotation.column(2).into_owned(), t.translation);
                    self.apply_link(&mut t, i, *qi);
                }
                Convention::Modified => {
                    self.apply_link(&mut t, i, *qi);
                    axes[i] = (t.rotation.column(2).into_owned(), t.translation);
                }
            }
        }
        let end = t.compose(&self.flange_from_tool);
        for (i, (&(z, o), joint)) in axes.iter().zip(&self.joints).enumerate() {
            let (v, w) = match joint.kind {
                JointKind::Revolute => (z.cross(&(end.translation - o)), z),
                JointKind::Prismatic => (z, Vector3::zeros()),
            };
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
        }
        end
    }

    /// The tool pose and geometric Jacobian, with the joint vector checked.
    pub fn forward_and_jacobian(&self, q: &[f64]) -> Result<(Pose, Matrix6xX<f64>)> {
        self.check_joints("joints", q)?;
        Ok(self.forward_and_jacobian_unchecked(q))
    }

    /// The geometric Jacobian alone.
    pub fn jacobian(&self, q: &[f64]) -> Result<Matrix6xX<f64>> {
        Ok(self.forward_and_jacobian(q)?.1)
    }
}

/// The Zebra Zero of the thesis (SPEC §2, Table 3.1 with l2 as d4), standard
/// DH, l1 = 279.4 mm, l2 = 228.6 mm, no limits, identity base and tool.
pub fn zebra_zero() -> Chain {
    use std::f64::consts::FRAC_PI_2;
    let joints = vec![
        Joint::revolute(0.0, FRAC_PI_2, 0.0),
        Joint::revolute(279.4, 0.0, 0.0),
        Joint::revolute(0.0, -FRAC_PI_2, 0.0),
        Joint::revolute(0.0, FRAC_PI_2, 228.6),
        Joint::revolute(0.0, -FRAC_PI_2, 0.0),
        Joint::revolute(0.0, 0.0, 0.0),
    ];
    Chain::new(
        Convention::Standard,
        joints,
        Pose::identity(),
        Pose::identity(),
    )
    .expect("the built-in model is valid")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::rotation;
    use proptest::prelude::*;

    #[test]
    fn zebra_zero_home() {
        let p = zebra_zero().forward(&[0.0; 6]).unwrap();
        assert!((p.translation - Vector3::new(279.4, 0.0, 228.6)).norm() < 1e-12);
        assert!((p.rotation - Matrix3::identity()).amax() < 1e-15);
    }

    #[test]
    fn wrong_joint_count_is_an_error() {
        assert!(zebra_zero().forward(&[0.0; 5]).is_err());
        assert!(zebra_zero()
            .forward(&[0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN])
            .is_err());
    }

    fn random_chain(
        conv: Convention,
        kinds: Vec<bool>,
        params: Vec<(f64, f64, f64, f64)>,
    ) -> Chain {
        let joints = kinds
            .iter()
            .zip(params)
            .map(|(pris, (a, al, d, off))| {
                let mut j = if *pris {
                    Joint::prismatic(a, al, d / 100.0)
                } else {
                    Joint::revolute(a, al, d)
                };
                j.offset = off;
                j
            })
            .collect();
        let base = Pose::new(
            rotation::exp_so3(&Vector3::new(0.1, -0.2, 0.3)),
            Vector3::new(10.0, -5.0, 30.0),
        );
        let tool = Pose::new(
            rotation::exp_so3(&Vector3::new(-0.3, 0.1, 0.2)),
            Vector3::new(0.0, 5.0, 80.0),
        );
        Chain::new(conv, joints, base, tool).unwrap()
    }

    /// A random 6-joint chain of either convention and joint kinds, with a
    /// joint vector.
    fn any_chain_and_joints() -> impl Strategy<Value = (Chain, Vec<f64>)> {
        (
            any::<bool>(),
            proptest::collection::vec(any::<bool>(), 6),
            proptest::collection::vec(
                (
                    -300.0..300.0f64,
                    -3.0..3.0f64,
                    -300.0..300.0f64,
                    -1.0..1.0f64,
                ),
                6,
            ),
            proptest::collection::vec(-3.0..3.0f64, 6),
        )
            .prop_map(|(modified, kinds, params, q)| {
                let conv = if modified {
                    Convention::Modified
                } else {
                    Convention::Standard
                };
                (random_chain(conv, kinds, params), q)
            })
    }

    proptest! {
        #[test]
        fn fast_product_equals_link_matrices((chain, q) in any_chain_and_joints()) {
            let mut t = chain.base_from_link0;
            for (i, qi) in q.iter().enumerate() {
                t = t.compose(&chain.link(i, *qi));
            }
            let t = t.compose(&chain.flange_from_tool);
            let f = chain.forward(&q).unwrap();
            prop_assert!((t.rotation - f.rotation).amax() < 1e-13);
            prop_assert!((t.translation - f.translation).amax() < 1e-10);
        }

        #[test]
        fn jacobian_matches_finite_differences((chain, q) in any_chain_and_joints()) {
            let (p0, jac) = chain.forward_and_jacobian(&q).unwrap();
            for i in 0..6 {
                let h = 1e-6;
                let mut qp = q.clone(); qp[i] += h;
                let mut qm = q.clone(); qm[i] -= h;
                let pp = chain.forward(&qp).unwrap();
                let pm = chain.forward(&qm).unwrap();
                let dv = (pp.translation - pm.translation) / (2.0 * h);
                let dr = (pp.rotation - pm.rotation) / (2.0 * h) * p0.rotation.transpose();
                let dw = Vector3::new(dr[(2, 1)], dr[(0, 2)], dr[(1, 0)]);
                for k in 0..3 {
                    prop_assert!((dv[k] - jac[(k, i)]).abs() < 1e-4, "v {} {} {}", i, dv[k], jac[(k, i)]);
                    prop_assert!((dw[k] - jac[(3 + k, i)]).abs() < 1e-6, "w {} {} {}", i, dw[k], jac[(3 + k, i)]);
                }
            }
        }
    }
}
