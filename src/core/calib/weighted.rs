//! The efficient estimator of T_bb1 = `base_from_current` from point pairs
//! whose noise is known (propagated from the joint encoders), and its
//! Cramér–Rao bound. Lengths in mm, angles in rad.
//!
//! # Noise model
//!
//! A point touched by the arm is measured through forward kinematics
//! `x = k(θ)` (2.25); an encoder error `δθ ~ N(0, Σ_θ)` reaches it as
//! `δx ≈ J_p(θ) δθ`, with `J_p` the position rows of the geometric Jacobian
//! (4.2). Each point therefore has its own covariance
//!
//! ```text
//! Σ_x = J_p Σ_θ J_pᵀ                                    ([`point_covariance`])
//! ```
//!
//! different for every point and direction. The thesis' unweighted least
//! squares (3.8)–(3.12) ignores it and is not efficient.
//!
//! # Maximum likelihood
//!
//! Observations `λ_i = λ̄_i + e_i` (E_b), `c_i = c̄_i + d_i` (E_b1),
//! `e_i ~ N(0, Σ_λi)`, `d_i ~ N(0, Σ_ci)`, with the true points related by
//! `λ̄_i = P + R c̄_i` (3.2). The unknowns are (P, R) and the true points
//! `c̄_i` (nuisance). Because the model is linear in `c̄_i`, minimising the
//! negative log-likelihood over each `c̄_i` in closed form leaves exactly
//!
//! ```text
//! F(P, R) = Σ f_iᵀ W_i(R) f_i,   f_i = λ_i − P − R c_i,
//! W_i(R) = (Σ_λi + R Σ_ci Rᵀ)⁻¹
//! ```
//!
//! (`f_i = e_i − R d_i` is Gaussian with that covariance). We minimise this
//! profile likelihood itself, with the R-dependence of the weights included,
//! not an iteratively re-weighted approximation: with the left perturbation
//! `R ← exp([δ]×) R` and `M_i = R Σ_ci Rᵀ`, `g_i = W_i f_i`,
//!
//! ```text
//! ½ ∂F/∂P = −Σ g_i,
//! ½ ∂F/∂δ = Σ [R c_i]×ᵀ g_i + g_i × (M_i g_i)
//! ```
//!
//! (the last term from `∂W = −W ([δ]× M − M [δ]×) W`). Levenberg–Marquardt
//! ([`crate::core::lsq`]) takes this exact gradient with the Gauss–Newton
//! matrix `H = Σ J_iᵀ W_i J_i`, `J_i = [−I, [R c_i]×]` (as in method 1), and
//! evaluates the exact `F` to accept steps, so it stops only where the exact
//! gradient vanishes: at the ML estimate. (Re-weighting alone, holding `W`
//! fixed within each solve, would stop where `Σ J_iᵀ g_i = 0`, a point that
//! differs from the ML one by the `g × M g` terms, of second order in the
//! noise.) The start is the unweighted closed form ([`points::closed_form`]),
//! so no initial guess is needed.
//!
//! # Cramér–Rao bound
//!
//! The Fisher information of (P, δ) in the full model, with the nuisance
//! points `c̄_i` eliminated by the Schur complement, is by the Woodbury
//! identity `Σ A_iᵀ (Σ_λi + R Σ_ci Rᵀ)⁻¹ A_i`, `A_i = [I, −[R c̄_i]×]`, i.e.
//! the same `H` evaluated at the true values. Its inverse ([`crlb`]) bounds
//! the covariance of any unbiased estimator over [position (mm); rotation
//! vector (rad), left perturbation in E_b]. The ML estimate is efficient to
//! first order: the returned `quality.covariance` is `H⁻¹` at the solution
//! (unit variance, since the residuals are whitened).
//!
//! For the camera (SPEC §5) the bound is the inverse of
//! `Σ G_iᵀ C_i⁻¹ G_i` with `G_i` the 2x6 Jacobian of the image point with
//! respect to (P, δ) and `C_i = σ²_px I + H_i R Σ_ci Rᵀ H_iᵀ` the image
//! covariance (`H_i` the 2x3 Jacobian of the projection with respect to the
//! point in E_b), see [`camera_crlb_from_jacobians`].

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Matrix6, SVector, Vector2, Vector3, Vector6};

use crate::core::calib::camera::{self, Camera, CameraOptions};

use crate::core::calib::points::{self, Estimate};
use crate::core::chain::{Chain, JointKind};
use crate::core::error::{ensure_finite, ensure_finite_at, Error, Result};
use crate::core::lsq::{self, Normal, Problem, Stopping};
use crate::core::pose::Pose;
use crate::core::rotation;

/// Smallest ratio of the smallest to the largest pivot of the Cholesky
/// factor of a pair's total covariance `Σ_λ + R Σ_c Rᵀ` (a condition number
/// of 10¹² for the covariance) below which its weight is taken as singular.
pub const SINGULAR_WEIGHT_RATIO: f64 = 1e-6;

/// Position of the tool point (mm, in E_b of the chain) and its covariance
/// `J_p Σ_θ J_pᵀ` (mm²), `Σ_θ = diag(joint_sigmas²)`, `J_p` the position rows
/// of the geometric Jacobian. `joint_sigmas` holds one standard deviation per
/// joint: rad for revolute joints, mm for prismatic ones.
pub fn point_covariance(
    chain: &Chain,
    joints: &[f64],
    joint_sigmas: &[f64],
) -> Result<(Vector3<f64>, Matrix3<f64>)> {
    if joint_sigmas.len() != chain.dof() {
        return Err(Error::invalid(
            "joint_sigmas",
            format!(
                "has {} values, the robot has {} joints",
                joint_sigmas.len(),
                chain.dof()
            ),
        ));
    }
    ensure_finite("joint_sigmas", joint_sigmas)?;
    if let Some(i) = joint_sigmas.iter().position(|s| *s < 0.0) {
        return Err(Error::invalid(
            format!("joint_sigmas[{i}]"),
            "a standard deviation must not be negative",
        ));
    }
    let (pose, jac) = chain.forward_and_jacobian(joints)?;
    let mut cov = Matrix3::zeros();
    for (k, s) in joint_sigmas.iter().enumerate() {
        let col = jac.fixed_view::<3, 1>(0, k).into_owned();
        cov += col * col.transpose() * (s * s);
    }
    Ok((pose.translation, cov))
}

