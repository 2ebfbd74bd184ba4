//! What the API sends and receives, as its own types: the OpenAPI schemas are derived
//! from these (utoipa), and the store's and supervisor's types stay free of HTTP
//! concerns. Each converts from the inner type it shows.
//!
//! JSON is SI with unit-suffixed names (`position_m`, `rpy_rad`, `force_n`); degrees and
//! millimetres appear only where the name says so (a scenario is given like the
//! `sim run` flags). Times are both an RFC 3339 string (`created_at`) and Unix
//! milliseconds (`created_at_ms`).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::calibration::{AxisReport, ParamsReport};
use crate::control::PlugParams;
use crate::store::{ParameterSet, Provenance, SessionEvent, SessionRow, SessionState};
use crate::supervisor::station::{
    CurrentSession, EstopOutcome, EvseHealth, FtHealth, RobotHealth, StationLimits, StopOutcome,
};
use crate::supervisor::{StationHandle, StationStatus};

pub use crate::store::rfc3339;

/// A pose in the robot's base frame: the origin (m) and roll, pitch, yaw (rad).
///
/// The rotation is `R = Rz(yaw)·Ry(pitch)·Rx(roll)`: roll about the base's x axis,
/// then pitch about its y axis, then yaw about its z axis, all about the fixed base axes
/// (nalgebra's `UnitQuaternion::from_euler_angles(roll, pitch, yaw)`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PoseDto {
    /// The socket frame's origin (the socket mouth's centre) in the base frame (m, each
    /// within ±5).
    #[schema(schema_with = super::bounds::position_m)]
    pub position_m: [f64; 3],
    /// Roll, pitch, yaw (rad, each within ±2π), fixed axes x, y, z.
    #[schema(schema_with = super::bounds::rpy_rad)]
    pub rpy_rad: [f64; 3],
}

/// The simulated car (simulated stations only): the socket's true errors against the
/// estimate, as the `sim run` flags, and the car behind it. Every field is optional.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ScenarioIn {
    /// θx of the charger against the true socket (deg, |·| ≤ 15; default 4).
    #[schema(minimum = -15.0, maximum = 15.0)]
    pub angle_x_deg: Option<f64>,
    /// θy (deg, |·| ≤ 15; default 4).
    #[schema(minimum = -15.0, maximum = 15.0)]
    pub angle_y_deg: Option<f64>,
    /// Yaw about the socket axis (deg, |·| ≤ 15; default 0).
    #[schema(minimum = -15.0, maximum = 15.0)]
    pub yaw_deg: Option<f64>,
    /// Lateral error of the estimate, x and y (mm, each |·| ≤ 10; default [0, 0]).
    #[schema(schema_with = super::bounds::offset_mm)]
    pub offset_mm: Option<[f64; 2]>,
    /// Seed of the simulated sensor's noise (0 to 2⁵³ − 1; default 1).
    #[schema(schema_with = super::bounds::seed)]
    pub seed: Option<u64>,
    /// The car: a profile's name (`compact`, `city`, `large`, `demo`; at 50 %) or its
    /// numbers (default: `demo`, a 10 Wh pack at 50 %, which charges full in seconds).
    pub car: Option<CarIn>,
}

/// A simulated car: a documented profile by name, or its numbers.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum CarIn {
    /// `compact` (40 kWh, 11 kW, 3 phases), `city` (22 kWh, 3.7 kW, 1 phase), `large`
    /// (77 kWh, 11 kW, 3 phases) or `demo` (10 Wh, 11 kW, 3 phases), at 50 %.
    Profile(String),
    /// Its numbers; those left out are the profile's (`demo` unless named).
    Spec(CarSpecIn),
}

// By hand, as the derive cannot put the profiles' names on the string variant.
impl utoipa::PartialSchema for CarIn {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::OneOfBuilder;
        OneOfBuilder::new()
            .item(super::bounds::car_profile())
            .item(utoipa::openapi::Ref::from_schema_name(CarSpecIn::name()))
            .description(Some(
                "A profile's name, or its numbers (those left out are the profile's, `demo` \
                 unless named).",
            ))
            .into()
    }
}

