//! The OpenAPI 3.1 document, assembled by utoipa from the handlers and DTOs.

use std::sync::OnceLock;

use axum::response::{IntoResponse, Response};
use utoipa::OpenApi;

use super::dto::camera::{
    FisheyeCamera, FisheyeKind, PinholeCamera, PinholeKind, PortDto, PortKind, ProjectRequest,
    ProjectResponse, RayDto, RefractiveIndexDto, ThesisCamera, ThesisKind, UnprojectRequest,
    UnprojectResponse,
};
use super::dto::cells::{CellList, CellOut, CreateCell, CreateToken, TokenCreated, TokenScopeDto};
use super::dto::exports::{
    ExportFrameDto, TrajectoryFormatDto, TransformExport, TransformFormatDto,
};
use super::dto::motion::*;
use super::dto::points::{OriginalSource, PointPair, SessionPoints};
use super::dto::*;
use super::error::Problem;
use super::ops::{Health, HealthUnavailable};
use super::{
    advice, cameras, cells, estimates, exports, kinematics, ops, points, replans, robots, sessions,
    trajectories,
};

/// The service's OpenAPI document.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "recal",
        description = "Remote calibration of robot cells: estimates T_bb1, the pose of the installed base E_b1 in the planned base E_b (p_b = position + R p_b1), from measurements of a calibration grid, and replans trajectories for it; calibrates the robot itself (its DH parameters, base and tool point from an external instrument's positions, method kinematic) and its tool point from touches (method tcp).\n\nUnits: lengths in mm, angles in rad, time in s, image points in px. Quaternions are [w, x, y, z]. Errors are RFC 9457 application/problem+json with a stable `code`."
    ),
    paths(
        ops::health,
        robots::list, robots::create, robots::get_one,
        kinematics::forward, kinematics::inverse,
        cameras::project, cameras::unproject,
        trajectories::trajectory, trajectories::cartesian_path,
        sessions::create, sessions::list, sessions::get_one, sessions::measurements, sessions::estimate,
        replans::replan_session, replans::get_replan,
        estimates::list, estimates::get_one, exports::estimate, exports::replan,
        advice::advise,
        points::list,
        cells::create, cells::list, cells::create_token, cells::revoke_token,
    ),
    components(schemas(
        Problem, Health, HealthUnavailable, PoseIn, PoseOut, RobotModel, JointDto, ConventionDto, JointTypeDto, RobotOut, RobotList, RobotRef,
        ForwardRequest, ForwardResponse,
        CreateSession, CameraDto, ThesisCamera, PinholeCamera, FisheyeCamera, ThesisKind, PinholeKind, FisheyeKind,
        PortDto, PortKind, RefractiveIndexDto, ProjectRequest, ProjectResponse, UnprojectRequest, UnprojectResponse, RayDto,
        MethodDto, SessionOut, SessionList, SessionListItem, MeasurementCounts, ReplanSummary,
        MeasurementBatch, SampleDto, FrameDto, BatchResponse,
        EstimateRequest, SolverDto, ParameterizationDto, EstimatorDto, NoiseDto, Sigmas, CameraEstimatorDto, VelocityParamsDto,
        EstimateResponse, TransformEstimate, RobotCalibrationEstimate, ToolCalibrationEstimate,
        FitDto, ParameterDto, UnidentifiableDto, WarningDto, ToolPointDto, ToolStdDto,
        StdDto, CameraReportDto, InternalCheckDto, DisagreementDto, AlternativeDto, VelocityDto,
        InverseRequest, InverseResponse, TrajectoryRequest, TrajectoryResponse,
        CubicTrajectory, QuinticTrajectory, TrapezoidalTrajectory, SplineTrajectory, LinePath, ArcPath,
        CubicKind, QuinticKind, TrapezoidalKind, SplineKind, LineKind, ArcKind,
        CartesianRequest, CartesianResponse, PlannedTrajectory, ReplanRequest, ReplanResponse,
        EstimateSummary, TransformSummary, RobotCalibrationSummary, ToolCalibrationSummary, EstimateList,
        TransformFormatDto, ExportFrameDto, TrajectoryFormatDto, TransformExport,
        OutlierDto, ModelCheckDto, ModelPatternDto, ValidationDto, WeakestDto, WeakPositionDto, WeakRotationDto, RejectionDto, AcceptanceDto,
        AdviceRequest, PointAdviceRequest, JointAdviceRequest, AdviceResponse, PointAdvice, JointAdvice,
        SuggestionDto, JointSuggestionDto, PredictedStdDto,
        SessionPoints, PointPair, OriginalSource,
        CreateCell, CellOut, CellList, CreateToken, TokenCreated, TokenScopeDto,
    )),
    tags(
        (name = "robots", description = "Kinematic models"),
        (name = "kinematics", description = "Forward and inverse kinematics"),
        (name = "cameras", description = "Camera models: the image of points, the rays of image points"),
        (name = "trajectories", description = "Joint-space and Cartesian trajectory planning"),
        (name = "sessions", description = "Calibration sessions: measurements, estimates"),
        (name = "exports", description = "Estimates and replans in the notations of robot controllers"),
        (name = "operations", description = "Health"),
        (name = "cells", description = "Cells and their tokens (admin token only)"),
    )
)]
pub struct ApiDoc;

/// The document as pretty JSON (computed once): utoipa's, completed by
/// [`super::openapi_extra::complete`] (security, the statuses every
/// operation can answer, links, unique operation ids).
pub fn document_json() -> String {
    static DOC: OnceLock<String> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = ApiDoc::openapi();
        super::openapi_extra::complete(&mut doc);
        let missing = super::bounds::apply(&mut doc);
        debug_assert!(
            missing.is_empty(),
            "bounds not in the document: {missing:?}"
        );
        doc.to_pretty_json()
            // utoipa 5.5 writes a link's `operationId` and `requestBody` as
            // `operation_id` and `request_body`; no other member of the
            // document has those names.
            .map(|s| {
                s.replace("\"operation_id\":", "\"operationId\":")
                    .replace("\"request_body\":", "\"requestBody\":")
            })
            .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    })
    .clone()
}

/// `GET /openapi.json`: the OpenAPI 3.1 document.
pub async fn openapi_json() -> Response {
    (
        [(axum::http::header::CONTENT_TYPE, "application/json")],
        document_json(),
    )
        .into_response()
}
