//! The configuration layer: the documented examples, defaults, every kind of bad input
//! (each naming its key path and line), the environment, and the precedence order.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::path::{Path, PathBuf};
use std::time::Duration;

use proptest::prelude::*;

use super::*;

const FILE: &str = "station.toml";

fn parse(text: &str) -> Result<ServiceConfig, ConfigError> {
    ServiceConfig::parse(text, Some(Path::new(FILE)), &Env::empty())
}

fn parse_env(text: &str, vars: &[(&str, &str)]) -> Result<ServiceConfig, ConfigError> {
    ServiceConfig::parse(
        text,
        Some(Path::new(FILE)),
        &Env::from_pairs(vars.iter().copied()),
    )
}

/// A file-content error: (key path, line, column, message).
#[track_caller]
fn invalid(text: &str) -> (String, usize, usize, String) {
    match parse(text) {
        Err(ConfigError::Invalid {
            file,
            position: Some(pos),
            key,
            message,
        }) => {
            assert_eq!(file.as_deref(), Some(Path::new(FILE)));
            (key.unwrap_or_default(), pos.line, pos.column, message)
        }
        other => panic!("expected an error with a location, got {other:?}"),
    }
}

#[track_caller]
fn env_error(text: &str, vars: &[(&str, &str)]) -> (String, String) {
    match parse_env(text, vars) {
        Err(ConfigError::Env { var, message }) => (var, message),
        other => panic!("expected an environment error, got {other:?}"),
    }
}

fn id(s: &str) -> StationId {
    StationId::parse(s).expect("test id")
}

fn ip(s: &str) -> IpAddr {
    s.parse().expect("test address")
}

/// The ```toml blocks of a Markdown text, with `prefix` (e.g. `//! `) taken off each line.
fn toml_blocks(text: &str, prefix: &str) -> Vec<String> {
    let mut blocks = Vec::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        let Some(line) = line
            .strip_prefix(prefix)
            .or_else(|| line.strip_prefix(prefix.trim_end()))
        else {
            continue;
        };
        match &mut current {
            None if line.trim_start() == "```toml" => current = Some(String::new()),
            Some(block) if line.trim_start() == "```" => {
                blocks.push(std::mem::take(block));
                current = None;
            }
            Some(block) => {
                block.push_str(line);
                block.push('\n');
            }
            None => {}
        }
    }
    blocks
}

const STATION_FULL: &str = r#"
[[stations]]
id = "bay-1"
[stations.robot]
host = "192.168.1.10"
controller = "cb3"
[stations.ft]
transport = "serial"
device = "/dev/ttyUSB0"
[stations.evse]
host = "192.168.1.20"
"#;

// ----------------------------------------------------------------------------------------
// The examples

#[test]
fn the_module_docs_example_parses_to_what_it_says() {
    let blocks = toml_blocks(include_str!("mod.rs"), "//! ");
    assert_eq!(blocks.len(), 1, "one full example in the module docs");
    let cfg = parse(&blocks[0]).expect("the documented example parses");

    assert_eq!(cfg.listen, "0.0.0.0:8080".parse::<SocketAddr>().unwrap());
    assert_eq!(cfg.db, PathBuf::from("/data/teslacharge.db"));
    assert_eq!(cfg.api, ApiSettings::default());
    assert_eq!(cfg.telemetry, WriterConfig::default());
    assert_eq!(
        cfg.stations,
        vec![
            StationConfig {
                id: id("bay-1"),
                backend: StationBackend::Real {
                    robot: RobotLink {
                        host: ip("192.168.1.10"),
                        rtde_port: 30004,
                        secondary_port: 30002,
                        dashboard_port: 29999,
                        kind: ControllerKind::Cb3,
                    },
                    ft: FtLink::Serial {
                        device: PathBuf::from("/dev/ttyUSB0"),
                    },
                    evse: EvseLink {
                        host: ip("192.168.1.20"),
                        port: 502,
                        unit: 1,
                    },
                },
                queue_capacity: 4,
                limits: StationLimits::default(),
                network: None,
            },
            StationConfig {
                id: id("bay-2"),
                backend: StationBackend::Real {
                    robot: RobotLink {
                        host: ip("192.168.1.11"),
                        rtde_port: 30004,
                        secondary_port: 30002,
                        dashboard_port: 29999,
                        kind: ControllerKind::ESeries,
                    },
                    ft: FtLink::Urcap {
                        host: ip("192.168.1.11"),
                        stream_port: 63351,
                        command_port: 63350,
                    },
                    evse: EvseLink {
                        host: ip("192.168.1.21"),
                        port: 502,
                        unit: 1,
                    },
                },
                queue_capacity: 4,
                limits: StationLimits::default(),
                network: None,
            },
            StationConfig {
                id: id("sim-2"),
                backend: StationBackend::Simulated {
                    kind: ControllerKind::ESeries,
                    ft: FtTransport::Serial,
                    model: None,
                },
                queue_capacity: 4,
                limits: StationLimits::default(),
                network: Some(NetworkConfig {
                    url: "ws://192.168.1.2:8180/steve/websocket/CentralSystemService".to_owned(),
                    charge_point_id: "sim-2".to_owned(),
                    password: Some("0123456789abcdef".to_owned()),
                    default_id_tag: "TESLACHARGE".to_owned(),
                    trusted_ca: None,
                }),
            },
        ]
    );
}

#[test]
fn the_docker_example_parses_with_its_one_real_station() {
    let cfg = parse(include_str!("../../docker/station.toml")).expect("docker/station.toml");
    assert_eq!(cfg.listen.port(), 8080);
    assert_eq!(cfg.db, PathBuf::from("/data/teslacharge.db"));
    assert_eq!(cfg.stations.len(), 1);
    assert_eq!(cfg.stations[0].id, id("bay-1"));
    assert!(!cfg.stations[0].is_simulated());
}

#[test]
fn the_readme_examples_parse() {
    let blocks = toml_blocks(include_str!("../../README.md"), "");
    assert!(!blocks.is_empty(), "the README shows the configuration");
    for block in blocks {
        if let Err(e) = parse(&block) {
            panic!("README example does not parse: {e}\n{block}");
        }
    }
}

