//! Calibrating the camera with the robot holding a marker (API method
//! `camera-calibration`): the robot, at its known base E_b, moves a marker
//! (known, or refined, at `m` in the tool frame) through the view of one
//! or more fixed cameras; sample `s` gives the tool's pose `T_s` in E_b
//! (forward kinematics, or the controller's report), the marker's image
//! `u_s` (px) and the camera `k_s` that saw it. The model
//!
//! ```text
//! û_s = project(camera_{k_s}, T_s m)        r_s = û_s − u_s  (px)
//! ```
//!
//! is fitted over what `refine` names: each camera's pose in E_b (a left
//! perturbation `R' = exp([δ]×) R`, `P' = P + δp`), its matrix `fx, fy,
//! cx, cy`, its distortion coefficients (every one given), its port's
//! distance and normal (`n_x, n_y`, `n_z = √(1 − n_x² − n_y²)`; thickness
//! and indices stay) and the marker. The Jacobian is analytic:
//! [`Camera::derivatives`] gives `∂û/∂(pose, lens, port, point)`, and
//! `∂û/∂m = ∂û/∂p · R_s`.
//!
//! # Steps
//!
//! 1. Checks (typed errors, naming the field or the parameters): too few
//!    samples for the parameter count (`2n ≥ p`, one more when σ is
//!    estimated from the residuals); a camera without samples; the matrix
//!    with the pose from coplanar marker points (a plane's homography has
//!    8 degrees of freedom, pose and matrix 10: Zhang 2000); the marker
//!    with the poses when the tool never rotated (a marker offset is then
//!    a translation of every point, the same as moving the cameras).
//! 2. Start: a camera without a pose gets it from PnP
//!    ([`super::estimate_pnp`]) on its samples, the marker points in E_b
//!    (`T_s m`) against their images, with the camera at the identity (so
//!    the estimate is `camera_from_base`); its closed-form starts work on
//!    the unprojected rays' bearings, the port's offsets left out, and its
//!    refinement includes the port.
//! 3. Levenberg–Marquardt with Marquardt's scaling ([`super::lm`]), coarse
//!    to fine: the pose with the matrix, then with the distortion, then
//!    everything named (from a start by PnP with a rough lens, fitting all
//!    at once can end in a local minimum). A fit that runs into the edge of
//!    the parameters' domain before its minimum (a port distance driven to
//!    0: the data do not observe it) is [`Error::Degenerate`] saying so.
//! 4. The scaled Jacobian `J S⁻¹` (`S` its column norms) by SVD: its
//!    condition number `s_max/s_min`, a rank test (`s_min < 1e-10 s_max`
//!    is [`Error::Degenerate`], naming the parameters of the null
//!    direction), and the covariance `σ² (JᵀJ)⁻¹ = σ² S⁻¹ V Σ⁻² Vᵀ S⁻¹` over
//!    the named parameters, `σ²` the given image noise squared, or
//!    `‖r‖² / (2n − p)`.
//! 5. Leave-one-out validation in the linearised (hat-matrix) form: with
//!    `H_ss = J_s (JᵀJ)⁻¹ J_sᵀ` the 2x2 leverage block of sample `s`, the
//!    residual of `s` predicted by the fit without it is
//!    `(I − H_ss)⁻¹ r_s` (exact for a linear model; checked against real
//!    refits in the tests).
//! 6. With a declared noise, the model check
//!    ([`crate::core::calib::model_check`]): radial terms, a mis-modelled
//!    port, a refit behind a nominal water window when a camera has none,
//!    and a marker offset (pose-dependent) when the marker is not refined.

use nalgebra::{DMatrix, DVector, Matrix2, Vector2, Vector3};

use super::check::{camera_candidates, nominal_ports, refit_port_candidate, Fitted, Row};
use super::lens::LensModel;
use super::lm::{self, DenseProblem};
use super::model::Camera;
use super::port::FlatPort;
use super::refine::retract_left;
use super::search::{estimate_pnp, CameraOptions, COPLANAR_RATIO};
use crate::core::calib::geometry;
use crate::core::calib::model_check::{self, Candidate, Evidence, ModelCheck, Pattern};
use crate::core::error::{ensure_finite, Error, Result};
use crate::core::lsq::Stopping;
use crate::core::pose::Pose;
use crate::core::rotation;

/// A camera as the calibration starts from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationCamera {
    /// The lens (its matrix and coefficients are the start when refined).
    pub lens: super::Lens,
    /// The port, if any (its distance and normal are the start when
    /// refined).
    pub port: Option<FlatPort>,
    /// The camera's pose in E_b; `None`: started from the samples by PnP
    /// (then `refine.pose` must be set).
    pub base_from_camera: Option<Pose>,
}

