//! The simulated EVSE: [`crate::sim::evse`]'s pilot, contactor and meter, stepped by the
//! physics loop from which contacts the plug has made, and served over Modbus TCP with
//! the ESP32-EVSE register map ([`crate::drivers::evse::registers`]), so the station's
//! driver talks to it as to the real controller.
//!
//! * [`SimulatedEvse`] — the device's behaviour: the EVSE, the car in the bay, and the
//!   session counters an ESP32-EVSE keeps (a session begins when a car is seen and ends
//!   when it leaves; its energy register counts from zero). Pure.
//! * [`RegisterFile`] — the holding registers as served: what the station wrote (enabled,
//!   the current set-point) and what the device last published. Reads and writes are
//!   checked as the firmware checks them. Pure.
//! * [`serve_evse`] — the Modbus TCP server (`tokio-modbus`) over a shared
//!   [`RegisterFile`]; the physics thread publishes into it once per controller cycle.
//!
//! Decisions where the register map is silent:
//! * A read or write outside the served registers is exception 02 (illegal data
//!   address); a write to a read-only register is 02 as well; a flag other than 0 or 1,
//!   or a current outside 6–80 A, is 03 (illegal data value).
//! * A lost meter (the fault) makes every read that touches the meter block exception 04
//!   (server device failure): the station sees the meter gone, not a meter reading 0.
//! * The unit id is not checked: over TCP the controller answers any (as most gateways
//!   and the firmware do).
//! * Error bits: a shorted CP (E) sets bit 0 (pilot fault); the EVSE's own fault (F) sets
//!   bit 4 (residual current monitor tripped, the commonest reason an EVSE goes
//!   unavailable).

use std::future;
use std::sync::{Arc, Mutex, PoisonError};

use tokio::net::TcpListener;
use tokio_modbus::server::tcp::{Server, accept_tcp_connection};
use tokio_modbus::{ExceptionCode, Request, Response};
use tokio_util::sync::CancellationToken;

use crate::devices::CpState;
use crate::drivers::evse::registers::{
    self, CHARGING_CURRENT, ENABLED, EvseReading, EvseState, METER_BLOCK, METER_BLOCK_LEN,
    MeterReading, STATE_BLOCK, STATE_BLOCK_LEN, StatusReading,
};
use crate::sim::evse::{CableRating, Car, Evse, EvseFaults, PinsMade};

/// The simulated station's supply per phase (A): a 22 kW connection.
pub const SUPPLY_A: f64 = 32.0;
/// Its tethered cable: 32 A (220 Ω on PP).
pub const CABLE: CableRating = CableRating::A32;
/// The set-point the EVSE powers up with (A), as the firmware's default current.
pub const DEFAULT_CURRENT_A: f64 = 16.0;

/// Error bit 0: pilot fault.
const ERROR_PILOT_FAULT: u32 = 1;
/// Error bit 4: residual current monitor tripped.
const ERROR_RCM_TRIGGERED: u32 = 1 << 4;

/// What the station has written: whether charging is enabled and the current limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvseSettings {
    /// Register 103.
    pub enabled: bool,
    /// Register 106 (A).
    pub current_a: f64,
}

/// The session an ESP32-EVSE counts: from a car seen on CP to the car gone.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SessionClock {
    session_s: f64,
    charging_s: f64,
    /// The meter's total when the session began (Wh).
    energy_from_wh: f64,
}

/// The simulated EVSE and the car behind it.
#[derive(Debug, Clone)]
pub struct SimulatedEvse {
    evse: Evse,
    /// The current it was last enabled with, `None` while disabled.
    applied_a: Option<f64>,
    session: Option<SessionClock>,
    contactor_closed: bool,
}

impl Default for SimulatedEvse {
    fn default() -> Self {
        Self::new()
    }
}

impl SimulatedEvse {
    /// An EVSE on [`SUPPLY_A`] with its [`CABLE`], no car, charging disabled.
    #[must_use]
    pub fn new() -> Self {
        Self {
            evse: Evse::new(SUPPLY_A, CABLE),
            applied_a: None,
            session: None,
            contactor_closed: false,
        }
    }

