//! The simulator with the control core in the loop (`evaluation::run`): what holds for
//! every scenario, whatever the controller's success.

use teslacharge::bay::Scenario;
use teslacharge::control::Mode;
use teslacharge::control::motion::MAX_COUNTER_TURN_RAD;
use teslacharge::evaluation::{FailureReason, RunConfig, RunResult, TraceRow, run};
use teslacharge::frames::angles_for_tilt_deg;
use teslacharge::sim::model::SocketModel;
use teslacharge::sim::world::{Integrator, WorldConfig};

/// `mode` on the model the simulator assumed before its identification: the physics the
/// regression scenarios below were found on (a wedge at the mouth, a socket beyond the
/// chamfer, the 10° timing). They pin the controller's behaviour, not the default model's.
fn on_assumptions(mode: Mode) -> RunConfig {
    let mut cfg = RunConfig::new(mode);
    cfg.world = WorldConfig::nominal();
    // The inlet was rigid then.
    cfg.world.inlet = None;
    cfg
}

fn aligned() -> Scenario {
    Scenario {
        angle_x_deg: 0.0,
        angle_y_deg: 0.0,
        ..Scenario::default()
    }
}

#[test]
fn same_seed_gives_a_bit_identical_run() {
    let cfg = RunConfig::new(Mode::Paper);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let ra = run(&Scenario::default(), &cfg, Some(&mut a)).unwrap();
    let rb = run(&Scenario::default(), &cfg, Some(&mut b)).unwrap();
    assert_eq!(ra, rb);
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.csv_line(), y.csv_line());
    }
    // Another seed: other sensor noise, so another trace.
    let other = Scenario {
        seed: 2,
        ..Scenario::default()
    };
    let mut c = Vec::new();
    run(&other, &cfg, Some(&mut c)).unwrap();
    assert!(a.iter().zip(&c).any(|(x, y)| x.csv_line() != y.csv_line()));
}

#[test]
fn an_aligned_plug_seats_and_comes_out_in_paper_mode() {
    let cfg = RunConfig::new(Mode::Paper);
    let r = run(&aligned(), &cfg, None).unwrap();
    assert!(r.success, "{r:?}");
    let depth = r.plug_in.depth_mm.unwrap();
    assert!((depth - 34.8).abs() < 1.0, "depth {depth} mm");
    // Force tracking: the steady part of plug-in is close to the −75.6 N reference
    // (sliding against the sleeves at ~34–49 N, then held at the reference when seated).
    let plateau = r.plug_in.fz_plateau_n.unwrap();
    assert!((-80.0..-60.0).contains(&plateau), "plateau {plateau} N");
    assert!(r.plug_in.peak_force_n < 120.0);
}

#[test]
fn the_literal_z_law_stalls_short_of_the_socket_depth() {
    // The literal spring balances the insertion resistance part-way in (control module
    // docs): the phase times out with the plug not seated.
    let cfg = RunConfig::new(Mode::Literal);
    let mut trace = Vec::new();
    let r = run(&aligned(), &cfg, Some(&mut trace)).unwrap();
    assert!(!r.success);
    assert_eq!(r.failure, Some(FailureReason::PhaseTimeout));
    let deepest = trace
        .iter()
        .map(|row: &TraceRow| row.depth_mm)
        .fold(f64::MIN, f64::max);
    assert!(deepest < 34.8 - 5.0, "literal mode reached {deepest} mm");
}

/// `mode` on the assumed socket with the car's compliant mount of its inlet, the paper's
/// rotations centred on the sensor as they were when the socket was assumed (about the
/// face the paper's law turns an aligned plug on that socket into the torque limit).
fn with_the_mount(mode: Mode) -> RunConfig {
    let mut cfg = RunConfig::new(mode);
    cfg.world = WorldConfig::nominal();
    assert!(cfg.world.inlet.is_some());
    cfg.controller.pivot_behind_face_m =
        teslacharge::control::NonNegative::new("pivot", 0.16).unwrap();
    cfg
}

