//! WAL checkpoints away from the writer.
//!
//! With SQLite's automatic checkpoint, the commit that takes the WAL past
//! 1,000 pages also copies the WAL into the database file and syncs it,
//! while every write waiting for the next group waits behind it. The
//! writer's connection has the automatic checkpoint off instead
//! (`wal_autocheckpoint = 0`), and this task, on a connection of its own,
//! runs a `PASSIVE` checkpoint after groups are committed (at most one per
//! [`PAUSE`]): it copies what readers no longer need and never blocks the
//! writer or a reader. Durability does not depend on it: a commit is on
//! disk once its WAL frames are synced, before any checkpoint.
//!
//! A passive checkpoint alone never lets the WAL start over under steady
//! writes (see [`super::writer`]'s `restart_wal`): once the WAL holds
//! [`RESTART_FRAMES`] (by default), this task checkpoints without pausing until fewer
//! than [`TAIL_FRAMES`] are left to copy, then asks the writer to copy
//! those between two groups, after which the WAL is written from its start
//! again (and, past [`WalLimits::kept_bytes`], truncated).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use sqlx::sqlite::SqliteConnection;
use sqlx::Connection;
use tokio::sync::Notify;
use tokio::task::JoinHandle;

/// Least time between two checkpoints.
pub const PAUSE: Duration = Duration::from_millis(100);
/// When the WAL should start over.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WalLimits {
    /// WAL frames from which the WAL should start over.
    pub restart_frames: i64,
    /// Frames left to copy under which the writer is asked to copy them.
    pub tail_frames: i64,
}

/// WAL frames (pages of 4 KiB: 1 GiB) from which the WAL should start over
/// under steady writes. Large on purpose: the writer's short checkpoint
/// holds up one group (two syncs and the tail), measured at +13 ms on the
/// 64-client upload p99 when it came every 32 MiB (about twice a second
/// at full load); at 1 GiB, by the WAL growth measured (2.5 GB in ~30 s of
/// full load), about every 13 s.
pub const RESTART_FRAMES: i64 = 262_144;
/// Frames left to copy under which the writer is asked to copy them.
pub const TAIL_FRAMES: i64 = 256;

/// Bytes of one WAL frame: a 4 KiB page and its 24-byte header.
pub(super) const FRAME_BYTES: i64 = 4096 + 24;

impl WalLimits {
    /// The size in bytes (`journal_size_limit`) past which a WAL that
    /// starts over is truncated: a quarter more than [`Self::restart_frames`]
    /// frames, so a WAL that reached the restart size while the checkpointer
    /// caught up is kept. Truncating it and growing it again had the
    /// writer's thread in `ftruncate` (3.9 % of the server's CPU in a
    /// profile of 64 clients uploading) and in the file system's block
    /// allocation for every frame after it; overwriting frames the file
    /// already holds costs neither. A WAL grown past this in a burst is
    /// still cut back to it.
    pub fn kept_bytes(&self) -> i64 {
        self.restart_frames.saturating_mul(FRAME_BYTES / 4 * 5)
    }
}

impl Default for WalLimits {
    fn default() -> WalLimits {
        WalLimits {
            restart_frames: RESTART_FRAMES,
            tail_frames: TAIL_FRAMES,
        }
    }
}

/// The checkpoint task.
#[derive(Debug)]
pub(super) struct Checkpointer {
    stop: Arc<Notify>,
    task: Mutex<Option<JoinHandle<()>>>,
}

impl Checkpointer {
    /// Starts checkpointing on `conn` whenever `committed` is notified;
    /// sets `wal_restart` to ask the writer to let the WAL start over.
    pub(super) fn start(
        conn: SqliteConnection,
        committed: Arc<Notify>,
        wal_restart: Arc<AtomicBool>,
        limits: WalLimits,
    ) -> Checkpointer {
        let stop = Arc::new(Notify::new());
        let task = tokio::spawn(run(conn, committed, wal_restart, limits, stop.clone()));
        Checkpointer {
            stop,
            task: Mutex::new(Some(task)),
        }
    }

    /// Stops the task and closes its connection.
    pub(super) async fn stop(&self) {
        self.stop.notify_one();
        let task = self.task.lock().ok().and_then(|mut t| t.take());
        if let Some(task) = task {
            let _ = task.await;
        }
    }
}

async fn run(
    mut conn: SqliteConnection,
    committed: Arc<Notify>,
    wal_restart: Arc<AtomicBool>,
    limits: WalLimits,
    stop: Arc<Notify>,
) {
    loop {
        tokio::select! {
            _ = committed.notified() => {}
            _ = stop.notified() => break,
        }
        match sqlx::query_as::<_, (i64, i64, i64)>("PRAGMA wal_checkpoint(PASSIVE)")
            .fetch_one(&mut conn)
            .await
        {
            Ok((_busy, log, copied)) if log >= limits.restart_frames => {
                if log - copied < limits.tail_frames {
                    wal_restart.store(true, Ordering::Relaxed);
                } else {
                    // Catch up without pausing.
                    continue;
                }
            }
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "WAL checkpoint"),
        }
        tokio::select! {
            _ = tokio::time::sleep(PAUSE) => {}
            _ = stop.notified() => break,
        }
    }
    if let Err(e) = conn.close().await {
        tracing::warn!(error = %e, "closing the checkpoint connection");
    }
}
