//! Uploading the control script over UR's primary/secondary interface (TCP 30001/30002),
//! and reading what the controller answers on that socket.
//!
//! # Wire format (both directions of interest are controller → client)
//! Every package is `int32 length` (the whole package, header included), `uint8 type`,
//! body; big-endian. Type 16 is the robot state (sub-packages, 10 Hz), type 20 a robot
//! message: `uint64 timestamp`, `int8 source`, `uint8 message type`, then per message
//! type (`UniversalRobots/Universal_Robots_Client_Library`
//! `include/ur_client_library/primary/package_header.h`, `robot_message.h`,
//! `src/primary/robot_message/*.cpp`):
//!
//! | message type | body |
//! |---|---|
//! | 0 text | text (rest of the package) |
//! | 3 version | `int8` name length, project name, `uint8` major, `uint8` minor, `int32` bugfix, `int32` build, build date (rest) |
//! | 6 error code | `int32` code, `int32` argument, `int32` report level, `uint8` data type, `uint32` data, text (rest) |
//! | 7 key message | `int32` code, `int32` argument, `uint8` title length, title, text (rest) |
//! | 10 runtime exception | `int32` line, `int32` column, text (rest) |
//!
//! The controller sends a version message right after a client connects. Everything
//! else is skipped by its length ([`PrimaryMessage::Skipped`]). Text is bytes;
//! invalid UTF-8 is replaced, never an error.
//!
//! The client → controller direction is plain program text: `def name():` … `end`
//! (`docs/protocols/ur10.md`, "Programs"; checked by [`script::program_name`] before
//! sending).
//!
//! # Upload and confirmation ([`upload`])
//! Connect (bounded), wait for the version message (proof that a controller answers),
//! send the program, then read until the controller reports it: a key message titled
//! `PROGRAM_XXX_STARTED` whose text is the program's name means it runs; a runtime
//! exception (how a controller reports `syntax_error_on_line:…` and
//! `compile_error_…`) is a refusal, [`UploadError::Refused`], carrying the controller's
//! text, line and column. Neither within the bound is [`UploadError::NotStarted`]: a
//! controller in local mode ignores programs without a word (`docs/protocols/ur10.md`,
//! "Programs"). This is how `UniversalRobots/Universal_Robots_Client_Library`
//! `src/primary/primary_client.cpp` (`sendScript`) decides too: `PROGRAM_XXX_STARTED` for
//! the script's name, or a runtime exception newer than the send.
//!
//! A key message `PROGRAM_XXX_STOPPED` before the start names a program the new one
//! replaced ([`Uploaded::replaced`]): a new program silently replacing the running one
//! is one of the things users of UR drivers keep tripping over (`docs/protocols/ur10.md`,
//! "What users of UR drivers trip over"), so it is reported. Re-upload is calling
//! [`upload`] again; the supervisor decides when (after a protective stop, a watchdog
//! stop, a program change).
//!
//! That the script then *loops* is for RTDE to show: [`wait_until_running`] watches
//! `runtime_state`, the program-running bit, the script's status register and its
//! heartbeat.
//!
//! Errors: [`UploadError::Link`] for the connection ([`LinkError`]), [`UploadError::Refused`]
//! and [`UploadError::NotStarted`] for the controller's answer, kept apart.
//!
//! The codec ([`PrimaryDecoder`], [`PrimaryMessage`]) is pure; the simulated controller
//! (`simstation::primary_server`) encodes with it.

use std::net::SocketAddr;
use std::time::Duration;

use thiserror::Error;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::watch;
use tokio::time::{Instant, timeout_at};

use super::rtde::{RobotState, RuntimeState};
use super::script::{self, ProgramError, ScriptStatus};
use crate::drivers::link::{self, LinkError};

/// The primary interface's port (programs and robot state).
pub const PRIMARY_PORT: u16 = 30001;
/// The secondary interface's port (programs and robot state, secondary programs).
pub const SECONDARY_PORT: u16 = 30002;

/// Bytes of the package header (`int32 length`, `uint8 type`).
pub const HEADER_LEN: usize = 5;
/// Bytes of a robot message's own header (`uint64 timestamp`, `int8 source`, `uint8 type`).
pub const ROBOT_MESSAGE_HEADER_LEN: usize = 10;
/// Longest package accepted: a robot state package is 1–2 KiB; 64 KiB leaves room and
/// bounds what a broken peer can make the decoder hold.
pub const MAX_PACKAGE_LEN: usize = 64 * 1024;

