//! A station's connected drivers ("the rig"): connecting the RTDE and FT-150 drivers to
//! the devices of a backend, watching their health for the station's status, and
//! closing them. The station task holds at most one rig and reconnects when a driver
//! dies (`run`).

use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, timeout};
use tokio_util::sync::CancellationToken;

use super::simulated::SimulatedError;
use super::station::{EvseHealth, FtHealth, FtLink, RobotHealth, StationStatus};
use crate::devices::ControllerKind;
use crate::drivers::evse::{EvseConfig, EvseError, EvseHandle, connect as connect_evse};
use crate::drivers::ft::serial::{SerialConfig, connect_serial};
use crate::drivers::ft::tcp::{UrcapConfig, connect_urcap};
use crate::drivers::ft::{FtError, FtHandle, FtStatus};
use crate::drivers::ur::rtde::RtdeHandle;
use crate::drivers::ur::rtde::client::RtdeError;
use crate::drivers::ur::script::ScriptConfigError;
use crate::drivers::ur::{LayoutMismatch, Ur, UrConfig, UrEndpoints};

/// How long a device may take to answer while connecting, or a command at a stage.
pub(super) const DEVICE_BOUND: Duration = Duration::from_secs(10);

/// Why a station's drivers are not connected.
#[derive(Debug, Error)]
pub enum ConnectError {
    /// The simulated station of a simulated backend did not start.
    #[error("the simulated station did not start: {0}")]
    SimulatorStart(SimulatedError),
    /// The simulated station does not say where its devices are.
    #[error("the simulated station's devices: {0}")]
    SimulatedDevices(SimulatedError),
    /// The control script cannot run at the controller's rate.
    #[error("the control script: {0}")]
    Script(#[from] ScriptConfigError),
    /// The RTDE driver and the control script would use different registers.
    #[error("{0}")]
    Layout(#[from] LayoutMismatch),
    /// The controller's RTDE interface did not answer in time.
    #[error("RTDE: no answer within {0:?}")]
    RtdeTimeout(Duration),
    /// The controller's RTDE interface refused or failed.
    #[error("RTDE: {0}")]
    Rtde(#[from] RtdeError),
    /// The FT-150 did not answer in time.
    #[error("FT-150: no answer within {0:?}")]
    FtTimeout(Duration),
    /// The FT-150 refused or failed.
    #[error("FT-150: {0}")]
    Ft(FtError),
    /// The EVSE did not answer, refused or failed.
    #[error("{0}")]
    Evse(EvseError),
}

/// The connected drivers: the only way the station task reaches its devices.
#[derive(Debug)]
pub(super) struct Rig {
    pub(super) ur: Ur,
    pub(super) rtde: RtdeHandle,
    pub(super) ft: FtHandle,
    pub(super) evse: EvseHandle,
    cancel: CancellationToken,
    health: JoinHandle<()>,
}

impl Rig {
    /// Connects the RTDE and FT-150 drivers to a station's devices (each answer bounded by
    /// [`DEVICE_BOUND`]) and starts the watch that keeps the status's robot and sensor
    /// health current. Nothing is left running when it fails.
    ///
    /// # Errors
    /// [`ConnectError`]: which device did not answer, or refused.
    pub(super) async fn connect(
        kind: ControllerKind,
        endpoints: UrEndpoints,
        ft_link: FtLink,
        evse: EvseConfig,
        status: Arc<watch::Sender<StationStatus>>,
    ) -> Result<Self, ConnectError> {
        let ur_config = UrConfig::new(endpoints, kind.base_rate_hz())?;
        let ur = Ur::new(ur_config)?;
        let rtde = timeout(DEVICE_BOUND, ur.connect_rtde())
            .await
            .map_err(|_| ConnectError::RtdeTimeout(DEVICE_BOUND))??;
        let cancel = CancellationToken::new();
        let ft = match ft_link {
            FtLink::Serial { device } => {
                timeout(
                    DEVICE_BOUND,
                    connect_serial(&SerialConfig::new(device), cancel.clone()),
                )
                .await
            }
            FtLink::Urcap {
                host,
                stream_port,
                command_port,
            } => {
                let urcap =
                    UrcapConfig::new((host, stream_port).into(), (host, command_port).into());
                timeout(DEVICE_BOUND, connect_urcap(&urcap, cancel.clone())).await
            }
        };
        let ft = match ft {
            Ok(Ok(ft)) => ft,
            Ok(Err(e)) => {
                let _ = rtde.shutdown().await;
                return Err(ConnectError::Ft(e));
            }
            Err(_) => {
                let _ = rtde.shutdown().await;
                return Err(ConnectError::FtTimeout(DEVICE_BOUND));
            }
        };
        let evse = match connect_evse(&evse, cancel.clone()).await {
            Ok(evse) => evse,
            Err(e) => {
                ft.shutdown();
                let _ = rtde.shutdown().await;
                return Err(ConnectError::Evse(e));
            }
        };
        let health = tokio::spawn(watch_health(
            rtde.clone(),
            ft.clone(),
            evse.clone(),
            status,
            cancel.clone(),
        ));
        Ok(Self {
            ur,
            rtde,
            ft,
            evse,
            cancel,
            health,
        })
    }

    /// Whether a driver has died (the rig must be connected again).
    pub(super) fn is_dead(&self) -> bool {
        self.rtde.fault().is_some()
            || matches!(self.ft.status(), FtStatus::Stopped(_))
            || self.evse.is_dead()
    }

    pub(super) async fn close(self) {
        self.cancel.cancel();
        self.health.abort();
        self.ft.shutdown();
        self.evse.shutdown();
        let _ = self.rtde.shutdown().await;
    }
}

/// Keeps the status's robot and FT health current (every 200 ms) while the drivers run.
async fn watch_health(
    rtde: RtdeHandle,
    ft: FtHandle,
    evse: EvseHandle,
    status: Arc<watch::Sender<StationStatus>>,
    cancel: CancellationToken,
) {
    let mut tick = tokio::time::interval(Duration::from_millis(200));
    let mut last_frames = ft.stats().frames;
    let mut last_at = Instant::now();
    loop {
        tokio::select! {
            () = cancel.cancelled() => return,
            _ = tick.tick() => {}
        }
        let state = rtde.latest();
        let connected = rtde.fault().is_none();
        let robot = RobotHealth {
            connected,
            robot_mode: state.robot_mode().map_or_else(
                || format!("unknown ({})", state.robot_mode_raw),
                |m| m.name().to_owned(),
            ),
            safety_mode: state.safety_mode().map_or_else(
                || format!("unknown ({})", state.safety_mode_raw),
                |m| m.name().to_owned(),
            ),
            program_running: state.is_program_running(),
        };
        let frames = ft.stats().frames;
        let now = Instant::now();
        let window_s = now.duration_since(last_at).as_secs_f64().max(1e-3);
        #[allow(clippy::cast_precision_loss)]
        let rate_hz = frames.saturating_sub(last_frames) as f64 / window_s;
        (last_frames, last_at) = (frames, now);
        let streaming = matches!(ft.status(), FtStatus::Streaming);
        let ft_health = FtHealth {
            streaming,
            rate_hz,
            age_ms: ft
                .newest()
                .map(|r| now.duration_since(r.received_at).as_secs_f64() * 1e3),
        };
        let problem = if !connected {
            Some(rtde.fault().map_or_else(
                || "the robot link is down".to_owned(),
                |e| format!("robot link: {e}"),
            ))
        } else if !streaming {
            Some("the FT-150 stream is stale".to_owned())
        } else if let Err(e) = evse.latest() {
            Some(e.to_string())
        } else if state.is_protective_stopped() {
            Some("the robot is in a protective stop".to_owned())
        } else if state.is_emergency_stopped() {
            Some("the robot is emergency-stopped".to_owned())
        } else {
            None
        };
        let poll = evse.latest().ok();
        let evse_health = EvseHealth {
            connected: poll.is_some(),
            cp_state: poll.map(|p| p.status.state.cp),
            pwm: poll.is_some_and(|p| p.status.state.pwm),
            power_w: poll.and_then(|p| p.meter).map(|m| m.power_w),
        };
        status.send_modify(|s| {
            s.robot = Some(robot);
            s.ft = Some(ft_health);
            s.evse = Some(evse_health);
            s.healthy = problem.is_none();
            s.problem = problem;
        });
    }
}
