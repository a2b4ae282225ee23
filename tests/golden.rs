//! Golden vectors from independent libraries (../shared/reference): forward
//! kinematics and Jacobians (Robotics Toolbox), rotations (SciPy), point
//! registration (SciPy least squares), the thesis' worked example.

use nalgebra::{Matrix3, Vector3};
use serde_json::Value;

use recal::core::calib::points::{self, Options, Parameterization, Solver};
use recal::core::chain::{Chain, Convention, Joint, JointKind};
use recal::core::pose::Pose;
use recal::core::rotation;
use recal::core::Error;

include!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/support/reference_path.rs"
));

fn reference(name: &str) -> Value {
    let path = reference_path(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(f(&v[0]), f(&v[1]), f(&v[2]))
}

fn mat3(v: &Value) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| f(&v[i][j]))
}

fn points(v: &Value) -> Vec<Vector3<f64>> {
    v.as_array().unwrap().iter().map(vec3).collect()
}

fn chain_of(robot: &Value) -> Chain {
    let convention = match robot["convention"].as_str().unwrap() {
        "standard" => Convention::Standard,
        "modified" => Convention::Modified,
        other => panic!("{other}"),
    };
    let joints = robot["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| Joint {
            kind: match j["type"].as_str().unwrap() {
                "revolute" => JointKind::Revolute,
                _ => JointKind::Prismatic,
            },
            a: f(&j["a"]),
            alpha: f(&j["alpha"]),
            d: j.get("d").map(f).unwrap_or(0.0),
            theta: j.get("theta").map(f).unwrap_or(0.0),
            offset: j.get("offset").map(f).unwrap_or(0.0),
            beta: j.get("beta").map(f),
            limits: j.get("limits").map(|l| [f(&l[0]), f(&l[1])]),
        })
        .collect();
    Chain::new(convention, joints, Pose::identity(), Pose::identity()).unwrap()
}

fn check_fk(file: &str) {
    let r = reference(file);
    let chain = chain_of(&r["robot"]);
    let cases = r["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for (k, c) in cases.iter().enumerate() {
        let q: Vec<f64> = c["joints"].as_array().unwrap().iter().map(f).collect();
        let (pose, jac) = chain.forward_and_jacobian(&q).unwrap();
        let p = vec3(&c["pose"]["position"]);
        assert!(
            (pose.translation - p).amax() < 1e-6,
            "{file} case {k}: {} vs {p}",
            pose.translation
        );
        let m = mat3(&c["pose"]["matrix"]);
        assert!(
            (pose.rotation - m).amax() < 1e-9,
            "{file} case {k} rotation"
        );
        let qr = c["pose"]["quaternion"].as_array().unwrap();
        let q_ours = pose.quaternion();
        for i in 0..4 {
            assert!(
                (q_ours[i] - f(&qr[i])).abs() < 1e-9,
                "{file} case {k} quaternion"
            );
        }
        let jr = c["jacobian"].as_array().unwrap();
        for (row, jrow) in jr.iter().enumerate() {
            for (col, v) in jrow.as_array().unwrap().iter().enumerate() {
                assert!(
                    (jac[(row, col)] - f(v)).abs() < 1e-6,
                    "{file} case {k} J[{row},{col}]"
                );
            }
        }
    }
}

#[test]
fn forward_kinematics_zebra_zero() {
    check_fk("fk_zebra_zero.json");
    // the built-in model is the same robot
    let r = reference("fk_zebra_zero.json");
    let ours = recal::core::chain::zebra_zero();
    let theirs = chain_of(&r["robot"]);
    let q = [0.3, -0.2, 0.9, 1.1, -0.4, 2.0];
    let (a, b) = (ours.forward(&q).unwrap(), theirs.forward(&q).unwrap());
    assert!((a.translation - b.translation).amax() < 1e-12);
}

#[test]
fn forward_kinematics_puma560() {
    check_fk("fk_puma560.json");
}

#[test]
fn rotations() {
    let r = reference("rotations.json");
    for (k, c) in r["cases"].as_array().unwrap().iter().enumerate() {
        let e = [
            f(&c["euler_zyz"][0]),
            f(&c["euler_zyz"][1]),
            f(&c["euler_zyz"][2]),
        ];
        let m = mat3(&c["matrix"]);
        let q: Vec<f64> = c["quaternion"].as_array().unwrap().iter().map(f).collect();
        let from_euler = rotation::matrix_from_euler_zyz(e);
        assert!((from_euler - m).amax() < 1e-9, "case {k}: euler -> matrix");
        let q_ours = rotation::quaternion_from_matrix(&m);
        for i in 0..4 {
            assert!(
                (q_ours[i] - q[i]).abs() < 1e-9,
                "case {k}: matrix -> quaternion {q_ours:?} vs {q:?}"
            );
        }
        let m_q = rotation::matrix_from_quaternion([q[0], q[1], q[2], q[3]]).unwrap();
        assert!((m_q - m).amax() < 1e-9, "case {k}: quaternion -> matrix");
        let e_ours = rotation::euler_zyz_from_matrix(&m);
        let want = &c["euler_zyz_from_matrix"];
        for i in 0..3 {
            assert!(
                (e_ours[i] - f(&want[i])).abs() < 1e-9,
                "case {k}: matrix -> euler {e_ours:?} vs {want}"
            );
        }
        if c["singular"].as_bool().unwrap() {
            assert_eq!(e_ours[2], 0.0, "case {k}: psi = 0 at the singularity");
        }
    }
}

