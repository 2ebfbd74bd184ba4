//! The HTTP/WebSocket API (`teslacharge::api`), driven without a port through
//! `tower::ServiceExt::oneshot`, and once over a real port on 127.0.0.1:0: the auth
//! matrix, bad input (always a 4xx problem, never a 5xx), the OpenAPI document,
//! `/metrics`, the probes, parameter sets and calibrations, telemetry, the WebSocket's
//! authentication and first message.
//!
//! The stations are `sim-1` (simulated, `StationConfig::simulated`) and `real-1` (a
//! real backend pointed at a closed port on 127.0.0.1, which never becomes healthy).
//! These tests need no session to progress: a session is created and then looked at,
//! stopped or refused, whatever the station task does with it.

use std::time::Duration;

use axum::body::Body;
use axum::http::{Method, Request, StatusCode, header};
use futures_util::{SinkExt as _, StreamExt as _};
use serde_json::{Value, json};
use teslacharge::api::{self, ApiOptions};
use teslacharge::store::{NewSession, SessionSample, SessionState, Store, TelemetrySample};
use tokio_tungstenite::tungstenite;
use tower::ServiceExt as _;

use crate::common::*;

#[tokio::test]
async fn create_answers_201_with_location_history_and_links() {
    let app = spawn_app().await;
    let r = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&app.app1),
            Some(json!({
                "station_id": "sim-1",
                "vehicle_id": "WVW-1",
                "socket_pose": {"position_m": [0.8, 0.0, 0.6], "rpy_rad": [0.1, 0.0, 0.0]},
                "scenario": {"angle_x_deg": 2.0, "car": {"profile": "city", "soc_pct": 30}},
                "target": {"energy_wh": 500}
            })),
        )
        .await;
    assert_eq!(r.status, StatusCode::CREATED);
    let s = r.json();
    let id = s["id"].as_str().expect("id");
    assert_eq!(
        r.headers[header::LOCATION],
        format!("/api/v1/sessions/{id}")
    );
    assert!(r.headers.contains_key("x-request-id"));
    assert_eq!(s["state"], "queued");
    assert_eq!(s["station_id"], "sim-1");
    assert!(s["created_at"].as_str().expect("rfc 3339").ends_with('Z'));
    assert!(s["created_at_ms"].is_i64());
    assert_eq!(s["history"][0]["to"], "queued");
    assert_eq!(s["links"]["live"], "/api/v1/stations/sim-1/live");
    assert_eq!(s["links"]["stop"], format!("/api/v1/sessions/{id}/stop"));
    // The scenario is stored with every default filled in.
    assert_eq!(
        s["scenario"],
        json!({"angle_x_deg": 2.0, "angle_y_deg": 4.0, "yaw_deg": 0.0, "offset_mm": [0.0, 0.0], "seed": 1,
            "car": {"battery_kwh": 22.0, "soc_pct": 30.0, "max_power_kw": 3.7, "phases": 1, "taper_from_soc_pct": 85.0}})
    );
    assert_eq!(s["target"], json!({"energy_wh": 500.0}));
    assert_eq!(s["socket_pose"]["rpy_rad"], json!([0.1, 0.0, 0.0]));
    // The owner is the app's key: it is in the app's list.
    let list = app
        .call(Method::GET, "/api/v1/sessions", Some(&app.app1), None)
        .await
        .json();
    assert_eq!(list["sessions"][0]["id"], id);
    assert!(list["sessions"][0].get("history").is_none());
    app.shutdown().await;
}

/// Every route × no key, a refused key, an app, another app, an operator.
#[tokio::test]
async fn auth_matrix() {
    let app = spawn_app().await;
    let session = app.create_session(&app.app1, "sim-1").await;
    let id = session["id"].as_str().expect("id").to_owned();
    let bad_key = format!("tck_{}", "0".repeat(64));

    let params_put = json!({"id": 999_999});
    let calibration = json!({"name": "c", "table1_csv": include_str!("../data/table1_paper.csv")});
    // (method, uri, body, needs operator, is one of app1's sessions)
    let routes: Vec<(Method, String, Option<Value>, bool, bool)> = vec![
        (
            Method::POST,
            "/api/v1/sessions".into(),
            Some(session_body("sim-1")),
            false,
            false,
        ),
        (Method::GET, "/api/v1/sessions".into(), None, false, false),
        (
            Method::GET,
            format!("/api/v1/sessions/{id}"),
            None,
            false,
            true,
        ),
        (
            Method::POST,
            format!("/api/v1/sessions/{id}/stop"),
            None,
            false,
            true,
        ),
        (
            Method::GET,
            format!("/api/v1/sessions/{id}/telemetry?format=csv"),
            None,
            false,
            true,
        ),
        (
            Method::GET,
            format!("/api/v1/sessions/{id}/telemetry?format=json"),
            None,
            false,
            true,
        ),
        (Method::GET, "/api/v1/stations".into(), None, false, false),
        (
            Method::GET,
            "/api/v1/stations/sim-1".into(),
            None,
            false,
            false,
        ),
        (
            Method::POST,
            "/api/v1/stations/sim-1/estop".into(),
            None,
            false,
            false,
        ),
        (
            Method::POST,
            "/api/v1/stations/sim-1/ack".into(),
            None,
            true,
            false,
        ),
        (
            Method::GET,
            "/api/v1/stations/sim-1/live".into(),
            None,
            false,
            false,
        ),
        (
            Method::GET,
            "/api/v1/controller/params".into(),
            None,
            true,
            false,
        ),
        (
            Method::PUT,
            "/api/v1/controller/params".into(),
            Some(params_put),
            true,
            false,
        ),
        (
            Method::POST,
            "/api/v1/calibrations".into(),
            Some(calibration),
            true,
            false,
        ),
    ];
    for (method, uri, body, operator_only, own_session) in &routes {
        let what = format!("{method} {uri}");
        // No key.
        let r = app.call(method.clone(), uri, None, body.clone()).await;
        r.problem(401, "unauthorized");
        let challenge = r.headers[header::WWW_AUTHENTICATE].to_str().expect("ascii");
        assert!(challenge.starts_with("Bearer"), "{what}: {challenge}");
        // A well-formed key that is not in the store, and garbage.
        for key in [bad_key.as_str(), "not-a-key"] {
            let r = app.call(method.clone(), uri, Some(key), body.clone()).await;
            r.problem(401, "unauthorized");
            assert!(
                r.headers[header::WWW_AUTHENTICATE]
                    .to_str()
                    .expect("ascii")
                    .contains("invalid_token"),
                "{what}"
            );
        }
        // The other app: operator-only → 403; app1's session → 404 like a missing one.
        let r = app
            .call(method.clone(), uri, Some(&app.app2), body.clone())
            .await;
        if *operator_only {
            r.problem(403, "forbidden");
        } else if *own_session {
            r.problem(404, "not-found");
        } else {
            assert!(
                !matches!(r.status.as_u16(), 401 | 403 | 404) && !r.status.is_server_error(),
                "{what} as another app: {}",
                r.status
            );
        }
        // The owner app.
        let r = app
            .call(method.clone(), uri, Some(&app.app1), body.clone())
            .await;
        if *operator_only {
            r.problem(403, "forbidden");
        } else {
            assert!(
                !matches!(r.status.as_u16(), 401 | 403 | 404) && !r.status.is_server_error(),
                "{what} as its app: {} {}",
                r.status,
                String::from_utf8_lossy(&r.body)
            );
        }
        // The operator may do everything (a 404 for the unknown parameter set id, a 400
        // for a live stream that is not a WebSocket upgrade).
        let r = app
            .call(method.clone(), uri, Some(&app.operator), body.clone())
            .await;
        assert!(
            !matches!(r.status.as_u16(), 401 | 403) && !r.status.is_server_error(),
            "{what} as operator: {} {}",
            r.status,
            String::from_utf8_lossy(&r.body)
        );
    }

    // An app's list holds only its own sessions; an operator's holds all.
    let other = app.create_session(&app.app2, "sim-1").await;
    let ids = |list: Value| -> Vec<String> {
        list["sessions"]
            .as_array()
            .expect("array")
            .iter()
            .map(|s| s["id"].as_str().expect("id").to_owned())
            .collect()
    };
    let mine = ids(app
        .call(Method::GET, "/api/v1/sessions", Some(&app.app2), None)
        .await
        .json());
    assert!(
        mine.contains(&other["id"].as_str().expect("id").to_owned()),
        "{mine:?}"
    );
    assert!(
        !mine.contains(&id),
        "another app's session listed: {mine:?}"
    );
    let theirs = ids(app
        .call(Method::GET, "/api/v1/sessions", Some(&app.app1), None)
        .await
        .json());
    assert!(
        theirs.iter().all(|s| !mine.contains(s)),
        "{theirs:?} {mine:?}"
    );
    let all = ids(app
        .call(
            Method::GET,
            "/api/v1/sessions?limit=500",
            Some(&app.operator),
            None,
        )
        .await
        .json());
    assert!(all.contains(&id) && all.len() >= 3, "{all:?}");
    // An unknown id and a malformed id answer exactly like another app's session.
    let foreign = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{id}"),
            Some(&app.app2),
            None,
        )
        .await;
    let missing = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{}", "f".repeat(32)),
            Some(&app.app2),
            None,
        )
        .await;
    assert_eq!(foreign.status, missing.status);
    assert_eq!(
        foreign.json()["title"],
        missing.json()["title"],
        "no existence leak"
    );
    app.call(
        Method::GET,
        "/api/v1/sessions/NOT-AN-ID",
        Some(&app.operator),
        None,
    )
    .await
    .problem(404, "not-found");
    app.shutdown().await;
}

