//! The use cases of the service, one function each, over the storage
//! ([`crate::db`]) and the session layer ([`crate::session`]): what a
//! request asks for once its HTTP form is read (create a session, store a
//! batch, estimate, replan, advise, export, compute kinematics, ...).
//!
//! A use case loads what it needs, checks the caller's right to it, runs
//! the CPU-bound part on the bounded pool ([`cpu`]), stores the result and
//! returns domain records. It knows nothing of HTTP: the API layer
//! (`crate::api`) translates requests into calls here and the results and
//! [`Error`]s back into answers.
//!
//! Layers (data flows down): `api` → `app` → `session` and `db` → `core`.

use std::sync::Arc;

use crate::db::Db;

pub mod advice;
pub mod caller;
pub mod cameras;
pub mod cells;
pub mod cpu;
pub mod error;
pub mod estimates;
pub mod exports;
pub mod kinematics;
pub mod points;
pub mod replans;
pub mod robots;
pub mod sessions;
pub mod tokens;
pub mod trajectories;

pub use caller::{Caller, Scope};
pub use error::{Error, Result};

/// What the use cases share: the database, the CPU workers, the cache of
/// sessions' fixed parts, and the token check.
#[derive(Clone)]
pub struct App {
    pub db: Db,
    /// The CPU workers and their bounded queue.
    pub cpu: Arc<cpu::CpuQueue>,
    /// The fixed part of recently used sessions (uploads, estimates,
    /// replans, the owner check).
    pub fixed: Arc<sessions::FixedCache>,
    /// The admin token's hash (auth on) or open mode.
    pub tokens: Arc<tokens::Tokens>,
}

impl App {
    /// The use cases over an open database, with `workers` CPU workers and
    /// `queue` jobs waiting, and the admin token (`None`: open mode).
    pub fn new(db: Db, workers: usize, queue: usize, admin_token: Option<&str>) -> App {
        App {
            db,
            cpu: Arc::new(cpu::CpuQueue::new(workers, queue)),
            fixed: Arc::default(),
            tokens: Arc::new(tokens::Tokens::new(admin_token)),
        }
    }

    /// Runs CPU-bound `f` on the blocking pool once a worker is free.
    pub async fn compute<T, F>(&self, f: F) -> Result<T>
    where
        F: FnOnce() -> Result<T> + Send + 'static,
        T: Send + 'static,
    {
        self.cpu.run(f).await
    }
}

/// Milliseconds since the Unix epoch.
pub fn now_ms() -> i64 {
    crate::db::now_ms()
}
