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
//! Cell tokens look like `rcl_<id>_<secret>`: the id part finds the stored
//! row, and the SHA-256 of the whole token is compared with the stored hash
//! in constant time. The admin token is compared the same way with its
//! hash, computed once at start-up; neither is ever stored.

use std::collections::HashMap;

use axum::extract::{FromRequestParts, MatchedPath, Path, Request, State};
use axum::http::{header, request::Parts, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::RequestPartsExt;
use rand::RngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::error::ApiError;
use super::AppState;

/// Token id recorded as `created_by` for writes made with the admin token.
pub const ADMIN_TOKEN_ID: &str = "admin";

/// Prefix of cell tokens.
pub const TOKEN_PREFIX: &str = "rcl_";

/// What a caller may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Read its cell's data (and run pure computations).
    Read,
    /// Read and write its cell's data.
    Write,
    /// Everything, every cell (the admin token, or open mode).
    Admin,
}

impl Scope {
    /// `read` / `write` as stored for cell tokens.
    pub fn parse(s: &str) -> Option<Scope> {
        match s {
            "read" => Some(Scope::Read),
            "write" => Some(Scope::Write),
            _ => None,
        }
    }
}

/// The authenticated caller of a request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The caller's cell (`None` for the admin).
    pub cell: Option<String>,
    pub scope: Scope,
    /// Id of the token used (`admin` for the admin token; `None` in open
    /// mode), recorded as `created_by` on every stored write.
    pub token_id: Option<String>,
}

impl Caller {
    /// The caller when no admin token is configured.
    pub fn open() -> Caller {
        Caller {
            cell: None,
            scope: Scope::Admin,
            token_id: None,
        }
    }

    /// The admin token's caller.
    pub fn admin() -> Caller {
        Caller {
            cell: None,
            scope: Scope::Admin,
            token_id: Some(ADMIN_TOKEN_ID.to_string()),
        }
    }

    pub fn is_admin(&self) -> bool {
        self.scope == Scope::Admin
    }

    /// Whether data owned by `owner` (`None`: the admin's) is visible.
    pub fn sees(&self, owner: Option<&str>) -> bool {
        self.is_admin() || (owner.is_some() && owner == self.cell.as_deref())
    }

    /// The cell lists are cut to: `None` (all) for the admin.
    pub fn list_filter(&self) -> Option<&str> {
        if self.is_admin() {
            None
        } else {
            self.cell.as_deref()
        }
    }

    /// The token id to record on a write.
    pub fn created_by(&self) -> Option<String> {
        self.token_id.clone()
    }
}

impl<S: Send + Sync> FromRequestParts<S> for Caller {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, Self::Rejection> {
        parts.extensions.get::<Caller>().cloned().ok_or_else(|| {
            ApiError::Internal("no caller: the route is not behind the auth layer".into())
        })
    }
}

/// The auth configuration: the admin token's hash, if any. Token rows
/// are the database's to read ([`crate::db::Db::token`]): it never
/// answers a row older than a revocation, on any instance.
#[derive(Clone, Default)]
pub struct Auth {
    admin_hash: Option<[u8; 32]>,
}

impl std::fmt::Debug for Auth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Auth")
            .field("enabled", &self.admin_hash.is_some())
            .finish()
    }
}

