//! End to end over HTTP: estimates an operator can trust (API.md "Added in
//! v1.1"): robust estimation with gross outliers, `exclude`, leave-one-out
//! `validation`, `weakest`, acceptance gates, replanning with a pinned
//! estimate and `force`, `position_sigma`, and advice. Every number is
//! checked against a computation written here from the same data (closed
//! form, nalgebra's eigen-decomposition and determinants). mm and rad.

mod common;

use common::*;
use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Vector3};
use recal::core::calib::points;
use recal::core::chain::zebra_zero;
use recal::core::pose::Pose;
use serde_json::{json, Value};

/// Joint vectors of the Zebra Zero well inside its reach.
fn joints(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| {
            let a = i as f64;
            vec![
                -0.6 + 1.2 * ((a * 0.618_034) % 1.0),
                0.2 + 0.6 * ((a * 0.414_214) % 1.0),
                -1.2 + 0.8 * ((a * 0.732_051) % 1.0),
                0.3 * ((a * 0.236_068) % 1.0),
                0.2 + 0.5 * ((a * 0.645_751) % 1.0),
                0.1,
            ]
        })
        .collect()
}

fn truth() -> Pose {
    Pose::from_euler_zyz([12.0, -7.5, 4.0], [0.05, 0.03, -0.04]).unwrap()
}

/// Small deterministic "noise" (mm) on the grid, well within 0.1 mm.
fn wiggle(i: usize) -> Vector3<f64> {
    let f = |k: f64| ((i as f64 + 1.0) * k).sin() * 0.05;
    Vector3::new(f(1.3), f(2.7), f(0.9))
}

fn v3(v: &Value) -> Vector3<f64> {
    let a = floats(v);
    Vector3::new(a[0], a[1], a[2])
}

fn pose_of(t: &Value) -> Pose {
    let m = rows(&t["matrix"]);
    Pose::new(
        Matrix3::from_fn(|i, j| m[i][j]),
        Vector3::new(m[0][3], m[1][3], m[2][3]),
    )
}

struct Scene {
    grid: Vec<Vector3<f64>>,
    current: Vec<Vector3<f64>>,
    joints: Vec<Vec<f64>>,
    outliers: Vec<i64>,
}

/// n grid points touched by the robot at E_b1; the labels in `bad` are
/// touched at a point 3 to 12 mm away from their grid point.
fn scene(n: usize, bad: &[i64]) -> Scene {
    let chain = zebra_zero();
    let t = truth();
    let q = joints(n);
    let current: Vec<Vector3<f64>> = q
        .iter()
        .map(|q| chain.forward(q).unwrap().translation)
        .collect();
    let grid = current
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut g = t.transform_point(c) + wiggle(i);
            if let Some(j) = bad.iter().position(|b| *b == i as i64) {
                let d = Vector3::new(1.0, -0.5 + j as f64 * 0.3, 0.7).normalize();
                g += d * (3.0 + 3.0 * j as f64);
            }
            g
        })
        .collect();
    Scene {
        grid,
        current,
        joints: q,
        outliers: bad.to_vec(),
    }
}

async fn session_with(srv: &Server, s: &Scene, acceptance: Option<Value>) -> String {
    let grid: Vec<[f64; 3]> = s.grid.iter().map(|g| [g.x, g.y, g.z]).collect();
    let mut body = json!({"robot": "zebra-zero", "method": "internal", "grid": grid});
    if let Some(a) = acceptance {
        body["acceptance"] = a;
    }
    let id = srv.create_session(&body).await;
    let samples: Vec<Value> = s
        .joints
        .iter()
        .enumerate()
        .map(|(i, q)| json!({"point": i, "joints": q}))
        .collect();
    expect_json(
        &srv.upload(&id, &json!({"frame": "current", "samples": samples}), None)
            .await,
        201,
    );
    id
}

fn closed_form_on(s: &Scene, idx: &[usize]) -> Pose {
    let o: Vec<_> = idx.iter().map(|&i| s.grid[i]).collect();
    let c: Vec<_> = idx.iter().map(|&i| s.current[i]).collect();
    points::closed_form(&o, &c).unwrap()
}

