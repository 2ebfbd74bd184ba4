//! The station task: the session state machine over the drivers.
//!
//! One task per station owns its drivers (the RTDE and FT handles, the dashboard client,
//! and for a simulated station its [`super::simulated::SimulatedBay`]) and runs sessions
//! one at a time: `queued -> preparing -> approaching -> plugging_in -> charging ->
//! plugging_out -> retracting -> completed`. Each transition is committed to the store
//! before it is announced on the live stream and in the status.
//!
//! This module holds the task itself: its loop over orders and controls, the race of each
//! stage against the controls, the transitions and the session's end. The walk through
//! the stages is in `session`, the recovery after a failed plug-in in `recovery`, the
//! result's shape in `report`, and the drivers' connection in [`super::rig`].
//!
//! # Stops, e-stops, faults
//!
//! Every stage runs raced against the station's control channel ([`StationTask::race`]),
//! so a control never waits for a stage to end:
//!
//! * **Stop** of the running session is remembered; charging ends at once, and the session
//!   goes on through `plugging_out` and `retracting` and ends `aborted` (the state table
//!   has no shortcut: a stop during `plugging_in` lets the insertion in progress finish —
//!   seconds — rather than leave the plug half in, then charging ends at once). A stop
//!   before the arm moved (`preparing`, `approaching`) retracts and ends `aborted`. Stop of
//!   a queued session ends it `aborted` at once; it is skipped when its turn comes.
//! * **E-stop** drops the stage (its control loop stops at once), sends speed zero and the
//!   dashboard's `stop`, disables charging, and ends the session `aborted`
//!   (`emergency_stop`).
//! * **A fault** in a stage (stale FT, lost link, protective stop, a force or torque over
//!   the limit, a time budget) has already stopped the arm when the stage returns
//!   ([`super::plug`]); the session ends `failed` with the fault's reason.
//!
//! Whenever a session ends early while the plug may be in the car — an e-stop or a fault
//! in `plugging_in`, `charging` or `plugging_out` from which the arm could not back out
//! clear — the station is locked as after an interrupted session, until an operator
//! acknowledges it. After a controller fault (force, torque, time, no progress) the
//! supervisor first tries to back out to the pre-insertion pose, watching the force; only
//! if that fails is the station locked.
//!
//! In the improved mode a plug-in that fails on the controller's own limits (including
//! an attempt that has stopped going deeper, `no_progress`, or turned away from the
//! socket, `turned_away`) is first retried, up to
//! [`super::station::StationLimits::plug_in_retries`] times, the way `sim batch`
//! measures it: straight back out along the charger's axis to the standoff, turn back
//! to the camera's orientation (on a later retry, as far past it as the failed attempt
//! had turned away) keeping the sideways position found, and plug in again
//! ([`crate::control::motion::retry_pose`]). The session stays `plugging_in`
//! throughout; its result counts the `attempts`.
//!
//! Before the next car, preparing checks where the charger is: less than
//! [`RECOVERY_CLEARANCE_M`] in front of the last car's socket (a session that ended early,
//! a lock an operator acknowledged), it is taken out with the impedance plug-out and
//! retracted first.
//!
//! # Threads
//!
//! Each station's task runs on a thread of its own with a single-threaded runtime, which
//! also carries its drivers' actors (and the simulated station's servers): the API's
//! tasks — hundreds of WebSocket clients each woken by every sample — cannot delay its
//! control loop.
//!
//! # Shutdown
//!
//! On [`Control::Shutdown`] the arm is stopped (speed zero), charging is disabled (seen
//! off, 2 s at most) and the task ends, leaving the session in progress as it is: the
//! service, once every station has stopped, stores it `interrupted` (`service_stopped`)
//! and locks the station (the plug may be in the car). After a crash the next start
//! does the same (`service_restarted`).

use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio::time::{Instant, timeout};

use super::metrics::{LoopMetrics, PublishRecord, StationLabel};
use super::plug::{
    FT_GRACE, KnownTruth, LoopOptions, PhaseError, PhaseLoop, SampleStamp, StationGeometry,
};
use super::rig::{ConnectError, DEVICE_BOUND, Rig};

mod charging;
mod failure;
mod recovery;
mod report;
mod session;

use failure::Failure;