/// The README shows what its own example gives when spoilt one way at a time: these
/// lines must be what the code prints.
#[test]
fn the_readme_error_examples_are_what_the_code_prints() {
    let readme = include_str!("../../README.md");
    let example = toml_blocks(readme, "").remove(0);
    let shown = readme
        .split("```text\n")
        .filter_map(|rest| rest.split_once("```").map(|(block, _)| block))
        .find(|block| block.contains("max_force_n: must be positive"))
        .expect("the README's error examples");
    let spoilt = [
        ("max_force_n = 120.0", "max_force_n = -3"),
        ("body_limit_bytes", "body_limt_bytes"),
        ("\"192.168.1.10\"", "\"robot.local\""),
        ("id = \"sim-2\"", "id = \"bay-1\""),
    ];
    let mut printed: Vec<String> = spoilt
        .iter()
        .map(|(from, to)| {
            assert!(example.contains(from), "{from}");
            parse(&example.replacen(from, to, 1))
                .unwrap_err()
                .to_string()
        })
        .collect();
    printed.push(
        parse_env(&example, &[("TESLACHARGE_API__BODY_LIMIT_BYTES", "64k")])
            .unwrap_err()
            .to_string(),
    );
    let with_sim = parse(&example.replacen("id = \"sim-2\"", "id = \"sim-1\"", 1)).unwrap();
    printed.push(with_sim.with_sim_station().unwrap_err().to_string());
    assert_eq!(shown.lines().collect::<Vec<_>>(), printed);
}

#[test]
fn every_key_reaches_its_field() {
    let cfg = parse(
        r#"
        listen = "[::1]:9000"
        db = "x/y.db"
        [api]
        body_limit_bytes = 1000
        request_timeout_s = 7
        cors_allowed_origins = ["https://parking.example.com", "http://localhost:5173"]
        [telemetry]
        batch_interval_ms = 250
        capacity = 17
        [[stations]]
        id = "a"
        queue_capacity = 9
        [stations.robot]
        host = "10.0.0.1"
        controller = "e_series"
        rtde_port = 1
        secondary_port = 2
        dashboard_port = 3
        [stations.ft]
        transport = "urcap"
        host = "10.0.0.2"
        stream_port = 4
        command_port = 5
        [stations.evse]
        host = "10.0.0.3"
        port = 1502
        unit = 7
        [stations.limits]
        max_force_n = 150
        max_torque_nm = 0.5
        move_timeout_s = 600
        max_charge_s = 1.5
        plug_in_retries = 0
        [[stations]]
        id = "b"
        simulated = { controller = "cb3", ft = "both" }
        [[stations]]
        id = "c"
        simulated = { ft = "urcap" }
        "#,
    )
    .expect("parses");
    assert_eq!(cfg.listen, "[::1]:9000".parse::<SocketAddr>().unwrap());
    assert_eq!(cfg.db, PathBuf::from("x/y.db"));
    assert_eq!(cfg.api.body_limit_bytes, 1000);
    assert_eq!(cfg.api.request_timeout, Duration::from_secs(7));
    let origins: Vec<&str> = cfg
        .api
        .cors_allowed_origins
        .iter()
        .map(CorsOrigin::as_str)
        .collect();
    assert_eq!(
        origins,
        ["https://parking.example.com", "http://localhost:5173"]
    );
    assert_eq!(cfg.telemetry.batch_interval, Duration::from_millis(250));
    assert_eq!(cfg.telemetry.capacity, 17);
    assert_eq!(
        cfg.telemetry.max_batch_rows,
        WriterConfig::default().max_batch_rows
    );
    let a = &cfg.stations[0];
    assert_eq!(a.queue_capacity, 9);
    assert_eq!(
        a.backend,
        StationBackend::Real {
            robot: RobotLink {
                host: ip("10.0.0.1"),
                rtde_port: 1,
                secondary_port: 2,
                dashboard_port: 3,
                kind: ControllerKind::ESeries,
            },
            ft: FtLink::Urcap {
                host: ip("10.0.0.2"),
                stream_port: 4,
                command_port: 5,
            },
            evse: EvseLink {
                host: ip("10.0.0.3"),
                port: 1502,
                unit: 7,
            },
        }
    );
    assert_eq!(
        a.limits,
        StationLimits {
            max_force_n: 150.0,
            max_torque_nm: 0.5,
            move_timeout_s: 600.0,
            max_charge_s: 1.5,
            plug_in_retries: 0,
        }
    );
    assert_eq!(
        cfg.stations[1].backend,
        StationBackend::Simulated {
            kind: ControllerKind::Cb3,
            ft: FtTransport::Both,
            model: None,
        }
    );
    assert_eq!(
        cfg.stations[2].backend,
        StationBackend::Simulated {
            kind: ControllerKind::Cb3,
            ft: FtTransport::Tcp,
            model: None,
        }
    );
}

// ----------------------------------------------------------------------------------------
// Defaults

#[test]
fn no_file_is_the_defaults() {
    let cfg = ServiceConfig::load(None, &Env::empty()).expect("defaults");
    assert_eq!(cfg, ServiceConfig::default());
    assert_eq!(
        cfg.listen,
        SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 8080)
    );
    assert_eq!(cfg.db, PathBuf::from("teslacharge.db"));
    assert_eq!(cfg.api.body_limit_bytes, 4 * 1024 * 1024);
    assert_eq!(cfg.api.request_timeout, Duration::from_secs(30));
    assert!(cfg.api.cors_allowed_origins.is_empty());
    assert_eq!(cfg.telemetry.batch_interval, Duration::from_millis(100));
    assert_eq!(cfg.telemetry.capacity, 8192);
    assert!(cfg.stations.is_empty());
    // An empty file, or one of comments, is the same.
    assert_eq!(parse("").unwrap(), cfg);
    assert_eq!(parse("# nothing\n\n").unwrap(), cfg);
    assert_eq!(parse("[api]\n[telemetry]\n").unwrap(), cfg);
}

#[test]
fn a_station_fills_in_its_defaults() {
    let cfg = parse(STATION_FULL).unwrap();
    let s = &cfg.stations[0];
    assert_eq!(s.queue_capacity, 4);
    assert_eq!(s.limits, StationLimits::default());
    let StationBackend::Real { robot, .. } = &s.backend else {
        panic!("real station expected");
    };
    assert_eq!(
        (robot.rtde_port, robot.secondary_port, robot.dashboard_port),
        (30004, 30002, 29999)
    );
}

#[test]
fn an_empty_simulated_table_is_what_serve_sim_adds() {
    let cfg = parse("[[stations]]\nid = \"sim-9\"\nsimulated = {}\n").unwrap();
    assert_eq!(cfg.stations, vec![StationConfig::simulated(id("sim-9"))]);
}

