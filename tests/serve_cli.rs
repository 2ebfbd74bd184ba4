//! `teslacharge serve` as a process: what a newcomer and a script see. It prints one JSON
//! line with the addresses (and, on an empty database, the first operator key, shown
//! once); it answers on that address; SIGTERM stops the arm first and exits cleanly; a
//! bad configuration is one error naming its key, with nothing started.
//!
//! The API's behaviour is tested in-process (`tests/api*.rs`); this file only checks the
//! binary's own duties.

use std::io::{BufRead as _, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// Every wait is bounded.
const BOUND: Duration = Duration::from_secs(60);

struct Serve {
    child: Child,
    ready: Value,
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(db: &Path, extra: &[&str]) -> Serve {
    let mut child = Command::new(env!("CARGO_BIN_EXE_teslacharge"))
        .args(["serve", "--sim", "--listen", "127.0.0.1:0", "--db"])
        .arg(db)
        .args(extra)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the binary starts");
    let stdout = child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = BufReader::new(stdout).read_line(&mut line);
        let _ = tx.send(line);
    });
    let line = rx.recv_timeout(BOUND).expect("serve prints its JSON line");
    let ready: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"));
    Serve { child, ready }
}

/// A GET over plain HTTP/1.1 on loopback: the status and the body.
fn get(url: &str, path: &str, key: Option<&str>) -> (u16, String) {
    use std::io::{Read as _, Write as _};
    let addr = url.strip_prefix("http://").expect("an http URL");
    let mut s = std::net::TcpStream::connect(addr).expect("connects");
    s.set_read_timeout(Some(BOUND)).unwrap();
    let auth = key
        .map(|k| format!("Authorization: Bearer {k}\r\n"))
        .unwrap_or_default();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Connection: close\r\n\r\n"
    )
    .unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    let status = reply
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("not HTTP: {reply:?}"));
    let body = reply
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_owned())
        .unwrap_or_default();
    (status, body)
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
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    let mut first = serve(&db, &[]);
    let url = first.ready["url"].as_str().expect("url").to_owned();
    assert!(url.starts_with("http://127.0.0.1:"), "{url}");
    assert_eq!(first.ready["stations"], serde_json::json!(["sim-1"]));
    let key = first.ready["operator_key"]
        .as_str()
        .expect("a key on an empty database")
        .to_owned();

    assert_eq!(get(&url, "/healthz", None).0, 200);
    // The printed key is an operator's; without it the API says 401.
    assert_eq!(get(&url, "/api/v1/stations", None).0, 401);
    let (status, body) = get(&url, "/api/v1/stations/sim-1", Some(&key));
    assert_eq!(status, 200, "{body}");
    // The simulated station connects through the real drivers and becomes ready.
    wait_until("/readyz", || get(&url, "/readyz", None).0 == 200);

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
    let second = serve(&db, &[]);
    assert!(
        second.ready.get("operator_key").is_none(),
        "{}",
        second.ready
    );
    let url = second.ready["url"].as_str().unwrap();
    assert_eq!(get(url, "/api/v1/stations/sim-1", Some(&key)).0, 200);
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
