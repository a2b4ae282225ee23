//! The calibration methods of SPEC §4–6 and the efficient estimator.
//!
//! - [`geometry`]: shared by all methods: centring, scatter, degeneracy
//!   checks and the quality block;
//! - [`points`]: method 1, internal sensors (point pairs);
//! - [`camera`]: method 2, a fixed camera (perspective-n-point);
//! - [`model_check`]: the χ² test of a fit against its declared noise and
//!   the pattern of a failing fit's residuals;
//! - [`velocity`]: method 3, velocity space (Divelbiss & Wen);
//! - [`kinematic`]: robot calibration (base, tool point and DH
//!   parameters from an instrument's positions, SPEC §10);
//! - [`tcp`]: the tool point from touches of one fixed point;
//! - [`weighted`]: maximum likelihood with propagated covariances and the
//!   Cramér–Rao bound.

pub mod advice;
pub mod camera;
pub mod geometry;
pub mod kinematic;
pub mod model_check;
pub mod points;
pub mod robust;
pub mod tcp;
pub mod validation;
pub mod velocity;
pub mod weakest;
pub mod weighted;
