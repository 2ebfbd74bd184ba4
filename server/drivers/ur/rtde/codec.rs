//! The RTDE wire format: packages in both directions, protocol v1 and v2, an incremental
//! frame decoder, and recipes that turn data payloads into typed values.
//!
//! # Layout (big-endian throughout)
//! Every package is `uint16 size` (the whole package, header included), `uint8 type`,
//! payload. Per type, from UR's RTDE guide and the two reference clients
//! (`UniversalRobots/RTDE_Python_Client_Library` `rtde/rtde.py`, `rtde/serialize.py`;
//! `UniversalRobots/Universal_Robots_Client_Library` `src/rtde/*.cpp`):
//!
//! | type | client → controller | controller → client |
//! |---|---|---|
//! | `V` 86 | `uint16` protocol version | `uint8` accepted |
//! | `v` 118 | — | 4 × `uint32` major, minor, bugfix, build |
//! | `O` 79 | v2: `float64` frequency, then names; v1: names | v2: `uint8` recipe id, then types; v1: types |
//! | `I` 73 | names | `uint8` recipe id, then types |
//! | `S` 83 / `P` 80 | — | `uint8` accepted |
//! | `U` 85 | `uint8` input recipe id, values | v2: `uint8` recipe id, values; v1: values |
//! | `M` 77 | v2: `uint8` length, message, `uint8` length, source, `uint8` level; v1: `uint8` level, message (rest of the package) | same |
//!
//! Names and types are comma-separated ASCII; a setup answer has one entry per requested
//! name, in order, each a type name, `NOT_FOUND` (unknown name) or `IN_USE` (an input
//! another client owns). The v1/v2 differences of `O`, `U` and `M` are in
//! `control_package_setup_outputs.cpp`, `data_package.cpp` (the recipe id is parsed only
//! for v2, and always written for inputs) and `text_message.cpp`. Before a protocol
//! version is agreed both sides speak v1 (`rtde_client.cpp` sets its parser to 1 before
//! negotiating); `V` itself is the same in every version.
//!
//! Protocol v3 (`R`, read properties, in newer Python clients) is not implemented: a
//! package of an unknown type is framed correctly and reported as
//! [`Malformed::UnknownType`], which a caller may skip.
//!
//! # Robustness
//! Nothing here panics on any input. [`FrameDecoder`] is fed arbitrary chunks and keeps
//! at most `2 × max_package_len` bytes; a declared size below 3 or above
//! `max_package_len` ([`MAX_PACKAGE_LEN`] by default) is a [`Malformed`] error. RTDE has
//! no resynchronisation marker, so that error is final for the stream: the decoder keeps
//! answering it, and the connection has to be dropped.
//!
//! Pure: no I/O, no tokio, no clock.

use thiserror::Error;

use super::value::{Value, ValueType};

/// Bytes of the package header (`uint16 size`, `uint8 type`).
pub const HEADER_LEN: usize = 3;

/// Default limit on one package (bytes, header included). A setup request naming every
/// variable in the table is about 7 KiB; a data package of every output about 3 KiB.
pub const MAX_PACKAGE_LEN: usize = 16 * 1024;

/// Package types (the `uint8 type` of the header).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PackageType {
    /// `V`: request a protocol version.
    RequestProtocolVersion,
    /// `v`: get the controller (URControl) version.
    GetUrcontrolVersion,
    /// `M`: a text message.
    TextMessage,
    /// `U`: a data package.
    DataPackage,
    /// `O`: set up the output recipe.
    SetupOutputs,
    /// `I`: set up an input recipe.
    SetupInputs,
    /// `S`: start synchronisation.
    Start,
    /// `P`: pause synchronisation.
    Pause,
}

impl PackageType {
    /// The header byte.
    #[must_use]
    pub const fn as_u8(self) -> u8 {
        match self {
            Self::RequestProtocolVersion => b'V',
            Self::GetUrcontrolVersion => b'v',
            Self::TextMessage => b'M',
            Self::DataPackage => b'U',
            Self::SetupOutputs => b'O',
            Self::SetupInputs => b'I',
            Self::Start => b'S',
            Self::Pause => b'P',
        }
    }

    /// The type of a header byte, if RTDE v1/v2 defines it.
    #[must_use]
    pub const fn from_u8(kind: u8) -> Option<Self> {
        Some(match kind {
            b'V' => Self::RequestProtocolVersion,
            b'v' => Self::GetUrcontrolVersion,
            b'M' => Self::TextMessage,
            b'U' => Self::DataPackage,
            b'O' => Self::SetupOutputs,
            b'I' => Self::SetupInputs,
            b'S' => Self::Start,
            b'P' => Self::Pause,
            _ => return None,
        })
    }

    /// The letter, for messages.
    #[must_use]
    pub const fn letter(self) -> char {
        self.as_u8() as char
    }
}

/// An RTDE protocol version this codec speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ProtocolVersion {
    /// Version 1 (CB3 before 3.5): no output frequency, no output recipe id.
    V1,
    /// Version 2: output frequency, recipe ids on outputs, structured text messages.
    V2,
}

impl ProtocolVersion {
    /// The number on the wire.
    #[must_use]
    pub const fn as_u16(self) -> u16 {
        match self {
            Self::V1 => 1,
            Self::V2 => 2,
        }
    }

    /// The version of a wire number, if this codec speaks it.
    #[must_use]
    pub const fn from_u16(v: u16) -> Option<Self> {
        match v {
            1 => Some(Self::V1),
            2 => Some(Self::V2),
            _ => None,
        }
    }
}

/// The controller software version (`v` answer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ControllerVersion {
    /// 3 on CB3, 5 on e-Series.
    pub major: u32,
    /// Minor version.
    pub minor: u32,
    /// Bug-fix version.
    pub bugfix: u32,
    /// Build number.
    pub build: u32,
}

impl ControllerVersion {
    /// Whether this is an e-Series (or later) controller: major version 5 or more
    /// (`rtde_client.cpp` picks the CB3 limit below 5).
    #[must_use]
    pub const fn is_e_series(&self) -> bool {
        self.major >= 5
    }
}

impl std::fmt::Display for ControllerVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}.{}.{}.{}",
            self.major, self.minor, self.bugfix, self.build
        )
    }
}

