//! The tool point from touches (API v1.2 method `tcp`): the robot touches
//! one fixed point in different orientations; the tool point in the
//! flange frame and the touched point in E_b by linear least squares
//! ([`tcp::estimate`]), its covariance, leave-one-out over the touches
//! (refits without each), and the model check of [`check::tcp`] when the
//! touch noise is given.
//!
//! Samples are `{point: 0, joints}` in frame `original`; every touch
//! counts (they share the label of the point they touch, so the session
//! keeps all of them, in the order stored).

use crate::core::calib::kinematic::check;
use crate::core::calib::tcp;
use crate::core::calib::validation;
use crate::core::pose::Pose;
use crate::session::calibration::{Estimated, TcpResult};
use crate::session::estimate::{EstimateOptions, ValidationReport};
use crate::session::{Error, Frame, Result, Sample, SessionSpec};

use super::kinematic::{check_calibration_options, original_only};
use super::{MethodModule, Originals, Pairing};

/// Method `tcp`.
pub struct Tcp;

/// The label every touch carries (the one point touched).
pub const TOUCHED_POINT: i64 = 0;

impl MethodModule for Tcp {
    fn name(&self) -> &'static str {
        "tcp"
    }

    fn summary(&self) -> &'static str {
        "The tool point from touches of one fixed point in different orientations"
    }

    fn check_members(&self, _spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        if s.joints.is_none() {
            return Err(Error::invalid(
                format!("{field}.joints"),
                "tcp samples are touches: they need `joints` (the encoder readings)",
            ));
        }
        if s.position.is_some() {
            return Err(Error::invalid(
                format!("{field}.position"),
                "tcp samples are touches and give no position: the touched point is what the estimate finds",
            ));
        }
        Ok(())
    }

    fn check_sample(&self, _spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        original_only("tcp", "touches of one point in E_b", field, s)?;
        if s.point != TOUCHED_POINT {
            return Err(Error::invalid(
                format!("{field}.point"),
                format!(
                    "the touches of a tcp session all touch one point: label them {TOUCHED_POINT}"
                ),
            ));
        }
        Ok(())
    }

    fn count_usable(&self, _spec: &SessionSpec, samples: &[Sample]) -> usize {
        samples
            .iter()
            .filter(|s| s.frame == Frame::Original)
            .count()
    }

    fn pairing(&self, _spec: &SessionSpec) -> Pairing {
        Pairing {
            originals: Originals::Samples,
            ..Pairing::default()
        }
    }

    fn every_sample(&self, _spec: &SessionSpec) -> bool {
        true
    }

    fn check_options(&self, opts: &EstimateOptions) -> Result<()> {
        check_calibration_options("tcp", "touch", opts)?;
        if !opts.exclude.is_empty() {
            return Err(Error::invalid(
                "exclude",
                "the touches of a tcp session share one label, so `exclude` (by label) cannot leave one of them out",
            ));
        }
        Ok(())
    }

    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<Estimated> {
        let touches: Vec<Vec<f64>> = samples
            .iter()
            .filter(|s| s.frame == Frame::Original)
            .filter_map(|s| s.joints.clone())
            .collect();
        let noise = opts.noise.as_ref().and_then(|n| n.position_sigma);
        let fit = tcp::estimate(&spec.chain, &touches, noise)?;
        let flanges: Vec<Pose> = touches
            .iter()
            .map(|q| spec.chain.flange_unchecked(q))
            .collect();
        let loo = validation::leave_one_out(
            flanges.len(),
            |idx| {
                let f: Vec<Pose> = idx.iter().map(|&i| flanges[i]).collect();
                tcp::estimate_from_flanges(&f, noise)
            },
            |e, k| (flanges[k].transform_point(&e.tool_position) - e.point).norm(),
        )
        .map(|v| ValidationReport {
            loo_rms: v.loo_rms,
            worst_point: v.worst as i64,
            worst_error: v.worst_error,
        });
        let model_check = match noise {
            Some(_) => check::tcp(&spec.chain, &touches, &fit, opts.model_level)?,
            None => None,
        };
        Ok(Estimated::Tcp(TcpResult {
            fit,
            estimator: opts.estimator,
            validation: loo,
            model_check,
        }))
    }
}
