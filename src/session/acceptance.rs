//! Acceptance gates: criteria set at session creation that every estimate
//! is judged by, so replanning can refuse an estimate that is not good
//! enough.

use super::EstimateResult;

/// The criteria, each optional (API.md "Estimates (added)", "Model
/// check").
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Acceptance {
    /// Largest residual RMS (mm; px for camera sessions).
    pub max_residual_rms: Option<f64>,
    /// Largest position std, the largest of the three per-axis values (mm);
    /// for a calibration of the robot, the largest std of a length
    /// parameter.
    pub max_position_std: Option<f64>,
    /// Largest rotation std, likewise (rad); for a calibration of the
    /// robot, the largest std of an angle parameter.
    pub max_rotation_std: Option<f64>,
    /// Largest condition number.
    pub max_condition_number: Option<f64>,
    /// Fewest points used.
    pub min_points: Option<usize>,
    /// Smallest p-value of the model check (API "Model check"); when not
    /// set, [`DEFAULT_MIN_MODEL_P`] for every estimate made with a noise
    /// model, none otherwise.
    pub min_model_p: Option<f64>,
}

/// The significance of the model check when the criteria do not set one.
pub const DEFAULT_MIN_MODEL_P: f64 = crate::core::calib::model_check::DEFAULT_SIGNIFICANCE;

/// A criterion an estimate failed.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    /// Wire name of the criterion.
    pub criterion: &'static str,
    pub limit: f64,
    /// The estimate's value; `None` when the estimate has none (an
    /// underdetermined or exactly determined fit has no std), which fails
    /// every maximum.
    pub value: Option<f64>,
    /// Why, in words, where the criterion says more than its number (the
    /// model check's verdict).
    pub reason: Option<String>,
}

/// Wire names of the criteria, in the order [`Acceptance::judge`] checks
/// them.
pub const CRITERIA: [&str; 6] = [
    "max_residual_rms",
    "max_position_std",
    "max_rotation_std",
    "max_condition_number",
    "min_points",
    "min_model_p",
];

/// The criterion of a wire name (for reading stored rejections back).
pub fn criterion(name: &str) -> Option<&'static str> {
    CRITERIA.iter().copied().find(|c| *c == name)
}

/// A value an estimate may lack for a reason of its own kind.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measured {
    /// The value.
    Value(f64),
    /// The estimate has none (an underdetermined fit has no std): fails
    /// every maximum.
    Missing,
    /// The estimate's kind has nothing the criterion bounds (a tool point
    /// has no angle parameter): the criterion holds.
    NotApplicable,
}

/// What the criteria read of an estimate, whatever its kind.
pub trait Judged {
    /// RMS of the residuals (mm; px for camera sessions).
    fn residual_rms(&self) -> Option<f64>;
    /// The largest std of a position or length.
    fn max_length_std(&self) -> Measured;
    /// The largest std of a rotation or angle.
    fn max_angle_std(&self) -> Measured;
    /// Condition number.
    fn condition_number(&self) -> Option<f64>;
    /// Points (or samples) used.
    fn points_used(&self) -> usize;
    /// The model check's p-value and reason, for an estimate made with a
    /// noise model that has one.
    fn model_check(&self) -> Option<(f64, String)> {
        None
    }
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn max3(v: [f64; 3]) -> Measured {
    if v.iter().all(|x| x.is_finite()) {
        Measured::Value(v.iter().copied().fold(f64::NEG_INFINITY, f64::max))
    } else {
        Measured::Missing
    }
}

impl Judged for EstimateResult {
    fn residual_rms(&self) -> Option<f64> {
        self.quality.as_ref().and_then(|q| finite(q.residual_rms))
    }
    fn max_length_std(&self) -> Measured {
        self.quality
            .as_ref()
            .map_or(Measured::Missing, |q| max3(q.std_position))
    }
    fn max_angle_std(&self) -> Measured {
        self.quality
            .as_ref()
            .map_or(Measured::Missing, |q| max3(q.std_rotation))
    }
    fn condition_number(&self) -> Option<f64> {
        self.quality
            .as_ref()
            .and_then(|q| finite(q.condition_number))
    }
    fn points_used(&self) -> usize {
        EstimateResult::points_used(self)
    }
    fn model_check(&self) -> Option<(f64, String)> {
        self.model_check
            .as_ref()
            .map(|m| (m.p_value, m.reason.clone()))
    }
}

impl Acceptance {
    /// Whether no criterion is set.
    pub fn is_empty(&self) -> bool {
        *self == Acceptance::default()
    }

    /// The level of the model check: `min_model_p`, else the default.
    pub fn model_level(&self) -> f64 {
        self.min_model_p.unwrap_or(DEFAULT_MIN_MODEL_P)
    }

    /// The criteria `r` fails, in the order of the fields; empty when it is
    /// accepted. `min_model_p` (or its default) judges every estimate that
    /// has a model check.
    pub fn judge(&self, r: &(impl Judged + ?Sized)) -> Vec<Rejection> {
        let mut out = Vec::new();
        let mut at_most = |criterion, limit: Option<f64>, value: Measured| {
            let Some(limit) = limit else { return };
            let value = match value {
                Measured::NotApplicable => return,
                Measured::Missing => None,
                Measured::Value(v) => finite(v),
            };
            if !matches!(value, Some(v) if v <= limit) {
                out.push(Rejection {
                    criterion,
                    limit,
                    value,
                    reason: None,
                });
            }
        };
        let or_missing = |v: Option<f64>| v.map_or(Measured::Missing, Measured::Value);
        at_most(
            "max_residual_rms",
            self.max_residual_rms,
            or_missing(r.residual_rms()),
        );
        at_most(
            "max_position_std",
            self.max_position_std,
            r.max_length_std(),
        );
        at_most("max_rotation_std", self.max_rotation_std, r.max_angle_std());
        at_most(
            "max_condition_number",
            self.max_condition_number,
            or_missing(r.condition_number()),
        );
        if let Some(n) = self.min_points {
            if r.points_used() < n {
                out.push(Rejection {
                    criterion: "min_points",
                    limit: n as f64,
                    value: Some(r.points_used() as f64),
                    reason: None,
                });
            }
        }
        // the model check: at the criterion's level, or the default's when
        // a noise model made one; an explicit criterion without a model
        // check (no noise model) fails, as a maximum without a value does
        match (r.model_check(), self.min_model_p) {
            (Some((p, reason)), _) => {
                let limit = self.model_level();
                if p.is_nan() || p < limit {
                    out.push(Rejection {
                        criterion: "min_model_p",
                        limit,
                        value: finite(p),
                        reason: Some(reason),
                    });
                }
            }
            (None, Some(limit)) => out.push(Rejection {
                criterion: "min_model_p",
                limit,
                value: None,
                reason: Some("no model check: give the estimate a noise model".into()),
            }),
            (None, None) => {}
        }
        out
    }
}
