//! A fleet on one database (API.md "Storage engines and several
//! instances"): 48 clients upload through every instance at once, send
//! some batches twice at once through two instances, and one instance is
//! killed (SIGKILL) in the middle; afterwards every acknowledged batch is
//! stored exactly once, each retried key answers its first answer on every
//! instance, and a token revoked through one instance is refused by all.
//!
//! On PostgreSQL (`RECAL_TEST_POSTGRES`) the fleet is three instances,
//! started at once on an empty database (one migrates, the others wait).
//! On SQLite, which one process serves, it is one instance: a second one on
//! the same file refuses to start (exit status 2), and the instance killed
//! is started again on the same file while the clients retry.

mod common;

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use common::*;
use serde_json::{json, Value};

const ADMIN: &str = "fleet-admin-token-0123456789abcdef";
const CLIENTS: usize = 48;
/// Batches each client stores (into its own session).
const BATCHES: usize = 24;
/// Every DUPLICATE-th batch is sent twice at once, through two instances.
const DUPLICATE: usize = 4;
/// How long a client keeps retrying one batch.
const RETRY_FOR: Duration = Duration::from_secs(60);

/// The instances: their servers and, for the clients, the address of each
/// one that is up (`None` once killed).
struct Fleet {
    store: Arc<Store>,
    servers: Mutex<Vec<Server>>,
    bases: RwLock<Vec<Option<String>>>,
}

impl Fleet {
    fn base(&self, i: usize) -> Option<String> {
        let bases = self.bases.read().unwrap();
        bases[i % bases.len()].clone()
    }

    fn live(&self) -> Vec<String> {
        self.bases
            .read()
            .unwrap()
            .iter()
            .flatten()
            .cloned()
            .collect()
    }
}

fn start(store: &Arc<Store>) -> Server {
    Server::start_shared_env(store, &[], &[("RECAL_ADMIN_TOKEN", ADMIN)])
}

/// An answer, or why none came.
type Answer = Result<(u16, reqwest::header::HeaderMap, String), String>;

async fn send(
    client: &reqwest::Client,
    base: &str,
    method: reqwest::Method,
    path: &str,
    token: &str,
    body: Option<&Value>,
    key: Option<&str>,
) -> Answer {
    let mut req = client
        .request(method, format!("{base}{path}"))
        .header("authorization", format!("Bearer {token}"));
    if let Some(b) = body {
        req = req.json(b);
    }
    if let Some(k) = key {
        req = req.header("idempotency-key", k);
    }
    let r = req.send().await.map_err(|e| e.to_string())?;
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let text = r.text().await.map_err(|e| e.to_string())?;
    Ok((status, headers, text))
}

/// What the clients saw.
#[derive(Default)]
struct Seen {
    /// (client, batch, key, answer body) of every acknowledged batch.
    acked: Vec<(usize, usize, String, String)>,
    /// Failures of requests to instances that were up.
    failures: Vec<String>,
}

