//! The Robotiq FT-150 force/torque sensor driver, on either of its two paths:
//!
//! * [`serial`] — the sensor's own RS-485 line (Robotiq's USB adapter, `/dev/ttyUSB*`):
//!   Modbus RTU to identify it and start the stream, then 16-byte binary frames at 100 Hz.
//! * [`tcp`] — through the UR controller and Robotiq's URCap: ASCII readings on TCP 63351,
//!   commands on 63350.
//!
//! Both are an actor (one task owns the connection) behind the same cheap [`FtHandle`]:
//! a `watch` of the newest [`FtReading`] (arrival time on tokio's clock, the sensor-frame
//! wrench as measured and as zeroed, a sequence number), the [`FtStatus`], counters, the
//! [`DeviceInfo`] read at connection, and host-side zeroing as a command answered through a
//! `oneshot`. The protocol layers below are pure: [`codec`] (Modbus RTU and the binary
//! stream) and [`urcap`] (the ASCII stream and the 63350 commands); a test feeds them bytes.
//!
//! # Errors: link versus device
//! [`FtError`] is either a [`LinkError`] (the connection, the same type as the UR
//! drivers': open failed, I/O, closed, a timeout waiting for a reply, malformed bytes) or
//! a [`DeviceFault`]
//! (the sensor answered, and the answer is the problem: a Modbus exception, a stream gone
//! stale, firmware that is not a force/torque sensor's). The supervisor reacts differently:
//! a link error calls for reconnection, a stale stream for a safe stop of the arm now.
//!
//! # Decisions
//! * **Staleness** is judged against the arrival of the last *valid* frame: a stream of
//!   corrupt frames is as stale as silence. Default bound 30 ms (three frames at 100 Hz;
//!   Robotiq's own driver gives up after 160 ms, too slow for a control loop at 500 Hz that
//!   pushes a plug). [`FtHandle::latest`] checks the bound on every call, so a caller never
//!   uses an old wrench even between the actor's timer ticks; the actor also publishes
//!   [`FtStatus::Stale`] when the bound passes, for those who wait on changes.
//!   A stale stream is not ended: when valid frames return, the status is `Streaming` again.
//! * **Zeroing is on the host** for both paths (`docs/protocols/robotiq-ft150.md`,
//!   "Zeroing"): the offset is the mean of the next N valid readings (default 10, 0.1 s),
//!   subtracted from every later reading. The URCap's own `SET ZRO` is not used: it would
//!   change what "measured" means without telling us the offset, and the two paths would
//!   zero differently.
//!   Zeroing fails with [`DeviceFault::Stale`] if the stream is or goes stale before N
//!   readings arrive, so it never waits forever.
//! * **Arrival time** is taken once per read from the transport; readings decoded from one
//!   chunk share it. It is `tokio::time::Instant`, so tests can pause the clock.
//! * **Shutdown**: cancelling the token given at connection, [`FtHandle::shutdown`], or
//!   dropping every handle ends the actor; the status becomes `Stopped(None)`. The driver
//!   leaves the serial stream running on shutdown: the next connection stops it first, as
//!   it must anyway for a sensor left streaming by a crashed process.
//! * **No reconnection** inside the driver: a link error ends the actor with
//!   `Stopped(Some(error))`; whoever owns the handle decides whether to connect again.

pub mod codec;
pub mod serial;
pub mod tcp;
pub mod urcap;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::{Instant, sleep_until};
use tokio_util::sync::CancellationToken;

use crate::drivers::link::{LinkError, Peer};
use crate::frames::{Sensor, Wrench};

pub use codec::{DeviceInfo, ExceptionCode, FirmwareVersion, SerialNumber};

/// Default staleness bound: three frames at 100 Hz.
pub const DEFAULT_STALE_AFTER: Duration = Duration::from_millis(30);
/// Default number of readings averaged by a zeroing (0.1 s at 100 Hz).
pub const DEFAULT_ZERO_SAMPLES: usize = 10;