/// Package types.
pub mod package_type {
    /// Robot state (sub-packages).
    pub const ROBOT_STATE: u8 = 16;
    /// Robot message (text, version, errors, …).
    pub const ROBOT_MESSAGE: u8 = 20;
}

/// Robot message types.
pub mod message_type {
    /// Free text (e.g. `textmsg`).
    pub const TEXT: u8 = 0;
    /// Controller version, sent on connect.
    pub const VERSION: u8 = 3;
    /// An error code (`C153A0` …).
    pub const ERROR_CODE: u8 = 6;
    /// A key message (`PROGRAM_XXX_STARTED` …).
    pub const KEY: u8 = 7;
    /// A runtime exception (also compile and syntax errors of a program).
    pub const RUNTIME_EXCEPTION: u8 = 10;
}

/// The key-message title of a program that started.
pub const PROGRAM_STARTED: &str = "PROGRAM_XXX_STARTED";
/// The key-message title of a program that stopped.
pub const PROGRAM_STOPPED: &str = "PROGRAM_XXX_STOPPED";

/// A length field that breaks the framing: the stream cannot be resynchronised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FramingError {
    /// Shorter than its own header.
    #[error("primary package length {length} is below the 5-byte header")]
    TooShort {
        /// The declared length.
        length: i64,
    },
    /// Longer than [`MAX_PACKAGE_LEN`].
    #[error("primary package length {length} exceeds the {max}-byte limit")]
    TooLong {
        /// The declared length.
        length: i64,
        /// The limit.
        max: usize,
    },
}

/// A well-framed package whose body is shorter than its type needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error(
    "primary package type {package_type} (message type {message_type:?}) has {len} body bytes, \
     needs at least {needed}"
)]
pub struct Malformed {
    /// The package type.
    pub package_type: u8,
    /// The robot message type, if it got that far.
    pub message_type: Option<u8>,
    /// Bytes needed.
    pub needed: usize,
    /// Bytes present.
    pub len: usize,
}

/// Either codec error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PrimaryCodecError {
    /// The framing broke.
    #[error(transparent)]
    Framing(#[from] FramingError),
    /// A package body was too short.
    #[error(transparent)]
    Malformed(#[from] Malformed),
}

/// One framed package: type and body (header stripped).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawPackage {
    /// The `uint8 type`.
    pub package_type: u8,
    /// The bytes after the header.
    pub body: Vec<u8>,
}

/// Cuts a byte stream into packages; fed arbitrary chunks. After a [`FramingError`] it
/// keeps returning it (the primary interface has no resynchronisation marker).
#[derive(Debug, Default)]
pub struct PrimaryDecoder {
    buf: Vec<u8>,
    broken: Option<FramingError>,
}

impl PrimaryDecoder {
    /// An empty decoder.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `bytes` and moves every complete package to `out`.
    ///
    /// # Errors
    /// [`FramingError`] for a length below the header or above [`MAX_PACKAGE_LEN`]; the
    /// packages before it are in `out`.
    pub fn decode(&mut self, bytes: &[u8], out: &mut Vec<RawPackage>) -> Result<(), FramingError> {
        if let Some(e) = self.broken {
            return Err(e);
        }
        self.buf.extend_from_slice(bytes);
        let mut start = 0;
        let result = loop {
            let rest = &self.buf[start..];
            let Some(len_bytes) = rest.first_chunk::<4>() else {
                break Ok(());
            };
            let length = i32::from_be_bytes(*len_bytes);
            let declared = i64::from(length);
            let Ok(len) = usize::try_from(length) else {
                break Err(FramingError::TooShort { length: declared });
            };
            if len < HEADER_LEN {
                break Err(FramingError::TooShort { length: declared });
            }
            if len > MAX_PACKAGE_LEN {
                break Err(FramingError::TooLong {
                    length: declared,
                    max: MAX_PACKAGE_LEN,
                });
            }
            let (Some(package), Some(&package_type)) = (rest.get(..len), rest.get(4)) else {
                break Ok(());
            };
            out.push(RawPackage {
                package_type,
                body: package[HEADER_LEN..].to_vec(),
            });
            start += len;
        };
        self.buf.drain(..start);
        if let Err(e) = result {
            self.broken = Some(e);
            self.buf.clear();
        }
        result
    }
}

