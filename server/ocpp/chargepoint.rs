//! One station as an OCPP 1.6J charge point: a task that holds the WebSocket link to
//! the central system, boots, beats, reports the connector's status, turns the
//! station's charges into transactions and serves the central system's requests.
//!
//! # What it owns
//!
//! * **The link**: `ws://URL/<charge_point_id>` with the `ocpp1.6` subprotocol and basic
//!   auth (security profile 1), or `wss://` with TLS (profile 2: the central system's
//!   certificate checked against a configured CA or Mozilla's roots). Lost, it is
//!   reconnected with backoff (1 s doubling to 60 s) and booted again.
//! * **The order of what is sent**: one CALL at a time ([`Outstanding`]); the outbox of
//!   transaction messages first, in their order, then the rest (Authorize, status,
//!   heartbeat) in theirs. So a `StartTransaction` always precedes the `Charging` status
//!   it causes, and a `StopTransaction` the `Finishing`.
//! * **Nothing of a transaction is lost**: `StartTransaction`, its `MeterValues` and
//!   `StopTransaction` are stored in the outbox (SQLite) before they are sent and deleted
//!   once answered; after a lost link or a restart they go out in order. A transaction
//!   the service stopped in the middle of (found open at start) is stopped with
//!   `PowerLoss` and its last meter reading.
//!
//! # How the station's sessions map onto OCPP
//!
//! * A session (REST or RemoteStartTransaction) is `Preparing` from queued to seated.
//! * Seated and seen by the EVSE, the station asks to authorize the session's id tag
//!   (its own `id_tag`, else the configured default): `Authorize` — or, for a session the
//!   central system started itself, nothing (`AuthorizeRemoteTxRequests` is false).
//!   Offline, `AllowOfflineTxForUnknownId` decides. Refused, no energy flows and the
//!   session fails `not_authorized` after the plug is out.
//! * Authorized: `StartTransaction` (meterStart: the EVSE meter's register), then
//!   `MeterValues` every `MeterValueSampleInterval` s, then, when charging ends (before
//!   the plug comes out), `StopTransaction` with the reason: `Local` (the session's
//!   target, the car full, a REST or dashboard stop, the station's maximum), `Remote`
//!   (RemoteStopTransaction), `UnlockCommand`, `SoftReset`/`HardReset`,
//!   `EVDisconnected` (the pilot lost the car), `EmergencyStop`, `Other` (a fault on the
//!   EVSE's side or the robot's), `Reboot` (the service stopped mid-charge), `PowerLoss`
//!   (found open at start: the process was killed).
//! * The connector's status follows [`super::status`].

use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use base64::Engine as _;
use futures_util::{SinkExt as _, StreamExt as _};
use serde::Serialize;
use serde_json::{Value, json};
use tokio::net::TcpStream;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tokio::time::{Instant, sleep_until};
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, Message};
use tokio_tungstenite::{Connector, MaybeTlsStream, WebSocketStream};

use super::frame::{Answer, ErrorCode, Frame, IdSource, Outstanding};
use super::keys::Configuration;
use super::messages::{
    AuthorizationStatus, Authorize, AuthorizeConf, AvailabilityStatus, AvailabilityType,
    BootNotification, BootNotificationConf, ChargePointErrorCode, ChargePointStatus, CiString,
    ConfigurationStatus, DataTransferStatus, IdTag, Incoming, MessageTrigger, MeterValues, Reading,
    ReadingContext, RegistrationStatus, RemoteStartStopStatus, ResetType, StartTransaction,
    StartTransactionConf, StatusConf, StatusNotification, StopReason, StopTransaction,
    TriggerMessageStatus, UnlockStatus,
};
use super::status::{ChargePhase, ConnectorStatus, StationView, connector_status};
use crate::bay::estimated_socket;
use crate::store::ocpp::OutboxAction;
use crate::store::{NewSession, SessionId, Store, now_ms, rfc3339 as timestamp};
use crate::supervisor::network::{
    Authorization, ChargeEnd, MeterSnapshot, NetworkConfig, NetworkEvent, NetworkEvents,
};
use crate::supervisor::{Order, StationHandle};

/// The OCPP-J subprotocol.
pub const SUBPROTOCOL: &str = "ocpp1.6";
/// The first reconnection waits this; each failure doubles it up to [`MAX_BACKOFF`].
const FIRST_BACKOFF: Duration = Duration::from_secs(1);
/// The longest wait between reconnections.
const MAX_BACKOFF: Duration = Duration::from_secs(60);
/// A boot whose answer did not come is tried again after this.
const BOOT_RETRY: Duration = Duration::from_secs(10);
/// A connection attempt (TCP and the WebSocket handshake) gives up after this.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// The only connector.
const CONNECTOR: u32 = 1;

/// What the station tells the central system about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BootInfo {
    /// `chargePointVendor`.
    pub vendor: CiString<20>,
    /// `chargePointModel`.
    pub model: CiString<20>,
    /// `chargePointSerialNumber`.
    pub serial: Option<CiString<25>>,
    /// `firmwareVersion`.
    pub firmware: CiString<50>,
}

impl BootInfo {
    /// TeslaCharge, `TC-UR10-T2` (a simulated station `TC-SIM`), the station's id as
    /// its serial, this build's version as its firmware.
    #[must_use]
    pub fn for_station(station: &StationHandle) -> Self {
        let model = if station.config().is_simulated() {
            "TC-SIM"
        } else {
            "TC-UR10-T2"
        };
        Self {
            vendor: CiString::truncated("TeslaCharge"),
            model: CiString::truncated(model),
            serial: Some(CiString::truncated(station.id().as_str())),
            firmware: CiString::truncated(concat!("teslacharge ", env!("CARGO_PKG_VERSION"))),
        }
    }
}

/// How long a shutdown waits for the answer to a CALL already sent before it closes.
const SHUTDOWN_ANSWER_WAIT: Duration = Duration::from_secs(2);

/// The running charge point.
#[derive(Debug)]
pub struct ChargePointHandle {
    stop: oneshot::Sender<()>,
    task: JoinHandle<()>,
}

impl ChargePointHandle {
    /// Closes the link and ends the task, once the station's last events are stored.
    pub async fn shutdown(self) {
        let _ = self.stop.send(());
        let _ = self.task.await;
    }
}

