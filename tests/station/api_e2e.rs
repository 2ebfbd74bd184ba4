//! Sessions that move, through the HTTP API and the real station task over a simulated
//! station (the real drivers on loopback): a full charge to `completed` with its
//! telemetry and live samples over a WebSocket on a real port; stop while charging, a
//! queue that fills up and the stops of queued sessions; an e-stop that locks the
//! station until an operator acknowledges it; and a restart mid-session that leaves the
//! session `interrupted` and the station locked. And schemathesis, every check on, over
//! the OpenAPI document the server serves.
//!
//! The simulated physics runs at the wall clock's pace, so these take seconds each and
//! run one at a time (`common::one_station`).

use std::time::Duration;

use axum::http::{Method, StatusCode};
use futures_util::StreamExt as _;
use serde_json::{Value, json};
use teslacharge::api::{self, ApiOptions};
use teslacharge::stats::plateau_median;
use teslacharge::store::SessionState;

use crate::common::*;

/// The longest a session may take to reach a state (its physics runs in real time).
const SESSION_WAIT: Duration = Duration::from_secs(90);

/// Whether a session in the API's state `name` can go nowhere else.
fn ended(name: &str) -> bool {
    name.parse::<SessionState>()
        .is_ok_and(SessionState::is_terminal)
}

impl TestApp {
    async fn session(&self, id: &str) -> Value {
        let r = self
            .call(
                Method::GET,
                &format!("/api/v1/sessions/{id}"),
                Some(&self.operator),
                None,
            )
            .await;
        assert_eq!(r.status, StatusCode::OK);
        r.json()
    }