/// The header of every robot message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MessageHeader {
    /// The controller's timestamp.
    pub timestamp: u64,
    /// The message's source (a controller component id).
    pub source: i8,
}

/// The controller's version message.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct VersionMessage {
    /// Header.
    pub header: MessageHeader,
    /// `URControl`.
    pub project_name: String,
    /// Major version (3 CB3, 5 e-Series).
    pub major: u8,
    /// Minor version.
    pub minor: u8,
    /// Bugfix version (UR's "svn version").
    pub bugfix: i32,
    /// Build number.
    pub build: i32,
    /// Build date text.
    pub build_date: String,
}

/// One decoded package.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PrimaryMessage {
    /// Version (sent on connect).
    Version(VersionMessage),
    /// Free text.
    Text {
        /// Header.
        header: MessageHeader,
        /// The text.
        text: String,
    },
    /// A key message (`PROGRAM_XXX_STARTED`, …).
    Key {
        /// Header.
        header: MessageHeader,
        /// Message code.
        code: i32,
        /// Message argument.
        argument: i32,
        /// Title.
        title: String,
        /// Text (for program messages: the program's name).
        text: String,
    },
    /// A runtime exception (also how compile and syntax errors arrive).
    RuntimeException {
        /// Header.
        header: MessageHeader,
        /// 1-based line of the program.
        line: i32,
        /// 1-based column.
        column: i32,
        /// The controller's text.
        text: String,
    },
    /// An error code message.
    ErrorCode {
        /// Header.
        header: MessageHeader,
        /// Code (`C<code>`).
        code: i32,
        /// Argument (`A<argument>`).
        argument: i32,
        /// Report level.
        report_level: i32,
        /// Type of `data`.
        data_type: u8,
        /// Extra data.
        data: u32,
        /// The controller's text.
        text: String,
    },
    /// Anything else, skipped by its length.
    Skipped {
        /// The package type.
        package_type: u8,
        /// The robot message type, for robot messages.
        message_type: Option<u8>,
        /// Body bytes (header excluded).
        body_len: usize,
    },
}

/// Reads big-endian fields off a body.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    package_type: u8,
    message_type: Option<u8>,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], Malformed> {
        let end = self.at + N;
        let chunk = self
            .bytes
            .get(self.at..end)
            .and_then(|s| s.first_chunk::<N>())
            .copied()
            .ok_or(Malformed {
                package_type: self.package_type,
                message_type: self.message_type,
                needed: end,
                len: self.bytes.len(),
            })?;
        self.at = end;
        Ok(chunk)
    }

    fn text(&mut self, n: usize) -> Result<String, Malformed> {
        let end = self.at + n;
        let chunk = self.bytes.get(self.at..end).ok_or(Malformed {
            package_type: self.package_type,
            message_type: self.message_type,
            needed: end,
            len: self.bytes.len(),
        })?;
        self.at = end;
        Ok(String::from_utf8_lossy(chunk).into_owned())
    }

    fn rest(&mut self) -> String {
        let chunk = self.bytes.get(self.at..).unwrap_or_default();
        self.at = self.bytes.len();
        String::from_utf8_lossy(chunk).into_owned()
    }

    fn i32(&mut self) -> Result<i32, Malformed> {
        self.take::<4>().map(i32::from_be_bytes)
    }
}

