//! The station's HTTP and WebSocket surface (axum, tower-http, utoipa).
//!
//! The API holds no robot: it validates what clients send, stores sessions and hands
//! them to the station's supervisor through its [`StationHandle`](crate::supervisor::StationHandle)
//! (a queue place first, so a full queue stores nothing), reads the store for history and
//! telemetry, and forwards the station's live broadcast to WebSocket clients.
//!
//! # Routes
//!
//! Under `/api/v1` (`docs/architecture.md`, "External surface"):
//!
//! | route | who | module |
//! |---|---|---|
//! | `POST /sessions`, `GET /sessions`, `GET /sessions/{id}`, `POST /sessions/{id}/stop`, `GET /sessions/{id}/telemetry?format=csv\|json&from_s&to_s&every`, `GET /sessions/{id}/charging` | app (its own), operator | [`sessions`] |
//! | `GET /stations`, `GET /stations/{id}`, `POST /stations/{id}/estop` | any key | [`stations`] |
//! | `POST /stations/{id}/ack` | operator | [`stations`] |
//! | `GET /stations/{id}/live` (WebSocket) | any key | [`live`] |
//! | `GET\|PUT /controller/params`, `POST /calibrations` | operator | [`params`] |
//! | `GET /openapi.json`, `GET /docs`, `GET /problems/{slug}` | anyone | [`ops`], [`openapi`] |
//!
//! Outside it: `/healthz` (always 200), `/readyz` (the database answers and every
//! station is healthy, else 503 naming the station), `/metrics` (OpenMetrics text), and
//! `/` with `/assets/…`, the operator's dashboard ([`dashboard`]: the build of `web/`,
//! embedded in the binary). The probes and metrics need no key, as orchestrators and
//! Prometheus expect; they reveal counts, not sessions; nor does the dashboard's page,
//! which holds no data and asks for a key.
//!
//! Authentication and roles: [`auth`] (including why any key may e-stop, and how a
//! browser authenticates a WebSocket without putting its key in the URL).
//!
//! # Errors
//!
//! Every error is `application/problem+json` (RFC 9457) — see [`error`]. The `type` is
//! the relative URI `/api/v1/problems/{slug}` (the station serves a page for each, so
//! it resolves offline; the OpenAPI description lists them too):
//!
//! | slug | status | when |
//! |---|---|---|
//! | `malformed-json` | 400 | the body is not JSON (`line`, `column`; `field` when inside one) |
//! | `invalid-query` | 422 | a query parameter does not parse as its type, or is unknown (`field`) |
//! | `bad-request` | 400 | anything else malformed (a WebSocket handshake) |
//! | `unauthorized` | 401 | no key, or a malformed, unknown or revoked one (`WWW-Authenticate: Bearer`) |
//! | `forbidden` | 403 | the role may not (operators only) |
//! | `not-found` | 404 | no such session (or another app's), station, parameter set or route |
//! | `method-not-allowed` | 405 | |
//! | `queue-full` | 409 | the station's queue is full; nothing stored |
//! | `station-locked` | 409 | an interrupted session locks the station (`session_id`, when the caller may see that session) |
//! | `session-not-active` | 409 | stop of a session that has ended |
//! | `payload-too-large` | 413 | the body exceeds [`ApiOptions::body_limit_bytes`] |
//! | `unsupported-media-type` | 415 | a body that is not `application/json` |
//! | `invalid-body` | 422 | JSON of the wrong shape: wrong type, missing or unknown field, an array of the wrong length, a number beyond f64 such as `1e999` (`field`, `line`, `column`) |
//! | `invalid-value` | 422 | out of bounds, not finite, too long, a socket out of the arm's reach (`field`) |
//! | `scenario-not-allowed` | 422 | a `scenario` for a real station |
//! | `calibration-input` | 422 | a calibration CSV that cannot be used (`field`, `line`) |
//! | `station-unavailable` | 503 | the station's task has ended (shutting down) |
//! | `not-ready` | 503 | `/readyz` (`station_id`) |
//! | `timeout` | 503 | the request exceeded [`ApiOptions::request_timeout`] |
//! | `internal` | 500 | the service failed; the cause is logged once under the response's `x-request-id` |
//!
//! # Layers
//!
//! From the outside in: sensitive headers (`Authorization`, `Sec-WebSocket-Protocol`
//! are never printed), request id (a UUID in `x-request-id` unless the client sent one,
//! echoed on the response), trace (one span per request, with the id), CORS (only when
//! origins are configured), compression, the problem middleware (logs internal errors
//! once, turns every bare error response into a problem), timeout (503), panic catcher,
//! body limit (413). The router needs no port: tests drive it with
//! `tower::ServiceExt::oneshot`. Beneath the router, [`serve`] bounds the connections
//! themselves: headers within [`HEADER_READ_TIMEOUT`] (10 s; a half-sent request is
//! closed), at most [`MAX_CONNECTIONS`] (1024) at once, `TCP_NODELAY` on each.
//!
//! # Documentation
//!
//! `GET /api/v1/openapi.json` is generated from the handlers and the DTOs ([`dto`]:
//! the store's and supervisor's types stay free of utoipa); where a derive cannot state
//! a bound the handlers check (an array's items, a text rule, a set of names),
//! [`bounds`] builds it from the handlers' own constants. A bounded schemathesis run
//! with every check judges the document against the server in the test suite. `GET /api/v1/docs` is a
//! small self-contained page that renders it: no Swagger UI, whose assets come from a
//! CDN or are fetched at build time, because a station may be offline.

