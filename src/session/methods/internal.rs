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
    EstimateOptions, Estimator, Fit, Observations, RobustSettings,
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
        Ok(PairObservations {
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
