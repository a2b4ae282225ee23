//! Calibrating the camera (API v1.2 method `camera-calibration`): the
//! robot, at its known base E_b, holds a marker (at `marker` in the tool
//! frame, default the tool origin) in view of one or more fixed cameras;
//! each sample gives the tool's pose (from `joints` by the session's
//! robot, or `tool_pose` as the controller reports it), the marker's image
//! and the camera that saw it. [`camera::calibrate_cameras`] fits what
//! `refine` names (default `["pose"]`; any of `pose`, `matrix`,
//! `distortion`, `port`, `marker`) by Levenberg–Marquardt on the image
//! residuals `r_s = project(camera_{k_s}, T_s m) − u_s` (px), with the
//! covariance over the parameters, leave-one-out, and the model check when
//! `noise.image_sigma` is given. A camera created without a pose is
//! started from its samples by PnP.
//!
//! Samples are in frame `original` only. Every sample counts (a marker
//! pose seen by two cameras is one sample per view, and the views may
//! share a label); `exclude` leaves out every sample of a label.

use crate::core::calib::camera::{self, CalibrationCamera, CalibrationSample, Naming, Refine};
use crate::core::pose::Pose;
use crate::session::calibration::{CameraCalibrationResult, Estimated};
use crate::session::cameras::SessionCamera;
use crate::session::estimate::{EstimateOptions, ValidationReport};
use crate::session::{Error, Frame, Result, Sample, SessionSpec};

use super::{MethodModule, Originals, Pairing};

/// Method `camera-calibration`.
pub struct CameraCalibration;

/// What `refine` may name.
pub const REFINE_NAMES: [&str; 5] = ["pose", "matrix", "distortion", "port", "marker"];

/// The refinement a session asks for (its `refine`, default `["pose"]`);
/// errors name `refine[i]`.
pub fn refine_of(spec: &SessionSpec) -> Result<Refine> {
    let Some(names) = &spec.setup.refine else {
        return Ok(Refine::pose());
    };
    let mut r = Refine::default();
    for (i, n) in names.iter().enumerate() {
        match n.as_str() {
            "pose" => r.pose = true,
            "matrix" => r.matrix = true,
            "distortion" => r.distortion = true,
            "port" => r.port = true,
            "marker" => r.marker = true,
            other => {
                return Err(Error::invalid(
                    format!("refine[{i}]"),
                    format!(
                        "`{other}` is not a camera-calibration refinement: give any of {}",
                        REFINE_NAMES.map(|n| format!("`{n}`")).join(", ")
                    ),
                ))
            }
        }
    }
    if r.port && !spec.cameras.iter().any(|c| c.camera.port.is_some()) {
        let i = names.iter().position(|n| n == "port").unwrap_or(0);
        return Err(Error::invalid(
            format!("refine[{i}]"),
            "`port` refines a camera's flat port (its distance and normal), and no camera of the session has a `port`",
        ));
    }
    if r.distortion
        && !spec.cameras.iter().any(|c| match &c.camera.lens {
            camera::Lens::Pinhole(l) => !l.distortion().is_empty(),
            camera::Lens::Fisheye(_) => true,
            camera::Lens::Thesis(_) => false,
        })
    {
        let i = names.iter().position(|n| n == "distortion").unwrap_or(0);
        return Err(Error::invalid(
            format!("refine[{i}]"),
            "`distortion` refines the coefficients a camera's lens gives, and no camera of the session gives any (give them, zeros to start from)",
        ));
    }
    Ok(r)
}

/// The request member of camera `i`: `camera` or `cameras[i]`.
fn camera_field(spec: &SessionSpec, i: usize) -> String {
    if spec.setup.several_cameras {
        format!("cameras[{i}]")
    } else {
        "camera".to_string()
    }
}

