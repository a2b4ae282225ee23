//! Wire types of API.md with their OpenAPI schemas, and their translation
//! into session and core types ("parse, don't validate": bad input becomes
//! an [`ApiError`] naming the field here).
//!
//! Units: lengths in mm, angles in rad, time in s, image points in px.
//! Quaternions are `[w, x, y, z]`.

use serde::{Deserialize, Deserializer, Serialize};
use utoipa::ToSchema;

use super::error::ApiError;
use crate::app::robots::{RobotEntry, RobotSource};
use crate::core::chain::{Chain, Convention, Joint, JointKind};
use crate::core::pose::{Pose, PoseParts};
use crate::session::{self, Method};

pub mod calibration;
pub mod camera;
pub mod cells;
pub mod exports;
pub mod motion;
pub mod points;
pub mod trust;
pub mod whole;

pub use calibration::*;
pub use trust::*;

/// Tolerance to which several orientations of one pose, or a matrix's
/// orthonormality, must agree.
pub use crate::core::pose::POSE_AGREEMENT_TOL;

fn core_err(e: crate::core::Error, prefix: &str) -> ApiError {
    ApiError::from(e).within(prefix)
}

// ---------------------------------------------------------------- poses

/// A pose given by a client: `position` (mm) and one or more of
/// `quaternion` `[w, x, y, z]`, `euler_zyz` `[φ, ϑ, ψ]` (rad,
/// `R = Rz(φ) Ry(ϑ) Rz(ψ)`) or `matrix` (4x4 row-major homogeneous). Where
/// several are given they must agree to 1e-6. Without any orientation the
/// rotation is the identity; `position` may be left out when `matrix` is
/// given.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"position": [50.0, 100.0, 150.0], "quaternion": [0.998098438999, 0.043565604086, 0.043565444061, 0.001896389316]}))]
#[serde(deny_unknown_fields)]
pub struct PoseIn {
    /// Translation (mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<[f64; 3]>,
    /// Unit quaternion `[w, x, y, z]` (normalised on input; zero norm is an
    /// error).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quaternion: Option<[f64; 4]>,
    /// ZYZ Euler angles `[φ, ϑ, ψ]` (rad).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub euler_zyz: Option<[f64; 3]>,
    /// Homogeneous 4x4 matrix, row-major, translation in mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix: Option<[[f64; 4]; 4]>,
}

impl PoseIn {
    /// The pose, or an error naming `field` and the member at fault.
    pub fn to_pose(&self, field: &str) -> Result<Pose, ApiError> {
        self.parts().to_pose(field).map_err(|e| core_err(e, ""))
    }

    /// The parts as given.
    pub fn parts(&self) -> PoseParts {
        PoseParts {
            position: self.position,
            quaternion: self.quaternion,
            euler_zyz: self.euler_zyz,
            matrix: self.matrix,
        }
    }
}

impl From<PoseParts> for PoseIn {
    fn from(p: PoseParts) -> Self {
        PoseIn {
            position: p.position,
            quaternion: p.quaternion,
            euler_zyz: p.euler_zyz,
            matrix: p.matrix,
        }
    }
}

/// A pose in a response: position (mm), quaternion `[w, x, y, z]` with
/// `w >= 0`, ZYZ Euler angles (rad) and the 4x4 row-major matrix.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PoseOut {
    /// Translation (mm).
    pub position: [f64; 3],
    /// Unit quaternion `[w, x, y, z]`, `w >= 0`.
    pub quaternion: [f64; 4],
    /// ZYZ Euler angles `[φ, ϑ, ψ]` (rad), ϑ ∈ [0, π]; at ϑ = 0 or π,
    /// ψ = 0 and φ carries the turn about z.
    pub euler_zyz: [f64; 3],
    /// Homogeneous 4x4 matrix, row-major.
    pub matrix: [[f64; 4]; 4],
}

impl From<&Pose> for PoseOut {
    fn from(p: &Pose) -> Self {
        PoseOut {
            position: p.position(),
            quaternion: p.quaternion(),
            euler_zyz: p.euler_zyz(),
            matrix: p.matrix_rows(),
        }
    }
}

// ---------------------------------------------------------------- robots

/// DH convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum ConventionDto {
    /// `A_i = Rz(θ) Tz(d) Tx(a) Rx(α)` (Sciavicco–Siciliano, Corke).
    Standard,
    /// `A_i = Rx(α) Tx(a) Rz(θ) Tz(d)`, a and α of the link before (Craig).
    Modified,
}

/// Joint type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum JointTypeDto {
    /// θ = q + offset, `d` fixed.
    Revolute,
    /// d = q + offset, `theta` fixed.
    Prismatic,
}

/// One joint of a DH model.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"type": "revolute", "a": 0.0, "alpha": std::f64::consts::FRAC_PI_2, "d": 0.0, "offset": 0.0, "limits": [-3.0, 3.0]}))]
#[serde(deny_unknown_fields)]
pub struct JointDto {
    /// `revolute` or `prismatic`.
    #[serde(rename = "type")]
    pub kind: JointTypeDto,
    /// Link length a (mm).
    pub a: f64,
    /// Link twist α (rad).
    pub alpha: f64,
    /// Link offset d (mm): fixed for revolute joints, ignored (replaced by
    /// q + offset) for prismatic ones. Default 0.
    #[serde(default)]
    pub d: f64,
    /// Joint angle θ (rad): fixed for prismatic joints, ignored for
    /// revolute ones. Default 0.
    #[serde(default)]
    pub theta: f64,
    /// Added to the joint reading q (rad or mm). Default 0.
    #[serde(default)]
    pub offset: f64,
    /// Hayati's β (rad): a rotation about y closing the link (standard
    /// `A = Rz(θ) Tz(d) Tx(a) Rx(α) Ry(β)`, modified `A = Rx(α) Tx(a)
    /// Ry(β) Rz(θ) Tz(d)`), for near-parallel consecutive axes, where
    /// standard DH cannot express a small tilt. Absent: the joint has no β
    /// (and a kinematic calibration fits none); given (0 allowed): it is
    /// one of the joint's parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// `[lower, upper]` limits on q (rad or mm); none by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limits: Option<[f64; 2]>,
}

impl From<ConventionDto> for Convention {
    fn from(c: ConventionDto) -> Self {
        match c {
            ConventionDto::Standard => Convention::Standard,
            ConventionDto::Modified => Convention::Modified,
        }
    }
}

impl From<Convention> for ConventionDto {
    fn from(c: Convention) -> Self {
        match c {
            Convention::Standard => ConventionDto::Standard,
            Convention::Modified => ConventionDto::Modified,
        }
    }
}

impl From<&JointDto> for Joint {
    fn from(j: &JointDto) -> Self {
        Joint {
            kind: match j.kind {
                JointTypeDto::Revolute => JointKind::Revolute,
                JointTypeDto::Prismatic => JointKind::Prismatic,
            },
            a: j.a,
            alpha: j.alpha,
            d: j.d,
            theta: j.theta,
            offset: j.offset,
            beta: j.beta,
            limits: j.limits,
        }
    }
}

impl From<&Joint> for JointDto {
    fn from(j: &Joint) -> Self {
        JointDto {
            kind: match j.kind {
                JointKind::Revolute => JointTypeDto::Revolute,
                JointKind::Prismatic => JointTypeDto::Prismatic,
            },
            a: j.a,
            alpha: j.alpha,
            d: j.d,
            theta: j.theta,
            offset: j.offset,
            beta: j.beta,
            limits: j.limits,
        }
    }
}

