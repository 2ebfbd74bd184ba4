//! What the plug controller is configured with: the phase and the mode it runs, the
//! signs of its rotations, its safety limits, when a phase ends, and the whole
//! [`ControllerConfig`] a parameter set stores.

use serde::{Deserialize, Serialize};

use crate::control::params::{ComplianceParams, NonNegative, PlugParams, Positive};
use crate::control::search::SearchParams;

/// Which half of the operation the controller is running.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Moving along `+z_c` into the socket; `F_z` is negative.
    PlugIn,
    /// Moving along `−z_c` out of the socket; `F_z` is positive.
    PlugOut,
}

impl Phase {
    /// The name used in telemetry and messages.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::PlugIn => "plug_in",
            Self::PlugOut => "plug_out",
        }
    }

    /// Whether `F_z` (N) is the phase's own reaction — negative plugging in, positive
    /// plugging out (`docs/conventions.md`, "Signs") — rather than what is left of the
    /// other phase (the arm still pressing as plug-out begins). A phase's plateau is taken
    /// over these.
    #[must_use]
    pub fn is_own_reaction(self, f_z_n: f64) -> bool {
        match self {
            Self::PlugIn => f_z_n < 0.0,
            Self::PlugOut => f_z_n > 0.0,
        }
    }
}

/// Which insertion law runs (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Spring anchored at the measured depth: force tracking, which holds the plateau
    /// the paper's plots show. (On the simulator's identified model, started 4° off on
    /// both axes, it seats the plug below 2° as the paper's robot did, turning about the
    /// plug face: `docs/simulator-model.md`.)
    #[default]
    Paper,
    /// The paper's equations read literally: a spring anchored at the phase start.
    Literal,
    /// The paper's z law, plus a remote-centre compliance at the plug face: sideways
    /// motion from `F_x`, `F_y`, tilt from `τ_x`, `τ_y` and yaw from `τ_z` (module docs).
    Improved,
}

/// A sign, `+1` or `−1`: the only values a direction factor may take.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sign {
    /// `+1`.
    Positive,
    /// `−1`.
    Negative,
}

impl Sign {
    /// `+1.0` or `−1.0`.
    #[must_use]
    pub const fn factor(self) -> f64 {
        match self {
            Self::Positive => 1.0,
            Self::Negative => -1.0,
        }
    }
}

/// The signs with which the lateral forces drive the rotations (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotationSigns {
    /// `θ_x` (about `x_c`) follows `σ_x · F_y`.
    pub x_from_fy: Sign,
    /// `θ_y` (about `y_c`) follows `σ_y · F_x`.
    pub y_from_fx: Sign,
}

impl Default for RotationSigns {
    /// The compliance of a tool pivoting behind its face: `ω ∝ z_c × F`.
    fn default() -> Self {
        Self {
            x_from_fy: Sign::Negative,
            y_from_fx: Sign::Positive,
        }
    }
}

/// What the command may do, and where the controller gives up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Largest |v| of the command (m/s).
    pub max_linear_speed_m_s: Positive,
    /// Largest |ω| of the command (rad/s).
    pub max_angular_speed_rad_s: Positive,
    /// Largest change of |v| per second (m/s²).
    pub max_linear_accel_m_s2: Positive,
    /// Largest change of |ω| per second (rad/s²).
    pub max_angular_accel_rad_s2: Positive,
    /// Abort when any force component exceeds this (N).
    pub max_force_n: Positive,
    /// Abort when any torque component exceeds this (N·m).
    pub max_torque_nm: Positive,
    /// Abort when a phase has run this long without finishing (s).
    pub phase_timeout_s: Positive,
    /// Abort when a control step is longer than this (s): the loop has stalled and the
    /// force being reacted to is stale.
    pub max_dt_s: Positive,
}

impl Default for Limits {
    /// Conservative values for a car at a station: 50 mm/s and 30 °/s, reached in 50 ms
    /// and 130 ms; forces above 120 N (the human maximum was 103.7 N, the sensor saturates
    /// at 150 N) or torques above 12 N·m abort; 10 s per phase; a 50 ms step (a loop that
    /// has missed several 125 Hz cycles) aborts.
    fn default() -> Self {
        let p = |name, v| Positive::new(name, v).expect("positive constant");
        Self {
            max_linear_speed_m_s: p("max_linear_speed_m_s", 0.05),
            max_angular_speed_rad_s: p("max_angular_speed_rad_s", 0.5),
            max_linear_accel_m_s2: p("max_linear_accel_m_s2", 1.0),
            max_angular_accel_rad_s2: p("max_angular_accel_rad_s2", 4.0),
            max_force_n: p("max_force_n", 120.0),
            max_torque_nm: p("max_torque_nm", 12.0),
            phase_timeout_s: p("phase_timeout_s", 10.0),
            max_dt_s: p("max_dt_s", 0.05),
        }
    }
}

