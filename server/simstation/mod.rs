//! The simulator served over the real protocols: the devices the real drivers talk to in
//! tests and in `serve --sim`, on the same wire formats as the station's hardware.
//!
//! Each device is split like the drivers: a pure state machine of the device's behaviour on
//! its line (bytes from the host in, bytes to the host out; samples of [`crate::sim`] in,
//! messages out), under a thin async server that moves the bytes over a pty or loopback TCP.
//!
//! * [`rtde_server`] — the UR controller's RTDE interface (TCP 30004).
//! * [`ft150`] — the Robotiq FT-150 on its serial line (Modbus RTU, the binary stream, the
//!   jam signal), with fault knobs: silence, corrupt CRCs, left streaming, lost replies.
//! * [`ft_serve`] — the FT-150 served on a pseudo-terminal, and Robotiq's URCap (TCP
//!   63351/63350) on listeners the caller has bound.
//! * [`controller`] — the controller's software: programs, the control script's
//!   semantics, the dashboard's replies. Pure; the physics loop hands it the
//!   [`crate::sim::robot::Ur10`] and drains its [`controller::ControllerRequest`]s.
//! * [`primary_server`] — the primary/secondary interface (30001/30002): programs in,
//!   robot messages out, forwarded as requests.
//! * [`dashboard_server`] — the dashboard server (29999): lines in, replies out,
//!   forwarded as requests.
//! * [`evse`] — the EVSE (its pilot, contactor and meter, from [`crate::sim::evse`])
//!   and its Modbus TCP server (502) with the ESP32-EVSE register map.
//!
//! * [`timing`] — how punctual the station's own threads were (its physics ticks, its
//!   sensor line), for telling a slow service from a stalled station.
//!
//! Samples come from the physics loop through a `tokio::sync::watch` of
//! [`crate::sim::ft::FtSample`] published at 100 Hz.

pub mod controller;
pub mod dashboard_server;
pub mod evse;
pub mod ft150;
pub mod ft_serve;
pub mod primary_server;
pub mod rtde_server;
pub mod station;
pub mod timing;
