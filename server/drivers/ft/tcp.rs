//! The FT-150 through the UR controller: Robotiq's URCap serves the readings as ASCII on
//! TCP 63351 and takes commands on 63350 ([`super::urcap`] has the formats).
//!
//! Connection, in order: connect to the command port; ask `GET FWV`, `GET SNU`, `GET PYE`
//! (each with [`UrcapConfig::reply_timeout`]); check that the firmware is a force/torque
//! sensor's; connect to the stream port and wait for the first valid reading
//! ([`UrcapConfig::first_reading_timeout`]); hand the stream to the actor
//! ([`super::FtHandle`]). The command connection is closed then: nothing later needs it,
//! since zeroing is done on the host (the module docs of [`super`] say why `SET ZRO` is
//! not used).
//!
//! The addresses are configurable ([`UrcapConfig::for_host`] takes the controller's IP and
//! the standard ports) so tests can point the driver at listeners on `127.0.0.1:0`.

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::time::{Instant, timeout_at};
use tokio_util::sync::CancellationToken;

use super::codec::DeviceInfo;
use super::urcap::{self, LineParser, StreamParser, UrcapCommand, UrcapReply};
use super::{DeviceFault, DriverConfig, FtError, FtHandle, spawn_actor};
use crate::drivers::link::{self, LinkError};

/// Everything the URCap connection needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UrcapConfig {
    /// The stream port (controller:63351).
    pub stream_addr: SocketAddr,
    /// The command port (controller:63350).
    pub command_addr: SocketAddr,
    /// Wait for one TCP connection (2 s).
    pub connect_timeout: Duration,
    /// Wait for one command's reply (1 s).
    pub reply_timeout: Duration,
    /// Wait for the first valid reading on the stream (1 s).
    pub first_reading_timeout: Duration,
    /// Staleness and zeroing.
    pub driver: DriverConfig,
}

impl UrcapConfig {
    /// The URCap on the controller at `host`, standard ports.
    #[must_use]
    pub fn for_host(host: IpAddr) -> Self {
        Self::new(
            SocketAddr::new(host, urcap::STREAM_PORT),
            SocketAddr::new(host, urcap::COMMAND_PORT),
        )
    }

    /// The URCap at explicit addresses.
    #[must_use]
    pub fn new(stream_addr: SocketAddr, command_addr: SocketAddr) -> Self {
        Self {
            stream_addr,
            command_addr,
            connect_timeout: Duration::from_secs(2),
            reply_timeout: Duration::from_secs(1),
            first_reading_timeout: Duration::from_secs(1),
            driver: DriverConfig::default(),
        }
    }
}

/// Connects to the URCap (module docs). `cancel` ends the attempt and, later, the driver.
///
/// # Errors
/// [`LinkError::Open`] if a port refuses; [`LinkError::OpenTimeout`] /
/// [`LinkError::ReadTimeout`] if a connection, reply or the first reading does not come;
/// [`LinkError::Malformed`] for a reply that does not parse; [`DeviceFault::WrongFirmware`];
/// [`FtError::Cancelled`].
pub async fn connect_urcap(
    config: &UrcapConfig,
    cancel: CancellationToken,
) -> Result<FtHandle, FtError> {
    let handshake = async {
        let mut commands = link::connect(config.command_addr, config.connect_timeout).await?;
        let info = identify(&mut commands, config).await?;
        drop(commands);
        tracing::info!(firmware = %info.firmware, serial = %info.serial_number,
            year = info.production_year, "FT sensor identified through the URCap");
        let peer = config.stream_addr;
        let mut stream = link::connect(peer, config.connect_timeout).await?;
        let mut parser = StreamParser::new();
        let deadline = Instant::now() + config.first_reading_timeout;
        let mut chunk = [0_u8; 1024];
        loop {
            let n = match timeout_at(deadline, stream.read(&mut chunk)).await {
                Err(_) => {
                    return Err(FtError::from(LinkError::ReadTimeout {
                        peer: peer.into(),
                        waiting_for: "the first URCap reading".into(),
                        timeout: config.first_reading_timeout,
                    }));
                }
                Ok(Ok(0)) => {
                    return Err(LinkError::Closed {
                        peer: peer.into(),
                        during: "waiting for the first URCap reading",
                    }
                    .into());
                }
                Ok(Ok(n)) => n,
                Ok(Err(e)) => {
                    let during = "waiting for the first URCap reading";
                    return Err(LinkError::from_io(peer, during, e).into());
                }
            };
            let first = parser.feed(chunk.get(..n).unwrap_or_default());
            if !first.is_empty() {
                return Ok((info, stream, parser, first, Instant::now()));
            }
        }
    };
    let (info, stream, parser, first, first_at) = tokio::select! {
        r = handshake => r?,
        () = cancel.cancelled() => return Err(FtError::Cancelled { during: "connecting" }),
    };
    Ok(spawn_actor(
        config.stream_addr.into(),
        stream,
        parser,
        first,
        first_at,
        info,
        config.driver,
        cancel,
    ))
}

