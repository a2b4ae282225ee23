//! The model check over HTTP (API.md v1.2 "Model check"): an estimate made
//! with a noise model says whether its residuals are that noise, and when
//! they are not, which structure they show; the acceptance criterion
//! `min_model_p` (0.001 by default) turns that into the verdict.
//!
//! The two cases on a simulated cell, with exact image points and
//! a declared image noise of 0.1 px: a lens with k1 = −0.21 given to
//! method 2 as the thesis' model, and the same lens behind a 10 mm flat
//! port in water given as the thesis' model. Both must come back not
//! accepted, naming the cause; a camera modelled as it is, with noise as
//! declared, must stay accepted. Units: mm, px.

mod common;

use common::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde_json::{json, Value};

/// The camera of the cell: OpenCV pinhole, 800 px focal length, looking
/// along +z of E_b from the origin.
fn lens(distortion: &[f64], port: bool) -> Value {
    let mut c = json!({"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]],
                       "distortion": distortion, "pose": {"position": [0.0, 0.0, 0.0]}});
    if port {
        c["port"] = json!({"type": "flat", "distance": 15.0, "thickness": 10.0,
                           "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}});
    }
    c
}

/// The thesis' model of the same camera without distortion or port.
fn thesis() -> Value {
    json!({"focal_length": 8.0, "scale": [100.0, 100.0], "principal_point": [640.0, 480.0],
           "pose": {"position": [0.0, 0.0, 0.0]}})
}

/// T_bb1 of the scene: p_b = t + R p_b1 (R about z by 0.2 rad).
const T: [f64; 3] = [40.0, -25.0, 30.0];
const ANGLE: f64 = 0.2;

fn to_current(p: [f64; 3]) -> [f64; 3] {
    // p_b1 = Rᵀ (p_b − t)
    let (s, c) = ANGLE.sin_cos();
    let d = [p[0] - T[0], p[1] - T[1], p[2] - T[2]];
    [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]
}

/// 24 points filling the image to 0.6 of its half-diagonal, in E_b.
fn points_in_base() -> Vec<[f64; 3]> {
    let mut out = Vec::new();
    for (i, z) in [900.0, 1150.0, 1400.0].into_iter().enumerate() {
        for k in 0..8 {
            let a = k as f64 * std::f64::consts::TAU / 8.0 + i as f64 * 0.3;
            let r = 0.5 * z * (0.4 + 0.2 * (k % 3) as f64);
            out.push([r * a.cos(), 0.75 * r * a.sin(), z]);
        }
    }
    out
}

/// A camera session on `camera` whose samples are the points (in E_b1) and
/// their images through `truth`, with Gaussian noise of `noise` px.
async fn session(srv: &Server, camera: &Value, truth: &Value, noise: f64, seed: u64) -> String {
    let pts = points_in_base();
    let r = srv
        .post(
            "/v1/cameras/project",
            &json!({"camera": truth, "points": pts}),
        )
        .await;
    let image = rows(&expect_json(&r, 200)["image"]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, noise.max(1e-300)).unwrap();
    let samples: Vec<Value> = pts
        .iter()
        .zip(&image)
        .enumerate()
        .map(|(i, (p, m))| {
            let (du, dv) = if noise > 0.0 {
                (normal.sample(&mut rng), normal.sample(&mut rng))
            } else {
                (0.0, 0.0)
            };
            json!({"point": i, "position": to_current(*p), "image": [m[0] + du, m[1] + dv]})
        })
        .collect();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "camera", "camera": camera}))
        .await;
    let r = srv
        .upload(&id, &json!({"frame": "current", "samples": samples}), None)
        .await;
    expect_json(&r, 201);
    id
}

async fn estimate(srv: &Server, id: &str) -> Value {
    let r = srv
        .estimate(id, &json!({"noise": {"image_sigma": 0.1}}))
        .await;
    expect_json(&r, 200)
}

fn rejection<'a>(e: &'a Value, criterion: &str) -> Option<&'a Value> {
    e["rejections"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["criterion"] == criterion)
}

#[tokio::test]
async fn a_distorting_lens_given_as_the_thesis_model_is_not_accepted_and_named_radial() {
    let srv = Server::start();
    let id = session(
        &srv,
        &thesis(),
        &lens(&[-0.21, 0.0, 0.0, 0.0], false),
        0.0,
        1,
    )
    .await;
    let e = estimate(&srv, &id).await;
    let mc = &e["model_check"];
    assert_eq!(mc["pattern"], "radial", "{mc}");
    assert!(mc["p_value"].as_f64().unwrap() < 1e-3, "{mc}");
    assert_eq!(mc["dof"], 2 * 24 - 6);
    assert_eq!(e["accepted"], false);
    let r = rejection(&e, "min_model_p").expect("a min_model_p rejection");
    assert_eq!(r["limit"], 0.001);
    assert!(r["reason"].as_str().unwrap().contains("distortion"), "{r}");
}

