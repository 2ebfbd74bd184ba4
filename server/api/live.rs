//! `GET /api/v1/stations/{id}/live`: the station's live stream over a WebSocket.
//!
//! Authentication happens on the upgrade request (see [`super::auth`]: the
//! `Authorization` header, or a browser's `Sec-WebSocket-Protocol: teslacharge.v1,
//! bearer.KEY`); a refused key gets a 401 problem and no WebSocket.
//!
//! # Messages (JSON text frames, server to client)
//!
//! 1. First, always: `{"type":"state","snapshot":true,"station":{…status…},
//!    "session":{…session…}|null}` — the station's status and the session in progress
//!    (the JSON of `GET /api/v1/sessions/{id}`), so a client that joins mid-session
//!    knows where things stand before the first sample.
//! 2. Then every live message of the station:
//!    `{"type":"sample","session_id", …}` with the fields of
//!    [`crate::store::TelemetrySample`] (one per control cycle: the shape the JSON
//!    export lists) and `{"type":"state","session_id","from","to","reason",
//!    "detail"}` (each session state change, after it is stored).
//! 3. `{"type":"station",…status…}` when the station's status changes (health, queue,
//!    lock), at most once per second.
//! 4. `{"type":"lagged","missed":N}` when this client fell more than the live buffer
//!    behind: `N` messages were skipped and the stream goes on from the newest.
//!
//! `?hz=N` (1 to 500) thins the samples to about N per second, by their controller
//! time `t_s` (so the rate is exact whatever the delivery jitter); state, station and
//! lagged messages always pass. Messages from the client are ignored (a close frame
//! ends the stream), but for pongs.
//!
//! # Who sees what
//!
//! An operator sees everything. An app sees its own sessions' samples, state changes and
//! charging polls; of another app's session nothing but that the station is busy (the
//! status's `current.session_id` and `locked_by` are `null` for it, the snapshot's
//! `session` too). Each client's task asks the store once per session it meets
//! ([`Viewer`]).
//!
//! # Fan-out, backpressure and heartbeat
//!
//! The station's messages are thinned and serialised once per requested rate
//! ([`super::fanout`]); a client's task only filters and writes the prepared bytes. A
//! client that reads too slowly makes only its own receiver lag (and is told so). The
//! server pings every [`PING_INTERVAL`]; a client from which nothing (a pong, any frame)
//! has come for [`PONG_TIMEOUT`] is closed and its resources freed — a client that stops
//! reading stops answering pings, so it goes within a few seconds, and what it can hold
//! meanwhile is bounded (at most [`MAX_WRITE_BUFFER`] in the server's write buffer, plus
//! the kernel's send queue). A single write that cannot complete in [`SEND_TIMEOUT`]
//! ends the stream too.

use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::response::Response;
use serde::{Deserialize, Serialize};
use tokio::sync::broadcast::error::RecvError;
use tokio::time::Instant;
use utoipa::IntoParams;

use super::AppState;
use super::auth::{Viewer, WS_PROTOCOL, WsAuth};
use super::dto::{Session, StationStatusDto};
use super::error::{ApiError, Problem};
use super::extract::Query;
use super::fanout::{Fanout, Lagged};
use super::stations::station;
use crate::supervisor::StationHandle;

/// A single write that has not completed in this long ends the stream.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the server pings.
pub const PING_INTERVAL: Duration = Duration::from_secs(1);
/// A client from which nothing has come for this long is closed.
pub const PONG_TIMEOUT: Duration = Duration::from_secs(3);
/// The most the server buffers for one client beyond what the kernel takes (bytes):
/// about 4 s of samples at the full 500 Hz.
pub const MAX_WRITE_BUFFER: usize = 1024 * 1024;
/// The read buffer of one client's connection (bytes). A client sends only pongs and a
/// close; tungstenite zero-fills its whole read buffer before every read, and with its
/// default of 128 KiB that memset was 40 % of the fan-out's CPU (`perf`, `benches/ws_fanout.rs`).
pub const READ_BUFFER: usize = 4096;
/// Station status changes are forwarded at most this often.
pub const STATUS_INTERVAL: Duration = Duration::from_secs(1);
/// The highest `?hz=`.
pub const MAX_HZ: u32 = 500;

