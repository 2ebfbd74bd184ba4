//! The service's configuration: a TOML file, environment overrides and command-line
//! flags, parsed into validated types before anything starts.
//!
//! Precedence, lowest first: **defaults < file < environment < flags** (`serve --listen`,
//! `--db`; `--sim` adds the simulated station `sim-1`). [`ServiceConfig::load`] does the
//! first three, [`ServiceConfig::with_flags`] and [`ServiceConfig::with_sim_station`] the
//! rest. Nothing here opens a socket or the database: what comes out is values whose only
//! constructors checked them (a negative force limit or a port 0 never reaches the
//! supervisor), so `serve` can fail with one clear message before it starts a task.
//!
//! # The file
//!
//! Every key is optional except where marked; every table rejects keys it does not know,
//! so a typo is an error, not a silently ignored setting.
//!
//! ```toml
//! listen = "0.0.0.0:8080"        # default "127.0.0.1:8080"; an IP address and a port
//! db = "/data/teslacharge.db"    # default "teslacharge.db" (relative to the working directory)
//!
//! [api]
//! body_limit_bytes = 4194304     # default 4 MiB (a calibration upload of recordings); 1 to 256 MiB
//! request_timeout_s = 30         # default 30; 1 to 3600
//! cors_allowed_origins = []      # default none; origins as a browser sends them
//!
//! [telemetry]
//! batch_interval_ms = 100        # default 100; 1 to 60000 (what a crash can lose)
//! capacity = 8192                # default 8192 samples; 1 to 1048576
//!
//! [[stations]]                   # a real UR10 and FT-150
//! id = "bay-1"                   # required; 1 to 64 of A-Z a-z 0-9 _ -
//! queue_capacity = 4             # default 4; 1 to 64 sessions waiting
//! [stations.robot]
//! host = "192.168.1.10"          # required; an IP address
//! controller = "cb3"             # required; "cb3" (125 Hz) or "e_series" (500 Hz)
//! rtde_port = 30004              # default 30004
//! secondary_port = 30002         # default 30002 (the script upload)
//! dashboard_port = 29999         # default 29999
//! [stations.ft]
//! transport = "serial"           # required; "serial" or "urcap"
//! device = "/dev/ttyUSB0"        # serial only, required: an absolute path
//! [stations.evse]                # required: the AC charge controller (ESP32-EVSE map)
//! host = "192.168.1.20"          # required; an IP address
//! port = 502                     # default 502 (Modbus TCP)
//! unit = 1                       # default 1; 1 to 247
//! [stations.limits]              # all optional, defaults shown
//! max_force_n = 120.0            # (0, 150]: the FT-150's rated range
//! max_torque_nm = 12.0           # (0, 15]
//! move_timeout_s = 20.0          # (0, 600]
//! max_charge_s = 3600.0          # (0, 86400]
//! plug_in_retries = 4            # 0 to 5: back off and try again (improved mode only)
//!
//! [[stations]]                   # the same, its sensor through the Robotiq URCap
//! id = "bay-2"
//! [stations.robot]
//! host = "192.168.1.11"
//! controller = "e_series"
//! [stations.ft]
//! transport = "urcap"
//! host = "192.168.1.11"          # default: the robot's host
//! stream_port = 63351            # default 63351
//! command_port = 63350           # default 63350
//! [stations.evse]
//! host = "192.168.1.21"
//!
//! [[stations]]                   # the simulated station, in-process on loopback
//! id = "sim-2"
//! simulated = { controller = "e_series", ft = "serial" }
//! [stations.ocpp]                # any station: its OCPP 1.6J central system; none: no OCPP
//! url = "ws://192.168.1.2:8180/steve/websocket/CentralSystemService"  # required; ws:// or wss://
//! charge_point_id = "sim-2"      # default: the station's id (OCPP-J appends it to the URL)
//! password = "0123456789abcdef"  # default none; basic auth (OCPP security profile 1)
//! default_id_tag = "TESLACHARGE" # default "TESLACHARGE"; the tag of a session that names none
//! # ca_file = "csms-ca.pem"      # wss:// only: the CA the central system's certificate chains to
//! ```
//!
//! A station is either real (`[stations.robot]`, `[stations.ft]` and `[stations.evse]`) or simulated
//! (`simulated = { controller = "cb3" | "e_series", ft = "serial" | "urcap" | "both",
//! model = "FILE" }`, every key optional: CB3, serial and the identified model, like
//! `serve --sim`'s `sim-1`). `model` is a model file as `sim run --model` takes it
//! (`teslacharge sim model` prints one to start from; keys left out keep the identified
//! values); it is read and checked when the configuration loads, and an error names the
//! model file's line. The simulated
//! station's `ft` names the transports the way a real station's `transport` does
//! (`"urcap"` is what `sim serve --ft tcp` calls the URCap's TCP streams).
//!
//! Decisions the file format makes:
//!
//! * **Hosts are IP addresses**, not names: the supervisor connects to a [`RobotLink`]'s
//!   `IpAddr`, and a robot cell's controller has a fixed address; resolving a name at
//!   start would add a failure mode (DNS) to a safety-relevant connection.
//! * **Force and torque limits are bounded by the FT-150's rated range** (150 N,
//!   15 N·m), not by the controller's defaults (120 N, 12 N·m). The supervisor applies the
//!   lower of the station's limit and the parameter set's, so a station limit between the
//!   two only matters if an operator also raises the controller's. Above the rated range
//!   the sensor saturates and the abort could never trip, so such a limit is refused.
//! * **Time limits have upper bounds** (10 min per move, 24 h of charging): they become
//!   `Duration`s, and a larger number is almost surely milliseconds written as seconds.
//! * **Queues hold 1 to 64** sessions, the telemetry channel at most 2²⁰ samples (35 min
//!   at 500 Hz; tokio's bounded channels refuse, by panicking, capacities near
//!   `usize::MAX >> 3`).
//! * **CORS origins are written as a browser sends them** — `scheme://host[:port]`,
//!   lowercase, no path, no default port — because the comparison is by exact string:
//!   `"https://Example.com/"` would never match, so it is refused with the spelling that
//!   would. `"*"` is refused too: list the origins (the dashboard itself is served from the
//!   API's own origin and needs none).
//! * **Relative paths** (`db`, `simulated.model`) are relative to the working directory,
//!   as `--db` and `--model` are, not to the file.
//! * **An OCPP CA file is read when the configuration loads**, like a model file, so a
//!   missing or unreadable one stops `serve` at its line rather than failing every
//!   connection later; it is allowed only with a `wss://` URL, where it replaces the
//!   built-in (Mozilla) roots.
//!
//! # The environment
//!
//! A variable is `TESLACHARGE_` followed by the key path in capitals, its levels joined
//! by `__`:
//!
//! | variable | key |
//! |---|---|
//! | `TESLACHARGE_LISTEN` | `listen` |
//! | `TESLACHARGE_DB` | `db` |
//! | `TESLACHARGE_API__BODY_LIMIT_BYTES` | `api.body_limit_bytes` |
//! | `TESLACHARGE_API__REQUEST_TIMEOUT_S` | `api.request_timeout_s` |
//! | `TESLACHARGE_API__CORS_ALLOWED_ORIGINS` | `api.cors_allowed_origins`, comma-separated (empty: none) |
//! | `TESLACHARGE_TELEMETRY__BATCH_INTERVAL_MS` | `telemetry.batch_interval_ms` |
//! | `TESLACHARGE_TELEMETRY__CAPACITY` | `telemetry.capacity` |
//! | `TESLACHARGE_STATIONS__<ID>__ROBOT__HOST` | `stations[…].robot.host` of the station whose id, in capitals with `-` as `_`, is `<ID>` (`bay-1`: `BAY_1`) |
//! | `TESLACHARGE_STATIONS__<ID>__OCPP__PASSWORD` | `stations[…].ocpp.password` of that station (a secret: better out of the file) |
//!
//! Only these: they are what differs between two deployments of one file (where to
//! listen, where the data lives, which browser origins, and at one site the robot's
//! address and the central system's password), while a station's hardware (controller, ports, sensor) is a property of the
//! cell and belongs in the file. Any other `TESLACHARGE_` variable is an error, like an
//! unknown key in the file, so a misspelt override is not silently ignored; so is a
//! station variable that matches no station, or two (`bay-1` and `bay_1`). An empty value
//! is a value (and so an error for every key but the list of origins). An override of
//! the robot's host also moves the URCap's host when `ft.host` was left to default.
//!
//! [`Env`] holds the variables, so tests pass a map instead of changing the process's
//! environment.
//!
//! # Errors
//!
//! One [`ConfigError`], one line, naming where:
//!
//! ```text
//! station.toml:14:15: stations[1].limits.max_force_n: must be positive and finite, got -3
//! station.toml:3:1: api.body_limt_bytes: unknown field `body_limt_bytes`, expected one of …
//! environment variable TESLACHARGE_API__BODY_LIMIT_BYTES: must be an integer, got "64k"
//! ```
//!
//! The line and column are those of the value (or the key, for an unknown key); the key
//! path counts stations from 0. Syntax errors carry no key path. Errors found after
//! parsing (a duplicate id, a missing table, a key that does not belong with the chosen
//! transport) point at the key or table concerned.

