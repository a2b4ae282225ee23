//! recal: remote calibration of robot cells.
//!
//! Estimates the rigid displacement T_bb1 of a manipulator's base from
//! measurements of a known calibration grid and replans trajectories for the
//! displaced base. Lengths in millimetres, angles in radians, quaternions
//! `[w, x, y, z]`.
//!
//! Layers (data flows down, never up): [`cli`] → [`api`] → [`app`] →
//! [`db`] and [`session`] → [`core`]; [`sim`] (`recal simulate`) uses
//! session and core.

pub mod api;
pub mod app;
pub mod cli;
pub mod config;
pub mod core;
pub mod db;
pub mod sched;
pub mod server;
pub mod session;
pub mod sim;
