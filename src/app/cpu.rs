//! The bounded queue in front of the CPU workers (API.md "Load"):
//! CPU-bound requests (estimates, replans, advice, kinematics, trajectories)
//! take one of `workers + queue` places when they arrive
//! ([`CpuQueue::admit`], taken by the API's admission layer before a
//! request's token is checked or its body read); a request that finds every
//! place taken is refused at once with [`Error::Overloaded`]. Their CPU
//! work then runs on the blocking pool, at most `workers` jobs at once
//! ([`CpuQueue::run`]). A worker is held by the blocking task itself, so a
//! request that times out or whose client goes away does not free a worker
//! that is still computing.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use super::{Error, Result};

/// Seconds a refused client is told to wait (`Retry-After`).
pub const RETRY_AFTER_SECS: u64 = 1;

/// The CPU workers and their bounded queue.
#[derive(Debug)]
pub struct CpuQueue {
    /// One permit per place: running or waiting.
    places: Arc<Semaphore>,
    /// One permit per worker.
    workers: Arc<Semaphore>,
    worker_count: usize,
    queue_len: usize,
    refusals: Refusals,
}

/// Refusals counted and told in the log at most once per
/// `WARN_EVERY_MS`, with their count: a burst of hundreds of refusals is
/// one line, not hundreds.
#[derive(Debug, Default)]
pub struct Refusals {
    /// Requests refused since the last warning in the log.
    refused: AtomicU64,
    /// When that warning was written (ms since the Unix epoch).
    warned_at_ms: AtomicU64,
}

impl Refusals {
    /// None yet.
    pub const fn new() -> Self {
        Refusals {
            refused: AtomicU64::new(0),
            warned_at_ms: AtomicU64::new(0),
        }
    }

    /// Counts a refusal; `warn(refused since the last warning)` writes the
    /// warning when one is due.
    pub fn note(&self, warn: impl FnOnce(u64)) {
        self.refused.fetch_add(1, Ordering::Relaxed);
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX));
        let last = self.warned_at_ms.load(Ordering::Relaxed);
        if now.saturating_sub(last) >= WARN_EVERY_MS
            && self
                .warned_at_ms
                .compare_exchange(last, now, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            warn(self.refused.swap(0, Ordering::Relaxed));
        }
    }
}

/// At most one "queue full" warning per this many ms: a burst of hundreds
/// of refusals is one line in the log, with its count, not hundreds.
const WARN_EVERY_MS: u64 = 1_000;

impl CpuQueue {
    /// `workers` (at least 1) running at once, `queue` waiting.
    pub fn new(workers: usize, queue: usize) -> Self {
        let workers = workers.max(1);
        CpuQueue {
            places: Arc::new(Semaphore::new(workers + queue)),
            workers: Arc::new(Semaphore::new(workers)),
            worker_count: workers,
            queue_len: queue,
            refusals: Refusals::new(),
        }
    }

    /// Number of workers.
    pub fn workers(&self) -> usize {
        self.worker_count
    }

    /// Places in the waiting line.
    pub fn queue_len(&self) -> usize {
        self.queue_len
    }

    /// A place in the line (running or waiting), or [`Error::Overloaded`]
    /// at once when all are taken.
    pub fn admit(&self) -> Result<OwnedSemaphorePermit> {
        self.places.clone().try_acquire_owned().map_err(|_| {
            self.note_refusal();
            Error::Overloaded {
                retry_after: RETRY_AFTER_SECS,
            }
        })
    }

    /// Counts a refusal and, at most once per [`WARN_EVERY_MS`], says in
    /// the log how many requests were refused since the last warning.
    fn note_refusal(&self) {
        self.refusals.note(|refused| {
            tracing::warn!(
                refused_since_last_warning = refused,
                workers = self.worker_count,
                queue = self.queue_len,
                "CPU queue full: requests answered 503 overloaded"
            )
        });
    }

    /// Runs `f` on the blocking pool once a worker is free. The caller
    /// holds a place ([`CpuQueue::admit`], taken by the API's admission
    /// layer for the CPU routes).
    pub async fn run<T, F>(&self, f: F) -> Result<T>
    where
        F: FnOnce() -> Result<T> + Send + 'static,
        T: Send + 'static,
    {
        let worker = self
            .workers
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| Error::Internal("CPU worker semaphore closed".into()))?;
        tokio::task::spawn_blocking(move || {
            let _held = worker;
            f()
        })
        .await
        .map_err(|e| Error::Internal(format!("compute task failed: {e}")))?
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    #[tokio::test]
    async fn a_full_queue_refuses_at_once() {
        let q = Arc::new(CpuQueue::new(1, 1));
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let rx = Arc::new(Mutex::new(rx));
        // One job runs (blocked until released), one waits.
        let mut jobs = Vec::new();
        for _ in 0..2 {
            let q = q.clone();
            let rx = rx.clone();
            let place = q.admit().expect("a place");
            jobs.push(tokio::spawn(async move {
                let r = q
                    .run(move || {
                        let _ = rx.lock().unwrap().recv();
                        Ok(1)
                    })
                    .await;
                drop(place);
                r
            }));
        }
        let refused = q.admit();
        assert!(
            matches!(refused, Err(Error::Overloaded { retry_after: 1 })),
            "{refused:?}"
        );
        tx.send(()).unwrap();
        tx.send(()).unwrap();
        for j in jobs {
            assert_eq!(j.await.unwrap().unwrap(), 1);
        }
        // Places are free again.
        let _place = q.admit().expect("a place again");
        assert_eq!(q.run(|| Ok(3)).await.unwrap(), 3);
    }
}