/// Starts the charge point of `station`, fed by the station task's `events`.
#[must_use]
pub fn spawn(
    config: NetworkConfig,
    station: StationHandle,
    store: Store,
    events: NetworkEvents,
) -> ChargePointHandle {
    let (stop, stopped) = oneshot::channel();
    let boot = BootInfo::for_station(&station);
    let cp = ChargePoint {
        ids: IdSource::new(&format!("{:x}", now_ms())),
        config,
        boot,
        station,
        store,
        keys: Configuration::default(),
        queue: VecDeque::new(),
        charges: HashMap::new(),
        remote_started: HashSet::new(),
        stop_reasons: HashMap::new(),
        authorizing: HashMap::new(),
        last_status: None,
        outbox_retry_at: None,
        outbox_empty: false,
        started: Instant::now(),
    };
    let task = tokio::spawn(cp.run(events, stopped));
    ChargePointHandle { stop, task }
}

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// Why a link could not be made.
#[derive(Debug, thiserror::Error)]
enum LinkError {
    #[error("the URL {0:?} does not make a WebSocket request: {1}")]
    Url(String, String),
    #[error("cannot connect to {0}: {1}")]
    Connect(String, String),
    #[error("connecting to {0} took longer than {1:?}")]
    Timeout(String, Duration),
    #[error("{0} did not accept the ocpp1.6 subprotocol (it answered {1:?})")]
    Subprotocol(String, Option<String>),
    #[error("the trusted CA file {0}: {1}")]
    Ca(String, String),
}

/// TLS for `wss://`: rustls on ring, trusting the configured CA's certificates or, when
/// there is none, Mozilla's roots (as a browser would).
fn tls(config: &NetworkConfig) -> Result<Connector, LinkError> {
    use rustls::pki_types::CertificateDer;
    use rustls::pki_types::pem::PemObject as _;
    let mut roots = rustls::RootCertStore::empty();
    match &config.trusted_ca {
        Some(ca) => {
            let bad = |e: String| LinkError::Ca(ca.path.display().to_string(), e);
            for cert in CertificateDer::pem_slice_iter(&ca.pem) {
                roots
                    .add(cert.map_err(|e| bad(e.to_string()))?)
                    .map_err(|e| bad(e.to_string()))?;
            }
        }
        None => roots.extend(webpki_roots::TLS_SERVER_ROOTS.iter().cloned()),
    }
    // ring, not aws-lc-rs: a fraction of the build (aws-lc is a C library of its own).
    // rustls deprecates ring's provider for lacking post-quantum key exchange, which a
    // central system's OCPP 1.6 security profile (TLS 1.2 or 1.3) does not ask for.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let tls = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| LinkError::Url(config.endpoint(), e.to_string()))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Connector::Rustls(Arc::new(tls)))
}

async fn connect(config: &NetworkConfig) -> Result<Ws, LinkError> {
    let url = config.endpoint();
    let mut request = url
        .as_str()
        .into_client_request()
        .map_err(|e| LinkError::Url(url.clone(), e.to_string()))?;
    let headers = request.headers_mut();
    headers.insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(SUBPROTOCOL),
    );
    if let Some(password) = &config.password {
        let credentials = base64::engine::general_purpose::STANDARD
            .encode(format!("{}:{password}", config.charge_point_id));
        let value = HeaderValue::from_str(&format!("Basic {credentials}"))
            .map_err(|e| LinkError::Url(url.clone(), e.to_string()))?;
        headers.insert("Authorization", value);
    }
    let connector = if config.is_tls() {
        Some(tls(config)?)
    } else {
        None
    };
    // Nagle off: OCPP's messages are small and each waits for its answer.
    let connecting =
        tokio_tungstenite::connect_async_tls_with_config(request, None, true, connector);
    let (ws, response) = tokio::time::timeout(CONNECT_TIMEOUT, connecting)
        .await
        .map_err(|_| LinkError::Timeout(url.clone(), CONNECT_TIMEOUT))?
        .map_err(|e| LinkError::Connect(url.clone(), e.to_string()))?;
    let agreed = response
        .headers()
        .get("Sec-WebSocket-Protocol")
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    if agreed.as_deref() != Some(SUBPROTOCOL) {
        return Err(LinkError::Subprotocol(url, agreed));
    }
    Ok(ws)
}

/// Where the boot is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Registration {
    /// Not yet answered (or due again at the instant).
    Booting(Instant),
    /// Accepted: everything may be sent.
    Accepted,
}

/// The CALL waiting for its answer, and what it was for.
#[derive(Debug)]
enum Sent {
    Boot,
    Heartbeat,
    Status,
    Authorize(SessionId),
    Outbox {
        seq: i64,
        action: OutboxAction,
        session: SessionId,
    },
}

/// A CALL to send when the link is free (transaction messages are in the outbox).
#[derive(Debug)]
enum Queued {
    Status {
        connector: u32,
        status: ConnectorStatus,
    },
    Heartbeat,
    Boot,
    Authorize {
        session: SessionId,
        id_tag: IdTag,
    },
}

/// One open link.
struct Link {
    ws: Ws,
    registration: Registration,
    outstanding: Outstanding,
    sent: Option<Sent>,
    /// When the last CALL went out (a heartbeat is due an interval after).
    last_call: Instant,
    /// Close the link once the current answers are out (a Reset).
    close_after_answers: bool,
}

/// A session's charge, as heard from the station.
#[derive(Debug, Clone, Copy)]
struct Charge {
    phase: ChargePhase,
    last: Option<MeterSnapshot>,
    /// When the last MeterValues was stored (Unix ms).
    last_meter_ms: i64,
    /// When the register was last stored with the transaction (Unix ms).
    last_register_ms: i64,
}

struct ChargePoint {
    config: NetworkConfig,
    boot: BootInfo,
    station: StationHandle,
    store: Store,
    keys: Configuration,
    ids: IdSource,
    queue: VecDeque<Queued>,
    charges: HashMap<SessionId, Charge>,
    /// Sessions the central system started (no Authorize for them).
    remote_started: HashSet<SessionId>,
    /// Why a session the central system stopped (or reset, or unlocked) ends.
    stop_reasons: HashMap<SessionId, StopReason>,
    /// Authorize CALLs waiting for their answer, with the station's reply.
    authorizing: HashMap<SessionId, oneshot::Sender<Authorization>>,
    /// The last connector status queued on this link, and the charge point's
    /// (connector 0).
    last_status: Option<(ConnectorStatus, ConnectorStatus)>,
    /// The outbox waits until this after a failed send.
    outbox_retry_at: Option<Instant>,
    /// The outbox was found empty and nothing was stored since: no need to read it.
    outbox_empty: bool,
    /// The clock [`Outstanding`] counts in.
    started: Instant,
}

