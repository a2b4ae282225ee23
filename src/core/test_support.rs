//! Helpers shared by the core's unit tests: the reference vectors of
//! `../shared/reference` and small fixed point sets (mm).

use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

use crate::core::pose::Pose;
use crate::core::rotation;

include!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/support/reference_path.rs"
));

/// A file of `../shared/reference` (or its copy in tests/data), parsed.
pub fn reference(name: &str) -> serde_json::Value {
    let path = reference_path(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

/// A JSON array of numbers.
pub fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// A JSON `[x, y, z]`.
pub fn vec3(v: &serde_json::Value) -> Vector3<f64> {
    let a = floats(v);
    Vector3::new(a[0], a[1], a[2])
}

/// The 8 corners of a 200 x 150 x 120 mm box away from the origin.
pub fn cube_points() -> Vec<Vector3<f64>> {
    (0..8)
        .map(|i| {
            Vector3::new(
                (i & 1) as f64 * 200.0 + 100.0,
                ((i >> 1) & 1) as f64 * 150.0 - 50.0,
                ((i >> 2) & 1) as f64 * 120.0 + 30.0,
            )
        })
        .collect()
}

/// Poses with translations in ±`max_mm` per axis and rotation vectors in
/// ±`max_rad` per component.
pub fn any_pose(max_mm: f64, max_rad: f64) -> impl Strategy<Value = Pose> {
    (
        proptest::array::uniform3(-max_mm..max_mm),
        proptest::array::uniform3(-max_rad..max_rad),
    )
        .prop_map(|(t, w)| Pose::new(rotation::exp_so3(&Vector3::from(w)), Vector3::from(t)))
}

/// `t · c_i` plus `[noise[3i], noise[3i+1], noise[3i+2]]` (mm): point pairs
/// with additive noise on the E_b side.
pub fn moved_with_noise(t: &Pose, current: &[Vector3<f64>], noise: &[f64]) -> Vec<Vector3<f64>> {
    current
        .iter()
        .enumerate()
        .map(|(i, c)| {
            t.transform_point(c) + Vector3::new(noise[3 * i], noise[3 * i + 1], noise[3 * i + 2])
        })
        .collect()
}

/// The axes of a camera (the columns of its rotation in E_b) whose optical
/// axis z is `z` (a unit vector): x level (normal to E_b's z) unless the
/// axis is nearly vertical, then normal to E_b's x; y = z × x.
pub fn camera_axes(z: Vector3<f64>) -> Matrix3<f64> {
    let helper = if z.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let x = helper.cross(&z).normalize();
    let y = z.cross(&x);
    Matrix3::from_columns(&[x, y, z])
}
