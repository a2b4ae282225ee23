//! Service configuration: flags and environment (`RECAL_*`).

use std::path::PathBuf;
use std::time::Duration;

use crate::db::Location;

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
    /// thread (SQLite's; on PostgreSQL durable writes are the database
    /// server's) and the control listener's threads (Linux only). A negative
    /// value runs them ahead of the other clients' request handlers and of
    /// other programs on busy cores; it needs CAP_SYS_NICE (e.g. root with
    /// `docker run --cap-add SYS_NICE`), and the server refuses to start (exit 2) when
    /// the value cannot be set. Unset: the threads keep the process's.
    #[arg(long, env = "RECAL_CRITICAL_NICE", allow_hyphen_values = true,
          value_parser = clap::value_parser!(i32).range(-20..=19))]
    pub critical_nice: Option<i32>,
    /// Real-time priority (1 to 99) for the control listener's threads
    /// (its own and its CPU threads; Linux only): they run in the
    /// `SCHED_FIFO` class, so one that wakes takes a core at once from the
    /// request handlers and other programs, as a robot's control software
    /// runs. The writer and the WAL's sync thread keep `--critical-nice`.
    /// Needs CAP_SYS_NICE and a real-time budget (a container's
    /// `--cpu-rt-runtime` where the host limits it); the server refuses to
    /// start (exit 2) when it cannot be set. Unset: the threads keep the
    /// process's class.
    #[arg(long, env = "RECAL_CRITICAL_REALTIME", value_name = "PRIORITY",
          value_parser = clap::value_parser!(i32).range(1..=99))]
    pub critical_realtime: Option<i32>,
    /// The database: `sqlite://PATH` or a bare file path (SQLite, created
    /// if missing; one recal process per file), or
    /// `postgres://user[:password]@host[:port]/db[?sslmode=…]` (also
    /// `postgresql://`; the database must exist; any number of recal
    /// instances may share it). Default `sqlite://recal.db`. v1's
    /// `RECAL_DATABASE` is read too when neither this flag nor
    /// `RECAL_DATABASE_URL` is set.
    #[arg(long, env = "RECAL_DATABASE_URL", value_name = "URL")]
    pub database: Option<Location>,
    /// Longest wait for a database connection (a new one included), e.g.
    /// `2s`, `500ms` or `2` (seconds): when the database cannot be reached,
    /// requests that need it are answered 503 `database_unavailable` within
    /// it.
    #[arg(long, env = "RECAL_DATABASE_TIMEOUT", default_value = "2s",
          value_parser = parse_timeout, value_name = "DURATION")]
    pub database_timeout: Duration,
    /// Most connections this instance opens to PostgreSQL (each instance
    /// has its own pool; keep their sum under the server's
    /// `max_connections`). Not used with SQLite.
    #[arg(long, env = "RECAL_DATABASE_POOL", default_value_t = crate::db::DEFAULT_POOL,
          value_parser = clap::value_parser!(u32).range(2..=1000))]
    pub database_pool: u32,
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

/// A duration given as `2s`, `500ms`, `1m` or a bare number of seconds
/// (`2`, `0.5`); more than zero, at most an hour.
fn parse_timeout(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let d = match s.parse::<f64>() {
        Ok(secs) if secs.is_finite() && secs > 0.0 && secs <= 3600.0 => {
            Duration::from_secs_f64(secs)
        }
        Ok(_) => return Err(format!("{s}: give more than 0 and at most 3600 seconds")),
        Err(_) => humantime::parse_duration(s).map_err(|e| format!("{s}: {e} (e.g. 2s, 500ms)"))?,
    };
    if d.is_zero() || d > Duration::from_secs(3600) {
        return Err(format!("{s}: give more than 0 and at most an hour"));
    }
    Ok(d)
}

impl Config {
    /// The database to open: `--database` / `RECAL_DATABASE_URL`, else
    /// v1's `RECAL_DATABASE`, else `sqlite://recal.db` (see
    /// [`Config::resolve_database`]).
    pub fn location(&self) -> Location {
        self.database.clone().unwrap_or_default()
    }

    /// How to open the database.
    pub fn db_options(&self) -> crate::db::Options {
        crate::db::Options {
            timeout: self.database_timeout,
            pool: self.database_pool,
        }
    }

