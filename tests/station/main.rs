//! The integration tests paced to the wall clock: the drivers against the simulated
//! devices over loopback, the simulated station, the supervisor, the API in-process and
//! over HTTP, `serve` as a process, the dashboard in headless Chromium, and third-party
//! clients (pymodbus, ur_rtde, the Python `ocpp` central system) against the simulated
//! station.
//!
//! A simulated station's physics runs in real time, and the machine may have only two
//! cores: a test that runs one (or a process that does) holds [`common::one_station`]
//! for its whole length, so two never compete. The CPU-bound tests are in `tests/core/`,
//! another binary, which Cargo runs before or after this one, never beside it.

mod common;

mod api;
mod api_e2e;
mod charging;
mod dashboard;
mod evse_driver;
mod ft_driver;
mod ocpp;
mod rtde;
mod serve_cli;
mod simstation;
mod simstation_interop;
mod supervisor;
mod ur_script;