/// Issue 18 #6: a socket the arm cannot reach got 201, then the arm drove towards it
/// for 20 s until `move_timeout`. Now the inverse kinematics of the station's arm
/// refuses it with a 422 naming `socket_pose`, and nothing is stored or moves; the
/// bay's own pose, and one a little off it, are still taken.
#[tokio::test]
async fn a_socket_out_of_the_arm_s_reach_is_a_422_and_nothing_moves() {
    use std::f64::consts::FRAC_PI_2;
    let app = spawn_app().await;
    let facing_the_robot = [FRAC_PI_2, 0.0, FRAC_PI_2];
    for (position_m, rpy_rad) in [
        ([4.9, 4.9, 4.9], facing_the_robot),
        ([2.5, 0.0, 0.6], facing_the_robot),
        ([0.8, 0.0, -2.0], facing_the_robot),
    ] {
        let mut body = session_body("sim-1");
        body["socket_pose"] = json!({"position_m": position_m, "rpy_rad": rpy_rad});
        let p = app
            .call(
                Method::POST,
                "/api/v1/sessions",
                Some(&app.app1),
                Some(body),
            )
            .await
            .problem(422, "invalid-value");
        assert_eq!(p["field"], "socket_pose", "{p}");
        assert!(
            p["detail"]
                .as_str()
                .is_some_and(|d| d.contains("out of the arm's reach")),
            "{p}"
        );
    }
    let list = app
        .call(Method::GET, "/api/v1/sessions", Some(&app.operator), None)
        .await
        .json();
    assert_eq!(list["sessions"], json!([]), "nothing stored: {list}");
    let station = app.station(&app.operator, "sim-1").await;
    assert_eq!(station["status"]["current"], Value::Null, "{station}");
    // Within reach: the bay's pose and 5 cm beside it (a `real-1` station, so that
    // nothing runs; the check is the same arm's).
    for position_m in [[0.8, 0.0, 0.6], [0.8, 0.05, 0.65]] {
        let mut body = session_body("real-1");
        body["socket_pose"] = json!({"position_m": position_m, "rpy_rad": facing_the_robot});
        app.create_session_with(&app.app1, body).await;
    }
    app.shutdown().await;
}

