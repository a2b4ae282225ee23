//! The 422s a schema-valid request may still get: what no JSON Schema can
//! state, because it depends on data the schema does not see (the
//! session's robot and method, its samples, what the server already holds)
//! or on a relation between numbers (an order, a length set by another
//! member, the geometry of points). Every other bound is in the document
//! ([`super::bounds`]).
//!
//! Each row becomes an example of its operations' 422 answer in the OpenAPI
//! document, and the list of them in the answer's
//! `x-recal-data-dependent` (the problem's `code`, a pattern of its
//! `field` and of its `detail`, and the reason); the strict Schemathesis
//! run reads that list from the served document and drops exactly those
//! refusals (`scripts/schemathesis_hooks.py`). `docs/API.md` lists them too
//! (a test checks every reason is there).

/// One kind of refusal no schema can state.
#[derive(Debug, Clone, Copy)]
pub struct Refusal {
    /// Name of the example.
    pub name: &'static str,
    /// The operations (ids) that can answer it.
    pub operations: &'static [&'static str],
    /// The problem's `code`.
    pub code: &'static str,
    /// A regular expression the problem's `field` matches in full (`""`
    /// when the problem names no field).
    pub field: &'static str,
    /// A regular expression found in the problem's `detail`.
    pub detail: &'static str,
    /// Why no schema can state it.
    pub why: &'static str,
    /// An example answer's `field` and `detail`.
    pub example: (Option<&'static str>, &'static str),
}

const POSES: &[&str] = &[
    "robots_create",
    "project",
    "unproject",
    "forward",
    "inverse",
    "sessions_create",
    "estimate",
    "replan_session",
    "cartesian_path",
    "measurements",
];
const MODELS: &[&str] = &["robots_create", "forward", "inverse", "sessions_create"];

