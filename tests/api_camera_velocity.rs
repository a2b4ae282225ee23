//! End to end over HTTP: camera sessions (method 2, SPEC §5) against the
//! OpenCV reference of `../shared/reference/pnp.json` and the thesis
//! variant with known depths, the method-1 cross-check, camera input
//! errors; velocity sessions (method 3, SPEC §6) on the thesis grid and the
//! thesis' one-point example. Lengths in mm, angles in rad, image points
//! in px.

#![allow(clippy::needless_range_loop)] // matrix index arithmetic reads better

mod common;

use common::*;
use serde_json::{json, Value};

/// Unit quaternion `[w, x, y, z]` (normalised here) to a rotation matrix.
fn quat_m3(q: &[f64]) -> M3 {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// `exp([w]×)` by Rodrigues' formula.
fn exp_so3(w: &[f64; 3]) -> M3 {
    let th = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let k = [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]];
    let k2 = mat3_mul(&k, &k);
    let (a, b) = if th < 1e-8 {
        (1.0 - th * th / 6.0, 0.5 - th * th / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / (th * th))
    };
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = if i == j { 1.0 } else { 0.0 } + a * k[i][j] + b * k2[i][j];
        }
    }
    r
}

/// A rigid transform `p_b = t + R p_b1`.
#[derive(Clone, Copy, Debug)]
struct Rigid {
    r: M3,
    t: [f64; 3],
}

impl Rigid {
    /// From `quaternion` (or `matrix` when there is no quaternion).
    fn of_pose(pose: &Value) -> Rigid {
        if pose.get("quaternion").is_none() {
            return Rigid::of_matrix(pose);
        }
        Rigid {
            r: quat_m3(&floats(&pose["quaternion"])),
            t: floats(&pose["position"]).try_into().unwrap(),
        }
    }

    fn of_matrix(pose: &Value) -> Rigid {
        let m = rows(&pose["matrix"]);
        Rigid {
            r: m3_of(&pose["matrix"]),
            t: [m[0][3], m[1][3], m[2][3]],
        }
    }

    fn map(&self, p: &[f64]) -> [f64; 3] {
        let rp = apply(&self.r, p);
        [self.t[0] + rp[0], self.t[1] + rp[1], self.t[2] + rp[2]]
    }
}

/// Pinhole projection as projection.json writes it:
/// `p_c = R_cb (p_b − p_bc)`, `[u, v] = f/z_c diag(a1, a2) [x_c, y_c] + pp`;
/// the image point and the depth `z_c`.
fn project(camera: &Value, p_b: &[f64]) -> ([f64; 2], f64) {
    let pose = Rigid::of_pose(&camera["pose"]);
    let d = [p_b[0] - pose.t[0], p_b[1] - pose.t[1], p_b[2] - pose.t[2]];
    let pc = apply(&transpose(&pose.r), &d);
    let f = camera["focal_length"].as_f64().unwrap();
    let s = floats(&camera["scale"]);
    let pp = floats(&camera["principal_point"]);
    (
        [
            f / pc[2] * s[0] * pc[0] + pp[0],
            f / pc[2] * s[1] * pc[1] + pp[1],
        ],
        pc[2],
    )
}

/// Checks an estimated transform against a truth (position distance and
/// rotation angle).
fn assert_transform(what: &str, t: &Value, truth: &Rigid, pos_tol: f64, rot_tol: f64) {
    let est = Rigid::of_matrix(t);
    let dp = dist(&est.t, &truth.t);
    let dr = angle_between(&est.r, &truth.r);
    assert!(
        dp <= pos_tol && dr <= rot_tol,
        "{what}: {dp:e} mm, {dr:e} rad from the truth (allowed {pos_tol:e} mm, {rot_tol:e} rad): {t}"
    );
    // The response's forms of the rotation agree.
    let from_q = quat_m3(&floats(&t["quaternion"]));
    assert!(
        angle_between(&from_q, &est.r) < 1e-12,
        "{what}: quaternion vs matrix"
    );
    assert!(
        angle_between(&zyz(&floats(&t["euler_zyz"])), &est.r) < 1e-12,
        "{what}: euler_zyz vs matrix"
    );
}

// ---------------------------------------------------------------- data

fn pnp_case(k: usize) -> Value {
    reference("pnp.json")["cases"][k].clone()
}

