//! The API's request bodies on arbitrary bytes, through the path the handlers take: the
//! same bytes as the body of `POST /sessions` (`CreateSession`), `PUT /controller/params`
//! (`PutControllerParams`) and `POST /calibrations` (`CreateCalibration`), each decoded by
//! `api::extract::from_json_bytes` and, when it decodes, checked as its handler checks it
//! (vehicle id, id tag, socket pose and reach on both arms, scenario and car, target on a
//! simulated and a real station; the set name, and the stored config read back; the
//! design options and the Table I or recordings calibration). The same bytes also go
//! straight to the calibration CSV parsers, as `teslacharge calibrate` reads a file.
//! Properties: nothing panics; every refusal is a client error (400 or 422, never a 5xx)
//! whose problem has a detail; a parameter set the API accepts serialises as the store
//! keeps it and reads back to the same set; a calibration the API accepts gives a
//! configuration the controller can start with.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use teslacharge::api::ApiError;
use teslacharge::api::bounds::text_ok;
use teslacharge::api::dto::{
    CreateCalibration, CreateSession, ParamsReportDto, PutControllerParams,
};
use teslacharge::api::extract::from_json_bytes;
use teslacharge::api::params::{self, MAX_NAME_CHARS};
use teslacharge::api::sessions::{self, MAX_VEHICLE_ID_CHARS};
use teslacharge::calibration::{self, DesignOptions, SourceText};
use teslacharge::config::{Env, ServiceConfig};
use teslacharge::control::{ControllerConfig, Mode, Phase, PlugController};
use teslacharge::devices::ControllerKind;
use teslacharge::supervisor::network::id_tag_ok;
use teslacharge::supervisor::station::{StationConfig, StationId};

/// A simulated station (`serve --sim`'s `sim-1`) and a real one (from a configuration
/// file), for the checks that depend on which the session is for.
fn stations() -> &'static [StationConfig; 2] {
    static STATIONS: OnceLock<[StationConfig; 2]> = OnceLock::new();
    STATIONS.get_or_init(|| {
        let sim = StationConfig::simulated(StationId::parse("sim-1").expect("an id"));
        let real = ServiceConfig::parse(
            "[[stations]]\nid = \"bay-1\"\n[stations.robot]\nhost = \"192.168.1.10\"\n\
             controller = \"e_series\"\n[stations.ft]\ntransport = \"urcap\"\n\
             [stations.evse]\nhost = \"192.168.1.20\"\n",
            None,
            &Env::empty(),
        )
        .expect("a real station's configuration")
        .stations
        .remove(0);
        assert!(sim.is_simulated() && !real.is_simulated());
        [sim, real]
    })
}

/// What a client is told: a 400 or 422 problem with a detail, as a document.
fn client_error(e: &ApiError) {
    let status = e.status_code().as_u16();
    assert!(status == 400 || status == 422, "{status} for {e:?}");
    let problem = e.problem();
    assert_eq!(problem.status, status);
    assert!(!problem.detail.is_empty(), "{e:?}");
    serde_json::to_vec(&problem).expect("a problem serialises");
}

fn check<T>(r: Result<T, ApiError>) -> Option<T> {
    r.map_err(|e| client_error(&e)).ok()
}

/// `sessions::create` up to the queue: its checks, in its order, on both stations.
fn create_session(body: &CreateSession) {
    // `sessions::vehicle_id` (private): no control characters, then `text_ok`.
    let _ = body.vehicle_id.chars().any(char::is_control)
        || !text_ok(&body.vehicle_id, MAX_VEHICLE_ID_CHARS);
    if let Some(tag) = &body.id_tag {
        let _ = id_tag_ok(tag);
    }
    let Some(estimate) = check(sessions::socket_estimate(&body.socket_pose)) else {
        return;
    };
    for kind in [ControllerKind::Cb3, ControllerKind::ESeries] {
        let _ = check(sessions::within_reach(kind, &estimate));
    }
    serde_json::to_value(body.socket_pose).expect("a checked pose serialises");
    for config in stations() {
        if config.is_simulated() {
            if let Some((out, _car)) = check(sessions::scenario(
                &body.scenario.clone().unwrap_or_default(),
            )) {
                serde_json::to_value(out).expect("a checked scenario serialises");
            }
        }
        if let Some(t) = &body.target {
            if let Some(target) = check(sessions::target(t, config)) {
                serde_json::to_value(target).expect("a checked target serialises");
            }
        }
    }
}

