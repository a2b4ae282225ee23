//! The layers of DESIGN.md, checked on the source: data flows down
//! (`api` → `app` → `session`, `db` → `core`), `core` is pure, the API
//! reaches no estimator, solver or planner of `core` and not the
//! simulator, and the modules of `src/api` import each other without a
//! circle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Every `.rs` file under `dir`, with its text.
fn sources(dir: &Path) -> Vec<(PathBuf, String)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|e| e == "rs") {
                let text = std::fs::read_to_string(&p).unwrap();
                out.push((p, text));
            }
        }
    }
    out.sort();
    out
}

/// The code of a file without its comments (line comments, doc comments
/// and block comments), so that a path named in a doc does not count.
fn code(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix("//") {
            rest = r.find('\n').map_or("", |i| &r[i..]);
        } else if let Some(r) = rest.strip_prefix("/*") {
            rest = r.find("*/").map_or("", |i| &r[i + 2..]);
        } else if rest.starts_with('"') {
            // a string literal, kept as a blank (it may hold `//`)
            let bytes = rest.as_bytes();
            let mut i = 1;
            while i < bytes.len() && bytes[i] != b'"' {
                i += if bytes[i] == b'\\' { 2 } else { 1 };
            }
            out.push_str("\"\"");
            rest = rest.get(i + 1..).unwrap_or("");
        } else {
            let c = rest.chars().next().unwrap();
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    out
}

/// The code that is built outside tests: files of test modules
/// (`tests.rs`, `tests_*.rs`, `test_support.rs`) are left out, and so is a
/// file's `#[cfg(test)] mod …` at its end.
fn production(path: &Path, code: &str) -> Option<String> {
    let name = path.file_stem()?.to_string_lossy();
    if name == "tests" || name.starts_with("tests_") || name == "test_support" {
        return None;
    }
    let cut = code.find("#[cfg(test)]\nmod ").unwrap_or(code.len());
    Some(code[..cut].to_string())
}

/// Files of `layer` (a directory under src/) whose code (outside tests)
/// names any of `forbidden`, with the names found.
fn offenders(layer: &str, forbidden: &[&str]) -> Vec<String> {
    let mut bad = Vec::new();
    for (path, text) in sources(&root().join(layer)) {
        let Some(code) = production(&path, &code(&text)) else {
            continue;
        };
        for f in forbidden {
            if code.contains(f) {
                bad.push(format!("{}: {f}", path.display()));
            }
        }
    }
    bad
}

#[test]
fn the_api_reaches_no_estimator_solver_planner_or_simulator() {
    let bad = offenders(
        "api",
        &[
            "crate::core::calib",
            "crate::core::lsq",
            "crate::core::motion",
            "crate::sim",
        ],
    );
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn the_core_is_pure() {
    let bad = offenders(
        "core",
        &[
            "axum",
            "sqlx",
            "tokio",
            "utoipa",
            "serde_json",
            "crate::api",
            "crate::app",
            "crate::db",
            "crate::session",
            "crate::sim",
        ],
    );
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn the_session_layer_does_no_io_and_knows_no_layer_above() {
    let bad = offenders(
        "session",
        &[
            "axum",
            "sqlx",
            "tokio",
            "utoipa",
            "crate::api",
            "crate::app",
            "crate::db",
        ],
    );
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn the_use_cases_know_no_http() {
    let bad = offenders("app", &["axum", "utoipa", "crate::api", "http::"]);
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn storage_knows_no_layer_above() {
    let bad = offenders("db", &["axum", "utoipa", "crate::api", "crate::app"]);
    assert!(bad.is_empty(), "{bad:#?}");
}

/// The top-level modules of `src/api` (a file `x.rs` or a directory `x/`),
/// each with the modules of `src/api` its code names (`super::x`,
/// `crate::api::x`).
fn api_imports() -> BTreeMap<String, BTreeSet<String>> {
    let api = root().join("api");
    let mut modules = BTreeSet::new();
    for entry in std::fs::read_dir(&api).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_stem().unwrap().to_string_lossy().to_string();
        if (p.is_dir() || p.extension().is_some_and(|e| e == "rs")) && name != "mod" {
            modules.insert(name);
        }
    }
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (path, text) in sources(&api) {
        let rel = path.strip_prefix(&api).unwrap();
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "mod" {
            continue; // the module list itself
        }
        // `super::` in a file of a directory module is that module's own
        // parent (itself); only `super::super::` leaves it
        let depth = rel.components().count();
        let up = if depth == 1 {
            "super::".to_string()
        } else {
            "super::".repeat(depth - 1 + usize::from(!rel.ends_with("mod.rs")))
        };
        let Some(code) = production(&path, &code(&text)) else {
            continue;
        };
        let names = graph.entry(module.clone()).or_default();
        for m in &modules {
            if *m == module {
                continue;
            }
            for prefix in [up.as_str(), "crate::api::"] {
                let needle = format!("{prefix}{m}");
                let mut from = 0;
                while let Some(i) = code[from..].find(&needle) {
                    let end = from + i + needle.len();
                    let next = code[end..].chars().next();
                    if !next.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                        names.insert(m.clone());
                    }
                    from = end;
                }
                // `use super::{a, b}`
                let group = format!("{prefix}{{");
                let mut from = 0;
                while let Some(i) = code[from..].find(&group) {
                    let start = from + i + group.len();
                    let end = code[start..].find('}').map_or(code.len(), |j| start + j);
                    for item in code[start..end].split(',') {
                        let head = item.trim().split("::").next().unwrap_or("").trim();
                        if head == m {
                            names.insert(m.clone());
                        }
                    }
                    from = end;
                }
            }
        }
    }
    graph
}

#[test]
fn the_api_modules_import_each_other_without_a_circle() {
    let graph = api_imports();
    // depth-first search for a back edge
    fn visit(
        m: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        match state.get(m) {
            Some(2) => return None,
            Some(1) => {
                let i = path.iter().position(|x| x == m).unwrap();
                let mut cycle = path[i..].to_vec();
                cycle.push(m.to_string());
                return Some(cycle);
            }
            _ => {}
        }
        state.insert(m.to_string(), 1);
        path.push(m.to_string());
        for n in graph.get(m).into_iter().flatten() {
            if let Some(c) = visit(n, graph, state, path) {
                return Some(c);
            }
        }
        path.pop();
        state.insert(m.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for m in graph.keys() {
        let mut path = Vec::new();
        if let Some(cycle) = visit(m, &graph, &mut state, &mut path) {
            panic!("src/api imports in a circle: {}", cycle.join(" → "));
        }
    }
    // and no handler imports another handler
    let handlers = [
        "advice",
        "cells",
        "estimates",
        "exports",
        "kinematics",
        "points",
        "replans",
        "robots",
        "sessions",
        "trajectories",
    ];
    for h in handlers {
        for other in graph.get(h).into_iter().flatten() {
            assert!(
                !handlers.contains(&other.as_str()),
                "handler {h} imports handler {other}"
            );
        }
    }
}

#[test]
fn the_circle_check_sees_a_circle() {
    // the checker itself: the module graph it reads has the edges it should
    let graph = api_imports();
    assert!(
        graph["routes"].contains("sessions"),
        "{:?}",
        graph["routes"]
    );
    assert!(graph["sessions"].contains("dto"), "{:?}", graph["sessions"]);
    assert!(graph["auth"].contains("state"), "{:?}", graph["auth"]);
    assert!(!graph["dto"].contains("sessions"), "{:?}", graph["dto"]);
}
