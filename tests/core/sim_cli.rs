//! `teslacharge sim run` from the command line: the JSON shape, the CSV trace, exit codes.

use assert_cmd::Command;

fn teslacharge() -> Command {
    Command::cargo_bin("teslacharge").expect("the binary is built for the tests")
}

/// `teslacharge sim run` with the charger aligned to the socket.
fn aligned_run() -> Command {
    let mut cmd = teslacharge();
    cmd.args(["sim", "run", "--angle-x-deg", "0", "--angle-y-deg", "0"]);
    cmd
}

#[test]
fn json_has_the_documented_shape() {
    let out = aligned_run()
        .args(["--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).expect("stdout is JSON");
    assert_eq!(v["success"], true);
    for key in [
        "success",
        "duration_s",
        "final_angle_error_deg",
        "fz_plateau_n",
        "peak_force_n",
        "depth_mm",
    ] {
        assert!(!v["plug_in"][key].is_null(), "plug_in.{key} missing in {v}");
    }
    for key in ["x", "y"] {
        assert!(v["plug_in"]["final_angle_error_deg"][key].is_number());
    }
    for key in ["success", "duration_s", "fz_plateau_n", "peak_force_n"] {
        assert!(
            !v["plug_out"][key].is_null(),
            "plug_out.{key} missing in {v}"
        );
    }
    assert!(v["failure"].is_null());
    assert!(v["sim_time_s"].as_f64().unwrap() > 1.0);
}

#[test]
fn csv_trace_has_a_row_per_control_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("trace.csv");
    aligned_run().args(["--csv"]).arg(&path).assert().success();
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg"));
    let rows: Vec<&str> = lines.collect();
    let columns = header.split(',').count();
    assert!(rows.iter().all(|r| r.split(',').count() == columns));
    // 125 Hz on a CB3: consecutive rows are 8 ms apart.
    let t: Vec<f64> = rows
        .iter()
        .map(|r| r.split(',').next().unwrap().parse().unwrap())
        .collect();
    assert!((t[1] - t[0] - 0.008).abs() < 1e-3, "{} {}", t[0], t[1]);
    for phase in ["plug_in", "dwell", "plug_out"] {
        assert!(
            rows.iter().any(|r| r.split(',').nth(1) == Some(phase)),
            "no {phase} rows"
        );
    }
}

#[test]
fn a_failed_charge_exits_1_and_bad_arguments_exit_2() {
    aligned_run()
        .args(["--mode", "literal"])
        .assert()
        .code(1)
        .stdout(predicates::str::contains("phase_timeout"));
    // A faulted plug-in still says where it left the plug: the literal law stops short.
    let out = aligned_run()
        .args(["--mode", "literal", "--json"])
        .output()
        .expect("run");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["failure"], "phase_timeout");
    let depth = v["plug_in"]["depth_mm"]
        .as_f64()
        .expect("the depth it reached");
    assert!(depth > 0.0 && depth < 34.0, "{v}");
    assert!(
        v["plug_in"]["final_angle_error_deg"]["x"].is_number(),
        "{v}"
    );
    teslacharge()
        .args(["sim", "run", "--angle-x-deg", "45"])
        .assert()
        .code(2)
        .stderr(predicates::str::contains(
            "--angle-x-deg must be within ±30",
        ));
    teslacharge()
        .args(["sim", "run", "--offset-mm", "1,x"])
        .assert()
        .code(2)
        .stderr(predicates::str::contains("not a finite number"));
}

