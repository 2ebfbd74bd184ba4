//! Finding a socket the plug has missed: towards the hole from the centre of pressure,
//! or, with nothing to go on, along a spiral.
//!
//! A face that rests partly on the car's body beside the mouth feels the body's push at
//! its rim, far from its centre; the hole is the other way ([`SearchParams::towards_the_hole`]).
//!
//! With a lateral error larger than the entrance chamfer can take up (about 3.5 mm on a
//! Type 2 inlet), the plug face lands on the car's body beside the socket: it is blocked
//! at the mouth with no lateral force and no tilt torque to say which way the socket is.
//! People then slide the charger around in small circles while pressing lightly until
//! it drops in — the "spiral strategy" the paper's Table I was recorded with. This is that:
//! once the plug has been blocked that way for a moment, press with a light force and move
//! the face along an Archimedean spiral `r = b·θ` (pitch `2πb` below the chamfer's width, so
//! the mouth cannot be stepped over) at a constant speed, until the depth jumps — the plug
//! has found the chamfer — and then let the insertion go on.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::params::Positive;
use crate::frames::{Charger, Wrench};

/// How the search is triggered and run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchParams {
    /// Blocked this long (at the reference force, not moving, no tilt torque) starts a
    /// search (s).
    pub trigger_s: Positive,
    /// Only blocked with a tilt torque below this counts (N·m): a wedge in the socket is
    /// the compliance's business, not the search's.
    pub max_tilt_torque_nm: Positive,
    /// Pressing force while searching (N): light, so the face slides on the car's paint.
    pub push_n: Positive,
    /// Distance between the spiral's turns (m).
    pub pitch_m: Positive,
    /// Speed along the spiral (m/s).
    pub speed_m_s: Positive,
    /// The spiral stops growing here (m); the phase's time budget ends the attempt.
    pub max_radius_m: Positive,
    /// Found: the depth has grown this much past its shallowest during the search (m).
    pub found_depth_m: Positive,
    /// Centre of pressure this far from the axis (m) means the face rests partly on the
    /// car beside the mouth: slide away from it, at up to `cop_speed_m_s` from `cop_full_m`.
    pub cop_start_m: Positive,
    /// See `cop_start_m` (m).
    pub cop_full_m: Positive,
    /// See `cop_start_m` (m/s).
    pub cop_speed_m_s: Positive,
}

impl Default for SearchParams {
    /// Blocked for 0.15 s below 1 N·m starts it; 25 N, 1.5 mm pitch (half the chamfer),
    /// 50 mm/s, out to 8 mm (the corner of a ±5 mm square, with margin); found at +1.5 mm.
    /// 50 mm/s is the sideways speed limit, where the spiral ran at the CB3's 125 Hz while
    /// the sideways admittance integrated it (tuned as 25 mm/s through that): the
    /// spiral-only search of a socket beyond the chamfer (`sim_run`'s
    /// `improved_mode_finds_a_socket_beyond_the_chamfer`) seats at 50 mm/s, but at 45 and
    /// 25 mm/s the plug tips over at the mouth (16°, 21°) — not yet understood.
    /// The centre-of-pressure slide starts 6 mm off the axis and reaches 30 mm/s at 14 mm
    /// (tuned as 10 mm/s while the sideways admittance integrated the slide, which at the
    /// CB3's 125 Hz made it 3× that; at 20 mm/s the plausible sockets seated 0.3 % fewer):
    /// a rim resting on the chamfer on the far side of a tilted plug puts it there too, and
    /// sliding away lets the plug drop in before the tilt compliance, turning the face to
    /// lie on the chamfer, makes the tilt worse. Measured in `sim batch` over
    /// ±10° × ±5 mm × ±3°: 12/22 mm failed 11.6 % of 500 trials, 6/14 mm 5.6 %.
    fn default() -> Self {
        let p = |name, v| Positive::new(name, v).expect("positive constant");
        Self {
            trigger_s: p("trigger_s", 0.15),
            max_tilt_torque_nm: p("max_tilt_torque_nm", 1.0),
            push_n: p("push_n", 25.0),
            pitch_m: p("pitch_m", 0.0015),
            speed_m_s: p("speed_m_s", 0.05),
            max_radius_m: p("max_radius_m", 0.008),
            found_depth_m: p("found_depth_m", 0.0015),
            cop_start_m: p("cop_start_m", 0.006),
            cop_full_m: p("cop_full_m", 0.014),
            cop_speed_m_s: p("cop_speed_m_s", 0.03),
        }
    }
}

