//! Scenarios of `recal simulate`: a robot, a calibration grid (E_b, mm), the
//! true displacement T_bb1 = `base_from_current`, an optional camera and the
//! noise-free joint readings of the robot touching the grid from both bases.
//!
//! The built-in `thesis` scenario is `data/zebra_zero.json` (a copy of
//! `../shared/reference/zebra_zero.json`, SPEC §9). Any other scenario is a
//! JSON file of the same shape:
//!
//! ```json
//! {"robot": {"name": "...", "convention": "standard" | "modified",
//!            "joints": [{"type": "revolute" | "prismatic", "a": 0, "alpha": 0,
//!                        "d": 0, "theta": 0, "offset": 0, "limits": [lo, hi]}],
//!            "base": pose, "tool": pose},
//!  "grid": [[x, y, z], ...],
//!  "truth": {"position": [x, y, z], "quaternion": [w, x, y, z]} | {"position", "euler_zyz"},
//!  "camera": {"focal_length": mm, "scale": [px/mm, px/mm],
//!             "principal_point": [px, px], "pose": pose of the camera in E_b},
//!  "joints_original": [[q...], ...], "joints_current": [[q...], ...]}
//! ```
//!
//! Poses are `{"position", "quaternion" | "euler_zyz" | "matrix"}` as in
//! API.md (several orientations must agree to 1e-6). The joint readings
//! are required (no inverse kinematics here): `joints_original[i]` touches
//! grid point i from E_b, `joints_current[i]` the same physical point from
//! E_b1. Forward kinematics of the readings defines the true points; they
//! must agree with the truth (`λ_i = T_bb1 c_i`) to [`CONSISTENCY_MM`].

use nalgebra::Vector3;
use serde::Deserialize;

use crate::api::dto::{PoseIn, RobotModel};
use crate::core::calib::camera::Camera;
use crate::core::chain::Chain;
use crate::core::pose::Pose;

/// Largest disagreement (mm) between `k(joints_original[i])` and
/// `T_bb1 · k(joints_current[i])` a scenario may have.
pub const CONSISTENCY_MM: f64 = 1e-3;

/// The thesis scenario, embedded.
pub use crate::session::THESIS_JSON;

#[derive(Debug, Clone, Deserialize)]
struct CameraJson {
    focal_length: f64,
    scale: [f64; 2],
    principal_point: Option<[f64; 2]>,
    pose: PoseIn,
}

#[derive(Debug, Clone, Deserialize)]
struct ScenarioJson {
    /// An API robot model ([`RobotModel`]), `name` optional here.
    robot: serde_json::Value,
    grid: Vec<[f64; 3]>,
    truth: PoseIn,
    camera: Option<CameraJson>,
    joints_original: Option<Vec<Vec<f64>>>,
    joints_current: Option<Vec<Vec<f64>>>,
}

/// A simulation scenario (mm, rad).
#[derive(Debug, Clone)]
pub struct Scenario {
    /// `thesis` or the file's robot name.
    pub name: String,
    pub chain: Chain,
    /// The grid as given (E_b, mm).
    pub grid: Vec<Vector3<f64>>,
    /// True T_bb1.
    pub base_from_current: Pose,
    /// The camera of method 2 (the core's model, validated).
    pub camera: Option<Camera>,
    /// Noise-free readings touching grid point i from E_b.
    pub joints_original: Vec<Vec<f64>>,
    /// Noise-free readings touching grid point i from E_b1.
    pub joints_current: Vec<Vec<f64>>,
    /// `k(joints_original[i])`: the true points in E_b (mm).
    pub original_points: Vec<Vector3<f64>>,
    /// `k(joints_current[i])`: the true points in E_b1 (mm).
    pub current_points: Vec<Vector3<f64>>,
    /// Largest `|grid_i − k(joints_original[i])|` (mm): how far the readings
    /// are from the grid as given (informative only).
    pub grid_mismatch_mm: f64,
}

/// The pose through the API's parsing ([`PoseParts::to_pose`]); a scenario
/// must also give an orientation.
/// A pose of the scenario file: the API's pose parsing, with the orientation
/// required (a scenario without one is a mistake, not the identity).
fn pose_from_json(field: &str, p: &PoseIn) -> Result<Pose, String> {
    if p.quaternion.is_none() && p.euler_zyz.is_none() && p.matrix.is_none() {
        return Err(format!(
            "{field}: give the orientation as `quaternion`, `euler_zyz` or `matrix`"
        ));
    }
    p.to_pose(field).map_err(|e| e.to_string())
}

/// The robot of the scenario file through the API's model (same fields and
/// checks as `POST /v1/robots`), and its name (`file` when not given).
fn chain_from_json(robot: &serde_json::Value) -> Result<(Chain, String), String> {
    let mut robot = robot.clone();
    let name = match robot.get("name") {
        None => "file".to_string(),
        Some(n) => n
            .as_str()
            .ok_or("robot.name: must be a string")?
            .to_string(),
    };
    if let Some(o) = robot.as_object_mut() {
        o.insert("name".into(), name.clone().into());
    }
    let model: RobotModel = serde_path_to_error::deserialize(robot)
        .map_err(|e| format!("robot.{}: {}", e.path(), e.inner()))?;
    let chain = model.to_chain("robot").map_err(|e| e.to_string())?;
    Ok((chain, name))
}

impl Scenario {
    /// The thesis scenario (Zebra Zero, Table 3.2 grid, Table 3.3 truth).
    pub fn thesis() -> Result<Scenario, String> {
        let mut s = Scenario::from_json(THESIS_JSON)?;
        s.name = "thesis".into();
        Ok(s)
    }

