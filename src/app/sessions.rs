//! Calibration sessions: creating and listing them, storing their
//! measurement batches, estimating, and the cache of what of a session
//! never changes ([`FixedCache`]).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use nalgebra::Vector3;

use crate::db::writer::Lane;
use crate::db::{
    self, BatchOutcome, Counts, EstimateRecord, SessionRecord, SessionView, Stored, StoredCamera,
    StoredEstimate, StoredGrid, StoredSetup,
};
use crate::session::{
    self, Acceptance, EstimateParams, Estimated, Frame, Method, Rejection, Sample, SessionSpec,
    Setup,
};

use super::caller::Caller;
use super::robots::{self, RobotSource};
use super::{App, Error, Result};

/// Most samples in one batch.
pub const MAX_BATCH_SAMPLES: usize = 100_000;
/// Most grid points of a session.
pub const MAX_GRID_POINTS: usize = 100_000;
/// Most items of one list answer (sessions, estimates): `limit` is 1 to
/// this.
pub const MAX_LIST: i64 = 1000;

/// A session as stored, with what it is read back from its record.
pub struct Loaded {
    pub record: SessionRecord,
    pub spec: SessionSpec,
}

/// Most sessions whose fixed part [`FixedCache`] keeps.
pub const FIXED_CACHE: usize = 4096;

/// What of a session never changes once it is created: its parsed spec
/// (method, robot, grid, camera, the method's own members), its robot's
/// name, its acceptance criteria and its cell.
#[derive(Debug)]
pub struct Fixed {
    pub spec: SessionSpec,
    /// The name of the session's robot model.
    pub robot_name: String,
    pub acceptance: Option<Acceptance>,
    /// The owning cell (`None`: the admin's).
    pub cell: Option<String>,
}

/// The fixed part of recently used sessions, for the uploads, estimates
/// and replans: they need not read and parse it again. Nothing of it
/// changes after the session is created, so an entry never goes stale.
#[derive(Debug, Default)]
pub struct FixedCache {
    map: Mutex<HashMap<String, Arc<Fixed>>>,
}

impl FixedCache {
    fn get(&self, id: &str) -> Option<Arc<Fixed>> {
        self.map.lock().ok()?.get(id).cloned()
    }

    fn put(&self, id: &str, fixed: Arc<Fixed>) {
        if let Ok(mut map) = self.map.lock() {
            if map.len() >= FIXED_CACHE {
                map.clear();
            }
            map.insert(id.to_string(), fixed);
        }
    }
}

fn unknown_session(id: &str) -> Error {
    Error::NotFound {
        what: "session",
        id: id.to_string(),
    }
}

fn to_json<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| Error::internal("serialising", e))
}

fn stored<T: serde::Serialize + serde::de::DeserializeOwned>(v: &T) -> Result<Stored<T>> {
    Stored::new(v).map_err(|e| Error::internal("serialising", e))
}

/// The owner of a session (`Some(cell)`, `cell` `None` for the admin's),
/// or `None` if there is no such session: from the cache when the session
/// is in it (as it is once it has been uploaded to or estimated), else one
/// read.
pub async fn owner_of(app: &App, id: &str) -> Result<Option<Option<String>>> {
    if let Some(fixed) = app.fixed.get(id) {
        return Ok(Some(fixed.cell.clone()));
    }
    Ok(app.db.session_owner(id).await?)
}

/// The fixed part of a session, from the cache or the database, or 404.
pub async fn fixed_of(app: &App, id: &str) -> Result<Arc<Fixed>> {
    if let Some(fixed) = app.fixed.get(id) {
        return Ok(fixed);
    }
    let loaded = load(app, id).await?;
    let fixed = Arc::new(Fixed {
        spec: loaded.spec,
        robot_name: loaded.record.robot.get("robot")?.name,
        acceptance: loaded.record.acceptance,
        cell: loaded.record.cell_id,
    });
    app.fixed.put(id, fixed.clone());
    Ok(fixed)
}

/// Loads a session or 404.
pub async fn load(app: &App, id: &str) -> Result<Loaded> {
    let record = app
        .db
        .get_session(id)
        .await?
        .ok_or_else(|| unknown_session(id))?;
    let spec = record.spec()?;
    Ok(Loaded { record, spec })
}

/// What `GET /v1/sessions/{id}` shows of a session, or 404.
pub async fn view(app: &App, id: &str) -> Result<SessionView> {
    app.db
        .session_view(id)
        .await?
        .ok_or_else(|| unknown_session(id))
}

