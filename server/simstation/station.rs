//! The simulated station: the physics of [`crate::sim`] paced to the wall clock, served
//! over the devices' own protocols, so the real drivers can be pointed at it.
//!
//! # Tasks and who owns what
//!
//! * **The physics thread** (a thread of tokio's blocking pool, not a task: the service's
//!   own tasks must not delay the simulated robot) owns the [`World`] (and with it the
//!   simulated UR10) and the controller's software ([`ControllerSoftware`]: the program, the control script's
//!   semantics, the dashboard's commands). Once per controller cycle (8 ms CB3, 2 ms
//!   e-Series) it drains the requests of the primary and dashboard servers and the
//!   injected faults, runs one cycle of the control script against the robot (it reads the
//!   RTDE input registers), advances the physics by one cycle, and publishes the RTDE
//!   [`ControllerSnapshot`], the newest [`FtSample`] and the [`Truth`].
//! * **The servers** ([`rtde_server::serve`], [`primary_serve`], [`dashboard_serve`], the
//!   FT-150 on a pseudo-terminal and as the URCap's TCP streams) only move bytes; none of
//!   them touches the world.
//!
//! Late ticks are caught up (at most [`MAX_CATCH_UP_CYCLES`] at once, then the simulated
//! time falls behind, as a loaded controller's would), so simulated time follows the wall
//! clock.
//!
//! The station starts, like `sim run`, with the charger aligned with the camera's estimate
//! of the socket and its face [`SimStationConfig::standoff_m`] in front of the estimated
//! mouth; the socket's true pose carries the scenario's errors.

use std::collections::VecDeque;
use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;
use thiserror::Error;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpListener;
use tokio::sync::{Notify, mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use super::controller::{ControllerRequest, ControllerSoftware, ScriptOutputs, write_robot_state};
use super::dashboard_server::dashboard_serve;
use super::evse::{self, SharedRegisters, SimulatedEvse, serve_evse};
use super::ft_serve::{SerialSim, UrcapSim, serve_serial, serve_urcap};
use super::ft150::{Ft150, Ft150Config};
use super::primary_server::primary_serve;
use super::rtde_server::{self, ControllerSnapshot, RegisterStore, ServerConfig};
use super::timing::{LineWatch, TimingRecord, TimingTruth};
use crate::bay::{ParkedCar, Scenario, estimated_socket, start_pose, true_socket};
use crate::devices::CpState;
use crate::devices::{ControllerKind, FT_FRAME_TIME_S, FtTransport};
use crate::frames::{Base, Charger, Pose, Socket};
use crate::sim::evse::{Car, PinsMade};
use crate::sim::ft::FtSample;
use crate::sim::robot::{Motion, UrModel};
use crate::sim::world::{Truth, World, WorldConfig, WorldError};

/// Samples the physics may queue on the sensor line (one per controller cycle): 2 s at
/// 500 Hz, 8 s at 125 Hz.
const SENSOR_LINE_CAPACITY: usize = 1024;

/// A current above this (A, on any phase) is a load: no power pin may break under it.
pub const UNDER_LOAD_A: f64 = 0.5;

/// What is electrically true at the simulated EVSE (for tests; the station sees only
/// the registers).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct EvseTruth {
    /// The simulated time of this step (s).
    pub t_s: f64,
    /// The control pilot's state.
    pub cp: CpState,
    /// The connector's contacts made.
    pub pins: PinsMade,
    /// Whether the contactor is closed.
    pub contactor_closed: bool,
    /// The largest phase current (A).
    pub current_a: f64,
    /// The meter's total register (Wh), over every session.
    pub energy_total_wh: f64,
    /// The car's state of charge (%), if a car is parked.
    pub soc_pct: Option<f64>,
    /// How many times a power pin broke with more than [`UNDER_LOAD_A`] flowing.
    pub broke_under_load: u32,
    /// The farthest the plug has moved out of its socket (mm, along the socket's axis)
    /// from the deepest it was while more than [`UNDER_LOAD_A`] flowed, since the station
    /// started: a plug held still while charging stays within a fraction of a mm; a
    /// plug-out begun under load reaches the CP's break (about 4 mm).
    pub moved_out_under_load_mm: f64,
}

/// What the arm did after the last fault injected (a fault campaign's evidence): the
/// physics knows when the fault took effect and when the arm stopped being driven,
/// which the service cannot see. Replaced by every fault that starts something
/// ([`Fault::is_onset`]); recoveries (`ft silent off`, `latch on`, …) leave it.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct FaultTruth {
    /// The fault (its `Debug` form), `None` before the first.
    pub fault: Option<String>,
    /// Controller time of the cycle it took effect in (s).
    pub applied_s: f64,
    /// When the sensor's last good frame before it left the sensor (its sample time
    /// plus the line's latency; controller time, s): a host's staleness bound runs from
    /// there. `None` before the first frame.
    pub ft_last_good_frame_s: Option<f64>,
    /// Whether the arm was being driven (a `speedl` in force) when the fault took effect.
    pub moving_at_fault: bool,
    /// Every change since between driven (`true`) and not (`false`: stopping, or at
    /// rest), with its cycle's controller time; at most [`FaultTruth::MAX_CHANGES`].
    pub motion_changes: Vec<MotionChange>,
}

impl FaultTruth {
    /// The changes kept (a session that moves for minutes after a fault changes a few
    /// times a second at most; the campaign reads the first ones).
    pub const MAX_CHANGES: usize = 4096;
}

/// The arm started or stopped being driven.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MotionChange {
    /// Controller time (s).
    pub t_s: f64,
    /// Driven (`true`) or stopping / at rest.
    pub moving: bool,
}

/// At most this many controller cycles are simulated on one late tick.
pub const MAX_CATCH_UP_CYCLES: u64 = 25;

/// The TCP ports the station serves (0: an ephemeral port, reported in [`Addresses`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ports {
    /// RTDE (30004).
    pub rtde: u16,
    /// Primary interface (30001).
    pub primary: u16,
    /// Secondary interface (30002).
    pub secondary: u16,
    /// Dashboard server (29999).
    pub dashboard: u16,
    /// The URCap's FT stream (63351).
    pub ft_stream: u16,
    /// The URCap's FT commands (63350).
    pub ft_command: u16,
    /// The EVSE's Modbus TCP server (502).
    pub evse: u16,
    /// The simulator's own control port for fault injection (no standard: ephemeral
    /// unless given).
    pub control: u16,
}

