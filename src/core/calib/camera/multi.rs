//! Method 2 with several cameras (API "Several cameras"): T_bb1 =
//! `base_from_current` fitted jointly to the views of every camera,
//!
//! ```text
//! F(T) = Σ_v ‖project(camera_{k_v}, P_bb1 + R_bb1 c_v) − m_v‖²
//! ```
//!
//! one residual per view with its camera index `k_v`, one covariance.
//! Each camera may have any lens model and port. Starts: every camera
//! that sees at least 4 points gives its own [`estimate_pnp`] (with its
//! alternative minimum), a camera that sees exactly 3 gives every P3P
//! solution of them; the starts are ranked by the joint cost and the best
//! ones refined jointly (Gauss–Newton with the Armijo rule, then
//! Levenberg–Marquardt, as for one camera), over the left perturbation
//! `T ⊞ [δ_p; δ_r] = (exp([δ_r]×) R, t + δ_p)` in E_b with the rotation
//! scaled by the points' RMS radius. For a view of camera `k`,
//! `∂uv/∂[δ_p; δ_r] = J_k [I, −[R c]×]`, `J_k = ∂uv/∂p_b` of that camera
//! at the point. The lowest refined cost wins.

use nalgebra::{Matrix2x3, Matrix6, SVector, Vector2, Vector3, Vector6};

use super::model::{as_invalid, Camera, Projector};
use super::refine::{orthonormalised, refine, retract_left};
use super::search::{estimate_pnp, CameraOptions};
use super::starts::{p3p_depths, P3pTriple};
use crate::core::calib::geometry::quality_from_normal;
use crate::core::calib::points::{self, Estimate};
use crate::core::error::{ensure_finite_at, Error, Result};
use crate::core::lsq::{Normal, Problem};
use crate::core::pose::Pose;
use crate::core::rotation;

/// One view: the image (px) by camera `camera` of a point known in E_b1
/// (mm). A point seen by several cameras is one view per camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Index into the cameras.
    pub camera: usize,
    /// `c` in E_b1 (mm).
    pub current: Vector3<f64>,
    /// `m` (px).
    pub image: Vector2<f64>,
}

/// The joint estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiCameraEstimate {
    /// T_bb1 and its quality: `quality.residuals` one per view (px), the
    /// covariance over [position (mm); rotation vector (rad)] in E_b.
    pub estimate: Estimate,
    /// The camera index of each residual.
    pub residual_cameras: Vec<usize>,
    /// The camera whose own fit gave the start that won.
    pub start_camera: usize,
}

/// Refined starts at most (the best by joint cost first).
const MAX_REFINED_STARTS: usize = 4;

/// The joint reprojection problem over T_bb1.
pub(crate) struct MultiPnp<'a> {
    projectors: Vec<Projector>,
    views: &'a [View],
    /// `ρ` (mm), the rotation parameters are `ρ δ_r`.
    rot_scale: f64,
}

impl<'a> MultiPnp<'a> {
    pub(crate) fn new(cameras: &[Camera], views: &'a [View], rot_scale: f64) -> Self {
        Self {
            projectors: cameras.iter().map(|c| c.projector()).collect(),
            views,
            rot_scale,
        }
    }

    fn camera_point(&self, x: &Pose, v: &View) -> Vector3<f64> {
        self.projectors[v.camera]
            .camera_from_base
            .transform_point(&x.transform_point(&v.current))
    }

    /// Residual norms (px), or the index of a view without an image.
    pub(crate) fn residuals(&self, x: &Pose) -> std::result::Result<Vec<f64>, usize> {
        self.views
            .iter()
            .enumerate()
            .map(|(i, v)| {
                self.projectors[v.camera]
                    .try_image(&self.camera_point(x, v))
                    .map(|uv| (uv - v.image).norm())
                    .ok_or(i)
            })
            .collect()
    }