use super::network::{NetworkEvent, NetworkPort};
use super::simulated::{SimulatedBay, Simulator};
use super::station::{
    Control, CurrentSession, EstopOutcome, LIVE_CAPACITY, LiveMessage, LiveSample, Order,
    SimScenario, StateChange, StationBackend, StationConfig, StationHandle, StationStatus,
    StopOutcome, SupervisorError,
};
use crate::bay::start_pose;
use crate::control::Positive;
use crate::control::motion::{MoveLimits, RetryTurn};
use crate::control::plug::{ControllerConfig, Mode, Phase};
use crate::devices::{ControllerKind, RobotMode, sensor_from_charger};
use crate::drivers::evse::EvseConfig;
use crate::drivers::ft::{DeviceFault, FtError};
use crate::drivers::ur::UrEndpoints;
use crate::frames::{Base, Charger, Pose, Sensor, Socket, Wrench};
use crate::store::{
    Ending, SessionId, SessionSample, SessionState, Store, TelemetrySample, TelemetryTx, now_ms,
};
use report::result_json;

/// The plug face's distance in front of the estimated mouth where plug-in starts (m), as
/// in the paper's evaluation and `sim run`.
pub const PRE_INSERTION_STANDOFF_M: f64 = 0.008;

/// Zeroing attempts before a stale sensor stream fails the session
/// (`Session::zero_in_free_air`).
pub const ZERO_ATTEMPTS: u32 = 3;
/// The wait between them: a stall of the machine's scheduling passes in far less.
pub const ZERO_RETRY_AFTER: Duration = Duration::from_millis(200);

/// Where the arm waits between cars: this far in front of the estimated mouth (m).
pub const RETRACT_STANDOFF_M: f64 = 0.10;

/// How long preparing waits for a protective stop to become unlockable: a controller
/// refuses the unlock for 5 s after the stop, and a session posted in that time (the
/// plug was not in, so nothing locked) waits it out rather than failing on the rule.
pub const PROTECTIVE_UNLOCK_WAIT: Duration = Duration::from_secs(6);

/// How often the unlock is asked again meanwhile.
pub const PROTECTIVE_UNLOCK_RETRY: Duration = Duration::from_millis(250);

/// Before a new car, the charger must be at least this far in front of the last car's
/// estimated socket mouth (m), or it is taken out first.
pub const RECOVERY_CLEARANCE_M: f64 = 0.005;

/// A free-space move's force limit (N): far above the noise of a zeroed FT-150 in free
/// air, far below a plug pushed against a car.
pub const MOVE_FORCE_LIMIT_N: f64 = 30.0;

/// Reconnection attempts back off up to this.
const MAX_RECONNECT_DELAY: Duration = Duration::from_secs(10);

/// Starts a station's task and returns its handle.
pub(crate) fn spawn(
    config: StationConfig,
    lock: Option<SessionId>,
    store: Store,
    telemetry: TelemetryTx,
    metrics: LoopMetrics,
    simulator: Arc<dyn Simulator>,
    network: Option<NetworkPort>,
) -> StationHandle {
    let config = Arc::new(config);
    let (orders_tx, orders) = mpsc::channel(config.queue_capacity.max(1));
    let (controls_tx, controls) = mpsc::channel(16);
    let (live, _) = broadcast::channel(LIVE_CAPACITY);
    let kind = controller_kind(&config.backend);
    let (status_tx, status) = watch::channel(StationStatus {
        station_id: config.id.clone(),
        simulated: config.is_simulated(),
        controller: kind_name(kind),
        control_rate_hz: kind.base_rate_hz(),
        robot: None,
        ft: None,
        evse: None,
        healthy: false,
        problem: Some("connecting".to_owned()),
        parameter_set: None,
        current: None,
        queued: 0,
        locked_by: lock,
        in_service: true,
    });
    let status_tx = Arc::new(status_tx);
    let handle = StationHandle {
        config: config.clone(),
        orders: orders_tx,
        controls: controls_tx,
        status,
        live: live.clone(),
        status_tx: Arc::clone(&status_tx),
    };
    let label = LoopMetrics::label(config.id.as_str());
    // A rare event's counter reads 0 from the start rather than appearing with its first.
    let _ = metrics.ridden_through.get_or_create(&label);
    let task = StationTask {
        label,
        config,
        store,
        telemetry,
        metrics,
        status: status_tx,
        live,
        rig: None,
        simulator,
        sim: None,
        last_estimate: None,
        last_zero: std::sync::Mutex::new(None),
        network,
    };
    // The station runs on a thread of its own with its own single-threaded runtime: its
    // control loop, its drivers' actors and (for a simulated station) the simulator's
    // servers never wait behind the API's tasks — 500 WebSocket clients woken by every
    // 500 Hz sample slowed a loop that shared the service's runtime to 140 Hz
    // (`benches/ws_fanout.rs`). The channels of the handle work across runtimes.
    let name = format!("station-{}", handle.id());
    let spawned = std::thread::Builder::new().name(name).spawn(move || {
        // Before the runtime, so that every thread it starts inherits the policy.
        match crate::threads::set_current(crate::threads::Role::Control) {
            Ok(()) => tracing::debug!(station = %task.config.id, "control thread at SCHED_FIFO"),
            Err(why) => tracing::info!(station = %task.config.id, "{why}"),
        }
        match tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            Ok(runtime) => runtime.block_on(task.run(orders, controls)),
            Err(e) => tracing::error!("cannot start the station's runtime: {e}"),
        }
    });
    if let Err(e) = spawned {
        // The handle's channels are closed with the task: the API reports the station gone.
        tracing::error!("cannot start the station's thread: {e}");
    }
    handle
}

