//! The one error type of the HTTP layer, rendered as RFC 9457
//! `application/problem+json` with a stable snake_case `code`.
//!
//! Every code, its HTTP status and its title are rows of one table,
//! [`ERROR_TABLE`] (its documentation lists them): [`ApiError`]'s rendering
//! and [`problem_for_status`] (errors answered below the handlers) both look
//! their status and title up there.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::app;
use crate::core;
use crate::session;

/// RFC 9457 problem details.
#[derive(Debug, Clone, Serialize, serde::Deserialize, ToSchema)]
pub struct Problem {
    /// URI identifying the problem type (`urn:recal:problem:<code>`).
    #[serde(rename = "type")]
    #[schema(example = "urn:recal:problem:degenerate_points")]
    pub kind: String,
    /// Short summary of the problem type.
    #[schema(example = "Degenerate points")]
    pub title: String,
    /// HTTP status code.
    #[schema(example = 422)]
    pub status: u16,
    /// What went wrong in this request, naming the field and the reason.
    #[schema(example = "current: the points are collinear (singular values 2.0e2, 1.1e-13 mm)")]
    pub detail: String,
    /// Stable machine-readable code.
    #[schema(example = "degenerate_points")]
    pub code: String,
    /// The offending field, as a JSON path, when one is known.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(example = "samples[3].joints")]
    pub field: Option<String>,
}

/// One row of [`ERROR_TABLE`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorRow {
    /// Stable machine-readable `code` (also the last part of the `type` URN).
    pub code: &'static str,
    /// HTTP status.
    pub status: u16,
    /// Short summary of the problem type (`title`).
    pub title: &'static str,
    /// Whether this is the code of a bare status answered below the handlers
    /// ([`problem_for_status`]); at most one row per status.
    pub for_status: bool,
    /// When it is returned.
    pub when: &'static str,
}

/// Builds [`ERROR_TABLE`] and its documentation from the same rows.
macro_rules! error_table {
    ($($code:literal, $status:literal, $title:literal, $for_status:literal, $when:literal;)*) => {
        /// Every error `code` with its HTTP status and title. A row marked
        /// "below" also answers that bare status when a layer below the
        /// handlers (routing, body limit, timeout, load shedding) refuses a
        /// request ([`problem_for_status`]); other 5xx statuses answer
        /// `internal`, other 4xx `http_error` ("HTTP error").
        ///
        /// | code | status | title | below | when |
        /// |---|---|---|---|---|
        $(#[doc = concat!("| `", $code, "` | ", $status, " | ", $title, " | ", $for_status, " | ", $when, " |")])*
        pub const ERROR_TABLE: &[ErrorRow] = &[$(ErrorRow {
            code: $code,
            status: $status,
            title: $title,
            for_status: $for_status,
            when: $when,
        },)*];
    };
}

error_table! {
    "invalid_input", 422, "Invalid input", true, "a field is out of its domain (the `field` member names it)";
    "malformed_json", 400, "Malformed JSON", false, "the body is not JSON";
    "bad_request", 400, "Bad request", true, "a lower layer refused the request (e.g. a path parameter that does not parse)";
    "invalid_header", 400, "Invalid header", false, "a header (e.g. `Idempotency-Key`) is malformed";
    "unauthorized", 401, "Unauthorized", true, "no valid bearer token";
    "forbidden", 403, "Forbidden", true, "the token does not give access to this cell";
    "not_found", 404, "Not found", true, "unknown route, robot, session or replan";
    "method_not_allowed", 405, "Method not allowed", true, "the route exists with other methods";
    "request_timeout", 408, "Request timeout", true, "the request took longer than the server allows";
    "no_estimate", 409, "No estimate", false, "a replan before any estimate";
    "payload_too_large", 413, "Payload too large", true, "the body is over the configured limit";
    "unsupported_media_type", 415, "Unsupported media type", true, "the body is not `application/json`";
    "degenerate_points", 422, "Degenerate points", false, "the data do not determine T_bb1";
    "singular", 422, "Singular problem", false, "a linear system is singular for this data";
    "not_converged", 422, "Not converged", false, "an iteration stopped before its tolerance";
    "unreachable", 422, "Unreachable", false, "a pose is out of the robot's reach or limits";
    "not_visible", 422, "Not visible", false, "a point has no image: behind the camera, or not beyond its port's outer surface (the `field` member names it)";
    "idempotency_conflict", 422, "Idempotency key conflict", false, "the same `Idempotency-Key` with another body";
    "estimate_not_accepted", 422, "Estimate not accepted", false, "the estimate asked for may not drive motion";
    "not_a_transform", 422, "Not a transform", false, "the estimate asked for calibrates the robot or its tool (methods `kinematic`, `tcp`): it has no T_bb1 to replan, export or advise with";
    "internal", 500, "Internal server error", true, "a bug: the detail stays in the log";
    "service_unavailable", 503, "Service unavailable", true, "a layer below the handlers answered 503";
    "database_unavailable", 503, "Database unavailable", false, "the database cannot be reached within `--database-timeout`: retry after `Retry-After` s";
    "overloaded", 503, "Overloaded", false, "the server sheds load: retry later";
}

/// The row of `code`. Every code [`ApiError`] uses is in the table (a test
/// checks it); an unknown one reads as `internal`.
pub fn error_row(code: &str) -> &'static ErrorRow {
    ERROR_TABLE
        .iter()
        .find(|r| r.code == code)
        .unwrap_or_else(internal_row)
}

