//! One simulated charge: zeroing in free air, plug-in, a charging dwell, plug-out —
//! the real control core in the loop at the robot's rate, reading only what a station
//! could read (the zeroed FT samples, the robot's measured TCP pose relative to the
//! camera's *estimate* of the socket), judged against the physical truth.

use nalgebra::Vector3;
use serde::Serialize;
use std::collections::VecDeque;

use crate::bay::{Scenario, estimated_socket, start_pose, true_socket};
use crate::control::motion::{MoveLimits, RetryTurn, back_off_pose, retry_pose, servo_step};
use crate::control::{
    ControlFault, ControlInput, ControllerConfig, Mode, Phase, PhaseStatus, PlugController,
};
use crate::frames::{Base, Charger, Pose, Socket, Twist, Wrench, angles_rad};
use crate::sim::evse::PinsMade;
use crate::sim::ft::{FtSample, Zeroing};
use crate::sim::world::{Truth, World, WorldConfig, WorldError};
use crate::stats::plateau_median;

pub use crate::devices::FT_FRAME_TIME_S;

/// How a run is carried out.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// The controller.
    pub controller: ControllerConfig,
    /// The physics.
    pub world: WorldConfig,
    /// Charging time between the phases (s).
    pub dwell_s: f64,
    /// Distance of the plug face in front of the (estimated) mouth at the start (m).
    pub standoff_m: f64,
    /// Free-air time used to zero the sensor before plugging in (s).
    pub zeroing_s: f64,
    /// The FT stream counts as lost after this long without a sample (s).
    pub ft_stale_s: f64,
    /// A sample reaches the host this long after its instant (s). 0 by default (an ideal
    /// link); a 16-byte frame at 19200 baud, 8N1, takes [`FT_FRAME_TIME_S`] = 8.3 ms on a
    /// real serial line, and the simulator shows both modes sensitive to it (module docs
    /// of [`crate::evaluation`]).
    pub ft_latency_s: f64,
    /// Acceleration passed with each `speedl` (m/s², rad/s²): above the controller's own
    /// limits, so the robot follows the controller's ramps rather than adding its own.
    pub speedl_accel: f64,
    /// Plug-in succeeded only if the plug is truly within this of full depth (m).
    pub seated_tolerance_m: f64,
    /// After a failed plug-in, back off and try again this many times (improved mode's
    /// bounded retry; 0 in the paper's modes, which the paper ran once).
    pub plug_in_retries: u32,
}

impl RunConfig {
    /// The paper's controller in `mode` on the default station.
    #[must_use]
    pub fn new(mode: Mode) -> Self {
        Self {
            controller: ControllerConfig::paper(mode),
            world: WorldConfig::default(),
            dwell_s: 0.5,
            standoff_m: 0.008,
            zeroing_s: 0.2,
            ft_stale_s: 0.03,
            ft_latency_s: 0.0,
            speedl_accel: 4.0,
            seated_tolerance_m: 0.001,
            plug_in_retries: if mode == Mode::Improved { 4 } else { 0 },
        }
    }
}

/// Why a run failed (machine-readable, stable).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// A force component over the controller's limit.
    ForceLimit,
    /// A torque component over the controller's limit.
    TorqueLimit,
    /// A phase did not finish in its time budget (a jam, a stall).
    PhaseTimeout,
    /// Improved mode: plug-in stopped going deeper short of full depth (a wedge).
    NoProgress,
    /// Improved mode: plug-in turned the plug further than the camera can be off by.
    TurnedAway,
    /// The robot's own protective stop.
    ProtectiveStop,
    /// The controller thought the plug was in, but it is not seated.
    NotSeated,
    /// The controller thought the plug was out, but it is still in contact.
    NotClear,
    /// No FT sample for longer than the staleness bound.
    FtStale,
    /// The robot refused a command.
    RobotRefused,
    /// The controller rejected an input (non-finite, stalled loop).
    InvalidInput,
}