/// Unit of the joint sigmas of a chain, per joint, for messages.
pub fn joint_sigma_units(chain: &Chain) -> Vec<&'static str> {
    chain
        .joints
        .iter()
        .map(|j| match j.kind {
            JointKind::Revolute => "rad",
            JointKind::Prismatic => "mm",
        })
        .collect()
}

/// One measured point in both frames with its covariances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedPair {
    /// `λ_i`, the point in E_b (mm).
    pub original: Vector3<f64>,
    /// Covariance of `original` (mm²).
    pub original_cov: Matrix3<f64>,
    /// `c_i`, the point in E_b1 (mm).
    pub current: Vector3<f64>,
    /// Covariance of `current` (mm²).
    pub current_cov: Matrix3<f64>,
}

/// Options of [`estimate_weighted`].
#[derive(Debug, Clone, Copy, Default)]
pub struct WeightedOptions {
    /// Iteration cap and relative tolerance of Levenberg–Marquardt.
    pub stopping: Stopping,
    /// Start; the unweighted closed form when `None`.
    pub initial: Option<Pose>,
}

fn check_cov(name: &str, i: usize, c: &Matrix3<f64>) -> Result<Matrix3<f64>> {
    ensure_finite_at(name, i, c.as_slice())?;
    let scale = c.amax().max(f64::MIN_POSITIVE);
    if (c - c.transpose()).amax() > 1e-9 * scale {
        return Err(Error::invalid(
            format!("{name}[{i}]"),
            "a covariance must be symmetric",
        ));
    }
    if (0..3).any(|k| c[(k, k)] < 0.0) {
        return Err(Error::invalid(
            format!("{name}[{i}]"),
            "a covariance must have a non-negative diagonal",
        ));
    }
    Ok((c + c.transpose()) * 0.5)
}

/// Checked copy of the pairs: finite points, symmetric covariances.
fn checked(pairs: &[WeightedPair]) -> Result<Vec<WeightedPair>> {
    pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            Ok(WeightedPair {
                original: p.original,
                current: p.current,
                original_cov: check_cov("original_cov", i, &p.original_cov)?,
                current_cov: check_cov("current_cov", i, &p.current_cov)?,
            })
        })
        .collect()
}

/// The Cholesky factor `L` of a pair's total covariance `S = Σ_λ + R Σ_c
/// Rᵀ = L Lᵀ` (mm²) and `M = R Σ_c Rᵀ`, or `Singular` naming the pair.
fn total_cholesky(
    i: usize,
    pair: &WeightedPair,
    r: &Matrix3<f64>,
) -> Result<(nalgebra::Cholesky<f64, nalgebra::U3>, Matrix3<f64>)> {
    let m = r * pair.current_cov * r.transpose();
    let s = pair.original_cov + m;
    let singular = || {
        Error::singular_at(
            format!(
                "pair {i}: the total covariance Σ_original + R Σ_current Rᵀ is singular (trace {:.3e} mm²), so the pair's weight is not defined",
                s.trace()
            ),
            i,
        )
    };
    let ch = s.cholesky().ok_or_else(singular)?;
    let l = ch.l_dirty();
    let d = [l[(0, 0)], l[(1, 1)], l[(2, 2)]];
    let (lo, hi) = d.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
        (lo.min(*v), hi.max(*v))
    });
    if lo.is_nan() || lo <= SINGULAR_WEIGHT_RATIO * hi {
        return Err(singular());
    }
    Ok((ch, m))
}

/// `W_i = (Σ_λ + R Σ_c Rᵀ)⁻¹` and `M_i = R Σ_c Rᵀ`, or `Singular` naming
/// the pair.
fn weight(i: usize, pair: &WeightedPair, r: &Matrix3<f64>) -> Result<(Matrix3<f64>, Matrix3<f64>)> {
    let (ch, m) = total_cholesky(i, pair, r)?;
    Ok((ch.inverse(), m))
}

/// The whitening of pair `i` at the rotation `r`: `A = L⁻¹` with `L Lᵀ =
/// Σ_λ + R Σ_c Rᵀ`, so `Aᵀ A = W_i` and `A f_i` has unit covariance (per
/// mm); `Singular` as for the weights.
pub fn whitening(i: usize, pair: &WeightedPair, r: &Matrix3<f64>) -> Result<Matrix3<f64>> {
    let (ch, _) = total_cholesky(i, pair, r)?;
    ch.l()
        .solve_lower_triangular(&Matrix3::identity())
        .ok_or_else(|| Error::singular_at(format!("pair {i}: the whitening is not defined"), i))
}

/// A pair's whitening prepared once for every rotation (see
/// [`whitening`]): when one of its two covariances is zero, as when the
/// original is a grid point known exactly, it needs no factorisation per
/// rotation: with `Σ_λ = 0`, `A = L_c⁻¹ Rᵀ` (`L_c L_cᵀ = Σ_c`, so `AᵀA =
/// R Σ_c⁻¹ Rᵀ = W`); with `Σ_c = 0`, `A = L_λ⁻¹` for every rotation.
#[derive(Debug, Clone, Copy)]
pub enum Whitener {
    /// `Σ_c = 0`: the same `A` at every rotation.
    Fixed(Matrix3<f64>),
    /// `Σ_λ = 0`: `L_c⁻¹`, to be multiplied by `Rᵀ`.
    Rotated(Matrix3<f64>),
    /// Both covariances non-zero (or one singular): factorised at each
    /// rotation.
    General,
}

impl Whitener {
    /// The preparation for pair `pair`.
    pub fn new(pair: &WeightedPair) -> Self {
        // with one covariance zero, the whitening at R = I is the other's
        // `L⁻¹`
        let at_identity = || whitening(0, pair, &Matrix3::identity()).ok();
        let zero = |c: &Matrix3<f64>| c.iter().all(|v| *v == 0.0);
        match (zero(&pair.original_cov), zero(&pair.current_cov)) {
            (false, true) => at_identity().map_or(Self::General, Self::Fixed),
            (true, false) => at_identity().map_or(Self::General, Self::Rotated),
            _ => Self::General,
        }
    }

