//! The real RTDE driver against the simulated controller's RTDE server over 127.0.0.1
//! (port 0): negotiation, frequencies, values, registers, ownership, faults, pause/start,
//! reconnection. Every wait is bounded by [`WAIT`]; nothing asserts on timing figures.

// RTDE carries IEEE doubles bit for bit: exact equality is the property under test.
#![allow(clippy::float_cmp)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use nalgebra::Vector3;
use teslacharge::devices::ControllerKind;
use teslacharge::drivers::link::LinkError;
use teslacharge::drivers::ur::rtde::client::{CB3_FREQUENCY_HZ, E_SERIES_FREQUENCY_HZ};
use teslacharge::drivers::ur::rtde::variables::Direction;
use teslacharge::drivers::ur::rtde::{
    Backoff, LinkStatus, ProtocolVersion, RegisterLayout, RobotState, RtdeConfig, RtdeError,
    RtdeHandle, ScriptCommand, Value, connect, connect_with_retry,
};
use teslacharge::frames::{Base, Twist};
use teslacharge::simstation::rtde_server::{
    ControllerSnapshot, RegisterStore, ServerConfig, run_idle_clock, serve,
};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::timeout;
use tokio_util::sync::CancellationToken;

/// Generous bound on every wait.
const WAIT: Duration = Duration::from_secs(10);

/// A simulated controller on 127.0.0.1:0 with its clock.
struct Station {
    addr: SocketAddr,
    snapshots: watch::Sender<ControllerSnapshot>,
    registers: Arc<RegisterStore>,
    /// Stops the server (closing every connection).
    server_cancel: CancellationToken,
    /// Stops the controller clock only.
    clock_cancel: CancellationToken,
    server: JoinHandle<std::io::Result<()>>,
}

impl Station {
    async fn start(config: ServerConfig) -> Self {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        Self::on(listener, config, Arc::new(RegisterStore::new()))
    }

    fn on(listener: TcpListener, config: ServerConfig, registers: Arc<RegisterStore>) -> Self {
        let addr = listener.local_addr().unwrap();
        let (snapshots, rx) = watch::channel(ControllerSnapshot::default());
        let server_cancel = CancellationToken::new();
        let clock_cancel = server_cancel.child_token();
        let server = tokio::spawn(serve(
            listener,
            config,
            rx,
            registers.clone(),
            server_cancel.clone(),
        ));
        tokio::spawn(run_idle_clock(
            snapshots.clone(),
            config.kind,
            clock_cancel.clone(),
        ));
        Self {
            addr,
            snapshots,
            registers,
            server_cancel,
            clock_cancel,
            server,
        }
    }

    async fn stop(self) {
        self.server_cancel.cancel();
        timeout(WAIT, self.server).await.unwrap().unwrap().unwrap();
    }
}

fn config() -> RtdeConfig {
    RtdeConfig {
        reply_timeout: Duration::from_secs(3),
        // Generous: the test machine is shared; the timeout test sets its own.
        receive_timeout: Some(Duration::from_secs(3)),
        ..RtdeConfig::default()
    }
}

async fn client(station: &Station) -> RtdeHandle {
    client_with(station, &config()).await
}

async fn client_with(station: &Station, cfg: &RtdeConfig) -> RtdeHandle {
    timeout(WAIT, connect(station.addr, cfg))
        .await
        .unwrap()
        .unwrap()
}

/// The next `n` states, each newer than the last.
async fn next_states(handle: &RtdeHandle, n: usize) -> Vec<RobotState> {
    let mut rx = handle.state();
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        timeout(WAIT, rx.changed()).await.unwrap().unwrap();
        out.push(rx.borrow_and_update().clone());
    }
    out
}

