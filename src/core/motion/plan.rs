//! Joint-space trajectory planning (SPEC §8, thesis §2.2.6, eqs. 2.35–2.38).
//!
//! Every joint is planned independently and sampled at a fixed step `dt`
//! (s); positions are in rad (revolute) or mm (prismatic), velocities in
//! rad/s or mm/s, accelerations in rad/s² or mm/s².
//!
//! Profiles ([`JointProfile`]):
//! - **cubic** (2.35–2.37): on each segment `[t_i, t_{i+1}]` of length `T`,
//!   `q(u) = a0 + a1 u + a2 u² + a3 u³` with `u = t − t_i`, matching the
//!   positions and velocities at both ends:
//!   `a0 = q_i`, `a1 = v_i`, `a2 = (3Δ − (2v_i + v_{i+1})T)/T²`,
//!   `a3 = (−2Δ + (v_i + v_{i+1})T)/T³`, `Δ = q_{i+1} − q_i`.
//!   Waypoint velocities are given (one per waypoint) or zero.
//! - **quintic** (2.38): degree 5, adding the accelerations at both ends
//!   (one per waypoint, default zero).
//! - **trapezoidal**: per-joint limits `max_velocity`, `max_acceleration`.
//!   Each segment starts and ends at rest. The segment lasts the least time
//!   the slowest joint allows: `T_j = D_j/V_j + V_j/A_j` when
//!   `D_j ≥ V_j²/A_j`, else the triangular `T_j = 2√(D_j/A_j)`; `T = max_j T_j`.
//!   Every joint is then stretched to finish at `T` with its full
//!   acceleration `A_j` and the cruise speed
//!   `v_j = 2D_j / (T + √(T² − 4D_j/A_j)) ≤ V_j` (the root of
//!   `v(T − v/A) = D`, written without cancellation), so no limit is ever
//!   exceeded and all joints start and stop together.
//! - **spline**: the C2 cubic spline through all waypoints at the given
//!   times (continuous position, velocity and acceleration at the vias),
//!   clamped: the velocities at the first and last waypoint are given or
//!   zero. Solved for the knot accelerations `M_i` with the tridiagonal
//!   system `h_{i−1}M_{i−1} + 2(h_{i−1}+h_i)M_i + h_iM_{i+1} =
//!   6(Δ_i/h_i − Δ_{i−1}/h_{i−1})`, closed by the clamped end conditions.
//!
//! Sampling: `t_k = t_0 + k·dt` while below the end time, and the end time
//! itself as the last sample (also when the duration is not a multiple of
//! `dt`; a remainder below 1e-9·dt is absorbed rather than making a
//! near-duplicate sample). At most [`MAX_SAMPLES`] samples. At a breakpoint
//! between pieces the sample takes the derivatives of the piece starting
//! there (the last sample, of the piece ending there).

use crate::core::error::{ensure_finite, ensure_finite_at, Error, Result};

/// Largest number of samples a planned trajectory may have.
pub const MAX_SAMPLES: usize = 100_000;

/// Joint-space profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointProfile {
    /// Piecewise cubic through the waypoints (2.35–2.37).
    Cubic,
    /// Piecewise quintic through the waypoints (2.38).
    Quintic,
    /// Trapezoidal velocity, limited, synchronised, at rest at each waypoint.
    Trapezoidal,
    /// C2 clamped cubic spline through the waypoints.
    Spline,
}

/// What to plan. Lengths: `waypoints` N ≥ 2 rows of n joint values each.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPlanRequest {
    pub kind: JointProfile,
    /// Joint positions to pass through (rad / mm), N rows of n values.
    pub waypoints: Vec<Vec<f64>>,
    /// Time (s) of each waypoint, strictly increasing; required for cubic,
    /// quintic and spline, not accepted for trapezoidal (whose timing
    /// follows from the limits, starting at t = 0).
    pub times: Option<Vec<f64>>,
    /// Sampling step (s), > 0.
    pub dt: f64,
    /// Cubic / quintic: one velocity row per waypoint (default zero).
    /// Spline: exactly two rows, the start and end velocities (default zero).
    pub velocities: Option<Vec<Vec<f64>>>,
    /// Quintic only: one acceleration row per waypoint (default zero).
    pub accelerations: Option<Vec<Vec<f64>>>,
    /// Trapezoidal only: per-joint speed limit (rad/s or mm/s), > 0.
    pub max_velocity: Option<Vec<f64>>,
    /// Trapezoidal only: per-joint acceleration limit (rad/s², mm/s²), > 0.
    pub max_acceleration: Option<Vec<f64>>,
}

