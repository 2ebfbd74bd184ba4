//! The charging itself, as the EVSE (the charger's controller) sees it: the control pilot
//! and the proximity pilot of IEC 61851-1, the car behind them — its on-board charger and
//! battery — and the meter. Pure: no I/O, no clock; time enters as `dt_s`.
//!
//! # The control pilot (IEC 61851-1, Annex A)
//!
//! The EVSE drives the CP line from ±12 V through 1 kΩ: +12 V steady until it offers
//! power, then a 1 kHz square wave whose duty cycle says the most current the car may
//! draw. The car loads the line through a diode and 2.74 kΩ (connected: state B) and adds
//! 1.3 kΩ in parallel when it asks for power (state C; 270 Ω for D, a car that needs
//! ventilation). The diode passes only the positive half, so the high level is what the
//! divider gives over the diode's drop, and the low level stays −12 V:
//!
//! | state | car side | CP high (V) | meaning |
//! |---|---|---|---|
//! | A | nothing | 12 | no car |
//! | B | 2.74 kΩ | 9 | connected, not asking |
//! | C | 2.74 kΩ ‖ 1.3 kΩ = 882 Ω | 6 | asking for power |
//! | D | 2.74 kΩ ‖ 270 Ω = 246 Ω | 3 | asking, with ventilation |
//! | E | CP shorted to PE | 0 | fault: no pilot |
//! | F | — | −12 (EVSE) | the EVSE is not available |
//!
//! The EVSE classifies the measured high level in ±1 V bands around 12, 9, 6 and 3 V and
//! 0 V within 1 V as E; between bands it reads the line as faulted (E). Decision: the
//! bands are the standard's nominal ±1 V, the diode's drop 0.7 V.
//!
//! # The duty cycle and the current (IEC 61851-1, Table A.8)
//!
//! 10–85 %: `I = duty × 0.6 A`; above 85 to 96 %: `I = (duty − 64) × 2.5 A`; 5 %: digital
//! communication (ISO 15118) required; 100 % (no PWM, +12 V steady): no power offered.
//! The two lines do not meet: 85 % is 51 A, just above it 52.5 A, so 51–52.5 A cannot be
//! signalled and [`duty_for_current`] offers 51 A for (51, 52.5] A (an offer may be less than the
//! EVSE could give, never more). Elsewhere on 6–80 A [`duty_for_current`] and
//! [`current_for_duty`] are each other's inverse.
//!
//! # The proximity pilot (IEC 61851-1, Annex B; IEC 62196-2)
//!
//! A resistor between PP and PE in the cable's plug says what the cable carries: 1.5 kΩ
//! 13 A, 680 Ω 20 A, 220 Ω 32 A, 100 Ω 63 A. The EVSE never offers more than the cable's
//! rating. Decision: the EVSE reads a value between two nominal ones as the nearer on a
//! logarithmic scale, so any tolerance a real resistor has reads as its own rating, and
//! above 2× the 1.5 kΩ or open as no cable.
//!
//! # The car
//!
//! [`CarProfile`]: a battery (usable kWh), an on-board charger (its most power and its
//! phases), and a taper: above [`CarProfile::taper_from_soc_pct`] the power falls
//! linearly to a tenth at 100 %. The car asks for power (C) while its state of charge is
//! below its target and stops asking (C → B) when it reaches it. Its charger turns the AC
//! power into battery energy at [`CHARGER_EFFICIENCY`]; the meter counts the AC side.
//!
//! # What connects
//!
//! The pins are made only when their pins are in their sleeves ([`PinsMade`], from the
//! socket's physics): CP and PP make last and break first, so a half-inserted plug is
//! state A and pulling the plug opens the CP before the power pins break. The EVSE opens
//! its contactor the moment the CP leaves C or D.

use thiserror::Error;

pub use crate::bay::{CarError, CarProfile, Phases};

pub use crate::devices::CpState;

/// The EVSE's drive of the CP line (V).
pub const CP_DRIVE_V: f64 = 12.0;
/// The EVSE's series resistance on the CP line (Ω).
pub const CP_SERIES_OHM: f64 = 1000.0;
/// The car's CP diode's forward drop (V).
pub const CP_DIODE_DROP_V: f64 = 0.7;
/// The car's CP resistance when connected (Ω).
pub const CAR_CONNECTED_OHM: f64 = 2740.0;
/// The resistance the car adds in parallel to ask for power (Ω).
pub const CAR_ASKING_OHM: f64 = 1300.0;
/// The resistance the car adds in parallel to ask for power with ventilation (Ω).
pub const CAR_VENTILATION_OHM: f64 = 270.0;
/// The grid's phase voltage (V, 230 V Europe).
pub const PHASE_V: f64 = 230.0;
/// What the car's on-board charger turns into battery energy (assumption: typical 90 %).
pub const CHARGER_EFFICIENCY: f64 = 0.9;

