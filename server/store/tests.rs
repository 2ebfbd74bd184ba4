//! The store against a real SQLite file in a temporary directory.

use std::time::Duration;

use serde_json::json;

use super::session::Ending;
use super::telemetry::{CSV_HEADER, telemetry_csv};
use super::test_support::temp_store;
use super::*;
use crate::control::{ControllerConfig, Mode};

async fn station_and_session(store: &Store) -> SessionRow {
    store.ensure_station("sim-1").await.expect("station");
    store
        .create_session(&NewSession {
            station_id: "sim-1".to_owned(),
            vehicle_id: "car-42".to_owned(),
            owner_key_id: None,
            socket_pose: json!({"position_m": [0.8, 0.1, 0.5], "rpy_rad": [0.0, 0.0, 0.0]}),
            scenario: Some(json!({"angle_x_deg": 2.0})),
            target: None,
            id_tag: None,
        })
        .await
        .expect("create session")
}

/// Walks a fresh session to `state` along the nominal path.
async fn session_in(store: &Store, state: SessionState) -> SessionId {
    let session = station_and_session(store).await;
    let mut at = SessionState::Queued;
    while at != state {
        let next = at.nominal_next().expect("non-terminal target");
        store
            .transition_session(&session.id, next, None)
            .await
            .expect("nominal step");
        at = next;
    }
    session.id
}

/// The `i`th control period at 500 Hz, as the store reads it back (a whole number of
/// microseconds, correctly rounded).
fn tick(i: u32) -> f64 {
    f64::from(i) * 2.0 / 1000.0
}

/// A sample whose values lie on the store's quanta, so it reads back exactly.
fn sample(session_id: SessionId, t_s: f64) -> SessionSample {
    SessionSample {
        session_id,
        sample: TelemetrySample {
            t_s,
            phase: SessionState::PluggingIn,
            force_n: [0.5, -0.25, -30.0],
            torque_nm: [0.01, 0.02, 0.03],
            // About 0.5°, -0.25°, 0.4°, -0.2° and 0.1°, to the microradian.
            theta_x_rad: 0.008_727,
            theta_y_rad: -0.004_363,
            yaw_rad: 0.0,
            true_theta_x_rad: 0.006_981,
            true_theta_y_rad: -0.003_491,
            true_yaw_rad: 0.001_745,
            depth_m: 0.0125,
            twist_linear_m_s: [0.0, 0.0, 0.005],
            twist_angular_rad_s: [0.0, 0.0, 0.001],
        },
    }
}

#[test]
fn state_names_round_trip() {
    for state in SessionState::ALL {
        assert_eq!(state.as_str().parse::<SessionState>(), Ok(state));
    }
    assert!("Queued".parse::<SessionState>().is_err());
    assert!("".parse::<SessionState>().is_err());
}

#[test]
fn transition_table_is_the_designs() {
    use SessionState::*;
    let nominal = [
        (Queued, Preparing),
        (Preparing, Approaching),
        (Approaching, PluggingIn),
        (PluggingIn, Charging),
        (Charging, PluggingOut),
        (PluggingOut, Retracting),
        (Retracting, Completed),
    ];
    for from in SessionState::ALL {
        for to in SessionState::ALL {
            let expected = !from.is_terminal()
                && (nominal.contains(&(from, to)) || matches!(to, Failed | Aborted | Interrupted));
            assert_eq!(from.allows(to), expected, "{from} -> {to}");
        }
    }
    assert!(Completed.allowed_next().is_empty());
    assert_eq!(
        Charging.allowed_next(),
        vec![PluggingOut, Failed, Aborted, Interrupted]
    );
}

#[tokio::test]
async fn every_state_pair_is_allowed_or_refused_by_the_store_as_the_table_says() {
    let (store, _dir) = temp_store().await;
    for from in SessionState::ALL {
        for to in SessionState::ALL {
            // Put a session in `from`.
            let id = match from {
                SessionState::Completed => {
                    let id = session_in(&store, SessionState::Retracting).await;
                    store
                        .complete_session(&id, &json!({"ok": true}))
                        .await
                        .expect("complete");
                    id
                }
                SessionState::Failed | SessionState::Aborted => {
                    let id = session_in(&store, SessionState::Queued).await;
                    let ending = if from == SessionState::Failed {
                        Ending::Failed
                    } else {
                        Ending::Aborted
                    };
                    store
                        .end_session(&id, ending, "test", "For the test.")
                        .await
                        .expect("end");
                    id
                }
                SessionState::Interrupted => {
                    let id = session_in(&store, SessionState::Queued).await;
                    store
                        .mark_active_sessions_interrupted()
                        .await
                        .expect("interrupt");
                    id
                }
                active => session_in(&store, active).await,
            };
            let result = match to {
                SessionState::Completed => store.complete_session(&id, &json!({})).await,
                SessionState::Failed => store.end_session(&id, Ending::Failed, "r", "d").await,
                SessionState::Aborted => store.end_session(&id, Ending::Aborted, "r", "d").await,
                SessionState::Interrupted => {
                    // Only restart marking reaches `interrupted`; checked below.
                    continue;
                }
                other => store.transition_session(&id, other, None).await,
            };
            if from.allows(to) {
                assert_eq!(result.expect("allowed transition"), from, "{from} -> {to}");
                let row = store.get_session(&id).await.expect("get").expect("exists");
                assert_eq!(row.state, to);
            } else {
                match result {
                    Err(StoreError::TransitionRefused {
                        id: refused,
                        from: f,
                        to: t,
                    }) => {
                        assert_eq!((refused, f, t), (id, from, to));
                    }
                    other => panic!("{from} -> {to}: expected a refusal, got {other:?}"),
                }
                let row = store.get_session(&id).await.expect("get").expect("exists");
                assert_eq!(row.state, from, "a refused transition changes nothing");
            }
        }
    }
}