impl FailureReason {
    fn from_fault(f: &ControlFault) -> Self {
        match f {
            ControlFault::ForceLimit { .. } => Self::ForceLimit,
            ControlFault::TorqueLimit { .. } => Self::TorqueLimit,
            ControlFault::PhaseTimeout { .. } => Self::PhaseTimeout,
            ControlFault::NoProgress { .. } => Self::NoProgress,
            ControlFault::TurnedAway { .. } => Self::TurnedAway,
            ControlFault::NonFiniteInput { .. } | ControlFault::BadStep { .. } => {
                Self::InvalidInput
            }
        }
    }

    /// The reason as its JSON string.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::ForceLimit => "force_limit",
            Self::TorqueLimit => "torque_limit",
            Self::PhaseTimeout => "phase_timeout",
            Self::NoProgress => "no_progress",
            Self::TurnedAway => "turned_away",
            Self::ProtectiveStop => "protective_stop",
            Self::NotSeated => "not_seated",
            Self::NotClear => "not_clear",
            Self::FtStale => "ft_stale",
            Self::RobotRefused => "robot_refused",
            Self::InvalidInput => "invalid_input",
        }
    }
}

/// Angles of the charger relative to the socket (deg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AnglesDeg {
    /// θx: `z_c` against `z_s` projected on the `z_s–y_s` plane.
    pub x: f64,
    /// θy: projected on the `z_s–x_s` plane.
    pub y: f64,
}

/// The measures of one phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PhaseReport {
    /// The phase ended as it should, judged on the truth.
    pub success: bool,
    /// From the first control cycle of the phase to its end (s), retries included.
    pub duration_s: f64,
    /// Plug-in only: θx, θy of the robot's TCP relative to the true socket at the end (of
    /// a faulted phase too: where the fault left it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_angle_error_deg: Option<AnglesDeg>,
    /// Median of the measured `F_z` over the steady part of the phase: of the samples with
    /// the phase's own sign (`Phase::is_own_reaction`), from the first to the last where
    /// `|F_z|` reaches half its 95th percentile (`stats::plateau_median`, the
    /// same definition as for human data) (N).
    pub fz_plateau_n: Option<f64>,
    /// Largest measured |F| (force norm, zeroed, charger frame) (N).
    pub peak_force_n: f64,
    /// Plug-in only: the plug face's true depth in the socket at the end, faulted or not
    /// (mm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth_mm: Option<f64>,
    /// Plug-in only: from the first physical contact with the socket (of the first
    /// attempt, when plug-in was retried) to the end of the phase (s).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contact_to_end_s: Option<f64>,
    /// Plug-in only: from the first physical contact with the socket (of the first
    /// attempt, when plug-in was retried) to the first instant the plug is truly seated —
    /// within the seated tolerance of full depth, all seven pins in their sleeves (s). The
    /// phase goes on from there until the tilt has settled.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contact_to_seated_s: Option<f64>,
    /// How many times the phase was tried (more than 1 after a back-off and retry).
    pub attempts: u32,
}

/// The outcome of a run (`teslacharge sim run --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunResult {
    /// Both phases succeeded.
    pub success: bool,
    /// Plug-in.
    pub plug_in: PhaseReport,
    /// Plug-out (absent when plug-in failed).
    pub plug_out: Option<PhaseReport>,
    /// Why it failed.
    pub failure: Option<FailureReason>,
    /// A sentence about the failure.
    pub failure_detail: Option<String>,
    /// Simulated time in all (s).
    pub sim_time_s: f64,
    /// The scenario that was run.
    pub scenario: Scenario,
    /// The controller mode.
    pub mode: Mode,
}

/// Which part of the run a trace row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TracePhase {
    /// Plugging in.
    PlugIn,
    /// Charging.
    Dwell,
    /// Plugging out.
    PlugOut,
}

