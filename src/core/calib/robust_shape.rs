//! Method 1 without a noise model, from joint readings: which shape the
//! noise has, and a classification that holds for either.
//!
//! Without a noise model [`robust_fit`] judges every
//! pair against one per-axis σ̂ for all pairs (*isotropic*). A touch
//! recorded as joint readings is not noisy alike in every direction,
//! though: joint noise reaches the point through the arm, `J_p Σ_θ J_pᵀ`,
//! whose per-axis σ ranges over 3.5 times between the points and
//! directions of the thesis grid. One σ̂ then sits above the noise of the
//! quiet points and below that of the noisy ones; on clean data it flagged
//! a noisy point in 4 of 2 000 datasets where its family-wise level is
//! 10⁻⁵ (docs/results.md). The session knows the joints' noise *shape*
//! without knowing its size: with one unknown σ for every joint, pair i's
//! residual `λ_i − T c_i` has covariance `σ² G_i`, `G_i = G_λi + R G_ci
//! Rᵀ`, `G = J_p J_pᵀ` at each reading (zero for a grid point known
//! exactly). Whitened by `G_i` the same F-test applies (*joint shape*,
//! [`WeightedPairs`] without a threshold, the
//! weighted fit in the loop).
//!
//! Which of the two is right the session cannot know either: a probe's
//! touch error or the grid's own is alike in every direction even when
//! the pose is read from the joints, and then the joint shape is the
//! wrong one (a point where `G` is thin in one direction is judged by a σ
//! far below its noise there). So:
//!
//! 1. the isotropic classification runs as before;
//! 2. on its inliers S, the log-likelihood ratio of the two structures,
//!    each at its own maximum-likelihood fit on S (least squares; the
//!    weighted fit in the shape) with σ² profiled out,
//!    `Λ = ℓ_shape − ℓ_iso`, `ℓ = −(3m/2) ln Σ_S e_iᵀ Σ_i⁻¹ e_i − ½ Σ_S ln
//!    det Σ_i` (each `Σ_i` scaled so that its mean per-axis variance over
//!    the pairs is 1; evaluated at the least-squares fit, the shape lost
//!    to residuals the wrong fit leaves along its thin directions);
//! 3. where the data decide (`|Λ| > ln` [`DECISIVE`], a likelihood ratio
//!    of 1 000), the structure they favour classifies alone; where they do
//!    not, a point is an outlier only if **both** classifications call it
//!    one (the one in the shape started from that weighted fit,
//!    [`robust_fit_from`]). So a clean point is
//!    flagged only if it is out in the structure the data favour, or in
//!    both, while an outlier gross in both is found by both.
//!
//! Measured (`rates` below, `RECAL_SHAPE_TRIALS=2000`; 18 random
//! configurations of the Zebra Zero over ±1.2 rad per joint): on 2 000
//! clean scenes with 1 mrad of joint noise one σ̂ flagged a point in 24,
//! the joint shape alone and this in none (the data decided for the
//! shape in 1 963); with 0.3 mm alike in every direction instead, one σ̂
//! in none, the shape alone in 518, this in none (decided isotropic in
//! 1 872). With 7 of the 18 pairs 15–30 mm off, this returned the outlier
//! set exactly in all 4 000 scenes (one σ̂ missed it in 4, the shape
//! alone in 127). On the thesis grid (clean, 2 000 trials of
//! `recal simulate`) the data decided for the shape in 659–664 of the
//! datasets, for one σ in 0–1 and for neither in the rest.
//!
//! The fit returned is the session's least squares on the inliers, as
//! always; outliers' residuals are mm against it. `scale`, `critical` and
//! `threshold` are those of the classification that decided (the
//! isotropic one when both did: every outlier passed its cut); with the
//! joint shape alone, σ̂ is mm per axis for an average pair and the
//! threshold the cut along the noisiest direction of the noisiest pair.

use nalgebra::{Matrix3, Vector3};

