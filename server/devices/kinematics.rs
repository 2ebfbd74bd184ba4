//! A UR arm's kinematics: the generations' DH parameters, forward kinematics, the
//! geometric Jacobian and numerical inverse kinematics. Both the simulator (which moves
//! its arm by them) and the API (which refuses a socket the arm cannot reach before
//! anything moves) need them, so they live with the devices' vocabulary. Pure.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{
    Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6,
};
use serde::{Deserialize, Serialize};

use super::ControllerKind;
use crate::frames::{Base, Charger, Flange, Pose};

/// Number of joints of a UR arm.
pub const JOINTS: usize = 6;

/// Position and orientation errors below which inverse kinematics has converged.
const IK_TOLERANCE_M: f64 = 1e-9;

const IK_TOLERANCE_RAD: f64 = 1e-9;

/// Iterations of the Levenberg–Marquardt loop before giving up: from a seed in the
/// right configuration it converges in about ten; the rest is for far seeds.
const IK_MAX_ITERATIONS: u32 = 200;

/// Largest joint change of one IK iteration: a linearisation is only trusted this far.
const IK_MAX_STEP_RAD: f64 = 0.5;

/// Bounds of the adaptive damping `λ²` of the IK loop.
const IK_LAMBDA2_START: f64 = 1e-3;

const IK_LAMBDA2_MIN: f64 = 1e-12;

const IK_LAMBDA2_MAX: f64 = 1e3;

/// `sin α_i`, `cos α_i` for `α = [π/2, 0, 0, π/2, −π/2, 0]`, exact: `cos(π/2)` in floating
/// point is 6e-17, which would put a spurious 1e-17 in every transform.
const SIN_ALPHA: [f64; JOINTS] = [1.0, 0.0, 0.0, 1.0, -1.0, 0.0];

const COS_ALPHA: [f64; JOINTS] = [0.0, 1.0, 1.0, 0.0, 0.0, 1.0];

/// Which UR10 generation a station has (simulated or real).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UrModel {
    /// The UR10 on a CB3 controller: 125 Hz.
    Cb3Ur10,
    /// The UR10e on an e-Series controller: 500 Hz.
    ESeriesUr10e,
}

/// Standard DH parameters of one arm (m, rad), joint 1 first.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DhParams {
    /// Link offsets `d_i` (m).
    pub d_m: [f64; JOINTS],
    /// Link lengths `a_i` (m).
    pub a_m: [f64; JOINTS],
    /// Link twists `α_i` (rad).
    pub alpha_rad: [f64; JOINTS],
}

/// The same for every UR arm.
const ALPHA_RAD: [f64; JOINTS] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];

impl UrModel {
    /// DH parameters as UR publishes them (`docs/protocols/ur10.md`, "Kinematics").
    #[must_use]
    pub const fn dh(self) -> DhParams {
        match self {
            Self::Cb3Ur10 => DhParams {
                d_m: [0.1273, 0.0, 0.0, 0.163_941, 0.1157, 0.0922],
                a_m: [0.0, -0.612, -0.5723, 0.0, 0.0, 0.0],
                alpha_rad: ALPHA_RAD,
            },
            Self::ESeriesUr10e => DhParams {
                d_m: [0.1807, 0.0, 0.0, 0.174_15, 0.119_85, 0.116_55],
                a_m: [0.0, -0.6127, -0.571_55, 0.0, 0.0, 0.0],
                alpha_rad: ALPHA_RAD,
            },
        }
    }

    /// The controller's cycle rate (Hz): 125 on CB3, 500 on e-Series.
    #[must_use]
    pub const fn control_rate_hz(self) -> f64 {
        match self {
            Self::Cb3Ur10 => 125.0,
            Self::ESeriesUr10e => 500.0,
        }
    }

    /// One controller cycle (s).
    #[must_use]
    pub fn control_period_s(self) -> f64 {
        1.0 / self.control_rate_hz()
    }