/// What both transports share: how stale is too stale, how many readings a zeroing takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriverConfig {
    /// No valid frame for longer than this is a [`DeviceFault::Stale`].
    pub stale_after: Duration,
    /// Readings averaged by [`FtHandle::zero`] (at least 1).
    pub zero_samples: usize,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            stale_after: DEFAULT_STALE_AFTER,
            zero_samples: DEFAULT_ZERO_SAMPLES,
        }
    }
}

/// The sensor answered, and the answer is the problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeviceFault {
    /// A Modbus exception reply.
    #[error("sensor refused function {function:#04x} at register {address}: {code}")]
    Exception {
        /// The function refused.
        function: u8,
        /// The first register of the request.
        address: u16,
        /// The exception code.
        code: ExceptionCode,
    },
    /// No valid frame for longer than the bound.
    #[error("FT stream stale: last valid frame {since_last_frame:?} ago, limit {stale_after:?}")]
    Stale {
        /// Time since the last valid frame.
        since_last_frame: Duration,
        /// The configured bound.
        stale_after: Duration,
    },
    /// The firmware is not a force/torque sensor's (its first character is not `F`).
    #[error("firmware {found} is not a force/torque sensor's (expected F…)")]
    WrongFirmware {
        /// The firmware as read.
        found: String,
    },
}

/// Every error of the FT driver.
#[derive(Debug, Clone, thiserror::Error)]
pub enum FtError {
    /// The connection failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// The sensor's answer is the problem.
    #[error(transparent)]
    Device(#[from] DeviceFault),
    /// Connecting was cancelled before the link was up.
    #[error("cancelled while {during}")]
    Cancelled {
        /// What the driver was doing.
        during: &'static str,
    },
    /// The driver's task has ended (its status says why).
    #[error("the FT driver has stopped")]
    Stopped,
}

/// One reading as the driver publishes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtReading {
    /// When its bytes arrived (tokio's clock).
    pub received_at: Instant,
    /// 1 for the first valid frame of the connection, then one more per frame.
    pub seq: u64,
    /// The wrench as the sensor reported it (N, N·m), in the sensor frame.
    pub measured: Wrench<Sensor>,
    /// `measured` minus the zeroing offset (equal to `measured` before any zeroing).
    pub zeroed: Wrench<Sensor>,
}

/// What the driver is doing.
#[derive(Debug, Clone)]
pub enum FtStatus {
    /// Valid frames arrive within the bound.
    Streaming,
    /// No valid frame within the bound (the fault is [`DeviceFault::Stale`]).
    Stale(DeviceFault),
    /// The actor has ended: `None` on shutdown, the error that ended it otherwise.
    Stopped(Option<FtError>),
}

/// Counters of the connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FtStats {
    /// Valid readings published.
    pub frames: u64,
    /// Frames rejected: CRC errors on the serial line, malformed readings from the URCap.
    pub bad_frames: u64,
    /// Bytes skipped while looking for frames.
    pub discarded_bytes: u64,
}

#[derive(Debug, Default)]
struct AtomicStats {
    frames: AtomicU64,
    bad_frames: AtomicU64,
    discarded_bytes: AtomicU64,
}

impl AtomicStats {
    fn store(&self, s: FtStats) {
        self.frames.store(s.frames, Ordering::Relaxed);
        self.bad_frames.store(s.bad_frames, Ordering::Relaxed);
        self.discarded_bytes
            .store(s.discarded_bytes, Ordering::Relaxed);
    }

    fn load(&self) -> FtStats {
        FtStats {
            frames: self.frames.load(Ordering::Relaxed),
            bad_frames: self.bad_frames.load(Ordering::Relaxed),
            discarded_bytes: self.discarded_bytes.load(Ordering::Relaxed),
        }
    }
}

type ZeroReply = oneshot::Sender<Result<Wrench<Sensor>, FtError>>;

#[derive(Debug)]
enum Command {
    Zero {
        samples: usize,
        reply: ZeroReply,
    },
    SetOffset {
        offset: [f64; 6],
        reply: oneshot::Sender<()>,
    },
}

