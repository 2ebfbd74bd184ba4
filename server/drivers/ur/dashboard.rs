//! The dashboard server client (TCP 29999): power, brakes, modes, protective-stop
//! recovery, program state — one text line out, one text line back.
//!
//! # Protocol
//! On connect the server sends a banner, `Connected: Universal Robots Dashboard Server`;
//! then every command line (`\n`-terminated) gets exactly one reply line. The commands and
//! their replies are those of `docs/protocols/ur10.md`, "Dashboard server", and of
//! `UniversalRobots/Universal_Robots_Client_Library`
//! `src/ur/dashboard_client_implementation_g5.cpp` (its table of commands and expected
//! replies; it also reads replies up to `\n` and trims the line end, allows 10 s for the
//! banner, and answers an unknown command with `could not understand: '…'`). Replies are
//! parsed strictly: anything but the expected text is [`DashboardError::UnexpectedReply`]
//! with the text, or a [`DashboardError::Refused`] when it is one of the server's
//! refusals (`Failed to execute: …`, `could not understand: …`, the 5 s rule of
//! `unlock protective stop`).
//!
//! # Why a plain client, not an actor
//! The dashboard is strictly request/reply on one socket, used by one owner (the
//! supervisor) at start-up and during recovery, never in the control loop. `&mut self`
//! methods give the one-request-at-a-time ordering the protocol needs for free; an actor
//! would add a task and two channels and buy nothing. If two tasks ever need it, wrap
//! it in a `tokio::sync::Mutex` or turn it into an actor then.
//!
//! # Timeouts
//! Connect, banner and every reply are bounded ([`DashboardConfig`]). A reply that times
//! out may still arrive later and would be read as the answer to the *next* command, so
//! after a reply timeout the client refuses further commands with
//! [`LinkError::OutOfStep`]: reconnect.
//!
//! Errors: [`DashboardError::Link`] (connect, closed, timeouts) is kept apart from what
//! the robot said ([`DashboardError::Refused`], [`DashboardError::UnexpectedReply`]).

use std::net::SocketAddr;
use std::time::Duration;

use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::time::{Instant, timeout_at};

use crate::devices::{RobotMode, SafetyMode};
use crate::drivers::link::{self, LinkError};

/// The dashboard server's port.
pub const DASHBOARD_PORT: u16 = 29999;
/// The banner the server sends on connect.
pub const BANNER: &str = "Connected: Universal Robots Dashboard Server";
/// Longest reply line accepted (bytes).
pub const MAX_LINE_LEN: usize = 4096;

/// The reply to `unlock protective stop` within 5 s of the stop.
pub const UNLOCK_TOO_EARLY: &str = "Cannot unlock protective stop until 5s after occurrence. \
                                    Always inspect cause of protective stop before unlocking";

/// How the client connects and how long it waits.
#[derive(Debug, Clone)]
pub struct DashboardConfig {
    /// Bound on the TCP connect.
    pub connect_timeout: Duration,
    /// Bound on the banner (UR's client allows 10 s: the first read after connecting can
    /// take longer on a controller that is still starting).
    pub banner_timeout: Duration,
    /// Bound on each reply.
    pub reply_timeout: Duration,
    /// Bound on writing a command.
    pub write_timeout: Duration,
}

impl Default for DashboardConfig {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(2),
            banner_timeout: Duration::from_secs(10),
            reply_timeout: Duration::from_secs(2),
            write_timeout: Duration::from_secs(1),
        }
    }
}

/// Which refusal the server answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RefusalKind {
    /// `unlock protective stop` within 5 s of the stop ([`UNLOCK_TOO_EARLY`]).
    UnlockTooEarly,
    /// `Failed to execute: …` (e.g. `play` with nothing to play).
    FailedToExecute,
    /// `could not understand: '…'` (a command this software version does not have).
    NotUnderstood,
}

/// Errors of the dashboard client.
#[derive(Debug, Clone, Error)]
pub enum DashboardError {
    /// The connection failed, closed or stalled.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The first line was not the dashboard server's banner.
    #[error("{addr} is not a dashboard server: it greeted with {banner:?}")]
    UnexpectedBanner {
        /// Who.
        addr: SocketAddr,
        /// What it sent.
        banner: String,
    },
    /// The server refused the command.
    #[error("the dashboard server refused '{command}': {reply}")]
    Refused {
        /// The command.
        command: String,
        /// Which refusal.
        kind: RefusalKind,
        /// The server's text.
        reply: String,
    },
    /// A reply the client does not expect for the command.
    #[error("unexpected dashboard reply to '{command}': {reply:?}")]
    UnexpectedReply {
        /// The command.
        command: String,
        /// The server's text.
        reply: String,
    },
    /// A command with a line break (it would be two commands); nothing was sent.
    #[error("a dashboard command is one line: {command:?}")]
    InvalidCommand {
        /// The command.
        command: String,
    },
    /// The robot did not reach a mode in time ([`DashboardClient::wait_for_robot_mode`]).
    #[error("robot mode {last} after {waited:?}, waiting for {wanted}")]
    ModeNotReached {
        /// The mode waited for.
        wanted: RobotMode,
        /// The last mode reported.
        last: RobotMode,
        /// How long.
        waited: Duration,
    },
}

