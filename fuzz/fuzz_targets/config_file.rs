//! The station configuration on arbitrary bytes: the text up to the first NUL byte as the
//! TOML file (skipped unless UTF-8), and up to eight `KEY=VALUE` lines after it as
//! environment overrides (`TESLACHARGE_` is put before each key), through
//! `ServiceConfig::parse` without and with the environment. Properties: nothing panics;
//! an error says what is wrong (its Display is not empty); a configuration that parses
//! holds what the file format promises (unique station ids, queues of 1 to 64, limits
//! within the FT-150's range and their bounds, the API's and telemetry's ranges).
#![no_main]

use std::path::Path;
use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use teslacharge::config::{
    ENV_PREFIX, Env, FT150_FORCE_RANGE_N, FT150_TORQUE_RANGE_NM, ServiceConfig,
};

fn holds_its_promises(c: &ServiceConfig) {
    assert!((1..=256 * 1024 * 1024).contains(&c.api.body_limit_bytes));
    assert!((Duration::from_secs(1)..=Duration::from_secs(3600)).contains(&c.api.request_timeout));
    assert!(
        (Duration::from_millis(1)..=Duration::from_secs(60)).contains(&c.telemetry.batch_interval)
    );
    assert!((1..=1 << 20).contains(&c.telemetry.capacity));
    for (i, s) in c.stations.iter().enumerate() {
        assert!(
            c.stations[..i].iter().all(|t| t.id != s.id),
            "duplicate id {}",
            s.id.as_str()
        );
        assert!((1..=64).contains(&s.queue_capacity));
        let l = &s.limits;
        assert!(l.max_force_n > 0.0 && l.max_force_n <= FT150_FORCE_RANGE_N);
        assert!(l.max_torque_nm > 0.0 && l.max_torque_nm <= FT150_TORQUE_RANGE_NM);
        assert!(l.move_timeout_s > 0.0 && l.move_timeout_s <= 600.0);
        assert!(l.max_charge_s > 0.0 && l.max_charge_s <= 86_400.0);
        assert!(l.plug_in_retries <= 5);
    }
}

fn parse(text: &str, env: &Env) {
    match ServiceConfig::parse(text, Some(Path::new("fuzz.toml")), env) {
        Ok(config) => holds_its_promises(&config),
        Err(e) => assert!(!e.to_string().is_empty(), "{e:?}"),
    }
}

fuzz_target!(|data: &[u8]| {
    let (file, rest) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let Ok(text) = std::str::from_utf8(file) else {
        return;
    };
    parse(text, &Env::empty());
    let pairs: Vec<(String, String)> = String::from_utf8_lossy(rest)
        .lines()
        .take(8)
        .map(|line| {
            let (k, v) = line.split_once('=').unwrap_or((line, ""));
            (format!("{ENV_PREFIX}{k}"), v.to_owned())
        })
        .collect();
    if !pairs.is_empty() {
        parse(text, &Env::from_pairs(pairs));
    }
});