/// The handle to a running FT driver. Cheap to clone; the driver ends when the last clone
/// is dropped, on [`FtHandle::shutdown`], or when its cancellation token is cancelled.
#[derive(Debug, Clone)]
pub struct FtHandle {
    readings: watch::Receiver<Option<FtReading>>,
    status: watch::Receiver<FtStatus>,
    commands: mpsc::Sender<Command>,
    stats: Arc<AtomicStats>,
    info: DeviceInfo,
    config: DriverConfig,
    cancel: CancellationToken,
}

impl FtHandle {
    /// The newest reading if it is fresh (arrived within `stale_after`), else the fault.
    ///
    /// # Errors
    /// [`DeviceFault::Stale`] when the newest reading is too old; the error that stopped the
    /// driver (or [`FtError::Stopped`]) when it has stopped.
    pub fn latest(&self) -> Result<FtReading, FtError> {
        if let FtStatus::Stopped(why) = &*self.status.borrow() {
            return Err(why.clone().unwrap_or(FtError::Stopped));
        }
        let reading = *self.readings.borrow();
        let now = Instant::now();
        let stale_after = self.config.stale_after;
        match reading {
            Some(r) if now.saturating_duration_since(r.received_at) <= stale_after => Ok(r),
            Some(r) => Err(DeviceFault::Stale {
                since_last_frame: now.saturating_duration_since(r.received_at),
                stale_after,
            }
            .into()),
            None => Err(DeviceFault::Stale {
                since_last_frame: Duration::MAX,
                stale_after,
            }
            .into()),
        }
    }

    /// As [`FtHandle::latest`], but a reading found stale is given up to `grace` for a
    /// fresh one to arrive before the fault is returned. A host that stalls a moment
    /// (a loaded machine, a scheduler hiccup) delays the robot's state and the sensor's
    /// frame together; when both resume, the robot's may be read first, and without the
    /// grace a sensor that never stopped would read as stale.
    ///
    /// # Errors
    /// As [`FtHandle::latest`], once `grace` has passed without a fresh reading.
    pub async fn latest_within(&self, grace: Duration) -> Result<FtReading, FtError> {
        match self.latest() {
            Err(FtError::Device(DeviceFault::Stale { .. })) => {
                let mut readings = self.readings.clone();
                readings.mark_unchanged();
                let _ = tokio::time::timeout(grace, readings.changed()).await;
                self.latest()
            }
            other => other,
        }
    }

    /// The newest reading whatever its age (`None` only before the first frame).
    #[must_use]
    pub fn newest(&self) -> Option<FtReading> {
        *self.readings.borrow()
    }

    /// A receiver of every new reading (skipping those a slow reader misses).
    #[must_use]
    pub fn subscribe(&self) -> watch::Receiver<Option<FtReading>> {
        self.readings.clone()
    }

    /// The current status.
    #[must_use]
    pub fn status(&self) -> FtStatus {
        self.status.borrow().clone()
    }

