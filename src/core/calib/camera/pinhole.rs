//! OpenCV's pinhole camera model, exactly as `cv::projectPoints` computes
//! it (SPEC §10), with 0, 4, 5, 8, 12 or 14 distortion coefficients in
//! OpenCV's order `k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]`
//! (missing ones are 0). For a point `(x, y, z)`, `z > 0`:
//!
//! ```text
//! x' = x/z, y' = y/z, r² = x'² + y'²
//! ρ  = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
//! x'' = x' ρ + 2 p1 x'y' + p2 (r² + 2x'²) + s1 r² + s2 r⁴
//! y'' = y' ρ + p1 (r² + 2y'²) + 2 p2 x'y' + s3 r² + s4 r⁴
//! [a, b, c]ᵀ = M(τx, τy) [x'', y'', 1]ᵀ,   x₀ = a/c, y₀ = b/c
//! u = fx x₀ + cx,  v = fy y₀ + cy
//! ```
//!
//! `M` is `cv::computeTiltProjectionMatrix`: with `R = R_y(τy) R_x(τx)`
//! (OpenCV's sign convention) and `P_z = [[R₂₂, 0, −R₀₂], [0, R₂₂, −R₁₂],
//! [0, 0, 1]]`, `M = P_z R`, which multiplies out to the lower-triangular
//!
//! ```text
//! M = [[cos τx,            0,                 0            ],
//!      [−sin τx sin τy,    cos τy,            0            ],
//!      [sin τy,           −cos τy sin τx,     cos τy cos τx]]
//! ```
//!
//! (identity when `τx = τy = 0`). The skew of OpenCV's matrix is not part
//! of its projection; [`PinholeLens::from_matrix`] refuses a non-zero one.
//!
//! The Jacobians are the chain rule through these steps, written out in
//! [`PinholeLens::distort_derivatives`] and [`Tilt`]. The inverse
//! ([`LensModel::normalised`]) undoes the tilt in closed form (`M` is
//! triangular) and solves `D(x', y') = (x'', y'')` by Newton's method on
//! the 2-D map with its analytic Jacobian and a backtracking line search,
//! to 1e-12 in normalised coordinates (OpenCV's `undistortPoints` runs a
//! fixed number of fixed-point steps instead); a solution on the far side
//! of a fold of the map (where its Jacobian's determinant is ≤ 0) is not
//! the ray the lens images there, and is refused.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};

use super::lens::{check_matrix, in_front, LensModel, ParameterJacobian, MIN_DEPTH_MM};
use crate::core::error::{Error, Result};

/// What [`PinholeLens::distort_derivatives`] gives: `(x'', y'')`, `ρ`,
/// `∂(x'', y'')/∂(x', y')` and `∂(x'', y'')/∂k` (the first 12
/// coefficients).
type DistortDerivatives = (Vector2<f64>, f64, Matrix2<f64>, SMatrix<f64, 2, 12>);

/// The distortion coefficient counts OpenCV accepts.
pub const PINHOLE_COEFFICIENT_COUNTS: [usize; 6] = [0, 4, 5, 8, 12, 14];

/// Parameter names: the matrix, then OpenCV's coefficients in order.
const NAMES: [&str; 18] = [
    "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4",
    "tau_x", "tau_y",
];

/// Residual (normalised units, max norm) at which the Newton inverse stops.
const UNDISTORT_TARGET: f64 = 1e-15;
/// Residual the inverse must reach to count as converged.
pub const UNDISTORT_TOLERANCE: f64 = 1e-12;
/// Newton iterations of the inverse at most.
const UNDISTORT_ITERATIONS: usize = 60;

/// OpenCV's pinhole model: the matrix (px) and the distortion coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeLens {
    /// Focal lengths (px), > 0.
    pub fx: f64,
    pub fy: f64,
    /// Principal point (px).
    pub cx: f64,
    pub cy: f64,
    /// `k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 τx τy`, the ones past `count` 0.
    coefficients: [f64; 14],
    /// How many coefficients were given (0, 4, 5, 8, 12 or 14).
    count: usize,
}

/// The tilted-sensor map `(x'', y'') ↦ (x₀, y₀)` of given `τx, τy`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tilt {
    m: Matrix3<f64>,
    /// `∂M/∂τx`, `∂M/∂τy`.
    dm: [Matrix3<f64>; 2],
}

