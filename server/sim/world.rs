//! The simulated station's physics: the UR10, the charger hanging on it through the
//! FT-150 and the arm's compliance, and the car's Type 2 inlet.
//!
//! # The model
//!
//! * **Robot** ([`super::robot`]): joint state, forward kinematics and `speedl`. Its
//!   kinematic TCP is where the charger would be if the arm were rigid.
//! * **Arm compliance**: the charger (plug, holder and the sensor's tool side) is a
//!   rigid body joined to the kinematic TCP by a spring–damper acting at the sensor's
//!   origin — the gearboxes, links and the 3D-printed holder of the paper lumped into
//!   one translational and one rotational stiffness (assumed values, [`ArmCompliance`]).
//!   The robot's encoders do not see this deflection: the measured TCP pose is the
//!   kinematic one, as on a real arm.
//! * **Charger body**: mass, centre of mass and inertia ([`PlugBody`]); gravity acts on it.
//! * **Contact** ([`super::socket`]): penalty normal forces `k·δ + c·δ̇` (never pulling)
//!   with Coulomb friction through an elastic "bristle" per contact feature: the
//!   tangential spring holds up to `μ·F_n` (stick) and slides beyond it (slip), so static
//!   friction holds a wedged plug at rest — jamming happens for Whitney's reasons, not by
//!   decree. Each sleeve grips its pin with a friction that builds up over the first
//!   millimetres of engagement; the latch detent near full depth is a conservative bump.
//! * **The car around its inlet** ([`InletMount`]): the socket is a light body on a
//!   spring–damper to where the parked car holds it, so a car that rocks on its tyres and
//!   a panel that gives under 75 N let the socket move and turn with the plug. While plug
//!   and inlet touch, both are one implicit step (`World::solve_coupled`); the contacts
//!   act on their relative motion. `Truth::socket_from_plug` is against the socket where
//!   it is, `Truth::socket_from_tcp` against where the car holds it unloaded.
//! * **FT-150** ([`super::ft`]): the wrench the charger puts on the sensor — the spring's
//!   reaction, so gravity, contact and the charger's own inertia all show — sampled at
//!   100 Hz with bias, drift, noise, quantisation and saturation.
//! * **Protective stop**: like the UR controller, which estimates the external force from
//!   the joint torques, the arm stops when the force through the compliance exceeds a limit.
//!
//! # Integration
//!
//! Linearly implicit Euler at [`WorldConfig::physics_dt_s`] = 1 ms, eight steps per
//! 125 Hz controller cycle ([`Integrator::LinearlyImplicitEuler`]).
//!
//! **Why not explicit.** The plastic contacts are stiff (`k = 5·10⁵ N/m` per point) and
//! many act at once: seated, the 36 rim points rest on the cavity floor and the sleeves on
//! the pins. Explicit (symplectic) Euler is stable only while `ω·dt < 2` for the fastest
//! mode and `c·dt/m < 2` for the summed damping: with 40-odd dampers and bristles on the
//! roll axis (0.7 g·m² of inertia, so about 0.8 kg at the rim) the second bound is about
//! 0.4 ms, and at 0.4 ms every trial does fail. The explicit integrator is kept as
//! [`Integrator::SemiImplicitEuler`], the reference the implicit one is checked against,
//! at 0.1 ms: at 0.2 ms it is stable, but a seated plug's sideways contact chatters
//! (±0.1 mm under the improved mode's admittance) and ends a plug-in 0.16 s later than
//! at 0.1 ms, where it agrees with the implicit step at 1, 0.5 and 0.2 ms to the cycle.
//!
//! **The step.** Write the body's velocity `u = (v, ω)` (centre of mass, base frame) and
//! its mass matrix `M = diag(m·I, R·I_c·Rᵀ)`. Each stiff element — a contact's normal
//! spring–damper, a sticking friction bristle, a sleeve's grip, the arm's compliance —
//! exerts `f = k·δ + c·δ̇` along a direction whose point velocity is `δ̇ = J·u`. Taken at
//! the end of the step, where `δ′ = δ + dt·J·u′`, it is `f′ = k·δ + (k·dt + c)·J·u′`.
//! Putting that into `M·(u′ − u) = dt·F` gives one 6×6 linear system per step,
//!
//! ```text
//! (M + dt·D)·u′ = M·u + dt·F₀,    D = Σ (k·dt + c)·Jᵀ·J,
//! ```
//!
//! with `F₀` the springs at their start-of-step deflection plus the soft explicit forces
//! (gravity, the gyroscopic term, the latch detent). `D` is positive semi-definite, so the
//! matrix is positive definite and the step is stable at any `dt` for the linear part;
//! the contact modes faster than `1/dt` are damped instead of resolved — they are three
//! orders above the 100 Hz sensor and the 125 Hz controller, which only ever see the slow
//! quasi-static motion.
//!
//! **Friction.** A sticking bristle is one of the springs above (`k_b` on its
//! deflection). A slipping one pushes `μ·F_n` along its trial force, and the direction of
//! that force turns with the velocity across it: linearised, a damping
//! `μ·F_n·(k_b·dt + c_b)/|trial|` across the slip, so the solve itself can turn or stop a
//! slip. Pushed explicitly in its start-of-step direction instead, a slip that the step
//! reverses is pushed on the wrong way for a whole step: the plug and inlet chattered
//! sideways at half the step's rate, and a plug pulled out at a tilt slid where the
//! converged physics wedges it. Stick or slip is predicted from the start-of-step velocity
//! and checked against the solved one ([`World::revise_friction`]); where they disagree —
//! a stick past its cone, a slip the step brought within it — the law is changed and the
//! step solved again (about one step in twenty, at most three times).
//!
//! **Converged.** The test `halving_the_physics_step_changes_little` (`tests/core/sim_run.rs`,
//! on the assumed socket with the car's mount) shows halving `dt` to 0.5 ms moves durations
//! by under 1 %, forces by under 2 N, and
//! `the_implicit_step_agrees_with_the_explicit_reference` the same against explicit Euler
//! at 0.1 ms. On the identified model the paper's runs from 4° agree at 1, 0.5 and
//! 0.25 ms and on the explicit reference at 0.2 and 0.1 ms; at 2 ms two of three time out
//! (`docs/simulator-model.md`, "Converged in the step"). Hence 1 ms.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use super::evse::PinsMade;
use super::ft::{FtConfig, FtSample, FtSensor};
use super::model::SocketModel;
use super::robot::{RobotError, Ur10, UrModel};
use super::socket::{Contact, ContactFeature, ContactModel, Pin, PinName, Type2Geometry};
use crate::frames::{Base, Charger, Flange, Pose, Sensor, Socket, Twist, Wrench};

/// Mass properties of the charger as carried by the sensor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlugBody {
    /// Mass (kg): plug, holder, the sensor's tool plate and a share of the cable.
    pub mass_kg: f64,
    /// Centre of mass in the charger frame (m).
    pub com_c_m: Vector3<f64>,
    /// Principal moments of inertia about the centre of mass, along `c`'s axes (kg·m²).
    pub inertia_c_kg_m2: Vector3<f64>,
}

impl Default for PlugBody {
    /// 1.2 kg, 80 mm behind the plug face: a cylinder 200 mm long and 70 mm across.
    fn default() -> Self {
        let (m, r, l) = (1.2, 0.035, 0.2);
        let transverse = m * (3.0 * r * r + l * l) / 12.0;
        Self {
            mass_kg: m,
            com_c_m: Vector3::new(0.0, 0.0, -0.08),
            inertia_c_kg_m2: Vector3::new(transverse, transverse, 0.5 * m * r * r),
        }
    }
}

/// The arm's compliance between its kinematic TCP and the charger (assumed values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmCompliance {
    /// Translational stiffness (N/m).
    pub linear_n_m: f64,
    /// Translational damping (N·s/m).
    pub linear_damping_n_s_m: f64,
    /// Rotational stiffness (N·m/rad).
    pub angular_nm_rad: f64,
    /// Rotational damping (N·m·s/rad).
    pub angular_damping_nm_s_rad: f64,
}

impl Default for ArmCompliance {
    /// 20 N/mm and 400 N·m/rad (assumptions): the links, the printed holder and the plug's
    /// own housing between the joint encoders and the plug face — 3.8 mm under the 75.6 N
    /// reference and 1.4° under 10 N·m. Damping ratio about 0.7. (The static sag under the
    /// charger's weight, 0.6 mm, is taken out by the station's calibration: see
    /// [`World::new`].) Stiffer arms stop harder: with a 100 Hz sensor the force-tracking
    /// loop sees an impact one to two samples late, and the overshoot grows with `k·v·delay`.
    fn default() -> Self {
        Self {
            linear_n_m: 2.0e4,
            linear_damping_n_s_m: 217.0,
            angular_nm_rad: 400.0,
            angular_damping_nm_s_rad: 1.9,
        }
    }
}

/// How the car holds its Type 2 inlet (assumed values; ranges and their reasoning in
/// [`super::model`]). The inlet — its housing, the flap and the panel around it, and the
/// car on its tyres behind them — is a light rigid body on a spring–damper to where the
/// parked car holds it: a car rocks on its tyres and suspension, and its body panel gives
/// under the 75.6 N of a plug-in. The spring acts at the socket's origin (the mouth's
/// centre), stiffer along the socket's axis than across it, with one rotational
/// stiffness for every axis. The mass is a lumped assumption that only sets how fast the
/// inlet follows (its slowest mode, across, is about 25 Hz, far above the insertion's
/// dynamics): the car's own 1–2 Hz rocking is not modelled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InletMount {
    /// Stiffness along the socket's axis `z_s` (N/m).
    pub axial_n_m: f64,
    /// Stiffness across the socket's axis (N/m).
    pub lateral_n_m: f64,
    /// Rotational stiffness about every axis through the socket's origin (N·m/rad).
    pub angular_nm_rad: f64,
    /// The moving mass (kg).
    pub mass_kg: f64,
    /// Its moment of inertia about every axis through the socket's origin (kg·m²).
    pub inertia_kg_m2: f64,
    /// Damping ratio of every axis of the mount.
    pub damping_ratio: f64,
}

impl Default for InletMount {
    /// 120 N/mm along the axis, 60 N/mm across, 1 000 N·m/rad (assumptions, see
    /// [`super::model::PARAMETERS`]); 2 kg and 2·10⁻³ kg·m² moving, damping ratio 0.5.
    fn default() -> Self {
        Self {
            axial_n_m: 1.2e5,
            lateral_n_m: 6.0e4,
            angular_nm_rad: 1000.0,
            mass_kg: 2.0,
            inertia_kg_m2: 2.0e-3,
            damping_ratio: 0.5,
        }
    }
}

