//! Helpers of the HTTP integration tests: the real `recal` binary started
//! on a free port of 127.0.0.1 on a database of its own, an HTTP client,
//! problem+json assertions and the reference data of `../shared/reference/`.
//!
//! The database is a temporary SQLite file, or, with
//! `RECAL_TEST_POSTGRES=URL` (see `tests/support/pg.rs`), a fresh database
//! on that PostgreSQL cluster: every test then runs on PostgreSQL, the
//! same assertions. `bash .ci/run` runs the tests both ways.
//!
//! Every [`Server`] is a guard: dropping it kills the child (SIGKILL) and
//! reaps it, so a failing test never leaves a server behind. Units follow the
//! service: mm and rad.

#![allow(dead_code)]

use std::fs::OpenOptions;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use reqwest::header::HeaderMap;
use reqwest::Method;
use serde_json::Value;

/// How long a server may take to print `listening on ...`.
const START_TIMEOUT: Duration = Duration::from_secs(30);
/// How long a SIGTERMed server may take to exit.
const STOP_TIMEOUT: Duration = Duration::from_secs(30);

#[path = "../support/pg.rs"]
pub mod pg;

/// A temporary directory (the server log, token files, the SQLite file)
/// and the database the servers run on: that SQLite file, or a PostgreSQL
/// database of its own when the tests run on PostgreSQL. It outlives
/// restarts of the server on the same database.
pub struct Store {
    /// Dropped after the directory's servers (a store's servers hold it).
    pg: Option<pg::TestDatabase>,
    dir: tempfile::TempDir,
}

impl Store {
    /// A new empty database on the tests' engine.
    pub fn new() -> Store {
        match pg::cluster() {
            Some(cluster) => Store::on(Some(pg::TestDatabase::create_blocking(&cluster))),
            None => Store::sqlite(),
        }
    }

    /// A new empty SQLite database, whatever the tests' engine (tests of
    /// SQLite itself).
    pub fn sqlite() -> Store {
        Store::on(None)
    }

    /// A new empty PostgreSQL database; panics when the tests have no
    /// cluster (tests of PostgreSQL itself).
    pub fn postgres(what: &str) -> Store {
        let cluster = pg::require_cluster(what);
        Store::on(Some(pg::TestDatabase::create_blocking(&cluster)))
    }

    fn on(pg: Option<pg::TestDatabase>) -> Store {
        Store {
            pg,
            dir: tempfile::Builder::new()
                .prefix("recal-itest-")
                .tempdir()
                .expect("cannot create a temporary directory"),
        }
    }

    /// The temporary directory.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// The SQLite file (the database when the store is SQLite's; on
    /// PostgreSQL a path in the directory that nothing uses).
    pub fn db(&self) -> PathBuf {
        self.dir.path().join("recal.db")
    }

    /// What `--database` is given.
    pub fn database(&self) -> String {
        match &self.pg {
            Some(p) => p.url.clone(),
            None => self.db().display().to_string(),
        }
    }