/// Severity of a text message (`serialize.py` `Message`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageLevel {
    /// 0.
    Exception,
    /// 1.
    Error,
    /// 2.
    Warning,
    /// 3.
    Info,
    /// Any other byte, kept as sent.
    Other(u8),
}

impl MessageLevel {
    /// The byte on the wire.
    #[must_use]
    pub const fn as_u8(self) -> u8 {
        match self {
            Self::Exception => 0,
            Self::Error => 1,
            Self::Warning => 2,
            Self::Info => 3,
            Self::Other(b) => b,
        }
    }

    /// The level of a byte.
    #[must_use]
    pub const fn from_u8(b: u8) -> Self {
        match b {
            0 => Self::Exception,
            1 => Self::Error,
            2 => Self::Warning,
            3 => Self::Info,
            other => Self::Other(other),
        }
    }
}

/// A text message (`M`), either direction. Protocol v1 has no source; it is sent empty.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TextMessage {
    /// The text (invalid UTF-8 is replaced, not refused).
    pub message: String,
    /// Who sent it (v2 only).
    pub source: String,
    /// Severity.
    pub level: MessageLevel,
}

/// One entry of a setup answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SetupAnswer {
    /// The variable exists; its type.
    Type(ValueType),
    /// `NOT_FOUND`: the controller does not know the name (for this direction).
    NotFound,
    /// `IN_USE`: another client owns this input.
    InUse,
}

impl SetupAnswer {
    /// The token on the wire.
    #[must_use]
    pub const fn token(self) -> &'static str {
        match self {
            Self::Type(t) => t.name(),
            Self::NotFound => "NOT_FOUND",
            Self::InUse => "IN_USE",
        }
    }

    fn parse(token: &str) -> Result<Self, Malformed> {
        match token {
            "NOT_FOUND" => Ok(Self::NotFound),
            "IN_USE" => Ok(Self::InUse),
            t => {
                ValueType::from_name(t)
                    .map(Self::Type)
                    .ok_or_else(|| Malformed::UnknownValueType {
                        token: t.chars().take(40).collect(),
                    })
            }
        }
    }
}

/// A package sent by a client to the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// `V`: ask for a protocol version (the number is kept as sent, so a server can refuse
    /// versions it does not speak).
    RequestProtocolVersion {
        /// The version asked for.
        version: u16,
    },
    /// `v`.
    GetUrcontrolVersion,
    /// `O`. `frequency_hz` is present exactly in protocol v2.
    SetupOutputs {
        /// Output frequency (v2), Hz.
        frequency_hz: Option<f64>,
        /// Variable names, in order.
        names: Vec<String>,
    },
    /// `I`.
    SetupInputs {
        /// Variable names, in order.
        names: Vec<String>,
    },
    /// `S`.
    Start,
    /// `P`.
    Pause,
    /// `U`: values for input recipe `recipe_id` (decode with its [`Recipe`]).
    Data {
        /// The input recipe's id.
        recipe_id: u8,
        /// The packed values.
        payload: Vec<u8>,
    },
    /// `M`.
    TextMessage(TextMessage),
}

/// A package sent by the controller to a client.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// `V`.
    ProtocolVersion {
        /// Whether the version asked for is now in use.
        accepted: bool,
    },
    /// `v`.
    UrcontrolVersion(ControllerVersion),
    /// `O`. `recipe_id` is present exactly in protocol v2.
    SetupOutputs {
        /// The output recipe's id (v2); 0 marks an invalid recipe.
        recipe_id: Option<u8>,
        /// One entry per requested name.
        answers: Vec<SetupAnswer>,
    },
    /// `I`.
    SetupInputs {
        /// The input recipe's id; 0 marks an invalid recipe.
        recipe_id: u8,
        /// One entry per requested name.
        answers: Vec<SetupAnswer>,
    },
    /// `S`.
    Start {
        /// Whether synchronisation runs now.
        accepted: bool,
    },
    /// `P`.
    Pause {
        /// Whether synchronisation is paused now.
        accepted: bool,
    },
    /// `U`: output values (decode with the output [`Recipe`]). `recipe_id` is present
    /// exactly in protocol v2.
    Data {
        /// The output recipe's id (v2).
        recipe_id: Option<u8>,
        /// The packed values.
        payload: Vec<u8>,
    },
    /// `M`.
    TextMessage(TextMessage),
}

/// Errors of this layer.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CodecError {
    /// Bytes that are not a valid RTDE package.
    #[error("malformed RTDE package: {0}")]
    Malformed(#[from] Malformed),
    /// Something too long to encode.
    #[error("cannot encode: {what} is {len} bytes, at most {max} fit")]
    TooLong {
        /// What was too long.
        what: &'static str,
        /// Its length (bytes).
        len: usize,
        /// The limit (bytes).
        max: usize,
    },
    /// A recipe given the wrong number of values.
    #[error("the recipe has {expected} variables, {actual} values were given")]
    ValueCount {
        /// Variables in the recipe.
        expected: usize,
        /// Values given.
        actual: usize,
    },
    /// A recipe given a value of the wrong type.
    #[error("value {index} ({name}) is {actual}, the recipe says {expected}")]
    ValueType {
        /// Position in the recipe.
        index: usize,
        /// Variable name.
        name: String,
        /// The recipe's type.
        expected: ValueType,
        /// The value's type.
        actual: ValueType,
    },
}

