//! One station: its configuration, the handle the API holds, and what it publishes.
//!
//! The station task (see [`super::run`]) owns the station's drivers and runs sessions one
//! at a time. Everything else talks to it through a [`StationHandle`]:
//!
//! * **Orders** (new sessions) go through a bounded queue. The API first takes a
//!   [`QueueSlot`] ([`StationHandle::reserve`]): a full queue is refused before anything
//!   is stored, so a 409 never leaves a `queued` session behind that no one will run.
//! * **Controls** (stop, e-stop, acknowledge) go through their own channel, which the
//!   task reads while a session runs, so a stop is never stuck behind the queue.
//! * **Status** (health, the session in progress, the queue, the lock) is a `watch`: the
//!   newest value, read without waiting.
//! * **Live** messages (one per control cycle, and every state change) go to a
//!   `broadcast` channel that never blocks the sender: a receiver that falls behind is
//!   told how many it missed (`RecvError::Lagged`) and skips ahead.

use std::net::IpAddr;
use std::path::PathBuf;

use serde::Serialize;
use thiserror::Error;
use tokio::sync::{broadcast, mpsc, oneshot, watch};

use crate::bay::{ParkedCar, Scenario};
use crate::devices::{ControllerKind, CpState, FtTransport};
use crate::frames::{Base, Pose, Socket};
use crate::store::{
    ChargingSample, SessionId, SessionRow, SessionState, StoreError, TelemetrySample,
};
use crate::supervisor::network::NetworkConfig;
use crate::supervisor::simulated::ModelFile;

/// How many live messages a slow receiver may fall behind before it skips ahead: 2 s
/// at 500 Hz.
pub const LIVE_CAPACITY: usize = 1024;

/// A station's id as configured (1–64 bytes of `[A-Za-z0-9_-]`).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(transparent)]
pub struct StationId(String);

/// A station id that is not one.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("station id {0:?}: expected 1 to 64 characters of A-Z, a-z, 0-9, '_' or '-'")]
pub struct BadStationId(pub String);

impl StationId {
    /// Parses an id.
    ///
    /// # Errors
    /// [`BadStationId`] for an empty, too long or oddly spelled id.
    pub fn parse(s: &str) -> Result<Self, BadStationId> {
        let ok = !s.is_empty()
            && s.len() <= 64
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if ok {
            Ok(Self(s.to_owned()))
        } else {
            Err(BadStationId(s.to_owned()))
        }
    }

    /// The id.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for StationId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Where a real UR controller is reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotLink {
    /// The controller's address.
    pub host: IpAddr,
    /// RTDE (30004).
    pub rtde_port: u16,
    /// Secondary interface, for the script upload (30002).
    pub secondary_port: u16,
    /// Dashboard server (29999).
    pub dashboard_port: u16,
    /// CB3 (125 Hz) or e-Series (500 Hz).
    pub kind: ControllerKind,
}

/// Where a real FT-150 is reached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FtLink {
    /// Its own RS-485 line through a USB adapter (e.g. `/dev/ttyUSB0`).
    Serial {
        /// The device.
        device: PathBuf,
    },
    /// The Robotiq URCap's TCP streams on the UR controller.
    Urcap {
        /// Usually the robot's address.
        host: IpAddr,
        /// The stream (63351).
        stream_port: u16,
        /// The commands (63350).
        command_port: u16,
    },
}

/// Where a real station's EVSE (its AC charge controller) is reached: Modbus TCP with
/// the ESP32-EVSE register map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvseLink {
    /// Its address.
    pub host: IpAddr,
    /// Its Modbus TCP port (502).
    pub port: u16,
    /// Its unit id (1).
    pub unit: u8,
}

