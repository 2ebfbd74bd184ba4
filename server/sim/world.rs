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
//! * **FT-150** ([`super::ft`]): the wrench the charger puts on the sensor — the spring's
//!   reaction, so gravity, contact and the charger's own inertia all show — sampled at
//!   100 Hz with bias, drift, noise, quantisation and saturation.
//! * **Protective stop**: like the UR controller, which estimates the external force from
//!   the joint torques, the arm stops when the force through the compliance exceeds a limit.
//!
//! # Integration
//!
//! Semi-implicit (symplectic) Euler at [`WorldConfig::physics_dt_s`], several steps per
//! control cycle. With contact stiffness `k = 5·10⁵ N/m` per point, a few points in
//! contact and a 1.2 kg body, the fastest mode is ω ≈ 2·10³ rad/s; ω·dt ≈ 0.4 at the
//! default 0.2 ms, inside symplectic Euler's stability bound of 2 with margin. The test
//! `halving_the_physics_step_changes_little` (`tests/sim_run.rs`) shows the results are
//! converged in `dt`: halving it moves durations by under 1 %, forces by under 2 N.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;

use super::ft::{FtConfig, FtSample, FtSensor};
use super::robot::{RobotError, Ur10, UrModel};
use super::socket::{Contact, ContactFeature, ContactModel, Type2Geometry};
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
    /// Extra friction factor on every contact, for the "socket jam" fault (1 = normal).
    pub friction_scale: f64,
    /// False: the latch detent is missing (the "latch failure" fault).
    pub latch_present: bool,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            robot: UrModel::Cb3Ur10,
            geometry: Type2Geometry::default(),
            body: PlugBody::default(),
            arm: ArmCompliance::default(),
            contact: ContactParams::default(),
            ft: FtConfig::default(),
            // The FT-150 is 37.5 mm thick; the plug face is 160 mm in front of it.
            flange_from_sensor: Pose::from_isometry(Isometry3::translation(0.0, 0.0, 0.0375)),
            sensor_from_charger: Pose::from_isometry(Isometry3::translation(0.0, 0.0, 0.16)),
            gravity_b_m_s2: Vector3::new(0.0, 0.0, -9.81),
            // UR's default force limit in the safety configuration.
            protective_stop_force_n: 150.0,
            physics_dt_s: 2.0e-4,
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

/// A snapshot of what is physically true, for evaluation and telemetry (the controller
/// never sees it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Simulated time (s).
    pub t_s: f64,
    /// The plug's pose in the true socket frame.
    pub socket_from_plug: Pose<Socket, Charger>,
    /// The kinematic TCP's pose in the true socket frame.
    pub socket_from_tcp: Pose<Socket, Charger>,
    /// The force through the arm compliance (N, base frame).
    pub arm_force_b_n: Vector3<f64>,
    /// Number of contacts this step.
    pub contacts: usize,
    /// Pins engaged in their sleeves.
    pub pins_engaged: usize,
}

