//! Wire types of cameras (API.md v1.2 "Camera models"): the thesis' model,
//! OpenCV's pinhole and fisheye models, the flat port of an underwater
//! housing, and the `POST /v1/cameras/project` and `/unproject` bodies.
//!
//! A camera object is read as one flat struct ([`CameraDto`]: the members
//! of every model) and checked against its `model` when it becomes a core
//! camera (a member the model does not take is refused by name); its
//! schema is one schema per model ([`CameraModel`]), so the document
//! states which members each model takes.
//!
//! Units: mm, rad, px.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::PoseIn;
use crate::api::error::ApiError;
use crate::db::records::{StoredCamera, StoredIndices, StoredPort, StoredPose};
use crate::session::cameras::{Ray, SessionCamera};

/// A camera as read: the members of every model. Its schema is
/// [`CameraModel`].
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraDto {
    /// `thesis` (implied when absent), `pinhole` or `fisheye`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Thesis: focal length f (mm), > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_length: Option<f64>,
    /// Thesis: scale factors α1, α2 (px/mm), > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<[f64; 2]>,
    /// Thesis: principal point (px); `[0, 0]` by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub principal_point: Option<[f64; 2]>,
    /// Pinhole and fisheye: `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matrix: Option<[[f64; 3]; 3]>,
    /// Pinhole: 0, 4, 5, 8, 12 or 14 coefficients in OpenCV's order
    /// (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]); fisheye: k1
    /// k2 k3 k4.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Vec<f64>>,
    /// The camera frame in E_b (x right, y down, z along the optical axis).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseIn>,
    /// Pinhole and fisheye: the housing's flat window, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub port: Option<PortDto>,
    /// `[width, height]` (px): image points outside it are refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<[f64; 2]>,
}

/// A flat port: the window of a pressure housing (camera coordinates, mm).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"type": "flat", "normal": [0.0, 0.0, 1.0], "distance": 20.0, "thickness": 10.0,
    "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}}))]
pub struct PortDto {
    /// `flat`.
    #[serde(rename = "type")]
    pub kind: PortKind,
    /// Unit normal n of both surfaces in camera coordinates, n_z > 0;
    /// default `[0, 0, 1]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<[f64; 3]>,
    /// d (mm): the inner surface is n·x = d, > 0.
    pub distance: f64,
    /// t (mm): the outer surface is n·x = d + t, ≥ 0 (0: one interface).
    pub thickness: f64,
    pub refractive_index: RefractiveIndexDto,
}

/// Port type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum PortKind {
    /// Two parallel planes (a flat window).
    Flat,
}

/// Refractive indices of the housing's gas, the window and the water.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RefractiveIndexDto {
    /// The housing's gas (air: 1.0), > 0.
    pub inside: f64,
    /// The window (acrylic 1.49, glass ~1.52, sapphire 1.77), > 0.
    pub glass: f64,
    /// The water (1.333 fresh, ~1.34 sea), > 0.
    pub outside: f64,
}

// ------------------------------------------------- one schema per model

macro_rules! model_kind {
    ($name:ident, $value:literal) => {
        #[doc = concat!("`", $value, "`.")]
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
        pub enum $name {
            #[serde(rename = $value)]
            #[schema(rename = $value)]
            Only,
        }
    };
}

model_kind!(ThesisKind, "thesis");
model_kind!(PinholeKind, "pinhole");
model_kind!(FisheyeKind, "fisheye");

/// The thesis' camera model (SPEC §5): `[u, v] = f/z_c · diag(α1, α2) ·
/// [x_c, y_c] + principal point`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"focal_length": 6.0, "scale": [100.0, 100.0], "principal_point": [0.0, 0.0],
    "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}}))]
