//! Durability over restarts of the real binary on the same SQLite file:
//! a SIGTERMed server keeps everything it answered; a `kill -9` right after
//! a 201 loses nothing that was acknowledged.

mod common;

use common::*;
use serde_json::{json, Value};

fn thesis() -> Value {
    reference("zebra_zero.json")
}

fn labels() -> Vec<i64> {
    (0..18).collect()
}

fn assert_truth(what: &str, e: &Value) {
    let z = thesis();
    assert_close(
        &format!("{what}: position"),
        &floats(&e["transform"]["position"]),
        &floats(&z["truth"]["position"]),
        1e-6,
    );
    assert_close(
        &format!("{what}: euler_zyz"),
        &floats(&e["transform"]["euler_zyz"]),
        &floats(&z["truth"]["euler_zyz"]),
        1e-8,
    );
    assert_eq!(e["points_used"], 18, "{what}");
}

#[tokio::test]
async fn sigterm_then_restart_keeps_session_batches_and_estimate() {
    let z = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal",
                                "label": "restart", "grid": z["grid"]}))
        .await;
    let batch = joint_batch("current", &z["joints_current"], &labels());
    let first = expect_json(&srv.upload(&id, &batch, Some("\"b-1\"")).await, 201);
    let est = expect_json(
        &srv.estimate(&id, &json!({"solver": "gauss-newton"})).await,
        200,
    );
    assert_truth("before restart", &est);
    let before = srv.session(&id).await;
    assert_eq!(before["latest_estimate"], est);

    let store = srv.sigterm();
    let srv = Server::start_on(store, &[]);

    let after = srv.session(&id).await;
    assert_eq!(
        after, before,
        "the session reads back the same after a restart"
    );
    assert_eq!(
        after["measurements"],
        json!({"batches": 1, "original": 0, "current": 18, "pairs": 18})
    );
    assert_eq!(after["latest_estimate"]["id"], est["id"]);
    let list = expect_json(&srv.get("/v1/sessions").await, 200);
    assert_eq!(list["sessions"].as_array().unwrap().len(), 1);

    // Idempotency records survive too.
    let r = srv.upload(&id, &batch, Some("\"b-1\"")).await;
    assert_eq!(expect_json(&r, 201), first);
    assert_eq!(r.header("idempotent-replayed"), Some("true"));
    assert_eq!(srv.counts(&id).await["batches"], 1);

    // And the data still estimate the same.
    let again = expect_json(
        &srv.estimate(&id, &json!({"solver": "gauss-newton"})).await,
        200,
    );
    assert_truth("after restart", &again);
    assert_eq!(
        again["transform"], est["transform"],
        "same data, same answer"
    );
    assert_ne!(again["id"], est["id"]);
    assert_eq!(srv.session(&id).await["latest_estimate"], again);

    // A second clean restart with nothing done in between.
    let store = srv.sigterm();
    let srv = Server::start_on(store, &[]);
    assert_eq!(srv.session(&id).await["latest_estimate"], again);
}

#[tokio::test]
async fn kill9_right_after_201_keeps_the_batch() {
    let z = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal"}))
        .await;
    let original = joint_batch("original", &z["joints_original"], &labels());
    let r1 = expect_json(&srv.upload(&id, &original, Some("orig")).await, 201);
    let store = srv.kill9();

    let srv = Server::start_on(store, &[]);
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 1, "original": 18, "current": 0, "pairs": 0})
    );
    let current = joint_batch("current", &z["joints_current"], &labels());
    let r2 = expect_json(&srv.upload(&id, &current, Some("curr")).await, 201);
    assert_eq!(r2["pairs"], 18);
    let store = srv.kill9();

    let srv = Server::start_on(store, &[]);
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 2, "original": 18, "current": 18, "pairs": 18})
    );
    // The acknowledged keys are remembered: retries replay.
    for (b, k, r) in [(&original, "orig", &r1), (&current, "curr", &r2)] {
        let resp = srv.upload(&id, b, Some(k)).await;
        assert_eq!(&expect_json(&resp, 201), r, "replay of {k} after kill -9");
        assert_eq!(resp.header("idempotent-replayed"), Some("true"));
    }
    assert_eq!(srv.counts(&id).await["batches"], 2);
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_truth("after kill -9", &e);

    // kill -9 right after the estimate's 200: it is stored.
    let store = srv.kill9();
    let srv = Server::start_on(store, &[]);
    assert_eq!(srv.session(&id).await["latest_estimate"], e);
}

