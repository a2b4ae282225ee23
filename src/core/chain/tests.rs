use super::identification::{JointParameter, Parameter};
use super::*;
use crate::core::rotation;
use nalgebra::Matrix3xX;
use proptest::prelude::*;

#[test]
fn zebra_zero_home() {
    let p = zebra_zero().forward(&[0.0; 6]).unwrap();
    assert!((p.translation - Vector3::new(279.4, 0.0, 228.6)).norm() < 1e-12);
    assert!((p.rotation - Matrix3::identity()).amax() < 1e-15);
}

#[test]
fn wrong_joint_count_is_an_error() {
    assert!(zebra_zero().forward(&[0.0; 5]).is_err());
    assert!(zebra_zero()
        .forward(&[0.0, 0.0, 0.0, 0.0, 0.0, f64::NAN])
        .is_err());
}

#[test]
fn non_finite_beta_is_refused_by_name() {
    let mut j = zebra_zero().joints;
    j[2].beta = Some(f64::INFINITY);
    let e = Chain::new(Convention::Standard, j, Pose::identity(), Pose::identity()).unwrap_err();
    assert_eq!(
        e,
        Error::invalid("joints[2].beta", "must be a finite number")
    );
}

/// β = 0 present transforms exactly as β absent, and a β changes the pose.
#[test]
fn zero_beta_is_no_beta() {
    for conv in [Convention::Standard, Convention::Modified] {
        let plain = Chain::new(
            conv,
            zebra_zero().joints,
            Pose::identity(),
            Pose::identity(),
        )
        .unwrap();
        let mut j = plain.joints.clone();
        j[1].beta = Some(0.0);
        let zero = plain
            .with(j.clone(), Pose::identity(), Pose::identity())
            .unwrap();
        j[1].beta = Some(1e-3);
        let tilted = plain.with(j, Pose::identity(), Pose::identity()).unwrap();
        let q = [0.3, -0.5, 0.9, 1.1, -0.4, 2.0];
        let (a, ja) = plain.forward_and_jacobian(&q).unwrap();
        let (b, jb) = zero.forward_and_jacobian(&q).unwrap();
        assert!(!plain.has_beta() && zero.has_beta());
        assert!((a.rotation - b.rotation).amax() < 1e-15);
        assert!((a.translation - b.translation).amax() < 1e-12);
        assert!((ja - jb).amax() < 1e-12);
        let c = tilted.forward(&q).unwrap();
        assert!((a.translation - c.translation).norm() > 0.1);
    }
}

pub(crate) fn random_chain(
    conv: Convention,
    kinds: Vec<bool>,
    params: Vec<(f64, f64, f64, f64)>,
    betas: Vec<Option<f64>>,
) -> Chain {
    let joints = kinds
        .iter()
        .zip(params)
        .zip(betas)
        .map(|((pris, (a, al, d, off)), beta)| {
            let mut j = if *pris {
                Joint::prismatic(a, al, d / 100.0)
            } else {
                Joint::revolute(a, al, d)
            };
            j.offset = off;
            j.beta = beta;
            j
        })
        .collect();
    let base = Pose::new(
        rotation::exp_so3(&Vector3::new(0.1, -0.2, 0.3)),
        Vector3::new(10.0, -5.0, 30.0),
    );
    let tool = Pose::new(
        rotation::exp_so3(&Vector3::new(-0.3, 0.1, 0.2)),
        Vector3::new(0.0, 5.0, 80.0),
    );
    Chain::new(conv, joints, base, tool).unwrap()
}

/// A random 6-joint chain of either convention and joint kinds, some
/// joints with a β, with a joint vector.
fn any_chain_and_joints() -> impl Strategy<Value = (Chain, Vec<f64>)> {
    (
        any::<bool>(),
        proptest::collection::vec(any::<bool>(), 6),
        proptest::collection::vec(
            (
                -300.0..300.0f64,
                -3.0..3.0f64,
                -300.0..300.0f64,
                -1.0..1.0f64,
            ),
            6,
        ),
        proptest::collection::vec(proptest::option::of(-0.5..0.5f64), 6),
        proptest::collection::vec(-3.0..3.0f64, 6),
    )
        .prop_map(|(modified, kinds, params, betas, q)| {
            let conv = if modified {
                Convention::Modified
            } else {
                Convention::Standard
            };
            (random_chain(conv, kinds, params, betas), q)
        })
}

