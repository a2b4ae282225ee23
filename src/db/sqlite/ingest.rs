//! Storing a measurement batch on SQLite: one bulk write job that checks
//! the idempotency key, inserts the batch with its samples (one JSON text
//! in the batch's row, encoded before the job reaches the writer; see
//! `migrations/sqlite/0007_samples_in_batches.sql`), and updates the
//! session's counters and per-point state, all in the writer's
//! transaction, on the writer's thread with prepared statements (no round
//! trip to another thread). The idempotency key is checked only there, in
//! the writer's transaction: a retry in the same group as the first try
//! finds it, and a committed key costs no extra read on every upload.

use std::collections::BTreeMap;

use super::SqliteStore;
use crate::db::ingest::{NewBatch, PointAfter, PointState};
use crate::db::{new_id, now_ms, BatchOutcome, Counts, Result};

/// Runs on the write connection itself, on the writer's thread (a bulk
/// job): reads what the batch depends on (a batch stored under the key,
/// the session's counters, the last batch number, the state of the
/// batch's points), then writes the counters, the batch with its samples
/// and the points' state, each with a prepared statement the writer keeps
/// from group to group.
fn run(b: NewBatch, c: &rusqlite::Connection) -> rusqlite::Result<BatchOutcome> {
    use rusqlite::OptionalExtension;
    if let Some(key) = &b.key {
        let earlier: Option<(String, String)> = c
            .prepare_cached(
                "SELECT fingerprint, response FROM batches
                 WHERE session_id = ?1 AND idempotency_key = ?2",
            )?
            .query_row((&b.session_id, key), |r| Ok((r.get(0)?, r.get(1)?)))
            .optional()?;
        if let Some((fp, response)) = earlier {
            return Ok(if fp == b.fingerprint {
                BatchOutcome::Replayed(response)
            } else {
                BatchOutcome::Conflict
            });
        }
    }
    let before = c
        .prepare_cached(
            "SELECT batches, original, current, pairs FROM session_counters
             WHERE session_id = ?1",
        )?
        .query_row([&b.session_id], |r| {
            Ok(Counts {
                batches: r.get(0)?,
                original: r.get(1)?,
                current: r.get(2)?,
                pairs: r.get(3)?,
            })
        })
        .optional()?
        .unwrap_or_default();
    let last_seq: i64 = c
        .prepare_cached("SELECT seq FROM sqlite_sequence WHERE name = 'batches'")?
        .query_row([], |r| r.get(0))
        .optional()?
        .unwrap_or(0);

    // The stored state of the batch's points: the session's points in the
    // batch's range of labels, in one range read of the primary key.
    let mut known: BTreeMap<i64, PointState> = BTreeMap::new();
    if let Some((lo, hi)) = b.point_range() {
        let mut st = c.prepare_cached(
            "SELECT point, original, current, current_image FROM session_points
             WHERE session_id = ?1 AND point BETWEEN ?2 AND ?3",
        )?;
        let mut rows = st.query((&b.session_id, lo, hi))?;
        while let Some(r) = rows.next()? {
            let point: i64 = r.get(0)?;
            if b.points.contains_key(&point) {
                known.insert(
                    point,
                    PointState {
                        original: r.get(1)?,
                        current: r.get(2)?,
                        current_image: r.get(3)?,
                    },
                );
            }
        }
    }
    let (counts, after_batch) = b.apply(before, &known);
    // The single writer is the only one numbering batches: the next
    // number is the last one given (AUTOINCREMENT's record) plus one.
    let seq = last_seq + 1;
    let batch_id = new_id("bat");
    let response = (b.respond)(&batch_id, counts);

    c.prepare_cached(
        "INSERT INTO session_counters (session_id, batches, original, current, pairs)
         VALUES (?1, ?2, ?3, ?4, ?5)
         ON CONFLICT (session_id) DO UPDATE SET
             batches = excluded.batches,
             original = excluded.original,
             current = excluded.current,
             pairs = excluded.pairs",
    )?
    .execute((
        &b.session_id,
        counts.batches,
        counts.original,
        counts.current,
        counts.pairs,
    ))?;
    c.prepare_cached(
        "INSERT INTO batches (seq, id, session_id, frame, idempotency_key, fingerprint, response,
                              created_at, created_by, samples)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
    )?
    .execute((
        seq,
        &batch_id,
        &b.session_id,
        b.frame.as_str(),
        &b.key,
        &b.fingerprint,
        &response,
        now_ms(),
        &b.created_by,
        &b.samples,
    ))?;
    insert_many(
        c,
        &POINTS_SQL,
        &after_batch,
        |st, at, _, (p, state, bp): &PointAfter| {
            st.raw_bind_parameter(at, &b.session_id)?;
            st.raw_bind_parameter(at + 1, p)?;
            st.raw_bind_parameter(at + 2, state.original)?;
            st.raw_bind_parameter(at + 3, state.current)?;
            st.raw_bind_parameter(at + 4, state.current_image)?;
            st.raw_bind_parameter(at + 5, bp.original_idx.map(|_| seq))?;
            st.raw_bind_parameter(at + 6, bp.original_idx)?;
            st.raw_bind_parameter(at + 7, bp.current_idx.map(|_| seq))?;
            st.raw_bind_parameter(at + 8, bp.current_idx)
        },
    )?;
    Ok(BatchOutcome::Stored(response))
}

