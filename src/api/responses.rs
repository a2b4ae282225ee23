//! Error responses that several routes document in the same words, for
//! their `#[utoipa::path(responses(...))]` lists: each is one problem+json
//! response ([`Problem`]) with its status and description.

use super::Problem;

/// 404: the session of the path does not exist.
#[derive(utoipa::IntoResponses)]
#[response(
    status = 404,
    description = "Unknown session",
    content_type = "application/problem+json"
)]
pub struct UnknownSession(pub Problem);

/// 404: the robot named by id does not exist (or is another cell's).
#[derive(utoipa::IntoResponses)]
#[response(
    status = 404,
    description = "Unknown robot",
    content_type = "application/problem+json"
)]
pub struct UnknownRobot(pub Problem);

/// 409: the session has no estimate yet.
#[derive(utoipa::IntoResponses)]
#[response(
    status = 409,
    description = "No estimate yet (`no_estimate`)",
    content_type = "application/problem+json"
)]
pub struct NoEstimate(pub Problem);

/// 422: the request is not valid.
#[derive(utoipa::IntoResponses)]
#[response(
    status = 422,
    description = "Invalid input",
    content_type = "application/problem+json"
)]
pub struct InvalidInput(pub Problem);

/// 422: the request is not valid; the problem names the field.
#[derive(utoipa::IntoResponses)]
#[response(
    status = 422,
    description = "Invalid input (field named)",
    content_type = "application/problem+json"
)]
pub struct InvalidField(pub Problem);
