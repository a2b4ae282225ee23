//! A PostgreSQL outage (API.md "Storage engines and several instances"):
//! with the database server stopped, every request that needs the database
//! is answered 503 `database_unavailable` with `Retry-After` within the
//! pool's timeout (2 s; this test allows 5 s), `GET /health` 503 with
//! `"database": "unreachable"`, requests that need no database as usual;
//! once the server is started again every instance serves by itself
//! within 10 s, with everything acknowledged before the outage.
//!
//! It stops and starts the tests' PostgreSQL server itself:
//! `RECAL_TEST_PG_CTL` is the `pg_ctl` command line for that cluster (to
//! which `stop -m fast` and `start` are appended; `scripts/pg.sh ctl DIR`
//! prints it). `bash .ci/run` sets it with `RECAL_TEST_POSTGRES` and runs
//! this test; without them it is ignored (listed as such), never passed.
//! It is the only test of its file, so no other test shares the server
//! while it is down (test binaries run one after another).

mod common;

use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use serde_json::{json, Value};

const ADMIN: &str = "outage-admin-token-0123456789abcdef";

/// The cluster's pg_ctl command line.
fn pg_ctl() -> Vec<String> {
    let line = std::env::var("RECAL_TEST_PG_CTL").unwrap_or_else(|_| {
        panic!("RECAL_TEST_PG_CTL is not set: the pg_ctl command line of RECAL_TEST_POSTGRES's cluster (scripts/pg.sh ctl DIR)")
    });
    line.split_whitespace().map(str::to_string).collect()
}

fn run_pg_ctl(args: &[&str]) {
    let cmd = pg_ctl();
    let st = Command::new(&cmd[0])
        .args(&cmd[1..])
        .args(args)
        .status()
        .unwrap_or_else(|e| panic!("{cmd:?} {args:?}: {e}"));
    assert!(st.success(), "{cmd:?} {args:?}: {st}");
}

/// Starts the server again when the test ends, however it ends.
struct Restart(bool);

impl Drop for Restart {
    fn drop(&mut self) {
        if self.0 {
            run_pg_ctl(&["start"]);
        }
    }
}

