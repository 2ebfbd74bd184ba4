//! The plug controller's unit and property tests.

use super::tuning::IMPROVED;
use super::*;
use crate::control::{PlugParams, Positive};
use proptest::prelude::*;

fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench<Charger> {
    Wrench::new(Vector3::from(f), Vector3::from(t))
}

fn input(f: [f64; 3], depth_m: f64) -> ControlInput {
    ControlInput {
        wrench_c: wrench(f, [0.0; 3]),
        depth_m,
    }
}

/// A one-axis toy socket for testing the z laws: an ideal velocity-controlled robot
/// (its flange integrates the command), an arm spring between flange and plug, Coulomb
/// resistance while the plug slides inside the socket, and a wall (the latch) at full
/// depth. The plug is massless: it moves only when the spring beats the resistance.
/// Plugging out, the latch holds until `latch_n` is exceeded. The resistance is the
/// sleeves' grip, acting where the improved mode takes their centre to be
/// (`IMPROVED.grip_centre`): its moment about the face is the one torque the toy has.
struct ToySocket {
    flange_m: f64,
    last_v_m_s: f64,
    plug_m: f64,
    arm_stiffness_n_m: f64,
    resistance_n: f64,
    latch_n: f64,
    depth_m: f64,
}

impl ToySocket {
    fn new(start_m: f64, resistance_n: f64) -> Self {
        Self {
            flange_m: start_m,
            last_v_m_s: 0.0,
            plug_m: start_m,
            arm_stiffness_n_m: 20_000.0,
            resistance_n,
            latch_n: 50.0,
            depth_m: 0.0348,
        }
    }

    /// Ramps the flange from the last commanded speed to `v` over `dt`, settles the
    /// plug, and returns F_z on the charger.
    fn advance(&mut self, v_m_s: f64, dt_s: f64) -> f64 {
        self.flange_m += 0.5 * (self.last_v_m_s + v_m_s) * dt_s;
        self.last_v_m_s = v_m_s;
        let push = self.arm_stiffness_n_m * (self.flange_m - self.plug_m);
        let inside = self.plug_m > 0.0 || (self.plug_m >= 0.0 && push > 0.0);
        let seated = self.plug_m >= self.depth_m - 1e-12;
        let hold = if !inside {
            0.0
        } else if seated && push < 0.0 {
            self.latch_n.max(self.resistance_n)
        } else {
            self.resistance_n
        };
        if push > hold {
            // Slides in until the spring force equals the resistance, or hits the wall.
            self.plug_m = (self.flange_m - hold / self.arm_stiffness_n_m).min(self.depth_m);
        } else if push < -hold {
            self.plug_m = self.flange_m + hold / self.arm_stiffness_n_m;
        }
        // The reaction on the charger opposes the arm's push.
        -self.arm_stiffness_n_m * (self.flange_m - self.plug_m)
    }

    /// The wrench on the charger for a reaction `f_z`: the sleeves carry as much of it as
    /// they grip (the rest is the floor's or the latch's, on the axis), at their centre.
    fn wrench(&self, f_z: f64) -> Wrench<Charger> {
        let inside = self.plug_m > 0.0;
        let sleeves_n = if inside {
            f_z.clamp(-self.resistance_n, self.resistance_n)
        } else {
            0.0
        };
        wrench(
            [0.0, 0.0, f_z],
            [IMPROVED.grip_centre.y_m * sleeves_n, 0.0, 0.0],
        )
    }
}

/// Runs a phase against the toy socket; returns (done?, F_z samples, final depth).
fn run_phase(
    mode: Mode,
    phase: Phase,
    socket: &mut ToySocket,
    rate_hz: f64,
) -> (bool, Vec<f64>, f64) {
    let dt = 1.0 / rate_hz;
    let mut cfg = ControllerConfig::paper(mode);
    cfg.limits.phase_timeout_s = Positive::new("t", 5.0).unwrap();
    let mut ctl = PlugController::new(cfg, phase, socket.flange_m).unwrap();
    let mut f_z = socket.advance(0.0, dt);
    let mut forces = Vec::new();
    loop {
        let measured = ControlInput {
            wrench_c: socket.wrench(f_z),
            depth_m: socket.flange_m,
        };
        match ctl.step(&measured, dt) {
            Ok(out) => {
                forces.push(f_z);
                if out.status == PhaseStatus::Done {
                    return (true, forces, socket.plug_m);
                }
                f_z = socket.advance(out.twist_c.linear_m_s.z, dt);
            }
            Err(ControlFault::PhaseTimeout { .. }) => return (false, forces, socket.plug_m),
            Err(e) => panic!("unexpected fault {e}"),
        }
    }
}