    async fn wait_for_state(&self, id: &str, wanted: &[&str]) -> Value {
        let deadline = tokio::time::Instant::now() + SESSION_WAIT;
        loop {
            let s = self.session(id).await;
            let state = s["state"].as_str().expect("state").to_owned();
            if wanted.contains(&state.as_str()) {
                return s;
            }
            if ended(&state) {
                let why = why_it_ended(&self.service, &s).await;
                panic!("session {id} ended {why}, waiting for {wanted:?}: {s}");
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "session {id} still {state}, waiting for {wanted:?}: {s}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// A session on the simulated bay: `long` a compact car at 20 % that charges until
    /// stopped, else the demonstration pack to 1 Wh (a third of a second at 11 kW).
    async fn post_session(&self, key: &str, long: bool) -> Value {
        let mut body = session_body("sim-1");
        body["socket_pose"] = serde_json::to_value(api::dto::simulated_bay_pose()).expect("pose");
        if long {
            body["scenario"] = json!({"car": {"profile": "compact", "soc_pct": 20}});
        } else {
            body["target"] = json!({"energy_wh": 1});
        }
        let r = self
            .call(Method::POST, "/api/v1/sessions", Some(key), Some(body))
            .await;
        assert_eq!(
            r.status,
            StatusCode::CREATED,
            "{}",
            String::from_utf8_lossy(&r.body)
        );
        r.json()
    }
}

/// The session's state transitions (not the pilot's changes while charging).
fn states(session: &Value) -> Vec<String> {
    session["history"]
        .as_array()
        .expect("history")
        .iter()
        .filter(|e| e.get("cp_state").is_none())
        .map(|e| e["to"].as_str().expect("to").to_owned())
        .collect()
}

/// The control pilot's changes while charging, as the history records them.
fn pilot(session: &Value) -> Vec<String> {
    session["history"]
        .as_array()
        .expect("history")
        .iter()
        .filter_map(|e| e["cp_state"].as_str().map(str::to_owned))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_charge_through_rest_completes_with_telemetry_and_live_samples() {
    let app = spawn_app().await;
    let (addr, stop_tx, server) = serve(&app).await;
    // Follow the station before the session exists, at 50 Hz.
    let url = format!("ws://{addr}/api/v1/stations/sim-1/live?hz=50");
    let (mut ws, _) = ws_connect(&url, Some(&app.app1), None)
        .await
        .expect("upgrade");
    assert_eq!(next_json(&mut ws).await["snapshot"], true);

    let created = app.post_session(&app.app1, false).await;
    let id = created["id"].as_str().expect("id").to_owned();

    // Read the stream until the session completes (or fails: then the test says why).
    let (mut samples, mut seen_states, mut first_t, mut last_t) = (0_u32, Vec::new(), None, 0.0);
    let mut joined_mid_session = None;
    let mut a_live_sample = None;
    let mut live_charging = Vec::new();
    let deadline = tokio::time::Instant::now() + SESSION_WAIT;
    loop {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no end of session on the stream"
        );
        let m = next_json(&mut ws).await;
        match m["type"].as_str() {
            Some("sample") if m["session_id"] == id.as_str() => {
                samples += 1;
                let t = m["t_s"].as_f64().expect("t_s");
                if m["phase"] == "plugging_in" {
                    first_t.get_or_insert(t);
                    last_t = t;
                }
                assert_eq!(m["force_n"].as_array().expect("force").len(), 3);
                if m["phase"] == "plugging_in" {
                    a_live_sample = Some(m.clone());
                }
                // A second client of the same app joins mid-session: its first message
                // names the session.
                if joined_mid_session.is_none() && m["phase"] == "plugging_in" {
                    let offer = format!("teslacharge.v1, bearer.{}", app.app1);
                    let (mut late, _) =
                        ws_connect(&url, None, Some(&offer)).await.expect("upgrade");
                    joined_mid_session = Some(next_json(&mut late).await);
                }
            }
            Some("state") if m["session_id"] == id.as_str() => {
                let to = m["to"].as_str().expect("to").to_owned();
                let end = matches!(to.as_str(), "completed" | "failed" | "aborted");
                seen_states.push(to);
                if end {
                    break;
                }
            }
            Some("charging") if m["session_id"] == id.as_str() => live_charging.push(m),
            _ => {}
        }
    }
    let session = app.session(&id).await;
    assert_eq!(session["state"], "completed", "{session}");
    // Seated → B → C → energy → the target → the contactor open → plug-out: the pilot's
    // changes in the history, the charge in the result, the polls live and stored.
    assert_eq!(pilot(&session), ["B", "C", "B"], "{session}");
    let charging = &session["result"]["charging"];
    assert_eq!(charging["ended"], "target_reached", "{charging}");
    assert_eq!(charging["target"], json!({"energy_wh": 1.0}), "{charging}");
    let energy = charging["energy_wh"].as_u64().expect("energy");
    assert!((1..=3).contains(&energy), "{charging}");
    assert!(
        live_charging
            .iter()
            .any(|m| m["cp_state"] == "C" && m["power_w"].as_f64() > Some(1000.0)),
        "{live_charging:?}"
    );
    let stored = app
        .call(
            Method::GET,
            session["links"]["charging"].as_str().expect("link"),
            Some(&app.app1),
            None,
        )
        .await
        .json();
    let polls = stored["samples"].as_array().expect("samples");
    assert_eq!(
        polls.len(),
        live_charging.len(),
        "every poll stored and streamed"
    );
    let last_energy = polls
        .iter()
        .filter_map(|p| p["energy_wh"].as_u64())
        .max()
        .expect("metered polls");
    assert!(last_energy >= 1 && last_energy <= energy, "{stored}");
    assert_eq!(
        states(&session),
        [
            "queued",
            "preparing",
            "approaching",
            "plugging_in",
            "charging",
            "plugging_out",
            "retracting",
            "completed"
        ]
    );
    assert!(
        seen_states.contains(&"plugging_in".to_owned())
            && seen_states.contains(&"completed".to_owned()),
        "{seen_states:?}"
    );
    assert_eq!(session["failure"], Value::Null);
    let fz_plateau = session["result"]["plug_in"]["fz_plateau_n"]
        .as_f64()
        .expect("plateau");
    crate::common::assert_plug_in_plateau_as_simulated(fz_plateau);

    // About 50 samples per second of plug-in reached the client, not the full rate.
    let plug_in_s = last_t - first_t.expect("plug-in samples");
    assert!(samples > 10, "{samples} samples");
    assert!(
        f64::from(samples) < 60.0 * (plug_in_s + 30.0),
        "{samples} samples: not thinned to 50 Hz"
    );
    let late = joined_mid_session.expect("a client joined during plug-in");
    assert_eq!(late["type"], "state");
    assert_eq!(late["session"]["id"], id.as_str(), "{late}");
    assert_eq!(late["station"]["current"]["session_id"], id.as_str());

    // The stored telemetry's plug-in plateau is the simulator's.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{id}/telemetry?format=json"),
            Some(&app.app1),
            None,
        )
        .await
        .json();
    let fz: Vec<f64> = t["samples"]
        .as_array()
        .expect("samples")
        .iter()
        .filter(|s| s["phase"] == "plugging_in")
        .map(|s| s["force_n"][2].as_f64().expect("fz"))
        .collect();
    assert!(fz.len() > 100, "{} plug-in samples", fz.len());
    // One sample shape: a live sample is the stored one of its time, beside its session's
    // id (to the store's resolution: within 0.005 N, 0.0005 N·m, and 0.5 µs, µrad, µm,
    // µm/s or µrad/s), and both have exactly the fields of the OpenAPI schema.
    let mut live = a_live_sample.expect("a live plug-in sample");
    let live_fields = live.as_object_mut().expect("an object");
    assert_eq!(live_fields.remove("type"), Some(json!("sample")));
    assert_eq!(live_fields.remove("session_id"), Some(json!(id)));
    let live_t_s = live["t_s"].as_f64().expect("t_s");
    let stored_sample = t["samples"]
        .as_array()
        .expect("samples")
        .iter()
        .find(|s| (s["t_s"].as_f64().expect("t_s") - live_t_s).abs() <= 0.5e-6)
        .expect("the live sample's time is stored");
    assert_eq!(live["phase"], stored_sample["phase"]);
    for (field, value) in live.as_object().expect("an object") {
        let half_quantum = match field.as_str() {
            "force_n" => 0.005,
            "torque_nm" => 0.0005,
            _ => 0.5e-6,
        };
        let close = |a: &Value, b: &Value| match (a.as_f64(), b.as_f64()) {
            (Some(a), Some(b)) => (a - b).abs() <= half_quantum * (1.0 + 1e-9),
            _ => a == b,
        };
        let stored_value = &stored_sample[field];
        let same = match (value.as_array(), stored_value.as_array()) {
            (Some(a), Some(b)) => a.len() == b.len() && a.iter().zip(b).all(|(a, b)| close(a, b)),
            _ => close(value, stored_value),
        };
        assert!(same, "{field}: live {value}, stored {stored_value}");
    }
    let doc = api::ops::openapi_document();
    let mut documented: Vec<&String> =
        doc["components"]["schemas"]["TelemetrySample"]["properties"]
            .as_object()
            .expect("the schema")
            .keys()
            .collect();
    let mut served: Vec<&String> = stored_sample
        .as_object()
        .expect("an object")
        .keys()
        .collect();
    documented.sort();
    served.sort();
    assert_eq!(documented, served);
    let stored = plateau_median(&fz).expect("a plateau");
    assert!(
        (stored - fz_plateau).abs() < 0.1 * fz_plateau.abs(),
        "stored plateau {stored} N against the result's {fz_plateau} N"
    );
    let csv = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{id}/telemetry?format=csv"),
            Some(&app.app1),
            None,
        )
        .await;
    let csv = String::from_utf8(csv.body).expect("utf-8");
    assert!(csv.lines().filter(|l| l.contains(",plugging_in,")).count() == fz.len());

    // The metrics saw the cycles and the completed session.
    let m =
        String::from_utf8(app.call(Method::GET, "/metrics", None, None).await.body).expect("utf-8");
    assert!(
        m.contains("teslacharge_sessions{state=\"completed\"} 1"),
        "{m}"
    );
    let cycles = m
        .lines()
        .find(|l| l.starts_with("teslacharge_control_cycles_total{station=\"sim-1\"}"))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse::<f64>().ok())
        .expect("cycles");
    assert!(cycles > 100.0, "{cycles}");
    assert!(m.contains("teslacharge_telemetry_samples_written_total"));