    /// Joint speed limits (rad/s), joint 1 (base) first.
    ///
    /// Source: UR's own `Universal_Robots_ROS2_Description` `config/ur10/joint_limits.yaml`
    /// and `config/ur10e/joint_limits.yaml`, which cite the UR10/CB3 manual 3.13 and the
    /// UR10e manual 5.8: base and shoulder 120°/s, elbow and the three wrists 180°/s — for
    /// both generations (the UR10e's elbow is 180°/s there, not 120°/s).
    #[must_use]
    pub fn joint_speed_limits_rad_s(self) -> [f64; JOINTS] {
        let slow = 120_f64.to_radians();
        let fast = 180_f64.to_radians();
        match self {
            Self::Cb3Ur10 | Self::ESeriesUr10e => [slow, slow, fast, fast, fast, fast],
        }
    }

    /// A start configuration: the base turned half a turn so the arm reaches toward base
    /// +x, the upper arm nearly vertical, the elbow up and bent about 90° (far from the
    /// stretched-arm singularity), wrist 1 levelling the hand so the flange's z axis is
    /// horizontal along base +x (the charger points at a car in front of the robot), and
    /// wrist 2 at +90° (far from the wrist singularity at 0). The flange is then about
    /// 0.7 m in front of the base and 0.6 m up (UR10: (0.71, 0.16, 0.59) m; UR10e:
    /// (0.73, 0.17, 0.64) m) — a good IK seed for the charger in front of a car's
    /// charging flap.
    #[must_use]
    pub const fn home_q(self) -> [f64; JOINTS] {
        // q2 + q3 + q4 = 0 keeps the hand level; the same angles suit both generations,
        // whose links differ by a few centimetres.
        [PI, -1.5, 1.55, -0.05, FRAC_PI_2, 0.0]
    }

    /// Forward kinematics: the pose of UR's `tool0` in the base frame. Non-finite joints
    /// give a non-finite pose (no panic).
    #[must_use]
    pub fn flange_pose(self, q_rad: &[f64; JOINTS]) -> Pose<Base, Flange> {
        Pose::from_isometry(chain(self, q_rad).flange_isometry())
    }

    /// The pose of the TCP `tcp` (mounted on the flange) in the base frame.
    #[must_use]
    pub fn tcp_pose(
        self,
        q_rad: &[f64; JOINTS],
        tcp: &Pose<Flange, Charger>,
    ) -> Pose<Base, Charger> {
        self.flange_pose(q_rad).then(tcp)
    }

    /// The 6×6 geometric Jacobian of the TCP `tcp`: `[v; ω] = J q̇` with `v` the
    /// velocity of the TCP point and `ω` the angular velocity, both in the base frame.
    #[must_use]
    pub fn jacobian(self, q_rad: &[f64; JOINTS], tcp: &Pose<Flange, Charger>) -> Matrix6<f64> {
        let ch = chain(self, q_rad);
        ch.jacobian(&tcp.isometry().translation.vector)
    }
}

/// Why inverse kinematics gave no solution.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    /// An input had a NaN or infinite component.
    #[error("inverse kinematics: {what} is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// The iterations ended without reaching the tolerance: the pose is out of reach, or
    /// the seed is in a configuration that cannot get there without passing a
    /// singularity.
    #[error(
        "inverse kinematics did not converge after {iterations} iterations: \
         residual {position_residual_m:.3e} m, {orientation_residual_rad:.3e} rad"
    )]
    NotConverged {
        /// Iterations run.
        iterations: u32,
        /// Distance (m) of the best TCP position from the target.
        position_residual_m: f64,
        /// Angle (rad) of the best TCP orientation from the target.
        orientation_residual_rad: f64,
    },
}