#[tokio::test]
async fn terminal_targets_need_an_outcome() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::Retracting).await;
    for to in [
        SessionState::Completed,
        SessionState::Failed,
        SessionState::Aborted,
        SessionState::Interrupted,
    ] {
        assert!(matches!(
            store.transition_session(&id, to, None).await,
            Err(StoreError::OutcomeRequired(t)) if t == to
        ));
    }
}

#[tokio::test]
async fn events_are_recorded_in_order_with_the_outcome() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::Charging).await;
    store
        .end_session(
            &id,
            Ending::Failed,
            "force_limit",
            "F_z reached -80 N (limit 70 N).",
        )
        .await
        .expect("fail");
    let events = store.session_events(&id).await.expect("events");
    let path: Vec<_> = events
        .iter()
        .map(|e| (e.seq, e.from_state, e.to_state))
        .collect();
    use SessionState::*;
    assert_eq!(
        path,
        vec![
            (0, None, Queued),
            (1, Some(Queued), Preparing),
            (2, Some(Preparing), Approaching),
            (3, Some(Approaching), PluggingIn),
            (4, Some(PluggingIn), Charging),
            (5, Some(Charging), Failed),
        ]
    );
    assert!(events.windows(2).all(|w| w[0].at_ms <= w[1].at_ms));
    assert_eq!(
        events[5].detail.as_deref(),
        Some("F_z reached -80 N (limit 70 N).")
    );
    let row = store.get_session(&id).await.expect("get").expect("exists");
    assert_eq!(row.failure_reason.as_deref(), Some("force_limit"));
    assert_eq!(
        row.failure_detail.as_deref(),
        Some("F_z reached -80 N (limit 70 N).")
    );
    assert_eq!(row.vehicle_id, "car-42");
    assert_eq!(row.scenario, Some(json!({"angle_x_deg": 2.0})));
    assert!(row.updated_at_ms >= row.created_at_ms);
}

#[tokio::test]
async fn completion_stores_the_result() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::Retracting).await;
    let result = json!({"plug_in": {"duration_s": 3.2, "fz_plateau_n": -31.5}});
    store
        .complete_session(&id, &result)
        .await
        .expect("complete");
    let row = store.get_session(&id).await.expect("get").expect("exists");
    assert_eq!(row.state, SessionState::Completed);
    assert_eq!(row.result, Some(result));
    assert_eq!(row.failure_reason, None);
}

#[tokio::test]
async fn unknown_session_and_station_are_typed_errors() {
    let (store, _dir) = temp_store().await;
    let missing = SessionId::parse("00000000000000000000000000000000").expect("id");
    assert!(store.get_session(&missing).await.expect("get").is_none());
    assert!(matches!(
        store.transition_session(&missing, SessionState::Preparing, None).await,
        Err(StoreError::SessionNotFound(id)) if id == missing
    ));
    let new = NewSession {
        station_id: "nowhere".to_owned(),
        vehicle_id: "car".to_owned(),
        owner_key_id: None,
        socket_pose: json!({}),
        scenario: None,
        target: None,
        id_tag: None,
    };
    assert!(matches!(
        store.create_session(&new).await,
        Err(StoreError::StationNotFound(s)) if s == "nowhere"
    ));
    assert!(SessionId::parse("not-an-id").is_err());
    assert!(SessionId::parse("0000000000000000000000000000000A").is_err());
}

#[tokio::test]
async fn listing_filters_by_state_and_owner_and_pages() {
    let (store, _dir) = temp_store().await;
    let key = store
        .create_key(&KeyName::parse("app one").expect("name"), Role::App)
        .await
        .expect("key");
    store.ensure_station("sim-1").await.expect("station");
    let mut ids = Vec::new();
    for i in 0..5 {
        let row = store
            .create_session(&NewSession {
                station_id: "sim-1".to_owned(),
                vehicle_id: format!("car-{i}"),
                owner_key_id: (i % 2 == 0).then_some(key.id),
                socket_pose: json!({}),
                scenario: None,
                target: None,
                id_tag: None,
            })
            .await
            .expect("create");
        ids.push(row.id);
    }
    store
        .transition_session(&ids[1], SessionState::Preparing, None)
        .await
        .expect("step");
    let all = store
        .list_sessions(&SessionFilter::default())
        .await
        .expect("list");
    assert_eq!(all.len(), 5);
    let preparing = store
        .list_sessions(&SessionFilter {
            state: Some(SessionState::Preparing),
            ..SessionFilter::default()
        })
        .await
        .expect("list");
    assert_eq!(
        preparing.iter().map(|s| s.id).collect::<Vec<_>>(),
        vec![ids[1]]
    );
    let owned = store
        .list_sessions(&SessionFilter {
            owner_key_id: Some(key.id),
            ..SessionFilter::default()
        })
        .await
        .expect("list");
    assert_eq!(owned.len(), 3);
    assert!(owned.iter().all(|s| s.owner_key_id == Some(key.id)));
    let page1 = store
        .list_sessions(&SessionFilter {
            limit: 2,
            ..SessionFilter::default()
        })
        .await
        .expect("page");
    let page2 = store
        .list_sessions(&SessionFilter {
            limit: 2,
            offset: 2,
            ..SessionFilter::default()
        })
        .await
        .expect("page");
    let page3 = store
        .list_sessions(&SessionFilter {
            limit: 2,
            offset: 4,
            ..SessionFilter::default()
        })
        .await
        .expect("page");
    assert_eq!((page1.len(), page2.len(), page3.len()), (2, 2, 1));
    let mut seen: Vec<_> = page1
        .iter()
        .chain(&page2)
        .chain(&page3)
        .map(|s| s.id)
        .collect();
    seen.sort();
    let mut expected = ids.clone();
    expected.sort();
    assert_eq!(seen, expected, "pages cover every session once");
    // A zero limit is clamped to one row, not an error.
    let one = store
        .list_sessions(&SessionFilter {
            limit: 0,
            ..SessionFilter::default()
        })
        .await
        .expect("list");
    assert_eq!(one.len(), 1);
}