impl DashboardError {
    /// Whether the link failed (as opposed to the server answering).
    #[must_use]
    pub const fn is_link_failure(&self) -> bool {
        matches!(self, Self::Link(_))
    }

    /// Whether the server refused the command.
    #[must_use]
    pub const fn is_refusal(&self) -> bool {
        matches!(self, Self::Refused { .. })
    }
}

/// `PolyscopeVersion`: `URSoftware 5.15.2.124513 (Mar 10 2024)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PolyscopeVersion {
    /// Major (3 CB3, 5 e-Series).
    pub major: u32,
    /// Minor.
    pub minor: u32,
    /// Bugfix.
    pub bugfix: u32,
    /// Build, when given.
    pub build: Option<u32>,
    /// The whole reply.
    pub text: String,
}

impl PolyscopeVersion {
    /// Parses the reply; `None` unless it is `URSoftware a.b.c[.d][ (date)]`.
    #[must_use]
    pub fn parse(reply: &str) -> Option<Self> {
        let rest = reply.strip_prefix("URSoftware ")?;
        let number = rest.split(" (").next()?.trim();
        let parts: Vec<u32> = number
            .split('.')
            .map(str::parse)
            .collect::<Result<_, _>>()
            .ok()?;
        let (major, minor, bugfix, build) = match parts.as_slice() {
            [a, b, c] => (*a, *b, *c, None),
            [a, b, c, d] => (*a, *b, *c, Some(*d)),
            _ => return None,
        };
        Some(Self {
            major,
            minor,
            bugfix,
            build,
            text: reply.to_owned(),
        })
    }

    /// An e-Series (software 5.x) controller.
    #[must_use]
    pub const fn is_e_series(&self) -> bool {
        self.major >= 5
    }
}

/// The robot mode of its dashboard name (`RUNNING`, …).
#[must_use]
pub fn robot_mode_from_name(name: &str) -> Option<RobotMode> {
    (-1..=8)
        .filter_map(RobotMode::from_i32)
        .find(|m| m.name() == name)
}

/// The safety mode of its dashboard name (`NORMAL`, …).
#[must_use]
pub fn safety_mode_from_name(name: &str) -> Option<SafetyMode> {
    (1..=9)
        .filter_map(SafetyMode::from_i32)
        .find(|m| m.name() == name)
}

/// A connection to the dashboard server (module docs).
#[derive(Debug)]
pub struct DashboardClient {
    stream: TcpStream,
    addr: SocketAddr,
    config: DashboardConfig,
    buf: Vec<u8>,
    out_of_step: bool,
}

impl DashboardClient {
    /// Connects and reads the banner.
    ///
    /// # Errors
    /// [`DashboardError::Link`]; [`DashboardError::UnexpectedBanner`].
    pub async fn connect(
        addr: SocketAddr,
        config: DashboardConfig,
    ) -> Result<Self, DashboardError> {
        let stream = link::connect(addr, config.connect_timeout).await?;
        let mut client = Self {
            stream,
            addr,
            config,
            buf: Vec::with_capacity(256),
            out_of_step: false,
        };
        let bound = client.config.banner_timeout;
        let banner = client.read_line("dashboard banner", bound).await?;
        if banner != BANNER {
            return Err(DashboardError::UnexpectedBanner { addr, banner });
        }
        Ok(client)
    }

    /// The server's address.
    #[must_use]
    pub const fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Sends one command line and returns the reply line (line end trimmed).
    ///
    /// # Errors
    /// [`DashboardError::InvalidCommand`] for a command with a line break;
    /// [`DashboardError::Link`].
    pub async fn request(&mut self, command: &str) -> Result<String, DashboardError> {
        if command.contains(['\n', '\r']) {
            return Err(DashboardError::InvalidCommand {
                command: command.to_owned(),
            });
        }
        if self.out_of_step {
            return Err(LinkError::OutOfStep {
                peer: self.addr.into(),
            }
            .into());
        }
        let line = format!("{command}\n");
        link::write_all(
            &mut self.stream,
            self.addr,
            line.as_bytes(),
            self.config.write_timeout,
        )
        .await?;
        let bound = self.config.reply_timeout;
        Ok(self
            .read_line(&format!("reply to '{command}'"), bound)
            .await?)
    }