impl Tilt {
    pub(crate) fn new(tau_x: f64, tau_y: f64) -> Tilt {
        let (sx, cx) = tau_x.sin_cos();
        let (sy, cy) = tau_y.sin_cos();
        let m = Matrix3::new(cx, 0.0, 0.0, -sx * sy, cy, 0.0, sy, -cy * sx, cy * cx);
        let dx = Matrix3::new(-sx, 0.0, 0.0, -cx * sy, 0.0, 0.0, 0.0, -cy * cx, -cy * sx);
        let dy = Matrix3::new(0.0, 0.0, 0.0, -sx * cy, -sy, 0.0, cy, sy * sx, -sy * cx);
        Tilt { m, dm: [dx, dy] }
    }

    /// `(x₀, y₀)` and `[a, b, c]`.
    #[inline]
    fn apply(&self, d: &Vector2<f64>) -> (Vector2<f64>, Vector3<f64>) {
        let v = self.m * Vector3::new(d.x, d.y, 1.0);
        (Vector2::new(v.x / v.z, v.y / v.z), v)
    }

    /// `∂(x₀, y₀)/∂v` for a change `dv` of `[a, b, c]`.
    #[inline]
    fn d_of(x0: &Vector2<f64>, v: &Vector3<f64>, dv: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new((dv.x - x0.x * dv.z) / v.z, (dv.y - x0.y * dv.z) / v.z)
    }

    /// `(x₀, y₀)`, `∂(x₀, y₀)/∂(x'', y'')` and `∂(x₀, y₀)/∂(τx, τy)`.
    fn derivatives(&self, d: &Vector2<f64>) -> (Vector2<f64>, Matrix2<f64>, Matrix2<f64>) {
        let (x0, v) = self.apply(d);
        let c0 = Self::d_of(&x0, &v, &self.m.column(0).into_owned());
        let c1 = Self::d_of(&x0, &v, &self.m.column(1).into_owned());
        let h = Vector3::new(d.x, d.y, 1.0);
        let t0 = Self::d_of(&x0, &v, &(self.dm[0] * h));
        let t1 = Self::d_of(&x0, &v, &(self.dm[1] * h));
        (
            x0,
            Matrix2::from_columns(&[c0, c1]),
            Matrix2::from_columns(&[t0, t1]),
        )
    }

    /// The inverse: `(x'', y'')` of `(x₀, y₀)`, by forward substitution in
    /// the triangular `M w = [x₀, y₀, 1]`, `(x'', y'') = (w₀/w₂, w₁/w₂)`.
    fn invert(&self, x0: &Vector2<f64>) -> Option<Vector2<f64>> {
        let m = &self.m;
        let w0 = x0.x / m[(0, 0)];
        let w1 = (x0.y - m[(1, 0)] * w0) / m[(1, 1)];
        let w2 = (1.0 - m[(2, 0)] * w0 - m[(2, 1)] * w1) / m[(2, 2)];
        let d = Vector2::new(w0 / w2, w1 / w2);
        (w2 > 0.0 && d.iter().all(|v| v.is_finite())).then_some(d)
    }
}

