//! Bad input over HTTP: every refusal is a 4xx `application/problem+json`
//! with a stable `code` (and the `field` where one is at fault), never a
//! 5xx, and nothing is stored. Lengths in mm, angles in rad.

mod common;

use common::*;
use reqwest::Method;
use serde_json::{json, Value};

fn grid() -> Value {
    reference("zebra_zero.json")["grid"].clone()
}

fn current_joints() -> Value {
    reference("zebra_zero.json")["joints_current"].clone()
}

fn all_labels() -> Vec<i64> {
    (0..18).collect()
}

async fn grid_session(srv: &Server) -> String {
    srv.create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": grid()}))
        .await
}

async fn assert_empty(srv: &Server, id: &str) {
    let s = srv.session(id).await;
    assert_eq!(
        s["measurements"],
        json!({"batches": 0, "original": 0, "current": 0, "pairs": 0}),
        "nothing may be stored"
    );
    assert_eq!(
        s["latest_estimate"],
        Value::Null,
        "no estimate may be stored"
    );
}

#[tokio::test]
async fn unknown_robot_session_route_and_method() {
    let srv = Server::start();
    let p = expect_problem(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "no-such-robot", "method": "internal"}),
        )
        .await,
        404,
        "not_found",
    );
    assert!(
        p["detail"].as_str().unwrap().contains("no-such-robot"),
        "{p}"
    );
    expect_problem(&srv.get("/v1/robots/no-such-robot").await, 404, "not_found");
    expect_problem(
        &srv.post(
            "/v1/kinematics/forward",
            &json!({"robot": "no-such-robot", "joints": [[0.0]]}),
        )
        .await,
        404,
        "not_found",
    );
    assert_eq!(srv.session_count().await, 0);

    expect_problem(&srv.get("/v1/sessions/ses_nope").await, 404, "not_found");
    let batch = json!({"frame": "current", "samples": [{"point": 0, "position": [1.0, 2.0, 3.0]}]});
    expect_problem(
        &srv.upload("ses_nope", &batch, None).await,
        404,
        "not_found",
    );
    expect_problem(
        &srv.upload("ses_nope", &batch, Some("\"k\"")).await,
        404,
        "not_found",
    );
    expect_problem(
        &srv.estimate("ses_nope", &json!({})).await,
        404,
        "not_found",
    );

    expect_problem(&srv.get("/v2/robots").await, 404, "not_found");
    // `/` is the operator page (API.md v1.1); other unknown paths are 404.
    expect_problem(&srv.get("/no-such-page").await, 404, "not_found");
    expect_problem(
        &srv.post("/v1/nothing-here", &json!({})).await,
        404,
        "not_found",
    );

    let id = grid_session(&srv).await;
    for (m, path) in [
        (Method::DELETE, "/v1/sessions".to_string()),
        (Method::PUT, "/v1/robots/zebra-zero".to_string()),
        (Method::DELETE, format!("/v1/sessions/{id}")),
        (Method::GET, format!("/v1/sessions/{id}/estimate")),
        (Method::GET, format!("/v1/sessions/{id}/measurements")),
        (Method::GET, "/v1/kinematics/forward".to_string()),
        (Method::POST, "/health".to_string()),
    ] {
        let r = srv.send(m.clone(), &path, None, &[]).await;
        expect_problem(&r, 405, "method_not_allowed");
        assert!(
            r.header("allow").is_some(),
            "{m} {path}: a 405 lists the allowed methods"
        );
    }
    assert_empty(&srv, &id).await;
    let h = expect_json(&srv.get("/health").await, 200);
    assert_eq!(h["status"], "ok");
}

