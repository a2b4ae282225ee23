//! `/v1/cameras`: the image of points and the rays of image points through
//! a camera model (API.md v1.2 "Camera models"), `POST
//! /v1/cameras/project` and `POST /v1/cameras/unproject`.

use axum::extract::State;
use axum::Json;

use super::dto::camera::{
    ProjectRequest, ProjectResponse, RayDto, UnprojectRequest, UnprojectResponse,
};
use super::error::{ApiError, Problem};
use super::extract::ApiJson;
use super::state::AppState;
use crate::app;

/// Images of points in E_b through a camera: its lens model, its port and
/// its pose.
#[utoipa::path(post, path = "/v1/cameras/project", tag = "cameras", request_body = ProjectRequest,
    responses((status = 200, description = "`[u, v]` (px) of each point", body = ProjectResponse),
              (status = 422, description = "Invalid camera or point (`invalid_input`), or a point the camera cannot see (`not_visible`, `field` = `points[i]`)", body = Problem, content_type = "application/problem+json")))]
pub async fn project(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<ProjectRequest>,
) -> Result<Json<ProjectResponse>, ApiError> {
    let camera = req.camera.to_camera("camera")?;
    let image = app::cameras::project(&state.app, camera, req.points).await?;
    Ok(Json(ProjectResponse {
        image: image.iter().map(|m| [m.x, m.y]).collect(),
    }))
}

/// Rays in E_b of image points: in the outside medium, from the window's
/// outer surface (or the camera centre without a port).
#[utoipa::path(post, path = "/v1/cameras/unproject", tag = "cameras", request_body = UnprojectRequest,
    responses((status = 200, description = "One ray per image point", body = UnprojectResponse),
              (status = 422, description = "Invalid camera, or an image point outside `image_size` (`invalid_input`, `field` = `image[i]`); an image point beyond the fold of the lens's distortion (`not_visible`), or one its inverse does not reach (`not_converged`)", body = Problem, content_type = "application/problem+json")))]
pub async fn unproject(
    State(state): State<AppState>,
    ApiJson(req): ApiJson<UnprojectRequest>,
) -> Result<Json<UnprojectResponse>, ApiError> {
    let camera = req.camera.to_camera("camera")?;
    let rays = app::cameras::unproject(&state.app, camera, req.image).await?;
    Ok(Json(UnprojectResponse {
        rays: rays.iter().map(RayDto::from).collect(),
    }))
}
