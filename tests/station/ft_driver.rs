//! The real FT-150 driver against the simulated FT-150, over the real transports: a
//! pseudo-terminal for the serial line, loopback TCP for the URCap.
//!
//! Each test starts its own simulated sensor fed by a small "physics" task that publishes
//! a settable raw sample at 100 Hz, connects the driver, and asserts on behaviour. No
//! assertion is about speed (machines are noisy); every wait is bounded by a generous
//! timeout so a bug fails the test instead of hanging it.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use teslacharge::drivers::ft::codec::{self, DeviceInfo};
use teslacharge::drivers::ft::serial::{SerialConfig, StopStreamConfig, connect_serial};
use teslacharge::drivers::ft::tcp::{UrcapConfig, connect_urcap};
use teslacharge::drivers::ft::{
    DEFAULT_STALE_AFTER, DeviceFault, DriverConfig, FtError, FtHandle, FtReading, FtStatus,
};
use teslacharge::drivers::link::{LinkError, Peer};
use teslacharge::sim::ft::FtSample;
use teslacharge::simstation::ft_serve::{SerialSim, UrcapSim, serve_serial, serve_urcap};
use teslacharge::simstation::ft150::{Ft150, Ft150Config, default_identity};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::time::{Instant, timeout};
use tokio_util::sync::CancellationToken;

/// The bound on any single wait in these tests.
const PATIENCE: Duration = Duration::from_secs(10);

/// A stand-in for the physics loop: publishes the current raw counts at 100 Hz.
struct Physics {
    raw: Arc<Mutex<[i16; 6]>>,
    samples: watch::Receiver<FtSample>,
    stop: CancellationToken,
}

impl Physics {
    fn start(initial: [i16; 6]) -> Self {
        let raw = Arc::new(Mutex::new(initial));
        let (tx, samples) = watch::channel(FtSample {
            t_s: 0.0,
            raw: initial,
        });
        let stop = CancellationToken::new();
        let (r, s) = (Arc::clone(&raw), stop.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            let mut k = 0_u32;
            loop {
                tokio::select! {
                    () = s.cancelled() => return,
                    _ = tick.tick() => {
                        k += 1;
                        let raw = *r.lock().unwrap();
                        tx.send_replace(FtSample { t_s: f64::from(k) / 100.0, raw });
                    }
                }
            }
        });
        Self { raw, samples, stop }
    }

    fn set(&self, raw: [i16; 6]) {
        *self.raw.lock().unwrap() = raw;
    }
}

impl Drop for Physics {
    fn drop(&mut self) {
        self.stop.cancel();
    }
}

fn close(a: [f64; 6], b: [f64; 6]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
}

/// Waits for a reading that satisfies `pred`.
async fn wait_reading(ft: &FtHandle, what: &str, pred: impl Fn(&FtReading) -> bool) -> FtReading {
    let mut rx = ft.subscribe();
    match timeout(PATIENCE, rx.wait_for(|r| r.as_ref().is_some_and(&pred))).await {
        Ok(Ok(r)) => r.unwrap(),
        Ok(Err(_)) => panic!("driver stopped while waiting for {what}: {:?}", ft.status()),
        Err(_) => panic!(
            "no reading {what} within {PATIENCE:?}; newest {:?}",
            ft.newest()
        ),
    }
}

async fn wait_measured(ft: &FtHandle, raw: [i16; 6]) -> FtReading {
    let want = codec::counts_to_si(&raw);
    wait_reading(ft, &format!("measuring {raw:?}"), |r| {
        close(r.measured.to_array(), want)
    })
    .await
}

async fn wait_status(ft: &FtHandle, what: &str, pred: impl Fn(&FtStatus) -> bool) {
    let mut rx = ft.subscribe_status();
    if timeout(PATIENCE, rx.wait_for(|s| pred(s))).await.is_err() {
        panic!("status never {what}: {:?}", ft.status());
    }
}

/// Short line timings so the tests are quick; the sequence is Robotiq's.
fn serial_config(sim: &SerialSim) -> SerialConfig {
    SerialConfig {
        stop: StopStreamConfig {
            jam_bytes: 50,
            jam_spread: Duration::from_millis(50),
            quiet: Duration::from_millis(40),
            settle: Duration::from_millis(60),
            give_up_after: Duration::from_secs(5),
        },
        reply_timeout: Duration::from_millis(300),
        request_attempts: 3,
        first_frame_timeout: Duration::from_millis(1000),
        driver: DriverConfig {
            stale_after: Duration::from_millis(500),
            ..DriverConfig::default()
        },
        ..SerialConfig::new(sim.device_path())
    }
}

struct SerialRig {
    physics: Physics,
    sim: SerialSim,
    cancel: CancellationToken,
}