/// Whether two runs of the same scenario agree to the step-convergence tolerances: 1 %
/// of the phase durations (plus one control cycle), 2 N on the plateaus and peaks,
/// 0.05 mm on the depth.
fn assert_runs_agree(a: &RunResult, b: &RunResult) {
    assert!(a.success && b.success, "{a:?}\n{b:?}");
    let (ai, bi) = (&a.plug_in, &b.plug_in);
    assert!((ai.duration_s - bi.duration_s).abs() <= 0.01 * ai.duration_s + 0.008);
    assert!((ai.fz_plateau_n.unwrap() - bi.fz_plateau_n.unwrap()).abs() < 2.0);
    assert!((ai.peak_force_n - bi.peak_force_n).abs() < 2.0);
    assert!((ai.depth_mm.unwrap() - bi.depth_mm.unwrap()).abs() < 0.05);
    let (ao, bo) = (a.plug_out.as_ref().unwrap(), b.plug_out.as_ref().unwrap());
    assert!((ao.duration_s - bo.duration_s).abs() <= 0.01 * ao.duration_s + 0.008);
    assert!((ao.fz_plateau_n.unwrap() - bo.fz_plateau_n.unwrap()).abs() < 2.0);
}

#[test]
fn halving_the_physics_step_changes_little() {
    // Converged in dt: the default 1 ms against 0.5 ms, in both the paper's aligned run
    // and the improved mode's tilted one (which slides, sticks and turns on the walls),
    // with the car's compliant mount (plug and inlet in one implicit step). On the
    // assumed socket: on the identified one the paper's plug-out plateau sits at the
    // edge where the plug breaks loose, and moves by more than 2 N with the step
    // (`docs/simulator-model.md`) — a property of that socket, not of the integrator.
    for (mode, scenario) in [
        (Mode::Paper, aligned()),
        (Mode::Improved, Scenario::default()),
    ] {
        let coarse = with_the_mount(mode);
        let mut fine = with_the_mount(mode);
        fine.world.physics_dt_s = coarse.world.physics_dt_s / 2.0;
        let a = run(&scenario, &coarse, None).unwrap();
        let b = run(&scenario, &fine, None).unwrap();
        assert_runs_agree(&a, &b);
    }
}

#[test]
fn the_implicit_step_agrees_with_the_explicit_reference() {
    // The linearly implicit step at 1 ms against explicit Euler at 0.1 ms, where the
    // latter is converged (sim::world docs; at 0.2 ms, stable, a seated plug's sideways
    // contact chatters and the improved plug-in ends 0.16 s later): the same physics,
    // not a different model.
    for (mode, scenario) in [
        (Mode::Paper, aligned()),
        (Mode::Improved, Scenario::default()),
    ] {
        let implicit = with_the_mount(mode);
        assert_eq!(implicit.world.integrator, Integrator::LinearlyImplicitEuler);
        let mut explicit = with_the_mount(mode);
        explicit.world.integrator = Integrator::SemiImplicitEuler;
        explicit.world.physics_dt_s = 1.0e-4;
        let a = run(&scenario, &implicit, None).unwrap();
        let b = run(&scenario, &explicit, None).unwrap();
        assert_runs_agree(&a, &b);
    }
}

/// The socket the first identification chose (when slipping friction was pushed at
/// `μ·F_n` in its start-of-step direction) and a plausible socket of the spread (seed 1,
/// trial 17): on both, that friction made the 1 ms step disagree with half of it
/// (`sim::world` docs, "Friction").
const FIRST_IDENTIFICATION: &str = include_str!("../data/first_identification.toml");
const SPREAD_TRIAL_17: &str = "
arm_angular_nm_per_rad = 1431.6169190930432
arm_linear_n_per_mm = 56.81190284875157
chamfer_mm = 3.383455151477606
engage_cp_mm = 21.970962843220168
engage_pe_mm = 9.217236213671558
engage_power_mm = 11.50566730076159
engage_pp_mm = 13.47264791567728
grip_power_n = 7.696823828539318
grip_signal_n = 2.5173681666452303
inlet_angular_nm_per_rad = 2509.303019106589
inlet_axial_n_per_mm = 247.739965176833
inlet_lateral_n_per_mm = 21.30159540618029
latch_force_n = 11.343594975313511
latch_pull_ratio = 3.5276513472452167
latch_width_mm = 3.276318311112764
mu_pin = 0.15883569284726917
mu_shell = 0.3818234751639244
nose_clearance_mm = 1.6618151832450518
sleeve_clearance_mm = 0.24977818280771952
sleeve_stiffness_n_per_mm = 26.744603027544557
";

fn on_model(mode: Mode, model: &str, dt_s: f64) -> RunConfig {
    let mut cfg = RunConfig::new(mode);
    SocketModel::from_toml(model).unwrap().apply(&mut cfg.world);
    cfg.world.physics_dt_s = dt_s;
    cfg
}

