//! The RTDE client: one task owns the TCP connection; callers hold a cheap [`RtdeHandle`].
//!
//! Shape from `tokio-rs/mini-redis` `src/clients/buffered_client.rs` (one task owns the
//! connection, commands go in over a channel with a `oneshot` for the reply); the setup
//! sequence from `UniversalRobots/Universal_Robots_Client_Library`
//! `src/rtde/rtde_client.cpp` (`setupCommunication`):
//!
//! 1. TCP connect (bounded by [`RtdeConfig::connect_timeout`]), `TCP_NODELAY`.
//! 2. `V` 2; if refused, `V` 1; if refused too, [`RtdeError::NegotiationRefused`].
//! 3. `v`: the controller version. Below major 5 (CB3) outputs go at 125 Hz, from 5 on
//!    (e-Series) at 500 Hz — the controllers' own cycle rates.
//! 4. `O`: [`state::output_names`] (the supervisor's state, the script's acknowledgement
//!    registers, any extra names). `NOT_FOUND` is [`RtdeError::NotFound`]; a type other
//!    than the driver expects is [`RtdeError::TypeMismatch`].
//! 5. `I`: [`RegisterLayout::input_names`]. `IN_USE` is [`RtdeError::InUse`].
//! 6. `S`, then the first data package (proof that the stream runs), then one input
//!    package with [`ScriptCommand::Idle`], zero speeds and sequence 0, so the registers
//!    never hold an old command from a previous connection.
//!
//! While waiting for an answer, text messages are logged and data packages skipped (the
//! controller may be streaming already, `rtde.py` `__recv` skips the same way).
//!
//! # Running
//! The task publishes every output package as a typed [`RobotState`] on a
//! `tokio::sync::watch` (newest only: a slow reader skips, it never slows the task), counts
//! packages and the gaps in the controller's timestamps, and writes commands. While
//! streaming, no package within the receive timeout (default
//! [`RtdeConfig::receive_timeout_periods`] output periods) is a link failure.
//!
//! # Keepalive
//! The control script guards itself with `rtde_set_watchdog` on the sequence register: if
//! no input package rewrites it for 1/min_hz (100 ms by default), the program stops.
//! Between phases the supervisor sends nothing (zeroing, charging, waiting for a
//! session), so with every output package the task writes the last input package again
//! once [`RtdeConfig::keepalive`] (20 ms) has passed without a write — as UR's own external
//! control keeps its link alive. The sequence number is not advanced, so a repeated
//! `Speed` is exactly what the script's stale count stops within a few cycles: the
//! watchdog answers for the link and the process (they carry the keepalive), the stale
//! count for a control loop that stopped commanding.
//!
//! # Failures
//! Link failures ([`RtdeError`]) are kept apart from what the robot says: modes, safety
//! and protective stops are [`RobotState`], interpreted by the supervisor. On any link
//! failure the task records the error on the handle ([`RtdeHandle::fault`]), fails every
//! waiting caller with it, closes the state channel (so `changed()` returns at once) and
//! ends. It never reconnects itself: [`connect_with_retry`] is the separate policy, and a
//! new connection starts from `Idle` (above), never from the last command.
//!
//! Every wait uses tokio's clock (`tokio::time`), so `start_paused` tests can drive it.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::{Instant, sleep_until};
use tokio_util::sync::CancellationToken;

use crate::drivers::link::{self, LinkError};
use crate::frames::{Base, Twist};

use super::codec::{
    CodecError, ControllerVersion, FrameDecoder, Malformed, MessageLevel, PackageType,
    ProtocolVersion, RawPackage, Recipe, Reply, Request, SetupAnswer,
};
use super::registers::{RegisterLayout, ScriptCommand};
use super::state::{self, RobotState};
use super::value::{Value, ValueType};
use super::variables::Direction;

/// Output frequency for CB3 controllers (Hz).
pub const CB3_FREQUENCY_HZ: f64 = 125.0;
/// Output frequency for e-Series controllers (Hz).
pub const E_SERIES_FREQUENCY_HZ: f64 = 500.0;

/// How the driver connects and when it gives up.
#[derive(Debug, Clone)]
pub struct RtdeConfig {
    /// Bound on the TCP connect.
    pub connect_timeout: Duration,
    /// Bound on each setup answer and on each write (`rtde.py` uses 1 s).
    pub reply_timeout: Duration,
    /// While streaming, no package for this many output periods is a link failure.
    pub receive_timeout_periods: u32,
    /// An explicit receive timeout instead of the periods above.
    pub receive_timeout: Option<Duration>,
    /// The registers shared with the control script.
    pub registers: RegisterLayout,
    /// Output frequency; `None` chooses from the controller version (125 / 500 Hz).
    pub frequency_hz: Option<f64>,
    /// More output names to stream; their values land in [`RobotState::extra`].
    pub extra_outputs: Vec<String>,
    /// With no command for this long, the last input package is written again (module
    /// docs, "Keepalive"). Keep it well below the script's watchdog period (100 ms).
    pub keepalive: Duration,
}

