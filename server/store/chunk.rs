//! How telemetry lies on disk: one row per chunk of up to [`MAX_CHUNK_SAMPLES`]
//! consecutive samples of a session, its samples in one BLOB, column by column. Pure: no
//! database, no clock; [`super::telemetry`] reads and writes the rows.
//!
//! # Why chunks, and why this encoding
//!
//! A row per sample paid for its 20 numbers as 8-byte REALs plus a 36-character session
//! id, a state name and an index entry: about 270 bytes a sample, 500 MB an hour at 500 Hz.
//! Time-series stores answer with chunks and a column encoding, and so does this:
//!
//! - **Fixed-point, at the resolution the station has.** Each value is stored as an
//!   integer count of its column's quantum ([`COLUMNS`]): forces to 0.01 N and torques
//!   to 0.001 N·m, the FT-150's own counts on its wire; times to 1 µs; angles to 1 µrad
//!   (0.06 millidegree); the depth to 1 µm, below the UR10's 0.1 mm repeatability;
//!   twists to 1 µm/s and 1 µrad/s. The stored value is the nearest multiple of the
//!   quantum, so a value is kept to within half a quantum (a decimal literal with no more
//!   digits than the quantum reads back exactly). NaN (a value the sensor did not give)
//!   and ±∞ are kept; a finite value beyond ±2⁵⁰ quanta is stored as ±∞.
//! - **Deltas, as zigzag varints.** Consecutive samples of a control loop differ little:
//!   each column stores its first value and then the difference to the previous one, as a
//!   LEB128 varint of the zigzag-mapped difference, so a change of under 64 quanta takes
//!   one byte. Time, which advances by one control period, stores the change of the
//!   difference (0 on a steady clock). The state is run-length coded: a chunk seldom holds
//!   more than one.
//! - **No general-purpose compressor.** What is left after the deltas is mostly sensor
//!   noise, which deflate or lz4 barely shrink; the fixed-point deltas already bring a
//!   simulated session to the figure `benches/telemetry_store.rs` prints.
//! - **500 samples a chunk** (1 s at 500 Hz, 4 s at 125 Hz): large enough that the row,
//!   its key and its index entry cost under a byte a sample; small enough that a time
//!   range reads little more than it needs, and that rewriting the open chunk on each
//!   commit (the writer appends to the session's last chunk until it is full) stays cheap.
//!
//! # The format (version 1)
//!
//! `version: u8 = 1`, `n: varint`, then the columns: the state as runs
//! (`state index: u8`, `run length: varint`) until `n` samples are covered; `t_s` as
//! `q₀`, `q₁ − q₀`, then second differences; then each other column of [`COLUMNS`] in
//! order, as `q₀` and first differences. Every integer is a zigzag varint of a wrapping
//! (two's complement) difference. A blob that does not decode is a [`ChunkError`], never
//! a panic.

use thiserror::Error;

use super::session::SessionState;
use super::telemetry::TelemetrySample;

/// Samples a chunk holds at most.
pub const MAX_CHUNK_SAMPLES: usize = 500;

/// The encoding's version, the blob's first byte.
const VERSION: u8 = 1;

/// Every numeric column, in the order the format stores them after the state: the name
/// and the number of quanta per unit (the quantum's inverse, a power of ten, so that
/// decoding divides by an exact integer).
pub const COLUMNS: [(&str, f64); 20] = [
    ("t_s", 1e6),
    ("fx_n", 1e2),
    ("fy_n", 1e2),
    ("fz_n", 1e2),
    ("tx_nm", 1e3),
    ("ty_nm", 1e3),
    ("tz_nm", 1e3),
    ("theta_x_rad", 1e6),
    ("theta_y_rad", 1e6),
    ("yaw_rad", 1e6),
    ("true_theta_x_rad", 1e6),
    ("true_theta_y_rad", 1e6),
    ("true_yaw_rad", 1e6),
    ("depth_m", 1e6),
    ("vx_m_s", 1e6),
    ("vy_m_s", 1e6),
    ("vz_m_s", 1e6),
    ("wx_rad_s", 1e6),
    ("wy_rad_s", 1e6),
    ("wz_rad_s", 1e6),
];

