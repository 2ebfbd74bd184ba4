//! The simulator served over the real protocols: the station the drivers talk to in tests
//! and in `serve --sim`.
//!
//! * [`rtde_server`] — the UR controller's RTDE interface (TCP 30004).
//! * [`controller`] — the controller's software: programs, the control script's
//!   semantics, the dashboard's replies. Pure; whoever owns the arm (the physics loop)
//!   hands it the [`crate::sim::robot::Ur10`] and drains its [`controller::ControllerRequest`]s.
//! * [`primary_server`] — the primary/secondary interface (30001/30002): programs in,
//!   robot messages out, forwarded as requests.
//! * [`dashboard_server`] — the dashboard server (29999): lines in, replies out,
//!   forwarded as requests.
//!
//! Still to come: the physics loop that owns the `World`, publishes the RTDE snapshots
//! and drains the controller requests; the FT-150 streams.

pub mod controller;
pub mod dashboard_server;
pub mod primary_server;
pub mod rtde_server;