/// Sessions the caller may see, newest first, at most `limit` (1 to 1000).
pub async fn list(app: &App, caller: &Caller, limit: i64) -> Result<Vec<SessionRecord>> {
    if !(1..=MAX_LIST).contains(&limit) {
        return Err(Error::invalid("limit", format!("must be 1 to {MAX_LIST}")));
    }
    Ok(app.db.list_sessions(limit, caller.list_filter()).await?)
}

/// A new session as the request gives it, each part already read.
#[derive(Debug, Clone)]
pub struct NewSession {
    pub robot: RobotSource,
    pub method: Method,
    pub label: Option<String>,
    /// Grid points in E_b (mm), checked.
    pub grid: Option<StoredGrid>,
    /// The camera, checked.
    pub camera: Option<StoredCamera>,
    /// The cameras of a session created with `cameras`, each checked.
    pub cameras: Option<Vec<StoredCamera>>,
    pub acceptance: Option<Acceptance>,
    /// The members only some methods take (`refine`), read by the
    /// method's own check.
    pub setup: Setup,
}

/// Creates a session for the caller's cell; the session as stored.
pub async fn create(app: &App, caller: &Caller, new: NewSession) -> Result<SessionView> {
    let robot = robots::resolve(app, caller, new.robot, "robot").await?;
    let cameras = match (&new.camera, &new.cameras) {
        (Some(_), Some(_)) => {
            return Err(Error::invalid(
                "cameras",
                "give either `camera` (one camera) or `cameras` (a list), not both",
            ))
        }
        (Some(c), None) => vec![c
            .camera_or_unposed()
            .map_err(|e| session::Error::Core(e).within("camera"))?],
        (None, Some(list)) => list
            .iter()
            .enumerate()
            .map(|(i, c)| {
                c.camera_or_unposed()
                    .map_err(|e| session::Error::Core(e).within(&format!("cameras[{i}]")))
            })
            .collect::<std::result::Result<Vec<_>, _>>()?,
        (None, None) => Vec::new(),
    };
    let mut setup = new.setup.clone();
    setup.several_cameras = new.cameras.is_some();
    let spec = SessionSpec {
        method: new.method,
        chain: robot.chain,
        grid: new
            .grid
            .as_ref()
            .map(|g| g.iter().copied().map(Vector3::from).collect()),
        cameras,
        setup: setup.clone(),
    };
    let module = new.method.module();
    for (member, given) in [
        ("refine", new.setup.refine.is_some()),
        ("marker", new.setup.marker.is_some()),
        ("cameras", new.cameras.is_some()),
    ] {
        if given && !module.takes().contains(&member) {
            let takers: Vec<&str> = Method::ALL
                .iter()
                .filter(|m| m.module().takes().contains(&member))
                .map(|m| m.as_str())
                .collect();
            return Err(Error::invalid(
                member,
                format!("only {} sessions take it", takers.join(" and ")),
            ));
        }
    }
    if !new.method.module().takes_camera_without_pose() {
        if let Some(i) = spec.cameras.iter().position(|c| !c.pose_given) {
            let member = match new.cameras {
                Some(_) => format!("cameras[{i}].pose"),
                None => "camera.pose".to_string(),
            };
            return Err(Error::invalid(
                member,
                format!(
                    "is required for sessions of method `{}` (a camera-calibration session finds it)",
                    new.method
                ),
            ));
        }
    }
    module.check_session(&spec)?;
    let record = SessionRecord {
        id: db::new_id("ses"),
        method: new.method.as_str().to_string(),
        label: new.label,
        robot_id: robot.id,
        robot: stored(&robot.model)?,
        grid: new.grid.as_ref().map(stored).transpose()?,
        camera: new.camera.as_ref().map(stored).transpose()?,
        created_at: db::now_ms(),
        cell_id: caller.cell.clone(),
        created_by: caller.created_by(),
        acceptance: new.acceptance,
        setup: (!setup.is_empty())
            .then(|| stored(&StoredSetup::of(&setup, new.cameras.as_deref())))
            .transpose()?,
    };
    app.db.insert_session(&record).await?;
    view(app, &record.id).await
}

/// A batch of measurements to store: its samples (all in one frame), the
/// `Idempotency-Key` and the fingerprint of the body it came in, and the
/// writer's lane (urgent uploads go ahead of the others).
#[derive(Debug, Clone)]
pub struct Upload {
    pub key: Option<String>,
    /// Hex SHA-256 of the request body as parsed (format and key order do
    /// not matter).
    pub fingerprint: String,
    pub frame: Frame,
    pub samples: Vec<Sample>,
    pub lane: Lane,
}