/// Current-frame samples with `position` and `image` (and `depth`).
fn camera_batch(points: &[Vec<f64>], image: &[Vec<f64>], depth: Option<&[f64]>) -> Value {
    let samples: Vec<Value> = points
        .iter()
        .zip(image)
        .enumerate()
        .map(|(i, (p, im))| {
            let mut s = json!({"point": i, "position": p, "image": im});
            if let Some(d) = depth {
                s["depth"] = json!(d[i]);
            }
            s
        })
        .collect();
    json!({"frame": "current", "samples": samples})
}

async fn camera_session(srv: &Server, camera: &Value) -> String {
    srv.create_session(&json!({"robot": "zebra-zero", "method": "camera", "camera": camera}))
        .await
}

fn all_labels(n: usize) -> Vec<i64> {
    (0..n as i64).collect()
}

/// Tool positions (mm) of joint vectors, by the service's forward
/// kinematics (checked against independent references in api_robots).
async fn fk_positions(srv: &Server, joints: &Value) -> Vec<[f64; 3]> {
    let r = expect_json(
        &srv.post(
            "/v1/kinematics/forward",
            &json!({"robot": "zebra-zero", "joints": joints}),
        )
        .await,
        200,
    );
    r["poses"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| floats(&p["position"]).try_into().unwrap())
        .collect()
}

// ---------------------------------------------------------------- camera

#[test]
fn the_projection_helper_matches_the_reference() {
    // The test's own projection against OpenCV's projectPoints, so that the
    // image points computed below mean what they should.
    let r = reference("projection.json");
    let cam = &r["camera"];
    for (k, p) in rows(&r["points"]).iter().enumerate() {
        let (uv, z) = project(cam, p);
        assert_close(
            &format!("projection {k}"),
            &uv,
            &floats(&r["image"][k]),
            1e-6,
        );
        assert!(
            (z - r["depth"][k].as_f64().unwrap()).abs() < 1e-6,
            "depth {k}"
        );
    }
}

#[tokio::test]
async fn noise_free_pnp_recovers_the_truth() {
    let case = pnp_case(0);
    assert_eq!(case["image_noise_sigma_px"], 0.0);
    let truth = Rigid::of_pose(&case["truth"]);
    let points = rows(&case["current_points"]);
    let image = rows(&case["image"]);
    let srv = Server::start();
    let id = camera_session(&srv, &case["camera"]).await;
    let s = srv.session(&id).await;
    assert_eq!(s["method"], "camera");
    assert!(s["camera"].is_object(), "the session keeps its camera: {s}");
    let r = expect_json(
        &srv.upload(&id, &camera_batch(&points, &image, None), None)
            .await,
        201,
    );
    assert_eq!(r["accepted"], points.len());
    assert_eq!(
        r["pairs"],
        points.len(),
        "camera: current samples with an image"
    );

    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_eq!(e["method"], "camera");
    assert_eq!(e["points_used"], points.len());
    assert_transform("pnp-0", &e["transform"], &truth, 1e-6, 1e-9);
    let res = floats(&e["residuals"]);
    assert_eq!(
        res.len(),
        points.len(),
        "one reprojection residual per point"
    );
    assert!(
        res.iter().all(|r| *r >= 0.0 && *r < 1e-6),
        "residuals (px) {res:?}"
    );
    assert!(e["residual_rms"].as_f64().unwrap() < 1e-6);
    let cam = &e["camera"];
    assert_eq!(cam["estimator"], "reprojection");
    assert!(cam["coplanar"].is_boolean(), "camera.coplanar: {cam}");
    assert!(cam["ambiguous"].is_boolean(), "camera.ambiguous: {cam}");
    assert!(
        cam.get("internal").is_none(),
        "no pairs, no method-1 check: {cam}"
    );
    assert_eq!(e["converged"], true);

    // The residuals are reprojection errors: recompute them from the
    // answer with the test's own projection.
    let est = Rigid::of_matrix(&e["transform"]);
    for (k, p) in points.iter().enumerate() {
        let (uv, z) = project(&case["camera"], &est.map(p));
        assert!(z > 0.0);
        assert_close(&format!("reprojection {k}"), &uv, &image[k], 1e-6);
    }
    assert_eq!(srv.session(&id).await["latest_estimate"], e);
}

