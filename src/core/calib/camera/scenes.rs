//! Simulated cells for the camera tests (and the accuracy study): cameras
//! of any model behind flat ports, grids, robot tool poses, image noise.

use nalgebra::{Vector2, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::{Camera, FlatPort, Lens, PinholeLens, RefractiveIndex};
use crate::core::pose::Pose;
use crate::core::rotation;
use crate::core::test_support::camera_axes;

/// A camera at `from` (E_b, mm) looking at `target`.
pub(crate) fn look_at(
    lens: impl Into<Lens>,
    port: Option<FlatPort>,
    from: Vector3<f64>,
    target: Vector3<f64>,
) -> Camera {
    let axes = camera_axes((target - from).normalize());
    Camera::with_lens(lens, port, Pose::new(axes, from)).unwrap()
}

/// Air, acrylic, water.
pub(crate) const WATER: RefractiveIndex = RefractiveIndex {
    inside: 1.0,
    glass: 1.49,
    outside: 1.333,
};

/// A flat port facing along the optical axis (tilted by `tilt` rad about
/// the camera's x axis): inner surface at `distance`, `thickness` of
/// acrylic, water outside.
pub(crate) fn water_port(distance: f64, thickness: f64, tilt: f64) -> FlatPort {
    FlatPort::new(
        Vector3::new(0.0, tilt.sin(), tilt.cos()),
        distance,
        thickness,
        WATER,
    )
    .unwrap()
}

/// An 800 px pinhole for a 1280 x 960 image with radial `k1` (and `k2`).
pub(crate) fn lens_k(k1: f64, k2: f64) -> PinholeLens {
    PinholeLens::new(800.0, 800.0, 640.0, 480.0, &[k1, k2, 0.0, 0.0]).unwrap()
}

/// `n` points uniform in a box of half-sizes `half` around `centre`.
pub(crate) fn box_points(
    rng: &mut ChaCha8Rng,
    n: usize,
    centre: Vector3<f64>,
    half: Vector3<f64>,
) -> Vec<Vector3<f64>> {
    (0..n)
        .map(|_| {
            centre
                + Vector3::new(
                    rng.gen_range(-half.x..half.x),
                    rng.gen_range(-half.y..half.y),
                    rng.gen_range(-half.z..half.z),
                )
        })
        .collect()
}

/// A pose with translation within ±`mm` and rotation vector within ±`rad`.
pub(crate) fn random_pose(rng: &mut ChaCha8Rng, mm: f64, rad: f64) -> Pose {
    let t = Vector3::new(
        rng.gen_range(-mm..mm),
        rng.gen_range(-mm..mm),
        rng.gen_range(-mm..mm),
    );
    let w = Vector3::new(
        rng.gen_range(-rad..rad),
        rng.gen_range(-rad..rad),
        rng.gen_range(-rad..rad),
    );
    Pose::new(rotation::exp_so3(&w), t)
}

/// Gaussian image noise of σ px per coordinate.
pub(crate) fn noise(rng: &mut ChaCha8Rng, sigma: f64) -> Vector2<f64> {
    let a: f64 = StandardNormal.sample(rng);
    let b: f64 = StandardNormal.sample(rng);
    Vector2::new(a, b) * sigma
}

/// `n` tool poses in E_b holding `marker` (tool frame) in view of every
/// one of `cameras` in turn (sample `s` seen by camera `s % len`): tool
/// positions uniform in the box `half` around `centre`, orientations
/// within `rad` of the identity; a pose whose marker images outside the
/// 1280 x 960 sensor (or not at all) is drawn again. Images exact, plus
/// Gaussian noise of `sigma` px.
#[allow(clippy::too_many_arguments)] // a scene's parameters, each named
pub(crate) fn robot_samples(
    rng: &mut ChaCha8Rng,
    n: usize,
    cameras: &[Camera],
    marker: &Vector3<f64>,
    centre: Vector3<f64>,
    half: Vector3<f64>,
    rad: f64,
    sigma: f64,
) -> Vec<super::CalibrationSample> {
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let k = out.len() % cameras.len();
        let p = box_points(rng, 1, centre, half)[0];
        let w = if rad > 0.0 {
            Vector3::new(
                rng.gen_range(-rad..rad),
                rng.gen_range(-rad..rad),
                rng.gen_range(-rad..rad),
            )
        } else {
            Vector3::zeros()
        };
        let tool = Pose::new(rotation::exp_so3(&w), p);
        let Ok(uv) = cameras[k].image(&tool.transform_point(marker)) else {
            continue;
        };
        if !(20.0..1260.0).contains(&uv.x) || !(20.0..940.0).contains(&uv.y) {
            continue;
        }
        out.push(super::CalibrationSample {
            base_from_tool: tool,
            image: uv + noise(rng, sigma),
            camera: k,
        });
    }
    out
}
