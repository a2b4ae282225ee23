//! End to end over HTTP: whole internal sessions on the thesis grid
//! (`../shared/reference/zebra_zero.json`) with every solver and
//! parameterisation, and the `Idempotency-Key` semantics of measurement
//! batches. Lengths in mm, angles in rad.

#![allow(clippy::needless_range_loop)] // matrix index arithmetic reads better

mod common;

use common::*;
use reqwest::Method;
use serde_json::{json, Value};

/// The readings are rounded to 1e-12 rad: the estimate meets the truth to
/// about 1e-9 mm; these bounds leave room.
const POS_TOL: f64 = 1e-6;
const ROT_TOL: f64 = 1e-8;

struct Thesis {
    grid: Value,
    original: Value,
    current: Value,
    truth_position: Vec<f64>,
    truth_euler: Vec<f64>,
}

fn thesis() -> Thesis {
    let z = reference("zebra_zero.json");
    Thesis {
        grid: z["grid"].clone(),
        original: z["joints_original"].clone(),
        current: z["joints_current"].clone(),
        truth_position: floats(&z["truth"]["position"]),
        truth_euler: floats(&z["truth"]["euler_zyz"]),
    }
}

fn labels(n: usize) -> Vec<i64> {
    (0..n as i64).collect()
}

/// Quaternion `[w, x, y, z]` to a rotation matrix (flattened), written out
/// independently of the service.
fn quat_matrix(q: &[f64]) -> Vec<f64> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    vec![
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

/// Checks a pose of a response for internal consistency and against the
/// truth of the thesis scenario.
fn check_transform(what: &str, t: &Value, th: &Thesis) {
    let position = floats(&t["position"]);
    assert_close(
        &format!("{what}: position"),
        &position,
        &th.truth_position,
        POS_TOL,
    );
    assert_close(
        &format!("{what}: euler_zyz"),
        &floats(&t["euler_zyz"]),
        &th.truth_euler,
        ROT_TOL,
    );
    let r_truth = flat3(&zyz(&th.truth_euler));
    let m = rows(&t["matrix"]);
    assert_eq!(m.len(), 4, "{what}: matrix is 4x4");
    assert_close(
        &format!("{what}: matrix rotation"),
        &rotation_of(&t["matrix"]),
        &r_truth,
        ROT_TOL,
    );
    assert_close(
        &format!("{what}: matrix translation"),
        &[m[0][3], m[1][3], m[2][3]],
        &position,
        1e-12,
    );
    assert_close(
        &format!("{what}: matrix last row"),
        &m[3],
        &[0.0, 0.0, 0.0, 1.0],
        0.0,
    );
    let q = floats(&t["quaternion"]);
    assert_eq!(q.len(), 4);
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-12, "{what}: |q| = {norm}");
    assert!(q[0] >= 0.0, "{what}: quaternion with w < 0: {q:?}");
    assert_close(
        &format!("{what}: quaternion vs matrix"),
        &quat_matrix(&q),
        &rotation_of(&t["matrix"]),
        1e-12,
    );
}

