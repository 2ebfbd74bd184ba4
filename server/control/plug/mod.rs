//! The plug-in / plug-out controller.
//!
//! Input each control cycle: the wrench in the charger frame `c`, the phase, the
//! measured insertion depth, and `dt`. Output: the twist of the charger frame at its
//! origin (the plug face), expressed in `c` — in the paper and literal modes `ω_x`, `ω_y`,
//! `v_z` about a pivot behind the face (so `v_x`, `v_y` carry the pivot's lever), in the
//! improved mode also `v_x`, `v_y` and `ω_z` — the intermediate terms for telemetry, and whether the
//! phase is done. Nothing here knows about the robot, the clock or the sensor's transport;
//! the supervisor and the simulator wrap it.
//!
//! # Rotation (paper and literal modes)
//!
//! The paper's rotational law, one per axis, with `F_ref,x = F_ref,y = 0`:
//! `M θ̈ + D θ̇ + K θ = σ·F`, `θ` measured from the orientation at the start of the phase,
//! the command is `ω = θ̇`. The rotation about `x_c` is driven by `F_y`, the rotation about
//! `y_c` by `F_x` (`docs/conventions.md`, "Angles"). The signs `σ` ([`RotationSigns`])
//! default to the compliance of a tool that pivots behind its face: a lateral force `F`
//! at the plug face turns it like the torque `z_c × F = (−F_y, F_x, 0)` would, so
//! `σ_x = −1`, `σ_y = +1`. Whether that reduces the lateral force depends on where the
//! contacts are (one-point at the tip or two-point at tip and mouth push opposite ways),
//! so the simulator decides the signs by measurement; they are configuration, not code.
//!
//! # Where the rotation is centred
//!
//! The paper's commands are "relative to the coordinate system of the end effector".
//! About which point the charger turns matters as much as how fast. The pivot is
//! configurable ([`ControllerConfig::pivot_behind_face_m`], 0 = the face); the output
//! twist is that of the charger frame at its origin (the plug face), so about a pivot `L`
//! behind it `v_x = ω_y·L`, `v_y = −ω_x·L`, and only `ω_x`, `ω_y`, `v_z` are non-zero
//! about the pivot.
//!
//! * **About a point behind the face** (the FT sensor's origin, 0.16 m), the face moves
//!   with the lateral force (`v_face = ω × L·z_c`, along the force with the default
//!   signs) and the force relaxes, as in a remote-centre compliance — before the plug has
//!   turned much. Pushed along its own tilted axis while the cavity keeps the face on the
//!   socket's axis, the charger turns by only about `d/(L + d)` of its tilt by the depth
//!   `d`: from 4° it reaches the 34.8 mm depth still about 3.3° off, which the pins in
//!   their sleeves do not admit.
//! * **About the face** (the default, [`DEFAULT_PIVOT_M`]): the face stays where the wall
//!   put it, the lateral force persists while the charger turns, and the turn takes the
//!   tilt out. This is where a UR user puts the TCP of a plugging tool, and the reading
//!   that reproduces the paper's robot run in the simulator (`docs/simulator-model.md`).
//!
//! # Insertion axis: why the literal law cannot seat the plug
//!
//! Read literally, the paper's z law is a spring anchored at the phase start:
//! `M z̈ + D ż + K (z − z₀) = F_z − F_ref,z` ([`Mode::Literal`]). Its equilibrium force is
//! `F_z = F_ref,z + K (z − z₀)`. Plugging in (`F_ref,z = −75.6 N`, `K = 2172 N/m`) that is
//! −75.6 N only at `z = z₀` and 0 N at `z − z₀ = F_ref/K = 34.8 mm`: the design
//! `K_w = d/F_ref` makes the spring reach exactly the socket depth *in free air*. Against
//! an insertion resistance `R(z)` it stops where `R = F_ref − K(z − z₀)`, e.g. at 16 mm for
//! `R = 40 N`, and it can never hold the −75.6 N plateau the paper shows while seated.
//!
//! # Insertion axis: the law that reproduces what the paper observed ([`Mode::Paper`])
//!
//! Keep `M`, `D`, `K` and move the spring's anchor with the robot: the anchor is the
//! *measured* depth `z_m`, and the model state `z` is the position the admittance wants,
//!
//! ```text
//! M z̈ + D ż + K (z − z_m) = F_z − F_ref,z,        command v_z = ż.
//! ```
//!
//! While the robot executes its commands, `z_m` follows `z` (both integrate the same
//! `ż`), the spring term vanishes and the law is the force-tracking admittance
//! `M z̈ + D ż = F_z − F_ref,z` (Seraji & Colbaugh's direct force tracking). Its only
//! equilibrium with the robot at rest is `F_z = F_ref,z`, wherever the plug is stopped:
//! at the latch, 34.8 mm deep, that is the −75.6 N the paper holds and the "force reaches
//! its minimum at full depth" it reports; on a jam it is still −75.6 N and never more, which
//! is the paper's reason for choosing the smaller of the two human forces. Moving, it
//! pushes with whatever the socket resists, at `v_z = (F_z − F_ref,z)/D`; the velocity
//! answers a change of force with the time constant `M/D = 1/(2ζω_n) = 25 ms`. `K` acts
//! only on the robot's lag behind the model (`z − z_m`): when the robot is slower than
//! the model (speed scaling, a stop), the spring pulls the model back to the robot instead
//! of letting it wind up. Plugging out is the same with `F_ref,z = +75.6 N`: pull with
//! 75.6 N until the plug comes free.
//!
//! The anchor is held constant over a step, like the force, so it enters the exact
//! integrator as the extra input `K·z_m`.
//!
//! # The improved mode: a remote-centre compliance at the plug face
//!
//! The simulator shows (`teslacharge sim run`, see `server/sim/`) that the paper's
//! force-driven rotations jam in two-point contact: once the nose touches the cavity
//! wall at its tip and the mouth edge along its side, the two lateral forces nearly
//! cancel and the *moment* carries the misalignment — the classic wedge of Whitney's
//! peg-in-hole analysis, whose cure is a compliance centred at the peg's tip.
//! [`Mode::Improved`] makes the robot that compliance: the z law is the paper's, and
//!
//! ```text
//! M_l v̇ₓ,ᵧ + D_l vₓ,ᵧ = Fₓ,ᵧ          (slide sideways with the force)
//! M_t ω̇ₓ,ᵧ + D_t ωₓ,ᵧ = τₓ,ᵧ          (tilt with the torque about the face)
//! M_w ω̇_z  + D_w ω_z  = τ_z           (yaw with the torque about the axis)
//! ```
//!
//! all about the plug face ([`ComplianceParams`]). A tip force then moves the plug without
//! turning it, and a wedge's moment turns it without moving the tip. While the tilt torque
//! is large (above 2 N·m, stopping at 8 N·m) insertion slows down, so that the turn can
//! catch up before the wedge tightens. Once the nose is 5 mm past the chamfer the tilt
//! yields twice as fast: in there the wedge's moment about the face is the right way but
//! small, and turning out of it was most of the time from contact to seated at 10°
//! (`tuning`, `inside_tilt`). Once the pins are in their sleeves the torque is taken
//! about the sleeves' centre of grip, 3.4 mm below the face centre where the Type 2
//! power sleeves are (`tuning`, `grip_centre`): about the face centre, the sleeves' own
//! resistance to the push turned the plug until its pins bound, 2.5-5° off. In the
//! cavity, a nose the wall has pushed sideways, and which the compliance has slid back
//! to rest on that wall, sweeps on 4 mm the way the wall pushed it, once (`tuning`,
//! `wall_centring`): a compliance that only yields to force leaves the nose on the wall,
//! and in a loose inlet that is further off than the pins can be caught from; the sweep
//! takes them over their sleeves. The sweep, the spiral and the slide are velocities
//! added to the sideways admittance's, never taken into its state. A face that
//! rests partly on the car's body beside the mouth slides away from its centre of
//! pressure, towards the hole; a plug that has missed the chamfer altogether searches
//! for it along a spiral ([`super::search`]).
//!
//! Seating is gentle and ends aligned. Over the last 5 mm the insertion speed limit falls
//! to 15 mm/s, so the latch is not struck at 50 mm/s (that impact alone peaked above
//! 100 N). Seated, the socket holds the plug, and the tilt admittance closes a loop
//! around the arm's compliance instead. Turning the TCP by θ about the held face loads
//! the arm's rotational spring (`k_r` = 400 N·m/rad in the simulator) *and* its lateral
//! spring (`k` = 20 N/mm), because the arm acts at the sensor, `L` = 0.16 m behind the
//! face: the face sees `k_r + k·L²` = 912 N·m/rad, coupled to the lateral axis by `k·L`.
//! With the lateral (`1/D_l`) and tilt (`g/D_t`) admittances the loop matrix is
//! `[[k/D_l, kL/D_l], [g·kL/D_t, g·(k_r + kL²)/D_t]]`; at full gain (`g` = 1) its fast
//! eigenvalue is ≈ 190 s⁻¹, which the sensor's 10 ms sampling, the 20 ms admittance lag
//! and any link latency turn into a limit cycle (±1.2 N·m, measured with the 8.3 ms of a
//! real serial frame, `sim run --ft-latency-ms 8`). Within 1 mm of full depth the tilt
//! therefore yields at `g` = 0.2 (fast eigenvalue ≈ 42 s⁻¹), at some cost in settling
//! time (measurements: `docs/measurements.md`, "Seated tilt gain").
//! And plug-in ends only once the tilt torque it yields to has fallen below 0.15 N·m
//! ([`Termination::settled_tilt_torque_nm`]): without that the phase ended while the
//! compliance was still turning, about 1° from aligned.
//!
//! The yaw loop meets the same limit earlier: once the pins are in their sleeves they
//! hold the yaw about as stiffly as the seated socket holds the tilt, and at full gain the
//! yaw rang (±1°, ±3 N·m with 8.3 ms of latency) and jammed the plug on its pins. From
//! 2 mm before the first pin engages, the yaw yields at 0.3 of its gain (`tuning`, `pinned_yaw`).
//!
//! # Limits and the end of a phase
//!
//! Every step first checks the inputs: a non-finite value, a bad `dt`, a force or torque
//! component beyond its limit, or a phase older than its budget is a [`ControlFault`],
//! and the caller must stop the arm. The command is then limited (speed and acceleration,
//! linear and angular), and the limited velocity is written back into the models so that
//! they never run ahead of what the robot is allowed to do. Plug-in is done when the
//! depth is within a tolerance of the socket depth with `F_z` near `F_ref,z`; plug-out
//! when the plug is clear of the socket and `F_z` is back near zero; either for a hold
//! time, so one noisy sample cannot end a phase.

