//! The improved mode's parts of a control step (module docs of [`super`], "The improved
//! mode"): the spiral search's step, the compliance at the plug face, and the insertion
//! speed's shaping. `PlugController::step` calls them only in [`Mode::Improved`].

use nalgebra::Vector3;

use super::tuning::IMPROVED;
use super::{ControlInput, Mode, Phase, PlugController};
use crate::control::search::SearchStep;

impl PlugController {
    /// The spiral search's step: plugging in, blocked (barely moving, pushing with about
    /// the reference force, little tilt torque, not near seated) for long enough, it
    /// pushes lighter and moves along its spiral. Idle otherwise, and in the other modes.
    pub(super) fn search_step(
        &mut self,
        input: &ControlInput,
        f_ref_z: f64,
        dt_s: f64,
    ) -> SearchStep {
        let cfg = &self.config;
        if cfg.mode != Mode::Improved || self.phase != Phase::PlugIn {
            return SearchStep {
                push_n: None,
                velocity_c_m_s: Vector3::zeros(),
            };
        }
        let (f, torque) = (input.wrench_c.force_n, input.wrench_c.torque_nm);
        let p = &cfg.params;
        let blocked = self.last_vz_m_s.abs() < IMPROVED.search_blocked_speed_m_s
            && (f.z - f_ref_z).abs()
                < cfg.termination.force_tolerance_fraction.get() * p.f_ref_n.get()
            && torque.xy().norm() < cfg.search.max_tilt_torque_nm.get()
            && input.depth_m < p.depth_m.get() - IMPROVED.search_not_near_seated_m;
        self.search.step(&cfg.search, blocked, input.depth_m, dt_s)
    }

    /// The compliance at the plug face: slide along the force (plus the search's motion
    /// and, off the seat, the slide towards the hole and the sweep off the cavity's wall),
    /// tilt and yaw along the torque about the face. Returns the angular and linear
    /// velocity wanted (rad/s, m/s).
    pub(super) fn comply_at_face(
        &mut self,
        input: &ControlInput,
        search: &SearchStep,
        dt_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let cfg = &self.config;
        let f = input.wrench_c.force_n;
        // Seated, the socket holds the plug as stiffly as the arm does: the same tilt
        // admittance would ring against it (module docs), so it yields more slowly;
        // and a face at full depth cannot be resting on the car beside the mouth, so
        // the centre-of-pressure slide (which would only push it into the wall) is off.
        let seated = input.depth_m >= cfg.params.depth_m.get() - IMPROVED.seated_zone_m;
        let towards_the_hole = if seated {
            Vector3::zeros()
        } else {
            cfg.search.towards_the_hole(&input.wrench_c)
        };
        let off_the_wall = if self.phase == Phase::PlugIn
            && !seated
            && (IMPROVED.wall_centring.from_depth_m..IMPROVED.wall_centring.to_depth_m)
                .contains(&input.depth_m)
        {
            self.wall_centring.step(&f, dt_s)
        } else {
            Vector3::zeros()
        };
        self.lateral_feed_m_s = search.velocity_c_m_s + towards_the_hole + off_the_wall;
        let lateral = Vector3::new(
            self.lateral[0].step(f.x, dt_s),
            self.lateral[1].step(f.y, dt_s),
            0.0,
        ) + self.lateral_feed_m_s;
        // Inside the cavity, past the mouth where a rim resting on the chamfer can turn
        // the compliance the wrong way, the wedge's torque about the face is the right
        // way and small: turn faster there (`IMPROVED.inside_tilt`). Past the pins, the
        // torque is taken about the sleeves' centre of grip (`tilt_torque_nm`).
        let tilt_gain = if seated {
            IMPROVED.seated_tilt_gain
        } else if input.depth_m > IMPROVED.inside_tilt.depth_m {
            IMPROVED.inside_tilt.gain
        } else {
            1.0
        };
        let yaw_gain = if input.depth_m >= IMPROVED.pinned_yaw.depth_m {
            IMPROVED.pinned_yaw.gain
        } else {
            1.0
        };
        let torque = self.tilt_torque_nm(input);
        let omega = Vector3::new(
            self.tilt[0].step(tilt_gain * torque.x, dt_s),
            self.tilt[1].step(tilt_gain * torque.y, dt_s),
            self.yaw.step(yaw_gain * torque.z, dt_s),
        );
        (omega, lateral)
    }

    /// The torque the tilt compliance yields to, and that must settle before plug-in ends
    /// (N·m, charger frame): about the face centre, less — once the pins are in their
    /// sleeves — the push's moment about the sleeves' centre of grip
    /// (`IMPROVED.grip_centre`). The Type 2 power and PE sleeves, which grip hardest, sit
    /// at and below the face centre (`−y_c`) and the two signal sleeves above it, so the
    /// sleeves' resistance to the push acts below the centre, and its moment about the
    /// centre (up to 0.3 N·m) turns a compliance centred there about `x_c` until the pins
    /// bind in their sleeves, 2.5-5° off (`docs/measurements.md`, "The sleeves' centre of
    /// grip"). Yielding to the torque about the grip's centre instead, the compliance
    /// comes to rest where the pins' own moment is zero: aligned.
    pub(super) fn tilt_torque_nm(&self, input: &ControlInput) -> Vector3<f64> {
        let (f, torque) = (input.wrench_c.force_n, input.wrench_c.torque_nm);
        let g = &IMPROVED.grip_centre;
        let engaged =
            ((input.depth_m - g.from_depth_m) / (g.full_depth_m - g.from_depth_m)).clamp(0.0, 1.0);
        // The push F_z acting at (0, y) on the face has the moment y·F_z about x_c.
        Vector3::new(torque.x - engaged * g.y_m * f.z, torque.y, torque.z)
    }

