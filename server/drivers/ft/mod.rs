//! The Robotiq FT-150 force/torque sensor driver.
