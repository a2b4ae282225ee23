//! The bounds the server enforces on requests, stated in the OpenAPI
//! document from the same constants the checks use.
//!
//! utoipa's attributes take literals only, so a bound that comes from a
//! constant of the service (a cap on samples, the longest name, the most
//! joints) would be written twice and drift. Instead each such bound is a
//! row of [`BOUNDS`], built from the constant the server checks against,
//! and [`apply`] writes it into the generated document at its schema and
//! member. Bounds intrinsic to a field's Rust type (a fixed-size array's
//! length) are rows here too, so one table lists everything the schema
//! states beyond types and `required`. A test checks that every row lands
//! (a renamed member fails it), and the strict Schemathesis run
//! (`scripts/schemathesis.sh`) checks the server against the document.
//!
//! What no JSON Schema can state (a joint vector's length for *that*
//! robot, degenerate points, an unreachable pose, strictly increasing
//! times, a count no larger than the number of candidates) stays a 422
//! answered by the checks themselves; `docs/API.md` lists those cases.

use utoipa::openapi::schema::{ArrayItems, Schema};
use utoipa::openapi::{OpenApi, RefOr};

use crate::app;
use crate::core::chain::MAX_JOINTS;
use crate::core::pose::MAX_TRANSLATION_MM;
use crate::session::{self, options as opt, replan};

/// What a row states.
#[derive(Debug, Clone, Copy)]
pub enum Rule {
    /// `minItems`, `maxItems`.
    Items(usize, usize),
    /// `minItems` alone (the server caps no length).
    MinItems(usize),
    /// `minLength`, `maxLength` (characters).
    Length(usize, usize),
    /// `pattern`: some character that is not white space (as Rust's
    /// `char::is_whitespace`, which the check uses: `trim().is_empty()`).
    NonBlank,
    /// `minimum`.
    Min(f64),
    /// `exclusiveMinimum`.
    ExclusiveMin(f64),
    /// `maximum`.
    Max(f64),
    /// `exclusiveMaximum`.
    ExclusiveMax(f64),
    /// `uniqueItems`.
    Unique,
    /// `pattern`.
    Pattern(&'static str),
    /// A relation between members (exactly one of two, one requires
    /// another): the object schema becomes `allOf: [object, this, ...]`,
    /// `this` a JSON Schema written out. A member given as `null` counts
    /// as absent (as the server reads it), so the relations test a
    /// member's type, not its presence alone.
    Also(&'static str),
    /// Like [`Rule::Also`], the schema made by a function of the registry
    /// (what each session method needs at creation).
    AlsoMade(fn() -> String),
}

/// One bound: the component schema (or `param:OPERATION:NAME` for a
/// parameter of an operation), the member path within it (`a`, `a/b`
/// for a member of a member, `a/[]` for the items of an array member,
/// `#i` for the i-th schema of a `oneOf`), and the rule.
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    pub schema: &'static str,
    pub path: &'static str,
    pub rule: Rule,
}

const fn b(schema: &'static str, path: &'static str, rule: Rule) -> Bound {
    Bound { schema, path, rule }
}

/// `pattern` of [`Rule::NonBlank`]: a character outside the Unicode
/// White_Space set, written out (U+0009–U+000D, U+0020, U+0085, U+00A0,
/// U+1680, U+2000–U+200A, U+2028, U+2029, U+202F, U+205F, U+3000), so that
/// every regex engine reads it alike.
pub const NON_BLANK: &str =
    "[^\\t\\n\\u000b\\f\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]";

/// A pinhole or fisheye camera matrix: `[[fx, 0, cx], [0, fy, cy], [0, 0,
/// 1]]` with fx, fy > 0 (the skew 0: OpenCV's projection has none).
const CAMERA_MATRIX: &str = r#"{"type": "array", "items": {"type": "array"}, "prefixItems": [
    {"type": "array", "items": {"type": "number"}, "prefixItems": [{"type": "number", "exclusiveMinimum": 0}, {"type": "number", "enum": [0]}, {"type": "number"}]},
    {"type": "array", "items": {"type": "number"}, "prefixItems": [{"type": "number", "enum": [0]}, {"type": "number", "exclusiveMinimum": 0}, {"type": "number"}]},
    {"type": "array", "items": {"type": "number"}, "prefixItems": [{"type": "number", "enum": [0]}, {"type": "number", "enum": [0]}, {"type": "number", "enum": [1]}]}]}"#;