    /// A receiver of status changes.
    #[must_use]
    pub fn subscribe_status(&self) -> watch::Receiver<FtStatus> {
        self.status.clone()
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> FtStats {
        self.stats.load()
    }

    /// Firmware, serial number and production year, read at connection.
    #[must_use]
    pub const fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// The configuration the driver runs with.
    #[must_use]
    pub const fn config(&self) -> &DriverConfig {
        &self.config
    }

    /// Zeroes with the configured number of readings; returns the new offset (N, N·m).
    ///
    /// # Errors
    /// [`DeviceFault::Stale`] if the stream is or goes stale first; [`FtError::Stopped`]
    /// if the driver has stopped.
    pub async fn zero(&self) -> Result<Wrench<Sensor>, FtError> {
        self.zero_with(self.config.zero_samples).await
    }

    /// Zeroes with the mean of the next `samples` readings (at least 1); returns the offset.
    ///
    /// # Errors
    /// As [`FtHandle::zero`].
    pub async fn zero_with(&self, samples: usize) -> Result<Wrench<Sensor>, FtError> {
        let (reply, rx) = oneshot::channel();
        self.commands
            .send(Command::Zero {
                samples: samples.max(1),
                reply,
            })
            .await
            .map_err(|_| FtError::Stopped)?;
        rx.await.map_err(|_| FtError::Stopped)?
    }

    /// Takes `offset` as the zero, as if a zeroing had measured it: to give a new driver
    /// (one started after a lost link) the zero its predecessor measured in free air,
    /// where zeroing again is not possible (the plug is in the car).
    ///
    /// # Errors
    /// [`FtError::Stopped`] if the driver has stopped.
    pub async fn restore_zero(&self, offset: Wrench<Sensor>) -> Result<(), FtError> {
        let (reply, rx) = oneshot::channel();
        self.commands
            .send(Command::SetOffset {
                offset: offset.to_array(),
                reply,
            })
            .await
            .map_err(|_| FtError::Stopped)?;
        rx.await.map_err(|_| FtError::Stopped)
    }

    /// Ends the driver (every clone sees `Stopped(None)`).
    pub fn shutdown(&self) {
        self.cancel.cancel();
    }
}

/// A transport's decoder: bytes in, readings in N and N·m out, with its counters.
trait WrenchDecoder: Send + 'static {
    fn feed(&mut self, chunk: &[u8], out: &mut Vec<[f64; 6]>);
    /// (valid, rejected, discarded bytes)
    fn counts(&self) -> (u64, u64, u64);
}

impl WrenchDecoder for codec::StreamDecoder {
    fn feed(&mut self, chunk: &[u8], out: &mut Vec<[f64; 6]>) {
        let mut raw = Vec::new();
        self.feed_into(chunk, &mut raw);
        out.extend(raw.iter().map(codec::counts_to_si));
    }

    fn counts(&self) -> (u64, u64, u64) {
        let s = self.stats();
        (s.frames, s.crc_errors, s.discarded_bytes)
    }
}

impl WrenchDecoder for urcap::StreamParser {
    fn feed(&mut self, chunk: &[u8], out: &mut Vec<[f64; 6]>) {
        self.feed_into(chunk, out);
    }

    fn counts(&self) -> (u64, u64, u64) {
        let s = self.stats();
        (s.readings, s.malformed, s.discarded_bytes)
    }
}

#[derive(Debug)]
struct PendingZero {
    remaining: usize,
    count: usize,
    sum: [f64; 6],
    reply: ZeroReply,
}

/// The actor's state, apart from its transport: publishing, staleness, zeroing.
#[derive(Debug)]
struct Core {
    config: DriverConfig,
    readings: watch::Sender<Option<FtReading>>,
    status: watch::Sender<FtStatus>,
    stats: Arc<AtomicStats>,
    seq: u64,
    offset: [f64; 6],
    last_frame_at: Instant,
    stale: bool,
    zeroing: Vec<PendingZero>,
}

impl Core {
    fn on_wrench(&mut self, measured: [f64; 6], now: Instant) {
        self.seq += 1;
        self.last_frame_at = now;
        if self.stale {
            self.stale = false;
            self.status.send_replace(FtStatus::Streaming);
        }
        let mut zeroed = measured;
        for (z, o) in zeroed.iter_mut().zip(self.offset) {
            *z -= o;
        }
        self.readings.send_replace(Some(FtReading {
            received_at: now,
            seq: self.seq,
            measured: Wrench::from_array(measured),
            zeroed: Wrench::from_array(zeroed),
        }));
        // Zeroings in progress take this reading; the last one to finish sets the offset.
        let mut i = 0;
        while let Some(p) = self.zeroing.get_mut(i) {
            for (s, m) in p.sum.iter_mut().zip(measured) {
                *s += m;
            }
            p.count += 1;
            p.remaining -= 1;
            if p.remaining == 0 {
                let p = self.zeroing.swap_remove(i);
                let n = p.count as f64;
                self.offset = p.sum.map(|s| s / n);
                let _ = p.reply.send(Ok(Wrench::from_array(self.offset)));
            } else {
                i += 1;
            }
        }
    }

