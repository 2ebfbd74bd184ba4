//! The station task: the session state machine over the drivers.

use std::sync::Arc;

use tokio::sync::{broadcast, mpsc, watch};

use super::metrics::LoopMetrics;
use super::station::{
    Control, LIVE_CAPACITY, StationBackend, StationConfig, StationHandle, StationStatus,
    SupervisorError,
};
use crate::simstation::rtde_server::ControllerKind;
use crate::store::{Ending, SessionId, Store, TelemetryTx};

/// Starts a station's task and returns its handle.
pub(crate) fn spawn(
    config: StationConfig,
    lock: Option<SessionId>,
    store: Store,
    telemetry: TelemetryTx,
    metrics: LoopMetrics,
) -> StationHandle {
    let config = Arc::new(config);
    let (orders_tx, mut orders) = mpsc::channel(config.queue_capacity.max(1));
    let (controls_tx, mut controls) = mpsc::channel(16);
    let (live, _) = broadcast::channel(LIVE_CAPACITY);
    let kind = match &config.backend {
        StationBackend::Real { robot, .. } => robot.kind,
        StationBackend::Simulated { kind, .. } => *kind,
    };
    let (status_tx, status) = watch::channel(StationStatus {
        station_id: config.id.clone(),
        simulated: config.is_simulated(),
        controller: match kind {
            ControllerKind::Cb3 => "cb3",
            ControllerKind::ESeries => "e_series",
        },
        control_rate_hz: kind.base_rate_hz(),
        robot: None,
        ft: None,
        healthy: false,
        problem: Some("connecting".to_owned()),
        parameter_set: None,
        current: None,
        queued: 0,
        locked_by: lock,
    });
    let handle = StationHandle {
        config,
        orders: orders_tx,
        controls: controls_tx,
        status,
        live,
    };
    let _ = (telemetry, metrics);
    // INTERFACE BRANCH ONLY: the real task lands on main. Here every order fails.
    tokio::spawn(async move {
        loop {
            tokio::select! {
                Some(c) = controls.recv() => match c {
                    Control::Stop { id, reply } => { let _ = reply.send(Err(SupervisorError::NotActive(id))); }
                    Control::Estop { reply } => { let _ = reply.send(Ok(super::station::EstopOutcome { aborted_session: None, robot_stop_confirmed: false })); }
                    Control::Acknowledge { reply } => { let _ = reply.send(Ok(None)); }
                    Control::Shutdown { reply } => { let _ = reply.send(()); return; }
                },
                Some(order) = orders.recv() => {
                    let _ = store.end_session(&order.session.id, Ending::Failed, "not_implemented", "The station task is not on this branch yet.").await;
                }
                else => return,
            }
        }
    });
    let _ = status_tx;
    handle
}
