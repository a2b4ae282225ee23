//! The camera calibration's accuracy: against a generic least-squares
//! solver (scipy.optimize.least_squares on an independent implementation
//! of the same model, tests/data/camera/calibration_lsq.json), and its
//! reported std against the scatter over repeated noise draws (a Monte
//! Carlo run when `RECAL_CAMERA_TRIALS` is set, ≥ 200 draws:
//! `RECAL_CAMERA_TRIALS=400 cargo test --lib camera_monte_carlo -- --nocapture`).

use nalgebra::{Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::scenes::noise;
use super::*;
use crate::core::pose::Pose;
use crate::core::rotation;

fn vectors() -> serde_json::Value {
    let path = format!(
        "{}/tests/data/camera/calibration_lsq.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(f).collect()
}

fn v3(v: &serde_json::Value) -> Vector3<f64> {
    let a = floats(v);
    Vector3::new(a[0], a[1], a[2])
}

fn pose(v: &serde_json::Value) -> Pose {
    let p = v3(&v["position"]);
    let q = floats(&v["quaternion"]);
    Pose::from_quaternion([p.x, p.y, p.z], [q[0], q[1], q[2], q[3]]).unwrap()
}

fn pinhole(m: &serde_json::Value, d: &serde_json::Value) -> PinholeLens {
    let r: Vec<Vec<f64>> = m.as_array().unwrap().iter().map(floats).collect();
    PinholeLens::from_matrix(
        &[
            [r[0][0], r[0][1], r[0][2]],
            [r[1][0], r[1][1], r[1][2]],
            [r[2][0], r[2][1], r[2][2]],
        ],
        &floats(d),
    )
    .unwrap()
}

fn port(v: &serde_json::Value) -> FlatPort {
    let r = &v["refractive_index"];
    FlatPort::new(
        v3(&v["normal"]),
        f(&v["distance"]),
        f(&v["thickness"]),
        RefractiveIndex {
            inside: f(&r["inside"]),
            glass: f(&r["glass"]),
            outside: f(&r["outside"]),
        },
    )
    .unwrap()
}

struct Case {
    refine: Refine,
    truth: Camera,
    marker: Vector3<f64>,
    start: CalibrationCamera,
    start_marker: Vector3<f64>,
    samples: Vec<CalibrationSample>,
    sigma: f64,
}

fn case(c: &serde_json::Value) -> Case {
    let t = &c["truth"];
    let truth = Camera::with_lens(
        pinhole(&t["matrix"], &t["distortion"]),
        Some(port(&t["port"])),
        pose(&t["pose"]),
    )
    .unwrap();
    let s = &c["start"];
    let samples = c["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| CalibrationSample {
            base_from_tool: pose(&x["tool_pose"]),
            image: Vector2::new(f(&x["image"][0]), f(&x["image"][1])),
            camera: 0,
        })
        .collect();
    let names: Vec<&str> = c["refine"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    Case {
        refine: Refine {
            pose: names.contains(&"pose"),
            matrix: names.contains(&"matrix"),
            distortion: names.contains(&"distortion"),
            port: names.contains(&"port"),
            marker: names.contains(&"marker"),
        },
        truth,
        marker: v3(&t["marker"]),
        start: CalibrationCamera {
            lens: pinhole(&s["matrix"], &s["distortion"]).into(),
            port: Some(port(&s["port"])),
            base_from_camera: None,
        },
        start_marker: v3(&s["marker"]),
        samples,
        sigma: f(&c["sigma"]),
    }
}

#[test]
fn calibration_is_as_good_as_a_generic_least_squares_solver() {
    let v = vectors();
    eprintln!("| case | parameters | RMS scipy (px) | RMS recal (px) | position error scipy (mm) | position error recal (mm) | position std recal (mm) | max parameter difference / std |");
    eprintln!("|---|---|---|---|---|---|---|---|");
    for (k, c) in v["cases"].as_array().unwrap().iter().enumerate() {
        let cs = case(c);
        let opts = CalibrationOptions {
            refine: cs.refine,
            ..CalibrationOptions::default()
        };
        let ours = calibrate_cameras(&[cs.start], cs.start_marker, &cs.samples, &opts).unwrap();
        let sp = &c["scipy"];
        let rms_scipy = f(&sp["residual_rms"]);
        let err_scipy = f(&sp["position_error"]);
        let err_ours = (ours.cameras[0].base_from_camera.translation
            - cs.truth.base_from_camera.translation)
            .norm();
        // the same minimum: our parameters against scipy's (lens 8, port
        // 3, marker 3), in our std, by name
        let theirs = floats(&sp["parameters"]);
        let mut mine = ours.cameras[0].lens.parameters();
        let p = ours.cameras[0].port.unwrap();
        mine.extend([p.distance, p.normal.x, p.normal.y]);
        mine.extend(ours.marker_in_tool.iter());
        let lens_names = ours.cameras[0].lens.parameter_names();
        let names: Vec<String> = lens_names
            .iter()
            .enumerate()
            .map(|(i, n)| {
                if i < 4 {
                    format!("camera.matrix.{n}")
                } else {
                    format!("camera.distortion.{n}")
                }
            })
            .chain(
                [
                    "camera.port.distance",
                    "camera.port.normal.x",
                    "camera.port.normal.y",
                ]
                .map(String::from),
            )
            .chain(["marker.x", "marker.y", "marker.z"].map(String::from))
            .collect();
        let mut worst = 0.0f64;
        for (i, n) in names.iter().enumerate() {
            if let Some(j) = ours.parameters.iter().position(|q| q == n) {
                worst = worst.max((mine[i] - theirs[i]).abs() / ours.std[j]);
            }
        }
        let std = (ours.std[0].powi(2) + ours.std[1].powi(2) + ours.std[2].powi(2)).sqrt();
        eprintln!(
            "| {k} | {} | {rms_scipy:.5} | {:.5} | {err_scipy:.4} | {err_ours:.4} | {std:.3} | {worst:.1e} |",
            ours.parameters.len(),
            ours.residual_rms
        );
        assert!(
            (ours.residual_rms - rms_scipy).abs() <= 0.05 * rms_scipy,
            "case {k}: rms {} vs scipy {rms_scipy}",
            ours.residual_rms
        );
        assert!(
            (err_ours - err_scipy).abs() <= 0.05 * err_scipy + 0.05,
            "case {k}: position error {err_ours} vs scipy {err_scipy}"
        );
        assert!(cs.sigma > 0.0);
    }
}

/// One parameter's errors over the draws.
#[derive(Default, Clone)]
struct Tally {
    sum: f64,
    sum2: f64,
    std2: f64,
    n: usize,
}

#[test]
fn camera_monte_carlo_std_matches_the_scatter() {
    let Some(trials) = std::env::var("RECAL_CAMERA_TRIALS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    else {
        return;
    };
    assert!(trials >= 200, "RECAL_CAMERA_TRIALS must be at least 200");
    let v = vectors();
    let cs = case(&v["cases"][0]);
    let exact: Vec<Vector2<f64>> = cs
        .samples
        .iter()
        .map(|s| {
            cs.truth
                .image(&s.base_from_tool.transform_point(&cs.marker))
                .unwrap()
        })
        .collect();
    let opts = CalibrationOptions {
        refine: cs.refine,
        image_sigma: Some(cs.sigma),
        leave_one_out: false,
        ..CalibrationOptions::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2025);
    let mut names = Vec::new();
    let mut tally: Vec<Tally> = Vec::new();
    let mut truth_values = Vec::new();
    let mut passed = 0;
    for _ in 0..trials {
        let samples: Vec<CalibrationSample> = cs
            .samples
            .iter()
            .zip(&exact)
            .map(|(s, m)| CalibrationSample {
                image: m + noise(&mut rng, cs.sigma),
                ..*s
            })
            .collect();
        let c = calibrate_cameras(&[cs.start], cs.start_marker, &samples, &opts).unwrap();
        passed += c.model_check.as_ref().unwrap().passed as usize;
        let got = &c.cameras[0];
        let t = &cs.truth;
        let dt = got.base_from_camera.translation - t.base_from_camera.translation;
        let dr = rotation::log_so3(
            &(got.base_from_camera.rotation * t.base_from_camera.rotation.transpose()),
        );
        let mut e: Vec<f64> = dt.iter().chain(dr.iter()).copied().collect();
        let (a, b) = (got.lens.parameters(), t.lens.parameters());
        e.extend(a.iter().zip(&b).map(|(x, y)| x - y));
        let (pa, pb) = (got.port.unwrap(), t.port.unwrap());
        e.extend([
            pa.distance - pb.distance,
            pa.normal.x - pb.normal.x,
            pa.normal.y - pb.normal.y,
        ]);
        e.extend((c.marker_in_tool - cs.marker).iter());
        if tally.is_empty() {
            names = c.parameters.clone();
            tally = vec![Tally::default(); e.len()];
            truth_values = t
                .base_from_camera
                .translation
                .iter()
                .copied()
                .chain([f64::NAN; 3])
                .chain(b.iter().copied())
                .chain([pb.distance, pb.normal.x, pb.normal.y])
                .chain(cs.marker.iter().copied())
                .collect();
        }
        for (k, x) in e.iter().enumerate() {
            let t = &mut tally[k];
            t.sum += x;
            t.sum2 += x * x;
            t.std2 += c.std[k] * c.std[k];
            t.n += 1;
        }
    }
    eprintln!(
        "Monte Carlo, {trials} draws of 0.3 px noise on case 0 ({} samples, {} parameters); the model check (σ declared 0.3 px) passed {passed} times",
        cs.samples.len(),
        names.len()
    );
    eprintln!("| parameter | truth | mean error | RMS error | RMS reported std | ratio |");
    eprintln!("|---|---|---|---|---|---|");
    for (k, t) in tally.iter().enumerate() {
        let n = t.n as f64;
        let rms = (t.sum2 / n).sqrt();
        let std = (t.std2 / n).sqrt();
        let ratio = rms / std;
        eprintln!(
            "| `{}` | {} | {:.3e} | {:.3e} | {:.3e} | {:.3} |",
            names[k],
            if truth_values[k].is_nan() {
                "—".to_string()
            } else {
                format!("{:.6}", truth_values[k])
            },
            t.sum / n,
            rms,
            std,
            ratio
        );
        // the sampling error of an RMS over n draws is ~1/√(2n): 5% at 200
        assert!((0.8..1.25).contains(&ratio), "{}: {ratio}", names[k]);
    }
}