/// A blob that is not a chunk of this format.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ChunkError {
    /// The first byte names a version this binary does not know.
    #[error("unknown chunk format version {0}")]
    Version(u8),
    /// The blob ends inside a value.
    #[error("chunk truncated in {0}")]
    Truncated(&'static str),
    /// A varint runs past 64 bits.
    #[error("chunk has an over-long integer in {0}")]
    Overlong(&'static str),
    /// A state index that names no state.
    #[error("chunk has state index {0}, which names no state")]
    State(u8),
    /// The state runs do not add up to the sample count, or the count is too large.
    #[error("chunk is inconsistent: {0}")]
    Inconsistent(String),
    /// Bytes are left after the last column.
    #[error("chunk has {0} bytes after its last column")]
    Trailing(usize),
}

/// Quantised NaN, +∞ and −∞: values no finite value within ±2⁵⁰ quanta takes.
const Q_NAN: i64 = i64::MIN;
const Q_POS_INF: i64 = i64::MAX;
const Q_NEG_INF: i64 = i64::MIN + 1;
/// Finite values are kept within ±2⁵⁰ quanta. Not 2⁵³ (where an f64 still holds every
/// integer): reading a value back divides by the resolution and storing it again
/// multiplies, two roundings of up to 2⁻⁵³ each, and only below 2⁵¹ do they stay under
/// half a quantum — so a value read back is stored again as the same count.
const Q_LIMIT: f64 = 1_125_899_906_842_624.0;

/// `x` as a count of quanta (`per_unit` of them per unit).
#[allow(clippy::cast_possible_truncation)] // |q| < 2^50 by the checks before the cast
fn quantize(x: f64, per_unit: f64) -> i64 {
    if x.is_nan() {
        return Q_NAN;
    }
    let q = (x * per_unit).round();
    if q >= Q_LIMIT {
        Q_POS_INF
    } else if q <= -Q_LIMIT {
        Q_NEG_INF
    } else {
        q as i64
    }
}

/// The value of `q` quanta.
#[allow(clippy::cast_precision_loss)] // |q| < 2^50 outside the special values
fn dequantize(q: i64, per_unit: f64) -> f64 {
    match q {
        Q_NAN => f64::NAN,
        Q_POS_INF => f64::INFINITY,
        Q_NEG_INF => f64::NEG_INFINITY,
        q => q as f64 / per_unit,
    }
}

/// A sample's numeric values in [`COLUMNS`] order.
fn values(s: &TelemetrySample) -> [f64; 20] {
    let [fx, fy, fz] = s.force_n;
    let [tx, ty, tz] = s.torque_nm;
    let [vx, vy, vz] = s.twist_linear_m_s;
    let [wx, wy, wz] = s.twist_angular_rad_s;
    [
        s.t_s,
        fx,
        fy,
        fz,
        tx,
        ty,
        tz,
        s.theta_x_rad,
        s.theta_y_rad,
        s.yaw_rad,
        s.true_theta_x_rad,
        s.true_theta_y_rad,
        s.true_yaw_rad,
        s.depth_m,
        vx,
        vy,
        vz,
        wx,
        wy,
        wz,
    ]
}

/// The sample of `phase` with values `v` in [`COLUMNS`] order.
const fn sample(phase: SessionState, v: &[f64; 20]) -> TelemetrySample {
    TelemetrySample {
        t_s: v[0],
        phase,
        force_n: [v[1], v[2], v[3]],
        torque_nm: [v[4], v[5], v[6]],
        theta_x_rad: v[7],
        theta_y_rad: v[8],
        yaw_rad: v[9],
        true_theta_x_rad: v[10],
        true_theta_y_rad: v[11],
        true_yaw_rad: v[12],
        depth_m: v[13],
        twist_linear_m_s: [v[14], v[15], v[16]],
        twist_angular_rad_s: [v[17], v[18], v[19]],
    }
}

fn state_index(state: SessionState) -> u8 {
    // ALL has 11 states: the position always fits.
    SessionState::ALL
        .iter()
        .position(|s| *s == state)
        .and_then(|i| u8::try_from(i).ok())
        .unwrap_or(u8::MAX)
}

#[allow(clippy::cast_sign_loss)] // zigzag: a bit pattern, not a magnitude
const fn zigzag(d: i64) -> u64 {
    ((d << 1) ^ (d >> 63)) as u64
}

#[allow(clippy::cast_possible_wrap)] // zigzag: a bit pattern, not a magnitude
const fn unzigzag(z: u64) -> i64 {
    ((z >> 1) as i64) ^ -((z & 1) as i64)
}

#[allow(clippy::cast_possible_truncation)] // seven bits at a time, masked
fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        // The low seven bits, with the continuation bit.
        out.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_signed(out: &mut Vec<u8>, d: i64) {
    put_varint(out, zigzag(d));
}

/// Encodes `samples` (at most [`MAX_CHUNK_SAMPLES`] are expected, any number works) as
/// one chunk.
#[must_use]
pub fn encode(samples: &[TelemetrySample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + samples.len() * 32);
    out.push(VERSION);
    put_varint(&mut out, samples.len() as u64);

    // The state, as runs.
    let mut i = 0;
    while i < samples.len() {
        let phase = samples[i].phase;
        let run = samples[i..].iter().take_while(|s| s.phase == phase).count();
        out.push(state_index(phase));
        put_varint(&mut out, run as u64);
        i += run;
    }

    let quantized: Vec<[i64; 20]> = samples
        .iter()
        .map(|s| {
            let v = values(s);
            std::array::from_fn(|c| quantize(v[c], COLUMNS[c].1))
        })
        .collect();
    for column in 0..COLUMNS.len() {
        let mut previous = 0_i64;
        let mut previous_delta = 0_i64;
        for q in quantized.iter().map(|row| row[column]) {
            let delta = q.wrapping_sub(previous);
            if column == 0 {
                // Time: the change of the step, 0 on a steady clock.
                put_signed(&mut out, delta.wrapping_sub(previous_delta));
                previous_delta = delta;
            } else {
                put_signed(&mut out, delta);
            }
            previous = q;
        }
    }
    out
}

/// A reader over a chunk's bytes.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn byte(&mut self, what: &'static str) -> Result<u8, ChunkError> {
        let b = *self.bytes.get(self.at).ok_or(ChunkError::Truncated(what))?;
        self.at += 1;
        Ok(b)
    }

    fn varint(&mut self, what: &'static str) -> Result<u64, ChunkError> {
        let mut v = 0_u64;
        for shift in (0..64).step_by(7) {
            let b = self.byte(what)?;
            let bits = u64::from(b & 0x7f);
            // The tenth byte may carry one bit only.
            if shift == 63 && bits > 1 {
                return Err(ChunkError::Overlong(what));
            }
            v |= bits << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(ChunkError::Overlong(what))
    }

    fn signed(&mut self, what: &'static str) -> Result<i64, ChunkError> {
        self.varint(what).map(unzigzag)
    }
}

