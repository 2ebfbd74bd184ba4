//! The API's one error type and its `application/problem+json` form (RFC 9457).
//!
//! Every error a client can see is an [`ApiError`]; [`ApiError::status_code`] is the one
//! place that maps each case (and each [`SupervisorError`] and [`StoreError`] variant)
//! to a status, and [`ApiError::problem_type`] to a stable [`ProblemType`]. Internal
//! failures (the database, a corrupt row) reach the client as a generic 500 problem;
//! their text travels in a response extension to [`problem_middleware`], which logs it
//! once, inside the request's trace span (so with its `x-request-id`).
//!
//! The same middleware turns the bare error responses of the layers and of axum itself
//! (413 from the body limit, 503 from the timeout, 404 for an unknown route, 405, a
//! caught panic) into problems, so a client never sees an error that is not
//! `application/problem+json`.

use std::fmt;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

use crate::calibration::CalibrationError;
use crate::store::StoreError;
use crate::supervisor::{StationId, SupervisorError};

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Where the problem types live: `type` is this followed by the slug (a relative URI,
/// resolved against the station's own address, served by `GET /api/v1/problems/{slug}`,
/// so it resolves on a station that is offline).
pub const PROBLEM_BASE: &str = "/api/v1/problems/";

/// A stable kind of error: the `type` of its problem document. Clients branch on the
/// slug; the title and status of a type never change.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ProblemType {
    /// 400: the body is not JSON (syntax), or ends early.
    MalformedJson,
    /// 422: the body is JSON but does not fit the schema (wrong type, missing or unknown
    /// field, a number out of range).
    InvalidBody,
    /// 400: a query parameter does not parse.
    InvalidQuery,
    /// 422: a value parses but is not acceptable (out of bounds, not finite, too long).
    InvalidValue,
    /// 422: a `scenario` for a station that is not simulated.
    ScenarioNotAllowed,
    /// 422: a calibration CSV cannot be used (the detail names the line).
    CalibrationInput,
    /// 400: any other malformed request (a WebSocket handshake, a header).
    BadRequest,
    /// 401: no key, or a key that is unknown or revoked.
    Unauthorized,
    /// 403: the key's role may not do this.
    Forbidden,
    /// 404: no such resource (or one this key may not see), or no such route.
    NotFound,
    /// 405: the route exists but not with this method.
    MethodNotAllowed,
    /// 409: the station's queue is full.
    QueueFull,
    /// 409: an interrupted session locks the station until an operator acknowledges it.
    StationLocked,
    /// 409: the session is not active (already finished).
    SessionNotActive,
    /// 409: the station's charging network took it out of service.
    StationOutOfService,
    /// 413: the body is larger than the limit.
    PayloadTooLarge,
    /// 415: the body is not `application/json`.
    UnsupportedMediaType,
    /// 503: the station's task has ended (the service is shutting down).
    StationUnavailable,
    /// 503: `/readyz`: the database or a station is not ready.
    NotReady,
    /// 503: the request took longer than the service's request timeout.
    Timeout,
    /// 500: the service failed; the detail says nothing more (it is in the log, under
    /// the response's `x-request-id`).
    Internal,
}

impl ProblemType {
    /// Every type, for the docs and the problem pages.
    pub const ALL: [Self; 21] = [
        Self::MalformedJson,
        Self::InvalidBody,
        Self::InvalidQuery,
        Self::InvalidValue,
        Self::ScenarioNotAllowed,
        Self::CalibrationInput,
        Self::BadRequest,
        Self::Unauthorized,
        Self::Forbidden,
        Self::NotFound,
        Self::MethodNotAllowed,
        Self::QueueFull,
        Self::StationLocked,
        Self::SessionNotActive,
        Self::StationOutOfService,
        Self::PayloadTooLarge,
        Self::UnsupportedMediaType,
        Self::StationUnavailable,
        Self::NotReady,
        Self::Timeout,
        Self::Internal,
    ];

