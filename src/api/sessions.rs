//! `/v1/sessions`: calibration sessions, their measurements and estimates.

use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use sha2::{Digest, Sha256};

use super::auth::Caller;
use super::convert::estimate_out;
use super::dto::*;
use super::dto_estimate::*;
use super::extract::{ApiJson, ApiJsonOrEmpty, IdempotencyKey};
use super::load::IngestTurn;
use super::responses::{InvalidInput, UnknownRobot, UnknownSession};
use super::{rfc3339, robots, ApiError, AppState, Problem};
use crate::core::calib::camera::Camera;
use crate::db::{
    self, BatchOutcome, EstimateRecord, SessionRecord, SessionView, Stored, StoredCamera,
    StoredEstimate, StoredRobot,
};
use crate::session::{self, EstimateOptions, Frame, Method, Sample, SessionSpec};

/// Most samples in one batch.
pub const MAX_BATCH_SAMPLES: usize = 100_000;
/// Most grid points of a session.
pub const MAX_GRID_POINTS: usize = 100_000;

fn internal<E: std::fmt::Display>(what: &str) -> impl FnOnce(E) -> ApiError + '_ {
    move |e| ApiError::Internal(format!("{what}: {e}"))
}

/// JSON of a value to store.
pub fn to_json<T: serde::Serialize>(v: &T) -> Result<String, ApiError> {
    serde_json::to_string(v).map_err(internal("serialising"))
}

/// The core camera of a camera DTO; errors name `field`.
pub fn camera_of(dto: &CameraDto, field: &str) -> Result<Camera, ApiError> {
    let pose = dto.pose.to_pose(&format!("{field}.pose"))?;
    Camera::new(dto.focal_length, dto.scale, dto.principal_point, pose)
        .map_err(|e| ApiError::from(e).within(field))
}

/// A session as stored, with what it is read back from its record.
pub struct Loaded {
    pub record: SessionRecord,
    pub spec: SessionSpec,
}

/// Most sessions whose fixed part [`FixedCache`] keeps.
pub const FIXED_CACHE: usize = 4096;

/// What of a session never changes once it is created: its parsed spec
/// (method, robot, grid, camera), its acceptance criteria and its cell.
#[derive(Debug)]
pub struct Fixed {
    pub spec: SessionSpec,
    pub acceptance: Option<crate::session::acceptance::Acceptance>,
    /// The owning cell (`None`: the admin's).
    pub cell: Option<String>,
}

/// The fixed part of recently used sessions, for the uploads, estimates
/// and replans: they need not read and parse it again.
#[derive(Debug, Default)]
pub struct FixedCache {
    map: std::sync::Mutex<std::collections::HashMap<String, std::sync::Arc<Fixed>>>,
}

impl FixedCache {
    fn get(&self, id: &str) -> Option<std::sync::Arc<Fixed>> {
        self.map.lock().ok()?.get(id).cloned()
    }

    fn put(&self, id: &str, fixed: std::sync::Arc<Fixed>) {
        if let Ok(mut map) = self.map.lock() {
            if map.len() >= FIXED_CACHE {
                map.clear();
            }
            map.insert(id.to_string(), fixed);
        }
    }
}

/// The owner of a session (`Some(cell)`, `cell` `None` for the admin's),
/// or `None` if there is no such session: from the cache when the session
/// is in it (as it is once it has been uploaded to or estimated), else one
/// read.
pub async fn owner_of(state: &AppState, id: &str) -> Result<Option<Option<String>>, ApiError> {
    if let Some(fixed) = state.fixed.get(id) {
        return Ok(Some(fixed.cell.clone()));
    }
    Ok(state.db.session_owner(id).await?)
}

/// The fixed part of a session, from the cache or the database, or 404.
pub async fn fixed_of(state: &AppState, id: &str) -> Result<std::sync::Arc<Fixed>, ApiError> {
    if let Some(fixed) = state.fixed.get(id) {
        return Ok(fixed);
    }
    let loaded = load(state, id).await?;
    let fixed = std::sync::Arc::new(Fixed {
        spec: loaded.spec,
        acceptance: loaded.record.acceptance,
        cell: loaded.record.cell_id,
    });
    state.fixed.put(id, fixed.clone());
    Ok(fixed)
}

/// Loads a session or 404.
pub async fn load(state: &AppState, id: &str) -> Result<Loaded, ApiError> {
    let record = state
        .db
        .get_session(id)
        .await?
        .ok_or_else(|| unknown_session(id))?;
    let spec = record.spec()?;
    Ok(Loaded { record, spec })
}

