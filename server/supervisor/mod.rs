//! The station's supervisor: it alone holds the robot and sensor handles and moves the
//! arm.
//!
//! * [`station`] — one station's configuration, the [`StationHandle`] the API holds
//!   (orders, controls, status, the live stream) and the messages it publishes.
//! * [`run`] — the station task: the session state machine over the drivers.
//! * [`plug`] — one plug-in or plug-out phase: the control loop at the robot's rate over
//!   the real drivers, with the control core in the loop.
//! * [`metrics`] — what the control loops measure.
//! * [`network`] — the station's port to its charging network (OCPP's central system):
//!   the authorization of each charge and the charge's events.

pub mod metrics;
pub mod network;
pub mod plug;
pub mod rig;
pub mod run;
pub mod simulated;
pub mod station;

use std::collections::BTreeMap;
use std::sync::Arc;

pub use metrics::{CycleRecorder, LoopMetrics};
pub use station::{
    ChargeTarget, LiveMessage, Order, QueueSlot, SimScenario, StationConfig, StationHandle,
    StationId, StationStatus, SupervisorError,
};

use crate::store::{Store, TelemetryTx};
use simulated::Simulator;

/// Every station of the service.
#[derive(Debug, Clone)]
pub struct Supervisor {
    stations: BTreeMap<StationId, StationHandle>,
}

impl Supervisor {
    /// Registers each station in the store and starts its task; a station with a port in
    /// `networks` asks its network before each charge and tells it how it goes. The
    /// tasks connect their drivers in the background (a station whose robot is
    /// unreachable is reported unhealthy, not fatal) and take orders once connected.
    ///
    /// # Errors
    /// The store fails.
    pub async fn start(
        store: Store,
        stations: Vec<StationConfig>,
        telemetry: TelemetryTx,
        metrics: LoopMetrics,
        simulator: Arc<dyn Simulator>,
        mut networks: BTreeMap<StationId, network::NetworkPort>,
    ) -> Result<Self, SupervisorError> {
        let mut handles = BTreeMap::new();
        for config in stations {
            store.ensure_station(config.id.as_str()).await?;
            let lock = store.station_lock(config.id.as_str()).await?;
            let network = networks.remove(&config.id);
            let handle = run::spawn(
                config,
                lock,
                store.clone(),
                telemetry.clone(),
                metrics.clone(),
                Arc::clone(&simulator),
                network,
            );
            handles.insert(handle.id().clone(), handle);
        }
        Ok(Self { stations: handles })
    }

    /// One station.
    #[must_use]
    pub fn station(&self, id: &str) -> Option<&StationHandle> {
        self.stations
            .iter()
            .find(|(k, _)| k.as_str() == id)
            .map(|(_, v)| v)
    }

    /// Every station, by id.
    pub fn stations(&self) -> impl Iterator<Item = &StationHandle> {
        self.stations.values()
    }

    /// Brings every arm to a safe stop and ends the tasks.
    pub async fn shutdown(&self) {
        for handle in self.stations.values() {
            handle.shutdown().await;
        }
    }
}