impl TracePhase {
    /// The CSV name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::PlugIn => "plug_in",
            Self::Dwell => "dwell",
            Self::PlugOut => "plug_out",
        }
    }
}

/// One control cycle of the trace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceRow {
    /// Simulated time (s).
    pub t_s: f64,
    /// Phase.
    pub phase: TracePhase,
    /// The wrench the controller saw (zeroed, charger frame): Fx, Fy, Fz (N), Tx, Ty, Tz (N·m).
    pub wrench_c: [f64; 6],
    /// θx of the TCP relative to the true socket (deg).
    pub theta_x_deg: f64,
    /// θy (deg).
    pub theta_y_deg: f64,
    /// Yaw (deg).
    pub yaw_deg: f64,
    /// The plug face's true depth (mm).
    pub depth_mm: f64,
    /// The plug face centre's true lateral position in the socket frame, `x_s` (mm).
    pub x_mm: f64,
    /// `y_s` (mm).
    pub y_mm: f64,
    /// How many contact points touched in the last physics step.
    pub contacts: usize,
    /// The depth the controller measured (TCP against the estimated socket) (mm).
    pub depth_measured_mm: f64,
    /// The commanded twist in the charger frame: vx, vy, vz (m/s), wx, wy, wz (rad/s).
    pub twist_c: [f64; 6],
    /// Which contacts were made (not in the CSV).
    pub pins_made: PinsMade,
}

impl TraceRow {
    /// The CSV header matching [`TraceRow::csv_line`].
    pub const CSV_HEADER: &'static str = "t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,theta_y_deg,yaw_deg,depth_mm,x_mm,y_mm,contacts,depth_measured_mm,vx_m_s,vy_m_s,vz_m_s,wx_rad_s,wy_rad_s,wz_rad_s";

    /// One CSV line (no newline).
    #[must_use]
    pub fn csv_line(&self) -> String {
        use std::fmt::Write;
        let mut s = format!("{:.4},{}", self.t_s, self.phase.as_str());
        for v in self.wrench_c {
            let _ = write!(s, ",{v:.4}");
        }
        for v in [
            self.theta_x_deg,
            self.theta_y_deg,
            self.yaw_deg,
            self.depth_mm,
            self.x_mm,
            self.y_mm,
        ] {
            let _ = write!(s, ",{v:.4}");
        }
        let _ = write!(s, ",{},{:.4}", self.contacts, self.depth_measured_mm);
        for v in self.twist_c {
            let _ = write!(s, ",{v:.6}");
        }
        s
    }
}

/// What one phase loop returns.
struct PhaseOutcome {
    report: PhaseReport,
    failure: Option<(FailureReason, String)>,
}

/// The station side of the loop: what a real supervisor holds.
struct Station<'a> {
    cfg: &'a RunConfig,
    world: World,
    estimate: Pose<Base, Socket>,
    zeroing: Zeroing,
    dt_control_s: f64,
    samples: Vec<FtSample>,
    /// The last few samples, for the ones that have reached the host by now.
    in_flight: VecDeque<FtSample>,
    trace: Option<&'a mut Vec<TraceRow>>,
    /// When plug-in first touched the socket, over all its attempts (s, simulated).
    plug_in_contact_s: Option<f64>,
}