/// Checks the quality members of an estimate on noise-free data.
fn check_quality(what: &str, e: &Value, n: usize) {
    assert_eq!(e["method"], "internal", "{what}");
    assert_eq!(e["points_used"], n, "{what}: points_used");
    let pts: Vec<i64> = e["points"]
        .as_array()
        .expect("points")
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(pts, labels(n), "{what}: points");
    assert_eq!(e["estimator"], "least-squares", "{what}");
    assert!(
        e["id"].as_str().is_some_and(|s| !s.is_empty()),
        "{what}: id"
    );
    assert!(e["created_at"].as_str().is_some(), "{what}: created_at");
    assert!(e["iterations"].as_u64().is_some(), "{what}: iterations");
    assert_eq!(e["converged"], true, "{what}: converged");

    let res = floats(&e["residuals"]);
    assert_eq!(res.len(), n, "{what}: one residual per point");
    for r in &res {
        assert!(
            r.is_finite() && *r >= 0.0 && *r < 1e-6,
            "{what}: residual {r}"
        );
    }
    let rms = e["residual_rms"].as_f64().expect("residual_rms");
    let rms_expected = (res.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
    assert!(
        (rms - rms_expected).abs() <= 1e-9 * rms_expected.max(1e-300) + 1e-15,
        "{what}: residual_rms {rms} vs RMS of residuals {rms_expected}"
    );

    let cov = rows(&e["covariance"]);
    assert_eq!(cov.len(), 6, "{what}: covariance 6x6");
    let scale = cov.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for i in 0..6 {
        assert_eq!(cov[i].len(), 6);
        assert!(cov[i][i] >= 0.0, "{what}: covariance diagonal {i} negative");
        for j in 0..6 {
            assert!(cov[i][j].is_finite());
            assert!(
                (cov[i][j] - cov[j][i]).abs() <= 1e-9 * scale,
                "{what}: covariance not symmetric at ({i},{j})"
            );
        }
        // Cauchy–Schwarz: a covariance is positive semi-definite.
        for j in 0..6 {
            assert!(
                cov[i][j] * cov[i][j] <= cov[i][i] * cov[j][j] * (1.0 + 1e-9) + 1e-300,
                "{what}: |cov({i},{j})| exceeds sqrt(cov({i},{i}) cov({j},{j}))"
            );
        }
    }
    let std_p = floats(&e["std"]["position"]);
    let std_r = floats(&e["std"]["rotation"]);
    let std: Vec<f64> = std_p.iter().chain(&std_r).copied().collect();
    assert_eq!(std.len(), 6, "{what}: std");
    for (i, s) in std.iter().enumerate() {
        assert!(s.is_finite() && *s >= 0.0, "{what}: std {s}");
        assert!(
            (s * s - cov[i][i]).abs() <= 1e-9 * cov[i][i] + 1e-300,
            "{what}: std[{i}]² = {} but covariance diagonal {}",
            s * s,
            cov[i][i]
        );
    }
    // Noise-free data: the spread is tiny (the readings' rounding only).
    assert!(
        std_p.iter().all(|s| *s < 1e-6),
        "{what}: std position {std_p:?}"
    );
    let cond = e["condition_number"].as_f64().expect("condition_number");
    assert!(
        (1.0..1e6).contains(&cond),
        "{what}: condition number {cond}"
    );
}

/// The estimate requests every solver/parameterisation combination makes,
/// with the names the answer must echo.
fn requests() -> Vec<(Value, &'static str, &'static str)> {
    let mut out = vec![(json!({"solver": "closed-form"}), "closed-form", "none")];
    // Started away from the truth (and away from ϑ = 0, where ZYZ is
    // singular), so the iterations have work to do.
    let far = json!({"position": [0.0, 0.0, 0.0], "euler_zyz": [0.3, 0.5, -0.2]});
    for p in ["euler-zyz", "quaternion"] {
        for initial in [None, Some(far.clone())] {
            let mut variants = vec![
                json!({"solver": "gauss-newton", "parameterization": p}),
                json!({"solver": "gauss-newton", "parameterization": p, "armijo": true}),
                json!({"solver": "gauss-newton", "parameterization": p, "step": 0.5, "max_iterations": 200}),
                json!({"solver": "gauss-newton", "parameterization": p, "armijo": false, "step": 1.0, "tolerance": 1e-12}),
                json!({"solver": "levenberg-marquardt", "parameterization": p}),
                json!({"solver": "levenberg-marquardt", "parameterization": p, "max_iterations": 50}),
            ];
            for v in &mut variants {
                if let Some(i) = &initial {
                    v["initial"] = i.clone();
                }
            }
            for v in variants {
                let solver = if v["solver"] == "gauss-newton" {
                    "gauss-newton"
                } else {
                    "levenberg-marquardt"
                };
                out.push((v, solver, p));
            }
        }
    }
    out
}

/// Runs every request on a session; checks each against the truth and
/// against the closed form; the last answer.
async fn estimate_all(srv: &Server, id: &str, th: &Thesis) -> Value {
    let mut reference: Option<Value> = None;
    let mut last = Value::Null;
    for (req, solver, param) in requests() {
        let what = format!("session {id}, {req}");
        let e = expect_json(&srv.estimate(id, &req).await, 200);
        assert_eq!(e["solver"], solver, "{what}");
        assert_eq!(e["parameterization"], param, "{what}");
        check_transform(&what, &e["transform"], th);
        check_quality(&what, &e, 18);
        if req.get("initial").is_some() {
            assert!(
                e["iterations"].as_u64().unwrap() >= 1,
                "{what}: started far, yet no iteration"
            );
        }
        match &reference {
            None => reference = Some(e.clone()),
            Some(r) => {
                assert_close(
                    &format!("{what}: position vs closed form"),
                    &floats(&e["transform"]["position"]),
                    &floats(&r["transform"]["position"]),
                    1e-7,
                );
                assert_close(
                    &format!("{what}: rotation vs closed form"),
                    &rotation_of(&e["transform"]["matrix"]),
                    &rotation_of(&r["transform"]["matrix"]),
                    1e-9,
                );
            }
        }
        last = e;
    }
    last
}

#[tokio::test]
async fn thesis_grid_session_every_solver() {
    let th = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal",
                                "label": "thesis grid", "grid": th.grid}))
        .await;
    let s = srv.session(&id).await;
    assert_eq!(s["method"], "internal");
    assert_eq!(s["label"], "thesis grid");
    assert_eq!(s["robot_id"], "zebra-zero");
    assert_eq!(rows(&s["grid"]), rows(&th.grid));
    assert_eq!(s["latest_estimate"], Value::Null);
    assert_eq!(
        s["measurements"],
        json!({"batches": 0, "original": 0, "current": 0, "pairs": 0})
    );

    // Before any current sample nothing pairs: degenerate, nothing stored.
    expect_problem(
        &srv.estimate(&id, &json!({})).await,
        422,
        "degenerate_points",
    );

    let batch = joint_batch("current", &th.current, &labels(18));
    let r = expect_json(&srv.upload(&id, &batch, None).await, 201);
    assert!(r["batch"].as_str().is_some_and(|b| !b.is_empty()));
    assert_eq!(r["accepted"], 18);
    assert_eq!(r["pairs"], 18);

    let last = estimate_all(&srv, &id, &th).await;

    let s = srv.session(&id).await;
    assert_eq!(
        s["measurements"],
        json!({"batches": 1, "original": 0, "current": 18, "pairs": 18})
    );
    assert_eq!(
        s["latest_estimate"], last,
        "latest_estimate is the last answer"
    );
    assert_eq!(s["replans"], json!([]));
}