impl ToSchema for CarIn {
    fn schemas(
        schemas: &mut Vec<(
            String,
            utoipa::openapi::RefOr<utoipa::openapi::schema::Schema>,
        )>,
    ) {
        use utoipa::PartialSchema as _;
        schemas.push((CarSpecIn::name().into_owned(), CarSpecIn::schema()));
        <CarSpecIn as ToSchema>::schemas(schemas);
    }
}

/// A simulated car's numbers.
#[derive(Debug, Clone, PartialEq, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CarSpecIn {
    /// The profile the other fields change (default `demo`).
    #[schema(schema_with = super::bounds::car_profile_or_null)]
    pub profile: Option<String>,
    /// Usable battery (kWh, (0, 250]).
    #[schema(exclusive_minimum = 0.0, maximum = 250.0)]
    pub battery_kwh: Option<f64>,
    /// State of charge on arrival (%, [0, 100]; default 50).
    #[schema(minimum = 0.0, maximum = 100.0)]
    pub soc_pct: Option<f64>,
    /// The on-board charger's most power (kW, [1, 43]).
    #[schema(minimum = 1.0, maximum = 43.0)]
    pub max_power_kw: Option<f64>,
    /// 1 or 3.
    #[schema(schema_with = super::bounds::phases)]
    pub phases: Option<u8>,
}

/// The simulated car as stored and shown.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CarOut {
    /// Usable battery (kWh).
    pub battery_kwh: f64,
    /// State of charge on arrival (%).
    pub soc_pct: f64,
    /// The on-board charger's most power (kW).
    pub max_power_kw: f64,
    /// 1 or 3.
    pub phases: u8,
    /// Above this state of charge (%) its charger tapers to a tenth at 100 %.
    pub taper_from_soc_pct: f64,
}

/// Where a session's charge ends (`target` of `POST /api/v1/sessions`): exactly one of
/// the two. Without a target, a session charges until the car is full (it stops asking)
/// or the station's `max_charge_s`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TargetIn {
    /// Energy into the car as the EVSE's meter counts it (Wh, (0, 200000]).
    #[schema(exclusive_minimum = 0.0, maximum = 200_000.0)]
    pub energy_wh: Option<f64>,
    /// The car's state of charge (%, (0, 100]): simulated stations only (the control
    /// pilot carries no state of charge).
    #[schema(exclusive_minimum = 0.0, maximum = 100.0)]
    pub soc_pct: Option<f64>,
}

/// The scenario as stored and shown: every field filled in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ScenarioOut {
    /// θx (deg).
    pub angle_x_deg: f64,
    /// θy (deg).
    pub angle_y_deg: f64,
    /// Yaw (deg).
    pub yaw_deg: f64,
    /// Lateral error x, y (mm).
    #[schema(min_items = 2, max_items = 2)]
    pub offset_mm: [f64; 2],
    /// Noise seed.
    #[schema(minimum = 0, maximum = 9_007_199_254_740_991_u64)]
    pub seed: u64,
    /// The car.
    pub car: CarOut,
}

/// `POST /api/v1/sessions`.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// The station (see `GET /api/v1/stations`).
    #[schema(example = "sim-1")]
    pub station_id: String,
    /// The car, as the app names it (1 to 100 characters).
    #[schema(schema_with = super::bounds::vehicle_id, example = "WVW-ZZZ-1234")]
    pub vehicle_id: String,
    /// The camera's estimate of the socket in the robot's base frame. A simulated
    /// station shows the pose its bay expects as `bay.socket_pose`.
    pub socket_pose: PoseDto,
    /// Simulated stations only (422 otherwise).
    #[serde(default)]
    pub scenario: Option<ScenarioIn>,
    /// Where charging ends; left out: when the car is full or at the station's
    /// `max_charge_s`.
    #[serde(default)]
    pub target: Option<TargetIn>,
    /// Who charges, for the station's charging network (an OCPP id tag: 1 to 20
    /// characters); left out: the station's default tag. A station without a network
    /// stores it and asks no one.
    #[serde(default)]
    #[schema(schema_with = super::bounds::id_tag, example = "APP-USER-42")]
    pub id_tag: Option<String>,
}

