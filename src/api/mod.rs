//! The HTTP/JSON service (API.md): routes, DTOs, the problem+json error
//! type, the JSON extractor, the OpenAPI document and the admission to the
//! CPU queue.
//!
//! Handlers do three things: read the request into the use case's terms
//! (bad input becomes a 4xx naming the field), call one use case of
//! [`crate::app`], and render its result or error; every `/v1` route is
//! behind the token check ([`auth`]). Modules import each other only
//! downwards: `routes` → handlers → `dto`, `extract`, `load`, `state`,
//! `error`; no handler imports another.

pub mod advice;
pub mod auth;
pub mod bounds;
pub mod cameras;
pub mod cells;
pub mod dto;
pub mod error;
pub mod estimates;
pub mod exports;
pub mod extract;
pub mod fair;
pub mod kinematics;
pub mod load;
pub mod openapi;
pub mod openapi_extra;
pub mod ops;
pub mod page;
pub mod points;
pub mod refusals;
pub mod replans;
pub mod responses;
pub mod robots;
pub mod routes;
pub mod sessions;
pub mod state;
pub mod trajectories;

pub use dto::rfc3339;
pub use error::{ApiError, Problem};
pub use ops::{Health, HealthUnavailable};
pub use routes::{control_router, router};
pub use state::{AppState, ControlListener};
