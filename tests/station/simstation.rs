//! A full charge with the simulated robot: `SimStation` (what `teslacharge sim serve`
//! runs) on 127.0.0.1 with ephemeral ports, the real drivers connected to it (dashboard,
//! script upload over the secondary interface, RTDE, the FT-150 on its pty or the URCap's
//! TCP streams), and the supervisor's phase loop with the control core — compared with
//! the pure simulator (`sim run`) on the same scenario and seed.
//!
//! Both carry the FT-150's serial frame time (8.3 ms) between the sensor and the loop:
//! the station on its line, the pure run as `ft_latency_s`. The two cannot agree to the
//! bit: over the wire the FT reading of a cycle often reaches the loop after that cycle's
//! robot state (it then works with the previous one, up to 10 ms older), and the wall
//! clock paces the physics. The tolerances below say how close
//! they must be: both succeed, F_z plateaus within 10 % of the 75.6 N reference of each
//! other (the tolerance for holding the reference; the plateau's median moves
//! with how long the plug is held seated), peak force within 10 N, and the
//! plug-in duration between 0.8× and 2.5× the pure simulator's. The duration is the
//! measure the link's latency moves. The improved mode is compared, from the paper's
//! 4°: the paper's z law rings against the seated plug with a few ms of link latency
//! (`sim run --ft-latency-ms 8` seats the aligned plug 1.5× slower, and 10 ms 2×; its
//! aligned plug-out plateau is 65, 60, 73 and 78 N at 0, 6, 8.3 and 14 ms), and an
//! aligned improved plug-in spends most of its samples sliding, so its median moves with
//! how long the seated plug is held (−55 N in `sim run`, −55 to −64 N over the wire).
//! Their measures over the wire say more about the machine's load than about the drivers.

use std::time::Duration;

use teslacharge::bay::{Scenario, estimated_socket};
use teslacharge::control::plug::{ControllerConfig, Mode, Phase};
use teslacharge::devices::{ControllerKind, FT_FRAME_TIME_S, FtTransport, RobotMode};
use teslacharge::drivers::ft::FtHandle;
use teslacharge::drivers::ft::serial::{SerialConfig, connect_serial};
use teslacharge::drivers::ft::tcp::{UrcapConfig, connect_urcap};
use teslacharge::drivers::ur::dashboard::DashboardClient;
use teslacharge::drivers::ur::{Ur, UrConfig, UrEndpoints};
use teslacharge::evaluation::run::{RunConfig, run};
use teslacharge::sim::robot::UrModel;
use teslacharge::sim::world::WorldConfig;
use teslacharge::simstation::station::{Fault, SimStation, SimStationConfig};
use teslacharge::store::SessionState;
use teslacharge::supervisor::plug::{
    LoopOptions, PhaseError, PhaseLoop, SampleStamp, StationGeometry,
};
use tokio::time::timeout;
use tokio_util::sync::CancellationToken;

/// Plateaus over the wire and in `sim run` agree to 10 % of the reference force.
const PLATEAU_TOLERANCE_N: f64 = 7.56;

/// Every wait is bounded: a bug fails the test instead of hanging it.
const BOUND: Duration = Duration::from_secs(20);

struct Connected {
    station: SimStation,
    ur: Ur,
    rtde: teslacharge::drivers::ur::rtde::RtdeHandle,
    ft: FtHandle,
    cancel: CancellationToken,
}

async fn bring_up(kind: ControllerKind, ft: FtTransport, scenario: Scenario) -> Connected {
    let mut cfg = SimStationConfig::ephemeral(kind);
    cfg.ft = ft;
    cfg.scenario = scenario;
    let station = timeout(BOUND, SimStation::start(cfg))
        .await
        .unwrap()
        .unwrap();
    let a = station.addresses().clone();
    let endpoints = UrEndpoints {
        rtde: a.rtde,
        secondary: a.secondary,
        dashboard: a.dashboard,
    };
    let ur = Ur::new(UrConfig::new(endpoints, kind.base_rate_hz()).unwrap()).unwrap();
    let mut dashboard: DashboardClient = timeout(BOUND, ur.dashboard()).await.unwrap().unwrap();
    dashboard.power_on().await.unwrap();
    dashboard.brake_release().await.unwrap();
    assert_eq!(dashboard.robot_mode().await.unwrap(), RobotMode::Running);
    let rtde = timeout(BOUND, ur.connect_rtde()).await.unwrap().unwrap();
    timeout(BOUND, ur.start_control_script(&rtde, BOUND))
        .await
        .unwrap()
        .unwrap();
    let cancel = CancellationToken::new();
    let ft = match ft {
        FtTransport::Serial | FtTransport::Both => {
            let path = a.ft_serial.clone().unwrap();
            timeout(
                BOUND,
                connect_serial(&SerialConfig::new(path), cancel.clone()),
            )
            .await
            .unwrap()
            .unwrap()
        }
        FtTransport::Tcp => {
            let urcap = UrcapConfig::new(a.ft_stream.unwrap(), a.ft_command.unwrap());
            timeout(BOUND, connect_urcap(&urcap, cancel.clone()))
                .await
                .unwrap()
                .unwrap()
        }
    };
    // Zero in free air, holding still, as the supervisor does before plugging in.
    timeout(BOUND, ft.zero()).await.unwrap().unwrap();
    Connected {
        station,
        ur,
        rtde,
        ft,
        cancel,
    }
}

