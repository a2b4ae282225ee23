//! The HTTP/JSON service (API.md): routes, DTOs, the problem+json error
//! type, the JSON extractor, the OpenAPI document and the bound on CPU work.
//!
//! Handlers translate DTO → session/core → db → DTO and nothing else; CPU
//! work runs on the blocking pool behind a bounded queue ([`load`]); every
//! `/v1` route is behind the token check ([`auth`]).

use std::sync::Arc;
use std::time::Duration;

use axum::extract::{DefaultBodyLimit, State};
use axum::http::{StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::trace::{DefaultOnFailure, TraceLayer};

use crate::config::Config;
use crate::db::Db;

pub mod advice;
pub mod auth;
pub mod cells;
pub mod convert;
pub mod dto;
pub mod dto_estimate;
pub mod error;
pub mod estimates;
pub mod exports;
pub mod extract;
pub mod fair;
pub mod kinematics;
pub mod load;
pub mod openapi;
pub mod openapi_extra;
pub mod page;
pub mod points;
pub mod replans;
pub mod responses;
pub mod robots;
pub mod sessions;
pub mod trajectories;

pub use error::{ApiError, Problem};

/// Shared state of the handlers.
#[derive(Clone)]
pub struct AppState {
    pub db: Db,
    pub config: Arc<Config>,
    /// The CPU workers and their bounded queue.
    pub cpu: Arc<load::CpuQueue>,
    /// Turns for measurement uploads (see [`fair`]).
    pub ingest: Arc<fair::FairGate>,
    /// The admin token's hash (auth on) or open mode.
    pub auth: Arc<auth::Auth>,
    /// The fixed part of recently used sessions (uploads, estimates,
    /// replans, the owner check).
    pub fixed: Arc<sessions::FixedCache>,
}

impl AppState {
    /// State over an open database.
    pub fn new(db: Db, config: Config) -> Self {
        let cpu = load::CpuQueue::new(config.cpu_workers, config.queue_len());
        let auth = auth::Auth::new(config.admin_token.as_ref().map(|s| s.0.as_str()));
        let ingest = fair::FairGate::new(config.ingest_concurrency, load::INGEST_MAX_WAITING);
        AppState {
            db,
            config: Arc::new(config),
            cpu: Arc::new(cpu),
            ingest,
            auth: Arc::new(auth),
            fixed: Arc::default(),
        }
    }

    /// Runs CPU-bound `f` on the blocking pool once a worker is free; 503
    /// `overloaded` at once when the queue is full.
    pub async fn compute<T, F>(&self, f: F) -> Result<T, ApiError>
    where
        F: FnOnce() -> Result<T, ApiError> + Send + 'static,
        T: Send + 'static,
    {
        self.cpu.run(f).await
    }
}

/// `GET /health`: 200 when the database answers (naming its engine),
/// else 503 with `"database": "unreachable"`, within the database timeout.
#[utoipa::path(get, path = "/health", tag = "operations",
    responses((status = 200, description = "The service and its database answer", body = Health),
              (status = 503, description = "The database cannot be reached (`database_unavailable`, `\"database\": \"unreachable\"`); retry after `Retry-After` s",
               body = HealthUnavailable, content_type = "application/problem+json",
               headers(("Retry-After" = u32, description = "Seconds to wait before asking again")))))]
pub async fn health(State(state): State<AppState>) -> Response {
    match state.db.ping().await {
        Ok(()) => Json(Health {
            status: "ok".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            database: state.db.engine().into(),
        })
        .into_response(),
        Err(e) => {
            tracing::warn!(error = %e, "health: the database does not answer");
            let problem = ApiError::Unavailable.problem();
            let body = HealthUnavailable {
                kind: problem.kind,
                title: problem.title,
                status: problem.status,
                detail: problem.detail,
                code: problem.code,
                database: "unreachable".into(),
                version: env!("CARGO_PKG_VERSION").into(),
            };
            let mut resp = (
                StatusCode::SERVICE_UNAVAILABLE,
                serde_json::to_vec(&body).unwrap_or_default(),
            )
                .into_response();
            let h = resp.headers_mut();
            h.insert(
                axum::http::header::CONTENT_TYPE,
                axum::http::HeaderValue::from_static("application/problem+json"),
            );
            h.insert(
                axum::http::header::RETRY_AFTER,
                axum::http::HeaderValue::from(error::DATABASE_RETRY_AFTER),
            );
            resp
        }
    }
}

/// Health answer.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct Health {
    /// `ok`.
    pub status: String,
    /// Service version.
    pub version: String,
    /// The storage engine, which answered: `sqlite` or `postgres`.
    #[schema(example = "sqlite")]
    pub database: String,
}

/// Health answer while the database cannot be reached: a problem
/// (`database_unavailable`) with the database's state.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct HealthUnavailable {
    /// `urn:recal:problem:database_unavailable`.
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    /// 503.
    pub status: u16,
    pub detail: String,
    /// `database_unavailable`.
    pub code: String,
    /// `unreachable`.
    #[schema(example = "unreachable")]
    pub database: String,
    /// Service version.
    pub version: String,
}