#[test]
fn thesis_worked_example() {
    let r = reference("zebra_zero.json");
    let t = &r["truth"];
    let e = [
        f(&t["euler_zyz"][0]),
        f(&t["euler_zyz"][1]),
        f(&t["euler_zyz"][2]),
    ];
    let base_from_current = Pose::new(rotation::matrix_from_euler_zyz(e), vec3(&t["position"]));
    let w = &r["worked_example"];
    let current = base_from_current
        .inverse()
        .transform_point(&vec3(&w["original"]));
    assert!((current - vec3(&w["current_exact"])).amax() < 1e-5);
    // The thesis prints x = 157.24 where 157.2507 is exact: its figures are
    // good to about 0.02 mm.
    assert!((current - vec3(&w["current"])).amax() < 0.02);
}

fn all_options() -> Vec<Options> {
    let mut out = vec![Options {
        solver: Solver::ClosedForm,
        ..Options::default()
    }];
    for solver in [Solver::GaussNewton, Solver::LevenbergMarquardt] {
        for parameterization in [Parameterization::EulerZyz, Parameterization::Quaternion] {
            out.push(Options {
                solver,
                parameterization,
                ..Options::default()
            });
        }
    }
    out.push(Options {
        solver: Solver::GaussNewton,
        armijo: true,
        ..Options::default()
    });
    out.push(Options {
        solver: Solver::GaussNewton,
        step: 0.5,
        stopping: recal::core::lsq::Stopping {
            max_iterations: 200,
            tolerance: 1e-12,
        },
        ..Options::default()
    });
    out
}

#[test]
fn registration_reaches_the_least_squares_optimum() {
    let r = reference("registration.json");
    for c in r["cases"].as_array().unwrap() {
        let label = c["label"].as_str().unwrap();
        let original = points(&c["original"]);
        let current = points(&c["current"]);
        let opt = &c["least_squares_optimum"];
        // the matrix in the file is 4x4: its rotation block
        let want = Pose::new(mat3(&opt["matrix"]), vec3(&opt["position"]));
        for o in all_options() {
            let e = points::estimate(&original, &current, &o).unwrap();
            let (dp, dr) = e.base_from_current.distance(&want);
            assert!(
                dp < 1e-6 && dr < 1e-9,
                "{label} {:?}/{:?}: {dp} mm {dr} rad",
                o.solver,
                o.parameterization
            );
            assert!(e.converged, "{label} {:?}", o.solver);
            let rms = f(&c["residual_rms_mm"]);
            assert!(
                (e.quality.residual_rms - rms).abs() < 1e-6 * rms.max(1.0),
                "{label}: rms {} vs {rms}",
                e.quality.residual_rms
            );
        }
    }
}

#[test]
fn registration_rejects_degenerate_input() {
    let r = reference("registration.json");
    for c in r["degenerate"].as_array().unwrap() {
        let original = points(&c["original"]);
        let current = points(&c["current"]);
        for o in all_options() {
            match points::estimate(&original, &current, &o) {
                Err(Error::Degenerate { reason, .. }) => {
                    assert!(reason.contains("collinear"), "{reason}")
                }
                other => panic!("{}: expected degenerate, got {other:?}", c["label"]),
            }
        }
    }
}

#[test]
fn covariance_matches_the_scatter_of_noisy_estimates() {
    // The reported covariance σ²(JᵀJ)⁻¹ against the empirical covariance of
    // many noisy estimates on the thesis grid (Gaussian noise 0.5 mm).
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let r = reference("zebra_zero.json");
    let grid = points(&r["grid"]);
    let t = &r["truth"];
    let e = [
        f(&t["euler_zyz"][0]),
        f(&t["euler_zyz"][1]),
        f(&t["euler_zyz"][2]),
    ];
    let truth = Pose::new(rotation::matrix_from_euler_zyz(e), vec3(&t["position"]));
    let current: Vec<_> = grid
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let normal = Normal::new(0.0, 0.5).unwrap();
    let trials = 2000;
    let mut sum_sq = 0.0;
    let mut reported = 0.0;
    for _ in 0..trials {
        let noisy: Vec<_> = grid
            .iter()
            .map(|p| {
                p + Vector3::new(
                    normal.sample(&mut rng),
                    normal.sample(&mut rng),
                    normal.sample(&mut rng),
                )
            })
            .collect();
        let est = points::estimate(&noisy, &current, &Options::default()).unwrap();
        sum_sq += (est.base_from_current.translation - truth.translation).norm_squared();
        reported += est.quality.covariance.fixed_view::<3, 3>(0, 0).trace();
    }
    let empirical = (sum_sq / trials as f64).sqrt();
    let predicted = (reported / trials as f64).sqrt();
    // 2000 trials: sampling error of an RMS ~ 1/sqrt(2·2000·3) ≈ 1%.
    assert!(
        (empirical / predicted - 1.0).abs() < 0.05,
        "empirical {empirical} vs predicted {predicted}"
    );
}
