//! The FT-150 on its own serial line: 19200 baud 8N1, Modbus RTU slave 9, then the stream.
//!
//! Connection, in order (`docs/protocols/robotiq-ft150.md`, "Serial line"; Robotiq's
//! `rq_sensor_com.cpp`):
//! 1. **Open** the given device path (never scan ports: scanning breaks other devices).
//! 2. **Stop a stream left running.** Listen for [`StopStreamConfig::quiet`]; if anything
//!    arrives, send the jam signal ([`StopStreamConfig::jam_bytes`] bytes `0xFF` spread over
//!    [`StopStreamConfig::jam_spread`]) and listen again, until the line has been quiet for
//!    `quiet`, then wait [`StopStreamConfig::settle`] before speaking Modbus. Gives up
//!    after [`StopStreamConfig::give_up_after`].
//! 3. **Identify**: function 03 on 500–502 (firmware; its first character must be `F`),
//!    510–513 (serial number), 514 (production year). Each request is retried
//!    [`SerialConfig::request_attempts`] times with [`SerialConfig::reply_timeout`] each.
//! 4. **Start the stream**: function 16, register 410 ← `0x0200`. The echo may be lost or
//!    garbled in the first frames, so it is not waited for: the first valid frame is the
//!    proof. An exception reply is a [`DeviceFault::Exception`]. Without a frame within
//!    [`SerialConfig::first_frame_timeout`] the request is sent once more, then it fails.
//! 5. Hand the line to the actor ([`super::FtHandle`]).
//!
//! Every wait has a timeout with its own error, so a missing or mute sensor fails the
//! connection instead of hanging it. The durations are configurable so tests on a pty can
//! use short ones; the defaults are Robotiq's.
//!
//! The low-latency setting of the FTDI adapter (the 16 ms latency timer that turns 100 Hz
//! into 62.5 Hz) is outside this driver: set it with a udev rule
//! (`ATTR{latency_timer}="1"`) on the station.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::{Instant, sleep, timeout, timeout_at};
use tokio_serial::SerialPortBuilderExt;
use tokio_util::sync::CancellationToken;

use super::codec::{
    self, DeviceInfo, FirmwareVersion, Request, Response, SerialNumber, StreamDecoder, function,
    reg,
};
use super::{DeviceFault, DriverConfig, FtError, FtHandle, spawn_actor};
use crate::drivers::link::{LinkError, Peer};

/// How a stream left running is stopped (defaults: Robotiq's driver and manual).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StopStreamConfig {
    /// `0xFF` bytes per jam signal (50).
    pub jam_bytes: usize,
    /// Time the jam signal is spread over (0.5 s).
    pub jam_spread: Duration,
    /// Silence on the line that means the stream has stopped (80 ms).
    pub quiet: Duration,
    /// Wait after the silence before the first Modbus request (100 ms).
    pub settle: Duration,
    /// Give up stopping the stream after this long (3 s).
    pub give_up_after: Duration,
}

impl Default for StopStreamConfig {
    fn default() -> Self {
        Self {
            jam_bytes: 50,
            jam_spread: Duration::from_millis(500),
            quiet: Duration::from_millis(80),
            settle: Duration::from_millis(100),
            give_up_after: Duration::from_secs(3),
        }
    }
}

/// Everything the serial connection needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialConfig {
    /// The device, e.g. `/dev/ttyUSB0`.
    pub path: PathBuf,
    /// Stopping a stream left running.
    pub stop: StopStreamConfig,
    /// Wait for one Modbus reply (400 ms, as Robotiq's driver: 100 polls of 4 ms).
    pub reply_timeout: Duration,
    /// Attempts per Modbus request (3).
    pub request_attempts: u32,
    /// Wait for the first frame after the start request (500 ms); sent twice at most.
    pub first_frame_timeout: Duration,
    /// Staleness and zeroing.
    pub driver: DriverConfig,
}

impl SerialConfig {
    /// Robotiq's timings for the device at `path`.
    #[must_use]
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            stop: StopStreamConfig::default(),
            reply_timeout: Duration::from_millis(400),
            request_attempts: 3,
            first_frame_timeout: Duration::from_millis(500),
            driver: DriverConfig::default(),
        }
    }
}