impl Station<'_> {
    /// The depth the controller can measure: the robot's TCP against the estimate.
    fn measured_depth_m(&self) -> f64 {
        let tcp = self.world.robot().tcp_pose().isometry().translation.vector;
        let est = self.estimate.isometry();
        (tcp - est.translation.vector).dot(&(est.rotation * Vector3::z()))
    }

    /// The newest zeroed wrench that has reached the host, in the charger frame, or
    /// `None` if the stream is stale.
    fn measured_wrench_c(&self) -> Option<Wrench<Charger>> {
        let now_s = self.world.time_s();
        let s = self
            .in_flight
            .iter()
            .rev()
            .find(|s| s.t_s + self.cfg.ft_latency_s <= now_s + 1e-12)?;
        if now_s - s.t_s > self.cfg.ft_stale_s + self.cfg.ft_latency_s {
            return None;
        }
        let zeroed = self.zeroing.apply(&s.wrench());
        Some(self.world.charger_from_sensor().transform_wrench(&zeroed))
    }

    fn record(&mut self, phase: TracePhase, wrench_c: &Wrench<Charger>, twist: [f64; 6]) {
        if self.trace.is_none() {
            return;
        }
        let truth = self.world.truth();
        let (tx, ty, yaw) = angles_rad(&truth.socket_from_tcp);
        let depth_meas = self.measured_depth_m();
        let plug_s = truth.socket_from_plug.isometry().translation.vector;
        let Some(trace) = self.trace.as_deref_mut() else {
            return;
        };
        trace.push(TraceRow {
            t_s: truth.t_s,
            phase,
            wrench_c: wrench_c.to_array(),
            theta_x_deg: tx.to_degrees(),
            theta_y_deg: ty.to_degrees(),
            yaw_deg: yaw.to_degrees(),
            depth_mm: plug_s.z * 1e3,
            x_mm: plug_s.x * 1e3,
            y_mm: plug_s.y * 1e3,
            contacts: truth.contacts,
            depth_measured_mm: depth_meas * 1e3,
            twist_c: twist,
            pins_made: truth.pins_made,
        });
    }

    fn advance(&mut self, duration_s: f64) {
        self.samples.clear();
        self.world.advance(duration_s, &mut self.samples);
        self.in_flight.extend(self.samples.iter().copied());
        while self.in_flight.len() > 8 {
            self.in_flight.pop_front();
        }
    }

    /// Whether the plug is truly seated: within the seated tolerance of full depth, with
    /// every pin in its sleeve.
    fn is_seated(&self, truth: &Truth) -> bool {
        let g = &self.cfg.world.geometry;
        let depth_m = truth.socket_from_plug.isometry().translation.vector.z;
        depth_m >= g.depth_m - self.cfg.seated_tolerance_m && truth.pins_engaged == g.pins.len()
    }

    /// Stops the arm and goes on once it is at rest (at most 0.3 s): the first reaction to
    /// any fault, and the end of every free-space move. The station does the same — its
    /// next command follows the `stopl` — so a retry's back-off and re-approach cost a
    /// car here what they cost it there (a fixed 0.3 s settle after the failure and after
    /// each of the two moves had added 0.9 s to every retry).
    fn stop(&mut self) {
        self.world.stop_robot();
        let deadline_s = self.world.time_s() + 0.3;
        while !self.world.robot().is_at_rest() && self.world.time_s() < deadline_s {
            self.advance(self.dt_control_s);
        }
    }

    /// Backs the plug straight out along its own axis to [`back_off_pose`], keeping the
    /// sideways position and orientation the compliance found. Returns false if the arm
    /// cannot (see [`Self::move_watched`]).
    fn back_off(&mut self) -> bool {
        let tcp = self.world.robot().tcp_pose();
        let target = back_off_pose(&tcp, &self.estimate, self.cfg.standoff_m);
        self.servo_to(&target)
    }

    /// After a back-off: to [`retry_pose`] at the standoff, keeping the sideways position
    /// the compliance found, turned as `turn` says. Measured over ±10° × ±5 mm × ±3°,
    /// 1 000 trials, seed 1: retrying from the orientation the failed attempt had turned
    /// to recovered 19 of 62 failed first attempts; from the estimate's, 61. A second
    /// retry from the estimate repeats the first (`control::motion::RetryTurn`).
    fn re_approach(&mut self, turn: RetryTurn) -> bool {
        let tcp = self.world.robot().tcp_pose();
        let target = retry_pose(&tcp, &self.estimate, self.cfg.standoff_m, turn);
        self.servo_to(&target)
    }

    /// Moves to `target` with the station's free-space servo ([`servo_step`]), as the
    /// supervisor does between attempts.
    fn servo_to(&mut self, target: &Pose<Base, Charger>) -> bool {
        let limits = MoveLimits::default();
        self.move_watched(|s| {
            let step = servo_step(&s.world.robot().tcp_pose(), target, &limits);
            (!step.arrived).then_some(step.twist_b)
        })
    }

    /// Commands the twist `command` gives each control cycle until it gives `None`, then
    /// stops the arm. Returns false if the arm cannot: a refused command, a protective
    /// stop, a lost sensor stream or a force over the controller's limit, or 5 s gone.
    fn move_watched(&mut self, mut command: impl FnMut(&Self) -> Option<Twist<Base>>) -> bool {
        let max_force = self.cfg.controller.limits.max_force_n.get();
        let deadline = self.world.time_s() + 5.0;
        while let Some(twist_b) = command(self) {
            let t_s = 3.0 * self.dt_control_s;
            if self
                .world
                .robot_mut()
                .speedl(twist_b, self.cfg.speedl_accel, t_s)
                .is_err()
            {
                return false;
            }
            self.advance(self.dt_control_s);
            let too_hard = self
                .measured_wrench_c()
                .is_none_or(|w| w.force_n.norm() > max_force);
            if too_hard
                || self.world.robot().is_protective_stopped()
                || self.world.time_s() > deadline
            {
                self.stop();
                return false;
            }
        }
        self.stop();
        true
    }

    /// Plug-in, with the configured number of back-off-and-retry attempts after a failure
    /// that leaves the arm able to move (not a protective stop, a lost sensor stream or a
    /// refused command).
    fn plug_in_with_retries(&mut self) -> PhaseOutcome {
        let first_start_s = self.world.time_s();
        let mut attempts = 1;
        loop {
            let start_s = self.world.time_s();
            let mut outcome = self.run_phase(Phase::PlugIn);
            outcome.report.attempts = attempts;
            // The phase's duration covers every attempt and the back-offs between them.
            outcome.report.duration_s += start_s - first_start_s;
            let retryable = matches!(
                outcome.failure,
                Some((
                    FailureReason::PhaseTimeout
                        | FailureReason::NoProgress
                        | FailureReason::TurnedAway
                        | FailureReason::NotSeated
                        | FailureReason::ForceLimit
                        | FailureReason::TorqueLimit,
                    _
                ))
            );
            if !retryable
                || attempts > self.cfg.plug_in_retries
                || !self.back_off()
                || !self.re_approach(RetryTurn::for_retry(attempts))
            {
                return outcome;
            }
            attempts += 1;
        }
    }

    fn run_phase(&mut self, phase: Phase) -> PhaseOutcome {
        let trace_phase = match phase {
            Phase::PlugIn => TracePhase::PlugIn,
            Phase::PlugOut => TracePhase::PlugOut,
        };
        let t0 = self.world.time_s();
        let mut fz = Vec::new();
        let mut peak = 0.0_f64;
        let mut first_contact_s: Option<f64> = None;
        let mut seated_s: Option<f64> = None;
        let fail = |station: &mut Self, reason, detail: String, fz: &[f64], peak| {
            station.stop();
            // Where a faulted plug-in left the plug is evidence too (how far it got, how
            // far it had turned): the same truth a completed phase reports.
            let (final_angle_error_deg, depth_mm) = match phase {
                Phase::PlugIn => {
                    let truth = station.world.truth();
                    let (tx, ty, _) = angles_rad(&truth.socket_from_tcp);
                    let depth_m = truth.socket_from_plug.isometry().translation.vector.z;
                    let angles = AnglesDeg {
                        x: tx.to_degrees(),
                        y: ty.to_degrees(),
                    };
                    (Some(angles), Some(depth_m * 1e3))
                }
                Phase::PlugOut => (None, None),
            };
            PhaseOutcome {
                report: PhaseReport {
                    success: false,
                    duration_s: station.world.time_s() - t0,
                    final_angle_error_deg,
                    fz_plateau_n: plateau_median(fz),
                    peak_force_n: peak,
                    depth_mm,
                    contact_to_end_s: None,
                    contact_to_seated_s: None,
                    attempts: 1,
                },
                failure: Some((reason, detail)),
            }
        };
        let mut ctl = match PlugController::new(self.cfg.controller, phase, self.measured_depth_m())
        {
            Ok(c) => c,
            Err(e) => return fail(self, FailureReason::InvalidInput, e.to_string(), &fz, peak),
        };
        loop {
            let Some(wrench_c) = self.measured_wrench_c() else {
                let detail = format!("no FT sample for over {} ms", self.cfg.ft_stale_s * 1e3);
                return fail(self, FailureReason::FtStale, detail, &fz, peak);
            };
            if phase.is_own_reaction(wrench_c.force_n.z) {
                fz.push(wrench_c.force_n.z);
            }
            peak = peak.max(wrench_c.force_n.norm());
            let input = ControlInput {
                wrench_c,
                depth_m: self.measured_depth_m(),
            };
            let out = match ctl.step(&input, self.dt_control_s) {
                Ok(out) => out,
                Err(fault) => {
                    return fail(
                        self,
                        FailureReason::from_fault(&fault),
                        fault.to_string(),
                        &fz,
                        peak,
                    );
                }
            };
            self.record(trace_phase, &wrench_c, out.twist_c.to_array());
            if out.status == PhaseStatus::Done {
                self.world.stop_robot();
                break;
            }
            let twist_b = self.world.twist_to_base(&out.twist_c);
            // A short `t`: if this loop stops commanding, the robot stops by itself.
            let t_s = 3.0 * self.dt_control_s;
            if let Err(e) = self
                .world
                .robot_mut()
                .speedl(twist_b, self.cfg.speedl_accel, t_s)
            {
                let reason = if self.world.robot().is_protective_stopped() {
                    FailureReason::ProtectiveStop
                } else {
                    FailureReason::RobotRefused
                };
                return fail(self, reason, e.to_string(), &fz, peak);
            }
            self.advance(self.dt_control_s);
            let truth = self.world.truth();
            if first_contact_s.is_none() && (truth.contacts > 0 || truth.pins_engaged > 0) {
                first_contact_s = Some(truth.t_s);
                if phase == Phase::PlugIn {
                    self.plug_in_contact_s.get_or_insert(truth.t_s);
                }
            }
            if seated_s.is_none() && self.is_seated(&truth) {
                seated_s = Some(truth.t_s);
            }
            if self.world.robot().is_protective_stopped() {
                let f = self.world.truth().arm_force_b_n.norm();
                let detail = format!("protective stop: {f:.0} N through the arm");
                return fail(self, FailureReason::ProtectiveStop, detail, &fz, peak);
            }
        }
        let duration_s = self.world.time_s() - t0;
        // A retried plug-in counts from the first attempt's contact: the failed attempts
        // and the back-offs are part of the time it took.
        if phase == Phase::PlugIn {
            first_contact_s = self.plug_in_contact_s.or(first_contact_s);
        }
        let contact_to_end_s = first_contact_s.map(|t| self.world.time_s() - t);
        // Let the arm come to rest before judging the truth.
        self.advance(0.05);
        let truth = self.world.truth();
        let depth_m = truth.socket_from_plug.isometry().translation.vector.z;
        let g = &self.cfg.world.geometry;
        let (success, failure, final_angles, depth_mm) = match phase {
            Phase::PlugIn => {
                let (tx, ty, _) = angles_rad(&truth.socket_from_tcp);
                let seated = self.is_seated(&truth);
                let failure = (!seated).then(|| {
                    (
                        FailureReason::NotSeated,
                        format!(
                            "plug-in ended with the plug {:.1} mm deep and {} of {} pins engaged",
                            depth_m * 1e3,
                            truth.pins_engaged,
                            g.pins.len()
                        ),
                    )
                });
                let angles = AnglesDeg {
                    x: tx.to_degrees(),
                    y: ty.to_degrees(),
                };
                (seated, failure, Some(angles), Some(depth_m * 1e3))
            }
            Phase::PlugOut => {
                let clear = depth_m < 0.0 && truth.contacts == 0 && truth.pins_engaged == 0;
                let failure = (!clear).then(|| {
                    (
                        FailureReason::NotClear,
                        format!(
                            "plug-out ended with the plug {:.1} mm deep, {} contacts",
                            depth_m * 1e3,
                            truth.contacts
                        ),
                    )
                });
                (clear, failure, None, None)
            }
        };
        PhaseOutcome {
            report: PhaseReport {
                success,
                duration_s,
                final_angle_error_deg: final_angles,
                fz_plateau_n: plateau_median(&fz),
                peak_force_n: peak,
                depth_mm,
                contact_to_end_s: match phase {
                    Phase::PlugIn => contact_to_end_s,
                    Phase::PlugOut => None,
                },
                contact_to_seated_s: match (phase, first_contact_s, seated_s) {
                    (Phase::PlugIn, Some(contact), Some(seated)) => Some(seated - contact),
                    _ => None,
                },
                attempts: 1,
            },
            failure,
        }
    }
}