async fn openapi_json() -> Response {
    (
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        openapi::document_json(),
    )
        .into_response()
}

async fn no_route(uri: Uri) -> ApiError {
    ApiError::NoRoute(uri.path().to_string())
}

async fn method_not_allowed() -> ApiError {
    ApiError::MethodNotAllowed
}

/// Turns any error response that is not yet problem+json (a rejection by a
/// framework layer: path decoding, a timeout, ...) into one.
async fn problem_safety_net(req: axum::extract::Request, next: axum::middleware::Next) -> Response {
    let resp = next.run(req).await;
    let status = resp.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return resp;
    }
    let is_problem = resp
        .headers()
        .get(axum::http::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|ct| ct.starts_with("application/problem+json"));
    if is_problem {
        return resp;
    }
    let body = axum::body::to_bytes(resp.into_body(), 16 * 1024)
        .await
        .unwrap_or_default();
    error::problem_for_status(status, String::from_utf8_lossy(&body).trim().to_string())
}

fn panic_response(_: Box<dyn std::any::Any + Send + 'static>) -> Response {
    ApiError::Internal("a handler panicked".into()).into_response()
}

/// The router of the control listener (`--control-listen`): the same
/// routes, with requests marked [`ControlListener`].
pub fn control_router(state: AppState) -> Router {
    router(state).layer(axum::Extension(ControlListener))
}

/// Marks a request that came in on the control listener: its uploads are
/// urgent by default ([`fair::CONTROL_URGENCY`]).
#[derive(Debug, Clone, Copy)]
pub struct ControlListener;

/// The application router.
pub fn router(state: AppState) -> Router {
    let limit = state.config.max_body_bytes;
    let timeout = Duration::from_secs(state.config.request_timeout.max(1));
    Router::new()
        .route("/", get(page::index))
        .route("/assets/{name}", get(page::assets))
        .route("/health", get(health))
        .route("/openapi.json", get(openapi_json))
        .route("/v1/robots", get(robots::list).post(robots::create))
        .route("/v1/robots/{id}", get(robots::get_one))
        .route("/v1/kinematics/forward", post(kinematics::forward))
        .route("/v1/kinematics/inverse", post(kinematics::inverse))
        .route("/v1/trajectories", post(trajectories::trajectory))
        .route(
            "/v1/trajectories/cartesian",
            post(trajectories::cartesian_path),
        )
        .route("/v1/sessions", get(sessions::list).post(sessions::create))
        .route("/v1/sessions/{id}", get(sessions::get_one))
        .route(
            "/v1/sessions/{id}/measurements",
            post(sessions::measurements),
        )
        .route("/v1/sessions/{id}/estimate", post(sessions::estimate))
        .route("/v1/sessions/{id}/points", get(points::list))
        .route("/v1/sessions/{id}/replan", post(replans::replan_session))
        .route("/v1/sessions/{id}/advice", post(advice::advise))
        .route(
            "/v1/sessions/{id}/replans/{replan_id}",
            get(replans::get_replan),
        )
        .route("/v1/sessions/{id}/estimates", get(estimates::list))
        .route(
            "/v1/sessions/{id}/estimates/{estimate_id}",
            get(estimates::get_one),
        )
        .route(
            "/v1/sessions/{id}/estimates/{estimate_id}/export",
            get(exports::estimate),
        )
        .route(
            "/v1/sessions/{id}/replans/{replan_id}/export",
            get(exports::replan),
        )
        .route("/v1/cells", get(cells::list).post(cells::create))
        .route("/v1/cells/{id}/tokens", post(cells::create_token))
        .route(
            "/v1/cells/{id}/tokens/{token_id}",
            axum::routing::delete(cells::revoke_token),
        )
        // Every route above is behind the token check and the CPU
        // admission (which runs first, so a full queue is refused without
        // a database read); add routes ABOVE these lines (a route layer
        // covers only the routes before it).
        .route_layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::authenticate,
        ))
        .route_layer(axum::middleware::from_fn_with_state(
            state.clone(),
            load::admit,
        ))
        .fallback(no_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(limit))
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .layer(axum::middleware::from_fn(problem_safety_net))
        .layer(axum::middleware::from_fn(load::drain_unread))
        // A 5xx is not logged again here: internal errors are logged at
        // ERROR where they are made (ApiError, problem_safety_net), and
        // 503 `overloaded` is a summary warning of the CPU queue's.
        .layer(
            TraceLayer::new_for_http()
                .on_failure(DefaultOnFailure::new().level(tracing::Level::DEBUG)),
        )
        .with_state(state)
}

/// Status of a created resource with its JSON.
pub fn created<T: serde::Serialize>(body: T) -> (StatusCode, Json<T>) {
    (StatusCode::CREATED, Json(body))
}

/// RFC 3339 time (UTC, milliseconds) of a Unix-millisecond timestamp.
pub fn rfc3339(ms: i64) -> String {
    let t = std::time::UNIX_EPOCH + Duration::from_millis(ms.max(0) as u64);
    humantime::format_rfc3339_millis(t).to_string()
}
