//! Closed-form starts of [`super::estimate_pnp`], each giving
//! `camera_from_current` from the points (E_b1, mm) and their normalised
//! image points `[x_c/z_c, y_c/z_c]`: EPnP, DLT, P3P, the plane-to-image
//! homography and the mirror of a planar pose. They return `None` where
//! their linear algebra fails; the search then relies on the others.

use nalgebra::{Matrix3, Matrix4, SMatrix, SVector, Vector2, Vector3, Vector4};

use super::lens::MIN_DEPTH_MM;
use crate::core::calib::geometry::centroid;
pub(crate) use crate::core::calib::geometry::PrincipalAxes as Axes;
use crate::core::calib::points;
use crate::core::lsq;
use crate::core::poly;
use crate::core::pose::Pose;
use crate::core::rotation;

/// Sum of squared reprojection errors in normalised image units of
/// `camera_from_current`, +∞ with a point at or behind the camera.
pub(crate) fn normalised_cost(
    x: &Pose,
    current: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> f64 {
    let mut cost = 0.0;
    for (c, m) in current.iter().zip(normalised) {
        let pc = x.transform_point(c);
        if pc.z <= MIN_DEPTH_MM {
            return f64::INFINITY;
        }
        cost += (Vector2::new(pc.x / pc.z, pc.y / pc.z) - m).norm_squared();
    }
    cost
}

/// EPnP start: `camera_from_current` from points with depth (`s₃ > 0`).
/// `None` when the linear algebra fails (the refinement then relies on the
/// other starts).
pub(crate) fn epnp(
    axes: &Axes,
    current: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> Option<Pose> {
    let n = current.len() as f64;
    // Control points: the centroid and one step of the RMS spread along each
    // principal axis.
    let spread = axes.eigenvalues.map(|l| (l / n).sqrt());
    if spread.iter().any(|s| !s.is_finite() || *s <= 0.0) {
        return None;
    }
    let mut control = [axes.centroid; 4];
    for k in 0..3 {
        control[k + 1] += axes.vectors.column(k) * spread[k];
    }
    let alphas = |p: &Vector3<f64>| -> [f64; 4] {
        let d = axes.vectors.transpose() * (p - axes.centroid);
        let a = [d.x / spread[0], d.y / spread[1], d.z / spread[2]];
        [1.0 - a[0] - a[1] - a[2], a[0], a[1], a[2]]
    };
    // MᵀM of the 2n x 12 system M x = 0, x = control points in the camera.
    // Point i contributes the 3x3 block α_j α_k Q_i to block (j, k), with
    // Q_i = [[1, 0, −x], [0, 1, −y], [−x, −y, x² + y²]]: accumulate the four
    // scalar sums of each of the ten blocks j ≤ k.
    let mut sums = [[0.0f64; 4]; 10];
    for (p, m) in current.iter().zip(normalised) {
        let a = alphas(p);
        let r2 = m.x * m.x + m.y * m.y;
        let mut b = 0;
        for j in 0..4 {
            for k in j..4 {
                let w = a[j] * a[k];
                let s = &mut sums[b];
                s[0] += w;
                s[1] += w * m.x;
                s[2] += w * m.y;
                s[3] += w * r2;
                b += 1;
            }
        }
    }
    let mut mtm = SMatrix::<f64, 12, 12>::zeros();
    let mut b = 0;
    for j in 0..4 {
        for k in j..4 {
            let [w, wx, wy, wr] = sums[b];
            let q = Matrix3::new(w, 0.0, -wx, 0.0, w, -wy, -wx, -wy, wr);
            mtm.fixed_view_mut::<3, 3>(3 * j, 3 * k).copy_from(&q);
            mtm.fixed_view_mut::<3, 3>(3 * k, 3 * j).copy_from(&q);
            b += 1;
        }
    }
    let v = smallest_eigenvector(&mtm)?;
    let ctrl = |j: usize| Vector3::new(v[3 * j], v[3 * j + 1], v[3 * j + 2]);

    // The null vector fixes the camera-frame control points up to a scale β:
    // the least-squares fit of their six distances to the known ones
    // (EPnP §3.3, N = 1). The sign puts the points in front of the camera.
    let mut num = 0.0;
    let mut den = 0.0;
    for a in 0..4 {
        for b in a + 1..4 {
            let d = (ctrl(a) - ctrl(b)).norm();
            num += d * (control[a] - control[b]).norm();
            den += d * d;
        }
    }
    let beta = num / den;
    if !(beta.is_finite() && beta > 0.0) {
        return None;
    }
    let cam: [Vector3<f64>; 4] = std::array::from_fn(|j| ctrl(j) * beta);
    let camera_point = |p: &Vector3<f64>| {
        let a = alphas(p);
        cam[0] * a[0] + cam[1] * a[1] + cam[2] * a[2] + cam[3] * a[3]
    };
    let mut in_camera: Vec<Vector3<f64>> = current.iter().map(camera_point).collect();
    let depth: f64 = in_camera.iter().map(|p| p.z).sum();
    if !(depth.is_finite() && depth != 0.0) {
        return None;
    }
    if depth < 0.0 {
        in_camera.iter_mut().for_each(|p| *p = -*p);
    }
    points::closed_form(&in_camera, current).ok()
}

/// Iterations of [`smallest_eigenvector`]'s inverse iteration.
const INVERSE_ITERATIONS: usize = 30;

/// Change of the unit vector (max norm) that ends the inverse iteration:
/// a start needs no more.
const INVERSE_TOLERANCE: f64 = 1e-9;

/// The unit eigenvector of the smallest eigenvalue of a symmetric positive
/// semi-definite 12x12 matrix, by inverse iteration on `A + εI` (one
/// Cholesky factorisation, ε = 10⁻¹⁰·tr A so that an exactly singular `A`,
/// noise-free data, still factors): each step divides the other components
/// by `(λ_k + ε)/(λ₁ + ε)`. `None` when `A` is not finite or the
/// factorisation fails. When the two smallest eigenvalues are close any
/// vector of their span may come out, which is all a start needs.
fn smallest_eigenvector(a: &SMatrix<f64, 12, 12>) -> Option<SVector<f64, 12>> {
    let trace = a.trace();
    if !(trace.is_finite() && trace > 0.0) {
        return None;
    }
    let mut shifted = *a;
    for k in 0..12 {
        shifted[(k, k)] += 1e-10 * trace;
    }
    let ch = shifted.cholesky()?;
    // a fixed start with no special relation to the control points
    let mut x = SVector::<f64, 12>::from_fn(|i, _| 1.0 + 0.1 * i as f64).normalize();
    for _ in 0..INVERSE_ITERATIONS {
        let y = ch.solve(&x);
        let norm = y.norm();
        if !(norm.is_finite() && norm > 0.0) {
            return None;
        }
        let y = y / norm;
        let y = if y.dot(&x) < 0.0 { -y } else { y };
        let change = (y - x).amax();
        x = y;
        if change < INVERSE_TOLERANCE {
            break;
        }
    }
    Some(x)
}

/// Hartley normalisation of image points: their mean and the scale `k`
/// that makes their RMS distance from it √2 (`x' = k (x − mean)`); `None`
/// when the points coincide.
fn hartley(normalised: &[Vector2<f64>]) -> Option<(Vector2<f64>, f64)> {
    let n = normalised.len() as f64;
    let mean = normalised.iter().fold(Vector2::zeros(), |a, m| a + m) / n;
    let rms = (normalised
        .iter()
        .map(|m| (m - mean).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    (rms > 0.0).then(|| (mean, std::f64::consts::SQRT_2 / rms))
}

/// Direct linear transform start for sets with depth and at least six
/// points: `camera_from_current` from the 3x4 projection `P ≈ λ [R | t]`
/// solved linearly from `x_n (p₃·c + p₃₄) = p₁·c + p₁₄` (and likewise for
/// `y_n`) on centred, scaled points and Hartley-normalised images, with
/// `p₃₄ = 1`: valid since it is the depth of the centroid, which is in front
/// of the camera. `None` when the system is singular (planar points).
pub(crate) fn dlt(
    axes: &Axes,
    current: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> Option<Pose> {
    let n = current.len() as f64;
    let scale = (axes.eigenvalues.iter().sum::<f64>() / n).sqrt();
    if scale.is_nan() || scale <= 0.0 {
        return None;
    }
    let (mean, k) = hartley(normalised)?;
    // unknowns [p₁ (3), p₁₄, p₂ (3), p₂₄, p₃ (3)]; with c̃ = [c; 1] the rows
    // are [c̃ᵀ, 0, −x cᵀ] and [0, c̃ᵀ, −y cᵀ], so AᵀA is made of the sums
    // Σ c̃c̃ᵀ (twice), −Σ x c̃cᵀ, −Σ y c̃cᵀ and Σ (x² + y²) ccᵀ.
    let mut s_cc = Matrix4::zeros();
    let mut s_xc = SMatrix::<f64, 4, 3>::zeros();
    let mut s_yc = SMatrix::<f64, 4, 3>::zeros();
    let mut s_rc = Matrix3::zeros();
    let mut b_x = Vector4::zeros();
    let mut b_y = Vector4::zeros();
    let mut b_r = Vector3::zeros();
    for (p, m) in current.iter().zip(normalised) {
        let c = (p - axes.centroid) / scale;
        let (x, y) = ((m.x - mean.x) * k, (m.y - mean.y) * k);
        let ct = Vector4::new(c.x, c.y, c.z, 1.0);
        let r2 = x * x + y * y;
        s_cc += ct * ct.transpose();
        let cct = ct * c.transpose();
        s_xc += cct * x;
        s_yc += cct * y;
        s_rc += c * c.transpose() * r2;
        b_x += ct * x;
        b_y += ct * y;
        b_r += c * r2;
    }
    let mut ata = SMatrix::<f64, 11, 11>::zeros();
    ata.fixed_view_mut::<4, 4>(0, 0).copy_from(&s_cc);
    ata.fixed_view_mut::<4, 4>(4, 4).copy_from(&s_cc);
    ata.fixed_view_mut::<4, 3>(0, 8).copy_from(&(-s_xc));
    ata.fixed_view_mut::<4, 3>(4, 8).copy_from(&(-s_yc));
    ata.fixed_view_mut::<3, 4>(8, 0)
        .copy_from(&(-s_xc.transpose()));
    ata.fixed_view_mut::<3, 4>(8, 4)
        .copy_from(&(-s_yc.transpose()));
    ata.fixed_view_mut::<3, 3>(8, 8).copy_from(&s_rc);
    let mut atb = SVector::<f64, 11>::zeros();
    atb.fixed_rows_mut::<4>(0).copy_from(&b_x);
    atb.fixed_rows_mut::<4>(4).copy_from(&b_y);
    atb.fixed_rows_mut::<3>(8).copy_from(&(-b_r));
    let h = ata.cholesky()?.solve(&atb);
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    // Undo the normalisations: P = T_img⁻¹ Pn [I/s, −c̄/s; 0, 1].
    let pn = SMatrix::<f64, 3, 4>::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8], h[9], h[10], 1.0,
    );
    let t_inv = Matrix3::new(1.0 / k, 0.0, mean.x, 0.0, 1.0 / k, mean.y, 0.0, 0.0, 1.0);
    let pm = t_inv * pn;
    let a: Matrix3<f64> = pm.fixed_view::<3, 3>(0, 0).into_owned() / scale;
    let b: Vector3<f64> = pm.column(3).into_owned() - a * axes.centroid;
    let det = a.determinant();
    if !(det.is_finite() && det != 0.0) {
        return None;
    }
    // λ: the (signed) geometric mean of the singular values of A
    let lambda = det.signum() * det.abs().cbrt();
    let r = rotation::project_to_so3(&(a / lambda)).ok()?;
    Some(Pose::new(r, b / lambda))
}

/// Points among which [`p3p`] chooses its triples.
const P3P_CANDIDATES: usize = 8;

/// Triples [`p3p`] tries, by decreasing area, until one of them has a
/// solution with every point in front of the camera (with noise and points
/// near the camera plane the largest one may have none).
const P3P_TRIPLES: usize = 20;

/// P3P start for small sets with depth (where EPnP's null space is too
/// large): the triple spanning the largest triangle among spread-out
/// candidates (or the next largest, see [`P3P_TRIPLES`]) is solved
/// exactly from the law of cosines on its three rays, and the solution that
/// best reprojects all the points is kept (`camera_from_current`).
///
/// The triple's depths are [`p3p_depths`] (a quartic in closed form).
pub(crate) fn p3p(current: &[Vector3<f64>], normalised: &[Vector2<f64>]) -> Option<Pose> {
    // Candidates: up to P3P_CANDIDATES points spread over the set by
    // farthest-point sampling from the point farthest from the centroid, so
    // the triples are few however many points there are.
    let n = current.len();
    let centroid = centroid(current);
    let farthest = |d: &[f64]| (0..n).max_by(|&a, &b| d[a].total_cmp(&d[b]));
    let mut dist: Vec<f64> = current
        .iter()
        .map(|p| (p - centroid).norm_squared())
        .collect();
    let mut picked = Vec::with_capacity(P3P_CANDIDATES);
    while picked.len() < P3P_CANDIDATES.min(n) {
        let Some(i) = farthest(&dist) else { break };
        if picked.contains(&i) {
            break;
        }
        picked.push(i);
        for (d, p) in dist.iter_mut().zip(current) {
            *d = d.min((p - current[i]).norm_squared());
        }
    }
    let mut triples = Vec::new();
    for (x, &a) in picked.iter().enumerate() {
        for (y, &b) in picked.iter().enumerate().skip(x + 1) {
            for &c in picked.iter().skip(y + 1) {
                let area = (current[b] - current[a])
                    .cross(&(current[c] - current[a]))
                    .norm();
                if area > 0.0 {
                    triples.push((area, [a, b, c]));
                }
            }
        }
    }
    triples.sort_by(|x, y| y.0.total_cmp(&x.0));
    triples
        .iter()
        .take(P3P_TRIPLES)
        .find_map(|&(_, t)| p3p_triple(current, normalised, t))
}

/// [`p3p`] on one triple: of the solutions with every point in front of
/// the camera, the one that best reprojects all of `current`; `None` when
/// there is none. The depths are [`p3p_depths`]; only when it gives no
/// pose (a triple next to one of its degenerate configurations) is the
/// search of [`p3p_depths_bracketed`] tried.
pub(crate) fn p3p_triple(
    current: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
    [i1, i2, i3]: [usize; 3],
) -> Option<Pose> {
    let ray = |i: usize| Vector3::new(normalised[i].x, normalised[i].y, 1.0).normalize();
    let rays = [ray(i1), ray(i2), ray(i3)];
    let world = [current[i1], current[i2], current[i3]];
    let triple = P3pTriple::new(&rays, &world);
    let best_of = |depths: &[[f64; 3]]| {
        let mut best: Option<(f64, Pose)> = None;
        for s in depths {
            let in_camera = [rays[0] * s[0], rays[1] * s[1], rays[2] * s[2]];
            if let Ok(x) = points::closed_form(&in_camera, &world) {
                let cost = normalised_cost(&x, current, normalised);
                if cost.is_finite() && !matches!(best, Some((c, _)) if c <= cost) {
                    best = Some((cost, x));
                }
            }
        }
        best.map(|(_, x)| x)
    };
    let (depths, n) = p3p_depths(&triple);
    best_of(&depths[..n]).or_else(|| best_of(&p3p_depths_bracketed(&triple)))
}

/// The rays (and points) of the equations 12, 13, 23 of a [`P3pTriple`].
const PAIRS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

/// A P3P problem: the cosines `c_kl = j_k·j_l` of the angles between the
/// unit rays and the squared side lengths `d_kl` (mm²) of the triangle,
/// in the order 12, 13, 23. A solution is the depths `s_k > 0` (mm) along
/// the rays with `f_kl(s) = s_k² + s_l² − 2 c_kl s_k s_l − d_kl = 0`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct P3pTriple {
    pub c: [f64; 3],
    pub d: [f64; 3],
}

impl P3pTriple {
    /// The problem of three unit rays and the points they see.
    pub fn new(rays: &[Vector3<f64>; 3], world: &[Vector3<f64>; 3]) -> Self {
        Self {
            c: [
                rays[0].dot(&rays[1]),
                rays[0].dot(&rays[2]),
                rays[1].dot(&rays[2]),
            ],
            d: [
                (world[0] - world[1]).norm_squared(),
                (world[0] - world[2]).norm_squared(),
                (world[1] - world[2]).norm_squared(),
            ],
        }
    }

    /// `[f_12, f_13, f_23]` at the depths `s` (mm²).
    pub fn equations(&self, s: &[f64; 3]) -> Vector3<f64> {
        Vector3::from_fn(|k, _| {
            let (a, b) = (s[PAIRS[k].0], s[PAIRS[k].1]);
            a * a + b * b - 2.0 * self.c[k] * a * b - self.d[k]
        })
    }

    /// The largest `|f_kl|` at `s` relative to the size of its terms,
    /// `s_k² + s_l² + 2 |c_kl| s_k s_l + d_kl`: 0 at a solution, a few
    /// ulps at a rounded one. (Relative to `d_kl` alone, two points
    /// 0.5 mm apart seen from 900 mm could not meet any tolerance: their
    /// equation is a difference of terms 10⁶ times larger.)
    pub fn relative_error(&self, s: &[f64; 3]) -> f64 {
        let f = self.equations(s);
        (0..3)
            .map(|k| {
                let (a, b) = (s[PAIRS[k].0], s[PAIRS[k].1]);
                let size = a * a + b * b + 2.0 * self.c[k].abs() * (a * b).abs() + self.d[k];
                f[k].abs() / size
            })
            .fold(0.0, f64::max)
    }

    /// Gauss–Newton on the three equations from `s`, whose
    /// [`relative_error`](Self::relative_error) is `err`, while the error
    /// falls: the depths reached and their error.
    fn polish(&self, mut s: [f64; 3], mut err: f64) -> ([f64; 3], f64) {
        for _ in 0..6 {
            let f = self.equations(&s);
            let mut j = Matrix3::zeros();
            for (k, &(a, b)) in PAIRS.iter().enumerate() {
                j[(k, a)] = 2.0 * (s[a] - self.c[k] * s[b]);
                j[(k, b)] = 2.0 * (s[b] - self.c[k] * s[a]);
            }
            let Some(step) = j.lu().solve(&f) else { break };
            let next = [s[0] - step[0], s[1] - step[1], s[2] - step[2]];
            let e = self.relative_error(&next);
            if e < err {
                (s, err) = (next, e);
            } else {
                break;
            }
        }
        (s, err)
    }
}

/// Solutions a P3P triple can have (4), with room for the candidates of
/// near-double roots (see [`p3p_depths`]).
const P3P_MAX_SOLUTIONS: usize = 8;

/// A candidate is polished when every equation holds to this fraction of
/// the size of its terms ([`P3pTriple::relative_error`]); the other root
/// `u` of the first relation does not, except near the double root (see
/// [`p3p_depths`]).
const P3P_START_TOLERANCE: f64 = 1e-4;

/// A solution is kept when every equation holds to this fraction of the
/// size of its terms after the polish (a few ulps at a solution; the
/// critical point between two roots of the system that nearly coincide,
/// a candidate of [`poly::real_roots_in`], stays above it unless the two
/// are closer than rounding can separate).
const P3P_TOLERANCE: f64 = 1e-10;

/// Every solution of a P3P triple with positive depths, in closed form
/// (Grunert's elimination): with the ratios `u = s_2 / s_1`,
/// `v = s_3 / s_1` and the sides relative to `d_12` (`ρ_13 = d_13 / d_12`,
/// `ρ_23 = d_23 / d_12`), the equations over `f_12` give
///
/// - `1 + u² − 2 c_12 u = K(v)`, `K(v) = (1 + v² − 2 c_13 v) / ρ_13`
///   (from 12 and 13), and
/// - `u · D(v) = N(v)` with `D(v) = 2 (c_12 − c_23 v)` and
///   `N(v) = (ρ_23 − 1) K(v) + 1 − v²` (from 12 and 23, `u²` replaced by
///   the first),
///
/// so `v` is a root of the quartic `N² − 2 c_12 N D + (1 − K) D² = 0`
/// (the first with `u = N / D`, times `D²`). Where `N` and `D` vanish
/// together (an isosceles triangle seen along its axis, as a regular
/// grid often is) that root is double and `N / D` is 0 / 0; so for each
/// positive root both `u = c_12 ± √(c_12² − 1 + K(v))` of the first
/// relation are tried, `s_1 = √(d_12 / (1 + u² − 2 c_12 u))`; a candidate
/// whose equations hold to [`P3P_START_TOLERANCE`] is polished by
/// Gauss–Newton on the three, and kept when every depth is positive, the
/// equations hold to [`P3P_TOLERANCE`] and it is not one already kept.
/// The quartic's roots are [`poly::real_roots_in`] on `[0, B]`, `B` its
/// [`poly::cauchy_bound`], with its near-double roots.
pub(crate) fn p3p_depths(t: &P3pTriple) -> ([[f64; 3]; P3P_MAX_SOLUTIONS], usize) {
    let mut out = ([[0.0; 3]; P3P_MAX_SOLUTIONS], 0);
    let [c12, c13, c23] = t.c;
    let [d12, d13, d23] = t.d;
    if !(d12 > 0.0 && d13 > 0.0 && d23 > 0.0) {
        return out;
    }
    let (r13, r23) = (d13 / d12, d23 / d12);
    let k = [1.0 / r13, -2.0 * c13 / r13, 1.0 / r13];
    let n = [
        (r23 - 1.0) * k[0] + 1.0,
        (r23 - 1.0) * k[1],
        (r23 - 1.0) * k[2] - 1.0,
    ];
    let dd = [2.0 * c12, -2.0 * c23];
    let one_minus_k = [1.0 - k[0], -k[1], -k[2]];
    let (nn, nd) = (poly::product(&n, &n), poly::product(&n, &dd));
    let kdd = poly::product(&one_minus_k, &poly::product(&dd, &dd)[..3]);
    let q: [f64; 5] = std::array::from_fn(|i| nn[i] - 2.0 * c12 * nd[i] + kdd[i]);
    let Some(bound) = poly::cauchy_bound(&q) else {
        return out;
    };
    let (roots, count) = poly::real_roots_in(&q, 0.0, bound);
    for &v in &roots[..count] {
        // u from the first relation, both roots; the tolerances keep the
        // one (or, where N and D vanish together, both) that solves the
        // third
        let disc = c12 * c12 - 1.0 + poly::eval(&k, v);
        if !(v > 0.0 && disc >= -1e-12) {
            continue;
        }
        let root = disc.max(0.0).sqrt();
        for u in [c12 - root, c12 + root] {
            let den = 1.0 + u * u - 2.0 * c12 * u;
            if !(u > 0.0 && den > 0.0) {
                continue;
            }
            let s1 = (d12 / den).sqrt();
            let start = [s1, u * s1, v * s1];
            let start_error = t.relative_error(&start);
            if start_error.is_nan() || start_error > P3P_START_TOLERANCE {
                continue;
            }
            let (s, error) = t.polish(start, start_error);
            let new = !out.0[..out.1].iter().any(|f| same_depths(f, &s, 1e-9));
            if new
                && s.iter().all(|x| *x > 0.0)
                && error <= P3P_TOLERANCE
                && out.1 < P3P_MAX_SOLUTIONS
            {
                out.0[out.1] = s;
                out.1 += 1;
            }
        }
    }
    out
}

/// The depth triples `a` and `b` agree to `tol` relative to their size.
pub(crate) fn same_depths(a: &[f64; 3], b: &[f64; 3], tol: f64) -> bool {
    (0..3).all(|k| (a[k] - b[k]).abs() <= tol * a[k].abs().max(b[k].abs()))
}

/// Samples per branch of [`p3p_depths_bracketed`].
const P3P_SAMPLES: usize = 96;

/// The positive solutions of a P3P triple by search: for a trial `s_1` the
/// equations 12 and 13 give `s_2`, `s_3` (two branches each), and the roots
/// of `f_23` over `s_1 ∈ [0, min(√(d_12 / sin²), √(d_13 / sin²))]` are
/// bracketed by [`P3P_SAMPLES`] samples per branch and bisected. Slower
/// than [`p3p_depths`] (about 700 evaluations) and blind to two roots
/// within one sample step; the fallback where the closed form's ratios
/// degenerate.
pub(crate) fn p3p_depths_bracketed(t: &P3pTriple) -> Vec<[f64; 3]> {
    let [c12, c13, c23] = t.c;
    let [d12, d13, d23] = t.d;
    let mut out = Vec::new();
    let (sin12, sin13) = ((1.0 - c12 * c12).max(0.0), (1.0 - c13 * c13).max(0.0));
    if !(sin12 > 0.0 && sin13 > 0.0) {
        return out;
    }
    // s_1 ≤ d / sin for both of the first two equations to have real roots
    let s_max = (d12 / sin12).min(d13 / sin13).sqrt();
    let depths = |s1: f64, b2: f64, b3: f64| -> (f64, f64) {
        let s2 = s1 * c12 + b2 * (d12 - s1 * s1 * sin12).max(0.0).sqrt();
        let s3 = s1 * c13 + b3 * (d13 - s1 * s1 * sin13).max(0.0).sqrt();
        (s2, s3)
    };
    let g = |s1: f64, b2: f64, b3: f64| -> f64 {
        let (s2, s3) = depths(s1, b2, b3);
        s2 * s2 + s3 * s3 - 2.0 * s2 * s3 * c23 - d23
    };
    for (b2, b3) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let mut prev_s = 0.0;
        let mut prev_g = g(0.0, b2, b3);
        for k in 1..=P3P_SAMPLES {
            let s = s_max * k as f64 / P3P_SAMPLES as f64;
            let gs = g(s, b2, b3);
            if prev_g.signum() != gs.signum() || gs == 0.0 {
                // bisect [prev_s, s]
                let (mut lo, mut hi, mut glo) = (prev_s, s, prev_g);
                for _ in 0..80 {
                    let mid = 0.5 * (lo + hi);
                    let gm = g(mid, b2, b3);
                    if gm.signum() == glo.signum() {
                        lo = mid;
                        glo = gm;
                    } else {
                        hi = mid;
                    }
                }
                let s1 = 0.5 * (lo + hi);
                let (s2, s3) = depths(s1, b2, b3);
                if s1 > 0.0 && s2 > 0.0 && s3 > 0.0 {
                    out.push([s1, s2, s3]);
                }
            }
            prev_s = s;
            prev_g = gs;
        }
    }
    out
}

/// Homography start for a (nearly) coplanar set: `camera_from_current` from
/// the plane-to-image homography `H ∝ [R e1, R e2, R c̄ + t]` of the points'
/// coordinates in their best-fit plane (DLT with `h33 = 1`, valid since the
/// centroid is in front of the camera, on Hartley-normalised data).
pub(crate) fn homography(
    axes: &Axes,
    current: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> Option<Pose> {
    let n = current.len() as f64;
    let e1 = axes.vectors.column(0).into_owned();
    let e2 = axes.vectors.column(1).into_owned();
    let plane_scale = ((axes.eigenvalues[0] + axes.eigenvalues[1]) / n).sqrt();
    if plane_scale.is_nan() || plane_scale <= 0.0 {
        return None;
    }
    let (mean, k) = hartley(normalised)?;
    let mut ata = SMatrix::<f64, 8, 8>::zeros();
    let mut atb = SVector::<f64, 8>::zeros();
    for (p, m) in current.iter().zip(normalised) {
        let d = p - axes.centroid;
        let (a, b) = (e1.dot(&d) / plane_scale, e2.dot(&d) / plane_scale);
        let (x, y) = ((m.x - mean.x) * k, (m.y - mean.y) * k);
        let ru = SVector::<f64, 8>::from_column_slice(&[a, b, 1.0, 0.0, 0.0, 0.0, -x * a, -x * b]);
        let rv = SVector::<f64, 8>::from_column_slice(&[0.0, 0.0, 0.0, a, b, 1.0, -y * a, -y * b]);
        ata += ru * ru.transpose() + rv * rv.transpose();
        atb += ru * x + rv * y;
    }
    let h = -lsq::solve_spd(&ata, &atb).ok()?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    // Undo the normalisations: H = T_img⁻¹ Hn diag(1/s, 1/s, 1).
    let t_inv = Matrix3::new(1.0 / k, 0.0, mean.x, 0.0, 1.0 / k, mean.y, 0.0, 0.0, 1.0);
    let s = Matrix3::from_diagonal(&Vector3::new(1.0 / plane_scale, 1.0 / plane_scale, 1.0));
    let hm = t_inv * hn * s;
    let (h1, h2, h3) = (
        hm.column(0).into_owned(),
        hm.column(1).into_owned(),
        hm.column(2).into_owned(),
    );
    let norm = 0.5 * (h1.norm() + h2.norm());
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    let lambda = if h3.z < 0.0 { -1.0 / norm } else { 1.0 / norm };
    let (r1, r2) = (h1 * lambda, h2 * lambda);
    let r_plane =
        rotation::project_to_so3(&Matrix3::from_columns(&[r1, r2, r1.cross(&r2)])).ok()?;
    // R [e1 e2 e3] = R_plane
    let r = r_plane * axes.vectors.transpose();
    let t = h3 * lambda - r * axes.centroid;
    Some(Pose::new(r, t))
}

/// The mirror start of a planar pose `camera_from_current`: reflect the
/// plane through the plane perpendicular to the line of sight of its centroid
/// (the same image under weak perspective), composed with the reflection
/// through the target plane, a rotation about the centroid.
pub(crate) fn mirror(axes: &Axes, x: &Pose) -> Option<Pose> {
    let q = x.transform_point(&axes.centroid);
    let d = q.try_normalize(1e-300)?;
    let nrm = x.rotation * axes.vectors.column(2);
    let i = Matrix3::identity();
    let flip = (i - d * d.transpose() * 2.0) * (i - nrm * nrm.transpose() * 2.0);
    let r = flip * x.rotation;
    let r = rotation::project_to_so3(&r).ok()?;
    Some(Pose::new(r, q - r * axes.centroid))
}

/// The closed-form starts of [`estimate_pnp`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StartKind {
    Epnp,
    P3p,
    Homography,
    Dlt,
}

impl StartKind {
    /// The start, as `camera_from_current`.
    pub(crate) fn start(
        self,
        axes: &Axes,
        current: &[Vector3<f64>],
        normalised: &[Vector2<f64>],
    ) -> Option<Pose> {
        match self {
            StartKind::Epnp => epnp(axes, current, normalised),
            StartKind::P3p => p3p(current, normalised),
            StartKind::Homography => homography(axes, current, normalised),
            StartKind::Dlt => dlt(axes, current, normalised),
        }
    }
}