/// What loads the CP line on the car's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CpLoad {
    /// Nothing: no car, or the CP pin not in its sleeve.
    Open,
    /// The car's 2.74 kΩ.
    Connected,
    /// 2.74 kΩ ‖ 1.3 kΩ.
    Asking,
    /// 2.74 kΩ ‖ 270 Ω.
    AskingVentilated,
    /// CP shorted to PE.
    Shorted,
}

impl CpLoad {
    /// The resistance to PE behind the diode (Ω), `None` when open.
    #[must_use]
    pub fn ohms(self) -> Option<f64> {
        let parallel = |a: f64, b: f64| a * b / (a + b);
        match self {
            Self::Open => None,
            Self::Connected => Some(CAR_CONNECTED_OHM),
            Self::Asking => Some(parallel(CAR_CONNECTED_OHM, CAR_ASKING_OHM)),
            Self::AskingVentilated => Some(parallel(CAR_CONNECTED_OHM, CAR_VENTILATION_OHM)),
            Self::Shorted => Some(0.0),
        }
    }

    /// The CP line's high level with this load (V): the divider of the EVSE's 1 kΩ and
    /// the car's resistance over the diode's drop; a short is 0 V (no diode in the way).
    #[must_use]
    pub fn high_level_v(self) -> f64 {
        match (self, self.ohms()) {
            (Self::Shorted, _) => 0.0,
            (_, None) => CP_DRIVE_V,
            (_, Some(r)) => {
                let i = (CP_DRIVE_V - CP_DIODE_DROP_V) / (CP_SERIES_OHM + r);
                CP_DRIVE_V - CP_SERIES_OHM * i
            }
        }
    }
}

/// What a PWM duty cycle offers the car.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DutyMeaning {
    /// At most this current per phase (A).
    Amps(f64),
    /// 5 %: digital communication (ISO 15118) required.
    Digital,
    /// 100 %: no PWM, no power offered.
    NoOffer,
}

/// A duty cycle or a current outside what the standard defines.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DutyError {
    /// The duty cycle (%) has no meaning (3–7 % is digital, 8–97 % a current, 100 % none).
    #[error("a duty cycle of {0} % has no meaning in IEC 61851-1 (5 %, 10–96 % or 100 %)")]
    Duty(f64),
    /// The EVSE cannot offer this current (A).
    #[error("an EVSE offers 6 to 80 A on the control pilot, not {0} A")]
    Current(f64),
}

/// What the car may draw at `duty_pct`.
///
/// # Errors
/// [`DutyError::Duty`] outside 5 %, 10–96 % and 100 % (and for a non-finite duty).
pub fn current_for_duty(duty_pct: f64) -> Result<DutyMeaning, DutyError> {
    if (duty_pct - 5.0).abs() < 1e-9 {
        Ok(DutyMeaning::Digital)
    } else if (duty_pct - 100.0).abs() < 1e-9 {
        Ok(DutyMeaning::NoOffer)
    } else if (10.0..=85.0).contains(&duty_pct) {
        Ok(DutyMeaning::Amps(duty_pct * 0.6))
    } else if duty_pct > 85.0 && duty_pct <= 96.0 {
        Ok(DutyMeaning::Amps((duty_pct - 64.0) * 2.5))
    } else {
        Err(DutyError::Duty(duty_pct))
    }
}

/// The duty cycle (%) that offers the most current not above `amps`: `amps` itself
/// except in the (51, 52.5] A gap between the standard's two lines (module docs), where
/// 51 A.
///
/// # Errors
/// [`DutyError::Current`] outside 6–80 A.
pub fn duty_for_current(amps: f64) -> Result<f64, DutyError> {
    if (6.0..=51.0).contains(&amps) {
        Ok(amps / 0.6)
    } else if amps > 51.0 && amps <= 52.5 {
        Ok(85.0)
    } else if amps > 52.5 && amps <= 80.0 {
        Ok(amps / 2.5 + 64.0)
    } else {
        Err(DutyError::Current(amps))
    }
}

