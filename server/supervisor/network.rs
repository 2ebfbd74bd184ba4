//! The station's port to a charging network (OCPP's central system, or none): what the
//! station task tells it about a charge, and the one question it asks — may this car
//! charge? The supervisor names no protocol: `ocpp` holds the other end.
//!
//! The events go through an unbounded channel: there are few (one per EVSE poll while
//! charging, 10 a second, and a handful per session), the station task never waits on
//! them, and none may be dropped — the network bills from them.

use tokio::sync::{mpsc, oneshot};

use thiserror::Error;

use crate::devices::CpState;
use crate::store::{SessionId, SessionState};

/// Where a station's charging network is reached: an OCPP 1.6J central system.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetworkConfig {
    /// The central system's WebSocket URL without the charge point's id (`ws://…`, or
    /// `wss://…` for TLS); OCPP-J appends `/<charge_point_id>`.
    pub url: String,
    /// The station's name in the network (1–48 characters, no `/`).
    pub charge_point_id: String,
    /// The basic-auth password (OCPP security profile 1; 2 over `wss://`).
    pub password: Option<String>,
    /// The id tag of a session that names none (a REST session without `id_tag`).
    pub default_id_tag: String,
    /// Over `wss://`: the certificates the central system's must chain to (a private
    /// CA); `None`: the public web's (Mozilla's) roots.
    pub trusted_ca: Option<TrustedCa>,
}

/// A PEM file of CA certificates, read when the configuration loads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrustedCa {
    /// Where it was read from (for messages).
    pub path: std::path::PathBuf,
    /// Its content.
    pub pem: std::sync::Arc<[u8]>,
}

/// The longest id tag OCPP 1.6 carries (`CiString20`).
pub const MAX_ID_TAG_CHARS: usize = 20;
/// The longest charge point id this station takes (OCPP 1.6's `chargeBoxIdentity` is
/// `CiString48`).
pub const MAX_CHARGE_POINT_ID_CHARS: usize = 48;

/// A network setting that cannot be one.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum BadNetworkConfig {
    /// Not a `ws://` or `wss://` URL with a host.
    #[error("url {0:?}: expected ws://HOST[:PORT]/PATH or wss://HOST[:PORT]/PATH")]
    Url(String),
    /// A charge point id OCPP cannot carry in a URL.
    #[error(
        "charge_point_id {0:?}: expected 1 to 48 characters of A-Z, a-z, 0-9, '_', '-', '.', ':'"
    )]
    ChargePointId(String),
    /// An id tag longer than OCPP's 20 characters.
    #[error("default_id_tag {0:?}: expected 1 to 20 printable characters")]
    IdTag(String),
}

impl NetworkConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`BadNetworkConfig`], naming the field.
    pub fn new(
        url: &str,
        charge_point_id: &str,
        password: Option<String>,
        default_id_tag: &str,
    ) -> Result<Self, BadNetworkConfig> {
        let url = parse_url(url)?;
        let charge_point_id = parse_charge_point_id(charge_point_id)?;
        if !id_tag_ok(default_id_tag) {
            return Err(BadNetworkConfig::IdTag(default_id_tag.to_owned()));
        }
        Ok(Self {
            url,
            charge_point_id,
            password,
            default_id_tag: default_id_tag.to_owned(),
            trusted_ca: None,
        })
    }

    /// The URL the station connects to: the central system's with the id appended.
    #[must_use]
    pub fn endpoint(&self) -> String {
        format!("{}/{}", self.url, self.charge_point_id)
    }

    /// Whether the link is TLS (`wss://`).
    #[must_use]
    pub fn is_tls(&self) -> bool {
        self.url.starts_with("wss://")
    }
}

/// A central system's URL, without a trailing `/`.
///
/// # Errors
/// [`BadNetworkConfig::Url`] for anything but `ws://HOST…` or `wss://HOST…`.
pub fn parse_url(url: &str) -> Result<String, BadNetworkConfig> {
    let rest = url
        .strip_prefix("ws://")
        .or_else(|| url.strip_prefix("wss://"))
        .ok_or_else(|| BadNetworkConfig::Url(url.to_owned()))?;
    let host = rest.split('/').next().unwrap_or_default();
    if host.is_empty() || url.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(BadNetworkConfig::Url(url.to_owned()));
    }
    Ok(url.trim_end_matches('/').to_owned())
}

/// A charge point id that fits in a URL's last segment.
///
/// # Errors
/// [`BadNetworkConfig::ChargePointId`].
pub fn parse_charge_point_id(id: &str) -> Result<String, BadNetworkConfig> {
    let ok = !id.is_empty()
        && id.chars().count() <= MAX_CHARGE_POINT_ID_CHARS
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.:".contains(c));
    if ok {
        Ok(id.to_owned())
    } else {
        Err(BadNetworkConfig::ChargePointId(id.to_owned()))
    }
}

