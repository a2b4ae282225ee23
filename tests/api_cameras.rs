//! `POST /v1/cameras/project` and `/unproject` over HTTP against vectors
//! made with independent libraries (tests/data/camera/make_vectors.py):
//! OpenCV's `projectPoints` (pinhole, 0 to 14 coefficients) and
//! `fisheye.projectPoints`, and an independent numpy ray trace of flat
//! ports; and the refusals of bad cameras and points, each naming its
//! field. Units: mm, px.

mod common;

use common::*;
use serde_json::{json, Value};

fn vectors(name: &str) -> Value {
    let path = format!(
        "{}/tests/data/camera/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    );
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

/// The cases of a vector file the API can state (the thesis' model has no
/// port in the API; the core's own tests cover it).
fn cases(file: &str) -> Vec<Value> {
    vectors(file)["cases"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| {
            c.get("lens")
                .map_or(true, |l| l["model"] != json!("thesis"))
        })
        .cloned()
        .collect()
}

/// The camera object of a vector case.
fn camera_of(case: &Value, model: &str) -> Value {
    let mut c = json!({"model": model, "matrix": case["matrix"], "distortion": case["distortion"], "pose": case["pose"]});
    if let Some(lens) = case.get("lens") {
        c["model"] = lens["model"].clone();
        c["matrix"] = lens["matrix"].clone();
        c["distortion"] = lens["distortion"].clone();
    }
    if let Some(port) = case.get("port") {
        let mut p = port.clone();
        p["type"] = json!("flat");
        c["port"] = p;
    }
    c
}

async fn project(srv: &Server, camera: &Value, points: &Value) -> Vec<Vec<f64>> {
    let r = srv
        .post(
            "/v1/cameras/project",
            &json!({"camera": camera, "points": points}),
        )
        .await;
    rows(&expect_json(&r, 200)["image"])
}

#[tokio::test]
async fn project_gives_opencvs_pixels_and_the_ray_traces_images() {
    let srv = Server::start();
    let mut worst: f64 = 0.0;
    let mut cameras = 0;
    for (file, model) in [("pinhole", "pinhole"), ("fisheye", "fisheye"), ("port", "")] {
        for case in cases(file) {
            let camera = camera_of(&case, model);
            let got = project(&srv, &camera, &case["points"]).await;
            let want = rows(&case["image"]);
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(&want) {
                let d = max_diff(g, w);
                assert!(
                    d < 1e-6,
                    "{file}: {g:?} against {w:?} ({d:e} px) for {camera}"
                );
                worst = worst.max(d);
            }
            cameras += 1;
        }
    }
    assert!(cameras >= 70, "{cameras} cameras");
    eprintln!("project: {cameras} cameras, worst difference {worst:.3e} px");
}

#[tokio::test]
async fn unproject_gives_the_ray_through_the_point() {
    let srv = Server::start();
    let mut checked = 0;
    for (file, model) in [("pinhole", "pinhole"), ("fisheye", "fisheye"), ("port", "")] {
        for case in cases(file) {
            let camera = camera_of(&case, model);
            let r = srv
                .post(
                    "/v1/cameras/unproject",
                    &json!({"camera": camera, "image": case["image"]}),
                )
                .await;
            let rays = expect_json(&r, 200)["rays"].as_array().unwrap().clone();
            let points = rows(&case["points"]);
            for (k, (ray, p)) in rays.iter().zip(&points).enumerate() {
                // where the lens's distortion folds over, a pixel has more
                // than one point; the answer is the ray of the sheet through
                // the image centre, the vectors' point may be on another
                if case.get("one_to_one").is_some_and(|o| o[k] == json!(false)) {
                    continue;
                }
                checked += 1;
                let o = floats(&ray["origin"]);
                let d = floats(&ray["direction"]);
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                assert!(
                    (norm - 1.0).abs() < 1e-12,
                    "{file}: unit direction ({norm})"
                );
                // distance from the point to the ray
                let v = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
                let along = v[0] * d[0] + v[1] * d[1] + v[2] * d[2];
                assert!(
                    along > 0.0,
                    "{file}: the point is ahead of the ray's origin"
                );
                let off = [
                    v[0] - along * d[0],
                    v[1] - along * d[1],
                    v[2] - along * d[2],
                ];
                let dist = (off[0] * off[0] + off[1] * off[1] + off[2] * off[2]).sqrt();
                assert!(
                    dist < 1e-6 * along.max(1.0),
                    "{file} case point {k}: {dist:e} mm off the ray"
                );
                if let Some(origins) = case.get("ray_origin") {
                    // the port's: the independent trace's ray exactly
                    assert_close("ray origin", &o, &floats(&origins[k]), 1e-6);
                    assert_close(
                        "ray direction",
                        &d,
                        &floats(&case["ray_direction"][k]),
                        1e-9,
                    );
                }
            }
        }
    }
    assert!(checked >= 500, "{checked} points");
}

fn pinhole() -> Value {
    json!({"model": "pinhole", "matrix": [[800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]],
           "distortion": [-0.2, 0.05, 0.0, 0.0], "image_size": [1280.0, 960.0],
           "pose": {"position": [0.0, 0.0, 0.0]},
           "port": {"type": "flat", "distance": 20.0, "thickness": 10.0,
                    "refractive_index": {"inside": 1.0, "glass": 1.49, "outside": 1.333}}})
}

#[tokio::test]
async fn bad_cameras_and_points_are_refused_naming_the_field() {
    let srv = Server::start();
    let with = |path: &str, v: Value| {
        let mut c = pinhole();
        let mut at = &mut c;
        let parts: Vec<&str> = path.split('.').collect();
        for p in &parts[..parts.len() - 1] {
            at = &mut at[*p];
        }
        at[parts[parts.len() - 1]] = v;
        c
    };
    let points = json!([[0.0, 0.0, 500.0]]);
    for (camera, code, field) in [
        (
            with("distortion", json!([0.1, 0.2, 0.3])),
            "invalid_input",
            "camera.distortion",
        ),
        (
            with(
                "matrix",
                json!([[800.0, 1.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]]),
            ),
            "invalid_input",
            "camera.matrix[0][1]",
        ),
        (
            with(
                "matrix",
                json!([[-800.0, 0.0, 640.0], [0.0, 800.0, 480.0], [0.0, 0.0, 1.0]]),
            ),
            "invalid_input",
            "camera.matrix",
        ),
        (
            with("port.normal", json!([0.0, 0.6, 0.6])),
            "invalid_input",
            "camera.port.normal",
        ),
        (
            with("port.normal", json!([0.0, 0.0, -1.0])),
            "invalid_input",
            "camera.port.normal",
        ),
        (
            with("port.distance", json!(0.0)),
            "invalid_input",
            "camera.port.distance",
        ),
        (
            with("focal_length", json!(6.0)),
            "invalid_input",
            "camera.focal_length",
        ),
        (
            with("model", json!("thesis")),
            "invalid_input",
            "camera.matrix",
        ),
    ] {
        let r = srv
            .post(
                "/v1/cameras/project",
                &json!({"camera": camera, "points": points}),
            )
            .await;
        let p = expect_problem(&r, 422, code);
        assert!(
            p["field"].as_str().unwrap().starts_with(field),
            "{camera}: {p}"
        );
    }
    // a point that is not beyond the window, or behind the camera
    for p in [[0.0, 0.0, 25.0], [0.0, 0.0, -100.0]] {
        let r = srv
            .post(
                "/v1/cameras/project",
                &json!({"camera": pinhole(), "points": [[0.0, 0.0, 500.0], p]}),
            )
            .await;
        expect_problem_field(&r, 422, "not_visible", "points[1]");
    }
    // an image point outside the image
    let r = srv
        .post(
            "/v1/cameras/unproject",
            &json!({"camera": pinhole(), "image": [[640.0, 480.0], [1300.0, 10.0]]}),
        )
        .await;
    expect_problem_field(&r, 422, "invalid_input", "image[1]");
    // a camera without its pose
    let mut c = pinhole();
    c.as_object_mut().unwrap().remove("pose");
    let r = srv
        .post(
            "/v1/cameras/project",
            &json!({"camera": c, "points": points}),
        )
        .await;
    expect_problem_field(&r, 422, "invalid_input", "camera.pose");
    // a camera whose numbers overflow: no ray of nulls, no image of NaN
    // (Schemathesis found both as a 200)
    // (Its pose, as Schemathesis sent it, is now refused first: a
    // translation is limited to 1e9 mm per coordinate.)
    let far = json!({"focal_length": 4.4e16, "scale": [5e-324, 5e-324],
                     "pose": {"position": [0.0, 4.4e16, 0.0]}});
    let r = srv
        .post(
            "/v1/cameras/unproject",
            &json!({"camera": far, "image": [[0.0, 0.0]]}),
        )
        .await;
    expect_problem_field(&r, 422, "invalid_input", "camera.pose.position");
    let tiny = json!({"focal_length": 4.4e16, "scale": [5e-324, 5e-324],
                      "pose": {"position": [0.0, 1e6, 0.0]}});
    let r = srv
        .post(
            "/v1/cameras/unproject",
            &json!({"camera": tiny, "image": [[0.0, 0.0], [0.0, -5.9e88]]}),
        )
        .await;
    let p = expect_problem_field(&r, 422, "invalid_input", "image[1]");
    assert!(
        p["detail"]
            .as_str()
            .unwrap()
            .contains("overflows double precision"),
        "{p}"
    );
}