    /// A new car in the bay (the plug is out, so the pilot reads A until it seats).
    pub fn park(&mut self, car: Car) {
        self.evse.car = Some(car);
    }

    /// The car in the bay.
    #[must_use]
    pub const fn car(&self) -> Option<&Car> {
        self.evse.car.as_ref()
    }

    /// Whether the contactor closed at the last step.
    #[must_use]
    pub const fn contactor_closed(&self) -> bool {
        self.contactor_closed
    }

    /// The meter's total register (Wh), over every session.
    #[must_use]
    pub const fn total_energy_wh(&self) -> f64 {
        self.evse.energy_wh()
    }

    /// The faults in force, to change.
    pub const fn faults_mut(&mut self) -> &mut EvseFaults {
        &mut self.evse.faults
    }

    /// The car stops asking at `soc_pct` (the fault "the car stops at a given state of
    /// charge"); without a car, nothing.
    pub fn car_stops_at(&mut self, soc_pct: f64) {
        if let Some(car) = &mut self.evse.car {
            car.target_soc_pct = soc_pct.clamp(0.0, 100.0);
        }
    }

    /// One step of `dt_s`: the station's `settings` applied, the pilot read through the
    /// contacts `pins` has made, the car charged and the meter counted. Returns what the
    /// registers show, and whether the meter answers.
    pub fn step(
        &mut self,
        settings: EvseSettings,
        pins: PinsMade,
        dt_s: f64,
    ) -> (EvseReading, bool) {
        let want = settings.enabled.then_some(settings.current_a);
        if want != self.applied_a {
            match want {
                // The register file only holds an offerable current (6–80 A).
                Some(a) if self.evse.enable(a).is_ok() => {}
                _ => self.evse.disable(),
            }
            self.applied_a = want;
        }
        let status = self.evse.step(pins, dt_s);
        self.contactor_closed = status.contactor_closed;
        let total_wh = self.evse.energy_wh();
        self.session = match (status.cp, self.session) {
            (CpState::A, _) => None,
            (_, None) => Some(SessionClock {
                session_s: 0.0,
                charging_s: 0.0,
                energy_from_wh: total_wh,
            }),
            (_, Some(mut s)) => {
                s.session_s += dt_s;
                if status.contactor_closed {
                    s.charging_s += dt_s;
                }
                Some(s)
            }
        };
        let meter = status.meter.unwrap_or_default();
        let session = self.session;
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // non-negative, < 2^32
        let whole = |x: f64| x.max(0.0).floor().min(f64::from(u32::MAX)) as u32;
        let mut error_bits = 0;
        if self.evse.faults.cp_shorted {
            error_bits |= ERROR_PILOT_FAULT;
        }
        if self.evse.faults.evse_fault {
            error_bits |= ERROR_RCM_TRIGGERED;
        }
        let reading = EvseReading {
            status: StatusReading {
                state: EvseState {
                    cp: status.cp,
                    pwm: status.duty_pct.is_some(),
                },
                error_bits,
                enabled: settings.enabled,
                charging_current_a: settings.current_a,
            },
            meter: MeterReading {
                power_w: meter.power_w,
                session_s: session.map_or(0, |s| whole(s.session_s)),
                charging_s: session.map_or(0, |s| whole(s.charging_s)),
                energy_wh: session.map_or(0, |s| whole(total_wh - s.energy_from_wh)),
                voltage_v: meter.voltage_v,
                current_a: meter.current_a,
            },
        };
        (reading, status.meter.is_some())
    }
}

/// The holding registers as the simulated EVSE serves them.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterFile {
    settings: EvseSettings,
    state: [u16; STATE_BLOCK_LEN],
    meter: [u16; METER_BLOCK_LEN],
    meter_answers: bool,
}

impl Default for RegisterFile {
    fn default() -> Self {
        Self::new()
    }
}

