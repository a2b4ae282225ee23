//! Load benchmark of the real server (issue 12): `cargo bench --bench load`.
//!
//! Starts the `recal` binary (optimised by the bench profile; `RECAL_BIN`
//! points it at another build, e.g. an older one to compare) on a database
//! in a temporary directory, measures in the same run and on the same disk
//! the raw SQLite commit rate (one 1.7 kB row per transaction, WAL +
//! `synchronous=FULL`, one client), then drives the server over loopback
//! with N concurrent HTTP/1.1 clients, each sending its next request when
//! the previous one is answered:
//!
//! - uploads of the thesis' 18-sample joint batch (1.7 kB, a fresh
//!   `Idempotency-Key` each) at 1 and 64 clients, into fresh sessions and
//!   into a session already holding 50,000 samples;
//! - `GET /v1/sessions/{id}` (the 50,000-sample session, with an estimate
//!   and a replan) against `GET /health`, 64 clients;
//! - upload → estimate → replan (a 200-sample joint trajectory) round trips
//!   of one cell, first on the idle server, then while 63 other clients
//!   upload: at the default urgency, with `Priority: u=1`, and on the
//!   control listener (`--control-listen`, skipped for a build without
//!   one);
//!
//! and prints each figure with the ratios the issue sets as targets, and
//! for each phase the share of the machine's CPU time the hypervisor gave
//! to other guests (`steal` in `/proc/stat`): on a shared virtual machine
//! the same build's control round trip p99 was 13 ms at 5% steal and
//! 98–140 ms at 21–53% (24 Dec), so a figure means little without it.
//! `LOAD_TOKENS=1` runs the server with an admin token and the clients with
//! a cell's write token (each request then checks the token and the
//! session's owner), instead of open.
//! With `RECAL_CRITICAL_NICE` or `RECAL_CRITICAL_REALTIME` (passed on to
//! the server) the cell's client thread takes that nice value or real-time
//! priority too, as a control loop on the cell's computer would run,
//! unless `LOAD_CELL_NICE=0`. The round trips run first on the idle
//! server, and the ratio of each loaded phase's p99 to the idle one is
//! printed (issue 31: at most 2 on the control listener).
//! `LOAD_BACKGROUND=reads` makes the 63 other clients of the round-trip
//! phases read `GET /health` instead of uploading.
//! `LOAD_SECONDS` scales the length of each phase (default 5 s; one full
//! run takes about a minute and a half). The load generator runs in this
//! process, on the same cores as the server.
//!
//! # Fleet mode: `LOAD_FLEET=1 LOAD_POSTGRES=postgres://…`
//!
//! The same upload load (48 clients, each uploading the thesis' 18-sample
//! batch into a session of its own with a fresh `Idempotency-Key`, the
//! next when the last is answered) on one instance on SQLite, then on 1, 2
//! and 3 instances sharing one PostgreSQL database (the clients spread
//! over the instances in turn, as a load balancer would; no proxy in the
//! path), each on a fresh database; beside them the raw commit rates of
//! the same disk: SQLite's (as above) and PostgreSQL's (one 1.7 kB row per
//! autocommit `INSERT`, `synchronous_commit` as the server has it, on by
//! default, at 1 and 48 connections). `LOAD_POSTGRES` is a cluster's URL
//! (a user that may create databases; `scripts/pg.sh start DIR` prints
//! one); `LOAD_ROUNDS` repeats the four engine phases (default 1), in
//! turn, so a slow spell of a shared machine does not fall on one engine
//! only. Each phase line also gives the share of the machine's CPU that
//! was busy (all processes: the instances, PostgreSQL, this load
//! generator) and that the hypervisor took.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::str::FromStr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqliteSynchronous};
use sqlx::ConnectOptions;

struct Server {
    child: Child,
    base: String,
    /// The control listener's base URL (when the build has one).
    control: Option<String>,
}

