//! The storage port's promises (`src/db/port.rs`), through `Db`, on the
//! tests' engine: several instances (on PostgreSQL, several `Db`s on one
//! database, each with its own pool, as several processes have; on SQLite,
//! which one process serves, clones of one `Db`) storing into one session
//! at once.

mod common;

use std::sync::Arc;

use common::pg;
use recal::db::cells::{CellRecord, TokenRecord};
use recal::db::{
    new_id, now_ms, BatchOutcome, Db, Lane, Location, Options, Pairing, SessionRecord, Stored,
};
use recal::session::{Frame, Originals, Sample};

/// `n` instances on one fresh database, and what keeps it.
async fn instances(n: usize) -> (Vec<Db>, Keep) {
    match pg::cluster() {
        Some(cluster) => {
            let tdb = pg::TestDatabase::create(&cluster).await;
            let loc = Location::Postgres(tdb.url.clone());
            let mut dbs = Vec::new();
            for _ in 0..n {
                dbs.push(Db::connect(&loc, Options::default()).await.unwrap());
            }
            (dbs, Keep::Pg(tdb))
        }
        None => {
            let dir = tempfile::tempdir().unwrap();
            let db = Db::open(&dir.path().join("t.db")).await.unwrap();
            (vec![db; n], Keep::Dir(dir))
        }
    }
}

#[allow(dead_code)]
enum Keep {
    Pg(pg::TestDatabase),
    Dir(tempfile::TempDir),
}

fn session(id: &str, grid: usize) -> SessionRecord {
    SessionRecord {
        id: id.into(),
        method: "internal".into(),
        label: None,
        robot_id: Some("zebra-zero".into()),
        robot: Stored::new(&recal::db::StoredRobot {
            name: "r".into(),
            convention: recal::core::chain::Convention::Standard,
            joints: vec![],
            base: None,
            tool: None,
        })
        .unwrap(),
        grid: Some(Stored::new(&vec![[0.0, 0.0, 0.0]; grid]).unwrap()),
        camera: None,
        created_at: now_ms(),
        cell_id: None,
        created_by: None,
        acceptance: None,
        setup: None,
    }
}

fn samples(seed: usize, points: i64) -> Vec<Sample> {
    (0..points)
        .map(|p| Sample {
            frame: Frame::Current,
            point: p,
            joints: None,
            position: Some([p as f64, seed as f64, 1.0 / 3.0]),
            image: None,
            depth: None,
            camera: None,
            tool_pose: None,
        })
        .collect()
}

const PAIRING: Pairing = Pairing {
    current_image_only: false,
    grid_points: 18,
    originals: Originals::Paired,
};