    /// The last segment of the type URI.
    #[must_use]
    pub const fn slug(self) -> &'static str {
        match self {
            Self::MalformedJson => "malformed-json",
            Self::InvalidBody => "invalid-body",
            Self::InvalidQuery => "invalid-query",
            Self::InvalidValue => "invalid-value",
            Self::ScenarioNotAllowed => "scenario-not-allowed",
            Self::CalibrationInput => "calibration-input",
            Self::BadRequest => "bad-request",
            Self::Unauthorized => "unauthorized",
            Self::Forbidden => "forbidden",
            Self::NotFound => "not-found",
            Self::MethodNotAllowed => "method-not-allowed",
            Self::QueueFull => "queue-full",
            Self::StationLocked => "station-locked",
            Self::SessionNotActive => "session-not-active",
            Self::StationOutOfService => "station-out-of-service",
            Self::PayloadTooLarge => "payload-too-large",
            Self::UnsupportedMediaType => "unsupported-media-type",
            Self::StationUnavailable => "station-unavailable",
            Self::NotReady => "not-ready",
            Self::Timeout => "timeout",
            Self::Internal => "internal",
        }
    }

    /// The type by its slug.
    #[must_use]
    pub fn from_slug(slug: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.slug() == slug)
    }

    /// The status every problem of this type has.
    #[must_use]
    pub const fn status(self) -> StatusCode {
        match self {
            Self::MalformedJson | Self::BadRequest => StatusCode::BAD_REQUEST,
            Self::InvalidBody
            | Self::InvalidQuery
            | Self::InvalidValue
            | Self::ScenarioNotAllowed
            | Self::CalibrationInput => StatusCode::UNPROCESSABLE_ENTITY,
            Self::Unauthorized => StatusCode::UNAUTHORIZED,
            Self::Forbidden => StatusCode::FORBIDDEN,
            Self::NotFound => StatusCode::NOT_FOUND,
            Self::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            Self::QueueFull
            | Self::StationLocked
            | Self::SessionNotActive
            | Self::StationOutOfService => StatusCode::CONFLICT,
            Self::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::StationUnavailable | Self::NotReady | Self::Timeout => {
                StatusCode::SERVICE_UNAVAILABLE
            }
            Self::Internal => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// A short, fixed summary (the problem's `title`).
    #[must_use]
    pub const fn title(self) -> &'static str {
        match self {
            Self::MalformedJson => "The body is not valid JSON",
            Self::InvalidBody => "The body does not match the schema",
            Self::InvalidQuery => "A query parameter is invalid",
            Self::InvalidValue => "A value is out of bounds",
            Self::ScenarioNotAllowed => "Scenarios are for simulated stations only",
            Self::CalibrationInput => "The calibration data cannot be used",
            Self::BadRequest => "The request is malformed",
            Self::Unauthorized => "An API key is required",
            Self::Forbidden => "This key may not do that",
            Self::NotFound => "Not found",
            Self::MethodNotAllowed => "Method not allowed",
            Self::QueueFull => "The station's queue is full",
            Self::StationLocked => "The station is locked",
            Self::SessionNotActive => "The session is not active",
            Self::StationOutOfService => "The station is out of service",
            Self::PayloadTooLarge => "The body is too large",
            Self::UnsupportedMediaType => "The body must be application/json",
            Self::StationUnavailable => "The station is shutting down",
            Self::NotReady => "Not ready",
            Self::Timeout => "The request timed out",
            Self::Internal => "Internal error",
        }
    }

    /// What it means and what to do, for the problem pages and the docs.
    #[must_use]
    pub const fn description(self) -> &'static str {
        match self {
            Self::MalformedJson => {
                "The body could not be parsed as JSON. `line` and `column` locate the error."
            }
            Self::InvalidBody => {
                "The body is JSON but a field has the wrong type, is missing, is not known, or \
                 holds a number JSON cannot represent as a finite double. `field` is its path \
                 (e.g. `socket_pose.position_m[2]`); `line` and `column` locate it."
            }
            Self::InvalidQuery => "A query parameter does not parse. `field` names it.",
            Self::InvalidValue => {
                "A value has the right type but is not acceptable (a bound, a length, a \
                 non-finite number, two alternatives given together). `field` names it."
            }
            Self::ScenarioNotAllowed => {
                "A session for a real station carried a `scenario`: the scenario describes \
                 the simulated car and only simulated stations accept one."
            }
            Self::CalibrationInput => {
                "A Table I or recording CSV cannot be used. `field` names the input, `line` the \
                 1-based line when one line is to blame; the detail says what is wrong."
            }
            Self::BadRequest => "The request is malformed in a way no other type describes.",
            Self::Unauthorized => {
                "Send `Authorization: Bearer KEY` (WebSocket from a browser: the \
                 `Sec-WebSocket-Protocol` header `teslacharge.v1, bearer.KEY`). The key is \
                 missing, malformed, unknown or revoked."
            }
            Self::Forbidden => "The key is valid but its role may not do this (operators only).",
            Self::NotFound => {
                "No such resource, or a session that belongs to another app (indistinguishable \
                 on purpose), or no such route."
            }
            Self::MethodNotAllowed => "The route exists but not with this method; see `Allow`.",
            Self::QueueFull => {
                "The station already has as many sessions waiting as its queue holds. Nothing \
                 was stored; try again later."
            }
            Self::StationLocked => {
                "A session was interrupted on this station (the plug may still be in a car). \
                 Nothing moves until an operator acknowledges it: \
                 `POST /api/v1/stations/{id}/ack`. `session_id` names the session."
            }
            Self::SessionNotActive => "The session has already ended; there is nothing to stop.",
            Self::StationOutOfService => {
                "The station's charging network (its OCPP central system) made it inoperative \
                 (ChangeAvailability). Nothing was stored; the network puts it back in service."
            }
            Self::PayloadTooLarge => "The body exceeds the service's limit (see `detail`).",
            Self::UnsupportedMediaType => "Send the body with `Content-Type: application/json`.",
            Self::StationUnavailable => "The station's task has ended: the service is stopping.",
            Self::NotReady => {
                "`/readyz`: the database does not answer or a station is not healthy; \
                 `station_id` and the detail name it."
            }
            Self::Timeout => "The request took longer than the service's request timeout.",
            Self::Internal => {
                "The service failed. The cause is logged under the response's `x-request-id`."
            }
        }
    }

    /// The `type` member.
    #[must_use]
    pub fn uri(self) -> String {
        format!("{PROBLEM_BASE}{}", self.slug())
    }
}

