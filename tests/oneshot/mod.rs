//! The app's `Router` on a temporary SQLite file, driven with
//! `tower::ServiceExt::oneshot`: no process, no port. With
//! `RECAL_TEST_POSTGRES` (see `tests/support/pg.rs`), [`App::new`] and
//! [`App::with`] run on a fresh PostgreSQL database instead.

#![allow(dead_code)] // each test binary uses its own part

use std::path::Path;

use axum::body::Body;
use axum::http::{header, Method, Request, StatusCode};
use axum::Router;
use http_body_util::BodyExt;
use recal::api::{self, AppState};
use recal::config::Config;
use recal::db::{Db, Location};
use serde_json::Value;
use tower::ServiceExt;

/// The app on a database file, with its state kept for closing.
pub struct App {
    pub router: Router,
    pub db: Db,
    _dir: Option<tempfile::TempDir>,
    _pg: Option<pg::TestDatabase>,
}

#[path = "../support/pg.rs"]
pub mod pg;

/// An answer: status, content type and body.
#[derive(Debug)]
pub struct Answer {
    pub status: StatusCode,
    pub content_type: String,
    pub headers: axum::http::HeaderMap,
    pub body: String,
}

impl Answer {
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.body))
    }
}

impl App {
    /// On a fresh temporary database, open mode.
    pub async fn new() -> App {
        App::with(|_| {}).await
    }

    /// On a fresh temporary database (of the tests' engine), with the
    /// configuration changed by `f`.
    pub async fn with(f: impl FnOnce(&mut Config)) -> App {
        if let Some(cluster) = pg::cluster() {
            let db = pg::TestDatabase::create(&cluster).await;
            let mut app = App::at(Location::Postgres(db.url.clone()), f).await;
            app._pg = Some(db);
            return app;
        }
        let dir = tempfile::tempdir().unwrap();
        let mut app = App::on(&dir.path().join("t.db"), f).await;
        app._dir = Some(dir);
        app
    }

    /// On the SQLite file at `path` (existing or not).
    pub async fn on(path: &Path, f: impl FnOnce(&mut Config)) -> App {
        App::at(Location::Sqlite(path.to_path_buf()), f).await
    }

    /// On the database at `location`.
    pub async fn at(location: Location, f: impl FnOnce(&mut Config)) -> App {
        let mut config = Config::for_location(location.clone());
        config.cpu_workers = 2;
        f(&mut config);
        let db = Db::connect(&location, config.db_options())
            .await
            .expect("open the database");
        let router = api::router(AppState::new(db.clone(), config));
        App {
            router,
            db,
            _dir: None,
            _pg: None,
        }
    }

    /// Sends a request with a raw body and headers.
    pub async fn send(
        &self,
        method: Method,
        uri: &str,
        headers: &[(&str, &str)],
        body: impl Into<Body>,
    ) -> Answer {
        let mut req = Request::builder().method(method).uri(uri);
        for (k, v) in headers {
            req = req.header(*k, *v);
        }
        let resp = self
            .router
            .clone()
            .oneshot(req.body(body.into()).unwrap())
            .await
            .expect("the router answers");
        let status = resp.status();
        let headers = resp.headers().clone();
        let content_type = headers
            .get(header::CONTENT_TYPE)
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default();
        let bytes = resp.into_body().collect().await.unwrap().to_bytes();
        Answer {
            status,
            content_type,
            headers,
            body: String::from_utf8(bytes.to_vec()).expect("UTF-8 body"),
        }
    }

    pub async fn get(&self, uri: &str) -> Answer {
        self.send(Method::GET, uri, &[], Body::empty()).await
    }

    pub async fn post(&self, uri: &str, body: &Value) -> Answer {
        self.send(
            Method::POST,
            uri,
            &[("content-type", "application/json")],
            body.to_string(),
        )
        .await
    }

    pub async fn close(self) {
        self.db.close().await;
    }
}

/// The answer's JSON, after checking its status.
pub fn ok_json(a: &Answer, status: u16) -> Value {
    assert_eq!(a.status.as_u16(), status, "{}", a.body);
    a.json()
}

/// Whether two JSON values are equal, numbers to `rel` relative (1 at
/// least as scale); the first difference's path otherwise.
pub fn json_diff(a: &Value, b: &Value, rel: f64, path: &str) -> Option<String> {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            ((x - y).abs() > rel * x.abs().max(1.0)).then(|| format!("{path}: {x} != {y}"))
        }
        (Value::Array(x), Value::Array(y)) => {
            if x.len() != y.len() {
                return Some(format!("{path}: {} != {} items", x.len(), y.len()));
            }
            x.iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (x, y))| json_diff(x, y, rel, &format!("{path}[{i}]")))
        }
        (Value::Object(x), Value::Object(y)) => {
            let mut kx: Vec<_> = x.keys().collect();
            let mut ky: Vec<_> = y.keys().collect();
            kx.sort();
            ky.sort();
            if kx != ky {
                return Some(format!("{path}: keys {kx:?} != {ky:?}"));
            }
            x.iter()
                .find_map(|(k, v)| json_diff(v, &y[k], rel, &format!("{path}.{k}")))
        }
        _ => (a != b).then(|| format!("{path}: {a} != {b}")),
    }
}