/// One sample: the tool's pose in E_b, the marker's image and the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationSample {
    /// `T_s`: the tool's pose in E_b (mm).
    pub base_from_tool: Pose,
    /// The marker's image (px).
    pub image: Vector2<f64>,
    /// Index of the camera that saw it.
    pub camera: usize,
}

/// What the calibration estimates (API `refine`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Refine {
    pub pose: bool,
    /// `fx, fy, cx, cy`.
    pub matrix: bool,
    /// Every distortion coefficient the lens was given.
    pub distortion: bool,
    /// The port's distance and normal.
    pub port: bool,
    /// The marker's position in the tool frame.
    pub marker: bool,
}

impl Refine {
    /// The API's default, `["pose"]`.
    pub fn pose() -> Refine {
        Refine {
            pose: true,
            ..Refine::default()
        }
    }
}

/// How parameter names are prefixed: `camera.` (a session created with
/// `"camera"`) or `cameras[i].` (with `"cameras"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Naming {
    #[default]
    Camera,
    Cameras,
}

/// Options of [`calibrate_cameras`].
#[derive(Debug, Clone, Copy)]
pub struct CalibrationOptions {
    pub refine: Refine,
    /// Image noise σ (px per coordinate); `None`: estimated from the
    /// residuals (and no model check).
    pub image_sigma: Option<f64>,
    pub naming: Naming,
    pub stopping: Stopping,
    /// Compute the leave-one-out validation.
    pub leave_one_out: bool,
    /// Significance of the model check (API `min_model_p`).
    pub significance: f64,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            refine: Refine::pose(),
            image_sigma: None,
            naming: Naming::Camera,
            stopping: Stopping {
                max_iterations: 200,
                tolerance: 1e-10,
            },
            leave_one_out: true,
            significance: model_check::DEFAULT_SIGNIFICANCE,
        }
    }
}

/// Leave-one-out validation: each sample's image predicted by the fit
/// without it.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaveOneOut {
    /// `|(I − H_ss)⁻¹ r_s|` (px), one per sample (∞ for a sample the fit
    /// cannot predict without it: leverage 1).
    pub errors: Vec<f64>,
    /// RMS of `errors` (px).
    pub rms: f64,
    /// Largest of `errors` (px).
    pub max: f64,
}

/// The calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    /// The cameras, complete (valid as they are for method 2).
    pub cameras: Vec<Camera>,
    /// The marker in the tool frame (mm).
    pub marker_in_tool: Vector3<f64>,
    /// The estimated parameters' names (API: `camera.pose.position.x`,
    /// …, `marker.z`), the order of `covariance` and `std`.
    pub parameters: Vec<String>,
    /// Over `parameters`: position mm in E_b, rotation vector rad of a
    /// left perturbation in E_b, px for the matrix, 1 for distortion
    /// coefficients and the normal's components, mm for distances.
    pub covariance: DMatrix<f64>,
    pub std: Vec<f64>,
    /// `|û_s − u_s|` (px), one per sample.
    pub residuals: Vec<f64>,
    /// `û_s − u_s` (px).
    pub residual_vectors: Vec<Vector2<f64>>,
    /// The camera of each residual.
    pub residual_cameras: Vec<usize>,
    /// `√(mean residual²)` (px).
    pub residual_rms: f64,
    /// The image noise σ (px) of the covariance: given, or estimated.
    pub sigma: f64,
    pub sigma_estimated: bool,
    /// `2n − p`.
    pub dof: usize,
    /// `s_max / s_min` of the column-scaled Jacobian.
    pub condition_number: f64,
    pub iterations: usize,
    pub converged: bool,
    /// The cameras whose pose was started from PnP.
    pub started_poses: Vec<usize>,
    pub leave_one_out: Option<LeaveOneOut>,
    /// With a declared noise: the χ² test and the pattern.
    pub model_check: Option<ModelCheck>,
}

/// A singular value of the scaled Jacobian below this fraction of the
/// largest is a direction the data cannot observe.
pub const RANK_TOLERANCE: f64 = 1e-10;

/// The tool orientations spread over less than this (rad) count as never
/// rotated.
pub const MIN_TOOL_ROTATION: f64 = 1e-6;

/// Where each camera's parameters sit in the parameter vector.
#[derive(Debug, Clone, Default)]
struct Block {
    pose: Option<usize>,
    matrix: Option<usize>,
    /// start and count
    distortion: Option<(usize, usize)>,
    port: Option<usize>,
}