/// Checks that `pem` holds at least one certificate and nothing that does not read.
///
/// # Errors
/// A sentence saying what is wrong.
pub fn check_pem(pem: &[u8]) -> Result<usize, String> {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject as _;
    let mut n = 0;
    for cert in CertificateDer::pem_slice_iter(pem) {
        cert.map_err(|e| format!("not a PEM certificate file: {e}"))?;
        n += 1;
    }
    if n == 0 {
        return Err("holds no certificate (expected PEM: -----BEGIN CERTIFICATE-----)".to_owned());
    }
    Ok(n)
}

/// Whether `tag` is an id tag OCPP 1.6 can carry: 1 to 20 printable characters.
#[must_use]
pub fn id_tag_ok(tag: &str) -> bool {
    let n = tag.chars().count();
    (1..=MAX_ID_TAG_CHARS).contains(&n)
        && !tag.chars().any(char::is_control)
        && !tag.trim().is_empty()
}

/// What the network answered about a car.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Authorization {
    /// It may charge.
    Accepted,
    /// It may not: the network's status (`Invalid`, `Blocked`, …).
    Refused(String),
}

/// One EVSE poll during a charge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeterSnapshot {
    /// When (Unix ms).
    pub at_ms: i64,
    /// The meter's register (Wh); `None` while the meter does not answer.
    pub register_wh: Option<u32>,
    /// Active power (W).
    pub power_w: Option<f64>,
    /// Current per phase (A).
    pub current_a: Option<[f64; 3]>,
    /// The car's state of charge (%), when it tells it (a simulated car).
    pub soc_pct: Option<f64>,
    /// The control pilot.
    pub cp: CpState,
    /// Whether the EVSE offers a current (the PWM on).
    pub pwm: bool,
}

/// How a charge ended, for the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChargeEnd {
    /// The session's own target.
    TargetReached,
    /// The car stopped asking.
    CarFull,
    /// A stop (the REST API, the dashboard, or the network's own).
    Stopped,
    /// The station's maximum duration.
    MaxDuration,
    /// The control pilot lost the car.
    PlugLost,
    /// Another fault on the EVSE's side (`cp_short`, `evse_fault`, `meter_lost`, …).
    Fault,
}

/// What the station task tells the network.
#[derive(Debug)]
pub enum NetworkEvent {
    /// The plug is seated and the EVSE sees the car: may it charge? Nothing is enabled
    /// until the answer (or the station's wait for it) is in.
    Authorize {
        /// The session.
        session: SessionId,
        /// Who charges, as the session was asked for; `None`: the network's default.
        id_tag: Option<String>,
        /// The answer.
        reply: oneshot::Sender<Authorization>,
    },
    /// Authorized: charging is enabled now.
    ChargeStarted {
        /// The session.
        session: SessionId,
        /// The meter's register (Wh) as charging begins.
        meter_start_wh: u32,
        /// When (Unix ms).
        at_ms: i64,
    },
    /// An EVSE poll while charging.
    Meter {
        /// The session.
        session: SessionId,
        /// The poll.
        snapshot: MeterSnapshot,
    },
    /// Charging ended and the EVSE was seen with no load: the plug comes out next.
    ChargeEnded {
        /// The session.
        session: SessionId,
        /// The meter's register (Wh) with the contactor open; `None`: the meter is lost.
        meter_stop_wh: Option<u32>,
        /// When (Unix ms).
        at_ms: i64,
        /// Why.
        end: ChargeEnd,
    },
    /// A session ended (in any way but the service's own shutdown).
    SessionEnded {
        /// The session.
        session: SessionId,
        /// `completed`, `failed` or `aborted`.
        state: SessionState,
        /// Failed or aborted: the machine-readable reason (`emergency_stop`, …).
        reason: Option<String>,
        /// When (Unix ms).
        at_ms: i64,
    },
}

/// The station task's end.
#[derive(Debug, Clone)]
pub struct NetworkPort(mpsc::UnboundedSender<NetworkEvent>);

/// The network's end.
pub type NetworkEvents = mpsc::UnboundedReceiver<NetworkEvent>;

/// A new port and its other end.
#[must_use]
pub fn channel() -> (NetworkPort, NetworkEvents) {
    let (tx, rx) = mpsc::unbounded_channel();
    (NetworkPort(tx), rx)
}

impl NetworkPort {
    /// Tells the network (an ended network is ignored: the station goes on).
    pub fn tell(&self, event: NetworkEvent) {
        let _ = self.0.send(event);
    }
}
