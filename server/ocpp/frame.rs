//! OCPP-J's framing (OCPP 1.6 JSON, section 4 "RPC framework"): every WebSocket text
//! message is a JSON array, one of
//!
//! * CALL `[2, "<UniqueId>", "<Action>", {<payload>}]` — a request;
//! * CALLRESULT `[3, "<UniqueId>", {<payload>}]` — its answer;
//! * CALLERROR `[4, "<UniqueId>", "<errorCode>", "<errorDescription>", {<errorDetails>}]`.
//!
//! The unique id is a string of at most 36 characters that the caller chooses and the
//! answer repeats. A side sends one CALL at a time and waits for its answer (or a
//! timeout) before the next ([`Outstanding`]). Pure: text in, frames out; time enters as
//! seconds.
//!
//! What cannot be read is a [`FrameError`] that names what was wrong and, when the
//! message was a CALL whose id could be read, the CALLERROR to answer it with
//! ([`FrameError::reply`]): the spec's `FormationViolation` for a malformed frame,
//! `ProtocolError` for a wrong message type.

use std::fmt;

use serde_json::{Value, json};
use thiserror::Error;

/// The longest unique id OCPP-J allows (characters).
pub const MAX_ID_CHARS: usize = 36;

/// A message's unique id: 1 to 36 characters.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct MessageId(String);

impl MessageId {
    /// An id, checked.
    ///
    /// # Errors
    /// Empty, or longer than [`MAX_ID_CHARS`].
    pub fn new(id: impl Into<String>) -> Result<Self, FrameError> {
        let id = id.into();
        let n = id.chars().count();
        if n == 0 || n > MAX_ID_CHARS {
            return Err(FrameError::new(
                FrameProblem::BadId(format!(
                    "the unique id must be 1 to {MAX_ID_CHARS} characters, got {n}"
                )),
                None,
            ));
        }
        Ok(Self(id))
    }

    /// The text.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for MessageId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// The CALLERROR codes of OCPP 1.6 (section 4.2.3), spelt as the spec spells them
/// (`OccurenceConstraintViolation` included).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// The action is not known.
    NotImplemented,
    /// The action is known but not supported.
    NotSupported,
    /// An internal error kept the receiver from answering.
    InternalError,
    /// The payload is incomplete.
    ProtocolError,
    /// A security issue kept the receiver from answering.
    SecurityError,
    /// The payload is syntactically wrong or not the action's structure.
    FormationViolation,
    /// A field holds a value its type does not allow.
    PropertyConstraintViolation,
    /// A field occurs a wrong number of times.
    OccurenceConstraintViolation,
    /// A field holds a value of the wrong type.
    TypeConstraintViolation,
    /// Any other error.
    GenericError,
}

impl ErrorCode {
    /// Every code.
    pub const ALL: [Self; 10] = [
        Self::NotImplemented,
        Self::NotSupported,
        Self::InternalError,
        Self::ProtocolError,
        Self::SecurityError,
        Self::FormationViolation,
        Self::PropertyConstraintViolation,
        Self::OccurenceConstraintViolation,
        Self::TypeConstraintViolation,
        Self::GenericError,
    ];

    /// As it is written in a CALLERROR.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::NotImplemented => "NotImplemented",
            Self::NotSupported => "NotSupported",
            Self::InternalError => "InternalError",
            Self::ProtocolError => "ProtocolError",
            Self::SecurityError => "SecurityError",
            Self::FormationViolation => "FormationViolation",
            Self::PropertyConstraintViolation => "PropertyConstraintViolation",
            Self::OccurenceConstraintViolation => "OccurenceConstraintViolation",
            Self::TypeConstraintViolation => "TypeConstraintViolation",
            Self::GenericError => "GenericError",
        }
    }

    /// The code a CALLERROR names; an unknown one reads as [`ErrorCode::GenericError`]
    /// (decision: a peer's newer code must not make its answer unreadable).
    #[must_use]
    pub fn parse(s: &str) -> Self {
        Self::ALL
            .into_iter()
            .find(|c| c.as_str() == s)
            .unwrap_or(Self::GenericError)
    }
}

