//! Replans of a session: the planned trajectory replanned for the
//! displaced base with a chosen estimate, stored with the session.

use crate::core;
use crate::db::{self, ReplanRecord, ReplanSummaryRecord};
use crate::session::{self, replan::ReplanParams};

use super::caller::Caller;
use super::sessions::fixed_of;
use super::{App, Error, Result};

/// Replans the trajectory of `params` with the estimate it names (the
/// session's latest by default) and stores the replan.
pub async fn replan(
    app: &App,
    caller: &Caller,
    id: &str,
    params: ReplanParams,
) -> Result<ReplanRecord> {
    let fixed = fixed_of(app, id).await?;
    let stored = match &params.estimate {
        Some(est) => app
            .db
            .get_estimate(id, est)
            .await?
            .ok_or_else(|| Error::NotFound {
                what: "estimate",
                id: est.clone(),
            })?,
        None => app
            .db
            .latest_estimate(id)
            .await?
            .ok_or_else(|| Error::NoEstimate(id.to_string()))?,
    };
    let chosen = stored.estimate.chosen(&stored.id)?;
    let force = params.force.unwrap_or(false);
    // refuse before any work: the estimate may not drive the robot
    session::replan::transform_for(&chosen, force)?;
    let chain = fixed.spec.chain.clone();
    let input = params.resolve(&chain)?;
    let member = input.member;
    let dt = input.dt;
    let outcome = app
        .compute(move || {
            session::replan::replan(
                &chain,
                &chosen,
                force,
                &input.planned,
                input.dt,
                input.seed.as_deref(),
                &input.options,
            )
            .map_err(|e| match e {
                session::Error::Core(c) => match &c {
                    core::Error::Unreachable {
                        sample: Some(k), ..
                    } => Error::Unreachable {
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
            session_id: id.to_string(),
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
    app.db.insert_replan(&record).await?;
    Ok(record)
}

/// One stored replan of the session, or 404.
pub async fn get(app: &App, id: &str, replan_id: &str) -> Result<ReplanRecord> {
    app.db
        .get_replan(id, replan_id)
        .await?
        .ok_or_else(|| Error::NotFound {
            what: "replan",
            id: replan_id.to_string(),
        })
}