fn unknown_session(id: &str) -> ApiError {
    ApiError::NotFound {
        what: "session",
        id: id.to_string(),
    }
}

/// Create a calibration session.
#[utoipa::path(post, path = "/v1/sessions", tag = "sessions", request_body = CreateSession,
    responses((status = 201, description = "Created", body = SessionOut), UnknownRobot, InvalidInput))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(req): ApiJson<CreateSession>,
) -> Result<(StatusCode, Json<SessionOut>), ApiError> {
    let robot = robots::resolve(&state, &caller, &req.robot, "robot").await?;
    if let Some(label) = &req.label {
        if label.chars().count() > MAX_NAME {
            return Err(ApiError::invalid(
                "label",
                format!("at most {MAX_NAME} characters"),
            ));
        }
    }
    if let Some(grid) = &req.grid {
        if grid.is_empty() || grid.len() > MAX_GRID_POINTS {
            return Err(ApiError::invalid(
                "grid",
                format!("give 1 to {MAX_GRID_POINTS} points, or leave it out"),
            ));
        }
        grid_points("grid", grid)?;
    }
    let method: Method = req.method.into();
    match (&req.camera, method) {
        (None, Method::Camera) => {
            return Err(ApiError::invalid(
                "camera",
                "is required for sessions of method `camera`",
            ))
        }
        (Some(c), _) => {
            camera_of(c, "camera")?;
        }
        _ => {}
    }
    let acceptance = req
        .acceptance
        .as_ref()
        .map(|a| a.to_acceptance("acceptance"))
        .transpose()?;
    let record = SessionRecord {
        id: db::new_id("ses"),
        method: method.as_str().to_string(),
        label: req.label.clone(),
        robot_id: robot.id.clone(),
        robot: stored(&StoredRobot::from(&robot.model))?,
        grid: req.grid.as_ref().map(stored).transpose()?,
        camera: req
            .camera
            .as_ref()
            .map(|c| stored(&StoredCamera::from(c)))
            .transpose()?,
        created_at: db::now_ms(),
        cell_id: caller.cell.clone(),
        created_by: caller.created_by(),
        acceptance,
    };
    state.db.insert_session(&record).await?;
    let out = session_out(&state, &record.id).await?;
    Ok(super::created(out))
}

fn stored<T: serde::Serialize + serde::de::DeserializeOwned>(v: &T) -> Result<Stored<T>, ApiError> {
    Stored::new(v).map_err(internal("serialising"))
}

/// Query of the session list.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Most sessions returned (1 to 1000, default 100), newest first.
    #[param(minimum = 1, maximum = 1000, nullable = false)]
    pub limit: Option<i64>,
}

/// List sessions, newest first.
#[utoipa::path(get, path = "/v1/sessions", tag = "sessions", params(ListQuery),
    responses((status = 200, description = "Sessions", body = SessionList)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    query: Result<Query<ListQuery>, axum::extract::rejection::QueryRejection>,
) -> Result<Json<SessionList>, ApiError> {
    let Query(q) = query.map_err(|e| ApiError::invalid("limit", e.body_text()))?;
    let limit = q.limit.unwrap_or(100);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::invalid("limit", "must be 1 to 1000"));
    }
    let rows = state.db.list_sessions(limit, caller.list_filter()).await?;
    let sessions = rows
        .into_iter()
        .map(|r| {
            let robot = r
                .robot_id
                .clone()
                .unwrap_or_else(|| r.robot.get("robot").map(|m| m.name).unwrap_or_default());
            Ok(SessionListItem {
                method: r.method()?.into(),
                id: r.id,
                label: r.label,
                robot,
                created_at: rfc3339(r.created_at),
            })
        })
        .collect::<Result<Vec<_>, ApiError>>()?;
    Ok(Json(SessionList { sessions }))
}

/// What `GET /v1/sessions/{id}` shows of a session, or 404.
async fn view(state: &AppState, id: &str) -> Result<SessionView, ApiError> {
    state
        .db
        .session_view(id)
        .await?
        .ok_or_else(|| unknown_session(id))
}

/// The typed answer for a session, each stored part read back.
async fn session_out(state: &AppState, id: &str) -> Result<SessionOut, ApiError> {
    let view = view(state, id).await?;
    // The latest answer as it was given (a cache column, never parsed).
    let latest_estimate = view
        .latest_estimate
        .map(serde_json::value::RawValue::from_string)
        .transpose()
        .map_err(internal("stored estimate"))?;
    let r = view.record;
    Ok(SessionOut {
        method: r.method()?.into(),
        robot: RobotModel::from(&r.robot.get("robot")?),
        grid: r.grid.as_ref().map(|g| g.get("grid")).transpose()?,
        camera: match &r.camera {
            Some(c) => Some(CameraDto::from(&c.get("camera")?)),
            None => None,
        },
        id: r.id,
        label: r.label,
        robot_id: r.robot_id,
        created_at: rfc3339(r.created_at),
        measurements: view.counts.into(),
        latest_estimate,
        acceptance: r.acceptance.as_ref().map(AcceptanceDto::from),
        replans: view.replans.iter().map(ReplanSummary::from).collect(),
    })
}