impl InletMount {
    /// Damping (N·s/m or N·m·s/rad) of an axis of stiffness `k` and inertia `m`.
    fn damping(&self, k: f64, m: f64) -> f64 {
        2.0 * self.damping_ratio * (k * m).sqrt()
    }
}

/// Penalty contact and friction parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    /// Normal stiffness per contact point (N/m).
    pub stiffness_n_m: f64,
    /// Normal damping per contact point (N·s/m).
    pub damping_n_s_m: f64,
    /// Coulomb friction between the plastic shells (plug nose, cavity).
    pub mu_shell: f64,
    /// Coulomb friction between pins and sleeves (plated metal).
    pub mu_pin: f64,
    /// Radial stiffness of a sleeve on its pin (N/m): the slotted contact tube's
    /// lamellae spring open, so a pin meets a spring, not a rigid wall.
    pub sleeve_stiffness_n_m: f64,
    /// Radial damping of a sleeve on its pin (N·s/m).
    pub sleeve_damping_n_s_m: f64,
    /// Tangential ("bristle") stiffness of the friction model (N/m).
    pub bristle_n_m: f64,
    /// Tangential damping while sticking (N·s/m).
    pub bristle_damping_n_s_m: f64,
}

impl Default for ContactParams {
    /// Stiff plastic point contacts (0.1 mm under 50 N), μ = 0.3 for PA/PC on PA/PC and
    /// 0.2 for silver-plated brass (handbook ranges); contact tubes that open by 1 mm under
    /// 30 N (assumptions).
    fn default() -> Self {
        Self {
            stiffness_n_m: 5.0e5,
            damping_n_s_m: 300.0,
            mu_shell: 0.3,
            mu_pin: 0.2,
            sleeve_stiffness_n_m: 3.0e4,
            sleeve_damping_n_s_m: 30.0,
            bristle_n_m: 2.0e5,
            bristle_damping_n_s_m: 100.0,
        }
    }
}

impl ContactParams {
    /// A feature's normal stiffness (N/m), normal damping (N·s/m) and friction
    /// coefficient: pins on sleeves, or shell on shell.
    #[must_use]
    pub const fn coefficients(&self, feature: ContactFeature) -> (f64, f64, f64) {
        match feature {
            ContactFeature::PinTip(_) | ContactFeature::SleeveMouth(_) => (
                self.sleeve_stiffness_n_m,
                self.sleeve_damping_n_s_m,
                self.mu_pin,
            ),
            ContactFeature::Rim(_) | ContactFeature::Edge(_) => {
                (self.stiffness_n_m, self.damping_n_s_m, self.mu_shell)
            }
        }
    }
}

/// How the charger body's motion is integrated over one physics step (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrator {
    /// Semi-implicit (symplectic) Euler with every force explicit: simple, but the stiff
    /// contacts bound the step to about 0.2 ms.
    SemiImplicitEuler,
    /// Linearly implicit Euler: the contact springs, their damping and the friction
    /// bristles are taken at the end of the step, so a 1 ms step is stable.
    LinearlyImplicitEuler,
}

/// How a world integrates: its integrator and step. The default is the simulator's, the
/// linearly implicit 1 ms step; a result that matters is checked at half of it and
/// against the explicit reference (`sim run --physics-step-ms`, `--explicit`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsStep {
    /// The integrator.
    pub integrator: Integrator,
    /// Its step (s).
    pub dt_s: f64,
}

impl Default for PhysicsStep {
    fn default() -> Self {
        Self {
            integrator: Integrator::LinearlyImplicitEuler,
            dt_s: 1.0e-3,
        }
    }
}

impl PhysicsStep {
    /// Sets `world`'s integrator and step to this one.
    pub const fn apply(self, world: &mut WorldConfig) {
        world.integrator = self.integrator;
        world.physics_dt_s = self.dt_s;
    }
}

/// Whether a whole number of physics steps of `dt_s` make up `period_s` (to rounding).
#[must_use]
pub fn steps_fit(period_s: f64, dt_s: f64) -> bool {
    let steps = period_s / dt_s;
    (steps - steps.round()).abs() <= 1e-6 * steps
}

/// Everything fixed about a simulated station.
#[derive(Debug, Clone)]
pub struct WorldConfig {
    /// The robot.
    pub robot: UrModel,
    /// Plug and socket dimensions.
    pub geometry: Type2Geometry,
    /// The charger's mass properties.
    pub body: PlugBody,
    /// The arm's compliance.
    pub arm: ArmCompliance,
    /// How the car holds its inlet; `None`: rigidly (a reference for tests).
    pub inlet: Option<InletMount>,
    /// Contact and friction.
    pub contact: ContactParams,
    /// The sensor.
    pub ft: FtConfig,
    /// Where the sensor sits on the flange.
    pub flange_from_sensor: Pose<Flange, Sensor>,
    /// Where the charger frame sits on the sensor.
    pub sensor_from_charger: Pose<Sensor, Charger>,
    /// Gravity in the base frame (m/s²).
    pub gravity_b_m_s2: Vector3<f64>,
    /// The robot's protective stop: force through the arm above this (N).
    pub protective_stop_force_n: f64,
    /// Physics step (s).
    pub physics_dt_s: f64,
    /// How the charger body's motion is integrated over each step.
    pub integrator: Integrator,
    /// Extra friction factor on every contact, for the "socket jam" fault (1 = normal).
    pub friction_scale: f64,
    /// False: the latch detent is missing (the "latch failure" fault).
    pub latch_present: bool,
}

impl Default for WorldConfig {
    /// The simulated station on the identified model ([`SocketModel::identified`]): the
    /// one the simulator, its CLI and the service's simulated station run on.
    fn default() -> Self {
        let mut world = Self::nominal();
        SocketModel::identified().apply(&mut world);
        world
    }
}

impl WorldConfig {
    /// The simulated station on the assumptions made before the identification (the
    /// "assumed" column of [`super::model`]'s table), with the car's mount at its assumed
    /// values. (Before the identification the inlet was rigid: `inlet: None` is that world,
    /// which the controller's regression tests still use.)
    #[must_use]
    pub fn nominal() -> Self {
        Self {
            robot: UrModel::Cb3Ur10,
            geometry: Type2Geometry::default(),
            body: PlugBody::default(),
            arm: ArmCompliance::default(),
            inlet: Some(InletMount::default()),
            contact: ContactParams::default(),
            ft: FtConfig::default(),
            // The station's mounting: the FT-150's 37.5 mm, the plug face 160 mm beyond.
            flange_from_sensor: crate::devices::flange_from_sensor(),
            sensor_from_charger: crate::devices::sensor_from_charger(),
            gravity_b_m_s2: Vector3::new(0.0, 0.0, -9.81),
            // UR's default force limit in the safety configuration.
            protective_stop_force_n: 150.0,
            physics_dt_s: PhysicsStep::default().dt_s,
            integrator: PhysicsStep::default().integrator,
            friction_scale: 1.0,
            latch_present: true,
        }
    }
}

/// Why the world could not be built or stepped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// The robot refused (no IK solution for the start pose, bad command, stop …).
    #[error("robot: {0}")]
    Robot(#[from] RobotError),
    /// A configuration value out of range.
    #[error("invalid world configuration: {0}")]
    Config(&'static str),
}

/// State of the charger body (base frame).
#[derive(Debug, Clone, Copy)]
struct BodyState {
    /// Centre of mass (m).
    com_b: Vector3<f64>,
    /// Orientation of the charger frame.
    rotation: UnitQuaternion<f64>,
    /// Linear velocity of the centre of mass (m/s).
    velocity_b: Vector3<f64>,
    /// Angular velocity (rad/s).
    omega_b: Vector3<f64>,
}

/// State of the inlet on its mount (base frame).
#[derive(Debug, Clone, Copy)]
struct InletState {
    /// The socket frame now: the parked car's socket moved by the mount's give.
    pose_b: Isometry3<f64>,
    /// Linear velocity of the socket's origin (m/s).
    velocity_b: Vector3<f64>,
    /// Angular velocity (rad/s).
    omega_b: Vector3<f64>,
}

impl InletState {
    /// At rest where the parked car holds it.
    fn at_rest(base_from_socket: &Pose<Base, Socket>) -> Self {
        Self {
            pose_b: *base_from_socket.isometry(),
            velocity_b: Vector3::zeros(),
            omega_b: Vector3::zeros(),
        }
    }

    /// Its velocity as a twist `(v, ω)` of the socket's origin.
    fn twist(&self) -> Vector6<f64> {
        let (v, w) = (self.velocity_b, self.omega_b);
        Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
    }
}

/// A snapshot of what is physically true, for evaluation and telemetry (the controller
/// never sees it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Simulated time (s).
    pub t_s: f64,
    /// The plug's pose in the true socket frame, where the socket is now (on a compliant
    /// mount, moved by what the plug does to it): how deep the plug is, whether it is seated.
    pub socket_from_plug: Pose<Socket, Charger>,
    /// The kinematic TCP's pose in the true socket frame where the parked car holds it,
    /// unloaded: the robot's own error, which the camera's estimate is an estimate of.
    pub socket_from_tcp: Pose<Socket, Charger>,
    /// The socket now in its unloaded frame: the mount's give.
    pub rest_from_socket: Pose<Socket, Socket>,
    /// The force through the arm compliance (N, base frame).
    pub arm_force_b_n: Vector3<f64>,
    /// Number of contacts this step.
    pub contacts: usize,
    /// Pins engaged in their sleeves.
    pub pins_engaged: usize,
    /// Which contacts are made (their pins in their sleeves): what the EVSE sees.
    pub pins_made: PinsMade,
}

/// The world: robot, charger, socket and sensor.
#[derive(Debug)]
pub struct World {
    cfg: WorldConfig,
    contact_model: ContactModel,
    robot: Ur10,
    ft: FtSensor,
    /// Where the parked car holds its socket, unloaded (the truth the camera estimates).
    base_from_socket: Pose<Base, Socket>,
    /// The inlet now, on its mount (at `base_from_socket` when rigid).
    inlet: InletState,
    body: BodyState,
    /// Tangential bristle deflection per contact feature (m; base frame for the
    /// semi-implicit integrator, the socket's frame for the linearly implicit one).
    bristles: Vec<Vector3<f64>>,
    /// Axial bristle deflection of each sleeve on its pin (m).
    grip_bristles: [f64; 7],
    contacts: Vec<Contact>,
    latest_ft: Option<FtSample>,
    t_s: f64,
    last_arm_force_b: Vector3<f64>,
    last_arm_torque_b: Vector3<f64>,
    last_pins_engaged: usize,
    /// Which contacts were made at the last step.
    last_pins_made: PinsMade,
    inertia_inv_c: Matrix3<f64>,
    /// `cfg.sensor_from_charger` inverted once: every step needs it three times.
    charger_from_sensor: Pose<Charger, Sensor>,
    /// The robot moves once per controller cycle (as its servo loop does); the physics
    /// steps in between see its TCP interpolated over the cycle: from `tcp_from` to
    /// `tcp_to` at the constant `tcp_twist`.
    robot_cycle: RobotCycle,
    /// Contact features whose bristle is deflected (the others are at rest).
    active_bristles: Vec<usize>,
    /// The implicit step's friction contacts, between its solve and its bristle update.
    pending: Vec<Pending>,
}