/// OpenCV's coefficient counts of the pinhole model (0, 4, 5, 8, 12, 14;
/// `PINHOLE_COEFFICIENT_COUNTS`), the sensor tilts below π/2 in magnitude.
const PINHOLE_DISTORTION: &str = r#"{"anyOf": [{"type": "null"},
    {"type": "array", "items": {"type": "number"}, "maxItems": 0}, {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
    {"type": "array", "items": {"type": "number"}, "minItems": 5, "maxItems": 5}, {"type": "array", "items": {"type": "number"}, "minItems": 8, "maxItems": 8},
    {"type": "array", "items": {"type": "number"}, "minItems": 12, "maxItems": 12},
    {"type": "array", "minItems": 14, "maxItems": 14, "items": {"type": "number"}, "prefixItems": [{"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"}, {"type": "number"},
        {"type": "number", "exclusiveMinimum": -1.5707963267948966, "exclusiveMaximum": 1.5707963267948966},
        {"type": "number", "exclusiveMinimum": -1.5707963267948966, "exclusiveMaximum": 1.5707963267948966}]}]}"#;

use Rule::*;

/// Every bound the document states beyond types (see the module docs).
pub const BOUNDS: &[Bound] = &[
    // poses: fixed-size arrays
    b("PoseIn", "position", Items(3, 3)),
    b("PoseIn", "quaternion", Items(4, 4)),
    b("PoseIn", "euler_zyz", Items(3, 3)),
    b("PoseIn", "matrix", Items(4, 4)),
    b("PoseIn", "matrix/[]", Items(4, 4)),
    b("PoseIn", "position/[]", Min(-MAX_TRANSLATION_MM)),
    b("PoseIn", "position/[]", Max(MAX_TRANSLATION_MM)),
    // every entry: the rotation's are within ±1, the last row 0 0 0 1
    b("PoseIn", "matrix/[]/[]", Min(-MAX_TRANSLATION_MM)),
    b("PoseIn", "matrix/[]/[]", Max(MAX_TRANSLATION_MM)),
    b(
        "PoseIn",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "required": ["position"], "properties": {"position": {"type": "array"}}}, {"type": "object", "required": ["matrix"], "properties": {"matrix": {"type": "array"}}}]}"#,
        ),
    ),
    // robots
    b("RobotModel", "name", Length(1, session::MAX_NAME)),
    b("RobotModel", "name", NonBlank),
    b("RobotModel", "joints", Items(1, MAX_JOINTS)),
    b("JointDto", "limits", Items(2, 2)),
    // kinematics
    b(
        "ForwardRequest",
        "joints",
        Items(1, app::kinematics::MAX_FORWARD),
    ),
    b("ForwardRequest", "joints/[]", Items(1, MAX_JOINTS)),
    b("InverseRequest", "seed", Items(1, MAX_JOINTS)),
    b("InverseRequest", "max_iterations", Min(1.0)),
    b(
        "InverseRequest",
        "max_iterations",
        Max(app::kinematics::MAX_IK_ITERATIONS as f64),
    ),
    // cameras
    b("ThesisCamera", "focal_length", ExclusiveMin(0.0)),
    b("ThesisCamera", "scale", Items(2, 2)),
    b("ThesisCamera", "scale/[]", ExclusiveMin(0.0)),
    b("ThesisCamera", "principal_point", Items(2, 2)),
    b("ThesisCamera", "image_size", Items(2, 2)),
    b("ThesisCamera", "image_size/[]", ExclusiveMin(0.0)),
    b("PinholeCamera", "matrix", Items(3, 3)),
    b("PinholeCamera", "matrix/[]", Items(3, 3)),
    b("PinholeCamera", "matrix", Also(CAMERA_MATRIX)),
    b("PinholeCamera", "distortion", Also(PINHOLE_DISTORTION)),
    b("PinholeCamera", "image_size", Items(2, 2)),
    b("PinholeCamera", "image_size/[]", ExclusiveMin(0.0)),
    b("FisheyeCamera", "matrix", Items(3, 3)),
    b("FisheyeCamera", "matrix/[]", Items(3, 3)),
    b("FisheyeCamera", "matrix", Also(CAMERA_MATRIX)),
    b("FisheyeCamera", "distortion", Items(4, 4)),
    b("FisheyeCamera", "image_size", Items(2, 2)),
    b("FisheyeCamera", "image_size/[]", ExclusiveMin(0.0)),
    b("PortDto", "normal", Items(3, 3)),
    b(
        "PortDto",
        "normal",
        Also(
            r#"{"type": ["array", "null"], "items": {"type": "number"}, "prefixItems": [{"type": "number"}, {"type": "number"}, {"type": "number", "exclusiveMinimum": 0}]}"#,
        ),
    ),
    b("PortDto", "distance", ExclusiveMin(0.0)),
    b("PortDto", "thickness", Min(0.0)),
    b("RefractiveIndexDto", "inside", ExclusiveMin(0.0)),
    b("RefractiveIndexDto", "glass", ExclusiveMin(0.0)),
    b("RefractiveIndexDto", "outside", ExclusiveMin(0.0)),
    b(
        "ProjectRequest",
        "points",
        Items(1, app::cameras::MAX_POINTS),
    ),
    b("ProjectRequest", "points/[]", Items(3, 3)),
    b(
        "ProjectRequest",
        "points/[]/[]",
        Min(-session::MAX_COORDINATE_MM),
    ),
    b(
        "ProjectRequest",
        "points/[]/[]",
        Max(session::MAX_COORDINATE_MM),
    ),
    b(
        "UnprojectRequest",
        "image",
        Items(1, app::cameras::MAX_POINTS),
    ),
    b("UnprojectRequest", "image/[]", Items(2, 2)),
    // trajectories
    b("CubicTrajectory", "waypoints", MinItems(2)),
    b("CubicTrajectory", "waypoints/[]", MinItems(1)),
    b("CubicTrajectory", "dt", ExclusiveMin(0.0)),
    b("CubicTrajectory", "times", MinItems(2)),
    b("CubicTrajectory", "velocities", MinItems(2)),
    b("QuinticTrajectory", "waypoints", MinItems(2)),
    b("QuinticTrajectory", "waypoints/[]", MinItems(1)),
    b("QuinticTrajectory", "dt", ExclusiveMin(0.0)),
    b("QuinticTrajectory", "times", MinItems(2)),
    b("QuinticTrajectory", "velocities", MinItems(2)),
    b("QuinticTrajectory", "accelerations", MinItems(2)),
    b("TrapezoidalTrajectory", "waypoints", MinItems(2)),
    b("TrapezoidalTrajectory", "waypoints/[]", MinItems(1)),
    b("TrapezoidalTrajectory", "dt", ExclusiveMin(0.0)),
    b("TrapezoidalTrajectory", "max_velocity", MinItems(1)),
    b(
        "TrapezoidalTrajectory",
        "max_velocity/[]",
        ExclusiveMin(0.0),
    ),
    b("TrapezoidalTrajectory", "max_acceleration", MinItems(1)),
    b(
        "TrapezoidalTrajectory",
        "max_acceleration/[]",
        ExclusiveMin(0.0),
    ),
    b("SplineTrajectory", "waypoints", MinItems(2)),
    b("SplineTrajectory", "waypoints/[]", MinItems(1)),
    b("SplineTrajectory", "dt", ExclusiveMin(0.0)),
    b("SplineTrajectory", "times", MinItems(2)),
    b("SplineTrajectory", "velocities", Items(2, 2)),
    b("LinePath", "poses", Items(2, 2)),
    b("LinePath", "duration", ExclusiveMin(0.0)),
    b("LinePath", "dt", ExclusiveMin(0.0)),
    b("ArcPath", "poses", Items(2, 2)),
    b("ArcPath", "via", Items(3, 3)),
    b("ArcPath", "duration", ExclusiveMin(0.0)),
    b("ArcPath", "dt", ExclusiveMin(0.0)),
    // sessions
    b("CreateSession", "label", Length(0, session::MAX_NAME)),
    b(
        "CreateSession",
        "grid",
        Items(1, app::sessions::MAX_GRID_POINTS),
    ),
    b("CreateSession", "grid/[]", Items(3, 3)),
    b(
        "CreateSession",
        "grid/[]/[]",
        Min(-session::MAX_COORDINATE_MM),
    ),
    b(
        "CreateSession",
        "grid/[]/[]",
        Max(session::MAX_COORDINATE_MM),
    ),
    b("CreateSession", "", AlsoMade(members_each_method_needs)),
    b("CreateSession", "refine", Items(1, super::dto::MAX_REFINE)),
    b(
        "CreateSession",
        "cameras",
        Items(1, super::dto::MAX_CAMERAS),
    ),
    // `camera` or `cameras`, not both
    b(
        "CreateSession",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "properties": {"camera": {"type": "null"}}}, {"type": "object", "properties": {"cameras": {"type": "null"}}}]}"#,
        ),
    ),
    b("CreateSession", "marker", Items(3, 3)),
    b(
        "CreateSession",
        "marker/[]",
        Min(-session::MAX_COORDINATE_MM),
    ),
    b(
        "CreateSession",
        "marker/[]",
        Max(session::MAX_COORDINATE_MM),
    ),
    b(
        "CreateSession",
        "refine/[]",
        Length(1, super::dto::MAX_REFINE_NAME),
    ),
    b("AcceptanceDto", "max_residual_rms", ExclusiveMin(0.0)),
    b("AcceptanceDto", "max_position_std", ExclusiveMin(0.0)),
    b("AcceptanceDto", "max_rotation_std", ExclusiveMin(0.0)),
    b("AcceptanceDto", "max_condition_number", Min(1.0)),
    b("AcceptanceDto", "min_points", Min(1.0)),
    b(
        "AcceptanceDto",
        "min_points",
        Max(super::dto::trust::MAX_MIN_POINTS as f64),
    ),
    b("AcceptanceDto", "min_model_p", ExclusiveMin(0.0)),
    b("AcceptanceDto", "min_model_p", ExclusiveMax(1.0)),
    // measurements
    b(
        "MeasurementBatch",
        "samples",
        Items(1, app::sessions::MAX_BATCH_SAMPLES),
    ),
    // `joints`, `position`, `tool_pose` or some of them (joints and
    // position: kinematic sessions; tool_pose: camera-calibration
    // sessions; which a session takes is its method's, a data-dependent
    // refusal)
    b(
        "SampleDto",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "required": ["joints"], "properties": {"joints": {"type": "array"}}}, {"type": "object", "required": ["position"], "properties": {"position": {"type": "array"}}}, {"type": "object", "required": ["tool_pose"], "properties": {"tool_pose": {"type": "object"}}}]}"#,
        ),
    ),
    b("SampleDto", "camera", Min(0.0)),
    b(
        "SampleDto",
        "camera",
        Max((super::dto::MAX_CAMERAS - 1) as f64),
    ),
    b(
        "SampleDto",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "properties": {"depth": {"type": "null"}}}, {"type": "object", "required": ["image"], "properties": {"image": {"type": "array"}}}]}"#,
        ),
    ),
    b("SampleDto", "joints", Items(1, MAX_JOINTS)),
    b("SampleDto", "position", Items(3, 3)),
    b("SampleDto", "position/[]", Min(-session::MAX_COORDINATE_MM)),
    b("SampleDto", "position/[]", Max(session::MAX_COORDINATE_MM)),
    b("SampleDto", "image", Items(2, 2)),
    b("SampleDto", "depth", ExclusiveMin(0.0)),
    // estimates
    b("EstimateRequest", "step", ExclusiveMin(0.0)),
    b("EstimateRequest", "step", Max(1.0)),
    b("EstimateRequest", "max_iterations", Min(1.0)),
    b(
        "EstimateRequest",
        "max_iterations",
        Max(opt::MAX_ITERATIONS as f64),
    ),
    b("EstimateRequest", "tolerance", ExclusiveMin(0.0)),
    b("EstimateRequest", "outlier_threshold", ExclusiveMin(0.0)),
    b("EstimateRequest", "exclude", Unique),
    b("EstimateRequest", "validation", Unique),
    b(
        "EstimateRequest",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "properties": {"outlier_threshold": {"type": "null"}}}, {"type": "object", "required": ["estimator"], "properties": {"estimator": {"type": "string", "enum": ["robust"]}}}]}"#,
        ),
    ),
    b(
        "EstimateRequest",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "properties": {"estimator": {"type": ["string", "null"], "enum": ["least-squares", "robust", null]}}}, {"type": "object", "required": ["noise"], "properties": {"noise": {"type": "object"}}}]}"#,
        ),
    ),
    b("NoiseDto", "position_sigma", ExclusiveMin(0.0)),
    b("NoiseDto", "image_sigma", ExclusiveMin(0.0)),
    b("Sigmas", "#0", Min(0.0)),
    b("Sigmas", "#1", Items(1, MAX_JOINTS)),
    b("Sigmas", "#1/[]", Min(0.0)),
    b("VelocityParamsDto", "horizon", ExclusiveMin(0.0)),
    b("VelocityParamsDto", "steps", Min(1.0)),
    b(
        "VelocityParamsDto",
        "steps",
        Max(opt::VELOCITY_MAX_STEPS as f64),
    ),
    b("VelocityParamsDto", "alpha", ExclusiveMin(0.0)),
    b("VelocityParamsDto", "alpha", Max(1.0)),
    b("VelocityParamsDto", "tolerance", ExclusiveMin(0.0)),
    b("VelocityParamsDto", "max_iterations", Min(1.0)),
    b(
        "VelocityParamsDto",
        "max_iterations",
        Max(opt::VELOCITY_MAX_ITERATIONS as f64),
    ),
    // replans
    b("PlannedTrajectory", "dt", ExclusiveMin(0.0)),
    b("PlannedTrajectory", "dt", Max(replan::MAX_DT)),
    b("PlannedTrajectory", "joints", Items(1, replan::MAX_SAMPLES)),
    b("PlannedTrajectory", "joints/[]", Items(1, MAX_JOINTS)),
    b("PlannedTrajectory", "poses", Items(1, replan::MAX_SAMPLES)),
    b(
        "PlannedTrajectory",
        "",
        Also(
            r#"{"oneOf": [{"type": "object", "required": ["joints"], "properties": {"joints": {"type": "array"}}}, {"type": "object", "required": ["poses"], "properties": {"poses": {"type": "array"}}}]}"#,
        ),
    ),
    b(
        "ReplanRequest",
        "",
        Also(
            r#"{"anyOf": [{"type": "object", "properties": {"trajectory": {"type": "object", "properties": {"poses": {"type": "null"}}}}}, {"type": "object", "required": ["seed"], "properties": {"seed": {"type": "array"}}}]}"#,
        ),
    ),
    b("ReplanRequest", "gain", Min(0.0)),
    b("ReplanRequest", "seed", Items(1, MAX_JOINTS)),
    // advice
    b(
        "PointAdviceRequest",
        "candidates",
        Items(1, app::advice::MAX_CANDIDATES),
    ),
    b("PointAdviceRequest", "candidates/[]", Items(3, 3)),
    b(
        "PointAdviceRequest",
        "candidates/[]/[]",
        Min(-session::MAX_COORDINATE_MM),
    ),
    b(
        "PointAdviceRequest",
        "candidates/[]/[]",
        Max(session::MAX_COORDINATE_MM),
    ),
    b("PointAdviceRequest", "count", Min(1.0)),
    b(
        "JointAdviceRequest",
        "candidates",
        Items(1, app::advice::MAX_CANDIDATES),
    ),
    b("JointAdviceRequest", "candidates/[]", Items(1, MAX_JOINTS)),
    b(
        "JointAdviceRequest",
        "candidates/[]/[]",
        Min(-session::MAX_COORDINATE_MM),
    ),
    b(
        "JointAdviceRequest",
        "candidates/[]/[]",
        Max(session::MAX_COORDINATE_MM),
    ),
    b("JointAdviceRequest", "count", Min(1.0)),
    // parameters
    b("param:sessions_list:limit", "", Min(1.0)),
    b(
        "param:sessions_list:limit",
        "",
        Max(app::sessions::MAX_LIST as f64),
    ),
    b("param:list_estimates:limit", "", Min(1.0)),
    b(
        "param:list_estimates:limit",
        "",
        Max(app::sessions::MAX_LIST as f64),
    ),
    // cells
    b("CreateCell", "name", Length(1, session::MAX_NAME)),
    b("CreateCell", "name", NonBlank),
    b("CreateToken", "label", Length(0, session::MAX_NAME)),
];

