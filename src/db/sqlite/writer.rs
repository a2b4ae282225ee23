//! The single writer: one task owns the only write connection and commits
//! every write waiting for it together, in one transaction (group commit).
//!
//! # How it works
//!
//! [`Writer::write`] sends a job (a closure over the write connection) down
//! a bounded channel and waits for its acknowledgement. The writer task
//! takes every job waiting (up to [`MAX_GROUP`]; measurement batches, at
//! most [`BULK_GROUP`] a group), opens `BEGIN IMMEDIATE`, runs each job
//! inside its own `SAVEPOINT`, and `COMMIT`s once. A job that fails is
//! rolled back to its savepoint and answered with its error; the other
//! jobs of the group are kept. If the commit itself fails nothing of the
//! group is acknowledged.
//!
//! # Durability: the WAL is synced off the writer's thread
//!
//! The write connection runs in WAL mode with `synchronous=NORMAL`: its
//! `COMMIT` writes the group's WAL frames (to the operating system) without
//! waiting for the disk. The committed group then goes to a sync thread of
//! its own, which `fdatasync`s the WAL file and only then answers the
//! group's jobs; meanwhile the writer already runs the next group. What
//! `synchronous=FULL` would do inside `COMMIT` (one sync of the WAL after
//! each transaction) happens once for every group committed since the last
//! sync, and a write is answered only once its frames, and every frame
//! before them, are on disk. SQLite itself still syncs around checkpoints
//! and WAL restarts as with `FULL`. Readers may see a group in the moment
//! between its commit and its sync; a crash of the machine in that moment
//! loses it, but nobody was told it was stored, and no later write can be
//! acknowledged without it (the WAL is synced in order). If a sync fails,
//! the writer cannot know what reached the disk: from then on every write
//! is answered with an I/O error (503) until the service is restarted and
//! SQLite recovers the database from what is on disk.
//!
//! Measurement batches ([`Writer::write_direct`] in [`Lane::Bulk`]) wait
//! in a lane of their own: a group takes every short write waiting and,
//! while there are any, no batch (or, after such a group passed batches
//! over, [`BULK_WITH_SHORT`]), so a short write never waits for a group
//! of hundreds of uploads, nor for a batch's run. Short writes are the
//! jobs of [`Writer::write`] (sessions, tokens, the rows of an estimate or
//! a replan, ...) and the batches a control loop marks urgent
//! ([`Lane::Short`]). A short write that arrives while a long group runs
//! cuts it short: the group stops taking batches (those not run yet go
//! first into the next group), the short writes waiting join it as its
//! last jobs, and it commits; so a short write waits for at most one
//! batch, one commit and the syncs, not for the batches of 63 clients.
//! And while a group holding a short write waits for its sync, a group of
//! batches alone waits for that sync too (once in a row at most), so the
//! short write's sync does not also write the batches committed meanwhile
//! ([`hold_for_short_sync`]).
//!
//! Every job is synchronous and runs on the writer's own thread, on the
//! write connection's SQLite handle itself, through `rusqlite`: its
//! statements are function calls, not round trips to another thread. The
//! connection is opened (and migrated) by sqlx; the writer takes its
//! handle from sqlx once, when it starts ([`SqliteConnection::lock_handle`],
//! which keeps sqlx's own thread for the connection off it), and gives it
//! back only to close the connection. (Taking and giving it back around
//! every group, as the writer did until 21 Dec 2026, hung for good in
//! 4 of about 35 runs of the load bench; see `run` below.)
//!
//! The writer is a thread of its own (a single-threaded runtime), so the
//! statements of a group do not wait behind request handlers for a turn
//! on the server's runtime.
//!
//! Jobs run one after the other on one connection, inside one transaction,
//! so a job sees the writes of the jobs before it in the same group (an
//! idempotency key stored by one job is found by a retry in the same
//! group), and read-then-write needs no locking. Readers use the separate
//! read pool of [`super::SqliteStore`] and, with WAL, never wait for the writer.
//!
//! # Adding a write
//!
//! A write is a closure over `&rusqlite::Connection`; put it in a
//! `SqliteStore` method (in its own file, e.g. `src/db/sqlite/cells.rs`):
//!
//! ```ignore
//! impl SqliteStore {
//!     pub async fn insert_cell(&self, c: &CellRecord) -> Result<()> {
//!         let c = c.clone(); // the job must own what it uses
//!         self.writer
//!             .write(move |conn| {
//!                 conn.prepare_cached("INSERT INTO cells (id, name) VALUES (?, ?)")
//!                     .and_then(|mut st| st.execute((&c.id, &c.name)))
//!                     .map(|_| ())
//!                     .map_err(writer::sqlite_error)
//!             })
//!             .await
//!     }
//! }
//! ```
//!
//! Rules for a job: do not `BEGIN`/`COMMIT` (the writer does; use nested
//! `SAVEPOINT`s, not named `job`, if a job needs its own partial rollback,
//! and release them before returning); prefer `prepare_cached`, so a
//! statement is prepared once for the writer's life; return `Err` to undo
//! everything the job did; keep CPU work (parsing, estimation) out of the
//! job, it holds up the whole group; the value returned (`T`) reaches the
//! caller only after the group is durable (its WAL frames synced).

