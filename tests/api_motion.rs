//! End to end over HTTP: replanning a trajectory for the displaced base
//! (SPEC §7, thesis §3.5) from internal and velocity sessions on the thesis
//! grid, inverse kinematics of three robots (Zebra Zero, PUMA 560, a
//! modified-DH arm with a prismatic joint), joint-space trajectories
//! (cubic, quintic, trapezoidal, spline) and Cartesian lines and arcs.
//! Lengths in mm, angles in rad, time in s.

#![allow(clippy::needless_range_loop)] // matrix index arithmetic reads better

mod common;

use common::*;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};
use std::f64::consts::{FRAC_PI_2, PI};

/// A rigid transform / pose `p_a = t + R p_b`.
#[derive(Clone, Copy, Debug)]
struct Rigid {
    r: M3,
    t: [f64; 3],
}

impl Rigid {
    /// From a response pose's `matrix`.
    fn of(pose: &Value) -> Rigid {
        let m = rows(&pose["matrix"]);
        Rigid {
            r: m3_of(&pose["matrix"]),
            t: [m[0][3], m[1][3], m[2][3]],
        }
    }

    fn compose(&self, o: &Rigid) -> Rigid {
        let rt = apply(&self.r, &o.t);
        Rigid {
            r: mat3_mul(&self.r, &o.r),
            t: [self.t[0] + rt[0], self.t[1] + rt[1], self.t[2] + rt[2]],
        }
    }

    fn inverse(&self) -> Rigid {
        let rt = transpose(&self.r);
        let t = apply(&rt, &self.t);
        Rigid {
            r: rt,
            t: [-t[0], -t[1], -t[2]],
        }
    }

    /// As a request pose (position and matrix).
    fn to_json(self) -> Value {
        let r = self.r;
        json!({"position": self.t, "matrix": [
            [r[0][0], r[0][1], r[0][2], self.t[0]],
            [r[1][0], r[1][1], r[1][2], self.t[1]],
            [r[2][0], r[2][1], r[2][2], self.t[2]],
            [0.0, 0.0, 0.0, 1.0]]})
    }
}

/// Position distance (mm) and rotation angle (rad) of two poses.
fn pose_gap(a: &Rigid, b: &Rigid) -> (f64, f64) {
    (dist(&a.t, &b.t), angle_between(&a.r, &b.r))
}

/// Determinant by Gaussian elimination with partial pivoting.
fn det(mut m: Vec<Vec<f64>>) -> f64 {
    let n = m.len();
    let mut d = 1.0;
    for c in 0..n {
        let p = (c..n)
            .max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))
            .unwrap();
        if m[p][c] == 0.0 {
            return 0.0;
        }
        if p != c {
            m.swap(p, c);
            d = -d;
        }
        d *= m[c][c];
        for i in c + 1..n {
            let f = m[i][c] / m[c][c];
            for j in c..n {
                m[i][j] -= f * m[c][j];
            }
        }
    }
    d
}

// ---------------------------------------------------------------- service

/// Tool poses and Jacobians of joint vectors.
async fn forward(
    srv: &Server,
    robot: &Value,
    joints: &[Vec<f64>],
) -> (Vec<Rigid>, Vec<Vec<Vec<f64>>>) {
    let r = expect_json(
        &srv.post(
            "/v1/kinematics/forward",
            &json!({"robot": robot, "joints": joints}),
        )
        .await,
        200,
    );
    let poses = r["poses"]
        .as_array()
        .unwrap()
        .iter()
        .map(Rigid::of)
        .collect();
    let jac = r["jacobians"]
        .as_array()
        .unwrap()
        .iter()
        .map(rows)
        .collect();
    (poses, jac)
}

async fn fk(srv: &Server, robot: &Value, joints: &[Vec<f64>]) -> Vec<Rigid> {
    forward(srv, robot, joints).await.0
}

// ---------------------------------------------------------------- thesis

