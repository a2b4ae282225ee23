//! Wire types of the exports for robot controllers (API.md "Exports for
//! robot controllers"): the query parameters (for OpenAPI) and the JSON
//! form of an estimate's transform.

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

/// Notation of an estimate export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TransformFormatDto {
    /// ABB RAPID `PERS wobjdata recal_wobj:=[FALSE,TRUE,"",[[x,y,z],[q1,q2,q3,q4]],[[0,0,0],[1,0,0,0]]];`
    /// (mm; quaternion scalar first, q1 >= 0).
    Abb,
    /// KUKA `BASE_DATA[1]={X x,Y y,Z z,A a,B b,C c}` (mm, degrees,
    /// R = Rz(A)·Ry(B)·Rx(C), B in [-90, 90]).
    Kuka,
    /// URScript `p[x, y, z, rx, ry, rz]` (metres; rotation vector in rad,
    /// angle in [0, π]).
    Ur,
    /// Fanuc `X x Y y Z z W w P p R r` (mm, degrees, R = Rz(R)·Ry(P)·Rx(W)).
    Fanuc,
    /// `application/json`: position, quaternion and matrix.
    Json,
}

/// Which transform an estimate export gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ExportFrameDto {
    /// T_bb1⁻¹, the planned base E_b seen from the installed base E_b1:
    /// installed as the program's work object / base / user frame, a
    /// program taught for E_b reaches the same world points with the robot
    /// at E_b1.
    WorkObject,
    /// T_bb1 itself, the installed base E_b1 seen from E_b.
    Base,
}

/// Query of `GET .../estimates/{estimate_id}/export`.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct EstimateExportQuery {
    /// Controller notation (required).
    pub format: TransformFormatDto,
    /// `work-object` (default) or `base`.
    pub frame: Option<ExportFrameDto>,
}

/// Format of a replan export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryFormatDto {
    /// Header `t,q1,…,qn`, one row per sample, t = k·dt (s), joints as
    /// stored (rad; mm for prismatic joints).
    Csv,
    /// `def recal_replan():` with a `movej` to the first sample, one
    /// `servoj([q1, …, q6], t=dt, lookahead_time=0.1, gain=300)` per sample
    /// (rad), `stopj` and `end`. Six revolute joints only.
    Urscript,
    /// `MODULE recal_replan` with one `MoveAbsJ [[j1,…,j6],[9E9,…]]` per
    /// sample (degrees; the first at v100, the others timed with `\T:=dt`).
    /// Six revolute joints only.
    Rapid,
}

/// Query of `GET .../replans/{replan_id}/export`.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ReplanExportQuery {
    /// Export format (required).
    pub format: TrajectoryFormatDto,
}

/// `format=json` of an estimate export.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TransformExport {
    /// Id of the estimate exported.
    pub estimate: String,
    /// `work-object` (T_bb1⁻¹) or `base` (T_bb1).
    pub frame: String,
    /// Translation (mm).
    pub position: [f64; 3],
    /// Unit quaternion `[w, x, y, z]`, `w >= 0`.
    pub quaternion: [f64; 4],
    /// Homogeneous 4x4 matrix, row-major, translation in mm.
    pub matrix: [[f64; 4]; 4],
}