#[derive(Debug, Clone)]
struct Layout {
    blocks: Vec<Block>,
    marker: Option<usize>,
    names: Vec<String>,
}

impl Layout {
    fn new(cameras: &[Camera], refine: &Refine, naming: Naming) -> Layout {
        let mut names = Vec::new();
        let mut blocks = Vec::new();
        for (i, c) in cameras.iter().enumerate() {
            let prefix = match naming {
                Naming::Camera => "camera.".to_string(),
                Naming::Cameras => format!("cameras[{i}]."),
            };
            let mut b = Block::default();
            if refine.pose {
                b.pose = Some(names.len());
                for n in [
                    "pose.position.x",
                    "pose.position.y",
                    "pose.position.z",
                    "pose.rotation.x",
                    "pose.rotation.y",
                    "pose.rotation.z",
                ] {
                    names.push(format!("{prefix}{n}"));
                }
            }
            let lens_names = c.lens.parameter_names();
            if refine.matrix {
                b.matrix = Some(names.len());
                for n in &lens_names[..4] {
                    names.push(format!("{prefix}matrix.{n}"));
                }
            }
            if refine.distortion && lens_names.len() > 4 {
                b.distortion = Some((names.len(), lens_names.len() - 4));
                for n in &lens_names[4..] {
                    names.push(format!("{prefix}distortion.{n}"));
                }
            }
            if refine.port && c.port.is_some() {
                b.port = Some(names.len());
                for n in ["port.distance", "port.normal.x", "port.normal.y"] {
                    names.push(format!("{prefix}{n}"));
                }
            }
            blocks.push(b);
        }
        let marker = refine.marker.then(|| {
            let at = names.len();
            for n in ["marker.x", "marker.y", "marker.z"] {
                names.push(n.to_string());
            }
            at
        });
        Layout {
            blocks,
            marker,
            names,
        }
    }

    fn count(&self) -> usize {
        self.names.len()
    }
}

/// The parameters' values.
#[derive(Debug, Clone)]
struct State {
    cameras: Vec<Camera>,
    marker: Vector3<f64>,
}

struct Calibration<'a> {
    samples: &'a [CalibrationSample],
    layout: &'a Layout,
}

impl Calibration<'_> {
    fn point(&self, x: &State, s: &CalibrationSample) -> Vector3<f64> {
        s.base_from_tool.transform_point(&x.marker)
    }
}

