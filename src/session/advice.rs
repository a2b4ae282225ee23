//! Advice on where to measure next (internal sessions): greedy D-optimal
//! choice among candidate grid points at the latest estimate, skipping the
//! ones the robot at the estimated E_b1 cannot reach
//! ([`crate::core::calib::advice`]).

use nalgebra::Vector3;

use crate::core::calib::advice as core_advice;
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

/// The advice.
#[derive(Debug, Clone, PartialEq)]
pub struct Advice {
    pub suggestions: Vec<Suggestion>,
    /// Candidates out of the robot's reach from the estimated E_b1.
    pub unreachable: Vec<usize>,
}

/// What an advice request asks, at the session's latest estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct AdviceRequest {
    /// The latest estimate's T_bb1.
    pub base_from_current: Pose,
    /// The point labels it was fitted on.
    pub labels: Vec<i64>,
    /// Candidate grid points in E_b (mm).
    pub candidates: Vec<Vector3<f64>>,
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
    let AdviceRequest {
        base_from_current,
        labels,
        candidates,
        count,
    } = request;
    let (count, base_from_current) = (*count, base_from_current);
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
    Ok(Advice {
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
    })
}
