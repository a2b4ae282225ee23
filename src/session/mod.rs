//! The product's own nouns (robots, sessions, samples, estimates) and the
//! pure functions that pair samples, turn joint readings into points and
//! pick the estimator for a session's method. No I/O, no HTTP.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::core::chain::Chain;
use crate::core::{self as numcore};

pub mod acceptance;
pub mod advice;
pub mod calibration;
pub mod cameras;
pub mod estimate;
pub mod export;
pub mod methods;
pub mod motion;
pub mod options;
pub mod replan;
pub use acceptance::{Acceptance, Judged, Rejection};
pub use calibration::{Estimated, KinematicResult, TcpResult};
pub use estimate::{
    check_options, estimate, estimate_any, CameraReport, CameraVariant, EstimateOptions,
    EstimateResult, Estimator, InternalCheck, NamedEstimator, NoiseModel, OutlierReport,
    RobustReport, RobustSettings, ValidationReport, VelocityReport,
};
pub use methods::{Method, MethodModule, Originals, Pairing};
pub use options::{
    EstimateParams, JointSigmas, NoiseParams, Parameterization, Solver, VelocityParams,
};

/// Errors of the session layer: numerical ones, and input that only the
/// session can judge (a sample that does not fit the session's robot).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Core(#[from] numcore::Error),
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// The estimate failed the session's acceptance criteria.
    #[error("estimate {id} was not accepted by the session's acceptance criteria; give \"force\": true to replan with it anyway")]
    NotAccepted { id: String },
    /// The estimate is a robot or tool calibration, not a T_bb1.
    #[error("estimate {id} is a calibration (method `{method}`: of the robot, its tool or its cameras), not a T_bb1: {what} needs an estimate of a session of method internal, camera or velocity")]
    NotATransform {
        id: String,
        method: &'static str,
        what: &'static str,
    },
}

impl Error {
    /// Shorthand for [`Error::Invalid`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::Invalid {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// Prefixes the field of bad input with `prefix` (the request member
    /// it came from): `a.b`, `a[0]`.
    pub fn within(self, prefix: &str) -> Self {
        match self {
            Error::Invalid { field, reason }
            | Error::Core(numcore::Error::InvalidInput { field, reason }) => Error::Invalid {
                field: join_field(prefix, &field),
                reason,
            },
            Error::Core(numcore::Error::NotVisible { field, reason }) => {
                Error::Core(numcore::Error::NotVisible {
                    field: join_field(prefix, &field),
                    reason,
                })
            }
            other => other,
        }
    }
}

/// `a.b`, `a[0]` style joining of JSON paths.
pub fn join_field(prefix: &str, field: &str) -> String {
    if prefix.is_empty() {
        field.to_string()
    } else if field.is_empty() {
        prefix.to_string()
    } else if field.starts_with('[') {
        format!("{prefix}{field}")
    } else {
        format!("{prefix}.{field}")
    }
}

/// Result of the session layer.
pub type Result<T> = std::result::Result<T, Error>;

/// Which base a measurement was taken in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Frame {
    /// E_b, the base assumed when planning.
    Original,
    /// E_b1, the base as installed.
    Current,
}

impl Frame {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Frame::Original => "original",
            Frame::Current => "current",
        }
    }

    /// From the wire name.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "original" => Some(Frame::Original),
            "current" => Some(Frame::Current),
            _ => None,
        }
    }
}

/// One measurement of a grid point.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub frame: Frame,
    /// Grid index or client label pairing original and current samples.
    pub point: i64,
    /// Encoder readings (rad for revolute, mm for prismatic joints).
    pub joints: Option<Vec<f64>>,
    /// The point in that frame's robot coordinates (mm).
    pub position: Option<[f64; 3]>,
    /// Image point seen by the camera (px), camera sessions.
    pub image: Option<[f64; 2]>,
    /// Depth z_c of the point in the camera frame (mm), for the thesis'
    /// lifted camera variant.
    pub depth: Option<f64>,
    /// Index of the session's camera that saw `image` (absent: camera 0).
    pub camera: Option<usize>,
    /// The tool's pose in E_b as the controller reports it (mm), instead
    /// of `joints` (method `camera-calibration`).
    pub tool_pose: Option<crate::core::pose::Pose>,
}

impl Sample {
    /// The camera that saw the image point (0 when not named).
    pub fn camera_index(&self) -> usize {
        self.camera.unwrap_or(0)
    }
}

/// The thesis scenario (`data/zebra_zero.json`): the grid, the Zebra
/// Zero's noise-free joint readings touching it before and after the
/// displacement, and the true T_bb1.
pub const THESIS_JSON: &str = include_str!("../../data/zebra_zero.json");

/// Longest robot name, session label, cell name and token label
/// (characters).
pub const MAX_NAME: usize = 200;

/// Largest coordinate (mm) a measured or grid point may have: 10⁹ mm
/// (1000 km) is beyond any robot cell and keeps the sums of squares of the
/// estimators finite.
pub const MAX_COORDINATE_MM: f64 = crate::core::pose::MAX_TRANSLATION_MM;