/// `CreateSession`: the members each method needs at creation
/// ([`crate::session::MethodModule::needs`]) and those only some methods
/// take ([`crate::session::MethodModule::takes`]: absent or null for the
/// others), `anyOf` one object per method.
fn members_each_method_needs() -> String {
    let optional: Vec<&str> = {
        let mut all: Vec<&str> = session::Method::ALL
            .iter()
            .flat_map(|m| m.module().takes().iter().copied())
            .collect();
        all.sort_unstable();
        all.dedup();
        all
    };
    let each: Vec<serde_json::Value> = session::Method::ALL
        .iter()
        .map(|m| {
            let needs = m.module().needs();
            let mut properties = serde_json::Map::new();
            properties.insert(
                "method".into(),
                serde_json::json!({"type": "string", "enum": [m.as_str()]}),
            );
            let mut required = Vec::new();
            let mut alternatives = Vec::new();
            for (member, schema) in needs {
                let schema: serde_json::Value =
                    serde_json::from_str(schema).unwrap_or(serde_json::json!({"type": "object"}));
                // `one|list`: the member, or a list of them under the other name
                if let Some((one, list)) = member.split_once('|') {
                    alternatives.push(serde_json::json!({"anyOf": [
                        {"type": "object", "required": [one], "properties": {one: schema}},
                        {"type": "object", "required": [list], "properties": {list: {"type": "array", "items": schema}}}]}));
                    continue;
                }
                properties.insert((*member).into(), schema);
                required.push(*member);
            }
            for o in &optional {
                if !m.module().takes().contains(o) {
                    properties.insert((*o).into(), serde_json::json!({"type": "null"}));
                }
            }
            let mut object = serde_json::json!({"type": "object", "properties": properties});
            if !required.is_empty() {
                object["required"] = serde_json::json!(required);
            }
            if alternatives.is_empty() {
                object
            } else {
                // beside the object, not in it: utoipa's model of an object
                // schema has no `allOf`, and would drop it
                let mut all = vec![object];
                all.extend(alternatives);
                serde_json::json!({ "allOf": all })
            }
        })
        .collect();
    serde_json::json!({ "anyOf": each }).to_string()
}

