use super::*;
use crate::core::chain::tests::{kinematic_vectors, robot_of};
use crate::core::test_support::{floats, vec3};
use nalgebra::{DMatrix, Matrix3, Matrix3xX, Vector3};

fn samples_of(v: &serde_json::Value) -> Vec<Sample> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| Sample {
            joints: floats(&s["joints"]),
            position: vec3(&s["position"]),
        })
        .collect()
}

fn true_positions(v: &serde_json::Value) -> Vec<Vector3<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|s| vec3(&s["true_position"]))
        .collect()
}

fn names(v: &serde_json::Value) -> Vec<String> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap().to_string())
        .collect()
}

/// (a) Noise-free data with errors in every parameter class: validation
/// positions predicted to 1e-6 mm, the unidentifiable set that of the
/// model's structure (and of the hand derivation in the generator).
#[test]
fn noise_free_recovery() {
    for file in ["kinematic_standard.json", "kinematic_modified.json"] {
        let v = kinematic_vectors(file);
        let nominal = robot_of(&v["nominal"]);
        let samples = samples_of(&v["samples"]);
        let validation = samples_of(&v["validation"]);
        let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
        let e = estimate(
            &nominal,
            &samples,
            &validation,
            &refine,
            &Options::default(),
        )
        .unwrap();
        for u in &e.unidentifiable {
            println!(
                "{file} {}: {} {:?} {:e}",
                u.name, u.reason, u.partners, u.relative_effect
            );
        }
        let mut got: Vec<String> = e.unidentifiable.iter().map(|u| u.name.clone()).collect();
        got.sort();
        let mut want = names(&v["unidentifiable"]);
        want.sort();
        assert_eq!(got, want, "{file}");
        for u in &e.unidentifiable {
            assert!(u.structural, "{file} {}: {}", u.name, u.reason);
        }
        let s = structure(&nominal, &refine).unwrap();
        let mut st: Vec<String> = s.dropped.iter().map(|d| refine[d.index].name()).collect();
        st.sort();
        assert_eq!(st, want);
        let truth = true_positions(&v["validation"]);
        let worst = validation
            .iter()
            .zip(&truth)
            .map(|(s, t)| (e.robot.forward(&s.joints).unwrap().translation - t).norm())
            .fold(0.0, f64::max);
        println!(
            "{file}: {} identified, before {:?} after {:?} validation {:?} -> {:?}, worst {worst:e}, cond {:.1}, iterations {}",
            e.parameters.len(),
            e.before,
            e.after,
            e.validation_before,
            e.validation_after,
            e.condition_number,
            e.iterations
        );
        println!("sv {:?}", e.relative_singular_values);
        assert!(worst < 1e-6, "{file}: {worst:e}");
        assert!(e.after.max < 1e-6);
    }
}