/// Numerical inverse kinematics: joints that put the TCP `tcp` at `target`, found by
/// Levenberg–Marquardt (damped least squares with adaptive damping) from `seed_q`, to
/// 1e-9 m and 1e-9 rad.
///
/// The solution is the one the iterations reach from the seed, so a seed in the wanted
/// configuration (shoulder, elbow, wrist) gives a solution in it. Each joint is returned
/// within π of its seed value (a joint is the same angle modulo 2π, and a controller that
/// moves there should not make a full turn), and within UR's ±2π range.
///
/// # Errors
/// [`IkError::NonFinite`] for a non-finite input, [`IkError::NotConverged`] with the
/// residual when the target is out of reach.
pub fn inverse_kinematics(
    model: UrModel,
    target: &Pose<Base, Charger>,
    tcp: &Pose<Flange, Charger>,
    seed_q: [f64; JOINTS],
) -> Result<[f64; JOINTS], IkError> {
    if !isometry_is_finite(target.isometry()) {
        return Err(IkError::NonFinite {
            what: "target pose",
        });
    }
    if !isometry_is_finite(tcp.isometry()) {
        return Err(IkError::NonFinite { what: "tcp offset" });
    }
    if !seed_q.iter().all(|q| q.is_finite()) {
        return Err(IkError::NonFinite {
            what: "seed joints",
        });
    }
    let target = target.isometry();
    let tcp = tcp.isometry();
    let converged = |e: &Vector6<f64>| {
        e.fixed_rows::<3>(0).norm() < IK_TOLERANCE_M
            && e.fixed_rows::<3>(3).norm() < IK_TOLERANCE_RAD
    };

    let mut q = seed_q;
    let mut ch = chain(model, &q);
    let mut err = pose_error(target, &(ch.flange_isometry() * tcp));
    let mut cost = err.norm_squared();
    let mut lambda2 = IK_LAMBDA2_START;
    for _ in 0..IK_MAX_ITERATIONS {
        if converged(&err) {
            return Ok(unwrap_near(q, &seed_q));
        }
        let j = ch.jacobian(&tcp.translation.vector);
        let Some(mut dq) = dls_solve(&j, lambda2, &err) else {
            lambda2 = (lambda2 * 10.0).min(IK_LAMBDA2_MAX);
            continue;
        };
        let largest = dq.amax();
        if largest > IK_MAX_STEP_RAD {
            dq *= IK_MAX_STEP_RAD / largest;
        }
        let q_try = add(&q, &dq);
        let ch_try = chain(model, &q_try);
        let err_try = pose_error(target, &(ch_try.flange_isometry() * tcp));
        let cost_try = err_try.norm_squared();
        if cost_try < cost {
            (q, ch, err, cost) = (q_try, ch_try, err_try, cost_try);
            lambda2 = (lambda2 * 0.1).max(IK_LAMBDA2_MIN);
        } else {
            lambda2 = (lambda2 * 10.0).min(IK_LAMBDA2_MAX);
        }
    }
    if converged(&err) {
        return Ok(unwrap_near(q, &seed_q));
    }
    Err(IkError::NotConverged {
        iterations: IK_MAX_ITERATIONS,
        position_residual_m: err.fixed_rows::<3>(0).norm(),
        orientation_residual_rad: err.fixed_rows::<3>(3).norm(),
    })
}

/// The kinematic chain at one joint configuration: what FK and the Jacobian both need.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Chain {
    /// Axis of joint `i` (the `z` of DH frame `i−1`) in the base frame.
    pub(crate) axis: [Vector3<f64>; JOINTS],
    /// A point on that axis (the origin of DH frame `i−1`).
    pub(crate) origin: [Vector3<f64>; JOINTS],
    pub(crate) flange_rot: Matrix3<f64>,
    pub(crate) flange_pos: Vector3<f64>,
    /// The same as an isometry, converted once: every pose query needs it.
    pub(crate) flange: Isometry3<f64>,
}

impl Chain {
    pub(crate) const fn flange_isometry(&self) -> Isometry3<f64> {
        self.flange
    }

    /// Geometric Jacobian of the point `tcp_in_flange_m` (flange coordinates).
    pub(crate) fn jacobian(&self, tcp_in_flange_m: &Vector3<f64>) -> Matrix6<f64> {
        let p = self.flange_pos + self.flange_rot * tcp_in_flange_m;
        let mut j = Matrix6::zeros();
        for (i, (z, o)) in self.axis.iter().zip(&self.origin).enumerate() {
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&z.cross(&(p - o)));
            j.fixed_view_mut::<3, 1>(3, i).copy_from(z);
        }
        j
    }
}

