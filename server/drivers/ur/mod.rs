//! The Universal Robots UR10 driver.
//!
//! * [`rtde`] — Real-Time Data Exchange: robot state in, input registers out.
//! * [`script`] — the control script that executes the registers' commands.
//! * [`primary`] — uploading it over the primary/secondary interface.
//! * [`dashboard`] — the dashboard server client (power, brakes, modes, recovery).

pub mod dashboard;
pub mod link;
pub mod primary;
pub mod rtde;
pub mod script;
