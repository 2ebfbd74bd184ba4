//! The station as an OCPP 1.6J charge point, in the making (issue: the station in the
//! charging network). So far, the pure part every message rides on:
//!
//! * [`frame`] — OCPP-J's RPC framing: CALL, CALLRESULT and CALLERROR read and written,
//!   unique ids, and the rule of one outstanding CALL at a time with its timeout. Pure:
//!   text in, frames out, time as an argument.
//!
//! The messages (BootNotification, StatusNotification, the transaction's), the WebSocket
//! link to the central system and the mapping onto the station's sessions come next.

pub mod frame;