/// Writes every bound of [`BOUNDS`] into `doc`; the rows whose schema or
/// member is not in the document, as `schema/path`.
pub fn apply(doc: &mut OpenApi) -> Vec<String> {
    let mut missing = Vec::new();
    let Some(components) = doc.components.as_mut() else {
        return BOUNDS.iter().map(|b| b.schema.to_string()).collect();
    };
    for bound in BOUNDS {
        let target = match bound.schema.strip_prefix("param:") {
            Some(param) => parameter(&mut doc.paths, param).and_then(|s| walk(s, bound.path)),
            None => components
                .schemas
                .get_mut(bound.schema)
                .and_then(|s| walk(s, bound.path)),
        };
        let landed = match target {
            Some(schema) => set(schema, bound.rule),
            None => false,
        };
        if !landed {
            missing.push(format!("{}/{}", bound.schema, bound.path));
        }
    }
    missing
}

/// The schema of the parameter `NAME` of the operation `OPERATION`
/// (`OPERATION:NAME`).
fn parameter<'a>(
    paths: &'a mut utoipa::openapi::Paths,
    which: &str,
) -> Option<&'a mut RefOr<Schema>> {
    let (operation, name) = which.split_once(':')?;
    for item in paths.paths.values_mut() {
        for op in [
            item.get.as_mut(),
            item.put.as_mut(),
            item.post.as_mut(),
            item.delete.as_mut(),
            item.patch.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            if op.operation_id.as_deref() != Some(operation) {
                continue;
            }
            let p = op
                .parameters
                .as_mut()?
                .iter_mut()
                .find(|p| p.name == name)?;
            return p.schema.as_mut();
        }
    }
    None
}