impl Connected {
    /// The supervisor's phase loop over this station's drivers.
    fn phases(&self) -> PhaseLoop<'_> {
        PhaseLoop {
            rtde: &self.rtde,
            ft: &self.ft,
            geometry: geometry(),
            options: LoopOptions::default(),
            metrics: None,
            stamp: SampleStamp {
                phase: SessionState::PluggingIn,
                t0_s: 0.0,
            },
            truth: None,
            session: None,
        }
    }

    /// Starts a plug-in in `mode` and injects `fault` 300 ms into it; the phase's error.
    async fn plug_in_with_fault(&self, mode: Mode, fault: Fault) -> PhaseError {
        let phases = self.phases();
        let mut seq = 0;
        let fault_later = async {
            tokio::time::sleep(Duration::from_millis(300)).await;
            self.station.inject(fault);
        };
        let config = ControllerConfig::paper(mode);
        let (result, ()) = tokio::join!(
            timeout(BOUND, phases.run(config, Phase::PlugIn, &mut seq, |_| {})),
            fault_later
        );
        result
            .expect("the phase ends within the bound")
            .expect_err("the fault ends the phase")
    }
}

fn geometry() -> StationGeometry {
    StationGeometry {
        estimated_socket: estimated_socket(),
        charger_from_sensor: WorldConfig::default().sensor_from_charger.inverse(),
    }
}