impl Ports {
    /// The ports a real UR controller (and the Robotiq URCap on it) uses.
    pub const STANDARD: Self = Self {
        rtde: 30004,
        primary: 30001,
        secondary: 30002,
        dashboard: 29999,
        ft_stream: 63351,
        ft_command: 63350,
        evse: 502,
        control: 0,
    };

    /// Every port ephemeral: for tests, which read the ports back from [`Addresses`].
    pub const EPHEMERAL: Self = Self {
        rtde: 0,
        primary: 0,
        secondary: 0,
        dashboard: 0,
        ft_stream: 0,
        ft_command: 0,
        evse: 0,
        control: 0,
    };
}

/// A fault to inject, at start (flags) or while running ([`SimStation::inject`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The sensor stops (true) or resumes (false) sending.
    FtSilent(bool),
    /// The next `n` serial frames carry a wrong CRC.
    FtCorruptFrames(u32),
    /// Every RTDE connection is dropped (the server keeps listening).
    RtdeDrop,
    /// The robot stops as if a safety limit had tripped.
    ProtectiveStop,
    /// Every friction coefficient is multiplied by this (a jammed socket: 3–5).
    FrictionScale(f64),
    /// The latch works (true) or is broken (false).
    Latch(bool),
    /// The car's CP is shorted to PE (state E), or no longer.
    CpShort(bool),
    /// The EVSE faults (state F, −12 V), or recovers.
    EvseFault(bool),
    /// The EVSE's meter stops answering, or answers again.
    MeterLost(bool),
    /// The car never asks for power (it stays in B), or asks again.
    CarNeverAsks(bool),
    /// The car's pilot wire is broken (the EVSE sees A with the plug in), or mended.
    CpOpen(bool),
    /// The car stops asking at this state of charge (%).
    CarStopsAt(f64),
    /// The physics thread stops this long once (at most [`MAX_PAUSE`]), as on a
    /// host that was busy elsewhere, then catches up: what the sensor and the robot
    /// send after such a stall must be what a real station's would.
    PhysicsStall(Duration),
    /// The controller sends no RTDE state for this long (at most [`MAX_PAUSE`]) while it
    /// goes on running — the script, the arm, the sensor — as behind a congested link;
    /// then the newest state again. The client's next state is that much later than
    /// the one before, exactly as when the client's own host stalled.
    RtdePause(Duration),
}

/// The longest [`Fault::PhysicsStall`] or [`Fault::RtdePause`].
pub const MAX_PAUSE: Duration = Duration::from_secs(1);

impl Fault {
    /// Whether this starts a fault (and so a new [`FaultTruth`]) rather than ending one.
    #[must_use]
    pub fn is_onset(&self) -> bool {
        match *self {
            Self::FtSilent(on)
            | Self::CpShort(on)
            | Self::EvseFault(on)
            | Self::MeterLost(on)
            | Self::CarNeverAsks(on)
            | Self::CpOpen(on) => on,
            Self::FtCorruptFrames(n) => n > 0,
            Self::Latch(present) => !present,
            #[allow(clippy::float_cmp)] // 1.0 exactly is "as built"
            Self::FrictionScale(k) => k != 1.0,
            Self::RtdeDrop
            | Self::ProtectiveStop
            | Self::CarStopsAt(_)
            | Self::PhysicsStall(_)
            | Self::RtdePause(_) => true,
        }
    }
}

/// Everything the simulated station is made of.
#[derive(Debug, Clone)]
pub struct SimStationConfig {
    /// The address every port is bound on (any 127.x.y.z, so the standard ports can be
    /// used beside other services).
    pub host: IpAddr,
    /// The ports.
    pub ports: Ports,
    /// CB3 (125 Hz, UR10) or e-Series (500 Hz, UR10e).
    pub kind: ControllerKind,
    /// How the FT-150 is served.
    pub ft: FtTransport,
    /// The socket's true errors and the noise seed.
    pub scenario: Scenario,
    /// The physics (its `robot` is set from `kind`).
    pub world: WorldConfig,
    /// The plug face's distance in front of the estimated mouth at the start (m).
    pub standoff_m: f64,
    /// How long a sample takes from the sensor to the host: by default one frame's time
    /// on the FT-150's serial line ([`FT_FRAME_TIME_S`]), on either transport (the URCap
    /// reads the same line); zero is an ideal link.
    pub ft_line_latency: Duration,
    /// The sensor powers up streaming (left so by an earlier process).
    pub ft_left_streaming: bool,
    /// Faults in force from the start.
    pub faults: Vec<Fault>,
}

impl SimStationConfig {
    /// A `kind` station on 127.0.0.1 with ephemeral ports, the FT-150 on both
    /// transports, the default scenario (4° on both axes), no faults.
    #[must_use]
    pub fn ephemeral(kind: ControllerKind) -> Self {
        Self {
            host: IpAddr::V4(Ipv4Addr::LOCALHOST),
            ports: Ports::EPHEMERAL,
            kind,
            ft: FtTransport::Both,
            scenario: Scenario::default(),
            world: WorldConfig::default(),
            standoff_m: 0.008,
            ft_line_latency: Duration::from_secs_f64(FT_FRAME_TIME_S),
            ft_left_streaming: false,
            faults: Vec::new(),
        }
    }
}

/// Where the station can be reached: printed as one JSON line by `sim serve`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Addresses {
    /// `cb3` or `e_series`.
    pub controller: &'static str,
    /// RTDE.
    pub rtde: SocketAddr,
    /// Primary interface.
    pub primary: SocketAddr,
    /// Secondary interface.
    pub secondary: SocketAddr,
    /// Dashboard server.
    pub dashboard: SocketAddr,
    /// The FT-150's serial line (a pseudo-terminal's path), if served.
    pub ft_serial: Option<PathBuf>,
    /// The URCap's FT stream, if served.
    pub ft_stream: Option<SocketAddr>,
    /// The URCap's FT commands, if served.
    pub ft_command: Option<SocketAddr>,
    /// The EVSE's Modbus TCP server (the ESP32-EVSE register map, unit 1).
    pub evse: SocketAddr,
    /// The fault-injection control port (one command per line; see [`Fault::parse`]).
    pub control: SocketAddr,
}