/// One entry of a session's state history.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct SessionEventDto {
    /// 0 for the creation, then one per transition.
    pub seq: i64,
    /// When (RFC 3339).
    pub at: String,
    /// When (Unix ms).
    pub at_ms: i64,
    /// The state left (`null` for the creation).
    pub from: Option<SessionState>,
    /// The state entered.
    pub to: SessionState,
    /// Why, when there is more to say.
    pub detail: Option<String>,
    /// While charging (`from` and `to` both `charging`): the control pilot's new state,
    /// `A` … `F` (IEC 61851-1). Absent on a state transition.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cp_state: Option<String>,
}

impl From<&SessionEvent> for SessionEventDto {
    fn from(e: &SessionEvent) -> Self {
        Self {
            seq: e.seq,
            at: rfc3339(e.at_ms),
            at_ms: e.at_ms,
            from: e.from_state,
            to: e.to_state,
            detail: e.detail.clone(),
            cp_state: e.cp_state.clone(),
        }
    }
}

/// Why a session did not complete.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct FailureDto {
    /// Machine-readable (`force_limit`, `ft_stale`, `stopped`, `service_restarted`, …).
    pub reason: String,
    /// A sentence for people.
    pub detail: String,
}

/// Where to go from a session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct SessionLinks {
    /// This session.
    #[serde(rename = "self")]
    pub self_: String,
    /// Its telemetry (`?format=csv|json`).
    pub telemetry: String,
    /// Its charge over time (the EVSE's polls).
    pub charging: String,
    /// `POST` here to stop it.
    pub stop: String,
    /// Its station's live stream (WebSocket).
    pub live: String,
}

/// A charge session.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Session {
    /// 32 lowercase hex digits.
    #[schema(example = "3f2a9c0d5b7e41a6b8c9d0e1f2a3b4c5")]
    pub id: String,
    /// The station that runs it.
    pub station_id: String,
    /// The car.
    pub vehicle_id: String,
    /// Where it is now.
    pub state: SessionState,
    /// Created (RFC 3339).
    pub created_at: String,
    /// Created (Unix ms).
    pub created_at_ms: i64,
    /// Last changed (RFC 3339).
    pub updated_at: String,
    /// Last changed (Unix ms).
    pub updated_at_ms: i64,
    /// The socket pose as it was sent.
    #[schema(value_type = Object)]
    pub socket_pose: serde_json::Value,
    /// The simulated scenario, every field filled in (simulated stations).
    #[schema(value_type = Option<ScenarioOut>)]
    pub scenario: Option<serde_json::Value>,
    /// Where charging ends (`{"energy_wh": N}` or `{"soc_pct": N}`), as asked.
    #[schema(value_type = Option<Object>)]
    pub target: Option<serde_json::Value>,
    /// Who charges (an OCPP id tag), as asked for over REST or by the charging network's
    /// RemoteStartTransaction; `null`: the station's default.
    pub id_tag: Option<String>,
    /// The state history, oldest first. Present on a single session; left out of lists.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub history: Option<Vec<SessionEventDto>>,
    /// Once completed: the measures of the charge (the `sim run --json` shape:
    /// durations, final angle errors, F_z plateaus, peak force).
    #[schema(value_type = Option<Object>)]
    pub result: Option<serde_json::Value>,
    /// Once failed, aborted or interrupted.
    pub failure: Option<FailureDto>,
    /// Related resources.
    pub links: SessionLinks,
}