/// (b) With 0.02 mm noise: the same identifiable set as the generic solver
/// was given (scipy least squares, numerically differentiated, in the
/// generator), a validation RMS within 5% of its, at most half the nominal
/// model's, and the same parameters.
#[test]
fn noisy_data_match_a_generic_solver() {
    let v = kinematic_vectors("kinematic_noisy.json");
    let nominal = robot_of(&v["nominal"]);
    let samples = samples_of(&v["samples"]);
    let validation = samples_of(&v["validation"]);
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let e = estimate(
        &nominal,
        &samples,
        &validation,
        &refine,
        &Options::default(),
    )
    .unwrap();
    for u in &e.unidentifiable {
        println!("{}: {} ({:e})", u.name, u.reason, u.relative_effect);
    }
    println!(
        "sv {:?} tol {:e}",
        e.relative_singular_values, e.relative_tolerance
    );
    let mut got: Vec<String> = e.unidentifiable.iter().map(|u| u.name.clone()).collect();
    got.sort();
    let mut want = names(&v["unidentifiable"]);
    want.sort();
    assert_eq!(got, want);
    let identified: Vec<String> = e.parameters.iter().map(|p| p.name.clone()).collect();
    assert_eq!(identified, names(&v["identified"]));
    let g = &v["generic"];
    let generic_rms = g["validation_rms"].as_f64().unwrap();
    let nominal_rms = v["nominal_fit"]["validation_rms"].as_f64().unwrap();
    let ours = e.validation_after.unwrap().rms;
    println!(
        "validation RMS: ours {ours:.6} mm, generic {generic_rms:.6} mm, nominal {nominal_rms:.6} mm (ours before {:.6}); sample RMS ours {:.6} generic {:.6}; sigma {:.5}; cond {:.1}; iterations {}",
        e.validation_before.unwrap().rms,
        e.after.rms,
        g["sample_rms"].as_f64().unwrap(),
        e.sigma,
        e.condition_number,
        e.iterations
    );
    assert!(ours <= 1.05 * generic_rms, "{ours} vs {generic_rms}");
    assert!(ours <= 0.5 * nominal_rms, "{ours} vs {nominal_rms}");
    // our "before" is the nominal joints with base and tool fitted, as the
    // generator's nominal fit
    let before = e.validation_before.unwrap().rms;
    assert!(
        (before - nominal_rms).abs() < 1e-6 * nominal_rms,
        "{before} {nominal_rms}"
    );
    // the same optimum: every parameter within a thousandth of its std
    for p in &e.parameters {
        let theirs = g["parameters"][&p.name].as_f64().unwrap();
        assert!(
            (p.estimated - theirs).abs() <= 1e-3 * p.std,
            "{}: {} vs {} (std {})",
            p.name,
            p.estimated,
            theirs,
            p.std
        );
    }
}

use crate::core::calib::kinematic::advice::{advise, observability_index, PRIOR_INFORMATION};
use crate::core::motion::ik::{inverse, IkOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The true robot of a vector file in the instrument's frame: the true
/// joints, the instrument's view of the base, the true tool point.
fn truth_of(v: &serde_json::Value) -> Chain {
    let t = robot_of(&v["truth"]);
    let rows: Vec<Vec<f64>> = v["instrument_from_base"]
        .as_array()
        .unwrap()
        .iter()
        .map(floats)
        .collect();
    let base = Pose::new(
        Matrix3::from_fn(|i, k| rows[i][k]),
        Vector3::new(rows[0][3], rows[1][3], rows[2][3]),
    );
    t.with(
        t.joints.clone(),
        base,
        Pose::from_translation(vec3(&v["true_tool"])),
    )
    .unwrap()
}

fn noisy(truth: &Chain, joints: &[Vec<f64>], sigma: f64, rng: &mut ChaCha8Rng) -> Vec<Sample> {
    joints
        .iter()
        .map(|q| {
            let e: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(rng));
            Sample {
                joints: q.clone(),
                position: truth.forward(q).unwrap().translation + Vector3::from(e) * sigma,
            }
        })
        .collect()
}

#[test]
fn the_vectors_truth_is_the_rust_truth() {
    let v = kinematic_vectors("kinematic_noisy.json");
    let truth = truth_of(&v);
    for s in v["samples"].as_array().unwrap() {
        let p = truth.forward(&floats(&s["joints"])).unwrap().translation;
        assert!((p - vec3(&s["true_position"])).norm() < 1e-9);
    }
}

