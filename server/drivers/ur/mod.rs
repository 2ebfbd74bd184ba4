//! The Universal Robots UR10 driver.
//!
//! * [`rtde`] — Real-Time Data Exchange: robot state in, input registers out.
//!
//! The control script, the primary interface and the dashboard server come next.

pub mod rtde;