#[tokio::test]
async fn wrong_joint_count_and_one_bad_sample_store_nothing() {
    let srv = Server::start();
    let id = grid_session(&srv).await;
    let good = joint_batch("current", &current_joints(), &all_labels());

    for (i, bad_joints) in [
        (0usize, json!([0.1, 0.2, 0.3, 0.0, 0.0])),
        (7, json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])),
        (17, json!([])),
    ] {
        let mut b = good.clone();
        b["samples"][i]["joints"] = bad_joints;
        for key in [None, Some("\"k\"")] {
            let p = expect_invalid(
                &srv.upload(&id, &b, key).await,
                &format!("samples[{i}].joints"),
            );
            assert!(
                p["detail"].as_str().unwrap().contains("6"),
                "the detail says how many: {p}"
            );
        }
    }
    // Other bad samples among good ones.
    let mut cases: Vec<(Value, String)> = Vec::new();
    let mut b = good.clone();
    b["samples"][5] = json!({"point": 5});
    cases.push((b, "samples[5]".into()));
    let mut b = good.clone();
    b["samples"][9]["position"] = json!([1.0, 2.0, 3.0]);
    cases.push((b, "samples[9]".into()));
    let mut b = good.clone();
    b["samples"][3]["image"] = json!([10.0, 20.0]);
    cases.push((b, "samples[3].image".into()));
    let mut b = good.clone();
    b["samples"][12]["joints"][2] = json!("0.5");
    cases.push((b, "samples[12].joints[2]".into()));
    let mut b = good.clone();
    b["samples"][4]["point"] = json!(1.5);
    cases.push((b, "samples[4].point".into()));
    let mut b = good.clone();
    b["samples"][2]["joints"] = json!(null);
    b["samples"][2]["position"] = json!([1.0, 2.0]);
    cases.push((b, "samples[2].position".into()));
    for (b, field) in &cases {
        expect_invalid(&srv.upload(&id, b, None).await, field);
    }
    assert_empty(&srv, &id).await;
    // The good batch itself is fine.
    expect_json(&srv.upload(&id, &good, None).await, 201);
}

#[tokio::test]
async fn empty_and_missing_samples() {
    let srv = Server::start();
    let id = grid_session(&srv).await;
    expect_invalid(
        &srv.upload(&id, &json!({"frame": "current", "samples": []}), None)
            .await,
        "samples",
    );
    expect_invalid(
        &srv.upload(&id, &json!({"frame": "current"}), None).await,
        "body",
    );
    expect_invalid(
        &srv.upload(
            &id,
            &json!({"samples": [{"point": 0, "position": [0.0, 0.0, 0.0]}]}),
            None,
        )
        .await,
        "body",
    );
    expect_invalid(
        &srv.upload(
            &id,
            &json!({"frame": "current", "samples": [{"point": 0}]}),
            None,
        )
        .await,
        "samples[0]",
    );
    expect_invalid(
        &srv.upload(
            &id,
            &json!({"frame": "current", "samples": [{"joints": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}]}),
            None,
        )
        .await,
        "samples[0]",
    );
    expect_invalid(&srv.upload(&id, &json!([]), None).await, "body");
    assert_empty(&srv, &id).await;
}

