//! Load (API.md "Load"): a burst of CPU-heavy requests on one worker is
//! answered 200 or 503 `overloaded` (with `Retry-After`), the server healthy
//! afterwards; oversized uploads get their 413 even while still sending; a
//! stalled request gets a problem+json timeout. No timing is asserted.

mod common;

use std::time::Duration;

use common::*;
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

fn addr(srv: &Server) -> String {
    srv.base.trim_start_matches("http://").to_string()
}

/// Reads the status line and headers (up to the blank line) of an answer.
async fn read_head(stream: &mut TcpStream) -> std::io::Result<String> {
    let mut head = Vec::new();
    let mut buf = [0u8; 4096];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = stream.read(&mut buf).await?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    Ok(String::from_utf8_lossy(&head).to_string())
}

/// One 64 MB upload sent in slow pieces; the status line it got (or the
/// error that ended it).
async fn oversized_upload(addr: String) -> Result<String, String> {
    const TOTAL: usize = 64 * 1024 * 1024;
    const CHUNK: usize = 256 * 1024;
    let mut s = TcpStream::connect(&addr).await.map_err(|e| e.to_string())?;
    let head = format!(
        "POST /v1/robots HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/json\r\ncontent-length: {TOTAL}\r\n\r\n"
    );
    s.write_all(head.as_bytes())
        .await
        .map_err(|e| format!("head: {e}"))?;
    let chunk = vec![b' '; CHUNK];
    let mut sent = 0;
    while sent < TOTAL {
        s.write_all(&chunk)
            .await
            .map_err(|e| format!("after {sent} bytes: {e}"))?;
        sent += CHUNK;
        if sent % (4 * 1024 * 1024) == 0 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
    let head = read_head(&mut s)
        .await
        .map_err(|e| format!("reading the answer: {e}"))?;
    Ok(head.lines().next().unwrap_or("").to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn every_oversized_upload_receives_its_413() {
    let srv = Server::start();
    let a = addr(&srv);
    let jobs: Vec<_> = (0..20)
        .map(|_| tokio::spawn(oversized_upload(a.clone())))
        .collect();
    let mut got = Vec::new();
    for j in jobs {
        got.push(j.await.unwrap());
    }
    let ok = got
        .iter()
        .filter(|r| matches!(r, Ok(line) if line.starts_with("HTTP/1.1 413")))
        .count();
    assert_eq!(ok, 20, "20 of 20 uploads receive their 413: {got:?}");
    expect_json(&srv.get("/health").await, 200);
}

/// A client that announces an oversized body with `Expect: 100-continue`
/// gets its 413 without being asked for the body (no `100 Continue`), and
/// sends none of it; the server serves the next request.
#[tokio::test]
async fn an_expecting_client_is_refused_before_it_sends_the_body() {
    let srv = Server::start();
    let a = addr(&srv);
    for _ in 0..3 {
        let mut s = TcpStream::connect(&a).await.unwrap();
        let head = format!(
            "POST /v1/robots HTTP/1.1\r\nhost: {a}\r\ncontent-type: application/json\r\nexpect: 100-continue\r\ncontent-length: {}\r\n\r\n",
            64 * 1024 * 1024
        );
        s.write_all(head.as_bytes()).await.unwrap();
        let answer = tokio::time::timeout(Duration::from_secs(30), read_head(&mut s))
            .await
            .expect("an answer without sending the body")
            .unwrap();
        let first = answer.lines().next().unwrap_or("");
        assert!(first.starts_with("HTTP/1.1 413"), "{answer}");
        assert!(!answer.contains("100 Continue"), "{answer}");
    }
    expect_json(&srv.get("/health").await, 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_burst_on_one_worker_is_answered_200_or_overloaded() {
    let srv = Server::start_with(&["--cpu-workers", "1", "--queue", "4"]);
    // CPU-heavy: forward kinematics and Jacobians of 5000 joint vectors.
    let joints: Vec<Vec<f64>> = (0..5000)
        .map(|k| {
            let t = k as f64 * 1e-3;
            vec![t, 0.5 - t, -0.5, t, 0.2, -t]
        })
        .collect();
    let body = json!({"robot": "zebra-zero", "joints": joints});
    let body = std::sync::Arc::new(serde_json::to_vec(&body).unwrap());
    let client = reqwest::Client::builder()
        .no_proxy()
        .pool_max_idle_per_host(0)
        .timeout(Duration::from_secs(300))
        .build()
        .unwrap();
    let url = format!("{}/v1/kinematics/forward", srv.base);
    let jobs: Vec<_> = (0..200)
        .map(|_| {
            let (client, url, body) = (client.clone(), url.clone(), body.clone());
            tokio::spawn(async move {
                let r = client
                    .post(url)
                    .header("content-type", "application/json")
                    .body((*body).clone())
                    .send()
                    .await
                    .map_err(|e| e.to_string())?;
                let status = r.status().as_u16();
                let retry = r.headers().get("retry-after").is_some();
                let text = r.text().await.map_err(|e| e.to_string())?;
                Ok::<_, String>((status, retry, text))
            })
        })
        .collect();
    let (mut ok, mut refused) = (0, 0);
    for j in jobs {
        let (status, retry, text) = j.await.unwrap().expect("every request gets an answer");
        match status {
            200 => ok += 1,
            503 => {
                let p: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert_eq!(p["code"], "overloaded", "{text}");
                assert!(retry, "a 503 overloaded carries Retry-After");
                refused += 1;
            }
            other => panic!("status {other}: {text}"),
        }
    }
    assert_eq!(ok + refused, 200);
    assert!(ok >= 1, "the worker made progress");
    assert!(
        refused >= 1,
        "with 5 places for 200 requests some are refused"
    );
    // Healthy afterwards: health and real work.
    expect_json(&srv.get("/health").await, 200);
    let small = json!({"robot": "zebra-zero", "joints": [[0, 0, 0, 0, 0, 0]]});
    expect_json(&srv.post("/v1/kinematics/forward", &small).await, 200);
}

/// The CPU-heavy request a real client sends: small bodies (robust
/// estimates of a stored session). Every one is answered 200 or 503
/// `overloaded` with `Retry-After`, and afterwards the session still
/// estimates and the service is healthy.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_burst_of_small_estimate_requests_is_answered_200_or_overloaded() {
    let srv = Server::start_with(&["--cpu-workers", "1", "--queue", "2"]);
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    let original: Vec<Vec<f64>> = (0..200)
        .map(|k| {
            let t = k as f64;
            vec![
                300.0 + 150.0 * (0.37 * t).sin(),
                200.0 * (0.23 * t).cos(),
                250.0 + 120.0 * (0.11 * t).sin(),
            ]
        })
        .collect();
    // The current frame: shifted, with every tenth point a gross outlier.
    let current: Vec<Vec<f64>> = original
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let out = if k % 10 == 3 { 25.0 } else { 0.0 };
            vec![p[0] + 12.0, p[1] - 7.5, p[2] + 3.25 + out]
        })
        .collect();
    for batch in [
        position_batch("original", &original),
        position_batch("current", &current),
    ] {
        expect_json(&srv.upload(&id, &batch, None).await, 201);
    }
    let client = reqwest::Client::builder()
        .no_proxy()
        .pool_max_idle_per_host(0)
        .timeout(Duration::from_secs(300))
        .build()
        .unwrap();
    let url = format!("{}/v1/sessions/{id}/estimate", srv.base);
    let jobs: Vec<_> = (0..200)
        .map(|_| {
            let (client, url) = (client.clone(), url.clone());
            tokio::spawn(async move {
                let r = client
                    .post(url)
                    .json(&json!({"estimator": "robust"}))
                    .send()
                    .await
                    .map_err(|e| e.to_string())?;
                let status = r.status().as_u16();
                let retry = r.headers().get("retry-after").is_some();
                let text = r.text().await.map_err(|e| e.to_string())?;
                Ok::<_, String>((status, retry, text))
            })
        })
        .collect();
    let mut ok = 0;
    for j in jobs {
        let (status, retry, text) = j.await.unwrap().expect("every request gets an answer");
        match status {
            200 => {
                let e: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert!(e["outliers"].is_array(), "a robust estimate: {text}");
                assert_eq!(e["transform"]["position"].as_array().unwrap().len(), 3);
                ok += 1;
            }
            503 => {
                let p: serde_json::Value = serde_json::from_str(&text).unwrap();
                assert_eq!(p["code"], "overloaded", "{text}");
                assert!(retry, "a 503 overloaded carries Retry-After");
            }
            other => panic!("status {other}: {text}"),
        }
    }
    assert!(ok >= 1, "the worker made progress");
    expect_json(&srv.get("/health").await, 200);
    let e = expect_json(
        &srv.estimate(&id, &json!({"estimator": "robust"})).await,
        200,
    );
    assert!(e["outliers"].is_array(), "{e}");
}

#[tokio::test]
async fn a_stalled_request_times_out_with_a_problem() {
    let srv = Server::start_with(&["--request-timeout", "1"]);
    let a = addr(&srv);
    let mut s = TcpStream::connect(&a).await.unwrap();
    // Announces a body and never sends it.
    let head = format!(
        "POST /v1/robots HTTP/1.1\r\nhost: {a}\r\ncontent-type: application/json\r\ncontent-length: 100\r\n\r\n{{"
    );
    s.write_all(head.as_bytes()).await.unwrap();
    let answer = tokio::time::timeout(Duration::from_secs(30), async {
        // Until the problem's code has arrived (the server may keep the
        // connection open to read the rest of the announced body).
        let mut all = Vec::new();
        let mut buf = [0u8; 4096];
        while !String::from_utf8_lossy(&all).contains("request_timeout\"") {
            match s.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => all.extend_from_slice(&buf[..n]),
            }
        }
        String::from_utf8_lossy(&all).to_string()
    })
    .await
    .expect("an answer, not a hang");
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(answer.contains("application/problem+json"), "{answer}");
    assert!(answer.contains("\"request_timeout\""), "{answer}");
}

/// Uploads wait for one of `--ingest-concurrency` turns (API.md "Load"): a
/// burst from four sessions through a single turn, a third of it marked
/// urgent (`Priority: u=0`) and some with a priority the server cannot read
/// (ignored, RFC 9218), is stored in full, every batch once, and the
/// counts agree.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_burst_of_uploads_through_one_turn_is_stored_in_full() {
    let srv = std::sync::Arc::new(Server::start_with(&["--ingest-concurrency", "1"]));
    let z = reference("zebra_zero.json");
    let mut sessions = Vec::new();
    for _ in 0..4 {
        sessions.push(
            srv.create_session(
                &json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}),
            )
            .await,
        );
    }
    let labels: Vec<i64> = (0..18).collect();
    let batch = std::sync::Arc::new(joint_batch("current", &z["joints_current"], &labels));
    let priorities = ["u=0", "u=9", "i, u=2", "garbage", ""];
    let jobs: Vec<_> = (0..60)
        .map(|k| {
            let (srv, batch, id) = (srv.clone(), batch.clone(), sessions[k % 4].clone());
            let priority = priorities[k % priorities.len()];
            tokio::spawn(async move {
                let key = format!("burst-{k}");
                let mut headers = vec![("Idempotency-Key", key.as_str())];
                if !priority.is_empty() {
                    headers.push(("Priority", priority));
                }
                let path = format!("/v1/sessions/{id}/measurements");
                srv.post_with(&path, &batch, &headers).await
            })
        })
        .collect();
    for j in jobs {
        let r = j.await.unwrap();
        let v = expect_json(&r, 201);
        assert_eq!(v["accepted"], 18, "{v}");
    }
    for id in &sessions {
        assert_eq!(
            srv.counts(id).await,
            json!({"batches": 15, "original": 0, "current": 270, "pairs": 18})
        );
    }
}

