//! Trajectory planning (SPEC §8), inverse kinematics and replanning for the
//! displaced base (SPEC §7).