/// `?hz=N`.
#[derive(Debug, Clone, Copy, Default, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct LiveQuery {
    /// Samples per second, 1 to 500 (default: every sample).
    #[param(minimum = 1, maximum = 500)]
    pub hz: Option<u32>,
}

/// The stream's first message.
#[derive(Debug, Serialize)]
struct Snapshot {
    #[serde(rename = "type")]
    kind: &'static str,
    snapshot: bool,
    station: StationStatusDto,
    session: Option<Session>,
}

/// A station status change.
#[derive(Debug, Serialize)]
struct StationMessage {
    #[serde(rename = "type")]
    kind: &'static str,
    #[serde(flatten)]
    status: StationStatusDto,
}

/// Follow a station live (WebSocket). See the module docs of `api::live` for the
/// messages; `?hz=N` thins the samples.
///
/// Authentication: `Authorization: Bearer KEY`, or from a browser the subprotocols
/// `teslacharge.v1` and `bearer.KEY` (`new WebSocket(url, ["teslacharge.v1",
/// "bearer." + key])`); the server answers `teslacharge.v1`.
#[utoipa::path(
    get, path = "/api/v1/stations/{id}/live", tag = "stations",
    params(("id" = String, Path, description = "The station id"), LiveQuery),
    responses(
        (status = 101, description = "Switching to the WebSocket stream"),
        (status = 400, description = "Not a WebSocket upgrade", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such station", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`hz` not a number, or out of range", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn live(
    State(state): State<AppState>,
    WsAuth(auth): WsAuth,
    Path(id): Path<String>,
    Query(query): Query<LiveQuery>,
    upgrade: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let handle = station(&state, &id)?.clone();
    let fanout = state
        .fanout(&id)
        .cloned()
        .ok_or_else(|| ApiError::Internal(format!("station {id} has no live fan-out")))?;
    if let Some(hz) = query.hz {
        if !(1..=MAX_HZ).contains(&hz) {
            return Err(ApiError::InvalidValue {
                field: "hz".to_owned(),
                message: format!("must be 1 to {MAX_HZ}, got {hz}"),
            });
        }
    }
    let upgrade = upgrade.map_err(|r| ApiError::BadRequest(r.body_text()))?;
    let upgrade = upgrade
        .protocols([WS_PROTOCOL])
        .read_buffer_size(READ_BUFFER)
        .max_write_buffer_size(MAX_WRITE_BUFFER);
    Ok(upgrade.on_upgrade(move |socket| async move {
        let _client = state.ws_client_connected();
        let viewer = Viewer::new(auth, state.store().clone());
        let client = Client {
            socket,
            viewer,
            last_heard: Instant::now(),
        };
        client.stream(&state, &handle, &fanout, query.hz).await;
    }))
}

/// A phase in [0, 1) for the next client: successive clients spread evenly (the
/// golden-ratio sequence), with no randomness to seed.
fn next_phase() -> f64 {
    static CLIENTS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = CLIENTS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    (f64::from(n) * 0.618_033_988_749_895).fract()
}

/// One client's end of the stream.
struct Client {
    socket: WebSocket,
    viewer: Viewer,
    /// When something last came from the client (a pong, any frame).
    last_heard: Instant,
}

/// Why a stream ends: the client went, or was too slow.
struct Gone;

impl Client {
    async fn send(&mut self, message: Message) -> Result<(), Gone> {
        match tokio::time::timeout(SEND_TIMEOUT, self.socket.send(message)).await {
            Ok(Ok(())) => Ok(()),
            _ => Err(Gone),
        }
    }

    async fn send_json<T: Serialize>(&mut self, value: &T) -> Result<(), Gone> {
        let text = serde_json::to_string(value).map_err(|_| Gone)?;
        self.send(Message::Text(text.into())).await
    }

    async fn close(&mut self, code: u16, reason: &'static str) {
        let _ = self
            .send(Message::Close(Some(CloseFrame {
                code,
                reason: Utf8Bytes::from_static(reason),
            })))
            .await;
    }

    async fn snapshot(&mut self, state: &AppState, handle: &StationHandle) -> Snapshot {
        let status = handle.status();
        let visible = match &status.current {
            Some(current) => self
                .viewer
                .may_see(&current.session_id)
                .await
                .then_some(current.session_id),
            None => None,
        };
        let session = match visible {
            Some(id) => match state.store().get_session(&id).await {
                Ok(Some(row)) => {
                    let events = state
                        .store()
                        .session_events(&row.id)
                        .await
                        .unwrap_or_default();
                    Some(Session::from_row(&row, Some(&events)))
                }
                Ok(None) => None,
                Err(error) => {
                    // The stream can still be useful without it; the client sees `null`.
                    tracing::warn!(%error, "live: current session not readable");
                    None
                }
            },
            None => None,
        };
        Snapshot {
            kind: "state",
            snapshot: true,
            station: self.viewer.status(&status).await,
            session,
        }
    }

    async fn stream(
        mut self,
        state: &AppState,
        handle: &StationHandle,
        fanout: &Fanout,
        hz: Option<u32>,
    ) {
        // Subscribe before reading the snapshot, so nothing falls between the two.
        let mut frames = fanout.subscribe(hz);
        let mut status = handle.watch_status();
        status.mark_unchanged();
        let first = self.snapshot(state, handle).await;
        if self.send_json(&first).await.is_err() {
            return;
        }
        // Each client's periodic work at its own phase: 500 clients that connected
        // together would otherwise all ping, and all send a changed status, in the same
        // millisecond, and the samples queued behind that burst would arrive late.
        let phase = next_phase();
        let now = Instant::now();
        let mut status_tick =
            tokio::time::interval_at(now + STATUS_INTERVAL.mul_f64(phase), STATUS_INTERVAL);
        status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut ping_tick =
            tokio::time::interval_at(now + PING_INTERVAL.mul_f64(1.0 + phase), PING_INTERVAL);
        ping_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let closing = state.closing();
        loop {
            let sent = tokio::select! {
                () = closing.cancelled() => {
                    let code = axum::extract::ws::close_code::AWAY;
                    self.close(code, "the service is shutting down").await;
                    return;
                }
                received = frames.recv() => match received {
                    Ok(frame) => {
                        let visible = match &frame.session_id {
                            Some(id) => self.viewer.may_see(id).await,
                            None => true,
                        };
                        if visible {
                            self.send(Message::Text(frame.text)).await
                        } else {
                            Ok(())
                        }
                    }
                    Err(RecvError::Lagged(missed)) => self.send_json(&Lagged::new(missed)).await,
                    Err(RecvError::Closed) => return,
                },
                _ = status_tick.tick() => {
                    if status.has_changed().unwrap_or(false) {
                        status.mark_unchanged();
                        // The handle's status, not the watch's: only it counts the queue.
                        let current = self.viewer.status(&handle.status()).await;
                        let message = StationMessage { kind: "station", status: current };
                        self.send_json(&message).await
                    } else {
                        Ok(())
                    }
                }
                _ = ping_tick.tick() => {
                    if self.last_heard.elapsed() > PONG_TIMEOUT {
                        let code = axum::extract::ws::close_code::POLICY;
                        self.close(code, "no pong: the client stopped reading").await;
                        return;
                    }
                    self.send(Message::Ping(axum::body::Bytes::new())).await
                }
                incoming = self.socket.recv() => match incoming {
                    Some(Ok(Message::Close(_)) | Err(_)) | None => return,
                    // Pings are answered by the library; a pong, or anything else, shows
                    // the client is reading.
                    Some(Ok(_)) => {
                        self.last_heard = Instant::now();
                        Ok(())
                    }
                },
            };
            if sent.is_err() {
                return;
            }
        }
    }
}