impl Server {
    /// CPU seconds (user + system) the server has used so far, from
    /// `/proc/<pid>/stat` (0 where there is no `/proc`).
    fn cpu_seconds(&self) -> f64 {
        let stat =
            std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).unwrap_or_default();
        // Fields after the command name (in parentheses), from the state
        // on: utime and stime are the 12th and 13th (fields 14 and 15 of
        // proc(5)), in clock ticks of 1/100 s, summed over all threads.
        let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
        let f: Vec<&str> = rest.split_whitespace().collect();
        let ticks = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
        (ticks(11) + ticks(12)) / 100.0
    }

    /// Bytes the server has caused to be written to storage so far
    /// (`write_bytes` of `/proc/<pid>/io`: the WAL's and the database
    /// file's pages as they are dirtied; 0 where there is none, or on a
    /// file system without a disk behind it, such as tmpfs).
    fn written_bytes(&self) -> f64 {
        std::fs::read_to_string(format!("/proc/{}/io", self.child.id()))
            .unwrap_or_default()
            .lines()
            .find_map(|l| l.strip_prefix("write_bytes:"))
            .and_then(|v| v.trim().parse().ok())
            .unwrap_or(0.0)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The admin token of a run with `LOAD_TOKENS=1`.
const ADMIN_TOKEN: &str = "load-bench-admin-token-0123456789";

/// Whether the clients send a cell's write token (`LOAD_TOKENS=1`), as a
/// deployment with tokens does, instead of running the server open.
fn tokens() -> bool {
    std::env::var("LOAD_TOKENS").is_ok_and(|v| v == "1")
}

/// A client sending `Authorization: Bearer {token}` on every request (none
/// without a token).
fn client_with(token: Option<&str>) -> reqwest::Client {
    let mut headers = reqwest::header::HeaderMap::new();
    if let Some(t) = token {
        headers.insert(
            reqwest::header::AUTHORIZATION,
            format!("Bearer {t}").parse().expect("header"),
        );
    }
    reqwest::Client::builder()
        .pool_max_idle_per_host(256)
        .default_headers(headers)
        .build()
        .expect("client")
}

/// With `LOAD_TOKENS=1`: a new cell and a write token of it, made with the
/// admin token.
async fn cell_token(base: &str) -> Option<String> {
    if !tokens() {
        return None;
    }
    let admin = client_with(Some(ADMIN_TOKEN));
    let post = |path: String, body: Value| {
        let req = admin.post(format!("{base}{path}")).json(&body);
        async move {
            let r = req.send().await.expect("request");
            r.json::<Value>().await.expect("json answer")
        }
    };
    let cell = post("/v1/cells".into(), json!({"name": "load bench"})).await;
    let id = cell["id"].as_str().expect("cell id");
    let token = post(format!("/v1/cells/{id}/tokens"), json!({"scope": "write"})).await;
    Some(token["token"].as_str().expect("token").to_string())
}

fn start_server(db: &Path) -> Server {
    start_server_on(&db.display().to_string())
}

/// A server on `database` (a path or a URL).
fn start_server_on(database: &str) -> Server {
    let bin = std::env::var("RECAL_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_recal").into());
    // An older build (`RECAL_BIN`) may have no control listener.
    let help = Command::new(&bin)
        .args(["serve", "--help"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    let control = help.contains("--control-listen");
    let mut child = Command::new(&bin);
    if tokens() {
        child.env("RECAL_ADMIN_TOKEN", ADMIN_TOKEN);
    }
    let mut child = child
        .args(["serve", "--listen", "127.0.0.1:0", "--database"])
        .arg(database)
        .args(
            control
                .then_some(["--control-listen", "127.0.0.1:0"])
                .into_iter()
                .flatten(),
        )
        .env(
            "RECAL_LOG",
            std::env::var("LOAD_SERVER_LOG").unwrap_or_else(|_| "warn".into()),
        )
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {bin}: {e}"));
    let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
    let mut address = |prefix: &str| {
        let mut line = String::new();
        stdout.read_line(&mut line).expect("read");
        let addr = line
            .trim()
            .strip_prefix(prefix)
            .unwrap_or_else(|| panic!("expected {prefix:?}, got {line:?}"));
        format!("http://{addr}")
    };
    let base = address("listening on ");
    let control = control.then(|| address("control listening on "));
    Server {
        child,
        base,
        control,
    }
}

fn thesis() -> Value {
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(here.join("data/zebra_zero.json")).expect("zebra_zero.json");
    serde_json::from_str(&text).expect("json")
}

/// Latencies of one phase.
struct Stats {
    errors: usize,
    seconds: f64,
    micros: Vec<u64>,
    /// Server CPU seconds used during the phase, if measured.
    cpu: Option<f64>,
    /// Share of the machine's CPU time the hypervisor gave to others
    /// during the phase (steal, [`CpuTicks`]), if measured.
    steal: Option<f64>,
    /// Share of the machine's CPU time its processes used, if measured
    /// (fleet mode).
    busy: Option<f64>,
    /// More to say at the end of its line.
    extra: String,
    /// CPU per request of everything the phase ran (fleet mode: the
    /// instances, PostgreSQL, the load generator), µs.
    total_us: Option<f64>,
}

/// The machine's CPU time so far, from the `cpu` line of `/proc/stat`
/// (clock ticks summed over all cores): `steal` is the time a virtual
/// machine's cores were ready to run but the hypervisor ran another guest,
/// which no process of this machine can see otherwise.
#[derive(Clone, Copy)]
struct CpuTicks {
    steal: u64,
    /// Idle and waiting for I/O.
    idle: u64,
    total: u64,
}

impl CpuTicks {
    /// Now; `None` where there is no `/proc/stat`.
    fn now() -> Option<CpuTicks> {
        let stat = std::fs::read_to_string("/proc/stat").ok()?;
        let line = stat.lines().find(|l| l.starts_with("cpu "))?;
        // user nice system idle iowait irq softirq steal guest guest_nice;
        // guest time is already counted in user and nice (proc(5))
        let f: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .take(8)
            .map(|x| x.parse().ok())
            .collect::<Option<_>>()?;
        Some(CpuTicks {
            steal: *f.get(7)?,
            idle: f.get(3)? + f.get(4)?,
            total: f.iter().sum(),
        })
    }

    /// The share of the CPU time from `self` to `later` that some process
    /// of this machine used (neither idle nor stolen).
    fn busy_until(self, later: Option<CpuTicks>) -> Option<f64> {
        let later = later?;
        let total = later.total.checked_sub(self.total)?;
        let idle = later.idle.saturating_sub(self.idle);
        let steal = later.steal.saturating_sub(self.steal);
        (total > 0).then(|| total.saturating_sub(idle + steal) as f64 / total as f64)
    }

    /// The share of the CPU time from `self` to `later` that was stolen.
    fn steal_until(self, later: Option<CpuTicks>) -> Option<f64> {
        let later = later?;
        let total = later.total.checked_sub(self.total)?;
        (total > 0).then(|| later.steal.saturating_sub(self.steal) as f64 / total as f64)
    }
}

/// `" (CPU stolen by the hypervisor: N%)"`, or nothing if not measured.
fn stolen(steal: Option<f64>) -> String {
    steal.map_or(String::new(), |s| {
        format!(" (CPU stolen by the hypervisor: {:.0}%)", 100.0 * s)
    })
}

impl Stats {
    /// The latencies (µs, any order) of `seconds` of requests.
    fn of(mut micros: Vec<u64>, errors: usize, seconds: f64) -> Stats {
        micros.sort_unstable();
        Stats {
            errors,
            seconds,
            micros,
            cpu: None,
            steal: None,
            busy: None,
            extra: String::new(),
            total_us: None,
        }
    }
    fn count(&self) -> usize {
        self.micros.len()
    }
    fn rate(&self) -> f64 {
        self.count() as f64 / self.seconds
    }
    fn pct(&self, p: f64) -> f64 {
        if self.micros.is_empty() {
            return f64::NAN;
        }
        let k = ((self.micros.len() as f64 - 1.0) * p).round() as usize;
        self.micros[k] as f64 / 1000.0
    }
    fn line(&self, what: &str) -> String {
        let p = |v: f64| {
            if v.is_nan() {
                format!("{:>7}", "n/a")
            } else {
                format!("{v:>7.2}")
            }
        };
        let cpu = match self.cpu {
            Some(c) if self.count() > 0 => {
                format!(", server CPU {:.0} us/req", c * 1e6 / self.count() as f64)
            }
            _ => String::new(),
        };
        let steal = self
            .steal
            .map_or(String::new(), |s| format!(", steal {:.0}%", 100.0 * s));
        let busy = self.busy.map_or(String::new(), |b| {
            format!(", machine busy {:.0}%", 100.0 * b)
        });
        let steal = busy + &steal + &self.extra;
        format!(
            "{what:<58} {:>9.0} /s  p50 {} ms  p99 {} ms  ({} ok, {} failed{cpu}{steal})",
            self.rate(),
            p(self.pct(0.5)),
            p(self.pct(0.99)),
            self.count(),
            self.errors
        )
    }
}

/// One request of a client: its own `i`, the request number `n`; Ok when
/// answered as expected.
type Step = Arc<dyn Fn(usize, u64) -> futures_util::future::BoxFuture<'static, bool> + Send + Sync>;

async fn drive(clients: usize, secs: f64, step: Step) -> Stats {
    let ticks = CpuTicks::now();
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for i in 0..clients {
        let step = step.clone();
        tasks.push(tokio::spawn(async move {
            let (mut lat, mut errors, mut n) = (Vec::new(), 0usize, 0u64);
            while Instant::now() < deadline {
                let t = Instant::now();
                if step(i, n).await {
                    lat.push(t.elapsed().as_micros() as u64);
                } else {
                    errors += 1;
                }
                n += 1;
            }
            (lat, errors)
        }));
    }
    let mut micros = Vec::new();
    let mut errors = 0;
    for t in tasks {
        let (l, e) = t.await.expect("client task");
        micros.extend(l);
        errors += e;
    }
    let mut stats = Stats::of(micros, errors, t0.elapsed().as_secs_f64());
    let now = CpuTicks::now();
    stats.steal = ticks.and_then(|t| t.steal_until(now));
    stats.busy = ticks.and_then(|t| t.busy_until(now));
    stats
}

/// [`drive`], with the server CPU used during the phase.
async fn drive_on(server: &Server, clients: usize, secs: f64, step: Step) -> Stats {
    let (before, written) = (server.cpu_seconds(), server.written_bytes());
    let mut stats = drive(clients, secs, step).await;
    stats.cpu = Some(server.cpu_seconds() - before);
    let written = server.written_bytes() - written;
    if written > 0.0 && stats.count() > 0 {
        stats.extra += &format!(
            ", server wrote {:.1} kB/req",
            written / 1e3 / stats.count() as f64
        );
    }
    stats
}

/// Raw SQLite: one 1.7 kB row per autocommit transaction, WAL + FULL.
async fn raw_commits(dir: &Path, secs: f64) -> Stats {
    let mut conn = SqliteConnectOptions::from_str("sqlite:")
        .unwrap()
        .filename(dir.join("raw.db"))
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .connect()
        .await
        .expect("raw db");
    sqlx::query("CREATE TABLE t (id INTEGER PRIMARY KEY, body TEXT NOT NULL)")
        .execute(&mut conn)
        .await
        .unwrap();
    let body = "x".repeat(1700);
    let ticks = CpuTicks::now();
    let deadline = Instant::now() + Duration::from_secs_f64(secs);
    let t0 = Instant::now();
    let mut micros = Vec::new();
    while Instant::now() < deadline {
        let t = Instant::now();
        sqlx::query("INSERT INTO t (body) VALUES (?)")
            .bind(&body)
            .execute(&mut conn)
            .await
            .unwrap();
        micros.push(t.elapsed().as_micros() as u64);
    }
    let mut stats = Stats::of(micros, 0, t0.elapsed().as_secs_f64());
    stats.steal = ticks.and_then(|t| t.steal_until(CpuTicks::now()));
    stats
}

struct Ctx {
    client: reqwest::Client,
    base: String,
}

impl Ctx {
    async fn post(&self, path: &str, body: &Value) -> (u16, Value) {
        let r = self
            .client
            .post(format!("{}{path}", self.base))
            .json(body)
            .send()
            .await
            .expect("request");
        let status = r.status().as_u16();
        (status, r.json().await.unwrap_or(Value::Null))
    }
    async fn session(&self, body: &Value) -> String {
        let (status, v) = self.post("/v1/sessions", body).await;
        assert_eq!(status, 201, "{v}");
        v["id"].as_str().unwrap().to_string()
    }
}

async fn upload(ctx: &Ctx, sid: &str, body: &bytes::Bytes, key: String) -> bool {
    let r = ctx
        .client
        .post(format!("{}/v1/sessions/{sid}/measurements", ctx.base))
        .header("content-type", "application/json")
        .header("idempotency-key", key)
        .body(body.clone())
        .send()
        .await;
    match r {
        Ok(r) => {
            let ok = r.status().as_u16() == 201;
            let _ = r.bytes().await;
            ok
        }
        Err(_) => false,
    }
}

/// Round trips a cell makes in one session before it starts the next
/// (see [`round_trips`]).
const TRIPS_PER_SESSION: u64 = 20;

/// Sessions made for one phase of round trips: more than a phase uses at
/// 600 trips/s (this machine's idle rate was 260-460 /s on 25 Dec), so
/// that no session is used twice.
fn sessions_for_trips(secs: f64) -> usize {
    ((secs * 1.6 * 600.0) as u64).div_ceil(TRIPS_PER_SESSION) as usize
}

/// Upload → estimate → replan round trips of one cell for `length`, on a
/// connection of its own, one after the other; each trip's time and its
/// legs' (µs). A new session (of `cells`, in turn) every
/// [`TRIPS_PER_SESSION`] trips, so that a phase's estimates run over
/// sessions of 18 to 360 samples however many trips it makes, and an
/// idle phase (more trips) and a loaded one estimate over the same sizes.
async fn round_trips(
    base: String,
    cells: Vec<String>,
    body: bytes::Bytes,
    replan: Value,
    urgency: Option<u8>,
    length: Duration,
    token: Option<String>,
) -> (Stats, [Stats; 3]) {
    let client = client_with(token.as_deref());
    let post = |path: String, body: bytes::Bytes, key: Option<String>| {
        let mut r = client
            .post(format!("{base}{path}"))
            .header("content-type", "application/json")
            .body(body);
        if let Some(u) = urgency {
            r = r.header("priority", format!("u={u}"));
        }
        if let Some(k) = key {
            r = r.header("idempotency-key", k);
        }
        async move {
            match r.send().await {
                Ok(r) => {
                    let status = r.status().as_u16();
                    let _ = r.bytes().await;
                    status
                }
                Err(_) => 0,
            }
        }
    };
    let replan = bytes::Bytes::from(serde_json::to_vec(&replan).unwrap());
    let empty = bytes::Bytes::from_static(b"{}");
    let (mut trips, mut legs, mut errors) = (Vec::new(), [vec![], vec![], vec![]], 0usize);
    let t0 = Instant::now();
    let mut n = 0u64;
    while t0.elapsed() < length {
        n += 1;
        let t = Instant::now();
        let mut times = [0u64; 3];
        let mut ok = true;
        let cell = &cells[((n - 1) / TRIPS_PER_SESSION) as usize % cells.len()];
        for (k, (path, body, key, want)) in [
            ("measurements", body.clone(), Some(format!("rt-{n}")), 201),
            ("estimate", empty.clone(), None, 200),
            ("replan", replan.clone(), None, 200),
        ]
        .into_iter()
        .enumerate()
        {
            let l = Instant::now();
            ok = post(format!("/v1/sessions/{cell}/{path}"), body, key).await == want;
            times[k] = l.elapsed().as_micros() as u64;
            if !ok {
                break;
            }
        }
        if ok {
            trips.push(t.elapsed().as_micros() as u64);
            for k in 0..3 {
                legs[k].push(times[k]);
            }
        } else {
            errors += 1;
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    let stats = |micros: Vec<u64>| Stats::of(micros, errors, seconds);
    let [a, b, c] = legs;
    (stats(trips), [stats(a), stats(b), stats(c)])
}

async fn get_ok(ctx: &Ctx, path: &str) -> bool {
    match ctx.client.get(format!("{}{path}", ctx.base)).send().await {
        Ok(r) => {
            let ok = r.status().as_u16() == 200;
            let _ = r.bytes().await;
            ok
        }
        Err(_) => false,
    }
}

fn ratio(what: &str, value: f64, target: &str, met: bool) -> String {
    format!(
        "{what:<58} {value:>9.2}   target {target:<8} {}",
        if met { "MET" } else { "NOT MET" }
    )
}

async fn bench() {
    let secs: f64 = std::env::var("LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0);
    let dir: PathBuf = tempfile::tempdir_in(
        std::env::var("LOAD_DIR").unwrap_or_else(|_| std::env::temp_dir().display().to_string()),
    )
    .expect("tempdir")
    .keep();
    let mut out = Vec::new();
    let say = |out: &mut Vec<String>, s: String| {
        println!("{s}");
        out.push(s);
    };
    say(&mut out, format!("database directory: {}", dir.display()));
    let run_ticks = CpuTicks::now();
    let load = || std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    say(
        &mut out,
        format!(
            "cores: {}, load average at start: {}",
            std::thread::available_parallelism().map_or(0, |n| n.get()),
            load().trim()
        ),
    );

    let raw = raw_commits(&dir, secs * 0.6).await;
    say(
        &mut out,
        raw.line("raw SQLite commit, 1.7 kB row, WAL+FULL, 1 client"),
    );

    let server = start_server(&dir.join("recal.db"));
    let token = cell_token(&server.base).await;
    if token.is_some() {
        say(
            &mut out,
            "clients send a cell's write token (LOAD_TOKENS=1)".into(),
        );
    }
    let ctx = Arc::new(Ctx {
        client: client_with(token.as_deref()),
        base: server.base.clone(),
    });
    let z = thesis();
    let batch = json!({"frame": "current", "samples": z["joints_current"].as_array().unwrap()
        .iter().enumerate().map(|(k, q)| json!({"point": k, "joints": q})).collect::<Vec<_>>()});
    let body = bytes::Bytes::from(serde_json::to_vec(&batch).unwrap());
    say(
        &mut out,
        format!("upload body: {} bytes, 18 joint samples", body.len()),
    );
    let cell = json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]});

    // Uploads into fresh sessions (one per client).
    let mut fresh = Vec::new();
    for _ in 0..64 {
        fresh.push(ctx.session(&cell).await);
    }
    let fresh = Arc::new(fresh);
    let uploads = |sessions: Arc<Vec<String>>, tag: &'static str| -> Step {
        let (ctx, body) = (ctx.clone(), body.clone());
        Arc::new(move |i, n| {
            let (ctx, sessions, body) = (ctx.clone(), sessions.clone(), body.clone());
            Box::pin(async move {
                let sid = &sessions[i % sessions.len()];
                upload(&ctx, sid, &body, format!("{tag}-{i}-{n}")).await
            })
        })
    };
    // A session holding 50,000 samples (10 batches of 5,000).
    let big = ctx.session(&cell).await;
    let joints = z["joints_current"].as_array().unwrap();
    let prefill = json!({"frame": "current", "samples": (0..5000).map(|k| json!({"point": k % 18,
        "joints": joints[k % 18]})).collect::<Vec<_>>()});
    let t = Instant::now();
    for _ in 0..10 {
        let (status, v) = ctx
            .post(&format!("/v1/sessions/{big}/measurements"), &prefill)
            .await;
        assert_eq!(status, 201, "{v}");
    }
    say(
        &mut out,
        format!(
            "prefill: 50,000 samples in 10 batches of 5,000: {:.2} s",
            t.elapsed().as_secs_f64()
        ),
    );
    let big_only = Arc::new(vec![big.clone()]);
    // Both 1-client phases, then both 64-client phases, back to back: the
    // database holds the same when fresh and full sessions are compared.
    let one_fresh = drive_on(&server, 1, secs, uploads(fresh.clone(), "f1")).await;
    say(&mut out, one_fresh.line("upload, 1 client, fresh session"));
    let one_big = drive_on(&server, 1, secs, uploads(big_only.clone(), "b1")).await;
    say(
        &mut out,
        one_big.line("upload, 1 client, session holding 50,000 samples"),
    );
    let many_fresh = drive_on(&server, 64, secs * 1.2, uploads(fresh.clone(), "f64")).await;
    say(
        &mut out,
        many_fresh.line("upload, 64 clients, fresh sessions"),
    );
    let many_big = drive_on(&server, 64, secs * 1.2, uploads(big_only.clone(), "b64")).await;
    say(
        &mut out,
        many_big.line("upload, 64 clients, one session holding 50,000+"),
    );

    // Round trips of one cell while 63 clients upload.
    let q0 = joints[0].as_array().unwrap();
    let trajectory: Vec<Vec<f64>> = (0..200)
        .map(|k| {
            q0.iter()
                .enumerate()
                .map(|(i, v)| v.as_f64().unwrap() + 0.2 * ((k as f64) * 0.03 + i as f64).sin())
                .collect()
        })
        .collect();
    let replan = json!({"trajectory": {"dt": 0.01, "joints": trajectory}});
    // The cell's thread runs at the server's critical nice value when one
    // is given (`RECAL_CRITICAL_NICE`), as a control loop on the cell's
    // computer would run ahead of other programs; `LOAD_CELL_NICE=0`
    // leaves it at the default, to wait for a core behind the 63 other
    // clients of this process.
    let cell_nice: Option<i32> = std::env::var("RECAL_CRITICAL_NICE")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|_| std::env::var("LOAD_CELL_NICE").map_or(true, |v| v != "0"));
    let cell_realtime: Option<i32> = std::env::var("RECAL_CRITICAL_REALTIME")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|_| std::env::var("LOAD_CELL_NICE").map_or(true, |v| v != "0"));
    say(
        &mut out,
        format!(
            "the cell's client thread: nice {}{}",
            cell_nice.map_or("0 (default)".to_string(), |n| n.to_string()),
            cell_realtime.map_or(String::new(), |p| format!(", SCHED_FIFO {p}"))
        ),
    );
    // One phase of round trips of the cell, on `base`, at `urgency`; the
    // cell is a client of its own (its own thread, runtime and
    // connection), as a control loop is another process than the 63 other
    // clients, and starts 200 ms into the phase (once they are uploading).
    let length = Duration::from_secs_f64(secs * 1.6);
    let cell_phase = |base: String, cells: Vec<String>, urgency: Option<u8>| {
        let (body2, replan2, token2) = (body.clone(), replan.clone(), token.clone());
        std::thread::spawn(move || {
            if let Some(nice) = cell_nice {
                recal::sched::set_current_thread_nice(nice).expect("the cell's nice value");
            }
            if let Some(priority) = cell_realtime {
                recal::sched::set_current_thread_realtime(priority)
                    .expect("the cell's real-time priority");
            }
            std::thread::sleep(Duration::from_millis(200));
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime")
                .block_on(round_trips(
                    base, cells, body2, replan2, urgency, length, token2,
                ))
        })
    };
    let cell_sessions = {
        let ctx = ctx.clone();
        let cell = cell.clone();
        move || {
            let ctx = ctx.clone();
            let cell = cell.clone();
            async move {
                let mut ids = Vec::new();
                for _ in 0..sessions_for_trips(secs) {
                    ids.push(ctx.session(&cell).await);
                }
                ids
            }
        }
    };
    // The same round trips on the idle server first (nothing else
    // running), on the listener the control loop uses: what the loaded
    // phases are held against.
    let idle_base = server.control.clone().unwrap_or_else(|| ctx.base.clone());
    let idle_tag = if server.control.is_some() {
        "control listener"
    } else {
        "main listener"
    };
    let cells = cell_sessions().await;
    let idle_ticks = CpuTicks::now();
    let (idle, idle_legs) = cell_phase(idle_base, cells, None)
        .join()
        .expect("round trips");
    let idle_steal = idle_ticks.and_then(|t| t.steal_until(CpuTicks::now()));
    say(
        &mut out,
        idle.line(&format!(
            "upload->estimate->replan(200), 1 cell, idle server, {idle_tag}"
        )) + &stolen(idle_steal),
    );
    for (what, l) in ["upload", "estimate", "replan(200)"].iter().zip(&idle_legs) {
        say(&mut out, l.line(&format!("  of which {what}")));
    }
    // `LOAD_BACKGROUND=reads`: the 63 other clients read `GET /health`
    // instead of uploading (CPU and connections without the writer and
    // the disk), to tell which of them a round trip waits for.
    let background_reads = std::env::var("LOAD_BACKGROUND").is_ok_and(|v| v == "reads");
    let mut trips = Vec::new();
    let ways = [
        (None, None),
        (Some(1u8), None),
        (None, server.control.clone()),
    ];
    for (urgency, control) in ways {
        if control.is_none() && trips.len() == 2 {
            say(&mut out, "(this build has no control listener)".into());
            break;
        }
        let on_control = control.is_some();
        let cells = cell_sessions().await;
        let base = control.unwrap_or_else(|| ctx.base.clone());
        // Three times: at the default urgency, marked `Priority: u=1` as a
        // control loop would mark its requests (RFC 9218), and on the
        // control listener (urgent there by default), all while 63
        // clients upload to the main one.
        let cell_loop = cell_phase(base, cells, urgency);
        let background = if background_reads {
            let ctx = ctx.clone();
            Arc::new(move |_, _| {
                let ctx = ctx.clone();
                Box::pin(async move { get_ok(&ctx, "/health").await })
                    as futures_util::future::BoxFuture<'static, bool>
            }) as Step
        } else {
            uploads(
                Arc::new(fresh[1..].to_vec()),
                ["bg2", "bg3", "bg4"][trips.len()],
            )
        };
        let bg = drive(63, secs * 1.6 + 0.4, background).await;
        let (rt, legs) = cell_loop.join().expect("round trips");
        let what_bg = if background_reads {
            "GET /health"
        } else {
            "background uploads"
        };
        let tag = match (urgency, on_control) {
            (_, true) => "control listener".to_string(),
            (None, false) => "default urgency".to_string(),
            (Some(u), false) => format!("Priority: u={u}"),
        };
        say(
            &mut out,
            bg.line(&format!("  {what_bg} meanwhile, 63 clients ({tag})")),
        );
        say(
            &mut out,
            rt.line(&format!("upload->estimate->replan(200), 1 cell, {tag}")),
        );
        for (what, l) in ["upload", "estimate", "replan(200)"].iter().zip(&legs) {
            say(&mut out, l.line(&format!("  of which {what}")));
        }
        trips.push((tag, rt, bg.steal));
    }

    // GET session (50,000 samples, an estimate, a replan) vs /health.
    let (s, v) = ctx
        .post(&format!("/v1/sessions/{big}/estimate"), &json!({}))
        .await;
    assert_eq!(s, 200, "{v}");
    let (s, v) = ctx
        .post(&format!("/v1/sessions/{big}/replan"), &replan)
        .await;
    assert_eq!(s, 200, "{v}");
    let get_step = |path: String| -> Step {
        let ctx = ctx.clone();
        Arc::new(move |_, _| {
            let (ctx, path) = (ctx.clone(), path.clone());
            Box::pin(async move { get_ok(&ctx, &path).await })
        })
    };
    let health = drive_on(&server, 64, secs, get_step("/health".into())).await;
    say(&mut out, health.line("GET /health, 64 clients"));
    let get = drive_on(&server, 64, secs, get_step(format!("/v1/sessions/{big}"))).await;
    say(
        &mut out,
        get.line("GET /v1/sessions/{id} (50,000 samples), 64 clients"),
    );

    say(
        &mut out,
        format!(
            "load average at the end: {}{}",
            load().trim(),
            stolen(run_ticks.and_then(|t| t.steal_until(CpuTicks::now())))
        ),
    );
    say(&mut out, String::new());
    say(&mut out, "ratios against the issue's targets:".into());
    let r1 = many_fresh.rate() / raw.rate();
    say(
        &mut out,
        ratio(
            "uploads/s at 64 clients / raw FULL commits/s",
            r1,
            ">= 1.0",
            r1 >= 1.0,
        ),
    );
    let p99 = many_fresh.pct(0.99);
    say(
        &mut out,
        ratio("upload p99 at 64 clients (ms)", p99, "<= 50", p99 <= 50.0),
    );
    let r2 = one_big.rate() / one_fresh.rate();
    say(
        &mut out,
        ratio(
            "upload into 50,000-sample session / fresh, 1 client",
            r2,
            ">= 0.8",
            r2 >= 0.8,
        ),
    );
    let r2b = many_big.rate() / many_fresh.rate();
    say(
        &mut out,
        ratio(
            "upload into 50,000-sample session / fresh, 64 clients",
            r2b,
            ">= 0.8",
            r2b >= 0.8,
        ),
    );
    let r3 = get.rate() / health.rate();
    say(
        &mut out,
        ratio(
            "GET session / GET /health at 64 clients",
            r3,
            ">= 0.5",
            r3 >= 0.5,
        ),
    );
    for (tag, rt, steal) in &trips {
        let p = rt.pct(0.99);
        say(
            &mut out,
            ratio(
                &format!("upload->estimate->replan p99 under load, {tag} (ms)"),
                p,
                "< 20",
                p < 20.0,
            ) + &stolen(*steal),
        );
    }
    // Issue 31: the control loop's p99 under load against the same round
    // trip on the idle server, measured above in this run.
    let idle_p99 = idle.pct(0.99);
    for (tag, rt, steal) in &trips {
        let r = rt.pct(0.99) / idle_p99;
        let what = format!("round trip p99 under load / idle ({idle_p99:.2} ms), {tag}");
        let line = if tag == "control listener" {
            ratio(&what, r, "<= 2", r <= 2.0)
        } else {
            format!("{what:<58} {r:>9.2}   (no target)")
        };
        say(&mut out, line + &stolen(*steal));
    }
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Raw PostgreSQL: one 1.7 kB row per autocommit `INSERT`, on `clients`
/// connections at once, on the database at `url`.
async fn raw_pg_commits(url: &str, clients: usize, secs: f64) -> Stats {
    let pool = sqlx::postgres::PgPoolOptions::new()
        .max_connections(clients as u32)
        .connect(url)
        .await
        .expect("raw PostgreSQL database");
    sqlx::query("CREATE TABLE IF NOT EXISTS t (id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY, body TEXT NOT NULL)")
        .execute(&pool)
        .await
        .unwrap();
    let sync: String = sqlx::query_scalar("SHOW synchronous_commit")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(
        sync, "on",
        "the anchor is measured with synchronous_commit on"
    );
    let body = Arc::new("x".repeat(1700));
    let step: Step = {
        let pool = pool.clone();
        Arc::new(move |_, _| {
            let (pool, body) = (pool.clone(), body.clone());
            Box::pin(async move {
                sqlx::query("INSERT INTO t (body) VALUES ($1)")
                    .bind(body.as_str())
                    .execute(&pool)
                    .await
                    .is_ok()
            })
        })
    };
    let (pg_before, own_before) = (cpu_seconds_of("postgres"), own_cpu_seconds());
    let mut stats = drive(clients, secs, step).await;
    let per = |s: f64| s * 1e6 / stats.count().max(1) as f64;
    stats.extra = format!(
        ", PostgreSQL CPU {:.0} us/commit, load generator {:.0} us/commit",
        per(cpu_seconds_of("postgres") - pg_before),
        per(own_cpu_seconds() - own_before)
    );
    pool.close().await;
    stats
}