mod config;
mod fault;
mod improved;
mod paper;
#[cfg(test)]
mod tests;
mod tuning;

use nalgebra::Vector3;
use serde::Serialize;

pub use config::{
    ControllerConfig, DEFAULT_PIVOT_M, Limits, Mode, Phase, RotationSigns, Sign, Termination,
};
pub use fault::{ControlFault, WrenchAxis};
use improved::WallCentring;
use tuning::IMPROVED;

use super::integrator::{MassDamper, SecondOrder};
use super::search::SpiralSearch;
use crate::frames::{Charger, Twist, Wrench};

/// One cycle's measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// The wrench on the charger, in the charger frame, about the plug face centre.
    pub wrench_c: Wrench<Charger>,
    /// Measured insertion depth (m): 0 with the plug face at the socket mouth, positive
    /// inside the socket, negative in front of it.
    pub depth_m: f64,
}

/// Whether the phase goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PhaseStatus {
    /// Keep going: send the command.
    Running,
    /// The phase is complete: the command is zero.
    Done,
}

/// The intermediate terms of one step, for telemetry and tests.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ControlTerms {
    /// The reference force on `z_c` this phase (N).
    pub f_ref_z_n: f64,
    /// Inputs of the three laws (N): `σ_x F_y`, `σ_y F_x`, `F_z − F_ref,z`.
    pub input_rot_x_n: f64,
    /// See `input_rot_x_n`.
    pub input_rot_y_n: f64,
    /// See `input_rot_x_n`.
    pub input_z_n: f64,
    /// Model angle about `x_c` since the phase began (rad); in the improved mode, the
    /// commanded turn.
    pub theta_x_rad: f64,
    /// Model angle about `y_c` since the phase began (rad); improved: the commanded turn.
    pub theta_y_rad: f64,
    /// Model insertion position (m, same origin as the depth).
    pub z_model_m: f64,
    /// Where the z spring is anchored (m): the phase start (literal) or the measured depth.
    pub z_anchor_m: f64,
    /// The command before limiting: `[ω_x, ω_y, ω_z]` (rad/s) and `v_z` (m/s).
    pub unlimited_omega_rad_s: [f64; 3],
    /// See `unlimited_omega_rad_s`.
    pub unlimited_vz_m_s: f64,
    /// True when a speed or acceleration limit changed the command.
    pub limited: bool,
    /// True while the improved mode's spiral search runs.
    pub searching: bool,
    /// Time since the phase began (s), this step included.
    pub elapsed_s: f64,
}

