//! Benchmarks of method 2 (camera): the PnP estimate of T_bb1 on the
//! thesis' 18-point grid (case `pnp-0` of ../shared/reference/pnp.json, its
//! images perturbed by the thesis' image noise U[0, 1) px from a fixed seed),
//! the thesis' lifted variant, and the projection of one point.
//!
//! Also two seeded synthetic scenes of 18 points, one with depth and one
//! planar (where both minima are refined).
//!
//! Run: `cargo bench --bench camera -- --warm-up-time 1 --measurement-time 3`.
//! Target: the whole `estimate_pnp` on 18 points within ~18 µs (OpenCV
//! SQPnP's time on this machine).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use recal::core::calib::camera::{estimate_lifted, estimate_pnp, Camera, CameraOptions};
use recal::core::calib::points;
use recal::core::pose::Pose;

struct Case {
    camera: Camera,
    current: Vec<Vector3<f64>>,
    image: Vec<Vector2<f64>>,
    truth: Pose,
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().expect("number")
}

fn pose(v: &serde_json::Value) -> Pose {
    let p = &v["position"];
    let q = &v["quaternion"];
    Pose::from_quaternion(
        [f(&p[0]), f(&p[1]), f(&p[2])],
        [f(&q[0]), f(&q[1]), f(&q[2]), f(&q[3])],
    )
    .expect("pose")
}

include!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/support/reference_path.rs"
));

fn thesis_grid_case() -> Case {
    let path = reference_path("pnp.json");
    let text = std::fs::read_to_string(path).expect("pnp.json");
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    let c = &v["cases"][0];
    let cam = &c["camera"];
    let camera = Camera::new(
        f(&cam["focal_length"]),
        [f(&cam["scale"][0]), f(&cam["scale"][1])],
        [f(&cam["principal_point"][0]), f(&cam["principal_point"][1])],
        pose(&cam["pose"]),
    )
    .expect("camera");
    let current: Vec<Vector3<f64>> = c["current_points"]
        .as_array()
        .expect("points")
        .iter()
        .map(|p| Vector3::new(f(&p[0]), f(&p[1]), f(&p[2])))
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2005);
    let image = c["image"]
        .as_array()
        .expect("image")
        .iter()
        .map(|m| Vector2::new(f(&m[0]) + rng.gen::<f64>(), f(&m[1]) + rng.gen::<f64>()))
        .collect();
    Case {
        camera,
        current,
        image,
        truth: pose(&c["truth"]),
    }
}

/// 18 points in a 600 mm box (`flat` its relative height: 0 is a planar
/// target), seen from 2 m by a 640x480 camera at 20° off the box's normal,
/// 0.5 px Gaussian image noise, all from a fixed seed.
fn random_scene(flat: f64) -> Case {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut u = || rng.gen::<f64>() - 0.5;
    let in_base: Vec<Vector3<f64>> = (0..18)
        .map(|_| Vector3::new(u(), u(), u() * flat) * 600.0)
        .collect();
    let (a, d) = (20f64.to_radians(), 2000.0);
    let eye = Vector3::new(d * a.sin(), 0.0, d * a.cos());
    let z = -eye.normalize();
    let x = Vector3::y().cross(&z).normalize();
    let base_from_camera = Pose::new(nalgebra::Matrix3::from_columns(&[x, z.cross(&x), z]), eye);
    let camera =
        Camera::new(8.0, [100.0, 100.0], [320.0, 240.0], base_from_camera).expect("camera");
    let truth = Pose::from_euler_zyz([120.0, -80.0, 40.0], [0.4, 0.3, -0.2]).expect("pose");
    let current = in_base
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let noise = rand_distr::Normal::new(0.0, 0.5).expect("sigma");
    let image = in_base
        .iter()
        .map(|p| {
            camera.project(p).expect("in front")
                + Vector2::new(rng.sample(noise), rng.sample(noise))
        })
        .collect();
    Case {
        camera,
        current,
        image,
        truth,
    }
}

fn bench_camera(c: &mut Criterion) {
    let case = thesis_grid_case();
    let opts = CameraOptions::default();
    let e = estimate_pnp(&case.camera, &case.current, &case.image, &opts).expect("estimate");
    let (dp, dr) = e.estimate.base_from_current.distance(&case.truth);
    eprintln!(
        "pnp-0 with U[0,1) px noise: {dp:.4} mm, {dr:.3e} rad from the truth; rms {:.3} px; coplanar {}, ambiguous {}, {} iterations",
        e.estimate.quality.residual_rms, e.coplanar, e.ambiguous, e.estimate.iterations
    );
    c.bench_function("estimate_pnp/thesis_grid_18_noisy", |b| {
        b.iter(|| {
            estimate_pnp(
                black_box(&case.camera),
                black_box(&case.current),
                black_box(&case.image),
                &opts,
            )
        })
    });

    let strict = CameraOptions {
        stopping: recal::core::lsq::Stopping::default(),
        ..CameraOptions::default()
    };
    c.bench_function("estimate_pnp/thesis_grid_18_noisy_tol_1e-12", |b| {
        b.iter(|| {
            estimate_pnp(
                black_box(&case.camera),
                black_box(&case.current),
                black_box(&case.image),
                &strict,
            )
        })
    });

    for (name, flat) in [("random_18_noisy", 1.0), ("planar_18_noisy", 0.0)] {
        let scene = random_scene(flat);
        c.bench_function(&format!("estimate_pnp/{name}"), |b| {
            b.iter(|| {
                estimate_pnp(
                    black_box(&scene.camera),
                    black_box(&scene.current),
                    black_box(&scene.image),
                    &opts,
                )
            })
        });
    }

    let in_base: Vec<Vector3<f64>> = case
        .current
        .iter()
        .map(|p| case.truth.transform_point(p))
        .collect();
    let depth: Vec<f64> = in_base.iter().map(|p| case.camera.depth(p)).collect();
    let popts = points::Options::default();
    c.bench_function("estimate_lifted/thesis_grid_18_noisy", |b| {
        b.iter(|| {
            estimate_lifted(
                black_box(&case.camera),
                black_box(&case.current),
                black_box(&case.image),
                black_box(&depth),
                &popts,
            )
        })
    });

    let p = in_base[0];
    c.bench_function("project/one_point", |b| {
        b.iter(|| case.camera.project(black_box(&p)))
    });
    c.bench_function("project_with_jacobian/one_point", |b| {
        b.iter(|| case.camera.project_with_jacobian(black_box(&p)))
    });
}

criterion_group!(benches, bench_camera);
criterion_main!(benches);