/// A kinematic model (API.md § Robots).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"name": "zebra-zero", "convention": "standard", "joints": [
    {"type": "revolute", "a": 0, "alpha": std::f64::consts::FRAC_PI_2, "d": 0},
    {"type": "revolute", "a": 279.4, "alpha": 0, "d": 0},
    {"type": "revolute", "a": 0, "alpha": -(std::f64::consts::FRAC_PI_2), "d": 0},
    {"type": "revolute", "a": 0, "alpha": std::f64::consts::FRAC_PI_2, "d": 228.6},
    {"type": "revolute", "a": 0, "alpha": -(std::f64::consts::FRAC_PI_2), "d": 0},
    {"type": "revolute", "a": 0, "alpha": 0, "d": 0}]}))]
#[serde(deny_unknown_fields)]
pub struct RobotModel {
    /// A name for people.
    pub name: String,
    /// `standard` or `modified` DH.
    pub convention: ConventionDto,
    /// Joints from the base outwards (1 to 32).
    pub joints: Vec<JointDto>,
    /// Pose of the chain's frame 0 in E_b; identity by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<PoseIn>,
    /// Tool pose on the last link; identity by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool: Option<PoseIn>,
}

/// Longest robot name, session label.
pub use crate::session::MAX_NAME;

impl RobotModel {
    /// The chain, or an error naming the field (under `prefix`).
    pub fn to_chain(&self, prefix: &str) -> Result<Chain, ApiError> {
        let p = |m: &str| super::error::join_field(prefix, m);
        if self.name.trim().is_empty() || self.name.chars().count() > MAX_NAME {
            return Err(ApiError::invalid(
                p("name"),
                format!("must be 1 to {MAX_NAME} characters"),
            ));
        }
        let joints = self.joints.iter().map(Joint::from).collect();
        let base = match &self.base {
            Some(b) => b.to_pose(&p("base"))?,
            None => Pose::identity(),
        };
        let tool = match &self.tool {
            Some(t) => t.to_pose(&p("tool"))?,
            None => Pose::identity(),
        };
        Chain::new(self.convention.into(), joints, base, tool).map_err(|e| core_err(e, prefix))
    }

    /// The model as stored and its chain, or an error naming the field
    /// (under `prefix`).
    pub fn to_stored(&self, prefix: &str) -> Result<(crate::db::StoredRobot, Chain), ApiError> {
        let chain = self.to_chain(prefix)?;
        Ok((crate::db::StoredRobot::from(self), chain))
    }

    /// The built-in Zebra Zero of the thesis (SPEC §2).
    pub fn zebra_zero() -> Self {
        RobotModel::from(&crate::app::robots::zebra_zero_model())
    }
}

/// A stored robot: its id and model.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RobotOut {
    /// Id to refer to the robot by (`zebra-zero` for the built-in).
    #[schema(example = "zebra-zero")]
    pub id: String,
    /// Whether this is a built-in model.
    pub builtin: bool,
    /// Number of joints.
    pub dof: usize,
    /// RFC 3339 creation time (absent for built-ins).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub created_at: Option<String>,
    /// A name for people.
    pub name: String,
    /// `standard` or `modified` DH.
    pub convention: ConventionDto,
    /// Joints from the base outwards.
    pub joints: Vec<JointDto>,
    /// Pose of the chain's frame 0 in E_b; identity when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<PoseIn>,
    /// Tool pose on the last link; identity when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool: Option<PoseIn>,
}

impl RobotOut {
    /// A stored or built-in model with its id. (The model's fields are
    /// spelled out rather than `flatten`ed: a flattened closed
    /// `RobotModel` would make the schema refuse the answer's own `id`.)
    pub fn new(id: String, builtin: bool, created_at: Option<String>, model: RobotModel) -> Self {
        RobotOut {
            id,
            builtin,
            dof: model.joints.len(),
            created_at,
            name: model.name,
            convention: model.convention,
            joints: model.joints,
            base: model.base,
            tool: model.tool,
        }
    }

    /// The model without the id.
    pub fn model(&self) -> RobotModel {
        RobotModel {
            name: self.name.clone(),
            convention: self.convention,
            joints: self.joints.clone(),
            base: self.base.clone(),
            tool: self.tool.clone(),
        }
    }
}

impl From<&RobotEntry> for RobotOut {
    fn from(r: &RobotEntry) -> Self {
        RobotOut::new(
            r.id.clone(),
            r.builtin,
            r.created_at.map(rfc3339),
            RobotModel::from(&r.model),
        )
    }
}

/// List of robots.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RobotList {
    pub robots: Vec<RobotOut>,
}

/// A robot by id (string) or an inline model (object).
#[allow(clippy::large_enum_variant)] // parsed once per request
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(untagged)]
pub enum RobotRef {
    /// Id of a stored or built-in robot.
    Id(String),
    /// An inline model.
    Model(RobotModel),
}

impl RobotRef {
    /// What the reference names: an id, or the inline model (checked:
    /// errors name `field`).
    pub fn to_source(&self, field: &str) -> Result<RobotSource, ApiError> {
        Ok(match self {
            RobotRef::Id(id) => RobotSource::Id(id.clone()),
            RobotRef::Model(m) => {
                let (stored, chain) = m.to_stored(field)?;
                RobotSource::Model(stored, chain)
            }
        })
    }
}

impl<'de> Deserialize<'de> for RobotRef {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        // A visitor rather than a detour through `serde_json::Value`, so a
        // path-tracking deserializer sees into the inline model (an unknown
        // field is named `robot.joints[2].alhpa`).
        struct RefVisitor;
        impl<'de> serde::de::Visitor<'de> for RefVisitor {
            type Value = RobotRef;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a robot id (string) or a model (object)")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<RobotRef, E> {
                Ok(RobotRef::Id(v.to_string()))
            }
            fn visit_string<E: serde::de::Error>(self, v: String) -> Result<RobotRef, E> {
                Ok(RobotRef::Id(v))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<RobotRef, A::Error> {
                RobotModel::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(RobotRef::Model)
            }
        }
        d.deserialize_any(RefVisitor)
    }
}

// ---------------------------------------------------------------- kinematics

/// `POST /v1/kinematics/forward`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"robot": "zebra-zero", "joints": [[0, 0, 0, 0, 0, 0], [0.1, 0.2, -0.3, 0.4, 0.5, 0.6]]}))]
#[serde(deny_unknown_fields)]
pub struct ForwardRequest {
    pub robot: RobotRef,
    /// Joint vectors (rad for revolute, mm for prismatic joints), one per
    /// pose wanted.
    pub joints: Vec<Vec<f64>>,
}

/// Tool poses and geometric Jacobians.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ForwardResponse {
    /// Tool pose in E_b for each joint vector.
    pub poses: Vec<PoseOut>,
    /// 6 x n Jacobian for each joint vector, rows vx vy vz (mm/rad or
    /// mm/mm) wx wy wz (rad/rad or rad/mm) in E_b, for the tool origin.
    pub jacobians: Vec<Vec<Vec<f64>>>,
}

// ---------------------------------------------------------------- sessions

/// Session method: one of the registered methods
/// ([`crate::session::methods`]), by its wire name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MethodDto(pub Method);