struct Thesis {
    grid: Value,
    current: Value,
    /// T_bb1.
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

/// A session of `method` on the thesis grid with the current readings,
/// estimated; its id and estimate.
async fn estimated_session(srv: &Server, method: &str, th: &Thesis) -> (String, Value) {
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": method, "grid": th.grid}))
        .await;
    let labels: Vec<i64> = (0..18).collect();
    expect_json(
        &srv.upload(&id, &joint_batch("current", &th.current, &labels), None)
            .await,
        201,
    );
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    let (dp, dr) = pose_gap(&Rigid::of(&e["transform"]), &th.truth);
    // The printed grid and readings are rounded: the estimate meets the
    // truth to ~1e-8 mm and ~1e-10 rad.
    assert!(
        dp < 1e-6 && dr < 1e-9,
        "{method} estimate {dp} mm / {dr} rad off"
    );
    (id, e)
}

/// Quintic time law on [0, 1].
fn smooth(s: f64) -> f64 {
    s * s * s * (10.0 + s * (-15.0 + 6.0 * s))
}

/// A smooth 200-sample joint path of the Zebra Zero away from
/// singularities: elbow bent, wrist away from q5 = 0, the tool 230 to
/// 330 mm from the shoulder axis of both E_b and E_b1.
fn planned_joints() -> Vec<Vec<f64>> {
    let a = [-0.5, 0.4, -0.6, 0.3, 0.7, -0.2];
    let b = [-0.1, 0.3, -0.2, -0.2, 1.0, 0.4];
    (0..200)
        .map(|k| {
            let s = smooth(k as f64 / 199.0);
            (0..6).map(|j| a[j] + (b[j] - a[j]) * s).collect()
        })
        .collect()
}

/// Largest joint change between consecutive samples.
fn max_step(q: &[Vec<f64>]) -> f64 {
    q.windows(2)
        .map(|w| max_diff(&w[0], &w[1]))
        .fold(0.0, f64::max)
}

/// Checks replanned joints: their tool poses in E_b1, mapped by the truth
/// into E_b, are the planned poses.
async fn check_replanned(
    what: &str,
    srv: &Server,
    planned: &[Rigid],
    joints: &[Vec<f64>],
    truth: &Rigid,
    tol: (f64, f64),
) {
    assert_eq!(
        joints.len(),
        planned.len(),
        "{what}: one sample per planned one"
    );
    let zebra = json!("zebra-zero");
    let got = fk(srv, &zebra, joints).await;
    let (mut wp, mut wr) = (0.0f64, 0.0f64);
    for (k, (x_b1, x_b)) in got.iter().zip(planned).enumerate() {
        let mapped = truth.compose(x_b1);
        let (dp, dr) = pose_gap(&mapped, x_b);
        assert!(
            dp <= tol.0 && dr <= tol.1,
            "{what}: sample {k} is {dp:e} mm / {dr:e} rad off the plan"
        );
        wp = wp.max(dp);
        wr = wr.max(dr);
    }
    eprintln!("{what}: worst {wp:e} mm, {wr:e} rad against the plan");
}

fn check_reported_errors(what: &str, r: &Value) {
    let ep = r["max_position_error"].as_f64().unwrap();
    let er = r["max_orientation_error"].as_f64().unwrap();
    assert!(
        (0.0..1e-6).contains(&ep) && (0.0..1e-9).contains(&er),
        "{what}: reported {ep} mm, {er} rad"
    );
}

#[tokio::test]
async fn replan_without_an_estimate_is_a_conflict() {
    let th = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": th.grid}))
        .await;
    let req = json!({"trajectory": {"dt": 0.01, "joints": planned_joints()}});
    expect_problem(
        &srv.post(&format!("/v1/sessions/{id}/replan"), &req).await,
        409,
        "no_estimate",
    );
    expect_problem(
        &srv.post("/v1/sessions/ses_nope/replan", &req).await,
        404,
        "not_found",
    );
    assert_eq!(srv.session(&id).await["replans"], json!([]));
}

#[tokio::test]
async fn replan_a_joint_trajectory_and_store_it() {
    let th = thesis();
    let srv = Server::start();
    let (id, est) = estimated_session(&srv, "internal", &th).await;
    let q = planned_joints();
    let planned = fk(&srv, &json!("zebra-zero"), &q).await;

    let r = expect_json(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": q}, "gain": 50.0}),
        )
        .await,
        200,
    );
    assert_eq!(r["dt"], 0.01);
    assert_eq!(r["estimate"], est["id"], "the latest estimate was used");
    let joints = rows(&r["joints"]);
    // Mapped by the truth, which the estimate meets to ~1e-9 mm: the
    // tolerances of the plan itself.
    check_replanned(
        "joint path",
        &srv,
        &planned,
        &joints,
        &th.truth,
        (1e-6, 1e-9),
    )
    .await;
    check_reported_errors("joint path", &r);
    // The base moved: the joints did too.
    assert!(max_diff(&joints[0], &q[0]) > 0.05, "replanned = planned?");
    // No jumps: the replanned steps are comparable to the planned ones.
    let (sp, sr) = (max_step(&q), max_step(&joints));
    assert!(
        sr <= 3.0 * sp,
        "replanned max joint step {sr} rad, planned {sp} rad"
    );

    // Stored: listed with the session and readable by id.
    let s = srv.session(&id).await;
    let list = s["replans"].as_array().expect("replans");
    assert_eq!(list.len(), 1, "{}", s["replans"]);
    assert_eq!(list[0]["id"], r["id"]);
    assert_eq!(list[0]["estimate"], est["id"]);
    assert_eq!(list[0]["samples"], 200);
    assert_eq!(list[0]["dt"], 0.01);
    assert_eq!(list[0]["max_position_error"], r["max_position_error"]);
    let rid = r["id"].as_str().unwrap();
    let got = expect_json(
        &srv.get(&format!("/v1/sessions/{id}/replans/{rid}")).await,
        200,
    );
    assert_eq!(got, r, "the stored replan is the answer");
    expect_problem(
        &srv.get(&format!("/v1/sessions/{id}/replans/rpl_nope"))
            .await,
        404,
        "not_found",
    );

    // Starting from an explicit seed (the first replanned sample) gives the
    // same joints.
    let r2 = expect_json(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": q}, "seed": joints[0]}),
        )
        .await,
        200,
    );
    let j2 = rows(&r2["joints"]);
    for k in 0..j2.len() {
        assert!(
            max_diff(&j2[k], &joints[k]) < 1e-9,
            "seeded replan differs at {k}"
        );
    }
    assert_eq!(
        srv.session(&id).await["replans"].as_array().unwrap().len(),
        2
    );

    // A joint path that is fine at E_b but leaves the workspace of the
    // robot at E_b1: its end is 580 mm from the E_b1 shoulder (reach
    // 508 mm). Refused naming a sample out of reach; nothing stored.
    let qa = &q[0];
    let qf = [-2.678, -0.1, -1.0, 0.3, 0.7, -0.2];
    let end_b = fk(&srv, &json!("zebra-zero"), &[qf.to_vec()]).await[0];
    let end_b1 = th.truth.inverse().compose(&end_b);
    assert!(
        dist(&end_b1.t, &[0.0; 3]) > 560.0,
        "the end is out of reach at E_b1"
    );
    let leaving: Vec<Vec<f64>> = (0..200)
        .map(|k| {
            let s = k as f64 / 199.0;
            (0..6).map(|j| qa[j] + (qf[j] - qa[j]) * s).collect()
        })
        .collect();
    let p = expect_problem(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": leaving}}),
        )
        .await,
        422,
        "unreachable",
    );
    let field = p["field"].as_str().expect("field").to_string();
    let k: usize = field
        .strip_prefix("trajectory.joints[")
        .and_then(|f| f.strip_suffix(']'))
        .and_then(|f| f.parse().ok())
        .unwrap_or_else(|| panic!("field {field:?} does not name a sample"));
    assert!((1..199).contains(&k), "sample {k} of the path");
    // The named sample is at the edge of the reach at E_b1, not well
    // inside it.
    let at_k = th
        .truth
        .inverse()
        .compose(&fk(&srv, &json!("zebra-zero"), &[leaving[k].clone()]).await[0]);
    assert!(
        dist(&at_k.t, &[0.0; 3]) > 450.0,
        "sample {k} is well inside the reach"
    );
    assert_eq!(
        srv.session(&id).await["replans"].as_array().unwrap().len(),
        2,
        "a refused replan stores nothing"
    );

    // Bad seed length; a replan id is scoped to its session.
    expect_invalid(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.01, "joints": q}, "seed": [0.0, 0.0]}),
        )
        .await,
        "seed",
    );
    let other = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    expect_problem(
        &srv.get(&format!("/v1/sessions/{other}/replans/{rid}"))
            .await,
        404,
        "not_found",
    );
}