    /// `sqlite` or `postgres`, as `/health` names it.
    pub fn engine(&self) -> &'static str {
        if self.pg.is_some() {
            "postgres"
        } else {
            "sqlite"
        }
    }

    /// The PostgreSQL database, when the store is one.
    pub fn postgres_db(&self) -> Option<&pg::TestDatabase> {
        self.pg.as_ref()
    }

    /// Whether a server has opened (and migrated) the database.
    pub fn opened(&self) -> bool {
        match &self.pg {
            None => self.db().exists(),
            Some(p) => {
                let url = p.url.clone();
                pg::block_on(async move {
                    use sqlx::Connection;
                    let mut c = sqlx::PgConnection::connect(&url).await.expect("connect");
                    let n: i64 = sqlx::query_scalar(
                        "SELECT count(*) FROM pg_tables WHERE schemaname = 'public'",
                    )
                    .fetch_one(&mut c)
                    .await
                    .expect("count tables");
                    n > 0
                })
            }
        }
    }

    /// The first column of the first row of `sql` (one `?` parameter,
    /// bound to `arg`), as text, with the server stopped or running.
    pub async fn text(&self, sql: &str, arg: &str) -> Option<String> {
        match &self.pg {
            None => {
                let pool = sqlx::SqlitePool::connect(&format!("sqlite:{}", self.db().display()))
                    .await
                    .expect("open the SQLite file");
                let v: Option<String> = sqlx::query_scalar(sql)
                    .bind(arg)
                    .fetch_one(&pool)
                    .await
                    .unwrap_or_else(|e| panic!("{sql}: {e}"));
                pool.close().await;
                v
            }
            Some(p) => {
                let mut c = p.connect().await;
                sqlx::query_scalar(&sql.replace('?', "$1"))
                    .bind(arg)
                    .fetch_one(&mut c)
                    .await
                    .unwrap_or_else(|e| panic!("{sql}: {e}"))
            }
        }
    }

    /// Everything the database holds, as text, to search for what must
    /// never be stored: on SQLite the bytes of its files (main file, WAL,
    /// SHM: freed pages too), on PostgreSQL every row of every table.
    pub async fn dump(&self) -> String {
        match &self.pg {
            None => {
                let mut bytes = Vec::new();
                for entry in std::fs::read_dir(self.dir()).unwrap() {
                    let p = entry.unwrap().path();
                    let name = p.file_name().unwrap().to_string_lossy().to_string();
                    if name.starts_with("recal.db") {
                        // A WAL or SHM file listed a moment ago may be gone
                        // by now (checkpointed and removed when the last
                        // connection closed); its pages are then in the
                        // main file, which is read too.
                        match std::fs::read(&p) {
                            Ok(b) => bytes.extend(b),
                            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                            Err(e) => panic!("reading {}: {e}", p.display()),
                        }
                    }
                }
                String::from_utf8_lossy(&bytes).to_string()
            }
            Some(p) => {
                let mut c = p.connect().await;
                let tables: Vec<String> = sqlx::query_scalar(
                    "SELECT tablename::text FROM pg_tables WHERE schemaname = 'public'",
                )
                .fetch_all(&mut c)
                .await
                .unwrap();
                let mut out = String::new();
                for t in tables {
                    let rows: Option<String> = sqlx::query_scalar(&format!(
                        "SELECT string_agg(x::text, E'\\n') FROM \"{t}\" x"
                    ))
                    .fetch_one(&mut c)
                    .await
                    .unwrap();
                    out.push_str(&rows.unwrap_or_default());
                    out.push('\n');
                }
                out
            }
        }
    }

    /// The servers' stderr (all starts appended).
    pub fn log(&self) -> PathBuf {
        self.dir.path().join("server.log")
    }

    /// The tail of the server log, for failure messages.
    pub fn log_tail(&self) -> String {
        let s = std::fs::read_to_string(self.log()).unwrap_or_default();
        let start = s.len().saturating_sub(6000);
        let start = (start..s.len())
            .find(|i| s.is_char_boundary(*i))
            .unwrap_or(s.len());
        s[start..].to_string()
    }
}

impl Default for Store {
    fn default() -> Self {
        Store::new()
    }
}

/// A server's store: its own, or one shared by several servers on one
/// database.
enum StoreRef {
    Owned(Store),
    Shared(Arc<Store>),
}

impl StoreRef {
    fn get(&self) -> &Store {
        match self {
            StoreRef::Owned(s) => s,
            StoreRef::Shared(s) => s,
        }
    }
}

/// A running `recal serve`; killed when dropped.
pub struct Server {
    child: Option<Child>,
    store: Option<StoreRef>,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// The control listener's `http://127.0.0.1:PORT`, when started with
    /// `--control-listen`.
    pub control: Option<String>,
    pub client: reqwest::Client,
}

/// An HTTP answer, read completely.
#[derive(Debug)]
pub struct Resp {
    pub status: u16,
    pub headers: HeaderMap,
    pub text: String,
}

impl Resp {
    /// The body as JSON (panics with the body when it is not).
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.text)
            .unwrap_or_else(|e| panic!("body is not JSON ({e}): {}", self.text))
    }

    /// The `content-type` header, or "".
    pub fn content_type(&self) -> &str {
        self.headers
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }

    /// A header as text.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }
}

impl Server {
    /// A server on a fresh database.
    pub fn start() -> Server {
        Server::start_on(Store::new(), &[])
    }

