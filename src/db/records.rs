//! How a session's robot model, grid and camera, and a stored robot's
//! model, are kept: JSON of records this module owns, built from and read
//! back into the domain types (`core::chain`, `core::pose::PoseParts`,
//! `core::calib::camera::Camera`). The API's wire types never touch these
//! columns, so a change to the wire format leaves stored data as it is.
//!
//! The JSON is the one written by every release so far (it was once the
//! serde of the API's request types): members in this order, `d`, `theta`,
//! `offset` and `principal_point` always written, the poses' members and
//! `limits` only when given. Keep it so: `GET /v1/sessions/{id}` passes
//! these columns into its answer as they are.
//!
//! Units: lengths in mm, angles in rad, image points in px.

use std::marker::PhantomData;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::Result;
use crate::core::chain::{Chain, Convention, Joint, JointKind};
use crate::core::pose::{Pose, PoseParts};
use crate::session::cameras::{
    Camera, FisheyeLens, FlatPort, Lens, PinholeLens, RefractiveIndex, SessionCamera, ThesisLens,
};

/// The JSON text of a `T` as it stands in a column: made from a `T`, read
/// back as one, or passed on as text without parsing it.
#[derive(Debug, Clone, PartialEq)]
pub struct Stored<T> {
    json: String,
    of: PhantomData<fn() -> T>,
}

impl<T: Serialize + DeserializeOwned> Stored<T> {
    /// The JSON of `value`.
    pub fn new(value: &T) -> serde_json::Result<Self> {
        Ok(Self::from_column(serde_json::to_string(value)?))
    }

    /// Parses the stored JSON; `column` names it in the error.
    pub fn get(&self, column: &str) -> Result<T> {
        serde_json::from_str(&self.json)
            .map_err(|e| sqlx::Error::Decode(format!("column {column}: {e}").into()))
    }
}

impl<T> Stored<T> {
    /// The JSON as stored.
    pub fn json(&self) -> &str {
        &self.json
    }

    /// Text read from a column (or made by a test), taken as a `T`'s JSON.
    pub(crate) fn from_column(json: String) -> Self {
        Stored {
            json,
            of: PhantomData,
        }
    }
}

/// Grid points in E_b (mm), point k standing as label k.
pub type StoredGrid = Vec<[f64; 3]>;

/// The stored form of [`PoseParts`].
#[derive(Serialize, Deserialize)]
#[serde(remote = "PoseParts")]
struct PosePartsDef {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    position: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    quaternion: Option<[f64; 4]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    euler_zyz: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    matrix: Option<[[f64; 4]; 4]>,
}

/// A pose in the parts it was given in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StoredPose(#[serde(with = "PosePartsDef")] pub PoseParts);

/// The stored form of [`Convention`].
#[derive(Serialize, Deserialize)]
#[serde(remote = "Convention", rename_all = "lowercase")]
enum ConventionDef {
    Standard,
    Modified,
}

/// The stored form of [`JointKind`].
#[derive(Serialize, Deserialize)]
#[serde(remote = "JointKind", rename_all = "lowercase")]
enum JointKindDef {
    Revolute,
    Prismatic,
}

/// The stored form of [`Joint`].
#[derive(Serialize, Deserialize)]
#[serde(remote = "Joint")]
struct JointDef {
    #[serde(rename = "type", with = "JointKindDef")]
    kind: JointKind,
    a: f64,
    alpha: f64,
    #[serde(default)]
    d: f64,
    #[serde(default)]
    theta: f64,
    #[serde(default)]
    offset: f64,
    /// Hayati's β (rad), absent when the model has none (records without
    /// it read as before).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    beta: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    limits: Option<[f64; 2]>,
}

/// One joint of a stored model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct StoredJoint(#[serde(with = "JointDef")] pub Joint);

/// A robot model as given: its name, DH convention, joints, and the base
/// and tool poses in the parts they were given in (identity when absent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredRobot {
    pub name: String,
    #[serde(with = "ConventionDef")]
    pub convention: Convention,
    pub joints: Vec<StoredJoint>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<StoredPose>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool: Option<StoredPose>,
}

