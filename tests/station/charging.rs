//! Real charging with the simulated station, end to end through the service: the EVSE
//! over Modbus, the car's battery behind the pilot, and every way a charge ends — the
//! target, the car full, a stop, the station's maximum, the pilot shorted (E), the EVSE
//! faulted (F), the meter lost, a car that never asks — each with the contactor open
//! before the plug leaves. Then the ways a plug-out is reached after an e-stop or a
//! robot fault while charging (a lock, an acknowledgement, the next car's recovery
//! plug-out). After every one, the simulator's truth says whether a power pin ever broke
//! with current flowing: it must never have.

use std::time::Duration;

use serde_json::Value;
use teslacharge::bay::{CarProfile, ParkedCar, Scenario};
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::store::{SessionId, SessionRow, SessionState, Store};
use teslacharge::supervisor::simulated::ModelFile;
use teslacharge::supervisor::station::{LiveMessage, StationBackend, StationLimits};
use teslacharge::supervisor::{ChargeTarget, StationConfig, StationId};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;
use tokio::time::timeout;

/// Every wait is bounded.
const BOUND: Duration = Duration::from_secs(60);

struct Bay {
    service: Service,
    store: Store,
    _dir: tempfile::TempDir,
}

async fn start(max_charge_s: f64) -> Bay {
    start_on(max_charge_s, None).await
}

/// [`start`] with the simulated station on `model` (a model file's text).
async fn start_on(max_charge_s: f64, model: Option<&str>) -> Bay {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("t.db")).await.unwrap();
    let mut station = StationConfig::simulated(StationId::parse("sim-1").unwrap());
    if let (Some(text), StationBackend::Simulated { model, .. }) = (model, &mut station.backend) {
        *model = Some(ModelFile {
            path: "model.toml".into(),
            text: text.into(),
        });
    }
    station.limits = StationLimits {
        max_charge_s,
        ..StationLimits::default()
    };
    let service = Service::start(store.clone(), vec![station], ServiceOptions::default())
        .await
        .unwrap();
    Bay {
        service,
        store,
        _dir: dir,
    }
}

fn compact_at_20() -> ParkedCar {
    ParkedCar {
        profile: CarProfile::COMPACT,
        soc_pct: 20.0,
    }
}

fn demo_at(soc_pct: f64) -> ParkedCar {
    ParkedCar {
        profile: CarProfile::DEMO,
        soc_pct,
    }
}

impl Bay {
    async fn submit(&self, car: ParkedCar, target: Option<ChargeTarget>) -> SessionId {
        let scenario = Scenario::default();
        crate::common::queue_simulated(&self.service, &self.store, scenario, car, target).await
    }

    async fn wait_for(
        &self,
        id: &SessionId,
        wanted: impl Fn(SessionState) -> bool,
    ) -> SessionState {
        crate::common::wait_for_session(&self.store, id, wanted, BOUND).await
    }

    /// One line to the simulated station's control port; its answer.
    async fn control(&self, line: &str) -> String {
        crate::common::sim_control(&self.service, line).await
    }

    async fn inject(&self, line: &str) {
        assert_eq!(self.control(line).await, "ok", "{line}");
    }

    /// What is electrically true at the EVSE.
    async fn truth(&self) -> Value {
        serde_json::from_str(&self.control("evse truth").await).unwrap()
    }

