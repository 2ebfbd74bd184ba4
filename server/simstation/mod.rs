//! The simulator served over the real protocols: the station the drivers talk to in tests
//! and in `serve --sim`.
//!
//! * [`rtde_server`] — the UR controller's RTDE interface (TCP 30004).
//! * [`controller`] — the controller's software: programs, the control script's
//!   semantics, the dashboard's replies (pure; the physics loop hands it the arm).
//!
//! Still to come: the physics loop that feeds it, the primary/secondary and dashboard
//! interfaces, the FT-150 streams.

pub mod controller;
pub mod rtde_server;