impl PrimaryMessage {
    /// Decodes one package.
    ///
    /// # Errors
    /// [`Malformed`] when a body is shorter than its type's fixed fields.
    pub fn parse(raw: &RawPackage) -> Result<Self, Malformed> {
        let skipped = |message_type| Self::Skipped {
            package_type: raw.package_type,
            message_type,
            body_len: raw.body.len(),
        };
        if raw.package_type != package_type::ROBOT_MESSAGE {
            return Ok(skipped(None));
        }
        let mut r = Reader {
            bytes: &raw.body,
            at: 0,
            package_type: raw.package_type,
            message_type: None,
        };
        let timestamp = u64::from_be_bytes(r.take::<8>()?);
        let source = i8::from_be_bytes(r.take::<1>()?);
        let [kind] = r.take::<1>()?;
        r.message_type = Some(kind);
        let header = MessageHeader { timestamp, source };
        Ok(match kind {
            message_type::TEXT => Self::Text {
                header,
                text: r.rest(),
            },
            message_type::VERSION => {
                let [name_len] = r.take::<1>()?;
                // An `int8` length; a negative one is read as its byte value.
                let project_name = r.text(usize::from(name_len))?;
                let [major] = r.take::<1>()?;
                let [minor] = r.take::<1>()?;
                let bugfix = r.i32()?;
                let build = r.i32()?;
                Self::Version(VersionMessage {
                    header,
                    project_name,
                    major,
                    minor,
                    bugfix,
                    build,
                    build_date: r.rest(),
                })
            }
            message_type::KEY => {
                let code = r.i32()?;
                let argument = r.i32()?;
                let [title_len] = r.take::<1>()?;
                let title = r.text(usize::from(title_len))?;
                Self::Key {
                    header,
                    code,
                    argument,
                    title,
                    text: r.rest(),
                }
            }
            message_type::RUNTIME_EXCEPTION => {
                let line = r.i32()?;
                let column = r.i32()?;
                Self::RuntimeException {
                    header,
                    line,
                    column,
                    text: r.rest(),
                }
            }
            message_type::ERROR_CODE => {
                let code = r.i32()?;
                let argument = r.i32()?;
                let report_level = r.i32()?;
                let [data_type] = r.take::<1>()?;
                let data = u32::from_be_bytes(r.take::<4>()?);
                Self::ErrorCode {
                    header,
                    code,
                    argument,
                    report_level,
                    data_type,
                    data,
                    text: r.rest(),
                }
            }
            other => skipped(Some(other)),
        })
    }

    /// Appends the package to `out`. Strings longer than a length byte allows (names,
    /// titles: 255 bytes) are cut; a [`PrimaryMessage::Skipped`] encodes as a zero body of
    /// its length (for tests of the skipping).
    pub fn encode(&self, out: &mut Vec<u8>) {
        let start = out.len();
        out.extend_from_slice(&[0; HEADER_LEN]);
        let robot = |out: &mut Vec<u8>, h: &MessageHeader, kind: u8| {
            out.extend_from_slice(&h.timestamp.to_be_bytes());
            out.extend_from_slice(&h.source.to_be_bytes());
            out.push(kind);
        };
        let short = |out: &mut Vec<u8>, s: &str, max: usize| {
            let bytes = &s.as_bytes()[..s.len().min(max)];
            out.push(u8::try_from(bytes.len()).unwrap_or(u8::MAX));
            out.extend_from_slice(bytes);
        };
        let package_type = match self {
            Self::Version(v) => {
                robot(out, &v.header, message_type::VERSION);
                // The name length is an `int8`: at most 127 bytes.
                short(out, &v.project_name, 127);
                out.push(v.major);
                out.push(v.minor);
                out.extend_from_slice(&v.bugfix.to_be_bytes());
                out.extend_from_slice(&v.build.to_be_bytes());
                out.extend_from_slice(v.build_date.as_bytes());
                package_type::ROBOT_MESSAGE
            }
            Self::Text { header, text } => {
                robot(out, header, message_type::TEXT);
                out.extend_from_slice(text.as_bytes());
                package_type::ROBOT_MESSAGE
            }
            Self::Key {
                header,
                code,
                argument,
                title,
                text,
            } => {
                robot(out, header, message_type::KEY);
                out.extend_from_slice(&code.to_be_bytes());
                out.extend_from_slice(&argument.to_be_bytes());
                short(out, title, 255);
                out.extend_from_slice(text.as_bytes());
                package_type::ROBOT_MESSAGE
            }
            Self::RuntimeException {
                header,
                line,
                column,
                text,
            } => {
                robot(out, header, message_type::RUNTIME_EXCEPTION);
                out.extend_from_slice(&line.to_be_bytes());
                out.extend_from_slice(&column.to_be_bytes());
                out.extend_from_slice(text.as_bytes());
                package_type::ROBOT_MESSAGE
            }
            Self::ErrorCode {
                header,
                code,
                argument,
                report_level,
                data_type,
                data,
                text,
            } => {
                robot(out, header, message_type::ERROR_CODE);
                out.extend_from_slice(&code.to_be_bytes());
                out.extend_from_slice(&argument.to_be_bytes());
                out.extend_from_slice(&report_level.to_be_bytes());
                out.push(*data_type);
                out.extend_from_slice(&data.to_be_bytes());
                out.extend_from_slice(text.as_bytes());
                package_type::ROBOT_MESSAGE
            }
            Self::Skipped {
                package_type,
                body_len,
                ..
            } => {
                out.resize(out.len() + body_len, 0);
                *package_type
            }
        };
        // Bodies are bounded by the caller's strings; a package over 2 GiB cannot be
        // built from them in practice, and saturates rather than wraps if it were.
        let len = i32::try_from(out.len() - start).unwrap_or(i32::MAX);
        out[start..start + 4].copy_from_slice(&len.to_be_bytes());
        out[start + 4] = package_type;
    }
}