    /// Normal equations in `[δ_p; s δ_r]` (E_b).
    pub(crate) fn normal(&self, x: &Pose, s: f64) -> Result<Normal<6>> {
        let mut jtj = Matrix6::zeros();
        let mut jtf = Vector6::zeros();
        let mut cost = 0.0;
        for (i, v) in self.views.iter().enumerate() {
            let pr = &self.projectors[v.camera];
            let rc = x.rotation * v.current;
            let pc = pr.camera_from_base.transform_point(&(rc + x.translation));
            let (uv, jc) = pr
                .jacobian(&pc)
                .map_err(|e| as_invalid(e).at_field(format!("views[{i}]")))?;
            let jb: Matrix2x3<f64> = jc * pr.camera_from_base.rotation;
            let jr = -(jb * rotation::skew(&rc)) / s;
            let r = uv - v.image;
            let mut j = nalgebra::SMatrix::<f64, 2, 6>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&jb);
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&jr);
            jtj += j.transpose() * j;
            jtf += j.transpose() * r;
            cost += r.norm_squared();
        }
        Ok(Normal { jtj, jtf, cost })
    }
}

impl Problem<6> for MultiPnp<'_> {
    type Params = Pose;

    fn cost(&self, x: &Pose) -> Result<f64> {
        let mut cost = 0.0;
        for v in self.views {
            match self.projectors[v.camera].try_image(&self.camera_point(x, v)) {
                Some(uv) => cost += (uv - v.image).norm_squared(),
                None => return Ok(f64::INFINITY),
            }
        }
        Ok(cost)
    }

    fn linearize(&self, x: &Pose) -> Result<Normal<6>> {
        self.normal(x, self.rot_scale)
    }

    fn retract(&self, x: &Pose, d: &SVector<f64, 6>) -> Pose {
        let s = 1.0 / self.rot_scale;
        retract_left(
            x,
            &Vector6::new(d[0], d[1], d[2], d[3] * s, d[4] * s, d[5] * s),
        )
    }

    fn scale(&self, x: &Pose) -> f64 {
        x.translation.amax()
    }
}