use std::collections::BTreeMap;
use std::fmt;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use serde::de::{self, Deserializer};
use thiserror::Error;
use toml::Spanned;

use crate::devices::{ControllerKind, FtTransport};
use crate::drivers::ft::urcap;
use crate::sim::model::SocketModel;
use crate::store::WriterConfig;
use crate::supervisor::network::{self, NetworkConfig, TrustedCa};
use crate::supervisor::simulated::ModelFile;
use crate::supervisor::station::{
    EvseLink, FtLink, RobotLink, StationBackend, StationConfig, StationId, StationLimits,
};

mod env;
mod parse;
mod raw;
#[cfg(test)]
mod tests;
mod validate;

use env::*;
use parse::*;
use raw::*;
use validate::*;

/// Where the API listens when nothing says otherwise: loopback only, so a fresh start
/// exposes nothing to the network.
pub const DEFAULT_LISTEN: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 8080);

/// The database file when nothing says otherwise (relative to the working directory).
pub const DEFAULT_DB: &str = "teslacharge.db";

/// A station's queue when the file does not say (as [`StationConfig::simulated`]'s).
pub const DEFAULT_QUEUE_CAPACITY: usize = 4;
/// The id tag of a session that names none, sent to the station's OCPP central system.
pub const DEFAULT_ID_TAG: &str = "TESLACHARGE";