fn close(a: &Pose, b: &Pose, pos: f64, rot: f64) {
    let (dp, dr) = a.distance(b);
    assert!(
        dp < pos && dr < rot,
        "position {dp:e} mm, rotation {dr:e} rad"
    );
}

/// The labels of a robust estimate's outliers, in order.
fn outlier_points(r: &Value) -> Vec<i64> {
    r["outliers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["point"].as_i64().unwrap())
        .collect()
}

fn covariance_of(e: &Value) -> Matrix6<f64> {
    let c = rows(&e["covariance"]);
    Matrix6::from_fn(|i, j| c[i][j])
}

#[tokio::test]
async fn robust_estimate_names_the_outliers_and_equals_the_clean_fit() {
    let srv = Server::start();
    let s = scene(20, &[3, 8, 11, 17, 19]);
    let id = session_with(&srv, &s, None).await;
    let r = expect_json(
        &srv.estimate(&id, &json!({"estimator": "robust"})).await,
        200,
    );
    assert_eq!(r["estimator"], "robust");
    let outliers = outlier_points(&r);
    assert_eq!(outliers, s.outliers, "{}", r["outliers"]);
    let inliers: Vec<usize> = (0..20)
        .filter(|i| !s.outliers.contains(&(*i as i64)))
        .collect();
    assert_eq!(
        r["inliers"],
        json!(inliers),
        "the inliers are the other points"
    );
    assert_eq!(r["points"], r["inliers"]);
    let clean = closed_form_on(&s, &inliers);
    let got = pose_of(&r["transform"]);
    close(&got, &clean, 1e-6, 1e-9);
    // the cut the classification used, and the scale it came from
    let threshold = r["outlier_threshold"].as_f64().expect("outlier_threshold");
    let scale = r["outlier_scale"].as_f64().expect("outlier_scale");
    assert!(threshold > scale && scale > 0.0, "{threshold} {scale}");
    for o in r["outliers"].as_array().unwrap() {
        let k = o["point"].as_u64().unwrap() as usize;
        let res = (s.grid[k] - got.transform_point(&s.current[k])).norm();
        assert!((o["residual"].as_f64().unwrap() - res).abs() < 1e-6);
        assert!(res > threshold, "{res} {threshold}");
        assert!(o["reason"].as_str().unwrap().contains("threshold"));
    }
    // the same as excluding the outliers by hand from least squares
    let ex = expect_json(
        &srv.estimate(&id, &json!({"exclude": s.outliers})).await,
        200,
    );
    assert_eq!(ex["estimator"], "least-squares");
    assert!(ex.get("outliers").is_none());
    close(&pose_of(&ex["transform"]), &got, 1e-9, 1e-12);
    // least squares on everything is pulled away by millimetres
    let all = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let (dp, _) = pose_of(&all["transform"]).distance(&clean);
    assert!(dp > 0.1, "{dp}");

    // without outliers the robust estimate is the ordinary one
    let s0 = scene(12, &[]);
    let id0 = session_with(&srv, &s0, None).await;
    let r0 = expect_json(
        &srv.estimate(&id0, &json!({"estimator": "robust"})).await,
        200,
    );
    let o0 = expect_json(&srv.estimate(&id0, &json!({})).await, 200);
    assert_eq!(r0["outliers"], json!([]));
    assert_eq!(r0["transform"], o0["transform"]);

    // bad options
    expect_invalid(
        &srv.estimate(&id, &json!({"outlier_threshold": 1.0})).await,
        "outlier_threshold",
    );
    expect_invalid(
        &srv.estimate(
            &id,
            &json!({"estimator": "robust", "outlier_threshold": -1.0}),
        )
        .await,
        "outlier_threshold",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"exclude": [99]})).await,
        "exclude[0]",
    );
    // a given threshold is used
    let big = expect_json(
        &srv.estimate(
            &id,
            &json!({"estimator": "robust", "outlier_threshold": 100.0}),
        )
        .await,
        200,
    );
    assert_eq!(big["outliers"], json!([]));
    assert_eq!(big["outlier_threshold"], json!(100.0));
    assert!(big.get("outlier_scale").is_none());
}

