//! The lens models and the port against golden vectors from OpenCV and an
//! independent ray trace (tests/data/camera/make_vectors.py), and their
//! round trips and Jacobians by property tests.

use nalgebra::{Vector2, Vector3};
use proptest::prelude::*;

use super::*;
use crate::core::error::Error;
use crate::core::pose::Pose;
use crate::core::rotation;

fn vectors(name: &str) -> serde_json::Value {
    let path = format!("{}/tests/data/camera/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn f(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(f).collect()
}

fn v2(v: &serde_json::Value) -> Vector2<f64> {
    Vector2::new(f(&v[0]), f(&v[1]))
}

fn v3(v: &serde_json::Value) -> Vector3<f64> {
    Vector3::new(f(&v[0]), f(&v[1]), f(&v[2]))
}

fn list<T>(v: &serde_json::Value, g: impl Fn(&serde_json::Value) -> T) -> Vec<T> {
    v.as_array().unwrap().iter().map(g).collect()
}

fn pose(v: &serde_json::Value) -> Pose {
    let p = v3(&v["position"]);
    let q = floats(&v["quaternion"]);
    Pose::from_quaternion([p.x, p.y, p.z], [q[0], q[1], q[2], q[3]]).unwrap()
}

fn matrix(v: &serde_json::Value) -> [[f64; 3]; 3] {
    let r = list(v, floats);
    [
        [r[0][0], r[0][1], r[0][2]],
        [r[1][0], r[1][1], r[1][2]],
        [r[2][0], r[2][1], r[2][2]],
    ]
}

fn lens_of(v: &serde_json::Value) -> Lens {
    match v["model"].as_str().unwrap() {
        "thesis" => Lens::Thesis(ThesisLens {
            focal_length: f(&v["focal_length"]),
            scale: [f(&v["scale"][0]), f(&v["scale"][1])],
            principal_point: [f(&v["principal_point"][0]), f(&v["principal_point"][1])],
        }),
        "pinhole" => PinholeLens::from_matrix(&matrix(&v["matrix"]), &floats(&v["distortion"]))
            .unwrap()
            .into(),
        "fisheye" => FisheyeLens::from_matrix(&matrix(&v["matrix"]), &floats(&v["distortion"]))
            .unwrap()
            .into(),
        other => panic!("{other}"),
    }
}

fn port_of(v: &serde_json::Value) -> FlatPort {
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

#[test]
fn pinhole_projection_is_opencv_for_every_coefficient_count() {
    let v = vectors("pinhole.json");
    let mut counts = std::collections::BTreeSet::new();
    let mut worst = 0.0f64;
    for case in v["cases"].as_array().unwrap() {
        let d = floats(&case["distortion"]);
        counts.insert(d.len());
        let lens = PinholeLens::from_matrix(&matrix(&case["matrix"]), &d).unwrap();
        let cam = Camera::with_lens(lens, None, pose(&case["pose"])).unwrap();
        for (p, m) in list(&case["points"], v3)
            .iter()
            .zip(list(&case["image"], v2))
        {
            let uv = cam.image(p).unwrap();
            worst = worst.max((uv - m).amax());
            assert!((uv - m).amax() < 1e-6, "{d:?}: {uv} vs {m}");
            let (uv2, _) = cam.project_with_jacobian(p).unwrap();
            assert!((uv2 - uv).amax() < 1e-9);
        }
    }
    assert_eq!(
        counts.into_iter().collect::<Vec<_>>(),
        vec![0, 4, 5, 8, 12, 14]
    );
    assert!(worst < 1e-6, "{worst}");
}

#[test]
fn pinhole_inverse_is_exact_where_opencv_iterates_and_where_it_fails() {
    let v = vectors("pinhole.json");
    let (mut checked, mut opencv_off) = (0, 0);
    for case in v["cases"].as_array().unwrap() {
        let d = floats(&case["distortion"]);
        let lens = PinholeLens::from_matrix(&matrix(&case["matrix"]), &d).unwrap();
        let cam = Camera::with_lens(lens, None, pose(&case["pose"])).unwrap();
        let points = list(&case["points"], v3);
        let image = list(&case["image"], v2);
        let exact = list(&case["normalised"], v2);
        let opencv = list(&case["opencv_undistorted"], v2);
        let ok: Vec<bool> = list(&case["one_to_one"], |b| b.as_bool().unwrap());
        for i in 0..points.len() {
            if !ok[i] {
                continue;
            }
            checked += 1;
            let m = lens.normalised(&image[i]).unwrap();
            assert!((m - exact[i]).amax() < 1e-9, "{d:?}: {m} vs {}", exact[i]);
            // where OpenCV's fixed-point iteration converged, it agrees
            if (opencv[i] - exact[i]).amax() < 1e-9 {
                assert!((m - opencv[i]).amax() < 2e-9);
            } else {
                opencv_off += 1;
            }
            let ray = cam.unproject(&image[i]).unwrap();
            assert!(
                ray.distance_to(&points[i]) < 1e-6,
                "{}",
                ray.distance_to(&points[i])
            );
        }
    }
    assert!(checked > 300, "{checked}");
    // the fixed-point iteration of cv::undistortPoints does not converge on
    // some of these (strong distortion near the edge); Newton does
    eprintln!("pinhole inverse: {checked} pixels, OpenCV off by > 1e-9 on {opencv_off}");
}

#[test]
fn fisheye_projection_and_inverse_are_opencv() {
    let v = vectors("fisheye.json");
    let (mut checked, mut opencv_off) = (0, 0);
    for case in v["cases"].as_array().unwrap() {
        let d = floats(&case["distortion"]);
        let lens = FisheyeLens::from_matrix(&matrix(&case["matrix"]), &d).unwrap();
        let cam = Camera::with_lens(lens, None, pose(&case["pose"])).unwrap();
        let points = list(&case["points"], v3);
        let image = list(&case["image"], v2);
        let exact = list(&case["normalised"], v2);
        let opencv = list(&case["opencv_undistorted"], v2);
        let ok: Vec<bool> = list(&case["one_to_one"], |b| b.as_bool().unwrap());
        for i in 0..points.len() {
            let uv = cam.image(&points[i]).unwrap();
            assert!((uv - image[i]).amax() < 1e-6, "{uv} vs {}", image[i]);
            if !ok[i] {
                // beyond the maximum of θ_d(θ): the pixel is also the image
                // of a ray nearer the axis, the one the inverse returns
                let m = lens.normalised(&image[i]).unwrap();
                prop_assert_near_image(&cam, &m, &image[i]);
                continue;
            }
            let m = lens.normalised(&image[i]).unwrap();
            // normalised coordinates up to tan(θ) = 3.5: relative 1e-9
            assert!(
                (m - exact[i]).amax() < 1e-9 * (1.0 + exact[i].amax()),
                "{m} vs {}",
                exact[i]
            );
            if (opencv[i] - exact[i]).amax() < 1e-9 {
                assert!((m - opencv[i]).amax() < 2e-9 * (1.0 + exact[i].amax()));
            } else {
                opencv_off += 1;
            }
            let ray = cam.unproject(&image[i]).unwrap();
            assert!(ray.distance_to(&points[i]) < 1e-6);
            checked += 1;
        }
    }
    assert!(checked > 250);
    eprintln!("fisheye inverse: {checked} pixels, OpenCV off by > 1e-9 on {opencv_off}");
}

/// The ray of normalised coordinates `m` images at `uv`.
fn prop_assert_near_image(cam: &Camera, m: &Vector2<f64>, uv: &Vector2<f64>) {
    let back = cam.lens.project(&Vector3::new(m.x, m.y, 1.0)).unwrap();
    assert!((back - uv).amax() < 1e-6, "{back} vs {uv}");
}

#[test]
fn port_projection_and_rays_match_an_independent_ray_trace() {
    let v = vectors("port.json");
    let (mut thick, mut thin, mut tilted, mut models) =
        (0, 0, 0, std::collections::BTreeSet::new());
    for case in v["cases"].as_array().unwrap() {
        let lens = lens_of(&case["lens"]);
        models.insert(lens.name());
        let port = port_of(&case["port"]);
        if port.thickness > 0.0 {
            thick += 1;
        } else {
            thin += 1;
        }
        if port.normal.z < 1.0 - 1e-12 {
            tilted += 1;
        }
        let cam = Camera::with_lens(lens, Some(port), pose(&case["pose"])).unwrap();
        let points = list(&case["points"], v3);
        let image = list(&case["image"], v2);
        let origin = list(&case["ray_origin"], v3);
        let direction = list(&case["ray_direction"], v3);
        for i in 0..points.len() {
            let uv = cam.image(&points[i]).unwrap();
            assert!(
                (uv - image[i]).amax() < 1e-6,
                "{}: {uv} vs {}",
                lens.name(),
                image[i]
            );
            let ray = cam.unproject(&image[i]).unwrap();
            assert!(
                (ray.origin - origin[i]).amax() < 1e-6,
                "{} vs {}",
                ray.origin,
                origin[i]
            );
            assert!((ray.direction - direction[i]).amax() < 1e-9);
            assert!((ray.direction.norm() - 1.0).abs() < 1e-12);
            assert!(ray.distance_to(&points[i]) < 1e-6);
        }
    }
    assert!(
        thick > 5 && thin > 5 && tilted > 5,
        "{thick} {thin} {tilted}"
    );
    assert_eq!(models.len(), 3, "{models:?}");
}

#[test]
fn points_not_beyond_the_window_are_not_visible() {
    let port = FlatPort::new(
        Vector3::new(0.1, 0.0, (1.0f64 - 0.01).sqrt()),
        20.0,
        8.0,
        RefractiveIndex {
            inside: 1.0,
            glass: 1.49,
            outside: 1.333,
        },
    )
    .unwrap();
    let lens = PinholeLens::new(800.0, 800.0, 320.0, 240.0, &[]).unwrap();
    let cam = Camera::with_lens(lens, Some(port), Pose::identity()).unwrap();
    for (p, what) in [
        (
            Vector3::new(0.0, 0.0, 10.0),
            "between the camera and the window",
        ),
        (Vector3::new(0.0, 0.0, 24.0), "inside the window's glass"),
        (Vector3::new(0.0, 0.0, -50.0), "behind the camera"),
    ] {
        match cam.image(&p) {
            Err(Error::NotVisible { field, reason }) => {
                assert_eq!(field, "point");
                assert!(reason.contains(what), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        // v1's project keeps its error kind
        assert!(matches!(cam.project(&p), Err(Error::InvalidInput { .. })));
    }
    assert!(cam.image(&Vector3::new(0.0, 0.0, 29.0)).is_ok());
    // without a port: behind the camera
    let cam = Camera::with_lens(lens, None, Pose::identity()).unwrap();
    assert!(matches!(
        cam.image(&Vector3::new(1.0, 0.0, -1.0)),
        Err(Error::NotVisible { .. })
    ));
}

#[test]
fn bad_models_and_ports_name_their_field() {
    let e = PinholeLens::new(800.0, 800.0, 320.0, 240.0, &[0.1, 0.2, 0.0]);
    assert!(matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "distortion"));
    let e = PinholeLens::new(-1.0, 800.0, 320.0, 240.0, &[]);
    assert!(matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "matrix.fx"));
    let skew = [[800.0, 0.5, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]];
    let e = PinholeLens::from_matrix(&skew, &[]);
    assert!(matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "matrix[0][1]"));
    let e = FisheyeLens::new(800.0, 800.0, 320.0, 240.0, &[0.1]);
    assert!(matches!(e, Err(Error::InvalidInput { ref field, .. }) if field == "distortion"));
    let water = RefractiveIndex {
        inside: 1.0,
        glass: 1.49,
        outside: 1.333,
    };
    for (n, d, t, ri, field) in [
        (Vector3::new(0.0, 0.0, 1.1), 10.0, 5.0, water, "port.normal"),
        (
            Vector3::new(0.0, 0.0, -1.0),
            10.0,
            5.0,
            water,
            "port.normal",
        ),
        (
            Vector3::new(0.0, 0.0, 1.0),
            0.0,
            5.0,
            water,
            "port.distance",
        ),
        (
            Vector3::new(0.0, 0.0, 1.0),
            10.0,
            -1.0,
            water,
            "port.thickness",
        ),
        (
            Vector3::new(0.0, 0.0, 1.0),
            10.0,
            5.0,
            RefractiveIndex {
                glass: 0.0,
                ..water
            },
            "port.refractive_index.glass",
        ),
    ] {
        let e = FlatPort::new(n, d, t, ri);
        assert!(
            matches!(e, Err(Error::InvalidInput { field: ref got, .. }) if got == field),
            "{e:?}"
        );
    }
}

// ------------------------------------------------------------ properties

/// A random lens of any model: matrix near 800 px, moderate distortion.
fn any_lens() -> impl Strategy<Value = Lens> {
    let matrix = (
        500.0..1500.0f64,
        0.9..1.1f64,
        200.0..600.0f64,
        150.0..450.0f64,
    );
    let pinhole = (
        matrix.clone(),
        prop::sample::select(vec![0usize, 4, 5, 8, 12, 14]),
        proptest::collection::vec(-1.0..1.0f64, 14),
    )
        .prop_map(|((f, a, cx, cy), n, u)| {
            // scales per coefficient: k1 k2 p1 p2 k3 k4 k5 k6 s1..s4 τx τy
            let s = [
                0.3, 0.1, 0.003, 0.003, 0.02, 0.1, 0.05, 0.02, 0.003, 0.002, 0.003, 0.002, 0.04,
                0.04,
            ];
            let d: Vec<f64> = (0..n).map(|k| u[k] * s[k]).collect();
            Lens::from(PinholeLens::new(f, f * a, cx, cy, &d).unwrap())
        });
    let fisheye = (matrix.clone(), proptest::collection::vec(-1.0..1.0f64, 4)).prop_map(
        |((f, a, cx, cy), u)| {
            let d = [u[0] * 0.1, u[1] * 0.04, u[2] * 0.01, u[3] * 0.003];
            Lens::from(FisheyeLens::new(f, f * a, cx, cy, &d).unwrap())
        },
    );
    let thesis =
        (4.0..12.0f64, 80.0..150.0f64, 0.9..1.1f64, 200.0..600.0f64).prop_map(|(f, s, a, c)| {
            Lens::from(ThesisLens {
                focal_length: f,
                scale: [s, s * a],
                principal_point: [c, 0.8 * c],
            })
        });
    prop_oneof![thesis, pinhole, fisheye]
}

/// A random port or none: tilted up to 0.2 rad, thick or a single
/// interface.
fn any_port() -> impl Strategy<Value = Option<FlatPort>> {
    let port = (
        0.0..0.2f64,
        -3.2..3.2f64,
        1.0..60.0f64,
        prop::sample::select(vec![0.0, 4.0, 12.0, 30.0]),
        1.3..1.8f64,
        1.0..1.6f64,
    )
        .prop_map(|(tilt, az, d, t, g, w)| {
            let n = Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos());
            Some(
                FlatPort::new(
                    n,
                    d,
                    t,
                    RefractiveIndex {
                        inside: 1.0,
                        glass: g,
                        outside: w,
                    },
                )
                .unwrap(),
            )
        });
    prop_oneof![Just(None), port.clone(), port]
}

/// A camera of any lens and port at a random pose.
fn any_camera() -> impl Strategy<Value = Camera> {
    (
        any_lens(),
        any_port(),
        proptest::array::uniform3(-500.0..500.0f64),
        proptest::array::uniform3(-3.0..3.0f64),
    )
        .prop_map(|(lens, port, t, w)| Camera {
            lens,
            port,
            base_from_camera: Pose::new(rotation::exp_so3(&Vector3::from(w)), Vector3::from(t)),
        })
}

/// A point in E_b seen by `cam`: along the camera's axis at a random
/// depth beyond the port, within `tan` of the axis.
fn point_for(cam: &Camera, a: f64, b: f64, z: f64) -> Vector3<f64> {
    let outer = cam.port.map_or(0.0, |p| p.distance + p.thickness);
    let pc = Vector3::new(a * (z + outer), b * (z + outer), z + outer + 1.0);
    cam.base_from_camera.transform_point(&pc)
}

/// Whether the lens' distortion is one-to-one along the segment from the
/// image centre to `pc`'s inside direction (pinhole only; else true).
fn invertible_at(cam: &Camera, pb: &Vector3<f64>) -> bool {
    let Lens::Pinhole(l) = cam.lens else {
        return true;
    };
    let pc = cam.in_camera(pb);
    let d = match &cam.port {
        Some(p) => match p.inside_direction(&pc) {
            Ok(d) => d,
            Err(_) => return false,
        },
        None => pc,
    };
    let (x, y) = (d.x / d.z, d.y / d.z);
    (1..=64).all(|k| {
        let s = k as f64 / 64.0;
        l.distort_derivatives(x * s, y * s)
            .is_some_and(|(_, rho, j, _)| rho > 0.0 && j.determinant() > 0.0)
    })
}

fn central<const R: usize>(
    g: impl Fn(f64) -> nalgebra::SVector<f64, R>,
    h: f64,
) -> nalgebra::SVector<f64, R> {
    (g(h) - g(-h)) / (2.0 * h)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn unproject_of_project_contains_the_point(
        cam in any_camera(),
        a in -0.6..0.6f64,
        b in -0.6..0.6f64,
        z in 5.0..3000.0f64,
    ) {
        let p = point_for(&cam, a, b, z);
        let Ok(uv) = cam.image(&p) else {
            // a point the lens cannot see (beyond its field through a
            // strongly tilted port): nothing to round-trip
            return Ok(());
        };
        prop_assume!(invertible_at(&cam, &p));
        let ray = cam.unproject(&uv).unwrap();
        let dist = ray.distance_to(&p);
        prop_assert!(dist < 1e-6 * (1.0 + (p - ray.origin).norm() / 1000.0), "{dist} {cam:?}");
        prop_assert!((ray.direction.norm() - 1.0).abs() < 1e-12);
        // the ray points at the point, not away from it
        prop_assert!((p - ray.origin).dot(&ray.direction) > 0.0);
    }

    #[test]
    fn every_jacobian_matches_central_differences(
        cam in any_camera(),
        a in -0.5..0.5f64,
        b in -0.5..0.5f64,
        z in 50.0..2000.0f64,
    ) {
        let p = point_for(&cam, a, b, z);
        let Ok(d) = cam.derivatives(&p) else { return Ok(()); };
        let tol = |fd: f64, an: f64, scale: f64| (fd - an).abs() <= 1e-5 * (1.0 + an.abs()) + 1e-7 * scale;
        // point (E_b)
        for k in 0..3 {
            let h = 1e-4 * (1.0 + p.norm() / 1000.0);
            let fd = central(|s| { let mut q = p; q[k] += s; cam.image(&q).unwrap() }, h);
            for r in 0..2 {
                prop_assert!(tol(fd[r], d.point[(r, k)], d.point.amax()), "point {k}: {fd} vs {}", d.point);
            }
        }
        // pose: left perturbation in E_b
        for k in 0..6 {
            let h = if k < 3 { 1e-4 } else { 1e-7 };
            let fd = central(|s| {
                let mut delta = nalgebra::Vector6::zeros();
                delta[k] = s;
                let t = cam.base_from_camera;
                let moved = Pose::new(
                    rotation::exp_so3(&Vector3::new(delta[3], delta[4], delta[5])) * t.rotation,
                    t.translation + Vector3::new(delta[0], delta[1], delta[2]),
                );
                cam.at(moved).image(&p).unwrap()
            }, h);
            for r in 0..2 {
                prop_assert!(tol(fd[r], d.pose[(r, k)], d.pose.amax()), "pose {k}: {fd} vs {}", d.pose);
            }
        }
        // lens parameters
        let theta = cam.lens.parameters();
        for k in 0..theta.len() {
            let h = 1e-6 * (1.0 + theta[k].abs());
            let fd = central(|s| {
                let mut t = theta.clone();
                t[k] += s;
                Camera { lens: cam.lens.with_parameters(&t), ..cam }.image(&p).unwrap()
            }, h);
            for r in 0..2 {
                prop_assert!(tol(fd[r], d.lens[(r, k)], d.lens.amax()),
                    "{} {}: {fd} vs {}", cam.lens.name(), cam.lens.parameter_names()[k], d.lens.column(k));
            }
        }
        // port: distance, normal.x, normal.y, and the water's index
        if let Some(port) = cam.port {
            for k in 0..4 {
                let h = if k == 0 { 1e-4 } else { 1e-7 };
                let fd = central(|s| {
                    let moved = match k {
                        0 => FlatPort { distance: port.distance + s, ..port },
                        1 => port.with_normal_xy(port.normal.x + s, port.normal.y).unwrap(),
                        2 => port.with_normal_xy(port.normal.x, port.normal.y + s).unwrap(),
                        _ => FlatPort { refractive_index: RefractiveIndex {
                            outside: port.refractive_index.outside + s, ..port.refractive_index }, ..port },
                    };
                    Camera { port: Some(moved), ..cam }.image(&p).unwrap()
                }, h);
                let an = if k < 3 { d.port.column(k).into_owned() } else { d.outside_index };
                for r in 0..2 {
                    prop_assert!(tol(fd[r], an[r], an.amax()), "port {k}: {fd} vs {an}");
                }
            }
        }
    }
}