#[test]
fn a_plug_pulled_at_a_tilt_wedges_at_the_step_as_at_half_of_it() {
    // From the paper's 4°, the plug-out pulls at the plug tilted 1–2° in its pins. At
    // half the step (and on the explicit reference at 0.2 ms) it wedges and the pull
    // trips the torque limit; with the slip's direction explicit, the 1 ms step let it
    // slide out at a plateau of 68 N instead.
    let [a, b] = [1.0e-3, 0.5e-3].map(|dt| {
        run(
            &Scenario::default(),
            &on_model(Mode::Paper, FIRST_IDENTIFICATION, dt),
            None,
        )
        .unwrap()
    });
    assert_eq!(a.failure, Some(FailureReason::TorqueLimit), "{a:?}");
    assert_eq!(b.failure, a.failure, "{b:?}");
    let plateau = |r: &RunResult| r.plug_out.as_ref().and_then(|p| p.fz_plateau_n).unwrap();
    assert!((plateau(&a) - plateau(&b)).abs() < 2.0, "{a:?}\n{b:?}");
}

#[test]
fn a_slip_the_step_reverses_does_not_chatter_into_a_protective_stop() {
    // Plug-out starts with the rim flat on the cavity floor: pushed on in its old
    // direction, each slip reversed by the step was pushed the wrong way for a whole
    // step, plug and inlet chattered sideways at 500 Hz and the arm's damping passed
    // 129 N, past its protective stop. At half the step the same trial plugs out.
    let scenario = Scenario {
        angle_x_deg: 7.606329012099998,
        angle_y_deg: 7.598191589824733,
        yaw_deg: -2.5976487076020254,
        offset_mm: [3.6320965558464557, 4.5823955936314995],
        seed: 11400714819323198502,
    };
    let [a, b] = [1.0e-3, 0.5e-3].map(|dt| {
        run(
            &scenario,
            &on_model(Mode::Improved, SPREAD_TRIAL_17, dt),
            None,
        )
        .unwrap()
    });
    assert!(a.success && b.success, "{a:?}\n{b:?}");
    let plateau = |r: &RunResult| r.plug_out.as_ref().and_then(|p| p.fz_plateau_n).unwrap();
    assert!((plateau(&a) - plateau(&b)).abs() < 2.0, "{a:?}\n{b:?}");
}

#[test]
fn a_physics_step_that_does_not_divide_the_robots_cycle_is_refused() {
    // 5⅓ steps to the CB3's 8 ms cycle: the physics would fall behind the controller.
    let mut cfg = RunConfig::new(Mode::Paper);
    cfg.world.physics_dt_s = 1.5e-3;
    let e = run(&Scenario::default(), &cfg, None).unwrap_err();
    assert!(
        e.to_string()
            .contains("must divide the robot's control period"),
        "{e}"
    );
}

#[test]
fn improved_mode_seats_from_the_papers_4_degrees_and_finishes_aligned() {
    let cfg = RunConfig::new(Mode::Improved);
    let r = run(&Scenario::default(), &cfg, None).unwrap();
    assert!(r.success, "{r:?}");
    let a = r.plug_in.final_angle_error_deg.unwrap();
    assert!(a.x.abs() < 0.5 && a.y.abs() < 0.5, "final angles {a:?}");
    assert!(
        r.plug_in.peak_force_n < 100.0,
        "peak {}",
        r.plug_in.peak_force_n
    );
    // Seated first, then the phase waits for the tilt to settle.
    let (seated, end) = (
        r.plug_in.contact_to_seated_s.unwrap(),
        r.plug_in.contact_to_end_s.unwrap(),
    );
    assert!(
        0.0 < seated && seated < end,
        "seated {seated} s, end {end} s"
    );
}