#[tokio::test]
async fn noisy_pnp_is_no_worse_than_opencv() {
    let case = pnp_case(1);
    assert!(case["image_noise_sigma_px"].as_f64().unwrap() > 0.0);
    let truth = Rigid::of_pose(&case["truth"]);
    let opencv = Rigid::of_pose(&case["opencv_estimate"]);
    let points = rows(&case["current_points"]);
    let image = rows(&case["image"]);
    let srv = Server::start();
    let id = camera_session(&srv, &case["camera"]).await;
    expect_json(
        &srv.upload(&id, &camera_batch(&points, &image, None), None)
            .await,
        201,
    );
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let est = Rigid::of_matrix(&e["transform"]);
    let (dp, dr) = (dist(&est.t, &truth.t), angle_between(&est.r, &truth.r));
    let (dp_cv, dr_cv) = (
        dist(&opencv.t, &truth.t),
        angle_between(&opencv.r, &truth.r),
    );
    let sse = |x: &Rigid| -> f64 {
        points
            .iter()
            .zip(&image)
            .map(|(p, im)| {
                let (uv, _) = project(&case["camera"], &x.map(p));
                (uv[0] - im[0]).powi(2) + (uv[1] - im[1]).powi(2)
            })
            .sum()
    };
    // Both minimise the same reprojection error, and the service's
    // optimum is at least as good as OpenCV's (whose iteration stops a
    // hair earlier: its sum of squares is ~4e-10 px² higher here). Hence
    // "no farther than OpenCV" holds up to that stopping slack: 1e-5
    // relative, i.e. ~2e-5 mm and ~3e-8 rad on this case.
    let (sse_est, sse_cv) = (sse(&est), sse(&opencv));
    assert!(
        sse_est <= sse_cv * (1.0 + 1e-12),
        "the service's reprojection SSE {sse_est} px² exceeds OpenCV's {sse_cv} px²"
    );
    assert!(
        sse_est < sse(&truth),
        "noisy data: the optimum fits better than the truth"
    );
    assert!(
        dp <= dp_cv * (1.0 + 1e-5) && dr <= dr_cv * (1.0 + 1e-5),
        "pnp-1: {dp} mm / {dr} rad from the truth, OpenCV {dp_cv} mm / {dr_cv} rad"
    );
    assert!(
        dist(&est.t, &opencv.t) < 1e-4 && angle_between(&est.r, &opencv.r) < 1e-7,
        "the service and OpenCV find the same optimum"
    );
    let rms = e["residual_rms"].as_f64().unwrap();
    let rms_here = (sse_est / points.len() as f64).sqrt();
    assert!(
        (rms - rms_here).abs() <= 1e-9 * rms_here,
        "residual_rms {rms} px, reprojection RMS recomputed {rms_here} px"
    );
    let sigma = case["image_noise_sigma_px"].as_f64().unwrap();
    assert!(
        rms > 0.1 * sigma && rms < 3.0 * sigma,
        "RMS {rms} px with noise σ = {sigma} px"
    );
    let std_p = floats(&e["std"]["position"]);
    assert!(
        std_p.iter().all(|s| *s > 0.0 && s.is_finite()),
        "noisy data have a spread: {std_p:?}"
    );
}

#[tokio::test]
async fn thesis_depth_variant_recovers_the_truth() {
    let case = pnp_case(0);
    let truth = Rigid::of_pose(&case["truth"]);
    let points = rows(&case["current_points"]);
    let image = rows(&case["image"]);
    let depth: Vec<f64> = points
        .iter()
        .map(|p| project(&case["camera"], &truth.map(p)).1)
        .collect();
    assert!(depth.iter().all(|d| *d > 0.0));
    let srv = Server::start();
    let id = camera_session(&srv, &case["camera"]).await;
    expect_json(
        &srv.upload(&id, &camera_batch(&points, &image, Some(&depth)), None)
            .await,
        201,
    );
    let e = expect_json(
        &srv.estimate(&id, &json!({"camera_estimator": "depth"}))
            .await,
        200,
    );
    assert_eq!(e["camera"]["estimator"], "depth");
    assert_transform("depth variant", &e["transform"], &truth, 1e-6, 1e-9);
    // Its weighted fit needs the points' own noise besides the image's.
    let w = expect_json(
        &srv.estimate(
            &id,
            &json!({"camera_estimator": "depth", "noise": {"image_sigma": 0.5, "position_sigma": 0.2}}),
        )
        .await,
        200,
    );
    assert_eq!(w["estimator"], "weighted");
    assert_eq!(w["camera"]["estimator"], "depth");
    assert_transform(
        "weighted depth variant",
        &w["transform"],
        &truth,
        1e-6,
        1e-9,
    );
    expect_invalid(
        &srv.estimate(
            &id,
            &json!({"camera_estimator": "depth", "noise": {"image_sigma": 0.5}}),
        )
        .await,
        "noise.joints_sigma",
    );

    // Without depths the variant says which point lacks one.
    let id2 = camera_session(&srv, &case["camera"]).await;
    expect_json(
        &srv.upload(&id2, &camera_batch(&points, &image, None), None)
            .await,
        201,
    );
    expect_invalid(
        &srv.estimate(&id2, &json!({"camera_estimator": "depth"}))
            .await,
        "camera_estimator",
    );
    // An internal session takes no camera estimator.
    let id3 = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    expect_invalid(
        &srv.estimate(&id3, &json!({"camera_estimator": "depth"}))
            .await,
        "camera_estimator",
    );
}