#[tokio::test]
async fn non_finite_and_huge_numbers() {
    let srv = Server::start();
    let id = grid_session(&srv).await;
    // JSON has no NaN or infinity, and 1e999 overflows f64: serde refuses
    // them. The tokens NaN and Infinity (JavaScript's and Python's `json`
    // write them) are named at their field; other bad numbers are
    // malformed JSON.
    for (raw, field) in [
        (
            r#"{"frame": "current", "samples": [{"point": 0, "joints": [1e999, 0, 0, 0, 0, 0]}]}"#,
            None,
        ),
        (
            r#"{"frame": "current", "samples": [{"point": 0, "position": [0, -1e999, 0]}]}"#,
            None,
        ),
        (
            r#"{"frame": "current", "samples": [{"point": 0, "position": [NaN, 0, 0]}]}"#,
            Some("samples[0].position[0]"),
        ),
        (
            r#"{"frame": "current", "samples": [{"point": 0, "position": [0, 0, Infinity]}]}"#,
            Some("samples[0].position[2]"),
        ),
        (
            r#"{"frame": "current", "samples": [{"point": 0, "position": [0, 0, NaNa]}]}"#,
            None,
        ),
    ] {
        let r = srv
            .send(
                Method::POST,
                &format!("/v1/sessions/{id}/measurements"),
                Some((raw.as_bytes().to_vec(), Some("application/json"))),
                &[],
            )
            .await;
        match field {
            Some(f) => {
                expect_invalid(&r, f);
            }
            None => {
                expect_problem(&r, 400, "malformed_json");
            }
        }
    }
    let r = srv
        .post_raw(
            "/v1/sessions",
            r#"{"robot": "zebra-zero", "method": "internal", "grid": [[1e999, 0, 0]]}"#,
        )
        .await;
    expect_problem(&r, 400, "malformed_json");
    let r = srv
        .post_raw(
            &format!("/v1/sessions/{id}/estimate"),
            r#"{"tolerance": 1e999}"#,
        )
        .await;
    expect_problem(&r, 400, "malformed_json");
    assert_eq!(srv.session_count().await, 1);

    // More samples than a batch may hold (100 000).
    let samples: Vec<Value> = (0..100_001)
        .map(|i| json!({"point": i, "position": [1.0, 2.0, 3.0]}))
        .collect();
    let huge = json!({"frame": "current", "samples": samples});
    expect_invalid(&srv.upload(&id, &huge, None).await, "samples");
    assert_empty(&srv, &id).await;

    // Finite but absurd magnitudes (1e300 mm: their squares overflow) are
    // refused on input, naming the field; so are the nearly-as-absurd.
    let id2 = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    for big in [1e300, -2e9] {
        let orig = vec![
            vec![1.0, 2.0, 3.0],
            vec![0.0, big, 0.0],
            vec![0.0, 0.0, 1.0],
        ];
        expect_invalid(
            &srv.upload(&id2, &position_batch("original", &orig), None)
                .await,
            "samples[1].position",
        );
    }
    let r = srv
        .post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "internal", "grid": [[0.0, 0.0, 0.0], [1e300, 0.0, 0.0]]}),
        )
        .await;
    expect_invalid(&r, "grid[1]");
    // A prismatic joint can push the point out of range too.
    let robot = json!({"name": "rail", "convention": "standard",
                       "joints": [{"type": "prismatic", "a": 0.0, "alpha": 0.0}]});
    let id3 = srv
        .create_session(&json!({"robot": robot, "method": "internal"}))
        .await;
    let b = json!({"frame": "current", "samples": [{"point": 0, "joints": [5.0]}, {"point": 1, "joints": [1e300]}]});
    expect_invalid(&srv.upload(&id3, &b, None).await, "samples[1].joints");
    assert_empty(&srv, &id2).await;
    assert_empty(&srv, &id3).await;
    assert_eq!(srv.session_count().await, 3);
}

#[tokio::test]
async fn zero_norm_quaternions() {
    let srv = Server::start();
    let zero = json!({"position": [0.0, 0.0, 0.0], "quaternion": [0.0, 0.0, 0.0, 0.0]});
    let mut robot = reference("zebra_zero.json")["robot"].clone();
    robot["base"] = zero.clone();
    expect_invalid(&srv.post("/v1/robots", &robot).await, "base.quaternion");
    let mut robot_t = reference("zebra_zero.json")["robot"].clone();
    robot_t["tool"] = zero.clone();
    expect_invalid(&srv.post("/v1/robots", &robot_t).await, "tool.quaternion");
    assert_eq!(srv.robot_count().await, 1, "only the built-in robot");

    // Inline in a session and in forward kinematics.
    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": robot, "method": "internal"}),
        )
        .await,
        "robot.base.quaternion",
    );
    expect_invalid(
        &srv.post(
            "/v1/kinematics/forward",
            &json!({"robot": robot_t, "joints": [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]}),
        )
        .await,
        "robot.tool.quaternion",
    );

    // A camera pose.
    let mut camera = reference("zebra_zero.json")["camera"].clone();
    camera["pose"] = json!({"position": [1200.0, 0.0, 280.0], "quaternion": [0.0, 0.0, 0.0, 0.0]});
    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera", "camera": camera}),
        )
        .await,
        "camera.pose.quaternion",
    );
    assert_eq!(srv.session_count().await, 0);

    // The start of an estimate.
    let id = grid_session(&srv).await;
    expect_json(
        &srv.upload(
            &id,
            &joint_batch("current", &current_joints(), &all_labels()),
            None,
        )
        .await,
        201,
    );
    for solver in ["gauss-newton", "levenberg-marquardt"] {
        expect_invalid(
            &srv.estimate(&id, &json!({"solver": solver, "initial": zero}))
                .await,
            "initial.quaternion",
        );
    }
    assert_eq!(srv.session(&id).await["latest_estimate"], Value::Null);
}