/// Waits until the controller's register store satisfies `pred`.
async fn until_registers(regs: &RegisterStore, pred: impl Fn(&RegisterStore) -> bool) {
    timeout(WAIT, async {
        while !pred(regs) {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    })
    .await
    .expect("the registers never got there");
}

fn assert_increasing(states: &[RobotState]) {
    for w in states.windows(2) {
        assert!(
            w[1].controller_time_s > w[0].controller_time_s,
            "timestamps {} then {}",
            w[0].controller_time_s,
            w[1].controller_time_s
        );
        assert!(w[1].received_at >= w[0].received_at);
    }
}

#[tokio::test]
async fn e_series_controller_negotiates_v2_and_streams_at_500_hz() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let h = client(&station).await;
    let info = h.info();
    assert_eq!(info.protocol, ProtocolVersion::V2);
    assert_eq!(info.controller_version.major, 5);
    assert!((info.frequency_hz - E_SERIES_FREQUENCY_HZ).abs() < f64::EPSILON);
    assert_eq!(info.output_recipe.id(), 1);
    assert_eq!(info.input_recipe.id(), 1);
    let states = next_states(&h, 20).await;
    assert_increasing(&states);
    // 500 Hz: consecutive packages are whole multiples of 2 ms apart on the controller.
    for w in states.windows(2) {
        let periods = (w[1].controller_time_s - w[0].controller_time_s) * 500.0;
        assert!((periods - periods.round()).abs() < 1e-6 && periods.round() >= 1.0);
    }
    assert!(h.stats().packages >= 20);
    station.stop().await;
}

#[tokio::test]
async fn cb3_controller_gets_125_hz() {
    let station = Station::start(ServerConfig::new(ControllerKind::Cb3)).await;
    let h = client(&station).await;
    assert_eq!(h.info().controller_version.major, 3);
    assert!((h.info().frequency_hz - CB3_FREQUENCY_HZ).abs() < f64::EPSILON);
    let states = next_states(&h, 5).await;
    assert_increasing(&states);
    for w in states.windows(2) {
        let periods = (w[1].controller_time_s - w[0].controller_time_s) * 125.0;
        assert!((periods - periods.round()).abs() < 1e-6 && periods.round() >= 1.0);
    }
    station.stop().await;
}

#[tokio::test]
async fn falls_back_to_v1_when_the_controller_refuses_v2() {
    let station = Station::start(ServerConfig {
        kind: ControllerKind::Cb3,
        max_protocol: ProtocolVersion::V1,
    })
    .await;
    let h = client(&station).await;
    assert_eq!(h.info().protocol, ProtocolVersion::V1);
    assert_eq!(
        h.info().output_recipe.id(),
        0,
        "v1 output recipes have no id"
    );
    assert_increasing(&next_states(&h, 3).await);
    // Inputs work in v1 too.
    h.send_stop(3, 1.5).await.unwrap();
    until_registers(&station.registers, |r| r.input_int(25) == Some(3)).await;
    station.stop().await;
}

#[tokio::test]
async fn states_carry_the_values_the_server_was_given() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let h = client(&station).await;
    let q = [3.0, -1.5, 1.55, -0.05, 1.5, 0.25];
    let pose = [0.7, 0.15, 0.6, 0.0, 1.5, 0.0];
    station.snapshots.send_modify(|s| {
        s.actual_q_rad = q;
        s.tcp_pose_base = pose;
        s.tcp_speed_base = [0.01, 0.0, -0.02, 0.0, 0.0, 0.1];
        s.safety_mode = 3;
        s.safety_status_bits = 1 << 2;
        s.speed_scaling = 0.5;
        s.output_int_registers[24] = 41;
        s.output_int_registers[25] = 2;
        s.output_double_registers[24] = 12.5;
    });
    let mut rx = h.state();
    let s = timeout(WAIT, rx.wait_for(|s| s.ack_sequence == 41))
        .await
        .unwrap()
        .unwrap()
        .clone();
    assert_eq!(s.q_rad, q);
    assert_eq!(s.tcp_pose_base, pose);
    assert!((s.tcp_twist_base().angular_rad_s.z - 0.1).abs() < 1e-15);
    assert_eq!(s.script_status, 2);
    assert!((s.script_heartbeat_s - 12.5).abs() < 1e-12);
    assert!((s.speed_scaling - 0.5).abs() < 1e-12);
    assert!(
        s.is_protective_stopped(),
        "a protective stop is state, not an error"
    );
    assert!(!s.can_move());
    assert!(h.fault().is_none());
    assert_increasing(&next_states(&h, 10).await);
    station.stop().await;
}

