//! `/api/v1/sessions`: create, list, read, stop, telemetry.

use std::num::NonZeroU32;

use axum::Json as AxumJson;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use nalgebra::Vector3;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use super::AppState;
use super::auth::{Auth, Viewer};
use super::dto::{
    CarIn, CarOut, CreateSession, PoseDto, ScenarioIn, ScenarioOut, Session, SessionList,
    StopResponse, TargetIn,
};
use super::error::{ApiError, Problem};
use super::extract::{Json, Query};
use crate::bay::{CarProfile, ParkedCar, Phases, Scenario};
use crate::frames::{Base, Pose, Socket};
use crate::store::telemetry::{TelemetryWindow, WindowError, telemetry_csv, telemetry_json};
use crate::store::{NewSession, SessionFilter, SessionId, SessionRow, SessionState};
use crate::supervisor::network::{MAX_ID_TAG_CHARS, id_tag_ok};
use crate::supervisor::station::StationConfig;
use crate::supervisor::{ChargeTarget, Order, SimScenario, SupervisorError};

/// The largest |angle| of a scenario (deg).
pub const MAX_SCENARIO_ANGLE_DEG: f64 = 15.0;
/// The largest |offset| of a scenario, per axis (mm).
pub const MAX_SCENARIO_OFFSET_MM: f64 = 10.0;
/// The largest energy target (Wh): a large car's whole battery, and more.
pub const MAX_TARGET_ENERGY_WH: f64 = 200_000.0;
/// A simulated car's state of charge on arrival when the scenario names none (%).
pub const DEFAULT_CAR_SOC_PCT: f64 = 50.0;
/// The largest |coordinate| of a socket position (m): a UR10 reaches 1.3 m; anything
/// beyond this is a unit mistake (mm sent as m).
pub const MAX_POSITION_M: f64 = 5.0;
/// The largest |angle| of a socket orientation (rad): 2π covers every convention; more
/// is almost certainly degrees sent as radians.
pub const MAX_RPY_RAD: f64 = std::f64::consts::TAU;
/// The longest vehicle id (characters).
pub const MAX_VEHICLE_ID_CHARS: usize = 100;
/// The largest noise seed of a scenario: 2⁵³ − 1, the largest integer a JavaScript number
/// (a browser's JSON) holds exactly, so a seed shown is the seed stored.
pub const MAX_SEED: u64 = (1 << 53) - 1;

fn invalid(field: impl Into<String>, message: impl Into<String>) -> ApiError {
    ApiError::InvalidValue {
        field: field.into(),
        message: message.into(),
    }
}

fn bounded(field: &str, value: f64, max: f64, unit: &str) -> Result<f64, ApiError> {
    if !value.is_finite() {
        return Err(invalid(field, format!("must be finite, got {value}")));
    }
    if value.abs() > max {
        return Err(invalid(
            field,
            format!("must be within ±{max} {unit}, got {value}"),
        ));
    }
    Ok(value)
}

/// The camera's estimate as a frame-tagged pose, every number checked.
///
/// # Errors
/// A coordinate or angle that is not finite or out of bounds, naming it.
pub fn socket_estimate(pose: &PoseDto) -> Result<Pose<Base, Socket>, ApiError> {
    for (i, v) in pose.position_m.iter().enumerate() {
        bounded(
            &format!("socket_pose.position_m[{i}]"),
            *v,
            MAX_POSITION_M,
            "m",
        )?;
    }
    for (i, v) in pose.rpy_rad.iter().enumerate() {
        bounded(&format!("socket_pose.rpy_rad[{i}]"), *v, MAX_RPY_RAD, "rad")?;
    }
    let [x, y, z] = pose.position_m;
    let [r, p, yaw] = pose.rpy_rad;
    Ok(Pose::from_position_rpy(
        Vector3::new(x, y, z),
        Vector3::new(r, p, yaw),
    ))
}

/// How far the plug travels in past the socket's mouth when seated: a Type 2 inlet's
/// depth (IEC 62196-2), the deepest pose a plug-in asks of the arm.
pub const SEATED_DEPTH_M: f64 = 0.0348;