/// What a station is made of.
#[derive(Debug, Clone, PartialEq)]
pub enum StationBackend {
    /// A real UR10 and FT-150.
    Real {
        /// The robot.
        robot: RobotLink,
        /// The sensor.
        ft: FtLink,
        /// The charge controller.
        evse: EvseLink,
    },
    /// The simulated station, started in-process on 127.0.0.1 (ephemeral ports) and
    /// reached through the same drivers as a real one.
    Simulated {
        /// Its controller generation.
        kind: ControllerKind,
        /// How its FT-150 is served (and so reached).
        ft: FtTransport,
        /// Its physical model; `None` is the simulator's default (the identified model).
        model: Option<ModelFile>,
    },
}

/// Per-station limits on top of the controller's own (the lower one wins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationLimits {
    /// Abort above this force component (N).
    pub max_force_n: f64,
    /// Abort above this torque component (N·m).
    pub max_torque_nm: f64,
    /// The longest approach or retract move (s).
    pub move_timeout_s: f64,
    /// The longest charging dwell a session may ask for (s; simulated stations).
    pub max_charge_s: f64,
    /// In the improved mode, a plug-in that fails on the controller's own limits (its
    /// time budget, no progress, a force or torque limit) backs off and tries again this many times
    /// (`control::motion::retry_pose`: from the estimate, then against the failed turn);
    /// the paper's modes run once, as the paper did.
    pub plug_in_retries: u32,
}

impl Default for StationLimits {
    /// 120 N, 12 N·m (the controller's defaults), 20 s per move, 1 h of charging, and
    /// 4 retries (what `sim batch` measures the improved mode with).
    fn default() -> Self {
        Self {
            max_force_n: 120.0,
            max_torque_nm: 12.0,
            move_timeout_s: 20.0,
            max_charge_s: 3600.0,
            plug_in_retries: 4,
        }
    }
}

/// One station, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct StationConfig {
    /// Its id.
    pub id: StationId,
    /// Its robot and sensor.
    pub backend: StationBackend,
    /// Orders that may wait while one runs (at least 1).
    pub queue_capacity: usize,
    /// Limits.
    pub limits: StationLimits,
    /// Its charging network (an OCPP central system); `None`: none, every car may charge.
    pub network: Option<NetworkConfig>,
}

impl StationConfig {
    /// `sim-1`: the simulated CB3 station `serve --sim` adds, its FT-150 on the serial
    /// line, a queue of 4.
    #[must_use]
    pub fn simulated(id: StationId) -> Self {
        Self {
            id,
            backend: StationBackend::Simulated {
                kind: ControllerKind::Cb3,
                ft: FtTransport::Serial,
                model: None,
            },
            queue_capacity: 4,
            limits: StationLimits::default(),
            network: None,
        }
    }

    /// Whether the station is simulated (sessions may carry a scenario).
    #[must_use]
    pub const fn is_simulated(&self) -> bool {
        matches!(self.backend, StationBackend::Simulated { .. })
    }

    /// Its robot controller's generation (and so its arm: a UR10 on CB3, a UR10e on
    /// e-Series).
    #[must_use]
    pub const fn controller(&self) -> ControllerKind {
        match &self.backend {
            StationBackend::Real { robot, .. } => robot.kind,
            StationBackend::Simulated { kind, .. } => *kind,
        }
    }
}

/// What the simulated car is like: the socket's true errors against the camera's
/// estimate (the `sim run` flags), and the car itself (battery, charger, state of charge).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimScenario {
    /// The errors and the noise seed.
    pub scenario: Scenario,
    /// The car behind the socket.
    pub car: ParkedCar,
}

/// What a session charges to: it ends charging there (or earlier: the car full, a stop,
/// the station's maximum duration, a fault).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChargeTarget {
    /// This much energy into the car, as the EVSE's meter counts it (Wh).
    EnergyWh(f64),
    /// The car's state of charge (%). Only a simulated car tells it: IEC 61851-1's
    /// pilot carries no state of charge.
    SocPct(f64),
}

/// A session handed to the station: already stored as `queued`.
#[derive(Debug, Clone)]
pub struct Order {
    /// The stored session.
    pub session: SessionRow,
    /// The camera's estimate of the socket, in the robot's base frame.
    pub socket_estimate: Pose<Base, Socket>,
    /// Simulated stations: the car. `None` on a simulated station is the default
    /// scenario and car ([`SimScenario::default`]).
    pub sim: Option<SimScenario>,
    /// Where charging ends; `None`: when the car is full or at the station's maximum.
    pub target: Option<ChargeTarget>,
}