/// An RFC 9457 problem document, with this API's extension members.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct Problem {
    /// The problem type: `/api/v1/problems/{slug}` (module docs of the API list them).
    #[serde(rename = "type")]
    #[schema(example = "/api/v1/problems/queue-full")]
    pub type_uri: String,
    /// A short, fixed summary of the type.
    pub title: String,
    /// The HTTP status, repeated.
    pub status: u16,
    /// What happened, for people.
    pub detail: String,
    /// The field, query parameter or input the problem is about (`socket_pose.rpy_rad[0]`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// The 1-based line of a JSON body or CSV input.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<u64>,
    /// The 1-based column of a JSON body.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub column: Option<u64>,
    /// The station concerned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub station_id: Option<String>,
    /// The session concerned (the one that locks a station).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub session_id: Option<String>,
}

impl Problem {
    /// A problem of type `t` with a detail and no extension member.
    #[must_use]
    pub fn new(t: ProblemType, detail: impl Into<String>) -> Self {
        Self {
            type_uri: t.uri(),
            title: t.title().to_owned(),
            status: t.status().as_u16(),
            detail: detail.into(),
            field: None,
            line: None,
            column: None,
            station_id: None,
            session_id: None,
        }
    }

    /// With the `field` member.
    #[must_use]
    pub fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    /// The response: status, `application/problem+json`, body.
    #[must_use]
    pub fn into_response_with_status(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        // Serialising a struct of strings and integers cannot fail; if it ever did, an
        // empty problem body still carries the status and the media type.
        let body = serde_json::to_vec(&self).unwrap_or_default();
        let mut response = (status, body).into_response();
        response
            .headers_mut()
            .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
        response
    }
}