impl Serialize for MethodDto {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.0.as_str())
    }
}

impl<'de> Deserialize<'de> for MethodDto {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct MethodVisitor;
        impl serde::de::Visitor<'_> for MethodVisitor {
            type Value = MethodDto;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a session method")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<MethodDto, E> {
                Method::parse(v).map(MethodDto).ok_or_else(|| {
                    let names: Vec<&'static str> = Method::ALL.iter().map(|m| m.as_str()).collect();
                    E::unknown_variant(v, leak_names(names))
                })
            }
        }
        d.deserialize_str(MethodVisitor)
    }
}

/// The wire names of every method, for serde's "expected one of" message
/// (made once).
fn leak_names(names: Vec<&'static str>) -> &'static [&'static str] {
    static NAMES: std::sync::OnceLock<Vec<&'static str>> = std::sync::OnceLock::new();
    NAMES.get_or_init(|| names)
}

impl utoipa::PartialSchema for MethodDto {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, SchemaType, Type};
        ObjectBuilder::new()
            .schema_type(SchemaType::new(Type::String))
            .description(Some("Session method."))
            .enum_values(Some(Method::ALL.iter().map(|m| m.as_str())))
            .into()
    }
}

impl ToSchema for MethodDto {
    fn name() -> std::borrow::Cow<'static, str> {
        std::borrow::Cow::Borrowed("MethodDto")
    }
}

impl From<Method> for MethodDto {
    fn from(m: Method) -> Self {
        MethodDto(m)
    }
}

impl From<MethodDto> for Method {
    fn from(m: MethodDto) -> Self {
        m.0
    }
}

pub use camera::CameraDto;

/// `POST /v1/sessions`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"robot": "zebra-zero", "method": "internal", "label": "cell 7, Dec 2026",
    "grid": [[228.6, 0, 379.4], [211.2352, 98.4808, 379.4], [193.8704, 196.9616, 379.4], [228.6, 0, 279.4]]}))]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    pub robot: RobotRef,
    pub method: MethodDto,
    /// Free text for people (at most 200 characters).
    #[serde(default)]
    pub label: Option<String>,
    /// Grid points in E_b (mm); point k stands as the original measurement
    /// of label k.
    #[serde(default)]
    pub grid: Option<Vec<[f64; 3]>>,
    /// Required for `camera` sessions (or `cameras`); the initial model of
    /// a `camera-calibration` session, whose `pose` may be absent when
    /// `refine` includes `pose`.
    #[serde(default)]
    pub camera: Option<CameraDto>,
    /// Several cameras instead of `camera` (methods `camera` and
    /// `camera-calibration`); samples name theirs by index (`camera`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cameras: Option<Vec<CameraDto>>,
    /// Camera-calibration sessions: the marker in the tool frame (mm);
    /// default the tool origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<[f64; 3]>,
    /// Criteria every estimate is judged by (`accepted`, `rejections`).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "super::extract::object_only"
    )]
    pub acceptance: Option<trust::AcceptanceDto>,
    /// Kinematic sessions: the parameters to fit, each `joints` (every
    /// joint parameter: a, α, d or θ, offset, and β where the model gives
    /// one), `base` (its position and rotation in the instrument's frame),
    /// `tool` (the tool point) or one parameter's name (`joints[1].beta`,
    /// `base.rotation.z`, `tool.position.x`); default `["joints", "base",
    /// "tool"]`. What the data cannot identify is left at nominal and
    /// reported (`unidentifiable`). Camera-calibration sessions: any of
    /// `pose`, `matrix` (fx, fy, cx, cy), `distortion` (every coefficient
    /// given), `port` (distance and normal), `marker`; default `["pose"]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<Vec<String>>,
}

/// Most cameras of a session.
pub const MAX_CAMERAS: usize = 16;

/// Most entries of `refine`.
pub const MAX_REFINE: usize = 256;
/// Longest entry of `refine` (characters).
pub const MAX_REFINE_NAME: usize = 64;

/// Measurement counts of a session.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct MeasurementCounts {
    /// Batches stored.
    pub batches: i64,
    /// Samples stored in the original frame E_b.
    pub original: i64,
    /// Samples stored in the current frame E_b1.
    pub current: i64,
    /// Points usable by the method now (see `BatchResponse.pairs`).
    pub pairs: usize,
}

/// Summary of a stored replan.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ReplanSummary {
    pub id: String,
    pub estimate: String,
    pub created_at: String,
    /// Number of samples.
    pub samples: usize,
    pub dt: f64,
    /// mm.
    pub max_position_error: f64,
    /// rad.
    pub max_orientation_error: f64,
}

/// A calibration session.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionOut {
    pub id: String,
    pub method: MethodDto,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// Id of the robot when the session was created with one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot_id: Option<String>,
    /// The robot model the session uses (a snapshot taken at creation).
    pub robot: RobotModel,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<Vec<[f64; 3]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraDto>,
    /// The cameras of a session created with `cameras`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cameras: Option<Vec<CameraDto>>,
    /// Camera-calibration sessions: `marker` as given at creation (mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub marker: Option<[f64; 3]>,
    pub created_at: String,
    pub measurements: MeasurementCounts,
    /// The latest estimate, if any, exactly as it was answered.
    #[schema(value_type = Option<EstimateResponse>)]
    pub latest_estimate: Option<Box<serde_json::value::RawValue>>,
    /// Acceptance criteria set at creation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub acceptance: Option<trust::AcceptanceDto>,
    /// Kinematic and camera-calibration sessions: `refine` as given at
    /// creation (absent: the method's default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refine: Option<Vec<String>>,
    /// Stored replans, oldest first.
    pub replans: Vec<ReplanSummary>,
}

/// Sessions, newest first.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionList {
    pub sessions: Vec<SessionListItem>,
}

/// A session in a list.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionListItem {
    pub id: String,
    pub method: MethodDto,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    pub robot: String,
    pub created_at: String,
}

/// Frame of a measurement batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum FrameDto {
    /// E_b, the base assumed when planning.
    Original,
    /// E_b1, the base as installed.
    Current,
}

impl From<FrameDto> for crate::session::Frame {
    fn from(f: FrameDto) -> Self {
        match f {
            FrameDto::Original => crate::session::Frame::Original,
            FrameDto::Current => crate::session::Frame::Current,
        }
    }
}

/// One measurement.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"point": 0, "joints": [-0.0, 0.570513015124, -0.541857507453, 0.0, 0.0, 0.0]}))]
#[serde(deny_unknown_fields)]
pub struct SampleDto {
    /// Grid index or client label pairing an original sample with a
    /// current one. A later sample of the same point and frame replaces an
    /// earlier one.
    #[serde(deserialize_with = "whole::one")]
    pub point: i64,
    /// Encoder readings (rad; mm for prismatic joints), one per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<Vec<f64>>,
    /// The point in this frame's robot coordinates (mm), instead of joints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<[f64; 3]>,
    /// Image point `[u, v]` seen by the camera (px), camera sessions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<[f64; 2]>,
    /// Depth z_c of the point along the optical axis (mm), for the thesis'
    /// lifted camera variant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<f64>,
    /// Index of the session's camera that saw `image` (in `cameras`);
    /// optional, and then 0, with one camera.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "whole::opt"
    )]
    pub camera: Option<i64>,
    /// Camera-calibration sessions: the tool's pose in E_b as the
    /// controller reports it, instead of `joints`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tool_pose: Option<PoseIn>,
}