/// The schema at `path` under `schema` (inline schemas only: a member that
/// is a `$ref` is bounded at its own component).
fn walk<'a>(schema: &'a mut RefOr<Schema>, path: &str) -> Option<&'a mut Schema> {
    let RefOr::T(s) = schema else {
        return None;
    };
    let mut s: &mut Schema = s;
    if path.is_empty() {
        return Some(s);
    }
    for segment in path.split('/') {
        s = step(s, segment)?;
    }
    Some(s)
}

fn step<'a>(s: &'a mut Schema, segment: &str) -> Option<&'a mut Schema> {
    match (s, segment) {
        // an object wrapped by [`Rule::ExactlyOne`]: its first part
        (Schema::AllOf(all), name) => match all.items.first_mut()? {
            RefOr::T(t) => step(t, name),
            RefOr::Ref(_) => None,
        },
        (Schema::Array(a), "[]") => match &mut a.items {
            ArrayItems::RefOrSchema(items) => match items.as_mut() {
                RefOr::T(t) => Some(t),
                RefOr::Ref(_) => None,
            },
            ArrayItems::False => None,
        },
        (Schema::Object(o), name) => match o.properties.get_mut(name)? {
            RefOr::T(t) => Some(t),
            RefOr::Ref(_) => None,
        },
        // an untagged enum's variants, in order (`Sigmas/#1`)
        (Schema::OneOf(one), index) => {
            let i: usize = index.strip_prefix('#')?.parse().ok()?;
            match one.items.get_mut(i)? {
                RefOr::T(t) => Some(t),
                RefOr::Ref(_) => None,
            }
        }
        _ => None,
    }
}

