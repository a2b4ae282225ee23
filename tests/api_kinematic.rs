//! End to end over HTTP: calibrating the robot itself (API.md v1.2,
//! methods `kinematic` and `tcp`). Tracker data are simulated here from a
//! perturbed model (the KUKA-like arm of `tests/data/kinematic`, errors in
//! every parameter class: a, α, d, offset, β, base, tool) through the
//! library's own forward kinematics; the calibrated robot is registered
//! with `POST /v1/robots` as answered and then relocates the displaced
//! robot with an internal session. Touches for `tcp` come from the
//! library's inverse kinematics. Every bad input of issue 32 is a 422
//! naming the field, and nothing is stored. mm and rad.

mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use recal::core::chain::{Chain, Convention, Joint, JointKind};
use recal::core::motion::ik;
use recal::core::pose::Pose;
use recal::core::rotation::exp_so3;
use serde_json::{json, Value};

fn vectors() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/kinematic/kinematic_standard.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn pose_of_rows(v: &Value) -> Pose {
    let m = rows(v);
    Pose::new(
        Matrix3::from_fn(|i, j| m[i][j]),
        Vector3::new(m[0][3], m[1][3], m[2][3]),
    )
}

/// A chain from the vectors' JSON (joints, base and tool as 4x4 rows).
fn chain_of(v: &Value) -> Chain {
    let joints = v["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| Joint {
            kind: if j["type"] == "revolute" {
                JointKind::Revolute
            } else {
                JointKind::Prismatic
            },
            a: j["a"].as_f64().unwrap(),
            alpha: j["alpha"].as_f64().unwrap(),
            d: j["d"].as_f64().unwrap_or(0.0),
            theta: j["theta"].as_f64().unwrap_or(0.0),
            offset: j["offset"].as_f64().unwrap_or(0.0),
            beta: j["beta"].as_f64(),
            limits: j.get("limits").map(|l| {
                let l = floats(l);
                [l[0], l[1]]
            }),
        })
        .collect();
    Chain::new(
        Convention::Standard,
        joints,
        pose_of_rows(&v["base"]),
        pose_of_rows(&v["tool"]),
    )
    .unwrap()
}

/// The wire model of a chain (base and tool as matrices).
fn model_of(name: &str, c: &Chain) -> Value {
    let joints: Vec<Value> = c
        .joints
        .iter()
        .map(|j| {
            let mut o = json!({"type": "revolute", "a": j.a, "alpha": j.alpha, "d": j.d,
                               "offset": j.offset});
            if let Some(b) = j.beta {
                o["beta"] = json!(b);
            }
            if let Some(l) = j.limits {
                o["limits"] = json!(l);
            }
            o
        })
        .collect();
    json!({"name": name, "convention": "standard", "joints": joints,
           "base": {"matrix": c.base_from_link0.matrix_rows()},
           "tool": {"matrix": c.flange_from_tool.matrix_rows()}})
}

/// The nominal arm and the true one in the instrument's frame (its base
/// the robot's base in the instrument's frame, its tool the true point).
fn arms() -> (Chain, Chain) {
    let v = vectors();
    let nominal = chain_of(&v["nominal"]);
    let t = chain_of(&v["truth"]);
    let tool = Vector3::from_iterator(floats(&v["true_tool"]));
    let truth = t
        .with(
            t.joints.clone(),
            pose_of_rows(&v["instrument_from_base"]),
            Pose::new(Matrix3::identity(), tool),
        )
        .unwrap();
    (nominal, truth)
}

/// `n` configurations inside the joint limits (a Halton-like sequence,
/// `shift` choosing another set).
fn configurations(chain: &Chain, n: usize, shift: usize) -> Vec<Vec<f64>> {
    const PRIMES: [f64; 6] = [2.0, 3.0, 5.0, 7.0, 11.0, 13.0];
    (0..n)
        .map(|k| {
            chain
                .joints
                .iter()
                .enumerate()
                .map(|(j, joint)| {
                    let [lo, hi] = joint.limits.unwrap_or([-2.5, 2.5]);
                    let (mut f, mut x, mut i) = (1.0, 0.0, (k + 1 + 37 * shift) as f64);
                    while i > 0.0 {
                        f /= PRIMES[j % 6];
                        x += f * (i % PRIMES[j % 6]);
                        i = (i / PRIMES[j % 6]).floor();
                    }
                    lo + (hi - lo) * (0.05 + 0.9 * x)
                })
                .collect()
        })
        .collect()
}