#[tokio::test]
async fn the_control_listener_serves_the_same_api_and_stops_with_the_server() {
    let srv = Server::start_with(&["--control-listen", "127.0.0.1:0"]);
    let control = srv.control.clone().expect("the control listener's address");
    assert_ne!(control, srv.base);
    let z = reference("zebra_zero.json");
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}))
        .await;
    let labels: Vec<i64> = (0..18).collect();
    let batch = joint_batch("current", &z["joints_current"], &labels);
    let url = format!("{control}/v1/sessions/{id}/measurements");
    // Without a Priority header (urgent there by default), and with one.
    for priority in [None, Some("u=5")] {
        let mut req = srv.client.post(&url).json(&batch);
        if let Some(p) = priority {
            req = req.header("priority", p);
        }
        let r = req.send().await.unwrap();
        assert_eq!(r.status(), 201, "{priority:?}");
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(v["accepted"], 18, "{v}");
    }
    // Its refusals are the same problems.
    let r = srv
        .client
        .post(&url)
        .header("content-type", "application/json")
        .body("{")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    assert_eq!(
        r.headers()["content-type"].to_str().unwrap(),
        "application/problem+json"
    );
    // What it stored is what the main listener reads, and the reverse.
    let counts = srv.counts(&id).await;
    assert_eq!(counts["batches"], 2, "{counts}");
    assert_eq!(counts["current"], 36, "{counts}");
    let r = srv
        .client
        .get(format!("{control}/v1/sessions/{id}"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(v["measurements"], counts);
    // SIGTERM stops both listeners; the exit status is 0.
    srv.signal_term();
    let store = srv.wait_stopped();
    let log = std::fs::read_to_string(store.log()).unwrap_or_default();
    assert!(!log.contains("control listener"), "{log}");
}

/// Field `field` (numbered as in proc(5)) of each of the server's
/// threads' `/proc/<pid>/task/*/stat`, by thread name (Linux).
#[cfg(target_os = "linux")]
fn thread_stat(pid: u32, field: usize) -> Vec<(String, i64)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let Ok(stat) = std::fs::read_to_string(t.unwrap().path().join("stat")) else {
            continue; // a thread that ended meanwhile
        };
        let (head, rest) = stat.rsplit_once(')').unwrap();
        let name = head.split_once('(').unwrap().1.to_owned();
        // After the name comes the state, field 3.
        let value = rest
            .split_whitespace()
            .nth(field - 3)
            .unwrap()
            .parse()
            .unwrap();
        out.push((name, value));
    }
    out
}

