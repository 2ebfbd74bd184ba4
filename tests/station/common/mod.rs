//! What the station tests share: the turn of the one simulated station at a time, a
//! service over a fresh database (or a given one) with keys of each role, requests
//! through `oneshot`, problem assertions, a WebSocket client, and `serve` as a process
//! ([`serve`]).

pub mod serve;
#[path = "../../interop/standard_ports.rs"]
pub mod standard_ports;
#[path = "../../interop/venv.rs"]
mod venv;

use std::net::{IpAddr, Ipv4Addr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::http::{HeaderMap, Method, Request, StatusCode, header};
use futures_util::StreamExt as _;
use serde_json::{Value, json};
use teslacharge::api::{ApiOptions, AppState};
use teslacharge::bay::{ParkedCar, Scenario, estimated_socket};
use teslacharge::devices::ControllerKind;
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::store::{KeyName, NewSession, Role, SessionId, SessionState, Store, WriterConfig};
use teslacharge::supervisor::station::{EvseLink, FtLink, RobotLink, StationBackend};
use teslacharge::supervisor::{
    ChargeTarget, LoopMetrics, Order, SimScenario, StationConfig, StationId,
};
use tokio_tungstenite::tungstenite;
use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
use tower::ServiceExt as _;

/// Every wait in these tests is bounded by this.
pub const WAIT: Duration = Duration::from_secs(20);

/// At most two simulated stations (whose physics is paced to the wall clock), or
/// processes that run one, at a time: the machine may have only two cores, and a station
/// uses about a quarter of one (the suite's whole run takes about 30 CPU-seconds in two
/// minutes), so two keep their real-time loops on time where three or more might not.
/// Every test of this binary that starts one holds a permit for its whole length.
static STATIONS: tokio::sync::Semaphore = tokio::sync::Semaphore::const_new(2);

/// A permit to run a simulated station.
pub type StationPermit = tokio::sync::SemaphorePermit<'static>;

/// Waits for a station's turn (async tests).
pub async fn one_station() -> StationPermit {
    STATIONS
        .acquire()
        .await
        .expect("the semaphore is never closed")
}

/// Waits for a station's turn (plain `#[test]`s, outside any runtime).
pub fn one_station_blocking() -> StationPermit {
    tokio::runtime::Builder::new_current_thread()
        .build()
        .expect("a current-thread runtime")
        .block_on(one_station())
}

/// Waits until no station runs, and keeps the machine to itself (plain `#[test]`s): for
/// a test that is a CPU hog of its own beside its station — headless Chromium, vitest's
/// workers — under which another station's sensor stream would go stale.
pub fn whole_machine_blocking() -> StationPermit {
    tokio::runtime::Builder::new_current_thread()
        .build()
        .expect("a current-thread runtime")
        .block_on(STATIONS.acquire_many(2))
        .expect("the semaphore is never closed")
}

pub struct TestApp {
    pub service: Service,
    pub router: Router,
    pub state: AppState,
    pub store: Store,
    pub operator: String,
    pub app1: String,
    pub app2: String,
    pub dir: std::sync::Arc<tempfile::TempDir>,
    _one: StationPermit,
}

/// Queues a session for the simulated station `sim-1` straight to its supervisor (as the
/// API would, without HTTP): `scenario` and `car` for the simulated bay, `target` where
/// the charge ends. Returns its id.
pub async fn queue_simulated(
    service: &Service,
    store: &Store,
    scenario: Scenario,
    car: ParkedCar,
    target: Option<ChargeTarget>,
) -> SessionId {
    queue_simulated_as(service, store, scenario, car, target, None).await
}

/// As [`queue_simulated`], the session carrying `id_tag` (who charges, for the
/// station's charging network) as a REST request's `id_tag` would.
pub async fn queue_simulated_as(
    service: &Service,
    store: &Store,
    scenario: Scenario,
    car: ParkedCar,
    target: Option<ChargeTarget>,
    id_tag: Option<&str>,
) -> SessionId {
    let station = service.supervisor().station("sim-1").expect("sim-1");
    let slot = station.reserve().expect("a place in the queue");
    let session = store
        .create_session(&NewSession {
            station_id: "sim-1".to_owned(),
            vehicle_id: "car-1".to_owned(),
            owner_key_id: None,
            socket_pose: json!({}),
            scenario: None,
            target: None,
            id_tag: id_tag.map(str::to_owned),
        })
        .await
        .expect("stored");
    let id = session.id;
    slot.send(Order {
        session,
        socket_estimate: estimated_socket(),
        sim: Some(SimScenario { scenario, car }),
        target,
    });
    id
}

/// Waits (at most `bound`) for the session to reach a state `wanted` accepts; a session
/// that ends otherwise fails the test, saying how it ended.
pub async fn wait_for_session(
    store: &Store,
    id: &SessionId,
    wanted: impl Fn(SessionState) -> bool,
    bound: Duration,
) -> SessionState {
    tokio::time::timeout(bound, async {
        loop {
            let s = store.get_session(id).await.unwrap().unwrap();
            if wanted(s.state) {
                return s.state;
            }
            assert!(
                !s.state.is_terminal(),
                "session ended {:?} ({:?}: {:?}) before the state waited for",
                s.state,
                s.failure_reason,
                s.failure_detail
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    })
    .await
    .expect("the session reaches the state within the bound")
}

pub fn real_station() -> StationConfig {
    let localhost = IpAddr::V4(Ipv4Addr::LOCALHOST);
    StationConfig {
        backend: StationBackend::Real {
            // Port 9 (discard) on loopback: nothing listens, the drivers never connect.
            robot: RobotLink {
                host: localhost,
                rtde_port: 9,
                secondary_port: 9,
                dashboard_port: 9,
                kind: ControllerKind::ESeries,
            },
            ft: FtLink::Urcap {
                host: localhost,
                stream_port: 9,
                command_port: 9,
            },
            evse: EvseLink {
                host: localhost,
                port: 9,
                unit: 1,
            },
        },
        ..StationConfig::simulated(StationId::parse("real-1").expect("id"))
    }
}

pub async fn spawn_app_with(opts: &ApiOptions, prepare: impl AsyncFnOnce(&Store)) -> TestApp {
    let dir = std::sync::Arc::new(tempfile::tempdir().expect("temp dir"));
    spawn_app_in(dir, opts, prepare).await
}

/// A service over the database in `dir` (kept alive by the app), e.g. a second start
/// after a first on the same file.
pub async fn spawn_app_in(
    dir: std::sync::Arc<tempfile::TempDir>,
    opts: &ApiOptions,
    prepare: impl AsyncFnOnce(&Store),
) -> TestApp {
    let one = one_station().await;
    let store = Store::open(db_path(dir.path())).await.expect("open store");
    prepare(&store).await;
    let options = ServiceOptions {
        telemetry: WriterConfig {
            batch_interval: Duration::from_millis(20),
            capacity: 4096,
            ..WriterConfig::default()
        },
        api: opts.clone(),
        metrics: LoopMetrics::default(),
    };
    let stations = vec![
        StationConfig::simulated(StationId::parse("sim-1").expect("id")),
        real_station(),
    ];
    let service = Service::start(store.clone(), stations, options)
        .await
        .expect("the service starts");
    // A database with keys already has its operator's; a fresh one gets the first.
    let operator = match service.operator_key() {
        Some(key) => key.to_owned(),
        None => key(&store, "operator", Role::Operator).await,
    };
    let app1 = key(&store, "app one", Role::App).await;
    let app2 = key(&store, "app two", Role::App).await;
    TestApp {
        router: service.router(),
        state: service.state().clone(),
        store,
        service,
        operator,
        app1,
        app2,
        dir,
        _one: one,
    }
}

async fn key(store: &Store, name: &str, role: Role) -> String {
    store
        .create_key(&KeyName::parse(name).expect("name"), role)
        .await
        .expect("key")
        .plaintext
}

/// The database file of a service in `dir`.
pub fn db_path(dir: &Path) -> std::path::PathBuf {
    dir.join("api.db")
}

pub async fn spawn_app() -> TestApp {
    spawn_app_with(&ApiOptions::default(), async |_| {}).await
}

pub struct Reply {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {:?}", String::from_utf8_lossy(&self.body)))
    }

    /// Asserts a problem document of this status and type slug; returns it.
    pub fn problem(&self, status: u16, slug: &str) -> Value {
        assert_eq!(
            self.status.as_u16(),
            status,
            "{}",
            String::from_utf8_lossy(&self.body)
        );
        let ct = self.headers[header::CONTENT_TYPE].to_str().expect("ascii");
        assert_eq!(ct, "application/problem+json");
        let p = self.json();
        assert_eq!(p["type"], format!("/api/v1/problems/{slug}"), "{p}");
        assert_eq!(p["status"], status);
        assert!(p["title"].is_string() && p["detail"].is_string(), "{p}");
        p
    }
}

impl TestApp {
    pub async fn call(
        &self,
        method: Method,
        uri: &str,
        key: Option<&str>,
        body: Option<Value>,
    ) -> Reply {
        let body = body.map(|b| b.to_string().into_bytes());
        self.raw(method, uri, key, body.as_deref(), Some("application/json"))
            .await
    }

    pub async fn raw(
        &self,
        method: Method,
        uri: &str,
        key: Option<&str>,
        body: Option<&[u8]>,
        content_type: Option<&str>,
    ) -> Reply {
        let mut request = Request::builder().method(method).uri(uri);
        if let Some(key) = key {
            request = request.header(header::AUTHORIZATION, format!("Bearer {key}"));
        }
        let request = match body {
            Some(bytes) => {
                // As a real client does; the body limit refuses a declared length at once.
                request = request.header(header::CONTENT_LENGTH, bytes.len());
                if let Some(ct) = content_type {
                    request = request.header(header::CONTENT_TYPE, ct);
                }
                request.body(Body::from(bytes.to_vec()))
            }
            None => request.body(Body::empty()),
        }
        .expect("request");
        let response = tokio::time::timeout(WAIT, self.router.clone().oneshot(request))
            .await
            .expect("in time")
            .expect("infallible");
        let status = response.status();
        let headers = response.headers().clone();
        let body = axum::body::to_bytes(response.into_body(), 64 * 1024 * 1024)
            .await
            .expect("body")
            .to_vec();
        Reply {
            status,
            headers,
            body,
        }
    }

    pub async fn create_session(&self, key: &str, station: &str) -> Value {
        self.create_session_with(key, session_body(station)).await
    }

    /// `POST /api/v1/sessions` with `body`, which must be created (201): the session.
    pub async fn create_session_with(&self, key: &str, body: Value) -> Value {
        let r = self
            .call(Method::POST, "/api/v1/sessions", Some(key), Some(body))
            .await;
        assert_eq!(
            r.status,
            StatusCode::CREATED,
            "{}",
            String::from_utf8_lossy(&r.body)
        );
        r.json()
    }

    /// The service's own shutdown: the arms first, then the writer and the store.
    /// `GET /api/v1/stations/{id}` with `key`, as JSON.
    pub async fn station(&self, key: &str, id: &str) -> Value {
        self.call(
            Method::GET,
            &format!("/api/v1/stations/{id}"),
            Some(key),
            None,
        )
        .await
        .json()
    }

    pub async fn shutdown(self) {
        let _ = tokio::time::timeout(WAIT, self.service.shutdown()).await;
    }
}

pub fn session_body(station: &str) -> Value {
    json!({
        "station_id": station,
        "vehicle_id": "WVW-1",
        "socket_pose": {"position_m": [0.8, 0.0, 0.6], "rpy_rad": [std::f64::consts::FRAC_PI_2, 0.0, std::f64::consts::FRAC_PI_2]},
    })
}

pub async fn ws_connect(
    url: &str,
    header_key: Option<&str>,
    protocols: Option<&str>,
) -> Result<
    (
        tokio_tungstenite::WebSocketStream<
            tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
        >,
        tungstenite::http::Response<Option<Vec<u8>>>,
    ),
    tungstenite::Error,
> {
    let mut request = url.into_client_request().expect("request");
    if let Some(key) = header_key {
        request.headers_mut().insert(
            header::AUTHORIZATION,
            format!("Bearer {key}").parse().expect("header"),
        );
    }
    if let Some(p) = protocols {
        request
            .headers_mut()
            .insert(header::SEC_WEBSOCKET_PROTOCOL, p.parse().expect("header"));
    }
    tokio::time::timeout(WAIT, tokio_tungstenite::connect_async(request))
        .await
        .expect("in time")
}

pub async fn next_json(
    ws: &mut tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
) -> Value {
    loop {
        let message = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("a message in time")
            .expect("open")
            .expect("frame");
        if let tungstenite::Message::Text(text) = message {
            return serde_json::from_str(&text).expect("JSON");
        }
    }
}

/// A simulated session's plug-in plateau (the median F_z pushing, N) is what the
/// simulator gives for the same car: `sim run --mode improved` with the default scenario
/// (4°/4°, seed 1), the CB3, the default model and the real FT link (8.3 ms), within 5 %
/// of the 75.6 N reference. The service reaches the same physics through the real drivers
/// over the devices' protocols; the one systematic difference there was — the plug
/// hanging below the commanded pose, which `sim run` calibrates out — is now calibrated
/// out by the simulated station too, and before that the service's plateau was −55 N
/// against the simulator's −74 N.
pub fn assert_plug_in_plateau_as_simulated(fz_n: f64) {
    use teslacharge::bay::Scenario;
    use teslacharge::control::Mode;
    use teslacharge::evaluation::{FT_FRAME_TIME_S, RunConfig, run};
    let mut cfg = RunConfig::new(Mode::Improved);
    cfg.ft_latency_s = FT_FRAME_TIME_S;
    let simulated = run(&Scenario::default(), &cfg, None)
        .expect("the default world builds")
        .plug_in
        .fz_plateau_n
        .expect("the simulated plug-in has a plateau");
    assert!(
        (fz_n - simulated).abs() <= 0.05 * 75.6,
        "plug-in plateau {fz_n:.1} N, the simulator's {simulated:.1} N (more than 3.8 N apart)"
    );
}

/// One line to the service's first simulated station's control port; its answer (one
/// line, trimmed).
pub async fn sim_control(service: &Service, line: &str) -> String {
    use tokio::io::{AsyncBufReadExt as _, AsyncWriteExt as _};
    let control = tokio::time::timeout(WAIT, async {
        loop {
            if let Some(a) = service.simulated_addresses().first() {
                return a.control;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("the simulated station starts");
    let stream = tokio::net::TcpStream::connect(control)
        .await
        .expect("the control port answers");
    let (rd, mut wr) = stream.into_split();
    wr.write_all(format!("{line}\n").as_bytes())
        .await
        .expect("the control port reads");
    let mut answer = String::new();
    tokio::time::timeout(WAIT, tokio::io::BufReader::new(rd).read_line(&mut answer))
        .await
        .expect("the control port answers in time")
        .expect("the control port writes");
    answer.trim().to_owned()
}

/// Why a session ended where a test wanted another state: its failure, and how punctual
/// the simulated station's threads were meanwhile (a stale sensor stream on a busy
/// machine is the machine's, a slow tick the physics') — first, short, so a truncated
/// test log still shows it.
pub async fn why_it_ended(service: &Service, session: &Value) -> String {
    let failure = &session["failure"];
    let timing = sim_control(service, "timing truth").await;
    format!(
        "{} {}: {}; station timing {timing}",
        session["state"], failure["reason"], failure["detail"]
    )
}

/// A Python with the interop requirements, installing them if needed — once per test
/// binary, so tests running in parallel do not build the same virtual environment twice.
pub fn python_with_requirements() -> PathBuf {
    static PYTHON: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    PYTHON.get_or_init(find_or_install_python).clone()
}

fn find_or_install_python() -> PathBuf {
    venv::find_or_install(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        Path::new(env!("CARGO_MANIFEST_DIR")),
    )
    .unwrap_or_else(|e| panic!("the interop clients: {e}"))
}

/// What the service logged (the `teslacharge` crate, INFO and above, plain text) from
/// the first call on, by every test of this binary: a test finds its own lines by its
/// session's id. Installed once, as the process's global subscriber; bounded to 64 MiB.
pub fn captured_logs() -> std::sync::Arc<std::sync::Mutex<Vec<u8>>> {
    use std::sync::{Arc, Mutex, OnceLock};
    static LOGS: OnceLock<Arc<Mutex<Vec<u8>>>> = OnceLock::new();
    LOGS.get_or_init(|| {
        let logs = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&logs);
        let subscriber = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::new("teslacharge=info"))
            .with_ansi(false)
            .with_writer(move || LogSink(Arc::clone(&sink)))
            .finish();
        tracing::subscriber::set_global_default(subscriber).expect("the only global subscriber");
        logs
    })
    .clone()
}

/// The writer of [`captured_logs`].
struct LogSink(std::sync::Arc<std::sync::Mutex<Vec<u8>>>);

impl std::io::Write for LogSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let mut logs = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if logs.len() < 64 << 20 {
            logs.extend_from_slice(buf);
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The captured lines that mention `needle`.
pub fn log_lines_with(needle: &str) -> Vec<String> {
    let logs = captured_logs();
    let logs = logs
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    String::from_utf8_lossy(&logs)
        .lines()
        .filter(|l| l.contains(needle))
        .map(str::to_owned)
        .collect()
}
