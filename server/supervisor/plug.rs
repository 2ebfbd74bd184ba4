//! One plug-in or plug-out phase over the real drivers: the control loop at the robot's
//! rate.
//!
//! The loop is clocked by the robot: every RTDE state package (125 Hz CB3, 500 Hz
//! e-Series) is one control cycle, and `dt` is the difference of the controller's own
//! timestamps, so a late package is a longer step, not a wrong one. Each cycle it reads
//! the newest FT reading (held with the FT driver's staleness bound: at 100 Hz a reading
//! serves several cycles of a 500 Hz loop), moves the zeroed wrench from the sensor frame
//! to the charger frame, measures the depth (the TCP against the camera's estimate of the
//! socket, along its axis), steps [`PlugController`], rotates the charger-frame twist into
//! the base frame with the TCP's orientation and writes it to the control script with the
//! next sequence number. It never awaits anything but the next robot state and the
//! register write.
//!
//! Safety first: every fault — a stale FT stream, a lost RTDE link, a protective stop, a
//! force or torque over the limit, a phase over its time budget — first asks the script
//! to stop (best effort: with the link gone the script's own watchdog stops the arm) and
//! only then returns the error. A moment the host or the link fell behind — a robot
//! state later than the controller's step bound, a sensor stream found stale — is not
//! yet a fault: the loop stops the arm, and goes on from rest once both speak again
//! ([`RIDE_THROUGH`]).

use nalgebra::Vector3;
use thiserror::Error;

use crate::control::motion::{MoveLimits, YieldLimits, servo_step};
use crate::control::plug::{
    ControlFault, ControlInput, ControllerConfig, Phase, PhaseStatus, PlugController,
};
use crate::drivers::ft::{DeviceFault, FtError, FtHandle, FtReading};
use crate::drivers::ur::rtde::client::{RtdeError, RtdeHandle};
use crate::drivers::ur::rtde::state::RobotState;
use crate::drivers::ur::{tcp_pose_from_rtde, twist_charger_to_base};
use crate::frames::angles_rad;
use crate::frames::{Base, Charger, Pose, Sensor, Socket, Twist, Wrench};
use crate::stats::plateau_median;
use crate::store::{SessionId, SessionState, TelemetrySample};
use crate::supervisor::metrics::{CycleRecord, CycleRecorder, LoopMetrics, StationLabel};
use crate::supervisor::simulated::SimulatedBay;

/// How long a stale FT reading may be waited for before the loop stops the arm for it
/// ([`RIDE_THROUGH`]): one frame at 100 Hz (`FtHandle::latest_within`). Meanwhile the arm
/// goes on at its last command, which the control script holds for at most its stale
/// count: at the 50 mm/s speed limit 10 ms is 0.5 mm, on top of the driver's own 30 ms
/// bound.
pub const FT_GRACE: std::time::Duration = std::time::Duration::from_millis(10);

/// The longest moment the loop rides through rather than fails on: a robot state that
/// comes this much later than the one before, or a sensor stream stale for this long once
/// the arm has been stopped for it. Such a moment is the host (or the link) falling
/// behind, not the robot or the sensor failing: the arm was stopped — by the control
/// script's stale count, or by the loop's own stop — and the phase goes on from rest,
/// once both speak again. Longer, or more often than [`MAX_RIDE_THROUGHS`], and the phase
/// fails on it.
pub const RIDE_THROUGH: std::time::Duration = std::time::Duration::from_millis(250);

/// How many moments [`RIDE_THROUGH`] one phase may take: a host that keeps falling behind
/// cannot run the loop.
pub const MAX_RIDE_THROUGHS: u32 = 5;

/// What the station knows about where things are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StationGeometry {
    /// The camera's estimate of the socket (the true socket differs by its errors).
    pub estimated_socket: Pose<Base, Socket>,
    /// Where the FT sensor sits relative to the plug face (a fixed calibration).
    pub charger_from_sensor: Pose<Charger, Sensor>,
}

impl StationGeometry {
    /// The measured depth: the TCP (the plug face) against the estimated mouth, along the
    /// estimated socket axis (m; positive inside).
    #[must_use]
    pub fn depth_m(&self, tcp_base: &Pose<Base, Charger>) -> f64 {
        let est = self.estimated_socket.isometry();
        let tcp = tcp_base.isometry().translation.vector;
        (tcp - est.translation.vector).dot(&(est.rotation * Vector3::z()))
    }

