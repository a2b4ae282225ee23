//! PostgreSQL's migration 0003 (`migrations/postgres/0003_batch_points.sql`)
//! on a database written before it: the schema of migrations 0001–0002,
//! with batches and the points' latest-sample pointers as the release
//! before it wrote them, opens with the current code (0003 runs) and reads
//! back the same samples, latest samples and counts; a batch stored
//! afterwards supersedes the old ones as it should.
//!
//! It needs PostgreSQL (`RECAL_TEST_POSTGRES`; `bash .ci/run` sets it and
//! runs the ignored tests); without it it is ignored (listed as such),
//! never passed.

mod common;

use std::borrow::Cow;

use common::pg;
use recal::db::{BatchOutcome, Db, Lane, Location, Options, Pairing};
use recal::session::{Frame, Originals, Sample};

fn sample(frame: Frame, point: i64, seed: f64) -> Sample {
    Sample {
        frame,
        point,
        joints: None,
        position: Some([point as f64, seed, 1.0 / 3.0]),
        image: None,
        depth: None,
        camera: None,
        tool_pose: None,
    }
}

/// A batch's `samples` text as the release before 0003 stored it.
fn samples_text(s: &[Sample]) -> String {
    let rows: Vec<serde_json::Value> = s
        .iter()
        .map(|s| serde_json::json!([s.frame.as_str(), s.point, null, s.position, null, null]))
        .collect();
    serde_json::to_string(&rows).unwrap()
}

#[tokio::test]
#[ignore = "needs PostgreSQL: RECAL_TEST_POSTGRES (bash .ci/run sets it)"]
async fn a_database_written_before_0003_reads_back_the_same_latest_samples() {
    let cluster = pg::require_cluster("the migration 0003 test");
    let tdb = pg::TestDatabase::create(&cluster).await;

    // The schema before 0003.
    let pool = sqlx::PgPool::connect(&tdb.url).await.unwrap();
    let mut before = sqlx::migrate!("./migrations/postgres");
    let old: Vec<_> = before
        .migrations
        .iter()
        .filter(|m| m.version < 3)
        .cloned()
        .collect();
    assert_eq!(old.len(), 2, "migrations 0001 and 0002");
    before.migrations = Cow::Owned(old);
    before.run(&pool).await.unwrap();

    // A session as that release left it: originals of points 0-2 (batch
    // 1), currents of 0-2 (batch 2), currents of 1-3 (batch 3): counters,
    // batches and the points' pointers to their latest samples.
    let b1: Vec<Sample> = (0..3).map(|p| sample(Frame::Original, p, 1.0)).collect();
    let b2: Vec<Sample> = (0..3).map(|p| sample(Frame::Current, p, 2.0)).collect();
    let b3: Vec<Sample> = (1..4).map(|p| sample(Frame::Current, p, 3.0)).collect();
    for statement in [
        "INSERT INTO sessions (id, method, robot, grid, created_at)
         VALUES ('ses_old', 'internal', '{\"name\":\"r\",\"convention\":\"standard\",\"joints\":[]}',
                 '[[0,0,0],[0,0,0],[0,0,0],[0,0,0]]', 1)",
        "INSERT INTO session_counters (session_id, batches, original, current, pairs)
         VALUES ('ses_old', 3, 3, 6, 4)",
    ] {
        sqlx::query(statement).execute(&pool).await.unwrap();
    }
    for (id, frame, s) in [
        ("bat_1", "original", &b1),
        ("bat_2", "current", &b2),
        ("bat_3", "current", &b3),
    ] {
        sqlx::query(
            "INSERT INTO batches (id, session_id, frame, fingerprint, response, created_at, samples)
             VALUES ($1, 'ses_old', $2, 'fp', '{}', 1, $3)",
        )
        .bind(id)
        .bind(frame)
        .bind(samples_text(s))
        .execute(&pool)
        .await
        .unwrap();
    }
    // seq 1, 2, 3 in that order.
    for (point, o, c, oseq, oidx, cseq, cidx) in [
        (
            0i64,
            true,
            true,
            Some(1i64),
            Some(0i64),
            Some(2i64),
            Some(0i64),
        ),
        (1, true, true, Some(1), Some(1), Some(3), Some(0)),
        (2, true, true, Some(1), Some(2), Some(3), Some(1)),
        (3, false, true, None, None, Some(3), Some(2)),
    ] {
        sqlx::query(
            "INSERT INTO session_points (session_id, point, original, current, current_image,
                                         original_seq, original_idx, current_seq, current_idx)
             VALUES ('ses_old', $1, $2, $3, false, $4, $5, $6, $7)",
        )
        .bind(point)
        .bind(o)
        .bind(c)
        .bind(oseq)
        .bind(oidx)
        .bind(cseq)
        .bind(cidx)
        .execute(&pool)
        .await
        .unwrap();
    }
    pool.close().await;

    // Opened by the current code: 0003 runs.
    let db = Db::connect(&Location::Postgres(tdb.url.clone()), Options::default())
        .await
        .unwrap();
    let mut all = b1.clone();
    all.extend(b2.clone());
    all.extend(b3.clone());
    assert_eq!(db.samples("ses_old").await.unwrap(), all);
    let mut latest = b1.clone();
    latest.push(b2[0].clone());
    latest.extend(b3.clone());
    assert_eq!(db.latest_samples("ses_old").await.unwrap(), latest);
    let c = db.counts("ses_old").await.unwrap();
    assert_eq!((c.batches, c.original, c.current, c.pairs), (3, 3, 6, 4));

    // A new batch of currents of 0 and 3 supersedes theirs; point 4 is new.
    let b4: Vec<Sample> = [0, 3, 4]
        .into_iter()
        .map(|p| sample(Frame::Current, p, 4.0))
        .collect();
    let out = db
        .store_batch(
            Lane::Bulk,
            "ses_old",
            Some("\"new\""),
            "fp4",
            Frame::Current,
            &b4,
            Pairing {
                current_image_only: false,
                grid_points: 4,
                originals: Originals::Paired,
            },
            None,
            |_, c| format!("{} {} {} {}", c.batches, c.original, c.current, c.pairs),
        )
        .await
        .unwrap();
    // Point 4 is outside the grid and has no original: not a pair.
    assert!(
        matches!(&out, BatchOutcome::Stored(b) if b == "4 3 9 4"),
        "{out:?}"
    );
    let latest = db.latest_samples("ses_old").await.unwrap();
    let want = vec![
        b1[0].clone(),
        b1[1].clone(),
        b1[2].clone(),
        b3[0].clone(),
        b3[1].clone(),
        b4[0].clone(),
        b4[1].clone(),
        b4[2].clone(),
    ];
    assert_eq!(latest, want);
    db.close().await;
}