    let _ = stop_tx.send(());
    drop(ws);
    tokio::time::timeout(WAIT, server)
        .await
        .expect("server stops")
        .expect("join")
        .expect("serve");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_while_charging_and_a_full_queue_over_rest() {
    // Logs captured, so that an internal error's cause can be shown with its request id.
    let _ = captured_logs();
    let app = spawn_app().await;
    let first = app.post_session(&app.app1, true).await;
    let first_id = first["id"].as_str().expect("id").to_owned();
    app.wait_for_state(&first_id, &["charging"]).await;

    // The queue holds 4: four more wait, the fifth is refused and nothing is stored.
    let mut queued = Vec::new();
    for _ in 0..4 {
        let s = app.post_session(&app.app2, false).await;
        assert_eq!(s["state"], "queued");
        queued.push(s["id"].as_str().expect("id").to_owned());
    }
    let station = app
        .call(Method::GET, "/api/v1/stations/sim-1", Some(&app.app1), None)
        .await
        .json();
    assert_eq!(station["status"]["queued"], 4, "{station}");
    assert_eq!(
        station["status"]["current"]["session_id"],
        first_id.as_str()
    );
    let before = app
        .call(
            Method::GET,
            "/api/v1/sessions?limit=500",
            Some(&app.operator),
            None,
        )
        .await
        .json();
    let p = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&app.app2),
            Some(session_body("sim-1")),
        )
        .await
        .problem(409, "queue-full");
    assert_eq!(p["station_id"], "sim-1");
    let after = app
        .call(
            Method::GET,
            "/api/v1/sessions?limit=500",
            Some(&app.operator),
            None,
        )
        .await
        .json();
    assert_eq!(
        before["sessions"].as_array().map(Vec::len),
        after["sessions"].as_array().map(Vec::len)
    );

    // An app cannot stop another app's session; queued ones end at once.
    app.call(
        Method::POST,
        &format!("/api/v1/sessions/{first_id}/stop"),
        Some(&app.app2),
        None,
    )
    .await
    .problem(404, "not-found");
    for id in &queued {
        let r = app
            .call(
                Method::POST,
                &format!("/api/v1/sessions/{id}/stop"),
                Some(&app.app2),
                None,
            )
            .await;
        let request = r
            .headers
            .get("x-request-id")
            .and_then(|v| v.to_str().ok())
            .unwrap_or_default();
        assert_eq!(
            r.status,
            StatusCode::ACCEPTED,
            "{}; logged: {:#?}",
            String::from_utf8_lossy(&r.body),
            if request.is_empty() {
                Vec::new()
            } else {
                log_lines_with(request)
            }
        );
        assert_eq!(r.json()["outcome"], "aborted_while_queued");
        assert_eq!(app.session(id).await["state"], "aborted");
    }
    // The running one plugs out and ends aborted.
    let r = app
        .call(
            Method::POST,
            &format!("/api/v1/sessions/{first_id}/stop"),
            Some(&app.app1),
            None,
        )
        .await;
    assert_eq!(r.status, StatusCode::ACCEPTED);
    assert_eq!(
        r.json(),
        json!({"session_id": first_id, "outcome": "stopping"})
    );
    let s = app
        .wait_for_state(&first_id, &["aborted", "failed", "completed"])
        .await;
    assert_eq!(s["state"], "aborted", "{s}");
    let h = states(&s);
    assert!(
        h.contains(&"plugging_out".to_owned()) && h.contains(&"retracting".to_owned()),
        "{h:?}"
    );
    assert!(s["failure"]["reason"].is_string(), "{s}");
    // Stopping it again is a conflict.
    app.call(
        Method::POST,
        &format!("/api/v1/sessions/{first_id}/stop"),
        Some(&app.app1),
        None,
    )
    .await
    .problem(409, "session-not-active");
    // The queued ones never moved.
    for id in &queued {
        assert_eq!(states(&app.session(id).await), ["queued", "aborted"]);
    }
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_by_an_app_aborts_and_locks_until_an_operator_acknowledges() {
    let app = spawn_app().await;
    let s = app.post_session(&app.app1, true).await;
    let id = s["id"].as_str().expect("id").to_owned();
    app.wait_for_state(&id, &["plugging_in"]).await;
    // Any key may e-stop, even an app that does not own the session.
    let r = app
        .call(
            Method::POST,
            "/api/v1/stations/sim-1/estop",
            Some(&app.app2),
            None,
        )
        .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    let outcome = r.json();
    assert_eq!(outcome["aborted_session"], id.as_str(), "{outcome}");
    let s = app.session(&id).await;
    assert_eq!(s["state"], "aborted");
    assert_eq!(s["failure"]["reason"], "emergency_stop");
    let station = app
        .call(Method::GET, "/api/v1/stations/sim-1", Some(&app.app1), None)
        .await
        .json();
    assert_eq!(station["status"]["locked_by"], id.as_str());
    let p = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&app.app1),
            Some(session_body("sim-1")),
        )
        .await
        .problem(409, "station-locked");
    assert_eq!(p["session_id"], id.as_str());
    // Only an operator unlocks it.
    app.call(
        Method::POST,
        "/api/v1/stations/sim-1/ack",
        Some(&app.app1),
        None,
    )
    .await
    .problem(403, "forbidden");
    let r = app
        .call(
            Method::POST,
            "/api/v1/stations/sim-1/ack",
            Some(&app.operator),
            None,
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(
        r.json(),
        json!({"station_id": "sim-1", "unlocked_session": id})
    );
    let next = app.post_session(&app.app1, false).await;
    assert_eq!(next["state"], "queued");
    app.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_mid_session_interrupts_it_and_locks_the_station() {
    let first = spawn_app().await;
    let dir = std::sync::Arc::clone(&first.dir);
    let s = first.post_session(&first.app1, true).await;
    let id = s["id"].as_str().expect("id").to_owned();
    first.wait_for_state(&id, &["charging"]).await;
    // The service stops: the arm is brought to a safe stop, and the session's ending is
    // written before it exits: interrupted, the station locked (the plug is in the car).
    first.shutdown().await;

    // So the next start finds nothing left active, and the station still locked.
    let second = spawn_app_in(dir, &ApiOptions::default(), async |_| {}).await;
    let locks = second.service.interrupted();
    assert!(locks.is_empty(), "{locks:?}");
    let s = second.session(&id).await;
    assert_eq!(s["state"], "interrupted", "{s}");
    assert_eq!(s["failure"]["reason"], "service_stopped");
    let station = second.station(&second.operator, "sim-1").await;
    assert_eq!(station["status"]["locked"], true);
    assert_eq!(station["status"]["locked_by"], id.as_str());
    // This start's app keys are new: to them the session is another app's, and they see
    // only that the station is locked.
    let station = second.station(&second.app1, "sim-1").await;
    assert_eq!(station["status"]["locked"], true);
    assert_eq!(station["status"]["locked_by"], Value::Null);
    second
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&second.app1),
            Some(session_body("sim-1")),
        )
        .await
        .problem(409, "station-locked");
    let r = second
        .call(
            Method::POST,
            "/api/v1/stations/sim-1/ack",
            Some(&second.operator),
            None,
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.json()["unlocked_session"], id.as_str());
    let next = second.post_session(&second.app1, false).await;
    assert_eq!(next["state"], "queued");
    second.shutdown().await;
}

