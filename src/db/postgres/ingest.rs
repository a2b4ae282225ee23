//! Storing a measurement batch on PostgreSQL, with any number of
//! instances storing into the same sessions at once.
//!
//! Batches of the bulk lane are stored in groups ([`super::group`]); this
//! is how one batch is stored alone: a batch of the short lane, or one
//! whose group found its session changed by another instance.
//!
//! A batch alone is read, computed and written in two round trips:
//!
//! 1. [`READ`]: in one statement (one snapshot), the batch stored under
//!    the key if any (its fingerprint and answer), the session's counters
//!    and the stored state of the batch's points. A key found answers at
//!    once: replayed (same fingerprint) or a conflict (another).
//! 2. The counts and points after the batch are computed here
//!    ([`NewBatch::apply`]) with its answer, and [`WRITE`] stores them in
//!    one statement, so in one transaction: it updates the counters only
//!    where they still hold the batch count read in step 1 (taking the
//!    counters' row lock), inserts the batch (with its points' labels, by
//!    which its latest samples are found: migration 0003) and upserts the
//!    points whose state changes, only if that update took place. Another
//!    instance's batch into the same session committed in between leaves
//!    the update with no row: nothing is written and the batch is computed
//!    again, now holding the lock ([`LOCK`], then [`READ`], in a
//!    transaction), so the second try cannot lose.
//!
//! The idempotency key is unique per session in the schema
//! (`batches_session_key`): were two instances to insert the same key at
//! once, the second insert fails (SQLSTATE 23505), its whole statement
//! with it, and reading again finds the first batch and answers with its
//! answer. With the counters guard the same retry happens earlier, and
//! both paths end in one stored batch and the same answer for both sends.
//!
//! A session's batches are numbered by an identity column inside the
//! counters' row lock, so within a session their numbers follow the order
//! they were committed in (the order its samples are read back in).

use std::collections::BTreeMap;

use sqlx::postgres::{PgPool, PgRow};
use sqlx::{Executor, Postgres};

use super::{classify, sqlstate, PgStore};
use crate::db::ingest::{NewBatch, PointState};
use crate::db::rows::Columns;
use crate::db::Lane;
use crate::db::{new_id, now_ms, BatchOutcome, Counts, Result};

/// What a batch depends on, in one statement: the batch stored under the
/// key (`$2`, NULL without a key), the counters, and the stored state of
/// the batch's points (`$3`, their labels) as four arrays in one order.
const READ: &str = "SELECT c.batches, c.original, c.current, c.pairs,
            k.fingerprint, k.response,
            p.points, p.originals, p.currents, p.images
     FROM session_counters c
     LEFT JOIN batches k ON k.session_id = c.session_id AND k.idempotency_key = $2
     LEFT JOIN LATERAL (
         SELECT array_agg(point) AS points, array_agg(original) AS originals,
                array_agg(current) AS currents, array_agg(current_image) AS images
         FROM session_points
         WHERE session_id = c.session_id AND point = ANY($3)) p ON true
     WHERE c.session_id = $1";

/// [`READ`] after the counters' row lock is taken (in a transaction).
const LOCK: &str = "SELECT 1 FROM session_counters WHERE session_id = $1 FOR UPDATE";

/// The batch, the counters and the points whose state changes in one
/// statement, if the counters still hold `$2` batches. Returns the batch's
/// number, or no row when the counters had changed (nothing written).
const WRITE: &str = "WITH counters AS (
         UPDATE session_counters
         SET batches = $2 + 1, original = $3, current = $4, pairs = $5
         WHERE session_id = $1 AND batches = $2
         RETURNING session_id
     ), batch AS (
         INSERT INTO batches (id, session_id, frame, idempotency_key, fingerprint, response,
                              created_at, created_by, samples, points)
         SELECT $6, session_id, $7, $8, $9, $10, $11, $12, $13, $14 FROM counters
         RETURNING seq
     ), points AS (
         INSERT INTO session_points (session_id, point, original, current, current_image)
         SELECT $1, p.point, p.original, p.current, p.current_image
         FROM batch, unnest($15::bigint[], $16::boolean[], $17::boolean[], $18::boolean[])
                     AS p(point, original, current, current_image)
         ON CONFLICT (session_id, point) DO UPDATE SET
             original = excluded.original,
             current = excluded.current,
             current_image = excluded.current_image
         RETURNING 1
     )
     SELECT seq FROM batch";

/// What [`READ`] found.
enum Found {
    /// A batch under the key: its fingerprint and answer.
    Key(String, String),
    /// The counters and the stored state of the batch's points.
    State(Counts, BTreeMap<i64, PointState>),
}

