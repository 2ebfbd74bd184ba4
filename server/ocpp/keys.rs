//! The OCPP 1.6 configuration keys the charge point honours (GetConfiguration,
//! ChangeConfiguration). Pure. Values live as long as the process: a restart starts from
//! the defaults, and the central system sets them again after its boot (most do).

use super::messages::{ConfigurationStatus, GetConfigurationConf, KeyValue};

/// The keys and their values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Configuration {
    /// `HeartbeatInterval` (s): also set by the BootNotification's answer.
    pub heartbeat_interval_s: u64,
    /// `MeterValueSampleInterval` (s) during a transaction; 0: none.
    pub meter_value_sample_interval_s: u64,
    /// `ConnectionTimeOut` (s): how long a CALL's answer is awaited.
    pub connection_timeout_s: u64,
    /// `TransactionMessageAttempts`: sends of a transaction message before it is given
    /// up.
    pub transaction_message_attempts: u64,
    /// `TransactionMessageRetryInterval` (s), times the attempts so far.
    pub transaction_message_retry_interval_s: u64,
    /// `AllowOfflineTxForUnknownId`: with the central system out of reach, a car may
    /// charge (its transaction is sent once the link is back).
    pub allow_offline_tx_for_unknown_id: bool,
}

impl Default for Configuration {
    /// Heartbeat 300 s until the boot says otherwise, meter values every 10 s, 30 s for
    /// an answer, 3 attempts 10 s apart, offline charging allowed.
    fn default() -> Self {
        Self {
            heartbeat_interval_s: 300,
            meter_value_sample_interval_s: 10,
            connection_timeout_s: 30,
            transaction_message_attempts: 3,
            transaction_message_retry_interval_s: 10,
            allow_offline_tx_for_unknown_id: true,
        }
    }
}

/// The measurands in every MeterValues and the transaction's data.
pub const SAMPLED_DATA: &str =
    "Energy.Active.Import.Register,Power.Active.Import,Current.Import,SoC";

/// Read-only keys and their fixed values.
const READ_ONLY: [(&str, &str); 9] = [
    ("AuthorizeRemoteTxRequests", "false"),
    ("LocalAuthorizeOffline", "false"),
    ("LocalPreAuthorize", "false"),
    ("NumberOfConnectors", "1"),
    ("MeterValuesSampledData", SAMPLED_DATA),
    ("StopTxnSampledData", "Energy.Active.Import.Register"),
    ("StopTransactionOnEVSideDisconnect", "true"),
    ("UnlockConnectorOnEVSideDisconnect", "true"),
    ("SupportedFeatureProfiles", "Core,RemoteTrigger"),
];

/// Writable keys, in the order GetConfiguration lists them.
const WRITABLE: [&str; 6] = [
    "HeartbeatInterval",
    "MeterValueSampleInterval",
    "ConnectionTimeOut",
    "TransactionMessageAttempts",
    "TransactionMessageRetryInterval",
    "AllowOfflineTxForUnknownId",
];

/// The largest interval or timeout a key takes (s): a day.
const MAX_SECONDS: u64 = 86_400;

impl Configuration {
    fn value(&self, key: &str) -> Option<String> {
        let v = match key {
            "HeartbeatInterval" => self.heartbeat_interval_s.to_string(),
            "MeterValueSampleInterval" => self.meter_value_sample_interval_s.to_string(),
            "ConnectionTimeOut" => self.connection_timeout_s.to_string(),
            "TransactionMessageAttempts" => self.transaction_message_attempts.to_string(),
            "TransactionMessageRetryInterval" => {
                self.transaction_message_retry_interval_s.to_string()
            }
            "AllowOfflineTxForUnknownId" => self.allow_offline_tx_for_unknown_id.to_string(),
            other => READ_ONLY
                .iter()
                .find(|(k, _)| *k == other)
                .map(|(_, v)| (*v).to_owned())?,
        };
        Some(v)
    }