impl SearchParams {
    /// The sideways velocity (charger frame) away from the centre of pressure on the plug
    /// face, when that is far off the axis: a face resting partly on the car's body beside
    /// the mouth feels the body's push at its rim, so the hole is the other way. The
    /// centre of pressure of a push `F_z` is where `τ = r × F` puts it:
    /// `r = (−τ_y/F_z, τ_x/F_z)`. Under 10 N of push there is no telling.
    #[must_use]
    pub fn towards_the_hole(&self, w: &Wrench<Charger>) -> Vector3<f64> {
        let f_z = w.force_n.z;
        if f_z.abs() < 10.0 {
            return Vector3::zeros();
        }
        let r = Vector3::new(-w.torque_nm.y / f_z, w.torque_nm.x / f_z, 0.0);
        let (start, full) = (self.cop_start_m.get(), self.cop_full_m.get());
        let Some(dir) = r.try_normalize(1e-9) else {
            return Vector3::zeros();
        };
        let gain = ((r.norm() - start) / (full - start)).clamp(0.0, 1.0);
        -dir * gain * self.cop_speed_m_s.get()
    }
}

/// What the search asks of the controller this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchStep {
    /// While searching: the light pressing force (N, a magnitude).
    pub push_n: Option<f64>,
    /// The face's sideways velocity along the spiral (m/s, charger frame).
    pub velocity_c_m_s: Vector3<f64>,
}

/// The search's state: waiting for a block, or spiralling.
#[derive(Debug, Clone, Default)]
pub struct SpiralSearch {
    blocked_s: f64,
    spiral: Option<Spiral>,
    searches: u32,
}

#[derive(Debug, Clone, Copy)]
struct Spiral {
    theta_rad: f64,
    min_depth_m: f64,
}

impl SpiralSearch {
    /// True while spiralling.
    #[must_use]
    pub const fn is_searching(&self) -> bool {
        self.spiral.is_some()
    }

    /// How many searches have started in this phase.
    #[must_use]
    pub const fn searches(&self) -> u32 {
        self.searches
    }

