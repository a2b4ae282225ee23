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
//!   of one cell while 63 other clients upload: at the default urgency,
//!   with `Priority: u=1`, and on the control listener (`--control-listen`,
//!   skipped for a build without one);
//!
//! and prints each figure with the ratios the issue sets as targets, and
//! for each phase the share of the machine's CPU time the hypervisor gave
//! to other guests (`steal` in `/proc/stat`): on a shared virtual machine
//! the same build's control round trip p99 was 13 ms at 5% steal and
//! 98–140 ms at 21–53% (24 Dec), so a figure means little without it.
//! `LOAD_TOKENS=1` runs the server with an admin token and the clients with
//! a cell's write token (each request then checks the token and the
//! session's owner), instead of open.
//! With `RECAL_CRITICAL_NICE` (passed on to the server) the cell's client
//! thread takes that nice value too, unless `LOAD_CELL_NICE=0`.
//! `LOAD_SECONDS` scales the length of each phase (default 5 s; one full
//! run takes about a minute and a half). The load generator runs in this
//! process, on the same cores as the server.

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
        .arg(db)
        .args(
            control
                .then_some(["--control-listen", "127.0.0.1:0"])
                .into_iter()
                .flatten(),
        )
        .env("RECAL_LOG", "warn")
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
}

/// The machine's CPU time so far, from the `cpu` line of `/proc/stat`
/// (clock ticks summed over all cores): `steal` is the time a virtual
/// machine's cores were ready to run but the hypervisor ran another guest,
/// which no process of this machine can see otherwise.
#[derive(Clone, Copy)]
struct CpuTicks {
    steal: u64,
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
            total: f.iter().sum(),
        })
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
    stats.steal = ticks.and_then(|t| t.steal_until(CpuTicks::now()));
    stats
}

/// [`drive`], with the server CPU used during the phase.
async fn drive_on(server: &Server, clients: usize, secs: f64, step: Step) -> Stats {
    let before = server.cpu_seconds();
    let mut stats = drive(clients, secs, step).await;
    stats.cpu = Some(server.cpu_seconds() - before);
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

/// Upload → estimate → replan round trips of one cell for `length`, on a
/// connection of its own; each trip's time and its legs' (µs).
async fn round_trips(
    base: String,
    cell: String,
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
    // Three times: at the default urgency, marked `Priority: u=1` as a
    // control loop would mark its requests (RFC 9218), and on the control
    // listener (urgent there by default), all while 63 clients upload to
    // the main one.
    // The cell's thread runs at the server's critical nice value when one
    // is given (`RECAL_CRITICAL_NICE`), as a control loop on the cell's
    // computer would run ahead of other programs; `LOAD_CELL_NICE=0`
    // leaves it at the default, to wait for a core behind the 63 other
    // clients of this process.
    let cell_nice: Option<i32> = std::env::var("RECAL_CRITICAL_NICE")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|_| std::env::var("LOAD_CELL_NICE").map_or(true, |v| v != "0"));
    say(
        &mut out,
        format!(
            "the cell's client thread: nice {}",
            cell_nice.map_or("0 (default)".to_string(), |n| n.to_string())
        ),
    );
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
        let cell = ctx.session(&cell).await;
        let base = control.unwrap_or_else(|| ctx.base.clone());
        let (body2, replan2, token2) = (body.clone(), replan.clone(), token.clone());
        let length = Duration::from_secs_f64(secs * 1.6);
        // The cell is a client of its own (its own thread, runtime and
        // connection), as a control loop is another process than the 63
        // other clients; it starts once they are all uploading.
        let cell_loop = std::thread::spawn(move || {
            if let Some(nice) = cell_nice {
                recal::sched::set_current_thread_nice(nice).expect("the cell's nice value");
            }
            std::thread::sleep(Duration::from_millis(200));
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("runtime")
                .block_on(round_trips(
                    base, cell, body2, replan2, urgency, length, token2,
                ))
        });
        let bg = drive(
            63,
            secs * 1.6 + 0.4,
            uploads(
                Arc::new(fresh[1..].to_vec()),
                ["bg2", "bg3", "bg4"][trips.len()],
            ),
        )
        .await;
        let (rt, legs) = cell_loop.join().expect("round trips");
        let tag = match (urgency, on_control) {
            (_, true) => "control listener".to_string(),
            (None, false) => "default urgency".to_string(),
            (Some(u), false) => format!("Priority: u={u}"),
        };
        say(
            &mut out,
            bg.line(&format!(
                "  background uploads meanwhile, 63 clients ({tag})"
            )),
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
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs this
    // file too: then only check that it builds.
    if !std::env::args().any(|a| a == "--bench") {
        println!("load: run with `cargo bench --bench load`");
        return;
    }
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
        .block_on(bench());
}