impl DenseProblem for Calibration<'_> {
    type State = State;

    fn parameters(&self) -> usize {
        self.layout.count()
    }

    fn residual_count(&self) -> usize {
        2 * self.samples.len()
    }

    fn residuals(&self, x: &State, r: &mut DVector<f64>) -> std::result::Result<(), String> {
        for (i, s) in self.samples.iter().enumerate() {
            let p = self.point(x, s);
            match x.cameras[s.camera].try_image_in_camera(&x.cameras[s.camera].in_camera(&p)) {
                Some(uv) => {
                    r[2 * i] = uv.x - s.image.x;
                    r[2 * i + 1] = uv.y - s.image.y;
                }
                None => {
                    let why = x.cameras[s.camera].image(&p).err().map(|e| e.to_string());
                    return Err(format!(
                        "samples[{i}] {}",
                        why.unwrap_or_else(|| "has no image".into())
                    ));
                }
            }
        }
        Ok(())
    }

    fn linearize(&self, x: &State, r: &mut DVector<f64>, j: &mut DMatrix<f64>) -> Result<()> {
        j.fill(0.0);
        for (i, s) in self.samples.iter().enumerate() {
            let d = x.cameras[s.camera]
                .derivatives(&self.point(x, s))
                .map_err(|e| e.at_field(format!("samples[{i}]")))?;
            r[2 * i] = d.image.x - s.image.x;
            r[2 * i + 1] = d.image.y - s.image.y;
            let b = &self.layout.blocks[s.camera];
            for row in 0..2 {
                let jr = 2 * i + row;
                if let Some(at) = b.pose {
                    for k in 0..6 {
                        j[(jr, at + k)] = d.pose[(row, k)];
                    }
                }
                if let Some(at) = b.matrix {
                    for k in 0..4 {
                        j[(jr, at + k)] = d.lens[(row, k)];
                    }
                }
                if let Some((at, n)) = b.distortion {
                    for k in 0..n {
                        j[(jr, at + k)] = d.lens[(row, 4 + k)];
                    }
                }
                if let Some(at) = b.port {
                    for k in 0..3 {
                        j[(jr, at + k)] = d.port[(row, k)];
                    }
                }
            }
            if let Some(at) = self.layout.marker {
                let jm = d.point * s.base_from_tool.rotation;
                for row in 0..2 {
                    for k in 0..3 {
                        j[(2 * i + row, at + k)] = jm[(row, k)];
                    }
                }
            }
        }
        Ok(())
    }

    fn retract(&self, x: &State, delta: &DVector<f64>) -> std::result::Result<State, String> {
        let mut out = x.clone();
        for (c, b) in out.cameras.iter_mut().zip(&self.layout.blocks) {
            if let Some(at) = b.pose {
                let d = nalgebra::Vector6::from_fn(|k, _| delta[at + k]);
                c.base_from_camera = retract_left(&c.base_from_camera, &d);
            }
            if b.matrix.is_some() || b.distortion.is_some() {
                let mut p = c.lens.parameters();
                if let Some(at) = b.matrix {
                    for k in 0..4 {
                        p[k] += delta[at + k];
                    }
                }
                if let Some((at, n)) = b.distortion {
                    for k in 0..n {
                        p[4 + k] += delta[at + k];
                    }
                }
                let lens = c.lens.with_parameters(&p);
                lens.validate().map_err(|e| e.to_string())?;
                c.lens = lens;
            }
            if let (Some(at), Some(port)) = (b.port, c.port) {
                let moved = FlatPort {
                    distance: port.distance + delta[at],
                    ..port
                }
                .with_normal_xy(port.normal.x + delta[at + 1], port.normal.y + delta[at + 2])
                .ok_or_else(|| "port.normal: would leave the hemisphere n_z > 0".to_string())?;
                moved.validate().map_err(|e| {
                    format!(
                        "{e} (the step takes port.distance to {:.3} mm)",
                        moved.distance
                    )
                })?;
                c.port = Some(moved);
            }
        }
        if let Some(at) = self.layout.marker {
            out.marker += Vector3::new(delta[at], delta[at + 1], delta[at + 2]);
        }
        Ok(out)
    }

    fn magnitudes(&self, x: &State) -> DVector<f64> {
        let mut m = DVector::from_element(self.layout.count(), 1.0);
        for (c, b) in x.cameras.iter().zip(&self.layout.blocks) {
            if let Some(at) = b.pose {
                for k in 0..3 {
                    m[at + k] = c.base_from_camera.translation.amax();
                }
            }
            let p = c.lens.parameters();
            if let Some(at) = b.matrix {
                for k in 0..4 {
                    m[at + k] = p[k];
                }
            }
            if let Some((at, n)) = b.distortion {
                for k in 0..n {
                    m[at + k] = p[4 + k];
                }
            }
            if let (Some(at), Some(port)) = (b.port, c.port) {
                m[at] = port.distance;
            }
        }
        if let Some(at) = self.layout.marker {
            for k in 0..3 {
                m[at + k] = x.marker.amax();
            }
        }
        m
    }
}

fn prefix(naming: Naming, i: usize) -> String {
    match naming {
        Naming::Camera => "camera".to_string(),
        Naming::Cameras => format!("cameras[{i}]"),
    }
}

fn within(e: Error, prefix: &str) -> Error {
    match e {
        Error::InvalidInput { field, reason } => Error::InvalidInput {
            field: format!("{prefix}.{field}"),
            reason,
        },
        other => other,
    }
}

