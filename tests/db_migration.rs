//! A database written by the release before migration 0005 (commit a884921,
//! `tests/data/v1_0.db`, made over HTTP by `tests/data/make_v1_db.py`)
//! opens with the current code (the migrations run) and reads back as that
//! release answered (`tests/data/v1_0.expected.json`): sessions, estimate
//! lists, each estimate byte for byte, replans and every export; and a new
//! replan and a new estimate run on the migrated records.

mod oneshot;

use oneshot::*;
use serde_json::{json, Value};

const REL: f64 = 1e-12;

fn expected() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/v1_0.expected.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A copy of the old database in a temporary directory, opened.
async fn migrated() -> (tempfile::TempDir, App) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v1_0.db");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/v1_0.db"),
        &path,
    )
    .unwrap();
    let app = App::on(&path, |_| {}).await;
    (dir, app)
}

fn same_json(what: &str, got: &Answer, want: &Value) {
    assert_eq!(got.status.as_u16(), 200, "{what}: {}", got.body);
    assert_eq!(got.content_type, want["content_type"], "{what}");
    let want: Value = serde_json::from_str(want["body"].as_str().unwrap()).unwrap();
    if let Some(d) = json_diff(&got.json(), &want, REL, "") {
        panic!("{what}: {d}");
    }
}

#[tokio::test]
async fn every_read_route_answers_as_the_old_release_did() {
    let want = expected();
    let (_dir, app) = migrated().await;
    for (id, w) in want["sessions"].as_object().unwrap() {
        same_json(id, &app.get(&format!("/v1/sessions/{id}")).await, w);
        same_json(
            &format!("{id} estimates"),
            &app.get(&format!("/v1/sessions/{id}/estimates")).await,
            &want["estimate_lists"][id],
        );
    }
    same_json(
        "session list",
        &app.get("/v1/sessions").await,
        &want["session_list"],
    );
    for (id, w) in want["estimates"].as_object().unwrap() {
        let session = w["session"].as_str().unwrap();
        let got = app
            .get(&format!("/v1/sessions/{session}/estimates/{id}"))
            .await;
        assert_eq!(got.status.as_u16(), 200, "{id}: {}", got.body);
        assert_eq!(got.content_type, w["content_type"], "{id}");
        assert_eq!(
            got.body,
            w["body"].as_str().unwrap(),
            "{id}: the stored bytes"
        );
    }
    for (id, w) in want["replans"].as_object().unwrap() {
        let session = w["session"].as_str().unwrap();
        same_json(
            id,
            &app.get(&format!("/v1/sessions/{session}/replans/{id}"))
                .await,
            w,
        );
    }
    let exports = want["exports"].as_object().unwrap();
    assert_eq!(exports.len(), 5 * 10 + 5 * 3);
    for (uri, w) in exports {
        let got = app.get(uri).await;
        assert_eq!(got.status.as_u16(), 200, "{uri}: {}", got.body);
        assert_eq!(got.content_type, w["content_type"], "{uri}");
        if got.content_type.starts_with("application/json") {
            same_json(uri, &got, w);
        } else {
            assert_eq!(got.body, w["body"].as_str().unwrap(), "{uri}");
        }
    }
    app.close().await;
}