    /// `A` at the rotation `r` (as [`whitening`] gives it, up to an
    /// orthogonal factor on the left, which no norm or leverage sees).
    pub fn at(&self, i: usize, pair: &WeightedPair, r: &Matrix3<f64>) -> Result<Matrix3<f64>> {
        match self {
            Self::Fixed(a) => Ok(*a),
            Self::Rotated(l_inv) => Ok(l_inv * r.transpose()),
            Self::General => whitening(i, pair, r),
        }
    }
}

/// Normal equations of the weighted problem at `pose`: `H = Σ J_iᵀ W_i J_i`,
/// `jtf = ½ ∇F` (with the weight term when `with_weight_gradient`),
/// `cost = F`.
fn weighted_normal(
    pairs: &[WeightedPair],
    pose: &Pose,
    with_weight_gradient: bool,
) -> Result<Normal<6>> {
    let mut ne = Normal {
        jtj: Matrix6::zeros(),
        jtf: Vector6::zeros(),
        cost: 0.0,
    };
    for (i, p) in pairs.iter().enumerate() {
        let (w, m) = weight(i, p, &pose.rotation)?;
        let rc = pose.rotation * p.current;
        let f = p.original - pose.translation - rc;
        let b = rotation::skew(&rc); // ∂f/∂δ
        let g = w * f;
        let wb = w * b;
        let mut h = Matrix6::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&w);
        h.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-wb));
        h.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-wb.transpose()));
        h.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(b.transpose() * wb));
        ne.jtj += h;
        let mut gr = b.transpose() * g;
        if with_weight_gradient {
            gr += g.cross(&(m * g));
        }
        ne.jtf += Vector6::new(-g.x, -g.y, -g.z, gr.x, gr.y, gr.z);
        ne.cost += f.dot(&g);
    }
    Ok(ne)
}

fn weighted_cost(pairs: &[WeightedPair], pose: &Pose) -> Result<f64> {
    let mut cost = 0.0;
    for (i, p) in pairs.iter().enumerate() {
        let (w, _) = weight(i, p, &pose.rotation)?;
        let f = p.original - pose.transform_point(&p.current);
        cost += f.dot(&(w * f));
    }
    Ok(cost)
}

struct WeightedProblem<'a>(&'a [WeightedPair]);

impl Problem<6> for WeightedProblem<'_> {
    type Params = Pose;
    fn cost(&self, x: &Pose) -> Result<f64> {
        weighted_cost(self.0, x)
    }
    fn linearize(&self, x: &Pose) -> Result<Normal<6>> {
        weighted_normal(self.0, x, true)
    }
    fn retract(&self, x: &Pose, d: &SVector<f64, 6>) -> Pose {
        points::retract_left(x, d)
    }
    fn scale(&self, x: &Pose) -> f64 {
        x.translation.amax()
    }
}

/// Maximum-likelihood T_bb1 from pairs with known covariances (see the
/// module docs): the profile likelihood `Σ f_iᵀ (Σ_λi + R Σ_ci Rᵀ)⁻¹ f_i`
/// minimised by Levenberg–Marquardt from the unweighted closed form.
///
/// `quality.covariance` is the Cramér–Rao bound at the solution,
/// `(Σ J_iᵀ W_i J_i)⁻¹`; `quality.residuals` are `|f_i|` in mm (see
/// [`mahalanobis`] for the whitened ones). Degenerate geometry is refused as
/// in method 1; a pair whose total covariance is singular is
/// [`Error::Singular`].
pub fn estimate_weighted(pairs: &[WeightedPair], opts: &WeightedOptions) -> Result<Estimate> {
    let original: Vec<_> = pairs.iter().map(|p| p.original).collect();
    let current: Vec<_> = pairs.iter().map(|p| p.current).collect();
    points::check_pairs(&original, &current)?;
    let pairs = checked(pairs)?;
    let start = match opts.initial {
        Some(p) => p,
        None => points::closed_form(&original, &current)?,
    };
    let problem = WeightedProblem(&pairs);
    let sol = lsq::levenberg_marquardt(&problem, start, opts.stopping)?;
    let pose = sol.x;
    let ne = weighted_normal(&pairs, &pose, false)?;
    let residuals = pairs
        .iter()
        .map(|p| (p.original - pose.transform_point(&p.current)).norm())
        .collect();
    let rms_radius = points::geometry(&current).rms_radius;
    let quality = points::quality_from_normal(&ne, residuals, 3 * pairs.len(), rms_radius, true)?;
    Ok(Estimate {
        base_from_current: pose,
        points_used: pairs.len(),
        iterations: sol.iterations,
        converged: sol.converged(),
        quality,
    })
}

/// Whitened residual norms `sqrt(f_iᵀ W_i f_i)` at `base_from_current`
/// (dimensionless; each is χ² with 3 degrees of freedom, squared, at the
/// truth).
pub fn mahalanobis(pairs: &[WeightedPair], base_from_current: &Pose) -> Result<Vec<f64>> {
    let pairs = checked(pairs)?;
    pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (w, _) = weight(i, p, &base_from_current.rotation)?;
            let f = p.original - base_from_current.transform_point(&p.current);
            Ok(f.dot(&(w * f)).max(0.0).sqrt())
        })
        .collect()
}

/// Cramér–Rao bound over [position (mm); rotation vector (rad), left
/// perturbation in E_b] for pairs whose `current` points are the true ones,
/// at the true `base_from_current`: `(Σ A_iᵀ (Σ_λi + R Σ_ci Rᵀ)⁻¹ A_i)⁻¹`,
/// `A_i = [I, −[R c_i]×]`. The `original` points are not used.
pub fn crlb(pairs: &[WeightedPair], base_from_current: &Pose) -> Result<Matrix6<f64>> {
    let pairs = checked(pairs)?;
    let current: Vec<_> = pairs.iter().map(|p| p.current).collect();
    let original: Vec<_> = current
        .iter()
        .map(|c| base_from_current.transform_point(c))
        .collect();
    points::check_pairs(&original, &current)?;
    let ne = weighted_normal(&pairs, base_from_current, false)?;
    lsq::inverse_spd(&ne.jtj)
}