pub mod auth;
pub mod bounds;
pub mod dashboard;
pub mod dto;
pub mod error;
pub mod extract;
pub mod fanout;
pub mod live;
pub mod openapi;
pub mod ops;
pub mod params;
pub mod sessions;
pub mod stations;

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::header::{AUTHORIZATION, CONTENT_TYPE, LOCATION, SEC_WEBSOCKET_PROTOCOL};
use axum::http::{HeaderName, HeaderValue, Method, Request, StatusCode};
use axum::routing::{get, post};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::registry::Registry;
use tokio_util::sync::CancellationToken;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::sensitive_headers::SetSensitiveRequestHeadersLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::TraceLayer;

pub use error::{ApiError, Problem, ProblemType};

use crate::store::{SessionState, Store, TelemetryCounters};
use crate::supervisor::{LoopMetrics, Supervisor};

/// The request id header.
pub const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

/// How the router is built.
#[derive(Debug, Clone)]
pub struct ApiOptions {
    /// The largest request body (bytes); larger is 413. Calibration uploads are the
    /// largest bodies: a 30 s recording at 100 Hz is about 250 kB.
    pub body_limit_bytes: usize,
    /// The longest a request may take (the WebSocket stream is not a request: only its
    /// upgrade is bounded).
    pub request_timeout: Duration,
    /// Origins allowed cross-origin (CORS); empty: no CORS layer at all, so only the
    /// station's own pages (the dashboard) may call the API from a browser.
    pub cors_origins: Vec<HeaderValue>,
}

impl Default for ApiOptions {
    /// 4 MiB, 30 s, no CORS.
    fn default() -> Self {
        Self {
            body_limit_bytes: 4 * 1024 * 1024,
            request_timeout: Duration::from_secs(30),
            cors_origins: Vec::new(),
        }
    }
}

impl TryFrom<&crate::config::ApiSettings> for ApiOptions {
    type Error = axum::http::header::InvalidHeaderValue;

    /// The configuration's settings as the layers take them (a configured origin is
    /// already checked to be a valid header value; this cannot fail for one that parsed).
    fn try_from(s: &crate::config::ApiSettings) -> Result<Self, Self::Error> {
        Ok(Self {
            body_limit_bytes: s.body_limit_bytes,
            request_timeout: s.request_timeout,
            cors_origins: s
                .cors_allowed_origins
                .iter()
                .map(|o| HeaderValue::from_str(o.as_str()))
                .collect::<Result<_, _>>()?,
        })
    }
}

type StateLabel = Vec<(String, String)>;

#[derive(Debug)]
struct Inner {
    store: Store,
    supervisor: Supervisor,
    registry: Registry,
    ws_clients: Gauge,
    sessions_by_state: Family<StateLabel, Gauge>,
    closing: CancellationToken,
    /// Each station's live fan-out, by station id.
    fanouts: std::collections::HashMap<String, fanout::Fanout>,
}

/// What every handler shares. Cheap to clone.
#[derive(Debug, Clone)]
pub struct AppState {
    inner: Arc<Inner>,
}

/// Counts one connected WebSocket client while it lives.
#[derive(Debug)]
pub struct WsClientGuard(Gauge);

impl Drop for WsClientGuard {
    fn drop(&mut self) {
        self.0.dec();
    }
}