    /// A server on a fresh database with extra `serve` flags.
    pub fn start_with(args: &[&str]) -> Server {
        Server::start_on(Store::new(), args)
    }

    /// A server on `store`'s database (existing or not).
    pub fn start_on(store: Store, args: &[&str]) -> Server {
        Server::start_with_env(StoreRef::Owned(store), args, &[])
    }

    /// A server on a database that other servers share (several instances
    /// on one PostgreSQL database).
    pub fn start_shared(store: &Arc<Store>, args: &[&str]) -> Server {
        Server::start_with_env(StoreRef::Shared(store.clone()), args, &[])
    }

    /// [`Server::start_shared`] with environment variables set for it.
    pub fn start_shared_env(store: &Arc<Store>, args: &[&str], env: &[(&str, &str)]) -> Server {
        Server::start_with_env(StoreRef::Shared(store.clone()), args, env)
    }

    fn start_with_env(store: StoreRef, args: &[&str], env: &[(&str, &str)]) -> Server {
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(store.get().log())
            .expect("cannot open the server log");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_recal"));
        cmd.arg("serve")
            .arg("--listen")
            .arg("127.0.0.1:0")
            .arg("--database")
            .arg(store.get().database())
            .args(args)
            .env_remove("RECAL_LISTEN")
            .env_remove("RECAL_CONTROL_LISTEN")
            .env_remove("RECAL_DATABASE")
            .env_remove("RECAL_DATABASE_URL")
            .env_remove("RECAL_DATABASE_TIMEOUT")
            .env_remove("RECAL_DATABASE_POOL")
            .env_remove("RECAL_MAX_BODY_BYTES")
            .env_remove("RECAL_CPU_WORKERS")
            .env_remove("RECAL_QUEUE")
            .env_remove("RECAL_REQUEST_TIMEOUT")
            .env_remove("RECAL_ADMIN_TOKEN")
            .env_remove("RECAL_ADMIN_TOKEN_FILE")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(log));
        for (k, v) in env {
            cmd.env(k, v);
        }
        let mut child = cmd.spawn().expect("cannot spawn the recal binary");
        let stdout = child.stdout.take().expect("piped stdout");
        let client = reqwest::Client::builder()
            .no_proxy()
            .timeout(Duration::from_secs(120))
            .build()
            .expect("http client");
        // The guard exists before we wait, so a failed start kills the child.
        let mut server = Server {
            child: Some(child),
            store: Some(store),
            base: String::new(),
            control: None,
            client,
        };
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            // Reads the address, then drains stdout until the child exits.
            let mut reader = BufReader::new(stdout);
            let mut line = String::new();
            while reader.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
                if let Some(addr) = line.trim().strip_prefix("listening on ") {
                    let _ = tx.send((false, addr.to_string()));
                }
                if let Some(addr) = line.trim().strip_prefix("control listening on ") {
                    let _ = tx.send((true, addr.to_string()));
                }
                line.clear();
            }
            let mut rest = Vec::new();
            let _ = reader.read_to_end(&mut rest);
        });
        // The main address, then the control listener's (printed after it).
        let control = args.contains(&"--control-listen");
        for want_control in std::iter::once(false).chain(control.then_some(true)) {
            let (is_control, addr) = match rx.recv_timeout(START_TIMEOUT) {
                Ok(a) => a,
                Err(e) => panic!(
                    "the server did not print `listening on ADDR` ({e:?}); its log:\n{}",
                    server.store().log_tail()
                ),
            };
            assert_eq!(is_control, want_control, "{addr}");
            assert!(
                addr.starts_with("127.0.0.1:"),
                "the server listens on {addr}, expected 127.0.0.1"
            );
            if is_control {
                server.control = Some(format!("http://{addr}"));
            } else {
                server.base = format!("http://{addr}");
            }
        }
        server
    }

    /// The database of this server.
    pub fn store(&self) -> &Store {
        self.store.as_ref().expect("store").get()
    }

    /// The child's pid.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("child").id()
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let child = self.child.as_mut()?;
        let t0 = Instant::now();
        loop {
            match child.try_wait() {
                Ok(Some(st)) => return Some(st),
                Ok(None) if t0.elapsed() < timeout => std::thread::sleep(Duration::from_millis(20)),
                _ => return None,
            }
        }
    }

    /// Sends SIGTERM and returns at once.
    pub fn signal_term(&self) {
        let pid = self.pid();
        let st = Command::new("kill")
            .arg("-TERM")
            .arg(pid.to_string())
            .status()
            .expect("cannot run kill(1)");
        assert!(st.success(), "kill -TERM {pid} failed");
    }

    /// Whether the child is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.as_mut().map(|c| c.try_wait()), Some(Ok(None)))
    }

    /// Waits for the child to exit cleanly (status 0) after a SIGTERM, and
    /// hands back the database directory.
    pub fn wait_stopped(mut self) -> Store {
        let status = self.wait_exit(STOP_TIMEOUT);
        match status {
            Some(s) if s.success() => {}
            other => panic!(
                "after SIGTERM the server did not exit cleanly ({other:?}); its log:\n{}",
                self.store().log_tail()
            ),
        }
        self.child = None;
        self.take_store()
    }

    /// The store, handed back by a server that owns it.
    fn take_store(&mut self) -> Store {
        match self.store.take().expect("store") {
            StoreRef::Owned(s) => s,
            StoreRef::Shared(_) => panic!("a server on a shared store does not hand it back"),
        }
    }

    /// SIGTERM, wait for a clean exit (status 0), and hand back the
    /// database directory.
    pub fn sigterm(self) -> Store {
        self.signal_term();
        self.wait_stopped()
    }

    /// SIGKILL (no chance to flush or checkpoint), reap, and hand back the
    /// database directory.
    pub fn kill9(mut self) -> Store {
        self.kill9_in_place();
        self.take_store()
    }

    /// SIGKILL and reap, keeping the guard (a server on a shared store).
    pub fn kill9_in_place(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Any request; the body is sent as is with `content_type` if given.
    /// Asserts the answer is not a 5xx.
    pub async fn send(
        &self,
        method: Method,
        path: &str,
        body: Option<(Vec<u8>, Option<&str>)>,
        headers: &[(&str, &str)],
    ) -> Resp {
        let mut req = self
            .client
            .request(method.clone(), format!("{}{path}", self.base));
        for (k, v) in headers {
            req = req.header(*k, *v);
        }
        if let Some((bytes, ct)) = body {
            if let Some(ct) = ct {
                req = req.header("content-type", ct);
            }
            req = req.body(bytes);
        }
        let r = req
            .send()
            .await
            .unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        let text = r
            .text()
            .await
            .unwrap_or_else(|e| panic!("{method} {path}: body: {e}"));
        assert!(
            status < 500,
            "{method} {path} answered {status} (never a 5xx): {text}"
        );
        Resp {
            status,
            headers,
            text,
        }
    }

    pub async fn get(&self, path: &str) -> Resp {
        self.send(Method::GET, path, None, &[]).await
    }

    /// POST a JSON value (`application/json`).
    pub async fn post(&self, path: &str, body: &Value) -> Resp {
        self.post_with(path, body, &[]).await
    }

    /// POST a JSON value with extra headers.
    pub async fn post_with(&self, path: &str, body: &Value, headers: &[(&str, &str)]) -> Resp {
        let bytes = serde_json::to_vec(body).expect("serialise");
        self.send(
            Method::POST,
            path,
            Some((bytes, Some("application/json"))),
            headers,
        )
        .await
    }

    /// POST raw bytes as `application/json`.
    pub async fn post_raw(&self, path: &str, body: &str) -> Resp {
        self.send(
            Method::POST,
            path,
            Some((body.as_bytes().to_vec(), Some("application/json"))),
            &[],
        )
        .await
    }

    /// Creates a session; its id.
    pub async fn create_session(&self, body: &Value) -> String {
        let r = self.post("/v1/sessions", body).await;
        let v = expect_json(&r, 201);
        v["id"].as_str().expect("session id").to_string()
    }

    /// The session object.
    pub async fn session(&self, id: &str) -> Value {
        expect_json(&self.get(&format!("/v1/sessions/{id}")).await, 200)
    }

    /// `measurements` of a session: batches, original, current, pairs.
    pub async fn counts(&self, id: &str) -> Value {
        self.session(id).await["measurements"].clone()
    }

    /// POSTs a batch; the raw answer.
    pub async fn upload(&self, id: &str, batch: &Value, key: Option<&str>) -> Resp {
        let path = format!("/v1/sessions/{id}/measurements");
        match key {
            Some(k) => {
                self.post_with(&path, batch, &[("Idempotency-Key", k)])
                    .await
            }
            None => self.post(&path, batch).await,
        }
    }

    /// POSTs an estimate request; the raw answer.
    pub async fn estimate(&self, id: &str, req: &Value) -> Resp {
        self.post(&format!("/v1/sessions/{id}/estimate"), req).await
    }

    /// Number of robots listed.
    pub async fn robot_count(&self) -> usize {
        let v = expect_json(&self.get("/v1/robots").await, 200);
        v["robots"].as_array().expect("robots").len()
    }

    /// Number of sessions listed.
    pub async fn session_count(&self) -> usize {
        let v = expect_json(&self.get("/v1/sessions?limit=1000").await, 200);
        v["sessions"].as_array().expect("sessions").len()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        if std::thread::panicking() {
            if let Some(s) = &self.store {
                eprintln!(
                    "---- server log ----\n{}\n--------------------",
                    s.get().log_tail()
                );
            }
        }
    }
}