/// A configuration as the store writes it reads back (the supervisor reads the active
/// set when a session starts) to the same set, and a controller starts from it.
fn stored_config(config: &ControllerConfig) {
    let text = serde_json::to_string(config).expect("a config serialises");
    let back: ControllerConfig = serde_json::from_str(&text).expect("a stored config reads back");
    assert_eq!(&back, config, "{text}");
    for phase in [Phase::PlugIn, Phase::PlugOut] {
        let _ = PlugController::new(*config, phase, config.params.depth_m.get());
    }
}

/// `params::put`'s checks.
fn put_params(body: &PutControllerParams) {
    if let (None, Some(name), Some(config)) = (body.id, &body.name, &body.config) {
        // `params::name` (private) is `text_ok`.
        if text_ok(name, MAX_NAME_CHARS) {
            stored_config(config);
        }
    }
}

/// What a calibration the API stores is made of.
fn calibrated(c: &calibration::Calibration) {
    let report = c.report();
    let _: ParamsReportDto = (&report).into();
    let _ = c.true_settle_time_s();
    stored_config(&ControllerConfig {
        params: *c.params(),
        ..ControllerConfig::paper(Mode::Paper)
    });
}

fn calibration_error(field: &str, error: calibration::CalibrationError) {
    assert!(!error.to_string().is_empty());
    client_error(&ApiError::Calibration {
        field: field.to_owned(),
        error: Box::new(error),
    });
}

/// `params::calibrate` and `params::derive` (private) up to the store.
fn create_calibration(body: &CreateCalibration) {
    let _ = text_ok(&body.name, MAX_NAME_CHARS);
    let Some(options) = check(params::design_options(body)) else {
        return;
    };
    match (&body.table1_csv, &body.recordings) {
        (Some(csv), None) => match calibration::calibrate_table1(csv, "table1_csv", &options) {
            Ok((_table, c)) => calibrated(&c),
            Err(e) => calibration_error("table1_csv", e),
        },
        (None, Some(recordings)) if !recordings.is_empty() => {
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
            match calibration::calibrate_recordings(&inputs, &options) {
                Ok(result) => {
                    serde_json::to_value(result.report()).expect("a report serialises");
                    calibrated(result.calibration());
                }
                Err(e) => calibration_error("recordings", e),
            }
        }
        _ => {}
    }
}

/// The bytes as a CSV file, as `teslacharge calibrate table1|recordings FILE` reads it.
fn csv_file(data: &[u8]) {
    let text = match calibration::text_from_bytes(data, "fuzz.csv") {
        Ok(text) => text,
        Err(e) => return assert!(!e.to_string().is_empty()),
    };
    let options = DesignOptions::paper();
    match calibration::calibrate_table1(text, "fuzz.csv", &options) {
        Ok((_table, c)) => calibrated(&c),
        Err(e) => assert!(!e.to_string().is_empty()),
    }
    let input = [SourceText {
        source: "fuzz.csv",
        content: text,
    }];
    match calibration::calibrate_recordings(&input, &options) {
        Ok(result) => calibrated(result.calibration()),
        Err(e) => assert!(!e.to_string().is_empty()),
    }
}

fuzz_target!(|data: &[u8]| {
    let _ = stations();
    if let Some(body) = check(from_json_bytes::<CreateSession>(data)) {
        create_session(&body);
    }
    if let Some(body) = check(from_json_bytes::<PutControllerParams>(data)) {
        put_params(&body);
    }
    if let Some(body) = check(from_json_bytes::<CreateCalibration>(data)) {
        create_calibration(&body);
    }
    csv_file(data);
});