impl RegisterFile {
    /// Powered up: state A, charging disabled, the default current.
    #[must_use]
    pub fn new() -> Self {
        let settings = EvseSettings {
            enabled: false,
            current_a: DEFAULT_CURRENT_A,
        };
        let (state, meter) = registers::encode(&EvseReading {
            status: StatusReading {
                state: EvseState {
                    cp: CpState::A,
                    pwm: false,
                },
                error_bits: 0,
                enabled: settings.enabled,
                charging_current_a: settings.current_a,
            },
            meter: MeterReading::default(),
        });
        Self {
            settings,
            state,
            meter,
            meter_answers: true,
        }
    }

    /// What the station has written.
    #[must_use]
    pub const fn settings(&self) -> EvseSettings {
        self.settings
    }

    /// The device's newest reading.
    pub fn publish(&mut self, reading: &EvseReading, meter_answers: bool) {
        let (state, meter) = registers::encode(reading);
        self.state = state;
        self.meter = meter;
        self.meter_answers = meter_answers;
    }

    /// Function 03: `count` registers from `address`, all within one block.
    ///
    /// # Errors
    /// 03 for a count of 0 or over 125 (the protocol's limit); 02 outside the blocks; 04
    /// for the meter block while the meter is lost.
    pub fn read(&self, address: u16, count: u16) -> Result<Vec<u16>, ExceptionCode> {
        if count == 0 || count > 125 {
            return Err(ExceptionCode::IllegalDataValue);
        }
        let within = |first: u16, block: &[u16]| {
            let start = usize::from(address.checked_sub(first)?);
            block
                .get(start..start + usize::from(count))
                .map(<[u16]>::to_vec)
        };
        if let Some(words) = within(STATE_BLOCK, &self.state) {
            return Ok(words);
        }
        match within(METER_BLOCK, &self.meter) {
            Some(_) if !self.meter_answers => Err(ExceptionCode::ServerDeviceFailure),
            Some(words) => Ok(words),
            None => Err(ExceptionCode::IllegalDataAddress),
        }
    }

    /// Functions 06 and 16: `words` from `address`. Only [`ENABLED`] (0 or 1) and
    /// [`CHARGING_CURRENT`] (6–80 A × 10) are written; every word is checked before any
    /// is taken.
    ///
    /// # Errors
    /// 02 for any other register (or none), 03 for a value out of range.
    pub fn write(&mut self, address: u16, words: &[u16]) -> Result<(), ExceptionCode> {
        if words.is_empty() || words.len() > 123 {
            return Err(ExceptionCode::IllegalDataValue);
        }
        let mut settings = self.settings;
        for (register, &word) in (address..).zip(words) {
            match register {
                ENABLED => {
                    settings.enabled = match word {
                        0 => false,
                        1 => true,
                        _ => return Err(ExceptionCode::IllegalDataValue),
                    };
                }
                CHARGING_CURRENT => {
                    let amps = f64::from(word) / 10.0;
                    if registers::charging_current_word(amps).is_err() {
                        return Err(ExceptionCode::IllegalDataValue);
                    }
                    settings.current_a = amps;
                }
                _ => return Err(ExceptionCode::IllegalDataAddress),
            }
        }
        self.settings = settings;
        // Read back at once, as the firmware's registers are.
        self.state[usize::from(ENABLED - STATE_BLOCK)] = u16::from(settings.enabled);
        if let Ok(word) = registers::charging_current_word(settings.current_a) {
            self.state[usize::from(CHARGING_CURRENT - STATE_BLOCK)] = word;
        }
        Ok(())
    }
}

/// The register file shared by the server's connections and the physics thread.
pub type SharedRegisters = Arc<Mutex<RegisterFile>>;

/// Locks `registers`: a panic elsewhere while holding it cannot leave it half-written
/// (every change is whole), so a poisoned lock is still good.
pub fn lock(registers: &SharedRegisters) -> std::sync::MutexGuard<'_, RegisterFile> {
    registers.lock().unwrap_or_else(PoisonError::into_inner)
}