impl Session {
    /// A session's JSON; `history` when given.
    #[must_use]
    pub fn from_row(row: &SessionRow, history: Option<&[SessionEvent]>) -> Self {
        let id = row.id.to_string();
        let self_ = format!("/api/v1/sessions/{id}");
        Self {
            station_id: row.station_id.clone(),
            vehicle_id: row.vehicle_id.clone(),
            state: row.state,
            created_at: rfc3339(row.created_at_ms),
            created_at_ms: row.created_at_ms,
            updated_at: rfc3339(row.updated_at_ms),
            updated_at_ms: row.updated_at_ms,
            socket_pose: row.socket_pose.clone(),
            scenario: row.scenario.clone(),
            target: row.target.clone(),
            id_tag: row.id_tag.clone(),
            history: history.map(|h| h.iter().map(SessionEventDto::from).collect()),
            result: row.result.clone(),
            failure: row.failure_reason.as_ref().map(|reason| FailureDto {
                reason: reason.clone(),
                detail: row.failure_detail.clone().unwrap_or_default(),
            }),
            links: SessionLinks {
                telemetry: format!("{self_}/telemetry"),
                charging: format!("{self_}/charging"),
                stop: format!("{self_}/stop"),
                live: format!("/api/v1/stations/{}/live", row.station_id),
                self_,
            },
            id,
        }
    }
}

/// A page of sessions, newest first.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct SessionList {
    /// The sessions (without `history`).
    pub sessions: Vec<Session>,
    /// The page size used.
    pub limit: u32,
    /// The offset used.
    pub offset: u32,
}

/// What `POST /sessions/{id}/stop` did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopOutcomeDto {
    /// It was running: charging ends, the plug comes out, and it ends `aborted`.
    Stopping,
    /// It was still queued: it ended `aborted` without moving the arm.
    AbortedWhileQueued,
}

impl From<StopOutcome> for StopOutcomeDto {
    fn from(o: StopOutcome) -> Self {
        match o {
            StopOutcome::Stopping => Self::Stopping,
            StopOutcome::AbortedWhileQueued => Self::AbortedWhileQueued,
        }
    }
}

/// The answer to a stop.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct StopResponse {
    /// The session.
    pub session_id: String,
    /// What happens now.
    pub outcome: StopOutcomeDto,
}

/// The answer to an e-stop.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct EstopResponse {
    /// The station.
    pub station_id: String,
    /// The session it aborted, if one was running.
    pub aborted_session: Option<String>,
    /// Whether the robot's own stop (dashboard `stop`) was confirmed; the speed-zero
    /// command is sent either way.
    pub robot_stop_confirmed: bool,
    /// Whether the EVSE was seen with charging off (its contactor open); the disable is
    /// sent either way.
    pub charging_off_confirmed: bool,
}

impl EstopResponse {
    /// From the supervisor's outcome.
    #[must_use]
    pub fn new(station_id: &str, o: &EstopOutcome) -> Self {
        Self {
            station_id: station_id.to_owned(),
            aborted_session: o.aborted_session.map(|s| s.to_string()),
            robot_stop_confirmed: o.robot_stop_confirmed,
            charging_off_confirmed: o.charging_off_confirmed,
        }
    }
}

/// The answer to an acknowledgement.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct AckResponse {
    /// The station, now unlocked.
    pub station_id: String,
    /// The interrupted session that had locked it (`null`: it was not locked).
    pub unlocked_session: Option<String>,
}

/// The robot's health.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct RobotHealthDto {
    /// The RTDE link is up.
    pub connected: bool,
    /// `running`, `idle`, `power_off`, …
    pub robot_mode: String,
    /// `normal`, `protective_stop`, …
    pub safety_mode: String,
    /// The control script runs.
    pub program_running: bool,
}

impl From<&RobotHealth> for RobotHealthDto {
    fn from(r: &RobotHealth) -> Self {
        Self {
            connected: r.connected,
            robot_mode: r.robot_mode.clone(),
            safety_mode: r.safety_mode.clone(),
            program_running: r.program_running,
        }
    }
}