fn set(s: &mut Schema, rule: Rule) -> bool {
    // whole numbers are written as integers (`1`, not `1.0`)
    let number = |v: f64| {
        Some(if v.fract() == 0.0 && v.abs() < 9.0e15 {
            utoipa::Number::Int(v as isize)
        } else {
            utoipa::Number::Float(v)
        })
    };
    match (s, rule) {
        (Schema::Array(a), Items(min, max)) => {
            a.min_items = Some(min);
            a.max_items = Some(max);
        }
        (Schema::Array(a), MinItems(min)) => a.min_items = Some(min),
        (Schema::Array(a), Unique) => a.unique_items = true,
        (Schema::Object(o), Length(min, max)) => {
            o.min_length = (min > 0).then_some(min);
            o.max_length = Some(max);
        }
        (Schema::Object(o), NonBlank) => o.pattern = Some(NON_BLANK.to_string()),
        (Schema::Object(o), Min(v)) => o.minimum = number(v),
        (Schema::Object(o), ExclusiveMin(v)) => o.exclusive_minimum = number(v),
        (Schema::Object(o), Max(v)) => o.maximum = number(v),
        (Schema::Object(o), ExclusiveMax(v)) => o.exclusive_maximum = number(v),
        (Schema::Object(o), Pattern(p)) => o.pattern = Some(p.to_string()),
        (s, AlsoMade(make)) => return also(s, &make()),
        (s, Also(json)) => return also(s, json),
        _ => return false,
    }
    true
}

