//! Robots: the built-in thesis robot and the models cells store, and the
//! resolution of a request's `robot` (an id the caller may see, or an
//! inline model) into a chain.

use crate::core::chain::{self, Chain};
use crate::db::{self, RobotRecord, Stored, StoredRobot};

use super::caller::Caller;
use super::{App, Error, Result};

/// Id of the built-in thesis robot.
pub const ZEBRA_ZERO: &str = "zebra-zero";

/// A robot as the API lists it: its id, whether it is built in, when it
/// was stored, and its model as given.
#[derive(Debug, Clone)]
pub struct RobotEntry {
    pub id: String,
    pub builtin: bool,
    /// Unix ms (`None` for built-ins).
    pub created_at: Option<i64>,
    pub model: StoredRobot,
}

/// The built-in Zebra Zero of the thesis (SPEC §2).
pub fn zebra_zero_model() -> StoredRobot {
    let chain = chain::zebra_zero();
    StoredRobot {
        name: ZEBRA_ZERO.into(),
        convention: chain.convention,
        joints: chain
            .joints
            .iter()
            .cloned()
            .map(crate::db::records::StoredJoint)
            .collect(),
        base: None,
        tool: None,
    }
}

fn builtin() -> RobotEntry {
    RobotEntry {
        id: ZEBRA_ZERO.into(),
        builtin: true,
        created_at: None,
        model: zebra_zero_model(),
    }
}

fn entry(r: &RobotRecord) -> Result<RobotEntry> {
    let model = r
        .model
        .get("model")
        .map_err(|e| Error::Internal(format!("stored robot {}: {e}", r.id)))?;
    Ok(RobotEntry {
        id: r.id.clone(),
        builtin: false,
        created_at: Some(r.created_at),
        model,
    })
}

/// A stored robot the caller may see (built-ins are everyone's; a created
/// robot is its cell's), or 404.
pub async fn get(app: &App, caller: &Caller, id: &str) -> Result<RobotEntry> {
    if id == ZEBRA_ZERO {
        return Ok(builtin());
    }
    match app.db.get_robot(id).await? {
        Some(rec) if caller.sees(rec.cell_id.as_deref()) => entry(&rec),
        _ => Err(Error::NotFound {
            what: "robot",
            id: id.to_string(),
        }),
    }
}

/// The robots the caller may see: the built-ins first, then stored ones by
/// creation time.
pub async fn list(app: &App, caller: &Caller) -> Result<Vec<RobotEntry>> {
    let mut robots = vec![builtin()];
    for r in app.db.list_robots(caller.list_filter()).await? {
        robots.push(entry(&r)?);
    }
    Ok(robots)
}

/// Stores a model (already checked to make a chain) for the caller's cell.
pub async fn create(app: &App, caller: &Caller, model: StoredRobot) -> Result<RobotEntry> {
    let rec = RobotRecord {
        id: db::new_id("rob"),
        name: model.name.clone(),
        model: Stored::new(&model).map_err(|e| Error::Internal(e.to_string()))?,
        created_at: db::now_ms(),
        cell_id: caller.cell.clone(),
        created_by: caller.created_by(),
    };
    app.db.insert_robot(&rec).await?;
    entry(&rec)
}

/// The owner of a stored robot (`Some(cell)`, `cell` `None` for the
/// admin's), or `None` if there is no such robot.
pub async fn owner_of(app: &App, id: &str) -> Result<Option<Option<String>>> {
    Ok(app.db.robot_owner(id).await?)
}

/// What a request's `robot` names.
#[allow(clippy::large_enum_variant)] // made once per request
#[derive(Debug, Clone)]
pub enum RobotSource {
    /// Id of a stored or built-in robot.
    Id(String),
    /// An inline model, with its chain (checked when the request was read).
    Model(StoredRobot, Chain),
}

/// A robot reference resolved: the id it had (if any), its model, its chain.
#[derive(Debug, Clone)]
pub struct Resolved {
    pub id: Option<String>,
    pub model: StoredRobot,
    pub chain: Chain,
}

/// Resolves a robot id (one the caller may see) or inline model; `field`
/// names the request member.
pub async fn resolve(
    app: &App,
    caller: &Caller,
    source: RobotSource,
    field: &str,
) -> Result<Resolved> {
    match source {
        RobotSource::Model(model, chain) => Ok(Resolved {
            id: None,
            model,
            chain,
        }),
        RobotSource::Id(id) => {
            let model = get(app, caller, &id).await?.model;
            let chain = model
                .chain()
                .map_err(|e| crate::session::Error::Core(e).within(field))?;
            Ok(Resolved {
                id: Some(id),
                model,
                chain,
            })
        }
    }
}
