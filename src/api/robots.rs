//! `/v1/robots`: kinematic models, the built-in `zebra-zero` among them.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::Json;

use super::auth::Caller;
use super::dto::{RobotList, RobotModel, RobotOut, RobotRef};
use super::extract::ApiJson;
use super::responses::UnknownRobot;
use super::{rfc3339, ApiError, AppState, Problem};
use crate::core::chain::Chain;
use crate::db::{self, RobotRecord, Stored, StoredRobot};

/// Id of the built-in thesis robot.
pub const ZEBRA_ZERO: &str = "zebra-zero";

fn builtin() -> RobotOut {
    RobotOut::new(ZEBRA_ZERO.into(), true, None, RobotModel::zebra_zero())
}

fn from_record(r: &RobotRecord) -> Result<RobotOut, ApiError> {
    let model = r
        .model
        .get("model")
        .map_err(|e| ApiError::Internal(format!("stored robot {}: {e}", r.id)))?;
    Ok(RobotOut::new(
        r.id.clone(),
        false,
        Some(rfc3339(r.created_at)),
        RobotModel::from(&model),
    ))
}

/// A stored robot the caller may see (built-ins are everyone's; a created
/// robot is its cell's), or 404.
async fn visible(state: &AppState, caller: &Caller, id: &str) -> Result<RobotOut, ApiError> {
    if id == ZEBRA_ZERO {
        return Ok(builtin());
    }
    match state.db.get_robot(id).await? {
        Some(rec) if caller.sees(rec.cell_id.as_deref()) => from_record(&rec),
        _ => Err(ApiError::NotFound {
            what: "robot",
            id: id.to_string(),
        }),
    }
}

/// A robot reference resolved: the id it had (if any), its model, its chain.
pub struct Resolved {
    pub id: Option<String>,
    pub model: RobotModel,
    pub chain: Chain,
}

/// Resolves a robot id (one the caller may see) or inline model; `field`
/// names the request member.
pub async fn resolve(
    state: &AppState,
    caller: &Caller,
    r: &RobotRef,
    field: &str,
) -> Result<Resolved, ApiError> {
    match r {
        RobotRef::Model(m) => Ok(Resolved {
            id: None,
            chain: m.to_chain(field)?,
            model: m.clone(),
        }),
        RobotRef::Id(id) => {
            let model = visible(state, caller, id).await?.model();
            Ok(Resolved {
                id: Some(id.clone()),
                chain: model.to_chain(field)?,
                model,
            })
        }
    }
}

/// List robots: the built-ins first, then stored ones by creation time.
#[utoipa::path(get, path = "/v1/robots", tag = "robots",
    responses((status = 200, description = "All robots", body = RobotList)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<RobotList>, ApiError> {
    let mut robots = vec![builtin()];
    for r in state.db.list_robots(caller.list_filter()).await? {
        robots.push(from_record(&r)?);
    }
    Ok(Json(RobotList { robots }))
}

/// Store a robot model.
#[utoipa::path(post, path = "/v1/robots", tag = "robots", request_body = RobotModel,
    responses((status = 201, description = "Stored", body = RobotOut),
              (status = 422, description = "Invalid model", body = Problem, content_type = "application/problem+json")))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(model): ApiJson<RobotModel>,
) -> Result<(StatusCode, Json<RobotOut>), ApiError> {
    model.to_chain("")?;
    let rec = RobotRecord {
        id: db::new_id("rob"),
        name: model.name.clone(),
        model: Stored::new(&StoredRobot::from(&model))
            .map_err(|e| ApiError::Internal(e.to_string()))?,
        created_at: db::now_ms(),
        cell_id: caller.cell.clone(),
        created_by: caller.created_by(),
    };
    state.db.insert_robot(&rec).await?;
    Ok(super::created(from_record(&rec)?))
}

/// One robot.
#[utoipa::path(get, path = "/v1/robots/{id}", tag = "robots",
    params(("id" = String, Path, description = "Robot id")),
    responses((status = 200, description = "The robot", body = RobotOut), UnknownRobot))]
pub async fn get_one(
    State(state): State<AppState>,
    caller: Caller,
    Path(id): Path<String>,
) -> Result<Json<RobotOut>, ApiError> {
    Ok(Json(visible(&state, &caller, &id).await?))
}
