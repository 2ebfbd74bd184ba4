//! The link under every driver — a TCP connection to the UR controller or the URCap, or
//! the FT-150's serial line — and one error type for everything that is the *link's*
//! fault, whatever the device.
//!
//! A [`LinkError`] never means the device refused something or reported a fault:
//! refusals and device faults are the drivers' own error variants, which carry the
//! device's answer (`docs/architecture.md`, "Errors: a link failure is not a robot
//! refusal"; `slowtec/tokio-modbus` `src/lib.rs` keeps the two apart the same way).
//! Every variant names the peer, so a message in a session's failure or a log line says
//! which of the station's four connections failed.

use std::borrow::Cow;
use std::fmt;
use std::io;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::time::timeout;

/// The other end of a link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Peer {
    /// A TCP endpoint.
    Tcp(SocketAddr),
    /// A serial device.
    Serial(PathBuf),
}

impl From<SocketAddr> for Peer {
    fn from(addr: SocketAddr) -> Self {
        Self::Tcp(addr)
    }
}

impl fmt::Display for Peer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Tcp(addr) => write!(f, "{addr}"),
            Self::Serial(path) => write!(f, "{}", path.display()),
        }
    }
}

/// The connection failed, closed, stalled or carried bytes the protocol does not allow.
#[derive(Debug, Clone, Error)]
pub enum LinkError {
    /// The TCP connect or the serial open failed.
    #[error("cannot open the connection to {peer}: {source}")]
    Open {
        /// Where.
        peer: Peer,
        /// Why, as the OS said it.
        #[source]
        source: Arc<io::Error>,
    },
    /// The TCP connect did not finish in time.
    #[error("no connection to {peer} within {timeout:?}")]
    OpenTimeout {
        /// Where.
        peer: Peer,
        /// The bound.
        timeout: Duration,
    },
    /// The other end closed the connection (EOF, reset, broken pipe).
    #[error("{peer} closed the connection while {during}")]
    Closed {
        /// Who.
        peer: Peer,
        /// What the driver was doing.
        during: &'static str,
    },
    /// Reading or writing failed otherwise.
    #[error("I/O with {peer} failed while {during}: {source}")]
    Io {
        /// With whom.
        peer: Peer,
        /// What the driver was doing.
        during: &'static str,
        /// Why.
        #[source]
        source: Arc<io::Error>,
    },
    /// Nothing (or nothing valid, or not enough) arrived in time.
    #[error("no {waiting_for} from {peer} within {timeout:?}")]
    ReadTimeout {
        /// From whom.
        peer: Peer,
        /// What was awaited.
        waiting_for: Cow<'static, str>,
        /// The bound, in all.
        timeout: Duration,
    },
    /// A write did not complete in time (the peer stopped reading).
    #[error("writing to {peer} did not finish within {timeout:?}")]
    WriteTimeout {
        /// To whom.
        peer: Peer,
        /// The bound.
        timeout: Duration,
    },
    /// Bytes arrived that are not what the protocol allows.
    #[error("malformed {what} from {peer}: {detail}")]
    Malformed {
        /// Who sent it.
        peer: Peer,
        /// Which message.
        what: &'static str,
        /// What was wrong.
        detail: String,
    },
    /// A line longer than the client accepts (the peer is not what it should be).
    #[error("{peer} sent a line longer than {limit} bytes")]
    LineTooLong {
        /// Who.
        peer: Peer,
        /// The limit.
        limit: usize,
    },
    /// An earlier reply timed out, so a late reply may still arrive and be taken for the
    /// answer to the next request: the connection must be replaced.
    #[error("the connection to {peer} lost step after an earlier timeout: reconnect")]
    OutOfStep {
        /// With whom.
        peer: Peer,
    },
}

impl LinkError {
    /// An `io::Error` on the connection to `peer`: resets and EOF count as closed.
    pub(crate) fn from_io(peer: impl Into<Peer>, during: &'static str, e: io::Error) -> Self {
        let peer = peer.into();
        match e.kind() {
            io::ErrorKind::UnexpectedEof
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::BrokenPipe => Self::Closed { peer, during },
            _ => Self::Io {
                peer,
                during,
                source: Arc::new(e),
            },
        }
    }

    /// The peer this error is about.
    #[must_use]
    pub const fn peer(&self) -> &Peer {
        match self {
            Self::Open { peer, .. }
            | Self::OpenTimeout { peer, .. }
            | Self::Closed { peer, .. }
            | Self::Io { peer, .. }
            | Self::ReadTimeout { peer, .. }
            | Self::WriteTimeout { peer, .. }
            | Self::Malformed { peer, .. }
            | Self::LineTooLong { peer, .. }
            | Self::OutOfStep { peer } => peer,
        }
    }
}

/// Connects to `addr` within `bound`, with `TCP_NODELAY` (commands are small and
/// latency matters more than packet count).
///
/// # Errors
/// [`LinkError::Open`], [`LinkError::OpenTimeout`].
pub(crate) async fn connect(addr: SocketAddr, bound: Duration) -> Result<TcpStream, LinkError> {
    let stream = match timeout(bound, TcpStream::connect(addr)).await {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => {
            return Err(LinkError::Open {
                peer: addr.into(),
                source: Arc::new(e),
            });
        }
        Err(_) => {
            return Err(LinkError::OpenTimeout {
                peer: addr.into(),
                timeout: bound,
            });
        }
    };
    stream
        .set_nodelay(true)
        .map_err(|e| LinkError::from_io(addr, "connecting", e))?;
    Ok(stream)
}

/// Writes all of `bytes` within `bound`.
///
/// # Errors
/// [`LinkError::WriteTimeout`], or the I/O failure.
pub(crate) async fn write_all(
    stream: &mut TcpStream,
    addr: SocketAddr,
    bytes: &[u8],
    bound: Duration,
) -> Result<(), LinkError> {
    match timeout(bound, stream.write_all(bytes)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(LinkError::from_io(addr, "writing", e)),
        Err(_) => Err(LinkError::WriteTimeout {
            peer: addr.into(),
            timeout: bound,
        }),
    }
}