/// The app's router served on 127.0.0.1 port 0: its address, a sender that shuts it
/// down (closing the live streams), and the server's task.
async fn serve(
    app: &TestApp,
) -> (
    std::net::SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<std::io::Result<()>>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    let closing = app.state.closing();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(api::serve(listener, app.router.clone(), async move {
        let _ = stop_rx.await;
        closing.cancel();
    }));
    (addr, stop_tx, server)
}

/// Every text frame that arrives until none has come for `quiet`.
async fn drain(ws: &mut Ws) -> Vec<String> {
    let quiet = Duration::from_millis(500);
    let mut texts = Vec::new();
    while let Ok(Some(Ok(message))) = tokio::time::timeout(quiet, ws.next()).await {
        if let tokio_tungstenite::tungstenite::Message::Text(text) = message {
            texts.push(text.to_string());
        }
    }
    texts
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

#[tokio::test]
async fn the_live_stream_does_not_leak_other_apps_sessions() {
    let app = spawn_app().await;
    let (addr, _stop, _server) = serve(&app).await;
    let url = format!("ws://{addr}/api/v1/stations/sim-1/live");
    // App B and an operator follow the station from before the session exists.
    let (mut b, _) = ws_connect(&url, Some(&app.app2), None).await.expect("B");
    let (mut operator, _) = ws_connect(&url, Some(&app.operator), None)
        .await
        .expect("operator");
    assert_eq!(next_json(&mut b).await["snapshot"], true);
    assert_eq!(next_json(&mut operator).await["snapshot"], true);

    // App A's session, with a vehicle id that must not reach B.
    let mut body = session_body("sim-1");
    body["vehicle_id"] = json!("SECRET-VIN-OF-A");
    body["socket_pose"] = serde_json::to_value(api::dto::simulated_bay_pose()).expect("pose");
    body["target"] = json!({"energy_wh": 1});
    let r = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&app.app1),
            Some(body),
        )
        .await;
    assert_eq!(r.status, StatusCode::CREATED);
    let id = r.json()["id"].as_str().expect("id").to_owned();

    // The operator sees its samples; mid-plug-in, B looks at the station and joins late.
    let (mut operator_samples, mut late_b, mut station_for_b, mut station_for_a) =
        (0_u32, None, None, None);
    let deadline = tokio::time::Instant::now() + SESSION_WAIT;
    loop {
        assert!(tokio::time::Instant::now() < deadline, "no end of session");
        let m = next_json(&mut operator).await;
        if m["type"] == "sample" && m["session_id"] == id.as_str() {
            operator_samples += 1;
            if late_b.is_none() && m["phase"] == "plugging_in" {
                let (mut late, _) = ws_connect(&url, Some(&app.app2), None)
                    .await
                    .expect("late B");
                late_b = Some(next_json(&mut late).await);
                station_for_b = Some(app.station(&app.app2, "sim-1").await);
                station_for_a = Some(app.station(&app.app1, "sim-1").await);
            }
        }
        if m["type"] == "state" && m["session_id"] == id.as_str() {
            if m["to"] == "completed" {
                break;
            }
            if m["to"].as_str().is_some_and(ended) {
                let s = app.session(&id).await;
                let why = why_it_ended(&app.service, &s).await;
                panic!("session {id} ended {why}: {s}");
            }
        }
    }
    assert!(
        operator_samples > 100,
        "{operator_samples} samples for the operator"
    );

    // B, joining mid-session, learns only that the station is busy.
    let late = late_b.expect("B joined during plug-in");
    assert_eq!(late["session"], Value::Null, "{late}");
    assert_eq!(
        late["station"]["current"]["session_id"],
        Value::Null,
        "{late}"
    );
    assert_eq!(late["station"]["current"]["state"], "plugging_in", "{late}");
    let for_b = station_for_b.expect("B's view");
    assert_eq!(
        for_b["status"]["current"]["session_id"],
        Value::Null,
        "{for_b}"
    );
    let for_a = station_for_a.expect("A's view");
    assert_eq!(
        for_a["status"]["current"]["session_id"],
        id.as_str(),
        "{for_a}"
    );

    // And B's stream never carried a byte of A's session.
    let seen_by_b = drain(&mut b).await;
    assert!(!seen_by_b.is_empty(), "B was told of the station's changes");
    for text in &seen_by_b {
        assert!(
            !text.contains(&id) && !text.contains("SECRET-VIN-OF-A"),
            "B saw A's session: {text}"
        );
    }
}

