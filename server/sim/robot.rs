//! The simulated UR10 arm at the controller level: kinematics, `speedl`/`stopl` with
//! UR's semantics, speed scaling at the joint speed limits, and the protective stop.
//!
//! # Kinematics
//! Standard Denavit–Hartenberg as Universal Robots publishes it (`docs/protocols/ur10.md`,
//! "Kinematics"):
//! `T_i = Rz(q_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)` with `α = [π/2, 0, 0, π/2, −π/2, 0]`,
//! `a1 = a4 = a5 = a6 = 0`. The chain ends at UR's `tool0` ([`Flange`]); the charger's
//! TCP ([`Charger`]) is a fixed `Pose<Flange, Charger>` on top of it. The Jacobian is
//! the geometric one of the TCP: rows 0–2 the linear velocity of the TCP point, rows
//! 3–5 the angular velocity, both in the base frame — exactly the twist `speedl` takes.
//!
//! # Motion model
//! The arm is kinematic and position controlled (a real UR tracks its joint targets
//! within a fraction of a millimetre at these speeds, so the contact forces are the
//! world's business, not this module's). Each [`Ur10::step`]:
//!
//! 1. scales the commanded twist down so no joint would exceed its speed limit at the
//!    current joints (UR's speed scaling, RTDE `speed_scaling`; both parts by the same
//!    factor, so the TCP keeps the commanded direction);
//! 2. ramps the executed TCP twist toward it with the acceleration limit: the change of
//!    the linear part is limited in norm to `a·dt`, of the angular part to `a·dt` in
//!    rad/s (URScript's default `aRot = a`). The ramp is piecewise linear in continuous
//!    time, and the step uses its exact mean, so position does not depend on the step;
//! 3. integrates that mean twist into a reference TCP pose — UR's speedl is a Cartesian
//!    trajectory, so a straight-line command gives a straight line, not the curve that
//!    pure resolved-rate integration drifts onto;
//! 4. takes a damped-least-squares step `dq = Jᵀ(JJᵀ + λ²I)⁻¹ e` from the current joints
//!    toward that reference (`e` = position and rotation-vector error; one Newton
//!    iteration of inverse kinematics, and a second one in the rare step that leaves
//!    more than 1e-8 behind), scales `dq` uniformly if a joint would still exceed its
//!    limit, and sets `q += dq`, `q̇ = dq/dt` (semi-implicit). The error left behind does
//!    not accumulate: the next step corrects it. Measured: a straight line at 0.05 m/s
//!    stays within 5e-9 m of the line at 125 Hz and at 500 Hz.
//!
//! If the arm cannot follow the reference (a singularity, a joint-limit scaling), the
//! reference is reset to the actual pose instead of being chased: a real controller
//! replans from where the arm is; it does not sprint to catch up.
//!
//! The reported TCP twist ([`Ur10::tcp_twist`]) is the mean over the last step (the
//! displacement over `dt`, equal to `J·q̇` at mid-step to second order), so integrating
//! it reproduces the reported poses.
//!
//! # Modes
//! [`RobotMode`] and [`SafetyMode`] mirror the values RTDE reports. A new arm is powered,
//! its brakes released and in [`RobotMode::Running`] (what the simulator world needs);
//! [`Ur10::power_off`], [`Ur10::power_on`] and [`Ur10::brake_release`] model the
//! dashboard's start-up sequence for the simulated station.
//!
//! Pure: no I/O, no clock — time is the sum of the `dt_s` given to [`Ur10::step`].
//! Deterministic, and no input makes it panic: invalid commands are errors, invalid
//! time steps are ignored.

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::devices::kinematics::{
    Chain, DlsSolver, add, chain, isometry_is_finite, pose_error, stack,
};
pub use crate::devices::kinematics::{DhParams, IkError, JOINTS, UrModel, inverse_kinematics};
use crate::devices::{RobotMode, SafetyMode};
use crate::frames::{Base, Charger, Flange, Pose, Twist};

/// Deceleration of a protective stop and of a program halted by a rejected command
/// (m/s² for the TCP's linear velocity, the same number in rad/s² for its angular
/// velocity), applied along the path (stop category 2). An assumption: UR publishes
/// stopping times and distances per joint for category 0 and 1 stops, not a TCP
/// deceleration; 10 m/s² stops the TCP from 0.25 m/s within 3.1 mm and 25 ms, the
/// order of what a UR10 does at insertion speeds.
pub const HALT_DECEL_M_S2: f64 = 10.0;

/// A protective stop cannot be unlocked before this long after it occurred (the
/// dashboard's "Cannot unlock protective stop until 5s after occurrence").
pub const UNLOCK_DELAY_S: f64 = 5.0;

/// Damping of the per-step least-squares solve. Small: away from singularities it
/// changes the solution by a relative `λ²/σ²` (≈ 1e-5), which the next step's pose
/// correction removes; near one it keeps the joint speeds finite, and speed scaling
/// then slows the TCP down as a real UR does.
const STEP_DAMPING: f64 = 1e-3;

/// A command timer at or below this is expired: a timer of 8 ms counted down by 32
/// physics sub-steps of 0.25 ms can end at ±1e-18 s, which must not read as "1e-18 s
/// left" (one more sub-step at full speed) nor as "expired early".
const TIMER_EPSILON_S: f64 = 1e-9;

/// Residual of the first Newton step of [`Ur10::step`] above which a second one is
/// taken. At 500 Hz and below 0.25 m/s the first step leaves less than this; at 125 Hz a
/// fast rotation leaves 1e-5, which the second brings below 1e-9.
const REFINE_M: f64 = 1e-8;
const REFINE_RAD: f64 = 1e-8;

/// Reference-pose tracking errors beyond which the reference is reset to the actual
/// pose (module docs). Normal tracking errors are below 1e-6 m.
const TRACKING_RESET_M: f64 = 1e-3;
const TRACKING_RESET_RAD: f64 = 1e-3;

/// Why the arm refused something.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RobotError {
    /// A command or state had a NaN or infinite component.
    #[error("{what} is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
    },
    /// An acceleration must be positive: with zero the arm would never reach the command,
    /// nor stop after it.
    #[error("acceleration must be positive, got {value} m/s²")]
    AccelNotPositive {
        /// What was given.
        value: f64,
    },
    /// A command duration must not be negative.
    #[error("time must not be negative, got {value} s")]
    NegativeTime {
        /// What was given.
        value: f64,
    },
    /// The arm is protectively stopped: motion commands are refused until it is unlocked.
    #[error("protective stop: motion refused until the stop is unlocked")]
    ProtectiveStop,
    /// The arm is not in RUNNING mode (powered with brakes released).
    #[error("robot is not running (mode {mode})")]
    NotRunning {
        /// The mode it is in.
        mode: RobotMode,
    },
    /// Brakes cannot be released while the arm is powered off.
    #[error("robot is powered off")]
    PoweredOff,
    /// The unlock came within 5 s of the protective stop.
    #[error(
        "cannot unlock protective stop until 5s after occurrence ({remaining_s:.3} s left); \
         always inspect cause of protective stop before unlocking"
    )]
    UnlockTooEarly {
        /// Seconds until an unlock is accepted.
        remaining_s: f64,
    },
    /// Inverse kinematics found no joints for a requested pose.
    #[error(transparent)]
    Ik(#[from] IkError),
}

