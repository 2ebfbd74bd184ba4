//! The supervisor over a simulated station: one task per station, the session state
//! machine through the real drivers, telemetry in SQLite and on the live stream.
//!
//! These drive the supervisor directly (as the API does, through its `StationHandle`);
//! the HTTP layer's own tests are in `api.rs` and `api_e2e.rs` beside this file.

use std::time::Duration;

use teslacharge::bay::{CarProfile, ParkedCar, Scenario};
use teslacharge::control::Positive;
use teslacharge::control::motion::MAX_COUNTER_TURN_RAD;
use teslacharge::control::plug::{ControllerConfig, Mode};
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::store::params::Provenance;
use teslacharge::store::{SessionId, SessionState, Store, TelemetrySample, WriterConfig};
use teslacharge::supervisor::station::{LiveMessage, StationLimits, StopOutcome};
use teslacharge::supervisor::{
    ChargeTarget, CycleRecorder, LoopMetrics, StationConfig, StationHandle, StationId, Supervisor,
};
use tokio::sync::broadcast::error::TryRecvError;

/// Every wait is bounded: a bug fails the test instead of hanging it.
const BOUND: Duration = Duration::from_secs(60);

/// The library's service over one simulated station, and a recorder of every cycle.
struct Harness {
    service: Service,
    store: Store,
    supervisor: Supervisor,
    /// The loops' metrics, with the recorder attached.
    metrics: LoopMetrics,
    recorder: CycleRecorder,
    _dir: tempfile::TempDir,
}

async fn start() -> Harness {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("t.db")).await.unwrap();
    let recorder = CycleRecorder::new(1 << 20);
    let options = ServiceOptions {
        telemetry: WriterConfig {
            batch_interval: Duration::from_millis(50),
            ..WriterConfig::default()
        },
        metrics: LoopMetrics::default().with_recorder(recorder.clone()),
        ..ServiceOptions::default()
    };
    let station = StationConfig::simulated(StationId::parse("sim-1").unwrap());
    let service = Service::start(store.clone(), vec![station], options)
        .await
        .unwrap();
    Harness {
        supervisor: service.supervisor().clone(),
        metrics: service.metrics().clone(),
        store,
        service,
        recorder,
        _dir: dir,
    }
}

/// The car behind the socket and where its charge ends.
#[derive(Debug, Clone, Copy)]
struct Charge {
    car: ParkedCar,
    target: Option<ChargeTarget>,
}

impl Charge {
    /// The demonstration pack, to 1 Wh: about a third of a second at 11 kW.
    fn quick() -> Self {
        Self {
            car: ParkedCar::default(),
            target: Some(ChargeTarget::EnergyWh(1.0)),
        }
    }

    /// A compact car at 20 % with no target: it charges for hours, until stopped.
    fn long() -> Self {
        Self {
            car: ParkedCar {
                profile: CarProfile::COMPACT,
                soc_pct: 20.0,
            },
            target: None,
        }
    }
}

impl Harness {
    fn station(&self) -> &StationHandle {
        self.supervisor.station("sim-1").unwrap()
    }

    async fn submit(&self, scenario: Scenario, charge: Charge) -> SessionId {
        crate::common::queue_simulated(
            &self.service,
            &self.store,
            scenario,
            charge.car,
            charge.target,
        )
        .await
    }