/// The nice value of each of the server's threads (field 19).
#[cfg(target_os = "linux")]
fn thread_nice(pid: u32) -> Vec<(String, i64)> {
    thread_stat(pid, 19)
}

/// The scheduling policy of each of the server's threads (field 41: 0
/// `SCHED_OTHER`, 1 `SCHED_FIFO`).
#[cfg(target_os = "linux")]
fn thread_policy(pid: u32) -> Vec<(String, i64)> {
    thread_stat(pid, 41)
}

/// The values of the threads named `name`.
#[cfg(target_os = "linux")]
fn named(threads: &[(String, i64)], name: &str) -> Vec<i64> {
    threads
        .iter()
        .filter(|(n, _)| n == name)
        .map(|(_, v)| *v)
        .collect()
}

/// A session on the thesis grid, both frames uploaded and estimated on
/// the control listener (which starts its blocking threads).
#[cfg(target_os = "linux")]
async fn estimate_on_the_control_listener(srv: &Server) {
    let control = srv.control.clone().unwrap();
    let z = reference("zebra_zero.json");
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}))
        .await;
    let labels: Vec<i64> = (0..18).collect();
    for (frame, key) in [
        ("original", "joints_original"),
        ("current", "joints_current"),
    ] {
        let r = srv
            .client
            .post(format!("{control}/v1/sessions/{id}/measurements"))
            .json(&joint_batch(frame, &z[key], &labels))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
    }
    let r = srv
        .client
        .post(format!("{control}/v1/sessions/{id}/estimate"))
        .json(&json!({}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200, "{}", r.text().await.unwrap());
}

