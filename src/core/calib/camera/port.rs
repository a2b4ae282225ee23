//! The flat port of an underwater housing (SPEC §10, API "port"): a window
//! with inner plane `n·x = d` and outer plane `n·x = d + t` in camera
//! coordinates (`n` unit, `n_z > 0`, tilt allowed; `t = 0` is a single
//! interface), the housing's gas inside (index `μ_a`), the window's glass
//! (`μ_g`) and the water outside (`μ_w`).
//!
//! # Forward: which inside ray reaches a point?
//!
//! A point `X` beyond the outer plane (`h = n·X > d + t`) is seen along the
//! ray that leaves the centre with unit direction `d_in`, refracts by
//! Snell's law at both planes and passes through `X`. Every segment of that
//! ray lies in the plane spanned by `n` and `X` (refraction keeps the
//! plane of incidence), so with `e` the unit vector of `X⊥ = X − h n`,
//! `ρ = |X⊥|` and `θ` the angle of `d_in` to `n`,
//!
//! ```text
//! d_in = sin θ e + cos θ n
//! F(θ) = d tan θ + t T_g(θ) + (h − d − t) T_w(θ) − ρ = 0,
//! T_j(θ) = k_j sin θ / √(1 − k_j² sin² θ),  k_g = μ_a/μ_g, k_w = μ_a/μ_w
//! ```
//!
//! (the lateral travel in each medium: Snell's `μ_a sin θ = μ_j sin θ_j`
//! gives `tan θ_j = T_j(θ)`). `F(0) = −ρ`, each term increases with `θ`, and
//! `F → ∞` where a term's angle reaches 90° (the inside ray grazing the
//! window, or total internal reflection), so the root is unique. It is
//! found by Newton's method from the paraxial `θ₀ = ρ / F'(0)`, each step
//! kept inside the bracket `[lo, hi]` of the signs of `F` (bisection when
//! Newton would leave it), to a relative step of 4 ulp (well inside the
//! 1e-9 asked for).
//!
//! # Derivatives (implicit function theorem)
//!
//! With `F_θ = d sec²θ + t T_g' + (h − d − t) T_w'`,
//! `T_j' = k_j cos θ / (1 − k_j² sin²θ)^{3/2}`, and `g = ∂d_in/∂θ =
//! cos θ e − sin θ n`, `q = sin θ / ρ` (its limit `1/F_θ(0)` on the axis):
//!
//! ```text
//! ∂d_in/∂X = g (e − T_w n)ᵀ / F_θ + q (I − e eᵀ − n nᵀ)
//! ∂d_in/∂d = −g (tan θ − T_w) / F_θ,   ∂d_in/∂t = −g (T_g − T_w) / F_θ
//! ∂d_in/∂n = −g (T_w X + h e)ᵀ / F_θ − q (I − e eᵀ)(n Xᵀ + h I) + cos θ I
//! ```
//!
//! (from `dh = nᵀdX + Xᵀdn`, `dρ = eᵀdX − h eᵀdn`, `de = (I − eeᵀ) dX⊥/ρ`),
//! and the normal's parameters are its components `n_x, n_y` with
//! `n_z = √(1 − n_x² − n_y²)`: `∂n/∂(n_x, n_y) = [[1, 0], [0, 1],
//! [−n_x/n_z, −n_y/n_z]]`. The lens then projects `d_in`.
//!
//! # Backward: the ray of a pixel
//!
//! The lens gives `d_in`; it meets the inner plane at `P₁ = (d / n·d_in)
//! d_in`, refracts (vector Snell: `μ = μ₁/μ₂`, `c = n·v`, `v' = μ v +
//! (√(1 − μ²(1 − c²)) − μ c) n`) to `d_g`, meets the outer plane at `P₂ =
//! P₁ + (t / n·d_g) d_g` and refracts to `d_w`: the ray in the water is
//! `P₂ + λ d_w`, `λ ≥ 0`.

use nalgebra::{Matrix3, Matrix3x2, Vector3};

use crate::core::error::{Error, Result};

/// Refractive indices of the three media (dimensionless, > 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefractiveIndex {
    /// The housing's gas (air: 1.0).
    pub inside: f64,
    /// The window (acrylic 1.49, glass ~1.52, sapphire 1.77).
    pub glass: f64,
    /// The water (1.333 fresh, ~1.34 sea).
    pub outside: f64,
}