#[tokio::test]
async fn restart_marks_active_sessions_interrupted_and_locks_their_stations() {
    let (store, _dir) = temp_store().await;
    let charging = session_in(&store, SessionState::Charging).await;
    store.ensure_station("sim-2").await.expect("station");
    let queued = store
        .create_session(&NewSession {
            station_id: "sim-2".to_owned(),
            vehicle_id: "car-7".to_owned(),
            owner_key_id: None,
            socket_pose: json!({}),
            scenario: None,
            target: None,
            id_tag: None,
        })
        .await
        .expect("create")
        .id;
    let done = session_in(&store, SessionState::Retracting).await;
    store
        .complete_session(&done, &json!({}))
        .await
        .expect("complete");

    let locks = store
        .mark_active_sessions_interrupted()
        .await
        .expect("mark");
    assert_eq!(
        locks,
        vec![StationLock {
            station_id: "sim-1".to_owned(),
            session_id: charging,
            was: SessionState::Charging
        }]
    );
    for (id, state) in [
        (charging, SessionState::Interrupted),
        (queued, SessionState::Interrupted),
        (done, SessionState::Completed),
    ] {
        assert_eq!(
            store
                .get_session(&id)
                .await
                .expect("get")
                .expect("exists")
                .state,
            state
        );
    }
    let row = store
        .get_session(&charging)
        .await
        .expect("get")
        .expect("exists");
    assert_eq!(row.failure_reason.as_deref(), Some("service_restarted"));
    let last = store
        .session_events(&charging)
        .await
        .expect("events")
        .pop()
        .expect("event");
    assert_eq!(
        (last.from_state, last.to_state),
        (Some(SessionState::Charging), SessionState::Interrupted)
    );
    assert_eq!(
        store.station_lock("sim-1").await.expect("lock"),
        Some(charging)
    );
    assert_eq!(store.station_lock("sim-2").await.expect("lock"), None);
    // Marking again finds nothing new.
    assert!(
        store
            .mark_active_sessions_interrupted()
            .await
            .expect("mark")
            .is_empty()
    );
    // The operator's acknowledgement unlocks, once.
    assert_eq!(
        store.acknowledge_station("sim-1").await.expect("ack"),
        Some(charging)
    );
    assert_eq!(store.acknowledge_station("sim-1").await.expect("ack"), None);
    assert_eq!(store.station_lock("sim-1").await.expect("lock"), None);
    assert!(matches!(
        store.station_lock("nope").await,
        Err(StoreError::StationNotFound(_))
    ));
}

#[tokio::test]
async fn keys_verify_until_revoked() {
    let (store, _dir) = temp_store().await;
    assert!(!store.has_operator_key().await.expect("has"));
    let name = KeyName::parse("front desk").expect("name");
    let created = store
        .create_key(&name, Role::Operator)
        .await
        .expect("create");
    assert!(created.plaintext.starts_with(keys::KEY_PREFIX));
    assert_eq!(created.plaintext.len(), keys::KEY_PREFIX.len() + 64);
    assert!(
        !format!("{created:?}").contains(&created.plaintext),
        "Debug redacts the key"
    );
    assert!(store.has_operator_key().await.expect("has"));

    let principal = store
        .verify_key(&created.plaintext)
        .await
        .expect("verify")
        .expect("valid");
    assert_eq!(
        principal,
        Principal {
            key_id: created.id,
            role: Role::Operator,
            name: "front desk".to_owned()
        }
    );
    // A wrong key of the right shape, a malformed key, an empty one.
    let mut wrong = created.plaintext.clone();
    let last = wrong.pop().expect("non-empty");
    wrong.push(if last == '0' { '1' } else { '0' });
    for presented in [
        wrong.as_str(),
        "tck_short",
        "",
        "Bearer x",
        &created.plaintext[4..],
    ] {
        assert_eq!(
            store.verify_key(presented).await.expect("verify"),
            None,
            "{presented:?}"
        );
    }
    // Two keys are distinct.
    let other = store.create_key(&name, Role::App).await.expect("create");
    assert_ne!(other.plaintext, created.plaintext);

    assert!(store.revoke_key(created.id).await.expect("revoke"));
    assert!(!store.revoke_key(created.id).await.expect("revoke again"));
    assert_eq!(
        store.verify_key(&created.plaintext).await.expect("verify"),
        None
    );
    assert!(!store.has_operator_key().await.expect("has"));
    assert_eq!(
        store
            .verify_key(&other.plaintext)
            .await
            .expect("verify")
            .map(|p| p.role),
        Some(Role::App)
    );
    assert!(matches!(
        store.revoke_key(KeyId(999)).await,
        Err(StoreError::KeyNotFound(KeyId(999)))
    ));

    let listed = store.list_keys().await.expect("list");
    assert_eq!(listed.len(), 2);
    assert!(listed[0].revoked_at_ms.is_some());
    assert_eq!(listed[1].revoked_at_ms, None);
    assert_eq!(listed[1].role, Role::App);
}

