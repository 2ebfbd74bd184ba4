//! The OpenAPI 3.1 document, generated from the handlers' `#[utoipa::path]` attributes
//! and the DTOs' `ToSchema` derives. Two modifiers add what attributes cannot say once
//! for all: the bearer security scheme with the authentication rules, the list of
//! problem types (from [`ProblemType::ALL`], so it cannot drift), the 401/500 problem
//! responses every authenticated operation can give, and the 400/413/415/422 of every
//! operation that takes a JSON body.

use std::fmt::Write as _;

use utoipa::openapi::path::Operation;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
use utoipa::{Modify, OpenApi};

use super::error::{PROBLEM_JSON, ProblemType};
use super::{dto, live, ops, params, sessions, stations};

/// The API's OpenAPI document.
#[derive(Debug, OpenApi)]
#[openapi(
    info(title = "TeslaCharge station API"),
    paths(
        sessions::create,
        sessions::list,
        sessions::get,
        sessions::stop,
        sessions::telemetry,
        sessions::charging,
        stations::list,
        stations::get,
        stations::estop,
        stations::ack,
        live::live,
        params::get,
        params::put,
        params::calibrate,
        ops::openapi_json,
        ops::healthz,
        ops::readyz,
        ops::metrics,
    ),
    components(schemas(
        super::error::Problem,
        dto::ScenarioOut,
        dto::CarOut,
        crate::store::TelemetryJson,
        crate::store::TelemetrySample,
        sessions::TelemetryFormat,
    )),
    modifiers(&Conventions),
    tags(
        (name = "sessions", description = "Charge sessions: request, follow, stop, fetch the record"),
        (name = "stations", description = "Stations: status, live stream, e-stop, acknowledgement"),
        (name = "controller", description = "Controller parameter sets and calibration (operators)"),
        (name = "operations", description = "Probes, metrics and this document (no key needed)"),
    )
)]
pub struct ApiDoc;

const INTRO: &str = "\
The station service of TeslaCharge: a UR10 with a Robotiq FT-150 plugs a Type 2 charger \
into a parked car. Parking apps request and follow charge sessions; operators also manage \
the controller's parameters.

JSON is SI with unit-suffixed names (`position_m`, `rpy_rad`, `force_n`); a simulated \
`scenario` is given in degrees and millimetres, as its names say. Times are RFC 3339 \
strings and Unix milliseconds (`created_at`, `created_at_ms`). A pose's `rpy_rad` is roll, \
pitch, yaw about the base's fixed x, y, z axes: R = Rz(yaw)·Ry(pitch)·Rx(roll).

## Authentication

`Authorization: Bearer KEY` (keys from `teslacharge keys create`). Roles: `operator` \
(everything) and `app` (create sessions; read, stop and fetch the telemetry of its own; \
read stations and their live stream). Another app's session answers 404 like an id that \
does not exist. Any valid key may e-stop a station (a safety function); acknowledging a \
station, the controller parameters and calibrations are for operators. The probes, \
`/metrics` and this document need no key.

WebSocket (`/api/v1/stations/{id}/live`): the `Authorization` header, or from a browser \
(which cannot set headers on a WebSocket; a key in the URL would end up in logs) the \
subprotocols `teslacharge.v1` and `bearer.KEY`: \
`new WebSocket(url, [\"teslacharge.v1\", \"bearer.\" + key])`. The server answers with \
`teslacharge.v1`. The first message is `{\"type\":\"state\",\"snapshot\":true,\
\"station\":{…},\"session\":{…}|null}`; then `sample` and `state` messages, `station` on \
status changes (at most 1/s) and `{\"type\":\"lagged\",\"missed\":N}` when the client fell \
behind. `?hz=N` (1–500) thins the samples.

## Errors

Every error is `application/problem+json` (RFC 9457) with a stable `type`, a relative URI \
`/api/v1/problems/{slug}` that the station serves; validation problems name the `field` \
(and `line`/`column` for a JSON body, `line` for a CSV). The types:
";

/// The security scheme, the description with the problem types, and the common problem
/// responses.
#[derive(Debug)]
struct Conventions;

fn problem_response(description: &str) -> RefOr<utoipa::openapi::Response> {
    RefOr::T(
        ResponseBuilder::new()
            .description(description)
            .content(
                PROBLEM_JSON,
                ContentBuilder::new()
                    .schema(Some(Ref::from_schema_name("Problem")))
                    .build(),
            )
            .build(),
    )
}

fn add_common_responses(op: &mut Operation) {
    let authenticated = op.security.as_ref().is_some_and(|s| !s.is_empty());
    let takes_a_body = op.request_body.is_some();
    let responses = &mut op.responses.responses;
    if takes_a_body {
        // What the JSON extractor and the body limit answer, before the handler runs.
        for (status, description) in [
            (
                "400",
                "`malformed-json`: the body is not JSON (`line`, `column`)",
            ),
            (
                "413",
                "`payload-too-large`: the body exceeds the configured limit",
            ),
            (
                "415",
                "`unsupported-media-type`: the body is not `application/json`",
            ),
            (
                "422",
                "`invalid-body`: JSON of the wrong shape (`field`, `line`, `column`), or \
                 `invalid-value`: a value out of bounds (`field`)",
            ),
        ] {
            responses
                .entry(status.to_owned())
                .or_insert_with(|| problem_response(description));
        }
    }
    if authenticated {
        responses
            .entry("401".to_owned())
            .or_insert_with(|| problem_response("`unauthorized`: no key, or a refused one"));
    }
    responses
        .entry("500".to_owned())
        .or_insert_with(|| problem_response("`internal`: logged under the x-request-id"));
}

impl Modify for Conventions {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let mut description = INTRO.to_owned();
        for t in ProblemType::ALL {
            let _ = writeln!(
                description,
                "- `{}` ({}): {}",
                t.slug(),
                t.status().as_u16(),
                t.description()
            );
        }
        openapi.info.description = Some(description);
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("An API key: tck_ followed by 64 hex digits"))
                    .build(),
            ),
        );
        for item in openapi.paths.paths.values_mut() {
            for op in [
                &mut item.get,
                &mut item.put,
                &mut item.post,
                &mut item.delete,
                &mut item.patch,
            ]
            .into_iter()
            .flatten()
            {
                add_common_responses(op);
            }
        }
    }
}