impl Default for RtdeConfig {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(2),
            reply_timeout: Duration::from_secs(1),
            receive_timeout_periods: 50,
            receive_timeout: None,
            registers: RegisterLayout::default(),
            frequency_hz: None,
            extra_outputs: Vec::new(),
            keepalive: Duration::from_millis(20),
        }
    }
}

/// What the connection agreed on.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionInfo {
    /// The controller's address.
    pub addr: SocketAddr,
    /// The protocol in use.
    pub protocol: ProtocolVersion,
    /// The controller software version.
    pub controller_version: ControllerVersion,
    /// The output frequency asked for (Hz).
    pub frequency_hz: f64,
    /// The receive timeout in force.
    pub receive_timeout: Duration,
    /// The output recipe (id 0 in protocol v1, which has none).
    pub output_recipe: Recipe,
    /// The input recipe.
    pub input_recipe: Recipe,
}

/// Counters of one connection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtdeStats {
    /// Output packages received.
    pub packages: u64,
    /// Packages the controller's timestamps say were skipped (a gap of more than 1.5
    /// periods counts the periods in between).
    pub missed: u64,
    /// Gaps (each counts once, however long).
    pub gaps: u64,
    /// Packages ignored: unknown types, data of another recipe, unsolicited answers.
    pub ignored: u64,
    /// Input packages written.
    pub commands_sent: u64,
}

#[derive(Debug, Default)]
struct Counters {
    packages: AtomicU64,
    missed: AtomicU64,
    gaps: AtomicU64,
    ignored: AtomicU64,
    commands_sent: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> RtdeStats {
        RtdeStats {
            packages: self.packages.load(Ordering::Relaxed),
            missed: self.missed.load(Ordering::Relaxed),
            gaps: self.gaps.load(Ordering::Relaxed),
            ignored: self.ignored.load(Ordering::Relaxed),
            commands_sent: self.commands_sent.load(Ordering::Relaxed),
        }
    }

    fn bump(counter: &AtomicU64, by: u64) {
        counter.fetch_add(by, Ordering::Relaxed);
    }
}

/// Errors of the RTDE driver: the link and the protocol, never the robot's state.
#[derive(Debug, Clone, Error)]
pub enum RtdeError {
    /// The connection failed: connect, close, I/O or a write that did not finish.
    #[error("RTDE: {0}")]
    Link(#[from] LinkError),
    /// No output package while streaming.
    #[error("no RTDE package for {waited:?} (one was due every {period:?})")]
    ReceiveTimeout {
        /// How long the driver waited.
        waited: Duration,
        /// The output period.
        period: Duration,
    },
    /// No answer to a request.
    #[error("no answer to RTDE request '{request}' within {timeout:?}")]
    ReplyTimeout {
        /// The request's type letter.
        request: char,
        /// The bound.
        timeout: Duration,
    },
    /// Bytes that are not RTDE.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// Neither protocol 2 nor 1 was accepted.
    #[error("the controller refused RTDE protocol versions 2 and 1")]
    NegotiationRefused,
    /// A variable the controller does not know.
    #[error("the controller does not know {direction} variable {name:?}", direction = direction.name())]
    NotFound {
        /// The name.
        name: String,
        /// Input or output.
        direction: Direction,
    },
    /// An input another client (or a fieldbus adapter) owns.
    #[error("input variable {name:?} is owned by another RTDE client or adapter")]
    InUse {
        /// The name.
        name: String,
    },
    /// The controller's type differs from the driver's.
    #[error("the controller says {name:?} is {actual}, the driver needs {expected}")]
    TypeMismatch {
        /// The name.
        name: String,
        /// The driver's type.
        expected: ValueType,
        /// The controller's.
        actual: ValueType,
    },
    /// A setup answer with the wrong number of entries.
    #[error("the controller answered {answers} types for {names} {direction} variables", direction = direction.name())]
    AnswerCount {
        /// Input or output.
        direction: Direction,
        /// Names asked for.
        names: usize,
        /// Entries answered.
        answers: usize,
    },
    /// A recipe refused without naming a variable (recipe id 0).
    #[error("the controller refused the {direction} recipe (recipe id 0)", direction = direction.name())]
    RecipeRefused {
        /// Input or output.
        direction: Direction,
    },
    /// `S` answered 0.
    #[error("the controller refused to start synchronisation")]
    StartRefused,
    /// `P` answered 0.
    #[error("the controller refused to pause synchronisation")]
    PauseRefused,
    /// A configured frequency this controller cannot stream.
    #[error(
        "output frequency {requested_hz} Hz is outside (0, {max_hz}] Hz for controller {version}"
    )]
    InvalidFrequency {
        /// Asked for.
        requested_hz: f64,
        /// The controller's maximum.
        max_hz: f64,
        /// The controller.
        version: ControllerVersion,
    },
    /// A command while synchronisation is paused (inputs are only sent while started,
    /// as `rtde.py` `send` does).
    #[error("synchronisation is paused: start it before sending commands")]
    NotStreaming,
    /// A command with a value that must not reach the robot.
    #[error("refused command: {what} is {value}, {rule}")]
    InvalidCommand {
        /// Which value.
        what: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        rule: &'static str,
    },
    /// Stopped by the caller.
    #[error("cancelled")]
    Cancelled,
    /// The driver task is gone without a recorded fault (all handles were closed).
    #[error("the RTDE driver task has stopped")]
    DriverStopped,
}