// ---------------------------------------------------------------- assertions

/// Asserts `status` and a JSON content type; the body.
pub fn expect_json(r: &Resp, status: u16) -> Value {
    assert_eq!(r.status, status, "unexpected status; body: {}", r.text);
    assert!(
        r.content_type().starts_with("application/json"),
        "content type {:?}, body {}",
        r.content_type(),
        r.text
    );
    r.json()
}

/// Asserts an RFC 9457 problem with `status` and `code`; the document.
pub fn expect_problem(r: &Resp, status: u16, code: &str) -> Value {
    assert_eq!(r.status, status, "unexpected status; body: {}", r.text);
    assert!(
        r.content_type().starts_with("application/problem+json"),
        "an error must be application/problem+json, got {:?}: {}",
        r.content_type(),
        r.text
    );
    let p = r.json();
    assert_eq!(p["code"], code, "problem code; body: {}", r.text);
    assert_eq!(
        p["status"], status,
        "problem status member; body: {}",
        r.text
    );
    for m in ["type", "title", "detail"] {
        let s = p[m]
            .as_str()
            .unwrap_or_else(|| panic!("problem without `{m}`: {}", r.text));
        assert!(!s.is_empty(), "empty `{m}`: {}", r.text);
    }
    p
}

/// [`expect_problem`] and the offending `field`.
pub fn expect_problem_field(r: &Resp, status: u16, code: &str, field: &str) -> Value {
    let p = expect_problem(r, status, code);
    assert_eq!(p["field"], field, "problem field; body: {}", r.text);
    p
}

