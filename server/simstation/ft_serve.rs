//! The simulated FT-150 served over its real transports: a pseudo-terminal for the serial
//! line ([`serve_serial`]) and two TCP listeners for Robotiq's URCap ([`serve_urcap`]).
//!
//! Both are fed the sensor's samples through a `tokio::sync::watch` of [`FtSample`] that
//! the physics loop publishes at the sensor's rate (100 Hz). A `watch` holds the newest
//! sample only: a server that falls behind skips samples rather than queueing stale ones,
//! as a real sensor's host would see dropped frames. The value present when a server starts
//! is taken as already sent; each later `send` is one sample.
//!
//! # Decisions
//! * **Serial.** `SerialStream::pair()` makes the pty; the server owns the master end and
//!   keeps one slave descriptor open for its whole life, so the master never reads EIO when
//!   no client has the slave open, and clients may come and go.
//!   [`SerialSim::device_path`] is the slave's path for the driver (or another process) to
//!   open. Frames are written without waiting (`try_write`): with no client reading, the
//!   pty buffer fills and frames are dropped, as on a disconnected cable; a client that opens
//!   the port flushes what was queued. The line counts as quiet after [`LINE_QUIET`]
//!   without a byte from the host (what ends the jam signal).
//! * **URCap.** Every client of the stream port gets every sample as one ASCII reading; the
//!   command port answers `GET FWV/SNU/PYE` and `SET ZRO`, which (as on the real URCap)
//!   shifts the stream's zero to the newest sample. Silence ([`UrcapSim::set_silent`])
//!   suppresses the readings.
//! * Both stop when their [`CancellationToken`] is cancelled.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::{Instant, sleep_until, timeout};
use tokio_serial::SerialStream;
use tokio_util::sync::CancellationToken;

use super::ft150::Ft150;
use crate::drivers::ft::codec::{self, DeviceInfo};
use crate::drivers::ft::urcap::{self, CommandParser, UrcapCommand, UrcapReply};
use crate::sim::ft::FtSample;

/// Host silence after which the simulated sensor takes the jam signal as finished.
pub const LINE_QUIET: Duration = Duration::from_millis(30);
/// Longest wait to write a Modbus reply (a client that does not read loses it).
const REPLY_WRITE_TIMEOUT: Duration = Duration::from_millis(100);

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A running simulated serial FT-150.
#[derive(Debug)]
pub struct SerialSim {
    path: PathBuf,
    device: Arc<Mutex<Ft150>>,
    task: JoinHandle<io::Result<()>>,
}

impl SerialSim {
    /// The pty slave's path, to open as the sensor's serial port.
    #[must_use]
    pub fn device_path(&self) -> &Path {
        &self.path
    }

    /// The simulated sensor, for fault injection and inspection. Do not hold the guard
    /// across an `.await`.
    pub fn device(&self) -> MutexGuard<'_, Ft150> {
        lock(&self.device)
    }

    /// Waits for the server to end (after cancellation, or on a pty error).
    ///
    /// # Errors
    /// The pty's I/O error, if one ended it.
    pub async fn join(self) -> io::Result<()> {
        self.task.await.unwrap_or_else(|e| Err(io::Error::other(e)))
    }
}

/// Serves `device` on a new pseudo-terminal, with frames from `samples`, until `cancel`.
/// Must be called inside a tokio runtime.
///
/// # Errors
/// If the pty cannot be created.
pub fn serve_serial(
    device: Ft150,
    samples: watch::Receiver<FtSample>,
    cancel: CancellationToken,
) -> io::Result<SerialSim> {
    let (master, slave) = SerialStream::pair().map_err(io::Error::from)?;
    let path = PathBuf::from(
        tokio_serial::SerialPort::name(&slave)
            .ok_or_else(|| io::Error::other("the pty slave has no name"))?,
    );
    let device = Arc::new(Mutex::new(device));
    let task = tokio::spawn(run_serial(
        master,
        slave,
        Arc::clone(&device),
        samples,
        cancel,
    ));
    Ok(SerialSim { path, device, task })
}

async fn run_serial(
    mut master: SerialStream,
    // Held, never read: keeps the slave side open (see the module docs).
    _slave: SerialStream,
    device: Arc<Mutex<Ft150>>,
    mut samples: watch::Receiver<FtSample>,
    cancel: CancellationToken,
) -> io::Result<()> {
    let mut buf = [0_u8; 512];
    let mut quiet_at: Option<Instant> = None;
    let mut samples_open = true;
    samples.borrow_and_update();
    loop {
        tokio::select! {
            () = cancel.cancelled() => return Ok(()),
            read = master.read(&mut buf) => {
                let n = read?;
                let reply = lock(&device).on_bytes_from_host(buf.get(..n).unwrap_or_default());
                quiet_at = Some(Instant::now() + LINE_QUIET);
                if !reply.is_empty() {
                    // A client that does not read loses the reply, as on a real line.
                    let _ = timeout(REPLY_WRITE_TIMEOUT, master.write_all(&reply)).await;
                }
            }
            () = sleep_until(quiet_at.unwrap_or_else(Instant::now)), if quiet_at.is_some() => {
                lock(&device).on_line_quiet();
                quiet_at = None;
            }
            changed = samples.changed(), if samples_open => {
                if changed.is_err() {
                    // The physics has stopped: keep answering Modbus, send no more frames.
                    samples_open = false;
                    continue;
                }
                let sample = *samples.borrow_and_update();
                let frame = lock(&device).on_sample(&sample);
                if let Some(frame) = frame {
                    // Dropped if nobody reads (module docs).
                    let _ = master.try_write(&frame);
                }
            }
        }
    }
}