/// What a cable carries, read from its PP resistor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum CableRating {
    /// 1.5 kΩ.
    A13,
    /// 680 Ω.
    A20,
    /// 220 Ω.
    A32,
    /// 100 Ω.
    A63,
}

impl CableRating {
    /// The nominal PP resistors, lowest first, with their ratings.
    pub const NOMINAL: [(f64, Self); 4] = [
        (100.0, Self::A63),
        (220.0, Self::A32),
        (680.0, Self::A20),
        (1500.0, Self::A13),
    ];

    /// The current it carries (A).
    #[must_use]
    pub const fn amps(self) -> f64 {
        match self {
            Self::A13 => 13.0,
            Self::A20 => 20.0,
            Self::A32 => 32.0,
            Self::A63 => 63.0,
        }
    }

    /// The rating of a PP resistance (Ω): the nearest nominal one on a logarithmic
    /// scale; `None` above twice 1.5 kΩ (no cable, or PP not made), or not positive.
    #[must_use]
    pub fn from_pp_ohms(ohms: f64) -> Option<Self> {
        if !(ohms.is_finite() && ohms > 0.0 && ohms <= 3000.0) {
            return None;
        }
        Self::NOMINAL
            .iter()
            .min_by(|a, b| {
                let d = |r: f64| (ohms.ln() - r.ln()).abs();
                d(a.0).total_cmp(&d(b.0))
            })
            .map(|(_, rating)| *rating)
    }

    /// The nominal PP resistance (Ω).
    #[must_use]
    pub fn pp_ohms(self) -> f64 {
        Self::NOMINAL
            .iter()
            .find(|(_, r)| *r == self)
            .map_or(f64::INFINITY, |(ohms, _)| *ohms)
    }
}

/// The AC power a car's charger takes at `soc_pct` when offered `amps` per phase (W): the
/// least of its own most and what the offer allows on its phases, times the taper above
/// [`CarProfile::taper_from_soc_pct`] (to a tenth at 100 %).
#[must_use]
pub fn charger_power_w(car: &CarProfile, soc_pct: f64, amps: f64) -> f64 {
    let offered_w = f64::from(car.phases.count()) * PHASE_V * amps.max(0.0);
    let taper = if soc_pct <= car.taper_from_soc_pct || car.taper_from_soc_pct >= 100.0 {
        1.0
    } else {
        let x =
            ((soc_pct - car.taper_from_soc_pct) / (100.0 - car.taper_from_soc_pct)).clamp(0.0, 1.0);
        1.0 - 0.9 * x
    };
    (car.max_power_kw * 1e3).min(offered_w) * taper
}

/// A car in the bay: its profile, its state of charge and where it stops asking.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Car {
    /// What it is.
    pub profile: CarProfile,
    /// Its state of charge now (%).
    pub soc_pct: f64,
    /// It stops asking for power here (%; 100 is full).
    pub target_soc_pct: f64,
}

impl Car {
    /// Whether it asks for power (C) once connected.
    #[must_use]
    pub fn wants_power(&self) -> bool {
        self.soc_pct < self.target_soc_pct.min(100.0) - 1e-9
    }

    /// Charges for `dt_s` at `ac_power_w` of AC power: the battery gains that times the
    /// charger's efficiency, up to its target.
    pub fn charge(&mut self, ac_power_w: f64, dt_s: f64) {
        let gained_kwh = ac_power_w.max(0.0) * CHARGER_EFFICIENCY * dt_s / 3.6e6;
        let soc = self.soc_pct + 100.0 * gained_kwh / self.profile.battery_kwh;
        self.soc_pct = soc.min(self.target_soc_pct.min(100.0)).max(self.soc_pct);
    }
}

/// The energy meter on the EVSE's output: its register and the instantaneous values.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Meter {
    /// The energy register (Wh), only ever rising.
    pub energy_wh: f64,
    /// Active power now (W).
    pub power_w: f64,
    /// Current per phase now (A; L1, L2, L3).
    pub current_a: [f64; 3],
    /// Voltage per phase (V).
    pub voltage_v: [f64; 3],
}

