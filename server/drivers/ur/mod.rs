//! The Universal Robots UR10 driver.
