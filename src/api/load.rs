//! Load: admission to the bounded queue in front of the CPU workers
//! (API.md "Load"; the queue is [`crate::app::cpu`]), the turns of
//! measurement uploads, and the draining of request bodies a handler left
//! unread.
//!
//! CPU-bound requests (estimates, replans, advice, kinematics, trajectories;
//! see [`is_cpu_route`]) take one of `workers + queue` places when they
//! arrive, before their token is checked or their body read ([`admit`]); a
//! request that finds every place taken is refused at once with 503
//! `overloaded` and `Retry-After` (no database read, its body not parsed;
//! a client waiting on `Expect: 100-continue` is not even asked for it,
//! see [`drain_unread`]). No request waits behind an unbounded line, and
//! `GET /health` never enters it.

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use super::error::ApiError;
use super::state::{AppState, ControlListener};
use crate::app::cpu::{Refusals, RETRY_AFTER_SECS};
use axum::body::{Body, Bytes, HttpBody};
use axum::extract::Request;
use axum::middleware::Next;
use axum::response::Response;

/// A JSON answer already serialized: made inside a [`CpuQueue::run`] job,
/// so that a large answer (the poses and Jacobians of 100,000 joint
/// vectors are megabytes) is written on the blocking pool, not by a
/// runtime thread that `/health` needs.
#[derive(Debug)]
pub struct JsonBytes(pub Bytes);

impl JsonBytes {
    /// `value` as JSON.
    pub fn of<T: serde::Serialize>(value: &T) -> Result<Self, ApiError> {
        serde_json::to_vec(value)
            .map(|v| JsonBytes(Bytes::from(v)))
            .map_err(|e| ApiError::Internal(format!("serializing the answer: {e}")))
    }
}

impl axum::response::IntoResponse for JsonBytes {
    fn into_response(self) -> Response {
        (
            [(axum::http::header::CONTENT_TYPE, "application/json")],
            self.0,
        )
            .into_response()
    }
}

/// Whether a route (its matched path) does CPU-bound work.
pub fn is_cpu_route(route: &str) -> bool {
    route.starts_with("/v1/kinematics/")
        || route.starts_with("/v1/cameras/")
        || route.starts_with("/v1/trajectories")
        || (route.starts_with("/v1/sessions/{id}/")
            && (route.ends_with("/estimate")
                || route.ends_with("/replan")
                || route.ends_with("/advice")))
}

/// Route layer: a CPU-bound request takes its place in the line before
/// anything else is done with it, and keeps it until it is answered; a
/// full line is 503 `overloaded` at once.
pub async fn admit(
    axum::extract::State(state): axum::extract::State<AppState>,
    req: Request,
    next: Next,
) -> Response {
    use axum::response::IntoResponse;
    let route = req
        .extensions()
        .get::<axum::extract::MatchedPath>()
        .map(|m| m.as_str().to_string());
    let cpu =
        route.as_deref().is_some_and(is_cpu_route) && req.method() == axum::http::Method::POST;
    if !cpu {
        return next.run(req).await;
    }
    match state.app.cpu.admit() {
        Ok(place) => {
            let resp = next.run(req).await;
            drop(place);
            resp
        }
        Err(e) => ApiError::from(e).into_response(),
    }
}

// ------------------------------------------------------- upload turns

/// Uploads that may wait for a turn ([`IngestTurn`]).
pub use super::fair::INGEST_MAX_WAITING;
/// Uploads refused because the line was full (see [`Refusals`]).
static INGEST_REFUSALS: Refusals = Refusals::new();
/// Cost, in bytes, of an upload that does not say its length.
pub const INGEST_UNKNOWN_COST: u64 = 64 * 1024;

/// Extractor: a measurement upload's turn ([`super::fair`]), taken after
/// the token check and before the body is read; held until the answer.
/// The flow is the request's path (one per session), the cost its
/// `Content-Length`, the urgency the `u` of its `Priority` header (by
/// default 3, or 1 on the control listener).
#[derive(Debug)]
pub struct IngestTurn {
    _turn: super::fair::Turn,
    urgency: u8,
}

impl IngestTurn {
    /// The writer's lane for the upload: ahead of the other batches when
    /// it is more urgent than the default.
    pub fn lane(&self) -> crate::db::writer::Lane {
        if super::fair::is_urgent(self.urgency) {
            crate::db::writer::Lane::Short
        } else {
            crate::db::writer::Lane::Bulk
        }
    }
}

/// An upload's urgency: the `u` of its `Priority` header, else 1 on the
/// control listener and 3 on the main one.
fn upload_urgency(parts: &axum::http::request::Parts) -> u8 {
    let default = if parts.extensions.get::<ControlListener>().is_some() {
        super::fair::CONTROL_URGENCY
    } else {
        super::fair::DEFAULT_URGENCY
    };
    let priority = parts.headers.get("priority").and_then(|v| v.to_str().ok());
    super::fair::urgency_or(priority, default)
}

impl axum::extract::FromRequestParts<AppState> for IngestTurn {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &AppState,
    ) -> Result<Self, Self::Rejection> {
        let header = |name: &str| parts.headers.get(name).and_then(|v| v.to_str().ok());
        let cost = header("content-length")
            .and_then(|v| v.trim().parse::<u64>().ok())
            .unwrap_or(INGEST_UNKNOWN_COST);
        let urgency = upload_urgency(parts);
        state
            .ingest
            .turn(parts.uri.path(), cost, urgency)
            .await
            .map(|turn| IngestTurn {
                _turn: turn,
                urgency,
            })
            .map_err(|super::fair::LineFull| {
                INGEST_REFUSALS.note(|refused| {
                    tracing::warn!(
                        refused_since_last_warning = refused,
                        waiting = INGEST_MAX_WAITING,
                        "upload line full: uploads answered 503 overloaded"
                    )
                });
                ApiError::Overloaded {
                    retry_after: RETRY_AFTER_SECS,
                }
            })
    }
}