#[tokio::test]
async fn unknown_enum_values() {
    let srv = Server::start();
    for (body, field) in [
        (
            json!({"robot": "zebra-zero", "method": "telepathy"}),
            "method",
        ),
        (
            json!({"robot": "zebra-zero", "method": "Internal"}),
            "method",
        ),
        (json!({"robot": "zebra-zero"}), "body"),
        (json!({"robot": 42, "method": "internal"}), "robot"),
    ] {
        expect_invalid(&srv.post("/v1/sessions", &body).await, field);
    }
    let mut robot = reference("zebra_zero.json")["robot"].clone();
    robot["convention"] = json!("craig");
    expect_invalid(&srv.post("/v1/robots", &robot).await, "convention");
    let mut robot = reference("zebra_zero.json")["robot"].clone();
    robot["joints"][2]["type"] = json!("spherical");
    expect_invalid(&srv.post("/v1/robots", &robot).await, "joints[2].type");
    assert_eq!(srv.session_count().await, 0);
    assert_eq!(srv.robot_count().await, 1);

    let id = grid_session(&srv).await;
    let r = srv
        .upload(
            &id,
            &json!({"frame": "sideways", "samples": [{"point": 0, "position": [0.0, 0.0, 0.0]}]}),
            None,
        )
        .await;
    expect_invalid(&r, "frame");
    expect_json(
        &srv.upload(
            &id,
            &joint_batch("current", &current_joints(), &all_labels()),
            None,
        )
        .await,
        201,
    );
    for (body, field) in [
        (json!({"solver": "newton"}), "solver"),
        (json!({"solver": "gauss_newton"}), "solver"),
        (json!({"parameterization": "rodrigues"}), "parameterization"),
        (json!({"estimator": "bayes"}), "estimator"),
        (json!({"armijo": "yes"}), "armijo"),
        (json!({"max_iterations": -3}), "max_iterations"),
    ] {
        expect_invalid(&srv.estimate(&id, &body).await, field);
    }
    assert_eq!(srv.session(&id).await["latest_estimate"], Value::Null);
}

#[tokio::test]
async fn estimate_options_out_of_range() {
    let srv = Server::start();
    let id = grid_session(&srv).await;
    expect_json(
        &srv.upload(
            &id,
            &joint_batch("current", &current_joints(), &all_labels()),
            None,
        )
        .await,
        201,
    );
    for (body, field) in [
        (json!({"solver": "gauss-newton", "step": -0.5}), "step"),
        (json!({"solver": "gauss-newton", "step": 0.0}), "step"),
        (json!({"solver": "gauss-newton", "step": 1.5}), "step"),
        (json!({"solver": "gauss-newton", "step": 1e-400}), "step"),
        (json!({"max_iterations": 0}), "max_iterations"),
        (json!({"max_iterations": 10_001}), "max_iterations"),
        (json!({"tolerance": 0.0}), "tolerance"),
        (json!({"tolerance": -1e-9}), "tolerance"),
        (json!({"estimator": "weighted"}), "noise"),
        (
            json!({"noise": {"joints_sigma": [0.01, 0.01]}}),
            "noise.joints_sigma",
        ),
        (
            json!({"noise": {"joints_sigma": -0.01}}),
            "noise.joints_sigma",
        ),
        (json!({"camera_estimator": "depth"}), "camera_estimator"),
        (
            json!({"initial": {"quaternion": [1.0, 0.0, 0.0, 0.0]}}),
            "initial.position",
        ),
        (
            json!({"initial": {"position": [0.0, 0.0, 0.0], "quaternion": [1.0, 0.0, 0.0, 0.0], "euler_zyz": [0.5, 0.5, 0.5]}}),
            "initial.euler_zyz",
        ),
    ] {
        expect_invalid(&srv.estimate(&id, &body).await, field);
    }
    assert_eq!(
        srv.session(&id).await["latest_estimate"],
        Value::Null,
        "no refused estimate is stored"
    );
    // The boundary step 1 and a small positive step are fine.
    expect_json(
        &srv.estimate(&id, &json!({"solver": "gauss-newton", "step": 1.0}))
            .await,
        200,
    );
    expect_json(
        &srv.estimate(
            &id,
            &json!({"solver": "gauss-newton", "step": 0.25, "max_iterations": 400}),
        )
        .await,
        200,
    );
}

