//! What the service benches (`control_loop`, `ws_fanout`) share: the whole service
//! in-process on loopback (store on a temporary SQLite file, the telemetry writer with
//! the service's defaults, the supervisor with one simulated e-Series station, the API
//! on 127.0.0.1 port 0), a minimal HTTP/1.1 client to post sessions, WebSocket clients,
//! percentiles and the process's CPU time.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::Duration;

use futures_util::StreamExt as _;
use teslacharge::api::AppState;
use teslacharge::devices::{ControllerKind, FtTransport};
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::store::{SessionId, Store, TelemetryCounters};
use teslacharge::supervisor::metrics::CycleRecord;
use teslacharge::supervisor::station::{LiveMessage, StationBackend};
use teslacharge::supervisor::{
    CycleRecorder, LoopMetrics, StationConfig, StationHandle, StationId, Supervisor,
};
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::sync::broadcast::error::TryRecvError;
use tokio_tungstenite::tungstenite;
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tokio_util::sync::CancellationToken;

/// The station every bench drives.
pub const STATION: &str = "sim-1";

/// Every single wait (a connection, a request, the station's first health) is bounded by
/// this.
pub const WAIT: Duration = Duration::from_secs(30);

/// A whole number from the environment, or the default.
pub fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// A number from the environment, or the default.
pub fn env_f64(name: &str, default: f64) -> f64 {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// What [`Service::drive_sessions`] did.
#[derive(Debug, Default)]
pub struct Drive {
    /// The sessions posted.
    pub ids: Vec<SessionId>,
    /// Station locks acknowledged.
    pub acks: u64,
    /// The simulated station was stuck (`bay_not_clear`).
    pub stuck: bool,
}

/// The library's service, running on loopback, with the bench's recorder and the parts
/// the benches read.
pub struct Bench {
    pub addr: SocketAddr,
    pub key: String,
    pub store: Store,
    pub supervisor: Supervisor,
    pub metrics: LoopMetrics,
    pub recorder: CycleRecorder,
    pub telemetry: TelemetryCounters,
    pub state: AppState,
    service: std::sync::Arc<Service>,
    server: tokio::task::JoinHandle<std::io::Result<()>>,
    stop_server: CancellationToken,
    _dir: tempfile::TempDir,
}

impl Bench {
    /// Starts everything and waits (bounded) for the station to be healthy.
    pub async fn start() -> Result<Self, Box<dyn std::error::Error>> {
        let dir = tempfile::tempdir()?;
        let store = Store::open(dir.path().join("bench.db")).await?;
        // Room for an hour of 500 Hz cycles: far more than any bench runs.
        let recorder = CycleRecorder::new(2_000_000);
        let options = ServiceOptions {
            metrics: LoopMetrics::default().with_recorder(recorder.clone()),
            ..ServiceOptions::default()
        };
        let station = StationConfig {
            backend: StationBackend::Simulated {
                kind: ControllerKind::ESeries,
                ft: FtTransport::Serial,
                model: None,
            },
            ..StationConfig::simulated(StationId::parse(STATION)?)
        };
        let service = Service::start(store.clone(), vec![station], options).await?;
        let key = service
            .operator_key()
            .ok_or("a fresh database gets its first operator key")?
            .to_owned();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let stop_server = CancellationToken::new();
        let stop = stop_server.clone();
        let service = std::sync::Arc::new(service);
        let serving = std::sync::Arc::clone(&service);
        let server = tokio::spawn(async move {
            serving
                .serve(listener, async move { stop.cancelled().await })
                .await
        });
        let bench = Self {
            addr,
            key,
            store,
            supervisor: service.supervisor().clone(),
            metrics: service.metrics().clone(),
            recorder,
            telemetry: service.telemetry().clone(),
            state: service.state().clone(),
            service,
            server,
            stop_server,
            _dir: dir,
        };
        let deadline = tokio::time::Instant::now() + WAIT;
        while !bench.station().status().healthy {
            if tokio::time::Instant::now() > deadline {
                return Err(format!(
                    "the station is not healthy after {WAIT:?}: {:?}",
                    bench.station().status().problem
                )
                .into());
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Ok(bench)
    }

    /// The simulated stations' addresses (their control ports among them).
    pub fn service_addresses(&self) -> Vec<teslacharge::simstation::station::Addresses> {
        self.service.simulated_addresses()
    }

    pub fn station(&self) -> &StationHandle {
        self.supervisor
            .station(STATION)
            .expect("the bench's station")
    }

    /// Posts one session over HTTP: the simulated bay, the default scenario (the `demo`
    /// car), charging `charge_wh` into it. `Ok(None)` when the station's queue is full (409).
    pub async fn post_session(
        &self,
        charge_wh: f64,
    ) -> Result<Option<SessionId>, Box<dyn std::error::Error>> {
        let body = serde_json::json!({
            "station_id": STATION,
            "vehicle_id": "bench-car",
            "socket_pose": teslacharge::api::dto::simulated_bay_pose(),
            "target": {"energy_wh": charge_wh},
        })
        .to_string();
        let (status, reply) = http(self.addr, "POST", "/api/v1/sessions", &self.key, &body).await?;
        match status {
            201 => {
                let v: serde_json::Value = serde_json::from_str(&reply)?;
                let id = v["id"].as_str().ok_or("no id in the 201")?;
                Ok(Some(SessionId::parse(id)?))
            }
            409 => Ok(None),
            _ => Err(format!("POST /api/v1/sessions: {status} {reply}").into()),
        }
    }

    /// Posts sessions back to back until `stop`: whenever no session waits in the
    /// station's queue, one more is posted, so the next starts as soon as the current
    /// one ends.
    ///
    /// A session that ends early with the plug possibly in the car locks the station (as
    /// the service must); the bench then acknowledges it as an operator would
    /// (`POST …/ack`). If the arm was left touching the socket, the next session cannot
    /// park the simulated car (`bay_not_clear`), and no later one can: the simulated
    /// station is stuck, and this returns early with `stuck` set so that the bench can
    /// start a fresh service.
    pub async fn drive_sessions(&self, charge_wh: f64, stop: CancellationToken) -> Drive {
        let mut drive = Drive::default();
        let mut changes = self.station().subscribe();
        while !stop.is_cancelled() {
            loop {
                match changes.try_recv() {
                    Ok(LiveMessage::State(c)) if c.reason.as_deref() == Some("bay_not_clear") => {
                        drive.stuck = true;
                    }
                    Ok(_) | Err(TryRecvError::Lagged(_)) => {}
                    Err(_) => break,
                }
            }
            if drive.stuck {
                break;
            }
            let status = self.station().status();
            if status.locked_by.is_some() && status.current.is_none() {
                let path = format!("/api/v1/stations/{STATION}/ack");
                match http(self.addr, "POST", &path, &self.key, "").await {
                    Ok((200..=299, _)) => drive.acks += 1,
                    Ok((status, body)) => eprintln!("acknowledging the lock: {status} {body}"),
                    Err(e) => eprintln!("acknowledging the lock: {e}"),
                }
            } else if status.queued == 0 {
                match self.post_session(charge_wh).await {
                    Ok(Some(id)) => drive.ids.push(id),
                    Ok(None) => {}
                    Err(e) => eprintln!("posting a session: {e}"),
                }
            }
            tokio::select! {
                () = stop.cancelled() => {}
                () = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
        }
        drive
    }

    /// How the sessions ended (or where they are), with the failure reason if any:
    /// `state[:reason] × count`, comma-separated.
    pub async fn session_states(&self, ids: &[SessionId]) -> String {
        let mut counts: Vec<(String, usize, Option<String>)> = Vec::new();
        for id in ids {
            if let Ok(Some(s)) = self.store.get_session(id).await {
                let key = match &s.failure_reason {
                    Some(reason) => format!("{}:{reason}", s.state.as_str()),
                    None => s.state.as_str().to_owned(),
                };
                match counts.iter_mut().find(|(k, _, _)| *k == key) {
                    Some((_, n, _)) => *n += 1,
                    None => counts.push((key, 1, s.failure_detail.clone())),
                }
            }
        }
        let parts: Vec<String> = counts
            .iter()
            .map(|(k, n, detail)| match detail {
                Some(d) => format!("{k} × {n} (first: {d})"),
                None => format!("{k} × {n}"),
            })
            .collect();
        parts.join(", ")
    }

    /// The station's live stream URL at `hz` (None: every sample).
    pub fn live_url(&self, hz: Option<u32>) -> String {
        let q = hz.map(|hz| format!("?hz={hz}")).unwrap_or_default();
        format!("ws://{}/api/v1/stations/{STATION}/live{q}", self.addr)
    }

    /// Stops the arm, then the HTTP server (live streams close), then the writer and
    /// the store: the service's own shutdown.
    pub async fn shutdown(self) {
        self.stop_server.cancel();
        let _ = tokio::time::timeout(WAIT, self.server).await;
        drop((self.supervisor, self.state, self.store));
        match std::sync::Arc::try_unwrap(self.service) {
            Ok(service) => {
                let _ = tokio::time::timeout(WAIT, service.shutdown()).await;
            }
            Err(_) => eprintln!("the service is still shared after its server ended"),
        }
    }
}

pub type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A WebSocket client on `url` with the key in the `Authorization` header, bounded.
pub async fn ws_connect(url: &str, key: &str) -> Result<Ws, Box<dyn std::error::Error>> {
    let mut request = url.into_client_request()?;
    request
        .headers_mut()
        .insert("authorization", format!("Bearer {key}").parse()?);
    // A browser-sized read buffer: tungstenite zero-fills its whole read buffer (128 KiB
    // by default) before every read, which in 500 clients in this process would cost
    // more than the server being measured.
    let config = tungstenite::protocol::WebSocketConfig::default().read_buffer_size(16 * 1024);
    let (ws, _) = tokio::time::timeout(
        WAIT,
        tokio_tungstenite::connect_async_with_config(request, Some(config), false),
    )
    .await??;
    Ok(ws)
}

/// The next text frame, or `None` when the stream ends (or errs).
pub async fn next_text(ws: &mut Ws) -> Option<tungstenite::Utf8Bytes> {
    loop {
        match ws.next().await? {
            Ok(tungstenite::Message::Text(text)) => return Some(text),
            Ok(tungstenite::Message::Close(_)) | Err(_) => return None,
            Ok(_) => {}
        }
    }
}

/// `{"type":"lagged","missed":N}` → `Some(N)`.
pub fn lagged(text: &str) -> Option<u64> {
    if !text.starts_with(r#"{"type":"lagged""#) {
        return None;
    }
    let v: serde_json::Value = serde_json::from_str(text).ok()?;
    v["missed"].as_u64()
}

/// One HTTP/1.1 request with `Connection: close`: the status and the body (a chunked
/// body is decoded). Bounded by [`WAIT`].
pub async fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    key: &str,
    body: &str,
) -> Result<(u16, String), Box<dyn std::error::Error>> {
    let exchange = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        let request = format!(
            "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {key}\r\n\
             Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            body.len()
        );
        stream.write_all(request.as_bytes()).await?;
        let mut reply = Vec::new();
        stream.read_to_end(&mut reply).await?;
        Ok::<_, std::io::Error>(reply)
    };
    let reply = tokio::time::timeout(WAIT, exchange).await??;
    let reply = String::from_utf8(reply)?;
    let (head, body) = reply.split_once("\r\n\r\n").ok_or("no end of headers")?;
    let status: u16 = head.split_whitespace().nth(1).ok_or("no status")?.parse()?;
    let chunked = head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked");
    let body = if chunked {
        dechunk(body).ok_or("a bad chunked body")?
    } else {
        body.to_owned()
    };
    Ok((status, body))
}

fn dechunk(mut rest: &str) -> Option<String> {
    let mut out = String::new();
    loop {
        let (size, after) = rest.split_once("\r\n")?;
        let size = usize::from_str_radix(size.split(';').next()?.trim(), 16).ok()?;
        if size == 0 {
            return Some(out);
        }
        out.push_str(after.get(..size)?);
        rest = after.get(size + 2..)?;
    }
}

/// The motion phases among `cycles` (runs of the loop) and the seconds of motion they
/// span, from each phase's first command write to its last.
pub fn motion(cycles: &[CycleRecord]) -> (usize, f64) {
    let mut phases = 0;
    let mut seconds = 0.0;
    for run in cycles.chunk_by(|a, b| a.run == b.run) {
        phases += 1;
        if let (Some(first), Some(last)) = (run.first(), run.last()) {
            seconds += (last.written_at - first.written_at).as_secs_f64();
        }
    }
    (phases, seconds)
}

/// Of the controller periods the loop missed among `cycles`, how many the RTDE link
/// never delivered — the simulated controller's late ticks (its physics catches up and
/// sends only the newest state) or its RTDE server's — rather than packages that
/// arrived while the loop was not ready: between consecutive cycles of one phase, the
/// increase of the driver's own count, up to what the loop missed there. A phase's first
/// cycle has no predecessor and stays the loop's.
pub fn link_missed(cycles: &[CycleRecord]) -> u64 {
    cycles
        .windows(2)
        .filter(|w| w[0].run == w[1].run)
        .map(|w| {
            w[1].link_missed_total
                .saturating_sub(w[0].link_missed_total)
                .min(w[1].missed)
        })
        .sum()
}

/// The nearest-rank percentile `p` (0–100) of sorted values.
pub fn percentile<T: Copy + Default>(sorted: &[T], p: f64) -> T {
    if sorted.is_empty() {
        return T::default();
    }
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let rank = ((p / 100.0) * (sorted.len() as f64)).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// p50 / p99 / max of durations, in µs (sorts them).
pub fn p50_p99_max_us(values: &mut [Duration]) -> [f64; 3] {
    values.sort_unstable();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    [
        us(percentile(values, 50.0)),
        us(percentile(values, 99.0)),
        us(values.last().copied().unwrap_or_default()),
    ]
}

/// One Markdown table row: a name and p50 / p99 / p99.9 / max in µs (under
/// [`TABLE_HEADER`]).
pub fn row_us(name: &str, values: &mut [Duration]) -> String {
    let [p50, p99, max] = p50_p99_max_us(values);
    let p999 = percentile(values, 99.9).as_secs_f64() * 1e6;
    format!("| {name:<46} | {p50:>8.0} | {p99:>8.0} | {p999:>8.0} | {max:>8.0} |")
}

/// The header of [`row_us`]'s table, with its rule.
pub const TABLE_HEADER: &str =
    "| measure                                        |   p50 µs |   p99 µs | p99.9 µs |   max µs |
|------------------------------------------------|----------|----------|----------|----------|";

/// The process's CPU time so far (user + system, every thread), from `/proc/self/stat`,
/// in seconds. Linux reports it in clock ticks of `USER_HZ`, which is 100 on every
/// architecture Linux exposes to user space (`getconf CLK_TCK`).
pub fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count after it.
    let after = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = after.split_whitespace().collect();
    // Field 3 (state) is fields[0]; utime is field 14, stime field 15.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    #[allow(clippy::cast_precision_loss)]
    Some((utime + stime) as f64 / 100.0)
}

/// The machine's steal time so far, summed over its CPUs (s): time a virtual machine's
/// CPUs were ready to run but the hypervisor ran something else (`/proc/stat`, the
/// `cpu` line's eighth value, in `USER_HZ` ticks). Every thread stalls together then,
/// real-time ones included; no scheduling inside the machine can hide it.
pub fn machine_steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let steal: u64 = line.split_whitespace().nth(8)?.parse().ok()?;
    #[allow(clippy::cast_precision_loss)]
    Some(steal as f64 / 100.0)
}

/// The soft limit on open files (`/proc/self/limits`), if it can be read.
pub fn open_files_limit() -> Option<u64> {
    let limits = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = limits.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

/// A tokio runtime of two workers (the machine's cores), as the service would get; with
/// `RUST_LOG` set, the service's logs go to standard error.
pub fn runtime() -> tokio::runtime::Runtime {
    if std::env::var_os("RUST_LOG").is_some() {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_writer(std::io::stderr)
            .try_init();
    }
    // As `teslacharge serve` builds it: the API's threads below the stations'.
    teslacharge::threads::background_runtime(Some(2)).expect("a tokio runtime")
}
