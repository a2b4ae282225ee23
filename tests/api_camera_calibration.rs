//! End to end over HTTP: calibrating a fixed camera behind a flat port
//! from a robot holding a marker (API.md v1.2, method
//! `camera-calibration`), then measuring T_bb1 with the camera the answer
//! gives, verbatim, in a `camera` session; and a `camera` session with
//! two cameras. The images are simulated with the core's own projection
//! (`Camera::image`) through the built-in Zebra Zero's forward kinematics,
//! with seeded Gaussian noise. Every bad input is a 422 naming the field,
//! and nothing is stored. mm, rad, px.

mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use recal::core::calib::camera::{Camera, FlatPort, PinholeLens, RefractiveIndex};
use recal::core::chain::{zebra_zero, Chain};
use recal::core::pose::Pose;
use recal::core::rotation::exp_so3;
use serde_json::{json, Value};

const SIGMA_PX: f64 = 0.3;
const MATRIX: [[f64; 3]; 3] = [[900.0, 0.0, 640.0], [0.0, 900.0, 480.0], [0.0, 0.0, 1.0]];
const DISTORTION: [f64; 5] = [-0.12, 0.03, 0.0005, -0.0003, 0.0];

fn port_json() -> Value {
    json!({"type": "flat", "normal": [0.0, 0.0, 1.0], "distance": 20.0, "thickness": 10.0,
           "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}})
}

fn port() -> FlatPort {
    FlatPort::new(
        Vector3::z(),
        20.0,
        10.0,
        RefractiveIndex {
            inside: 1.0,
            glass: 1.49,
            outside: 1.333,
        },
    )
    .unwrap()
}

/// A camera at `eye` looking at `target` (E_b, mm), x roughly along `right`.
fn looking_at(eye: Vector3<f64>, target: Vector3<f64>, right: Vector3<f64>) -> Pose {
    let z = (target - eye).normalize();
    let x = (right - z * z.dot(&right)).normalize();
    let y = z.cross(&x);
    Pose::new(Matrix3::from_columns(&[x, y, z]), eye)
}

fn true_camera(base_from_camera: Pose) -> Camera {
    let lens = PinholeLens::from_matrix(&MATRIX, &DISTORTION).unwrap();
    Camera::with_lens(lens, Some(port()), base_from_camera).unwrap()
}

fn pose_json(p: &Pose) -> Value {
    json!({"position": p.position(), "quaternion": p.quaternion()})
}

/// Joint configurations of the Zebra Zero around one holding the marker
/// in front of the camera, the wrist turned (so the marker's offset is
/// observable).
fn configurations(rng: &mut rand_chacha::ChaCha8Rng, n: usize) -> Vec<Vec<f64>> {
    let centre = [0.1, 0.55, -0.5, 0.0, 0.3, 0.0];
    let spread = [0.35, 0.25, 0.3, 0.8, 0.5, 0.9];
    (0..n)
        .map(|_| {
            centre
                .iter()
                .zip(&spread)
                .map(|(c, s)| c + rng.gen_range(-s..*s))
                .collect()
        })
        .collect()
}

/// The camera fixed beside the Zebra Zero's workspace.
fn scene(chain: &Chain) -> Pose {
    let centre = chain
        .forward(&[0.1, 0.55, -0.5, 0.0, 0.3, 0.0])
        .unwrap()
        .translation;
    looking_at(
        centre + Vector3::new(650.0, 350.0, 250.0),
        centre,
        Vector3::new(-0.5, 1.0, 0.0),
    )
}

fn noisy(rng: &mut rand_chacha::ChaCha8Rng, uv: nalgebra::Vector2<f64>) -> [f64; 2] {
    let n = Normal::new(0.0, SIGMA_PX).unwrap();
    [uv.x + n.sample(rng), uv.y + n.sample(rng)]
}

/// Samples `{point, joints | tool_pose, image}` of the marker at `marker`
/// (tool frame) seen by `camera`; every third gives its tool pose instead
/// of joints.
fn calibration_samples(
    chain: &Chain,
    camera: &Camera,
    marker: Vector3<f64>,
    qs: &[Vec<f64>],
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<Value> {
    qs.iter()
        .enumerate()
        .map(|(k, q)| {
            let tool = chain.forward(q).unwrap();
            let uv = camera.image(&tool.transform_point(&marker)).unwrap();
            let mut s = json!({"point": k, "image": noisy(rng, uv)});
            if k % 3 == 2 {
                s["tool_pose"] = pose_json(&tool);
            } else {
                s["joints"] = json!(q);
            }
            s
        })
        .collect()
}

fn rotation_vector_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> Vector3<f64> {
    // δ with a = exp([δ]×) b
    let r = nalgebra::Rotation3::from_matrix_unchecked(a * b.transpose());
    r.scaled_axis()
}

#[tokio::test]
async fn a_camera_behind_a_port_is_calibrated_then_measures_t_bb1_as_answered() {
    let srv = Server::start();
    let chain = zebra_zero();
    let truth = scene(&chain);
    let camera = true_camera(truth);
    let marker = Vector3::new(12.0, -8.0, 45.0);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let qs = configurations(&mut rng, 40);
    let samples = calibration_samples(&chain, &camera, marker, &qs, &mut rng);

    // Created without a pose: started from the samples by PnP, then
    // refined with the marker.
    let id = srv
        .create_session(&json!({
            "robot": "zebra-zero", "method": "camera-calibration",
            "camera": {"model": "pinhole", "matrix": MATRIX, "distortion": DISTORTION,
                       "port": port_json(), "image_size": [1280, 960]},
            "marker": [0.0, 0.0, 40.0], "refine": ["pose", "marker"]}))
        .await;
    let r = srv
        .upload(&id, &json!({"frame": "original", "samples": samples}), None)
        .await;
    assert_eq!(expect_json(&r, 201)["pairs"], 40, "{}", r.text);
    let e = expect_json(
        &srv.estimate(&id, &json!({"noise": {"image_sigma": SIGMA_PX}}))
            .await,
        200,
    );
    let names: Vec<&str> = e["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "camera.pose.position.x",
            "camera.pose.position.y",
            "camera.pose.position.z",
            "camera.pose.rotation.x",
            "camera.pose.rotation.y",
            "camera.pose.rotation.z",
            "marker.x",
            "marker.y",
            "marker.z"
        ]
    );
    let std = floats(&e["std"]);
    let cov = rows(&e["covariance"]);
    assert_eq!(cov.len(), 9);
    for i in 0..9 {
        assert!(((cov[i][i]).sqrt() - std[i]).abs() <= 1e-9 * std[i].max(1e-12));
    }
    let got_pose = &e["camera"]["pose"];
    let p = floats(&got_pose["position"]);
    let q = floats(&got_pose["quaternion"]);
    let fitted = Pose::from_quaternion([p[0], p[1], p[2]], [q[0], q[1], q[2], q[3]]).unwrap();
    let dp = fitted.translation - truth.translation;
    let dr = rotation_vector_between(&fitted.rotation, &truth.rotation);
    let dm = Vector3::from_iterator(floats(&e["marker"])) - marker;
    eprintln!(
        "camera-calibration: position error {:?} mm (std {:?}), rotation error {:?} rad (std {:?}), marker error {:?} mm (std {:?}), rms {} px, p {}",
        dp.as_slice(),
        &std[0..3],
        dr.as_slice(),
        &std[3..6],
        dm.as_slice(),
        &std[6..9],
        e["residual_rms"],
        e["model_check"]["p_value"]
    );
    for k in 0..3 {
        assert!(
            dp[k].abs() < 4.0 * std[k],
            "position {k}: {} against std {}",
            dp[k],
            std[k]
        );
        assert!(
            dr[k].abs() < 4.0 * std[3 + k],
            "rotation {k}: {} against std {}",
            dr[k],
            std[3 + k]
        );
        assert!(
            dm[k].abs() < 4.0 * std[6 + k],
            "marker {k}: {} against std {}",
            dm[k],
            std[6 + k]
        );
    }
    // the std are on the scale of what this geometry gives (not zero, not
    // meaningless)
    assert!(std[0..3].iter().all(|s| *s > 1e-4 && *s < 5.0), "{std:?}");
    let rms = e["residual_rms"].as_f64().unwrap();
    assert!((0.5 * SIGMA_PX..2.0 * SIGMA_PX).contains(&rms), "{rms}");
    assert_eq!(e["residuals"].as_array().unwrap().len(), 40);
    assert_eq!(e["residual_cameras"], json!(vec![0; 40]));
    assert_eq!(e["started_from_samples"], json!([0]));
    let check = &e["model_check"];
    assert_eq!(check["dof"], 80 - 9);
    assert!(check["p_value"].as_f64().unwrap() > 0.001, "{check}");
    assert_eq!(e["accepted"], true, "{e}");
    assert!(e["condition_number"].as_f64().unwrap() >= 1.0);
    assert!(e["validation"]["loo_rms"].as_f64().unwrap() > 0.0);
    // the camera object is complete: model, matrix, distortion, port,
    // image size as given
    assert_eq!(e["camera"]["model"], "pinhole");
    assert_eq!(e["camera"]["image_size"], json!([1280.0, 960.0]));
    assert_eq!(e["camera"]["port"]["distance"], 20.0);

    // read back and listed
    let est_id = e["id"].as_str().unwrap();
    let back = srv
        .get(&format!("/v1/sessions/{id}/estimates/{est_id}"))
        .await;
    assert_eq!(expect_json(&back, 200), e);
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    let item = &list["estimates"][0];
    assert_eq!(item["id"], est_id, "{list}");
    assert_eq!(item["method"], "camera-calibration");
    assert_eq!(item["camera"], e["camera"]);
    // no T_bb1: replans and exports refuse it
    let r = srv
        .post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"estimate": est_id, "trajectory": {"dt": 0.1, "joints": [[0.0, 0.5, -0.5, 0.0, 0.0, 0.0]]}}),
        )
        .await;
    expect_problem(&r, 422, "not_a_transform");

    // measuring with the answer's camera, verbatim
    let t_bb1 = Pose::new(
        exp_so3(&Vector3::new(0.01, -0.02, 0.03)),
        Vector3::new(15.0, -10.0, 5.0),
    );
    let cam_id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "camera", "camera": e["camera"]}))
        .await;
    let current: Vec<Value> = configurations(&mut rng, 20)
        .iter()
        .enumerate()
        .map(|(k, q)| {
            let p = t_bb1.transform_point(&chain.forward(q).unwrap().translation);
            json!({"point": k, "joints": q, "image": noisy(&mut rng, camera.image(&p).unwrap())})
        })
        .collect();
    let r = srv
        .upload(
            &cam_id,
            &json!({"frame": "current", "samples": current}),
            None,
        )
        .await;
    expect_json(&r, 201);
    let t = expect_json(&srv.estimate(&cam_id, &json!({})).await, 200);
    let tp = floats(&t["transform"]["position"]);
    let err = (Vector3::new(tp[0], tp[1], tp[2]) - t_bb1.translation).norm();
    eprintln!(
        "T_bb1 with the calibrated camera: position error {err:.3} mm, std {}",
        t["std"]["position"]
    );
    assert!(err < 3.0, "T_bb1 off by {err} mm: {t}");
}