/// `POST /v1/sessions/{id}/measurements`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MeasurementBatch {
    /// The base the samples were taken in.
    pub frame: FrameDto,
    /// At least one sample; all are stored or none.
    pub samples: Vec<SampleDto>,
}

/// Answer to a stored batch.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct BatchResponse {
    /// Id of the stored batch.
    pub batch: String,
    /// Samples accepted (all of the batch).
    pub accepted: usize,
    /// Points usable by the session's method after this batch: points with
    /// both an original (sample or grid point) and a current sample for
    /// `internal` and `velocity`; current samples with an image for
    /// `camera`.
    pub pairs: usize,
}

/// Estimation solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum SolverDto {
    /// Gauss–Newton (3.12), step α or Armijo.
    GaussNewton,
    /// Levenberg–Marquardt (Appendix A).
    LevenbergMarquardt,
    /// Closed-form SVD optimum (method 1 only).
    ClosedForm,
}

/// Rotation parameterisation of the iterative solvers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ParameterizationDto {
    /// ZYZ Euler angles (the thesis'; singular at ϑ = 0, π).
    EulerZyz,
    /// Unit quaternion with a rotation-vector update (singularity-free).
    Quaternion,
}

/// Unweighted least squares or maximum likelihood.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorDto {
    /// The thesis' unweighted least squares.
    LeastSquares,
    /// Maximum likelihood with the measurement covariances of `noise`;
    /// its covariance is the Cramér–Rao bound.
    Weighted,
    /// Classify every pair as inlier or outlier (consensus over minimal
    /// sets), then the ordinary fit (`weighted` with `noise`, else
    /// `least-squares`) on the inliers alone. Internal and camera sessions.
    Robust,
}

/// A scalar or one value per joint.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum Sigmas {
    /// The same for every joint.
    All(f64),
    /// One per joint.
    PerJoint(Vec<f64>),
}

/// Measurement noise model (standard deviations). Internal sessions need
/// the noise of every kind of sample they hold (`joints_sigma` for joint
/// readings, `position_sigma` for positions). Camera sessions need
/// `image_sigma`; the points in E_b1 are exact unless the model also gives
/// their noise (then every kind of sample needs its own, as in internal
/// sessions), which carries it into the image
/// (`C_i = σ² I + H_i R Σ_i Rᵀ H_iᵀ`) for the fit, its covariance and the
/// robust estimator's cut. The depth variant's weighted fit needs both:
/// each lifted point's image noise at its depth, and the E_b1 point's own
/// noise.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"joints_sigma": 0.003}))]
#[serde(deny_unknown_fields)]
pub struct NoiseDto {
    /// Joint reading noise (rad; mm for prismatic joints): one value or one
    /// per joint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints_sigma: Option<Sigmas>,
    /// Noise of each coordinate of `position` samples (mm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position_sigma: Option<f64>,
    /// Noise of each image coordinate (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_sigma: Option<f64>,
}

/// `POST /v1/sessions/{id}/estimate`; every field is optional.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"solver": "levenberg-marquardt", "parameterization": "quaternion", "max_iterations": 100, "tolerance": 1e-12}))]
#[serde(deny_unknown_fields)]
pub struct EstimateRequest {
    /// Default `levenberg-marquardt` (started from the closed form).
    #[serde(default)]
    pub solver: Option<SolverDto>,
    /// Default `quaternion`.
    #[serde(default)]
    pub parameterization: Option<ParameterizationDto>,
    /// Gauss–Newton step α ∈ (0, 1]; default 1.
    #[serde(default)]
    pub step: Option<f64>,
    /// Choose the Gauss–Newton step by the Armijo rule; default false.
    #[serde(default)]
    pub armijo: Option<bool>,
    /// Iteration cap, 1 to 10000; default 100.
    #[serde(default, deserialize_with = "whole::opt")]
    pub max_iterations: Option<u32>,
    /// Relative tolerance on the step, > 0; default 1e-12.
    #[serde(default)]
    pub tolerance: Option<f64>,
    /// Start of the iterative solvers (T_bb1); the closed form by default.
    #[serde(default)]
    pub initial: Option<PoseIn>,
    /// Default `weighted` when `noise` is given, else `least-squares`.
    #[serde(default)]
    pub estimator: Option<EstimatorDto>,
    /// Noise model for the weighted estimator.
    #[serde(default)]
    pub noise: Option<NoiseDto>,
    /// Camera sessions: `reprojection` (PnP, default) or `depth` (the
    /// thesis' variant: lift image points with their `depth`, then method 1).
    #[serde(default)]
    pub camera_estimator: Option<CameraEstimatorDto>,
    /// Velocity sessions: parameters of the Newton iteration.
    #[serde(default)]
    pub velocity: Option<VelocityParamsDto>,
    /// Robust estimator: residual norm above which a point is an outlier
    /// (mm; px for camera reprojection), > 0; judged on each point's
    /// prediction error against the fit without it, so this is the cut for
    /// a point of zero leverage. Default: 5σ of the noise model if given,
    /// else an F-test of the studentised deleted residuals (σ̂ from the
    /// inliers' ν = 3m − 6, or 2m − 6 for PnP, degrees of freedom; level
    /// 1e-5 over all points): clean data stay whole; an outlier is found
    /// once it is past the cut, about 6.5σ̂ at 50 points, 7.7σ̂ at 18 pairs
    /// with 40% outliers and 25σ̂ at 6 pairs (the scale of few points is
    /// uncertain). Internal sessions whose points all come from joint
    /// readings (or the grid) are judged, without a noise model, both with
    /// one σ for every direction and in the noise shape of each point's
    /// readings (`J_p J_pᵀ`, one σ for every joint); a point is an outlier
    /// only if it is one in both, unless the residuals favour one of the
    /// two by a likelihood ratio over 1000 (each outlier's reason says
    /// which).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outlier_threshold: Option<f64>,
    /// Point labels left out of any estimator.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "whole::opt_vec"
    )]
    pub exclude: Option<Vec<i64>>,
    /// Kinematic sessions: point labels held out of the fit as validation
    /// samples; the estimate predicts them with the nominal and the
    /// calibrated model (`validation_before`, `validation_after`,
    /// `validation_residuals`). Disjoint from `exclude`.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "whole::opt_vec"
    )]
    pub validation: Option<Vec<i64>>,
}

/// Camera estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum CameraEstimatorDto {
    /// Minimise the reprojection error over T_bb1 (perspective-n-point).
    Reprojection,
    /// Lift image points with their known depth and run method 1 (SPEC §5,
    /// 3.27–3.30).
    Depth,
}

/// Parameters of the velocity-space Newton iteration (SPEC §6); each has a
/// default.
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct VelocityParamsDto {
    /// Horizon T (s), > 0; default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<f64>,
    /// Number M of piecewise-constant steps, h = T/M; default 10.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "whole::opt"
    )]
    pub steps: Option<usize>,
    /// Newton step α ∈ (0, 1] of (4.7); default 1 (the thesis used 0.75).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Halve the step while it would increase ‖e‖; default true.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub backtracking: Option<bool>,
    /// Stop when the Newton step moves no point by more than this (mm);
    /// default 1e-9.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance: Option<f64>,
    /// Cap on the Newton updates; default 200.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "whole::opt"
    )]
    pub max_iterations: Option<usize>,
}