use std::any::Any;
use std::collections::VecDeque;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{mpsc as std_mpsc, Arc};

use sqlx::sqlite::SqliteConnection;
use sqlx::Connection;
use tokio::sync::{mpsc, oneshot};

use super::Result;

/// Most jobs committed in one transaction.
pub const MAX_GROUP: usize = 512;
/// Jobs that may wait for the writer before callers wait to enqueue (per
/// channel).
pub const QUEUE: usize = 4096;
/// Most bulk jobs ([`Writer::write_direct`]) in a group that holds short
/// writes, when the group before it held short writes and no batch while
/// batches waited ([`batch_room`]); otherwise such a group takes none.
///
/// A short write is answered once its group is committed and synced, so
/// every batch in its group adds that batch's run to the short write's
/// wait: about 120 µs each with 63 clients uploading (a trace of the
/// writer in the load bench, 25 Dec). In a trial build taking none
/// (without the passed-over rule) the control listener's round trip p99
/// under load was 11.44, 11.97 and 9.29 ms against 13.27, 14.27 and
/// 12.04 ms in three alternating pairs of the load bench, with the
/// background's uploads meanwhile at 3,728–5,131 /s against 3,329–4,158
/// /s; five later pairs, with the ingest turns kept for urgent uploads
/// too, gave 9.62–13.29 ms against 10.74–15.23 ms (docs/results.md).
pub const BULK_WITH_SHORT: usize = 4;
/// Most bulk jobs in a group of bulk jobs alone; the others wait for the
/// next group, which begins at once. The sync thread still syncs every
/// group committed since its last sync together. Smaller groups shorten
/// the wait of a short write (an estimate's row, a control loop's batch);
/// why was not measured, likely because the sync it commits behind then
/// has fewer pages to write. In ten alternating pairs of load-bench runs
/// with 63 clients uploading (`--critical-nice -10`), the control
/// listener's upload → estimate → replan round trip had p50 7.9–9.9 ms and
/// p99 17.9–24.0 ms (seven of ten under 20 ms) with groups of at most 8
/// batches, against 9.6–13.0 ms and 20.7–29.6 ms (none under 20 ms) with
/// groups of up to [`MAX_GROUP`]. Fresh uploads at 64 clients were
/// 0.88–1.13× of the raw commit rate against 0.75–1.20×, and uploads into
/// a 50,000-sample session 6,061 /s against 6,258 /s on average (ranges
/// 4,393–6,548 and 4,715–7,452). At most 16 a group: p99 21.7 and 23.9
/// ms; at most 3: fresh uploads fell to 3,238 and 3,445 /s.
pub const BULK_GROUP: usize = 8;

type Output = Box<dyn Any + Send>;
/// A write job: synchronous, on the write connection's handle.
type JobFn = Box<dyn FnOnce(&rusqlite::Connection) -> Result<Output> + Send>;
type Reply = oneshot::Sender<Result<Output>>;
/// The answers of a committed group, waiting for the sync.
type Answers = Vec<(Reply, Result<Output>)>;
/// Makes every WAL frame written so far durable (`fdatasync` of the WAL
/// file; a test puts its own in).
pub type SyncFn = Box<dyn FnMut() -> std::io::Result<()> + Send>;

/// The [`SyncFn`] of the database at `db_path`: `fdatasync` of its WAL
/// file (`<db_path>-wal`), opened for each sync so that it is always the
/// file SQLite writes.
pub fn sync_wal_of(db_path: &std::path::Path) -> SyncFn {
    let mut wal = db_path.as_os_str().to_owned();
    wal.push("-wal");
    let wal = PathBuf::from(wal);
    Box::new(move || std::fs::File::open(&wal)?.sync_data())
}

struct Job {
    /// When it was sent (for the trace, see [`trace_clock`]).
    sent: std::time::Instant,
    run: JobFn,
    reply: Reply,
    /// Sent in [`Lane::Short`].
    short: bool,
}

/// Which line a direct job ([`Writer::write_direct`]) waits in.
pub use crate::db::Lane;

/// The writer's receiving ends.
struct Inbox {
    msgs: mpsc::Receiver<Msg>,
    short: mpsc::Receiver<Job>,
    bulk: mpsc::Receiver<Job>,
}

