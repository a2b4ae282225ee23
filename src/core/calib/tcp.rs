//! The tool point from touches (SPEC §10 "TCP from touches", API v1.2
//! method `tcp`).
//!
//! The robot touches one fixed point P with its tool in N orientations.
//! With the flange pose of touch i in E_b, `(R_i, o_i)` (the model's base
//! applied, its own tool not: [`Chain::flange`]), the tool point p_t (in
//! the flange frame) satisfies `R_i p_t + o_i = P`, i.e.
//!
//! ```text
//! [R_i  −I] [p_t; P] = −o_i,     i = 1..N
//! ```
//!
//! a linear least-squares problem in six unknowns. Eliminating P (its
//! optimum is the mean of `R_i p_t + o_i`) leaves
//! `Σ ‖(R_i − R̄) p_t + (o_i − ō)‖²`, so p_t is determined exactly when the
//! stacked `C = [R_i − R̄]` (3N x 3) has rank 3: rotations about one axis
//! u only leave `C u = 0` (the tool point could slide along u). Rank test:
//! the singular values `s_1 ≥ s_2 ≥ s_3` of C, and
//! [`crate::core::Error::Degenerate`] when `s_3 ≤` [`ROTATION_RANK_TOLERANCE`]
//! `· s_1` (the orientations turn about the weakest axis less than a
//! thousandth as much as about the strongest, so the noise along it would
//! be amplified more than a thousandfold), with both numbers in the reason.
//!
//! Then `p_t = −(CᵀC)⁻¹ Cᵀ (o − ō)`, `P = mean(R_i p_t + o_i)`; the
//! residual of touch i is `‖R_i p_t + o_i − P‖` (mm); the covariance of
//! `[p_t; P]` is `σ² (AᵀA)⁻¹` with A the stacked `[R_i −I]` and σ² the
//! given noise variance or `Σ residual² / (3N − 6)`.

use nalgebra::{DMatrix, Matrix3, Matrix6, Vector3, Vector6};

use crate::core::chain::Chain;
use crate::core::error::{Error, Result};
use crate::core::pose::Pose;

/// The rank tolerance of the stacked rotation differences (module doc).
pub const ROTATION_RANK_TOLERANCE: f64 = 1e-3;

/// The tool point and the touched point, with their quality.
#[derive(Debug, Clone, PartialEq)]
pub struct TcpEstimate {
    /// p_t: the tool point in the flange frame (mm).
    pub tool_position: Vector3<f64>,
    /// P: the touched point in E_b (mm).
    pub point: Vector3<f64>,
    /// Covariance of `[p_t; P]` (mm²).
    pub covariance: Matrix6<f64>,
    /// Square roots of its diagonal: `[p_t; P]` (mm).
    pub std: [f64; 6],
    /// Per touch, `‖R_i p_t + o_i − P‖` (mm).
    pub residuals: Vec<f64>,
    pub residual_rms: f64,
    /// σ used for the covariance (mm) and whether it was given.
    pub sigma: f64,
    pub sigma_given: bool,
    /// `√(λ_max / λ_min)` of `AᵀA`.
    pub condition_number: f64,
    /// Singular values of the stacked `R_i − R̄`, descending.
    pub rotation_singular_values: [f64; 3],
}

/// Estimates the tool point from touches of one point: `touches[i]` the
/// joint vectors (field `samples[i].joints`), `noise` the std per
/// coordinate of a touch (mm) when known.
pub fn estimate(chain: &Chain, touches: &[Vec<f64>], noise: Option<f64>) -> Result<TcpEstimate> {
    let flanges = touches
        .iter()
        .enumerate()
        .map(|(i, q)| {
            chain.check_joints(&format!("samples[{i}].joints"), q)?;
            Ok(chain.flange_unchecked(q))
        })
        .collect::<Result<Vec<Pose>>>()?;
    estimate_from_flanges(&flanges, noise)
}