#[test]
fn improved_mode_settles_against_a_stiff_arm_and_car_without_ringing() {
    use teslacharge::evaluation::FT_FRAME_TIME_S;
    use teslacharge::evaluation::run::TracePhase;
    use teslacharge::sim::model::SocketModel;
    // Stiff ends of the plausible ranges (an arm of 40 N/mm, a car of 300 N/mm): pressed
    // against the floor, they are a spring the paper's z admittance rang against through
    // the 8.3 ms link (±9 N at 7 Hz; every attempt timed out or made no progress, 5 of
    // 5). The seated plug's z law yields more slowly and settles.
    let model =
        SocketModel::from_toml("arm_linear_n_per_mm = 40.0\ninlet_axial_n_per_mm = 300.0\n")
            .unwrap();
    let mut cfg = RunConfig::new(Mode::Improved);
    cfg.ft_latency_s = FT_FRAME_TIME_S;
    model.apply(&mut cfg.world);
    let mut trace = Vec::new();
    let r = run(&Scenario::default(), &cfg, Some(&mut trace)).unwrap();
    assert!(r.success && r.plug_in.attempts == 1, "{r:?}");
    // Plug-in ends with the seating press (up to 90.1 N) and its return to F_ref. From
    // the press's peak on, the force falls back without ringing — a ring about F_ref
    // swings past it to the light side (±9 N before the seated z law yielded more
    // slowly) — and its last 0.05 s hold F_ref within 10 %.
    let plug_in: Vec<(f64, f64)> = trace
        .iter()
        .filter(|row| row.phase == TracePhase::PlugIn)
        .map(|row| (row.t_s, row.wrench_c[2]))
        .collect();
    let (peak_at, &(_, peak_n)) = plug_in
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.1.total_cmp(&b.1.1))
        .unwrap();
    assert!(
        (-100.0..-82.0).contains(&peak_n),
        "pressed with {peak_n:.1} N"
    );
    let after: Vec<f64> = plug_in[peak_at..].iter().map(|&(_, f)| f).collect();
    let lightest = after.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        lightest <= -0.9 * 75.6,
        "rang after the press: up to {lightest:.1} N"
    );
    let end_s = plug_in.last().unwrap().0;
    let last: Vec<f64> = plug_in
        .iter()
        .filter(|&&(t, _)| t > end_s - 0.05)
        .map(|&(_, f)| f)
        .collect();
    assert!(
        last.iter().all(|f| (f + 75.6).abs() <= 7.56),
        "F_z over the last 0.05 s: {last:.1?} N"
    );
}

#[test]
fn improved_mode_corrects_10_degrees_on_one_axis_and_3_degrees_of_yaw() {
    let cfg = RunConfig::new(Mode::Improved);
    for s in [
        Scenario {
            angle_x_deg: 10.0,
            angle_y_deg: 0.0,
            ..Scenario::default()
        },
        Scenario {
            angle_x_deg: 0.0,
            angle_y_deg: -10.0,
            ..Scenario::default()
        },
        Scenario {
            yaw_deg: 3.0,
            ..Scenario::default()
        },
    ] {
        let r = run(&s, &cfg, None).unwrap();
        assert!(r.success, "{s:?}: {r:?}");
        let a = r.plug_in.final_angle_error_deg.unwrap();
        assert!(
            a.x.abs() < 0.5 && a.y.abs() < 0.5,
            "{s:?}: final angles {a:?}"
        );
        assert!(r.plug_in.peak_force_n < 100.0, "{s:?}: {r:?}");
    }
}

#[test]
fn improved_mode_seats_within_1_5_s_of_contact_from_10_degrees_in_any_direction_but_the_flat() {
    // Tilted exactly 10°, every 45° around the axis. Towards the flat (θx = +10°) the nose
    // wedges between the cavity's flat and the opposite wall, and the friction on the flat
    // nearly cancels the wedge's torque about the face; that direction seats too, but
    // later (`control::plug` tuning, `inside_tilt`) — it is left out of the time bound, not hidden.
    let cfg = on_assumptions(Mode::Improved);
    for k in 0..8 {
        let (angle_x_deg, angle_y_deg) =
            angles_for_tilt_deg(10.0, f64::from(k) * std::f64::consts::FRAC_PI_4);
        let s = Scenario {
            angle_x_deg,
            angle_y_deg,
            ..Scenario::default()
        };
        let r = run(&s, &cfg, None).unwrap();
        assert!(r.success, "{s:?}: {r:?}");
        let seated_s = r.plug_in.contact_to_seated_s.unwrap();
        if k != 0 {
            assert!(
                seated_s <= 1.5,
                "{s:?}: seated {seated_s:.2} s after contact"
            );
        }
    }
}