#[test]
fn a_simulated_stations_model_file_is_read_and_checked_at_load() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("soft-mount.toml");
    std::fs::write(&good, "# a softer car\ninlet_axial_n_per_mm = 60.0\n").unwrap();
    let station = |path: &Path| {
        format!(
            "[[stations]]\nid = \"sim-2\"\nsimulated = {{ model = {:?} }}\n",
            path.display().to_string()
        )
    };
    let cfg = parse(&station(&good)).unwrap();
    let StationBackend::Simulated { model, .. } = &cfg.stations[0].backend else {
        panic!("simulated: {:?}", cfg.stations[0].backend);
    };
    let model = model.as_ref().expect("a model");
    assert_eq!(model.path, good);
    assert!(model.text.contains("inlet_axial_n_per_mm = 60.0"));

    // A parameter the model does not have: the config's key and line, the model file's
    // line and the key.
    let bad = dir.path().join("typo.toml");
    std::fs::write(&bad, "mu_shell = 0.3\ninlet_axial = 60.0\n").unwrap();
    let (key, line, _, message) = invalid(&station(&bad));
    assert_eq!((key.as_str(), line), ("stations[0].simulated.model", 3));
    assert!(
        message.contains("typo.toml")
            && message.contains("line 2")
            && message.contains("`inlet_axial`"),
        "{message}"
    );
    // A value outside its documented range.
    std::fs::write(&bad, "inlet_axial_n_per_mm = 5000.0\n").unwrap();
    let (_, _, _, message) = invalid(&station(&bad));
    assert!(message.contains("inlet_axial_n_per_mm"), "{message}");
    // No such file.
    let missing = dir.path().join("missing.toml");
    let (key, _, _, message) = invalid(&station(&missing));
    assert_eq!(key, "stations[0].simulated.model");
    assert!(
        message.starts_with("cannot read") && message.contains("missing.toml"),
        "{message}"
    );
}

#[test]
fn urcap_defaults_to_the_robots_host_and_the_urcap_ports() {
    let text = STATION_FULL.replace(
        "transport = \"serial\"\ndevice = \"/dev/ttyUSB0\"",
        "transport = \"urcap\"",
    );
    let cfg = parse(&text).unwrap();
    let StationBackend::Real { ft, .. } = &cfg.stations[0].backend else {
        panic!("real station expected");
    };
    assert_eq!(
        *ft,
        FtLink::Urcap {
            host: ip("192.168.1.10"),
            stream_port: 63351,
            command_port: 63350,
        }
    );
}

// ----------------------------------------------------------------------------------------
// Bad input: the key path and the line

#[test]
fn the_message_reads_file_line_column_key_message() {
    let text = "[[stations]]\nid = \"a\"\nsimulated = {}\n\
                [[stations]]\nid = \"b\"\nsimulated = {}\n[stations.limits]\nmax_force_n = -3\n";
    let e = parse(text).unwrap_err();
    assert_eq!(
        e.to_string(),
        "station.toml:8:15: stations[1].limits.max_force_n: must be positive and finite, got -3"
    );
}

#[test]
fn a_misspelt_key_is_an_error_at_its_line() {
    let (key, line, col, msg) = invalid("listen = \"127.0.0.1:1\"\nlisten_addr = \"x\"\n");
    assert_eq!((key.as_str(), line, col), ("listen_addr", 2, 1));
    assert!(msg.contains("unknown field `listen_addr`"), "{msg}");

    let (key, line, _, msg) = invalid("[api]\nbody_limt_bytes = 5\n");
    assert_eq!((key.as_str(), line), ("api.body_limt_bytes", 2));
    assert!(
        msg.contains("body_limit_bytes"),
        "lists the known keys: {msg}"
    );

    let text = format!("{STATION_FULL}[stations.limits]\nmax_forse_n = 100.0\n");
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].limits.max_forse_n", 13));

    let text = STATION_FULL.replace("controller = \"cb3\"", "controller = \"cb3\"\nport = 1");
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].robot.port", 7));

    let (key, line, _, _) =
        invalid("[[stations]]\nid = \"s\"\nsimulated = { ft = \"serial\", speed = 2 }\n");
    assert_eq!((key.as_str(), line), ("stations[0].simulated.speed", 3));

    let (key, line, _, _) = invalid("[[stations]]\nid = \"s\"\nsimulated = {}\ncolour = 1\n");
    assert_eq!((key.as_str(), line), ("stations[0].colour", 4));
}

#[test]
fn a_wrong_type_names_its_key() {
    let (key, line, col, msg) = invalid("[api]\nrequest_timeout_s = \"30s\"\n");
    assert_eq!((key.as_str(), line, col), ("api.request_timeout_s", 2, 21));
    assert!(msg.contains("invalid type"), "{msg}");

    let text = STATION_FULL.replace("id = \"bay-1\"", "id = \"bay-1\"\nqueue_capacity = 2.5");
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].queue_capacity", 4));

    let (key, line, _, _) = invalid("listen = 8080\n");
    assert_eq!((key.as_str(), line), ("listen", 1));

    let (key, _, _, msg) = invalid("stations = 3\n");
    assert_eq!(key, "stations");
    assert!(msg.contains("invalid type"), "{msg}");

    let (key, _, _, msg) = invalid(&STATION_FULL.replace("\"cb3\"", "\"cb4\""));
    assert_eq!(key, "stations[0].robot.controller");
    assert!(
        msg.contains("`cb3`, `e_series`") || msg.contains("cb3"),
        "{msg}"
    );

    let (key, _, _, _) = invalid(&STATION_FULL.replace("\"serial\"", "\"usb\""));
    assert_eq!(key, "stations[0].ft.transport");
}

#[test]
fn limits_must_be_positive_finite_and_within_the_sensors_range() {
    for (value, wanted) in [
        ("-3", "must be positive and finite, got -3"),
        ("0", "must be positive and finite, got 0"),
        ("nan", "must be positive and finite, got NaN"),
        ("inf", "must be positive and finite, got inf"),
        ("150.5", "must be at most 150"),
    ] {
        let text = format!("{STATION_FULL}[stations.limits]\nmax_force_n = {value}\n");
        let (key, line, col, msg) = invalid(&text);
        assert_eq!(
            (key.as_str(), line, col),
            ("stations[0].limits.max_force_n", 13, 15)
        );
        assert!(msg.starts_with(wanted), "{value}: {msg}");
    }
    for (k, bad) in [
        ("max_torque_nm", "15.01"),
        ("move_timeout_s", "601"),
        ("max_charge_s", "86401"),
        ("move_timeout_s", "-1"),
        ("plug_in_retries", "6"),
        ("plug_in_retries", "-1"),
    ] {
        let text = format!("{STATION_FULL}[stations.limits]\n{k} = {bad}\n");
        let (key, line, _, _) = invalid(&text);
        assert_eq!((key, line), (format!("stations[0].limits.{k}"), 13));
    }
}