/// The chain with one parameter moved by `h` (base rotation: on the left).
fn moved(chain: &Chain, p: Parameter, h: f64) -> Chain {
    let mut joints = chain.joints.clone();
    let mut base = chain.base_from_link0;
    let mut tool = chain.flange_from_tool;
    match p {
        Parameter::Joint { joint, parameter } => {
            let v = joints[joint].parameter(parameter);
            joints[joint].set_parameter(parameter, v + h);
        }
        Parameter::BasePosition(k) => base.translation[k] += h,
        Parameter::BaseRotation(k) => {
            base.rotation = rotation::exp_so3(&Vector3::ith(k, h)) * base.rotation
        }
        Parameter::ToolPosition(k) => tool.translation[k] += h,
    }
    chain.with(joints, base, tool).unwrap()
}

proptest! {
    #[test]
    fn fast_product_equals_link_matrices((chain, q) in any_chain_and_joints()) {
        let mut t = chain.base_from_link0;
        for (i, qi) in q.iter().enumerate() {
            t = t.compose(&chain.link(i, *qi));
        }
        let t = t.compose(&chain.flange_from_tool);
        let f = chain.forward(&q).unwrap();
        prop_assert!((t.rotation - f.rotation).amax() < 1e-13);
        prop_assert!((t.translation - f.translation).amax() < 1e-10);
    }

    #[test]
    fn jacobian_matches_finite_differences((chain, q) in any_chain_and_joints()) {
        let (p0, jac) = chain.forward_and_jacobian(&q).unwrap();
        for i in 0..6 {
            let h = 1e-6;
            let mut qp = q.clone(); qp[i] += h;
            let mut qm = q.clone(); qm[i] -= h;
            let pp = chain.forward(&qp).unwrap();
            let pm = chain.forward(&qm).unwrap();
            let dv = (pp.translation - pm.translation) / (2.0 * h);
            let dr = (pp.rotation - pm.rotation) / (2.0 * h) * p0.rotation.transpose();
            let dw = Vector3::new(dr[(2, 1)], dr[(0, 2)], dr[(1, 0)]);
            for k in 0..3 {
                prop_assert!((dv[k] - jac[(k, i)]).abs() < 1e-4, "v {} {} {}", i, dv[k], jac[(k, i)]);
                prop_assert!((dw[k] - jac[(3 + k, i)]).abs() < 1e-6, "w {} {} {}", i, dw[k], jac[(3 + k, i)]);
            }
        }
    }

    /// The analytic identification Jacobian against central differences of
    /// the tool position, every parameter (joint, base, tool).
    #[test]
    fn identification_jacobian_matches_central_differences((chain, q) in any_chain_and_joints()) {
        let params = chain.identification_parameters();
        let mut jac = Matrix3xX::zeros(params.len());
        let m = chain.tool_position_and_identification_jacobian(&q, &mut jac);
        prop_assert!((m - chain.forward(&q).unwrap().translation).amax() < 1e-10);
        let scale = 1.0 + m.norm();
        for (c, p) in params.iter().enumerate() {
            let h = if p.is_angle(&chain) { 1e-6 } else { 1e-4 };
            let mp = moved(&chain, *p, h).forward(&q).unwrap().translation;
            let mm = moved(&chain, *p, -h).forward(&q).unwrap().translation;
            let fd = (mp - mm) / (2.0 * h);
            let an = jac.column(c).into_owned();
            prop_assert!((fd - an).amax() < 1e-6 * scale, "{}: fd {:?} analytic {:?}", p.name(), fd, an);
        }
    }
}