#[tokio::test]
async fn camera_session_with_joint_readings_reports_the_internal_check() {
    let z = reference("zebra_zero.json");
    let camera = z["camera"].clone();
    let srv = Server::start();
    // The true points in E_b are where the robot at E_b touches the grid.
    let original = fk_positions(&srv, &z["joints_original"]).await;
    let current = fk_positions(&srv, &z["joints_current"]).await;
    let truth = Rigid {
        r: zyz(&floats(&z["truth"]["euler_zyz"])),
        t: floats(&z["truth"]["position"]).try_into().unwrap(),
    };
    for (o, c) in original.iter().zip(&current) {
        assert!(dist(o, &truth.map(c)) < 1e-6, "thesis data inconsistent");
    }
    let id = camera_session(&srv, &camera).await;
    let n = original.len();
    expect_json(
        &srv.upload(
            &id,
            &joint_batch("original", &z["joints_original"], &all_labels(n)),
            None,
        )
        .await,
        201,
    );
    let samples: Vec<Value> = (0..n)
        .map(|i| {
            let (uv, z_c) = project(&camera, &original[i]);
            assert!(z_c > 0.0);
            json!({"point": i, "joints": z["joints_current"][i], "image": uv})
        })
        .collect();
    let r = expect_json(
        &srv.upload(&id, &json!({"frame": "current", "samples": samples}), None)
            .await,
        201,
    );
    assert_eq!(r["pairs"], n);
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_transform("camera, thesis grid", &e["transform"], &truth, 1e-6, 1e-9);
    let internal = &e["camera"]["internal"];
    assert!(internal.is_object(), "camera.internal: {}", e["camera"]);
    assert_eq!(internal["points_used"], n);
    assert_transform(
        "camera.internal",
        &internal["transform"],
        &truth,
        1e-6,
        1e-9,
    );
    let dp = internal["disagreement"]["position"].as_f64().unwrap();
    let dr = internal["disagreement"]["rotation"].as_f64().unwrap();
    assert!(dp < 1e-6 && dr < 1e-9, "disagreement {dp} mm, {dr} rad");
    assert!(internal["residual_rms"].as_f64().unwrap() < 1e-6);
}