/// The linear system of one implicit step, in the body's velocity `u = (v, ω)` (centre
/// of mass, base frame): the explicit force and torque (about the centre of mass) and the
/// damping matrix `D = [[d_vv, d_vw], [d_vwᵀ, d_ww]]` of the forces taken at the end of
/// the step. Isotropic dampers are summed as moments (`Σd`, `Σd·r`, `Σd·|r|²`, `Σd·r·rᵀ`)
/// and turned into blocks once, in [`ImplicitSystem::damping_blocks`].
#[derive(Debug, Default, Clone)]
struct ImplicitSystem {
    force: Vector3<f64>,
    torque: Vector3<f64>,
    d_vv: Matrix3<f64>,
    d_vw: Matrix3<f64>,
    d_ww: Matrix3<f64>,
    iso_d: f64,
    iso_d_r: Vector3<f64>,
    iso_d_r2: f64,
    iso_d_rrt: Matrix3<f64>,
}

impl ImplicitSystem {
    /// A force acting at `lever` from the centre of mass.
    fn push(&mut self, f: Vector3<f64>, lever: &Vector3<f64>) {
        self.force += f;
        self.torque += lever.cross(&f);
    }

    /// A damper `f = −d·(n·v_p)·n` along the unit `n` on the velocity of the point at
    /// `lever` (`v_p = v + ω × r`): it adds `d·j·jᵀ` with `j = (n, r × n)`.
    fn add_damping_along(&mut self, d: f64, n: &Vector3<f64>, lever: &Vector3<f64>) {
        let j = lever.cross(n);
        let dn = n * d;
        self.d_vv += dn * n.transpose();
        self.d_vw += dn * j.transpose();
        self.d_ww += (j * d) * j.transpose();
    }

    /// An isotropic damper `f = −d·v_p` on the velocity of the point at `lever`: it adds
    /// `d·Jᵀ·J` with `J = [I, −[r]×]`, that is `d·I`, `−d·[r]×` and `d·(|r|²·I − r·rᵀ)`.
    fn add_damping_isotropic(&mut self, d: f64, lever: &Vector3<f64>) {
        let dr = lever * d;
        self.iso_d += d;
        self.iso_d_r += dr;
        self.iso_d_r2 += dr.dot(lever);
        self.iso_d_rrt += dr * lever.transpose();
    }

    /// Adds `other`, in the same frame.
    fn add(&mut self, other: &Self) {
        let (d_vv, d_vw, d_ww) = other.damping_blocks();
        self.force += other.force;
        self.torque += other.torque;
        self.d_vv += d_vv;
        self.d_vw += d_vw;
        self.d_ww += d_ww;
    }

    /// Adds `other`, which is in a frame rotated by `r` from this one.
    fn add_rotated(&mut self, other: &Self, r: &Matrix3<f64>) {
        let (d_vv, d_vw, d_ww) = other.damping_blocks();
        let rt = r.transpose();
        self.force += r * other.force;
        self.torque += r * other.torque;
        self.d_vv += r * d_vv * rt;
        self.d_vw += r * d_vw * rt;
        self.d_ww += r * d_ww * rt;
    }

    /// The damping matrix's blocks `(d_vv, d_vw, d_ww)`.
    fn damping_blocks(&self) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
        (
            self.d_vv + Matrix3::from_diagonal_element(self.iso_d),
            self.d_vw - self.iso_d_r.cross_matrix(),
            self.d_ww + Matrix3::from_diagonal_element(self.iso_d_r2) - self.iso_d_rrt,
        )
    }
}

/// The inlet mount's terms of one implicit step ([`World::mount_terms`]).
#[derive(Debug, Clone, Copy)]
struct MountTerms {
    /// `K·dt + C` on the inlet's velocity (N·s/m).
    d_linear: Matrix3<f64>,
    /// `k·dt + c` on its angular velocity (N·m·s/rad).
    d_angular: f64,
    /// The springs' force at the socket's origin (N).
    force: Vector3<f64>,
    /// Their torque (N·m).
    torque: Vector3<f64>,
}

/// Solves `a·x = b` for a symmetric positive definite `a` by Cholesky, in place: `a`'s
/// lower triangle becomes the factor and `b` the solution. Only the lower triangle is
/// read. False (and `b` unspecified) when `a` is not positive definite, NaN included.
/// Plain arrays rather than nalgebra's generic decomposition: at 12×12, every physics
/// step while plug and inlet touch. Right-looking (each column, once found, is taken out
/// of everything after it) rather than dot products: the updates are independent of one
/// another, where a dot product's sum is one chain of dependent additions, so the
/// processor overlaps them. The whole `sim batch` ran about 8 % faster for it
/// (`docs/simulator-model.md`, "Speed"). Each entry below the diagonal still subtracts
/// its terms in the dot product's order.
fn solve_spd<const N: usize>(a: &mut [[f64; N]; N], b: &mut [f64; N]) -> bool {
    for j in 0..N {
        let d = a[j][j];
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        a[j][j] = d;
        let inv_d = 1.0 / d;
        // Column j of the factor, contiguous, so the update below runs along rows.
        let mut col = [0.0; N];
        for i in j + 1..N {
            a[i][j] *= inv_d;
            col[i] = a[i][j];
        }
        for i in j + 1..N {
            let l_i = col[i];
            for (x, l_k) in a[i][j + 1..=i].iter_mut().zip(&col[j + 1..=i]) {
                *x -= l_i * l_k;
            }
        }
    }
    // L·y = b by columns, then Lᵀ·x = y by rows of L.
    for k in 0..N {
        b[k] /= a[k][k];
        let y_k = b[k];
        for i in k + 1..N {
            b[i] -= a[i][k] * y_k;
        }
    }
    for i in (0..N).rev() {
        b[i] /= a[i][i];
        let x_i = b[i];
        for (b_k, l) in b[..i].iter_mut().zip(&a[i][..i]) {
            *b_k -= l * x_i;
        }
    }
    true
}

/// How many times at most one implicit step is solved while its friction contacts' laws
/// are revised ([`World::revise_friction`]): the first solve and up to three revisions.
const FRICTION_PASSES: usize = 4;

/// How often at most one friction contact's law is revised in one step.
const MAX_REVISIONS: u8 = 2;

/// A slip whose trial force turned by more than about 8° in the solve is linearised
/// again about the new velocity (the cosine of that angle).
const SLIP_TURN_COS: f64 = 0.99;

/// Which bristle a contact of the implicit step owns: a contact feature's (with its
/// normal) or a sleeve's (with the plug's axis).
#[derive(Debug, Clone, Copy)]
enum Bristle {
    Tangential(usize, Vector3<f64>),
    Axial(usize, Vector3<f64>),
}

/// A friction contact of the implicit step, kept to revise its law after the solve and
/// to update its bristle (vectors in the socket's frame).
#[derive(Debug, Clone, Copy)]
struct Pending {
    bristle: Bristle,
    /// From the centre of mass to where the force acts (m).
    lever: Vector3<f64>,
    /// Friction capacity `μ·F_n` (N).
    cap: f64,
    /// For a shell or pin contact, what its capacity follows: the normal spring's force
    /// at the start of the step (N), its damping `k·dt + c` (N·s/m) and `μ`; a sleeve's
    /// grip holds a capacity that depends on its engagement alone.
    normal: Option<(f64, f64, f64)>,
    /// What the step's system holds for it: the law, and the explicit force it pushed
    /// (N), both kept so that a revision can take them out again.
    law: Friction,
    pushed: Vector3<f64>,
    /// How often `World::revise_friction` changed it this step.
    revisions: u8,
}

/// The law a friction contact follows through one implicit step.
#[derive(Debug, Clone, Copy)]
enum Friction {
    /// Sticking: the bristle's spring at its start-of-step deflection and, on the step's
    /// velocity, its damping `k_b·dt + c_b` (in the tangent plane or along the pin).
    Stick,
    /// Slipping at the capacity, `force` along the trial force. Across that direction (in
    /// the tangent plane) the trial force turns with the velocity: linearised about the
    /// velocity the trial was taken at, a damping `d_across` along the unit `across`, so
    /// that a slip turns or reverses within the step's own solve instead of pushing on
    /// for a whole step in its old direction.
    Slip {
        force: Vector3<f64>,
        across: Vector3<f64>,
        d_across: f64,
    },
}

/// The law a trial force calls for: stick within the capacity `cap`, otherwise slip at it
/// along the trial, linearised about the tangential velocity `v_t` the trial was taken
/// at. Returns the law and the explicit force it pushes (`held`, the bristle's spring at
/// the start of the step, when it sticks).
fn friction_law(
    bristle: Bristle,
    trial: Vector3<f64>,
    cap: f64,
    held: Vector3<f64>,
    v_t: Vector3<f64>,
    d_b: f64,
) -> (Friction, Vector3<f64>) {
    let t2 = trial.norm_squared();
    if t2 <= cap * cap {
        return (Friction::Stick, held);
    }
    let t = t2.sqrt();
    let force = trial * (cap / t);
    match bristle {
        Bristle::Tangential(_, n) => {
            // d(cap·trial/|trial|)/dv = −cap·d_b/|trial| across the trial's direction.
            let across = n.cross(&(trial / t));
            let d_across = cap * d_b / t;
            let law = Friction::Slip {
                force,
                across,
                d_across,
            };
            (law, force + across * (d_across * across.dot(&v_t)))
        }
        Bristle::Axial(..) => {
            let law = Friction::Slip {
                force,
                across: Vector3::zeros(),
                d_across: 0.0,
            };
            (law, force)
        }
    }
}