/// One session with its measurement counts, latest estimate and replans.
#[utoipa::path(get, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "The session", body = SessionOut), UnknownSession))]
pub async fn get_one(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok((
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        session_json(&state, &id).await?,
    )
        .into_response())
}

/// The JSON of [`SessionOut`] for `GET`, written from the one query of
/// [`db::Db::session_view`] without parsing what is stored as JSON: the
/// stored robot, grid and camera ([`db::records`]) are written in the
/// same JSON as their wire types and the latest estimate is the answer as
/// given, so they go into the answer as they are; the acceptance criteria
/// and replan summaries are rendered from their records, and the other
/// members are written as [`SessionOut`] writes them, in its order. A test
/// holds this to [`session_out`]'s typed answer.
async fn session_json(state: &AppState, id: &str) -> Result<String, ApiError> {
    let view = view(state, id).await?;
    let r = &view.record;
    let counts = MeasurementCounts::from(view.counts);
    let mut out = String::with_capacity(
        256 + r.robot.json().len()
            + r.grid.as_ref().map_or(0, |g| g.json().len())
            + r.camera.as_ref().map_or(0, |c| c.json().len())
            + view.latest_estimate.as_ref().map_or(0, String::len)
            + 128 * view.replans.len(),
    );
    let member = |out: &mut String, name: &str, json: &str| {
        out.push(if out.is_empty() { '{' } else { ',' });
        out.push('"');
        out.push_str(name);
        out.push_str("\":");
        out.push_str(json);
    };
    member(&mut out, "id", &to_json(&r.id)?);
    member(&mut out, "method", &to_json(&MethodDto::from(r.method()?))?);
    if let Some(label) = &r.label {
        member(&mut out, "label", &to_json(label)?);
    }
    if let Some(robot_id) = &r.robot_id {
        member(&mut out, "robot_id", &to_json(robot_id)?);
    }
    member(&mut out, "robot", r.robot.json());
    if let Some(grid) = &r.grid {
        member(&mut out, "grid", grid.json());
    }
    if let Some(camera) = &r.camera {
        member(&mut out, "camera", camera.json());
    }
    member(&mut out, "created_at", &to_json(&rfc3339(r.created_at))?);
    member(&mut out, "measurements", &to_json(&counts)?);
    member(
        &mut out,
        "latest_estimate",
        view.latest_estimate.as_deref().unwrap_or("null"),
    );
    if let Some(acceptance) = &r.acceptance {
        member(
            &mut out,
            "acceptance",
            &to_json(&AcceptanceDto::from(acceptance))?,
        );
    }
    let replans: Vec<ReplanSummary> = view.replans.iter().map(ReplanSummary::from).collect();
    member(&mut out, "replans", &to_json(&replans)?);
    out.push('}');
    Ok(out)
}

/// Upload a batch of measurements; all samples are stored or none.
///
/// With `Idempotency-Key`, a retry with the same key and body returns the
/// first answer (status 201, header `Idempotent-Replayed: true`) and stores
/// nothing; the same key with another body is 422 `idempotency_conflict`.
///
/// A few uploads are in work at once; the others wait their turn, the most
/// urgent first (`Priority: u=0`…`7`, RFC 9218; default 3), then by
/// session in turn, a session's share in bytes. When too many wait, 503
/// `overloaded` with `Retry-After`.
#[utoipa::path(post, path = "/v1/sessions/{id}/measurements", tag = "sessions", request_body = MeasurementBatch,
    params(("id" = String, Path, description = "Session id"),
           ("Idempotency-Key" = Option<String>, Header, description = "Structured-field string (\"batch-0001\") or bare token, at most 255 characters, scoped to the session"),
           ("Priority" = Option<String>, Header, description = "RFC 9218 priority; its urgency `u` (0 most urgent … 7, default 3) orders the uploads waiting for a turn, e.g. `u=1` for a control loop's")),
    responses((status = 201, description = "Stored (or replayed)", body = BatchResponse),
              (status = 400, description = "Malformed JSON or header", body = Problem, content_type = "application/problem+json"),
              (status = 404, description = "Unknown session", body = Problem, content_type = "application/problem+json"),
              (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
              (status = 422, description = "Invalid sample or idempotency conflict", body = Problem, content_type = "application/problem+json")))]