impl RtdeError {
    /// Whether this is a failure of the link or the protocol (as opposed to a refused
    /// command or a cancellation).
    #[must_use]
    pub const fn is_link_failure(&self) -> bool {
        !matches!(
            self,
            Self::NotStreaming | Self::InvalidCommand { .. } | Self::Cancelled
        )
    }

    /// Whether trying again later can help: the network, timeouts, a controller that
    /// closed or garbled the stream, an input another client still holds. Not: unknown
    /// variables, type or frequency mismatches, refused protocol versions.
    #[must_use]
    pub const fn is_retryable(&self) -> bool {
        matches!(
            self,
            Self::Link(_)
                | Self::ReceiveTimeout { .. }
                | Self::ReplyTimeout { .. }
                | Self::Codec(_)
                | Self::InUse { .. }
                | Self::RecipeRefused { .. }
                | Self::StartRefused
                | Self::DriverStopped
        )
    }
}

impl From<Malformed> for RtdeError {
    fn from(m: Malformed) -> Self {
        Self::Codec(CodecError::Malformed(m))
    }
}

/// The link as the handle sees it.
#[derive(Debug, Clone)]
pub enum LinkStatus {
    /// Connected and set up.
    Up,
    /// Failed; the task has ended.
    Failed(RtdeError),
    /// Closed on purpose (all handles dropped or [`RtdeHandle::shutdown`]).
    Closed,
}

/// The values one input package carries.
#[derive(Debug, Clone, Copy, PartialEq)]
struct InputCommand {
    command: ScriptCommand,
    sequence: i32,
    twist_base: [f64; 6],
    accel_m_s2: f64,
}

/// Right after every (re)connection: no motion, sequence 0 (the registers keep their last
/// values across connections).
const IDLE: InputCommand = InputCommand {
    command: ScriptCommand::Idle,
    sequence: 0,
    twist_base: [0.0; 6],
    accel_m_s2: 0.0,
};

/// Where the task sends a caller's result.
type Responder = oneshot::Sender<Result<(), RtdeError>>;

#[derive(Debug)]
enum Command {
    Input(InputCommand, Responder),
    Start(Responder),
    Pause(Responder),
    Shutdown(Responder),
}

/// A cheap, cloneable handle to the RTDE task.
#[derive(Debug, Clone)]
pub struct RtdeHandle {
    commands: mpsc::Sender<Command>,
    state: watch::Receiver<RobotState>,
    link: watch::Receiver<LinkStatus>,
    info: Arc<SessionInfo>,
    counters: Arc<Counters>,
}

impl RtdeHandle {
    /// A receiver of the newest state (`changed()` fails once the link is down).
    #[must_use]
    pub fn state(&self) -> watch::Receiver<RobotState> {
        self.state.clone()
    }

    /// The newest state.
    #[must_use]
    pub fn latest(&self) -> RobotState {
        self.state.borrow().clone()
    }

    /// What the connection agreed on.
    #[must_use]
    pub fn info(&self) -> &SessionInfo {
        &self.info
    }

    /// The connection's counters.
    #[must_use]
    pub fn stats(&self) -> RtdeStats {
        self.counters.snapshot()
    }

    /// The link failure, once there is one.
    #[must_use]
    pub fn fault(&self) -> Option<RtdeError> {
        match &*self.link.borrow() {
            LinkStatus::Failed(e) => Some(e.clone()),
            LinkStatus::Up | LinkStatus::Closed => None,
        }
    }

    /// A receiver of the link status.
    #[must_use]
    pub fn link(&self) -> watch::Receiver<LinkStatus> {
        self.link.clone()
    }

    /// Waits until the link is no longer up and returns its status.
    pub async fn closed(&self) -> LinkStatus {
        let mut link = self.link.clone();
        let status = link
            .wait_for(|s| !matches!(s, LinkStatus::Up))
            .await
            .map(|s| s.clone());
        status.unwrap_or(LinkStatus::Closed)
    }

    /// Asks the script for `speedl(twist_base, accel_m_s2)`; returns once written.
    ///
    /// # Errors
    /// [`RtdeError::InvalidCommand`] for a non-finite twist or a non-positive or
    /// non-finite acceleration (nothing is sent); [`RtdeError::NotStreaming`] while
    /// paused; the link's failure.
    pub async fn send_speed(
        &self,
        sequence: i32,
        twist_base: &Twist<Base>,
        accel_m_s2: f64,
    ) -> Result<(), RtdeError> {
        let l = twist_base.linear_m_s;
        let w = twist_base.angular_rad_s;
        let twist = [l.x, l.y, l.z, w.x, w.y, w.z];
        if let Some(bad) = twist.iter().find(|v| !v.is_finite()) {
            return Err(RtdeError::InvalidCommand {
                what: "a twist component",
                value: *bad,
                rule: "it must be finite",
            });
        }
        check_accel(accel_m_s2)?;
        self.input(InputCommand {
            command: ScriptCommand::Speed,
            sequence,
            twist_base: twist,
            accel_m_s2,
        })
        .await
    }

