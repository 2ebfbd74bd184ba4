//! `/api/v1/stations`: configuration summary and status, e-stop, acknowledgement.

use axum::Json;
use axum::extract::{Path, State};

use super::AppState;
use super::auth::{Auth, Viewer};
use super::dto::{AckResponse, EstopResponse, Station};
use super::error::{ApiError, Problem};
use crate::supervisor::StationHandle;

/// The station, or 404.
///
/// # Errors
/// 404 naming the id.
pub fn station<'a>(state: &'a AppState, id: &str) -> Result<&'a StationHandle, ApiError> {
    state
        .supervisor()
        .station(id)
        .ok_or_else(|| ApiError::NotFound {
            what: "station",
            id: id.to_owned(),
        })
}

/// Every station, by id.
#[utoipa::path(
    get, path = "/api/v1/stations", tag = "stations",
    responses((status = 200, description = "The stations", body = Vec<Station>)),
    security(("bearer" = []))
)]
pub async fn list(State(state): State<AppState>, auth: Auth) -> Json<Vec<Station>> {
    let mut viewer = Viewer::new(auth, state.store().clone());
    let mut stations = Vec::new();
    for handle in state.supervisor().stations() {
        let status = viewer.status(&handle.status()).await;
        stations.push(Station::new(handle, status));
    }
    Json(stations)
}

/// One station: its configuration, its newest status and, when simulated, its bay.
#[utoipa::path(
    get, path = "/api/v1/stations/{id}", tag = "stations",
    params(("id" = String, Path, description = "The station id")),
    responses(
        (status = 200, description = "The station", body = Station),
        (status = 404, description = "No such station", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn get(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> Result<Json<Station>, ApiError> {
    let handle = station(&state, &id)?;
    let status = Viewer::new(auth, state.store().clone())
        .status(&handle.status())
        .await;
    Ok(Json(Station::new(handle, status)))
}

/// Emergency stop: speed zero and the robot's own stop at once; the session in progress
/// ends `aborted` where it is (the plug may be in the car). Any valid key may e-stop:
/// it is a safety function.
#[utoipa::path(
    post, path = "/api/v1/stations/{id}/estop", tag = "stations",
    params(("id" = String, Path, description = "The station id")),
    responses(
        (status = 200, description = "Stopped", body = EstopResponse),
        (status = 404, description = "No such station", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The station is shutting down", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn estop(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> Result<Json<EstopResponse>, ApiError> {
    let handle = station(&state, &id)?;
    tracing::warn!(station = %id, key = %auth.0.key_id, role = %auth.0.role, "e-stop");
    let outcome = handle.estop().await?;
    Ok(Json(EstopResponse::new(&id, &outcome)))
}

/// An operator's acknowledgement of an interrupted session: unlocks the station.
#[utoipa::path(
    post, path = "/api/v1/stations/{id}/ack", tag = "stations",
    params(("id" = String, Path, description = "The station id")),
    responses(
        (status = 200, description = "Unlocked", body = AckResponse),
        (status = 403, description = "Operators only", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such station", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn ack(
    State(state): State<AppState>,
    auth: Auth,
    Path(id): Path<String>,
) -> Result<Json<AckResponse>, ApiError> {
    auth.require_operator()?;
    let handle = station(&state, &id)?;
    let unlocked = handle.acknowledge().await?;
    tracing::info!(station = %id, key = %auth.0.key_id, unlocked = ?unlocked, "station acknowledged");
    Ok(Json(AckResponse {
        station_id: id,
        unlocked_session: unlocked.map(|s| s.to_string()),
    }))
}