    /// θx, θy and yaw of the charger against the estimated socket (rad).
    #[must_use]
    pub fn angles_rad(&self, tcp_base: &Pose<Base, Charger>) -> [f64; 3] {
        let (x, y, yaw) = angles_rad(&self.estimated_socket.inverse().then(tcp_base));
        [x, y, yaw]
    }
}

/// How commands are sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopOptions {
    /// The acceleration passed with each `speedl` (m/s²): above the controller's own
    /// limits, so the robot follows the controller's ramps rather than adding its own.
    pub speedl_accel_m_s2: f64,
    /// The deceleration of a stop (m/s²).
    pub stop_decel_m_s2: f64,
}

impl Default for LoopOptions {
    /// 4 m/s² for both (as `sim run`).
    fn default() -> Self {
        Self {
            speedl_accel_m_s2: 4.0,
            stop_decel_m_s2: 4.0,
        }
    }
}

/// What each cycle's [`TelemetrySample`] is stamped with: the session state it is taken
/// in, and the controller time the session's telemetry clock starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleStamp {
    /// The session state.
    pub phase: SessionState,
    /// The controller time (s) that is `t_s` = 0: the session's first motion.
    pub t0_s: f64,
}

/// A phase that ended as the controller decided.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseSummary {
    /// From the first to the last cycle, on the controller's clock (s).
    pub duration_s: f64,
    /// The largest |F| seen (N).
    pub peak_force_n: f64,
    /// Median F_z over the steady part (the same definition as `sim run`'s).
    pub fz_plateau_n: Option<f64>,
    /// The measured depth at the end (m).
    pub depth_m: f64,
    /// Control cycles run.
    pub cycles: u64,
}

/// Why a phase stopped the arm early.
#[derive(Debug, Clone, Error)]
pub enum PhaseError {
    /// The FT stream is stale or its driver stopped.
    #[error("force/torque sensor: {0}")]
    Ft(#[from] FtError),
    /// The RTDE link failed or refused a command.
    #[error("robot link: {0}")]
    Rtde(#[from] RtdeError),
    /// The controller faulted (a limit, the time budget, bad input).
    #[error("controller: {0}")]
    Control(#[from] ControlFault),
    /// The robot stopped or cannot execute motion (protective stop, no program, …).
    #[error("robot stopped: {0}")]
    RobotStopped(String),
    /// The robot reported a TCP pose that is not a pose (non-finite values).
    #[error("the robot reported a TCP pose that is not finite: {0:?}")]
    BadPose([f64; 6]),
    /// A free-space move met a force: something is in the way.
    #[error("the arm met {force_n:.1} N on a free-space move (limit {limit_n:.1} N)")]
    Collision {
        /// The largest force component measured (N).
        force_n: f64,
        /// The limit (N).
        limit_n: f64,
    },
    /// Giving way to a load did not bring it down in its time budget.
    #[error(
        "the arm still held {force_n:.1} N after giving way for {timeout_s} s \
         (relieved at {relieved_n:.1} N)"
    )]
    StillLoaded {
        /// The largest force component at the end (N).
        force_n: f64,
        /// What would have been relieved (N).
        relieved_n: f64,
        /// The budget (s).
        timeout_s: f64,
    },
    /// A free-space move did not arrive in its time budget.
    #[error("the move did not arrive within {timeout_s} s ({remaining_mm:.1} mm to go)")]
    MoveTimeout {
        /// The budget (s).
        timeout_s: f64,
        /// What was left (mm).
        remaining_mm: f64,
    },
}

impl PhaseError {
    /// A stable machine-readable reason, for a session's failure.
    #[must_use]
    pub const fn reason(&self) -> &'static str {
        use crate::control::plug::ControlFault as F;
        match self {
            Self::Ft(_) => "ft_fault",
            Self::Rtde(_) => "robot_link_lost",
            Self::Control(F::ForceLimit { .. }) => "force_limit",
            Self::Control(F::TorqueLimit { .. }) => "torque_limit",
            Self::Control(F::PhaseTimeout { .. }) => "phase_timeout",
            Self::Control(F::NoProgress { .. }) => "no_progress",
            Self::Control(F::TurnedAway { .. }) => "turned_away",
            Self::Control(_) => "controller_fault",
            Self::RobotStopped(_) => "robot_stopped",
            Self::BadPose(_) => "bad_robot_state",
            Self::Collision { .. } => "collision",
            Self::MoveTimeout { .. } => "move_timeout",
            Self::StillLoaded { .. } => "still_loaded",
        }
    }
}