#[test]
fn key_names_and_roles_parse() {
    assert!(KeyName::parse("ok").is_ok());
    assert!(KeyName::parse("   ").is_err());
    assert!(KeyName::parse("a\nb").is_err());
    assert!(KeyName::parse(&"x".repeat(101)).is_err());
    assert_eq!("app".parse::<Role>().ok(), Some(Role::App));
    assert!("admin".parse::<Role>().is_err());
}

#[tokio::test]
async fn parameter_sets_keep_provenance_and_one_active() {
    let (store, _dir) = temp_store().await;
    assert_eq!(store.active_parameter_set().await.expect("active"), None);
    let paper = ControllerConfig::paper(Mode::default());
    let a = store
        .insert_parameter_set("paper", Provenance::Paper, &paper)
        .await
        .expect("insert");
    let b = store
        .insert_parameter_set("lab calibration", Provenance::Calibration, &paper)
        .await
        .expect("insert");
    assert!(!a.active);
    store.activate_parameter_set(a.id).await.expect("activate");
    assert_eq!(
        store
            .active_parameter_set()
            .await
            .expect("active")
            .map(|s| s.id),
        Some(a.id)
    );
    store.activate_parameter_set(b.id).await.expect("activate");
    let active = store
        .active_parameter_set()
        .await
        .expect("active")
        .expect("one");
    assert_eq!(
        (active.id, active.provenance, active.config),
        (b.id, Provenance::Calibration, paper)
    );
    let all = store.list_parameter_sets().await.expect("list");
    assert_eq!(all.iter().filter(|s| s.active).count(), 1);
    assert_eq!(
        store
            .get_parameter_set(a.id)
            .await
            .expect("get")
            .map(|s| s.provenance),
        Some(Provenance::Paper)
    );
    assert!(matches!(
        store.activate_parameter_set(ParameterSetId(77)).await,
        Err(StoreError::ParameterSetNotFound(ParameterSetId(77)))
    ));
    assert!(
        store
            .insert_parameter_set(" ", Provenance::Operator, &paper)
            .await
            .is_err()
    );
}

#[tokio::test]
async fn writer_batches_samples_into_few_transactions() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let (tx, handle) = TelemetryWriter::spawn_with(
        store.clone(),
        WriterConfig {
            batch_interval: Duration::from_secs(60),
            capacity: 2000,
            max_batch_rows: 250,
        },
    );
    for i in 0..1000_u32 {
        assert!(tx.try_send(sample(id, tick(i))));
    }
    let counters = tx.counters();
    drop(tx);
    let stats = handle.await.expect("writer task");
    assert_eq!((stats.written, stats.dropped, stats.failed), (1000, 0, 0));
    assert!(
        stats.batches >= 1 && stats.batches <= 8,
        "{} transactions for 1000 rows",
        stats.batches
    );
    assert_eq!(counters.snapshot(), stats);
    let rows = store.telemetry(&id).await.expect("read back");
    assert_eq!(rows.len(), 1000);
    assert!(rows.windows(2).all(|w| w[0].t_s < w[1].t_s));
    assert_eq!(rows[10], sample(id, tick(10)).sample);
}

#[tokio::test]
async fn writer_flushes_on_the_interval() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let (tx, _handle) = TelemetryWriter::spawn(store.clone(), Duration::from_millis(20), 64);
    assert!(tx.try_send(sample(id, 0.0)));
    // Not a timing assertion: wait (up to 10 s) for the interval to write the one
    // sample while the channel stays open.
    for _ in 0..1000 {
        if tx.written() == 1 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        tx.written(),
        1,
        "the interval writes a lone sample without closing"
    );
    assert_eq!(tx.batches(), 1);
    assert_eq!(store.telemetry(&id).await.expect("rows").len(), 1);
}

#[tokio::test]
async fn full_channel_drops_and_counts_without_blocking() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let (tx, handle) = TelemetryWriter::spawn(store.clone(), Duration::from_millis(100), 4);
    // On this single-threaded runtime the writer cannot run until we await, so the
    // channel fills after 4 samples and every later send is refused at once.
    let accepted = (0..10_u32)
        .filter(|&i| tx.try_send(sample(id, f64::from(i))))
        .count();
    assert_eq!(accepted, 4);
    assert_eq!(tx.dropped(), 6);
    drop(tx);
    let stats = handle.await.expect("writer");
    assert_eq!((stats.written, stats.dropped), (4, 6));
}

#[tokio::test]
async fn sending_after_the_writer_stopped_counts_a_drop() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let (tx, handle) = TelemetryWriter::spawn(store, Duration::from_millis(100), 4);
    handle.abort();
    let _ = handle.await;
    assert!(!tx.try_send(sample(id, 0.0)));
    assert_eq!(tx.dropped(), 1);
}

