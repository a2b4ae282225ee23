//! Method 1, internal sensors (SPEC §4): the robot touches each grid point;
//! its joint readings in E_b and E_b1 (or a grid known in E_b) give point
//! pairs, fitted by [`points::estimate`] (least squares: the closed form,
//! then Gauss–Newton or Levenberg–Marquardt) or, with a noise model, by
//! maximum likelihood with the propagated covariances
//! ([`weighted::estimate_weighted`]). Advice is greedy D-optimal design
//! over candidate grid points ([`crate::session::advice`]).

use nalgebra::{Matrix3, Vector3};

use crate::core::calib::points;
use crate::core::calib::weighted::{self, WeightedPair};
use crate::core::pose::Pose;
use crate::session::advice::{self, Advice, AdviceRequest};
use crate::session::estimate::{
    classify_pairs, kept, pairs_for, pick, points_solver, run, weighted_pairs, Classification,
    EstimateOptions, Estimator, Fit, ModelCheck, Observations, RobustSettings,
};
use crate::session::{Error, Method, Pairs, Result, Sample, SessionSpec};

use super::MethodModule;

/// Method `internal`.
pub struct Internal;

impl MethodModule for Internal {
    fn name(&self) -> &'static str {
        "internal"
    }

    fn summary(&self) -> &'static str {
        "Internal sensors (SPEC §4): point pairs from joint readings or positions in E_b and E_b1"
    }

    fn check_options(&self, opts: &EstimateOptions) -> Result<()> {
        let _ = opts;
        Ok(())
    }

    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<crate::session::Estimated> {
        let obs = PairObservations::prepare(spec, samples, opts)?;
        run(Method::Internal, spec, samples, opts, &obs)
    }

    fn advises(&self) -> bool {
        true
    }

    fn advise(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        request: &AdviceRequest,
    ) -> Result<Advice> {
        advice::advise_points(spec, samples, request)
    }
}

/// The joint readings (rad) of a pair's original and current sample,
/// where the sample was read by joints.
type PairJoints = (Option<Vec<f64>>, Option<Vec<f64>>);

/// Method 1's pairs (λ_i in E_b, c_i in E_b1), with their covariances for
/// the weighted fit.
struct PairObservations<'o> {
    labels: Vec<i64>,
    original: Vec<Vector3<f64>>,
    current: Vec<Vector3<f64>>,
    weighted: Option<Vec<WeightedPair>>,
    /// Without a noise model, every point from joint readings (or the
    /// grid): each pair's noise shape `J_p J_pᵀ` at 1 rad on every joint,
    /// for the robust classification
    /// ([`crate::core::calib::robust::shape`]).
    shapes: Option<Vec<WeightedPair>>,
    /// The joint readings of each pair's original and current sample, if
    /// read by joints (for the model check's kinematic candidate).
    joints: Vec<PairJoints>,
    opts: &'o EstimateOptions,
}

impl<'o> PairObservations<'o> {
    fn prepare(
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &'o EstimateOptions,
    ) -> Result<PairObservations<'o>> {
        let pairs = pairs_for(spec, samples)?;
        let shapes =
            if opts.noise.is_none() && matches!(&opts.robust, Some(r) if r.threshold.is_none()) {
                noise_shapes(spec, &pairs)?
            } else {
                None
            };
        let weighted = match opts.estimator {
            Estimator::Weighted => {
                let noise = opts.noise.as_ref().ok_or_else(|| {
                    Error::invalid("noise", "the weighted estimator needs a noise model")
                })?;
                Some(weighted_pairs(spec, &pairs, noise)?)
            }
            Estimator::LeastSquares => None,
        };
        let keep = kept(&pairs.labels, &opts.exclude)?;
        if keep.is_empty() {
            return Err(Error::Core(crate::core::Error::degenerate(
                "every point is excluded",
            )));
        }
        let joints: Vec<_> = (0..pairs.labels.len())
            .map(|i| {
                (
                    pairs.original_sample[i]
                        .as_ref()
                        .and_then(|s| s.joints.clone()),
                    pairs.current_sample[i].joints.clone(),
                )
            })
            .collect();
        Ok(PairObservations {
            joints: pick(&joints, &keep),
            labels: pick(&pairs.labels, &keep),
            original: pick(&pairs.original, &keep),
            current: pick(&pairs.current, &keep),
            weighted: weighted.map(|w| pick(&w, &keep)),
            shapes: shapes.map(|w| pick(&w, &keep)),
            opts,
        })
    }
}

impl Observations for PairObservations<'_> {
    fn labels(&self) -> &[i64] {
        &self.labels
    }

    fn solver(&self) -> (&'static str, &'static str) {
        match &self.weighted {
            Some(_) => ("levenberg-marquardt", "quaternion"),
            None => points_solver(&self.opts.points),
        }
    }

    fn fit(&self, idx: &[usize]) -> crate::core::Result<Fit> {
        let opts = self.opts;
        match &self.weighted {
            None => Ok(Fit::of(points::estimate(
                &pick(&self.original, idx),
                &pick(&self.current, idx),
                &opts.points,
            )?)),
            Some(wp) => Ok(Fit::of(weighted::estimate_weighted(
                &pick(wp, idx),
                &weighted::WeightedOptions {
                    stopping: opts.points.stopping,
                    initial: opts.points.initial,
                },
            )?)),
        }
    }

    fn error(&self, pose: &Pose, k: usize) -> f64 {
        (self.original[k] - pose.transform_point(&self.current[k])).norm()
    }

    fn classify(&self, settings: &RobustSettings) -> Result<Classification> {
        classify_pairs(
            &self.original,
            &self.current,
            self.weighted.as_deref(),
            self.shapes.as_deref(),
            settings,
            |idx: &[usize]| self.fit(idx).map(|f| f.pose),
        )
    }

    fn own_sigmas(&self, pose: &Pose) -> Option<Vec<f64>> {
        weighted::mahalanobis(self.weighted.as_deref()?, pose).ok()
    }

    fn model_check(
        &self,
        spec: &SessionSpec,
        pose: &Pose,
        fitted: &[usize],
        significance: f64,
    ) -> Option<crate::core::Result<ModelCheck>> {
        let wp = self.weighted.as_ref()?;
        Some(pairs_model_check(
            spec,
            wp,
            &self.joints,
            pose,
            fitted,
            significance,
        ))
    }
}