/// The EVSE's health and what it sees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct EvseHealthDto {
    /// Its polls are fresh.
    pub connected: bool,
    /// The control pilot's state, `A` … `F` (IEC 61851-1).
    #[schema(value_type = Option<String>, example = "B")]
    pub cp_state: Option<crate::devices::CpState>,
    /// It offers a current (its PWM on).
    pub pwm: bool,
    /// Active power (W); `null` while its meter does not answer.
    pub power_w: Option<f64>,
}

impl From<&EvseHealth> for EvseHealthDto {
    fn from(e: &EvseHealth) -> Self {
        Self {
            connected: e.connected,
            cp_state: e.cp_state,
            pwm: e.pwm,
            power_w: e.power_w,
        }
    }
}

/// The FT stream's health.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct FtHealthDto {
    /// A fresh stream.
    pub streaming: bool,
    /// Readings per second over the last second.
    pub rate_hz: f64,
    /// Age of the newest reading (ms).
    pub age_ms: Option<f64>,
}

impl From<&FtHealth> for FtHealthDto {
    fn from(f: &FtHealth) -> Self {
        Self {
            streaming: f.streaming,
            rate_hz: f.rate_hz,
            age_ms: f.age_ms,
        }
    }
}

/// A parameter set by id and name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct ParameterSetRef {
    /// Its id.
    pub id: i64,
    /// Its name.
    pub name: String,
}

/// The session in progress.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct CurrentSessionDto {
    /// Its id; `null` when it is another app's session (an app sees of those only that
    /// the station is busy, and in which state).
    pub session_id: Option<String>,
    /// Its state.
    pub state: SessionState,
}

impl From<&CurrentSession> for CurrentSessionDto {
    fn from(c: &CurrentSession) -> Self {
        Self {
            session_id: Some(c.session_id.to_string()),
            state: c.state,
        }
    }
}

/// A station's newest status.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct StationStatusDto {
    /// Drivers connected, robot able to move, FT streaming fresh.
    pub healthy: bool,
    /// Why not healthy, when not.
    pub problem: Option<String>,
    /// `null` until the drivers have connected once.
    pub robot: Option<RobotHealthDto>,
    /// `null` until the sensor has connected once.
    pub ft: Option<FtHealthDto>,
    /// `null` until the EVSE has connected once.
    pub evse: Option<EvseHealthDto>,
    /// The parameter set the next (or current) session uses; `null`: the paper's.
    pub parameter_set: Option<ParameterSetRef>,
    /// The session in progress.
    pub current: Option<CurrentSessionDto>,
    /// Sessions waiting.
    pub queued: usize,
    /// An interrupted session locks the station (`POST …/ack` unlocks it).
    pub locked: bool,
    /// The interrupted session that locks it; `null` when unlocked, or when it is another
    /// app's session.
    pub locked_by: Option<String>,
    /// Whether it takes new sessions: `false` while its charging network (OCPP's
    /// ChangeAvailability) has made it inoperative.
    pub in_service: bool,
}

impl From<&StationStatus> for StationStatusDto {
    fn from(s: &StationStatus) -> Self {
        Self {
            healthy: s.healthy,
            problem: s.problem.clone(),
            robot: s.robot.as_ref().map(Into::into),
            ft: s.ft.as_ref().map(Into::into),
            evse: s.evse.as_ref().map(Into::into),
            parameter_set: s.parameter_set.as_ref().map(|(id, name)| ParameterSetRef {
                id: *id,
                name: name.clone(),
            }),
            current: s.current.as_ref().map(Into::into),
            queued: s.queued,
            locked: s.locked_by.is_some(),
            locked_by: s.locked_by.map(|id| id.to_string()),
            in_service: s.in_service,
        }
    }
}

