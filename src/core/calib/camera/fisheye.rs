//! OpenCV's fisheye model (Kannala–Brandt), exactly as
//! `cv::fisheye::projectPoints` computes it with zero skew (SPEC §10):
//!
//! ```text
//! a = x/z, b = y/z, r = √(a² + b²), θ = atan r
//! θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)
//! x' = (θ_d / r) a,  y' = (θ_d / r) b
//! u = fx x' + cx,  v = fy y' + cy
//! ```
//!
//! (`θ_d / r → 1` as `r → 0`; OpenCV uses 1 below `r = 1e-8`, where the
//! difference is below 1e-16). Points need `z > 0`: OpenCV's `atan(r)` of
//! `r = |(x, y)|/z` is the angle to the optical axis only there.
//!
//! Jacobians: with `s(r) = θ_d / r`,
//! `∂(x', y')/∂(a, b) = s I + (s'(r)/r) [a, b]ᵀ[a, b]`,
//! `s'(r) = (θ_d'(θ)/(1 + r²) − s) / r`,
//! `θ_d'(θ) = 1 + 3k1θ² + 5k2θ⁴ + 7k3θ⁶ + 9k4θ⁸`, and
//! `∂(x', y')/∂k_j = (θ^{2j+1} / r) (a, b)`; near `r = 0` the limits
//! `s → 1 + (k1 − ⅓) r²`, `s'/r → 2 (k1 − ⅓)` are used.
//!
//! The inverse solves `θ_d(θ) = |(x', y')|` for `θ ∈ [0, π/2)` by Newton's
//! method (safeguarded by bisection on the bracket), to 1e-14 rad; where
//! `θ_d` is not increasing up to the solution the pixel is refused.

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};

use super::lens::{check_matrix, in_front, LensModel, ParameterJacobian, MIN_DEPTH_MM};
use crate::core::error::{Error, Result};

const NAMES: [&str; 8] = ["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"];

/// Below this `r` the small-angle series of `θ_d / r` is used.
const SMALL_R: f64 = 1e-8;

/// The fisheye (Kannala–Brandt) model: the matrix (px) and `k1..k4`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FisheyeLens {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `k1 k2 k3 k4`.
    pub k: [f64; 4],
}

impl FisheyeLens {
    /// A validated model; `distortion` must have the 4 coefficients.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, distortion: &[f64]) -> Result<FisheyeLens> {
        if distortion.len() != 4 {
            return Err(Error::invalid(
                "distortion",
                format!(
                    "has {} coefficients; the fisheye model takes 4 (k1 k2 k3 k4)",
                    distortion.len()
                ),
            ));
        }
        let lens = FisheyeLens {
            fx,
            fy,
            cx,
            cy,
            k: [distortion[0], distortion[1], distortion[2], distortion[3]],
        };
        lens.validate()?;
        Ok(lens)
    }

    /// From OpenCV's camera matrix (zero skew) and `k1..k4`.
    pub fn from_matrix(matrix: &[[f64; 3]; 3], distortion: &[f64]) -> Result<FisheyeLens> {
        let lens = Self::new(
            matrix[0][0],
            matrix[1][1],
            matrix[0][2],
            matrix[1][2],
            distortion,
        )?;
        super::pinhole::check_matrix_shape(matrix)?;
        Ok(lens)
    }

    /// `θ_d(θ)` and `θ_d'(θ)`.
    #[inline]
    fn theta_d(&self, t: f64) -> (f64, f64) {
        let k = &self.k;
        let t2 = t * t;
        let poly = 1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])));
        let dpoly =
            1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])));
        (t * poly, dpoly)
    }

    /// `(x', y')` of `(a, b)`, with `s = θ_d / r`, `s'/r` and `θ / r`.
    #[inline]
    fn distort(&self, a: f64, b: f64) -> (Vector2<f64>, f64, f64, f64) {
        let r2 = a * a + b * b;
        let r = r2.sqrt();
        if r < SMALL_R {
            let s = 1.0 + (self.k[0] - 1.0 / 3.0) * r2;
            return (
                Vector2::new(a * s, b * s),
                s,
                2.0 * (self.k[0] - 1.0 / 3.0),
                1.0,
            );
        }
        let t = r.atan();
        let (td, dtd) = self.theta_d(t);
        let s = td / r;
        let ds = (dtd / (1.0 + r2) - s) / r;
        (Vector2::new(a * s, b * s), s, ds / r, t / r)
    }
}