/// The model check of a fit of weighted pairs: each pair's residual
/// `λ − P − R c` whitened by its covariance (`Σ_λ + R Σ_c Rᵀ`), the
/// Jacobian of the six pose parameters whitened alike, dof `3n − 6`; and,
/// where the pairs were read by joints, the candidate of a kinematic error
/// (the columns of the robot's identification Jacobian, `∂λ/∂φ − R ∂c/∂φ`
/// over its DH parameters and tool point): residuals that follow the
/// robot's configuration.
pub(crate) fn pairs_model_check(
    spec: &SessionSpec,
    pairs: &[WeightedPair],
    joints: &[PairJoints],
    pose: &Pose,
    fitted: &[usize],
    significance: f64,
) -> crate::core::Result<ModelCheck> {
    use crate::core::calib::model_check::{self, Candidate, Evidence, Pattern};
    use crate::core::rotation::skew;
    use nalgebra::{DMatrix, DVector, Matrix3xX};
    let r = pose.rotation;
    let n = fitted.len();
    let params = spec.chain.identification_parameters().len();
    let mut res = DVector::zeros(3 * n);
    let mut jac = DMatrix::zeros(3 * n, 6);
    let mut kin = DMatrix::zeros(3 * n, params);
    let mut any_joints = false;
    let mut ident = Matrix3xX::zeros(params);
    for (row, &i) in fitted.iter().enumerate() {
        let p = &pairs[i];
        let w = weighted::whitening(i, p, &r)?;
        let f = p.original - pose.transform_point(&p.current);
        let rc = r * p.current;
        let rw = w * f;
        let jw = [w * -Matrix3::identity(), w * skew(&rc)];
        for k in 0..3 {
            res[3 * row + k] = rw[k];
            for c in 0..3 {
                jac[(3 * row + k, c)] = jw[0][(k, c)];
                jac[(3 * row + k, 3 + c)] = jw[1][(k, c)];
            }
        }
        // ∂f/∂φ = ∂λ/∂φ − R ∂c/∂φ, for the samples read by joints
        let mut d = nalgebra::Matrix3xX::zeros(params);
        if let Some(q) = &joints[i].0 {
            spec.chain
                .tool_position_and_identification_jacobian(q, &mut ident);
            d += &ident;
            any_joints = true;
        }
        if let Some(q) = &joints[i].1 {
            spec.chain
                .tool_position_and_identification_jacobian(q, &mut ident);
            d -= r * &ident;
            any_joints = true;
        }
        let dw = w * d;
        for k in 0..3 {
            for c in 0..params {
                kin[(3 * row + k, c)] = dw[(k, c)];
            }
        }
    }
    let candidates = if any_joints {
        vec![Candidate {
            pattern: Pattern::PoseDependent,
            evidence: Evidence::Columns {
                columns: kin,
                nonnegative: false,
            },
            what: "errors of the robot's kinematic parameters (a, α, d, offset of each joint, its tool point)".into(),
            cause: "The residuals follow the robot's configuration: its kinematic model is off (calibrate it with a `kinematic` session and use the model that returns)".into(),
        }]
    } else {
        Vec::new()
    };
    model_check::check(&res, &jac, &candidates, significance)
}

/// Each pair's noise shape for the robust classification without a noise
/// model: `J_p J_pᵀ` of its readings at 1 rad on every joint (mm² per
/// rad²), zero for a grid point; `None` when a point was given as a
/// position (whose noise has no shape the session knows).
fn noise_shapes(spec: &SessionSpec, pairs: &Pairs) -> Result<Option<Vec<WeightedPair>>> {
    let unit = vec![1.0; spec.chain.dof()];
    let shape = |s: &Sample| -> Result<Option<Matrix3<f64>>> {
        match &s.joints {
            Some(q) => Ok(Some(weighted::point_covariance(&spec.chain, q, &unit)?.1)),
            None => Ok(None),
        }
    };
    let mut out = Vec::with_capacity(pairs.labels.len());
    for i in 0..pairs.labels.len() {
        let original_cov = match &pairs.original_sample[i] {
            Some(s) => match shape(s)? {
                Some(c) => c,
                None => return Ok(None),
            },
            None => Matrix3::zeros(),
        };
        let Some(current_cov) = shape(&pairs.current_sample[i])? else {
            return Ok(None);
        };
        out.push(WeightedPair {
            original: pairs.original[i],
            original_cov,
            current: pairs.current[i],
            current_cov,
        });
    }
    Ok(Some(out))
}
