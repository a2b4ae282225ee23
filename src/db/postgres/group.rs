//! Group commit on PostgreSQL: the measurement batches waiting at one
//! instance are stored together, in two statements and one transaction,
//! as SQLite's single writer stores its groups.
//!
//! # Why
//!
//! A batch stored alone ([`super::ingest`]) costs PostgreSQL two
//! statements, a commit and the round trips around them. On a machine
//! where recal and PostgreSQL share the cores, that CPU is the throughput
//! (docs/results.md, issue 33: PostgreSQL's processes took 490–556 µs per
//! batch stored alone). In a group the statements, the commit and its WAL
//! flush are paid once for every batch of the group, and a point's row is
//! written only when its state changes (a batch names its points in its
//! own row, by which its latest samples are found: migration 0003).
//!
//! # How
//!
//! [`Groups::send`] queues a batch; a dispatcher takes every batch waiting
//! (at most [`MAX_GROUP`], and [`MAX_GROUP_BYTES`] of samples) whenever one
//! of [`GROUPS`] groups may run, and forms the next group only once the one
//! before has sent its write, so under load the groups grow with the
//! queue, and with one client a batch waits for nothing. A group, on one
//! connection:
//!
//! 1. [`READ`], one statement (one snapshot): the counters of the group's
//!    sessions, the batches already stored under its keys, and the stored
//!    state of its points.
//! 2. Here, in the group's order: a batch whose key is stored is answered
//!    with that batch's answer (same body) or a conflict; a batch whose key
//!    an earlier batch of the group has is answered the same way once that
//!    one is committed; every other batch is applied to its session's
//!    state as it stands after the group's earlier batches (counts, points,
//!    its answer).
//! 3. [`WRITE`], one statement (so one transaction, one commit): it locks
//!    the group's sessions' counters in the order of their ids (two groups
//!    never wait for each other in a cycle), and for each session whose
//!    counters still hold the batch count read in step 1 updates them and
//!    stores its batches (numbered in the group's order, each with its
//!    points' labels) and the points whose state changes. It answers the
//!    sessions it wrote.
//! 4. The batches of a session that another instance wrote meanwhile are
//!    stored again alone ([`super::ingest::store_alone`], which ends under
//!    the session's lock); so is every batch of a group whose statement
//!    failed for another reason than an unreachable database (a key stored
//!    by another instance at the same moment breaks the unique constraint:
//!    alone, the batch finds it and answers its answer; a deadlock or a
//!    serialization failure is tried again the same way).
//!
//! Nothing is answered before the statement that stores it has committed.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::Arc;

use sqlx::postgres::PgPool;
use sqlx::Row;
use tokio::sync::{mpsc, oneshot, Semaphore};

use super::ingest::store_alone;
use super::{classify, sqlstate};
use crate::db::ingest::{NewBatch, PointState};
use crate::db::{new_id, now_ms, BatchOutcome, Counts, Result};

/// Groups that may run at once at one instance (each on a connection of
/// its own). One: the batches arriving while a group is read, computed and
/// committed make the next group. In the load bench (48 clients, 2 cores
/// shared with PostgreSQL; docs/results.md, issue 33; a trial build
/// that wrote only the points' changed states, as this does, but no
/// labels of the batch's points) two slots made the
/// groups of 3 instances smaller and cost PostgreSQL 340–414 µs per batch
/// (2,431–2,875 batches/s), one slot 186–191 µs (4,297–4,346 /s); the
/// instances' groups overlap one another's commits instead.
pub const GROUPS: usize = 1;
/// Most batches in a group.
pub const MAX_GROUP: usize = 32;
/// Most bytes of samples (their JSON) in a group; a larger batch goes in a
/// group of its own.
pub const MAX_GROUP_BYTES: usize = 4 << 20;
/// Batches that may wait for a group before senders wait to queue.
pub const QUEUE: usize = 4096;

/// The counters, the keys and the points a group depends on, in one
/// snapshot: rows of kind 0 (a session's counters), 1 (a batch stored
/// under one of the group's keys) and 2 (a point's stored state).
const READ: &str = "SELECT 0::int2, c.session_id, c.batches, c.original, c.current, c.pairs,
            NULL::text, NULL::text, NULL::text, NULL::bigint, NULL::boolean, NULL::boolean,
            NULL::boolean
     FROM session_counters c WHERE c.session_id = ANY($1::text[])
     UNION ALL
     SELECT 1::int2, k.session_id, NULL, NULL, NULL, NULL,
            k.idempotency_key, k.fingerprint, k.response, NULL, NULL, NULL, NULL
     FROM unnest($2::text[], $3::text[]) AS q(s, key)
     JOIN batches k ON k.session_id = q.s AND k.idempotency_key = q.key
     UNION ALL
     SELECT 2::int2, p.session_id, NULL, NULL, NULL, NULL, NULL, NULL, NULL,
            p.point, p.original, p.current, p.current_image
     FROM unnest($4::text[], $5::bigint[]) AS q(s, pt)
     JOIN session_points p ON p.session_id = q.s AND p.point = q.pt";