const START_ATTEMPTS: u32 = 2;
/// Bytes kept while looking for a Modbus reply (the longest reply is 255 bytes).
const MAX_REPLY_BUFFER: usize = 512;

/// Opens `config.path` at 19200 8N1 and connects (module docs). `cancel` ends the
/// connection attempt and, later, the driver.
///
/// # Errors
/// [`LinkError::Open`] if the device cannot be opened; otherwise as
/// [`connect_serial_stream`].
pub async fn connect_serial(
    config: &SerialConfig,
    cancel: CancellationToken,
) -> Result<FtHandle, FtError> {
    let port = open(&config.path)?;
    connect_serial_stream(port, config, cancel).await
}

fn open(path: &Path) -> Result<tokio_serial::SerialStream, LinkError> {
    tokio_serial::new(path.to_string_lossy(), codec::BAUD_RATE)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
        .map_err(|e| LinkError::Open {
            peer: Peer::Serial(path.to_owned()),
            source: Arc::new(e.into()),
        })
}

/// Connects over an already open line (a serial port, or any byte pipe in tests).
///
/// # Errors
/// [`LinkError::ReadTimeout`] when the stream does not stop, a reply or the first frame does
/// not come; [`LinkError::Io`] / [`LinkError::Closed`] on the line; [`LinkError::Malformed`]
/// for a reply of the wrong shape; [`DeviceFault::Exception`] for a refusal;
/// [`DeviceFault::WrongFirmware`] if the device is not a force/torque sensor;
/// [`FtError::Cancelled`] if `cancel` fires first.
pub async fn connect_serial_stream<P>(
    port: P,
    config: &SerialConfig,
    cancel: CancellationToken,
) -> Result<FtHandle, FtError>
where
    P: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let mut line = Line {
        port,
        peer: Peer::Serial(config.path.clone()),
        buf: Vec::new(),
    };
    let handshake = async {
        let was_streaming = line.stop_stream(&config.stop).await?;
        tracing::debug!(was_streaming, "FT line quiet");
        let info = line.identify(config).await?;
        tracing::info!(firmware = %info.firmware, serial = %info.serial_number,
            year = info.production_year, "FT-150 identified");
        let (decoder, first, first_at) = line.start_stream(config).await?;
        Ok::<_, FtError>((info, decoder, first, first_at))
    };
    let (info, decoder, first, first_at) = tokio::select! {
        r = handshake => r?,
        () = cancel.cancelled() => return Err(FtError::Cancelled { during: "connecting" }),
    };
    Ok(spawn_actor(
        line.peer,
        line.port,
        decoder,
        first,
        first_at,
        info,
        config.driver,
        cancel,
    ))
}

struct Line<P> {
    port: P,
    /// The device path, for errors.
    peer: Peer,
    buf: Vec<u8>,
}

enum Listen {
    Quiet,
    StillTalking,
}

impl<P: AsyncRead + AsyncWrite + Unpin> Line<P> {
    async fn read_some(&mut self, during: &'static str) -> Result<usize, LinkError> {
        let mut chunk = [0_u8; 256];
        let n = self
            .port
            .read(&mut chunk)
            .await
            .map_err(|e| LinkError::from_io(self.peer.clone(), during, e))?;
        if n == 0 {
            return Err(LinkError::Closed {
                peer: self.peer.clone(),
                during,
            });
        }
        self.buf
            .extend_from_slice(chunk.get(..n).unwrap_or_default());
        Ok(n)
    }

    async fn write(&mut self, bytes: &[u8], during: &'static str) -> Result<(), LinkError> {
        self.port
            .write_all(bytes)
            .await
            .map_err(|e| LinkError::from_io(self.peer.clone(), during, e))?;
        self.port
            .flush()
            .await
            .map_err(|e| LinkError::from_io(self.peer.clone(), during, e))
    }

    /// Reads and drops bytes until none came for `quiet`, or `deadline` passes.
    async fn listen(&mut self, quiet: Duration, deadline: Instant) -> Result<Listen, LinkError> {
        loop {
            match timeout(quiet, self.read_some("listening for a stream")).await {
                Err(_) => {
                    self.buf.clear();
                    return Ok(Listen::Quiet);
                }
                Ok(r) => {
                    r?;
                    self.buf.clear();
                    if Instant::now() >= deadline {
                        return Ok(Listen::StillTalking);
                    }
                }
            }
        }
    }

