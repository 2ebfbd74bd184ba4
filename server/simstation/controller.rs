//! The simulated controller's *software*: what a UR controller does with the programs
//! sent to its primary/secondary interface and the lines sent to its dashboard server,
//! and what the project's control script does once per controller cycle.
//!
//! [`ControllerSoftware`] owns only software state (the program, the watchdog, the
//! script's variables and output registers, remote/local control); the arm is a
//! [`Ur10`] it is handed on every call, because the physics loop owns the arm inside its
//! `World`. Pure: no I/O, no clock (time comes in as `now_s`, the controller's time in
//! seconds), no tokio runtime (the [`ControllerRequest`] channel types need none).
//!
//! # The seam to the physics loop
//! The loop that owns the `World` (written elsewhere) does, every controller cycle:
//!
//! 1. drain the requests the servers forward (`primary_server::primary_serve`,
//!    `dashboard_server::dashboard_serve`): `while let Ok(r) = rx.try_recv() {
//!    software.handle(r, robot, now_s) }`;
//! 2. `let out = software.cycle(&registers, robot, now_s)`: the control script reads the
//!    RTDE input registers and commands the arm;
//! 3. step the physics by one cycle, then [`write_robot_state`] and
//!    [`ScriptOutputs::write_into`] the `ControllerSnapshot` it publishes to the RTDE
//!    server.
//!
//! # Programs ([`ControllerSoftware::load_program`])
//! Only this project's control script runs here, recognised by its first line
//! (`drivers::ur::script`, [`ScriptConfig::from_program`]), whose parameters it reads
//! back; and only the exact text [`ScriptConfig::render`] makes of them, so that what is
//! simulated below is what the text says. Any other program is refused as a controller
//! reports a program it cannot run: a runtime exception with a line, a column and a
//! text ([`Refusal`]). It is also refused while the arm is not RUNNING (powered, brakes
//! released) or is protectively stopped, and — e-Series only — *ignored without a word*
//! in local control, as scripts are (`docs/protocols/ur10.md`, "Programs";
//! [`Refusal::is_silent`]). A new program replaces the running one.
//!
//! # The script's semantics ([`ControllerSoftware::cycle`])
//! Line by line what `drivers::ur::script` documents, with the timing of its blocking
//! calls: `speedl(xd, a, t)` returns after `t` (the next iteration runs `⌈t / period⌉`
//! cycles later), `stopl(a)` returns when the arm is at rest and `sync()` then ends the
//! cycle. Around it the controller's own rules:
//!
//! * **Watchdog** (`rtde_set_watchdog(seq, min_hz, "stop")`): if the sequence register
//!   was not *written* ([`RegisterStore::write_count`]) for longer than `1 / min_hz`, the
//!   program stops (runtime state STOPPED) and the arm stops. Watchdogs go with their
//!   program.
//! * **Protective stop**, or the arm leaving RUNNING (power off): the program stops; it
//!   must be uploaded again after the stop is unlocked.
//! * A runtime error (`speedl` with a non-finite twist) stops the program; the arm halts.
//! * When a program stops the arm decelerates with [`HALT_DECEL_M_S2`].
//!
//! # Dashboard ([`ControllerSoftware::dashboard`])
//! Every command of `docs/protocols/ur10.md`, "Dashboard server", with its exact reply
//! (`power off` / `Powering off` and `close popup` / `closing popup` from UR's client
//! library, `src/ur/dashboard_client_implementation_g5.cpp`); anything else is `could not
//! understand: '…'`. Decisions where the sources are silent: commands match without
//! regard to case; `play` resumes a paused program and otherwise answers `Failed to
//! execute: play` (there are no `.urp` programs here: the control script is restarted by
//! uploading it again); `stop` always answers `Stopped`; `brake release` while powered
//! off answers `Brake releasing` and changes nothing (poll `robotmode`, as UR's client
//! does); `is in remote control` exists on e-Series only (CB3: could not understand),
//! and local control affects programs and `play` only.
//!
//! # Other decisions
//! * While no program plays the status register reads [`ScriptStatus::NotRunning`] (0),
//!   the layout's "not running"; the acknowledged sequence and heartbeat keep their last
//!   values, as registers do.
//! * Runtime states are PLAYING, PAUSED and STOPPED; the brief STOPPING of a real
//!   controller is not modelled.
//!
//! Sources: `docs/protocols/ur10.md`; UR's Script Manual (`speedl`, `stopl`, `sync`,
//! `rtde_set_watchdog`); `UniversalRobots/Universal_Robots_Client_Library`
//! `src/primary/primary_client.cpp` (program start/refusal as the client sees it) and
//! the dashboard file above.

use std::fmt;

use nalgebra::Vector3;
use tokio::sync::oneshot;

use crate::devices::{ControllerKind, RobotMode, SafetyMode};
use crate::drivers::ur::rtde::RuntimeState;
use crate::drivers::ur::rtde::registers::{RegisterLayout, ScriptCommand};
use crate::drivers::ur::rtde::state::{robot_status_bit, safety_status_bit};
use crate::drivers::ur::script::{self, HeaderError, ProgramError, ScriptConfig, ScriptStatus};
use crate::frames::{Base, Twist};
use crate::sim::robot::{HALT_DECEL_M_S2, Motion, Ur10};

use super::rtde_server::{ControllerSnapshot, RegisterStore};

/// The dashboard's reply to `unlock protective stop` within 5 s of the stop
/// (`docs/protocols/ur10.md`, "Dashboard server").
pub const UNLOCK_TOO_EARLY_REPLY: &str = "Cannot unlock protective stop until 5s after \
                                          occurrence. Always inspect cause of protective \
                                          stop before unlocking";

/// The dashboard server's banner (`docs/protocols/ur10.md`, "Dashboard server").
pub const DASHBOARD_BANNER: &str = "Connected: Universal Robots Dashboard Server";