/// [`estimate`] from the flange poses `(R_i, o_i)` in E_b.
pub fn estimate_from_flanges(flanges: &[Pose], noise: Option<f64>) -> Result<TcpEstimate> {
    let n = flanges.len();
    if n < 3 {
        return Err(Error::too_few(
            format!("{n} touches: the tool point needs at least 3, in orientations about two axes"),
            n,
            3,
        ));
    }
    if let Some(s) = noise {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid("noise", "must be a finite number > 0 (mm)"));
        }
    }
    for (i, f) in flanges.iter().enumerate() {
        crate::core::pose::check_pose(&format!("samples[{i}]"), f)?;
    }
    let nf = n as f64;
    let r_mean = flanges.iter().map(|f| f.rotation).sum::<Matrix3<f64>>() / nf;
    let o_mean = flanges.iter().map(|f| f.translation).sum::<Vector3<f64>>() / nf;
    let mut c = DMatrix::zeros(3 * n, 3);
    let mut y = nalgebra::DVector::zeros(3 * n);
    for (i, f) in flanges.iter().enumerate() {
        c.view_mut((3 * i, 0), (3, 3))
            .copy_from(&(f.rotation - r_mean));
        y.rows_mut(3 * i, 3).copy_from(&(f.translation - o_mean));
    }
    let svd = c.clone().svd(false, false);
    let mut s: Vec<f64> = svd.singular_values.iter().copied().collect();
    s.sort_by(|a, b| b.total_cmp(a));
    let sv = [s[0], s[1], s[2]];
    if sv[2].is_nan() || sv[2] <= ROTATION_RANK_TOLERANCE * sv[0] {
        return Err(Error::degenerate(format!(
            "the touches' orientations do not span two independent rotation axes: the \
             stacked R_i − R̄ has singular values [{:.3e}, {:.3e}, {:.3e}], the smallest at \
             most {ROTATION_RANK_TOLERANCE} of the largest; touch the point again with the \
             tool turned about a second axis",
            sv[0], sv[1], sv[2]
        )));
    }
    let ctc = c.transpose() * &c;
    let cty = c.transpose() * &y;
    let ctc3 = Matrix3::from_fn(|a, b| ctc[(a, b)]);
    let cty3 = Vector3::new(cty[0], cty[1], cty[2]);
    let tool = -(ctc3
        .cholesky()
        .ok_or_else(|| Error::singular("CᵀC of the touches is not positive definite"))?
        .solve(&cty3));
    let predicted: Vec<Vector3<f64>> = flanges.iter().map(|f| f.transform_point(&tool)).collect();
    let point = predicted.iter().sum::<Vector3<f64>>() / nf;
    let residuals: Vec<f64> = predicted.iter().map(|p| (p - point).norm()).collect();
    let ss: f64 = residuals.iter().map(|r| r * r).sum();
    let residual_rms = (ss / nf).sqrt();
    // AᵀA of the stacked [R_i  −I]
    let mut ata = Matrix6::zeros();
    let sum_r = r_mean * nf;
    ata.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(Matrix3::identity() * nf));
    ata.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-sum_r.transpose()));
    ata.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-sum_r));
    ata.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(Matrix3::identity() * nf));
    let eig = ata.symmetric_eigenvalues();
    let condition_number = (eig.max() / eig.min()).sqrt();
    let inv = ata
        .cholesky()
        .ok_or_else(|| Error::singular("AᵀA of the touches is not positive definite"))?
        .inverse();
    let (sigma, sigma_given) = match noise {
        Some(s) => (s, true),
        None => ((ss / (3 * n - 6) as f64).sqrt(), false),
    };
    let covariance = inv * (sigma * sigma);
    let d = Vector6::from_iterator((0..6).map(|k| covariance[(k, k)].max(0.0).sqrt()));
    Ok(TcpEstimate {
        tool_position: tool,
        point,
        covariance,
        std: [d[0], d[1], d[2], d[3], d[4], d[5]],
        residuals,
        residual_rms,
        sigma,
        sigma_given,
        condition_number,
        rotation_singular_values: sv,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::chain::zebra_zero;
    use crate::core::rotation::exp_so3;
    use proptest::prelude::*;

    /// Flange poses that put `tool` on `point` with the given rotations.
    fn touching(
        rotations: &[Matrix3<f64>],
        tool: &Vector3<f64>,
        point: &Vector3<f64>,
    ) -> Vec<Pose> {
        rotations
            .iter()
            .map(|r| Pose::new(*r, point - r * tool))
            .collect()
    }

    proptest! {
        /// Exact touches in random orientations give back the tool point
        /// and the touched point; the residuals vanish.
        #[test]
        fn exact_touches_round_trip(
            ws in proptest::collection::vec(proptest::array::uniform3(-0.8..0.8f64), 4..10),
            tool in proptest::array::uniform3(-150.0..150.0f64),
            point in proptest::array::uniform3(-800.0..800.0f64),
        ) {
            let rots: Vec<_> = ws.iter().map(|w| exp_so3(&Vector3::from(*w))).collect();
            let (tool, point) = (Vector3::from(tool), Vector3::from(point));
            let f = touching(&rots, &tool, &point);
            match estimate_from_flanges(&f, None) {
                Ok(e) => {
                    prop_assert!((e.tool_position - tool).norm() < 1e-6);
                    prop_assert!((e.point - point).norm() < 1e-6);
                    prop_assert!(e.residual_rms < 1e-6);
                }
                Err(Error::Degenerate { .. }) => {
                    // only when the random orientations are nearly about one axis
                    let rm = rots.iter().sum::<Matrix3<f64>>() / rots.len() as f64;
                    let mut c = DMatrix::zeros(3 * rots.len(), 3);
                    for (i, r) in rots.iter().enumerate() {
                        c.view_mut((3 * i, 0), (3, 3)).copy_from(&(r - rm));
                    }
                    let s = c.svd(false, false).singular_values;
                    prop_assert!(s.min() <= ROTATION_RANK_TOLERANCE * s.max() * 1.0001);
                }
                Err(e) => prop_assert!(false, "{e}"),
            }
        }
    }

    #[test]
    fn one_axis_is_degenerate_two_are_not() {
        let tool = Vector3::new(3.0, -2.0, 120.0);
        let point = Vector3::new(400.0, 100.0, 50.0);
        let about_z: Vec<_> = (0..6)
            .map(|k| exp_so3(&Vector3::new(0.0, 0.0, 0.4 * k as f64)))
            .collect();
        let e = estimate_from_flanges(&touching(&about_z, &tool, &point), None).unwrap_err();
        match e {
            Error::Degenerate { reason, .. } => {
                assert!(reason.contains("two independent rotation axes"), "{reason}")
            }
            other => panic!("{other}"),
        }
        let mut two = about_z.clone();
        two.push(exp_so3(&Vector3::new(0.5, 0.0, 0.0)));
        let e = estimate_from_flanges(&touching(&two, &tool, &point), None).unwrap();
        assert!((e.tool_position - tool).norm() < 1e-9);
        // two touches are too few whatever the orientations
        assert!(matches!(
            estimate_from_flanges(&touching(&two[..2], &tool, &point), None),
            Err(Error::Degenerate {
                given: Some(2),
                needed: Some(3),
                ..
            })
        ));
    }

    /// Noisy touches by a robot: the reported std matches the scatter of
    /// repeated estimates, and the residuals are distances from P.
    #[test]
    fn covariance_matches_the_scatter() {
        let chain = zebra_zero();
        let base_q = [0.2, 0.6, 0.9, 0.0, 0.9, 0.0];
        let tool = Vector3::new(5.0, -4.0, 80.0);
        // orientations about several axes, the tool on one point
        let rots: Vec<Matrix3<f64>> = (0..8)
            .map(|k| {
                let a = k as f64 * 0.7;
                exp_so3(&Vector3::new(
                    0.5 * a.cos(),
                    0.5 * a.sin(),
                    0.3 * (k as f64 - 3.5) / 3.5,
                ))
            })
            .collect();
        let point = chain.forward(&base_q).unwrap().translation;
        let flanges = touching(&rots, &tool, &point);
        let sigma = 0.05;
        let mut rng_state = 12345u64;
        let mut gauss = || {
            // Box–Muller on a splitmix64 stream
            let mut next = || {
                rng_state = rng_state.wrapping_add(0x9E3779B97F4A7C15);
                let mut z = rng_state;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
                ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
            };
            let (u, v) = (next().max(1e-300), next());
            (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        };
        let trials = 400;
        let mut est = Vec::new();
        let mut reported = [0.0; 6];
        for _ in 0..trials {
            let f: Vec<Pose> = flanges
                .iter()
                .map(|f| {
                    let e = Vector3::new(gauss(), gauss(), gauss()) * sigma;
                    Pose::new(f.rotation, f.translation + e)
                })
                .collect();
            let e = estimate_from_flanges(&f, Some(sigma)).unwrap();
            for (r, s) in reported.iter_mut().zip(e.std) {
                *r += s / trials as f64;
            }
            let x = Vector6::new(
                e.tool_position.x,
                e.tool_position.y,
                e.tool_position.z,
                e.point.x,
                e.point.y,
                e.point.z,
            );
            let pred: Vec<Vector3<f64>> = f
                .iter()
                .map(|f| f.transform_point(&e.tool_position))
                .collect();
            for (p, r) in pred.iter().zip(&e.residuals) {
                assert!(((p - e.point).norm() - r).abs() < 1e-12);
            }
            est.push(x);
        }
        let mean = est.iter().sum::<Vector6<f64>>() / trials as f64;
        for k in 0..6 {
            let var =
                est.iter().map(|x| (x[k] - mean[k]).powi(2)).sum::<f64>() / (trials - 1) as f64;
            let ratio = var.sqrt() / reported[k];
            // 400 draws: the sample std is within ±15% at ~4σ
            assert!((0.85..1.15).contains(&ratio), "{k}: scatter/std {ratio}");
        }
        assert!((mean.fixed_rows::<3>(0) - tool).norm() < 0.05);
    }
}