#[tokio::test]
async fn original_and_current_batches_without_grid() {
    let th = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    let r = expect_json(
        &srv.upload(
            &id,
            &joint_batch("original", &th.original, &labels(18)),
            None,
        )
        .await,
        201,
    );
    assert_eq!(
        (r["accepted"].clone(), r["pairs"].clone()),
        (json!(18), json!(0))
    );
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 1, "original": 18, "current": 0, "pairs": 0})
    );
    let r2 = expect_json(
        &srv.upload(&id, &joint_batch("current", &th.current, &labels(18)), None)
            .await,
        201,
    );
    assert_eq!(
        (r2["accepted"].clone(), r2["pairs"].clone()),
        (json!(18), json!(18))
    );
    assert_ne!(r["batch"], r2["batch"], "each batch has its own id");
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 2, "original": 18, "current": 18, "pairs": 18})
    );

    // An empty body takes the defaults (the most accurate solver).
    let e = srv
        .send(
            Method::POST,
            &format!("/v1/sessions/{id}/estimate"),
            None,
            &[],
        )
        .await;
    let e = expect_json(&e, 200);
    assert_eq!(e["solver"], "levenberg-marquardt");
    assert_eq!(e["parameterization"], "quaternion");
    check_transform("defaults", &e["transform"], &th);
    check_quality("defaults", &e, 18);

    let last = estimate_all(&srv, &id, &th).await;
    let s = srv.session(&id).await;
    assert_eq!(s["latest_estimate"], last);
    assert!(
        s.get("grid").is_none_or(|g| g.is_null()),
        "no grid: {}",
        s["grid"]
    );

    let list = expect_json(&srv.get("/v1/sessions").await, 200);
    let ids: Vec<&str> = list["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|s| s["id"].as_str())
        .collect();
    assert_eq!(ids, vec![id.as_str()]);
}