/// Why the controller did not start a program. Its `Display` is the text the controller
/// reports (in a runtime exception message on the primary interface).
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// Not a program at all (no `def`, no `end`).
    NotAProgram(ProgramError),
    /// A program, but not this project's control script (or a broken header).
    NotTheControlScript(HeaderError),
    /// The header is the control script's, the text is not what it renders to.
    TextDiffers {
        /// The 1-based line of the first difference.
        line: usize,
        /// What the control script has there.
        expected: String,
        /// What the program has.
        found: String,
    },
    /// The arm is not RUNNING (powered, brakes released).
    RobotNotReady {
        /// The mode it is in.
        mode: RobotMode,
    },
    /// A protective stop is active.
    ProtectiveStop,
    /// e-Series in local control: programs are ignored.
    LocalControl,
}

impl Refusal {
    /// The 1-based program line the controller names.
    #[must_use]
    pub fn line(&self) -> i32 {
        let line = match self {
            Self::NotAProgram(
                ProgramError::NoDefinition { line } | ProgramError::BadName { line, .. },
            )
            | Self::TextDiffers { line, .. } => *line,
            Self::NotAProgram(ProgramError::NoEnd)
            | Self::NotTheControlScript(_)
            | Self::RobotNotReady { .. }
            | Self::ProtectiveStop
            | Self::LocalControl => 1,
        };
        i32::try_from(line).unwrap_or(i32::MAX)
    }

    /// The 1-based column the controller names.
    #[must_use]
    pub const fn column(&self) -> i32 {
        1
    }

    /// Whether a real controller says nothing at all (local control).
    #[must_use]
    pub const fn is_silent(&self) -> bool {
        matches!(self, Self::LocalControl)
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let clip = |s: &str| s.chars().take(80).collect::<String>();
        match self {
            Self::NotAProgram(e) => write!(f, "syntax_error_on_line:{}: {e}", self.line()),
            Self::NotTheControlScript(e) => write!(
                f,
                "compile_error_unknown_program: this controller runs only the teslacharge \
                 control script v{}: {e}",
                script::SCRIPT_VERSION
            ),
            Self::TextDiffers {
                line,
                expected,
                found,
            } => write!(
                f,
                "compile_error_program_differs:{line}: the teslacharge control script has \
                 {:?} here, the program {:?}",
                clip(expected),
                clip(found)
            ),
            Self::RobotNotReady { mode } => write!(
                f,
                "Cannot start program: robot mode is {mode}, needs RUNNING (power on, \
                 brake release)"
            ),
            Self::ProtectiveStop => f.write_str(
                "Cannot start program: protective stop active (unlock the protective stop \
                 first)",
            ),
            Self::LocalControl => f.write_str("Program ignored: the robot is in local control"),
        }
    }
}

/// A program the controller started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProgramStarted {
    /// Its name (`def name():`).
    pub name: String,
    /// The program it replaced.
    pub replaced: Option<String>,
}

/// Why a program stopped.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// `rtde_set_watchdog`: the register was not updated in time.
    Watchdog {
        /// The watched register.
        register: String,
        /// Seconds since its last update.
        silent_s: f64,
        /// The limit, `1 / min_hz`.
        limit_s: f64,
    },
    /// A protective stop.
    ProtectiveStop,
    /// The arm left RUNNING (power off).
    RobotNotRunning {
        /// The mode it went to.
        mode: RobotMode,
    },
    /// A new program replaced it.
    Replaced {
        /// The new program.
        by: String,
    },
    /// The dashboard's `stop`.
    DashboardStop,
    /// A runtime error in the script.
    RuntimeError {
        /// The controller's text.
        text: String,
    },
}

/// A program that stopped, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgramStop {
    /// Its name.
    pub program: String,
    /// Why.
    pub reason: StopReason,
    /// Controller time of the stop (s).
    pub at_s: f64,
}

/// What the script and the controller report after a cycle: the layout's output
/// registers, `runtime_state` and the program-running bit.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptOutputs {
    /// The layout the registers below belong to (the last script's).
    pub layout: RegisterLayout,
    /// `output_int_register_<base>`: the sequence number the script took last.
    pub ack_sequence: i32,
    /// `output_int_register_<base+1>`.
    pub status: ScriptStatus,
    /// `output_double_register_<base>`: seconds of loop time.
    pub heartbeat_s: f64,
    /// `runtime_state`.
    pub runtime_state: RuntimeState,
    /// `robot_status_bits` bit 1.
    pub program_running: bool,
    /// The stop, in the cycle the program stopped (or the first cycle after a request
    /// stopped it).
    pub stopped: Option<ProgramStop>,
}

impl ScriptOutputs {
    /// Writes the registers, `runtime_state` and bit 1 of `robot_status_bits` into
    /// `snapshot` (other fields untouched).
    pub fn write_into(&self, snapshot: &mut ControllerSnapshot) {
        let base = usize::from(self.layout.base());
        if let Some(r) = snapshot.output_int_registers.get_mut(base) {
            *r = self.ack_sequence;
        }
        if let Some(r) = snapshot.output_int_registers.get_mut(base + 1) {
            *r = self.status.code();
        }
        if let Some(r) = snapshot.output_double_registers.get_mut(base) {
            *r = self.heartbeat_s;
        }
        snapshot.runtime_state = self.runtime_state.as_u32();
        if self.program_running {
            snapshot.robot_status_bits |= robot_status_bit::PROGRAM_RUNNING;
        } else {
            snapshot.robot_status_bits &= !robot_status_bit::PROGRAM_RUNNING;
        }
    }
}