#[tokio::test]
async fn the_lens_behind_a_port_given_as_the_thesis_model_is_not_accepted_and_named_port() {
    let srv = Server::start();
    let id = session(
        &srv,
        &thesis(),
        &lens(&[-0.21, 0.0, 0.0, 0.0], true),
        0.0,
        2,
    )
    .await;
    let e = estimate(&srv, &id).await;
    let mc = &e["model_check"];
    assert_eq!(mc["pattern"], "port", "{mc}");
    assert_eq!(e["accepted"], false);
    let r = rejection(&e, "min_model_p").expect("a min_model_p rejection");
    assert!(r["reason"].as_str().unwrap().contains("port"), "{r}");
}

#[tokio::test]
async fn a_camera_modelled_as_it_is_with_the_declared_noise_is_accepted() {
    let srv = Server::start();
    let truth = lens(&[-0.21, 0.0, 0.0, 0.0], true);
    let id = session(&srv, &truth, &truth, 0.1, 3).await;
    let e = estimate(&srv, &id).await;
    let mc = &e["model_check"];
    assert!(mc["p_value"].as_f64().unwrap() >= 1e-3, "{mc}");
    assert_eq!(mc["pattern"], "none");
    assert_eq!(e["accepted"], true, "{}", e["rejections"]);
    // and T_bb1 is found through the port to well under a millimetre
    let p = floats(&e["transform"]["position"]);
    assert_close("position", &p, &T, 0.5);
}

#[tokio::test]
async fn without_a_noise_model_there_is_no_model_check_and_an_explicit_criterion_fails() {
    let srv = Server::start();
    let truth = lens(&[], false);
    let id = session(&srv, &truth, &truth, 0.0, 4).await;
    let r = srv.estimate(&id, &json!({})).await;
    let e = expect_json(&r, 200);
    assert!(e.get("model_check").is_none(), "{e}");
    assert_eq!(e["accepted"], true);
    // a session whose criteria ask for it: refused for want of a check
    let pts = points_in_base();
    let image = rows(
        &expect_json(
            &srv.post(
                "/v1/cameras/project",
                &json!({"camera": truth, "points": pts}),
            )
            .await,
            200,
        )["image"],
    );
    let id = srv
        .create_session(
            &json!({"robot": "zebra-zero", "method": "camera", "camera": truth,
                                 "acceptance": {"min_model_p": 0.01}}),
        )
        .await;
    let samples: Vec<Value> = pts
        .iter()
        .zip(&image)
        .enumerate()
        .map(|(i, (p, m))| json!({"point": i, "position": to_current(*p), "image": m}))
        .collect();
    expect_json(
        &srv.upload(&id, &json!({"frame": "current", "samples": samples}), None)
            .await,
        201,
    );
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_eq!(e["accepted"], false);
    let r = rejection(&e, "min_model_p").unwrap();
    assert!(r["value"].is_null());
    // out of (0, 1) is refused by name
    let r = srv
        .post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "internal", "acceptance": {"min_model_p": 1.0}}),
        )
        .await;
    expect_invalid(&r, "acceptance.min_model_p");
}

#[tokio::test]
async fn a_weighted_internal_fit_has_a_model_check_that_passes_on_its_declared_noise() {
    let srv = Server::start();
    let thesis = reference("zebra_zero.json");
    let id = srv
        .create_session(
            &json!({"robot": "zebra-zero", "method": "internal", "grid": thesis["grid"]}),
        )
        .await;
    let batch = joint_batch(
        "current",
        &thesis["joints_current"],
        &(0..18).collect::<Vec<i64>>(),
    );
    expect_json(&srv.upload(&id, &batch, None).await, 201);
    // the thesis' readings are exact: a small declared noise, χ² ≈ 0
    let e = expect_json(
        &srv.estimate(&id, &json!({"noise": {"joints_sigma": 0.001}}))
            .await,
        200,
    );
    let mc = &e["model_check"];
    assert_eq!(mc["dof"], 3 * 18 - 6);
    assert!(mc["chi2"].as_f64().unwrap() < 1e-6, "{mc}");
    assert_eq!(e["accepted"], true);
}