#[tokio::test]
async fn grid_and_joint_sessions_agree_with_a_later_sample_replacing_an_earlier() {
    // A first, wrong current reading of point 4 is replaced by a later
    // batch: the estimate uses the latest sample of each point.
    let th = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": th.grid}))
        .await;
    let wrong = json!({"frame": "current", "samples": [{"point": 4, "joints": [0.1, 0.2, 0.3, 0.0, 0.0, 0.0]}]});
    expect_json(&srv.upload(&id, &wrong, None).await, 201);
    expect_json(
        &srv.upload(&id, &joint_batch("current", &th.current, &labels(18)), None)
            .await,
        201,
    );
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 2, "original": 0, "current": 19, "pairs": 18})
    );
    let e = expect_json(
        &srv.estimate(&id, &json!({"solver": "closed-form"})).await,
        200,
    );
    check_transform("latest sample wins", &e["transform"], &th);
    check_quality("latest sample wins", &e, 18);
}

// ---------------------------------------------------------------- idempotency

async fn internal_session(srv: &Server) -> String {
    srv.create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": reference("zebra_zero.json")["grid"]}))
        .await
}

#[tokio::test]
async fn idempotent_retry_replays_the_first_answer() {
    let th = thesis();
    let srv = Server::start();
    let id = internal_session(&srv).await;
    let batch = joint_batch("current", &th.current, &labels(18));

    let first = srv.upload(&id, &batch, Some("\"batch-0001\"")).await;
    let first_body = expect_json(&first, 201);
    assert_ne!(
        first.header("idempotent-replayed"),
        Some("true"),
        "a first upload is not a replay"
    );

    let again = srv.upload(&id, &batch, Some("\"batch-0001\"")).await;
    assert_eq!(
        expect_json(&again, 201),
        first_body,
        "same key, same body: the first answer"
    );
    assert_eq!(again.header("idempotent-replayed"), Some("true"));
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 1, "original": 0, "current": 18, "pairs": 18})
    );

    // The same body written differently (spacing, member order) is the same
    // request.
    let samples: Vec<String> = th
        .current
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(i, q)| format!("{{ \"joints\" : {q} , \"point\" : {i} }}"))
        .collect();
    let raw = format!(
        "{{\n  \"samples\": [{}],\n  \"frame\": \"current\"\n}}",
        samples.join(",\n")
    );
    let reformatted = srv
        .send(
            Method::POST,
            &format!("/v1/sessions/{id}/measurements"),
            Some((raw.into_bytes(), Some("application/json"))),
            &[("Idempotency-Key", "\"batch-0001\"")],
        )
        .await;
    assert_eq!(expect_json(&reformatted, 201), first_body);
    assert_eq!(reformatted.header("idempotent-replayed"), Some("true"));

    // A bare token is the same key as the quoted string with its content.
    let bare = srv.upload(&id, &batch, Some("batch-0001")).await;
    assert_eq!(expect_json(&bare, 201), first_body);
    assert_eq!(bare.header("idempotent-replayed"), Some("true"));
    assert_eq!(srv.counts(&id).await["batches"], 1);

    // Same key, another body: conflict, nothing stored.
    let mut other = batch.clone();
    other["samples"][0]["joints"][0] = json!(0.25);
    let p = expect_problem(
        &srv.upload(&id, &other, Some("\"batch-0001\"")).await,
        422,
        "idempotency_conflict",
    );
    assert!(p["detail"].as_str().unwrap().contains("batch-0001"), "{p}");
    let mut other_frame = batch.clone();
    other_frame["frame"] = json!("original");
    expect_problem(
        &srv.upload(&id, &other_frame, Some("batch-0001")).await,
        422,
        "idempotency_conflict",
    );
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 1, "original": 0, "current": 18, "pairs": 18})
    );

    // After a conflict the original request still replays.
    let r = srv.upload(&id, &batch, Some("\"batch-0001\"")).await;
    assert_eq!(expect_json(&r, 201), first_body);

    // Another key stores another batch.
    let r = srv.upload(&id, &batch, Some("batch-0002")).await;
    let b2 = expect_json(&r, 201);
    assert_ne!(r.header("idempotent-replayed"), Some("true"));
    assert_ne!(b2["batch"], first_body["batch"]);
    assert_eq!(srv.counts(&id).await["batches"], 2);
    // Without a key, a repeat is a new batch each time.
    expect_json(&srv.upload(&id, &batch, None).await, 201);
    expect_json(&srv.upload(&id, &batch, None).await, 201);
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 4, "original": 0, "current": 72, "pairs": 18})
    );
}