#[tokio::test]
async fn commands_land_in_the_controller_input_registers() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let regs = station.registers.clone();
    // Stale values from an earlier client: the new connection overwrites them with Idle.
    assert!(regs.write("input_int_register_24", Value::Int32(1)));
    assert!(regs.write("input_double_register_24", Value::Double(0.3)));
    let h = client(&station).await;
    until_registers(&regs, |r| {
        r.input_int(24) == Some(ScriptCommand::Idle.code())
            && r.input_int(25) == Some(0)
            && r.input_double(24) == Some(0.0)
    })
    .await;

    let twist = Twist::<Base>::new(
        Vector3::new(0.01, -0.02, 0.03),
        Vector3::new(0.0, 0.1, -0.2),
    );
    h.send_speed(7, &twist, 0.5).await.unwrap();
    let l = RegisterLayout::default();
    until_registers(&regs, |r| r.input_int(25) == Some(7)).await;
    assert_eq!(regs.input_int(24), Some(ScriptCommand::Speed.code()));
    let speeds: Vec<f64> = (24..30).map(|n| regs.input_double(n).unwrap()).collect();
    assert_eq!(speeds, [0.01, -0.02, 0.03, 0.0, 0.1, -0.2]);
    assert_eq!(regs.input_double(30), Some(0.5));
    assert_eq!(
        regs.owner(&l.sequence()),
        Some(teslacharge::simstation::rtde_server::Owner::Client(1))
    );

    h.send_stop(8, 2.0).await.unwrap();
    until_registers(&regs, |r| r.input_int(25) == Some(8)).await;
    assert_eq!(regs.input_int(24), Some(ScriptCommand::Stop.code()));
    assert_eq!(regs.input_double(30), Some(2.0));
    assert_eq!(regs.input_double(24), Some(0.0));

    // Refused before anything is sent.
    let bad = Twist::<Base>::new(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros());
    let e = h.send_speed(9, &bad, 0.5).await.unwrap_err();
    assert!(matches!(e, RtdeError::InvalidCommand { .. }) && !e.is_link_failure());
    assert!(matches!(
        h.send_stop(9, 0.0).await,
        Err(RtdeError::InvalidCommand { .. })
    ));
    assert_eq!(regs.input_int(25), Some(8));
    station.stop().await;
}

#[tokio::test]
async fn a_second_client_on_the_same_input_registers_gets_in_use() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let first = client(&station).await;
    let second = timeout(WAIT, connect(station.addr, &config()))
        .await
        .unwrap();
    match second {
        Err(RtdeError::InUse { name }) => assert_eq!(name, "input_int_register_24"),
        other => panic!("expected IN_USE, got {other:?}"),
    }
    // Other registers are free.
    let other_layout = RtdeConfig {
        registers: RegisterLayout::new(32).unwrap(),
        ..config()
    };
    let third = client_with(&station, &other_layout).await;
    // Once the first client leaves, its registers are free again.
    first.shutdown().await.unwrap();
    let again = timeout(
        WAIT,
        connect_with_retry(
            station.addr,
            &config(),
            Backoff {
                initial: Duration::from_millis(20),
                max: Duration::from_millis(200),
                max_attempts: Some(50),
            },
            &CancellationToken::new(),
        ),
    )
    .await
    .unwrap();
    assert!(again.is_ok(), "{again:?}");
    drop(third);
    station.stop().await;
}

#[tokio::test]
async fn a_register_owned_by_a_fieldbus_adapter_is_in_use() {
    let station = Station::start(ServerConfig::new(ControllerKind::Cb3)).await;
    assert!(
        station
            .registers
            .reserve_for_adapter("input_double_register_27")
    );
    let r = timeout(WAIT, connect(station.addr, &config()))
        .await
        .unwrap();
    assert!(
        matches!(&r, Err(RtdeError::InUse { name }) if name == "input_double_register_27"),
        "{r:?}"
    );
    station.stop().await;
}

