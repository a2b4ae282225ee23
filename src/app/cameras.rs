//! Camera computations without a session: the image of points, the rays of
//! image points (API.md v1.2, `POST /v1/cameras/project`, `/unproject`).
//! Pure computations on the CPU pool.

use nalgebra::{Vector2, Vector3};

use crate::session::cameras::{self, Ray, SessionCamera};

use super::{App, Error, Result};

/// Most points (or image points) in one request.
pub const MAX_POINTS: usize = 100_000;

fn count(field: &str, n: usize) -> Result<()> {
    if n == 0 || n > MAX_POINTS {
        return Err(Error::invalid(
            field,
            format!("give 1 to {MAX_POINTS} of them"),
        ));
    }
    Ok(())
}

/// Images (px) of `points` (E_b, mm).
pub async fn project(
    app: &App,
    camera: SessionCamera,
    points: Vec<[f64; 3]>,
) -> Result<Vec<Vector2<f64>>> {
    count("points", points.len())?;
    let points = crate::session::grid_points("points", &points)?;
    app.compute(move || {
        let pts: Vec<Vector3<f64>> = points;
        Ok(cameras::project(&camera.camera, &pts)?)
    })
    .await
}

/// Rays in E_b of `image` points (px).
pub async fn unproject(app: &App, camera: SessionCamera, image: Vec<[f64; 2]>) -> Result<Vec<Ray>> {
    count("image", image.len())?;
    app.compute(move || Ok(cameras::unproject(&camera, &image)?))
        .await
}