/// How [`upload`] connects and how long it waits.
#[derive(Debug, Clone)]
pub struct UploadConfig {
    /// Bound on the TCP connect.
    pub connect_timeout: Duration,
    /// Bound on the version message after connecting.
    pub greeting_timeout: Duration,
    /// Bound on the controller's answer to the program.
    pub start_timeout: Duration,
    /// Bound on writing the program.
    pub write_timeout: Duration,
}

impl Default for UploadConfig {
    fn default() -> Self {
        Self {
            connect_timeout: Duration::from_secs(2),
            greeting_timeout: Duration::from_secs(2),
            start_timeout: Duration::from_secs(2),
            write_timeout: Duration::from_secs(1),
        }
    }
}

/// A program the controller started.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Uploaded {
    /// The program's name (`def name():`).
    pub program: String,
    /// The controller that runs it.
    pub controller: VersionMessage,
    /// The program it replaced, if the controller said so.
    pub replaced: Option<String>,
}

/// Why an upload failed.
#[derive(Debug, Clone, Error)]
pub enum UploadError {
    /// The connection failed, closed or stalled.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// Bytes that are not the primary protocol.
    #[error("the controller at {addr} speaks no primary protocol: {source}")]
    Protocol {
        /// Who.
        addr: SocketAddr,
        /// What broke.
        #[source]
        source: PrimaryCodecError,
    },
    /// The text is not a program; nothing was sent.
    #[error("not a URScript program, not sent: {0}")]
    InvalidProgram(#[from] ProgramError),
    /// The controller refused the program (its runtime exception).
    #[error("program {program:?} rejected at line {line}, column {column}: {text}")]
    Refused {
        /// The program's name.
        program: String,
        /// The line the controller names.
        line: i32,
        /// The column.
        column: i32,
        /// The controller's text.
        text: String,
    },
    /// The controller neither started nor refused the program in time (a robot in local
    /// mode ignores programs silently).
    #[error(
        "program {program:?} did not start within {waited:?} and was not refused \
         (is the robot in local mode?)"
    )]
    NotStarted {
        /// The program's name.
        program: String,
        /// How long the uploader waited.
        waited: Duration,
    },
}

impl UploadError {
    /// Whether the link (or the protocol on it) failed, as opposed to the controller
    /// answering.
    #[must_use]
    pub const fn is_link_failure(&self) -> bool {
        matches!(self, Self::Link(_) | Self::Protocol { .. })
    }

    /// Whether the controller refused or ignored the program.
    #[must_use]
    pub const fn is_refusal(&self) -> bool {
        matches!(self, Self::Refused { .. } | Self::NotStarted { .. })
    }
}

/// A connection to the primary/secondary interface, reading whole messages.
struct Connection {
    stream: tokio::net::TcpStream,
    addr: SocketAddr,
    decoder: PrimaryDecoder,
    inbox: std::collections::VecDeque<RawPackage>,
    /// A framing error, reported once the packages before it are handled.
    broken: Option<FramingError>,
    buf: Vec<u8>,
}

impl Connection {
    /// The next message, by `deadline`; `Ok(None)` when the deadline passed.
    async fn next(&mut self, deadline: Instant) -> Result<Option<PrimaryMessage>, UploadError> {
        loop {
            if let Some(raw) = self.inbox.pop_front() {
                return PrimaryMessage::parse(&raw)
                    .map(Some)
                    .map_err(|e| UploadError::Protocol {
                        addr: self.addr,
                        source: e.into(),
                    });
            }
            if let Some(e) = self.broken {
                return Err(UploadError::Protocol {
                    addr: self.addr,
                    source: e.into(),
                });
            }
            let n = match timeout_at(deadline, self.stream.read(&mut self.buf)).await {
                Err(_) => return Ok(None),
                Ok(Err(e)) => return Err(LinkError::from_io(self.addr, "reading", e).into()),
                Ok(Ok(0)) => {
                    return Err(LinkError::Closed {
                        peer: self.addr.into(),
                        during: "reading",
                    }
                    .into());
                }
                Ok(Ok(n)) => n,
            };
            let mut out = Vec::new();
            let framed = self.decoder.decode(&self.buf[..n], &mut out);
            self.inbox.extend(out);
            if let Err(e) = framed {
                self.broken = Some(e);
            }
        }
    }
}

