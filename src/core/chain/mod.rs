//! Serial chains in Denavit–Hartenberg parameters (SPEC §2): forward
//! kinematics `x = k(θ)` (2.25) and the geometric Jacobian (4.2), with
//! Hayati's β (API v1.2) for near-parallel consecutive axes:
//!
//! - standard (Sciavicco–Siciliano / Corke):
//!   `A_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i) Ry(β_i)`;
//! - modified (Craig): `A_i = Rx(α_{i−1}) Tx(a_{i−1}) Ry(β_i) Rz(θ_i) Tz(d_i)`,
//!   the `a`, `alpha` of joint i being those of the link before it.
//!
//! A joint without β ([`Joint::beta`] `None`) has no `Ry` factor; one with
//! `Some(0.0)` computes the same transforms but counts β as a parameter for
//! identification ([`identification`]). Chains without any β take a code
//! path with no β work at all.
//!
//! Revolute joints: θ = q + offset, `d` fixed. Prismatic joints:
//! d = q + offset, `theta` fixed. The tool pose in the base frame E_b is
//! `base · A_1 ⋯ A_n · tool`. Lengths in mm, angles in rad.
//!
//! Where the axes are (used by the geometric Jacobian and by the
//! identification Jacobian): in the standard convention joint i turns about
//! the z axis of frame i−1 (before `A_i`), and β_i, the last factor of
//! `A_i`, tilts the z axis of frame i, so joint i+1's axis; in the modified
//! convention joint i turns about the z axis of frame i (after `A_i`),
//! which `Ry(β_i)`, standing before `Rz(θ_i)`, has already tilted.

pub mod identification;
#[cfg(test)]
pub(crate) mod tests;

use nalgebra::{Matrix3, Matrix6xX, Vector3};

use super::error::{ensure_finite, ensure_finite_at, Error, Result};
use super::pose::Pose;
use super::rotation;

/// Most joints a chain may have.
pub const MAX_JOINTS: usize = 32;

/// DH convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Convention {
    /// `A_i = Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β)`.
    Standard,
    /// `A_i = Rx(α) Tx(a) Ry(β) Rz(θ) Tz(d)` (Craig).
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
    /// Hayati's β (rad), a rotation about y (see the module doc); `None`
    /// when the model has no β on this joint, which transforms like
    /// `Some(0.0)` but leaves β out of identification.
    pub beta: Option<f64>,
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
            beta: None,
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
            beta: None,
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

/// Cached per-link trigonometry: (sin α, cos α) and, when the joint has a
/// β, (sin β, cos β).
#[derive(Debug, Clone, Copy, PartialEq)]
struct LinkTrig {
    sa: f64,
    ca: f64,
    beta: Option<(f64, f64)>,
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
    /// cached trigonometry per joint
    trig: Vec<LinkTrig>,
    /// whether any joint has a β (selects the loop with the `Ry` factor)
    any_beta: bool,
}