    fn stale_fault(&self, now: Instant) -> DeviceFault {
        DeviceFault::Stale {
            since_last_frame: now.saturating_duration_since(self.last_frame_at),
            stale_after: self.config.stale_after,
        }
    }

    fn on_command(&mut self, command: Command, now: Instant) {
        match command {
            Command::Zero { samples, reply } => {
                if self.stale {
                    let _ = reply.send(Err(self.stale_fault(now).into()));
                } else {
                    self.zeroing.push(PendingZero {
                        remaining: samples,
                        count: 0,
                        sum: [0.0; 6],
                        reply,
                    });
                }
            }
            Command::SetOffset { offset, reply } => {
                self.offset = offset;
                let _ = reply.send(());
            }
        }
    }

    /// When the stream turns stale if nothing valid arrives (`None` when it already is).
    fn stale_deadline(&self) -> Option<Instant> {
        (!self.stale).then(|| self.last_frame_at + self.config.stale_after)
    }

    fn on_stale(&mut self, now: Instant) {
        self.stale = true;
        let fault = self.stale_fault(now);
        self.status.send_replace(FtStatus::Stale(fault.clone()));
        for p in self.zeroing.drain(..) {
            let _ = p.reply.send(Err(fault.clone().into()));
        }
    }

    fn finish(&mut self, why: Option<FtError>) {
        let err = why.clone().unwrap_or(FtError::Stopped);
        for p in self.zeroing.drain(..) {
            let _ = p.reply.send(Err(err.clone()));
        }
        self.status.send_replace(FtStatus::Stopped(why));
    }
}

/// Starts the actor on a connection whose first valid readings (`first`, arrived at
/// `first_at`) the transport has already decoded.
#[allow(clippy::too_many_arguments)] // one call per transport, each naming every part
fn spawn_actor<R, D>(
    peer: Peer,
    reader: R,
    decoder: D,
    first: Vec<[f64; 6]>,
    first_at: Instant,
    info: DeviceInfo,
    config: DriverConfig,
    cancel: CancellationToken,
) -> FtHandle
where
    R: AsyncRead + Unpin + Send + 'static,
    D: WrenchDecoder,
{
    let config = DriverConfig {
        zero_samples: config.zero_samples.max(1),
        ..config
    };
    let (readings_tx, readings) = watch::channel(None);
    let (status_tx, status) = watch::channel(FtStatus::Streaming);
    let (commands, commands_rx) = mpsc::channel(16);
    let stats = Arc::new(AtomicStats::default());
    let mut core = Core {
        config,
        readings: readings_tx,
        status: status_tx,
        stats: Arc::clone(&stats),
        seq: 0,
        offset: [0.0; 6],
        last_frame_at: first_at,
        stale: false,
        zeroing: Vec::new(),
    };
    for w in first {
        core.on_wrench(w, first_at);
    }
    publish_counts(&core, &decoder);
    tokio::spawn(run_actor(
        peer,
        reader,
        decoder,
        core,
        commands_rx,
        cancel.clone(),
    ));
    FtHandle {
        readings,
        status,
        commands,
        stats,
        info,
        config,
        cancel,
    }
}

fn publish_counts<D: WrenchDecoder>(core: &Core, decoder: &D) {
    let (frames, bad_frames, discarded_bytes) = decoder.counts();
    core.stats.store(FtStats {
        frames,
        bad_frames,
        discarded_bytes,
    });
}