#[tokio::test]
async fn idempotency_key_formats() {
    let srv = Server::start();
    let id = internal_session(&srv).await;
    let batch = |k: usize| json!({"frame": "current", "samples": [{"point": k, "position": [1.0, 2.0, 3.0]}]});
    let accepted = [
        "\"batch-0001\"".to_string(),
        "batch-0002".to_string(),
        "\"with space and \\\"escaped\\\" quotes\"".to_string(),
        "urn:uuid:6e8bc430-9c3a-11d9-9669-0800200c9a66".to_string(),
        "k".repeat(255),
        format!("\"{}\"", "q".repeat(255)),
    ];
    for (i, k) in accepted.iter().enumerate() {
        let r = srv.upload(&id, &batch(i), Some(k)).await;
        expect_json(&r, 201);
        let again = srv.upload(&id, &batch(i), Some(k)).await;
        expect_json(&again, 201);
        assert_eq!(
            again.header("idempotent-replayed"),
            Some("true"),
            "key {k:?}"
        );
    }
    let n = accepted.len();
    assert_eq!(srv.counts(&id).await["batches"], n);

    let rejected = [
        "k".repeat(256),
        format!("\"{}\"", "q".repeat(256)),
        "\"not closed".to_string(),
        "\"\"".to_string(),
        "two words".to_string(),
        "\"bad \\escape\"".to_string(),
        "\"trailing\" junk".to_string(),
    ];
    for k in &rejected {
        let r = srv.upload(&id, &batch(99), Some(k)).await;
        expect_problem_field(&r, 400, "invalid_header", "Idempotency-Key");
    }
    assert_eq!(
        srv.counts(&id).await["batches"],
        n,
        "a rejected key stores nothing"
    );
}

#[tokio::test]
async fn idempotency_keys_are_scoped_to_the_session() {
    let th = thesis();
    let srv = Server::start();
    let a = internal_session(&srv).await;
    let b = internal_session(&srv).await;
    let batch = joint_batch("current", &th.current, &labels(18));
    let ra = expect_json(&srv.upload(&a, &batch, Some("\"shared-key\"")).await, 201);
    let rb_resp = srv.upload(&b, &batch, Some("\"shared-key\"")).await;
    let rb = expect_json(&rb_resp, 201);
    assert_ne!(rb_resp.header("idempotent-replayed"), Some("true"));
    assert_ne!(ra["batch"], rb["batch"]);
    // Another body under the same key in a third session is no conflict.
    let c = internal_session(&srv).await;
    let small = json!({"frame": "current", "samples": [{"point": 0, "position": [1.0, 2.0, 3.0]}]});
    expect_json(&srv.upload(&c, &small, Some("\"shared-key\"")).await, 201);
    for (s, n) in [(&a, 18), (&b, 18), (&c, 1)] {
        let cnt = srv.counts(s).await;
        assert_eq!(
            (cnt["batches"].clone(), cnt["current"].clone()),
            (json!(1), json!(n)),
            "session {s}"
        );
    }
}

#[tokio::test]
async fn a_rejected_batch_does_not_consume_its_key() {
    let th = thesis();
    let srv = Server::start();
    let id = internal_session(&srv).await;
    let mut bad = joint_batch("current", &th.current, &labels(18));
    bad["samples"][3]["joints"] = json!([0.0, 0.0]);
    expect_invalid(
        &srv.upload(&id, &bad, Some("\"k1\"")).await,
        "samples[3].joints",
    );
    let good = joint_batch("current", &th.current, &labels(18));
    let r = srv.upload(&id, &good, Some("\"k1\"")).await;
    expect_json(&r, 201);
    assert_ne!(
        r.header("idempotent-replayed"),
        Some("true"),
        "the key was free"
    );
    assert_eq!(srv.counts(&id).await["current"], 18);
}