#[test]
fn integers_out_of_range_name_their_key() {
    for (text, wanted_key, wanted_msg) in [
        (
            "[api]\nbody_limit_bytes = 0\n",
            "api.body_limit_bytes",
            "must be 1 to 268435456, got 0",
        ),
        (
            "[api]\nrequest_timeout_s = 3601\n",
            "api.request_timeout_s",
            "must be 1 to 3600, got 3601",
        ),
        (
            "[telemetry]\nbatch_interval_ms = 0\n",
            "telemetry.batch_interval_ms",
            "must be 1 to 60000, got 0",
        ),
        (
            "[telemetry]\ncapacity = 9223372036854775807\n",
            "telemetry.capacity",
            "must be 1 to 1048576",
        ),
    ] {
        let (key, line, _, msg) = invalid(text);
        assert_eq!((key.as_str(), line), (wanted_key, 2));
        assert!(msg.starts_with(wanted_msg), "{msg}");
    }
    for (q, ok) in [
        ("0", false),
        ("1", true),
        ("64", true),
        ("65", false),
        ("-1", false),
    ] {
        let text = STATION_FULL.replace(
            "id = \"bay-1\"",
            &format!("id = \"bay-1\"\nqueue_capacity = {q}"),
        );
        match parse(&text) {
            Ok(cfg) => assert!(ok && cfg.stations[0].queue_capacity.to_string() == q),
            Err(e) => {
                assert!(!ok, "{q}: {e}");
                assert!(
                    e.to_string()
                        .contains("stations[0].queue_capacity: must be 1 to 64"),
                    "{e}"
                );
            }
        }
    }
}

#[test]
fn ports_must_be_non_zero_and_fit() {
    for port in ["0", "65536", "-1"] {
        let text = STATION_FULL.replace(
            "controller = \"cb3\"",
            &format!("controller = \"cb3\"\nrtde_port = {port}"),
        );
        let (key, line, col, msg) = invalid(&text);
        assert_eq!(
            (key.as_str(), line, col),
            ("stations[0].robot.rtde_port", 7, 13)
        );
        assert_eq!(msg, format!("must be 1 to 65535, got {port}"));
    }
    let text = STATION_FULL.replace(
        "transport = \"serial\"\ndevice = \"/dev/ttyUSB0\"",
        "transport = \"urcap\"\ncommand_port = 0",
    );
    let (key, _, _, _) = invalid(&text);
    assert_eq!(key, "stations[0].ft.command_port");
}

#[test]
fn a_host_must_be_an_ip_address() {
    let text = STATION_FULL.replace("\"192.168.1.10\"", "\"robot.local\"");
    let (key, line, col, msg) = invalid(&text);
    assert_eq!((key.as_str(), line, col), ("stations[0].robot.host", 5, 8));
    assert!(msg.contains("must be an IP address"), "{msg}");
    assert!(msg.contains("robot.local"), "{msg}");

    let text = STATION_FULL.replace(
        "transport = \"serial\"\ndevice = \"/dev/ttyUSB0\"",
        "transport = \"urcap\"\nhost = \"300.1.1.1\"",
    );
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].ft.host", 9));

    let (key, _, _, msg) = invalid("listen = \"localhost:8080\"\n");
    assert_eq!(key, "listen");
    assert!(msg.contains("IP address and a port"), "{msg}");
}

#[test]
fn station_ids_are_checked_and_unique() {
    let text =
        format!("{STATION_FULL}\n[[stations]]\nid = \"sim\"\nsimulated = {{}}\n{STATION_FULL}");
    let (key, line, col, msg) = invalid(&text);
    assert_eq!((key.as_str(), line, col), ("stations[2].id", 18, 6));
    assert_eq!(
        msg,
        "duplicate station id \"bay-1\": stations[0] (line 3) has it too"
    );

    let (key, line, _, msg) = invalid("[[stations]]\nid = \"bay 1\"\nsimulated = {}\n");
    assert_eq!((key.as_str(), line), ("stations[0].id", 2));
    assert!(msg.contains("expected 1 to 64 characters"), "{msg}");

    let (key, _, _, msg) = invalid("[[stations]]\nsimulated = {}\n");
    assert_eq!(key, "stations[0]");
    assert!(msg.contains("missing field `id`"), "{msg}");
}

#[test]
fn a_station_is_real_or_simulated_and_complete() {
    let (key, line, _, msg) = invalid("[[stations]]\nid = \"a\"\n");
    assert_eq!(key, "stations[0]");
    assert_eq!(line, 1, "points at the station's table");
    assert!(msg.contains("simulated"), "{msg}");

    let text = STATION_FULL.replace(
        "[stations.ft]\ntransport = \"serial\"\ndevice = \"/dev/ttyUSB0\"\n",
        "",
    );
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].ft", 4));

    let text = STATION_FULL.replace(
        "[stations.robot]\nhost = \"192.168.1.10\"\ncontroller = \"cb3\"\n",
        "",
    );
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].robot", 4));

    let text = STATION_FULL.replace("id = \"bay-1\"", "id = \"bay-1\"\nsimulated = {}");
    let (key, line, _, msg) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].robot", 5));
    assert!(msg.contains("drop"), "{msg}");

    let text = "[[stations]]\nid = \"a\"\nsimulated = {}\n[stations.ft]\ntransport = \"serial\"\n";
    let (key, line, _, _) = invalid(text);
    assert_eq!((key.as_str(), line), ("stations[0].ft", 4));

    let text = STATION_FULL.replace(
        "[stations.robot]\n",
        "[stations.robot]\nhost = \"192.168.1.10\"\n",
    );
    // The parser finds this one, before any key path is known.
    let (key, line, _, msg) = invalid(&text);
    assert_eq!((key.as_str(), line), ("", 6));
    assert!(msg.contains("duplicate key"), "{msg}");

    let text = STATION_FULL.replace("host = \"192.168.1.10\"\n", "");
    let (key, _, _, msg) = invalid(&text);
    assert_eq!(key, "stations[0].robot");
    assert!(msg.contains("missing field `host`"), "{msg}");

    // A real station charges through its EVSE: without one it is refused, naming it.
    let text = STATION_FULL.replace("[stations.evse]\nhost = \"192.168.1.20\"\n", "");
    let (key, line, _, msg) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].evse", 4));
    assert!(msg.contains("charge controller"), "{msg}");
    let text = format!("{STATION_FULL}unit = 0\n");
    let (key, _, _, msg) = invalid(&text);
    assert_eq!(key, "stations[0].evse.unit");
    assert!(msg.contains("1 to 247"), "{msg}");
    let text = "[[stations]]\nid = \"a\"\nsimulated = {}\n[stations.evse]\nhost = \"10.0.0.1\"\n";
    let (key, line, _, msg) = invalid(text);
    assert_eq!((key.as_str(), line), ("stations[0].evse", 4));
    assert!(msg.contains("simulated"), "{msg}");
}