#[tokio::test]
async fn kill9_while_uploading_leaves_whole_batches_only() {
    // Batches in flight when the server dies are all-or-nothing: after a
    // restart every batch holds all of its samples, and every batch
    // acknowledged with 201 is there.
    let z = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}))
        .await;
    let batch = joint_batch("current", &z["joints_current"], &labels());
    let base = srv.base.clone();
    let path = format!("{base}/v1/sessions/{id}/measurements");
    let client = srv.client.clone();
    let acks = std::sync::Arc::new(std::sync::atomic::AtomicI64::new(0));
    let mut tasks = Vec::new();
    for i in 0..60 {
        let (client, path, batch, acks) =
            (client.clone(), path.clone(), batch.clone(), acks.clone());
        tasks.push(tokio::spawn(async move {
            let r = client
                .post(&path)
                .header("Idempotency-Key", format!("k-{i}"))
                .json(&batch)
                .send()
                .await;
            let ok = matches!(r, Ok(r) if r.status().as_u16() == 201);
            if ok {
                acks.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            }
            ok
        }));
    }
    // Let a few of them land, then pull the plug with others in flight.
    let t0 = std::time::Instant::now();
    while acks.load(std::sync::atomic::Ordering::SeqCst) < 5 && t0.elapsed().as_secs() < 30 {
        tokio::time::sleep(std::time::Duration::from_millis(1)).await;
    }
    let store = srv.kill9();
    let mut acknowledged = 0;
    for t in tasks {
        if t.await.unwrap_or(false) {
            acknowledged += 1;
        }
    }
    assert!(
        acknowledged >= 5,
        "only {acknowledged} uploads were acknowledged"
    );
    let srv = Server::start_on(store, &[]);
    let c = srv.counts(&id).await;
    let batches = c["batches"].as_i64().unwrap();
    assert!(
        batches >= acknowledged,
        "{acknowledged} acknowledged, {batches} stored"
    );
    assert_eq!(
        c["current"].as_i64().unwrap(),
        18 * batches,
        "no partial batch: {c}"
    );
    assert_eq!(c["original"], 0);
    eprintln!("{acknowledged} of 60 uploads acknowledged before kill -9, {batches} stored");
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_truth("after an interrupted upload", &e);
}

#[tokio::test]
async fn sigterm_lets_an_inflight_upload_finish() {
    use std::io::{Read, Write};
    use std::time::Duration;
    let z = thesis();
    let mut srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}))
        .await;
    let batch = joint_batch("current", &z["joints_current"], &labels());
    let body = serde_json::to_vec(&batch).unwrap();
    let addr = srv.base.trim_start_matches("http://").to_string();
    let mut conn = std::net::TcpStream::connect(&addr).expect("connect");
    conn.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let head = format!(
        "POST /v1/sessions/{id}/measurements HTTP/1.1\r\nHost: {addr}\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\
         Idempotency-Key: \"inflight\"\r\n\r\n",
        body.len()
    );
    let half = body.len() / 2;
    conn.write_all(head.as_bytes()).unwrap();
    conn.write_all(&body[..half]).unwrap();
    conn.flush().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    // The request is half way in: SIGTERM must let it finish.
    srv.signal_term();
    std::thread::sleep(Duration::from_millis(200));
    assert!(srv.running(), "the server quit with a request in flight");
    conn.write_all(&body[half..]).unwrap();
    let mut answer = String::new();
    let _ = conn.read_to_string(&mut answer);
    assert!(
        answer.starts_with("HTTP/1.1 201"),
        "the in-flight upload is answered 201, got: {answer}"
    );
    let store = srv.wait_stopped();

    let srv = Server::start_on(store, &[]);
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 1, "original": 0, "current": 18, "pairs": 18})
    );
    let r = srv.upload(&id, &batch, Some("\"inflight\"")).await;
    expect_json(&r, 201);
    assert_eq!(r.header("idempotent-replayed"), Some("true"));
    let e = expect_json(&srv.estimate(&id, &json!({})).await, 200);
    assert_truth("after a graceful stop", &e);
}

#[tokio::test]
async fn kill9_right_after_a_group_commit_keeps_every_acknowledged_upload() {
    // 64 uploads at once: the writer commits them in groups (at most
    // `BULK_GROUP` batches each) of whatever waits. Two of them are one key
    // sent twice (a retry racing the first try, possibly in the same group):
    // stored once, both answered the same.
    let z = thesis();
    let srv = Server::start();
    let id = srv
        .create_session(&json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}))
        .await;
    let batch = joint_batch("current", &z["joints_current"], &labels());
    let keys: Vec<String> = (0..64)
        .map(|i| {
            if i < 2 {
                "\"twice\"".to_string()
            } else {
                format!("\"g-{i}\"")
            }
        })
        .collect();
    let answers =
        futures_util::future::join_all(keys.iter().map(|k| srv.upload(&id, &batch, Some(k)))).await;
    let bodies: Vec<Value> = answers.iter().map(|r| expect_json(r, 201)).collect();
    assert_eq!(bodies[0], bodies[1], "the retry gets the first answer");
    let replayed = answers[..2]
        .iter()
        .filter(|r| r.header("idempotent-replayed") == Some("true"))
        .count();
    assert_eq!(replayed, 1, "one of the two tries of a key is a replay");
    let store = srv.kill9();

    let srv = Server::start_on(store, &[]);
    assert_eq!(
        srv.counts(&id).await,
        json!({"batches": 63, "original": 0, "current": 63 * 18, "pairs": 18})
    );
    for (k, body) in keys.iter().zip(&bodies).step_by(7) {
        let r = srv.upload(&id, &batch, Some(k)).await;
        assert_eq!(&expect_json(&r, 201), body, "replay of {k} after kill -9");
        assert_eq!(r.header("idempotent-replayed"), Some("true"));
    }
    assert_eq!(srv.counts(&id).await["batches"], 63);
}