    /// One line, by `bound`.
    async fn read_line(&mut self, waiting_for: &str, bound: Duration) -> Result<String, LinkError> {
        let deadline = Instant::now() + bound;
        let mut chunk = [0_u8; 1024];
        loop {
            if let Some(end) = self.buf.iter().position(|&b| b == b'\n') {
                let line: Vec<u8> = self.buf.drain(..=end).collect();
                let text = String::from_utf8_lossy(&line);
                return Ok(text.trim_end_matches(['\n', '\r']).to_owned());
            }
            if self.buf.len() > MAX_LINE_LEN {
                self.out_of_step = true;
                return Err(LinkError::LineTooLong {
                    peer: self.addr.into(),
                    limit: MAX_LINE_LEN,
                });
            }
            match timeout_at(deadline, self.stream.read(&mut chunk)).await {
                Err(_) => {
                    self.out_of_step = true;
                    return Err(LinkError::ReadTimeout {
                        peer: self.addr.into(),
                        waiting_for: waiting_for.to_owned().into(),
                        timeout: bound,
                    });
                }
                Ok(Err(e)) => return Err(LinkError::from_io(self.addr, "reading a reply", e)),
                Ok(Ok(0)) => {
                    return Err(LinkError::Closed {
                        peer: self.addr.into(),
                        during: "reading a reply",
                    });
                }
                Ok(Ok(n)) => self.buf.extend_from_slice(&chunk[..n]),
            }
        }
    }

    /// Sends `command` and requires the reply `expected`.
    async fn expect(&mut self, command: &str, expected: &str) -> Result<(), DashboardError> {
        let reply = self.request(command).await?;
        if reply == expected {
            Ok(())
        } else {
            Err(classify(command, reply))
        }
    }

    /// Sends `command` and takes the reply if it starts with `prefix`, returning the rest.
    async fn prefixed(&mut self, command: &str, prefix: &str) -> Result<String, DashboardError> {
        let reply = self.request(command).await?;
        match reply.strip_prefix(prefix) {
            Some(rest) => Ok(rest.to_owned()),
            None => Err(classify(command, reply)),
        }
    }

    /// `power on` → `Powering on` (the arm goes to IDLE; poll [`Self::robot_mode`]).
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn power_on(&mut self) -> Result<(), DashboardError> {
        self.expect("power on", "Powering on").await
    }

    /// `power off` → `Powering off`.
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn power_off(&mut self) -> Result<(), DashboardError> {
        self.expect("power off", "Powering off").await
    }

    /// `brake release` → `Brake releasing` (the arm goes to RUNNING if powered; poll
    /// [`Self::robot_mode`]).
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn brake_release(&mut self) -> Result<(), DashboardError> {
        self.expect("brake release", "Brake releasing").await
    }

    /// `robotmode` → `Robotmode: RUNNING`.
    ///
    /// # Errors
    /// [`DashboardError::UnexpectedReply`] for a mode name this driver does not know.
    pub async fn robot_mode(&mut self) -> Result<RobotMode, DashboardError> {
        let name = self.prefixed("robotmode", "Robotmode: ").await?;
        robot_mode_from_name(&name).ok_or_else(|| DashboardError::UnexpectedReply {
            command: "robotmode".into(),
            reply: format!("Robotmode: {name}"),
        })
    }

    /// `safetymode` → `Safetymode: NORMAL`.
    ///
    /// # Errors
    /// [`DashboardError::UnexpectedReply`] for a mode name this driver does not know.
    pub async fn safety_mode(&mut self) -> Result<SafetyMode, DashboardError> {
        let name = self.prefixed("safetymode", "Safetymode: ").await?;
        safety_mode_from_name(&name).ok_or_else(|| DashboardError::UnexpectedReply {
            command: "safetymode".into(),
            reply: format!("Safetymode: {name}"),
        })
    }

    /// `unlock protective stop` → `Protective stop releasing`.
    ///
    /// # Errors
    /// [`DashboardError::Refused`] with [`RefusalKind::UnlockTooEarly`] and the server's
    /// text within 5 s of the stop.
    pub async fn unlock_protective_stop(&mut self) -> Result<(), DashboardError> {
        self.expect("unlock protective stop", "Protective stop releasing")
            .await
    }

    /// `close safety popup` → `closing safety popup`.
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn close_safety_popup(&mut self) -> Result<(), DashboardError> {
        self.expect("close safety popup", "closing safety popup")
            .await
    }