/// Writes the arm's part of an RTDE snapshot: joints, TCP pose (position and rotation
/// vector) and twist, modes, bits 0 of `robot_status_bits`, `safety_status_bits`, speed
/// scaling. Targets are the actual values (the arm tracks them exactly here). Force and
/// time are the physics loop's.
pub fn write_robot_state(snapshot: &mut ControllerSnapshot, robot: &Ur10) {
    let pose = robot.tcp_pose();
    let iso = pose.isometry();
    let p = iso.translation.vector;
    let r = iso.rotation.scaled_axis();
    let twist = robot.tcp_twist();
    let (l, w) = (twist.linear_m_s, twist.angular_rad_s);
    snapshot.actual_q_rad = robot.q_rad();
    snapshot.actual_qd_rad_s = robot.qd_rad_s();
    snapshot.target_q_rad = robot.q_rad();
    snapshot.target_qd_rad_s = robot.qd_rad_s();
    snapshot.tcp_pose_base = [p.x, p.y, p.z, r.x, r.y, r.z];
    snapshot.target_tcp_pose_base = snapshot.tcp_pose_base;
    snapshot.tcp_speed_base = [l.x, l.y, l.z, w.x, w.y, w.z];
    let e = robot.executed_twist();
    snapshot.target_tcp_speed_base = [
        e.linear_m_s.x,
        e.linear_m_s.y,
        e.linear_m_s.z,
        e.angular_rad_s.x,
        e.angular_rad_s.y,
        e.angular_rad_s.z,
    ];
    let mode = robot.robot_mode();
    snapshot.robot_mode = mode.as_i32();
    snapshot.safety_mode = robot.safety_mode().as_i32();
    snapshot.safety_status_bits = match robot.safety_mode() {
        SafetyMode::Normal => safety_status_bit::NORMAL_MODE,
        SafetyMode::Reduced => safety_status_bit::REDUCED_MODE,
        SafetyMode::ProtectiveStop => {
            safety_status_bit::PROTECTIVE_STOPPED | safety_status_bit::STOPPED_DUE_TO_SAFETY
        }
        SafetyMode::Recovery => safety_status_bit::RECOVERY_MODE,
        SafetyMode::SafeguardStop => safety_status_bit::SAFEGUARD_STOPPED,
        SafetyMode::SystemEmergencyStop => {
            safety_status_bit::SYSTEM_EMERGENCY_STOPPED | safety_status_bit::EMERGENCY_STOPPED
        }
        SafetyMode::RobotEmergencyStop => {
            safety_status_bit::ROBOT_EMERGENCY_STOPPED | safety_status_bit::EMERGENCY_STOPPED
        }
        SafetyMode::Violation => safety_status_bit::VIOLATION,
        SafetyMode::Fault => safety_status_bit::FAULT,
    };
    let powered = matches!(
        mode,
        RobotMode::PowerOn | RobotMode::Idle | RobotMode::Backdrive | RobotMode::Running
    );
    if powered {
        snapshot.robot_status_bits |= robot_status_bit::POWER_ON;
    } else {
        snapshot.robot_status_bits &= !robot_status_bit::POWER_ON;
    }
    snapshot.speed_scaling = robot.speed_scaling();
}

/// A request the protocol servers forward to whoever owns the arm (module docs).
#[derive(Debug)]
pub enum ControllerRequest {
    /// A program arrived on the primary/secondary interface.
    LoadProgram {
        /// The program text.
        text: String,
        /// Where the answer goes.
        reply: oneshot::Sender<Result<ProgramStarted, Refusal>>,
    },
    /// A line arrived on the dashboard server.
    Dashboard {
        /// The line (without its line end).
        line: String,
        /// Where the reply line goes (without its line end).
        reply: oneshot::Sender<String>,
    },
}

/// What the script is blocked in.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Wait {
    /// Nothing: the next iteration runs this cycle.
    Ready,
    /// `speedl` or `sync()`: until this program cycle.
    Cycle(u64),
    /// `stopl`: until the arm is at rest.
    Rest,
}

/// The running (or paused) control script: its parameters, variables and timers.
#[derive(Debug, Clone)]
struct Script {
    config: ScriptConfig,
    name: String,
    paused: bool,
    /// Cycles since the start (the first `cycle` call is 0).
    cycle: u64,
    /// `last_seq`; `None` until the line before the loop ran.
    last_seq: Option<i32>,
    stale: u32,
    /// `t_s`, the loop time.
    t_s: f64,
    wait: Wait,
    /// The watched register's write count at the last update seen.
    watch_count: Option<u64>,
    /// When that update was seen (or the watchdog armed).
    watch_since_s: f64,
}

/// The controller's software state (module docs).
#[derive(Debug, Clone)]
pub struct ControllerSoftware {
    kind: ControllerKind,
    remote_control: bool,
    script: Option<Script>,
    outputs: ScriptOutputs,
    last_stop: Option<ProgramStop>,
}

impl ControllerSoftware {
    /// A controller of `kind` with no program, in remote control.
    #[must_use]
    pub fn new(kind: ControllerKind) -> Self {
        Self {
            kind,
            remote_control: true,
            script: None,
            outputs: ScriptOutputs {
                layout: RegisterLayout::default(),
                ack_sequence: 0,
                status: ScriptStatus::NotRunning,
                heartbeat_s: 0.0,
                runtime_state: RuntimeState::Stopped,
                program_running: false,
                stopped: None,
            },
            last_stop: None,
        }
    }

    /// The controller generation.
    #[must_use]
    pub const fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// Switches between remote and local control (the teach pendant's switch; e-Series
    /// only has it: on CB3 this changes nothing).
    pub fn set_remote_control(&mut self, remote: bool) {
        self.remote_control = remote;
    }

    /// Whether programs from the network are accepted.
    #[must_use]
    pub fn in_remote_control(&self) -> bool {
        self.kind == ControllerKind::Cb3 || self.remote_control
    }

    /// The program's name and whether it plays (not paused), if one is loaded.
    #[must_use]
    pub fn program(&self) -> Option<(&str, bool)> {
        self.script.as_ref().map(|s| (s.name.as_str(), !s.paused))
    }

    /// The parameters of the loaded control script.
    #[must_use]
    pub fn script_config(&self) -> Option<ScriptConfig> {
        self.script.as_ref().map(|s| s.config)
    }

    /// The last program stop.
    #[must_use]
    pub const fn last_stop(&self) -> Option<&ProgramStop> {
        self.last_stop.as_ref()
    }

