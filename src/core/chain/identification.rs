//! The identification Jacobian (SPEC §10): how the tool point's position
//! moves with each geometric parameter of the chain, its base and its tool.
//!
//! A sample at joint vector q predicts the tool origin in the base's frame,
//!
//! ```text
//! m̂(q) = B · A_1(q_1; φ_1) ⋯ A_n(q_n; φ_n) · p_t
//! ```
//!
//! with B = `base_from_link0`, φ_i the parameters of joint i and p_t the
//! translation of `flange_from_tool` (the tool point in the flange frame).
//! Every DH factor is a screw about or along a known axis of an
//! intermediate frame, so each derivative is a line's twist applied to m̂
//! (Hollerbach & Wampler 1996, §3; the standard result for DH models):
//! a rotation by dφ about unit axis u through point c moves m̂ by
//! `u × (m̂ − c) dφ`, a translation along u by `u dφ`. In E_b, with frame
//! i−1 = `[x y z | o]` before `A_i` and frame i after it:
//!
//! | parameter | standard `Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β)` | modified `Rx(α) Tx(a) Ry(β) Rz(θ) Tz(d)` |
//! |---|---|---|
//! | θ | rotation about `z_{i−1}` through `o_{i−1}` | rotation about `z_i` through `o_{i−1} + a x_{i−1}` |
//! | d | translation along `z_{i−1}` | translation along `z_i` |
//! | a | translation along `x' = R_{i−1} Rz(θ) e_x` | translation along `x_{i−1}` |
//! | α | rotation about `x'` through `o_i` | rotation about `x_{i−1}` through `o_{i−1}` |
//! | β | rotation about `y_i` through `o_i` | rotation about `R_{i−1} Rx(α) e_y` through `o_{i−1} + a x_{i−1}` |
//!
//! (standard: `x' = cos β x_i + sin β z_i`, `y_i` is unchanged by `Ry`;
//! modified: `Rz(θ) Tz(d)` keep `z_i` and its line.) A revolute joint's
//! `offset` moves like θ, a prismatic joint's like d; a prismatic joint's
//! fixed `theta` is its θ, a revolute joint's fixed `d` its d.
//!
//! The base is perturbed as `B' = (exp([δ]×) R_B, t_B + τ)` (δ a rotation
//! vector in the base's own outer frame, rad; τ mm), so
//! `∂m̂/∂τ = I` and `∂m̂/∂δ = −[m̂ − t_B]×`; the tool point enters as
//! `∂m̂/∂p_t = R_flange` (the flange's rotation in that frame).

use nalgebra::{Matrix3xX, Vector3};

use super::{Chain, Convention, Joint, JointKind, LinkTrig, MAX_JOINTS};

/// One geometric parameter of a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum JointParameter {
    /// Link length a (mm).
    A,
    /// Link twist α (rad).
    Alpha,
    /// Link offset d (mm) of a revolute joint.
    D,
    /// Joint angle θ (rad) of a prismatic joint.
    Theta,
    /// The offset added to q (rad for revolute joints, mm for prismatic).
    Offset,
    /// Hayati's β (rad).
    Beta,
}

impl JointParameter {
    /// The field name in the robot model (API.md).
    pub fn name(self) -> &'static str {
        match self {
            JointParameter::A => "a",
            JointParameter::Alpha => "alpha",
            JointParameter::D => "d",
            JointParameter::Theta => "theta",
            JointParameter::Offset => "offset",
            JointParameter::Beta => "beta",
        }
    }

    /// From the field name.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "a" => JointParameter::A,
            "alpha" => JointParameter::Alpha,
            "d" => JointParameter::D,
            "theta" => JointParameter::Theta,
            "offset" => JointParameter::Offset,
            "beta" => JointParameter::Beta,
            _ => return None,
        })
    }

    /// Whether the parameter is an angle (rad) on a joint of this kind; a
    /// length (mm) otherwise.
    pub fn is_angle(self, kind: JointKind) -> bool {
        match self {
            JointParameter::Alpha | JointParameter::Theta | JointParameter::Beta => true,
            JointParameter::A | JointParameter::D => false,
            JointParameter::Offset => kind == JointKind::Revolute,
        }
    }
}

