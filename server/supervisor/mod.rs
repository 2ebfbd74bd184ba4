//! The station's supervisor: it alone holds the robot and sensor handles and moves the
//! arm.
//!
//! * [`station`] — one station's configuration, the [`StationHandle`] the API holds
//!   (orders, controls, status, the live stream) and the messages it publishes.
//! * [`run`] — the station task: the session state machine over the drivers.
//! * [`plug`] — one plug-in or plug-out phase: the control loop at the robot's rate over
//!   the real drivers, with the control core in the loop.
//! * [`metrics`] — what the control loops measure.

pub mod metrics;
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
    /// Registers each station in the store and starts its task. The tasks connect their
    /// drivers in the background (a station whose robot is unreachable is reported
    /// unhealthy, not fatal) and take orders once connected.
    ///
    /// # Errors
    /// The store fails.
    pub async fn start(
        store: Store,
        stations: Vec<StationConfig>,
        telemetry: TelemetryTx,
        metrics: LoopMetrics,
        simulator: Arc<dyn Simulator>,
    ) -> Result<Self, SupervisorError> {
        let mut handles = BTreeMap::new();
        for config in stations {
            store.ensure_station(config.id.as_str()).await?;
            let lock = store.station_lock(config.id.as_str()).await?;
            let handle = run::spawn(
                config,
                lock,
                store.clone(),
                telemetry.clone(),
                metrics.clone(),
                Arc::clone(&simulator),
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