/// One OCPP-J message.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// A request.
    Call {
        /// Its id.
        id: MessageId,
        /// `BootNotification`, `Heartbeat`, …
        action: String,
        /// The request's object.
        payload: Value,
    },
    /// A request's answer.
    CallResult {
        /// The request's id.
        id: MessageId,
        /// The answer's object.
        payload: Value,
    },
    /// A request refused.
    CallError {
        /// The request's id.
        id: MessageId,
        /// Why, as a code.
        code: ErrorCode,
        /// Why, for people.
        description: String,
        /// More, as an object (`{}` when there is nothing more).
        details: Value,
    },
}

/// What was wrong with a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameProblem {
    /// Not JSON.
    NotJson(String),
    /// Not an array of the right length with the right kinds of element.
    Shape(String),
    /// The message type is not 2, 3 or 4.
    MessageType(String),
    /// The unique id is not a string of 1 to 36 characters.
    BadId(String),
}

/// A message that cannot be read: what was wrong, and the id when it could be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("OCPP-J frame: {}", self.describe())]
pub struct FrameError {
    /// What was wrong.
    pub problem: FrameProblem,
    /// The CALL's id, when the message was a CALL whose id could be read.
    pub call_id: Option<MessageId>,
}

impl FrameError {
    fn new(problem: FrameProblem, call_id: Option<MessageId>) -> Self {
        Self { problem, call_id }
    }

    fn describe(&self) -> &str {
        match &self.problem {
            FrameProblem::NotJson(s)
            | FrameProblem::Shape(s)
            | FrameProblem::MessageType(s)
            | FrameProblem::BadId(s) => s,
        }
    }

    /// The CALLERROR to answer with, when the message was a CALL with a readable id
    /// (nothing can be answered otherwise: the spec has no reply without an id).
    #[must_use]
    pub fn reply(&self) -> Option<Frame> {
        let id = self.call_id.clone()?;
        let code = match self.problem {
            FrameProblem::MessageType(_) => ErrorCode::ProtocolError,
            _ => ErrorCode::FormationViolation,
        };
        Some(Frame::CallError {
            id,
            code,
            description: self.describe().to_owned(),
            details: json!({}),
        })
    }
}

impl Frame {
    /// The message's id.
    #[must_use]
    pub const fn id(&self) -> &MessageId {
        match self {
            Self::Call { id, .. } | Self::CallResult { id, .. } | Self::CallError { id, .. } => id,
        }
    }

    /// Reads one WebSocket text message.
    ///
    /// # Errors
    /// [`FrameError`]: not JSON, not a frame's shape, an unknown message type, a bad id.
    pub fn parse(text: &str) -> Result<Self, FrameError> {
        let value: Value = serde_json::from_str(text)
            .map_err(|e| FrameError::new(FrameProblem::NotJson(format!("not JSON: {e}")), None))?;
        let Value::Array(items) = value else {
            return Err(FrameError::new(
                FrameProblem::Shape("not a JSON array".to_owned()),
                None,
            ));
        };
        let shape = |what: String, id: Option<&MessageId>| {
            Err(FrameError::new(FrameProblem::Shape(what), id.cloned()))
        };
        let Some(kind) = items.first().and_then(Value::as_u64) else {
            return shape(
                "the first element is not a message type number".to_owned(),
                None,
            );
        };
        let id = match items.get(1) {
            Some(Value::String(s)) => MessageId::new(s.clone())?,
            _ => {
                return shape(
                    "the second element is not the unique id (a string)".to_owned(),
                    None,
                );
            }
        };
        let call_id = (kind == 2).then_some(&id);
        let object = |i: usize, what: &str| -> Result<Value, FrameError> {
            match items.get(i) {
                Some(v @ Value::Object(_)) => Ok(v.clone()),
                _ => Err(FrameError::new(
                    FrameProblem::Shape(format!("element {i} ({what}) is not a JSON object")),
                    call_id.cloned(),
                )),
            }
        };
        let string = |i: usize, what: &str| -> Result<String, FrameError> {
            match items.get(i) {
                Some(Value::String(s)) => Ok(s.clone()),
                _ => Err(FrameError::new(
                    FrameProblem::Shape(format!("element {i} ({what}) is not a string")),
                    call_id.cloned(),
                )),
            }
        };
        let length = |n: usize, name: &str| -> Result<(), FrameError> {
            if items.len() == n {
                Ok(())
            } else {
                Err(FrameError::new(
                    FrameProblem::Shape(format!(
                        "a {name} has {n} elements, this one {}",
                        items.len()
                    )),
                    call_id.cloned(),
                ))
            }
        };
        match kind {
            2 => {
                length(4, "CALL")?;
                Ok(Self::Call {
                    action: string(2, "the action")?,
                    payload: object(3, "the payload")?,
                    id,
                })
            }
            3 => {
                length(3, "CALLRESULT")?;
                Ok(Self::CallResult {
                    payload: object(2, "the payload")?,
                    id,
                })
            }
            4 => {
                length(5, "CALLERROR")?;
                Ok(Self::CallError {
                    code: ErrorCode::parse(&string(2, "the error code")?),
                    description: string(3, "the error description")?,
                    details: object(4, "the error details")?,
                    id,
                })
            }
            other => Err(FrameError::new(
                FrameProblem::MessageType(format!(
                    "message type {other} is none of 2 (CALL), 3 (CALLRESULT), 4 (CALLERROR)"
                )),
                None,
            )),
        }
    }

