//! deploy/nginx.conf, the compose file's reverse proxy, run by nginx in
//! front of three recal instances on one PostgreSQL database: requests are
//! spread over the three, bodies pass through, and with one instance killed
//! (SIGKILL) the others answer every request; a client that resends a POST
//! the proxy could not deliver, with its Idempotency-Key, has every batch
//! stored exactly once.
//!
//! The configuration is the file itself with only what this machine needs
//! changed: the instances' addresses and the listening port (compose's
//! container names and port 8080), its temporary files and logs in the
//! test's directory, and no `resolver` or `resolve` (Docker's DNS, which
//! the compose file's nginx 1.27 re-reads; Debian's nginx 1.22 has no
//! `resolve`, and the addresses here do not change). The access log names
//! the instance that answered each request.
//!
//! It needs PostgreSQL (`RECAL_TEST_POSTGRES`) and nginx (`nginx` on PATH
//! or in /usr/sbin, or `NGINX`); `bash .ci/run` provides both and runs the
//! ignored tests. Without them it is ignored (listed as such), never passed.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use serde_json::{json, Value};

const ADMIN: &str = "proxy-admin-token-0123456789abcdef";

fn nginx_binary() -> PathBuf {
    if let Some(p) = std::env::var_os("NGINX") {
        return PathBuf::from(p);
    }
    for dir in std::env::var("PATH")
        .unwrap_or_default()
        .split(':')
        .chain(["/usr/sbin", "/usr/local/sbin"])
    {
        let p = Path::new(dir).join("nginx");
        if p.is_file() {
            return p;
        }
    }
    panic!(
        "the proxy test needs nginx: install it (Debian: apt-get install nginx; bash .ci/run does) \
         or set NGINX to its path"
    )
}

/// deploy/nginx.conf for instances at `upstreams` (in the order of
/// recal-1, recal-2, recal-3), listening on `port`, its files in `dir`.
fn config(upstreams: &[String], port: u16, dir: &Path) -> String {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/nginx.conf")).unwrap();
    let mut out = String::new();
    let mut servers = 0;
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("resolver ") {
            continue;
        }
        if let Some(rest) = t.strip_prefix("server recal-") {
            // "N:8080 resolve max_fails=1 fail_timeout=5s;"
            let (_, options) = rest.split_once(' ').unwrap();
            let options = options.replace("resolve ", "");
            out.push_str(&format!(
                "        server {} {options}\n",
                upstreams[servers]
            ));
            servers += 1;
            continue;
        }
        if t == "listen 8080;" {
            out.push_str(&format!("        listen 127.0.0.1:{port};\n"));
            continue;
        }
        out.push_str(line);
        out.push('\n');
        if t == "http {" {
            let d = dir.display();
            out.push_str(&format!(
                "    log_format upstream '$request_method $request_uri $status $upstream_addr';\n    \
                 access_log {d}/access.log upstream;\n    \
                 client_body_temp_path {d}/body;\n    proxy_temp_path {d}/proxy;\n    \
                 fastcgi_temp_path {d}/fastcgi;\n    uwsgi_temp_path {d}/uwsgi;\n    \
                 scgi_temp_path {d}/scgi;\n"
            ));
        }
    }
    assert_eq!(servers, 3, "deploy/nginx.conf names three instances");
    out
}

/// nginx, stopped when dropped.
struct Nginx(Child);

impl Drop for Nginx {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The access log: (method, path, status, upstream addresses tried).
fn access_log(dir: &Path) -> Vec<(String, String, u16, Vec<String>)> {
    std::fs::read_to_string(dir.join("access.log"))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let mut f = l.splitn(4, ' ');
            let method = f.next().unwrap_or("").to_string();
            let path = f.next().unwrap_or("").to_string();
            let status = f.next().unwrap_or("0").parse().unwrap_or(0);
            let upstreams = f
                .next()
                .unwrap_or("")
                .split(", ")
                .map(str::to_string)
                .collect();
            (method, path, status, upstreams)
        })
        .collect()
}

async fn call(
    client: &reqwest::Client,
    method: reqwest::Method,
    url: &str,
    token: &str,
    body: Option<&Value>,
    key: Option<&str>,
) -> (u16, String) {
    let mut req = client
        .request(method, url)
        .header("authorization", format!("Bearer {token}"));
    if let Some(b) = body {
        req = req.json(b);
    }
    if let Some(k) = key {
        req = req.header("idempotency-key", k);
    }
    let r = req.send().await.unwrap_or_else(|e| panic!("{url}: {e}"));
    let status = r.status().as_u16();
    (status, r.text().await.unwrap())
}

