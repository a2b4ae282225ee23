//! Where the database is: `--database URL` (API.md "Storage engines and
//! several instances").
//!
//! - `sqlite://PATH` (or `sqlite:PATH`): a SQLite file, created if missing;
//!   `sqlite://recal.db` is `./recal.db`, `sqlite:///var/lib/recal.db` an
//!   absolute path. A bare path (no scheme) means the same, as in v1.
//! - `postgres://user[:password]@host[:port]/db[?param=value&...]` (or
//!   `postgresql://`): a PostgreSQL database. The query parameters are
//!   libpq's as sqlx reads them (`sslmode`, `sslrootcert`, `sslcert`,
//!   `sslkey`, `host` for a socket directory, `port`, `dbname`, `user`,
//!   `password`, `application_name`, `options`); any other is ignored with a
//!   warning in the log.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// The default database: `sqlite://recal.db`.
pub const DEFAULT: &str = "sqlite://recal.db";

/// A database location, parsed from `--database`.
#[derive(Clone, PartialEq, Eq)]
pub enum Location {
    /// A SQLite file.
    Sqlite(PathBuf),
    /// A PostgreSQL URL, as given (it may hold a password: [`Location`]'s
    /// `Display` and `Debug` hide it).
    Postgres(String),
}

impl Default for Location {
    fn default() -> Location {
        Location::Sqlite(PathBuf::from("recal.db"))
    }
}

impl FromStr for Location {
    type Err = String;

    fn from_str(s: &str) -> Result<Location, String> {
        let s = s.trim();
        if s.is_empty() {
            return Err(
                "the database is empty: give a file path, sqlite://PATH or postgres://…".into(),
            );
        }
        if let Some(path) = s
            .strip_prefix("sqlite://")
            .or_else(|| s.strip_prefix("sqlite:"))
        {
            // `sqlite://PATH`; sqlx's query parameters (`?mode=…`) are not
            // taken: recal sets the connection's mode itself.
            if path.is_empty() {
                return Err(format!("{s}: no file after sqlite://"));
            }
            if path.contains('?') {
                return Err(format!(
                    "{s}: a SQLite location takes no parameters (recal sets the journal mode, sync and timeouts itself)"
                ));
            }
            return Ok(Location::Sqlite(PathBuf::from(path)));
        }
        let lower = s.to_ascii_lowercase();
        if lower.starts_with("postgres://") || lower.starts_with("postgresql://") {
            // Checked here, so a bad URL stops the start with its reason.
            sqlx::postgres::PgConnectOptions::from_str(s)
                .map_err(|e| format!("{}: {e}", redact(s)))?;
            return Ok(Location::Postgres(s.to_string()));
        }
        if let Some((scheme, _)) = s.split_once("://") {
            if !scheme.is_empty()
                && scheme
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
            {
                return Err(format!(
                    "{scheme}:// is not a database recal can use: give sqlite://PATH, postgres://… or a file path"
                ));
            }
        }
        Ok(Location::Sqlite(PathBuf::from(s)))
    }
}

impl Location {
    /// `sqlite` or `postgres`, as `GET /health` names the engine.
    pub fn engine(&self) -> &'static str {
        match self {
            Location::Sqlite(_) => "sqlite",
            Location::Postgres(_) => "postgres",
        }
    }
}

/// A URL with its password (if any) replaced by `***`.
fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    // The authority ends at the first '/', '?' or '#'; its user info at
    // the last '@' in it.
    let end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(end);
    let mut out = match authority.rsplit_once('@') {
        Some((user_info, host)) => match user_info.split_once(':') {
            Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
            None => format!("{scheme}://{user_info}@{host}"),
        },
        None => format!("{scheme}://{authority}"),
    };
    // A password given as a query parameter.
    match tail.split_once('?') {
        Some((path, query)) => {
            let query: Vec<String> = query
                .split('&')
                .map(|kv| match kv.split_once('=') {
                    Some((k, _)) if k.eq_ignore_ascii_case("password") => format!("{k}=***"),
                    _ => kv.to_string(),
                })
                .collect();
            out.push_str(path);
            out.push('?');
            out.push_str(&query.join("&"));
        }
        None => out.push_str(tail),
    }
    out
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Sqlite(p) => write!(f, "sqlite://{}", p.display()),
            Location::Postgres(url) => f.write_str(&redact(url)),
        }
    }
}

impl fmt::Debug for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Location({self})")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sqlite(s: &str) -> Location {
        Location::Sqlite(PathBuf::from(s))
    }

    #[test]
    fn paths_and_sqlite_urls_are_files() {
        assert_eq!("recal.db".parse::<Location>().unwrap(), sqlite("recal.db"));
        assert_eq!(
            "./data/r.db".parse::<Location>().unwrap(),
            sqlite("./data/r.db")
        );
        assert_eq!(
            "/var/lib/recal/recal.db".parse::<Location>().unwrap(),
            sqlite("/var/lib/recal/recal.db")
        );
        assert_eq!(
            "sqlite://recal.db".parse::<Location>().unwrap(),
            sqlite("recal.db")
        );
        assert_eq!(
            "sqlite:///var/r.db".parse::<Location>().unwrap(),
            sqlite("/var/r.db")
        );
        assert_eq!("sqlite:r.db".parse::<Location>().unwrap(), sqlite("r.db"));
        assert_eq!(DEFAULT.parse::<Location>().unwrap(), Location::default());
        assert!("sqlite://".parse::<Location>().is_err());
        assert!("sqlite://r.db?mode=ro".parse::<Location>().is_err());
        assert!("".parse::<Location>().is_err());
    }

    #[test]
    fn postgres_urls_are_checked_and_their_passwords_hidden() {
        for url in [
            "postgres://recal:s3cret@db.example:5433/recal?sslmode=require",
            "postgresql://recal:s3cret@db.example/recal",
            "POSTGRES://recal:s3cret@localhost/recal",
        ] {
            let l: Location = url.parse().unwrap();
            assert_eq!(l, Location::Postgres(url.into()));
            assert_eq!(l.engine(), "postgres");
            let shown = format!("{l} {l:?}");
            assert!(!shown.contains("s3cret"), "{shown}");
            assert!(shown.contains("recal:***@"), "{shown}");
        }
        let l: Location = "postgres://recal@h/db?password=s3cret&sslmode=disable"
            .parse()
            .unwrap();
        assert_eq!(
            l.to_string(),
            "postgres://recal@h/db?password=***&sslmode=disable"
        );
        assert!("postgres://h/db?sslmode=sometimes"
            .parse::<Location>()
            .is_err());
        assert!("postgres://h:notaport/db".parse::<Location>().is_err());
        let e = "mysql://h/db".parse::<Location>().unwrap_err();
        assert!(e.contains("mysql://"), "{e}");
    }
}