/// The world: robot, charger, socket and sensor.
#[derive(Debug)]
pub struct World {
    cfg: WorldConfig,
    contact_model: ContactModel,
    robot: Ur10,
    ft: FtSensor,
    base_from_socket: Pose<Base, Socket>,
    body: BodyState,
    /// Tangential bristle deflection per contact feature (m, base frame).
    bristles: Vec<Vector3<f64>>,
    /// Axial bristle deflection of each sleeve on its pin (m).
    grip_bristles: [f64; 7],
    contacts: Vec<Contact>,
    latest_ft: Option<FtSample>,
    t_s: f64,
    last_arm_force_b: Vector3<f64>,
    last_arm_torque_b: Vector3<f64>,
    last_pins_engaged: usize,
    inertia_inv_c: Matrix3<f64>,
    /// The robot moves once per controller cycle (as its servo loop does); the physics
    /// steps in between see its TCP interpolated over the cycle: from `tcp_from` to
    /// `tcp_to` at the constant `tcp_twist`.
    robot_cycle: RobotCycle,
    /// Contact features whose bristle is deflected (the others are at rest).
    active_bristles: Vec<usize>,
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
        if !(cfg.physics_dt_s > 0.0 && cfg.physics_dt_s <= 1e-3) {
            return Err(WorldError::Config("physics_dt_s must be in (0, 1 ms]"));
        }
        if !(cfg.body.mass_kg > 0.0 && cfg.body.inertia_c_kg_m2.min() > 0.0) {
            return Err(WorldError::Config(
                "the charger's mass and inertia must be positive",
            ));
        }
        let tcp = cfg.flange_from_sensor.then(&cfg.sensor_from_charger);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ft_seed = rand_chacha::rand_core::Rng::next_u64(&mut rng);
        let mut world = Self {
            contact_model: ContactModel::new(cfg.geometry.clone()),
            robot: Ur10::at_pose(cfg.robot, tcp, start_tcp, cfg.robot.home_q())?,
            ft: FtSensor::new(cfg.ft, ft_seed),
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
            inertia_inv_c: Matrix3::from_diagonal(&cfg.body.inertia_c_kg_m2.map(|i| 1.0 / i)),
            robot_cycle: RobotCycle {
                steps: 1,
                index: 0,
                tcp: Isometry3::identity(),
                step_translation: Vector3::zeros(),
                step_rotation: UnitQuaternion::identity(),
                tcp_twist: Twist::zero(),
            },
            active_bristles: Vec::with_capacity(ContactFeature::COUNT),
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
        self.body.rotation = tcp.rotation;
        self.body.com_b = tcp
            .transform_point(&Point3::from(self.cfg.body.com_c_m))
            .coords;
        self.body.velocity_b = Vector3::zeros();
        self.body.omega_b = Vector3::zeros();
        let m_g = self.cfg.body.mass_kg * self.cfg.gravity_b_m_s2;
        // The spring at the sensor point carries the weight: the body drops by m·g/k…
        self.body.com_b += m_g / self.cfg.arm.linear_n_m;
        // …and the weight's moment about the sensor point tilts it by τ/k_r about there.
        let sensor_b = (self.body_pose_b() * self.cfg.sensor_from_charger.inverse().isometry())
            .translation
            .vector;
        let arm_b = self.body.com_b - sensor_b;
        let tilt =
            UnitQuaternion::from_scaled_axis(arm_b.cross(&m_g) / self.cfg.arm.angular_nm_rad);
        self.body.rotation = tilt * self.body.rotation;
        self.body.com_b = sensor_b + tilt * arm_b;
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
    pub fn charger_from_sensor(&self) -> Pose<Charger, Sensor> {
        self.cfg.sensor_from_charger.inverse()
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
        let sensor_b = pose_b * self.cfg.sensor_from_charger.inverse().isometry();
        let (arm_force, arm_torque) = self.arm_wrench(&tcp, &tcp_twist, &sensor_b);
        let com = self.body.com_b;
        let mut force = arm_force + self.cfg.body.mass_kg * self.cfg.gravity_b_m_s2;
        let mut torque = arm_torque + (sensor_b.translation.vector - com).cross(&arm_force);
        let (contact_force, contact_torque) = self.contact_wrench(&pose_b, dt_s);
        force += contact_force;
        torque += contact_torque;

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
        b.com_b += b.velocity_b * dt_s;
        // q̇ = ½ ω ⊗ q, renormalised: exact to second order in ω·dt (≈ 10⁻⁴ here).
        let w = b.omega_b * (0.5 * dt_s);
        let q = b.rotation.into_inner();
        let dq = nalgebra::Quaternion::new(0.0, w.x, w.y, w.z) * q;
        b.rotation = UnitQuaternion::new_normalize(q + dq);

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

    /// Pose of the charger body (its frame `c`) in the base frame.
    fn body_pose_b(&self) -> Isometry3<f64> {
        let r = self.body.rotation;
        let origin = self.body.com_b - r * self.cfg.body.com_c_m;
        Isometry3::from_parts(Translation3::from(origin), r)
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
        let target = tcp * self.cfg.sensor_from_charger.inverse().isometry();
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
        let socket_b = *self.base_from_socket.isometry();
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
            let v = self.body.velocity_b + self.body.omega_b.cross(&(at_b - com));
            // The penetration grows when the point moves against the normal.
            let penetration_rate = -v.dot(&n_b);
            let (k, c_n, mu) = match c.feature {
                ContactFeature::PinTip(_) | ContactFeature::SleeveMouth(_) => {
                    (p.sleeve_stiffness_n_m, p.sleeve_damping_n_s_m, p.mu_pin)
                }
                ContactFeature::Rim(_) | ContactFeature::Edge(_) => {
                    (p.stiffness_n_m, p.damping_n_s_m, p.mu_shell)
                }
            };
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
        // A feature out of contact has its bristle at rest again.
        for &idx in &self.active_bristles {
            if !touched[idx] {
                self.bristles[idx] = Vector3::zeros();
            }
        }
        self.active_bristles.clear();
        self.active_bristles
            .extend(contacts.iter().map(|c| c.feature.index()));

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
            let cap = scale * pin.grip_n * (e / g.grip_ramp_m).min(1.0);
            let mouth_c = Point3::new(pin.xy_m[0], pin.xy_m[1], 0.0);
            let at_b = pose_b.transform_point(&mouth_c).coords;
            let v = self.body.velocity_b + self.body.omega_b.cross(&(at_b - com));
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
        let socket_b_inv = self.base_from_socket.isometry().inverse();
        Truth {
            t_s: self.t_s,
            socket_from_plug: Pose::from_isometry(socket_b_inv * self.body_pose_b()),
            socket_from_tcp: Pose::from_isometry(socket_b_inv * self.robot.tcp_pose().isometry()),
            arm_force_b_n: self.last_arm_force_b,
            contacts: self.contacts.len(),
            pins_engaged: self.last_pins_engaged,
        }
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
        self.base_from_socket = base_from_socket;
        self.bristles.iter_mut().for_each(|b| *b = Vector3::zeros());
        self.grip_bristles = [0.0; 7];
        Ok(())
    }

    /// How far in front of a new socket's mouth the plug face must be to park a car (m).
    pub const PARK_CLEARANCE_M: f64 = 0.005;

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