/// Whether every coordinate of `p` is within ±[`MAX_COORDINATE_MM`].
pub fn within_reach(p: &[f64]) -> bool {
    p.iter().all(|v| v.abs() <= MAX_COORDINATE_MM)
}

/// Checks and converts grid points (E_b, mm): finite and within reach;
/// errors name `field[i]`.
pub fn grid_points(field: &str, grid: &[[f64; 3]]) -> Result<Vec<Vector3<f64>>> {
    grid.iter()
        .enumerate()
        .map(|(i, p)| {
            finite(&format!("{field}[{i}]"), p)?;
            if !within_reach(p) {
                return Err(Error::invalid(
                    format!("{field}[{i}]"),
                    format!("coordinates are limited to {MAX_COORDINATE_MM:.0e} mm"),
                ));
            }
            Ok(Vector3::from(*p))
        })
        .collect()
}

/// The members of a session's creation that only some methods take
/// (stored with the session, `db::records::StoredSetup`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Setup {
    /// What to refine, as given (method `kinematic`: parameter names or
    /// the groups `joints`, `base`, `tool`); `None`: the method's default.
    pub refine: Option<Vec<String>>,
    /// The marker in the tool frame (mm), method `camera-calibration`;
    /// `None`: the tool origin.
    pub marker: Option<[f64; 3]>,
    /// Whether the session was created with `cameras` (a list) rather
    /// than `camera`: answers then name `cameras[i]`.
    pub several_cameras: bool,
}

impl Setup {
    /// Whether nothing is set.
    pub fn is_empty(&self) -> bool {
        *self == Setup::default()
    }
}

/// What a session is: its method, robot, optional grid and camera, and the
/// method's own members.
#[derive(Debug, Clone)]
pub struct SessionSpec {
    pub method: Method,
    pub chain: Chain,
    /// Grid points in E_b (mm); index k stands as point k's original
    /// measurement.
    pub grid: Option<Vec<Vector3<f64>>>,
    /// The session's cameras (one for a `camera` session created with
    /// `camera`, every one of `cameras` otherwise), each with its image
    /// size when given.
    pub cameras: Vec<cameras::SessionCamera>,
    pub setup: Setup,
}

impl SessionSpec {
    /// Checks a sample against the session before it is stored; `field` is
    /// the sample's JSON path (e.g. `samples[3]`).
    pub fn check_sample(&self, field: &str, s: &Sample) -> Result<()> {
        let f = |name: &str| format!("{field}.{name}");
        let module = self.method.module();
        module.check_members(self, field, s)?;
        let reach = |which: &str, p: &Vector3<f64>| -> Result<()> {
            if within_reach(p.as_slice()) {
                return Ok(());
            }
            Err(Error::invalid(
                f(which),
                format!(
                    "puts the point {:.3e} mm from the origin; coordinates are limited to {MAX_COORDINATE_MM:.0e} mm",
                    p.amax()
                ),
            ))
        };
        if let Some(q) = &s.joints {
            self.chain
                .check_joints(&f("joints"), q)
                .map_err(|e| match e {
                    numcore::Error::InvalidInput { field, reason } => {
                        Error::Invalid { field, reason }
                    }
                    other => Error::Core(other),
                })?;
            reach("joints", &self.chain.forward(q)?.translation)?;
        }
        if let Some(p) = &s.position {
            finite(&f("position"), p)?;
            reach("position", &Vector3::from(*p))?;
        }
        module.check_sample(self, field, s)?;
        if let Some(im) = &s.image {
            finite(&f("image"), im)?;
        }
        self.check_view(field, s)?;
        if let Some(d) = s.depth {
            if !(d.is_finite() && d > 0.0) {
                return Err(Error::invalid(
                    f("depth"),
                    "must be a positive number of mm",
                ));
            }
            if s.image.is_none() {
                return Err(Error::invalid(
                    f("depth"),
                    "is only meaningful with an `image` point",
                ));
            }
        }
        Ok(())
    }

    /// The camera a sample names, and its image point within that
    /// camera's image: `camera` within the session's cameras (optional,
    /// and then 0, with one camera), `image` inside its `image_size`.
    fn check_view(&self, field: &str, s: &Sample) -> Result<()> {
        let f = |name: &str| format!("{field}.{name}");
        if let Some(k) = s.camera {
            if self.cameras.is_empty() {
                return Err(Error::invalid(
                    f("camera"),
                    "names a camera, and this session has none (camera indices are taken by sessions of method camera and camera-calibration)",
                ));
            }
            if s.image.is_none() {
                return Err(Error::invalid(
                    f("camera"),
                    "names the camera that saw `image`, and the sample has no image point",
                ));
            }
            if k >= self.cameras.len() {
                return Err(Error::invalid(
                    f("camera"),
                    format!(
                        "camera {k} is out of range: the session has {} camera{} (indices 0 to {})",
                        self.cameras.len(),
                        if self.cameras.len() == 1 { "" } else { "s" },
                        self.cameras.len() - 1
                    ),
                ));
            }
        }
        if let (Some(im), Some(cam)) = (&s.image, self.cameras.get(s.camera_index())) {
            cam.check_image(&f("image"), im)?;
        }
        Ok(())
    }