/// The thesis §3.5 circle in the x–z plane (radius 50 mm) with the tool
/// orientation held, as 200 poses in E_b.
async fn circle(srv: &Server) -> (Vec<Rigid>, Vec<f64>) {
    let q0 = vec![0.0, 0.8, -0.2, 0.0, 0.9, 0.0];
    let p0 = fk(srv, &json!("zebra-zero"), std::slice::from_ref(&q0)).await[0];
    let r = 50.0;
    let c = [p0.t[0] - r, p0.t[1], p0.t[2]];
    let poses = (0..200)
        .map(|k| {
            let phi = 2.0 * PI * k as f64 / 199.0;
            Rigid {
                r: p0.r,
                t: [c[0] + r * phi.cos(), c[1], c[2] + r * phi.sin()],
            }
        })
        .collect();
    (poses, q0)
}

/// IK through the service; the joints.
async fn inverse(srv: &Server, robot: &Value, pose: &Rigid, seed: &[f64]) -> Value {
    let r = srv
        .post(
            "/v1/kinematics/inverse",
            &json!({"robot": robot, "pose": pose.to_json(), "seed": seed}),
        )
        .await;
    expect_json(&r, 200)
}

#[tokio::test]
async fn replan_a_cartesian_circle_and_refuse_an_unreachable_sample() {
    let th = thesis();
    let srv = Server::start();
    let (id, _) = estimated_session(&srv, "internal", &th).await;
    let (poses, q0) = circle(&srv).await;
    // The seed: IK of the first pose as the robot at E_b1 sees it.
    let first_b1 = th.truth.inverse().compose(&poses[0]);
    let seed = floats(&inverse(&srv, &json!("zebra-zero"), &first_b1, &q0).await["joints"]);
    let body: Vec<Value> = poses.iter().map(|p| p.to_json()).collect();
    let r = expect_json(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.02, "poses": body}, "seed": seed}),
        )
        .await,
        200,
    );
    let joints = rows(&r["joints"]);
    check_replanned("circle", &srv, &poses, &joints, &th.truth, (1e-6, 1e-9)).await;
    check_reported_errors("circle", &r);
    assert!(
        max_diff(&joints[0], &seed) < 1e-6,
        "starts at the seed's solution"
    );
    // Smooth: a 2π/199 turn of the circle per sample moves no joint by much.
    let step = max_step(&joints);
    assert!(step < 0.1, "max joint step {step} rad along the circle");
    assert_eq!(
        srv.session(&id).await["replans"].as_array().unwrap().len(),
        1
    );

    // Without a seed a pose path is refused.
    expect_invalid(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.02, "poses": body}}),
        )
        .await,
        "seed",
    );
    // A sample far outside the workspace in the middle of the path.
    let mut far = body.clone();
    far[100] = json!({"position": [5000.0, 0.0, 300.0], "quaternion": [1.0, 0.0, 0.0, 0.0]});
    let p = expect_problem_field(
        &srv.post(
            &format!("/v1/sessions/{id}/replan"),
            &json!({"trajectory": {"dt": 0.02, "poses": far}, "seed": seed}),
        )
        .await,
        422,
        "unreachable",
        "trajectory.poses[100]",
    );
    assert!(!p["detail"].as_str().unwrap().is_empty());
    assert_eq!(
        srv.session(&id).await["replans"].as_array().unwrap().len(),
        1,
        "a refused replan stores nothing"
    );
    // Bad inputs name the field.
    let q = planned_joints();
    for (body, field) in [
        (
            json!({"trajectory": {"dt": 0.0, "joints": q}}),
            "trajectory.dt",
        ),
        (
            json!({"trajectory": {"dt": 0.01, "joints": q}, "gain": -1.0}),
            "gain",
        ),
        (json!({"trajectory": {"dt": 0.01}}), "trajectory"),
        (
            json!({"trajectory": {"dt": 0.01, "joints": q, "poses": body}}),
            "trajectory",
        ),
        (
            json!({"trajectory": {"dt": 0.01, "joints": [[0.1, 0.2]]}}),
            "trajectory.joints[0]",
        ),
        (
            json!({"trajectory": {"dt": 0.01, "joints": []}}),
            "trajectory.joints",
        ),
    ] {
        expect_invalid(
            &srv.post(&format!("/v1/sessions/{id}/replan"), &body).await,
            field,
        );
    }
    assert_eq!(
        srv.session(&id).await["replans"].as_array().unwrap().len(),
        1
    );
}