/// The TCP pose of a robot state, or the error naming the values.
fn tcp_pose(state: &RobotState) -> Result<Pose<Base, Charger>, PhaseError> {
    tcp_pose_from_rtde(&state.tcp_pose_base).ok_or(PhaseError::BadPose(state.tcp_pose_base))
}

/// Why the robot cannot move, if it cannot.
fn why_stopped(state: &RobotState) -> Option<String> {
    if state.is_protective_stopped() {
        Some("protective stop".to_owned())
    } else if state.is_emergency_stopped() {
        Some("emergency stop".to_owned())
    } else if !state.can_move() {
        Some(format!(
            "not able to move (robot mode {}, safety mode {}, program running: {})",
            state.robot_mode_raw,
            state.safety_mode_raw,
            state.is_program_running()
        ))
    } else {
        None
    }
}

/// The drivers and the station's constants a phase runs with.
#[derive(Debug, Clone, Copy)]
pub struct PhaseLoop<'a> {
    /// The robot.
    pub rtde: &'a RtdeHandle,
    /// The sensor.
    pub ft: &'a FtHandle,
    /// Where things are.
    pub geometry: StationGeometry,
    /// How commands are sent.
    pub options: LoopOptions,
    /// Where to count cycles, their duration and missed ones (the station's label).
    pub metrics: Option<(&'a LoopMetrics, &'a StationLabel)>,
    /// What the cycles' telemetry samples are stamped with.
    pub stamp: SampleStamp,
    /// Where the plug really is, if the station knows it (a simulated one): each sample
    /// then carries the true angle error beside the one against the estimate.
    pub truth: Option<KnownTruth<'a>>,
    /// The session whose motion this is, for the loop's log lines.
    pub session: Option<SessionId>,
}

/// A simulated bay's physics, read for the charger's true pose in the true socket.
#[derive(Clone, Copy)]
pub struct KnownTruth<'a>(pub &'a dyn SimulatedBay);

impl std::fmt::Debug for KnownTruth<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("KnownTruth(the simulated bay)")
    }
}

impl KnownTruth<'_> {
    /// θx, θy and yaw of the robot's TCP against the true socket (rad).
    fn angles_rad(self) -> [f64; 3] {
        let (x, y, yaw) = angles_rad(&self.0.socket_from_tcp());
        [x, y, yaw]
    }
}

impl PhaseLoop<'_> {
    /// The same loop, its samples taken in `phase`.
    #[must_use]
    pub fn at(self, phase: SessionState) -> Self {
        Self {
            stamp: SampleStamp {
                phase,
                ..self.stamp
            },
            ..self
        }
    }

    /// One cycle's sample: the zeroed wrench in the charger frame, the measured depth and
    /// angles, the commanded charger-frame twist.
    fn sample(
        &self,
        controller_time_s: f64,
        wrench_c: &Wrench<Charger>,
        depth_m: f64,
        tcp: &Pose<Base, Charger>,
        twist_c: &Twist<Charger>,
    ) -> TelemetrySample {
        let (f, t) = (wrench_c.force_n, wrench_c.torque_nm);
        let [theta_x_rad, theta_y_rad, yaw_rad] = self.geometry.angles_rad(tcp);
        let [true_theta_x_rad, true_theta_y_rad, true_yaw_rad] =
            self.truth.map_or([f64::NAN; 3], KnownTruth::angles_rad);
        let (v, w) = (twist_c.linear_m_s, twist_c.angular_rad_s);
        TelemetrySample {
            t_s: controller_time_s - self.stamp.t0_s,
            phase: self.stamp.phase,
            force_n: [f.x, f.y, f.z],
            torque_nm: [t.x, t.y, t.z],
            theta_x_rad,
            theta_y_rad,
            yaw_rad,
            true_theta_x_rad,
            true_theta_y_rad,
            true_yaw_rad,
            depth_m,
            twist_linear_m_s: [v.x, v.y, v.z],
            twist_angular_rad_s: [w.x, w.y, w.z],
        }
    }
}