    /// The outputs as they stand (as of the last cycle or request; `stopped` is only
    /// reported by [`Self::cycle`]).
    #[must_use]
    pub fn outputs(&self) -> ScriptOutputs {
        let mut out = self.outputs.clone();
        out.stopped = None;
        out
    }

    /// Executes one request and sends its answer (a vanished requester is ignored).
    pub fn handle(&mut self, request: ControllerRequest, robot: &mut Ur10, now_s: f64) {
        match request {
            ControllerRequest::LoadProgram { text, reply } => {
                let _ = reply.send(self.load_program(&text, robot, now_s));
            }
            ControllerRequest::Dashboard { line, reply } => {
                let _ = reply.send(self.dashboard(&line, robot, now_s));
            }
        }
    }

    /// A program from the primary/secondary interface (module docs, "Programs").
    ///
    /// # Errors
    /// [`Refusal`] when it is not the control script or the arm cannot run it.
    pub fn load_program(
        &mut self,
        text: &str,
        robot: &mut Ur10,
        now_s: f64,
    ) -> Result<ProgramStarted, Refusal> {
        if !self.in_remote_control() {
            return Err(Refusal::LocalControl);
        }
        let name = script::program_name(text).map_err(Refusal::NotAProgram)?;
        let config = ScriptConfig::from_program(text).map_err(Refusal::NotTheControlScript)?;
        check_text(text, &config.render())?;
        if robot.is_protective_stopped() {
            return Err(Refusal::ProtectiveStop);
        }
        if robot.robot_mode() != RobotMode::Running {
            return Err(Refusal::RobotNotReady {
                mode: robot.robot_mode(),
            });
        }
        let name = name.to_owned();
        let replaced = self.script.as_ref().map(|s| s.name.clone());
        if replaced.is_some() {
            self.stop(StopReason::Replaced { by: name.clone() }, robot, now_s);
        }
        self.script = Some(Script {
            config,
            name: name.clone(),
            paused: false,
            cycle: 0,
            last_seq: None,
            stale: config.stale_cycles(),
            t_s: 0.0,
            wait: Wait::Ready,
            watch_count: None,
            watch_since_s: now_s,
        });
        self.outputs.layout = config.layout();
        self.outputs.runtime_state = RuntimeState::Playing;
        self.outputs.program_running = true;
        Ok(ProgramStarted { name, replaced })
    }

    /// Stops the program for `reason`; the arm decelerates (a protective stop brakes
    /// by itself).
    fn stop(&mut self, reason: StopReason, robot: &mut Ur10, now_s: f64) {
        let Some(script) = self.script.take() else {
            return;
        };
        if reason != StopReason::ProtectiveStop {
            robot.stopl(HALT_DECEL_M_S2);
        }
        let stop = ProgramStop {
            program: script.name,
            reason,
            at_s: now_s,
        };
        self.outputs.status = ScriptStatus::NotRunning;
        self.outputs.runtime_state = RuntimeState::Stopped;
        self.outputs.program_running = false;
        self.outputs.stopped = Some(stop.clone());
        self.last_stop = Some(stop);
    }

    /// One controller cycle of the program (module docs, "The script's semantics").
    pub fn cycle(
        &mut self,
        registers: &RegisterStore,
        robot: &mut Ur10,
        now_s: f64,
    ) -> ScriptOutputs {
        // A stop caused by a request since the last cycle (dashboard `stop`, a new
        // program) is reported with this cycle's outputs.
        let pending = self.outputs.stopped.take();
        if self.script.is_some() {
            if robot.is_protective_stopped() {
                self.stop(StopReason::ProtectiveStop, robot, now_s);
            } else if robot.robot_mode() != RobotMode::Running {
                let mode = robot.robot_mode();
                self.stop(StopReason::RobotNotRunning { mode }, robot, now_s);
            }
        }
        let period_s = self.kind.period().as_secs_f64();
        let verdict = match self.script.as_mut() {
            Some(s) if !s.paused => s
                .watchdog(registers, now_s)
                .and_then(|()| s.iterate(registers, robot, period_s, &mut self.outputs)),
            _ => Ok(()),
        };
        if let Err(reason) = verdict {
            self.stop(reason, robot, now_s);
        }
        if let Some(s) = self.script.as_mut() {
            s.cycle += 1;
        }
        if self.outputs.stopped.is_none() {
            self.outputs.stopped = pending;
        }
        let out = self.outputs.clone();
        self.outputs.stopped = None;
        out
    }

    /// One dashboard command line; returns the reply line (module docs, "Dashboard").
    pub fn dashboard(&mut self, line: &str, robot: &mut Ur10, now_s: f64) -> String {
        let command = line.trim();
        match command.to_ascii_lowercase().as_str() {
            "power on" => {
                robot.power_on();
                "Powering on".to_owned()
            }
            "power off" => {
                robot.power_off();
                self.stop(
                    StopReason::RobotNotRunning {
                        mode: robot.robot_mode(),
                    },
                    robot,
                    now_s,
                );
                "Powering off".to_owned()
            }
            "brake release" => {
                // Powered off: accepted, nothing happens (module docs).
                let _ = robot.brake_release();
                "Brake releasing".to_owned()
            }
            "robotmode" => format!("Robotmode: {}", robot.robot_mode().name()),
            "safetymode" => format!("Safetymode: {}", robot.safety_mode().name()),
            "unlock protective stop" => match robot.unlock_protective_stop() {
                Ok(()) => "Protective stop releasing".to_owned(),
                Err(_) => UNLOCK_TOO_EARLY_REPLY.to_owned(),
            },
            "close safety popup" => "closing safety popup".to_owned(),
            "close popup" => "closing popup".to_owned(),
            "stop" => {
                self.stop(StopReason::DashboardStop, robot, now_s);
                "Stopped".to_owned()
            }
            "pause" => match self.script.as_mut() {
                Some(s) if !s.paused => {
                    s.paused = true;
                    robot.stopl(HALT_DECEL_M_S2);
                    self.outputs.status = ScriptStatus::NotRunning;
                    self.outputs.runtime_state = RuntimeState::Paused;
                    self.outputs.program_running = false;
                    "Pausing program".to_owned()
                }
                _ => "Failed to execute: pause".to_owned(),
            },
            "play" => {
                let can_run = self.in_remote_control()
                    && robot.robot_mode() == RobotMode::Running
                    && !robot.is_protective_stopped();
                match self.script.as_mut() {
                    Some(s) if s.paused && can_run => {
                        s.paused = false;
                        s.wait = Wait::Ready;
                        s.watch_count = None;
                        s.watch_since_s = now_s;
                        self.outputs.runtime_state = RuntimeState::Playing;
                        self.outputs.program_running = true;
                        "Starting program".to_owned()
                    }
                    _ => "Failed to execute: play".to_owned(),
                }
            }
            "running" => format!(
                "Program running: {}",
                self.script.as_ref().is_some_and(|s| !s.paused)
            ),
            "polyscopeversion" => polyscope_version(self.kind),
            "is in remote control" if self.kind == ControllerKind::ESeries => {
                self.remote_control.to_string()
            }
            "quit" => "Disconnected".to_owned(),
            _ => format!("could not understand: '{command}'"),
        }
    }
}

