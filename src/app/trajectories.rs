//! Trajectory planning in E_b (SPEC §8): joint-space profiles, Cartesian
//! lines and arcs. Pure computations on the CPU pool.

use nalgebra::Vector3;

use crate::core::pose::{Pose, PoseParts};
use crate::session::motion::{self, JointPlanRequest, JointTrajectory};

use super::{App, Error, Result};

/// A joint-space trajectory.
pub async fn plan(app: &App, request: JointPlanRequest) -> Result<JointTrajectory> {
    app.compute(move || Ok(motion::plan_joints(&request)?))
        .await
}

/// A Cartesian path as the request gives it: two poses (start and end,
/// E_b) and, for an arc, a point it passes through (mm).
#[derive(Debug, Clone)]
pub struct CartesianRequest {
    pub poses: Vec<PoseParts>,
    /// `true` for an arc through `via`, `false` for a line.
    pub arc: bool,
    pub via: Option<[f64; 3]>,
    /// s.
    pub duration: f64,
    /// s.
    pub dt: f64,
}

/// A line or an arc: sample times (s) and tool poses in E_b.
pub async fn cartesian(app: &App, req: CartesianRequest) -> Result<(Vec<f64>, Vec<Pose>)> {
    if req.poses.len() != 2 {
        return Err(Error::invalid(
            "poses",
            "give exactly two poses: start and end",
        ));
    }
    let start = req.poses[0].to_pose("poses[0]")?;
    let end = req.poses[1].to_pose("poses[1]")?;
    let via = match (req.arc, req.via) {
        (true, None) => {
            return Err(Error::invalid(
                "via",
                "an arc needs a point to pass through",
            ))
        }
        (true, Some(v)) => Some(Vector3::from(v)),
        (false, Some(_)) => return Err(Error::invalid("via", "a line takes no via point")),
        (false, None) => None,
    };
    let (duration, dt) = (req.duration, req.dt);
    app.compute(move || {
        Ok(match via {
            None => motion::line(&start, &end, duration, dt)?,
            Some(v) => motion::arc(&start, &v, &end, duration, dt)?,
        })
    })
    .await
}
