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
    /// A second address (`host:port`), for a cell's control loop: its
    /// connections are served by a thread of their own, away from the
    /// load of the other clients, and its uploads are urgent (as with
    /// `Priority: u=1`) unless their `Priority` says otherwise. Same API,
    /// same tokens.
    #[arg(long, env = "RECAL_CONTROL_LISTEN")]
    pub control_listen: Option<String>,
    /// Nice value (-20 to 19) for the threads every durable write and the
    /// control listener's requests go through: the writer, the WAL's sync
    /// thread and the control listener's threads (Linux only). A negative
    /// value runs them ahead of the other clients' request handlers and of
    /// other programs on busy cores; it needs CAP_SYS_NICE (e.g. root with
    /// `docker run --cap-add SYS_NICE`), and the server refuses to start (exit 2) when
    /// the value cannot be set. Unset: the threads keep the process's.
    #[arg(long, env = "RECAL_CRITICAL_NICE", allow_hyphen_values = true,
          value_parser = clap::value_parser!(i32).range(-20..=19))]
    pub critical_nice: Option<i32>,
    /// SQLite database file, created if missing.
    #[arg(long, env = "RECAL_DATABASE", default_value = "./recal.db")]
    pub database: PathBuf,
    /// Largest request body accepted (bytes); larger ones get 413.
    #[arg(long, env = "RECAL_MAX_BODY_BYTES", default_value_t = DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Estimations run at once on the blocking pool (default: the cores).
    #[arg(long, env = "RECAL_CPU_WORKERS", default_value_t = default_workers())]
    pub cpu_workers: usize,
    /// CPU jobs that may wait for a worker (default: 4 per worker); a
    /// request finding the queue full is answered 503 `overloaded` at once.
    #[arg(long, env = "RECAL_QUEUE")]
    pub queue: Option<usize>,
    /// Measurement uploads in work at once; the others wait their turn
    /// (bodies unread), the most urgent first (`Priority: u=0..7`, RFC
    /// 9218), then fairly by session.
    #[arg(long, env = "RECAL_INGEST_CONCURRENCY", default_value_t = DEFAULT_INGEST_CONCURRENCY)]
    pub ingest_concurrency: usize,
    /// Longest a request may take, body upload included (seconds); then it
    /// is answered 408 `request_timeout`.
    #[arg(long, env = "RECAL_REQUEST_TIMEOUT", default_value_t = DEFAULT_REQUEST_TIMEOUT_SECS)]
    pub request_timeout: u64,
    /// File holding the admin token (for container secrets); see also
    /// `RECAL_ADMIN_TOKEN`. Without an admin token recal runs open, on a
    /// loopback address only.
    #[arg(long, env = "RECAL_ADMIN_TOKEN_FILE")]
    pub admin_token_file: Option<PathBuf>,
    /// The admin token itself, from `RECAL_ADMIN_TOKEN` or the file (never
    /// a flag: it would show in the process list). Filled by
    /// [`Config::load_admin_token`].
    #[arg(skip)]
    pub admin_token: Option<Secret>,
}

/// Default of [`Config::ingest_concurrency`].
pub const DEFAULT_INGEST_CONCURRENCY: usize = 32;

/// Default request timeout (s).
pub const DEFAULT_REQUEST_TIMEOUT_SECS: u64 = 60;

/// Shortest admin token accepted.
pub const MIN_ADMIN_TOKEN_LEN: usize = 16;

/// A secret string whose `Debug` does not show it.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(pub String);

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(..)")
    }
}

impl Config {
    /// Jobs that may wait for a CPU worker.
    pub fn queue_len(&self) -> usize {
        self.queue.unwrap_or(4 * self.cpu_workers.max(1))
    }

    /// Reads the admin token from `RECAL_ADMIN_TOKEN` (`env_token`) or the
    /// token file, trimmed of surrounding white space. Both at once, an
    /// unreadable file or a token shorter than 16 characters is an error
    /// saying what to do.
    pub fn load_admin_token(&mut self, env_token: Option<String>) -> Result<(), String> {
        let from_env = env_token.filter(|t| !t.is_empty());
        let from_file =
            match &self.admin_token_file {
                None => None,
                Some(p) => Some(std::fs::read_to_string(p).map_err(|e| {
                    format!("cannot read the admin token file {}: {e}", p.display())
                })?),
            };
        let token = match (from_env, from_file) {
            (Some(_), Some(_)) => {
                return Err(
                    "both RECAL_ADMIN_TOKEN and an admin token file are set: keep one".into(),
                )
            }
            (Some(t), None) | (None, Some(t)) => Some(t.trim().to_string()),
            (None, None) => None,
        };
        if let Some(t) = &token {
            if t.chars().count() < MIN_ADMIN_TOKEN_LEN {
                return Err(format!(
                    "the admin token is shorter than {MIN_ADMIN_TOKEN_LEN} characters; use a long random one, e.g. `openssl rand -hex 32`"
                ));
            }
        }
        self.admin_token = token.map(Secret);
        Ok(())
    }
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
            control_listen: None,
            critical_nice: None,
            database,
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            cpu_workers: default_workers(),
            queue: None,
            ingest_concurrency: DEFAULT_INGEST_CONCURRENCY,
            request_timeout: DEFAULT_REQUEST_TIMEOUT_SECS,
            admin_token_file: None,
            admin_token: None,
        }
    }
}