/// Forward kinematics with the intermediate axes, by the DH product.
pub(crate) fn chain(model: UrModel, q_rad: &[f64; JOINTS]) -> Chain {
    let dh = model.dh();
    let mut rot = Matrix3::identity();
    let mut pos = Vector3::zeros();
    let mut axis = [Vector3::zeros(); JOINTS];
    let mut origin = [Vector3::zeros(); JOINTS];
    for i in 0..JOINTS {
        axis[i] = rot.column(2).into_owned();
        origin[i] = pos;
        let (s, c) = q_rad[i].sin_cos();
        let (sa, ca) = (SIN_ALPHA[i], COS_ALPHA[i]);
        // Rz(q)·Tz(d)·Tx(a)·Rx(α): rotation and the translation in the previous frame.
        let link_rot = Matrix3::new(c, -s * ca, s * sa, s, c * ca, -c * sa, 0.0, sa, ca);
        let link_pos = Vector3::new(dh.a_m[i] * c, dh.a_m[i] * s, dh.d_m[i]);
        pos += rot * link_pos;
        rot *= link_rot;
    }
    let flange = Isometry3::from_parts(
        Translation3::from(pos),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rot)),
    );
    Chain {
        axis,
        origin,
        flange_rot: rot,
        flange_pos: pos,
        flange,
    }
}

/// `Jᵀ(JJᵀ + λ²I)⁻¹` with the 6×6 factorisation done once, for several right-hand sides.
pub(crate) struct DlsSolver<'a> {
    j: &'a Matrix6<f64>,
    chol: nalgebra::Cholesky<f64, nalgebra::U6>,
}

impl<'a> DlsSolver<'a> {
    pub(crate) fn new(j: &'a Matrix6<f64>, lambda2: f64) -> Option<Self> {
        let a = j * j.transpose() + Matrix6::identity() * lambda2;
        Some(Self {
            j,
            chol: a.cholesky()?,
        })
    }

    pub(crate) fn solve(&self, v: &Vector6<f64>) -> Vector6<f64> {
        self.j.transpose() * self.chol.solve(v)
    }
}

pub(crate) fn dls_solve(j: &Matrix6<f64>, lambda2: f64, v: &Vector6<f64>) -> Option<Vector6<f64>> {
    DlsSolver::new(j, lambda2).map(|s| s.solve(v))
}

/// `[p_target − p; rotation vector of R_target·Rᵀ]`, both in the base frame.
pub(crate) fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = rotation_vector(&(target.rotation * current.rotation.inverse()));
    stack(&dp, &dr)
}

/// The rotation vector (axis × angle, angle in [0, π]) of a unit quaternion, accurate for
/// small angles: nalgebra's `angle()` goes through `acos(w)`, which resolves nothing below
/// about 1e-8 rad — too coarse for a 1e-9 rad tolerance.
pub(crate) fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let s = v.norm();
    // The angle is 2·atan2(s, w). Below s/w = 1e-3 (every per-step error) its series
    // 2/w·(1 − r²/3), r = s/w, is exact to 2e-13 relative and skips the atan2.
    let r = s / w;
    if r < 1e-3 {
        v * (2.0 / w * (1.0 - r * r / 3.0))
    } else {
        v * (2.0 * s.atan2(w) / s)
    }
}

/// Each joint within π of its seed, then within UR's ±2π.
pub(crate) fn unwrap_near(q: [f64; JOINTS], seed: &[f64; JOINTS]) -> [f64; JOINTS] {
    let mut out = q;
    for (x, s) in out.iter_mut().zip(seed) {
        let d = *x - s;
        *x = s + (d - TAU * (d / TAU).round());
        if *x > TAU {
            *x -= TAU;
        } else if *x < -TAU {
            *x += TAU;
        }
    }
    out
}

pub(crate) fn add(q: &[f64; JOINTS], dq: &Vector6<f64>) -> [f64; JOINTS] {
    let mut out = *q;
    for (x, d) in out.iter_mut().zip(dq.iter()) {
        *x += d;
    }
    out
}

pub(crate) fn stack(a: &Vector3<f64>, b: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(a.x, a.y, a.z, b.x, b.y, b.z)
}

pub(crate) fn isometry_is_finite(iso: &Isometry3<f64>) -> bool {
    iso.translation.vector.iter().all(|v| v.is_finite())
        && iso.rotation.coords.iter().all(|v| v.is_finite())
}

impl UrModel {
    /// The arm a controller generation drives: a UR10 on CB3, a UR10e on e-Series.
    #[must_use]
    pub const fn for_controller(kind: ControllerKind) -> Self {
        match kind {
            ControllerKind::Cb3 => Self::Cb3Ur10,
            ControllerKind::ESeries => Self::ESeriesUr10e,
        }
    }
}