impl PinholeLens {
    /// A validated model from the matrix entries (px) and 0, 4, 5, 8, 12 or
    /// 14 distortion coefficients in OpenCV's order.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, distortion: &[f64]) -> Result<PinholeLens> {
        if !PINHOLE_COEFFICIENT_COUNTS.contains(&distortion.len()) {
            return Err(Error::invalid(
                "distortion",
                format!(
                    "has {} coefficients; the pinhole model takes 0, 4, 5, 8, 12 or 14 (OpenCV's k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tau_x tau_y]]]])",
                    distortion.len()
                ),
            ));
        }
        let mut coefficients = [0.0; 14];
        coefficients[..distortion.len()].copy_from_slice(distortion);
        let lens = PinholeLens {
            fx,
            fy,
            cx,
            cy,
            coefficients,
            count: distortion.len(),
        };
        lens.validate()?;
        Ok(lens)
    }

    /// A validated model from OpenCV's camera matrix `[[fx, s, cx], [0,
    /// fy, cy], [0, 0, 1]]`: the skew `s` must be 0 (OpenCV's projection
    /// has none) and the other entries as shown.
    pub fn from_matrix(matrix: &[[f64; 3]; 3], distortion: &[f64]) -> Result<PinholeLens> {
        let lens = Self::new(
            matrix[0][0],
            matrix[1][1],
            matrix[0][2],
            matrix[1][2],
            distortion,
        )?;
        check_matrix_shape(matrix)?;
        Ok(lens)
    }

    /// The distortion coefficients as given.
    pub fn distortion(&self) -> &[f64] {
        &self.coefficients[..self.count]
    }

    /// `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    pub fn camera_matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }

    /// The tilt map when τ is given.
    #[inline]
    fn tilt(&self) -> Option<Tilt> {
        (self.count == 14).then(|| Tilt::new(self.coefficients[12], self.coefficients[13]))
    }

    /// `(x'', y'')` of `(x', y')`.
    #[inline]
    fn distort(&self, x: f64, y: f64) -> Option<Vector2<f64>> {
        let k = &self.coefficients;
        let r2 = x * x + y * y;
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let num = 1.0 + k[0] * r2 + k[1] * r4 + k[4] * r6;
        let den = 1.0 + k[5] * r2 + k[6] * r4 + k[7] * r6;
        if den.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let rho = num / den;
        let a1 = 2.0 * x * y;
        let a2 = r2 + 2.0 * x * x;
        let a3 = r2 + 2.0 * y * y;
        Some(Vector2::new(
            x * rho + k[2] * a1 + k[3] * a2 + k[8] * r2 + k[9] * r4,
            y * rho + k[2] * a3 + k[3] * a1 + k[10] * r2 + k[11] * r4,
        ))
    }

    /// `(x'', y'')`, `ρ`, `∂(x'', y'')/∂(x', y')` and `∂(x'', y'')/∂k`
    /// for the first 12 coefficients (`k1 … s4`).
    pub(crate) fn distort_derivatives(&self, x: f64, y: f64) -> Option<DistortDerivatives> {
        let k = &self.coefficients;
        let r2 = x * x + y * y;
        let r4 = r2 * r2;
        let r6 = r4 * r2;
        let num = 1.0 + k[0] * r2 + k[1] * r4 + k[4] * r6;
        let den = 1.0 + k[5] * r2 + k[6] * r4 + k[7] * r6;
        if den.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return None;
        }
        let rho = num / den;
        // dρ/d(r²)
        let dnum = k[0] + 2.0 * k[1] * r2 + 3.0 * k[4] * r4;
        let dden = k[5] + 2.0 * k[6] * r2 + 3.0 * k[7] * r4;
        let rho_r = (dnum - rho * dden) / den;
        let a1 = 2.0 * x * y;
        let a2 = r2 + 2.0 * x * x;
        let a3 = r2 + 2.0 * y * y;
        let d = Vector2::new(
            x * rho + k[2] * a1 + k[3] * a2 + k[8] * r2 + k[9] * r4,
            y * rho + k[2] * a3 + k[3] * a1 + k[10] * r2 + k[11] * r4,
        );
        let sx = k[8] + 2.0 * k[9] * r2;
        let sy = k[10] + 2.0 * k[11] * r2;
        let j = Matrix2::new(
            rho + 2.0 * x * x * rho_r + 2.0 * k[2] * y + 6.0 * k[3] * x + 2.0 * x * sx,
            2.0 * x * y * rho_r + 2.0 * k[2] * x + 2.0 * k[3] * y + 2.0 * y * sx,
            2.0 * x * y * rho_r + 2.0 * k[2] * x + 2.0 * k[3] * y + 2.0 * x * sy,
            rho + 2.0 * y * y * rho_r + 6.0 * k[2] * y + 2.0 * k[3] * x + 2.0 * y * sy,
        );
        let mut dk = SMatrix::<f64, 2, 12>::zeros();
        // k1 k2 k3 on the numerator, k4 k5 k6 on the denominator
        for (col, p) in [(0, r2), (1, r4), (4, r6)] {
            dk[(0, col)] = x * p / den;
            dk[(1, col)] = y * p / den;
        }
        for (col, p) in [(5, r2), (6, r4), (7, r6)] {
            dk[(0, col)] = -x * rho * p / den;
            dk[(1, col)] = -y * rho * p / den;
        }
        dk[(0, 2)] = a1;
        dk[(1, 2)] = a3;
        dk[(0, 3)] = a2;
        dk[(1, 3)] = a1;
        dk[(0, 8)] = r2;
        dk[(0, 9)] = r4;
        dk[(1, 10)] = r2;
        dk[(1, 11)] = r4;
        Some((d, rho, j, dk))
    }

    fn outside_domain() -> Error {
        Error::not_visible(
            "point",
            "is outside the distortion model's domain (its rational denominator 1 + k4 r² + k5 r⁴ + k6 r⁶ is not positive there)",
        )
    }
}

/// The shape of OpenCV's camera matrix: zero skew, `[0, 0, 1]` last row,
/// 0 below the diagonal.
pub(crate) fn check_matrix_shape(matrix: &[[f64; 3]; 3]) -> Result<()> {
    if matrix[0][1] != 0.0 {
        return Err(Error::invalid(
            "matrix[0][1]",
            "the skew must be 0 (OpenCV's projection has none)",
        ));
    }
    if matrix[1][0] != 0.0 {
        return Err(Error::invalid("matrix[1][0]", "must be 0"));
    }
    if matrix[2] != [0.0, 0.0, 1.0] {
        return Err(Error::invalid("matrix[2]", "must be [0, 0, 1]"));
    }
    Ok(())
}