#[tokio::test]
async fn an_unknown_output_is_a_typed_not_found_and_known_extras_stream() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let unknown = RtdeConfig {
        extra_outputs: vec!["actual_TCP_force".into(), "no_such_variable".into()],
        ..config()
    };
    let r = timeout(WAIT, connect(station.addr, &unknown))
        .await
        .unwrap();
    match r {
        Err(RtdeError::NotFound { name, direction }) => {
            assert_eq!(name, "no_such_variable");
            assert_eq!(direction, Direction::Output);
        }
        other => panic!("expected NOT_FOUND, got {other:?}"),
    }
    // An input name is not an output either.
    let input_as_output = RtdeConfig {
        extra_outputs: vec!["speed_slider_fraction".into()],
        ..config()
    };
    let r = timeout(WAIT, connect(station.addr, &input_as_output))
        .await
        .unwrap();
    assert!(matches!(r, Err(RtdeError::NotFound { .. })), "{r:?}");

    let extras = RtdeConfig {
        extra_outputs: vec!["joint_temperatures".into(), "input_int_register_24".into()],
        ..config()
    };
    let h = client_with(&station, &extras).await;
    let s = next_states(&h, 1).await.remove(0);
    assert_eq!(
        s.extra,
        [
            Value::Vector6d([35.0; 6]),
            Value::Int32(ScriptCommand::Idle.code())
        ]
    );
    station.stop().await;
}

#[tokio::test]
async fn the_server_closing_the_socket_is_a_link_error_at_once() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let h = client(&station).await;
    let mut rx = h.state();
    station.stop().await;
    let status = timeout(WAIT, h.closed()).await.unwrap();
    assert!(
        matches!(
            status,
            LinkStatus::Failed(RtdeError::Link(LinkError::Closed { .. }))
        ),
        "{status:?}"
    );
    // The state channel is closed, so a supervisor waiting on it wakes at once.
    while timeout(WAIT, rx.changed()).await.unwrap().is_ok() {
        rx.borrow_and_update();
    }
    let e = h.send_speed(1, &Twist::zero(), 0.5).await.unwrap_err();
    assert!(
        matches!(e, RtdeError::Link(LinkError::Closed { .. })) && e.is_link_failure(),
        "{e:?}"
    );
    assert!(matches!(
        h.fault(),
        Some(RtdeError::Link(LinkError::Closed { .. }))
    ));
}

#[tokio::test]
async fn no_package_within_the_receive_timeout_is_a_link_timeout() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let cfg = RtdeConfig {
        receive_timeout: Some(Duration::from_millis(300)),
        ..config()
    };
    let h = client_with(&station, &cfg).await;
    next_states(&h, 2).await;
    station.clock_cancel.cancel(); // the controller stops producing cycles
    let status = timeout(WAIT, h.closed()).await.unwrap();
    match status {
        LinkStatus::Failed(RtdeError::ReceiveTimeout { waited, period }) => {
            assert_eq!(waited, Duration::from_millis(300));
            assert_eq!(period, Duration::from_millis(2));
        }
        other => panic!("expected a receive timeout, got {other:?}"),
    }
    station.stop().await;
}

#[tokio::test]
async fn pause_and_start_can_be_repeated() {
    let station = Station::start(ServerConfig::new(ControllerKind::ESeries)).await;
    let cfg = RtdeConfig {
        receive_timeout: Some(Duration::from_millis(300)),
        ..config()
    };
    let h = client_with(&station, &cfg).await;
    for _ in 0..3 {
        timeout(WAIT, h.pause()).await.unwrap().unwrap();
        timeout(WAIT, h.pause()).await.unwrap().unwrap();
        assert!(matches!(
            h.send_stop(1, 1.0).await,
            Err(RtdeError::NotStreaming)
        ));
        // Longer than the receive timeout: no fault while paused.
        tokio::time::sleep(Duration::from_millis(450)).await;
        assert!(h.fault().is_none(), "{:?}", h.fault());
        let before = h.latest().controller_time_s;
        timeout(WAIT, h.start()).await.unwrap().unwrap();
        timeout(WAIT, h.start()).await.unwrap().unwrap();
        let mut rx = h.state();
        let after = timeout(WAIT, rx.wait_for(|s| s.controller_time_s > before + 0.1))
            .await
            .unwrap()
            .unwrap()
            .controller_time_s;
        assert!(after > before);
    }
    h.send_stop(2, 1.0).await.unwrap();
    station.stop().await;
}

