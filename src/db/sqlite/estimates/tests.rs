//! Estimate and replan records on a real SQLite file: what is stored is
//! read back equal, in the session's order, scoped to the session.

use nalgebra::{Matrix6, Rotation3, Vector3};

use super::*;
use crate::core::calib::velocity::VelocityProfile;
use crate::core::pose::Pose;
use crate::db::{now_ms, Options, SessionRecord, StoredEstimate};
use crate::session::{Acceptance, Method, Rejection};

type Db = SqliteStore;

async fn db() -> (tempfile::TempDir, Db) {
    let dir = tempfile::tempdir().unwrap();
    let db = Db::open(&dir.path().join("t.db"), Options::default())
        .await
        .unwrap();
    (dir, db)
}

fn session_record(id: &str, acceptance: Option<Acceptance>) -> SessionRecord {
    SessionRecord {
        id: id.into(),
        method: "internal".into(),
        label: None,
        robot_id: None,
        robot: crate::db::Stored::from_column("{}".into()),
        grid: None,
        camera: None,
        created_at: now_ms(),
        cell_id: None,
        created_by: None,
        acceptance,
        setup: None,
    }
}

async fn session(db: &Db, id: &str) {
    db.insert_session(&session_record(id, None)).await.unwrap();
}

/// An estimate with every member set to numbers that do not round-trip
/// through decimal text with fewer than 17 digits.
fn stored(seed: f64) -> StoredEstimate {
    let rotation = *Rotation3::from_euler_angles(0.1 * seed, -0.7, 2.9).matrix();
    StoredEstimate {
        method: Method::Velocity,
        solver: "gauss-newton".into(),
        parameterization: "euler-zyz".into(),
        estimator: "weighted".into(),
        base_from_current: Some(Pose::new(
            rotation,
            Vector3::new(seed / 3.0, -1e-300, 123.456789e7),
        )),
        points: vec![3, 1, 4, 1, 5],
        iterations: 17,
        converged: false,
        residual_rms: Some(std::f64::consts::PI * seed),
        residuals: vec![0.1, 0.2, 1.0 / 3.0],
        covariance: Some(Matrix6::from_fn(|i, j| (i as f64 + 1.0) / (j as f64 + 7.0))),
        std_position: Some([1.0 / 7.0, 2.0 / 7.0, 3.0 / 7.0]),
        std_rotation: Some([1e-9 / 3.0, 0.0, 5e-324]),
        condition_number: Some(1e6 / 7.0),
        accepted: Some(false),
        rejections: vec![
            Rejection {
                criterion: "max_position_std",
                limit: 0.1,
                value: Some(3.0 / 7.0),
                reason: None,
            },
            Rejection {
                criterion: "max_rotation_std",
                limit: 1e-3,
                value: None,
                reason: Some("why, in words \"quoted\"".into()),
            },
        ],
        velocity: Some(VelocityProfile {
            dt: 0.05,
            linear: vec![Vector3::new(1.0 / 3.0, 2.0, -3.0); 4],
            angular: vec![Vector3::new(-1e-7 / 3.0, 0.0, 1.0); 4],
        }),
        underdetermined: true,
        calibration: None,
    }
}

fn record(session: &str, id: &str, estimate: StoredEstimate) -> EstimateRecord {
    EstimateRecord {
        id: id.into(),
        session_id: session.into(),
        created_at: 5,
        created_by: Some("tok_x".into()),
        request: "{}".into(),
        answer: format!("{{\"id\": \"{id}\",  \"spacing\":\"kept\"}}"),
        estimate,
    }
}