/// Plug-in, a dwell, plug-out over the drivers, judged on the simulator's truth, and
/// compared with `sim run`.
async fn charge_and_compare(kind: ControllerKind, ft: FtTransport, mode: Mode, scenario: Scenario) {
    let _one = crate::common::one_station().await;
    let c = bring_up(kind, ft, scenario).await;
    let phases = c.phases();
    let config = ControllerConfig::paper(mode);
    let mut seq = 0;
    let plug_in = timeout(BOUND, phases.run(config, Phase::PlugIn, &mut seq, |_| {}))
        .await
        .unwrap()
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let truth = *c.station.truth().borrow();
    let depth_mm = truth.socket_from_plug.isometry().translation.vector.z * 1e3;
    assert!(
        (depth_mm - 34.8).abs() < 1.0 && truth.pins_engaged == 7,
        "not seated: {depth_mm} mm, {} pins",
        truth.pins_engaged
    );
    tokio::time::sleep(Duration::from_millis(200)).await;
    let plug_out = timeout(BOUND, phases.run(config, Phase::PlugOut, &mut seq, |_| {}))
        .await
        .unwrap()
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let truth = *c.station.truth().borrow();
    assert!(
        truth.socket_from_plug.isometry().translation.vector.z < 0.0 && truth.contacts == 0,
        "not clear of the socket: {truth:?}"
    );

    // The pure simulator on the same scenario.
    let mut rc = RunConfig::new(mode);
    rc.ft_latency_s = FT_FRAME_TIME_S;
    rc.world.robot = match kind {
        ControllerKind::Cb3 => UrModel::Cb3Ur10,
        ControllerKind::ESeries => UrModel::ESeriesUr10e,
    };
    let pure = run(&scenario, &rc, None).unwrap();
    assert!(pure.success, "{pure:?}");
    let (pi, po) = (pure.plug_in, pure.plug_out.unwrap());
    let within = |wire: f64, pure: f64, abs: f64| (wire - pure).abs() <= abs;
    let ratio = plug_in.duration_s / pi.duration_s;
    assert!(
        (0.8..=2.5).contains(&ratio),
        "plug-in {} s over the wire, {} s in sim run",
        plug_in.duration_s,
        pi.duration_s
    );
    let (wire_fz, pure_fz) = (plug_in.fz_plateau_n.unwrap(), pi.fz_plateau_n.unwrap());
    assert!(
        within(wire_fz, pure_fz, PLATEAU_TOLERANCE_N),
        "plug-in plateau {wire_fz} vs {pure_fz} N"
    );
    assert!(
        within(plug_in.peak_force_n, pi.peak_force_n, 10.0),
        "plug-in peak {} vs {} N",
        plug_in.peak_force_n,
        pi.peak_force_n
    );
    let (wire_fz, pure_fz) = (plug_out.fz_plateau_n.unwrap(), po.fz_plateau_n.unwrap());
    assert!(
        within(wire_fz, pure_fz, PLATEAU_TOLERANCE_N),
        "plug-out plateau {wire_fz} vs {pure_fz} N"
    );

    c.cancel.cancel();
    drop(c.ur);
    c.station.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cb3_station_charges_from_4_degrees_over_rtde_and_the_urcap_stream_like_sim_run() {
    charge_and_compare(
        ControllerKind::Cb3,
        FtTransport::Tcp,
        Mode::Improved,
        Scenario::default(),
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_e_series_station_charges_from_4_degrees_over_rtde_and_the_ft_serial_line_like_sim_run()
{
    charge_and_compare(
        ControllerKind::ESeries,
        FtTransport::Serial,
        Mode::Improved,
        Scenario::default(),
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_sensor_stops_the_phase_with_a_stale_fault_and_the_arm_at_rest() {
    let _one = crate::common::one_station().await;
    let c = bring_up(ControllerKind::Cb3, FtTransport::Tcp, Scenario::default()).await;
    let err = c
        .plug_in_with_fault(Mode::Paper, Fault::FtSilent(true))
        .await;
    assert!(matches!(err, PhaseError::Ft(_)), "{err}");
    // Asked to stop: the arm comes to rest.
    let mut state = c.rtde.state();
    let rest = timeout(BOUND, async {
        loop {
            let s = state.borrow_and_update().clone();
            if s.tcp_speed_base.iter().all(|v| v.abs() < 1e-4) {
                return s;
            }
            state.changed().await.unwrap();
        }
    })
    .await;
    assert!(rest.is_ok(), "the arm did not come to rest");
    // The station's own record, for the fault campaign: the fault, the sensor's last
    // good frame before it, and the arm no longer driven after it.
    let t = c.station.fault_truth().borrow().clone();
    assert_eq!(t.fault.as_deref(), Some("FtSilent(true)"), "{t:?}");
    assert!(t.moving_at_fault, "the plug-in was driving the arm: {t:?}");
    let last_good = t.ft_last_good_frame_s.expect("frames before the fault");
    assert!(last_good <= t.applied_s + 0.02, "{t:?}");
    let halt = t.motion_changes.first().expect("a change after the fault");
    assert!(!halt.moving && halt.t_s >= t.applied_s, "{t:?}");
    c.cancel.cancel();
    c.station.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_protective_stop_ends_the_phase_as_a_robot_stop_not_a_link_failure() {
    let _one = crate::common::one_station().await;
    let c = bring_up(ControllerKind::Cb3, FtTransport::Tcp, Scenario::default()).await;
    let err = c
        .plug_in_with_fault(Mode::Improved, Fault::ProtectiveStop)
        .await;
    assert!(
        matches!(&err, PhaseError::RobotStopped(why) if why == "protective stop"),
        "{err}"
    );
    // The link is still up, and it says so.
    assert!(c.rtde.fault().is_none());
    assert!(c.rtde.latest().is_protective_stopped());
    c.cancel.cancel();
    c.station.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_rtde_link_ends_the_phase_at_once_and_a_reconnect_starts_idle() {
    let _one = crate::common::one_station().await;
    let c = bring_up(ControllerKind::Cb3, FtTransport::Tcp, Scenario::default()).await;
    let err = c.plug_in_with_fault(Mode::Improved, Fault::RtdeDrop).await;
    assert!(matches!(err, PhaseError::Rtde(_)), "{err}");
    assert!(
        c.rtde.fault().is_some(),
        "the handle reports the link's failure"
    );
    // The script, no longer fed, stops the arm by itself.
    let mut truth = c.station.truth();
    let at_rest = timeout(BOUND, async {
        loop {
            tokio::time::sleep(Duration::from_millis(50)).await;
            let _ = truth.borrow_and_update();
            let a = *truth.borrow();
            tokio::time::sleep(Duration::from_millis(50)).await;
            let b = *truth.borrow();
            let moved = (b.socket_from_tcp.isometry().translation.vector
                - a.socket_from_tcp.isometry().translation.vector)
                .norm();
            if moved < 1e-6 {
                return;
            }
        }
    })
    .await;
    assert!(
        at_rest.is_ok(),
        "the arm did not stop after the link dropped"
    );
    // Recorded on the controller's clock: no longer driven within the script's own
    // bounds (10 stale cycles, or the watchdog's 100 ms) of the drop.
    let t = c.station.fault_truth().borrow().clone();
    assert_eq!(t.fault.as_deref(), Some("RtdeDrop"), "{t:?}");
    let halt = t.motion_changes.first().expect("a change after the drop");
    assert!(
        !halt.moving && halt.t_s >= t.applied_s && halt.t_s - t.applied_s <= 0.11,
        "{t:?}"
    );
    // A new connection starts from Idle, sequence 0: no old command is replayed.
    let rtde = timeout(BOUND, c.ur.connect_rtde()).await.unwrap().unwrap();
    let s = rtde.latest();
    assert!(s.tcp_speed_base.iter().all(|v| v.abs() < 1e-6), "{s:?}");
    c.cancel.cancel();
    c.station.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn after_a_protective_stop_is_unlocked_the_script_is_uploaded_again_and_the_arm_moves() {
    let _one = crate::common::one_station().await;
    let c = bring_up(ControllerKind::Cb3, FtTransport::Tcp, Scenario::default()).await;
    // Running: nothing to upload.
    assert!(!c.ur.ensure_control_script(&c.rtde, BOUND).await.unwrap());
    c.station.inject(Fault::ProtectiveStop);
    let mut state = c.rtde.state();
    timeout(BOUND, async {
        while !state.borrow_and_update().is_protective_stopped() {
            state.changed().await.unwrap();
        }
    })
    .await
    .unwrap();
    let mut dashboard = c.ur.dashboard().await.unwrap();
    // The controller's 5 s rule, on the station's own clock.
    assert!(dashboard.unlock_protective_stop().await.is_err());
    tokio::time::sleep(Duration::from_millis(5200)).await;
    dashboard.unlock_protective_stop().await.unwrap();
    timeout(BOUND, async {
        while state.borrow_and_update().is_protective_stopped() {
            state.changed().await.unwrap();
        }
    })
    .await
    .unwrap();
    // The protective stop ended the program: it goes up again, and motion works.
    assert!(c.ur.ensure_control_script(&c.rtde, BOUND).await.unwrap());
    let phases = c.phases();
    let mut seq = 1000;
    let plug_in = timeout(
        BOUND,
        phases.run(
            ControllerConfig::paper(Mode::Improved),
            Phase::PlugIn,
            &mut seq,
            |_| {},
        ),
    )
    .await
    .unwrap();
    assert!(plug_in.is_ok(), "{plug_in:?}");
    c.cancel.cancel();
    c.station.shutdown().await;
}

/// One question to the station's control port; its answer as JSON.
async fn ask(station: &SimStation, question: &str) -> serde_json::Value {
    use tokio::io::{AsyncBufReadExt as _, AsyncWriteExt as _};
    let stream = tokio::net::TcpStream::connect(station.addresses().control)
        .await
        .unwrap();
    let (rd, mut wr) = stream.into_split();
    wr.write_all(format!("{question}\n").as_bytes())
        .await
        .unwrap();
    let mut answer = String::new();
    timeout(BOUND, tokio::io::BufReader::new(rd).read_line(&mut answer))
        .await
        .unwrap()
        .unwrap();
    serde_json::from_str(&answer).unwrap_or_else(|e| panic!("{answer:?}: {e}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_timing_record_covers_the_station_s_threads_since_it_was_last_read() {
    let _one = crate::common::one_station().await;
    let station = timeout(
        BOUND,
        SimStation::start(SimStationConfig::ephemeral(ControllerKind::ESeries)),
    )
    .await
    .unwrap()
    .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let first = ask(&station, "timing truth").await;
    let second = ask(&station, "timing truth").await;
    let cycles = |t: &serde_json::Value| {
        t["physics"]["ticks"].as_u64().unwrap() + t["physics"]["caught_up_cycles"].as_u64().unwrap()
    };
    // 300 ms at 500 Hz is 150 cycles, however the ticks fell; the second answer covers
    // only the moment between the two questions.
    assert!(cycles(&first) >= 150, "{first}");
    assert!(cycles(&second) < cycles(&first), "{first} then {second}");
    // The sensor line handed frames over, 10 ms apart at the least at some point.
    let line = &first["line"];
    assert!(line["frames"].as_u64().unwrap() >= 20, "{first}");
    assert!(line["longest_gap_ms"].as_f64().unwrap() >= 5.0, "{first}");
    if cfg!(target_os = "linux") {
        assert!(line["gap_runnable_ms"].is_number(), "{first}");
    }
    station.shutdown().await;
}