#[test]
fn refine_lists() {
    let v = kinematic_vectors("kinematic_standard.json");
    let chain = robot_of(&v["nominal"]);
    let all = parse_refine(&chain, &DEFAULT_REFINE).unwrap();
    assert_eq!(all, chain.identification_parameters());
    assert_eq!(all.len(), 6 * 4 + 1 + 9);
    let some = parse_refine(
        &chain,
        &[
            "tool.position.z",
            "joints[1].beta",
            "tool",
            "base.rotation.y",
        ],
    )
    .unwrap();
    let names: Vec<String> = some.iter().map(|p| p.name()).collect();
    assert_eq!(
        names,
        [
            "joints[1].beta",
            "base.rotation.y",
            "tool.position.x",
            "tool.position.y",
            "tool.position.z"
        ]
    );
    let err = |list: &[&str]| match parse_refine(&chain, list) {
        Err(Error::InvalidInput { field, reason }) => (field, reason),
        other => panic!("{other:?}"),
    };
    let (f, r) = err(&["joints", "joints[0].beta"]);
    assert_eq!(f, "refine[1]");
    assert!(r.contains("joints[0] has no `beta`"), "{r}");
    let (f, r) = err(&["links"]);
    assert_eq!(f, "refine[0]");
    assert!(r.contains("unknown parameter `links`"), "{r}");
    let (_, r) = err(&["joints[6].a"]);
    assert!(r.contains("the robot has 6 joints"), "{r}");
    let (_, r) = err(&["joints[1].theta"]);
    assert!(r.contains("revolute"), "{r}");
    let (f, _) = err(&[]);
    assert_eq!(f, "refine");
}

#[test]
fn bad_input_is_named() {
    let v = kinematic_vectors("kinematic_standard.json");
    let chain = robot_of(&v["nominal"]);
    let mut samples = samples_of(&v["samples"]);
    let refine = parse_refine(&chain, &DEFAULT_REFINE).unwrap();
    let o = Options::default();
    let mut bad = samples.clone();
    bad[3].position.y = f64::NAN;
    assert_eq!(
        estimate(&chain, &bad, &[], &refine, &o).unwrap_err(),
        Error::invalid("samples[3].position[1]", "must be a finite number")
    );
    let mut bad = samples.clone();
    bad[4].joints.pop();
    assert!(matches!(
        estimate(&chain, &bad, &[], &refine, &o),
        Err(Error::InvalidInput { field, .. }) if field == "samples[4].joints"
    ));
    let mut val = samples.clone();
    val[1].joints[2] = f64::INFINITY;
    assert!(matches!(
        estimate(&chain, &samples, &val, &refine, &o),
        Err(Error::InvalidInput { field, .. }) if field == "validation[1].joints[2]"
    ));
    // 27 identifiable parameters: 9 samples (27 coordinates) are too few
    samples.truncate(9);
    match estimate(&chain, &samples, &[], &refine, &o).unwrap_err() {
        Error::Degenerate {
            given,
            needed,
            reason,
            ..
        } => {
            assert_eq!((given, needed), (Some(9), Some(10)));
            assert!(reason.contains("27 identifiable parameters"), "{reason}");
        }
        other => panic!("{other}"),
    }
    let noise = Options {
        noise: Some(0.0),
        ..o
    };
    assert!(matches!(
        estimate(&chain, &samples_of(&v["samples"]), &[], &refine, &noise),
        Err(Error::InvalidInput { field, .. }) if field == "noise"
    ));
}

/// β where the axes are far from parallel is allowed but warned about,
/// and the redundancy it brings is reported, not fitted.
#[test]
fn beta_on_non_parallel_axes_is_warned() {
    let v = kinematic_vectors("kinematic_standard.json");
    let mut chain = robot_of(&v["nominal"]);
    let mut j = chain.joints.clone();
    j[0].beta = Some(0.0); // axes 1 and 2 are perpendicular
    chain = chain
        .with(j, chain.base_from_link0, chain.flange_from_tool)
        .unwrap();
    let w = beta_warnings(&chain);
    assert_eq!(w.len(), 1);
    assert_eq!(w[0].field, "joints[0].beta");
    assert!(
        w[0].reason.contains("1.571 rad from parallel"),
        "{}",
        w[0].reason
    );
    let refine = parse_refine(&chain, &DEFAULT_REFINE).unwrap();
    let e = estimate(
        &chain,
        &samples_of(&v["samples"]),
        &[],
        &refine,
        &Options::default(),
    )
    .unwrap();
    assert_eq!(e.warnings, w);
    let names: Vec<&str> = e.unidentifiable.iter().map(|u| u.name.as_str()).collect();
    assert!(names.contains(&"joints[0].beta"), "{names:?}");
    // the parallel pair's β is not warned about
    assert!(beta_warnings(&robot_of(&v["nominal"])).is_empty());
}

