//! The station as an OCPP 1.6J charge point, in the making (issue: the station in the
//! charging network). So far, the pure parts every message rides on:
//!
//! * [`frame`] — OCPP-J's RPC framing: CALL, CALLRESULT and CALLERROR read and written,
//!   unique ids, and the rule of one outstanding CALL at a time with its timeout. Pure.
//! * [`messages`] — the 1.6J messages the station sends and answers, as serde types
//!   whose JSON is the official schemas'. Pure.
//! * [`status`] — the connector's status from the station's state. Pure.
//! * [`keys`] — the configuration keys the charge point honours. Pure.
//!
//! The charge point itself (the link to the central system, the outbox of transaction
//! messages, the mapping onto the station's sessions) comes next.

pub mod frame;
pub mod keys;
pub mod messages;
pub mod status;