/// A place in a station's queue, taken before the session is stored.
#[derive(Debug)]
pub struct QueueSlot(mpsc::OwnedPermit<Order>);

impl QueueSlot {
    /// Hands the stored session to the station (never waits: the place is held).
    pub fn send(self, order: Order) {
        self.0.send(order);
    }
}

/// What a stop did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopOutcome {
    /// The session was running: charging ends, the plug comes out, and it ends
    /// `aborted`.
    Stopping,
    /// The session was still queued: it ended `aborted` without moving the arm.
    AbortedWhileQueued,
}

/// What an e-stop did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct EstopOutcome {
    /// The session it aborted, if one was running.
    pub aborted_session: Option<SessionId>,
    /// Whether the robot's own stop (the dashboard's `stop`) was confirmed; the speed-zero
    /// command is sent either way.
    pub robot_stop_confirmed: bool,
    /// Whether the EVSE was seen with charging off (its contactor open); the disable is
    /// sent either way.
    pub charging_off_confirmed: bool,
}

/// The station task's controls.
#[derive(Debug)]
pub(crate) enum Control {
    /// Stop one session.
    Stop {
        id: SessionId,
        reply: oneshot::Sender<Result<StopOutcome, SupervisorError>>,
    },
    /// Stop the arm at once and abort the session in progress.
    Estop {
        reply: oneshot::Sender<Result<EstopOutcome, SupervisorError>>,
    },
    /// An operator's acknowledgement of an interrupted session: unlock.
    Acknowledge {
        reply: oneshot::Sender<Result<Option<SessionId>, SupervisorError>>,
    },
    /// Bring the arm to a safe stop and end the task.
    Shutdown { reply: oneshot::Sender<()> },
}

/// What the supervisor refuses, and why.
#[derive(Debug, Error)]
pub enum SupervisorError {
    /// The station's queue is full.
    #[error("station {station} is busy: {capacity} sessions are already waiting")]
    QueueFull {
        /// The station.
        station: StationId,
        /// Its queue's size.
        capacity: usize,
    },
    /// An interrupted session locks the station until an operator acknowledges it.
    #[error(
        "station {station} is locked: session {session} was interrupted there and an operator must acknowledge it"
    )]
    Locked {
        /// The station.
        station: StationId,
        /// The interrupted session.
        session: SessionId,
    },
    /// The station was taken out of service (OCPP's ChangeAvailability `Inoperative`).
    #[error("station {0} is out of service: its charging network made it inoperative")]
    OutOfService(StationId),
    /// The session is not active on this station.
    #[error("session {0} is not active")]
    NotActive(SessionId),
    /// The station's task has ended (the service is shutting down).
    #[error("station {0} is shutting down")]
    Gone(StationId),
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// The FT stream's health.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FtHealth {
    /// Whether the driver reports a fresh stream.
    pub streaming: bool,
    /// Readings per second over the last second.
    pub rate_hz: f64,
    /// Age of the newest reading (ms), if there is one.
    pub age_ms: Option<f64>,
}

/// The EVSE's health and what it sees.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvseHealth {
    /// Whether the driver's polls are fresh.
    pub connected: bool,
    /// The control pilot's state (`A` … `F`), from the newest poll.
    pub cp_state: Option<CpState>,
    /// Whether it offers a current (the PWM on).
    pub pwm: bool,
    /// Active power (W); `None` while the meter does not answer.
    pub power_w: Option<f64>,
}

/// The robot's health.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RobotHealth {
    /// The RTDE link is up.
    pub connected: bool,
    /// `robot_mode` as a name (`running`, `idle`, `power_off`, …).
    pub robot_mode: String,
    /// `safety_mode` as a name (`normal`, `protective_stop`, …).
    pub safety_mode: String,
    /// The control script runs.
    pub program_running: bool,
}