/// The linearised (hat-matrix) leave-one-out errors against real refits
/// without each sample.
#[test]
fn linearised_leave_one_out_agrees_with_refits() {
    let v = kinematic_vectors("kinematic_noisy.json");
    let nominal = robot_of(&v["nominal"]);
    let samples = samples_of(&v["samples"]);
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let e = estimate(&nominal, &samples, &[], &refine, &Options::default()).unwrap();
    let mut worst: f64 = 0.0;
    for k in 0..12 {
        let others: Vec<Sample> = samples
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != k)
            .map(|(_, s)| s.clone())
            .collect();
        let refit = estimate(&nominal, &others, &[], &refine, &Options::default()).unwrap();
        let real = (refit.robot.forward(&samples[k].joints).unwrap().translation
            - samples[k].position)
            .norm();
        let lin = e.leave_one_out.errors[k].unwrap();
        worst = worst.max((lin - real).abs() / real);
        println!("sample {k}: refit {real:.6} mm, linearised {lin:.6} mm");
    }
    assert!(worst < 1e-3, "worst relative difference {worst}");
    assert!(e.leave_one_out.loo_rms > e.after.rms);
}

/// Refining only the tool point, with the rest of the model right: the
/// base is the model's own and only the tool moves.
#[test]
fn only_the_tool() {
    let v = kinematic_vectors("kinematic_standard.json");
    let truth = truth_of(&v);
    let model = truth
        .with(
            truth.joints.clone(),
            truth.base_from_link0,
            Pose::from_translation(Vector3::new(60.0, 0.0, 180.0)),
        )
        .unwrap();
    let joints: Vec<Vec<f64>> = samples_of(&v["samples"])
        .into_iter()
        .map(|s| s.joints)
        .collect();
    let samples: Vec<Sample> = joints
        .iter()
        .map(|q| Sample {
            joints: q.clone(),
            position: truth.forward(q).unwrap().translation,
        })
        .collect();
    let refine = parse_refine(&model, &["tool"]).unwrap();
    let e = estimate(&model, &samples, &[], &refine, &Options::default()).unwrap();
    assert_eq!(e.parameters.len(), 3);
    assert!(e.unidentifiable.is_empty());
    assert!(
        (e.robot.flange_from_tool.translation - truth.flange_from_tool.translation).norm() < 1e-9
    );
    assert_eq!(e.robot.base_from_link0, truth.base_from_link0);
    // "before" fits what refine allows outside the joints: here the tool
    // too, so with the joints right it is as good as "after"
    assert!(
        e.before.max < 1e-9 && e.after.max < 1e-9,
        "{:?} {:?}",
        e.before,
        e.after
    );
}

