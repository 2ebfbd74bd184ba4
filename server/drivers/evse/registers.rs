//! The EVSE's holding registers (module docs of [`super`]): their addresses, and the
//! decoding of the two blocks the station polls — the state block at 100 and the meter
//! block at 200 — into an [`EvseReading`], with the encoding a simulated EVSE serves.
//! Pure: words in, values out.
//!
//! Two-word values are big-endian across the words (the high word first), as the
//! firmware writes them. The state is two ASCII characters in one word (`"A"` is `A`
//! and a zero byte): `A`, `B1`, `B2`, `C1`, `C2`, `D1`, `D2`, `E`, `F`, the digit saying
//! whether the PWM is on (2) or off (1) — so `C1` is a car asking while the EVSE does not
//! offer, `C2` a car charging.

use thiserror::Error;

use crate::devices::CpState;

/// The state block's first register: state, error bits, enabled, available, pending
/// authorization, charging current (A × 10), consumption limit, time limit, under-power
/// limit, authorize.
pub const STATE_BLOCK: u16 = 100;
/// Its length (100..=112).
pub const STATE_BLOCK_LEN: usize = 13;
/// The meter block's first register: power (W), session time, charging time (s),
/// consumption (Wh), L1–L3 voltage (mV), L1–L3 current (mA).
pub const METER_BLOCK: u16 = 200;
/// Its length (200..=218).
pub const METER_BLOCK_LEN: usize = 19;

/// Charging enabled (1) or not (0): written to start and stop.
pub const ENABLED: u16 = 103;
/// The EVSE available (1) or not (0).
pub const AVAILABLE: u16 = 104;
/// The charging current set-point (A × 10), read and written.
pub const CHARGING_CURRENT: u16 = 106;

/// The EVSE's state as its `state` register says it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct EvseState {
    /// The control pilot's state.
    pub cp: CpState,
    /// Whether it offers a current (the PWM is on): the `2` of `B2`, `C2`, `D2`.
    pub pwm: bool,
}

impl EvseState {
    /// Whether energy flows: C2 or D2.
    #[must_use]
    pub const fn charging(self) -> bool {
        self.pwm && self.cp.asks_for_power()
    }

    /// The register's word.
    #[must_use]
    pub fn to_word(self) -> u16 {
        let letter = match self.cp {
            CpState::A => b'A',
            CpState::B => b'B',
            CpState::C => b'C',
            CpState::D => b'D',
            CpState::E => b'E',
            CpState::F => b'F',
        };
        let digit = match self.cp {
            CpState::B | CpState::C | CpState::D => {
                if self.pwm {
                    b'2'
                } else {
                    b'1'
                }
            }
            CpState::A | CpState::E | CpState::F => 0,
        };
        u16::from_be_bytes([letter, digit])
    }

    /// The state a register's word says.
    ///
    /// # Errors
    /// [`RegisterError::State`] for any other word.
    pub fn from_word(word: u16) -> Result<Self, RegisterError> {
        let [letter, digit] = word.to_be_bytes();
        let cp = match letter {
            b'A' => CpState::A,
            b'B' => CpState::B,
            b'C' => CpState::C,
            b'D' => CpState::D,
            b'E' => CpState::E,
            b'F' => CpState::F,
            _ => return Err(RegisterError::State(word)),
        };
        let pwm = match (cp, digit) {
            (CpState::B | CpState::C | CpState::D, b'1') => false,
            (CpState::B | CpState::C | CpState::D, b'2') => true,
            (CpState::A | CpState::E | CpState::F, 0) => false,
            _ => return Err(RegisterError::State(word)),
        };
        Ok(Self { cp, pwm })
    }
}

/// The state block's values: the pilot, the errors and what the station set.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StatusReading {
    /// Its state.
    pub state: EvseState,
    /// Its error bits (0: none; pilot fault, diode short, RCM, temperature, …).
    pub error_bits: u32,
    /// Whether charging is enabled.
    pub enabled: bool,
    /// The charging current set-point (A).
    pub charging_current_a: f64,
}