/// `call` answered `want`: its JSON.
fn json_of(want: u16, answer: (u16, String)) -> Value {
    let (status, text) = answer;
    assert_eq!(status, want, "{text}");
    serde_json::from_str(&text).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL and nginx: RECAL_TEST_POSTGRES and nginx on PATH (bash .ci/run provides both)"]
async fn the_compose_proxy_spreads_requests_and_routes_around_a_killed_instance() {
    let nginx = nginx_binary();
    let store = Arc::new(Store::postgres("the proxy test"));
    let mut servers: Vec<Server> = (0..3)
        .map(|_| Server::start_shared_env(&store, &[], &[("RECAL_ADMIN_TOKEN", ADMIN)]))
        .collect();
    let upstreams: Vec<String> = servers
        .iter()
        .map(|s| s.base.trim_start_matches("http://").to_string())
        .collect();

    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    std::fs::write(
        dir.path().join("nginx.conf"),
        config(&upstreams, port, dir.path()),
    )
    .unwrap();
    let d = dir.path().display().to_string();
    let child = Command::new(&nginx)
        .args(["-p", &d, "-e", &format!("{d}/error.log"), "-c"])
        .arg(dir.path().join("nginx.conf"))
        .args(["-g", &format!("daemon off; pid {d}/nginx.pid;")])
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", nginx.display()));
    let _nginx = Nginx(child);
    let proxy = format!("http://127.0.0.1:{port}");
    let client = reqwest::Client::new();
    let t0 = Instant::now();
    loop {
        if let Ok(r) = client.get(format!("{proxy}/health")).send().await {
            if r.status().as_u16() == 200 {
                break;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "nginx did not answer: {}",
            std::fs::read_to_string(dir.path().join("error.log")).unwrap_or_default()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // Through the proxy: a cell, its write token, a session.
    let post = |url: String, token: String, body: Value| {
        let client = client.clone();
        async move {
            json_of(
                201,
                call(
                    &client,
                    reqwest::Method::POST,
                    &url,
                    &token,
                    Some(&body),
                    None,
                )
                .await,
            )
        }
    };
    let cell = post(
        format!("{proxy}/v1/cells"),
        ADMIN.into(),
        json!({"name": "proxied"}),
    )
    .await;
    let token = post(
        format!("{proxy}/v1/cells/{}/tokens", cell["id"].as_str().unwrap()),
        ADMIN.into(),
        json!({"scope": "write", "label": "proxied"}),
    )
    .await;
    let token = token["token"].as_str().unwrap().to_string();
    let session = post(
        format!("{proxy}/v1/sessions"),
        token.clone(),
        json!({"robot": "zebra-zero", "method": "internal", "grid": grid18()}),
    )
    .await;
    let sid = session["id"].as_str().unwrap().to_string();
    let measurements = format!("{proxy}/v1/sessions/{sid}/measurements");
    let get_session = || {
        let (client, url, token) = (
            client.clone(),
            format!("{proxy}/v1/sessions/{sid}"),
            token.clone(),
        );
        async move {
            json_of(
                200,
                call(&client, reqwest::Method::GET, &url, &token, None, None).await,
            )
        }
    };

    // Batches through the proxy; a POST it could not deliver (502, 504) is
    // sent again with its key, as a client does.
    let mut answers: BTreeMap<usize, String> = BTreeMap::new();
    let mut resent = 0;
    let upload = |k: usize| {
        let (client, measurements, token) = (client.clone(), measurements.clone(), token.clone());
        async move {
            let key = format!("\"p{k}\"");
            let mut tries = Vec::new();
            for _ in 0..5 {
                let (status, text) = call(
                    &client,
                    reqwest::Method::POST,
                    &measurements,
                    &token,
                    Some(&batch18(0, k)),
                    Some(&key),
                )
                .await;
                tries.push(status);
                if status == 201 {
                    return (text, tries.len() - 1);
                }
                assert!(matches!(status, 502 | 504), "batch {k}: {status} {text}");
            }
            panic!("batch {k} not stored in 5 tries: {tries:?}");
        }
    };
    for k in 0..30 {
        let (text, again) = upload(k).await;
        resent += again;
        answers.insert(k, text);
    }
    assert_eq!(resent, 0, "every instance was up");
    let log = access_log(dir.path());
    let answered: BTreeSet<&String> = log
        .iter()
        .filter(|(m, p, s, _)| m == "POST" && p.ends_with("/measurements") && *s == 201)
        .filter_map(|(_, _, _, u)| u.last())
        .collect();
    assert_eq!(
        answered,
        upstreams.iter().collect::<BTreeSet<_>>(),
        "uploads answered by each instance"
    );

    // Instance 2 (recal-2) killed; everything goes on through the others.
    let victim = upstreams[1].clone();
    servers[1].kill9_in_place();
    let before = access_log(dir.path()).len();
    for k in 30..60 {
        let (text, again) = upload(k).await;
        resent += again;
        answers.insert(k, text);
    }
    for _ in 0..10 {
        get_session().await;
    }
    let after: Vec<_> = access_log(dir.path()).split_off(before);
    for (m, p, s, u) in &after {
        if *s < 500 {
            assert_ne!(
                u.last(),
                Some(&victim),
                "{m} {p} answered by the killed instance"
            );
        }
    }
    assert!(
        after
            .iter()
            .any(|(_, _, s, u)| *s < 500 && u.len() > 1 && u[0] == victim),
        "a request tried the killed instance and was passed to the next: {after:?}"
    );

    // Every batch once: the counts, and a resent key answers its first
    // answer.
    let v = get_session().await;
    assert_eq!(v["measurements"]["batches"], 60, "{v}");
    for k in [0, 29, 30, 59] {
        let (status, text) = call(
            &client,
            reqwest::Method::POST,
            &measurements,
            &token,
            Some(&batch18(0, k)),
            Some(&format!("\"p{k}\"")),
        )
        .await;
        assert_eq!(status, 201, "{text}");
        assert_eq!(text, answers[&k], "batch {k} replayed");
    }
    eprintln!("proxy: {resent} POSTs resent after the kill");
}