#[tokio::test]
async fn an_estimate_is_read_back_equal_bit_for_bit() {
    let (_dir, db) = db().await;
    session(&db, "ses_a").await;
    let full = record("ses_a", "est_1", stored(1.0));
    db.insert_estimate(&full).await.unwrap();
    // Without quality, velocity, verdict or rejections.
    let mut bare = stored(2.0);
    bare.method = Method::Internal;
    bare.residual_rms = None;
    bare.covariance = None;
    bare.std_position = None;
    bare.std_rotation = None;
    bare.condition_number = None;
    bare.accepted = None;
    bare.rejections.clear();
    bare.velocity = None;
    bare.underdetermined = false;
    let bare = record("ses_a", "est_2", bare);
    db.insert_estimate(&bare).await.unwrap();
    assert_eq!(
        db.get_estimate("ses_a", "est_1").await.unwrap(),
        Some(full.clone())
    );
    assert_eq!(
        db.get_estimate("ses_a", "est_2").await.unwrap(),
        Some(bare.clone())
    );
    assert_eq!(
        db.latest_estimate("ses_a").await.unwrap(),
        Some(bare.clone())
    );
    // Read through the pool (as when the database is busy): the same.
    db.close_inline_readers();
    assert_eq!(
        db.latest_estimate("ses_a").await.unwrap(),
        Some(bare.clone())
    );
    // The answer is kept as bytes.
    assert_eq!(
        db.get_estimate("ses_a", "est_1")
            .await
            .unwrap()
            .unwrap()
            .answer,
        "{\"id\": \"est_1\",  \"spacing\":\"kept\"}"
    );
    // What replanning gets of it.
    let c = full.estimate.chosen("est_1").unwrap();
    assert!(!c.accepted && c.underdetermined);
    assert_eq!(Some(c.base_from_current), full.estimate.base_from_current);
    assert_eq!(c.covariance, full.estimate.covariance);
    assert!(
        bare.estimate.chosen("est_2").unwrap().accepted,
        "no verdict stored: accepted"
    );
}

#[tokio::test]
async fn newest_first_and_scoped_to_the_session() {
    let (_dir, db) = db().await;
    session(&db, "ses_a").await;
    session(&db, "ses_b").await;
    assert!(db.list_estimates("ses_a", 10).await.unwrap().is_empty());
    assert!(db.latest_estimate("ses_a").await.unwrap().is_none());
    // Same timestamp: the insertion order decides.
    for (s, id) in [("ses_a", "est_1"), ("ses_b", "est_2"), ("ses_a", "est_3")] {
        db.insert_estimate(&record(s, id, stored(1.0)))
            .await
            .unwrap();
    }
    let ids: Vec<String> = db
        .list_estimates("ses_a", 10)
        .await
        .unwrap()
        .into_iter()
        .map(|r| r.id)
        .collect();
    assert_eq!(ids, ["est_3", "est_1"]);
    let newest = db.list_estimates("ses_a", 1).await.unwrap();
    assert_eq!(newest.len(), 1);
    assert_eq!(newest[0].id, "est_3");
    assert!(db.get_estimate("ses_a", "est_2").await.unwrap().is_none());
    assert!(db.get_estimate("ses_b", "est_2").await.unwrap().is_some());
    assert!(db.get_estimate("ses_a", "est_9").await.unwrap().is_none());
}

fn replan(session: &str, id: &str, estimate: &str, sigma: bool) -> ReplanRecord {
    let joints: Vec<Vec<f64>> = (0..3)
        .map(|k| (0..6).map(|j| (k * 6 + j) as f64 / 7.0).collect())
        .collect();
    ReplanRecord {
        summary: ReplanSummaryRecord {
            id: id.into(),
            session_id: session.into(),
            estimate_id: estimate.into(),
            created_at: 9,
            dt: 0.01,
            samples: joints.len(),
            max_position_error: 1e-9 / 3.0,
            max_orientation_error: 2e-12 / 3.0,
        },
        created_by: None,
        joints,
        position_sigma: if sigma {
            vec![0.1, 0.2, 1.0 / 3.0]
        } else {
            Vec::new()
        },
        max_position_sigma: sigma.then_some(1.0 / 3.0),
    }
}

/// The session's view as read on this thread (`session_view`) and through
/// the pool, which must be the same.
async fn same_view(db: &Db, id: &str) -> Option<crate::db::SessionView> {
    let inline = db.session_view(id).await.unwrap();
    let pooled = db.session_view_pooled(id).await.unwrap();
    assert_eq!(format!("{inline:?}"), format!("{pooled:?}"), "{id}");
    inline
}

#[tokio::test]
async fn an_unknown_session_has_no_view_either_way() {
    let (_dir, db) = db().await;
    session(&db, "ses_a").await;
    assert!(same_view(&db, "ses_b").await.is_none());
    assert!(same_view(&db, "ses_a").await.is_some());
}

