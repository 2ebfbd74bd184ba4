//! The connector's OCPP status from what the station is doing. Pure: the station's
//! state in, a `StatusNotification`'s status, error code and info out.
//!
//! | the station | status |
//! |---|---|
//! | a session queued, preparing, approaching, plugging in; charging before energy is authorized and offered | `Preparing` |
//! | energy offered and the car draws it (CP C or D, PWM on) | `Charging` |
//! | offered and the car does not ask (CP B, PWM on) | `SuspendedEV` |
//! | the car asks and nothing is offered (PWM off) | `SuspendedEVSE` |
//! | the charge ended, the plug is in or coming out (plugging out, retracting) | `Finishing` |
//! | locked after an interrupted session, or made inoperative, or not yet connected to its devices | `Unavailable` |
//! | idle with a device fault (the robot, the sensor or the EVSE not healthy) | `Faulted` (`OtherError`, the station's words in `info`) |
//! | idle, healthy, in service | `Available` |

use super::messages::{ChargePointErrorCode, ChargePointStatus, CiString};
use crate::devices::CpState;
use crate::store::SessionState;

/// Where a session's charge is, as the charge point has heard it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChargePhase {
    /// Not begun (or no transaction: not authorized yet).
    NotStarted,
    /// Energy authorized: the newest EVSE poll's pilot and offer (until the first offer,
    /// still `Preparing`: the EVSE is being enabled).
    Started {
        /// The control pilot.
        cp: CpState,
        /// The PWM on (a current offered).
        pwm: bool,
    },
    /// Charging ended; the plug comes out next.
    Ended,
}

/// What the status is computed from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StationView {
    /// The station has connected to its devices at least once.
    pub connected: bool,
    /// Its devices are healthy.
    pub healthy: bool,
    /// Why not, when not.
    pub problem: Option<String>,
    /// Locked by an interrupted session.
    pub locked: bool,
    /// In service (not made inoperative).
    pub in_service: bool,
    /// The session in progress, by its state.
    pub session: Option<SessionState>,
    /// Its charge.
    pub charge: ChargePhase,
}

/// A connector status as sent.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConnectorStatus {
    /// The status.
    pub status: ChargePointStatus,
    /// The error code (`NoError` but for `Faulted`).
    pub error_code: ChargePointErrorCode,
    /// The station's words.
    pub info: Option<CiString<50>>,
}

/// The connector's status.
#[must_use]
pub fn connector_status(view: &StationView) -> ConnectorStatus {
    let plain = |status| ConnectorStatus {
        status,
        error_code: ChargePointErrorCode::NoError,
        info: None,
    };
    let with_info = |status, info: &str| ConnectorStatus {
        status,
        error_code: ChargePointErrorCode::NoError,
        info: Some(CiString::truncated(info)),
    };
    if let Some(state) = view.session {
        return match (state, view.charge) {
            (SessionState::Charging, ChargePhase::Started { cp, pwm }) => match (cp, pwm) {
                (CpState::C | CpState::D, true) => plain(ChargePointStatus::Charging),
                (CpState::B, true) => plain(ChargePointStatus::SuspendedEv),
                // Seen, not yet offered: the station is enabling the EVSE.
                (CpState::B, false) => plain(ChargePointStatus::Preparing),
                // The car asks and the EVSE offers nothing.
                (CpState::C | CpState::D, false) => plain(ChargePointStatus::SuspendedEvse),
                // A, E, F: the charge is ending on the EVSE's side; the session says so
                // next.
                _ => plain(ChargePointStatus::Charging),
            },
            (SessionState::Charging, ChargePhase::Ended)
            | (SessionState::PluggingOut | SessionState::Retracting, _) => {
                plain(ChargePointStatus::Finishing)
            }
            _ => plain(ChargePointStatus::Preparing),
        };
    }
    if view.locked {
        return with_info(
            ChargePointStatus::Unavailable,
            "locked: an operator must acknowledge",
        );
    }
    if !view.in_service {
        return with_info(ChargePointStatus::Unavailable, "made inoperative");
    }
    if !view.connected {
        return with_info(ChargePointStatus::Unavailable, "connecting to its devices");
    }
    if !view.healthy {
        return ConnectorStatus {
            status: ChargePointStatus::Faulted,
            error_code: ChargePointErrorCode::OtherError,
            info: Some(CiString::truncated(
                view.problem.as_deref().unwrap_or("a device is not healthy"),
            )),
        };
    }
    plain(ChargePointStatus::Available)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn idle() -> StationView {
        StationView {
            connected: true,
            healthy: true,
            problem: None,
            locked: false,
            in_service: true,
            session: None,
            charge: ChargePhase::NotStarted,
        }
    }

    #[test]
    fn a_session_walks_preparing_charging_finishing() {
        let at = |state, charge| {
            connector_status(&StationView {
                session: Some(state),
                charge,
                ..idle()
            })
            .status
        };
        use ChargePointStatus as S;
        assert_eq!(connector_status(&idle()).status, S::Available);
        for state in [
            SessionState::Queued,
            SessionState::Preparing,
            SessionState::Approaching,
            SessionState::PluggingIn,
        ] {
            assert_eq!(at(state, ChargePhase::NotStarted), S::Preparing);
        }
        assert_eq!(
            at(SessionState::Charging, ChargePhase::NotStarted),
            S::Preparing
        );
        let started = |cp, pwm| ChargePhase::Started { cp, pwm };
        assert_eq!(
            at(SessionState::Charging, started(CpState::C, true)),
            S::Charging
        );
        assert_eq!(
            at(SessionState::Charging, started(CpState::B, true)),
            S::SuspendedEv
        );
        assert_eq!(
            at(SessionState::Charging, started(CpState::C, false)),
            S::SuspendedEvse
        );
        assert_eq!(
            at(SessionState::Charging, started(CpState::B, false)),
            S::Preparing
        );
        assert_eq!(at(SessionState::Charging, ChargePhase::Ended), S::Finishing);
        assert_eq!(
            at(SessionState::PluggingOut, ChargePhase::Ended),
            S::Finishing
        );
        assert_eq!(
            at(SessionState::Retracting, ChargePhase::Ended),
            S::Finishing
        );
    }

    #[test]
    fn locked_inoperative_and_faulted_say_why() {
        let locked = connector_status(&StationView {
            locked: true,
            ..idle()
        });
        assert_eq!(locked.status, ChargePointStatus::Unavailable);
        assert!(locked.info.unwrap().as_str().contains("operator"));
        let out = connector_status(&StationView {
            in_service: false,
            ..idle()
        });
        assert_eq!(out.status, ChargePointStatus::Unavailable);
        let faulted = connector_status(&StationView {
            healthy: false,
            problem: Some("FT stream stale: last valid frame 33.07 ms ago, limit 30 ms".to_owned()),
            ..idle()
        });
        assert_eq!(faulted.status, ChargePointStatus::Faulted);
        assert_eq!(faulted.error_code, ChargePointErrorCode::OtherError);
        assert_eq!(faulted.info.unwrap().as_str().chars().count(), 50);
    }
}
