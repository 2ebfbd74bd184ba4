//! Free-space moves between poses (approach and retract): a proportional Cartesian servo,
//! pure like the rest of `control`.
//!
//! The station moves the charger in free air with the same `speedl` stream the impedance
//! phases use, so one control script does everything and every motion is watched by the
//! same loop (force check, stale data, protective stop). Each cycle commands
//! `v = clamp(k·e_p)`, `ω = clamp(k·e_R)`, with `e_p` the position error and `e_R` the
//! rotation vector of `R_target·R_tcpᵀ`, both in the base frame. The error then decays as
//! `e^{−k t}` until the speed cap takes over far away; with `k = 10 s⁻¹` and the robot's
//! 8–16 ms (CB3) of command latency, `k·τ ≤ 0.16`: far from the gain at which a delayed
//! proportional loop overshoots (`k·τ = 1/e`) or oscillates (`k·τ = π/2`).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::frames::{Base, Charger, Pose, Socket, Twist, Wrench};

/// How a free-space move goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveLimits {
    /// The servo gain (s⁻¹).
    pub gain_per_s: f64,
    /// Largest |v| (m/s).
    pub max_linear_m_s: f64,
    /// Largest |ω| (rad/s).
    pub max_angular_rad_s: f64,
    /// Arrived within this distance (m)…
    pub arrive_position_m: f64,
    /// …and this angle (rad).
    pub arrive_angle_rad: f64,
}

impl Default for MoveLimits {
    /// 10 s⁻¹, 100 mm/s and 0.3 rad/s (slow enough for a person beside the car to step
    /// away), arrived within 0.2 mm and 0.05°. The gain sets only how fast a move settles
    /// once inside the caps (its last 10 mm and 1.7°): a retry's back-off and
    /// re-approach, two such tails, kept a car 4.0 s between attempts at 4 s⁻¹ and 2.6 s
    /// at 10 s⁻¹ in `sim batch` (contact→seated p95 over the full envelope on the
    /// identified model 7.5 and 6.3 s; 6.0 s at 20 s⁻¹, where `k·τ` nears the overshoot;
    /// all with a 0.3 s settle after each move that the evaluation no longer makes, which
    /// leaves 1.8 s and 5.5 s).
    fn default() -> Self {
        Self {
            gain_per_s: 10.0,
            max_linear_m_s: 0.1,
            max_angular_rad_s: 0.3,
            arrive_position_m: 0.2e-3,
            arrive_angle_rad: 0.05_f64.to_radians(),
        }
    }
}

/// One step of a move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveStep {
    /// The TCP twist to command, in the base frame (zero once arrived).
    pub twist_b: Twist<Base>,
    /// Within both tolerances.
    pub arrived: bool,
    /// The remaining distance (m).
    pub distance_m: f64,
    /// The remaining angle (rad).
    pub angle_rad: f64,
}

fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

/// The command that moves `tcp` towards `target`.
#[must_use]
pub fn servo_step(
    tcp: &Pose<Base, Charger>,
    target: &Pose<Base, Charger>,
    limits: &MoveLimits,
) -> MoveStep {
    let (now, goal) = (tcp.isometry(), target.isometry());
    let e_p = goal.translation.vector - now.translation.vector;
    let e_r = (goal.rotation * now.rotation.inverse()).scaled_axis();
    let (distance_m, angle_rad) = (e_p.norm(), e_r.norm());
    let arrived = distance_m <= limits.arrive_position_m && angle_rad <= limits.arrive_angle_rad;
    let twist_b = if arrived {
        Twist::zero()
    } else {
        Twist::new(
            clamp_norm(e_p * limits.gain_per_s, limits.max_linear_m_s),
            clamp_norm(e_r * limits.gain_per_s, limits.max_angular_rad_s),
        )
    };
    MoveStep {
        twist_b,
        arrived,
        distance_m,
        angle_rad,
    }
}

/// How the arm gives way to a load it was left holding: a stop against a plug that stuck
/// (a move that met its force limit pulling a jammed plug stops with the arm's spring
/// stretched, and holds that force on the car). From there no force-limited law can
/// start — its first reading is over the limit — so the arm first yields to the load, a
/// pure admittance along the wrench the charger meets, `v = F/D`, `ω = τ/D_r` (the
/// reaction opposes the arm: yielding moves with it), until every component is down to
/// the relieved level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct YieldLimits {
    /// Relieved once every force component is at most this (N).
    pub relieved_n: f64,
    /// …and every torque component at most this (N·m).
    pub relieved_nm: f64,
    /// The linear damping `D` (N·s/m).
    pub damping_n_s_m: f64,
    /// The angular damping `D_r` (N·m·s/rad).
    pub damping_nm_s_rad: f64,
    /// Largest |v| (m/s).
    pub max_linear_m_s: f64,
    /// Largest |ω| (rad/s).
    pub max_angular_rad_s: f64,
}