#[test]
fn reference_force_follows_the_phase() {
    let cfg = ControllerConfig::paper(Mode::Paper);
    let f = cfg.params.f_ref_n.get();
    let plug_in = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let plug_out = PlugController::new(cfg, Phase::PlugOut, 0.0348).unwrap();
    assert!((plug_in.f_ref_z_n() + f).abs() < 1e-12);
    assert!((plug_out.f_ref_z_n() - f).abs() < 1e-12);
}

#[test]
fn paper_mode_seats_and_holds_the_reference_force() {
    for rate in [125.0, 500.0] {
        let mut socket = ToySocket::new(-0.002, 40.0);
        let (done, forces, depth) = run_phase(Mode::Paper, Phase::PlugIn, &mut socket, rate);
        assert!(done, "{rate} Hz: plug-in did not finish");
        assert!((depth - 0.0348).abs() < 1e-9, "{rate} Hz: depth {depth}");
        let last = *forces.last().unwrap();
        assert!((last + 75.6).abs() < 0.15 * 75.6, "{rate} Hz: F_z {last}");
        // Force tracking pushes no harder than the reference plus what it takes to
        // stop: hitting the wall at v with the arm spring k and the deceleration limit
        // a, the flange runs on by v²/(2a), adding k·v²/(2a).
        let l = Limits::default();
        let (v, a) = (l.max_linear_speed_m_s.get(), l.max_linear_accel_m_s2.get());
        let bound = 75.6 + socket.arm_stiffness_n_m * v * v / (2.0 * a);
        let peak = forces.iter().copied().fold(0.0_f64, f64::min);
        assert!(peak > -bound, "{rate} Hz: peak {peak}, bound {bound}");
    }
}

#[test]
fn literal_mode_stalls_short_of_the_depth() {
    // The literal spring balances the 40 N resistance near (75.6 - 40)/K ≈ 16 mm of
    // flange travel, the plug 2 mm behind on the arm spring; it stops a little earlier
    // when the plug sticks while the model decelerates.
    let mut socket = ToySocket::new(0.0, 40.0);
    let (done, forces, depth) = run_phase(Mode::Literal, Phase::PlugIn, &mut socket, 500.0);
    assert!(!done, "literal mode seated");
    let k = PlugParams::paper().z.k();
    let sliding = (75.6 - 40.0) / k - 40.0 / socket.arm_stiffness_n_m;
    assert!(
        depth < sliding + 1e-4 && depth > 0.5 * sliding,
        "plug stalled at {depth}"
    );
    assert!(depth < 0.0348 - 0.015);
    // At rest it sits where the literal law puts its equilibrium: F_z = F_ref,z + K z.
    let f_end = *forces.last().unwrap();
    let f_equilibrium = -75.6 + k * socket.flange_m;
    assert!(
        (f_end - f_equilibrium).abs() < 0.5,
        "{f_end} vs {f_equilibrium}"
    );
}

#[test]
fn paper_mode_plugs_out_through_the_latch() {
    let mut socket = ToySocket::new(0.0348, 30.0);
    let (done, forces, depth) = run_phase(Mode::Paper, Phase::PlugOut, &mut socket, 500.0);
    assert!(done, "plug-out did not finish");
    assert!(depth <= -0.002, "depth {depth}");
    // Pulling, F_z is positive, and it had to reach the latch force.
    let peak = forces.iter().copied().fold(0.0_f64, f64::max);
    assert!((50.0..1.1 * 75.6).contains(&peak), "peak {peak}");
}

#[test]
fn lateral_forces_drive_the_paired_rotations_only() {
    let cfg = ControllerConfig::paper(Mode::Paper);
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    // F_z at the reference: no insertion motion; lateral forces only.
    let out = ctl.step(&input([0.0, 10.0, -75.6], 0.0), 0.002).unwrap();
    assert!(
        out.twist_c.angular_rad_s.x < 0.0,
        "σ_x = −1: F_y > 0 turns about −x"
    );
    assert!(out.twist_c.angular_rad_s.y.abs() < 1e-15);
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let out = ctl.step(&input([10.0, 0.0, -75.6], 0.0), 0.002).unwrap();
    assert!(
        out.twist_c.angular_rad_s.y > 0.0,
        "σ_y = +1: F_x > 0 turns about +y"
    );
    assert!(out.twist_c.angular_rad_s.x.abs() < 1e-15);
    // About the pivot only ω_x, ω_y, v_z move; at the face the turn adds ω × (0, 0, L).
    let t = out.twist_c;
    let lever = cfg.pivot_behind_face_m.get();
    assert!((t.linear_m_s.x - t.angular_rad_s.y * lever).abs() < 1e-15);
    assert!((t.linear_m_s.y + t.angular_rad_s.x * lever).abs() < 1e-15);
    assert!(t.angular_rad_s.z.abs() < f64::MIN_POSITIVE);
}