/// What the motion generator is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// No command: the arm holds still.
    Idle,
    /// A `speedl` in progress: reach `target` with `accel_m_s2` and hold it for
    /// `remaining_s` more seconds.
    Speed {
        /// The commanded TCP twist (base frame).
        target: Twist<Base>,
        /// Tool acceleration (m/s², and rad/s² for the angular part).
        accel_m_s2: f64,
        /// Time left before the command ends and the arm decelerates.
        remaining_s: f64,
    },
    /// Decelerating to rest (`stopl`, an expired `speedl`, a halt or a protective stop).
    Stopping {
        /// Deceleration (m/s², and rad/s² for the angular part).
        decel_m_s2: f64,
    },
}

/// A simulated UR10 (CB3) or UR10e (e-Series) with the charger's TCP configured.
#[derive(Debug, Clone)]
pub struct Ur10 {
    model: UrModel,
    tcp: Pose<Flange, Charger>,
    speed_limits_rad_s: [f64; JOINTS],
    q_rad: [f64; JOINTS],
    qd_rad_s: [f64; JOINTS],
    /// Kinematics at `q_rad`, kept from the end of the last step: the next step needs it,
    /// and pose queries between steps are then free.
    chain: Chain,
    /// The actual TCP pose at `q_rad`.
    tcp_iso: Isometry3<f64>,
    /// Where the motion generator wants the TCP: the integral of the executed twist.
    reference: Isometry3<f64>,
    /// The TCP twist the generator executes at the end of the last step (after ramping
    /// and speed scaling), from which the next ramp starts.
    executed: Twist<Base>,
    /// The TCP twist the joints really had during the last step, `J·q̇`.
    actual: Twist<Base>,
    motion: Motion,
    robot_mode: RobotMode,
    safety_mode: SafetyMode,
    speed_scaling: f64,
    /// Time since the protective stop, `None` when not stopped.
    since_protective_stop_s: Option<f64>,
}

impl Ur10 {
    /// An arm at rest at joints `q0_rad` with the TCP `tcp`, powered and running.
    ///
    /// # Errors
    /// [`RobotError::NonFinite`] if a joint or the TCP offset is not finite.
    pub fn new(
        model: UrModel,
        q0_rad: [f64; JOINTS],
        tcp: Pose<Flange, Charger>,
    ) -> Result<Self, RobotError> {
        if !q0_rad.iter().all(|q| q.is_finite()) {
            return Err(RobotError::NonFinite {
                what: "joint positions",
            });
        }
        if !isometry_is_finite(tcp.isometry()) {
            return Err(RobotError::NonFinite { what: "tcp offset" });
        }
        let chain = chain(model, &q0_rad);
        let tcp_iso = chain.flange_isometry() * tcp.isometry();
        Ok(Self {
            model,
            tcp,
            speed_limits_rad_s: model.joint_speed_limits_rad_s(),
            q_rad: q0_rad,
            qd_rad_s: [0.0; JOINTS],
            chain,
            tcp_iso,
            reference: tcp_iso,
            executed: Twist::zero(),
            actual: Twist::zero(),
            motion: Motion::Idle,
            robot_mode: RobotMode::Running,
            safety_mode: SafetyMode::Normal,
            speed_scaling: 1.0,
            since_protective_stop_s: None,
        })
    }

    /// An arm at rest with its TCP at `target`, joints from [`inverse_kinematics`] seeded
    /// with `seed_q` (e.g. [`UrModel::home_q`]).
    ///
    /// # Errors
    /// [`RobotError::Ik`] if the pose is out of reach or an input is not finite.
    pub fn at_pose(
        model: UrModel,
        tcp: Pose<Flange, Charger>,
        target: &Pose<Base, Charger>,
        seed_q: [f64; JOINTS],
    ) -> Result<Self, RobotError> {
        let q = inverse_kinematics(model, target, &tcp, seed_q)?;
        Self::new(model, q, tcp)
    }

    /// `speedl(xd, a, t)`: accelerate the TCP toward the twist `xd` (base frame, m/s and
    /// rad/s) with `accel_m_s2` (and the same number in rad/s² for the angular part),
    /// hold it, and after `t_s` seconds decelerate to rest with the same acceleration.
    /// A new call replaces the previous command and restarts the timer; the ramp starts
    /// from the twist being executed, so commands chain smoothly. `t_s = 0` starts the
    /// deceleration at once.
    ///
    /// A rejected command (non-finite, non-positive acceleration, negative time) halts
    /// the arm with [`HALT_DECEL_M_S2`], as a real controller raises a runtime error and
    /// stops the program rather than continue on the previous command. Refusals because
    /// of the arm's state (protective stop, not running) leave the motion as it is.
    ///
    /// # Errors
    /// [`RobotError::ProtectiveStop`], [`RobotError::NotRunning`], and
    /// [`RobotError::NonFinite`], [`RobotError::AccelNotPositive`],
    /// [`RobotError::NegativeTime`] for invalid arguments.
    pub fn speedl(&mut self, xd: Twist<Base>, accel_m_s2: f64, t_s: f64) -> Result<(), RobotError> {
        self.check_can_move()?;
        let valid = if !twist_is_finite(&xd) {
            Err(RobotError::NonFinite {
                what: "speedl twist",
            })
        } else if !t_s.is_finite() {
            Err(RobotError::NonFinite {
                what: "speedl time",
            })
        } else if !(accel_m_s2.is_finite() && accel_m_s2 > 0.0) {
            Err(RobotError::AccelNotPositive { value: accel_m_s2 })
        } else if t_s < 0.0 {
            Err(RobotError::NegativeTime { value: t_s })
        } else {
            Ok(())
        };
        if let Err(e) = valid {
            self.halt();
            return Err(e);
        }
        self.motion = Motion::Speed {
            target: xd,
            accel_m_s2,
            remaining_s: t_s,
        };
        Ok(())
    }

    /// `stopl(a)`: decelerate the TCP to rest with `accel_m_s2`. Stopping is always
    /// possible, so this never fails: an acceleration that is not positive and finite is
    /// replaced by [`HALT_DECEL_M_S2`] (the safe reading of a broken stop request is
    /// "stop hard"). Accepted in any mode; during a protective stop it changes nothing, as
    /// the stop already brakes harder.
    pub fn stopl(&mut self, accel_m_s2: f64) {
        if !(accel_m_s2.is_finite() && accel_m_s2 > 0.0) {
            self.halt();
        } else if self.safety_mode != SafetyMode::ProtectiveStop {
            self.motion = Motion::Stopping {
                decel_m_s2: accel_m_s2,
            };
        }
    }

