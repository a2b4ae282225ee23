//! Cells and tokens against the real binary (API.md "Cells and tokens"):
//! 401 without a valid token, 403 for a read token on a write and for a cell
//! token on the admin routes, 404 for another cell's sessions, estimates,
//! replans and robots, revocation on the next request, `created_by` on every
//! stored write, and no token in clear in the database files. Also: open
//! mode refuses a non-loopback address with exit status 2.

mod common;

use std::process::{Command, Stdio};

use common::*;
use reqwest::Method;
use serde_json::{json, Value};

const ADMIN: &str = "test-admin-token-0123456789abcdef";

/// A server with auth on (the admin token from a file, as a container
/// secret would give it).
fn start_with_auth() -> (Server, std::path::PathBuf) {
    let store = Store::new();
    let token_file = store.db().with_file_name("admin-token");
    std::fs::write(&token_file, format!("{ADMIN}\n")).unwrap();
    let srv = Server::start_on(store, &["--admin-token-file", token_file.to_str().unwrap()]);
    (srv, token_file)
}

async fn call(
    srv: &Server,
    method: Method,
    path: &str,
    token: Option<&str>,
    body: Option<&Value>,
) -> Resp {
    let auth = token.map(|t| format!("Bearer {t}"));
    let mut headers: Vec<(&str, &str)> = Vec::new();
    if let Some(a) = &auth {
        headers.push(("authorization", a.as_str()));
    }
    let body = body.map(|b| (serde_json::to_vec(b).unwrap(), Some("application/json")));
    srv.send(method, path, body, &headers).await
}

async fn get(srv: &Server, path: &str, token: Option<&str>) -> Resp {
    call(srv, Method::GET, path, token, None).await
}

async fn post(srv: &Server, path: &str, token: Option<&str>, body: &Value) -> Resp {
    call(srv, Method::POST, path, token, Some(body)).await
}

async fn new_cell(srv: &Server, name: &str) -> String {
    let r = post(srv, "/v1/cells", Some(ADMIN), &json!({"name": name})).await;
    let v = expect_json(&r, 201);
    assert_eq!(v["name"], name);
    let id = v["id"].as_str().unwrap().to_string();
    assert!(id.starts_with("cel_"), "{id}");
    id
}

/// (token id, secret).
async fn new_token(srv: &Server, cell: &str, scope: &str) -> (String, String) {
    let r = post(
        srv,
        &format!("/v1/cells/{cell}/tokens"),
        Some(ADMIN),
        &json!({"scope": scope, "label": format!("{scope} token")}),
    )
    .await;
    let v = expect_json(&r, 201);
    assert_eq!(v["scope"], scope);
    let id = v["id"].as_str().unwrap().to_string();
    let secret = v["token"].as_str().unwrap().to_string();
    assert!(id.starts_with("tok_"));
    assert!(secret.len() >= 40, "a long secret: {secret}");
    (id, secret)
}

fn thesis() -> Value {
    reference("zebra_zero.json")
}

fn session_body(robot: &str) -> Value {
    json!({"robot": robot, "method": "internal", "label": "auth test", "grid": thesis()["grid"]})
}

fn current_batch() -> Value {
    let z = thesis();
    let joints = z["joints_current"].as_array().unwrap();
    let labels: Vec<i64> = (0..joints.len() as i64).collect();
    joint_batch("current", &z["joints_current"], &labels)
}