async fn run_actor<R, D>(
    peer: Peer,
    mut reader: R,
    mut decoder: D,
    mut core: Core,
    mut commands: mpsc::Receiver<Command>,
    cancel: CancellationToken,
) where
    R: AsyncRead + Unpin,
    D: WrenchDecoder,
{
    let mut buf = vec![0_u8; 1024];
    let mut decoded = Vec::new();
    let why = loop {
        let deadline = core.stale_deadline();
        tokio::select! {
            biased;
            () = cancel.cancelled() => break None,
            command = commands.recv() => match command {
                Some(c) => core.on_command(c, Instant::now()),
                None => break None,
            },
            read = reader.read(&mut buf) => match read {
                Ok(0) => {
                    break Some(
                        LinkError::Closed {
                            peer: peer.clone(),
                            during: "streaming",
                        }
                        .into(),
                    );
                }
                Ok(n) => {
                    let now = Instant::now();
                    decoder.feed(buf.get(..n).unwrap_or_default(), &mut decoded);
                    for w in decoded.drain(..) {
                        core.on_wrench(w, now);
                    }
                    publish_counts(&core, &decoder);
                    // A line that never stops delivering bytes (garbage, corrupt frames)
                    // keeps this branch ready, and `biased` would then never poll the
                    // timer below: check the bound here too.
                    if core.stale_deadline().is_some_and(|d| now >= d) {
                        core.on_stale(now);
                    }
                }
                Err(e) => break Some(LinkError::from_io(peer.clone(), "streaming", e).into()),
            },
            () = sleep_until(deadline.unwrap_or_else(Instant::now)), if deadline.is_some() => {
                core.on_stale(Instant::now());
            }
        }
    };
    if let Some(e) = &why {
        tracing::warn!(error = %e, "FT driver stopped");
    }
    core.finish(why);
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncWriteExt;

    fn info() -> DeviceInfo {
        DeviceInfo {
            firmware: "FTS-3.0.2".parse().unwrap(),
            serial_number: "SIM-0150".parse().unwrap(),
            production_year: 2016,
        }
    }

    /// The actor on an in-memory pipe, fed binary frames; paused clock.
    fn actor_on_pipe() -> (FtHandle, tokio::io::DuplexStream) {
        let (ours, theirs) = tokio::io::duplex(4096);
        let handle = spawn_actor(
            Peer::Serial("/dev/pipe".into()),
            theirs,
            codec::StreamDecoder::new(),
            vec![[0.0; 6]],
            Instant::now(),
            info(),
            DriverConfig::default(),
            CancellationToken::new(),
        );
        (handle, ours)
    }

    async fn send(pipe: &mut tokio::io::DuplexStream, raw: [i16; 6]) {
        pipe.write_all(&codec::encode_frame(&raw)).await.unwrap();
        // Let the actor run.
        for _ in 0..10 {
            tokio::task::yield_now().await;
        }
    }

    #[tokio::test(start_paused = true)]
    async fn stale_exactly_after_the_bound_and_fresh_again_on_a_frame() {
        let (ft, mut pipe) = actor_on_pipe();
        assert_eq!(ft.latest().unwrap().seq, 1);
        tokio::time::sleep(Duration::from_millis(29)).await;
        assert!(ft.latest().is_ok());
        assert!(matches!(ft.status(), FtStatus::Streaming));
        tokio::time::sleep(Duration::from_millis(2)).await;
        match ft.latest() {
            Err(FtError::Device(DeviceFault::Stale {
                since_last_frame,
                stale_after,
            })) => {
                assert_eq!(stale_after, DEFAULT_STALE_AFTER);
                assert!(since_last_frame > stale_after);
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(ft.status(), FtStatus::Stale(_)));
        send(&mut pipe, [100, 0, 0, 0, 0, 0]).await;
        let r = ft.latest().unwrap();
        assert_eq!(r.seq, 2);
        assert!((r.measured.force_n.x - 1.0).abs() < 1e-12);
        assert!(matches!(ft.status(), FtStatus::Streaming));
        // Corrupt frames do not keep it fresh.
        let mut bad = codec::encode_frame(&[1; 6]);
        bad[14] ^= 1;
        for _ in 0..5 {
            tokio::time::sleep(Duration::from_millis(10)).await;
            pipe.write_all(&bad).await.unwrap();
        }
        tokio::task::yield_now().await;
        assert!(ft.latest().is_err());
        assert!(ft.stats().bad_frames >= 5);
    }

    #[tokio::test(start_paused = true)]
    async fn zeroing_averages_the_next_readings_and_fails_when_stale() {
        let (ft, mut pipe) = actor_on_pipe();
        let zero = {
            let ft = ft.clone();
            tokio::spawn(async move { ft.zero_with(4).await })
        };
        tokio::task::yield_now().await;
        for fx in [100, 200, 300, 400] {
            send(&mut pipe, [fx, 0, -1000, 0, 0, 50]).await;
        }
        let offset = zero.await.unwrap().unwrap();
        assert!((offset.force_n.x - 2.5).abs() < 1e-12);
        assert!((offset.force_n.z + 10.0).abs() < 1e-12);
        assert!((offset.torque_nm.z - 0.05).abs() < 1e-12);
        send(&mut pipe, [250, 0, -1000, 0, 0, 50]).await;
        let r = ft.latest().unwrap();
        assert!(r.zeroed.force_n.norm() < 1e-12 && r.zeroed.torque_nm.norm() < 1e-12);
        assert!((r.measured.force_n.x - 2.5).abs() < 1e-12);
        // A zeroing that cannot finish fails at the staleness bound instead of hanging.
        let t0 = Instant::now();
        let err = ft.zero().await.unwrap_err();
        assert!(matches!(err, FtError::Device(DeviceFault::Stale { .. })));
        assert!(t0.elapsed() <= DEFAULT_STALE_AFTER + Duration::from_millis(1));
        // And one asked while stale fails at once.
        assert!(matches!(
            ft.zero().await,
            Err(FtError::Device(DeviceFault::Stale { .. }))
        ));
    }

    #[tokio::test(start_paused = true)]
    async fn a_restored_zero_is_subtracted_as_a_measured_one() {
        // A new driver (after a lost link) reads the sensor unzeroed...
        let (ft, mut pipe) = actor_on_pipe();
        send(&mut pipe, [250, 0, -1000, 0, 0, 50]).await;
        let r = ft.latest().unwrap();
        assert!((r.zeroed.force_n.x - 2.5).abs() < 1e-12, "{r:?}");
        // ...until it is given the zero its predecessor measured.
        let offset = Wrench::from_array([2.5, 0.0, -10.0, 0.0, 0.0, 0.05]);
        ft.restore_zero(offset).await.unwrap();
        send(&mut pipe, [250, 0, -1000, 0, 0, 50]).await;
        let r = ft.latest().unwrap();
        assert!(r.zeroed.force_n.norm() < 1e-12 && r.zeroed.torque_nm.norm() < 1e-12);
        assert!((r.measured.force_n.x - 2.5).abs() < 1e-12);
    }

    #[tokio::test(start_paused = true)]
    async fn closing_the_link_or_shutting_down_stops_the_driver() {
        let (ft, pipe) = actor_on_pipe();
        drop(pipe);
        let mut status = ft.subscribe_status();
        let _ = tokio::time::timeout(
            Duration::from_secs(1),
            status.wait_for(|s| matches!(s, FtStatus::Stopped(_))),
        )
        .await;
        assert!(matches!(
            ft.status(),
            FtStatus::Stopped(Some(FtError::Link(LinkError::Closed { .. })))
        ));
        assert!(matches!(
            ft.latest(),
            Err(FtError::Link(LinkError::Closed { .. }))
        ));
        assert!(matches!(ft.zero().await, Err(FtError::Stopped)));

        let (ft, _pipe) = actor_on_pipe();
        ft.shutdown();
        let mut status = ft.subscribe_status();
        let _ = tokio::time::timeout(
            Duration::from_secs(1),
            status.wait_for(|s| matches!(s, FtStatus::Stopped(_))),
        )
        .await;
        assert!(matches!(ft.status(), FtStatus::Stopped(None)));
    }
}
