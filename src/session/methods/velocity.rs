//! Method 3, velocity space (SPEC §6): the Newton iteration of Divelbiss &
//! Wen on the point pairs ([`velocity::estimate`]): piecewise-constant
//! velocities that carry the grid points from E_b1 to E_b, and the T_bb1
//! they integrate to.

use nalgebra::Vector3;

use crate::core::calib::velocity;
use crate::core::pose::Pose;
use crate::session::estimate::{
    kept, pairs_for, pick, run, EstimateOptions, Estimator, Fit, Observations, VelocityReport,
};
use crate::session::{Error, Method, Result, Sample, SessionSpec};

use super::MethodModule;

/// Method `velocity`.
pub struct Velocity;

impl MethodModule for Velocity {
    fn name(&self) -> &'static str {
        "velocity"
    }

    fn summary(&self) -> &'static str {
        "Velocity space (SPEC §6): the velocities that carry the grid from E_b1 to E_b"
    }

    fn takes_option(&self, option: &str) -> bool {
        option == "velocity"
    }

    fn check_options(&self, opts: &EstimateOptions) -> Result<()> {
        if opts.robust.is_some() {
            return Err(Error::invalid(
                "estimator",
                "the robust estimator is for internal and camera sessions",
            ));
        }
        if opts.estimator == Estimator::Weighted {
            return Err(Error::invalid(
                "estimator",
                "velocity sessions have no weighted estimator",
            ));
        }
        Ok(())
    }

    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<crate::session::Estimated> {
        let pairs = pairs_for(spec, samples)?;
        let keep = kept(&pairs.labels, &opts.exclude)?;
        if keep.is_empty() {
            return Err(Error::Core(crate::core::Error::degenerate(
                "every point is excluded",
            )));
        }
        let obs = VelocityObservations {
            labels: pick(&pairs.labels, &keep),
            original: pick(&pairs.original, &keep),
            current: pick(&pairs.current, &keep),
            opts,
        };
        // As for the other methods: fewer than 3 pairs, or coincident or
        // collinear points, do not determine T_bb1 (the velocity iteration
        // would answer a minimum-norm guess).
        crate::core::calib::geometry::check_pairs(&obs.original, &obs.current)?;
        run(Method::Velocity, spec, samples, opts, &obs)
    }
}

/// The pairs the velocities must carry onto each other.
struct VelocityObservations<'o> {
    labels: Vec<i64>,
    original: Vec<Vector3<f64>>,
    current: Vec<Vector3<f64>>,
    opts: &'o EstimateOptions,
}

impl Observations for VelocityObservations<'_> {
    fn labels(&self) -> &[i64] {
        &self.labels
    }

    fn solver(&self) -> (&'static str, &'static str) {
        ("newton", "velocity-space")
    }

    fn fit(&self, idx: &[usize]) -> crate::core::Result<Fit> {
        let opts = self.opts;
        let v = velocity::estimate(
            &pick(&self.original, idx),
            &pick(&self.current, idx),
            &opts.velocity,
        )?;
        Ok(Fit {
            pose: v.base_from_current,
            iterations: v.iterations,
            converged: v.converged,
            quality: v.quality,
            camera: None,
            velocity: Some(VelocityReport {
                profile: v.profile,
                options: opts.velocity,
                final_error: v.final_error,
                underdetermined: v.underdetermined,
            }),
        })
    }

    fn error(&self, pose: &Pose, k: usize) -> f64 {
        (self.original[k] - pose.transform_point(&self.current[k])).norm()
    }

    fn estimator(&self, _named: Estimator) -> Estimator {
        Estimator::LeastSquares
    }
}