/// What `select!` woke for.
enum Wake {
    Stop,
    Event(Option<NetworkEvent>),
    Status,
    Connected(Box<Result<Ws, LinkError>>),
    Frame(Option<Result<Message, tokio_tungstenite::tungstenite::Error>>),
    Tick,
}

async fn maybe_connecting(
    connecting: &mut Option<JoinHandle<Result<Ws, LinkError>>>,
) -> Result<Ws, LinkError> {
    match connecting {
        Some(handle) => {
            let result = handle.await;
            *connecting = None;
            result.unwrap_or_else(|e| Err(LinkError::Connect("?".to_owned(), e.to_string())))
        }
        None => std::future::pending().await,
    }
}

async fn maybe_frame(
    link: &mut Option<Link>,
) -> Option<Result<Message, tokio_tungstenite::tungstenite::Error>> {
    match link {
        Some(l) => l.ws.next().await,
        None => std::future::pending().await,
    }
}

impl ChargePoint {
    fn now_s(&self) -> u64 {
        self.started.elapsed().as_secs()
    }

    fn station_id(&self) -> String {
        self.station.id().as_str().to_owned()
    }

    async fn run(mut self, mut events: NetworkEvents, mut stop: oneshot::Receiver<()>) {
        self.stop_interrupted().await;
        let mut status = self.station.watch_status();
        let mut link: Option<Link> = None;
        let mut connecting: Option<JoinHandle<Result<Ws, LinkError>>> = None;
        let mut backoff = FIRST_BACKOFF;
        let mut reconnect_at = Instant::now();
        let mut tick = tokio::time::interval(Duration::from_millis(200));
        loop {
            let idle = link.is_none() && connecting.is_none();
            let wake = tokio::select! {
                biased;
                _ = &mut stop => Wake::Stop,
                event = events.recv() => Wake::Event(event),
                changed = status.changed() => {
                    if changed.is_err() { Wake::Stop } else { Wake::Status }
                }
                result = maybe_connecting(&mut connecting) => Wake::Connected(Box::new(result)),
                frame = maybe_frame(&mut link) => Wake::Frame(frame),
                () = sleep_until(reconnect_at), if idle => {
                    let config = self.config.clone();
                    connecting = Some(tokio::spawn(async move { connect(&config).await }));
                    continue;
                }
                _ = tick.tick() => Wake::Tick,
            };
            match wake {
                Wake::Stop => break,
                Wake::Event(None) => break,
                Wake::Event(Some(event)) => self.on_event(event, link.as_mut()).await,
                Wake::Status => self.status_changed(),
                Wake::Connected(result) => match *result {
                    Ok(ws) => {
                        tracing::info!(station = %self.station.id(), url = %self.config.endpoint(),
                        "OCPP: connected to the central system");
                        backoff = FIRST_BACKOFF;
                        self.last_status = None;
                        self.queue.clear();
                        link = Some(Link {
                            ws,
                            registration: Registration::Booting(Instant::now()),
                            outstanding: Outstanding::new(self.keys.connection_timeout_s),
                            sent: None,
                            last_call: Instant::now(),
                            close_after_answers: false,
                        });
                    }
                    Err(e) => {
                        tracing::warn!(station = %self.station.id(),
                        "OCPP: {e}; trying again in {backoff:?}");
                        reconnect_at = Instant::now() + backoff;
                        backoff = (backoff * 2).min(MAX_BACKOFF);
                    }
                },
                Wake::Frame(frame) => {
                    let alive = match frame {
                        Some(Ok(Message::Text(text))) => {
                            if let Some(l) = link.as_mut() {
                                self.on_text(l, text.as_str()).await;
                            }
                            true
                        }
                        Some(Ok(Message::Close(_)) | Err(_)) | None => false,
                        Some(Ok(_)) => true, // ping/pong are answered by tungstenite
                    };
                    if !alive {
                        tracing::warn!(station = %self.station.id(),
                            "OCPP: the link to the central system closed; reconnecting");
                        self.link_lost(link.take());
                        reconnect_at = Instant::now() + backoff;
                    }
                }
                Wake::Tick => {
                    if let Some(l) = link.as_mut() {
                        self.timeouts(l).await;
                    }
                }
            }
            let closing = link.as_ref().is_some_and(|l| l.close_after_answers);
            if closing {
                if let Some(mut l) = link.take() {
                    let _ = l.ws.close(None).await;
                    self.link_lost(Some(l));
                }
                reconnect_at = Instant::now();
                continue;
            }
            if let Some(l) = link.as_mut()
                && let Err(e) = self.pump(l).await
            {
                tracing::warn!(station = %self.station.id(), "OCPP: sending failed: {e}");
                self.link_lost(link.take());
                reconnect_at = Instant::now() + backoff;
            }
        }
        // Whatever the station said last is stored before the task ends; a charge the
        // shutdown cut short (its station stopped charging) ends with `Reboot`.
        while let Ok(event) = events.try_recv() {
            self.on_event(event, None).await;
        }
        let open: Vec<(SessionId, Option<MeterSnapshot>)> = self
            .charges
            .iter()
            .filter(|(_, c)| matches!(c.phase, ChargePhase::Started { .. }))
            .map(|(s, c)| (*s, c.last))
            .collect();
        for (session, last) in open {
            let register = last.and_then(|l| l.register_wh);
            self.stop_transaction(session, register, now_ms(), StopReason::Reboot, last)
                .await;
        }
        if let Some(mut l) = link {
            // The answer to a CALL already sent is read first (bounded), so that the
            // central system is not cut off while it replies; then a close that says why.
            let deadline = Instant::now() + SHUTDOWN_ANSWER_WAIT;
            while l.outstanding.pending().is_some() {
                match tokio::time::timeout_at(deadline, l.ws.next()).await {
                    Ok(Some(Ok(Message::Text(text)))) => self.on_text(&mut l, text.as_str()).await,
                    Ok(Some(Ok(_))) => {}
                    _ => break,
                }
            }
            let going_away = CloseFrame {
                code: CloseCode::Away,
                reason: "the charge point is shutting down".into(),
            };
            let _ = l.ws.close(Some(going_away)).await;
        }
        if let Some(c) = connecting {
            c.abort();
        }
    }