impl Inbox {
    /// Whether a short write (or a close) waits: a long group then stops
    /// taking batches (see the module doc).
    fn short_waiting(&self) -> bool {
        !self.msgs.is_empty() || !self.short.is_empty()
    }
}

enum Msg {
    /// Finish the jobs sent before, close the connection, answer.
    Close(oneshot::Sender<()>),
}

/// Handle to the writer task; cheap to clone.
#[derive(Debug, Clone)]
pub struct Writer {
    tx: mpsc::Sender<Msg>,
    bulk: mpsc::Sender<Job>,
    short: mpsc::Sender<Job>,
    stats: Arc<Counters>,
    committed: Arc<tokio::sync::Notify>,
}

#[derive(Debug, Default)]
struct Counters {
    groups: AtomicU64,
    jobs: AtomicU64,
    /// Notified after every committed group.
    committed: Arc<tokio::sync::Notify>,
    /// Set by the checkpointer when the WAL should start over (see
    /// [`restart_wal`]).
    wal_restart: Arc<AtomicBool>,
    /// Groups holding a short write that are committed and not yet synced.
    short_unsynced: AtomicUsize,
    /// Notified when `short_unsynced` falls to 0.
    short_synced: tokio::sync::Notify,
}

/// What the writer has committed since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WriterStats {
    /// Transactions committed and synced.
    pub groups: u64,
    /// Jobs in them (acknowledged, successful or not).
    pub jobs: u64,
}

fn closed() -> sqlx::Error {
    sqlx::Error::PoolClosed
}

impl Writer {
    /// Starts the writer task on `conn` (already migrated, in WAL mode with
    /// `synchronous=NORMAL`), and its sync thread, which runs `sync` after
    /// every group committed (see the module doc) before answering it.
    pub fn start(conn: SqliteConnection, sync: SyncFn) -> Result<Writer> {
        let (tx, rx) = mpsc::channel(QUEUE);
        let (bulk, bulk_rx) = mpsc::channel(QUEUE);
        let (short, short_rx) = mpsc::channel(QUEUE);
        let inbox = Inbox {
            msgs: rx,
            short: short_rx,
            bulk: bulk_rx,
        };
        // The trace's time base (see `trace_clock`).
        trace_clock(std::time::Instant::now());
        let stats = Arc::new(Counters::default());
        let committed = stats.committed.clone();
        let counters = stats.clone();
        let (synced_tx, synced_rx) = std_mpsc::channel::<(Answers, bool)>();
        let sync_stats = stats.clone();
        let syncer = std::thread::Builder::new()
            .name("recal-sync".into())
            .spawn(move || {
                crate::sched::enter_critical_thread();
                sync_loop(synced_rx, sync, &sync_stats)
            })?;
        let syncer = Syncer {
            tx: Some(synced_tx),
            stats: stats.clone(),
            thread: Some(syncer),
        };
        // The writer runs on a thread of its own (with its own
        // single-threaded runtime), not as a task among the request
        // handlers: on a busy runtime each group would wait in line behind
        // the HTTP tasks.
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        std::thread::Builder::new()
            .name("recal-writer".into())
            .spawn(move || {
                crate::sched::enter_critical_thread();
                runtime.block_on(run(conn, inbox, syncer, counters))
            })?;
        Ok(Writer {
            tx,
            bulk,
            short,
            stats,
            committed,
        })
    }

    /// Notified (one permit kept while nobody waits) after every group
    /// committed.
    pub fn committed(&self) -> Arc<tokio::sync::Notify> {
        self.committed.clone()
    }

    /// The flag by which the checkpointer asks the writer to let the WAL
    /// start over (see `super::checkpoint`).
    pub fn wal_restart(&self) -> Arc<AtomicBool> {
        self.stats.wal_restart.clone()
    }

    /// Groups and jobs committed so far.
    pub fn stats(&self) -> WriterStats {
        WriterStats {
            groups: self.stats.groups.load(Ordering::Relaxed),
            jobs: self.stats.jobs.load(Ordering::Relaxed),
        }
    }

    /// Runs `job` on the write connection inside the next group's
    /// transaction, as a short write (ahead of the measurement batches);
    /// returns its value once the group is committed (on disk), or its
    /// error (nothing it did is kept). The same as [`Writer::write_direct`]
    /// in [`Lane::Short`].
    pub async fn write<T, F>(&self, job: F) -> Result<T>
    where
        T: Send + 'static,
        F: FnOnce(&rusqlite::Connection) -> Result<T> + Send + 'static,
    {
        self.write_direct(Lane::Short, job).await
    }