#[test]
fn rotation_reaches_the_static_compliance() {
    // A steady 20 N of F_x turns the charger by K_w,y · 20 N about y.
    let cfg = ControllerConfig::paper(Mode::Paper);
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let mut out = None;
    for _ in 0..1000 {
        out = Some(ctl.step(&input([20.0, 0.0, -75.6], 0.0), 0.002).unwrap());
    }
    let theta = out.unwrap().terms.theta_y_rad;
    let expected = cfg.params.rot_y.kw() * 20.0;
    assert!(
        (theta / expected - 1.0).abs() < 1e-6,
        "{theta} vs {expected}"
    );
}

#[test]
fn faults_name_the_axis_the_value_and_the_limit() {
    let cfg = ControllerConfig::paper(Mode::Paper);
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let err = ctl
        .step(&input([0.0, 0.0, -130.0], 0.0), 0.002)
        .unwrap_err();
    assert_eq!(
        err,
        ControlFault::ForceLimit {
            axis: WrenchAxis::Fz,
            measured_n: -130.0,
            limit_n: 120.0
        }
    );
    assert_eq!(
        err.to_string(),
        "force Fz = -130.0 N exceeds the limit of ±120.0 N"
    );
    let twisted = ControlInput {
        wrench_c: wrench([0.0; 3], [0.0, 13.0, 0.0]),
        depth_m: 0.0,
    };
    assert!(matches!(
        ctl.step(&twisted, 0.002),
        Err(ControlFault::TorqueLimit {
            axis: WrenchAxis::Ty,
            ..
        })
    ));
    assert!(matches!(
        ctl.step(&input([f64::NAN, 0.0, 0.0], 0.0), 0.002),
        Err(ControlFault::NonFiniteInput { field: "Fx", .. })
    ));
    assert!(matches!(
        ctl.step(&input([0.0; 3], f64::INFINITY), 0.002),
        Err(ControlFault::NonFiniteInput {
            field: "depth_m",
            ..
        })
    ));
    for dt in [0.0, -0.001, 0.2, f64::NAN] {
        assert!(matches!(
            ctl.step(&input([0.0; 3], 0.0), dt),
            Err(ControlFault::BadStep { .. })
        ));
    }
    assert!(PlugController::new(cfg, Phase::PlugIn, f64::NAN).is_err());
}

#[test]
fn a_faulted_step_leaves_the_state_alone() {
    let cfg = ControllerConfig::paper(Mode::Paper);
    let mut a = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let mut b = a.clone();
    let _ = a.step(&input([0.0, 0.0, -500.0], 0.0), 0.002);
    let out_a = a.step(&input([3.0, -4.0, -10.0], 0.0), 0.002).unwrap();
    let out_b = b.step(&input([3.0, -4.0, -10.0], 0.0), 0.002).unwrap();
    assert_eq!(out_a, out_b);
}

#[test]
fn after_a_halt_the_command_ramps_up_again_from_rest() {
    // In free air plugging in, every mode drives the plug forward at the speed limit.
    for mode in [Mode::Paper, Mode::Improved] {
        let cfg = ControllerConfig::paper(mode);
        let dt = 0.008;
        let max_step = cfg.limits.max_linear_accel_m_s2.get() * dt;
        let mut ctl = PlugController::new(cfg, Phase::PlugIn, -0.008).unwrap();
        let free = input([0.0; 3], -0.008);
        let mut v = 0.0;
        for _ in 0..10 {
            v = ctl.step(&free, dt).unwrap().twist_c.linear_m_s.z;
        }
        assert!(v > 2.0 * max_step, "{mode:?}: {v}");
        // The loop stopped the arm: the next command starts from rest, one step of the
        // acceleration limit, not from the speed before.
        ctl.halted();
        let after = ctl.step(&free, dt).unwrap().twist_c.linear_m_s.z;
        assert!(
            after > 0.0 && after <= max_step * (1.0 + 1e-9),
            "{mode:?}: {after}"
        );
    }
}