/// The station `serve --sim` adds.
pub const SIM_STATION_ID: &str = "sim-1";

/// What every environment override starts with.
pub const ENV_PREFIX: &str = "TESLACHARGE_";

/// A UR controller's RTDE port.
pub const DEFAULT_RTDE_PORT: u16 = 30004;
/// A UR controller's secondary interface (the script upload).
pub const DEFAULT_SECONDARY_PORT: u16 = 30002;
/// A UR controller's dashboard server.
pub const DEFAULT_DASHBOARD_PORT: u16 = 29999;
/// An EVSE's Modbus TCP port.
pub const DEFAULT_EVSE_PORT: u16 = 502;
/// An ESP32-EVSE's Modbus unit id as it ships.
pub const DEFAULT_EVSE_UNIT: u8 = 1;

/// The FT-150's rated force range (N): above it the reading saturates.
pub const FT150_FORCE_RANGE_N: f64 = 150.0;
/// The FT-150's rated torque range (N·m).
pub const FT150_TORQUE_RANGE_NM: f64 = 15.0;

/// The whole service, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceConfig {
    /// The API's address (port 0: any free port, printed on start).
    pub listen: SocketAddr,
    /// The SQLite file.
    pub db: PathBuf,
    /// HTTP settings.
    pub api: ApiSettings,
    /// The telemetry writer's batching.
    pub telemetry: WriterConfig,
    /// The stations, in the file's order; ids are unique.
    pub stations: Vec<StationConfig>,
}

impl Default for ServiceConfig {
    /// Listen on 127.0.0.1:8080, `teslacharge.db`, the API and telemetry defaults, no
    /// stations.
    fn default() -> Self {
        Self {
            listen: DEFAULT_LISTEN,
            db: PathBuf::from(DEFAULT_DB),
            api: ApiSettings::default(),
            telemetry: WriterConfig::default(),
            stations: Vec::new(),
        }
    }
}