#[tokio::test]
async fn a_live_client_that_stops_reading_is_dropped_within_seconds() {
    use teslacharge::api::live::{PING_INTERVAL, PONG_TIMEOUT, SEND_TIMEOUT};
    let app = spawn_app().await;
    let (addr, _stop, _server) = serve(&app).await;
    let url = format!("ws://{addr}/api/v1/stations/sim-1/live");
    // One client reads everything (and so answers every ping); the other never reads
    // after the handshake, as a frozen browser tab or a dead link.
    let (mut reading, _) = ws_connect(&url, Some(&app.app1), None)
        .await
        .expect("reader");
    let reader = tokio::spawn(async move {
        let mut frames = 0_u32;
        while let Some(Ok(_)) = reading.next().await {
            frames += 1;
        }
        frames
    });
    let (silent, _) = ws_connect(&url, Some(&app.app2), None)
        .await
        .expect("silent");
    let connected = tokio::time::Instant::now();
    while app.state.ws_clients() < 2 {
        assert!(connected.elapsed() < Duration::from_secs(5), "both connect");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let bound = PING_INTERVAL + PONG_TIMEOUT + SEND_TIMEOUT + Duration::from_secs(2);
    while app.state.ws_clients() > 1 {
        assert!(
            connected.elapsed() < bound,
            "the silent client is still connected after {:?}",
            connected.elapsed()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let dropped_after = connected.elapsed();
    assert!(
        dropped_after >= PONG_TIMEOUT,
        "dropped by the heartbeat: {dropped_after:?}"
    );
    // The reading client stays.
    tokio::time::sleep(PONG_TIMEOUT).await;
    assert_eq!(app.state.ws_clients(), 1, "the reading client is kept");
    assert!(!reader.is_finished(), "the reader's stream is open");
    drop(silent);
}

#[tokio::test]
async fn a_connection_that_never_finishes_its_headers_is_closed_on_time() {
    use teslacharge::api::HEADER_READ_TIMEOUT;
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let app = spawn_app().await;
    let (addr, _stop, _server) = serve(&app).await;
    // Half a request (slowloris): a request line and one header, never the blank line.
    let mut slow = tokio::net::TcpStream::connect(addr)
        .await
        .expect("connects");
    slow.write_all(b"GET /api/v1/stations HTTP/1.1\r\nHost: x\r\n")
        .await
        .expect("writes");
    let sent = tokio::time::Instant::now();
    let mut buf = [0_u8; 1024];
    let closed = tokio::time::timeout(HEADER_READ_TIMEOUT + Duration::from_secs(5), async {
        loop {
            match slow.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
        }
    })
    .await;
    assert!(closed.is_ok(), "still open after {:?}", sent.elapsed());
    assert!(
        sent.elapsed() >= HEADER_READ_TIMEOUT - Duration::from_secs(1),
        "closed by the header timeout, not at once: {:?}",
        sent.elapsed()
    );
    // A whole request on a new connection is still served.
    let mut ok = tokio::net::TcpStream::connect(addr)
        .await
        .expect("connects");
    ok.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .expect("writes");
    let mut reply = Vec::new();
    ok.read_to_end(&mut reply).await.expect("reads");
    assert!(
        reply.starts_with(b"HTTP/1.1 200"),
        "{}",
        String::from_utf8_lossy(&reply)
    );
}

/// schemathesis (pinned in `tests/interop/requirements.txt`) generates requests from the
/// document the server serves — valid ones, and ones that break it — with every check on
/// (status codes, content types, response schemas, valid data accepted, invalid data
/// rejected, auth ignored, …), a fixed seed and a minute's budget, against the service
/// with its simulated station. The few rules a schema cannot state are listed, with
/// why, in `tests/interop/schemathesis.toml`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_nothing_the_openapi_document_does_not_say() {
    // schemathesis keeps a core busy: the machine to itself, as the dashboard's tests.
    let _machine = one_station().await;
    let app = spawn_app().await;
    let (addr, _stop, _server) = serve(&app).await;
    let python = python_with_requirements();
    let interop = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop");
    let work = tempfile::tempdir().expect("temp dir");
    let base = format!("http://{addr}");
    let out = tokio::process::Command::new(&python)
        .current_dir(work.path())
        .args([
            "-c",
            "import sys; from schemathesis.cli import schemathesis; \
             sys.argv[0] = 'schemathesis'; schemathesis()",
            "--config-file",
        ])
        .arg(interop.join("schemathesis.toml"))
        .args([
            "run",
            &format!("{base}/api/v1/openapi.json"),
            "--url",
            &base,
        ])
        .args([
            "--checks",
            "all",
            "--seed",
            "1",
            "--max-time",
            "60",
            "--workers",
            "1",
        ])
        .args(["--generation-database", "none", "--no-color", "--header"])
        .arg(format!("Authorization: Bearer {}", app.operator))
        .output()
        .await
        .expect("schemathesis runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report = format!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "schemathesis failed:\n{report}");
    // It ran: every operation of the document but the WebSocket one, and many cases.
    assert!(stdout.contains("Tested: 16"), "{report}");
    let generated: u64 = stdout
        .lines()
        .find_map(|l| l.trim().split_once(" generated, ")?.0.parse().ok())
        .unwrap_or(0);
    assert!(generated >= 1000, "only {generated} cases:\n{report}");
}
