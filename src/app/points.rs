//! A session's paired points, each in its own frame, as the estimators see
//! them.

use crate::session::Pairs;

use super::sessions::load;
use super::{App, Result};

/// The session's pairs (original in E_b, current in E_b1; mm), by
/// ascending label.
pub async fn list(app: &App, id: &str) -> Result<Pairs> {
    let loaded = load(app, id).await?;
    let samples = app.db.samples(id).await?;
    let spec = loaded.spec;
    // Forward kinematics per sample: CPU work, on the bounded pool.
    app.compute(move || Ok(spec.pairs(&samples)?)).await
}