/// A camera session whose points in E_b1 are read by joints: with
/// `joints_sigma` in the noise model the weighted estimate's covariance is
/// the bound of the image and joint noise together, `(Σ G_iᵀ C_i⁻¹ G_i)⁻¹`
/// with `C_i = σ² I + σ_q² (∂m/∂q)(∂m/∂q)ᵀ`, computed here by central
/// differences of the service's forward kinematics and this file's
/// projection; and the robust estimator judges each image point in σ of
/// that noise.
#[tokio::test]
async fn a_camera_noise_model_carries_the_joint_noise_into_the_image() {
    use nalgebra::{DMatrix, Matrix2, Matrix6, SMatrix, Vector2};
    let z = reference("zebra_zero.json");
    let camera = z["camera"].clone();
    let srv = Server::start();
    let original = fk_positions(&srv, &z["joints_original"]).await;
    let n = original.len();
    // readings a little off the true joints, images a little off the truth
    let joints: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            floats(&z["joints_current"][i])
                .iter()
                .enumerate()
                .map(|(j, q)| q + 1.5e-3 * ((7 * i + 3 * j) as f64).sin())
                .collect()
        })
        .collect();
    let image: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            let (uv, _) = project(&camera, &original[i]);
            let a = 2.3 * i as f64;
            [uv[0] + 0.4 * a.sin(), uv[1] + 0.4 * a.cos()]
        })
        .collect();
    let upload = |image: &[[f64; 2]]| {
        let samples: Vec<Value> = (0..n)
            .map(|i| json!({"point": i, "joints": joints[i], "image": image[i]}))
            .collect();
        json!({"frame": "current", "samples": samples})
    };
    let id = camera_session(&srv, &camera).await;
    expect_json(&srv.upload(&id, &upload(&image), None).await, 201);
    let (sq, si) = (0.002, 0.5);
    let noise = json!({"joints_sigma": sq, "image_sigma": si});
    let e = expect_json(
        &srv.estimate(&id, &json!({"estimator": "weighted", "noise": noise}))
            .await,
        200,
    );
    assert_eq!(e["estimator"], "weighted");
    let pose = Rigid::of_matrix(&e["transform"]);
    // ∂c/∂q by the service's forward kinematics, ± h on each joint
    let h = 1e-6;
    let dof = joints[0].len();
    let mut probes = Vec::new();
    for q in &joints {
        probes.push(q.clone());
        for j in 0..dof {
            for s in [h, -h] {
                let mut p = q.clone();
                p[j] += s;
                probes.push(p);
            }
        }
    }
    let fk = fk_positions(&srv, &json!(probes)).await;
    let image_of = |r: &M3, t: &[f64; 3], c: &[f64; 3]| {
        let p = apply(r, c);
        let (uv, _) = project(&camera, &[p[0] + t[0], p[1] + t[1], p[2] + t[2]]);
        Vector2::new(uv[0], uv[1])
    };
    let mut info = Matrix6::zeros();
    for i in 0..n {
        let at = |k: usize| fk[i * (1 + 2 * dof) + k];
        let c = at(0);
        let mut dm_dq = DMatrix::zeros(2, dof);
        for j in 0..dof {
            let d = (image_of(&pose.r, &pose.t, &at(1 + 2 * j))
                - image_of(&pose.r, &pose.t, &at(2 + 2 * j)))
                / (2.0 * h);
            dm_dq.set_column(j, &d);
        }
        let cov = Matrix2::identity() * si * si
            + (&dm_dq * dm_dq.transpose()).fixed_view::<2, 2>(0, 0) * (sq * sq);
        let mut g = SMatrix::<f64, 2, 6>::zeros();
        for k in 0..6 {
            let moved = |s: f64| {
                let (mut r, mut t) = (pose.r, pose.t);
                if k < 3 {
                    t[k] += s;
                } else {
                    let mut w = [0.0; 3];
                    w[k - 3] = s;
                    r = mat3_mul(&exp_so3(&w), &pose.r);
                }
                image_of(&r, &t, &c)
            };
            g.set_column(k, &((moved(h) - moved(-h)) / (2.0 * h)));
        }
        info += g.transpose() * cov.try_inverse().unwrap() * g;
    }
    let want = info.try_inverse().unwrap();
    let got = Matrix6::from_fn(|r, c| rows(&e["covariance"])[r][c]);
    let rel = (got - want).norm() / want.norm();
    assert!(rel < 1e-6, "covariance off by {rel:e} (relative)");
    // the image noise alone claims a smaller covariance
    let e0 = expect_json(
        &srv.estimate(
            &id,
            &json!({"estimator": "weighted", "noise": {"image_sigma": si}}),
        )
        .await,
        200,
    );
    let trace = |v: &Value| (0..6).map(|k| rows(&v["covariance"])[k][k]).sum::<f64>();
    assert!(trace(&e) > 1.2 * trace(&e0), "{} {}", trace(&e), trace(&e0));

    // two images 40 px off: found, each in σ of its own noise
    let mut bad = image.clone();
    for &i in &[4, 11] {
        bad[i][0] += 40.0;
        bad[i][1] -= 10.0;
    }
    let id2 = camera_session(&srv, &camera).await;
    expect_json(&srv.upload(&id2, &upload(&bad), None).await, 201);
    let r = expect_json(
        &srv.estimate(&id2, &json!({"estimator": "robust", "noise": noise}))
            .await,
        200,
    );
    let found: Vec<i64> = r["outliers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["point"].as_i64().unwrap())
        .collect();
    assert_eq!(found, vec![4, 11], "{}", r["outliers"]);
    for o in r["outliers"].as_array().unwrap() {
        let why = o["reason"].as_str().unwrap();
        assert!(
            why.contains("σ of its own noise") && why.contains(" px"),
            "{why}"
        );
    }
    let x = expect_json(
        &srv.estimate(
            &id2,
            &json!({"estimator": "weighted", "noise": noise, "exclude": [4, 11]}),
        )
        .await,
        200,
    );
    let (a, b) = (
        Rigid::of_matrix(&r["transform"]),
        Rigid::of_matrix(&x["transform"]),
    );
    assert!(dist(&a.t, &b.t) < 1e-6 && angle_between(&a.r, &b.r) < 1e-9);
}