#[test]
fn improved_mode_finds_a_socket_beyond_the_chamfer() {
    use teslacharge::control::Positive;
    // 3 mm + 3 mm: 4.2 mm off, more than the 3 mm chamfer and 0.5 mm clearance take up.
    let missed = Scenario {
        angle_x_deg: 0.0,
        angle_y_deg: 0.0,
        offset_mm: [3.0, 3.0],
        ..Scenario::default()
    };
    let with = |cop: bool, spiral: bool| {
        let mut cfg = on_assumptions(Mode::Improved);
        // The search alone: a retry would start again from wherever the face slid to.
        cfg.plug_in_retries = 0;
        if !cop {
            cfg.controller.search.cop_start_m = Positive::new("cop_start_m", 1.0).unwrap();
            cfg.controller.search.cop_full_m = Positive::new("cop_full_m", 2.0).unwrap();
        }
        if !spiral {
            cfg.controller.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
        }
        run(&missed, &cfg, None).unwrap()
    };
    // Each strategy finds it on its own: the centre of pressure says which way the hole
    // is; without it, the spiral sweeps until the depth jumps.
    for (cop, spiral) in [(true, true), (true, false), (false, true)] {
        let r = with(cop, spiral);
        assert!(r.success, "cop {cop}, spiral {spiral}: {r:?}");
    }
    // Without either, the plug stays on the car's body, its face turning to lie on it,
    // and the attempt gives up there once it has turned further than the camera can be
    // off.
    let r = with(false, false);
    assert_eq!(r.failure, Some(FailureReason::TurnedAway), "{r:?}");
}

#[test]
fn from_the_papers_4_degrees_both_modes_seat_on_the_identified_model_not_on_the_assumptions() {
    // The paper's robot run (`evaluation::identify`): on the default model the paper's
    // law, turning about the plug face, seats the plug from 4° on both axes and ends
    // below 2°; so does the improved mode.
    for mode in [Mode::Paper, Mode::Improved] {
        let r = run(&Scenario::default(), &RunConfig::new(mode), None).unwrap();
        assert!(r.success, "{mode:?}: {r:?}");
        let a = r.plug_in.final_angle_error_deg.unwrap();
        assert!(a.x.abs() < 2.0 && a.y.abs() < 2.0, "{mode:?}: {a:?}");
    }
    // On the assumptions, with the rotations centred on the sensor (the reading the
    // identification rejected), the paper's law wedges: in two-point contact the lateral
    // forces that drive its rotations nearly cancel, so it holds F_ref against the wedge
    // until the phase times out; the compliance about the face turns it free.
    let mut at_sensor = on_assumptions(Mode::Paper);
    at_sensor.controller.pivot_behind_face_m =
        teslacharge::control::NonNegative::new("pivot", 0.16).unwrap();
    let mut trace = Vec::new();
    let paper = run(&Scenario::default(), &at_sensor, Some(&mut trace)).unwrap();
    assert_eq!(
        paper.failure,
        Some(FailureReason::PhaseTimeout),
        "{paper:?}"
    );
    // Wedged part-way, pressing with the reference force, with little lateral force left.
    let last = trace.last().unwrap();
    assert!(
        last.depth_mm > 5.0 && last.depth_mm < 30.0,
        "stuck at {} mm",
        last.depth_mm
    );
    assert!(
        (last.wrench_c[2] + 75.6).abs() < 3.0,
        "F_z {}",
        last.wrench_c[2]
    );
    let lateral = last.wrench_c[0].hypot(last.wrench_c[1]);
    let tilt_torque = last.wrench_c[3].hypot(last.wrench_c[4]);
    assert!(
        lateral < 3.0 && tilt_torque > 0.5,
        "F_lat {lateral} N, τ_tilt {tilt_torque} N·m"
    );
    let improved = run(&Scenario::default(), &on_assumptions(Mode::Improved), None).unwrap();
    assert!(improved.success);
}

#[test]
fn a_failed_plug_in_backs_off_and_tries_again_a_bounded_number_of_times() {
    // 4.2 mm off with the spiral and the centre-of-pressure correction both off: every
    // attempt lands beside the mouth and times out.
    use teslacharge::control::Positive;
    let missed = Scenario {
        angle_x_deg: 0.0,
        angle_y_deg: 0.0,
        offset_mm: [3.0, 3.0],
        ..Scenario::default()
    };
    let mut cfg = RunConfig::new(Mode::Improved);
    cfg.controller.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    cfg.controller.search.cop_start_m = Positive::new("cop_start_m", 1.0).unwrap();
    cfg.controller.search.cop_full_m = Positive::new("cop_full_m", 2.0).unwrap();
    cfg.controller.limits.phase_timeout_s = Positive::new("phase_timeout_s", 1.0).unwrap();
    cfg.plug_in_retries = 2;
    let mut trace = Vec::new();
    let r = run(&missed, &cfg, Some(&mut trace)).unwrap();
    assert_eq!(r.failure, Some(FailureReason::PhaseTimeout));
    assert_eq!(r.plug_in.attempts, 3, "{r:?}");
    assert!(
        r.plug_in.duration_s > 3.0,
        "three 1 s attempts: {}",
        r.plug_in.duration_s
    );
    // Between attempts the plug was really backed out of contact to the standoff.
    let out_between = trace
        .windows(2)
        .filter(|w| w[1].t_s - w[0].t_s > 0.1 && w[1].depth_measured_mm < -7.0)
        .count();
    assert_eq!(out_between, 2, "two back-offs between three attempts");
}

