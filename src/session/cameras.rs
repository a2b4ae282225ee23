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

/// What a projection or a ray whose numbers leave double precision says
/// (a camera of extreme numbers, e.g. a scale of 1e-320 px/mm): an answer
/// would hold no number.
pub const OVERFLOW: &str =
    "overflows double precision with this camera's numbers (no finite answer)";

/// Images (px) of points in E_b (mm); a point the camera cannot see is an
/// error naming `points[i]`; one whose image overflows is bad input.
pub fn project(camera: &Camera, points: &[Vector3<f64>]) -> Result<Vec<Vector2<f64>>> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let field = format!("points[{i}]");
            let image = camera
                .image(p)
                .map_err(|e| Error::Core(e.at_field(field.clone())))?;
            if !(image.x.is_finite() && image.y.is_finite()) {
                return Err(Error::invalid(field, OVERFLOW));
            }
            Ok(image)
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
            let ray = camera
                .camera
                .unproject(&Vector2::from(*m))
                .map_err(|e| Error::Core(e.at_field(field.clone())))?;
            if !(ray.origin.iter().chain(ray.direction.iter())).all(|x| x.is_finite()) {
                return Err(Error::invalid(field, OVERFLOW));
            }
            Ok(ray)
        })
        .collect()
}