const fn controller_kind(backend: &StationBackend) -> ControllerKind {
    match backend {
        StationBackend::Real { robot, .. } => robot.kind,
        StationBackend::Simulated { kind, .. } => *kind,
    }
}

const fn kind_name(kind: ControllerKind) -> &'static str {
    match kind {
        ControllerKind::Cb3 => "cb3",
        ControllerKind::ESeries => "e_series",
    }
}

/// How a session ended when it did not complete.
#[derive(Debug)]
enum End {
    /// A fault: `failed`, with why (boxed: the drivers' errors are large, and every
    /// stage's `Result` carries this).
    Failed {
        failure: Box<Failure>,
        /// The plug may be in the car: lock the station.
        lock: bool,
    },
    /// An e-stop: already `aborted` and answered.
    Estopped,
    /// A stop with the plug out of the car (before it got there, or between plug-in
    /// attempts): the arm stopped in free air.
    StoppedEarly,
    /// The service is stopping: the session is left for the service to end.
    Shutdown(Option<oneshot::Sender<()>>),
}

impl End {
    /// Failed; `lock`: the plug may be in the car, so the station is locked.
    fn failed_with(failure: Failure, lock: bool) -> Self {
        Self::Failed {
            failure: Box::new(failure),
            lock,
        }
    }

    /// Failed with the plug out of the car.
    fn failed(failure: Failure) -> Self {
        Self::failed_with(failure, false)
    }

    /// Failed where the plug may be in the car: the station is locked.
    fn failed_locked(failure: Failure) -> Self {
        Self::failed_with(failure, true)
    }
}

/// What interrupted a stage.
enum Interrupt {
    Estop(oneshot::Sender<Result<EstopOutcome, SupervisorError>>),
    Shutdown(Option<oneshot::Sender<()>>),
    /// A stop, for a stage that ends on one (charging).
    Stopped,
}

/// A session in progress.
struct Ctx {
    id: SessionId,
    state: SessionState,
    stop_requested: bool,
    sequence: i32,
}

struct StationTask {
    config: Arc<StationConfig>,
    label: StationLabel,
    store: Store,
    telemetry: TelemetryTx,
    metrics: LoopMetrics,
    status: Arc<watch::Sender<StationStatus>>,
    live: broadcast::Sender<LiveMessage>,
    rig: Option<Rig>,
    /// Starts the simulated station of a `Simulated` backend.
    simulator: Arc<dyn Simulator>,
    sim: Option<Box<dyn SimulatedBay>>,
    /// The socket estimate of the last session that moved the arm: where the plug may
    /// still be, after a session that ended early.
    last_estimate: Option<Pose<Base, Socket>>,
    /// The sensor's last zero, measured in free air before the last car: a recovery
    /// with the plug in that car cannot zero again, and a reconnected FT driver starts
    /// unzeroed (a lost RTDE link reconnects every driver).
    last_zero: std::sync::Mutex<Option<Wrench<Sensor>>>,
    /// The charging network, when the station has one: it authorizes each charge and is
    /// told how it goes.
    network: Option<NetworkPort>,
}