impl YieldLimits {
    /// Relieved at half the controller's limits (the plug-out then starts well inside
    /// them). The dampings make the unloading slow against the arm's own give (about
    /// 11 N/mm and 1100 N·m/rad on a UR10 with the charger: time constants of 0.4 s and
    /// 0.2 s, far above the 10–20 ms the sensor's readings lag), capped at 10 mm/s and
    /// 0.05 rad/s.
    #[must_use]
    pub fn half_of(max_force_n: f64, max_torque_nm: f64) -> Self {
        Self {
            relieved_n: 0.5 * max_force_n,
            relieved_nm: 0.5 * max_torque_nm,
            damping_n_s_m: 5_000.0,
            damping_nm_s_rad: 200.0,
            max_linear_m_s: 0.01,
            max_angular_rad_s: 0.05,
        }
    }

    /// Whether `wrench_c` is down to the relieved level.
    #[must_use]
    pub fn relieved(&self, wrench_c: &Wrench<Charger>) -> bool {
        wrench_c.force_n.abs().max() <= self.relieved_n
            && wrench_c.torque_nm.abs().max() <= self.relieved_nm
    }

    /// The twist (charger frame) that yields to `wrench_c`; zero once relieved.
    #[must_use]
    pub fn step(&self, wrench_c: &Wrench<Charger>) -> Twist<Charger> {
        if self.relieved(wrench_c) {
            return Twist::zero();
        }
        Twist::new(
            clamp_norm(wrench_c.force_n / self.damping_n_s_m, self.max_linear_m_s),
            clamp_norm(
                wrench_c.torque_nm / self.damping_nm_s_rad,
                self.max_angular_rad_s,
            ),
        )
    }
}

/// Where a plug-in attempt that failed backs off to: straight back along the charger's
/// own axis, keeping its orientation and sideways position, until the face is `standoff_m`
/// in front of the estimated mouth (measured along the estimated socket axis). Straight
/// back, because the plug may still be in the mouth: turning it there would lever it.
#[must_use]
pub fn back_off_pose(
    tcp: &Pose<Base, Charger>,
    estimate: &Pose<Base, Socket>,
    standoff_m: f64,
) -> Pose<Base, Charger> {
    let (tcp, est) = (tcp.isometry(), estimate.isometry());
    let axis_est = est.rotation * Vector3::z();
    let axis_c = tcp.rotation * Vector3::z();
    let depth_m = (tcp.translation.vector - est.translation.vector).dot(&axis_est);
    // The charger's axis is within a few degrees of the estimate's: the cosine is near 1.
    let back_m = (depth_m + standoff_m) / axis_c.dot(&axis_est).max(0.5);
    Pose::from_isometry(Isometry3::from_parts(
        Translation3::from(tcp.translation.vector - axis_c * back_m),
        tcp.rotation,
    ))
}

/// The largest turn past the estimate a retry makes (rad), 5°: a failed attempt can turn
/// much further (17° with its face on the car's body beside the mouth). Measured over
/// ±10° × ±5 mm × ±3° yaw, 1 000 trials on each of seeds 1–3, with an ideal link and with
/// 8.3 ms (`sim batch`), failures in all 6 000: 30 when every retry returns to the
/// estimate; 22, 16, 17 and 21 with a counter-turn of at most 3°, 5°, 7° and 10°.
pub const MAX_COUNTER_TURN_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;

/// How a retry turns the charger before it tries again ([`retry_pose`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RetryTurn {
    /// Back to the estimate's orientation.
    Estimate,
    /// Past the estimate, by as much as the failed attempt had turned away from it (at
    /// most [`MAX_COUNTER_TURN_RAD`]): the compliance that turned the plug one way while
    /// it failed was, likelier than not, turned the wrong way by a push on its rim.
    AgainstTheFailedTurn,
}

impl RetryTurn {
    /// The turn for the retry numbered `retry` (1 for the first): the estimate first,
    /// then against the turn that failed from it. Retrying from the estimate twice would
    /// repeat the same failure (the physics, and the controller, are deterministic); an
    /// attempt that failed from the estimate says which way not to turn.
    #[must_use]
    pub const fn for_retry(retry: u32) -> Self {
        if retry <= 1 {
            Self::Estimate
        } else {
            Self::AgainstTheFailedTurn
        }
    }
}