/// Position and rotation disagreement of two estimates.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct DisagreementDto {
    /// `|P_a − P_b|` (mm).
    pub position: f64,
    /// Angle of `R_aᵀ R_b` (rad).
    pub rotation: f64,
}

/// Method 1 run on the same camera session's pairs.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct InternalCheckDto {
    /// T_bb1 from the joint readings (method 1).
    pub transform: PoseOut,
    pub points_used: usize,
    /// mm.
    pub residual_rms: f64,
    /// How far the camera estimate is from it.
    pub disagreement: DisagreementDto,
}

/// Another local minimum of the reprojection error.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct AlternativeDto {
    pub transform: PoseOut,
    /// px.
    pub residual_rms: f64,
}

/// What a camera estimate adds.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CameraReportDto {
    /// `reprojection` or `depth`.
    pub estimator: CameraEstimatorDto,
    /// The points lie nearly in a plane (legal; see `ambiguous`).
    pub coplanar: bool,
    /// A second local minimum nearly as good exists: the image alone hardly
    /// tells the two poses apart.
    pub ambiguous: bool,
    /// The best other local minimum found, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alternative: Option<AlternativeDto>,
    /// Method 1 on the same session's joint readings, when both frames
    /// give at least 3 non-collinear pairs: a consistency check.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub internal: Option<InternalCheckDto>,
}

/// The velocity profile of a velocity-session estimate: integrating
/// `ṗ = v`, `Ṙ = [ω]× R` from (0, I) with these piecewise-constant values gives
/// `transform`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct VelocityDto {
    /// Step h (s).
    pub dt: f64,
    /// v per step (mm/s), in E_b.
    pub linear: Vec<[f64; 3]>,
    /// ω per step (rad/s), in E_b.
    pub angular: Vec<[f64; 3]>,
    /// Horizon T = M h (s).
    pub horizon: f64,
    /// M.
    pub steps: usize,
    /// Newton step α used.
    pub alpha: f64,
    /// Whether backtracking was on.
    pub backtracking: bool,
    /// Tolerance used (mm).
    pub tolerance: f64,
    /// Iteration cap used.
    pub max_iterations: usize,
    /// Final ‖e‖ (mm).
    pub final_error: f64,
    /// The points do not determine the pose (fewer than 3 non-collinear):
    /// the velocities are the minimum-norm ones.
    pub underdetermined: bool,
}

/// Per-axis standard deviations.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct StdDto {
    /// Of the position (mm).
    pub position: [f64; 3],
    /// Of the rotation vector (rad).
    pub rotation: [f64; 3],
}

/// An estimate of T_bb1 (methods `internal`, `camera`, `velocity`).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TransformEstimate {
    /// Id of the stored estimate.
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    /// Solver used.
    pub solver: String,
    /// Rotation parameterisation used.
    pub parameterization: String,
    /// `least-squares` or `weighted`.
    pub estimator: String,
    /// T_bb1, the pose of E_b1 in E_b: `p_b = position + R p_b1`.
    pub transform: PoseOut,
    /// Labels of the points used, in the order of `residuals`.
    pub points: Vec<i64>,
    pub points_used: usize,
    pub iterations: usize,
    pub converged: bool,
    /// RMS of the per-point residuals (mm; px for camera sessions).
    pub residual_rms: Option<f64>,
    /// Per-point residual norms (mm; px for camera sessions).
    pub residuals: Vec<f64>,
    /// A camera session with several cameras: the index of the camera
    /// of each residual.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_cameras: Option<Vec<usize>>,
    /// 6x6 covariance over [position (mm); rotation vector (rad)] in E_b
    /// (left perturbation). From the residual variance and JᵀJ, or the
    /// Cramér–Rao bound for the weighted estimator. Null when the data
    /// leave the problem underdetermined or give no redundancy.
    pub covariance: Option<Vec<Vec<f64>>>,
    /// Square roots of the covariance diagonal.
    pub std: Option<StdDto>,
    /// Condition number of the Jacobian with rotation columns scaled by
    /// the points' RMS radius (dimensionless).
    pub condition_number: Option<f64>,
    /// Camera sessions: flags and the method-1 cross-check.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraReportDto>,
    /// Velocity sessions: the velocity profile.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity: Option<VelocityDto>,
    /// Robust estimator: labels of the inliers (the points fitted).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub inliers: Option<Vec<i64>>,
    /// Robust estimator: the outliers with their residual and reason.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outliers: Option<Vec<trust::OutlierDto>>,
    /// Robust estimator: the cut on a residual norm that was used (mm; px
    /// for camera reprojection): the given `outlier_threshold`, 5σ of the
    /// noise model, or `critical · outlier_scale` from the residuals (the
    /// cut for a point of zero leverage; every outlier's residual is above
    /// it). With a noise model of joint readings (or positions) each pair,
    /// or each image point of a camera session, is judged at 5σ of its own
    /// covariance (its Mahalanobis norm, given in its reason), and this is
    /// that cut along the noisiest direction of the noisiest point; so it
    /// is, without a noise model, where the joint readings' noise shape
    /// alone judged the pairs (the outliers' reasons say so).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outlier_threshold: Option<f64>,
    /// Robust estimator without a given threshold or noise model: σ̂, the
    /// per-axis residual scale of the fit on the inliers (mm; px); where
    /// the joint readings' noise shape alone judged the pairs, the per-axis
    /// σ of an average pair.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outlier_scale: Option<f64>,
    /// Leave-one-out prediction error over the fitted points; null when no
    /// refit without a point exists.
    #[serde(default)]
    pub validation: Option<trust::ValidationDto>,
    /// Worst-observed direction of position and axis of rotation; null
    /// without a covariance.
    #[serde(default)]
    pub weakest: Option<trust::WeakestDto>,
    /// With a noise model: the model check of the fit against it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_check: Option<trust::ModelCheckDto>,
    /// Whether the estimate meets the session's acceptance criteria (true
    /// without criteria; with a noise model, the model check's
    /// `min_model_p`, 0.001 by default, is one).
    #[serde(default = "accepted_default")]
    pub accepted: bool,
    /// The criteria it fails.
    #[serde(default)]
    pub rejections: Vec<trust::RejectionDto>,
}

fn accepted_default() -> bool {
    true
}

// ---------------------------------------------------------------- helpers

/// 6x6 matrix as rows, `None` if any entry is not finite.
pub fn matrix6_rows(m: &nalgebra::Matrix6<f64>) -> Option<Vec<Vec<f64>>> {
    if m.iter().all(|v| v.is_finite()) {
        Some(
            (0..6)
                .map(|i| (0..6).map(|j| m[(i, j)]).collect())
                .collect(),
        )
    } else {
        None
    }
}

/// `Some(v)` if finite.
pub fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// RFC 3339 time (UTC, milliseconds) of a Unix-millisecond timestamp.
pub fn rfc3339(ms: i64) -> String {
    let t = std::time::UNIX_EPOCH + std::time::Duration::from_millis(ms.max(0) as u64);
    humantime::format_rfc3339_millis(t).to_string()
}

// ------------------------------------------------- conversions of requests

impl From<SolverDto> for session::Solver {
    fn from(s: SolverDto) -> Self {
        match s {
            SolverDto::GaussNewton => session::Solver::GaussNewton,
            SolverDto::LevenbergMarquardt => session::Solver::LevenbergMarquardt,
            SolverDto::ClosedForm => session::Solver::ClosedForm,
        }
    }
}

