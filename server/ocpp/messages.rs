//! The OCPP 1.6J messages the station sends and answers, as serde types whose JSON is
//! what the official 1.6 JSON schemas describe: camelCase fields, the spec's enumeration
//! values spelt as it spells them, `CiString` lengths enforced by the type.
//!
//! Why our own types and not a crate's: `rust-ocpp`'s 1.6 types need `jsonschema`,
//! which brings an HTTP client and about 300 crates into every build of the service,
//! for messages that fit in this file. The judge of these types is not this file but a
//! central system that is not ours: the interop test's Python `ocpp` central system
//! validates every message the station sends, and every answer it gives, against the
//! official schemas.
//!
//! Pure: values in, JSON out; a time is the RFC 3339 text the caller gives.

use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;

use super::frame::ErrorCode;

/// A string of at most `N` characters (the spec's `CiStringNType`).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
#[serde(transparent)]
pub struct CiString<const N: usize>(String);

/// A string longer than its type allows.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("at most {max} characters, got {got}")]
pub struct TooLong {
    /// The type's limit.
    pub max: usize,
    /// The string's length.
    pub got: usize,
}

impl<const N: usize> CiString<N> {
    /// The string, if it fits.
    ///
    /// # Errors
    /// [`TooLong`].
    pub fn new(s: impl Into<String>) -> Result<Self, TooLong> {
        let s = s.into();
        let got = s.chars().count();
        if got > N {
            return Err(TooLong { max: N, got });
        }
        Ok(Self(s))
    }

    /// The string cut to `N` characters (for text of our own, such as a fault's
    /// sentence in a status's `info`).
    #[must_use]
    pub fn truncated(s: &str) -> Self {
        Self(s.chars().take(N).collect())
    }

    /// The string.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl<'de, const N: usize> Deserialize<'de> for CiString<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::new(s).map_err(|e| D::Error::custom(format!("string too long: {e}")))
    }
}

/// An id tag (`IdToken`, CiString20).
pub type IdTag = CiString<20>;

// ---------------------------------------------------------------------------------------
// Sent by the charge point.

/// `BootNotification.req`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct BootNotification {
    /// CiString20.
    pub charge_point_vendor: CiString<20>,
    /// CiString20.
    pub charge_point_model: CiString<20>,
    /// CiString25.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub charge_point_serial_number: Option<CiString<25>>,
    /// CiString50.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub firmware_version: Option<CiString<50>>,
}

/// `RegistrationStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RegistrationStatus {
    /// Registered: go on.
    Accepted,
    /// Not yet: boot again after `interval`; answer the central system meanwhile.
    Pending,
    /// Refused: send nothing, boot again after `interval`.
    Rejected,
}

/// `BootNotification.conf`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct BootNotificationConf {
    /// Registered or not.
    pub status: RegistrationStatus,
    /// The central system's clock.
    pub current_time: String,
    /// Accepted: the heartbeat interval; otherwise when to boot again (s).
    pub interval: i64,
}

/// `Heartbeat.conf` (the request is `{}`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct HeartbeatConf {
    /// The central system's clock.
    pub current_time: String,
}

/// `ChargePointStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChargePointStatus {
    /// Free for a new car.
    Available,
    /// A session accepted: the robot is on its way, or the plug is in and charging has
    /// not begun.
    Preparing,
    /// Energy flows.
    Charging,
    /// The car does not ask for power.
    #[serde(rename = "SuspendedEV")]
    SuspendedEv,
    /// The station does not offer power.
    #[serde(rename = "SuspendedEVSE")]
    SuspendedEvse,
    /// The transaction ended; the plug is still in or coming out.
    Finishing,
    /// Reserved (not used: the station takes no reservations).
    Reserved,
    /// Out of service: locked after an interrupted session, or made inoperative.
    Unavailable,
    /// A fault.
    Faulted,
}