/// Everything the API refuses or fails with.
#[derive(Debug)]
pub enum ApiError {
    /// The body is not JSON.
    MalformedJson {
        /// Where in the document, when the parser was inside a field (a number out of
        /// range: `socket_pose.position_m[0]`).
        field: Option<String>,
        /// The parser's message.
        message: String,
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: u64,
    },
    /// The body does not fit the schema.
    InvalidBody {
        /// The path of the field (`socket_pose.position_m[0]`; `.` for the whole body).
        field: String,
        /// The parser's message.
        message: String,
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: u64,
    },
    /// The body is not `application/json`.
    UnsupportedMediaType,
    /// The body is larger than the limit.
    PayloadTooLarge,
    /// The body could not be read (the client went away, a broken chunk).
    BadBody(String),
    /// A query parameter does not parse.
    InvalidQuery {
        /// The parameter.
        field: String,
        /// Why.
        message: String,
    },
    /// A value is not acceptable.
    InvalidValue {
        /// Its path.
        field: String,
        /// Why.
        message: String,
    },
    /// A scenario for a real station.
    ScenarioNotAllowed {
        /// The station.
        station: String,
    },
    /// A calibration input that cannot be used.
    Calibration {
        /// Which input (`table1_csv`, `recordings[1].csv`).
        field: String,
        /// What the calibration said (boxed: it is the largest case by far).
        error: Box<CalibrationError>,
    },
    /// Any other malformed request.
    BadRequest(String),
    /// No key, or a bad one.
    Unauthorized {
        /// Whether a key was presented (and refused) rather than missing.
        presented: bool,
    },
    /// The role may not do this.
    Forbidden(&'static str),
    /// No such thing (or one this key may not see).
    NotFound {
        /// What was looked for (`session`, `station`).
        what: &'static str,
        /// The id as given.
        id: String,
    },
    /// The station is locked by a session the caller may not see (another app's): the
    /// same 409 as [`SupervisorError::Locked`], without the session's id.
    LockedByAnother(StationId),
    /// The supervisor refused.
    Supervisor(SupervisorError),
    /// The store refused or failed.
    Store(StoreError),
    /// Not ready (`/readyz`).
    NotReady {
        /// The station that is not healthy, if it is a station.
        station: Option<String>,
        /// Why.
        detail: String,
    },
    /// A failure of the service's own (not the client's): hidden from the client.
    Internal(String),
}

impl From<SupervisorError> for ApiError {
    fn from(e: SupervisorError) -> Self {
        Self::Supervisor(e)
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        Self::Store(e)
    }
}

/// The text of an internal error, carried from the conversion to the middleware that
/// logs it (and never into the body).
#[derive(Debug, Clone)]
pub struct InternalError(pub Arc<str>);

impl fmt::Display for InternalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

fn store_problem_type(e: &StoreError) -> ProblemType {
    match e {
        StoreError::SessionNotFound(_)
        | StoreError::StationNotFound(_)
        | StoreError::KeyNotFound(_)
        | StoreError::ParameterSetNotFound(_) => ProblemType::NotFound,
        StoreError::TransitionRefused { .. } => ProblemType::SessionNotActive,
        StoreError::Invalid { .. } => ProblemType::InvalidValue,
        StoreError::Database(_)
        | StoreError::Migrate(_)
        | StoreError::OutcomeRequired(_)
        | StoreError::Corrupt { .. }
        | StoreError::Json(_)
        | StoreError::Random(_) => ProblemType::Internal,
    }
}

impl ApiError {
    /// The problem type: the one mapping from every case to what a client sees.
    #[must_use]
    pub fn problem_type(&self) -> ProblemType {
        match self {
            Self::MalformedJson { .. } => ProblemType::MalformedJson,
            Self::InvalidBody { .. } => ProblemType::InvalidBody,
            Self::UnsupportedMediaType => ProblemType::UnsupportedMediaType,
            Self::PayloadTooLarge => ProblemType::PayloadTooLarge,
            Self::BadBody(_) | Self::BadRequest(_) => ProblemType::BadRequest,
            Self::InvalidQuery { .. } => ProblemType::InvalidQuery,
            Self::InvalidValue { .. } => ProblemType::InvalidValue,
            Self::ScenarioNotAllowed { .. } => ProblemType::ScenarioNotAllowed,
            Self::Calibration { .. } => ProblemType::CalibrationInput,
            Self::Unauthorized { .. } => ProblemType::Unauthorized,
            Self::Forbidden(_) => ProblemType::Forbidden,
            Self::NotFound { .. } => ProblemType::NotFound,
            Self::LockedByAnother(_) => ProblemType::StationLocked,
            Self::Supervisor(e) => match e {
                SupervisorError::QueueFull { .. } => ProblemType::QueueFull,
                SupervisorError::Locked { .. } => ProblemType::StationLocked,
                SupervisorError::NotActive(_) => ProblemType::SessionNotActive,
                SupervisorError::OutOfService(_) => ProblemType::StationOutOfService,
                SupervisorError::Gone(_) => ProblemType::StationUnavailable,
                SupervisorError::Store(e) => store_problem_type(e),
            },
            Self::Store(e) => store_problem_type(e),
            Self::NotReady { .. } => ProblemType::NotReady,
            Self::Internal(_) => ProblemType::Internal,
        }
    }