/// The meter block's values.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct MeterReading {
    /// Active power (W).
    pub power_w: f64,
    /// How long the session (car connected) has lasted (s).
    pub session_s: u32,
    /// How long energy has flowed in it (s).
    pub charging_s: u32,
    /// Energy delivered in the session (Wh).
    pub energy_wh: u32,
    /// Voltage per phase (V).
    pub voltage_v: [f64; 3],
    /// Current per phase (A).
    pub current_a: [f64; 3],
}

/// Both blocks: what one whole poll of the EVSE says.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EvseReading {
    /// The state block.
    pub status: StatusReading,
    /// The meter block.
    pub meter: MeterReading,
}

/// A register block that cannot be decoded, or a value that cannot be written.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum RegisterError {
    /// The state register held something that is no state.
    #[error(
        "EVSE register {STATE_BLOCK} (state): {0:#06x} is no state (A, B1, B2, C1, C2, D1, D2, E, F)"
    )]
    State(u16),
    /// A block of the wrong length.
    #[error("EVSE register block at {start}: {got} words, expected {expected}")]
    Length {
        /// The block's first register.
        start: u16,
        /// How many words came.
        got: usize,
        /// How many it has.
        expected: usize,
    },
    /// A flag register held neither 0 nor 1.
    #[error("EVSE register {register}: {value} is not 0 or 1")]
    Flag {
        /// Which register.
        register: u16,
        /// What it held.
        value: u16,
    },
    /// A current set-point the register cannot hold (A × 10 in 16 bits, 6–80 A).
    #[error("a charging current of {0} A cannot be set (6 to 80 A)")]
    Current(f64),
}

fn word_pair(words: &[u16], at: usize) -> u32 {
    let hi = words.get(at).copied().unwrap_or(0);
    let lo = words.get(at + 1).copied().unwrap_or(0);
    (u32::from(hi) << 16) | u32::from(lo)
}

fn split(value: u32) -> [u16; 2] {
    #[allow(clippy::cast_possible_truncation)] // the halves of a u32
    [(value >> 16) as u16, value as u16]
}

fn check_len(start: u16, words: &[u16], expected: usize) -> Result<(), RegisterError> {
    if words.len() == expected {
        Ok(())
    } else {
        Err(RegisterError::Length {
            start,
            got: words.len(),
            expected,
        })
    }
}

/// Decodes the state block (100..=112) and the meter block (200..=218).
///
/// # Errors
/// [`RegisterError`] naming the register that holds what it cannot mean.
pub fn decode(state_block: &[u16], meter_block: &[u16]) -> Result<EvseReading, RegisterError> {
    Ok(EvseReading {
        status: decode_status(state_block)?,
        meter: decode_meter(meter_block)?,
    })
}

/// Decodes the state block (100..=112).
///
/// # Errors
/// [`RegisterError`] naming the register that holds what it cannot mean.
pub fn decode_status(state_block: &[u16]) -> Result<StatusReading, RegisterError> {
    check_len(STATE_BLOCK, state_block, STATE_BLOCK_LEN)?;
    let at = |register: u16| usize::from(register - STATE_BLOCK);
    let word = |register: u16| state_block.get(at(register)).copied().unwrap_or(0);
    let enabled = match word(ENABLED) {
        0 => false,
        1 => true,
        value => {
            return Err(RegisterError::Flag {
                register: ENABLED,
                value,
            });
        }
    };
    Ok(StatusReading {
        state: EvseState::from_word(word(STATE_BLOCK))?,
        error_bits: word_pair(state_block, 1),
        enabled,
        charging_current_a: f64::from(word(CHARGING_CURRENT)) / 10.0,
    })
}

/// Decodes the meter block (200..=218).
///
/// # Errors
/// [`RegisterError::Length`] for a block of another length.
pub fn decode_meter(meter_block: &[u16]) -> Result<MeterReading, RegisterError> {
    check_len(METER_BLOCK, meter_block, METER_BLOCK_LEN)?;
    let milli = |i: usize| f64::from(word_pair(meter_block, i)) * 1e-3;
    Ok(MeterReading {
        power_w: f64::from(meter_block.first().copied().unwrap_or(0)),
        session_s: word_pair(meter_block, 1),
        charging_s: word_pair(meter_block, 3),
        energy_wh: word_pair(meter_block, 5),
        voltage_v: [milli(7), milli(9), milli(11)],
        current_a: [milli(13), milli(15), milli(17)],
    })
}