impl StationTask {
    async fn run(
        mut self,
        mut orders: mpsc::Receiver<Order>,
        mut controls: mpsc::Receiver<Control>,
    ) {
        self.refresh_parameter_set().await;
        let mut attempt: u32 = 0;
        let mut reconnect_at = Instant::now();
        let mut refresh = tokio::time::interval(Duration::from_secs(1));
        loop {
            if self.rig.as_ref().is_some_and(Rig::is_dead) {
                if let Some(rig) = self.rig.take() {
                    tracing::warn!(station = %self.config.id, "a driver died; reconnecting");
                    rig.close().await;
                }
                reconnect_at = Instant::now();
            }
            let disconnected = self.rig.is_none();
            tokio::select! {
                biased;
                control = controls.recv() => match control {
                    None => break,
                    Some(Control::Shutdown { reply }) => {
                        self.stop_everything().await;
                        let _ = reply.send(());
                        return;
                    }
                    Some(c) => self.idle_control(c).await,
                },
                order = orders.recv() => {
                    let Some(order) = order else { break };
                    if let Some(reply) = self.run_session(order, &mut controls).await {
                        self.stop_everything().await;
                        if let Some(reply) = reply {
                            let _ = reply.send(());
                        }
                        return;
                    }
                }
                () = tokio::time::sleep_until(reconnect_at), if disconnected => {
                    match self.connect().await {
                        Ok(()) => attempt = 0,
                        Err(problem) => {
                            attempt = attempt.saturating_add(1);
                            let delay = Duration::from_millis(250_u64 << attempt.min(6))
                                .min(MAX_RECONNECT_DELAY);
                            tracing::warn!(
                                station = %self.config.id,
                                "cannot connect ({problem}); trying again in {delay:?}"
                            );
                            self.status.send_modify(|s| {
                                s.healthy = false;
                                s.problem = Some(problem.to_string());
                            });
                            reconnect_at = Instant::now() + delay;
                        }
                    }
                }
                _ = refresh.tick() => self.refresh_parameter_set().await,
            }
        }
        self.stop_everything().await;
    }

    /// The arm at rest, the drivers closed, the simulated station stopped.
    async fn stop_everything(&mut self) {
        if let Some(rig) = self.rig.take() {
            let _ = rig
                .rtde
                .send_stop(i32::MAX, LoopOptions::default().stop_decel_m_s2)
                .await;
            rig.close().await;
        }
        if let Some(sim) = self.sim.take() {
            sim.shutdown().await;
        }
    }

    /// The parameter set the next session uses, for the status.
    async fn refresh_parameter_set(&self) {
        let active = match self.store.active_parameter_set().await {
            Ok(set) => set.map(|p| (p.id.0, p.name)),
            Err(e) => {
                tracing::warn!("cannot read the active parameter set: {e}");
                return;
            }
        };
        self.status.send_if_modified(|s| {
            let changed = s.parameter_set != active;
            s.parameter_set.clone_from(&active);
            changed
        });
    }

    /// Connects the drivers (starting the simulated station first, once).
    async fn connect(&mut self) -> Result<(), ConnectError> {
        let kind = controller_kind(&self.config.backend);
        let (endpoints, ft_link, evse) = match &self.config.backend {
            StationBackend::Real { robot, ft, evse } => (
                UrEndpoints {
                    rtde: (robot.host, robot.rtde_port).into(),
                    secondary: (robot.host, robot.secondary_port).into(),
                    dashboard: (robot.host, robot.dashboard_port).into(),
                },
                ft.clone(),
                EvseConfig {
                    unit: evse.unit,
                    ..EvseConfig::new((evse.host, evse.port).into())
                },
            ),
            StationBackend::Simulated { kind, ft, model } => {
                let sim = match &mut self.sim {
                    Some(sim) => sim,
                    empty => {
                        let sim = self
                            .simulator
                            .start(*kind, *ft, model.clone())
                            .await
                            .map_err(ConnectError::SimulatorStart)?;
                        let model = model.as_ref().map_or_else(
                            || "the default".to_owned(),
                            |m| m.path.display().to_string(),
                        );
                        tracing::info!(station = %self.config.id, %model, "simulated station started");
                        empty.insert(sim)
                    }
                };
                let devices = sim.devices().map_err(ConnectError::SimulatedDevices)?;
                (devices.ur, devices.ft, EvseConfig::new(devices.evse))
            }
        };
        let rig = Rig::connect(kind, endpoints, ft_link, evse, self.status.clone()).await?;
        tracing::info!(station = %self.config.id, "drivers connected");
        self.rig = Some(rig);
        Ok(())
    }

    /// A control while no session runs.
    async fn idle_control(&self, control: Control) {
        match control {
            Control::Stop { id, reply } => {
                let _ = reply.send(self.abort_queued(id).await);
            }
            Control::Estop { reply } => {
                let robot_stop_confirmed = self.stop_arm_now(0).await;
                let charging_off_confirmed = self.stop_charging().await;
                let _ = reply.send(Ok(EstopOutcome {
                    aborted_session: None,
                    robot_stop_confirmed,
                    charging_off_confirmed,
                }));
            }
            Control::Acknowledge { reply } => {
                let result = self
                    .store
                    .acknowledge_station(self.config.id.as_str())
                    .await
                    .map_err(SupervisorError::from);
                match &result {
                    Ok(Some(session)) => {
                        tracing::info!(station = %self.config.id, %session,
                            "lock acknowledged by an operator: the station serves cars again");
                    }
                    Ok(None) => {}
                    Err(e) => {
                        tracing::error!(station = %self.config.id, "cannot acknowledge the lock: {e}");
                    }
                }
                if result.is_ok() {
                    self.status.send_modify(|s| s.locked_by = None);
                }
                let _ = reply.send(result);
            }
            Control::Shutdown { reply } => {
                // Handled by the caller; answering here keeps the sender from hanging.
                let _ = reply.send(());
            }
        }
    }