/// Why bytes are not a valid package.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum Malformed {
    /// The size field is below the header length.
    #[error("declared size {size} is below the {HEADER_LEN}-byte header")]
    SizeTooSmall {
        /// The declared size.
        size: u16,
    },
    /// The size field exceeds the decoder's limit.
    #[error("declared size {size} exceeds the limit of {max} bytes")]
    SizeTooLarge {
        /// The declared size.
        size: u16,
        /// The limit.
        max: usize,
    },
    /// The decoder was handed more than it may buffer.
    #[error("{buffered} bytes buffered and {incoming} more offered; capacity {capacity}")]
    BufferFull {
        /// Bytes already buffered.
        buffered: usize,
        /// Bytes offered.
        incoming: usize,
        /// The capacity.
        capacity: usize,
    },
    /// A header type byte that RTDE v1/v2 does not define.
    #[error("unknown package type {kind:#04x}")]
    UnknownType {
        /// The byte.
        kind: u8,
    },
    /// A payload of the wrong length for its type.
    #[error("package '{kind}' has a {len}-byte payload, expected {expected}")]
    PayloadLength {
        /// The package type letter.
        kind: char,
        /// Its payload length.
        len: usize,
        /// The length the layout requires.
        expected: usize,
    },
    /// A payload shorter than its fixed part.
    #[error("package '{kind}' has a {len}-byte payload, at least {min} are needed")]
    PayloadTooShort {
        /// The package type letter.
        kind: char,
        /// Its payload length.
        len: usize,
        /// The fixed part's length.
        min: usize,
    },
    /// Names or types that are not UTF-8.
    #[error("package '{kind}' holds text that is not UTF-8")]
    NotUtf8 {
        /// The package type letter.
        kind: char,
    },
    /// A setup answer token that is neither a type, `NOT_FOUND` nor `IN_USE`.
    #[error("unknown variable type {token:?} in a setup answer")]
    UnknownValueType {
        /// The token (at most 40 characters of it).
        token: String,
    },
    /// A data payload whose length does not match its recipe.
    #[error("data payload of {len} bytes for recipe {recipe_id}, which packs {expected}")]
    DataLength {
        /// The recipe's id.
        recipe_id: u8,
        /// The payload length.
        len: usize,
        /// The recipe's packed length.
        expected: usize,
    },
}

/// One framed package: its type byte and payload (the header stripped).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawPackage {
    /// The header's type byte.
    pub kind: u8,
    /// The payload.
    pub payload: Vec<u8>,
}

impl RawPackage {
    /// Encodes a package: header and payload.
    ///
    /// # Errors
    /// [`CodecError::TooLong`] if the package would exceed [`MAX_PACKAGE_LEN`].
    pub fn encode(kind: u8, payload: &[u8], out: &mut Vec<u8>) -> Result<(), CodecError> {
        let total = HEADER_LEN + payload.len();
        let size = u16::try_from(total)
            .ok()
            .filter(|_| total <= MAX_PACKAGE_LEN)
            .ok_or(CodecError::TooLong {
                what: "package",
                len: total,
                max: MAX_PACKAGE_LEN,
            })?;
        out.extend_from_slice(&size.to_be_bytes());
        out.push(kind);
        out.extend_from_slice(payload);
        Ok(())
    }
}

/// Splits a byte stream into packages, fed arbitrary chunks (module docs).
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    /// Bytes of `buf` already handed out.
    start: usize,
    max_package_len: usize,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameDecoder {
    /// A decoder with the default limit [`MAX_PACKAGE_LEN`].
    #[must_use]
    pub fn new() -> Self {
        Self::with_max_package_len(MAX_PACKAGE_LEN)
    }

    /// A decoder that refuses packages longer than `max` bytes (clamped to
    /// `HEADER_LEN..=65535`).
    #[must_use]
    pub fn with_max_package_len(max: usize) -> Self {
        Self {
            buf: Vec::new(),
            start: 0,
            max_package_len: max.clamp(HEADER_LEN, usize::from(u16::MAX)),
        }
    }

    /// Most bytes the decoder holds: two packages' worth.
    #[must_use]
    pub const fn capacity(&self) -> usize {
        2 * self.max_package_len
    }

    /// Bytes buffered and not yet returned as packages.
    #[must_use]
    pub fn buffered(&self) -> usize {
        self.buf.len() - self.start
    }

    /// Appends a chunk.
    ///
    /// # Errors
    /// [`Malformed::BufferFull`] if it would exceed [`Self::capacity`]; nothing is taken.
    pub fn push(&mut self, chunk: &[u8]) -> Result<(), Malformed> {
        if self.buffered() + chunk.len() > self.capacity() {
            return Err(Malformed::BufferFull {
                buffered: self.buffered(),
                incoming: chunk.len(),
                capacity: self.capacity(),
            });
        }
        if self.start > 0 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(chunk);
        Ok(())
    }

    /// The next whole package, if one is buffered.
    ///
    /// # Errors
    /// [`Malformed::SizeTooSmall`] / [`Malformed::SizeTooLarge`] for a bad size field; the
    /// bad header stays at the front, so the error repeats (module docs).
    pub fn next_package(&mut self) -> Result<Option<RawPackage>, Malformed> {
        let rest = self.buf.get(self.start..).unwrap_or_default();
        let [s0, s1, kind, ..] = *rest else {
            return Ok(None);
        };
        let size = u16::from_be_bytes([s0, s1]);
        let len = usize::from(size);
        if len < HEADER_LEN {
            return Err(Malformed::SizeTooSmall { size });
        }
        if len > self.max_package_len {
            return Err(Malformed::SizeTooLarge {
                size,
                max: self.max_package_len,
            });
        }
        let Some(payload) = rest.get(HEADER_LEN..len) else {
            return Ok(None);
        };
        let package = RawPackage {
            kind,
            payload: payload.to_vec(),
        };
        self.start += len;
        if self.start == self.buf.len() {
            self.buf.clear();
            self.start = 0;
        }
        Ok(Some(package))
    }

    /// Feeds a chunk of any length and appends every whole package to `out`, keeping the
    /// buffer within its capacity by draining between slices.
    ///
    /// # Errors
    /// A bad size field (see [`Self::next_package`]); the packages before it are in `out`.
    pub fn decode(&mut self, chunk: &[u8], out: &mut Vec<RawPackage>) -> Result<(), Malformed> {
        for slice in chunk.chunks(self.max_package_len) {
            self.push(slice)?;
            while let Some(p) = self.next_package()? {
                out.push(p);
            }
        }
        Ok(())
    }
}

/// Encodes a comma-separated name list.
fn join_names(names: &[String], out: &mut Vec<u8>) {
    for (i, name) in names.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(name.as_bytes());
    }
}

/// Parses a comma-separated list; surrounding blanks are trimmed and empty entries
/// (a trailing comma, as real clients send) dropped.
fn split_list(kind: char, bytes: &[u8]) -> Result<Vec<&str>, Malformed> {
    let text = std::str::from_utf8(bytes).map_err(|_| Malformed::NotUtf8 { kind })?;
    Ok(text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .collect())
}

fn parse_names(kind: char, bytes: &[u8]) -> Result<Vec<String>, Malformed> {
    Ok(split_list(kind, bytes)?
        .into_iter()
        .map(str::to_owned)
        .collect())
}