/// `(sqrt(tr C_pp) [mm], sqrt(tr C_rr) [rad])` of a 6x6 covariance over
/// [position; rotation vector]: the RMS position and rotation-angle errors
/// an estimator with that covariance has.
pub fn bound_norms(cov: &Matrix6<f64>) -> (f64, f64) {
    let p = (cov[(0, 0)] + cov[(1, 1)] + cov[(2, 2)]).max(0.0).sqrt();
    let r = (cov[(3, 3)] + cov[(4, 4)] + cov[(5, 5)]).max(0.0).sqrt();
    (p, r)
}

/// One image observation for the camera bound: the 2x3 Jacobian `H_i` of
/// the projected point (px) with respect to the point in E_b (mm), the
/// point in E_b1 (mm) and its covariance (mm², zero if it is exact).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageObservation {
    /// `∂[u, v]/∂p_b` (px/mm) at the true point.
    pub projection_jacobian: Matrix2x3<f64>,
    /// `c_i` in E_b1 (mm).
    pub current: Vector3<f64>,
    /// Covariance of `c_i` (mm²).
    pub current_cov: Matrix3<f64>,
}

/// Cramér–Rao bound of T_bb1 from image points (SPEC §5, PnP with the
/// camera's pose in E_b known): `(Σ G_iᵀ C_i⁻¹ G_i)⁻¹`, where
/// `G_i = H_i [I, −[R c_i]×]` and `C_i = σ² I + H_i R Σ_ci Rᵀ H_iᵀ`,
/// `image_sigma = σ` in px. Over [position (mm); rotation vector (rad)].
pub fn camera_crlb_from_jacobians(
    observations: &[ImageObservation],
    base_from_current: &Pose,
    image_sigma: f64,
) -> Result<Matrix6<f64>> {
    if !(image_sigma.is_finite() && image_sigma >= 0.0) {
        return Err(Error::invalid(
            "image_sigma",
            "must be a finite number >= 0 (px)",
        ));
    }
    if observations.len() < 3 {
        return Err(Error::too_few(
            format!(
                "{} image points given, at least 3 are needed (4 for a unique pose)",
                observations.len()
            ),
            observations.len(),
            3,
        ));
    }
    let r = base_from_current.rotation;
    let mut info = Matrix6::zeros();
    for (i, o) in observations.iter().enumerate() {
        ensure_finite_at("observations", i, o.projection_jacobian.as_slice())?;
        ensure_finite_at("observations", i, o.current.as_slice())?;
        let cc = check_cov("current_cov", i, &o.current_cov)?;
        let h = o.projection_jacobian;
        let mut a = nalgebra::Matrix3x6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        a.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-rotation::skew(&(r * o.current))));
        let g = h * a;
        let c = Matrix2::identity() * (image_sigma * image_sigma)
            + h * r * cc * r.transpose() * h.transpose();
        let ci = c
            .try_inverse()
            .filter(|m| m.iter().all(|v| v.is_finite()))
            .ok_or_else(|| {
                Error::singular_at(
                    format!("image point {i}: its covariance is singular (give image_sigma > 0)"),
                    i,
                )
            })?;
        info += g.transpose() * ci * g;
    }
    lsq::inverse_spd(&info)
}

/// One image point for [`estimate_pnp_weighted`]: the measured image
/// `[u, v]` (px) of a point known in E_b1 as `current` (mm, forward
/// kinematics of the displaced robot) with covariance `current_cov` (mm²).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImagePoint {
    pub image: Vector2<f64>,
    pub current: Vector3<f64>,
    pub current_cov: Matrix3<f64>,
}

/// Outer re-weighting passes of [`estimate_pnp_weighted`] at most.
pub const MAX_REWEIGHTINGS: usize = 20;

/// An image point's residual `r = project(P + R c) − m` (px) at `pose` and
/// its covariance `C = σ² I + H R Σ_c Rᵀ Hᵀ` (px²): the pixel noise plus the
/// point's own noise carried into the image by the projection Jacobian
/// `H = ∂project/∂p` at the point in E_b. `i` names the point in errors.
pub fn image_residual(
    camera: &Camera,
    p: &ImagePoint,
    pose: &Pose,
    sigma: f64,
) -> Result<(Vector2<f64>, Matrix2<f64>)> {
    let (uv, h) = camera.project_with_jacobian(&pose.transform_point(&p.current))?;
    let c = Matrix2::identity() * (sigma * sigma)
        + h * pose.rotation * p.current_cov * pose.rotation.transpose() * h.transpose();
    Ok((uv - p.image, c))
}

/// `C⁻¹` of an image residual's covariance ([`image_residual`]), or
/// [`Error::Singular`] naming point `i`.
fn image_weight(i: usize, c: &Matrix2<f64>) -> Result<Matrix2<f64>> {
    c.try_inverse()
        .filter(|m| m.iter().all(|v| v.is_finite()))
        .ok_or_else(|| {
            Error::singular_at(format!("image point {i}: its covariance is singular"), i)
        })
}

/// Image covariance weights `C_i⁻¹`, `C_i = σ² I + H_i R Σ_ci Rᵀ H_iᵀ`, at
/// `pose`.
fn image_weights(
    camera: &Camera,
    pts: &[ImagePoint],
    pose: &Pose,
    sigma: f64,
) -> Result<Vec<Matrix2<f64>>> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| image_weight(i, &image_residual(camera, p, pose, sigma)?.1))
        .collect()
}

/// Each image point's reprojection error in units of its own noise at
/// `pose`: `√(rᵀ C⁻¹ r)` ([`image_residual`]).
pub fn image_mahalanobis(
    camera: &Camera,
    pts: &[ImagePoint],
    pose: &Pose,
    sigma: f64,
) -> Result<Vec<f64>> {
    pts.iter()
        .enumerate()
        .map(|(i, p)| image_mahalanobis_at(i, camera, p, pose, sigma))
        .collect()
}