    /// Asks the script for `stopl(decel_m_s2)`; returns once written.
    ///
    /// # Errors
    /// As [`Self::send_speed`].
    pub async fn send_stop(&self, sequence: i32, decel_m_s2: f64) -> Result<(), RtdeError> {
        check_accel(decel_m_s2)?;
        self.input(InputCommand {
            command: ScriptCommand::Stop,
            sequence,
            twist_base: [0.0; 6],
            accel_m_s2: decel_m_s2,
        })
        .await
    }

    /// Pauses synchronisation (no output packages, no receive timeout) and waits for the
    /// controller's answer. Pausing twice is fine.
    ///
    /// # Errors
    /// [`RtdeError::PauseRefused`], or the link's failure.
    pub async fn pause(&self) -> Result<(), RtdeError> {
        self.call(Command::Pause).await
    }

    /// Starts synchronisation again and waits for the controller's answer.
    ///
    /// # Errors
    /// [`RtdeError::StartRefused`], or the link's failure.
    pub async fn start(&self) -> Result<(), RtdeError> {
        self.call(Command::Start).await
    }

    /// Closes the connection (after a `P`), for every clone of the handle.
    ///
    /// # Errors
    /// The link's failure, if it had failed already.
    pub async fn shutdown(&self) -> Result<(), RtdeError> {
        self.call(Command::Shutdown).await
    }

    async fn input(&self, cmd: InputCommand) -> Result<(), RtdeError> {
        self.call(|reply| Command::Input(cmd, reply)).await
    }

    async fn call(&self, make: impl FnOnce(Responder) -> Command) -> Result<(), RtdeError> {
        let (tx, rx) = oneshot::channel();
        if self.commands.send(make(tx)).await.is_err() {
            return Err(self.gone());
        }
        rx.await.unwrap_or_else(|_| Err(self.gone()))
    }

    fn gone(&self) -> RtdeError {
        self.fault().unwrap_or(RtdeError::DriverStopped)
    }
}

fn check_accel(a: f64) -> Result<(), RtdeError> {
    if a.is_finite() && a > 0.0 {
        Ok(())
    } else {
        Err(RtdeError::InvalidCommand {
            what: "the acceleration (m/s²)",
            value: a,
            rule: "it must be finite and positive",
        })
    }
}

/// The socket with its decoder: request/answer during setup, reads in the task.
struct Link {
    stream: TcpStream,
    addr: SocketAddr,
    decoder: FrameDecoder,
    inbox: VecDeque<RawPackage>,
    /// A framing error, reported once the packages before it are handled.
    broken: Option<Malformed>,
    read_buf: Vec<u8>,
    write_buf: Vec<u8>,
    protocol: ProtocolVersion,
    reply_timeout: Duration,
}

impl Link {
    fn new(stream: TcpStream, addr: SocketAddr, reply_timeout: Duration) -> Self {
        Self {
            addr,
            stream,
            decoder: FrameDecoder::new(),
            inbox: VecDeque::new(),
            broken: None,
            read_buf: vec![0; 8192],
            write_buf: Vec::with_capacity(256),
            // Both sides speak v1 until a version is agreed (module docs of `codec`).
            protocol: ProtocolVersion::V1,
            reply_timeout,
        }
    }

    async fn send(&mut self, req: &Request) -> Result<(), RtdeError> {
        self.write_buf.clear();
        req.encode(self.protocol, &mut self.write_buf)?;
        Ok(link::write_all(
            &mut self.stream,
            self.addr,
            &self.write_buf,
            self.reply_timeout,
        )
        .await?)
    }

    /// The next package; cancel-safe (a read either completes or takes nothing).
    async fn recv(&mut self) -> Result<RawPackage, RtdeError> {
        loop {
            if let Some(p) = self.inbox.pop_front() {
                return Ok(p);
            }
            if let Some(e) = &self.broken {
                return Err(e.clone().into());
            }
            let n = self
                .stream
                .read(&mut self.read_buf)
                .await
                .map_err(|e| LinkError::from_io(self.addr, "reading", e))?;
            if n == 0 {
                return Err(LinkError::Closed {
                    peer: self.addr.into(),
                    during: "reading",
                }
                .into());
            }
            let mut out = Vec::new();
            let decoded = self.decoder.decode(&self.read_buf[..n], &mut out);
            self.inbox.extend(out);
            if let Err(e) = decoded {
                // The packages before the bad header go first; the error is final.
                self.broken = Some(e);
            }
        }
    }