/// What one cycle's step decides.
enum Step<T> {
    /// Send this base-frame twist.
    Move(Twist<Base>),
    /// Stop the arm and return this.
    Done(T),
}

/// What a cycle's step is given.
struct Cycle<'s> {
    state: &'s RobotState,
    reading: FtReading,
    tcp: Pose<Base, Charger>,
    dt_s: f64,
    elapsed_s: f64,
    /// The loop stopped the arm before this cycle, riding through a late state or a
    /// stale sensor ([`RIDE_THROUGH`]): the arm starts from rest.
    from_rest: bool,
}

impl PhaseLoop<'_> {
    /// Runs one phase until the controller is done, or until a fault — in which case the
    /// arm has been asked to stop before this returns. `sequence` is the control script's
    /// command counter, carried across phases; `on_cycle` sees every cycle (it must not
    /// block).
    ///
    /// # Errors
    /// [`PhaseError`]: what stopped the phase.
    pub async fn run(
        &self,
        config: ControllerConfig,
        phase: Phase,
        sequence: &mut i32,
        mut on_cycle: impl FnMut(&TelemetrySample),
    ) -> Result<PhaseSummary, PhaseError> {
        let geometry = self.geometry;
        let first = self.rtde.latest();
        let mut ctl = PlugController::new(config, phase, geometry.depth_m(&tcp_pose(&first)?))?;
        let mut fz = Vec::new();
        let mut peak_force_n = 0.0_f64;
        let mut cycles = 0;
        let max_step_s = config.limits.max_dt_s.get();
        self.cycles(sequence, Some(max_step_s), |c: Cycle<'_>| {
            if c.from_rest {
                ctl.halted();
            }
            let wrench_c = geometry
                .charger_from_sensor
                .transform_wrench(&c.reading.zeroed);
            let depth_m = geometry.depth_m(&c.tcp);
            if phase.is_own_reaction(wrench_c.force_n.z) {
                fz.push(wrench_c.force_n.z);
            }
            peak_force_n = peak_force_n.max(wrench_c.force_n.norm());
            let out = ctl.step(&ControlInput { wrench_c, depth_m }, c.dt_s)?;
            cycles += 1;
            on_cycle(&self.sample(
                c.state.controller_time_s,
                &wrench_c,
                depth_m,
                &c.tcp,
                &out.twist_c,
            ));
            Ok(if out.status == PhaseStatus::Done {
                Step::Done(PhaseSummary {
                    duration_s: c.elapsed_s,
                    peak_force_n,
                    fz_plateau_n: plateau_median(&fz),
                    depth_m,
                    cycles,
                })
            } else {
                Step::Move(twist_charger_to_base(&out.twist_c, &c.tcp))
            })
        })
        .await
    }

    /// Where the TCP is now, by the newest robot state.
    ///
    /// # Errors
    /// [`PhaseError`] if that state carries no valid TCP pose.
    pub fn tcp_now(&self) -> Result<Pose<Base, Charger>, PhaseError> {
        tcp_pose(&self.rtde.latest())
    }

    /// Moves the charger in free air to `target` (approach, retract), watching the force:
    /// any component of the zeroed force above `max_force_n` is a collision.
    /// `on_cycle` sees every cycle, with the commanded twist in the charger frame.
    ///
    /// # Errors
    /// [`PhaseError`]: what stopped the move (the arm has been asked to stop).
    pub async fn move_to(
        &self,
        target: &Pose<Base, Charger>,
        limits: &MoveLimits,
        timeout_s: f64,
        max_force_n: f64,
        sequence: &mut i32,
        mut on_cycle: impl FnMut(&TelemetrySample),
    ) -> Result<(), PhaseError> {
        let geometry = self.geometry;
        self.cycles(sequence, None, |c: Cycle<'_>| {
            let wrench_c = geometry
                .charger_from_sensor
                .transform_wrench(&c.reading.zeroed);
            let force_n = wrench_c.force_n.abs().max();
            if force_n > max_force_n {
                return Err(PhaseError::Collision {
                    force_n,
                    limit_n: max_force_n,
                });
            }
            let step = servo_step(&c.tcp, target, limits);
            if !step.arrived && c.elapsed_s > timeout_s {
                return Err(PhaseError::MoveTimeout {
                    timeout_s,
                    remaining_mm: step.distance_m * 1e3,
                });
            }
            let twist_c = c.tcp.inverse().rotate_twist(&step.twist_b);
            let depth_m = geometry.depth_m(&c.tcp);
            on_cycle(&self.sample(
                c.state.controller_time_s,
                &wrench_c,
                depth_m,
                &c.tcp,
                &twist_c,
            ));
            Ok(if step.arrived {
                Step::Done(())
            } else {
                Step::Move(step.twist_b)
            })
        })
        .await
    }

    /// Gives way to the load the charger meets until it is relieved ([`YieldLimits`]):
    /// for a start from a stop that left the arm holding a stuck plug. Returns at once
    /// when the load is already within the relieved level. A load that grows 10 N past
    /// the larger of where it started and `max_force_n` is a [`PhaseError::Collision`]
    /// (yielding made it worse: something else holds the charger); one still over the
    /// relieved level after `timeout_s` is [`PhaseError::StillLoaded`].
    ///
    /// # Errors
    /// [`PhaseError`]: what stopped it (the arm has been asked to stop).
    pub async fn give_way(
        &self,
        limits: &YieldLimits,
        max_force_n: f64,
        timeout_s: f64,
        sequence: &mut i32,
        mut on_cycle: impl FnMut(&TelemetrySample),
    ) -> Result<(), PhaseError> {
        let geometry = self.geometry;
        let mut ceiling_n: Option<f64> = None;
        self.cycles(sequence, None, |c: Cycle<'_>| {
            let wrench_c = geometry
                .charger_from_sensor
                .transform_wrench(&c.reading.zeroed);
            let force_n = wrench_c.force_n.abs().max();
            let ceiling = *ceiling_n.get_or_insert(force_n.max(max_force_n) + 10.0);
            if force_n > ceiling {
                return Err(PhaseError::Collision {
                    force_n,
                    limit_n: ceiling,
                });
            }
            if limits.relieved(&wrench_c) {
                return Ok(Step::Done(()));
            }
            if c.elapsed_s > timeout_s {
                return Err(PhaseError::StillLoaded {
                    force_n,
                    relieved_n: limits.relieved_n,
                    timeout_s,
                });
            }
            let twist_c = limits.step(&wrench_c);
            on_cycle(&self.sample(
                c.state.controller_time_s,
                &wrench_c,
                geometry.depth_m(&c.tcp),
                &c.tcp,
                &twist_c,
            ));
            Ok(Step::Move(twist_charger_to_base(&twist_c, &c.tcp)))
        })
        .await
    }

    /// The loop they share: one step per new robot state, stop first on any error.
    /// `max_step_s` is the step's own bound, if it has one (the controller's): a state
    /// later than that, up to [`RIDE_THROUGH`], is ridden through.
    async fn cycles<T>(
        &self,
        sequence: &mut i32,
        max_step_s: Option<f64>,
        step: impl FnMut(Cycle<'_>) -> Result<Step<T>, PhaseError>,
    ) -> Result<T, PhaseError> {
        let result = self.cycle_loop(sequence, max_step_s, step).await;
        if result.is_err() {
            // Stop first, explain second. A dead link cannot carry this; the script's
            // watchdog then stops the arm within its own bound.
            *sequence = sequence.wrapping_add(1);
            let _ = self
                .rtde
                .send_stop(*sequence, self.options.stop_decel_m_s2)
                .await;
        }
        result
    }

    async fn cycle_loop<T>(
        &self,
        sequence: &mut i32,
        max_step_s: Option<f64>,
        mut step: impl FnMut(Cycle<'_>) -> Result<Step<T>, PhaseError>,
    ) -> Result<T, PhaseError> {
        let (rtde, ft, options) = (self.rtde, self.ft, &self.options);
        let mut states = rtde.state();
        let first = states.borrow_and_update().clone();
        if let Some(why) = why_stopped(&first) {
            return Err(PhaseError::RobotStopped(why));
        }
        let period_s = 1.0 / rtde.info().frequency_hz;
        let t0 = first.controller_time_s;
        let mut last_t = t0;
        let recorder = self.metrics.and_then(|(m, _)| m.recorder.as_ref());
        let run = recorder.map_or(0, CycleRecorder::begin_run);
        let mut ridden = 0_u32;
        let mut from_rest = false;
        loop {
            if states.changed().await.is_err() {
                return Err(rtde.fault().map_or_else(
                    || PhaseError::RobotStopped("the RTDE link closed".to_owned()),
                    PhaseError::Rtde,
                ));
            }
            let arrived = tokio::time::Instant::now();
            let state = states.borrow_and_update().clone();
            // Read with the state: the driver counts a package's gap before publishing it.
            let link_missed_total = recorder.map_or(0, |_| rtde.stats().missed);
            if let Some(why) = why_stopped(&state) {
                return Err(PhaseError::RobotStopped(why));
            }
            let dt_s = state.controller_time_s - last_t;
            if dt_s <= 0.0 {
                continue; // a repeated package: nothing new to act on
            }
            last_t = state.controller_time_s;
            let late = max_step_s.is_some_and(|max| dt_s > max)
                && dt_s <= RIDE_THROUGH.as_secs_f64()
                && ridden < MAX_RIDE_THROUGHS;
            if late {
                // The arm has gone on at the last command for at most the script's stale
                // count, then stopped: a step this long is past the controller's bound.
                // Stop, and step from the next state, from rest.
                ridden += 1;
                from_rest = true;
                self.ride_through(
                    sequence,
                    &format!("a {:.0} ms gap in the robot's states", dt_s * 1e3),
                )
                .await?;
                continue;
            }
            let reading = match ft.latest_within(FT_GRACE).await {
                Err(FtError::Device(stale @ DeviceFault::Stale { .. }))
                    if ridden < MAX_RIDE_THROUGHS =>
                {
                    // The arm goes on at the last command meanwhile: stop it first, then
                    // wait for the sensor; the state in hand is old by then.
                    ridden += 1;
                    from_rest = true;
                    self.ride_through(sequence, &format!("the sensor: {stale}"))
                        .await?;
                    ft.latest_within(RIDE_THROUGH).await?;
                    last_t = states.borrow_and_update().controller_time_s;
                    continue;
                }
                other => other?,
            };
            let tcp = tcp_pose(&state)?;
            let cycle = Cycle {
                state: &state,
                reading,
                tcp,
                dt_s,
                elapsed_s: state.controller_time_s - t0,
                from_rest: std::mem::take(&mut from_rest),
            };
            *sequence = sequence.wrapping_add(1);
            match step(cycle)? {
                Step::Done(value) => {
                    rtde.send_stop(*sequence, options.stop_decel_m_s2).await?;
                    return Ok(value);
                }
                Step::Move(twist_b) => {
                    rtde.send_speed(*sequence, &twist_b, options.speedl_accel_m_s2)
                        .await?;
                }
            }
            if let Some((metrics, label)) = self.metrics {
                let written = tokio::time::Instant::now();
                metrics
                    .cycle_seconds
                    .get_or_create(label)
                    .observe((written - arrived).as_secs_f64());
                metrics.cycles.get_or_create(label).inc();
                // A gap of more than 1.5 periods on the controller's clock: packages the
                // loop never saw (the watch keeps only the newest).
                let missed = (dt_s / period_s - 0.5).floor();
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                let missed = if missed >= 1.0 { missed as u64 } else { 0 };
                if missed > 0 {
                    metrics.missed_cycles.get_or_create(label).inc_by(missed);
                }
                if let Some(recorder) = recorder {
                    recorder.record_cycle(CycleRecord {
                        run,
                        received_at: state.received_at,
                        woke_at: arrived,
                        written_at: written,
                        controller_dt_s: dt_s,
                        missed,
                        link_missed_total,
                    });
                }
            }
        }
    }

    /// Stops the arm for a moment the loop rides through ([`RIDE_THROUGH`]), counts it
    /// and says so.
    async fn ride_through(&self, sequence: &mut i32, what: &str) -> Result<(), PhaseError> {
        *sequence = sequence.wrapping_add(1);
        self.rtde
            .send_stop(*sequence, self.options.stop_decel_m_s2)
            .await?;
        if let Some((metrics, label)) = self.metrics {
            metrics.ridden_through.get_or_create(label).inc();
        }
        let session = self.session.map(|id| id.to_string()).unwrap_or_default();
        tracing::warn!(
            session = %session,
            "{}: the arm stopped for {what}; going on from rest once the robot and the \
             sensor speak again",
            self.stamp.phase
        );
        Ok(())
    }
}
