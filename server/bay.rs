//! The charging bay: where the station's camera says the simulated bay's socket is, the
//! pre-insertion pose in front of an estimate, and a simulated car's [`Scenario`] — how
//! its true socket differs from the camera's estimate — with the true socket it implies,
//! and the simulated car itself (its battery and charger, and how full it arrives).
//! The station (its approach and its simulated car), the simulated station and the
//! evaluation all take them from here, so `sim batch` measures what a station runs.
//! Pure: no I/O, no clock.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use thiserror::Error;

use crate::frames::{Base, Charger, Pose, Socket, orientation_from_angles};

/// The camera's errors: how the socket's true pose differs from the estimate the robot
/// starts from. The charger starts aligned with the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scenario {
    /// Initial θx of the charger relative to the true socket (deg).
    pub angle_x_deg: f64,
    /// Initial θy (deg).
    pub angle_y_deg: f64,
    /// Initial yaw about the socket axis (deg).
    pub yaw_deg: f64,
    /// Lateral position error of the estimate, in the socket's x–y plane (mm): the true
    /// mouth centre is here relative to the estimated one.
    pub offset_mm: [f64; 2],
    /// Seed of every random choice (sensor noise, bias, drift).
    pub seed: u64,
}

impl Default for Scenario {
    /// The paper's evaluation: 4° on both axes, no position error.
    fn default() -> Self {
        Self {
            angle_x_deg: 4.0,
            angle_y_deg: 4.0,
            yaw_deg: 0.0,
            offset_mm: [0.0, 0.0],
            seed: 1,
        }
    }
}

/// Where the station's camera says the socket is: 0.8 m in front of the robot, 0.6 m
/// up, its axis along the base's +x, its flat on top (`y_s` up).
#[must_use]
pub fn estimated_socket() -> Pose<Base, Socket> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0, //
        0.0, 1.0, 0.0,
    ));
    Pose::from_isometry(Isometry3::from_parts(
        Translation3::new(0.8, 0.0, 0.6),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// Where plug-in starts, as in the paper: the charger aligned with the estimated socket,
/// its face `standoff_m` in front of the estimated mouth.
#[must_use]
pub fn start_pose(estimate: &Pose<Base, Socket>, standoff_m: f64) -> Pose<Base, Charger> {
    let est = estimate.isometry();
    Pose::from_isometry(Isometry3::from_parts(
        Translation3::from(est.translation.vector + est.rotation * Vector3::z() * -standoff_m),
        est.rotation,
    ))
}

/// The true socket pose for a scenario: the estimate, shifted by the offset and turned
/// about its own mouth centre so the (estimate-aligned) charger has the scenario's angles.
#[must_use]
pub fn true_socket(estimate: &Pose<Base, Socket>, s: &Scenario) -> Pose<Base, Socket> {
    let est = estimate.isometry();
    let socket_from_charger = orientation_from_angles(
        s.angle_x_deg.to_radians(),
        s.angle_y_deg.to_radians(),
        s.yaw_deg.to_radians(),
    );
    let offset_b = est.rotation * Vector3::new(s.offset_mm[0], s.offset_mm[1], 0.0) * 1e-3;
    Pose::from_isometry(Isometry3::from_parts(
        Translation3::from(est.translation.vector + offset_b),
        est.rotation * socket_from_charger.inverse(),
    ))
}

// ---- The simulated car ----------------------------------------------------------------

/// How many phases a car's on-board charger uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Phases {
    /// L1 only.
    One,
    /// L1, L2, L3.
    Three,
}

impl Phases {
    /// 1 or 3.
    #[must_use]
    pub const fn count(self) -> u8 {
        match self {
            Self::One => 1,
            Self::Three => 3,
        }
    }
}

/// A simulated car: its battery and on-board charger. What its charger draws is
/// `sim::evse`'s physics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CarProfile {
    /// Usable battery capacity (kWh).
    pub battery_kwh: f64,
    /// The on-board charger's most AC power (kW).
    pub max_power_kw: f64,
    /// The phases it draws on.
    pub phases: Phases,
    /// Above this state of charge (%) the power falls linearly to a tenth at 100 %.
    pub taper_from_soc_pct: f64,
}