#[test]
fn phase_times_out() {
    let mut cfg = ControllerConfig::paper(Mode::Paper);
    cfg.limits.phase_timeout_s = Positive::new("t", 0.1).unwrap();
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let mut fault = None;
    for _ in 0..100 {
        if let Err(e) = ctl.step(&input([0.0; 3], 0.0), 0.002) {
            fault = Some(e);
            break;
        }
    }
    match fault {
        Some(ControlFault::PhaseTimeout {
            phase: Phase::PlugIn,
            elapsed_s,
            budget_s,
        }) => assert!(elapsed_s > budget_s && elapsed_s < budget_s + 0.0021),
        other => panic!("expected a timeout, got {other:?}"),
    }
}

#[test]
fn done_means_a_zero_command() {
    let cfg = ControllerConfig::paper(Mode::Paper);
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0348).unwrap();
    let seated = input([0.0, 0.0, -75.6], 0.0348);
    let mut steps = 0;
    let out = loop {
        let out = ctl.step(&seated, 0.002).unwrap();
        steps += 1;
        if out.status == PhaseStatus::Done {
            break out;
        }
        assert!(steps < 100, "never done");
    };
    assert_eq!(out.twist_c, Twist::zero());
    // 50 ms hold at 2 ms per step.
    assert_eq!(steps, 25);
}

#[test]
fn improved_mode_yields_to_forces_and_torques_about_the_face() {
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    // Held at the reference force without moving, the plug would count as blocked and
    // start a spiral search (tested in `search`); here only the compliance is measured.
    cfg.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let w = ControlInput {
        wrench_c: wrench([5.0, -3.0, -75.6], [0.4, -0.2, 0.1]),
        depth_m: 0.0,
    };
    let mut out = ctl.step(&w, 0.002).unwrap();
    for _ in 0..200 {
        out = ctl.step(&w, 0.002).unwrap();
    }
    let (v, omega) = (out.twist_c.linear_m_s, out.twist_c.angular_rad_s);
    // Settled at u/D on every axis, each with the sign of its force or torque.
    let c = cfg.compliance;
    assert!((v.x - 5.0 / c.lateral.d.get()).abs() < 1e-9, "{v:?}");
    assert!((v.y + 3.0 / c.lateral.d.get()).abs() < 1e-9);
    assert!((omega.x - 0.4 / c.tilt.d.get()).abs() < 1e-9, "{omega:?}");
    assert!((omega.y + 0.2 / c.tilt.d.get()).abs() < 1e-9);
    assert!((omega.z - 0.1 / c.yaw.d.get()).abs() < 1e-9);
    // F_z at the reference: no insertion motion.
    assert!(v.z.abs() < 1e-9);
}

/// A steady torque on a plug held at `depth_m` turns it; how the plug-in gives up, if it
/// does.
fn turned_away_at(depth_m: f64) -> Option<ControlFault> {
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    cfg.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, depth_m).unwrap();
    let w = ControlInput {
        wrench_c: wrench([0.0, 0.0, ctl.f_ref_z_n()], [0.5, 0.0, 0.0]),
        depth_m,
    };
    // 2.9 s at 2 ms: within the no-progress window (3 s); the tilt's speed limit
    // while pressing (0.1 rad/s) turns it 15° in 2.6 s.
    for _ in 0..1450 {
        if let Err(e) = ctl.step(&w, 0.002) {
            return Some(e);
        }
    }
    None
}