/// [`image_mahalanobis`] of one point, `i` naming it in errors.
pub fn image_mahalanobis_at(
    i: usize,
    camera: &Camera,
    p: &ImagePoint,
    pose: &Pose,
    sigma: f64,
) -> Result<f64> {
    let (r, c) = image_residual(camera, p, pose, sigma)?;
    Ok(r.dot(&(image_weight(i, &c)? * r)).max(0.0).sqrt())
}

/// A whitening `A` of an image residual's covariance, `Aᵀ A = C⁻¹`
/// (`A = L⁻¹`, `C = L Lᵀ`), so that `A r` has unit covariance.
pub fn image_whitening(i: usize, c: &Matrix2<f64>) -> Result<Matrix2<f64>> {
    c.cholesky()
        .and_then(|ch| ch.l().try_inverse())
        .filter(|a| a.iter().all(|v| v.is_finite()))
        .ok_or_else(|| {
            Error::singular_at(format!("image point {i}: its covariance is singular"), i)
        })
}

struct WeightedPnp<'a> {
    camera: &'a Camera,
    pts: &'a [ImagePoint],
    weights: Vec<Matrix2<f64>>,
}

impl WeightedPnp<'_> {
    fn normal(&self, pose: &Pose) -> Result<Normal<6>> {
        let mut ne = Normal {
            jtj: Matrix6::zeros(),
            jtf: Vector6::zeros(),
            cost: 0.0,
        };
        for (p, w) in self.pts.iter().zip(&self.weights) {
            let rc = pose.rotation * p.current;
            let (uv, h) = self
                .camera
                .project_with_jacobian(&(rc + pose.translation))?;
            let r = uv - p.image;
            // ∂(uv)/∂(δp, δ) = H [I, −[R c]×]
            let mut a = nalgebra::Matrix3x6::zeros();
            a.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            a.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&(-rotation::skew(&rc)));
            let g = h * a;
            ne.jtj += g.transpose() * w * g;
            ne.jtf += g.transpose() * (w * r);
            ne.cost += r.dot(&(w * r));
        }
        Ok(ne)
    }
}

impl Problem<6> for WeightedPnp<'_> {
    type Params = Pose;
    fn cost(&self, x: &Pose) -> Result<f64> {
        let mut cost = 0.0;
        for (p, w) in self.pts.iter().zip(&self.weights) {
            // a pose that puts a point behind the camera is not a step to take
            let Ok(uv) = self.camera.project(&x.transform_point(&p.current)) else {
                return Ok(f64::INFINITY);
            };
            let r = uv - p.image;
            cost += r.dot(&(w * r));
        }
        Ok(cost)
    }
    fn linearize(&self, x: &Pose) -> Result<Normal<6>> {
        self.normal(x)
    }
    fn retract(&self, x: &Pose, d: &SVector<f64, 6>) -> Pose {
        WeightedProblem(&[]).retract(x, d)
    }
    fn scale(&self, x: &Pose) -> f64 {
        x.translation.amax()
    }
}

/// T_bb1 from images (px) of points known in E_b1 with known covariances,
/// by a camera known in E_b (SPEC §5): weighted reprojection error
/// `Σ r_iᵀ C_i⁻¹ r_i`, `r_i = project(P + R c_i) − m_i`,
/// `C_i = σ² I + H_i R Σ_ci Rᵀ H_iᵀ` (the pixel noise plus the point's own
/// noise carried into the image through the projection Jacobian `H_i`).
/// Started from [`camera::estimate_pnp`] (global starts), then iteratively
/// re-weighted: `C_i` is evaluated at the current pose and held while
/// Levenberg–Marquardt solves, until the pose moves by less than the
/// tolerance (at most [`MAX_REWEIGHTINGS`] passes). Holding `C_i` drops
/// its derivative from the gradient: a second-order effect in the noise, so
/// the estimate stays efficient to first order (with `Σ_ci = 0` the
/// weights are constant and this is the exact ML estimate).
///
/// `quality.covariance` is the Cramér–Rao bound at the solution,
/// `(Σ G_iᵀ C_i⁻¹ G_i)⁻¹`; `quality.residuals` are reprojection errors (px).
pub fn estimate_pnp_weighted(
    camera: &Camera,
    pts: &[ImagePoint],
    image_sigma: f64,
    opts: &WeightedOptions,
) -> Result<Estimate> {
    if !(image_sigma.is_finite() && image_sigma >= 0.0) {
        return Err(Error::invalid(
            "image_sigma",
            "must be a finite number >= 0 (px)",
        ));
    }
    for (i, p) in pts.iter().enumerate() {
        ensure_finite_at("image", i, p.image.as_slice())?;
        check_cov("current_cov", i, &p.current_cov)?;
    }
    let current: Vec<_> = pts.iter().map(|p| p.current).collect();
    let image: Vec<_> = pts.iter().map(|p| p.image).collect();
    let mut pose = match opts.initial {
        Some(p) => p,
        None => {
            let o = CameraOptions {
                image_sigma: (image_sigma > 0.0).then_some(image_sigma),
                ..CameraOptions::default()
            };
            camera::estimate_pnp(camera, &current, &image, &o)?
                .estimate
                .base_from_current
        }
    };
    let mut iterations = 0;
    let mut converged = false;
    for _ in 0..MAX_REWEIGHTINGS {
        let problem = WeightedPnp {
            camera,
            pts,
            weights: image_weights(camera, pts, &pose, image_sigma)?,
        };
        let sol = lsq::levenberg_marquardt(&problem, pose, opts.stopping)?;
        iterations += sol.iterations;
        let (dp, dr) = sol.x.distance(&pose);
        pose = sol.x;
        let rho = points::geometry(&current).rms_radius.max(1.0);
        if dp + rho * dr <= 1e3 * opts.stopping.tolerance * (1.0 + pose.translation.amax()) {
            converged = sol.converged();
            break;
        }
    }
    let problem = WeightedPnp {
        camera,
        pts,
        weights: image_weights(camera, pts, &pose, image_sigma)?,
    };
    let ne = problem.normal(&pose)?;
    let residuals = pts
        .iter()
        .map(|p| Ok((camera.project(&pose.transform_point(&p.current))? - p.image).norm()))
        .collect::<Result<Vec<_>>>()?;
    let rms_radius = points::geometry(&current).rms_radius;
    let quality = points::quality_from_normal(&ne, residuals, 2 * pts.len(), rms_radius, true)?;
    Ok(Estimate {
        base_from_current: pose,
        points_used: pts.len(),
        iterations,
        converged,
        quality,
    })
}