fn pose_or_identity(p: &Option<StoredPose>, field: &str) -> crate::core::Result<Pose> {
    match p {
        Some(p) => p.0.to_pose(field),
        None => Ok(Pose::identity()),
    }
}

impl StoredRobot {
    /// The chain of the model.
    pub fn chain(&self) -> crate::core::Result<Chain> {
        Chain::new(
            self.convention,
            self.joints.iter().map(|j| j.0.clone()).collect(),
            pose_or_identity(&self.base, "base")?,
            pose_or_identity(&self.tool, "tool")?,
        )
    }
}

/// A camera fixed in the workspace as given: the thesis' model (`model`
/// absent or `thesis`: `focal_length`, `scale`, `principal_point`), or
/// OpenCV's pinhole or fisheye model (`matrix`, `distortion`) with an
/// optional flat `port`; its pose in E_b (absent only where a calibration
/// starts it from the samples) and the size of its images. Members are
/// written in this order and only when given, except a thesis camera's
/// `principal_point` (always written, as before v1.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredCamera {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_length: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub principal_point: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix: Option<[[f64; 3]; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<StoredPose>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub port: Option<StoredPort>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<[f64; 2]>,
}

/// A flat port as given (camera coordinates, mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredPort {
    /// `flat`.
    #[serde(rename = "type")]
    pub kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 3]>,
    pub distance: f64,
    pub thickness: f64,
    pub refractive_index: StoredIndices,
}

/// Refractive indices as given.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StoredIndices {
    pub inside: f64,
    pub glass: f64,
    pub outside: f64,
}

fn camera_invalid(member: &str, reason: impl Into<String>) -> crate::core::Error {
    crate::core::Error::invalid(member, reason)
}

impl StoredCamera {
    /// The model's wire name (`thesis` when absent).
    pub fn model_name(&self) -> &str {
        self.model.as_deref().unwrap_or("thesis")
    }

    /// The camera at its pose (which must be given), checked against its
    /// model: a member the model does not take is refused by name. Errors
    /// name the member (`matrix[0][1]`, `port.normal`, `pose`).
    pub fn camera(&self) -> crate::core::Result<SessionCamera> {
        let pose = match &self.pose {
            Some(p) => p.0.to_pose("pose")?,
            None => return Err(camera_invalid("pose", "is required")),
        };
        self.camera_at(pose)
    }

    /// The camera at its pose when given, else at the identity with
    /// `pose_given` false (a start method `camera-calibration` replaces).
    pub fn camera_or_unposed(&self) -> crate::core::Result<SessionCamera> {
        match &self.pose {
            Some(_) => self.camera(),
            None => {
                let mut c = self.camera_at(Pose::identity())?;
                c.pose_given = false;
                Ok(c)
            }
        }
    }

