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
use crate::core::calib::camera::Camera;
use crate::core::chain::{Chain, Convention, Joint, JointKind};
use crate::core::pose::{Pose, PoseParts};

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

/// A pinhole camera fixed in the workspace, its pose in E_b as given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredCamera {
    pub focal_length: f64,
    pub scale: [f64; 2],
    #[serde(default)]
    pub principal_point: [f64; 2],
    pub pose: StoredPose,
}

impl StoredCamera {
    /// The camera.
    pub fn camera(&self) -> crate::core::Result<Camera> {
        Camera::new(
            self.focal_length,
            self.scale,
            self.principal_point,
            self.pose.0.to_pose("pose")?,
        )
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
/// (`sessions.setup`, migration 0008): `refine` as given.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StoredSetup {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<Vec<String>>,
}

impl From<&crate::session::Setup> for StoredSetup {
    fn from(s: &crate::session::Setup) -> Self {
        StoredSetup {
            refine: s.refine.clone(),
        }
    }
}

impl From<StoredSetup> for crate::session::Setup {
    fn from(s: StoredSetup) -> Self {
        crate::session::Setup { refine: s.refine }
    }
}

/// What a calibration of the robot or its tool found, as stored
/// (`estimates.calibration`, migration 0008): what the service computes
/// with later (advice at the calibrated robot, the estimate list), not
/// the whole answer (which `estimates.answer` keeps as answered).
/// Lengths in mm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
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