/// The two blocks a simulated EVSE serves for `reading` (the limits and the
/// authorization registers, which this station does not use, read 0).
#[must_use]
pub fn encode(reading: &EvseReading) -> ([u16; STATE_BLOCK_LEN], [u16; METER_BLOCK_LEN]) {
    let (status, m) = (&reading.status, &reading.meter);
    let mut state = [0_u16; STATE_BLOCK_LEN];
    state[0] = status.state.to_word();
    state[1..3].copy_from_slice(&split(status.error_bits));
    state[usize::from(ENABLED - STATE_BLOCK)] = u16::from(status.enabled);
    // This station's EVSE is always available.
    state[usize::from(AVAILABLE - STATE_BLOCK)] = 1;
    state[usize::from(CHARGING_CURRENT - STATE_BLOCK)] = deci_amps(status.charging_current_a);
    let mut meter = [0_u16; METER_BLOCK_LEN];
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // clamped to u16
    {
        meter[0] = m.power_w.round().clamp(0.0, f64::from(u16::MAX)) as u16;
    }
    meter[1..3].copy_from_slice(&split(m.session_s));
    meter[3..5].copy_from_slice(&split(m.charging_s));
    meter[5..7].copy_from_slice(&split(m.energy_wh));
    for (i, (v, a)) in m.voltage_v.iter().zip(&m.current_a).enumerate() {
        meter[7 + 2 * i..9 + 2 * i].copy_from_slice(&split(milli_units(*v)));
        meter[13 + 2 * i..15 + 2 * i].copy_from_slice(&split(milli_units(*a)));
    }
    (state, meter)
}

fn milli_units(x: f64) -> u32 {
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // clamped to u32
    let m = (x * 1e3).round().clamp(0.0, f64::from(u32::MAX)) as u32;
    m
}

fn deci_amps(a: f64) -> u16 {
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // clamped to u16
    let d = (a * 10.0).round().clamp(0.0, f64::from(u16::MAX)) as u16;
    d
}