impl From<ParameterizationDto> for session::Parameterization {
    fn from(p: ParameterizationDto) -> Self {
        match p {
            ParameterizationDto::EulerZyz => session::Parameterization::EulerZyz,
            ParameterizationDto::Quaternion => session::Parameterization::Quaternion,
        }
    }
}

impl From<EstimatorDto> for session::NamedEstimator {
    fn from(e: EstimatorDto) -> Self {
        match e {
            EstimatorDto::LeastSquares => session::NamedEstimator::LeastSquares,
            EstimatorDto::Weighted => session::NamedEstimator::Weighted,
            EstimatorDto::Robust => session::NamedEstimator::Robust,
        }
    }
}

impl From<CameraEstimatorDto> for session::CameraVariant {
    fn from(c: CameraEstimatorDto) -> Self {
        match c {
            CameraEstimatorDto::Reprojection => session::CameraVariant::Reprojection,
            CameraEstimatorDto::Depth => session::CameraVariant::Depth,
        }
    }
}

impl From<session::CameraVariant> for CameraEstimatorDto {
    fn from(c: session::CameraVariant) -> Self {
        match c {
            session::CameraVariant::Reprojection => CameraEstimatorDto::Reprojection,
            session::CameraVariant::Depth => CameraEstimatorDto::Depth,
        }
    }
}

/// The options as given; they are read against the session (its robot's
/// joints, its method) by [`session::EstimateParams::resolve`].
impl From<&EstimateRequest> for session::EstimateParams {
    fn from(req: &EstimateRequest) -> Self {
        session::EstimateParams {
            solver: req.solver.map(Into::into),
            parameterization: req.parameterization.map(Into::into),
            step: req.step,
            armijo: req.armijo,
            max_iterations: req.max_iterations,
            tolerance: req.tolerance,
            initial: req.initial.as_ref().map(PoseIn::parts),
            estimator: req.estimator.map(Into::into),
            noise: req.noise.as_ref().map(|n| session::NoiseParams {
                joints_sigma: n.joints_sigma.as_ref().map(|s| match s {
                    Sigmas::All(v) => session::JointSigmas::All(*v),
                    Sigmas::PerJoint(v) => session::JointSigmas::PerJoint(v.clone()),
                }),
                position_sigma: n.position_sigma,
                image_sigma: n.image_sigma,
            }),
            camera_estimator: req.camera_estimator.map(Into::into),
            velocity: req.velocity.as_ref().map(|v| session::VelocityParams {
                horizon: v.horizon,
                steps: v.steps,
                alpha: v.alpha,
                backtracking: v.backtracking,
                tolerance: v.tolerance,
                max_iterations: v.max_iterations,
            }),
            outlier_threshold: req.outlier_threshold,
            exclude: req.exclude.clone(),
            validation: req.validation.clone(),
        }
    }
}

impl CreateSession {
    /// The session to create, each part checked (errors name the field);
    /// the robot is resolved and the method's own needs checked by
    /// [`crate::app::sessions::create`].
    pub fn to_new(&self) -> Result<crate::app::sessions::NewSession, ApiError> {
        use crate::app::sessions::MAX_GRID_POINTS;
        let robot = self.robot.to_source("robot")?;
        if let Some(label) = &self.label {
            if label.chars().count() > MAX_NAME {
                return Err(ApiError::invalid(
                    "label",
                    format!("at most {MAX_NAME} characters"),
                ));
            }
        }
        if let Some(grid) = &self.grid {
            if grid.is_empty() || grid.len() > MAX_GRID_POINTS {
                return Err(ApiError::invalid(
                    "grid",
                    format!("give 1 to {MAX_GRID_POINTS} points, or leave it out"),
                ));
            }
            session::grid_points("grid", grid)?;
        }
        let camera = self
            .camera
            .as_ref()
            .map(|c| c.to_record("camera"))
            .transpose()?;
        let cameras = match &self.cameras {
            Some(list) => {
                if list.is_empty() || list.len() > MAX_CAMERAS {
                    return Err(ApiError::invalid(
                        "cameras",
                        format!("give 1 to {MAX_CAMERAS} cameras, or use `camera`"),
                    ));
                }
                Some(
                    list.iter()
                        .enumerate()
                        .map(|(i, c)| c.to_record(&format!("cameras[{i}]")))
                        .collect::<Result<Vec<_>, _>>()?,
                )
            }
            None => None,
        };
        if let Some(m) = &self.marker {
            if !m
                .iter()
                .all(|v| v.is_finite() && v.abs() <= session::MAX_COORDINATE_MM)
            {
                return Err(ApiError::invalid(
                    "marker",
                    format!(
                        "must be finite numbers (mm) within {:.0e}",
                        session::MAX_COORDINATE_MM
                    ),
                ));
            }
        }
        let acceptance = self
            .acceptance
            .as_ref()
            .map(|a| a.to_acceptance("acceptance"))
            .transpose()?;
        if let Some(refine) = &self.refine {
            if refine.is_empty() || refine.len() > MAX_REFINE {
                return Err(ApiError::invalid(
                    "refine",
                    format!("give 1 to {MAX_REFINE} names, or leave it out"),
                ));
            }
            for (i, name) in refine.iter().enumerate() {
                if name.chars().count() > MAX_REFINE_NAME {
                    return Err(ApiError::invalid(
                        format!("refine[{i}]"),
                        format!("at most {MAX_REFINE_NAME} characters"),
                    ));
                }
            }
        }
        Ok(crate::app::sessions::NewSession {
            robot,
            method: self.method.into(),
            label: self.label.clone(),
            grid: self.grid.clone(),
            camera,
            cameras,
            acceptance,
            setup: session::Setup {
                refine: self.refine.clone(),
                marker: self.marker,
                several_cameras: false,
            },
        })
    }
}

impl MeasurementBatch {
    /// The batch's frame and samples; errors name `samples[i].camera`
    /// and `samples[i].tool_pose`.
    pub fn samples(&self) -> Result<(session::Frame, Vec<session::Sample>), ApiError> {
        let frame: session::Frame = self.frame.into();
        let samples = self
            .samples
            .iter()
            .enumerate()
            .map(|(i, s)| {
                Ok(session::Sample {
                    frame,
                    point: s.point,
                    joints: s.joints.clone(),
                    position: s.position,
                    image: s.image,
                    depth: s.depth,
                    camera: s
                        .camera
                        .map(|k| {
                            usize::try_from(k).map_err(|_| {
                                ApiError::invalid(
                                    format!("samples[{i}].camera"),
                                    "must be a camera index, 0 or more",
                                )
                            })
                        })
                        .transpose()?,
                    tool_pose: s
                        .tool_pose
                        .as_ref()
                        .map(|p| p.to_pose(&format!("samples[{i}].tool_pose")))
                        .transpose()?,
                })
            })
            .collect::<Result<Vec<_>, ApiError>>()?;
        Ok((frame, samples))
    }
}

// ------------------------------------------------- answers