    /// Runs `job` on the writer's thread, directly on the write
    /// connection's handle, inside the next group's transaction (see
    /// [`Writer::write`]). In [`Lane::Bulk`] (the measurement batches that
    /// make up the load) it waits with the other batches, and a group that
    /// holds short writes takes none of them (at most [`BULK_WITH_SHORT`]
    /// after one that passed them over); in
    /// [`Lane::Short`] it is a short write.
    pub async fn write_direct<T, F>(&self, lane: Lane, job: F) -> Result<T>
    where
        T: Send + 'static,
        F: FnOnce(&rusqlite::Connection) -> Result<T> + Send + 'static,
    {
        let run: JobFn =
            Box::new(move |c: &rusqlite::Connection| job(c).map(|v| Box::new(v) as Output));
        let (reply, answer) = oneshot::channel();
        let tx = match lane {
            Lane::Bulk => &self.bulk,
            Lane::Short => &self.short,
        };
        let short = matches!(lane, Lane::Short);
        tx.send(Job {
            sent: std::time::Instant::now(),
            run,
            reply,
            short,
        })
        .await
        .map_err(|_| closed())?;
        downcast(answer.await.map_err(|_| closed())??)
    }

    /// Messages and jobs sent and not yet taken by the writer: (closes,
    /// short writes, batches).
    #[cfg(test)]
    pub(crate) fn queued(&self) -> (usize, usize, usize) {
        (
            QUEUE - self.tx.capacity(),
            QUEUE - self.short.capacity(),
            QUEUE - self.bulk.capacity(),
        )
    }

    /// Lets the jobs already sent finish, then closes the write connection.
    pub async fn close(&self) {
        let (tx, rx) = oneshot::channel();
        if self.tx.send(Msg::Close(tx)).await.is_ok() {
            let _ = rx.await;
        }
    }
}

fn downcast<T: 'static>(out: Output) -> Result<T> {
    out.downcast::<T>()
        .map(|b| *b)
        .map_err(|_| sqlx::Error::Protocol("writer: answer of another type".into()))
}

/// A `rusqlite` error as the storage layer's error: I/O, a full disk or a
/// busy database as [`sqlx::Error::Io`] (the service answers 503), the
/// rest as a protocol error (500).
pub fn sqlite_error(e: rusqlite::Error) -> sqlx::Error {
    use rusqlite::ErrorCode::*;
    match e.sqlite_error_code() {
        Some(SystemIoFailure | DiskFull | DatabaseBusy | DatabaseLocked | CannotOpen) => {
            sqlx::Error::Io(std::io::Error::other(e.to_string()))
        }
        _ => sqlx::Error::Protocol(format!("sqlite: {e}")),
    }
}

/// One row by a cached statement, on the write connection's handle.
pub fn insert_row(c: &rusqlite::Connection, sql: &str, row: impl rusqlite::Params) -> Result<()> {
    c.prepare_cached(sql)
        .and_then(|mut st| st.execute(row))
        .map(|_| ())
        .map_err(sqlite_error)
}

/// The target of the writer's trace events (level `TRACE`): one per
/// group committed (when it began, `at_us`; its run to the commit,
/// `run_us`; its jobs; whether it holds a short write, and when the first
/// of them was sent, `short_sent_us`, which is after `at_us` for one that
/// joined the group while it ran) and one per sync
/// (when it began, its length, the groups and those with short writes it
/// answered). `RECAL_LOG=info,recal_writer=trace` writes them to stderr;
/// `scripts/writer_trace.py` says where a short write's time went.
pub const TRACE_TARGET: &str = "recal_writer";

/// Microseconds from the first writer's start in the process to `t` (0
/// for anything before), the time base of the trace.
fn trace_clock(t: std::time::Instant) -> u64 {
    static ORIGIN: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    let origin = *ORIGIN.get_or_init(|| t);
    t.saturating_duration_since(origin).as_micros() as u64
}

fn take_waiting<M>(rx: &mut mpsc::Receiver<M>, into: &mut Vec<M>, most: usize) {
    while into.len() < most {
        match rx.try_recv() {
            Ok(m) => into.push(m),
            Err(_) => break,
        }
    }
}