impl Script {
    /// `rtde_set_watchdog`: an error once the watched register is silent too long.
    fn watchdog(&mut self, registers: &RegisterStore, now_s: f64) -> Result<(), StopReason> {
        let register = self.config.layout().sequence();
        let count = registers.write_count(&register);
        match self.watch_count {
            // The first look takes the baseline; the clock runs from the arming.
            None => self.watch_count = count,
            Some(seen) if count != Some(seen) => {
                self.watch_count = count;
                self.watch_since_s = now_s;
            }
            Some(_) => {}
        }
        let silent_s = now_s - self.watch_since_s;
        let limit_s = self.config.watchdog_timeout_s();
        if silent_s > limit_s {
            return Err(StopReason::Watchdog {
                register,
                silent_s,
                limit_s,
            });
        }
        Ok(())
    }

    /// The script's own statements for this cycle (module docs).
    fn iterate(
        &mut self,
        registers: &RegisterStore,
        robot: &mut Ur10,
        period_s: f64,
        out: &mut ScriptOutputs,
    ) -> Result<(), StopReason> {
        let l = self.config.layout();
        let b = l.base();
        let int = |n: u8| registers.input_int(n).unwrap_or(0);
        let float = |n: u8| registers.input_double(n).unwrap_or(0.0);
        // `last_seq = read_input_integer_register(seq)`, before the loop.
        let last_seq = *self.last_seq.get_or_insert_with(|| int(b + 1));
        match self.wait {
            Wait::Cycle(c) if self.cycle < c => return Ok(()),
            Wait::Rest => {
                if matches!(robot.motion(), Motion::Idle) {
                    // `stopl` returned; `sync()` ends this cycle.
                    self.wait = Wait::Cycle(self.cycle + 1);
                }
                return Ok(());
            }
            Wait::Ready | Wait::Cycle(_) => {}
        }
        let cmd = int(b);
        let seq = int(b + 1);
        let a = float(b + 6);
        let xd: [f64; 6] = std::array::from_fn(|i| float(b + u8::try_from(i).unwrap_or(0)));
        let stale_limit = self.config.stale_cycles();
        if seq != last_seq {
            self.last_seq = Some(seq);
            self.stale = 0;
        } else if self.stale < stale_limit {
            self.stale += 1;
        }
        let status = if self.stale >= stale_limit {
            ScriptStatus::Stale
        } else {
            match ScriptCommand::from_code(cmd) {
                Some(ScriptCommand::Idle) => ScriptStatus::Idle,
                Some(ScriptCommand::Speed) if a > 0.0 => ScriptStatus::Speed,
                Some(ScriptCommand::Stop) => ScriptStatus::Stop,
                Some(ScriptCommand::Speed) | None => ScriptStatus::BadCommand,
            }
        };
        out.ack_sequence = seq;
        out.status = status;
        out.heartbeat_s = self.t_s;
        if status == ScriptStatus::Speed {
            let t_s = self.config.speedl_t_s();
            let twist = Twist::<Base>::new(
                Vector3::new(xd[0], xd[1], xd[2]),
                Vector3::new(xd[3], xd[4], xd[5]),
            );
            robot
                .speedl(twist, a, t_s)
                .map_err(|e| StopReason::RuntimeError {
                    text: format!("speedl: {e}"),
                })?;
            self.t_s += t_s;
            self.wait = Wait::Cycle(self.cycle + speedl_cycles(t_s, period_s));
        } else {
            let decel = if status == ScriptStatus::Stop && a > 0.0 {
                a
            } else {
                self.config.idle_decel_m_s2()
            };
            self.t_s += period_s;
            if matches!(robot.motion(), Motion::Idle) {
                // At rest: `stopl` returns at once, `sync()` ends the cycle.
                self.wait = Wait::Cycle(self.cycle + 1);
            } else {
                robot.stopl(decel);
                self.wait = Wait::Rest;
            }
        }
        Ok(())
    }
}

/// Cycles a `speedl(…, t)` lasts: `⌈t / period⌉`, at least one.
fn speedl_cycles(t_s: f64, period_s: f64) -> u64 {
    let cycles = (t_s / period_s - 1e-9).ceil();
    // Both are validated positive and t ≤ 1 s, so this is a small whole number.
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let cycles = cycles.clamp(1.0, 1e6) as u64;
    cycles
}

/// The program must be the rendered control script (trailing line ends and `\r` aside).
fn check_text(text: &str, expected: &str) -> Result<(), Refusal> {
    let got: Vec<&str> = text
        .trim_end()
        .lines()
        .map(|l| l.strip_suffix('\r').unwrap_or(l))
        .collect();
    let want: Vec<&str> = expected.trim_end().lines().collect();
    let n = got.len().max(want.len());
    for i in 0..n {
        let (g, w) = (got.get(i).copied(), want.get(i).copied());
        if g != w {
            return Err(Refusal::TextDiffers {
                line: i + 1,
                expected: w.unwrap_or("<end of program>").to_owned(),
                found: g.unwrap_or("<end of program>").to_owned(),
            });
        }
    }
    Ok(())
}

