//! `teslacharge export SESSION --format csv|json`: a stored session's telemetry in the
//! API's shapes, to standard output or `--out`; an unknown session exits 2.

use assert_cmd::Command;
use predicates::prelude::*;
use teslacharge::store::{NewSession, SessionSample, SessionState, Store, TelemetrySample};

fn teslacharge() -> Command {
    Command::cargo_bin("teslacharge").expect("binary")
}

/// A database with one session and two telemetry rows; returns the session's id.
fn prepare(db: &std::path::Path) -> String {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        let store = Store::open(db).await.expect("store");
        store.ensure_station("sim-1").await.expect("station");
        let session = store
            .create_session(&NewSession {
                station_id: "sim-1".into(),
                vehicle_id: "car".into(),
                owner_key_id: None,
                socket_pose: serde_json::json!({}),
                scenario: None,
                target: None,
                id_tag: None,
            })
            .await
            .expect("session");
        let row = |t_s: f64, fz_n: f64| SessionSample {
            session_id: session.id,
            sample: TelemetrySample {
                t_s,
                phase: SessionState::PluggingIn,
                force_n: [0.0, 0.0, fz_n],
                torque_nm: [0.0; 3],
                theta_x_rad: 0.0,
                theta_y_rad: 0.0,
                yaw_rad: 0.0,
                true_theta_x_rad: f64::NAN,
                true_theta_y_rad: f64::NAN,
                true_yaw_rad: f64::NAN,
                depth_m: 0.01,
                twist_linear_m_s: [0.0, 0.0, 0.02],
                twist_angular_rad_s: [0.0, 0.0, 0.0],
            },
        };
        store
            .insert_telemetry(&[row(0.0, -1.5), row(0.008, -74.25)])
            .await
            .expect("telemetry");
        store.close().await;
        session.id.to_string()
    })
}

#[test]
fn csv_and_json_to_stdout_and_to_a_file() {
    let dir = tempfile::tempdir().expect("dir");
    let db = dir.path().join("station.db");
    let id = prepare(&db);
    let db = db.to_str().expect("utf-8 path");

    let out = teslacharge()
        .args(["export", &id, "--format", "csv", "--db", db])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = String::from_utf8(out.stdout).expect("utf-8");
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3);
    assert!(lines[0].starts_with(
        "t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,theta_y_deg,yaw_deg,depth_mm"
    ));
    assert!(
        lines[2].starts_with("0.008,plugging_in,0,0,-74.25,"),
        "{}",
        lines[2]
    );

    let out = teslacharge()
        .args(["export", &id, "--format", "json", "--db", db])
        .output()
        .expect("run");
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(json["session_id"], id.as_str());
    assert_eq!(
        json["samples"][1]["force_n"],
        serde_json::json!([0.0, 0.0, -74.25])
    );
    assert_eq!(json["samples"][1]["phase"], "plugging_in");
    assert_eq!(json["samples"][0]["twist_linear_m_s"][2], 0.02);

    let file = dir.path().join("t.csv");
    teslacharge()
        .args(["export", &id, "--format", "csv", "--db", db, "--out"])
        .arg(&file)
        .assert()
        .success()
        .stdout(predicate::str::is_empty());
    assert_eq!(std::fs::read_to_string(&file).expect("file"), csv);
}

#[test]
fn unknown_or_malformed_sessions_and_a_missing_database_exit_2() {
    let dir = tempfile::tempdir().expect("dir");
    let db = dir.path().join("station.db");
    prepare(&db);
    let db = db.to_str().expect("utf-8 path");
    teslacharge()
        .args(["export", &"a".repeat(32), "--format", "csv", "--db", db])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("no session"));
    teslacharge()
        .args(["export", "nope", "--format", "json", "--db", db])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("not a session id"));
    let missing = dir.path().join("missing.db");
    teslacharge()
        .args(["export", &"a".repeat(32), "--format", "csv", "--db"])
        .arg(&missing)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("no database"));
    assert!(!missing.exists(), "export never creates a database");
    teslacharge()
        .args(["export", &"a".repeat(32), "--format", "xml", "--db", db])
        .assert()
        .code(2);
}