/// Adds `json` (a schema) to the `allOf` of `s`, making one of `s`.
fn also(s: &mut Schema, json: &str) -> bool {
    let Ok(extra) = serde_json::from_str::<Schema>(json) else {
        return false;
    };
    if !matches!(s, Schema::AllOf(_)) {
        let object = std::mem::replace(s, Schema::Object(Default::default()));
        *s = Schema::AllOf(
            utoipa::openapi::schema::AllOfBuilder::new()
                .item(object)
                .build(),
        );
    }
    let Schema::AllOf(all) = s else {
        return false;
    };
    all.items.push(RefOr::T(extra));
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bound_lands_in_the_document() {
        let mut doc = <super::super::openapi::ApiDoc as utoipa::OpenApi>::openapi();
        super::super::openapi_extra::complete(&mut doc);
        let missing = apply(&mut doc);
        assert!(missing.is_empty(), "bounds not found: {missing:?}");
    }

    /// An `Also` schema reaches the document as written: utoipa's `Schema`
    /// is untagged, and an array without `items` would be read as an
    /// object, silently dropping `prefixItems` (which it once did).
    #[test]
    fn every_also_schema_survives_utoipas_model() {
        for bound in BOUNDS {
            let json = match bound.rule {
                Also(json) => json.to_string(),
                AlsoMade(f) => f(),
                _ => continue,
            };
            let written: serde_json::Value = serde_json::from_str(&json).unwrap();
            let schema: Schema = serde_json::from_str(&json).unwrap();
            let read = serde_json::to_value(&schema).unwrap();
            assert_eq!(read, written, "{}.{}", bound.schema, bound.path);
        }
    }

    #[test]
    fn the_non_blank_pattern_is_rusts_white_space() {
        // every char Rust calls white space is excluded by the pattern, and
        // nothing else in the Basic Multilingual Plane's first 0x3100
        let excluded: Vec<char> = (0u32..0x3100)
            .filter_map(char::from_u32)
            .filter(|c| c.is_whitespace())
            .collect();
        let listed = [
            '\t', '\n', '\u{b}', '\u{c}', '\r', ' ', '\u{85}', '\u{a0}', '\u{1680}', '\u{2000}',
            '\u{2001}', '\u{2002}', '\u{2003}', '\u{2004}', '\u{2005}', '\u{2006}', '\u{2007}',
            '\u{2008}', '\u{2009}', '\u{200a}', '\u{2028}', '\u{2029}', '\u{202f}', '\u{205f}',
            '\u{3000}',
        ];
        assert_eq!(excluded, listed);
        for c in listed {
            let escaped = format!("\\u{:04x}", c as u32);
            let named = match c {
                '\t' => "\\t",
                '\n' => "\\n",
                '\u{c}' => "\\f",
                '\r' => "\\r",
                ' ' => " ",
                _ => "",
            };
            let range = ('\u{2000}'..='\u{200a}').contains(&c);
            assert!(
                NON_BLANK.contains(&escaped)
                    || (!named.is_empty() && NON_BLANK.contains(named))
                    || range,
                "{c:?}"
            );
        }
    }
}