/// Where the next attempt starts from, after [`back_off_pose`]: `standoff_m` in front of
/// the estimated mouth, keeping the sideways position the failed attempt's compliance
/// found, oriented as `turn` says. The failed attempt's turn is the part not to trust: a
/// face resting on the chamfer at one side of the mouth is turned by the push on its
/// rim, not by the socket's axis (`evaluation` measures what this recovers).
#[must_use]
pub fn retry_pose(
    tcp: &Pose<Base, Charger>,
    estimate: &Pose<Base, Socket>,
    standoff_m: f64,
    turn: RetryTurn,
) -> Pose<Base, Charger> {
    let est = estimate.isometry();
    let offset_s =
        est.inverse_transform_vector(&(tcp.isometry().translation.vector - est.translation.vector));
    let in_front_s = Vector3::new(offset_s.x, offset_s.y, -standoff_m);
    let rotation = match turn {
        RetryTurn::Estimate => est.rotation,
        RetryTurn::AgainstTheFailedTurn => {
            // The failed turn in the estimate's frame, undone twice: once back to the
            // estimate, once as far again beyond it (at most MAX_COUNTER_TURN_RAD). After
            // an attempt that itself started past the estimate, this turns back across.
            let failed_turn = est.rotation.inverse() * tcp.isometry().rotation;
            let counter = failed_turn.inverse().scaled_axis();
            let counter =
                counter * (MAX_COUNTER_TURN_RAD / counter.norm().max(MAX_COUNTER_TURN_RAD));
            est.rotation * UnitQuaternion::from_scaled_axis(counter)
        }
    };
    Pose::from_isometry(Isometry3::from_parts(
        Translation3::from(est.translation.vector + est.rotation * in_front_s),
        rotation,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yielding_moves_with_the_load_until_it_is_relieved_and_not_past_it() {
        let limits = YieldLimits::half_of(120.0, 10.0);
        // A plug held back with 132 N by an arm of 11.4 N/mm: the TCP must go 11.6 mm
        // towards the socket (+z) to let go of it. The loop sees each reading 20 ms late.
        let k_n_m = 11_400.0;
        let mut to_go_m = 132.0 / k_n_m;
        let dt_s = 0.002;
        let mut readings = std::collections::VecDeque::from(vec![132.0; 10]);
        let mut t_s = 0.0;
        loop {
            let fz = readings.pop_front().unwrap();
            let w = Wrench::<Charger>::new(Vector3::new(0.0, 0.0, fz), Vector3::zeros());
            if limits.relieved(&w) {
                break;
            }
            let v = limits.step(&w);
            assert!(v.linear_m_s.z > 0.0, "yields towards the socket: {v:?}");
            assert!(v.linear_m_s.norm() <= limits.max_linear_m_s + 1e-12);
            to_go_m -= v.linear_m_s.z * dt_s;
            readings.push_back(k_n_m * to_go_m);
            t_s += dt_s;
            assert!(t_s < 3.0, "still {fz:.1} N after 3 s");
        }
        // Relieved at 60 N, and the arm did not push the plug back in on the way.
        assert!(to_go_m > 0.0 && k_n_m * to_go_m <= 60.0, "{to_go_m}");
        assert!(t_s > 0.3, "{t_s}: faster than the cap allows for 6 mm");
        // A twist about the axis yields the same way; a relieved wrench commands nothing.
        let twist = limits.step(&Wrench::new(Vector3::zeros(), Vector3::new(0.0, -8.0, 0.0)));
        assert!(twist.angular_rad_s.y < 0.0 && twist.linear_m_s == Vector3::zeros());
        let quiet = Wrench::<Charger>::new(Vector3::new(59.0, -59.0, 59.0), Vector3::zeros());
        assert_eq!(limits.step(&quiet), Twist::zero());
    }
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn pose(x: f64, y: f64, z: f64, rz: f64) -> Pose<Base, Charger> {
        Pose::from_isometry(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, rz),
        ))
    }

    #[test]
    fn a_far_target_is_approached_at_the_speed_cap_along_the_straight_line() {
        let l = MoveLimits::default();
        let s = servo_step(&pose(0.0, 0.0, 0.0, 0.0), &pose(0.3, 0.4, 0.0, 0.0), &l);
        assert!((s.twist_b.linear_m_s.norm() - l.max_linear_m_s).abs() < 1e-12);
        let dir = s.twist_b.linear_m_s / s.twist_b.linear_m_s.norm();
        assert!((dir - Vector3::new(0.6, 0.8, 0.0)).norm() < 1e-12);
        assert!((s.distance_m - 0.5).abs() < 1e-12 && !s.arrived);
    }

    #[test]
    fn the_rotation_command_turns_towards_the_target_about_the_shortest_axis() {
        let l = MoveLimits::default();
        // An error of half what the cap allows at this gain: proportional, not capped.
        let error_rad = 0.5 * l.max_angular_rad_s / l.gain_per_s;
        let s = servo_step(
            &pose(0.0, 0.0, 0.0, 0.1),
            &pose(0.0, 0.0, 0.0, 0.1 + error_rad),
            &l,
        );
        let w = s.twist_b.angular_rad_s;
        assert!((w.z - error_rad * l.gain_per_s).abs() < 1e-9, "{w:?}");
        assert!(w.x.abs() < 1e-12 && w.y.abs() < 1e-12);
    }

    #[test]
    fn a_retry_backs_off_along_the_charger_axis_then_turns_back_to_the_estimate_then_past_it() {
        // The estimate: the socket axis along base +x, its mouth at x = 0.8 m.
        let estimate: Pose<Base, Socket> = Pose::from_isometry(Isometry3::from_parts(
            Translation3::new(0.8, 0.0, 0.6),
            UnitQuaternion::rotation_between(&Vector3::z(), &Vector3::x()).unwrap(),
        ));
        let est = estimate.isometry();
        // The plug 7 mm in, 2 mm to the side, turned 5° about the estimate's y.
        let turned = est.rotation * UnitQuaternion::from_euler_angles(0.0, 5f64.to_radians(), 0.0);
        let face = est * nalgebra::Point3::new(0.0, 0.002, 0.007);
        let tcp: Pose<Base, Charger> = Pose::from_isometry(Isometry3::from_parts(
            Translation3::from(face.coords),
            turned,
        ));
        let depth = |p: &Pose<Base, Charger>| {
            (p.isometry().translation.vector - est.translation.vector)
                .dot(&(est.rotation * Vector3::z()))
        };
        let back = back_off_pose(&tcp, &estimate, 0.008);
        assert!((depth(&back) + 0.008).abs() < 1e-12, "{}", depth(&back));
        assert_eq!(back.isometry().rotation, turned);
        let moved = back.isometry().translation.vector - tcp.isometry().translation.vector;
        let axis = turned * Vector3::z();
        assert!(
            moved.cross(&axis).norm() < 1e-12 && moved.dot(&axis) < 0.0,
            "straight back"
        );

        let again = retry_pose(&back, &estimate, 0.008, RetryTurn::Estimate);
        assert!((again.isometry().rotation.angle_to(&est.rotation)).abs() < 1e-12);
        assert!((depth(&again) + 0.008).abs() < 1e-12);
        // The sideways position is the backed-off one, in the estimate's x–y.
        let side = |p: &Pose<Base, Charger>| {
            est.inverse_transform_vector(
                &(p.isometry().translation.vector - est.translation.vector),
            )
            .xy()
        };
        assert!((side(&again) - side(&back)).norm() < 1e-12);

        // A second retry turns as far past the estimate as the failed attempt turned away
        // from it: 5° about the estimate's y, the other way …
        let against = retry_pose(&back, &estimate, 0.008, RetryTurn::AgainstTheFailedTurn);
        let mirrored =
            est.rotation * UnitQuaternion::from_euler_angles(0.0, -5f64.to_radians(), 0.0);
        assert!(against.isometry().rotation.angle_to(&mirrored) < 1e-9);
        assert!((side(&against) - side(&back)).norm() < 1e-12);
        // … but never more than MAX_COUNTER_TURN_RAD past it.
        let far = est.rotation * UnitQuaternion::from_euler_angles(0.0, 17f64.to_radians(), 0.0);
        let far_tcp = Pose::from_isometry(Isometry3::from_parts(back.isometry().translation, far));
        let capped = retry_pose(&far_tcp, &estimate, 0.008, RetryTurn::AgainstTheFailedTurn);
        let limit =
            est.rotation * UnitQuaternion::from_euler_angles(0.0, -MAX_COUNTER_TURN_RAD, 0.0);
        assert!(capped.isometry().rotation.angle_to(&limit) < 1e-9);
        assert_eq!(RetryTurn::for_retry(1), RetryTurn::Estimate);
        assert_eq!(RetryTurn::for_retry(2), RetryTurn::AgainstTheFailedTurn);
    }

    #[test]
    fn integrating_the_command_arrives_without_overshoot() {
        let l = MoveLimits::default();
        let target = pose(0.1, -0.05, 0.02, 0.2);
        let mut p = pose(0.0, 0.0, 0.0, 0.0);
        let dt = 0.008;
        let mut last = f64::INFINITY;
        for _ in 0..2000 {
            let s = servo_step(&p, &target, &l);
            if s.arrived {
                assert_eq!(s.twist_b, Twist::zero());
                return;
            }
            assert!(s.distance_m <= last + 1e-12, "the distance grew");
            last = s.distance_m;
            let iso = p.isometry();
            let rot = UnitQuaternion::from_scaled_axis(s.twist_b.angular_rad_s * dt) * iso.rotation;
            let pos = iso.translation.vector + s.twist_b.linear_m_s * dt;
            p = Pose::from_isometry(Isometry3::from_parts(Translation3::from(pos), rot));
        }
        panic!("did not arrive in 16 s");
    }
}
