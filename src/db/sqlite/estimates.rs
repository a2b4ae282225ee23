//! Estimates and replans on SQLite (the records and their columns:
//! [`crate::db::estimates`]).

use super::readers::ReadError;
use super::writer::insert_row;
use super::SqliteStore;
use crate::db::estimates::{
    estimate_row, replan_row, summary_row, EstimateValues, ReplanValues, ESTIMATE_COLUMNS,
    REPLAN_DETAIL_COLUMNS, SUMMARY_COLUMNS,
};
use crate::db::{EstimateRecord, Lane, ReplanRecord, ReplanSummaryRecord, Result};

/// The session's latest estimate.
static LATEST_ESTIMATE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        "SELECT {ESTIMATE_COLUMNS} FROM estimates WHERE session_id = ? ORDER BY seq DESC LIMIT 1"
    )
});

/// The estimate's row, one `?` per column of [`ESTIMATE_COLUMNS`].
static INSERT_ESTIMATE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    let n = ESTIMATE_COLUMNS.split(',').count();
    format!(
        "INSERT INTO estimates ({ESTIMATE_COLUMNS}) VALUES ({})",
        vec!["?"; n].join(", ")
    )
});

/// The replans of a session, oldest first.
static REPLANS: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!("SELECT {SUMMARY_COLUMNS} FROM replans WHERE session_id = ? ORDER BY seq")
});

/// [`SqliteStore::replans`] on a `rusqlite` connection.
pub(super) fn replans_on(
    c: &rusqlite::Connection,
    session_id: &str,
) -> std::result::Result<Vec<ReplanSummaryRecord>, ReadError> {
    let mut st = c.prepare_cached(&REPLANS)?;
    let mut rows = st.query([session_id])?;
    let mut out = Vec::new();
    while let Some(r) = rows.next()? {
        out.push(summary_row(r)?);
    }
    Ok(out)
}

/// [`SqliteStore::replans`] in a read transaction of the pool.
pub(super) async fn replans_in(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    session_id: &str,
) -> Result<Vec<ReplanSummaryRecord>> {
    let rows = sqlx::query(&REPLANS)
        .bind(session_id)
        .fetch_all(&mut **tx)
        .await?;
    rows.iter().map(summary_row).collect()
}

impl SqliteStore {
    /// Stores an estimate.
    pub async fn insert_estimate(&self, e: &EstimateRecord) -> Result<()> {
        let v = EstimateValues::of(e);
        // A short direct job: the caller waits on it (see `writer`).
        self.writer
            .write_direct(Lane::Short, move |c| {
                insert_row(
                    c,
                    &INSERT_ESTIMATE,
                    rusqlite::params![
                        v.id,
                        v.session_id,
                        v.created_at,
                        v.created_by,
                        v.request,
                        v.answer,
                        v.method,
                        v.solver,
                        v.parameterization,
                        v.estimator,
                        v.base_from_current,
                        v.points,
                        v.iterations,
                        v.converged as i64,
                        v.residual_rms,
                        v.residuals,
                        v.covariance,
                        v.std_position,
                        v.std_rotation,
                        v.condition_number,
                        v.accepted.map(i64::from),
                        v.rejections,
                        v.velocity_dt,
                        v.velocity_linear,
                        v.velocity_angular,
                        v.underdetermined as i64,
                        v.calibration,
                    ],
                )
            })
            .await
    }

    /// The session's latest estimate.
    pub async fn latest_estimate(&self, session_id: &str) -> Result<Option<EstimateRecord>> {
        // One indexed row: on the caller's thread (see `readers`).
        let inline = self.inline.read(|c| {
            let mut st = c.prepare_cached(&LATEST_ESTIMATE)?;
            let mut rows = st.query([session_id])?;
            Ok(rows.next()?.map(estimate_row).transpose()?)
        });
        if let Some(r) = inline {
            return r;
        }
        let row = sqlx::query(&LATEST_ESTIMATE)
            .bind(session_id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(estimate_row).transpose()
    }

    pub async fn list_estimates(
        &self,
        session_id: &str,
        limit: i64,
    ) -> Result<Vec<EstimateRecord>> {
        let rows = sqlx::query(&format!(
            "SELECT {ESTIMATE_COLUMNS} FROM estimates
             WHERE session_id = ? ORDER BY seq DESC LIMIT ?"
        ))
        .bind(session_id)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter().map(estimate_row).collect()
    }

    pub async fn get_estimate(&self, session_id: &str, id: &str) -> Result<Option<EstimateRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {ESTIMATE_COLUMNS} FROM estimates WHERE session_id = ? AND id = ?"
        ))
        .bind(session_id)
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(estimate_row).transpose()
    }

    /// Stores a replan.
    pub async fn insert_replan(&self, r: &ReplanRecord) -> Result<()> {
        let v = ReplanValues::of(r);
        let r = r.clone();
        // A short direct job: the caller waits on it (see `writer`).
        self.writer
            .write_direct(Lane::Short, move |c| {
                let s = &r.summary;
                insert_row(
                    c,
                    "INSERT INTO replans (id, session_id, estimate_id, created_at, created_by,
                                          dt, samples, joints, max_position_error,
                                          max_orientation_error, position_sigma,
                                          max_position_sigma)
                     VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    rusqlite::params![
                        s.id,
                        s.session_id,
                        s.estimate_id,
                        s.created_at,
                        r.created_by,
                        s.dt,
                        s.samples as i64,
                        v.joints,
                        s.max_position_error,
                        s.max_orientation_error,
                        v.position_sigma,
                        r.max_position_sigma,
                    ],
                )
            })
            .await
    }

    pub async fn replans(&self, session_id: &str) -> Result<Vec<ReplanSummaryRecord>> {
        let rows = sqlx::query(&REPLANS)
            .bind(session_id)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(summary_row).collect()
    }

    pub async fn get_replan(&self, session_id: &str, id: &str) -> Result<Option<ReplanRecord>> {
        let row = sqlx::query(&format!(
            "SELECT {SUMMARY_COLUMNS}, {REPLAN_DETAIL_COLUMNS}
             FROM replans WHERE session_id = ? AND id = ?"
        ))
        .bind(session_id)
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(replan_row).transpose()
    }
}

#[cfg(test)]
mod tests;
