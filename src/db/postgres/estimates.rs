//! Estimates and replans on PostgreSQL (the records and their columns:
//! [`crate::db::estimates`]).

use super::PgStore;
use crate::db::estimates::{
    estimate_row, replan_row, summary_row, EstimateValues, ReplanValues, ESTIMATE_COLUMNS,
    REPLAN_DETAIL_COLUMNS, SUMMARY_COLUMNS,
};
use crate::db::{EstimateRecord, ReplanRecord, ReplanSummaryRecord, Result};

/// The estimate's row, `$1`… per column of [`ESTIMATE_COLUMNS`].
static INSERT_ESTIMATE: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    let n = ESTIMATE_COLUMNS.split(',').count();
    let params: Vec<String> = (1..=n).map(|i| format!("${i}")).collect();
    format!(
        "INSERT INTO estimates ({ESTIMATE_COLUMNS}) VALUES ({})",
        params.join(", ")
    )
});

impl PgStore {
    pub async fn insert_estimate(&self, e: &EstimateRecord) -> Result<()> {
        let v = EstimateValues::of(e);
        self.bounded(async {
            sqlx::query(&INSERT_ESTIMATE)
                .bind(&v.id)
                .bind(&v.session_id)
                .bind(v.created_at)
                .bind(&v.created_by)
                .bind(&v.request)
                .bind(&v.answer)
                .bind(v.method)
                .bind(&v.solver)
                .bind(&v.parameterization)
                .bind(&v.estimator)
                .bind(&v.base_from_current)
                .bind(&v.points)
                .bind(v.iterations)
                .bind(v.converged)
                .bind(v.residual_rms)
                .bind(&v.residuals)
                .bind(&v.covariance)
                .bind(&v.std_position)
                .bind(&v.std_rotation)
                .bind(v.condition_number)
                .bind(v.accepted)
                .bind(&v.rejections)
                .bind(v.velocity_dt)
                .bind(&v.velocity_linear)
                .bind(&v.velocity_angular)
                .bind(v.underdetermined)
                .bind(&v.calibration)
                .execute(&self.pool)
                .await
                .map(|_| ())
        })
        .await
    }

    pub async fn latest_estimate(&self, session_id: &str) -> Result<Option<EstimateRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {ESTIMATE_COLUMNS} FROM estimates WHERE session_id = $1
                 ORDER BY seq DESC LIMIT 1"
            ))
            .bind(session_id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(estimate_row).transpose()
        })
        .await
    }

    pub async fn list_estimates(
        &self,
        session_id: &str,
        limit: i64,
    ) -> Result<Vec<EstimateRecord>> {
        self.bounded(async {
            let rows = sqlx::query(&format!(
                "SELECT {ESTIMATE_COLUMNS} FROM estimates WHERE session_id = $1
                 ORDER BY seq DESC LIMIT $2"
            ))
            .bind(session_id)
            .bind(limit)
            .fetch_all(&self.pool)
            .await?;
            rows.iter().map(estimate_row).collect()
        })
        .await
    }

    pub async fn get_estimate(&self, session_id: &str, id: &str) -> Result<Option<EstimateRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {ESTIMATE_COLUMNS} FROM estimates WHERE session_id = $1 AND id = $2"
            ))
            .bind(session_id)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(estimate_row).transpose()
        })
        .await
    }

    pub async fn insert_replan(&self, r: &ReplanRecord) -> Result<()> {
        let v = ReplanValues::of(r);
        let s = &r.summary;
        self.bounded(async {
            sqlx::query(
                "INSERT INTO replans (id, session_id, estimate_id, created_at, created_by, dt,
                                      samples, joints, max_position_error, max_orientation_error,
                                      position_sigma, max_position_sigma)
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12)",
            )
            .bind(&s.id)
            .bind(&s.session_id)
            .bind(&s.estimate_id)
            .bind(s.created_at)
            .bind(&r.created_by)
            .bind(s.dt)
            .bind(s.samples as i64)
            .bind(&v.joints)
            .bind(s.max_position_error)
            .bind(s.max_orientation_error)
            .bind(&v.position_sigma)
            .bind(r.max_position_sigma)
            .execute(&self.pool)
            .await
            .map(|_| ())
        })
        .await
    }

    pub async fn replans(&self, session_id: &str) -> Result<Vec<ReplanSummaryRecord>> {
        self.bounded(async {
            let rows = sqlx::query(&format!(
                "SELECT {SUMMARY_COLUMNS} FROM replans WHERE session_id = $1 ORDER BY seq"
            ))
            .bind(session_id)
            .fetch_all(&self.pool)
            .await?;
            rows.iter().map(summary_row).collect()
        })
        .await
    }

    pub async fn get_replan(&self, session_id: &str, id: &str) -> Result<Option<ReplanRecord>> {
        self.bounded(async {
            let row = sqlx::query(&format!(
                "SELECT {SUMMARY_COLUMNS}, {REPLAN_DETAIL_COLUMNS}
                 FROM replans WHERE session_id = $1 AND id = $2"
            ))
            .bind(session_id)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
            row.as_ref().map(replan_row).transpose()
        })
        .await
    }
}
