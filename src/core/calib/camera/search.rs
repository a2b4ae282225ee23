//! The start strategy of [`estimate_pnp`] (which closed-form starts, the
//! mirror, the fallbacks), the pick of the best refined solution and its
//! alternative, and the thesis' lifted variant [`estimate_lifted`].

use nalgebra::{Vector2, Vector3};

use super::lens::MIN_DEPTH_MM;
use super::model::{check_depth, Camera};
use super::refine::{orthonormalised, refine, PnpProblem};
use super::starts::{mirror, Axes, StartKind};
use crate::core::calib::geometry::principal_axes;
use crate::core::calib::points::{self, Estimate};
use crate::core::error::{ensure_finite, ensure_finite_at, Error, Result};
use crate::core::lsq::{self, Problem, Stopping};
use crate::core::pose::Pose;

/// Ratio `s₃ / s₁` of the smallest to the largest singular value of the
/// centred point set below which the points are flagged coplanar: they lie
/// within 1% of their extent from one plane, where the reprojection error of
/// a planar target may have two local minima (see [`CameraEstimate`]).
pub const COPLANAR_RATIO: f64 = 1e-2;

/// A second local minimum whose cost is at most this many times the best
/// one's (reprojection RMS within a factor of 2) makes the pose
/// [`CameraEstimate::ambiguous`].
pub const AMBIGUITY_COST_RATIO: f64 = 4.0;

/// `s₃ / s₁` below which EPnP's fourth control point is not used (the set is
/// planar to rounding) and only the homography start is tried.
const EPNP_MIN_RATIO: f64 = 1e-6;

/// Two refined solutions closer than this (rad, and mm relative to the
/// translation size) are the same local minimum.
const SAME_MINIMUM: f64 = 1e-6;

/// The DLT start needs this many points (11 unknowns, 2 equations each)...
const DLT_MIN_POINTS: usize = 6;
/// ...and `s₃ / s₁` at least this (thinner sets make its system
/// ill-conditioned). It is a fallback start only.
const DLT_MIN_RATIO: f64 = 0.05;

/// Point sets with depth and fewer points than this also get a P3P start.
const P3P_BELOW: usize = 6;

/// Options of [`estimate_pnp`].
#[derive(Debug, Clone, Copy)]
pub struct CameraOptions {
    /// Stopping rule of the Levenberg–Marquardt refinement.
    pub stopping: Stopping,
    /// Start of the refinement (T_bb1); the global starts when `None`.
    pub initial: Option<Pose>,
    /// Image noise σ (pixels, iid on u and v). When given the covariance is
    /// `σ² (JᵀJ)⁻¹`, the Cramér–Rao bound; otherwise the residual variance
    /// `F / (2n − 6)` replaces σ².
    pub image_sigma: Option<f64>,
}

/// Default relative step tolerance of the refinement. With image noise the
/// iterations converge linearly once the noise dominates (a rate of ~0.02
/// per step on the thesis grid), so the steps from 1e-10 to 1e-12 of the
/// translation size move the pose by less than 1e-9 mm and only cost time;
/// noise-free data converges quadratically either way.
pub const DEFAULT_TOLERANCE: f64 = 1e-10;

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            stopping: Stopping {
                tolerance: DEFAULT_TOLERANCE,
                ..Stopping::default()
            },
            initial: None,
            image_sigma: None,
        }
    }
}

/// The other local minimum of a planar target's reprojection error.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alternative {
    /// T_bb1 at that minimum.
    pub base_from_current: Pose,
    /// Its reprojection RMS (pixels).
    pub residual_rms: f64,
}

/// A PnP estimate of T_bb1.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraEstimate {
    /// The estimate; `quality.residuals` are per-point reprojection error
    /// norms (pixels), the covariance is over [position (mm); rotation vector
    /// (rad)] in E_b (left perturbation), the condition number scales the
    /// rotation columns by the RMS radius of `points_in_current`.
    pub estimate: Estimate,
    /// The points lie within [`COPLANAR_RATIO`] of their extent from a plane.
    pub coplanar: bool,
    /// A second, distinct local minimum was found with a cost at most
    /// [`AMBIGUITY_COST_RATIO`] times the best: the image alone hardly tells
    /// the two poses apart (see `alternative`).
    pub ambiguous: bool,
    /// The best distinct other local minimum found, if any (whether or not it
    /// is close enough in cost to make the estimate ambiguous).
    pub alternative: Option<Alternative>,
}