#[cfg(target_os = "linux")]
#[tokio::test]
async fn critical_realtime_puts_the_control_listeners_threads_only_in_the_fifo_class() {
    // Without the privilege the server refuses to start; that case is
    // `a_critical_realtime_priority_that_cannot_be_set_stops_the_server`.
    if recal::sched::check_realtime(3).is_err() {
        eprintln!("skipped: this process may not use SCHED_FIFO (the refusal is tested instead)");
        return;
    }
    let srv = Server::start_with(&[
        "--control-listen",
        "127.0.0.1:0",
        "--critical-realtime",
        "3",
    ]);
    estimate_on_the_control_listener(&srv).await;
    let threads = thread_policy(srv.pid());
    let named = |name: &str| named(&threads, name);
    assert_eq!(named("recal-control"), [1], "{threads:?}");
    let cpu = named("recal-ctl-cpu");
    assert!(
        !cpu.is_empty() && cpu.iter().all(|v| *v == 1),
        "{threads:?}"
    );
    // Everything else stays ordinary: the writer and its sync thread, the
    // main runtime's workers, and the threads the control ones started
    // (SCHED_RESET_ON_FORK), such as a reader connection's opened for the
    // control listener's estimate.
    let others: Vec<_> = threads
        .iter()
        .filter(|(n, _)| n != "recal-control" && n != "recal-ctl-cpu")
        .collect();
    assert!(
        others.iter().any(|(n, _)| n == "tokio-rt-worker"),
        "{threads:?}"
    );
    if srv.store().engine() == "sqlite" {
        assert!(
            others.iter().any(|(n, _)| n == "recal-writer"),
            "{threads:?}"
        );
    }
    assert!(others.iter().all(|(_, p)| *p == 0), "{threads:?}");
}