#[tokio::test]
async fn bad_input_is_a_4xx_problem_naming_the_field() {
    let opts = ApiOptions {
        body_limit_bytes: 64 * 1024,
        ..ApiOptions::default()
    };
    let app = spawn_app_with(&opts, async |_| {}).await;
    let key = app.app1.clone();
    let post = |body: &'static [u8]| {
        let app = &app;
        let key = key.clone();
        async move {
            app.raw(
                Method::POST,
                "/api/v1/sessions",
                Some(&key),
                Some(body),
                Some("application/json"),
            )
            .await
        }
    };

    // Not JSON: 400 with the line and column.
    let p = post(b"{\n  \"station_id\": \"sim-1\",\n  oops\n}")
        .await
        .problem(400, "malformed-json");
    assert_eq!(p["line"], 3, "{p}");
    assert!(p["column"].is_u64(), "{p}");
    post(b"").await.problem(400, "malformed-json");
    // A number beyond f64 is valid JSON out of range: 422, naming where it is. (JSON has
    // no NaN: that is not JSON at all.)
    let p = post(br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[1e999,0,0],"rpy_rad":[0,0,0]}}"#)
        .await
        .problem(422, "invalid-body");
    assert_eq!(p["field"], "socket_pose.position_m[0]", "{p}");
    // An array longer or shorter than its field takes: 422 naming the field, either way.
    for (position, body) in [
        ("[0.8,0,0.6,1]", &br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[0.8,0,0.6,1],"rpy_rad":[0,0,0]}}"#[..]),
        ("[0.8,0]", &br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[0.8,0],"rpy_rad":[0,0,0]}}"#[..]),
    ] {
        let p = post(body).await.problem(422, "invalid-body");
        assert!(
            p["field"]
                .as_str()
                .is_some_and(|f| f.starts_with("socket_pose.position_m")),
            "{position}: {p}"
        );
    }
    post(br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[0,0,0],"rpy_rad":[NaN,0,0]}}"#)
        .await
        .problem(400, "malformed-json");
    // Wrong types, missing and unknown fields: 422 naming the field.
    let p = post(br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[0,0,"x"],"rpy_rad":[0,0,0]}}"#)
        .await
        .problem(422, "invalid-body");
    assert_eq!(p["field"], "socket_pose.position_m[2]", "{p}");
    let p = post(br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[0,0],"rpy_rad":[0,0,0]}}"#)
        .await
        .problem(422, "invalid-body");
    assert_eq!(p["field"], "socket_pose.position_m", "{p}");
    let p = post(br#"{"station_id":"sim-1","vehicle_id":"v"}"#)
        .await
        .problem(422, "invalid-body");
    assert!(
        p["detail"]
            .as_str()
            .expect("detail")
            .contains("socket_pose"),
        "{p}"
    );
    let p = post(br#"{"station_id":"sim-1","vehicle_id":"v","socket_pose":{"position_m":[0,0,0],"rpy_rad":[0,0,0]},"colour":"red"}"#)
        .await
        .problem(422, "invalid-body");
    assert!(
        p["detail"].as_str().expect("detail").contains("colour"),
        "{p}"
    );
    let p = post(br#"{"station_id":"sim-1","vehicle_id":7,"socket_pose":{"position_m":[0,0,0],"rpy_rad":[0,0,0]}}"#)
        .await
        .problem(422, "invalid-body");
    assert_eq!(p["field"], "vehicle_id", "{p}");
    post(br#"[1, 2]"#).await.problem(422, "invalid-body");

    // Values out of bounds.
    let with = |patch: Value| {
        let mut body = session_body("sim-1");
        for (k, v) in patch.as_object().expect("object") {
            body[k] = v.clone();
        }
        body
    };
    for (patch, field) in [
        (json!({"vehicle_id": ""}), "vehicle_id"),
        (json!({"vehicle_id": "x".repeat(101)}), "vehicle_id"),
        (
            json!({"socket_pose": {"position_m": [1000.0, 0, 0], "rpy_rad": [0, 0, 0]}}),
            "socket_pose.position_m[0]",
        ),
        (
            json!({"socket_pose": {"position_m": [0, 0, 0], "rpy_rad": [0, 90.0, 0]}}),
            "socket_pose.rpy_rad[1]",
        ),
        (
            json!({"scenario": {"angle_x_deg": 15.5}}),
            "scenario.angle_x_deg",
        ),
        (json!({"scenario": {"yaw_deg": -20}}), "scenario.yaw_deg"),
        (
            json!({"scenario": {"offset_mm": [0, 10.5]}}),
            "scenario.offset_mm[1]",
        ),
        (json!({"scenario": {"car": "truck"}}), "scenario.car"),
        // Above 2^53 − 1, beyond what a browser's JSON holds exactly.
        (
            json!({"scenario": {"seed": 9_007_199_254_740_992_u64}}),
            "scenario.seed",
        ),
        (json!({"vehicle_id": " \u{3000}\u{a0}"}), "vehicle_id"),
        (
            json!({"scenario": {"car": {"profile": "van"}}}),
            "scenario.car.profile",
        ),
        (
            json!({"scenario": {"car": {"battery_kwh": 0}}}),
            "scenario.car.battery_kwh",
        ),
        (
            json!({"scenario": {"car": {"soc_pct": 101}}}),
            "scenario.car.soc_pct",
        ),
        (
            json!({"scenario": {"car": {"phases": 2}}}),
            "scenario.car.phases",
        ),
        (
            json!({"scenario": {"car": {"max_power_kw": 50}}}),
            "scenario.car.max_power_kw",
        ),
        (json!({"target": {"energy_wh": 0}}), "target.energy_wh"),
        (json!({"target": {"energy_wh": 1e9}}), "target.energy_wh"),
        (json!({"target": {"soc_pct": 120}}), "target.soc_pct"),
        (
            json!({"target": {"soc_pct": 80, "energy_wh": 100}}),
            "target",
        ),
        (json!({"target": {}}), "target"),
    ] {
        let r = app
            .call(
                Method::POST,
                "/api/v1/sessions",
                Some(&key),
                Some(with(patch.clone())),
            )
            .await;
        let p = r.problem(422, "invalid-value");
        assert_eq!(p["field"], field, "{patch}: {p}");
    }
    let p = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&key),
            Some(with(json!({"scenario": {"seed": -1}}))),
        )
        .await
        .problem(422, "invalid-body");
    assert_eq!(p["field"], "scenario.seed", "{p}");

    // Unknown station; a scenario for a real station.
    let p = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&key),
            Some(session_body("nowhere")),
        )
        .await
        .problem(404, "not-found");
    assert!(p["detail"].as_str().expect("detail").contains("nowhere"));
    let mut body = session_body("real-1");
    body["scenario"] = json!({});
    let p = app
        .call(Method::POST, "/api/v1/sessions", Some(&key), Some(body))
        .await
        .problem(422, "scenario-not-allowed");
    assert_eq!(p["field"], "scenario");
    // A state-of-charge target where the pilot carries none: refused, naming it.
    let mut body = session_body("real-1");
    body["target"] = json!({"soc_pct": 80});
    let p = app
        .call(Method::POST, "/api/v1/sessions", Some(&key), Some(body))
        .await
        .problem(422, "invalid-value");
    assert_eq!(p["field"], "target.soc_pct", "{p}");
    assert!(
        p["detail"].as_str().expect("detail").contains("energy_wh"),
        "{p}"
    );

    // Oversized (declared and streamed), no content type, a wrong one.
    let big = vec![b' '; 65 * 1024];
    app.raw(
        Method::POST,
        "/api/v1/sessions",
        Some(&key),
        Some(&big),
        Some("application/json"),
    )
    .await
    .problem(413, "payload-too-large");
    let chunks = futures_util::stream::iter(
        (0..80).map(|_| Ok::<_, std::io::Error>(bytes::Bytes::from(vec![b' '; 1024]))),
    );
    let request = Request::post("/api/v1/sessions")
        .header(header::AUTHORIZATION, format!("Bearer {key}"))
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from_stream(chunks))
        .expect("request");
    let response = app
        .router
        .clone()
        .oneshot(request)
        .await
        .expect("infallible");
    assert_eq!(response.status(), StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(
        response.headers()[header::CONTENT_TYPE],
        "application/problem+json"
    );
    app.raw(
        Method::POST,
        "/api/v1/sessions",
        Some(&key),
        Some(b"{}"),
        None,
    )
    .await
    .problem(415, "unsupported-media-type");
    app.raw(
        Method::POST,
        "/api/v1/sessions",
        Some(&key),
        Some(b"{}"),
        Some("text/plain"),
    )
    .await
    .problem(415, "unsupported-media-type");

    // Query parameters.
    let p = app
        .call(Method::GET, "/api/v1/sessions?limit=abc", Some(&key), None)
        .await
        .problem(422, "invalid-query");
    assert_eq!(p["field"], "limit");
    // A negative limit is a value out of range like limit=0.
    let p = app
        .call(Method::GET, "/api/v1/sessions?limit=-1", Some(&key), None)
        .await
        .problem(422, "invalid-query");
    assert_eq!(p["field"], "limit");
    let p = app
        .call(
            Method::GET,
            "/api/v1/sessions?state=flying",
            Some(&key),
            None,
        )
        .await
        .problem(422, "invalid-query");
    assert_eq!(p["field"], "state");
    let p = app
        .call(Method::GET, "/api/v1/sessions?limt=5", Some(&key), None)
        .await
        .problem(422, "invalid-query");
    assert!(
        p["detail"].as_str().expect("detail").contains("limt"),
        "{p}"
    );
    let p = app
        .call(Method::GET, "/api/v1/sessions?limit=0", Some(&key), None)
        .await
        .problem(422, "invalid-value");
    assert_eq!(p["field"], "limit");
    app.call(
        Method::GET,
        "/api/v1/sessions?state=queued&station_id=sim-1&limit=5&offset=1",
        Some(&key),
        None,
    )
    .await;
    let s = app.create_session(&key, "sim-1").await;
    let uri = format!(
        "/api/v1/sessions/{}/telemetry?format=xml",
        s["id"].as_str().expect("id")
    );
    app.call(Method::GET, &uri, Some(&key), None)
        .await
        .problem(422, "invalid-query");
    app.call(
        Method::GET,
        "/api/v1/stations/sim-1/live?hz=0",
        Some(&key),
        None,
    )
    .await
    .problem(422, "invalid-value");

    // Unknown routes and methods are problems too.
    app.call(Method::GET, "/api/v1/nothing", Some(&key), None)
        .await
        .problem(404, "not-found");
    let r = app
        .call(Method::DELETE, "/api/v1/sessions", Some(&key), None)
        .await;
    r.problem(405, "method-not-allowed");
    app.call(Method::GET, "/api/v1/problems/no-such-type", None, None)
        .await
        .problem(404, "not-found");
    // Not a WebSocket upgrade.
    app.call(Method::GET, "/api/v1/stations/sim-1/live", Some(&key), None)
        .await
        .problem(400, "bad-request");
    app.shutdown().await;
}