    /// Takes v1's `RECAL_DATABASE` (`alias`) when neither `--database` nor
    /// `RECAL_DATABASE_URL` gave the database. Both variables set to
    /// different databases is an error saying to keep one (`url` is
    /// `RECAL_DATABASE_URL`'s value).
    pub fn resolve_database(
        &mut self,
        url: Option<String>,
        alias: Option<String>,
    ) -> Result<(), String> {
        let alias = alias.filter(|a| !a.trim().is_empty());
        let Some(alias) = alias else { return Ok(()) };
        let from_alias: Location = alias.parse().map_err(|e| format!("RECAL_DATABASE: {e}"))?;
        if let Some(url) = url.filter(|u| !u.trim().is_empty()) {
            let from_url: Location = url
                .parse()
                .map_err(|e| format!("RECAL_DATABASE_URL: {e}"))?;
            if from_url != from_alias {
                return Err(format!(
                    "RECAL_DATABASE_URL ({from_url}) and RECAL_DATABASE ({from_alias}) name different databases: keep one (RECAL_DATABASE is v1's name of RECAL_DATABASE_URL)"
                ));
            }
        }
        if self.database.is_none() {
            self.database = Some(from_alias);
        }
        Ok(())
    }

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
    /// A configuration for tests: the given SQLite file, any free port.
    pub fn for_database(database: PathBuf) -> Self {
        Config::for_location(Location::Sqlite(database))
    }

    /// A configuration for tests: the given database, any free port.
    pub fn for_location(database: Location) -> Self {
        Config {
            listen: "127.0.0.1:0".into(),
            control_listen: None,
            critical_nice: None,
            critical_realtime: None,
            database: Some(database),
            database_timeout: crate::db::DEFAULT_TIMEOUT,
            database_pool: crate::db::DEFAULT_POOL,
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cmd {
        #[command(flatten)]
        config: Config,
    }

    fn parse(args: &[&str]) -> Result<Config, clap::Error> {
        Cmd::try_parse_from(std::iter::once("serve").chain(args.iter().copied())).map(|c| c.config)
    }

    #[test]
    fn the_database_defaults_to_sqlite_and_takes_v1_s_variable() {
        // (The environment of the test process may hold RECAL_DATABASE_URL
        // only if a developer set it; these cases pass the flag or read no
        // variable through clap.)
        let mut c = parse(&["--database", "/tmp/x.db"]).unwrap();
        assert_eq!(c.location(), Location::Sqlite("/tmp/x.db".into()));
        c.resolve_database(None, Some("/tmp/other.db".into()))
            .unwrap();
        assert_eq!(
            c.location(),
            Location::Sqlite("/tmp/x.db".into()),
            "the flag wins"
        );

        let mut c = Config::for_database("a.db".into());
        c.database = None;
        assert_eq!(c.location(), Location::default());
        c.resolve_database(None, Some("sqlite:///var/lib/recal/recal.db".into()))
            .unwrap();
        assert_eq!(
            c.location(),
            Location::Sqlite("/var/lib/recal/recal.db".into())
        );

        let mut c = Config::for_database("a.db".into());
        c.database = None;
        let e = c
            .resolve_database(Some("postgres://h/db".into()), Some("/tmp/r.db".into()))
            .unwrap_err();
        assert!(e.contains("keep one"), "{e}");
        c.resolve_database(Some("/tmp/r.db".into()), Some("sqlite:///tmp/r.db".into()))
            .unwrap();
    }

    #[test]
    fn database_flags_parse_and_refuse_what_they_cannot_use() {
        let c = parse(&[
            "--database",
            "postgres://recal:pw@db:5432/recal?sslmode=disable",
            "--database-timeout",
            "500ms",
            "--database-pool",
            "8",
        ])
        .unwrap();
        assert_eq!(c.location().engine(), "postgres");
        assert_eq!(c.db_options().timeout, Duration::from_millis(500));
        assert_eq!(c.db_options().pool, 8);
        assert_eq!(
            parse(&["--database-timeout", "3"])
                .unwrap()
                .database_timeout,
            Duration::from_secs(3)
        );
        assert_eq!(parse(&[]).unwrap().database_timeout, Duration::from_secs(2));
        for bad in [
            vec!["--database", "mysql://h/db"],
            vec!["--database-timeout", "0"],
            vec!["--database-timeout", "soon"],
            vec!["--database-pool", "0"],
        ] {
            assert!(parse(&bad).is_err(), "{bad:?}");
        }
    }
}
