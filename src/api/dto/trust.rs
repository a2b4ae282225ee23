//! Wire types added for estimates an operator can trust (API.md "Added in
//! v1.1": Estimates, Replanning, Advice): outliers, validation, weakest
//! directions, acceptance, advice.
//!
//! Units: mm and rad; image residuals in px.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::api::error::ApiError;
use crate::session::{self, Acceptance};

/// An outlier of a robust estimate.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct OutlierDto {
    /// Point label.
    pub point: i64,
    /// Residual norm against the final transform (mm; px for camera
    /// reprojection).
    pub residual: f64,
    /// Why it is an outlier (the residual against the threshold).
    pub reason: String,
}

/// Leave-one-out validation: refit without point k, the error of k against
/// that fit.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ValidationDto {
    /// RMS of the prediction errors (mm; px for camera reprojection).
    pub loo_rms: f64,
    /// Label of the worst-predicted point.
    pub worst_point: i64,
    /// Its prediction error (mm; px for camera reprojection).
    pub worst_error: f64,
}

/// The weakest position direction.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct WeakPositionDto {
    /// Unit eigenvector of the largest eigenvalue of the position block of
    /// `covariance` (E_b).
    pub direction: [f64; 3],
    /// Square root of that eigenvalue (mm).
    pub std: f64,
}

/// The weakest rotation axis.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct WeakRotationDto {
    /// Unit eigenvector of the largest eigenvalue of the rotation block of
    /// `covariance` (E_b).
    pub axis: [f64; 3],
    /// Square root of that eigenvalue (rad).
    pub std: f64,
}

/// Worst-observed direction of position and axis of rotation.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct WeakestDto {
    pub position: WeakPositionDto,
    pub rotation: WeakRotationDto,
}

/// A failed acceptance criterion.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct RejectionDto {
    /// `max_residual_rms`, `max_position_std`, `max_rotation_std`,
    /// `max_condition_number`, `min_points` or `min_model_p`.
    pub criterion: String,
    pub limit: f64,
    /// The estimate's value (null when it has none, e.g. no std).
    pub value: Option<f64>,
    /// `min_model_p`: why the residuals are inconsistent with the declared
    /// noise, naming the likely cause (the model check's reason).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// The model check of an estimate made with a noise model (API "Model
/// check"): χ² of the whitened residuals (each divided by its predicted
/// std, as the weighted fit uses them) on dof = scalar residuals −
/// estimated parameters, its upper-tail p-value, and the structure the
/// residuals show when it fails.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct ModelCheckDto {
    pub chi2: f64,
    pub dof: usize,
    /// Upper-tail probability of χ² on `dof` (0 where it underflows; see
    /// `ln_p_value`).
    pub p_value: f64,
    /// Natural logarithm of `p_value`, finite where `p_value` underflows.
    pub ln_p_value: f64,
    /// `none`, `radial` (growing with the image radius: unmodelled
    /// distortion), `port` (with the angle to a port's normal: an
    /// unmodelled port) or `pose-dependent` (with the robot's
    /// configuration: kinematic error).
    pub pattern: ModelPatternDto,
    /// The verdict in words, with the likely cause when it fails.
    pub reason: String,
}

/// The structure of a failing fit's residuals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "kebab-case")]
pub enum ModelPatternDto {
    None,
    Radial,
    Port,
    PoseDependent,
}

impl From<&session::estimate::ModelCheck> for ModelCheckDto {
    fn from(m: &session::estimate::ModelCheck) -> Self {
        use session::estimate::ModelPattern as P;
        ModelCheckDto {
            chi2: m.chi2,
            dof: m.dof,
            p_value: m.p_value,
            ln_p_value: m.ln_p_value,
            pattern: match m.pattern {
                P::None => ModelPatternDto::None,
                P::Radial => ModelPatternDto::Radial,
                P::Port => ModelPatternDto::Port,
                P::PoseDependent => ModelPatternDto::PoseDependent,
            },
            reason: m.reason.clone(),
        }
    }
}

/// Largest `min_points` criterion accepted (far beyond any grid).
pub const MAX_MIN_POINTS: u64 = 1_000_000;