/// A multi-row `INSERT`: `head`, then `VALUES` with `cols` parameters a
/// row, then `tail`; its statement texts for 1, 2, 4, … [`MOST_ROWS`] rows,
/// made once.
struct MultiInsert {
    cols: usize,
    /// `sql[k]`: the statement for `2^k` rows.
    sql: Vec<String>,
}

/// Most rows in one statement (9 parameters a row: 288 of SQLite's 32,766).
const MOST_ROWS: usize = 32;

impl MultiInsert {
    fn new(head: &str, cols: usize, tail: &str) -> MultiInsert {
        let row = format!("({})", vec!["?"; cols].join(", "));
        let sql = (0..=MOST_ROWS.trailing_zeros())
            .map(|k| {
                format!(
                    "{head} VALUES {} {tail}",
                    vec![row.as_str(); 1 << k].join(", ")
                )
            })
            .collect();
        MultiInsert { cols, sql }
    }
}

static POINTS_SQL: std::sync::LazyLock<MultiInsert> = std::sync::LazyLock::new(|| {
    MultiInsert::new(
        "INSERT INTO session_points (session_id, point, original, current, current_image,
                                     original_seq, original_idx, current_seq, current_idx)",
        9,
        // `WHERE true` is not needed after VALUES; the upsert keeps the
        // pointers of a frame the batch has no sample in.
        "ON CONFLICT (session_id, point) DO UPDATE SET
             original = excluded.original,
             current = excluded.current,
             current_image = excluded.current_image,
             original_seq = coalesce(excluded.original_seq, original_seq),
             original_idx = coalesce(excluded.original_idx, original_idx),
             current_seq = coalesce(excluded.current_seq, current_seq),
             current_idx = coalesce(excluded.current_idx, current_idx)",
    )
});

/// Inserts `rows` with `m`'s statements: as many rows a statement as the
/// largest power of two not above what is left (at most [`MOST_ROWS`]), so
/// the 18 points of a batch take two statements (16 + 2 rows) and a few cached
/// statements serve every batch size. `bind(statement, first parameter,
/// index of the row in rows, row)` binds one row's parameters.
fn insert_many<R>(
    c: &rusqlite::Connection,
    m: &MultiInsert,
    rows: &[R],
    bind: impl Fn(&mut rusqlite::Statement<'_>, usize, usize, &R) -> rusqlite::Result<()>,
) -> rusqlite::Result<()> {
    let mut done = 0;
    while done < rows.len() {
        let left = rows.len() - done;
        let k = (left.min(MOST_ROWS)).ilog2() as usize;
        let n = 1 << k;
        let mut st = c.prepare_cached(&m.sql[k])?;
        for (j, row) in rows[done..done + n].iter().enumerate() {
            bind(&mut st, j * m.cols + 1, done + j, row)?;
        }
        st.raw_execute()?;
        done += n;
    }
    Ok(())
}

impl SqliteStore {
    /// Stores a batch (all of it or nothing) with its idempotency record,
    /// in the writer's next group, in the batch's lane.
    pub async fn store_batch(&self, batch: NewBatch) -> Result<BatchOutcome> {
        self.writer
            .write_direct(batch.lane, move |c| {
                run(batch, c).map_err(super::writer::sqlite_error)
            })
            .await
    }
}
