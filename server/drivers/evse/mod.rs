//! The station's EVSE (the AC charge controller that owns the control pilot, the
//! contactor and the meter), over Modbus TCP.
//!
//! # The protocol
//!
//! The register map is that of the open ESP32-EVSE AC charge controller (Miroslav
//! Dzúrik's `esp32-evse`; its project wiki, page "Modbus", documents the table, and its
//! firmware's `components/modbus/src/modbus.c` serves it): a Modbus TCP server on port
//! 502, unit 1, holding registers read with function 03 and written with 06/16. It was
//! chosen because the map is public and complete for what the station needs — the CP
//! state with the PWM's on/off, enabling, the current set-point, the meter's energy,
//! power, and per-phase voltages and currents — and because its firmware is there to read
//! where the table is terse. `docs/protocols/evse.md` restates what this project relies on.
//!
//! * [`registers`] — the register layout and its decoding and encoding: pure.
//! * [`client`] — the connection: an actor on `tokio-modbus` polls both blocks ten times
//!   a second and writes the station's orders between polls, behind an [`EvseHandle`].

pub mod client;
pub mod registers;

pub use client::{EvseConfig, EvseError, EvseHandle, EvsePoll, connect};