/// `ChargePointErrorCode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ChargePointErrorCode {
    /// The connector's lock (for us: the robot's hold of the plug) failed.
    ConnectorLockFailure,
    /// The car's side of the pilot.
    #[serde(rename = "EVCommunicationError")]
    EvCommunicationError,
    /// A ground fault.
    GroundFailure,
    /// High temperature.
    HighTemperature,
    /// Internal error.
    InternalError,
    /// The reader of id tags.
    LocalListConflict,
    /// No error.
    NoError,
    /// Other.
    OtherError,
    /// Over current.
    OverCurrentFailure,
    /// Over voltage.
    OverVoltage,
    /// The power meter.
    PowerMeterFailure,
    /// The power switch (contactor).
    PowerSwitchFailure,
    /// The id tag reader.
    ReaderFailure,
    /// Reset failed.
    ResetFailure,
    /// Under voltage.
    UnderVoltage,
    /// Weak signal.
    WeakSignal,
}

/// `StatusNotification.req`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct StatusNotification {
    /// 0: the charge point; 1: its connector.
    pub connector_id: u32,
    /// The error, or `NoError`.
    pub error_code: ChargePointErrorCode,
    /// The station's own words (CiString50).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub info: Option<CiString<50>>,
    /// The status.
    pub status: ChargePointStatus,
    /// When it took this status.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timestamp: Option<String>,
}

/// `AuthorizationStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum AuthorizationStatus {
    /// May charge.
    Accepted,
    /// Blocked.
    Blocked,
    /// Expired.
    Expired,
    /// Unknown or not allowed.
    Invalid,
    /// Already in another transaction.
    ConcurrentTx,
}

/// `IdTagInfo`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct IdTagInfo {
    /// Whether the tag may charge.
    pub status: AuthorizationStatus,
    /// Until when a cached acceptance holds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expiry_date: Option<String>,
    /// The tag's group.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parent_id_tag: Option<IdTag>,
}

/// `Authorize.req`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Authorize {
    /// The tag.
    pub id_tag: IdTag,
}

/// `Authorize.conf`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct AuthorizeConf {
    /// The answer.
    pub id_tag_info: IdTagInfo,
}

/// `StartTransaction.req`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct StartTransaction {
    /// The connector (1).
    pub connector_id: u32,
    /// Who charges.
    pub id_tag: IdTag,
    /// The meter's register at the start (Wh).
    pub meter_start: i64,
    /// When.
    pub timestamp: String,
}

/// `StartTransaction.conf`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct StartTransactionConf {
    /// Whether the tag may charge.
    pub id_tag_info: IdTagInfo,
    /// The central system's id of the transaction.
    pub transaction_id: i64,
}

/// `Reason` (why a transaction stopped).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    /// An emergency stop.
    EmergencyStop,
    /// The cable left the car.
    #[serde(rename = "EVDisconnected")]
    EvDisconnected,
    /// A hard reset.
    HardReset,
    /// Stopped at the station, on the user's request or the station's own target.
    Local,
    /// Another reason.
    Other,
    /// The station lost power (found on restart).
    PowerLoss,
    /// A reboot.
    Reboot,
    /// RemoteStopTransaction.
    Remote,
    /// A soft reset.
    SoftReset,
    /// UnlockConnector.
    UnlockCommand,
    /// The tag was refused.
    DeAuthorized,
}

/// `ReadingContext`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ReadingContext {
    /// At the transaction's start.
    #[serde(rename = "Transaction.Begin")]
    TransactionBegin,
    /// At its end.
    #[serde(rename = "Transaction.End")]
    TransactionEnd,
    /// Sampled during it.
    #[serde(rename = "Sample.Periodic")]
    SamplePeriodic,
    /// Asked for by TriggerMessage.
    Trigger,
}