/// One connection's view of the registers.
#[derive(Debug, Clone)]
struct ModbusService {
    registers: SharedRegisters,
}

impl tokio_modbus::server::Service for ModbusService {
    type Request = Request<'static>;
    type Response = Response;
    type Exception = ExceptionCode;
    type Future = future::Ready<Result<Response, ExceptionCode>>;

    fn call(&self, request: Self::Request) -> Self::Future {
        let mut registers = lock(&self.registers);
        future::ready(match request {
            Request::ReadHoldingRegisters(address, count) => registers
                .read(address, count)
                .map(Response::ReadHoldingRegisters),
            Request::WriteSingleRegister(address, word) => registers
                .write(address, &[word])
                .map(|()| Response::WriteSingleRegister(address, word)),
            Request::WriteMultipleRegisters(address, words) => {
                let count = u16::try_from(words.len()).unwrap_or(u16::MAX);
                registers
                    .write(address, &words)
                    .map(|()| Response::WriteMultipleRegisters(address, count))
            }
            _ => Err(ExceptionCode::IllegalFunction),
        })
    }
}

/// Serves `registers` over Modbus TCP on `listener` until `cancel`.
pub async fn serve_evse(
    listener: TcpListener,
    registers: SharedRegisters,
    cancel: CancellationToken,
) {
    let server = Server::new(listener);
    let on_connected = |stream, address| {
        let service = ModbusService {
            registers: registers.clone(),
        };
        async move { accept_tcp_connection(stream, address, move |_| Ok(Some(service.clone()))) }
    };
    let on_error = |e| tracing::debug!("simulated EVSE: a Modbus connection failed: {e}");
    let result = server
        .serve_until(&on_connected, on_error, async move {
            cancel.cancelled().await;
        })
        .await;
    if let Err(e) = result {
        tracing::warn!("simulated EVSE's Modbus server stopped: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bay::CarProfile;

    const SEATED: PinsMade = PinsMade {
        pp: true,
        cp: true,
        pe: true,
        power: true,
    };
    const DT: f64 = 0.008;

    fn car(soc_pct: f64) -> Car {
        Car {
            profile: CarProfile::COMPACT,
            soc_pct,
            target_soc_pct: 100.0,
        }
    }

    fn enabled(current_a: f64) -> EvseSettings {
        EvseSettings {
            enabled: true,
            current_a,
        }
    }

    #[test]
    fn a_session_starts_when_the_car_is_seen_and_counts_its_own_energy() {
        let mut evse = SimulatedEvse::new();
        evse.park(car(20.0));
        let off = EvseSettings {
            enabled: false,
            current_a: 16.0,
        };
        let (r, meter) = evse.step(off, PinsMade::default(), DT);
        assert_eq!(r.status.state.cp, CpState::A);
        assert!(meter);
        let (r, _) = evse.step(off, SEATED, DT);
        assert_eq!((r.status.state.cp, r.status.state.pwm), (CpState::B, false));
        // Enabled: the PWM offers 16 A, the car asks, the contactor closes, energy flows.
        let mut last = r;
        for _ in 0..1000 {
            (last, _) = evse.step(enabled(16.0), SEATED, DT);
        }
        assert_eq!(
            (last.status.state.cp, last.status.state.pwm),
            (CpState::C, true)
        );
        let m = last.meter;
        assert!((m.power_w - 11_000.0).abs() < 1.0, "{last:?}");
        // 8 s at 11 kW is 24.4 Wh; the register shows whole Wh.
        assert!((23..=25).contains(&m.energy_wh), "{last:?}");
        assert!((7..=8).contains(&m.session_s), "{last:?}");
        assert!((7..=8).contains(&m.charging_s), "{last:?}");
        // The car leaves: the session ends, its counters clear.
        let (r, _) = evse.step(enabled(16.0), PinsMade::default(), DT);
        assert_eq!(
            (r.status.state.cp, r.meter.energy_wh, r.meter.session_s),
            (CpState::A, 0, 0)
        );
    }

    #[test]
    fn faults_show_in_the_state_and_the_error_bits() {
        let mut evse = SimulatedEvse::new();
        evse.park(car(20.0));
        evse.faults_mut().cp_shorted = true;
        let (r, _) = evse.step(enabled(16.0), SEATED, DT);
        assert_eq!(
            (r.status.state.cp, r.status.error_bits),
            (CpState::E, ERROR_PILOT_FAULT)
        );
        evse.faults_mut().cp_shorted = false;
        evse.faults_mut().evse_fault = true;
        let (r, _) = evse.step(enabled(16.0), SEATED, DT);
        assert_eq!(
            (r.status.state.cp, r.status.error_bits),
            (CpState::F, ERROR_RCM_TRIGGERED)
        );
        evse.faults_mut().evse_fault = false;
        evse.faults_mut().meter_lost = true;
        let (_, meter) = evse.step(enabled(16.0), SEATED, DT);
        assert!(!meter);
        evse.faults_mut().meter_lost = false;
        evse.car_stops_at(20.0);
        let (r, _) = evse.step(enabled(16.0), SEATED, DT);
        assert_eq!(
            (r.status.state.cp, r.status.state.pwm),
            (CpState::B, true),
            "full: B2"
        );
    }

    #[test]
    fn reads_and_writes_are_checked_as_the_firmware_checks_them() {
        let mut file = RegisterFile::new();
        assert_eq!(file.read(STATE_BLOCK, 13).map(|w| w.len()), Ok(13));
        assert_eq!(file.read(METER_BLOCK + 5, 2).map(|w| w.len()), Ok(2));
        assert_eq!(
            file.read(STATE_BLOCK + 12, 2),
            Err(ExceptionCode::IllegalDataAddress)
        );
        assert_eq!(file.read(99, 1), Err(ExceptionCode::IllegalDataAddress));
        assert_eq!(file.read(300, 1), Err(ExceptionCode::IllegalDataAddress));
        assert_eq!(
            file.read(STATE_BLOCK, 0),
            Err(ExceptionCode::IllegalDataValue)
        );
        // Writes: the two the station makes, read back at once.
        file.write(CHARGING_CURRENT, &[320]).unwrap();
        file.write(ENABLED, &[1]).unwrap();
        assert_eq!(file.settings(), enabled(32.0));
        let state = file.read(STATE_BLOCK, 13).unwrap();
        let status = registers::decode_status(&state).unwrap();
        assert!(status.enabled && (status.charging_current_a - 32.0).abs() < 1e-9);
        // Anything else is refused whole.
        assert_eq!(
            file.write(ENABLED, &[2]),
            Err(ExceptionCode::IllegalDataValue)
        );
        assert_eq!(
            file.write(CHARGING_CURRENT, &[50]),
            Err(ExceptionCode::IllegalDataValue)
        );
        assert_eq!(
            file.write(CHARGING_CURRENT, &[801]),
            Err(ExceptionCode::IllegalDataValue)
        );
        assert_eq!(
            file.write(STATE_BLOCK, &[0]),
            Err(ExceptionCode::IllegalDataAddress)
        );
        assert_eq!(
            file.write(ENABLED, &[0, 1]),
            Err(ExceptionCode::IllegalDataAddress)
        );
        assert_eq!(
            file.settings(),
            enabled(32.0),
            "a refused write changes nothing"
        );
        // A lost meter: its block fails, the state block still answers.
        let mut evse = SimulatedEvse::new();
        evse.faults_mut().meter_lost = true;
        let (r, meter) = evse.step(file.settings(), PinsMade::default(), DT);
        file.publish(&r, meter);
        assert_eq!(
            file.read(METER_BLOCK, 19),
            Err(ExceptionCode::ServerDeviceFailure)
        );
        assert!(file.read(STATE_BLOCK, 13).is_ok());
    }
}