/// One step's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlOutput {
    /// The twist to command, in the charger frame.
    pub twist_c: Twist<Charger>,
    /// How the command came about.
    pub terms: ControlTerms,
    /// Whether the phase goes on.
    pub status: PhaseStatus,
}

/// The controller of one phase. Make a new one for each phase.
#[derive(Debug, Clone)]
pub struct PlugController {
    config: ControllerConfig,
    phase: Phase,
    rot_x: SecondOrder,
    rot_y: SecondOrder,
    z: SecondOrder,
    /// The improved mode's admittances: sideways x, y; tilt x, y; yaw.
    lateral: [MassDamper; 2],
    tilt: [MassDamper; 2],
    yaw: MassDamper,
    /// The improved mode's commanded angles since the phase began (rad), for telemetry.
    turned_rad: Vector3<f64>,
    /// The improved mode's spiral search (plug-in only).
    search: SpiralSearch,
    /// The force the z law tracks (N, a magnitude): `F_ref`, or the search's lighter push.
    track_force_n: f64,
    /// Depth at the phase start: the literal law's anchor.
    start_depth_m: f64,
    elapsed_s: f64,
    /// How long the end condition has held without a break.
    held_s: f64,
    done: bool,
    /// The last command sent (about the pivot), for the acceleration limits.
    last_omega_rad_s: Vector3<f64>,
    last_vz_m_s: f64,
    last_lateral_m_s: Vector3<f64>,
    /// Improved mode: a contact force has been felt in this phase.
    contact_felt: bool,
    /// Improved mode, plug-in: the measured depth at the last progress — the last time it
    /// had gone `IMPROVED.no_progress.min_gain_m` deeper (m) — and how long ago that was (s).
    progress_depth_m: f64,
    since_progress_s: f64,
    /// Improved mode: the measured depth at the last step of progress for pushing or
    /// pulling harder (`IMPROVED.seating_press.min_gain_m` deeper plugging in,
    /// `IMPROVED.stuck_pull.min_gain_m` shallower plugging out) and how long ago it was
    /// (s), and how much harder than `F_ref` the stuck plug is pushed or pulled (N).
    stuck_depth_m: f64,
    since_stuck_progress_s: f64,
    boost_n: f64,
    /// Improved mode, plug-in: how long the seating press has held its force (s), and
    /// whether it is done (the end condition waits for it).
    pressed_for_s: f64,
    pressed: bool,
    /// Improved mode, plug-in: the sweep off the cavity's wall.
    wall_centring: WallCentring,
    /// Improved mode: this step's sideways velocities added to the admittance's own
    /// (search, slide, sweep; m/s, charger frame), which the anti-windup leaves out.
    lateral_feed_m_s: Vector3<f64>,
}

