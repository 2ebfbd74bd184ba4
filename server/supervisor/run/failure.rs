//! Why a session failed, kept typed from where it happened to the one place it is
//! stored: [`StationTask::finish`](super::StationTask) writes [`Failure::reason`] (the
//! machine-readable code of the session's `failure_reason`) and the failure's
//! `Display` (the sentence of its `failure_detail`, for the operator). Before that, each
//! stage passes the drivers' and the store's own errors on, not their text.

use std::fmt;

use crate::control::params::ParamError;
use crate::drivers::ft::FtError;
use crate::drivers::ur::ScriptStartError;
use crate::drivers::ur::dashboard::DashboardError;
use crate::drivers::ur::rtde::RtdeError;
use crate::store::StoreError;

use super::super::plug::PhaseError;
use super::super::rig::ConnectError;
use super::super::simulated::SimulatedError;

/// A robot-side step of `preparing` that failed, and how.
#[derive(Debug)]
pub(super) enum RobotStepError {
    /// The dashboard server answered, or its connection failed.
    Dashboard(DashboardError),
    /// The dashboard server did not answer within the bound.
    DashboardTimeout,
    /// The control script could not be started.
    Script(ScriptStartError),
}

impl fmt::Display for RobotStepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dashboard(e) => write!(f, "{e}"),
            Self::DashboardTimeout => f.write_str("the dashboard server did not answer"),
            Self::Script(e) => write!(f, "{e}"),
        }
    }
}

/// How the back-out after a controller fault in plug-in went.
#[derive(Debug)]
pub(super) enum BackOut {
    /// The arm is at the pre-insertion pose again.
    Done,
    /// The control script could not be restarted, so the arm did not move.
    NoScript(ScriptStartError),
    /// The move out failed.
    Failed(PhaseError),
}

/// Why a session ended `failed`.
#[derive(Debug)]
pub(super) enum Failure {
    /// A phase (plug-in, plug-out, a move) faulted; the arm was not moved after it.
    Phase(PhaseError),
    /// A plug-in faulted on the controller's own limits, and the back-out after it
    /// ended as `back_out` says.
    PlugIn {
        /// The plug-in's fault.
        error: PhaseError,
        /// The back-out.
        back_out: BackOut,
    },
    /// A plug-in failed, and a step of going back to try again failed too.
    Retry {
        /// The plug-in's fault.
        error: PhaseError,
        /// The step that failed ("Backing off", …).
        step: &'static str,
        /// Why it failed.
        then: PhaseError,
    },
    /// The charger was at the last car's socket and could not be taken out.
    Recovery(PhaseError),
    /// The store failed: a session's progress not written, or its parameters not read.
    Store {
        /// What failed, as the start of a sentence ("The session's state could not be
        /// stored").
        what: &'static str,
        /// The store's error.
        error: StoreError,
    },
    /// The station's drivers are not connected (and connecting failed, if it says why).
    StationUnavailable(Option<ConnectError>),
    /// A step of making the robot ready failed.
    Robot {
        /// The step ("Powering on", …).
        step: &'static str,
        /// Why.
        error: RobotStepError,
    },
    /// The robot's reported TCP pose is not finite.
    BadRobotState,
    /// A station limit does not make a valid controller limit.
    BadConfiguration(ParamError),
    /// The simulated car could not park.
    BayNotClear(SimulatedError),
    /// Zeroing the sensor in free air failed.
    Zeroing(FtError),
    /// The robot link failed while the plug was in.
    ChargingLinkLost(RtdeError),
    /// The robot stopped (protective or emergency) while the plug was in.
    ChargingRobotStopped,
    /// The EVSE could not be seen with its contactor open and no current: the plug was
    /// not taken out.
    LoadNotOff(String),
    /// The EVSE refused or could not be reached before the plug went in.
    Evse(crate::drivers::evse::EvseError),
    /// The plug seated but the EVSE never saw the car on its control pilot.
    PlugNotDetected(crate::devices::CpState),
    /// The charging network did not accept the car (its status, or why no answer came).
    NotAuthorized(String),
    /// A stage ended in a way the task does not expect (a bug, not a device's fault).
    Internal(&'static str),
}

impl Failure {
    /// The machine-readable reason stored with the session (a stable API value).
    pub(super) const fn reason(&self) -> &'static str {
        match self {
            Self::Phase(e) | Self::PlugIn { error: e, .. } | Self::Retry { error: e, .. } => {
                e.reason()
            }
            Self::Recovery(_) => "recovery_failed",
            Self::Store { .. } => "store_failed",
            Self::StationUnavailable(_) => "station_unavailable",
            Self::Robot { .. } => "robot_unavailable",
            Self::BadRobotState => "bad_robot_state",
            Self::BadConfiguration(_) => "bad_configuration",
            Self::BayNotClear(_) => "bay_not_clear",
            Self::Zeroing(_) => "ft_fault",
            Self::ChargingLinkLost(_) => "robot_link_lost",
            Self::ChargingRobotStopped => "robot_stopped",
            Self::LoadNotOff(_) => "load_not_off",
            Self::Evse(_) => "evse_unavailable",
            Self::PlugNotDetected(_) => "plug_not_detected",
            Self::NotAuthorized(_) => "not_authorized",
            Self::Internal(_) => "internal_error",
        }
    }
}