/// `Measurand`, the ones the station reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Measurand {
    /// The meter's register (Wh).
    #[serde(rename = "Energy.Active.Import.Register")]
    EnergyActiveImportRegister,
    /// Active power (W).
    #[serde(rename = "Power.Active.Import")]
    PowerActiveImport,
    /// Current per phase (A).
    #[serde(rename = "Current.Import")]
    CurrentImport,
    /// State of charge (%).
    #[serde(rename = "SoC")]
    Soc,
}

/// `Phase`, the ones the station reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// L1.
    L1,
    /// L2.
    L2,
    /// L3.
    L3,
}

/// `UnitOfMeasure`, the ones the station reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Unit {
    /// Wh.
    Wh,
    /// W.
    W,
    /// A.
    A,
    /// %.
    Percent,
}

/// `SampledValue`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct SampledValue {
    /// The value, as text.
    pub value: String,
    /// Why it was read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub context: Option<ReadingContext>,
    /// What.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measurand: Option<Measurand>,
    /// Which phase.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phase: Option<Phase>,
    /// In what.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub unit: Option<Unit>,
}

/// `MeterValue`: the values read at one time.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct MeterValue {
    /// When.
    pub timestamp: String,
    /// What.
    pub sampled_value: Vec<SampledValue>,
}

/// What the station's meter (and a simulated car) read at one time.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    /// When (RFC 3339).
    pub timestamp: String,
    /// The meter's register (Wh).
    pub register_wh: u32,
    /// Active power (W).
    pub power_w: Option<f64>,
    /// Current per phase (A).
    pub current_a: Option<[f64; 3]>,
    /// State of charge (%), when the car tells it.
    pub soc_pct: Option<f64>,
}

impl Reading {
    /// As a `MeterValue`: the register, the power, each phase's current, the state of
    /// charge, with `context`.
    #[must_use]
    pub fn meter_value(&self, context: ReadingContext) -> MeterValue {
        let sample = |value: String, measurand, unit, phase| SampledValue {
            value,
            context: Some(context),
            measurand: Some(measurand),
            phase,
            unit: Some(unit),
        };
        let mut values = vec![sample(
            self.register_wh.to_string(),
            Measurand::EnergyActiveImportRegister,
            Unit::Wh,
            None,
        )];
        if let Some(w) = self.power_w {
            values.push(sample(
                format!("{w:.0}"),
                Measurand::PowerActiveImport,
                Unit::W,
                None,
            ));
        }
        if let Some(a) = self.current_a {
            for (phase, amps) in [Phase::L1, Phase::L2, Phase::L3].into_iter().zip(a) {
                values.push(sample(
                    format!("{amps:.2}"),
                    Measurand::CurrentImport,
                    Unit::A,
                    Some(phase),
                ));
            }
        }
        if let Some(soc) = self.soc_pct {
            values.push(sample(
                format!("{soc:.1}"),
                Measurand::Soc,
                Unit::Percent,
                None,
            ));
        }
        MeterValue {
            timestamp: self.timestamp.clone(),
            sampled_value: values,
        }
    }
}

/// `MeterValues.req`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct MeterValues {
    /// The connector (1).
    pub connector_id: u32,
    /// The transaction they belong to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transaction_id: Option<i64>,
    /// The readings.
    pub meter_value: Vec<MeterValue>,
}

/// `StopTransaction.req`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct StopTransaction {
    /// Who stopped it, when known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub id_tag: Option<IdTag>,
    /// The meter's register at the end (Wh).
    pub meter_stop: i64,
    /// When.
    pub timestamp: String,
    /// The central system's id of the transaction.
    pub transaction_id: i64,
    /// Why.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<StopReason>,
    /// The transaction's meter data (its begin and end).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub transaction_data: Option<Vec<MeterValue>>,
}

// ---------------------------------------------------------------------------------------
// Sent by the central system, and our answers.

/// `RemoteStartTransaction.req`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct RemoteStartTransaction {
    /// The connector (only 1 exists).
    #[serde(default)]
    pub connector_id: Option<u32>,
    /// Who charges.
    pub id_tag: IdTag,
    /// A charging profile (not supported: a start that carries one is rejected).
    #[serde(default)]
    pub charging_profile: Option<Value>,
}