/// With a joint noise model (`noise.joints_sigma`) every pair is judged in
/// σ of its own covariance `σ² J_p J_pᵀ`: the outliers are found, their
/// reasons give that Mahalanobis norm (checked here against a Jacobian of
/// the forward kinematics by central differences), and the transform is
/// the weighted fit without them.
#[tokio::test]
async fn robust_estimate_with_a_joint_noise_model_judges_each_pair_by_its_own_noise() {
    let srv = Server::start();
    let s = scene(20, &[2, 9, 14]);
    let id = session_with(&srv, &s, None).await;
    let sigma = 1e-3;
    let noise = json!({"joints_sigma": vec![sigma; 6]});
    let r = expect_json(
        &srv.estimate(&id, &json!({"estimator": "robust", "noise": noise}))
            .await,
        200,
    );
    let outliers = outlier_points(&r);
    assert_eq!(outliers, s.outliers, "{}", r["outliers"]);
    assert!(r.get("outlier_scale").is_none(), "{r}");
    assert!(r["outlier_threshold"].as_f64().unwrap() > 0.0);
    let ex = expect_json(
        &srv.estimate(&id, &json!({"noise": noise, "exclude": s.outliers}))
            .await,
        200,
    );
    assert_eq!(ex["estimator"], "weighted");
    assert_eq!(r["transform"], ex["transform"]);
    let got = pose_of(&r["transform"]);
    let chain = zebra_zero();
    for o in r["outliers"].as_array().unwrap() {
        let k = o["point"].as_u64().unwrap() as usize;
        // J_p by central differences, Σ = σ² J Jᵀ rotated into E_b
        let h = 1e-6;
        let mut jac = nalgebra::Matrix3x6::zeros();
        for j in 0..6 {
            let (mut up, mut down) = (s.joints[k].clone(), s.joints[k].clone());
            up[j] += h;
            down[j] -= h;
            let d = (chain.forward(&up).unwrap().translation
                - chain.forward(&down).unwrap().translation)
                / (2.0 * h);
            jac.set_column(j, &d);
        }
        let cov =
            got.rotation * (jac * jac.transpose() * (sigma * sigma)) * got.rotation.transpose();
        let res = s.grid[k] - got.transform_point(&s.current[k]);
        let z = res.dot(&(cov.try_inverse().unwrap() * res)).sqrt();
        let reason = o["reason"].as_str().unwrap();
        let said: f64 = reason
            .split(" is ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{reason}"));
        assert!(
            z > 5.0 && (said - z).abs() <= 0.05 + 1e-6 * z,
            "{said} {z}: {reason}"
        );
        assert!(reason.contains("σ of its own noise"), "{reason}");
    }
}

#[tokio::test]
async fn validation_and_weakest_agree_with_an_independent_computation() {
    let srv = Server::start();
    let s = scene(10, &[]);
    let id = session_with(&srv, &s, None).await;
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    // leave-one-out by the closed form on the other nine
    let mut errs = Vec::new();
    for k in 0..10 {
        let others: Vec<usize> = (0..10).filter(|&i| i != k).collect();
        let p = closed_form_on(&s, &others);
        errs.push((s.grid[k] - p.transform_point(&s.current[k])).norm());
    }
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / 10.0).sqrt();
    let v = &e["validation"];
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(rel(v["loo_rms"].as_f64().unwrap(), rms) < 1e-6, "{v} {rms}");
    let worst = (0..10)
        .max_by(|&a, &b| errs[a].total_cmp(&errs[b]))
        .unwrap();
    assert_eq!(v["worst_point"], json!(worst));
    assert!(rel(v["worst_error"].as_f64().unwrap(), errs[worst]) < 1e-6);
    // weakest: eigen-decomposition of the blocks of the answered covariance
    let c = covariance_of(&e);
    for (block, key, dir) in [(0, "position", "direction"), (3, "rotation", "axis")] {
        let b: Matrix3<f64> = c.fixed_view::<3, 3>(block, block).into_owned();
        let eig = SymmetricEigen::new(b);
        let k = eig.eigenvalues.imax();
        let want = eig.eigenvectors.column(k).into_owned();
        let got = v3(&e["weakest"][key][dir]);
        assert!((got.norm() - 1.0).abs() < 1e-9);
        assert!((got.dot(&want).abs() - 1.0).abs() < 1e-6, "{key}");
        let std = e["weakest"][key]["std"].as_f64().unwrap();
        assert!(rel(std, eig.eigenvalues[k].sqrt()) < 1e-6, "{key}");
        // no direction has a larger variance
        assert!(got.dot(&(b * got)) >= eig.eigenvalues.max() * (1.0 - 1e-9));
    }
    assert_eq!(e["accepted"], json!(true));
    assert_eq!(e["rejections"], json!([]));
}