/// Whether the station's arm can hold the charger where a session would take it — at
/// the pre-insertion pose in front of the estimated socket, and seated in it — by
/// inverse kinematics from the arm's home configuration, with the station's mounting of
/// sensor and charger on the flange. A pose out of reach is refused here, before
/// anything moves, instead of the arm driving towards it until its move times out.
///
/// # Errors
/// `socket_pose`, naming the pose that has no joint solution.
pub fn within_reach(
    controller: crate::devices::ControllerKind,
    estimate: &Pose<Base, Socket>,
) -> Result<(), ApiError> {
    use crate::bay::start_pose;
    use crate::devices::kinematics::{UrModel, inverse_kinematics};
    use crate::devices::{flange_from_sensor, sensor_from_charger};
    use crate::supervisor::run::PRE_INSERTION_STANDOFF_M;
    let arm = UrModel::for_controller(controller);
    let tcp = flange_from_sensor().then(&sensor_from_charger());
    for (what, standoff_m) in [
        ("the pre-insertion pose", PRE_INSERTION_STANDOFF_M),
        ("the charger seated", -SEATED_DEPTH_M),
    ] {
        let pose = start_pose(estimate, standoff_m);
        if let Err(e) = inverse_kinematics(arm, &pose, &tcp, arm.home_q()) {
            return Err(invalid(
                "socket_pose",
                format!("out of the arm's reach: {what} has no joint solution ({e})"),
            ));
        }
    }
    Ok(())
}

/// The simulated car a scenario names, every number checked.
///
/// # Errors
/// An unknown profile or a number out of range, naming the field.
pub fn car(input: Option<&CarIn>) -> Result<ParkedCar, ApiError> {
    let names = || {
        CarProfile::PROFILES
            .iter()
            .map(|(n, _)| *n)
            .collect::<Vec<_>>()
            .join(", ")
    };
    let profile = |field: &str, name: &str| {
        CarProfile::named(name).ok_or_else(|| {
            invalid(
                field,
                format!("unknown car profile {name:?}: one of {}", names()),
            )
        })
    };
    let car = match input {
        None => ParkedCar {
            profile: CarProfile::DEMO,
            soc_pct: DEFAULT_CAR_SOC_PCT,
        },
        Some(CarIn::Profile(name)) => ParkedCar {
            profile: profile("scenario.car", name)?,
            soc_pct: DEFAULT_CAR_SOC_PCT,
        },
        Some(CarIn::Spec(spec)) => {
            let mut p = match &spec.profile {
                Some(name) => profile("scenario.car.profile", name)?,
                None => CarProfile::DEMO,
            };
            p.battery_kwh = spec.battery_kwh.unwrap_or(p.battery_kwh);
            p.max_power_kw = spec.max_power_kw.unwrap_or(p.max_power_kw);
            p.phases = match spec.phases {
                None => p.phases,
                Some(1) => Phases::One,
                Some(3) => Phases::Three,
                Some(n) => {
                    return Err(invalid(
                        "scenario.car.phases",
                        format!("must be 1 or 3, got {n}"),
                    ));
                }
            };
            ParkedCar {
                profile: p,
                soc_pct: spec.soc_pct.unwrap_or(DEFAULT_CAR_SOC_PCT),
            }
        }
    };
    car.validate()
        .map_err(|e| invalid(format!("scenario.car.{}", e.field), e.message))?;
    Ok(car)
}

/// The car as stored and shown.
#[must_use]
pub fn car_out(car: &ParkedCar) -> CarOut {
    CarOut {
        battery_kwh: car.profile.battery_kwh,
        soc_pct: car.soc_pct,
        max_power_kw: car.profile.max_power_kw,
        phases: car.profile.phases.count(),
        taper_from_soc_pct: car.profile.taper_from_soc_pct,
    }
}