/// The station could not start.
#[derive(Debug, Error)]
pub enum SimStationError {
    /// A port could not be bound.
    #[error("cannot bind {what} on {addr}: {source}")]
    Bind {
        /// Which service.
        what: &'static str,
        /// The address asked for.
        addr: SocketAddr,
        /// Why.
        source: io::Error,
    },
    /// The pseudo-terminal for the FT-150 could not be made.
    #[error("cannot create the FT-150's pseudo-terminal: {0}")]
    Pty(io::Error),
    /// The physics could not be set up (the start pose out of reach, a bad parameter).
    #[error("cannot build the simulated world: {0}")]
    World(#[from] WorldError),
}

/// A running simulated station. Dropping it does not stop it: call
/// [`SimStation::shutdown`].
#[derive(Debug)]
pub struct SimStation {
    addresses: Addresses,
    faults: mpsc::UnboundedSender<Fault>,
    bay: mpsc::UnboundedSender<ParkRequest>,
    /// Where the station starts a plug-in, in front of an estimate (m).
    standoff_m: f64,
    truth: watch::Receiver<Truth>,
    evse_truth: watch::Receiver<EvseTruth>,
    fault_truth: watch::Receiver<FaultTruth>,
    cancel: CancellationToken,
    tasks: Vec<JoinHandle<()>>,
}

impl SimStation {
    /// Binds every port, builds the world and starts serving. Must be called inside a
    /// tokio runtime.
    ///
    /// # Errors
    /// [`SimStationError`] when a port cannot be bound, the pty cannot be made, or the
    /// world cannot be built.
    pub async fn start(cfg: SimStationConfig) -> Result<Self, SimStationError> {
        let bind = |what: &'static str, port: u16| {
            let addr = SocketAddr::new(cfg.host, port);
            async move {
                TcpListener::bind(addr)
                    .await
                    .map_err(|source| SimStationError::Bind { what, addr, source })
            }
        };
        let rtde_listener = bind("RTDE", cfg.ports.rtde).await?;
        let primary_listener = bind("the primary interface", cfg.ports.primary).await?;
        let secondary_listener = bind("the secondary interface", cfg.ports.secondary).await?;
        let dashboard_listener = bind("the dashboard server", cfg.ports.dashboard).await?;
        let control_listener = bind("the fault-injection control port", cfg.ports.control).await?;
        let evse_listener = bind("the EVSE's Modbus server", cfg.ports.evse).await?;
        let ft_listeners = if cfg.ft.tcp() {
            Some((
                bind("the URCap's FT stream", cfg.ports.ft_stream).await?,
                bind("the URCap's FT commands", cfg.ports.ft_command).await?,
            ))
        } else {
            None
        };
        let local = |l: &TcpListener| l.local_addr().unwrap_or(SocketAddr::new(cfg.host, 0));

        let mut world_cfg = cfg.world.clone();
        world_cfg.robot = UrModel::for_controller(cfg.kind);
        let estimate = estimated_socket();
        let truth_pose = true_socket(&estimate, &cfg.scenario);
        let start = start_pose(&estimate, cfg.standoff_m);
        let world = World::new(world_cfg, truth_pose, &start, cfg.scenario.seed)?;

        let cancel = CancellationToken::new();
        let registers = Arc::new(RegisterStore::new());
        let software = ControllerSoftware::new(cfg.kind);
        let first = snapshot(&world, 0, &software.outputs());
        let (snapshot_tx, snapshot_rx) = watch::channel(first);
        let first_sample = world.latest_ft().copied().unwrap_or(FtSample {
            t_s: 0.0,
            raw: [0; 6],
        });
        let (ft_tx, ft_rx) = mpsc::channel(SENSOR_LINE_CAPACITY);
        let timing = Arc::new(TimingRecord::default());
        // Simulated time 0 on the wall clock: the physics paces its cycles from here, and
        // the sensor line sends each sample after its own time.
        let origin = tokio::time::Instant::now();
        let ft_rx = sensor_line(
            ft_rx,
            first_sample,
            cfg.ft_line_latency,
            origin,
            Arc::clone(&timing),
            cancel.child_token(),
        );
        let (truth_tx, truth_rx) = watch::channel(world.truth());
        let (requests_tx, requests_rx) = mpsc::channel(64);
        let (faults_tx, faults_rx) = mpsc::unbounded_channel();
        let (bay_tx, bay_rx) = mpsc::unbounded_channel();

        let serial = if cfg.ft.serial() {
            let device = Ft150::new(Ft150Config {
                start_streaming: cfg.ft_left_streaming,
                ..Ft150Config::default()
            });
            Some(
                serve_serial(device, ft_rx.clone(), cancel.child_token())
                    .map_err(SimStationError::Pty)?,
            )
        } else {
            None
        };
        let (urcap, ft_stream, ft_command) = match ft_listeners {
            Some((stream, command)) => {
                let (s, c) = (local(&stream), local(&command));
                let identity = Ft150Config::default().identity;
                let urcap = serve_urcap(stream, command, identity, ft_rx, cancel.child_token());
                (Some(urcap), Some(s), Some(c))
            }
            None => (None, None, None),
        };
        let addresses = Addresses {
            controller: match cfg.kind {
                ControllerKind::Cb3 => "cb3",
                ControllerKind::ESeries => "e_series",
            },
            rtde: local(&rtde_listener),
            primary: local(&primary_listener),
            secondary: local(&secondary_listener),
            dashboard: local(&dashboard_listener),
            ft_serial: serial.as_ref().map(|s| s.device_path().to_path_buf()),
            ft_stream,
            ft_command,
            evse: local(&evse_listener),
            control: local(&control_listener),
        };

