//! The model check of a robot or tool calibration made with a declared
//! instrument noise (API v1.2 "Model check"), on the shared test of
//! [`model_check::check`]: χ² of the whitened residuals `r̃ = r / σ` (σ the
//! declared noise of each coordinate, mm) on `dof = m − p` degrees of
//! freedom, its upper-tail p-value, and the pattern of a failing fit by
//! score tests of candidate structures.
//!
//! # Pose-dependent residuals
//!
//! A kinematic error the model does not hold moves the tool as a function
//! of the configuration. The candidates are, for every joint j, a reading
//! error `δq_j = c₀ + c₁ q_j + c₂ sin q_j + c₃ cos q_j` (a zero error, a
//! gain error, a once-per-turn transmission error; for a prismatic joint
//! the first two): each term moves sample i by `f(q_ij) ∂m̂_i/∂q_j`
//! (the geometric Jacobian's linear part at the tool point), one whitened
//! column. One candidate per joint, and one of every joint together (an
//! error spread over the arm, such as compliance); the score test projects
//! out what the fitted parameters already produce (a zero error where the
//! offset is fitted), so only the rest counts. A significant candidate
//! that explains at least half of χ² names the pattern `pose-dependent`
//! and, when it is one joint's, that joint. For the tool point from
//! touches (method `tcp`) the candidates are the joints' zero errors alone
//! (`δq_j` constant), the classic cause of touches that disagree, since a
//! few touches leave little room for more.
//!
//! Units: mm and rad.

use nalgebra::{DMatrix, DVector, Matrix3xX, Matrix6xX};

use super::{Estimate, Sample};
use crate::core::calib::model_check::{self, Candidate, Evidence, ModelCheck, Pattern};
use crate::core::calib::tcp::TcpEstimate;
use crate::core::chain::{Chain, JointKind};
use crate::core::error::{Error, Result};
use crate::core::pose::Pose;

/// `f(q)` of the reading-error terms of one joint (module doc).
fn reading_terms(kind: JointKind, q: f64) -> Vec<f64> {
    match kind {
        JointKind::Revolute => vec![1.0, q, q.sin(), q.cos()],
        JointKind::Prismatic => vec![1.0, q],
    }
}

/// One candidate per joint from `columns[j]` (whitened, one row per scalar
/// residual), and one of every joint together.
fn joint_candidates(columns: Vec<DMatrix<f64>>, what: &str, cause: &str) -> Vec<Candidate> {
    let m = columns.first().map_or(0, |c| c.nrows());
    let width: usize = columns.iter().map(|c| c.ncols()).sum();
    let mut all = DMatrix::zeros(m, width);
    let mut at = 0;
    for c in &columns {
        all.view_mut((0, at), (m, c.ncols())).copy_from(c);
        at += c.ncols();
    }
    let mut out: Vec<Candidate> = columns
        .into_iter()
        .enumerate()
        .map(|(j, c)| Candidate {
            pattern: Pattern::PoseDependent,
            evidence: Evidence::Columns {
                columns: c,
                nonnegative: false,
            },
            what: format!("{what} of joints[{j}]"),
            cause: format!(
                "The robot has a kinematic error the model does not hold, at joints[{j}]: {cause}"
            ),
        })
        .collect();
    out.push(Candidate {
        pattern: Pattern::PoseDependent,
        evidence: Evidence::Columns {
            columns: all,
            nonnegative: false,
        },
        what: format!("{what} of every joint together"),
        cause: format!("The robot has a kinematic error the model does not hold: {cause}"),
    });
    out
}