/// The answer of `POST .../estimate` for a T_bb1.
pub fn estimate_out(
    id: String,
    created_at: i64,
    r: &session::EstimateResult,
    rejections: &[session::Rejection],
) -> TransformEstimate {
    let q = r.quality.as_ref();
    TransformEstimate {
        id,
        created_at: rfc3339(created_at),
        method: r.method.into(),
        solver: r.solver.to_string(),
        parameterization: r.parameterization.to_string(),
        estimator: r.estimator_name().to_string(),
        transform: PoseOut::from(&r.base_from_current),
        points: r.labels.clone(),
        points_used: r.points_used(),
        iterations: r.iterations,
        converged: r.converged,
        residual_rms: q.and_then(|q| finite(q.residual_rms)),
        residuals: q.map(|q| q.residuals.clone()).unwrap_or_default(),
        residual_cameras: r.residual_cameras.clone(),
        covariance: q.and_then(|q| matrix6_rows(&q.covariance)),
        std: q.and_then(|q| {
            let ok = q
                .std_position
                .iter()
                .chain(&q.std_rotation)
                .all(|v| v.is_finite());
            ok.then_some(StdDto {
                position: q.std_position,
                rotation: q.std_rotation,
            })
        }),
        condition_number: q.and_then(|q| finite(q.condition_number)),
        camera: r.camera.as_ref().map(|c| CameraReportDto {
            estimator: c.variant.into(),
            coplanar: c.coplanar,
            ambiguous: c.ambiguous,
            alternative: c.alternative.as_ref().map(|(p, rms)| AlternativeDto {
                transform: PoseOut::from(p),
                residual_rms: *rms,
            }),
            internal: c.internal.as_ref().map(|i| InternalCheckDto {
                transform: PoseOut::from(&i.estimate.base_from_current),
                points_used: i.estimate.points_used,
                residual_rms: i.estimate.quality.residual_rms,
                disagreement: DisagreementDto {
                    position: i.position_disagreement,
                    rotation: i.rotation_disagreement,
                },
            }),
        }),
        velocity: r.velocity.as_ref().map(|v| VelocityDto {
            dt: v.profile.dt,
            linear: v.profile.linear.iter().map(|x| [x.x, x.y, x.z]).collect(),
            angular: v.profile.angular.iter().map(|x| [x.x, x.y, x.z]).collect(),
            horizon: v.options.horizon,
            steps: v.options.steps,
            alpha: v.options.alpha,
            backtracking: v.options.backtracking,
            tolerance: v.options.tolerance,
            max_iterations: v.options.max_iterations,
            final_error: v.final_error,
            underdetermined: v.underdetermined,
        }),
        inliers: r.robust.as_ref().map(|x| x.inliers.clone()),
        outlier_threshold: r.robust.as_ref().map(|x| x.threshold),
        outlier_scale: r.robust.as_ref().and_then(|x| x.scale),
        outliers: r.robust.as_ref().map(|x| {
            x.outliers
                .iter()
                .map(|o| OutlierDto {
                    point: o.point,
                    residual: o.residual,
                    reason: o.reason.clone(),
                })
                .collect()
        }),
        validation: r.validation.map(|v| ValidationDto {
            loo_rms: v.loo_rms,
            worst_point: v.worst_point,
            worst_error: v.worst_error,
        }),
        weakest: r.weakest.map(|w| WeakestDto {
            position: WeakPositionDto {
                direction: w.position.direction.into(),
                std: w.position.std,
            },
            rotation: WeakRotationDto {
                axis: w.rotation.direction.into(),
                std: w.rotation.std,
            },
        }),
        model_check: r.model_check.as_ref().map(ModelCheckDto::from),
        accepted: rejections.is_empty(),
        rejections: rejections_out(rejections),
    }
}

/// An estimate of T_bb1 in the session's list: what it is and how good,
/// without residuals and covariance (`GET .../estimates/{estimate_id}` has
/// them).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TransformSummary {
    /// Id of the stored estimate.
    pub id: String,
    pub created_at: String,
    pub method: MethodDto,
    /// Solver used.
    pub solver: String,
    /// Estimator used (`least-squares`, `weighted`, ...).
    pub estimator: String,
    /// T_bb1, the pose of E_b1 in E_b (mm; quaternion `[w, x, y, z]`).
    pub transform: PoseOut,
    pub points_used: usize,
    pub converged: bool,
    /// RMS of the per-point residuals (mm; px for camera sessions).
    pub residual_rms: Option<f64>,
    /// Condition number of the scaled Jacobian (dimensionless).
    pub condition_number: Option<f64>,
    /// Whether the estimate met the session's acceptance criteria, where the
    /// stored answer says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accepted: Option<bool>,
}

/// A session's estimates, newest first.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct EstimateList {
    pub estimates: Vec<EstimateSummary>,
}

impl TransformSummary {
    /// The summary of a stored estimate of T_bb1.
    pub fn of(r: &crate::db::EstimateRecord, transform: &Pose) -> Self {
        let e = &r.estimate;
        TransformSummary {
            id: r.id.clone(),
            created_at: rfc3339(r.created_at),
            method: e.method.into(),
            solver: e.solver.clone(),
            estimator: e.estimator.clone(),
            transform: PoseOut::from(transform),
            points_used: e.points.len(),
            converged: e.converged,
            residual_rms: e.residual_rms,
            condition_number: e.condition_number,
            accepted: e.accepted,
        }
    }
}

impl From<&crate::db::ReplanSummaryRecord> for ReplanSummary {
    fn from(r: &crate::db::ReplanSummaryRecord) -> Self {
        ReplanSummary {
            id: r.id.clone(),
            estimate: r.estimate_id.clone(),
            created_at: rfc3339(r.created_at),
            samples: r.samples,
            dt: r.dt,
            max_position_error: r.max_position_error,
            max_orientation_error: r.max_orientation_error,
        }
    }
}

impl From<crate::db::Counts> for MeasurementCounts {
    fn from(c: crate::db::Counts) -> Self {
        MeasurementCounts {
            batches: c.batches,
            original: c.original,
            current: c.current,
            pairs: c.pairs as usize,
        }
    }
}

fn to_json<T: Serialize>(v: &T) -> Result<String, ApiError> {
    serde_json::to_string(v).map_err(|e| ApiError::Internal(format!("serialising: {e}")))
}

/// The typed answer for a session, each stored part read back.
pub fn session_out(view: crate::db::SessionView) -> Result<SessionOut, ApiError> {
    // The latest answer as it was given (a cache column, never parsed).
    let latest_estimate = view
        .latest_estimate
        .map(serde_json::value::RawValue::from_string)
        .transpose()
        .map_err(|e| ApiError::Internal(format!("stored estimate: {e}")))?;
    let r = view.record;
    Ok(SessionOut {
        method: r.method()?.into(),
        robot: RobotModel::from(&r.robot.get("robot")?),
        grid: r.grid.as_ref().map(|g| g.get("grid")).transpose()?,
        camera: match &r.camera {
            Some(c) => Some(CameraDto::from(&c.get("camera")?)),
            None => None,
        },
        cameras: match &r.setup {
            Some(s) => s
                .get("setup")?
                .cameras
                .map(|l| l.iter().map(CameraDto::from).collect()),
            None => None,
        },
        marker: match &r.setup {
            Some(s) => s.get("setup")?.marker,
            None => None,
        },
        id: r.id,
        label: r.label,
        robot_id: r.robot_id,
        created_at: rfc3339(r.created_at),
        measurements: view.counts.into(),
        latest_estimate,
        acceptance: r.acceptance.as_ref().map(AcceptanceDto::from),
        refine: match &r.setup {
            Some(s) => s.get("setup")?.refine,
            None => None,
        },
        replans: view.replans.iter().map(ReplanSummary::from).collect(),
    })
}

