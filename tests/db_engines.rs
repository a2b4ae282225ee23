//! Choosing the database (API.md "Storage engines and several
//! instances"): `--database` takes a SQLite path or URL and v1's
//! `RECAL_DATABASE`, refuses what it cannot use, and one SQLite file
//! serves one process; `/health` names the engine that answers.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// `recal serve` with `args` and `env` (nothing else of the tests'
/// environment); its exit status (`None`: still running after 20 s, then
/// killed) and its output.
fn serve(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_recal"));
    cmd.arg("serve")
        .args(["--listen", "127.0.0.1:0"])
        .args(args)
        .env_remove("RECAL_DATABASE")
        .env_remove("RECAL_DATABASE_URL")
        .env_remove("RECAL_ADMIN_TOKEN")
        .env_remove("RECAL_ADMIN_TOKEN_FILE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    let t0 = Instant::now();
    let code = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st.code();
        }
        if t0.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    (
        code,
        String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout),
    )
}

#[tokio::test]
async fn one_sqlite_file_serves_one_process_and_a_killed_one_lets_the_next_in() {
    let store = Store::sqlite();
    let db = store.db();
    let srv = Server::start_on(store, &[]);
    let (code, msg) = serve(&["--database", db.to_str().unwrap()], &[]);
    assert_eq!(code, Some(2), "{msg}");
    assert!(
        msg.contains("already served") && msg.contains(&format!("pid {}", srv.pid())),
        "says which process holds it: {msg}"
    );
    assert!(msg.contains("postgres://"), "and what to do instead: {msg}");
    assert!(!msg.contains("listening on"), "{msg}");
    // The same file by its URL is the same file.
    let url = format!("sqlite://{}", db.display());
    assert_eq!(serve(&["--database", &url], &[]).0, Some(2));
    // kill -9 leaves the lock file behind, but not the lock.
    let store = srv.kill9();
    assert!(db.with_file_name("recal.db.lock").exists());
    let srv = Server::start_on(store, &[]);
    expect_json(&srv.get("/health").await, 200);
    // And a clean stop lets the next one in too.
    let store = srv.sigterm();
    let srv = Server::start_on(store, &[]);
    let h = expect_json(&srv.get("/health").await, 200);
    assert_eq!(h["database"], "sqlite");
}

#[tokio::test]
async fn the_database_is_a_path_a_url_or_v1_s_variable() {
    let dir = tempfile::tempdir().unwrap();
    // RECAL_DATABASE (v1) still names the file.
    let v1 = dir.path().join("v1.db");
    let mut child = Command::new(env!("CARGO_BIN_EXE_recal"))
        .args(["serve", "--listen", "127.0.0.1:0"])
        .env_remove("RECAL_DATABASE_URL")
        .env_remove("RECAL_ADMIN_TOKEN")
        .env("RECAL_DATABASE", &v1)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    assert!(line.starts_with("listening on"), "{line}");
    assert!(v1.exists(), "RECAL_DATABASE made {}", v1.display());

    // Both variables naming different databases: refused, with the fix.
    let (code, msg) = serve(
        &[],
        &[
            ("RECAL_DATABASE", v1.to_str().unwrap()),
            ("RECAL_DATABASE_URL", "sqlite:///tmp/recal-elsewhere.db"),
        ],
    );
    assert_eq!(code, Some(2), "{msg}");
    assert!(msg.contains("keep one"), "{msg}");

    // What recal cannot use is refused before anything is opened.
    for (db, says) in [
        ("mysql://h/recal", "mysql://"),
        ("postgres://h:port/recal", "invalid port"),
        ("sqlite://", "no file"),
    ] {
        let (code, msg) = serve(&["--database", db], &[]);
        assert_eq!(code, Some(2), "{db}: {msg}");
        assert!(msg.contains(says), "{db}: {msg}");
    }
    // A PostgreSQL server that is not there: the start fails within the
    // timeout, saying which database (and never its password).
    let t0 = Instant::now();
    let (code, msg) = serve(
        &[
            "--database",
            "postgres://recal:s3cret@127.0.0.1:9/recal",
            "--database-timeout",
            "1s",
        ],
        &[],
    );
    assert_eq!(code, Some(1), "{msg}");
    assert!(t0.elapsed() < Duration::from_secs(15), "{:?}", t0.elapsed());
    assert!(
        msg.contains("127.0.0.1:9/recal") && !msg.contains("s3cret"),
        "{msg}"
    );
}

#[tokio::test]
async fn health_names_the_engine_that_answers() {
    let srv = Server::start();
    let h = expect_json(&srv.get("/health").await, 200);
    assert_eq!(h["status"], "ok");
    assert_eq!(h["database"], srv.store().engine(), "{h}");
}