/// The group's sessions' counters (where they still hold the count read),
/// batches and the points whose state changes, in one statement; the
/// sessions written.
const WRITE: &str = "WITH u AS (
         SELECT * FROM unnest($1::text[], $2::bigint[], $3::bigint[], $4::bigint[], $5::bigint[],
                              $6::bigint[])
             AS u(session_id, expected, batches, original, current, pairs)
     ), l AS (
         SELECT c.session_id FROM session_counters c
         WHERE c.session_id IN (SELECT session_id FROM u)
         ORDER BY c.session_id
         FOR UPDATE
     ), c AS (
         UPDATE session_counters s
         SET batches = u.batches, original = u.original, current = u.current, pairs = u.pairs
         FROM u JOIN l ON l.session_id = u.session_id
         WHERE s.session_id = u.session_id AND s.batches = u.expected
         RETURNING s.session_id
     ), b AS (
         INSERT INTO batches (id, session_id, frame, idempotency_key, fingerprint, response,
                              created_at, created_by, samples, points)
         SELECT j.id, j.session_id, j.frame, j.key, j.fp, j.response, j.created_at, j.created_by,
                j.samples, j.points::bigint[]
         FROM unnest($7::text[], $8::text[], $9::text[], $10::text[], $11::text[], $12::text[],
                     $13::bigint[], $14::text[], $15::text[], $16::text[]) WITH ORDINALITY
             AS j(id, session_id, frame, key, fp, response, created_at, created_by, samples,
                  points, ord)
         WHERE j.session_id IN (SELECT session_id FROM c)
         ORDER BY j.ord
         RETURNING 1
     ), p AS (
         INSERT INTO session_points (session_id, point, original, current, current_image)
         SELECT q.session_id, q.point, q.o, q.c, q.ci
         FROM unnest($17::text[], $18::bigint[], $19::boolean[], $20::boolean[], $21::boolean[])
             AS q(session_id, point, o, c, ci)
         WHERE q.session_id IN (SELECT session_id FROM c)
         ON CONFLICT (session_id, point) DO UPDATE SET
             original = excluded.original,
             current = excluded.current,
             current_image = excluded.current_image
         RETURNING 1
     )
     SELECT session_id FROM c";

type Reply = oneshot::Sender<Result<BatchOutcome>>;

struct Job {
    batch: NewBatch,
    reply: Reply,
}

/// The queue of batches waiting for a group.
#[derive(Debug)]
pub(super) struct Groups {
    tx: std::sync::Mutex<Option<mpsc::Sender<Job>>>,
    done: tokio::sync::Mutex<Option<tokio::task::JoinHandle<()>>>,
}

impl Groups {
    /// Starts the dispatcher on `pool`.
    pub(super) fn start(pool: PgPool) -> Groups {
        let (tx, rx) = mpsc::channel(QUEUE);
        let done = tokio::spawn(dispatch(pool, rx));
        Groups {
            tx: std::sync::Mutex::new(Some(tx)),
            done: tokio::sync::Mutex::new(Some(done)),
        }
    }

    /// Stores `batch` in the next group; answers once that group's
    /// statement has committed (or failed).
    pub(super) async fn send(&self, batch: NewBatch) -> Result<BatchOutcome> {
        let tx = self
            .tx
            .lock()
            .ok()
            .and_then(|t| t.clone())
            .ok_or(sqlx::Error::PoolClosed)?;
        let (reply, answer) = oneshot::channel();
        tx.send(Job { batch, reply })
            .await
            .map_err(|_| sqlx::Error::PoolClosed)?;
        answer.await.map_err(|_| sqlx::Error::PoolClosed)?
    }

    /// Takes no more batches, and waits for the groups running.
    pub(super) async fn close(&self) {
        if let Ok(mut t) = self.tx.lock() {
            t.take();
        }
        if let Some(done) = self.done.lock().await.take() {
            let _ = done.await;
        }
    }
}