#[tokio::test]
async fn a_locked_station_refuses_before_storing() {
    let app = spawn_app_with(&ApiOptions::default(), async |store: &Store| {
        // A session that was plugging in when the service stopped.
        store.ensure_station("sim-1").await.expect("station");
        let row = store
            .create_session(&NewSession {
                station_id: "sim-1".into(),
                vehicle_id: "car".into(),
                owner_key_id: None,
                socket_pose: json!({}),
                scenario: None,
                target: None,
                id_tag: None,
            })
            .await
            .expect("session");
        for to in [
            SessionState::Preparing,
            SessionState::Approaching,
            SessionState::PluggingIn,
        ] {
            store
                .transition_session(&row.id, to, None)
                .await
                .expect("transition");
        }
    })
    .await;
    // The service's own start found it active and locked the station.
    assert_eq!(app.service.interrupted().len(), 1);
    let before = app.store.count_sessions_by_state().await.expect("count");
    let p = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&app.app1),
            Some(session_body("sim-1")),
        )
        .await
        .problem(409, "station-locked");
    assert_eq!(p["station_id"], "sim-1");
    // The locking session is not this app's: it learns that the station is locked, not
    // by which session.
    assert!(p.get("session_id").is_none(), "{p}");
    assert_eq!(
        app.store.count_sessions_by_state().await.expect("count"),
        before,
        "nothing stored"
    );
    let p = app
        .call(
            Method::POST,
            "/api/v1/sessions",
            Some(&app.operator),
            Some(session_body("sim-1")),
        )
        .await
        .problem(409, "station-locked");
    assert!(p["session_id"].is_string());
    // The interrupted session shows why.
    let id = p["session_id"].as_str().expect("id");
    let s = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{id}"),
            Some(&app.operator),
            None,
        )
        .await
        .json();
    assert_eq!(s["state"], "interrupted");
    assert_eq!(s["failure"]["reason"], "service_restarted");
    let station = app.station(&app.operator, "sim-1").await;
    assert_eq!(station["status"]["locked"], true);
    assert_eq!(station["status"]["locked_by"], id);
    let station = app.station(&app.app1, "sim-1").await;
    assert_eq!(station["status"]["locked"], true);
    assert_eq!(station["status"]["locked_by"], Value::Null);
    // Stopping a session that has ended is a conflict.
    app.call(
        Method::POST,
        &format!("/api/v1/sessions/{id}/stop"),
        Some(&app.operator),
        None,
    )
    .await
    .problem(409, "session-not-active");
    app.shutdown().await;
}