#[test]
fn batch_json_summarises_every_mode_on_the_same_trials() {
    let dir = tempfile::tempdir().unwrap();
    let svg = dir.path().join("report.svg");
    let out = teslacharge()
        .args([
            "sim",
            "batch",
            "--trials",
            "4",
            "--max-angle-deg",
            "3",
            "--seed",
            "5",
        ])
        .args(["--mode", "paper,improved", "--json", "--report"])
        .arg(&svg)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).expect("stdout is JSON");
    for mode in ["paper", "improved"] {
        let m = &v[mode];
        assert_eq!(m["trials"], 4, "{v}");
        let successes = m["successes"].as_u64().unwrap();
        let failed: u64 = m["failures"]
            .as_object()
            .unwrap()
            .values()
            .map(|c| c.as_u64().unwrap())
            .sum();
        assert_eq!(
            successes + failed,
            4,
            "every trial succeeds or has a reason: {m}"
        );
        let rate = m["success_rate"].as_f64().unwrap();
        assert!((rate - successes as f64 / 4.0).abs() < 1e-12);
        assert!(m["peak_force_n"]["p50"].is_number() && m["peak_force_n"]["max"].is_number());
        assert!(m["sim_time_s"].as_f64().unwrap() > 0.0);
    }
    assert!(v["improved"]["plug_in_duration_s"]["p95"].is_number());
    let svg = std::fs::read_to_string(&svg).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("improved"),
        "not an SVG report"
    );
}

#[test]
fn batch_rejects_an_envelope_out_of_range() {
    teslacharge()
        .args(["sim", "batch", "--trials", "0"])
        .assert()
        .code(2)
        .stderr(predicates::str::contains("--trials"));
    teslacharge()
        .args(["sim", "batch", "--max-offset-mm=-1"])
        .assert()
        .code(2)
        .stderr(predicates::str::contains(
            "--max-offset-mm must be in [0, 20]",
        ));
    teslacharge()
        .args(["sim", "batch", "--tilt-deg", "31"])
        .assert()
        .code(2)
        .stderr(predicates::str::contains("--tilt-deg must be in [0, 30]"));
    // An exact tilt replaces the θx, θy ranges; both at once is a contradiction.
    teslacharge()
        .args(["sim", "batch", "--tilt-deg", "10", "--max-angle-deg", "5"])
        .assert()
        .code(2)
        .stderr(predicates::str::contains("--max-angle-deg"));
}