/// A chain with a prismatic joint and β on it: noise-free recovery.
#[test]
fn prismatic_chain_recovery() {
    use std::f64::consts::FRAC_PI_2;
    let mut p = Joint::prismatic(0.0, 0.0, 0.0);
    p.limits = Some([100.0, 800.0]);
    p.beta = Some(0.0);
    let joints = vec![
        Joint::revolute(0.0, -FRAC_PI_2, 412.0),
        Joint::revolute(0.0, FRAC_PI_2, 154.0),
        p,
        Joint::revolute(0.0, -FRAC_PI_2, 0.0),
        Joint::revolute(0.0, FRAC_PI_2, 0.0),
        Joint::revolute(0.0, 0.0, 263.0),
    ];
    let nominal = Chain::new(
        Convention::Standard,
        joints,
        Pose::identity(),
        Pose::from_translation(Vector3::new(30.0, 10.0, 90.0)),
    )
    .unwrap();
    let layout = nominal.identification_parameters();
    let delta: Vec<f64> = (0..layout.len())
        .map(|k| {
            let s = if k % 2 == 0 { 1.0 } else { -1.0 };
            s * if layout[k].is_angle(&nominal) {
                7e-4
            } else {
                0.4
            }
        })
        .collect();
    let t = State::of(&nominal).retract(&layout, &delta);
    let base = Pose::new(
        rotation::exp_so3(&Vector3::new(0.3, 0.2, -1.0)),
        Vector3::new(1500.0, 300.0, -200.0),
    );
    let truth = nominal
        .with(t.joints, base, Pose::from_translation(t.tool))
        .unwrap();
    let mut configs = generic_configurations(&nominal, 90);
    let val = configs.split_off(60);
    let measure = |qs: &[Vec<f64>]| -> Vec<Sample> {
        qs.iter()
            .map(|q| Sample {
                joints: q.clone(),
                position: truth.forward(q).unwrap().translation,
            })
            .collect()
    };
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let e = estimate(
        &nominal,
        &measure(&configs),
        &measure(&val),
        &refine,
        &Options::default(),
    )
    .unwrap();
    for u in &e.unidentifiable {
        println!("{}: {}", u.name, u.reason);
    }
    let va = e.validation_after.unwrap();
    assert!(va.max < 1e-6, "{va:?}");
    assert!(e.validation_before.unwrap().rms > 0.1);
    let names: Vec<&str> = e.parameters.iter().map(|p| p.name.as_str()).collect();
    assert!(names.contains(&"joints[2].theta") || names.contains(&"joints[2].offset"));
}

