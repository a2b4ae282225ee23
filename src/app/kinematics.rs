//! Kinematics of a robot the caller may see (or an inline model): tool
//! poses and geometric Jacobians for joint vectors, and inverse kinematics
//! by closed-loop iteration (SPEC §7, 2.29).

use nalgebra::Matrix6xX;

use crate::core::pose::{Pose, PoseParts};
use crate::session::motion::{self, IkOptions, IkSolution};

use super::caller::Caller;
use super::robots::{self, RobotSource};
use super::{App, Error, Result};

/// Most joint vectors in one forward request.
pub const MAX_FORWARD: usize = 100_000;

/// Most iterations an inverse-kinematics request may be given.
pub const MAX_IK_ITERATIONS: usize = 10_000;

/// Tool poses in E_b and 6 x n geometric Jacobians of `joints` (rad / mm),
/// handed to `render` on the CPU pool (a large answer is written there,
/// not by a runtime thread).
pub async fn forward<T, R>(
    app: &App,
    caller: &Caller,
    robot: RobotSource,
    joints: Vec<Vec<f64>>,
    render: R,
) -> Result<T>
where
    T: Send + 'static,
    R: FnOnce(Vec<(Pose, Matrix6xX<f64>)>) -> Result<T> + Send + 'static,
{
    let robot = robots::resolve(app, caller, robot, "robot").await?;
    if joints.is_empty() {
        return Err(Error::invalid("joints", "give at least one joint vector"));
    }
    if joints.len() > MAX_FORWARD {
        return Err(Error::invalid(
            "joints",
            format!("at most {MAX_FORWARD} joint vectors per request"),
        ));
    }
    for (i, q) in joints.iter().enumerate() {
        robot.chain.check_joints(&format!("joints[{i}]"), q)?;
    }
    let chain = robot.chain;
    app.compute(move || {
        let out = joints
            .iter()
            .map(|q| chain.forward_and_jacobian_unchecked(q))
            .collect();
        render(out)
    })
    .await
}

/// Joints reaching `pose` (E_b) from `seed` (zeros by default), with at
/// most `max_iterations` (1 to 10000; default 200) iterations.
pub async fn inverse(
    app: &App,
    caller: &Caller,
    robot: RobotSource,
    pose: PoseParts,
    seed: Option<Vec<f64>>,
    max_iterations: Option<usize>,
) -> Result<IkSolution> {
    let robot = robots::resolve(app, caller, robot, "robot").await?;
    let target = pose.to_pose("pose")?;
    let chain = robot.chain;
    let seed = match seed {
        Some(s) => s,
        None => vec![0.0; chain.dof()],
    };
    chain.check_joints("seed", &seed)?;
    let mut opts = IkOptions::default();
    if let Some(n) = max_iterations {
        if !(1..=MAX_IK_ITERATIONS).contains(&n) {
            return Err(Error::invalid(
                "max_iterations",
                format!("must be 1 to {MAX_IK_ITERATIONS}"),
            ));
        }
        opts.max_iterations = n;
    }
    app.compute(move || Ok(motion::inverse(&chain, &target, &seed, &opts)?))
        .await
}