#[tokio::test]
async fn stations_show_config_status_and_the_simulated_bay() {
    let app = spawn_app().await;
    let list = app
        .call(Method::GET, "/api/v1/stations", Some(&app.app1), None)
        .await
        .json();
    let ids: Vec<&str> = list
        .as_array()
        .expect("array")
        .iter()
        .map(|s| s["id"].as_str().expect("id"))
        .collect();
    assert_eq!(ids, ["real-1", "sim-1"]);
    let sim = app
        .call(Method::GET, "/api/v1/stations/sim-1", Some(&app.app1), None)
        .await
        .json();
    assert_eq!(sim["simulated"], true);
    assert_eq!(sim["queue_capacity"], 4);
    assert_eq!(sim["limits"]["max_charge_s"], 3600.0);
    assert_eq!(sim["limits"]["plug_in_retries"], 4);
    assert!(sim["status"]["healthy"].is_boolean());
    let pose = &sim["bay"]["socket_pose"];
    let p: Vec<f64> = serde_json::from_value(pose["position_m"].clone()).expect("position");
    assert_eq!(p, [0.8, 0.0, 0.6]);
    // The bay's rpy turns back into the simulator's estimate.
    let r: Vec<f64> = serde_json::from_value(pose["rpy_rad"].clone()).expect("rpy");
    let q = nalgebra::UnitQuaternion::from_euler_angles(r[0], r[1], r[2]);
    let expected = *teslacharge::bay::estimated_socket().isometry();
    assert!(q.angle_to(&expected.rotation) < 1e-9);
    let real = app
        .call(
            Method::GET,
            "/api/v1/stations/real-1",
            Some(&app.app1),
            None,
        )
        .await
        .json();
    assert_eq!(real["simulated"], false);
    assert!(real.get("bay").is_none());
    app.call(Method::GET, "/api/v1/stations/nope", Some(&app.app1), None)
        .await
        .problem(404, "not-found");
    // E-stop: any key; ack: operators.
    let r = app
        .call(
            Method::POST,
            "/api/v1/stations/sim-1/estop",
            Some(&app.app2),
            None,
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    assert_eq!(r.json()["station_id"], "sim-1");
    app.call(
        Method::POST,
        "/api/v1/stations/sim-1/ack",
        Some(&app.app2),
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
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    app.shutdown().await;
}

#[tokio::test]
async fn telemetry_as_csv_and_json() {
    let app = spawn_app().await;
    let s = app.create_session(&app.app1, "sim-1").await;
    let id_text = s["id"].as_str().expect("id").to_owned();
    let id = teslacharge::store::SessionId::parse(&id_text).expect("id");
    let row = |t_s: f64, fz: f64| SessionSample {
        session_id: id,
        sample: TelemetrySample {
            t_s,
            phase: SessionState::PluggingIn,
            force_n: [0.5, -0.25, fz],
            torque_nm: [0.0, 0.0, 0.0],
            theta_x_rad: 0.01,
            theta_y_rad: -0.02,
            yaw_rad: 0.0,
            true_theta_x_rad: f64::NAN,
            true_theta_y_rad: f64::NAN,
            true_yaw_rad: f64::NAN,
            depth_m: 0.0123,
            twist_linear_m_s: [0.0, 0.0, 0.01],
            twist_angular_rad_s: [0.0, 0.0, f64::NAN],
        },
    };
    app.store
        .insert_telemetry(&[row(0.0, -1.0), row(0.008, -75.6)])
        .await
        .expect("insert");
    let r = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{id_text}/telemetry?format=csv"),
            Some(&app.app1),
            None,
        )
        .await;
    assert_eq!(r.status, StatusCode::OK);
    assert!(
        r.headers[header::CONTENT_TYPE]
            .to_str()
            .expect("ascii")
            .starts_with("text/csv")
    );
    assert_eq!(
        r.headers[header::CONTENT_DISPOSITION],
        format!("attachment; filename=\"session-{id_text}.csv\"")
    );
    let csv = String::from_utf8(r.body).expect("utf-8");
    let mut lines = csv.lines();
    assert!(lines.next().expect("header").starts_with(
        "t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,theta_y_deg,yaw_deg,depth_mm"
    ));
    assert!(lines.nth(1).expect("second row").contains("-75.6"));
    let j = app
        .call(
            Method::GET,
            &format!("/api/v1/sessions/{id_text}/telemetry"),
            Some(&app.app1),
            None,
        )
        .await
        .json();
    assert_eq!(j["session_id"], id_text);
    assert_eq!(j["samples"].as_array().expect("samples").len(), 2);
    let sample = &j["samples"][1];
    assert_eq!(sample["phase"], "plugging_in");
    // A station that does not know the true socket says so.
    assert!(sample["true_theta_x_rad"].is_null(), "{sample}");
    assert_eq!(sample["force_n"], json!([0.5, -0.25, -75.6]));
    assert_eq!(sample["depth_m"], 0.0123);
    assert_eq!(sample["twist_linear_m_s"], json!([0.0, 0.0, 0.01]));
    assert_eq!(sample["twist_angular_rad_s"][2], Value::Null, "NaN is null");
    // The schema in the OpenAPI document names exactly these fields.
    let doc = api::ops::openapi_document();
    let props = doc["components"]["schemas"]["TelemetrySample"]["properties"]
        .as_object()
        .expect("schema");
    let mut documented: Vec<&String> = props.keys().collect();
    let mut served: Vec<&String> = sample.as_object().expect("object").keys().collect();
    documented.sort();
    served.sort();
    assert_eq!(documented, served);
    app.shutdown().await;
}

#[tokio::test]
async fn telemetry_by_time_range_and_decimated_for_long_sessions() {
    let app = spawn_app().await;
    let s = app.create_session(&app.app1, "sim-1").await;
    let id_text = s["id"].as_str().expect("id").to_owned();
    let id = teslacharge::store::SessionId::parse(&id_text).expect("id");
    // 10 s at 500 Hz: 5,000 samples, ten chunks.
    let samples: Vec<SessionSample> = (0..5000_u32)
        .map(|i| SessionSample {
            session_id: id,
            sample: TelemetrySample {
                t_s: f64::from(i) * 2.0 / 1000.0,
                phase: SessionState::PluggingIn,
                force_n: [0.0, 0.0, -f64::from(i % 100)],
                torque_nm: [0.0; 3],
                theta_x_rad: 0.0,
                theta_y_rad: 0.0,
                yaw_rad: 0.0,
                true_theta_x_rad: f64::NAN,
                true_theta_y_rad: f64::NAN,
                true_yaw_rad: f64::NAN,
                depth_m: 0.0,
                twist_linear_m_s: [0.0; 3],
                twist_angular_rad_s: [0.0; 3],
            },
        })
        .collect();
    app.store.insert_telemetry(&samples).await.expect("insert");
    let get = |query: &str| {
        let path = format!("/api/v1/sessions/{id_text}/telemetry?{query}");
        let app = &app;
        async move { app.call(Method::GET, &path, Some(&app.app1), None).await }
    };
    let times = |j: &Value| -> Vec<f64> {
        j["samples"]
            .as_array()
            .expect("samples")
            .iter()
            .map(|s| s["t_s"].as_f64().expect("t_s"))
            .collect()
    };

    let j = get("from_s=4.5&to_s=5.5").await.json();
    let t = times(&j);
    assert_eq!((t.len(), t[0], t[t.len() - 1]), (501, 4.5, 5.5));

    let j = get("every=500").await.json();
    assert_eq!(
        times(&j),
        [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    );

    let r = get("format=csv&from_s=9.99&every=2").await;
    assert_eq!(r.status, StatusCode::OK);
    let csv = String::from_utf8(r.body).expect("utf-8");
    // 9.990, 9.994, 9.998 (of 9.990 to 9.998), after the header.
    assert_eq!(csv.lines().count(), 4, "{csv}");
    assert!(
        csv.lines().nth(3).expect("row").starts_with("9.998,"),
        "{csv}"
    );

    // Out of range or backwards: 422 naming the parameter.
    for (query, field) in [
        ("every=0", "every"),
        ("every=10001", "every"),
        ("from_s=2&to_s=1", "from_s"),
        ("to_s=inf", "to_s"),
    ] {
        let r = get(query).await;
        let p = r.problem(422, "invalid-value");
        assert_eq!(p["field"], field, "{query}: {p}");
    }
    app.shutdown().await;
}

#[tokio::test]
async fn controller_params_select_edit_and_validate() {
    let app = spawn_app().await;
    let key = Some(app.operator.as_str());
    let r = app
        .call(Method::GET, "/api/v1/controller/params", key, None)
        .await
        .json();
    assert_eq!(r["active_id"], Value::Null);
    assert_eq!(r["sets"], json!([]));
    let paper = r["paper_default"]["config"].clone();
    assert!(
        (r["paper_default"]["params"]["rot_x"]["k"]
            .as_f64()
            .expect("k")
            - 196.61)
            .abs()
            < 0.01
    );

    // An edited set is stored (provenance operator) and becomes active.
    let mut edited = paper.clone();
    edited["limits"]["max_force_n"] = json!(100.0);
    let r = app
        .call(
            Method::PUT,
            "/api/v1/controller/params",
            key,
            Some(json!({"name": "gentler", "config": edited})),
        )
        .await;
    assert_eq!(
        r.status,
        StatusCode::OK,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    let r = r.json();
    let set = &r["sets"][0];
    assert_eq!(set["provenance"], "operator");
    assert_eq!(set["active"], true);
    assert_eq!(r["active_id"], set["id"]);
    assert_eq!(set["config"]["limits"]["max_force_n"], 100.0);

    // Validated into the controller's types: the field is named.
    let mut bad = paper.clone();
    bad["params"]["z"]["k"] = json!(-5.0);
    let p = app
        .call(
            Method::PUT,
            "/api/v1/controller/params",
            key,
            Some(json!({"name": "bad", "config": bad})),
        )
        .await
        .problem(422, "invalid-body");
    assert!(
        p["field"]
            .as_str()
            .expect("field")
            .starts_with("config.params.z"),
        "{p}"
    );
    let mut bad = paper.clone();
    bad["limits"]["max_force_n"] = json!(0.0);
    let p = app
        .call(
            Method::PUT,
            "/api/v1/controller/params",
            key,
            Some(json!({"name": "bad", "config": bad})),
        )
        .await
        .problem(422, "invalid-body");
    assert_eq!(p["field"], "config.limits.max_force_n", "{p}");
    app.call(
        Method::PUT,
        "/api/v1/controller/params",
        key,
        Some(json!({"name": "x"})),
    )
    .await
    .problem(422, "invalid-value");
    app.call(
        Method::PUT,
        "/api/v1/controller/params",
        key,
        Some(json!({"id": 1, "name": "x", "config": paper})),
    )
    .await
    .problem(422, "invalid-value");
    app.call(
        Method::PUT,
        "/api/v1/controller/params",
        key,
        Some(json!({"name": " ", "config": paper})),
    )
    .await
    .problem(422, "invalid-value");
    app.call(
        Method::PUT,
        "/api/v1/controller/params",
        key,
        Some(json!({"id": 42})),
    )
    .await
    .problem(404, "not-found");
    app.shutdown().await;
}

#[tokio::test]
async fn calibrations_store_a_set_and_name_the_bad_line() {
    let app = spawn_app().await;
    let key = Some(app.operator.as_str());
    let table = include_str!("../data/table1_paper.csv");
    let r = app
        .call(
            Method::POST,
            "/api/v1/calibrations",
            key,
            Some(json!({"name": "paper again", "table1_csv": table})),
        )
        .await;
    assert_eq!(
        r.status,
        StatusCode::CREATED,
        "{}",
        String::from_utf8_lossy(&r.body)
    );
    let c = r.json();
    assert_eq!(c["parameter_set"]["provenance"], "calibration");
    assert_eq!(c["parameter_set"]["active"], false);
    for axis in ["rot_x", "rot_y", "z"] {
        for p in ["k", "d", "m"] {
            let derived = c["derived"][axis][p].as_f64().expect("derived");
            let paper = c["paper"][axis][p].as_f64().expect("paper");
            assert!((derived - paper).abs() <= 1e-9 * paper.abs(), "{axis}.{p}");
        }
    }
    assert!((c["true_settle_time_s"].as_f64().expect("t") - 0.292).abs() < 0.001);
    // Options change the design; a set may be activated at once.
    let r = app
        .call(
            Method::POST,
            "/api/v1/calibrations",
            key,
            Some(json!({"name": "slow", "table1_csv": table, "settle_time_s": 0.4, "settle_rule": "exact", "activate": true})),
        )
        .await;
    assert_eq!(r.status, StatusCode::CREATED);
    let c = r.json();
    assert_eq!(c["parameter_set"]["active"], true);
    assert!((c["true_settle_time_s"].as_f64().expect("t") - 0.4).abs() < 1e-6);

    // A bad CSV: 422 naming the input and the line.
    let broken = table.replace("27.7", "abc");
    let p = app
        .call(
            Method::POST,
            "/api/v1/calibrations",
            key,
            Some(json!({"name": "broken", "table1_csv": broken})),
        )
        .await
        .problem(422, "calibration-input");
    assert_eq!(p["field"], "table1_csv");
    assert_eq!(p["line"], 4, "{p}");
    let p = app
        .call(
            Method::POST,
            "/api/v1/calibrations",
            key,
            Some(
                json!({"name": "r", "recordings": [{"name": "p1.csv", "csv": "t_s,fx_n\n0,x\n"}]}),
            ),
        )
        .await
        .problem(422, "calibration-input");
    assert_eq!(p["field"], "recordings[0].csv", "{p}");
    let p = app
        .call(
            Method::POST,
            "/api/v1/calibrations",
            key,
            Some(json!({"name": "z", "table1_csv": table, "zeta": 0})),
        )
        .await
        .problem(422, "invalid-value");
    assert_eq!(p["field"], "zeta");
    let p = app
        .call(
            Method::POST,
            "/api/v1/calibrations",
            key,
            Some(json!({"name": "d", "table1_csv": table, "depth_mm": -1})),
        )
        .await
        .problem(422, "invalid-value");
    assert_eq!(p["field"], "depth_mm");
    app.call(
        Method::POST,
        "/api/v1/calibrations",
        key,
        Some(json!({"name": "none"})),
    )
    .await
    .problem(422, "invalid-value");
    app.call(
        Method::POST,
        "/api/v1/calibrations",
        key,
        Some(json!({"name": "both", "table1_csv": table, "recordings": []})),
    )
    .await
    .problem(422, "invalid-value");
    let listed = app
        .call(Method::GET, "/api/v1/controller/params", key, None)
        .await
        .json();
    assert_eq!(listed["sets"].as_array().expect("sets").len(), 2);
    app.shutdown().await;
}

#[tokio::test]
async fn openapi_lists_every_route_and_the_docs_page_needs_no_cdn() {
    let app = spawn_app().await;
    let r = app
        .call(Method::GET, "/api/v1/openapi.json", None, None)
        .await;
    assert_eq!(r.status, StatusCode::OK);
    let doc = r.json();
    assert!(
        doc["openapi"].as_str().expect("version").starts_with("3.1"),
        "{}",
        doc["openapi"]
    );
    for (method, path) in [
        ("post", "/api/v1/sessions"),
        ("get", "/api/v1/sessions"),
        ("get", "/api/v1/sessions/{id}"),
        ("post", "/api/v1/sessions/{id}/stop"),
        ("get", "/api/v1/sessions/{id}/telemetry"),
        ("get", "/api/v1/stations"),
        ("get", "/api/v1/stations/{id}"),
        ("post", "/api/v1/stations/{id}/estop"),
        ("post", "/api/v1/stations/{id}/ack"),
        ("get", "/api/v1/stations/{id}/live"),
        ("get", "/api/v1/controller/params"),
        ("put", "/api/v1/controller/params"),
        ("post", "/api/v1/calibrations"),
        ("get", "/api/v1/openapi.json"),
        ("get", "/healthz"),
        ("get", "/readyz"),
        ("get", "/metrics"),
    ] {
        let op = &doc["paths"][path][method];
        assert!(op.is_object(), "{method} {path} missing");
        assert!(
            op["responses"]["500"].is_object(),
            "{method} {path}: no 500"
        );
        if path.starts_with("/api/v1/s") || path.starts_with("/api/v1/c") {
            assert!(
                op["responses"]["401"].is_object(),
                "{method} {path}: no 401"
            );
            assert!(!op["security"].as_array().expect("security").is_empty());
        }
    }
    assert!(doc["components"]["securitySchemes"]["bearer"].is_object());
    assert!(doc["components"]["schemas"]["Problem"].is_object());
    let description = doc["info"]["description"].as_str().expect("description");
    for t in api::ProblemType::ALL {
        assert!(
            description.contains(&format!("`{}`", t.slug())),
            "{}",
            t.slug()
        );
        // Every type URI resolves to a page.
        let page = app.call(Method::GET, &t.uri(), None, None).await;
        assert_eq!(page.status, StatusCode::OK, "{}", t.uri());
    }
    assert!(
        description.contains("bearer."),
        "the browser WebSocket auth is documented"
    );
    let docs = app.call(Method::GET, "/api/v1/docs", None, None).await;
    assert_eq!(docs.status, StatusCode::OK);
    let html = String::from_utf8(docs.body).expect("utf-8");
    assert!(html.contains("openapi.json"));
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "no external asset"
    );
    let root = String::from_utf8(app.call(Method::GET, "/", None, None).await.body).expect("utf-8");
    assert!(root.contains("TeslaCharge"), "{root}");
    app.shutdown().await;
}

#[tokio::test]
async fn probes_and_metrics() {
    let app = spawn_app().await;
    let r = app.call(Method::GET, "/healthz", None, None).await;
    assert_eq!(r.status, StatusCode::OK);
    // No station of these tests is healthy at once (real-1 never is).
    let p = app
        .call(Method::GET, "/readyz", None, None)
        .await
        .problem(503, "not-ready");
    assert!(p["station_id"].is_string(), "{p}");
    app.create_session(&app.app1, "sim-1").await;
    let m = app.call(Method::GET, "/metrics", None, None).await;
    assert_eq!(m.status, StatusCode::OK);
    assert!(
        m.headers[header::CONTENT_TYPE]
            .to_str()
            .expect("ascii")
            .starts_with("application/openmetrics-text")
    );
    let text = String::from_utf8(m.body).expect("utf-8");
    for name in [
        "teslacharge_control_cycle_seconds",
        "teslacharge_missed_cycles",
        "teslacharge_control_ridden_through",
        "teslacharge_telemetry_samples_written_total",
        "teslacharge_telemetry_samples_dropped_total",
        "teslacharge_websocket_clients",
        "teslacharge_sessions{state=\"queued\"}",
        "teslacharge_sessions{state=\"completed\"}",
    ] {
        assert!(text.contains(name), "{name} missing from\n{text}");
    }
    assert!(text.trim_end().ends_with("# EOF"));
    // Every sample line is `name{labels} value`.
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let value = line.rsplit(' ').next().expect("value");
        assert!(value.parse::<f64>().is_ok(), "{line}");
    }
    // The database gone: not ready, and a 503, not a 500.
    app.store.close().await;
    let p = app
        .call(Method::GET, "/readyz", None, None)
        .await
        .problem(503, "not-ready");
    assert!(p.get("station_id").is_none(), "{p}");
    // An internal failure (here the key check) is a generic 500 problem that hides
    // the cause.
    let r = app
        .call(Method::GET, "/api/v1/sessions", Some(&app.operator), None)
        .await;
    let p = r.problem(500, "internal");
    assert!(
        !p["detail"].as_str().expect("detail").contains("pool"),
        "{p}"
    );
    app.shutdown().await;
}

/// The real server on 127.0.0.1:0: HTTP, the WebSocket's two ways to authenticate,
/// its first message, the client gauge, and a graceful shutdown that closes streams.
#[tokio::test]
async fn real_port_websocket_and_graceful_shutdown() {
    let app = spawn_app().await;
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

    // Plain HTTP over the socket.
    let mut tcp = tokio::net::TcpStream::connect(addr).await.expect("connect");
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    tcp.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .expect("write");
    let mut text = String::new();
    tokio::time::timeout(WAIT, tcp.read_to_string(&mut text))
        .await
        .expect("in time")
        .expect("read");
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        text.to_ascii_lowercase().contains("x-request-id:"),
        "{text}"
    );

    let url = format!("ws://{addr}/api/v1/stations/sim-1/live?hz=50");
    // A program: the Authorization header.
    let (mut ws, _) = ws_connect(&url, Some(&app.app1), None)
        .await
        .expect("upgrade");
    let first = next_json(&mut ws).await;
    assert_eq!(first["type"], "state");
    assert_eq!(first["snapshot"], true);
    assert!(first["station"]["healthy"].is_boolean(), "{first}");
    assert!(first.get("session").is_some(), "{first}");

    // A browser: the key in the subprotocol offer, answered with teslacharge.v1.
    let offer = format!("teslacharge.v1, bearer.{}", app.app2);
    let (mut browser, response) = ws_connect(&url, None, Some(&offer)).await.expect("upgrade");
    assert_eq!(
        response.headers()[header::SEC_WEBSOCKET_PROTOCOL],
        "teslacharge.v1"
    );
    assert_eq!(next_json(&mut browser).await["type"], "state");
    let deadline = tokio::time::Instant::now() + WAIT;
    while app.state.ws_clients() != 2 {
        assert!(tokio::time::Instant::now() < deadline, "client gauge");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    // Refused: a wrong key (header or offer), no key, the offer without the version.
    let bad = format!("tck_{}", "1".repeat(64));
    for (key, offer) in [
        (Some(bad.as_str()), None),
        (None, Some(format!("teslacharge.v1, bearer.{bad}"))),
        (None, None),
    ] {
        match ws_connect(&url, key, offer.as_deref()).await {
            Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401),
            other => panic!("expected 401, got {:?}", other.map(|(_, r)| r.status())),
        }
    }
    match ws_connect(&url, None, Some(&format!("bearer.{}", app.app1))).await {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 400),
        other => panic!("expected 400, got {:?}", other.map(|(_, r)| r.status())),
    }
    match ws_connect(
        &format!("ws://{addr}/api/v1/stations/nope/live"),
        Some(&app.app1),
        None,
    )
    .await
    {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 404),
        other => panic!("expected 404, got {:?}", other.map(|(_, r)| r.status())),
    }

    // A client leaving is counted.
    browser.close(None).await.expect("close");
    let deadline = tokio::time::Instant::now() + WAIT;
    while app.state.ws_clients() != 1 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "client gauge after close"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }

    // Shutdown: the stream is closed with 1001 and the server returns.
    let _ = stop_tx.send(());
    loop {
        let message = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("closed in time");
        match message {
            Some(Ok(tungstenite::Message::Close(Some(frame)))) => {
                assert_eq!(u16::from(frame.code), 1001);
                break;
            }
            Some(Ok(_)) => {}
            Some(Err(_)) | None => break,
        }
    }
    let _ = ws.send(tungstenite::Message::Close(None)).await;
    tokio::time::timeout(WAIT, server)
        .await
        .expect("server stopped in time")
        .expect("join")
        .expect("serve");
    app.shutdown().await;
}

