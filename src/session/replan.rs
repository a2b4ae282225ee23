//! Replanning with a chosen estimate: which estimate may drive the robot,
//! the T_bb1 it stands for, the core replanner, and how far the tool may
//! really be from the planned path because T_bb1 is uncertain.

use nalgebra::{Matrix6, Vector3};

use crate::core::calib::velocity::VelocityProfile;
use crate::core::chain::Chain;
use crate::core::motion::plan;
use crate::core::motion::replan::{self, Replan};
use crate::core::motion::uncertainty;
use crate::core::pose::{Pose, PoseParts};

use super::{Error, Result};

pub use crate::core::motion::replan::ReplanOptions;

/// Longest sample step of a replanned trajectory (s).
pub const MAX_DT: f64 = 3600.0;

/// Most samples of a trajectory to replan.
pub const MAX_SAMPLES: usize = plan::MAX_SAMPLES;

/// What replanning needs of a stored estimate.
#[derive(Debug, Clone)]
pub struct ChosenEstimate {
    pub id: String,
    pub accepted: bool,
    /// T_bb1 as estimated (for velocity estimates: what the profile
    /// integrates to).
    pub base_from_current: Pose,
    /// Velocity estimates: the profile, integrated here.
    pub velocity: Option<VelocityProfile>,
    /// The velocity estimate's points did not determine the pose.
    pub underdetermined: bool,
    /// Covariance over [position mm; rotation rad] (left perturbation).
    pub covariance: Option<Matrix6<f64>>,
}

/// The trajectory to replan, planned in E_b.
#[derive(Debug, Clone)]
pub enum Planned {
    /// Joint samples (rad / mm).
    Joints(Vec<Vec<f64>>),
    /// Tool poses in E_b.
    Poses(Vec<Pose>),
}

/// A replan with its uncertainty.
#[derive(Debug, Clone)]
pub struct ReplanOutcome {
    pub replan: Replan,
    /// `√trace(G Σ Gᵀ)` per sample (mm), see [`uncertainty`]; empty when
    /// the estimate has no covariance.
    pub position_sigma: Vec<f64>,
    pub max_position_sigma: Option<f64>,
}

/// Checks that `e` may drive the robot and returns the T_bb1 it stands for.
/// Not accepted → [`Error::NotAccepted`] unless `force`; an underdetermined
/// velocity estimate → `Degenerate` (forced or not: its pose is a
/// minimum-norm guess, not an estimate).
pub fn transform_for(e: &ChosenEstimate, force: bool) -> Result<Pose> {
    if e.underdetermined {
        return Err(Error::Core(crate::core::Error::degenerate(format!(
            "estimate {} is underdetermined: its points do not determine T_bb1, so it cannot drive a replan",
            e.id
        ))));
    }
    if !e.accepted && !force {
        return Err(Error::NotAccepted { id: e.id.clone() });
    }
    Ok(match &e.velocity {
        Some(p) => p.integrate(),
        None => e.base_from_current,
    })
}

/// The planned tool point (E_b, mm) of each sample.
pub fn planned_points(chain: &Chain, planned: &Planned) -> Result<Vec<Vector3<f64>>> {
    match planned {
        Planned::Joints(j) => j
            .iter()
            .map(|q| Ok(chain.forward(q)?.translation))
            .collect(),
        Planned::Poses(p) => Ok(p.iter().map(|x| x.translation).collect()),
    }
}

/// Replans `planned` for the robot at E_b1 with the estimate `e` and
/// reports `position_sigma` per sample. `member` names the trajectory field
/// for errors at a sample.
pub fn replan(
    chain: &Chain,
    e: &ChosenEstimate,
    force: bool,
    planned: &Planned,
    dt: f64,
    seed: Option<&[f64]>,
    opts: &ReplanOptions,
) -> Result<ReplanOutcome> {
    let base_from_current = transform_for(e, force)?;
    let r = match planned {
        Planned::Joints(j) => match seed {
            Some(s) => replan::replan_joints_from(chain, &base_from_current, j, dt, s, opts)?,
            None => replan::replan_joints(chain, &base_from_current, j, dt, opts)?,
        },
        Planned::Poses(p) => {
            replan::replan_poses(chain, &base_from_current, p, dt, seed.unwrap_or(&[]), opts)?
        }
    };
    let position_sigma: Vec<f64> = match &e.covariance {
        Some(cov) => planned_points(chain, planned)?
            .iter()
            .map(|x| uncertainty::position_sigma(cov, &base_from_current.translation, x))
            .collect(),
        None => Vec::new(),
    };
    let max_position_sigma = position_sigma
        .iter()
        .copied()
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))));
    Ok(ReplanOutcome {
        replan: r,
        position_sigma,
        max_position_sigma,
    })
}