impl LensModel for FisheyeLens {
    fn name(&self) -> &'static str {
        "fisheye"
    }

    fn validate(&self) -> Result<()> {
        check_matrix(self.fx, self.fy, self.cx, self.cy)?;
        if let Some(i) = self.k.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("distortion[{i}]"),
                "must be a finite number",
            ));
        }
        Ok(())
    }

    fn parameter_names(&self) -> &'static [&'static str] {
        &NAMES
    }

    fn parameters(&self) -> Vec<f64> {
        vec![
            self.fx, self.fy, self.cx, self.cy, self.k[0], self.k[1], self.k[2], self.k[3],
        ]
    }

    fn with_parameters(&self, v: &[f64]) -> Self {
        FisheyeLens {
            fx: v[0],
            fy: v[1],
            cx: v[2],
            cy: v[3],
            k: [v[4], v[5], v[6], v[7]],
        }
    }

    fn try_project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p.z.is_nan() || p.z <= MIN_DEPTH_MM {
            return None;
        }
        let (d, _, _, _) = self.distort(p.x / p.z, p.y / p.z);
        Some(Vector2::new(
            self.fx * d.x + self.cx,
            self.fy * d.y + self.cy,
        ))
    }

    fn try_project_jacobian(&self, p: &Vector3<f64>) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let (uv, j, _) = self.derivatives(p, false).ok()?;
        Some((uv, j))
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
        let d = Vector2::new((image.x - self.cx) / self.fx, (image.y - self.cy) / self.fy);
        let td = d.norm();
        if td == 0.0 {
            return Ok(d);
        }
        let theta = self.solve_theta(td)?;
        let r = theta.tan();
        Ok(d * (r / td))
    }
}

impl FisheyeLens {
    fn derivatives(
        &self,
        p: &Vector3<f64>,
        params: bool,
    ) -> Result<(Vector2<f64>, Matrix2x3<f64>, ParameterJacobian)> {
        in_front(p)?;
        let iz = 1.0 / p.z;
        let (a, b) = (p.x * iz, p.y * iz);
        let (d, s, ds_over_r, t_over_r) = self.distort(a, b);
        let uv = Vector2::new(self.fx * d.x + self.cx, self.fy * d.y + self.cy);
        let ab = Vector2::new(a, b);
        let jd = Matrix2::identity() * s + ab * ab.transpose() * ds_over_r;
        let dn = Matrix2x3::new(iz, 0.0, -a * iz, 0.0, iz, -b * iz);
        let f = Matrix2::new(self.fx, 0.0, 0.0, self.fy);
        let jp = f * jd * dn;
        let mut jt = ParameterJacobian::zeros();
        if params {
            jt[(0, 0)] = d.x;
            jt[(1, 1)] = d.y;
            jt[(0, 2)] = 1.0;
            jt[(1, 3)] = 1.0;
            // θ^{2j+1}/r = (θ/r) θ^{2j}
            let r = ab.norm();
            let t = if r < SMALL_R { r } else { r.atan() };
            let t2 = t * t;
            let mut pw = t_over_r;
            for j in 0..4 {
                pw *= t2;
                jt[(0, 4 + j)] = self.fx * a * pw;
                jt[(1, 4 + j)] = self.fy * b * pw;
            }
        }
        Ok((uv, jp, jt))
    }

    /// `θ ∈ [0, π/2)` with `θ_d(θ) = td`.
    fn solve_theta(&self, td: f64) -> Result<f64> {
        let half_pi = std::f64::consts::FRAC_PI_2;
        // θ_d must increase from 0 up to the root: find the bracket by
        // scanning for the first θ where θ_d ≥ td while θ_d' > 0
        let mut lo = 0.0;
        let mut hi = None;
        let steps = 256;
        for i in 1..=steps {
            let t = half_pi * i as f64 / steps as f64 * (1.0 - 1e-12);
            let (v, dv) = self.theta_d(t);
            if dv.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                break;
            }
            if v >= td {
                hi = Some(t);
                break;
            }
            lo = t;
        }
        let Some(mut hi) = hi else {
            return Err(Error::not_visible(
                "image",
                "is beyond the fisheye model's image of the half-space in front of the camera (θ_d does not reach it while increasing below 90°)",
            ));
        };
        let mut t = 0.5 * (lo + hi);
        for _ in 0..100 {
            let (v, dv) = self.theta_d(t);
            let f = v - td;
            if f > 0.0 {
                hi = t;
            } else {
                lo = t;
            }
            let mut next = t - f / dv;
            if !(next > lo && next < hi) {
                next = 0.5 * (lo + hi);
            }
            let step = (next - t).abs();
            t = next;
            if step <= 1e-15 * (1.0 + t) || hi - lo <= 1e-15 * (1.0 + t) {
                let (v, _) = self.theta_d(t);
                if (v - td).abs() <= 1e-12 * (1.0 + td) {
                    return Ok(t);
                }
            }
        }
        let (v, _) = self.theta_d(t);
        if (v - td).abs() <= 1e-12 * (1.0 + td) {
            Ok(t)
        } else {
            Err(Error::NotConverged {
                iterations: 100,
                residual: (v - td).abs(),
                tolerance: 1e-12,
            })
        }
    }
}
