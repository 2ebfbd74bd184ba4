//! Outside the REST resources: probes, metrics, the OpenAPI document and its docs page,
//! the problem type pages. (`/` is the dashboard: [`super::dashboard`].)

use std::fmt::Write as _;
use std::sync::OnceLock;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderValue, header};
use axum::response::{Html, IntoResponse, Response};
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::counter::ConstCounter;
use utoipa::OpenApi;

use super::AppState;
use super::dto::{Health, Ready};
use super::error::{ApiError, Problem, ProblemType};
use super::openapi::ApiDoc;
use crate::store::{SessionState, TelemetryCounters};

/// The process is up (always 200).
#[utoipa::path(
    get, path = "/healthz", tag = "operations",
    responses((status = 200, description = "Up", body = Health))
)]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".to_owned(),
    })
}

/// Ready: the database answers and every station is healthy (drivers connected, robot
/// able to move, FT streaming fresh). Otherwise 503 `not-ready` naming the station.
#[utoipa::path(
    get, path = "/readyz", tag = "operations",
    responses(
        (status = 200, description = "Ready", body = Ready),
        (status = 503, description = "Not ready: the database or a station", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn readyz(State(state): State<AppState>) -> Result<Json<Ready>, ApiError> {
    if let Err(error) = state.store().ping().await {
        tracing::warn!(%error, "readyz: the database does not answer");
        return Err(ApiError::NotReady {
            station: None,
            detail: "The database does not answer.".to_owned(),
        });
    }
    let mut stations = Vec::new();
    for handle in state.supervisor().stations() {
        let status = handle.status();
        if !status.healthy {
            let why = status.problem.unwrap_or_else(|| "not healthy".to_owned());
            return Err(ApiError::NotReady {
                station: Some(handle.id().to_string()),
                detail: format!("Station {} is not healthy: {why}.", handle.id()),
            });
        }
        stations.push(handle.id().to_string());
    }
    Ok(Json(Ready {
        status: "ready".to_owned(),
        stations,
    }))
}

/// The telemetry writer's counters, read at each scrape.
#[derive(Debug)]
pub struct TelemetryCollector(pub TelemetryCounters);

impl Collector for TelemetryCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let stats = self.0.snapshot();
        for (name, help, value) in [
            (
                "teslacharge_telemetry_samples_written",
                "Telemetry samples committed to the database",
                stats.written,
            ),
            (
                "teslacharge_telemetry_samples_dropped",
                "Telemetry samples dropped because the writer's channel was full",
                stats.dropped,
            ),
            (
                "teslacharge_telemetry_samples_failed",
                "Telemetry samples lost because their batch failed to commit",
                stats.failed,
            ),
        ] {
            let metric = ConstCounter::new(value);
            let metric_encoder =
                encoder.encode_descriptor(name, help, None, metric.metric_type())?;
            metric.encode(metric_encoder)?;
        }
        Ok(())
    }
}

/// Prometheus metrics (OpenMetrics text): control-cycle duration, missed cycles,
/// telemetry samples written and dropped, WebSocket clients, sessions by state.
#[utoipa::path(
    get, path = "/metrics", tag = "operations",
    responses((status = 200, description = "OpenMetrics text", body = String, content_type = "application/openmetrics-text"))
)]
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let counts = state.store().count_sessions_by_state().await?;
    for s in SessionState::ALL {
        let n = counts
            .iter()
            .find(|(state, _)| *state == s)
            .map_or(0, |(_, n)| *n);
        state.set_sessions_in_state(s, n);
    }
    let text = state.encode_metrics()?;
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/openmetrics-text; version=1.0.0; charset=utf-8"),
        )],
        text,
    )
        .into_response())
}

/// The OpenAPI document, generated once.
#[must_use]
pub fn openapi_document() -> &'static serde_json::Value {
    static DOC: OnceLock<serde_json::Value> = OnceLock::new();
    DOC.get_or_init(|| serde_json::to_value(ApiDoc::openapi()).unwrap_or_default())
}

/// This document (OpenAPI 3.1).
#[utoipa::path(
    get, path = "/api/v1/openapi.json", tag = "operations",
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object))
)]
pub async fn openapi_json() -> Json<&'static serde_json::Value> {
    Json(openapi_document())
}

/// A self-contained page (no CDN: a station may be offline) that renders the
/// operation list from `openapi.json`.
pub async fn docs() -> Html<&'static str> {
    Html(include_str!("docs.html"))
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// What a problem type means (the `type` URIs resolve here).
pub async fn problem_page(Path(slug): Path<String>) -> Result<Html<String>, ApiError> {
    let t = ProblemType::from_slug(&slug).ok_or_else(|| ApiError::NotFound {
        what: "problem type",
        id: slug.clone(),
    })?;
    let mut page = String::new();
    let _ = write!(
        page,
        "<!doctype html><meta charset=utf-8><title>{title}</title>\
         <h1>{title}</h1><p>HTTP {status}. <code>type</code>: <code>{uri}</code></p><p>{desc}</p>\
         <p><a href=\"/api/v1/docs\">API documentation</a></p>",
        title = escape(t.title()),
        status = t.status().as_u16(),
        uri = escape(&t.uri()),
        desc = escape(t.description()),
    );
    Ok(Html(page))
}

/// Anything else: a 404 problem.
pub async fn fallback(uri: axum::http::Uri) -> ApiError {
    ApiError::NotFound {
        what: "route",
        id: uri.path().to_owned(),
    }
}
