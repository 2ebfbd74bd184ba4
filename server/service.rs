//! The service assembled in one place: the store's recovery after a restart, the first
//! operator key, the batching telemetry writer, one supervisor task per station, and the
//! API over them. `teslacharge serve`, the integration tests and the benches all start
//! the service through [`Service::start`], so what they exercise is what a station runs.
//!
//! The order matters and is the one `serve` documents: sessions an earlier process left
//! active are marked `interrupted` (and their stations locked) *before* any station task
//! starts, so no task ever sees a session that is both active and abandoned; the writer
//! exists before the stations, so their first cycle has somewhere to go.
//!
//! Shutdown ([`Service::shutdown`]) is the reverse, arm first: every station brings its
//! arm to a safe stop, live streams close, each OCPP charge point stores what its station
//! said last, then the writer commits what it holds and the store closes.
//!
//! This is also where the simulated station meets the supervisor: [`SimStations`] adapts
//! `simstation` to the supervisor's [`Simulator`] interface, so the supervisor reaches a
//! simulated station as it reaches a real one and names no simulator.

use std::collections::BTreeMap;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use thiserror::Error;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;

use crate::api::{self, ApiOptions, AppState};
use crate::bay::{ParkedCar, Scenario};
use crate::devices::{ControllerKind, FtTransport};
use crate::drivers::ur::UrEndpoints;
use crate::frames::{Base, Charger, Pose, Socket};
use crate::ocpp::{self, ChargePointHandle};
use crate::sim::model::SocketModel;
use crate::simstation::station::{Addresses, SimStation, SimStationConfig};
use crate::store::{
    KeyName, Role, StationLock, Store, StoreError, TelemetryCounters, TelemetryWriter,
    WriterConfig, WriterStats,
};
use crate::supervisor::network;
use crate::supervisor::simulated::{
    BoxFuture, ChargingTruth, ModelFile, SimDevices, SimulatedBay, SimulatedError, Simulator,
};
use crate::supervisor::station::FtLink;
use crate::supervisor::{LoopMetrics, StationConfig, Supervisor, SupervisorError};

/// How long [`Service::shutdown`] waits for each of the stations' stop and the writer's
/// last commit before it gives up on it (and says so in the log).
const SHUTDOWN_BOUND: Duration = Duration::from_secs(5);

/// What the service is built with besides its store and stations.
#[derive(Debug, Clone, Default)]
pub struct ServiceOptions {
    /// The telemetry writer's batching and capacity.
    pub telemetry: WriterConfig,
    /// The API's limits, timeouts and CORS.
    pub api: ApiOptions,
    /// The control loops' metrics (a bench or test may attach a cycle recorder).
    pub metrics: LoopMetrics,
}

/// Why the service did not start.
#[derive(Debug, Error)]
pub enum ServiceError {
    /// The store refused the recovery or the first key.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A station could not be started.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
}

/// The service, running: its stations' tasks, the telemetry writer, and the API's router
/// (not yet listening: [`Service::serve`] does that, and a test may call the router
/// directly).
#[derive(Debug)]
pub struct Service {
    store: Store,
    supervisor: Supervisor,
    state: AppState,
    router: Router,
    metrics: LoopMetrics,
    telemetry: TelemetryCounters,
    writer: JoinHandle<WriterStats>,
    interrupted: Vec<StationLock>,
    operator_key: Option<String>,
    simulated: SimStations,
    charge_points: Vec<ChargePointHandle>,
}

impl Service {
    /// Where the simulated stations started so far listen (their devices and their
    /// fault-injection ports), in the order they started: for tests and benches.
    #[must_use]
    pub fn simulated_addresses(&self) -> Vec<Addresses> {
        self.simulated.addresses()
    }