/// Acceptance criteria of a session, each optional (std: the largest of
/// the three per-axis values; for a calibration of the robot, the largest
/// std of a length parameter (mm) and of an angle parameter (rad); a tool
/// point has no angle, so `max_rotation_std` holds for it).
#[derive(Debug, Clone, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AcceptanceDto {
    /// Largest residual RMS (mm; px for camera sessions), > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_residual_rms: Option<f64>,
    /// Largest position std (mm), > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_position_std: Option<f64>,
    /// Largest rotation std (rad), > 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_rotation_std: Option<f64>,
    /// Largest condition number, >= 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_condition_number: Option<f64>,
    /// Fewest points used, from 1 to [`MAX_MIN_POINTS`].
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "super::whole::opt"
    )]
    pub min_points: Option<u64>,
    /// Smallest p-value of the model check, in (0, 1): judges every
    /// estimate made with a noise model (any method), at 0.001 when not
    /// given; set on a session whose estimates have no noise model, it
    /// rejects them (no model check).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_model_p: Option<f64>,
}

impl AcceptanceDto {
    /// The session's criteria; errors name `field.member`.
    pub fn to_acceptance(&self, field: &str) -> Result<Acceptance, ApiError> {
        let positive = |name: &str, v: Option<f64>, min: f64| match v {
            None => Ok(None),
            Some(x) if x.is_finite() && x > 0.0 && x >= min => Ok(Some(x)),
            Some(_) => Err(ApiError::invalid(
                format!("{field}.{name}"),
                if min > 0.0 {
                    format!("must be a finite number >= {min}")
                } else {
                    "must be a finite number > 0".to_string()
                },
            )),
        };
        let min_points = match self.min_points {
            None => None,
            Some(n) if !(1..=MAX_MIN_POINTS).contains(&n) => {
                return Err(ApiError::invalid(
                    format!("{field}.min_points"),
                    format!("must be from 1 to {MAX_MIN_POINTS}"),
                ))
            }
            Some(n) => Some(n as usize),
        };
        let min_model_p = match self.min_model_p {
            None => None,
            Some(p) if p > 0.0 && p < 1.0 => Some(p),
            Some(_) => {
                return Err(ApiError::invalid(
                    format!("{field}.min_model_p"),
                    "must be a probability in (0, 1): a test at level 1 rejects every estimate",
                ))
            }
        };
        Ok(Acceptance {
            max_residual_rms: positive("max_residual_rms", self.max_residual_rms, 0.0)?,
            max_position_std: positive("max_position_std", self.max_position_std, 0.0)?,
            max_rotation_std: positive("max_rotation_std", self.max_rotation_std, 0.0)?,
            max_condition_number: positive("max_condition_number", self.max_condition_number, 1.0)?,
            min_points,
            min_model_p,
        })
    }
}

pub fn rejections_out(r: &[session::Rejection]) -> Vec<RejectionDto> {
    r.iter()
        .map(|x| RejectionDto {
            criterion: x.criterion.to_string(),
            limit: x.limit,
            value: x.value,
            reason: x.reason.clone(),
        })
        .collect()
}

/// Most candidates of one advice request.
pub use crate::app::advice::MAX_CANDIDATES;

/// `POST /v1/sessions/{id}/advice`: the shapes of
/// [`PointAdviceRequest`] (internal sessions) and [`JointAdviceRequest`]
/// (kinematic sessions), read as one (the session's method reads the
/// candidates).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdviceRequest {
    /// Candidates: grid points in E_b or joint configurations.
    pub candidates: Vec<Vec<f64>>,
    /// How many to suggest, 1 to the number of candidates (default 1).
    #[serde(default, deserialize_with = "super::whole::opt")]
    pub count: Option<u64>,
}

impl utoipa::PartialSchema for AdviceRequest {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::AnyOfBuilder;
        use utoipa::openapi::Ref;
        AnyOfBuilder::new()
            .item(Ref::from_schema_name("PointAdviceRequest"))
            .item(Ref::from_schema_name("JointAdviceRequest"))
            .description(Some(
                "Candidates by the session's method: grid points in E_b for internal \
                 sessions (`PointAdviceRequest`), joint configurations for kinematic \
                 sessions (`JointAdviceRequest`).",
            ))
            .into()
    }
}

impl ToSchema for AdviceRequest {
    fn name() -> std::borrow::Cow<'static, str> {
        std::borrow::Cow::Borrowed("AdviceRequest")
    }

    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        use utoipa::PartialSchema;
        schemas.push(("PointAdviceRequest".into(), PointAdviceRequest::schema()));
        schemas.push(("JointAdviceRequest".into(), JointAdviceRequest::schema()));
    }
}

/// Advice for an internal session.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"candidates": [[300.0, 0.0, 200.0], [250.0, 100.0, 150.0]], "count": 1}))]
pub struct PointAdviceRequest {
    /// Candidate grid points in E_b (mm), 1 to 10000.
    pub candidates: Vec<[f64; 3]>,
    /// How many to suggest, 1 to the number of candidates (default 1).
    #[serde(default)]
    pub count: Option<u64>,
}