/// The layers: a client's request id is echoed, responses are compressed when asked,
/// CORS answers only for configured origins (the timeout's problem is a unit test of
/// `api::error`).
#[tokio::test]
async fn layers_request_id_compression_cors_and_timeout() {
    let origin = "https://dashboard.example";
    let opts = ApiOptions {
        cors_origins: vec![origin.parse().expect("origin")],
        ..ApiOptions::default()
    };
    let app = spawn_app_with(&opts, async |_| {}).await;
    let request = Request::get("/api/v1/openapi.json")
        .header("x-request-id", "trace-me-42")
        .header(header::ACCEPT_ENCODING, "gzip")
        .header(header::ORIGIN, origin)
        .body(Body::empty())
        .expect("request");
    let response = app
        .router
        .clone()
        .oneshot(request)
        .await
        .expect("infallible");
    assert_eq!(response.status(), StatusCode::OK);
    assert_eq!(response.headers()["x-request-id"], "trace-me-42");
    assert_eq!(response.headers()[header::CONTENT_ENCODING], "gzip");
    assert_eq!(
        response.headers()[header::ACCESS_CONTROL_ALLOW_ORIGIN],
        origin
    );
    // A preflight from an origin that is not configured gets no CORS grant.
    let request = Request::options("/api/v1/sessions")
        .header(header::ORIGIN, "https://elsewhere.example")
        .header(header::ACCESS_CONTROL_REQUEST_METHOD, "POST")
        .body(Body::empty())
        .expect("request");
    let response = app
        .router
        .clone()
        .oneshot(request)
        .await
        .expect("infallible");
    assert!(
        !response
            .headers()
            .contains_key(header::ACCESS_CONTROL_ALLOW_ORIGIN)
    );
    app.shutdown().await;

    // Without CORS origins there is no CORS layer at all.
    let app = spawn_app().await;
    let request = Request::get("/healthz")
        .header(header::ORIGIN, origin)
        .body(Body::empty())
        .expect("request");
    let response = app
        .router
        .clone()
        .oneshot(request)
        .await
        .expect("infallible");
    assert!(
        !response
            .headers()
            .contains_key(header::ACCESS_CONTROL_ALLOW_ORIGIN)
    );
    app.shutdown().await;
}

