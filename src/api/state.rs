//! What every handler and layer of the API shares: the use cases
//! ([`App`]), the configuration and the turns of measurement uploads.

use std::sync::Arc;

use crate::app::App;
use crate::config::Config;
use crate::db::Db;

use super::fair;

/// Shared state of the handlers.
#[derive(Clone)]
pub struct AppState {
    /// The use cases (database, CPU workers, caches, token check).
    pub app: App,
    pub config: Arc<Config>,
    /// Turns for measurement uploads (see [`fair`]).
    pub ingest: Arc<fair::FairGate>,
}

impl AppState {
    /// State over an open database.
    pub fn new(db: Db, config: Config) -> Self {
        let app = App::new(
            db,
            config.cpu_workers,
            config.queue_len(),
            config.admin_token.as_ref().map(|s| s.0.as_str()),
        );
        let ingest = fair::FairGate::with_reserve(
            config.ingest_concurrency,
            fair::URGENT_RESERVE,
            fair::INGEST_MAX_WAITING,
        );
        AppState {
            app,
            config: Arc::new(config),
            ingest,
        }
    }

    /// The database.
    pub fn db(&self) -> &Db {
        &self.app.db
    }
}

/// Marks a request that came in on the control listener: its uploads are
/// urgent by default ([`fair::CONTROL_URGENCY`]).
#[derive(Debug, Clone, Copy)]
pub struct ControlListener;