impl JointPlanRequest {
    /// A request of `kind` with no optional fields.
    pub fn new(
        kind: JointProfile,
        waypoints: Vec<Vec<f64>>,
        times: Option<Vec<f64>>,
        dt: f64,
    ) -> Self {
        Self {
            kind,
            waypoints,
            times,
            dt,
            velocities: None,
            accelerations: None,
            max_velocity: None,
            max_acceleration: None,
        }
    }
}

/// A sampled joint trajectory; the outer index of each field is the sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointTrajectory {
    /// Sample times (s).
    pub t: Vec<f64>,
    /// Joint positions (rad / mm).
    pub positions: Vec<Vec<f64>>,
    /// Joint velocities (rad/s, mm/s).
    pub velocities: Vec<Vec<f64>>,
    /// Joint accelerations (rad/s², mm/s²).
    pub accelerations: Vec<Vec<f64>>,
}

/// Sample times from `t0` to `t1` (s) at step `dt`, first and last exactly
/// at `t0` and `t1` (see the module doc). Fails with `InvalidInput` on a
/// non-positive or non-finite `dt`, `t1 < t0`, or more than
/// [`MAX_SAMPLES`] samples.
pub fn sample_times(t0: f64, t1: f64, dt: f64) -> Result<Vec<f64>> {
    if !dt.is_finite() || dt <= 0.0 {
        return Err(Error::invalid("dt", "must be a finite number > 0 (s)"));
    }
    ensure_finite("times", &[t0, t1])?;
    if t1 < t0 {
        return Err(Error::invalid(
            "times",
            "the end time is before the start time",
        ));
    }
    let r = (t1 - t0) / dt;
    let intervals = (r - 1e-9 * r.max(1.0)).ceil().max(0.0);
    let count = intervals + 1.0;
    if !count.is_finite() || count > MAX_SAMPLES as f64 {
        return Err(Error::invalid(
            "dt",
            format!(
                "gives {count:.0} samples over {:.6} s, more than the cap of {MAX_SAMPLES}",
                t1 - t0
            ),
        ));
    }
    let m = intervals as usize;
    let mut t: Vec<f64> = (0..m).map(|k| t0 + k as f64 * dt).collect();
    t.push(t1);
    Ok(t)
}

/// One polynomial piece `p(u) = Σ c_k u^k`, `u = t − start`, on
/// `[start, end]`.
#[derive(Debug, Clone, Copy)]
struct Piece {
    start: f64,
    c: [f64; 6],
}

impl Piece {
    #[inline]
    fn eval(&self, t: f64) -> (f64, f64, f64) {
        let u = t - self.start;
        let c = &self.c;
        let p = c[0] + u * (c[1] + u * (c[2] + u * (c[3] + u * (c[4] + u * c[5]))));
        let v = c[1] + u * (2.0 * c[2] + u * (3.0 * c[3] + u * (4.0 * c[4] + u * 5.0 * c[5])));
        let a = 2.0 * c[2] + u * (6.0 * c[3] + u * (12.0 * c[4] + u * 20.0 * c[5]));
        (p, v, a)
    }
}

/// Pieces of one joint, sorted by start.
type Piecewise = Vec<Piece>;

/// Evaluates at increasing times, advancing `idx`.
#[inline]
fn eval_at(pieces: &Piecewise, idx: &mut usize, t: f64, last: bool) -> (f64, f64, f64) {
    while *idx + 1 < pieces.len()
        && (t > pieces[*idx + 1].start || (!last && t == pieces[*idx + 1].start))
    {
        *idx += 1;
    }
    pieces[*idx].eval(t)
}

/// Cubic Hermite coefficients on a segment of length `h` (2.35–2.37).
fn cubic_coeffs(q0: f64, q1: f64, v0: f64, v1: f64, h: f64) -> [f64; 6] {
    let d = q1 - q0;
    [
        q0,
        v0,
        (3.0 * d - (2.0 * v0 + v1) * h) / (h * h),
        (-2.0 * d + (v0 + v1) * h) / (h * h * h),
        0.0,
        0.0,
    ]
}

/// Quintic coefficients matching position, velocity and acceleration at
/// both ends of a segment of length `h` (2.38).
#[allow(clippy::too_many_arguments)]
fn quintic_coeffs(q0: f64, q1: f64, v0: f64, v1: f64, a0: f64, a1: f64, h: f64) -> [f64; 6] {
    let d = q1 - q0;
    let h2 = h * h;
    let h3 = h2 * h;
    [
        q0,
        v0,
        0.5 * a0,
        (20.0 * d - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h2) / (2.0 * h3),
        (-30.0 * d + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h2) / (2.0 * h3 * h),
        (12.0 * d - 6.0 * (v1 + v0) * h + (a1 - a0) * h2) / (2.0 * h3 * h2),
    ]
}

