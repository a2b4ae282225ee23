//! Storing a measurement batch: one bulk write job that checks the
//! idempotency key, inserts the batch with its samples (one JSON text in
//! the batch's row, encoded before the job reaches the writer; see
//! `migrations/0007_samples_in_batches.sql`), and updates the session's
//! counters and per-point state, all in the writer's transaction, on the
//! writer's thread with prepared statements (no round trip to another
//! thread). The answer's counts come from the counters;
//! no sample is read back. The idempotency key is checked only there, in
//! the writer's transaction: a retry in the same group as the first try
//! finds it, and a committed key costs no extra read on every upload.

use std::collections::BTreeMap;

use super::{new_id, now_ms, BatchOutcome, Counts, Db, Result};
use crate::session::{Frame, Sample};

use crate::session::Originals;
/// The session's rule for counting usable points (its method's).
pub use crate::session::Pairing;

/// What is known of one point of a session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct PointState {
    original: bool,
    current: bool,
    /// The latest current sample has an image point.
    current_image: bool,
}

impl Pairing {
    fn paired(&self, point: i64, s: PointState) -> bool {
        match self.originals {
            Originals::Points => s.original,
            // counted per sample in the batch's job, not per point
            Originals::Samples => false,
            Originals::Paired => {
                s.current
                    && if self.current_image_only {
                        s.current_image
                    } else {
                        s.original || (0..self.grid_points).contains(&point)
                    }
            }
        }
    }
}

/// A point of the batch: its state from the batch alone, and the index in
/// the batch of its last sample in each frame.
#[derive(Debug, Clone, Copy, Default)]
struct BatchPoint {
    state: PointState,
    original_idx: Option<i64>,
    current_idx: Option<i64>,
}

/// A sample as it is stored in its batch's `samples` array: `[frame,
/// point, joints, position, image, depth]`, each of the last four null when
/// absent (migration 0007), and, only when the sample names them (API
/// v1.2), two more: `camera` (the index of the camera that saw `image`, or
/// null) and `tool_pose` (the tool's pose in E_b as 12 numbers, the
/// rotation's rows then the translation in mm, or null). A batch written
/// before v1.2 reads as it did; serde_json writes every f64 so that it
/// reads back exactly.
#[derive(serde::Serialize)]
struct StoredSample<'a>(
    &'a str,
    i64,
    &'a Option<Vec<f64>>,
    &'a Option<[f64; 3]>,
    &'a Option<[f64; 2]>,
    Option<f64>,
);

/// [`StoredSample`] with the members of v1.2.
#[derive(serde::Serialize)]
struct StoredView<'a>(
    &'a str,
    i64,
    &'a Option<Vec<f64>>,
    &'a Option<[f64; 3]>,
    &'a Option<[f64; 2]>,
    Option<f64>,
    Option<usize>,
    Option<[f64; 12]>,
);

fn pose_numbers(p: &crate::core::pose::Pose) -> [f64; 12] {
    let r = &p.rotation;
    let t = &p.translation;
    [
        r[(0, 0)],
        r[(0, 1)],
        r[(0, 2)],
        r[(1, 0)],
        r[(1, 1)],
        r[(1, 2)],
        r[(2, 0)],
        r[(2, 1)],
        r[(2, 2)],
        t.x,
        t.y,
        t.z,
    ]
}

fn pose_of_numbers(v: &[f64; 12]) -> crate::core::pose::Pose {
    crate::core::pose::Pose::new(
        nalgebra::Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]),
        nalgebra::Vector3::new(v[9], v[10], v[11]),
    )
}

