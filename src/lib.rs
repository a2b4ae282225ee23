//! recal: remote calibration of robot cells.
//!
//! Estimates the rigid displacement T_bb1 of a manipulator's base from
//! measurements of a known calibration grid and replans trajectories for the
//! displaced base. See `docs/` and the README for the conventions: lengths
//! in millimetres, angles in radians, quaternions `[w, x, y, z]`.

pub mod core;
