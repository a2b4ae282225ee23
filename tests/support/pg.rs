//! PostgreSQL for the integration tests.
//!
//! With `RECAL_TEST_POSTGRES=postgres://user@host:port/db` (a cluster's
//! URL, on a database the user may connect to and a user that may create
//! databases; `bash .ci/run` starts a throwaway cluster and sets it), every
//! test's server runs on a fresh database of its own on that cluster,
//! dropped when the test's store is. Without it the tests run on SQLite.

#![allow(dead_code)]

use sqlx::Connection;

/// The variable naming the cluster.
pub const ENV: &str = "RECAL_TEST_POSTGRES";

/// The cluster's URL, when the tests run on PostgreSQL.
pub fn cluster() -> Option<String> {
    std::env::var(ENV).ok().filter(|u| !u.trim().is_empty())
}

/// The cluster's URL, for a test that needs PostgreSQL (a clear failure
/// when it is missing, never a silent pass).
pub fn require_cluster(what: &str) -> String {
    cluster().unwrap_or_else(|| {
        panic!(
            "{what} needs PostgreSQL: set {ENV}=postgres://user@host:port/db (a cluster where the user may \
             create databases); `bash .ci/run` starts one and runs the PostgreSQL-only tests with it"
        )
    })
}

/// `url` with its database replaced by `db`.
pub fn url_of(url: &str, db: &str) -> String {
    let (scheme, rest) = url.split_once("://").expect("a postgres:// URL");
    let (rest, query) = match rest.split_once('?') {
        Some((r, q)) => (r, Some(q)),
        None => (rest, None),
    };
    let authority = rest.split_once('/').map_or(rest, |(a, _)| a);
    let mut out = format!("{scheme}://{authority}/{db}");
    if let Some(q) = query {
        out.push('?');
        out.push_str(q);
    }
    out
}

/// A database of its own on the cluster, dropped with this value.
pub struct TestDatabase {
    cluster: String,
    pub name: String,
    /// The database's URL (what `--database` takes).
    pub url: String,
}

fn fresh_name() -> String {
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("recal_t_{}_{n}_{nanos:x}", std::process::id())
}

/// Runs `f` to completion on a runtime of its own, on a thread of its own
/// (callable from a test's runtime as from a plain test).
pub fn block_on<T: Send + 'static>(f: impl std::future::Future<Output = T> + Send + 'static) -> T {
    std::thread::spawn(move || {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime")
            .block_on(f)
    })
    .join()
    .expect("the PostgreSQL helper's thread")
}

impl TestDatabase {
    /// A new empty database on `cluster`.
    pub async fn create(cluster: &str) -> TestDatabase {
        let name = fresh_name();
        let mut c = sqlx::PgConnection::connect(cluster)
            .await
            .unwrap_or_else(|e| panic!("cannot connect to {ENV}'s cluster: {e}"));
        // template0 takes no connections, so databases can be made from it
        // by several tests at once.
        sqlx::query(&format!("CREATE DATABASE {name} TEMPLATE template0"))
            .execute(&mut c)
            .await
            .unwrap_or_else(|e| panic!("CREATE DATABASE {name}: {e}"));
        let _ = c.close().await;
        TestDatabase {
            url: url_of(cluster, &name),
            cluster: cluster.to_string(),
            name,
        }
    }

    /// [`TestDatabase::create`] from synchronous code.
    pub fn create_blocking(cluster: &str) -> TestDatabase {
        let cluster = cluster.to_string();
        block_on(async move { TestDatabase::create(&cluster).await })
    }

    /// A connection to the database.
    pub async fn connect(&self) -> sqlx::PgConnection {
        sqlx::PgConnection::connect(&self.url)
            .await
            .unwrap_or_else(|e| panic!("connect to {}: {e}", self.name))
    }
}

impl Drop for TestDatabase {
    fn drop(&mut self) {
        let (cluster, name) = (self.cluster.clone(), self.name.clone());
        // Servers still connected (one killed a moment ago) are let go.
        block_on(async move {
            if let Ok(mut c) = sqlx::PgConnection::connect(&cluster).await {
                let _ = sqlx::query(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
                    .execute(&mut c)
                    .await;
                let _ = c.close().await;
            }
        });
    }
}