/// The model check of a robot calibration ([`super::estimate`]) made with
/// the instrument noise σ given: `samples` are the ones it fitted,
/// `significance` the p-value below which the fit fails (the session's
/// `min_model_p`). `None` when σ was not given (then χ² says nothing).
pub fn kinematic(
    estimate: &Estimate,
    samples: &[Sample],
    significance: f64,
) -> Result<Option<ModelCheck>> {
    if !estimate.sigma_given {
        return Ok(None);
    }
    let sigma = estimate.sigma;
    let robot = &estimate.robot;
    let layout = robot.identification_parameters();
    let cols: Vec<usize> = estimate
        .parameters
        .iter()
        .map(|p| {
            layout
                .iter()
                .position(|x| *x == p.parameter)
                .ok_or_else(|| {
                    Error::invalid(
                        "parameters",
                        format!("{} is not a parameter of the robot", p.name),
                    )
                })
        })
        .collect::<Result<_>>()?;
    let m = 3 * samples.len();
    let mut r = DVector::zeros(m);
    let mut fitted = DMatrix::zeros(m, cols.len());
    let kinds: Vec<JointKind> = robot.joints.iter().map(|j| j.kind).collect();
    let mut columns: Vec<DMatrix<f64>> = kinds
        .iter()
        .map(|k| DMatrix::zeros(m, reading_terms(*k, 0.0).len()))
        .collect();
    let mut jac = Matrix3xX::zeros(layout.len());
    let mut geometric = Matrix6xX::zeros(robot.dof());
    for (i, s) in samples.iter().enumerate() {
        robot.check_joints(&format!("samples[{i}].joints"), &s.joints)?;
        let predicted = robot.tool_position_and_identification_jacobian(&s.joints, &mut jac);
        r.rows_mut(3 * i, 3)
            .copy_from(&((predicted - s.position) / sigma));
        for (c, &k) in cols.iter().enumerate() {
            fitted
                .view_mut((3 * i, c), (3, 1))
                .copy_from(&(jac.column(k) / sigma));
        }
        robot.forward_and_jacobian_into(&s.joints, &mut geometric);
        for (j, k) in kinds.iter().enumerate() {
            let v = geometric.fixed_view::<3, 1>(0, j).into_owned();
            for (c, f) in reading_terms(*k, s.joints[j]).into_iter().enumerate() {
                columns[j]
                    .view_mut((3 * i, c), (3, 1))
                    .copy_from(&(v * (f / sigma)));
            }
        }
    }
    let candidates = joint_candidates(
        columns,
        "a zero, gain and once-per-turn reading error",
        "a joint's zero, gain or transmission error, compliance, or a parameter not refined; measure more configurations of that joint, or refine what is left at nominal",
    );
    model_check::check(&r, &fitted, &candidates, significance).map(Some)
}