    /// Protective stop (stop category 2): decelerate along the path with
    /// [`HALT_DECEL_M_S2`], keep power on, refuse motion until
    /// [`Ur10::unlock_protective_stop`]. While already stopped it changes nothing — in
    /// particular it does not restart the 5 s unlock timer, or a contact that persists
    /// while the arm stands still would lock the arm for ever.
    pub fn protective_stop(&mut self) {
        if self.safety_mode == SafetyMode::ProtectiveStop {
            return;
        }
        self.safety_mode = SafetyMode::ProtectiveStop;
        self.since_protective_stop_s = Some(0.0);
        self.motion = Motion::Stopping {
            decel_m_s2: HALT_DECEL_M_S2,
        };
    }

    /// Triggers a protective stop if the magnitude of the TCP force exceeds `limit_n`;
    /// returns whether it did (or would have, when already stopped). A NaN force or limit
    /// counts as exceeded: a force the controller cannot read is not a safe force.
    pub fn check_force_limit(&mut self, tcp_force_n: f64, limit_n: f64) -> bool {
        if tcp_force_n.abs() <= limit_n {
            false
        } else {
            self.protective_stop();
            true
        }
    }

    /// Clears a protective stop (the dashboard's `unlock protective stop`). A no-op when
    /// there is none. The arm stays at rest until the next motion command.
    ///
    /// # Errors
    /// [`RobotError::UnlockTooEarly`] within [`UNLOCK_DELAY_S`] of the stop, with the
    /// time left.
    pub fn unlock_protective_stop(&mut self) -> Result<(), RobotError> {
        let Some(since_s) = self.since_protective_stop_s else {
            return Ok(());
        };
        if since_s < UNLOCK_DELAY_S {
            return Err(RobotError::UnlockTooEarly {
                remaining_s: UNLOCK_DELAY_S - since_s,
            });
        }
        self.safety_mode = SafetyMode::Normal;
        self.since_protective_stop_s = None;
        Ok(())
    }

    /// Cuts arm power: the brakes hold the joints where they are, at once (a real UR
    /// does a category 0 stop), and any command is dropped.
    pub fn power_off(&mut self) {
        self.robot_mode = RobotMode::PowerOff;
        self.freeze();
    }

    /// Powers the arm on: from POWER_OFF to IDLE (brakes still engaged). No-op otherwise.
    pub fn power_on(&mut self) {
        if self.robot_mode == RobotMode::PowerOff {
            self.robot_mode = RobotMode::Idle;
        }
    }