impl Joint {
    /// The parameters of this joint that identification fits, in this
    /// order: a, alpha, d (revolute) or theta (prismatic), offset, and beta
    /// when the joint has one. (The other of d and θ is replaced by
    /// q + offset.)
    pub fn parameters(&self) -> impl Iterator<Item = JointParameter> {
        let fixed = match self.kind {
            JointKind::Revolute => JointParameter::D,
            JointKind::Prismatic => JointParameter::Theta,
        };
        [
            Some(JointParameter::A),
            Some(JointParameter::Alpha),
            Some(fixed),
            Some(JointParameter::Offset),
            self.beta.map(|_| JointParameter::Beta),
        ]
        .into_iter()
        .flatten()
    }

    /// The value of a parameter (β absent reads 0).
    pub fn parameter(&self, p: JointParameter) -> f64 {
        match p {
            JointParameter::A => self.a,
            JointParameter::Alpha => self.alpha,
            JointParameter::D => self.d,
            JointParameter::Theta => self.theta,
            JointParameter::Offset => self.offset,
            JointParameter::Beta => self.beta.unwrap_or(0.0),
        }
    }

    /// Sets a parameter (setting β gives the joint a β).
    pub fn set_parameter(&mut self, p: JointParameter, v: f64) {
        match p {
            JointParameter::A => self.a = v,
            JointParameter::Alpha => self.alpha = v,
            JointParameter::D => self.d = v,
            JointParameter::Theta => self.theta = v,
            JointParameter::Offset => self.offset = v,
            JointParameter::Beta => self.beta = Some(v),
        }
    }
}

/// A parameter that identification may fit: a joint's, or one component
/// of the base's position or rotation or of the tool point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Parameter {
    /// `joints[joint].<parameter>`.
    Joint {
        joint: usize,
        parameter: JointParameter,
    },
    /// `base.position.{x,y,z}` (mm): the base translation.
    BasePosition(usize),
    /// `base.rotation.{x,y,z}` (rad): rotation vector of a perturbation of
    /// the base rotation on the left, `R' = exp([δ]×) R`.
    BaseRotation(usize),
    /// `tool.position.{x,y,z}` (mm): the tool point in the flange frame.
    ToolPosition(usize),
}

const AXES: [&str; 3] = ["x", "y", "z"];

impl Parameter {
    /// Its name: `joints[1].a`, `base.position.x`, `base.rotation.z`,
    /// `tool.position.y`.
    pub fn name(&self) -> String {
        match *self {
            Parameter::Joint { joint, parameter } => {
                format!("joints[{joint}].{}", parameter.name())
            }
            Parameter::BasePosition(k) => format!("base.position.{}", AXES[k]),
            Parameter::BaseRotation(k) => format!("base.rotation.{}", AXES[k]),
            Parameter::ToolPosition(k) => format!("tool.position.{}", AXES[k]),
        }
    }

    /// The parameter a name denotes, if it is one of `chain`'s
    /// [`Chain::identification_parameters`].
    pub fn parse(name: &str, chain: &Chain) -> Option<Parameter> {
        let axis = |s: &str| AXES.iter().position(|a| *a == s);
        let p = if let Some(rest) = name.strip_prefix("base.position.") {
            Parameter::BasePosition(axis(rest)?)
        } else if let Some(rest) = name.strip_prefix("base.rotation.") {
            Parameter::BaseRotation(axis(rest)?)
        } else if let Some(rest) = name.strip_prefix("tool.position.") {
            Parameter::ToolPosition(axis(rest)?)
        } else {
            let rest = name.strip_prefix("joints[")?;
            let (index, field) = rest.split_once("].")?;
            if index.is_empty() || !index.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            if index.len() > 1 && index.starts_with('0') {
                return None;
            }
            Parameter::Joint {
                joint: index.parse().ok()?,
                parameter: JointParameter::parse(field)?,
            }
        };
        chain.identification_parameters().contains(&p).then_some(p)
    }

    /// Whether it is an angle (rad); a length (mm) otherwise.
    pub fn is_angle(&self, chain: &Chain) -> bool {
        match *self {
            Parameter::Joint { joint, parameter } => parameter.is_angle(chain.joints[joint].kind),
            Parameter::BaseRotation(_) => true,
            Parameter::BasePosition(_) | Parameter::ToolPosition(_) => false,
        }
    }
}

/// The axes of one joint's factors in E_b (see the module table).
#[derive(Debug, Clone, Copy, Default)]
struct LinkAxes {
    theta_axis: Vector3<f64>,
    theta_point: Vector3<f64>,
    d_dir: Vector3<f64>,
    a_dir: Vector3<f64>,
    alpha_axis: Vector3<f64>,
    alpha_point: Vector3<f64>,
    beta_axis: Vector3<f64>,
    beta_point: Vector3<f64>,
}

