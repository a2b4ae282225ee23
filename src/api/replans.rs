//! Replans, a resource of a session: the planned trajectory replanned for
//! the displaced base, `POST /v1/sessions/{id}/replan` and
//! `GET /v1/sessions/{id}/replans/{replan_id}`.

use axum::extract::{Path, State};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::convert::ReplanInput;
use super::dto::PoseIn;
use super::extract::ApiJson;
use super::responses::{NoEstimate, UnknownSession};
use super::{sessions, ApiError, AppState, Problem};
use crate::db::{self, ReplanRecord, ReplanSummaryRecord};
use crate::session;

/// Longest sample step of a replanned trajectory (s).
pub const MAX_DT: f64 = 3600.0;

/// A trajectory planned in E_b: joint samples or tool poses, `dt` apart.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PlannedTrajectory {
    /// Sample step (s), > 0.
    pub dt: f64,
    /// Joint samples of the robot planned at E_b (rad / mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<Vec<f64>>>,
    /// Tool poses in E_b (instead of `joints`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub poses: Option<Vec<PoseIn>>,
}

/// `POST /v1/sessions/{id}/replan`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"trajectory": {"dt": 0.01, "joints": [[0, 0.5, -0.5, 0, 0, 0], [0.01, 0.5, -0.5, 0, 0, 0]]}, "gain": 50.0}))]
#[serde(deny_unknown_fields)]
pub struct ReplanRequest {
    pub trajectory: PlannedTrajectory,
    /// CLIK gain K (1/s), >= 0; default 50.
    #[serde(default)]
    pub gain: Option<f64>,
    /// Joints to start the first sample from (rad / mm); for joint
    /// trajectories the planned first sample by default, required for
    /// poses.
    #[serde(default)]
    pub seed: Option<Vec<f64>>,
    /// Id of the estimate to use (`est_…`, one of this session's); the
    /// latest by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<String>,
    /// Use the estimate even if it failed the session's acceptance
    /// criteria; default false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force: Option<bool>,
}

/// A replanned trajectory for the robot at E_b1.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ReplanResponse {
    /// Id of the stored replan.
    pub id: String,
    /// Id of the estimate used.
    pub estimate: String,
    pub created_at: String,
    /// Sample step (s).
    pub dt: f64,
    /// Joint samples for the robot at E_b1 (rad / mm).
    pub joints: Vec<Vec<f64>>,
    /// Worst position error of the replanned tool path, mapped by the
    /// estimated T_bb1 into E_b, against the planned one (mm).
    pub max_position_error: f64,
    /// Worst orientation error, likewise (rad).
    pub max_orientation_error: f64,
    /// How far the tool may really be from each planned point because
    /// T_bb1 is uncertain: `√trace(G Σ Gᵀ)`, `G = [I, −[x − P̂]×]` (mm),
    /// one per sample; empty when the estimate has no covariance.
    #[serde(default)]
    pub position_sigma: Vec<f64>,
    /// The largest of `position_sigma` (mm); null without a covariance.
    #[serde(default)]
    pub max_position_sigma: Option<f64>,
}

/// Replan a trajectory planned in E_b for the robot at E_b1 with the
/// session's latest estimate; stored with the session.
#[utoipa::path(post, path = "/v1/sessions/{id}/replan", tag = "sessions", request_body = ReplanRequest,
    params(("id" = String, Path, description = "Session id")),
    responses((status = 200, description = "Replanned joints and their error against the plan", body = ReplanResponse), UnknownSession, NoEstimate,
              (status = 422, description = "Invalid input, or a sample `unreachable` (named)", body = Problem, content_type = "application/problem+json")))]
pub async fn replan_session(
    State(state): State<AppState>,
    caller: super::auth::Caller,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<ReplanRequest>,
) -> Result<Json<ReplanResponse>, ApiError> {
    let fixed = sessions::fixed_of(&state, &id).await?;
    let stored = match &req.estimate {
        Some(est) => state
            .db
            .get_estimate(&id, est)
            .await?
            .ok_or_else(|| ApiError::NotFound {
                what: "estimate",
                id: est.clone(),
            })?,
        None => state
            .db
            .latest_estimate(&id)
            .await?
            .ok_or_else(|| ApiError::NoEstimate(id.clone()))?,
    };
    let chosen = stored.estimate.chosen(&stored.id);
    let force = req.force.unwrap_or(false);
    // refuse before any work: the estimate may not drive the robot
    session::replan::transform_for(&chosen, force)?;
    let chain = fixed.spec.chain.clone();
    let ReplanInput {
        planned,
        member,
        dt,
        seed,
        options: opts,
    } = ReplanInput::try_from((&req, &chain))?;
    let outcome = state
        .compute(move || {
            session::replan::replan(&chain, &chosen, force, &planned, dt, seed.as_deref(), &opts)
                .map_err(|e| match e {
                    session::Error::Core(c) => match &c {
                        crate::core::Error::Unreachable {
                            sample: Some(k), ..
                        } => ApiError::Unreachable {
                            detail: c.to_string(),
                            field: Some(format!("{member}[{k}]")),
                        },
                        _ => c.into(),
                    },
                    other => other.into(),
                })
        })
        .await?;
    let result = outcome.replan;
    let record = ReplanRecord {
        summary: ReplanSummaryRecord {
            id: db::new_id("rpl"),
            session_id: id,
            estimate_id: stored.id,
            created_at: db::now_ms(),
            dt,
            samples: result.joints.len(),
            max_position_error: result.max_position_error,
            max_orientation_error: result.max_orientation_error,
        },
        created_by: caller.created_by(),
        joints: result.joints,
        position_sigma: outcome.position_sigma,
        max_position_sigma: outcome.max_position_sigma,
    };
    state.db.insert_replan(&record).await?;
    let out = ReplanResponse::from(record);
    Ok(Json(out))
}

/// One stored replan with its joints.
#[utoipa::path(get, path = "/v1/sessions/{id}/replans/{replan_id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id"), ("replan_id" = String, Path, description = "Replan id")),
    responses((status = 200, description = "The replan", body = ReplanResponse),
              (status = 404, description = "Unknown session or replan", body = Problem, content_type = "application/problem+json")))]
pub async fn get_replan(
    State(state): State<AppState>,
    Path((id, replan_id)): Path<(String, String)>,
) -> Result<Json<ReplanResponse>, ApiError> {
    let r = state
        .db
        .get_replan(&id, &replan_id)
        .await?
        .ok_or(ApiError::NotFound {
            what: "replan",
            id: replan_id,
        })?;
    Ok(Json(ReplanResponse::from(r)))
}