#[test]
fn a_retry_starts_from_the_estimated_orientation_not_the_one_the_failed_attempt_turned_to() {
    // A face 4.4 mm towards the flat and tilted 7°: its rim rests on the chamfer at one
    // side of the mouth, and the push on the rim turns the tilt compliance the wrong way
    // (θx −7° → −12°), which wedges the plug. The retry turns back to the estimate's
    // orientation, keeps the sideways position the attempt slid to, and seats. (A
    // regression scenario: trial 96 of `sim batch --trials 1000 --max-offset-mm 5
    // --max-yaw-deg 3 --seed 1`; if tuning ever seats it at the first attempt, pick another.)
    let wedged = Scenario {
        angle_x_deg: -6.975_990_248_040_453,
        angle_y_deg: -3.865_780_629_083_444,
        yaw_deg: -1.251_210_915_771_879_2,
        offset_mm: [-0.143_029_675_885_797_4, -4.415_991_705_027_493],
        seed: 11_400_714_819_323_198_581,
    };
    let mut trace = Vec::new();
    let r = run(&wedged, &on_assumptions(Mode::Improved), Some(&mut trace)).unwrap();
    assert!(r.success, "{r:?}");
    assert!(r.plug_in.attempts >= 2, "{r:?}");
    // The first gap in the trace is the back-off and the re-approach between attempts.
    let gap = trace
        .windows(2)
        .position(|w| w[1].t_s - w[0].t_s > 0.1)
        .expect("a back-off between attempts");
    let (start, end_of_first, start_of_second) = (&trace[0], &trace[gap], &trace[gap + 1]);
    assert!(
        (end_of_first.theta_x_deg - start.theta_x_deg).abs() > 3.0,
        "the first attempt turned: {} → {}",
        start.theta_x_deg,
        end_of_first.theta_x_deg
    );
    for (a, b) in [
        (start.theta_x_deg, start_of_second.theta_x_deg),
        (start.theta_y_deg, start_of_second.theta_y_deg),
        (start.yaw_deg, start_of_second.yaw_deg),
    ] {
        assert!((a - b).abs() < 0.1, "retried from {b}°, started from {a}°");
    }
    // Sideways it starts where the first attempt had slid to, not where it began.
    let slid = (start_of_second.y_mm - start.y_mm).abs();
    assert!(
        slid > 1.0,
        "kept the slide: {} → {} mm",
        start.y_mm,
        start_of_second.y_mm
    );
}

/// Trial 786 of `sim batch --trials 1000 --max-offset-mm 5 --max-yaw-deg 3 --seed 3`:
/// tilted 9.8° about x with 2.8° of yaw and 4.6 mm off, it wedges from the estimate's
/// orientation.
fn wedged_from_the_estimate() -> Scenario {
    Scenario {
        angle_x_deg: -9.754_381_235_652_737,
        angle_y_deg: 0.372_157_194_771_443_05,
        yaw_deg: 2.833_603_579_586_805_3,
        offset_mm: [-3.661_756_227_440_424_7, 2.750_691_509_476_953],
        seed: 15_755_400_384_260_044_625,
    }
}

