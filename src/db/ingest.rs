//! A measurement batch as the adapters store it, whichever the engine:
//! the samples encoded as one JSON text for the batch's row (migration
//! 0007 of SQLite, the same column in PostgreSQL's schema), the batch's
//! points, and how the session's counters and per-point state change
//! with it ([`NewBatch::apply`]).
//!
//! Each adapter stores a batch all or nothing, in one transaction with the
//! session's counters and points, and checks its idempotency key there:
//! SQLite in the single writer's transaction (`sqlite::ingest`),
//! PostgreSQL in one statement guarded by the counters it was computed
//! from (`postgres::ingest`). The answer's counts come from the counters;
//! no sample is read back.

use std::collections::BTreeMap;

use super::{Counts, Lane, Result};
use crate::session::{Frame, Originals, Sample};

/// The session's rule for counting usable points (its method's).
pub use crate::session::Pairing;

/// What is known of one point of a session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct PointState {
    pub original: bool,
    pub current: bool,
    /// The latest current sample has an image point.
    pub current_image: bool,
}

impl Pairing {
    fn paired(&self, point: i64, s: PointState) -> bool {
        match self.originals {
            Originals::Points => s.original,
            // counted per sample in the batch, not per point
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
pub(crate) struct BatchPoint {
    pub state: PointState,
    pub original_idx: Option<i64>,
    pub current_idx: Option<i64>,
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
pub(crate) fn encode_samples(samples: &[Sample]) -> String {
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
pub(crate) fn decode_samples(text: &str, into: &mut Vec<Sample>) -> Result<()> {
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

/// The samples of batch rows (their `samples` text), in the rows' order.
pub(crate) fn batch_samples(texts: impl IntoIterator<Item = String>) -> Result<Vec<Sample>> {
    let mut out = Vec::new();
    for text in texts {
        decode_samples(&text, &mut out)?;
    }
    Ok(out)
}

/// Of samples in the order they were stored, the last of each point and
/// frame, in that order (what [`crate::session::SessionSpec::latest`]
/// keeps).
pub(crate) fn latest_of(all: Vec<Sample>) -> Vec<Sample> {
    let mut seen = std::collections::BTreeSet::new();
    let mut latest: Vec<Sample> = all
        .into_iter()
        .rev()
        .filter(|s| seen.insert((s.point, s.frame)))
        .collect();
    latest.reverse();
    latest
}

/// Makes a batch's JSON answer from its id and the session's counts after
/// it (stored with the batch, replayed for a retried key). An adapter may
/// call it more than once for one batch (PostgreSQL computes a batch again
/// when another instance stored one into the same session meanwhile); the
/// answer stored is the last one made.
pub type Respond = Box<dyn Fn(&str, Counts) -> String + Send + Sync>;

/// A batch to store, as the adapters receive it.
pub struct NewBatch {
    /// Whether it waits with the other batches or ahead of them (the
    /// SQLite writer's lanes; on PostgreSQL a short one is stored alone at
    /// once, the others in the instance's next group).
    pub lane: Lane,
    pub session_id: String,
    pub key: Option<String>,
    /// SHA-256 of the canonical request body.
    pub fingerprint: String,
    pub frame: Frame,
    /// The samples, encoded ([`encode_samples`]).
    pub samples: String,
    /// Samples in each frame.
    pub n_original: i64,
    pub n_current: i64,
    /// Each point of the batch.
    pub(crate) points: BTreeMap<i64, BatchPoint>,
    pub pairing: Pairing,
    /// Id of the token that stored it.
    pub created_by: Option<String>,
    pub respond: Respond,
}

impl std::fmt::Debug for NewBatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NewBatch")
            .field("session_id", &self.session_id)
            .field("key", &self.key)
            .field("samples", &(self.n_original + self.n_current))
            .finish()
    }
}

/// A point's state after a batch, with the batch's indices of its last
/// samples (the pointers of `session_points`).
pub(crate) type PointAfter = (i64, PointState, BatchPoint);

impl NewBatch {
    /// The batch of `samples` (all of `frame`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        lane: Lane,
        session_id: &str,
        key: Option<&str>,
        fingerprint: &str,
        frame: Frame,
        samples: &[Sample],
        pairing: Pairing,
        created_by: Option<String>,
        respond: Respond,
    ) -> NewBatch {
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
        NewBatch {
            lane,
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
            respond,
        }
    }

    /// The smallest and largest point label of the batch.
    pub(crate) fn point_range(&self) -> Option<(i64, i64)> {
        Some((
            *self.points.first_key_value()?.0,
            *self.points.last_key_value()?.0,
        ))
    }

    /// The session's counters after this batch, and the new state of each
    /// of its points, from the counters `before` and the stored state of
    /// the batch's points (`known`; a point not in it has none yet).
    pub(crate) fn apply(
        &self,
        before: Counts,
        known: &BTreeMap<i64, PointState>,
    ) -> (Counts, Vec<PointAfter>) {
        let mut pairs_delta = 0i64;
        let mut after_batch = Vec::with_capacity(self.points.len());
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
        if self.pairing.originals == Originals::Samples {
            pairs_delta = self.n_original;
        }
        let counts = Counts {
            batches: before.batches + 1,
            original: before.original + self.n_original,
            current: before.current + self.n_current,
            pairs: before.pairs + pairs_delta,
        };
        (counts, after_batch)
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