#[tokio::test]
async fn acceptance_gates_replanning_with_pinning_and_force() {
    let srv = Server::start();
    let s = scene(16, &[2, 9]);
    let id = session_with(
        &srv,
        &s,
        Some(json!({"max_residual_rms": 0.5, "min_points": 10})),
    )
    .await;
    let session = srv.session(&id).await;
    assert_eq!(
        session["acceptance"],
        json!({"max_residual_rms": 0.5, "min_points": 10})
    );
    let robust = expect_json(
        &srv.estimate(&id, &json!({"estimator": "robust"})).await,
        200,
    );
    assert_eq!(robust["accepted"], json!(true), "{}", robust["rejections"]);
    let ls = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_eq!(ls["accepted"], json!(false));
    let rej = &ls["rejections"][0];
    assert_eq!(rej["criterion"], "max_residual_rms");
    assert_eq!(rej["limit"], json!(0.5));
    assert!((rej["value"].as_f64().unwrap() - ls["residual_rms"].as_f64().unwrap()).abs() < 1e-12);

    let planned: Vec<Vec<f64>> = (0..5)
        .map(|k| {
            let t = k as f64 * 0.01;
            vec![0.1 + t, 0.5 - t, -0.8 + t, 0.1, 0.4 + t, 0.1]
        })
        .collect();
    let path = format!("/v1/sessions/{id}/replan");
    let req = json!({"trajectory": {"dt": 0.01, "joints": planned}});
    // the latest estimate is not accepted
    expect_problem(&srv.post(&path, &req).await, 422, "estimate_not_accepted");
    // pinned: the accepted robust estimate is the one used
    let mut pinned = req.clone();
    pinned["estimate"] = robust["id"].clone();
    let r = expect_json(&srv.post(&path, &pinned).await, 200);
    assert_eq!(r["estimate"], robust["id"]);
    // position_sigma by G Σ Gᵀ written out here
    let cov = covariance_of(&robust);
    let p_hat = v3(&robust["transform"]["position"]);
    let chain = zebra_zero();
    let sig = floats(&r["position_sigma"]);
    assert_eq!(sig.len(), planned.len());
    let mut max: f64 = 0.0;
    for (k, q) in planned.iter().enumerate() {
        let x = chain.forward(q).unwrap().translation;
        let d = x - p_hat;
        let skew = Matrix3::new(0.0, -d.z, d.y, d.z, 0.0, -d.x, -d.y, d.x, 0.0);
        let mut g = nalgebra::Matrix3x6::zeros();
        g.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-skew));
        let want = (g * cov * g.transpose()).trace().sqrt();
        assert!(
            (sig[k] - want).abs() < 1e-6 * want,
            "{k}: {} {want}",
            sig[k]
        );
        max = max.max(want);
    }
    assert!((r["max_position_sigma"].as_f64().unwrap() - max).abs() < 1e-6 * max);
    // the replan answered with the robust T_bb1: tool points land on the plan
    let stored = expect_json(
        &srv.get(&format!(
            "/v1/sessions/{id}/replans/{}",
            r["id"].as_str().unwrap()
        ))
        .await,
        200,
    );
    assert_eq!(stored["position_sigma"], r["position_sigma"]);
    // forced: the not-accepted estimate is used
    let mut forced = req.clone();
    forced["force"] = json!(true);
    let f = expect_json(&srv.post(&path, &forced).await, 200);
    assert_eq!(f["estimate"], ls["id"]);
    // an estimate of another session is not found
    let other = session_with(&srv, &scene(8, &[]), None).await;
    let oe = expect_json(&srv.estimate(&other, &json!({})).await, 200);
    let mut foreign = req.clone();
    foreign["estimate"] = oe["id"].clone();
    expect_problem(&srv.post(&path, &foreign).await, 404, "not_found");
    foreign["estimate"] = json!("est_nope");
    expect_problem(&srv.post(&path, &foreign).await, 404, "not_found");
    // bad criteria are refused and store nothing
    let before = srv.session_count().await;
    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "internal", "acceptance": {"max_position_std": -1.0}}),
        )
        .await,
        "acceptance.max_position_std",
    );
    assert_eq!(srv.session_count().await, before);
}