    /// The link ended: the pending CALL is given up (an outbox message stays stored and
    /// goes again), an Authorize waiting for its answer is decided locally.
    fn link_lost(&mut self, link: Option<Link>) {
        if let Some(Sent::Authorize(session)) = link.and_then(|l| l.sent) {
            self.authorize_locally(session, "the link to the central system closed");
        }
        self.queue.clear();
        self.last_status = None;
        // Authorize CALLs still queued are decided locally too.
        let waiting: Vec<SessionId> = self.authorizing.keys().copied().collect();
        for session in waiting {
            self.authorize_locally(session, "the link to the central system closed");
        }
    }

    fn authorize_locally(&mut self, session: SessionId, why: &str) {
        let Some(reply) = self.authorizing.remove(&session) else {
            return;
        };
        let answer = if self.keys.allow_offline_tx_for_unknown_id {
            tracing::warn!(station = %self.station.id(), %session,
                "OCPP: authorizing offline ({why}; AllowOfflineTxForUnknownId)");
            Authorization::Accepted
        } else {
            Authorization::Refused(format!("offline: {why}"))
        };
        let _ = reply.send(answer);
    }

    // ---- the station's events ---------------------------------------------------

    async fn on_event(&mut self, event: NetworkEvent, link: Option<&mut Link>) {
        let registered = link.is_some_and(|l| l.registration == Registration::Accepted);
        match event {
            NetworkEvent::Authorize {
                session,
                id_tag,
                reply,
            } => {
                if self.remote_started.contains(&session) {
                    let _ = reply.send(Authorization::Accepted);
                    return;
                }
                self.authorizing.insert(session, reply);
                if registered {
                    let id_tag = self.id_tag(id_tag.as_deref());
                    self.queue.push_back(Queued::Authorize { session, id_tag });
                } else {
                    self.authorize_locally(session, "no registered link to the central system");
                }
            }
            NetworkEvent::ChargeStarted {
                session,
                meter_start_wh,
                at_ms,
            } => {
                let tag = match self.store.get_session(&session).await {
                    Ok(Some(row)) => row.id_tag,
                    _ => None,
                };
                let id_tag = self.id_tag(tag.as_deref());
                let start = StartTransaction {
                    connector_id: CONNECTOR,
                    id_tag: id_tag.clone(),
                    meter_start: i64::from(meter_start_wh),
                    timestamp: timestamp(at_ms),
                };
                self.store_message(|store, station| async move {
                    store
                        .ocpp_start_transaction(
                            &station,
                            &session,
                            id_tag.as_str(),
                            i64::from(meter_start_wh),
                            &to_value(&start),
                        )
                        .await
                })
                .await;
                let charge = self.charges.entry(session).or_insert(Charge {
                    phase: ChargePhase::NotStarted,
                    last: None,
                    last_meter_ms: at_ms,
                    last_register_ms: at_ms,
                });
                // The pilot as last polled: the car seen, nothing offered yet. The status
                // stays `Preparing` until the first offer (see `super::status`).
                let (cp, pwm) = charge
                    .last
                    .map_or((crate::devices::CpState::B, false), |l| (l.cp, l.pwm));
                charge.phase = ChargePhase::Started { cp, pwm };
                charge.last_meter_ms = at_ms;
                charge.last_register_ms = at_ms;
            }
            NetworkEvent::Meter { session, snapshot } => {
                let interval_ms =
                    i64::try_from(self.keys.meter_value_sample_interval_s.saturating_mul(1000))
                        .unwrap_or(i64::MAX);
                // Kept from the first poll (the pilot as the car was seen), before any
                // transaction.
                let charge = self.charges.entry(session).or_insert(Charge {
                    phase: ChargePhase::NotStarted,
                    last: None,
                    last_meter_ms: snapshot.at_ms,
                    last_register_ms: snapshot.at_ms,
                });
                charge.last = Some(snapshot);
                if matches!(charge.phase, ChargePhase::Started { .. }) {
                    charge.phase = ChargePhase::Started {
                        cp: snapshot.cp,
                        pwm: snapshot.pwm,
                    };
                }
                let started = matches!(charge.phase, ChargePhase::Started { .. });
                let due = started
                    && interval_ms > 0
                    && snapshot.at_ms - charge.last_meter_ms >= interval_ms;
                // The register with the transaction once a second: what a `PowerLoss` stop
                // after a kill reports.
                let keep = started && snapshot.at_ms - charge.last_register_ms >= 1000;
                match snapshot.register_wh {
                    Some(register) if due => {
                        charge.last_meter_ms = snapshot.at_ms;
                        charge.last_register_ms = snapshot.at_ms;
                        self.store_meter(
                            session,
                            &snapshot,
                            register,
                            ReadingContext::SamplePeriodic,
                        )
                        .await;
                    }
                    Some(register) if keep => {
                        charge.last_register_ms = snapshot.at_ms;
                        if let Err(e) = self
                            .store
                            .ocpp_last_register(&session, i64::from(register))
                            .await
                        {
                            tracing::warn!(%session, "OCPP: cannot store the meter: {e}");
                        }
                    }
                    _ => {}
                }
            }
            NetworkEvent::ChargeEnded {
                session,
                meter_stop_wh,
                at_ms,
                end,
            } => {
                let reason = self.stop_reasons.remove(&session).unwrap_or(match end {
                    ChargeEnd::TargetReached
                    | ChargeEnd::CarFull
                    | ChargeEnd::Stopped
                    | ChargeEnd::MaxDuration => StopReason::Local,
                    ChargeEnd::PlugLost => StopReason::EvDisconnected,
                    ChargeEnd::Fault => StopReason::Other,
                });
                let last = self.charges.get(&session).and_then(|c| c.last);
                self.stop_transaction(session, meter_stop_wh, at_ms, reason, last)
                    .await;
                if let Some(c) = self.charges.get_mut(&session) {
                    c.phase = ChargePhase::Ended;
                }
            }
            NetworkEvent::SessionEnded {
                session,
                reason,
                at_ms,
                ..
            } => {
                let why = self
                    .stop_reasons
                    .remove(&session)
                    .unwrap_or(match reason.as_deref() {
                        Some("emergency_stop") => StopReason::EmergencyStop,
                        Some("stopped") => StopReason::Local,
                        _ => StopReason::Other,
                    });
                let last = self.charges.remove(&session).and_then(|c| c.last);
                self.stop_transaction(session, None, at_ms, why, last).await;
                self.remote_started.remove(&session);
            }
        }
        self.status_changed();
    }

