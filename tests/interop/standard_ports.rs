//! The simulated station on the standard ports (RTDE 30004 and the others) of a
//! 127.x.y.z address of its own: `ur_rtde` only knows port 30004, so a test or bench
//! that runs it cannot use ephemeral ports. Shared by the station tests and the benches
//! (each includes this file by path).

use std::net::Ipv4Addr;

use teslacharge::devices::{ControllerKind, FtTransport};
use teslacharge::simstation::station::{Ports, SimStation, SimStationConfig};

/// Starts a `kind` station on the standard ports (the control port ephemeral, the FT on
/// its serial line) of an address `127.a.b.last_octet` drawn from the process id, trying
/// a few in case one is taken; `None` if none was free. Callers running at once in one
/// process pass different `last_octet`s.
pub async fn station_on_standard_ports(
    kind: ControllerKind,
    last_octet: u8,
) -> Option<(Ipv4Addr, SimStation)> {
    let pid = std::process::id();
    for attempt in 0..8_u32 {
        let n = pid.wrapping_add(attempt.wrapping_mul(7919));
        let byte = |v: u32| u8::try_from(v).unwrap_or(1);
        let host = Ipv4Addr::new(
            127,
            byte(100 + n % 100),
            byte((n / 100) % 250 + 1),
            last_octet,
        );
        let mut cfg = SimStationConfig::ephemeral(kind);
        cfg.host = host.into();
        cfg.ports = Ports {
            control: 0,
            ..Ports::STANDARD
        };
        cfg.ft = FtTransport::Serial;
        if let Ok(s) = SimStation::start(cfg).await {
            return Some((host, s));
        }
    }
    None
}