#[tokio::test]
async fn advice_ranks_by_d_optimality_and_names_unreachable_candidates() {
    let srv = Server::start();
    let s = scene(6, &[]);
    let id = session_with(&srv, &s, None).await;
    let path = format!("/v1/sessions/{id}/advice");
    expect_problem(
        &srv.post(&path, &json!({"candidates": [[1.0, 2.0, 3.0]]}))
            .await,
        409,
        "no_estimate",
    );
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let est = pose_of(&e["transform"]);
    let chain = zebra_zero();
    let t = truth();
    let mut candidates: Vec<Vector3<f64>> = joints(14)[6..]
        .iter()
        .map(|q| t.transform_point(&chain.forward(q).unwrap().translation))
        .collect();
    candidates.insert(2, Vector3::new(5000.0, 0.0, 0.0));
    let body: Vec<[f64; 3]> = candidates.iter().map(|c| [c.x, c.y, c.z]).collect();
    let a = expect_json(
        &srv.post(&path, &json!({"candidates": body, "count": 3}))
            .await,
        200,
    );
    assert_eq!(a["unreachable"], json!([2]));
    let sugg = a["suggestions"].as_array().unwrap();
    assert_eq!(sugg.len(), 3);
    // JᵀJ of method 1 at the estimate, written out: J_i = [−I, [R̂ c_i]×]
    let info = |arm: &Vector3<f64>| {
        let s = Matrix3::new(0.0, -arm.z, arm.y, arm.z, 0.0, -arm.x, -arm.y, arm.x, 0.0);
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-Matrix3::identity()));
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&s);
        j.transpose() * j
    };
    let mut a0 = Matrix6::zeros();
    let mut ss = 0.0;
    for i in 0..6 {
        let rc = est.rotation * s.current[i];
        a0 += info(&rc);
        ss += (s.grid[i] - est.translation - rc).norm_squared();
    }
    let sigma2 = ss / (18.0 - 6.0);
    let best = (0..candidates.len())
        .filter(|&i| i != 2)
        .max_by(|&x, &y| {
            let dx = (a0 + info(&(candidates[x] - est.translation))).determinant();
            let dy = (a0 + info(&(candidates[y] - est.translation))).determinant();
            dx.total_cmp(&dy)
        })
        .unwrap();
    assert_eq!(sugg[0]["candidate"], json!(best));
    let inv = (a0 + info(&(candidates[best] - est.translation)))
        .try_inverse()
        .unwrap();
    let std = floats(&e["std"]["position"]);
    let std_r = floats(&e["std"]["rotation"]);
    for k in 0..3 {
        let p = floats(&sugg[0]["predicted_std"]["position"])[k];
        assert!((p - (sigma2 * inv[(k, k)]).sqrt()).abs() < 1e-9 * p.max(1e-12));
        for sg in sugg {
            assert!(floats(&sg["predicted_std"]["position"])[k] <= std[k] * (1.0 + 1e-12));
            assert!(floats(&sg["predicted_std"]["rotation"])[k] <= std_r[k] * (1.0 + 1e-12));
        }
    }
    expect_invalid(
        &srv.post(&path, &json!({"candidates": []})).await,
        "candidates",
    );
    expect_invalid(
        &srv.post(&path, &json!({"candidates": body, "count": 99}))
            .await,
        "count",
    );
}