#[tokio::test]
async fn csv_has_the_header_and_converted_units() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let mut nan = sample(id, 0.004);
    nan.sample.force_n[0] = f64::NAN;
    // A real station does not know the true socket.
    nan.sample.true_theta_x_rad = f64::NAN;
    store
        .insert_telemetry(&[sample(id, 0.002), nan])
        .await
        .expect("insert");
    let rows = store.telemetry(&id).await.expect("rows");
    assert!(
        rows[1].force_n[0].is_nan(),
        "NaN is stored as NULL and read back as NaN"
    );
    let csv = telemetry_csv(&rows);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[0],
        "t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,theta_y_deg,yaw_deg,depth_mm,\
         vx_m_s,vy_m_s,vz_m_s,wx_rad_s,wy_rad_s,wz_rad_s,\
         true_theta_x_deg,true_theta_y_deg,true_yaw_deg"
    );
    assert_eq!(lines[0], CSV_HEADER);
    assert_eq!(lines.len(), 3);
    let fields: Vec<f64> = lines[1]
        .split(',')
        .enumerate()
        .filter(|&(i, _)| i != 1)
        .map(|(_, f)| f.parse().expect("number"))
        .collect();
    assert_eq!(lines[1].split(',').nth(1), Some("plugging_in"));
    let expected = [
        0.002,
        0.5,
        -0.25,
        -30.0,
        0.01,
        0.02,
        0.03,
        0.008_727_f64.to_degrees(),
        -0.004_363_f64.to_degrees(),
        0.0,
        12.5,
        0.0,
        0.0,
        0.005,
        0.0,
        0.0,
        0.001,
        0.006_981_f64.to_degrees(),
        -0.003_491_f64.to_degrees(),
        0.001_745_f64.to_degrees(),
    ];
    assert_eq!(fields.len(), expected.len());
    for (got, want) in fields.iter().zip(expected) {
        assert!(
            (got - want).abs() < 1e-9 || (got.is_nan() && want.is_nan()),
            "{got} vs {want}"
        );
    }
    assert!(lines[2].split(',').nth(2) == Some("NaN"));
    assert!(lines[2].split(',').nth(18) == Some("NaN"));
    assert_eq!(telemetry_csv(&[]), format!("{CSV_HEADER}\n"));
}

#[tokio::test]
async fn a_reopened_database_keeps_everything() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("station.db");
    let (id, key) = {
        let store = Store::open(&path).await.expect("open");
        let id = session_in(&store, SessionState::PluggingIn).await;
        store
            .insert_telemetry(&[sample(id, 0.0), sample(id, 0.002)])
            .await
            .expect("telemetry");
        let key = store
            .create_key(&KeyName::parse("ops").expect("name"), Role::Operator)
            .await
            .expect("key");
        let set = store
            .insert_parameter_set(
                "paper",
                Provenance::Paper,
                &ControllerConfig::paper(Mode::default()),
            )
            .await
            .expect("set");
        store
            .activate_parameter_set(set.id)
            .await
            .expect("activate");
        store.close().await;
        (id, key)
    };
    let store = Store::open(&path)
        .await
        .expect("reopen (migrations already applied)");
    let row = store.get_session(&id).await.expect("get").expect("kept");
    assert_eq!(row.state, SessionState::PluggingIn);
    assert_eq!(store.session_events(&id).await.expect("events").len(), 4);
    assert_eq!(store.telemetry(&id).await.expect("telemetry").len(), 2);
    assert_eq!(
        store
            .verify_key(&key.plaintext)
            .await
            .expect("verify")
            .map(|p| p.key_id),
        Some(key.id)
    );
    assert_eq!(
        store
            .active_parameter_set()
            .await
            .expect("active")
            .map(|s| s.name),
        Some("paper".to_owned())
    );
    let locks = store
        .mark_active_sessions_interrupted()
        .await
        .expect("restart");
    assert_eq!(locks.len(), 1);
    assert_eq!(locks[0].session_id, id);
}

#[tokio::test]
async fn in_memory_store_works() {
    let store = Store::open_in_memory().await.expect("open");
    let id = session_in(&store, SessionState::Preparing).await;
    assert_eq!(
        store.get_session(&id).await.expect("get").map(|s| s.state),
        Some(SessionState::Preparing)
    );
}

#[tokio::test]
async fn sessions_are_counted_by_state_and_the_database_answers_a_ping() {
    let (store, _dir) = temp_store().await;
    store.ping().await.expect("ping");
    assert!(
        store
            .count_sessions_by_state()
            .await
            .expect("count")
            .is_empty()
    );
    let a = station_and_session(&store).await;
    station_and_session(&store).await;
    store
        .end_session(&a.id, Ending::Aborted, "stopped", "Stopped.")
        .await
        .expect("end");
    let mut counts = store.count_sessions_by_state().await.expect("count");
    counts.sort();
    assert_eq!(
        counts,
        [(SessionState::Queued, 1), (SessionState::Aborted, 1)]
    );
    store.close().await;
    assert!(store.ping().await.is_err(), "a closed pool does not answer");
}

#[tokio::test]
async fn telemetry_json_is_si_with_the_twist_split_and_nan_as_null() {
    let (store, _dir) = temp_store().await;
    let session = station_and_session(&store).await;
    let mut s = sample(session.id, 0.5);
    s.sample.twist_linear_m_s = [0.1, 0.2, 0.3];
    s.sample.twist_angular_rad_s = [0.4, 0.5, f64::NAN];
    store.insert_telemetry(&[s]).await.expect("insert");
    let rows = store.telemetry(&session.id).await.expect("read");
    let json =
        serde_json::to_value(super::telemetry::telemetry_json(session.id, &rows)).expect("json");
    assert_eq!(json["session_id"], session.id.to_string());
    let first = &json["samples"][0];
    assert_eq!(first["t_s"], 0.5);
    assert_eq!(first["twist_linear_m_s"], json!([0.1, 0.2, 0.3]));
    assert_eq!(first["twist_angular_rad_s"], json!([0.4, 0.5, null]));
    assert!(first.get("state").is_none() && first["phase"].is_string());
}