    /// GetConfiguration's answer: the keys asked for (every key when none), and the ones
    /// not known.
    #[must_use]
    pub fn get(&self, keys: Option<&[&str]>) -> GetConfigurationConf {
        let all: Vec<&str> = WRITABLE
            .iter()
            .copied()
            .chain(READ_ONLY.iter().map(|(k, _)| *k))
            .collect();
        let asked = keys.map_or(all, <[&str]>::to_vec);
        let mut conf = GetConfigurationConf {
            configuration_key: Vec::new(),
            unknown_key: Vec::new(),
        };
        for key in asked {
            match self.value(key) {
                Some(value) => conf.configuration_key.push(KeyValue {
                    key: key.to_owned(),
                    readonly: !WRITABLE.contains(&key),
                    value: Some(value),
                }),
                None => conf.unknown_key.push(key.to_owned()),
            }
        }
        conf
    }

    /// ChangeConfiguration: `Accepted` and changed; `Rejected` for a read-only key or a
    /// value it cannot take; `NotSupported` for a key the station does not know.
    pub fn change(&mut self, key: &str, value: &str) -> ConfigurationStatus {
        let seconds = |min: u64| {
            value
                .trim()
                .parse::<u64>()
                .ok()
                .filter(|v| (min..=MAX_SECONDS).contains(v))
        };
        let slot = match key {
            "HeartbeatInterval" => seconds(1).map(|v| self.heartbeat_interval_s = v),
            "MeterValueSampleInterval" => {
                seconds(0).map(|v| self.meter_value_sample_interval_s = v)
            }
            "ConnectionTimeOut" => seconds(1).map(|v| self.connection_timeout_s = v),
            "TransactionMessageAttempts" => value
                .trim()
                .parse::<u64>()
                .ok()
                .filter(|v| (1..=100).contains(v))
                .map(|v| self.transaction_message_attempts = v),
            "TransactionMessageRetryInterval" => {
                seconds(0).map(|v| self.transaction_message_retry_interval_s = v)
            }
            "AllowOfflineTxForUnknownId" => match value.trim().to_ascii_lowercase().as_str() {
                "true" => Some(true),
                "false" => Some(false),
                _ => None,
            }
            .map(|v| self.allow_offline_tx_for_unknown_id = v),
            k if READ_ONLY.iter().any(|(r, _)| *r == k) => None,
            _ => return ConfigurationStatus::NotSupported,
        };
        if slot.is_some() {
            ConfigurationStatus::Accepted
        } else {
            ConfigurationStatus::Rejected
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_read_change_and_refuse_as_the_spec_says() {
        let mut c = Configuration::default();
        let all = c.get(None);
        assert_eq!(
            all.configuration_key.len(),
            WRITABLE.len() + READ_ONLY.len()
        );
        assert!(all.unknown_key.is_empty());
        let some = c.get(Some(&["HeartbeatInterval", "NoSuchKey"]));
        assert_eq!(some.configuration_key[0].value.as_deref(), Some("300"));
        assert!(!some.configuration_key[0].readonly);
        assert_eq!(some.unknown_key, ["NoSuchKey"]);
        assert_eq!(
            c.change("HeartbeatInterval", "20"),
            ConfigurationStatus::Accepted
        );
        assert_eq!(c.heartbeat_interval_s, 20);
        assert_eq!(
            c.change("HeartbeatInterval", "0"),
            ConfigurationStatus::Rejected
        );
        assert_eq!(
            c.change("HeartbeatInterval", "soon"),
            ConfigurationStatus::Rejected
        );
        assert_eq!(c.heartbeat_interval_s, 20);
        assert_eq!(
            c.change("MeterValueSampleInterval", "0"),
            ConfigurationStatus::Accepted
        );
        assert_eq!(
            c.change("AllowOfflineTxForUnknownId", "FALSE"),
            ConfigurationStatus::Accepted
        );
        assert!(!c.allow_offline_tx_for_unknown_id);
        assert_eq!(
            c.change("NumberOfConnectors", "2"),
            ConfigurationStatus::Rejected
        );
        assert_eq!(
            c.change("NoSuchKey", "1"),
            ConfigurationStatus::NotSupported
        );
    }
}