fn sha256(s: &str) -> [u8; 32] {
    Sha256::digest(s.as_bytes()).into()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

impl Auth {
    /// Auth with this admin token, or open mode without one.
    pub fn new(admin_token: Option<&str>) -> Auth {
        Auth {
            admin_hash: admin_token.map(sha256),
        }
    }

    /// Whether tokens are required.
    pub fn enabled(&self) -> bool {
        self.admin_hash.is_some()
    }

    fn is_admin_token(&self, token: &str) -> bool {
        match &self.admin_hash {
            Some(h) => bool::from(sha256(token).ct_eq(h)),
            None => false,
        }
    }
}

/// A new cell token: its id (`tok_…`), the secret shown once, and the hash
/// to store.
pub struct NewToken {
    pub id: String,
    pub secret: String,
    pub hash: String,
}

/// Makes a cell token from the operating system's random source (128 bits
/// of id, 256 bits of secret).
pub fn new_token() -> NewToken {
    let mut id = [0u8; 16];
    let mut secret = [0u8; 32];
    rand::rngs::OsRng.fill_bytes(&mut id);
    rand::rngs::OsRng.fill_bytes(&mut secret);
    let id_part = hex(&id);
    let token = format!("{TOKEN_PREFIX}{id_part}_{}", hex(&secret));
    NewToken {
        id: format!("tok_{id_part}"),
        hash: hash_token(&token),
        secret: token,
    }
}

/// Hex SHA-256 of a token, as stored.
pub fn hash_token(token: &str) -> String {
    hex(&sha256(token))
}

/// The token id a cell token names, if it has the cell-token shape.
fn token_id_of(token: &str) -> Option<String> {
    let rest = token.strip_prefix(TOKEN_PREFIX)?;
    let (id, secret) = rest.split_once('_')?;
    let ok = id.len() == 32
        && secret.len() == 64
        && id
            .bytes()
            .chain(secret.bytes())
            .all(|b| b.is_ascii_hexdigit());
    ok.then(|| format!("tok_{id}"))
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

/// The caller a token stands for.
async fn caller_of(state: &AppState, token: &str) -> Result<Caller, ApiError> {
    if state.auth.is_admin_token(token) {
        return Ok(Caller::admin());
    }
    let invalid = || ApiError::Unauthorized {
        reason: "the token is not valid (unknown or revoked)".into(),
        invalid_token: true,
    };
    let id = token_id_of(token).ok_or_else(invalid)?;
    let rec = state.db.token(&id).await?.ok_or_else(invalid)?;
    let presented = hash_token(token);
    let same: bool = presented.as_bytes().ct_eq(rec.hash.as_bytes()).into();
    if !same || rec.revoked_at.is_some() {
        return Err(invalid());
    }
    let scope = Scope::parse(&rec.scope)
        .ok_or_else(|| ApiError::Internal(format!("stored token scope {:?}", rec.scope)))?;
    Ok(Caller {
        cell: Some(rec.cell_id),
        scope,
        token_id: Some(rec.id),
    })
}

/// Routes a read token may POST to: computations that store nothing.
fn is_pure_computation(route: &str) -> bool {
    route.starts_with("/v1/kinematics/")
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
        "sessions" => ("session", super::sessions::owner_of(state, id).await?),
        "robots" => ("robot", state.db.robot_owner(id).await?),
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
    let caller = if state.auth.enabled() {
        let found = match bearer(&parts) {
            Ok(token) => caller_of(&state, token).await,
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
    fn tokens_have_their_shape_and_hash() {
        let t = new_token();
        assert!(t.secret.starts_with(TOKEN_PREFIX));
        assert_eq!(token_id_of(&t.secret).as_deref(), Some(t.id.as_str()));
        assert_eq!(t.hash, hash_token(&t.secret));
        assert_eq!(t.hash.len(), 64);
        assert!(!t.hash.contains(&t.secret[4..]));
        let u = new_token();
        assert_ne!(t.secret, u.secret);
        assert_ne!(t.id, u.id);
        assert_eq!(token_id_of("rcl_short_x"), None);
        assert_eq!(token_id_of("Bearer"), None);
    }

    #[test]
    fn visibility() {
        let a = Caller {
            cell: Some("cel_a".into()),
            scope: Scope::Write,
            token_id: Some("tok_1".into()),
        };
        assert!(a.sees(Some("cel_a")));
        assert!(!a.sees(Some("cel_b")));
        assert!(!a.sees(None));
        assert_eq!(a.list_filter(), Some("cel_a"));
        assert!(Caller::admin().sees(Some("cel_b")));
        assert!(Caller::admin().sees(None));
        assert_eq!(Caller::admin().list_filter(), None);
    }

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

    #[test]
    fn admin_token_compares_by_hash() {
        let auth = Auth::new(Some("0123456789abcdef-admin"));
        assert!(auth.enabled());
        assert!(auth.is_admin_token("0123456789abcdef-admin"));
        assert!(!auth.is_admin_token("0123456789abcdef-admiN"));
        assert!(!Auth::new(None).is_admin_token(""));
    }
}
