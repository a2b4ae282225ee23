//! Wire types of a session's paired points.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::session::Pairs;

/// Where a point's original position (in E_b) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum OriginalSource {
    /// The session's grid point of that index.
    Grid,
    /// A sample measured in the original frame.
    Measured,
}

/// One paired point.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct PointPair {
    /// Grid index or client label.
    pub point: i64,
    /// The point in the planned base E_b (mm).
    pub original: [f64; 3],
    pub original_source: OriginalSource,
    /// The point measured in the installed base E_b1 (mm): forward
    /// kinematics of its joint readings, or its given position.
    pub current: [f64; 3],
    /// Camera sessions: the image point of the current sample (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<[f64; 2]>,
}

/// The paired points of a session, by ascending label (the latest sample of
/// each point and frame counts, as for the estimators).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct SessionPoints {
    pub points: Vec<PointPair>,
}

impl From<&Pairs> for SessionPoints {
    fn from(pairs: &Pairs) -> Self {
        SessionPoints {
            points: pairs
                .labels
                .iter()
                .enumerate()
                .map(|(i, &point)| PointPair {
                    point,
                    original: pairs.original[i].into(),
                    original_source: if pairs.original_sample[i].is_some() {
                        OriginalSource::Measured
                    } else {
                        OriginalSource::Grid
                    },
                    current: pairs.current[i].into(),
                    image: pairs.current_sample[i].image,
                })
                .collect(),
        }
    }
}