async fn dispatch(pool: PgPool, mut rx: mpsc::Receiver<Job>) {
    let slots = Arc::new(Semaphore::new(GROUPS));
    let mut next: Option<Job> = None;
    // The previous group's signal that it has sent its write.
    let mut previous: Option<oneshot::Receiver<()>> = None;
    loop {
        let Ok(slot) = slots.clone().acquire_owned().await else {
            break;
        };
        // A group is formed once the one before it has been read and
        // computed: while that one waits for its commit, the batches
        // arriving meanwhile make the next group (under load the groups
        // stay large instead of racing each other one batch at a time).
        if let Some(sent) = previous.take() {
            let _ = sent.await;
        }
        let first = match next.take() {
            Some(j) => j,
            None => match rx.recv().await {
                Some(j) => j,
                None => break,
            },
        };
        let mut bytes = first.batch.samples.len();
        let mut jobs = vec![first];
        while jobs.len() < MAX_GROUP && bytes < MAX_GROUP_BYTES {
            match rx.try_recv() {
                Ok(j) if bytes + j.batch.samples.len() > MAX_GROUP_BYTES => {
                    next = Some(j);
                    break;
                }
                Ok(j) => {
                    bytes += j.batch.samples.len();
                    jobs.push(j);
                }
                Err(_) => break,
            }
        }
        let pool = pool.clone();
        let (sent, sent_rx) = oneshot::channel();
        previous = Some(sent_rx);
        tokio::spawn(async move {
            run(&pool, jobs, sent).await;
            drop(slot);
        });
    }
    // Every group running finishes before the pool closes.
    let _ = slots.acquire_many(GROUPS as u32).await;
}

/// A group's failure as every batch of the group is answered it when the
/// database is not there (`Some`), or `None` when its batches are to be
/// stored alone: a key inserted by another instance at the same moment, a
/// deadlock or a serialization failure (which [`classify`] would answer as
/// unavailable), an error of one batch.
fn unavailable(e: sqlx::Error) -> Option<sqlx::Error> {
    if matches!(sqlstate(&e).as_deref(), Some("23505" | "40P01" | "40001")) {
        return None;
    }
    match classify(e) {
        e @ (sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_)) => Some(e),
        _ => None,
    }
}

/// The same unavailability again, for another batch of the group.
fn again(e: &sqlx::Error) -> sqlx::Error {
    match e {
        sqlx::Error::PoolTimedOut => sqlx::Error::PoolTimedOut,
        sqlx::Error::PoolClosed => sqlx::Error::PoolClosed,
        other => sqlx::Error::Io(std::io::Error::other(other.to_string())),
    }
}

/// Runs a group; `sent` is told once its write is sent (or it ends).
async fn run(pool: &PgPool, jobs: Vec<Job>, sent: oneshot::Sender<()>) {
    let batches: Vec<&NewBatch> = jobs.iter().map(|j| &j.batch).collect();
    let tried = match pool.acquire().await {
        Ok(mut conn) => plan_and_write(&mut conn, &batches, sent).await,
        Err(e) => Err(e),
    };
    let planned = match tried {
        Ok(p) => p,
        Err(e) => {
            let what = e.to_string();
            if let Some(e) = unavailable(e) {
                // The database is not there: every batch gets the answer
                // now (a client retries with its key).
                for j in jobs {
                    let _ = j.reply.send(Err(again(&e)));
                }
                return;
            }
            tracing::debug!(error = %what, batches = jobs.len(), "a group failed; its batches go alone");
            jobs.iter().map(|_| None).collect()
        }
    };
    tracing::trace!(
        batches = jobs.len(),
        alone = planned.iter().filter(|p| p.is_none()).count(),
        "group"
    );
    let mut alone = Vec::new();
    for (job, p) in jobs.into_iter().zip(planned) {
        match p {
            Some(answer) => {
                let _ = job.reply.send(answer);
            }
            None => alone.push(job),
        }
    }
    let tasks = alone.into_iter().map(|job| async move {
        let r = store_alone(pool, &job.batch).await.map_err(classify);
        let _ = job.reply.send(r);
    });
    futures_util::future::join_all(tasks).await;
}

/// The batch's point labels as a PostgreSQL array literal (`{0,1,2}`).
fn labels_text(b: &NewBatch) -> String {
    let labels: Vec<String> = b.points.keys().map(|p| p.to_string()).collect();
    format!("{{{}}}", labels.join(","))
}

/// A group's answer for one of its batches.
enum Planned {
    /// Final now (a key stored before; an error of the batch alone).
    Now(Result<BatchOutcome>),
    /// Final once its session is written (stored, or answered by an
    /// earlier batch of the group).
    Written(BatchOutcome),
}