async fn put(db: &Db, sid: &str, key: Option<&str>, fp: &str, s: &[Sample]) -> BatchOutcome {
    db.store_batch(
        Lane::Bulk,
        sid,
        key,
        fp,
        Frame::Current,
        s,
        PAIRING,
        None,
        |id, c| {
            format!(
                "{id} {} {} {} {}",
                c.batches, c.original, c.current, c.pairs
            )
        },
    )
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn one_key_sent_to_every_instance_at_once_is_stored_once_and_answered_alike() {
    let (dbs, _keep) = instances(4).await;
    dbs[0].insert_session(&session("ses_a", 18)).await.unwrap();
    for round in 0..10 {
        let key = format!("\"k{round}\"");
        let s = Arc::new(samples(round, 18));
        let tasks: Vec<_> = (0..8)
            .map(|i| {
                let (db, key, s) = (dbs[i % dbs.len()].clone(), key.clone(), s.clone());
                tokio::spawn(async move { put(&db, "ses_a", Some(&key), "fp", &s).await })
            })
            .collect();
        let mut outs = Vec::new();
        for t in tasks {
            outs.push(t.await.unwrap());
        }
        let stored: Vec<_> = outs
            .iter()
            .filter_map(|o| match o {
                BatchOutcome::Stored(b) => Some(b.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(stored.len(), 1, "round {round}: {outs:?}");
        for o in &outs {
            match o {
                BatchOutcome::Stored(b) | BatchOutcome::Replayed(b) => assert_eq!(b, &stored[0]),
                BatchOutcome::Conflict => panic!("round {round}: {outs:?}"),
            }
        }
        // Another body under the key: a conflict through every instance.
        for db in &dbs {
            assert_eq!(
                put(db, "ses_a", Some(&key), "other", &s).await,
                BatchOutcome::Conflict
            );
        }
    }
    for db in &dbs {
        let c = db.counts("ses_a").await.unwrap();
        assert_eq!((c.batches, c.current, c.pairs), (10, 180, 18));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn batches_stored_at_once_through_several_instances_are_counted_each_once_in_order() {
    let (dbs, _keep) = instances(3).await;
    dbs[0].insert_session(&session("ses_b", 18)).await.unwrap();
    // 3 instances × 4 tasks × 10 batches, into one session.
    let tasks: Vec<_> = (0..12)
        .map(|t| {
            let db = dbs[t % dbs.len()].clone();
            tokio::spawn(async move {
                let mut answers = Vec::new();
                for k in 0..10 {
                    let seed = t * 100 + k;
                    let key = format!("\"t{t}-{k}\"");
                    // A few points each, so pairs grow unevenly.
                    let s = samples(seed, 1 + (seed % 18) as i64);
                    match put(&db, "ses_b", Some(&key), &format!("fp{seed}"), &s).await {
                        BatchOutcome::Stored(b) => answers.push((seed, b)),
                        other => panic!("{other:?}"),
                    }
                }
                answers
            })
        })
        .collect();
    let mut answers = Vec::new();
    for t in tasks {
        answers.extend(t.await.unwrap());
    }
    // Each answer's batch count is its place in the session's order: no
    // two batches were computed from the same counters.
    let mut counts: Vec<i64> = answers
        .iter()
        .map(|(_, b)| b.split(' ').nth(1).unwrap().parse().unwrap())
        .collect();
    counts.sort();
    assert_eq!(counts, (1..=120).collect::<Vec<i64>>());
    // The samples come back in that order, each batch's whole.
    let mut by_count: Vec<(i64, usize)> = answers
        .iter()
        .map(|(seed, b)| (b.split(' ').nth(1).unwrap().parse().unwrap(), *seed))
        .collect();
    by_count.sort();
    let mut want = Vec::new();
    for (_, seed) in &by_count {
        want.extend(samples(*seed, 1 + (*seed % 18) as i64));
    }
    for db in &dbs {
        assert_eq!(db.samples("ses_b").await.unwrap(), want);
        let c = db.counts("ses_b").await.unwrap();
        assert_eq!(
            (c.batches, c.current as usize, c.pairs),
            (120, want.len(), 18)
        );
    }
    // The latest sample of each point is the last stored.
    let latest = dbs[1].latest_samples("ses_b").await.unwrap();
    assert_eq!(latest.len(), 18);
    for s in &latest {
        let last = want.iter().rev().find(|w| w.point == s.point).unwrap();
        assert_eq!(s, last);
    }
}

#[tokio::test]
async fn a_revocation_through_one_instance_is_read_by_every_other() {
    let (dbs, _keep) = instances(2).await;
    let cell = CellRecord {
        id: new_id("cel"),
        name: "c".into(),
        created_at: now_ms(),
        created_by: None,
    };
    dbs[0].insert_cell(&cell).await.unwrap();
    let tok = TokenRecord {
        id: new_id("tok"),
        cell_id: cell.id.clone(),
        scope: "write".into(),
        label: None,
        hash: "ab".repeat(32),
        created_at: now_ms(),
        created_by: Some("admin".into()),
        revoked_at: None,
    };
    dbs[0].insert_token(&tok).await.unwrap();
    // Both have read it (and may keep it).
    for db in &dbs {
        assert!(db
            .token(&tok.id)
            .await
            .unwrap()
            .unwrap()
            .revoked_at
            .is_none());
    }
    assert!(dbs[1].revoke_token(&cell.id, &tok.id, 42).await.unwrap());
    for db in &dbs {
        assert_eq!(
            db.token(&tok.id).await.unwrap().unwrap().revoked_at,
            Some(42)
        );
    }
    // Again: the first revocation stays; another cell's token is not found.
    assert!(dbs[0].revoke_token(&cell.id, &tok.id, 43).await.unwrap());
    assert_eq!(
        dbs[1].token(&tok.id).await.unwrap().unwrap().revoked_at,
        Some(42)
    );
    assert!(!dbs[0].revoke_token("cel_other", &tok.id, 44).await.unwrap());
    assert_eq!(
        dbs.iter().map(|d| d.engine()).collect::<Vec<_>>(),
        vec![
            if pg::cluster().is_some() {
                "postgres"
            } else {
                "sqlite"
            };
            2
        ]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn many_batches_at_once_into_many_sessions_with_repeated_keys_are_each_stored_once() {
    // One instance, more batches at once than it stores at once (SQLite:
    // in the writer's groups, some sessions several times in a group;
    // PostgreSQL: on every connection of the pool at once, several into
    // one session), some keys twice.
    let (dbs, _keep) = instances(1).await;
    let db = dbs[0].clone();
    let sessions: Vec<String> = (0..16).map(|i| format!("ses_g{i}")).collect();
    for s in &sessions {
        db.insert_session(&session(s, 18)).await.unwrap();
    }
    let mut tasks = Vec::new();
    for round in 0..4 {
        for t in 0..64 {
            let db = db.clone();
            let sid = sessions[t % sessions.len()].clone();
            // Tasks t and t + 32 send the same key and body.
            let key = format!("\"r{round}-{}\"", t % 32);
            let seed = round * 1000 + t % 32;
            tasks.push(tokio::spawn(async move {
                let s = samples(seed, 1 + (seed % 18) as i64);
                let o = put(&db, &sid, Some(&key), &format!("fp{seed}"), &s).await;
                (sid, key, o)
            }));
        }
        // Let each round's 64 pile up together.
        let mut outs = Vec::new();
        for t in tasks.drain(..) {
            outs.push(t.await.unwrap());
        }
        let mut by_key: std::collections::HashMap<(String, String), Vec<BatchOutcome>> =
            Default::default();
        for (sid, key, o) in outs {
            by_key.entry((sid, key)).or_default().push(o);
        }
        for (k, os) in &by_key {
            let stored: Vec<&String> = os
                .iter()
                .filter_map(|o| match o {
                    BatchOutcome::Stored(b) => Some(b),
                    _ => None,
                })
                .collect();
            assert_eq!(stored.len(), 1, "{k:?}: {os:?}");
            for o in os {
                match o {
                    BatchOutcome::Stored(b) | BatchOutcome::Replayed(b) => assert_eq!(b, stored[0]),
                    BatchOutcome::Conflict => panic!("{k:?}: {os:?}"),
                }
            }
        }
    }
    // 4 rounds × 32 keys, 2 keys a session a round: 8 batches a session,
    // whose counts are each once in 1..=8.
    for s in &sessions {
        let c = db.counts(s).await.unwrap();
        assert_eq!(c.batches, 8, "{s}");
        let all = db.samples(s).await.unwrap();
        assert_eq!(c.current as usize, all.len(), "{s}");
    }
}

#[tokio::test]
async fn the_latest_samples_of_a_long_session_reach_back_to_its_first_batch() {
    let (dbs, _keep) = instances(1).await;
    let db = &dbs[0];
    db.insert_session(&session("ses_long", 0)).await.unwrap();
    let frame_batch = |frame: Frame, seed: usize, points: std::ops::Range<i64>| -> Vec<Sample> {
        points
            .map(|p| Sample {
                frame,
                point: p,
                joints: None,
                position: Some([p as f64, seed as f64, 0.5]),
                image: None,
                depth: None,
                camera: None,
                tool_pose: None,
            })
            .collect()
    };
    let store = |frame: Frame, s: Vec<Sample>, k: usize| async move {
        db.store_batch(
            Lane::Bulk,
            "ses_long",
            Some(&format!("\"l{k}\"")),
            &format!("fp{k}"),
            frame,
            &s,
            Pairing {
                current_image_only: false,
                grid_points: 0,
                originals: Originals::Paired,
            },
            None,
            |id, c| format!("{id} {}", c.pairs),
        )
        .await
        .unwrap()
    };
    // Originals of points 0-4 once, then 300 batches of currents of 0-4,
    // one of them (the 10th) with point 5 too, never measured again.
    store(Frame::Original, frame_batch(Frame::Original, 0, 0..5), 0).await;
    for k in 1..=300 {
        let range = if k == 10 { 0..6 } else { 0..5 };
        store(Frame::Current, frame_batch(Frame::Current, k, range), k).await;
    }
    let latest = db.latest_samples("ses_long").await.unwrap();
    let mut want = frame_batch(Frame::Original, 0, 0..5);
    want.push(frame_batch(Frame::Current, 10, 5..6).remove(0));
    want.extend(frame_batch(Frame::Current, 300, 0..5));
    assert_eq!(latest, want);
    assert_eq!(db.counts("ses_long").await.unwrap().pairs, 5);
}

/// An estimate record of `method` with no T_bb1 and what a calibration
/// found, rejected by the model check.
fn calibration_estimate(
    sid: &str,
    id: &str,
    method: recal::session::Method,
    calibration: recal::db::StoredCalibration,
) -> recal::db::EstimateRecord {
    recal::db::EstimateRecord {
        id: id.into(),
        session_id: sid.into(),
        created_at: now_ms(),
        created_by: None,
        request: "{}".into(),
        answer: format!("{{\"id\":\"{id}\"}}"),
        estimate: recal::db::StoredEstimate {
            method,
            solver: "levenberg-marquardt".into(),
            parameterization: "none".into(),
            estimator: "least-squares".into(),
            base_from_current: None,
            points: vec![0, 1, 2],
            iterations: 7,
            converged: true,
            residual_rms: Some(0.02 / 3.0),
            residuals: vec![0.01, -0.02 / 7.0, 1e-9],
            covariance: None,
            std_position: None,
            std_rotation: None,
            condition_number: Some(1234.5),
            accepted: Some(false),
            rejections: vec![recal::session::Rejection {
                criterion: "min_model_p",
                limit: 1e-3,
                value: Some(1e-7 / 3.0),
                reason: Some("radial: the residuals grow with the distance".into()),
            }],
            velocity: None,
            underdetermined: false,
            calibration: Some(calibration),
        },
    }
}

#[tokio::test]
async fn calibrations_setups_and_their_counters_are_stored_and_read_back_through_every_instance() {
    use recal::db::{StoredCalibration, StoredRobot, StoredSetup};
    use recal::session::{Acceptance, Method};
    let (dbs, _keep) = instances(2).await;
    // A kinematic session (a method the first schemas did not list) with
    // its setup and criteria, one tcp session.
    let mut k = session("ses_kin", 0);
    k.method = "kinematic".into();
    k.grid = None;
    k.setup = Some(
        Stored::new(&StoredSetup {
            refine: Some(vec!["joints[1].beta".into(), "base".into()]),
            marker: None,
            cameras: None,
        })
        .unwrap(),
    );
    k.acceptance = Some(Acceptance {
        max_residual_rms: Some(0.05),
        max_position_std: None,
        max_rotation_std: Some(1e-4 / 3.0),
        max_condition_number: None,
        min_points: Some(12),
        min_model_p: Some(1e-3 / 7.0),
    });
    dbs[0].insert_session(&k).await.unwrap();
    let mut t = session("ses_tcp", 0);
    t.method = "tcp".into();
    t.grid = None;
    dbs[0].insert_session(&t).await.unwrap();
    for db in &dbs {
        let back = db.get_session("ses_kin").await.unwrap().unwrap();
        assert_eq!(back.method, "kinematic");
        assert_eq!(back.setup, k.setup);
        assert_eq!(back.acceptance, k.acceptance);
        assert_eq!(back.method().unwrap(), Method::Kinematic);
        let view = db.session_view("ses_kin").await.unwrap().unwrap();
        assert_eq!(view.record.setup, k.setup);
        assert_eq!(view.record.acceptance, k.acceptance);
        let listed = db.list_sessions(10, None).await.unwrap();
        assert!(listed
            .iter()
            .any(|s| s.id == "ses_kin" && s.setup == k.setup));
        let tcp = db.get_session("ses_tcp").await.unwrap().unwrap();
        assert_eq!((tcp.method.as_str(), tcp.setup.as_ref()), ("tcp", None));
    }

    // Counters: kinematic counts points with an original sample, tcp
    // every original sample (touches of one point share its label).
    let original = |points: &[i64]| -> Vec<Sample> {
        points
            .iter()
            .map(|&p| Sample {
                frame: Frame::Original,
                point: p,
                joints: Some(vec![0.1 * p as f64; 6]),
                position: Some([p as f64, 1.0 / 3.0, 2.0]),
                image: None,
                depth: None,
                camera: None,
                tool_pose: None,
            })
            .collect()
    };
    let store = |db: &Db, sid: &'static str, originals: Originals, s: Vec<Sample>, k: usize| {
        let db = db.clone();
        async move {
            db.store_batch(
                Lane::Bulk,
                sid,
                Some(&format!("\"c{k}\"")),
                &format!("fp{k}"),
                Frame::Original,
                &s,
                Pairing {
                    current_image_only: false,
                    grid_points: 0,
                    originals,
                },
                None,
                |id, c| {
                    format!(
                        "{id} {} {} {} {}",
                        c.batches, c.original, c.current, c.pairs
                    )
                },
            )
            .await
            .unwrap()
        }
    };
    store(
        &dbs[0],
        "ses_kin",
        Originals::Points,
        original(&[0, 1, 2]),
        0,
    )
    .await;
    store(&dbs[1], "ses_kin", Originals::Points, original(&[2, 3]), 1).await;
    store(
        &dbs[1],
        "ses_tcp",
        Originals::Samples,
        original(&[0, 0, 0]),
        2,
    )
    .await;
    store(&dbs[0], "ses_tcp", Originals::Samples, original(&[0, 0]), 3).await;
    for db in &dbs {
        let c = db.counts("ses_kin").await.unwrap();
        assert_eq!((c.batches, c.original, c.current, c.pairs), (2, 5, 0, 4));
        let c = db.counts("ses_tcp").await.unwrap();
        assert_eq!((c.batches, c.original, c.current, c.pairs), (2, 5, 0, 5));
        assert_eq!(db.samples("ses_tcp").await.unwrap().len(), 5);
    }

    // Estimates without a T_bb1: what the calibration found, the model
    // check's rejection with its reason.
    let chain = recal::core::chain::zebra_zero();
    let ek = calibration_estimate(
        "ses_kin",
        "est_kin",
        Method::Kinematic,
        StoredCalibration::Kinematic {
            robot: StoredRobot::of_chain("arm (calibrated)", &chain),
            sigma: 0.02 / 3.0,
            sigma_given: false,
            identified: 27,
            unidentifiable: 7,
            before: [2.0 / 3.0, 1.5],
            after: [1e-12 / 3.0, 2e-12],
            validation_after: Some([1.0 / 7.0, 0.5]),
        },
    );
    let et = calibration_estimate(
        "ses_tcp",
        "est_tcp",
        Method::Tcp,
        StoredCalibration::Tcp {
            tool_position: [10.0 / 3.0, -5.0, 80.0],
            point: [300.0, 60.0 / 7.0, 150.0],
            sigma: 0.02,
            sigma_given: true,
        },
    );
    dbs[0].insert_estimate(&ek).await.unwrap();
    dbs[1].insert_estimate(&et).await.unwrap();
    for db in &dbs {
        assert_eq!(
            db.get_estimate("ses_kin", "est_kin")
                .await
                .unwrap()
                .as_ref(),
            Some(&ek)
        );
        assert_eq!(
            db.latest_estimate("ses_tcp").await.unwrap().as_ref(),
            Some(&et)
        );
        assert_eq!(
            db.list_estimates("ses_kin", 5).await.unwrap(),
            vec![ek.clone()]
        );
        let view = db.session_view("ses_tcp").await.unwrap().unwrap();
        assert_eq!(view.latest_estimate.as_deref(), Some(et.answer.as_str()));
    }
    // Neither a T_bb1 nor a calibration: stored, but an error to read.
    let mut neither = et.clone();
    neither.id = "est_neither".into();
    neither.estimate.calibration = None;
    dbs[0].insert_estimate(&neither).await.unwrap();
    assert!(dbs[1].get_estimate("ses_tcp", "est_neither").await.is_err());
}