#[tokio::test]
async fn replans_are_read_back_equal_oldest_first() {
    let (_dir, db) = db().await;
    session(&db, "ses_a").await;
    session(&db, "ses_b").await;
    db.insert_estimate(&record("ses_a", "est_1", stored(1.0)))
        .await
        .unwrap();
    db.insert_estimate(&record("ses_b", "est_2", stored(1.0)))
        .await
        .unwrap();
    let r1 = replan("ses_a", "rpl_1", "est_1", true);
    let r2 = replan("ses_b", "rpl_2", "est_2", false);
    let r3 = replan("ses_a", "rpl_3", "est_1", false);
    for r in [&r1, &r2, &r3] {
        db.insert_replan(r).await.unwrap();
    }
    assert_eq!(
        db.get_replan("ses_a", "rpl_1").await.unwrap(),
        Some(r1.clone())
    );
    assert_eq!(
        db.get_replan("ses_a", "rpl_3").await.unwrap(),
        Some(r3.clone())
    );
    assert!(db.get_replan("ses_a", "rpl_2").await.unwrap().is_none());
    assert_eq!(
        db.replans("ses_a").await.unwrap(),
        vec![r1.summary.clone(), r3.summary.clone()]
    );
    let view = same_view(&db, "ses_a").await.unwrap();
    assert_eq!(view.replans, vec![r1.summary, r3.summary]);
    assert_eq!(
        view.latest_estimate.as_deref(),
        Some("{\"id\": \"est_1\",  \"spacing\":\"kept\"}")
    );
}

#[tokio::test]
async fn acceptance_criteria_are_read_back_as_set() {
    let (_dir, db) = db().await;
    let some = Acceptance {
        max_residual_rms: Some(1.0 / 3.0),
        max_position_std: None,
        max_rotation_std: Some(1e-4),
        max_condition_number: None,
        min_points: Some(4),
        min_model_p: Some(0.05),
    };
    for (id, a) in [
        ("ses_none", None),
        ("ses_empty", Some(Acceptance::default())),
        ("ses_some", Some(some)),
    ] {
        db.insert_session(&session_record(id, a)).await.unwrap();
        let back = db.get_session(id).await.unwrap().unwrap();
        assert_eq!(back.acceptance, a, "{id}");
        let view = same_view(&db, id).await.unwrap();
        assert_eq!(view.record.acceptance, a, "{id}");
        assert!(view.replans.is_empty() && view.latest_estimate.is_none());
    }
}

#[tokio::test]
async fn a_damaged_record_is_an_error_not_a_panic() {
    use sqlx::Connection;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.db");
    let db = Db::open(&path, Options::default()).await.unwrap();
    session(&db, "ses_a").await;
    db.insert_estimate(&record("ses_a", "est_1", stored(1.0)))
        .await
        .unwrap();
    db.insert_replan(&replan("ses_a", "rpl_1", "est_1", true))
        .await
        .unwrap();
    let mut c = sqlx::SqliteConnection::connect(&format!("sqlite:{}", path.display()))
        .await
        .unwrap();
    for (sql, what) in [
        ("UPDATE estimates SET converged = NULL", "a required column"),
        ("UPDATE estimates SET converged = 1, covariance = '[[1]]'", "a covariance not 6x6"),
        (
            "UPDATE estimates SET covariance = NULL, rejections = '[{\"criterion\": \"max_x\", \"limit\": 1}]'",
            "an unknown criterion",
        ),
    ] {
        sqlx::query(sql).execute(&mut c).await.unwrap();
        assert!(db.get_estimate("ses_a", "est_1").await.is_err(), "{what}");
    }
    sqlx::query("UPDATE replans SET dt = NULL")
        .execute(&mut c)
        .await
        .unwrap();
    assert!(db.get_replan("ses_a", "rpl_1").await.is_err());
    assert!(db.replans("ses_a").await.is_err());
    // Either way of reading the view says so, and neither panics.
    assert!(db.session_view("ses_a").await.is_err());
    assert!(db.session_view_pooled("ses_a").await.is_err());
    c.close().await.unwrap();
    db.close().await;
}