fn parse_answers(kind: char, bytes: &[u8]) -> Result<Vec<SetupAnswer>, Malformed> {
    split_list(kind, bytes)?
        .into_iter()
        .map(SetupAnswer::parse)
        .collect()
}

fn join_answers(answers: &[SetupAnswer], out: &mut Vec<u8>) {
    for (i, a) in answers.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.extend_from_slice(a.token().as_bytes());
    }
}

fn exact(kind: PackageType, payload: &[u8], expected: usize) -> Result<(), Malformed> {
    if payload.len() == expected {
        Ok(())
    } else {
        Err(Malformed::PayloadLength {
            kind: kind.letter(),
            len: payload.len(),
            expected,
        })
    }
}

fn split_first(kind: PackageType, payload: &[u8]) -> Result<(u8, &[u8]), Malformed> {
    payload
        .split_first()
        .map(|(b, rest)| (*b, rest))
        .ok_or(Malformed::PayloadTooShort {
            kind: kind.letter(),
            len: 0,
            min: 1,
        })
}

fn parse_bool(kind: PackageType, payload: &[u8]) -> Result<bool, Malformed> {
    exact(kind, payload, 1)?;
    Ok(payload.first().is_some_and(|b| *b != 0))
}

impl TextMessage {
    fn parse(payload: &[u8], protocol: ProtocolVersion) -> Result<Self, Malformed> {
        let kind = PackageType::TextMessage;
        let short = |min| Malformed::PayloadTooShort {
            kind: kind.letter(),
            len: payload.len(),
            min,
        };
        match protocol {
            ProtocolVersion::V1 => {
                let (level, text) = split_first(kind, payload)?;
                Ok(Self {
                    message: String::from_utf8_lossy(text).into_owned(),
                    source: String::new(),
                    level: MessageLevel::from_u8(level),
                })
            }
            ProtocolVersion::V2 => {
                let (&msg_len, rest) = payload.split_first().ok_or_else(|| short(3))?;
                let msg_len = usize::from(msg_len);
                let message = rest.get(..msg_len).ok_or_else(|| short(3 + msg_len))?;
                let rest = rest.get(msg_len..).unwrap_or_default();
                let (&src_len, rest) = rest.split_first().ok_or_else(|| short(3 + msg_len))?;
                let src_len = usize::from(src_len);
                let source = rest
                    .get(..src_len)
                    .ok_or_else(|| short(3 + msg_len + src_len))?;
                let rest = rest.get(src_len..).unwrap_or_default();
                let expected = 3 + msg_len + src_len;
                let [level] = *rest else {
                    return Err(Malformed::PayloadLength {
                        kind: kind.letter(),
                        len: payload.len(),
                        expected,
                    });
                };
                Ok(Self {
                    message: String::from_utf8_lossy(message).into_owned(),
                    source: String::from_utf8_lossy(source).into_owned(),
                    level: MessageLevel::from_u8(level),
                })
            }
        }
    }

    fn encode_payload(
        &self,
        protocol: ProtocolVersion,
        out: &mut Vec<u8>,
    ) -> Result<(), CodecError> {
        match protocol {
            ProtocolVersion::V1 => {
                out.push(self.level.as_u8());
                out.extend_from_slice(self.message.as_bytes());
            }
            ProtocolVersion::V2 => {
                for (what, text) in [("message", &self.message), ("source", &self.source)] {
                    let len = u8::try_from(text.len()).map_err(|_| CodecError::TooLong {
                        what,
                        len: text.len(),
                        max: usize::from(u8::MAX),
                    })?;
                    out.push(len);
                    out.extend_from_slice(text.as_bytes());
                }
                out.push(self.level.as_u8());
            }
        }
        Ok(())
    }
}

impl Request {
    /// The package type.
    #[must_use]
    pub const fn package_type(&self) -> PackageType {
        match self {
            Self::RequestProtocolVersion { .. } => PackageType::RequestProtocolVersion,
            Self::GetUrcontrolVersion => PackageType::GetUrcontrolVersion,
            Self::SetupOutputs { .. } => PackageType::SetupOutputs,
            Self::SetupInputs { .. } => PackageType::SetupInputs,
            Self::Start => PackageType::Start,
            Self::Pause => PackageType::Pause,
            Self::Data { .. } => PackageType::DataPackage,
            Self::TextMessage(_) => PackageType::TextMessage,
        }
    }

    /// Parses a framed package sent by a client, in the connection's protocol.
    ///
    /// # Errors
    /// [`Malformed`] if the payload does not fit the type's layout.
    pub fn parse(raw: &RawPackage, protocol: ProtocolVersion) -> Result<Self, Malformed> {
        let kind =
            PackageType::from_u8(raw.kind).ok_or(Malformed::UnknownType { kind: raw.kind })?;
        let p = raw.payload.as_slice();
        Ok(match kind {
            PackageType::RequestProtocolVersion => {
                exact(kind, p, 2)?;
                Self::RequestProtocolVersion {
                    version: u16::from_be_bytes([p[0], p[1]]),
                }
            }
            PackageType::GetUrcontrolVersion => {
                exact(kind, p, 0)?;
                Self::GetUrcontrolVersion
            }
            PackageType::SetupOutputs => match protocol {
                ProtocolVersion::V1 => Self::SetupOutputs {
                    frequency_hz: None,
                    names: parse_names(kind.letter(), p)?,
                },
                ProtocolVersion::V2 => {
                    let (freq, names) =
                        p.split_first_chunk::<8>()
                            .ok_or(Malformed::PayloadTooShort {
                                kind: kind.letter(),
                                len: p.len(),
                                min: 8,
                            })?;
                    Self::SetupOutputs {
                        frequency_hz: Some(f64::from_be_bytes(*freq)),
                        names: parse_names(kind.letter(), names)?,
                    }
                }
            },
            PackageType::SetupInputs => Self::SetupInputs {
                names: parse_names(kind.letter(), p)?,
            },
            PackageType::Start => {
                exact(kind, p, 0)?;
                Self::Start
            }
            PackageType::Pause => {
                exact(kind, p, 0)?;
                Self::Pause
            }
            PackageType::DataPackage => {
                let (recipe_id, payload) = split_first(kind, p)?;
                Self::Data {
                    recipe_id,
                    payload: payload.to_vec(),
                }
            }
            PackageType::TextMessage => Self::TextMessage(TextMessage::parse(p, protocol)?),
        })
    }