/// Outliers that mask each other (4 of 10 pairs displaced by 1–5 mm at
/// 0.1 mm of noise, the session test's seeded scene 0): over HTTP too the
/// points that left the fit together say so, name the group (every member
/// among the outliers), and the estimate is the fit without the outliers.
#[tokio::test]
async fn outliers_that_left_as_a_group_say_so_over_http() {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};
    let t = Pose::from_euler_zyz([8.0, -4.0, 3.0], [0.3, -0.2, 0.1]).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut normal = || -> f64 { StandardNormal.sample(&mut rng) };
    let noise: Vec<Vector3<f64>> = (0..10)
        .map(|_| Vector3::new(normal(), normal(), normal()) * 0.1)
        .collect();
    let current: Vec<Vector3<f64>> = (0..10)
        .map(|_| {
            Vector3::new(
                rng.gen_range(100.0..500.0),
                rng.gen_range(-200.0..200.0),
                rng.gen_range(0.0..240.0),
            )
        })
        .collect();
    let bad = [1usize, 4, 6, 8];
    let grid: Vec<[f64; 3]> = current
        .iter()
        .zip(&noise)
        .enumerate()
        .map(|(i, (c, e))| {
            let mut p = t.transform_point(c) + e;
            if bad.contains(&i) {
                let d = Vector3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                );
                p += d.normalize() * rng.gen_range(1.0..5.0);
            }
            [p.x, p.y, p.z]
        })
        .collect();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": grid}))
        .await;
    let samples: Vec<Value> = current
        .iter()
        .enumerate()
        .map(|(i, c)| json!({"point": i, "position": [c.x, c.y, c.z]}))
        .collect();
    expect_json(
        &srv.upload(&id, &json!({"frame": "current", "samples": samples}), None)
            .await,
        201,
    );
    let r = expect_json(
        &srv.estimate(&id, &json!({"estimator": "robust"})).await,
        200,
    );
    let out = outlier_points(&r);
    let want: Vec<i64> = bad.iter().map(|&i| i as i64).collect();
    assert_eq!(out, want, "{}", r["outliers"]);
    let mut grouped = 0;
    for o in r["outliers"].as_array().unwrap() {
        let why = o["reason"].as_str().unwrap();
        let Some(rest) = why.strip_prefix("left the fit with points [") else {
            continue;
        };
        grouped += 1;
        let (list, rest) = rest.split_once(']').unwrap();
        let members: Vec<i64> = list.split(", ").map(|x| x.parse().unwrap()).collect();
        assert!(members.len() >= 2, "{why}");
        assert!(members.contains(&o["point"].as_i64().unwrap()), "{why}");
        assert!(members.iter().all(|m| out.contains(m)), "{why}");
        assert!(
            rest.contains("joint F-test") && rest.contains(" mm"),
            "{why}"
        );
    }
    assert!(
        grouped >= 2,
        "no outlier left as a group: {}",
        r["outliers"]
    );
    let x = expect_json(&srv.estimate(&id, &json!({"exclude": want})).await, 200);
    close(
        &pose_of(&r["transform"]),
        &pose_of(&x["transform"]),
        1e-9,
        1e-12,
    );
}

/// 18 grid points with touches whose readings carry Gaussian
/// joint noise of `sigma` rad (seeded), the touch of greatest reach (the
/// one whose joints move it most) instead 4σ off along its noisiest joint
/// direction: χ²₃ = 16 in its own covariance, within the noise of 18
/// touches, but far from the grid's mean per-axis noise. Returns the
/// scene and that touch's label.
fn joint_noise_scene(seed: u64, sigma: f64) -> (Scene, usize) {
    use rand::Rng;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let chain = zebra_zero();
    let t = truth();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // configurations over much of the arm's range, where the joints move
    // some points 3–4 times more along one axis than others
    let q: Vec<Vec<f64>> = (0..18)
        .map(|_| (0..6).map(|_| rng.gen_range(-1.2..1.2)).collect())
        .collect();
    let position_jacobian = |q: &[f64]| {
        let (_, j) = chain.forward_and_jacobian(q).unwrap();
        j.fixed_view::<3, 6>(0, 0).into_owned()
    };
    let reach = |q: &[f64]| position_jacobian(q).singular_values().max();
    let k = (0..q.len())
        .max_by(|&a, &b| reach(&q[a]).total_cmp(&reach(&q[b])))
        .unwrap();
    let read: Vec<Vec<f64>> = q
        .iter()
        .enumerate()
        .map(|(i, q)| {
            let dq: Vec<f64> = if i == k {
                let svd = position_jacobian(q).svd(false, true);
                let top = svd.singular_values.imax();
                let v_t = svd.v_t.unwrap();
                (0..6).map(|c| v_t[(top, c)] * 4.0 * sigma).collect()
            } else {
                (0..6)
                    .map(|_| {
                        let z: f64 = StandardNormal.sample(&mut rng);
                        z * sigma
                    })
                    .collect()
            };
            q.iter().zip(&dq).map(|(a, d)| a + d).collect()
        })
        .collect();
    let truth_points: Vec<Vector3<f64>> = q
        .iter()
        .map(|q| chain.forward(q).unwrap().translation)
        .collect();
    let scene = Scene {
        grid: truth_points.iter().map(|c| t.transform_point(c)).collect(),
        current: read
            .iter()
            .map(|q| chain.forward(q).unwrap().translation)
            .collect(),
        joints: read,
        outliers: Vec::new(),
    };
    (scene, k)
}

