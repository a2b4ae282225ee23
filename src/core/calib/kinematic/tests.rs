use super::*;
use crate::core::chain::tests::{kinematic_vectors, robot_of};
use crate::core::test_support::{floats, vec3};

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
            println!("{file} {}: {}", u.name, u.reason);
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