/// Runs one scenario. `trace`, if given, receives one row per control cycle.
///
/// # Errors
/// [`WorldError`] if the station cannot be built (the start pose out of reach, a bad
/// configuration). Everything that goes wrong during the run is a failed [`RunResult`].
pub fn run(
    scenario: &Scenario,
    cfg: &RunConfig,
    trace: Option<&mut Vec<TraceRow>>,
) -> Result<RunResult, WorldError> {
    let estimate = estimated_socket();
    let truth = true_socket(&estimate, scenario);
    let start = start_pose(&estimate, cfg.standoff_m);
    let world = World::new(cfg.world.clone(), truth, &start, scenario.seed)?;
    let dt_control_s = 1.0 / cfg.world.robot.control_rate_hz();
    let mut station = Station {
        cfg,
        world,
        estimate,
        zeroing: Zeroing::default(),
        dt_control_s,
        samples: Vec::new(),
        in_flight: VecDeque::new(),
        trace,
        plug_in_contact_s: None,
    };
    // Zero in free air, holding still: removes the sensor's bias and the charger's weight.
    station.advance(cfg.zeroing_s);
    station.zeroing = Zeroing::from_samples(&station.samples);

    let plug_in = station.plug_in_with_retries();
    let mut result = RunResult {
        success: false,
        plug_in: plug_in.report,
        plug_out: None,
        failure: None,
        failure_detail: None,
        sim_time_s: 0.0,
        scenario: *scenario,
        mode: cfg.controller.mode,
    };
    if let Some((reason, detail)) = plug_in.failure {
        result.failure = Some(reason);
        result.failure_detail = Some(detail);
    } else {
        // Charging: the arm holds still.
        let dwell_steps = (cfg.dwell_s / dt_control_s).round();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        for _ in 0..(dwell_steps as u64) {
            station.advance(dt_control_s);
            if let Some(w) = station.measured_wrench_c() {
                station.record(TracePhase::Dwell, &w, [0.0; 6]);
            }
        }
        let plug_out = station.run_phase(Phase::PlugOut);
        result.plug_out = Some(plug_out.report);
        if let Some((reason, detail)) = plug_out.failure {
            result.failure = Some(reason);
            result.failure_detail = Some(detail);
        } else {
            result.success = true;
        }
    }
    result.sim_time_s = station.world.time_s();
    Ok(result)
}
