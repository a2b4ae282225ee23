//! Storage tests: group commit, counters against a full recount, the
//! backfill of migration 0003.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use sqlx::Connection;

use super::writer::{self, Lane, Writer};
use super::*;
use crate::db::{now_ms, BatchOutcome, NewBatch, Pairing};
use crate::session::{Frame, Method, SessionSpec};
use sqlx::sqlite::SqlitePool;

/// The adapter under test, shared by the tasks of a test.
type Db = Arc<SqliteStore>;

/// The SQLite database at `path`.
async fn open_at(path: &Path) -> Result<Db> {
    Ok(Arc::new(SqliteStore::open(path, Options::default()).await?))
}

async fn open() -> (tempfile::TempDir, Db) {
    let dir = tempfile::tempdir().unwrap();
    let db = open_at(&dir.path().join("t.db")).await.unwrap();
    (dir, db)
}

fn session(id: &str, method: &str, grid: Option<usize>) -> SessionRecord {
    SessionRecord {
        id: id.into(),
        method: method.into(),
        label: None,
        robot_id: Some("zebra-zero".into()),
        robot: Stored::from_column("{}".into()),
        grid: grid.map(|n| Stored::new(&vec![[0.0, 0.0, 0.0]; n]).unwrap()),
        camera: None,
        created_at: now_ms(),
        cell_id: None,
        created_by: None,
        acceptance: None,
        setup: None,
    }
}

fn sample(frame: Frame, point: i64, image: bool) -> Sample {
    Sample {
        frame,
        point,
        joints: None,
        position: Some([point as f64, 1.0, 2.0]),
        image: image.then_some([1.0, 2.0]),
        depth: None,
        camera: None,
        tool_pose: None,
    }
}

const INTERNAL: Pairing = Pairing {
    current_image_only: false,
    grid_points: 0,
    originals: crate::session::Originals::Paired,
};

async fn store_paired(
    db: &Db,
    sid: &str,
    key: Option<&str>,
    fp: &str,
    samples: Vec<Sample>,
    pairing: Pairing,
) -> Result<BatchOutcome> {
    let frame = samples[0].frame;
    db.store_batch(NewBatch::new(
        Lane::Bulk,
        sid,
        key,
        fp,
        frame,
        &samples,
        pairing,
        None,
        Box::new(|b, c| format!("{b} {} {} {} {}", c.batches, c.original, c.current, c.pairs)),
    ))
    .await
}

/// Stores a batch of an internal session without a grid.
async fn store(
    db: &Db,
    sid: &str,
    key: Option<&str>,
    fp: &str,
    samples: Vec<Sample>,
) -> Result<BatchOutcome> {
    store_paired(db, sid, key, fp, samples, INTERNAL).await
}

/// Holds the writer busy for `ms` so that the writes sent meanwhile form
/// the next group.
fn hold_writer(db: &Db, ms: u64) -> tokio::task::JoinHandle<Result<()>> {
    let w = db.writer().clone();
    tokio::spawn(async move {
        w.write(move |_c| {
            std::thread::sleep(std::time::Duration::from_millis(ms));
            Ok(())
        })
        .await
    })
}

