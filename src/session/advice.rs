//! Advice on where to measure next: for internal sessions, greedy
//! D-optimal choice among candidate grid points at the latest estimate,
//! skipping the ones the robot at the estimated E_b1 cannot reach
//! ([`crate::core::calib::advice`]); for kinematic sessions, among
//! candidate joint configurations at the latest calibrated robot
//! ([`crate::core::calib::kinematic::advice`]).

use nalgebra::Vector3;

use crate::core::calib::advice as core_advice;
use crate::core::chain::Chain;
use crate::core::pose::Pose;

use super::{Error, Frame, Result, Sample, SessionSpec};

/// One suggested candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Suggestion {
    pub candidate: usize,
    pub position: Vector3<f64>,
    /// Predicted std after adding it (mm).
    pub std_position: [f64; 3],
    /// Predicted std after adding it (rad).
    pub std_rotation: [f64; 3],
}

/// The advice of an internal session.
#[derive(Debug, Clone, PartialEq)]
pub struct PointAdvice {
    pub suggestions: Vec<Suggestion>,
    /// Candidates out of the robot's reach from the estimated E_b1.
    pub unreachable: Vec<usize>,
}

/// One suggested joint configuration (kinematic sessions).
#[derive(Debug, Clone, PartialEq)]
pub struct JointSuggestion {
    pub candidate: usize,
    pub joints: Vec<f64>,
    /// Predicted std per parameter of [`KinematicAdvice::parameters`]
    /// after adding it (and the suggestions before it), once the
    /// information is nonsingular (mm or rad).
    pub predicted_std: Option<Vec<f64>>,
}

/// The advice of a kinematic session.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicAdvice {
    /// Names of the parameters the information is over (those the model's
    /// structure identifies among the refined ones).
    pub parameters: Vec<String>,
    /// Their predicted std from the samples measured, at the latest
    /// estimate's σ, when those determine them.
    pub current_std: Option<Vec<f64>>,
    /// Borm & Menq's observability index O1 of the samples measured, and
    /// with every suggestion.
    pub observability_before: f64,
    pub observability_after: f64,
    pub suggestions: Vec<JointSuggestion>,
    /// Candidates outside the robot's joint limits (not considered).
    pub outside_limits: Vec<usize>,
}

/// The advice, by the session's method.
#[derive(Debug, Clone, PartialEq)]
pub enum Advice {
    Points(PointAdvice),
    Kinematic(KinematicAdvice),
}

/// What the advice stands on: the session's latest estimate.
#[derive(Debug, Clone, PartialEq)]
pub enum Latest {
    /// A T_bb1 fitted on the points `labels`.
    Transform {
        base_from_current: Pose,
        labels: Vec<i64>,
    },
    /// A calibrated robot (base in the instrument's frame) fitted on the
    /// samples `labels`, with the instrument noise σ (mm) it used.
    Robot {
        robot: Chain,
        sigma: f64,
        labels: Vec<i64>,
    },
}

/// What an advice request asks, at the session's latest estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct AdviceRequest {
    pub latest: Latest,
    /// Candidates as given: grid points in E_b (mm) for internal sessions,
    /// joint configurations (rad, mm) for kinematic ones.
    pub candidates: Vec<Vec<f64>>,
    /// How many to suggest.
    pub count: usize,
}

/// Advice for the session's method ([`super::MethodModule::advise`]).
pub fn advise(spec: &SessionSpec, samples: &[Sample], request: &AdviceRequest) -> Result<Advice> {
    spec.method.module().advise(spec, samples, request)
}

/// Method 1's advice: `count` more points among `candidates` (E_b, mm),
/// at the estimate `base_from_current` fitted on the points `labels`.
pub fn advise_points(
    spec: &SessionSpec,
    samples: &[Sample],
    request: &AdviceRequest,
) -> Result<Advice> {
    let Latest::Transform {
        base_from_current,
        labels,
    } = &request.latest
    else {
        return Err(Error::invalid(
            "candidates",
            "the latest estimate is not a T_bb1",
        ));
    };
    let mut points = Vec::with_capacity(request.candidates.len());
    for (i, c) in request.candidates.iter().enumerate() {
        let Ok(p) = <[f64; 3]>::try_from(c.as_slice()) else {
            return Err(Error::invalid(
                format!("candidates[{i}]"),
                format!(
                    "has {} values: a candidate of an internal session is a grid point [x, y, z] in E_b (mm)",
                    c.len()
                ),
            ));
        };
        points.push(p);
    }
    let candidates = &super::grid_points("candidates", &points)?;
    let count = request.count;
    let pairs = spec.pairs(samples)?;
    let mut lever = Vec::new();
    let mut ss = 0.0;
    for i in 0..pairs.labels.len() {
        if !labels.contains(&pairs.labels[i]) {
            continue;
        }
        let rc = base_from_current.rotation * pairs.current[i];
        lever.push(rc);
        ss += (pairs.original[i] - base_from_current.translation - rc).norm_squared();
    }
    let redundancy = (3 * lever.len()).saturating_sub(6);
    if redundancy == 0 {
        return Err(Error::Core(crate::core::Error::degenerate(format!(
            "the latest estimate has {} pairs; predicting a std needs at least 3 (a noise scale)",
            lever.len()
        ))));
    }
    let sigma2 = ss / redundancy as f64;
    let inverse = base_from_current.inverse();
    let joints: Vec<Vec<f64>> = samples
        .iter()
        .filter(|s| s.frame == Frame::Current)
        .filter_map(|s| s.joints.clone())
        .collect();
    let seeds = core_advice::default_seeds(&spec.chain, &joints);
    let usable: Vec<bool> = candidates
        .iter()
        .map(|l| core_advice::reachable(&spec.chain, &inverse.transform_point(l), &seeds))
        .collect();
    let arms: Vec<Vector3<f64>> = candidates
        .iter()
        .map(|l| l - base_from_current.translation)
        .collect();
    let picks = core_advice::greedy_d_optimal(&lever, &arms, &usable, count, sigma2)?;
    Ok(Advice::Points(PointAdvice {
        suggestions: picks
            .into_iter()
            .map(|s| Suggestion {
                candidate: s.candidate,
                position: candidates[s.candidate],
                std_position: s.std_position,
                std_rotation: s.std_rotation,
            })
            .collect(),
        unreachable: (0..candidates.len()).filter(|&i| !usable[i]).collect(),
    }))
}
