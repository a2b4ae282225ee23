//! deploy/ (the fleet behind nginx) stays in step with the server: every
//! setting its instances get is one `recal serve` reads, the proxy's
//! upstreams are the compose file's instances, and the secrets it names
//! are files git keeps out. (Running the compose file needs Docker; what
//! it runs is `recal serve` on PostgreSQL, which tests/fleet.rs runs three
//! at a time, behind deploy/nginx.conf, which tests/proxy.rs runs with
//! nginx in front of three instances.)

use std::path::PathBuf;
use std::process::Command;

fn deploy(file: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("deploy")
        .join(file);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Lines without their `#` comments (neither file quotes a `#`).
fn code(text: &str) -> Vec<String> {
    text.lines()
        .map(|l| l.split('#').next().unwrap_or("").trim_end().to_string())
        .filter(|l| !l.trim().is_empty())
        .collect()
}

/// `KEY: value` lines of the compose file's environment whose key starts
/// with `prefix`.
fn settings(prefix: &str) -> Vec<(String, String)> {
    code(&deploy("compose.yaml"))
        .iter()
        .filter_map(|l| {
            let (k, v) = l.trim().split_once(':')?;
            k.starts_with(prefix)
                .then(|| (k.to_string(), v.trim().trim_matches('"').to_string()))
        })
        .collect()
}

#[test]
fn every_setting_of_the_instances_is_one_recal_serve_reads() {
    let help = Command::new(env!("CARGO_BIN_EXE_recal"))
        .args(["serve", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&help.stdout);
    let set = settings("RECAL_");
    assert!(set.len() >= 5, "{set:?}");
    for (k, _) in &set {
        // RECAL_LOG is the log filter, read before the options.
        assert!(
            k == "RECAL_LOG" || help.contains(&format!("env: {k}=")),
            "deploy/compose.yaml sets {k}, which `recal serve` does not read"
        );
    }
    let url = set
        .iter()
        .find(|(k, _)| k == "RECAL_DATABASE_URL")
        .map(|(_, v)| v.clone())
        .expect("the instances' database");
    assert!(url.starts_with("postgres://"), "{url}");
    assert!(
        !url.split("://")
            .nth(1)
            .unwrap()
            .split('@')
            .next()
            .unwrap()
            .contains(':'),
        "no password in the URL: {url}"
    );
    // The password comes from the pgpass secret libpq's way.
    let pgpass = settings("PGPASSFILE");
    assert_eq!(pgpass.len(), 1, "{pgpass:?}");
    assert!(pgpass[0].1.starts_with("/run/secrets/"), "{pgpass:?}");
}

#[test]
fn the_proxy_sends_to_the_instances_the_compose_file_starts() {
    let compose = code(&deploy("compose.yaml"));
    let services: Vec<String> = compose
        .iter()
        .filter_map(|l| {
            let s = l.strip_prefix("  ")?;
            let name = s.strip_suffix(": *recal")?;
            (!name.starts_with(' ')).then(|| name.to_string())
        })
        .collect();
    assert_eq!(services, ["recal-1", "recal-2", "recal-3"]);
    let upstreams: Vec<String> = code(&deploy("nginx.conf"))
        .iter()
        .filter_map(|l| {
            let rest = l.trim().strip_prefix("server ")?;
            let (host, port) = rest.split_whitespace().next()?.split_once(':')?;
            (port == "8080").then(|| host.to_string())
        })
        .collect();
    assert_eq!(upstreams, services);
}

#[test]
fn the_secrets_the_fleet_reads_are_kept_out_of_git() {
    let ignored = deploy(".gitignore");
    let ignored: Vec<&str> = ignored.lines().map(str::trim).collect();
    let files: Vec<String> = code(&deploy("compose.yaml"))
        .iter()
        .filter_map(|l| l.trim().strip_prefix("file: ./").map(str::to_string))
        .collect();
    assert_eq!(files.len(), 3, "{files:?}");
    for f in &files {
        assert!(
            ignored.contains(&f.as_str()),
            "{f} is not in deploy/.gitignore"
        );
    }
}