pub async fn measurements(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    IdempotencyKey(key): IdempotencyKey,
    turn: IngestTurn,
    ApiJson(batch): ApiJson<MeasurementBatch>,
) -> Result<Response, ApiError> {
    let fixed = fixed_of(&state, &id).await?;
    let spec = &fixed.spec;
    if batch.samples.is_empty() {
        return Err(ApiError::invalid(
            "samples",
            "must hold at least one sample",
        ));
    }
    if batch.samples.len() > MAX_BATCH_SAMPLES {
        return Err(ApiError::invalid(
            "samples",
            format!("at most {MAX_BATCH_SAMPLES} samples per batch"),
        ));
    }
    let frame: Frame = batch.frame.into();
    let samples: Vec<Sample> = batch
        .samples
        .iter()
        .map(|s| Sample {
            frame,
            point: s.point,
            joints: s.joints.clone(),
            position: s.position,
            image: s.image,
            depth: s.depth,
        })
        .collect();
    for (i, s) in samples.iter().enumerate() {
        spec.check_sample(&format!("samples[{i}]"), s)?;
    }
    // The fingerprint is over the parsed body re-serialised, so formatting
    // and key order do not matter.
    let fingerprint = hex(&Sha256::digest(to_json(&batch)?.as_bytes()));
    let accepted = samples.len();
    let outcome = state
        .db
        .store_batch(
            turn.lane(),
            &id,
            key.as_deref(),
            &fingerprint,
            frame,
            &samples,
            pairing(spec),
            caller.created_by(),
            move |batch_id, counts| {
                serde_json::to_string(&BatchResponse {
                    batch: batch_id.to_string(),
                    accepted,
                    pairs: counts.pairs as usize,
                })
                .unwrap_or_default()
            },
        )
        .await?;
    let (body, replayed) = match outcome {
        BatchOutcome::Stored(b) => (b, false),
        BatchOutcome::Replayed(b) => (b, true),
        BatchOutcome::Conflict => {
            return Err(ApiError::IdempotencyConflict(key.unwrap_or_default()))
        }
    };
    let mut resp = (
        StatusCode::CREATED,
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        body,
    )
        .into_response();
    if replayed {
        resp.headers_mut()
            .insert("idempotent-replayed", HeaderValue::from_static("true"));
    }
    Ok(resp)
}

/// The session's rule for counting pairs, for the stored counters.
pub fn pairing(spec: &SessionSpec) -> db::Pairing {
    db::Pairing {
        camera: spec.method == Method::Camera,
        grid_points: spec.grid.as_ref().map_or(0, |g| g.len() as i64),
    }
}

fn hex(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        s.push(DIGITS[usize::from(b >> 4)] as char);
        s.push(DIGITS[usize::from(b & 15)] as char);
    }
    s
}

/// Estimate T_bb1 from the session's measurements; the estimate is stored.
#[utoipa::path(post, path = "/v1/sessions/{id}/estimate", tag = "sessions", request_body(content = EstimateRequest, description = "Options; the body may be empty"),
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "The estimate (stored with the session)", body = EstimateResponse), UnknownSession,
              (status = 422, description = "Invalid options, degenerate points (`degenerate_points`), not converged", body = Problem, content_type = "application/problem+json")))]
pub async fn estimate(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
    ApiJsonOrEmpty(req): ApiJsonOrEmpty<EstimateRequest>,
) -> Result<Json<EstimateResponse>, ApiError> {
    let fixed = fixed_of(&state, &id).await?;
    let opts = EstimateOptions::try_from((&req, &fixed.spec))?;
    let acceptance = fixed.acceptance.unwrap_or_default();
    // The estimators use the latest sample of each point and frame
    // (`SessionSpec::latest`): read only those, in one query.
    let samples = state.db.latest_samples(&id).await?;
    let (result, rejections) = state
        .compute(move || {
            let r = session::estimate(&fixed.spec, &samples, &opts)?;
            let rejections = acceptance.judge(&r);
            Ok((r, rejections))
        })
        .await?;
    let est_id = db::new_id("est");
    let now = db::now_ms();
    let out = estimate_out(est_id.clone(), now, &result, &rejections);
    state
        .db
        .insert_estimate(&EstimateRecord {
            id: est_id,
            session_id: id,
            created_at: now,
            created_by: caller.created_by(),
            request: to_json(&req)?,
            answer: to_json(&out)?,
            estimate: StoredEstimate::of(&result, &rejections),
        })
        .await?;
    Ok(Json(out))
}
