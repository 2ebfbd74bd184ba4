//! `/api/v1/controller/params` and `/api/v1/calibrations` (operators only).
//!
//! A parameter set is a whole `ControllerConfig`. `PUT` selects a stored set or stores
//! an edited one (provenance `operator`) and makes it active; a calibration derives the
//! impedance parameters from a Table I or recordings, exactly as `teslacharge calibrate`
//! does, and stores the active configuration (the paper's when none is active) with
//! those parameters in place (provenance `calibration`), active only when asked. The
//! supervisor reads the active set when a session starts: a change never reaches a
//! phase under way.

use axum::Json as AxumJson;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use super::AppState;
use super::auth::Auth;
use super::dto::{
    CalibrationResult, ControllerParams, CreateCalibration, PaperDefault, ParameterSetDto,
    ParamsReportDto, PutControllerParams, SettleRuleDto, StatisticDto,
};
use super::error::{ApiError, Problem};
use super::extract::Json;
use crate::calibration::{self, DesignOptions, SourceText, Statistic};
use crate::control::{ControllerConfig, Mode, SettleRule};
use crate::store::{ParameterSetId, Provenance};

/// The longest parameter set name (characters), as the store keeps it.
pub const MAX_NAME_CHARS: usize = 100;

fn name(field: &str, s: &str) -> Result<(), ApiError> {
    if !super::bounds::text_ok(s, MAX_NAME_CHARS) {
        return Err(ApiError::InvalidValue {
            field: field.to_owned(),
            message: format!(
                "must be 1 to {MAX_NAME_CHARS} characters, not blank, without control characters"
            ),
        });
    }
    Ok(())
}

async fn params_json(state: &AppState) -> Result<ControllerParams, ApiError> {
    let sets = state.store().list_parameter_sets().await?;
    let paper = ControllerConfig::paper(Mode::Paper);
    Ok(ControllerParams {
        active_id: sets.iter().find(|s| s.active).map(|s| s.id.0),
        sets: sets.iter().map(ParameterSetDto::from_set).collect(),
        paper_default: PaperDefault {
            config: serde_json::to_value(paper)
                .map_err(|e| ApiError::Internal(format!("paper config to JSON: {e}")))?,
            params: ParamsReportDto::paper(),
        },
    })
}