    /// The HTTP status.
    #[must_use]
    pub fn status_code(&self) -> StatusCode {
        self.problem_type().status()
    }

    /// The problem document a client sees (internal errors: a generic one).
    #[must_use]
    pub fn problem(&self) -> Problem {
        let t = self.problem_type();
        if t == ProblemType::Internal {
            return Problem::new(
                t,
                "The service failed to handle the request; the cause is logged under this \
                 response's x-request-id.",
            );
        }
        match self {
            Self::MalformedJson {
                field,
                message,
                line,
                column,
            } => Problem {
                field: field.clone(),
                line: Some(*line),
                column: Some(*column),
                ..Problem::new(
                    t,
                    match field {
                        Some(field) => format!("{field}: {message} (line {line}, column {column})"),
                        None => format!("line {line}, column {column}: {message}"),
                    },
                )
            },
            Self::InvalidBody {
                field,
                message,
                line,
                column,
            } => Problem {
                line: Some(*line),
                column: Some(*column),
                ..Problem::new(t, format!("{field}: {message}")).field(field.clone())
            },
            Self::UnsupportedMediaType => {
                Problem::new(t, "Expected a body with Content-Type: application/json.")
            }
            Self::PayloadTooLarge => Problem::new(t, "The body exceeds the service's limit."),
            Self::BadBody(message) => {
                Problem::new(t, format!("The body could not be read: {message}"))
            }
            Self::BadRequest(message) => Problem::new(t, message.clone()),
            Self::InvalidQuery { field, message } | Self::InvalidValue { field, message } => {
                Problem::new(t, format!("{field}: {message}")).field(field.clone())
            }
            Self::ScenarioNotAllowed { station } => Problem {
                station_id: Some(station.clone()),
                ..Problem::new(
                    t,
                    format!(
                        "Station {station:?} is not simulated: a session for it cannot carry a \
                         scenario."
                    ),
                )
                .field("scenario")
            },
            Self::Calibration { field, error } => Problem {
                line: error.line(),
                ..Problem::new(t, error.to_string()).field(field.clone())
            },
            Self::Unauthorized { presented: false } => {
                Problem::new(t, "No API key: send Authorization: Bearer KEY.")
            }
            Self::Unauthorized { presented: true } => {
                Problem::new(t, "The API key is malformed, unknown or revoked.")
            }
            Self::Forbidden(what) => Problem::new(t, format!("Only {what}.")),
            Self::NotFound { what, id } => Problem::new(t, format!("No {what} {id:?}.")),
            Self::LockedByAnother(station) => Problem {
                station_id: Some(station.to_string()),
                ..Problem::new(
                    t,
                    format!(
                        "station {station} is locked by an interrupted session until an \
                         operator acknowledges it"
                    ),
                )
            },
            Self::Supervisor(SupervisorError::Locked { station, session }) => Problem {
                station_id: Some(station.to_string()),
                session_id: Some(session.to_string()),
                ..Problem::new(t, self.to_string())
            },
            Self::Supervisor(
                SupervisorError::QueueFull { station, .. }
                | SupervisorError::Gone(station)
                | SupervisorError::OutOfService(station),
            ) => Problem {
                station_id: Some(station.to_string()),
                ..Problem::new(t, self.to_string())
            },
            Self::Supervisor(SupervisorError::NotActive(session)) => Problem {
                session_id: Some(session.to_string()),
                ..Problem::new(t, self.to_string())
            },
            Self::Store(StoreError::Invalid { what, detail })
            | Self::Supervisor(SupervisorError::Store(StoreError::Invalid { what, detail })) => {
                Problem::new(t, format!("{what}: {detail}")).field(*what)
            }
            Self::NotReady { station, detail } => Problem {
                station_id: station.clone(),
                ..Problem::new(t, detail.clone())
            },
            Self::Supervisor(_) | Self::Store(_) | Self::Internal(_) => {
                Problem::new(t, self.to_string())
            }
        }
    }
}

impl fmt::Display for ApiError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Supervisor(e) => e.fmt(f),
            Self::Store(e) => e.fmt(f),
            Self::Internal(message) => f.write_str(message),
            Self::Calibration { error, .. } => error.fmt(f),
            other => f.write_str(&other.problem().detail),
        }
    }
}