/// A fresh database on the cluster at `cluster` (dropped first if left
/// by an earlier run); its URL.
async fn fresh_pg_database(cluster: &str, name: &str) -> String {
    use sqlx::Connection;
    let mut c = sqlx::PgConnection::connect(cluster)
        .await
        .expect("LOAD_POSTGRES");
    sqlx::query(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        .execute(&mut c)
        .await
        .unwrap();
    sqlx::query(&format!("CREATE DATABASE {name} TEMPLATE template0"))
        .execute(&mut c)
        .await
        .unwrap();
    let _ = c.close().await;
    // The cluster's URL with the database replaced.
    let (head, query) = match cluster.split_once('?') {
        Some((h, q)) => (h, format!("?{q}")),
        None => (cluster, String::new()),
    };
    let (scheme, rest) = head.split_once("://").expect("a postgres:// URL");
    let authority = rest.split_once('/').map_or(rest, |(a, _)| a);
    format!("{scheme}://{authority}/{name}{query}")
}

/// CPU seconds used so far by every process named `name` (from
/// `/proc/*/stat`; 0 where there is no `/proc`), e.g. PostgreSQL's
/// server processes.
fn cpu_seconds_of(name: &str) -> f64 {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return 0.0;
    };
    let mut ticks = 0.0;
    for e in dir.flatten() {
        let Ok(stat) = std::fs::read_to_string(e.path().join("stat")) else {
            continue;
        };
        let Some((head, rest)) = stat.rsplit_once(')') else {
            continue;
        };
        if head.split_once('(').map(|(_, c)| c) != Some(name) {
            continue;
        }
        let f: Vec<&str> = rest.split_whitespace().collect();
        let t = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
        ticks += t(11) + t(12);
    }
    ticks / 100.0
}