#[test]
fn a_second_retry_turns_past_the_estimate_against_the_turn_that_failed_from_it() {
    // Tilted 9.8° about x with 2.8° of yaw and 4.6 mm off: from the estimate's
    // orientation the push on the rim turns θx further the wrong way (by about 3°) and the
    // plug wedges, at the first attempt and again at the first retry. The second retry
    // turns as far past the estimate as that attempt had turned away (at most
    // `MAX_COUNTER_TURN_RAD`), and it or a later one seats. (If tuning ever seats it
    // sooner, pick another: the improved mode's `inside_tilt` (`server/control/plug/tuning.rs`) seated the earlier
    // one, trial 566 of seed 2, not at all.)
    let wedged = wedged_from_the_estimate();
    let mut from_the_estimate_only = on_assumptions(Mode::Improved);
    from_the_estimate_only.plug_in_retries = 1;
    let r = run(&wedged, &from_the_estimate_only, None).unwrap();
    assert!(!r.success, "seated from the estimate: {r:?}");

    let mut trace = Vec::new();
    let r = run(&wedged, &on_assumptions(Mode::Improved), Some(&mut trace)).unwrap();
    assert!(r.success, "{r:?}");
    assert!(r.plug_in.attempts >= 3, "{r:?}");
    // The gaps in the trace are the back-offs and re-approaches between attempts.
    let gaps: Vec<_> = trace
        .windows(2)
        .enumerate()
        .filter(|(_, w)| w[1].t_s - w[0].t_s > 0.1)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(
        gaps.len() + 1,
        r.plug_in.attempts as usize,
        "a gap per retry"
    );
    let start = &trace[0];
    let (end_of_second, start_of_third) = (&trace[gaps[1]], &trace[gaps[1] + 1]);
    // θx against the true socket: the estimate's is the first attempt's start.
    let turned = end_of_second.theta_x_deg - start.theta_x_deg;
    let countered = start_of_third.theta_x_deg - start.theta_x_deg;
    assert!(turned < -1.0, "the second attempt turned θx by {turned}°");
    assert!(
        countered > 1.0 && countered <= MAX_COUNTER_TURN_RAD.to_degrees() + 0.1,
        "the third attempt started {countered}° past the estimate"
    );
    // Contact-to-seated counts from the first attempt's contact: the failed attempts and
    // the back-offs are part of the time the charge took.
    let first_contact_s = trace
        .iter()
        .find(|t| t.contacts > 0)
        .expect("a contact")
        .t_s;
    let seated_s = r.plug_in.contact_to_seated_s.expect("seated");
    assert!(
        seated_s > start_of_third.t_s - first_contact_s,
        "contact-to-seated {seated_s:.2} s, the third attempt began {:.2} s after contact",
        start_of_third.t_s - first_contact_s
    );
}

#[test]
fn a_wedged_attempt_gives_up_long_before_its_time_budget() {
    // The first attempt of the second-retry scenario above wedges at the mouth: it stops going
    // deeper, and gives up on that instead of holding the force for the whole budget.
    let wedged = wedged_from_the_estimate();
    let mut once = on_assumptions(Mode::Improved);
    once.plug_in_retries = 0;
    let r = run(&wedged, &once, None).unwrap();
    assert_eq!(r.failure, Some(FailureReason::NoProgress), "{r:?}");
    let budget_s = once.controller.limits.phase_timeout_s.get();
    assert!(r.plug_in.duration_s < 0.6 * budget_s, "{r:?}");
    assert!(
        r.failure_detail
            .as_deref()
            .is_some_and(|d| d.contains("no progress")),
        "{r:?}"
    );
}

#[test]
fn a_physics_step_too_long_for_its_integrator_is_refused_by_name() {
    let with = |integrator, dt_s| {
        let mut cfg = RunConfig::new(Mode::Paper);
        cfg.world.integrator = integrator;
        cfg.world.physics_dt_s = dt_s;
        run(&aligned(), &cfg, None)
    };
    // The explicit step is unstable long before 1 ms (sim::world docs); the implicit one
    // is stable at 2 ms but no longer converged.
    let too_long = with(Integrator::SemiImplicitEuler, 1.5e-3).unwrap_err();
    assert!(too_long.to_string().contains("physics_dt_s"), "{too_long}");
    assert!(with(Integrator::LinearlyImplicitEuler, 1.6e-3).is_ok());
    let too_long = with(Integrator::LinearlyImplicitEuler, 3e-3).unwrap_err();
    assert!(too_long.to_string().contains("2 ms"), "{too_long}");
    assert!(with(Integrator::LinearlyImplicitEuler, 0.0).is_err());
}