/// Sends `program` to the interface at `addr` (30002 or 30001) and waits until the
/// controller starts or refuses it (module docs).
///
/// # Errors
/// [`UploadError::InvalidProgram`] before connecting; [`UploadError::Link`] /
/// [`UploadError::Protocol`] for the connection; [`UploadError::Refused`] with the
/// controller's text; [`UploadError::NotStarted`] when it said nothing in time.
pub async fn upload(
    addr: SocketAddr,
    program: &str,
    config: &UploadConfig,
) -> Result<Uploaded, UploadError> {
    let name = script::program_name(program)?.to_owned();
    let stream = link::connect(addr, config.connect_timeout).await?;
    let mut conn = Connection {
        stream,
        addr,
        decoder: PrimaryDecoder::new(),
        inbox: std::collections::VecDeque::new(),
        broken: None,
        buf: vec![0; 8192],
    };

    // 1. The version message.
    let deadline = Instant::now() + config.greeting_timeout;
    let controller = loop {
        match conn.next(deadline).await? {
            Some(PrimaryMessage::Version(v)) => break v,
            Some(_) => {}
            None => {
                return Err(LinkError::ReadTimeout {
                    peer: addr.into(),
                    waiting_for: "primary-interface version message".into(),
                    timeout: config.greeting_timeout,
                }
                .into());
            }
        }
    };

    // 2. The program, with the newline a controller needs after the last `end`.
    let mut text = program.to_owned();
    if !text.ends_with('\n') {
        text.push('\n');
    }
    link::write_all(
        &mut conn.stream,
        addr,
        text.as_bytes(),
        config.write_timeout,
    )
    .await?;

    // 3. Started, refused, or silence.
    let deadline = Instant::now() + config.start_timeout;
    let mut replaced = None;
    loop {
        match conn.next(deadline).await? {
            Some(PrimaryMessage::Key { title, text, .. }) if title == PROGRAM_STARTED => {
                if text == name {
                    let _ = conn.stream.shutdown().await;
                    return Ok(Uploaded {
                        program: name,
                        controller,
                        replaced,
                    });
                }
                tracing::info!(program = %text, "primary: another program started");
            }
            Some(PrimaryMessage::Key { title, text, .. }) if title == PROGRAM_STOPPED => {
                replaced = Some(text);
            }
            Some(PrimaryMessage::RuntimeException {
                line, column, text, ..
            }) => {
                return Err(UploadError::Refused {
                    program: name,
                    line,
                    column,
                    text,
                });
            }
            Some(PrimaryMessage::ErrorCode {
                code,
                argument,
                text,
                ..
            }) => {
                tracing::warn!(code, argument, "primary: controller error code: {text}");
            }
            Some(PrimaryMessage::Text { text, .. }) => {
                tracing::info!("primary: controller says: {text}");
            }
            Some(_) => {}
            None => {
                return Err(UploadError::NotStarted {
                    program: name,
                    waited: config.start_timeout,
                });
            }
        }
    }
}

/// The control script was not seen running.
#[derive(Debug, Clone, Error)]
pub enum NotRunning {
    /// The state never showed a looping script within the bound.
    #[error(
        "the control script was not seen running within {waited:?} (last: runtime_state \
         {runtime_state:?}, program bit {program_bit}, script status {script_status})"
    )]
    Timeout {
        /// The bound.
        waited: Duration,
        /// The last `runtime_state` seen.
        runtime_state: Option<RuntimeState>,
        /// The last program-running bit.
        program_bit: bool,
        /// The last status register value.
        script_status: i32,
    },
    /// The RTDE link closed while waiting.
    #[error("the RTDE state stream ended while waiting for the control script")]
    LinkDown,
}

/// Whether `state` shows a control script that is playing and reports a status.
#[must_use]
pub fn shows_script_running(state: &RobotState) -> bool {
    state.runtime_state() == Some(RuntimeState::Playing)
        && state.is_program_running()
        && ScriptStatus::from_code(state.script_status)
            .is_some_and(|s| s != ScriptStatus::NotRunning)
}