/// Samples `{point, joints, position}` of `truth` at `configs`, labels
/// from `first`, with `noise` mm per coordinate (seeded).
fn tracker_samples(
    truth: &Chain,
    configs: &[Vec<f64>],
    first: i64,
    noise: f64,
    seed: u64,
) -> Vec<Value> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    configs
        .iter()
        .enumerate()
        .map(|(i, q)| {
            let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
            let p = truth.forward(q).unwrap().translation + Vector3::new(n(), n(), n()) * noise;
            json!({"point": first + i as i64, "joints": q, "position": [p.x, p.y, p.z]})
        })
        .collect()
}

async fn kinematic_session(srv: &Server, robot: Value, extra: Value) -> String {
    let mut body = json!({"robot": robot, "method": "kinematic", "label": "tracker"});
    for (k, v) in extra.as_object().unwrap() {
        body[k] = v.clone();
    }
    srv.create_session(&body).await
}

async fn upload_original(srv: &Server, id: &str, samples: &[Value]) -> Value {
    expect_json(
        &srv.upload(id, &json!({"frame": "original", "samples": samples}), None)
            .await,
        201,
    )
}

fn names(v: &Value) -> Vec<String> {
    let mut out: Vec<String> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| {
            x.as_str()
                .map_or_else(|| x["name"].as_str().unwrap().to_string(), str::to_string)
        })
        .collect();
    out.sort();
    out
}