        let mut tasks = Vec::new();
        let rtde_drop = Arc::new(Notify::new());
        let rtde_addr = rtde_listener
            .local_addr()
            .unwrap_or(SocketAddr::new(cfg.host, 0));
        let rtde_listener = rtde_listener
            .into_std()
            .map_err(|source| SimStationError::Bind {
                what: "RTDE",
                addr: rtde_addr,
                source,
            })?;
        let rtde = {
            let (kind, registers, drop, cancel) = (
                cfg.kind,
                registers.clone(),
                rtde_drop.clone(),
                cancel.clone(),
            );
            move || {
                let runtime = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        tracing::error!("the simulated RTDE server has no runtime: {e}");
                        return;
                    }
                };
                runtime.block_on(async move {
                    match TcpListener::from_std(rtde_listener) {
                        Ok(listener) => {
                            let config = ServerConfig::new(kind);
                            rtde_task(listener, config, snapshot_rx, registers, drop, cancel).await;
                        }
                        Err(e) => tracing::error!("the simulated RTDE server cannot listen: {e}"),
                    }
                });
            }
        };
        tasks.push(controller_thread("sim-rtde", rtde));
        for listener in [primary_listener, secondary_listener] {
            let (requests, cancel, kind) = (requests_tx.clone(), cancel.child_token(), cfg.kind);
            tasks.push(tokio::spawn(async move {
                if let Err(e) = primary_serve(listener, kind, requests, cancel).await {
                    tracing::warn!("simulated primary interface stopped: {e}");
                }
            }));
        }
        {
            let (requests, cancel) = (requests_tx, cancel.child_token());
            tasks.push(tokio::spawn(async move {
                if let Err(e) = dashboard_serve(dashboard_listener, requests, cancel).await {
                    tracing::warn!("simulated dashboard server stopped: {e}");
                }
            }));
        }
        let evse_registers: SharedRegisters = Arc::default();
        tasks.push(tokio::spawn(serve_evse(
            evse_listener,
            evse_registers.clone(),
            cancel.child_token(),
        )));
        let (evse_truth_tx, evse_truth_rx) = watch::channel(EvseTruth::default());
        let (fault_truth_tx, fault_truth_rx) = watch::channel(FaultTruth::default());
        tasks.push(tokio::spawn(control_serve(
            control_listener,
            faults_tx.clone(),
            Questions {
                evse: evse_truth_rx.clone(),
                fault: fault_truth_rx.clone(),
                timing: Arc::clone(&timing),
            },
            cancel.child_token(),
        )));
        let devices = FtDevices { serial, urcap };
        for &fault in &cfg.faults {
            let _ = faults_tx.send(fault);
        }
        let physics = Physics {
            world,
            software,
            registers,
            kind: cfg.kind,
            snapshot_tx,
            rtde_silent_until_s: 0.0,
            ft_tx,
            truth_tx,
            requests: requests_rx,
            faults: faults_rx,
            bay: bay_rx,
            devices,
            rtde_drop,
            evse: SimulatedEvse::new(),
            evse_registers,
            evse_truth: EvseTruth::default(),
            evse_truth_tx,
            pins_before: PinsMade::default(),
            deepest_loaded_m: None,
            ft_line_latency_s: cfg.ft_line_latency.as_secs_f64(),
            fault_truth_tx,
            timing,
            origin: origin.into_std(),
        };
        let physics_cancel = cancel.clone();
        tasks.push(controller_thread("sim-physics", move || {
            physics.run(&physics_cancel);
        }));
        Ok(Self {
            addresses,
            faults: faults_tx,
            bay: bay_tx,
            standoff_m: cfg.standoff_m,
            truth: truth_rx,
            evse_truth: evse_truth_rx,
            fault_truth: fault_truth_rx,
            cancel,
            tasks,
        })
    }

    /// Where the station can be reached.
    #[must_use]
    pub const fn addresses(&self) -> &Addresses {
        &self.addresses
    }

    /// Injects a fault; it takes effect at the next controller cycle.
    pub fn inject(&self, fault: Fault) {
        let _ = self.faults.send(fault);
    }

    /// A new car parks: its socket is where the camera estimates it (`estimate`, base
    /// frame) with the scenario's true errors (`true_socket`), as seen by a station
    /// calibrated with the charger mounted: the plug, put at the pre-insertion pose in
    /// front of `estimate`, hangs where `sim run` starts it (see
    /// [`World::park_socket_calibrated`]). The arm stays where it is; the supervisor
    /// approaches the new socket. The scenario's seed is not used (the
    /// sensor's noise goes on from the station's start). `car` is the car behind the
    /// socket, as the EVSE will see it once the plug is in.
    ///
    /// # Errors
    /// [`ParkError`] when the plug is not clear of the new socket, or the station stopped.
    pub async fn park(
        &self,
        estimate: &Pose<Base, Socket>,
        scenario: &Scenario,
        car: &ParkedCar,
    ) -> Result<(), ParkError> {
        let (reply, answer) = oneshot::channel();
        let socket = true_socket(estimate, scenario);
        let calibrated_at = start_pose(estimate, self.standoff_m);
        self.bay
            .send(ParkRequest {
                socket,
                calibrated_at,
                car: Car {
                    profile: car.profile,
                    soc_pct: car.soc_pct,
                    target_soc_pct: 100.0,
                },
                reply,
            })
            .map_err(|_| ParkError::Stopped)?;
        answer
            .await
            .map_err(|_| ParkError::Stopped)?
            .map_err(ParkError::World)
    }

    /// What is physically true, updated every controller cycle: for tests to judge the
    /// outcome (the drivers never see it).
    #[must_use]
    pub fn truth(&self) -> watch::Receiver<Truth> {
        self.truth.clone()
    }

    /// What is electrically true at the EVSE, updated every controller cycle: for tests
    /// (the station reads the EVSE over Modbus).
    #[must_use]
    pub fn evse_truth(&self) -> watch::Receiver<EvseTruth> {
        self.evse_truth.clone()
    }

    /// What the arm did after the last fault injected ([`FaultTruth`]).
    #[must_use]
    pub fn fault_truth(&self) -> watch::Receiver<FaultTruth> {
        self.fault_truth.clone()
    }

    /// Stops every task and closes every connection.
    pub async fn shutdown(mut self) {
        self.cancel.cancel();
        for t in std::mem::take(&mut self.tasks) {
            let _ = t.await;
        }
    }
}

impl Drop for SimStation {
    /// A station dropped without [`SimStation::shutdown`] (a caller that returned early,
    /// a test that panicked) still stops: its physics thread runs on tokio's blocking
    /// pool, which a runtime waits for forever when it is dropped.
    fn drop(&mut self) {
        self.cancel.cancel();
    }
}