/// CPU seconds this process (the load generator) has used so far.
fn own_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let t = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (t(11) + t(12)) / 100.0
}

/// Clients of the fleet benchmark (the 48).
const FLEET_CLIENTS: usize = 48;

/// `clients` clients uploading into a session each, spread over the
/// instances in turn.
async fn fleet_phase(servers: &[Server], secs: f64) -> Stats {
    let z = thesis();
    let batch = json!({"frame": "current", "samples": z["joints_current"].as_array().unwrap()
        .iter().enumerate().map(|(k, q)| json!({"point": k, "joints": q})).collect::<Vec<_>>()});
    let body = bytes::Bytes::from(serde_json::to_vec(&batch).unwrap());
    let cell = json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]});
    let client = client_with(None);
    let mut targets = Vec::new();
    for i in 0..FLEET_CLIENTS {
        let ctx = Ctx {
            client: client.clone(),
            base: servers[i % servers.len()].base.clone(),
        };
        let sid = ctx.session(&cell).await;
        targets.push((Arc::new(ctx), sid));
    }
    let targets = Arc::new(targets);
    let step = |tag: &'static str| -> Step {
        let (targets, body) = (targets.clone(), body.clone());
        Arc::new(move |i, n| {
            let (targets, body) = (targets.clone(), body.clone());
            Box::pin(async move {
                let (ctx, sid) = &targets[i];
                upload(ctx, sid, &body, format!("{tag}-{i}-{n}")).await
            })
        })
    };
    // A second of warm-up (connections, prepared statements), then the
    // phase.
    drive(FLEET_CLIENTS, 1.0, step("warm")).await;
    let before: f64 = servers.iter().map(Server::cpu_seconds).sum();
    let (pg_before, own_before) = (cpu_seconds_of("postgres"), own_cpu_seconds());
    let mut stats = drive(FLEET_CLIENTS, secs, step("load")).await;
    stats.cpu = Some(servers.iter().map(Server::cpu_seconds).sum::<f64>() - before);
    let per = |s: f64| s * 1e6 / stats.count().max(1) as f64;
    let (pg, own) = (
        per(cpu_seconds_of("postgres") - pg_before),
        per(own_cpu_seconds() - own_before),
    );
    let recal = per(stats.cpu.unwrap_or(0.0));
    stats.total_us = Some(recal + pg + own);
    stats.extra = format!(
        ", PostgreSQL CPU {pg:.0} us/req, load generator {own:.0} us/req, all three {:.0} us/req",
        recal + pg + own
    );
    stats
}