pub struct ThesisCamera {
    /// `thesis` (implied when absent).
    #[serde(default)]
    pub model: Option<ThesisKind>,
    /// Focal length f (mm), > 0.
    pub focal_length: f64,
    /// Scale factors α1, α2 (px/mm), > 0.
    pub scale: [f64; 2],
    /// Principal point (px); `[0, 0]` by default.
    #[serde(default)]
    pub principal_point: Option<[f64; 2]>,
    /// The camera's pose in E_b (z along the optical axis, x and y along
    /// the image axes); absent only where a calibration refines it.
    #[serde(default)]
    pub pose: Option<PoseIn>,
    /// `[width, height]` (px).
    #[serde(default)]
    pub image_size: Option<[f64; 2]>,
}

/// OpenCV's camera model (`cv::projectPoints`), in pixels.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]],
    "distortion": [-0.21, 0.05, 0.0, 0.0, 0.0], "image_size": [1280, 960],
    "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}}))]
pub struct PinholeCamera {
    pub model: PinholeKind,
    /// `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` (px), fx, fy > 0; the skew
    /// must be 0 (OpenCV's projection has none).
    pub matrix: [[f64; 3]; 3],
    /// 0, 4, 5, 8, 12 or 14 coefficients in OpenCV's order: k1 k2 p1 p2
    /// [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]; none by default.
    #[serde(default)]
    pub distortion: Option<Vec<f64>>,
    /// The camera frame in E_b (x right, y down, z along the optical axis,
    /// as OpenCV); absent only where a calibration refines it.
    #[serde(default)]
    pub pose: Option<PoseIn>,
    /// The housing's flat window, if any.
    #[serde(default)]
    pub port: Option<PortDto>,
    /// `[width, height]` (px).
    #[serde(default)]
    pub image_size: Option<[f64; 2]>,
}

/// OpenCV's fisheye model (`cv::fisheye::projectPoints`, Kannala–Brandt),
/// for wide-angle lenses.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"model": "fisheye", "matrix": [[400.0, 0.0, 640.0], [0.0, 400.0, 480.0], [0.0, 0.0, 1.0]],
    "distortion": [0.05, -0.01, 0.002, 0.0],
    "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}}))]
pub struct FisheyeCamera {
    pub model: FisheyeKind,
    /// `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` (px), fx, fy > 0; skew 0.
    pub matrix: [[f64; 3]; 3],
    /// k1 k2 k3 k4.
    pub distortion: Vec<f64>,
    /// The camera frame in E_b; absent only where a calibration refines it.
    #[serde(default)]
    pub pose: Option<PoseIn>,
    /// The housing's flat window, if any.
    #[serde(default)]
    pub port: Option<PortDto>,
    /// `[width, height]` (px).
    #[serde(default)]
    pub image_size: Option<[f64; 2]>,
}

/// A camera: one schema per model, told apart by `model` (absent: the
/// thesis' model).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum CameraModel {
    Thesis(ThesisCamera),
    Pinhole(PinholeCamera),
    Fisheye(FisheyeCamera),
}

impl utoipa::PartialSchema for CameraDto {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        CameraModel::schema()
    }
}

impl ToSchema for CameraDto {
    fn name() -> std::borrow::Cow<'static, str> {
        std::borrow::Cow::Borrowed("CameraDto")
    }

    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        <CameraModel as ToSchema>::schemas(schemas);
    }
}

// ------------------------------------------------- conversions