#[tokio::test]
async fn several_cameras_are_calibrated_together_and_a_camera_session_fits_all_views() {
    let srv = Server::start();
    let chain = zebra_zero();
    let first = scene(&chain);
    let centre = chain
        .forward(&[0.1, 0.55, -0.5, 0.0, 0.3, 0.0])
        .unwrap()
        .translation;
    let second = looking_at(
        centre + Vector3::new(500.0, -550.0, 200.0),
        centre,
        Vector3::new(1.0, 0.5, 0.0),
    );
    let cams = [true_camera(first), true_camera(second)];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let qs = configurations(&mut rng, 30);
    let mut samples = Vec::new();
    for (k, q) in qs.iter().enumerate() {
        let tool = chain.forward(q).unwrap();
        for (i, c) in cams.iter().enumerate() {
            let uv = c.image(&tool.translation).unwrap();
            samples
                .push(json!({"point": k, "joints": q, "image": noisy(&mut rng, uv), "camera": i}));
        }
    }
    let rough = |p: &Pose| {
        let off = Pose::new(
            exp_so3(&Vector3::new(0.02, -0.01, 0.015)),
            Vector3::new(20.0, -15.0, 10.0),
        );
        pose_json(&off.compose(p))
    };
    let id = srv
        .create_session(&json!({
            "robot": "zebra-zero", "method": "camera-calibration",
            "cameras": [
                {"model": "pinhole", "matrix": MATRIX, "distortion": DISTORTION, "port": port_json(), "pose": rough(&first)},
                {"model": "pinhole", "matrix": MATRIX, "distortion": DISTORTION, "port": port_json(), "pose": rough(&second)}]}))
        .await;
    let s = srv.session(&id).await;
    assert_eq!(s["cameras"].as_array().unwrap().len(), 2, "{s}");
    expect_json(
        &srv.upload(&id, &json!({"frame": "original", "samples": samples}), None)
            .await,
        201,
    );
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert!(e.get("camera").is_none());
    assert_eq!(e["parameters"][6], "cameras[1].pose.position.x");
    assert_eq!(e["residual_cameras"].as_array().unwrap().len(), 60);
    let std = floats(&e["std"]);
    for (i, truth) in [first, second].iter().enumerate() {
        let p = floats(&e["cameras"][i]["pose"]["position"]);
        for k in 0..3 {
            let d = p[k] - truth.translation[k];
            assert!(
                d.abs() < 4.0 * std[6 * i + k],
                "camera {i} axis {k}: {d} mm, std {}",
                std[6 * i + k]
            );
        }
    }

    // a camera session with both cameras: one sample per view
    let t_bb1 = Pose::new(
        exp_so3(&Vector3::new(-0.015, 0.01, 0.02)),
        Vector3::new(-8.0, 12.0, 4.0),
    );
    let cam_id = srv
        .create_session(
            &json!({"robot": "zebra-zero", "method": "camera", "cameras": e["cameras"]}),
        )
        .await;
    let mut current = Vec::new();
    for (k, q) in configurations(&mut rng, 12).iter().enumerate() {
        let p = t_bb1.transform_point(&chain.forward(q).unwrap().translation);
        for (i, c) in cams.iter().enumerate() {
            current.push(json!({"point": k, "joints": q, "image": noisy(&mut rng, c.image(&p).unwrap()), "camera": i}));
        }
    }
    let r = srv
        .upload(
            &cam_id,
            &json!({"frame": "current", "samples": current}),
            None,
        )
        .await;
    expect_json(&r, 201);
    let t = expect_json(
        &srv.estimate(&cam_id, &json!({"noise": {"image_sigma": SIGMA_PX}}))
            .await,
        200,
    );
    assert_eq!(t["residuals"].as_array().unwrap().len(), 24, "{t}");
    let rc: Vec<i64> = t["residual_cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(rc.iter().filter(|c| **c == 1).count(), 12, "{t}");
    assert_eq!(t["model_check"]["dof"], 48 - 6, "{t}");
    let tp = floats(&t["transform"]["position"]);
    let err = (Vector3::new(tp[0], tp[1], tp[2]) - t_bb1.translation).norm();
    eprintln!("T_bb1 from two cameras: position error {err:.3} mm");
    assert!(err < 3.0, "{t}");
    // what takes one camera is refused by name
    for (req, field) in [
        (json!({"camera_estimator": "depth"}), "camera_estimator"),
        (json!({"estimator": "robust"}), "estimator"),
        (
            json!({"noise": {"image_sigma": SIGMA_PX, "joints_sigma": 0.001}}),
            "noise.joints_sigma",
        ),
    ] {
        let r = srv.estimate(&cam_id, &req).await;
        let p = expect_invalid(&r, field);
        assert!(
            p["detail"].as_str().unwrap().contains("several cameras"),
            "{p}"
        );
    }
    // a view of a camera the session does not have
    let r = srv
        .upload(
            &cam_id,
            &json!({"frame": "current", "samples": [{"point": 99, "joints": [0.0, 0.5, -0.5, 0.0, 0.0, 0.0], "image": [600.0, 400.0], "camera": 2}]}),
            None,
        )
        .await;
    expect_invalid(&r, "samples[0].camera");
}

#[tokio::test]
async fn bad_calibration_inputs_are_refused_naming_the_field_and_nothing_is_stored() {
    let srv = Server::start();
    let camera = json!({"model": "pinhole", "matrix": MATRIX, "image_size": [1280, 960]});
    let before = srv.session_count().await;
    // no pose, and the pose is not refined
    let r = srv
        .post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera-calibration", "camera": camera, "refine": ["matrix"]}),
        )
        .await;
    let p = expect_invalid(&r, "camera.pose");
    assert!(p["detail"].as_str().unwrap().contains("refine"), "{p}");
    let r = srv
        .post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera-calibration", "camera": camera, "refine": ["pose", "lens"]}),
        )
        .await;
    expect_invalid(&r, "refine[1]");
    let r = srv
        .post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "camera-calibration", "camera": camera, "refine": ["port"]}),
        )
        .await;
    expect_invalid(&r, "refine[0]");
    let r = srv
        .post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "internal", "marker": [0, 0, 1]}),
        )
        .await;
    expect_invalid(&r, "marker");
    // a camera without a pose is for camera-calibration sessions only
    for method in ["camera", "internal"] {
        let r = srv
            .post(
                "/v1/sessions",
                &json!({"robot": "zebra-zero", "method": method, "camera": camera}),
            )
            .await;
        expect_invalid(&r, "camera.pose");
        let r = srv
            .post(
                "/v1/sessions",
                &json!({"robot": "zebra-zero", "method": method, "cameras": [camera]}),
            )
            .await;
        if method == "camera" {
            expect_invalid(&r, "cameras[0].pose");
        } else {
            expect_invalid(&r, "cameras");
        }
    }
    assert_eq!(srv.session_count().await, before);

    let id = srv
        .create_session(
            &json!({"robot": "zebra-zero", "method": "camera-calibration", "camera": camera}),
        )
        .await;
    let q = [0.0, 0.5, -0.5, 0.0, 0.0, 0.0];
    for (sample, field) in [
        (
            json!({"point": 0, "joints": q, "image": [600.0, 400.0], "camera": 1}),
            "samples[0].camera",
        ),
        (
            json!({"point": 0, "joints": q, "image": [1300.0, 400.0]}),
            "samples[0].image",
        ),
        (json!({"point": 0, "joints": q}), "samples[0].image"),
        (
            json!({"point": 0, "image": [600.0, 400.0]}),
            "samples[0].joints",
        ),
        (
            json!({"point": 0, "joints": q, "image": [600.0, 400.0],
                "tool_pose": {"position": [0, 0, 0]}}),
            "samples[0].tool_pose",
        ),
        (
            json!({"point": 0, "image": [600.0, 400.0],
                "tool_pose": {"position": [0, 0, 0], "quaternion": [0, 0, 0, 0]}}),
            "samples[0].tool_pose.quaternion",
        ),
    ] {
        let r = srv
            .upload(
                &id,
                &json!({"frame": "original", "samples": [sample]}),
                None,
            )
            .await;
        expect_invalid(&r, field);
    }
    let r = srv
        .upload(
            &id,
            &json!({"frame": "current", "samples": [{"point": 0, "joints": q, "image": [600.0, 400.0]}]}),
            None,
        )
        .await;
    expect_invalid(&r, "frame");
    assert_eq!(srv.counts(&id).await["batches"], 0);

    // too few samples for the pose and the noise estimate
    let r = srv
        .upload(
            &id,
            &json!({"frame": "original", "samples": [
                {"point": 0, "joints": q, "image": [600.0, 400.0]},
                {"point": 1, "joints": [0.1, 0.5, -0.5, 0.0, 0.0, 0.0], "image": [650.0, 420.0]},
                {"point": 2, "joints": [0.0, 0.6, -0.5, 0.0, 0.0, 0.0], "image": [610.0, 480.0]}]}),
            None,
        )
        .await;
    expect_json(&r, 201);
    let r = srv.estimate(&id, &json!({})).await;
    let p = expect_problem(&r, 422, "degenerate_points");
    assert!(p["detail"].as_str().unwrap().contains("samples"), "{p}");
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    assert_eq!(list["estimates"], json!([]), "{list}");
    // options of T_bb1 estimators
    let r = srv
        .estimate(&id, &json!({"noise": {"joints_sigma": 0.001}}))
        .await;
    expect_invalid(&r, "noise.joints_sigma");
}

