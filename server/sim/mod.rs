//! Physics of the UR10, the charger, the Type 2 socket and the FT-150 — pure and
//! deterministic: no I/O, no async, no wall clock; randomness from a seeded RNG, so the
//! same seed gives a bit-identical run.
//!
//! * [`robot`] — the UR10 (CB3) / UR10e: kinematics, `speedl`, protective stop.
//! * [`ft`] — the FT-150: 100 Hz samples with bias, drift, noise, quantisation, saturation;
//!   host-side zeroing.
//! * [`socket`] — Type 2 inlet and plug geometry (with the sources of each dimension) and
//!   the contact query between them.
//! * [`model`] — the uncertain physical parameters (frictions, clearances, grips, the
//!   latch, the arm's compliance): a value each, its plausible range and its source, read
//!   from and written to a TOML model file.
//! * [`world`] — the bodies, the arm's compliance, penalty contact with bristle friction,
//!   and the integrator that ties them together.
//! * [`evse`] — the charging as the EVSE sees it: the control and proximity pilots of
//!   IEC 61851-1, the car's battery and on-board charger, the meter.

pub mod evse;
pub mod ft;
pub mod model;
pub mod robot;
pub mod socket;
pub mod world;