use super::weighted::{self, WeightedOptions, WeightedPair};
use super::{
    robust_fit, robust_fit_from, Outlier, PointPairs, RobustFit, RobustOptions, WeightedPairs,
};
use crate::core::error::Result;
use crate::core::pose::Pose;

/// The likelihood ratio past which the data decide between the isotropic
/// structure and the joint shape.
pub const DECISIVE: f64 = 1000.0;

/// Isotropic part added to the joint shape (in units of the mean per-axis
/// variance): a reading at a singular configuration, or a grid point
/// known exactly with a reading whose `J_p J_pᵀ` is singular, would
/// otherwise have a singular covariance.
pub const SHAPE_FLOOR: f64 = 1e-3;

/// Which noise structure classified.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Structure {
    /// One σ in every direction of every pair.
    Isotropic,
    /// The joint readings' shape `J_p J_pᵀ` with one σ for every joint.
    JointShape,
    /// Neither decided: outliers in both.
    Both,
}

/// A robust fit of method 1 from joint readings without a noise model.
#[derive(Debug, Clone)]
pub struct ShapedFit {
    /// The classification and least squares on its inliers.
    pub fit: RobustFit<Pose>,
    /// The structure that classified.
    pub structure: Structure,
    /// `Λ = ℓ_shape − ℓ_iso` on the isotropic classification's inliers;
    /// `None` without shapes (every pair known exactly or not from joints).
    pub log_likelihood_ratio: Option<f64>,
    /// With [`Structure::JointShape`] or [`Structure::Both`]: per outlier
    /// (by index), its studentised prediction error in the joint shape
    /// (σ̂ units), where that classification has one.
    pub shape_studentized: Vec<(usize, f64)>,
}

/// The pairs with covariances `G_λ / ḡ + f I` (original side) and
/// `G_c / ḡ` (current side), `ḡ` the shapes' mean per-axis variance and
/// `f` = [`SHAPE_FLOOR`]; `None` when every shape is zero.
pub fn normalized(shapes: &[WeightedPair]) -> Option<Vec<WeightedPair>> {
    let g = mean_axis_variance(shapes);
    (g > 0.0).then(|| {
        shapes
            .iter()
            .map(|p| WeightedPair {
                original: p.original,
                original_cov: p.original_cov / g + Matrix3::identity() * SHAPE_FLOOR,
                current: p.current,
                current_cov: p.current_cov / g,
            })
            .collect()
    })
}

/// Mean per-axis variance of the shapes, `Σ tr(G_λi + G_ci) / 3n`.
fn mean_axis_variance(shapes: &[WeightedPair]) -> f64 {
    if shapes.is_empty() {
        return 0.0;
    }
    let total: f64 = shapes
        .iter()
        .map(|p| (p.original_cov + p.current_cov).trace())
        .sum();
    total / (3.0 * shapes.len() as f64)
}

/// `ℓ` of the residual vectors of the pairs `set` against
/// `base_from_current`, each pair's covariance `cov(pair)` (up to the common
/// σ², profiled out); `None` where one is not positive definite or every
/// residual is zero.
fn profile_likelihood(
    pairs: &[WeightedPair],
    set: &[usize],
    base_from_current: &Pose,
    cov: impl Fn(&WeightedPair) -> Matrix3<f64>,
) -> Option<f64> {
    let (mut quad, mut log_det) = (0.0, 0.0);
    for &i in set {
        let p = &pairs[i];
        let c = cov(p).cholesky()?;
        let e: Vector3<f64> = p.original - base_from_current.transform_point(&p.current);
        quad += c.solve(&e).dot(&e);
        log_det += 2.0 * c.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
    }
    let n = 3.0 * set.len() as f64;
    (quad > 0.0).then(|| -0.5 * n * quad.ln() - 0.5 * log_det)
}