/// The first letter upper case: an error's text as the start of a sentence.
fn capitalised(s: &str) -> String {
    let mut chars = s.chars();
    chars
        .next()
        .map_or_else(String::new, |c| c.to_uppercase().chain(chars).collect())
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Phase(e) => write!(f, "{}.", capitalised(&e.to_string())),
            Self::PlugIn { error, back_out } => {
                write!(f, "{}.", capitalised(&error.to_string()))?;
                match back_out {
                    BackOut::Done => f.write_str(" The arm backed out to the pre-insertion pose."),
                    BackOut::NoScript(e) => write!(
                        f,
                        " The control script could not be restarted to back out ({e}); the plug may be in the car."
                    ),
                    BackOut::Failed(e) => write!(
                        f,
                        " Backing out failed too ({e}); the plug may be in the car."
                    ),
                }
            }
            Self::Retry { error, step, then } => write!(
                f,
                "{}. {step} to try again failed too ({then}); the plug may be in the car.",
                capitalised(&error.to_string())
            ),
            Self::Recovery(e) => write!(
                f,
                "The charger was still at the last car's socket and could not be taken out: {e}."
            ),
            Self::Store { what, error } => write!(f, "{what}: {error}."),
            Self::StationUnavailable(Some(e)) => {
                write!(f, "The station's drivers are not connected: {e}.")
            }
            Self::StationUnavailable(None) => {
                f.write_str("The station's drivers are not connected.")
            }
            Self::Robot {
                error: RobotStepError::DashboardTimeout,
                ..
            } => f.write_str("The dashboard server did not answer."),
            Self::Robot { step, error } => write!(f, "{step}: {error}."),
            Self::BadRobotState => f.write_str("The robot's TCP pose is not finite."),
            Self::BadConfiguration(e) => write!(f, "The station's limit is invalid: {e}."),
            Self::BayNotClear(e) => write!(f, "The simulated car could not park: {e}."),
            Self::Zeroing(e) => write!(f, "Zeroing the sensor failed: {e}."),
            Self::ChargingLinkLost(e) => write!(f, "The robot link failed while charging: {e}."),
            Self::ChargingRobotStopped => f.write_str("The robot stopped while charging."),
            Self::LoadNotOff(why) => write!(
                f,
                "The plug was not taken out: {why}; it may be under load, so the station is locked."
            ),
            Self::Evse(e) => write!(f, "The EVSE: {e}."),
            Self::PlugNotDetected(cp) => write!(
                f,
                "The plug seated but the EVSE never saw the car (its control pilot read {cp:?}); the plug was taken out with nothing enabled."
            ),
            Self::NotAuthorized(status) => write!(
                f,
                "The charging network did not authorize the car ({status}); the plug was taken out with nothing enabled."
            ),
            Self::Internal(what) => f.write_str(what),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::plug::ControlFault;

    #[test]
    fn the_reason_is_the_phase_fault_s_and_the_sentence_says_what_followed() {
        let error = PhaseError::Control(ControlFault::PhaseTimeout {
            phase: crate::control::plug::Phase::PlugIn,
            elapsed_s: 12.0,
            budget_s: 12.0,
        });
        let failure = Failure::PlugIn {
            error,
            back_out: BackOut::Done,
        };
        assert_eq!(failure.reason(), "phase_timeout");
        let text = failure.to_string();
        assert!(text.starts_with(char::is_uppercase), "{text}");
        assert!(
            text.ends_with("The arm backed out to the pre-insertion pose."),
            "{text}"
        );
        assert_eq!(Failure::ChargingRobotStopped.reason(), "robot_stopped");
    }

    #[test]
    fn each_failure_reads_as_one_sentence() {
        let timeout = Failure::Robot {
            step: "The dashboard server",
            error: RobotStepError::DashboardTimeout,
        };
        assert_eq!(timeout.to_string(), "The dashboard server did not answer.");
        assert_eq!(timeout.reason(), "robot_unavailable");
        let store = Failure::Store {
            what: "The parameter set could not be read",
            error: StoreError::Corrupt {
                what: "parameter_sets.config",
                detail: "not JSON".to_owned(),
            },
        };
        let text = store.to_string();
        assert!(
            text.starts_with("The parameter set could not be read: "),
            "{text}"
        );
        assert!(text.ends_with('.') && !text.ends_with(".."), "{text}");
        assert_eq!(store.reason(), "store_failed");
    }
}
