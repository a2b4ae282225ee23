//! Benchmarks of method 2 (camera): the PnP estimate of T_bb1 on the
//! thesis' 18-point grid (case `pnp-0` of ../shared/reference/pnp.json, its
//! images perturbed by the thesis' image noise U[0, 1) px from a fixed seed),
//! the thesis' lifted variant, and the projection of one point.
//!
//! Also two seeded synthetic scenes of 18 points, one with depth and one
//! planar (where both minima are refined).
//!
//! Also method 2 with 20 points through a two-surface flat port (target
//! below 5 ms on one core) and the camera calibration with 100 samples and
//! 20 parameters (target below 100 ms).
//!
//! Run: `cargo bench --bench camera -- --warm-up-time 1 --measurement-time 3`.
//! Target: the whole `estimate_pnp` on 18 points within ~18 µs (OpenCV
//! SQPnP's time on this machine).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use recal::core::calib::camera::{
    calibrate_cameras, estimate_lifted, estimate_pnp, CalibrationCamera, CalibrationOptions,
    CalibrationSample, Camera, CameraOptions, FlatPort, Lens, PinholeLens, Refine, RefractiveIndex,
};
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

/// A camera at `from` looking at `target` (x right, y down, z the axis).
fn look_at(
    lens: impl Into<Lens>,
    port: Option<FlatPort>,
    from: Vector3<f64>,
    target: Vector3<f64>,
) -> Camera {
    let z = (target - from).normalize();
    let helper = if z.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let x = helper.cross(&z).normalize();
    let r = nalgebra::Matrix3::from_columns(&[x, z.cross(&x), z]);
    Camera::with_lens(lens, port, Pose::new(r, from)).expect("camera")
}

/// An 8 mm acrylic window 20 mm from the centre, tilted 0.03 rad, water
/// outside: both surfaces refract.
fn two_surface_port() -> FlatPort {
    FlatPort::new(
        Vector3::new(0.0, 0.03f64.sin(), 0.03f64.cos()),
        20.0,
        8.0,
        RefractiveIndex {
            inside: 1.0,
            glass: 1.49,
            outside: 1.333,
        },
    )
    .expect("port")
}

fn gaussian(rng: &mut rand_chacha::ChaCha8Rng, sigma: f64) -> Vector2<f64> {
    let n = rand_distr::Normal::new(0.0, sigma).expect("sigma");
    Vector2::new(rng.sample(n), rng.sample(n))
}