#[test]
fn batch_at_an_exact_tilt_says_so_in_its_envelope() {
    let out = teslacharge()
        .args(["sim", "batch", "--trials", "2", "--tilt-deg", "10"])
        .args(["--mode", "improved", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).expect("stdout is JSON");
    assert_eq!(v["envelope"]["tilt_deg"], 10.0, "{v}");
    assert_eq!(v["envelope"]["max_angle_deg"], 0.0, "{v}");
    // Human-readable, too.
    teslacharge()
        .args([
            "sim",
            "batch",
            "--trials",
            "1",
            "--tilt-deg",
            "10",
            "--mode",
            "improved",
        ])
        .assert()
        .success()
        .stdout(predicates::str::contains("tilted 10° in any direction"));
}

/// `sim serve` prints one JSON line with every address, then serves them: the dashboard
/// answers with the controller's banner and a mode.
#[test]
fn sim_serve_prints_its_addresses_and_answers_on_them() {
    use std::io::{BufRead, BufReader, Write};
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("teslacharge"))
        .args([
            "sim",
            "serve",
            "--host",
            "127.0.0.1",
            "--controller",
            "e-series",
            "--ft",
            "tcp",
        ])
        .args([
            "--rtde-port",
            "0",
            "--primary-port",
            "0",
            "--secondary-port",
            "0",
        ])
        .args([
            "--dashboard-port",
            "0",
            "--ft-stream-port",
            "0",
            "--ft-command-port",
            "0",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addresses: serde_json::Value = serde_json::from_str(&line).unwrap();
    let result = std::panic::catch_unwind(|| {
        assert_eq!(addresses["controller"], "e_series");
        assert!(addresses["ft_serial"].is_null(), "{addresses}");
        for key in [
            "rtde",
            "primary",
            "secondary",
            "dashboard",
            "ft_stream",
            "ft_command",
            "control",
        ] {
            let addr = addresses[key].as_str().unwrap();
            assert!(
                addr.starts_with("127.0.0.1:") && !addr.ends_with(":0"),
                "{key}: {addr}"
            );
        }
        let dashboard = addresses["dashboard"].as_str().unwrap();
        let stream = std::net::TcpStream::connect(dashboard).unwrap();
        stream
            .set_read_timeout(Some(std::time::Duration::from_secs(10)))
            .unwrap();
        let mut reader = BufReader::new(stream.try_clone().unwrap());
        let mut banner = String::new();
        reader.read_line(&mut banner).unwrap();
        assert_eq!(
            banner.trim_end(),
            "Connected: Universal Robots Dashboard Server"
        );
        (&stream).write_all(b"robotmode\n").unwrap();
        let mut reply = String::new();
        reader.read_line(&mut reply).unwrap();
        assert!(reply.starts_with("Robotmode: "), "{reply}");
        // The fault-injection port answers a bad command with the list of good ones.
        let control = std::net::TcpStream::connect(addresses["control"].as_str().unwrap()).unwrap();
        control
            .set_read_timeout(Some(std::time::Duration::from_secs(10)))
            .unwrap();
        (&control).write_all(b"explode\nlatch off\n").unwrap();
        let mut replies = BufReader::new(control);
        let (mut bad, mut good) = (String::new(), String::new());
        replies.read_line(&mut bad).unwrap();
        replies.read_line(&mut good).unwrap();
        assert!(
            bad.starts_with("error: unknown fault command \"explode\""),
            "{bad}"
        );
        assert_eq!(good.trim_end(), "ok");
    });
    let _ = child.kill();
    let _ = child.wait();
    if let Err(e) = result {
        std::panic::resume_unwind(e);
    }
}

#[test]
fn sim_model_prints_a_file_that_runs_and_a_bad_one_is_refused_with_its_line() {
    let out = teslacharge()
        .args(["sim", "model"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let nominal = String::from_utf8(out).expect("utf-8");
    // The default model is the identified one, compiled in.
    let identified = teslacharge::sim::model::SocketModel::identified();
    let mu_shell = identified.get("mu_shell").expect("mu_shell");
    assert!(
        nominal.contains(&format!("mu_shell = {mu_shell:?}\n")),
        "{nominal}"
    );
    assert!(
        nominal.contains("# Coulomb friction"),
        "each key says what it is"
    );

    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("model.toml");
    // The printed model runs exactly as the default one does.
    std::fs::write(&path, &nominal).expect("write");
    let json = |cmd: &mut Command| -> serde_json::Value {
        let out = cmd.arg("--json").output().expect("run");
        serde_json::from_slice(&out.stdout).expect("JSON")
    };
    let plain = json(&mut aligned_run());
    let with_file = json(aligned_run().arg("--model").arg(&path));
    assert_eq!(plain, with_file);

    // A different model is a different physics: a tighter, stickier socket.
    std::fs::write(&path, "nose_clearance_mm = 0.5\nmu_shell = 0.4\n").expect("write");
    let loose = json(aligned_run().arg("--model").arg(&path));
    assert_ne!(loose["plug_in"], plain["plug_in"]);

    // Out of its range: exit 2, naming the file, the line and the range's source.
    std::fs::write(&path, "mu_shell = 0.2\nsleeve_clearance_mm = 0.9\n").expect("write");
    let out = aligned_run()
        .arg("--model")
        .arg(&path)
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("model.toml: line 2: sleeve_clearance_mm = 0.9 is outside"),
        "{err}"
    );
    let out = teslacharge()
        .args(["sim", "batch", "--trials", "1", "--model"])
        .arg(dir.path().join("missing.toml"))
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.toml"));
}

#[test]
fn sim_identify_reports_what_it_tried_and_writes_a_model_that_loads() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("chosen.toml");
    let out = teslacharge()
        .args([
            "sim",
            "identify",
            "--samples",
            "2",
            "--seed",
            "5",
            "--refine-rounds",
            "1",
            "--refine-starts",
            "1",
            "--json",
            "--out",
        ])
        .arg(&path)
        .output()
        .expect("run");
    // Exit 0 only when a model met every target; either way the report is printed.
    let code = out.status.code().expect("an exit code");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let report = &v["report"];
    // Two design points and, in one round from the better one, its 8 neighbours.
    assert_eq!(report["tried"], 2 + 8);
    assert_eq!(v["models"].as_array().expect("models").len(), 2 + 8);
    let feasible = report["feasible"].as_u64().expect("feasible");
    assert_eq!(code, if feasible > 0 { 0 } else { 1 });
    // Three seeds of the robot run from 4° and one aligned per model, each judged on the
    // paper's four parts.
    assert_eq!(report["runs"], 4 * 10);
    assert_eq!(
        report["target"]["parts"].as_array().expect("parts").len(),
        4
    );
    assert!(
        report["target"]["parts"][1]["sentence"]
            .as_str()
            .expect("the paper's sentence")
            .contains("smaller that 2 deg")
    );
    // The chosen (or closest) model is a model file the simulator accepts.
    let text = std::fs::read_to_string(&path).expect("written");
    assert!(text.starts_with(
        "# Chosen by `teslacharge sim identify --samples 2 --seed 5 --refine-rounds 1 \
         --refine-starts 1 --pivot-mm 0`"
    ));
    aligned_run()
        .arg("--model")
        .arg(&path)
        .assert()
        .code(predicates::ord::lt(2));
}

#[test]
fn batch_with_a_model_spread_says_so_and_lists_a_failed_trial_s_model() {
    // Tilted 15° with the paper's controller: the trials fail, and each failed one
    // carries the model it ran on.
    let spread = |draw: &[&str]| {
        let out = teslacharge()
            .args(["sim", "batch", "--trials", "3", "--tilt-deg", "15"])
            .args(["--mode", "paper", "--model-spread"])
            .args(draw)
            .arg("--json")
            .output()
            .expect("run");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("JSON")
    };
    let v = spread(&[]);
    assert_eq!(v["model_spread"], true);
    // Plausible sockets by default: each failed trial's socket pulls and pushes within
    // Table I's bounds, and the draw says how many models it judged to find them.
    assert_eq!(v["model_draw"], "plausible");
    assert!(v["models_drawn"].as_u64().is_some_and(|n| n >= 3), "{v}");
    let failed = v["failed_trials"].as_array().expect("failed trials");
    assert_eq!(failed.len(), 3, "every failed trial is listed: {v}");
    for f in failed {
        let shell = f["model"]["mu_shell"].as_f64().expect("the trial's model");
        assert!((0.05..=0.5).contains(&shell), "{f}");
        let pull = f["strokes"]["pull_n"].as_f64().expect("its straight pull");
        let push = f["strokes"]["push_n"].as_f64().expect("its straight push");
        assert!((49.8..=90.1).contains(&pull) && push <= 103.7, "{f}");
    }
    // The independent draw keeps every model.
    let v = spread(&["independent"]);
    assert_eq!(
        (v["model_draw"].as_str(), v["models_drawn"].as_u64()),
        (Some("independent"), Some(3)),
        "{v}"
    );
    // A spread and one model file are exclusive.
    teslacharge()
        .args([
            "sim",
            "batch",
            "--trials",
            "1",
            "--model-spread",
            "--model",
            "m.toml",
        ])
        .assert()
        .code(2);
}

#[test]
fn the_physics_step_can_be_halved_and_a_bad_one_is_refused_by_name() {
    // Half the default step, and the explicit reference at its stable step: both run.
    for args in [
        &["--physics-step-ms", "0.5"][..],
        &["--explicit", "--physics-step-ms", "0.2"][..],
    ] {
        teslacharge()
            .args(["sim", "run", "--angle-x-deg", "0", "--angle-y-deg", "0"])
            .args(args)
            .assert()
            .code(predicates::ord::lt(2));
    }
    for (args, says) in [
        (&["--physics-step-ms", "3"][..], "must be in (0, 2]"),
        (&["--physics-step-ms", "0"][..], "must be in (0, 2]"),
        (
            &["--explicit", "--physics-step-ms", "1.5"][..],
            "must be in (0, 1] with --explicit",
        ),
        // 5⅓ steps to the CB3's 8 ms cycle: the physics would fall behind the clock.
        (
            &["--physics-step-ms", "1.5"][..],
            "must divide the robot's 2 ms cycle",
        ),
    ] {
        for command in [
            &["sim", "batch", "--trials", "1"][..],
            &["sim", "identify", "--samples", "1"][..],
        ] {
            teslacharge()
                .args(command)
                .args(args)
                .assert()
                .code(2)
                .stderr(predicates::str::contains(format!(
                    "--physics-step-ms {says}"
                )));
        }
    }
}