#[test]
fn the_sensors_keys_follow_its_transport() {
    let text = STATION_FULL.replace("device = \"/dev/ttyUSB0\"\n", "");
    let (key, line, _, msg) = invalid(&text);
    assert_eq!(
        (key.as_str(), line),
        ("stations[0].ft.device", 7),
        "points at the table"
    );
    assert!(msg.starts_with("missing"), "{msg}");

    let text = STATION_FULL.replace("\"serial\"", "\"urcap\"");
    let (key, line, _, msg) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].ft.device", 9));
    assert_eq!(msg, "only for transport = \"serial\"");

    let text = STATION_FULL.replace(
        "device = \"/dev/ttyUSB0\"",
        "device = \"/dev/ttyUSB0\"\nstream_port = 63351",
    );
    let (key, line, _, _) = invalid(&text);
    assert_eq!((key.as_str(), line), ("stations[0].ft.stream_port", 10));

    for device in ["", "ttyUSB0"] {
        let text = STATION_FULL.replace("/dev/ttyUSB0", device);
        let (key, line, _, _) = invalid(&text);
        assert_eq!((key.as_str(), line), ("stations[0].ft.device", 9));
    }
}

#[test]
fn cors_origins_are_checked_with_the_spelling_that_would_work() {
    let (key, line, col, msg) = invalid(
        "[api]\ncors_allowed_origins = [\"http://localhost:5173\", \"https://Example.com/\"]\n",
    );
    assert_eq!(
        (key.as_str(), line, col),
        ("api.cors_allowed_origins[1]", 2, 50)
    );
    assert!(msg.contains("write \"https://example.com\""), "{msg}");

    let (key, _, _, msg) = invalid("[api]\ncors_allowed_origins = [\"*\"]\n");
    assert_eq!(key, "api.cors_allowed_origins[0]");
    assert!(msg.contains("\"*\" is not accepted"), "{msg}");

    let (key, _, _, _) = invalid("[api]\ncors_allowed_origins = \"https://example.com\"\n");
    assert_eq!(key, "api.cors_allowed_origins");
}

#[test]
fn origins_parse_only_as_a_browser_writes_them() {
    for good in [
        "https://example.com",
        "http://localhost:5173",
        "http://127.0.0.1:8080",
        "http://[::1]:8080",
        "https://a-b.c.example",
    ] {
        let o = CorsOrigin::parse(good).unwrap_or_else(|e| panic!("{good}: {e}"));
        assert_eq!(o.as_str(), good);
        assert_eq!(o.to_string(), good);
    }
    for (bad, fix) in [
        ("https://example.com:443", Some("https://example.com")),
        ("http://example.com:80", Some("http://example.com")),
        ("HTTPS://EXAMPLE.COM", Some("https://example.com")),
        ("https://example.com/app", Some("https://example.com")),
        ("https://example.com?x", Some("https://example.com")),
        ("ftp://example.com", None),
        ("example.com", None),
        ("https://", None),
        ("https://exa mple.com", None),
        ("https://a..b", None),
        ("https://-a.b", None),
        ("http://host:0", None),
        ("http://host:99999", None),
        ("http://host:080", None),
        ("http://host:", None),
        ("http://[::1", None),
        ("http://[nope]:1", None),
        ("http://[::1]x", None),
        ("http://[0:0::1]:8080", Some("http://[::1]:8080")),
        ("http://user@host", None),
        ("*", None),
        ("", None),
    ] {
        let e = CorsOrigin::parse(bad).expect_err(bad).to_string();
        if let Some(fix) = fix {
            assert!(e.contains(&format!("write {fix:?}")), "{bad}: {e}");
        }
    }
}

#[test]
fn a_syntax_error_has_a_line_but_no_key() {
    match parse("listen = \"0.0.0.0:1\"\n[api\n") {
        Err(e @ ConfigError::Invalid { key: None, .. }) => {
            let ConfigError::Invalid { position, .. } = &e else {
                unreachable!()
            };
            assert_eq!(position.map(|p| p.line), Some(2));
            assert!(e.to_string().starts_with("station.toml:2:"), "{e}");
        }
        other => panic!("expected a syntax error, got {other:?}"),
    }
    // A key given twice is the parser's error too.
    let (_, line, _, msg) = invalid("db = \"a\"\ndb = \"b\"\n");
    assert_eq!(line, 2);
    assert!(msg.contains("duplicate"), "{msg}");
}

#[test]
fn columns_count_characters_not_bytes() {
    let (_, line, col, _) = invalid("# é\ndb = \"\" # ü\n");
    assert_eq!((line, col), (2, 6));
    let (_, line, col, _) = invalid("listen = \"ü\"\n");
    assert_eq!((line, col), (1, 10));
}

#[test]
fn text_without_a_file_has_a_line_and_no_file() {
    let e = ServiceConfig::parse("db = \"\"\n", None, &Env::empty()).unwrap_err();
    assert_eq!(e.to_string(), "1:6: db: must not be empty");
}

// ----------------------------------------------------------------------------------------
// Files

#[test]
fn load_reads_the_file_and_names_it_in_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("station.toml");
    std::fs::write(&path, "db = \"/data/t.db\"\n").unwrap();
    let cfg = ServiceConfig::load(Some(&path), &Env::empty()).unwrap();
    assert_eq!(cfg.db, PathBuf::from("/data/t.db"));

    std::fs::write(&path, "\n[api]\nbody_limit_bytes = -1\n").unwrap();
    let e = ServiceConfig::load(Some(&path), &Env::empty()).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}:3:20: api.body_limit_bytes: must be 1 to 268435456, got -1",
            path.display()
        )
    );

    let missing = dir.path().join("missing.toml");
    match ServiceConfig::load(Some(&missing), &Env::empty()) {
        Err(e @ ConfigError::Read { .. }) => {
            assert!(
                e.to_string().starts_with(&missing.display().to_string()),
                "{e}"
            );
        }
        other => panic!("expected a read error, got {other:?}"),
    }

    std::fs::write(&path, [0xff, 0xfe, b'\n']).unwrap();
    assert!(matches!(
        ServiceConfig::load(Some(&path), &Env::empty()),
        Err(ConfigError::Read { .. })
    ));
}