    /// Starts the service over `store` with `stations`, in the order the module docs give.
    ///
    /// # Errors
    /// A store that cannot be written, or a station that cannot be started.
    pub async fn start(
        store: Store,
        stations: Vec<StationConfig>,
        options: ServiceOptions,
    ) -> Result<Self, ServiceError> {
        let interrupted = store.mark_active_sessions_interrupted().await?;
        for lock in &interrupted {
            tracing::warn!(
                station = %lock.station_id,
                session = %lock.session_id,
                "session was {} when the service stopped: interrupted; the station stays locked until an operator acknowledges it",
                lock.was.as_str()
            );
        }
        let operator_key = if store.has_operator_key().await? {
            None
        } else {
            let name = KeyName::parse("first operator")?;
            Some(store.create_key(&name, Role::Operator).await?.plaintext)
        };
        let (telemetry_tx, writer) = TelemetryWriter::spawn_with(store.clone(), options.telemetry);
        let telemetry = telemetry_tx.counters();
        let metrics = options.metrics;
        let simulated = SimStations::default();
        // A station with a charging network gets a port to it; its charge point starts
        // once the station's handle exists (it orders sessions through it).
        let mut ports = BTreeMap::new();
        let mut networks = Vec::new();
        for station in stations.iter().filter(|s| s.network.is_some()) {
            let (port, events) = network::channel();
            ports.insert(station.id.clone(), port);
            networks.push((station.id.clone(), events));
        }
        let supervisor = Supervisor::start(
            store.clone(),
            stations,
            telemetry_tx,
            metrics.clone(),
            Arc::new(simulated.clone()),
            ports,
        )
        .await?;
        let charge_points = networks
            .into_iter()
            .filter_map(|(id, events)| {
                let handle = supervisor.station(id.as_str())?.clone();
                let config = handle.config().network.clone()?;
                tracing::info!(station = %id, url = %config.endpoint(), "OCPP charge point starting");
                Some(ocpp::spawn(config, handle, store.clone(), events))
            })
            .collect();
        let state = AppState::new(
            store.clone(),
            supervisor.clone(),
            &metrics,
            telemetry.clone(),
        );
        let router = api::router(state.clone(), &options.api);
        Ok(Self {
            store,
            supervisor,
            state,
            router,
            metrics,
            telemetry,
            writer,
            interrupted,
            operator_key,
            simulated,
            charge_points,
        })
    }

    /// The store.
    #[must_use]
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The stations' supervisor (the API's handles are taken from it).
    #[must_use]
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// The API's shared state.
    #[must_use]
    pub fn state(&self) -> &AppState {
        &self.state
    }

    /// The API's router, for a listener or for a test's `oneshot` requests.
    pub fn router(&self) -> Router {
        self.router.clone()
    }

    /// The control loops' metrics.
    #[must_use]
    pub fn metrics(&self) -> &LoopMetrics {
        &self.metrics
    }

    /// The telemetry writer's counters.
    #[must_use]
    pub fn telemetry(&self) -> &TelemetryCounters {
        &self.telemetry
    }

    /// The sessions this start found active and marked `interrupted` (their stations are
    /// locked until an operator acknowledges them).
    #[must_use]
    pub fn interrupted(&self) -> &[StationLock] {
        &self.interrupted
    }

    /// The operator key this start created, on a database that had none: shown once,
    /// never stored in plain text.
    #[must_use]
    pub fn operator_key(&self) -> Option<&str> {
        self.operator_key.as_deref()
    }

    /// Serves the API on `listener` until `shutdown` completes; then every arm is stopped
    /// first, the live streams close, and the HTTP server drains its connections.
    ///
    /// # Errors
    /// The listener's.
    pub async fn serve(
        &self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> std::io::Result<()> {
        let stopping = self.supervisor.clone();
        let closing = self.state.closing();
        api::serve(listener, self.router(), async move {
            shutdown.await;
            tracing::info!("shutting down: stopping the arms first");
            stopping.shutdown().await;
            closing.cancel();
        })
        .await
    }

    /// Stops every station (its arm first), closes the live streams, waits for the
    /// telemetry writer's last commit and closes the store. Each wait is bounded; what
    /// did not finish in time is logged. Returns the writer's figures when it finished.
    pub async fn shutdown(self) -> Option<WriterStats> {
        if tokio::time::timeout(SHUTDOWN_BOUND, self.supervisor.shutdown())
            .await
            .is_err()
        {
            tracing::warn!("the stations did not all stop within {SHUTDOWN_BOUND:?}");
        }
        // The arms have stopped: write how the sessions they were running ended (and the
        // locks) now, rather than leave them active for the next start to find.
        match self.store.mark_active_sessions_stopped().await {
            Ok(locks) => {
                for lock in &locks {
                    tracing::warn!(
                        station = %lock.station_id,
                        session = %lock.session_id,
                        reason = "service_stopped",
                        "session was {} at shutdown: interrupted; the station stays locked until an operator acknowledges it",
                        lock.was.as_str()
                    );
                }
            }
            Err(e) => tracing::error!("cannot store the sessions' ending at shutdown: {e}"),
        }
        self.state.closing().cancel();
        let Self {
            store,
            supervisor,
            state,
            router,
            writer,
            charge_points,
            ..
        } = self;
        // After the stations: a charge point stores what its station said last (the
        // transaction messages of a charge cut short) before the store closes.
        for cp in charge_points {
            if tokio::time::timeout(SHUTDOWN_BOUND, cp.shutdown())
                .await
                .is_err()
            {
                tracing::warn!("an OCPP charge point did not stop within {SHUTDOWN_BOUND:?}");
            }
        }
        // The writer ends once every sender is gone: the station tasks hold them, and the
        // router and state hold the supervisor.
        drop((supervisor, state, router));
        let stats = match tokio::time::timeout(SHUTDOWN_BOUND, writer).await {
            Ok(Ok(stats)) => Some(stats),
            Ok(Err(e)) => {
                tracing::warn!("telemetry writer: {e}");
                None
            }
            Err(_) => {
                tracing::warn!("telemetry writer still busy after {SHUTDOWN_BOUND:?}; leaving it");
                None
            }
        };
        store.close().await;
        stats
    }
}