    /// A stop for a session that is not running: abort it if it is queued here.
    async fn abort_queued(&self, id: SessionId) -> Result<StopOutcome, SupervisorError> {
        let session = self
            .store
            .get_session(&id)
            .await?
            .filter(|s| s.station_id == self.config.id.as_str() && s.state == SessionState::Queued)
            .ok_or(SupervisorError::NotActive(id))?;
        const DETAIL: &str = "Stopped on request while queued; the arm never moved.";
        self.store
            .end_session(&session.id, Ending::Aborted, "stopped", DETAIL)
            .await?;
        tracing::warn!(session = %id, station = %self.config.id, state = ?SessionState::Queued,
            reason = "stopped", "session aborted: {DETAIL}");
        self.announce(StateChange {
            session_id: id,
            from: Some(SessionState::Queued),
            to: SessionState::Aborted,
            reason: Some("stopped".to_owned()),
            detail: Some(DETAIL.to_owned()),
        });
        Ok(StopOutcome::AbortedWhileQueued)
    }

    /// Speed zero and the dashboard's `stop`, at once. Returns whether the robot's own
    /// stop was confirmed.
    async fn stop_arm_now(&self, sequence: i32) -> bool {
        let Some(rig) = &self.rig else { return false };
        let _ = rig
            .rtde
            .send_stop(
                sequence.wrapping_add(1),
                LoopOptions::default().stop_decel_m_s2,
            )
            .await;
        match timeout(Duration::from_secs(2), async {
            let mut dashboard = rig.ur.dashboard().await?;
            dashboard.stop().await
        })
        .await
        {
            Ok(Ok(())) => true,
            Ok(Err(e)) => {
                tracing::warn!(station = %self.config.id, "e-stop: the dashboard's stop failed: {e}");
                false
            }
            Err(_) => {
                tracing::warn!(station = %self.config.id, "e-stop: the dashboard did not answer");
                false
            }
        }
    }

    /// Charging disabled, at once (an e-stop, a shutdown, the robot losing its hold): the
    /// EVSE opens its contactor. Returns whether a poll after the write showed it off
    /// (not C2/D2), within 2 s; a failure is logged. The plug stays where it is.
    async fn stop_charging(&self) -> bool {
        let Some(rig) = &self.rig else { return false };
        let confirmed = timeout(Duration::from_secs(2), async {
            rig.evse.disable().await?;
            loop {
                let poll = rig.evse.next_poll(Duration::from_secs(2)).await?;
                if !poll.status.state.charging() {
                    return Ok::<_, crate::drivers::evse::EvseError>(());
                }
            }
        })
        .await;
        match confirmed {
            Ok(Ok(())) => true,
            Ok(Err(e)) => {
                tracing::error!(station = %self.config.id, "cannot disable charging: {e}");
                false
            }
            Err(_) => {
                tracing::error!(station = %self.config.id, "charging not seen off within 2 s");
                false
            }
        }
    }

    fn announce(&self, change: StateChange) {
        let _ = self.live.send(LiveMessage::State(change));
    }