async fn call(
    client: &reqwest::Client,
    base: &str,
    method: reqwest::Method,
    path: &str,
    token: Option<&str>,
    body: Option<&Value>,
) -> (u16, reqwest::header::HeaderMap, String, Duration) {
    let t = Instant::now();
    let mut req = client.request(method.clone(), format!("{base}{path}"));
    if let Some(tok) = token {
        req = req.header("authorization", format!("Bearer {tok}"));
    }
    if let Some(b) = body {
        req = req.json(b);
    }
    let r = req
        .send()
        .await
        .unwrap_or_else(|e| panic!("{method} {path}: no answer: {e}"));
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let text = r.text().await.unwrap();
    (status, headers, text, t.elapsed())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL it may stop: RECAL_TEST_POSTGRES and RECAL_TEST_PG_CTL (bash .ci/run sets both)"]
async fn a_stopped_database_is_503_within_the_timeout_and_service_resumes_by_itself() {
    let store = Arc::new(Store::postgres("the outage test"));
    let _ = pg_ctl();
    let env = [("RECAL_ADMIN_TOKEN", ADMIN)];
    let servers: Vec<Server> = (0..2)
        .map(|_| Server::start_shared_env(&store, &[], &env))
        .collect();
    let client = reqwest::Client::builder()
        .no_proxy()
        .timeout(Duration::from_secs(30))
        .build()
        .unwrap();
    let base = servers[0].base.clone();
    let post = |path: &str, token: &str, body: Value| {
        let (client, base, path, token) = (
            client.clone(),
            base.clone(),
            path.to_string(),
            token.to_string(),
        );
        async move {
            let (s, _, t, _) = call(
                &client,
                &base,
                reqwest::Method::POST,
                &path,
                Some(&token),
                Some(&body),
            )
            .await;
            assert!(s == 201 || s == 200, "{path}: {s} {t}");
            serde_json::from_str::<Value>(&t).unwrap()
        }
    };
    // Something stored before the outage.
    let cell = post("/v1/cells", ADMIN, json!({"name": "c"})).await;
    let cell_id = cell["id"].as_str().unwrap().to_string();
    let tok = post(
        &format!("/v1/cells/{cell_id}/tokens"),
        ADMIN,
        json!({"scope": "write"}),
    )
    .await;
    let token = tok["token"].as_str().unwrap().to_string();
    let z = reference("zebra_zero.json");
    let sid = post(
        "/v1/sessions",
        &token,
        json!({"robot": "zebra-zero", "method": "internal", "grid": z["grid"]}),
    )
    .await["id"]
        .as_str()
        .unwrap()
        .to_string();
    let labels: Vec<i64> = (0..18).collect();
    let batch = joint_batch("current", &z["joints_current"], &labels);
    post(
        &format!("/v1/sessions/{sid}/measurements"),
        &token,
        batch.clone(),
    )
    .await;
    post(&format!("/v1/sessions/{sid}/estimate"), &token, json!({})).await;
    for s in &servers {
        let (st, _, text, _) = call(
            &client,
            &s.base,
            reqwest::Method::GET,
            "/health",
            None,
            None,
        )
        .await;
        assert_eq!(st, 200, "{text}");
        assert!(text.contains("\"database\":\"postgres\""), "{text}");
    }

    // The outage.
    run_pg_ctl(&["stop", "-m", "fast"]);
    let mut restart = Restart(true);
    let needs_db: Vec<(reqwest::Method, String, Option<&str>, Option<Value>)> = vec![
        (
            reqwest::Method::GET,
            "/v1/sessions".into(),
            Some(&token),
            None,
        ),
        (
            reqwest::Method::GET,
            format!("/v1/sessions/{sid}"),
            Some(&token),
            None,
        ),
        (
            reqwest::Method::GET,
            format!("/v1/sessions/{sid}/estimates"),
            Some(&token),
            None,
        ),
        (
            reqwest::Method::GET,
            format!("/v1/sessions/{sid}/points"),
            Some(&token),
            None,
        ),
        (
            reqwest::Method::POST,
            format!("/v1/sessions/{sid}/measurements"),
            Some(&token),
            Some(batch.clone()),
        ),
        (
            reqwest::Method::POST,
            format!("/v1/sessions/{sid}/estimate"),
            Some(&token),
            Some(json!({})),
        ),
        (
            reqwest::Method::POST,
            "/v1/sessions".into(),
            Some(ADMIN),
            Some(json!({"robot": "zebra-zero", "method": "internal"})),
        ),
        (reqwest::Method::GET, "/v1/robots".into(), Some(ADMIN), None),
        (reqwest::Method::GET, "/v1/cells".into(), Some(ADMIN), None),
        (
            reqwest::Method::POST,
            "/v1/cells".into(),
            Some(ADMIN),
            Some(json!({"name": "d"})),
        ),
    ];
    for s in &servers {
        let (st, headers, text, took) = call(
            &client,
            &s.base,
            reqwest::Method::GET,
            "/health",
            None,
            None,
        )
        .await;
        assert_eq!(st, 503, "{text}");
        assert!(took <= Duration::from_secs(5), "/health took {took:?}");
        let h: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(
            (h["database"].as_str(), h["code"].as_str()),
            (Some("unreachable"), Some("database_unavailable")),
            "{h}"
        );
        assert!(headers.contains_key("retry-after"));
        // Every request that needs the database, all at once.
        let answers =
            futures_util::future::join_all(needs_db.iter().map(|(method, path, tok, body)| {
                call(&client, &s.base, method.clone(), path, *tok, body.as_ref())
            }))
            .await;
        for ((method, path, _, _), (st, headers, text, took)) in needs_db.iter().zip(answers) {
            assert_eq!(st, 503, "{method} {path}: {text}");
            assert!(
                text.contains("\"code\":\"database_unavailable\""),
                "{method} {path}: {text}"
            );
            assert!(headers.contains_key("retry-after"), "{method} {path}");
            assert!(
                took <= Duration::from_secs(5),
                "{method} {path} took {took:?}"
            );
        }
        // What needs no database is served as usual.
        let (st, _, text, _) = call(
            &client,
            &s.base,
            reqwest::Method::POST,
            "/v1/trajectories",
            Some(ADMIN),
            Some(&json!({"kind": "cubic", "waypoints": [[0.0], [1.0]], "times": [0.0, 1.0], "dt": 0.5})),
        )
        .await;
        assert_eq!(st, 200, "{text}");
    }

    // Back: every instance serves by itself within 10 s of the start.
    run_pg_ctl(&["start"]);
    restart.0 = false;
    let back = Instant::now();
    for s in &servers {
        loop {
            let (st, _, _, _) = call(
                &client,
                &s.base,
                reqwest::Method::GET,
                "/health",
                None,
                None,
            )
            .await;
            let (st2, _, text, _) = call(
                &client,
                &s.base,
                reqwest::Method::GET,
                &format!("/v1/sessions/{sid}"),
                Some(&token),
                None,
            )
            .await;
            if st == 200 && st2 == 200 {
                let v: Value = serde_json::from_str(&text).unwrap();
                assert_eq!(v["measurements"]["batches"], 1, "{v}");
                assert!(v["latest_estimate"].is_object(), "{v}");
                break;
            }
            assert!(
                back.elapsed() <= Duration::from_secs(10),
                "{} not serving 10 s after the database came back: {st} {st2} {text}",
                s.base
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    let resumed = back.elapsed();
    // Writes too.
    let mut batch2 = batch.clone();
    batch2["samples"][0]["point"] = json!(100);
    let (st, _, text, _) = call(
        &client,
        &servers[1].base,
        reqwest::Method::POST,
        &format!("/v1/sessions/{sid}/measurements"),
        Some(&token),
        Some(&batch2),
    )
    .await;
    assert_eq!(st, 201, "{text}");
    eprintln!("both instances served again {resumed:?} after the database's start");
}