/// Every refusal no schema can state.
pub const REFUSALS: &[Refusal] = &[
    Refusal {
        name: "joint-vector-length",
        operations: &["forward", "inverse", "measurements", "replan_session", "estimate", "advise"],
        code: "invalid_input",
        field: r"joints\[\d+\]|seed|samples\[\d+\]\.joints|trajectory\.joints\[\d+\]|noise\.joints_sigma|candidates\[\d+\]",
        detail: r"has \d+ values, the robot has \d+ joints",
        why: "a joint vector (or one noise value per joint) has one value per joint of the robot the request names or the session has",
        example: (Some("joints[0]"), "joints[0]: has 5 values, the robot has 6 joints"),
    },
    Refusal {
        name: "zero-quaternion",
        operations: POSES,
        code: "invalid_input",
        field: r"(.+\.)?quaternion",
        detail: r"has zero norm",
        why: "a quaternion of zero norm is no rotation",
        example: (Some("pose.quaternion"), "pose.quaternion: has zero norm"),
    },
    Refusal {
        name: "not-a-rotation",
        operations: POSES,
        code: "invalid_input",
        field: r"(.+\.)?(matrix|quaternion|euler_zyz|position)",
        detail: r"is not a rotation|disagrees|last row",
        why: "a 4x4 matrix that is not a rigid transform, or a pose given in two forms that disagree",
        example: (Some("pose.euler_zyz"), "pose.euler_zyz: disagrees with `quaternion` by more than 1e-6"),
    },
    Refusal {
        name: "joint-limits-order",
        operations: MODELS,
        code: "invalid_input",
        field: r"(.+\.)?joints\[\d+\]\.limits",
        detail: r"lower limit must be below the upper limit",
        why: "a joint's lower limit is below its upper one: an order between two numbers",
        example: (Some("joints[2].limits"), "joints[2].limits: lower limit must be below the upper limit"),
    },
    Refusal {
        name: "session-method",
        operations: &["advise", "measurements", "estimate"],
        code: "invalid_input",
        field: r"candidates(\[\d+\])?|samples\[\d+\](\.(image|joints|position|point|tool_pose|depth))?|frame|camera_estimator|velocity|validation|estimator|solver|initial|exclude|noise\.(joints_sigma|image_sigma|position_sigma)",
        detail: r"advice is for sessions of method|only taken by sessions of method|only .* sessions take it|sessions have no weighted estimator|the robust estimator is for|has no closed form|give either .joints. or .(position|tool_pose)., not both|kinematic samples need .joints.|tcp samples are touches|take samples in frame .original.|all touch one point|fit by their own least squares|is a start for T_bb1|sessions take the (instrument's|touch|image) noise|share one label|a candidate of an internal session is|camera-calibration samples (need|give|take)|with several cameras|a sample needs .joints. \(encoder readings\) or .position.",
        why: "what a session's method takes (image points, positions with or without joint readings, the frame, advice and its candidates, a method's own options and estimators), and the session's method is not in the request",
        example: (Some("velocity"), "velocity: only velocity sessions take it"),
    },
    Refusal {
        name: "unknown-point",
        operations: &["estimate"],
        code: "invalid_input",
        field: r"(exclude|validation)\[\d+\]",
        detail: r"not among the session's (usable points|samples)|is also excluded",
        why: "the points excluded or held out for validation must be among the session's, and none both",
        example: (Some("exclude[0]"), "exclude[0]: point 41 is not among the session's usable points"),
    },
    Refusal {
        name: "point-out-of-reach",
        operations: &["measurements"],
        code: "invalid_input",
        field: r"samples\[\d+\]\.(joints|tool_pose)",
        detail: r"puts the point .* from the origin",
        why: "the point joint readings put the tool at, through the session's robot, or a sample's tool_pose, is beyond 1e9 mm",
        example: (Some("samples[0].joints"), "samples[0].joints: puts the point 2.000e9 mm from the origin; coordinates are limited to 1e9 mm"),
    },
    Refusal {
        name: "idempotency-conflict",
        operations: &["measurements"],
        code: "idempotency_conflict",
        field: "",
        detail: r"already used with a different body",
        why: "the Idempotency-Key was used before with another body: what the server holds, not the request",
        example: (None, "Idempotency-Key \"batch-0001\" was already used with a different body"),
    },
    Refusal {
        name: "degenerate-points",
        operations: &["estimate", "advise"],
        code: "degenerate_points",
        field: "",
        detail: "",
        why: "the session's points do not determine the answer (too few, coincident, collinear)",
        example: (None, "degenerate points: the points are collinear (singular values 2.0e2, 1.1e-13 mm)"),
    },
    Refusal {
        name: "not-converged",
        operations: &["estimate"],
        code: "not_converged",
        field: "",
        detail: "",
        why: "an iteration on the session's data stopped before its tolerance",
        example: (None, "not converged after 100 iterations"),
    },
    Refusal {
        name: "singular",
        operations: &["estimate", "advise"],
        code: "singular",
        field: "",
        detail: "",
        why: "a linear system of the session's data is singular",
        example: (None, "singular: the normal matrix is singular"),
    },
    Refusal {
        name: "unreachable",
        operations: &["inverse", "replan_session"],
        code: "unreachable",
        field: r".*",
        detail: "",
        why: "a pose out of the robot's reach or limits",
        example: (Some("trajectory.joints[3]"), "unreachable: position error 1.9e2 mm, orientation error 1.7e0 rad"),
    },
    Refusal {
        name: "not-accepted",
        operations: &["replan_session"],
        code: "estimate_not_accepted",
        field: "",
        detail: "",
        why: "the estimate failed the session's acceptance criteria: what the server holds, not the request",
        example: (None, "estimate est_… was not accepted by the session's acceptance criteria (see its `rejections`); give \"force\": true to use it anyway"),
    },
    Refusal {
        name: "advice-count",
        operations: &["advise"],
        code: "invalid_input",
        field: r"count",
        detail: r"must be 1 to the number of candidates",
        why: "at most as many suggestions as candidates: a bound set by another member's length",
        example: (Some("count"), "count: must be 1 to the number of candidates (2)"),
    },
    Refusal {
        name: "row-lengths",
        operations: &["trajectory"],
        code: "invalid_input",
        field: r"(waypoints|velocities|accelerations)(\[\d+\])?|times|max_velocity|max_acceleration",
        detail: r"has \d+ (values|rows), (the waypoints have|expected)",
        why: "one value per joint in every row and one row per waypoint: lengths set by another member",
        example: (Some("waypoints[2]"), "waypoints[2]: has 3 values, the waypoints have 6 joints"),
    },
    Refusal {
        name: "increasing-times",
        operations: &["trajectory"],
        code: "invalid_input",
        field: r"times\[\d+\]",
        detail: r"strictly increasing",
        why: "waypoint times increase: an order between numbers",
        example: (Some("times[2]"), "times[2]: times must be strictly increasing"),
    },
    Refusal {
        name: "sample-cap",
        operations: &["trajectory", "cartesian_path"],
        code: "invalid_input",
        field: r"dt",
        detail: r"gives \d+ samples .* more than the cap",
        why: "the samples a duration and a step make are capped: a bound on their ratio",
        example: (Some("dt"), "dt: gives 1000001 samples over 10000.000000 s, more than the cap of 100000"),
    },
    Refusal {
        name: "profile-duration",
        operations: &["trajectory"],
        code: "invalid_input",
        field: r"max_velocity",
        detail: r"longer than any representable time",
        why: "the time a trapezoidal profile takes is its distance over its limits: a ratio of numbers that can overflow",
        example: (Some("max_velocity"), "max_velocity: with these limits the profile takes longer than any representable time (distance over the velocity and acceleration limits overflows)"),
    },
    Refusal {
        name: "noise-for-samples",
        operations: &["estimate"],
        code: "invalid_input",
        field: r"noise(\.\w+)?",
        detail: r"need the (joint|position|image) noise|needs the image noise|also needs the noise of the points",
        why: "a noise model must give the noise of every kind of sample the session holds (joint readings, positions, image points)",
        example: (Some("noise.position_sigma"), "noise.position_sigma: position samples need the position noise (mm) for the weighted estimator"),
    },
    Refusal {
        name: "port-normal",
        operations: &["project", "unproject", "sessions_create"],
        code: "invalid_input",
        field: r"(.+\.)?port\.normal",
        detail: r"must be a unit vector",
        why: "a port's normal is a unit vector: a relation between its three numbers",
        example: (Some("camera.port.normal"), "camera.port.normal: must be a unit vector (its norm is 1.200000000)"),
    },
    Refusal {
        name: "not-visible",
        operations: &["project", "unproject"],
        code: "not_visible",
        field: r"points\[\d+\]|image\[\d+\]",
        detail: "",
        why: "a point the camera cannot see: behind it, or not beyond its port's outer surface; an image point beyond the fold of the lens's distortion, where no ray in its field of view images (geometry of the point and the camera)",
        example: (Some("points[0]"), "points[0]: is not beyond the port's outer surface"),
    },
    Refusal {
        name: "image-outside",
        operations: &["unproject", "measurements"],
        code: "invalid_input",
        field: r"image\[\d+\]|samples\[\d+\]\.image",
        detail: r"is outside the image of",
        why: "an image point within the camera's image_size: a bound set by another member",
        example: (Some("image[1]"), "image[1]: [1300, 500] is outside the image of 1280 x 960 px"),
    },
    Refusal {
        name: "unproject-failed",
        operations: &["unproject"],
        code: "not_converged",
        field: "",
        detail: "",
        why: "an image point the lens's inverse does not reach (beyond where its distortion folds over)",
        example: (None, "not converged: the distortion's inverse did not converge at image[0]"),
    },
    Refusal {
        name: "camera-pose",
        operations: &["project", "unproject"],
        code: "invalid_input",
        field: r"cameras?(\[\d+\])?\.pose",
        detail: r"is required",
        why: "a camera's pose in E_b is required to project or unproject; only a calibration that refines the pose may leave it out (one camera schema serves every operation: a stricter copy merged into a request is what client generators cannot read)",
        example: (Some("camera.pose"), "camera.pose: is required"),
    },
    Refusal {
        name: "camera-overflow",
        operations: &["project", "unproject"],
        code: "invalid_input",
        field: r"(points|image)\[\d+\]",
        detail: r"overflows double precision",
        why: "a camera of extreme numbers (a scale near 1e-320 px/mm, a focal length near 1e300 mm) whose image or ray leaves double precision: a relation between the camera's numbers and the point",
        example: (Some("image[1]"), "image[1]: overflows double precision with this camera's numbers (no finite answer)"),
    },
    Refusal {
        name: "refine-name",
        operations: &["sessions_create"],
        code: "invalid_input",
        field: r"refine\[\d+\]",
        detail: "",
        why: "a `refine` entry names a parameter of the robot the request names or refers to: a joint index within its joints, `d` on a revolute and `theta` on a prismatic joint, `beta` only where its model gives one",
        example: (Some("refine[1]"), "refine[1]: unknown parameter `joints[7].a`: the robot has 6 joints"),
    },
    Refusal {
        name: "not-a-transform",
        operations: &["replan_session", "export_estimate"],
        code: "not_a_transform",
        field: "",
        detail: "",
        why: "the estimate calibrates the robot, its tool or its cameras (methods kinematic, tcp and camera-calibration), so it has no T_bb1 to replan with or export: the session's method, not the request",
        example: (None, "estimate est_… is a calibration (method `kinematic`: of the robot, its tool or its cameras), not a T_bb1: replanning needs an estimate of a session of method internal, camera or velocity"),
    },
    Refusal {
        name: "camera-index",
        operations: &["measurements"],
        code: "invalid_input",
        field: r"samples\[\d+\]\.camera",
        detail: r"is out of range|this session has none|has no image point",
        why: "a sample's `camera` is an index into the session's cameras, and names the camera that saw its `image`",
        example: (Some("samples[0].camera"), "samples[0].camera: camera 2 is out of range: the session has 2 cameras (indices 0 to 1)"),
    },
    Refusal {
        name: "camera-pose-refined",
        operations: &["sessions_create"],
        code: "invalid_input",
        field: r"(camera|cameras\[\d+\])\.pose|refine\[\d+\]",
        detail: r"is required unless .refine. includes|is required for sessions of method .[a-z-]+.|refines a camera's flat port|refines the coefficients a camera's lens gives|is not a camera-calibration refinement",
        why: "a camera may leave its pose out only in a camera-calibration session whose `refine` includes \"pose\", and `refine` names what the session's cameras have (a port, distortion coefficients): relations between members and the method",
        example: (Some("camera.pose"), "camera.pose: is required unless `refine` includes \"pose\" (then it is started from the samples by PnP and refined)"),
    },
    Refusal {
        name: "refine-for-cameras",
        operations: &["estimate"],
        code: "invalid_input",
        field: r"refine|(camera|cameras\[\d+\])(\..+)?",
        detail: "",
        why: "what a camera calibration can refine depends on the session's cameras and lenses",
        example: (Some("refine"), "refine: names nothing that these cameras have to estimate"),
    },
    Refusal {
        name: "arc-geometry",
        operations: &["cartesian_path"],
        code: "invalid_input",
        field: r"via",
        detail: r"distinct|collinear|on the line",
        why: "an arc needs three distinct points off one line",
        example: (Some("via"), "via: start, via and end of an arc must be distinct points"),
    },
];