/// A database holding the internal session `s`, its writer held busy for
/// 300 ms from 50 ms ago so that the writes sent now form the next group;
/// the writer's counts before them.
async fn held_session() -> (
    tempfile::TempDir,
    Db,
    tokio::task::JoinHandle<Result<()>>,
    writer::WriterStats,
) {
    let (dir, db) = open().await;
    db.insert_session(&session("s", "internal", None))
        .await
        .unwrap();
    let hold = hold_writer(&db, 300);
    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    let before = db.writer_stats();
    (dir, db, hold, before)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn writes_waiting_are_committed_in_groups_of_bulk_group() {
    let (_d, db, hold, before) = held_session().await;
    let mut tasks = Vec::new();
    for i in 0..20 {
        let db = db.clone();
        tasks.push(tokio::spawn(async move {
            let key = format!("k{i}");
            store(
                &db,
                "s",
                Some(&key),
                "fp",
                vec![sample(Frame::Current, i, false)],
            )
            .await
        }));
    }
    hold.await.unwrap().unwrap();
    for t in tasks {
        assert!(matches!(t.await.unwrap().unwrap(), BatchOutcome::Stored(_)));
    }
    let after = db.writer_stats();
    // The holding job's group, then the 20 uploads in groups of at most
    // `BULK_GROUP` (8, 8 and 4), one right after the other.
    assert_eq!(after.jobs - before.jobs, 21, "{before:?} {after:?}");
    assert_eq!(
        after.groups - before.groups,
        1 + 20u64.div_ceil(writer::BULK_GROUP as u64),
        "{before:?} {after:?}"
    );
    let c = db.counts("s").await.unwrap();
    assert_eq!(
        c,
        Counts {
            batches: 20,
            original: 0,
            current: 20,
            pairs: 0
        }
    );
    assert_eq!(db.samples("s").await.unwrap().len(), 20);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_retries_of_one_key_in_one_group_store_once() {
    let (_d, db, hold, before) = held_session().await;
    let mut tasks = Vec::new();
    for fp in ["same", "same", "other"] {
        let db = db.clone();
        tasks.push(tokio::spawn(async move {
            store(
                &db,
                "s",
                Some("key"),
                fp,
                vec![sample(Frame::Original, 3, false)],
            )
            .await
            .unwrap()
        }));
        // Keep the order of arrival.
        tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    }
    hold.await.unwrap().unwrap();
    let outs: Vec<BatchOutcome> = futures_util::future::join_all(tasks)
        .await
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    assert_eq!(db.writer_stats().groups - before.groups, 2);
    let BatchOutcome::Stored(first) = &outs[0] else {
        panic!("{outs:?}")
    };
    assert_eq!(outs[1], BatchOutcome::Replayed(first.clone()));
    assert_eq!(outs[2], BatchOutcome::Conflict);
    assert_eq!(db.counts("s").await.unwrap().batches, 1);
    assert_eq!(db.samples("s").await.unwrap().len(), 1);
    // A later retry is answered from a reader, the same.
    let again = store(
        &db,
        "s",
        Some("key"),
        "same",
        vec![sample(Frame::Original, 3, false)],
    )
    .await
    .unwrap();
    assert_eq!(again, BatchOutcome::Replayed(first.clone()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_job_does_not_fail_its_group() {
    let (_d, db, hold, before) = held_session().await;
    let good = |i: i64| {
        let db = db.clone();
        tokio::spawn(async move {
            store(
                &db,
                "s",
                None,
                "fp",
                vec![sample(Frame::Current, i, false); 3],
            )
            .await
        })
    };
    let a = good(1);
    tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    // A batch of a session that does not exist: its first write (the
    // counters row) fails the foreign key.
    let bad = {
        let db = db.clone();
        tokio::spawn(async move {
            store(
                &db,
                "nope",
                None,
                "fp",
                vec![sample(Frame::Current, 1, false)],
            )
            .await
        })
    };
    tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    // A job that panics.
    let panicking = {
        let w = db.writer().clone();
        tokio::spawn(async move {
            w.write(|c| {
                c.execute(
                    "INSERT INTO robots (id, name, model, created_at) VALUES ('r', 'r', '{}', 0)",
                    [],
                )
                .map_err(writer::sqlite_error)?;
                if true {
                    panic!("job panics after a write");
                }
                Ok(())
            })
            .await
        })
    };
    tokio::time::sleep(std::time::Duration::from_millis(10)).await;
    let b = good(2);
    hold.await.unwrap().unwrap();
    assert!(matches!(a.await.unwrap(), Ok(BatchOutcome::Stored(_))));
    assert!(matches!(b.await.unwrap(), Ok(BatchOutcome::Stored(_))));
    assert!(bad.await.unwrap().is_err());
    assert!(panicking.await.unwrap().is_err());
    let after = db.writer_stats();
    assert_eq!(after.groups - before.groups, 2, "{before:?} {after:?}");
    assert_eq!(after.jobs - before.jobs, 5);
    assert_eq!(
        db.counts("s").await.unwrap(),
        Counts {
            batches: 2,
            original: 0,
            current: 6,
            pairs: 0
        }
    );
    assert_eq!(db.counts("nope").await.unwrap(), Counts::default());
    assert!(
        db.list_robots(None).await.unwrap().is_empty(),
        "the panicking job's write is undone"
    );
    // The writer still works.
    store(
        &db,
        "s",
        None,
        "fp",
        vec![sample(Frame::Original, 1, false)],
    )
    .await
    .unwrap();
    assert_eq!(db.counts("s").await.unwrap().pairs, 1);
}

#[tokio::test]
async fn the_writer_commits_in_wal_and_leaves_the_sync_to_its_thread() {
    let (dir, db) = open().await;
    let (journal, sync): (String, i64) = db
        .writer()
        .write(|c| {
            let j: String = c
                .query_row("PRAGMA journal_mode", [], |r| r.get(0))
                .map_err(writer::sqlite_error)?;
            let s: i64 = c
                .query_row("PRAGMA synchronous", [], |r| r.get(0))
                .map_err(writer::sqlite_error)?;
            Ok((j, s))
        })
        .await
        .unwrap();
    assert_eq!(journal, "wal");
    assert_eq!(sync, 1, "synchronous=NORMAL: the sync thread syncs the WAL");
    assert!(
        dir.path().join("t.db-wal").is_file(),
        "the WAL the sync thread syncs"
    );
    // The readers keep FULL (they never commit).
    let s: i64 = sqlx::query_scalar("PRAGMA synchronous")
        .fetch_one(&db.pool)
        .await
        .unwrap();
    assert_eq!(s, 2);
}

/// A writer on a fresh WAL database in `dir` with `sync` as its sync.
async fn writer_with(dir: &std::path::Path, sync: writer::SyncFn) -> (Writer, SqlitePool) {
    let opts = SqliteConnectOptions::from_str("sqlite:")
        .unwrap()
        .filename(dir.join("w.db"))
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal);
    let mut conn = opts.clone().connect().await.unwrap();
    sqlx::query("CREATE TABLE t (x INTEGER)")
        .execute(&mut conn)
        .await
        .unwrap();
    let readers = SqlitePoolOptions::new()
        .connect_with(opts.read_only(true))
        .await
        .unwrap();
    (Writer::start(conn, sync).unwrap(), readers)
}

fn insert(w: &Writer, x: i64) -> impl std::future::Future<Output = Result<()>> + '_ {
    w.write(move |c| {
        c.execute("INSERT INTO t (x) VALUES (?)", [x])
            .map(|_| ())
            .map_err(writer::sqlite_error)
    })
}

/// A sync that counts its calls and returns only when the gate (the
/// sender) lets it, once per message.
fn gated_sync() -> (
    std::sync::mpsc::Sender<()>,
    Arc<std::sync::atomic::AtomicUsize>,
    writer::SyncFn,
) {
    let (gate, gate_rx) = std::sync::mpsc::channel::<()>();
    let syncs = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let counted = syncs.clone();
    let sync: writer::SyncFn = Box::new(move || {
        counted.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        gate_rx
            .recv()
            .map_err(|_| std::io::Error::other("gate closed"))
    });
    (gate, syncs, sync)
}

/// Rows of `t` (holding `x`, if given), read by a reader.
async fn rows_of(readers: &SqlitePool, x: Option<i64>) -> i64 {
    sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM t WHERE ?1 IS NULL OR x = ?1")
        .bind(x)
        .fetch_one(readers)
        .await
        .unwrap()
}

/// Polls `done` every 5 ms for up to 2 s (the caller asserts after).
async fn for_a_while<F: std::future::Future<Output = bool>>(mut done: impl FnMut() -> F) {
    for _ in 0..400 {
        if done().await {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
}

#[tokio::test]
async fn a_write_is_answered_only_after_its_group_is_synced() {
    let dir = tempfile::tempdir().unwrap();
    let (gate, syncs, sync) = gated_sync();
    let (w, readers) = writer_with(dir.path(), sync).await;
    let w2 = w.clone();
    let mut first = tokio::spawn(async move { insert(&w2, 1).await });
    // Committed (a reader sees it) and being synced, but not answered.
    let mut seen = 0;
    for _ in 0..200 {
        seen = sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM t")
            .fetch_one(&readers)
            .await
            .unwrap();
        if seen == 1 && syncs.load(std::sync::atomic::Ordering::SeqCst) == 1 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    assert_eq!(seen, 1, "the group is committed before its sync");
    assert!(
        tokio::time::timeout(std::time::Duration::from_millis(100), &mut first)
            .await
            .is_err(),
        "answered before the sync returned"
    );
    // The writer goes on with the next group meanwhile: it is committed
    // too, and waits for the next sync.
    let w3 = w.clone();
    let second = tokio::spawn(async move { insert(&w3, 2).await });
    for _ in 0..200 {
        seen = sqlx::query_scalar::<_, i64>("SELECT COUNT(*) FROM t")
            .fetch_one(&readers)
            .await
            .unwrap();
        if seen == 2 {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    assert_eq!(seen, 2, "the next group runs while the first is synced");
    gate.send(()).unwrap();
    first.await.unwrap().unwrap();
    gate.send(()).unwrap();
    second.await.unwrap().unwrap();
    assert_eq!(syncs.load(std::sync::atomic::Ordering::SeqCst), 2);
    assert_eq!(w.stats().groups, 2);
}

/// A direct job inserting `x`; it first says it started (`started`) and
/// waits for `hold`, if given.
fn insert_direct(
    w: &Writer,
    lane: Lane,
    x: i64,
    started: Option<std::sync::mpsc::Sender<()>>,
    hold: Option<std::sync::mpsc::Receiver<()>>,
) -> impl std::future::Future<Output = Result<()>> + '_ {
    w.write_direct(lane, move |c| {
        if let Some(s) = started {
            let _ = s.send(());
        }
        if let Some(h) = hold {
            let _ = h.recv();
        }
        c.execute("INSERT INTO t (x) VALUES (?)", [x])
            .map(|_| ())
            .map_err(writer::sqlite_error)
    })
}

/// Waits (without blocking the runtime) for a job to say it started.
async fn arrived(rx: &std::sync::mpsc::Receiver<()>) {
    for _ in 0..5000 {
        if rx.try_recv().is_ok() {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    panic!("the job never started");
}

/// Waits until what the writer has queued ([`Writer::queued`]) passes `f`.
async fn until_queued(w: &Writer, what: &str, f: impl Fn((usize, usize, usize)) -> bool) {
    for _ in 0..1000 {
        if f(w.queued()) {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(2)).await;
    }
    panic!("never {what}: {:?}", w.queued());
}

/// A short write (`short_direct`: a direct job in the short lane, else
/// one sent with [`Writer::write`], which is the same) sent while a group
/// of batches 1..=8 runs (batch 9 waiting) cuts the group after the batch
/// running and joins it. Returns the order in which the rows were written,
/// and the groups committed after batch 0's.
async fn cut_by_a_short_write(short_direct: bool) -> (Vec<i64>, u64) {
    use std::sync::mpsc::channel;
    let dir = tempfile::tempdir().unwrap();
    let (w, readers) = writer_with(dir.path(), Box::new(|| Ok(()))).await;
    // Batch 0 holds the writer while batches 1..=9 queue up.
    let (release0, hold0) = channel();
    let (started0, running0) = channel();
    let w0 = w.clone();
    let b0 = tokio::spawn(async move {
        insert_direct(&w0, Lane::Bulk, 0, Some(started0), Some(hold0)).await
    });
    arrived(&running0).await;
    let (release1, hold1) = channel();
    let (started1, running1) = channel();
    let mut batches = Vec::new();
    let mut hold1 = Some(hold1);
    let mut started1 = Some(started1);
    for x in 1..=9 {
        let (wx, started, hold) = (w.clone(), started1.take(), hold1.take());
        batches.push(tokio::spawn(async move {
            insert_direct(&wx, Lane::Bulk, x, started, hold).await
        }));
        let n = x as usize;
        until_queued(&w, "the batch queued", |(_, _, b)| b == n).await;
    }
    // Batch 0's group commits; the writer takes all nine (batches 1..=8
    // are the next group, 9 waits for the one after), and batch 1 holds.
    release0.send(()).unwrap();
    arrived(&running1).await;
    assert_eq!(w.queued(), (0, 0, 0), "the writer took the nine batches");
    // Answered once synced, and counted before it is answered.
    b0.await.unwrap().unwrap();
    let groups_before = w.stats().groups;
    let ws = w.clone();
    let short = tokio::spawn(async move {
        if short_direct {
            insert_direct(&ws, Lane::Short, 100, None, None).await
        } else {
            insert(&ws, 100).await
        }
    });
    until_queued(&w, "the short write queued", |(a, s, _)| a + s == 1).await;
    release1.send(()).unwrap();
    short.await.unwrap().unwrap();
    for b in batches {
        b.await.unwrap().unwrap();
    }
    let groups = w.stats().groups - groups_before;
    let order = sqlx::query_scalar::<_, i64>("SELECT x FROM t ORDER BY rowid")
        .fetch_all(&readers)
        .await
        .unwrap();
    (order, groups)
}

#[tokio::test]
async fn a_short_write_cuts_a_long_group_of_batches() {
    for short_direct in [false, true] {
        let (order, groups) = cut_by_a_short_write(short_direct).await;
        let at = |x: i64| order.iter().position(|v| *v == x).unwrap();
        assert_eq!(order.len(), 11, "{order:?}");
        // Without the cut it would come after batch 8 (with batch 9).
        assert!(
            at(100) > at(1) && at(100) < at(6),
            "{short_direct}: {order:?}"
        );
        assert_eq!(order[..2], [0, 1], "{order:?}");
        // It joins batch 1's group, right after it; batches 2..=9 are the
        // next group.
        assert_eq!(at(100), 2, "{short_direct}: {order:?}");
        assert_eq!(groups, 2, "{short_direct}: {order:?}");
    }
}

#[tokio::test]
async fn batches_wait_for_the_sync_of_a_short_write_committed_before_them() {
    let dir = tempfile::tempdir().unwrap();
    let (gate, syncs, sync) = gated_sync();
    let (w, readers) = writer_with(dir.path(), sync).await;
    let count = |x: i64| rows_of(&readers, Some(x));
    // A short write, committed and held in its sync.
    let w1 = w.clone();
    let short = tokio::spawn(async move { insert(&w1, 1).await });
    for_a_while(|| async {
        count(1).await == 1 && syncs.load(std::sync::atomic::Ordering::SeqCst) == 1
    })
    .await;
    assert_eq!(count(1).await, 1, "the short write is committed");
    // A batch sent now is not committed while that sync runs.
    let w2 = w.clone();
    let batch = tokio::spawn(async move { insert_direct(&w2, Lane::Bulk, 2, None, None).await });
    until_queued(&w, "the batch taken", |(_, _, b)| b == 0).await;
    tokio::time::sleep(std::time::Duration::from_millis(150)).await;
    assert_eq!(
        count(2).await,
        0,
        "the batch waits for the short write's sync"
    );
    // Another short write is not held: it commits at once while the
    // first sync still runs, in a group of its own (a group of short
    // writes takes no batch); the batch, held once already, follows in
    // the next group.
    let w3 = w.clone();
    let second = tokio::spawn(async move { insert(&w3, 3).await });
    for_a_while(|| async { count(3).await == 1 && count(2).await == 1 }).await;
    assert_eq!(count(3).await, 1, "a short write is not held");
    assert_eq!(count(2).await, 1, "the batch follows it");
    assert_eq!(syncs.load(std::sync::atomic::Ordering::SeqCst), 1);
    // The first sync returns: the first write is answered; the next sync
    // answers the other two.
    gate.send(()).unwrap();
    short.await.unwrap().unwrap();
    gate.send(()).unwrap();
    second.await.unwrap().unwrap();
    batch.await.unwrap().unwrap();
    assert_eq!(syncs.load(std::sync::atomic::Ordering::SeqCst), 2);
    assert_eq!(
        w.stats().groups,
        3,
        "the second short write and the batch each in a group of its own"
    );
}

#[test]
fn batches_go_in_every_other_group_under_a_stream_of_short_writes() {
    // Short writes waiting whenever a group begins, and batches too.
    let mut passed_over = false;
    let mut taken = Vec::new();
    for _ in 0..6 {
        let take = writer::batch_room(true, passed_over).min(100);
        passed_over = writer::passes_over(true, take, true);
        taken.push(take);
    }
    let b = writer::BULK_WITH_SHORT;
    assert_eq!(taken, [0, b, 0, b, 0, b]);
    // No batch waiting: nothing is passed over.
    assert!(!writer::passes_over(true, 0, false));
    // A group of batches alone passes nothing over.
    assert_eq!(writer::batch_room(false, true), writer::BULK_GROUP);
    assert!(!writer::passes_over(false, 0, true));
}

#[tokio::test]
async fn batches_held_for_a_short_write_go_once_it_is_synced() {
    let dir = tempfile::tempdir().unwrap();
    let (gate, _syncs, sync) = gated_sync();
    let (w, readers) = writer_with(dir.path(), sync).await;
    let rows = || rows_of(&readers, None);
    let w1 = w.clone();
    let short = tokio::spawn(async move { insert(&w1, 1).await });
    // Committed (its sync held) before the batch is sent, so that the
    // batch cannot join its group.
    for_a_while(|| async { rows().await == 1 }).await;
    assert_eq!(rows().await, 1, "the short write is committed");
    let w2 = w.clone();
    let batch = tokio::spawn(async move { insert_direct(&w2, Lane::Bulk, 2, None, None).await });
    until_queued(&w, "the batch taken", |(_, _, b)| b == 0).await;
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    assert_eq!(rows().await, 1, "held");
    gate.send(()).unwrap();
    short.await.unwrap().unwrap();
    // Synced: the batch is committed without anything else arriving.
    for_a_while(|| async { rows().await == 2 }).await;
    assert_eq!(
        rows().await,
        2,
        "the batch goes once the short write is synced"
    );
    gate.send(()).unwrap();
    batch.await.unwrap().unwrap();
}

#[tokio::test]
async fn after_a_failed_sync_no_write_is_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let syncs = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let counted = syncs.clone();
    let sync: writer::SyncFn = Box::new(move || {
        counted.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        Err(std::io::Error::other("the disk went away"))
    });
    let (w, _readers) = writer_with(dir.path(), sync).await;
    for x in 0..3 {
        match insert(&w, x).await {
            Err(sqlx::Error::Io(e)) => assert!(e.to_string().contains("the disk went away"), "{e}"),
            other => panic!("write {x}: {other:?}"),
        }
    }
    assert_eq!(
        syncs.load(std::sync::atomic::Ordering::SeqCst),
        1,
        "no sync after a failed one"
    );
    assert_eq!(w.stats().groups, 0);
    w.close().await;
}

#[tokio::test]
async fn readers_cannot_write() {
    let (_d, db) = open().await;
    let r =
        sqlx::query("INSERT INTO robots (id, name, model, created_at) VALUES ('r', 'r', '{}', 0)")
            .execute(&db.pool)
            .await;
    assert!(r.is_err(), "the read pool is read-only");
}

fn spec_of(method: Method, grid: usize) -> SessionSpec {
    SessionSpec {
        method,
        chain: crate::core::chain::zebra_zero(),
        grid: (grid > 0).then(|| vec![nalgebra::Vector3::zeros(); grid]),
        cameras: Vec::new(),
        setup: Default::default(),
    }
}

fn random_batch(rng: &mut impl Rng, camera: bool) -> Vec<Sample> {
    let frame = if rng.gen_bool(0.5) {
        Frame::Original
    } else {
        Frame::Current
    };
    let n = rng.gen_range(1..12);
    (0..n)
        .map(|_| {
            let mut s = sample(
                frame,
                rng.gen_range(-3..15),
                camera && frame == Frame::Current && rng.gen_bool(0.6),
            );
            // Tell samples of one point apart.
            s.position = Some([s.point as f64, rng.gen(), rng.gen()]);
            s
        })
        .collect()
}

/// Pairs, batches and sample counts of a recount over every sample.
fn recount(spec: &SessionSpec, samples: &[Sample], batches: i64) -> Counts {
    Counts {
        batches,
        original: samples
            .iter()
            .filter(|s| s.frame == Frame::Original)
            .count() as i64,
        current: samples.iter().filter(|s| s.frame == Frame::Current).count() as i64,
        pairs: spec.count_pairs(samples) as i64,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn counters_agree_with_a_recount_of_all_samples() {
    let (_d, db) = open().await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    for case in 0..24 {
        let (method, grid) = match case % 4 {
            0 => (Method::Internal, 0),
            1 => (Method::Internal, 6),
            2 => (Method::Velocity, 9),
            _ => (Method::Camera, 0),
        };
        let spec = spec_of(method, grid);
        let pairing = Pairing {
            current_image_only: method == Method::Camera,
            grid_points: grid as i64,
            ..Pairing::default()
        };
        let sid = format!("s{case}");
        db.insert_session(&session(&sid, method.as_str(), (grid > 0).then_some(grid)))
            .await
            .unwrap();
        let mut all = Vec::new();
        for b in 0..rng.gen_range(1..10) {
            let batch = random_batch(&mut rng, method == Method::Camera);
            all.extend(batch.iter().cloned());
            let out = store_paired(&db, &sid, None, "fp", batch, pairing)
                .await
                .unwrap();
            let want = recount(&spec, &all, b + 1);
            let BatchOutcome::Stored(answer) = out else {
                panic!("{out:?}")
            };
            assert!(
                answer.ends_with(&format!(
                    " {} {} {} {}",
                    want.batches, want.original, want.current, want.pairs
                )),
                "case {case} batch {b}: {answer} vs {want:?}"
            );
            assert_eq!(db.counts(&sid).await.unwrap(), want, "case {case}");
        }
        assert_eq!(db.samples(&sid).await.unwrap(), all, "case {case}");
        let latest: Vec<Sample> = db.latest_samples(&sid).await.unwrap();
        assert_eq!(
            spec.latest(&latest),
            spec.latest(&all),
            "case {case}: the latest samples"
        );
        assert_eq!(latest.len(), spec.latest(&all).len(), "case {case}");
        if case == 11 {
            // The other half reads through the pool (as when the database
            // is busy), held to the same recount.
            db.close_inline_readers();
        }
    }
}

/// A database of an earlier schema, in a temporary directory: a connection
/// to a new file on which `migrations` were run, in order.
async fn old_database(migrations: &[&str]) -> (tempfile::TempDir, sqlx::SqliteConnection) {
    let dir = tempfile::tempdir().unwrap();
    let mut conn = sqlx::sqlite::SqliteConnection::connect(&format!(
        "sqlite://{}?mode=rwc",
        dir.path().join("old.db").display()
    ))
    .await
    .unwrap();
    for sql in migrations {
        sqlx::raw_sql(sql).execute(&mut conn).await.unwrap();
    }
    (dir, conn)
}

#[tokio::test]
async fn migration_0003_backfills_counters_of_existing_rows() {
    let (_dir, mut conn) =
        old_database(&[include_str!("../../../migrations/sqlite/0001_init.sql")]).await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut want = Vec::new();
    let mut want_latest = Vec::new();
    let mut seq = 0i64;
    for (case, (method, grid)) in [
        (Method::Internal, 0),
        (Method::Internal, 5),
        (Method::Camera, 0),
        (Method::Velocity, 0),
    ]
    .into_iter()
    .enumerate()
    {
        let sid = format!("s{case}");
        let s = session(&sid, method.as_str(), (grid > 0).then_some(grid));
        sqlx::query(
            "INSERT INTO sessions (id, method, robot, grid, created_at) VALUES (?, ?, ?, ?, 0)",
        )
        .bind(&s.id)
        .bind(&s.method)
        .bind(s.robot.json())
        .bind(s.grid.as_ref().map(Stored::json))
        .execute(&mut conn)
        .await
        .unwrap();
        let mut all = Vec::new();
        let mut latest = std::collections::BTreeMap::new();
        let batches = if case == 3 { 0 } else { 6 };
        for _ in 0..batches {
            seq += 1;
            let batch = random_batch(&mut rng, method == Method::Camera);
            sqlx::query("INSERT INTO batches (seq, id, session_id, frame, fingerprint, response, created_at) VALUES (?, ?, ?, ?, '', '', 0)")
                .bind(seq)
                .bind(format!("b{seq}"))
                .bind(&sid)
                .bind(batch[0].frame.as_str())
                .execute(&mut conn)
                .await
                .unwrap();
            for (i, x) in batch.iter().enumerate() {
                sqlx::query("INSERT INTO samples (batch_seq, idx, session_id, frame, point, position, image) VALUES (?, ?, ?, ?, ?, '[0,0,0]', ?)")
                    .bind(seq)
                    .bind(i as i64)
                    .bind(&sid)
                    .bind(x.frame.as_str())
                    .bind(x.point)
                    .bind(x.image.map(|_| "[1,2]"))
                    .execute(&mut conn)
                    .await
                    .unwrap();
                latest.insert((sid.clone(), x.point, x.frame), (seq, i as i64));
            }
            all.extend(batch);
        }
        want.push((sid, recount(&spec_of(method, grid), &all, batches)));
        want_latest.extend(latest);
    }
    sqlx::raw_sql(include_str!("../../../migrations/sqlite/0003_counters.sql"))
        .execute(&mut conn)
        .await
        .unwrap();
    for (sid, want) in want {
        let r: (i64, i64, i64, i64) = sqlx::query_as(
            "SELECT batches, original, current, pairs FROM session_counters WHERE session_id = ?",
        )
        .bind(&sid)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        assert_eq!(
            Counts {
                batches: r.0,
                original: r.1,
                current: r.2,
                pairs: r.3
            },
            want,
            "{sid}"
        );
    }
    let mut got = std::collections::BTreeMap::new();
    type LatestRow = (
        String,
        i64,
        Option<i64>,
        Option<i64>,
        Option<i64>,
        Option<i64>,
    );
    let rows: Vec<LatestRow> = sqlx::query_as(
        "SELECT session_id, point, original_seq, original_idx, current_seq, current_idx
             FROM session_points",
    )
    .fetch_all(&mut conn)
    .await
    .unwrap();
    for (sid, point, os, oi, cs, ci) in rows {
        if let (Some(s), Some(i)) = (os, oi) {
            got.insert((sid.clone(), point, Frame::Original), (s, i));
        }
        if let (Some(s), Some(i)) = (cs, ci) {
            got.insert((sid, point, Frame::Current), (s, i));
        }
    }
    assert_eq!(got, want_latest.into_iter().collect());
}

#[tokio::test]
async fn close_finishes_the_writes_sent() {
    let (d, db) = open().await;
    db.insert_session(&session("s", "internal", None))
        .await
        .unwrap();
    let db2 = Arc::new(db.clone());
    let t = tokio::spawn(async move {
        store(
            &db2,
            "s",
            None,
            "fp",
            vec![sample(Frame::Current, 0, false)],
        )
        .await
    });
    tokio::task::yield_now().await;
    db.close().await;
    let r = t.await.unwrap();
    let db = open_at(&d.path().join("t.db")).await.unwrap();
    // Either the write was taken before the close and is stored, or it
    // was refused; never acknowledged and lost.
    let c = db.counts("s").await.unwrap();
    assert_eq!(r.is_ok(), c.batches == 1, "{r:?} {c:?}");
}

/// Frames in the WAL of the database at `path` (from a checkpoint on a
/// connection of its own, which itself may let the WAL start over at the
/// next write: call it once, at the end).
async fn wal_frames(path: &std::path::Path) -> i64 {
    let mut c = SqliteConnectOptions::from_str("sqlite:")
        .unwrap()
        .filename(path)
        .connect()
        .await
        .unwrap();
    let (_, log, _): (i64, i64, i64) = sqlx::query_as("PRAGMA wal_checkpoint(PASSIVE)")
        .fetch_one(&mut c)
        .await
        .unwrap();
    c.close().await.unwrap();
    log
}

#[tokio::test]
async fn asked_to_the_writer_lets_the_wal_start_over() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.db");
    // The checkpointer never asks; the test does.
    let never = checkpoint::WalLimits {
        restart_frames: i64::MAX,
        tail_frames: 0,
    };
    let db = Arc::new(
        SqliteStore::open_with(&path, Options::default(), never)
            .await
            .unwrap(),
    );
    db.insert_session(&session("s", "internal", None))
        .await
        .unwrap();
    let batch = || {
        (0..18)
            .map(|p| sample(Frame::Current, p, false))
            .collect::<Vec<_>>()
    };
    for b in 0..60 {
        store(&db, "s", None, &format!("a{b}"), batch())
            .await
            .unwrap();
    }
    let wal_file = path.with_extension("db-wal");
    let grown = std::fs::metadata(&wal_file).unwrap().len();
    db.writer()
        .wal_restart()
        .store(true, std::sync::atomic::Ordering::Relaxed);
    // The group after which the writer copies the rest of the WAL, then
    // one that writes the WAL from its start.
    store(&db, "s", None, "b0", batch()).await.unwrap();
    assert!(!db
        .writer()
        .wal_restart()
        .load(std::sync::atomic::Ordering::Relaxed));
    store(&db, "s", None, "b1", batch()).await.unwrap();
    let after = wal_frames(&path).await;
    // 62 batches of a few pages each if the WAL had not started over.
    assert!(after < 20, "{after} frames after the WAL started over");
    // Under `kept_bytes`, the file is kept to be written over, not cut.
    let kept = std::fs::metadata(&wal_file).unwrap().len();
    assert!(kept >= grown, "WAL file {grown} bytes, then {kept}");
    assert_eq!(db.counts("s").await.unwrap().batches, 62);
    db.close().await;
}

#[test]
fn a_wal_that_reached_the_restart_size_is_kept_when_it_starts_over() {
    let limits = checkpoint::WalLimits::default();
    let restart_bytes = limits.restart_frames * checkpoint::FRAME_BYTES;
    assert!(limits.kept_bytes() > restart_bytes);
    assert!(limits.kept_bytes() <= restart_bytes * 2);
    let never = checkpoint::WalLimits {
        restart_frames: i64::MAX,
        tail_frames: 0,
    };
    assert_eq!(never.kept_bytes(), i64::MAX);
}

/// A sample with every optional field drawn at random (some absent), its
/// numbers of all magnitudes, for the exactness of migration 0007.
fn random_full_sample(rng: &mut impl Rng, frame: Frame) -> Sample {
    let mut x = || -> f64 { rng.gen_range(-1.0..1.0) * 10f64.powi(rng.gen_range(-12..9)) };
    let (joints, position, image, depth) = (
        (0..6).map(|_| x()).collect::<Vec<_>>(),
        [x(), x(), x()],
        [x(), x()],
        x(),
    );
    Sample {
        frame,
        point: rng.gen_range(-5..40),
        joints: rng.gen_bool(0.6).then_some(joints),
        position: rng.gen_bool(0.6).then_some(position),
        image: rng.gen_bool(0.4).then_some(image),
        depth: rng.gen_bool(0.4).then_some(depth),
        camera: None,
        tool_pose: None,
    }
}

#[tokio::test]
async fn migration_0007_moves_every_sample_into_its_batch_exactly() {
    let (_dir, mut conn) = old_database(&[
        include_str!("../../../migrations/sqlite/0001_init.sql"),
        include_str!("../../../migrations/sqlite/0002_cells_tokens.sql"),
        include_str!("../../../migrations/sqlite/0003_counters.sql"),
        include_str!("../../../migrations/sqlite/0004_acceptance.sql"),
        include_str!("../../../migrations/sqlite/0005_domain_records.sql"),
        include_str!("../../../migrations/sqlite/0006_samples_clustered.sql"),
    ])
    .await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // batch seq → (session, its samples in order); one batch of none.
    let mut want: Vec<(i64, String, Vec<Sample>)> = Vec::new();
    for (seq, sid) in (1..=30).zip(["a", "b", "c"].iter().cycle()) {
        if seq <= 3 {
            sqlx::query(
                "INSERT INTO sessions (id, method, robot, created_at) VALUES (?, 'camera', '{}', 0)",
            )
            .bind(sid)
            .execute(&mut conn)
            .await
            .unwrap();
        }
        let frame = if rng.gen_bool(0.5) {
            Frame::Original
        } else {
            Frame::Current
        };
        let n = if seq == 7 { 0 } else { rng.gen_range(1..40) };
        let batch: Vec<Sample> = (0..n)
            .map(|_| random_full_sample(&mut rng, frame))
            .collect();
        sqlx::query("INSERT INTO batches (seq, id, session_id, frame, fingerprint, response, created_at) VALUES (?, ?, ?, ?, '', '', 0)")
            .bind(seq)
            .bind(format!("b{seq}"))
            .bind(sid)
            .bind(frame.as_str())
            .execute(&mut conn)
            .await
            .unwrap();
        // Stored as the writer stored samples before 0007: the vectors as
        // serde_json's texts, depth as a REAL.
        for (i, s) in batch.iter().enumerate() {
            sqlx::query("INSERT INTO samples (session_id, batch_seq, idx, frame, point, joints, position, image, depth) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)")
                .bind(sid)
                .bind(seq)
                .bind(i as i64)
                .bind(s.frame.as_str())
                .bind(s.point)
                .bind(s.joints.as_ref().map(|v| serde_json::to_string(v).unwrap()))
                .bind(s.position.map(|v| serde_json::to_string(&v).unwrap()))
                .bind(s.image.map(|v| serde_json::to_string(&v).unwrap()))
                .bind(s.depth)
                .execute(&mut conn)
                .await
                .unwrap();
        }
        want.push((seq, sid.to_string(), batch));
    }
    sqlx::raw_sql(include_str!(
        "../../../migrations/sqlite/0007_samples_in_batches.sql"
    ))
    .execute(&mut conn)
    .await
    .unwrap();
    let rows: Vec<(i64, String, String)> =
        sqlx::query_as("SELECT seq, session_id, samples FROM batches ORDER BY seq")
            .fetch_all(&mut conn)
            .await
            .unwrap();
    assert_eq!(rows.len(), want.len());
    for ((seq, sid, text), (want_seq, want_sid, batch)) in rows.into_iter().zip(&want) {
        assert_eq!((seq, &sid), (*want_seq, want_sid));
        let mut got = Vec::new();
        crate::db::ingest::decode_samples(&text, &mut got).unwrap();
        assert_eq!(&got, batch, "batch {seq}: {text}");
    }
    let left: Option<(String,)> =
        sqlx::query_as("SELECT name FROM sqlite_master WHERE name = 'samples'")
            .fetch_optional(&mut conn)
            .await
            .unwrap();
    assert_eq!(left, None, "the samples table is gone");
    // A session's samples in order come from the new index.
    let plan: Vec<(i64, i64, i64, String)> = sqlx::query_as(
        "EXPLAIN QUERY PLAN SELECT samples FROM batches WHERE session_id = 'a' ORDER BY seq",
    )
    .fetch_all(&mut conn)
    .await
    .unwrap();
    assert!(
        plan.iter().any(|r| r.3.contains("batches_by_session")),
        "{plan:?}"
    );
}

#[tokio::test]
async fn a_batch_s_samples_are_read_back_exactly() {
    let (_d, db) = open().await;
    db.insert_session(&session("s", "camera", None))
        .await
        .unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut all = Vec::new();
    for k in 0..5 {
        let frame = if k % 2 == 0 {
            Frame::Current
        } else {
            Frame::Original
        };
        let batch: Vec<Sample> = (0..25)
            .map(|_| random_full_sample(&mut rng, frame))
            .collect();
        let pairing = Pairing {
            current_image_only: true,
            grid_points: 0,
            ..Pairing::default()
        };
        store_paired(&db, "s", None, "fp", batch.clone(), pairing)
            .await
            .unwrap();
        all.extend(batch);
    }
    assert_eq!(db.samples("s").await.unwrap(), all);
}

#[tokio::test]
async fn a_session_s_batches_are_found_by_one_index_and_each_batch_enters_two() {
    let (_d, db) = open().await;
    // Reading a session's batches in order searches the index of the
    // idempotency keys (which begins with the session) and sorts by seq;
    // no scan of the table.
    for q in [
        "SELECT samples FROM batches WHERE session_id = 'a' ORDER BY seq",
        LATEST_BATCHES,
    ] {
        let plan: Vec<(i64, i64, i64, String)> = sqlx::query_as(&format!("EXPLAIN QUERY PLAN {q}"))
            .bind("a")
            .fetch_all(&db.pool)
            .await
            .unwrap();
        let details: Vec<&str> = plan.iter().map(|r| r.3.as_str()).collect();
        assert!(
            details.iter().any(|d| d
                .contains("SEARCH batches USING INDEX sqlite_autoindex_batches_2")
                || d.contains("SEARCH batches USING INTEGER PRIMARY KEY")),
            "{q}: {details:?}"
        );
        assert!(
            !details.iter().any(|d| d.starts_with("SCAN batches")),
            "{q}: {details:?}"
        );
    }
    // A batch row enters the unique indexes of its id and of its session's
    // key, and nothing else (migration 0009).
    let indexes: Vec<(String,)> = sqlx::query_as(
        "SELECT name FROM sqlite_master WHERE type = 'index' AND tbl_name = 'batches' ORDER BY name",
    )
    .fetch_all(&db.pool)
    .await
    .unwrap();
    let names: Vec<&str> = indexes.iter().map(|(n,)| n.as_str()).collect();
    assert_eq!(
        names,
        ["sqlite_autoindex_batches_1", "sqlite_autoindex_batches_2"]
    );
}