#[tokio::test]
async fn velocity_and_internal_sessions_replan_alike() {
    let th = thesis();
    let srv = Server::start();
    let (iid, _) = estimated_session(&srv, "internal", &th).await;
    let (vid, _) = estimated_session(&srv, "velocity", &th).await;
    let q = planned_joints();
    let req = json!({"trajectory": {"dt": 0.01, "joints": q}});
    let ri = expect_json(
        &srv.post(&format!("/v1/sessions/{iid}/replan"), &req).await,
        200,
    );
    let rv = expect_json(
        &srv.post(&format!("/v1/sessions/{vid}/replan"), &req).await,
        200,
    );
    let (ji, jv) = (rows(&ri["joints"]), rows(&rv["joints"]));
    assert_eq!(ji.len(), jv.len());
    let worst = ji
        .iter()
        .zip(&jv)
        .map(|(a, b)| max_diff(a, b))
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-9,
        "velocity and internal replans differ by {worst:e} rad"
    );
    let planned = fk(&srv, &json!("zebra-zero"), &q).await;
    check_replanned(
        "velocity session",
        &srv,
        &planned,
        &jv,
        &th.truth,
        (1e-6, 1e-9),
    )
    .await;
    check_reported_errors("velocity session", &rv);
}

// ---------------------------------------------------------------- IK

/// A 6-joint modified-DH (Craig) arm with a prismatic third joint, a
/// spherical wrist and a tool offset (a Stanford-like arm).
fn prismatic_model() -> Value {
    json!({"name": "stanford-like", "convention": "modified", "joints": [
        {"type": "revolute", "a": 0.0, "alpha": 0.0, "d": 300.0, "limits": [-3.0, 3.0]},
        {"type": "revolute", "a": 0.0, "alpha": -FRAC_PI_2, "d": 120.0, "limits": [-3.0, 3.0]},
        {"type": "prismatic", "a": 0.0, "alpha": FRAC_PI_2, "theta": 0.0, "offset": 0.0, "limits": [100.0, 700.0]},
        {"type": "revolute", "a": 0.0, "alpha": 0.0, "d": 0.0},
        {"type": "revolute", "a": 0.0, "alpha": -FRAC_PI_2, "d": 0.0},
        {"type": "revolute", "a": 0.0, "alpha": FRAC_PI_2, "d": 0.0}],
        "tool": {"position": [0.0, 0.0, 80.0], "quaternion": [1.0, 0.0, 0.0, 0.0]}})
}

/// Random joint vectors in `ranges` whose Jacobian (made dimensionless:
/// position rows over `length` mm, `prismatic` columns times it) is far
/// from singular, and seeds near them.
async fn random_configurations(
    srv: &Server,
    robot: &Value,
    ranges: &[(f64, f64)],
    length: f64,
    prismatic: &[usize],
    count: usize,
    seed: u64,
) -> Vec<(Vec<f64>, Vec<f64>)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    while out.len() < count {
        let cands: Vec<Vec<f64>> = (0..4 * count)
            .map(|_| ranges.iter().map(|(a, b)| rng.gen_range(*a..*b)).collect())
            .collect();
        let (_, jac) = forward(srv, robot, &cands).await;
        for (q, j) in cands.into_iter().zip(jac) {
            let mut m = j.clone();
            for r in m.iter_mut().take(3) {
                for v in r.iter_mut() {
                    *v /= length;
                }
            }
            for r in m.iter_mut() {
                for c in prismatic {
                    r[*c] *= length;
                }
            }
            if out.len() < count && det(m).abs() > 0.05 {
                let near: Vec<f64> = q
                    .iter()
                    .zip(ranges)
                    .map(|(v, (a, b))| {
                        (v + 0.05 * (b - a) * rng.gen_range(-1.0..1.0)).clamp(*a, *b)
                    })
                    .collect();
                out.push((q, near));
            }
        }
    }
    out
}

async fn check_inverse(what: &str, srv: &Server, robot: &Value, configs: &[(Vec<f64>, Vec<f64>)]) {
    let truth: Vec<Vec<f64>> = configs.iter().map(|(q, _)| q.clone()).collect();
    let targets = fk(srv, robot, &truth).await;
    let mut solutions = Vec::new();
    for (k, ((_, seed), target)) in configs.iter().zip(&targets).enumerate() {
        let s = inverse(srv, robot, target, seed).await;
        let pe = s["position_error"].as_f64().unwrap();
        let oe = s["orientation_error"].as_f64().unwrap();
        assert!(
            pe <= 1e-9 && oe <= 1e-12,
            "{what} {k}: reported {pe} mm, {oe} rad"
        );
        assert!(s["manipulability"].as_f64().unwrap() > 0.0, "{what} {k}");
        solutions.push(floats(&s["joints"]));
    }
    let reached = fk(srv, robot, &solutions).await;
    let (mut wp, mut wr) = (0.0f64, 0.0f64);
    for (k, (x, t)) in reached.iter().zip(&targets).enumerate() {
        let (dp, dr) = pose_gap(x, t);
        // 1e-12 rad is the IK tolerance; FK's rounding adds a few ulps.
        assert!(
            dp <= 1e-9 && dr <= 2e-12,
            "{what} {k}: FK(IK) is {dp:e} mm / {dr:e} rad off"
        );
        wp = wp.max(dp);
        wr = wr.max(dr);
    }
    eprintln!("{what}: FK(IK) worst {wp:e} mm, {wr:e} rad");
}