/// (c) `RECAL_KINEMATIC_TRIALS=K cargo test --release --lib
/// kinematic::tests::monte_carlo -- --nocapture` (K ≥ 200): the reported
/// std against the scatter of K estimates from fresh 0.02 mm noise on the
/// generator's 100 configurations. Skipped without it.
#[test]
fn monte_carlo() {
    let Some(k) = std::env::var("RECAL_KINEMATIC_TRIALS")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    else {
        return;
    };
    let v = kinematic_vectors("kinematic_noisy.json");
    let nominal = robot_of(&v["nominal"]);
    let truth = truth_of(&v);
    let joints: Vec<Vec<f64>> = samples_of(&v["samples"])
        .into_iter()
        .map(|s| s.joints)
        .collect();
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let sigma = 0.02;
    let mut names: Vec<String> = Vec::new();
    let mut values: Vec<Vec<f64>> = Vec::new();
    let mut stds: Vec<Vec<f64>> = Vec::new();
    let mut sigmas = Vec::new();
    for seed in 0..k {
        let mut rng = ChaCha8Rng::seed_from_u64(32_000 + seed);
        let samples = noisy(&truth, &joints, sigma, &mut rng);
        let e = estimate(&nominal, &samples, &[], &refine, &Options::default()).unwrap();
        let these: Vec<String> = e.parameters.iter().map(|p| p.name.clone()).collect();
        if names.is_empty() {
            names = these.clone();
        }
        assert_eq!(these, names, "the identified set changed at draw {seed}");
        // base rotation: the left perturbation from the truth, as its std
        let delta = rotation::log_so3(
            &(e.robot.base_from_link0.rotation * truth.base_from_link0.rotation.transpose()),
        );
        values.push(
            e.parameters
                .iter()
                .map(|p| match p.parameter {
                    Parameter::BaseRotation(i) => delta[i],
                    _ => p.estimated,
                })
                .collect(),
        );
        stds.push(e.parameters.iter().map(|p| p.std).collect());
        sigmas.push(e.sigma);
    }
    let n = k as f64;
    println!("| parameter | reported std (mean) | scatter std | ratio |");
    println!("|---|---|---|---|");
    let mut ratios = Vec::new();
    for (c, name) in names.iter().enumerate() {
        let mean = values.iter().map(|x| x[c]).sum::<f64>() / n;
        let scatter =
            (values.iter().map(|x| (x[c] - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let reported = stds.iter().map(|x| x[c]).sum::<f64>() / n;
        let ratio = scatter / reported;
        ratios.push(ratio);
        println!("| {name} | {reported:.3e} | {scatter:.3e} | {ratio:.3} |");
    }
    let mean_sigma = sigmas.iter().sum::<f64>() / n;
    println!(
        "{k} draws; σ̂ mean {mean_sigma:.5} mm (true {sigma}); ratio range {:.3}–{:.3}",
        ratios.iter().copied().fold(f64::INFINITY, f64::min),
        ratios.iter().copied().fold(0.0, f64::max)
    );
    if k >= 200 {
        // the sample std of K draws is within ±4/√(2K) of the true std at
        // 4σ: ±20% at K = 200
        let band = 4.0 / (2.0 * n).sqrt();
        for (name, r) in names.iter().zip(&ratios) {
            assert!((r - 1.0).abs() <= band, "{name}: scatter/std {r}");
        }
    }
}

/// One relocation scene of (d): the true robot moved by `world_from_moved`
/// touches a grid before and after; method 1 with the calibrated and with
/// the nominal model (base and tool fitted). Returns the T_bb1 errors
/// (position mm, rotation rad) with each.
fn relocation_errors(
    truth: &Chain,
    calibrated: &Chain,
    nominal: &Chain,
    moved: &Pose,
    grid: &[Vector3<f64>],
    orientation: &Matrix3<f64>,
    seed: &[f64],
) -> Option<((f64, f64), (f64, f64))> {
    let after = truth
        .with(
            truth.joints.clone(),
            moved.compose(&truth.base_from_link0),
            truth.flange_from_tool,
        )
        .unwrap();
    // IK of the true robot, each point from the given seed
    let touch = |robot: &Chain, seeds: &[Vec<f64>]| -> Option<Vec<Vec<f64>>> {
        grid.iter()
            .zip(seeds)
            .map(|(g, s)| {
                inverse(
                    robot,
                    &Pose::new(*orientation, *g),
                    s,
                    &IkOptions::default(),
                )
                .ok()
                .map(|sol| sol.joints)
            })
            .collect()
    };
    let q1 = touch(truth, &vec![seed.to_vec(); grid.len()])?;
    let q2 = touch(&after, &q1)?;
    let error = |model: &Chain| {
        let original: Vec<Vector3<f64>> = q1
            .iter()
            .map(|q| model.forward(q).unwrap().translation)
            .collect();
        let current: Vec<Vector3<f64>> = q2
            .iter()
            .map(|q| model.forward(q).unwrap().translation)
            .collect();
        let e = points::estimate(&original, &current, &points::Options::default()).unwrap();
        e.base_from_current.distance(moved)
    };
    Some((error(calibrated), error(nominal)))
}

fn relocation_setup(
    v: &serde_json::Value,
) -> (Chain, Estimate, Vec<Vector3<f64>>, Matrix3<f64>, Vec<f64>) {
    let nominal = robot_of(&v["nominal"]);
    let truth = truth_of(v);
    let samples = samples_of(&v["samples"]);
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let e = estimate(&nominal, &samples, &[], &refine, &Options::default()).unwrap();
    // an 18-point grid (3 x 6, 80 mm apart) in front of the robot, the tool
    // held as at a central configuration
    let seed = vec![0.3, -0.9, 0.6, 0.2, 0.8, 0.1];
    let centre = truth.forward(&seed).unwrap();
    let grid: Vec<Vector3<f64>> = (0..18)
        .map(|i| {
            let (r, c) = ((i / 6) as f64 - 1.0, (i % 6) as f64 - 2.5);
            centre.translation + centre.rotation * Vector3::new(80.0 * r, 80.0 * c, 0.0)
        })
        .collect();
    (truth, e, grid, centre.rotation, seed)
}

/// (d) The relocation with the calibrated model against the nominal one:
/// one scene here; `RECAL_KINEMATIC_RELOCATIONS=K` runs K displacements
/// and prints the table of docs/kinematic.md.
#[test]
fn relocation_with_the_calibrated_model() {
    let v = kinematic_vectors("kinematic_noisy.json");
    let (truth, e, grid, orientation, seed) = relocation_setup(&v);
    let moved = Pose::new(
        rotation::exp_so3(&Vector3::new(0.01, -0.02, 0.12)),
        Vector3::new(60.0, -40.0, 15.0),
    );
    let (cal, nom) = relocation_errors(
        &truth,
        &e.robot,
        &e.before_robot,
        &moved,
        &grid,
        &orientation,
        &seed,
    )
    .expect("the grid is reachable before and after");
    println!(
        "calibrated: {:.4} mm {:.2e} rad; nominal: {:.4} mm {:.2e} rad",
        cal.0, cal.1, nom.0, nom.1
    );
    assert!(
        cal.0 < 0.2 * nom.0 && cal.1 < 0.5 * nom.1,
        "{cal:?} {nom:?}"
    );
    let Some(k) = std::env::var("RECAL_KINEMATIC_RELOCATIONS")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(777);
    let mut rows = Vec::new();
    let mut unreachable = 0;
    for _ in 0..k {
        let w: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(&mut rng));
        let t: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(&mut rng));
        let moved = Pose::new(
            rotation::exp_so3(&(Vector3::from(w) * 0.05)),
            Vector3::from(t) * 50.0,
        );
        match relocation_errors(
            &truth,
            &e.robot,
            &e.before_robot,
            &moved,
            &grid,
            &orientation,
            &seed,
        ) {
            Some(r) => rows.push(r),
            None => unreachable += 1,
        }
    }
    println!(
        "{} displacements (rotation vector N(0, 0.05² rad²) per axis, translation N(0, 50² mm²)); {unreachable} more left out, some grid point out of reach after the move",
        rows.len()
    );
    type Row = ((f64, f64), (f64, f64));
    let rms = |f: &dyn Fn(&Row) -> f64| {
        (rows.iter().map(|r| f(r).powi(2)).sum::<f64>() / rows.len() as f64).sqrt()
    };
    let max = |f: &dyn Fn(&Row) -> f64| rows.iter().map(f).fold(0.0, f64::max);
    println!("| model | position error RMS (max) mm | rotation error RMS (max) mrad |");
    println!("|---|---|---|");
    println!(
        "| calibrated | {:.4} ({:.4}) | {:.4} ({:.4}) |",
        rms(&|r| r.0 .0),
        max(&|r| r.0 .0),
        1e3 * rms(&|r| r.0 .1),
        1e3 * max(&|r| r.0 .1)
    );
    println!(
        "| nominal (base, tool fitted) | {:.4} ({:.4}) | {:.4} ({:.4}) |",
        rms(&|r| r.1 .0),
        max(&|r| r.1 .0),
        1e3 * rms(&|r| r.1 .1),
        1e3 * max(&|r| r.1 .1)
    );
}

/// The advice: the first pick is the candidate of largest det by a direct
/// determinant, predicted std never grow, and with all samples measured
/// the predicted std is the estimate's own std for that noise.
#[test]
fn d_optimal_advice() {
    let v = kinematic_vectors("kinematic_noisy.json");
    let nominal = robot_of(&v["nominal"]);
    let samples = samples_of(&v["samples"]);
    let joints: Vec<Vec<f64>> = samples.iter().map(|s| s.joints.clone()).collect();
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let (measured, candidates) = joints.split_at(30);
    let a = advise(&nominal, &refine, measured, candidates, 5, 0.02).unwrap();
    assert_eq!(a.parameters.len(), 27);
    assert_eq!(a.suggestions.len(), 5);
    // a direct determinant for the first pick
    let layout = nominal.identification_parameters();
    let cols: Vec<usize> = a
        .parameters
        .iter()
        .map(|p| layout.iter().position(|x| x == p).unwrap())
        .collect();
    let l = crate::core::motion::ik::length_scale(&nominal);
    let info = |qs: &[Vec<f64>]| {
        let mut m = DMatrix::<f64>::identity(cols.len(), cols.len()) * PRIOR_INFORMATION;
        let mut full = Matrix3xX::zeros(layout.len());
        for q in qs {
            nominal.tool_position_and_identification_jacobian(q, &mut full);
            let b = DMatrix::from_fn(3, cols.len(), |r, c| {
                let s = if a.parameters[c].is_angle(&nominal) {
                    l
                } else {
                    1.0
                };
                full[(r, cols[c])] / s
            });
            m += b.transpose() * b;
        }
        m
    };
    let best = (0..candidates.len())
        .max_by(|&x, &y| {
            let dx = info(&[measured, &[candidates[x].clone()]].concat()).determinant();
            let dy = info(&[measured, &[candidates[y].clone()]].concat()).determinant();
            dx.total_cmp(&dy)
        })
        .unwrap();
    assert_eq!(a.suggestions[0].candidate, best);
    let ld = info(&[measured, &[candidates[best].clone()]].concat())
        .determinant()
        .ln();
    assert!((a.suggestions[0].log_det - ld).abs() < 1e-6 * ld.abs());
    let mut prev = a.current_std.clone().unwrap();
    for s in &a.suggestions {
        let now = s.predicted_std.clone().unwrap();
        for (p, n) in prev.iter().zip(&now) {
            assert!(n <= &(p * (1.0 + 1e-12)));
        }
        prev = now;
    }
    // with every sample measured, at the estimate: the estimate's std
    let e = estimate(
        &nominal,
        &samples,
        &[],
        &refine,
        &Options {
            noise: Some(0.02),
            ..Options::default()
        },
    )
    .unwrap();
    let at = advise(&e.robot, &refine, &joints, &[], 0, 0.02).unwrap();
    let names: Vec<String> = at.parameters.iter().map(|p| p.name()).collect();
    let ours: Vec<String> = e.parameters.iter().map(|p| p.name.clone()).collect();
    assert_eq!(names, ours);
    for (s, p) in at.current_std.unwrap().iter().zip(&e.parameters) {
        assert!(
            (s - p.std).abs() < 1e-6 * p.std,
            "{}: {s} {}",
            p.name,
            p.std
        );
    }
    // the observability index: a repeated configuration observes nothing
    let same = vec![joints[0].clone(); 20];
    assert!(observability_index(&nominal, &a.parameters, &same).unwrap() < 1e-9);
    assert!(observability_index(&nominal, &a.parameters, &joints[..20]).unwrap() > 1e-3);
    assert!(a.observability_before > 0.0);
}

/// Samples that never move a joint: what they cannot separate is dropped
/// and blamed on the configurations, not on the model.
#[test]
fn a_joint_never_moved() {
    let v = kinematic_vectors("kinematic_standard.json");
    let nominal = robot_of(&v["nominal"]);
    let truth = truth_of(&v);
    let joints: Vec<Vec<f64>> = samples_of(&v["samples"])
        .into_iter()
        .map(|mut s| {
            s.joints[3] = 0.4;
            s.joints
        })
        .collect();
    let samples: Vec<Sample> = joints
        .iter()
        .map(|q| Sample {
            joints: q.clone(),
            position: truth.forward(q).unwrap().translation,
        })
        .collect();
    let refine = parse_refine(&nominal, &DEFAULT_REFINE).unwrap();
    let e = estimate(&nominal, &samples, &[], &refine, &Options::default()).unwrap();
    let data: Vec<&Unidentifiable> = e.unidentifiable.iter().filter(|u| !u.structural).collect();
    for u in &data {
        println!("{}: {}", u.name, u.reason);
    }
    assert!(!data.is_empty());
    for u in &data {
        assert!(
            u.reason.contains("these samples' configurations"),
            "{}",
            u.reason
        );
    }
    // the positions at those configurations are still fitted exactly
    assert!(e.after.max < 1e-6, "{:?}", e.after);
}