/// A calibration of the robot and one of its tool (no T_bb1) are read
/// back as stored, the calibrated robot's chain exactly; what replans,
/// exports and advice get of them; a session's `setup`; an estimate with
/// neither a T_bb1 nor a calibration is an error.
#[tokio::test]
async fn calibrations_and_setups_are_read_back_as_stored() {
    use crate::db::records::{StoredCalibration, StoredRobot, StoredSetup};
    use crate::db::Stored;
    use crate::session::advice::Latest;
    let (_dir, db) = db().await;
    let mut s = session_record("ses_k", None);
    s.method = "kinematic".into();
    s.setup = Some(
        Stored::new(&StoredSetup {
            refine: Some(vec!["joints[1].beta".into(), "base".into()]),
            ..StoredSetup::default()
        })
        .unwrap(),
    );
    db.insert_session(&s).await.unwrap();
    let back = db.get_session("ses_k").await.unwrap().unwrap();
    assert_eq!(back.setup, s.setup);
    let mut chain = crate::core::chain::zebra_zero();
    chain.joints[1].beta = Some(1.0 / 3.0 * 1e-3);
    let chain = chain
        .with(
            chain.joints.clone(),
            Pose::new(
                *Rotation3::from_euler_angles(0.1, -0.7, 2.9).matrix(),
                Vector3::new(2400.0 / 7.0, -900.0, 350.0),
            ),
            Pose::new(
                nalgebra::Matrix3::identity(),
                Vector3::new(60.7, -0.4, 1.0 / 3.0),
            ),
        )
        .unwrap();
    let mut k = stored(3.0);
    k.method = Method::Kinematic;
    k.base_from_current = None;
    k.covariance = None;
    k.std_position = None;
    k.std_rotation = None;
    k.velocity = None;
    k.calibration = Some(StoredCalibration::Kinematic {
        robot: StoredRobot::of_chain("arm (calibrated)", &chain),
        sigma: 0.02 / 3.0,
        sigma_given: false,
        identified: 27,
        unidentifiable: 7,
        before: [2.0 / 3.0, 1.5],
        after: [1e-12 / 3.0, 2e-12],
        validation_after: Some([1.0 / 7.0, 0.5]),
    });
    let rk = record("ses_k", "est_k", k);
    db.insert_estimate(&rk).await.unwrap();
    let got = db.get_estimate("ses_k", "est_k").await.unwrap().unwrap();
    assert_eq!(got, rk);
    match got.estimate.latest("est_k").unwrap() {
        Latest::Robot {
            robot,
            sigma,
            labels,
        } => {
            // the quaternion round trip leaves the chain within rounding
            let q = [0.3, -0.5, 0.9, 1.1, -0.4, 2.0];
            let d = (robot.forward(&q).unwrap().translation
                - chain.forward(&q).unwrap().translation)
                .norm();
            assert!(d < 1e-9, "{d:e}");
            assert_eq!(robot.joints[1].beta, chain.joints[1].beta);
            assert_eq!(sigma, 0.02 / 3.0);
            assert_eq!(labels, got.estimate.points);
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        got.estimate.chosen("est_k"),
        Err(crate::session::Error::NotATransform { .. })
    ));
    assert!(got.estimate.transform("est_k", "an export").is_err());
    let mut t = stored(4.0);
    t.method = Method::Tcp;
    t.base_from_current = None;
    t.calibration = Some(StoredCalibration::Tcp {
        tool_position: [10.0 / 3.0, -5.0, 80.0],
        point: [300.0, 60.0 / 7.0, 150.0],
        sigma: 0.02,
        sigma_given: true,
    });
    let rt = record("ses_k", "est_t", t);
    db.insert_estimate(&rt).await.unwrap();
    assert_eq!(
        db.get_estimate("ses_k", "est_t").await.unwrap().unwrap(),
        rt
    );
    assert!(
        rt.estimate.latest("est_t").is_err(),
        "no advice at a tool point"
    );
    // neither a T_bb1 nor a calibration
    let mut neither = stored(5.0);
    neither.base_from_current = None;
    db.insert_estimate(&record("ses_k", "est_n", neither))
        .await
        .unwrap();
    assert!(db.get_estimate("ses_k", "est_n").await.is_err());
}