    /// The WebSocket text message.
    #[must_use]
    pub fn to_text(&self) -> String {
        let value = match self {
            Self::Call {
                id,
                action,
                payload,
            } => json!([2, id.as_str(), action, payload]),
            Self::CallResult { id, payload } => json!([3, id.as_str(), payload]),
            Self::CallError {
                id,
                code,
                description,
                details,
            } => json!([4, id.as_str(), code.as_str(), description, details]),
        };
        value.to_string()
    }
}

/// Unique ids for one side's CALLs: a prefix that differs between runs (so ids do not
/// repeat across a restart) and a counter.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IdSource {
    prefix: String,
    next: u64,
}

impl IdSource {
    /// Ids `PREFIX-1`, `PREFIX-2`, …; the prefix is cut to leave room for the counter.
    #[must_use]
    pub fn new(prefix: &str) -> Self {
        Self {
            prefix: prefix.chars().take(MAX_ID_CHARS - 21).collect(),
            next: 1,
        }
    }

    /// The next id.
    pub fn next_id(&mut self) -> MessageId {
        let id = format!("{}-{}", self.prefix, self.next);
        self.next += 1;
        // At most 15 + 1 + 20 characters: always valid.
        MessageId(id)
    }
}

/// The CALL a side has sent and not yet had answered: only one at a time.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pending {
    /// Its id.
    pub id: MessageId,
    /// Its action.
    pub action: String,
    /// When it was sent (s, the caller's clock).
    pub sent_at_s: u64,
}

/// What an incoming CALLRESULT or CALLERROR was.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// The answer to the pending CALL: its action, and the payload or the error.
    Answered {
        /// The CALL's action.
        action: String,
        /// The CALLRESULT's payload, or the CALLERROR's code and description.
        result: Result<Value, (ErrorCode, String)>,
    },
    /// An answer to no pending CALL (late, after a timeout, or never asked): ignored.
    Unexpected(MessageId),
}

/// One side's outstanding CALL (OCPP-J: "a Charge Point or Central System SHOULD NOT send
/// a CALL message to the other party unless all the CALL messages it sent before have
/// been responded to or have timed out").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Outstanding {
    pending: Option<Pending>,
    timeout_s: u64,
}

/// A CALL was offered while another waits for its answer.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("a {action} CALL ({id}) waits for its answer: one CALL at a time")]
pub struct Busy {
    /// The waiting CALL's action.
    pub action: String,
    /// Its id.
    pub id: MessageId,
}

impl Outstanding {
    /// Nothing outstanding; an answer is awaited `timeout_s` at most.
    #[must_use]
    pub const fn new(timeout_s: u64) -> Self {
        Self {
            pending: None,
            timeout_s,
        }
    }

    /// The CALL waiting for its answer.
    #[must_use]
    pub const fn pending(&self) -> Option<&Pending> {
        self.pending.as_ref()
    }