#[tokio::test]
async fn camera_input_errors() {
    let z = reference("zebra_zero.json");
    let camera = z["camera"].clone();
    let srv = Server::start();

    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera"}),
        )
        .await,
        "camera",
    );
    let mut zero_q = camera.clone();
    zero_q["pose"]["quaternion"] = json!([0.0, 0.0, 0.0, 0.0]);
    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera", "camera": zero_q}),
        )
        .await,
        "camera.pose.quaternion",
    );
    for f in [0.0, -6.0] {
        let mut bad = camera.clone();
        bad["focal_length"] = json!(f);
        expect_invalid(
            &srv.post(
                "/v1/sessions",
                &json!({"robot": "zebra-zero", "method": "camera", "camera": bad}),
            )
            .await,
            "camera.focal_length",
        );
    }
    let mut bad_scale = camera.clone();
    bad_scale["scale"] = json!([100.0, 0.0]);
    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera", "camera": bad_scale}),
        )
        .await,
        "camera.scale[1]",
    );
    assert_eq!(srv.session_count().await, 0, "nothing was created");

    // An image point in an internal session.
    let internal = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    let b = json!({"frame": "current", "samples": [{"point": 0, "position": [1.0, 2.0, 3.0], "image": [1.0, 2.0]}]});
    expect_invalid(&srv.upload(&internal, &b, None).await, "samples[0].image");

    // An image with neither joints nor position.
    let id = camera_session(&srv, &camera).await;
    let b = json!({"frame": "current", "samples": [
        {"point": 0, "position": [200.0, 0.0, 300.0], "image": [1.0, 2.0]},
        {"point": 1, "image": [3.0, 4.0]}]});
    expect_invalid(&srv.upload(&id, &b, None).await, "samples[1]");
    // A depth must be positive, and comes with an image.
    let b = json!({"frame": "current", "samples": [{"point": 0, "position": [200.0, 0.0, 300.0], "image": [1.0, 2.0], "depth": -5.0}]});
    expect_invalid(&srv.upload(&id, &b, None).await, "samples[0].depth");
    let b = json!({"frame": "current", "samples": [{"point": 0, "position": [200.0, 0.0, 300.0], "depth": 900.0}]});
    expect_invalid(&srv.upload(&id, &b, None).await, "samples[0].depth");
    assert_eq!(
        srv.counts(&id).await["batches"],
        0,
        "rejected batches store nothing"
    );

    // Fewer than 4 image points.
    let case = pnp_case(0);
    let points = rows(&case["current_points"]);
    let image = rows(&case["image"]);
    expect_json(
        &srv.upload(&id, &camera_batch(&points[..3], &image[..3], None), None)
            .await,
        201,
    );
    expect_problem(
        &srv.estimate(&id, &json!({})).await,
        422,
        "degenerate_points",
    );
    assert_eq!(srv.session(&id).await["latest_estimate"], Value::Null);
}