/// What the group does to one session.
struct SessionPlan {
    /// The batch count read (the guard).
    expected: i64,
    counts: Counts,
    /// Its points' state as the group's batches leave it.
    known: BTreeMap<i64, PointState>,
    /// Keys given by the group's batches: fingerprint and answer.
    keys: HashMap<String, (String, String)>,
    /// Its points whose state the group changes, and their new state.
    points: BTreeMap<i64, PointState>,
    /// Whether a batch of the group is stored into it.
    writes: bool,
}

/// [`WRITE`]'s counters, one element per session written.
#[derive(Default)]
struct CounterColumns<'a> {
    session: Vec<&'a str>,
    expected: Vec<i64>,
    batches: Vec<i64>,
    original: Vec<i64>,
    current: Vec<i64>,
    pairs: Vec<i64>,
}

/// [`WRITE`]'s batches, one element per batch, in the group's order.
#[derive(Default)]
struct BatchColumns<'a> {
    id: Vec<&'a str>,
    session: Vec<&'a str>,
    frame: Vec<&'a str>,
    key: Vec<Option<&'a str>>,
    fingerprint: Vec<&'a str>,
    response: Vec<&'a str>,
    created_at: Vec<i64>,
    created_by: Vec<Option<&'a str>>,
    samples: Vec<&'a str>,
    /// Its points' labels as an array literal (`{0,1,2}`): the batches'
    /// label lists differ in length, so they travel as text.
    points: Vec<String>,
}

/// [`WRITE`]'s points whose state changes, one element per point.
#[derive(Default)]
struct PointColumns<'a> {
    session: Vec<&'a str>,
    point: Vec<i64>,
    original: Vec<bool>,
    current: Vec<bool>,
    image: Vec<bool>,
}

/// A batch row of the group: its id, the job it stores, its answer.
struct BatchRow {
    id: String,
    job: usize,
    response: String,
}

/// What [`READ`] found for a group.
#[derive(Default)]
struct Read {
    plans: HashMap<String, SessionPlan>,
    stored_keys: HashMap<(String, String), (String, String)>,
}

async fn read(conn: &mut sqlx::PgConnection, batches: &[&NewBatch]) -> Result<Read> {
    let mut sessions: Vec<&str> = Vec::new();
    let mut seen: HashSet<&str> = HashSet::new();
    let (mut key_sessions, mut keys): (Vec<&str>, Vec<&str>) = (Vec::new(), Vec::new());
    let mut key_seen: HashSet<(&str, &str)> = HashSet::new();
    let (mut point_sessions, mut points): (Vec<&str>, Vec<i64>) = (Vec::new(), Vec::new());
    let mut point_seen: HashSet<(&str, i64)> = HashSet::new();
    for b in batches {
        let s = b.session_id.as_str();
        if seen.insert(s) {
            sessions.push(s);
        }
        if let Some(k) = &b.key {
            if key_seen.insert((s, k)) {
                key_sessions.push(s);
                keys.push(k);
            }
        }
        for &p in b.points.keys() {
            if point_seen.insert((s, p)) {
                point_sessions.push(s);
                points.push(p);
            }
        }
    }
    let rows = sqlx::query(READ)
        .bind(&sessions)
        .bind(&key_sessions)
        .bind(&keys)
        .bind(&point_sessions)
        .bind(&points)
        .fetch_all(&mut *conn)
        .await?;
    let mut found = Read::default();
    let mut stored_points: Vec<(String, i64, PointState)> = Vec::new();
    for r in &rows {
        let kind: i16 = r.try_get(0)?;
        let session: String = r.try_get(1)?;
        match kind {
            0 => {
                let counts = Counts {
                    batches: r.try_get(2)?,
                    original: r.try_get(3)?,
                    current: r.try_get(4)?,
                    pairs: r.try_get(5)?,
                };
                found.plans.insert(
                    session,
                    SessionPlan {
                        expected: counts.batches,
                        counts,
                        known: BTreeMap::new(),
                        keys: HashMap::new(),
                        points: BTreeMap::new(),
                        writes: false,
                    },
                );
            }
            1 => {
                found
                    .stored_keys
                    .insert((session, r.try_get(6)?), (r.try_get(7)?, r.try_get(8)?));
            }
            _ => stored_points.push((
                session,
                r.try_get(9)?,
                PointState {
                    original: r.try_get(10)?,
                    current: r.try_get(11)?,
                    current_image: r.try_get(12)?,
                },
            )),
        }
    }
    for (session, point, state) in stored_points {
        if let Some(plan) = found.plans.get_mut(&session) {
            plan.known.insert(point, state);
        }
    }
    Ok(found)
}