impl AppState {
    /// The state over the store, the stations, the control loops' metrics and the
    /// telemetry writer's counters (all exported at `/metrics`).
    #[must_use]
    pub fn new(
        store: Store,
        supervisor: Supervisor,
        loop_metrics: &LoopMetrics,
        telemetry: TelemetryCounters,
    ) -> Self {
        let mut registry = Registry::default();
        loop_metrics.register(&mut registry);
        // A family is only exported once it has a member: create each station's now, so
        // that a station that has not run a cycle yet shows zeros, not nothing.
        for station in supervisor.stations() {
            let label = LoopMetrics::label(station.id().as_str());
            let _ = loop_metrics.cycle_seconds.get_or_create(&label);
            let _ = loop_metrics.missed_cycles.get_or_create(&label);
            let _ = loop_metrics.cycles.get_or_create(&label);
        }
        let ws_clients = Gauge::default();
        registry.register(
            "teslacharge_websocket_clients",
            "Live-stream WebSocket clients connected",
            ws_clients.clone(),
        );
        let sessions_by_state = Family::<StateLabel, Gauge>::default();
        registry.register(
            "teslacharge_sessions",
            "Sessions in the database, by state",
            sessions_by_state.clone(),
        );
        registry.register_collector(Box::new(ops::TelemetryCollector(telemetry)));
        let fanouts = supervisor
            .stations()
            .map(|s| (s.id().to_string(), fanout::Fanout::new(s.clone())))
            .collect();
        Self {
            inner: Arc::new(Inner {
                store,
                supervisor,
                registry,
                ws_clients,
                sessions_by_state,
                closing: CancellationToken::new(),
                fanouts,
            }),
        }
    }

    /// The store.
    #[must_use]
    pub fn store(&self) -> &Store {
        &self.inner.store
    }

    /// The stations.
    #[must_use]
    pub fn supervisor(&self) -> &Supervisor {
        &self.inner.supervisor
    }

    /// Cancelled when the service shuts down: live streams close (with 1001 "going
    /// away"), so graceful shutdown is not held up by clients that never leave. Cancel
    /// it in the future given to [`serve`].
    #[must_use]
    pub fn closing(&self) -> CancellationToken {
        self.inner.closing.clone()
    }

    /// The live fan-out of the station `id`.
    #[must_use]
    pub fn fanout(&self, id: &str) -> Option<&fanout::Fanout> {
        self.inner.fanouts.get(id)
    }

    /// Counts a WebSocket client until the guard is dropped.
    #[must_use]
    pub fn ws_client_connected(&self) -> WsClientGuard {
        self.inner.ws_clients.inc();
        WsClientGuard(self.inner.ws_clients.clone())
    }

    /// WebSocket clients connected now.
    #[must_use]
    pub fn ws_clients(&self) -> i64 {
        self.inner.ws_clients.get()
    }

    fn set_sessions_in_state(&self, state: SessionState, n: i64) {
        self.inner
            .sessions_by_state
            .get_or_create(&vec![("state".to_owned(), state.as_str().to_owned())])
            .set(n);
    }

    fn encode_metrics(&self) -> Result<String, ApiError> {
        let mut text = String::new();
        prometheus_client::encoding::text::encode(&mut text, &self.inner.registry)
            .map_err(|e| ApiError::Internal(format!("encoding the metrics: {e}")))?;
        Ok(text)
    }
}

/// The whole service as a router (no port: see [`serve`]).
pub fn router(state: AppState, opts: &ApiOptions) -> Router {
    let v1 = Router::new()
        .route("/sessions", post(sessions::create).get(sessions::list))
        .route("/sessions/{id}", get(sessions::get))
        .route("/sessions/{id}/stop", post(sessions::stop))
        .route("/sessions/{id}/telemetry", get(sessions::telemetry))
        .route("/sessions/{id}/charging", get(sessions::charging))
        .route("/stations", get(stations::list))
        .route("/stations/{id}", get(stations::get))
        .route("/stations/{id}/estop", post(stations::estop))
        .route("/stations/{id}/ack", post(stations::ack))
        .route("/stations/{id}/live", get(live::live))
        .route("/controller/params", get(params::get).put(params::put))
        .route("/calibrations", post(params::calibrate))
        .route("/openapi.json", get(ops::openapi_json))
        .route("/docs", get(ops::docs))
        .route("/problems/{slug}", get(ops::problem_page));
    let mut app = Router::new()
        .nest("/api/v1", v1)
        .route("/", get(dashboard::index))
        .route("/assets/{*path}", get(dashboard::assets))
        .route("/healthz", get(ops::healthz))
        .route("/readyz", get(ops::readyz))
        .route("/metrics", get(ops::metrics))
        .fallback(ops::fallback)
        .with_state(state)
        // tower-http's limit replaces axum's own (which would apply a second, fixed
        // limit to the body extractors).
        .layer(DefaultBodyLimit::disable())
        .layer(RequestBodyLimitLayer::new(opts.body_limit_bytes))
        .layer(CatchPanicLayer::new())
        .layer(TimeoutLayer::with_status_code(
            StatusCode::SERVICE_UNAVAILABLE,
            opts.request_timeout,
        ))
        .layer(axum::middleware::from_fn(error::problem_middleware))
        .layer(CompressionLayer::new());
    if !opts.cors_origins.is_empty() {
        app = app.layer(
            CorsLayer::new()
                .allow_origin(AllowOrigin::list(opts.cors_origins.iter().cloned()))
                .allow_methods([Method::GET, Method::POST, Method::PUT])
                .allow_headers([AUTHORIZATION, CONTENT_TYPE, SEC_WEBSOCKET_PROTOCOL])
                .expose_headers([LOCATION, REQUEST_ID]),
        );
    }
    app.layer(PropagateRequestIdLayer::new(REQUEST_ID))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|request: &Request<_>| {
                    let id = request
                        .headers()
                        .get(REQUEST_ID)
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    tracing::info_span!(
                        "request",
                        method = %request.method(),
                        path = request.uri().path(),
                        request_id = id,
                    )
                })
                // Failures are logged once, by the problem middleware.
                .on_failure(()),
        )
        .layer(SetRequestIdLayer::new(REQUEST_ID, MakeRequestUuid))
        .layer(SetSensitiveRequestHeadersLayer::new([
            AUTHORIZATION,
            SEC_WEBSOCKET_PROTOCOL,
        ]))
}