    /// The id tag of a session: its own, else the configured default.
    fn id_tag(&self, tag: Option<&str>) -> IdTag {
        tag.and_then(|t| IdTag::new(t).ok())
            .unwrap_or_else(|| IdTag::truncated(&self.config.default_id_tag))
    }

    /// Stores a transaction message (logged if the store fails: the station goes on).
    async fn store_message<F, Fut>(&mut self, write: F)
    where
        F: FnOnce(Store, String) -> Fut,
        Fut: Future<Output = Result<(), crate::store::StoreError>>,
    {
        self.outbox_empty = false;
        if let Err(e) = write(self.store.clone(), self.station_id()).await {
            tracing::error!(station = %self.station.id(),
                "OCPP: cannot store a transaction message: {e}");
        }
    }

    async fn store_meter(
        &mut self,
        session: SessionId,
        snapshot: &MeterSnapshot,
        register: u32,
        context: ReadingContext,
    ) {
        let reading = Reading {
            timestamp: timestamp(snapshot.at_ms),
            register_wh: register,
            power_w: snapshot.power_w,
            current_a: snapshot.current_a,
            soc_pct: snapshot.soc_pct,
        };
        let values = MeterValues {
            connector_id: CONNECTOR,
            transaction_id: None, // filled in when sent
            meter_value: vec![reading.meter_value(context)],
        };
        self.store_message(|store, station| async move {
            store
                .ocpp_meter_values(&station, &session, i64::from(register), &to_value(&values))
                .await
        })
        .await;
    }

    /// Stores the StopTransaction of a session's transaction, if it has one still open.
    async fn stop_transaction(
        &mut self,
        session: SessionId,
        meter_stop_wh: Option<u32>,
        at_ms: i64,
        reason: StopReason,
        last: Option<MeterSnapshot>,
    ) {
        let tx = match self.store.ocpp_transaction(&session).await {
            Ok(Some(tx)) if !tx.stopped => tx,
            Ok(_) => return,
            Err(e) => {
                tracing::error!(%session, "OCPP: cannot read the transaction: {e}");
                return;
            }
        };
        let meter_stop = meter_stop_wh.map_or(tx.last_register_wh, i64::from);
        let reading = |register: i64, at_ms: i64, context, last: Option<MeterSnapshot>| {
            Reading {
                timestamp: timestamp(at_ms),
                register_wh: u32::try_from(register).unwrap_or(0),
                power_w: last.and_then(|l| l.power_w),
                current_a: last.and_then(|l| l.current_a),
                soc_pct: last.and_then(|l| l.soc_pct),
            }
            .meter_value(context)
        };
        let stop = StopTransaction {
            id_tag: IdTag::new(tx.id_tag.clone()).ok(),
            meter_stop,
            timestamp: timestamp(at_ms),
            transaction_id: 0, // filled in when sent
            reason: Some(reason),
            transaction_data: Some(vec![
                reading(
                    tx.meter_start_wh,
                    tx.started_at_ms,
                    ReadingContext::TransactionBegin,
                    None,
                ),
                reading(meter_stop, at_ms, ReadingContext::TransactionEnd, last),
            ]),
        };
        let payload = to_value(&stop);
        self.outbox_empty = false;
        match self
            .store
            .ocpp_stop_transaction(&self.station_id(), &session, &payload)
            .await
        {
            Ok(true) => tracing::info!(station = %self.station.id(), %session,
                ?reason, meter_stop, "OCPP: transaction stopped"),
            Ok(false) => {}
            Err(e) => tracing::error!(station = %self.station.id(),
                "OCPP: cannot store a StopTransaction: {e}"),
        }
    }

    /// Transactions the service stopped in the middle of without closing them (killed,
    /// or the power cut; found open at start): stopped now, `PowerLoss`, at their last
    /// meter reading as stored (at most a second old).
    async fn stop_interrupted(&mut self) {
        let open = match self.store.ocpp_open_transactions(&self.station_id()).await {
            Ok(open) => open,
            Err(e) => {
                tracing::error!("OCPP: cannot read the open transactions: {e}");
                return;
            }
        };
        for tx in open {
            tracing::warn!(station = %self.station.id(), session = %tx.session_id,
                "OCPP: a transaction was open when the service stopped: stopping it (PowerLoss)");
            self.stop_transaction(tx.session_id, None, now_ms(), StopReason::PowerLoss, None)
                .await;
        }
    }

    // ---- the connector's status ------------------------------------------------------

    fn view(&self) -> StationView {
        let status = self.station.status();
        let current = status.current;
        StationView {
            connected: status.robot.is_some(),
            healthy: status.healthy,
            problem: status.problem,
            locked: status.locked_by.is_some(),
            in_service: status.in_service,
            session: current.map(|c| c.state),
            charge: current
                .and_then(|c| self.charges.get(&c.session_id))
                .map_or(ChargePhase::NotStarted, |c| c.phase),
        }
    }

    /// Queues a StatusNotification when the connector's status changed (on a
    /// registered link; a new link reports its status after its boot).
    fn status_changed(&mut self) {
        if self.last_status.is_none() {
            return; // not registered yet: the boot's answer reports it
        }
        let (connector, point) = self.statuses();
        let Some((last_connector, last_point)) = &self.last_status else {
            return;
        };
        let (connector_changed, point_changed) =
            (*last_connector != connector, *last_point != point);
        if point_changed {
            self.queue.push_back(Queued::Status {
                connector: 0,
                status: point.clone(),
            });
        }
        if connector_changed {
            self.queue.push_back(Queued::Status {
                connector: CONNECTOR,
                status: connector.clone(),
            });
        }
        self.last_status = Some((connector, point));
    }

    /// The connector's status, and the charge point's: the connector's when it is out of
    /// service or faulted, else `Available` (the charge point itself can take orders).
    fn statuses(&self) -> (ConnectorStatus, ConnectorStatus) {
        let connector = connector_status(&self.view());
        let point = match connector.status {
            ChargePointStatus::Unavailable | ChargePointStatus::Faulted => connector.clone(),
            _ => ConnectorStatus {
                status: ChargePointStatus::Available,
                error_code: ChargePointErrorCode::NoError,
                info: None,
            },
        };
        (connector, point)
    }

    /// After a boot is accepted: the charge point's and the connector's status.
    fn report_status(&mut self) {
        let (connector, point) = self.statuses();
        self.queue.push_back(Queued::Status {
            connector: 0,
            status: point.clone(),
        });
        self.queue.push_back(Queued::Status {
            connector: CONNECTOR,
            status: connector.clone(),
        });
        self.last_status = Some((connector, point));
    }