    /// Releases the brakes: from IDLE to RUNNING. No-op when already running.
    ///
    /// # Errors
    /// [`RobotError::PoweredOff`] when the arm is not powered.
    pub fn brake_release(&mut self) -> Result<(), RobotError> {
        match self.robot_mode {
            RobotMode::PowerOff => Err(RobotError::PoweredOff),
            RobotMode::Idle => {
                self.robot_mode = RobotMode::Running;
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Advances the arm by `dt_s` seconds (module docs, "Motion model"). A `dt_s` that
    /// is not finite and positive leaves the state unchanged: time never runs backwards
    /// and a NaN must not poison the joints.
    pub fn step(&mut self, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        if let Some(since_s) = self.since_protective_stop_s.as_mut() {
            *since_s += dt_s;
        }
        if self.robot_mode != RobotMode::Running {
            self.freeze();
            return;
        }
        let (target, accel) = match self.motion {
            Motion::Idle => {
                // At rest with nothing to do: hold, with the reference on the actual pose
                // so the next command starts from where the arm is.
                self.freeze();
                return;
            }
            Motion::Speed {
                target,
                accel_m_s2,
                remaining_s,
            } => {
                if remaining_s > TIMER_EPSILON_S {
                    (target, accel_m_s2)
                } else {
                    self.motion = Motion::Stopping {
                        decel_m_s2: accel_m_s2,
                    };
                    (Twist::zero(), accel_m_s2)
                }
            }
            Motion::Stopping { decel_m_s2 } => (Twist::zero(), decel_m_s2),
        };

        let j = self.chain.jacobian(&self.tcp.isometry().translation.vector);
        let Some(solver) = DlsSolver::new(&j, STEP_DAMPING * STEP_DAMPING) else {
            // Only a non-finite Jacobian gets here, which validated inputs cannot make;
            // stop rather than integrate garbage.
            self.freeze();
            return;
        };

        // 1. Speed scaling: the fraction of the command the joints can deliver here.
        let target = twist_to_vector(&target);
        let scaling = self.joint_limit_scale(&solver.solve(&target), 1.0);
        let goal = target * scaling;

        // 2. Ramp the executed twist toward the scaled command.
        let old = twist_to_vector(&self.executed);
        let (mut new, mean) = ramp_twist(&old, &goal, accel * dt_s);

        // 3. The reference pose at the end of the step, from the exact mean of the ramp.
        let next_reference = integrate_pose(&self.reference, &mean, dt_s);

        // 4. A damped Newton step toward it, and a second one from where the first
        //    lands if it left more than REFINE_* behind (large steps, fast rotations).
        let mut dq = solver.solve(&pose_error(&next_reference, &self.tcp_iso));
        let mut q_new = add(&self.q_rad, &dq);
        let tcp = *self.tcp.isometry();
        let mut chain_new = chain(self.model, &q_new);
        let mut tcp_new = chain_new.flange_isometry() * tcp;
        let residual = pose_error(&next_reference, &tcp_new);
        if residual.fixed_rows::<3>(0).norm() > REFINE_M
            || residual.fixed_rows::<3>(3).norm() > REFINE_RAD
        {
            let j_new = chain_new.jacobian(&tcp.translation.vector);
            if let Some(refine) = DlsSolver::new(&j_new, STEP_DAMPING * STEP_DAMPING) {
                dq += refine.solve(&residual);
                q_new = add(&self.q_rad, &dq);
                chain_new = chain(self.model, &q_new);
                tcp_new = chain_new.flange_isometry() * tcp;
            }
        }

        // 5. Within the joint speed limits, scaling the whole step uniformly.
        let limit_scale = self.joint_limit_scale(&dq, dt_s);
        let mut follow = true;
        if limit_scale < 1.0 {
            dq *= limit_scale;
            new *= limit_scale;
            q_new = add(&self.q_rad, &dq);
            chain_new = chain(self.model, &q_new);
            tcp_new = chain_new.flange_isometry() * tcp;
            follow = false;
        }
        // The mean TCP twist over the step (J·q̇ at mid-step to second order), so that
        // integrating the reported twist gives the reported poses.
        let moved = pose_error(&tcp_new, &self.tcp_iso) / dt_s;
        self.actual = vector_to_twist(&moved);
        self.q_rad = q_new;
        self.qd_rad_s = (dq / dt_s).into();
        self.chain = chain_new;
        self.tcp_iso = tcp_new;
        self.executed = vector_to_twist(&new);
        self.speed_scaling = scaling * limit_scale;

        let tracking = pose_error(&next_reference, &self.tcp_iso);
        follow = follow
            && tracking.fixed_rows::<3>(0).norm() < TRACKING_RESET_M
            && tracking.fixed_rows::<3>(3).norm() < TRACKING_RESET_RAD;
        self.reference = if follow { next_reference } else { self.tcp_iso };

        // 6. Timers and the end of a stop.
        match &mut self.motion {
            Motion::Speed { remaining_s, .. } => *remaining_s -= dt_s,
            Motion::Stopping { .. } if new.iter().all(|v| v.abs() < f64::MIN_POSITIVE) => {
                self.motion = Motion::Idle;
            }
            Motion::Stopping { .. } | Motion::Idle => {}
        }
    }

    /// Which arm this is.
    #[must_use]
    pub const fn model(&self) -> UrModel {
        self.model
    }

    /// The TCP offset on the flange.
    #[must_use]
    pub const fn tcp(&self) -> &Pose<Flange, Charger> {
        &self.tcp
    }

    /// Joint positions (rad), base first (RTDE `actual_q`).
    #[must_use]
    pub const fn q_rad(&self) -> [f64; JOINTS] {
        self.q_rad
    }

    /// Joint velocities during the last step (rad/s) (RTDE `actual_qd`).
    #[must_use]
    pub const fn qd_rad_s(&self) -> [f64; JOINTS] {
        self.qd_rad_s
    }

    /// The actual TCP pose (RTDE `actual_TCP_pose`, here as a frame-tagged pose).
    #[must_use]
    pub fn tcp_pose(&self) -> Pose<Base, Charger> {
        Pose::from_isometry(self.tcp_iso)
    }

    /// The actual flange (`tool0`) pose.
    #[must_use]
    pub fn flange_pose(&self) -> Pose<Base, Flange> {
        Pose::from_isometry(self.chain.flange_isometry())
    }

    /// The actual TCP twist during the last step, `J·q̇` (RTDE `actual_TCP_speed`).
    #[must_use]
    pub const fn tcp_twist(&self) -> Twist<Base> {
        self.actual
    }

    /// The twist the motion generator executes: the ramped, speed-scaled command
    /// (RTDE `target_TCP_speed`).
    #[must_use]
    pub const fn executed_twist(&self) -> Twist<Base> {
        self.executed
    }

    /// The active motion command.
    #[must_use]
    pub const fn motion(&self) -> Motion {
        self.motion
    }

    /// Robot mode (RTDE `robot_mode`).
    #[must_use]
    pub const fn robot_mode(&self) -> RobotMode {
        self.robot_mode
    }

    /// Safety mode (RTDE `safety_mode`).
    #[must_use]
    pub const fn safety_mode(&self) -> SafetyMode {
        self.safety_mode
    }

    /// The fraction 0..=1 of the commanded speed the joint speed limits allow at the
    /// current configuration (RTDE `speed_scaling`; the speed slider,
    /// `target_speed_fraction`, is always 1 here). 1 when not limited or not moving.
    #[must_use]
    pub const fn speed_scaling(&self) -> f64 {
        self.speed_scaling
    }

    /// True while a protective stop is active (RTDE `safety_status_bits` bit 2).
    #[must_use]
    pub fn is_protective_stopped(&self) -> bool {
        self.safety_mode == SafetyMode::ProtectiveStop
    }

    /// Seconds since the protective stop, `None` when there is none.
    #[must_use]
    pub const fn time_since_protective_stop_s(&self) -> Option<f64> {
        self.since_protective_stop_s
    }

    /// True when the joints did not move in the last step and no command is active.
    #[must_use]
    pub fn is_at_rest(&self) -> bool {
        matches!(self.motion, Motion::Idle)
            && self.qd_rad_s.iter().all(|v| v.abs() < f64::MIN_POSITIVE)
    }

    /// The TCP Jacobian at the current joints (see [`UrModel::jacobian`]).
    #[must_use]
    pub fn jacobian(&self) -> Matrix6<f64> {
        self.chain.jacobian(&self.tcp.isometry().translation.vector)
    }

    fn check_can_move(&self) -> Result<(), RobotError> {
        if self.safety_mode == SafetyMode::ProtectiveStop {
            return Err(RobotError::ProtectiveStop);
        }
        if self.robot_mode != RobotMode::Running {
            return Err(RobotError::NotRunning {
                mode: self.robot_mode,
            });
        }
        Ok(())
    }

    /// Stops the program after a runtime error: decelerate hard, unless a protective
    /// stop already does.
    fn halt(&mut self) {
        if self.safety_mode != SafetyMode::ProtectiveStop {
            self.motion = Motion::Stopping {
                decel_m_s2: HALT_DECEL_M_S2,
            };
        }
    }

    /// Joints held by the brakes: no velocity, no command, the reference on the arm.
    fn freeze(&mut self) {
        self.motion = Motion::Idle;
        self.qd_rad_s = [0.0; JOINTS];
        self.executed = Twist::zero();
        self.actual = Twist::zero();
        self.speed_scaling = 1.0;
        self.reference = self.tcp_iso;
    }

    /// The largest factor `≤ 1` that keeps `dq / dt_s` within the joint speed limits.
    fn joint_limit_scale(&self, dq: &Vector6<f64>, dt_s: f64) -> f64 {
        dq.iter()
            .zip(&self.speed_limits_rad_s)
            .fold(1.0_f64, |s, (d, limit)| {
                let needed = d.abs();
                if needed * s > limit * dt_s {
                    limit * dt_s / needed
                } else {
                    s
                }
            })
    }
}

/// The pose after moving with the base-frame twist `v` for `dt_s` (the angular velocity
/// rotates the TCP about its own origin).
fn integrate_pose(pose: &Isometry3<f64>, v: &Vector6<f64>, dt_s: f64) -> Isometry3<f64> {
    let dp = v.fixed_rows::<3>(0) * dt_s;
    let dr = UnitQuaternion::from_scaled_axis(v.fixed_rows::<3>(3) * dt_s);
    let mut rotation = dr * pose.rotation;
    rotation.renormalize();
    Isometry3::from_parts(Translation3::from(pose.translation.vector + dp), rotation)
}

/// One acceleration-limited step from `from` toward `to`, with the limit `max_change =
/// a·dt` on the norm of the change, so a ramp from rest keeps the direction of the
/// command (a straight line). Returns the velocity at the end of the step and its mean
/// over the step: the ramp runs in continuous time, so when it reaches `to` part-way
/// through the step (after `τ = |Δ|/a`) the mean is `to − Δ·τ/(2·dt)`, not the average
/// of the two ends — otherwise every ramp would end half a step late in position.
fn ramp(from: &Vector3<f64>, to: &Vector3<f64>, max_change: f64) -> (Vector3<f64>, Vector3<f64>) {
    let delta = to - from;
    let n = delta.norm();
    let new = if n <= max_change {
        *to
    } else {
        from + delta * (max_change / n)
    };
    // With d = new − from, the ramp took |d|/a of the step's dt: the mean is
    // new − d·|d|/(2·a·dt), which is (from + new)/2 when it took the whole step.
    let d = new - from;
    let mean = if max_change > 0.0 {
        new - d * (d.norm() / (2.0 * max_change))
    } else {
        new
    };
    (new, mean)
}

/// [`ramp`] for the linear and the angular part of a twist `[v; ω]`, each with the
/// same numeric limit (URScript's `aRot = a`): `(end of step, mean over the step)`.
fn ramp_twist(
    from: &Vector6<f64>,
    to: &Vector6<f64>,
    max_change: f64,
) -> (Vector6<f64>, Vector6<f64>) {
    let (lin, lin_mean) = ramp(
        &from.fixed_rows::<3>(0).into_owned(),
        &to.fixed_rows::<3>(0).into_owned(),
        max_change,
    );
    let (ang, ang_mean) = ramp(
        &from.fixed_rows::<3>(3).into_owned(),
        &to.fixed_rows::<3>(3).into_owned(),
        max_change,
    );
    (stack(&lin, &ang), stack(&lin_mean, &ang_mean))
}

fn twist_to_vector(t: &Twist<Base>) -> Vector6<f64> {
    stack(&t.linear_m_s, &t.angular_rad_s)
}

fn vector_to_twist(v: &Vector6<f64>) -> Twist<Base> {
    Twist::new(
        v.fixed_rows::<3>(0).into_owned(),
        v.fixed_rows::<3>(3).into_owned(),
    )
}

fn twist_is_finite(t: &Twist<Base>) -> bool {
    t.linear_m_s
        .iter()
        .chain(t.angular_rad_s.iter())
        .all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::devices::kinematics::rotation_vector;
    use std::f64::consts::{FRAC_PI_2, PI};

    const MODELS: [UrModel; 2] = [UrModel::Cb3Ur10, UrModel::ESeriesUr10e];

    /// The charger's TCP: 0.2 m along the flange axis, slightly off-centre so that the
    /// TCP point is not on the wrist 3 axis (a stricter test of the lever arms).
    fn charger_tcp() -> Pose<Flange, Charger> {
        Pose::from_position_rpy(Vector3::new(0.0, 0.03, 0.2), Vector3::zeros())
    }

    /// The charger in front of a car's flap: 0.8 m ahead, 0.6 m up, `z_c` along base +x,
    /// `x_c` along base +y as at home.
    fn socket_front_pose() -> Pose<Base, Charger> {
        let rotation =
            UnitQuaternion::from_basis_unchecked(&[Vector3::y(), Vector3::z(), Vector3::x()]);
        Pose::from_isometry(Isometry3::from_parts(
            Translation3::new(0.8, 0.0, 0.6),
            rotation,
        ))
    }

    fn arm(model: UrModel) -> Ur10 {
        Ur10::at_pose(model, charger_tcp(), &socket_front_pose(), model.home_q()).unwrap()
    }

    /// Deterministic pseudo-random joints near `around` (xorshift; no rand needed).
    fn joints_near(around: [f64; JOINTS], spread: f64, state: &mut u64) -> [f64; JOINTS] {
        let mut q = around;
        for x in &mut q {
            *state ^= *state << 13;
            *state ^= *state >> 7;
            *state ^= *state << 17;
            let unit = f64::from(u32::try_from(*state >> 32).unwrap()) / f64::from(u32::MAX);
            *x += spread * (2.0 * unit - 1.0);
        }
        q
    }

    fn position(p: &Pose<Base, Charger>) -> Vector3<f64> {
        p.isometry().translation.vector
    }

    /// Bit-for-bit the same joints: "did not move at all", not "nearly".
    fn unchanged(a: &[f64; JOINTS], b: &[f64; JOINTS]) -> bool {
        a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// The number of steps of `dt_s` closest to `seconds`.
    fn step_count(seconds: f64, dt_s: f64) -> u32 {
        let mut n = 0_u32;
        while f64::from(n) * dt_s < seconds - 0.5 * dt_s {
            n += 1;
        }
        n
    }

    fn run(arm: &mut Ur10, seconds: f64, dt_s: f64) {
        for _ in 0..step_count(seconds, dt_s) {
            arm.step(dt_s);
        }
    }

    fn twist(linear: [f64; 3], angular: [f64; 3]) -> Twist<Base> {
        Twist::new(Vector3::from(linear), Vector3::from(angular))
    }

    #[test]
    fn fk_at_zero_follows_the_dh_table() {
        // Worked by hand from the DH product: at q = 0 the links a2, a3 lie along base
        // x, d4 and d6 point along −y, d5 along −z; tool0's axes are x = x_b, y = z_b,
        // z = −y_b.
        for model in MODELS {
            let dh = model.dh();
            let [d1, _, _, d4, d5, d6] = dh.d_m;
            let (a2, a3) = (dh.a_m[1], dh.a_m[2]);
            let f = model.flange_pose(&[0.0; JOINTS]);
            let iso = f.isometry();
            let expected = Vector3::new(a2 + a3, -(d4 + d6), d1 - d5);
            assert!(
                (iso.translation.vector - expected).norm() < 1e-12,
                "{model:?}"
            );
            assert!((iso.rotation * Vector3::x() - Vector3::x()).norm() < 1e-12);
            assert!((iso.rotation * Vector3::y() - Vector3::z()).norm() < 1e-12);
            assert!((iso.rotation * Vector3::z() + Vector3::y()).norm() < 1e-12);
        }
        // The UR10's numbers: (−1.1843, −0.256141, 0.0116) m.
        let p = UrModel::Cb3Ur10.flange_pose(&[0.0; JOINTS]);
        let t = p.isometry().translation.vector;
        assert!((t - Vector3::new(-1.1843, -0.256_141, 0.0116)).norm() < 1e-12);
    }

    #[test]
    fn fk_upright_pose_stacks_the_links_vertically() {
        // q = [0, −π/2, 0, −π/2, 0, 0] is UR's "straight up" pose: tool0 at height
        // d1 − a2 − a3 + d5, offset −(d4 + d6) along y, pointing along −y.
        for model in MODELS {
            let dh = model.dh();
            let q = [0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0];
            let iso = *model.flange_pose(&q).isometry();
            let h = dh.d_m[0] - dh.a_m[1] - dh.a_m[2] + dh.d_m[4];
            let expected = Vector3::new(0.0, -(dh.d_m[3] + dh.d_m[5]), h);
            assert!(
                (iso.translation.vector - expected).norm() < 1e-12,
                "{model:?}"
            );
            assert!((iso.rotation * Vector3::z() + Vector3::y()).norm() < 1e-12);
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let tcp: Pose<Flange, Charger> =
            Pose::from_position_rpy(Vector3::new(0.02, -0.03, 0.2), Vector3::new(0.3, -0.2, 0.5));
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let h = 1e-6;
        for model in MODELS {
            for _ in 0..5 {
                let q = joints_near([0.0; JOINTS], PI, &mut state);
                let j = model.jacobian(&q, &tcp);
                for i in 0..JOINTS {
                    let (mut qp, mut qm) = (q, q);
                    qp[i] += h;
                    qm[i] -= h;
                    let (tp, tm) = (model.tcp_pose(&qp, &tcp), model.tcp_pose(&qm, &tcp));
                    let v = (position(&tp) - position(&tm)) / (2.0 * h);
                    let w = rotation_vector(
                        &(tp.isometry().rotation * tm.isometry().rotation.inverse()),
                    ) / (2.0 * h);
                    let col = stack(&v, &w);
                    assert!(
                        (j.column(i) - col).amax() < 1e-7,
                        "{model:?} q={q:?} joint {i}"
                    );
                }
            }
        }
    }

    #[test]
    fn ik_round_trips_reachable_poses() {
        let tcp = charger_tcp();
        let mut state = 42_u64;
        for model in MODELS {
            for _ in 0..8 {
                let q_true = joints_near(model.home_q(), 0.4, &mut state);
                let target = model.tcp_pose(&q_true, &tcp);
                let q = inverse_kinematics(model, &target, &tcp, model.home_q()).unwrap();
                let reached = model.tcp_pose(&q, &tcp);
                let e = pose_error(target.isometry(), reached.isometry());
                assert!(e.fixed_rows::<3>(0).norm() < 1e-9, "{model:?} {e:?}");
                assert!(e.fixed_rows::<3>(3).norm() < 1e-9, "{model:?} {e:?}");
                for (x, s) in q.iter().zip(model.home_q()) {
                    assert!((x - s).abs() <= PI + 1e-12);
                }
            }
        }
    }

    #[test]
    fn ik_refuses_an_unreachable_pose() {
        let far: Pose<Base, Charger> = Pose::from_position_rpy(
            Vector3::new(3.0, 0.0, 0.6),
            Vector3::new(0.0, FRAC_PI_2, 0.0),
        );
        for model in MODELS {
            let err = inverse_kinematics(model, &far, &charger_tcp(), model.home_q()).unwrap_err();
            let IkError::NotConverged {
                position_residual_m,
                ..
            } = err
            else {
                panic!("expected NotConverged, got {err:?}");
            };
            // The arm reaches about 1.3 m: the best it can do is well over a metre short.
            assert!(position_residual_m > 1.0, "{err}");
            assert!(matches!(
                Ur10::at_pose(model, charger_tcp(), &far, model.home_q()),
                Err(RobotError::Ik(IkError::NotConverged { .. }))
            ));
        }
    }

    #[test]
    fn ik_from_home_reaches_the_socket_pose_pointing_along_x() {
        for model in MODELS {
            let home = model.flange_pose(&model.home_q());
            let h = home.isometry().translation.vector;
            assert!(
                (h.x - 0.7).abs() < 0.05 && (h.z - 0.6).abs() < 0.07,
                "{model:?} {h:?}"
            );
            assert!((home.isometry().rotation * Vector3::z() - Vector3::x()).norm() < 1e-12);

            let arm = arm(model);
            let pose = arm.tcp_pose();
            let z_c = pose.isometry().rotation * Vector3::z();
            assert!(
                (z_c - Vector3::x()).norm() < 1e-9,
                "{model:?} z_c = {z_c:?}"
            );
            assert!((position(&pose) - Vector3::new(0.8, 0.0, 0.6)).norm() < 1e-9);
            let q = arm.q_rad();
            // Same configuration as home: elbow up, wrist 2 away from its singularity.
            assert!(q[2] > 0.5 && q[4].sin().abs() > 0.5, "{model:?} {q:?}");
        }
    }

    #[test]
    fn ik_and_constructors_refuse_non_finite_inputs() {
        let model = UrModel::Cb3Ur10;
        let nan_pose: Pose<Base, Charger> =
            Pose::from_position_rpy(Vector3::new(f64::NAN, 0.0, 0.6), Vector3::zeros());
        assert!(matches!(
            inverse_kinematics(model, &nan_pose, &charger_tcp(), model.home_q()),
            Err(IkError::NonFinite {
                what: "target pose"
            })
        ));
        let mut seed = model.home_q();
        seed[3] = f64::INFINITY;
        assert!(matches!(
            inverse_kinematics(model, &socket_front_pose(), &charger_tcp(), seed),
            Err(IkError::NonFinite { .. })
        ));
        assert!(matches!(
            Ur10::new(model, seed, charger_tcp()),
            Err(RobotError::NonFinite { .. })
        ));
    }

    #[test]
    fn speedl_reaches_the_twist_at_the_acceleration_limit() {
        for model in MODELS {
            let dt = model.control_period_s();
            let mut arm = arm(model);
            let (v, a) = (0.05, 1.0);
            let cmd = twist([0.0, 0.0, v], [0.0; 3]);
            arm.speedl(cmd, a, 1.0).unwrap();
            let mut steps = 0_u32;
            while (arm.executed_twist().linear_m_s - cmd.linear_m_s).norm() > 1e-12 {
                arm.step(dt);
                steps += 1;
                assert!(steps < 1000);
            }
            let t = f64::from(steps) * dt;
            assert!(
                t >= v / a - 1e-9 && t <= v / a + dt + 1e-9,
                "{model:?} t = {t}"
            );
            // The joints deliver it from the next step on.
            arm.step(dt);
            assert!((arm.tcp_twist().linear_m_s - cmd.linear_m_s).norm() < 1e-6);
            assert!(arm.tcp_twist().angular_rad_s.norm() < 1e-6);
        }
    }

    #[test]
    fn speedl_moves_the_tcp_along_a_straight_line() {
        // 0.05 m/s along a diagonal, a = 1 m/s², for 0.5 s: v·T − v²/(2a) along the line
        // (the ramp costs v²/(2a) = 1.25 mm), nothing across it.
        let d = Vector3::new(0.6, -0.48, 0.64);
        let (v, a) = (0.05, 1.0);
        for (model, dt, line_tol) in [
            (UrModel::ESeriesUr10e, 0.002, 1e-6),
            (UrModel::Cb3Ur10, 0.002, 1e-6),
            (UrModel::Cb3Ur10, 0.008, 1e-6),
        ] {
            let mut arm = arm(model);
            let start = arm.tcp_pose();
            let p0 = position(&start);
            arm.speedl(Twist::new(d * v, Vector3::zeros()), a, 1.0)
                .unwrap();
            let steps = step_count(0.5, dt);
            let t_end = f64::from(steps) * dt;
            let mut worst_off_line = 0.0_f64;
            for _ in 0..steps {
                arm.step(dt);
                let r = position(&arm.tcp_pose()) - p0;
                worst_off_line = worst_off_line.max((r - d * r.dot(&d)).norm());
            }
            let along = (position(&arm.tcp_pose()) - p0).dot(&d);
            let expected = v * t_end - v * v / (2.0 * a);
            assert!(
                (along - expected).abs() < 5e-5,
                "{model:?} dt {dt}: {along} vs {expected}"
            );
            assert!(
                worst_off_line < line_tol,
                "{model:?} dt {dt}: {worst_off_line:e} m off the line"
            );
            let turned = pose_error(start.isometry(), arm.tcp_pose().isometry());
            assert!(turned.fixed_rows::<3>(3).norm() < 1e-6);
        }
    }

    #[test]
    fn speedl_stops_by_itself_after_its_time() {
        let dt = 0.002;
        let mut arm = arm(UrModel::ESeriesUr10e);
        let p0 = position(&arm.tcp_pose());
        let (v, a, t) = (0.05, 1.0, 0.2);
        arm.speedl(twist([v, 0.0, 0.0], [0.0; 3]), a, t).unwrap();
        run(&mut arm, t, dt);
        assert!(
            matches!(arm.motion(), Motion::Stopping { .. })
                || arm.executed_twist().linear_m_s.x > 0.0
        );
        run(&mut arm, v / a + 2.0 * dt, dt);
        assert!(arm.is_at_rest(), "{:?}", arm.motion());
        assert_eq!(arm.motion(), Motion::Idle);
        // Ramp up and ramp down with the same a: the distance is v·t.
        let moved = position(&arm.tcp_pose()) - p0;
        assert!((moved.x - v * t).abs() < 5e-5, "{moved:?}");
        let p_rest = position(&arm.tcp_pose());
        run(&mut arm, 0.1, dt);
        assert!((position(&arm.tcp_pose()) - p_rest).norm() < 1e-12);
    }

    #[test]
    fn a_new_speedl_restarts_the_timer() {
        let dt = 0.002;
        let mut arm = arm(UrModel::ESeriesUr10e);
        let cmd = twist([0.0, 0.05, 0.0], [0.0; 3]);
        arm.speedl(cmd, 1.0, 0.1).unwrap();
        run(&mut arm, 0.08, dt);
        arm.speedl(cmd, 1.0, 0.1).unwrap();
        // 0.17 s after the first command: it alone would have ended at 0.1 s and the arm
        // would be at rest by 0.15 s.
        run(&mut arm, 0.09, dt);
        assert!((arm.tcp_twist().linear_m_s - cmd.linear_m_s).norm() < 1e-6);
        run(&mut arm, 0.01 + 0.05 + 2.0 * dt, dt);
        assert!(arm.is_at_rest());
    }

    #[test]
    fn stopl_decelerates_with_its_acceleration() {
        let dt = 0.002;
        let mut arm = arm(UrModel::Cb3Ur10);
        arm.speedl(twist([0.1, 0.0, 0.0], [0.0; 3]), 2.0, 10.0)
            .unwrap();
        run(&mut arm, 0.1, dt);
        arm.stopl(0.5);
        run(&mut arm, 0.18, dt);
        assert!(arm.tcp_twist().linear_m_s.x > 0.005);
        run(&mut arm, 0.02 + 2.0 * dt, dt);
        assert!(arm.is_at_rest());
    }

    #[test]
    fn protective_stop_halts_quickly_and_refuses_motion() {
        let dt = 0.002;
        let mut arm = arm(UrModel::ESeriesUr10e);
        let v = 0.25;
        arm.speedl(twist([v, 0.0, 0.0], [0.0; 3]), 2.5, 10.0)
            .unwrap();
        run(&mut arm, 0.2, dt);
        assert!(!arm.check_force_limit(100.0, 150.0));
        assert!(arm.check_force_limit(-200.0, 150.0));
        assert_eq!(arm.safety_mode(), SafetyMode::ProtectiveStop);
        assert_eq!(arm.robot_mode(), RobotMode::Running);
        let p0 = position(&arm.tcp_pose());
        run(&mut arm, 0.2, dt);
        let travel = (position(&arm.tcp_pose()) - p0).norm();
        // v²/(2·10 m/s²) = 3.1 mm, plus a step's worth.
        assert!(
            travel < v * v / (2.0 * HALT_DECEL_M_S2) + v * dt + 1e-4,
            "{travel}"
        );
        assert!(arm.is_at_rest());
        assert_eq!(
            arm.speedl(twist([v, 0.0, 0.0], [0.0; 3]), 1.0, 1.0),
            Err(RobotError::ProtectiveStop)
        );
        run(&mut arm, 0.1, dt);
        assert!((position(&arm.tcp_pose()) - p0).norm() < travel + 1e-12);
    }

    #[test]
    fn unlock_is_refused_within_five_seconds_then_accepted() {
        let mut arm = arm(UrModel::Cb3Ur10);
        arm.protective_stop();
        run(&mut arm, 3.0, 0.1);
        // A repeated trigger while stopped does not restart the timer.
        assert!(arm.check_force_limit(f64::NAN, 150.0));
        run(&mut arm, 1.9, 0.1);
        match arm.unlock_protective_stop() {
            Err(RobotError::UnlockTooEarly { remaining_s }) => {
                assert!((remaining_s - 0.1).abs() < 1e-9, "{remaining_s}");
            }
            other => panic!("expected UnlockTooEarly, got {other:?}"),
        }
        assert_eq!(arm.safety_mode(), SafetyMode::ProtectiveStop);
        run(&mut arm, 0.2, 0.1);
        arm.unlock_protective_stop().unwrap();
        assert_eq!(arm.safety_mode(), SafetyMode::Normal);
        assert_eq!(arm.time_since_protective_stop_s(), None);
        arm.speedl(twist([0.01, 0.0, 0.0], [0.0; 3]), 1.0, 0.1)
            .unwrap();
        // Unlocking twice is harmless.
        arm.unlock_protective_stop().unwrap();
    }

    #[test]
    fn speed_scaling_keeps_joints_within_limits_and_the_direction() {
        let dt = 0.002;
        for (linear, angular) in [
            ([0.0, 3.0, 0.0], [0.0; 3]),
            ([0.1, 0.0, 0.05], [8.0, 0.0, 0.0]),
        ] {
            let mut arm = arm(UrModel::ESeriesUr10e);
            let limits = arm.model().joint_speed_limits_rad_s();
            let cmd = twist(linear, angular);
            let dir = twist_to_vector(&cmd);
            arm.speedl(cmd, 100.0, 1.0).unwrap();
            for _ in 0..50 {
                arm.step(dt);
                for (qd, limit) in arm.qd_rad_s().iter().zip(limits) {
                    assert!(qd.abs() <= limit * (1.0 + 1e-9), "{qd} > {limit}");
                }
            }
            let s = arm.speed_scaling();
            assert!(s > 0.05 && s < 0.9, "scaling {s}");
            let actual = twist_to_vector(&arm.tcp_twist());
            // Uniform scaling: the actual twist is s times the command, same direction.
            assert!(
                (actual - dir * s).norm() < 1e-3 * dir.norm(),
                "{actual:?} vs {s} × {dir:?}"
            );
            assert!(actual.dot(&dir) / (actual.norm() * dir.norm()) > 0.9999);
        }
    }

    #[test]
    fn angular_commands_rotate_about_the_tcp_point() {
        let axis = Vector3::new(1.0, 1.0, 0.5) / 1.5;
        let (w, a) = (0.5, 5.0);
        for (model, dt, tol_m) in [
            (UrModel::ESeriesUr10e, 0.002, 1e-6),
            (UrModel::Cb3Ur10, 0.008, 1e-6),
        ] {
            let mut arm = arm(model);
            let start = arm.tcp_pose();
            arm.speedl(Twist::new(Vector3::zeros(), axis * w), a, 1.0)
                .unwrap();
            let steps = step_count(0.5, dt);
            let mut worst = 0.0_f64;
            for _ in 0..steps {
                arm.step(dt);
                worst = worst.max((position(&arm.tcp_pose()) - position(&start)).norm());
            }
            assert!(worst < tol_m, "{model:?} dt {dt}: TCP moved {worst:e} m");
            let turned = pose_error(arm.tcp_pose().isometry(), start.isometry());
            let expected = axis * (w * f64::from(steps) * dt - w * w / (2.0 * a));
            assert!(
                (turned.fixed_rows::<3>(3) - expected).norm() < 1e-6,
                "{turned:?}"
            );
        }
    }

    #[test]
    fn invalid_commands_are_errors_and_halt_the_arm() {
        let dt = 0.002;
        let mut arm = arm(UrModel::Cb3Ur10);
        let ok = twist([0.05, 0.0, 0.0], [0.0; 3]);
        arm.speedl(ok, 1.0, 1.0).unwrap();
        run(&mut arm, 0.1, dt);
        assert!(matches!(
            arm.speedl(twist([f64::NAN, 0.0, 0.0], [0.0; 3]), 1.0, 1.0),
            Err(RobotError::NonFinite { .. })
        ));
        assert_eq!(
            arm.motion(),
            Motion::Stopping {
                decel_m_s2: HALT_DECEL_M_S2
            }
        );
        assert!(matches!(
            arm.speedl(ok, f64::NAN, 1.0),
            Err(RobotError::AccelNotPositive { .. })
        ));
        assert!(matches!(
            arm.speedl(ok, -1.0, 1.0),
            Err(RobotError::AccelNotPositive { .. })
        ));
        assert!(matches!(
            arm.speedl(ok, 0.0, 1.0),
            Err(RobotError::AccelNotPositive { .. })
        ));
        assert!(matches!(
            arm.speedl(ok, 1.0, -0.1),
            Err(RobotError::NegativeTime { .. })
        ));
        assert!(matches!(
            arm.speedl(ok, 1.0, f64::INFINITY),
            Err(RobotError::NonFinite { .. })
        ));
        arm.stopl(f64::NAN);
        assert_eq!(
            arm.motion(),
            Motion::Stopping {
                decel_m_s2: HALT_DECEL_M_S2
            }
        );
        let q = arm.q_rad();
        arm.step(f64::NAN);
        arm.step(-1.0);
        arm.step(0.0);
        assert!(unchanged(&arm.q_rad(), &q));
        run(&mut arm, 0.1, dt);
        assert!(arm.is_at_rest());
        assert!(arm.q_rad().iter().all(|x| x.is_finite()));
        // The next valid command runs again (the program was restarted).
        arm.speedl(ok, 1.0, 0.1).unwrap();
        run(&mut arm, 0.05, dt);
        assert!(arm.tcp_twist().linear_m_s.x > 0.0);
    }

    #[test]
    fn modes_carry_rtde_values_and_gate_motion() {
        assert_eq!(RobotMode::Running.as_i32(), 7);
        assert_eq!(RobotMode::PowerOff.as_i32(), 3);
        assert_eq!(RobotMode::Idle.as_i32(), 5);
        assert_eq!(SafetyMode::Normal.as_i32(), 1);
        assert_eq!(SafetyMode::ProtectiveStop.as_i32(), 3);
        for v in -1..=8 {
            assert_eq!(RobotMode::from_i32(v).map(RobotMode::as_i32), Some(v));
        }
        for v in 1..=9 {
            assert_eq!(SafetyMode::from_i32(v).map(SafetyMode::as_i32), Some(v));
        }
        assert_eq!(RobotMode::from_i32(42), None);
        assert_eq!(SafetyMode::ProtectiveStop.to_string(), "PROTECTIVE_STOP");

        let mut arm = arm(UrModel::ESeriesUr10e);
        let cmd = twist([0.05, 0.0, 0.0], [0.0; 3]);
        arm.speedl(cmd, 1.0, 1.0).unwrap();
        run(&mut arm, 0.1, 0.002);
        arm.power_off();
        let q = arm.q_rad();
        run(&mut arm, 0.1, 0.002);
        assert!(unchanged(&arm.q_rad(), &q));
        assert_eq!(
            arm.speedl(cmd, 1.0, 1.0),
            Err(RobotError::NotRunning {
                mode: RobotMode::PowerOff
            })
        );
        assert_eq!(arm.brake_release(), Err(RobotError::PoweredOff));
        arm.power_on();
        assert_eq!(arm.robot_mode(), RobotMode::Idle);
        arm.brake_release().unwrap();
        assert_eq!(arm.robot_mode(), RobotMode::Running);
        arm.speedl(cmd, 1.0, 1.0).unwrap();
    }

    #[test]
    fn driving_past_the_reach_stays_finite_and_within_limits() {
        // 0.5 m/s outward for 2 s would put the TCP 1 m further than the arm reaches:
        // the arm stretches toward its singularity, the damped solve keeps the joint
        // speeds bounded, speed scaling slows the TCP, nothing becomes NaN.
        let dt = 0.002;
        let mut arm = arm(UrModel::Cb3Ur10);
        let limits = arm.model().joint_speed_limits_rad_s();
        arm.speedl(twist([0.5, 0.0, 0.0], [0.0; 3]), 2.0, 10.0)
            .unwrap();
        for _ in 0..step_count(2.0, dt) {
            arm.step(dt);
            for (qd, limit) in arm.qd_rad_s().iter().zip(limits) {
                assert!(qd.is_finite() && qd.abs() <= limit * (1.0 + 1e-9));
            }
        }
        let reach = position(&arm.tcp_pose()).norm();
        assert!(reach.is_finite() && reach < 1.6, "{reach}");
        arm.stopl(1.0);
        run(&mut arm, 1.0, dt);
        assert!(arm.q_rad().iter().all(|q| q.is_finite()));
    }

    #[test]
    fn the_same_commands_give_bit_identical_runs() {
        let play = || {
            let mut arm = arm(UrModel::ESeriesUr10e);
            for k in 0..100_u32 {
                let s = f64::from(k % 7) - 3.0;
                arm.speedl(
                    twist([0.01 * s, 0.02, -0.01], [0.1, -0.05 * s, 0.2]),
                    1.5,
                    0.008,
                )
                .unwrap();
                for _ in 0..4 {
                    arm.step(0.0005);
                }
            }
            arm.q_rad()
        };
        assert!(unchanged(&play(), &play()));
    }
}