impl LensModel for PinholeLens {
    fn name(&self) -> &'static str {
        "pinhole"
    }

    fn validate(&self) -> Result<()> {
        check_matrix(self.fx, self.fy, self.cx, self.cy)?;
        if !PINHOLE_COEFFICIENT_COUNTS.contains(&self.count) {
            return Err(Error::invalid(
                "distortion",
                "must have 0, 4, 5, 8, 12 or 14 coefficients",
            ));
        }
        if let Some(i) = self.distortion().iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("distortion[{i}]"),
                "must be a finite number",
            ));
        }
        if self.count == 14 {
            for (i, t) in self.coefficients[12..].iter().enumerate() {
                if t.abs() >= std::f64::consts::FRAC_PI_2 {
                    return Err(Error::invalid(
                        format!("distortion[{}]", 12 + i),
                        "the sensor tilt must be below π/2 rad in magnitude",
                    ));
                }
            }
        }
        Ok(())
    }

    fn parameter_names(&self) -> &'static [&'static str] {
        &NAMES[..4 + self.count]
    }

    fn parameters(&self) -> Vec<f64> {
        let mut v = vec![self.fx, self.fy, self.cx, self.cy];
        v.extend_from_slice(self.distortion());
        v
    }

    fn with_parameters(&self, v: &[f64]) -> Self {
        let mut out = *self;
        out.fx = v[0];
        out.fy = v[1];
        out.cx = v[2];
        out.cy = v[3];
        out.coefficients[..self.count].copy_from_slice(&v[4..4 + self.count]);
        out
    }

    fn try_project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z.is_nan() || p.z <= MIN_DEPTH_MM {
            return None;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        let d = self.distort(x, y)?;
        let d = match self.tilt() {
            Some(t) => t.apply(&d).0,
            None => d,
        };
        let uv = Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy);
        uv.iter().all(|v| v.is_finite()).then_some(uv)
    }

    fn try_project_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let (uv, j, _) = self.derivatives(p, false).ok()?;
        Some((uv, j))
    }

    fn why_not_visible(&self, p: &Vector3<f64>) -> Error {
        match in_front(p) {
            Err(e) => e,
            Ok(()) => Self::outside_domain(),
        }
    }

    fn project_derivatives(
        &self,
        p: &Vector3<f64>,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>, ParameterJacobian)> {
        self.derivatives(p, true)
    }

    fn normalised(&self, image: &Vector2<f64>) -> Result<Vector2<f64>> {
        if !image.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid("image", "must be finite"));
        }
        let x0 = Vector2::new((image.x - self.cx) / self.fx, (image.y - self.cy) / self.fy);
        let target = match self.tilt() {
            Some(t) => t.invert(&x0).ok_or_else(|| {
                Error::not_visible(
                    "image",
                    "is outside the tilted sensor's image of the half-space in front of the camera",
                )
            })?,
            None => x0,
        };
        if self.distortion()[..self.count.min(12)]
            .iter()
            .all(|k| *k == 0.0)
        {
            return Ok(target);
        }
        self.undistort(&target)
    }
}

impl PinholeLens {
    /// Image, `∂[u, v]/∂p` and (when `params`) `∂[u, v]/∂θ`.
    fn derivatives(
        &self,
        p: &Vector3<f64>,
        params: bool,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>, ParameterJacobian)> {
        in_front(p)?;
        let iz = 1.0 / p.z;
        let (x, y) = (p.x * iz, p.y * iz);
        let (d, _, dj, dk) = self
            .distort_derivatives(x, y)
            .ok_or_else(Self::outside_domain)?;
        let (x0, tj, tt) = match self.tilt() {
            Some(t) => t.derivatives(&d),
            None => (d, Matrix2::identity(), Matrix2::zeros()),
        };
        let uv = Vector2::new(self.fx * x0.x + self.cx, self.fy * x0.y + self.cy);
        if !uv.iter().all(|v| v.is_finite()) {
            return Err(Self::outside_domain());
        }
        // ∂(x', y')/∂p
        let dn = Matrix2x3::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
        let f = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        let ft = f * tj;
        let jp = ft * dj * dn;
        let mut jt = ParameterJacobian::zeros();
        if params {
            jt[(0, 0)] = x0.x;
            jt[(1, 1)] = x0.y;
            jt[(0, 2)] = 1.0;
            jt[(1, 3)] = 1.0;
            let n = self.count.min(12);
            for c in 0..n {
                let col = ft * dk.column(c);
                jt[(0, 4 + c)] = col.x;
                jt[(1, 4 + c)] = col.y;
            }
            if self.count == 14 {
                for c in 0..2 {
                    let col = f * tt.column(c);
                    jt[(0, 16 + c)] = col.x;
                    jt[(1, 16 + c)] = col.y;
                }
            }
        }
        Ok((uv, jp, jt))
    }