#[tokio::test]
async fn concurrent_retries_store_one_batch() {
    let th = thesis();
    let srv = Server::start();
    let id = internal_session(&srv).await;
    let batch = joint_batch("current", &th.current, &labels(18));
    let (r1, r2, r3, r4) = tokio::join!(
        srv.upload(&id, &batch, Some("\"race\"")),
        srv.upload(&id, &batch, Some("\"race\"")),
        srv.upload(&id, &batch, Some("\"race\"")),
        srv.upload(&id, &batch, Some("\"race\"")),
    );
    let all = [r1, r2, r3, r4];
    let bodies: Vec<Value> = all.iter().map(|r| expect_json(r, 201)).collect();
    assert!(
        bodies.iter().all(|b| b == &bodies[0]),
        "all retries get the first answer: {bodies:?}"
    );
    let replays = all
        .iter()
        .filter(|r| r.header("idempotent-replayed") == Some("true"))
        .count();
    assert_eq!(replays, 3, "exactly one request stored the batch");
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 1, "original": 0, "current": 18, "pairs": 18})
    );
}

/// `GET /v1/sessions/{id}` writes the stored robot, grid, estimate,
/// acceptance and replans into its answer without parsing them: the answer
/// must be exactly what the typed `SessionOut` makes of it, and agree with
/// the answer of the creation (written through the typed DTO).
#[tokio::test]
async fn get_session_is_the_typed_answer_with_stored_json_spliced_in() {
    let th = thesis();
    let srv = Server::start();
    let z = reference("zebra_zero.json");
    let created = expect_json(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"],
                    "label": "cell \"7\" \u{e9}", "acceptance": {"max_residual_rms": 0.5, "min_points": 4}}),
        )
        .await,
        201,
    );
    let id = created["id"].as_str().unwrap().to_string();
    let first = srv.get(&format!("/v1/sessions/{id}")).await;
    assert_eq!(first.content_type(), "application/json");
    assert_eq!(expect_json(&first, 200), created);
    let batch = joint_batch("current", &th.current, &labels(18));
    expect_json(&srv.upload(&id, &batch, None).await, 201);
    let est = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let q0 = z["joints_current"][0].clone();
    let replan = json!({"trajectory": {"dt": 0.01, "joints": [q0.clone(), q0]}});
    expect_json(
        &srv.post(&format!("/v1/sessions/{id}/replan"), &replan)
            .await,
        200,
    );
    let got = expect_json(&srv.get(&format!("/v1/sessions/{id}")).await, 200);
    let typed: recal::api::dto::SessionOut = serde_json::from_value(got.clone()).unwrap();
    assert_eq!(serde_json::to_value(&typed).unwrap(), got);
    assert_eq!(got["latest_estimate"], est);
    assert_eq!(got["replans"].as_array().unwrap().len(), 1);
    assert_eq!(got["measurements"]["batches"], json!(1));
    for k in [
        "id",
        "method",
        "label",
        "robot",
        "grid",
        "created_at",
        "acceptance",
    ] {
        assert_eq!(got[k], created[k], "{k}");
    }
}

/// The same for a camera session on an inline model with every optional
/// member and its poses in each form: the stored model and camera go into
/// `GET`'s answer as they are, and it is the creation's answer (written
/// through the typed `SessionOut`) byte for byte.
#[tokio::test]
async fn get_session_splices_an_inline_model_and_camera_as_typed() {
    let srv = Server::start();
    let robot = json!({"name": "two-link \"t\"", "convention": "modified", "joints": [
        {"type": "revolute", "a": 0.0, "alpha": 0.5, "d": 12.5, "limits": [-1.0, 1.0]},
        {"type": "prismatic", "a": 300.25, "alpha": -std::f64::consts::FRAC_PI_2,
         "theta": 0.1, "offset": 2.0}],
        "base": {"position": [1.0, 2.0, 3.0], "euler_zyz": [0.1, 0.2, 0.3]},
        "tool": {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 100], [0, 0, 0, 1]]}});
    let camera = json!({"focal_length": 6.0, "scale": [100.0, 100.5],
        "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}});
    let created = srv
        .post(
            "/v1/sessions",
            &json!({"robot": robot, "method": "camera", "camera": camera, "label": "c"}),
        )
        .await;
    let id = expect_json(&created, 201)["id"]
        .as_str()
        .unwrap()
        .to_string();
    let got = srv.get(&format!("/v1/sessions/{id}")).await;
    expect_json(&got, 200);
    assert_eq!(got.text, created.text);
    let typed: recal::api::dto::SessionOut = serde_json::from_str(&got.text).unwrap();
    assert_eq!(serde_json::to_string(&typed).unwrap(), got.text);
}
