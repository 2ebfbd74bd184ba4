//! The devices' vocabulary that more than one layer names: a UR controller's generation
//! and its robot and safety modes (with the values RTDE carries), the arm's kinematics
//! ([`kinematics`]), how the charger is mounted, how a simulated station serves its
//! FT-150, and the EVSE's control-pilot states. The drivers speak
//! these on the wire, the simulator and the simulated station model them, the
//! configuration and the supervisor choose by them — so they live below all of those,
//! here. Pure: no I/O, no clock.

pub mod kinematics;

use std::fmt;
use std::time::Duration;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::frames::{Charger, Flange, Pose, Sensor};

/// A UR controller's generation: its cycle rate, and so the rate of RTDE and of the
/// control loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControllerKind {
    /// CB3 (software 3.x): 125 Hz.
    Cb3,
    /// e-Series (software 5.x): 500 Hz.
    ESeries,
}

impl ControllerKind {
    /// The controller's cycle rate (Hz).
    #[must_use]
    pub const fn base_rate_hz(self) -> f64 {
        match self {
            Self::Cb3 => 125.0,
            Self::ESeries => 500.0,
        }
    }

    /// One controller cycle.
    #[must_use]
    pub fn period(self) -> Duration {
        Duration::from_secs_f64(1.0 / self.base_rate_hz())
    }
}

/// The controller's robot mode, with RTDE's `robot_mode` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
#[repr(i32)]
pub enum RobotMode {
    /// No controller process.
    NoController = -1,
    /// The controller is not connected to the arm.
    Disconnected = 0,
    /// Safety configuration awaits confirmation.
    ConfirmSafety = 1,
    /// Booting.
    Booting = 2,
    /// Arm powered off.
    PowerOff = 3,
    /// Powering on.
    PowerOn = 4,
    /// Powered, brakes engaged.
    Idle = 5,
    /// Brakes released by hand (backdrive).
    Backdrive = 6,
    /// Powered, brakes released: motion commands are executed.
    Running = 7,
    /// Updating firmware.
    UpdatingFirmware = 8,
}

impl RobotMode {
    /// The value RTDE's `robot_mode` carries.
    #[must_use]
    pub const fn as_i32(self) -> i32 {
        self as i32
    }

    /// The mode of an RTDE `robot_mode` value, if it is one.
    #[must_use]
    pub const fn from_i32(value: i32) -> Option<Self> {
        Some(match value {
            -1 => Self::NoController,
            0 => Self::Disconnected,
            1 => Self::ConfirmSafety,
            2 => Self::Booting,
            3 => Self::PowerOff,
            4 => Self::PowerOn,
            5 => Self::Idle,
            6 => Self::Backdrive,
            7 => Self::Running,
            8 => Self::UpdatingFirmware,
            _ => return None,
        })
    }

    /// The name the dashboard server prints (`Robotmode: RUNNING`).
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::NoController => "NO_CONTROLLER",
            Self::Disconnected => "DISCONNECTED",
            Self::ConfirmSafety => "CONFIRM_SAFETY",
            Self::Booting => "BOOTING",
            Self::PowerOff => "POWER_OFF",
            Self::PowerOn => "POWER_ON",
            Self::Idle => "IDLE",
            Self::Backdrive => "BACKDRIVE",
            Self::Running => "RUNNING",
            Self::UpdatingFirmware => "UPDATING_FIRMWARE",
        }
    }
}

impl fmt::Display for RobotMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The controller's safety mode, with RTDE's `safety_mode` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
#[repr(i32)]
pub enum SafetyMode {
    /// No safety function active.
    Normal = 1,
    /// Reduced limits active.
    Reduced = 2,
    /// Protective stop (stop category 2): motion halted, power on.
    ProtectiveStop = 3,
    /// Recovery mode (the arm is outside its limits).
    Recovery = 4,
    /// Safeguard stop from a safety input.
    SafeguardStop = 5,
    /// Emergency stop from the system's input.
    SystemEmergencyStop = 6,
    /// Emergency stop from the teach pendant or the robot's input.
    RobotEmergencyStop = 7,
    /// A safety violation.
    Violation = 8,
    /// A safety fault.
    Fault = 9,
}

impl SafetyMode {
    /// The value RTDE's `safety_mode` carries.
    #[must_use]
    pub const fn as_i32(self) -> i32 {
        self as i32
    }