    /// Runs one session to its end. `Some` when the service is shutting down (with the
    /// reply to send once everything is stopped).
    async fn run_session(
        &mut self,
        order: Order,
        controls: &mut mpsc::Receiver<Control>,
    ) -> Option<Option<oneshot::Sender<()>>> {
        let id = order.session.id;
        match self.store.get_session(&id).await {
            Ok(Some(s)) if s.state == SessionState::Queued => {}
            Ok(_) => return None, // aborted while queued
            Err(e) => {
                tracing::error!(session = %id, "cannot read a queued session: {e}");
                return None;
            }
        }
        let mut ctx = Ctx {
            id,
            state: SessionState::Queued,
            stop_requested: false,
            sequence: 0,
        };
        self.status.send_modify(|s| {
            s.current = Some(CurrentSession {
                session_id: id,
                state: SessionState::Queued,
            });
        });
        let outcome = self.session(&order, &mut ctx, controls).await;
        // From the approach on, the arm has been at this car: it is where the plug may be.
        if ctx.state >= SessionState::Approaching {
            self.last_estimate = Some(order.socket_estimate);
        }
        let shutdown = match outcome {
            Ok(result) if ctx.stop_requested => {
                // What it did before the stop (its charge so far) is kept.
                self.finish_with(
                    &ctx,
                    Ending::Aborted,
                    "stopped",
                    "Stopped on request; the plug was taken out and the arm retracted.",
                    Some(&result),
                )
                .await;
                None
            }
            Ok(result) => {
                match self.store.complete_session(&id, &result).await {
                    Ok(_) => self.announce(StateChange {
                        session_id: id,
                        from: Some(ctx.state),
                        to: SessionState::Completed,
                        reason: None,
                        detail: None,
                    }),
                    Err(e) => tracing::error!(session = %id, "cannot store the completion: {e}"),
                }
                None
            }
            Err(End::Failed { failure, lock }) => {
                if lock {
                    self.lock(&id).await;
                }
                let detail = failure.to_string();
                self.finish(&ctx, Ending::Failed, failure.reason(), &detail)
                    .await;
                None
            }
            Err(End::StoppedEarly) => {
                const DETAIL: &str =
                    "Stopped on request with the plug out of the car; the arm stopped in free air.";
                self.finish(&ctx, Ending::Aborted, "stopped", DETAIL).await;
                None
            }
            Err(End::Estopped) => None,
            Err(End::Shutdown(reply)) => Some(reply),
        };
        if shutdown.is_none() {
            self.tell_session_ended(id).await;
        }
        self.status.send_modify(|s| s.current = None);
        shutdown
    }

    /// The network learns how a session ended, as stored (every way it can end, an
    /// e-stop included, goes through the store first).
    async fn tell_session_ended(&self, id: SessionId) {
        let Some(network) = &self.network else { return };
        match self.store.get_session(&id).await {
            Ok(Some(row)) => network.tell(NetworkEvent::SessionEnded {
                session: id,
                state: row.state,
                reason: row.failure_reason,
                at_ms: now_ms(),
            }),
            Ok(None) => {}
            Err(e) => tracing::error!(session = %id, "cannot read the session's end: {e}"),
        }
    }

    async fn lock(&self, id: &SessionId) {
        match self.store.lock_station(self.config.id.as_str(), id).await {
            Ok(()) => {
                tracing::warn!(station = %self.config.id, session = %id,
                    "station locked: the plug may be in the car; an operator must acknowledge");
                self.status.send_modify(|s| s.locked_by = Some(*id));
            }
            Err(e) => tracing::error!(station = %self.config.id, "cannot lock the station: {e}"),
        }
    }

    /// Ends a session `failed` or `aborted`, stored then announced.
    async fn finish(&self, ctx: &Ctx, ending: Ending, reason: &str, detail: &str) {
        self.finish_with(ctx, ending, reason, detail, None).await;
    }

    /// As [`StationTask::finish`], storing `result` with it.
    async fn finish_with(
        &self,
        ctx: &Ctx,
        ending: Ending,
        reason: &str,
        detail: &str,
        result: Option<&serde_json::Value>,
    ) {
        let to = match ending {
            Ending::Failed => SessionState::Failed,
            Ending::Aborted => SessionState::Aborted,
        };
        // One line per session that does not complete, with what the operator needs.
        tracing::warn!(session = %ctx.id, station = %self.config.id, state = ?ctx.state,
        reason, "session {}: {detail}", match ending {
            Ending::Failed => "failed",
            Ending::Aborted => "aborted",
        });
        match self
            .store
            .end_session_with_result(&ctx.id, ending, reason, detail, result)
            .await
        {
            Ok(_) => self.announce(StateChange {
                session_id: ctx.id,
                from: Some(ctx.state),
                to,
                reason: Some(reason.to_owned()),
                detail: Some(detail.to_owned()),
            }),
            Err(e) => {
                tracing::error!(session = %ctx.id, "cannot store the session's end ({reason}): {e}");
            }
        }
    }

    /// Moves the session to `to`: stored, then announced.
    async fn enter(&self, ctx: &mut Ctx, to: SessionState) -> Result<(), End> {
        self.store
            .transition_session(&ctx.id, to, None)
            .await
            .map_err(|error| {
                End::failed(Failure::Store {
                    what: "The session's state could not be stored",
                    error,
                })
            })?;
        let from = ctx.state;
        ctx.state = to;
        self.status.send_modify(|s| {
            s.current = Some(CurrentSession {
                session_id: ctx.id,
                state: to,
            });
        });
        self.announce(StateChange {
            session_id: ctx.id,
            from: Some(from),
            to,
            reason: None,
            detail: None,
        });
        Ok(())
    }

