//! Drivers for the station's devices, each on the device's own wire protocol: a pure
//! codec (bytes ⇄ messages, no I/O) under a thin actor that owns the connection and is
//! reached through a typed, cheaply cloned handle.
//!
//! * [`ft`] — the Robotiq FT-150: its serial stream (Modbus RTU) and the URCap TCP stream.
//! * [`ur`] — the UR10: RTDE, the control script, the dashboard server.
//! * [`evse`] — the AC charge controller over Modbus TCP (so far its register map).

//! * [`link`] — what every driver's connection shares: TCP connect and write with a bound,
//!   and one [`link::LinkError`] for whatever is the link's fault, on any device.

pub mod evse;
pub mod ft;
pub mod link;
pub mod ur;