/// When a phase counts as done.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Termination {
    /// Plug-in: seated when the depth is at least `depth − depth_tolerance_m` (m).
    pub depth_tolerance_m: Positive,
    /// Plug-in: `|F_z − F_ref,z|` at most this fraction of `F_ref`.
    pub force_tolerance_fraction: Positive,
    /// Plug-out: clear when the depth is at most `−clear_margin_m` (m), i.e. the plug
    /// face is this far outside the socket mouth.
    pub clear_margin_m: Positive,
    /// Plug-out: `|F_z|` at most this (N) once clear.
    pub free_force_n: Positive,
    /// Plug-in, improved mode: the tilt torque `|τ_x,y|` the compliance yields to (about
    /// the sleeves' centre of grip) at most this (N·m), so the compliance has finished
    /// turning the plug before the phase ends.
    pub settled_tilt_torque_nm: Positive,
    /// Plug-in: the commanded insertion speed at most this (m/s), so the plug has stopped
    /// against the socket. Without it a plug-in could end while still moving: the arm's
    /// compliance puts the measured (encoder) depth a few millimetres ahead of the plug,
    /// and `F_z` within the force tolerance still drives the paper's law at up to
    /// 50 mm/s — measured, the phase ended with the plug 4 mm short and still going.
    /// (Added after the others: a configuration that lists them all without it keeps
    /// working, with the default.)
    #[serde(default = "default_seated_speed")]
    pub seated_speed_m_s: Positive,
    /// How long the condition must hold without a break (s).
    pub hold_s: Positive,
}

impl Default for Termination {
    /// 1 mm short of full depth with `F_z` within 15 % of the reference and the plug
    /// stopped (under 5 mm/s); 2 mm outside the mouth with less than 5 N; held for 50 ms
    /// (five FT samples).
    fn default() -> Self {
        let p = |name, v| Positive::new(name, v).expect("positive constant");
        Self {
            depth_tolerance_m: p("depth_tolerance_m", 0.001),
            force_tolerance_fraction: p("force_tolerance_fraction", 0.15),
            clear_margin_m: p("clear_margin_m", 0.002),
            free_force_n: p("free_force_n", 5.0),
            settled_tilt_torque_nm: p("settled_tilt_torque_nm", 0.15),
            seated_speed_m_s: p("seated_speed_m_s", 0.005),
            hold_s: p("hold_s", 0.05),
        }
    }
}

fn default_seated_speed() -> Positive {
    Termination::default().seated_speed_m_s
}

/// Everything the controller is configured with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// The impedance parameters, reference force and socket depth.
    pub params: PlugParams,
    /// The insertion law.
    pub mode: Mode,
    /// The signs of the rotational laws.
    pub signs: RotationSigns,
    /// Command limits and aborts.
    pub limits: Limits,
    /// The end of each phase.
    pub termination: Termination,
    /// How far behind the plug face, along `−z_c`, the rotations are centred (m)
    /// (module docs, "Where the rotation is centred"). Paper and literal modes only.
    pub pivot_behind_face_m: NonNegative,
    /// The `improved` mode's compliance.
    pub compliance: ComplianceParams,
    /// The `improved` mode's spiral search.
    pub search: SearchParams,
}

impl ControllerConfig {
    /// The paper's parameters in `mode`, with the default limits and termination.
    #[must_use]
    pub fn paper(mode: Mode) -> Self {
        Self {
            params: PlugParams::paper(),
            mode,
            signs: RotationSigns::default(),
            limits: Limits::default(),
            termination: Termination::default(),
            pivot_behind_face_m: NonNegative::new("pivot_behind_face_m", DEFAULT_PIVOT_M)
                .expect("non-negative constant"),
            compliance: ComplianceParams::default(),
            search: SearchParams::default(),
        }
    }
}

/// The default rotation centre: the plug face — where a UR user puts the TCP of a tool
/// that plugs in, and the reading of the paper's "relative to the coordinate system of
/// the end effector" that reproduces its robot run in the simulator. Centred on the FT
/// sensor's origin instead (0.16 m behind the face), the paper's law cannot align the
/// plug: turning about a point `L` behind the face while the face is held on the socket's
/// axis, it takes out only about `d/(L + d)` of the tilt by the depth `d`, so from 4° it
/// ends near 3.3° (`teslacharge sim identify --pivot-mm 160`: no model in the ranges
/// seats the plug). See `docs/simulator-model.md`.
pub const DEFAULT_PIVOT_M: f64 = 0.0;