/// How long a client may take to send a request's headers; then its connection is
/// closed. Without it a connection that sends half a request line holds a socket (and a
/// task) for as long as it likes: 300 of them took the server from 29 to 330 open files.
pub const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);

/// HTTP connections served at once; more wait in the kernel's accept queue until one
/// ends. A live stream's connection stops counting once it is upgraded (its client is
/// then bounded by the heartbeat: `live`).
pub const MAX_CONNECTIONS: usize = 1024;

/// Serves `router` on `listener` until `shutdown` resolves, then stops accepting and
/// waits for the requests in flight. Live streams close when [`AppState::closing`] is
/// cancelled: do it in `shutdown`.
///
/// Each connection: HTTP/1.1 (with upgrades, for the live stream), `TCP_NODELAY`, its
/// headers within [`HEADER_READ_TIMEOUT`], at most [`MAX_CONNECTIONS`] at once. axum's
/// own `serve` sets neither bound, so this is its loop over hyper's connection builder
/// with them.
///
/// # Errors
/// Never, today: a failed accept (out of file descriptors, a connection reset before
/// it was taken) is logged and retried after a pause.
pub async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioIo, TokioTimer};
    use hyper_util::service::TowerToHyperService;
    use tower::ServiceExt as _;

    let mut http1 = hyper::server::conn::http1::Builder::new();
    http1
        .timer(TokioTimer::new())
        .header_read_timeout(HEADER_READ_TIMEOUT);
    let slots = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    let connections = tokio_util::task::TaskTracker::new();
    let draining = CancellationToken::new();
    let service =
        router.map_request(|req: Request<hyper::body::Incoming>| req.map(axum::body::Body::new));
    tokio::pin!(shutdown);
    loop {
        let slot = tokio::select! {
            () = &mut shutdown => break,
            slot = Arc::clone(&slots).acquire_owned() => match slot {
                Ok(slot) => slot,
                Err(_) => break,
            },
        };
        let tcp = tokio::select! {
            () = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok((tcp, _)) => tcp,
                Err(error) => {
                    // As axum's loop: a transient error (EMFILE, a reset) must not end
                    // the server; pause so that a full descriptor table can drain.
                    tracing::warn!(%error, "accepting a connection failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        // No Nagle: a live sample is a small write that must go now. With Nagle, a
        // frame written while the previous one waits for the client's delayed ACK is held
        // for up to 40 ms; that was the whole tail of the fan-out's latency
        // (`benches/ws_fanout.rs`).
        if let Err(error) = tcp.set_nodelay(true) {
            tracing::debug!(%error, "TCP_NODELAY not set");
        }
        let connection = http1
            .serve_connection(TokioIo::new(tcp), TowerToHyperService::new(service.clone()))
            .with_upgrades();
        let draining = draining.clone();
        connections.spawn(async move {
            tokio::pin!(connection);
            tokio::select! {
                result = connection.as_mut() => {
                    if let Err(error) = result {
                        tracing::trace!("connection ended: {error}");
                    }
                }
                () = draining.cancelled() => {
                    // Finish the request in flight, then close.
                    connection.as_mut().graceful_shutdown();
                    if let Err(error) = connection.await {
                        tracing::trace!("connection ended: {error}");
                    }
                }
            }
            drop(slot);
        });
    }
    drop(listener);
    draining.cancel();
    connections.close();
    connections.wait().await;
    Ok(())
}