/// A station's limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct StationLimitsDto {
    /// Abort above this force component (N).
    pub max_force_n: f64,
    /// Abort above this torque component (N·m).
    pub max_torque_nm: f64,
    /// The longest approach or retract move (s).
    pub move_timeout_s: f64,
    /// The longest a session charges (s).
    pub max_charge_s: f64,
    /// How many times a failed plug-in is backed off and tried again (improved mode).
    pub plug_in_retries: u32,
}

impl From<&StationLimits> for StationLimitsDto {
    fn from(l: &StationLimits) -> Self {
        Self {
            max_force_n: l.max_force_n,
            max_torque_nm: l.max_torque_nm,
            move_timeout_s: l.move_timeout_s,
            max_charge_s: l.max_charge_s,
            plug_in_retries: l.plug_in_retries,
        }
    }
}

/// A simulated station's bay: the socket pose to send so the car is where the
/// simulator put it (`scenario` then adds the camera's errors).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct BayDto {
    /// The estimated socket pose of the simulated bay.
    pub socket_pose: PoseDto,
}

/// Where to go from a station.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct StationLinks {
    /// This station.
    #[serde(rename = "self")]
    pub self_: String,
    /// The live stream (WebSocket).
    pub live: String,
    /// `POST`: emergency stop.
    pub estop: String,
    /// `POST` (operators): acknowledge an interrupted session.
    pub ack: String,
}

/// A station: its configuration and newest status.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct Station {
    /// Its id.
    pub id: String,
    /// Simulated (sessions may carry a `scenario`) or real.
    pub simulated: bool,
    /// `cb3` or `e_series`.
    pub controller: String,
    /// The control rate (Hz).
    pub control_rate_hz: f64,
    /// Sessions that may wait while one runs.
    pub queue_capacity: usize,
    /// Its limits.
    pub limits: StationLimitsDto,
    /// The newest status.
    pub status: StationStatusDto,
    /// Simulated stations: where the simulated car's socket is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bay: Option<BayDto>,
    /// Related resources.
    pub links: StationLinks,
}

impl Station {
    /// A station's JSON, with its status as the caller may see it.
    #[must_use]
    pub fn new(handle: &StationHandle, status: StationStatusDto) -> Self {
        let config = handle.config();
        let id = config.id.to_string();
        let self_ = format!("/api/v1/stations/{id}");
        let raw = handle.status();
        Self {
            simulated: config.is_simulated(),
            controller: raw.controller.to_owned(),
            control_rate_hz: raw.control_rate_hz,
            queue_capacity: config.queue_capacity,
            limits: (&config.limits).into(),
            status,
            bay: config.is_simulated().then(|| BayDto {
                socket_pose: simulated_bay_pose(),
            }),
            links: StationLinks {
                live: format!("{self_}/live"),
                estop: format!("{self_}/estop"),
                ack: format!("{self_}/ack"),
                self_,
            },
            id,
        }
    }
}

/// The simulated bay's socket, as a [`PoseDto`] (roll, pitch, yaw from nalgebra's
/// `euler_angles`, the inverse of `from_euler_angles`).
#[must_use]
pub fn simulated_bay_pose() -> PoseDto {
    let iso = *crate::bay::estimated_socket().isometry();
    let t = iso.translation.vector;
    let (r, p, y) = iso.rotation.euler_angles();
    PoseDto {
        position_m: [t.x, t.y, t.z],
        rpy_rad: [r, p, y],
    }
}

/// Where a parameter set came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProvenanceDto {
    /// The paper's published values.
    Paper,
    /// Derived from an uploaded Table I or recordings.
    Calibration,
    /// Edited by an operator.
    Operator,
}

impl From<Provenance> for ProvenanceDto {
    fn from(p: Provenance) -> Self {
        match p {
            Provenance::Paper => Self::Paper,
            Provenance::Calibration => Self::Calibration,
            Provenance::Operator => Self::Operator,
        }
    }
}