    /// Newton on `D(q) = goal` from `q` (backtracking on `|D(q) − goal|∞`):
    /// the root reached and its residual, or `None` where the map is not
    /// defined or its Jacobian singular.
    fn newton(
        &self,
        mut q: Vector2<f64>,
        goal: &Vector2<f64>,
        target: f64,
        iterations: usize,
        count: &mut usize,
    ) -> Option<(Vector2<f64>, f64)> {
        let mut norm = (self.distort(q.x, q.y)? - goal).amax();
        for _ in 0..iterations {
            if norm <= target {
                break;
            }
            *count += 1;
            let (d, _, j, _) = self.distort_derivatives(q.x, q.y)?;
            let step = j.lu().solve(&(d - goal))?;
            let mut alpha = 1.0;
            let mut accepted = false;
            for _ in 0..30 {
                let next = q - step * alpha;
                if let Some(dn) = self.distort(next.x, next.y) {
                    let nn = (dn - goal).amax();
                    if nn < norm {
                        (q, norm) = (next, nn);
                        accepted = true;
                        break;
                    }
                }
                alpha *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        Some((q, norm))
    }

    /// Whether `q` is on the sheet of the map that holds the image centre
    /// locally: `ρ > 0` and a positive Jacobian determinant.
    fn on_sheet(&self, q: &Vector2<f64>) -> bool {
        self.distort_derivatives(q.x, q.y)
            .is_some_and(|(_, rho, j, _)| rho > 0.0 && j.determinant() > 0.0)
    }

    /// `(x', y')` with `D(x', y') = target` on the sheet of the map that
    /// holds the image centre (`D(0) = 0`): Newton along the path of goals
    /// `s · target`, `s` from 0 to 1 in adaptive stages (each started from
    /// the last stage's root and required to stay on the sheet), then
    /// polished at `s = 1`. A fold met on the way (the target is not the
    /// image of any ray of the model's valid field of view) is refused.
    fn undistort(&self, target: &Vector2<f64>) -> Result<Vector2<f64>> {
        let scale = 1.0 + target.amax();
        let mut count = 0;
        // the direct Newton from the target is right for mild distortion
        if let Some((q, r)) = self.newton(*target, target, UNDISTORT_TARGET * scale, 12, &mut count)
        {
            if r <= UNDISTORT_TOLERANCE && self.on_sheet(&q) && self.sheet_path(&q) {
                return Ok(q);
            }
        }
        let mut q = Vector2::zeros();
        let mut s = 0.0f64;
        let mut ds = 0.125f64;
        while s < 1.0 {
            let next = (s + ds).min(1.0);
            let goal = target * next;
            match self.newton(q, &goal, 1e-13 * scale, 15, &mut count) {
                Some((qn, r)) if r <= 1e-13 * scale && self.on_sheet(&qn) => {
                    q = qn;
                    s = next;
                    ds = (ds * 1.5).min(0.5);
                }
                _ => {
                    ds *= 0.5;
                    if ds < 1e-4 {
                        return Err(Error::not_visible(
                            "image",
                            "lies beyond the fold of the distortion model (where it stops being one-to-one): no ray in its valid field of view images there",
                        ));
                    }
                }
            }
        }
        let (q, r) = self
            .newton(
                q,
                target,
                UNDISTORT_TARGET * scale,
                UNDISTORT_ITERATIONS,
                &mut count,
            )
            .ok_or_else(|| undistort_failed(count, f64::INFINITY))?;
        if !matches!(
            r.partial_cmp(&UNDISTORT_TOLERANCE),
            Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
        ) {
            return Err(undistort_failed(count, r));
        }
        Ok(q)
    }

    /// Whether the segment from the centre to `q` is free of folds (the
    /// map's determinant stays positive at 16 points along it): the direct
    /// Newton root is then the one on the centre's sheet.
    fn sheet_path(&self, q: &Vector2<f64>) -> bool {
        (1..16).all(|k| self.on_sheet(&(q * (k as f64 / 16.0))))
    }
}

fn undistort_failed(iterations: usize, residual: f64) -> Error {
    Error::NotConverged {
        iterations,
        residual,
        tolerance: UNDISTORT_TOLERANCE,
    }
}