#[tokio::test]
async fn without_a_valid_token_nothing_is_read_or_written() {
    let (srv, _f) = start_with_auth();
    // Open to all: health and the document.
    expect_json(&get(&srv, "/health", None).await, 200);
    expect_json(&get(&srv, "/openapi.json", None).await, 200);

    let r = get(&srv, "/v1/sessions", None).await;
    expect_problem(&r, 401, "unauthorized");
    assert!(
        r.header("www-authenticate")
            .is_some_and(|v| v.starts_with("Bearer")),
        "{:?}",
        r.headers
    );
    let r = get(&srv, "/v1/sessions", Some("rcl_0123456789abcdef0123456789abcdef_0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef")).await;
    expect_problem(&r, 401, "unauthorized");
    assert!(r
        .header("www-authenticate")
        .is_some_and(|v| v.contains("invalid_token")));
    let r = get(&srv, "/v1/sessions", Some("nonsense")).await;
    expect_problem(&r, 401, "unauthorized");
    // Basic auth is not bearer.
    let r = srv
        .send(
            Method::GET,
            "/v1/sessions",
            None,
            &[("authorization", "Basic YWRtaW46eA==")],
        )
        .await;
    expect_problem(&r, 401, "unauthorized");

    // A write without a token stores nothing.
    let r = post(&srv, "/v1/sessions", None, &session_body("zebra-zero")).await;
    expect_problem(&r, 401, "unauthorized");
    let r = post(&srv, "/v1/robots", None, &json!({"name": "x", "convention": "standard", "joints": [{"type": "revolute", "a": 0, "alpha": 0}]})).await;
    expect_problem(&r, 401, "unauthorized");
    let v = expect_json(&get(&srv, "/v1/sessions", Some(ADMIN)).await, 200);
    assert_eq!(v["sessions"].as_array().unwrap().len(), 0);
    let v = expect_json(&get(&srv, "/v1/robots", Some(ADMIN)).await, 200);
    assert_eq!(
        v["robots"].as_array().unwrap().len(),
        1,
        "only the built-in"
    );

    // Every /v1 operation of the document refuses a request without a
    // token (a route added outside the auth layer would fail here).
    let doc = expect_json(&get(&srv, "/openapi.json", None).await, 200);
    let mut checked = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        if !path.starts_with("/v1") {
            continue;
        }
        let concrete = path
            .split('/')
            .map(|seg| if seg.starts_with('{') { "x_1" } else { seg })
            .collect::<Vec<_>>()
            .join("/");
        for method in item.as_object().unwrap().keys() {
            let m = Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
            let body = (m != Method::GET && m != Method::DELETE).then(|| json!({}));
            let r = call(&srv, m.clone(), &concrete, None, body.as_ref()).await;
            assert_eq!(
                r.status, 401,
                "{method} {concrete} without a token: {}",
                r.text
            );
            checked += 1;
        }
    }
    assert!(checked >= 15, "{checked} operations checked");
}

