//! Why the plug controller refused a step: each fault names the axis, the value and the
//! limit, and has a stable machine-readable reason for the session's record.

use serde::{Deserialize, Serialize};

use super::config::Phase;

/// One component of a wrench, for fault messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WrenchAxis {
    /// Force along `x_c`.
    Fx,
    /// Force along `y_c`.
    Fy,
    /// Force along `z_c`.
    Fz,
    /// Torque about `x_c`.
    Tx,
    /// Torque about `y_c`.
    Ty,
    /// Torque about `z_c`.
    Tz,
}

impl WrenchAxis {
    pub(super) const ALL: [Self; 6] = [Self::Fx, Self::Fy, Self::Fz, Self::Tx, Self::Ty, Self::Tz];

    /// `"Fx"` … `"Tz"`.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Fx => "Fx",
            Self::Fy => "Fy",
            Self::Fz => "Fz",
            Self::Tx => "Tx",
            Self::Ty => "Ty",
            Self::Tz => "Tz",
        }
    }
}

/// Why the controller refused to go on. The caller stops the arm first, then reports.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlFault {
    /// A force component beyond its limit.
    #[error("force {} = {measured_n:.1} N exceeds the limit of ±{limit_n:.1} N", .axis.as_str())]
    ForceLimit {
        /// Which component.
        axis: WrenchAxis,
        /// What was measured (N, signed).
        measured_n: f64,
        /// The limit (N).
        limit_n: f64,
    },
    /// A torque component beyond its limit.
    #[error("torque {} = {measured_nm:.2} N·m exceeds the limit of ±{limit_nm:.2} N·m", .axis.as_str())]
    TorqueLimit {
        /// Which component.
        axis: WrenchAxis,
        /// What was measured (N·m, signed).
        measured_nm: f64,
        /// The limit (N·m).
        limit_nm: f64,
    },
    /// The phase ran out of time.
    #[error("{} did not finish within {budget_s:.1} s", .phase.as_str())]
    PhaseTimeout {
        /// The phase.
        phase: Phase,
        /// How long it had run (s).
        elapsed_s: f64,
        /// Its budget (s).
        budget_s: f64,
    },
    /// Improved mode, plug-in: the plug has not gone deeper for too long, short of full
    /// depth — a wedge the compliance cannot undo. Ends the attempt long before the
    /// phase's budget, so that the retry (back off, re-approach) comes early.
    #[error(
        "plug_in made no progress for {window_s:.1} s: {depth_mm:.1} mm deep, never {min_progress_mm:.1} mm deeper"
    )]
    NoProgress {
        /// The measured depth when it gave up (mm).
        depth_mm: f64,
        /// How long it had not gone deeper (s).
        window_s: f64,
        /// The depth it must gain within the window (mm).
        min_progress_mm: f64,
    },
    /// Improved mode, plug-in, short of the cavity: the compliance has turned the plug
    /// further from where the attempt started than any tilt the camera can be off by —
    /// a rim on the chamfer's far edge turning it the wrong way. Ends the attempt at once,
    /// so that the retry (back off, turn back past the start) comes early.
    #[error(
        "plug_in turned the plug {turned_deg:.1}° (more than {limit_deg:.0}°) from where it \
         started, {depth_mm:.1} mm deep: away from the socket"
    )]
    TurnedAway {
        /// How far it had turned (°, the tilt's magnitude).
        turned_deg: f64,
        /// The most it may turn (°).
        limit_deg: f64,
        /// The measured depth when it gave up (mm).
        depth_mm: f64,
    },
    /// An input that is NaN or infinite.
    #[error("input {field} is not finite: {value}")]
    NonFiniteInput {
        /// `"Fx"` … `"Tz"` or `"depth_m"`.
        field: &'static str,
        /// What was given.
        value: f64,
    },
    /// A control step that is not positive, or longer than allowed (a stalled loop).
    #[error("control step dt = {dt_s} s is outside (0, {max_dt_s}] s")]
    BadStep {
        /// The step given (s).
        dt_s: f64,
        /// The longest step allowed (s).
        max_dt_s: f64,
    },
}

impl ControlFault {
    /// A stable machine-readable name (for session failures and telemetry).
    #[must_use]
    pub const fn reason(&self) -> &'static str {
        match self {
            Self::ForceLimit { .. } => "force_limit",
            Self::TorqueLimit { .. } => "torque_limit",
            Self::PhaseTimeout { .. } => "phase_timeout",
            Self::NoProgress { .. } => "no_progress",
            Self::TurnedAway { .. } => "turned_away",
            Self::NonFiniteInput { .. } => "invalid_input",
            Self::BadStep { .. } => "control_stalled",
        }
    }
}