/// Stores a batch: every sample is checked against the session first, and
/// all are stored or none. `respond` renders the answer from the batch id
/// and the session's counts (it is stored with the idempotency key, so a
/// retry gets it back as it was).
pub async fn upload(
    app: &App,
    caller: &Caller,
    id: &str,
    upload: Upload,
    respond: impl Fn(&str, Counts) -> String + Send + Sync + 'static,
) -> Result<BatchOutcome> {
    let fixed = fixed_of(app, id).await?;
    let spec = &fixed.spec;
    if upload.samples.is_empty() {
        return Err(Error::invalid("samples", "must hold at least one sample"));
    }
    if upload.samples.len() > MAX_BATCH_SAMPLES {
        return Err(Error::invalid(
            "samples",
            format!("at most {MAX_BATCH_SAMPLES} samples per batch"),
        ));
    }
    for (i, s) in upload.samples.iter().enumerate() {
        spec.check_sample(&format!("samples[{i}]"), s)?;
    }
    let outcome = app
        .db
        .store_batch(
            upload.lane,
            id,
            upload.key.as_deref(),
            &upload.fingerprint,
            upload.frame,
            &upload.samples,
            spec.pairing(),
            caller.created_by(),
            respond,
        )
        .await?;
    if let BatchOutcome::Conflict = outcome {
        return Err(Error::IdempotencyConflict(upload.key.unwrap_or_default()));
    }
    Ok(outcome)
}

/// What an answer is rendered with besides the estimate: the new
/// estimate's id and time, and the session's robot name (a calibrated
/// robot is named after it).
#[derive(Debug, Clone)]
pub struct Rendering<'a> {
    pub id: &'a str,
    pub created_at: i64,
    pub robot_name: &'a str,
}

/// Estimates from the session's measurements with the options `params`
/// and stores the estimate (with `request`, the options as given, for the
/// record). `render` makes the answer from the new estimate's id and time,
/// the result and the rejections; it is stored as it is and returned.
pub async fn estimate(
    app: &App,
    caller: &Caller,
    id: &str,
    params: EstimateParams,
    request: String,
    render: impl FnOnce(&Rendering<'_>, &Estimated, &[Rejection]) -> Result<String>,
) -> Result<String> {
    let fixed = fixed_of(app, id).await?;
    let mut opts = params.resolve(&fixed.spec)?;
    let acceptance = fixed.acceptance.unwrap_or_default();
    opts.model_level = acceptance.model_level();
    // The estimators use the latest sample of each point and frame
    // (`SessionSpec::latest`): read only those, in one query; a method
    // whose samples share labels (tcp's touches) reads them all.
    let samples = if fixed.spec.method.module().every_sample(&fixed.spec) {
        app.db.samples(id).await?
    } else {
        app.db.latest_samples(id).await?
    };
    let spec = fixed.clone();
    let (result, rejections) = app
        .compute(move || {
            let r = session::estimate_any(&spec.spec, &samples, &opts)?;
            let rejections = acceptance.judge(&r);
            Ok((r, rejections))
        })
        .await?;
    let est_id = db::new_id("est");
    let now = db::now_ms();
    let robot_name = calibrated_name(&fixed.robot_name);
    let answer = render(
        &Rendering {
            id: &est_id,
            created_at: now,
            robot_name: &robot_name,
        },
        &result,
        &rejections,
    )?;
    app.db
        .insert_estimate(&EstimateRecord {
            id: est_id,
            session_id: id.to_string(),
            created_at: now,
            created_by: caller.created_by(),
            request,
            answer: answer.clone(),
            estimate: StoredEstimate::of(&result, &rejections, &robot_name),
        })
        .await?;
    Ok(answer)
}

/// The name of a robot calibrated from the model `nominal`: `"<nominal>
/// (calibrated)"`, cut to the longest name a robot may have.
pub fn calibrated_name(nominal: &str) -> String {
    const SUFFIX: &str = " (calibrated)";
    let keep = session::MAX_NAME - SUFFIX.chars().count();
    let base: String = nominal.chars().take(keep).collect();
    format!("{}{SUFFIX}", base.trim_end())
}

/// JSON of a value, for answers rendered by the API.
pub fn json<T: serde::Serialize>(v: &T) -> Result<String> {
    to_json(v)
}