    /// A scenario from JSON text (shape in the module docs).
    pub fn from_json(text: &str) -> Result<Scenario, String> {
        let raw: ScenarioJson = serde_json::from_str(text).map_err(|e| format!("scenario: {e}"))?;
        let (chain, robot_name) = chain_from_json(&raw.robot)?;
        let base_from_current = pose_from_json("truth", &raw.truth)?;
        let camera = match &raw.camera {
            None => None,
            Some(c) => {
                let vals = [c.focal_length, c.scale[0], c.scale[1]];
                if vals.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                    return Err("camera: focal_length and scale must be finite numbers > 0".into());
                }
                let pp = c.principal_point.unwrap_or([0.0, 0.0]);
                if pp.iter().any(|v| !v.is_finite()) {
                    return Err("camera.principal_point: must be finite".into());
                }
                let pose = pose_from_json("camera.pose", &c.pose)?;
                Some(
                    Camera::new(c.focal_length, c.scale, pp, pose)
                        .map_err(|e| format!("camera: {e}"))?,
                )
            }
        };
        let grid: Vec<Vector3<f64>> = raw.grid.iter().map(|p| Vector3::from(*p)).collect();
        if grid.is_empty() {
            return Err("grid: no points".into());
        }
        if let Some(i) = grid.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(format!("grid[{i}]: must be finite"));
        }
        let (Some(jo), Some(jc)) = (raw.joints_original, raw.joints_current) else {
            return Err(
                "joints_original and joints_current are required (the noise-free readings touching each grid point from E_b and from E_b1)".into(),
            );
        };
        for (name, js) in [("joints_original", &jo), ("joints_current", &jc)] {
            if js.len() != grid.len() {
                return Err(format!(
                    "{name}: has {} readings, the grid has {} points",
                    js.len(),
                    grid.len()
                ));
            }
        }
        let fk = |name: &str, js: &[Vec<f64>]| -> Result<Vec<Vector3<f64>>, String> {
            js.iter()
                .enumerate()
                .map(|(i, q)| {
                    chain
                        .forward(q)
                        .map(|p| p.translation)
                        .map_err(|e| format!("{name}[{i}]: {e}"))
                })
                .collect()
        };
        let original_points = fk("joints_original", &jo)?;
        let current_points = fk("joints_current", &jc)?;
        for (i, (l, c)) in original_points.iter().zip(&current_points).enumerate() {
            let d = (l - base_from_current.transform_point(c)).norm();
            if d.is_nan() || d > CONSISTENCY_MM {
                return Err(format!(
                    "joints_current[{i}]: touches a point {d:.4} mm away from truth · k(joints_current) = k(joints_original) (tolerance {CONSISTENCY_MM} mm)"
                ));
            }
        }
        let grid_mismatch_mm = grid
            .iter()
            .zip(&original_points)
            .map(|(g, l)| (g - l).norm())
            .fold(0.0, f64::max);
        Ok(Scenario {
            name: robot_name,
            chain,
            grid,
            base_from_current,
            camera,
            joints_original: jo,
            joints_current: jc,
            original_points,
            current_points,
            grid_mismatch_mm,
        })
    }

    /// Number of grid points.
    pub fn len(&self) -> usize {
        self.grid.len()
    }

    /// Whether the grid is empty (never, once built).
    pub fn is_empty(&self) -> bool {
        self.grid.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_scenario_is_consistent() {
        let s = Scenario::thesis().unwrap();
        assert_eq!(s.len(), 18);
        assert_eq!(s.chain.dof(), 6);
        // the worked example of SPEC §1: λ1 in E_b1
        let c1 = s.base_from_current.inverse().transform_point(&s.grid[0]);
        assert!((c1 - Vector3::new(157.250708, -79.630045, 251.899962)).amax() < 1e-5);
        assert!((s.current_points[0] - c1).norm() < 1e-3);
        // the readings touch the grid as printed
        assert!(s.grid_mismatch_mm < 1e-3, "{}", s.grid_mismatch_mm);
        let cam = s.camera.unwrap();
        let uv = cam.project(&s.grid[0]).unwrap();
        let back = cam.lift(&uv, cam.depth(&s.grid[0])).unwrap();
        assert!((back - s.grid[0]).norm() < 1e-9);
    }

    #[test]
    fn file_scenarios_are_checked() {
        let good: serde_json::Value = serde_json::from_str(THESIS_JSON).unwrap();
        let mut v = good.clone();
        v["joints_current"] = serde_json::Value::Null;
        assert!(Scenario::from_json(&v.to_string())
            .unwrap_err()
            .contains("joints_original"));
        let mut v = good.clone();
        v["truth"]["position"][0] = serde_json::json!(51.0);
        assert!(Scenario::from_json(&v.to_string())
            .unwrap_err()
            .contains("joints_current[0]"));
        let mut v = good.clone();
        v["robot"]["convention"] = serde_json::json!("craig");
        assert!(Scenario::from_json(&v.to_string())
            .unwrap_err()
            .contains("convention"));
        let mut v = good.clone();
        v["truth"]["quaternion"] = serde_json::json!([1.0, 0.0, 0.0, 0.0]);
        assert!(Scenario::from_json(&v.to_string())
            .unwrap_err()
            .contains("disagrees"));
        let mut v = good;
        v["truth"] = serde_json::json!({"position": [50.0, 100.0, 150.0], "quaternion": [0.998098438999, 0.043565604086, 0.043565444061, 0.001896389316]});
        assert!(Scenario::from_json(&v.to_string()).is_ok());
    }
}
