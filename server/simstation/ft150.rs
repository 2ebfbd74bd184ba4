//! The simulated FT-150 on its serial line — a pure state machine: bytes from the host in,
//! bytes to the host out; samples of the physics in, stream frames out. No I/O, no clock:
//! [`super::ft_serve`] moves the bytes and says when the line has been quiet.
//!
//! Behaviour (`docs/protocols/robotiq-ft150.md`, "Serial line"; Robotiq's manual and
//! `rq_sensor_com.cpp`):
//! * **Modbus mode** (after power-up): requests to slave 9 are answered.
//!   Function 03 reads the register map — 180–185 the newest sample's raw counts, 410 the
//!   output selection, 500–502 firmware, 510–513 serial number, 514 production year; a read
//!   that touches any other register is refused with exception 02 (an assumption: the
//!   manual does not say what the sensor does). Function 16 to 410 with `0x0200` echoes and
//!   starts the stream; another value is exception 03, another register exception 02; any
//!   other function is exception 01. Requests to other slaves, bytes whose CRC fails and
//!   other garbage are ignored, as a real slave ignores them (framing is by CRC, see
//!   [`crate::drivers::ft::codec`]).
//! * **Stream mode**: [`Ft150::on_sample`] returns a 16-byte frame for every sample.
//!   Bytes from the host are not Modbus any more; a run of at least [`JAM_MIN_RUN`] bytes
//!   `0xFF` (the jam signal) stops the frames at once, and the sensor listens for Modbus
//!   again once the line has been quiet ([`Ft150::on_line_quiet`]). Requests that arrive
//!   before that are lost, which is why a host waits ~100 ms after the line went quiet.
//!
//! Fault knobs: [`Ft150::set_silent`] (streaming, but no frames), [`Ft150::corrupt_next_frames`]
//! (a burst of frames with a wrong CRC), [`Ft150Config::start_streaming`] (left streaming
//! by an earlier process), [`Ft150::lose_next_start_replies`] (the echo of the start request
//! lost, as the manual warns it may be).

use crate::drivers::ft::codec::{
    self, Decoded, DeviceInfo, ExceptionCode, FRAME_LEN, Request, Response, reg,
};
use crate::sim::ft::FtSample;

/// Consecutive `0xFF` bytes that the simulated sensor takes as the jam signal (an
/// assumption: Robotiq says only "a series"; the host sends 50).
pub const JAM_MIN_RUN: usize = 4;
/// Bytes of an unfinished request kept (the longest function-16 request is 255 bytes).
const MAX_REQUEST_BUFFER: usize = 256;

/// What the simulated sensor is and how it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ft150Config {
    /// Firmware, serial number, year.
    pub identity: DeviceInfo,
    /// Power up already streaming (a sensor left so by an earlier process).
    pub start_streaming: bool,
}

impl Default for Ft150Config {
    fn default() -> Self {
        Self {
            identity: default_identity(),
            start_streaming: false,
        }
    }
}

/// The identity of the simulated sensor: firmware `FTS-3.0.2` (the `FTS` family of
/// Robotiq's sensors; the version is made up), serial `SIM-0150`, year 2016.
#[must_use]
pub const fn default_identity() -> DeviceInfo {
    DeviceInfo {
        firmware: codec::FirmwareVersion {
            family: *b"FTS",
            version: [3, 0, 2],
        },
        serial_number: codec::SerialNumber {
            prefix: *b"SIM",
            number: 150,
        },
        production_year: 2016,
    }
}

/// The line's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Answering Modbus.
    Modbus,
    /// Sending frames.
    Streaming,
    /// Jam signal received: no frames, waiting for the line to go quiet.
    Jammed,
}

/// Counters of the simulated sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Ft150Stats {
    /// Frames returned by [`Ft150::on_sample`] (corrupt ones included).
    pub frames_sent: u64,
    /// Modbus requests answered (exceptions included).
    pub requests_answered: u64,
    /// Host bytes ignored (garbage, other slaves, bytes while streaming or jammed).
    pub bytes_ignored: u64,
    /// Times the stream was started.
    pub stream_starts: u64,
    /// Times the jam signal stopped the stream.
    pub stream_stops: u64,
}