#[test]
fn parameter_names_round_trip() {
    let mut j = zebra_zero().joints;
    j[1].beta = Some(0.0);
    j[4] = Joint::prismatic(1.0, 0.2, 0.3);
    let chain = Chain::new(Convention::Standard, j, Pose::identity(), Pose::identity()).unwrap();
    let params = chain.identification_parameters();
    assert_eq!(params.len(), 6 * 4 + 1 + 9);
    for p in &params {
        assert_eq!(
            Parameter::parse(&p.name(), &chain),
            Some(*p),
            "{}",
            p.name()
        );
    }
    assert_eq!(params[8].name(), "joints[1].beta");
    assert_eq!(
        Parameter::parse("joints[4].theta", &chain),
        Some(Parameter::Joint {
            joint: 4,
            parameter: JointParameter::Theta
        })
    );
    for bad in [
        "joints[0].beta",
        "joints[4].d",
        "joints[6].a",
        "joints[01].a",
        "joints[].a",
        "joints[-1].a",
        "joints[1].b",
        "base.position.w",
        "base.rotation",
        "tool.rotation.x",
        "tool",
        "",
    ] {
        assert_eq!(Parameter::parse(bad, &chain), None, "{bad}");
    }
}

/// A robot of the vector files (tests/data/kinematic/make_vectors.py).
pub(crate) fn robot_of(v: &serde_json::Value) -> Chain {
    use crate::core::test_support::floats;
    let conv = match v["convention"].as_str().unwrap() {
        "standard" => Convention::Standard,
        _ => Convention::Modified,
    };
    let num = |j: &serde_json::Value, k: &str| j.get(k).and_then(|x| x.as_f64());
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
            a: num(j, "a").unwrap(),
            alpha: num(j, "alpha").unwrap(),
            d: num(j, "d").unwrap_or(0.0),
            theta: num(j, "theta").unwrap_or(0.0),
            offset: num(j, "offset").unwrap_or(0.0),
            beta: num(j, "beta"),
            limits: j.get("limits").map(|l| {
                let l = floats(l);
                [l[0], l[1]]
            }),
        })
        .collect();
    let pose = |m: &serde_json::Value| {
        let rows: Vec<Vec<f64>> = m.as_array().unwrap().iter().map(floats).collect();
        Pose::new(
            Matrix3::from_fn(|i, k| rows[i][k]),
            Vector3::new(rows[0][3], rows[1][3], rows[2][3]),
        )
    };
    Chain::new(conv, joints, pose(&v["base"]), pose(&v["tool"])).unwrap()
}

/// A JSON file of tests/data/kinematic.
pub(crate) fn kinematic_vectors(name: &str) -> serde_json::Value {
    let path = format!("{}/tests/data/kinematic/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

/// Poses and geometric Jacobians of random chains with β (both conventions,
/// revolute and prismatic, base and tool) from the independent generator
/// (numpy 4x4 products, checked there against roboticstoolbox's ETS).
#[test]
fn forward_and_jacobian_match_the_independent_vectors() {
    use crate::core::test_support::floats;
    let v = kinematic_vectors("fk_vectors.json");
    let mut checked = 0;
    let mut with_beta = 0;
    for case in v["cases"].as_array().unwrap() {
        let chain = robot_of(&case["robot"]);
        with_beta += usize::from(chain.has_beta());
        for s in case["samples"].as_array().unwrap() {
            let q = floats(&s["joints"]);
            let rows: Vec<Vec<f64>> = s["pose"].as_array().unwrap().iter().map(floats).collect();
            let jrows: Vec<Vec<f64>> = s["jacobian"]
                .as_array()
                .unwrap()
                .iter()
                .map(floats)
                .collect();
            let (pose, jac) = chain.forward_and_jacobian(&q).unwrap();
            for (i, row) in rows.iter().take(3).enumerate() {
                assert!((pose.translation[i] - row[3]).abs() < 1e-9);
                for (k, x) in row.iter().take(3).enumerate() {
                    assert!((pose.rotation[(i, k)] - x).abs() < 1e-9);
                }
            }
            for (i, row) in jrows.iter().enumerate() {
                for (k, x) in row.iter().enumerate() {
                    assert!(
                        (jac[(i, k)] - x).abs() < 1e-9,
                        "{i} {k} {} {x}",
                        jac[(i, k)]
                    );
                }
            }
            // the link matrices multiply to the same pose
            let mut t = chain.base_from_link0;
            for (i, qi) in q.iter().enumerate() {
                t = t.compose(&chain.link(i, *qi));
            }
            let t = t.compose(&chain.flange_from_tool);
            assert!((t.translation - pose.translation).amax() < 1e-9);
            checked += 1;
        }
    }
    assert_eq!(checked, 64);
    assert!(with_beta >= 12, "{with_beta}");
}