/// Advice for a kinematic session: where to measure next among joint
/// configurations.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"candidates": [[0.1, -0.8, 0.4, 0.0, 0.6, 0.0], [0.9, -1.2, 0.8, 1.0, -0.5, 2.0]], "count": 1}))]
pub struct JointAdviceRequest {
    /// Candidate joint configurations (rad; mm for prismatic joints), one
    /// value per joint of the session's robot, 1 to 10000.
    pub candidates: Vec<Vec<f64>>,
    /// How many to suggest, 1 to the number of candidates (default 1).
    #[serde(default)]
    pub count: Option<u64>,
}

/// Predicted standard deviations after adding a suggestion.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PredictedStdDto {
    /// Of the position (mm).
    pub position: [f64; 3],
    /// Of the rotation vector (rad).
    pub rotation: [f64; 3],
}

/// One suggested point.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SuggestionDto {
    /// Index into `candidates`.
    pub candidate: usize,
    /// The candidate (E_b, mm).
    pub position: [f64; 3],
    /// What `std` would become with it (and the suggestions before it).
    pub predicted_std: PredictedStdDto,
}

/// Advice of an internal session: suggestions in order of choice.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PointAdvice {
    pub suggestions: Vec<SuggestionDto>,
    /// Candidates the robot cannot reach from the estimated E_b1.
    pub unreachable: Vec<usize>,
}

/// One suggested joint configuration.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct JointSuggestionDto {
    /// Index into `candidates`.
    pub candidate: usize,
    /// The configuration (rad; mm for prismatic joints).
    pub joints: Vec<f64>,
    /// What the std of each of `parameters` would become with it (and the
    /// suggestions before it), at the latest estimate's σ (mm or rad);
    /// null while the samples and suggestions do not yet determine every
    /// parameter.
    pub predicted_std: Option<Vec<f64>>,
}

/// Advice of a kinematic session: the next configurations to measure by
/// greedy D-optimal design (each maximises det(JᵀJ) of the identification
/// Jacobian at the latest calibrated robot, over the samples measured and
/// the suggestions before it).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct JointAdvice {
    /// The parameters the design is over: those the model's structure
    /// identifies among the refined ones.
    pub parameters: Vec<String>,
    /// Their std from the samples measured alone, at the latest
    /// estimate's σ (mm or rad); null when those do not determine them.
    pub current_std: Option<Vec<f64>>,
    /// Borm & Menq's observability index O1 of the samples measured
    /// (larger is better).
    pub observability_before: f64,
    /// O1 with every suggestion added.
    pub observability_after: f64,
    /// In order of choice.
    pub suggestions: Vec<JointSuggestionDto>,
    /// Candidates outside the robot's joint limits, not considered.
    pub outside_limits: Vec<usize>,
}

/// Advice, by the session's method.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum AdviceResponse {
    /// Internal sessions.
    Points(PointAdvice),
    /// Kinematic sessions.
    Joints(JointAdvice),
}

impl From<&Acceptance> for AcceptanceDto {
    fn from(a: &Acceptance) -> Self {
        AcceptanceDto {
            max_residual_rms: a.max_residual_rms,
            max_position_std: a.max_position_std,
            max_rotation_std: a.max_rotation_std,
            max_condition_number: a.max_condition_number,
            min_points: a.min_points.map(|n| n as u64),
            min_model_p: a.min_model_p,
        }
    }
}

impl From<&session::advice::Advice> for AdviceResponse {
    fn from(advice: &session::advice::Advice) -> Self {
        match advice {
            session::advice::Advice::Points(a) => AdviceResponse::Points(PointAdvice {
                suggestions: a
                    .suggestions
                    .iter()
                    .map(|s| SuggestionDto {
                        candidate: s.candidate,
                        position: s.position.into(),
                        predicted_std: PredictedStdDto {
                            position: s.std_position,
                            rotation: s.std_rotation,
                        },
                    })
                    .collect(),
                unreachable: a.unreachable.clone(),
            }),
            session::advice::Advice::Kinematic(a) => AdviceResponse::Joints(JointAdvice {
                parameters: a.parameters.clone(),
                current_std: a.current_std.clone(),
                observability_before: a.observability_before,
                observability_after: a.observability_after,
                suggestions: a
                    .suggestions
                    .iter()
                    .map(|s| JointSuggestionDto {
                        candidate: s.candidate,
                        joints: s.joints.clone(),
                        predicted_std: s.predicted_std.clone(),
                    })
                    .collect(),
                outside_limits: a.outside_limits.clone(),
            }),
        }
    }
}