/// The word that sets the charging current to `amps` (register [`CHARGING_CURRENT`]).
///
/// # Errors
/// [`RegisterError::Current`] outside 6–80 A (what a control pilot can offer).
pub fn charging_current_word(amps: f64) -> Result<u16, RegisterError> {
    if amps.is_finite() && (6.0..=80.0).contains(&amps) {
        Ok(deci_amps(amps))
    } else {
        Err(RegisterError::Current(amps))
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    const STATES: [&str; 9] = ["A", "B1", "B2", "C1", "C2", "D1", "D2", "E", "F"];

    #[test]
    fn every_state_word_is_its_two_characters_and_decodes_back() {
        for name in STATES {
            let bytes = name.as_bytes();
            let word = u16::from_be_bytes([bytes[0], bytes.get(1).copied().unwrap_or(0)]);
            let state = EvseState::from_word(word).unwrap();
            assert_eq!(state.to_word(), word, "{name}");
            assert_eq!(state.charging(), name == "C2" || name == "D2", "{name}");
        }
        assert_eq!(
            EvseState::from_word(u16::from_be_bytes([b'C', b'2'])),
            Ok(EvseState {
                cp: CpState::C,
                pwm: true
            })
        );
        for bad in [0x0000, 0x4233, 0x4131, 0x5a00, 0x4200] {
            let e = EvseState::from_word(bad).unwrap_err();
            assert!(e.to_string().contains("register 100"), "{e}");
        }
    }

    fn reading() -> impl Strategy<Value = EvseReading> {
        (
            0..STATES.len(),
            any::<u32>(),
            any::<bool>(),
            60_u16..=800,
            0_u16..=u16::MAX,
            (any::<u32>(), any::<u32>(), any::<u32>()),
            prop::array::uniform3(0_u32..=300_000),
            prop::array::uniform3(0_u32..=80_000),
        )
            .prop_map(
                |(
                    s,
                    error_bits,
                    enabled,
                    deci_a,
                    power,
                    (session_s, charging_s, energy_wh),
                    mv,
                    ma,
                )| {
                    let name = STATES[s].as_bytes();
                    let word = u16::from_be_bytes([name[0], name.get(1).copied().unwrap_or(0)]);
                    EvseReading {
                        status: StatusReading {
                            state: EvseState::from_word(word).unwrap(),
                            error_bits,
                            enabled,
                            charging_current_a: f64::from(deci_a) / 10.0,
                        },
                        meter: MeterReading {
                            power_w: f64::from(power),
                            session_s,
                            charging_s,
                            energy_wh,
                            voltage_v: mv.map(|m| f64::from(m) / 1e3),
                            current_a: ma.map(|m| f64::from(m) / 1e3),
                        },
                    }
                },
            )
    }

    proptest! {
        #[test]
        fn what_a_simulated_evse_encodes_the_driver_decodes(r in reading()) {
            let (state, meter) = encode(&r);
            let back = decode(&state, &meter).unwrap();
            let (b, r) = ((back.status, back.meter), (r.status, r.meter));
            prop_assert_eq!(b.0.state, r.0.state);
            prop_assert_eq!((b.0.error_bits, b.0.enabled), (r.0.error_bits, r.0.enabled));
            prop_assert_eq!((b.1.session_s, b.1.charging_s, b.1.energy_wh), (r.1.session_s, r.1.charging_s, r.1.energy_wh));
            prop_assert!((b.0.charging_current_a - r.0.charging_current_a).abs() < 1e-9);
            prop_assert!((b.1.power_w - r.1.power_w).abs() < 1e-9);
            let (back, r) = (b.1, r.1);
            for i in 0..3 {
                prop_assert!((back.voltage_v[i] - r.voltage_v[i]).abs() < 1e-9);
                prop_assert!((back.current_a[i] - r.current_a[i]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn two_word_values_are_high_word_first_and_units_as_the_map_says() {
        let mut state = [0_u16; STATE_BLOCK_LEN];
        state[0] = EvseState {
            cp: CpState::C,
            pwm: true,
        }
        .to_word();
        state[3] = 1;
        state[6] = 160; // 16.0 A
        let mut meter = [0_u16; METER_BLOCK_LEN];
        meter[0] = 11_040;
        meter[5] = 0x0001; // 65 536 + 2 Wh
        meter[6] = 0x0002;
        meter[7] = 0x0003; // 230 000 mV = 0x0003_8270
        meter[8] = 0x8270;
        let EvseReading { status, meter } = decode(&state, &meter).unwrap();
        assert!(status.state.charging() && status.enabled);
        assert!((status.charging_current_a - 16.0).abs() < 1e-12);
        assert_eq!(meter.energy_wh, 65_538);
        assert!((meter.voltage_v[0] - 230.0).abs() < 1e-12);
        assert!((meter.power_w - 11_040.0).abs() < 1e-12);
    }

    #[test]
    fn bad_blocks_and_values_are_errors_that_name_the_register() {
        let state = [0_u16; STATE_BLOCK_LEN];
        let meter = [0_u16; METER_BLOCK_LEN];
        let e = decode(&state[..12], &meter).unwrap_err();
        assert_eq!(
            e.to_string(),
            "EVSE register block at 100: 12 words, expected 13"
        );
        let e = decode_meter(&meter[..18]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "EVSE register block at 200: 18 words, expected 19"
        );
        let mut state = encode(&connected_reading()).0;
        state[3] = 7;
        let e = decode(&state, &meter).unwrap_err();
        assert_eq!(e.to_string(), "EVSE register 103: 7 is not 0 or 1");
        assert_eq!(charging_current_word(16.0), Ok(160));
        assert_eq!(charging_current_word(6.0), Ok(60));
        for bad in [5.9, 80.5, f64::NAN, -16.0] {
            assert!(charging_current_word(bad).is_err(), "{bad}");
        }
    }

    fn connected_reading() -> EvseReading {
        let mut state = [0_u16; STATE_BLOCK_LEN];
        state[0] = EvseState {
            cp: CpState::B,
            pwm: false,
        }
        .to_word();
        decode(&state, &[0; METER_BLOCK_LEN]).unwrap()
    }
}
