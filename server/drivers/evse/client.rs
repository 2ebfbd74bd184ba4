//! The EVSE's connection: one actor owns the Modbus TCP context, polls the state and
//! meter blocks at a steady rate and publishes each poll on a `watch`; writes (enable
//! with a current, disable) come in on an `mpsc` with a `oneshot` reply and go out
//! between polls, so a poll never interleaves with a write on the wire.
//!
//! A link failure (the connection closed, an answer late) stops the actor with the error
//! — after a late answer the connection may be out of step — and the handle reports it;
//! the station connects a new one. A refusal (a Modbus exception) is not a link failure:
//! a write refused is that write's error, and a meter block refused is a poll without a
//! meter (the ESP32-EVSE answers the state block whatever its meter does).

use std::net::SocketAddr;
use std::time::Duration;

use thiserror::Error;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::{Instant, MissedTickBehavior, timeout};
use tokio_modbus::client::{Context, Reader as _, Writer as _};
use tokio_modbus::{ExceptionCode, Slave};
use tokio_util::sync::CancellationToken;

use super::registers::{
    self, CHARGING_CURRENT, ENABLED, METER_BLOCK, METER_BLOCK_LEN, MeterReading, RegisterError,
    STATE_BLOCK, STATE_BLOCK_LEN, StatusReading,
};
use crate::drivers::link::{self, LinkError};

/// Where the EVSE is and how the driver talks to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EvseConfig {
    /// Its Modbus TCP server.
    pub address: SocketAddr,
    /// Its unit id (1 unless reconfigured).
    pub unit: u8,
    /// How often both blocks are read.
    pub poll_period: Duration,
    /// How long one request may take (and the connect).
    pub reply_timeout: Duration,
    /// A poll older than this is stale ([`EvseHandle::latest`]).
    pub stale_after: Duration,
}

impl EvseConfig {
    /// The ESP32-EVSE at `address`: unit 1, polled every 100 ms, 1 s per reply, stale
    /// after 1 s (decision: ten polls a second sees the car stop asking within a tenth of
    /// a second, far less than the 3 s the standard gives a car to stop drawing).
    #[must_use]
    pub const fn new(address: SocketAddr) -> Self {
        Self {
            address,
            unit: 1,
            poll_period: Duration::from_millis(100),
            reply_timeout: Duration::from_secs(1),
            stale_after: Duration::from_secs(1),
        }
    }
}

/// One poll of the EVSE.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvsePoll {
    /// The state block.
    pub status: StatusReading,
    /// The meter block, `None` when the EVSE said its meter does not answer.
    pub meter: Option<MeterReading>,
    /// When the poll's answers arrived.
    pub at: Instant,
}