/// Validates a matrix-like field: `rows` rows of `n` finite values.
fn check_rows(
    field: &str,
    rows: &[Vec<f64>],
    expected_rows: usize,
    n: usize,
    what: &str,
) -> Result<()> {
    if rows.len() != expected_rows {
        return Err(Error::invalid(
            field,
            format!("has {} rows, expected {expected_rows} ({what})", rows.len()),
        ));
    }
    for (i, r) in rows.iter().enumerate() {
        if r.len() != n {
            return Err(Error::invalid(
                format!("{field}[{i}]"),
                format!("has {} values, the waypoints have {n} joints", r.len()),
            ));
        }
        ensure_finite_at(field, i, r)?;
    }
    Ok(())
}

fn check_limits(field: &str, v: &Option<Vec<f64>>, n: usize) -> Result<Vec<f64>> {
    let v = v
        .as_ref()
        .ok_or_else(|| Error::invalid(field, "is required for the trapezoidal profile"))?;
    if v.len() != n {
        return Err(Error::invalid(
            field,
            format!("has {} values, the waypoints have {n} joints", v.len()),
        ));
    }
    for (j, x) in v.iter().enumerate() {
        if !x.is_finite() || *x <= 0.0 {
            return Err(Error::invalid(
                format!("{field}[{j}]"),
                "must be a finite number > 0",
            ));
        }
    }
    Ok(v.clone())
}

fn reject(field: &str, present: bool, kind: JointProfile) -> Result<()> {
    if present {
        return Err(Error::invalid(
            field,
            format!("is not used by the {kind:?} profile"),
        ));
    }
    Ok(())
}

fn check_times(times: &Option<Vec<f64>>, count: usize, kind: JointProfile) -> Result<Vec<f64>> {
    let t = times
        .as_ref()
        .ok_or_else(|| Error::invalid("times", format!("are required for the {kind:?} profile")))?;
    if t.len() != count {
        return Err(Error::invalid(
            "times",
            format!(
                "has {} values, expected one per waypoint ({count})",
                t.len()
            ),
        ));
    }
    ensure_finite("times", t)?;
    if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
        return Err(Error::invalid(
            format!("times[{}]", i + 1),
            "times must be strictly increasing",
        ));
    }
    Ok(t.clone())
}

/// Plans and samples a joint trajectory (see the module doc for the
/// profiles and the errors).
pub fn plan_joints(req: &JointPlanRequest) -> Result<JointTrajectory> {
    let wp = &req.waypoints;
    if wp.len() < 2 {
        return Err(Error::invalid(
            "waypoints",
            "at least 2 waypoints are needed",
        ));
    }
    let n = wp[0].len();
    if n == 0 {
        return Err(Error::invalid("waypoints[0]", "has no joint values"));
    }
    check_rows("waypoints", wp, wp.len(), n, "one per waypoint")?;
    if !req.dt.is_finite() || req.dt <= 0.0 {
        return Err(Error::invalid("dt", "must be a finite number > 0 (s)"));
    }
    let count = wp.len();
    let kind = req.kind;
    let (pieces, t0, t1) = match kind {
        JointProfile::Cubic | JointProfile::Quintic => {
            let times = check_times(&req.times, count, kind)?;
            reject("max_velocity", req.max_velocity.is_some(), kind)?;
            reject("max_acceleration", req.max_acceleration.is_some(), kind)?;
            let zeros = vec![vec![0.0; n]; count];
            let vel = match &req.velocities {
                Some(v) => {
                    check_rows("velocities", v, count, n, "one per waypoint")?;
                    v
                }
                None => &zeros,
            };
            let acc = match (&req.accelerations, kind) {
                (Some(a), JointProfile::Quintic) => {
                    check_rows("accelerations", a, count, n, "one per waypoint")?;
                    a
                }
                (Some(_), _) => {
                    return Err(Error::invalid(
                        "accelerations",
                        "are only used by the Quintic profile",
                    ))
                }
                (None, _) => &zeros,
            };
            let pieces = (0..n)
                .map(|j| {
                    (0..count - 1)
                        .map(|i| {
                            let h = times[i + 1] - times[i];
                            let c = if kind == JointProfile::Cubic {
                                cubic_coeffs(wp[i][j], wp[i + 1][j], vel[i][j], vel[i + 1][j], h)
                            } else {
                                quintic_coeffs(
                                    wp[i][j],
                                    wp[i + 1][j],
                                    vel[i][j],
                                    vel[i + 1][j],
                                    acc[i][j],
                                    acc[i + 1][j],
                                    h,
                                )
                            };
                            Piece { start: times[i], c }
                        })
                        .collect()
                })
                .collect::<Vec<Piecewise>>();
            (pieces, times[0], times[count - 1])
        }
        JointProfile::Spline => {
            let times = check_times(&req.times, count, kind)?;
            reject("accelerations", req.accelerations.is_some(), kind)?;
            reject("max_velocity", req.max_velocity.is_some(), kind)?;
            reject("max_acceleration", req.max_acceleration.is_some(), kind)?;
            let (v0, v1) = match &req.velocities {
                Some(v) => {
                    check_rows("velocities", v, 2, n, "the start and end velocities")?;
                    (v[0].clone(), v[1].clone())
                }
                None => (vec![0.0; n], vec![0.0; n]),
            };
            let pieces = (0..n)
                .map(|j| {
                    let y: Vec<f64> = wp.iter().map(|r| r[j]).collect();
                    clamped_spline(&times, &y, v0[j], v1[j])
                })
                .collect::<Vec<Piecewise>>();
            (pieces, times[0], times[count - 1])
        }
        JointProfile::Trapezoidal => {
            reject("times", req.times.is_some(), kind)?;
            reject("velocities", req.velocities.is_some(), kind)?;
            reject("accelerations", req.accelerations.is_some(), kind)?;
            let vmax = check_limits("max_velocity", &req.max_velocity, n)?;
            let amax = check_limits("max_acceleration", &req.max_acceleration, n)?;
            let (pieces, total) = trapezoidal(wp, &vmax, &amax);
            if !total.is_finite() {
                return Err(Error::invalid(
                    "max_velocity",
                    "with these limits the profile takes longer than any representable time (distance over the velocity and acceleration limits overflows)",
                ));
            }
            (pieces, 0.0, total)
        }
    };
    let t = sample_times(t0, t1, req.dt)?;
    let mut out = JointTrajectory {
        positions: Vec::with_capacity(t.len()),
        velocities: Vec::with_capacity(t.len()),
        accelerations: Vec::with_capacity(t.len()),
        t: Vec::new(),
    };
    let mut idx = vec![0usize; n];
    for (k, tk) in t.iter().enumerate() {
        let last = k + 1 == t.len();
        let mut p = Vec::with_capacity(n);
        let mut v = Vec::with_capacity(n);
        let mut a = Vec::with_capacity(n);
        for j in 0..n {
            let (pj, vj, aj) = eval_at(&pieces[j], &mut idx[j], *tk, last);
            p.push(pj);
            v.push(vj);
            a.push(aj);
        }
        out.positions.push(p);
        out.velocities.push(v);
        out.accelerations.push(a);
    }
    out.t = t;
    Ok(out)
}