    /// The insertion speed the z law's `v_z` is allowed: slower while the tilt torque
    /// says the plug is wedged, so the turn can catch up before the wedge tightens (full
    /// speed below `IMPROVED.wedge_torque.slow_above_nm`, none above `.stop_at_nm`);
    /// plugging in, capped once a contact was felt and falling over the seating zone, so
    /// the latch and the floor are not hit hard.
    pub(super) fn shape_insertion_speed(&mut self, input: &ControlInput, v_z: f64) -> f64 {
        let cfg = &self.config;
        let (f, torque) = (input.wrench_c.force_n, input.wrench_c.torque_nm);
        let tilt = torque.xy().norm();
        let (lo, hi) = (
            IMPROVED.wedge_torque.slow_above_nm,
            IMPROVED.wedge_torque.stop_at_nm,
        );
        let wedge = v_z * (1.0 - (tilt - lo) / (hi - lo)).clamp(0.0, 1.0);
        // Arrive gently: over the last `seating_zone.length_m` of the way in, the speed
        // limit falls to `.speed_m_s`.
        let (zone_m, slow_m_s) = (
            IMPROVED.seating_zone.length_m,
            IMPROVED.seating_zone.speed_m_s,
        );
        let fast_m_s = cfg.limits.max_linear_speed_m_s.get();
        let to_go_m = cfg.params.depth_m.get() - input.depth_m;
        self.contact_felt |= f.norm() > IMPROVED.contact_speed.felt_above_n;
        let fast_m_s = if self.contact_felt {
            fast_m_s.min(IMPROVED.contact_speed.max_m_s)
        } else {
            fast_m_s
        };
        let cap = slow_m_s + (fast_m_s - slow_m_s).max(0.0) * (to_go_m / zone_m).clamp(0.0, 1.0);
        if self.phase == Phase::PlugIn {
            wedge.min(cap)
        } else {
            wedge
        }
    }

    /// After the limits: the admittances move as the robot will (anti-windup), and the
    /// commanded turn so far is integrated for telemetry. Returns it (θx, θy; rad).
    pub(super) fn follow_limited_at_face(
        &mut self,
        omega_c: Vector3<f64>,
        lateral_c: Vector3<f64>,
        dt_s: f64,
    ) -> (f64, f64) {
        // The admittance's own share: the search's, the slide's and the sweep's
        // velocities are added to its output each step, and taken back into its state
        // they would be added again — a feed-forward integrated by the admittance, 3× at
        // 125 Hz and more at 500 Hz.
        let own = lateral_c - self.lateral_feed_m_s;
        self.lateral[0].set_velocity(own.x);
        self.lateral[1].set_velocity(own.y);
        self.tilt[0].set_velocity(omega_c.x);
        self.tilt[1].set_velocity(omega_c.y);
        self.yaw.set_velocity(omega_c.z);
        self.turned_rad += 0.5 * (self.last_omega_rad_s + omega_c) * dt_s;
        (self.turned_rad.x, self.turned_rad.y)
    }
}

/// The sweep off the cavity's wall (`IMPROVED.wall_centring`): armed by the wall's push,
/// made once, when the push has let go.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct WallCentring {
    /// The direction of the last wall push felt (charger frame, unit, in the face's plane).
    towards_centre_c: Option<Vector3<f64>>,
    /// While moving: the direction and the travel left (m).
    moving: Option<(Vector3<f64>, f64)>,
    done: bool,
}

impl WallCentring {
    /// One step with the force on the charger `force_c_n` (N): the sideways velocity the
    /// sweep asks for (m/s, charger frame), zero when it is not sweeping.
    pub(super) fn step(&mut self, force_c_n: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        let c = &IMPROVED.wall_centring;
        if let Some((dir, left_m)) = &mut self.moving {
            // The last step takes only what is left, so the move is exactly its travel.
            let step_m = left_m.min(c.speed_m_s * dt_s);
            *left_m -= step_m;
            let v = *dir * (step_m / dt_s);
            if *left_m <= 0.0 {
                self.moving = None;
                self.done = true;
            }
            return v;
        }
        if !self.done {
            let push = Vector3::new(force_c_n.x, force_c_n.y, 0.0);
            let magnitude = push.norm();
            if magnitude > c.wall_force_n {
                self.towards_centre_c = Some(push / magnitude);
            } else if magnitude < c.released_force_n {
                if let Some(dir) = self.towards_centre_c {
                    self.moving = Some((dir, c.travel_m));
                }
            }
        }
        Vector3::zeros()
    }
}