    /// Sends `req` and waits for the answer of the same type, skipping data packages and
    /// logging text messages.
    async fn request(&mut self, req: &Request, counters: &Counters) -> Result<Reply, RtdeError> {
        self.send(req).await?;
        let kind = req.package_type();
        let deadline = Instant::now() + self.reply_timeout;
        loop {
            let raw = match tokio::time::timeout_at(deadline, self.recv()).await {
                Ok(r) => r?,
                Err(_) => {
                    return Err(RtdeError::ReplyTimeout {
                        request: kind.letter(),
                        timeout: self.reply_timeout,
                    });
                }
            };
            match Reply::parse(&raw, self.protocol) {
                Ok(Reply::TextMessage(m)) => log_message(&m),
                Ok(reply) if reply.package_type() == kind => return Ok(reply),
                Ok(_) | Err(Malformed::UnknownType { .. }) => {
                    Counters::bump(&counters.ignored, 1);
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
}

fn log_message(m: &super::codec::TextMessage) {
    match m.level {
        MessageLevel::Exception | MessageLevel::Error => {
            tracing::error!(source = %m.source, "RTDE controller: {}", m.message);
        }
        MessageLevel::Warning => {
            tracing::warn!(source = %m.source, "RTDE controller: {}", m.message);
        }
        MessageLevel::Info | MessageLevel::Other(_) => {
            tracing::info!(source = %m.source, "RTDE controller: {}", m.message);
        }
    }
}

/// Checks a setup answer against the names asked for and, where given, the types needed.
fn check_answers(
    direction: Direction,
    names: &[String],
    answers: &[SetupAnswer],
    required: &[ValueType],
) -> Result<Vec<ValueType>, RtdeError> {
    let mut types = Vec::with_capacity(names.len());
    for (i, (name, answer)) in names.iter().zip(answers).enumerate() {
        match *answer {
            SetupAnswer::NotFound => {
                return Err(RtdeError::NotFound {
                    name: name.clone(),
                    direction,
                });
            }
            SetupAnswer::InUse => return Err(RtdeError::InUse { name: name.clone() }),
            SetupAnswer::Type(actual) => {
                if let Some(&expected) = required.get(i).filter(|&&t| t != actual) {
                    return Err(RtdeError::TypeMismatch {
                        name: name.clone(),
                        expected,
                        actual,
                    });
                }
                types.push(actual);
            }
        }
    }
    if answers.len() != names.len() {
        return Err(RtdeError::AnswerCount {
            direction,
            names: names.len(),
            answers: answers.len(),
        });
    }
    Ok(types)
}

/// Connects, negotiates, sets up both recipes, starts streaming and spawns the task.
///
/// # Errors
/// Any [`RtdeError`] of the setup (module docs).
pub async fn connect(addr: SocketAddr, config: &RtdeConfig) -> Result<RtdeHandle, RtdeError> {
    let stream = link::connect(addr, config.connect_timeout).await?;
    let counters = Arc::new(Counters::default());
    let mut link = Link::new(stream, addr, config.reply_timeout);

    // 1. Protocol: 2, else 1.
    let mut agreed = None;
    for version in [ProtocolVersion::V2, ProtocolVersion::V1] {
        let req = Request::RequestProtocolVersion {
            version: version.as_u16(),
        };
        if let Reply::ProtocolVersion { accepted: true } = link.request(&req, &counters).await? {
            agreed = Some(version);
            break;
        }
    }
    link.protocol = agreed.ok_or(RtdeError::NegotiationRefused)?;

    // 2. Controller version and frequency. (`request` returns only answers of the
    // request's own type, so the `else` branches here and below cannot be taken.)
    let Reply::UrcontrolVersion(version) = link
        .request(&Request::GetUrcontrolVersion, &counters)
        .await?
    else {
        return Err(RtdeError::DriverStopped);
    };
    let max_hz = if version.is_e_series() {
        E_SERIES_FREQUENCY_HZ
    } else {
        CB3_FREQUENCY_HZ
    };
    let frequency_hz = config.frequency_hz.unwrap_or(max_hz);
    if !(frequency_hz > 0.0 && frequency_hz <= max_hz) {
        return Err(RtdeError::InvalidFrequency {
            requested_hz: frequency_hz,
            max_hz,
            version,
        });
    }

    // 3. Outputs.
    let out_names = state::output_names(&config.registers, &config.extra_outputs);
    let req = Request::SetupOutputs {
        frequency_hz: Some(frequency_hz),
        names: out_names.clone(),
    };
    let Reply::SetupOutputs { recipe_id, answers } = link.request(&req, &counters).await? else {
        return Err(RtdeError::DriverStopped);
    };
    let types = check_answers(
        Direction::Output,
        &out_names,
        &answers,
        &state::required_output_types(),
    )?;
    if recipe_id == Some(0) {
        return Err(RtdeError::RecipeRefused {
            direction: Direction::Output,
        });
    }
    let output_recipe = Recipe::new(recipe_id.unwrap_or(0), out_names, types)?;

    // 4. Inputs.
    let in_names = config.registers.input_names();
    let mut in_types = vec![ValueType::Int32; 2];
    in_types.extend([ValueType::Double; 7]);
    let req = Request::SetupInputs {
        names: in_names.clone(),
    };
    let Reply::SetupInputs { recipe_id, answers } = link.request(&req, &counters).await? else {
        return Err(RtdeError::DriverStopped);
    };
    let types = check_answers(Direction::Input, &in_names, &answers, &in_types)?;
    if recipe_id == 0 {
        return Err(RtdeError::RecipeRefused {
            direction: Direction::Input,
        });
    }
    let input_recipe = Recipe::new(recipe_id, in_names, types)?;

    // 5. Start, first package, neutral command.
    if let Reply::Start { accepted: false } = link.request(&Request::Start, &counters).await? {
        return Err(RtdeError::StartRefused);
    }
    let period = Duration::from_secs_f64(1.0 / frequency_hz);
    let receive_timeout = config
        .receive_timeout
        .unwrap_or(period * config.receive_timeout_periods.max(1));
    let mut actor = Actor {
        link,
        output_recipe: output_recipe.clone(),
        input_recipe: input_recipe.clone(),
        values: Vec::new(),
        state_tx: None,
        counters: counters.clone(),
        period,
        receive_timeout,
        streaming: true,
        last_rx: Instant::now(),
        last_timestamp_s: None,
        pending: VecDeque::new(),
        last_input: IDLE,
        last_write: Instant::now(),
        keepalive: config.keepalive,
    };
    let first = actor.first_state().await?;
    actor.write_input(&IDLE).await?;

    let (state_tx, state_rx) = watch::channel(first);
    actor.state_tx = Some(state_tx);
    let (link_tx, link_rx) = watch::channel(LinkStatus::Up);
    let (cmd_tx, cmd_rx) = mpsc::channel(16);
    let info = Arc::new(SessionInfo {
        addr,
        protocol: actor.link.protocol,
        controller_version: version,
        frequency_hz,
        receive_timeout,
        output_recipe,
        input_recipe,
    });
    tokio::spawn(actor.run(cmd_rx, link_tx));
    Ok(RtdeHandle {
        commands: cmd_tx,
        state: state_rx,
        link: link_rx,
        info,
        counters,
    })
}

/// The task that owns the connection.
struct Actor {
    link: Link,
    output_recipe: Recipe,
    input_recipe: Recipe,
    values: Vec<Value>,
    state_tx: Option<watch::Sender<RobotState>>,
    counters: Arc<Counters>,
    period: Duration,
    receive_timeout: Duration,
    streaming: bool,
    last_rx: Instant,
    last_timestamp_s: Option<f64>,
    /// Callers waiting for `S`/`P` answers, in the order sent, with their deadline.
    pending: VecDeque<(PackageType, Responder, Instant)>,
    /// The last input package written, and when: the keepalive writes it again.
    last_input: InputCommand,
    last_write: Instant,
    keepalive: Duration,
}

enum Event {
    Package(Result<RawPackage, RtdeError>),
    Command(Option<Command>),
    ReceiveTimeout,
    ReplyTimeout(char),
}

impl Actor {
    /// Waits for the first data package after `S`.
    async fn first_state(&mut self) -> Result<RobotState, RtdeError> {
        let deadline = Instant::now() + self.receive_timeout.max(self.link.reply_timeout);
        loop {
            let raw = match tokio::time::timeout_at(deadline, self.link.recv()).await {
                Ok(r) => r?,
                Err(_) => {
                    return Err(RtdeError::ReceiveTimeout {
                        waited: self.receive_timeout.max(self.link.reply_timeout),
                        period: self.period,
                    });
                }
            };
            if let Some(state) = self.on_package(&raw)? {
                return Ok(state);
            }
        }
    }

    /// Handles one package; a data package of the output recipe becomes a state.
    fn on_package(&mut self, raw: &RawPackage) -> Result<Option<RobotState>, RtdeError> {
        let reply = match Reply::parse(raw, self.link.protocol) {
            Ok(r) => r,
            Err(Malformed::UnknownType { .. }) => {
                Counters::bump(&self.counters.ignored, 1);
                return Ok(None);
            }
            Err(e) => return Err(e.into()),
        };
        match reply {
            Reply::Data { recipe_id, payload } => {
                if recipe_id.is_some_and(|id| id != self.output_recipe.id()) {
                    Counters::bump(&self.counters.ignored, 1);
                    return Ok(None);
                }
                let now = Instant::now();
                self.output_recipe.decode_into(&payload, &mut self.values)?;
                let state = RobotState::from_values(&self.values, now)?;
                self.count(state.controller_time_s);
                self.last_rx = now;
                Ok(Some(state))
            }
            Reply::TextMessage(m) => {
                log_message(&m);
                Ok(None)
            }
            Reply::Start { accepted } => {
                if self.answer(PackageType::Start, accepted, RtdeError::StartRefused) && accepted {
                    self.streaming = true;
                    self.last_rx = Instant::now();
                }
                Ok(None)
            }
            Reply::Pause { accepted } => {
                if self.answer(PackageType::Pause, accepted, RtdeError::PauseRefused) && accepted {
                    self.streaming = false;
                }
                Ok(None)
            }
            _ => {
                Counters::bump(&self.counters.ignored, 1);
                Ok(None)
            }
        }
    }

    /// Resolves the oldest caller waiting for `kind`; false if none was.
    fn answer(&mut self, kind: PackageType, accepted: bool, refusal: RtdeError) -> bool {
        let Some(i) = self.pending.iter().position(|(k, ..)| *k == kind) else {
            Counters::bump(&self.counters.ignored, 1);
            return false;
        };
        if let Some((_, reply, _)) = self.pending.remove(i) {
            let _ = reply.send(if accepted { Ok(()) } else { Err(refusal) });
        }
        true
    }

    fn count(&mut self, t_s: f64) {
        Counters::bump(&self.counters.packages, 1);
        if let Some(prev) = self.last_timestamp_s {
            let periods = (t_s - prev) / self.period.as_secs_f64();
            if periods > 1.5 {
                Counters::bump(&self.counters.gaps, 1);
                // Saturating float-to-int: a huge jump counts as u64::MAX, not a panic.
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                let missed = (periods.round() - 1.0) as u64;
                Counters::bump(&self.counters.missed, missed);
            }
        }
        self.last_timestamp_s = Some(t_s);
    }

    async fn write_input(&mut self, cmd: &InputCommand) -> Result<(), RtdeError> {
        let mut values = Vec::with_capacity(9);
        values.push(Value::Int32(cmd.command.code()));
        values.push(Value::Int32(cmd.sequence));
        values.extend(cmd.twist_base.map(Value::Double));
        values.push(Value::Double(cmd.accel_m_s2));
        let mut payload = Vec::with_capacity(self.input_recipe.packed_len());
        self.input_recipe.encode(&values, &mut payload)?;
        self.link
            .send(&Request::Data {
                recipe_id: self.input_recipe.id(),
                payload,
            })
            .await?;
        Counters::bump(&self.counters.commands_sent, 1);
        self.last_input = *cmd;
        self.last_write = Instant::now();
        Ok(())
    }

    async fn run(
        mut self,
        mut commands: mpsc::Receiver<Command>,
        link_tx: watch::Sender<LinkStatus>,
    ) {
        let status = match self.serve(&mut commands).await {
            Ok(()) => LinkStatus::Closed,
            Err(e) => {
                tracing::warn!(addr = ?self.link.stream.peer_addr().ok(), "RTDE link failed: {e}");
                LinkStatus::Failed(e)
            }
        };
        // Record the fault before anyone waiting learns of it, then close the state
        // channel so `changed()` returns at once.
        link_tx.send_replace(status.clone());
        let err = match status {
            LinkStatus::Failed(e) => e,
            LinkStatus::Up | LinkStatus::Closed => RtdeError::DriverStopped,
        };
        for (_, reply, _) in self.pending.drain(..) {
            let _ = reply.send(Err(err.clone()));
        }
        self.state_tx = None;
        commands.close();
        while let Ok(cmd) = commands.try_recv() {
            let reply = match cmd {
                Command::Input(_, r)
                | Command::Start(r)
                | Command::Pause(r)
                | Command::Shutdown(r) => r,
            };
            let _ = reply.send(Err(err.clone()));
        }
    }

    async fn serve(&mut self, commands: &mut mpsc::Receiver<Command>) -> Result<(), RtdeError> {
        loop {
            let receive_deadline = self.last_rx + self.receive_timeout;
            let reply_deadline = self.pending.front().map(|(k, _, d)| (k.letter(), *d));
            let event = tokio::select! {
                p = self.link.recv() => Event::Package(p),
                c = commands.recv() => Event::Command(c),
                () = sleep_until(receive_deadline), if self.streaming => Event::ReceiveTimeout,
                () = sleep_until(reply_deadline.map_or(receive_deadline, |(_, d)| d)),
                    if reply_deadline.is_some() => {
                    Event::ReplyTimeout(reply_deadline.map_or('?', |(k, _)| k))
                }
            };
            match event {
                Event::Package(p) => {
                    if let Some(state) = self.on_package(&p?)? {
                        if let Some(tx) = &self.state_tx {
                            tx.send_replace(state);
                        }
                    }
                    if self.streaming && self.last_write.elapsed() >= self.keepalive {
                        let last = self.last_input;
                        self.write_input(&last).await?;
                    }
                }
                Event::ReceiveTimeout => {
                    return Err(RtdeError::ReceiveTimeout {
                        waited: self.receive_timeout,
                        period: self.period,
                    });
                }
                Event::ReplyTimeout(request) => {
                    return Err(RtdeError::ReplyTimeout {
                        request,
                        timeout: self.link.reply_timeout,
                    });
                }
                // Every handle is gone: close quietly.
                Event::Command(None) => return Ok(()),
                Event::Command(Some(cmd)) => {
                    if self.on_command(cmd).await? {
                        return Ok(());
                    }
                }
            }
        }
    }

    /// Executes one command; true to shut down.
    async fn on_command(&mut self, cmd: Command) -> Result<bool, RtdeError> {
        let deadline = Instant::now() + self.link.reply_timeout;
        match cmd {
            Command::Input(input, reply) => {
                if !self.streaming {
                    let _ = reply.send(Err(RtdeError::NotStreaming));
                    return Ok(false);
                }
                match self.write_input(&input).await {
                    Ok(()) => {
                        let _ = reply.send(Ok(()));
                    }
                    Err(e) => {
                        let _ = reply.send(Err(e.clone()));
                        return Err(e);
                    }
                }
            }
            Command::Start(reply) => {
                self.link.send(&Request::Start).await?;
                self.pending
                    .push_back((PackageType::Start, reply, deadline));
            }
            Command::Pause(reply) => {
                self.link.send(&Request::Pause).await?;
                self.pending
                    .push_back((PackageType::Pause, reply, deadline));
            }
            Command::Shutdown(reply) => {
                // Best effort: tell the controller, then close.
                let _ = self.link.send(&Request::Pause).await;
                let _ = self.link.stream.shutdown().await;
                let _ = reply.send(Ok(()));
                return Ok(true);
            }
        }
        Ok(false)
    }
}

/// Exponential backoff between connection attempts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    /// Delay after the first failure.
    pub initial: Duration,
    /// Longest delay.
    pub max: Duration,
    /// Attempts before giving up (`None`: until cancelled).
    pub max_attempts: Option<u32>,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(5),
            max_attempts: None,
        }
    }
}

impl Backoff {
    /// The delay after failed attempt `attempt` (0-based): `initial · 2^attempt`, at most
    /// `max`.
    #[must_use]
    pub fn delay(&self, attempt: u32) -> Duration {
        let factor = 2_u32.saturating_pow(attempt.min(31));
        self.initial.saturating_mul(factor).min(self.max)
    }
}

/// Connects with [`connect`], retrying retryable failures ([`RtdeError::is_retryable`])
/// with `backoff`, until it succeeds, a failure is not retryable, the attempts run out
/// (the last failure is returned) or `cancel` fires ([`RtdeError::Cancelled`]).
///
/// Each success is a fresh connection that starts from `Idle` (module docs): nothing of an
/// earlier connection's commands is replayed.
///
/// # Errors
/// As above.
pub async fn connect_with_retry(
    addr: SocketAddr,
    config: &RtdeConfig,
    backoff: Backoff,
    cancel: &CancellationToken,
) -> Result<RtdeHandle, RtdeError> {
    let mut attempt = 0_u32;
    loop {
        let result = tokio::select! {
            r = connect(addr, config) => r,
            () = cancel.cancelled() => return Err(RtdeError::Cancelled),
        };
        let err = match result {
            Ok(handle) => return Ok(handle),
            Err(e) if !e.is_retryable() => return Err(e),
            Err(e) => e,
        };
        attempt += 1;
        if backoff.max_attempts.is_some_and(|max| attempt >= max) {
            return Err(err);
        }
        let delay = backoff.delay(attempt - 1);
        tracing::info!(%addr, attempt, ?delay, "RTDE connect failed, retrying: {err}");
        tokio::select! {
            () = tokio::time::sleep(delay) => {}
            () = cancel.cancelled() => return Err(RtdeError::Cancelled),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_its_cap() {
        let b = Backoff {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(1),
            max_attempts: None,
        };
        let delays: Vec<u128> = (0..6).map(|i| b.delay(i).as_millis()).collect();
        assert_eq!(delays, [100, 200, 400, 800, 1000, 1000]);
        assert_eq!(b.delay(u32::MAX), Duration::from_secs(1));
    }

    #[test]
    fn setup_answers_name_the_variable_at_fault() {
        let names = vec!["a".to_owned(), "b".to_owned()];
        let r = check_answers(
            Direction::Input,
            &names,
            &[SetupAnswer::Type(ValueType::Int32), SetupAnswer::InUse],
            &[],
        );
        assert!(matches!(r, Err(RtdeError::InUse { name }) if name == "b"));
        let r = check_answers(
            Direction::Output,
            &names,
            &[SetupAnswer::NotFound, SetupAnswer::InUse],
            &[],
        );
        assert!(matches!(r, Err(RtdeError::NotFound { name, .. }) if name == "a"));
        let r = check_answers(
            Direction::Output,
            &names,
            &[SetupAnswer::Type(ValueType::Double)],
            &[],
        );
        assert!(matches!(
            r,
            Err(RtdeError::AnswerCount {
                names: 2,
                answers: 1,
                ..
            })
        ));
        let r = check_answers(
            Direction::Output,
            &names,
            &[
                SetupAnswer::Type(ValueType::Double),
                SetupAnswer::Type(ValueType::Uint8),
            ],
            &[ValueType::Double, ValueType::Int32],
        );
        assert!(matches!(
            r,
            Err(RtdeError::TypeMismatch {
                expected: ValueType::Int32,
                actual: ValueType::Uint8,
                ..
            })
        ));
    }

    #[test]
    fn link_failures_are_told_apart_from_refused_commands() {
        let closed = RtdeError::Link(LinkError::Closed {
            peer: "127.0.0.1:30004".parse::<SocketAddr>().unwrap().into(),
            during: "reading",
        });
        assert!(closed.is_link_failure() && closed.is_retryable());
        assert!(!RtdeError::NotStreaming.is_link_failure());
        let nf = RtdeError::NotFound {
            name: "x".into(),
            direction: Direction::Output,
        };
        assert!(nf.is_link_failure() && !nf.is_retryable());
    }
}