fn internal_row() -> &'static ErrorRow {
    ERROR_TABLE
        .iter()
        .find(|r| r.code == "internal")
        .expect("the error table has an internal row")
}

/// Code and title answering a bare HTTP status (see [`ERROR_TABLE`]).
fn row_for_status(status: u16) -> (&'static str, &'static str) {
    match ERROR_TABLE
        .iter()
        .find(|r| r.for_status && r.status == status)
    {
        Some(r) => (r.code, r.title),
        None if status >= 500 => {
            let r = internal_row();
            (r.code, r.title)
        }
        None => ("http_error", "HTTP error"),
    }
}

/// `Retry-After` (s) of 503 `database_unavailable`.
pub const DATABASE_RETRY_AFTER: u32 = 1;

/// Errors of the HTTP layer.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    MalformedJson(String),
    #[error("{header}: {reason}")]
    InvalidHeader { header: String, reason: String },
    #[error("expected a body with content type application/json")]
    UnsupportedMediaType,
    #[error("the body is larger than the limit of {limit} bytes")]
    PayloadTooLarge { limit: usize },
    #[error("{what} {id:?} not found")]
    NotFound { what: &'static str, id: String },
    #[error("no route for {0}")]
    NoRoute(String),
    #[error("method not allowed on this route")]
    MethodNotAllowed,
    #[error("{0}")]
    Degenerate(String),
    #[error("{0}")]
    Singular(String),
    #[error("{0}")]
    NotConverged(String),
    #[error("{detail}")]
    Unreachable {
        detail: String,
        /// The trajectory sample at fault, as a JSON path.
        field: Option<String>,
    },
    #[error("{field}: {reason}")]
    NotVisible { field: String, reason: String },
    #[error("Idempotency-Key {0:?} was already used with a different body")]
    IdempotencyConflict(String),
    #[error("the session has no estimate yet: POST /v1/sessions/{0}/estimate first")]
    NoEstimate(String),
    #[error("estimate {0} was not accepted by the session's acceptance criteria (see its `rejections`); give \"force\": true to use it anyway")]
    EstimateNotAccepted(String),
    #[error("{0}")]
    NotATransform(String),
    #[error("the database cannot be reached now; retry after `Retry-After` seconds")]
    Unavailable,
    /// No valid token; `invalid_token` when one was given but is not known
    /// (or revoked).
    #[error("{reason}")]
    Unauthorized { reason: String, invalid_token: bool },
    #[error("{0}")]
    Forbidden(String),
    #[error("the CPU workers and their queue are full; retry after {retry_after} s")]
    Overloaded { retry_after: u64 },
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    /// Shorthand for [`ApiError::Invalid`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ApiError::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Prefixes the field of an `Invalid` (or `NotVisible`) error with `prefix` (e.g. the
    /// request member it came from).
    pub fn within(self, prefix: &str) -> Self {
        match self {
            ApiError::Invalid { field, reason } => ApiError::Invalid {
                field: join_field(prefix, &field),
                reason,
            },
            ApiError::NotVisible { field, reason } => ApiError::NotVisible {
                field: join_field(prefix, &field),
                reason,
            },
            other => other,
        }
    }

    /// The code of this error (a row of [`ERROR_TABLE`]).
    pub fn code(&self) -> &'static str {
        use ApiError::*;
        match self {
            Invalid { .. } => "invalid_input",
            MalformedJson(_) => "malformed_json",
            InvalidHeader { .. } => "invalid_header",
            UnsupportedMediaType => "unsupported_media_type",
            PayloadTooLarge { .. } => "payload_too_large",
            NotFound { .. } | NoRoute(_) => "not_found",
            MethodNotAllowed => "method_not_allowed",
            Degenerate(_) => "degenerate_points",
            Singular(_) => "singular",
            NotConverged(_) => "not_converged",
            Unreachable { .. } => "unreachable",
            NotVisible { .. } => "not_visible",
            IdempotencyConflict(_) => "idempotency_conflict",
            NoEstimate(_) => "no_estimate",
            EstimateNotAccepted(_) => "estimate_not_accepted",
            NotATransform(_) => "not_a_transform",
            Unauthorized { .. } => "unauthorized",
            Forbidden(_) => "forbidden",
            Overloaded { .. } => "overloaded",
            Unavailable => "database_unavailable",
            Internal(_) => "internal",
        }
    }

    fn parts(&self) -> (StatusCode, &'static str, &'static str) {
        let row = error_row(self.code());
        let status = StatusCode::from_u16(row.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        (status, row.code, row.title)
    }

    /// The problem document for this error.
    pub fn problem(&self) -> Problem {
        let (status, code, title) = self.parts();
        let detail = match self {
            ApiError::Internal(_) => "an internal error occurred; it has been logged".to_string(),
            other => other.to_string(),
        };
        let field = match self {
            ApiError::Invalid { field, .. } => Some(field.clone()),
            ApiError::InvalidHeader { header, .. } => Some(header.clone()),
            ApiError::Unreachable { field, .. } => field.clone(),
            ApiError::NotVisible { field, .. } => Some(field.clone()),
            _ => None,
        };
        Problem {
            kind: format!("urn:recal:problem:{code}"),
            title: title.to_string(),
            status: status.as_u16(),
            detail,
            code: code.to_string(),
            field,
        }
    }
}

