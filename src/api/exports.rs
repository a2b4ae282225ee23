//! Exports for robot controllers (API.md "Exports for robot controllers"):
//! `GET /v1/sessions/{id}/estimates/{estimate_id}/export?format=&frame=` and
//! `GET /v1/sessions/{id}/replans/{replan_id}/export?format=`. This module
//! parses the query; [`crate::app::exports`] loads the stored estimate or
//! replan and [`crate::session::export`] renders it; the answer is
//! `text/plain` (or `application/json` for `format=json`).

use axum::extract::rejection::QueryRejection;
use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::dto::exports::{EstimateExportQuery, ReplanExportQuery, TransformExport};
use super::error::{ApiError, Problem};
use super::state::AppState;
use crate::app::{self, exports::TransformExport as Export};
use crate::session::export::{ExportFrame, TrajectoryFormat, TransformFormat};

const TEXT: &str = "text/plain; charset=utf-8";

// ---------------------------------------------------------------- query parsing

/// The query's `name=value` pairs, each name at most once and one of
/// `allowed`; errors name the parameter.
fn query_pairs(
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
    allowed: &[&str],
) -> Result<Vec<(String, String)>, ApiError> {
    let Query(pairs) = query.map_err(|e| ApiError::invalid("query", e.body_text()))?;
    for (i, (name, _)) in pairs.iter().enumerate() {
        if !allowed.contains(&name.as_str()) {
            return Err(ApiError::invalid(
                name.clone(),
                format!(
                    "unknown query parameter; this route takes {}",
                    allowed
                        .iter()
                        .map(|a| format!("`{a}`"))
                        .collect::<Vec<_>>()
                        .join(" and ")
                ),
            ));
        }
        if pairs[..i].iter().any(|(n, _)| n == name) {
            return Err(ApiError::invalid(name.clone(), "is given more than once"));
        }
    }
    Ok(pairs)
}

fn param<'a>(pairs: &'a [(String, String)], name: &str) -> Option<&'a str> {
    pairs
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v.as_str())
}

/// Estimate export format: `None` for json.
fn transform_format(pairs: &[(String, String)]) -> Result<Option<TransformFormat>, ApiError> {
    const NAMES: &str = "`abb`, `kuka`, `ur`, `fanuc` or `json`";
    match param(pairs, "format") {
        None => Err(ApiError::invalid("format", format!("is required: {NAMES}"))),
        Some("json") => Ok(None),
        Some(f) => TransformFormat::parse(f)
            .map(Some)
            .ok_or_else(|| ApiError::invalid("format", format!("{f:?} is not one of {NAMES}"))),
    }
}

fn export_frame(pairs: &[(String, String)]) -> Result<ExportFrame, ApiError> {
    match param(pairs, "frame") {
        None => Ok(ExportFrame::WorkObject),
        Some(f) => ExportFrame::parse(f).ok_or_else(|| {
            ApiError::invalid(
                "frame",
                format!("{f:?} is not one of {}", ExportFrame::NAMES),
            )
        }),
    }
}

fn trajectory_format(pairs: &[(String, String)]) -> Result<TrajectoryFormat, ApiError> {
    match param(pairs, "format") {
        None => Err(ApiError::invalid(
            "format",
            format!("is required: {}", TrajectoryFormat::NAMES),
        )),
        Some(f) => TrajectoryFormat::parse(f).ok_or_else(|| {
            ApiError::invalid(
                "format",
                format!("{f:?} is not one of {}", TrajectoryFormat::NAMES),
            )
        }),
    }
}

// ---------------------------------------------------------------- handlers

/// An estimate's transform in a robot controller's notation.
///
/// `frame=work-object` (default) is T_bb1⁻¹, the planned base E_b seen from
/// the installed base E_b1: installed as the program's work object (ABB),
/// base (KUKA), feature (UR) or user frame (Fanuc), it makes a program
/// taught for E_b reach the same world points with the robot at E_b1,
/// without replanning. `frame=base` is T_bb1 itself. Numbers carry 12
/// decimals.
#[utoipa::path(get, path = "/v1/sessions/{id}/estimates/{estimate_id}/export", operation_id = "export_estimate", tag = "exports",
    params(("id" = String, Path, description = "Session id"),
           ("estimate_id" = String, Path, description = "Estimate id"),
           EstimateExportQuery),
    responses((status = 200, description = "The transform in the controller's notation (`text/plain`; `application/json` for `format=json`)",
                content((String = "text/plain"), (TransformExport = "application/json"))),
              (status = 404, description = "Unknown session, or not an estimate of this session", body = Problem, content_type = "application/problem+json"),
              (status = 422, description = "Unknown, missing or repeated query parameter, or a value not allowed (`invalid_input`, `field` names the parameter)", body = Problem, content_type = "application/problem+json")))]
pub async fn estimate(
    State(state): State<AppState>,
    Path((id, estimate_id)): Path<(String, String)>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Response, ApiError> {
    let pairs = query_pairs(query, &["format", "frame"])?;
    let format = transform_format(&pairs)?;
    let frame = export_frame(&pairs)?;
    Ok(
        match app::exports::transform(&state.app, &id, &estimate_id, format, frame).await? {
            Export::Pose {
                estimate,
                frame,
                pose,
            } => axum::Json(TransformExport {
                estimate,
                frame: frame.as_str().to_string(),
                position: pose.position(),
                quaternion: pose.quaternion(),
                matrix: pose.matrix_rows(),
            })
            .into_response(),
            Export::Text(text) => ([(header::CONTENT_TYPE, TEXT)], text).into_response(),
        },
    )
}

/// A replanned joint trajectory for a robot controller.
///
/// `csv`: header `t,q1,…,qn`, one row per sample, t = k·dt (s), joints
/// exactly as stored (rad; mm for prismatic joints). `urscript` (rad) and
/// `rapid` (degrees) are programs for six-axis arms: a robot with another
/// number of joints or with a prismatic joint is refused with 422
/// `invalid_input` on `format` (nothing is padded or dropped; use `csv`).
#[utoipa::path(get, path = "/v1/sessions/{id}/replans/{replan_id}/export", operation_id = "export_replan", tag = "exports",
    params(("id" = String, Path, description = "Session id"),
           ("replan_id" = String, Path, description = "Replan id"),
           ReplanExportQuery),
    responses((status = 200, description = "The trajectory as CSV, URScript or RAPID", body = String, content_type = "text/plain"),
              (status = 404, description = "Unknown session, or not a replan of this session", body = Problem, content_type = "application/problem+json"),
              (status = 422, description = "Unknown, missing or repeated query parameter, a format not allowed, or a program format for a robot that is not six revolute axes (`invalid_input`, `field` = the parameter)", body = Problem, content_type = "application/problem+json")))]
pub async fn replan(
    State(state): State<AppState>,
    Path((id, replan_id)): Path<(String, String)>,
    query: Result<Query<Vec<(String, String)>>, QueryRejection>,
) -> Result<Response, ApiError> {
    let pairs = query_pairs(query, &["format"])?;
    let format = trajectory_format(&pairs)?;
    let text = app::exports::trajectory(&state.app, &id, &replan_id, format).await?;
    Ok(([(header::CONTENT_TYPE, TEXT)], text).into_response())
}