/// Method 2 through a two-surface port: 20 points in a 500 x 500 x 400 mm
/// volume seen from 1.3 m by a distorting 800 px lens behind the window,
/// 0.3 px noise; and the camera calibration: 100 samples of a marker held
/// by the robot 0.25-0.75 m from the camera, 20 parameters (pose 6, matrix
/// 4, distortion k1 k2 p1 p2, the port's distance and normal 3, the marker
/// 3), the pose started by PnP, with the leave-one-out validation and (σ
/// given) the model check.
fn bench_models(c: &mut Criterion) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(34);
    let lens = PinholeLens::new(800.0, 800.0, 640.0, 480.0, &[-0.21, 0.05, 0.0005, -0.0005])
        .expect("lens");
    let cam = look_at(
        lens,
        Some(two_surface_port()),
        Vector3::new(200.0, -500.0, 1200.0),
        Vector3::zeros(),
    );
    let truth =
        Pose::from_euler_zyz([50.0, 100.0, 150.0], [-0.7835, 0.1233, 0.7873]).expect("pose");
    let grid: Vec<Vector3<f64>> = (0..20)
        .map(|_| {
            Vector3::new(
                rng.gen_range(-250.0..250.0),
                rng.gen_range(-250.0..250.0),
                rng.gen_range(-200.0..200.0),
            )
        })
        .collect();
    let current: Vec<Vector3<f64>> = grid
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    let image: Vec<Vector2<f64>> = grid
        .iter()
        .map(|p| cam.image(p).expect("visible") + gaussian(&mut rng, 0.3))
        .collect();
    let opts = CameraOptions {
        image_sigma: Some(0.3),
        ..CameraOptions::default()
    };
    let e = estimate_pnp(&cam, &current, &image, &opts).expect("estimate");
    let (dp, dr) = e.estimate.base_from_current.distance(&truth);
    eprintln!("pnp through a two-surface port, 20 points, 0.3 px: {dp:.4} mm, {dr:.3e} rad from the truth, {} iterations", e.estimate.iterations);
    c.bench_function("estimate_pnp/two_surface_port_20_noisy", |b| {
        b.iter(|| {
            estimate_pnp(
                black_box(&cam),
                black_box(&current),
                black_box(&image),
                &opts,
            )
        })
    });

    // the calibration
    let marker = Vector3::new(10.0, -20.0, 80.0);
    let centre = Vector3::new(0.0, 0.0, 300.0);
    let calib_cam = look_at(
        PinholeLens::new(820.0, 815.0, 645.0, 470.0, &[-0.18, 0.06, 0.0008, -0.0005])
            .expect("lens"),
        Some(two_surface_port()),
        Vector3::new(300.0, -900.0, 1100.0),
        centre,
    );
    let mut samples = Vec::new();
    while samples.len() < 100 {
        let p = centre
            + Vector3::new(
                rng.gen_range(-250.0..250.0),
                rng.gen_range(-250.0..250.0),
                rng.gen_range(-200.0..200.0),
            );
        let w = Vector3::new(
            rng.gen_range(-0.7..0.7),
            rng.gen_range(-0.7..0.7),
            rng.gen_range(-0.7..0.7),
        );
        let tool = Pose::new(recal::core::rotation::exp_so3(&w), p);
        let Ok(uv) = calib_cam.image(&tool.transform_point(&marker)) else {
            continue;
        };
        if !(20.0..1260.0).contains(&uv.x) || !(20.0..940.0).contains(&uv.y) {
            continue;
        }
        samples.push(CalibrationSample {
            base_from_tool: tool,
            image: uv + gaussian(&mut rng, 0.3),
            camera: 0,
        });
    }
    let start = CalibrationCamera {
        lens: PinholeLens::new(800.0, 800.0, 640.0, 480.0, &[0.0; 4])
            .expect("lens")
            .into(),
        port: Some(FlatPort {
            distance: 25.0,
            normal: Vector3::z(),
            ..two_surface_port()
        }),
        base_from_camera: None,
    };
    let all = Refine {
        pose: true,
        matrix: true,
        distortion: true,
        port: true,
        marker: true,
    };
    let with_noise = CalibrationOptions {
        refine: all,
        image_sigma: Some(0.3),
        ..CalibrationOptions::default()
    };
    let m0 = marker + Vector3::new(3.0, -2.0, 4.0);
    let r = calibrate_cameras(&[start], m0, &samples, &with_noise).expect("calibration");
    let (dp, dr) = r.cameras[0]
        .base_from_camera
        .distance(&calib_cam.base_from_camera);
    let sp = (r.std[0].powi(2) + r.std[1].powi(2) + r.std[2].powi(2)).sqrt();
    eprintln!(
        "calibration, 100 samples, {} parameters: camera {dp:.3} mm (std {sp:.3} mm), {dr:.2e} rad from the truth, rms {:.3} px, {} iterations, condition {:.3e}, model check p = {:.3}",
        r.parameters.len(),
        r.residual_rms,
        r.iterations,
        r.condition_number,
        r.model_check.as_ref().map_or(f64::NAN, |m| m.p_value)
    );
    c.bench_function("calibrate_cameras/100_samples_20_parameters", |b| {
        b.iter(|| calibrate_cameras(black_box(&[start]), m0, black_box(&samples), &with_noise))
    });
    let bare = CalibrationOptions {
        refine: all,
        leave_one_out: false,
        ..CalibrationOptions::default()
    };
    c.bench_function(
        "calibrate_cameras/100_samples_20_parameters_fit_only",
        |b| b.iter(|| calibrate_cameras(black_box(&[start]), m0, black_box(&samples), &bare)),
    );
}

criterion_group!(benches, bench_camera, bench_models);
criterion_main!(benches);