    /// Stops a stream left running; true if there was one.
    async fn stop_stream(&mut self, stop: &StopStreamConfig) -> Result<bool, LinkError> {
        let deadline = Instant::now() + stop.give_up_after;
        // Any byte within `quiet` means a stream (or noise, which the jam signal does not harm).
        if let Listen::Quiet = self.listen(stop.quiet, Instant::now()).await? {
            return Ok(false);
        }
        tracing::info!("FT sensor is streaming; sending the jam signal");
        loop {
            const PIECES: usize = 10;
            let per_piece = stop.jam_bytes.div_ceil(PIECES).max(1);
            let gap = stop.jam_spread / u32::try_from(PIECES).unwrap_or(10);
            let mut left = stop.jam_bytes.max(1);
            while left > 0 {
                let n = per_piece.min(left);
                self.write(&vec![codec::JAM_BYTE; n], "sending the jam signal")
                    .await?;
                left -= n;
                if left > 0 {
                    sleep(gap).await;
                }
            }
            // Listen for about one jam signal's length; still talking then: jam again.
            let round_end = (Instant::now() + stop.jam_spread.max(stop.quiet * 2)).min(deadline);
            match self.listen(stop.quiet, round_end).await? {
                Listen::Quiet => break,
                Listen::StillTalking if Instant::now() < deadline => {
                    tracing::debug!("FT sensor still streaming after the jam signal");
                }
                Listen::StillTalking => {
                    return Err(LinkError::ReadTimeout {
                        peer: self.peer.clone(),
                        waiting_for: "the stream to stop after the jam signal".into(),
                        timeout: stop.give_up_after,
                    });
                }
            }
        }
        // Let the sensor switch back to Modbus; drop whatever trickles in.
        let settle_until = Instant::now() + stop.settle;
        while let Ok(r) = timeout_at(settle_until, self.read_some("settling")).await {
            r?;
        }
        self.buf.clear();
        Ok(true)
    }

    /// Sends `request` and returns the sensor's reply (retried on timeout).
    async fn transact(
        &mut self,
        request: &Request,
        config: &SerialConfig,
    ) -> Result<Response, FtError> {
        let bytes = codec::encode_request(codec::SLAVE_ADDRESS, request);
        let (function, address) = match request {
            Request::ReadHolding { address, .. } | Request::WriteMultiple { address, .. } => {
                (request.function(), *address)
            }
        };
        for attempt in 1..=config.request_attempts.max(1) {
            self.buf.clear();
            self.write(&bytes, "sending a Modbus request").await?;
            let deadline = Instant::now() + config.reply_timeout;
            loop {
                if let Some(reply) = take_reply(&mut self.buf, function) {
                    if let Response::Exception { function, code } = reply {
                        return Err(DeviceFault::Exception {
                            function,
                            address,
                            code,
                        }
                        .into());
                    }
                    return Ok(reply);
                }
                match timeout_at(deadline, self.read_some("waiting for a Modbus reply")).await {
                    Ok(r) => {
                        r?;
                    }
                    Err(_) => break,
                }
            }
            tracing::debug!(attempt, function, address, "no Modbus reply in time");
        }
        Err(LinkError::ReadTimeout {
            peer: self.peer.clone(),
            waiting_for: "Modbus reply".into(),
            timeout: config.reply_timeout * config.request_attempts.max(1),
        }
        .into())
    }

    async fn read_registers(
        &mut self,
        address: u16,
        count: u16,
        config: &SerialConfig,
    ) -> Result<Vec<u16>, FtError> {
        match self
            .transact(&Request::ReadHolding { address, count }, config)
            .await?
        {
            Response::ReadHolding { values } if values.len() == usize::from(count) => Ok(values),
            Response::ReadHolding { values } => Err(LinkError::Malformed {
                peer: self.peer.clone(),
                what: "function 03 reply",
                detail: format!("{} registers from {address}, asked {count}", values.len()),
            }
            .into()),
            other => Err(LinkError::Malformed {
                peer: self.peer.clone(),
                what: "function 03 reply",
                detail: format!("{other:?}"),
            }
            .into()),
        }
    }