impl PlugController {
    /// Starts `phase` at rest, with the plug at `depth_m`.
    ///
    /// # Errors
    /// [`ControlFault::NonFiniteInput`] if `depth_m` is not finite.
    pub fn new(config: ControllerConfig, phase: Phase, depth_m: f64) -> Result<Self, ControlFault> {
        if !depth_m.is_finite() {
            return Err(ControlFault::NonFiniteInput {
                field: "depth_m",
                value: depth_m,
            });
        }
        let p = &config.params;
        let c = &config.compliance;
        Ok(Self {
            config,
            phase,
            rot_x: SecondOrder::new(p.rot_x),
            rot_y: SecondOrder::new(p.rot_y),
            z: SecondOrder::with_state(p.z, depth_m, 0.0),
            lateral: [0; 2].map(|_| MassDamper::new(c.lateral.m, c.lateral.d)),
            tilt: [0; 2].map(|_| MassDamper::new(c.tilt.m, c.tilt.d)),
            yaw: MassDamper::new(c.yaw.m, c.yaw.d),
            turned_rad: Vector3::zeros(),
            search: SpiralSearch::default(),
            track_force_n: config.params.f_ref_n.get(),
            start_depth_m: depth_m,
            elapsed_s: 0.0,
            held_s: 0.0,
            done: false,
            last_omega_rad_s: Vector3::zeros(),
            contact_felt: false,
            progress_depth_m: depth_m,
            since_progress_s: 0.0,
            stuck_depth_m: depth_m,
            since_stuck_progress_s: 0.0,
            boost_n: 0.0,
            pressed_for_s: 0.0,
            pressed: false,
            wall_centring: WallCentring::default(),
            lateral_feed_m_s: Vector3::zeros(),
            last_vz_m_s: 0.0,
            last_lateral_m_s: Vector3::zeros(),
        })
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The phase this controller runs.
    #[must_use]
    pub const fn phase(&self) -> Phase {
        self.phase
    }

    /// `F_ref,z`: `−F_ref` plugging in, `+F_ref` plugging out.
    #[must_use]
    pub fn f_ref_z_n(&self) -> f64 {
        let f = self.config.params.f_ref_n.get();
        match self.phase {
            Phase::PlugIn => -f,
            Phase::PlugOut => f,
        }
    }

    /// The arm was stopped outside the controller's own steps — the loop rode through a
    /// robot state that came late or a sensor stream that went stale, and stopped the arm
    /// meanwhile: the models and the acceleration limits start again from rest, as the arm
    /// does, rather than from a speed the arm no longer has.
    pub fn halted(&mut self) {
        self.rot_x.set_velocity(0.0);
        self.rot_y.set_velocity(0.0);
        self.z.set_velocity(0.0);
        for d in self.lateral.iter_mut().chain(&mut self.tilt) {
            d.set_velocity(0.0);
        }
        self.yaw.set_velocity(0.0);
        self.last_omega_rad_s = Vector3::zeros();
        self.last_vz_m_s = 0.0;
        self.last_lateral_m_s = Vector3::zeros();
    }

    /// One control cycle of length `dt_s` (s).
    ///
    /// # Errors
    /// A [`ControlFault`] when an input is not finite, `dt_s` is out of range, a force or
    /// torque limit is exceeded, or the phase has run out of time. The controller's state
    /// is unchanged by a faulted step; the caller must stop the arm.
    pub fn step(&mut self, input: &ControlInput, dt_s: f64) -> Result<ControlOutput, ControlFault> {
        self.check(input, dt_s)?;
        let cfg = self.config;
        let f = input.wrench_c.force_n;
        let f_ref_z = self.f_ref_z_n();

        let improved = cfg.mode == Mode::Improved;
        let search = self.search_step(input, f_ref_z, dt_s);
        // While searching, the z law tracks the light search force instead; back to the
        // reference it ramps (at IMPROVED.force_ramp_n_s), so a plug that has just dropped into the
        // chamfer is not rammed home.
        let target = search
            .push_n
            .unwrap_or(cfg.params.f_ref_n.get() + self.boost_n);
        self.track_force_n = if target < self.track_force_n {
            target
        } else {
            (self.track_force_n + IMPROVED.force_ramp_n_s * dt_s).min(target)
        };
        let f_track_z = f_ref_z.signum() * self.track_force_n;
        let input_rot_x = cfg.signs.x_from_fy.factor() * f.y;
        let input_rot_y = cfg.signs.y_from_fx.factor() * f.x;
        let input_z = (f.z - f_track_z) * self.z_gain(input);
        let z_anchor = match cfg.mode {
            Mode::Paper | Mode::Improved => input.depth_m,
            Mode::Literal => self.start_depth_m,
        };
        let k_z = cfg.params.z.k();

        let elapsed_s = self.elapsed_s + dt_s;
        let before = [&self.rot_x, &self.rot_y, &self.z].map(SecondOrder::position);
        // The anchor enters as the held input K·anchor (module docs).
        let (z_model, v_z) = self.z.step(input_z + k_z * z_anchor, dt_s);
        // The compliance: the improved mode's at the face (`improved`), the paper's
        // rotation about the pivot (`paper`).
        let (theta_x, theta_y, omega, lateral, v_z_wanted) = if improved {
            let (omega, lateral) = self.comply_at_face(input, &search, dt_s);
            let v_z_wanted = self.shape_insertion_speed(input, v_z);
            (0.0, 0.0, omega, lateral, v_z_wanted)
        } else {
            let (theta_x, theta_y, omega) = self.rotate_about_pivot(input_rot_x, input_rot_y, dt_s);
            (theta_x, theta_y, omega, Vector3::zeros(), v_z)
        };
        let (omega_c, v_z_c, lateral_c) = self.limit(omega, v_z_wanted, lateral, dt_s);
        let angular_limited = (omega_c - omega).norm() > 1e-12;
        let linear_limited = (v_z_c - v_z).abs() > 1e-12;
        let lateral_limited = (lateral_c - lateral).norm() > 1e-12;
        // Anti-windup: where a limit acted, the models move as the robot will, ramping
        // from the last command to this one over the step, instead of running ahead.
        let (theta_x, theta_y) = if improved {
            self.follow_limited_at_face(omega_c, lateral_c, dt_s)
        } else if angular_limited {
            self.follow_limited_about_pivot([before[0], before[1]], omega_c, dt_s)
        } else {
            (theta_x, theta_y)
        };
        let ramp = |x0: f64, v0: f64, v1: f64| x0 + 0.5 * (v0 + v1) * dt_s;
        let z_model = if linear_limited {
            let z = ramp(before[2], self.last_vz_m_s, v_z_c);
            self.z.set_state(z, v_z_c);
            z
        } else {
            z_model
        };
        let limited = angular_limited || linear_limited || lateral_limited;

        self.elapsed_s = elapsed_s;
        if input.depth_m > self.progress_depth_m + IMPROVED.no_progress.min_gain_m {
            self.progress_depth_m = input.depth_m;
            self.since_progress_s = 0.0;
        } else {
            self.since_progress_s += dt_s;
        }
        if improved {
            self.harder_if_stuck(input.depth_m, dt_s);
        }
        let end_condition = self.end_condition(input);
        self.held_s = if end_condition {
            self.held_s + dt_s
        } else {
            0.0
        };
        if self.held_s >= cfg.termination.hold_s.get() {
            self.done = true;
        }
        let (twist_c, status) = if self.done {
            // Stopped: the models must start from rest if anything steps them again (the
            // last command, zero, is set below).
            self.halted();
            (Twist::zero(), PhaseStatus::Done)
        } else {
            // The paper's three components act about the pivot; at the plug face the
            // rotation adds the pivot's lever: v_face = v_pivot + ω × (0, 0, L). The
            // improved mode turns about the face itself and adds its sideways motion.
            let lever = if improved {
                0.0
            } else {
                cfg.pivot_behind_face_m.get()
            };
            let v_face = Vector3::new(
                lateral_c.x + omega_c.y * lever,
                lateral_c.y - omega_c.x * lever,
                v_z_c,
            );
            (Twist::new(v_face, omega_c), PhaseStatus::Running)
        };
        self.last_omega_rad_s = twist_c.angular_rad_s;
        self.last_vz_m_s = twist_c.linear_m_s.z;
        self.last_lateral_m_s = if self.done {
            Vector3::zeros()
        } else {
            lateral_c
        };
        Ok(ControlOutput {
            twist_c,
            terms: ControlTerms {
                f_ref_z_n: f_ref_z,
                input_rot_x_n: input_rot_x,
                input_rot_y_n: input_rot_y,
                input_z_n: input_z,
                theta_x_rad: theta_x,
                theta_y_rad: theta_y,
                z_model_m: z_model,
                z_anchor_m: z_anchor,
                unlimited_omega_rad_s: omega.into(),
                unlimited_vz_m_s: v_z,
                limited,
                searching: search.push_n.is_some(),
                elapsed_s,
            },
            status,
        })
    }

    /// Input validation, limits and the time budget: everything that faults.
    fn check(&self, input: &ControlInput, dt_s: f64) -> Result<(), ControlFault> {
        let limits = &self.config.limits;
        let components = input.wrench_c.to_array();
        for (axis, value) in WrenchAxis::ALL.into_iter().zip(components) {
            if !value.is_finite() {
                return Err(ControlFault::NonFiniteInput {
                    field: axis.as_str(),
                    value,
                });
            }
        }
        if !input.depth_m.is_finite() {
            return Err(ControlFault::NonFiniteInput {
                field: "depth_m",
                value: input.depth_m,
            });
        }
        let max_dt_s = limits.max_dt_s.get();
        if !(dt_s > 0.0 && dt_s <= max_dt_s) {
            return Err(ControlFault::BadStep { dt_s, max_dt_s });
        }
        let (max_f, max_t) = (limits.max_force_n.get(), limits.max_torque_nm.get());
        for (axis, value) in WrenchAxis::ALL.into_iter().zip(components) {
            let is_force = matches!(axis, WrenchAxis::Fx | WrenchAxis::Fy | WrenchAxis::Fz);
            if is_force && value.abs() > max_f {
                return Err(ControlFault::ForceLimit {
                    axis,
                    measured_n: value,
                    limit_n: max_f,
                });
            }
            if !is_force && value.abs() > max_t {
                return Err(ControlFault::TorqueLimit {
                    axis,
                    measured_nm: value,
                    limit_nm: max_t,
                });
            }
        }
        let (window_s, min_progress_m) = (
            IMPROVED.no_progress.window_s,
            IMPROVED.no_progress.min_gain_m,
        );
        let p = &self.config.params;
        if self.config.mode == Mode::Improved
            && self.phase == Phase::PlugIn
            && !self.done
            && self.since_progress_s + dt_s > window_s
            && input.depth_m < p.depth_m.get() - self.config.termination.depth_tolerance_m.get()
        {
            return Err(ControlFault::NoProgress {
                depth_mm: input.depth_m * 1e3,
                window_s,
                min_progress_mm: min_progress_m * 1e3,
            });
        }
        let away = IMPROVED.turned_away;
        let turned_rad = self.turned_rad.xy().norm();
        if self.config.mode == Mode::Improved
            && self.phase == Phase::PlugIn
            && !self.done
            && input.depth_m < away.below_depth_m
            && turned_rad > away.max_turn_rad
        {
            return Err(ControlFault::TurnedAway {
                turned_deg: turned_rad.to_degrees(),
                limit_deg: away.max_turn_rad.to_degrees(),
                depth_mm: input.depth_m * 1e3,
            });
        }
        let budget_s = limits.phase_timeout_s.get();
        if !self.done && self.elapsed_s + dt_s > budget_s {
            return Err(ControlFault::PhaseTimeout {
                phase: self.phase,
                elapsed_s: self.elapsed_s + dt_s,
                budget_s,
            });
        }
        Ok(())
    }

    /// Limits speed and acceleration of the angular part (as a vector, keeping its
    /// direction) and of `v_z`, relative to the previous command.
    fn limit(
        &self,
        omega: Vector3<f64>,
        v_z: f64,
        lateral: Vector3<f64>,
        dt_s: f64,
    ) -> (Vector3<f64>, f64, Vector3<f64>) {
        let limits = &self.config.limits;
        let clamp_norm = |v: Vector3<f64>, max: f64| {
            let n = v.norm();
            if n > max { v * (max / n) } else { v }
        };
        // Speed, then the change from the last command (acceleration), each as a vector
        // so the direction is kept.
        let limit_vector = |v: Vector3<f64>, prev: Vector3<f64>, max_speed: f64, max_accel: f64| {
            prev + clamp_norm(clamp_norm(v, max_speed) - prev, max_accel * dt_s)
        };
        let omega_c = limit_vector(
            omega,
            self.last_omega_rad_s,
            limits.max_angular_speed_rad_s.get(),
            limits.max_angular_accel_rad_s2.get(),
        );
        let (max_v, max_a) = (
            limits.max_linear_speed_m_s.get(),
            limits.max_linear_accel_m_s2.get(),
        );
        let v_z_c = limit_vector(
            Vector3::z() * v_z,
            Vector3::z() * self.last_vz_m_s,
            max_v,
            max_a,
        )
        .z;
        let lateral_c = limit_vector(lateral, self.last_lateral_m_s, max_v, max_a);
        (omega_c, v_z_c, lateral_c)
    }

    /// Improved mode: a plug that has stopped is pushed or pulled harder.
    ///
    /// Plugging out, while the plug has not come `IMPROVED.stuck_pull.min_gain_m` further
    /// out for `after_s`, the pull rises towards `max_n`; it stays where it got to (a plug
    /// that moved once may stick again on the latch).
    ///
    /// Plugging in, once the plug has stopped within `IMPROVED.search_not_near_seated_m`
    /// of full depth (measured), the push rises to `IMPROVED.seating_press.max_n`, holds
    /// there for `hold_s` and falls back to `F_ref` at the rate it rose, once per
    /// attempt; the end condition waits until it is back (a phase that ended pressed
    /// would start plugging out from the press). The measured depth cannot tell a plug
    /// at the floor from one held a few millimetres short by its grips or latch: the arm
    /// gives by `F/k` under the push (up to 7.5 mm at 75.6 N on the softest plausible
    /// arm), so both read as seated. Pressed once, a plug that was held short goes home,
    /// and one that was home stays there.
    fn harder_if_stuck(&mut self, depth_m: f64, dt_s: f64) {
        let (after_s, min_gain_m, ramp_n_s, max_n) = match self.phase {
            Phase::PlugIn => {
                let p = IMPROVED.seating_press;
                (p.after_s, p.min_gain_m, p.ramp_n_s, p.max_n)
            }
            Phase::PlugOut => {
                let p = IMPROVED.stuck_pull;
                (p.after_s, p.min_gain_m, p.ramp_n_s, p.max_n)
            }
        };
        let inwards = match self.phase {
            Phase::PlugIn => 1.0,
            Phase::PlugOut => -1.0,
        };
        if inwards * (depth_m - self.stuck_depth_m) > min_gain_m {
            self.stuck_depth_m = depth_m;
            self.since_stuck_progress_s = 0.0;
        } else {
            self.since_stuck_progress_s += dt_s;
        }
        if self.pressed {
            // Back to `F_ref` as gently as it rose: a step down would ring a stiff arm
            // pressed against the floor.
            self.boost_n = (self.boost_n - ramp_n_s * dt_s).max(0.0);
            return;
        }
        let full_m = self.config.params.depth_m.get();
        let applies = match self.phase {
            Phase::PlugIn => depth_m >= full_m - IMPROVED.search_not_near_seated_m,
            Phase::PlugOut => depth_m > 0.0,
        };
        if self.since_stuck_progress_s < after_s || !applies {
            return;
        }
        let most = (max_n - self.config.params.f_ref_n.get()).max(0.0);
        self.boost_n = (self.boost_n + ramp_n_s * dt_s).min(most);
        if self.phase == Phase::PlugIn && self.boost_n >= most {
            self.pressed_for_s += dt_s;
            self.pressed = self.pressed_for_s >= IMPROVED.seating_press.hold_s;
        }
    }

    /// How fast the z law yields to a force error: the improved mode's plug-in, seated,
    /// yields more slowly (`IMPROVED.seated_force_gain`), as its tilt does.
    fn z_gain(&self, input: &ControlInput) -> f64 {
        let seated = input.depth_m >= self.config.params.depth_m.get() - IMPROVED.seated_zone_m;
        if self.config.mode == Mode::Improved && self.phase == Phase::PlugIn && seated {
            IMPROVED.seated_force_gain
        } else {
            1.0
        }
    }

    /// The phase's end condition on this cycle's measurements.
    fn end_condition(&self, input: &ControlInput) -> bool {
        let t = &self.config.termination;
        let p = &self.config.params;
        let f_z = input.wrench_c.force_n.z;
        match self.phase {
            Phase::PlugIn => {
                input.depth_m >= p.depth_m.get() - t.depth_tolerance_m.get()
                    && (f_z - self.f_ref_z_n()).abs()
                        <= t.force_tolerance_fraction.get() * p.f_ref_n.get()
                    && (self.config.mode != Mode::Improved
                        || (self.pressed
                            && self.boost_n == 0.0
                            && self.tilt_torque_nm(input).xy().norm()
                                <= t.settled_tilt_torque_nm.get()))
                    && self.last_vz_m_s.abs() <= t.seated_speed_m_s.get()
            }
            Phase::PlugOut => {
                input.depth_m <= -t.clear_margin_m.get() && f_z.abs() <= t.free_force_n.get()
            }
        }
    }
}