#[test]
fn every_migration_file_is_embedded_in_order_with_its_contents() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("migrations/")
        .map(|e| e.expect("readable").path())
        .filter(|p| p.extension().is_some_and(|x| x == "sql"))
        .collect();
    files.sort();
    assert_eq!(files.len(), MIGRATIONS.len(), "{files:?}");
    for (file, &(version, description, sql)) in files.iter().zip(MIGRATIONS) {
        let name = file.file_stem().and_then(|n| n.to_str()).expect("a name");
        let (v, d) = name.split_once('_').expect("VERSION_DESCRIPTION.sql");
        assert_eq!(v.parse::<i64>().expect("a version"), version, "{name}");
        assert_eq!(d.replace('_', " "), description, "{name}");
        assert_eq!(
            std::fs::read_to_string(file).expect("readable"),
            sql,
            "{name}"
        );
    }
}

/// A database file at `path` with only the first `migrations` applied, as an older
/// release left it (opened without the store's own migrations and conversion).
async fn store_at_migration(path: &std::path::Path, migrations: usize) -> Store {
    let options = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(path)
        .create_if_missing(true)
        .foreign_keys(true);
    let pool = sqlx::sqlite::SqlitePoolOptions::new()
        .connect_with(options)
        .await
        .expect("pool");
    Migrator::new(Embedded(&MIGRATIONS[..migrations]))
        .await
        .expect("migrator")
        .run(&pool)
        .await
        .expect("the older schema");
    Store { pool }
}

#[tokio::test]
async fn telemetry_stored_under_the_first_schema_reads_back_after_the_migrations() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("old.db");
    // A database as the first release left it: migration 1 only, a session, a sample.
    let old = store_at_migration(&path, 1).await;
    // Rows as the first schema's code wrote them (today's code writes columns it lacks).
    let id = SessionId::random().expect("id");
    sqlx::query("INSERT INTO stations (id, created_at_ms) VALUES ('sim-1', 0)")
        .execute(old.pool())
        .await
        .expect("an old-schema station");
    sqlx::query(
        "INSERT INTO sessions (id, station_id, vehicle_id, state, socket_pose, created_at_ms, \
         updated_at_ms) VALUES (?, 'sim-1', 'car-42', 'plugging_in', '{}', 0, 0)",
    )
    .bind(id.to_string())
    .execute(old.pool())
    .await
    .expect("an old-schema session");
    sqlx::query(
        "INSERT INTO session_events (session_id, seq, at_ms, from_state, to_state) \
         VALUES (?, 0, 0, NULL, 'queued')",
    )
    .bind(id.to_string())
    .execute(old.pool())
    .await
    .expect("an old-schema event");
    sqlx::query(
        "INSERT INTO telemetry (session_id, t_s, state, fx_n, fy_n, fz_n, tx_nm, ty_nm, \
         tz_nm, theta_x_rad, theta_y_rad, yaw_rad, depth_m, vx_m_s, vy_m_s, vz_m_s, \
         wx_rad_s, wy_rad_s, wz_rad_s) \
         VALUES (?, 0.5, 'plugging_in', 1, 2, -75.6, 0, 0, 0, 0.01, 0.02, 0, 0.012, \
         0, 0, 0.004, 0, 0, 0)",
    )
    .bind(id.to_string())
    .execute(old.pool())
    .await
    .expect("an old-schema row");
    old.close().await;

    let store = Store::open(&path).await.expect("migrated on open");
    // The session reads back without a target, its history without pilot changes.
    let session = store
        .get_session(&id)
        .await
        .expect("read")
        .expect("the session");
    assert_eq!(
        (session.state, session.target),
        (SessionState::PluggingIn, None)
    );
    let events = store.session_events(&id).await.expect("events");
    assert!(events.iter().all(|e| e.cp_state.is_none()), "{events:?}");
    let rows = store.telemetry(&id).await.expect("read back");
    assert_eq!(rows.len(), 1);
    let r = &rows[0];
    assert!((r.force_n[2] + 75.6).abs() < 1e-12 && (r.depth_m - 0.012).abs() < 1e-12);
    assert!(
        r.true_theta_x_rad.is_nan() && r.true_theta_y_rad.is_nan() && r.true_yaw_rad.is_nan(),
        "a sample stored before the true angles has none: {r:?}"
    );
    // And new samples of the same session keep theirs.
    store
        .insert_telemetry(&[sample(id, 0.6)])
        .await
        .expect("insert after migration");
    let rows = store.telemetry(&id).await.expect("read back");
    assert_eq!(rows[1], sample(id, 0.6).sample);
}

