//! Robot calibration (API v1.2 method `kinematic`): the robot's own
//! geometry (its base in the instrument's frame, its tool point and every
//! identifiable DH parameter, β included) from tool positions measured by
//! an external instrument (a laser tracker, a coordinate measuring arm),
//! by [`kinematic::estimate`]; with the model check of
//! [`check::kinematic`] when the instrument's noise is given, and advice
//! on the next configurations to measure by
//! [`kinematic::advice::advise`].
//!
//! A session is created with its nominal robot and `refine` (default
//! `["joints", "base", "tool"]`); its samples are `{point, joints,
//! position}` in frame `original`, the position in the instrument's frame
//! (mm). The latest sample of each label counts; `exclude` leaves labels
//! out and `validation` holds labels out of the fit, which the estimate
//! then predicts (`validation_before`, `validation_after`).

use std::collections::BTreeMap;

use crate::core::calib::kinematic::{self, check, Sample as TrackerSample};
use crate::core::chain::identification::Parameter;
use crate::core::chain::Chain;
use crate::session::advice::{Advice, AdviceRequest, JointSuggestion, KinematicAdvice, Latest};
use crate::session::calibration::{Estimated, KinematicResult};
use crate::session::estimate::{EstimateOptions, ValidationReport};
use crate::session::{Error, Frame, Result, Sample, SessionSpec};

use super::{MethodModule, Originals, Pairing};

/// Method `kinematic`.
pub struct Kinematic;

/// The parameters a session refines (its `refine`, or the default), read
/// against `chain`; errors name `refine[i]`.
pub fn refine_of(spec: &SessionSpec, chain: &Chain) -> Result<Vec<Parameter>> {
    let parsed = match &spec.setup.refine {
        Some(names) => kinematic::parse_refine(chain, names),
        None => kinematic::parse_refine(chain, &kinematic::DEFAULT_REFINE),
    };
    parsed.map_err(|e| Error::Core(e).within(""))
}

/// The refusals the two robot-calibration methods share: the options of
/// T_bb1 estimators, and a noise model other than the positions'.
pub(super) fn check_calibration_options(
    method: &str,
    noise_of: &str,
    opts: &EstimateOptions,
) -> Result<()> {
    if opts.robust.is_some() {
        return Err(Error::invalid(
            "estimator",
            "the robust estimator is for internal and camera sessions",
        ));
    }
    if opts.points.solver != crate::session::Solver::LevenbergMarquardt {
        return Err(Error::invalid(
            "solver",
            format!(
                "{method} sessions fit by their own least squares (Levenberg–Marquardt over the robot's parameters, or linear for touches); leave `solver` out"
            ),
        ));
    }
    if opts.points.initial.is_some() {
        return Err(Error::invalid(
            "initial",
            format!("is a start for T_bb1; {method} sessions start from the nominal model"),
        ));
    }
    if let Some(n) = &opts.noise {
        for (given, member) in [
            (n.joints_sigma.is_some(), "noise.joints_sigma"),
            (n.image_sigma.is_some(), "noise.image_sigma"),
        ] {
            if given {
                return Err(Error::invalid(
                    member,
                    format!(
                        "{method} sessions take the {noise_of} noise, `noise.position_sigma` (mm per coordinate); the joint readings are taken as exact"
                    ),
                ));
            }
        }
        if n.position_sigma.is_none() {
            return Err(Error::invalid(
                "noise.position_sigma",
                format!("{method} samples need the position noise (mm) of the {noise_of}"),
            ));
        }
    }
    Ok(())
}

/// Samples in frame `original` only, and no image points.
pub(super) fn original_only(method: &str, what: &str, field: &str, s: &Sample) -> Result<()> {
    if s.frame != Frame::Original {
        return Err(Error::invalid(
            "frame",
            format!("{method} sessions take samples in frame `original` ({what})"),
        ));
    }
    if s.image.is_some() {
        return Err(Error::invalid(
            format!("{field}.image"),
            "image points are only taken by sessions of method `camera`",
        ));
    }
    Ok(())
}