impl SerialRig {
    fn start(device: Ft150, initial: [i16; 6]) -> Self {
        let physics = Physics::start(initial);
        let cancel = CancellationToken::new();
        let sim = serve_serial(device, physics.samples.clone(), cancel.clone()).unwrap();
        Self {
            physics,
            sim,
            cancel,
        }
    }

    async fn connect(&self, config: &SerialConfig) -> Result<FtHandle, FtError> {
        timeout(PATIENCE, connect_serial(config, self.cancel.child_token()))
            .await
            .expect("connect_serial must not hang")
    }
}

impl Drop for SerialRig {
    fn drop(&mut self) {
        self.cancel.cancel();
    }
}

#[tokio::test]
async fn serial_identifies_the_sensor_and_streams_the_fed_counts() {
    let rig = SerialRig::start(Ft150::new(Ft150Config::default()), [0; 6]);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    let info = ft.info();
    assert_eq!(info.firmware.to_string(), "FTS-3.0.2");
    assert_eq!(info.serial_number.to_string(), "SIM-0150");
    assert_eq!(info.production_year, 2016);
    assert_eq!(rig.sim.device().stats().stream_starts, 1);
    assert_eq!(rig.sim.device().stats().stream_stops, 0);
    // Counts go through the frame and come out in N and N·m, exactly.
    for raw in [
        [1, -2, 3, -4, 5, -6],
        [8208, 78, -1500, 1500, -15000, 15000],
        [i16::MAX, i16::MIN, 0, 1, -1, 12345],
    ] {
        rig.physics.set(raw);
        let r = wait_measured(&ft, raw).await;
        assert_eq!(
            r.measured.force_n.x.to_bits(),
            (f64::from(raw[0]) / 100.0).to_bits()
        );
        assert_eq!(
            r.measured.torque_nm.z.to_bits(),
            (f64::from(raw[5]) / 1000.0).to_bits()
        );
        // Before any zeroing, zeroed is measured.
        assert_eq!(r.zeroed, r.measured);
    }
    let stats = ft.stats();
    assert!(stats.frames >= 3, "{stats:?}");
    assert!(ft.newest().unwrap().seq >= 3);
}

#[tokio::test]
async fn serial_stops_a_sensor_left_streaming_and_restarts_it() {
    let left_streaming = Ft150::new(Ft150Config {
        start_streaming: true,
        ..Ft150Config::default()
    });
    let rig = SerialRig::start(left_streaming, [10, 20, 30, 40, 50, 60]);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    let stats = rig.sim.device().stats();
    assert!(stats.stream_stops >= 1, "{stats:?}");
    assert_eq!(stats.stream_starts, 1, "{stats:?}");
    assert_eq!(ft.info().firmware.to_string(), "FTS-3.0.2");
    rig.physics.set([-7, 7, -7, 7, -7, 7]);
    wait_measured(&ft, [-7, 7, -7, 7, -7, 7]).await;
}

#[tokio::test]
async fn serial_tolerates_a_lost_stream_start_reply() {
    let mut device = Ft150::new(Ft150Config::default());
    device.lose_next_start_replies(1);
    let rig = SerialRig::start(device, [5; 6]);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    assert_eq!(rig.sim.device().stats().stream_starts, 1);
    wait_measured(&ft, [5; 6]).await;
}