async fn identify(commands: &mut TcpStream, config: &UrcapConfig) -> Result<DeviceInfo, FtError> {
    let peer = config.command_addr;
    let mut lines = LineParser::new();
    let mut ask = async |command: UrcapCommand| -> Result<UrcapReply, FtError> {
        commands
            .write_all(&command.to_wire())
            .await
            .map_err(|e| LinkError::from_io(peer, "sending a URCap command", e))?;
        let deadline = Instant::now() + config.reply_timeout;
        let mut chunk = [0_u8; 256];
        loop {
            let n = match timeout_at(deadline, commands.read(&mut chunk)).await {
                Err(_) => {
                    return Err(LinkError::ReadTimeout {
                        peer: peer.into(),
                        waiting_for: "a URCap command reply".into(),
                        timeout: config.reply_timeout,
                    }
                    .into());
                }
                Ok(Ok(0)) => {
                    return Err(LinkError::Closed {
                        peer: peer.into(),
                        during: "waiting for a URCap command reply",
                    }
                    .into());
                }
                Ok(Ok(n)) => n,
                Ok(Err(e)) => {
                    let during = "waiting for a URCap command reply";
                    return Err(LinkError::from_io(peer, during, e).into());
                }
            };
            // The first non-empty line is the reply.
            if let Some(line) = lines
                .feed(chunk.get(..n).unwrap_or_default())
                .into_iter()
                .find(|l| !l.trim().is_empty())
            {
                return urcap::parse_reply(command, &line).map_err(|e| {
                    LinkError::Malformed {
                        peer: peer.into(),
                        what: "URCap reply",
                        detail: e.to_string(),
                    }
                    .into()
                });
            }
        }
    };
    let UrcapReply::FirmwareVersion(firmware) = ask(UrcapCommand::GetFirmwareVersion).await? else {
        return Err(unexpected(peer, UrcapCommand::GetFirmwareVersion));
    };
    if !firmware.is_ft_sensor() {
        return Err(DeviceFault::WrongFirmware {
            found: firmware.to_string(),
        }
        .into());
    }
    let UrcapReply::SerialNumber(serial_number) = ask(UrcapCommand::GetSerialNumber).await? else {
        return Err(unexpected(peer, UrcapCommand::GetSerialNumber));
    };
    let UrcapReply::ProductionYear(production_year) = ask(UrcapCommand::GetProductionYear).await?
    else {
        return Err(unexpected(peer, UrcapCommand::GetProductionYear));
    };
    Ok(DeviceInfo {
        firmware,
        serial_number,
        production_year,
    })
}

fn unexpected(peer: SocketAddr, command: UrcapCommand) -> FtError {
    LinkError::Malformed {
        peer: peer.into(),
        what: "URCap reply",
        detail: format!("not a reply to {command}"),
    }
    .into()
}