/// The `samples` text of a batch (see [`StoredSample`]).
pub(super) fn encode_samples(samples: &[Sample]) -> String {
    let mut out = String::with_capacity(64 * samples.len() + 2);
    out.push('[');
    for (i, s) in samples.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let (frame, point) = (s.frame.as_str(), s.point);
        // Serialising numbers, options and arrays cannot fail.
        let row = if s.camera.is_none() && s.tool_pose.is_none() {
            serde_json::to_string(&StoredSample(
                frame,
                point,
                &s.joints,
                &s.position,
                &s.image,
                s.depth,
            ))
        } else {
            serde_json::to_string(&StoredView(
                frame,
                point,
                &s.joints,
                &s.position,
                &s.image,
                s.depth,
                s.camera,
                s.tool_pose.as_ref().map(pose_numbers),
            ))
        };
        out.push_str(&row.unwrap_or_default());
    }
    out.push(']');
    out
}

/// A stored sample as it is read back (see [`StoredSample`]): six members,
/// or eight.
struct ReadSample<'a> {
    frame: std::borrow::Cow<'a, str>,
    point: i64,
    joints: Option<Vec<f64>>,
    position: Option<[f64; 3]>,
    image: Option<[f64; 2]>,
    depth: Option<f64>,
    camera: Option<usize>,
    tool_pose: Option<[f64; 12]>,
}

impl<'de: 'a, 'a> serde::Deserialize<'de> for ReadSample<'a> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visitor<'a>(std::marker::PhantomData<&'a ()>);
        impl<'de: 'a, 'a> serde::de::Visitor<'de> for Visitor<'a> {
            type Value = ReadSample<'a>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("[frame, point, joints, position, image, depth(, camera, tool_pose)]")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> std::result::Result<Self::Value, A::Error> {
                use serde::de::Error as _;
                let missing = |i: usize| A::Error::invalid_length(i, &"6 or 8 members");
                #[derive(serde::Deserialize)]
                struct Frame<'a>(#[serde(borrow)] std::borrow::Cow<'a, str>);
                let frame: Frame<'de> = seq.next_element()?.ok_or_else(|| missing(0))?;
                let point = seq.next_element()?.ok_or_else(|| missing(1))?;
                let joints = seq.next_element()?.ok_or_else(|| missing(2))?;
                let position = seq.next_element()?.ok_or_else(|| missing(3))?;
                let image = seq.next_element()?.ok_or_else(|| missing(4))?;
                let depth = seq.next_element()?.ok_or_else(|| missing(5))?;
                let (camera, tool_pose) = match seq.next_element::<Option<usize>>()? {
                    None => (None, None),
                    Some(camera) => (camera, seq.next_element()?.ok_or_else(|| missing(7))?),
                };
                if seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                    return Err(A::Error::invalid_length(9, &"6 or 8 members"));
                }
                Ok(ReadSample {
                    frame: frame.0,
                    point,
                    joints,
                    position,
                    image,
                    depth,
                    camera,
                    tool_pose,
                })
            }
        }
        d.deserialize_seq(Visitor(std::marker::PhantomData))
    }
}

/// The samples of a batch's `samples` text, in their order in the batch;
/// appended to `into`.
pub(super) fn decode_samples(text: &str, into: &mut Vec<Sample>) -> Result<()> {
    let bad = |why: String| sqlx::Error::Decode(format!("column samples: {why}").into());
    let rows: Vec<ReadSample<'_>> = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    into.reserve(rows.len());
    for r in rows {
        into.push(Sample {
            frame: Frame::parse(&r.frame).ok_or_else(|| bad(format!("frame {:?}", r.frame)))?,
            point: r.point,
            joints: r.joints,
            position: r.position,
            image: r.image,
            depth: r.depth,
            camera: r.camera,
            tool_pose: r.tool_pose.as_ref().map(pose_of_numbers),
        });
    }
    Ok(())
}

struct BatchJob {
    session_id: String,
    key: Option<String>,
    fingerprint: String,
    frame: Frame,
    /// The samples, encoded ([`encode_samples`]).
    samples: String,
    /// Samples in each frame.
    n_original: i64,
    n_current: i64,
    /// Each point of the batch.
    points: BTreeMap<i64, BatchPoint>,
    pairing: Pairing,
    /// Id of the token that stored it.
    created_by: Option<String>,
}