impl MethodModule for CameraCalibration {
    fn name(&self) -> &'static str {
        "camera-calibration"
    }

    fn summary(&self) -> &'static str {
        "Camera calibration: the pose (and lens, port, marker as refine names) of fixed cameras from a robot holding a marker in their view"
    }

    fn needs(&self) -> &'static [(&'static str, &'static str)] {
        &[("camera|cameras", r#"{"type": "object"}"#)]
    }

    fn takes(&self) -> &'static [&'static str] {
        &["refine", "marker", "cameras"]
    }

    fn takes_camera_without_pose(&self) -> bool {
        true
    }

    fn check_session(&self, spec: &SessionSpec) -> Result<()> {
        if spec.cameras.is_empty() {
            return Err(Error::invalid(
                "camera",
                "is required for sessions of method `camera-calibration` (or `cameras`): the initial model of the camera to calibrate",
            ));
        }
        let refine = refine_of(spec)?;
        for (i, c) in spec.cameras.iter().enumerate() {
            if !c.pose_given && !refine.pose {
                return Err(Error::invalid(
                    format!("{}.pose", camera_field(spec, i)),
                    "is required unless `refine` includes \"pose\" (then it is started from the samples by PnP and refined)",
                ));
            }
        }
        Ok(())
    }

    fn check_members(&self, _spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        let need = "camera-calibration samples need the tool's pose, by `joints` (the encoder readings) or `tool_pose` (the pose the controller reports, in E_b), and the marker's `image`";
        match (&s.joints, &s.tool_pose) {
            (None, None) => return Err(Error::invalid(format!("{field}.joints"), need)),
            (Some(_), Some(_)) => {
                return Err(Error::invalid(
                    format!("{field}.tool_pose"),
                    "give either `joints` or `tool_pose`, not both",
                ))
            }
            _ => {}
        }
        if s.position.is_some() {
            return Err(Error::invalid(
                format!("{field}.position"),
                "camera-calibration samples give the tool's pose (`joints` or `tool_pose`), not a position",
            ));
        }
        if s.image.is_none() {
            return Err(Error::invalid(format!("{field}.image"), need));
        }
        Ok(())
    }

    fn check_sample(&self, _spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        if s.frame != Frame::Original {
            return Err(Error::invalid(
                "frame",
                "camera-calibration sessions take samples in frame `original` (the robot at its known base E_b)",
            ));
        }
        if s.depth.is_some() {
            return Err(Error::invalid(
                format!("{field}.depth"),
                "is for the thesis' lifted variant of camera sessions; camera-calibration samples take none",
            ));
        }
        if let Some(p) = &s.tool_pose {
            if !crate::session::within_reach(p.translation.as_slice()) {
                return Err(Error::invalid(
                    format!("{field}.tool_pose"),
                    format!(
                        "puts the point {:.3e} mm from the origin; coordinates are limited to {:.0e} mm",
                        p.translation.amax(),
                        crate::session::MAX_COORDINATE_MM
                    ),
                ));
            }
        }
        Ok(())
    }

    fn count_usable(&self, _spec: &SessionSpec, samples: &[Sample]) -> usize {
        samples
            .iter()
            .filter(|s| s.frame == Frame::Original)
            .count()
    }

    fn pairing(&self, _spec: &SessionSpec) -> Pairing {
        Pairing {
            originals: Originals::Samples,
            ..Pairing::default()
        }
    }

    fn every_sample(&self, _spec: &SessionSpec) -> bool {
        true
    }

    fn check_options(&self, opts: &EstimateOptions) -> Result<()> {
        if opts.robust.is_some() {
            return Err(Error::invalid(
                "estimator",
                "the robust estimator is for internal and camera sessions",
            ));
        }
        if opts.points.solver != crate::session::Solver::LevenbergMarquardt {
            return Err(Error::invalid(
                "solver",
                "camera-calibration sessions fit by their own least squares (Levenberg–Marquardt over the cameras' parameters); leave `solver` out",
            ));
        }
        if opts.points.initial.is_some() {
            return Err(Error::invalid(
                "initial",
                "is a start for T_bb1; camera-calibration sessions start from the cameras given (PnP for a camera without a pose)",
            ));
        }
        if let Some(n) = &opts.noise {
            for (given, member) in [
                (n.joints_sigma.is_some(), "noise.joints_sigma"),
                (n.position_sigma.is_some(), "noise.position_sigma"),
            ] {
                if given {
                    return Err(Error::invalid(
                        member,
                        "camera-calibration sessions take the image noise, `noise.image_sigma` (px per coordinate); the tool poses are taken as exact",
                    ));
                }
            }
            if n.image_sigma.is_none() {
                return Err(Error::invalid(
                    "noise.image_sigma",
                    "camera-calibration samples need the image noise (px)",
                ));
            }
        }
        Ok(())
    }

    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<Estimated> {
        let refine = refine_of(spec)?;
        let originals: Vec<&Sample> = samples
            .iter()
            .filter(|s| s.frame == Frame::Original)
            .collect();
        for (i, x) in opts.exclude.iter().enumerate() {
            if !originals.iter().any(|s| s.point == *x) {
                return Err(Error::invalid(
                    format!("exclude[{i}]"),
                    format!("point {x} is not among the session's samples"),
                ));
            }
        }
        let mut labels = Vec::new();
        let mut fit_samples = Vec::new();
        for s in originals {
            if opts.exclude.contains(&s.point) {
                continue;
            }
            let base_from_tool: Pose = match (&s.joints, &s.tool_pose) {
                (_, Some(p)) => *p,
                (Some(q), None) => spec.chain.forward(q)?,
                (None, None) => {
                    return Err(Error::invalid(
                        "samples",
                        "a stored camera-calibration sample lacks its joints or tool pose",
                    ))
                }
            };
            let image = s.image.ok_or_else(|| {
                Error::invalid(
                    "samples",
                    "a stored camera-calibration sample lacks its image",
                )
            })?;
            labels.push(s.point);
            fit_samples.push(CalibrationSample {
                base_from_tool,
                image: image.into(),
                camera: s.camera_index(),
            });
        }
        let cameras: Vec<CalibrationCamera> = spec
            .cameras
            .iter()
            .map(|c| CalibrationCamera {
                lens: c.camera.lens,
                port: c.camera.port,
                base_from_camera: c.pose_given.then_some(c.camera.base_from_camera),
            })
            .collect();
        let marker = spec.setup.marker.unwrap_or([0.0; 3]);
        let image_sigma = opts.noise.as_ref().and_then(|n| n.image_sigma);
        let fit = camera::calibrate_cameras(
            &cameras,
            marker.into(),
            &fit_samples,
            &camera::CalibrationOptions {
                refine,
                image_sigma,
                naming: if spec.setup.several_cameras {
                    Naming::Cameras
                } else {
                    Naming::Camera
                },
                significance: opts.model_level,
                ..camera::CalibrationOptions::default()
            },
        )?;
        let validation = fit.leave_one_out.as_ref().and_then(|l| {
            let worst = l
                .errors
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| i)?;
            (l.rms.is_finite()).then(|| ValidationReport {
                loo_rms: l.rms,
                worst_point: labels[worst],
                worst_error: l.errors[worst],
            })
        });
        let calibrated = fit
            .cameras
            .iter()
            .zip(&spec.cameras)
            .map(|(c, given)| SessionCamera {
                camera: *c,
                image_size: given.image_size,
                pose_given: true,
            })
            .collect();
        Ok(Estimated::Cameras(CameraCalibrationResult {
            fit,
            cameras: calibrated,
            labels,
            several: spec.setup.several_cameras,
            estimator: opts.estimator,
            validation,
        }))
    }
}