/// The HTTP layer's settings, as plain values (the API converts them to its layers).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiSettings {
    /// The largest request body accepted (bytes); 1 to 256 MiB.
    pub body_limit_bytes: usize,
    /// The longest a request may take; 1 s to 1 h.
    pub request_timeout: Duration,
    /// Browser origins allowed by CORS; empty: none (same-origin only).
    pub cors_allowed_origins: Vec<CorsOrigin>,
}

impl Default for ApiSettings {
    /// 4 MiB (calibration uploads of recordings are the largest bodies: a 30 s recording
    /// at 100 Hz is about 250 kB), 30 s, no CORS origins.
    fn default() -> Self {
        Self {
            body_limit_bytes: 4 * 1024 * 1024,
            request_timeout: Duration::from_secs(30),
            cors_allowed_origins: Vec::new(),
        }
    }
}

/// A browser origin, `scheme://host[:port]`, exactly as a browser sends it in `Origin`
/// (so it can be compared byte for byte, and is a valid header value).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CorsOrigin(String);

impl CorsOrigin {
    /// Parses an origin: `http` or `https`, a lowercase host name, IPv4 address or
    /// bracketed IPv6 address, and a port unless it is the scheme's default.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] (without a file or position) saying what is wrong and, when the
    /// origin only has the wrong spelling, the right one.
    pub fn parse(s: &str) -> Result<Self, ConfigError> {
        parse_origin(s).map_err(|message| ConfigError::Invalid {
            file: None,
            position: None,
            key: None,
            message,
        })
    }

    /// The origin.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for CorsOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// The `TESLACHARGE_` variables of an environment, for [`ServiceConfig::load`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Env {
    vars: BTreeMap<String, String>,
}

impl Env {
    /// No variables.
    #[must_use]
    pub fn empty() -> Self {
        Self::default()
    }

    /// The process's `TESLACHARGE_` variables.
    ///
    /// # Errors
    /// [`ConfigError::Env`] for one whose value is not UTF-8.
    pub fn from_process() -> Result<Self, ConfigError> {
        let mut vars = BTreeMap::new();
        for (name, value) in std::env::vars_os() {
            // A name that is not UTF-8 cannot be one of ours.
            let Some(name) = name.to_str() else { continue };
            if !name.starts_with(ENV_PREFIX) {
                continue;
            }
            let value = value.into_string().map_err(|_| ConfigError::Env {
                var: name.to_owned(),
                message: "is not valid UTF-8".to_owned(),
            })?;
            vars.insert(name.to_owned(), value);
        }
        Ok(Self { vars })
    }

    /// These variables (those without the `TESLACHARGE_` prefix are left out, as
    /// [`Env::from_process`] leaves them out).
    pub fn from_pairs<I, K, V>(pairs: I) -> Self
    where
        I: IntoIterator<Item = (K, V)>,
        K: Into<String>,
        V: Into<String>,
    {
        let vars = pairs
            .into_iter()
            .map(|(k, v)| (k.into(), v.into()))
            .filter(|(k, _)| k.starts_with(ENV_PREFIX))
            .collect();
        Self { vars }
    }
}

/// Where in the text something is (1-based; the column counts characters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Position {
    /// The line.
    pub line: usize,
    /// The column.
    pub column: usize,
}

/// What is wrong with a configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("{}: cannot read the configuration: {source}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not TOML, or a key or value in it is wrong.
    #[error("{}{message}", at(.file.as_deref(), *.position, .key.as_deref()))]
    Invalid {
        /// The file, when the text came from one.
        file: Option<PathBuf>,
        /// Where in the text, when known.
        position: Option<Position>,
        /// The key path (`stations[1].limits.max_force_n`), when there is one.
        key: Option<String>,
        /// What is wrong.
        message: String,
    },
    /// An environment override is wrong.
    #[error("environment variable {var}: {message}")]
    Env {
        /// The variable.
        var: String,
        /// What is wrong.
        message: String,
    },
    /// A command-line flag is wrong or clashes with the configuration.
    #[error("{flag}: {message}")]
    Flag {
        /// The flag (`--db`, `--sim`).
        flag: &'static str,
        /// What is wrong.
        message: String,
    },
}

