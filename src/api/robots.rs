//! `/v1/robots`: kinematic models, the built-in `zebra-zero` among them.

use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::Json;

use super::dto::{RobotList, RobotModel, RobotOut};
use super::error::{ApiError, Problem};
use super::extract::ApiJson;
use super::responses::UnknownRobot;
use super::state::AppState;
use crate::app::{self, Caller};

/// List robots: the built-ins first, then stored ones by creation time.
#[utoipa::path(get, path = "/v1/robots", tag = "robots",
    responses((status = 200, description = "All robots", body = RobotList)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
) -> Result<Json<RobotList>, ApiError> {
    let robots = app::robots::list(&state.app, &caller).await?;
    Ok(Json(RobotList {
        robots: robots.iter().map(RobotOut::from).collect(),
    }))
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
    let (stored, _chain) = model.to_stored("")?;
    let robot = app::robots::create(&state.app, &caller, stored).await?;
    Ok((StatusCode::CREATED, Json(RobotOut::from(&robot))))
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
    let robot = app::robots::get(&state.app, &caller, &id).await?;
    Ok(Json(RobotOut::from(&robot)))
}