/// The example answer of a refusal (a problem document).
pub fn example(r: &Refusal) -> serde_json::Value {
    let row = super::error::error_row(r.code);
    let mut v = serde_json::json!({
        "type": format!("urn:recal:problem:{}", r.code),
        "title": row.title,
        "status": row.status,
        "detail": r.example.1,
        "code": r.code,
    });
    if let Some(field) = r.example.0 {
        v["field"] = field.into();
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_refusal_is_a_422_of_the_error_table_and_listed_in_api_md() {
        let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/API.md"))
            .expect("docs/API.md");
        for r in REFUSALS {
            assert_eq!(
                super::super::error::error_row(r.code).status,
                422,
                "{}",
                r.name
            );
            assert!(
                doc.contains(r.why),
                "docs/API.md does not give the reason of {}: {}",
                r.name,
                r.why
            );
            assert!(
                doc.contains(&format!("`{}`", r.name)),
                "docs/API.md does not name {}",
                r.name
            );
        }
    }

    #[test]
    fn every_refusal_names_operations_of_the_document() {
        let doc: serde_json::Value =
            serde_json::from_str(&super::super::openapi::document_json()).unwrap();
        let mut ids = Vec::new();
        for item in doc["paths"].as_object().unwrap().values() {
            for op in item.as_object().unwrap().values() {
                if let Some(id) = op.get("operationId").and_then(|v| v.as_str()) {
                    ids.push(id.to_string());
                }
            }
        }
        for r in REFUSALS {
            for op in r.operations {
                assert!(ids.iter().any(|i| i == op), "{}: no operation {op}", r.name);
            }
        }
        // and each is an example of each of its operations' 422 answer
        let mut found = 0;
        for item in doc["paths"].as_object().unwrap().values() {
            for op in item.as_object().unwrap().values() {
                let Some(id) = op.get("operationId").and_then(|v| v.as_str()) else {
                    continue;
                };
                let content = &op["responses"]["422"]["content"]["application/problem+json"];
                for r in REFUSALS.iter().filter(|r| r.operations.contains(&id)) {
                    assert_eq!(
                        content["examples"][r.name]["value"]["code"], r.code,
                        "{id} {}",
                        r.name
                    );
                    let listed = content[super::super::openapi_extra::REFUSALS_EXTENSION]
                        .as_array()
                        .unwrap_or_else(|| panic!("{id}: no list of refusals"));
                    assert!(
                        listed.iter().any(|l| l["name"] == r.name),
                        "{id} {}",
                        r.name
                    );
                    found += 1;
                }
            }
        }
        let want: usize = REFUSALS.iter().map(|r| r.operations.len()).sum();
        assert_eq!(found, want);
    }
}