    /// Appends the encoded package in the connection's protocol. A v2 `SetupOutputs`
    /// without a frequency is sent with 125 Hz; a frequency in v1 is dropped (v1 has none).
    ///
    /// # Errors
    /// [`CodecError::TooLong`] for a package over [`MAX_PACKAGE_LEN`] or a v2 text field
    /// over 255 bytes.
    pub fn encode(&self, protocol: ProtocolVersion, out: &mut Vec<u8>) -> Result<(), CodecError> {
        let mut payload = Vec::new();
        match self {
            Self::RequestProtocolVersion { version } => {
                payload.extend_from_slice(&version.to_be_bytes());
            }
            Self::GetUrcontrolVersion | Self::Start | Self::Pause => {}
            Self::SetupOutputs {
                frequency_hz,
                names,
            } => {
                if protocol == ProtocolVersion::V2 {
                    payload.extend_from_slice(&frequency_hz.unwrap_or(125.0).to_be_bytes());
                }
                join_names(names, &mut payload);
            }
            Self::SetupInputs { names } => join_names(names, &mut payload),
            Self::Data {
                recipe_id,
                payload: values,
            } => {
                payload.push(*recipe_id);
                payload.extend_from_slice(values);
            }
            Self::TextMessage(m) => m.encode_payload(protocol, &mut payload)?,
        }
        RawPackage::encode(self.package_type().as_u8(), &payload, out)
    }
}

impl Reply {
    /// The package type.
    #[must_use]
    pub const fn package_type(&self) -> PackageType {
        match self {
            Self::ProtocolVersion { .. } => PackageType::RequestProtocolVersion,
            Self::UrcontrolVersion(_) => PackageType::GetUrcontrolVersion,
            Self::SetupOutputs { .. } => PackageType::SetupOutputs,
            Self::SetupInputs { .. } => PackageType::SetupInputs,
            Self::Start { .. } => PackageType::Start,
            Self::Pause { .. } => PackageType::Pause,
            Self::Data { .. } => PackageType::DataPackage,
            Self::TextMessage(_) => PackageType::TextMessage,
        }
    }

    /// Parses a framed package sent by the controller, in the connection's protocol.
    ///
    /// # Errors
    /// [`Malformed`] if the payload does not fit the type's layout.
    pub fn parse(raw: &RawPackage, protocol: ProtocolVersion) -> Result<Self, Malformed> {
        let kind =
            PackageType::from_u8(raw.kind).ok_or(Malformed::UnknownType { kind: raw.kind })?;
        let p = raw.payload.as_slice();
        let v2 = protocol == ProtocolVersion::V2;
        Ok(match kind {
            PackageType::RequestProtocolVersion => Self::ProtocolVersion {
                accepted: parse_bool(kind, p)?,
            },
            PackageType::GetUrcontrolVersion => {
                exact(kind, p, 16)?;
                let word = |i: usize| u32::from_be_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
                Self::UrcontrolVersion(ControllerVersion {
                    major: word(0),
                    minor: word(4),
                    bugfix: word(8),
                    build: word(12),
                })
            }
            PackageType::SetupOutputs => {
                if v2 {
                    let (id, types) = split_first(kind, p)?;
                    Self::SetupOutputs {
                        recipe_id: Some(id),
                        answers: parse_answers(kind.letter(), types)?,
                    }
                } else {
                    Self::SetupOutputs {
                        recipe_id: None,
                        answers: parse_answers(kind.letter(), p)?,
                    }
                }
            }
            PackageType::SetupInputs => {
                let (id, types) = split_first(kind, p)?;
                Self::SetupInputs {
                    recipe_id: id,
                    answers: parse_answers(kind.letter(), types)?,
                }
            }
            PackageType::Start => Self::Start {
                accepted: parse_bool(kind, p)?,
            },
            PackageType::Pause => Self::Pause {
                accepted: parse_bool(kind, p)?,
            },
            PackageType::DataPackage => {
                if v2 {
                    let (id, values) = split_first(kind, p)?;
                    Self::Data {
                        recipe_id: Some(id),
                        payload: values.to_vec(),
                    }
                } else {
                    Self::Data {
                        recipe_id: None,
                        payload: p.to_vec(),
                    }
                }
            }
            PackageType::TextMessage => Self::TextMessage(TextMessage::parse(p, protocol)?),
        })
    }

    /// Appends the encoded package in the connection's protocol: the optional recipe ids
    /// are written in v2 (0 if absent) and dropped in v1.
    ///
    /// # Errors
    /// [`CodecError::TooLong`] as for [`Request::encode`].
    pub fn encode(&self, protocol: ProtocolVersion, out: &mut Vec<u8>) -> Result<(), CodecError> {
        let v2 = protocol == ProtocolVersion::V2;
        let mut payload = Vec::new();
        match self {
            Self::ProtocolVersion { accepted }
            | Self::Start { accepted }
            | Self::Pause { accepted } => payload.push(u8::from(*accepted)),
            Self::UrcontrolVersion(v) => {
                for word in [v.major, v.minor, v.bugfix, v.build] {
                    payload.extend_from_slice(&word.to_be_bytes());
                }
            }
            Self::SetupOutputs { recipe_id, answers } => {
                if v2 {
                    payload.push(recipe_id.unwrap_or(0));
                }
                join_answers(answers, &mut payload);
            }
            Self::SetupInputs { recipe_id, answers } => {
                payload.push(*recipe_id);
                join_answers(answers, &mut payload);
            }
            Self::Data {
                recipe_id,
                payload: values,
            } => {
                if v2 {
                    payload.push(recipe_id.unwrap_or(0));
                }
                payload.extend_from_slice(values);
            }
            Self::TextMessage(m) => m.encode_payload(protocol, &mut payload)?,
        }
        RawPackage::encode(self.package_type().as_u8(), &payload, out)
    }
}

/// A recipe: the variables of one data package, in order, with their types.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recipe {
    id: u8,
    names: Vec<String>,
    types: Vec<ValueType>,
    packed_len: usize,
}

