//! Interoperability with clients that are not ours: a standard Modbus RTU client
//! (pymodbus, from PyPI) reads the simulated FT-150's registers over its pseudo-terminal
//! and starts its stream (`tests/interop/modbus_ft150.py`); a widely used third-party
//! RTDE client (SDU's `ur_rtde`) negotiates v2 and streams its own e-Series output recipe
//! at 500 Hz (`tests/interop/ur_rtde_receive.py`); pymodbus as a Modbus TCP client reads
//! the simulated EVSE's ESP32-EVSE register map while a service session holds a seated
//! plug (`tests/interop/modbus_evse.py`).
//!
//! The Python packages come from `tests/interop/requirements.txt`: if the machine's
//! `python3` cannot import them, the test installs them into a virtual environment under
//! Cargo's target directory first (PyPI is one of the registries this project may use),
//! so `cargo test --locked` stays the one test command.

use std::path::Path;
use std::time::Duration;

use teslacharge::bay::{CarProfile, ParkedCar, Scenario};
use teslacharge::devices::{ControllerKind, FtTransport};
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::simstation::station::{SimStation, SimStationConfig};
use teslacharge::store::{SessionState, Store};
use teslacharge::supervisor::{StationConfig, StationId};
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};

/// Runs `tests/interop/<script>` with `arg` (60 s at most) and returns the JSON line it
/// prints; fails the test with the client's own words if it fails.
async fn run_client(script: &str, arg: &std::ffi::OsStr) -> serde_json::Value {
    let python = crate::common::python_with_requirements();
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/interop")
        .join(script);
    let run = tokio::process::Command::new(&python)
        .arg(&path)
        .arg(arg)
        .output();
    let out = tokio::time::timeout(Duration::from_secs(60), run)
        .await
        .expect("the client finishes within 60 s")
        .expect("the client runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{script} failed: {}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("the client prints one JSON line")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_standard_modbus_client_reads_the_sensor_and_starts_its_stream() {
    let _one = crate::common::one_station().await;
    let mut cfg = SimStationConfig::ephemeral(ControllerKind::Cb3);
    cfg.ft = FtTransport::Serial;
    let station = SimStation::start(cfg).await.unwrap();
    let pty = station.addresses().ft_serial.clone().unwrap();
    let v = run_client("modbus_ft150.py", pty.as_os_str()).await;
    station.shutdown().await;
    // Firmware registers carry ASCII, the first character `F` for a force/torque sensor.
    let first = v["firmware"][0].as_u64().unwrap();
    assert_eq!(first >> 8, u64::from(b'F'), "{v}");
    assert_eq!(v["serial"].as_array().unwrap().len(), 4, "{v}");
    assert!(v["frames"].as_u64().unwrap() >= 10, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_third_party_rtde_client_streams_an_e_series_recipe_at_500_hz() {
    let _one = crate::common::one_station().await;
    // ur_rtde only knows port 30004: the standard ports on an address of our own.
    let (host, station) =
        crate::common::standard_ports::station_on_standard_ports(ControllerKind::ESeries, 9)
            .await
            .expect("a 127.x.y.z address with the standard ports free");
    let v = run_client("ur_rtde_receive.py", host.to_string().as_ref()).await;
    station.shutdown().await;
    assert_eq!(v["robot_mode"], 7, "RUNNING: {v}");
    assert_eq!(v["safety_mode"], 1, "NORMAL: {v}");
    let advanced = v["timestamp_advanced_s"].as_f64().unwrap();
    assert!(
        (0.3..0.8).contains(&advanced),
        "the controller's clock ran {advanced} s in 0.5 s"
    );
    // The TCP where the station starts: 8 mm in front of the estimated socket mouth,
    // 0.8 m in front of the robot and 0.6 m up.
    let pose = v["tcp_pose"].as_array().unwrap();
    let x = pose[0].as_f64().unwrap();
    let z = pose[2].as_f64().unwrap();
    assert!((x - 0.792).abs() < 0.002 && (z - 0.6).abs() < 0.002, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_standard_modbus_tcp_client_sees_the_seated_plugs_car_in_state_b() {
    let _one = crate::common::one_station().await;
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(dir.path().join("t.db")).await.unwrap();
    let station = StationConfig::simulated(StationId::parse("sim-1").unwrap());
    let service = Service::start(store.clone(), vec![station], ServiceOptions::default())
        .await
        .unwrap();
    let addresses = tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            if let Some(a) = service.simulated_addresses().first() {
                return a.clone();
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the simulated station starts");
    // A car that never asks for power holds the pilot in B once the plug is seated.
    let control = tokio::net::TcpStream::connect(addresses.control)
        .await
        .unwrap();
    let (rd, mut wr) = control.into_split();
    wr.write_all(b"car never-asks on\n").await.unwrap();
    let mut ok = String::new();
    BufReader::new(rd).read_line(&mut ok).await.unwrap();
    assert_eq!(ok.trim(), "ok");

    let car = ParkedCar {
        profile: CarProfile::COMPACT,
        soc_pct: 20.0,
    };
    let id = crate::common::queue_simulated(&service, &store, Scenario::default(), car, None).await;
    let handle = service.supervisor().station("sim-1").unwrap();
    tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let s = store.get_session(&id).await.unwrap().unwrap();
            assert!(
                !s.state.is_terminal(),
                "{:?}: {:?}",
                s.state,
                s.failure_detail
            );
            if s.state == SessionState::Charging {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .expect("the session reaches charging");
    let v = run_client("modbus_evse.py", addresses.evse.to_string().as_ref()).await;
    handle.stop(id).await.unwrap();
    service.shutdown().await;
    // The plug seated and seen: B (the digit says whether the EVSE offers: the station
    // enables it once it sees the car), no error, the meter's voltages in mV, no power.
    let state = v["state"].as_str().unwrap();
    assert!(state == "B1" || state == "B2", "{v}");
    assert_eq!(v["error_bits"], 0, "{v}");
    assert_eq!(v["power_w"], 0, "{v}");
    assert_eq!(
        v["voltage_mv"],
        serde_json::json!([230_000, 230_000, 230_000]),
        "{v}"
    );
    // Outside the map: exception 02, illegal data address.
    assert_eq!(v["outside_is_error"], true, "{v}");
    assert_eq!(v["outside_exception_code"], 2, "{v}");
}