#[tokio::test]
async fn body_over_the_limit() {
    let srv = Server::start_with(&["--max-body-bytes", "1000"]);
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    let samples: Vec<Value> = (0..60)
        .map(|i| json!({"point": i, "position": [100.0, 200.0, 300.0]}))
        .collect();
    let big = json!({"frame": "current", "samples": samples});
    assert!(serde_json::to_vec(&big).unwrap().len() > 2000);
    expect_problem(&srv.upload(&id, &big, None).await, 413, "payload_too_large");
    expect_problem(
        &srv.upload(&id, &big, Some("\"k\"")).await,
        413,
        "payload_too_large",
    );
    // Over the limit in other routes too.
    let mut big_grid = rows(&grid());
    big_grid.extend(rows(&grid()));
    big_grid.extend(rows(&grid()));
    let body = json!({"robot": "zebra-zero", "method": "internal", "grid": big_grid});
    assert!(serde_json::to_vec(&body).unwrap().len() > 1000);
    let r = srv.post("/v1/sessions", &body).await;
    expect_problem(&r, 413, "payload_too_large");
    assert_eq!(srv.session_count().await, 1);
    assert_empty(&srv, &id).await;
    // Under the limit is fine.
    let small = json!({"frame": "current", "samples": [{"point": 0, "position": [1.0, 2.0, 3.0]}]});
    expect_json(&srv.upload(&id, &small, None).await, 201);
}

#[tokio::test]
async fn malformed_json_and_content_types() {
    let srv = Server::start();
    let id = grid_session(&srv).await;
    let path = format!("/v1/sessions/{id}/measurements");
    for raw in [
        "{\"frame\": \"current\", \"samples\": [",
        "{\"frame\": \"current\",}",
        "not json at all",
        "{\"frame\": \"current\", \"samples\": []} trailing",
        "{'frame': 'current'}",
    ] {
        expect_problem(&srv.post_raw(&path, raw).await, 400, "malformed_json");
    }
    // An empty body with a JSON content type is not a batch.
    expect_problem(&srv.post_raw(&path, "").await, 400, "malformed_json");
    expect_problem(
        &srv.post_raw("/v1/sessions", "{").await,
        400,
        "malformed_json",
    );
    expect_problem(
        &srv.post_raw("/v1/robots", "{\"name\": ").await,
        400,
        "malformed_json",
    );
    expect_problem(
        &srv.post_raw(&format!("/v1/sessions/{id}/estimate"), "{\"solver\":")
            .await,
        400,
        "malformed_json",
    );

    let body = serde_json::to_vec(
        &json!({"frame": "current", "samples": [{"point": 0, "position": [1.0, 2.0, 3.0]}]}),
    )
    .unwrap();
    for ct in [
        Some("text/plain"),
        Some("application/x-www-form-urlencoded"),
        Some("application/xml"),
        None,
    ] {
        let r = srv
            .send(Method::POST, &path, Some((body.clone(), ct)), &[])
            .await;
        expect_problem(&r, 415, "unsupported_media_type");
    }
    let r = srv
        .send(
            Method::POST,
            "/v1/sessions",
            Some((
                b"{\"robot\": \"zebra-zero\", \"method\": \"internal\"}".to_vec(),
                Some("text/plain"),
            )),
            &[],
        )
        .await;
    expect_problem(&r, 415, "unsupported_media_type");
    let r = srv
        .send(
            Method::POST,
            &format!("/v1/sessions/{id}/estimate"),
            Some((b"{}".to_vec(), Some("text/plain"))),
            &[],
        )
        .await;
    expect_problem(&r, 415, "unsupported_media_type");
    // JSON with parameters or a +json type is JSON.
    let r = srv
        .send(
            Method::POST,
            &path,
            Some((body.clone(), Some("application/json; charset=utf-8"))),
            &[],
        )
        .await;
    expect_json(&r, 201);
    assert_eq!(srv.session_count().await, 1);
    assert_eq!(srv.counts(&id).await["batches"], 1);
}