/// Calibrates the cameras (and the marker) from the samples: see the
/// module docs.
pub fn calibrate_cameras(
    cameras: &[CalibrationCamera],
    marker_in_tool: Vector3<f64>,
    samples: &[CalibrationSample],
    opts: &CalibrationOptions,
) -> Result<CameraCalibration> {
    let refine = opts.refine;
    check_inputs(cameras, &marker_in_tool, samples, opts)?;
    let n = samples.len();

    // 2. starts
    let mut started_poses = Vec::new();
    let mut state = State {
        cameras: Vec::with_capacity(cameras.len()),
        marker: marker_in_tool,
    };
    for (i, c) in cameras.iter().enumerate() {
        let pose = match c.base_from_camera {
            Some(p) => p,
            None => {
                started_poses.push(i);
                start_pose(i, c, &marker_in_tool, samples, opts)?
            }
        };
        state.cameras.push(
            Camera::with_lens(c.lens, c.port, pose)
                .map_err(|e| within(e, &prefix(opts.naming, i)))?,
        );
    }
    let layout = Layout::new(&state.cameras, &refine, opts.naming);
    let p = layout.count();
    if p == 0 {
        return Err(Error::invalid(
            "refine",
            "names nothing that these cameras have to estimate",
        ));
    }
    let needed = p + usize::from(opts.image_sigma.is_none());
    if 2 * n < needed {
        return Err(Error::too_few(
            format!(
                "{n} samples give {} image coordinates for {p} parameters{}: at least {} samples are needed",
                2 * n,
                if opts.image_sigma.is_none() {
                    " and the noise estimate"
                } else {
                    ""
                },
                needed.div_ceil(2)
            ),
            n,
            needed.div_ceil(2),
        ));
    }
    check_geometry_of(&state, samples, &refine, opts.naming)?;
    let problem = Calibration {
        samples,
        layout: &layout,
    };
    // the start must see every marker
    let mut r0 = DVector::zeros(2 * n);
    if problem.residuals(&state, &mut r0).is_err() {
        for (i, s) in samples.iter().enumerate() {
            state.cameras[s.camera]
                .image(&s.base_from_tool.transform_point(&state.marker))
                .map_err(|e| e.at_field(format!("samples[{i}]")))?;
        }
    }
    // rank at the start: a structural degeneracy shows before the fit
    {
        let mut j = DMatrix::zeros(2 * n, p);
        problem.linearize(&state, &mut r0, &mut j)?;
        scaled_svd(&j, &layout.names)?;
    }

    // 3. fit, coarse to fine: the matrix with the pose, then the
    // distortion, then everything (from a start by PnP with a rough lens,
    // fitting everything at once can end in a local minimum; the stages
    // do not)
    let mut stage_iterations = 0;
    for stage in stages(&refine) {
        let stage_layout = Layout::new(&state.cameras, &stage, opts.naming);
        let stage_problem = Calibration {
            samples,
            layout: &stage_layout,
        };
        if let Ok(s) = lm::levenberg_marquardt(&stage_problem, state.clone(), opts.stopping) {
            if s.blocked.is_none() {
                stage_iterations += s.iterations;
                state = s.x;
            }
        }
    }
    let mut sol = lm::levenberg_marquardt(&problem, state, opts.stopping)?;
    sol.iterations += stage_iterations;
    if let Some(why) = &sol.blocked {
        return Err(Error::degenerate(format!(
            "the fit runs into the edge of the parameters' domain before its minimum ({why}): the data do not determine what is refined well enough; fix the parameter that runs away (e.g. give the port's distance instead of refining it), or add samples that observe it (a wider range of depths)"
        )));
    }

    // 4. covariance, condition, rank
    let sv = scaled_svd(&sol.jacobian, &layout.names)?;
    let dof = 2 * n - p;
    let (sigma, sigma_estimated) = match opts.image_sigma {
        Some(s) => (s, false),
        None => ((sol.cost / dof as f64).sqrt(), true),
    };
    let inv = &sv.inverse_jtj;
    let covariance = inv * (sigma * sigma);
    let std = (0..p).map(|k| covariance[(k, k)].max(0.0).sqrt()).collect();
    let residual_vectors: Vec<Vector2<f64>> = (0..n)
        .map(|i| Vector2::new(sol.residuals[2 * i], sol.residuals[2 * i + 1]))
        .collect();
    let residuals: Vec<f64> = residual_vectors.iter().map(|v| v.norm()).collect();
    let residual_rms = (residuals.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();

    // 5. leave-one-out
    let leave_one_out = opts
        .leave_one_out
        .then(|| leave_one_out(&sol.jacobian, inv, &residual_vectors));

    // 6. the model check
    let model_check = match opts.image_sigma {
        Some(s) => Some(calibration_check(
            &problem, &sol, &layout, samples, opts, s,
        )?),
        None => None,
    };
    Ok(CameraCalibration {
        cameras: sol.x.cameras.clone(),
        marker_in_tool: sol.x.marker,
        parameters: layout.names.clone(),
        covariance,
        std,
        residuals,
        residual_vectors,
        residual_cameras: samples.iter().map(|s| s.camera).collect(),
        residual_rms,
        sigma,
        sigma_estimated,
        dof,
        condition_number: sv.condition_number,
        iterations: sol.iterations,
        converged: sol.converged,
        started_poses,
        leave_one_out,
        model_check,
    })
}

/// The coarse stages before the full refinement: `{pose, matrix}`, then
/// `{pose, matrix, distortion}`, each restricted to what is refined, kept
/// when it is new and not the whole set.
fn stages(refine: &Refine) -> Vec<Refine> {
    let mut out: Vec<Refine> = Vec::new();
    for s in [
        Refine {
            pose: refine.pose,
            matrix: refine.matrix,
            ..Refine::default()
        },
        Refine {
            pose: refine.pose,
            matrix: refine.matrix,
            distortion: refine.distortion,
            ..Refine::default()
        },
    ] {
        let empty = s == Refine::default();
        if !empty && s != *refine && out.last() != Some(&s) {
            out.push(s);
        }
    }
    out
}

fn check_inputs(
    cameras: &[CalibrationCamera],
    marker: &Vector3<f64>,
    samples: &[CalibrationSample],
    opts: &CalibrationOptions,
) -> Result<()> {
    let refine = &opts.refine;
    if cameras.is_empty() {
        return Err(Error::invalid("cameras", "at least one camera is needed"));
    }
    if opts.naming == Naming::Camera && cameras.len() > 1 {
        return Err(Error::invalid(
            "cameras",
            "several cameras need the cameras[i] naming",
        ));
    }
    ensure_finite("marker", marker.as_slice())?;
    if let Some(s) = opts.image_sigma {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(
                "image_sigma",
                "must be a finite number > 0 px",
            ));
        }
    }
    for (i, c) in cameras.iter().enumerate() {
        let pre = prefix(opts.naming, i);
        c.lens.validate().map_err(|e| within(e, &pre))?;
        if let Some(p) = &c.port {
            p.validate().map_err(|e| within(e, &pre))?;
        }
        match &c.base_from_camera {
            Some(pose) => Camera::with_lens(c.lens, c.port, *pose)
                .map(|_| ())
                .map_err(|e| within(e, &pre))?,
            None if !refine.pose => {
                return Err(Error::invalid(
                    format!("{pre}.pose"),
                    "is absent: refine must then include \"pose\" (it is started from the samples)",
                ))
            }
            None => {}
        }
        if !samples.iter().any(|s| s.camera == i) {
            return Err(Error::too_few(
                format!("{pre} has no samples: its parameters cannot be estimated"),
                0,
                1,
            ));
        }
    }
    if refine.port && cameras.iter().all(|c| c.port.is_none()) {
        return Err(Error::invalid(
            "refine",
            "names \"port\", but no camera has a port",
        ));
    }
    if refine.distortion && cameras.iter().all(|c| c.lens.parameter_count() <= 4) {
        return Err(Error::invalid(
            "refine",
            "names \"distortion\", but no camera's lens has distortion coefficients (give them, zeros to start from)",
        ));
    }
    for (i, s) in samples.iter().enumerate() {
        if s.camera >= cameras.len() {
            return Err(Error::invalid(
                format!("samples[{i}].camera"),
                format!("is {}, but there are {} cameras", s.camera, cameras.len()),
            ));
        }
        let t = &s.base_from_tool;
        ensure_finite(&format!("samples[{i}].tool_pose"), t.translation.as_slice())?;
        ensure_finite(&format!("samples[{i}].tool_pose"), t.rotation.as_slice())?;
        let e = rotation::orthonormality_error(&t.rotation);
        if e > 1e-6 {
            return Err(Error::invalid(
                format!("samples[{i}].tool_pose"),
                format!("is not a rigid transform (orthonormality error {e:.3e})"),
            ));
        }
        ensure_finite(&format!("samples[{i}].image"), s.image.as_slice())?;
    }
    Ok(())
}