/// `RemoteStopTransaction.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct RemoteStopTransaction {
    /// The transaction.
    pub transaction_id: i64,
}

/// `RemoteStartStopStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum RemoteStartStopStatus {
    /// Done or under way.
    Accepted,
    /// Refused.
    Rejected,
}

/// `AvailabilityType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum AvailabilityType {
    /// Out of service.
    Inoperative,
    /// In service.
    Operative,
}

/// `ChangeAvailability.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct ChangeAvailability {
    /// 0: the charge point; 1: its connector (the same thing here).
    pub connector_id: u32,
    /// To what.
    #[serde(rename = "type")]
    pub kind: AvailabilityType,
}

/// `AvailabilityStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum AvailabilityStatus {
    /// Done.
    Accepted,
    /// Refused.
    Rejected,
    /// After the session in progress.
    Scheduled,
}

/// `ResetType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum ResetType {
    /// Hard.
    Hard,
    /// Soft.
    Soft,
}

/// `Reset.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct Reset {
    /// Hard or soft.
    #[serde(rename = "type")]
    pub kind: ResetType,
}

/// `UnlockConnector.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct UnlockConnector {
    /// The connector (1).
    pub connector_id: u32,
}

/// `UnlockStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum UnlockStatus {
    /// The plug is out (or being taken out).
    Unlocked,
    /// It could not be.
    UnlockFailed,
    /// No such connector.
    NotSupported,
}

/// `MessageTrigger`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum MessageTrigger {
    /// BootNotification.
    BootNotification,
    /// DiagnosticsStatusNotification (not supported).
    DiagnosticsStatusNotification,
    /// FirmwareStatusNotification (not supported).
    FirmwareStatusNotification,
    /// Heartbeat.
    Heartbeat,
    /// MeterValues.
    MeterValues,
    /// StatusNotification.
    StatusNotification,
}

/// `TriggerMessage.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct TriggerMessage {
    /// What to send.
    pub requested_message: MessageTrigger,
    /// For which connector.
    #[serde(default)]
    pub connector_id: Option<u32>,
}

/// `TriggerMessageStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum TriggerMessageStatus {
    /// It will be sent.
    Accepted,
    /// It will not.
    Rejected,
    /// The station does not send that message.
    NotImplemented,
}

/// `GetConfiguration.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct GetConfiguration {
    /// The keys (CiString50 each); none: every key.
    #[serde(default)]
    pub key: Option<Vec<CiString<50>>>,
}

/// `KeyValue`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct KeyValue {
    /// The key.
    pub key: String,
    /// Whether ChangeConfiguration may change it.
    pub readonly: bool,
    /// Its value (CiString500).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value: Option<String>,
}

/// `GetConfiguration.conf`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct GetConfigurationConf {
    /// The keys known.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub configuration_key: Vec<KeyValue>,
    /// The keys asked for and not known.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub unknown_key: Vec<String>,
}

/// `ChangeConfiguration.req`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct ChangeConfiguration {
    /// The key (CiString50).
    pub key: CiString<50>,
    /// Its new value (CiString500).
    pub value: CiString<500>,
}

/// `ConfigurationStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ConfigurationStatus {
    /// Changed.
    Accepted,
    /// Read-only, or a value the key cannot take.
    Rejected,
    /// Changed; takes effect after a reboot.
    RebootRequired,
    /// Not a key the station knows.
    NotSupported,
}

/// `DataTransferStatus`, as the station answers every `DataTransfer`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum DataTransferStatus {
    /// The station knows no vendor's extensions.
    UnknownVendorId,
}

/// A status-only answer (`{"status": …}`), the shape of most of the central system's
/// requests' answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct StatusConf<S> {
    /// The status.
    pub status: S,
}

