//! Exports for robot controllers: a stored estimate's transform in a
//! controller's notation, a stored replan as CSV or a program
//! ([`crate::session::export`] renders them).

use crate::core::pose::Pose;
use crate::session::export::{
    render_trajectory, render_transform, ExportFrame, TrajectoryFormat, TransformFormat,
};

use super::sessions::load;
use super::{estimates, replans, App, Error, Result};

/// An estimate's export.
#[derive(Debug, Clone)]
pub enum TransformExport {
    /// The pose in the asked frame, for a JSON answer.
    Pose {
        estimate: String,
        frame: ExportFrame,
        pose: Pose,
    },
    /// The controller's text.
    Text(String),
}

/// The transform of an estimate in `frame`: as text in `format`, or the
/// pose itself (`format` `None`, for JSON).
pub async fn transform(
    app: &App,
    id: &str,
    estimate_id: &str,
    format: Option<TransformFormat>,
    frame: ExportFrame,
) -> Result<TransformExport> {
    load(app, id).await?;
    let e = estimates::stored(app, id, estimate_id).await?;
    let pose = frame.pose(&e.estimate.transform(&e.id, "an export")?);
    Ok(match format {
        None => TransformExport::Pose {
            estimate: e.id,
            frame,
            pose,
        },
        Some(f) => TransformExport::Text(render_transform(
            f,
            &pose,
            frame,
            &format!("estimate {}", e.id),
        )),
    })
}

/// A replan as text in `format`.
pub async fn trajectory(
    app: &App,
    id: &str,
    replan_id: &str,
    format: TrajectoryFormat,
) -> Result<String> {
    let loaded = load(app, id).await?;
    let record = replans::get(app, id, replan_id).await?;
    let kinds: Vec<_> = loaded.spec.chain.joints.iter().map(|j| j.kind).collect();
    let replan_id = replan_id.to_string();
    // Up to MAX_SAMPLES samples to format: CPU work.
    app.compute(move || {
        let r = record;
        if let Some(k) = r.joints.iter().position(|q| q.len() != kinds.len()) {
            return Err(Error::Internal(format!(
                "stored replan {replan_id}: sample {k} has {} joints, the session's robot {}",
                r.joints[k].len(),
                kinds.len()
            )));
        }
        let s = &r.summary;
        let about = format!("replan {} (estimate {})", s.id, s.estimate_id);
        Ok(render_trajectory(format, s.dt, &r.joints, &kinds, &about)?)
    })
    .await
}
