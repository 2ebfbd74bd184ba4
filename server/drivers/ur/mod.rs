//! The Universal Robots UR10 driver.
//!
//! * [`rtde`] — Real-Time Data Exchange: robot state in, input registers out.
//! * [`script`] — the control script that executes the registers' commands.

pub mod rtde;
pub mod script;