#[tokio::test]
async fn migrated_estimates_hold_their_numbers_and_drive_new_replans() {
    let want = expected();
    let (_dir, app) = migrated().await;
    // Every estimate's record holds the answer's numbers.
    for (id, w) in want["estimates"].as_object().unwrap() {
        let session = w["session"].as_str().unwrap();
        let answer: Value = serde_json::from_str(w["body"].as_str().unwrap()).unwrap();
        let r = app.db.get_estimate(session, id).await.unwrap().unwrap();
        let e = &r.estimate;
        let m = e.base_from_current.expect("a T_bb1").matrix_rows();
        let rows: Vec<Vec<f64>> = m.iter().map(|r| r.to_vec()).collect();
        assert!(json_diff(&json!(rows), &answer["transform"]["matrix"], 0.0, id).is_none());
        assert_eq!(e.method.as_str(), answer["method"], "{id}");
        assert_eq!(e.solver, answer["solver"], "{id}");
        assert_eq!(e.estimator, answer["estimator"], "{id}");
        assert_eq!(json!(e.points), answer["points"], "{id}");
        assert_eq!(e.converged, answer["converged"], "{id}");
        assert_eq!(e.accepted, answer["accepted"].as_bool(), "{id}");
        let cov = e.covariance.map(|c| {
            (0..6)
                .map(|i| (0..6).map(|j| c[(i, j)]).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        });
        assert!(
            json_diff(&json!(cov), &answer["covariance"], REL, id).is_none(),
            "{id}"
        );
        assert!(json_diff(&json!(e.residual_rms), &answer["residual_rms"], REL, id).is_none());
        assert!(json_diff(
            &json!(e.condition_number),
            &answer["condition_number"],
            REL,
            id
        )
        .is_none());
        let std = e
            .std_position
            .map(|p| json!({"position": p, "rotation": e.std_rotation.unwrap()}));
        assert!(
            json_diff(&json!(std), &answer["std"], REL, id).is_none(),
            "{id}"
        );
        let rejections: Vec<Value> = e
            .rejections
            .iter()
            .map(|r| json!({"criterion": r.criterion, "limit": r.limit, "value": r.value}))
            .collect();
        assert!(json_diff(&json!(rejections), &answer["rejections"], REL, id).is_none());
        assert_eq!(e.velocity.is_some(), answer["velocity"].is_object(), "{id}");
        if let Some(v) = &e.velocity {
            assert_eq!(v.dt, answer["velocity"]["dt"].as_f64().unwrap());
            let lin: Vec<[f64; 3]> = v.linear.iter().map(|x| [x.x, x.y, x.z]).collect();
            assert!(json_diff(&json!(lin), &answer["velocity"]["linear"], 0.0, id).is_none());
        }
    }
    // The first replan of the session with three (default gain, the
    // latest estimate), made again from the migrated estimate: the same
    // joints.
    let (session, summaries) = want["sessions"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(id, w)| {
            let b: Value = serde_json::from_str(w["body"].as_str().unwrap()).unwrap();
            (id.clone(), b["replans"].clone())
        })
        .find(|(_, r)| r.as_array().unwrap().len() == 3)
        .unwrap();
    let old_id = summaries[0]["id"].as_str().unwrap();
    let old: Value =
        serde_json::from_str(want["replans"][old_id]["body"].as_str().unwrap()).unwrap();
    let again = ok_json(
        &app.post(
            &format!("/v1/sessions/{session}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": first_joints(&old)},
                    "estimate": old["estimate"]}),
        )
        .await,
        200,
    );
    assert_ne!(again["id"], old["id"]);
    assert_eq!(again["estimate"], old["estimate"]);
    for k in [
        "joints",
        "max_position_error",
        "max_orientation_error",
        "position_sigma",
    ] {
        if let Some(d) = json_diff(&again[k], &old[k], 1e-9, k) {
            panic!("replan {old_id} made again: {d}");
        }
    }
    // The new replan is listed after the old ones, and exports.
    let s = ok_json(&app.get(&format!("/v1/sessions/{session}")).await, 200);
    let replans = s["replans"].as_array().unwrap();
    assert_eq!(replans.last().unwrap()["id"], again["id"]);
    let csv = app
        .get(&format!(
            "/v1/sessions/{session}/replans/{}/export?format=csv",
            again["id"].as_str().unwrap()
        ))
        .await;
    assert_eq!(csv.status.as_u16(), 200, "{}", csv.body);
    assert_eq!(
        csv.body.lines().count(),
        1 + again["joints"].as_array().unwrap().len()
    );
    // A new estimate on the migrated session: the same numbers as the old
    // release's default estimate, now the latest.
    let old_session: Value =
        serde_json::from_str(want["sessions"][&session]["body"].as_str().unwrap()).unwrap();
    let latest_old = &old_session["latest_estimate"];
    let fresh = ok_json(
        &app.post(&format!("/v1/sessions/{session}/estimate"), &json!({}))
            .await,
        200,
    );
    for k in [
        "transform",
        "covariance",
        "std",
        "residual_rms",
        "points",
        "accepted",
    ] {
        if let Some(d) = json_diff(&fresh[k], &latest_old[k], 1e-9, k) {
            panic!("new estimate against the old one: {d}");
        }
    }
    let s = ok_json(&app.get(&format!("/v1/sessions/{session}")).await, 200);
    assert_eq!(s["latest_estimate"], fresh);
    app.close().await;
}

/// The planned joints the old replan was made from are not stored; the
/// make script's path is the first grid configuration plus 0.002 k rad.
fn first_joints(old: &Value) -> Value {
    let z: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/reference/zebra_zero.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let q0: Vec<f64> = z["joints_original"][0]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let n = old["joints"].as_array().unwrap().len();
    json!((0..n)
        .map(|k| q0.iter().map(|q| q + 0.002 * k as f64).collect::<Vec<_>>())
        .collect::<Vec<_>>())
}