/// A stored controller parameter set.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ParameterSetDto {
    /// Its id.
    pub id: i64,
    /// Its name.
    pub name: String,
    /// Where it came from.
    pub provenance: ProvenanceDto,
    /// Created (RFC 3339).
    pub created_at: String,
    /// Created (Unix ms).
    pub created_at_ms: i64,
    /// Whether the next session uses it.
    pub active: bool,
    /// The whole controller configuration (the shape of `paper_default.config`):
    /// impedance parameters per axis (`m`, `d`, `k`; rotations per N of lateral force),
    /// `f_ref_n`, `depth_m`, the mode, rotation signs, limits, termination, compliance
    /// and search.
    #[schema(value_type = Object)]
    pub config: serde_json::Value,
}

impl ParameterSetDto {
    /// A stored set's JSON.
    #[must_use]
    pub fn from_set(set: &ParameterSet) -> Self {
        Self {
            id: set.id.0,
            name: set.name.clone(),
            provenance: set.provenance.into(),
            created_at: rfc3339(set.created_at_ms),
            created_at_ms: set.created_at_ms,
            active: set.active,
            config: serde_json::to_value(set.config).unwrap_or(serde_json::Value::Null),
        }
    }
}

/// The paper's configuration, used while no set is active.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct PaperDefault {
    /// The controller configuration (`ControllerConfig::paper(Mode::Paper)`).
    #[schema(value_type = Object)]
    pub config: serde_json::Value,
    /// Its impedance parameters as the paper's Tables II and III.
    pub params: ParamsReportDto,
}

/// `GET /api/v1/controller/params`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ControllerParams {
    /// The active set's id (`null`: the paper's defaults are in use).
    pub active_id: Option<i64>,
    /// Every stored set, oldest first.
    pub sets: Vec<ParameterSetDto>,
    /// The paper's defaults.
    pub paper_default: PaperDefault,
}

/// `PUT /api/v1/controller/params`: either `{"id": N}` (make set N active) or
/// `{"name": …, "config": {…}}` (store an edited set, provenance `operator`, and make it
/// active). The next session uses it; a session under way keeps the set it started with.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PutControllerParams {
    /// Select a stored set.
    pub id: Option<i64>,
    /// The name of a new set (1 to 100 characters).
    #[schema(schema_with = super::bounds::set_name_or_null)]
    pub name: Option<String>,
    /// A new set's whole configuration, in the shape of `paper_default.config`; every
    /// value is validated (positive stiffness, finite numbers, …).
    #[schema(value_type = Option<Object>)]
    pub config: Option<crate::control::ControllerConfig>,
}

/// One axis of impedance parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct AxisDto {
    /// Stiffness `K`.
    pub k: f64,
    /// Damping `D`.
    pub d: f64,
    /// Inertia `M`.
    pub m: f64,
}

impl From<&AxisReport> for AxisDto {
    fn from(a: &AxisReport) -> Self {
        Self {
            k: a.k,
            d: a.d,
            m: a.m,
        }
    }
}

/// Impedance parameters as the paper's Tables II and III (SI: rotations in N/rad,
/// N·s/rad, N·s²/rad per N of lateral force; `z` in N/m, N·s/m, kg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct ParamsReportDto {
    /// Rotation about `x_c`, driven by `F_y`.
    pub rot_x: AxisDto,
    /// Rotation about `y_c`, driven by `F_x`.
    pub rot_y: AxisDto,
    /// Insertion axis.
    pub z: AxisDto,
    /// Reference force (N).
    pub f_ref_n: f64,
    /// Natural frequency (rad/s).
    pub omega_n_rad_s: f64,
    /// Damping ratio.
    pub zeta: f64,
    /// The design's settling time (s).
    pub settle_time_s: f64,
}