#[tokio::test]
async fn refinements_the_data_cannot_observe_are_degenerate_with_the_reason() {
    let srv = Server::start();
    let chain = zebra_zero();
    let truth = scene(&chain);
    let camera = true_camera(truth);
    let centre = chain
        .forward(&[0.1, 0.55, -0.5, 0.0, 0.3, 0.0])
        .unwrap()
        .translation;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let session = |refine: Value| {
        json!({"robot": "zebra-zero", "method": "camera-calibration", "refine": refine,
               "camera": {"model": "pinhole", "matrix": MATRIX, "distortion": DISTORTION,
                          "port": port_json(), "pose": pose_json(&truth)}})
    };
    // the tool translated in 3-D, never rotated: the marker is not observed
    let rotation = Matrix3::identity();
    let samples: Vec<Value> = (0..25)
        .map(|k| {
            let p = centre
                + Vector3::new(
                    rng.gen_range(-80.0..80.0),
                    rng.gen_range(-80.0..80.0),
                    rng.gen_range(-80.0..80.0),
                );
            let tool = Pose::new(rotation, p);
            let uv = camera.image(&p).unwrap();
            json!({"point": k, "tool_pose": pose_json(&tool), "image": noisy(&mut rng, uv)})
        })
        .collect();
    let id = srv
        .create_session(&session(json!(["pose", "marker"])))
        .await;
    expect_json(
        &srv.upload(&id, &json!({"frame": "original", "samples": samples}), None)
            .await,
        201,
    );
    let p = expect_problem(
        &srv.estimate(&id, &json!({})).await,
        422,
        "degenerate_points",
    );
    assert!(
        p["detail"].as_str().unwrap().contains("never rotated"),
        "{p}"
    );
    // the same data fit the pose alone
    let id = srv.create_session(&session(json!(["pose"]))).await;
    expect_json(
        &srv.upload(&id, &json!({"frame": "original", "samples": samples}), None)
            .await,
        201,
    );
    expect_json(&srv.estimate(&id, &json!({})).await, 200);

    // the marker in one plane: the matrix is not observed with the pose
    let samples: Vec<Value> = (0..25)
        .map(|k| {
            let p = centre + Vector3::new(rng.gen_range(-80.0..80.0), rng.gen_range(-80.0..80.0), 0.0);
            let uv = camera.image(&p).unwrap();
            json!({"point": k, "tool_pose": pose_json(&Pose::new(rotation, p)), "image": noisy(&mut rng, uv)})
        })
        .collect();
    let id = srv
        .create_session(&session(json!(["pose", "matrix"])))
        .await;
    expect_json(
        &srv.upload(&id, &json!({"frame": "original", "samples": samples}), None)
            .await,
        201,
    );
    let p = expect_problem(
        &srv.estimate(&id, &json!({})).await,
        422,
        "degenerate_points",
    );
    assert!(p["detail"].as_str().unwrap().contains("coplanar"), "{p}");
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    assert_eq!(list["estimates"], json!([]));
}

