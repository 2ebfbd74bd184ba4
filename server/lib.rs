//! TeslaCharge: a station service that plugs a Type 2 charger into an electric car with
//! a UR10 arm and a Robotiq FT-150 force/torque sensor, using impedance controllers
//! tuned from human haptic data (Alyounes, Altamirano Cabrera, Tsetserukou).
//!
//! # Map of the modules
//!
//! `docs/architecture.md` describes the layout, the tasks and the data flow in full.
//! Dependencies point one way only ("Dependency direction", below). The pure modules
//! never import tokio, axum, sqlx or a driver, and never read the clock: time comes in as
//! an argument (`dt`), so a test can step them one tick at a time.
//!
//! | module | owns | pure |
//! |---|---|---|
//! | [`frames`] | frame-tagged poses, wrenches and twists; the one wrench transform; the paper's angles θx, θy of a charger in a socket frame | yes |
//! | [`devices`] | the devices' shared vocabulary: a UR controller's generation, its robot and safety modes (RTDE's values), the arm's kinematics (`devices::kinematics`), how a simulated FT-150 is served and its serial frame time, the sensor's mounting on the flange and the charger's on the sensor | yes |
//! | [`bay`] | the charging bay: the simulated bay's socket estimate, the pre-insertion pose, a simulated car's `Scenario` and the true socket it implies, the simulated car (`CarProfile`, `ParkedCar`) | yes |
//! | [`stats`] | small statistics (median, percentiles, a phase's steady part and plateau, correlation), one definition for the calibration, the evaluation and the station | yes |
//! | [`control`] | the paper's impedance laws: parameter types, the exact discrete integrator, the plug-in/plug-out controller with its limits and phase termination | yes |
//! | [`calibration`] | human recordings → Table I statistics → impedance parameters | yes (takes text; the CLI reads the files) |
//! | [`sim`] | UR10 + FT-150 + Type 2 socket physics, seeded and deterministic; `sim::model`, the uncertain parameters with their ranges and sources; `sim::evse`, the EVSE's control and proximity pilots (IEC 61851-1), the car's battery and the meter | yes |
//! | [`evaluation`] | the control core closed around [`sim`]: one simulated charge (`sim run`), batches (`sim batch`), the identification against the paper (`sim identify`) | yes |
//! | [`drivers`] | the devices' wire protocols, each a pure codec under a thin I/O layer: `drivers::ur::rtde` (an actor owns the RTDE socket and hands out a cloneable handle), `drivers::ur::script` (the URScript control script, rendered from the register layout), `drivers::ur::primary` (uploading it), `drivers::ur::dashboard` (dashboard client), `drivers::ft` (the FT-150's serial stream and the URCap's TCP stream, one handle type), `drivers::evse` (the EVSE over Modbus TCP: the ESP32-EVSE register map, an actor polling it behind `EvseHandle`); `drivers::link` (one `LinkError` for every connection's failures) | codecs and script yes, I/O no |
//! | [`ocpp`] | the station as an OCPP 1.6J charge point: `ocpp::frame` (OCPP-J's RPC framing: CALL, CALLRESULT, CALLERROR, unique ids, one outstanding CALL and its timeout), `ocpp::messages` (the 1.6J messages as serde types), `ocpp::status` (the connector's status from the station's), `ocpp::keys` (the configuration keys), `ocpp::chargepoint` (one task per station with a network: the WebSocket link, the boot, the outbox of transaction messages stored before they are sent, the central system's requests as the station's orders) | frame, messages, status and keys yes; the charge point no |
//! | [`supervisor`] | the only owner of the robot, sensor and EVSE handles: one task per station runs sessions through their states (`supervisor::run`), each motion a control loop at the robot's rate over the real drivers (`supervisor::plug`), the charge through the EVSE with nothing unplugged under load (`supervisor::run::charging`); the API holds a `StationHandle` (orders, controls, status, live stream) | no (tokio) |
//! | [`config`] | the service's configuration: TOML file, `TESLACHARGE_` environment overrides and `serve` flags, parsed into the supervisor's `StationConfig`s, the API's settings and the telemetry writer's before anything starts | yes (takes text and a map of variables; `load` reads the one file) |
//! | [`store`] | the SQLite file (sqlx, WAL): sessions with the state machine's table and their event history (the control pilot's changes while charging among them), a charge's EVSE polls, station locks, API keys (hashed), parameter sets (as `control` configs), and the batching telemetry writer that the control loop feeds with `try_send` | no (sqlx) |
//! | [`api`] | the HTTP and WebSocket surface (axum): validates requests, stores sessions and hands them to a station's supervisor through its handle (a queue place first), serves history and telemetry from the store, fans each station's live broadcast out to WebSocket clients (`api::fanout`: serialised and thinned once per rate, filtered per key); auth by API key, errors as `application/problem+json`, OpenAPI 3.1 from the code, `/healthz`, `/readyz`, `/metrics`; and the operator's dashboard at `/` (`api::dashboard`: `web/dist`, embedded by `build.rs`) | no (axum) |
//! | [`threads`] | thread priorities: each station's control thread and the simulated controller's physics and RTDE threads `SCHED_FIFO` where the process may, the API's runtime threads at nice 10 | no (OS threads) |
//! | [`service`] | the service assembled: restart recovery, the first operator key, the telemetry writer, the stations' supervisor and the API, started and shut down in one order for `serve`, the tests and the benches; `simstation` adapted to the supervisor's simulator interface | no |
//! | [`simstation`] | the simulator served over the real protocols: the physics loop that owns the `World` (`simstation::station`), the controller's software and the script's semantics (`simstation::controller`), RTDE, primary/secondary and dashboard servers, the FT-150 on a pty and as Robotiq's URCap on TCP, the EVSE on Modbus TCP (`simstation::evse`) | sessions, devices and controller yes; servers no |
//!
//! # Dependency direction
//!
//! Each module may name, through `crate::`, only the modules after its arrow; nothing
//! names `api` or `service`, the top. `tests/core/architecture.rs` reads this block and
//! fails on any other edge, so the map stays true.
//!
//! ```text
//! frames      -> (nothing)
//! stats       -> (nothing)
//! threads     -> (nothing)
//! devices     -> frames
//! bay         -> frames
//! control     -> frames
//! calibration -> control, stats, frames
//! sim         -> bay, devices, frames
//! evaluation  -> bay, control, devices, sim, stats, frames
//! drivers     -> devices, frames
//! ocpp        -> bay, devices, store, supervisor
//! simstation  -> bay, devices, drivers, sim, threads, frames
//! store       -> control, devices, frames
//! supervisor  -> bay, control, devices, drivers, stats, store, threads, frames
//! config      -> devices, drivers, sim, store, supervisor
//! api         -> bay, calibration, config, control, devices, frames, store, supervisor
//! service     -> api, bay, devices, drivers, frames, ocpp, sim, simstation, store, supervisor
//! ```
//!
//! A simulated station reaches the supervisor as a real one does, behind an interface
//! (`supervisor::simulated`): the service adapts `simstation` to it, so the supervisor
//! names no simulator.
//!
//! # Tasks and channels
//!
//! * **Drivers**: one task per connection owns its socket — the RTDE actor (robot state
//!   out on a `watch`, commands in on an `mpsc` with `oneshot` replies, a keepalive that
//!   feeds the script's watchdog) and the FT actor (readings on a `watch`, zeroing on an
//!   `mpsc`). The dashboard client and the script uploader are plain request/reply
//!   clients with one owner.
//! * **Supervisor**: one task per station, on a thread and runtime of its own, holds its RTDE and FT handles — the only code
//!   that commands the arm. Orders (new sessions) reach it on a bounded `mpsc` (a place is
//!   reserved before the session is stored), controls (stop, e-stop, acknowledge,
//!   shutdown) on their own `mpsc` that it reads while a session runs; it publishes its
//!   status on a `watch` and every control cycle and state change on a `broadcast` (a
//!   slow WebSocket client lags and skips ahead, the loop never waits). Each motion's
//!   loop is clocked by the RTDE state `watch` and hands telemetry to the store's writer
//!   with `try_send`.
//! * **API**: one task per HTTP connection (axum). Handlers hold the `StationHandle`s:
//!   orders go through the station's bounded queue (`try_reserve`, never waiting),
//!   stop/e-stop/ack through its control channel with a `oneshot` reply. One hub task
//!   per station takes the station's `broadcast`, serialises each message once and
//!   thins it once per requested rate onto that rate's own `broadcast`; each live
//!   WebSocket client has its own task and receiver there, so a slow client lags (and is
//!   told how far) without touching the loop, and one that stops reading is dropped by
//!   the heartbeat.
//! * **Simulated station**: one physics thread owns the `World` (and so the simulated arm)
//!   and the controller software; the primary and dashboard servers forward requests to
//!   it on an `mpsc`, and it publishes RTDE snapshots and FT samples on `watch` channels
//!   that the RTDE, FT-150 pty and URCap servers read.
//!
//! The binary (`server/main.rs`, `server/cli/`) parses arguments, reads and writes files,
//! and maps errors to exit codes; it holds no logic of its own.
//!
//! The dashboard itself is TypeScript in `web/` (outside this crate): `web/src` is
//! built by Vite into `web/dist`, which is committed and embedded in the binary.

pub mod api;
pub mod bay;
pub mod calibration;
pub mod config;
pub mod control;
pub mod devices;
pub mod drivers;
pub mod evaluation;
pub mod frames;
pub mod ocpp;
pub mod service;
pub mod sim;
pub mod simstation;
pub mod stats;
pub mod store;
pub mod supervisor;
pub mod threads;