/// A flat port in camera coordinates (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatPort {
    /// Unit normal `n` of both surfaces, `n_z > 0` (camera coordinates).
    pub normal: Vector3<f64>,
    /// `d` (mm): the inner surface is `n·x = d`, `d > 0`.
    pub distance: f64,
    /// `t` (mm): the outer surface is `n·x = d + t`, `t ≥ 0`.
    pub thickness: f64,
    pub refractive_index: RefractiveIndex,
}

/// A ray `origin + λ direction`, `λ ≥ 0` (mm; unit direction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: Vector3<f64>,
    pub direction: Vector3<f64>,
}

impl Ray {
    /// Distance (mm) from `p` to the ray (to its origin when `p` lies
    /// behind it).
    pub fn distance_to(&self, p: &Vector3<f64>) -> f64 {
        let v = p - self.origin;
        let along = v.dot(&self.direction);
        if along <= 0.0 {
            v.norm()
        } else {
            (v - self.direction * along).norm()
        }
    }
}

/// How far a given normal may be from unit length.
pub const NORMAL_UNIT_TOLERANCE: f64 = 1e-6;

/// Newton / bisection steps of the forward solve at most.
const MAX_STEPS: usize = 200;

/// The forward solution for one point, with its derivatives.
#[derive(Debug, Clone, Copy)]
pub struct PortSolution {
    /// Unit direction `d_in` of the ray inside the housing.
    pub direction: Vector3<f64>,
    /// `θ`, its angle to the normal (rad).
    pub angle: f64,
    /// `∂d_in/∂X` (1/mm).
    pub d_point: Matrix3<f64>,
    /// `∂d_in/∂[d, n_x, n_y]` (1/mm, 1, 1).
    pub d_port: Matrix3<f64>,
    /// `∂d_in/∂t` (1/mm).
    pub d_thickness: Vector3<f64>,
    /// `∂d_in/∂μ_w`.
    pub d_outside_index: Vector3<f64>,
}

impl FlatPort {
    /// A validated port; the normal is normalised after the check that it
    /// is unit to [`NORMAL_UNIT_TOLERANCE`].
    pub fn new(
        normal: Vector3<f64>,
        distance: f64,
        thickness: f64,
        refractive_index: RefractiveIndex,
    ) -> Result<FlatPort> {
        let mut port = FlatPort {
            normal,
            distance,
            thickness,
            refractive_index,
        };
        port.validate()?;
        port.normal = normal.normalize();
        Ok(port)
    }