/// Cramér–Rao bound of the camera method (PnP, camera pose in E_b known)
/// at the true `base_from_current`, for points known in E_b1 with
/// covariances `current_covs` (mm², zeros when exact) and pixel noise
/// `image_sigma` (px): [`camera_crlb_from_jacobians`] with `H_i` from
/// [`Camera::project_with_jacobian`] at the true points in E_b.
pub fn camera_crlb(
    camera: &Camera,
    points_in_current: &[Vector3<f64>],
    current_covs: &[Matrix3<f64>],
    base_from_current: &Pose,
    image_sigma: f64,
) -> Result<Matrix6<f64>> {
    camera.validate()?;
    if current_covs.len() != points_in_current.len() {
        return Err(Error::invalid(
            "current_covs",
            format!(
                "has {} values, points_in_current has {}",
                current_covs.len(),
                points_in_current.len()
            ),
        ));
    }
    let obs = points_in_current
        .iter()
        .zip(current_covs)
        .map(|(c, cov)| {
            let (_, h) = camera.project_with_jacobian(&base_from_current.transform_point(c))?;
            Ok(ImageObservation {
                projection_jacobian: h,
                current: *c,
                current_cov: *cov,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    camera_crlb_from_jacobians(&obs, base_from_current, image_sigma)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::chain::zebra_zero;
    use crate::core::test_support::cube_points;
    use proptest::prelude::*;

    /// A deterministic SPD matrix from a seed (mm²).
    fn spd(seed: usize, scale: f64) -> Matrix3<f64> {
        let s = seed as f64;
        let a = Matrix3::new(
            1.0 + (s * 0.7).sin(),
            (s * 1.3).cos() * 0.6,
            (s * 2.1).sin() * 0.4,
            (s * 0.5).cos() * 0.3,
            1.2 + (s * 0.9).cos() * 0.5,
            (s * 1.7).sin() * 0.5,
            (s * 2.9).sin() * 0.2,
            (s * 0.3).cos() * 0.4,
            0.8 + (s * 1.1).sin() * 0.3,
        );
        a * a.transpose() * scale + Matrix3::identity() * (0.01 * scale)
    }

    fn truth() -> Pose {
        Pose::from_euler_zyz([50.0, 100.0, 150.0], [-0.7835, 0.1233, 0.7873]).unwrap()
    }

    fn pairs_with(
        t: &Pose,
        noise: &[f64],
        covs: impl Fn(usize) -> (Matrix3<f64>, Matrix3<f64>),
    ) -> Vec<WeightedPair> {
        cube_points()
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let (ol, oc) = covs(i);
                WeightedPair {
                    original: t.transform_point(c)
                        + Vector3::new(noise[3 * i], noise[3 * i + 1], noise[3 * i + 2]),
                    original_cov: ol,
                    current: *c,
                    current_cov: oc,
                }
            })
            .collect()
    }

    #[test]
    fn point_covariance_matches_finite_differences() {
        let chain = zebra_zero();
        let q = [0.3, 0.5, -0.4, 0.2, 0.7, -0.1];
        let sig = [0.003, 0.002, 0.004, 0.001, 0.002, 0.003];
        let (p, cov) = point_covariance(&chain, &q, &sig).unwrap();
        let p0 = chain.forward(&q).unwrap().translation;
        assert!((p - p0).norm() < 1e-12);
        let mut expect = Matrix3::zeros();
        for k in 0..6 {
            let h = 1e-6;
            let mut qp = q;
            let mut qm = q;
            qp[k] += h;
            qm[k] -= h;
            let d = (chain.forward(&qp).unwrap().translation
                - chain.forward(&qm).unwrap().translation)
                / (2.0 * h);
            expect += d * d.transpose() * (sig[k] * sig[k]);
        }
        assert!(
            (cov - expect).amax() < 1e-6 * expect.amax(),
            "{cov} vs {expect}"
        );
        assert!(point_covariance(&chain, &q, &sig[..5]).is_err());
        assert!(point_covariance(&chain, &q, &[-1.0; 6]).is_err());
    }

    #[test]
    fn gradient_includes_the_weight_term() {
        // ½∇F from the normal equations vs central differences of F.
        let t = truth();
        let noise: Vec<f64> = (0..24).map(|k| (k as f64 * 1.37).sin() * 0.8).collect();
        let pairs = pairs_with(&t, &noise, |i| (spd(i, 0.5), spd(i + 11, 0.7)));
        let at = Pose::new(
            rotation::exp_so3(&Vector3::new(0.01, -0.02, 0.015)) * t.rotation,
            t.translation,
        );
        let ne = weighted_normal(&pairs, &at, true).unwrap();
        let p = WeightedProblem(&pairs);
        for k in 0..6 {
            let h = 1e-6;
            let mut d = SVector::<f64, 6>::zeros();
            d[k] = h;
            let fp = p.cost(&p.retract(&at, &d)).unwrap();
            let fm = p.cost(&p.retract(&at, &(-d))).unwrap();
            let g = (fp - fm) / (2.0 * h) / 2.0;
            assert!(
                (g - ne.jtf[k]).abs() < 1e-5 * (1.0 + g.abs()),
                "k={k}: {g} vs {}",
                ne.jtf[k]
            );
        }
    }

    #[test]
    fn stationary_point_of_the_exact_likelihood() {
        let t = truth();
        let noise: Vec<f64> = (0..24).map(|k| (k as f64 * 2.11).cos() * 1.5).collect();
        let pairs = pairs_with(&t, &noise, |i| (spd(i, 1.0), spd(i + 5, 2.0)));
        let e = estimate_weighted(&pairs, &WeightedOptions::default()).unwrap();
        assert!(e.converged);
        let ne = weighted_normal(&pairs, &e.base_from_current, true).unwrap();
        assert!(ne.jtf.amax() < 1e-8, "{}", ne.jtf);
        // the covariance returned is the bound at the solution
        let c = crlb(&pairs, &e.base_from_current).unwrap();
        assert!((c - e.quality.covariance).amax() < 1e-12 * c.amax());
    }

    #[test]
    fn crlb_matches_finite_difference_fisher_information() {
        // Full model: parameters (P, δ, c̄_1..c̄_n), observations
        // [λ_i; c_i] ~ N([P + exp([δ]×) R c̄_i; c̄_i], diag(Σ_λi, Σ_ci)).
        // Fisher information Dᵀ Σ⁻¹ D by central differences of the mean;
        // the bound on (P, δ) is the top-left block of its inverse.
        let t = truth();
        let pts: Vec<_> = cube_points().into_iter().take(4).collect();
        let n = pts.len();
        let covs: Vec<_> = (0..n).map(|i| (spd(i, 0.4), spd(i + 3, 0.9))).collect();
        let np = 6 + 3 * n;
        let mean = |x: &nalgebra::DVector<f64>| {
            let r = rotation::exp_so3(&Vector3::new(x[3], x[4], x[5])) * t.rotation;
            let pp = t.translation + Vector3::new(x[0], x[1], x[2]);
            let mut m = nalgebra::DVector::zeros(6 * n);
            for i in 0..n {
                let c = pts[i] + Vector3::new(x[6 + 3 * i], x[7 + 3 * i], x[8 + 3 * i]);
                let l = pp + r * c;
                m.fixed_rows_mut::<3>(6 * i).copy_from(&l);
                m.fixed_rows_mut::<3>(6 * i + 3).copy_from(&c);
            }
            m
        };
        let mut d = nalgebra::DMatrix::zeros(6 * n, np);
        for k in 0..np {
            let h = 1e-5;
            let mut xp = nalgebra::DVector::zeros(np);
            xp[k] = h;
            let col = (mean(&xp) - mean(&(-xp.clone()))) / (2.0 * h);
            d.set_column(k, &col);
        }
        let mut sinv = nalgebra::DMatrix::zeros(6 * n, 6 * n);
        for (i, (ca, cb)) in covs.iter().enumerate().take(n) {
            sinv.view_mut((6 * i, 6 * i), (3, 3))
                .copy_from(&ca.try_inverse().unwrap());
            sinv.view_mut((6 * i + 3, 6 * i + 3), (3, 3))
                .copy_from(&cb.try_inverse().unwrap());
        }
        let fisher = d.transpose() * sinv * d;
        let full = fisher.try_inverse().unwrap();
        let fd_bound = full.view((0, 0), (6, 6)).into_owned();
        let pairs: Vec<_> = (0..n)
            .map(|i| WeightedPair {
                original: t.transform_point(&pts[i]),
                original_cov: covs[i].0,
                current: pts[i],
                current_cov: covs[i].1,
            })
            .collect();
        let c = crlb(&pairs, &t).unwrap();
        let rel = (c - Matrix6::from_column_slice(fd_bound.as_slice())).amax() / c.amax();
        assert!(rel < 1e-6, "relative difference {rel}\n{c}\n{fd_bound}");
    }

    #[test]
    fn singular_weights_are_refused() {
        let t = truth();
        let noise = vec![0.0; 24];
        let pairs = pairs_with(&t, &noise, |i| {
            if i == 2 {
                (Matrix3::zeros(), Matrix3::zeros())
            } else {
                (Matrix3::identity(), Matrix3::identity())
            }
        });
        match estimate_weighted(&pairs, &WeightedOptions::default()) {
            Err(Error::Singular { reason, index, .. }) => {
                assert!(reason.contains("pair 2"), "{reason}");
                assert_eq!(index, Some(2));
            }
            other => panic!("{other:?}"),
        }
        // rank-deficient in both frames along the same world direction
        let pairs = pairs_with(&t, &noise, |_| {
            let e = Vector3::x() * Vector3::x().transpose();
            (e, t.rotation.transpose() * e * t.rotation)
        });
        assert!(matches!(
            estimate_weighted(&pairs, &WeightedOptions::default()),
            Err(Error::Singular { .. })
        ));
        let mut bad = pairs_with(&t, &noise, |_| (Matrix3::identity(), Matrix3::identity()));
        bad[1].original_cov[(0, 1)] = 3.0;
        assert!(matches!(
            estimate_weighted(&bad, &WeightedOptions::default()),
            Err(Error::InvalidInput { .. })
        ));
    }

    #[test]
    fn collinear_points_are_degenerate() {
        let line: Vec<_> = (0..5)
            .map(|i| WeightedPair {
                original: Vector3::new(i as f64 * 10.0, 0.0, 0.0),
                original_cov: Matrix3::identity(),
                current: Vector3::new(i as f64 * 10.0, 1.0, 0.0),
                current_cov: Matrix3::identity(),
            })
            .collect();
        assert!(matches!(
            estimate_weighted(&line, &WeightedOptions::default()),
            Err(Error::Degenerate { .. })
        ));
        assert!(matches!(
            crlb(&line, &Pose::identity()),
            Err(Error::Degenerate { .. })
        ));
    }

    fn thesis_camera() -> Camera {
        Camera::new(
            6.0,
            [100.0, 100.0],
            [0.0, 0.0],
            Pose::from_quaternion([1200.0, 0.0, 280.0], [0.5, -0.5, -0.5, 0.5]).unwrap(),
        )
        .unwrap()
    }

    #[test]
    fn camera_bound_matches_finite_difference_fisher_information() {
        let cam = thesis_camera();
        let t = truth();
        let pts = cube_points();
        let sigma = 0.7;
        let covs: Vec<_> = (0..pts.len()).map(|i| spd(i, 0.3)).collect();
        // image-only noise: I = Dᵀ D / σ², D = ∂image/∂(δp, δ) by central differences
        let mean = |x: &Vector6<f64>| -> Vec<Vector2<f64>> {
            let r = rotation::exp_so3(&Vector3::new(x[3], x[4], x[5])) * t.rotation;
            let tt = t.translation + Vector3::new(x[0], x[1], x[2]);
            pts.iter()
                .map(|c| cam.project(&(r * c + tt)).unwrap())
                .collect()
        };
        let mut info = Matrix6::zeros();
        let mut d = nalgebra::DMatrix::zeros(2 * pts.len(), 6);
        for k in 0..6 {
            let mut e = Vector6::zeros();
            e[k] = 1e-6;
            let (p, m) = (mean(&e), mean(&(-e)));
            for i in 0..pts.len() {
                let col = (p[i] - m[i]) / 2e-6;
                d[(2 * i, k)] = col.x;
                d[(2 * i + 1, k)] = col.y;
            }
        }
        let dtd = d.transpose() * d / (sigma * sigma);
        info.copy_from(&dtd);
        let fd = info.try_inverse().unwrap();
        let zero = vec![Matrix3::zeros(); pts.len()];
        let c = camera_crlb(&cam, &pts, &zero, &t, sigma).unwrap();
        assert!((c - fd).amax() < 1e-5 * c.amax(), "{c}\n{fd}");
        // noisy points can only loosen the bound
        let cn = camera_crlb(&cam, &pts, &covs, &t, sigma).unwrap();
        assert!(bound_norms(&cn).0 > bound_norms(&c).0);
        assert!(camera_crlb(&cam, &pts, &zero, &t, 0.0).is_err());
    }

    #[test]
    fn weighted_pnp_equals_pnp_with_exact_points_and_recovers_noise_free_poses() {
        let cam = thesis_camera();
        let t = truth();
        let pts = cube_points();
        let noise =
            |i: usize| Vector2::new((i as f64 * 1.7).sin() * 0.6, (i as f64 * 0.9).cos() * 0.6);
        let image: Vec<_> = pts
            .iter()
            .enumerate()
            .map(|(i, c)| cam.project(&t.transform_point(c)).unwrap() + noise(i))
            .collect();
        let ip: Vec<_> = pts
            .iter()
            .zip(&image)
            .map(|(c, m)| ImagePoint {
                image: *m,
                current: *c,
                current_cov: Matrix3::zeros(),
            })
            .collect();
        let w = estimate_pnp_weighted(&cam, &ip, 0.5, &WeightedOptions::default()).unwrap();
        let u = camera::estimate_pnp(&cam, &pts, &image, &CameraOptions::default()).unwrap();
        let (dp, dr) = w.base_from_current.distance(&u.estimate.base_from_current);
        assert!(dp < 1e-6 && dr < 1e-9, "{dp} {dr}");
        let c = camera_crlb(
            &cam,
            &pts,
            &vec![Matrix3::zeros(); 8],
            &w.base_from_current,
            0.5,
        )
        .unwrap();
        assert!((c - w.quality.covariance).amax() < 1e-9 * c.amax());
        // noise-free images with noisy-point covariances: still exact
        let exact: Vec<_> = pts
            .iter()
            .enumerate()
            .map(|(i, c)| ImagePoint {
                image: cam.project(&t.transform_point(c)).unwrap(),
                current: *c,
                current_cov: spd(i, 0.5),
            })
            .collect();
        let w = estimate_pnp_weighted(&cam, &exact, 0.5, &WeightedOptions::default()).unwrap();
        let (dp, dr) = w.base_from_current.distance(&t);
        assert!(dp < 1e-7 && dr < 1e-10, "{dp} {dr}");
    }

    fn any_pose() -> impl Strategy<Value = Pose> {
        crate::core::test_support::any_pose(500.0, 3.0)
    }

    proptest! {
        #[test]
        fn equals_unweighted_for_equal_isotropic_covariances(
            t in any_pose(),
            noise in proptest::collection::vec(-2.0..2.0f64, 24),
            s in 0.01..10.0f64,
        ) {
            let pairs = pairs_with(&t, &noise, |_| (Matrix3::identity() * s, Matrix3::identity() * s));
            let w = estimate_weighted(&pairs, &WeightedOptions::default()).unwrap();
            let o: Vec<_> = pairs.iter().map(|p| p.original).collect();
            let c: Vec<_> = pairs.iter().map(|p| p.current).collect();
            let u = points::estimate(&o, &c, &points::Options::default()).unwrap();
            let (dp, dr) = w.base_from_current.distance(&u.base_from_current);
            prop_assert!(dp < 1e-8 && dr < 1e-11, "{} {}", dp, dr);
            // and its information is the unweighted JᵀJ over 2s
            let ne = weighted_normal(&pairs, &w.base_from_current, false).unwrap();
            let mut m = Matrix6::zeros();
            for p in &pairs {
                let b = rotation::skew(&(w.base_from_current.rotation * p.current));
                let mut h = Matrix6::zeros();
                h.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
                h.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-b));
                h.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-b.transpose()));
                h.fixed_view_mut::<3, 3>(3, 3).copy_from(&(b.transpose() * b));
                m += h;
            }
            let diff = (ne.jtj * (2.0 * s) - m).amax();
            prop_assert!(diff < 1e-9 * m.amax(), "{}", diff);
        }

        #[test]
        fn noise_free_pairs_are_recovered_with_any_covariances(t in any_pose(), k in 0..50usize) {
            let noise = vec![0.0; 24];
            let pairs = pairs_with(&t, &noise, |i| (spd(i + k, 0.3), spd(i + 2 * k + 1, 1.5)));
            let w = estimate_weighted(&pairs, &WeightedOptions::default()).unwrap();
            let (dp, dr) = w.base_from_current.distance(&t);
            prop_assert!(dp < 1e-8 && dr < 1e-11, "{} {}", dp, dr);
        }
    }
}