/// 422 `invalid_input` naming `field`.
pub fn expect_invalid(r: &Resp, field: &str) -> Value {
    expect_problem_field(r, 422, "invalid_input", field)
}

// ---------------------------------------------------------------- data

include!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/support/reference_path.rs"
));

/// A reference file of `../shared/reference/` (or its copy in tests/data).
pub fn reference(name: &str) -> Value {
    let path = reference_path(name);
    let s = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A JSON number array as `Vec<f64>`.
pub fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

/// A JSON matrix as rows.
pub fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap_or_else(|| panic!("not a matrix: {v}"))
        .iter()
        .map(floats)
        .collect()
}

/// Largest absolute difference of two equally long vectors.
pub fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "lengths differ: {a:?} vs {b:?}");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Asserts `|a - b|∞ <= tol`.
pub fn assert_close(what: &str, a: &[f64], b: &[f64], tol: f64) {
    let d = max_diff(a, b);
    assert!(d <= tol, "{what}: {a:?} vs {b:?} differ by {d:e} > {tol:e}");
}

/// A batch from joint readings, sample k labelled `labels[k]`.
pub fn joint_batch(frame: &str, joints: &Value, labels: &[i64]) -> Value {
    let joints = joints.as_array().expect("joint vectors");
    assert_eq!(joints.len(), labels.len());
    let samples: Vec<Value> = labels
        .iter()
        .zip(joints)
        .map(|(l, q)| serde_json::json!({"point": l, "joints": q}))
        .collect();
    serde_json::json!({"frame": frame, "samples": samples})
}