/// The pose of camera `i` from PnP on its samples (see the module docs).
fn start_pose(
    i: usize,
    c: &CalibrationCamera,
    marker: &Vector3<f64>,
    samples: &[CalibrationSample],
    opts: &CalibrationOptions,
) -> Result<Pose> {
    let mine: Vec<&CalibrationSample> = samples.iter().filter(|s| s.camera == i).collect();
    let pre = prefix(opts.naming, i);
    if mine.len() < 4 {
        return Err(Error::too_few(
            format!(
                "{pre}: {} samples; its pose, not given, is started by PnP, which needs at least 4",
                mine.len()
            ),
            mine.len(),
            4,
        ));
    }
    let points: Vec<Vector3<f64>> = mine
        .iter()
        .map(|s| s.base_from_tool.transform_point(marker))
        .collect();
    let image: Vec<Vector2<f64>> = mine.iter().map(|s| s.image).collect();
    let o = CameraOptions {
        image_sigma: opts.image_sigma,
        ..CameraOptions::default()
    };
    let at_origin = |port| Camera::with_lens(c.lens, port, Pose::identity());
    let with_port = at_origin(c.port)?;
    let e = estimate_pnp(&with_port, &points, &image, &o).or_else(|e| {
        if c.port.is_some() {
            estimate_pnp(&at_origin(None)?, &points, &image, &o)
        } else {
            Err(e)
        }
    });
    let e = e.map_err(|e| match e {
        Error::Degenerate { reason, .. } => Error::degenerate(format!(
            "{pre}: the pose start (PnP on its samples) failed: {reason}"
        )),
        other => other,
    })?;
    Ok(e.estimate.base_from_current.inverse())
}