impl Chain {
    /// Builds and validates a chain: 1..=[`MAX_JOINTS`] joints, finite
    /// parameters (β included), limits with lower < upper.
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
            if let Some(b) = j.beta {
                if !b.is_finite() {
                    return Err(Error::invalid(
                        format!("joints[{i}].beta"),
                        "must be a finite number",
                    ));
                }
            }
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
        let trig = joints
            .iter()
            .map(|j| {
                let (sa, ca) = j.alpha.sin_cos();
                LinkTrig {
                    sa,
                    ca,
                    beta: j.beta.map(f64::sin_cos),
                }
            })
            .collect();
        let any_beta = joints.iter().any(|j| j.beta.is_some());
        Ok(Self {
            convention,
            joints,
            base_from_link0: base,
            flange_from_tool: tool,
            trig,
            any_beta,
        })
    }

    /// The same chain with other joints, base and tool (validated as by
    /// [`Chain::new`]).
    pub fn with(&self, joints: Vec<Joint>, base: Pose, tool: Pose) -> Result<Self> {
        Self::new(self.convention, joints, base, tool)
    }

    /// Number of joints.
    #[inline]
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Whether any joint has a β.
    #[inline]
    pub fn has_beta(&self) -> bool {
        self.any_beta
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

    /// Link transform `A_i(q_i)` (`link_{i−1}_from_link_i`).
    #[inline]
    pub fn link(&self, i: usize, q: f64) -> Pose {
        let j = &self.joints[i];
        let (theta, d) = j.theta_d(q);
        let (st, ct) = theta.sin_cos();
        let LinkTrig { sa, ca, beta } = self.trig[i];
        let mut a = match self.convention {
            Convention::Standard => Pose::new(
                Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca),
                Vector3::new(j.a * ct, j.a * st, d),
            ),
            Convention::Modified => Pose::new(
                Matrix3::new(ct, -st, 0.0, st * ca, ct * ca, -sa, st * sa, ct * sa, ca),
                Vector3::new(j.a, -sa * d, ca * d),
            ),
        };
        if let (Some(b), Some(_)) = (j.beta, beta) {
            // with β, from the elementary factors
            let (rx, ry, rz) = (
                rotation::rot_x(j.alpha),
                rotation::rot_y(b),
                rotation::rot_z(theta),
            );
            a = match self.convention {
                Convention::Standard => Pose::new(rz * rx * ry, a.translation),
                Convention::Modified => Pose::new(
                    rx * ry * rz,
                    Vector3::new(j.a, 0.0, 0.0) + rx * ry * Vector3::new(0.0, 0.0, d),
                ),
            };
        }
        a
    }

    /// `t ← t · A_i(q)`, multiplied out column by column so the zeros and
    /// ones of the elementary rotations cost nothing. With `R = [c0 c1 c2]`:
    ///
    /// - standard: `R' = R Rz(θ) Rx(α) Ry(β)`, `t' = t + R [a cθ, a sθ, d]`;
    /// - modified: `R' = R Rx(α) Ry(β) Rz(θ)`,
    ///   `t' = t + a c0 + d R Rx(α) Ry(β) e_z`.
    ///
    /// `BETA` false skips the `Ry(β)` factor (the chain has no β at all).
    #[inline(always)]
    fn apply_link<const BETA: bool>(&self, t: &mut Pose, i: usize, q: f64) {
        let j = &self.joints[i];
        let (theta, d) = j.theta_d(q);
        let (st, ct) = theta.sin_cos();
        let LinkTrig { sa, ca, beta } = self.trig[i];
        let c0 = t.rotation.column(0).into_owned();
        let c1 = t.rotation.column(1).into_owned();
        let c2 = t.rotation.column(2).into_owned();
        let (n0, n1, n2, dt) = match self.convention {
            Convention::Standard => {
                let u0 = c0 * ct + c1 * st;
                let u1 = c1 * ct - c0 * st;
                let v1 = u1 * ca + c2 * sa;
                let v2 = c2 * ca - u1 * sa;
                let dt = u0 * j.a + c2 * d;
                match beta {
                    Some((sb, cb)) if BETA => (u0 * cb - v2 * sb, v1, u0 * sb + v2 * cb, dt),
                    _ => (u0, v1, v2, dt),
                }
            }
            Convention::Modified => {
                let w1 = c1 * ca + c2 * sa;
                let mut w0 = c0;
                let mut w2 = c2 * ca - c1 * sa;
                if BETA {
                    if let Some((sb, cb)) = beta {
                        let v0 = c0 * cb - w2 * sb;
                        w2 = c0 * sb + w2 * cb;
                        w0 = v0;
                    }
                }
                (w0 * ct + w1 * st, w1 * ct - w0 * st, w2, c0 * j.a + w2 * d)
            }
        };
        t.rotation = Matrix3::from_columns(&[n0, n1, n2]);
        t.translation += dt;
    }

    #[inline(always)]
    fn flange_with<const BETA: bool>(&self, q: &[f64]) -> Pose {
        let mut t = self.base_from_link0;
        for (i, qi) in q.iter().enumerate() {
            self.apply_link::<BETA>(&mut t, i, *qi);
        }
        t
    }

    /// The flange pose in E_b (`base · A_1 ⋯ A_n`, the tool not applied);
    /// `q` must have [`Chain::dof`] values (unchecked).
    #[inline]
    pub fn flange_unchecked(&self, q: &[f64]) -> Pose {
        if self.any_beta {
            self.flange_with::<true>(q)
        } else {
            self.flange_with::<false>(q)
        }
    }

    /// Forward kinematics: the tool pose in E_b, `base_from_tool`. `q` must
    /// have [`Chain::dof`] values (unchecked here: see [`Chain::forward`]).
    #[inline]
    pub fn forward_unchecked(&self, q: &[f64]) -> Pose {
        self.flange_unchecked(q).compose(&self.flange_from_tool)
    }

    /// Forward kinematics with the joint vector checked.
    pub fn forward(&self, q: &[f64]) -> Result<Pose> {
        self.check_joints("joints", q)?;
        Ok(self.forward_unchecked(q))
    }

    /// The flange pose (the tool not applied) with the joint vector checked.
    pub fn flange(&self, q: &[f64]) -> Result<Pose> {
        self.check_joints("joints", q)?;
        Ok(self.flange_unchecked(q))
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
    /// allocate; returns the tool pose `base_from_tool`. The one FK loop
    /// shared with [`Chain::forward_unchecked`] ([`Chain::apply_link`]),
    /// recording each joint's axis on the way.
    #[inline]
    pub fn forward_and_jacobian_into(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Pose {
        if self.any_beta {
            self.forward_and_jacobian_with::<true>(q, jac)
        } else {
            self.forward_and_jacobian_with::<false>(q, jac)
        }
    }

    #[inline(always)]
    fn forward_and_jacobian_with<const BETA: bool>(
        &self,
        q: &[f64],
        jac: &mut Matrix6xX<f64>,
    ) -> Pose {
        let n = q.len();
        // axis z and point o of each joint, in E_b
        let mut z = [Vector3::zeros(); MAX_JOINTS];
        let mut o = [Vector3::zeros(); MAX_JOINTS];
        let mut t = self.base_from_link0;
        match self.convention {
            Convention::Standard => {
                for i in 0..n {
                    z[i] = t.rotation.column(2).into_owned();
                    o[i] = t.translation;
                    self.apply_link::<BETA>(&mut t, i, q[i]);
                }
            }
            Convention::Modified => {
                for i in 0..n {
                    self.apply_link::<BETA>(&mut t, i, q[i]);
                    z[i] = t.rotation.column(2).into_owned();
                    o[i] = t.translation;
                }
            }
        }
        let end = t.compose(&self.flange_from_tool);
        for (i, joint) in self.joints.iter().enumerate().take(n) {
            let (v, w) = match joint.kind {
                JointKind::Revolute => (z[i].cross(&(end.translation - o[i])), z[i]),
                JointKind::Prismatic => (z[i], Vector3::zeros()),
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