/// Clamped C2 cubic spline through `(t_i, y_i)` with end slopes `v0`, `v1`,
/// as polynomial pieces (Thomas algorithm on the diagonally dominant
/// tridiagonal system for the knot accelerations `M_i`).
fn clamped_spline(t: &[f64], y: &[f64], v0: f64, v1: f64) -> Piecewise {
    let m = t.len();
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let slope: Vec<f64> = (0..m - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
    // rows: sub[i] M_{i-1} + diag[i] M_i + sup[i] M_{i+1} = rhs[i]
    let mut sub = vec![0.0; m];
    let mut diag = vec![0.0; m];
    let mut sup = vec![0.0; m];
    let mut rhs = vec![0.0; m];
    diag[0] = 2.0 * h[0];
    sup[0] = h[0];
    rhs[0] = 6.0 * (slope[0] - v0);
    for i in 1..m - 1 {
        sub[i] = h[i - 1];
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        sup[i] = h[i];
        rhs[i] = 6.0 * (slope[i] - slope[i - 1]);
    }
    sub[m - 1] = h[m - 2];
    diag[m - 1] = 2.0 * h[m - 2];
    rhs[m - 1] = 6.0 * (v1 - slope[m - 2]);
    // forward sweep
    for i in 1..m {
        let w = sub[i] / diag[i - 1];
        diag[i] -= w * sup[i - 1];
        rhs[i] -= w * rhs[i - 1];
    }
    let mut mm = vec![0.0; m];
    mm[m - 1] = rhs[m - 1] / diag[m - 1];
    for i in (0..m - 1).rev() {
        mm[i] = (rhs[i] - sup[i] * mm[i + 1]) / diag[i];
    }
    (0..m - 1)
        .map(|i| Piece {
            start: t[i],
            c: [
                y[i],
                slope[i] - h[i] * (2.0 * mm[i] + mm[i + 1]) / 6.0,
                0.5 * mm[i],
                (mm[i + 1] - mm[i]) / (6.0 * h[i]),
                0.0,
                0.0,
            ],
        })
        .collect()
}

/// Least time (s) of a rest-to-rest move of length `d ≥ 0` under the
/// limits `v`, `a`.
fn min_time(d: f64, v: f64, a: f64) -> f64 {
    if d * a <= v * v {
        2.0 * (d / a).sqrt()
    } else {
        d / v + v / a
    }
}

/// Synchronised trapezoidal segments through `wp`, at rest at each
/// waypoint: the pieces of each joint and the total duration.
fn trapezoidal(wp: &[Vec<f64>], vmax: &[f64], amax: &[f64]) -> (Vec<Piecewise>, f64) {
    let n = vmax.len();
    let mut pieces: Vec<Piecewise> = vec![Vec::new(); n];
    let mut ts = 0.0;
    for seg in wp.windows(2) {
        let (q0, q1) = (&seg[0], &seg[1]);
        let dur = (0..n)
            .map(|j| min_time((q1[j] - q0[j]).abs(), vmax[j], amax[j]))
            .fold(0.0, f64::max);
        if dur == 0.0 {
            continue; // repeated waypoint: nothing to do
        }
        for j in 0..n {
            let d = q1[j] - q0[j];
            let s = d.signum();
            let dist = d.abs();
            if dist == 0.0 {
                pieces[j].push(Piece {
                    start: ts,
                    c: [q0[j], 0.0, 0.0, 0.0, 0.0, 0.0],
                });
                continue;
            }
            let a = amax[j];
            let disc = (dur * dur - 4.0 * dist / a).max(0.0);
            let v = (2.0 * dist / (dur + disc.sqrt())).min(vmax[j]);
            let tb = (v / a).min(0.5 * dur);
            let half = 0.5 * a * tb * tb;
            pieces[j].push(Piece {
                start: ts,
                c: [q0[j], 0.0, 0.5 * s * a, 0.0, 0.0, 0.0],
            });
            if dur - 2.0 * tb > 0.0 {
                pieces[j].push(Piece {
                    start: ts + tb,
                    c: [q0[j] + s * half, s * v, 0.0, 0.0, 0.0, 0.0],
                });
            }
            pieces[j].push(Piece {
                start: ts + dur - tb,
                c: [q1[j] - s * half, s * v, -0.5 * s * a, 0.0, 0.0, 0.0],
            });
        }
        ts += dur;
    }
    for (j, p) in pieces.iter_mut().enumerate() {
        if p.is_empty() {
            // every waypoint equal: stand still
            p.push(Piece {
                start: 0.0,
                c: [wp[0][j], 0.0, 0.0, 0.0, 0.0, 0.0],
            });
        }
    }
    (pieces, ts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn req(
        kind: JointProfile,
        wp: Vec<Vec<f64>>,
        times: Option<Vec<f64>>,
        dt: f64,
    ) -> JointPlanRequest {
        JointPlanRequest::new(kind, wp, times, dt)
    }

    fn field(e: Error) -> String {
        match e {
            Error::InvalidInput { field, .. } => field,
            other => panic!("expected InvalidInput, got {other:?}"),
        }
    }

    #[test]
    fn sample_times_hit_both_ends() {
        let t = sample_times(1.0, 2.0, 0.25).unwrap();
        assert_eq!(t, vec![1.0, 1.25, 1.5, 1.75, 2.0]);
        let t = sample_times(0.0, 1.0, 0.3).unwrap();
        assert_eq!(t.len(), 5);
        assert_eq!(*t.last().unwrap(), 1.0);
        assert!((t[3] - 0.9).abs() < 1e-15);
        // 0.1 * 10 is not exactly 1.0 in binary: no near-duplicate sample
        let t = sample_times(0.0, 1.0, 0.1).unwrap();
        assert_eq!(t.len(), 11);
        assert_eq!(t[10], 1.0);
        assert_eq!(sample_times(0.0, 0.0, 0.1).unwrap(), vec![0.0]);
        let e = sample_times(0.0, 1.0, 1e-6).unwrap_err();
        match e {
            Error::InvalidInput { field, reason } => {
                assert_eq!(field, "dt");
                assert!(
                    reason.contains("1000001") && reason.contains("100000"),
                    "{reason}"
                );
            }
            _ => panic!(),
        }
        assert_eq!(sample_times(0.0, 99.999, 1e-3).unwrap().len(), MAX_SAMPLES);
        assert!(sample_times(0.0, 100.0, 1e-3).is_err());
    }

    #[test]
    fn cubic_closed_form() {
        // q(t) = q0 + 3Δ(t/T)² − 2Δ(t/T)³ for zero boundary velocities
        let r = req(
            JointProfile::Cubic,
            vec![vec![1.0, -2.0], vec![3.0, 4.0]],
            Some(vec![0.0, 2.0]),
            0.1,
        );
        let tr = plan_joints(&r).unwrap();
        assert_eq!(tr.t.len(), 21);
        for (k, t) in tr.t.iter().enumerate() {
            let s = t / 2.0;
            for (j, (q0, d)) in [(1.0, 2.0), (-2.0, 6.0)].iter().enumerate() {
                let p = q0 + d * (3.0 * s * s - 2.0 * s * s * s);
                let v = d * (6.0 * s - 6.0 * s * s) / 2.0;
                let a = d * (6.0 - 12.0 * s) / 4.0;
                assert!((tr.positions[k][j] - p).abs() < 1e-12);
                assert!((tr.velocities[k][j] - v).abs() < 1e-12);
                assert!((tr.accelerations[k][j] - a).abs() < 1e-12);
            }
        }
        assert_eq!(tr.positions[20], vec![3.0, 4.0]);
        assert_eq!(tr.velocities[0], vec![0.0, 0.0]);
    }

    #[test]
    fn cubic_with_velocities_meets_boundaries_and_vias() {
        let mut r = req(
            JointProfile::Cubic,
            vec![vec![0.0], vec![1.0], vec![-0.5]],
            Some(vec![0.0, 0.7, 2.0]),
            0.05,
        );
        r.velocities = Some(vec![vec![0.3], vec![0.5], vec![-0.2]]);
        let tr = plan_joints(&r).unwrap();
        let k_via = tr.t.iter().position(|t| (*t - 0.7).abs() < 1e-12).unwrap();
        assert!((tr.positions[k_via][0] - 1.0).abs() < 1e-12);
        assert!((tr.velocities[k_via][0] - 0.5).abs() < 1e-12);
        assert!((tr.velocities[0][0] - 0.3).abs() < 1e-15);
        let last = tr.t.len() - 1;
        assert!((tr.positions[last][0] + 0.5).abs() < 1e-12);
        assert!((tr.velocities[last][0] + 0.2).abs() < 1e-12);
    }

    #[test]
    fn quintic_meets_all_boundary_conditions() {
        let mut r = req(
            JointProfile::Quintic,
            vec![vec![0.2], vec![1.7]],
            Some(vec![0.5, 1.75]),
            0.01,
        );
        r.velocities = Some(vec![vec![0.4], vec![-0.3]]);
        r.accelerations = Some(vec![vec![1.0], vec![-2.0]]);
        let tr = plan_joints(&r).unwrap();
        let last = tr.t.len() - 1;
        assert_eq!(tr.t[0], 0.5);
        assert_eq!(tr.t[last], 1.75);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-10;
        assert!(close(tr.positions[0][0], 0.2) && close(tr.positions[last][0], 1.7));
        assert!(close(tr.velocities[0][0], 0.4) && close(tr.velocities[last][0], -0.3));
        assert!(close(tr.accelerations[0][0], 1.0) && close(tr.accelerations[last][0], -2.0));
        // velocity is the derivative of position (central differences)
        for k in 1..last - 1 {
            let fd = (tr.positions[k + 1][0] - tr.positions[k - 1][0]) / 0.02;
            assert!((fd - tr.velocities[k][0]).abs() < 1e-3);
        }
    }

    #[test]
    fn quintic_rest_to_rest_closed_form() {
        // q = q0 + Δ(10s³ − 15s⁴ + 6s⁵)
        let r = req(
            JointProfile::Quintic,
            vec![vec![1.0], vec![0.0]],
            Some(vec![0.0, 3.0]),
            0.1,
        );
        let tr = plan_joints(&r).unwrap();
        for (k, t) in tr.t.iter().enumerate() {
            let s = t / 3.0;
            let p = 1.0 - (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5));
            assert!((tr.positions[k][0] - p).abs() < 1e-12);
        }
    }

    fn trap(wp: Vec<Vec<f64>>, v: Vec<f64>, a: Vec<f64>, dt: f64) -> JointTrajectory {
        let mut r = req(JointProfile::Trapezoidal, wp, None, dt);
        r.max_velocity = Some(v);
        r.max_acceleration = Some(a);
        plan_joints(&r).unwrap()
    }

    #[test]
    fn trapezoid_least_time_and_synchronised() {
        // joint 0: D = 2, V = 1, A = 2 → trapezoid, T = 2/1 + 1/2 = 2.5 s
        // joint 1: D = 0.18, V = 1, A = 2 → triangle alone would be 0.6 s
        let tr = trap(
            vec![vec![0.0, 0.0], vec![2.0, -0.18]],
            vec![1.0, 1.0],
            vec![2.0, 2.0],
            0.001,
        );
        let last = tr.t.len() - 1;
        assert!((tr.t[last] - 2.5).abs() < 1e-12);
        assert_eq!(tr.positions[last], vec![2.0, -0.18]);
        let vpeak0 = tr.velocities.iter().map(|v| v[0].abs()).fold(0.0, f64::max);
        assert!(
            (vpeak0 - 1.0).abs() < 1e-12,
            "the slowest joint cruises at its limit"
        );
        for k in 0..=last {
            for j in 0..2 {
                assert!(tr.velocities[k][j].abs() <= 1.0 + 1e-12);
                assert!(tr.accelerations[k][j].abs() <= 2.0 + 1e-12);
            }
        }
        assert!(tr.velocities[last].iter().all(|v| v.abs() < 1e-12));
        assert!(tr.velocities[0].iter().all(|v| *v == 0.0));
        // joint 1 moves during the whole time, monotonically
        assert!(tr.positions.windows(2).all(|w| w[1][1] <= w[0][1] + 1e-15));
    }

    #[test]
    fn trapezoid_triangular_case() {
        // D = 0.18, V = 1, A = 2: V²/A = 0.5 > D → triangle, T = 2√(0.09) = 0.6 s,
        // peak speed √(D A) = 0.6
        let tr = trap(vec![vec![0.5], vec![0.68]], vec![1.0], vec![2.0], 0.0001);
        let last = tr.t.len() - 1;
        assert!((tr.t[last] - 0.6).abs() < 1e-12);
        let vpeak = tr.velocities.iter().map(|v| v[0]).fold(0.0, f64::max);
        assert!((vpeak - 0.6).abs() < 1e-3);
        assert!(tr
            .accelerations
            .iter()
            .all(|a| (a[0].abs() - 2.0).abs() < 1e-12));
        assert!((tr.positions[last][0] - 0.68).abs() < 1e-12);
    }

    #[test]
    fn trapezoid_multi_waypoint_rests_at_each() {
        let tr = trap(
            vec![vec![0.0], vec![1.0], vec![1.0], vec![0.0]],
            vec![1.0],
            vec![1.0],
            0.01,
        );
        // each move: D = 1 = V²/A → T = 2 s; the repeated waypoint adds no time
        let last = tr.t.len() - 1;
        assert!((tr.t[last] - 4.0).abs() < 1e-12);
        let mid = tr.t.iter().position(|t| (*t - 2.0).abs() < 1e-9).unwrap();
        assert!((tr.positions[mid][0] - 1.0).abs() < 1e-12);
        assert!(tr.velocities[mid][0].abs() < 1e-12);
    }

    #[test]
    fn spline_is_c2_and_interpolates() {
        let times = vec![0.0, 0.5, 1.2, 2.0, 3.0];
        let wp = vec![vec![0.0], vec![1.0], vec![0.2], vec![0.8], vec![-0.4]];
        let mut r = req(JointProfile::Spline, wp.clone(), Some(times.clone()), 0.1);
        r.velocities = Some(vec![vec![0.5], vec![-1.0]]);
        let tr = plan_joints(&r).unwrap();
        for (i, ti) in times.iter().enumerate() {
            let k = tr.t.iter().position(|t| (t - ti).abs() < 1e-9).unwrap();
            assert!((tr.positions[k][0] - wp[i][0]).abs() < 1e-12);
        }
        assert!((tr.velocities[0][0] - 0.5).abs() < 1e-12);
        assert!((tr.velocities[tr.t.len() - 1][0] + 1.0).abs() < 1e-12);
        // continuity at the interior knots: evaluate the pieces on both sides
        let pieces = clamped_spline(&times, &[0.0, 1.0, 0.2, 0.8, -0.4], 0.5, -1.0);
        for i in 1..pieces.len() {
            let left = pieces[i - 1].eval(times[i]);
            let right = pieces[i].eval(times[i]);
            assert!((left.0 - right.0).abs() < 1e-12);
            assert!(
                (left.1 - right.1).abs() < 1e-12,
                "velocity jump at knot {i}"
            );
            assert!(
                (left.2 - right.2).abs() < 1e-10,
                "acceleration jump at knot {i}"
            );
        }
    }

    #[test]
    fn spline_through_a_line_is_the_line() {
        // points on a straight line with matching end slopes: the spline is that line
        let times = vec![0.0, 1.0, 1.5, 4.0];
        let wp: Vec<Vec<f64>> = times.iter().map(|t| vec![2.0 * t - 1.0]).collect();
        let mut r = req(JointProfile::Spline, wp, Some(times), 0.1);
        r.velocities = Some(vec![vec![2.0], vec![2.0]]);
        let tr = plan_joints(&r).unwrap();
        for (k, t) in tr.t.iter().enumerate() {
            assert!((tr.positions[k][0] - (2.0 * t - 1.0)).abs() < 1e-12);
            assert!(tr.accelerations[k][0].abs() < 1e-12);
        }
    }

    #[test]
    fn errors_name_the_field() {
        let ok = || {
            req(
                JointProfile::Cubic,
                vec![vec![0.0, 0.0], vec![1.0, 1.0]],
                Some(vec![0.0, 1.0]),
                0.1,
            )
        };
        assert!(plan_joints(&ok()).is_ok());
        let mut r = ok();
        r.waypoints.pop();
        assert_eq!(field(plan_joints(&r).unwrap_err()), "waypoints");
        let mut r = ok();
        r.waypoints[1].push(2.0);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "waypoints[1]");
        let mut r = ok();
        r.waypoints[1][0] = f64::NAN;
        assert_eq!(field(plan_joints(&r).unwrap_err()), "waypoints[1][0]");
        let mut r = ok();
        r.times = Some(vec![1.0, 1.0]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "times[1]");
        let mut r = ok();
        r.times = Some(vec![0.0]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "times");
        let mut r = ok();
        r.times = None;
        assert_eq!(field(plan_joints(&r).unwrap_err()), "times");
        let mut r = ok();
        r.dt = 0.0;
        assert_eq!(field(plan_joints(&r).unwrap_err()), "dt");
        let mut r = ok();
        r.dt = 1e-9;
        assert_eq!(field(plan_joints(&r).unwrap_err()), "dt");
        let mut r = ok();
        r.velocities = Some(vec![vec![0.0, 0.0]]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "velocities");
        let mut r = ok();
        r.velocities = Some(vec![vec![0.0, 0.0], vec![0.0, f64::INFINITY]]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "velocities[1][1]");
        let mut r = ok();
        r.kind = JointProfile::Trapezoidal;
        r.times = None;
        r.max_velocity = Some(vec![1.0, 0.0]);
        r.max_acceleration = Some(vec![1.0, 1.0]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "max_velocity[1]");
        r.max_velocity = Some(vec![1.0, 1.0]);
        r.max_acceleration = None;
        assert_eq!(field(plan_joints(&r).unwrap_err()), "max_acceleration");
        r.max_acceleration = Some(vec![-1.0, 1.0]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "max_acceleration[0]");
        r.max_acceleration = Some(vec![1.0, 1.0]);
        assert!(plan_joints(&r).is_ok());
        r.times = Some(vec![0.0, 1.0]);
        assert_eq!(field(plan_joints(&r).unwrap_err()), "times");
    }

    proptest! {
        #[test]
        fn trapezoid_never_exceeds_limits(
            wp in proptest::collection::vec(proptest::collection::vec(-3.0..3.0f64, 3), 2..5),
            v in proptest::collection::vec(0.1..3.0f64, 3),
            a in proptest::collection::vec(0.1..5.0f64, 3),
        ) {
            let mut r = req(JointProfile::Trapezoidal, wp.clone(), None, 0.01);
            r.max_velocity = Some(v.clone());
            r.max_acceleration = Some(a.clone());
            let tr = plan_joints(&r).unwrap();
            for k in 0..tr.t.len() {
                for j in 0..3 {
                    prop_assert!(tr.velocities[k][j].abs() <= v[j] * (1.0 + 1e-12));
                    prop_assert!(tr.accelerations[k][j].abs() <= a[j] * (1.0 + 1e-12));
                }
            }
            let last = tr.t.len() - 1;
            for (p, w) in tr.positions[last].iter().zip(&wp[wp.len() - 1]) {
                prop_assert!((p - w).abs() < 1e-9);
            }
            // total time is the sum of the per-segment least times
            let expected: f64 = wp.windows(2).map(|s| (0..3)
                .map(|j| min_time((s[1][j] - s[0][j]).abs(), v[j], a[j])).fold(0.0, f64::max)).sum();
            prop_assert!((tr.t[last] - expected).abs() < 1e-9);
        }

        #[test]
        fn spline_velocity_matches_position_derivative(
            ys in proptest::collection::vec(-2.0..2.0f64, 3..7),
            v0 in -1.0..1.0f64, v1 in -1.0..1.0f64,
        ) {
            let times: Vec<f64> = (0..ys.len()).map(|i| i as f64 * 0.7 + (i as f64).sqrt() * 0.1).collect();
            let pieces = clamped_spline(&times, &ys, v0, v1);
            for (i, p) in pieces.iter().enumerate() {
                prop_assert!((p.eval(times[i + 1]).0 - ys[i + 1]).abs() < 1e-9);
                let tm = 0.5 * (times[i] + times[i + 1]);
                let h = 1e-6;
                let fd = (p.eval(tm + h).0 - p.eval(tm - h).0) / (2.0 * h);
                prop_assert!((fd - p.eval(tm).1).abs() < 1e-6);
            }
            for i in 1..pieces.len() {
                let (l, r) = (pieces[i - 1].eval(times[i]), pieces[i].eval(times[i]));
                prop_assert!((l.1 - r.1).abs() < 1e-9 && (l.2 - r.2).abs() < 1e-8);
            }
        }
    }
}
