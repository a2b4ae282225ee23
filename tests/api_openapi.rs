//! The served OpenAPI document equals the committed `openapi/openapi.json`.

mod common;

use common::*;

const REGENERATE: &str = "run `cargo run -- openapi > openapi/openapi.json` and commit the file";

#[tokio::test]
async fn served_openapi_equals_the_committed_file() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json");
    let committed = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {path} ({e}): {REGENERATE}"));
    let committed: serde_json::Value = serde_json::from_str(&committed)
        .unwrap_or_else(|e| panic!("{path} is not JSON ({e}): {REGENERATE}"));

    let srv = Server::start();
    let served = expect_json(&srv.get("/openapi.json").await, 200);
    assert!(
        served["openapi"]
            .as_str()
            .is_some_and(|v| v.starts_with("3.1")),
        "an OpenAPI 3.1 document: {}",
        served["openapi"]
    );
    if served != committed {
        let differing: Vec<String> = match (served.as_object(), committed.as_object()) {
            (Some(s), Some(c)) => s
                .keys()
                .chain(c.keys())
                .filter(|k| s.get(*k) != c.get(*k))
                .cloned()
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect(),
            _ => vec!["(whole document)".into()],
        };
        panic!(
            "GET /openapi.json differs from openapi/openapi.json (top-level members {differing:?}): {REGENERATE}"
        );
    }
}