/// The whole calibration: noise-free tracker data from the perturbed arm,
/// validation positions predicted to 1e-6 mm, the unidentifiable set that
/// of the model's structure (the generator's hand derivation), the robot
/// registered as answered and its forward kinematics in the instrument's
/// frame, then a relocation with an internal session: T_bb1 to 1e-6 mm
/// with the calibrated robot, mm-level errors with the nominal one.
#[tokio::test]
async fn kinematic_calibration_over_http_registers_and_relocates() {
    let srv = Server::start();
    let v = vectors();
    let (nominal, truth) = arms();
    let created = expect_json(
        &srv.post("/v1/robots", &model_of("kuka-like", &nominal))
            .await,
        201,
    );
    assert_eq!(created["joints"][1]["beta"], 0.0, "β is kept on the wire");
    assert!(
        created["joints"][0].get("beta").is_none(),
        "absent β stays absent"
    );
    let robot_id = created["id"].as_str().unwrap().to_string();
    let id = kinematic_session(&srv, json!(robot_id), json!({})).await;
    let session = srv.session(&id).await;
    assert_eq!(session["method"], "kinematic");
    assert!(session.get("refine").is_none());
    assert_eq!(session["robot"]["joints"][1]["beta"], 0.0);

    let fit_q = configurations(&nominal, 50, 0);
    let val_q = configurations(&nominal, 30, 1);
    let mut samples = tracker_samples(&truth, &fit_q, 0, 0.0, 1);
    samples.extend(tracker_samples(&truth, &val_q, 1000, 0.0, 2));
    let batch = upload_original(&srv, &id, &samples).await;
    assert_eq!(batch["accepted"], 80);
    assert_eq!(batch["pairs"], 80, "every sample counts");
    let validation: Vec<i64> = (1000..1030).collect();
    let r = srv.estimate(&id, &json!({"validation": validation})).await;
    let e = expect_json(&r, 200);
    assert_eq!(e["method"], "kinematic");
    assert_eq!(e["estimator"], "least-squares");
    assert_eq!(e["points_used"], 50);
    assert_eq!(e["validation_points"].as_array().unwrap().len(), 30);
    assert_eq!(names(&e["unidentifiable"]), names(&v["unidentifiable"]));
    for u in e["unidentifiable"].as_array().unwrap() {
        assert!(u["structural"].as_bool().unwrap(), "{u}");
        assert!(!u["reason"].as_str().unwrap().is_empty());
    }
    let params = e["parameters"].as_array().unwrap();
    assert_eq!(names(&e["parameters"]), names(&v["identified"]));
    let p = params.len();
    assert_eq!(e["covariance"].as_array().unwrap().len(), p);
    assert!(e["covariance"]
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r.as_array().unwrap().len() == p));
    let worst = e["validation_after"]["max"].as_f64().unwrap();
    assert!(
        worst < 1e-6,
        "validation positions predicted to {worst:e} mm"
    );
    assert!(
        e["validation_before"]["rms"].as_f64().unwrap() > 0.5,
        "{}",
        e["validation_before"]
    );
    assert!(e["after"]["max"].as_f64().unwrap() < 1e-6);
    assert!(e["before"]["rms"].as_f64().unwrap() > 0.5);
    assert!(e["condition_number"].as_f64().unwrap().is_finite());
    assert!(
        e.get("model_check").is_none(),
        "no noise given, no model check"
    );
    assert_eq!(e["accepted"], true);
    assert_eq!(e["rejections"], json!([]));
    assert!(
        e["warnings"].as_array().unwrap().is_empty(),
        "{}",
        e["warnings"]
    );
    // the β identified on joint 1 is the true one
    let beta = params
        .iter()
        .find(|x| x["name"] == "joints[1].beta")
        .unwrap();
    let true_beta = truth.joints[1].beta.unwrap();
    assert!(
        (beta["estimated"].as_f64().unwrap() - true_beta).abs() < 1e-9,
        "{beta}"
    );

    // stored as answered; listed; the session's latest
    let est_id = e["id"].as_str().unwrap();
    let got = srv
        .get(&format!("/v1/sessions/{id}/estimates/{est_id}"))
        .await;
    assert_eq!(got.text, r.text, "stored exactly as answered");
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    let s = &list["estimates"][0];
    assert_eq!(s["id"], est_id);
    assert_eq!(s["identified"], p);
    assert_eq!(s["unidentifiable"], 7);
    assert_eq!(s["after"], e["after"]);
    assert_eq!(s["validation_after"], e["validation_after"]);
    assert!(s.get("transform").is_none());
    assert_eq!(srv.session(&id).await["latest_estimate"], e);

    // the calibrated robot registers as it is, and its forward kinematics
    // gives the instrument's positions
    let calibrated = expect_json(&srv.post("/v1/robots", &e["robot"]).await, 201);
    assert_eq!(calibrated["name"], "kuka-like (calibrated)");
    let cal_id = calibrated["id"].as_str().unwrap().to_string();
    let fk = expect_json(
        &srv.post(
            "/v1/kinematics/forward",
            &json!({"robot": cal_id, "joints": val_q}),
        )
        .await,
        200,
    );
    for (q, pose) in val_q.iter().zip(fk["poses"].as_array().unwrap()) {
        let want = truth.forward(q).unwrap().translation;
        let got = Vector3::from_iterator(floats(&pose["position"]));
        assert!((got - want).norm() < 1e-6, "{:e}", (got - want).norm());
    }

    // relocation: the true robot touches a grid before and after it is
    // moved by W (in the instrument's frame); method 1 with each model
    let w = Pose::new(
        exp_so3(&Vector3::new(0.01, -0.02, 0.03)),
        Vector3::new(30.0, -20.0, 15.0),
    );
    let (mut original, mut current) = (Vec::new(), Vec::new());
    for q in configurations(&nominal, 40, 2) {
        let at = truth.forward(&q).unwrap();
        let target = w.inverse().compose(&at);
        // a grid point the moved robot cannot reach within its limits is
        // left out
        let Ok(moved) = ik::inverse(&truth, &target, &q, &ik::IkOptions::default()) else {
            continue;
        };
        assert!(moved.position_error < 1e-6);
        let k = original.len();
        original.push(json!({"point": k, "joints": q}));
        current.push(json!({"point": k, "joints": moved.joints}));
        if original.len() == 18 {
            break;
        }
    }
    assert_eq!(
        original.len(),
        18,
        "18 grid points reachable before and after"
    );
    let mut nominal_in_instrument = model_of("nominal", &nominal);
    nominal_in_instrument["base"] = json!({"matrix": truth.base_from_link0.matrix_rows()});
    let mut errors = Vec::new();
    for robot in [json!(cal_id), nominal_in_instrument] {
        let sid = srv
            .create_session(&json!({"robot": robot, "method": "internal"}))
            .await;
        upload_original(&srv, &sid, &original).await;
        expect_json(
            &srv.upload(&sid, &json!({"frame": "current", "samples": current}), None)
                .await,
            201,
        );
        let t = expect_json(&srv.estimate(&sid, &json!({})).await, 200);
        let got = Vector3::from_iterator(floats(&t["transform"]["position"]));
        errors.push((got - w.translation).norm());
    }
    println!(
        "relocation T_bb1 position error: calibrated {:e} mm, nominal {:e} mm",
        errors[0], errors[1]
    );
    assert!(errors[0] < 1e-6, "calibrated: {:e} mm", errors[0]);
    assert!(errors[1] > 1e-2, "nominal: {:e} mm", errors[1]);

    // a robot calibration is no T_bb1: no replan, no export
    let rp = srv
        .post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": [[0.0, -1.0, 0.5, 0.0, 0.5, 0.0]]}}),
        )
        .await;
    expect_problem(&rp, 422, "not_a_transform");
    let ex = srv
        .get(&format!(
            "/v1/sessions/{id}/estimates/{est_id}/export?format=abb"
        ))
        .await;
    expect_problem(&ex, 422, "not_a_transform");
}

