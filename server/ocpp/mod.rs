//! The station as an OCPP 1.6J charge point in its charging network: the pure parts
//! every message rides on, and the task that holds the link.
//!
//! * [`frame`] — OCPP-J's RPC framing: CALL, CALLRESULT and CALLERROR read and written,
//!   unique ids, and the rule of one outstanding CALL at a time with its timeout. Pure.
//! * [`messages`] — the 1.6J messages the station sends and answers, as serde types
//!   whose JSON is the official schemas'. Pure.
//! * [`status`] — the connector's status from the station's state. Pure.
//! * [`keys`] — the configuration keys the charge point honours. Pure.
//! * [`chargepoint`] — the charge point itself: one task per station with a network,
//!   the WebSocket link, the outbox of transaction messages (stored in SQLite before
//!   they are sent), the station's events turned into OCPP and the central system's
//!   requests turned into the station's orders. Not pure (tokio, the store).

pub mod chargepoint;
pub mod frame;
pub mod keys;
pub mod messages;
pub mod status;

pub use chargepoint::{BootInfo, ChargePointHandle, spawn};