#[tokio::test]
#[allow(clippy::float_cmp)] // the store's quanta read back exactly
async fn rows_of_the_last_row_per_sample_schema_are_converted_to_chunks_on_open() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("v4.db");
    // A database as release 4 left it: a row per sample, 1,200 samples of one session
    // and one of another.
    let old = store_at_migration(&path, 4).await;
    old.ensure_station("sim-1").await.expect("station");
    let new_session = || NewSession {
        station_id: "sim-1".to_owned(),
        vehicle_id: "car".to_owned(),
        owner_key_id: None,
        socket_pose: json!({}),
        scenario: None,
        target: None,
        id_tag: None,
    };
    let a = old.create_session(&new_session()).await.expect("a").id;
    let b = old.create_session(&new_session()).await.expect("b").id;
    let mut tx = old.pool().begin().await.expect("tx");
    for (id, n) in [(a, 1200_u32), (b, 1)] {
        for i in 0..n {
            // Row 7 of a has no force reading (NULL), as a NaN sample was stored.
            let fz = (i != 7).then(|| (-7560.0 + f64::from(i)) / 100.0);
            sqlx::query(
                "INSERT INTO telemetry (session_id, t_s, state, fx_n, fy_n, fz_n, tx_nm, \
                 ty_nm, tz_nm, theta_x_rad, theta_y_rad, yaw_rad, depth_m, vx_m_s, vy_m_s, \
                 vz_m_s, wx_rad_s, wy_rad_s, wz_rad_s, true_theta_x_rad, true_theta_y_rad, \
                 true_yaw_rad) VALUES (?, ?, ?, 0.5, -0.25, ?, 0.01, 0.02, 0.03, 0.008727, \
                 -0.004363, 0, 0.0125, 0, 0, 0.005, 0, 0, 0.001, 0.006981, NULL, 0.001745)",
            )
            .bind(id.to_string())
            .bind(tick(i))
            .bind(if i < 1000 {
                "plugging_in"
            } else {
                "plugging_out"
            })
            .bind(fz)
            .execute(&mut *tx)
            .await
            .expect("an old row");
        }
    }
    tx.commit().await.expect("commit");
    old.close().await;

    let store = Store::open(&path).await.expect("migrated on open");
    let rows = store.telemetry(&a).await.expect("a reads back");
    assert_eq!(rows.len(), 1200);
    for (i, r) in (0_u32..).zip(&rows) {
        assert_eq!(r.t_s, tick(i), "sample {i}");
        let phase = if i < 1000 {
            SessionState::PluggingIn
        } else {
            SessionState::PluggingOut
        };
        assert_eq!(r.phase, phase, "sample {i}");
        if i == 7 {
            assert!(r.force_n[2].is_nan());
        } else {
            assert_eq!(r.force_n[2], (-7560.0 + f64::from(i)) / 100.0, "sample {i}");
        }
        assert_eq!((r.theta_x_rad, r.true_yaw_rad), (0.008_727, 0.001_745));
        assert!(r.true_theta_y_rad.is_nan());
    }
    assert_eq!(store.telemetry(&b).await.expect("b").len(), 1);
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name LIKE 'telemetry%' \
         ORDER BY name",
    )
    .fetch_all(store.pool())
    .await
    .expect("tables");
    assert_eq!(tables, ["telemetry_chunks"], "the old table is gone");
    // And the session goes on in chunks.
    store
        .insert_telemetry(&[sample(a, tick(1200))])
        .await
        .expect("insert after the conversion");
    assert_eq!(store.telemetry(&a).await.expect("a").len(), 1201);
}

#[tokio::test]
async fn the_ocpp_outbox_keeps_a_transactions_messages_in_order_and_stops_it_once() {
    use super::ocpp::OutboxAction;
    let (store, _dir) = temp_store().await;
    let session = station_and_session(&store).await;
    let id = session.id;
    store
        .ocpp_start_transaction("sim-1", &id, "TAG-1", 120, &json!({"meterStart": 120}))
        .await
        .unwrap();
    store
        .ocpp_meter_values("sim-1", &id, 125, &json!({"n": 1}))
        .await
        .unwrap();
    assert!(
        store
            .ocpp_stop_transaction("sim-1", &id, &json!({"meterStop": 130}))
            .await
            .unwrap()
    );
    // A second stop (the session's end after the charge's end) stores nothing.
    assert!(
        !store
            .ocpp_stop_transaction("sim-1", &id, &json!({"meterStop": 999}))
            .await
            .unwrap()
    );
    let outbox = store.ocpp_outbox("sim-1").await.unwrap();
    let actions: Vec<OutboxAction> = outbox.iter().map(|m| m.action).collect();
    assert_eq!(
        actions,
        [
            OutboxAction::StartTransaction,
            OutboxAction::MeterValues,
            OutboxAction::StopTransaction
        ]
    );
    assert!(outbox.windows(2).all(|w| w[0].seq < w[1].seq));
    assert_eq!(outbox[2].payload, json!({"meterStop": 130}));
    let tx = store.ocpp_transaction(&id).await.unwrap().unwrap();
    assert_eq!((tx.meter_start_wh, tx.last_register_wh), (120, 125));
    assert!(tx.stopped && tx.transaction_id.is_none());
    assert!(
        store
            .ocpp_open_transactions("sim-1")
            .await
            .unwrap()
            .is_empty()
    );

    // The central system's id, and the sent messages leave the outbox.
    store.ocpp_set_transaction_id(&id, 77).await.unwrap();
    assert_eq!(store.ocpp_session_of("sim-1", 77).await.unwrap(), Some(id));
    assert_eq!(store.ocpp_session_of("sim-1", 78).await.unwrap(), None);
    assert_eq!(store.ocpp_attempt_failed(outbox[0].seq).await.unwrap(), 1);
    assert_eq!(store.ocpp_attempt_failed(outbox[0].seq).await.unwrap(), 2);
    store.ocpp_sent(outbox[0].seq).await.unwrap();
    let left = store.ocpp_outbox("sim-1").await.unwrap();
    assert_eq!(left.len(), 2);
    assert_eq!(left[0].action, OutboxAction::MeterValues);
}