/// The simulated FT-150 (module docs).
#[derive(Debug, Clone)]
pub struct Ft150 {
    identity: DeviceInfo,
    mode: Mode,
    rx: Vec<u8>,
    ff_run: usize,
    latest_raw: [i16; 6],
    output_select: u16,
    silent: bool,
    corrupt_remaining: u32,
    lose_start_replies: u32,
    /// The sample time (s) of the last frame sent with a good CRC.
    last_valid_t_s: Option<f64>,
    stats: Ft150Stats,
}

impl Ft150 {
    /// A sensor at power-up.
    #[must_use]
    pub fn new(config: Ft150Config) -> Self {
        Self {
            identity: config.identity,
            mode: if config.start_streaming {
                Mode::Streaming
            } else {
                Mode::Modbus
            },
            rx: Vec::new(),
            ff_run: 0,
            latest_raw: [0; 6],
            output_select: if config.start_streaming {
                codec::STREAM_START_VALUE
            } else {
                0
            },
            silent: false,
            corrupt_remaining: 0,
            lose_start_replies: 0,
            last_valid_t_s: None,
            stats: Ft150Stats::default(),
        }
    }

    /// Bytes from the host; returns the bytes the sensor answers (often none).
    #[must_use]
    pub fn on_bytes_from_host(&mut self, bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        for &b in bytes {
            match self.mode {
                Mode::Streaming | Mode::Jammed => {
                    self.stats.bytes_ignored += 1;
                    if b == codec::JAM_BYTE {
                        self.ff_run += 1;
                        if self.ff_run >= JAM_MIN_RUN && self.mode == Mode::Streaming {
                            self.mode = Mode::Jammed;
                            self.stats.stream_stops += 1;
                        }
                    } else {
                        self.ff_run = 0;
                    }
                }
                Mode::Modbus => {
                    self.rx.push(b);
                    self.serve_requests(&mut out);
                }
            }
        }
        out
    }

    /// The host has sent nothing for the line's quiet interval: a jammed sensor speaks
    /// Modbus again.
    pub fn on_line_quiet(&mut self) {
        self.ff_run = 0;
        if self.mode == Mode::Jammed {
            self.mode = Mode::Modbus;
            self.output_select = 0;
            self.rx.clear();
        }
    }

    /// A new sample of the physics: it becomes the value of registers 180–185 and, while
    /// streaming and not silent, the frame returned.
    pub fn on_sample(&mut self, sample: &FtSample) -> Option<[u8; FRAME_LEN]> {
        self.latest_raw = sample.raw;
        if self.mode != Mode::Streaming || self.silent {
            return None;
        }
        let mut frame = codec::encode_frame(&sample.raw);
        if self.corrupt_remaining > 0 {
            self.corrupt_remaining -= 1;
            if let Some(crc_high) = frame.last_mut() {
                *crc_high ^= 0x5A;
            }
        } else {
            self.last_valid_t_s = Some(sample.t_s);
        }
        self.stats.frames_sent += 1;
        Some(frame)
    }

    fn serve_requests(&mut self, out: &mut Vec<u8>) {
        loop {
            match codec::decode_request(codec::SLAVE_ADDRESS, &self.rx) {
                Ok(Decoded::Message { message, len }) => {
                    self.rx.drain(..len.min(self.rx.len()));
                    self.stats.requests_answered += 1;
                    if let Some(reply) = self.answer(&message) {
                        out.extend(codec::encode_response(codec::SLAVE_ADDRESS, &reply));
                    }
                    if self.mode != Mode::Modbus {
                        // Started streaming: the rest of the bytes are not Modbus any more.
                        self.stats.bytes_ignored += self.rx.len() as u64;
                        self.rx.clear();
                        return;
                    }
                }
                Ok(Decoded::Incomplete) => {
                    if self.rx.len() > MAX_REQUEST_BUFFER {
                        self.rx.remove(0);
                        self.stats.bytes_ignored += 1;
                        continue;
                    }
                    return;
                }
                Err(_) => {
                    if self.rx.is_empty() {
                        return;
                    }
                    self.rx.remove(0);
                    self.stats.bytes_ignored += 1;
                }
            }
        }
    }

    fn register(&self, address: u16) -> Option<u16> {
        let id = &self.identity;
        let fw = id.firmware.to_registers();
        let sn = id.serial_number.to_registers();
        let offset = |base: u16| usize::from(address.wrapping_sub(base));
        match address {
            180..=185 => self
                .latest_raw
                .get(offset(reg::WRENCH))
                .map(|&v| u16::from_be_bytes(v.to_be_bytes())),
            reg::STREAM_CONTROL => Some(self.output_select),
            500..=502 => fw.get(offset(reg::FIRMWARE)).copied(),
            510..=513 => sn.get(offset(reg::SERIAL_NUMBER)).copied(),
            reg::PRODUCTION_YEAR => Some(id.production_year),
            _ => None,
        }
    }

