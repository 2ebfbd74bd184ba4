//! The file as written: every optional key an `Option`, so the environment can be laid
//! over it before defaults are filled in; spans kept where a later check needs a line.

use super::*;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawConfig {
    pub(super) listen: Option<Listen>,
    pub(super) db: Option<DbPath>,
    #[serde(default)]
    pub(super) api: RawApi,
    #[serde(default)]
    pub(super) telemetry: RawTelemetry,
    #[serde(default)]
    pub(super) stations: Vec<Spanned<RawStation>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawApi {
    pub(super) body_limit_bytes: Option<BodyLimit>,
    pub(super) request_timeout_s: Option<TimeoutSecs>,
    pub(super) cors_allowed_origins: Option<Vec<CorsOrigin>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTelemetry {
    pub(super) batch_interval_ms: Option<BatchIntervalMs>,
    pub(super) capacity: Option<ChannelCapacity>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStation {
    pub(super) id: Spanned<IdField>,
    pub(super) queue_capacity: Option<QueueCapacity>,
    pub(super) robot: Option<Spanned<RawRobot>>,
    pub(super) ft: Option<Spanned<RawFt>>,
    pub(super) evse: Option<Spanned<RawEvse>>,
    pub(super) simulated: Option<Spanned<RawSim>>,
    #[serde(default)]
    pub(super) limits: RawLimits,
    pub(super) ocpp: Option<RawOcpp>,
}

impl RawStation {
    pub(super) fn id(&self) -> &StationId {
        &self.id.get_ref().0
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRobot {
    pub(super) host: Host,
    pub(super) controller: Controller,
    pub(super) rtde_port: Option<Port>,
    pub(super) secondary_port: Option<Port>,
    pub(super) dashboard_port: Option<Port>,
}

/// Flat rather than an enum tagged by `transport`: serde buffers a tagged enum's content,
/// which would lose the line of a bad value inside it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFt {
    pub(super) transport: Transport,
    pub(super) device: Option<Spanned<DevicePath>>,
    pub(super) host: Option<Spanned<Host>>,
    pub(super) stream_port: Option<Spanned<Port>>,
    pub(super) command_port: Option<Spanned<Port>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawEvse {
    pub(super) host: Host,
    pub(super) port: Option<Port>,
    pub(super) unit: Option<UnitId>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSim {
    pub(super) controller: Option<Controller>,
    pub(super) ft: Option<SimFt>,
    pub(super) model: Option<Spanned<ModelPath>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLimits {
    pub(super) max_force_n: Option<ForceLimit>,
    pub(super) max_torque_nm: Option<TorqueLimit>,
    pub(super) move_timeout_s: Option<MoveTimeout>,
    pub(super) max_charge_s: Option<ChargeLimit>,
    pub(super) plug_in_retries: Option<Retries>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawOcpp {
    pub(super) url: OcppUrl,
    pub(super) charge_point_id: Option<ChargePointId>,
    pub(super) password: Option<Password>,
    pub(super) default_id_tag: Option<IdTagField>,
    pub(super) ca_file: Option<Spanned<CaPath>>,
}