    async fn wait_for(
        &self,
        id: &SessionId,
        wanted: impl Fn(SessionState) -> bool,
    ) -> SessionState {
        crate::common::wait_for_session(&self.store, id, wanted, BOUND).await
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_runs_through_every_state_to_completed_with_telemetry_and_live_samples() {
    let _one = crate::common::one_station().await;
    let svc = start().await;
    let mut live = svc.station().subscribe();
    let id = svc.submit(Scenario::default(), Charge::quick()).await;
    let state = svc.wait_for(&id, SessionState::is_terminal).await;
    let session = svc.store.get_session(&id).await.unwrap().unwrap();
    assert_eq!(
        state,
        SessionState::Completed,
        "{:?} {:?}",
        session.failure_reason,
        session.failure_detail
    );

    // The history is the nominal path, in order; while charging, the control pilot's
    // changes: the car seen (B), asking and drawing (C), and the contactor open (B)
    // before plug-out.
    let events = svc.store.session_events(&id).await.unwrap();
    let pilot: Vec<_> = events
        .iter()
        .filter_map(|e| e.cp_state.as_deref())
        .collect();
    assert_eq!(pilot, ["B", "C", "B"], "{events:?}");
    let history: Vec<_> = events
        .iter()
        .filter(|e| e.cp_state.is_none())
        .map(|e| e.to_state)
        .collect();
    use SessionState as S;
    assert_eq!(
        history,
        [
            S::Queued,
            S::Preparing,
            S::Approaching,
            S::PluggingIn,
            S::Charging,
            S::PluggingOut,
            S::Retracting,
            S::Completed
        ]
    );

    // The result carries the measures; the plateau is the simulator's for the same car.
    let result = session.result.unwrap();
    // The charge: to the 1 Wh target on the meter's register, the car fuller.
    let c = &result["charging"];
    assert_eq!(c["ended"], "target_reached", "{c}");
    let energy = c["energy_wh"].as_u64().unwrap();
    assert!((1..=3).contains(&energy), "{c}");
    let (soc0, soc1) = (
        c["soc_start_pct"].as_f64().unwrap(),
        c["soc_end_pct"].as_f64().unwrap(),
    );
    assert!((soc0 - 50.0).abs() < 1e-9, "{c}");
    // 1 Wh of AC into a 10 Wh pack at 90 % efficiency is 9 % of charge; the register
    // counts whole Wh, so up to a little under 2 Wh flowed.
    assert!(soc1 - soc0 >= 8.5 && soc1 - soc0 < 20.0, "{c}");
    let fz = result["plug_in"]["fz_plateau_n"].as_f64().unwrap();
    crate::common::assert_plug_in_plateau_as_simulated(fz);
    let ax = result["plug_in"]["final_angle_error_deg"]["x"]
        .as_f64()
        .unwrap();
    assert!(ax.abs() < 2.0, "final θx {ax}°");

    // Telemetry: every phase's samples are stored, the plug-in plateau agrees.
    tokio::time::sleep(Duration::from_millis(300)).await; // one batch interval and more
    let rows = svc.store.telemetry(&id).await.unwrap();
    let plug_in: Vec<_> = rows.iter().filter(|r| r.phase == S::PluggingIn).collect();
    assert!(plug_in.len() > 100, "{} plug-in rows", plug_in.len());
    assert!(rows.iter().any(|r| r.phase == S::PluggingOut));
    assert!(rows.windows(2).all(|w| w[0].t_s <= w[1].t_s));

    // A simulated station knows the true socket: each sample carries the plug's angles
    // against it beside those against the estimate. Plug-in starts aligned with the
    // estimate, so 4° off the true socket on both axes, and ends as the result says.
    assert!(rows.iter().all(|r| r.true_theta_x_rad.is_finite()
        && r.true_theta_y_rad.is_finite()
        && r.true_yaw_rad.is_finite()));
    let deg = |r: f64| r.to_degrees();
    let first = plug_in[0];
    assert!(
        deg(first.theta_x_rad.hypot(first.theta_y_rad)) < 0.5,
        "against the estimate: {first:?}"
    );
    for true_angle in [first.true_theta_x_rad, first.true_theta_y_rad] {
        assert!(
            (deg(true_angle).abs() - 4.0).abs() < 0.5,
            "against the true socket: {first:?}"
        );
    }
    let last = plug_in[plug_in.len() - 1];
    assert!(
        (deg(last.true_theta_x_rad) - ax).abs() < 0.5,
        "last plug-in sample {:.2}° vs the result's {ax:.2}°",
        deg(last.true_theta_x_rad)
    );

    // The bench recorder saw every cycle the metrics counted, one loop run per motion
    // phase (approach, plug-in, plug-out, retract), and every published sample.
    let cycles = svc.recorder.take_cycles();
    let counted = svc
        .metrics
        .cycles
        .get_or_create(&LoopMetrics::label("sim-1"))
        .get();
    assert_eq!(cycles.len() as u64, counted);
    assert_eq!(
        svc.recorder.begin_run(),
        4,
        "four loop runs before this one"
    );
    assert!(cycles.windows(2).all(|w| w[0].run <= w[1].run));
    assert!(cycles.iter().all(|c| c.received_at <= c.woke_at
        && c.woke_at <= c.written_at
        && c.controller_dt_s > 0.0));
    let published = svc.recorder.take_published();
    assert!(
        published.len() >= rows.len(),
        "{} published",
        published.len()
    );
    assert!(published.iter().all(|p| p.session_id == id));
    assert_eq!(svc.recorder.overflowed(), 0);

    // The live stream saw state changes and samples of this session.
    let (mut samples, mut states) = (0, Vec::new());
    loop {
        match live.try_recv() {
            Ok(LiveMessage::Sample(s)) => {
                assert_eq!(s.session_id, id);
                samples += 1;
            }
            Ok(LiveMessage::State(c)) => states.push(c.to),
            Ok(LiveMessage::Charging(_)) => {}
            Err(TryRecvError::Lagged(_)) => {}
            Err(_) => break,
        }
    }
    assert!(samples > 0);
    assert!(
        states.contains(&S::PluggingIn) && states.contains(&S::Completed),
        "{states:?}"
    );
    svc.service.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_while_charging_plugs_out_and_ends_aborted_and_a_queued_stop_never_moves() {
    let _one = crate::common::one_station().await;
    let svc = start().await;
    let first = svc.submit(Scenario::default(), Charge::long()).await;
    let second = svc.submit(Scenario::default(), Charge::quick()).await;
    svc.wait_for(&first, |s| s == SessionState::Charging).await;
    assert_eq!(
        svc.station().status().queued,
        1,
        "the second waits its turn"
    );
    assert_eq!(
        svc.station().status().current.map(|c| c.session_id),
        Some(first)
    );
    assert_eq!(
        svc.station().stop(second).await.unwrap(),
        StopOutcome::AbortedWhileQueued
    );
    assert_eq!(
        svc.station().stop(first).await.unwrap(),
        StopOutcome::Stopping
    );
    let state = svc.wait_for(&first, SessionState::is_terminal).await;
    assert_eq!(state, SessionState::Aborted);
    let history: Vec<_> = svc
        .store
        .session_events(&first)
        .await
        .unwrap()
        .into_iter()
        .map(|e| e.to_state)
        .collect();
    assert!(
        history.contains(&SessionState::PluggingOut) && history.contains(&SessionState::Retracting)
    );
    let second_history = svc.store.session_events(&second).await.unwrap();
    assert_eq!(
        second_history
            .iter()
            .map(|e| e.to_state)
            .collect::<Vec<_>>(),
        [SessionState::Queued, SessionState::Aborted]
    );
    svc.service.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_while_plugging_in_aborts_at_once_locks_the_station_and_the_next_session_takes_the_plug_out_first()
 {
    let _one = crate::common::one_station().await;
    let svc = start().await;
    let id = svc.submit(Scenario::default(), Charge::quick()).await;
    svc.wait_for(&id, |s| s == SessionState::PluggingIn).await;
    // Well into the insertion (it takes 2–3 s): the plug is in the socket.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let outcome = svc.station().estop().await.unwrap();
    assert_eq!(outcome.aborted_session, Some(id));
    let session = svc.store.get_session(&id).await.unwrap().unwrap();
    assert_eq!(session.state, SessionState::Aborted);
    assert_eq!(session.failure_reason.as_deref(), Some("emergency_stop"));
    assert_eq!(svc.station().status().locked_by, Some(id));
    assert!(
        svc.station().reserve().is_err(),
        "a locked station takes no order"
    );
    assert_eq!(svc.station().acknowledge().await.unwrap(), Some(id));
    // The plug was left where the e-stop caught it: the next session takes it out of the
    // last car first (the simulated bay refuses a new car otherwise), then charges.
    let next = svc.submit(Scenario::default(), Charge::quick()).await;
    let state = svc.wait_for(&next, SessionState::is_terminal).await;
    let session = svc.store.get_session(&next).await.unwrap().unwrap();
    assert_eq!(
        state,
        SessionState::Completed,
        "{:?}",
        session.failure_detail
    );
    svc.service.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_plug_in_backs_off_and_tries_again_from_the_estimate_then_past_it_keeping_the_slide()
 {
    // 5.1 mm off, beyond what the chamfer takes up, with the search and the slide towards
    // the hole off and a 2.5 s budget: the first attempt rests on the car's body beside the
    // mouth and times out.
    let _one = crate::common::one_station().await;
    let svc = start().await;
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    let p = |name, v| Positive::new(name, v).unwrap();
    cfg.search.trigger_s = p("trigger_s", 1e3);
    cfg.search.cop_start_m = p("cop_start_m", 1.0);
    cfg.search.cop_full_m = p("cop_full_m", 2.0);
    cfg.limits.phase_timeout_s = p("phase_timeout_s", 2.5);
    let set = svc
        .store
        .insert_parameter_set("no search", Provenance::Operator, &cfg)
        .await
        .unwrap();
    svc.store.activate_parameter_set(set.id).await.unwrap();
    let missed = Scenario {
        angle_x_deg: 0.0,
        angle_y_deg: 0.0,
        offset_mm: [3.0, 4.2],
        ..Scenario::default()
    };
    let id = svc.submit(missed, Charge::quick()).await;
    svc.wait_for(&id, SessionState::is_terminal).await;
    let session = svc.store.get_session(&id).await.unwrap().unwrap();
    // Each attempt slides the face a little on the car's paint and the retry keeps that,
    // so a later attempt may find the mouth (on this machine the third usually did); if
    // none does, the session fails on the last attempt's own limit — its time budget, no
    // progress or a turn away from the socket, or a force or torque limit (the station
    // runs in real time, so runs differ) — with the arm backed out.
    let attempts = match session.state {
        SessionState::Completed => {
            let result = session.result.as_ref().unwrap();
            result["plug_in"]["attempts"].as_u64().unwrap()
        }
        SessionState::Failed => {
            let reason = session.failure_reason.as_deref();
            assert!(
                matches!(
                    reason,
                    Some("phase_timeout" | "no_progress" | "turned_away")
                ),
                "{reason:?}: {:?}",
                session.failure_detail
            );
            // Every attempt the station allows.
            u64::from(StationLimits::default().plug_in_retries) + 1
        }
        other => panic!("ended {other:?}: {:?}", session.failure_detail),
    };
    assert!(attempts >= 2, "seated at the first attempt");
    assert_eq!(svc.station().status().locked_by, None);

    // Between the attempts the arm came back to the standoff, at the estimate's
    // orientation, before pressing again.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let rows = svc.store.telemetry(&id).await.unwrap();
    let plug_in: Vec<_> = rows
        .iter()
        .filter(|r| r.phase == SessionState::PluggingIn)
        .collect();
    let tilt = |r: &TelemetrySample| r.theta_x_rad.hypot(r.theta_y_rad).to_degrees();
    // Each attempt's start: the first row pressing harder than 20 N; the arm's pose just
    // before it, the last row in free air at the standoff.
    // Each attempt's end: its last row pressing harder than 20 N.
    let mut starts = Vec::new();
    let mut ends = Vec::new();
    let mut last_free: Option<&TelemetrySample> = None;
    let mut last_pressing: Option<&TelemetrySample> = None;
    let mut pressing = false;
    for r in &plug_in {
        if r.force_n[2] < -20.0 {
            if !pressing {
                starts.push((last_free.map(&tilt), r.t_s));
            }
            pressing = true;
            last_pressing = Some(r);
        } else if r.depth_m <= -0.007 {
            if pressing {
                ends.push(last_pressing.map(&tilt));
            }
            pressing = false;
            last_free = Some(r);
        }
    }
    // The face resting on the body turned the charger (about 17° here): what a retry
    // must not start from.
    let turned = plug_in.iter().map(|r| tilt(r)).fold(0.0_f64, f64::max);
    assert!(turned > 1.0, "the failed attempt turned only {turned}°");
    assert_eq!(
        starts.len() as u64,
        attempts,
        "one press per attempt: {starts:?}"
    );
    // The first retry starts at the estimate's orientation; a second one past it, as far
    // as the attempt before it had turned away, but at most MAX_COUNTER_TURN_RAD.
    let max_counter_deg = MAX_COUNTER_TURN_RAD.to_degrees();
    for (i, (before, _)) in starts.iter().enumerate().skip(1) {
        let before = before.expect("free air before the attempt");
        if i == 1 {
            assert!(
                before < 0.1,
                "the first retry started {before}° from the estimate"
            );
        } else {
            let failed = ends[i - 1].expect("the attempt before pressed");
            let expected = failed.min(max_counter_deg);
            assert!(
                (before - expected).abs() < 0.3,
                "retry {i} started {before}° from the estimate, the attempt before ended \
                 {failed}° from it: {ends:?}"
            );
        }
    }
}