/// The writer's end of the sync thread.
struct Syncer {
    tx: Option<std_mpsc::Sender<(Answers, bool)>>,
    stats: Arc<Counters>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Syncer {
    /// Hands a committed group's answers to the sync thread; `short`:
    /// the group holds a short write (counted until it is synced).
    fn send(&self, answers: Answers, short: bool) {
        let Some(tx) = &self.tx else {
            return answer_unsynced(answers, "the sync thread has stopped");
        };
        if short {
            self.stats.short_unsynced.fetch_add(1, Ordering::SeqCst);
        }
        if let Err(std_mpsc::SendError((answers, _))) = tx.send((answers, short)) {
            if short {
                self.stats.synced_short(1);
            }
            answer_unsynced(answers, "the sync thread has stopped");
        }
    }

    /// Lets the sync thread answer every group sent, and waits for it.
    fn finish(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Syncer {
    fn drop(&mut self) {
        self.finish();
    }
}

/// Answers a group that was committed but cannot be known to be on disk:
/// its successful jobs with an I/O error (503), the failed ones with their
/// own error.
fn answer_unsynced(answers: Answers, why: &str) {
    for (reply, res) in answers {
        let _ = reply.send(match res {
            Ok(_) => Err(sqlx::Error::Io(std::io::Error::other(format!(
                "the write was committed but not synced to disk: {why}"
            )))),
            Err(own) => Err(own),
        });
    }
}

/// The sync thread: for every group committed since the last sync (all
/// that wait, at once), one sync of the WAL, then their answers. After a
/// failed sync nothing is acknowledged any more (see the module doc).
fn sync_loop(rx: std_mpsc::Receiver<(Answers, bool)>, mut sync: SyncFn, stats: &Counters) {
    let mut failed: Option<String> = None;
    while let Ok(first) = rx.recv() {
        let mut groups = vec![first];
        groups.extend(rx.try_iter());
        let shorts = groups.iter().filter(|(_, short)| *short).count();
        let groups: Vec<Answers> = groups.into_iter().map(|(g, _)| g).collect();
        let begun = std::time::Instant::now();
        if failed.is_none() {
            let res = sync();
            tracing::trace!(
                target: TRACE_TARGET,
                at_us = trace_clock(begun),
                sync_us = begun.elapsed().as_micros() as u64,
                groups = groups.len(),
                shorts,
                "synced"
            );
            if let Err(e) = res {
                tracing::error!(error = %e, "syncing the WAL failed: no write is acknowledged until the service restarts");
                failed = Some(format!("syncing the WAL failed ({e}); restart the service"));
            }
        }
        if let Some(why) = &failed {
            for g in groups {
                answer_unsynced(g, why);
            }
            stats.synced_short(shorts);
            continue;
        }
        // Counted before anyone is answered.
        let jobs: usize = groups.iter().map(Vec::len).sum();
        stats.jobs.fetch_add(jobs as u64, Ordering::Relaxed);
        stats
            .groups
            .fetch_add(groups.len() as u64, Ordering::Relaxed);
        stats.committed.notify_one();
        stats.synced_short(shorts);
        for (reply, res) in groups.into_iter().flatten() {
            let _ = reply.send(res);
        }
    }
}

impl Counters {
    /// `n` groups holding short writes were synced (or answered unsynced).
    fn synced_short(&self, n: usize) {
        if n > 0 && self.short_unsynced.fetch_sub(n, Ordering::SeqCst) == n {
            self.short_synced.notify_waiters();
        }
    }
}

async fn run(
    mut conn: SqliteConnection,
    mut inbox: Inbox,
    mut syncer: Syncer,
    stats: Arc<Counters>,
) {
    // The write connection's SQLite handle is taken from sqlx once, for
    // the writer's whole life, and used through `rusqlite` on this thread
    // only. Taking and giving it back around every group (sqlx's
    // `lock_handle`, a hand-over of a mutex with the connection's own
    // thread) hung for good in 4 of about 35 runs of the load bench:
    // the writer waited for the handle while sqlx's thread waited to take
    // it back, and no write was answered again.
    let mut handle = match conn.lock_handle().await {
        Ok(h) => h,
        Err(e) => {
            tracing::error!(error = %e, "the writer cannot take the write connection's handle");
            return refuse_all(inbox, syncer, &e).await;
        }
    };
    // SAFETY: the wrapper does not close the handle when dropped, and it is
    // used only on this thread while `handle` keeps sqlx's connection
    // thread from touching the database handle or any of its statements;
    // it is dropped (finalizing its cached statements) before `handle`, and
    // both before the connection is closed. The handle does not change for
    // the connection's life.
    let direct = match unsafe { rusqlite::Connection::from_handle(handle.as_raw_handle().as_ptr()) }
    {
        Ok(d) => d,
        Err(e) => {
            let e = sqlite_error(e);
            tracing::error!(error = %e, "the writer cannot use the write connection's handle");
            drop(handle);
            return refuse_all(inbox, syncer, &e).await;
        }
    };
    // Room for every statement of the jobs (the multi-row inserts come in
    // several sizes).
    direct.set_prepared_statement_cache_capacity(64);
    let close = serve(&direct, &mut inbox, &mut syncer, &stats).await;
    // Every group committed is synced and answered before the connection
    // closes.
    syncer.finish();
    drop(direct);
    drop(handle);
    if let Err(e) = conn.close().await {
        tracing::warn!(error = %e, "closing the write connection");
    }
    if let Some(tx) = close {
        let _ = tx.send(());
    }
}

/// Answers every job with `why` until every handle is dropped or a close
/// comes (a writer that could not start).
async fn refuse_all(mut inbox: Inbox, mut syncer: Syncer, why: &sqlx::Error) {
    syncer.finish();
    loop {
        let job = tokio::select! {
            m = inbox.msgs.recv() => match m {
                Some(Msg::Close(tx)) => { let _ = tx.send(()); return; }
                None => return,
            },
            j = inbox.short.recv() => j,
            j = inbox.bulk.recv() => j,
        };
        if let Some(j) = job {
            let _ = j.reply.send(Err(failed("writer not started", why)));
        }
    }
}

/// The writer's loop: groups until a close (returned, to be answered once
/// the connection is closed) or until every handle is dropped (`None`).
async fn serve(
    direct: &rusqlite::Connection,
    inbox: &mut Inbox,
    syncer: &mut Syncer,
    stats: &Counters,
) -> Option<oneshot::Sender<()>> {
    let mut msgs = Vec::new();
    let mut short = Vec::new();
    // Batches received and not yet run, oldest first (a group cut short
    // leaves some here).
    let mut pending: Vec<Job> = Vec::with_capacity(MAX_GROUP);
    let mut bulk = Vec::with_capacity(MAX_GROUP);
    let mut held = false;
    // The last group held short writes and no batch while batches waited.
    let mut passed_over = false;
    loop {
        // With nothing left over: the first message of any lane (a close
        // first, then short writes, then batches), then what else waits:
        // every short write, and batches up to the group's size, or only a
        // few when short writes are in the group.
        if pending.is_empty() {
            let open = tokio::select! {
                biased;
                n = inbox.msgs.recv_many(&mut msgs, MAX_GROUP) => n > 0,
                n = inbox.short.recv_many(&mut short, MAX_GROUP) => n > 0,
                n = inbox.bulk.recv_many(&mut pending, MAX_GROUP) => n > 0,
            };
            if !open {
                // Every handle was dropped: `run` closes the connection.
                return None;
            }
        }
        take_waiting(&mut inbox.msgs, &mut msgs, MAX_GROUP);
        take_waiting(&mut inbox.short, &mut short, MAX_GROUP);
        // A group of batches alone waits for the sync of a short write
        // committed before it (at most once in a row, so that batches keep
        // moving under a stream of short writes).
        held = if short.is_empty() && msgs.is_empty() && !held {
            hold_for_short_sync(inbox, &mut msgs, &mut short, stats).await
        } else {
            false
        };
        let room = batch_room(!short.is_empty(), passed_over);
        if pending.len() < room {
            take_waiting(&mut inbox.bulk, &mut pending, room);
        }
        let close = msgs.drain(..).map(|Msg::Close(tx)| tx).next();
        if close.is_some() {
            // The writes sent before the close are finished too.
            take_waiting(&mut inbox.short, &mut short, usize::MAX);
            take_waiting(&mut inbox.bulk, &mut pending, usize::MAX);
        }
        // Short writes first, then the oldest batches.
        let take = if close.is_some() {
            pending.len()
        } else {
            room.min(pending.len())
        };
        // A group of short writes alone while batches wait: the next
        // group holding short writes takes batches too.
        passed_over = passes_over(
            !short.is_empty(),
            take,
            !(pending.is_empty() && inbox.bulk.is_empty()),
        );
        bulk.append(&mut short);
        bulk.extend(pending.drain(..take));
        if !bulk.is_empty() {
            let cut = close.is_none().then_some(&mut *inbox);
            commit_group(direct, &mut bulk, syncer, cut);
            // Batches a cut left unrun go first into the next group.
            if !bulk.is_empty() {
                bulk.append(&mut pending);
                std::mem::swap(&mut bulk, &mut pending);
            }
            if stats.wal_restart.swap(false, Ordering::Relaxed) {
                restart_wal(direct);
            }
        }
        if let Some(tx) = close {
            let Inbox {
                msgs: rx,
                short: short_rx,
                bulk: bulk_rx,
            } = inbox;
            rx.close();
            short_rx.close();
            bulk_rx.close();
            // Another close waiting is let go (its caller stops waiting).
            while rx.try_recv().is_ok() {}
            for j in std::iter::from_fn(|| short_rx.try_recv().ok())
                .chain(std::iter::from_fn(|| bulk_rx.try_recv().ok()))
                .chain(pending.drain(..))
            {
                let _ = j.reply.send(Err(closed()));
            }
            return Some(tx);
        }
    }
}

/// How many batches a group takes: [`BULK_GROUP`] without short writes;
/// with them none, so that a short write waits for no batch's run, unless
/// the group before held short writes and no batch while batches waited
/// (`passed_over`), then [`BULK_WITH_SHORT`], so that a stream of short
/// writes cannot hold the batches back for good.
pub(crate) fn batch_room(with_short: bool, passed_over: bool) -> usize {
    match (with_short, passed_over) {
        (false, _) => BULK_GROUP,
        (true, false) => 0,
        (true, true) => BULK_WITH_SHORT,
    }
}

/// Whether a group passes batches over: it holds short writes, takes
/// `took` batches (none) while batches wait (`batches_wait`).
pub(crate) fn passes_over(with_short: bool, took: usize, batches_wait: bool) -> bool {
    with_short && took == 0 && batches_wait
}

/// Before a group of batches alone: while a group holding a short write
/// is committed and not yet synced, waits for that sync, or until a short
/// write or a close arrives (taken into `short` or `msgs`; they go into
/// the group at once). Whether it waited.
///
/// A short write is answered once the sync that covers its group returns,
/// and a sync writes every frame committed before it starts. Batches
/// committed while a short write's group waits for the sync in flight
/// would all be written by the short write's own sync; held back, that
/// sync writes the short write's frames and little else. In the load bench
/// (63 clients uploading, `--critical-nice -10`) this took the control
/// listener's round-trip p99 from 17.2 and 16.9 ms to 13.9 and 14.1 ms in
/// two alternating pairs, with the background uploads' rate unchanged
/// (4,747 and 5,043 /s against 4,853 and 5,068 /s): the batches wait for
/// one sync at most, and the next sync takes them all.
async fn hold_for_short_sync(
    inbox: &mut Inbox,
    msgs: &mut Vec<Msg>,
    short: &mut Vec<Job>,
    stats: &Counters,
) -> bool {
    let mut waited = false;
    loop {
        let synced = stats.short_synced.notified();
        tokio::pin!(synced);
        // Registered before the count is read: a sync that ends in
        // between still wakes it.
        synced.as_mut().enable();
        if stats.short_unsynced.load(Ordering::SeqCst) == 0 {
            return waited;
        }
        waited = true;
        tokio::select! {
            biased;
            _ = inbox.msgs.recv_many(msgs, MAX_GROUP) => return true,
            _ = inbox.short.recv_many(short, MAX_GROUP) => return true,
            _ = &mut synced => {}
        }
    }
}

/// Copies into the database what is left of the WAL, on the write
/// connection between two groups, so that the next group writes the WAL
/// from its start instead of appending to it.
///
/// SQLite starts the WAL over only when a write transaction begins while
/// every frame of it has been copied into the database (and no reader
/// needs one). The checkpointer's passive checkpoints run while the writer
/// goes on appending, so under steady writes that moment never comes and
/// the WAL file grows without end (2.5 GB in one run of the load bench),
/// every commit extending it. The checkpointer therefore copies the WAL
/// until little is left and then asks (through the flag) for this short
/// checkpoint, which copies the rest while no group is running.
fn restart_wal(direct: &rusqlite::Connection) {
    let res = direct.query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |r| {
        Ok((
            r.get::<_, i64>(0)?,
            r.get::<_, i64>(1)?,
            r.get::<_, i64>(2)?,
        ))
    });
    match res {
        Ok((busy, log, copied)) => {
            tracing::debug!(
                busy,
                log,
                copied,
                "writer: checkpoint before the WAL starts over"
            );
        }
        Err(e) => tracing::warn!(error = %e, "writer: checkpoint before the WAL starts over"),
    }
}

fn failed(what: &str, e: &sqlx::Error) -> sqlx::Error {
    sqlx::Error::Protocol(format!("group commit: {what}: {e}"))
}

/// Runs the group in one transaction; once committed, its answers go to
/// the sync thread (a group that fails is answered here). With `cut`, the
/// group stops taking batches once a short write waits (after at least
/// one job), after the short writes waiting, which join it; the jobs not
/// run stay in `bulk`.
fn commit_group(
    direct: &rusqlite::Connection,
    bulk: &mut Vec<Job>,
    syncer: &Syncer,
    cut: Option<&mut Inbox>,
) {
    let mut done: Answers = Vec::with_capacity(bulk.len());
    let mut short_sent = None;
    let begun = std::time::Instant::now();
    let failure = match run_jobs(direct, bulk, &mut done, &mut short_sent, cut) {
        Ok(()) => {
            tracing::trace!(
                target: TRACE_TARGET,
                at_us = trace_clock(begun),
                run_us = begun.elapsed().as_micros() as u64,
                jobs = done.len(),
                short = short_sent.is_some(),
                short_sent_us = short_sent.map_or(-1, |t| trace_clock(t) as i64),
                "group committed"
            );
            return syncer.send(done, short_sent.is_some());
        }
        Err(f) => f,
    };
    let answer_all = |bulk: &mut Vec<Job>, e: &sqlx::Error, what: &str| {
        for j in bulk.drain(..) {
            let _ = j.reply.send(Err(failed(what, e)));
        }
    };
    match failure {
        Failure::Begin(e) => {
            tracing::error!(error = %e, "group commit: BEGIN failed");
            answer_all(bulk, &e, "begin");
        }
        Failure::Broken(e) => {
            // The transaction was in an unknown state: all of it is undone
            // and nothing acknowledged.
            tracing::error!(error = %e, "group commit aborted");
            for (reply, _) in done {
                let _ = reply.send(Err(failed("aborted", &e)));
            }
            answer_all(bulk, &e, "aborted");
        }
        Failure::Commit(e) => {
            // Jobs a cut left unrun were not in it: they stay in `bulk`.
            tracing::error!(error = %e, "group commit: COMMIT failed");
            for (reply, res) in done {
                let _ = reply.send(match res {
                    Ok(_) => Err(failed("commit", &e)),
                    Err(own) => Err(own),
                });
            }
        }
    }
}

/// How a group failed.
enum Failure {
    /// Nothing was run.
    Begin(sqlx::Error),
    /// A savepoint could not be opened or undone: the transaction is in
    /// doubt.
    Broken(sqlx::Error),
    Commit(sqlx::Error),
}

/// The transaction of [`commit_group`]: begins it, runs the jobs, each in
/// its own savepoint, and commits it (or rolls it back); their answers go
/// to `done`, and when the first short write it ran was sent to
/// `short_sent`. On an error that leaves the transaction in doubt (a
/// savepoint that cannot be opened or undone), or when `cut` says a short
/// write waits (checked before each job after the first), the jobs not
/// run stay in `bulk`. On such a cut the short writes waiting join the
/// group: they run next, and then the group ends.
fn run_jobs(
    direct: &rusqlite::Connection,
    bulk: &mut Vec<Job>,
    done: &mut Answers,
    short_sent: &mut Option<std::time::Instant>,
    mut cut: Option<&mut Inbox>,
) -> std::result::Result<(), Failure> {
    let broken = |e| Failure::Broken(failed("savepoint", &sqlite_error(e)));
    let cached = |sql: &str| {
        direct
            .prepare_cached(sql)
            .and_then(|mut s| s.execute([]).map(|_| ()))
    };
    cached("BEGIN IMMEDIATE").map_err(|e| Failure::Begin(sqlite_error(e)))?;
    let mut jobs: VecDeque<Job> = std::mem::take(bulk).into();
    let mut failure = None;
    let mut ran = 0usize;
    // Once the group is cut: how many jobs it still runs (the direct short
    // writes that joined it).
    let mut left: Option<usize> = None;
    loop {
        if left.is_none() && ran > 0 {
            if let Some(inbox) = cut.as_deref_mut().filter(|i| i.short_waiting()) {
                let mut short = Vec::new();
                take_waiting(&mut inbox.short, &mut short, MAX_GROUP);
                left = Some(short.len());
                for j in short.into_iter().rev() {
                    jobs.push_front(j);
                }
            }
        }
        if left == Some(0) {
            break;
        }
        let Some(job) = jobs.pop_front() else {
            break;
        };
        if let Some(n) = &mut left {
            *n -= 1;
        }
        ran += 1;
        if job.short {
            *short_sent = Some(short_sent.map_or(job.sent, |t| t.min(job.sent)));
        }
        // The two statements every job runs are cached like the jobs'.
        if let Err(e) = cached("SAVEPOINT job") {
            let e = sqlite_error(e);
            let _ = job.reply.send(Err(failed("savepoint", &e)));
            failure = Some(Failure::Broken(failed("savepoint", &e)));
            break;
        }
        let res = std::panic::catch_unwind(AssertUnwindSafe(|| (job.run)(direct)))
            .unwrap_or_else(|_| Err(sqlx::Error::Protocol("a write job panicked".into())));
        let step = if res.is_ok() {
            cached("RELEASE job")
        } else {
            direct.execute_batch("ROLLBACK TO job; RELEASE job")
        };
        done.push((job.reply, res));
        if let Err(e) = step {
            failure = Some(broken(e));
            break;
        }
    }
    bulk.extend(jobs);
    if failure.is_none() {
        if let Err(e) = cached("COMMIT") {
            failure = Some(Failure::Commit(sqlite_error(e)));
        }
    }
    if failure.is_some() && !direct.is_autocommit() {
        let _ = direct.execute_batch("ROLLBACK");
    }
    failure.map_or(Ok(()), Err)
}