impl Meter {
    /// Counts `power_w` drawn on `phases` for `dt_s`.
    pub fn count(&mut self, power_w: f64, phases: Phases, dt_s: f64) {
        let n = usize::from(phases.count());
        let per_phase_a = power_w.max(0.0) / (PHASE_V * f64::from(phases.count()));
        self.power_w = power_w.max(0.0);
        self.voltage_v = [PHASE_V; 3];
        for (i, c) in self.current_a.iter_mut().enumerate() {
            *c = if i < n { per_phase_a } else { 0.0 };
        }
        self.energy_wh += self.power_w * dt_s / 3600.0;
    }
}

/// Which of the connector's signal and power contacts are made (their pins in their
/// sleeves), from the socket's physics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct PinsMade {
    /// Proximity pilot.
    pub pp: bool,
    /// Control pilot.
    pub cp: bool,
    /// Protective earth.
    pub pe: bool,
    /// N, L1, L2, L3 all made.
    pub power: bool,
}

/// Faults the simulated EVSE can be given (the simulated station's fault port).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EvseFaults {
    /// CP shorted to PE (state E).
    pub cp_shorted: bool,
    /// The EVSE itself faulted (it drives −12 V: state F).
    pub evse_fault: bool,
    /// The meter does not answer.
    pub meter_lost: bool,
    /// The car never asks for power (it stays in B).
    pub car_never_asks: bool,
    /// The car's pilot wire is broken: the EVSE sees no car (A) with the plug in.
    pub car_pilot_open: bool,
}

/// What the EVSE measures and does, each step.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EvseStatus {
    /// The CP line's state.
    pub cp: CpState,
    /// Its high level (V).
    pub cp_high_v: f64,
    /// The PWM duty cycle (%), `None` while it offers nothing (+12 V steady, or −12 V).
    pub duty_pct: Option<f64>,
    /// The cable's rating from PP, `None` without a cable (or PP not made).
    pub cable: Option<CableRating>,
    /// The current offered per phase (A), 0 when nothing is.
    pub offered_a: f64,
    /// Whether the contactor is closed.
    pub contactor_closed: bool,
    /// The meter, `None` when it does not answer.
    pub meter: Option<Meter>,
}

/// A simulated AC EVSE: its pilot, its contactor and its meter, and the car in the bay.
#[derive(Debug, Clone, PartialEq)]
pub struct Evse {
    /// The most the station's supply gives per phase (A).
    supply_a: f64,
    /// The cable's PP resistor (Ω): the EVSE's own tethered cable.
    cable_pp_ohms: f64,
    /// The current limit charging was enabled with, `None` while disabled.
    enabled_a: Option<f64>,
    contactor_closed: bool,
    meter: Meter,
    /// The car in the bay, if any.
    pub car: Option<Car>,
    /// Faults in force.
    pub faults: EvseFaults,
}

impl Evse {
    /// An EVSE of `supply_a` per phase with a tethered cable of `cable`, no car, not
    /// charging.
    #[must_use]
    pub fn new(supply_a: f64, cable: CableRating) -> Self {
        Self {
            supply_a,
            cable_pp_ohms: cable.pp_ohms(),
            enabled_a: None,
            contactor_closed: false,
            meter: Meter::default(),
            car: None,
            faults: EvseFaults::default(),
        }
    }

    /// Charging allowed up to `amps` per phase: the pilot offers the least of that, the
    /// supply and the cable (from the next step on).
    ///
    /// # Errors
    /// [`DutyError::Current`] if `amps` cannot be offered (outside 6–80 A).
    pub fn enable(&mut self, amps: f64) -> Result<(), DutyError> {
        duty_for_current(amps)?;
        self.enabled_a = Some(amps);
        Ok(())
    }

    /// Charging stopped: the PWM off (+12 V steady) and the contactor open, at once.
    pub fn disable(&mut self) {
        self.enabled_a = None;
        self.contactor_closed = false;
    }

    /// The meter's register now (Wh), whatever the meter's link.
    #[must_use]
    pub const fn energy_wh(&self) -> f64 {
        self.meter.energy_wh
    }