/// Adds a friction contact's share to (`sign` = 1) or takes it out of (−1) a system.
fn contribute(sys: &mut ImplicitSystem, pd: &Pending, sign: f64, d_b: f64) {
    sys.push(pd.pushed * sign, &pd.lever);
    let d = sign * d_b;
    match (pd.law, pd.bristle) {
        (Friction::Stick, Bristle::Tangential(_, n)) => {
            sys.add_damping_isotropic(d, &pd.lever);
            sys.add_damping_along(-d, &n, &pd.lever);
        }
        (Friction::Stick, Bristle::Axial(_, axis)) => sys.add_damping_along(d, &axis, &pd.lever),
        (
            Friction::Slip {
                across, d_across, ..
            },
            Bristle::Tangential(..),
        ) => sys.add_damping_along(sign * d_across, &across, &pd.lever),
        (Friction::Slip { .. }, Bristle::Axial(..)) => {}
    }
}

/// The robot's motion over its current controller cycle: the TCP moves from where the
/// cycle began at a constant twist, advanced one physics step at a time (a translation
/// and a fixed rotation increment per step, so no trigonometry in the inner loop).
#[derive(Debug, Clone, Copy)]
struct RobotCycle {
    /// Physics steps per robot cycle.
    steps: u32,
    /// Physics steps taken in this cycle.
    index: u32,
    /// The interpolated TCP, this physics step.
    tcp: Isometry3<f64>,
    /// Its translation per physics step (m).
    step_translation: Vector3<f64>,
    /// Its rotation per physics step.
    step_rotation: UnitQuaternion<f64>,
    tcp_twist: Twist<Base>,
}