/// A session's target, checked: exactly one of its fields, in range; a state of charge
/// only where the station can know it (a simulated car).
///
/// # Errors
/// Both or neither given, a value out of range, or `soc_pct` on a real station.
pub fn target(input: &TargetIn, config: &StationConfig) -> Result<ChargeTarget, ApiError> {
    match (input.energy_wh, input.soc_pct) {
        (Some(wh), None) => {
            if wh.is_finite() && wh > 0.0 && wh <= MAX_TARGET_ENERGY_WH {
                Ok(ChargeTarget::EnergyWh(wh))
            } else {
                Err(invalid(
                    "target.energy_wh",
                    format!("must be in (0, {MAX_TARGET_ENERGY_WH}] Wh, got {wh}"),
                ))
            }
        }
        (None, Some(pct)) => {
            if !config.is_simulated() {
                return Err(invalid(
                    "target.soc_pct",
                    "this station cannot read a car's state of charge (the control pilot \
                     carries none): give target.energy_wh instead",
                ));
            }
            if pct.is_finite() && pct > 0.0 && pct <= 100.0 {
                Ok(ChargeTarget::SocPct(pct))
            } else {
                Err(invalid(
                    "target.soc_pct",
                    format!("must be in (0, 100] %, got {pct}"),
                ))
            }
        }
        (Some(_), Some(_)) => Err(invalid(
            "target",
            "give one of energy_wh and soc_pct, not both",
        )),
        (None, None) => Err(invalid(
            "target",
            "give energy_wh or soc_pct (or leave target out)",
        )),
    }
}

/// A scenario with its defaults filled in and every value checked against the bounds.
///
/// # Errors
/// A value out of bounds, naming it.
pub fn scenario(input: &ScenarioIn) -> Result<(ScenarioOut, ParkedCar), ApiError> {
    let defaults = Scenario::default();
    let angle = |name: &str, v: Option<f64>, default: f64| {
        bounded(
            &format!("scenario.{name}"),
            v.unwrap_or(default),
            MAX_SCENARIO_ANGLE_DEG,
            "deg",
        )
    };
    let offset = input.offset_mm.unwrap_or(defaults.offset_mm);
    for (i, v) in offset.iter().enumerate() {
        bounded(
            &format!("scenario.offset_mm[{i}]"),
            *v,
            MAX_SCENARIO_OFFSET_MM,
            "mm",
        )?;
    }
    let parked = car(input.car.as_ref())?;
    let seed = input.seed.unwrap_or(defaults.seed);
    if seed > MAX_SEED {
        return Err(invalid(
            "scenario.seed",
            format!("must be 0 to {MAX_SEED} (2^53 − 1), got {seed}"),
        ));
    }
    let out = ScenarioOut {
        angle_x_deg: angle("angle_x_deg", input.angle_x_deg, defaults.angle_x_deg)?,
        angle_y_deg: angle("angle_y_deg", input.angle_y_deg, defaults.angle_y_deg)?,
        yaw_deg: angle("yaw_deg", input.yaw_deg, defaults.yaw_deg)?,
        offset_mm: offset,
        seed,
        car: car_out(&parked),
    };
    Ok((out, parked))
}

fn vehicle_id(s: &str) -> Result<(), ApiError> {
    if s.chars().any(char::is_control) {
        return Err(invalid("vehicle_id", "must not contain control characters"));
    }
    if !super::bounds::text_ok(s, MAX_VEHICLE_ID_CHARS) {
        let n = s.chars().count();
        return Err(invalid(
            "vehicle_id",
            format!("must be 1 to {MAX_VEHICLE_ID_CHARS} characters, not blank, got {n}"),
        ));
    }
    Ok(())
}

/// A session this caller may see, or 404 (also for another app's: no existence leak).
///
/// # Errors
/// 404; the store fails.
pub async fn visible_session(
    state: &AppState,
    auth: &Auth,
    id: &str,
) -> Result<SessionRow, ApiError> {
    let not_found = || ApiError::NotFound {
        what: "session",
        id: id.to_owned(),
    };
    // A malformed id is just an id that does not exist.
    let parsed = SessionId::parse(id).map_err(|_| not_found())?;
    match state.store().get_session(&parsed).await? {
        Some(row) if auth.may_see(&row) => Ok(row),
        _ => Err(not_found()),
    }
}