    fn answer(&mut self, request: &Request) -> Option<Response> {
        let exception = |code| {
            Some(Response::Exception {
                function: request.function(),
                code,
            })
        };
        match request {
            Request::ReadHolding { address, count } => {
                let values: Option<Vec<u16>> = (0..*count)
                    .map(|i| address.checked_add(i).and_then(|a| self.register(a)))
                    .collect();
                match values {
                    Some(values) => Some(Response::ReadHolding { values }),
                    None => exception(ExceptionCode::IllegalDataAddress),
                }
            }
            Request::WriteMultiple { address, values } => {
                if *address != reg::STREAM_CONTROL || values.len() != 1 {
                    return exception(ExceptionCode::IllegalDataAddress);
                }
                if values.first() != Some(&codec::STREAM_START_VALUE) {
                    return exception(ExceptionCode::IllegalDataValue);
                }
                self.output_select = codec::STREAM_START_VALUE;
                self.mode = Mode::Streaming;
                self.ff_run = 0;
                self.stats.stream_starts += 1;
                if self.lose_start_replies > 0 {
                    self.lose_start_replies -= 1;
                    return None;
                }
                Some(Response::WriteMultiple {
                    address: *address,
                    count: 1,
                })
            }
        }
    }

    /// Stops sending frames (`true`) or resumes (`false`) without leaving stream mode.
    pub fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }

    /// Whether frames are suppressed.
    #[must_use]
    pub const fn is_silent(&self) -> bool {
        self.silent
    }

    /// The sample time (s) of the last frame sent with a good CRC: from it a host's
    /// staleness bound runs.
    #[must_use]
    pub const fn last_valid_frame_t_s(&self) -> Option<f64> {
        self.last_valid_t_s
    }

    /// The next `n` frames carry a wrong CRC.
    pub fn corrupt_next_frames(&mut self, n: u32) {
        self.corrupt_remaining = n;
    }

    /// The next `n` start requests are obeyed but not echoed.
    pub fn lose_next_start_replies(&mut self, n: u32) {
        self.lose_start_replies = n;
    }

    /// The line's state.
    #[must_use]
    pub const fn mode(&self) -> Mode {
        self.mode
    }

    /// Counters so far.
    #[must_use]
    pub const fn stats(&self) -> Ft150Stats {
        self.stats
    }

    /// Firmware, serial number, year.
    #[must_use]
    pub const fn identity(&self) -> &DeviceInfo {
        &self.identity
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::ft::codec::{FirmwareVersion, SerialNumber, function};

    fn sample(raw: [i16; 6]) -> FtSample {
        FtSample { t_s: 0.0, raw }
    }

    fn ask(dev: &mut Ft150, request: &Request) -> Option<Response> {
        let bytes = codec::encode_request(codec::SLAVE_ADDRESS, request);
        let out = dev.on_bytes_from_host(&bytes);
        if out.is_empty() {
            return None;
        }
        match codec::decode_response(codec::SLAVE_ADDRESS, request.function(), &out) {
            Ok(Decoded::Message { message, len }) => {
                assert_eq!(len, out.len());
                Some(message)
            }
            other => panic!("{other:?}"),
        }
    }

    fn read(address: u16, count: u16) -> Request {
        Request::ReadHolding { address, count }
    }

    #[test]
    fn answers_the_register_map() {
        let mut dev = Ft150::new(Ft150Config::default());
        assert!(dev.on_sample(&sample([1, -2, 3, -4, 5, -6])).is_none());
        let Some(Response::ReadHolding { values }) = ask(&mut dev, &read(180, 6)) else {
            panic!()
        };
        assert_eq!(
            values.iter().map(|&v| v.cast_signed()).collect::<Vec<_>>(),
            [1, -2, 3, -4, 5, -6]
        );
        let Some(Response::ReadHolding { values }) = ask(&mut dev, &read(500, 3)) else {
            panic!()
        };
        assert_eq!(
            FirmwareVersion::from_registers(&values)
                .unwrap()
                .to_string(),
            "FTS-3.0.2"
        );
        let Some(Response::ReadHolding { values }) = ask(&mut dev, &read(510, 4)) else {
            panic!()
        };
        assert_eq!(
            SerialNumber::from_registers(&values).unwrap().to_string(),
            "SIM-0150"
        );
        assert_eq!(
            ask(&mut dev, &read(514, 1)),
            Some(Response::ReadHolding { values: vec![2016] })
        );
        assert_eq!(
            ask(&mut dev, &read(514, 2)),
            Some(Response::Exception {
                function: function::READ_HOLDING,
                code: ExceptionCode::IllegalDataAddress
            })
        );
        assert_eq!(
            ask(
                &mut dev,
                &Request::WriteMultiple {
                    address: 410,
                    values: vec![1]
                }
            ),
            Some(Response::Exception {
                function: function::WRITE_MULTIPLE,
                code: ExceptionCode::IllegalDataValue
            })
        );
        // Garbage and other slaves are ignored; a request after garbage is still answered.
        let mut bytes = vec![0x00, 0x09, 0xFF, 0x09, 0x03];
        bytes.extend(codec::encode_request(8, &read(180, 6)));
        assert!(dev.on_bytes_from_host(&bytes).is_empty());
        assert!(ask(&mut dev, &read(514, 1)).is_some());
        assert_eq!(dev.mode(), Mode::Modbus);
    }

    #[test]
    fn start_stream_jam_and_quiet() {
        let mut dev = Ft150::new(Ft150Config::default());
        let echo = dev.on_bytes_from_host(&codec::encode_request(9, &Request::start_stream()));
        assert_eq!(echo, [0x09, 0x10, 0x01, 0x9A, 0x00, 0x01, 0x21, 0x52]);
        assert_eq!(dev.mode(), Mode::Streaming);
        let frame = dev.on_sample(&sample([0; 6])).unwrap();
        assert_eq!(&frame[14..], &[0x62, 0xAF]);
        // Modbus is not answered while streaming.
        assert!(
            dev.on_bytes_from_host(&codec::encode_request(9, &read(514, 1)))
                .is_empty()
        );
        // Fault knobs.
        dev.corrupt_next_frames(2);
        for _ in 0..2 {
            let f = dev.on_sample(&sample([7; 6])).unwrap();
            assert!(codec::decode_frame(&f).is_err());
        }
        assert_eq!(
            codec::decode_frame(&dev.on_sample(&sample([7; 6])).unwrap()),
            Ok([7; 6])
        );
        dev.set_silent(true);
        assert!(dev.on_sample(&sample([7; 6])).is_none());
        dev.set_silent(false);
        // The jam signal stops the frames at once; Modbus returns once the line is quiet.
        assert!(dev.on_bytes_from_host(&[0xFF; 3]).is_empty());
        assert_eq!(dev.mode(), Mode::Streaming);
        assert!(dev.on_bytes_from_host(&[0xFF; 2]).is_empty());
        assert_eq!(dev.mode(), Mode::Jammed);
        assert!(dev.on_sample(&sample([7; 6])).is_none());
        assert!(
            dev.on_bytes_from_host(&codec::encode_request(9, &read(514, 1)))
                .is_empty()
        );
        dev.on_line_quiet();
        assert_eq!(dev.mode(), Mode::Modbus);
        assert!(ask(&mut dev, &read(514, 1)).is_some());
        assert_eq!(dev.stats().stream_stops, 1);
        // A lost echo: the stream still starts.
        dev.lose_next_start_replies(1);
        assert!(
            dev.on_bytes_from_host(&codec::encode_request(9, &Request::start_stream()))
                .is_empty()
        );
        assert_eq!(dev.mode(), Mode::Streaming);
    }

    #[test]
    fn a_sensor_left_streaming_streams_from_power_up() {
        let mut dev = Ft150::new(Ft150Config {
            start_streaming: true,
            ..Ft150Config::default()
        });
        assert!(dev.on_sample(&sample([1; 6])).is_some());
        assert!(
            dev.on_bytes_from_host(&codec::encode_request(9, &read(500, 3)))
                .is_empty()
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        #[test]
        fn host_bytes_never_panic(bytes in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..600)) {
            let mut dev = Ft150::new(Ft150Config::default());
            let _ = dev.on_bytes_from_host(&bytes);
            dev.on_line_quiet();
            let _ = dev.on_bytes_from_host(&bytes);
            proptest::prop_assert!(dev.rx.len() <= MAX_REQUEST_BUFFER);
        }
    }
}