/// The FT-150's serial line: each sample published by the physics reaches the servers
/// `latency` after its own time, in order (at 100 Hz and 8.3 ms at most one is on the
/// line; a late physics tick can put two there). A sample's time is simulated time,
/// which started at `origin` on the wall clock and follows it: the physics computes a
/// cycle's samples at the cycle's start (up to one controller cycle, 8 ms on a CB3,
/// before their time), or late when its thread was, and neither moves when the sensor
/// sent them — a real sensor is a device of its own. Every cycle's sample is queued (a
/// channel, not the newest only): after a stall the physics catches up at once, and the
/// samples whose time plus the latency has passed leave at once, so the servers' newest
/// is one frame old, as a real sensor's would be in the host's buffer after the host
/// stalled. Zero latency hands each sample over as it comes. Each hand-over is
/// recorded in `timing` ([`super::timing`]).
fn sensor_line(
    mut sent: mpsc::Receiver<FtSample>,
    first: FtSample,
    latency: Duration,
    origin: tokio::time::Instant,
    timing: Arc<TimingRecord>,
    cancel: CancellationToken,
) -> watch::Receiver<FtSample> {
    let (arrived_tx, arrived_rx) = watch::channel(first);
    tokio::spawn(async move {
        let mut on_line: VecDeque<(tokio::time::Instant, FtSample)> = VecDeque::new();
        let mut open = true;
        let mut watch = LineWatch::new();
        loop {
            let next_due = on_line.front().map(|(due, _)| *due);
            tokio::select! {
                () = cancel.cancelled() => return,
                received = sent.recv(), if open => {
                    if let Some(sample) = received {
                        let due = if latency.is_zero() {
                            tokio::time::Instant::now()
                        } else {
                            // A time the physics could not have produced is sent at once.
                            let taken = Duration::try_from_secs_f64(sample.t_s).unwrap_or_default();
                            origin + taken + latency
                        };
                        on_line.push_back((due, sample));
                    } else {
                        open = false;
                    }
                }
                () = tokio::time::sleep_until(next_due.unwrap_or_else(tokio::time::Instant::now)), if next_due.is_some() => {
                    if let Some((due, sample)) = on_line.pop_front() {
                        arrived_tx.send_replace(sample);
                        let now = tokio::time::Instant::now();
                        let late = now.saturating_duration_since(due);
                        watch.handed_over(&timing, sample.t_s, now.into_std(), late);
                    }
                }
            }
            if !open && on_line.is_empty() {
                // The physics has stopped and the line is empty: the servers see the
                // channel close, as they would the physics' own.
                return;
            }
        }
    });
    arrived_rx
}

/// What the control port answers questions from.
#[derive(Clone)]
struct Questions {
    evse: watch::Receiver<EvseTruth>,
    fault: watch::Receiver<FaultTruth>,
    timing: Arc<TimingRecord>,
}

impl Questions {
    /// The answer to `line` as one JSON line, if it is a question.
    fn answer(&self, line: &str) -> Option<String> {
        let json = match line.split_whitespace().collect::<Vec<_>>().as_slice() {
            ["evse", "truth"] => serde_json::to_string(&*self.evse.borrow()),
            ["fault", "truth"] => serde_json::to_string(&*self.fault.borrow()),
            // Read and cleared: the next answer covers the time since this one.
            ["timing", "truth"] => serde_json::to_string::<TimingTruth>(&self.timing.take()),
            _ => return None,
        };
        Some(json.map_or_else(|e| format!("error: {e}\n"), |json| format!("{json}\n")))
    }
}

/// The fault-injection port: one command per line ([`Fault::parse`]), answered `ok` or
/// with the error; and three questions, `evse truth`, `fault truth` and `timing truth`,
/// answered with the [`EvseTruth`], the [`FaultTruth`] or the [`TimingTruth`] since the
/// last `timing truth` as one JSON line (for tests and the fault campaign across a
/// process boundary).
async fn control_serve(
    listener: TcpListener,
    faults: mpsc::UnboundedSender<Fault>,
    questions: Questions,
    cancel: CancellationToken,
) {
    loop {
        let stream = tokio::select! {
            () = cancel.cancelled() => return,
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    tracing::warn!("fault-injection port: accept failed: {e}");
                    continue;
                }
            },
        };
        let (faults, cancel, questions) = (faults.clone(), cancel.clone(), questions.clone());
        tokio::spawn(async move {
            let (rd, mut wr) = stream.into_split();
            let mut lines = BufReader::new(rd.take(64 * 1024)).lines();
            loop {
                let line = tokio::select! {
                    () = cancel.cancelled() => return,
                    line = lines.next_line() => match line {
                        Ok(Some(line)) => line,
                        Ok(None) | Err(_) => return,
                    },
                };
                if line.trim().is_empty() {
                    continue;
                }
                let reply = match Fault::parse(&line) {
                    Err(e) => questions
                        .answer(&line)
                        .unwrap_or_else(|| format!("error: {e}\n")),
                    Ok(fault) => {
                        tracing::info!("fault injected: {fault:?}");
                        let _ = faults.send(fault);
                        "ok\n".to_owned()
                    }
                };
                if wr.write_all(reply.as_bytes()).await.is_err() {
                    return;
                }
            }
        });
    }
}

/// A car could not park.
#[derive(Debug, Error)]
pub enum ParkError {
    /// The world refused (the plug is not clear).
    #[error("cannot park a car: {0}")]
    World(WorldError),
    /// The station has stopped.
    #[error("the simulated station has stopped")]
    Stopped,
}

/// A new socket pose for the physics thread.
#[derive(Debug)]
struct ParkRequest {
    socket: Pose<Base, Socket>,
    /// The pre-insertion pose the station's calibration holds for this socket.
    calibrated_at: Pose<Base, Charger>,
    /// The car behind it.
    car: Car,
    reply: oneshot::Sender<Result<(), WorldError>>,
}

/// The FT-150's servers, for fault injection.
#[derive(Debug)]
struct FtDevices {
    serial: Option<SerialSim>,
    urcap: Option<UrcapSim>,
}

/// Runs `work` on a thread of its own at the control loop's priority (`SCHED_FIFO`
/// where the process may; else the ordinary one), as the simulated controller's parts
/// do: a real controller is a computer of its own, so neither its physics tick nor its
/// RTDE sends may wait behind the service's tasks — the loop's own missed periods are
/// then the loop's. The handle ends when the thread does.
fn controller_thread(name: &str, work: impl FnOnce() + Send + 'static) -> JoinHandle<()> {
    let name = name.to_owned();
    tokio::task::spawn_blocking(move || {
        let spawned = std::thread::Builder::new()
            .name(name.clone())
            .spawn(move || {
                if let Err(why) = crate::threads::set_current(crate::threads::Role::Control) {
                    tracing::debug!("{why}");
                }
                work();
            });
        match spawned {
            Ok(thread) => {
                let _ = thread.join();
            }
            Err(e) => tracing::error!("cannot start the simulated controller's {name}: {e}"),
        }
    })
}