#[tokio::test]
async fn the_lens_and_the_port_are_calibrated_with_the_pose_from_a_rough_start() {
    let srv = Server::start();
    let chain = zebra_zero();
    let truth = scene(&chain);
    let camera = true_camera(truth);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
    let qs = configurations(&mut rng, 80);
    let samples = calibration_samples(&chain, &camera, Vector3::zeros(), &qs, &mut rng);
    // the data sheet's lens and window, a few percent off
    let id = srv
        .create_session(&json!({
            "robot": "zebra-zero", "method": "camera-calibration",
            "camera": {"model": "pinhole", "matrix": [[870.0, 0.0, 650.0], [0.0, 930.0, 470.0], [0.0, 0.0, 1.0]],
                       "distortion": [-0.1, 0.0, 0.0, 0.0, 0.0],
                       "port": {"type": "flat", "normal": [0.0, 0.0, 1.0], "distance": 25.0, "thickness": 10.0,
                                "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}}},
            "refine": ["pose", "matrix", "distortion", "port"]}))
        .await;
    expect_json(
        &srv.upload(&id, &json!({"frame": "original", "samples": samples}), None)
            .await,
        201,
    );
    let r = srv
        .estimate(&id, &json!({"noise": {"image_sigma": SIGMA_PX}}))
        .await;
    let e = expect_json(&r, 200);
    let names: Vec<String> = e["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    let std = floats(&e["std"]);
    let at = |n: &str| names.iter().position(|m| m == n).unwrap();
    let m = rows(&e["camera"]["matrix"]);
    let got = [
        ("camera.matrix.fx", m[0][0], MATRIX[0][0]),
        ("camera.matrix.fy", m[1][1], MATRIX[1][1]),
        ("camera.matrix.cx", m[0][2], MATRIX[0][2]),
        ("camera.matrix.cy", m[1][2], MATRIX[1][2]),
        (
            "camera.port.distance",
            e["camera"]["port"]["distance"].as_f64().unwrap(),
            20.0,
        ),
        (
            "camera.pose.position.x",
            floats(&e["camera"]["pose"]["position"])[0],
            truth.translation.x,
        ),
    ];
    for (n, v, want) in got {
        let s = std[at(n)];
        eprintln!("{n}: {v} (truth {want}, std {s})");
        assert!(
            (v - want).abs() < 4.0 * s,
            "{n}: {v} against {want}, std {s}"
        );
    }
    assert!(
        e["model_check"]["p_value"].as_f64().unwrap() > 0.001,
        "{}",
        e["model_check"]
    );
    // the focal lengths are determined to a few percent by this workspace;
    // the port's distance trades against the camera's position along its
    // axis (a marker workspace of ±150 mm seen from ~0.8 m), and its std
    // says so rather than the fit inventing a value
    assert!(std[at("camera.matrix.fx")] < 0.03 * MATRIX[0][0], "{std:?}");
    assert!(
        std[at("camera.port.distance")] > std[at("camera.matrix.fx")],
        "{std:?}"
    );
}