#[tokio::test]
async fn inverse_kinematics_of_three_robots() {
    let srv = Server::start();
    // Zebra Zero (no limits): elbow bent, wrist away from q5 = 0.
    let zebra = json!("zebra-zero");
    let zr = [
        (-1.5, 1.5),
        (0.2, 1.3),
        (-1.0, 0.8),
        (-1.5, 1.5),
        (0.4, 1.4),
        (-1.5, 1.5),
    ];
    let configs = random_configurations(&srv, &zebra, &zr, 300.0, &[], 10, 1).await;
    check_inverse("zebra-zero", &srv, &zebra, &configs).await;

    // PUMA 560, stored and referred to by id.
    let puma = reference("fk_puma560.json")["robot"].clone();
    let created = expect_json(&srv.post("/v1/robots", &puma).await, 201);
    let pid = json!(created["id"].as_str().unwrap());
    let pr = [
        (-2.5, 2.5),
        (-0.6, 3.7),
        (-3.7, 0.6),
        (-1.8, 2.8),
        (0.3, 1.6),
        (-4.0, 4.0),
    ];
    let configs = random_configurations(&srv, &pid, &pr, 500.0, &[], 10, 2).await;
    check_inverse("puma560", &srv, &pid, &configs).await;

    // Modified DH with a prismatic joint, inline.
    let stan = prismatic_model();
    let sr = [
        (-2.5, 2.5),
        (-2.5, -0.3),
        (200.0, 600.0),
        (-2.0, 2.0),
        (0.4, 1.5),
        (-2.0, 2.0),
    ];
    let configs = random_configurations(&srv, &stan, &sr, 400.0, &[2], 10, 3).await;
    check_inverse("modified prismatic", &srv, &stan, &configs).await;

    // Out of reach: 422 unreachable with the remaining error, for each.
    let far = Rigid {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [5000.0, 0.0, 300.0],
    };
    for robot in [&zebra, &pid, &stan] {
        let seed = if robot == &stan {
            vec![0.0, -1.0, 300.0, 0.0, 0.8, 0.0]
        } else {
            vec![0.0, 0.8, -0.2, 0.0, 0.9, 0.0]
        };
        let r = srv
            .post(
                "/v1/kinematics/inverse",
                &json!({"robot": robot, "pose": far.to_json(), "seed": seed}),
            )
            .await;
        expect_problem(&r, 422, "unreachable");
    }
    // Bad requests name the field.
    expect_invalid(
        &srv.post(
            "/v1/kinematics/inverse",
            &json!({"robot": "zebra-zero", "pose": far.to_json(), "seed": [0.0, 0.0]}),
        )
        .await,
        "seed",
    );
    expect_invalid(
        &srv.post(
            "/v1/kinematics/inverse",
            &json!({"robot": "zebra-zero", "pose": {"position": [300.0, 0.0, 300.0], "quaternion": [0.0, 0.0, 0.0, 0.0]}}),
        )
        .await,
        "pose.quaternion",
    );
    expect_invalid(
        &srv.post(
            "/v1/kinematics/inverse",
            &json!({"robot": "zebra-zero", "pose": far.to_json(), "max_iterations": 0}),
        )
        .await,
        "max_iterations",
    );
}

// ---------------------------------------------------------------- trajectories

struct Traj {
    t: Vec<f64>,
    q: Vec<Vec<f64>>,
    v: Vec<Vec<f64>>,
    a: Vec<Vec<f64>>,
}

async fn plan(srv: &Server, req: &Value) -> Traj {
    let r = expect_json(&srv.post("/v1/trajectories", req).await, 200);
    let t = Traj {
        t: floats(&r["t"]),
        q: rows(&r["positions"]),
        v: rows(&r["velocities"]),
        a: rows(&r["accelerations"]),
    };
    assert_eq!(t.q.len(), t.t.len());
    assert_eq!(t.v.len(), t.t.len());
    assert_eq!(t.a.len(), t.t.len());
    t
}

fn check_times(what: &str, tr: &Traj, t0: f64, t1: f64, dt: f64) {
    assert_eq!(tr.t[0], t0, "{what}: first sample at the start time");
    assert!(
        (tr.t[tr.t.len() - 1] - t1).abs() <= 1e-12 * t1.abs().max(1.0),
        "{what}: last sample at {t1}: {}",
        tr.t[tr.t.len() - 1]
    );
    for w in tr.t.windows(2) {
        assert!(
            w[1] > w[0] && w[1] - w[0] <= dt * (1.0 + 1e-9),
            "{what}: times {w:?}"
        );
    }
    let expected = ((t1 - t0) / dt - 1e-9).ceil() as usize + 1;
    assert_eq!(tr.t.len(), expected, "{what}: sample count");
}

/// Index of the sample at time `t` (a multiple of dt from t0).
fn at(tr: &Traj, t: f64) -> usize {
    tr.t.iter()
        .enumerate()
        .min_by(|a, b| (a.1 - t).abs().total_cmp(&(b.1 - t).abs()))
        .unwrap()
        .0
}