/// Reprojection RMS (pixels per point) above which the fallback starts are
/// tried too when no image noise is given: a fit that poor is more likely a
/// wrong local minimum than sub-pixel detection noise.
const POOR_FIT_RMS_PX: f64 = 2.0;

/// With a given image σ the threshold is this many times the RMS expected
/// at the optimum, `√2 σ`.
const POOR_FIT_SIGMAS: f64 = 2.0;

/// The refined solutions found so far (all T_bb1) and how to add to them.
struct Search<'a, 'p> {
    problem: &'a PnpProblem<'p>,
    axes: &'a Axes,
    stop: Stopping,
    rms_radius: f64,
    solutions: Vec<lsq::Solution<Pose>>,
    last_error: Option<Error>,
}

/// Index of the lowest-cost solution.
fn best_index(solutions: &[lsq::Solution<Pose>]) -> Option<usize> {
    (0..solutions.len()).min_by(|&a, &b| solutions[a].cost.total_cmp(&solutions[b].cost))
}

impl Search<'_, '_> {
    fn best(&self) -> Option<&lsq::Solution<Pose>> {
        best_index(&self.solutions).map(|b| &self.solutions[b])
    }

    /// RMS reprojection error of the best solution (pixels per point).
    fn best_rms(&self) -> Option<f64> {
        let n = self.problem.current.len() as f64;
        self.best().map(|s| (s.cost / n).sqrt())
    }

    /// Refines every start (in order of its cost) that can be evaluated. A
    /// start is not skipped because it fits worse than a solution already
    /// refined: with few coplanar points the closed form nearest the truth
    /// can start far worse than another start that then refines into a
    /// wrong local minimum (a 5-point planar case, kept in
    /// `proptest-regressions/core/calib/camera/tests.txt`, did exactly
    /// that: the P3P start at cost 2.5 refined to 1.69 while the
    /// homography's start at 82 was skipped, and the global minimum was
    /// 0.06). There are at most four starts.
    fn refine_starts(&mut self, starts: &[Pose]) {
        let mut order: Vec<(f64, Pose)> = starts
            .iter()
            .map(|s| (self.problem.cost(s).unwrap_or(f64::INFINITY), *s))
            .collect();
        order.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (start_cost, start) in order {
            if start_cost.is_nan() {
                continue;
            }
            match refine(self.problem, start, self.stop) {
                Ok(s) => self.solutions.push(s),
                Err(e) => self.last_error = Some(e),
            }
        }
    }

    /// Refines the mirror of the best solution ([`mirror`]): the other
    /// minimum of planar targets, and close to one for any set seen under
    /// weak perspective (far from the camera, depth reversal hardly changes
    /// the image), so it is tried for every set. It is first refined to
    /// [`SCREEN_TOLERANCE`] only, enough to tell which minimum it runs to,
    /// and finished to the full tolerance only when that is another minimum
    /// than the best.
    fn try_mirror(&mut self) {
        let Some(best) = self.best().map(|s| s.x) else {
            return;
        };
        let camera_from_base = self.problem.proj.camera_from_base;
        let Some(m) = mirror(self.axes, &camera_from_base.compose(&best)) else {
            return;
        };
        let start = camera_from_base.inverse().compose(&m);
        let screen = Stopping {
            tolerance: self.stop.tolerance.max(SCREEN_TOLERANCE),
            ..self.stop
        };
        let Ok(s) = refine(self.problem, start, screen) else {
            return;
        };
        let (dp, dr) = s.x.distance(&best);
        let size = SCREEN_SAME * (1.0 + best.translation.amax());
        if dp <= size && dr * self.rms_radius <= size {
            return;
        }
        if let Ok(mut f) = refine(self.problem, s.x, self.stop) {
            f.iterations += s.iterations;
            self.solutions.push(f);
        }
    }
}