impl std::error::Error for ApiError {}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let problem = self.problem();
        let mut response = problem.into_response_with_status();
        match &self {
            Self::Unauthorized { presented } => {
                let challenge = if *presented {
                    r#"Bearer realm="teslacharge", error="invalid_token""#
                } else {
                    r#"Bearer realm="teslacharge""#
                };
                response.headers_mut().insert(
                    header::WWW_AUTHENTICATE,
                    HeaderValue::from_static(challenge),
                );
            }
            _ if self.problem_type() == ProblemType::Internal => {
                // Logged by `problem_middleware`, in the request's span.
                response
                    .extensions_mut()
                    .insert(InternalError(self.to_string().into()));
            }
            _ => {}
        }
        response
    }
}

/// The problem type a bare error status from a layer or axum stands for.
fn type_for_bare_status(status: StatusCode) -> ProblemType {
    match status {
        StatusCode::NOT_FOUND => ProblemType::NotFound,
        StatusCode::METHOD_NOT_ALLOWED => ProblemType::MethodNotAllowed,
        StatusCode::PAYLOAD_TOO_LARGE => ProblemType::PayloadTooLarge,
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ProblemType::UnsupportedMediaType,
        StatusCode::UNAUTHORIZED => ProblemType::Unauthorized,
        StatusCode::FORBIDDEN => ProblemType::Forbidden,
        // The timeout layer answers 503 (module docs of the API).
        StatusCode::SERVICE_UNAVAILABLE | StatusCode::REQUEST_TIMEOUT => ProblemType::Timeout,
        s if s.is_client_error() => ProblemType::BadRequest,
        _ => ProblemType::Internal,
    }
}

fn is_problem(response: &Response) -> bool {
    response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(PROBLEM_JSON.as_bytes()))
}