    /// `stop` → `Stopped` (stops the running program).
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn stop(&mut self) -> Result<(), DashboardError> {
        self.expect("stop", "Stopped").await
    }

    /// `pause` → `Pausing program`.
    ///
    /// # Errors
    /// [`RefusalKind::FailedToExecute`] with no program running.
    pub async fn pause(&mut self) -> Result<(), DashboardError> {
        self.expect("pause", "Pausing program").await
    }

    /// `play` → `Starting program`.
    ///
    /// # Errors
    /// [`RefusalKind::FailedToExecute`] (`Failed to execute: play`) with nothing to play.
    pub async fn play(&mut self) -> Result<(), DashboardError> {
        self.expect("play", "Starting program").await
    }

    /// `is in remote control` → `true` / `false` (e-Series 5.6 and later).
    ///
    /// # Errors
    /// [`RefusalKind::NotUnderstood`] on software without the command (CB3).
    pub async fn is_in_remote_control(&mut self) -> Result<bool, DashboardError> {
        let command = "is in remote control";
        match self.request(command).await?.as_str() {
            "true" => Ok(true),
            "false" => Ok(false),
            other => Err(classify(command, other.to_owned())),
        }
    }

    /// `running` → `Program running: true` / `false`.
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn running(&mut self) -> Result<bool, DashboardError> {
        let rest = self.prefixed("running", "Program running: ").await?;
        match rest.as_str() {
            "true" => Ok(true),
            "false" => Ok(false),
            _ => Err(DashboardError::UnexpectedReply {
                command: "running".into(),
                reply: format!("Program running: {rest}"),
            }),
        }
    }

    /// `PolyscopeVersion` → `URSoftware 5.15.2.124513 (Mar 10 2024)`.
    ///
    /// # Errors
    /// [`DashboardError::UnexpectedReply`] for another form.
    pub async fn polyscope_version(&mut self) -> Result<PolyscopeVersion, DashboardError> {
        let reply = self.request("PolyscopeVersion").await?;
        match PolyscopeVersion::parse(&reply) {
            Some(v) => Ok(v),
            None => Err(classify("PolyscopeVersion", reply)),
        }
    }

    /// `quit` → `Disconnected`, then closes the connection.
    ///
    /// # Errors
    /// As the module docs say.
    pub async fn quit(mut self) -> Result<(), DashboardError> {
        self.expect("quit", "Disconnected").await?;
        let _ = self.stream.shutdown().await;
        Ok(())
    }

    /// Polls `robotmode` every `poll` until it is `wanted` (as UR's client does after
    /// `power on` and `brake release`).
    ///
    /// # Errors
    /// [`DashboardError::ModeNotReached`] with the last mode after `bound`; the errors of
    /// [`Self::robot_mode`].
    pub async fn wait_for_robot_mode(
        &mut self,
        wanted: RobotMode,
        bound: Duration,
        poll: Duration,
    ) -> Result<(), DashboardError> {
        let deadline = Instant::now() + bound;
        loop {
            let mode = self.robot_mode().await?;
            if mode == wanted {
                return Ok(());
            }
            if Instant::now() + poll > deadline {
                return Err(DashboardError::ModeNotReached {
                    wanted,
                    last: mode,
                    waited: bound,
                });
            }
            tokio::time::sleep(poll).await;
        }
    }
}