#[tokio::test]
async fn reconnecting_after_a_link_loss_never_replays_the_old_command() {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let registers = Arc::new(RegisterStore::new());
    let cfg_server = ServerConfig::new(ControllerKind::ESeries);
    let station = Station::on(listener, cfg_server, registers.clone());
    let addr = station.addr;
    let h = client(&station).await;
    let twist = Twist::<Base>::new(Vector3::new(0.0, 0.0, 0.05), Vector3::zeros());
    h.send_speed(5, &twist, 0.5).await.unwrap();
    until_registers(&registers, |r| r.input_int(25) == Some(5)).await;

    // The link drops; the controller keeps its registers (a network blip, not a reboot).
    station.stop().await;
    assert!(matches!(
        timeout(WAIT, h.closed()).await.unwrap(),
        LinkStatus::Failed(_)
    ));
    assert_eq!(registers.input_int(24), Some(ScriptCommand::Speed.code()));

    let cancel = CancellationToken::new();
    let retry = tokio::spawn({
        let cancel = cancel.clone();
        async move {
            connect_with_retry(
                addr,
                &config(),
                Backoff {
                    initial: Duration::from_millis(20),
                    max: Duration::from_millis(100),
                    max_attempts: None,
                },
                &cancel,
            )
            .await
        }
    });
    tokio::time::sleep(Duration::from_millis(150)).await;
    let listener = TcpListener::bind(addr).await.unwrap();
    let station = Station::on(listener, cfg_server, registers.clone());
    let h2 = timeout(WAIT, retry).await.unwrap().unwrap().unwrap();
    until_registers(&registers, |r| {
        r.input_int(24) == Some(ScriptCommand::Idle.code()) && r.input_int(25) == Some(0)
    })
    .await;
    assert_eq!(registers.input_double(26), Some(0.0), "old speed cleared");
    // The old handle stays failed; the new one works.
    assert!(h.send_speed(6, &twist, 0.5).await.is_err());
    h2.send_stop(6, 1.0).await.unwrap();
    until_registers(&registers, |r| r.input_int(25) == Some(6)).await;
    cancel.cancel();
    station.stop().await;
}

#[tokio::test(start_paused = true)]
async fn retry_waits_the_backoff_and_gives_up_after_its_attempts() {
    let addr = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap()
    }; // closed again: connections are refused
    let start = tokio::time::Instant::now();
    let r = connect_with_retry(
        addr,
        &config(),
        Backoff {
            initial: Duration::from_millis(100),
            max: Duration::from_millis(300),
            max_attempts: Some(4),
        },
        &CancellationToken::new(),
    )
    .await;
    assert!(
        matches!(r, Err(RtdeError::Link(LinkError::Open { .. }))),
        "{r:?}"
    );
    // 100 + 200 + 300 ms between the four attempts, on the paused clock.
    assert_eq!(start.elapsed(), Duration::from_millis(600));

    let cancel = CancellationToken::new();
    cancel.cancel();
    let r = connect_with_retry(addr, &config(), Backoff::default(), &cancel).await;
    assert!(matches!(r, Err(RtdeError::Cancelled)));
}

/// A fake controller that answers every request with `answer(request_type)`.
async fn scripted_controller(answer: fn(u8) -> Vec<u8>) -> SocketAddr {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        let (mut s, _) = listener.accept().await.unwrap();
        let mut buf = [0_u8; 1024];
        while let Ok(n) = s.read(&mut buf).await {
            // One request per read is enough for the handshake's first steps.
            if n < 3 || s.write_all(&answer(buf[2])).await.is_err() {
                break;
            }
        }
    });
    addr
}

#[tokio::test]
async fn a_controller_refusing_both_protocol_versions_is_a_negotiation_error() {
    let addr = scripted_controller(|_| vec![0x00, 0x04, b'V', 0x00]).await;
    let r = timeout(WAIT, connect(addr, &config())).await.unwrap();
    assert!(matches!(r, Err(RtdeError::NegotiationRefused)), "{r:?}");
}

#[tokio::test]
async fn garbage_from_the_controller_is_a_typed_malformed_error() {
    use teslacharge::drivers::ur::rtde::codec::{CodecError, Malformed};
    // A header whose size (1) is below the 3-byte header.
    let addr = scripted_controller(|_| vec![0x00, 0x01, b'V', 0x01]).await;
    let r = timeout(WAIT, connect(addr, &config())).await.unwrap();
    assert!(
        matches!(
            r,
            Err(RtdeError::Codec(CodecError::Malformed(
                Malformed::SizeTooSmall { size: 1 }
            )))
        ),
        "{r:?}"
    );
}