/// Logs internal errors once, and turns every bare error response (from a layer or from
/// axum's routing) into a problem document.
pub async fn problem_middleware(request: Request, next: Next) -> Response {
    let method = request.method().clone();
    let path = request.uri().path().to_owned();
    let response = next.run(request).await;
    let status = response.status();
    if let Some(internal) = response.extensions().get::<InternalError>() {
        tracing::error!(%method, path, status = status.as_u16(), error = %internal, "request failed");
    } else if status.is_server_error() && !is_problem(&response) {
        tracing::error!(%method, path, status = status.as_u16(), "request failed");
    }
    if !(status.is_client_error() || status.is_server_error()) || is_problem(&response) {
        return response;
    }
    let t = type_for_bare_status(status);
    let detail = match t {
        ProblemType::NotFound => format!("No route {path}."),
        ProblemType::MethodNotAllowed => format!("{path} does not take {method}."),
        ProblemType::PayloadTooLarge => "The body exceeds the service's limit.".to_owned(),
        ProblemType::Timeout => "The request took longer than the service allows.".to_owned(),
        ProblemType::Internal => {
            "The service failed to handle the request; the cause is logged under this \
             response's x-request-id."
                .to_owned()
        }
        other => other.title().to_owned(),
    };
    let (mut parts, _) = response.into_parts();
    let mut problem = Problem::new(t, detail);
    // Keep the layer's own status (a 408 stays a 408) but the type's fields.
    problem.status = status.as_u16();
    let body = serde_json::to_vec(&problem).unwrap_or_default();
    parts
        .headers
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    parts.headers.remove(header::CONTENT_LENGTH);
    parts.headers.remove(header::CONTENT_ENCODING);
    Response::from_parts(parts, Body::from(body))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_are_unique_and_round_trip() {
        let mut seen = std::collections::HashSet::new();
        for t in ProblemType::ALL {
            assert!(seen.insert(t.slug()), "duplicate slug {}", t.slug());
            assert_eq!(ProblemType::from_slug(t.slug()), Some(t));
            assert!(t.uri().starts_with(PROBLEM_BASE));
        }
    }

    /// The layers' bare errors become problems: a timeout (the router's own
    /// `TimeoutLayer` answers 503), a panic, an unknown route, a wrong method.
    #[tokio::test]
    async fn bare_layer_errors_become_problems() {
        use axum::routing::get;
        use tower::ServiceExt as _;
        async fn slow() -> &'static str {
            tokio::time::sleep(std::time::Duration::from_secs(5)).await;
            "late"
        }
        async fn boom() -> &'static str {
            panic!("a handler bug")
        }
        let app = axum::Router::new()
            .route("/slow", get(slow))
            .route("/boom", get(boom))
            .layer(tower_http::catch_panic::CatchPanicLayer::new())
            .layer(tower_http::timeout::TimeoutLayer::with_status_code(
                StatusCode::SERVICE_UNAVAILABLE,
                std::time::Duration::from_millis(10),
            ))
            .layer(axum::middleware::from_fn(problem_middleware));
        for (method, path, status, slug) in [
            ("GET", "/slow", 503, "timeout"),
            ("GET", "/boom", 500, "internal"),
            ("GET", "/nothing", 404, "not-found"),
            ("POST", "/slow", 405, "method-not-allowed"),
        ] {
            let request = axum::http::Request::builder()
                .method(method)
                .uri(path)
                .body(Body::empty())
                .unwrap();
            let response = app.clone().oneshot(request).await.unwrap();
            assert_eq!(response.status().as_u16(), status, "{path}");
            assert_eq!(response.headers()[header::CONTENT_TYPE], PROBLEM_JSON);
            let body = axum::body::to_bytes(response.into_body(), 1 << 16)
                .await
                .unwrap();
            let p: serde_json::Value = serde_json::from_slice(&body).unwrap();
            assert_eq!(p["type"], format!("{PROBLEM_BASE}{slug}"), "{path}: {p}");
            assert!(!p["detail"].as_str().unwrap().contains("a handler bug"));
        }
    }

    #[test]
    fn internal_errors_are_hidden() {
        let e = ApiError::Store(StoreError::Corrupt {
            what: "sessions.state",
            detail: "secret".into(),
        });
        let p = e.problem();
        assert_eq!(p.status, 500);
        assert!(!p.detail.contains("secret"));
    }

    #[test]
    fn locked_names_the_session() {
        use crate::supervisor::StationId;
        let station = StationId::parse("sim-1").unwrap();
        let session = crate::store::SessionId::parse("00112233445566778899aabbccddeeff").unwrap();
        let p = ApiError::from(SupervisorError::Locked { station, session }).problem();
        assert_eq!(p.status, 409);
        assert_eq!(p.type_uri, "/api/v1/problems/station-locked");
        assert_eq!(
            p.session_id.as_deref(),
            Some("00112233445566778899aabbccddeeff")
        );
    }
}
