//! From the raw file (with the environment laid over it) to the validated types.

use super::*;

/// The text being parsed, for turning spans into lines.
pub(super) struct Source<'a> {
    pub(super) text: &'a str,
    pub(super) file: Option<&'a Path>,
}

impl Source<'_> {
    pub(super) fn deserialize(&self) -> Result<RawConfig, ConfigError> {
        let de = toml::Deserializer::parse(self.text).map_err(|e| self.toml_error(&e, None))?;
        serde_path_to_error::deserialize(de).map_err(|e| {
            let key = key_path(e.path());
            self.toml_error(e.inner(), key)
        })
    }

    pub(super) fn toml_error(&self, e: &toml::de::Error, key: Option<String>) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.map(Path::to_owned),
            position: e.span().map(|s| self.position(s.start)),
            key,
            message: e.message().trim().replace('\n', "; "),
        }
    }

    pub(super) fn error(&self, span: Range<usize>, key: String, message: String) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.map(Path::to_owned),
            position: Some(self.position(span.start)),
            key: Some(key),
            message,
        }
    }

    /// The 1-based line and column (in characters) of a byte offset.
    pub(super) fn position(&self, offset: usize) -> Position {
        let mut offset = offset.min(self.text.len());
        while !self.text.is_char_boundary(offset) {
            offset -= 1;
        }
        let before = &self.text[..offset];
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        Position {
            line: before.matches('\n').count() + 1,
            column: before[line_start..].chars().count() + 1,
        }
    }

    pub(super) fn line(&self, offset: usize) -> usize {
        self.position(offset).line
    }

    /// Station ids are unique: the second of two is the error, naming the first.
    pub(super) fn check_unique_ids(&self, raw: &RawConfig) -> Result<(), ConfigError> {
        let mut seen: BTreeMap<&StationId, (usize, usize)> = BTreeMap::new();
        for (i, station) in raw.stations.iter().enumerate() {
            let id_span = station.get_ref().id.span();
            let id = station.get_ref().id();
            if let Some((first, line)) = seen.get(id) {
                return Err(self.error(
                    id_span,
                    format!("stations[{i}].id"),
                    format!(
                        "duplicate station id {:?}: stations[{first}] (line {line}) has it too",
                        id.as_str()
                    ),
                ));
            }
            seen.insert(id, (i, self.line(id_span.start)));
        }
        Ok(())
    }

    pub(super) fn resolve(&self, raw: RawConfig) -> Result<ServiceConfig, ConfigError> {
        let defaults = ServiceConfig::default();
        let api_defaults = ApiSettings::default();
        let writer_defaults = WriterConfig::default();
        let api = ApiSettings {
            body_limit_bytes: raw
                .api
                .body_limit_bytes
                .map_or(api_defaults.body_limit_bytes, |b| b.0),
            request_timeout: raw
                .api
                .request_timeout_s
                .map_or(api_defaults.request_timeout, |t| Duration::from_secs(t.0)),
            cors_allowed_origins: raw.api.cors_allowed_origins.unwrap_or_default(),
        };
        let telemetry = WriterConfig {
            batch_interval: raw
                .telemetry
                .batch_interval_ms
                .map_or(writer_defaults.batch_interval, |b| {
                    Duration::from_millis(b.0)
                }),
            capacity: raw
                .telemetry
                .capacity
                .map_or(writer_defaults.capacity, |c| c.0),
            ..writer_defaults
        };
        let stations = raw
            .stations
            .into_iter()
            .enumerate()
            .map(|(i, station)| {
                let span = station.span();
                self.station(i, span, station.into_inner())
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ServiceConfig {
            listen: raw.listen.map_or(defaults.listen, |l| l.0),
            db: raw.db.map_or(defaults.db, |d| d.0),
            api,
            telemetry,
            stations,
        })
    }

    /// A simulated station's model file, read and checked now so that `serve` refuses a
    /// bad one before it starts (naming the model file's line, as `sim run --model`
    /// does).
    pub(super) fn model_file(
        &self,
        path: &Spanned<ModelPath>,
        key: String,
    ) -> Result<ModelFile, ConfigError> {
        let file = &path.get_ref().0;
        let text = std::fs::read_to_string(file).map_err(|e| {
            self.error(
                path.span(),
                key.clone(),
                format!("cannot read {}: {e}", file.display()),
            )
        })?;
        SocketModel::from_toml(&text)
            .map_err(|e| self.error(path.span(), key, format!("{}: {e}", file.display())))?;
        Ok(ModelFile {
            path: file.clone(),
            text: text.into(),
        })
    }

    /// A station's `[stations.ocpp]`; its CA file read and checked now.
    fn network(
        &self,
        i: usize,
        id: &StationId,
        raw: RawOcpp,
    ) -> Result<NetworkConfig, ConfigError> {
        let key = |k: &str| format!("stations[{i}].ocpp.{k}");
        let url = raw.url.0;
        let trusted_ca = match raw.ca_file {
            None => None,
            Some(path) if !url.starts_with("wss://") => {
                return Err(self.error(
                    path.span(),
                    key("ca_file"),
                    format!("is for a wss:// url; {url:?} is not one"),
                ));
            }
            Some(path) => {
                let file = &path.get_ref().0;
                let pem = std::fs::read(file).map_err(|e| {
                    self.error(
                        path.span(),
                        key("ca_file"),
                        format!("cannot read {}: {e}", file.display()),
                    )
                })?;
                network::check_pem(&pem).map_err(|e| {
                    self.error(
                        path.span(),
                        key("ca_file"),
                        format!("{}: {e}", file.display()),
                    )
                })?;
                Some(TrustedCa {
                    path: file.clone(),
                    pem: pem.into(),
                })
            }
        };
        Ok(NetworkConfig {
            url,
            charge_point_id: raw
                .charge_point_id
                .map_or_else(|| id.as_str().to_owned(), |c| c.0),
            password: raw.password.map(|p| p.0),
            default_id_tag: raw
                .default_id_tag
                .map_or_else(|| DEFAULT_ID_TAG.to_owned(), |t| t.0),
            trusted_ca,
        })
    }

    pub(super) fn station(
        &self,
        i: usize,
        span: Range<usize>,
        raw: RawStation,
    ) -> Result<StationConfig, ConfigError> {
        let key = |k: &str| format!("stations[{i}].{k}");
        let backend = match (raw.robot, raw.ft, raw.simulated) {
            (Some(robot), Some(ft), None) => {
                let Some(evse) = raw.evse else {
                    return Err(self.error(
                        robot.span(),
                        key("evse"),
                        "missing: a station with [stations.robot] needs [stations.evse], the \
                         charge controller it charges through (host, port = 502, unit = 1)"
                            .to_owned(),
                    ));
                };
                let evse = evse.into_inner();
                let evse = EvseLink {
                    host: evse.host.0,
                    port: evse.port.map_or(DEFAULT_EVSE_PORT, |p| p.0),
                    unit: evse.unit.map_or(DEFAULT_EVSE_UNIT, |u| u.0),
                };
                self.real(i, robot.get_ref(), ft, evse)?
            }
            (None, None, Some(sim)) => {
                if let Some(evse) = &raw.evse {
                    return Err(self.error(
                        evse.span(),
                        key("evse"),
                        "a simulated station's EVSE is simulated with it: drop [stations.evse], \
                         or drop `simulated`"
                            .to_owned(),
                    ));
                }
                let sim = sim.into_inner();
                let model = match sim.model {
                    Some(path) => Some(self.model_file(&path, key("simulated.model"))?),
                    None => None,
                };
                StationBackend::Simulated {
                    kind: sim.controller.map_or(ControllerKind::Cb3, Into::into),
                    ft: sim.ft.map_or(FtTransport::Serial, Into::into),
                    model,
                }
            }
            (Some(robot), _, Some(_)) => {
                return Err(self.error(
                    robot.span(),
                    key("robot"),
                    "a simulated station has no [stations.robot]: drop it, or drop `simulated`"
                        .to_owned(),
                ));
            }
            (None, Some(ft), Some(_)) => {
                return Err(self.error(
                    ft.span(),
                    key("ft"),
                    "a simulated station's sensor is `simulated.ft`: drop [stations.ft], or drop \
                     `simulated`"
                        .to_owned(),
                ));
            }
            (Some(robot), None, None) => {
                return Err(self.error(
                    robot.span(),
                    key("ft"),
                    "missing: a station with [stations.robot] needs [stations.ft] for its sensor"
                        .to_owned(),
                ));
            }
            (None, Some(ft), None) => {
                return Err(self.error(
                    ft.span(),
                    key("robot"),
                    "missing: a station with [stations.ft] needs [stations.robot]".to_owned(),
                ));
            }
            (None, None, None) => {
                return Err(self.error(
                    span,
                    format!("stations[{i}]"),
                    "needs [stations.robot] and [stations.ft], or `simulated = { … }`".to_owned(),
                ));
            }
        };
        let defaults = StationLimits::default();
        let limits = StationLimits {
            max_force_n: raw.limits.max_force_n.map_or(defaults.max_force_n, |v| v.0),
            max_torque_nm: raw
                .limits
                .max_torque_nm
                .map_or(defaults.max_torque_nm, |v| v.0),
            move_timeout_s: raw
                .limits
                .move_timeout_s
                .map_or(defaults.move_timeout_s, |v| v.0),
            max_charge_s: raw
                .limits
                .max_charge_s
                .map_or(defaults.max_charge_s, |v| v.0),
            plug_in_retries: raw
                .limits
                .plug_in_retries
                .map_or(defaults.plug_in_retries, |v| v.0),
        };
        let id = raw.id.into_inner().0;
        Ok(StationConfig {
            backend,
            queue_capacity: raw.queue_capacity.map_or(DEFAULT_QUEUE_CAPACITY, |q| q.0),
            limits,
            network: raw.ocpp.map(|o| self.network(i, &id, o)).transpose()?,
            id,
        })
    }

    pub(super) fn real(
        &self,
        i: usize,
        robot: &RawRobot,
        ft: Spanned<RawFt>,
        evse: EvseLink,
    ) -> Result<StationBackend, ConfigError> {
        let key = |k: &str| format!("stations[{i}].ft.{k}");
        let ft_span = ft.span();
        let ft = ft.into_inner();
        let host = robot.host.0;
        let robot = RobotLink {
            host,
            rtde_port: robot.rtde_port.map_or(DEFAULT_RTDE_PORT, |p| p.0),
            secondary_port: robot.secondary_port.map_or(DEFAULT_SECONDARY_PORT, |p| p.0),
            dashboard_port: robot.dashboard_port.map_or(DEFAULT_DASHBOARD_PORT, |p| p.0),
            kind: robot.controller.into(),
        };
        let ft = match ft.transport {
            Transport::Serial => {
                let urcap_only = [
                    ("host", ft.host.as_ref().map(Spanned::span)),
                    ("stream_port", ft.stream_port.as_ref().map(Spanned::span)),
                    ("command_port", ft.command_port.as_ref().map(Spanned::span)),
                ];
                if let Some((name, span)) = urcap_only
                    .into_iter()
                    .find_map(|(name, span)| span.map(|s| (name, s)))
                {
                    return Err(self.error(
                        span,
                        key(name),
                        "only for transport = \"urcap\"".to_owned(),
                    ));
                }
                let device = ft.device.ok_or_else(|| {
                    self.error(
                        ft_span.clone(),
                        key("device"),
                        "missing: transport = \"serial\" needs the device, e.g. \"/dev/ttyUSB0\""
                            .to_owned(),
                    )
                })?;
                FtLink::Serial {
                    device: device.into_inner().0,
                }
            }
            Transport::Urcap => {
                if let Some(device) = &ft.device {
                    return Err(self.error(
                        device.span(),
                        key("device"),
                        "only for transport = \"serial\"".to_owned(),
                    ));
                }
                FtLink::Urcap {
                    host: ft.host.map_or(host, |h| h.into_inner().0),
                    stream_port: ft
                        .stream_port
                        .map_or(urcap::STREAM_PORT, |p| p.into_inner().0),
                    command_port: ft
                        .command_port
                        .map_or(urcap::COMMAND_PORT, |p| p.into_inner().0),
                }
            }
        };
        Ok(StationBackend::Real { robot, ft, evse })
    }
}

/// The key path of a serde_path_to_error path: `stations[1].limits.max_force_n`. The
/// private keys through which toml hands out spans are left out.
pub(super) fn key_path(path: &serde_path_to_error::Path) -> Option<String> {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for segment in path {
        match segment {
            Segment::Seq { index } => out.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => {
                if key.starts_with("$__") {
                    continue;
                }
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(key);
            }
            Segment::Unknown => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push('?');
            }
        }
    }
    (!out.is_empty()).then_some(out)
}