// ---------------------------------------------------------------- degenerate data

async fn pairs_session(srv: &Server, original: &[Vec<f64>], current: &[Vec<f64>]) -> String {
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    expect_json(
        &srv.upload(&id, &position_batch("original", original), None)
            .await,
        201,
    );
    expect_json(
        &srv.upload(&id, &position_batch("current", current), None)
            .await,
        201,
    );
    id
}

async fn assert_degenerate_every_solver(srv: &Server, id: &str, what: &str) {
    for body in [
        json!({}),
        json!({"solver": "closed-form"}),
        json!({"solver": "gauss-newton", "parameterization": "euler-zyz"}),
        json!({"solver": "gauss-newton", "parameterization": "quaternion", "armijo": true}),
        json!({"solver": "levenberg-marquardt", "parameterization": "euler-zyz"}),
        json!({"solver": "levenberg-marquardt", "initial": {"position": [0.0, 0.0, 0.0]}}),
    ] {
        let p = expect_problem(&srv.estimate(id, &body).await, 422, "degenerate_points");
        assert!(
            !p["detail"].as_str().unwrap().is_empty(),
            "{what}: the reason is given"
        );
    }
    assert_eq!(
        srv.session(id).await["latest_estimate"],
        Value::Null,
        "{what}: nothing stored"
    );
}

fn points(v: &Value) -> Vec<Vec<f64>> {
    rows(v)
}

#[tokio::test]
async fn collinear_points_are_degenerate() {
    let srv = Server::start();
    let reg = reference("registration.json");
    let deg = &reg["degenerate"][0];
    assert_eq!(deg["label"], "degenerate-collinear-l1-l3");
    let id = pairs_session(&srv, &points(&deg["original"]), &points(&deg["current"])).await;
    assert_eq!(srv.counts(&id).await["pairs"], 3);
    assert_degenerate_every_solver(&srv, &id, "λ1–λ3 as positions").await;

    // The same subset as the thesis grid and joint readings.
    let z = reference("zebra_zero.json");
    let subset: Vec<i64> = z["subsets"]["3"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(subset, vec![0, 1, 2]);
    let joints = Value::Array(
        subset
            .iter()
            .map(|k| z["joints_current"][*k as usize].clone())
            .collect(),
    );
    let id = grid_session(&srv).await;
    expect_json(
        &srv.upload(&id, &joint_batch("current", &joints, &subset), None)
            .await,
        201,
    );
    assert_degenerate_every_solver(&srv, &id, "λ1–λ3 from the grid").await;
}

#[tokio::test]
async fn too_few_and_coincident_points_are_degenerate() {
    let srv = Server::start();
    let reg = reference("registration.json");
    let case = &reg["cases"][0];
    let orig = points(&case["original"]);
    let cur = points(&case["current"]);

    // No pairs at all: only original samples.
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    expect_json(
        &srv.upload(&id, &position_batch("original", &orig), None)
            .await,
        201,
    );
    assert_degenerate_every_solver(&srv, &id, "no pairs").await;

    // Current samples whose labels pair with nothing.
    let unpaired = json!({"frame": "current", "samples": [{"point": 1000, "position": cur[0]}, {"point": 1001, "position": cur[1]}, {"point": 1002, "position": cur[3]}]});
    expect_json(&srv.upload(&id, &unpaired, None).await, 201);
    assert_eq!(srv.counts(&id).await["pairs"], 0);
    assert_degenerate_every_solver(&srv, &id, "unpaired labels").await;

    for n in [1, 2] {
        let id = pairs_session(&srv, &orig[..n], &cur[..n]).await;
        assert_degenerate_every_solver(&srv, &id, &format!("{n} pairs")).await;
    }

    // Four coincident points, and points that coincide in one frame only.
    let same = vec![orig[0].clone(); 4];
    let id = pairs_session(&srv, &same, &vec![cur[0].clone(); 4]).await;
    assert_degenerate_every_solver(&srv, &id, "coincident points").await;
    let id = pairs_session(&srv, &orig[..4], &vec![cur[0].clone(); 4]).await;
    assert_degenerate_every_solver(&srv, &id, "coincident current points").await;
}