/// Decodes a chunk written by [`encode`].
///
/// # Errors
/// The bytes are not a chunk of a known version, or are damaged.
pub fn decode(bytes: &[u8]) -> Result<Vec<TelemetrySample>, ChunkError> {
    let mut r = Reader { bytes, at: 0 };
    let version = r.byte("version")?;
    if version != VERSION {
        return Err(ChunkError::Version(version));
    }
    let n = r.varint("sample count")?;
    // Every sample takes at least one byte per column: a count larger than the blob is a
    // lie, and must not size an allocation.
    let n = usize::try_from(n)
        .ok()
        .filter(|n| n.saturating_mul(COLUMNS.len()) <= bytes.len())
        .ok_or_else(|| ChunkError::Inconsistent(format!("{n} samples in {} bytes", bytes.len())))?;

    let mut phases = Vec::with_capacity(n);
    while phases.len() < n {
        let index = r.byte("state")?;
        let state = *SessionState::ALL
            .get(usize::from(index))
            .ok_or(ChunkError::State(index))?;
        let run = r.varint("state run")?;
        let run = usize::try_from(run)
            .ok()
            .filter(|run| *run >= 1 && *run <= n - phases.len())
            .ok_or_else(|| {
                ChunkError::Inconsistent(format!(
                    "a state run of {run} with {} of {n} samples left",
                    n - phases.len()
                ))
            })?;
        phases.extend(std::iter::repeat_n(state, run));
    }

    let mut values = vec![[0.0_f64; 20]; n];
    for (column, (name, per_unit)) in COLUMNS.iter().enumerate() {
        let mut previous = 0_i64;
        let mut previous_delta = 0_i64;
        for row in &mut values {
            let d = r.signed(name)?;
            let delta = if column == 0 {
                previous_delta.wrapping_add(d)
            } else {
                d
            };
            previous_delta = delta;
            previous = previous.wrapping_add(delta);
            row[column] = dequantize(previous, *per_unit);
        }
    }
    if r.at != bytes.len() {
        return Err(ChunkError::Trailing(bytes.len() - r.at));
    }
    Ok(phases
        .into_iter()
        .zip(&values)
        .map(|(phase, v)| sample(phase, v))
        .collect())
}

