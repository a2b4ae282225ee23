//! Cameras for the service's use cases: the core's camera models
//! ([`crate::core::calib::camera`]) and what a session adds to a camera
//! (the size of its images), with projection and unprojection checked
//! point by point.
//!
//! Units: mm, px.

use nalgebra::{Vector2, Vector3};

pub use crate::core::calib::camera::{
    Camera, FisheyeLens, FlatPort, Lens, LensModel, PinholeLens, Ray, RefractiveIndex, ThesisLens,
};

use super::{Error, Result};

/// A camera as a session (or a request) gives it: the camera, and the size
/// of its images when given.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionCamera {
    pub camera: Camera,
    /// `[width, height]` (px).
    pub image_size: Option<[f64; 2]>,
    /// Whether the camera's pose was given (method `camera-calibration`
    /// may start without one: then `camera.base_from_camera` is the
    /// identity, a placeholder the calibration replaces).
    pub pose_given: bool,
}

impl SessionCamera {
    /// Checks that an image point is within the image (when its size is
    /// known): `0 ≤ u ≤ width`, `0 ≤ v ≤ height`; `field` names it.
    pub fn check_image(&self, field: &str, image: &[f64; 2]) -> Result<()> {
        if !image.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid(field, "must be finite numbers (px)"));
        }
        if let Some([w, h]) = self.image_size {
            let [u, v] = *image;
            if !(0.0..=w).contains(&u) || !(0.0..=h).contains(&v) {
                return Err(Error::invalid(
                    field,
                    format!("[{u}, {v}] is outside the image of {w} x {h} px"),
                ));
            }
        }
        Ok(())
    }
}

/// Images (px) of points in E_b (mm); a point the camera cannot see is an
/// error naming `points[i]`.
pub fn project(camera: &Camera, points: &[Vector3<f64>]) -> Result<Vec<Vector2<f64>>> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            camera
                .image(p)
                .map_err(|e| Error::Core(e.at_field(format!("points[{i}]"))))
        })
        .collect()
}

/// Rays in E_b of image points (px), each checked against the image size;
/// errors name `image[i]`.
pub fn unproject(camera: &SessionCamera, image: &[[f64; 2]]) -> Result<Vec<Ray>> {
    image
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let field = format!("image[{i}]");
            camera.check_image(&field, m)?;
            camera
                .camera
                .unproject(&Vector2::from(*m))
                .map_err(|e| Error::Core(e.at_field(field)))
        })
        .collect()
}