#[tokio::test]
async fn an_ocpp_transaction_left_open_is_found_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.db");
    let id = {
        let store = Store::open(&path).await.unwrap();
        let session = station_and_session(&store).await;
        store
            .ocpp_start_transaction("sim-1", &session.id, "TAG-1", 10, &json!({}))
            .await
            .unwrap();
        store.close().await;
        session.id
    };
    let store = Store::open(&path).await.unwrap();
    let open = store.ocpp_open_transactions("sim-1").await.unwrap();
    assert_eq!(open.len(), 1);
    assert_eq!(open[0].session_id, id);
    assert_eq!(store.ocpp_outbox("sim-1").await.unwrap().len(), 1);
}

#[tokio::test]
async fn a_batch_longer_than_a_chunk_is_stored_whole_and_in_order() {
    use super::chunk::MAX_CHUNK_SAMPLES;
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    // Two full chunks and part of a third, then a second batch that fills the third.
    let n = u32::try_from(2 * MAX_CHUNK_SAMPLES + 100).unwrap();
    let all: Vec<SessionSample> = (0..n + 450)
        .map(|i| {
            let mut s = sample(id, tick(i));
            s.sample.force_n[2] = (-100.0 - f64::from(i)) / 100.0;
            s
        })
        .collect();
    let (first, second) = all.split_at(usize::try_from(n).unwrap());
    store.insert_telemetry(first).await.expect("insert");
    store.insert_telemetry(second).await.expect("insert");
    let back = store.telemetry(&id).await.expect("read");
    assert_eq!(back.len(), all.len());
    for (i, (got, sent)) in back.iter().zip(&all).enumerate() {
        assert_eq!(*got, sent.sample, "sample {i}");
    }
    let chunks: Vec<(i64, i64)> =
        sqlx::query_as("SELECT seq, samples FROM telemetry_chunks ORDER BY seq")
            .fetch_all(store.pool())
            .await
            .unwrap();
    assert_eq!(chunks, [(0, 500), (1, 500), (2, 500), (3, 50)]);
}

#[tokio::test]
#[allow(clippy::float_cmp)] // the store's quanta read back exactly
async fn values_off_the_quanta_read_back_within_half_a_quantum() {
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let mut s = sample(id, 0.123_456_7);
    s.sample.force_n = [0.123_4, -75.604_9, 1e-9];
    s.sample.theta_x_rad = 0.5_f64.to_radians();
    s.sample.depth_m = 0.034_800_4;
    store.insert_telemetry(&[s]).await.expect("insert");
    let back = store.telemetry(&id).await.expect("read")[0];
    assert_eq!(back.t_s, 0.123_457);
    assert_eq!(back.force_n, [0.12, -75.6, 0.0]);
    assert!((back.theta_x_rad - 0.5_f64.to_radians()).abs() <= 0.5e-6);
    assert_eq!(back.depth_m, 0.034_8);
}

#[tokio::test]
#[allow(clippy::float_cmp)] // the store's quanta read back exactly
async fn a_time_window_and_decimation_read_only_what_was_asked() {
    use super::telemetry::{TelemetryWindow, WindowError};
    use std::num::NonZeroU32;
    let (store, _dir) = temp_store().await;
    let id = session_in(&store, SessionState::PluggingIn).await;
    let all: Vec<SessionSample> = (0..2000).map(|i| sample(id, tick(i))).collect();
    store.insert_telemetry(&all).await.expect("insert");
    let every = |n| NonZeroU32::new(n).unwrap();

    let window = TelemetryWindow::new(Some(1.0), Some(2.0), every(1)).unwrap();
    let got = store.telemetry_window(&id, &window).await.unwrap();
    // 1.000 s to 2.000 s inclusive at 2 ms: 501 samples.
    assert_eq!(got.len(), 501);
    assert_eq!((got[0].t_s, got[500].t_s), (1.0, 2.0));

    let window = TelemetryWindow::new(Some(1.0), None, every(100)).unwrap();
    let got = store.telemetry_window(&id, &window).await.unwrap();
    let times: Vec<f64> = got.iter().map(|s| s.t_s).collect();
    assert_eq!(
        times,
        [
            1.0, 1.2, 1.4, 1.6, 1.8, 2.0, 2.2, 2.4, 2.6, 2.8, 3.0, 3.2, 3.4, 3.6, 3.8
        ]
    );

    let window = TelemetryWindow::new(None, Some(-1.0), every(1)).unwrap();
    assert!(
        store
            .telemetry_window(&id, &window)
            .await
            .unwrap()
            .is_empty()
    );
    assert_eq!(store.telemetry(&id).await.unwrap().len(), 2000);

    assert!(matches!(
        TelemetryWindow::new(Some(2.0), Some(1.0), every(1)),
        Err(WindowError::Reversed { .. })
    ));
    assert_eq!(
        TelemetryWindow::new(Some(f64::NAN), None, every(1)),
        Err(WindowError::NotFinite("from_s"))
    );
}

#[test]
fn a_session_id_reads_as_its_hex_in_debug_too() {
    let id = SessionId::parse("3f2a9c0d5b7e41a6b8c9d0e1f2a3b4c5").unwrap();
    assert_eq!(format!("{id:?}"), "3f2a9c0d5b7e41a6b8c9d0e1f2a3b4c5");
    assert_eq!(
        format!("{:?}", Some(id)),
        "Some(3f2a9c0d5b7e41a6b8c9d0e1f2a3b4c5)"
    );
}