/// The explicit degeneracy checks (coplanar markers with the matrix, a
/// never-rotated tool with the marker).
fn check_geometry_of(
    state: &State,
    samples: &[CalibrationSample],
    refine: &Refine,
    naming: Naming,
) -> Result<()> {
    for i in 0..state.cameras.len() {
        let pts: Vec<Vector3<f64>> = samples
            .iter()
            .filter(|s| s.camera == i)
            .map(|s| s.base_from_tool.transform_point(&state.marker))
            .collect();
        let g = geometry::geometry(&pts);
        let [s1, s2, s3] = g.singular_values;
        let pre = prefix(naming, i);
        if refine.pose && s2 < 1e-9 * s1.max(f64::MIN_POSITIVE) {
            return Err(Error::degenerate_shape(
                format!(
                    "{pre}: the marker points it sees are collinear (or coincide): its pose is not determined (singular values {s1:.3e}, {s2:.3e}, {s3:.3e} mm)"
                ),
                g.singular_values,
            ));
        }
        if refine.matrix && refine.pose && s3 < COPLANAR_RATIO * s1 {
            return Err(Error::degenerate_shape(
                format!(
                    "{pre}: the matrix (fx, fy, cx, cy) cannot be calibrated with the pose from coplanar marker points (singular values {s1:.3e}, {s2:.3e}, {s3:.3e} mm; a plane's image fixes 8 of their 10 degrees of freedom): move the marker off the plane, or give the pose"
                ),
                g.singular_values,
            ));
        }
    }
    if refine.marker && refine.pose {
        let r0 = samples[0].base_from_tool.rotation;
        let spread = samples
            .iter()
            .map(|s| rotation::angle_between(&r0, &s.base_from_tool.rotation))
            .fold(0.0, f64::max);
        if spread < MIN_TOOL_ROTATION {
            return Err(Error::degenerate(format!(
                "the marker's position in the tool frame cannot be calibrated with the cameras' poses: the tool never rotated (its orientations differ by at most {spread:.3e} rad), so a marker offset moves every point alike, as moving the cameras would: rotate the tool between samples, or give the marker"
            )));
        }
    }
    Ok(())
}

/// The SVD of the column-scaled Jacobian and what follows from it.
struct ScaledSvd {
    condition_number: f64,
    /// `(JᵀJ)⁻¹` (unscaled).
    inverse_jtj: DMatrix<f64>,
}

fn scaled_svd(j: &DMatrix<f64>, names: &[String]) -> Result<ScaledSvd> {
    let p = j.ncols();
    if !j.iter().all(|v| v.is_finite()) {
        return Err(Error::singular("the Jacobian is not finite"));
    }
    let scale: Vec<f64> = (0..p).map(|k| j.column(k).norm()).collect();
    if let Some(k) = scale.iter().position(|s| *s == 0.0) {
        return Err(Error::degenerate(format!(
            "the data cannot observe {}: no sample's image depends on it",
            names[k]
        )));
    }
    let js = DMatrix::from_fn(j.nrows(), p, |r, c| j[(r, c)] / scale[c]);
    let svd = js.svd(false, true);
    let v_t = svd.v_t.as_ref().expect("v_t was asked for");
    let s = &svd.singular_values;
    let smax = s.max();
    let smin = s.min();
    let condition_number = if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    };
    let weak: Vec<usize> = (0..s.len())
        .filter(|&k| {
            s[k].partial_cmp(&(RANK_TOLERANCE * smax)) != Some(std::cmp::Ordering::Greater)
        })
        .collect();
    if !weak.is_empty() {
        // the parameters of the null directions, largest components first
        let mut named: Vec<(f64, usize)> = Vec::new();
        for &k in &weak {
            for c in 0..p {
                let w = v_t[(k, c)].abs();
                if w >= 0.2 {
                    match named.iter_mut().find(|(_, i)| *i == c) {
                        Some(e) => e.0 = e.0.max(w),
                        None => named.push((w, c)),
                    }
                }
            }
        }
        named.sort_by(|a, b| b.0.total_cmp(&a.0));
        let list: Vec<&str> = named.iter().map(|(_, c)| names[*c].as_str()).collect();
        return Err(Error::Degenerate {
            reason: format!(
                "the data cannot separate {} ({} direction{} of the column-scaled Jacobian with singular value below {RANK_TOLERANCE:e} of the largest; condition number {condition_number:.3e}): add samples that move these apart, or fix some of them",
                list.join(", "),
                weak.len(),
                if weak.len() == 1 { "" } else { "s" }
            ),
            given: None,
            needed: None,
            singular_values: None,
        });
    }
    // (JᵀJ)⁻¹ = S⁻¹ V Σ⁻² Vᵀ S⁻¹
    let v = v_t.transpose();
    let mut vs = v.clone();
    for c in 0..p {
        let w = 1.0 / (s[c] * s[c]);
        for r in 0..p {
            vs[(r, c)] *= w;
        }
    }
    let mut inv = vs * v_t;
    for r in 0..p {
        for c in 0..p {
            inv[(r, c)] /= scale[r] * scale[c];
        }
    }
    Ok(ScaledSvd {
        condition_number,
        inverse_jtj: inv,
    })
}

