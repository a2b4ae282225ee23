//! Service configuration: flags and environment (`RECAL_*`).

use std::path::PathBuf;

/// Default body limit (bytes).
pub const DEFAULT_MAX_BODY_BYTES: usize = 8 * 1024 * 1024;

/// What `recal serve` runs with.
#[derive(Debug, Clone, clap::Args)]
pub struct Config {
    /// Address to listen on (`host:port`; port 0 picks a free one).
    #[arg(long, env = "RECAL_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: String,
    /// SQLite database file, created if missing.
    #[arg(long, env = "RECAL_DATABASE", default_value = "./recal.db")]
    pub database: PathBuf,
    /// Largest request body accepted (bytes); larger ones get 413.
    #[arg(long, env = "RECAL_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Estimations run at once on the blocking pool (default: the cores).
    #[arg(long, env = "RECAL_CPU_WORKERS", default_value_t = default_workers())]
    pub cpu_workers: usize,
}

fn default_workers() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2)
}

impl Config {
    /// A configuration for tests: the given database, any free port.
    pub fn for_database(database: PathBuf) -> Self {
        Config {
            listen: "127.0.0.1:0".into(),
            database,
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            cpu_workers: default_workers(),
        }
    }
}