/// The simulated stations of `simstation`, started on loopback with ephemeral ports, as
/// the supervisor's [`Simulator`]; it remembers where each listens.
#[derive(Debug, Clone, Default)]
pub struct SimStations {
    started: Arc<std::sync::Mutex<Vec<Addresses>>>,
}

impl SimStations {
    /// Where every simulated station started so far listens, in the order they started.
    #[must_use]
    pub fn addresses(&self) -> Vec<Addresses> {
        self.started
            .lock()
            .map_or_else(|p| p.into_inner().clone(), |a| a.clone())
    }
}

impl Simulator for SimStations {
    fn start(
        &self,
        kind: ControllerKind,
        ft: FtTransport,
        model: Option<ModelFile>,
    ) -> BoxFuture<'static, Result<Box<dyn SimulatedBay>, SimulatedError>> {
        let started = self.started.clone();
        Box::pin(async move {
            let config = sim_station_config(kind, ft, model.as_ref())?;
            let station = SimStation::start(config).await?;
            started
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push(station.addresses().clone());
            // The station task logs the start; where its devices listen is a detail.
            tracing::debug!(addresses = ?station.addresses(), "simulated station listening");
            Ok(Box::new(station) as Box<dyn SimulatedBay>)
        })
    }
}

/// A simulated station on loopback with ephemeral ports, on `model` (the identified
/// model without one).
fn sim_station_config(
    kind: ControllerKind,
    ft: FtTransport,
    model: Option<&ModelFile>,
) -> Result<SimStationConfig, SimulatedError> {
    let mut config = SimStationConfig::ephemeral(kind);
    config.ft = ft;
    if let Some(file) = model {
        // Checked when the configuration was loaded; a file that no longer parses is a
        // bug there, reported rather than unwrapped.
        SocketModel::from_toml(&file.text)
            .map_err(|e| format!("{}: {e}", file.path.display()))?
            .apply(&mut config.world);
    }
    Ok(config)
}

impl SimulatedBay for SimStation {
    fn devices(&self) -> Result<SimDevices, SimulatedError> {
        let a = self.addresses();
        let ft = match (&a.ft_serial, a.ft_stream, a.ft_command) {
            (Some(path), _, _) => FtLink::Serial {
                device: path.clone(),
            },
            (None, Some(stream), Some(command)) => FtLink::Urcap {
                host: stream.ip(),
                stream_port: stream.port(),
                command_port: command.port(),
            },
            _ => return Err("the simulated station serves no FT-150".into()),
        };
        let ur = UrEndpoints {
            rtde: a.rtde,
            secondary: a.secondary,
            dashboard: a.dashboard,
        };
        Ok(SimDevices {
            ur,
            ft,
            evse: a.evse,
        })
    }

    fn charging_truth(&self) -> ChargingTruth {
        let t = *self.evse_truth().borrow();
        ChargingTruth {
            soc_pct: t.soc_pct,
            broke_under_load: t.broke_under_load,
        }
    }

    fn park<'a>(
        &'a self,
        estimate: &'a Pose<Base, Socket>,
        scenario: &'a Scenario,
        car: &'a ParkedCar,
    ) -> BoxFuture<'a, Result<(), SimulatedError>> {
        Box::pin(async move { Ok(SimStation::park(self, estimate, scenario, car).await?) })
    }

    fn socket_from_tcp(&self) -> Pose<Socket, Charger> {
        self.truth().borrow().socket_from_tcp
    }

    fn shutdown(self: Box<Self>) -> BoxFuture<'static, ()> {
        Box::pin(SimStation::shutdown(*self))
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    #[test]
    fn a_simulated_stations_model_file_sets_its_physics() {
        let file = |text: &str| ModelFile {
            path: PathBuf::from("cars/test.toml"),
            text: text.into(),
        };
        let default = sim_station_config(ControllerKind::Cb3, FtTransport::Serial, None).unwrap();
        let with = sim_station_config(
            ControllerKind::Cb3,
            FtTransport::Serial,
            Some(&file("mu_shell = 0.31\n")),
        )
        .unwrap();
        assert!((with.world.contact.mu_shell - 0.31).abs() < 1e-12);
        assert!((default.world.contact.mu_shell - 0.31).abs() > 1e-3);
        // Keys the file leaves out keep the default model's values.
        assert_eq!(with.world.geometry, default.world.geometry);
        // A file that no longer parses is an error naming it, not a panic.
        let err = sim_station_config(
            ControllerKind::Cb3,
            FtTransport::Serial,
            Some(&file("mu_shell = \"x\"\n")),
        )
        .unwrap_err();
        assert!(err.to_string().contains("cars/test.toml"), "{err}");
    }
}