impl From<&ParamsReport> for ParamsReportDto {
    fn from(r: &ParamsReport) -> Self {
        Self {
            rot_x: (&r.rot_x).into(),
            rot_y: (&r.rot_y).into(),
            z: (&r.z).into(),
            f_ref_n: r.f_ref_n,
            omega_n_rad_s: r.omega_n_rad_s,
            zeta: r.zeta,
            settle_time_s: r.settle_time_s,
        }
    }
}

impl ParamsReportDto {
    /// The paper's parameters (Tables II and III; `t_s` = 0.2 s).
    #[must_use]
    pub fn paper() -> Self {
        let p = PlugParams::paper();
        let axis = |a: &crate::control::ImpedanceParams| AxisDto {
            k: a.k(),
            d: a.d(),
            m: a.m(),
        };
        Self {
            rot_x: axis(&p.rot_x),
            rot_y: axis(&p.rot_y),
            z: axis(&p.z),
            f_ref_n: p.f_ref_n.get(),
            omega_n_rad_s: p.z.omega_n(),
            zeta: p.z.zeta(),
            settle_time_s: crate::calibration::DesignOptions::paper()
                .settle_time_s
                .get(),
        }
    }
}

/// One recording of a calibration upload.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RecordingIn {
    /// A name for messages (e.g. the participant's file name).
    pub name: String,
    /// The recording CSV (`t_s,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,theta_y_deg[,phase]`).
    pub csv: String,
}

/// How `ω_n` follows from `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SettleRuleDto {
    /// `ω_n = 4/(ζ·t_s)`: reproduces the paper's tables.
    #[default]
    Paper,
    /// The step response really enters the 2 % band at `t_s`.
    Exact,
}

/// Which Table I column to design from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StatisticDto {
    /// The means (the paper's choice).
    #[default]
    Mean,
    /// The maxima.
    Max,
}

/// `POST /api/v1/calibrations`: a Table I (`table1_csv`) or recordings (one per
/// participant), exactly one of the two, and the `calibrate` CLI's design options.
#[derive(Debug, Clone, PartialEq, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateCalibration {
    /// The parameter set's name (1 to 100 characters).
    #[schema(schema_with = super::bounds::set_name)]
    pub name: String,
    /// A Table I CSV (`quantity,mean,max,std,unit`).
    pub table1_csv: Option<String>,
    /// Recordings, one per participant.
    pub recordings: Option<Vec<RecordingIn>>,
    /// Settling time of each axis (s; default 0.2).
    pub settle_time_s: Option<f64>,
    /// Damping ratio (default 1).
    pub zeta: Option<f64>,
    /// Socket depth (mm; default 34.8).
    pub depth_mm: Option<f64>,
    /// Default `paper`.
    pub settle_rule: Option<SettleRuleDto>,
    /// Default `mean`.
    pub statistic: Option<StatisticDto>,
    /// Make the new set active at once (default false: select it later with
    /// `PUT /api/v1/controller/params`).
    #[serde(default)]
    pub activate: bool,
}

/// The answer to a calibration.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct CalibrationResult {
    /// The stored set (provenance `calibration`): the active configuration (or the
    /// paper's) with the derived impedance parameters.
    pub parameter_set: ParameterSetDto,
    /// The derived M, D, K.
    pub derived: ParamsReportDto,
    /// The paper's, beside them.
    pub paper: ParamsReportDto,
    /// When the step response really settles (2 %), s.
    pub true_settle_time_s: f64,
    /// Recordings: the aggregated Table I and each participant's values (SI).
    #[schema(value_type = Option<Object>)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recordings: Option<serde_json::Value>,
}

/// `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: String,
}

/// `GET /readyz` when ready.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct Ready {
    /// `ready`.
    pub status: String,
    /// The stations checked.
    pub stations: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::rfc3339;

    #[test]
    fn rfc3339_formats_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00Z");
        assert_eq!(rfc3339(951_782_400_000), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339(1_700_000_000_123), "2023-11-14T22:13:20.123Z");
        assert_eq!(rfc3339(-1_000), "1969-12-31T23:59:59Z");
    }
}