/// The model check of a tool point from touches ([`crate::core::calib::tcp`])
/// made with the touch noise σ given: `chain` the session's robot (its
/// tool not applied), `touches` the joint vectors, `significance` as in
/// [`kinematic`]. `None` when σ was not given or the touches leave no
/// redundancy.
pub fn tcp(
    chain: &Chain,
    touches: &[Vec<f64>],
    estimate: &TcpEstimate,
    significance: f64,
) -> Result<Option<ModelCheck>> {
    if !estimate.sigma_given {
        return Ok(None);
    }
    let sigma = estimate.sigma;
    let m = 3 * touches.len();
    if m <= 6 {
        return Ok(None);
    }
    let at_tool = chain.with(
        chain.joints.clone(),
        chain.base_from_link0,
        Pose::new(nalgebra::Matrix3::identity(), estimate.tool_position),
    )?;
    let dof = chain.dof();
    let mut r = DVector::zeros(m);
    let mut fitted = DMatrix::zeros(m, 6);
    let mut columns: Vec<DMatrix<f64>> = (0..dof).map(|_| DMatrix::zeros(m, 1)).collect();
    let mut jac = Matrix6xX::zeros(dof);
    for (i, q) in touches.iter().enumerate() {
        chain.check_joints(&format!("samples[{i}].joints"), q)?;
        let tool = at_tool.forward_and_jacobian_into(q, &mut jac);
        r.rows_mut(3 * i, 3)
            .copy_from(&((tool.translation - estimate.point) / sigma));
        // d/d[p_t; P] of R_i p_t + o_i − P
        fitted
            .view_mut((3 * i, 0), (3, 3))
            .copy_from(&(tool.rotation / sigma));
        fitted
            .view_mut((3 * i, 3), (3, 3))
            .copy_from(&(-nalgebra::Matrix3::identity() / sigma));
        for (j, c) in columns.iter_mut().enumerate() {
            c.view_mut((3 * i, 0), (3, 1))
                .copy_from(&(jac.fixed_view::<3, 1>(0, j) / sigma));
        }
    }
    let candidates = joint_candidates(
        columns,
        "a zero error",
        "a joint's zero (offset) error makes touches in different orientations disagree; calibrate the robot (method kinematic) or its joint zeros first",
    );
    model_check::check(&r, &fitted, &candidates, significance).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::chain::tests::kinematic_vectors;
    use nalgebra::Vector3;

    /// The shared upper tail ([`model_check::ln_upper_gamma`]) against
    /// scipy's `chi2.sf` and `chi2.logsf` at the sizes robot calibration
    /// meets (`tests/data/kinematic/make_chi2.py`), from p ≈ 1 to p ≈
    /// 1e-300, at 1 to 100000 degrees of freedom.
    #[test]
    fn chi2_tail_matches_scipy() {
        let v = kinematic_vectors("chi2.json");
        let mut worst: f64 = 0.0;
        for c in v["cases"].as_array().unwrap() {
            let dof = c["dof"].as_u64().unwrap() as usize;
            let x = c["chi2"].as_f64().unwrap();
            let sf = c["sf"].as_f64().unwrap();
            let logsf = c["logsf"].as_f64().unwrap();
            let ours = model_check::ln_upper_gamma(dof as f64 / 2.0, x / 2.0).unwrap();
            // relative error of the probability: |Δ ln p|
            let err = (ours - logsf).abs();
            worst = worst.max(err);
            assert!(err < 1e-9, "dof {dof} χ² {x}: ln p {ours} vs scipy {logsf}");
            let p = model_check::chi2_sf(x, dof).unwrap();
            assert!(
                (p - sf).abs() <= 1e-9 * sf,
                "dof {dof} χ² {x}: {p:e} vs {sf:e}"
            );
        }
        println!("worst |Δ ln p| {worst:e}");
        assert_eq!(model_check::chi2_sf(0.0, 3).unwrap(), 1.0);
    }

    /// The true arm of the noisy vectors, in the instrument's frame, with
    /// a gain error `gain` on joint 1's reading; tracker positions of its
    /// 100 configurations with `noise` mm (seeded).
    fn tracker_data(gain: f64, noise: f64, seed: u64) -> (Chain, Vec<Sample>) {
        use crate::core::chain::tests::robot_of;
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let v = kinematic_vectors("kinematic_noisy.json");
        let nominal = robot_of(&v["nominal"]);
        let truth = robot_of(&v["truth"]);
        let rows: Vec<Vec<f64>> = v["instrument_from_base"]
            .as_array()
            .unwrap()
            .iter()
            .map(crate::core::test_support::floats)
            .collect();
        let base = Pose::new(
            nalgebra::Matrix3::from_fn(|i, k| rows[i][k]),
            Vector3::new(rows[0][3], rows[1][3], rows[2][3]),
        );
        let tool = crate::core::test_support::vec3(&v["true_tool"]);
        let truth = truth
            .with(
                truth.joints.clone(),
                base,
                Pose::new(nalgebra::Matrix3::identity(), tool),
            )
            .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let samples = v["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| {
                let q = crate::core::test_support::floats(&s["joints"]);
                let mut read = q.clone();
                read[1] = q[1] / (1.0 + gain);
                let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
                let e = Vector3::new(n(), n(), n()) * noise;
                Sample {
                    joints: read,
                    position: truth.forward(&q).unwrap().translation + e,
                }
            })
            .collect();
        (nominal, samples)
    }

    fn check_of(gain: f64, true_noise: f64, declared: f64, seed: u64) -> ModelCheck {
        let (nominal, samples) = tracker_data(gain, true_noise, seed);
        let refine = super::super::parse_refine(&nominal, &super::super::DEFAULT_REFINE).unwrap();
        let e = super::super::estimate(
            &nominal,
            &samples,
            &[],
            &refine,
            &super::super::Options {
                noise: Some(declared),
                max_iterations: 100,
            },
        )
        .unwrap();
        kinematic(&e, &samples, 1e-3).unwrap().unwrap()
    }

    /// Clean data at the declared noise pass (at most one of 20 draws
    /// below the 1e-3 level, as chance allows); a joint's gain error is
    /// named pose-dependent, with the joint; noise larger than declared
    /// fails without a pattern.
    #[test]
    fn kinematic_model_check_tells_a_kinematic_error_from_noise() {
        let mut failed = 0;
        for seed in 0..20 {
            let c = check_of(0.0, 0.02, 0.02, seed);
            assert_eq!(c.dof, 300 - 27);
            if c.p_value < 1e-3 {
                failed += 1;
            }
            if c.p_value >= 1e-3 {
                assert_eq!(c.pattern, Pattern::None, "{}", c.reason);
            }
        }
        assert!(failed <= 1, "{failed} of 20 clean draws failed");

        let c = check_of(2e-4, 0.02, 0.02, 7);
        println!("gain error: {}", c.reason);
        assert!(c.p_value < 1e-10, "{}", c.reason);
        assert_eq!(c.pattern, Pattern::PoseDependent, "{}", c.reason);
        assert!(c.reason.contains("of joints[1]"), "{}", c.reason);

        let c = check_of(0.0, 0.02, 0.01, 7);
        println!("noise under-declared: {}", c.reason);
        assert!(c.p_value < 1e-10);
        assert_eq!(c.pattern, Pattern::None, "{}", c.reason);
        assert!(c.reason.contains("larger than declared"), "{}", c.reason);
    }

    /// Touches of a robot with a zero error on one joint, seen through the
    /// nominal model, are named pose-dependent; exact touches with the
    /// declared noise pass.
    #[test]
    fn tcp_model_check_names_a_joint_zero_error() {
        use crate::core::calib::tcp;
        use crate::core::chain::zebra_zero;
        use crate::core::motion::ik;
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let chain = zebra_zero();
        let tool = Vector3::new(10.0, -5.0, 80.0);
        let point = Vector3::new(300.0, 60.0, 150.0);
        let at_tool = chain
            .with(
                chain.joints.clone(),
                chain.base_from_link0,
                Pose::new(nalgebra::Matrix3::identity(), tool),
            )
            .unwrap();
        // orientations about two axes, the tool tip on the point moved by
        // an isotropic touch noise σ
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let sigma = 0.02;
        let mut touches = Vec::new();
        let mut seed = vec![0.2, 0.6, -0.6, 0.1, 0.8, 0.1];
        for k in 0..12 {
            let a = k as f64;
            let w = Vector3::new(
                0.35 * (a * 0.9).sin(),
                0.35 * (a * 1.7).cos(),
                0.3 * (a * 0.4).sin(),
            );
            let r = crate::core::rotation::exp_so3(&w)
                * crate::core::rotation::exp_so3(&Vector3::new(std::f64::consts::PI, 0.0, 0.0));
            let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
            let e = Vector3::new(n(), n(), n()) * sigma;
            let target = Pose::new(r, point + e);
            let q = ik::inverse(&at_tool, &target, &seed, &ik::IkOptions::default())
                .unwrap()
                .joints;
            seed = q.clone();
            touches.push(q);
        }
        // the readings, and with a zero error of 2 mrad on joint 4
        let noisy = |zero: f64, _rng: &mut rand_chacha::ChaCha8Rng| -> Vec<Vec<f64>> {
            touches
                .iter()
                .map(|q| {
                    let mut q = q.clone();
                    q[4] -= zero;
                    q
                })
                .collect()
        };
        let good = noisy(0.0, &mut rng);
        let e = tcp::estimate(&chain, &good, Some(sigma)).unwrap();
        let c = super::tcp(&chain, &good, &e, 1e-3).unwrap().unwrap();
        println!("clean touches: {}", c.reason);
        assert_eq!(c.dof, 3 * 12 - 6);
        assert_eq!(c.pattern, Pattern::None);
        let bad = noisy(2e-3, &mut rng);
        let e = tcp::estimate(&chain, &bad, Some(sigma)).unwrap();
        let c = super::tcp(&chain, &bad, &e, 1e-3).unwrap().unwrap();
        println!("joint zero error: {}", c.reason);
        assert!(c.p_value < 1e-6, "{}", c.reason);
        assert_eq!(c.pattern, Pattern::PoseDependent, "{}", c.reason);
        assert!(c.reason.contains("of joints[4]"), "{}", c.reason);
    }
}