    /// Runs `stage` while serving the controls. A stop of this session is remembered
    /// (and, with `ends_on_stop`, ends the stage: `Ok(None)`); an e-stop or a shutdown
    /// drops the stage — its control loop stops — and stops the arm.
    async fn race<T>(
        &self,
        ctx: &mut Ctx,
        controls: &mut mpsc::Receiver<Control>,
        ends_on_stop: bool,
        stage: impl AsyncFnOnce(&mut i32) -> Result<T, End>,
    ) -> Result<Option<T>, End> {
        let id = ctx.id;
        let interrupt = {
            let fut = stage(&mut ctx.sequence);
            tokio::pin!(fut);
            loop {
                tokio::select! {
                    result = &mut fut => {
                        return result.map(Some);
                    }
                    control = controls.recv() => match control {
                        None => break Interrupt::Shutdown(None),
                        Some(Control::Stop { id: which, reply }) if which == id => {
                            ctx.stop_requested = true;
                            let _ = reply.send(Ok(StopOutcome::Stopping));
                            if ends_on_stop {
                                break Interrupt::Stopped;
                            }
                        }
                        Some(Control::Stop { id: which, reply }) => {
                            let _ = reply.send(self.abort_queued(which).await);
                        }
                        Some(Control::Estop { reply }) => break Interrupt::Estop(reply),
                        // Nothing is locked while a session runs.
                        Some(Control::Acknowledge { reply }) => {
                            let _ = reply.send(Ok(None));
                        }
                        Some(Control::Shutdown { reply }) => break Interrupt::Shutdown(Some(reply)),
                    }
                }
            }
        };
        match interrupt {
            Interrupt::Stopped => Ok(None),
            Interrupt::Estop(reply) => {
                let robot_stop_confirmed = self.stop_arm_now(ctx.sequence).await;
                let charging_off_confirmed = self.stop_charging().await;
                const DETAIL: &str = "Emergency stop: the arm was stopped where it was.";
                let plug_may_be_in = matches!(
                    ctx.state,
                    SessionState::PluggingIn | SessionState::Charging | SessionState::PluggingOut
                );
                if plug_may_be_in {
                    self.lock(&ctx.id).await;
                }
                self.finish(ctx, Ending::Aborted, "emergency_stop", DETAIL)
                    .await;
                let _ = reply.send(Ok(EstopOutcome {
                    aborted_session: Some(ctx.id),
                    robot_stop_confirmed,
                    charging_off_confirmed,
                }));
                Err(End::Estopped)
            }
            Interrupt::Shutdown(reply) => {
                if let Some(rig) = &self.rig {
                    ctx.sequence = ctx.sequence.wrapping_add(1);
                    let _ = rig
                        .rtde
                        .send_stop(ctx.sequence, LoopOptions::default().stop_decel_m_s2)
                        .await;
                }
                self.stop_charging().await;
                Err(End::Shutdown(reply))
            }
        }
    }

    /// The controller configuration of the next session: the active parameter set (or
    /// the paper's parameters in the improved mode), under the station's limits.
    async fn controller_config(&self) -> Result<ControllerConfig, End> {
        let mut config = match self.store.active_parameter_set().await {
            Ok(Some(set)) => set.config,
            Ok(None) => ControllerConfig::paper(Mode::Improved),
            Err(error) => {
                return Err(End::failed(Failure::Store {
                    what: "The parameter set could not be read",
                    error,
                }));
            }
        };
        let l = &self.config.limits;
        let limit = |name, ours: Positive, station: f64| {
            Positive::new(name, ours.get().min(station))
                .map_err(|e| End::failed(Failure::BadConfiguration(e)))
        };
        config.limits.max_force_n = limit("max_force_n", config.limits.max_force_n, l.max_force_n)?;
        config.limits.max_torque_nm = limit(
            "max_torque_nm",
            config.limits.max_torque_nm,
            l.max_torque_nm,
        )?;
        Ok(config)
    }