/// Sends batch `k` of client `c` until it is acknowledged, through
/// instance `first` and, if that fails, the next ones; a second send of the
/// same key and body through the next instance at once when `twice`.
#[allow(clippy::too_many_arguments)]
async fn store_batch(
    fleet: &Fleet,
    client: &reqwest::Client,
    token: &str,
    sid: &str,
    c: usize,
    k: usize,
    first: usize,
    twice: bool,
    killed: &Mutex<Option<usize>>,
) -> Result<String, String> {
    let key = format!("\"c{c}-b{k}\"");
    let body = batch18(c, k);
    let path = format!("/v1/sessions/{sid}/measurements");
    let t0 = Instant::now();
    let mut attempt = 0usize;
    // Whether a failure through instance `i` is allowed: only through the
    // instance that is killed (requests in flight on it may fail).
    let allowed = |i: usize| killed.lock().unwrap().is_some_and(|d| d == i);
    loop {
        let i = first + attempt;
        attempt += 1;
        if t0.elapsed() > RETRY_FOR {
            return Err(format!("batch {key} not acknowledged in {RETRY_FOR:?}"));
        }
        let Some(base) = fleet.base(i) else {
            tokio::time::sleep(Duration::from_millis(20)).await;
            continue;
        };
        let n = fleet.bases.read().unwrap().len();
        let one = send(
            client,
            &base,
            reqwest::Method::POST,
            &path,
            token,
            Some(&body),
            Some(&key),
        );
        let (a, b) = if twice && n > 1 {
            if let Some(other) = fleet.base(i + 1) {
                let two = send(
                    client,
                    &other,
                    reqwest::Method::POST,
                    &path,
                    token,
                    Some(&body),
                    Some(&key),
                );
                let (a, b) = tokio::join!(one, two);
                (a, Some((i + 1, b)))
            } else {
                (one.await, None)
            }
        } else {
            (one.await, None)
        };
        let mut ok = Vec::new();
        for (at, ans) in std::iter::once((i, a)).chain(b) {
            match ans {
                Ok((201, _, text)) => ok.push(text),
                Ok((status, _, text)) if !allowed(at % n) || status < 500 => {
                    return Err(format!(
                        "batch {key} through instance {}: {status} {text}",
                        at % n
                    ));
                }
                Ok(_) => {}
                Err(e) if !allowed(at % n) => {
                    return Err(format!("batch {key} through instance {}: {e}", at % n));
                }
                Err(_) => {}
            }
        }
        if let Some(first_ok) = ok.first() {
            if ok.iter().any(|t| t != first_ok) {
                return Err(format!("two sends of {key} answered differently: {ok:?}"));
            }
            return Ok(first_ok.clone());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn every_acknowledged_batch_is_stored_once_through_kill9_and_duplicates() {
    let store = Arc::new(Store::new());
    let postgres = store.engine() == "postgres";
    let n = if postgres { 3 } else { 1 };

    // Start the fleet: on PostgreSQL all at once on the empty database.
    let servers: Vec<Server> = {
        let starts: Vec<_> = (0..n)
            .map(|_| {
                let store = store.clone();
                std::thread::spawn(move || start(&store))
            })
            .collect();
        starts
            .into_iter()
            .map(|t| t.join().expect("a server started"))
            .collect()
    };
    if postgres {
        let applied = store
            .text(
                "SELECT count(*)::text FROM _sqlx_migrations WHERE success AND description <> ?",
                "",
            )
            .await;
        let files = std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/migrations/postgres"))
            .unwrap()
            .count();
        assert_eq!(
            applied,
            Some(files.to_string()),
            "each migration applied once"
        );
    } else {
        // One process per SQLite file.
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_recal"))
            .args(["serve", "--listen", "127.0.0.1:0", "--database"])
            .arg(store.database())
            .env_remove("RECAL_DATABASE_URL")
            .env_remove("RECAL_ADMIN_TOKEN")
            .output()
            .unwrap();
        let msg = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{msg}");
        assert!(
            msg.contains("already served") && msg.contains("PostgreSQL"),
            "{msg}"
        );
    }
    let client = reqwest::Client::builder()
        .no_proxy()
        .pool_max_idle_per_host(64)
        .timeout(Duration::from_secs(30))
        .build()
        .unwrap();
    for s in &servers {
        let h = expect_json(&s.get("/health").await, 200);
        assert_eq!(h["database"], store.engine(), "{h}");
    }
    let fleet = Arc::new(Fleet {
        bases: RwLock::new(servers.iter().map(|s| Some(s.base.clone())).collect()),
        servers: Mutex::new(servers),
        store: store.clone(),
    });

    // A cell, its write token, and a session per client, each made
    // through another instance.
    let base0 = fleet.base(0).unwrap();
    let post_admin = |base: String, path: String, body: Value| {
        let client = client.clone();
        async move {
            let (status, _, text) = send(
                &client,
                &base,
                reqwest::Method::POST,
                &path,
                ADMIN,
                Some(&body),
                None,
            )
            .await
            .unwrap();
            assert_eq!(status, 201, "{path}: {text}");
            serde_json::from_str::<Value>(&text).unwrap()
        }
    };
    let cell = post_admin(base0.clone(), "/v1/cells".into(), json!({"name": "fleet"})).await;
    let cell_id = cell["id"].as_str().unwrap().to_string();
    let tok = post_admin(
        base0.clone(),
        format!("/v1/cells/{cell_id}/tokens"),
        json!({"scope": "write", "label": "fleet"}),
    )
    .await;
    let token = tok["token"].as_str().unwrap().to_string();
    let token_id = tok["id"].as_str().unwrap().to_string();
    // The grid where the batches' points are (not collinear).
    let grid = grid18();
    let mut sessions = Vec::new();
    for c in 0..CLIENTS {
        let base = fleet.base(c).unwrap();
        let (status, _, text) = send(
            &client,
            &base,
            reqwest::Method::POST,
            "/v1/sessions",
            &token,
            Some(&json!({"robot": "zebra-zero", "method": "internal", "grid": grid})),
            None,
        )
        .await
        .unwrap();
        assert_eq!(status, 201, "{text}");
        let v: Value = serde_json::from_str(&text).unwrap();
        sessions.push(v["id"].as_str().unwrap().to_string());
    }

    // The load: 48 clients, each its session's batches in turn through
    // the instances in turn; instance 1 (the only one on SQLite) killed
    // once a third of the batches are acknowledged.
    let victim = if postgres { 1 } else { 0 };
    let killed: Arc<Mutex<Option<usize>>> = Arc::new(Mutex::new(None));
    let acked_count = Arc::new(AtomicUsize::new(0));
    let seen = Arc::new(Mutex::new(Seen::default()));
    let mut tasks = Vec::new();
    for (c, sid) in sessions.iter().enumerate() {
        let (fleet, client, token, sid) =
            (fleet.clone(), client.clone(), token.clone(), sid.clone());
        let (killed, acked_count, seen) = (killed.clone(), acked_count.clone(), seen.clone());
        tasks.push(tokio::spawn(async move {
            for k in 0..BATCHES {
                let r = store_batch(
                    &fleet,
                    &client,
                    &token,
                    &sid,
                    c,
                    k,
                    c + k,
                    k % DUPLICATE == DUPLICATE - 1,
                    &killed,
                )
                .await;
                let mut seen = seen.lock().unwrap();
                match r {
                    Ok(body) => {
                        seen.acked.push((c, k, format!("\"c{c}-b{k}\""), body));
                        acked_count.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => {
                        seen.failures.push(e);
                        return;
                    }
                }
            }
        }));
    }
    // The kill, mid-load.
    let total = CLIENTS * BATCHES;
    let t0 = Instant::now();
    while acked_count.load(Ordering::Relaxed) < total / 3 {
        assert!(
            t0.elapsed() < RETRY_FOR,
            "no progress: {} acknowledged",
            acked_count.load(Ordering::Relaxed)
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    *killed.lock().unwrap() = Some(victim);
    fleet.servers.lock().unwrap()[victim].kill9_in_place();
    let at_kill = acked_count.load(Ordering::Relaxed);
    if postgres {
        fleet.bases.write().unwrap()[victim] = None;
    } else {
        // SQLite: the same file again, as a supervisor would restart it.
        fleet.bases.write().unwrap()[victim] = None;
        let s = tokio::task::spawn_blocking({
            let store = fleet.store.clone();
            move || start(&store)
        })
        .await
        .unwrap();
        fleet.bases.write().unwrap()[victim] = Some(s.base.clone());
        fleet.servers.lock().unwrap()[victim] = s;
    }
    for t in tasks {
        t.await.unwrap();
    }
    let seen = Arc::try_unwrap(seen).ok().unwrap().into_inner().unwrap();
    assert!(seen.failures.is_empty(), "{:#?}", seen.failures);
    assert_eq!(seen.acked.len(), total);
    assert!(
        at_kill < total,
        "the kill came after the load ({at_kill} of {total} acknowledged)"
    );
    eprintln!(
        "{n} instance(s) on {}: {total} batches acknowledged, {at_kill} before the kill",
        store.engine()
    );

    // Every acknowledged batch is stored exactly once: the counts of every
    // session, read through every instance up, are its batches', and every
    // key answers its first answer again.
    let live = fleet.live();
    assert_eq!(live.len(), if postgres { n - 1 } else { 1 });
    for (c, sid) in sessions.iter().enumerate() {
        for base in &live {
            let (status, _, text) = send(
                &client,
                base,
                reqwest::Method::GET,
                &format!("/v1/sessions/{sid}"),
                &token,
                None,
                None,
            )
            .await
            .unwrap();
            assert_eq!(status, 200, "{text}");
            let v: Value = serde_json::from_str(&text).unwrap();
            let m = &v["measurements"];
            assert_eq!(
                (
                    m["batches"].as_u64(),
                    m["current"].as_u64(),
                    m["pairs"].as_u64()
                ),
                (Some(BATCHES as u64), Some(18 * BATCHES as u64), Some(18)),
                "client {c}'s session through {base}: {m}"
            );
        }
    }
    for (j, (_, _, key, body)) in seen.acked.iter().enumerate() {
        let base = &live[j % live.len()];
        let (c, k) = (seen.acked[j].0, seen.acked[j].1);
        let path = format!("/v1/sessions/{}/measurements", sessions[c]);
        let (status, headers, text) = send(
            &client,
            base,
            reqwest::Method::POST,
            &path,
            &token,
            Some(&batch18(c, k)),
            Some(key),
        )
        .await
        .unwrap();
        assert_eq!((status, &text), (201, body), "{key} retried through {base}");
        assert_eq!(
            headers
                .get("idempotent-replayed")
                .map(|v| v.to_str().unwrap()),
            Some("true")
        );
        // The same key with another body: a conflict on every instance.
        if j < 8 {
            for base in &live {
                let (status, _, text) = send(
                    &client,
                    base,
                    reqwest::Method::POST,
                    &path,
                    &token,
                    Some(&batch18(c, k + 1000)),
                    Some(key),
                )
                .await
                .unwrap();
                assert_eq!(status, 422, "{text}");
                assert!(text.contains("idempotency_conflict"), "{text}");
            }
        }
    }
    // The session's samples are readable and estimate.
    let (status, _, text) = send(
        &client,
        &live[0],
        reqwest::Method::POST,
        &format!("/v1/sessions/{}/estimate", sessions[0]),
        &token,
        Some(&json!({})),
        None,
    )
    .await
    .unwrap();
    assert_eq!(status, 200, "{text}");

    // A token revoked through one instance is refused by every one on the
    // next request (each has just accepted it).
    for base in &live {
        let (status, _, _) = send(
            &client,
            base,
            reqwest::Method::GET,
            "/v1/sessions",
            &token,
            None,
            None,
        )
        .await
        .unwrap();
        assert_eq!(status, 200);
    }
    let (status, _, text) = send(
        &client,
        &live[0],
        reqwest::Method::DELETE,
        &format!("/v1/cells/{cell_id}/tokens/{token_id}"),
        ADMIN,
        None,
        None,
    )
    .await
    .unwrap();
    assert_eq!(status, 204, "{text}");
    for base in live.iter().rev() {
        let (status, _, text) = send(
            &client,
            base,
            reqwest::Method::GET,
            "/v1/sessions",
            &token,
            None,
            None,
        )
        .await
        .unwrap();
        assert_eq!(status, 401, "revoked token through {base}: {text}");
    }
}