// ------------------------------------------------------------ unread bodies

/// Most bytes of a request body read and thrown away after its answer.
pub const DRAIN_MAX_BYTES: u64 = 1 << 30;
/// Longest the draining of one body may take.
pub const DRAIN_MAX_TIME: Duration = Duration::from_secs(60);

/// A request body shared between the handler and [`drain_unread`]: the
/// handler reads it as usual; what it leaves unread is read afterwards.
struct SharedBody(Arc<Shared>);

struct Shared {
    body: Mutex<Option<Body>>,
    /// Whether anything asked the body for data (for `Expect:
    /// 100-continue`, that is when hyper sends the `100 Continue`).
    polled: AtomicBool,
}

impl Shared {
    fn take(&self) -> Option<Body> {
        match self.body.lock() {
            Ok(mut g) => g.take(),
            Err(p) => p.into_inner().take(),
        }
    }
}

impl HttpBody for SharedBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, axum::Error>>> {
        self.0.polled.store(true, Ordering::Relaxed);
        let mut guard = match self.0.body.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        match guard.as_mut() {
            Some(body) => Pin::new(body).poll_frame(cx),
            None => Poll::Ready(None),
        }
    }

    fn is_end_stream(&self) -> bool {
        match self.0.body.lock() {
            Ok(g) => g.as_ref().map_or(true, |b| b.is_end_stream()),
            Err(_) => true,
        }
    }

    fn size_hint(&self) -> http_body::SizeHint {
        match self.0.body.lock() {
            Ok(g) => g.as_ref().map(|b| b.size_hint()).unwrap_or_default(),
            Err(_) => http_body::SizeHint::default(),
        }
    }
}

/// Middleware: after the answer is made, reads and discards whatever the
/// request body still holds (up to [`DRAIN_MAX_BYTES`] and
/// [`DRAIN_MAX_TIME`]) while the answer is sent. Closing a connection with
/// unread data makes the kernel reset it, and a client still sending (a
/// 64 MB upload refused with 413, say) would then see the reset instead of
/// the answer.
///
/// A client that sent `Expect: 100-continue` and whose body nothing asked
/// for (a 503 `overloaded` or a 413 on its `Content-Length`) has not sent
/// the body: it waits for `100 Continue` or the answer, and gets the
/// answer. Reading the body would make hyper send `100 Continue` and the
/// client upload what is already refused, so it is left unread (hyper then
/// closes the connection after the answer).
pub async fn drain_unread(req: Request, next: Next) -> Response {
    let (parts, body) = req.into_parts();
    if body.is_end_stream() {
        return next.run(Request::from_parts(parts, body)).await;
    }
    let expects_continue = parts
        .headers
        .get(axum::http::header::EXPECT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("100-continue"));
    let shared = Arc::new(Shared {
        body: Mutex::new(Some(body)),
        polled: AtomicBool::new(false),
    });
    let req = Request::from_parts(parts, Body::new(SharedBody(shared.clone())));
    let resp = next.run(req).await;
    let rest = shared.take();
    let never_asked = !shared.polled.load(Ordering::Relaxed);
    if expects_continue && never_asked {
        return resp;
    }
    if let Some(body) = rest {
        if !body.is_end_stream() {
            tokio::spawn(discard(body));
        }
    }
    resp
}

async fn discard(mut body: Body) {
    use http_body_util::BodyExt;
    let deadline = tokio::time::Instant::now() + DRAIN_MAX_TIME;
    let mut read: u64 = 0;
    // Until the end, a broken connection, the time or the byte limit.
    while let Ok(Some(Ok(frame))) = tokio::time::timeout_at(deadline, body.frame()).await {
        if let Some(data) = frame.data_ref() {
            read += data.len() as u64;
            if read > DRAIN_MAX_BYTES {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_listener_uploads_are_urgent_unless_they_say_otherwise() {
        let parts = |control: bool, priority: Option<&str>| {
            let mut req = axum::http::Request::builder();
            if let Some(p) = priority {
                req = req.header("priority", p);
            }
            let (mut parts, ()) = req.body(()).unwrap().into_parts();
            if control {
                parts.extensions.insert(ControlListener);
            }
            parts
        };
        assert_eq!(upload_urgency(&parts(false, None)), 3);
        assert_eq!(upload_urgency(&parts(true, None)), 1);
        assert_eq!(upload_urgency(&parts(true, Some("garbage"))), 1);
        assert_eq!(upload_urgency(&parts(true, Some("u=5"))), 5);
        assert_eq!(upload_urgency(&parts(false, Some("u=0"))), 0);
    }

    #[test]
    fn cpu_routes() {
        assert!(is_cpu_route("/v1/sessions/{id}/estimate"));
        assert!(is_cpu_route("/v1/sessions/{id}/replan"));
        assert!(is_cpu_route("/v1/kinematics/forward"));
        assert!(is_cpu_route("/v1/trajectories/cartesian"));
        assert!(!is_cpu_route("/v1/sessions/{id}/measurements"));
        assert!(!is_cpu_route("/v1/sessions"));
        assert!(!is_cpu_route("/health"));
    }
}