// ----------------------------------------------------------------------------------------
// The environment

#[test]
fn the_environment_overrides_the_file() {
    let file = format!(
        "listen = \"0.0.0.0:8080\"\ndb = \"file.db\"\n[api]\nbody_limit_bytes = 10\n\
         cors_allowed_origins = [\"https://a.example\"]\n[telemetry]\ncapacity = 5\n{STATION_FULL}"
    );
    let cfg = parse_env(
        &file,
        &[
            ("TESLACHARGE_LISTEN", "127.0.0.1:0"),
            ("TESLACHARGE_DB", "/data/env.db"),
            ("TESLACHARGE_API__BODY_LIMIT_BYTES", "2048"),
            ("TESLACHARGE_API__REQUEST_TIMEOUT_S", " 5 "),
            (
                "TESLACHARGE_API__CORS_ALLOWED_ORIGINS",
                "https://b.example, http://localhost:3000",
            ),
            ("TESLACHARGE_TELEMETRY__BATCH_INTERVAL_MS", "20"),
            ("TESLACHARGE_TELEMETRY__CAPACITY", "64"),
            ("TESLACHARGE_STATIONS__BAY_1__ROBOT__HOST", "10.1.2.3"),
            ("PATH", "/usr/bin"),
        ],
    )
    .unwrap();
    assert_eq!(cfg.listen, "127.0.0.1:0".parse::<SocketAddr>().unwrap());
    assert_eq!(cfg.db, PathBuf::from("/data/env.db"));
    assert_eq!(cfg.api.body_limit_bytes, 2048);
    assert_eq!(cfg.api.request_timeout, Duration::from_secs(5));
    assert_eq!(
        cfg.api.cors_allowed_origins,
        vec![
            CorsOrigin::parse("https://b.example").unwrap(),
            CorsOrigin::parse("http://localhost:3000").unwrap()
        ]
    );
    assert_eq!(cfg.telemetry.batch_interval, Duration::from_millis(20));
    assert_eq!(cfg.telemetry.capacity, 64);
    let StationBackend::Real { robot, .. } = &cfg.stations[0].backend else {
        panic!("real station expected");
    };
    assert_eq!(robot.host, ip("10.1.2.3"));

    // Without the variables, the file's values stand.
    let cfg = parse_env(&file, &[]).unwrap();
    assert_eq!(cfg.db, PathBuf::from("file.db"));
    assert_eq!(cfg.api.body_limit_bytes, 10);
}

#[test]
fn an_empty_origin_list_in_the_environment_clears_the_files() {
    let file = "[api]\ncors_allowed_origins = [\"https://a.example\"]\n";
    let cfg = parse_env(file, &[("TESLACHARGE_API__CORS_ALLOWED_ORIGINS", "")]).unwrap();
    assert!(cfg.api.cors_allowed_origins.is_empty());
}

#[test]
fn the_urcap_host_follows_an_overridden_robot_host_unless_set() {
    let urcap = STATION_FULL.replace(
        "transport = \"serial\"\ndevice = \"/dev/ttyUSB0\"",
        "transport = \"urcap\"",
    );
    let var = [("TESLACHARGE_STATIONS__BAY_1__ROBOT__HOST", "10.9.9.9")];
    let cfg = parse_env(&urcap, &var).unwrap();
    let StationBackend::Real {
        ft: FtLink::Urcap { host, .. },
        ..
    } = cfg.stations[0].backend
    else {
        panic!("URCap station expected");
    };
    assert_eq!(host, ip("10.9.9.9"));

    let pinned = urcap.replace(
        "transport = \"urcap\"",
        "transport = \"urcap\"\nhost = \"10.0.0.7\"",
    );
    let cfg = parse_env(&pinned, &var).unwrap();
    let StationBackend::Real {
        ft: FtLink::Urcap { host, .. },
        ..
    } = cfg.stations[0].backend
    else {
        panic!("URCap station expected");
    };
    assert_eq!(host, ip("10.0.0.7"));
}

#[test]
fn a_bad_variable_is_named() {
    let e = parse_env("", &[("TESLACHARGE_API__BODY_LIMIT_BYTES", "64k")]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "environment variable TESLACHARGE_API__BODY_LIMIT_BYTES: must be an integer, got \"64k\""
    );
    for (var, value, wanted) in [
        ("TESLACHARGE_LISTEN", "8080", "IP address and a port"),
        ("TESLACHARGE_LISTEN", "", "IP address and a port"),
        ("TESLACHARGE_DB", "", "must not be empty"),
        (
            "TESLACHARGE_API__REQUEST_TIMEOUT_S",
            "0",
            "must be 1 to 3600, got 0",
        ),
        (
            "TESLACHARGE_API__CORS_ALLOWED_ORIGINS",
            "https://a.example,*",
            "not accepted",
        ),
        (
            "TESLACHARGE_TELEMETRY__BATCH_INTERVAL_MS",
            "1e3",
            "must be an integer",
        ),
        (
            "TESLACHARGE_TELEMETRY__CAPACITY",
            "99999999999999999999",
            "must be an integer",
        ),
        (
            "TESLACHARGE_STATIONS__BAY_1__ROBOT__HOST",
            "robot.local",
            "IP address",
        ),
    ] {
        let (v, msg) = env_error(STATION_FULL, &[(var, value)]);
        assert_eq!(v, var);
        assert!(msg.contains(wanted), "{var}={value}: {msg}");
    }
}

#[test]
fn an_unknown_variable_is_an_error_not_ignored() {
    let (var, msg) = env_error("", &[("TESLACHARGE_LISTNE", "127.0.0.1:1")]);
    assert_eq!(var, "TESLACHARGE_LISTNE");
    assert!(
        msg.contains("TESLACHARGE_LISTEN"),
        "lists the known ones: {msg}"
    );

    let (var, _) = env_error("", &[("TESLACHARGE__API__BODY_LIMIT_BYTES", "1")]);
    assert_eq!(var, "TESLACHARGE__API__BODY_LIMIT_BYTES");

    let (_, msg) = env_error(
        STATION_FULL,
        &[("TESLACHARGE_STATIONS__BAY_1__ROBOT__PORT", "1")],
    );
    assert!(msg.contains("not a setting"), "{msg}");
}