#[tokio::test]
async fn points_behind_the_camera_are_refused_not_a_5xx() {
    let case = pnp_case(0);
    let points = rows(&case["current_points"]);
    let image = rows(&case["image"]);
    let srv = Server::start();

    // A start that puts the points behind the camera.
    let id = camera_session(&srv, &case["camera"]).await;
    expect_json(
        &srv.upload(&id, &camera_batch(&points, &image, None), None)
            .await,
        201,
    );
    let behind = json!({"position": [3000.0, 0.0, 0.0], "quaternion": [1.0, 0.0, 0.0, 0.0]});
    let p = expect_invalid(
        &srv.estimate(&id, &json!({"initial": behind})).await,
        "initial",
    );
    assert!(
        p["detail"].as_str().unwrap().contains("behind the camera"),
        "{p}"
    );

    // The camera turned to look away from the robot (its optical axis
    // along +x of E_b): near the truth the points are behind it. Any answer
    // is a 4xx, or a 200 whose transform puts every point in front of the
    // camera and reproduces the images (the service finds the pose turned
    // by π about the axis, 2350 mm out, which is such an answer).
    let mut away = case["camera"].clone();
    // z_c = +x_b, x_c = −y_b, y_c = −z_b.
    away["pose"] = json!({"position": [1200.0, 0.0, 280.0],
                          "matrix": [[0.0, 0.0, 1.0, 1200.0], [-1.0, 0.0, 0.0, 0.0],
                                     [0.0, -1.0, 0.0, 280.0], [0.0, 0.0, 0.0, 1.0]]});
    let id = camera_session(&srv, &away).await;
    expect_json(
        &srv.upload(&id, &camera_batch(&points, &image, None), None)
            .await,
        201,
    );
    let r = srv.estimate(&id, &json!({})).await;
    assert!(r.status < 500);
    if r.status == 200 {
        let e = r.json();
        let est = Rigid::of_matrix(&e["transform"]);
        for (k, p) in points.iter().enumerate() {
            let (uv, z) = project(&away, &est.map(p));
            assert!(z > 0.0, "point {k} behind the camera at the answer: {e}");
            let d = dist(&uv, &image[k]);
            assert!(
                d <= 10.0 * e["residual_rms"].as_f64().unwrap() + 1e-6,
                "point {k} reprojects {d} px off"
            );
        }
    } else {
        assert!((400..500).contains(&r.status), "{} {}", r.status, r.text);
        assert!(r.content_type().starts_with("application/problem+json"));
    }
    // The depth variant with the away camera: depths put the lifted
    // points in front of it, so method 1 answers; and a sample seen
    // behind the camera cannot be given (depth must be > 0).
    let id = camera_session(&srv, &away).await;
    let neg = json!({"frame": "current", "samples": [{"point": 0, "position": points[0], "image": image[0], "depth": 0.0}]});
    expect_invalid(&srv.upload(&id, &neg, None).await, "samples[0].depth");
}

// ---------------------------------------------------------------- velocity

struct Thesis {
    grid: Value,
    current: Value,
    truth: Rigid,
}

fn thesis() -> Thesis {
    let z = reference("zebra_zero.json");
    Thesis {
        grid: z["grid"].clone(),
        current: z["joints_current"].clone(),
        truth: Rigid {
            r: zyz(&floats(&z["truth"]["euler_zyz"])),
            t: floats(&z["truth"]["position"]).try_into().unwrap(),
        },
    }
}

async fn grid_session(srv: &Server, method: &str, th: &Thesis) -> String {
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": method, "grid": th.grid}))
        .await;
    let r = expect_json(
        &srv.upload(
            &id,
            &joint_batch("current", &th.current, &all_labels(18)),
            None,
        )
        .await,
        201,
    );
    assert_eq!(r["pairs"], 18);
    id
}

/// Integrates ṗ = v, Ṙ = [ω]× R from (0, I), exactly per step.
fn integrate(vel: &Value) -> Rigid {
    let h = vel["dt"].as_f64().unwrap();
    let lin = rows(&vel["linear"]);
    let ang = rows(&vel["angular"]);
    assert_eq!(lin.len(), ang.len());
    let mut p = [0.0; 3];
    let mut r: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for (v, w) in lin.iter().zip(&ang) {
        for i in 0..3 {
            p[i] += v[i] * h;
        }
        r = mat3_mul(&exp_so3(&[w[0] * h, w[1] * h, w[2] * h]), &r);
    }
    Rigid { r, t: p }
}

#[tokio::test]
async fn velocity_session_on_the_thesis_grid() {
    let th = thesis();
    let srv = Server::start();
    let vid = grid_session(&srv, "velocity", &th).await;
    let iid = grid_session(&srv, "internal", &th).await;

    let e = expect_json(&srv.estimate(&vid, &json!({})).await, 200);
    assert_eq!(e["method"], "velocity");
    assert_eq!(e["points_used"], 18);
    assert_eq!(e["converged"], true);
    assert_transform("velocity", &e["transform"], &th.truth, 1e-6, 1e-9);

    let i = expect_json(&srv.estimate(&iid, &json!({})).await, 200);
    assert_transform("internal", &i["transform"], &th.truth, 1e-6, 1e-9);
    let (ve, ie) = (
        Rigid::of_matrix(&e["transform"]),
        Rigid::of_matrix(&i["transform"]),
    );
    assert!(
        dist(&ve.t, &ie.t) < 1e-6 && angle_between(&ve.r, &ie.r) < 1e-9,
        "velocity and internal estimates differ: {} vs {}",
        e["transform"],
        i["transform"]
    );

    let v = &e["velocity"];
    for k in [
        "dt",
        "linear",
        "angular",
        "horizon",
        "steps",
        "alpha",
        "final_error",
        "underdetermined",
    ] {
        assert!(v.get(k).is_some(), "velocity.{k} missing: {v}");
    }
    let m = v["steps"].as_u64().unwrap() as usize;
    assert_eq!(rows(&v["linear"]).len(), m);
    assert_eq!(rows(&v["angular"]).len(), m);
    let h = v["dt"].as_f64().unwrap();
    assert!((h * m as f64 - v["horizon"].as_f64().unwrap()).abs() < 1e-12);
    assert_eq!(v["underdetermined"], false);
    assert!(v["final_error"].as_f64().unwrap() < 1e-6);

    // The transform is what the velocities integrate to.
    let integ = integrate(v);
    let dp = dist(&integ.t, &ve.t);
    let dr = angle_between(&integ.r, &ve.r);
    assert!(
        dp < 1e-6 && dr < 1e-9,
        "integrated profile is {dp} mm / {dr} rad off the transform"
    );

    // Residuals ~0, one per point.
    let res = floats(&e["residuals"]);
    assert_eq!(res.len(), 18);
    assert!(res.iter().all(|r| *r < 1e-6), "{res:?}");
}