impl World {
    /// A world with the socket at `base_from_socket` (the truth) and the robot's TCP at
    /// `start_tcp` (where the station starts the plug-in), the charger at rest on it.
    ///
    /// # Errors
    /// [`WorldError`] when the start pose is out of the robot's reach or a parameter is
    /// out of range.
    pub fn new(
        cfg: WorldConfig,
        base_from_socket: Pose<Base, Socket>,
        start_tcp: &Pose<Base, Charger>,
        seed: u64,
    ) -> Result<Self, WorldError> {
        let (max_dt_s, range) = match cfg.integrator {
            Integrator::SemiImplicitEuler => (1e-3, "physics_dt_s must be in (0, 1 ms] (explicit)"),
            Integrator::LinearlyImplicitEuler => (2e-3, "physics_dt_s must be in (0, 2 ms]"),
        };
        if !(cfg.physics_dt_s > 0.0 && cfg.physics_dt_s <= max_dt_s) {
            return Err(WorldError::Config(range));
        }
        // The robot moves once per controller cycle and the physics steps in between: a
        // step that does not divide the cycle would run the physics slower than the clock.
        if !steps_fit(cfg.robot.control_period_s(), cfg.physics_dt_s) {
            return Err(WorldError::Config(
                "physics_dt_s must divide the robot's control period (8 ms on a CB3, 2 ms on an e-Series)",
            ));
        }
        if !(cfg.body.mass_kg > 0.0 && cfg.body.inertia_c_kg_m2.min() > 0.0) {
            return Err(WorldError::Config(
                "the charger's mass and inertia must be positive",
            ));
        }
        if let Some(m) = &cfg.inlet {
            let positive = [
                m.axial_n_m,
                m.lateral_n_m,
                m.angular_nm_rad,
                m.mass_kg,
                m.inertia_kg_m2,
            ];
            if !(positive.iter().all(|v| v.is_finite() && *v > 0.0)
                && m.damping_ratio.is_finite()
                && m.damping_ratio >= 0.0)
            {
                return Err(WorldError::Config(
                    "the inlet mount's stiffnesses, mass and inertia must be positive",
                ));
            }
        }
        let tcp = cfg.flange_from_sensor.then(&cfg.sensor_from_charger);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ft_seed = rand_chacha::rand_core::Rng::next_u64(&mut rng);
        let mut world = Self {
            contact_model: ContactModel::new(cfg.geometry.clone()),
            robot: Ur10::at_pose(cfg.robot, tcp, start_tcp, cfg.robot.home_q())?,
            ft: FtSensor::new(cfg.ft, ft_seed),
            inlet: InletState::at_rest(&base_from_socket),
            base_from_socket,
            body: BodyState {
                com_b: Vector3::zeros(),
                rotation: UnitQuaternion::identity(),
                velocity_b: Vector3::zeros(),
                omega_b: Vector3::zeros(),
            },
            bristles: vec![Vector3::zeros(); ContactFeature::COUNT],
            grip_bristles: [0.0; 7],
            contacts: Vec::with_capacity(ContactFeature::COUNT),
            latest_ft: None,
            t_s: 0.0,
            last_arm_force_b: Vector3::zeros(),
            last_arm_torque_b: Vector3::zeros(),
            last_pins_engaged: 0,
            last_pins_made: PinsMade::default(),
            inertia_inv_c: Matrix3::from_diagonal(&cfg.body.inertia_c_kg_m2.map(|i| 1.0 / i)),
            charger_from_sensor: cfg.sensor_from_charger.inverse(),
            robot_cycle: RobotCycle {
                steps: 1,
                index: 0,
                tcp: Isometry3::identity(),
                step_translation: Vector3::zeros(),
                step_rotation: UnitQuaternion::identity(),
                tcp_twist: Twist::zero(),
            },
            active_bristles: Vec::with_capacity(ContactFeature::COUNT),
            pending: Vec::with_capacity(ContactFeature::COUNT + 7),
            cfg,
        };
        // The station's hand–eye calibration is done with the charger mounted, so the
        // start pose is where the plug really hangs: find the static sag under gravity,
        // and start the arm that much higher so the settled plug sits at `start_tcp`.
        world.settle_statically();
        let sag = start_tcp.isometry().inverse() * world.body_pose_b();
        let compensated = Pose::from_isometry(start_tcp.isometry() * sag.inverse());
        let seed_q = world.robot.q_rad();
        world.robot = Ur10::at_pose(world.cfg.robot, tcp, &compensated, seed_q)?;
        world.settle_statically();
        let period = world.cfg.robot.control_period_s();
        let steps = (period / world.cfg.physics_dt_s).round().max(1.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // ≥ 1, small
        let steps = steps as u32;
        let here = *world.robot.tcp_pose().isometry();
        world.robot_cycle = RobotCycle {
            steps,
            index: 0,
            tcp: here,
            step_translation: Vector3::zeros(),
            step_rotation: UnitQuaternion::identity(),
            tcp_twist: Twist::zero(),
        };
        Ok(world)
    }

    /// Puts the body at rest where gravity and the arm spring balance (no contact), to
    /// first order in the small deflection.
    fn settle_statically(&mut self) {
        let tcp = *self.robot.tcp_pose().isometry();
        let hanging = tcp * self.static_sag(&tcp);
        self.body.rotation = hanging.rotation;
        self.body.com_b = hanging
            .transform_point(&Point3::from(self.cfg.body.com_c_m))
            .coords;
        self.body.velocity_b = Vector3::zeros();
        self.body.omega_b = Vector3::zeros();
    }

    /// Where the charger hangs, touching nothing, when the robot's kinematic TCP is at
    /// `tcp_b`: its pose in that TCP's frame, the static sag under gravity to first order
    /// in the small deflection. The station's calibration takes it out (see
    /// [`World::new`] and [`World::park_socket_calibrated`]).
    #[must_use]
    pub fn static_sag(&self, tcp_b: &Isometry3<f64>) -> Isometry3<f64> {
        let m_g = self.cfg.body.mass_kg * self.cfg.gravity_b_m_s2;
        // The spring at the sensor point carries the weight: the body drops by m·g/k…
        let drop_b = m_g / self.cfg.arm.linear_n_m;
        let com_b = tcp_b
            .transform_point(&Point3::from(self.cfg.body.com_c_m))
            .coords
            + drop_b;
        let sensor_b = (tcp_b * self.charger_from_sensor.isometry())
            .translation
            .vector
            + drop_b;
        // …and the weight's moment about the sensor point tilts it by τ/k_r about there.
        let arm_b = com_b - sensor_b;
        let tilt =
            UnitQuaternion::from_scaled_axis(arm_b.cross(&m_g) / self.cfg.arm.angular_nm_rad);
        let rotation = tilt * tcp_b.rotation;
        let com_b = sensor_b + tilt * arm_b;
        let origin = com_b - rotation * self.cfg.body.com_c_m;
        tcp_b.inverse() * Isometry3::from_parts(Translation3::from(origin), rotation)
    }

    /// The robot (for commands and its state).
    pub const fn robot(&self) -> &Ur10 {
        &self.robot
    }

    /// The robot, to command it.
    pub const fn robot_mut(&mut self) -> &mut Ur10 {
        &mut self.robot
    }

    /// The sensor model (for fault injection).
    pub const fn ft_mut(&mut self) -> &mut FtSensor {
        &mut self.ft
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// Simulated time (s).
    #[must_use]
    pub const fn time_s(&self) -> f64 {
        self.t_s
    }

    /// The newest FT sample the sensor has emitted.
    #[must_use]
    pub const fn latest_ft(&self) -> Option<&FtSample> {
        self.latest_ft.as_ref()
    }

    /// The true socket pose.
    #[must_use]
    pub const fn base_from_socket(&self) -> &Pose<Base, Socket> {
        &self.base_from_socket
    }

    /// The fixed transform from the sensor's frame to the charger's, as the host
    /// configures it (to move measured wrenches into the charger frame).
    #[must_use]
    pub const fn charger_from_sensor(&self) -> Pose<Charger, Sensor> {
        self.charger_from_sensor
    }

    /// Advances by `duration_s` in whole physics steps (at least one), appending every FT
    /// sample emitted to `samples`.
    pub fn advance(&mut self, duration_s: f64, samples: &mut Vec<FtSample>) {
        let dt = self.cfg.physics_dt_s;
        // Whole steps only; rounding keeps the physics grid independent of control jitter.
        let steps = (duration_s / dt).round().max(1.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // small, positive
        let steps = steps as u64;
        for _ in 0..steps {
            if let Some(s) = self.step(dt) {
                samples.push(s);
            }
        }
    }

    /// One physics step of `dt_s`; returns the FT sample if one falls in this step.
    pub fn step(&mut self, dt_s: f64) -> Option<FtSample> {
        let cycle = &mut self.robot_cycle;
        if cycle.index == 0 {
            // A new controller cycle: the robot moves for the whole of it at once.
            let from = *self.robot.tcp_pose().isometry();
            self.robot.step(dt_s * f64::from(cycle.steps));
            let to = *self.robot.tcp_pose().isometry();
            let n = f64::from(cycle.steps);
            cycle.tcp = from;
            cycle.step_translation = (to.translation.vector - from.translation.vector) / n;
            cycle.step_rotation = UnitQuaternion::from_scaled_axis(
                (to.rotation * from.rotation.inverse()).scaled_axis() / n,
            );
            cycle.tcp_twist = self.robot.tcp_twist();
        }
        cycle.index += 1;
        cycle.tcp.translation.vector += cycle.step_translation;
        cycle.tcp.rotation = cycle.step_rotation * cycle.tcp.rotation;
        let (tcp, tcp_twist) = (cycle.tcp, cycle.tcp_twist);
        if cycle.index == cycle.steps {
            cycle.index = 0;
            // Land exactly on the robot's pose: no drift from summing increments.
            cycle.tcp = *self.robot.tcp_pose().isometry();
        }

        let pose_b = self.body_pose_b();
        let sensor_b = pose_b * self.charger_from_sensor.isometry();
        let (arm_force, arm_torque) = self.arm_wrench(&tcp, &tcp_twist, &sensor_b);
        let arm = (arm_force, arm_torque);
        match self.cfg.integrator {
            Integrator::SemiImplicitEuler => self.integrate_explicit(&pose_b, &sensor_b, arm, dt_s),
            Integrator::LinearlyImplicitEuler => {
                let target = self.arm_target_velocity(&tcp, &tcp_twist);
                self.integrate_implicit(&pose_b, &sensor_b, arm, target, dt_s);
            }
        }
        self.t_s += dt_s;
        self.last_arm_force_b = arm_force;
        self.last_arm_torque_b = arm_torque;
        if arm_force.norm_squared() > self.cfg.protective_stop_force_n.powi(2) {
            self.robot.protective_stop();
        }
        // The sensor reports the wrench the charger puts on it: the spring's reaction,
        // expressed in the sensor frame, which moves with the charger.
        let inv = sensor_b.rotation.inverse();
        let w_ft = Wrench::<Sensor>::new(inv * -arm_force, inv * -arm_torque);
        let sample = self.ft.update(self.t_s, &w_ft);
        if let Some(s) = sample {
            self.latest_ft = Some(s);
        }
        sample
    }

    /// One step of semi-implicit Euler with every force explicit, from the body's pose,
    /// its sensor point's and the arm's wrench at the start of the step.
    fn integrate_explicit(
        &mut self,
        pose_b: &Isometry3<f64>,
        sensor_b: &Isometry3<f64>,
        (arm_force, arm_torque): (Vector3<f64>, Vector3<f64>),
        dt_s: f64,
    ) {
        let com = self.body.com_b;
        let mut force = arm_force + self.cfg.body.mass_kg * self.cfg.gravity_b_m_s2;
        let mut torque = arm_torque + (sensor_b.translation.vector - com).cross(&arm_force);
        let (contact_force, contact_torque) = self.contact_wrench(pose_b, dt_s);
        force += contact_force;
        torque += contact_torque;
        if let Some(mount) = self.cfg.inlet {
            // The contacts' reaction on the inlet, about the socket's origin.
            let s = com - self.inlet.pose_b.translation.vector;
            let reaction = (-contact_force, -(contact_torque + s.cross(&contact_force)));
            self.step_inlet_explicit(&mount, reaction, dt_s);
        }

        // Semi-implicit Euler: velocities first, then positions with the new velocities.
        // The rotational dynamics in body axes, where the inertia is diagonal.
        let b = &mut self.body;
        b.velocity_b += force / self.cfg.body.mass_kg * dt_s;
        let r = b.rotation.to_rotation_matrix();
        let inertia = self.cfg.body.inertia_c_kg_m2;
        let omega_c = r.inverse_transform_vector(&b.omega_b);
        let torque_c = r.inverse_transform_vector(&torque);
        let gyro_c = omega_c.cross(&inertia.component_mul(&omega_c));
        let alpha_c = (self.inertia_inv_c * (torque_c - gyro_c)) * dt_s;
        b.omega_b += r * alpha_c;
        self.move_body(dt_s);
    }

    /// The inlet's semi-implicit Euler step under the contacts' reaction and its mount.
    fn step_inlet_explicit(
        &mut self,
        mount: &InletMount,
        (force, torque): (Vector3<f64>, Vector3<f64>),
        dt_s: f64,
    ) {
        // The mount's terms with dt = 0 are its springs alone; the damping explicitly.
        let m = self.mount_terms(mount, 0.0);
        let f = m.force - m.d_linear * self.inlet.velocity_b;
        let t = m.torque - self.inlet.omega_b * m.d_angular;
        let dv = (force + f) / mount.mass_kg * dt_s;
        let dw = (torque + t) / mount.inertia_kg_m2 * dt_s;
        self.inlet.velocity_b += dv;
        self.inlet.omega_b += dw;
        self.move_inlet(dt_s);
    }

    /// One step of linearly implicit Euler (module docs): every contact's spring and
    /// damper, and every sticking friction bristle, acts with the velocity at the end of
    /// the step, so the stiff contacts cannot make the step unstable. The arm, gravity,
    /// the latch and the gyroscopic term are soft and stay explicit.
    fn integrate_implicit(
        &mut self,
        pose_b: &Isometry3<f64>,
        sensor_b: &Isometry3<f64>,
        (arm_force, arm_torque): (Vector3<f64>, Vector3<f64>),
        (target_v, target_omega): (Vector3<f64>, Vector3<f64>),
        dt_s: f64,
    ) {
        let m = self.cfg.body.mass_kg;
        let com = self.body.com_b;
        let rot = self.body.rotation.to_rotation_matrix().into_inner();
        let inertia_b =
            rot * Matrix3::from_diagonal(&self.cfg.body.inertia_c_kg_m2) * rot.transpose();
        let (v, omega) = (self.body.velocity_b, self.body.omega_b);
        let mut sys = ImplicitSystem {
            force: m * self.cfg.gravity_b_m_s2,
            torque: -omega.cross(&(inertia_b * omega)),
            ..ImplicitSystem::default()
        };
        // The arm's spring–damper at the end of the step, `k·(Δ + dt·(v_t − v′)) +
        // c·(v_t − v′)`: its explicit part is the start-of-step wrench plus `c·v + k·dt·v_t`
        // (the target moves on), the rest a damping `k·dt + c` on the body's velocity.
        let arm = &self.cfg.arm;
        let sensor_lever = sensor_b.translation.vector - com;
        let sensor_v = v + omega.cross(&sensor_lever);
        sys.push(
            arm_force + arm.linear_damping_n_s_m * sensor_v + arm.linear_n_m * dt_s * target_v,
            &sensor_lever,
        );
        sys.torque += arm_torque
            + arm.angular_damping_nm_s_rad * omega
            + arm.angular_nm_rad * dt_s * target_omega;
        let d_linear = arm.linear_n_m * dt_s + arm.linear_damping_n_s_m;
        sys.add_damping_isotropic(d_linear, &sensor_lever);
        sys.d_ww +=
            Matrix3::identity() * (arm.angular_nm_rad * dt_s + arm.angular_damping_nm_s_rad);
        let mut contacts_s = self.contact_system(pose_b, dt_s);
        let socket_rot = self.inlet.pose_b.rotation.to_rotation_matrix().into_inner();
        let coupled = match self.cfg.inlet {
            Some(mount) => {
                let touching = !self.contacts.is_empty() || self.last_pins_engaged > 0;
                if !touching {
                    self.step_inlet_alone(&mount, dt_s);
                }
                touching.then_some(mount)
            }
            None => None,
        };
        let inlet_start = (self.inlet.velocity_b, self.inlet.omega_b);
        // Solved again while a friction contact's stick or slip, predicted from the
        // start-of-step velocity, disagrees with the velocity the solve found
        // (`revise_friction`): a prediction left wrong reverses slips by a whole step's
        // impulse and chatters (module docs, "Friction").
        for _ in 0..FRICTION_PASSES {
            (self.inlet.velocity_b, self.inlet.omega_b) = inlet_start;
            // Turned into the base frame once: the plug's rows and the coupled solve use it.
            let mut contacts_b = ImplicitSystem::default();
            contacts_b.add_rotated(&contacts_s, &socket_rot);
            let mut all = sys.clone();
            all.add(&contacts_b);
            let (d_vv, d_vw, d_ww) = all.damping_blocks();
            let p = d_vv * dt_s + Matrix3::from_diagonal_element(m);
            let q = d_vw * dt_s;
            let r = d_ww * dt_s + inertia_b;
            let linear = v * m + all.force * dt_s;
            let angular = inertia_b * omega + all.torque * dt_s;
            if let Some(mount) = &coupled {
                let plug = [[p, q], [q.transpose(), r]];
                self.solve_coupled(mount, plug, (linear, angular), &contacts_b, dt_s);
            } else {
                Self::solve_plug(
                    &mut self.body,
                    [[p, q], [q.transpose(), r]],
                    linear,
                    angular,
                );
            }
            if !self.revise_friction(&mut contacts_s, dt_s) {
                break;
            }
        }
        self.update_bristles(dt_s);
        self.move_body(dt_s);
        if coupled.is_some() {
            self.move_inlet(dt_s);
        }
    }

    /// The plug's own implicit step: `[[P, Q], [Qᵀ, R]]·(v′, ω′) = (a, b)` by the Schur
    /// complement: ω′ from `(R − Qᵀ·P⁻¹·Q)·ω′ = b − Qᵀ·P⁻¹·a`, then `v′ = P⁻¹·(a − Q·ω′)`.
    /// Both 3×3 blocks are positive definite (the whole matrix is), so they invert on
    /// finite input; on anything else the velocities stay.
    fn solve_plug(
        body: &mut BodyState,
        [[p, q], [_, r]]: [[Matrix3<f64>; 2]; 2],
        linear: Vector3<f64>,
        angular: Vector3<f64>,
    ) {
        if let Some(p_inv) = p.try_inverse() {
            let p_inv_q = p_inv * q;
            let schur = r - q.transpose() * p_inv_q;
            if let Some(schur_inv) = schur.try_inverse() {
                let p_inv_a = p_inv * linear;
                let omega_new = schur_inv * (angular - q.transpose() * p_inv_a);
                body.omega_b = omega_new;
                body.velocity_b = p_inv_a - p_inv_q * omega_new;
            }
        }
    }

    /// Checks each friction contact's law against the end-of-step velocity just solved
    /// for, and changes `contacts_s` (the contacts' system, socket frame) where it
    /// disagrees: a stick whose bristle would pull harder than its capacity slips at it
    /// instead; a slip whose end-of-step trial force is within the capacity sticks; a slip
    /// whose trial force turned by more than [`SLIP_TURN_COS`] is linearised again about
    /// the new velocity. The capacity is taken from the normal force solved for, not the
    /// one predicted. True when something changed and the step must be solved again. A
    /// contact is revised at most [`MAX_REVISIONS`] times, so one on the edge of its cone
    /// settles.
    fn revise_friction(&mut self, contacts_s: &mut ImplicitSystem, dt_s: f64) -> bool {
        let k_b = self.cfg.contact.bristle_n_m;
        let c_b = self.cfg.contact.bristle_damping_n_s_m;
        let d_b = k_b * dt_s + c_b;
        let (v_com, omega) = self.body_velocity_s();
        let mut changed = false;
        for pd in &mut self.pending {
            if pd.revisions >= MAX_REVISIONS {
                continue;
            }
            let v = v_com + omega.cross(&pd.lever);
            // The bristle's spring at the start of the step, and the velocity it slides at.
            let (start, v_t) = match pd.bristle {
                Bristle::Tangential(idx, n) => (self.bristles[idx], v - n * v.dot(&n)),
                Bristle::Axial(i, axis) => (axis * self.grip_bristles[i], axis * v.dot(&axis)),
            };
            if let (Some((spring_n, d_n, mu)), Bristle::Tangential(_, n)) = (pd.normal, pd.bristle)
            {
                pd.cap = mu * (spring_n - d_n * v.dot(&n)).max(0.0);
            }
            let trial = -k_b * (start + v_t * dt_s) - c_b * v_t;
            let t2 = trial.norm_squared();
            let consistent = match pd.law {
                Friction::Stick => t2 <= pd.cap * pd.cap,
                Friction::Slip { force, .. } => {
                    t2 > pd.cap * pd.cap
                        && (force.norm() - pd.cap).abs() <= 0.05 * pd.cap
                        && force.dot(&trial) >= SLIP_TURN_COS * force.norm() * t2.sqrt()
                }
            };
            if consistent {
                continue;
            }
            contribute(contacts_s, pd, -1.0, d_b);
            (pd.law, pd.pushed) = friction_law(pd.bristle, trial, pd.cap, -k_b * start, v_t, d_b);
            contribute(contacts_s, pd, 1.0, d_b);
            pd.revisions += 1;
            changed = true;
        }
        changed
    }

    /// The implicit step of plug and inlet together, while they touch: every contact
    /// acts on the velocity of the plug relative to the inlet, `u_p − T·u_i`, where
    /// `T = [[I, −[s]×], [0, I]]` carries the inlet's twist from the socket's origin to the
    /// plug's centre of mass (`s` from the one to the other). With `D_c` the contacts'
    /// damping blocks and `F_c` their explicit wrench (both about the plug's centre of
    /// mass), the plug's rows are `plug·u_p′ − dt·D_c·T·u_i′ = plug_rhs`, the inlet's
    /// `(M_i + dt·(Tᵀ·D_c·T + D_m))·u_i′ − dt·Tᵀ·D_c·u_p′ = M_i·u_i + dt·(F_m − Tᵀ·F_c)`,
    /// `D_m` and `F_m` the mount's spring–damper. The 12×12 matrix is symmetric positive
    /// definite, solved by Cholesky.
    fn solve_coupled(
        &mut self,
        mount: &InletMount,
        plug: [[Matrix3<f64>; 2]; 2],
        (plug_linear, plug_angular): (Vector3<f64>, Vector3<f64>),
        contacts_b: &ImplicitSystem,
        dt_s: f64,
    ) {
        let (c_vv, c_vw, c_ww) = contacts_b.damping_blocks();
        let s = self.body.com_b - self.inlet.pose_b.translation.vector;
        let sx = s.cross_matrix();
        let m = self.mount_terms(mount, dt_s);
        // By 3×3 blocks, T = [[I, −S], [0, I]] with S = [s]×, so Tᵀ = [[I, 0], [S, I]]:
        // D_c·T = [[c_vv, c_vw − c_vv·S], [c_vwᵀ, c_ww − c_vwᵀ·S]] and Tᵀ·D_c·T adds S times
        // its top row to its bottom row. A 12×12 product of general matrices would do
        // the same work many times over; this is the step's hottest code.
        let c_wv = c_vw.transpose();
        let dct_01 = c_vw - c_vv * sx;
        let dct_11 = c_ww - c_wv * sx;
        let dct = [[c_vv, dct_01], [c_wv, dct_11]];
        let tdct = [[c_vv, dct_01], [sx * c_vv + c_wv, sx * dct_01 + dct_11]];
        // The 12×12 matrix by its 3×3 blocks (plug v, ω, then inlet v, ω).
        let mut a = [[0.0; 12]; 12];
        let mut add = |bi: usize, bj: usize, m: &Matrix3<f64>| {
            for (r, row) in a[3 * bi..3 * bi + 3].iter_mut().enumerate() {
                for (c, x) in row[3 * bj..3 * bj + 3].iter_mut().enumerate() {
                    *x += m[(r, c)];
                }
            }
        };
        // `solve_spd` reads only the lower triangle: the blocks above it are left out.
        for p in 0..2 {
            for q in 0..2 {
                if p >= q {
                    add(p, q, &plug[p][q]);
                    add(2 + p, 2 + q, &(tdct[p][q] * dt_s));
                }
                add(2 + q, p, &(dct[p][q] * -dt_s).transpose());
            }
        }
        // The inlet's mass and its mount, on the diagonal.
        add(
            2,
            2,
            &(Matrix3::from_diagonal_element(mount.mass_kg) + m.d_linear * dt_s),
        );
        add(
            3,
            3,
            &Matrix3::from_diagonal_element(mount.inertia_kg_m2 + m.d_angular * dt_s),
        );
        let f_c = contacts_b.force;
        let inlet_linear = self.inlet.velocity_b * mount.mass_kg + (m.force - f_c) * dt_s;
        let inlet_angular = self.inlet.omega_b * mount.inertia_kg_m2
            + (m.torque - (s.cross(&f_c) + contacts_b.torque)) * dt_s;
        let mut b = [0.0; 12];
        for (k, v) in [plug_linear, plug_angular, inlet_linear, inlet_angular]
            .iter()
            .enumerate()
        {
            b[3 * k..3 * k + 3].copy_from_slice(v.as_slice());
        }
        // Positive definite on finite input; on anything else the velocities stay.
        if solve_spd(&mut a, &mut b) {
            let v = |k: usize| Vector3::new(b[3 * k], b[3 * k + 1], b[3 * k + 2]);
            self.body.velocity_b = v(0);
            self.body.omega_b = v(1);
            self.inlet.velocity_b = v(2);
            self.inlet.omega_b = v(3);
        }
    }

    /// The mount's share of an implicit step (base frame): the damping `D_m = K·dt + C`
    /// on the inlet's twist — a 3×3 block on its velocity, isotropic on its rotation —
    /// and the springs at the start of the step `F_m = −K·(deflection)`, a force at the
    /// socket's origin and a torque.
    fn mount_terms(&self, mount: &InletMount, dt_s: f64) -> MountTerms {
        let rest = self.base_from_socket.isometry();
        let r0 = rest.rotation.to_rotation_matrix().into_inner();
        let k_s = Vector3::new(mount.lateral_n_m, mount.lateral_n_m, mount.axial_n_m);
        let c_s = k_s.map(|k| mount.damping(k, mount.mass_kg));
        let d_s = k_s * dt_s + c_s;
        let k_r = mount.angular_nm_rad;
        let c_r = mount.damping(k_r, mount.inertia_kg_m2);
        let offset = self.inlet.pose_b.translation.vector - rest.translation.vector;
        let turn = (self.inlet.pose_b.rotation * rest.rotation.inverse()).scaled_axis();
        MountTerms {
            d_linear: r0 * Matrix3::from_diagonal(&d_s) * r0.transpose(),
            d_angular: k_r * dt_s + c_r,
            // −R₀·K_s·R₀ᵀ·offset, without forming the matrix.
            force: -(r0 * k_s.component_mul(&(r0.transpose() * offset))),
            torque: -k_r * turn,
        }
    }

    /// The inlet on its own (nothing touches it), implicit in its mount: rings down to rest
    /// after the plug leaves, and is left alone once there.
    fn step_inlet_alone(&mut self, mount: &InletMount, dt_s: f64) {
        let moved = self.inlet.pose_b != *self.base_from_socket.isometry();
        if !moved && self.inlet.twist() == Vector6::zeros() {
            return;
        }
        let m = self.mount_terms(mount, dt_s);
        let a = Matrix3::from_diagonal_element(mount.mass_kg) + m.d_linear * dt_s;
        let b = self.inlet.velocity_b * mount.mass_kg + m.force * dt_s;
        if let Some(chol) = a.cholesky() {
            self.inlet.velocity_b = chol.solve(&b);
            self.inlet.omega_b = (self.inlet.omega_b * mount.inertia_kg_m2 + m.torque * dt_s)
                / (mount.inertia_kg_m2 + m.d_angular * dt_s);
        }
        self.move_inlet(dt_s);
        // Back at rest to within a micrometre and a microradian: exactly at rest, so the
        // step above is skipped again.
        let rest = self.base_from_socket.isometry();
        let offset = (self.inlet.pose_b.translation.vector - rest.translation.vector).norm();
        let turn = (self.inlet.pose_b.rotation * rest.rotation.inverse()).angle();
        if offset < 1e-6 && turn < 1e-6 && self.inlet.twist().norm() < 1e-6 {
            self.inlet = InletState::at_rest(&self.base_from_socket);
        }
    }

    /// The inlet's pose follows its new velocities.
    fn move_inlet(&mut self, dt_s: f64) {
        let i = &mut self.inlet;
        i.pose_b.translation.vector += i.velocity_b * dt_s;
        i.pose_b.rotation = UnitQuaternion::from_scaled_axis(i.omega_b * dt_s) * i.pose_b.rotation;
    }

    /// The contacts' share of the implicit step, in the socket's frame (where the contacts
    /// are found: the body's motion is turned into it once, and the sums out of it once):
    /// the position-dependent forces (springs at their start-of-step deflection) and the
    /// velocity-proportional ones as damping blocks. The bristles of this integrator are
    /// kept in the socket's frame. Friction is predicted to stick or slip from the
    /// start-of-step velocity ([`friction_law`]): a sticking bristle is implicit (its
    /// spring `k_b` acts on `v·dt`, a damping `k_b·dt + c_b`); a slipping one pushes
    /// `μ·F_n` along its trial force, its direction linearised in the velocity. Each is
    /// kept in `self.pending` for [`World::revise_friction`].
    fn contact_system(&mut self, pose_b: &Isometry3<f64>, dt_s: f64) -> ImplicitSystem {
        let socket_b = self.inlet.pose_b;
        let socket_from_plug: Pose<Socket, Charger> =
            Pose::from_isometry(socket_b.inverse() * pose_b);
        let mut contacts = std::mem::take(&mut self.contacts);
        let mut engaged_m = [0.0; 7];
        self.contact_model
            .contacts(&socket_from_plug, &mut contacts, &mut engaged_m);

        let p = self.cfg.contact;
        let (k_b, c_b) = (p.bristle_n_m, p.bristle_damping_n_s_m);
        let d_b = k_b * dt_s + c_b;
        let scale = self.cfg.friction_scale;
        let com = socket_b
            .inverse_transform_point(&Point3::from(self.body.com_b))
            .coords;
        let (v_com, omega) = self.body_velocity_s();
        let mut sys = ImplicitSystem::default();
        self.pending.clear();
        let mut touched = [false; ContactFeature::COUNT];
        for c in &contacts {
            let n_s = c.normal_s;
            let lever = c.point_s.coords - com;
            let v = v_com + omega.cross(&lever);
            let (k, c_n, mu) = p.coefficients(c.feature);
            let idx = c.feature.index();
            touched[idx] = true;
            let d_n = k * dt_s + c_n;
            let spring_n = k * c.depth_m;
            // The normal force predicted for the end of the step: a contact that opens
            // faster than its spring pushes does not pull.
            let f_n = spring_n - d_n * v.dot(&n_s);
            let bristle = &mut self.bristles[idx];
            *bristle -= n_s * bristle.dot(&n_s); // stay in the tangent plane
            if f_n <= 0.0 {
                *bristle = Vector3::zeros();
                continue;
            }
            let v_t = v - n_s * v.dot(&n_s);
            let trial = -k_b * (*bristle + v_t * dt_s) - c_b * v_t;
            let cap = scale * mu * f_n;
            let kind = Bristle::Tangential(idx, n_s);
            let (law, pushed) = friction_law(kind, trial, cap, -k_b * *bristle, v_t, d_b);
            sys.push(n_s * spring_n, &lever);
            sys.add_damping_along(d_n, &n_s, &lever);
            let pd = Pending {
                bristle: kind,
                lever,
                cap,
                normal: Some((spring_n, d_n, scale * mu)),
                law,
                pushed,
                revisions: 0,
            };
            contribute(&mut sys, &pd, 1.0, d_b);
            self.pending.push(pd);
        }
        self.rest_untouched_bristles(&touched, &contacts);

        // Sleeves gripping their pins: axial friction up to a capacity that builds up with
        // the engaged length, stick or slip like the bristles above.
        let plug_s = socket_from_plug.isometry();
        let axis_s = plug_s.rotation * Vector3::z();
        let g = self.contact_model.geometry();
        let mut engaged = 0;
        for (i, (pin, &e)) in g.pins.iter().zip(&engaged_m).enumerate() {
            if e <= 0.0 {
                self.grip_bristles[i] = 0.0;
                continue;
            }
            engaged += 1;
            let (cap, mouth_c) = (scale * g.grip_capacity_n(pin, e), pin.mouth_c());
            let lever = plug_s.transform_point(&mouth_c).coords - com;
            let v_axial = (v_com + omega.cross(&lever)).dot(&axis_s) * axis_s;
            let held = -k_b * self.grip_bristles[i] * axis_s;
            let trial = held - (k_b * dt_s + c_b) * v_axial;
            let kind = Bristle::Axial(i, axis_s);
            let (law, pushed) = friction_law(kind, trial, cap, held, v_axial, d_b);
            let pd = Pending {
                bristle: kind,
                lever,
                cap,
                normal: None,
                law,
                pushed,
                revisions: 0,
            };
            contribute(&mut sys, &pd, 1.0, d_b);
            self.pending.push(pd);
        }
        self.last_pins_engaged = engaged;
        self.last_pins_made = pins_made(&g.pins, &engaged_m);

        if self.cfg.latch_present {
            let depth = socket_from_plug.isometry().translation.vector.z;
            let f = g.latch_force_n(depth);
            if f != 0.0 {
                sys.push(Vector3::z() * f, &(plug_s.translation.vector - com));
            }
        }
        self.contacts = contacts;
        sys
    }

    /// A feature out of contact this step has its bristle at rest again; `touched` marks
    /// the ones in `contacts`.
    fn rest_untouched_bristles(
        &mut self,
        touched: &[bool; ContactFeature::COUNT],
        contacts: &[Contact],
    ) {
        for &idx in &self.active_bristles {
            if !touched[idx] {
                self.bristles[idx] = Vector3::zeros();
            }
        }
        self.active_bristles.clear();
        self.active_bristles
            .extend(contacts.iter().map(|c| c.feature.index()));
    }

    /// The body's linear (centre of mass) and angular velocity relative to the inlet, in
    /// the socket's frame, where the implicit step works out its contacts.
    fn body_velocity_s(&self) -> (Vector3<f64>, Vector3<f64>) {
        let socket = &self.inlet.pose_b;
        let s = self.body.com_b - socket.translation.vector;
        let v = self.body.velocity_b - (self.inlet.velocity_b + self.inlet.omega_b.cross(&s));
        let w = self.body.omega_b - self.inlet.omega_b;
        (
            socket.rotation.inverse_transform_vector(&v),
            socket.rotation.inverse_transform_vector(&w),
        )
    }

    /// After the implicit solve: each bristle follows the end-of-step velocity (sticking)
    /// or rests where its spring holds the slipping force at the end of the step.
    fn update_bristles(&mut self, dt_s: f64) {
        let k_b = self.cfg.contact.bristle_n_m;
        let c_b = self.cfg.contact.bristle_damping_n_s_m;
        let (v_com, omega) = self.body_velocity_s();
        for pd in &self.pending {
            let v = v_com + omega.cross(&pd.lever);
            match (pd.law, pd.bristle) {
                (Friction::Stick, Bristle::Tangential(idx, n)) => {
                    let b = &mut self.bristles[idx];
                    let v_t = v - n * v.dot(&n);
                    *b += v_t * dt_s;
                    let f = -k_b * *b - c_b * v_t;
                    let f_norm = f.norm();
                    if f_norm > pd.cap {
                        *b = -f * (pd.cap / f_norm) / k_b;
                    }
                }
                (Friction::Stick, Bristle::Axial(i, axis)) => {
                    let s = &mut self.grip_bristles[i];
                    let v_axial = v.dot(&axis);
                    *s += v_axial * dt_s;
                    let f = -k_b * *s - c_b * v_axial;
                    if f.abs() > pd.cap {
                        *s = -f.signum() * pd.cap / k_b;
                    }
                }
                (
                    Friction::Slip {
                        across, d_across, ..
                    },
                    Bristle::Tangential(idx, n),
                ) => {
                    // The linearised slip force at the end-of-step velocity, at the cap.
                    let v_t = v - n * v.dot(&n);
                    let f = pd.pushed - across * (d_across * across.dot(&v_t));
                    let f_norm = f.norm();
                    self.bristles[idx] = if f_norm > 0.0 {
                        -f * (pd.cap / f_norm) / k_b
                    } else {
                        Vector3::zeros()
                    };
                }
                (Friction::Slip { force, .. }, Bristle::Axial(i, axis)) => {
                    self.grip_bristles[i] = -force.dot(&axis) / k_b;
                }
            }
        }
    }

    /// The position half of either integrator: the pose follows the new velocities.
    fn move_body(&mut self, dt_s: f64) {
        let b = &mut self.body;
        b.com_b += b.velocity_b * dt_s;
        // q̇ = ½ ω ⊗ q, renormalised: exact to second order in ω·dt (≈ 10⁻³ here).
        let w = b.omega_b * (0.5 * dt_s);
        let q = b.rotation.into_inner();
        let dq = nalgebra::Quaternion::new(0.0, w.x, w.y, w.z) * q;
        b.rotation = UnitQuaternion::new_normalize(q + dq);
    }

    /// Pose of the charger body (its frame `c`) in the base frame.
    fn body_pose_b(&self) -> Isometry3<f64> {
        let r = self.body.rotation;
        let origin = self.body.com_b - r * self.cfg.body.com_c_m;
        Isometry3::from_parts(Translation3::from(origin), r)
    }

    /// The velocity of the arm spring's anchor: its point (where the sensor would be on
    /// a rigid arm) and its rotation, base frame.
    fn arm_target_velocity(
        &self,
        tcp: &Isometry3<f64>,
        tcp_twist: &Twist<Base>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let target = tcp * self.charger_from_sensor.isometry();
        let linear = tcp_twist.linear_m_s
            + tcp_twist
                .angular_rad_s
                .cross(&(target.translation.vector - tcp.translation.vector));
        (linear, tcp_twist.angular_rad_s)
    }

    /// The arm spring–damper's force and torque on the body, acting at the sensor point.
    /// The rotational spring acts on the quaternion error, `τ = k·2·sign(w)·v`, which is
    /// `k·θ` to within θ²/24 (0.1 % at 9°) and needs no trigonometry.
    fn arm_wrench(
        &self,
        tcp: &Isometry3<f64>,
        tcp_twist: &Twist<Base>,
        sensor_b: &Isometry3<f64>,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let a = &self.cfg.arm;
        let target = tcp * self.charger_from_sensor.isometry();
        let target_point = target.translation.vector;
        let target_velocity = tcp_twist.linear_m_s
            + tcp_twist
                .angular_rad_s
                .cross(&(target_point - tcp.translation.vector));
        let body_point = sensor_b.translation.vector;
        let body_velocity =
            self.body.velocity_b + self.body.omega_b.cross(&(body_point - self.body.com_b));
        let force = a.linear_n_m * (target_point - body_point)
            + a.linear_damping_n_s_m * (target_velocity - body_velocity);

        let error = (target.rotation * sensor_b.rotation.inverse()).into_inner();
        let error = error.imag() * (2.0 * error.w.signum());
        let torque = a.angular_nm_rad * error
            + a.angular_damping_nm_s_rad * (tcp_twist.angular_rad_s - self.body.omega_b);
        (force, torque)
    }

    /// Contact forces (penalty + bristle friction), the sleeves' grip and the latch, as a
    /// force and a torque about the centre of mass (base frame).
    fn contact_wrench(
        &mut self,
        pose_b: &Isometry3<f64>,
        dt_s: f64,
    ) -> (Vector3<f64>, Vector3<f64>) {
        let socket_b = self.inlet.pose_b;
        let inlet = self.inlet;
        // A point's velocity relative to the inlet's material point there.
        let relative = |v: Vector3<f64>, at_b: Vector3<f64>| {
            v - (inlet.velocity_b + inlet.omega_b.cross(&(at_b - socket_b.translation.vector)))
        };
        let socket_from_plug: Pose<Socket, Charger> =
            Pose::from_isometry(socket_b.inverse() * pose_b);
        let mut contacts = std::mem::take(&mut self.contacts);
        let mut engaged_m = [0.0; 7];
        self.contact_model
            .contacts(&socket_from_plug, &mut contacts, &mut engaged_m);

        let p = self.cfg.contact;
        let scale = self.cfg.friction_scale;
        let com = self.body.com_b;
        let socket_rot = socket_b.rotation.to_rotation_matrix();
        let mut force = Vector3::zeros();
        let mut torque = Vector3::zeros();
        let mut apply = |f: Vector3<f64>, at_b: Vector3<f64>| {
            force += f;
            torque += (at_b - com).cross(&f);
        };

        let mut touched = [false; ContactFeature::COUNT];
        for c in &contacts {
            let at_b = socket_rot * c.point_s.coords + socket_b.translation.vector;
            let n_b = socket_rot * c.normal_s;
            let v = relative(
                self.body.velocity_b + self.body.omega_b.cross(&(at_b - com)),
                at_b,
            );
            // The penetration grows when the point moves against the normal.
            let penetration_rate = -v.dot(&n_b);
            let (k, c_n, mu) = p.coefficients(c.feature);
            let mu = scale * mu;
            let f_n = (k * c.depth_m + c_n * penetration_rate).max(0.0);
            let idx = c.feature.index();
            touched[idx] = true;
            let v_t = v - n_b * v.dot(&n_b);
            let bristle = &mut self.bristles[idx];
            *bristle += v_t * dt_s;
            *bristle -= n_b * bristle.dot(&n_b); // stay in the tangent plane
            let mut f_t = -p.bristle_n_m * *bristle - p.bristle_damping_n_s_m * v_t;
            let cap = mu * f_n;
            let f_t_norm = f_t.norm();
            if f_t_norm > cap {
                // Slip: the bristle yields to where its spring holds exactly μ·F_n.
                f_t *= cap / f_t_norm;
                *bristle = -f_t / p.bristle_n_m;
            }
            apply(n_b * f_n + f_t, at_b);
        }
        self.rest_untouched_bristles(&touched, &contacts);

        // Sleeves gripping their pins: axial friction up to a capacity that builds up with
        // the engaged length.
        let axis_b = pose_b.rotation * Vector3::z();
        let g = self.contact_model.geometry();
        let mut engaged = 0;
        for (i, (pin, &e)) in g.pins.iter().zip(&engaged_m).enumerate() {
            if e <= 0.0 {
                self.grip_bristles[i] = 0.0;
                continue;
            }
            engaged += 1;
            let (cap, mouth_c) = (scale * g.grip_capacity_n(pin, e), pin.mouth_c());
            let at_b = pose_b.transform_point(&mouth_c).coords;
            let v = relative(
                self.body.velocity_b + self.body.omega_b.cross(&(at_b - com)),
                at_b,
            );
            let v_axial = v.dot(&axis_b);
            let s = &mut self.grip_bristles[i];
            *s += v_axial * dt_s;
            let mut f = -p.bristle_n_m * *s - p.bristle_damping_n_s_m * v_axial;
            if f.abs() > cap {
                f = f.signum() * cap;
                *s = -f / p.bristle_n_m;
            }
            apply(axis_b * f, at_b);
        }
        self.last_pins_engaged = engaged;
        self.last_pins_made = pins_made(&g.pins, &engaged_m);

        if self.cfg.latch_present {
            let depth = socket_from_plug.isometry().translation.vector.z;
            let f = g.latch_force_n(depth);
            if f != 0.0 {
                let z_s_b = socket_b.rotation * Vector3::z();
                apply(z_s_b * f, pose_b.translation.vector);
            }
        }
        self.contacts = contacts;
        (force, torque)
    }

    /// What is physically true now.
    #[must_use]
    pub fn truth(&self) -> Truth {
        let rest_inv = self.base_from_socket.isometry().inverse();
        Truth {
            t_s: self.t_s,
            socket_from_plug: Pose::from_isometry(self.inlet.pose_b.inverse() * self.body_pose_b()),
            socket_from_tcp: Pose::from_isometry(rest_inv * self.robot.tcp_pose().isometry()),
            rest_from_socket: Pose::from_isometry(rest_inv * self.inlet.pose_b),
            arm_force_b_n: self.last_arm_force_b,
            contacts: self.contacts.len(),
            pins_engaged: self.last_pins_engaged,
            pins_made: self.last_pins_made,
        }
    }

    /// Which of the connector's contacts are made now (what the EVSE sees each step).
    #[must_use]
    pub const fn pins_made(&self) -> PinsMade {
        self.last_pins_made
    }

    /// Stops the robot (the supervisor's first reaction to a fault).
    pub fn stop_robot(&mut self) {
        self.robot.stopl(4.0);
    }

    /// The robot's measured TCP twist command helper: rotates a charger-frame twist into
    /// the base frame with the robot's current (measured) TCP orientation.
    #[must_use]
    pub fn twist_to_base(&self, twist_c: &Twist<Charger>) -> Twist<Base> {
        self.robot.tcp_pose().rotate_twist(twist_c)
    }

    /// The force and torque the arm's compliance puts on the charger in the last step
    /// (N, N·m, base frame; the torque about the sensor point): what a controller's own
    /// joint-torque estimate of the TCP wrench would show, without the sensor's noise.
    #[must_use]
    pub const fn arm_wrench_b(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.last_arm_force_b, self.last_arm_torque_b)
    }

    /// A new car in the bay whose socket is at `base_from_socket` in the frame of a
    /// station calibrated with the charger mounted and hanging at `calibrated_at` (the
    /// pre-insertion pose): where the robot puts the plug is where the plug really hangs,
    /// so the socket in the kinematic frame is shifted by the static sag there — what
    /// [`World::new`] does by starting the arm higher. Without it a commanded pose leaves
    /// the plug about 1 mm low, which a real station's calibration would not.
    ///
    /// # Errors
    /// As [`World::park_socket`].
    pub fn park_socket_calibrated(
        &mut self,
        base_from_socket: Pose<Base, Socket>,
        calibrated_at: &Pose<Base, Charger>,
    ) -> Result<(), WorldError> {
        let at = calibrated_at.isometry();
        let sag_b = at * self.static_sag(at) * at.inverse();
        self.park_socket(Pose::from_isometry(sag_b * base_from_socket.isometry()))
    }

    /// A new car in the bay: the socket is now at `base_from_socket`. Refused while the
    /// plug touches anything or is within [`World::PARK_CLEARANCE_M`] of the new
    /// socket's mouth plane on the inside (a car cannot drive onto a plugged-in charger).
    ///
    /// # Errors
    /// [`WorldError::Config`] when the plug is not clear.
    pub fn park_socket(&mut self, base_from_socket: Pose<Base, Socket>) -> Result<(), WorldError> {
        if !self.contacts.is_empty() || self.last_pins_engaged > 0 {
            return Err(WorldError::Config("the plug is touching the socket"));
        }
        let plug_in_new = base_from_socket.isometry().inverse() * self.body_pose_b();
        if plug_in_new.translation.vector.z > -Self::PARK_CLEARANCE_M {
            return Err(WorldError::Config(
                "the plug is not clear of where the new socket would be",
            ));
        }
        self.inlet = InletState::at_rest(&base_from_socket);
        self.base_from_socket = base_from_socket;
        self.bristles.iter_mut().for_each(|b| *b = Vector3::zeros());
        self.grip_bristles = [0.0; 7];
        Ok(())
    }

    /// How far in front of a new socket's mouth the plug face must be to park a car (m).
    /// Less than the supervisor's own margin (`supervisor::run::RECOVERY_CLEARANCE_M`,
    /// 5 mm), which it judges on its estimate of the last socket and the robot's TCP: the
    /// new car's true mouth and the charger's true pose differ from those by the camera's
    /// error and the arm's give. With the two margins equal, a charger a failed plug-in
    /// left 5.3 mm in front by the supervisor's reckoning was 5.0 mm in front of the next
    /// car's mouth, and that car was refused (`tests/station/charging.rs`, the logging
    /// test). 2 mm still refuses a charger at or inside the mouth.
    pub const PARK_CLEARANCE_M: f64 = 0.002;

    /// Scales every friction coefficient from now on (fault injection: a jammed socket).
    pub fn set_friction_scale(&mut self, scale: f64) {
        if scale.is_finite() && scale >= 0.0 {
            self.cfg.friction_scale = scale;
        }
    }

    /// Whether the latch's detent acts (fault injection: a broken latch).
    pub fn set_latch_present(&mut self, present: bool) {
        self.cfg.latch_present = present;
    }
}

/// Which contacts are made, from each pin's engaged length in its sleeve (m): a contact is
/// made once its pin is past the sleeve's chamfer.
fn pins_made(pins: &[Pin], engaged_m: &[f64; 7]) -> PinsMade {
    let made = |name: PinName| {
        pins.iter()
            .zip(engaged_m)
            .any(|(pin, &e)| pin.name == name && e > 0.0)
    };
    PinsMade {
        pp: made(PinName::Pp),
        cp: made(PinName::Cp),
        pe: made(PinName::Pe),
        power: [PinName::N, PinName::L1, PinName::L2, PinName::L3]
            .into_iter()
            .all(made),
    }
}

#[cfg(test)]
mod tests {
    use super::solve_spd;
    use nalgebra::SMatrix;

    #[test]
    fn the_cholesky_solve_agrees_with_nalgebra_and_refuses_what_is_not_positive_definite() {
        // A = Bᵀ·B + I for a fixed, full B: positive definite, and far from diagonal.
        let b = SMatrix::<f64, 12, 12>::from_fn(|i, j| {
            let x = (i * 12 + j) as f64;
            (x * 0.37).sin() * 3.0 + if i == j { 1.0 } else { 0.0 }
        });
        let a = b.transpose() * b + SMatrix::<f64, 12, 12>::identity();
        let rhs = nalgebra::SVector::<f64, 12>::from_fn(|i, _| (i as f64 * 1.3).cos() * 10.0);
        let expected = a.cholesky().expect("positive definite").solve(&rhs);
        let mut a_rows = [[0.0; 12]; 12];
        for (i, row) in a_rows.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                *x = a[(i, j)];
            }
        }
        let mut x: [f64; 12] = rhs.into();
        assert!(solve_spd(&mut a_rows, &mut x));
        for (got, want) in x.iter().zip(expected.iter()) {
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{got} != {want}"
            );
        }
        // Indefinite, and NaN.
        let mut indefinite = [[1.0, 2.0], [2.0, 1.0]];
        assert!(!solve_spd(&mut indefinite, &mut [1.0, 1.0]));
        let mut nan = [[f64::NAN, 0.0], [0.0, 1.0]];
        assert!(!solve_spd(&mut nan, &mut [1.0, 1.0]));
    }
}