#[test]
fn a_station_variable_must_match_exactly_one_station_with_a_robot() {
    let (_, msg) = env_error(
        STATION_FULL,
        &[("TESLACHARGE_STATIONS__BAY_2__ROBOT__HOST", "10.0.0.1")],
    );
    assert!(msg.contains("no station's id is spelt BAY_2"), "{msg}");
    assert!(msg.contains("bay-1 (BAY_1)"), "{msg}");

    let two = format!("{STATION_FULL}{}", STATION_FULL.replace("bay-1", "bay_1"));
    let (_, msg) = env_error(
        &two,
        &[("TESLACHARGE_STATIONS__BAY_1__ROBOT__HOST", "10.0.0.1")],
    );
    assert!(msg.contains("ambiguous"), "{msg}");

    let sim = "[[stations]]\nid = \"sim-2\"\nsimulated = {}\n";
    let (_, msg) = env_error(
        sim,
        &[("TESLACHARGE_STATIONS__SIM_2__ROBOT__HOST", "10.0.0.1")],
    );
    assert!(msg.contains("no [stations.robot]"), "{msg}");

    // An id that itself holds `__` still reads right.
    let odd = STATION_FULL.replace("bay-1", "a__b");
    let cfg = parse_env(
        &odd,
        &[("TESLACHARGE_STATIONS__A__B__ROBOT__HOST", "10.0.0.9")],
    )
    .unwrap();
    let StationBackend::Real { robot, .. } = &cfg.stations[0].backend else {
        panic!("real station expected");
    };
    assert_eq!(robot.host, ip("10.0.0.9"));
}

#[test]
fn from_pairs_keeps_only_the_prefixed_variables() {
    let env = Env::from_pairs([
        ("HOME", "/root"),
        ("TESLACHARGE_DB", "x.db"),
        ("teslacharge_db", "y"),
    ]);
    assert_eq!(env, Env::from_pairs([("TESLACHARGE_DB", "x.db")]));
}

#[test]
fn from_process_reads_only_the_prefixed_variables() {
    // Reads, never writes, the process's environment: whatever it holds, only
    // TESLACHARGE_ names come back.
    let env = Env::from_process().expect("UTF-8 values");
    assert!(env.vars.keys().all(|k| k.starts_with(ENV_PREFIX)));
}

// ----------------------------------------------------------------------------------------
// Flags and --sim

#[test]
fn precedence_is_defaults_file_environment_flags() {
    let file = "listen = \"127.0.0.1:1001\"\ndb = \"file.db\"\n";
    let env = [("TESLACHARGE_LISTEN", "127.0.0.1:1002")];

    let defaults = parse_env("", &[]).unwrap();
    assert_eq!(defaults.listen, DEFAULT_LISTEN);
    let from_file = parse_env(file, &[]).unwrap();
    assert_eq!(from_file.listen.port(), 1001);
    let from_env = parse_env(file, &env).unwrap();
    assert_eq!(from_env.listen.port(), 1002);
    assert_eq!(
        from_env.db,
        PathBuf::from("file.db"),
        "untouched keys keep the file's value"
    );
    let from_flags = from_env
        .clone()
        .with_flags(
            Some("127.0.0.1:1003".parse().unwrap()),
            Some(PathBuf::from("flag.db")),
        )
        .unwrap();
    assert_eq!(from_flags.listen.port(), 1003);
    assert_eq!(from_flags.db, PathBuf::from("flag.db"));

    // No flags: nothing changes.
    assert_eq!(from_env.clone().with_flags(None, None).unwrap(), from_env);
}

#[test]
fn an_empty_db_flag_is_refused() {
    let e = ServiceConfig::default()
        .with_flags(None, Some(PathBuf::new()))
        .unwrap_err();
    assert_eq!(e.to_string(), "--db: must not be empty");
}

#[test]
fn sim_adds_sim_1_unless_the_file_has_one() {
    let cfg = parse(STATION_FULL).unwrap().with_sim_station().unwrap();
    assert_eq!(cfg.stations.len(), 2);
    assert_eq!(
        cfg.stations[1],
        StationConfig::simulated(id(SIM_STATION_ID))
    );

    let clash = parse("[[stations]]\nid = \"sim-1\"\nsimulated = {}\n").unwrap();
    let e = clash.with_sim_station().unwrap_err();
    assert!(
        matches!(e, ConfigError::Flag { flag: "--sim", .. }),
        "{e:?}"
    );
    assert!(e.to_string().contains("\"sim-1\""), "{e}");

    // Twice is a clash too.
    let twice = ServiceConfig::default()
        .with_sim_station()
        .unwrap()
        .with_sim_station();
    assert!(twice.is_err());
}

#[test]
fn a_stations_ocpp_section_names_its_central_system() {
    let text = "[[stations]]\nid = \"bay-1\"\nsimulated = {}\n[stations.ocpp]\n\
                url = \"ws://csms.example:8180/steve/websocket/CentralSystemService/\"\n\
                password = \"0123456789abcdef\"\n";
    let cfg = parse(text).unwrap();
    let network = cfg.stations[0].network.clone().expect("a network");
    assert_eq!(
        network.endpoint(),
        "ws://csms.example:8180/steve/websocket/CentralSystemService/bay-1",
        "the id is appended once, whatever the URL ends with"
    );
    assert_eq!(
        network.charge_point_id, "bay-1",
        "the station's id by default"
    );
    assert_eq!(network.password.as_deref(), Some("0123456789abcdef"));
    assert_eq!(network.default_id_tag, DEFAULT_ID_TAG);
    // No section: no network.
    assert!(
        parse("[[stations]]\nid = \"s\"\nsimulated = {}\n")
            .unwrap()
            .stations[0]
            .network
            .is_none()
    );

    let with = |keys: &str| {
        format!("[[stations]]\nid = \"bay-1\"\nsimulated = {{}}\n[stations.ocpp]\n{keys}")
    };
    let (key, line, _, msg) = invalid(&with("url = \"http://csms\"\n"));
    assert_eq!((key.as_str(), line), ("stations[0].ocpp.url", 5));
    assert!(msg.contains("expected ws://HOST"), "{msg}");
    // TLS: a CA file only with wss://, read and checked at load.
    let (key, line, _, msg) = invalid(&with("url = \"ws://csms/ocpp\"\nca_file = \"ca.pem\"\n"));
    assert_eq!((key.as_str(), line), ("stations[0].ocpp.ca_file", 6));
    assert!(msg.contains("is for a wss:// url"), "{msg}");
    let (key, _, _, msg) = invalid(&with(
        "url = \"wss://csms/ocpp\"\nca_file = \"/no/such/ca.pem\"\n",
    ));
    assert_eq!(key, "stations[0].ocpp.ca_file");
    assert!(msg.contains("cannot read /no/such/ca.pem"), "{msg}");
    let not_pem = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(not_pem.path(), "hello\n").unwrap();
    let (_, _, _, msg) = invalid(&with(&format!(
        "url = \"wss://csms/ocpp\"\nca_file = {:?}\n",
        not_pem.path()
    )));
    assert!(msg.contains("holds no certificate"), "{msg}");
    let ca = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/ocpp-tls/ca.pem");
    let cfg = parse(&with(&format!(
        "url = \"wss://csms/ocpp\"\nca_file = {ca:?}\n"
    )))
    .unwrap();
    let network = cfg.stations[0].network.clone().unwrap();
    assert!(network.is_tls());
    assert_eq!(network.trusted_ca.unwrap().path, PathBuf::from(ca));
    let (key, line, _, msg) = invalid(&with("url = \"ws://csms\"\ncharge_point_id = \"bay/1\"\n"));
    assert_eq!(
        (key.as_str(), line),
        ("stations[0].ocpp.charge_point_id", 6)
    );
    assert!(msg.contains("charge_point_id"), "{msg}");
    let (key, _, _, msg) = invalid(&with(
        "url = \"ws://csms\"\ndefault_id_tag = \"123456789012345678901\"\n",
    ));
    assert_eq!(key, "stations[0].ocpp.default_id_tag");
    assert!(msg.contains("1 to 20"), "{msg}");
    let (key, _, _, msg) = invalid(&with("url = \"ws://csms\"\nheartbeat = 10\n"));
    assert_eq!(key, "stations[0].ocpp.heartbeat");
    assert!(msg.contains("unknown field"), "{msg}");
}

