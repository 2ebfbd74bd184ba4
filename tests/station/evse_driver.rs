//! The real EVSE driver against the simulated station's EVSE, over Modbus TCP on
//! loopback: what it reads with no car, its writes read back, the meter lost and found,
//! the EVSE's own faults, refusals, and the link closing.

use std::time::Duration;

use teslacharge::devices::{ControllerKind, CpState};
use teslacharge::drivers::evse::registers::{AVAILABLE, CHARGING_CURRENT, ENABLED, RegisterError};
use teslacharge::drivers::evse::{EvseConfig, EvseError, connect};
use teslacharge::simstation::station::{Fault, SimStation, SimStationConfig};
use tokio::time::timeout;
use tokio_modbus::ExceptionCode;
use tokio_modbus::client::{Reader as _, Writer as _};
use tokio_util::sync::CancellationToken;

/// The bound on any single wait.
const PATIENCE: Duration = Duration::from_secs(10);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_driver_reads_the_simulated_evse_writes_its_orders_and_sees_its_faults() {
    let _one = crate::common::one_station().await;
    let station = SimStation::start(SimStationConfig::ephemeral(ControllerKind::ESeries))
        .await
        .unwrap();
    let address = station.addresses().evse;
    let cancel = CancellationToken::new();
    let evse = timeout(PATIENCE, connect(&EvseConfig::new(address), cancel.clone()))
        .await
        .unwrap()
        .unwrap();

    // No plug in a socket: state A, charging disabled, the meter at zero.
    let first = evse.latest().unwrap();
    assert_eq!(first.status.state.cp, CpState::A);
    assert!(
        !first.status.state.pwm && !first.status.enabled,
        "{first:?}"
    );
    let meter = first.meter.expect("the meter answers");
    assert_eq!((meter.energy_wh, meter.session_s), (0, 0));
    assert!(meter.power_w.abs() < 1e-9);

    // Enabled at 20 A: read back at once; no cable seen on PP, so no PWM.
    evse.enable(20.0).await.unwrap();
    let p = evse.next_poll(PATIENCE).await.unwrap();
    assert!(p.status.enabled, "{p:?}");
    assert!((p.status.charging_current_a - 20.0).abs() < 1e-9, "{p:?}");
    assert_eq!((p.status.state.cp, p.status.state.pwm), (CpState::A, false));
    // A current no pilot can offer is refused before anything is written.
    match evse.enable(5.0).await {
        Err(EvseError::Register(RegisterError::Current(a))) => assert!((a - 5.0).abs() < 1e-9),
        other => panic!("5 A: {other:?}"),
    }
    evse.disable().await.unwrap();
    let p = evse.next_poll(PATIENCE).await.unwrap();
    assert!(!p.status.enabled, "{p:?}");
    assert!(
        (p.status.charging_current_a - 20.0).abs() < 1e-9,
        "the set-point stays"
    );

    // The meter lost: polls go on without it; found again, it is back.
    station.inject(Fault::MeterLost(true));
    tokio::time::sleep(Duration::from_millis(50)).await;
    let p = evse.next_poll(PATIENCE).await.unwrap();
    assert!(p.meter.is_none(), "{p:?}");
    station.inject(Fault::MeterLost(false));
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert!(evse.next_poll(PATIENCE).await.unwrap().meter.is_some());

    // The EVSE's own fault: state F with an error bit, whatever the plug.
    station.inject(Fault::EvseFault(true));
    tokio::time::sleep(Duration::from_millis(50)).await;
    let p = evse.next_poll(PATIENCE).await.unwrap();
    assert_eq!(p.status.state.cp, CpState::F, "{p:?}");
    assert_ne!(p.status.error_bits, 0, "{p:?}");
    station.inject(Fault::EvseFault(false));

    // A client of its own sees what the firmware refuses: a read-only register, a value
    // out of range, an address outside the map.
    let mut raw = tokio_modbus::client::tcp::connect(address).await.unwrap();
    assert_eq!(
        raw.write_single_register(AVAILABLE, 0).await.unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );
    assert_eq!(
        raw.write_single_register(ENABLED, 2).await.unwrap(),
        Err(ExceptionCode::IllegalDataValue)
    );
    assert_eq!(
        raw.write_single_register(CHARGING_CURRENT, 900)
            .await
            .unwrap(),
        Err(ExceptionCode::IllegalDataValue)
    );
    assert_eq!(
        raw.read_holding_registers(400, 2).await.unwrap(),
        Err(ExceptionCode::IllegalDataAddress)
    );
    drop(raw);

    // The station goes away: the driver stops with a link error, and says so.
    station.shutdown().await;
    let stopped = timeout(PATIENCE, async {
        while !evse.is_dead() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await;
    assert!(stopped.is_ok(), "the driver noticed the EVSE gone");
    match evse.latest() {
        Err(EvseError::Link(e)) => assert!(e.to_string().contains(&address.to_string()), "{e}"),
        other => panic!("after the EVSE went away: {other:?}"),
    }
    assert!(matches!(evse.disable().await, Err(EvseError::Link(_))));
    cancel.cancel();
}