/// The earliest and latest `t_s` of `samples` (NaN times ignored; `None` when there are
/// none): what a chunk's row carries for time-range queries.
#[must_use]
pub fn time_span(samples: &[TelemetrySample]) -> Option<(f64, f64)> {
    samples
        .iter()
        .map(|s| s.t_s)
        .filter(|t| !t.is_nan())
        .fold(None, |span, t| match span {
            None => Some((t, t)),
            Some((lo, hi)) => Some((f64::min(lo, t), f64::max(hi, t))),
        })
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // exact round trips are the point
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn at(i: u32, phase: SessionState) -> TelemetrySample {
        let t = f64::from(i) * 2.0 / 1000.0;
        TelemetrySample {
            t_s: t,
            phase,
            force_n: [0.12, -0.34, (f64::from(i) - 7560.0) / 100.0],
            torque_nm: [0.001, -0.002, 0.0],
            theta_x_rad: 0.01,
            theta_y_rad: -0.02,
            yaw_rad: 0.0,
            true_theta_x_rad: f64::NAN,
            true_theta_y_rad: f64::NAN,
            true_yaw_rad: f64::NAN,
            depth_m: 0.012,
            twist_linear_m_s: [0.0, 0.0, 0.005],
            twist_angular_rad_s: [0.0, 0.001, 0.0],
        }
    }

    /// Equal, NaN equal to NaN.
    fn same(a: &TelemetrySample, b: &TelemetrySample) -> bool {
        a.phase == b.phase
            && values(a)
                .iter()
                .zip(values(b))
                .all(|(x, y)| x == &y || (x.is_nan() && y.is_nan()))
    }

    #[test]
    fn values_on_the_quanta_read_back_exactly_nan_and_states_included() {
        let samples: Vec<_> = (0..500)
            .map(|i| {
                at(
                    i,
                    if i < 300 {
                        SessionState::PluggingIn
                    } else {
                        SessionState::PluggingOut
                    },
                )
            })
            .collect();
        let back = decode(&encode(&samples)).expect("decodes");
        assert_eq!(back.len(), samples.len());
        for (a, b) in samples.iter().zip(&back) {
            assert!(same(a, b), "{a:?} != {b:?}");
        }
    }

    #[test]
    fn a_steady_loop_costs_a_byte_or_so_a_value() {
        let samples: Vec<_> = (0..500).map(|i| at(i, SessionState::PluggingIn)).collect();
        let bytes = encode(&samples).len();
        // 20 columns of one-byte deltas (fz grows by a count a sample), plus the first
        // values.
        assert!(bytes <= 500 * 20 + 64, "{bytes}");
    }

    #[test]
    fn infinities_and_huge_values_are_kept_as_infinities() {
        let mut s = at(0, SessionState::PluggingIn);
        s.force_n = [f64::INFINITY, f64::NEG_INFINITY, 1e300];
        s.torque_nm[0] = -1e300;
        let back = decode(&encode(&[s])).expect("decodes");
        assert_eq!(
            back[0].force_n,
            [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY]
        );
        assert_eq!(back[0].torque_nm[0], f64::NEG_INFINITY);
    }

    #[test]
    fn a_huge_value_read_back_is_stored_again_unchanged() {
        // Found by CI: −4.49 × 10⁹ rad/s is 4.49 × 10¹⁵ µrad/s counts, where dividing and
        // multiplying by 10⁶ moved the count by one on the second round trip.
        let mut s = at(0, SessionState::Queued);
        s.twist_angular_rad_s[1] = -4_494_316_668.729_816;
        let once = decode(&encode(&[s])).expect("decodes");
        let twice = decode(&encode(&once)).expect("decodes");
        assert!(same(&once[0], &twice[0]), "{:?} != {:?}", once[0], twice[0]);
    }

    #[test]
    fn damaged_blobs_are_errors() {
        let good = encode(&[
            at(0, SessionState::PluggingIn),
            at(1, SessionState::PluggingIn),
        ]);
        assert_eq!(decode(&[]), Err(ChunkError::Truncated("version")));
        assert_eq!(decode(&[2, 0]), Err(ChunkError::Version(2)));
        assert!(matches!(
            decode(&good[..good.len() - 1]),
            Err(ChunkError::Truncated("wz_rad_s"))
        ));
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(decode(&trailing), Err(ChunkError::Trailing(1)));
        // A count no blob of this size can hold.
        assert!(matches!(
            decode(&[1, 0xff, 0xff, 0xff, 0xff, 0x0f]),
            Err(ChunkError::Inconsistent(_))
        ));
        let mut bad_state = good;
        bad_state[2] = 11;
        assert_eq!(decode(&bad_state), Err(ChunkError::State(11)));
        assert_eq!(
            decode(&[
                1, 1, 0, 1, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f, 0, 0, 0, 0,
                0, 0, 0
            ]),
            Err(ChunkError::Overlong("t_s"))
        );
    }

    #[test]
    fn time_span_ignores_nan_times() {
        let mut a = at(5, SessionState::PluggingIn);
        let b = at(2, SessionState::PluggingIn);
        assert_eq!(time_span(&[a, b]), Some((0.004, 0.01)));
        a.t_s = f64::NAN;
        assert_eq!(time_span(&[a]), None);
        assert_eq!(time_span(&[]), None);
    }

    fn any_value() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -1e4..1e4_f64,
            1 => Just(f64::NAN),
            1 => any::<f64>(),
        ]
    }

    fn any_sample() -> impl Strategy<Value = TelemetrySample> {
        (
            prop::array::uniform20(any_value()),
            prop::sample::select(SessionState::ALL.to_vec()),
        )
            .prop_map(|(v, phase)| sample(phase, &v))
    }

    proptest! {
        #[test]
        fn every_value_reads_back_within_half_a_quantum(
            samples in prop::collection::vec(any_sample(), 0..40)
        ) {
            let back = decode(&encode(&samples)).expect("decodes");
            prop_assert_eq!(back.len(), samples.len());
            for (a, b) in samples.iter().zip(&back) {
                prop_assert_eq!(a.phase, b.phase);
                for ((x, y), (name, per_unit)) in values(a).iter().zip(values(b)).zip(COLUMNS) {
                    let q = x * per_unit;
                    let ok = if x.is_nan() {
                        y.is_nan()
                    } else if q.round().abs() >= Q_LIMIT {
                        y.is_infinite() && y.signum() == x.signum()
                    } else {
                        (x - y).abs() <= 0.5 / per_unit * (1.0 + 1e-9) + x.abs() * 1e-15
                    };
                    prop_assert!(ok, "{}: {} read back as {}", name, x, y);
                }
            }
            // And a second round trip changes nothing.
            let again = decode(&encode(&back)).expect("decodes");
            for (a, b) in back.iter().zip(&again) {
                prop_assert!(same(a, b));
            }
        }

        #[test]
        fn every_count_within_the_limit_survives_reading_back(
            q in -(1_i64 << 50) + 1..(1_i64 << 50), // ±Q_LIMIT, exclusive
            per_unit in prop::sample::select(COLUMNS.iter().map(|(_, p)| *p).collect::<Vec<_>>()),
        ) {
            prop_assert_eq!(quantize(dequantize(q, per_unit), per_unit), q);
        }

        #[test]
        fn any_bytes_decode_or_fail_without_panicking(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode(&bytes);
        }
    }
}