impl Chain {
    /// Every parameter, in the column order of
    /// [`Chain::tool_position_and_identification_jacobian`]: the joints in
    /// order, each with [`Joint::parameters`]; then `base.position.x..z`,
    /// `base.rotation.x..z`, `tool.position.x..z`.
    pub fn identification_parameters(&self) -> Vec<Parameter> {
        let mut out = Vec::with_capacity(5 * self.dof() + 9);
        for (joint, j) in self.joints.iter().enumerate() {
            out.extend(
                j.parameters()
                    .map(|parameter| Parameter::Joint { joint, parameter }),
            );
        }
        out.extend((0..3).map(Parameter::BasePosition));
        out.extend((0..3).map(Parameter::BaseRotation));
        out.extend((0..3).map(Parameter::ToolPosition));
        out
    }

    /// The tool origin `m̂(q)` in E_b (`base · A_1 ⋯ A_n · tool`'s
    /// translation), and in `jac` (3 x [`Chain::identification_parameters`]
    /// `.len()`, every entry overwritten) its derivative with respect to
    /// each parameter (module doc). `q` must have [`Chain::dof`] values.
    pub fn tool_position_and_identification_jacobian(
        &self,
        q: &[f64],
        jac: &mut Matrix3xX<f64>,
    ) -> Vector3<f64> {
        let n = q.len();
        let mut axes = [LinkAxes::default(); MAX_JOINTS];
        let mut t = self.base_from_link0;
        for i in 0..n {
            let j = &self.joints[i];
            let LinkTrig { sa, ca, beta } = self.trig[i];
            let (c0, c1, c2) = (
                t.rotation.column(0).into_owned(),
                t.rotation.column(1).into_owned(),
                t.rotation.column(2).into_owned(),
            );
            let o = t.translation;
            self.apply_link::<true>(&mut t, i, q[i]);
            let (p0, p1, p2) = (
                t.rotation.column(0).into_owned(),
                t.rotation.column(1).into_owned(),
                t.rotation.column(2).into_owned(),
            );
            let oi = t.translation;
            axes[i] = match self.convention {
                Convention::Standard => {
                    let x = match beta {
                        Some((sb, cb)) => p0 * cb + p2 * sb,
                        None => p0,
                    };
                    LinkAxes {
                        theta_axis: c2,
                        theta_point: o,
                        d_dir: c2,
                        a_dir: x,
                        alpha_axis: x,
                        alpha_point: oi,
                        beta_axis: p1,
                        beta_point: oi,
                    }
                }
                Convention::Modified => {
                    let oa = o + c0 * j.a;
                    LinkAxes {
                        theta_axis: p2,
                        theta_point: oa,
                        d_dir: p2,
                        a_dir: c0,
                        alpha_axis: c0,
                        alpha_point: o,
                        beta_axis: c1 * ca + c2 * sa,
                        beta_point: oa,
                    }
                }
            };
        }
        let m = t.transform_point(&self.flange_from_tool.translation);
        let mut col = 0;
        let mut put = |v: Vector3<f64>| {
            jac.fixed_view_mut::<3, 1>(0, col).copy_from(&v);
            col += 1;
        };
        for (j, ax) in self.joints.iter().zip(&axes).take(n) {
            let turn = |u: &Vector3<f64>, c: &Vector3<f64>| u.cross(&(m - c));
            for p in j.parameters() {
                put(match (p, j.kind) {
                    (JointParameter::A, _) => ax.a_dir,
                    (JointParameter::Alpha, _) => turn(&ax.alpha_axis, &ax.alpha_point),
                    (JointParameter::D, _) | (JointParameter::Offset, JointKind::Prismatic) => {
                        ax.d_dir
                    }
                    (JointParameter::Theta, _) | (JointParameter::Offset, JointKind::Revolute) => {
                        turn(&ax.theta_axis, &ax.theta_point)
                    }
                    (JointParameter::Beta, _) => turn(&ax.beta_axis, &ax.beta_point),
                });
            }
        }
        let tb = self.base_from_link0.translation;
        for k in 0..3 {
            put(Vector3::ith(k, 1.0));
        }
        for k in 0..3 {
            put(Vector3::<f64>::ith(k, 1.0).cross(&(m - tb)));
        }
        for k in 0..3 {
            put(t.rotation.column(k).into_owned());
        }
        m
    }
}