/// The session in progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct CurrentSession {
    /// Its id.
    pub session_id: SessionId,
    /// Its state.
    pub state: SessionState,
}

/// Everything the dashboard shows about a station, newest value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StationStatus {
    /// Its id.
    pub station_id: StationId,
    /// Simulated or real.
    pub simulated: bool,
    /// `cb3` or `e_series`.
    pub controller: &'static str,
    /// The control rate (Hz).
    pub control_rate_hz: f64,
    /// `None` until the drivers have connected once.
    pub robot: Option<RobotHealth>,
    /// `None` until the sensor has connected once.
    pub ft: Option<FtHealth>,
    /// `None` until the EVSE has connected once.
    pub evse: Option<EvseHealth>,
    /// Drivers connected, robot able to move, FT streaming fresh.
    pub healthy: bool,
    /// Why not healthy, when not.
    pub problem: Option<String>,
    /// The parameter set the next (or current) session uses: id and name; `None` is the
    /// paper's defaults.
    pub parameter_set: Option<(i64, String)>,
    /// The session in progress.
    pub current: Option<CurrentSession>,
    /// Sessions waiting (counted by [`StationHandle::status`]).
    pub queued: usize,
    /// The interrupted session that locks the station.
    pub locked_by: Option<SessionId>,
    /// In service: it takes new sessions (set by [`StationHandle::set_in_service`]).
    pub in_service: bool,
}

/// One control cycle, live: the sample in its one shape, beside its session's id
/// (`{"type": "sample", "session_id": …, "t_s": …, …}` on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LiveSample {
    /// The session.
    pub session_id: SessionId,
    /// The cycle.
    #[serde(flatten)]
    pub sample: TelemetrySample,
}

/// A state change of a session, announced after it is stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateChange {
    /// The session.
    pub session_id: SessionId,
    /// The state it left (`None`: just queued).
    pub from: Option<SessionState>,
    /// The state it entered.
    pub to: SessionState,
    /// Failed or aborted: the machine-readable reason.
    pub reason: Option<String>,
    /// A sentence, when there is one.
    pub detail: Option<String>,
}

/// One EVSE poll while a session charges, in its stored shape beside its session's id
/// (`{"type": "charging", "session_id": …, "t_s": …, "cp_state": "C", …}` on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LiveCharging {
    /// The session.
    pub session_id: SessionId,
    /// The poll.
    #[serde(flatten)]
    pub sample: ChargingSample,
}

/// What the live stream carries.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum LiveMessage {
    /// One control cycle.
    Sample(LiveSample),
    /// A session changed state.
    State(StateChange),
    /// While charging: the EVSE's newest poll.
    Charging(LiveCharging),
}

/// The API's end of one station. Cheap to clone.
#[derive(Debug, Clone)]
pub struct StationHandle {
    pub(crate) config: std::sync::Arc<StationConfig>,
    pub(crate) orders: mpsc::Sender<Order>,
    pub(crate) controls: mpsc::Sender<Control>,
    pub(crate) status: watch::Receiver<StationStatus>,
    pub(crate) live: broadcast::Sender<LiveMessage>,
    /// The status's sender, shared with the station task: the handle sets `in_service`
    /// (which the task never changes), so the change reaches every watcher at once.
    pub(crate) status_tx: std::sync::Arc<watch::Sender<StationStatus>>,
}

impl StationHandle {
    /// Its id.
    #[must_use]
    pub fn id(&self) -> &StationId {
        &self.config.id
    }

    /// Its configuration.
    #[must_use]
    pub fn config(&self) -> &StationConfig {
        &self.config
    }

    /// The newest status, with the number of sessions waiting counted now.
    #[must_use]
    pub fn status(&self) -> StationStatus {
        let mut status = self.status.borrow().clone();
        status.queued = self.queued();
        status
    }

    /// Sessions waiting in the queue (places reserved included).
    #[must_use]
    pub fn queued(&self) -> usize {
        self.orders.max_capacity() - self.orders.capacity()
    }