/// The parameter sets with their provenance, which one is active, and the paper's
/// defaults.
#[utoipa::path(
    get, path = "/api/v1/controller/params", tag = "controller",
    responses(
        (status = 200, description = "The parameter sets", body = ControllerParams),
        (status = 403, description = "Operators only", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn get(
    State(state): State<AppState>,
    auth: Auth,
) -> Result<AxumJson<ControllerParams>, ApiError> {
    auth.require_operator()?;
    Ok(AxumJson(params_json(&state).await?))
}

/// Select a stored set (`{"id": N}`) or store an edited one (`{"name", "config"}`,
/// provenance `operator`) and make it active. The next session uses it; a session under
/// way keeps the set it started with.
#[utoipa::path(
    put, path = "/api/v1/controller/params", tag = "controller",
    request_body = PutControllerParams,
    responses(
        (status = 200, description = "The parameter sets, the new one active", body = ControllerParams),
        (status = 403, description = "Operators only", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No parameter set with this id", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "The body is not `application/json`", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "A value out of range (the `field` names it), or not exactly one of `id` and `name`+`config`", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn put(
    State(state): State<AppState>,
    auth: Auth,
    Json(body): Json<PutControllerParams>,
) -> Result<AxumJson<ControllerParams>, ApiError> {
    auth.require_operator()?;
    let id = match body {
        PutControllerParams {
            id: Some(id),
            name: None,
            config: None,
        } => ParameterSetId(id),
        PutControllerParams {
            id: None,
            name: Some(set_name),
            config: Some(config),
        } => {
            name("name", &set_name)?;
            state
                .store()
                .insert_parameter_set(&set_name, Provenance::Operator, &config)
                .await?
                .id
        }
        PutControllerParams {
            id: None,
            name: Some(_),
            config: None,
        } => {
            return Err(ApiError::InvalidValue {
                field: "config".to_owned(),
                message: "a new set needs its config".to_owned(),
            });
        }
        PutControllerParams {
            id: None,
            name: None,
            config: Some(_),
        } => {
            return Err(ApiError::InvalidValue {
                field: "name".to_owned(),
                message: "a new set needs a name".to_owned(),
            });
        }
        _ => {
            return Err(ApiError::InvalidValue {
                field: "id".to_owned(),
                message: "give either id (select a set) or name and config (a new set)".to_owned(),
            });
        }
    };
    state.store().activate_parameter_set(id).await?;
    tracing::info!(set = %id, key = %auth.0.key_id, "parameter set activated");
    Ok(AxumJson(params_json(&state).await?))
}

/// The design options of a `POST /calibrations` body, the paper's where a field is left
/// out. Public for the `api_bodies` fuzz target, which runs the handler's checks.
///
/// # Errors
/// [`ApiError::InvalidValue`] naming the body's field (`depth_mm`, not `depth_m`).
pub fn design_options(body: &CreateCalibration) -> Result<DesignOptions, ApiError> {
    let paper = DesignOptions::paper();
    let depth_mm = body.depth_mm.unwrap_or(paper.depth_m.get() * 1000.0);
    DesignOptions::new(
        body.settle_time_s.unwrap_or(paper.settle_time_s.get()),
        body.zeta.unwrap_or(paper.zeta.get()),
        depth_mm / 1000.0,
        match body.settle_rule.unwrap_or_default() {
            SettleRuleDto::Paper => SettleRule::Paper,
            SettleRuleDto::Exact => SettleRule::Exact,
        },
        match body.statistic.unwrap_or_default() {
            StatisticDto::Mean => Statistic::Mean,
            StatisticDto::Max => Statistic::Max,
        },
    )
    .map_err(|e| {
        // DesignOptions names its option in SI (`depth_m`); the body says `depth_mm`.
        let field = match e.kind() {
            calibration::ErrorKind::Option {
                option: "depth_m", ..
            } => "depth_mm",
            calibration::ErrorKind::Option { option, .. } => option,
            _ => "options",
        };
        ApiError::InvalidValue {
            field: field.to_owned(),
            message: e.to_string(),
        }
    })
}

/// What a calibration produced, before it is stored.
struct Derived {
    calibration: calibration::Calibration,
    recordings: Option<serde_json::Value>,
}

fn derive(body: &CreateCalibration, options: &DesignOptions) -> Result<Derived, ApiError> {
    match (&body.table1_csv, &body.recordings) {
        (Some(csv), None) => {
            let (_table, calibration) = calibration::calibrate_table1(csv, "table1_csv", options)
                .map_err(|error| ApiError::Calibration {
                field: "table1_csv".to_owned(),
                error: Box::new(error),
            })?;
            Ok(Derived {
                calibration,
                recordings: None,
            })
        }
        (None, Some(recordings)) => {
            if recordings.is_empty() {
                return Err(ApiError::InvalidValue {
                    field: "recordings".to_owned(),
                    message: "give at least one recording".to_owned(),
                });
            }
            // Messages name each input as `recordings[i] (name)`, so the field is known
            // from the error's file.
            let sources: Vec<String> = recordings
                .iter()
                .enumerate()
                .map(|(i, r)| format!("recordings[{i}] ({})", r.name))
                .collect();
            let inputs: Vec<SourceText<'_>> = recordings
                .iter()
                .zip(&sources)
                .map(|(r, source)| SourceText {
                    source,
                    content: &r.csv,
                })
                .collect();
            let result = calibration::calibrate_recordings(&inputs, options).map_err(|error| {
                let field = error
                    .file()
                    .and_then(|file| {
                        sources
                            .iter()
                            .position(|s| s == file)
                            .map(|i| format!("recordings[{i}].csv"))
                    })
                    .unwrap_or_else(|| "recordings".to_owned());
                ApiError::Calibration {
                    field,
                    error: Box::new(error),
                }
            })?;
            Ok(Derived {
                recordings: serde_json::to_value(result.report()).ok(),
                calibration: result.calibration().clone(),
            })
        }
        (Some(_), Some(_)) => Err(ApiError::InvalidValue {
            field: "recordings".to_owned(),
            message: "give either table1_csv or recordings, not both".to_owned(),
        }),
        (None, None) => Err(ApiError::InvalidValue {
            field: "table1_csv".to_owned(),
            message: "give table1_csv or recordings".to_owned(),
        }),
    }
}

/// Derive a parameter set from human data (a Table I or recordings, as
/// `teslacharge calibrate`) and store it, provenance `calibration`.
///
/// The stored configuration is the active one (the paper's when none is) with the
/// derived impedance parameters in place. A CSV that cannot be used is a 422
/// `calibration-input` naming the input (`field`) and the line.
#[utoipa::path(
    post, path = "/api/v1/calibrations", tag = "controller",
    request_body = CreateCalibration,
    responses(
        (status = 201, description = "Stored", body = CalibrationResult),
        (status = 403, description = "Operators only", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "The body is not `application/json`", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "`calibration-input` (the line is named) or `invalid-value`", body = Problem, content_type = "application/problem+json"),
    ),
    security(("bearer" = []))
)]
pub async fn calibrate(
    State(state): State<AppState>,
    auth: Auth,
    Json(body): Json<CreateCalibration>,
) -> Result<Response, ApiError> {
    auth.require_operator()?;
    name("name", &body.name)?;
    let options = design_options(&body)?;
    // Recordings are analysed sample by sample (resampling, correlation): off the
    // async threads.
    let body = std::sync::Arc::new(body);
    let derived = {
        let body = std::sync::Arc::clone(&body);
        tokio::task::spawn_blocking(move || derive(&body, &options))
            .await
            .map_err(|e| ApiError::Internal(format!("calibration task: {e}")))??
    };
    let base = state
        .store()
        .active_parameter_set()
        .await?
        .map_or_else(|| ControllerConfig::paper(Mode::Paper), |set| set.config);
    let config = ControllerConfig {
        params: *derived.calibration.params(),
        ..base
    };
    let set = state
        .store()
        .insert_parameter_set(&body.name, Provenance::Calibration, &config)
        .await?;
    let set = if body.activate {
        state.store().activate_parameter_set(set.id).await?;
        crate::store::ParameterSet {
            active: true,
            ..set
        }
    } else {
        set
    };
    tracing::info!(set = %set.id, key = %auth.0.key_id, activate = body.activate, "calibration stored");
    Ok((
        StatusCode::CREATED,
        AxumJson(CalibrationResult {
            parameter_set: ParameterSetDto::from_set(&set),
            derived: (&derived.calibration.report()).into(),
            paper: ParamsReportDto::paper(),
            true_settle_time_s: derived.calibration.true_settle_time_s(),
            recordings: derived.recordings,
        }),
    )
        .into_response())
}
