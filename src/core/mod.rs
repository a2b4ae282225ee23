//! The pure mathematics of recal (SPEC.md): rotations, rigid transforms,
//! serial chains, small least-squares solvers, the three calibration methods
//! and trajectory planning / replanning.
//!
//! Units everywhere: millimetres and radians. Quaternions are `[w, x, y, z]`,
//! unit norm, returned with `w >= 0`.
//!
//! This module never performs I/O and never imports the service's crates
//! (axum, sqlx, tokio, utoipa); it depends only on nalgebra and thiserror.

pub mod calib;
pub mod chain;
pub mod error;
pub mod lsq;
pub mod motion;
pub mod notation;
pub mod poly;
pub mod pose;
pub mod rotation;
#[cfg(test)]
pub(crate) mod test_support;

pub use error::{Error, Result};
pub use pose::Pose;