/// The thesis' one-point velocity example does not determine T_bb1: the
/// service refuses it as it refuses too few points for the other methods
/// (API.md v1.1). The minimum-norm pure translation it integrates to stays
/// covered by the core test `thesis_one_point_example_is_a_pure_translation`.
#[tokio::test]
async fn velocity_one_point_example_is_refused_as_degenerate() {
    let z = reference("zebra_zero.json");
    let ex = &z["velocity_example"];
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "velocity"}))
        .await;
    let o = floats(&ex["original"]);
    let c = floats(&ex["current"]);
    expect_json(
        &srv.upload(
            &id,
            &position_batch("original", std::slice::from_ref(&o)),
            None,
        )
        .await,
        201,
    );
    let r = expect_json(
        &srv.upload(
            &id,
            &position_batch("current", std::slice::from_ref(&c)),
            None,
        )
        .await,
        201,
    );
    assert_eq!(r["pairs"], 1);
    let alpha = ex["alpha"].as_f64().unwrap();
    let r = srv
        .estimate(&id, &json!({"velocity": {"alpha": alpha}}))
        .await;
    let p = expect_problem(&r, 422, "degenerate_points");
    assert!(p["detail"].as_str().unwrap().contains("at least 3"), "{p}");
    assert!(srv.session(&id).await["latest_estimate"].is_null());
}

#[tokio::test]
async fn velocity_options_are_reported_and_checked() {
    let th = thesis();
    let srv = Server::start();
    let id = grid_session(&srv, "velocity", &th).await;
    let e = expect_json(
        &srv.estimate(&id, &json!({"velocity": {"steps": 20, "alpha": 0.75}}))
            .await,
        200,
    );
    let v = &e["velocity"];
    assert_eq!(v["steps"], 20);
    assert_eq!(v["alpha"], 0.75);
    assert_eq!(rows(&v["linear"]).len(), 20);
    assert_eq!(rows(&v["angular"]).len(), 20);
    assert!((v["dt"].as_f64().unwrap() * 20.0 - v["horizon"].as_f64().unwrap()).abs() < 1e-12);
    assert_transform(
        "steps 20, alpha 0.75",
        &e["transform"],
        &th.truth,
        1e-6,
        1e-9,
    );
    let integ = integrate(v);
    let t = Rigid::of_matrix(&e["transform"]);
    assert!(dist(&integ.t, &t.t) < 1e-6 && angle_between(&integ.r, &t.r) < 1e-9);

    let before = srv.session(&id).await["latest_estimate"].clone();
    expect_invalid(
        &srv.estimate(&id, &json!({"velocity": {"steps": 0}})).await,
        "velocity.steps",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"velocity": {"alpha": 2.0}}))
            .await,
        "velocity.alpha",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"velocity": {"alpha": 0.0}}))
            .await,
        "velocity.alpha",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"velocity": {"horizon": -1.0}}))
            .await,
        "velocity.horizon",
    );
    assert_eq!(
        srv.session(&id).await["latest_estimate"],
        before,
        "a refused estimate stores nothing"
    );
    // Velocity options in an internal session.
    let iid = grid_session(&srv, "internal", &th).await;
    expect_invalid(
        &srv.estimate(&iid, &json!({"velocity": {"steps": 20}}))
            .await,
        "velocity",
    );
}