#[derive(Debug)]
struct UrcapState {
    identity: DeviceInfo,
    silent: bool,
    zero_raw: [i16; 6],
    /// The sample time (s) of the last reading sent on the stream.
    last_sent_t_s: Option<f64>,
}

/// A running simulated URCap.
#[derive(Debug)]
pub struct UrcapSim {
    state: Arc<Mutex<UrcapState>>,
    task: JoinHandle<()>,
}

impl UrcapSim {
    /// Suppresses the stream's readings (`true`) or resumes them.
    pub fn set_silent(&self, silent: bool) {
        lock(&self.state).silent = silent;
    }

    /// The raw counts the URCap's own zero (`SET ZRO`) subtracts.
    #[must_use]
    pub fn zero_raw(&self) -> [i16; 6] {
        lock(&self.state).zero_raw
    }

    /// The sample time (s) of the last reading sent on the stream, to any client.
    #[must_use]
    pub fn last_sent_t_s(&self) -> Option<f64> {
        lock(&self.state).last_sent_t_s
    }

    /// Waits for the server to end (after cancellation).
    pub async fn join(self) {
        let _ = self.task.await;
    }
}

/// Serves the URCap's stream on `stream_listener` (63351 in production) and its commands on
/// `command_listener` (63350), both already bound, with readings from `samples`, until
/// `cancel`. Must be called inside a tokio runtime.
#[must_use]
pub fn serve_urcap(
    stream_listener: TcpListener,
    command_listener: TcpListener,
    identity: DeviceInfo,
    samples: watch::Receiver<FtSample>,
    cancel: CancellationToken,
) -> UrcapSim {
    let state = Arc::new(Mutex::new(UrcapState {
        identity,
        silent: false,
        zero_raw: [0; 6],
        last_sent_t_s: None,
    }));
    let task = tokio::spawn(run_urcap(
        stream_listener,
        command_listener,
        Arc::clone(&state),
        samples,
        cancel,
    ));
    UrcapSim { state, task }
}

async fn run_urcap(
    stream_listener: TcpListener,
    command_listener: TcpListener,
    state: Arc<Mutex<UrcapState>>,
    samples: watch::Receiver<FtSample>,
    cancel: CancellationToken,
) {
    loop {
        tokio::select! {
            () = cancel.cancelled() => return,
            accepted = stream_listener.accept() => {
                if let Ok((socket, _)) = accepted {
                    tokio::spawn(stream_client(socket, Arc::clone(&state), samples.clone(), cancel.child_token()));
                }
            }
            accepted = command_listener.accept() => {
                if let Ok((socket, _)) = accepted {
                    tokio::spawn(command_client(socket, Arc::clone(&state), samples.clone(), cancel.child_token()));
                }
            }
        }
    }
}

fn zeroed_reading(raw: [i16; 6], zero: [i16; 6]) -> [f64; 6] {
    let mut counts = [0_i16; 6];
    for ((c, r), z) in counts.iter_mut().zip(raw).zip(zero) {
        *c = r.saturating_sub(z);
    }
    codec::counts_to_si(&counts)
}

async fn stream_client(
    mut socket: TcpStream,
    state: Arc<Mutex<UrcapState>>,
    mut samples: watch::Receiver<FtSample>,
    cancel: CancellationToken,
) {
    let _ = socket.set_nodelay(true);
    samples.borrow_and_update();
    loop {
        tokio::select! {
            () = cancel.cancelled() => return,
            changed = samples.changed() => {
                if changed.is_err() {
                    return;
                }
                let sample = *samples.borrow_and_update();
                let text = {
                    let mut s = lock(&state);
                    if !s.silent {
                        s.last_sent_t_s = Some(sample.t_s);
                    }
                    (!s.silent).then(|| urcap::format_reading(&zeroed_reading(sample.raw, s.zero_raw)))
                };
                if let Some(text) = text
                    && socket.write_all(text.as_bytes()).await.is_err()
                {
                    return;
                }
            }
        }
    }
}

async fn command_client(
    mut socket: TcpStream,
    state: Arc<Mutex<UrcapState>>,
    samples: watch::Receiver<FtSample>,
    cancel: CancellationToken,
) {
    let mut parser = CommandParser::new();
    let mut buf = [0_u8; 256];
    loop {
        let n = tokio::select! {
            () = cancel.cancelled() => return,
            read = socket.read(&mut buf) => match read {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            },
        };
        for command in parser.feed(buf.get(..n).unwrap_or_default()) {
            let reply = {
                let mut s = lock(&state);
                match command {
                    UrcapCommand::SetZero => {
                        s.zero_raw = samples.borrow().raw;
                        UrcapReply::Zeroed
                    }
                    UrcapCommand::GetSerialNumber => {
                        UrcapReply::SerialNumber(s.identity.serial_number)
                    }
                    UrcapCommand::GetFirmwareVersion => {
                        UrcapReply::FirmwareVersion(s.identity.firmware)
                    }
                    UrcapCommand::GetProductionYear => {
                        UrcapReply::ProductionYear(s.identity.production_year)
                    }
                }
            };
            if socket
                .write_all(urcap::format_reply(&reply).as_bytes())
                .await
                .is_err()
            {
                return;
            }
        }
    }
}