    /// Checks the invariants of [`FlatPort::new`] (fields `port.*`).
    pub fn validate(&self) -> Result<()> {
        let n = &self.normal;
        if !n.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid("port.normal", "must be finite"));
        }
        let norm = n.norm();
        if (norm - 1.0).abs() > NORMAL_UNIT_TOLERANCE {
            return Err(Error::invalid(
                "port.normal",
                format!("must be a unit vector (its norm is {norm:.9})"),
            ));
        }
        if n.z.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(Error::invalid(
                "port.normal",
                format!(
                    "must point away from the camera into the scene (n_z > 0; it is {})",
                    n.z
                ),
            ));
        }
        if !(self.distance.is_finite() && self.distance > 0.0) {
            return Err(Error::invalid(
                "port.distance",
                "must be a finite number > 0 mm (the camera centre is inside the housing)",
            ));
        }
        if !(self.thickness.is_finite() && self.thickness >= 0.0) {
            return Err(Error::invalid(
                "port.thickness",
                "must be a finite number >= 0 mm",
            ));
        }
        let r = &self.refractive_index;
        for (name, v) in [
            ("inside", r.inside),
            ("glass", r.glass),
            ("outside", r.outside),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::invalid(
                    format!("port.refractive_index.{name}"),
                    "must be a finite number > 0",
                ));
            }
        }
        Ok(())
    }

    /// `∂n/∂(n_x, n_y)`.
    pub fn normal_basis(&self) -> Matrix3x2<f64> {
        let n = &self.normal;
        Matrix3x2::new(1.0, 0.0, 0.0, 1.0, -n.x / n.z, -n.y / n.z)
    }

    /// The port with the normal `[n_x, n_y, √(1 − n_x² − n_y²)]`; `None`
    /// when that is not a valid normal.
    pub fn with_normal_xy(&self, nx: f64, ny: f64) -> Option<FlatPort> {
        let s = 1.0 - nx * nx - ny * ny;
        (s > 0.0 && nx.is_finite() && ny.is_finite()).then(|| FlatPort {
            normal: Vector3::new(nx, ny, s.sqrt()),
            ..*self
        })
    }

    /// The unit direction inside the housing of the ray that reaches `p`
    /// (camera coordinates, mm).
    pub fn inside_direction(&self, p: &Vector3<f64>) -> Result<Vector3<f64>> {
        Ok(self.solve(p, false)?.direction)
    }

    /// [`FlatPort::inside_direction`] with its derivatives.
    pub fn inside_direction_derivatives(&self, p: &Vector3<f64>) -> Result<PortSolution> {
        self.solve(p, true)
    }

    fn solve(&self, p: &Vector3<f64>, derivatives: bool) -> Result<PortSolution> {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid("point", "must be finite"));
        }
        let n = self.normal;
        let (d, t) = (self.distance, self.thickness);
        let ri = &self.refractive_index;
        let h = n.dot(p);
        let outer = d + t;
        if h.partial_cmp(&outer) != Some(std::cmp::Ordering::Greater) {
            let place = if h <= 0.0 {
                "behind the camera"
            } else if h <= d {
                "between the camera and the window"
            } else {
                "inside the window's glass"
            };
            return Err(Error::not_visible(
                "point",
                format!(
                    "is {place}: its distance along the port normal is {h:.6} mm, the window's outer surface is at {outer:.6} mm"
                ),
            ));
        }
        let lw = h - outer;
        let kg = ri.inside / ri.glass;
        let kw = ri.inside / ri.outside;
        let xp = p - n * h;
        let rho = xp.norm();
        // a unit e ⊥ n (any one on the axis, where the derivatives do not
        // depend on it)
        let e = if rho > 0.0 {
            xp / rho
        } else {
            let a = if n.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            (a - n * n.dot(&a)).normalize()
        };
        // T_j(θ) = k s / √(1 − k² s²) and T_j'(θ)
        let term = |k: f64, s: f64, c: f64| -> (f64, f64) {
            let w = 1.0 - k * k * s * s;
            if w <= 0.0 {
                return (f64::INFINITY, f64::INFINITY);
            }
            let sw = w.sqrt();
            (k * s / sw, k * c / (w * sw))
        };
        let eval = |theta: f64| -> (f64, f64) {
            let (s, c) = theta.sin_cos();
            let tan = s / c;
            let mut f = d * tan - rho;
            let mut df = d / (c * c);
            if t > 0.0 {
                let (tg, dtg) = term(kg, s, c);
                f += t * tg;
                df += t * dtg;
            }
            let (tw, dtw) = term(kw, s, c);
            f += lw * tw;
            df += lw * dtw;
            (f, df)
        };
        // the upper end of the bracket: 90°, or a critical angle
        let half_pi = std::f64::consts::FRAC_PI_2;
        let mut theta_max = half_pi;
        for (k, active) in [(kg, t > 0.0), (kw, true)] {
            if active && k > 1.0 {
                theta_max = theta_max.min((1.0 / k).asin());
            }
        }
        let theta = if rho == 0.0 {
            0.0
        } else {
            let slope0 = d + if t > 0.0 { t * kg } else { 0.0 } + lw * kw;
            let (mut lo, mut hi) = (0.0, theta_max);
            let mut th = (rho / slope0).min(0.5 * theta_max);
            let mut done = false;
            for _ in 0..MAX_STEPS {
                let (f, df) = eval(th);
                if f == 0.0 {
                    done = true;
                    break;
                }
                if f > 0.0 || !f.is_finite() {
                    hi = th;
                } else {
                    lo = th;
                }
                let mut next = th - f / df;
                if !(next > lo && next < hi && f.is_finite()) {
                    next = 0.5 * (lo + hi);
                }
                let step = (next - th).abs();
                th = next;
                if step <= 4.0 * f64::EPSILON * th || hi - lo <= 4.0 * f64::EPSILON * th {
                    done = true;
                    break;
                }
            }
            if !done {
                let (f, _) = eval(th);
                return Err(Error::NotConverged {
                    iterations: MAX_STEPS,
                    residual: f.abs(),
                    tolerance: 4.0 * f64::EPSILON * th,
                });
            }
            th
        };
        let (s, c) = theta.sin_cos();
        let direction = e * s + n * c;
        let mut out = PortSolution {
            direction,
            angle: theta,
            d_point: Matrix3::zeros(),
            d_port: Matrix3::zeros(),
            d_thickness: Vector3::zeros(),
            d_outside_index: Vector3::zeros(),
        };
        if !derivatives {
            return Ok(out);
        }
        let tan = s / c;
        let (tg, dtg) = if t > 0.0 { term(kg, s, c) } else { (0.0, 0.0) };
        let (tw, dtw) = term(kw, s, c);
        let f_theta = d / (c * c) + t * dtg + lw * dtw;
        let q = if rho > 0.0 {
            s / rho
        } else {
            1.0 / (d + t * kg + lw * kw)
        };
        let g = e * c - n * s;
        let i = Matrix3::identity();
        let eet = e * e.transpose();
        let nnt = n * n.transpose();
        out.d_point = g * (e - n * tw).transpose() / f_theta + (i - eet - nnt) * q;
        let d_dist = -g * ((tan - tw) / f_theta);
        out.d_thickness = -g * ((tg - tw) / f_theta);
        // ∂F/∂k_w = L_w s / (1 − k_w² s²)^{3/2}, ∂k_w/∂μ_w = −μ_a/μ_w²
        let w = 1.0 - kw * kw * s * s;
        let f_kw = lw * s / (w * w.sqrt());
        out.d_outside_index = -g * (f_kw * (-ri.inside / (ri.outside * ri.outside)) / f_theta);
        let dn = -g * (p * tw + e * h).transpose() / f_theta
            - (i - eet) * (n * p.transpose() + i * h) * q
            + i * c;
        let dn2 = dn * self.normal_basis();
        out.d_port.set_column(0, &d_dist);
        out.d_port.set_column(1, &dn2.column(0));
        out.d_port.set_column(2, &dn2.column(1));
        Ok(out)
    }

    /// The ray in the water (camera coordinates) of the inside direction
    /// `d_in` (unit): origin on the outer surface, unit direction.
    /// [`Error::NotVisible`] on `image` when the ray does not reach the
    /// window or is totally reflected.
    pub fn trace(&self, d_in: &Vector3<f64>) -> Result<Ray> {
        let n = self.normal;
        let ri = &self.refractive_index;
        let d_in = d_in.normalize();
        let c = n.dot(&d_in);
        if c.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(Error::not_visible(
                "image",
                "its ray inside the housing runs parallel to the window or away from it",
            ));
        }
        let p1 = d_in * (self.distance / c);
        let (p2, inner) = if self.thickness > 0.0 {
            let dg = refract(&d_in, &n, ri.inside / ri.glass).ok_or_else(reflected)?;
            (p1 + dg * (self.thickness / n.dot(&dg)), (dg, ri.glass))
        } else {
            (p1, (d_in, ri.inside))
        };
        let dw = refract(&inner.0, &n, inner.1 / ri.outside).ok_or_else(reflected)?;
        Ok(Ray {
            origin: p2,
            direction: dw.normalize(),
        })
    }
}

fn reflected() -> Error {
    Error::not_visible(
        "image",
        "its ray is totally reflected at the window and never leaves the housing",
    )
}

/// Vector Snell (SPEC §10): `v` (unit, `n·v > 0`) from index `μ₁` into
/// `μ₂`, `mu = μ₁/μ₂`; `None` on total internal reflection.
pub fn refract(v: &Vector3<f64>, n: &Vector3<f64>, mu: f64) -> Option<Vector3<f64>> {
    let c = n.dot(v);
    let k = 1.0 - mu * mu * (1.0 - c * c);
    (k >= 0.0).then(|| v * mu + n * (k.sqrt() - mu * c))
}
