//! Acceptance gates: criteria set at session creation that every estimate
//! is judged by, so replanning can refuse an estimate that is not good
//! enough.

use super::EstimateResult;

/// The criteria, each optional (API.md "Estimates (added)").
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Acceptance {
    /// Largest residual RMS (mm; px for camera sessions).
    pub max_residual_rms: Option<f64>,
    /// Largest position std, the largest of the three per-axis values (mm).
    pub max_position_std: Option<f64>,
    /// Largest rotation std, likewise (rad).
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

impl Acceptance {
    /// Whether no criterion is set.
    pub fn is_empty(&self) -> bool {
        *self == Acceptance::default()
    }

    /// The significance the model check runs at: the criterion, or the
    /// default.
    pub fn model_significance(&self) -> f64 {
        self.min_model_p.unwrap_or(DEFAULT_MIN_MODEL_P)
    }

    /// The criteria `r` fails, in the order of the fields; empty when it is
    /// accepted.
    pub fn judge(&self, r: &EstimateResult) -> Vec<Rejection> {
        let q = r.quality.as_ref();
        let finite = |v: f64| v.is_finite().then_some(v);
        let max3 = |v: [f64; 3]| {
            v.iter()
                .all(|x| x.is_finite())
                .then(|| v.iter().copied().fold(f64::NEG_INFINITY, f64::max))
        };
        let mut out = Vec::new();
        let mut at_most = |criterion, limit: Option<f64>, value: Option<f64>| {
            if let Some(limit) = limit {
                if !matches!(value, Some(v) if v <= limit) {
                    out.push(Rejection {
                        criterion,
                        limit,
                        value,
                    });
                }
            }
        };
        at_most(
            "max_residual_rms",
            self.max_residual_rms,
            q.and_then(|q| finite(q.residual_rms)),
        );
        at_most(
            "max_position_std",
            self.max_position_std,
            q.and_then(|q| max3(q.std_position)),
        );
        at_most(
            "max_rotation_std",
            self.max_rotation_std,
            q.and_then(|q| max3(q.std_rotation)),
        );
        at_most(
            "max_condition_number",
            self.max_condition_number,
            q.and_then(|q| finite(q.condition_number)),
        );
        if let Some(n) = self.min_points {
            if r.points_used() < n {
                out.push(Rejection {
                    criterion: "min_points",
                    limit: n as f64,
                    value: Some(r.points_used() as f64),
                });
            }
        }
        // the model check: at the criterion's level, or the default's when
        // a noise model made one; an explicit criterion without a model
        // check (no noise model) fails, as a maximum without a value does
        match (&r.model_check, self.min_model_p) {
            (Some(mc), limit) => {
                let limit = limit.unwrap_or(DEFAULT_MIN_MODEL_P);
                if !(mc.p_value >= limit) {
                    out.push(Rejection {
                        criterion: "min_model_p",
                        limit,
                        value: Some(mc.p_value),
                    });
                }
            }
            (None, Some(limit)) => out.push(Rejection {
                criterion: "min_model_p",
                limit,
                value: None,
            }),
            (None, None) => {}
        }
        out
    }
}