/// A batch of positions (mm), labelled 0, 1, ...
pub fn position_batch(frame: &str, points: &[Vec<f64>]) -> Value {
    let samples: Vec<Value> = points
        .iter()
        .enumerate()
        .map(|(i, p)| serde_json::json!({"point": i, "position": p}))
        .collect();
    serde_json::json!({"frame": frame, "samples": samples})
}

/// 3x3 product.
pub fn mat3_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// Rotation about z by `t` rad.
pub fn rot_z(t: f64) -> [[f64; 3]; 3] {
    let (s, c) = t.sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Rotation about y by `t` rad.
pub fn rot_y(t: f64) -> [[f64; 3]; 3] {
    let (s, c) = t.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

/// Rotation about x by `t` rad.
pub fn rot_x(t: f64) -> [[f64; 3]; 3] {
    let (s, c) = t.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// `Rz(φ) Ry(ϑ) Rz(ψ)` (SPEC ZYZ convention), written out here so the
/// tests do not lean on the code under test.
pub fn zyz(e: &[f64]) -> [[f64; 3]; 3] {
    mat3_mul(&mat3_mul(&rot_z(e[0]), &rot_y(e[1])), &rot_z(e[2]))
}

/// The rotation block of a 4x4 JSON matrix, flattened row-major.
pub fn rotation_of(matrix: &Value) -> Vec<f64> {
    rows(matrix)[..3]
        .iter()
        .flat_map(|r| r[..3].to_vec())
        .collect()
}

/// A 3x3 flattened row-major.
pub fn flat3(m: &[[f64; 3]; 3]) -> Vec<f64> {
    m.iter().flat_map(|r| r.to_vec()).collect()
}

// ---------------------------------------------------------------- geometry
// Written out here, independently of the service.

/// A 3x3 matrix, rows.
pub type M3 = [[f64; 3]; 3];

pub fn transpose(a: &M3) -> M3 {
    let mut t = [[0.0; 3]; 3];
    for (i, row) in t.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[j][i];
        }
    }
    t
}

/// `R p`.
pub fn apply(r: &M3, p: &[f64]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (o, row) in out.iter_mut().zip(r) {
        *o = (0..3).map(|k| row[k] * p[k]).sum();
    }
    out
}

/// Angle (rad) between two rotations, from the chordal distance
/// `‖A − B‖_F = 2√2 sin(θ/2)` (accurate for tiny angles, unlike acos).
pub fn angle_between(a: &M3, b: &M3) -> f64 {
    let mut s = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            s += (a[i][j] - b[i][j]).powi(2);
        }
    }
    let x = (s.sqrt() / (2.0 * 2f64.sqrt())).min(1.0);
    2.0 * x.asin()
}

/// Euclidean distance.
pub fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// The rotation block of a 4x4 JSON matrix.
pub fn m3_of(matrix: &Value) -> M3 {
    let m = rows(matrix);
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        row.copy_from_slice(&m[i][..3]);
    }
    r
}

/// The fleet tests' grid: 18 points, not collinear (mm).
pub fn grid18() -> Vec<[f64; 3]> {
    (0..18)
        .map(|p| {
            [
                100.0 + p as f64 * 10.0,
                -50.0 + (p % 5) as f64 * 20.0,
                30.0 + (p % 3) as f64 * 15.0,
            ]
        })
        .collect()
}

/// Batch `k` of client `c` on [`grid18`]'s points: 18 positions of frame
/// `current`, different for every (c, k).
pub fn batch18(c: usize, k: usize) -> Value {
    let samples: Vec<Value> = grid18()
        .iter()
        .enumerate()
        .map(|(p, g)| {
            serde_json::json!({"point": p, "position": [
                g[0] + c as f64 * 1e-3,
                g[1] + k as f64 * 1e-3,
                g[2]]})
        })
        .collect();
    serde_json::json!({"frame": "current", "samples": samples})
}