    /// One step of `dt_s` with the connector's contacts as `pins` says: the CP and PP
    /// are read, the contactor follows the car's request, the car draws and the meter
    /// counts. The contactor opens the moment the CP leaves C or D — in the same step as
    /// a CP pin breaking, before any power pin can.
    pub fn step(&mut self, pins: PinsMade, dt_s: f64) -> EvseStatus {
        let cable = if pins.pp {
            CableRating::from_pp_ohms(self.cable_pp_ohms)
        } else {
            None
        };
        let offered_a = match (self.enabled_a, cable) {
            (Some(limit), Some(cable)) if !self.faults.evse_fault => {
                limit.min(self.supply_a).min(cable.amps())
            }
            _ => 0.0,
        };
        // What the EVSE drives: −12 V when faulted, a PWM when it offers a current.
        let pwm = offered_a >= 6.0;
        let duty_pct = if pwm {
            duty_for_current(offered_a).ok()
        } else {
            None
        };
        let load = match &self.car {
            _ if !pins.cp || self.faults.car_pilot_open => CpLoad::Open,
            _ if self.faults.cp_shorted => CpLoad::Shorted,
            None => CpLoad::Open,
            // A car asks only when a PWM offers it a current (state B2 → C).
            Some(car) if pwm && car.wants_power() && !self.faults.car_never_asks => CpLoad::Asking,
            Some(_) => CpLoad::Connected,
        };
        let cp_high_v = if self.faults.evse_fault {
            -CP_DRIVE_V
        } else {
            load.high_level_v()
        };
        let cp = CpState::from_high_level_v(cp_high_v);
        self.contactor_closed = pwm && cp.asks_for_power();
        // Current flows only through made power pins and a closed contactor.
        let power_w = match &mut self.car {
            Some(car) if self.contactor_closed && pins.power && pins.pe => {
                let w = charger_power_w(&car.profile, car.soc_pct, offered_a);
                car.charge(w, dt_s);
                w
            }
            _ => 0.0,
        };
        let phases = self.car.map_or(Phases::Three, |c| c.profile.phases);
        self.meter.count(power_w, phases, dt_s);
        EvseStatus {
            cp,
            cp_high_v,
            duty_pct,
            cable,
            offered_a,
            contactor_closed: self.contactor_closed,
            meter: (!self.faults.meter_lost).then_some(self.meter),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cp_levels_of_each_load_are_the_standards_and_classify_back() {
        for (load, volts, state) in [
            (CpLoad::Open, 12.0, CpState::A),
            (CpLoad::Connected, 9.0, CpState::B),
            (CpLoad::Asking, 6.0, CpState::C),
            (CpLoad::AskingVentilated, 3.0, CpState::D),
            (CpLoad::Shorted, 0.0, CpState::E),
        ] {
            let v = load.high_level_v();
            assert!(
                (v - volts).abs() < 0.35,
                "{load:?}: {v} V, nominal {volts} V"
            );
            assert_eq!(CpState::from_high_level_v(v), state, "{load:?} at {v} V");
        }
        assert_eq!(CpState::from_high_level_v(-12.0), CpState::F);
        // Between the bands is a fault, not the nearer state.
        assert_eq!(CpState::from_high_level_v(7.5), CpState::E);
        assert_eq!(CpState::from_high_level_v(10.5), CpState::E);
    }

    #[test]
    fn duty_and_current_are_each_others_inverse_over_the_range() {
        let mut a = 6.0;
        while a <= 80.0 {
            let duty = duty_for_current(a).unwrap();
            assert!((10.0..=96.0).contains(&duty), "{a} A → {duty} %");
            let expected = if a > 51.0 && a <= 52.5 { 51.0 } else { a };
            match current_for_duty(duty).unwrap() {
                DutyMeaning::Amps(back) => {
                    assert!((back - expected).abs() < 1e-9, "{a} → {duty} → {back}");
                }
                other => panic!("{a} A → {duty} % → {other:?}"),
            }
            a += 0.5;
        }
        // The standard's own examples: 16 A at 26.7 %, 32 A at 53.3 %, 63 A at 89.2 %.
        assert!((duty_for_current(16.0).unwrap() - 26.67).abs() < 0.01);
        assert!((duty_for_current(32.0).unwrap() - 53.33).abs() < 0.01);
        assert!((duty_for_current(63.0).unwrap() - 89.2).abs() < 0.01);
        assert_eq!(current_for_duty(5.0), Ok(DutyMeaning::Digital));
        assert_eq!(current_for_duty(100.0), Ok(DutyMeaning::NoOffer));
        for bad in [0.0, 7.0, 97.0, 99.0, f64::NAN] {
            assert!(current_for_duty(bad).is_err(), "{bad} %");
        }
        for bad in [5.9, 80.1, -1.0, f64::NAN] {
            assert!(duty_for_current(bad).is_err(), "{bad} A");
        }
    }

    #[test]
    fn the_pp_resistor_reads_as_its_cable_rating_within_any_tolerance() {
        for (ohms, rating) in CableRating::NOMINAL {
            for k in [0.8, 1.0, 1.2] {
                assert_eq!(
                    CableRating::from_pp_ohms(ohms * k),
                    Some(rating),
                    "{ohms} Ω × {k}"
                );
            }
            assert!((rating.pp_ohms() - ohms).abs() < 1e-12);
        }
        assert_eq!(CableRating::from_pp_ohms(f64::INFINITY), None);
        assert_eq!(CableRating::from_pp_ohms(5000.0), None);
        assert_eq!(CableRating::from_pp_ohms(0.0), None);
        assert!((CableRating::A32.amps() - 32.0).abs() < 1e-12);
    }

    #[test]
    fn a_car_tapers_above_its_knee_and_stops_asking_at_its_target() {
        let p = CarProfile::COMPACT;
        p.validate().unwrap();
        // 16 A on three phases is 11.04 kW, over its 11 kW charger: the charger's limit.
        assert!((charger_power_w(&p, 50.0, 16.0) - 11_000.0).abs() < 1e-6);
        // 10 A: the offer's limit.
        assert!((charger_power_w(&p, 50.0, 10.0) - 6_900.0).abs() < 1e-6);
        // Above 80 %, linearly down to a tenth at 100 %.
        assert!((charger_power_w(&p, 90.0, 16.0) - 11_000.0 * 0.55).abs() < 1e-6);
        assert!((charger_power_w(&p, 100.0, 16.0) - 1_100.0).abs() < 1e-6);

        let mut car = Car {
            profile: CarProfile::CITY,
            soc_pct: 79.0,
            target_soc_pct: 80.0,
        };
        assert!(car.wants_power());
        // 3.7 kW for an hour into 22 kWh at 90 %: more than the 1 % to go.
        car.charge(3_700.0, 3600.0);
        assert!((car.soc_pct - 80.0).abs() < 1e-12);
        assert!(!car.wants_power());
        // 220 Wh of AC is 198 Wh in a 22 kWh battery: 0.9 %.
        let mut car = Car {
            soc_pct: 10.0,
            ..car
        };
        car.charge(220.0, 3600.0);
        assert!((car.soc_pct - 10.9).abs() < 1e-9, "{}", car.soc_pct);

        let bad = CarProfile {
            battery_kwh: 0.0,
            ..CarProfile::COMPACT
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("battery_kwh")
        );
        assert_eq!(CarProfile::named("city"), Some(CarProfile::CITY));
        assert_eq!(CarProfile::named("truck"), None);
    }

    #[test]
    fn the_meter_counts_energy_and_splits_the_current_over_the_phases() {
        let mut m = Meter::default();
        m.count(6_900.0, Phases::Three, 1800.0);
        assert!((m.energy_wh - 3_450.0).abs() < 1e-9);
        assert!((m.current_a[0] - 10.0).abs() < 1e-9 && (m.current_a[2] - 10.0).abs() < 1e-9);
        m.count(2_300.0, Phases::One, 3600.0);
        assert!((m.energy_wh - 5_750.0).abs() < 1e-9);
        assert_eq!(m.current_a[1..], [0.0, 0.0]);
        assert!((m.current_a[0] - 10.0).abs() < 1e-9);
        // The register never runs backwards.
        m.count(-100.0, Phases::One, 10.0);
        assert!((m.energy_wh - 5_750.0).abs() < 1e-9);
    }

    const ALL: PinsMade = PinsMade {
        pp: true,
        cp: true,
        pe: true,
        power: true,
    };

    fn bay(soc: f64, target: f64) -> Evse {
        let mut evse = Evse::new(32.0, CableRating::A32);
        evse.car = Some(Car {
            profile: CarProfile::COMPACT,
            soc_pct: soc,
            target_soc_pct: target,
        });
        evse
    }

    #[test]
    fn a_charge_goes_a_b_c_and_back_to_b_at_the_target_with_the_contactor_following() {
        let mut evse = bay(50.0, 50.1);
        // The plug half in: CP not made, state A; nothing offered.
        let half = PinsMade { cp: false, ..ALL };
        let s = evse.step(half, 0.1);
        assert_eq!((s.cp, s.contactor_closed), (CpState::A, false));
        // Seated: B at 9 V, +12 V steady (no PWM) until charging is enabled.
        let s = evse.step(ALL, 0.1);
        assert_eq!(
            (s.cp, s.duty_pct, s.cable),
            (CpState::B, None, Some(CableRating::A32))
        );
        // Enabled at 16 A: a 26.7 % PWM, the car asks (C), the contactor closes.
        evse.enable(16.0).unwrap();
        let s = evse.step(ALL, 1.0);
        assert_eq!(s.cp, CpState::C);
        assert!(s.contactor_closed && (s.duty_pct.unwrap() - 26.67).abs() < 0.01);
        let m = s.meter.unwrap();
        assert!((m.power_w - 11_000.0).abs() < 1e-6, "{m:?}");
        // 0.1 % of 40 kWh is 40 Wh of battery, 44.4 Wh of AC at 11 kW: about 15 s.
        let mut t = 1.0_f64;
        loop {
            let s = evse.step(ALL, 0.1);
            t += 0.1;
            if s.cp == CpState::B {
                assert!(!s.contactor_closed);
                break;
            }
            assert!(t < 60.0, "the car never stopped asking");
        }
        assert!((t - 15.5).abs() < 1.0, "stopped after {t} s");
        let car = evse.car.unwrap();
        assert!((car.soc_pct - 50.1).abs() < 1e-9);
        // The meter's register is the AC energy: the battery's over the efficiency.
        let battery_wh = 0.1 / 100.0 * 40_000.0;
        assert!(
            (evse.energy_wh() - battery_wh / CHARGER_EFFICIENCY).abs()
                < 11_000.0 * 0.1 / 3600.0 + 1e-9
        );
    }

    #[test]
    fn pulling_the_plug_breaks_the_cp_and_opens_the_contactor_before_a_power_pin() {
        let mut evse = bay(20.0, 80.0);
        evse.enable(32.0).unwrap();
        assert!(evse.step(ALL, 0.01).contactor_closed);
        // The CP pin breaks first: A, the contactor open in the same step, no power.
        let cp_broken = PinsMade { cp: false, ..ALL };
        let s = evse.step(cp_broken, 0.01);
        assert_eq!((s.cp, s.contactor_closed), (CpState::A, false));
        assert!(s.meter.unwrap().power_w.abs() < 1e-12);
        // Re-seated, it charges again only because it is still enabled.
        assert!(evse.step(ALL, 0.01).contactor_closed);
        evse.disable();
        let s = evse.step(ALL, 0.01);
        assert_eq!((s.cp, s.contactor_closed), (CpState::B, false));
    }

    #[test]
    fn the_offer_is_the_least_of_the_limit_the_supply_and_the_cable() {
        let mut evse = Evse::new(25.0, CableRating::A20);
        evse.car = bay(10.0, 90.0).car;
        evse.enable(32.0).unwrap();
        let s = evse.step(ALL, 0.01);
        assert!((s.offered_a - 20.0).abs() < 1e-12);
        assert!((s.duty_pct.unwrap() - 20.0 / 0.6).abs() < 1e-9);
        // Without PP (the cable's plug not made) nothing is offered.
        let s = evse.step(PinsMade { pp: false, ..ALL }, 0.01);
        assert_eq!(
            (s.offered_a, s.duty_pct, s.contactor_closed),
            (0.0, None, false)
        );
        assert!(evse.enable(5.0).is_err());
    }

    #[test]
    fn each_fault_shows_as_the_standard_says_and_stops_the_power() {
        let run = |faults: EvseFaults| {
            let mut evse = bay(20.0, 80.0);
            evse.enable(16.0).unwrap();
            evse.faults = faults;
            evse.step(ALL, 0.01)
        };
        let s = run(EvseFaults {
            cp_shorted: true,
            ..EvseFaults::default()
        });
        assert_eq!((s.cp, s.contactor_closed), (CpState::E, false));
        let s = run(EvseFaults {
            evse_fault: true,
            ..EvseFaults::default()
        });
        assert_eq!(
            (s.cp, s.contactor_closed, s.duty_pct),
            (CpState::F, false, None)
        );
        let s = run(EvseFaults {
            car_never_asks: true,
            ..EvseFaults::default()
        });
        assert_eq!((s.cp, s.contactor_closed), (CpState::B, false));
        let s = run(EvseFaults {
            meter_lost: true,
            ..EvseFaults::default()
        });
        assert_eq!(
            (s.cp, s.contactor_closed, s.meter),
            (CpState::C, true, None)
        );
    }
}