/// `Λ = ℓ_shape − ℓ_iso` of the pairs `set`, each structure at its own
/// maximum-likelihood fit on them (`shape_fit` the weighted fit in the
/// shapes, `iso_fit` least squares), the shapes [`normalized`]; `None`
/// where it cannot be formed.
pub fn log_likelihood_ratio(
    normalized: &[WeightedPair],
    set: &[usize],
    shape_fit: &Pose,
    iso_fit: &Pose,
) -> Option<f64> {
    let r = shape_fit.rotation;
    let shape = profile_likelihood(normalized, set, shape_fit, |p| {
        p.original_cov + r * p.current_cov * r.transpose()
    })?;
    let iso = profile_likelihood(normalized, set, iso_fit, |_| Matrix3::identity())?;
    Some(shape - iso)
}

/// The robust fit of method 1 without a noise model when the pairs' noise
/// shapes are known (module doc): `shapes` holds each pair's points and
/// `G_λ`, `G_c` (mm², any common scale such as 1 rad² on every joint; zero
/// for a point known exactly), `least_squares` the ordinary fit on a
/// subset. `opts.threshold` is ignored (a given threshold needs no shape).
pub fn robust_fit_shaped<L>(
    shapes: &[WeightedPair],
    least_squares: L,
    opts: &RobustOptions,
) -> Result<ShapedFit>
where
    L: Fn(&[usize]) -> Result<Pose>,
{
    let original: Vec<_> = shapes.iter().map(|p| p.original).collect();
    let current: Vec<_> = shapes.iter().map(|p| p.current).collect();
    let opts = RobustOptions {
        threshold: None,
        ..*opts
    };
    let plain = robust_fit(
        &PointPairs {
            original: &original,
            current: &current,
            fit: &least_squares,
        },
        &opts,
    )?;
    let isotropic = |plain, lr| ShapedFit {
        fit: plain,
        structure: Structure::Isotropic,
        log_likelihood_ratio: lr,
        shape_studentized: Vec::new(),
    };
    let Some(pairs) = normalized(shapes) else {
        return Ok(isotropic(plain, None));
    };
    let weighted_fit = |idx: &[usize]| {
        let sub: Vec<_> = idx.iter().map(|&i| pairs[i]).collect();
        weighted::estimate_weighted(&sub, &WeightedOptions::default()).map(|e| e.base_from_current)
    };
    let Ok(start) = weighted_fit(&plain.inliers) else {
        return Ok(isotropic(plain, None));
    };
    let Some(lr) = log_likelihood_ratio(&pairs, &plain.inliers, &start, &plain.model) else {
        return Ok(isotropic(plain, None));
    };
    let decisive = DECISIVE.ln();
    if lr < -decisive {
        return Ok(isotropic(plain, Some(lr)));
    }
    // from the weighted fit on the first classification's inliers
    let mut shaped = robust_fit_from(
        &WeightedPairs::new(&pairs, &original, &current, weighted_fit),
        &opts,
        start,
    )?;
    shaped.samples_drawn = plain.samples_drawn;
    let shape_studentized: Vec<(usize, f64)> = shaped
        .outliers
        .iter()
        .filter_map(|o| o.studentized.map(|z| (o.index, z)))
        .collect();
    let (mut fit, structure) = if lr > decisive {
        let mut fit = shaped;
        // the cut in mm along the noisiest direction of the noisiest pair
        let r = fit.model.rotation;
        let worst = pairs
            .iter()
            .map(|p| {
                let cov = p.original_cov + r * p.current_cov * r.transpose();
                nalgebra::SymmetricEigen::new(cov)
                    .eigenvalues
                    .max()
                    .max(0.0)
                    .sqrt()
            })
            .fold(0.0, f64::max);
        if let (Some(s), Some(c)) = (fit.scale, fit.critical) {
            fit.threshold = (c * s * worst).max(opts.min_threshold);
        }
        (fit, Structure::JointShape)
    } else {
        // outliers in both structures; the isotropic one's account of them
        let mut fit = plain;
        let out = |o: &Outlier| shaped.outliers.iter().any(|s| s.index == o.index);
        fit.outliers.retain(out);
        fit.inliers = (0..shapes.len())
            .filter(|i| !fit.outliers.iter().any(|o| o.index == *i))
            .collect();
        (fit, Structure::Both)
    };
    fit.model = least_squares(&fit.inliers)?;
    for o in &mut fit.outliers {
        o.residual = (original[o.index] - fit.model.transform_point(&current[o.index])).norm();
    }
    Ok(ShapedFit {
        fit,
        structure,
        log_likelihood_ratio: Some(lr),
        shape_studentized,
    })
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3x6, Rotation3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    use super::*;
    use crate::core::calib::points;
    use crate::core::chain::{zebra_zero, Chain};

    const N: usize = 18;
    const SIGMA: f64 = 1e-3;

    fn base_from_current() -> Pose {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), -0.1);
        Pose::new(*r.matrix(), Vector3::new(120.0, -45.0, 30.0))
    }

    /// Joint readings of the grid of a seeded scene: N configurations.
    fn readings(rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        (0..N)
            .map(|_| (0..6).map(|_| rng.gen_range(-1.2..1.2)).collect())
            .collect()
    }

    fn position_jacobian(chain: &Chain, q: &[f64]) -> Matrix3x6<f64> {
        let (_, j) = chain.forward_and_jacobian(q).unwrap();
        j.fixed_view::<3, 6>(0, 0).into_owned()
    }

    /// The pairs of touches at `q + dq` (grid known exactly in E_b) and
    /// their shapes `J_p J_pᵀ` at 1 rad; `cartesian` displaces E_b points.
    fn scene(
        chain: &Chain,
        q: &[Vec<f64>],
        dq: &[Vec<f64>],
        cartesian: &[Vector3<f64>],
    ) -> Vec<WeightedPair> {
        let t = base_from_current();
        q.iter()
            .zip(dq)
            .zip(cartesian)
            .map(|((q, d), e)| {
                let truth = chain.forward(q).unwrap().translation;
                let read: Vec<f64> = q.iter().zip(d).map(|(a, b)| a + b).collect();
                let (current, cov) = weighted::point_covariance(chain, &read, &[1.0; 6]).unwrap();
                WeightedPair {
                    original: t.transform_point(&truth) + e,
                    original_cov: Matrix3::zeros(),
                    current,
                    current_cov: cov,
                }
            })
            .collect()
    }

    fn least_squares(pairs: &[WeightedPair]) -> impl Fn(&[usize]) -> Result<Pose> + '_ {
        move |idx: &[usize]| {
            let o: Vec<_> = idx.iter().map(|&i| pairs[i].original).collect();
            let c: Vec<_> = idx.iter().map(|&i| pairs[i].current).collect();
            points::estimate(&o, &c, &points::Options::default()).map(|e| e.base_from_current)
        }
    }

    fn plain(pairs: &[WeightedPair]) -> RobustFit<Pose> {
        let o: Vec<_> = pairs.iter().map(|p| p.original).collect();
        let c: Vec<_> = pairs.iter().map(|p| p.current).collect();
        robust_fit(
            &PointPairs {
                original: &o,
                current: &c,
                fit: least_squares(pairs),
            },
            &RobustOptions::default(),
        )
        .unwrap()
    }

    fn gaussian(rng: &mut ChaCha8Rng, n: usize, s: f64) -> Vec<f64> {
        (0..n)
            .map(|_| {
                let z: f64 = StandardNormal.sample(rng);
                s * z
            })
            .collect()
    }

    /// The joint direction of `q` that moves the point most (unit), and
    /// the Cartesian direction it moves it in.
    fn noisiest(chain: &Chain, q: &[f64]) -> (Vec<f64>, Vector3<f64>) {
        let svd = position_jacobian(chain, q).svd(true, true);
        let k = svd.singular_values.imax();
        let v_t = svd.v_t.unwrap();
        let u = svd.u.unwrap();
        (
            (0..6).map(|c| v_t[(k, c)]).collect(),
            u.column(k).into_owned(),
        )
    }

    /// The point of greatest reach, relative to the grid's mean per-axis
    /// noise: the one a single σ̂ for all points judges most harshly.
    fn noisiest_point(chain: &Chain, q: &[Vec<f64>]) -> usize {
        let top = |q: &[f64]| position_jacobian(chain, q).singular_values().max();
        (0..q.len())
            .max_by(|&a, &b| top(&q[a]).total_cmp(&top(&q[b])))
            .unwrap()
    }

    fn outlier_set(f: &RobustFit<Pose>) -> Vec<usize> {
        f.outliers.iter().map(|o| o.index).collect()
    }

    /// The shaped fit of clean `pairs`, checked to flag none and to be
    /// least squares on all of them.
    fn kept_whole(pairs: &[WeightedPair], seed: u64) -> ShapedFit {
        let s = robust_fit_shaped(pairs, least_squares(pairs), &RobustOptions::default()).unwrap();
        assert_eq!(
            outlier_set(&s.fit),
            Vec::<usize>::new(),
            "seed {seed}: {s:?}"
        );
        let all: Vec<usize> = (0..N).collect();
        let (dp, dr) = s.fit.model.distance(&least_squares(pairs)(&all).unwrap());
        assert!(dp < 1e-9 && dr < 1e-12, "seed {seed}: {dp} {dr}");
        s
    }

    #[test]
    fn a_clean_point_noisy_through_its_joints_is_kept() {
        // joint noise of 1 mrad on every reading; the point of greatest
        // reach moved 4σ along its noisiest joint direction (χ²₃ = 16 in
        // its own covariance: within the noise of 18 points)
        let chain = zebra_zero();
        let mut flagged_by_one_sigma = 0;
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let q = readings(&mut rng);
            let mut dq: Vec<Vec<f64>> = (0..N).map(|_| gaussian(&mut rng, 6, SIGMA)).collect();
            let k = noisiest_point(&chain, &q);
            dq[k] = noisiest(&chain, &q[k])
                .0
                .iter()
                .map(|v| v * 4.0 * SIGMA)
                .collect();
            let pairs = scene(&chain, &q, &dq, &[Vector3::zeros(); N]);
            if outlier_set(&plain(&pairs)).contains(&k) {
                flagged_by_one_sigma += 1;
            }
            let s = kept_whole(&pairs, seed);
            assert_ne!(s.structure, Structure::Isotropic, "seed {seed}");
        }
        // one σ̂ for every point flags it in most of these scenes
        assert!(flagged_by_one_sigma >= 10, "{flagged_by_one_sigma}");
    }

    #[test]
    fn noise_alike_in_every_direction_is_not_judged_by_the_joint_shape() {
        // exact readings, the grid's points off by 0.3 mm per axis (a
        // probe's touch); one point 4σ off along the direction its joints
        // move it least, where the joint shape alone sees almost no noise
        let chain = zebra_zero();
        let t = base_from_current();
        let mut flagged_by_the_shape = 0;
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(100 + seed);
            let q = readings(&mut rng);
            let mut e: Vec<Vector3<f64>> = (0..N)
                .map(|_| Vector3::from_iterator(gaussian(&mut rng, 3, 0.3)))
                .collect();
            let k = noisiest_point(&chain, &q);
            let svd = position_jacobian(&chain, &q[k]).svd(true, false);
            let thin = svd
                .u
                .unwrap()
                .column(svd.singular_values.imin())
                .into_owned();
            e[k] = t.transform_vector(&thin) * (4.0 * 0.3);
            let pairs = scene(&chain, &q, &vec![vec![0.0; 6]; N], &e);
            if !shape_alone(&pairs).outliers.is_empty() {
                flagged_by_the_shape += 1;
            }
            let s = kept_whole(&pairs, seed);
            assert_ne!(s.structure, Structure::JointShape, "seed {seed}");
        }
        assert!(flagged_by_the_shape >= 10, "{flagged_by_the_shape}");
    }

    #[test]
    fn gross_outliers_are_found_whichever_structure_judges() {
        let chain = zebra_zero();
        for (seed, joint_noise) in (0..12u64).map(|s| (s, s % 2 == 0)) {
            let mut rng = ChaCha8Rng::seed_from_u64(200 + seed);
            let q = readings(&mut rng);
            let (dq, mut e) = noise(&mut rng, joint_noise);
            // 40% of the points 15–30 mm off (over 30σ of any of them)
            let bad = move_some(&mut rng, &mut e, 7);
            let pairs = scene(&chain, &q, &dq, &e);
            let s = robust_fit_shaped(&pairs, least_squares(&pairs), &RobustOptions::default())
                .unwrap();
            assert_eq!(outlier_set(&s.fit), bad, "seed {seed}: {:?}", s.structure);
            let clean: Vec<usize> = (0..N).filter(|i| !bad.contains(i)).collect();
            let (dp, dr) = s
                .fit
                .model
                .distance(&least_squares(&pairs)(&clean).unwrap());
            assert!(dp < 1e-9 && dr < 1e-12, "seed {seed}: {dp} {dr}");
            for o in &s.fit.outliers {
                let r = (pairs[o.index].original
                    - s.fit.model.transform_point(&pairs[o.index].current))
                .norm();
                assert!((o.residual - r).abs() < 1e-9);
            }
        }
    }

    /// A scene's noise: Gaussian joint noise of [`SIGMA`] on every reading,
    /// or none there and 0.3 mm per axis on the grid's points.
    fn noise(rng: &mut ChaCha8Rng, joint_noise: bool) -> (Vec<Vec<f64>>, Vec<Vector3<f64>>) {
        if joint_noise {
            (
                (0..N).map(|_| gaussian(rng, 6, SIGMA)).collect(),
                vec![Vector3::zeros(); N],
            )
        } else {
            (
                vec![vec![0.0; 6]; N],
                (0..N)
                    .map(|_| Vector3::from_iterator(gaussian(rng, 3, 0.3)))
                    .collect(),
            )
        }
    }

    /// Moves `count` random points of `e` 15–30 mm in random directions;
    /// their indices, ascending.
    fn move_some(rng: &mut ChaCha8Rng, e: &mut [Vector3<f64>], count: usize) -> Vec<usize> {
        let mut bad: Vec<usize> = rand::seq::index::sample(rng, N, count).into_vec();
        bad.sort_unstable();
        for &i in &bad {
            let d = Vector3::from_iterator(gaussian(rng, 3, 1.0)).normalize();
            e[i] += d * rng.gen_range(15.0..30.0);
        }
        bad
    }

    /// The shape-alone classification (for comparison).
    fn shape_alone(pairs: &[WeightedPair]) -> RobustFit<Pose> {
        let o: Vec<_> = pairs.iter().map(|p| p.original).collect();
        let c: Vec<_> = pairs.iter().map(|p| p.current).collect();
        let shaped_pairs = normalized(pairs).unwrap();
        let weighted_fit = |idx: &[usize]| {
            let sub: Vec<_> = idx.iter().map(|&i| shaped_pairs[i]).collect();
            weighted::estimate_weighted(&sub, &WeightedOptions::default())
                .map(|e| e.base_from_current)
        };
        robust_fit(
            &WeightedPairs::new(&shaped_pairs, &o, &c, weighted_fit),
            &RobustOptions::default(),
        )
        .unwrap()
    }

    /// `RECAL_SHAPE_TRIALS=K cargo test --release --lib shape::tests::rates
    /// -- --nocapture`: over K clean scenes of 18 random configurations
    /// with joint noise (1 mrad) and K with noise alike in every direction
    /// (0.3 mm), and as many with 7 of the 18 pairs moved 15–30 mm, in how
    /// many each classification (one σ̂, the joint shape alone, both as
    /// shipped) does not return the outlier set exactly. Measures only;
    /// skipped without it.
    #[test]
    fn rates() {
        let Some(k) = std::env::var("RECAL_SHAPE_TRIALS")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
        else {
            return;
        };
        let chain = zebra_zero();
        for (joint_noise, outliers) in [(true, 0), (false, 0), (true, 7), (false, 7)] {
            let (mut one, mut alone, mut both) = (0, 0, 0);
            let mut structures = [0; 3];
            for seed in 0..k {
                let mut rng = ChaCha8Rng::seed_from_u64(10_000 + seed);
                let q = readings(&mut rng);
                let (dq, mut e) = noise(&mut rng, joint_noise);
                let bad = move_some(&mut rng, &mut e, outliers);
                let pairs = scene(&chain, &q, &dq, &e);
                // a dataset whose outlier set is not exactly `bad`
                let wrong = |f: &RobustFit<Pose>| usize::from(outlier_set(f) != bad);
                one += wrong(&plain(&pairs));
                alone += wrong(&shape_alone(&pairs));
                let s = robust_fit_shaped(&pairs, least_squares(&pairs), &RobustOptions::default())
                    .unwrap();
                both += wrong(&s.fit);
                structures[s.structure as usize] += 1;
            }
            eprintln!(
                "{} noise, {k} scenes with {outliers} of {N} moved 15–30 mm: outlier set not exact with one σ̂ {one}, the joint shape alone {alone}, as shipped {both} (decided isotropic / joint shape / both: {structures:?})",
                if joint_noise { "joint" } else { "isotropic" }
            );
        }
    }

    #[test]
    fn without_shapes_it_is_the_plain_classification() {
        let chain = zebra_zero();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let q = readings(&mut rng);
        let mut e: Vec<Vector3<f64>> = (0..N)
            .map(|_| Vector3::from_iterator(gaussian(&mut rng, 3, 0.3)))
            .collect();
        e[3] += Vector3::new(0.0, 12.0, -5.0);
        let mut pairs = scene(&chain, &q, &vec![vec![0.0; 6]; N], &e);
        for p in &mut pairs {
            p.current_cov = Matrix3::zeros();
        }
        let s =
            robust_fit_shaped(&pairs, least_squares(&pairs), &RobustOptions::default()).unwrap();
        let p = plain(&pairs);
        assert_eq!(s.structure, Structure::Isotropic);
        assert_eq!(s.log_likelihood_ratio, None);
        assert_eq!(s.fit.outliers, p.outliers);
        assert_eq!(outlier_set(&p), vec![3]);
        assert_eq!(s.fit.model.distance(&p.model), (0.0, 0.0));
    }

    #[test]
    fn normalized_shapes_have_a_mean_per_axis_variance_of_one() {
        let chain = zebra_zero();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let q = readings(&mut rng);
        let pairs = scene(&chain, &q, &vec![vec![0.0; 6]; N], &[Vector3::zeros(); N]);
        let n = normalized(&pairs).unwrap();
        let mean = n
            .iter()
            .map(|p| (p.original_cov + p.current_cov).trace() / 3.0 - SHAPE_FLOOR)
            .sum::<f64>()
            / N as f64;
        assert!((mean - 1.0).abs() < 1e-12, "{mean}");
        // the shape itself is kept: each pair's covariance a multiple of its own
        let k = n[0].current_cov[(0, 0)] / pairs[0].current_cov[(0, 0)];
        assert!(
            (n[0].current_cov - pairs[0].current_cov * k).norm()
                < 1e-12 * k * pairs[0].current_cov.norm()
        );
    }
}