#[tokio::test]
async fn a_touch_noisy_through_its_joints_is_not_an_outlier() {
    use recal::core::calib::robust::{robust_fit, PointPairs, RobustOptions};
    let srv = Server::start();
    let mut one_sigma_flags = 0;
    for seed in 0..4 {
        let (s, k) = joint_noise_scene(seed, 1e-3);
        // one σ̂ for every touch (the classification of touches given as
        // positions) calls the noisy touch an outlier
        let fit = |idx: &[usize]| {
            let o: Vec<_> = idx.iter().map(|&i| s.grid[i]).collect();
            let c: Vec<_> = idx.iter().map(|&i| s.current[i]).collect();
            points::estimate(&o, &c, &points::Options::default()).map(|e| e.base_from_current)
        };
        let problem = PointPairs {
            original: &s.grid,
            current: &s.current,
            fit,
        };
        let plain = robust_fit(&problem, &RobustOptions::default()).unwrap();
        if plain.outliers.iter().any(|o| o.index == k) {
            one_sigma_flags += 1;
        }
        // the session, from the joint readings, keeps it
        let id = session_with(&srv, &s, None).await;
        let r = expect_json(
            &srv.estimate(&id, &json!({"estimator": "robust"})).await,
            200,
        );
        assert_eq!(r["outliers"], json!([]), "seed {seed}, touch {k}");
        let all: Vec<usize> = (0..18).collect();
        let ordinary = expect_json(&srv.estimate(&id, &json!({})).await, 200);
        close(
            &pose_of(&r["transform"]),
            &pose_of(&ordinary["transform"]),
            1e-9,
            1e-12,
        );
        close(
            &pose_of(&r["transform"]),
            &closed_form_on(&s, &all),
            1e-6,
            1e-9,
        );
    }
    assert!(one_sigma_flags >= 2, "{one_sigma_flags} of 4");
}

#[tokio::test]
async fn a_gross_outlier_among_joint_readings_is_named_with_its_noise_structure() {
    let srv = Server::start();
    let (mut s, _) = joint_noise_scene(9, 1e-3);
    let bad = [2usize, 7, 13];
    for (j, &i) in bad.iter().enumerate() {
        s.grid[i] += Vector3::new(0.3, -1.0, 0.5 + j as f64).normalize() * (20.0 + 5.0 * j as f64);
    }
    let id = session_with(&srv, &s, None).await;
    let r = expect_json(
        &srv.estimate(&id, &json!({"estimator": "robust"})).await,
        200,
    );
    assert_eq!(outlier_points(&r), vec![2, 7, 13], "{}", r["outliers"]);
    let inliers: Vec<usize> = (0..18).filter(|i| !bad.contains(i)).collect();
    close(
        &pose_of(&r["transform"]),
        &closed_form_on(&s, &inliers),
        1e-6,
        1e-9,
    );
    for o in r["outliers"].as_array().unwrap() {
        let reason = o["reason"].as_str().unwrap();
        assert!(reason.contains("joint readings"), "{reason}");
        assert!(reason.contains("log-likelihood ratio"), "{reason}");
    }
}