/// Serves RTDE; on a [`Fault::RtdeDrop`] (`drop` notified) it closes every connection and
/// listens again on the same address, as a controller whose network hiccuped.
async fn rtde_task(
    mut listener: TcpListener,
    config: ServerConfig,
    snapshots: watch::Receiver<ControllerSnapshot>,
    registers: Arc<RegisterStore>,
    drop: Arc<Notify>,
    cancel: CancellationToken,
) {
    loop {
        let Ok(addr) = listener.local_addr() else {
            return;
        };
        let connections = cancel.child_token();
        let serving = rtde_server::serve(
            listener,
            config,
            snapshots.clone(),
            registers.clone(),
            connections.clone(),
        );
        tokio::pin!(serving);
        tokio::select! {
            result = &mut serving => {
                if let Err(e) = result {
                    tracing::warn!("simulated RTDE server stopped: {e}");
                }
                return;
            }
            () = drop.notified() => {
                tracing::info!("fault injected: dropping every RTDE connection");
                connections.cancel();
                let _ = serving.await;
            }
        }
        if cancel.is_cancelled() {
            return;
        }
        listener = match TcpListener::bind(addr).await {
            Ok(l) => l,
            Err(e) => {
                tracing::warn!("simulated RTDE server cannot listen on {addr} again: {e}");
                return;
            }
        };
    }
}

/// The physics thread's state.
struct Physics {
    world: World,
    software: ControllerSoftware,
    registers: Arc<RegisterStore>,
    kind: ControllerKind,
    snapshot_tx: watch::Sender<ControllerSnapshot>,
    /// No RTDE state is published before this simulated time ([`Fault::RtdePause`]).
    rtde_silent_until_s: f64,
    /// Each cycle's newest sample, to the sensor line ([`sensor_line`]).
    ft_tx: mpsc::Sender<FtSample>,
    truth_tx: watch::Sender<Truth>,
    requests: mpsc::Receiver<ControllerRequest>,
    faults: mpsc::UnboundedReceiver<Fault>,
    bay: mpsc::UnboundedReceiver<ParkRequest>,
    devices: FtDevices,
    rtde_drop: Arc<Notify>,
    evse: SimulatedEvse,
    evse_registers: SharedRegisters,
    evse_truth: EvseTruth,
    evse_truth_tx: watch::Sender<EvseTruth>,
    /// The contacts made at the previous cycle (a power pin breaking under load is
    /// counted in [`EvseTruth::broke_under_load`]).
    pins_before: PinsMade,
    /// The deepest the plug has been while current flows (m), `None` while none flows.
    deepest_loaded_m: Option<f64>,
    /// The sensor line's latency (s), from a sample's time to its frame leaving.
    ft_line_latency_s: f64,
    fault_truth_tx: watch::Sender<FaultTruth>,
    timing: Arc<TimingRecord>,
    /// Simulated time 0 on the wall clock.
    origin: std::time::Instant,
}

impl Physics {
    /// The controller's real-time loop, on a thread of its own ([`controller_thread`]):
    /// a real controller is its own computer, and on a shared host the service's tasks
    /// (HTTP, WebSocket fan-out, the store) must not delay the simulated robot — a stall
    /// here would be a stall of the robot and of its sensor at once, which the supervisor
    /// rightly reads as a stale FT stream.
    fn run(mut self, cancel: &CancellationToken) {
        let period = self.kind.period();
        let period_s = period.as_secs_f64();
        let start = self.origin;
        let mut next = start + period;
        let mut cycle: u64 = 0;
        let mut samples = Vec::new();
        while !cancel.is_cancelled() {
            let now = std::time::Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
            let woke = std::time::Instant::now();
            let began_s = self.world.time_s();
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let due = (start.elapsed().as_secs_f64() / period_s) as u64 + 1;
            let n = due.saturating_sub(cycle).clamp(1, MAX_CATCH_UP_CYCLES);
            for _ in 0..n {
                let outputs = self.cycle(period_s, &mut samples);
                cycle += 1;
                if self.world.time_s() >= self.rtde_silent_until_s {
                    self.snapshot_tx
                        .send_replace(snapshot(&self.world, cycle, &outputs));
                }
            }
            self.truth_tx.send_replace(self.world.truth());
            self.timing.physics_tick(
                began_s,
                woke.saturating_duration_since(next),
                n,
                woke.elapsed(),
            );
            // The next tick on the wall clock's grid (a late one is caught up above).
            #[allow(clippy::cast_possible_truncation)]
            let ticks = (start.elapsed().as_secs_f64() / period_s) as u32 + 1;
            next = start + period * ticks;
        }
    }

    /// One controller cycle: requests, faults, the script, the physics.
    fn cycle(&mut self, period_s: f64, samples: &mut Vec<FtSample>) -> ScriptOutputs {
        let now_s = self.world.time_s();
        while let Ok(request) = self.requests.try_recv() {
            self.software.handle(request, self.world.robot_mut(), now_s);
        }
        while let Ok(fault) = self.faults.try_recv() {
            self.apply(fault);
        }
        while let Ok(ParkRequest {
            socket,
            calibrated_at,
            car,
            reply,
        }) = self.bay.try_recv()
        {
            let parked = self.world.park_socket_calibrated(socket, &calibrated_at);
            if parked.is_ok() {
                self.evse.park(car);
            }
            let _ = reply.send(parked);
        }
        let outputs = self
            .software
            .cycle(&self.registers, self.world.robot_mut(), now_s);
        self.watch_motion(now_s);
        samples.clear();
        self.world.advance(period_s, samples);
        if let Some(s) = samples.last() {
            // Full only if the station's thread has not run for seconds: the line then
            // misses samples, as a serial buffer that overflowed would.
            let _ = self.ft_tx.try_send(*s);
        }
        self.step_evse(period_s);
        outputs
    }

    /// The EVSE's step through the contacts the plug has made this cycle, its registers
    /// published; a power pin that breaks while current flows is counted.
    fn step_evse(&mut self, period_s: f64) {
        let pins = self.world.pins_made();
        let settings = evse::lock(&self.evse_registers).settings();
        let (reading, meter_answers) = self.evse.step(settings, pins, period_s);
        evse::lock(&self.evse_registers).publish(&reading, meter_answers);
        let t = &mut self.evse_truth;
        // The current of this step flowed before the break (the pins were made for it):
        // compare with the last step's current, which the break interrupts.
        if self.pins_before.power && !pins.power && t.current_a > UNDER_LOAD_A {
            t.broke_under_load += 1;
            tracing::warn!("a power pin broke with {:.1} A flowing", t.current_a);
        }
        self.pins_before = pins;
        let loaded = reading.meter.current_a.iter().any(|a| *a > UNDER_LOAD_A);
        self.deepest_loaded_m = if loaded {
            let depth_m = self
                .world
                .truth()
                .socket_from_plug
                .isometry()
                .translation
                .vector
                .z;
            let deepest = self.deepest_loaded_m.map_or(depth_m, |d| d.max(depth_m));
            t.moved_out_under_load_mm = t.moved_out_under_load_mm.max((deepest - depth_m) * 1e3);
            Some(deepest)
        } else {
            None
        };
        t.t_s = self.world.time_s();
        t.cp = reading.status.state.cp;
        t.pins = pins;
        t.contactor_closed = self.evse.contactor_closed();
        t.current_a = reading.meter.current_a.iter().copied().fold(0.0, f64::max);
        t.energy_total_wh = self.evse.total_energy_wh();
        t.soc_pct = self.evse.car().map(|c| c.soc_pct);
        self.evse_truth_tx.send_replace(*t);
    }

