//! Start-up order: open the database, migrate, bind, serve, shut down.

use std::future::Future;

use crate::api::{self, AppState};
use crate::config::Config;
use crate::db::{Db, OpenError};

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
    /// A configuration that must not start (exit status 2).
    #[error("{0}")]
    Config(String),
}

impl ServeError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> i32 {
        match self {
            ServeError::Config(_) => 2,
            _ => 1,
        }
    }
}

/// Refuses to run open (no admin token) on an address that is not
/// loopback, like Redis' protected mode: the message says how to fix it.
pub async fn check_exposure(config: &Config) -> Result<(), ServeError> {
    if config.admin_token.is_some() {
        return Ok(());
    }
    for listen in std::iter::once(&config.listen).chain(&config.control_listen) {
        // An address that does not resolve is left to `bind` to report.
        let Ok(addrs) = tokio::net::lookup_host(listen).await else {
            continue;
        };
        let addrs: Vec<_> = addrs.collect();
        if let Some(open) = addrs.iter().find(|a| !a.ip().is_loopback()) {
            return Err(ServeError::Config(format!(
                "refusing to listen on {} ({}) without an admin token: anyone who can reach the port could read and write every cell's data. \
                 Set RECAL_ADMIN_TOKEN (or RECAL_ADMIN_TOKEN_FILE / --admin-token-file PATH, e.g. a container secret) to a long random string \
                 (`openssl rand -hex 32`), or listen on a loopback address such as 127.0.0.1:8080",
                listen,
                open.ip()
            )));
        }
    }
    Ok(())
}

/// Opens and migrates the database, binds, prints `listening on ADDR` on
/// stdout (then `control listening on ADDR` with a control listener), and
/// serves until `shutdown` resolves; in-flight requests finish.
pub async fn serve(
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    check_exposure(&config).await?;
    if let Some(nice) = config.critical_nice {
        crate::sched::check(nice).map_err(|e| {
            ServeError::Config(format!(
                "--critical-nice {nice} (RECAL_CRITICAL_NICE) cannot be set: {e}. \
                 A negative value needs CAP_SYS_NICE (docker run --cap-add SYS_NICE); \
                 or leave it unset"
            ))
        })?;
        crate::sched::set_critical_nice(nice);
    }
    if let Some(priority) = config.critical_realtime {
        crate::sched::check_realtime(priority).map_err(|e| {
            ServeError::Config(format!(
                "--critical-realtime {priority} (RECAL_CRITICAL_REALTIME) cannot be set: {e}. \
                 The real-time class needs CAP_SYS_NICE (docker run --cap-add SYS_NICE) \
                 and a real-time budget (docker run --cpu-rt-runtime=950000 where the host \
                 limits it); or leave it unset"
            ))
        })?;
        crate::sched::set_critical_realtime(priority);
    }
    let location = config.location();
    let db = Db::connect(&location, config.db_options())
        .await
        .map_err(|e| match e {
            // Another process serves this SQLite file: a configuration to
            // fix, not a failure to retry.
            OpenError::InUse(why) => ServeError::Config(why),
            other => ServeError::Database {
                path: location.to_string(),
                source: other.into(),
            },
        })?;
    let listener = bind(&config.listen)
        .await
        .map_err(|source| ServeError::Bind {
            addr: config.listen.clone(),
            source,
        })?;
    let control = match &config.control_listen {
        Some(c) => Some(bind(c).await.map_err(|source| ServeError::Bind {
            addr: c.clone(),
            source,
        })?),
        None => None,
    };
    let addr = listener.local_addr()?;
    tracing::info!(%addr, database = %location,
        auth = if config.admin_token.is_some() { "tokens" } else { "open (loopback only)" },
        "recal listening");
    println!("listening on {addr}");
    let state = AppState::new(db.clone(), config);
    let (stop, stopped) = tokio::sync::watch::channel(false);
    let control = match control {
        Some(l) => {
            let addr = l.local_addr()?;
            tracing::info!(%addr, "recal listening for a control loop");
            println!("control listening on {addr}");
            Some(spawn_control(
                l.into_std()?,
                api::control_router(state.clone()),
                stopped,
            )?)
        }
        None => None,
    };
    let served = axum::serve(listener, api::router(state))
        .with_graceful_shutdown(async move {
            shutdown.await;
            let _ = stop.send(true);
        })
        .await;
    if let Some(control) = control {
        // Its requests in flight finish too, before the database closes.
        match tokio::task::spawn_blocking(move || control.join()).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(_))) => {}
            _ => tracing::error!("the control listener's thread panicked"),
        }
    }
    db.close().await;
    served?;
    tracing::info!("recal stopped");
    Ok(())
}

/// Serves the control listener on a thread of its own, with a runtime of
/// one thread, until `stop` turns true. A control loop's requests then do
/// not wait in the run queue of the main runtime's workers behind the
/// requests of every other client: this thread is idle most of the time,
/// so it gets a core soon after its socket wakes it. The work they share
/// with the others (the writer, whose short lane takes their writes ahead
/// of the batches, and the read pool) is the same.
fn spawn_control(
    listener: std::net::TcpListener,
    router: axum::Router,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> std::io::Result<std::thread::JoinHandle<std::io::Result<()>>> {
    std::thread::Builder::new()
        .name("recal-control".into())
        .spawn(move || {
            crate::sched::enter_control_thread();
            // Its blocking threads (the estimators' and planners' work)
            // are critical too.
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .thread_name("recal-ctl-cpu")
                .on_thread_start(crate::sched::enter_control_thread)
                .build()?;
            let served = rt.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener)?;
                axum::serve(listener, router)
                    .with_graceful_shutdown(async move {
                        // Also when the main listener's server is gone.
                        let _ = stop.wait_for(|s| *s).await;
                    })
                    .await
            });
            if let Err(e) = &served {
                // Said at once, not only at shutdown: the main listener
                // goes on serving.
                tracing::error!(error = %e, "the control listener stopped");
            }
            served
        })
}

/// Connections the kernel holds for `accept`. The standard library's (and
/// tokio's) 128 overflows under a burst of a few hundred clients, whose
/// connects are then dropped and retried a second later.
pub const LISTEN_BACKLOG: u32 = 1024;

/// Binds the first address `addr` resolves to that can be bound, with
/// [`LISTEN_BACKLOG`].
async fn bind(addr: &str) -> std::io::Result<tokio::net::TcpListener> {
    let mut last = None;
    for a in tokio::net::lookup_host(addr).await? {
        let socket = if a.is_ipv4() {
            tokio::net::TcpSocket::new_v4()?
        } else {
            tokio::net::TcpSocket::new_v6()?
        };
        socket.set_reuseaddr(true)?;
        match socket.bind(a) {
            Ok(()) => return socket.listen(LISTEN_BACKLOG),
            Err(e) => last = Some(e),
        }
    }
    Err(last.unwrap_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "resolves to no address")
    }))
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