/// With 0.02 mm of tracker noise and the noise given: the model check
/// passes and the std are those of the given σ; a gain error on a joint
/// reading makes the fit fail the model check as `pose-dependent`, and the
/// estimate is not accepted (`min_model_p` by default), the rejection
/// naming why. Acceptance on the length and angle parameters' std.
#[tokio::test]
async fn model_check_and_acceptance_of_a_robot_calibration() {
    let srv = Server::start();
    let (nominal, truth) = arms();
    let fit_q = configurations(&nominal, 100, 3);
    let id = kinematic_session(
        &srv,
        model_of("kuka-like", &nominal),
        json!({"acceptance": {"max_position_std": 1.0, "max_rotation_std": 1e-6}}),
    )
    .await;
    upload_original(&srv, &id, &tracker_samples(&truth, &fit_q, 0, 0.02, 7)).await;
    let e = expect_json(
        &srv.estimate(&id, &json!({"noise": {"position_sigma": 0.02}}))
            .await,
        200,
    );
    assert_eq!(e["estimator"], "weighted");
    assert_eq!(e["sigma"], 0.02);
    assert_eq!(e["sigma_given"], true);
    let check = &e["model_check"];
    println!("model check: {check}");
    assert_eq!(
        check["dof"],
        300 - e["parameters"].as_array().unwrap().len()
    );
    assert!(check["p_value"].as_f64().unwrap() > 1e-3, "{check}");
    assert_eq!(check["pattern"], "none");
    // the angles' std are above 1e-6 rad: that criterion fails, the
    // lengths' does not
    let rej: Vec<&str> = e["rejections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["criterion"].as_str().unwrap())
        .collect();
    assert_eq!(rej, ["max_rotation_std"], "{}", e["rejections"]);
    assert_eq!(e["accepted"], false);
    let angle_std = e["rejections"][0]["value"].as_f64().unwrap();
    let largest_angle_std = e["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| {
            let n = p["name"].as_str().unwrap();
            n.ends_with(".alpha")
                || n.ends_with(".offset")
                || n.ends_with(".beta")
                || n.starts_with("base.rotation")
        })
        .map(|p| p["std"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(angle_std, largest_angle_std);

    // a joint's gain error: pose-dependent, not accepted
    let mut bent = tracker_samples(&truth, &fit_q, 0, 0.02, 8);
    for s in &mut bent {
        let q = s["joints"][2].as_f64().unwrap();
        s["joints"][2] = json!(q / 1.0005);
    }
    let id2 = kinematic_session(&srv, model_of("kuka-like", &nominal), json!({})).await;
    upload_original(&srv, &id2, &bent).await;
    let e = expect_json(
        &srv.estimate(&id2, &json!({"noise": {"position_sigma": 0.02}}))
            .await,
        200,
    );
    let check = &e["model_check"];
    println!("gain error: {check}");
    assert_eq!(check["pattern"], "pose-dependent", "{check}");
    assert!(check["p_value"].as_f64().unwrap() < 1e-3);
    assert_eq!(e["accepted"], false);
    let r = &e["rejections"][0];
    assert_eq!(r["criterion"], "min_model_p");
    assert_eq!(r["limit"], 0.001);
    assert!(r["reason"].as_str().unwrap().contains("joints[2]"), "{r}");
}

/// Advice for a kinematic session: candidates are joint configurations;
/// the suggestions' predicted std never grows with another pick, and a
/// candidate outside the joint limits is listed apart.
#[tokio::test]
async fn advice_suggests_configurations_to_measure() {
    let srv = Server::start();
    let (nominal, truth) = arms();
    let id = kinematic_session(&srv, model_of("kuka-like", &nominal), json!({})).await;
    let a = srv
        .post(
            &format!("/v1/sessions/{id}/advice"),
            &json!({"candidates": [vec![0.0; 6]]}),
        )
        .await;
    expect_problem(&a, 409, "no_estimate");
    upload_original(
        &srv,
        &id,
        &tracker_samples(&truth, &configurations(&nominal, 20, 4), 0, 0.02, 9),
    )
    .await;
    expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let mut candidates = configurations(&nominal, 12, 5);
    let mut outside = candidates[0].clone();
    outside[1] = 1.0; // joint 1's limits are [-2.62, -0.17]
    candidates.push(outside);
    let a = expect_json(
        &srv.post(
            &format!("/v1/sessions/{id}/advice"),
            &json!({"candidates": candidates, "count": 3}),
        )
        .await,
        200,
    );
    assert_eq!(a["outside_limits"], json!([12]));
    let params = a["parameters"].as_array().unwrap().len();
    let current = floats(&a["current_std"]);
    assert_eq!(current.len(), params);
    let sugg = a["suggestions"].as_array().unwrap();
    assert_eq!(sugg.len(), 3);
    let mut before = current;
    for s in sugg {
        let k = s["candidate"].as_u64().unwrap() as usize;
        assert!(k < 12);
        assert_eq!(floats(&s["joints"]), candidates[k]);
        let std = floats(&s["predicted_std"]);
        for (b, a) in before.iter().zip(&std) {
            assert!(*a <= b * (1.0 + 1e-9), "{a} > {b}");
        }
        before = std;
    }
    assert!(a["observability_after"].as_f64().unwrap() > 0.0);
    // the wrong number of joints names the candidate
    let bad = srv
        .post(
            &format!("/v1/sessions/{id}/advice"),
            &json!({"candidates": [[0.0, 0.0, 0.0]]}),
        )
        .await;
    expect_invalid(&bad, "candidates[0]");
}

/// Touches of one point in orientations about two axes: the tool point in
/// the flange frame and the point in E_b to 1e-6 mm without noise; with
/// noise given, a model check; the list's summary; refusals of replan and
/// export; orientations about one axis are `degenerate_points` and nothing
/// is stored.
#[tokio::test]
async fn tool_point_from_touches_over_http() {
    let srv = Server::start();
    let chain = recal::core::chain::zebra_zero();
    let tool = Vector3::new(10.0, -5.0, 80.0);
    let point = Vector3::new(300.0, 60.0, 150.0);
    let at_tool = chain
        .with(
            chain.joints.clone(),
            chain.base_from_link0,
            Pose::new(Matrix3::identity(), tool),
        )
        .unwrap();
    let touches = |axes: &[Vector3<f64>], noise: f64| -> Vec<Value> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut seed = vec![0.2, 0.6, -0.6, 0.1, 0.8, 0.1];
        (0..12)
            .map(|k| {
                let a = k as f64;
                let w = axes
                    .iter()
                    .enumerate()
                    .fold(Vector3::zeros(), |acc, (i, ax)| {
                        acc + ax * (0.35 * (a * (0.9 + 0.8 * i as f64)).sin())
                    });
                let r = exp_so3(&w) * exp_so3(&Vector3::new(std::f64::consts::PI, 0.0, 0.0));
                let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
                let target = Pose::new(r, point + Vector3::new(n(), n(), n()) * noise);
                let q = ik::inverse(&at_tool, &target, &seed, &ik::IkOptions::default())
                    .unwrap()
                    .joints;
                seed = q.clone();
                json!({"point": 0, "joints": q})
            })
            .collect()
    };
    let two = [Vector3::x(), Vector3::y()];
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "tcp"}))
        .await;
    let b = upload_original(&srv, &id, &touches(&two, 0.0)).await;
    assert_eq!(b["pairs"], 12, "every touch counts");
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_eq!(e["method"], "tcp");
    assert_eq!(e["points_used"], 12);
    let got_tool = Vector3::from_iterator(floats(&e["tool"]["position"]));
    let got_point = Vector3::from_iterator(floats(&e["point"]));
    assert!((got_tool - tool).norm() < 1e-6, "{got_tool}");
    assert!((got_point - point).norm() < 1e-6, "{got_point}");
    assert!(e["residual_rms"].as_f64().unwrap() < 1e-6);
    assert_eq!(e["covariance"].as_array().unwrap().len(), 6);
    assert_eq!(e["std"]["tool"].as_array().unwrap().len(), 3);
    assert!(e["validation"]["loo_rms"].as_f64().unwrap() < 1e-6);
    let est_id = e["id"].as_str().unwrap().to_string();
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    assert_eq!(list["estimates"][0]["tool"], e["tool"]);
    assert_eq!(list["estimates"][0]["point"], e["point"]);
    expect_problem(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": [[0.0, 0.5, -0.5, 0.0, 0.0, 0.0]]}}),
        )
        .await,
        422,
        "not_a_transform",
    );
    expect_problem(
        &srv.get(&format!(
            "/v1/sessions/{id}/estimates/{est_id}/export?format=json"
        ))
        .await,
        422,
        "not_a_transform",
    );

    // noisy touches with the noise given
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "tcp"}))
        .await;
    upload_original(&srv, &id, &touches(&two, 0.02)).await;
    let e = expect_json(
        &srv.estimate(&id, &json!({"noise": {"position_sigma": 0.02}}))
            .await,
        200,
    );
    let check = &e["model_check"];
    assert_eq!(check["dof"], 3 * 12 - 6);
    assert_eq!(check["pattern"], "none", "{check}");
    assert_eq!(e["sigma"], 0.02);
    let got_tool = Vector3::from_iterator(floats(&e["tool"]["position"]));
    let std = floats(&e["std"]["tool"]);
    for k in 0..3 {
        assert!(
            (got_tool[k] - tool[k]).abs() < 5.0 * std[k],
            "{k}: {} ± {}",
            got_tool[k],
            std[k]
        );
    }

    // orientations about one axis only
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "tcp"}))
        .await;
    upload_original(&srv, &id, &touches(&[Vector3::z()], 0.0)).await;
    let r = srv.estimate(&id, &json!({})).await;
    let p = expect_problem(&r, 422, "degenerate_points");
    assert!(
        p["detail"].as_str().unwrap().contains("rotation axes"),
        "{p}"
    );
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    assert_eq!(list["estimates"], json!([]), "nothing stored");
}