async fn session_json(state: &AppState, row: &SessionRow) -> Result<Session, ApiError> {
    let events = state.store().session_events(&row.id).await?;
    Ok(Session::from_row(row, Some(&events)))
}

/// Request a charge.
///
/// The station's queue place is taken first: a full queue (409 `queue-full`) or a locked
/// station (409 `station-locked`) is refused before anything is stored. Then the session
/// is stored as `queued` and handed to the station.
#[utoipa::path(
    post, path = "/api/v1/sessions", tag = "sessions",
    request_body = CreateSession,
    responses(
        (status = 201, description = "Queued", body = Session,
         headers(("location" = String, description = "The new session's URL"))),
        (status = 400, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such station", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`queue-full` or `station-locked`", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`invalid-body`, `invalid-value` (a value out of bounds, or `socket_pose` out of the station arm's reach: no inverse-kinematics solution at the pre-insertion pose or seated) or `scenario-not-allowed`", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The station is shutting down", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn create(
    State(state): State<AppState>,
    auth: Auth,
    Json(body): Json<CreateSession>,
) -> Result<Response, ApiError> {
    let station = state
        .supervisor()
        .station(&body.station_id)
        .ok_or_else(|| ApiError::NotFound {
            what: "station",
            id: body.station_id.clone(),
        })?;
    vehicle_id(&body.vehicle_id)?;
    if let Some(tag) = &body.id_tag
        && !id_tag_ok(tag)
    {
        return Err(invalid(
            "id_tag",
            format!(
                "must be 1 to {MAX_ID_TAG_CHARS} printable characters, not blank, got {}",
                tag.chars().count()
            ),
        ));
    }
    let socket_estimate = socket_estimate(&body.socket_pose)?;
    let config = station.config();
    within_reach(config.controller(), &socket_estimate)?;
    let scenario = match (&body.scenario, config.is_simulated()) {
        (Some(_), false) => {
            return Err(ApiError::ScenarioNotAllowed {
                station: body.station_id.clone(),
            });
        }
        (None, false) => None,
        (given, true) => Some(scenario(&given.clone().unwrap_or_default())?),
    };
    let target = body
        .target
        .as_ref()
        .map(|t| target(t, config))
        .transpose()?;
    let slot = match station.reserve() {
        Ok(slot) => slot,
        // Another app's interrupted session: say the station is locked, not by which.
        Err(SupervisorError::Locked { station, session })
            if !Viewer::new(auth.clone(), state.store().clone())
                .may_see(&session)
                .await =>
        {
            return Err(ApiError::LockedByAnother(station));
        }
        Err(e) => return Err(e.into()),
    };
    let new = NewSession {
        station_id: body.station_id.clone(),
        vehicle_id: body.vehicle_id.clone(),
        owner_key_id: auth.owner(),
        socket_pose: serde_json::to_value(body.socket_pose)
            .map_err(|e| ApiError::Internal(format!("socket pose to JSON: {e}")))?,
        scenario: scenario
            .as_ref()
            .map(|(s, _)| serde_json::to_value(s))
            .transpose()
            .map_err(|e| ApiError::Internal(format!("scenario to JSON: {e}")))?,
        target: target
            .map(serde_json::to_value)
            .transpose()
            .map_err(|e| ApiError::Internal(format!("target to JSON: {e}")))?,
        id_tag: body.id_tag.clone(),
    };
    // If storing fails the slot is dropped, which gives the place back.
    let row = state.store().create_session(&new).await?;
    slot.send(Order {
        session: row.clone(),
        socket_estimate,
        sim: scenario.map(|(s, car)| SimScenario {
            scenario: Scenario {
                angle_x_deg: s.angle_x_deg,
                angle_y_deg: s.angle_y_deg,
                yaw_deg: s.yaw_deg,
                offset_mm: s.offset_mm,
                seed: s.seed,
            },
            car,
        }),
        target,
    });
    tracing::info!(session = %row.id, station = %row.station_id, key = %auth.0.key_id, "session queued");
    let json = session_json(&state, &row).await?;
    let location = HeaderValue::from_str(&json.links.self_)
        .map_err(|e| ApiError::Internal(format!("location header: {e}")))?;
    Ok((
        StatusCode::CREATED,
        [(header::LOCATION, location)],
        AxumJson(json),
    )
        .into_response())
}

/// `GET /api/v1/sessions` query.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only this state.
    pub state: Option<SessionState>,
    /// Only this station.
    pub station_id: Option<String>,
    /// Page size, 1 to 500 (default 50).
    #[param(minimum = 1, maximum = 500)]
    pub limit: Option<u32>,
    /// Skip this many (default 0).
    #[param(value_type = Option<i64>, minimum = 0, maximum = 4_294_967_295_i64)]
    pub offset: Option<u32>,
}

/// List sessions, newest first. An app sees only its own.
#[utoipa::path(
    get, path = "/api/v1/sessions", tag = "sessions",
    params(ListQuery),
    responses(
        (status = 200, description = "A page of sessions", body = SessionList),
        (status = 422, description = "A query parameter does not parse, is unknown, or `limit` is out of range", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn list(
    State(state): State<AppState>,
    auth: Auth,
    Query(query): Query<ListQuery>,
) -> Result<AxumJson<SessionList>, ApiError> {
    let limit = query.limit.unwrap_or(50);
    if !(1..=SessionFilter::MAX_LIMIT).contains(&limit) {
        return Err(invalid(
            "limit",
            format!("must be 1 to {}, got {limit}", SessionFilter::MAX_LIMIT),
        ));
    }
    let offset = query.offset.unwrap_or(0);
    let filter = SessionFilter {
        state: query.state,
        station_id: query.station_id,
        owner_key_id: auth.session_filter(),
        limit,
        offset,
    };
    let rows = state.store().list_sessions(&filter).await?;
    Ok(AxumJson(SessionList {
        sessions: rows.iter().map(|r| Session::from_row(r, None)).collect(),
        limit,
        offset,
    }))
}

/// One session, with its state history, and its result or failure once it has ended.
#[utoipa::path(
    get, path = "/api/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "The session id")),
    responses(
        (status = 200, description = "The session", body = Session),
        (status = 404, description = "No such session (or another app's)", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn get(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> Result<AxumJson<Session>, ApiError> {
    let row = visible_session(&state, &auth, &id).await?;
    Ok(AxumJson(session_json(&state, &row).await?))
}

/// Stop a session: a running one ends charging, plugs out and ends `aborted`; a queued
/// one ends `aborted` at once.
#[utoipa::path(
    post, path = "/api/v1/sessions/{id}/stop", tag = "sessions",
    params(("id" = String, Path, description = "The session id")),
    responses(
        (status = 202, description = "Stopping", body = StopResponse),
        (status = 404, description = "No such session (or another app's)", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`session-not-active`: it has already ended", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The station is shutting down", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn stop(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let row = visible_session(&state, &auth, &id).await?;
    let not_active = || ApiError::from(crate::supervisor::SupervisorError::NotActive(row.id));
    if row.state.is_terminal() {
        return Err(not_active());
    }
    // A session whose station is no longer configured cannot be running.
    let station = state
        .supervisor()
        .station(&row.station_id)
        .ok_or_else(not_active)?;
    let outcome = station.stop(row.id).await?;
    tracing::info!(session = %row.id, ?outcome, key = %auth.0.key_id, "session stop requested");
    Ok((
        StatusCode::ACCEPTED,
        AxumJson(StopResponse {
            session_id: row.id.to_string(),
            outcome: outcome.into(),
        }),
    )
        .into_response())
}

/// A session's charge over time: one sample per EVSE poll while it charged (ten a
/// second): the control pilot, power, the energy delivered so far, currents, and the
/// car's state of charge where the station knows it.
#[utoipa::path(
    get, path = "/api/v1/sessions/{id}/charging", tag = "sessions",
    params(("id" = String, Path, description = "The session id")),
    responses(
        (status = 200, description = "The samples, oldest first", body = crate::store::ChargingJson),
        (status = 404, description = "No such session (or another app's)", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn charging(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> Result<AxumJson<crate::store::ChargingJson>, ApiError> {
    let row = visible_session(&state, &auth, &id).await?;
    let samples = state.store().charging_samples(&row.id).await?;
    Ok(AxumJson(crate::store::ChargingJson {
        session_id: row.id.to_string(),
        samples,
    }))
}

/// The telemetry's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TelemetryFormat {
    /// `application/json`: `{"session_id", "samples": [...]}`.
    #[default]
    Json,
    /// `text/csv`, the header of `teslacharge export`.
    Csv,
}

/// `GET /api/v1/sessions/{id}/telemetry` query.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct TelemetryQuery {
    /// `json` (default) or `csv`.
    pub format: Option<TelemetryFormat>,
    /// Only samples with `t_s` at or after this (s, the samples' own clock).
    pub from_s: Option<f64>,
    /// Only samples with `t_s` at or before this (s).
    pub to_s: Option<f64>,
    /// Of the samples in the range, the first and then one in `every` (1 to 10000;
    /// default 1, every sample): a long session at a plot's resolution. Peaks between
    /// the samples kept are not kept; the session's result has the peak force.
    #[param(minimum = 1, maximum = 10000)]
    pub every: Option<u32>,
}

/// The largest `every` of a telemetry query: 20 s of a 500 Hz loop to one sample.
pub const MAX_TELEMETRY_EVERY: u32 = 10_000;

impl TelemetryQuery {
    /// The window asked for, or a 422 naming the parameter.
    fn window(&self) -> Result<TelemetryWindow, ApiError> {
        let every = self.every.unwrap_or(1);
        let every = NonZeroU32::new(every)
            .filter(|n| n.get() <= MAX_TELEMETRY_EVERY)
            .ok_or_else(|| {
                invalid(
                    "every",
                    format!("must be 1 to {MAX_TELEMETRY_EVERY}, got {every}"),
                )
            })?;
        TelemetryWindow::new(self.from_s, self.to_s, every).map_err(|e| {
            let field = match e {
                WindowError::NotFinite(field) => field,
                WindowError::Reversed { .. } => "from_s",
            };
            invalid(field, e.to_string())
        })
    }
}

/// A session's telemetry: every control cycle of plug-in and plug-out, or those of a
/// time range, or one in `every` of them.
///
/// CSV: `t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,theta_y_deg,yaw_deg,depth_mm,vx_m_s,vy_m_s,vz_m_s,wx_rad_s,wy_rad_s,wz_rad_s,true_theta_x_deg,true_theta_y_deg,true_yaw_deg`
/// (as `teslacharge export`), as an attachment `session-ID.csv`. JSON: SI throughout.
/// Values are stored to 0.01 N, 0.001 N·m, 1 µrad, 1 µm and 1 µs.
#[utoipa::path(
    get, path = "/api/v1/sessions/{id}/telemetry", tag = "sessions",
    params(("id" = String, Path, description = "The session id"), TelemetryQuery),
    responses(
        (status = 200, description = "The samples", content(
            (crate::store::TelemetryJson = "application/json"),
            (String = "text/csv"),
        )),
        (status = 404, description = "No such session (or another app's)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "A query parameter does not parse (`format` not csv or json, a bound not a number) or is unknown; `from_s` after `to_s`, a bound not finite, or `every` out of range", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn telemetry(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
    Query(query): Query<TelemetryQuery>,
) -> Result<Response, ApiError> {
    let window = query.window()?;
    let row = visible_session(&state, &auth, &id).await?;
    let rows = state.store().telemetry_window(&row.id, &window).await?;
    Ok(match query.format.unwrap_or_default() {
        TelemetryFormat::Csv => {
            let disposition =
                HeaderValue::from_str(&format!("attachment; filename=\"session-{}.csv\"", row.id))
                    .map_err(|e| ApiError::Internal(format!("content-disposition: {e}")))?;
            (
                [
                    (
                        header::CONTENT_TYPE,
                        HeaderValue::from_static("text/csv; charset=utf-8"),
                    ),
                    (header::CONTENT_DISPOSITION, disposition),
                ],
                telemetry_csv(&rows),
            )
                .into_response()
        }
        TelemetryFormat::Json => AxumJson(telemetry_json(row.id, &rows)).into_response(),
    })
}
