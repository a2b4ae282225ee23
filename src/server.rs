//! Start-up order: open the database, migrate, bind, serve, shut down.

use std::future::Future;

use crate::api::{self, AppState};
use crate::config::Config;
use crate::db::Db;

/// Errors of start-up.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("database {path}: {source}")]
    Database {
        path: String,
        #[source]
        source: sqlx::Error,
    },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("server: {0}")]
    Serve(#[from] std::io::Error),
}

/// Opens and migrates the database, binds, prints `listening on ADDR` on
/// stdout, and serves until `shutdown` resolves; in-flight requests finish.
pub async fn serve(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let db = Db::open(&config.database)
        .await
        .map_err(|source| ServeError::Database {
            path: config.database.display().to_string(),
            source,
        })?;
    let listener = tokio::net::TcpListener::bind(&config.listen)
        .await
        .map_err(|source| ServeError::Bind {
            addr: config.listen.clone(),
            source,
        })?;
    let addr = listener.local_addr()?;
    tracing::info!(%addr, database = %config.database.display(), "recal listening");
    println!("listening on {addr}");
    let state = AppState::new(db.clone(), config);
    axum::serve(listener, api::router(state))
        .with_graceful_shutdown(shutdown)
        .await?;
    db.close().await;
    tracing::info!("recal stopped");
    Ok(())
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