impl BatchJob {
    /// Runs on the write connection itself, on the writer's thread (a bulk
    /// job): reads what the batch depends on (a batch stored under the key,
    /// the session's counters, the last batch number, the state of the
    /// batch's points), then writes the counters, the batch with its
    /// samples and the points' state, each with a prepared statement the
    /// writer keeps from group to group.
    fn run(
        self,
        c: &rusqlite::Connection,
        respond: impl FnOnce(&str, Counts) -> String,
    ) -> rusqlite::Result<BatchOutcome> {
        use rusqlite::OptionalExtension;
        if let Some(key) = &self.key {
            let earlier: Option<(String, String)> = c
                .prepare_cached(
                    "SELECT fingerprint, response FROM batches
                     WHERE session_id = ?1 AND idempotency_key = ?2",
                )?
                .query_row((&self.session_id, key), |r| Ok((r.get(0)?, r.get(1)?)))
                .optional()?;
            if let Some((fp, response)) = earlier {
                return Ok(if fp == self.fingerprint {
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
            .query_row([&self.session_id], |r| {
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

        // The new state of the batch's points and the change of pairs: the
        // session's points in the batch's range of labels, in one range
        // read of the primary key.
        let mut known: BTreeMap<i64, PointState> = BTreeMap::new();
        if let (Some((&lo, _)), Some((&hi, _))) =
            (self.points.first_key_value(), self.points.last_key_value())
        {
            let mut st = c.prepare_cached(
                "SELECT point, original, current, current_image FROM session_points
                 WHERE session_id = ?1 AND point BETWEEN ?2 AND ?3",
            )?;
            let mut rows = st.query((&self.session_id, lo, hi))?;
            while let Some(r) = rows.next()? {
                let point: i64 = r.get(0)?;
                if self.points.contains_key(&point) {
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
        let mut pairs_delta = 0i64;
        let mut after_batch: Vec<(i64, PointState, BatchPoint)> =
            Vec::with_capacity(self.points.len());
        for (&point, bp) in &self.points {
            let from_batch = &bp.state;
            let was = known.get(&point).copied().unwrap_or_default();
            let after = PointState {
                original: was.original || from_batch.original,
                current: was.current || from_batch.current,
                current_image: if from_batch.current {
                    from_batch.current_image
                } else {
                    was.current_image
                },
            };
            pairs_delta += i64::from(self.pairing.paired(point, after))
                - i64::from(self.pairing.paired(point, was));
            after_batch.push((point, after, *bp));
        }
        let (n_original, n_current) = (self.n_original, self.n_current);
        if self.pairing.originals == Originals::Samples {
            pairs_delta = n_original;
        }
        let counts = Counts {
            batches: before.batches + 1,
            original: before.original + n_original,
            current: before.current + n_current,
            pairs: before.pairs + pairs_delta,
        };
        // The single writer is the only one numbering batches: the next
        // number is the last one given (AUTOINCREMENT's record) plus one.
        let seq = last_seq + 1;
        let batch_id = new_id("bat");
        let response = respond(&batch_id, counts);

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
            &self.session_id,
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
            &self.session_id,
            self.frame.as_str(),
            &self.key,
            &self.fingerprint,
            &response,
            now_ms(),
            &self.created_by,
            &self.samples,
        ))?;
        insert_many(c, &POINTS_SQL, &after_batch, |st, at, _, (p, state, bp)| {
            st.raw_bind_parameter(at, &self.session_id)?;
            st.raw_bind_parameter(at + 1, p)?;
            st.raw_bind_parameter(at + 2, state.original)?;
            st.raw_bind_parameter(at + 3, state.current)?;
            st.raw_bind_parameter(at + 4, state.current_image)?;
            st.raw_bind_parameter(at + 5, bp.original_idx.map(|_| seq))?;
            st.raw_bind_parameter(at + 6, bp.original_idx)?;
            st.raw_bind_parameter(at + 7, bp.current_idx.map(|_| seq))?;
            st.raw_bind_parameter(at + 8, bp.current_idx)
        })?;
        Ok(BatchOutcome::Stored(response))
    }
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

impl Db {
    /// Stores a batch of samples (all of them or none), with its
    /// idempotency record, in the writer's next group. With `key`, a batch
    /// already stored under the same key is replayed (same `fingerprint`)
    /// or refused (another fingerprint), and nothing is written.
    /// `respond(batch_id, counts after the batch)` makes the JSON answer,
    /// stored with the batch; the counts' `pairs` follow `pairing`. `lane`
    /// says whether it waits with the other batches or ahead of them.
    #[allow(clippy::too_many_arguments)]
    pub async fn store_batch(
        &self,
        lane: super::writer::Lane,
        session_id: &str,
        key: Option<&str>,
        fingerprint: &str,
        frame: Frame,
        samples: &[Sample],
        pairing: Pairing,
        created_by: Option<String>,
        respond: impl FnOnce(&str, Counts) -> String + Send + 'static,
    ) -> Result<BatchOutcome> {
        let mut points: BTreeMap<i64, BatchPoint> = BTreeMap::new();
        let mut n_original = 0;
        for (i, s) in samples.iter().enumerate() {
            let bp = points.entry(s.point).or_default();
            match s.frame {
                Frame::Original => {
                    n_original += 1;
                    bp.state.original = true;
                    bp.original_idx = Some(i as i64);
                }
                Frame::Current => {
                    bp.state.current = true;
                    bp.state.current_image = s.image.is_some();
                    bp.current_idx = Some(i as i64);
                }
            }
        }
        let job = BatchJob {
            session_id: session_id.to_string(),
            key: key.map(str::to_string),
            fingerprint: fingerprint.to_string(),
            frame,
            samples: encode_samples(samples),
            n_original,
            n_current: samples.len() as i64 - n_original,
            points,
            pairing,
            created_by,
        };
        self.writer
            .write_direct(lane, move |c| {
                job.run(c, respond).map_err(super::writer::sqlite_error)
            })
            .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::pose::Pose;

    fn sample(camera: Option<usize>, tool_pose: Option<Pose>) -> Sample {
        Sample {
            frame: Frame::Original,
            point: 3,
            joints: None,
            position: None,
            image: Some([0.1 + 0.2, 1.0 / 3.0]),
            depth: None,
            camera,
            tool_pose,
        }
    }

    #[test]
    fn samples_with_a_camera_and_a_tool_pose_read_back_exactly_and_old_rows_still_read() {
        let pose = Pose::new(
            crate::core::rotation::exp_so3(&nalgebra::Vector3::new(0.3, -0.2, 1.1)),
            nalgebra::Vector3::new(1.0 / 7.0, -250.125, 1e-9),
        );
        let samples = vec![
            sample(None, None),
            sample(Some(2), None),
            sample(None, Some(pose)),
            sample(Some(1), Some(pose)),
        ];
        let text = encode_samples(&samples);
        // a sample without the members of v1.2 is written as before
        assert!(
            text.starts_with(
                r#"[["original",3,null,null,[0.30000000000000004,0.3333333333333333],null],"#
            ),
            "{text}"
        );
        let mut back = Vec::new();
        decode_samples(&text, &mut back).unwrap();
        assert_eq!(back, samples);
        // seven or nine members are not a stored sample
        for bad in [
            r#"[["original",3,null,null,null,null,1]]"#,
            r#"[["original",3,null,null,null,null,1,null,5]]"#,
            r#"[["original",3,null,null,null]]"#,
        ] {
            assert!(decode_samples(bad, &mut Vec::new()).is_err(), "{bad}");
        }
    }
}