/// `a.b`, `a[0]` style joining of JSON paths.
pub use crate::session::join_field;

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(detail) = &self {
            tracing::error!(%detail, "internal error");
        }
        let problem = self.problem();
        let status =
            StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let body = serde_json::to_vec(&problem).unwrap_or_default();
        let mut resp = (status, body).into_response();
        resp.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        match &self {
            // RFC 6750 §3.
            ApiError::Unauthorized { invalid_token, .. } => {
                resp.headers_mut().insert(
                    header::WWW_AUTHENTICATE,
                    HeaderValue::from_static(if *invalid_token {
                        "Bearer realm=\"recal\", error=\"invalid_token\""
                    } else {
                        "Bearer realm=\"recal\""
                    }),
                );
            }
            ApiError::Overloaded { retry_after } => {
                resp.headers_mut()
                    .insert(header::RETRY_AFTER, HeaderValue::from(*retry_after));
            }
            ApiError::Unavailable => {
                resp.headers_mut()
                    .insert(header::RETRY_AFTER, HeaderValue::from(DATABASE_RETRY_AFTER));
            }
            _ => {}
        }
        resp
    }
}

impl From<core::Error> for ApiError {
    fn from(e: core::Error) -> Self {
        use core::Error as E;
        match e {
            E::Degenerate { .. } => ApiError::Degenerate(e.to_string()),
            E::Singular { .. } => ApiError::Singular(e.to_string()),
            E::NotConverged { .. } => ApiError::NotConverged(e.to_string()),
            E::InvalidInput { field, reason } => ApiError::Invalid { field, reason },
            E::NotVisible { field, reason } => ApiError::NotVisible { field, reason },
            E::Unreachable { sample, .. } => ApiError::Unreachable {
                detail: e.to_string(),
                field: sample.map(|k| format!("trajectory[{k}]")),
            },
        }
    }
}

impl From<session::Error> for ApiError {
    fn from(e: session::Error) -> Self {
        match e {
            session::Error::Core(c) => c.into(),
            session::Error::Invalid { field, reason } => ApiError::Invalid { field, reason },
            session::Error::NotAccepted { id } => ApiError::EstimateNotAccepted(id),
            e @ session::Error::NotATransform { .. } => ApiError::NotATransform(e.to_string()),
        }
    }
}