/// The EVSE cannot be reached, refused, or said something that is no reading.
#[derive(Debug, Clone, Error)]
pub enum EvseError {
    /// The connection failed.
    #[error("EVSE: {0}")]
    Link(#[from] LinkError),
    /// The EVSE answered a request with a Modbus exception.
    #[error("the EVSE refused {what} (register {register}): exception {code:?} ({code})")]
    Refused {
        /// What was asked.
        what: &'static str,
        /// Its first register.
        register: u16,
        /// The exception.
        code: ExceptionCode,
    },
    /// A block the EVSE sent could not be decoded.
    #[error("{0}")]
    Register(#[from] RegisterError),
    /// The newest poll is too old.
    #[error("EVSE: the newest poll is {age:?} old (limit {limit:?})")]
    Stale {
        /// Its age.
        age: Duration,
        /// The limit.
        limit: Duration,
    },
    /// The driver has stopped (shut down).
    #[error("EVSE: the driver has stopped")]
    Stopped,
}

/// A write for the actor.
#[derive(Debug)]
struct Command {
    /// Register and words, written in order.
    writes: Vec<(u16, u16, &'static str)>,
    reply: oneshot::Sender<Result<(), EvseError>>,
}

/// The EVSE driver's handle: cloneable, every clone the same connection.
#[derive(Debug, Clone)]
pub struct EvseHandle {
    polls: watch::Receiver<Option<EvsePoll>>,
    stopped: watch::Receiver<Option<EvseError>>,
    commands: mpsc::Sender<Command>,
    config: EvseConfig,
    cancel: CancellationToken,
}

impl EvseHandle {
    /// The newest poll if it is fresh.
    ///
    /// # Errors
    /// The error that stopped the driver; [`EvseError::Stale`] when the newest poll is
    /// older than the configured limit (or there is none yet).
    pub fn latest(&self) -> Result<EvsePoll, EvseError> {
        if let Some(e) = self.fault() {
            return Err(e);
        }
        let limit = self.config.stale_after;
        match *self.polls.borrow() {
            Some(p) if p.at.elapsed() <= limit => Ok(p),
            Some(p) => Err(EvseError::Stale {
                age: p.at.elapsed(),
                limit,
            }),
            None => Err(EvseError::Stale { age: limit, limit }),
        }
    }

    /// The first poll that arrives after this call (within `bound`): what the EVSE says
    /// *now*, after a write.
    ///
    /// # Errors
    /// The driver's fault, or [`EvseError::Stale`] when none arrives within `bound`.
    pub async fn next_poll(&self, bound: Duration) -> Result<EvsePoll, EvseError> {
        let mut polls = self.polls.clone();
        polls.mark_unchanged();
        let asked = Instant::now();
        let mut stopped = self.stopped.clone();
        let waited = timeout(bound, async {
            loop {
                tokio::select! {
                    changed = polls.changed() => {
                        if changed.is_err() {
                            return Err(self.fault().unwrap_or(EvseError::Stopped));
                        }
                        if let Some(p) = *polls.borrow_and_update()
                            && p.at >= asked
                        {
                            return Ok(p);
                        }
                    }
                    _ = stopped.changed() => {
                        return Err(self.fault().unwrap_or(EvseError::Stopped));
                    }
                }
            }
        })
        .await;
        waited.unwrap_or(Err(EvseError::Stale {
            age: bound,
            limit: bound,
        }))
    }

    /// Every poll as it arrives.
    #[must_use]
    pub fn subscribe(&self) -> watch::Receiver<Option<EvsePoll>> {
        self.polls.clone()
    }

    /// Why the driver stopped, if it has.
    #[must_use]
    pub fn fault(&self) -> Option<EvseError> {
        self.stopped.borrow().clone()
    }

    /// Whether the driver has stopped.
    #[must_use]
    pub fn is_dead(&self) -> bool {
        self.stopped.borrow().is_some() || self.commands.is_closed()
    }

    /// Allows charging at up to `amps` per phase: the set-point first, then enabled.
    ///
    /// # Errors
    /// [`RegisterError::Current`] outside 6–80 A (nothing written); the EVSE's refusal
    /// or the link's failure.
    pub async fn enable(&self, amps: f64) -> Result<(), EvseError> {
        let word = registers::charging_current_word(amps)?;
        self.write(vec![
            (CHARGING_CURRENT, word, "the charging current"),
            (ENABLED, 1, "enabling charging"),
        ])
        .await
    }

    /// Stops charging: the EVSE turns its PWM off and opens its contactor.
    ///
    /// # Errors
    /// The EVSE's refusal or the link's failure.
    pub async fn disable(&self) -> Result<(), EvseError> {
        self.write(vec![(ENABLED, 0, "disabling charging")]).await
    }

    async fn write(&self, writes: Vec<(u16, u16, &'static str)>) -> Result<(), EvseError> {
        let (reply, answer) = oneshot::channel();
        self.commands
            .send(Command { writes, reply })
            .await
            .map_err(|_| self.fault().unwrap_or(EvseError::Stopped))?;
        answer
            .await
            .map_err(|_| self.fault().unwrap_or(EvseError::Stopped))?
    }

    /// Stops the actor and closes the connection.
    pub fn shutdown(&self) {
        self.cancel.cancel();
    }
}

/// Connects to the EVSE and polls it once before returning, so the handle starts with a
/// reading (and a device that is not an EVSE fails here).
///
/// # Errors
/// [`EvseError`]: the link, a refusal, or a block that is no reading.
pub async fn connect(
    config: &EvseConfig,
    cancel: CancellationToken,
) -> Result<EvseHandle, EvseError> {
    let stream = link::connect(config.address, config.reply_timeout).await?;
    let mut ctx = tokio_modbus::client::tcp::attach_slave(stream, Slave(config.unit));
    let first = poll(&mut ctx, config).await?;
    let (polls_tx, polls) = watch::channel(Some(first));
    let (stopped_tx, stopped) = watch::channel(None);
    let (commands_tx, commands) = mpsc::channel(8);
    let actor = Actor {
        ctx,
        config: config.clone(),
        polls: polls_tx,
        commands,
    };
    let actor_cancel = cancel.clone();
    tokio::spawn(async move {
        let why = actor.run(&actor_cancel).await;
        let _ = stopped_tx.send(Some(why));
    });
    Ok(EvseHandle {
        polls,
        stopped,
        commands: commands_tx,
        config: config.clone(),
        cancel,
    })
}

struct Actor {
    ctx: Context,
    config: EvseConfig,
    polls: watch::Sender<Option<EvsePoll>>,
    commands: mpsc::Receiver<Command>,
}

impl Actor {
    /// Polls and writes until cancelled or the link fails; returns why it stopped.
    async fn run(mut self, cancel: &CancellationToken) -> EvseError {
        let mut tick = tokio::time::interval(self.config.poll_period);
        tick.set_missed_tick_behavior(MissedTickBehavior::Delay);
        tick.tick().await;
        let why = loop {
            tokio::select! {
                () = cancel.cancelled() => break EvseError::Stopped,
                _ = tick.tick() => match poll(&mut self.ctx, &self.config).await {
                    Ok(p) => {
                        self.polls.send_replace(Some(p));
                    }
                    // A broken link; or a block that is no reading, or a refused state
                    // block: the device is not behaving as an EVSE. Either way, stop.
                    Err(e) => break e,
                },
                command = self.commands.recv() => {
                    let Some(Command { writes, reply }) = command else {
                        break EvseError::Stopped;
                    };
                    let result = self.write(&writes).await;
                    let link_failed = matches!(result, Err(EvseError::Link(_)));
                    let failure = result.as_ref().err().cloned();
                    let _ = reply.send(result);
                    if link_failed && let Some(e) = failure {
                        break e;
                    }
                }
            }
        };
        let _ = tokio_modbus::client::Client::disconnect(&mut self.ctx).await;
        why
    }

    async fn write(&mut self, writes: &[(u16, u16, &'static str)]) -> Result<(), EvseError> {
        for &(register, word, what) in writes {
            let answer = timeout(
                self.config.reply_timeout,
                self.ctx.write_single_register(register, word),
            )
            .await;
            match flatten(answer, &self.config, what)? {
                Ok(()) => {}
                Err(code) => {
                    return Err(EvseError::Refused {
                        what,
                        register,
                        code,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Reads both blocks: the state block must answer; a refused meter block is a poll
/// without a meter.
async fn poll(ctx: &mut Context, config: &EvseConfig) -> Result<EvsePoll, EvseError> {
    let count = |n: usize| u16::try_from(n).unwrap_or(u16::MAX);
    let state = timeout(
        config.reply_timeout,
        ctx.read_holding_registers(STATE_BLOCK, count(STATE_BLOCK_LEN)),
    )
    .await;
    let state = flatten(state, config, "the state block")?.map_err(|code| EvseError::Refused {
        what: "the state block",
        register: STATE_BLOCK,
        code,
    })?;
    let status = registers::decode_status(&state)?;
    let meter = timeout(
        config.reply_timeout,
        ctx.read_holding_registers(METER_BLOCK, count(METER_BLOCK_LEN)),
    )
    .await;
    let meter = match flatten(meter, config, "the meter block")? {
        Ok(words) => Some(registers::decode_meter(&words)?),
        Err(_) => None,
    };
    Ok(EvsePoll {
        status,
        meter,
        at: Instant::now(),
    })
}

/// A request's outcome as the link's error, or the device's answer (a value or its
/// exception).
fn flatten<T>(
    answer: Result<tokio_modbus::Result<T>, tokio::time::error::Elapsed>,
    config: &EvseConfig,
    what: &'static str,
) -> Result<Result<T, ExceptionCode>, EvseError> {
    let peer = config.address;
    match answer {
        Err(_) => Err(LinkError::ReadTimeout {
            peer: peer.into(),
            waiting_for: format!("answer about {what}").into(),
            timeout: config.reply_timeout,
        }
        .into()),
        Ok(Err(tokio_modbus::Error::Transport(e))) => {
            Err(LinkError::from_io(peer, "talking Modbus", e).into())
        }
        Ok(Err(tokio_modbus::Error::Protocol(e))) => Err(LinkError::Malformed {
            peer: peer.into(),
            what: "Modbus answer",
            detail: e.to_string(),
        }
        .into()),
        Ok(Ok(answer)) => Ok(answer),
    }
}