    /// The control loops of session `session` over `estimate`, their telemetry clock
    /// starting at `t0_s` (controller time).
    fn phases<'a>(
        &'a self,
        rig: &'a Rig,
        estimate: Pose<Base, Socket>,
        t0_s: f64,
        session: SessionId,
    ) -> PhaseLoop<'a> {
        PhaseLoop {
            rtde: &rig.rtde,
            ft: &rig.ft,
            geometry: StationGeometry {
                estimated_socket: estimate,
                // The charger's mounting on the sensor: the station's hardware design,
                // which the simulator builds too.
                charger_from_sensor: sensor_from_charger().inverse(),
            },
            options: LoopOptions::default(),
            metrics: Some((&self.metrics, &self.label)),
            stamp: SampleStamp {
                phase: SessionState::Preparing,
                t0_s,
            },
            truth: self.sim.as_deref().map(KnownTruth),
            session: Some(session),
        }
    }

    /// One control cycle to the store (never waits) and the live stream.
    fn publish(&self, session_id: SessionId, sample: &TelemetrySample) {
        let sample = *sample;
        self.telemetry
            .try_send(SessionSample { session_id, sample });
        let _ = self
            .live
            .send(LiveMessage::Sample(LiveSample { session_id, sample }));
        if let Some(recorder) = &self.metrics.recorder {
            recorder.record_publish(PublishRecord {
                session_id,
                t_s: sample.t_s,
                published_at: Instant::now(),
            });
        }
    }

    /// Before each motion: the control script loops, or is uploaded again
    /// (`Ur::ensure_control_script`; a program can end between stages — a dashboard
    /// `stop`, the RTDE watchdog after a stall of this process). `lock`: the plug may be
    /// in the car if this fails.
    async fn script_running(&self, rig: &Rig, lock: bool) -> Result<(), End> {
        rig.ur
            .ensure_control_script(&rig.rtde, DEVICE_BOUND)
            .await
            .map(|_| ())
            .map_err(|error| {
                let failure = Failure::Robot {
                    step: "Starting the control script",
                    error: failure::RobotStepError::Script(error),
                };
                End::failed_with(failure, lock)
            })
    }
}

/// `race(.., ends_on_stop: false, ..)` never returns `None` (only `Interrupt::Stopped`
/// does, which it never produces); should it ever, the session fails rather than panics.
fn never_stopped() -> End {
    End::failed(Failure::Internal(
        "A stage ended on a stop it should have ignored.",
    ))
}

/// A plug-in attempt that failed and is to be retried: why, and how the retry turns.
struct FailedAttempt<'a> {
    error: &'a PhaseError,
    turn: RetryTurn,
}

/// Whether a failed plug-in may be retried: a fault of the controller's own limits (its
/// time budget, no progress, a turn away from the socket, a force or torque component),
/// or a moment the station's host was busy for longer than the loop rides through
/// (`super::plug::RIDE_THROUGH`) — a control step that came too late, a sensor stream
/// that went stale — after which the arm, stopped, still answers. The retry first waits for the sensor to
/// speak again (as zeroing does), so a sensor that stays silent still fails the session
/// and locks the station. A lost link, a robot stop or an input that makes no sense (a
/// step that is not positive, a reading that is not finite) is not retried.
fn retryable(error: &PhaseError) -> bool {
    use crate::control::plug::ControlFault as F;
    match error {
        PhaseError::Control(
            F::PhaseTimeout { .. }
            | F::NoProgress { .. }
            | F::TurnedAway { .. }
            | F::ForceLimit { .. }
            | F::TorqueLimit { .. },
        )
        | PhaseError::Ft(FtError::Device(DeviceFault::Stale { .. })) => true,
        PhaseError::Control(F::BadStep { dt_s, max_dt_s }) => dt_s > max_dt_s,
        _ => false,
    }
}

/// A phase's fault as a session's end; `lock`: the plug may be in the car.
fn fault(error: PhaseError, lock: bool) -> End {
    End::failed_with(Failure::Phase(error), lock)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::plug::ControlFault;

    #[test]
    fn a_late_step_or_a_stale_spell_is_retried_and_a_step_that_makes_no_sense_is_not() {
        let step = |dt_s| {
            PhaseError::Control(ControlFault::BadStep {
                dt_s,
                max_dt_s: 0.05,
            })
        };
        assert!(retryable(&step(0.072)));
        assert!(!retryable(&step(0.0)));
        assert!(!retryable(&step(-0.008)));
        let no_progress = PhaseError::Control(ControlFault::NoProgress {
            depth_mm: 20.0,
            window_s: 1.5,
            min_progress_mm: 0.5,
        });
        assert!(retryable(&no_progress));
        let not_finite = PhaseError::Control(ControlFault::NonFiniteInput {
            field: "Fx",
            value: f64::NAN,
        });
        assert!(!retryable(&not_finite));
        assert!(!retryable(&PhaseError::RobotStopped(
            "protective stop".into()
        )));
        let stale = PhaseError::Ft(FtError::Device(DeviceFault::Stale {
            since_last_frame: Duration::from_millis(61),
            stale_after: Duration::from_millis(30),
        }));
        assert!(retryable(&stale));
        assert!(!retryable(&PhaseError::Ft(FtError::Device(
            DeviceFault::WrongFirmware {
                found: "XYZ".into()
            }
        ))));
    }
}
