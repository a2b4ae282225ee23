//! Storing a measurement batch on PostgreSQL, with any number of
//! instances storing into the same sessions at once.
//!
//! Batches are stored in groups ([`super::group`]: the batches waiting at
//! one instance, in two statements and one transaction for the whole
//! group). A batch is stored alone ([`store_alone`]) when it is urgent (a
//! control loop's, [`Lane::Short`]: it waits for no group) or when its
//! group could not store it: as a group of one, first as it is, then
//! inside a transaction that holds the session's counters' row lock from
//! before the batch is read, which no other instance can overtake.
//!
//! The idempotency key is unique per session in the schema
//! (`batches_session_key`): were two instances to insert the same key at
//! once, the second insert fails (SQLSTATE 23505), its whole statement
//! with it, and reading again finds the first batch and answers with its
//! answer. The counters' guard (see [`super::group`]) makes the same
//! retry happen earlier; both paths end in one stored batch and the same
//! answer for both sends.

use sqlx::Executor;

use super::group::{plan_and_write, LOCK};
use super::{sqlstate, PgStore};
use crate::db::ingest::NewBatch;
use crate::db::{BatchOutcome, Lane, Result};

impl PgStore {
    /// Stores a batch (all of it or nothing) with its idempotency record:
    /// in a group with the other batches waiting, or alone when it is
    /// urgent.
    pub async fn store_batch(&self, batch: NewBatch) -> Result<BatchOutcome> {
        if batch.lane == Lane::Short {
            return self.bounded(store_alone(&self.pool, &batch)).await;
        }
        let answer = self.groups.send(batch).await?;
        self.bounded(async { answer.await.unwrap_or(Err(sqlx::Error::PoolClosed)) })
            .await
    }
}

/// Stores one batch by itself: as it is first; then under the counters'
/// lock, which cannot be overtaken (a third try is only for a key inserted
/// at the same moment, read back by it).
pub(super) async fn store_alone(pool: &sqlx::PgPool, batch: &NewBatch) -> Result<BatchOutcome> {
    let mut last = None;
    for locked in [false, true, true] {
        let tried = if locked {
            let mut tx = pool.begin().await?;
            tx.execute(sqlx::query(LOCK).bind(&batch.session_id))
                .await?;
            let t = plan_and_write(&mut tx, &[batch], None).await;
            if t.is_ok() {
                tx.commit().await?;
            }
            t
        } else {
            let mut c = pool.acquire().await?;
            plan_and_write(&mut c, &[batch], None).await
        };
        match tried {
            Ok(mut answers) => {
                if let Some(answer) = answers.pop().flatten() {
                    return answer;
                }
                // The session changed meanwhile: again.
            }
            // The key went in through another instance at the same moment.
            Err(e) if sqlstate(&e).as_deref() == Some("23505") => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| {
        sqlx::Error::Protocol(format!(
            "the batch for session {} could not be stored in three tries",
            batch.session_id
        ))
    }))
}