    /// [`StoredCamera::camera`] at `pose` (its own `pose` is not read).
    pub fn camera_at(&self, pose: Pose) -> crate::core::Result<SessionCamera> {
        let refuse = |model: &str, members: &[(&str, bool)]| -> crate::core::Result<()> {
            match members.iter().find(|(_, given)| *given) {
                Some((name, _)) => Err(camera_invalid(
                    name,
                    format!("is not a member of the {model} camera model"),
                )),
                None => Ok(()),
            }
        };
        let (lens, port): (Lens, Option<FlatPort>) = match self.model_name() {
            "thesis" => {
                refuse(
                    "thesis",
                    &[
                        ("matrix", self.matrix.is_some()),
                        ("distortion", self.distortion.is_some()),
                        ("port", self.port.is_some()),
                    ],
                )?;
                let focal_length = self
                    .focal_length
                    .ok_or_else(|| camera_invalid("focal_length", "is required"))?;
                let scale = self
                    .scale
                    .ok_or_else(|| camera_invalid("scale", "is required"))?;
                let lens = ThesisLens {
                    focal_length,
                    scale,
                    principal_point: self.principal_point.unwrap_or([0.0, 0.0]),
                };
                (lens.into(), None)
            }
            model @ ("pinhole" | "fisheye") => {
                refuse(
                    model,
                    &[
                        ("focal_length", self.focal_length.is_some()),
                        ("scale", self.scale.is_some()),
                        ("principal_point", self.principal_point.is_some()),
                    ],
                )?;
                let m = self
                    .matrix
                    .as_ref()
                    .ok_or_else(|| camera_invalid("matrix", "is required"))?;
                if m[0][1] != 0.0 {
                    return Err(camera_invalid(
                        "matrix[0][1]",
                        "the skew must be 0 (OpenCV's projection has none)",
                    ));
                }
                if m[1][0] != 0.0 || m[2] != [0.0, 0.0, 1.0] {
                    return Err(camera_invalid(
                        "matrix",
                        "must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
                    ));
                }
                let (fx, fy, cx, cy) = (m[0][0], m[1][1], m[0][2], m[1][2]);
                let d = self.distortion.clone().unwrap_or_default();
                let lens: Lens = if model == "pinhole" {
                    PinholeLens::new(fx, fy, cx, cy, &d)?.into()
                } else {
                    if self.distortion.is_none() {
                        return Err(camera_invalid("distortion", "is required (k1 k2 k3 k4)"));
                    }
                    FisheyeLens::new(fx, fy, cx, cy, &d)?.into()
                };
                let port = match &self.port {
                    Some(p) => Some(p.port()?),
                    None => None,
                };
                (lens, port)
            }
            other => {
                return Err(camera_invalid(
                    "model",
                    format!("{other:?} is not one of `thesis`, `pinhole`, `fisheye`"),
                ))
            }
        };
        if let Some([w, h]) = self.image_size {
            if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
                return Err(camera_invalid("image_size", "must be two numbers > 0 (px)"));
            }
        }
        Ok(SessionCamera {
            camera: Camera::with_lens(lens, port, pose)?,
            image_size: self.image_size,
            pose_given: true,
        })
    }

    /// The record of a camera (every member of its model written; the pose
    /// as position and quaternion), for answers and sessions that keep a
    /// camera an estimate made.
    pub fn of(c: &SessionCamera) -> StoredCamera {
        let p = &c.camera.base_from_camera;
        let mut out = StoredCamera {
            model: None,
            focal_length: None,
            scale: None,
            principal_point: None,
            matrix: None,
            distortion: None,
            pose: Some(StoredPose(PoseParts {
                position: Some(p.position()),
                quaternion: Some(p.quaternion()),
                euler_zyz: None,
                matrix: None,
            })),
            port: c.camera.port.as_ref().map(StoredPort::of),
            image_size: c.image_size,
        };
        match &c.camera.lens {
            Lens::Thesis(t) => {
                out.focal_length = Some(t.focal_length);
                out.scale = Some(t.scale);
                out.principal_point = Some(t.principal_point);
            }
            Lens::Pinhole(l) => {
                out.model = Some("pinhole".into());
                out.matrix = Some([[l.fx, 0.0, l.cx], [0.0, l.fy, l.cy], [0.0, 0.0, 1.0]]);
                out.distortion = Some(l.distortion().to_vec());
            }
            Lens::Fisheye(f) => {
                out.model = Some("fisheye".into());
                out.matrix = Some([[f.fx, 0.0, f.cx], [0.0, f.fy, f.cy], [0.0, 0.0, 1.0]]);
                out.distortion = Some(f.k.to_vec());
            }
        }
        out
    }
}

impl StoredPort {
    /// The core's port; errors name `port.…`.
    pub fn port(&self) -> crate::core::Result<FlatPort> {
        if self.kind != "flat" {
            return Err(camera_invalid("port.type", "must be `flat`"));
        }
        let r = self.refractive_index;
        FlatPort::new(
            nalgebra::Vector3::from(self.normal.unwrap_or([0.0, 0.0, 1.0])),
            self.distance,
            self.thickness,
            RefractiveIndex {
                inside: r.inside,
                glass: r.glass,
                outside: r.outside,
            },
        )
    }

