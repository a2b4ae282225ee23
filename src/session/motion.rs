//! Motion for the service's use cases: the planners and solvers of
//! [`crate::core::motion`] the API offers as they are (joint-space
//! profiles, Cartesian lines and arcs, inverse kinematics). The session
//! layer is the vocabulary the layers above use; these are its words for
//! motion.

pub use crate::core::motion::cartesian::{arc, line};
pub use crate::core::motion::ik::{inverse, IkOptions, IkSolution};
pub use crate::core::motion::plan::{
    plan_joints, JointPlanRequest, JointProfile, JointTrajectory, MAX_SAMPLES,
};