    /// The mode of an RTDE `safety_mode` value, if it is one of these.
    #[must_use]
    pub const fn from_i32(value: i32) -> Option<Self> {
        Some(match value {
            1 => Self::Normal,
            2 => Self::Reduced,
            3 => Self::ProtectiveStop,
            4 => Self::Recovery,
            5 => Self::SafeguardStop,
            6 => Self::SystemEmergencyStop,
            7 => Self::RobotEmergencyStop,
            8 => Self::Violation,
            9 => Self::Fault,
            _ => return None,
        })
    }

    /// The name the dashboard server prints (`Safetymode: NORMAL`).
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::Normal => "NORMAL",
            Self::Reduced => "REDUCED",
            Self::ProtectiveStop => "PROTECTIVE_STOP",
            Self::Recovery => "RECOVERY",
            Self::SafeguardStop => "SAFEGUARD_STOP",
            Self::SystemEmergencyStop => "SYSTEM_EMERGENCY_STOP",
            Self::RobotEmergencyStop => "ROBOT_EMERGENCY_STOP",
            Self::Violation => "VIOLATION",
            Self::Fault => "FAULT",
        }
    }
}

impl fmt::Display for SafetyMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How a simulated station serves its FT-150: on the sensor's own serial line, as the
/// Robotiq URCap's TCP streams on the controller, or both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FtTransport {
    /// Its own serial line (here a pseudo-terminal).
    Serial,
    /// The Robotiq URCap's TCP streams on the UR controller.
    Tcp,
    /// Both at once (they report the same samples).
    Both,
}

impl FtTransport {
    /// Whether the sensor's own serial line is served.
    #[must_use]
    pub const fn serial(self) -> bool {
        matches!(self, Self::Serial | Self::Both)
    }

    /// Whether the URCap's TCP streams are served.
    #[must_use]
    pub const fn tcp(self) -> bool {
        matches!(self, Self::Tcp | Self::Both)
    }
}

/// The control pilot's state (IEC 61851-1), as the EVSE classifies its line: what the
/// simulated EVSE produces, the EVSE driver reads and the supervisor acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
pub enum CpState {
    /// No car.
    #[default]
    A,
    /// A car connected, not asking for power.
    B,
    /// Asking for power.
    C,
    /// Asking for power, needs ventilation.
    D,
    /// No pilot: CP shorted, or a level between the bands.
    E,
    /// The EVSE is not available (it drives −12 V).
    F,
}

impl CpState {
    /// Whether the car asks for power.
    #[must_use]
    pub const fn asks_for_power(self) -> bool {
        matches!(self, Self::C | Self::D)
    }

    /// Its letter, `A` … `F`.
    #[must_use]
    pub const fn letter(self) -> &'static str {
        match self {
            Self::A => "A",
            Self::B => "B",
            Self::C => "C",
            Self::D => "D",
            Self::E => "E",
            Self::F => "F",
        }
    }

    /// The state a letter names.
    #[must_use]
    pub fn from_letter(letter: &str) -> Option<Self> {
        [Self::A, Self::B, Self::C, Self::D, Self::E, Self::F]
            .into_iter()
            .find(|s| s.letter() == letter)
    }

    /// The state of a measured CP high level (V), in the standard's ±1 V bands.
    #[must_use]
    pub fn from_high_level_v(v: f64) -> Self {
        let near = |nominal: f64| (v - nominal).abs() <= 1.0;
        if near(12.0) {
            Self::A
        } else if near(9.0) {
            Self::B
        } else if near(6.0) {
            Self::C
        } else if near(3.0) {
            Self::D
        } else if v <= -11.0 {
            Self::F
        } else {
            // 0 V (a short) and anything between the bands.
            Self::E
        }
    }
}

/// The time one FT-150 stream frame takes on its serial line: 16 bytes of 10 bits (8N1)
/// at 19200 baud, 8.3 ms. A sample reaches the host that long after its instant, whether
/// the host reads the line itself or through the URCap, which reads the same line.
pub const FT_FRAME_TIME_S: f64 = 16.0 * 10.0 / 19200.0;

/// The FT-150 as the station mounts it on the flange: its measuring origin 37.5 mm out
/// along the flange's `z` (the sensor's thickness with its adapter plate), not turned.
#[must_use]
pub fn flange_from_sensor() -> Pose<Flange, Sensor> {
    Pose::from_isometry(Isometry3::translation(0.0, 0.0, 0.0375))
}

/// The charger as the station mounts it on the FT-150: its face 160 mm in front of the
/// sensor's origin along the sensor's `z`, not turned. The station's control loop moves
/// the measured wrench to the face with it, and the simulator builds the same tool.
#[must_use]
pub fn sensor_from_charger() -> Pose<Sensor, Charger> {
    Pose::from_isometry(Isometry3::translation(0.0, 0.0, 0.16))
}