    /// Whether the script has left the arm driven this cycle.
    fn driven(&self) -> bool {
        matches!(self.world.robot().motion(), Motion::Speed { .. })
    }

    /// Records a change of [`Self::driven`] after a fault, in the cycle it happens.
    fn watch_motion(&self, now_s: f64) {
        let moving = self.driven();
        self.fault_truth_tx.send_if_modified(|t| {
            let last = t
                .motion_changes
                .last()
                .map_or(t.moving_at_fault, |c| c.moving);
            if t.fault.is_none()
                || last == moving
                || t.motion_changes.len() >= FaultTruth::MAX_CHANGES
            {
                return false;
            }
            t.motion_changes.push(MotionChange { t_s: now_s, moving });
            true
        });
    }

    /// The sample time of the sensor's last good frame, on whichever transport.
    fn ft_last_good_sample_s(&self) -> Option<f64> {
        let serial = self
            .devices
            .serial
            .as_ref()
            .and_then(|s| s.device().last_valid_frame_t_s());
        let urcap = self
            .devices
            .urcap
            .as_ref()
            .and_then(UrcapSim::last_sent_t_s);
        match (serial, urcap) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }

    fn apply(&mut self, fault: Fault) {
        // The arm's state before the fault acts (a protective stop changes it) ...
        let onset = fault
            .is_onset()
            .then(|| (self.world.time_s(), self.driven()));
        self.act(fault);
        // ... and the sensor's last good frame after it: the sensor's server runs on
        // another thread and may send one more good frame until the fault is in place,
        // and none once it is. Read before, that frame would put the bound a frame early.
        if let Some((applied_s, moving_at_fault)) = onset {
            let truth = FaultTruth {
                fault: Some(format!("{fault:?}")),
                applied_s,
                ft_last_good_frame_s: self
                    .ft_last_good_sample_s()
                    .map(|t| t + self.ft_line_latency_s),
                moving_at_fault,
                motion_changes: Vec::new(),
            };
            self.fault_truth_tx.send_replace(truth);
        }
    }

    fn act(&mut self, fault: Fault) {
        match fault {
            Fault::FtSilent(silent) => {
                if let Some(s) = &self.devices.serial {
                    s.device().set_silent(silent);
                }
                if let Some(u) = &self.devices.urcap {
                    u.set_silent(silent);
                }
            }
            Fault::FtCorruptFrames(n) => {
                if let Some(s) = &self.devices.serial {
                    s.device().corrupt_next_frames(n);
                }
            }
            Fault::RtdeDrop => self.rtde_drop.notify_one(),
            Fault::ProtectiveStop => self.world.robot_mut().protective_stop(),
            Fault::FrictionScale(k) => self.world.set_friction_scale(k),
            Fault::Latch(present) => self.world.set_latch_present(present),
            Fault::CpShort(on) => self.evse.faults_mut().cp_shorted = on,
            Fault::EvseFault(on) => self.evse.faults_mut().evse_fault = on,
            Fault::MeterLost(on) => self.evse.faults_mut().meter_lost = on,
            Fault::CarNeverAsks(on) => self.evse.faults_mut().car_never_asks = on,
            Fault::CpOpen(on) => self.evse.faults_mut().car_pilot_open = on,
            Fault::CarStopsAt(soc_pct) => self.evse.car_stops_at(soc_pct),
            // The cycles it misses are caught up by `run`.
            Fault::PhysicsStall(pause) => std::thread::sleep(pause),
            Fault::RtdePause(pause) => {
                self.rtde_silent_until_s = self.world.time_s() + pause.as_secs_f64();
            }
        }
    }
}

/// The RTDE outputs of one controller cycle, from the physics and the script.
fn snapshot(world: &World, cycle: u64, script: &ScriptOutputs) -> ControllerSnapshot {
    let mut s = ControllerSnapshot {
        cycle,
        timestamp_s: world.time_s(),
        ..ControllerSnapshot::default()
    };
    write_robot_state(&mut s, world.robot());
    // The wrench the charger puts on the tool: the reaction to the arm's on the charger.
    let (f, t) = world.arm_wrench_b();
    s.tcp_force_base = [-f.x, -f.y, -f.z, -t.x, -t.y, -t.z];
    script.write_into(&mut s);
    s
}

/// A line of the control port could not be understood.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown fault command {line:?}: expected one of {}", Fault::COMMANDS)]
pub struct FaultParseError {
    /// The line as received.
    pub line: String,
}

impl Fault {
    /// The control port's commands.
    pub const COMMANDS: &'static str = "`ft silent on|off`, `ft corrupt N`, `rtde drop`, \
        `protective stop`, `friction SCALE`, `latch on|off`, `cp short on|off`, \
        `evse fault on|off`, `meter lost on|off`, `car never-asks on|off`, `car stops-at PCT`, \
        `cp open on|off`, `physics stall MS`, `rtde pause MS` (MS 1 to 1000)";