#[test]
fn the_openapi_document_states_the_lengths_and_ranges_the_server_takes() {
    let doc = api::ops::openapi_document();
    let schemas = &doc["components"]["schemas"];
    for (schema, field, n) in [
        ("PoseDto", "position_m", 3),
        ("PoseDto", "rpy_rad", 3),
        ("ScenarioIn", "offset_mm", 2),
        ("ScenarioOut", "offset_mm", 2),
    ] {
        let f = &schemas[schema]["properties"][field];
        assert_eq!(
            (&f["minItems"], &f["maxItems"]),
            (&json!(n), &json!(n)),
            "{schema}.{field}: {f}"
        );
    }
    let param = |path: &str, name: &str| -> Value {
        doc["paths"][path]["get"]["parameters"]
            .as_array()
            .expect("parameters")
            .iter()
            .find(|p| p["name"] == name)
            .unwrap_or_else(|| panic!("{path} has no {name}"))["schema"]
            .clone()
    };
    for (path, name, min, max) in [
        ("/api/v1/sessions", "limit", 1, 500),
        ("/api/v1/stations/{id}/live", "hz", 1, 500),
        ("/api/v1/sessions/{id}/telemetry", "every", 1, 10_000),
        ("/api/v1/sessions", "offset", 0, u64::from(u32::MAX)),
    ] {
        let s = param(path, name);
        assert_eq!(
            (&s["minimum"], &s["maximum"]),
            (&json!(min), &json!(max)),
            "{path} {name}: {s}"
        );
    }
    // The JSON bodies say they may be refused as not JSON, too large, not JSON's media
    // type, or of the wrong shape.
    for (path, method) in [
        ("/api/v1/sessions", "post"),
        ("/api/v1/controller/params", "put"),
        ("/api/v1/calibrations", "post"),
    ] {
        let responses = &doc["paths"][path][method]["responses"];
        for status in ["400", "413", "415", "422"] {
            assert!(
                responses.get(status).is_some(),
                "{method} {path} does not document {status}: {responses}"
            );
        }
    }
    // The items of a bounded vector, and a seed a browser holds exactly.
    let position = &schemas["PoseDto"]["properties"]["position_m"]["items"];
    assert_eq!(
        (&position["minimum"], &position["maximum"]),
        (&json!(-5), &json!(5))
    );
    let seed = &schemas["ScenarioIn"]["properties"]["seed"];
    assert_eq!(seed["maximum"], json!(9_007_199_254_740_991_u64), "{seed}");
}