    /// One control step: `blocked` is the controller's judgement that the plug is stopped
    /// at the reference force without a tilt torque; `depth_m` the measured depth.
    pub fn step(&mut self, p: &SearchParams, blocked: bool, depth_m: f64, dt_s: f64) -> SearchStep {
        let idle = SearchStep {
            push_n: None,
            velocity_c_m_s: Vector3::zeros(),
        };
        let Some(spiral) = &mut self.spiral else {
            self.blocked_s = if blocked { self.blocked_s + dt_s } else { 0.0 };
            if self.blocked_s >= p.trigger_s.get() {
                self.spiral = Some(Spiral {
                    theta_rad: 0.0,
                    min_depth_m: depth_m,
                });
                self.searches += 1;
            }
            return idle;
        };
        spiral.min_depth_m = spiral.min_depth_m.min(depth_m);
        if depth_m > spiral.min_depth_m + p.found_depth_m.get() {
            // Dropped into the chamfer: the compliance takes it from here.
            self.spiral = None;
            self.blocked_s = 0.0;
            return idle;
        }
        let b = p.pitch_m.get() / std::f64::consts::TAU;
        let r = b * spiral.theta_rad;
        let velocity = if r < p.max_radius_m.get() {
            // Constant speed along r = bθ: θ̇ = v/√(r² + b²).
            let theta_dot = p.speed_m_s.get() / r.hypot(b);
            let (sin, cos) = spiral.theta_rad.sin_cos();
            spiral.theta_rad += theta_dot * dt_s;
            Vector3::new(b * cos - r * sin, b * sin + r * cos, 0.0) * theta_dot
        } else {
            Vector3::zeros()
        };
        SearchStep {
            push_n: Some(p.push_n.get()),
            velocity_c_m_s: velocity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_after_the_trigger_time_and_traces_a_spiral_at_constant_speed() {
        let p = SearchParams::default();
        let mut s = SpiralSearch::default();
        let dt = 0.002;
        let mut steps = 0;
        while !s.is_searching() {
            let out = s.step(&p, true, 0.0, dt);
            assert!(out.push_n.is_none());
            steps += 1;
            assert!(steps < 1000);
        }
        assert_eq!(steps, 75, "0.15 s at 2 ms");
        // Integrate the path for 2 s: constant speed, radius growing by a pitch per turn.
        let mut pos = Vector3::zeros();
        let mut turns_radius = Vec::new();
        let mut last_angle = 0.0_f64;
        for _ in 0..1000 {
            let out = s.step(&p, true, 0.0, dt);
            assert_eq!(out.push_n, Some(25.0));
            let v = out.velocity_c_m_s.norm();
            assert!((v - p.speed_m_s.get()).abs() < 1e-9, "speed {v}");
            pos += out.velocity_c_m_s * dt;
            let angle = pos.y.atan2(pos.x);
            if last_angle < 0.0 && angle >= 0.0 {
                turns_radius.push(pos.norm());
            }
            last_angle = angle;
        }
        for w in turns_radius.windows(2) {
            assert!((w[1] - w[0] - 0.0015).abs() < 2e-4, "pitch {}", w[1] - w[0]);
        }
        assert!(turns_radius.len() >= 3);
    }

    #[test]
    fn the_hole_is_away_from_an_off_centre_push() {
        let p = SearchParams::default();
        // The car's body pushes the face back (F_z < 0) at its −x rim, 10 mm out:
        // τ = r × F = (−0.01, 0, 0) × (0, 0, −75) = (0, −0.75, 0).
        let w = Wrench::<Charger>::from_array([0.0, 0.0, -75.0, 0.0, -0.75, 0.0]);
        let v = p.towards_the_hole(&w);
        assert!(v.x > 0.0 && v.y.abs() < 1e-12, "{v:?}");
        let (start, full) = (p.cop_start_m.get(), p.cop_full_m.get());
        let expected = (0.01 - start) / (full - start) * p.cop_speed_m_s.get();
        assert!(
            (v.x - expected).abs() < 1e-9 && (0.0..p.cop_speed_m_s.get()).contains(&v.x),
            "part of full speed between the start and full radii: {v:?}"
        );
        // Centred pressure, or no push to speak of: nothing to go on.
        let centred = Wrench::<Charger>::from_array([0.0, 0.0, -75.0, 0.1, 0.2, 0.0]); // 3 mm
        assert_eq!(p.towards_the_hole(&centred), Vector3::zeros());
        let light = Wrench::<Charger>::from_array([0.0, 0.0, -5.0, 0.0, -1.5, 0.0]);
        assert_eq!(p.towards_the_hole(&light), Vector3::zeros());
    }

    #[test]
    fn ends_when_the_depth_jumps_and_never_spirals_past_its_radius() {
        let p = SearchParams::default();
        let mut s = SpiralSearch::default();
        for _ in 0..100 {
            s.step(&p, true, 0.002, 0.002);
        }
        assert!(s.is_searching());
        // Relaxing to the light force backs the arm off first: a shallower minimum.
        s.step(&p, true, 0.0, 0.002);
        s.step(&p, true, 0.0014, 0.002);
        assert!(s.is_searching(), "+1.4 mm is not yet found");
        let out = s.step(&p, true, 0.0016, 0.002);
        assert!(!s.is_searching() && out.push_n.is_none());
        // A long search stops growing at max_radius.
        let mut s = SpiralSearch::default();
        let mut pos = Vector3::zeros();
        for _ in 0..20_000 {
            pos += s.step(&p, true, 0.0, 0.002).velocity_c_m_s * 0.002;
        }
        assert!(pos.norm() <= 0.008 + 0.0015, "ran out to {}", pos.norm());
        assert_eq!(s.searches(), 1);
    }
}