impl Recipe {
    /// A recipe of `names` with `types` (one each).
    ///
    /// # Errors
    /// [`CodecError::ValueCount`] if the lengths differ.
    pub fn new(id: u8, names: Vec<String>, types: Vec<ValueType>) -> Result<Self, CodecError> {
        if names.len() != types.len() {
            return Err(CodecError::ValueCount {
                expected: names.len(),
                actual: types.len(),
            });
        }
        let packed_len = types.iter().map(|t| t.size_bytes()).sum();
        Ok(Self {
            id,
            names,
            types,
            packed_len,
        })
    }

    /// The recipe id the controller assigned.
    #[must_use]
    pub const fn id(&self) -> u8 {
        self.id
    }

    /// The variable names, in order.
    #[must_use]
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The types, in order.
    #[must_use]
    pub fn types(&self) -> &[ValueType] {
        &self.types
    }

    /// Bytes the values take in a data package.
    #[must_use]
    pub const fn packed_len(&self) -> usize {
        self.packed_len
    }

    /// Position of a variable.
    #[must_use]
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Decodes a data payload (values only, no recipe id) into `out` (cleared first).
    ///
    /// # Errors
    /// [`Malformed::DataLength`] if the payload is not exactly [`Self::packed_len`] bytes.
    pub fn decode_into(&self, payload: &[u8], out: &mut Vec<Value>) -> Result<(), Malformed> {
        if payload.len() != self.packed_len {
            return Err(Malformed::DataLength {
                recipe_id: self.id,
                len: payload.len(),
                expected: self.packed_len,
            });
        }
        out.clear();
        let mut at = 0;
        for &ty in &self.types {
            let rest = payload.get(at..).unwrap_or_default();
            let (v, n) = Value::decode(ty, rest).ok_or(Malformed::DataLength {
                recipe_id: self.id,
                len: payload.len(),
                expected: self.packed_len,
            })?;
            out.push(v);
            at += n;
        }
        Ok(())
    }

    /// Decodes a data payload into a new vector.
    ///
    /// # Errors
    /// As [`Self::decode_into`].
    pub fn decode(&self, payload: &[u8]) -> Result<Vec<Value>, Malformed> {
        let mut out = Vec::with_capacity(self.types.len());
        self.decode_into(payload, &mut out)?;
        Ok(out)
    }