/// `PolyscopeVersion`'s reply for the simulated software.
#[must_use]
pub fn polyscope_version(kind: ControllerKind) -> String {
    let v = super::rtde_server::reported_version(kind);
    format!(
        "URSoftware {}.{}.{}.{} ({})",
        v.major,
        v.minor,
        v.bugfix,
        v.build,
        build_date(kind)
    )
}

/// The (made-up) build date of the simulated software, as the dashboard prints it.
#[must_use]
pub const fn build_date(kind: ControllerKind) -> &'static str {
    match kind {
        ControllerKind::Cb3 => "Sep 01 2023",
        ControllerKind::ESeries => "Mar 10 2024",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::ur::rtde::Value;
    use crate::frames::{Charger, Flange, Pose};
    use crate::sim::robot::UrModel;

    fn robot(kind: ControllerKind) -> Ur10 {
        let model = UrModel::for_controller(kind);
        let tcp: Pose<Flange, Charger> =
            Pose::from_position_rpy(Vector3::new(0.0, 0.0, 0.2), Vector3::zeros());
        Ur10::new(model, model.home_q(), tcp).unwrap()
    }

    /// The controller, the arm, the registers and a clock, stepped one cycle at a time.
    struct Rig {
        sw: ControllerSoftware,
        robot: Ur10,
        regs: RegisterStore,
        now_s: f64,
        period_s: f64,
        config: ScriptConfig,
    }

    impl Rig {
        fn new(kind: ControllerKind) -> Self {
            let config = ScriptConfig::for_rate(RegisterLayout::default(), kind.base_rate_hz())
                .unwrap()
                .with_watchdog_min_hz(5.0)
                .unwrap();
            Self {
                sw: ControllerSoftware::new(kind),
                robot: robot(kind),
                regs: RegisterStore::new(),
                now_s: 100.0,
                period_s: kind.period().as_secs_f64(),
                config,
            }
        }

        fn load(&mut self) -> Result<ProgramStarted, Refusal> {
            let text = self.config.render();
            self.sw.load_program(&text, &mut self.robot, self.now_s)
        }

        fn step(&mut self) -> ScriptOutputs {
            let out = self.sw.cycle(&self.regs, &mut self.robot, self.now_s);
            self.robot.step(self.period_s);
            self.now_s += self.period_s;
            out
        }

        /// Writes one input package: command, sequence, twist, acceleration.
        fn send(&self, cmd: ScriptCommand, seq: i32, twist: [f64; 6], a: f64) {
            let l = self.config.layout();
            let names = l.input_names();
            assert!(self.regs.write(&names[0], Value::Int32(cmd.code())));
            assert!(self.regs.write(&names[1], Value::Int32(seq)));
            for (i, v) in twist.iter().enumerate() {
                assert!(self.regs.write(&names[2 + i], Value::Double(*v)));
            }
            assert!(self.regs.write(&names[8], Value::Double(a)));
        }

        fn dash(&mut self, line: &str) -> String {
            self.sw.dashboard(line, &mut self.robot, self.now_s)
        }
    }

    const VZ: [f64; 6] = [0.0, 0.0, 0.02, 0.0, 0.0, 0.0];

    #[test]
    fn only_the_exact_control_script_is_accepted() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        let other = "def other():\n  textmsg(\"hi\")\nend\n";
        let e = rig.sw.load_program(other, &mut rig.robot, 0.0).unwrap_err();
        assert!(matches!(
            e,
            Refusal::NotTheControlScript(HeaderError::NotThisScript { .. })
        ));
        assert!(
            e.to_string().starts_with("compile_error_unknown_program:"),
            "{e}"
        );
        assert_eq!((e.line(), e.column()), (1, 1));

        let e = rig
            .sw
            .load_program("textmsg(1)\n", &mut rig.robot, 0.0)
            .unwrap_err();
        assert!(e.to_string().starts_with("syntax_error_on_line:1:"), "{e}");

        // The right header over an edited body: refused at the first differing line.
        let edited = rig.config.render().replace("stopl(2.0)", "stopl(0.1)");
        let Err(Refusal::TextDiffers { line, found, .. }) =
            rig.sw.load_program(&edited, &mut rig.robot, 0.0)
        else {
            panic!("an edited script must be refused");
        };
        assert!(found.contains("stopl(0.1)") && line > 2);
        assert!(rig.sw.program().is_none());

        // CRLF line ends and a missing final newline are the same program.
        let crlf = rig.config.render().replace('\n', "\r\n");
        assert!(
            rig.sw
                .load_program(crlf.trim_end(), &mut rig.robot, 0.0)
                .is_ok()
        );
        assert_eq!(rig.sw.program(), Some((script::PROGRAM_NAME, true)));
        assert_eq!(rig.sw.script_config(), Some(rig.config));
    }

    #[test]
    fn programs_need_a_running_arm_without_protective_stop_and_remote_control() {
        let mut rig = Rig::new(ControllerKind::ESeries);
        rig.robot.power_off();
        assert_eq!(
            rig.load(),
            Err(Refusal::RobotNotReady {
                mode: RobotMode::PowerOff
            })
        );
        rig.robot.power_on();
        assert_eq!(
            rig.load(),
            Err(Refusal::RobotNotReady {
                mode: RobotMode::Idle
            })
        );
        rig.robot.brake_release().unwrap();
        rig.robot.protective_stop();
        assert_eq!(rig.load(), Err(Refusal::ProtectiveStop));
        rig.now_s += 6.0;
        for _ in 0..800 {
            rig.robot.step(0.01);
        }
        rig.robot.unlock_protective_stop().unwrap();
        rig.sw.set_remote_control(false);
        let e = rig.load().unwrap_err();
        assert!(e.is_silent());
        assert_eq!(rig.dash("is in remote control"), "false");
        rig.sw.set_remote_control(true);
        assert_eq!(
            rig.load(),
            Ok(ProgramStarted {
                name: script::PROGRAM_NAME.into(),
                replaced: None
            })
        );
        // A second upload replaces the first, and says so.
        assert_eq!(
            rig.load().map(|s| s.replaced),
            Ok(Some(script::PROGRAM_NAME.into()))
        );
        assert!(matches!(
            rig.sw.last_stop().map(|s| &s.reason),
            Some(StopReason::Replaced { .. })
        ));
    }

    #[test]
    fn a_fresh_script_never_runs_the_command_already_in_the_registers() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.send(ScriptCommand::Speed, 41, VZ, 1.0);
        rig.load().unwrap();
        for _ in 0..20 {
            // The same package again and again: updates for the watchdog, no new sequence.
            rig.send(ScriptCommand::Speed, 41, VZ, 1.0);
            let out = rig.step();
            assert_eq!(out.status, ScriptStatus::Stale);
            assert_eq!(out.runtime_state, RuntimeState::Playing);
        }
        assert!(rig.robot.is_at_rest());
    }

    #[test]
    fn speed_commands_move_the_arm_and_are_acknowledged() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.load().unwrap();
        let mut last = rig.step();
        for seq in 1..=60 {
            rig.send(ScriptCommand::Speed, seq, VZ, 1.0);
            last = rig.step();
            assert_eq!(
                last.ack_sequence, seq,
                "one iteration per cycle at t = period"
            );
            assert_eq!(last.status, ScriptStatus::Speed);
        }
        let v = rig.robot.tcp_twist().linear_m_s;
        assert!((v.z - 0.02).abs() < 1e-6 && v.x.abs() < 1e-6, "{v:?}");
        assert!(last.program_running && last.heartbeat_s > 0.4);
        let mut snap = ControllerSnapshot::default();
        last.write_into(&mut snap);
        write_robot_state(&mut snap, &rig.robot);
        assert_eq!(snap.output_int_registers[24], 60);
        assert_eq!(snap.output_int_registers[25], ScriptStatus::Speed.code());
        assert_eq!(snap.runtime_state, 2);
        assert_eq!(snap.robot_status_bits, 3);
        assert!((snap.tcp_speed_base[2] - 0.02).abs() < 1e-6);

        // Stop with its deceleration: the arm comes to rest, the script keeps running.
        for seq in 61..=120 {
            rig.send(ScriptCommand::Stop, seq, [0.0; 6], 0.5);
            last = rig.step();
        }
        assert_eq!(last.status, ScriptStatus::Stop);
        assert!(rig.robot.is_at_rest());
        assert_eq!(last.runtime_state, RuntimeState::Playing);
    }

    #[test]
    fn a_sequence_that_stops_advancing_stops_the_arm_but_not_the_program() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.load().unwrap();
        for seq in 1..=30 {
            rig.send(ScriptCommand::Speed, seq, VZ, 1.0);
            rig.step();
        }
        let stale = rig.config.stale_cycles();
        let mut cycles_to_stale = None;
        for i in 1..=100 {
            rig.send(ScriptCommand::Speed, 30, VZ, 1.0);
            let out = rig.step();
            if out.status == ScriptStatus::Stale && cycles_to_stale.is_none() {
                cycles_to_stale = Some(i);
            }
            assert_eq!(out.runtime_state, RuntimeState::Playing);
        }
        assert_eq!(cycles_to_stale, Some(stale));
        assert!(rig.robot.is_at_rest());
        // A new sequence number moves it again.
        rig.send(ScriptCommand::Speed, 31, VZ, 1.0);
        assert_eq!(rig.step().status, ScriptStatus::Speed);
    }

    #[test]
    fn the_watchdog_stops_the_program_when_the_driver_goes_silent() {
        let mut rig = Rig::new(ControllerKind::ESeries);
        rig.load().unwrap();
        for seq in 1..=100 {
            rig.send(ScriptCommand::Speed, seq, VZ, 1.0);
            rig.step();
        }
        let silent_from_s = rig.now_s;
        let mut stop = None;
        for _ in 0..500 {
            let out = rig.step();
            if let Some(s) = out.stopped {
                stop = Some((s, rig.now_s));
                break;
            }
        }
        let (stop, at_s) = stop.expect("the watchdog trips");
        let StopReason::Watchdog {
            register, limit_s, ..
        } = &stop.reason
        else {
            panic!("{stop:?}");
        };
        assert_eq!(register, "input_int_register_25");
        assert!((limit_s - 0.2).abs() < 1e-12);
        let waited_s = at_s - silent_from_s;
        assert!(
            waited_s > 0.2 && waited_s < 0.2 + 3.0 * rig.period_s,
            "{waited_s}"
        );
        let out = rig.sw.outputs();
        assert_eq!(out.runtime_state, RuntimeState::Stopped);
        assert_eq!(out.status, ScriptStatus::NotRunning);
        assert!(!out.program_running);
        for _ in 0..100 {
            rig.step();
        }
        assert!(rig.robot.is_at_rest());
        // Writing again does not bring a stopped program back.
        rig.send(ScriptCommand::Speed, 500, VZ, 1.0);
        assert_eq!(rig.step().runtime_state, RuntimeState::Stopped);
    }

    #[test]
    fn a_protective_stop_ends_the_program_and_unlock_obeys_the_5_s_rule() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.load().unwrap();
        for seq in 1..=20 {
            rig.send(ScriptCommand::Speed, seq, VZ, 1.0);
            rig.step();
        }
        rig.robot.protective_stop();
        rig.send(ScriptCommand::Speed, 21, VZ, 1.0);
        let out = rig.step();
        assert_eq!(
            out.stopped.map(|s| s.reason),
            Some(StopReason::ProtectiveStop)
        );
        assert_eq!(rig.dash("safetymode"), "Safetymode: PROTECTIVE_STOP");
        assert_eq!(rig.dash("unlock protective stop"), UNLOCK_TOO_EARLY_REPLY);
        // 5 s of controller time later.
        for _ in 0..630 {
            rig.step();
        }
        assert_eq!(
            rig.dash("unlock protective stop"),
            "Protective stop releasing"
        );
        assert_eq!(rig.dash("safetymode"), "Safetymode: NORMAL");
        assert_eq!(rig.dash("running"), "Program running: false");
        assert_eq!(
            rig.dash("play"),
            "Failed to execute: play",
            "needs a re-upload"
        );
        rig.load().unwrap();
        assert_eq!(rig.dash("running"), "Program running: true");
    }

    #[test]
    fn speedl_with_a_longer_t_runs_one_iteration_per_t() {
        let mut rig = Rig::new(ControllerKind::ESeries);
        let l = RegisterLayout::default();
        rig.config = ScriptConfig::new(l, 5.0, 10, 3.0 * 0.002, 2.0).unwrap();
        rig.load().unwrap();
        rig.step();
        let mut acks = Vec::new();
        for seq in 1..=9 {
            rig.send(ScriptCommand::Speed, seq, VZ, 1.0);
            acks.push(rig.step().ack_sequence);
        }
        // New numbers are taken only every third cycle.
        assert_eq!(acks, [1, 1, 1, 4, 4, 4, 7, 7, 7]);
    }

    #[test]
    fn bad_commands_and_runtime_errors() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.load().unwrap();
        rig.step();
        rig.send(ScriptCommand::Speed, 1, VZ, 0.0);
        assert_eq!(
            rig.step().status,
            ScriptStatus::BadCommand,
            "no acceleration"
        );
        rig.send(ScriptCommand::Speed, 2, VZ, f64::NAN);
        assert_eq!(rig.step().status, ScriptStatus::BadCommand);
        assert!(rig.regs.write("input_int_register_24", Value::Int32(9)));
        assert!(rig.regs.write("input_int_register_25", Value::Int32(3)));
        assert_eq!(rig.step().status, ScriptStatus::BadCommand, "unknown code");
        rig.send(ScriptCommand::Idle, 4, [0.0; 6], 0.0);
        assert_eq!(rig.step().status, ScriptStatus::Idle);
        // A NaN twist is a runtime error in speedl: the program stops.
        rig.send(ScriptCommand::Speed, 5, [f64::NAN; 6], 1.0);
        let out = rig.step();
        assert!(matches!(
            out.stopped.map(|s| s.reason),
            Some(StopReason::RuntimeError { .. })
        ));
        assert_eq!(out.runtime_state, RuntimeState::Stopped);
    }

    #[test]
    fn dashboard_replies_are_the_controllers_texts() {
        let mut rig = Rig::new(ControllerKind::ESeries);
        rig.robot.power_off();
        assert_eq!(rig.dash("robotmode"), "Robotmode: POWER_OFF");
        assert_eq!(rig.dash("brake release"), "Brake releasing");
        assert_eq!(rig.dash("robotmode"), "Robotmode: POWER_OFF", "not powered");
        assert_eq!(rig.dash("power on"), "Powering on");
        assert_eq!(rig.dash("robotmode"), "Robotmode: IDLE");
        assert_eq!(rig.dash("Brake Release\r"), "Brake releasing");
        assert_eq!(rig.dash("robotmode"), "Robotmode: RUNNING");
        assert_eq!(rig.dash("safetymode"), "Safetymode: NORMAL");
        assert_eq!(rig.dash("close safety popup"), "closing safety popup");
        assert_eq!(rig.dash("close popup"), "closing popup");
        assert_eq!(
            rig.dash("PolyscopeVersion"),
            "URSoftware 5.15.2.124513 (Mar 10 2024)"
        );
        assert_eq!(rig.dash("is in remote control"), "true");
        assert_eq!(rig.dash("running"), "Program running: false");
        assert_eq!(rig.dash("pause"), "Failed to execute: pause");
        assert_eq!(rig.dash("play"), "Failed to execute: play");
        rig.load().unwrap();
        assert_eq!(rig.dash("pause"), "Pausing program");
        assert_eq!(rig.dash("running"), "Program running: false");
        assert_eq!(rig.sw.outputs().runtime_state, RuntimeState::Paused);
        assert_eq!(rig.dash("play"), "Starting program");
        assert_eq!(rig.dash("running"), "Program running: true");
        assert_eq!(rig.dash("stop"), "Stopped");
        assert_eq!(rig.dash("running"), "Program running: false");
        assert_eq!(rig.dash("stop"), "Stopped");
        assert_eq!(rig.dash("power off"), "Powering off");
        assert_eq!(rig.dash("quit"), "Disconnected");
        assert_eq!(rig.dash("fly away"), "could not understand: 'fly away'");
        let mut cb3 = Rig::new(ControllerKind::Cb3);
        assert_eq!(
            cb3.dash("is in remote control"),
            "could not understand: 'is in remote control'"
        );
        assert!(
            cb3.dash("PolyscopeVersion")
                .starts_with("URSoftware 3.15.8.")
        );
    }

    #[test]
    fn a_stop_by_request_is_reported_with_the_next_cycle() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.load().unwrap();
        rig.step();
        assert_eq!(rig.dash("stop"), "Stopped");
        let out = rig.step();
        assert_eq!(
            out.stopped.map(|s| s.reason),
            Some(StopReason::DashboardStop)
        );
        assert_eq!(rig.step().stopped, None, "once");
    }

    #[test]
    fn power_off_while_playing_stops_the_program() {
        let mut rig = Rig::new(ControllerKind::Cb3);
        rig.load().unwrap();
        rig.step();
        rig.robot.power_off();
        let out = rig.step();
        assert_eq!(
            out.stopped.map(|s| s.reason),
            Some(StopReason::RobotNotRunning {
                mode: RobotMode::PowerOff
            })
        );
    }
}