/// A CALL from the central system, read.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    /// Start a session for the bay's car.
    RemoteStartTransaction(RemoteStartTransaction),
    /// End a transaction.
    RemoteStopTransaction(RemoteStopTransaction),
    /// In or out of service.
    ChangeAvailability(ChangeAvailability),
    /// Reset.
    Reset(Reset),
    /// Take the plug out.
    UnlockConnector(UnlockConnector),
    /// Send a message now.
    TriggerMessage(TriggerMessage),
    /// Read the configuration.
    GetConfiguration(GetConfiguration),
    /// Change one key.
    ChangeConfiguration(ChangeConfiguration),
    /// A vendor's extension: answered `UnknownVendorId`.
    DataTransfer,
}

/// The central system's 1.6J actions the station recognises and does not support
/// (answered with CALLERROR `NotSupported`; an action not in 1.6J is `NotImplemented`).
pub const NOT_SUPPORTED: [&str; 10] = [
    "CancelReservation",
    "ClearCache",
    "ClearChargingProfile",
    "GetCompositeSchedule",
    "GetDiagnostics",
    "GetLocalListVersion",
    "ReserveNow",
    "SendLocalList",
    "SetChargingProfile",
    "UpdateFirmware",
];

/// A CALL the station cannot take: the CALLERROR's code and description.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code:?}: {description}")]
pub struct Refusal {
    /// The code.
    pub code: ErrorCode,
    /// Why, naming the field when a field was wrong.
    pub description: String,
}