    /// Packs values (one per variable, of its type) into `out`.
    ///
    /// # Errors
    /// [`CodecError::ValueCount`] or [`CodecError::ValueType`].
    pub fn encode(&self, values: &[Value], out: &mut Vec<u8>) -> Result<(), CodecError> {
        if values.len() != self.types.len() {
            return Err(CodecError::ValueCount {
                expected: self.types.len(),
                actual: values.len(),
            });
        }
        for (index, (v, &ty)) in values.iter().zip(&self.types).enumerate() {
            if v.value_type() != ty {
                return Err(CodecError::ValueType {
                    index,
                    name: self.names.get(index).cloned().unwrap_or_default(),
                    expected: ty,
                    actual: v.value_type(),
                });
            }
        }
        out.reserve(self.packed_len);
        for v in values {
            v.encode(out);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frames(bytes: &[u8]) -> Vec<RawPackage> {
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        d.decode(bytes, &mut out).unwrap();
        assert_eq!(d.buffered(), 0, "whole packages only");
        out
    }

    fn one(bytes: &[u8]) -> RawPackage {
        let mut f = frames(bytes);
        assert_eq!(f.len(), 1);
        f.remove(0)
    }

    fn enc_req(r: &Request, p: ProtocolVersion) -> Vec<u8> {
        let mut out = Vec::new();
        r.encode(p, &mut out).unwrap();
        out
    }

    fn enc_rep(r: &Reply, p: ProtocolVersion) -> Vec<u8> {
        let mut out = Vec::new();
        r.encode(p, &mut out).unwrap();
        out
    }

    const V1: ProtocolVersion = ProtocolVersion::V1;
    const V2: ProtocolVersion = ProtocolVersion::V2;

    #[test]
    fn protocol_version_request_and_answer_match_the_guide() {
        let req = Request::RequestProtocolVersion { version: 2 };
        assert_eq!(enc_req(&req, V1), [0x00, 0x05, 0x56, 0x00, 0x02]);
        assert_eq!(
            Request::parse(&one(&[0x00, 0x05, 0x56, 0x00, 0x02]), V1),
            Ok(req)
        );
        let ok = [0x00, 0x04, 0x56, 0x01];
        assert_eq!(
            Reply::parse(&one(&ok), V1),
            Ok(Reply::ProtocolVersion { accepted: true })
        );
        assert_eq!(
            enc_rep(&Reply::ProtocolVersion { accepted: false }, V2),
            [0x00, 0x04, 0x56, 0x00]
        );
    }

    #[test]
    fn controller_version_is_four_big_endian_words() {
        assert_eq!(
            enc_req(&Request::GetUrcontrolVersion, V2),
            [0x00, 0x03, 0x76]
        );
        let bytes = [
            0x00, 0x13, 0x76, 0, 0, 0, 5, 0, 0, 0, 15, 0, 0, 0, 2, 0, 1, 0xE2, 0x40,
        ];
        let v = ControllerVersion {
            major: 5,
            minor: 15,
            bugfix: 2,
            build: 123_456,
        };
        assert_eq!(
            Reply::parse(&one(&bytes), V2),
            Ok(Reply::UrcontrolVersion(v))
        );
        assert_eq!(enc_rep(&Reply::UrcontrolVersion(v), V2), bytes);
        assert!(v.is_e_series());
        assert_eq!(v.to_string(), "5.15.2.123456");
    }

    #[test]
    fn setup_outputs_request_has_a_frequency_only_in_v2() {
        let req = Request::SetupOutputs {
            frequency_hz: Some(125.0),
            names: vec!["timestamp".into(), "actual_q".into()],
        };
        let mut v2 = vec![0x00, 0x1D, b'O', 0x40, 0x5F, 0x40, 0, 0, 0, 0, 0];
        v2.extend_from_slice(b"timestamp,actual_q");
        assert_eq!(enc_req(&req, V2), v2);
        assert_eq!(Request::parse(&one(&v2), V2), Ok(req));

        let mut v1 = vec![0x00, 0x15, b'O'];
        v1.extend_from_slice(b"timestamp,actual_q");
        let parsed = Request::parse(&one(&v1), V1).unwrap();
        assert_eq!(
            parsed,
            Request::SetupOutputs {
                frequency_hz: None,
                names: vec!["timestamp".into(), "actual_q".into()]
            }
        );
        assert_eq!(enc_req(&parsed, V1), v1);
    }

    #[test]
    fn trailing_commas_and_blanks_in_name_lists_are_accepted() {
        let mut bytes = vec![0x00, 0x00, b'I'];
        bytes.extend_from_slice(b"input_int_register_24, input_double_register_24,");
        let len = u16::try_from(bytes.len()).unwrap().to_be_bytes();
        bytes[..2].copy_from_slice(&len);
        assert_eq!(
            Request::parse(&one(&bytes), V2),
            Ok(Request::SetupInputs {
                names: vec![
                    "input_int_register_24".into(),
                    "input_double_register_24".into()
                ]
            })
        );
    }

    #[test]
    fn setup_answers_carry_an_id_in_v2_and_name_not_found_and_in_use() {
        let mut v2 = vec![0x00, 0x00, b'O', 1];
        v2.extend_from_slice(b"DOUBLE,NOT_FOUND,VECTOR6D");
        let len = u16::try_from(v2.len()).unwrap().to_be_bytes();
        v2[..2].copy_from_slice(&len);
        let reply = Reply::SetupOutputs {
            recipe_id: Some(1),
            answers: vec![
                SetupAnswer::Type(ValueType::Double),
                SetupAnswer::NotFound,
                SetupAnswer::Type(ValueType::Vector6d),
            ],
        };
        assert_eq!(Reply::parse(&one(&v2), V2), Ok(reply.clone()));
        assert_eq!(enc_rep(&reply, V2), v2);

        // v1: the same types without the id byte.
        let v1 = enc_rep(&reply, V1);
        assert_eq!(&v1[3..], b"DOUBLE,NOT_FOUND,VECTOR6D");
        assert_eq!(
            Reply::parse(&one(&v1), V1),
            Ok(Reply::SetupOutputs {
                recipe_id: None,
                answers: vec![
                    SetupAnswer::Type(ValueType::Double),
                    SetupAnswer::NotFound,
                    SetupAnswer::Type(ValueType::Vector6d)
                ]
            })
        );

        let mut inputs = vec![0x00, 0x00, b'I', 0];
        inputs.extend_from_slice(b"IN_USE,INT32");
        let len = u16::try_from(inputs.len()).unwrap().to_be_bytes();
        inputs[..2].copy_from_slice(&len);
        assert_eq!(
            Reply::parse(&one(&inputs), V1),
            Ok(Reply::SetupInputs {
                recipe_id: 0,
                answers: vec![SetupAnswer::InUse, SetupAnswer::Type(ValueType::Int32)]
            })
        );
        let mut bad = vec![0x00, 0x0A, b'I', 1];
        bad.extend_from_slice(b"FLOAT7");
        assert!(matches!(
            Reply::parse(&one(&bad), V2),
            Err(Malformed::UnknownValueType { .. })
        ));
    }

    #[test]
    fn start_and_pause_are_empty_requests_answered_with_one_byte() {
        assert_eq!(enc_req(&Request::Start, V2), [0x00, 0x03, b'S']);
        assert_eq!(enc_req(&Request::Pause, V1), [0x00, 0x03, b'P']);
        assert_eq!(
            Reply::parse(&one(&[0x00, 0x04, b'S', 1]), V2),
            Ok(Reply::Start { accepted: true })
        );
        assert_eq!(
            Reply::parse(&one(&[0x00, 0x04, b'P', 0]), V2),
            Ok(Reply::Pause { accepted: false })
        );
        assert_eq!(
            Reply::parse(&one(&[0x00, 0x03, b'S']), V2),
            Err(Malformed::PayloadLength {
                kind: 'S',
                len: 0,
                expected: 1
            })
        );
    }

    #[test]
    fn data_packages_carry_the_output_recipe_id_only_in_v2() {
        let recipe = Recipe::new(
            1,
            vec!["timestamp".into(), "robot_mode".into()],
            vec![ValueType::Double, ValueType::Int32],
        )
        .unwrap();
        let mut values = Vec::new();
        recipe
            .encode(&[Value::Double(2.0), Value::Int32(7)], &mut values)
            .unwrap();
        assert_eq!(values, [0x40, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 7]);

        let v2 = enc_rep(
            &Reply::Data {
                recipe_id: Some(1),
                payload: values.clone(),
            },
            V2,
        );
        assert_eq!(&v2[..4], [0x00, 0x10, b'U', 1]);
        let v1 = enc_rep(
            &Reply::Data {
                recipe_id: Some(1),
                payload: values.clone(),
            },
            V1,
        );
        assert_eq!(&v1[..3], [0x00, 0x0F, b'U']);
        let Ok(Reply::Data { recipe_id, payload }) = Reply::parse(&one(&v1), V1) else {
            panic!("a data package");
        };
        assert_eq!(recipe_id, None);
        assert_eq!(
            recipe.decode(&payload),
            Ok(vec![Value::Double(2.0), Value::Int32(7)])
        );
        assert_eq!(
            recipe.decode(&payload[1..]),
            Err(Malformed::DataLength {
                recipe_id: 1,
                len: 11,
                expected: 12
            })
        );
        // Input data always carries its recipe id, in either protocol.
        let input = Request::Data {
            recipe_id: 3,
            payload: vec![0, 0, 0, 9],
        };
        assert_eq!(enc_req(&input, V1), [0x00, 0x08, b'U', 3, 0, 0, 0, 9]);
        assert_eq!(Request::parse(&one(&enc_req(&input, V1)), V1), Ok(input));
    }

    #[test]
    fn recipes_refuse_wrong_counts_and_types() {
        let r = Recipe::new(2, vec!["a".into()], vec![ValueType::Int32]).unwrap();
        let mut out = Vec::new();
        assert_eq!(
            r.encode(&[], &mut out),
            Err(CodecError::ValueCount {
                expected: 1,
                actual: 0
            })
        );
        assert!(matches!(
            r.encode(&[Value::Double(1.0)], &mut out),
            Err(CodecError::ValueType { index: 0, .. })
        ));
        assert!(Recipe::new(1, vec!["a".into()], vec![]).is_err());
    }

    #[test]
    fn text_messages_in_both_layouts() {
        let m = TextMessage {
            message: "hi".into(),
            source: "ctl".into(),
            level: MessageLevel::Warning,
        };
        let v2 = enc_rep(&Reply::TextMessage(m.clone()), V2);
        assert_eq!(
            v2,
            [0x00, 0x0B, b'M', 2, b'h', b'i', 3, b'c', b't', b'l', 2]
        );
        assert_eq!(
            Reply::parse(&one(&v2), V2),
            Ok(Reply::TextMessage(m.clone()))
        );
        let v1 = enc_rep(&Reply::TextMessage(m), V1);
        assert_eq!(v1, [0x00, 0x06, b'M', 2, b'h', b'i']);
        assert_eq!(
            Reply::parse(&one(&v1), V1),
            Ok(Reply::TextMessage(TextMessage {
                message: "hi".into(),
                source: String::new(),
                level: MessageLevel::Warning
            }))
        );
        // A v2 message whose lengths overrun the package.
        assert!(Reply::parse(&one(&[0x00, 0x05, b'M', 9, b'h']), V2).is_err());
        let long = TextMessage {
            message: "x".repeat(256),
            source: String::new(),
            level: MessageLevel::Info,
        };
        assert!(matches!(
            Request::TextMessage(long).encode(V2, &mut Vec::new()),
            Err(CodecError::TooLong { max: 255, .. })
        ));
    }

    #[test]
    fn bad_sizes_are_malformed_and_stay_so() {
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        assert_eq!(
            d.decode(&[0x00, 0x02, b'V'], &mut out),
            Err(Malformed::SizeTooSmall { size: 2 })
        );
        assert_eq!(d.next_package(), Err(Malformed::SizeTooSmall { size: 2 }));

        let mut d = FrameDecoder::with_max_package_len(100);
        assert_eq!(
            d.decode(&[0x00, 0x65, b'U'], &mut out),
            Err(Malformed::SizeTooLarge {
                size: 101,
                max: 100
            })
        );
        assert!(out.is_empty());
        assert_eq!(
            Reply::parse(
                &RawPackage {
                    kind: b'R',
                    payload: vec![]
                },
                V2
            ),
            Err(Malformed::UnknownType { kind: b'R' })
        );
    }

    #[test]
    fn packages_split_byte_by_byte_come_out_whole() {
        let mut stream = enc_req(&Request::RequestProtocolVersion { version: 2 }, V1);
        stream.extend(enc_req(&Request::Start, V2));
        let mut d = FrameDecoder::new();
        let mut out = Vec::new();
        for b in &stream {
            d.decode(std::slice::from_ref(b), &mut out).unwrap();
        }
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].kind, b'S');
    }