    /// Parses one line of the control port.
    ///
    /// # Errors
    /// [`FaultParseError`] naming the line.
    pub fn parse(line: &str) -> Result<Self, FaultParseError> {
        let words: Vec<&str> = line.split_whitespace().collect();
        let on_off = |w: &str| match w {
            "on" => Some(true),
            "off" => Some(false),
            _ => None,
        };
        let pause = |ms: &str| {
            ms.parse::<u64>()
                .ok()
                .map(Duration::from_millis)
                .filter(|d| !d.is_zero() && *d <= MAX_PAUSE)
        };
        let fault = match words.as_slice() {
            ["ft", "silent", w] => on_off(w).map(Self::FtSilent),
            ["ft", "corrupt", n] => n.parse().ok().map(Self::FtCorruptFrames),
            ["rtde", "drop"] => Some(Self::RtdeDrop),
            ["protective", "stop"] => Some(Self::ProtectiveStop),
            ["friction", k] => k
                .parse::<f64>()
                .ok()
                .filter(|k| k.is_finite() && *k >= 0.0)
                .map(Self::FrictionScale),
            ["latch", w] => on_off(w).map(Self::Latch),
            ["cp", "short", w] => on_off(w).map(Self::CpShort),
            ["cp", "open", w] => on_off(w).map(Self::CpOpen),
            ["evse", "fault", w] => on_off(w).map(Self::EvseFault),
            ["meter", "lost", w] => on_off(w).map(Self::MeterLost),
            ["car", "never-asks", w] => on_off(w).map(Self::CarNeverAsks),
            ["car", "stops-at", pct] => pct
                .parse::<f64>()
                .ok()
                .filter(|p| (0.0..=100.0).contains(p))
                .map(Self::CarStopsAt),
            ["physics", "stall", ms] => pause(ms).map(Self::PhysicsStall),
            ["rtde", "pause", ms] => pause(ms).map(Self::RtdePause),
            _ => None,
        };
        fault.ok_or_else(|| FaultParseError {
            line: line.to_owned(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64) -> FtSample {
        FtSample { t_s, raw: [0; 6] }
    }

    #[test]
    fn a_physics_stall_or_an_rtde_pause_is_1_to_1000_ms_and_anything_else_names_the_line() {
        assert_eq!(
            Fault::parse("physics stall 40").unwrap(),
            Fault::PhysicsStall(Duration::from_millis(40))
        );
        assert_eq!(
            Fault::parse("rtde pause 1000").unwrap(),
            Fault::RtdePause(Duration::from_secs(1))
        );
        for bad in [
            "physics stall 0",
            "physics stall 1001",
            "physics stall -5",
            "physics stall",
            "rtde pause 0",
            "rtde pause 1001",
            "rtde pause 2.5",
        ] {
            let e = Fault::parse(bad).unwrap_err();
            assert_eq!(e.line, bad);
            assert!(
                e.to_string()
                    .contains("`physics stall MS`, `rtde pause MS` (MS 1 to 1000)"),
                "{e}"
            );
        }
    }

    #[tokio::test(start_paused = true)]
    async fn the_sensor_line_sends_each_sample_one_frame_after_its_own_time_in_order() {
        let latency = Duration::from_secs_f64(FT_FRAME_TIME_S);
        let ms = Duration::from_millis;
        let (tx, rx) = mpsc::channel(SENSOR_LINE_CAPACITY);
        let cancel = CancellationToken::new();
        let timing = Arc::new(TimingRecord::default());
        let origin = tokio::time::Instant::now();
        let mut arrived = sensor_line(
            rx,
            sample(0.0),
            latency,
            origin,
            Arc::clone(&timing),
            cancel.clone(),
        );
        // Computed ahead of its time (a cycle's samples come at the cycle's start), a
        // sample still leaves one frame after its time; two on the line both arrive, in
        // order.
        tx.try_send(sample(0.010)).unwrap();
        tokio::time::sleep(ms(1)).await;
        tx.try_send(sample(0.011)).unwrap();
        arrived.changed().await.unwrap();
        assert!((arrived.borrow_and_update().t_s - 0.010).abs() < 1e-12);
        let first = origin.elapsed();
        assert!(
            first >= ms(10) + latency && first < ms(11) + latency,
            "{first:?}"
        );
        arrived.changed().await.unwrap();
        assert!((arrived.borrow_and_update().t_s - 0.011).abs() < 1e-12);
        assert!(origin.elapsed() >= ms(11) + latency);
        // Published late (the physics' thread was), a sample whose time plus the
        // latency has passed leaves at once: the physics' lag is not the sensor's.
        tokio::time::sleep_until(origin + ms(100)).await;
        tx.try_send(sample(0.060)).unwrap();
        arrived.changed().await.unwrap();
        assert!((arrived.borrow_and_update().t_s - 0.060).abs() < 1e-12);
        assert!(origin.elapsed() < ms(101), "{:?}", origin.elapsed());
        // Each hand-over is in the station's timing record, the late one as late.
        let line = timing.take().line;
        assert_eq!(line.frames, 3, "{line:?}");
        assert!((line.longest_gap_at_s - 0.060).abs() < 1e-12, "{line:?}");
        // (tokio's timers fire on whole milliseconds)
        assert!(
            (line.longest_gap_ms - (100.0 - 11.0 - 8.333)).abs() <= 1.0,
            "{line:?}"
        );
        assert!(
            (line.longest_late_ms - (100.0 - 60.0 - 8.333)).abs() < 0.01,
            "{line:?}"
        );
        // A stall caught up in one burst (the CB3's cycles to 208 ms, each sample
        // computed a cycle ahead, published at 200 ms): what is a frame old leaves at
        // once — the servers' newest is then 8-16 ms old, as a real sensor's newest
        // would be, waiting in the host's buffer — and the rest one frame after its time.
        tokio::time::sleep_until(origin + ms(200)).await;
        for t_ms in (152..=208).step_by(8) {
            tx.try_send(sample(f64::from(t_ms) / 1e3)).unwrap();
        }
        tokio::time::sleep(Duration::from_micros(10)).await;
        assert!((arrived.borrow_and_update().t_s - 0.184).abs() < 1e-12);
        assert_eq!(timing.take().line.frames, 5);
        // (a timer firing on the same millisecond as the line's may run before it)
        tokio::time::sleep_until(origin + ms(202)).await;
        assert!((arrived.borrow_and_update().t_s - 0.192).abs() < 1e-12);
        tokio::time::sleep_until(origin + ms(210)).await;
        assert!((arrived.borrow_and_update().t_s - 0.200).abs() < 1e-12);
        // The physics stopping closes the line once it is empty.
        drop(tx);
        arrived.changed().await.unwrap();
        assert!((arrived.borrow_and_update().t_s - 0.208).abs() < 1e-12);
        assert!(arrived.changed().await.is_err());
        // Zero latency hands each sample over as it comes.
        let (tx, rx) = mpsc::channel(SENSOR_LINE_CAPACITY);
        let mut direct = sensor_line(rx, sample(0.0), Duration::ZERO, origin, timing, cancel);
        tx.try_send(sample(0.5)).unwrap();
        direct.changed().await.unwrap();
        assert!((direct.borrow().t_s - 0.5).abs() < 1e-12);
        assert!(origin.elapsed() < ms(220));
    }
}