#[test]
fn a_car_parked_at_a_calibrated_station_meets_the_plug_where_sim_run_starts_it() {
    use nalgebra::Translation3;
    use teslacharge::bay::{estimated_socket, start_pose, true_socket};
    use teslacharge::frames::Pose;
    use teslacharge::sim::robot::Ur10;
    use teslacharge::sim::world::World;

    // `sim run`: the world is built around the scenario's socket with the plug hanging
    // at the pre-insertion pose (the arm started higher by the sag).
    let cfg = WorldConfig::default();
    let estimate = estimated_socket();
    let scenario = Scenario::default();
    let truth = true_socket(&estimate, &scenario);
    let start = start_pose(&estimate, 0.008);
    let built = World::new(cfg.clone(), truth, &start, 1).unwrap().truth();

    // A station: the car parks later, with the robot's kinematic TCP put at the
    // pre-insertion pose (as the supervisor's move does) and the charger settled there.
    let settled_station = || {
        let elsewhere = Pose::from_isometry(truth.isometry() * Translation3::new(0.0, 0.0, 0.2));
        let mut world = World::new(cfg.clone(), elsewhere, &start, 1).unwrap();
        let tcp = cfg.flange_from_sensor.then(&cfg.sensor_from_charger);
        let q = world.robot().q_rad();
        *world.robot_mut() = Ur10::at_pose(cfg.robot, tcp, &start, q).unwrap();
        world.advance(1.0, &mut Vec::new());
        world
    };
    let from_built = |world: &World| {
        let d =
            built.socket_from_plug.isometry().inverse() * world.truth().socket_from_plug.isometry();
        (
            d.translation.vector.norm() * 1e3,
            d.rotation.angle().to_degrees(),
        )
    };

    // Parked as the camera saw it, the plug hangs about a millimetre low…
    let mut uncalibrated = settled_station();
    uncalibrated.park_socket(truth).unwrap();
    let (mm, _) = from_built(&uncalibrated);
    assert!(mm > 0.5, "uncalibrated, the plug is only {mm:.3} mm off");

    // …parked by a station calibrated with the charger mounted, it meets the socket where
    // `sim run` starts it: the static sag the park shifts by is the one the dynamics
    // settle to.
    let mut calibrated = settled_station();
    calibrated.park_socket_calibrated(truth, &start).unwrap();
    let (mm, deg) = from_built(&calibrated);
    assert!(
        mm < 0.02 && deg < 0.005,
        "the plug {mm:.3} mm and {deg:.4}° from where sim run starts it"
    );
}

#[test]
fn the_control_pilot_makes_last_and_breaks_first_with_a_margin_before_the_power_pins() {
    use teslacharge::evaluation::FT_FRAME_TIME_S;
    use teslacharge::evaluation::run::TracePhase;
    // The improved mode on the default model from the paper's 4°, the real FT link.
    let mut cfg = RunConfig::new(Mode::Improved);
    cfg.ft_latency_s = FT_FRAME_TIME_S;
    let mut trace = Vec::new();
    let r = run(&Scenario::default(), &cfg, Some(&mut trace)).unwrap();
    assert!(r.success, "{r:?}");

    // Plugging in, every contact is made by the end.
    let plug_in: Vec<_> = trace
        .iter()
        .filter(|row| row.phase == TracePhase::PlugIn)
        .collect();
    let first = |rows: &[&TraceRow], made: &dyn Fn(&TraceRow) -> bool| {
        rows.iter()
            .position(|row| made(row))
            .expect("made at some point")
    };
    let (pe_at, power_at, pp_at, cp_at) = (
        first(&plug_in, &|row| row.pins_made.pe),
        first(&plug_in, &|row| row.pins_made.power),
        first(&plug_in, &|row| row.pins_made.pp),
        first(&plug_in, &|row| row.pins_made.cp),
    );
    // PE first and CP last, as the standard requires (a tilted plug may make PP before
    // its far power pin).
    assert!(
        pe_at <= power_at.min(pp_at) && cp_at >= power_at.max(pp_at),
        "make order (cycle): PE {pe_at}, power {power_at}, PP {pp_at}, CP {cp_at}"
    );
    let last = plug_in.last().unwrap().pins_made;
    assert!(last.pe && last.power && last.pp && last.cp, "{last:?}");

    // Plugging out, CP breaks first; the power pins break later, a margin of depth and
    // time in which the EVSE has already seen state A and opened its contactor.
    let plug_out: Vec<_> = trace
        .iter()
        .filter(|row| row.phase == TracePhase::PlugOut)
        .collect();
    let cp_break = first(&plug_out, &|row| !row.pins_made.cp);
    let power_break = first(&plug_out, &|row| !row.pins_made.power);
    let pp_break = first(&plug_out, &|row| !row.pins_made.pp);
    assert!(
        cp_break < pp_break.min(power_break),
        "break order (cycle): CP {cp_break}, PP {pp_break}, power {power_break}"
    );
    let margin_mm = plug_out[cp_break].depth_mm - plug_out[power_break].depth_mm;
    let margin_ms = (plug_out[power_break].t_s - plug_out[cp_break].t_s) * 1e3;
    // The default model's engagement depths differ by 4.1 mm (CP 18.4 mm, power 14.3
    // mm); at the plug-out's speed that is tens of milliseconds.
    assert!(
        margin_mm > 3.0 && margin_ms > 40.0,
        "CP breaks {margin_mm:.2} mm and {margin_ms:.0} ms before the power pins"
    );
}