    #[test]
    fn push_beyond_capacity_is_refused_without_taking_anything() {
        let mut d = FrameDecoder::with_max_package_len(10);
        d.push(&[0x00, 0x0A]).unwrap();
        assert!(matches!(
            d.push(&[0; 19]),
            Err(Malformed::BufferFull { buffered: 2, .. })
        ));
        assert_eq!(d.buffered(), 2);
        // `decode` slices big chunks itself, so a long valid stream always fits.
        let mut stream = Vec::new();
        for _ in 0..50 {
            stream.extend(enc_req(&Request::Start, V2));
        }
        let mut out = Vec::new();
        FrameDecoder::with_max_package_len(10)
            .decode(&stream, &mut out)
            .unwrap();
        assert_eq!(out.len(), 50);
    }

    fn arb_request() -> impl Strategy<Value = Request> {
        let name = "[a-z_]{1,12}";
        prop_oneof![
            any::<u16>().prop_map(|version| Request::RequestProtocolVersion { version }),
            Just(Request::GetUrcontrolVersion),
            Just(Request::Start),
            Just(Request::Pause),
            prop::collection::vec(name, 0..6).prop_map(|names| Request::SetupInputs { names }),
            (1.0..500.0f64, prop::collection::vec(name, 0..6)).prop_map(|(f, names)| {
                Request::SetupOutputs {
                    frequency_hz: Some(f),
                    names,
                }
            }),
            (any::<u8>(), prop::collection::vec(any::<u8>(), 0..80))
                .prop_map(|(recipe_id, payload)| Request::Data { recipe_id, payload }),
            ("[ -~]{0,40}", "[ -~]{0,10}", 0u8..4).prop_map(|(message, source, level)| {
                Request::TextMessage(TextMessage {
                    message,
                    source,
                    level: MessageLevel::from_u8(level),
                })
            }),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        /// No input makes the decoder or the parsers panic, in either direction or protocol.
        #[test]
        fn arbitrary_bytes_never_panic(
            bytes in prop::collection::vec(any::<u8>(), 0..600),
            chunk in 1usize..64,
        ) {
            let mut d = FrameDecoder::with_max_package_len(256);
            let mut out = Vec::new();
            for c in bytes.chunks(chunk) {
                if d.decode(c, &mut out).is_err() {
                    break;
                }
            }
            for raw in &out {
                for p in [V1, V2] {
                    let _ = Request::parse(raw, p);
                    if let Ok(Reply::Data { payload, .. }) = Reply::parse(raw, p) {
                        let r = Recipe::new(1, vec!["a".into(), "b".into()],
                            vec![ValueType::Vector6d, ValueType::Bool]).unwrap();
                        let _ = r.decode(&payload);
                    }
                }
            }
            prop_assert!(d.buffered() <= d.capacity());
        }

        /// A valid stream split at arbitrary points decodes to the same packages.
        #[test]
        fn split_streams_recover_every_package(
            requests in prop::collection::vec(arb_request(), 1..12),
            cuts in prop::collection::vec(any::<prop::sample::Index>(), 0..10),
        ) {
            let mut stream = Vec::new();
            for r in &requests {
                r.encode(V2, &mut stream).unwrap();
            }
            let mut points: Vec<usize> = cuts.iter().map(|i| i.index(stream.len() + 1)).collect();
            points.push(0);
            points.push(stream.len());
            points.sort_unstable();
            let mut d = FrameDecoder::new();
            let mut out = Vec::new();
            for w in points.windows(2) {
                d.decode(&stream[w[0]..w[1]], &mut out).unwrap();
            }
            prop_assert_eq!(d.buffered(), 0);
            let parsed: Vec<Request> = out.iter().map(|raw| Request::parse(raw, V2)).collect::<Result<_, _>>().unwrap();
            prop_assert_eq!(parsed, requests);
        }
    }
}
