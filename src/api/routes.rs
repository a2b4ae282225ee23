//! The routes and the layers around them.

use std::time::Duration;

use axum::extract::DefaultBodyLimit;
use axum::http::{StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::trace::{DefaultOnFailure, TraceLayer};

use super::error::{self, ApiError};
use super::state::{AppState, ControlListener};
use super::{
    advice, auth, cameras, cells, estimates, exports, kinematics, load, openapi, ops, page, points,
    replans, robots, sessions, trajectories,
};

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

/// The application router.
pub fn router(state: AppState) -> Router {
    let limit = state.config.max_body_bytes;
    let timeout = Duration::from_secs(state.config.request_timeout.max(1));
    Router::new()
        .route("/", get(page::index))
        .route("/assets/{name}", get(page::assets))
        .route("/health", get(ops::health))
        .route("/openapi.json", get(openapi::openapi_json))
        .route("/v1/robots", get(robots::list).post(robots::create))
        .route("/v1/robots/{id}", get(robots::get_one))
        .route("/v1/kinematics/forward", post(kinematics::forward))
        .route("/v1/kinematics/inverse", post(kinematics::inverse))
        .route("/v1/cameras/project", post(cameras::project))
        .route("/v1/cameras/unproject", post(cameras::unproject))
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
