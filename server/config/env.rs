//! The environment (`TESLACHARGE_…` variables), laid over the file.

use super::*;

/// The variables that are not per station, for the error that lists them.
pub(super) const ENV_KEYS: &[&str] = &[
    "LISTEN",
    "DB",
    "API__BODY_LIMIT_BYTES",
    "API__REQUEST_TIMEOUT_S",
    "API__CORS_ALLOWED_ORIGINS",
    "TELEMETRY__BATCH_INTERVAL_MS",
    "TELEMETRY__CAPACITY",
];

/// How a station's id is spelt in a variable's name.
pub(super) fn env_spelling(id: &StationId) -> String {
    id.as_str().to_ascii_uppercase().replace('-', "_")
}

pub(super) fn apply_env(raw: &mut RawConfig, env: &Env) -> Result<(), ConfigError> {
    for (var, value) in &env.vars {
        let err = |message: String| ConfigError::Env {
            var: var.clone(),
            message,
        };
        let key = var.strip_prefix(ENV_PREFIX).unwrap_or(var);
        match key {
            "LISTEN" => raw.listen = Some(Listen(parse_listen(value).map_err(err)?)),
            "DB" => raw.db = Some(DbPath(parse_db(value).map_err(err)?)),
            "API__BODY_LIMIT_BYTES" => {
                raw.api.body_limit_bytes =
                    Some(parse_int(value).and_then(BodyLimit::new).map_err(err)?);
            }
            "API__REQUEST_TIMEOUT_S" => {
                raw.api.request_timeout_s =
                    Some(parse_int(value).and_then(TimeoutSecs::new).map_err(err)?);
            }
            "API__CORS_ALLOWED_ORIGINS" => {
                let origins = value
                    .split(',')
                    .map(str::trim)
                    .filter(|s| !s.is_empty())
                    .map(parse_origin)
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(err)?;
                raw.api.cors_allowed_origins = Some(origins);
            }
            "TELEMETRY__BATCH_INTERVAL_MS" => {
                raw.telemetry.batch_interval_ms = Some(
                    parse_int(value)
                        .and_then(BatchIntervalMs::new)
                        .map_err(err)?,
                );
            }
            "TELEMETRY__CAPACITY" => {
                raw.telemetry.capacity = Some(
                    parse_int(value)
                        .and_then(ChannelCapacity::new)
                        .map_err(err)?,
                );
            }
            _ => {
                // The id sits between a fixed start and end, so an id that itself holds
                // `__` still reads right.
                let station = key.strip_prefix("STATIONS__");
                if let Some(spelt) = station.and_then(|k| k.strip_suffix("__ROBOT__HOST")) {
                    let host = parse_host(value).map_err(err)?;
                    override_robot_host(raw, spelt, host).map_err(err)?;
                } else if let Some(spelt) = station.and_then(|k| k.strip_suffix("__OCPP__PASSWORD"))
                {
                    let password = parse_password(value).map_err(err)?;
                    override_ocpp_password(raw, spelt, password).map_err(err)?;
                } else {
                    let known: Vec<String> = ENV_KEYS
                        .iter()
                        .map(|k| format!("{ENV_PREFIX}{k}"))
                        .collect();
                    return Err(err(format!(
                        "not a setting: the variables are {}, {ENV_PREFIX}STATIONS__<ID>__ROBOT__HOST and {ENV_PREFIX}STATIONS__<ID>__OCPP__PASSWORD",
                        known.join(", ")
                    )));
                }
            }
        }
    }
    Ok(())
}

pub(super) fn override_robot_host(
    raw: &mut RawConfig,
    spelt: &str,
    host: IpAddr,
) -> Result<(), String> {
    let station = spelt_station(raw, spelt)?;
    match &mut station.robot {
        Some(robot) => {
            robot.get_mut().host = Host(host);
            Ok(())
        }
        None => Err(format!(
            "station {:?} has no [stations.robot] to override",
            station.id().as_str()
        )),
    }
}

pub(super) fn override_ocpp_password(
    raw: &mut RawConfig,
    spelt: &str,
    password: String,
) -> Result<(), String> {
    let station = spelt_station(raw, spelt)?;
    match &mut station.ocpp {
        Some(ocpp) => {
            ocpp.password = Some(Password(password));
            Ok(())
        }
        None => Err(format!(
            "station {:?} has no [stations.ocpp] to give a password to",
            station.id().as_str()
        )),
    }
}

/// The one station whose id is spelt `spelt` in a variable's name.
fn spelt_station<'a>(raw: &'a mut RawConfig, spelt: &str) -> Result<&'a mut RawStation, String> {
    let matching: Vec<usize> = raw
        .stations
        .iter()
        .enumerate()
        .filter(|(_, s)| env_spelling(s.get_ref().id()) == spelt)
        .map(|(i, _)| i)
        .collect();
    match matching[..] {
        [one] => Ok(raw.stations[one].get_mut()),
        [] => {
            let ids: Vec<String> = raw
                .stations
                .iter()
                .map(|s| format!("{} ({})", s.get_ref().id(), env_spelling(s.get_ref().id())))
                .collect();
            let ids = if ids.is_empty() {
                "none".to_owned()
            } else {
                ids.join(", ")
            };
            Err(format!("no station's id is spelt {spelt} (ids: {ids})"))
        }
        [a, b, ..] => Err(format!(
            "{spelt} is ambiguous: stations {:?} and {:?} are both spelt so",
            raw.stations[a].get_ref().id().as_str(),
            raw.stations[b].get_ref().id().as_str()
        )),
    }
}