/// Applies the group's batches in order to the state read: each batch's
/// planned answer, and the batch rows to write.
fn plan(found: &mut Read, batches: &[&NewBatch]) -> (Vec<Planned>, Vec<BatchRow>) {
    let mut planned: Vec<Planned> = Vec::with_capacity(batches.len());
    let mut rows: Vec<BatchRow> = Vec::new();
    for (i, b) in batches.iter().enumerate() {
        let Some(plan) = found.plans.get_mut(&b.session_id) else {
            planned.push(Planned::Now(Err(sqlx::Error::Protocol(format!(
                "session {} has no counters",
                b.session_id
            )))));
            continue;
        };
        if let Some(key) = &b.key {
            let answer = |(fp, response): &(String, String)| {
                if *fp == b.fingerprint {
                    BatchOutcome::Replayed(response.clone())
                } else {
                    BatchOutcome::Conflict
                }
            };
            if let Some(stored) = found.stored_keys.get(&(b.session_id.clone(), key.clone())) {
                planned.push(Planned::Now(Ok(answer(stored))));
                continue;
            }
            if let Some(earlier) = plan.keys.get(key) {
                planned.push(Planned::Written(answer(earlier)));
                continue;
            }
        }
        let (counts, after) = b.apply(plan.counts, &plan.known);
        let id = new_id("bat");
        let response = (b.respond)(&id, counts);
        plan.counts = counts;
        plan.writes = true;
        for (p, state, _) in after {
            // Only a point whose state changes is written.
            if plan.known.insert(p, state) != Some(state) {
                plan.points.insert(p, state);
            }
        }
        if let Some(key) = &b.key {
            plan.keys
                .insert(key.clone(), (b.fingerprint.clone(), response.clone()));
        }
        planned.push(Planned::Written(BatchOutcome::Stored(response.clone())));
        rows.push(BatchRow {
            id,
            job: i,
            response,
        });
    }
    (planned, rows)
}

/// Reads, computes and writes the group on `conn`; each batch's answer,
/// or `None` for a batch to store again alone (its session changed
/// meanwhile).
async fn plan_and_write(
    conn: &mut sqlx::PgConnection,
    batches: &[&NewBatch],
    sent: oneshot::Sender<()>,
) -> Result<Vec<Option<Result<BatchOutcome>>>> {
    let mut found = read(conn, batches).await?;
    let (planned, rows) = plan(&mut found, batches);

    let mut written: HashSet<String> = HashSet::new();
    if !rows.is_empty() {
        let mut c = CounterColumns::default();
        let mut p = PointColumns::default();
        for (s, plan) in found.plans.iter().filter(|(_, p)| p.writes) {
            c.session.push(s);
            c.expected.push(plan.expected);
            c.batches.push(plan.counts.batches);
            c.original.push(plan.counts.original);
            c.current.push(plan.counts.current);
            c.pairs.push(plan.counts.pairs);
            for (point, state) in &plan.points {
                p.session.push(s);
                p.point.push(*point);
                p.original.push(state.original);
                p.current.push(state.current);
                p.image.push(state.current_image);
            }
        }
        let now = now_ms();
        let mut b = BatchColumns::default();
        for row in &rows {
            let batch = batches[row.job];
            b.id.push(&row.id);
            b.session.push(&batch.session_id);
            b.frame.push(batch.frame.as_str());
            b.key.push(batch.key.as_deref());
            b.fingerprint.push(&batch.fingerprint);
            b.response.push(&row.response);
            b.created_at.push(now);
            b.created_by.push(batch.created_by.as_deref());
            b.samples.push(&batch.samples);
            b.points.push(labels_text(batch));
        }
        let _ = sent.send(());
        let done: Vec<String> = sqlx::query_scalar(WRITE)
            .bind(&c.session)
            .bind(&c.expected)
            .bind(&c.batches)
            .bind(&c.original)
            .bind(&c.current)
            .bind(&c.pairs)
            .bind(&b.id)
            .bind(&b.session)
            .bind(&b.frame)
            .bind(&b.key)
            .bind(&b.fingerprint)
            .bind(&b.response)
            .bind(&b.created_at)
            .bind(&b.created_by)
            .bind(&b.samples)
            .bind(&b.points)
            .bind(&p.session)
            .bind(&p.point)
            .bind(&p.original)
            .bind(&p.current)
            .bind(&p.image)
            .fetch_all(&mut *conn)
            .await?;
        written.extend(done);
    }
    Ok(planned
        .into_iter()
        .zip(batches)
        .map(|(p, b)| match p {
            Planned::Now(answer) => Some(answer),
            Planned::Written(outcome) if written.contains(&b.session_id) => Some(Ok(outcome)),
            // Its session changed meanwhile: alone.
            Planned::Written(_) => None,
        })
        .collect())
}