/// The error for a reply other than the expected one: a refusal if the server phrased it
/// as one, else unexpected.
fn classify(command: &str, reply: String) -> DashboardError {
    let kind = if reply.starts_with("could not understand") {
        Some(RefusalKind::NotUnderstood)
    } else if reply.starts_with("Failed to execute") {
        Some(RefusalKind::FailedToExecute)
    } else if reply.starts_with("Cannot unlock protective stop") {
        Some(RefusalKind::UnlockTooEarly)
    } else {
        None
    };
    match kind {
        Some(kind) => DashboardError::Refused {
            command: command.to_owned(),
            kind,
            reply,
        },
        None => DashboardError::UnexpectedReply {
            command: command.to_owned(),
            reply,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncBufReadExt, BufReader};
    use tokio::net::TcpListener;

    #[test]
    fn polyscope_versions_of_both_generations_parse() {
        let v = PolyscopeVersion::parse("URSoftware 5.15.2.124513 (Mar 10 2024)").unwrap();
        assert_eq!(
            (v.major, v.minor, v.bugfix, v.build),
            (5, 15, 2, Some(124_513))
        );
        assert!(v.is_e_series());
        let v = PolyscopeVersion::parse("URSoftware 3.15.7").unwrap();
        assert_eq!(v.build, None);
        assert!(!v.is_e_series());
        assert!(PolyscopeVersion::parse("URSoftware 5.x.2 (d)").is_none());
        assert!(PolyscopeVersion::parse("Polyscope 5.1.1").is_none());
        assert!(PolyscopeVersion::parse("URSoftware 5.1").is_none());
    }

    #[test]
    fn mode_names_map_to_the_rtde_enums() {
        assert_eq!(robot_mode_from_name("RUNNING"), Some(RobotMode::Running));
        assert_eq!(
            robot_mode_from_name("NO_CONTROLLER"),
            Some(RobotMode::NoController)
        );
        assert_eq!(robot_mode_from_name("running"), None);
        assert_eq!(
            safety_mode_from_name("PROTECTIVE_STOP"),
            Some(SafetyMode::ProtectiveStop)
        );
        assert_eq!(safety_mode_from_name("AUTOMATIC_MODE_SAFEGUARD_STOP"), None);
    }

    #[test]
    fn refusals_are_told_from_unexpected_replies() {
        let e = classify("unlock protective stop", UNLOCK_TOO_EARLY.into());
        assert!(matches!(
            &e,
            DashboardError::Refused { kind: RefusalKind::UnlockTooEarly, reply, .. }
                if reply == UNLOCK_TOO_EARLY
        ));
        assert!(e.is_refusal() && !e.is_link_failure());
        assert!(matches!(
            classify("play", "Failed to execute: play".into()),
            DashboardError::Refused {
                kind: RefusalKind::FailedToExecute,
                ..
            }
        ));
        assert!(matches!(
            classify("x", "could not understand: 'x'".into()),
            DashboardError::Refused {
                kind: RefusalKind::NotUnderstood,
                ..
            }
        ));
        assert!(matches!(
            classify("stop", "Stopping".into()),
            DashboardError::UnexpectedReply { .. }
        ));
    }

    /// A one-connection fake server: sends `banner`, then answers each line with
    /// `reply(line)` (`None`: stay silent).
    async fn fake(banner: &'static str, reply: fn(&str) -> Option<String>) -> SocketAddr {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        tokio::spawn(async move {
            let (stream, _) = listener.accept().await.unwrap();
            let (rd, mut wr) = stream.into_split();
            wr.write_all(banner.as_bytes()).await.unwrap();
            let mut lines = BufReader::new(rd).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                if let Some(r) = reply(&line) {
                    if wr.write_all(r.as_bytes()).await.is_err() {
                        return;
                    }
                }
            }
        });
        addr
    }

    fn quick() -> DashboardConfig {
        DashboardConfig {
            reply_timeout: Duration::from_millis(200),
            ..DashboardConfig::default()
        }
    }

    #[tokio::test]
    async fn a_silent_server_times_out_and_the_client_refuses_to_go_on_out_of_step() {
        let addr = fake("Connected: Universal Robots Dashboard Server\n", |line| {
            (line == "robotmode").then(|| "Robotmode: IDLE\r\n".to_owned())
        })
        .await;
        let mut c = DashboardClient::connect(addr, quick()).await.unwrap();
        assert_eq!(
            c.robot_mode().await.unwrap(),
            RobotMode::Idle,
            "CRLF trimmed"
        );
        let e = c.power_on().await.unwrap_err();
        assert!(
            matches!(e, DashboardError::Link(LinkError::ReadTimeout { .. })),
            "{e}"
        );
        let e = c.robot_mode().await.unwrap_err();
        assert!(
            matches!(e, DashboardError::Link(LinkError::OutOfStep { .. })),
            "{e}"
        );
        assert!(matches!(
            c.request("a\nb").await,
            Err(DashboardError::InvalidCommand { .. })
        ));
    }

    #[tokio::test]
    async fn another_server_is_not_taken_for_a_dashboard() {
        let addr = fake("220 ftp ready\n", |_| None).await;
        let e = DashboardClient::connect(addr, quick()).await.unwrap_err();
        assert!(
            matches!(e, DashboardError::UnexpectedBanner { banner, .. } if banner == "220 ftp ready")
        );
    }

    #[tokio::test]
    async fn unknown_mode_names_are_unexpected_replies_with_the_text() {
        let addr = fake("Connected: Universal Robots Dashboard Server\n", |_| {
            Some("Robotmode: FLYING\n".to_owned())
        })
        .await;
        let mut c = DashboardClient::connect(addr, quick()).await.unwrap();
        let e = c.robot_mode().await.unwrap_err();
        assert!(
            matches!(e, DashboardError::UnexpectedReply { reply, .. } if reply == "Robotmode: FLYING")
        );
    }
}