    /// The point a sample measures, in its frame's robot coordinates (mm).
    pub fn point_of(&self, s: &Sample) -> Result<Vector3<f64>> {
        match (&s.joints, &s.position) {
            (Some(q), _) => Ok(self.chain.forward(q)?.translation),
            (None, Some(p)) => Ok(Vector3::from(*p)),
            (None, None) => Err(Error::invalid(
                "samples",
                "a sample has neither joints nor position",
            )),
        }
    }

    /// The latest sample of each point in each frame (later samples replace
    /// earlier ones of the same point and frame).
    pub fn latest<'a>(&self, samples: &'a [Sample]) -> BTreeMap<(Frame, i64), &'a Sample> {
        let mut out = BTreeMap::new();
        for s in samples {
            out.insert((s.frame, s.point), s);
        }
        out
    }

    /// The grid point standing for label `point`, if any.
    pub fn grid_point(&self, point: i64) -> Option<Vector3<f64>> {
        let g = self.grid.as_ref()?;
        usize::try_from(point).ok().and_then(|k| g.get(k)).copied()
    }

    /// Number of points usable by the session's method (its
    /// [`MethodModule::count_pairs`]): points with an original (sample or
    /// grid point) and a current sample for `internal` and `velocity`;
    /// current samples with an image for `camera`.
    pub fn count_pairs(&self, samples: &[Sample]) -> usize {
        self.method.module().count_usable(self, samples)
    }

    /// The method's rule for counting pairs, for the stored counters.
    pub fn pairing(&self) -> Pairing {
        self.method.module().pairing(self)
    }

    /// Point pairs (original in E_b, current in E_b1) by ascending label.
    pub fn pairs(&self, samples: &[Sample]) -> Result<Pairs> {
        let latest = self.latest(samples);
        let mut out = Pairs::default();
        for ((frame, point), cur) in &latest {
            if *frame != Frame::Current {
                continue;
            }
            let orig_sample = latest.get(&(Frame::Original, *point)).copied();
            let original = match orig_sample {
                Some(o) => self.point_of(o)?,
                None => match self.grid_point(*point) {
                    Some(g) => g,
                    None => continue,
                },
            };
            out.labels.push(*point);
            out.original.push(original);
            out.current.push(self.point_of(cur)?);
            out.original_sample.push(orig_sample.cloned());
            out.current_sample.push((*cur).clone());
        }
        Ok(out)
    }
}

fn finite(field: &str, v: &[f64]) -> Result<()> {
    numcore::error::ensure_finite(field, v).map_err(|e| match e {
        numcore::Error::InvalidInput { field, reason } => Error::Invalid { field, reason },
        other => Error::Core(other),
    })
}

/// Paired points of a session.
#[derive(Debug, Clone, Default)]
pub struct Pairs {
    /// Point labels, ascending.
    pub labels: Vec<i64>,
    /// λ_i in E_b (mm).
    pub original: Vec<Vector3<f64>>,
    /// c_i in E_b1 (mm).
    pub current: Vec<Vector3<f64>>,
    /// The original sample (None when the grid stood for it).
    pub original_sample: Vec<Option<Sample>>,
    pub current_sample: Vec<Sample>,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> SessionSpec {
        SessionSpec {
            method: Method::Internal,
            chain: crate::core::chain::zebra_zero(),
            grid: None,
            cameras: Vec::new(),
            setup: Setup::default(),
        }
    }

    fn position(p: [f64; 3]) -> Sample {
        Sample {
            frame: Frame::Current,
            point: 0,
            joints: None,
            position: Some(p),
            image: None,
            depth: None,
            camera: None,
            tool_pose: None,
        }
    }

    #[test]
    fn coordinates_beyond_reach_are_refused_naming_the_field() {
        let s = spec();
        assert!(s
            .check_sample("samples[0]", &position([1e9, -1e9, 0.0]))
            .is_ok());
        for bad in [[1e300, 0.0, 0.0], [0.0, -2e9, 0.0]] {
            match s.check_sample("samples[4]", &position(bad)) {
                Err(Error::Invalid { field, .. }) => assert_eq!(field, "samples[4].position"),
                other => panic!("{bad:?}: {other:?}"),
            }
        }
        let mut q = position([0.0; 3]);
        q.position = None;
        q.joints = Some(vec![1e300, -1e300, 3.0, 0.0, 0.0, 0.0]);
        // Revolute joints keep the point within the arm's reach.
        assert!(s.check_sample("samples[0]", &q).is_ok());
        assert!(within_reach(&[0.0, MAX_COORDINATE_MM]));
        assert!(!within_reach(&[f64::NAN]));
        assert!(!within_reach(&[f64::INFINITY]));
    }
}

#[cfg(test)]
mod tests_trust;

#[cfg(test)]
mod tests_camera;