    /// Records a CALL sent at `now_s`.
    ///
    /// # Errors
    /// [`Busy`] while another is pending (nothing is recorded).
    pub fn sent(&mut self, id: MessageId, action: &str, now_s: u64) -> Result<(), Busy> {
        if let Some(p) = &self.pending {
            return Err(Busy {
                action: p.action.clone(),
                id: p.id.clone(),
            });
        }
        self.pending = Some(Pending {
            id,
            action: action.to_owned(),
            sent_at_s: now_s,
        });
        Ok(())
    }

    /// An incoming CALLRESULT or CALLERROR (a CALL is not an answer: `None`).
    pub fn answer(&mut self, frame: &Frame) -> Option<Answer> {
        let result = match frame {
            Frame::Call { .. } => return None,
            Frame::CallResult { payload, .. } => Ok(payload.clone()),
            Frame::CallError {
                code, description, ..
            } => Err((*code, description.clone())),
        };
        match self.pending.take() {
            Some(p) if &p.id == frame.id() => Some(Answer::Answered {
                action: p.action,
                result,
            }),
            other => {
                self.pending = other;
                Some(Answer::Unexpected(frame.id().clone()))
            }
        }
    }

    /// The pending CALL, if its answer is overdue at `now_s`: it is given up (a late
    /// answer is then [`Answer::Unexpected`]).
    pub fn expire(&mut self, now_s: u64) -> Option<Pending> {
        let overdue = self
            .pending
            .as_ref()
            .is_some_and(|p| now_s.saturating_sub(p.sent_at_s) >= self.timeout_s);
        if overdue { self.pending.take() } else { None }
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn id(s: &str) -> MessageId {
        MessageId::new(s).unwrap()
    }

    #[test]
    fn the_three_frames_read_as_the_spec_writes_them() {
        let call = Frame::parse(r#"[2, "19223201", "BootNotification", {"chargePointVendor": "VendorX", "chargePointModel": "SingleSocketCharger"}]"#).unwrap();
        assert_eq!(
            call,
            Frame::Call {
                id: id("19223201"),
                action: "BootNotification".to_owned(),
                payload: json!({"chargePointVendor": "VendorX", "chargePointModel": "SingleSocketCharger"}),
            }
        );
        let result = Frame::parse(r#"[3, "19223201", {"status": "Accepted", "currentTime": "2013-02-01T20:53:32.486Z", "interval": 300}]"#).unwrap();
        assert!(matches!(&result, Frame::CallResult { payload, .. } if payload["interval"] == 300));
        let error = Frame::parse(
            r#"[4, "162376037", "NotSupported", "SetDisplayMessageRequest not implemented", {}]"#,
        )
        .unwrap();
        assert_eq!(
            error,
            Frame::CallError {
                id: id("162376037"),
                code: ErrorCode::NotSupported,
                description: "SetDisplayMessageRequest not implemented".to_owned(),
                details: json!({}),
            }
        );
        // A code of a newer spec reads as GenericError; every known one reads back.
        assert!(matches!(
            Frame::parse(r#"[4, "1", "RpcFrameworkError", "x", {}]"#).unwrap(),
            Frame::CallError {
                code: ErrorCode::GenericError,
                ..
            }
        ));
        for code in ErrorCode::ALL {
            assert_eq!(ErrorCode::parse(code.as_str()), code);
        }
    }

    #[test]
    fn a_bad_message_names_what_is_wrong_and_a_bad_call_gets_its_callerror() {
        let cases: [(&str, &str, Option<ErrorCode>); 11] = [
            ("{", "not JSON", None),
            (r#"{"a": 1}"#, "not a JSON array", None),
            (
                r#"["2", "1", "Heartbeat", {}]"#,
                "message type number",
                None,
            ),
            (r#"[2, 1, "Heartbeat", {}]"#, "unique id", None),
            (
                r#"[2, "", "Heartbeat", {}]"#,
                "1 to 36 characters, got 0",
                None,
            ),
            (
                r#"[2, "0123456789012345678901234567890123456", "Heartbeat", {}]"#,
                "got 37",
                None,
            ),
            (
                r#"[2, "7", "Heartbeat"]"#,
                "a CALL has 4 elements, this one 3",
                Some(ErrorCode::FormationViolation),
            ),
            (
                r#"[2, "7", "Heartbeat", []]"#,
                "element 3 (the payload) is not a JSON object",
                Some(ErrorCode::FormationViolation),
            ),
            (
                r#"[2, "7", 5, {}]"#,
                "element 2 (the action) is not a string",
                Some(ErrorCode::FormationViolation),
            ),
            (
                r#"[3, "7", {}, {}]"#,
                "a CALLRESULT has 3 elements, this one 4",
                None,
            ),
            (r#"[5, "7", {}]"#, "message type 5 is none of", None),
        ];
        for (text, says, reply) in cases {
            let e = Frame::parse(text).unwrap_err();
            assert!(e.to_string().contains(says), "{text}: {e}");
            match (e.reply(), reply) {
                (
                    Some(Frame::CallError {
                        id,
                        code,
                        description,
                        ..
                    }),
                    Some(expected),
                ) => {
                    assert_eq!((id.as_str(), code), ("7", expected), "{text}");
                    assert!(description.contains(says), "{text}: {description}");
                }
                (None, None) => {}
                (got, expected) => panic!("{text}: reply {got:?}, expected {expected:?}"),
            }
        }
    }

    #[test]
    fn one_call_at_a_time_answers_match_by_id_and_a_late_answer_is_unexpected() {
        let mut ids = IdSource::new("boot-a1b2c3");
        let mut out = Outstanding::new(30);
        let first = ids.next_id();
        out.sent(first.clone(), "BootNotification", 100).unwrap();
        // A second CALL waits.
        let second = ids.next_id();
        assert_ne!(first, second);
        let busy = out.sent(second.clone(), "Heartbeat", 101).unwrap_err();
        assert_eq!(busy.action, "BootNotification");
        // An answer to another id is not this CALL's.
        let stray = Frame::CallResult {
            id: id("other"),
            payload: json!({}),
        };
        assert_eq!(out.answer(&stray), Some(Answer::Unexpected(id("other"))));
        assert!(out.pending().is_some());
        // The right id answers it, and frees the line.
        let ok = Frame::CallResult {
            id: first.clone(),
            payload: json!({"status": "Accepted"}),
        };
        assert_eq!(
            out.answer(&ok),
            Some(Answer::Answered {
                action: "BootNotification".to_owned(),
                result: Ok(json!({"status": "Accepted"})),
            })
        );
        // A CALL is never an answer.
        let call = Frame::Call {
            id: id("9"),
            action: "Reset".to_owned(),
            payload: json!({}),
        };
        assert_eq!(out.answer(&call), None);
        // Timeouts: not before the bound, then given up; its late answer is unexpected.
        out.sent(second.clone(), "Heartbeat", 200).unwrap();
        assert_eq!(out.expire(229), None);
        assert_eq!(
            out.expire(230).map(|p| p.action),
            Some("Heartbeat".to_owned())
        );
        let late = Frame::CallError {
            id: second.clone(),
            code: ErrorCode::InternalError,
            description: "late".to_owned(),
            details: json!({}),
        };
        assert_eq!(out.answer(&late), Some(Answer::Unexpected(second)));
        assert!(out.sent(ids.next_id(), "Heartbeat", 231).is_ok());
    }

    #[test]
    fn ids_fit_the_limit_however_long_the_prefix() {
        let mut ids = IdSource::new(&"x".repeat(100));
        let mut last = ids.next_id();
        for _ in 0..1000 {
            last = ids.next_id();
        }
        assert!(last.as_str().chars().count() <= MAX_ID_CHARS, "{last}");
        assert!(MessageId::new(last.as_str()).is_ok());
    }

    fn text() -> impl Strategy<Value = String> {
        "[a-zA-Z0-9 \"\\\\é_-]{0,20}"
    }

    proptest! {
        #[test]
        fn every_frame_written_reads_back(
            kind in 0..3_u8,
            raw_id in "[a-zA-Z0-9-]{1,36}",
            action in text(),
            key in "[a-z]{1,8}",
            value in text(),
            code in 0..ErrorCode::ALL.len(),
        ) {
            let id = MessageId::new(raw_id).unwrap();
            let payload = json!({ key: value });
            let frame = match kind {
                0 => Frame::Call { id, action, payload },
                1 => Frame::CallResult { id, payload },
                _ => Frame::CallError { id, code: ErrorCode::ALL[code], description: action, details: payload },
            };
            prop_assert_eq!(Frame::parse(&frame.to_text()).unwrap(), frame);
        }
    }
}