    /// Waits until the car draws power.
    async fn wait_drawing(&self) {
        timeout(BOUND, async {
            loop {
                let t = self.truth().await;
                if t["contactor_closed"] == true && t["current_a"].as_f64() > Some(1.0) {
                    return;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        })
        .await
        .expect("the car draws power");
    }

    /// Runs one session to its end: its end state and its stored result.
    async fn finish(&self, id: &SessionId) -> (SessionState, Value, Option<String>) {
        let state = self.wait_for(id, SessionState::is_terminal).await;
        let s = self.store.get_session(id).await.unwrap().unwrap();
        (state, s.result.unwrap_or(Value::Null), s.failure_reason)
    }

    /// A short charge of the demo car (2 Wh from 50 %): a session to fault, or the next.
    async fn submit_short(&self) -> SessionId {
        self.submit(demo_at(50.0), Some(ChargeTarget::EnergyWh(2.0)))
            .await
    }

    /// Runs `id` to its end and asserts that it completed, saying why not.
    async fn assert_completes(&self, id: &SessionId, after: &str) {
        let (state, result, reason) = self.finish(id).await;
        let detail = self
            .store
            .get_session(id)
            .await
            .unwrap()
            .unwrap()
            .failure_detail;
        assert_eq!(
            state,
            SessionState::Completed,
            "after {after}: {reason:?} {detail:?} {result}"
        );
    }

    async fn assert_never_under_load(&self, what: &str) {
        let t = self.truth().await;
        assert_eq!(t["broke_under_load"], 0, "{what}: {t}");
        // Held still while charging: it never started out with current flowing.
        let moved = t["moved_out_under_load_mm"].as_f64().unwrap();
        assert!(moved < 0.5, "{what}: moved {moved} mm out under load: {t}");
        assert_eq!(t["contactor_closed"], false, "{what}: {t}");
    }
}

/// A completed charge's `charging`, checked against the meter: the result's energy is
/// the register's difference (whole Wh) of what the meter's total counted.
fn charged(result: &Value, metered_wh: f64) -> &Value {
    let c = &result["charging"];
    let energy = c["energy_wh"].as_f64().expect("energy_wh");
    assert!(
        (energy - metered_wh).abs() < 1.0 + 1e-9,
        "result {energy} Wh, the meter counted {metered_wh:.2} Wh: {c}"
    );
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_end_of_charging_opens_the_contactor_before_the_plug_leaves() {
    let _one = crate::common::one_station().await;
    let bay = start(4.0).await;
    let mut metered = 0.0;
    let mut metered_since = async |bay: &Bay| {
        let total = bay.truth().await["energy_total_wh"].as_f64().unwrap();
        let delta = total - metered;
        metered = total;
        delta
    };

    // The car full: the demonstration pack from 90 % stops asking at 100 %.
    let id = bay.submit(demo_at(90.0), None).await;
    let (state, result, _) = bay.finish(&id).await;
    assert_eq!(state, SessionState::Completed, "{result}");
    let c = charged(&result, metered_since(&bay).await);
    assert_eq!(c["ended"], "car_full", "{c}");
    assert!(c["soc_end_pct"].as_f64() > Some(99.9), "{c}");
    bay.assert_never_under_load("car full").await;

    // A state-of-charge target.
    let id = bay
        .submit(demo_at(50.0), Some(ChargeTarget::SocPct(70.0)))
        .await;
    let (state, result, _) = bay.finish(&id).await;
    assert_eq!(state, SessionState::Completed, "{result}");
    let c = charged(&result, metered_since(&bay).await);
    assert_eq!(c["ended"], "target_reached", "{c}");
    let soc = c["soc_end_pct"].as_f64().unwrap();
    assert!((70.0..75.0).contains(&soc), "{c}");
    bay.assert_never_under_load("state-of-charge target").await;

    // The station's maximum: a compact car at 20 % would charge for hours.
    let id = bay.submit(compact_at_20(), None).await;
    let (state, result, _) = bay.finish(&id).await;
    assert_eq!(state, SessionState::Completed, "{result}");
    let c = charged(&result, metered_since(&bay).await);
    assert_eq!(c["ended"], "max_duration", "{c}");
    let d = c["duration_s"].as_f64().unwrap();
    assert!((4.0..6.0).contains(&d), "{c}");
    assert!(c["energy_wh"].as_u64() >= Some(5), "11 kW for 4 s: {c}");
    bay.assert_never_under_load("maximum duration").await;

    // A stop while drawing: the charge so far is kept with the aborted session.
    let id = bay.submit(compact_at_20(), None).await;
    bay.wait_drawing().await;
    let station = bay.service.supervisor().station("sim-1").unwrap();
    station.stop(id).await.unwrap();
    let (state, result, reason) = bay.finish(&id).await;
    assert_eq!(
        (state, reason.as_deref()),
        (SessionState::Aborted, Some("stopped"))
    );
    let c = charged(&result, metered_since(&bay).await);
    assert_eq!(c["ended"], "stopped", "{c}");
    bay.assert_never_under_load("stop").await;

    // Faults on the EVSE's side, while drawing: each ends the charge with its reason.
    for (fault, reason) in [
        ("cp short", "cp_short"),
        ("evse fault", "evse_fault"),
        ("meter lost", "meter_lost"),
    ] {
        let id = bay.submit(compact_at_20(), None).await;
        bay.wait_drawing().await;
        bay.inject(&format!("{fault} on")).await;
        // The contactor opens with the fault (E, F) or when the station disables (meter).
        let (state, result, _) = bay.finish(&id).await;
        bay.inject(&format!("{fault} off")).await;
        assert_eq!(state, SessionState::Completed, "{fault}: {result}");
        let c = &result["charging"];
        assert_eq!(c["ended"], "fault", "{fault}: {c}");
        assert_eq!(c["fault"]["reason"], reason, "{fault}: {c}");
        if fault != "meter lost" {
            charged(&result, metered_since(&bay).await);
        } else {
            metered_since(&bay).await;
        }
        bay.assert_never_under_load(fault).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plug_seated_but_not_seen_by_the_evse_fails_the_session_and_comes_out_unloaded() {
    let _one = crate::common::one_station().await;
    let bay = start(3600.0).await;
    // The car's pilot wire broken: the plug seats, the EVSE reads A.
    bay.inject("cp open on").await;
    let id = bay.submit(compact_at_20(), None).await;
    let (state, _, reason) = bay.finish(&id).await;
    assert_eq!(
        (state, reason.as_deref()),
        (SessionState::Failed, Some("plug_not_detected"))
    );
    let events = bay.store.session_events(&id).await.unwrap();
    let states: Vec<_> = events.iter().map(|e| e.to_state).collect();
    assert!(
        states.contains(&SessionState::PluggingOut) && states.contains(&SessionState::Retracting),
        "the plug was taken out: {states:?}"
    );
    let t = bay.truth().await;
    assert_eq!(t["pins"]["power"], false, "the plug is out: {t}");
    assert_eq!(t["energy_total_wh"], 0.0, "nothing was ever enabled: {t}");
    bay.assert_never_under_load("plug not detected").await;
    // The station is not locked: the next car charges.
    bay.inject("cp open off").await;
    let next = bay.submit(demo_at(90.0), None).await;
    let (state, result, _) = bay.finish(&next).await;
    assert_eq!(state, SessionState::Completed, "{result}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_car_that_never_asks_ends_the_charge_and_the_plug_leaves_unloaded() {
    let _one = crate::common::one_station().await;
    let bay = start(3600.0).await;
    bay.inject("car never-asks on").await;
    let id = bay.submit(compact_at_20(), None).await;
    let (state, result, _) = bay.finish(&id).await;
    assert_eq!(state, SessionState::Completed, "{result}");
    let c = &result["charging"];
    assert_eq!(c["ended"], "fault", "{c}");
    assert_eq!(c["fault"]["reason"], "car_never_asked", "{c}");
    assert_eq!(c["energy_wh"], 0, "{c}");
    let history = bay.store.session_events(&id).await.unwrap();
    let pilot: Vec<_> = history
        .iter()
        .filter_map(|e| e.cp_state.as_deref())
        .collect();
    assert!(pilot.iter().all(|cp| *cp == "B"), "never C: {pilot:?}");
    bay.assert_never_under_load("a car that never asks").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_or_a_robot_fault_while_charging_cuts_the_power_and_the_next_car_unplugs_unloaded()
{
    let _one = crate::common::one_station().await;
    let bay = start(3600.0).await;
    let station = bay.service.supervisor().station("sim-1").unwrap().clone();
    for how in ["e-stop", "protective stop"] {
        let id = bay.submit(compact_at_20(), None).await;
        bay.wait_drawing().await;
        if how == "e-stop" {
            let outcome = station.estop().await.unwrap();
            assert!(outcome.charging_off_confirmed, "{outcome:?}");
        } else {
            bay.inject("protective stop").await;
        }
        let (state, _, reason) = bay.finish(&id).await;
        let expected = if how == "e-stop" {
            (SessionState::Aborted, Some("emergency_stop"))
        } else {
            (SessionState::Failed, Some("robot_stopped"))
        };
        assert_eq!((state, reason.as_deref()), expected, "{how}");
        // The plug is still in, the power is off, the station locked.
        // The EVSE, polled after the disable, showed charging off before the session
        // ended: the simulated contactor is open.
        let t = bay.truth().await;
        assert_eq!(t["contactor_closed"], false, "{how}: {t}");
        assert_eq!(t["pins"]["power"], true, "{how}: the plug stays in: {t}");
        assert!(station.status().locked_by.is_some(), "{how}");
        station.acknowledge().await.unwrap();
        if how == "protective stop" {
            // A controller refuses to unlock a protective stop for 5 s after it.
            tokio::time::sleep(Duration::from_millis(5500)).await;
        }
        // The next car: its preparing takes the plug out of the last one, unloaded.
        let next = bay.submit(demo_at(90.0), None).await;
        bay.assert_completes(&next, how).await;
        bay.assert_never_under_load(how).await;
    }
}

/// A lost RTDE link while plugging out: the session fails with the plug in the car, the
/// station locks, and after the acknowledgement the next car's preparing reconnects
/// every driver and takes the plug out first. The fault campaign found this path
/// failing once (the recovery's plug-out over its ±120 N side-force limit at −120.4 N):
/// the new FT driver started unzeroed, so the charger's weight (2 kg, about 20 N across
/// the plug) read as a side force on top of the real one. The last free-air zero is now
/// given to the new driver (`ft::tests::a_restored_zero_is_subtracted_as_a_measured_one`);
/// this path passed here without that too, its side force being smaller.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_link_lost_while_plugging_out_leaves_the_next_car_s_recovery_its_zero() {
    let _one = crate::common::one_station().await;
    let bay = start(3600.0).await;
    let station = bay.service.supervisor().station("sim-1").unwrap().clone();
    let id = bay.submit_short().await;
    bay.wait_for(&id, |s| s == SessionState::PluggingOut).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    bay.inject("rtde drop").await;
    let (state, _, reason) = bay.finish(&id).await;
    assert_eq!(
        (state, reason.as_deref()),
        (SessionState::Failed, Some("robot_link_lost"))
    );
    let t = bay.truth().await;
    assert_eq!(t["pins"]["pe"], true, "the plug is still in the car: {t}");
    assert_eq!(station.status().locked_by, Some(id));
    station.acknowledge().await.unwrap();
    // The next car: its preparing reconnects the drivers and takes the plug out first.
    let next = bay.submit_short().await;
    bay.assert_completes(&next, "the fault").await;
    bay.assert_never_under_load("a link lost while plugging out")
        .await;
}

/// Found by the fault campaign: after a protective stop while approaching (the plug not
/// in, so nothing locks), a session posted at once failed in preparing with
/// `robot_unavailable`, because a controller refuses to unlock a protective stop for 5 s
/// after it. Preparing now waits that out (bounded); no sleep here.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_posted_just_after_a_protective_stop_waits_out_the_controller_s_5_s_rule() {
    let _one = crate::common::one_station().await;
    let bay = start(3600.0).await;
    let station = bay.service.supervisor().station("sim-1").unwrap().clone();
    let id = bay.submit_short().await;
    bay.wait_for(&id, |s| {
        !matches!(s, SessionState::Queued | SessionState::Preparing)
    })
    .await;
    bay.inject("protective stop").await;
    let (state, _, reason) = bay.finish(&id).await;
    assert_eq!(
        (state, reason.as_deref()),
        (SessionState::Failed, Some("robot_stopped"))
    );
    if station.status().locked_by.is_some() {
        station.acknowledge().await.unwrap();
    }
    let next = bay.submit_short().await;
    bay.assert_completes(&next, "the fault").await;
}

/// Found by the fault campaign: a socket jammed late in a plug-in (every friction ×4)
/// made the plug-in stop on no progress, and the back-off after it stopped on its force
/// limit, pulling the stuck plug: the arm stayed stretched, holding more than the 120 N
/// limit on the car. After the jam cleared and the lock was acknowledged, the next car's
/// recovery plug-out faulted on its first reading (`force_limit`), and the next car
/// never charged. The recovery now gives way to that load first. On the socket the
/// campaign found it on (the first identification's): on today's default socket a jam
/// that late seats the plug, and one earlier is let go of without the fix.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plug_left_stuck_under_the_arm_s_pull_is_let_go_of_before_the_recovery_plug_out() {
    let _one = crate::common::one_station().await;
    let socket = include_str!("../data/first_identification.toml");
    let bay = start_on(3600.0, Some(socket)).await;
    let station = bay.service.supervisor().station("sim-1").unwrap().clone();
    let id = bay.submit_short().await;
    // Deep in, short of seated (34.8 mm): jammed from 29.5 mm, the plug sticks short of
    // seated, where the campaign's did and the latch holds it against the arm's pull.
    // Since the improved mode tilts about the sleeves' centre of grip, a jam from 30.5 mm
    // seats (it did from 31 mm before); from 29.5 mm this test fails without the fix (the
    // recovery fails at the stuck plug), and passes with it from 29 and 29.5 mm.
    let mut live = station.subscribe();
    timeout(BOUND, async {
        loop {
            match live.recv().await {
                Ok(LiveMessage::Sample(s))
                    if s.session_id == id
                        && s.sample.phase == SessionState::PluggingIn
                        && s.sample.depth_m > 0.0295 =>
                {
                    return;
                }
                Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(e) => panic!("{e}"),
            }
        }
    })
    .await
    .expect("the plug goes in");
    bay.inject("friction 4").await;
    let (state, _, reason) = bay.finish(&id).await;
    let detail = bay
        .store
        .get_session(&id)
        .await
        .unwrap()
        .unwrap()
        .failure_detail;
    assert_eq!(state, SessionState::Failed);
    assert!(
        detail
            .as_deref()
            .is_some_and(|d| d.contains("Backing off") && d.contains("on a free-space move")),
        "the back-off stops on its force limit: {reason:?} {detail:?}"
    );
    assert_eq!(
        station.status().locked_by,
        Some(id),
        "{reason:?} {detail:?}"
    );
    // In the campaign the jam cleared 5 ms before the recovery's first reading, too
    // soon for the plug to slide; here it clears a second after the recovery starts,
    // which is the same for that reading: the arm still holds more than the limit.
    station.acknowledge().await.unwrap();
    let next = bay.submit_short().await;
    bay.wait_for(&next, |s| s != SessionState::Queued).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    bay.inject("friction 1").await;
    bay.assert_completes(&next, "a jam that left the arm pulling")
        .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shutdown_while_charging_cuts_the_power_before_the_simulated_station_goes() {
    let _one = crate::common::one_station().await;
    let bay = start(3600.0).await;
    let id = bay.submit(compact_at_20(), None).await;
    bay.wait_drawing().await;
    // Watch the EVSE's truth on one connection until the simulated station closes it
    // (the service stops it last): the last answer is what it was left at.
    let control = bay.service.simulated_addresses()[0].control;
    let watcher = tokio::spawn(async move {
        let stream = TcpStream::connect(control).await.unwrap();
        let (rd, mut wr) = stream.into_split();
        let mut lines = BufReader::new(rd).lines();
        let mut last = None;
        while wr.write_all(b"evse truth\n").await.is_ok() {
            match lines.next_line().await {
                Ok(Some(line)) => last = Some(line),
                _ => break,
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        last
    });
    let Bay {
        service, _dir: dir, ..
    } = bay;
    service.shutdown().await;
    let last = timeout(BOUND, watcher).await.unwrap().unwrap();
    let t: Value = serde_json::from_str(&last.expect("a truth before the station went")).unwrap();
    assert_eq!(t["contactor_closed"], false, "left charging: {t}");
    assert_eq!(t["pins"]["power"], true, "the plug stays in: {t}");
    // The shutdown stored the session's ending: interrupted, the station locked.
    let store = Store::open(dir.path().join("t.db")).await.unwrap();
    let s = store.get_session(&id).await.unwrap().unwrap();
    assert_eq!(
        (s.state, s.failure_reason.as_deref()),
        (SessionState::Interrupted, Some("service_stopped"))
    );
    assert_eq!(store.station_lock("sim-1").await.unwrap(), Some(id));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failures_locks_and_acknowledgements_are_logged_once_with_session_station_and_reason() {
    let _one = crate::common::one_station().await;
    let _ = crate::common::captured_logs();
    let bay = start(600.0).await;

    // A sensor that goes silent mid-plug-in: the session fails and the station locks.
    let failed = bay.submit(compact_at_20(), None).await;
    bay.wait_for(&failed, |s| s == SessionState::PluggingIn)
        .await;
    bay.inject("ft silent on").await;
    let state = bay.wait_for(&failed, SessionState::is_terminal).await;
    bay.inject("ft silent off").await;
    let row = bay.store.get_session(&failed).await.unwrap().unwrap();
    assert_eq!(state, SessionState::Failed, "{row:?}");
    let reason = row.failure_reason.expect("a reason");
    let station = bay.service.supervisor().station("sim-1").unwrap();
    let unlocked = station.acknowledge().await.unwrap();
    assert_eq!(unlocked, Some(failed));

    // A queued session stopped before it starts.
    let running = bay.submit(compact_at_20(), None).await;
    let queued = bay.submit(compact_at_20(), None).await;
    bay.wait_for(&running, |s| s != SessionState::Queued).await;
    station.stop(queued).await.unwrap();
    bay.wait_for(&queued, SessionState::is_terminal).await;
    station.estop().await.unwrap();
    bay.wait_for(&running, SessionState::is_terminal).await;

    let lines = |id: &SessionId, what: &str| -> Vec<String> {
        crate::common::log_lines_with(&id.to_string())
            .into_iter()
            .filter(|l| l.contains(what))
            .collect()
    };
    let failure = lines(&failed, "session failed");
    assert_eq!(failure.len(), 1, "{failure:#?}");
    assert!(
        failure[0].contains("WARN")
            && failure[0].contains("station=sim-1")
            && failure[0].contains(&reason),
        "{failure:?}"
    );
    let lock = lines(&failed, "station locked");
    assert_eq!(lock.len(), 1, "{lock:#?}");
    assert!(
        lock[0].contains("WARN") && lock[0].contains("station=sim-1"),
        "{lock:?}"
    );
    let ack = lines(&failed, "acknowledged");
    assert_eq!(ack.len(), 1, "{ack:#?}");
    assert!(
        ack[0].contains("INFO") && ack[0].contains("station=sim-1"),
        "{ack:?}"
    );
    for (id, reason) in [(queued, "stopped"), (running, "emergency_stop")] {
        let ended = lines(&id, "session aborted");
        assert_eq!(ended.len(), 1, "{reason}: {ended:#?}");
        assert!(
            ended[0].contains("WARN")
                && ended[0].contains("station=sim-1")
                && ended[0].contains(reason),
            "{ended:?}"
        );
    }
    bay.service.shutdown().await;
}

/// Issue 18 #3: under load, three queued sessions failed within 0.3 s on "Zeroing the
/// sensor failed: FT stream stale" — one stall of the machine emptied the queue.
/// Zeroing in free air moves nothing, so a stale stream is tried again: here the sensor
/// is silent when the session's zeroing starts and speaks again once the first attempt
/// has failed; the session completes, and the retry is logged.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stale_sensor_while_zeroing_is_tried_again_and_the_session_completes() {
    let _one = crate::common::one_station().await;
    let _ = crate::common::captured_logs();
    let bay = start(600.0).await;
    // A first session connects the drivers (a silent sensor cannot be connected to).
    let first = bay.submit(demo_at(50.0), None).await;
    let state = bay.wait_for(&first, SessionState::is_terminal).await;
    assert_eq!(state, SessionState::Completed);
    bay.inject("ft silent on").await;
    let id = bay.submit(demo_at(50.0), None).await;
    let retried = |id: &SessionId| {
        crate::common::log_lines_with(&id.to_string())
            .into_iter()
            .filter(|l| l.contains("zeroing the sensor") && l.contains("WARN"))
            .collect::<Vec<_>>()
    };
    let deadline = tokio::time::Instant::now() + BOUND;
    while retried(&id).is_empty() {
        let row = bay.store.get_session(&id).await.unwrap().unwrap();
        assert!(
            tokio::time::Instant::now() < deadline && !row.state.is_terminal(),
            "no retry: {row:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    bay.inject("ft silent off").await;
    let state = bay.wait_for(&id, SessionState::is_terminal).await;
    let row = bay.store.get_session(&id).await.unwrap().unwrap();
    assert_eq!(state, SessionState::Completed, "{row:?}");
    let lines = retried(&id);
    assert!(
        lines
            .iter()
            .all(|l| l.contains("station=sim-1") && l.contains("stale")),
        "{lines:#?}"
    );
}

/// A host busy elsewhere for a moment stops the simulated station's physics, which then
/// catches up: the robot's states and the sensor's frames that fell due meanwhile come
/// at once, as a real robot's and sensor's would wait in the host's buffers. The loop,
/// itself on time, takes the caught-up states one cycle apart, so such a stall costs the
/// session nothing — not a stale sensor (the frames due are not held back behind the
/// newest: when they were, a 40 ms stall was one, the newest frame 43 ms old) nor the
/// plug-in. (A stall of the loop's own thread is another matter: its next step is late,
/// and the loop rides through it: `a_late_robot_state_while_plugging_out_…`.) Five 40 ms
/// stalls, 300 ms apart, during plug-in.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn short_physics_stalls_while_plugging_in_are_caught_up_and_the_session_completes() {
    let _one = crate::common::one_station().await;
    let stalls = [("physics stall 40", 300); 5];
    let (bay, _) = completes_through(SessionState::PluggingIn, Duration::ZERO, &stalls).await;
    // The stalls happened: a physics tick took them.
    let timing: Value = serde_json::from_str(&bay.control("timing truth").await).unwrap();
    assert!(
        timing["physics"]["longest_tick_ms"].as_f64().unwrap() >= 40.0,
        "{timing}"
    );
}

/// What the control loops said of the moments they rode through, for session `id`.
fn ridden_through(id: &SessionId) -> Vec<String> {
    crate::common::log_lines_with(&id.to_string())
        .into_iter()
        .filter(|l| l.contains("the arm stopped for"))
        .collect()
}

/// A session on a demo car, disturbed `after` into `phase` by the control port's `lines`,
/// each followed by its pause (ms): it must complete. The bay, and the session's row.
async fn completes_through(
    phase: SessionState,
    after: Duration,
    lines: &[(&str, u64)],
) -> (Bay, SessionRow) {
    let _ = crate::common::captured_logs();
    let bay = start(600.0).await;
    let id = bay.submit(demo_at(50.0), None).await;
    bay.wait_for(&id, |s| s == phase || s.is_terminal()).await;
    tokio::time::sleep(after).await;
    for &(line, pause_ms) in lines {
        bay.inject(line).await;
        tokio::time::sleep(Duration::from_millis(pause_ms)).await;
    }
    let state = bay.wait_for(&id, SessionState::is_terminal).await;
    let row = bay.store.get_session(&id).await.unwrap().unwrap();
    assert_eq!(state, SessionState::Completed, "{row:?}");
    (bay, row)
}

/// A sensor that falls silent for a moment mid-plug-in (100 ms: its stream stale) is
/// ridden through: the loop stops the arm, waits for the sensor, and goes on from rest —
/// the same attempt, not a retry, and not the session failed and the station locked.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moment_of_sensor_silence_while_plugging_in_is_ridden_through() {
    let _one = crate::common::one_station().await;
    let silence = [("ft silent on", 100), ("ft silent off", 0)];
    let (_bay, row) = completes_through(
        SessionState::PluggingIn,
        Duration::from_millis(800),
        &silence,
    )
    .await;
    let lines = ridden_through(&row.id);
    assert!(
        lines
            .iter()
            .any(|l| l.contains("plugging_in") && l.contains("stale")),
        "{lines:#?}"
    );
}

/// A sensor silent for longer than the loop rides through (400 ms) stops the attempt; it
/// speaks again, and that attempt is retried — the arm backs off once the sensor answers
/// — rather than the session failed and the station locked. (One that stays silent still
/// fails and locks: `failures_locks_and_acknowledgements_…`.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stale_spell_while_plugging_in_costs_an_attempt_not_the_session() {
    let _one = crate::common::one_station().await;
    let silence = [("ft silent on", 400), ("ft silent off", 0)];
    let (_bay, row) = completes_through(
        SessionState::PluggingIn,
        Duration::from_millis(800),
        &silence,
    )
    .await;
    let result = row.result.as_ref().unwrap();
    assert!(
        result["plug_in"]["attempts"].as_u64().unwrap() >= 2,
        "{result}"
    );
    let retried = crate::common::log_lines_with(&row.id.to_string())
        .into_iter()
        .filter(|l| l.contains("backing off to try again"))
        .collect::<Vec<_>>();
    assert!(retried.iter().any(|l| l.contains("stale")), "{retried:#?}");
}

/// The robot's states stop for longer than the controller's step bound while the plug
/// comes out (70 ms, as behind a congested link or a host that stalled; the control
/// script's watchdog would stop the program at 100 ms): the loop's next state comes that
/// much later than the one before. The loop stops the arm and goes on from rest; the
/// plug-out does not fail and the station is not locked with the plug in the car.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_robot_state_while_plugging_out_is_ridden_through() {
    let _one = crate::common::one_station().await;
    let pause = [("rtde pause 70", 0)];
    let (_bay, row) = completes_through(
        SessionState::PluggingOut,
        Duration::from_millis(300),
        &pause,
    )
    .await;
    let lines = ridden_through(&row.id);
    assert!(
        lines
            .iter()
            .any(|l| l.contains("plugging_out") && l.contains("ms gap")),
        "{lines:#?}"
    );
}