/// Estimates T_bb1 jointly from the views of several cameras (see the
/// module docs). Needs at least 4 views of points that are not collinear
/// and one camera that sees at least 3 of them; a view naming a camera
/// that does not exist is an error on `views[i].camera`.
pub fn estimate_pnp_multi(
    cameras: &[Camera],
    views: &[View],
    opts: &CameraOptions,
) -> Result<MultiCameraEstimate> {
    if cameras.is_empty() {
        return Err(Error::invalid("cameras", "at least one camera is needed"));
    }
    for (k, c) in cameras.iter().enumerate() {
        c.validate().map_err(|e| match e {
            Error::InvalidInput { field, reason } => Error::InvalidInput {
                field: format!("cameras[{k}].{field}"),
                reason,
            },
            other => other,
        })?;
    }
    for (i, v) in views.iter().enumerate() {
        if v.camera >= cameras.len() {
            return Err(Error::invalid(
                format!("views[{i}].camera"),
                format!("is {}, but there are {} cameras", v.camera, cameras.len()),
            ));
        }
        ensure_finite_at("views", i, v.current.as_slice())?;
        ensure_finite_at("views", i, v.image.as_slice())?;
    }
    if let Some(s) = opts.image_sigma {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(
                "image_sigma",
                "must be a finite number > 0 px",
            ));
        }
    }
    let current: Vec<Vector3<f64>> = views.iter().map(|v| v.current).collect();
    let geometry = points::check_geometry("views", &current, 4)?;
    let problem = MultiPnp::new(cameras, views, geometry.rms_radius.max(1.0));

    // starts from each camera alone
    let mut starts: Vec<(f64, usize, Pose)> = Vec::new();
    let single = CameraOptions {
        initial: None,
        ..*opts
    };
    for (k, cam) in cameras.iter().enumerate() {
        let mine: Vec<&View> = views.iter().filter(|v| v.camera == k).collect();
        let c: Vec<Vector3<f64>> = mine.iter().map(|v| v.current).collect();
        let m: Vec<Vector2<f64>> = mine.iter().map(|v| v.image).collect();
        let mut add = |x: Pose| {
            let cost = problem.cost(&x).unwrap_or(f64::INFINITY);
            if cost.is_finite() {
                starts.push((cost, k, x));
            }
        };
        if c.len() >= 4 {
            if let Ok(e) = estimate_pnp(cam, &c, &m, &single) {
                add(e.estimate.base_from_current);
                if let Some(a) = e.alternative {
                    add(a.base_from_current);
                }
            }
        } else if c.len() == 3 {
            for x in p3p_starts(cam, &c, &m) {
                add(x);
            }
        }
    }
    if let Some(initial) = opts.initial {
        let cost = problem.cost(&initial)?;
        if !cost.is_finite() {
            return Err(Error::invalid(
                "initial",
                "puts a point out of its camera's view",
            ));
        }
        starts.push((cost, usize::MAX, initial));
    }
    if starts.is_empty() {
        return Err(Error::degenerate(
            "no camera's own views give a pose that puts every point in view of its camera: each camera needs 3 points in general position, or the images do not fit these points",
        ));
    }
    starts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut best: Option<(crate::core::lsq::Solution<Pose>, usize)> = None;
    let mut last_error = None;
    for (_, k, x) in starts.iter().take(MAX_REFINED_STARTS) {
        match refine(&problem, *x, opts.stopping) {
            Ok(s) => {
                if best.as_ref().map_or(true, |(b, _)| s.cost < b.cost) {
                    best = Some((s, *k));
                }
            }
            Err(e) => last_error = Some(e),
        }
    }
    let Some((mut sol, start_camera)) = best else {
        return Err(last_error.unwrap_or_else(|| Error::degenerate("no start could be refined")));
    };
    sol.x = orthonormalised(&sol.x);
    let residuals = problem.residuals(&sol.x).map_err(|i| {
        Error::not_visible(
            format!("views[{i}]"),
            "has no image in its camera at the solution",
        )
    })?;
    let mut ne = problem.normal(&sol.x, 1.0)?;
    let unit_variance = if let Some(sigma) = opts.image_sigma {
        let w = 1.0 / (sigma * sigma);
        ne.jtj *= w;
        ne.jtf *= w.sqrt();
        ne.cost *= w;
        true
    } else {
        false
    };
    let quality = quality_from_normal(
        &ne,
        residuals,
        2 * views.len(),
        geometry.rms_radius,
        unit_variance,
    )?;
    Ok(MultiCameraEstimate {
        estimate: Estimate {
            base_from_current: sol.x,
            points_used: views.len(),
            iterations: sol.iterations,
            converged: sol.converged(),
            quality,
        },
        residual_cameras: views.iter().map(|v| v.camera).collect(),
        start_camera: if start_camera == usize::MAX {
            views[0].camera
        } else {
            start_camera
        },
    })
}

/// Every P3P solution of three views of one camera, as T_bb1.
fn p3p_starts(cam: &Camera, c: &[Vector3<f64>], m: &[Vector2<f64>]) -> Vec<Pose> {
    let pr = cam.projector();
    let Ok(bearings) = m
        .iter()
        .map(|uv| pr.bearing(uv))
        .collect::<Result<Vec<_>>>()
    else {
        return Vec::new();
    };
    let rays: [Vector3<f64>; 3] =
        std::array::from_fn(|i| Vector3::new(bearings[i].x, bearings[i].y, 1.0).normalize());
    let world = [c[0], c[1], c[2]];
    let (depths, n) = p3p_depths(&P3pTriple::new(&rays, &world));
    depths[..n]
        .iter()
        .filter_map(|s| {
            let in_camera = [rays[0] * s[0], rays[1] * s[1], rays[2] * s[2]];
            points::closed_form(&in_camera, &world).ok()
        })
        .map(|camera_from_current| cam.base_from_camera.compose(&camera_from_current))
        .collect()
}