fn leave_one_out(
    j: &DMatrix<f64>,
    inverse_jtj: &DMatrix<f64>,
    residuals: &[Vector2<f64>],
) -> LeaveOneOut {
    let errors: Vec<f64> = residuals
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let js = j.rows(2 * i, 2).into_owned();
            let h = &js * inverse_jtj * js.transpose();
            let m = Matrix2::new(1.0 - h[(0, 0)], -h[(0, 1)], -h[(1, 0)], 1.0 - h[(1, 1)]);
            match m.try_inverse() {
                Some(mi) if mi.iter().all(|v| v.is_finite()) => (mi * r).norm(),
                _ => f64::INFINITY,
            }
        })
        .collect();
    let n = errors.len().max(1) as f64;
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let max = errors.iter().copied().fold(0.0, f64::max);
    LeaveOneOut { errors, rms, max }
}

/// The model check of a calibration (module docs, step 6).
fn calibration_check(
    problem: &Calibration<'_>,
    sol: &lm::DenseSolution<State>,
    layout: &Layout,
    samples: &[CalibrationSample],
    opts: &CalibrationOptions,
    sigma: f64,
) -> Result<ModelCheck> {
    let r = &sol.residuals / sigma;
    let j = &sol.jacobian / sigma;
    let rows: Vec<Row> = samples
        .iter()
        .map(|s| Row {
            camera: s.camera,
            pc: sol.x.cameras[s.camera].in_camera(&s.base_from_tool.transform_point(&sol.x.marker)),
        })
        .collect();
    let mut candidates = camera_candidates(
        &sol.x.cameras,
        &rows,
        sigma,
        Fitted {
            port: opts.refine.port,
        },
    )?;
    if !opts.refine.marker {
        let mut cols = DMatrix::zeros(2 * samples.len(), 3);
        for (i, s) in samples.iter().enumerate() {
            let (_, jp) = sol.x.cameras[s.camera]
                .project_with_jacobian(&s.base_from_tool.transform_point(&sol.x.marker))?;
            let jm = jp * s.base_from_tool.rotation / sigma;
            for row in 0..2 {
                for k in 0..3 {
                    cols[(2 * i + row, k)] = jm[(row, k)];
                }
            }
        }
        candidates.push(Candidate {
            pattern: Pattern::PoseDependent,
            evidence: Evidence::Columns {
                columns: cols,
                nonnegative: false,
            },
            what: "an offset of the marker in the tool frame".into(),
            cause: "The residuals follow the robot's configuration: the marker (or tool) offset is wrong, or the robot's kinematics are (refine \"marker\", or calibrate the robot)".into(),
        });
    }
    if let Some(ported) = nominal_ports(&sol.x.cameras, &rows) {
        let start = State {
            cameras: ported,
            marker: sol.x.marker,
        };
        let mut r1 = DVector::zeros(r.len());
        if problem.residuals(&start, &mut r1).is_ok() {
            let refit = Calibration { samples, layout };
            if let Ok(s) = lm::levenberg_marquardt(&refit, start, opts.stopping) {
                candidates.push(refit_port_candidate(
                    r.norm_squared(),
                    s.cost / (sigma * sigma),
                ));
            }
        }
    }
    model_check::check(&r, &j, &candidates, opts.significance)
}