/// Estimates T_bb1 = `base_from_current` from the images of points known in
/// E_b1 by a camera known in E_b (perspective-n-point; see the module docs).
///
/// Needs at least 4 points, not collinear ([`points::check_geometry`]), else
/// [`Error::Degenerate`]; `image` must pair with `points_in_current`.
/// Coplanar sets are legal and flagged; their mirror solution is tried too
/// and the better kept. A given `initial` that puts a point behind the camera
/// is an error on `initial`; if no pose found puts every point in front of
/// the camera, [`Error::Degenerate`].
pub fn estimate_pnp(
    camera: &Camera,
    points_in_current: &[Vector3<f64>],
    image: &[Vector2<f64>],
    opts: &CameraOptions,
) -> Result<CameraEstimate> {
    camera.validate()?;
    if image.len() != points_in_current.len() {
        return Err(Error::invalid(
            "image",
            format!(
                "has {} points, points_in_current has {}",
                image.len(),
                points_in_current.len()
            ),
        ));
    }
    let geometry = points::check_geometry("points_in_current", points_in_current, 4)?;
    for (i, m) in image.iter().enumerate() {
        ensure_finite_at("image", i, m.as_slice())?;
    }
    if let Some(s) = opts.image_sigma {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(
                "image_sigma",
                "must be a finite number > 0 px",
            ));
        }
    }
    let [s1, _, s3] = geometry.singular_values;
    let coplanar = s3 < COPLANAR_RATIO * s1;

    let problem = PnpProblem::new(camera, points_in_current, image, geometry.rms_radius);
    let proj = problem.proj;
    let base_from_camera = camera.base_from_camera;
    let axes = principal_axes(points_in_current);

    let mut search = Search {
        problem: &problem,
        axes: &axes,
        stop: opts.stopping,
        rms_radius: geometry.rms_radius,
        solutions: Vec::with_capacity(4),
        last_error: None,
    };
    if let Some(initial) = opts.initial {
        ensure_finite("initial.position", initial.translation.as_slice())?;
        ensure_finite("initial.rotation", initial.rotation.as_slice())?;
        if let Some(i) = problem.first_behind(&initial) {
            return Err(Error::invalid(
                "initial",
                format!("puts points_in_current[{i}] behind the camera"),
            ));
        }
        search.refine_starts(&[initial]);
        search.try_mirror();
    } else {
        let normalised: Vec<Vector2<f64>> = image
            .iter()
            .enumerate()
            .map(|(i, m)| {
                proj.bearing(m)
                    .map_err(|e| e.at_field(format!("image[{i}]")))
            })
            .collect::<Result<_>>()?;
        let n = points_in_current.len();
        let has_depth = s3 >= EPNP_MIN_RATIO * s1;
        // The closed-form starts: EPnP where the set has depth; P3P below
        // six points (EPnP's null space has up to four dimensions there);
        // the homography for coplanar sets.
        let mut primary = Vec::with_capacity(3);
        if has_depth {
            primary.push(StartKind::Epnp);
        }
        if n < P3P_BELOW && (has_depth || coplanar) {
            primary.push(StartKind::P3p);
        }
        if coplanar {
            primary.push(StartKind::Homography);
        }
        // The others (the DLT where it is well posed) are fallbacks, for
        // when no primary start puts every point in front of the camera or
        // the best fit is poor. (As a further start on every call the DLT
        // made the thesis grid refine more starts and was no more robust.)
        let mut fallback: Vec<StartKind> = [StartKind::P3p, StartKind::Homography]
            .into_iter()
            .filter(|k| !primary.contains(k))
            .collect();
        if n >= DLT_MIN_POINTS && s3 >= DLT_MIN_RATIO * s1 {
            fallback.insert(0, StartKind::Dlt);
        }
        let compute = |kinds: &[StartKind]| -> Vec<Pose> {
            kinds
                .iter()
                .filter_map(|k| k.start(&axes, points_in_current, &normalised))
                .map(|x| base_from_camera.compose(&x))
                .filter(|t| problem.first_behind(t).is_none())
                .collect()
        };
        let mut starts = compute(&primary);
        let mut fallback_done = false;
        if starts.is_empty() {
            starts = compute(&fallback);
            fallback_done = true;
        }
        search.refine_starts(&starts);
        search.try_mirror();
        let poor = opts.image_sigma.map_or(POOR_FIT_RMS_PX, |s| {
            POOR_FIT_SIGMAS * std::f64::consts::SQRT_2 * s
        });
        if !fallback_done && search.best_rms().map_or(true, |r| r > poor) {
            let before = search.best().map(|s| s.x);
            search.refine_starts(&compute(&fallback));
            if search.best().map(|s| s.x) != before {
                search.try_mirror();
            }
        }
    }
    let Search {
        mut solutions,
        last_error,
        ..
    } = search;
    let Some(b) = best_index(&solutions) else {
        return Err(last_error.unwrap_or_else(|| {
            Error::degenerate(
                "no pose places every point in front of the camera: the image does not fit these points",
            )
        }));
    };
    for s in &mut solutions {
        s.x = orthonormalised(&s.x);
    }
    let best = solutions[b].clone();
    if let Some(i) = problem.first_behind(&best.x) {
        return Err(Error::invalid(
            format!("points_in_current[{i}]"),
            "is behind the camera at the solution",
        ));
    }

    // The best distinct other minimum.
    let scale = 1.0 + best.x.translation.amax();
    let alternative = solutions
        .iter()
        .filter(|s| {
            let (dp, dr) = s.x.distance(&best.x);
            dr > SAME_MINIMUM || dp > SAME_MINIMUM * scale
        })
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .map(|s| Alternative {
            base_from_current: s.x,
            residual_rms: (s.cost / points_in_current.len() as f64).sqrt(),
        });
    let ambiguous = solutions.iter().any(|s| {
        let (dp, dr) = s.x.distance(&best.x);
        (dr > SAME_MINIMUM || dp > SAME_MINIMUM * scale)
            && s.cost <= AMBIGUITY_COST_RATIO * best.cost
    });

    let residuals = problem.residuals(&best.x).map_err(|i| {
        Error::invalid(
            format!("points_in_current[{i}]"),
            "is behind the camera at the solution",
        )
    })?;
    let mut ne = problem.normal(&best.x, 1.0)?;
    let unit_variance = if let Some(sigma) = opts.image_sigma {
        let w = 1.0 / (sigma * sigma);
        ne.jtj *= w;
        ne.jtf *= w.sqrt();
        ne.cost *= w;
        true
    } else {
        false
    };
    let quality = points::quality_from_normal(
        &ne,
        residuals,
        2 * points_in_current.len(),
        geometry.rms_radius,
        unit_variance,
    )?;
    Ok(CameraEstimate {
        estimate: Estimate {
            base_from_current: best.x,
            points_used: points_in_current.len(),
            iterations: best.iterations,
            converged: best.converged(),
            quality,
        },
        coplanar,
        ambiguous,
        alternative,
    })
}