#[tokio::test]
async fn joint_trajectories_meet_their_boundary_conditions() {
    let srv = Server::start();
    let wp = vec![
        vec![0.0, 0.5, -0.5, 0.0, 0.3, 0.0],
        vec![0.4, 0.7, -0.2, 0.3, 0.6, -0.4],
        vec![0.9, 0.2, 0.1, -0.2, 0.9, 0.5],
    ];
    let times = [0.5, 1.5, 3.0];
    let vel = vec![
        vec![0.1, -0.2, 0.0, 0.3, 0.0, 0.1],
        vec![0.2, 0.0, 0.1, 0.0, 0.2, 0.0],
        vec![-0.1, 0.0, 0.2, 0.0, -0.3, 0.0],
    ];
    let acc = vec![
        vec![0.0, 0.1, 0.0, -0.2, 0.0, 0.0],
        vec![0.0; 6],
        vec![0.3, 0.0, 0.0, 0.0, 0.0, -0.1],
    ];
    let dt = 0.01;

    // cubic, default (zero) and given velocities
    for given in [false, true] {
        let mut req = json!({"kind": "cubic", "waypoints": wp, "times": times, "dt": dt});
        if given {
            req["velocities"] = json!(vel);
        }
        let tr = plan(&srv, &req).await;
        let what = format!("cubic (velocities given: {given})");
        check_times(&what, &tr, 0.5, 3.0, dt);
        let zeros = vec![0.0; 6];
        for (i, ti) in times.iter().enumerate() {
            let k = at(&tr, *ti);
            assert_close(&format!("{what}: waypoint {i}"), &tr.q[k], &wp[i], 1e-9);
            let v = if given { &vel[i] } else { &zeros };
            assert_close(
                &format!("{what}: velocity at waypoint {i}"),
                &tr.v[k],
                v,
                1e-9,
            );
        }
        assert_eq!(tr.q[0], wp[0], "{what}: exactly the first waypoint");
        assert_close(&what, &tr.q[tr.q.len() - 1], &wp[2], 1e-12);
    }

    // quintic with accelerations
    let tr = plan(
        &srv,
        &json!({"kind": "quintic", "waypoints": wp, "times": times, "dt": dt,
                "velocities": vel, "accelerations": acc}),
    )
    .await;
    check_times("quintic", &tr, 0.5, 3.0, dt);
    for (i, ti) in times.iter().enumerate() {
        let k = at(&tr, *ti);
        assert_close(&format!("quintic waypoint {i}"), &tr.q[k], &wp[i], 1e-9);
        assert_close(&format!("quintic velocity {i}"), &tr.v[k], &vel[i], 1e-9);
        assert_close(
            &format!("quintic acceleration {i}"),
            &tr.a[k],
            &acc[i],
            1e-8,
        );
    }

    // spline: through the vias, clamped end velocities, C2
    let ends = vec![vel[0].clone(), vel[2].clone()];
    let tr = plan(
        &srv,
        &json!({"kind": "spline", "waypoints": wp, "times": times, "dt": dt, "velocities": ends}),
    )
    .await;
    check_times("spline", &tr, 0.5, 3.0, dt);
    for (i, ti) in times.iter().enumerate() {
        assert_close(
            &format!("spline waypoint {i}"),
            &tr.q[at(&tr, *ti)],
            &wp[i],
            1e-9,
        );
    }
    assert_close("spline start velocity", &tr.v[0], &vel[0], 1e-9);
    assert_close("spline end velocity", &tr.v[tr.v.len() - 1], &vel[2], 1e-9);
    let amax = tr.a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for k in 1..tr.t.len() {
        let h = tr.t[k] - tr.t[k - 1];
        for j in 0..6 {
            // continuous velocity and acceleration across the via points
            assert!(
                (tr.v[k][j] - tr.v[k - 1][j]).abs() <= amax * h * 1.01 + 1e-12,
                "spline velocity jump at {k}"
            );
            assert!(
                (tr.a[k][j] - tr.a[k - 1][j]).abs() <= 0.2 * amax + 1e-9,
                "spline acceleration jump at {k}"
            );
            // the velocity is the derivative of the position
            let fd = (tr.q[k][j] - tr.q[k - 1][j]) / h;
            let mid = 0.5 * (tr.v[k][j] + tr.v[k - 1][j]);
            assert!(
                (fd - mid).abs() <= amax * h + 1e-9,
                "spline position/velocity at {k}"
            );
        }
    }

    // trapezoidal: limits respected, all joints finish together
    let vmax = [1.0, 0.8, 0.5, 1.2, 1.0, 2.0];
    let amax = [2.0, 1.5, 1.0, 3.0, 2.0, 4.0];
    let w2 = vec![wp[0].clone(), wp[2].clone()];
    let tr = plan(
        &srv,
        &json!({"kind": "trapezoidal", "waypoints": w2, "dt": dt,
                "max_velocity": vmax, "max_acceleration": amax}),
    )
    .await;
    // The least time of the slowest joint.
    let t_end = (0..6)
        .map(|j| {
            let d = (w2[1][j] - w2[0][j]).abs();
            if d >= vmax[j] * vmax[j] / amax[j] {
                d / vmax[j] + vmax[j] / amax[j]
            } else {
                2.0 * (d / amax[j]).sqrt()
            }
        })
        .fold(0.0, f64::max);
    check_times("trapezoidal", &tr, 0.0, t_end, dt);
    assert_eq!(tr.q[0], w2[0]);
    assert_close("trapezoidal end", &tr.q[tr.q.len() - 1], &w2[1], 1e-9);
    assert_close(
        "trapezoidal at rest at the start",
        &tr.v[0],
        &[0.0; 6],
        1e-12,
    );
    assert_close(
        "trapezoidal at rest at the end",
        &tr.v[tr.v.len() - 1],
        &[0.0; 6],
        1e-9,
    );
    for k in 0..tr.t.len() {
        for j in 0..6 {
            assert!(
                tr.v[k][j].abs() <= vmax[j] * (1.0 + 1e-9),
                "velocity limit, joint {j}, sample {k}"
            );
            assert!(
                tr.a[k][j].abs() <= amax[j] * (1.0 + 1e-9),
                "acceleration limit, joint {j}, sample {k}"
            );
        }
    }
    let n = tr.t.len();
    for j in 0..6 {
        let d = w2[1][j] - w2[0][j];
        if d.abs() > 1e-9 {
            // every moving joint is still moving just before the end, and
            // halfway it is moving the right way
            assert!(tr.v[n - 2][j] * d > 0.0, "joint {j} stopped early");
            assert!(tr.v[n / 2][j] * d > 0.0, "joint {j} direction");
            // monotone
            for k in 1..n {
                assert!(
                    (tr.q[k][j] - tr.q[k - 1][j]) * d >= -1e-12,
                    "joint {j} goes back at {k}"
                );
            }
        }
    }
}