    fn of(p: &FlatPort) -> StoredPort {
        StoredPort {
            kind: "flat".into(),
            normal: Some(p.normal.into()),
            distance: p.distance,
            thickness: p.thickness,
            refractive_index: StoredIndices {
                inside: p.refractive_index.inside,
                glass: p.refractive_index.glass,
                outside: p.refractive_index.outside,
            },
        }
    }
}

impl StoredPose {
    /// A pose as its position and quaternion `[w, x, y, z]`.
    pub fn of_pose(p: &Pose) -> StoredPose {
        StoredPose(PoseParts {
            position: Some(p.position()),
            quaternion: Some(p.quaternion()),
            euler_zyz: None,
            matrix: None,
        })
    }
}

impl StoredRobot {
    /// The model of a chain under `name`, its base and tool as position
    /// and quaternion (a calibrated robot).
    pub fn of_chain(name: &str, chain: &Chain) -> StoredRobot {
        StoredRobot {
            name: name.to_string(),
            convention: chain.convention,
            joints: chain.joints.iter().cloned().map(StoredJoint).collect(),
            base: Some(StoredPose::of_pose(&chain.base_from_link0)),
            tool: Some(StoredPose::of_pose(&chain.flange_from_tool)),
        }
    }
}

/// The members of a session's creation that only some methods take
/// (`sessions.setup`, migration 0008, a JSON object): `refine` as given;
/// since v1.2 also `marker` (mm, method `camera-calibration`) and
/// `cameras`, the list of a session created with `cameras` (its `camera`
/// column is then NULL), each as [`StoredCamera`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StoredSetup {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cameras: Option<Vec<StoredCamera>>,
}

impl StoredSetup {
    /// The record of a setup, with the cameras of a session created with
    /// `cameras`.
    pub fn of(s: &crate::session::Setup, cameras: Option<&[StoredCamera]>) -> Self {
        StoredSetup {
            refine: s.refine.clone(),
            marker: s.marker,
            cameras: cameras.map(<[StoredCamera]>::to_vec),
        }
    }
}

impl From<&crate::session::Setup> for StoredSetup {
    fn from(s: &crate::session::Setup) -> Self {
        StoredSetup::of(s, None)
    }
}

impl From<StoredSetup> for crate::session::Setup {
    fn from(s: StoredSetup) -> Self {
        crate::session::Setup {
            refine: s.refine,
            marker: s.marker,
            several_cameras: s.cameras.is_some(),
        }
    }
}

/// What a calibration of the robot or its tool found, as stored
/// (`estimates.calibration`, migration 0008): what the service computes
/// with later (advice at the calibrated robot, the estimate list), not
/// the whole answer (which `estimates.answer` keeps as answered).
/// Lengths in mm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
// One per stored estimate, read and written once: the size of a variant
// does not matter.
#[allow(clippy::large_enum_variant)]
pub enum StoredCalibration {
    /// Method `kinematic`.
    Kinematic {
        /// The calibrated robot (base in the instrument's frame).
        robot: StoredRobot,
        /// σ the covariance used (mm), and whether it was given.
        sigma: f64,
        sigma_given: bool,
        /// Parameters identified, and left at nominal.
        identified: usize,
        unidentifiable: usize,
        /// RMS and largest residual on the samples before (nominal joints)
        /// and after (mm).
        before: [f64; 2],
        after: [f64; 2],
        /// The same on the validation samples, when there were some.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        validation_after: Option<[f64; 2]>,
    },
    /// Method `camera-calibration`.
    Cameras {
        /// The calibrated cameras (complete), in the session's order.
        cameras: Vec<StoredCamera>,
        /// Whether the session was created with `cameras` (else `camera`).
        several: bool,
        /// The marker in the tool frame (mm).
        marker: [f64; 3],
        /// The estimated parameters' names.
        parameters: Vec<String>,
        /// σ of an image coordinate the covariance used (px), and whether
        /// it was given.
        sigma: f64,
        sigma_given: bool,
    },
    /// Method `tcp`.
    Tcp {
        /// The tool point in the flange frame.
        tool_position: [f64; 3],
        /// The touched point in E_b.
        point: [f64; 3],
        sigma: f64,
        sigma_given: bool,
    },
}
