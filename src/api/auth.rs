//! Cells and tokens (API.md "Cells and tokens"): who is calling, and what
//! they may see.
//!
//! With an admin token configured every `/v1` request carries
//! `Authorization: Bearer <token>`; [`authenticate`] (a route layer, so it
//! knows the matched route and its path parameters) turns it into a
//! [`Caller`] kept in the request's extensions:
//! - no token, or one that is unknown or revoked → 401 `unauthorized` with
//!   `WWW-Authenticate: Bearer` (RFC 6750);
//! - a cell token on `/v1/cells…` (admin only), or a read token on a
//!   write → 403 `forbidden`. Writes are the requests that store something:
//!   every method but GET/HEAD, except the pure computations of
//!   `/v1/kinematics` and `/v1/trajectories`, which read tokens may call;
//! - a session (and so its measurements, estimates and replans) or a
//!   stored robot of another cell → 404 `not_found`, exactly as if it did
//!   not exist.
//!
//! Without an admin token the service runs open (the start-up refuses any
//! address that is not loopback) and every caller is the admin.
//!
//! The token check itself (hashes, the stored rows, revocation) is
//! [`crate::app::tokens`]; this module reads the header and the route.

use std::collections::HashMap;

use axum::extract::{FromRequestParts, MatchedPath, Path, Request, State};
use axum::http::{header, request::Parts, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::RequestPartsExt;

use super::error::ApiError;
use super::state::AppState;
use crate::app::{self, Caller, Scope};

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        parts.extensions.get::<Caller>().cloned().ok_or_else(|| {
            ApiError::Internal("no caller: the route is not behind the auth layer".into())
        })
    }
}

fn bearer(parts: &Parts) -> Result<&str, ApiError> {
    let missing = || ApiError::Unauthorized {
        reason:
            "this service needs `Authorization: Bearer <token>` (a cell token, or the admin token)"
                .into(),
        invalid_token: false,
    };
    let value = parts
        .headers
        .get(header::AUTHORIZATION)
        .ok_or_else(missing)?;
    let value = value.to_str().map_err(|_| missing())?;
    let (scheme, token) = value.trim().split_once(' ').ok_or_else(missing)?;
    if !scheme.eq_ignore_ascii_case("bearer") {
        return Err(missing());
    }
    let token = token.trim();
    if token.is_empty() {
        return Err(missing());
    }
    Ok(token)
}

/// Routes a read token may POST to: computations that store nothing.
fn is_pure_computation(route: &str) -> bool {
    route.starts_with("/v1/kinematics/")
        || route.starts_with("/v1/cameras/")
        || route.starts_with("/v1/trajectories")
        || (route.starts_with("/v1/sessions/{id}/") && route.ends_with("/advice"))
}

fn is_write(method: &Method, route: &str) -> bool {
    !(method == Method::GET || method == Method::HEAD || is_pure_computation(route))
}

/// Checks the caller against the route: scope, admin routes, and the owner
/// of the session or robot the path names.
async fn authorize(
    state: &AppState,
    caller: &Caller,
    method: &Method,
    route: &str,
    params: &HashMap<String, String>,
) -> Result<(), ApiError> {
    if route.starts_with("/v1/cells") && !caller.is_admin() {
        return Err(ApiError::Forbidden(
            "cells and tokens are managed with the admin token".into(),
        ));
    }
    if caller.scope == Scope::Read && is_write(method, route) {
        return Err(ApiError::Forbidden(
            "this token may only read; use a write token of the cell".into(),
        ));
    }
    if caller.is_admin() {
        return Ok(());
    }
    // `/v1/sessions/{x}/…` and `/v1/robots/{x}/…`, whatever the parameter
    // is called: the owner of the session or robot it names.
    let segments: Vec<&str> = route.split('/').collect();
    let (Some(kind), Some(param)) = (segments.get(2), segments.get(3)) else {
        return Ok(());
    };
    let Some(name) = param.strip_prefix('{').and_then(|p| p.strip_suffix('}')) else {
        return Ok(());
    };
    let Some(id) = params.get(name) else {
        return Ok(());
    };
    let (what, owner) = match *kind {
        "sessions" => ("session", app::sessions::owner_of(&state.app, id).await?),
        "robots" => ("robot", app::robots::owner_of(&state.app, id).await?),
        _ => return Ok(()),
    };
    match owner {
        Some(owner) if !caller.sees(owner.as_deref()) => Err(ApiError::NotFound {
            what,
            id: id.clone(),
        }),
        // Unknown ids are the handler's 404.
        _ => Ok(()),
    }
}

/// Route layer: authenticates and authorises every `/v1` request, and puts
/// the [`Caller`] in its extensions. `/health`, `/openapi.json` and other
/// routes outside `/v1` pass without a token.
pub async fn authenticate(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let (mut parts, body) = req.into_parts();
    let route = parts
        .extract::<MatchedPath>()
        .await
        .map(|m| m.as_str().to_string())
        .unwrap_or_else(|_| parts.uri.path().to_string());
    if !(route == "/v1" || route.starts_with("/v1/")) {
        return next.run(Request::from_parts(parts, body)).await;
    }
    let caller = if state.app.tokens.enabled() {
        let found = match bearer(&parts) {
            Ok(token) => app::tokens::caller_of(&state.app, token)
                .await
                .map_err(ApiError::from),
            Err(e) => Err(e),
        };
        match found {
            Ok(c) => c,
            Err(e) => return e.into_response(),
        }
    } else {
        Caller::open()
    };
    let params = parts
        .extract::<Path<HashMap<String, String>>>()
        .await
        .map(|Path(p)| p)
        .unwrap_or_default();
    if let Err(e) = authorize(&state, &caller, &parts.method, &route, &params).await {
        return e.into_response();
    }
    parts.extensions.insert(caller);
    next.run(Request::from_parts(parts, body)).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_and_computations() {
        assert!(is_write(&Method::POST, "/v1/sessions"));
        assert!(is_write(&Method::POST, "/v1/sessions/{id}/estimate"));
        assert!(is_write(
            &Method::DELETE,
            "/v1/cells/{id}/tokens/{token_id}"
        ));
        assert!(!is_write(&Method::GET, "/v1/sessions"));
        assert!(!is_write(&Method::POST, "/v1/kinematics/forward"));
        assert!(!is_write(&Method::POST, "/v1/trajectories/cartesian"));
    }
}