fn found(r: &PgRow) -> Result<Found> {
    if let (Some(fp), Some(response)) = (r.opt_text(4)?, r.opt_text(5)?) {
        return Ok(Found::Key(fp, response));
    }
    let counts = Counts {
        batches: r.int(0, "batches")?,
        original: r.int(1, "original")?,
        current: r.int(2, "current")?,
        pairs: r.int(3, "pairs")?,
    };
    let get = |i| sqlx::Row::try_get::<Option<Vec<i64>>, _>(r, i);
    let flags = |i| sqlx::Row::try_get::<Option<Vec<bool>>, _>(r, i);
    let points = get(6)?.unwrap_or_default();
    let (o, c, im) = (
        flags(7)?.unwrap_or_default(),
        flags(8)?.unwrap_or_default(),
        flags(9)?.unwrap_or_default(),
    );
    let mut known = BTreeMap::new();
    for (k, p) in points.into_iter().enumerate() {
        known.insert(
            p,
            PointState {
                original: o.get(k).copied().unwrap_or(false),
                current: c.get(k).copied().unwrap_or(false),
                current_image: im.get(k).copied().unwrap_or(false),
            },
        );
    }
    Ok(Found::State(counts, known))
}

/// The outcome of one try.
enum Try {
    Done(BatchOutcome),
    /// Another batch went in first: compute again.
    Again,
}

impl PgStore {
    /// Stores a batch (all of it or nothing) with its idempotency record:
    /// a batch of the short lane alone at once, any other in the next
    /// group of this instance ([`super::group`]).
    pub async fn store_batch(&self, batch: NewBatch) -> Result<BatchOutcome> {
        self.bounded(async {
            match batch.lane {
                Lane::Short => store_alone(&self.pool, &batch).await,
                Lane::Bulk => self.groups.send(batch).await,
            }
        })
        .await
    }
}

/// Stores a batch alone: read, compute and write unguarded first; then
/// under the counters' lock, which cannot be overtaken (a third try is
/// only for a key inserted at the same moment, read back by it).
pub(super) async fn store_alone(pool: &PgPool, batch: &NewBatch) -> Result<BatchOutcome> {
    for locked in [false, true, true] {
        let done = if locked {
            let mut tx = pool.begin().await?;
            tx.execute(sqlx::query(LOCK).bind(&batch.session_id))
                .await?;
            let t = try_once(&mut tx, batch).await?;
            tx.commit().await?;
            t
        } else {
            let mut c = pool.acquire().await?;
            try_once(&mut c, batch).await?
        };
        if let Try::Done(outcome) = done {
            return Ok(outcome);
        }
    }
    Err(sqlx::Error::Protocol(format!(
        "the batch for session {} could not be stored in three tries",
        batch.session_id
    )))
}

/// One read, compute and write of the batch on `c` (a connection, or a
/// transaction holding the counters' lock).
async fn try_once(c: &mut sqlx::PgConnection, b: &NewBatch) -> Result<Try> {
    let labels: Vec<i64> = b.points.keys().copied().collect();
    let row = sqlx::query(READ)
        .bind(&b.session_id)
        .bind(&b.key)
        .bind(&labels)
        .fetch_optional(&mut *c)
        .await?
        .ok_or_else(|| {
            sqlx::Error::Protocol(format!("session {} has no counters", b.session_id))
        })?;
    let (before, known) = match found(&row)? {
        Found::Key(fp, response) => {
            return Ok(Try::Done(if fp == b.fingerprint {
                BatchOutcome::Replayed(response)
            } else {
                BatchOutcome::Conflict
            }))
        }
        Found::State(counts, known) => (counts, known),
    };
    let (counts, after) = b.apply(before, &known);
    let batch_id = new_id("bat");
    let response = (b.respond)(&batch_id, counts);
    let (mut points, mut originals, mut currents, mut images) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // Only the points whose state changes.
    for (p, state, _) in after.iter().filter(|(p, s, _)| known.get(p) != Some(s)) {
        points.push(*p);
        originals.push(state.original);
        currents.push(state.current);
        images.push(state.current_image);
    }
    let written = sqlx::query_scalar::<Postgres, i64>(WRITE)
        .bind(&b.session_id)
        .bind(before.batches)
        .bind(counts.original)
        .bind(counts.current)
        .bind(counts.pairs)
        .bind(&batch_id)
        .bind(b.frame.as_str())
        .bind(&b.key)
        .bind(&b.fingerprint)
        .bind(&response)
        .bind(now_ms())
        .bind(&b.created_by)
        .bind(&b.samples)
        .bind(&labels)
        .bind(&points)
        .bind(&originals)
        .bind(&currents)
        .bind(&images)
        .fetch_optional(&mut *c)
        .await;
    match written {
        Ok(Some(_seq)) => Ok(Try::Done(BatchOutcome::Stored(response))),
        Ok(None) => Ok(Try::Again),
        // The key went in through another instance at the same moment.
        Err(e) if sqlstate(&e).as_deref() == Some("23505") => Ok(Try::Again),
        Err(e) => Err(classify(e)),
    }
}