/// A car outside what a car can be: which field, and why.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("car: {field} {message}")]
pub struct CarError {
    /// The field (`battery_kwh`, `max_power_kw`, `taper_from_soc_pct`, `soc_pct`).
    pub field: &'static str,
    /// What it must be, and what it was.
    pub message: String,
}

impl CarProfile {
    /// A compact car: 40 kWh, 11 kW on three phases (assumption: the common European
    /// on-board charger).
    pub const COMPACT: Self = Self {
        battery_kwh: 40.0,
        max_power_kw: 11.0,
        phases: Phases::Three,
        taper_from_soc_pct: 80.0,
    };
    /// A city car: 22 kWh, 3.7 kW on one phase.
    pub const CITY: Self = Self {
        battery_kwh: 22.0,
        max_power_kw: 3.7,
        phases: Phases::One,
        taper_from_soc_pct: 85.0,
    };
    /// A large car: 77 kWh, 11 kW on three phases.
    pub const LARGE: Self = Self {
        battery_kwh: 77.0,
        max_power_kw: 11.0,
        phases: Phases::Three,
        taper_from_soc_pct: 80.0,
    };
    /// A demonstration pack of 10 Wh behind an 11 kW charger: a simulated charge of
    /// seconds, for tests and the simulated station's default car (decision: a session
    /// without a target charges until the car is full, and at a real car's size that is
    /// hours).
    pub const DEMO: Self = Self {
        battery_kwh: 0.01,
        max_power_kw: 11.0,
        phases: Phases::Three,
        taper_from_soc_pct: 80.0,
    };
    /// The documented profiles by name.
    pub const PROFILES: [(&'static str, Self); 4] = [
        ("compact", Self::COMPACT),
        ("city", Self::CITY),
        ("large", Self::LARGE),
        ("demo", Self::DEMO),
    ];

    /// A profile by name.
    #[must_use]
    pub fn named(name: &str) -> Option<Self> {
        Self::PROFILES
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, p)| *p)
    }

    /// Checks the numbers.
    ///
    /// # Errors
    /// [`CarError`] naming the field out of range.
    pub fn validate(&self) -> Result<(), CarError> {
        let bad = |field: &'static str, v: f64, range: &str| {
            Err(CarError {
                field,
                message: format!("must be {range}, got {v}"),
            })
        };
        if !(self.battery_kwh.is_finite() && self.battery_kwh > 0.0 && self.battery_kwh <= 250.0) {
            return bad("battery_kwh", self.battery_kwh, "in (0, 250]");
        }
        if !(self.max_power_kw.is_finite() && self.max_power_kw >= 1.0 && self.max_power_kw <= 43.0)
        {
            return bad("max_power_kw", self.max_power_kw, "in [1, 43] (AC)");
        }
        if !(self.taper_from_soc_pct.is_finite()
            && (0.0..=100.0).contains(&self.taper_from_soc_pct))
        {
            return bad("taper_from_soc_pct", self.taper_from_soc_pct, "in [0, 100]");
        }
        Ok(())
    }
}

/// A simulated car as it parks: what it is and its state of charge on arrival.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ParkedCar {
    /// Its battery and charger.
    pub profile: CarProfile,
    /// Its state of charge on arrival (%).
    pub soc_pct: f64,
}

impl Default for ParkedCar {
    /// The demonstration car at half charge: it charges to full in a few seconds.
    fn default() -> Self {
        Self {
            profile: CarProfile::DEMO,
            soc_pct: 50.0,
        }
    }
}

impl ParkedCar {
    /// Checks the profile and the state of charge.
    ///
    /// # Errors
    /// [`CarError`] naming the field out of range.
    pub fn validate(&self) -> Result<(), CarError> {
        self.profile.validate()?;
        if !(self.soc_pct.is_finite() && (0.0..=100.0).contains(&self.soc_pct)) {
            return Err(CarError {
                field: "soc_pct",
                message: format!("must be in [0, 100], got {}", self.soc_pct),
            });
        }
        Ok(())
    }
}
