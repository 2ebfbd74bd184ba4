//! The station's supervisor: it alone holds the robot and sensor handles and moves the
//! arm.
//!
//! * [`plug`] — one plug-in or plug-out phase: the control loop at the robot's rate over
//!   the real drivers, with the control core in the loop.
//!
//! Still to come (the service issue): one task per station with the session state
//! machine, the safety monitor and the telemetry channel.

pub mod plug;