    /// The status as it changes (its `queued` is not kept current: see
    /// [`StationHandle::queued`]).
    #[must_use]
    pub fn watch_status(&self) -> watch::Receiver<StationStatus> {
        self.status.clone()
    }

    /// The live stream from now on.
    #[must_use]
    pub fn subscribe(&self) -> broadcast::Receiver<LiveMessage> {
        self.live.subscribe()
    }

    /// Live receivers connected now.
    #[must_use]
    pub fn live_receivers(&self) -> usize {
        self.live.receiver_count()
    }

    /// Whether the station takes new sessions.
    #[must_use]
    pub fn in_service(&self) -> bool {
        self.status.borrow().in_service
    }

    /// Takes the station out of service (new sessions are refused; the one in progress
    /// and those already queued run) or back in. Not stored: a restart puts every
    /// station back in service, and its network says again if it should not be.
    pub fn set_in_service(&self, in_service: bool) {
        self.status_tx.send_if_modified(|s| {
            let changed = s.in_service != in_service;
            s.in_service = in_service;
            changed
        });
    }

    /// Takes a place in the queue, or says why there is none.
    ///
    /// # Errors
    /// [`SupervisorError::Locked`], [`SupervisorError::OutOfService`],
    /// [`SupervisorError::QueueFull`], [`SupervisorError::Gone`].
    pub fn reserve(&self) -> Result<QueueSlot, SupervisorError> {
        if !self.in_service() {
            return Err(SupervisorError::OutOfService(self.id().clone()));
        }
        if let Some(session) = self.status.borrow().locked_by {
            return Err(SupervisorError::Locked {
                station: self.id().clone(),
                session,
            });
        }
        self.orders
            .clone()
            .try_reserve_owned()
            .map(QueueSlot)
            .map_err(|e| match e {
                mpsc::error::TrySendError::Full(_) => SupervisorError::QueueFull {
                    station: self.id().clone(),
                    capacity: self.config.queue_capacity,
                },
                mpsc::error::TrySendError::Closed(_) => SupervisorError::Gone(self.id().clone()),
            })
    }

    async fn ask<T>(
        &self,
        make: impl FnOnce(oneshot::Sender<Result<T, SupervisorError>>) -> Control,
    ) -> Result<T, SupervisorError> {
        let (reply, answer) = oneshot::channel();
        self.controls
            .send(make(reply))
            .await
            .map_err(|_| SupervisorError::Gone(self.id().clone()))?;
        answer
            .await
            .map_err(|_| SupervisorError::Gone(self.id().clone()))?
    }

    /// Stops a session: a running one plugs out and ends `aborted`; a queued one ends
    /// `aborted` at once.
    ///
    /// # Errors
    /// [`SupervisorError::NotActive`] when it is neither running nor queued here.
    pub async fn stop(&self, id: SessionId) -> Result<StopOutcome, SupervisorError> {
        self.ask(|reply| Control::Stop { id, reply }).await
    }

    /// Stops the arm at once (speed zero and the robot's own stop) and aborts the session
    /// in progress, which stays where it is: the plug may be in the car.
    ///
    /// # Errors
    /// [`SupervisorError::Gone`].
    pub async fn estop(&self) -> Result<EstopOutcome, SupervisorError> {
        self.ask(|reply| Control::Estop { reply }).await
    }

    /// An operator's acknowledgement: unlocks the station. Returns the session that had
    /// locked it.
    ///
    /// # Errors
    /// [`SupervisorError::Store`], [`SupervisorError::Gone`].
    pub async fn acknowledge(&self) -> Result<Option<SessionId>, SupervisorError> {
        self.ask(|reply| Control::Acknowledge { reply }).await
    }

    /// Brings the arm to a safe stop and ends the station's task; waits for both.
    pub async fn shutdown(&self) {
        let (reply, done) = oneshot::channel();
        if self
            .controls
            .send(Control::Shutdown { reply })
            .await
            .is_ok()
        {
            let _ = done.await;
        }
    }
}