#[tokio::test]
async fn sampling_ends_at_the_end_time_and_trapezoids_rest_at_vias() {
    let srv = Server::start();
    // A duration that is not a multiple of dt: the end time is the last
    // sample.
    let tr = plan(
        &srv,
        &json!({"kind": "cubic", "waypoints": [[0.0, 0.0], [1.0, -1.0]], "times": [0.0, 1.0], "dt": 0.3}),
    )
    .await;
    check_times("dt 0.3 over 1 s", &tr, 0.0, 1.0, 0.3);
    assert_eq!(tr.t.len(), 5);
    assert_close("end", &tr.q[4], &[1.0, -1.0], 1e-12);
    // dt longer than the duration: just the two ends.
    let tr = plan(
        &srv,
        &json!({"kind": "quintic", "waypoints": [[0.0], [2.0]], "times": [1.0, 2.0], "dt": 5.0}),
    )
    .await;
    assert_eq!(tr.t, vec![1.0, 2.0]);
    assert_close("ends", &[tr.q[0][0], tr.q[1][0]], &[0.0, 2.0], 1e-12);

    // Trapezoidal through a via: at rest there, each segment takes the
    // least time of its slowest joint.
    let wp = [[0.0, 0.0], [1.0, 0.5], [1.0, -0.5]];
    let tr = plan(
        &srv,
        &json!({"kind": "trapezoidal", "waypoints": wp, "dt": 0.01,
                "max_velocity": [1.0, 1.0], "max_acceleration": [1.0, 1.0]}),
    )
    .await;
    // segment 1: D = 1 = V²/A: T = 2 s; segment 2: D = 1 (joint 2): 2 s
    check_times("trapezoidal via", &tr, 0.0, 4.0, 0.01);
    let k = at(&tr, 2.0);
    assert_close("at the via", &tr.q[k], &wp[1], 1e-9);
    assert_close("at rest at the via", &tr.v[k], &[0.0, 0.0], 1e-9);
    assert_close("the end", &tr.q[tr.q.len() - 1], &wp[2], 1e-9);
    // joint 1 does not move in segment 2
    for row in &tr.q[k..] {
        assert!((row[0] - 1.0).abs() < 1e-9, "joint 1 moves after the via");
    }
    let vmax = tr.v.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(vmax <= 1.0 + 1e-9 && vmax > 0.99, "peak velocity {vmax}");

    // No motion at all: one sample.
    let tr = plan(
        &srv,
        &json!({"kind": "trapezoidal", "waypoints": [[0.3, 0.3], [0.3, 0.3]], "dt": 0.01,
                "max_velocity": [1.0, 1.0], "max_acceleration": [1.0, 1.0]}),
    )
    .await;
    assert_eq!(tr.t, vec![0.0]);
    assert_eq!(tr.q, vec![vec![0.3, 0.3]]);
}

#[tokio::test]
async fn joint_trajectory_errors_name_the_field() {
    let srv = Server::start();
    let w = |n: usize| -> Vec<Vec<f64>> { (0..n).map(|i| vec![i as f64 * 0.1; 3]).collect() };
    let cases = [
        (
            json!({"kind": "cubic", "waypoints": w(1), "times": [0.0], "dt": 0.01}),
            "waypoints",
        ),
        (
            json!({"kind": "cubic", "waypoints": w(3), "times": [0.0, 1.0, 1.0], "dt": 0.01}),
            "times[2]",
        ),
        (
            json!({"kind": "quintic", "waypoints": w(3), "times": [0.0, 2.0, 1.0], "dt": 0.01}),
            "times[2]",
        ),
        (
            json!({"kind": "cubic", "waypoints": w(2), "times": [0.0, 1.0, 2.0], "dt": 0.01}),
            "times",
        ),
        (
            json!({"kind": "cubic", "waypoints": w(2), "dt": 0.01}),
            "times",
        ),
        (
            json!({"kind": "cubic", "waypoints": [[0.0, 0.0, 0.0], [1.0, 1.0]], "times": [0.0, 1.0], "dt": 0.01}),
            "waypoints[1]",
        ),
        (
            json!({"kind": "cubic", "waypoints": w(2), "times": [0.0, 1.0], "dt": 0.0}),
            "dt",
        ),
        (
            json!({"kind": "spline", "waypoints": w(3), "times": [0.0, 1.0, 2.0], "dt": -0.01}),
            "dt",
        ),
        (
            json!({"kind": "cubic", "waypoints": w(2), "times": [0.0, 1.0], "dt": 0.01, "velocities": [[0.0, 0.0, 0.0]]}),
            "velocities",
        ),
        (
            json!({"kind": "trapezoidal", "waypoints": w(2), "dt": 0.01, "max_velocity": [1.0, 0.0, 1.0], "max_acceleration": [1.0, 1.0, 1.0]}),
            "max_velocity[1]",
        ),
        (
            json!({"kind": "trapezoidal", "waypoints": w(2), "dt": 0.01, "max_velocity": [1.0, 1.0, 1.0], "max_acceleration": [1.0, 1.0, -2.0]}),
            "max_acceleration[2]",
        ),
        (
            json!({"kind": "trapezoidal", "waypoints": w(2), "dt": 0.01, "max_velocity": [1.0, 1.0], "max_acceleration": [1.0, 1.0, 1.0]}),
            "max_velocity",
        ),
        (
            json!({"kind": "trapezoidal", "waypoints": w(2), "dt": 0.01, "max_acceleration": [1.0, 1.0, 1.0]}),
            "max_velocity",
        ),
        (
            json!({"kind": "cubic", "waypoints": w(2), "times": [0.0, 10000.0], "dt": 0.01}),
            "dt",
        ),
    ];
    for (req, field) in cases {
        let r = srv.post("/v1/trajectories", &req).await;
        assert_eq!(r.status, 422, "{req}: {}", r.text);
        expect_invalid(&r, field);
    }
}

// ---------------------------------------------------------------- Cartesian

async fn cartesian(srv: &Server, req: &Value) -> (Vec<f64>, Vec<Rigid>) {
    let r = expect_json(&srv.post("/v1/trajectories/cartesian", req).await, 200);
    let t = floats(&r["t"]);
    let poses: Vec<Rigid> = r["poses"]
        .as_array()
        .unwrap()
        .iter()
        .map(Rigid::of)
        .collect();
    assert_eq!(t.len(), poses.len());
    (t, poses)
}