#[tokio::test]
async fn cells_see_only_their_own_data() {
    let (srv, _f) = start_with_auth();
    let a = new_cell(&srv, "cell-a").await;
    let b = new_cell(&srv, "cell-b").await;
    let (a_write_id, a_write) = new_token(&srv, &a, "write").await;
    let (_a_read_id, a_read) = new_token(&srv, &a, "read").await;
    let (_b_write_id, b_write) = new_token(&srv, &b, "write").await;
    let (aw, ar, bw) = (
        Some(a_write.as_str()),
        Some(a_read.as_str()),
        Some(b_write.as_str()),
    );

    // Admin routes are the admin's.
    expect_problem(&get(&srv, "/v1/cells", aw).await, 403, "forbidden");
    expect_problem(
        &post(&srv, "/v1/cells", aw, &json!({"name": "mine"})).await,
        403,
        "forbidden",
    );
    expect_problem(
        &post(
            &srv,
            &format!("/v1/cells/{a}/tokens"),
            aw,
            &json!({"scope": "write"}),
        )
        .await,
        403,
        "forbidden",
    );
    let cells = expect_json(&get(&srv, "/v1/cells", Some(ADMIN)).await, 200);
    assert_eq!(cells["cells"].as_array().unwrap().len(), 2);
    expect_problem(
        &post(
            &srv,
            "/v1/cells/cel_nope/tokens",
            Some(ADMIN),
            &json!({"scope": "read"}),
        )
        .await,
        404,
        "not_found",
    );
    expect_problem_field(
        &post(
            &srv,
            "/v1/cells",
            Some(ADMIN),
            &json!({"name": "x", "nmae": "y"}),
        )
        .await,
        422,
        "invalid_input",
        "nmae",
    );

    // Cell A: a robot, a whole session.
    let robot = json!({"name": "a-robot", "convention": "standard", "joints": [
        {"type": "revolute", "a": 0, "alpha": std::f64::consts::FRAC_PI_2},
        {"type": "revolute", "a": 279.4, "alpha": 0}]});
    let ra = expect_json(&post(&srv, "/v1/robots", aw, &robot).await, 201)["id"]
        .as_str()
        .unwrap()
        .to_string();
    let sa = expect_json(
        &post(&srv, "/v1/sessions", aw, &session_body("zebra-zero")).await,
        201,
    )["id"]
        .as_str()
        .unwrap()
        .to_string();
    expect_json(
        &post(
            &srv,
            &format!("/v1/sessions/{sa}/measurements"),
            aw,
            &current_batch(),
        )
        .await,
        201,
    );
    let est = expect_json(
        &post(&srv, &format!("/v1/sessions/{sa}/estimate"), aw, &json!({})).await,
        200,
    );
    assert!(est["id"].as_str().unwrap().starts_with("est_"));
    let replan_body = json!({"trajectory": {"dt": 0.01, "joints": [[0, 0.5, -0.5, 0, 0.2, 0], [0.01, 0.5, -0.5, 0, 0.2, 0]]}});
    let rp = expect_json(
        &post(&srv, &format!("/v1/sessions/{sa}/replan"), aw, &replan_body).await,
        200,
    );
    let rp_id = rp["id"].as_str().unwrap().to_string();

    // The read token reads A's data, may compute, may not write.
    expect_json(&get(&srv, &format!("/v1/sessions/{sa}"), ar).await, 200);
    expect_json(
        &get(&srv, &format!("/v1/sessions/{sa}/replans/{rp_id}"), ar).await,
        200,
    );
    expect_json(&get(&srv, &format!("/v1/robots/{ra}"), ar).await, 200);
    expect_json(
        &post(
            &srv,
            "/v1/kinematics/forward",
            ar,
            &json!({"robot": ra, "joints": [[0, 0]]}),
        )
        .await,
        200,
    );
    expect_problem(
        &post(&srv, "/v1/sessions", ar, &session_body("zebra-zero")).await,
        403,
        "forbidden",
    );
    expect_problem(
        &post(
            &srv,
            &format!("/v1/sessions/{sa}/measurements"),
            ar,
            &current_batch(),
        )
        .await,
        403,
        "forbidden",
    );
    expect_problem(
        &post(&srv, &format!("/v1/sessions/{sa}/estimate"), ar, &json!({})).await,
        403,
        "forbidden",
    );
    expect_problem(
        &post(&srv, &format!("/v1/sessions/{sa}/replan"), ar, &replan_body).await,
        403,
        "forbidden",
    );
    expect_problem(
        &post(&srv, "/v1/robots", ar, &robot).await,
        403,
        "forbidden",
    );

    // Cell B sees none of it: 404 exactly as for an id that does not exist.
    let sb = expect_json(
        &post(&srv, "/v1/sessions", bw, &session_body("zebra-zero")).await,
        201,
    )["id"]
        .as_str()
        .unwrap()
        .to_string();
    let missing = get(
        &srv,
        "/v1/sessions/ses_00000000000000000000000000000000",
        bw,
    )
    .await;
    let m = expect_problem(&missing, 404, "not_found");
    for path in [
        format!("/v1/sessions/{sa}"),
        format!("/v1/sessions/{sa}/replans/{rp_id}"),
        format!("/v1/robots/{ra}"),
        // percent-encoded, as a client might send it
        format!("/v1/sessions/{}", sa.replacen("ses_", "ses%5F", 1)),
    ] {
        let r = get(&srv, &path, bw).await;
        let p = expect_problem(&r, 404, "not_found");
        assert_eq!(p["title"], m["title"], "{path}");
    }
    for (path, body) in [
        (format!("/v1/sessions/{sa}/measurements"), current_batch()),
        (format!("/v1/sessions/{sa}/estimate"), json!({})),
        (format!("/v1/sessions/{sa}/replan"), replan_body.clone()),
    ] {
        expect_problem(&post(&srv, &path, bw, &body).await, 404, "not_found");
    }
    // A's robot cannot be used by reference either.
    expect_problem(
        &post(&srv, "/v1/sessions", bw, &session_body(&ra)).await,
        404,
        "not_found",
    );
    expect_problem(
        &post(
            &srv,
            "/v1/kinematics/forward",
            bw,
            &json!({"robot": ra, "joints": [[0, 0]]}),
        )
        .await,
        404,
        "not_found",
    );
    // The built-in is everyone's.
    expect_json(&get(&srv, "/v1/robots/zebra-zero", bw).await, 200);

    // Lists: each cell its own, the admin all.
    let ids = |v: &Value, key: &str| -> Vec<String> {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["id"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        ids(
            &expect_json(&get(&srv, "/v1/sessions", ar).await, 200),
            "sessions"
        ),
        vec![sa.clone()]
    );
    assert_eq!(
        ids(
            &expect_json(&get(&srv, "/v1/sessions", bw).await, 200),
            "sessions"
        ),
        vec![sb.clone()]
    );
    let all = ids(
        &expect_json(&get(&srv, "/v1/sessions", Some(ADMIN)).await, 200),
        "sessions",
    );
    assert!(all.contains(&sa) && all.contains(&sb), "{all:?}");
    let b_robots = ids(
        &expect_json(&get(&srv, "/v1/robots", bw).await, 200),
        "robots",
    );
    assert_eq!(b_robots, vec!["zebra-zero".to_string()]);
    let a_robots = ids(
        &expect_json(&get(&srv, "/v1/robots", ar).await, 200),
        "robots",
    );
    assert_eq!(a_robots, vec!["zebra-zero".to_string(), ra.clone()]);
    // The admin reads A's session.
    expect_json(
        &get(&srv, &format!("/v1/sessions/{sa}"), Some(ADMIN)).await,
        200,
    );

    // Revocation: effective on the very next request.
    expect_json(&get(&srv, "/v1/sessions", aw).await, 200);
    let r = call(
        &srv,
        Method::DELETE,
        &format!("/v1/cells/{a}/tokens/{a_write_id}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(r.status, 204, "{}", r.text);
    expect_problem(&get(&srv, "/v1/sessions", aw).await, 401, "unauthorized");
    expect_problem(
        &post(&srv, "/v1/sessions", aw, &session_body("zebra-zero")).await,
        401,
        "unauthorized",
    );
    // Revoking it again, or a token of another cell, is told apart.
    let r = call(
        &srv,
        Method::DELETE,
        &format!("/v1/cells/{a}/tokens/{a_write_id}"),
        Some(ADMIN),
        None,
    )
    .await;
    assert_eq!(r.status, 204);
    let r = call(
        &srv,
        Method::DELETE,
        &format!("/v1/cells/{b}/tokens/{a_write_id}"),
        Some(ADMIN),
        None,
    )
    .await;
    expect_problem(&r, 404, "not_found");
    // The read token still works.
    expect_json(&get(&srv, &format!("/v1/sessions/{sa}"), ar).await, 200);

    // created_by on every stored write: the token id.
    let secrets = [
        ADMIN.to_string(),
        a_write.clone(),
        a_read.clone(),
        b_write.clone(),
    ];
    let store = srv.sigterm();
    for (table, id_col, id) in [
        ("sessions", "id", sa.as_str()),
        ("robots", "id", ra.as_str()),
        ("batches", "session_id", sa.as_str()),
        ("estimates", "session_id", sa.as_str()),
        ("replans", "session_id", sa.as_str()),
    ] {
        let by = store
            .text(
                &format!("SELECT created_by FROM {table} WHERE {id_col} = ?"),
                id,
            )
            .await;
        assert_eq!(
            by.as_deref(),
            Some(a_write_id.as_str()),
            "{table}.created_by"
        );
    }
    let cell_by = store
        .text("SELECT created_by FROM cells WHERE id = ?", &a)
        .await;
    assert_eq!(cell_by.as_deref(), Some("admin"));
    let stored_hash = store
        .text("SELECT hash FROM tokens WHERE id = ?", &a_write_id)
        .await
        .expect("the token's hash");

    // No token in clear anywhere in the database (SQLite: its files,
    // freed pages too; PostgreSQL: every row), while the hash is there (so
    // this reads the right data).
    let text = store.dump().await;
    assert!(text.contains(&stored_hash), "the token hash is stored");
    for s in &secrets {
        assert!(!text.contains(s.as_str()), "a token is stored in clear");
        // nor the secret part alone
        if let Some((_, secret)) = s.rsplit_once('_') {
            if secret.len() >= 32 {
                assert!(!text.contains(secret), "a token secret is stored in clear");
            }
        }
    }
}

fn run_serve(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String, bool) {
    run_serve_via(&[], args, env)
}

/// [`run_serve`] under a wrapper command (`wrapper[0]` with its
/// arguments, then the binary), e.g. `setpriv` to drop a capability.
fn run_serve_via(
    wrapper: &[&str],
    args: &[&str],
    env: &[(&str, &str)],
) -> (Option<i32>, String, bool) {
    let store = Store::new();
    let bin = env!("CARGO_BIN_EXE_recal");
    let mut cmd = match wrapper.split_first() {
        Some((w, rest)) => {
            let mut c = Command::new(w);
            c.args(rest).arg(bin);
            c
        }
        None => Command::new(bin),
    };
    cmd.arg("serve")
        .args(args)
        .arg("--database")
        .arg(store.database())
        .env_remove("RECAL_DATABASE_URL")
        .env_remove("RECAL_DATABASE")
        .env_remove("RECAL_ADMIN_TOKEN")
        .env_remove("RECAL_ADMIN_TOKEN_FILE")
        .env_remove("RECAL_LISTEN")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    // A refusing start exits at once; give it ample time.
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st.code();
        }
        if t0.elapsed() > std::time::Duration::from_secs(20) {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    let out = child.wait_with_output().unwrap();
    let stderr =
        String::from_utf8_lossy(&out.stderr).to_string() + &String::from_utf8_lossy(&out.stdout);
    (status, stderr, store.opened())
}

#[test]
fn open_mode_refuses_a_non_loopback_address() {
    let (code, msg, db_made) = run_serve(&["--listen", "0.0.0.0:0"], &[]);
    assert_eq!(code, Some(2), "{msg}");
    assert!(
        msg.contains("RECAL_ADMIN_TOKEN"),
        "says how to fix it: {msg}"
    );
    assert!(!msg.contains("listening on"), "{msg}");
    assert!(!db_made, "refused before opening the database");
    // The control listener's address too.
    let (code, msg, db_made) = run_serve(
        &["--listen", "127.0.0.1:0", "--control-listen", "0.0.0.0:0"],
        &[],
    );
    assert_eq!(code, Some(2), "{msg}");
    assert!(
        msg.contains("0.0.0.0:0") && msg.contains("RECAL_ADMIN_TOKEN"),
        "names the address and the fix: {msg}"
    );
    assert!(!db_made, "refused before opening the database");
    // A short admin token is refused too, with the fix.
    let (code, msg, _) = run_serve(
        &["--listen", "0.0.0.0:0"],
        &[("RECAL_ADMIN_TOKEN", "short")],
    );
    assert_eq!(code, Some(2), "{msg}");
    assert!(msg.contains("16 characters"), "{msg}");
}

#[test]
fn a_critical_nice_value_that_cannot_be_set_stops_the_server() {
    // Out of range: refused by the flag's parser.
    let (code, msg, db_made) = run_serve(&["--critical-nice", "20"], &[]);
    assert_eq!(code, Some(2), "{msg}");
    assert!(
        msg.contains("--critical-nice") && msg.contains("-20..=19"),
        "{msg}"
    );
    assert!(!db_made);
    // Without CAP_SYS_NICE, lowering it is refused by the OS.
    let Some(wrapper) = without_cap_sys_nice() else {
        eprintln!("skipped the refusal by the OS: root, and setpriv cannot drop CAP_SYS_NICE");
        return;
    };
    refused_by_the_os(wrapper, &["--critical-nice", "-5"], "RECAL_CRITICAL_NICE");
}

/// The command prefix that runs the server without CAP_SYS_NICE: none for
/// a user other than root; for root, util-linux's setpriv dropping it
/// from the bounding set, or `None` where setpriv cannot.
fn without_cap_sys_nice() -> Option<&'static [&'static str]> {
    let root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    let drop_cap: &'static [&'static str] = &["setpriv", "--bounding-set", "-sys_nice", "--"];
    if !root {
        Some(&[])
    } else if Command::new(drop_cap[0])
        .args(&drop_cap[1..])
        .arg("true")
        .status()
        .is_ok_and(|s| s.success())
    {
        Some(drop_cap)
    } else {
        None
    }
}

/// `args`, run under `wrapper`, make the server exit 2 before it listens
/// or opens its database, naming `setting` and CAP_SYS_NICE.
fn refused_by_the_os(wrapper: &[&str], args: &[&str], setting: &str) {
    let (code, msg, db_made) = run_serve_via(wrapper, args, &[]);
    assert_eq!(code, Some(2), "{msg}");
    assert!(
        msg.contains(setting) && msg.contains("CAP_SYS_NICE"),
        "names the setting and the fix: {msg}"
    );
    assert!(!msg.contains("listening on"), "{msg}");
    assert!(!db_made, "refused before opening the database");
}

#[test]
fn a_critical_realtime_priority_that_cannot_be_set_stops_the_server() {
    // Out of range: refused by the flag's parser.
    let (code, msg, db_made) = run_serve(&["--critical-realtime", "100"], &[]);
    assert_eq!(code, Some(2), "{msg}");
    assert!(
        msg.contains("--critical-realtime") && msg.contains("1..=99"),
        "{msg}"
    );
    assert!(!db_made);
    // Refused by the OS: as root without CAP_SYS_NICE in the bounding set;
    // as another user, refused anyway unless an rlimit allows it.
    let Some(wrapper) = without_cap_sys_nice() else {
        eprintln!("skipped the refusal by the OS: root, and setpriv cannot drop CAP_SYS_NICE");
        return;
    };
    if wrapper.is_empty() && recal::sched::check_realtime(5).is_ok() {
        eprintln!("skipped the refusal by the OS: this user may use SCHED_FIFO");
        return;
    }
    refused_by_the_os(
        wrapper,
        &["--critical-realtime", "5"],
        "RECAL_CRITICAL_REALTIME",
    );
}

#[tokio::test]
async fn the_control_listener_asks_for_the_same_tokens() {
    let store = Store::new();
    let token_file = store.db().with_file_name("admin-token");
    std::fs::write(&token_file, format!("{ADMIN}\n")).unwrap();
    let srv = Server::start_on(
        store,
        &[
            "--admin-token-file",
            token_file.to_str().unwrap(),
            "--control-listen",
            "127.0.0.1:0",
        ],
    );
    let control = srv.control.clone().expect("the control listener's address");
    let cells = format!("{control}/v1/cells");
    let r = srv.client.get(&cells).send().await.unwrap();
    assert_eq!(r.status(), 401);
    assert!(r.headers().contains_key("www-authenticate"));
    let r = srv
        .client
        .get(&cells)
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
}
