//! `teslacharge serve` as a process: what a newcomer and a script see. It prints one JSON
//! line with the addresses (and, on an empty database, the first operator key, shown
//! once); it answers on that address; SIGTERM stops the arm first and exits cleanly; a
//! kill -9 loses no more telemetry than the writer's last batch; a bad configuration is
//! one error naming its key, with nothing started.
//!
//! The API's behaviour is tested in-process (`api.rs`, `api_e2e.rs`); this file only checks the
//! binary's own duties.

use std::process::Command;
use std::time::{Duration, Instant};

use crate::common::serve::{BOUND, ServeProcess, bearer, get, post_json};
use crate::common::{next_json, one_station, one_station_blocking, session_body, ws_connect};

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

/// What a kill -9 can lose of a session's telemetry: the samples since the writer's last
/// commit, at most one batch interval (100 ms) and the commit in flight. The bound
/// asserted allows a busy machine 150 ms more to schedule the writer and deliver the last
/// live sample; the session itself is found `interrupted` on the next start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_kill_9_mid_plug_in_loses_at_most_the_last_batch_of_telemetry() {
    const BATCH_INTERVAL_S: f64 = 0.1;
    const SCHEDULING_SLACK_S: f64 = 0.15;
    let _one = one_station().await;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    let serve = tokio::task::block_in_place(|| ServeProcess::start(&db, &[]));
    let url = serve.url().to_owned();
    let key = serve.operator_key().expect("a key").to_owned();
    tokio::task::block_in_place(|| {
        wait_until("/readyz", || status_of(&url, "/readyz", None) == 200);
    });

    // Every sample, live, as it is published.
    let live = format!(
        "ws://{}/api/v1/stations/sim-1/live",
        url.strip_prefix("http://").expect("http")
    );
    let (mut ws, _) = ws_connect(&live, None, Some(&format!("teslacharge.v1, bearer.{key}")))
        .await
        .expect("the live stream");
    let id = tokio::task::block_in_place(|| create_session(&url, &key));
    let id = teslacharge::store::SessionId::parse(&id).expect("a session id");

    // Half a second into plug-in, kill it without warning.
    let mut first_t_s = None;
    let last_live_t_s = loop {
        let m = next_json(&mut ws).await;
        if m["type"] != "sample" || m["phase"] != "plugging_in" {
            continue;
        }
        let t_s = m["t_s"].as_f64().expect("t_s");
        let first = *first_t_s.get_or_insert(t_s);
        if t_s - first >= 0.5 {
            break t_s;
        }
    };
    let mut serve = serve;
    serve.child.kill().expect("SIGKILL");
    let _ = serve.child.wait();
    drop(ws);

    let store = teslacharge::store::Store::open(&db)
        .await
        .expect("the file opens");
    let stored = store.telemetry(&id).await.expect("the telemetry reads");
    let last_stored_t_s = stored.last().expect("some telemetry was committed").t_s;
    let lost_s = last_live_t_s - last_stored_t_s;
    assert!(
        lost_s <= BATCH_INTERVAL_S + SCHEDULING_SLACK_S,
        "the last live sample was at {last_live_t_s} s, the last stored at {last_stored_t_s} s: {lost_s:.3} s lost"
    );
    store.close().await;

    // On the next start the session is interrupted and the station locked.
    let again = tokio::task::block_in_place(|| ServeProcess::start(&db, &[]));
    let url = again.url().to_owned();
    let session =
        tokio::task::block_in_place(|| get(&url, &format!("/api/v1/sessions/{id}"), &bearer(&key)));
    let session: serde_json::Value = serde_json::from_slice(&session.body).unwrap();
    assert_eq!(session["state"], "interrupted", "{session}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_sigterm_mid_session_the_database_already_says_interrupted() {
    let _one = one_station().await;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("station.db");
    let mut serve = tokio::task::block_in_place(|| ServeProcess::start(&db, &[]));
    let url = serve.url().to_owned();
    let key = serve.operator_key().expect("a key").to_owned();
    let id = tokio::task::block_in_place(|| {
        wait_until("/readyz", || status_of(&url, "/readyz", None) == 200);
        let id = create_session(&url, &key);
        wait_until("plugging_in", || {
            let s = get(&url, &format!("/api/v1/sessions/{id}"), &bearer(&key));
            serde_json::from_slice::<serde_json::Value>(&s.body).unwrap()["state"] == "plugging_in"
        });
        id
    });

    let pid = serve.child.id().to_string();
    assert!(
        Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap()
            .success()
    );
    let status = tokio::task::block_in_place(|| {
        let deadline = Instant::now() + BOUND;
        loop {
            if let Some(status) = serve.child.try_wait().unwrap() {
                break status;
            }
            assert!(Instant::now() < deadline, "serve did not exit on SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    assert!(status.success(), "{status:?}");

    // Read by the store alone, with no service started: the ending is already there.
    let store = teslacharge::store::Store::open(&db).await.unwrap();
    let id = teslacharge::store::SessionId::parse(&id).unwrap();
    let row = store.get_session(&id).await.unwrap().expect("the session");
    assert_eq!(
        (row.state, row.failure_reason.as_deref()),
        (
            teslacharge::store::SessionState::Interrupted,
            Some("service_stopped")
        ),
        "{row:?}"
    );
    assert_eq!(store.station_lock("sim-1").await.unwrap(), Some(id));
    store.close().await;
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

/// `POST /api/v1/sessions` of the simulated bay's session to the served `url`, which
/// must be created (201): its id.
fn create_session(url: &str, key: &str) -> String {
    let created = post_json(
        url,
        "/api/v1/sessions",
        &bearer(key),
        &session_body("sim-1"),
    );
    assert_eq!(created.status, 201, "{}", created.text());
    let created: serde_json::Value = serde_json::from_slice(&created.body).unwrap();
    created["id"].as_str().expect("an id").to_owned()
}