    // ---- sending ---------------------------------------------------------------------

    async fn send_call(
        &mut self,
        link: &mut Link,
        action: &str,
        payload: Value,
        sent: Sent,
    ) -> Result<(), tokio_tungstenite::tungstenite::Error> {
        let id = self.ids.next_id();
        if link
            .outstanding
            .sent(id.clone(), action, self.now_s())
            .is_err()
        {
            return Ok(()); // never: pump sends only with nothing outstanding
        }
        let frame = Frame::Call {
            id,
            action: action.to_owned(),
            payload,
        };
        link.sent = Some(sent);
        link.last_call = Instant::now();
        link.ws.send(Message::text(frame.to_text())).await
    }

    /// Sends the next CALL if none is outstanding: a boot until one is accepted; then
    /// the outbox, then the queue, then a heartbeat when one is due.
    async fn pump(&mut self, link: &mut Link) -> Result<(), tokio_tungstenite::tungstenite::Error> {
        if link.outstanding.pending().is_some() {
            return Ok(());
        }
        if let Registration::Booting(at) = link.registration {
            if Instant::now() >= at {
                let boot = BootNotification {
                    charge_point_vendor: self.boot.vendor.clone(),
                    charge_point_model: self.boot.model.clone(),
                    charge_point_serial_number: self.boot.serial.clone(),
                    firmware_version: Some(self.boot.firmware.clone()),
                };
                // Not sent again before its answer or timeout.
                link.registration = Registration::Booting(Instant::now() + BOOT_RETRY);
                return self
                    .send_call(link, "BootNotification", to_value(&boot), Sent::Boot)
                    .await;
            }
            return Ok(());
        }
        if !self.outbox_empty
            && self.outbox_retry_at.is_none_or(|at| Instant::now() >= at)
            && let Some((action, payload, sent)) = self.next_outbox().await
        {
            return self.send_call(link, action, payload, sent).await;
        }
        if let Some(next) = self.queue.pop_front() {
            let (action, payload, sent) = match next {
                Queued::Status { connector, status } => (
                    "StatusNotification",
                    to_value(&StatusNotification {
                        connector_id: connector,
                        error_code: status.error_code,
                        info: status.info,
                        status: status.status,
                        timestamp: Some(timestamp(now_ms())),
                    }),
                    Sent::Status,
                ),
                Queued::Heartbeat => ("Heartbeat", json!({}), Sent::Heartbeat),
                Queued::Boot => {
                    link.registration = Registration::Booting(Instant::now());
                    return Box::pin(self.pump(link)).await;
                }
                Queued::Authorize { session, id_tag } => (
                    "Authorize",
                    to_value(&Authorize { id_tag }),
                    Sent::Authorize(session),
                ),
            };
            return self.send_call(link, action, payload, sent).await;
        }
        let beat = Duration::from_secs(self.keys.heartbeat_interval_s);
        if link.last_call.elapsed() >= beat {
            return self
                .send_call(link, "Heartbeat", json!({}), Sent::Heartbeat)
                .await;
        }
        Ok(())
    }

    /// The outbox's oldest message, ready to send (its transaction's id filled in). A
    /// message whose transaction never got an id (its start was given up) is dropped.
    async fn next_outbox(&mut self) -> Option<(&'static str, Value, Sent)> {
        loop {
            let message = match self.store.ocpp_outbox(&self.station_id()).await {
                Ok(mut all) if !all.is_empty() => all.swap_remove(0),
                Ok(_) => {
                    self.outbox_empty = true;
                    return None;
                }
                Err(e) => {
                    tracing::error!("OCPP: cannot read the outbox: {e}");
                    return None;
                }
            };
            let mut payload = message.payload;
            if message.action != OutboxAction::StartTransaction {
                let id = match self.store.ocpp_transaction(&message.session_id).await {
                    Ok(Some(tx)) => tx.transaction_id,
                    _ => None,
                };
                let Some(id) = id else {
                    tracing::error!(session = %message.session_id,
                        "OCPP: dropping a {} of a transaction the central system never started",
                        message.action.as_str());
                    let _ = self.store.ocpp_sent(message.seq).await;
                    continue;
                };
                payload["transactionId"] = json!(id);
            }
            return Some((
                message.action.as_str(),
                payload,
                Sent::Outbox {
                    seq: message.seq,
                    action: message.action,
                    session: message.session_id,
                },
            ));
        }
    }

    // ---- what comes in ---------------------------------------------------------------

    async fn on_text(&mut self, link: &mut Link, text: &str) {
        let frame = match Frame::parse(text) {
            Ok(f) => f,
            Err(e) => {
                tracing::warn!(station = %self.station.id(), "OCPP: {e}");
                if let Some(reply) = e.reply() {
                    let _ = link.ws.send(Message::text(reply.to_text())).await;
                }
                return;
            }
        };
        match &frame {
            Frame::Call {
                id,
                action,
                payload,
            } => {
                let answer = match Incoming::parse(action, payload) {
                    Ok(call) => Frame::CallResult {
                        id: id.clone(),
                        payload: self.on_call(call, link).await,
                    },
                    Err(refusal) => {
                        tracing::info!(station = %self.station.id(), %action,
                            "OCPP: refused the central system's CALL: {}", refusal.description);
                        Frame::CallError {
                            id: id.clone(),
                            code: refusal.code,
                            description: refusal.description,
                            details: json!({}),
                        }
                    }
                };
                let _ = link.ws.send(Message::text(answer.to_text())).await;
            }
            Frame::CallResult { .. } | Frame::CallError { .. } => {
                match link.outstanding.answer(&frame) {
                    Some(Answer::Answered { result, .. }) => {
                        let sent = link.sent.take();
                        self.on_answer(link, sent, result).await;
                    }
                    Some(Answer::Unexpected(id)) => {
                        tracing::debug!("OCPP: an answer to no pending CALL ({id}): ignored");
                    }
                    None => {}
                }
            }
        }
    }