#[tokio::test]
async fn cartesian_lines_and_arcs() {
    let srv = Server::start();
    let a = Rigid {
        r: zyz(&[0.1, 0.5, -0.3]),
        t: [300.0, -50.0, 300.0],
    };
    let b = Rigid {
        r: zyz(&[0.8, 1.0, 0.2]),
        t: [350.0, 100.0, 150.0],
    };
    // line
    let (t, p) = cartesian(
        &srv,
        &json!({"kind": "line", "poses": [a.to_json(), b.to_json()], "duration": 2.0, "dt": 0.01}),
    )
    .await;
    assert_eq!(t.len(), 201);
    assert_eq!((t[0], t[200]), (0.0, 2.0));
    for (x, y) in [(&p[0], &a), (&p[200], &b)] {
        let (dp, dr) = pose_gap(x, y);
        assert!(dp < 1e-9 && dr < 1e-12, "line ends: {dp} mm, {dr} rad");
    }
    let d: Vec<f64> = (0..3).map(|i| b.t[i] - a.t[i]).collect();
    let len = dist(&a.t, &b.t);
    for (k, x) in p.iter().enumerate() {
        // on the segment
        let rel: Vec<f64> = (0..3).map(|i| x.t[i] - a.t[i]).collect();
        let s = rel.iter().zip(&d).map(|(u, v)| u * v).sum::<f64>() / (len * len);
        assert!(
            (-1e-12..=1.0 + 1e-12).contains(&s),
            "line sample {k} beyond the ends"
        );
        let off: Vec<f64> = (0..3).map(|i| rel[i] - s * d[i]).collect();
        assert!(
            off.iter().map(|v| v * v).sum::<f64>().sqrt() < 1e-9,
            "line sample {k} off the line"
        );
    }
    // at rest at the ends, moving in the middle (quintic time law)
    assert!(dist(&p[1].t, &p[0].t) < 1e-3 * len);
    assert!(dist(&p[101].t, &p[100].t) > 1e-3 * len);

    // arc through via
    let via = [400.0, 20.0, 250.0];
    let (t, p) = cartesian(
        &srv,
        &json!({"kind": "arc", "poses": [a.to_json(), b.to_json()], "via": via, "duration": 3.0, "dt": 0.01}),
    )
    .await;
    assert_eq!(t.len(), 301);
    let (dp, dr) = pose_gap(&p[0], &a);
    assert!(dp < 1e-9 && dr < 1e-12, "arc start");
    let (dp, dr) = pose_gap(&p[300], &b);
    assert!(dp < 1e-9 && dr < 1e-12, "arc end");
    // The circumcircle of start, via, end, computed here.
    let (pa, pv, pb) = (a.t, via, b.t);
    let u: Vec<f64> = (0..3).map(|i| pv[i] - pa[i]).collect();
    let w: Vec<f64> = (0..3).map(|i| pb[i] - pa[i]).collect();
    let cross = |x: &[f64], y: &[f64]| {
        [
            x[1] * y[2] - x[2] * y[1],
            x[2] * y[0] - x[0] * y[2],
            x[0] * y[1] - x[1] * y[0],
        ]
    };
    let nn = cross(&u, &w);
    let n2: f64 = nn.iter().map(|v| v * v).sum();
    let uu: f64 = u.iter().map(|v| v * v).sum();
    let ww: f64 = w.iter().map(|v| v * v).sum();
    let m: Vec<f64> = (0..3).map(|i| w[i] * uu - u[i] * ww).collect();
    let rel = cross(&m, &nn);
    let centre: Vec<f64> = (0..3).map(|i| pa[i] + rel[i] / (2.0 * n2)).collect();
    let radius = dist(&centre, &pa);
    let nrm = n2.sqrt();
    let mut closest = f64::INFINITY;
    let mut spacing = 0.0f64;
    for (k, x) in p.iter().enumerate() {
        assert!(
            (dist(&x.t, &centre) - radius).abs() < 1e-9 * radius,
            "arc sample {k} off the circle"
        );
        let plane: f64 = (0..3).map(|i| (x.t[i] - pa[i]) * nn[i]).sum::<f64>() / nrm;
        assert!(plane.abs() < 1e-9, "arc sample {k} off the plane");
        closest = closest.min(dist(&x.t, &via));
        if k > 0 {
            spacing = spacing.max(dist(&x.t, &p[k - 1].t));
        }
    }
    assert!(
        closest <= 0.5 * spacing + 1e-9,
        "the arc passes {closest} mm from via (spacing {spacing} mm)"
    );

    // errors
    let poses = json!([a.to_json(), b.to_json()]);
    let collinear = [
        (a.t[0] + b.t[0]) / 2.0,
        (a.t[1] + b.t[1]) / 2.0,
        (a.t[2] + b.t[2]) / 2.0,
    ];
    for (req, field) in [
        (
            json!({"kind": "arc", "poses": poses, "duration": 2.0, "dt": 0.01}),
            "via",
        ),
        (
            json!({"kind": "arc", "poses": poses, "via": collinear, "duration": 2.0, "dt": 0.01}),
            "via",
        ),
        (
            json!({"kind": "arc", "poses": poses, "via": a.t, "duration": 2.0, "dt": 0.01}),
            "via",
        ),
        (
            json!({"kind": "line", "poses": poses, "via": via, "duration": 2.0, "dt": 0.01}),
            "via",
        ),
        (
            json!({"kind": "line", "poses": [a.to_json()], "duration": 2.0, "dt": 0.01}),
            "poses",
        ),
        (
            json!({"kind": "line", "poses": poses, "duration": 0.0, "dt": 0.01}),
            "duration",
        ),
        (
            json!({"kind": "line", "poses": poses, "duration": 2.0, "dt": 0.0}),
            "dt",
        ),
        (
            json!({"kind": "line", "poses": poses, "duration": 1e6, "dt": 0.001}),
            "dt",
        ),
    ] {
        let r = srv.post("/v1/trajectories/cartesian", &req).await;
        assert_eq!(r.status, 422, "{req}: {}", r.text);
        expect_invalid(&r, field);
    }
}