/// A replan request as given: the trajectory planned in E_b (joint samples
/// or tool poses, `dt` apart) and the options.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplanParams {
    /// Sample step (s).
    pub dt: f64,
    /// Joint samples of the robot planned at E_b (rad / mm).
    pub joints: Option<Vec<Vec<f64>>>,
    /// Tool poses in E_b (instead of `joints`).
    pub poses: Option<Vec<PoseParts>>,
    /// CLIK gain K (1/s).
    pub gain: Option<f64>,
    /// Joints to start the first sample from (rad / mm).
    pub seed: Option<Vec<f64>>,
    /// Id of the estimate to use; the latest by default.
    pub estimate: Option<String>,
    /// Use the estimate even if it failed the acceptance criteria.
    pub force: Option<bool>,
}

/// A replan request read against the session's robot.
#[derive(Debug, Clone)]
pub struct ReplanInput {
    /// The trajectory planned in E_b.
    pub planned: Planned,
    /// The request member holding it (`trajectory.joints` or
    /// `trajectory.poses`), for errors at a sample.
    pub member: &'static str,
    /// Sample step (s).
    pub dt: f64,
    /// Joints to start from (rad / mm).
    pub seed: Option<Vec<f64>>,
    pub options: ReplanOptions,
}

impl ReplanParams {
    /// The request read against `chain`: the gain, the step, the seed and
    /// every sample checked; errors name the request's field.
    pub fn resolve(&self, chain: &Chain) -> Result<ReplanInput> {
        let mut opts = ReplanOptions::default();
        if let Some(g) = self.gain {
            if !(g.is_finite() && g >= 0.0) {
                return Err(Error::invalid("gain", "must be a finite number >= 0 (1/s)"));
            }
            opts.gain = g;
        }
        let dt = self.dt;
        if !(dt.is_finite() && dt > 0.0 && dt <= MAX_DT) {
            return Err(Error::invalid(
                "trajectory.dt",
                format!("must be a number of seconds in (0, {MAX_DT}]"),
            ));
        }
        if let Some(seed) = &self.seed {
            chain.check_joints("seed", seed)?;
        }
        let (planned, member) = match (&self.joints, &self.poses) {
            (Some(_), Some(_)) => {
                return Err(Error::invalid(
                    "trajectory",
                    "give either `joints` or `poses`, not both",
                ))
            }
            (None, None) => return Err(Error::invalid("trajectory", "give `joints` or `poses`")),
            (Some(j), None) => {
                if j.is_empty() {
                    return Err(Error::invalid(
                        "trajectory.joints",
                        "must hold at least one sample",
                    ));
                }
                if j.len() > MAX_SAMPLES {
                    return Err(Error::invalid(
                        "trajectory.joints",
                        format!("at most {MAX_SAMPLES} samples"),
                    ));
                }
                for (k, q) in j.iter().enumerate() {
                    chain.check_joints(&format!("trajectory.joints[{k}]"), q)?;
                }
                (Planned::Joints(j.clone()), "trajectory.joints")
            }
            (None, Some(p)) => {
                if p.is_empty() {
                    return Err(Error::invalid(
                        "trajectory.poses",
                        "must hold at least one sample",
                    ));
                }
                if p.len() > MAX_SAMPLES {
                    return Err(Error::invalid(
                        "trajectory.poses",
                        format!("at most {MAX_SAMPLES} samples"),
                    ));
                }
                if self.seed.is_none() {
                    return Err(Error::invalid(
                        "seed",
                        "is required to replan a path given as poses",
                    ));
                }
                let poses = p
                    .iter()
                    .enumerate()
                    .map(|(k, x)| x.to_pose(&format!("trajectory.poses[{k}]")))
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                (Planned::Poses(poses), "trajectory.poses")
            }
        };
        Ok(ReplanInput {
            planned,
            member,
            dt,
            seed: self.seed.clone(),
            options: opts,
        })
    }
}