#[test]
fn an_improved_plug_in_that_turns_further_than_the_camera_can_be_off_gives_up() {
    match turned_away_at(0.004) {
        Some(ControlFault::TurnedAway {
            turned_deg,
            limit_deg,
            depth_mm,
        }) => {
            assert!((limit_deg - 15.0).abs() < 1e-9);
            assert!(
                turned_deg > limit_deg && turned_deg < limit_deg + 0.1,
                "{turned_deg}"
            );
            assert!((depth_mm - 4.0).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    // In the cavity the same turn is the pins' and sleeves' business, not a wrong turn.
    assert!(turned_away_at(0.025).is_none());
}

#[test]
fn improved_mode_yaws_more_slowly_once_the_pins_are_in_their_sleeves() {
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    cfg.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    let yaw_rate = |depth_m: f64| {
        let mut ctl = PlugController::new(cfg, Phase::PlugIn, depth_m).unwrap();
        let w = ControlInput {
            wrench_c: wrench([0.0, 0.0, -75.6], [0.0, 0.0, 0.1]),
            depth_m,
        };
        let mut out = ctl.step(&w, 0.002).unwrap();
        for _ in 0..200 {
            out = ctl.step(&w, 0.002).unwrap();
        }
        out.twist_c.angular_rad_s.z
    };
    let (before, pinned) = (
        IMPROVED.pinned_yaw.depth_m - 1e-3,
        IMPROVED.pinned_yaw.depth_m + 1e-3,
    );
    let full = 0.1 / cfg.compliance.yaw.d.get();
    assert!((yaw_rate(before) - full).abs() < 1e-9);
    assert!((yaw_rate(pinned) - IMPROVED.pinned_yaw.gain * full).abs() < 1e-9);
}

/// The search's, the slide's and the sweep's velocities are added to the sideways
/// admittance's output; the anti-windup must not take them into the admittance's state,
/// where each step would add them again (the spiral then ran 3× its speed at 125 Hz,
/// and at the sideways speed limit at 500 Hz).
#[test]
fn the_spiral_search_moves_at_its_own_speed_at_either_control_rate() {
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    // Below the sideways speed limit (the default spiral runs at it), where a spiral
    // integrated by the admittance would run faster.
    cfg.search.speed_m_s = Positive::new("speed_m_s", 0.02).unwrap();
    let s = cfg.search;
    // Spiralling outwards, before it reaches its largest radius (the path there is
    // π r² / pitch long), and within the no-progress window (3 s), which would end the
    // attempt.
    let outwards_s =
        std::f64::consts::PI * s.max_radius_m.get().powi(2) / s.pitch_m.get() / s.speed_m_s.get();
    let run_s = (s.trigger_s.get() + 0.9 * outwards_s).min(2.9);
    for dt in [0.008, 0.002] {
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let steps = (run_s / dt) as usize;
        let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
        // Blocked at the mouth: the reference force, no sideways force, no torque.
        let blocked = input([0.0, 0.0, ctl.f_ref_z_n()], 0.0);
        let mut speeds = Vec::new();
        for _ in 0..steps {
            let out = ctl.step(&blocked, dt).unwrap();
            if out.terms.searching {
                speeds.push(out.twist_c.linear_m_s.xy().norm());
            }
        }
        let last = &speeds[speeds.len() / 2..];
        assert!(!last.is_empty(), "the search started at {dt} s");
        let v = cfg.search.speed_m_s.get();
        assert!(
            last.iter().all(|s| (s - v).abs() < 0.01 * v),
            "at {dt} s: {:?}",
            &last[..5]
        );
    }
}

#[test]
fn improved_mode_sweeps_off_the_cavity_wall_once_its_push_has_let_go() {
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    cfg.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    let c = IMPROVED.wall_centring;
    let dt = 0.002;
    // The sideways travel (m, along the push) of a plug-in held at `depth_m` whose nose
    // the wall pushes along −y, twice, each push let go of.
    let travel = |phase: Phase, depth_m: f64| {
        let mut ctl = PlugController::new(cfg, phase, depth_m).unwrap();
        let f_z = ctl.f_ref_z_n();
        let (mut along, mut across) = (0.0, 0.0);
        for _ in 0..2 {
            for (push_n, steps) in [(2.0 * c.wall_force_n, 25), (0.0, 250)] {
                for _ in 0..steps {
                    let out = ctl.step(&input([0.0, -push_n, f_z], depth_m), dt).unwrap();
                    along -= out.twist_c.linear_m_s.y * dt;
                    across += out.twist_c.linear_m_s.x.abs() * dt;
                }
            }
        }
        assert!(across < 1e-12, "{across}");
        along
    };
    // At the mouth the pushes only slide the nose with the compliance…
    let compliance_m = travel(Phase::PlugIn, c.from_depth_m - 2e-3);
    assert!(compliance_m > 0.0);
    // …in the cavity it sweeps on by the travel, once however often the wall pushes (to
    // within what the acceleration limit's ramps at its start and end add or take)…
    let in_cavity_m = travel(Phase::PlugIn, c.from_depth_m + 3e-3);
    assert!(
        (in_cavity_m - compliance_m - c.travel_m).abs() < 0.02 * c.travel_m,
        "{in_cavity_m} against {compliance_m}"
    );
    // …and never when seated or plugging out.
    let depth = cfg.params.depth_m.get();
    assert!((travel(Phase::PlugIn, depth) - compliance_m).abs() < 1e-9);
    assert!((travel(Phase::PlugOut, c.from_depth_m + 3e-3) - compliance_m).abs() < 1e-9);
}

#[test]
fn improved_mode_tilts_about_the_sleeves_centre_of_grip_once_the_pins_are_in() {
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    cfg.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    // The push at F_ref acting at the grip's centre: its moment about the face centre.
    let g = IMPROVED.grip_centre;
    let grip_nm = g.y_m * -75.6;
    assert!(grip_nm > 0.2, "{grip_nm}");
    let tilt_rate = |depth_m: f64| {
        let mut ctl = PlugController::new(cfg, Phase::PlugIn, depth_m).unwrap();
        let w = ControlInput {
            wrench_c: wrench([0.0, 0.0, -75.6], [grip_nm, 0.0, 0.0]),
            depth_m,
        };
        let mut out = ctl.step(&w, 0.002).unwrap();
        for _ in 0..200 {
            out = ctl.step(&w, 0.002).unwrap();
        }
        out.twist_c.angular_rad_s.x
    };
    let d = cfg.compliance.tilt.d.get();
    // Before the first pin, the moment is a contact's and the plug turns with it…
    let before = g.from_depth_m - 5e-3;
    assert!(before < IMPROVED.inside_tilt.depth_m);
    assert!((tilt_rate(before) - grip_nm / d).abs() < 1e-9);
    // …half-way through the sleeves' engagement half its moment is left, turned at the
    // inside gain…
    let half = 0.5 * (g.from_depth_m + g.full_depth_m);
    let expected = IMPROVED.inside_tilt.gain * 0.5 * grip_nm / d;
    assert!(
        (tilt_rate(half) - expected).abs() < 1e-9,
        "{}",
        tilt_rate(half)
    );
    // …and with every sleeve gripping, the sleeves' own moment turns it not at all,
    // seated too: the sleeves stay loaded when the plug stops, the floor takes the rest.
    let gripped = g.full_depth_m + 2e-3;
    assert!(tilt_rate(gripped).abs() < 1e-9, "{}", tilt_rate(gripped));
    assert!(tilt_rate(cfg.params.depth_m.get()).abs() < 1e-9);
}

#[test]
fn improved_plug_in_ends_only_once_the_tilt_torque_has_settled() {
    let cfg = ControllerConfig::paper(Mode::Improved);
    let depth = cfg.params.depth_m.get();
    let seated = |torque_nm: [f64; 3]| ControlInput {
        wrench_c: wrench([0.0, 0.0, -75.6], torque_nm),
        depth_m: depth,
    };
    // A second: long enough for the seating press (about 0.6 s) and the hold.
    let steps = |ctl: &mut PlugController, input: &ControlInput| {
        (0..500).any(|_| ctl.step(input, 0.002).unwrap().status == PhaseStatus::Done)
    };
    // Seated, the torque that counts is about the sleeves' centre of grip: the sleeves
    // of an aligned plug pushed at F_ref hold it there, and the face centre reads their
    // moment.
    let grip_nm = IMPROVED.grip_centre.y_m * -75.6;
    // Seated at the reference force but still pressed over 0.5 N·m: keep turning.
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, depth).unwrap();
    assert!(!steps(&mut ctl, &seated([grip_nm + 0.5, 0.0, 0.0])));
    // Below the threshold the phase ends after the hold time.
    let settled = 0.5 * cfg.termination.settled_tilt_torque_nm.get();
    assert!(steps(&mut ctl, &seated([grip_nm + settled, 0.0, 0.0])));
    // The paper's mode has no tilt compliance and does not wait for it.
    let mut paper =
        PlugController::new(ControllerConfig::paper(Mode::Paper), Phase::PlugIn, depth).unwrap();
    assert!(steps(&mut paper, &seated([0.5, 0.0, 0.0])));
}

#[test]
fn an_improved_plug_in_presses_a_plug_held_short_home_before_it_ends() {
    // A socket that takes 82 N to push, more than F_ref (75.6 N) and less than the
    // press (90.1 N), with the plug 4 mm short of full depth. At F_ref the arm's give
    // (3.8 mm on the toy's 20 N/mm) puts the flange within the depth tolerance, so the
    // measured depth says seated either way.
    let full_m = 0.0348;
    let start_m = full_m - 0.004;
    let mut socket = ToySocket::new(start_m, 82.0);
    let (done, _, depth_m) = run_phase(Mode::Paper, Phase::PlugIn, &mut socket, 125.0);
    assert!(done, "the paper's mode ends on the measured depth");
    assert!(
        depth_m < full_m - 0.003,
        "and leaves the plug short: {depth_m}"
    );

    let mut socket = ToySocket::new(start_m, 82.0);
    let (done, forces, depth_m) = run_phase(Mode::Improved, Phase::PlugIn, &mut socket, 125.0);
    assert!(done, "improved plug-in did not finish");
    assert!(
        (depth_m - full_m).abs() < 1e-9,
        "not pressed home: {depth_m}"
    );
    let peak_n = forces.iter().copied().fold(0.0_f64, |m, f| m.max(f.abs()));
    assert!(
        (82.0..100.0).contains(&peak_n),
        "pressed with {peak_n} N, to beat 82 N and below 100 N"
    );
    // It ends back at the reference force, not pressed.
    let last_n = *forces.last().unwrap();
    assert!((last_n + 75.6).abs() < 0.15 * 75.6, "ends at {last_n} N");
}

#[test]
fn an_improved_plug_in_that_stops_going_deeper_gives_up_before_its_budget() {
    let (window_s, min_progress_m) = (
        IMPROVED.no_progress.window_s,
        IMPROVED.no_progress.min_gain_m,
    );
    let dt = 0.002;
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let window_steps = (window_s / dt).round() as usize;
    let wedged = |depth_m| input([0.0, 0.0, -75.6], depth_m);
    let mut cfg = ControllerConfig::paper(Mode::Improved);
    cfg.search.trigger_s = Positive::new("trigger_s", 1e3).unwrap();
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.010).unwrap();
    // Creeping by less than the minimum progress is no progress.
    let creep = 0.9 * min_progress_m / window_steps as f64;
    let mut fault = None;
    for i in 0..2 * window_steps {
        if let Err(e) = ctl.step(&wedged(0.010 + creep * i as f64), dt) {
            fault = Some((i, e));
            break;
        }
    }
    match fault {
        Some((i, ControlFault::NoProgress { window_s: w, .. })) => {
            assert!(
                i + 1 >= window_steps && i <= window_steps + 1,
                "after {i} steps"
            );
            assert!((w - window_s).abs() < 1e-12);
        }
        other => panic!("expected no progress, got {other:?}"),
    }
    // A millimetre at a time within the window keeps it going; so does being seated;
    // and the paper's modes keep the paper's single budget.
    let mut going = PlugController::new(cfg, Phase::PlugIn, 0.010).unwrap();
    for i in 0..2 * window_steps {
        let depth_m = 0.010 + 1.01 * min_progress_m * (i / (window_steps / 2)) as f64;
        going.step(&wedged(depth_m), dt).unwrap();
    }
    let depth_m = cfg.params.depth_m.get();
    let mut seated = PlugController::new(cfg, Phase::PlugIn, depth_m).unwrap();
    let mut paper =
        PlugController::new(ControllerConfig::paper(Mode::Paper), Phase::PlugIn, 0.010).unwrap();
    for _ in 0..2 * window_steps {
        // Seated with a tilt torque that has not settled: not done, not stalled.
        let tilted = ControlInput {
            wrench_c: wrench([0.0, 0.0, -75.6], [1.0, 0.0, 0.0]),
            depth_m,
        };
        seated.step(&tilted, dt).unwrap();
        paper.step(&wedged(0.010), dt).unwrap();
    }
    // Its message says what happened.
    let msg = ControlFault::NoProgress {
        depth_mm: 10.0,
        window_s,
        min_progress_mm: min_progress_m * 1e3,
    }
    .to_string();
    assert!(
        msg.contains("no progress") && msg.contains("10.0 mm"),
        "{msg}"
    );
}

#[test]
fn improved_plug_in_goes_no_faster_than_the_contact_speed_once_a_contact_is_felt() {
    let cfg = ControllerConfig::paper(Mode::Improved);
    let (felt_n, contact_m_s) = (
        IMPROVED.contact_speed.felt_above_n,
        IMPROVED.contact_speed.max_m_s,
    );
    let mut ctl = PlugController::new(cfg, Phase::PlugIn, 0.0).unwrap();
    let free = ControlInput {
        wrench_c: Wrench::zero(),
        depth_m: 0.0,
    };
    let touch = ControlInput {
        wrench_c: Wrench::new(Vector3::new(0.0, 0.0, -(felt_n + 1.0)), Vector3::zeros()),
        depth_m: 0.0,
    };
    let top = |ctl: &mut PlugController, input: &ControlInput, n: usize| {
        (0..n)
            .map(|_| ctl.step(input, 0.002).unwrap().twist_c.linear_m_s.z)
            .fold(0.0, f64::max)
    };
    assert!(
        top(&mut ctl, &free, 200) > contact_m_s + 0.01,
        "free: full speed"
    );
    ctl.step(&touch, 0.002).unwrap();
    // Free again, it stays capped (the contact may come back within the latency),
    // once the deceleration limit has brought it down (50 ms at 1 m/s²).
    top(&mut ctl, &free, 50);
    let after = top(&mut ctl, &free, 500);
    assert!(after <= contact_m_s + 1e-9, "{after} m/s after a contact");
}

#[test]
fn improved_plug_in_slows_down_over_the_last_millimetres() {
    let cfg = ControllerConfig::paper(Mode::Improved);
    let depth = cfg.params.depth_m.get();
    let (zone_m, slow_m_s) = (
        IMPROVED.seating_zone.length_m,
        IMPROVED.seating_zone.speed_m_s,
    );
    // Free of contact the z law drives as fast as it may; the cap depends on the depth.
    let top_speed = |depth_m: f64| {
        let mut ctl = PlugController::new(cfg, Phase::PlugIn, depth_m).unwrap();
        let input = ControlInput {
            wrench_c: Wrench::zero(),
            depth_m,
        };
        (0..200)
            .map(|_| ctl.step(&input, 0.002).unwrap().twist_c.linear_m_s.z)
            .fold(0.0, f64::max)
    };
    let fast = cfg.limits.max_linear_speed_m_s.get();
    assert!((top_speed(0.0) - fast).abs() < 1e-9);
    assert!((top_speed(depth - 0.5 * zone_m) - 0.5 * (fast + slow_m_s)).abs() < 1e-9);
    assert!((top_speed(depth) - slow_m_s).abs() < 1e-9);
}

proptest! {
    /// Whatever the sensor reports (within the force limits) and whatever the rate,
    /// the command respects the speed and acceleration limits and stays finite.
    #[test]
    fn command_is_bounded(
        rate_hz in 100.0f64..2000.0,
        mode in prop::sample::select(vec![Mode::Paper, Mode::Literal, Mode::Improved]),
        plug_out in any::<bool>(),
        forces in prop::collection::vec(
            (-119.0f64..119.0, -119.0f64..119.0, -119.0f64..119.0, -0.05f64..0.06), 1..200),
        torques in prop::collection::vec((-11.9f64..11.9, -11.9f64..11.9, -11.9f64..11.9), 200),
    ) {
        let phase = if plug_out { Phase::PlugOut } else { Phase::PlugIn };
        let cfg = ControllerConfig::paper(mode);
        let l = cfg.limits;
        let dt = 1.0 / rate_hz;
        let mut ctl = PlugController::new(cfg, phase, 0.0).unwrap();
        let (mut prev_w, mut prev_v) = (Vector3::zeros(), 0.0_f64);
        let lever = if mode == Mode::Improved { 0.0 } else { cfg.pivot_behind_face_m.get() };
        let max_lateral = l.max_linear_speed_m_s.get() + lever * l.max_angular_speed_rad_s.get();
        for ((fx, fy, fz, depth), (tx, ty, tz)) in forces.into_iter().zip(torques) {
            let sample = ControlInput { wrench_c: wrench([fx, fy, fz], [tx, ty, tz]), depth_m: depth };
            // Held for a few cycles, like 100 Hz FT samples.
            for _ in 0..3 {
                let out = match ctl.step(&sample, dt) {
                    Ok(out) => out,
                    // The phase's own ends: out of time, no progress, or turned away.
                    Err(
                        ControlFault::PhaseTimeout { .. }
                        | ControlFault::NoProgress { .. }
                        | ControlFault::TurnedAway { .. },
                    ) => {
                        return Ok(());
                    }
                    Err(e) => return Err(TestCaseError::fail(e.to_string())),
                };
                let (w, v) = (out.twist_c.angular_rad_s, out.twist_c.linear_m_s.z);
                prop_assert!(w.norm() <= l.max_angular_speed_rad_s.get() * (1.0 + 1e-9));
                prop_assert!(v.abs() <= l.max_linear_speed_m_s.get() * (1.0 + 1e-9));
                let lateral = out.twist_c.linear_m_s.xy().norm();
                prop_assert!(lateral <= max_lateral * (1.0 + 1e-9), "lateral {lateral}");
                if out.status == PhaseStatus::Running {
                    prop_assert!((w - prev_w).norm()
                        <= l.max_angular_accel_rad_s2.get() * dt * (1.0 + 1e-9));
                    prop_assert!((v - prev_v).abs()
                        <= l.max_linear_accel_m_s2.get() * dt * (1.0 + 1e-9));
                }
                prop_assert!(out.terms.z_model_m.is_finite());
                (prev_w, prev_v) = (w, v);
            }
        }
    }
}
