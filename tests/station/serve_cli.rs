//! `teslacharge serve` as a process: what a newcomer and a script see. It prints one JSON
//! line with the addresses (and, on an empty database, the first operator key, shown
//! once); it answers on that address; SIGTERM stops the arm first and exits cleanly; a
//! bad configuration is one error naming its key, with nothing started.
//!
//! The API's behaviour is tested in-process (`api.rs`, `api_e2e.rs`); this file only checks the
//! binary's own duties.

use std::process::Command;
use std::time::{Duration, Instant};

use crate::common::one_station_blocking;
use crate::common::serve::{BOUND, ServeProcess, bearer, get};

/// The status of a GET, with the key when there is one.
fn status_of(url: &str, path: &str, key: Option<&str>) -> u16 {
    get(url, path, &key.map(bearer).unwrap_or_default()).status
}

fn wait_until(what: &str, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + BOUND;
    while !ok() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn serve_prints_its_addresses_and_the_first_operator_key_once_and_stops_cleanly_on_sigterm() {
    let _one = one_station_blocking();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    let mut first = ServeProcess::start(&db, &[]);
    let url = first.url().to_owned();
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    assert_eq!(first.ready["stations"], serde_json::json!(["sim-1"]));
    let key = first
        .operator_key()
        .expect("a key on an empty database")
        .to_owned();

    assert_eq!(status_of(&url, "/healthz", None), 200);
    // The printed key is an operator's; without it the API says 401.
    assert_eq!(status_of(&url, "/api/v1/stations", None), 401);
    let station = get(&url, "/api/v1/stations/sim-1", &bearer(&key));
    assert_eq!(station.status, 200, "{}", station.text());
    // The simulated station connects through the real drivers and becomes ready.
    wait_until("/readyz", || status_of(&url, "/readyz", None) == 200);

    // SIGTERM: a clean exit (the supervisor stops the arm first; see the module docs).
    let pid = first.child.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let deadline = Instant::now() + BOUND;
    let status = loop {
        if let Some(status) = first.child.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "serve did not exit on SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");

    // The same database again: the key is not shown a second time, and still works.
    let second = ServeProcess::start(&db, &[]);
    assert!(second.operator_key().is_none(), "{}", second.ready);
    assert_eq!(
        status_of(second.url(), "/api/v1/stations/sim-1", Some(&key)),
        200
    );
}

#[test]
fn a_bad_configuration_is_one_error_naming_the_key_and_nothing_starts() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("station.toml");
    std::fs::write(
        &config,
        "listen = \"127.0.0.1:0\"\n[api]\nbody_limit_bytes = -1\n",
    )
    .unwrap();
    let db = dir.path().join("never.db");
    let out = Command::new(env!("CARGO_BIN_EXE_teslacharge"))
        .args(["serve", "--config"])
        .arg(&config)
        .arg("--db")
        .arg(&db)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("api.body_limit_bytes"), "{stderr}");
    assert!(
        stderr.contains("station.toml:3"),
        "names the file and line: {stderr}"
    );
    assert!(out.stdout.is_empty());
    assert!(!db.exists(), "nothing was created");
}

#[test]
fn logs_to_a_file_are_plain_text() {
    // stderr a pipe, not a terminal: no colour codes in what a log file would hold.
    let dir = tempfile::tempdir().unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_teslacharge"))
        .args(["serve", "--listen", "127.0.0.1:0", "--db"])
        .arg(dir.path().join("logs.db"))
        .env("RUST_LOG", "info")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut ready = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut ready,
    )
    .unwrap();
    assert!(ready.contains("\"url\""), "{ready}");
    let _ = child.kill();
    let out = child.wait_with_output().unwrap();
    let logs = String::from_utf8_lossy(&out.stderr);
    assert!(logs.contains("no stations configured"), "{logs}");
    assert!(
        !logs.contains('\u{1b}'),
        "ANSI escapes in a log file: {logs:?}"
    );
}