    async fn on_answer(
        &mut self,
        link: &mut Link,
        sent: Option<Sent>,
        result: Result<Value, (ErrorCode, String)>,
    ) {
        let Some(sent) = sent else { return };
        match sent {
            Sent::Boot => match result.map(serde_json::from_value::<BootNotificationConf>) {
                Ok(Ok(conf)) => {
                    let interval = u64::try_from(conf.interval).unwrap_or(0);
                    match conf.status {
                        RegistrationStatus::Accepted => {
                            tracing::info!(station = %self.station.id(), interval,
                                "OCPP: boot accepted");
                            if interval > 0 {
                                self.keys.heartbeat_interval_s = interval;
                            }
                            link.registration = Registration::Accepted;
                            self.report_status();
                        }
                        status => {
                            let wait = if interval > 0 {
                                Duration::from_secs(interval)
                            } else {
                                BOOT_RETRY
                            };
                            tracing::warn!(station = %self.station.id(), ?status,
                                "OCPP: boot not accepted; booting again in {wait:?}");
                            link.registration = Registration::Booting(Instant::now() + wait);
                        }
                    }
                }
                Ok(Err(e)) => {
                    tracing::warn!("OCPP: a BootNotification answer that does not read: {e}");
                    link.registration = Registration::Booting(Instant::now() + BOOT_RETRY);
                }
                Err((code, why)) => {
                    tracing::warn!("OCPP: the boot was refused ({code:?}: {why})");
                    link.registration = Registration::Booting(Instant::now() + BOOT_RETRY);
                }
            },
            Sent::Heartbeat | Sent::Status => {
                if let Err((code, why)) = result {
                    tracing::warn!("OCPP: the central system refused a message ({code:?}: {why})");
                }
            }
            Sent::Authorize(session) => {
                let conf = result
                    .ok()
                    .and_then(|v| serde_json::from_value::<AuthorizeConf>(v).ok());
                match conf.map(|c| c.id_tag_info) {
                    Some(info) => {
                        if let Some(reply) = self.authorizing.remove(&session) {
                            let answer = if info.status == AuthorizationStatus::Accepted {
                                Authorization::Accepted
                            } else {
                                Authorization::Refused(format!("{:?}", info.status))
                            };
                            let _ = reply.send(answer);
                        }
                    }
                    None => self.authorize_locally(session, "the Authorize was not answered"),
                }
            }
            Sent::Outbox {
                seq,
                action,
                session,
            } => self.outbox_answered(seq, action, session, result).await,
        }
    }

    async fn outbox_answered(
        &mut self,
        seq: i64,
        action: OutboxAction,
        session: SessionId,
        result: Result<Value, (ErrorCode, String)>,
    ) {
        match result {
            Ok(payload) => {
                if action == OutboxAction::StartTransaction {
                    match serde_json::from_value::<StartTransactionConf>(payload) {
                        Ok(conf) => {
                            if conf.id_tag_info.status != AuthorizationStatus::Accepted {
                                tracing::warn!(%session, status = ?conf.id_tag_info.status,
                                    "OCPP: the central system did not accept the transaction's id tag; the charge goes on (StopTransactionOnInvalidId is not supported)");
                            }
                            if let Err(e) = self
                                .store
                                .ocpp_set_transaction_id(&session, conf.transaction_id)
                                .await
                            {
                                tracing::error!("OCPP: cannot store the transaction id: {e}");
                                return; // the message stays: it is sent again
                            }
                        }
                        Err(e) => {
                            tracing::warn!(
                                "OCPP: a StartTransaction answer that does not read: {e}"
                            );
                            self.outbox_failed(seq).await;
                            return;
                        }
                    }
                }
                if let Err(e) = self.store.ocpp_sent(seq).await {
                    tracing::error!("OCPP: cannot clear a sent message: {e}");
                }
                self.outbox_retry_at = None;
            }
            Err((code, why)) => {
                tracing::warn!(%session, action = action.as_str(),
                    "OCPP: the central system refused a transaction message ({code:?}: {why})");
                self.outbox_failed(seq).await;
            }
        }
    }

    /// A transaction message not answered with a CALLRESULT: tried again later, or
    /// given up after `TransactionMessageAttempts`.
    async fn outbox_failed(&mut self, seq: i64) {
        let attempts = self
            .store
            .ocpp_attempt_failed(seq)
            .await
            .unwrap_or(i64::MAX);
        let limit = i64::try_from(self.keys.transaction_message_attempts).unwrap_or(i64::MAX);
        if attempts >= limit {
            tracing::error!(seq, attempts, "OCPP: giving up a transaction message");
            let _ = self.store.ocpp_sent(seq).await;
            self.outbox_retry_at = None;
        } else {
            let wait = self
                .keys
                .transaction_message_retry_interval_s
                .saturating_mul(u64::try_from(attempts).unwrap_or(1));
            self.outbox_retry_at = Some(Instant::now() + Duration::from_secs(wait));
        }
    }

    /// The pending CALL's answer is overdue: handled as a refusal.
    async fn timeouts(&mut self, link: &mut Link) {
        if let Some(p) = link.outstanding.expire(self.now_s()) {
            tracing::warn!(station = %self.station.id(), action = %p.action,
                "OCPP: no answer within {} s", self.keys.connection_timeout_s);
            let sent = link.sent.take();
            self.on_answer(
                link,
                sent,
                Err((ErrorCode::GenericError, "no answer".to_owned())),
            )
            .await;
        }
    }