/// Issue 32's bad input: a `refine` naming something unknown, too few
/// samples for the identifiable parameters, a β on a joint whose axes are
/// far from parallel (allowed, warned), positions with NaN (or missing),
/// samples the method does not take: clear 4xx naming the field, nothing
/// stored.
#[tokio::test]
async fn bad_input_is_named_and_nothing_is_stored() {
    let srv = Server::start();
    let (nominal, truth) = arms();
    let model = model_of("kuka-like", &nominal);
    let sessions = srv.session_count().await;
    for (refine, field) in [
        (json!(["joints", "joints[9].a"]), "refine[1]"),
        (json!(["joints[0].beta"]), "refine[0]"),
        (json!(["joints[1].theta"]), "refine[0]"),
        (json!(["tool", "wrist"]), "refine[1]"),
    ] {
        let r = srv
            .post(
                "/v1/sessions",
                &json!({"robot": model, "method": "kinematic", "refine": refine}),
            )
            .await;
        let p = expect_invalid(&r, field);
        println!("{refine}: {}", p["detail"]);
    }
    expect_invalid(
        &srv.post(
            "/v1/sessions",
            &json!({"robot": "zebra-zero", "method": "internal", "refine": ["joints"]}),
        )
        .await,
        "refine",
    );
    assert_eq!(srv.session_count().await, sessions, "no session stored");

    // single names are taken, and shown back
    let id = kinematic_session(
        &srv,
        model.clone(),
        json!({"refine": ["base", "tool", "joints[1].beta", "joints[2].a"]}),
    )
    .await;
    assert_eq!(
        srv.session(&id).await["refine"],
        json!(["base", "tool", "joints[1].beta", "joints[2].a"])
    );

    // samples the session does not take
    let q = configurations(&nominal, 1, 6).remove(0);
    let p = truth.forward(&q).unwrap().translation;
    for (batch, field) in [
        (
            json!({"frame": "original", "samples": [{"point": 0, "joints": q}]}),
            "samples[0].position",
        ),
        (
            json!({"frame": "original", "samples": [{"point": 0, "position": [p.x, p.y, p.z]}]}),
            "samples[0].joints",
        ),
        (
            json!({"frame": "current", "samples": [{"point": 0, "joints": q, "position": [p.x, p.y, p.z]}]}),
            "frame",
        ),
        (
            json!({"frame": "original", "samples": [{"point": 0, "joints": [0.0, 1.0], "position": [p.x, p.y, p.z]}]}),
            "samples[0].joints",
        ),
        (
            json!({"frame": "original", "samples": [{"point": 0, "joints": q, "position": [p.x, null, p.z]}]}),
            "samples[0].position[1]",
        ),
    ] {
        expect_invalid(&srv.upload(&id, &batch, None).await, field);
    }
    // NaN is no JSON number; a client that writes it (Python's json.dumps
    // does) is told which field
    let raw = format!(
        r#"{{"frame": "original", "samples": [{{"point": 0, "joints": {}, "position": [{}, NaN, {}]}}]}}"#,
        json!(q),
        p.x,
        p.z
    );
    let r = srv
        .post_raw(&format!("/v1/sessions/{id}/measurements"), &raw)
        .await;
    let pr = expect_invalid(&r, "samples[0].position[1]");
    assert!(pr["detail"].as_str().unwrap().contains("NaN"), "{pr}");
    assert_eq!(srv.counts(&id).await["batches"], 0, "nothing stored");

    // too few samples for what is identifiable
    let few = tracker_samples(&truth, &configurations(&nominal, 5, 7), 0, 0.0, 3);
    let id = kinematic_session(&srv, model.clone(), json!({})).await;
    upload_original(&srv, &id, &few).await;
    let r = srv.estimate(&id, &json!({})).await;
    let pr = expect_problem(&r, 422, "degenerate_points");
    assert!(pr["detail"].as_str().unwrap().contains("samples"), "{pr}");
    // unknown validation labels, options of T_bb1 estimators
    expect_invalid(
        &srv.estimate(&id, &json!({"validation": [77]})).await,
        "validation[0]",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"exclude": [1], "validation": [1]}))
            .await,
        "validation[0]",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"solver": "gauss-newton"})).await,
        "solver",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"estimator": "robust"})).await,
        "estimator",
    );
    expect_invalid(
        &srv.estimate(&id, &json!({"noise": {"joints_sigma": 0.001}}))
            .await,
        "noise.joints_sigma",
    );
    let list = expect_json(&srv.get(&format!("/v1/sessions/{id}/estimates")).await, 200);
    assert_eq!(list["estimates"], json!([]), "nothing stored");
    // validation is the kinematic method's
    let other = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    expect_invalid(
        &srv.estimate(&other, &json!({"validation": [0]})).await,
        "validation",
    );

    // β on a joint whose axes are far from parallel: allowed, warned
    let mut tilted = model.clone();
    tilted["joints"][0]["beta"] = json!(0.0);
    let id = kinematic_session(&srv, tilted, json!({})).await;
    upload_original(
        &srv,
        &id,
        &tracker_samples(&truth, &configurations(&nominal, 40, 8), 0, 0.0, 4),
    )
    .await;
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let w = &e["warnings"][0];
    assert_eq!(w["field"], "robot.joints[0].beta", "{}", e["warnings"]);
    assert!(
        w["reason"].as_str().unwrap().contains("from parallel"),
        "{w}"
    );
}
