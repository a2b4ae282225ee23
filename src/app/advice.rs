//! Advice on where to measure next, at the session's latest estimate (for
//! the methods that give it).

use crate::session::advice::{self, Advice, AdviceRequest};
use crate::session::{self, Error as SessionError};

use super::sessions::load;
use super::{App, Error, Result};

/// Most candidates of one advice request.
pub const MAX_CANDIDATES: usize = 10_000;

/// Advice for `count` (default 1) of `candidates`: grid points in E_b
/// (mm) for internal sessions, joint configurations for kinematic ones
/// (the method reads them).
pub async fn advise(
    app: &App,
    id: &str,
    candidates: Vec<Vec<f64>>,
    count: Option<u64>,
) -> Result<Advice> {
    let loaded = load(app, id).await?;
    if !loaded.spec.method.module().advises() {
        let takers: Vec<&str> = session::Method::ALL
            .iter()
            .filter(|m| m.module().advises())
            .map(|m| m.as_str())
            .collect();
        return Err(SessionError::invalid(
            "candidates",
            format!(
                "advice is for sessions of method {}",
                takers
                    .iter()
                    .map(|t| format!("`{t}`"))
                    .collect::<Vec<_>>()
                    .join(" or ")
            ),
        )
        .into());
    }
    if candidates.is_empty() || candidates.len() > MAX_CANDIDATES {
        return Err(Error::invalid(
            "candidates",
            format!("give 1 to {MAX_CANDIDATES} points"),
        ));
    }
    let count = match count {
        None => 1,
        Some(n) if n >= 1 && n as usize <= candidates.len() => n as usize,
        Some(_) => {
            return Err(Error::invalid(
                "count",
                format!(
                    "must be 1 to the number of candidates ({})",
                    candidates.len()
                ),
            ))
        }
    };
    let stored = app
        .db
        .latest_estimate(id)
        .await?
        .ok_or_else(|| Error::NoEstimate(id.to_string()))?;
    let request = AdviceRequest {
        latest: stored.estimate.latest(&stored.id)?,
        candidates,
        count,
    };
    let samples = app.db.samples(id).await?;
    let spec = loaded.spec;
    app.compute(move || Ok(advice::advise(&spec, &samples, &request)?))
        .await
}