/// `FILE:LINE:COL: KEY: `, each part when known.
fn at(file: Option<&Path>, position: Option<Position>, key: Option<&str>) -> String {
    let mut out = String::new();
    if let Some(file) = file {
        out.push_str(&file.display().to_string());
    }
    if let Some(Position { line, column }) = position {
        if !out.is_empty() {
            out.push(':');
        }
        out.push_str(&format!("{line}:{column}"));
    }
    if !out.is_empty() {
        out.push_str(": ");
    }
    if let Some(key) = key {
        out.push_str(key);
        out.push_str(": ");
    }
    out
}

impl ServiceConfig {
    /// Defaults, then `file` (when given), then the environment's overrides.
    ///
    /// # Errors
    /// [`ConfigError::Read`] when the file cannot be read, [`ConfigError::Invalid`] for
    /// its content, [`ConfigError::Env`] for an override.
    pub fn load(file: Option<&Path>, env: &Env) -> Result<Self, ConfigError> {
        match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
                    path: path.to_owned(),
                    source,
                })?;
                Self::parse(&text, Some(path), env)
            }
            None => Self::parse("", None, env),
        }
    }

    /// Defaults, then the TOML `text`, then the environment's overrides. `file` only
    /// names the text's origin in errors.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for the text, [`ConfigError::Env`] for an override.
    pub fn parse(text: &str, file: Option<&Path>, env: &Env) -> Result<Self, ConfigError> {
        let src = Source { text, file };
        let mut raw = src.deserialize()?;
        // Before the environment: a per-station variable must find one station.
        src.check_unique_ids(&raw)?;
        apply_env(&mut raw, env)?;
        src.resolve(raw)
    }

    /// The command line's `--listen` and `--db`, over everything else.
    ///
    /// # Errors
    /// [`ConfigError::Flag`] for an empty `--db`.
    pub fn with_flags(
        mut self,
        listen: Option<SocketAddr>,
        db: Option<PathBuf>,
    ) -> Result<Self, ConfigError> {
        if let Some(listen) = listen {
            self.listen = listen;
        }
        if let Some(db) = db {
            if db.as_os_str().is_empty() {
                return Err(ConfigError::Flag {
                    flag: "--db",
                    message: "must not be empty".to_owned(),
                });
            }
            self.db = db;
        }
        Ok(self)
    }

    /// Connects the simulated station `sim-1` to the OCPP central system at `url` as
    /// charge point `sim-1`, as `serve --sim --ocpp-url URL` does.
    ///
    /// # Errors
    /// [`ConfigError::Flag`] for a URL that is not one, or with no `sim-1` station.
    pub fn with_sim_ocpp(mut self, url: &str) -> Result<Self, ConfigError> {
        let flag_error = |message: String| ConfigError::Flag {
            flag: "--ocpp-url",
            message,
        };
        let url = parse_ocpp_url(url).map_err(flag_error)?;
        let station = self
            .stations
            .iter_mut()
            .find(|s| s.id.as_str() == SIM_STATION_ID)
            .ok_or_else(|| {
                flag_error(
                    "connects the simulated station --sim adds: give --sim too (a configured \
                     station takes [stations.ocpp] instead)"
                        .to_owned(),
                )
            })?;
        station.network = Some(NetworkConfig {
            url,
            charge_point_id: SIM_STATION_ID.to_owned(),
            password: None,
            default_id_tag: DEFAULT_ID_TAG.to_owned(),
            trusted_ca: None,
        });
        Ok(self)
    }

    /// Adds the simulated station `sim-1` ([`StationConfig::simulated`]), as `--sim`
    /// does.
    ///
    /// # Errors
    /// [`ConfigError::Flag`] when a configured station is already called `sim-1`.
    pub fn with_sim_station(mut self) -> Result<Self, ConfigError> {
        let flag_error = |message: String| ConfigError::Flag {
            flag: "--sim",
            message,
        };
        let id = StationId::parse(SIM_STATION_ID).map_err(|e| flag_error(e.to_string()))?;
        if self.stations.iter().any(|s| s.id == id) {
            return Err(flag_error(format!(
                "adds the station {SIM_STATION_ID:?}, but the configuration already has one \
                 of that id: rename it, or drop --sim"
            )));
        }
        self.stations.push(StationConfig::simulated(id));
        Ok(self)
    }
}