#[tokio::test]
async fn serial_skips_a_corrupt_crc_burst_and_resumes() {
    let rig = SerialRig::start(Ft150::new(Ft150Config::default()), [100; 6]);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    wait_measured(&ft, [100; 6]).await;
    rig.sim.device().corrupt_next_frames(8);
    // The burst values: if any corrupt frame got through, this reading would appear early.
    rig.physics.set([-300; 6]);
    let deadline = Instant::now() + PATIENCE;
    while rig.sim.device().stats().frames_sent < 20 || ft.stats().bad_frames < 8 {
        assert!(
            Instant::now() < deadline,
            "burst not seen: {:?}",
            ft.stats()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let seq_before = ft.newest().unwrap().seq;
    let r = wait_measured(&ft, [-300; 6]).await;
    assert!(r.seq >= seq_before);
    let stats = ft.stats();
    assert!(stats.bad_frames >= 8, "{stats:?}");
    assert!(stats.discarded_bytes >= 8 * 16, "{stats:?}");
    assert!(matches!(
        ft.status(),
        FtStatus::Streaming | FtStatus::Stale(_)
    ));
    assert!(ft.latest().is_ok() || matches!(ft.status(), FtStatus::Stale(_)));
}

#[tokio::test]
async fn serial_silence_becomes_a_stale_fault_within_the_bound() {
    let rig = SerialRig::start(Ft150::new(Ft150Config::default()), [1; 6]);
    let config = SerialConfig {
        driver: DriverConfig::default(),
        ..serial_config(&rig.sim)
    };
    let ft = rig.connect(&config).await.unwrap();
    assert_eq!(ft.config().stale_after, DEFAULT_STALE_AFTER);
    wait_measured(&ft, [1; 6]).await;
    rig.sim.device().set_silent(true);
    wait_status(&ft, "stale", |s| matches!(s, FtStatus::Stale(_))).await;
    match ft.latest() {
        Err(FtError::Device(DeviceFault::Stale {
            since_last_frame,
            stale_after,
        })) => {
            assert_eq!(stale_after, DEFAULT_STALE_AFTER);
            assert!(since_last_frame > stale_after, "{since_last_frame:?}");
        }
        other => panic!("expected a stale fault, got {other:?}"),
    }
    // A zeroing asked now fails at once rather than waiting.
    assert!(matches!(
        ft.zero().await,
        Err(FtError::Device(DeviceFault::Stale { .. }))
    ));
    // Frames again: fresh again.
    rig.sim.device().set_silent(false);
    rig.physics.set([2; 6]);
    wait_measured(&ft, [2; 6]).await;
    wait_status(&ft, "streaming", |s| matches!(s, FtStatus::Streaming)).await;
}

#[tokio::test]
async fn a_stale_reading_is_given_its_grace_for_a_fresh_one_and_is_a_fault_after_it() {
    let rig = SerialRig::start(Ft150::new(Ft150Config::default()), [1; 6]);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    wait_measured(&ft, [1; 6]).await;
    rig.sim.device().set_silent(true);
    wait_status(&ft, "stale", |s| matches!(s, FtStatus::Stale(_))).await;
    // Still silent: the grace runs out, then the fault.
    let asked = tokio::time::Instant::now();
    let grace = Duration::from_millis(20);
    assert!(matches!(
        ft.latest_within(grace).await,
        Err(FtError::Device(DeviceFault::Stale { .. }))
    ));
    assert!(asked.elapsed() >= grace);
    // The sensor resumes while a reader waits: the fresh reading is returned.
    let waiting = ft.latest_within(Duration::from_secs(5));
    rig.sim.device().set_silent(false);
    let reading = waiting.await.expect("a fresh reading within the grace");
    assert!(reading.received_at > asked);
}

#[tokio::test]
async fn serial_zeroing_subtracts_the_offset() {
    let at_rest = [1000, -500, 2500, 100, -50, 20];
    let rig = SerialRig::start(Ft150::new(Ft150Config::default()), at_rest);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    wait_measured(&ft, at_rest).await;
    let offset = timeout(PATIENCE, ft.zero()).await.unwrap().unwrap();
    assert!(close(offset.to_array(), codec::counts_to_si(&at_rest)));
    let loaded = [1300, -500, 500, 100, 150, 20];
    rig.physics.set(loaded);
    let r = wait_measured(&ft, loaded).await;
    let want = [3.0, 0.0, -20.0, 0.0, 0.2, 0.0];
    assert!(close(r.zeroed.to_array(), want), "{:?}", r.zeroed);
}

#[tokio::test]
async fn serial_refuses_a_device_that_is_not_a_force_torque_sensor() {
    let mut identity = default_identity();
    identity.firmware.family = *b"GRP";
    let rig = SerialRig::start(
        Ft150::new(Ft150Config {
            identity,
            start_streaming: false,
        }),
        [0; 6],
    );
    match rig.connect(&serial_config(&rig.sim)).await {
        Err(FtError::Device(DeviceFault::WrongFirmware { found })) => {
            assert_eq!(found, "GRP-3.0.2");
        }
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn serial_with_nothing_answering_times_out_instead_of_hanging() {
    // A pty whose other end is held but never answers.
    let (_master, slave) = tokio_serial::SerialStream::pair().unwrap();
    let path = tokio_serial::SerialPort::name(&slave).unwrap();
    let config = SerialConfig {
        reply_timeout: Duration::from_millis(100),
        ..SerialConfig {
            stop: StopStreamConfig {
                quiet: Duration::from_millis(40),
                ..StopStreamConfig::default()
            },
            ..SerialConfig::new(path)
        }
    };
    let result = timeout(PATIENCE, connect_serial(&config, CancellationToken::new()))
        .await
        .expect("must not hang");
    assert!(
        matches!(
            &result,
            Err(FtError::Link(LinkError::ReadTimeout { waiting_for, .. }))
                if waiting_for == "Modbus reply"
        ),
        "{result:?}"
    );
}

#[tokio::test]
async fn serial_missing_device_is_an_open_error() {
    let config = SerialConfig::new("/dev/teslacharge-no-such-ft150");
    match connect_serial(&config, CancellationToken::new()).await {
        Err(FtError::Link(LinkError::Open { peer, .. })) => {
            assert!(peer.to_string().contains("no-such-ft150"));
        }
        other => panic!("{other:?}"),
    }
}

#[tokio::test]
async fn dropping_every_handle_stops_the_driver() {
    let rig = SerialRig::start(Ft150::new(Ft150Config::default()), [0; 6]);
    let ft = rig.connect(&serial_config(&rig.sim)).await.unwrap();
    let mut status = ft.subscribe_status();
    let clone = ft.clone();
    drop(ft);
    assert!(matches!(
        *status.borrow(),
        FtStatus::Streaming | FtStatus::Stale(_)
    ));
    drop(clone);
    let stopped = timeout(
        PATIENCE,
        status.wait_for(|s| matches!(s, FtStatus::Stopped(None))),
    )
    .await
    .is_ok();
    assert!(stopped, "{:?}", *status.borrow());
}

// ------------------------------------------------------------------------------------
// URCap over TCP
// ------------------------------------------------------------------------------------

struct UrcapRig {
    physics: Physics,
    sim: UrcapSim,
    config: UrcapConfig,
    cancel: CancellationToken,
}

impl UrcapRig {
    async fn start(identity: DeviceInfo, initial: [i16; 6]) -> Self {
        let physics = Physics::start(initial);
        let cancel = CancellationToken::new();
        let stream = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let commands = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let mut config =
            UrcapConfig::new(stream.local_addr().unwrap(), commands.local_addr().unwrap());
        config.driver.stale_after = Duration::from_millis(500);
        let sim = serve_urcap(
            stream,
            commands,
            identity,
            physics.samples.clone(),
            cancel.clone(),
        );
        Self {
            physics,
            sim,
            config,
            cancel,
        }
    }

    async fn connect(&self, config: &UrcapConfig) -> Result<FtHandle, FtError> {
        timeout(PATIENCE, connect_urcap(config, self.cancel.child_token()))
            .await
            .expect("connect_urcap must not hang")
    }
}

impl Drop for UrcapRig {
    fn drop(&mut self) {
        self.cancel.cancel();
    }
}

#[tokio::test]
async fn urcap_identifies_the_sensor_and_streams_the_fed_readings() {
    let rig = UrcapRig::start(default_identity(), [0; 6]).await;
    let ft = rig.connect(&rig.config).await.unwrap();
    assert_eq!(*ft.info(), default_identity());
    for raw in [[1234, -5678, 15000, -1500, 15, -1], [-1, 1, -1, 1, -1, 1]] {
        rig.physics.set(raw);
        let r = wait_measured(&ft, raw).await;
        assert_eq!(r.zeroed, r.measured);
    }
    assert!(ft.stats().frames >= 2);
    assert_eq!(ft.stats().bad_frames, 0);
    // The host zeroes; the URCap's own zero is left alone.
    assert_eq!(rig.sim.zero_raw(), [0; 6]);
}

#[tokio::test]
async fn urcap_silence_becomes_a_stale_fault_and_recovers() {
    let rig = UrcapRig::start(default_identity(), [3; 6]).await;
    let config = UrcapConfig {
        driver: DriverConfig::default(),
        ..rig.config
    };
    let ft = rig.connect(&config).await.unwrap();
    wait_measured(&ft, [3; 6]).await;
    rig.sim.set_silent(true);
    wait_status(&ft, "stale", |s| matches!(s, FtStatus::Stale(_))).await;
    assert!(matches!(
        ft.latest(),
        Err(FtError::Device(DeviceFault::Stale { .. }))
    ));
    rig.sim.set_silent(false);
    rig.physics.set([4; 6]);
    wait_measured(&ft, [4; 6]).await;
    wait_status(&ft, "streaming", |s| matches!(s, FtStatus::Streaming)).await;
}

#[tokio::test]
async fn urcap_zeroing_subtracts_the_offset() {
    let at_rest = [-250, 400, -3000, 10, 20, -30];
    let rig = UrcapRig::start(default_identity(), at_rest).await;
    let ft = rig.connect(&rig.config).await.unwrap();
    wait_measured(&ft, at_rest).await;
    let offset = timeout(PATIENCE, ft.zero_with(5)).await.unwrap().unwrap();
    assert!(close(offset.to_array(), codec::counts_to_si(&at_rest)));
    rig.physics.set([-250, 400, -2000, 10, 20, -30]);
    let r = wait_measured(&ft, [-250, 400, -2000, 10, 20, -30]).await;
    assert!(close(r.zeroed.to_array(), [0.0, 0.0, 10.0, 0.0, 0.0, 0.0]));
}

#[tokio::test]
async fn urcap_refused_connection_is_an_open_error() {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    let config = UrcapConfig::new(addr, addr);
    match timeout(PATIENCE, connect_urcap(&config, CancellationToken::new()))
        .await
        .unwrap()
    {
        Err(FtError::Link(LinkError::Open { peer, .. })) => assert_eq!(peer, Peer::Tcp(addr)),
        other => panic!("{other:?}"),
    }
}