    /// The central system's request, done (or refused); its answer.
    async fn on_call(&mut self, call: Incoming, link: &mut Link) -> Value {
        match call {
            Incoming::RemoteStartTransaction(req) => {
                let status = self
                    .remote_start(req.id_tag, req.connector_id, req.charging_profile.is_some())
                    .await;
                to_value(&StatusConf { status })
            }
            Incoming::RemoteStopTransaction(req) => {
                let status = match self
                    .store
                    .ocpp_session_of(&self.station_id(), req.transaction_id)
                    .await
                {
                    Ok(Some(session)) if self.stop_session(session, StopReason::Remote).await => {
                        RemoteStartStopStatus::Accepted
                    }
                    _ => RemoteStartStopStatus::Rejected,
                };
                to_value(&StatusConf { status })
            }
            Incoming::ChangeAvailability(req) => {
                let status = if req.connector_id > CONNECTOR {
                    AvailabilityStatus::Rejected
                } else {
                    let operative = req.kind == AvailabilityType::Operative;
                    self.station.set_in_service(operative);
                    let busy = self.station.status().current.is_some() || self.station.queued() > 0;
                    if !operative && busy {
                        AvailabilityStatus::Scheduled
                    } else {
                        AvailabilityStatus::Accepted
                    }
                };
                tracing::info!(station = %self.station.id(), kind = ?req.kind, ?status,
                    "OCPP: ChangeAvailability");
                self.status_changed();
                to_value(&StatusConf { status })
            }
            Incoming::Reset(req) => {
                let reason = match req.kind {
                    ResetType::Hard => StopReason::HardReset,
                    ResetType::Soft => StopReason::SoftReset,
                };
                if let Some(current) = self.station.status().current {
                    self.stop_session(current.session_id, reason).await;
                }
                // The station's service is not restarted: its link is, and it boots again.
                link.close_after_answers = true;
                to_value(&StatusConf {
                    status: RemoteStartStopStatus::Accepted,
                })
            }
            Incoming::UnlockConnector(req) => {
                let status = if req.connector_id != CONNECTOR {
                    UnlockStatus::NotSupported
                } else if let Some(current) = self.station.status().current {
                    if self
                        .stop_session(current.session_id, StopReason::UnlockCommand)
                        .await
                    {
                        UnlockStatus::Unlocked
                    } else {
                        UnlockStatus::UnlockFailed
                    }
                } else if self.station.status().locked_by.is_some() {
                    // The plug may be in a car; only an operator may decide it comes out.
                    UnlockStatus::UnlockFailed
                } else {
                    UnlockStatus::Unlocked
                };
                to_value(&StatusConf { status })
            }
            Incoming::TriggerMessage(req) => {
                let status = match req.requested_message {
                    MessageTrigger::BootNotification => {
                        self.queue.push_back(Queued::Boot);
                        TriggerMessageStatus::Accepted
                    }
                    MessageTrigger::Heartbeat => {
                        self.queue.push_back(Queued::Heartbeat);
                        TriggerMessageStatus::Accepted
                    }
                    MessageTrigger::StatusNotification => {
                        let (connector, point) = self.statuses();
                        let status = if req.connector_id == Some(0) {
                            point
                        } else {
                            connector
                        };
                        self.queue.push_back(Queued::Status {
                            connector: req.connector_id.unwrap_or(CONNECTOR).min(CONNECTOR),
                            status,
                        });
                        TriggerMessageStatus::Accepted
                    }
                    MessageTrigger::MeterValues => self.trigger_meter_values().await,
                    MessageTrigger::DiagnosticsStatusNotification
                    | MessageTrigger::FirmwareStatusNotification => {
                        TriggerMessageStatus::NotImplemented
                    }
                };
                to_value(&StatusConf { status })
            }
            Incoming::GetConfiguration(req) => {
                let keys: Option<Vec<&str>> = req
                    .key
                    .as_ref()
                    .map(|k| k.iter().map(CiString::as_str).collect());
                to_value(&self.keys.get(keys.as_deref()))
            }
            Incoming::ChangeConfiguration(req) => {
                let status = self.keys.change(req.key.as_str(), req.value.as_str());
                if status == ConfigurationStatus::Accepted {
                    tracing::info!(station = %self.station.id(), key = req.key.as_str(),
                        value = req.value.as_str(), "OCPP: configuration changed");
                }
                to_value(&StatusConf { status })
            }
            Incoming::DataTransfer => to_value(&StatusConf {
                status: DataTransferStatus::UnknownVendorId,
            }),
        }
    }

    /// MeterValues of the charge in progress, now (TriggerMessage).
    async fn trigger_meter_values(&mut self) -> TriggerMessageStatus {
        let current = self.station.status().current.map(|c| c.session_id);
        let charge = current.and_then(|s| self.charges.get(&s).map(|c| (s, *c)));
        match charge {
            Some((
                session,
                Charge {
                    last: Some(snapshot),
                    phase: ChargePhase::Started { .. },
                    ..
                },
            )) => match snapshot.register_wh {
                Some(register) => {
                    self.store_meter(session, &snapshot, register, ReadingContext::Trigger)
                        .await;
                    TriggerMessageStatus::Accepted
                }
                None => TriggerMessageStatus::Rejected,
            },
            _ => TriggerMessageStatus::Rejected,
        }
    }

    /// Stops a session of this station (its transaction ends with `reason`); whether it
    /// was active.
    async fn stop_session(&mut self, session: SessionId, reason: StopReason) -> bool {
        self.stop_reasons.insert(session, reason);
        match self.station.stop(session).await {
            Ok(outcome) => {
                tracing::info!(station = %self.station.id(), %session, ?reason, ?outcome,
                    "OCPP: session stopped by the central system");
                true
            }
            Err(e) => {
                self.stop_reasons.remove(&session);
                tracing::info!(station = %self.station.id(), %session, "OCPP: cannot stop: {e}");
                false
            }
        }
    }

    /// RemoteStartTransaction: a session for the bay's car, as a REST one would be.
    async fn remote_start(
        &mut self,
        id_tag: IdTag,
        connector: Option<u32>,
        with_profile: bool,
    ) -> RemoteStartStopStatus {
        let refuse = |why: &str| {
            tracing::info!(station = %self.station.id(), "OCPP: RemoteStartTransaction refused: {why}");
            RemoteStartStopStatus::Rejected
        };
        if connector.is_some_and(|c| c != CONNECTOR) {
            return refuse("no such connector");
        }
        if with_profile {
            return refuse("charging profiles are not supported");
        }
        if !self.station.config().is_simulated() {
            // A real bay's socket pose comes from its camera through the REST API.
            return refuse(
                "a real station needs the camera's socket estimate (start it over REST)",
            );
        }
        let slot = match self.station.reserve() {
            Ok(slot) => slot,
            Err(e) => return refuse(&e.to_string()),
        };
        let estimate = estimated_socket();
        let iso = *estimate.isometry();
        let (r, p, y) = iso.rotation.euler_angles();
        let t = iso.translation.vector;
        let new = NewSession {
            station_id: self.station_id(),
            vehicle_id: format!("ocpp:{}", id_tag.as_str()),
            owner_key_id: None,
            socket_pose: json!({ "position_m": [t.x, t.y, t.z], "rpy_rad": [r, p, y] }),
            scenario: None,
            target: None,
            id_tag: Some(id_tag.as_str().to_owned()),
        };
        let row = match self.store.create_session(&new).await {
            Ok(row) => row,
            Err(e) => return refuse(&format!("the session could not be stored: {e}")),
        };
        self.remote_started.insert(row.id);
        tracing::info!(station = %self.station.id(), session = %row.id, id_tag = id_tag.as_str(),
            "OCPP: session queued by RemoteStartTransaction");
        slot.send(Order {
            session: row,
            socket_estimate: estimate,
            sim: None,
            target: None,
        });
        RemoteStartStopStatus::Accepted
    }
}

fn to_value(v: &impl Serialize) -> Value {
    serde_json::to_value(v).unwrap_or(Value::Null)
}