async fn fleet_bench() {
    let secs: f64 = std::env::var("LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5.0);
    let rounds: usize = std::env::var("LOAD_ROUNDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let cluster = std::env::var("LOAD_POSTGRES")
        .expect("fleet mode needs LOAD_POSTGRES=postgres://… (scripts/pg.sh start DIR prints one)");
    let dir: PathBuf = tempfile::tempdir_in(
        std::env::var("LOAD_DIR").unwrap_or_else(|_| std::env::temp_dir().display().to_string()),
    )
    .expect("tempdir")
    .keep();
    let load = || std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let run_ticks = CpuTicks::now();
    println!(
        "cores: {}, load average at start: {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        load().trim()
    );
    {
        use sqlx::Connection;
        let mut c = sqlx::PgConnection::connect(&cluster)
            .await
            .expect("LOAD_POSTGRES");
        let v: String = sqlx::query_scalar("SELECT version()")
            .fetch_one(&mut c)
            .await
            .unwrap();
        let settings: Vec<(String, String)> = sqlx::query_as(
            "SELECT name, setting FROM pg_settings WHERE name IN
             ('synchronous_commit', 'fsync', 'wal_sync_method', 'commit_delay', 'shared_buffers', 'max_connections')
             ORDER BY name",
        )
        .fetch_all(&mut c)
        .await
        .unwrap();
        println!("PostgreSQL: {v}");
        println!("  {settings:?}");
    }
    let raw = raw_commits(&dir, secs * 0.6).await;
    println!(
        "{}",
        raw.line("raw SQLite commit, 1.7 kB row, WAL+FULL, 1 client")
    );
    let raw_url = fresh_pg_database(&cluster, "recal_bench_raw").await;
    let raw_pg1 = raw_pg_commits(&raw_url, 1, secs * 0.6).await;
    println!(
        "{}",
        raw_pg1.line("raw PostgreSQL commit, 1.7 kB row, sync on, 1 client")
    );
    let raw_pg = raw_pg_commits(&raw_url, FLEET_CLIENTS, secs * 0.6).await;
    println!(
        "{}",
        raw_pg.line(&format!(
            "raw PostgreSQL commit, 1.7 kB row, sync on, {FLEET_CLIENTS} clients"
        ))
    );
    let phases: [(&str, usize); 4] = [
        ("sqlite", 1),
        ("postgres", 1),
        ("postgres", 2),
        ("postgres", 3),
    ];
    let mut rates: Vec<Vec<f64>> = vec![Vec::new(); phases.len()];
    let mut cpu: Vec<Vec<f64>> = vec![Vec::new(); phases.len()];
    for round in 0..rounds {
        for (k, (engine, n)) in phases.iter().enumerate() {
            let database = if *engine == "sqlite" {
                dir.join(format!("fleet-{round}.db")).display().to_string()
            } else {
                fresh_pg_database(&cluster, &format!("recal_bench_{round}_{n}")).await
            };
            let servers: Vec<Server> = (0..*n).map(|_| start_server_on(&database)).collect();
            let stats = fleet_phase(&servers, secs).await;
            println!(
                "{}",
                stats.line(&format!(
                    "round {}: upload, {FLEET_CLIENTS} clients, {n} instance(s) on {engine}",
                    round + 1
                ))
            );
            rates[k].push(stats.rate());
            cpu[k].push(stats.total_us.unwrap_or(f64::NAN));
            drop(servers);
        }
    }
    let mean = |k: usize| rates[k].iter().sum::<f64>() / rates[k].len() as f64;
    println!(
        "load average at the end: {}{}",
        load().trim(),
        stolen(run_ticks.and_then(|t| t.steal_until(CpuTicks::now())))
    );
    println!();
    println!("ratios (means over {rounds} round(s)):");
    let r3 = mean(3) / mean(0);
    println!(
        "{}",
        ratio(
            "3 instances on PostgreSQL / 1 on SQLite",
            r3,
            ">= 0.7",
            r3 >= 0.7
        )
    );
    for (k, (_, n)) in phases.iter().enumerate().take(3).skip(1) {
        println!(
            "{:<58} {:>9.2}",
            format!("{n} instance(s) on PostgreSQL / 1 on SQLite"),
            mean(k) / mean(0)
        );
    }
    println!(
        "{:<58} {:>9.2}",
        "3 instances on PostgreSQL / raw PostgreSQL commits, 48 clients",
        mean(3) / raw_pg.rate()
    );
    // On a machine others use too, the phases with more processes take a
    // larger share of it; uploads per CPU second of what the phase ran do
    // not depend on that share.
    let per_cpu = |k: usize| cpu[k].iter().map(|us| 1e6 / us).sum::<f64>() / cpu[k].len() as f64;
    for (k, (engine, n)) in phases.iter().enumerate() {
        println!(
            "{:<58} {:>9.0}",
            format!("uploads per CPU second, {n} instance(s) on {engine}"),
            per_cpu(k)
        );
    }
    let e3 = per_cpu(3) / per_cpu(0);
    println!(
        "{:<58} {:>9.2}",
        "  3 instances on PostgreSQL / 1 on SQLite, per CPU second", e3
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs this
    // file too: then only check that it builds.
    if !std::env::args().any(|a| a == "--bench") {
        println!("load: run with `cargo bench --bench load`");
        return;
    }
    let fleet = std::env::var("LOAD_FLEET").is_ok_and(|v| v == "1");
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
        .block_on(async {
            if fleet {
                fleet_bench().await
            } else {
                bench().await
            }
        });
}