#[test]
fn ocpp_url_connects_the_simulated_station() {
    let cfg = ServiceConfig::default()
        .with_sim_station()
        .unwrap()
        .with_sim_ocpp("ws://127.0.0.1:9000/ocpp")
        .unwrap();
    let network = cfg.stations[0].network.clone().unwrap();
    assert_eq!(network.endpoint(), "ws://127.0.0.1:9000/ocpp/sim-1");
    let e = ServiceConfig::default()
        .with_sim_ocpp("ws://127.0.0.1:9000/ocpp")
        .unwrap_err();
    assert!(
        matches!(
            e,
            ConfigError::Flag {
                flag: "--ocpp-url",
                ..
            }
        ),
        "{e:?}"
    );
    let e = ServiceConfig::default()
        .with_sim_station()
        .unwrap()
        .with_sim_ocpp("127.0.0.1:9000")
        .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("--ocpp-url: url \"127.0.0.1:9000\""),
        "{e}"
    );
}

#[test]
fn the_ocpp_password_may_come_from_the_environment() {
    let text =
        "[[stations]]\nid = \"bay-1\"\nsimulated = {}\n[stations.ocpp]\nurl = \"ws://csms\"\n";
    let cfg = parse_env(
        text,
        &[(
            "TESLACHARGE_STATIONS__BAY_1__OCPP__PASSWORD",
            "from-env-secret",
        )],
    )
    .unwrap();
    assert_eq!(
        cfg.stations[0]
            .network
            .as_ref()
            .unwrap()
            .password
            .as_deref(),
        Some("from-env-secret")
    );
    let (var, msg) = env_error(
        "[[stations]]\nid = \"bay-1\"\nsimulated = {}\n",
        &[("TESLACHARGE_STATIONS__BAY_1__OCPP__PASSWORD", "x")],
    );
    assert_eq!(var, "TESLACHARGE_STATIONS__BAY_1__OCPP__PASSWORD");
    assert!(msg.contains("no [stations.ocpp]"), "{msg}");
}

// ----------------------------------------------------------------------------------------
// Properties

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Whatever the text, parsing returns (no panic), and an error's line lies in the text.
    #[test]
    fn any_text_is_an_answer_not_a_panic(text in "\\PC{0,200}") {
        match parse(&text) {
            Ok(_) | Err(ConfigError::Invalid { position: None, .. }) => {}
            Err(ConfigError::Invalid { position: Some(pos), .. }) => {
                prop_assert!(pos.line >= 1 && pos.line <= text.lines().count().max(1) + 1);
                prop_assert!(pos.column >= 1);
            }
            Err(e) => prop_assert!(false, "unexpected error kind: {e:?}"),
        }
    }

    /// TOML-shaped text built from the real keys, with arbitrary values.
    #[test]
    fn any_values_for_the_real_keys_are_an_answer(
        key in prop::sample::select(vec![
            "queue_capacity", "robot.rtde_port", "robot.host", "ft.device", "limits.max_force_n",
            "limits.move_timeout_s", "id",
        ]),
        value in prop_oneof![
            any::<i64>().prop_map(|v| v.to_string()),
            any::<f64>().prop_map(|v| format!("{v:?}")),
            "\\PC{0,20}".prop_map(|s| format!("{s:?}")),
            Just("nan".to_owned()),
            Just("-inf".to_owned()),
            Just("[]".to_owned()),
            Just("{}".to_owned()),
        ],
    ) {
        let (table, k) = key.split_once('.').map_or(("", key), |(t, k)| (t, k));
        let mut text = STATION_FULL.to_owned();
        if table.is_empty() {
            text = text.replacen("[[stations]]\n", &format!("[[stations]]\n{k} = {value}\n"), 1);
            text = text.replacen("id = \"bay-1\"\n", "", usize::from(k == "id"));
        } else if table == "limits" {
            text.push_str(&format!("[stations.limits]\n{k} = {value}\n"));
        } else {
            let header = format!("[stations.{table}]\n");
            text = text.replace(&header, &format!("{header}{k} = {value}\n"));
        }
        // Duplicated keys, bad values: any answer will do, as long as it is one.
        let _ = parse(&text);
    }

    /// A force limit is accepted exactly when it is positive, finite and at most 150 N.
    #[test]
    fn the_force_limit_accepts_exactly_its_range(v in prop_oneof![
        -200.0..200.0f64,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(0.0),
        Just(150.0),
        Just(f64::MIN_POSITIVE),
    ]) {
        let text = format!("{STATION_FULL}[stations.limits]\nmax_force_n = {v:?}\n");
        // TOML spells NaN `nan`; `inf` is the same in both.
        let text = text.replace("= NaN", "= nan");
        let ok = v.is_finite() && v > 0.0 && v <= 150.0;
        match parse(&text) {
            Ok(cfg) => {
                prop_assert!(ok, "{v} accepted");
                prop_assert_eq!(cfg.stations[0].limits.max_force_n.to_bits(), v.to_bits());
            }
            Err(e) => {
                prop_assert!(!ok, "{} refused: {}", v, e);
                prop_assert!(e.to_string().starts_with("station.toml:13:15: stations[0].limits.max_force_n: "));
            }
        }
    }
}
