//! Errors of the use cases: the session layer's (bad input, numerical
//! failures, an estimate that may not drive motion) and what only a use
//! case can tell (not found, conflicts, the caller's rights, storage and
//! load). The API layer maps each to its problem+json row.

use crate::core;
use crate::session;

/// Errors of a use case.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Session(#[from] session::Error),
    #[error("{what} {id:?} not found")]
    NotFound { what: &'static str, id: String },
    /// A replan or advice before any estimate; the session's id.
    #[error("the session has no estimate yet: POST /v1/sessions/{0}/estimate first")]
    NoEstimate(String),
    /// The `Idempotency-Key` was used with another body.
    #[error("Idempotency-Key {0:?} was already used with a different body")]
    IdempotencyConflict(String),
    /// A pose out of reach, with the request member at fault.
    #[error("{detail}")]
    Unreachable {
        detail: String,
        field: Option<String>,
    },
    #[error("{0}")]
    Forbidden(String),
    /// No valid token; `invalid_token` when one was given but is not known
    /// (or revoked).
    #[error("{reason}")]
    Unauthorized { reason: String, invalid_token: bool },
    #[error("the CPU workers and their queue are full; retry after {retry_after} s")]
    Overloaded { retry_after: u64 },
    #[error("database: {0}")]
    Storage(#[from] sqlx::Error),
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<core::Error> for Error {
    fn from(e: core::Error) -> Self {
        Error::Session(session::Error::Core(e))
    }
}

impl Error {
    /// Shorthand for bad input naming `field`.
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Session(session::Error::invalid(field, reason))
    }

    /// A stored record that does not read back.
    pub fn internal(what: &str, e: impl std::fmt::Display) -> Self {
        Error::Internal(format!("{what}: {e}"))
    }
}

/// Result of a use case.
pub type Result<T> = std::result::Result<T, Error>;