impl From<&PortDto> for StoredPort {
    fn from(p: &PortDto) -> Self {
        StoredPort {
            kind: "flat".into(),
            normal: p.normal,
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

impl From<&StoredPort> for PortDto {
    fn from(p: &StoredPort) -> Self {
        PortDto {
            kind: PortKind::Flat,
            normal: p.normal,
            distance: p.distance,
            thickness: p.thickness,
            refractive_index: RefractiveIndexDto {
                inside: p.refractive_index.inside,
                glass: p.refractive_index.glass,
                outside: p.refractive_index.outside,
            },
        }
    }
}

impl From<&CameraDto> for StoredCamera {
    fn from(c: &CameraDto) -> Self {
        let thesis = c.model.as_deref().unwrap_or("thesis") == "thesis";
        StoredCamera {
            model: c.model.clone(),
            focal_length: c.focal_length,
            scale: c.scale,
            // a thesis camera's principal point is always written
            principal_point: if thesis {
                Some(c.principal_point.unwrap_or([0.0, 0.0]))
            } else {
                c.principal_point
            },
            matrix: c.matrix,
            distortion: c.distortion.clone(),
            pose: c.pose.as_ref().map(|p| StoredPose(p.parts())),
            port: c.port.as_ref().map(StoredPort::from),
            image_size: c.image_size,
        }
    }
}

impl From<&StoredCamera> for CameraDto {
    fn from(c: &StoredCamera) -> Self {
        CameraDto {
            model: c.model.clone(),
            focal_length: c.focal_length,
            scale: c.scale,
            principal_point: c.principal_point,
            matrix: c.matrix,
            distortion: c.distortion.clone(),
            pose: c.pose.map(|p| p.0.into()),
            port: c.port.as_ref().map(PortDto::from),
            image_size: c.image_size,
        }
    }
}

impl CameraDto {
    /// The camera as stored and as the core's, its pose required, checked
    /// against its model (errors name `field` and the member).
    pub fn to_camera(&self, field: &str) -> Result<SessionCamera, ApiError> {
        self.to_stored(field).map(|(_, c)| c)
    }

    /// The record to store and the camera it is.
    pub fn to_stored(&self, field: &str) -> Result<(StoredCamera, SessionCamera), ApiError> {
        let stored = StoredCamera::from(self);
        let camera = stored
            .camera()
            .map_err(|e| ApiError::from(e).within(field))?;
        Ok((stored, camera))
    }

    /// The record to store, checked against its model; its `pose` may be
    /// absent (whether a session's method takes a camera without one is
    /// the method's check).
    pub fn to_record(&self, field: &str) -> Result<StoredCamera, ApiError> {
        let stored = StoredCamera::from(self);
        stored
            .camera_or_unposed()
            .map_err(|e| ApiError::from(e).within(field))?;
        Ok(stored)
    }

    /// The wire form of a camera an estimate made (complete).
    pub fn of(c: &SessionCamera) -> CameraDto {
        CameraDto::from(&StoredCamera::of(c))
    }
}

// ------------------------------------------------- project and unproject

/// `POST /v1/cameras/project`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"camera": {"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]],
    "distortion": [-0.21, 0.05, 0.0, 0.0], "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]},
    "port": {"type": "flat", "distance": 20.0, "thickness": 10.0, "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}}},
    "points": [[300.0, 0.0, 280.0], [350.0, 40.0, 300.0]]}))]
pub struct ProjectRequest {
    pub camera: CameraDto,
    /// Points in E_b (mm).
    pub points: Vec<[f64; 3]>,
}

/// The images of the points.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ProjectResponse {
    /// `[u, v]` (px) of each point, in order.
    pub image: Vec<[f64; 2]>,
}

/// `POST /v1/cameras/unproject`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"camera": {"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]],
    "pose": {"position": [1200.0, 0.0, 280.0], "quaternion": [0.5, -0.5, -0.5, 0.5]}},
    "image": [[640.0, 480.0], [700.0, 500.0]]}))]
pub struct UnprojectRequest {
    pub camera: CameraDto,
    /// Image points `[u, v]` (px).
    pub image: Vec<[f64; 2]>,
}

/// A ray in E_b.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RayDto {
    /// Where it starts (mm): on the window's outer surface, or the camera
    /// centre without a port.
    pub origin: [f64; 3],
    /// Unit direction in the outside medium.
    pub direction: [f64; 3],
}

/// The rays of the image points.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct UnprojectResponse {
    /// One ray per image point, in order.
    pub rays: Vec<RayDto>,
}

impl From<&Ray> for RayDto {
    fn from(r: &Ray) -> Self {
        RayDto {
            origin: r.origin.into(),
            direction: r.direction.into(),
        }
    }
}

/// Image points as vectors.
pub fn image_points(points: &[[f64; 2]]) -> Vec<Vector2<f64>> {
    points.iter().map(|p| Vector2::from(*p)).collect()
}