#[cfg(target_os = "linux")]
#[tokio::test]
async fn critical_nice_reaches_the_writer_the_sync_and_the_control_threads_only() {
    // Raising a nice value needs no privilege, so the test runs anywhere.
    let srv = Server::start_with(&["--control-listen", "127.0.0.1:0", "--critical-nice", "7"]);
    // An estimate on the control listener starts its blocking threads.
    estimate_on_the_control_listener(&srv).await;
    let threads = thread_nice(srv.pid());
    let main = threads.iter().find(|(n, _)| n == "recal").unwrap().1;
    assert_ne!(main, 7, "the test needs a parent nice other than 7");
    let named = |name: &str| named(&threads, name);
    // The writer and its sync thread are SQLite's (on PostgreSQL durable
    // writes are the database server's, and there are none).
    let critical: &[&str] = if srv.store().engine() == "sqlite" {
        &["recal-writer", "recal-sync", "recal-control"]
    } else {
        assert!(named("recal-writer").is_empty(), "{threads:?}");
        &["recal-control"]
    };
    for name in critical {
        assert_eq!(named(name), [7], "{name}: {threads:?}");
    }
    // The control runtime's blocking threads ran the estimate.
    let cpu = named("recal-ctl-cpu");
    assert!(
        !cpu.is_empty() && cpu.iter().all(|v| *v == 7),
        "{threads:?}"
    );
    // The main runtime's workers keep the process's value. (sqlx's
    // connection threads are left out: a reader connection opened for a
    // control request inherits the nice value of the thread opening it.)
    for (n, v) in &threads {
        if n == "tokio-rt-worker" {
            assert_eq!(*v, main, "{n}: {threads:?}");
        }
    }
}