/// Waits until the RTDE state shows the control script looping: `runtime_state`
/// PLAYING, the program-running bit, a status other than [`ScriptStatus::NotRunning`],
/// and a heartbeat that advanced between two such states. Returns the state that proved
/// it.
///
/// This proves *a* control script loops; that the program just uploaded is the one
/// running is what [`upload`]'s `PROGRAM_XXX_STARTED` proves.
///
/// # Errors
/// [`NotRunning::Timeout`] with the last state seen; [`NotRunning::LinkDown`].
pub async fn wait_until_running(
    state: &mut watch::Receiver<RobotState>,
    bound: Duration,
) -> Result<RobotState, NotRunning> {
    let deadline = Instant::now() + bound;
    let mut heartbeat_s: Option<f64> = None;
    loop {
        let s = state.borrow_and_update().clone();
        if shows_script_running(&s) {
            if heartbeat_s.is_some_and(|h| s.script_heartbeat_s > h) {
                return Ok(s);
            }
            heartbeat_s = Some(s.script_heartbeat_s);
        } else {
            heartbeat_s = None;
        }
        match timeout_at(deadline, state.changed()).await {
            Ok(Ok(())) => {}
            Ok(Err(_)) => return Err(NotRunning::LinkDown),
            Err(_) => {
                return Err(NotRunning::Timeout {
                    waited: bound,
                    runtime_state: s.runtime_state(),
                    program_bit: s.is_program_running(),
                    script_status: s.script_status,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> MessageHeader {
        MessageHeader {
            timestamp: 123_456_789,
            source: -2,
        }
    }

    fn round_trip(m: &PrimaryMessage) -> PrimaryMessage {
        let mut bytes = Vec::new();
        m.encode(&mut bytes);
        let len = i32::from_be_bytes(bytes[..4].try_into().unwrap());
        assert_eq!(usize::try_from(len).unwrap(), bytes.len());
        let mut out = Vec::new();
        PrimaryDecoder::new().decode(&bytes, &mut out).unwrap();
        assert_eq!(out.len(), 1);
        PrimaryMessage::parse(&out[0]).unwrap()
    }

    #[test]
    fn every_known_message_round_trips() {
        let messages = [
            PrimaryMessage::Version(VersionMessage {
                header: header(),
                project_name: "URControl".into(),
                major: 5,
                minor: 15,
                bugfix: 2,
                build: 124_513,
                build_date: "10-03-2024, 12:00:00".into(),
            }),
            PrimaryMessage::Text {
                header: header(),
                text: "hello".into(),
            },
            PrimaryMessage::Key {
                header: header(),
                code: 0,
                argument: 0,
                title: PROGRAM_STARTED.into(),
                text: "teslacharge_control".into(),
            },
            PrimaryMessage::RuntimeException {
                header: header(),
                line: 3,
                column: 7,
                text: "syntax_error_on_line:3:x".into(),
            },
            PrimaryMessage::ErrorCode {
                header: header(),
                code: 153,
                argument: 0,
                report_level: 2,
                data_type: 0,
                data: 0,
                text: "Protective stop".into(),
            },
        ];
        for m in &messages {
            assert_eq!(&round_trip(m), m);
        }
    }

    /// A version message as a controller sends it, byte by byte.
    #[test]
    fn a_version_message_decodes_from_its_bytes() {
        let mut b = Vec::new();
        b.extend_from_slice(&0_i32.to_be_bytes()); // length, patched below
        b.push(20);
        b.extend_from_slice(&7_u64.to_be_bytes());
        b.push(0xFE); // source -2
        b.push(3);
        b.push(9);
        b.extend_from_slice(b"URControl");
        b.extend_from_slice(&[3, 15]);
        b.extend_from_slice(&8_i32.to_be_bytes());
        b.extend_from_slice(&106_339_i32.to_be_bytes());
        b.extend_from_slice(b"01-09-2023, 10:00:00");
        let len = i32::try_from(b.len()).unwrap();
        b[..4].copy_from_slice(&len.to_be_bytes());
        let mut out = Vec::new();
        PrimaryDecoder::new().decode(&b, &mut out).unwrap();
        let PrimaryMessage::Version(v) = PrimaryMessage::parse(&out[0]).unwrap() else {
            panic!("a version message");
        };
        assert_eq!((v.major, v.minor, v.bugfix, v.build), (3, 15, 8, 106_339));
        assert_eq!(v.project_name, "URControl");
        assert_eq!(v.header.source, -2);
        assert_eq!(v.build_date, "01-09-2023, 10:00:00");
    }

    #[test]
    fn robot_state_and_unknown_messages_are_skipped_by_length_in_any_chunking() {
        let mut bytes = Vec::new();
        PrimaryMessage::Skipped {
            package_type: package_type::ROBOT_STATE,
            message_type: None,
            body_len: 1200,
        }
        .encode(&mut bytes);
        // A robot message of a type the codec does not know (program label, 1).
        let mut unknown = Vec::new();
        PrimaryMessage::Text {
            header: header(),
            text: "label".into(),
        }
        .encode(&mut unknown);
        unknown[14] = 1;
        bytes.extend_from_slice(&unknown);
        PrimaryMessage::Text {
            header: header(),
            text: "after".into(),
        }
        .encode(&mut bytes);
        for chunk in [1, 3, 7, 64, bytes.len()] {
            let mut d = PrimaryDecoder::new();
            let mut raws = Vec::new();
            for c in bytes.chunks(chunk) {
                d.decode(c, &mut raws).unwrap();
            }
            let msgs: Vec<PrimaryMessage> = raws
                .iter()
                .map(|r| PrimaryMessage::parse(r).unwrap())
                .collect();
            assert_eq!(msgs.len(), 3, "chunk {chunk}");
            assert!(matches!(
                msgs[0],
                PrimaryMessage::Skipped {
                    package_type: 16,
                    message_type: None,
                    body_len: 1200
                }
            ));
            assert!(matches!(
                msgs[1],
                PrimaryMessage::Skipped {
                    package_type: 20,
                    message_type: Some(1),
                    ..
                }
            ));
            assert!(matches!(&msgs[2], PrimaryMessage::Text { text, .. } if text == "after"));
        }
    }

    #[test]
    fn broken_lengths_and_short_bodies_are_errors_not_panics() {
        let mut d = PrimaryDecoder::new();
        let mut out = Vec::new();
        assert_eq!(
            d.decode(&[0, 0, 0, 4, 20], &mut out),
            Err(FramingError::TooShort { length: 4 })
        );
        assert!(
            d.decode(&[0, 0, 0, 9, 20], &mut out).is_err(),
            "stays broken"
        );
        let mut d = PrimaryDecoder::new();
        assert!(matches!(
            d.decode(&[0xFF, 0xFF, 0xFF, 0xFF], &mut out),
            Err(FramingError::TooShort { length: -1 })
        ));
        let mut d = PrimaryDecoder::new();
        assert!(matches!(
            d.decode(&[0x7F, 0, 0, 0], &mut out),
            Err(FramingError::TooLong { .. })
        ));
        // A robot message too short for its header, a version cut after its name length.
        let short = RawPackage {
            package_type: 20,
            body: vec![0; 5],
        };
        assert!(PrimaryMessage::parse(&short).is_err());
        let mut body = vec![0; 8];
        body.extend_from_slice(&[0, 3, 200, b'U']);
        let cut = RawPackage {
            package_type: 20,
            body,
        };
        let e = PrimaryMessage::parse(&cut).unwrap_err();
        assert_eq!(e.message_type, Some(3));
        // Invalid UTF-8 is replaced, not refused.
        let mut body = vec![0; 8];
        body.extend_from_slice(&[0, 0, 0xFF, b'x']);
        let m = PrimaryMessage::parse(&RawPackage {
            package_type: 20,
            body,
        })
        .unwrap();
        assert!(matches!(m, PrimaryMessage::Text { text, .. } if text.ends_with('x')));
    }

    #[test]
    fn errors_say_whether_the_link_or_the_controller_failed() {
        let addr: SocketAddr = "127.0.0.1:30002".parse().unwrap();
        assert!(
            UploadError::Link(LinkError::Closed {
                peer: addr.into(),
                during: "reading"
            })
            .is_link_failure()
        );
        let refused = UploadError::Refused {
            program: "p".into(),
            line: 1,
            column: 1,
            text: "no".into(),
        };
        assert!(refused.is_refusal() && !refused.is_link_failure());
        assert!(
            UploadError::InvalidProgram(ProgramError::NoEnd)
                .to_string()
                .contains("not sent")
        );
    }
}