impl From<app::Error> for ApiError {
    fn from(e: app::Error) -> Self {
        use app::Error as E;
        match e {
            E::Session(s) => s.into(),
            E::NotFound { what, id } => ApiError::NotFound { what, id },
            E::NoEstimate(id) => ApiError::NoEstimate(id),
            E::IdempotencyConflict(key) => ApiError::IdempotencyConflict(key),
            E::Unreachable { detail, field } => ApiError::Unreachable { detail, field },
            E::Forbidden(why) => ApiError::Forbidden(why),
            E::Unauthorized {
                reason,
                invalid_token,
            } => ApiError::Unauthorized {
                reason,
                invalid_token,
            },
            E::Overloaded { retry_after } => ApiError::Overloaded { retry_after },
            E::Storage(e) => e.into(),
            E::Internal(detail) => ApiError::Internal(detail),
        }
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        match e {
            sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => {
                tracing::error!(error = %e, "database unavailable");
                ApiError::Unavailable
            }
            other => ApiError::Internal(format!("database: {other}")),
        }
    }
}

/// A problem+json response for an error answered by a layer below the
/// handlers (a framework rejection that was not already a problem), with
/// `detail` from its body; 5xx details stay in the log.
pub fn problem_for_status(status: StatusCode, detail: String) -> Response {
    let (code, title) = row_for_status(status.as_u16());
    let detail = if status.is_server_error() {
        tracing::error!(%status, %detail, "error response from a lower layer");
        "an internal error occurred; it has been logged".to_string()
    } else if detail.is_empty() {
        title.to_string()
    } else {
        detail
    };
    let problem = Problem {
        kind: format!("urn:recal:problem:{code}"),
        title: title.to_string(),
        status: status.as_u16(),
        detail,
        code: code.to_string(),
        field: None,
    };
    let mut resp = (status, serde_json::to_vec(&problem).unwrap_or_default()).into_response();
    resp.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/problem+json"),
    );
    resp
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_unique_and_one_row_answers_each_status() {
        for (i, a) in ERROR_TABLE.iter().enumerate() {
            assert!(StatusCode::from_u16(a.status).is_ok(), "{}", a.code);
            for b in &ERROR_TABLE[i + 1..] {
                assert_ne!(a.code, b.code);
                assert!(
                    !(a.for_status && b.for_status && a.status == b.status),
                    "{} {}",
                    a.code,
                    b.code
                );
            }
        }
    }

    #[test]
    fn every_api_error_renders_its_table_row() {
        let all = [
            ApiError::invalid("f", "r"),
            ApiError::MalformedJson("x".into()),
            ApiError::InvalidHeader {
                header: "h".into(),
                reason: "r".into(),
            },
            ApiError::UnsupportedMediaType,
            ApiError::PayloadTooLarge { limit: 1 },
            ApiError::NotFound {
                what: "robot",
                id: "x".into(),
            },
            ApiError::NoRoute("/x".into()),
            ApiError::MethodNotAllowed,
            ApiError::Degenerate("d".into()),
            ApiError::Singular("s".into()),
            ApiError::NotConverged("n".into()),
            ApiError::Unreachable {
                detail: "u".into(),
                field: None,
            },
            ApiError::NotVisible {
                field: "points[0]".into(),
                reason: "r".into(),
            },
            ApiError::IdempotencyConflict("k".into()),
            ApiError::NoEstimate("s".into()),
            ApiError::NotATransform("n".into()),
            ApiError::Unavailable,
            ApiError::Internal("bug".into()),
        ];
        for e in &all {
            let row = ERROR_TABLE
                .iter()
                .find(|r| r.code == e.code())
                .unwrap_or_else(|| panic!("{} is not in the table", e.code()));
            let p = e.problem();
            assert_eq!(
                (p.status, p.title.as_str(), p.code.as_str()),
                (row.status, row.title, row.code)
            );
            assert_eq!(p.kind, format!("urn:recal:problem:{}", row.code));
        }
    }

    #[test]
    fn bare_statuses_answer_as_before() {
        for (status, code) in [
            (400, "bad_request"),
            (404, "not_found"),
            (405, "method_not_allowed"),
            (408, "request_timeout"),
            (413, "payload_too_large"),
            (415, "unsupported_media_type"),
            (422, "invalid_input"),
            (503, "service_unavailable"),
            (500, "internal"),
            (502, "internal"),
            (409, "http_error"),
            (418, "http_error"),
        ] {
            assert_eq!(row_for_status(status).0, code, "{status}");
        }
    }
}