impl Incoming {
    /// Reads the central system's CALL.
    ///
    /// # Errors
    /// [`Refusal`]: `NotImplemented` for an action 1.6J does not have, `NotSupported`
    /// for one the station does not support, and for a payload that does not read the
    /// constraint it breaks (a missing field `OccurenceConstraintViolation`, a wrong type
    /// `TypeConstraintViolation`, a value out of its set or too long
    /// `PropertyConstraintViolation`), with serde's words naming the field.
    pub fn parse(action: &str, payload: &Value) -> Result<Self, Refusal> {
        fn read<T: for<'de> Deserialize<'de>>(action: &str, payload: &Value) -> Result<T, Refusal> {
            serde_path_to_error::deserialize(payload).map_err(|e| {
                let inner = e.inner().to_string();
                let code = if inner.starts_with("missing field") {
                    ErrorCode::OccurenceConstraintViolation
                } else if inner.starts_with("invalid type") {
                    ErrorCode::TypeConstraintViolation
                } else if inner.starts_with("unknown variant")
                    || inner.starts_with("string too long")
                    || inner.starts_with("invalid value")
                {
                    ErrorCode::PropertyConstraintViolation
                } else {
                    ErrorCode::FormationViolation
                };
                let path = e.path().to_string();
                let at = if path == "." {
                    String::new()
                } else {
                    format!(" at {path}")
                };
                Refusal {
                    code,
                    description: format!("{action}{at}: {inner}"),
                }
            })
        }
        Ok(match action {
            "RemoteStartTransaction" => Self::RemoteStartTransaction(read(action, payload)?),
            "RemoteStopTransaction" => Self::RemoteStopTransaction(read(action, payload)?),
            "ChangeAvailability" => Self::ChangeAvailability(read(action, payload)?),
            "Reset" => Self::Reset(read(action, payload)?),
            "UnlockConnector" => Self::UnlockConnector(read(action, payload)?),
            "TriggerMessage" => Self::TriggerMessage(read(action, payload)?),
            "GetConfiguration" => Self::GetConfiguration(read(action, payload)?),
            "ChangeConfiguration" => Self::ChangeConfiguration(read(action, payload)?),
            "DataTransfer" => Self::DataTransfer,
            a if NOT_SUPPORTED.contains(&a) => {
                return Err(Refusal {
                    code: ErrorCode::NotSupported,
                    description: format!("{a} is not supported by this charge point"),
                });
            }
            a => {
                return Err(Refusal {
                    code: ErrorCode::NotImplemented,
                    description: format!("{a} is not an OCPP 1.6J action this charge point knows"),
                });
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn messages_are_written_as_the_spec_spells_them() {
        let status = StatusNotification {
            connector_id: 1,
            error_code: ChargePointErrorCode::EvCommunicationError,
            info: Some(CiString::truncated(&"x".repeat(80))),
            status: ChargePointStatus::SuspendedEv,
            timestamp: Some("2023-11-14T22:13:20.123Z".to_owned()),
        };
        let v = serde_json::to_value(&status).unwrap();
        assert_eq!(v["errorCode"], "EVCommunicationError");
        assert_eq!(v["status"], "SuspendedEV");
        assert_eq!(v["info"].as_str().unwrap().len(), 50);
        assert_eq!(v["timestamp"], "2023-11-14T22:13:20.123Z");
        let reading = Reading {
            timestamp: "1970-01-01T00:00:00Z".to_owned(),
            register_wh: 1234,
            power_w: Some(11_040.4),
            current_a: Some([16.0, 16.0, 15.99]),
            soc_pct: Some(20.04),
        };
        let mv = serde_json::to_value(reading.meter_value(ReadingContext::SamplePeriodic)).unwrap();
        assert_eq!(mv["timestamp"], "1970-01-01T00:00:00Z");
        let values = mv["sampledValue"].as_array().unwrap();
        assert_eq!(values.len(), 6);
        assert_eq!(
            values[0],
            json!({"value": "1234", "context": "Sample.Periodic", "measurand": "Energy.Active.Import.Register", "unit": "Wh"})
        );
        assert_eq!(values[1]["value"], "11040");
        assert_eq!(values[4]["phase"], "L3");
        assert_eq!(values[5]["measurand"], "SoC");
        assert_eq!(values[5]["unit"], "Percent");
        let stop = StopTransaction {
            id_tag: None,
            meter_stop: 1240,
            timestamp: "1970-01-01T00:00:00Z".to_owned(),
            transaction_id: 7,
            reason: Some(StopReason::EvDisconnected),
            transaction_data: None,
        };
        let v = serde_json::to_value(&stop).unwrap();
        assert_eq!(v["reason"], "EVDisconnected");
        assert!(
            v.get("idTag").is_none() && v.get("transactionData").is_none(),
            "{v}"
        );
    }

    #[test]
    fn the_central_systems_calls_read_or_are_refused_with_the_right_code() {
        let start = Incoming::parse(
            "RemoteStartTransaction",
            &json!({"idTag": "TAG-1", "connectorId": 1}),
        )
        .unwrap();
        assert!(
            matches!(start, Incoming::RemoteStartTransaction(r) if r.id_tag.as_str() == "TAG-1")
        );
        let cases = [
            (
                "RemoteStartTransaction",
                json!({}),
                ErrorCode::OccurenceConstraintViolation,
                "idTag",
            ),
            (
                "RemoteStartTransaction",
                json!({"idTag": "x".repeat(21)}),
                ErrorCode::PropertyConstraintViolation,
                "idTag",
            ),
            (
                "RemoteStopTransaction",
                json!({"transactionId": "7"}),
                ErrorCode::TypeConstraintViolation,
                "transactionId",
            ),
            (
                "ChangeAvailability",
                json!({"connectorId": 0, "type": "Broken"}),
                ErrorCode::PropertyConstraintViolation,
                "type",
            ),
            (
                "ReserveNow",
                json!({}),
                ErrorCode::NotSupported,
                "ReserveNow",
            ),
            (
                "FlyToTheMoon",
                json!({}),
                ErrorCode::NotImplemented,
                "FlyToTheMoon",
            ),
        ];
        for (action, payload, code, names) in cases {
            let refusal = Incoming::parse(action, &payload).unwrap_err();
            assert_eq!(refusal.code, code, "{action} {payload}: {refusal}");
            assert!(refusal.description.contains(names), "{refusal}");
        }
    }
}
