//! `teslacharge serve`: the station service — the API and the dashboard over the stations'
//! supervisors, on one SQLite file.
//!
//! Start-up, in this order: the configuration is parsed and validated (a bad one is one
//! error naming the key, exit 2, nothing started); the database is opened (migrations
//! run); sessions left active by an earlier process are marked `interrupted` and their
//! stations locked; on a database without an operator key one is created; the telemetry
//! writer and each station's task start; the API listens; and one JSON line goes to
//! standard output with the addresses (and the new key, which is shown only this once).
//! Logs go to standard error.
//!
//! Shutdown (Ctrl-C or SIGTERM): every station brings its arm to a safe stop first; then
//! live streams close and the HTTP server drains; the telemetry writer commits what it
//! holds.

use std::io::Write as _;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use teslacharge::api::ApiOptions;
use teslacharge::config::{ConfigError, Env, ServiceConfig};
use teslacharge::service::{Service, ServiceOptions};
use teslacharge::store::Store;
use teslacharge::supervisor::LoopMetrics;

/// `serve` arguments.
#[derive(Debug, clap::Args)]
pub struct ServiceArgs {
    /// Add the simulated station `sim-1`: started in-process on loopback and reached
    /// through the real drivers.
    #[arg(long)]
    pub sim: bool,
    /// The TOML configuration (see README, "Configuration").
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The API's address (port 0: any free port, printed on start).
    #[arg(long, value_name = "ADDR")]
    pub listen: Option<SocketAddr>,
    /// The SQLite file (created if missing).
    #[arg(long, value_name = "PATH")]
    pub db: Option<PathBuf>,
    /// Connect the simulated station (`--sim`) to this OCPP 1.6J central system as
    /// charge point `sim-1` (OCPP-J appends the id: `ws://HOST:PORT/PATH/sim-1`).
    #[arg(long, value_name = "URL", requires = "sim")]
    pub ocpp_url: Option<String>,
}

fn config(args: &ServiceArgs) -> Result<ServiceConfig, ConfigError> {
    let env = Env::from_process()?;
    let config = ServiceConfig::load(args.config.as_deref(), &env)?
        .with_flags(args.listen, args.db.clone())?;
    let config = if args.sim {
        config.with_sim_station()?
    } else {
        config
    };
    match &args.ocpp_url {
        Some(url) => config.with_sim_ocpp(url),
        None => Ok(config),
    }
}

/// Runs the service until Ctrl-C or SIGTERM.
pub fn run(args: &ServiceArgs) -> ExitCode {
    let config = match config(args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("teslacharge serve: {e}");
            return ExitCode::from(2);
        }
    };
    if config.stations.is_empty() {
        tracing::warn!(
            "no stations configured: the API serves history only (add --sim or a [[stations]] table)"
        );
    }
    // The API's threads at a lower priority than the stations' (`teslacharge::threads`).
    let runtime = match teslacharge::threads::background_runtime(None) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("teslacharge serve: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(serve(config)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teslacharge serve: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The first line on standard output.
#[derive(Debug, serde::Serialize)]
struct Ready {
    url: String,
    dashboard: String,
    api: String,
    docs: String,
    db: PathBuf,
    stations: Vec<String>,
    /// Each station with a charging network: the central system's URL it connects to.
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    ocpp: std::collections::BTreeMap<String, String>,
    /// Only when this start created it: shown once, never again.
    #[serde(skip_serializing_if = "Option::is_none")]
    operator_key: Option<String>,
}

async fn serve(config: ServiceConfig) -> anyhow::Result<()> {
    let store = Store::open(&config.db)
        .await
        .with_context(|| format!("opening the database {}", config.db.display()))?;
    let options = ServiceOptions {
        telemetry: config.telemetry,
        api: ApiOptions::try_from(&config.api)?,
        metrics: LoopMetrics::default(),
    };
    let service = Service::start(store, config.stations.clone(), options).await?;
    let listener = tokio::net::TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("listening on {}", config.listen))?;
    let local = listener.local_addr()?;
    // A wildcard address is reachable on loopback; print that one.
    let shown = if local.ip().is_unspecified() {
        SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), local.port())
    } else {
        local
    };
    let url = format!("http://{shown}");
    let ready = Ready {
        dashboard: format!("{url}/"),
        api: format!("{url}/api/v1"),
        docs: format!("{url}/api/v1/docs"),
        url,
        db: config.db.clone(),
        stations: service
            .supervisor()
            .stations()
            .map(|s| s.id().to_string())
            .collect(),
        ocpp: config
            .stations
            .iter()
            .filter_map(|s| Some((s.id.to_string(), s.network.as_ref()?.endpoint())))
            .collect(),
        operator_key: service.operator_key().map(str::to_owned),
    };
    let mut out = std::io::stdout().lock();
    writeln!(out, "{}", serde_json::to_string(&ready)?)?;
    out.flush()?;
    drop(out);
    tracing::info!("serving on {local}");

    service
        .serve(listener, super::shutdown_signal())
        .await
        .context("serving HTTP")?;
    if let Some(stats) = service.shutdown().await {
        tracing::info!(?stats, "telemetry writer finished");
    }
    Ok(())
}