/// The JSON of [`SessionOut`] for `GET`, written from the one query of
/// [`crate::db::Db::session_view`] without parsing what is stored as JSON:
/// the stored robot, grid and camera ([`crate::db::records`]) are written
/// in the same JSON as their wire types and the latest estimate is the
/// answer as given, so they go into the answer as they are; the acceptance
/// criteria and replan summaries are rendered from their records, and the
/// other members are written as [`SessionOut`] writes them, in its order.
/// A test holds this to [`session_out`]'s typed answer.
pub fn session_json(view: &crate::db::SessionView) -> Result<String, ApiError> {
    let r = &view.record;
    let counts = MeasurementCounts::from(view.counts);
    let mut out = String::with_capacity(
        256 + r.robot.json().len()
            + r.grid.as_ref().map_or(0, |g| g.json().len())
            + r.camera.as_ref().map_or(0, |c| c.json().len())
            + view.latest_estimate.as_ref().map_or(0, String::len)
            + 128 * view.replans.len(),
    );
    let member = |out: &mut String, name: &str, json: &str| {
        out.push(if out.is_empty() { '{' } else { ',' });
        out.push('"');
        out.push_str(name);
        out.push_str("\":");
        out.push_str(json);
    };
    member(&mut out, "id", &to_json(&r.id)?);
    member(&mut out, "method", &to_json(&MethodDto::from(r.method()?))?);
    if let Some(label) = &r.label {
        member(&mut out, "label", &to_json(label)?);
    }
    if let Some(robot_id) = &r.robot_id {
        member(&mut out, "robot_id", &to_json(robot_id)?);
    }
    member(&mut out, "robot", r.robot.json());
    if let Some(grid) = &r.grid {
        member(&mut out, "grid", grid.json());
    }
    if let Some(camera) = &r.camera {
        member(&mut out, "camera", camera.json());
    }
    let setup = r.setup.as_ref().map(|s| s.get("setup")).transpose()?;
    if let Some(cameras) = setup.as_ref().and_then(|s| s.cameras.as_ref()) {
        let list: Vec<CameraDto> = cameras.iter().map(CameraDto::from).collect();
        member(&mut out, "cameras", &to_json(&list)?);
    }
    if let Some(marker) = setup.as_ref().and_then(|s| s.marker) {
        member(&mut out, "marker", &to_json(&marker)?);
    }
    member(&mut out, "created_at", &to_json(&rfc3339(r.created_at))?);
    member(&mut out, "measurements", &to_json(&counts)?);
    member(
        &mut out,
        "latest_estimate",
        view.latest_estimate.as_deref().unwrap_or("null"),
    );
    if let Some(acceptance) = &r.acceptance {
        member(
            &mut out,
            "acceptance",
            &to_json(&AcceptanceDto::from(acceptance))?,
        );
    }
    if let Some(refine) = setup.and_then(|s| s.refine) {
        member(&mut out, "refine", &to_json(&refine)?);
    }
    let replans: Vec<ReplanSummary> = view.replans.iter().map(ReplanSummary::from).collect();
    member(&mut out, "replans", &to_json(&replans)?);
    out.push('}');
    Ok(out)
}

// ------------------------------------------------- stored models and cameras

impl From<&RobotModel> for crate::db::StoredRobot {
    fn from(m: &RobotModel) -> Self {
        use crate::db::records::{StoredJoint, StoredPose};
        crate::db::StoredRobot {
            name: m.name.clone(),
            convention: m.convention.into(),
            joints: m.joints.iter().map(|j| StoredJoint(j.into())).collect(),
            base: m.base.as_ref().map(|p| StoredPose(p.parts())),
            tool: m.tool.as_ref().map(|p| StoredPose(p.parts())),
        }
    }
}

impl From<&crate::db::StoredRobot> for RobotModel {
    fn from(r: &crate::db::StoredRobot) -> Self {
        RobotModel {
            name: r.name.clone(),
            convention: r.convention.into(),
            joints: r.joints.iter().map(|j| JointDto::from(&j.0)).collect(),
            base: r.base.map(|p| p.0.into()),
            tool: r.tool.map(|p| p.0.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;
    use crate::db::{Stored, StoredCamera, StoredRobot};

    /// A stored model or camera is the JSON of its wire type byte for byte
    /// (`GET /v1/sessions/{id}` passes it on as it is), reads back into
    /// the same wire value and into the same domain value.
    #[test]
    fn stored_models_and_cameras_are_written_as_their_wire_types() {
        let model: RobotModel = serde_json::from_value(json!({
            "name": "two-link \"t\"", "convention": "modified",
            "joints": [
                {"type": "revolute", "a": 0.0, "alpha": 0.5, "d": 12.5, "limits": [-1.0, 1.0]},
                {"type": "prismatic", "a": 300.25, "alpha": -std::f64::consts::FRAC_PI_2,
                 "theta": 0.1, "offset": 2.0}],
            "base": {"position": [1.0, 2.0, 3.0], "euler_zyz": [0.1, 0.2, 0.3]},
            "tool": {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 100], [0, 0, 0, 1]]}
        }))
        .unwrap();
        for model in [model, RobotModel::zebra_zero()] {
            let wire = serde_json::to_string(&model).unwrap();
            let stored = Stored::new(&StoredRobot::from(&model)).unwrap();
            assert_eq!(stored.json(), wire);
            let back = stored.get("robot").unwrap();
            assert_eq!(
                serde_json::to_string(&RobotModel::from(&back)).unwrap(),
                wire
            );
            assert_eq!(back.chain().unwrap(), model.to_chain("").unwrap());
        }
        // A thesis camera's principal point is written even when not given
        // (`[0, 0]`, as every release has stored it); other models' members
        // only when given.
        for (given, written) in [
            (
                json!({"focal_length": 6.0, "scale": [100.0, 100.5],
                       "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}}),
                json!({"focal_length": 6.0, "scale": [100.0, 100.5], "principal_point": [0.0, 0.0],
                       "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}}),
            ),
            (
                json!({"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 790.0, 480.0], [0.0, 0.0, 1.0]],
                       "distortion": [-0.2, 0.05, 0.001, -0.002, 0.01],
                       "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]},
                       "port": {"type": "flat", "distance": 20.0, "thickness": 8.0,
                                "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}},
                       "image_size": [1280.0, 960.0]}),
                json!({"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 790.0, 480.0], [0.0, 0.0, 1.0]],
                       "distortion": [-0.2, 0.05, 0.001, -0.002, 0.01],
                       "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]},
                       "port": {"type": "flat", "distance": 20.0, "thickness": 8.0,
                                "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}},
                       "image_size": [1280.0, 960.0]}),
            ),
        ] {
            let camera: CameraDto = serde_json::from_value(given).unwrap();
            // the wire form, in the order of the wire type's members
            let wire =
                serde_json::to_string(&serde_json::from_value::<CameraDto>(written).unwrap())
                    .unwrap();
            let stored = Stored::new(&StoredCamera::from(&camera)).unwrap();
            assert_eq!(stored.json(), wire);
            let back = stored.get("camera").unwrap();
            assert_eq!(
                serde_json::to_string(&CameraDto::from(&back)).unwrap(),
                wire
            );
            assert_eq!(back.camera().unwrap(), camera.to_camera("camera").unwrap());
        }
    }
}