/// Relative step tolerance to which a further start is refined before it is
/// known to lead to a new minimum: the iterate is then within about that
/// fraction of the translation size of its minimum.
const SCREEN_TOLERANCE: f64 = 1e-5;

/// Relative distance (position, and rotation times the RMS radius, over
/// `1 + |translation|`) within which a screened solution is taken for the
/// best one: a hundred times the distance [`SCREEN_TOLERANCE`] leaves.
const SCREEN_SAME: f64 = 1e-3;

/// The thesis' variant of method 2 (3.27–3.30): lift each image point
/// `image[i]` with its known depth `depth[i]` (`z_c`, mm) back to E_b with
/// [`Camera::lift`], then run method 1 on the pairs (lifted point in E_b,
/// `points_in_current[i]` in E_b1). Residuals are then in mm.
pub fn estimate_lifted(
    camera: &Camera,
    points_in_current: &[Vector3<f64>],
    image: &[Vector2<f64>],
    depth: &[f64],
    opts: &points::Options,
) -> Result<Estimate> {
    camera.validate()?;
    let n = points_in_current.len();
    if image.len() != n {
        return Err(Error::invalid(
            "image",
            format!("has {} points, points_in_current has {n}", image.len()),
        ));
    }
    if depth.len() != n {
        return Err(Error::invalid(
            "depth",
            format!("has {} values, points_in_current has {n}", depth.len()),
        ));
    }
    let lifted = image
        .iter()
        .zip(depth)
        .enumerate()
        .map(|(i, (m, z))| {
            ensure_finite_at("image", i, m.as_slice())?;
            ensure_finite_at("depth", i, &[*z])?;
            if *z <= MIN_DEPTH_MM {
                check_depth(&format!("depth[{i}]"), *z)?;
            }
            camera.lift(m, *z)
        })
        .collect::<Result<Vec<_>>>()?;
    points::estimate(&lifted, points_in_current, opts)
}