impl MethodModule for Kinematic {
    fn name(&self) -> &'static str {
        "kinematic"
    }

    fn summary(&self) -> &'static str {
        "Robot calibration: the robot's DH parameters (β included), base and tool point from tool positions an external instrument measured"
    }

    fn takes(&self) -> &'static [&'static str] {
        &["refine"]
    }

    fn check_session(&self, spec: &SessionSpec) -> Result<()> {
        refine_of(spec, &spec.chain).map(|_| ())
    }

    fn check_members(&self, _spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        let need = "kinematic samples need `joints` (the encoder readings) and `position` (the tool point in the instrument's frame, mm)";
        if s.joints.is_none() {
            return Err(Error::invalid(format!("{field}.joints"), need));
        }
        if s.position.is_none() {
            return Err(Error::invalid(format!("{field}.position"), need));
        }
        Ok(())
    }

    fn check_sample(&self, _spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        original_only("kinematic", "positions in the instrument's frame", field, s)
    }

    fn count_pairs(&self, _spec: &SessionSpec, latest: &BTreeMap<(Frame, i64), &Sample>) -> usize {
        latest
            .keys()
            .filter(|(frame, _)| *frame == Frame::Original)
            .count()
    }

    fn pairing(&self, _spec: &SessionSpec) -> Pairing {
        Pairing {
            originals: Originals::Points,
            ..Pairing::default()
        }
    }

    fn takes_option(&self, option: &str) -> bool {
        option == "validation"
    }

    fn check_options(&self, opts: &EstimateOptions) -> Result<()> {
        check_calibration_options("kinematic", "instrument's", opts)
    }

    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<Estimated> {
        let refine = refine_of(spec, &spec.chain)?;
        let latest = spec.latest(samples);
        let originals: Vec<(i64, &Sample)> = latest
            .iter()
            .filter(|((frame, _), _)| *frame == Frame::Original)
            .map(|((_, point), s)| (*point, *s))
            .collect();
        let known = |x: &i64| originals.iter().any(|(p, _)| p == x);
        for (member, list) in [("exclude", &opts.exclude), ("validation", &opts.validation)] {
            for (i, x) in list.iter().enumerate() {
                if !known(x) {
                    return Err(Error::invalid(
                        format!("{member}[{i}]"),
                        format!("point {x} is not among the session's usable points"),
                    ));
                }
            }
        }
        let tracker = |s: &Sample| -> Result<TrackerSample> {
            match (&s.joints, s.position) {
                (Some(q), Some(p)) => Ok(TrackerSample {
                    joints: q.clone(),
                    position: p.into(),
                }),
                _ => Err(Error::invalid(
                    "samples",
                    "a stored kinematic sample lacks its joints or position",
                )),
            }
        };
        let (mut labels, mut fit) = (Vec::new(), Vec::new());
        let (mut validation_labels, mut validation) = (Vec::new(), Vec::new());
        for (point, s) in &originals {
            if opts.exclude.contains(point) {
                continue;
            }
            if opts.validation.contains(point) {
                validation_labels.push(*point);
                validation.push(tracker(s)?);
            } else {
                labels.push(*point);
                fit.push(tracker(s)?);
            }
        }
        let noise = opts.noise.as_ref().and_then(|n| n.position_sigma);
        let e = kinematic::estimate(
            &spec.chain,
            &fit,
            &validation,
            &refine,
            &kinematic::Options {
                noise,
                max_iterations: opts.points.stopping.max_iterations,
            },
        )?;
        let model_check = match noise {
            Some(_) => check::kinematic(&e, &fit, opts.model_level)?,
            None => None,
        };
        let loo = &e.leave_one_out;
        let loo_report =
            (loo.loo_rms.is_finite() && !labels.is_empty()).then(|| ValidationReport {
                loo_rms: loo.loo_rms,
                worst_point: labels[loo.worst],
                worst_error: loo.worst_error,
            });
        let angle = e
            .parameters
            .iter()
            .map(|p| p.parameter.is_angle(&spec.chain))
            .collect();
        Ok(Estimated::Kinematic(KinematicResult {
            fit: e,
            labels,
            validation_labels,
            estimator: opts.estimator,
            validation: loo_report,
            model_check,
            angle,
        }))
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
        let Latest::Robot {
            robot,
            sigma,
            labels,
        } = &request.latest
        else {
            return Err(Error::invalid(
                "candidates",
                "the latest estimate is not a calibration of the robot",
            ));
        };
        let refine = refine_of(spec, robot)?;
        let measured: Vec<Vec<f64>> = spec
            .latest(samples)
            .iter()
            .filter(|((frame, point), _)| *frame == Frame::Original && labels.contains(point))
            .filter_map(|(_, s)| s.joints.clone())
            .collect();
        let mut inside = Vec::new();
        let mut index = Vec::new();
        let mut outside_limits = Vec::new();
        for (i, q) in request.candidates.iter().enumerate() {
            robot
                .check_joints(&format!("candidates[{i}]"), q)
                .map_err(|e| Error::Core(e).within(""))?;
            if !crate::session::within_reach(q) {
                return Err(Error::invalid(
                    format!("candidates[{i}]"),
                    format!(
                        "joint values are limited to {:.0e} (rad, mm)",
                        crate::session::MAX_COORDINATE_MM
                    ),
                ));
            }
            if robot.limit_violation(q, 0.0).is_some() {
                outside_limits.push(i);
            } else {
                inside.push(q.clone());
                index.push(i);
            }
        }
        let a =
            kinematic::advice::advise(robot, &refine, &measured, &inside, request.count, *sigma)?;
        Ok(Advice::Kinematic(KinematicAdvice {
            parameters: a.parameters.iter().map(Parameter::name).collect(),
            current_std: a.current_std,
            observability_before: a.observability_before,
            observability_after: a.observability_after,
            suggestions: a
                .suggestions
                .into_iter()
                .map(|s| JointSuggestion {
                    candidate: index[s.candidate],
                    joints: inside[s.candidate].clone(),
                    predicted_std: s.predicted_std,
                })
                .collect(),
            outside_limits,
        }))
    }
}
