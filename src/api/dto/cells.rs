//! Wire types of cells and tokens (API.md "Cells and tokens").

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::db::cells::CellRecord;

/// `POST /v1/cells`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"name": "cell-7"}))]
pub struct CreateCell {
    /// A name for people, 1 to 200 characters.
    pub name: String,
}

/// A cell: one robot cell's sessions, robots and tokens.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CellOut {
    /// `cel_…`.
    pub id: String,
    pub name: String,
    /// RFC 3339.
    pub created_at: String,
}

/// All cells, oldest first.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct CellList {
    pub cells: Vec<CellOut>,
}

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TokenScopeDto {
    /// Read the cell's data (and run kinematics and trajectory planning).
    Read,
    /// Read and write the cell's data.
    Write,
}

impl TokenScopeDto {
    pub fn as_str(self) -> &'static str {
        match self {
            TokenScopeDto::Read => "read",
            TokenScopeDto::Write => "write",
        }
    }
}

/// `POST /v1/cells/{id}/tokens`.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"scope": "write", "label": "cell-7 controller"}))]
pub struct CreateToken {
    pub scope: TokenScopeDto,
    /// Free text for people (at most 200 characters).
    #[serde(default)]
    pub label: Option<String>,
}

/// A new token. `token` is the secret: shown here once, never again.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct TokenCreated {
    /// `tok_…`, recorded as `created_by` on the writes it makes.
    pub id: String,
    /// The secret, for `Authorization: Bearer <token>`.
    pub token: String,
    pub scope: TokenScopeDto,
    /// The cell it belongs to.
    pub cell: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// RFC 3339.
    pub created_at: String,
}

impl From<CellRecord> for CellOut {
    fn from(c: CellRecord) -> Self {
        CellOut {
            id: c.id,
            name: c.name,
            created_at: super::rfc3339(c.created_at),
        }
    }
}
