//! A session's stored estimates: its list, newest first, and one estimate
//! as it was answered.

use crate::db::EstimateRecord;

use super::sessions::load;
use super::{App, Error, Result};

/// An estimate of the session, or 404 naming it.
pub async fn get(app: &App, session_id: &str, estimate_id: &str) -> Result<EstimateRecord> {
    load(app, session_id).await?;
    stored(app, session_id, estimate_id).await
}

/// An estimate of the session (known to exist), or 404 naming it.
pub(crate) async fn stored(
    app: &App,
    session_id: &str,
    estimate_id: &str,
) -> Result<EstimateRecord> {
    app.db
        .get_estimate(session_id, estimate_id)
        .await?
        .ok_or_else(|| Error::NotFound {
            what: "estimate",
            id: estimate_id.to_string(),
        })
}

/// The session's estimates, newest first, at most `limit` (1 to 1000).
pub async fn list(app: &App, session_id: &str, limit: i64) -> Result<Vec<EstimateRecord>> {
    if !(1..=super::sessions::MAX_LIST).contains(&limit) {
        return Err(Error::invalid(
            "limit",
            format!("must be 1 to {}", super::sessions::MAX_LIST),
        ));
    }
    load(app, session_id).await?;
    Ok(app.db.list_estimates(session_id, limit).await?)
}