    async fn identify(&mut self, config: &SerialConfig) -> Result<DeviceInfo, FtError> {
        let peer = self.peer.clone();
        let malformed = |e: codec::IdentityError| LinkError::Malformed {
            peer: peer.clone(),
            what: "identity registers",
            detail: e.to_string(),
        };
        let fw = self
            .read_registers(reg::FIRMWARE, reg::FIRMWARE_COUNT, config)
            .await?;
        let firmware = FirmwareVersion::from_registers(&fw).map_err(malformed)?;
        if !firmware.is_ft_sensor() {
            return Err(DeviceFault::WrongFirmware {
                found: firmware.to_string(),
            }
            .into());
        }
        let sn = self
            .read_registers(reg::SERIAL_NUMBER, reg::SERIAL_NUMBER_COUNT, config)
            .await?;
        let serial_number = SerialNumber::from_registers(&sn).map_err(malformed)?;
        let year = self.read_registers(reg::PRODUCTION_YEAR, 1, config).await?;
        let production_year = year.first().copied().unwrap_or_default();
        Ok(DeviceInfo {
            firmware,
            serial_number,
            production_year,
        })
    }

    /// Starts the stream; returns the decoder (with any partial frame it holds), the first
    /// readings (N, N·m) and their arrival.
    async fn start_stream(
        &mut self,
        config: &SerialConfig,
    ) -> Result<(StreamDecoder, Vec<[f64; 6]>, Instant), FtError> {
        let request = codec::encode_request(codec::SLAVE_ADDRESS, &Request::start_stream());
        let mut decoder = StreamDecoder::new();
        for attempt in 1..=START_ATTEMPTS {
            self.buf.clear();
            self.write(&request, "starting the stream").await?;
            let deadline = Instant::now() + config.first_frame_timeout;
            // The bytes before the first frame, searched for the echo or an exception.
            let mut before_frames = Vec::new();
            loop {
                match timeout_at(deadline, self.read_some("waiting for the first frame")).await {
                    Err(_) => break,
                    Ok(r) => {
                        r?;
                    }
                }
                let now = Instant::now();
                let fresh = std::mem::take(&mut self.buf);
                let frames = decoder.feed(&fresh);
                before_frames.extend_from_slice(&fresh);
                match take_reply(&mut before_frames, function::WRITE_MULTIPLE) {
                    Some(Response::Exception { function, code }) => {
                        return Err(DeviceFault::Exception {
                            function,
                            address: reg::STREAM_CONTROL,
                            code,
                        }
                        .into());
                    }
                    Some(_) => tracing::debug!("stream start acknowledged"),
                    None => {}
                }
                if !frames.is_empty() {
                    let first = frames.iter().map(codec::counts_to_si).collect();
                    return Ok((decoder, first, now));
                }
            }
            tracing::debug!(attempt, "no stream frame after the start request");
        }
        Err(LinkError::ReadTimeout {
            peer: self.peer.clone(),
            waiting_for: "the first stream frame".into(),
            timeout: config.first_frame_timeout * START_ATTEMPTS,
        }
        .into())
    }
}

/// The first complete reply to `function` in `buf`, skipping garbage before it; the reply
/// and what came before it are removed. `buf` is kept under [`MAX_REPLY_BUFFER`] bytes.
fn take_reply(buf: &mut Vec<u8>, function: u8) -> Option<Response> {
    loop {
        match codec::decode_response(codec::SLAVE_ADDRESS, function, buf) {
            Ok(codec::Decoded::Message { message, len }) => {
                buf.drain(..len.min(buf.len()));
                return Some(message);
            }
            Ok(codec::Decoded::Incomplete) => {
                if buf.len() > MAX_REPLY_BUFFER {
                    buf.drain(..buf.len() - MAX_REPLY_BUFFER);
                    continue;
                }
                return None;
            }
            Err(_) => {
                if buf.is_empty() {
                    return None;
                }
                buf.remove(0);
            }
        }
    }
}
