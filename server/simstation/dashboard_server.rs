//! The simulated controller's dashboard server (TCP 29999 on a real robot): the banner,
//! then one reply line per command line.
//!
//! Each line goes to the owner of the arm as a [`ControllerRequest::Dashboard`]; the
//! reply is [`super::controller::ControllerSoftware::dashboard`]'s text. `quit` closes
//! the connection after its reply (`Disconnected`). A line over [`MAX_LINE_LEN`] bytes,
//! or a command the owner does not answer within [`REQUEST_TIMEOUT`], closes the
//! connection.
//!
//! Shape of `serve` as in `simstation::rtde_server`.

use std::io;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinSet;
use tokio::time::timeout;
use tokio_util::sync::CancellationToken;

use super::controller::{ControllerRequest, DASHBOARD_BANNER};

/// Longest command line accepted (bytes).
pub const MAX_LINE_LEN: usize = 4096;
/// How long a connection waits for the owner of the arm to answer a command.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);

/// Accepts clients on `listener` until `cancel` fires (module docs).
///
/// # Errors
/// Never at present (accept errors are logged and retried); the `Result` leaves room.
pub async fn dashboard_serve(
    listener: TcpListener,
    requests: mpsc::Sender<ControllerRequest>,
    cancel: CancellationToken,
) -> io::Result<()> {
    let mut tasks = JoinSet::new();
    loop {
        tokio::select! {
            () = cancel.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, _peer)) => {
                    tasks.spawn(connection(stream, requests.clone(), cancel.child_token()));
                }
                Err(e) => {
                    tracing::warn!("dashboard server: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            },
            Some(_) = tasks.join_next(), if !tasks.is_empty() => {}
        }
    }
    tasks.shutdown().await;
    Ok(())
}

async fn connection(
    mut stream: TcpStream,
    requests: mpsc::Sender<ControllerRequest>,
    cancel: CancellationToken,
) {
    let _ = stream.set_nodelay(true);
    if stream
        .write_all(format!("{DASHBOARD_BANNER}\n").as_bytes())
        .await
        .is_err()
    {
        return;
    }
    let mut pending: Vec<u8> = Vec::with_capacity(256);
    let mut buf = [0_u8; 1024];
    loop {
        while let Some(end) = pending.iter().position(|&b| b == b'\n') {
            let raw: Vec<u8> = pending.drain(..=end).collect();
            let line = String::from_utf8_lossy(&raw)
                .trim_end_matches(['\n', '\r'])
                .to_owned();
            let quit = line.trim().eq_ignore_ascii_case("quit");
            let (tx, rx) = oneshot::channel();
            if requests
                .send(ControllerRequest::Dashboard { line, reply: tx })
                .await
                .is_err()
            {
                return;
            }
            let reply = tokio::select! {
                () = cancel.cancelled() => return,
                r = timeout(REQUEST_TIMEOUT, rx) => match r {
                    Ok(Ok(reply)) => reply,
                    Ok(Err(_)) | Err(_) => {
                        tracing::warn!("dashboard server: the controller did not answer");
                        return;
                    }
                },
            };
            if stream
                .write_all(format!("{reply}\n").as_bytes())
                .await
                .is_err()
                || quit
            {
                let _ = stream.shutdown().await;
                return;
            }
        }
        if pending.len() > MAX_LINE_LEN {
            tracing::info!("dashboard server: closing a connection: line too long");
            return;
        }
        let n = tokio::select! {
            () = cancel.cancelled() => return,
            r = stream.read(&mut buf) => match r {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            },
        };
        pending.extend_from_slice(&buf[..n]);
    }
}
