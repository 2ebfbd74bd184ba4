//! The simulator served over the real protocols: the station the drivers talk to in tests
//! and in `serve --sim`.
//!
//! * [`rtde_server`] — the UR controller's RTDE interface (TCP 30004).
//!
//! Still to come: the physics loop that feeds it, the primary/secondary and dashboard
//! interfaces, the FT-150 streams.

pub mod rtde_server;
