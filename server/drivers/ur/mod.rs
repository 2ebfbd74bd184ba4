//! The Universal Robots UR10 driver: four channels to one controller.
//!
//! * [`rtde`] — Real-Time Data Exchange (TCP 30004): robot state in at the controller's
//!   rate, the motion command out through input registers. An actor behind a cloneable
//!   [`rtde::RtdeHandle`]; the hot path of the control loop.
//! * [`script`] — the control script: the URScript program that reads those registers
//!   every cycle and calls `speedl`/`stopl`, guarded by `rtde_set_watchdog` and a stale
//!   sequence count. Rendered from the same [`rtde::RegisterLayout`] the RTDE driver
//!   writes, so the two cannot disagree about register numbers.
//! * [`primary`] — uploading that script over the secondary interface (30002) and
//!   reading the controller's answer (started, or refused with its text); pure codec,
//!   thin I/O. [`primary::wait_until_running`] then confirms over RTDE that it loops.
//! * [`dashboard`] — the dashboard server (29999): power on, brake release, modes,
//!   protective-stop recovery. A plain async client (one owner, strictly request/reply).
//! * [`link`] — the TCP link errors the last two share, kept apart from refusals.
//!
//! [`Ur`] bundles the addresses and configurations so the supervisor has one thing to
//! hold; it adds no behaviour. The twist conversion the supervisor needs on every cycle
//! is [`twist_charger_to_base`]: the control law works in the charger frame, `speedl`
//! takes the base frame.
//!
//! Bring-up, as the supervisor does it (and `tests/station/ur_script.rs` exercises): dashboard
//! `power on`, wait for IDLE, `brake release`, wait for RUNNING; RTDE connect; upload the
//! script; wait until it runs; then command speeds. After a protective stop: wait 5 s,
//! `unlock protective stop`, upload again (a protective stop ends the program).
//!
//! Sources: `docs/protocols/ur10.md` (which names UR's public documents);
//! `UniversalRobots/Universal_Robots_Client_Library` (`src/rtde/`, `src/primary/`,
//! `src/ur/dashboard_client_implementation_g5.cpp`); UR's Script Manual.
//! Each module names what it relies on.

use std::net::{IpAddr, SocketAddr};
use std::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

use crate::frames::{Base, Charger, Pose, Twist};

pub mod dashboard;
pub mod primary;
pub mod rtde;
pub mod script;

use dashboard::{DASHBOARD_PORT, DashboardClient, DashboardConfig, DashboardError};
use primary::{NotRunning, SECONDARY_PORT, UploadConfig, UploadError, Uploaded};
use rtde::{RobotState, RtdeConfig, RtdeError, RtdeHandle};
use script::{ScriptConfig, ScriptConfigError};

/// The RTDE port.
pub const RTDE_PORT: u16 = 30004;

/// The same TCP twist, from the charger frame into the base frame (what `speedl`
/// takes): both the linear and the angular part are rotated by the TCP's orientation;
/// the position does not enter (the twist is the velocity of the TCP point itself).
#[must_use]
pub fn twist_charger_to_base(
    twist_c: &Twist<Charger>,
    tcp_pose_base: &Pose<Base, Charger>,
) -> Twist<Base> {
    tcp_pose_base.rotate_twist(twist_c)
}

/// The TCP pose of an RTDE `actual_TCP_pose` (x, y, z in m, rotation vector in rad, base
/// frame); `None` if a component is not finite.
#[must_use]
pub fn tcp_pose_from_rtde(pose: &[f64; 6]) -> Option<Pose<Base, Charger>> {
    if !pose.iter().all(|v| v.is_finite()) {
        return None;
    }
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(pose[3], pose[4], pose[5]));
    Some(Pose::from_isometry(Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        rotation,
    )))
}

/// Where the controller's interfaces are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UrEndpoints {
    /// RTDE (30004).
    pub rtde: SocketAddr,
    /// The interface programs are sent to (secondary, 30002).
    pub secondary: SocketAddr,
    /// The dashboard server (29999).
    pub dashboard: SocketAddr,
}

impl UrEndpoints {
    /// The standard ports on `host`.
    #[must_use]
    pub const fn standard(host: IpAddr) -> Self {
        Self {
            rtde: SocketAddr::new(host, RTDE_PORT),
            secondary: SocketAddr::new(host, SECONDARY_PORT),
            dashboard: SocketAddr::new(host, DASHBOARD_PORT),
        }
    }
}

/// The RTDE layout and the script's do not match.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error(
    "the RTDE driver writes registers from {rtde_base}, the control script reads from \
     {script_base}"
)]
pub struct LayoutMismatch {
    /// The RTDE driver's base register.
    pub rtde_base: u8,
    /// The script's.
    pub script_base: u8,
}

/// Everything [`Ur`] needs.
#[derive(Debug, Clone)]
pub struct UrConfig {
    /// Addresses.
    pub endpoints: UrEndpoints,
    /// The RTDE driver.
    pub rtde: RtdeConfig,
    /// The control script.
    pub script: ScriptConfig,
    /// Uploading it.
    pub upload: UploadConfig,
    /// The dashboard client.
    pub dashboard: DashboardConfig,
}

impl UrConfig {
    /// Defaults for a controller at `control_rate_hz` (125 CB3, 500 e-Series) on
    /// `endpoints`, with one register layout for RTDE and the script.
    ///
    /// # Errors
    /// [`ScriptConfigError`] for a rate outside 1..∞ Hz.
    pub fn new(endpoints: UrEndpoints, control_rate_hz: f64) -> Result<Self, ScriptConfigError> {
        let rtde = RtdeConfig::default();
        let script = ScriptConfig::for_rate(rtde.registers, control_rate_hz)?;
        Ok(Self {
            endpoints,
            rtde,
            script,
            upload: UploadConfig::default(),
            dashboard: DashboardConfig::default(),
        })
    }
}

/// Uploading and confirming the script failed.
#[derive(Debug, Clone, Error)]
pub enum ScriptStartError {
    /// The upload.
    #[error(transparent)]
    Upload(#[from] UploadError),
    /// Started, but not seen looping over RTDE.
    #[error(transparent)]
    NotRunning(#[from] NotRunning),
}

/// The UR10's channels in one place (module docs).
#[derive(Debug, Clone)]
pub struct Ur {
    config: UrConfig,
}

impl Ur {
    /// A facade over `config`.
    ///
    /// # Errors
    /// [`LayoutMismatch`] when the RTDE driver and the script would use different
    /// registers.
    pub fn new(config: UrConfig) -> Result<Self, LayoutMismatch> {
        let (rtde_base, script_base) =
            (config.rtde.registers.base(), config.script.layout().base());
        if rtde_base != script_base {
            return Err(LayoutMismatch {
                rtde_base,
                script_base,
            });
        }
        Ok(Self { config })
    }

    /// The configuration.
    #[must_use]
    pub const fn config(&self) -> &UrConfig {
        &self.config
    }

    /// The control script's text.
    #[must_use]
    pub fn control_script(&self) -> String {
        self.config.script.render()
    }

    /// Connects the RTDE driver.
    ///
    /// # Errors
    /// [`RtdeError`].
    pub async fn connect_rtde(&self) -> Result<RtdeHandle, RtdeError> {
        rtde::connect(self.config.endpoints.rtde, &self.config.rtde).await
    }

    /// Connects a dashboard client.
    ///
    /// # Errors
    /// [`DashboardError`].
    pub async fn dashboard(&self) -> Result<DashboardClient, DashboardError> {
        DashboardClient::connect(
            self.config.endpoints.dashboard,
            self.config.dashboard.clone(),
        )
        .await
    }

    /// Uploads the control script (again).
    ///
    /// # Errors
    /// [`UploadError`].
    pub async fn upload_control_script(&self) -> Result<Uploaded, UploadError> {
        primary::upload(
            self.config.endpoints.secondary,
            &self.control_script(),
            &self.config.upload,
        )
        .await
    }

    /// Uploads the control script and waits (within `bound`) until RTDE shows it loop.
    ///
    /// # Errors
    /// [`ScriptStartError`].
    pub async fn start_control_script(
        &self,
        rtde: &RtdeHandle,
        bound: Duration,
    ) -> Result<(Uploaded, RobotState), ScriptStartError> {
        let uploaded = self.upload_control_script().await?;
        let mut state = rtde.state();
        let running = primary::wait_until_running(&mut state, bound).await?;
        Ok((uploaded, running))
    }

    /// Uploads the control script again if the robot shows it not running — after a
    /// protective stop (which ends the program), a dashboard `stop`, or another program
    /// replacing it — and waits until it loops. Returns whether it uploaded. The
    /// supervisor calls this before every motion phase.
    ///
    /// # Errors
    /// [`ScriptStartError`].
    pub async fn ensure_control_script(
        &self,
        rtde: &RtdeHandle,
        bound: Duration,
    ) -> Result<bool, ScriptStartError> {
        if primary::shows_script_running(&rtde.latest()) {
            return Ok(false);
        }
        self.start_control_script(rtde, bound).await?;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        (a - b).norm() < 1e-12
    }

    #[test]
    fn a_charger_twist_is_rotated_into_the_base_frame_both_parts() {
        // The charger rotated +90° about x_b, somewhere in front of the robot: z_c = −y_b,
        // y_c = z_b.
        let pose: Pose<Base, Charger> = Pose::from_position_rpy(
            Vector3::new(0.7, 0.2, 0.6),
            Vector3::new(FRAC_PI_2, 0.0, 0.0),
        );
        let twist_c =
            Twist::<Charger>::new(Vector3::new(0.0, 0.0, 0.01), Vector3::new(0.0, 0.2, 0.0));
        let b = twist_charger_to_base(&twist_c, &pose);
        assert!(
            close(&b.linear_m_s, &Vector3::new(0.0, -0.01, 0.0)),
            "{b:?}"
        );
        assert!(
            close(&b.angular_rad_s, &Vector3::new(0.0, 0.0, 0.2)),
            "{b:?}"
        );
        // The position does not enter.
        let moved: Pose<Base, Charger> =
            Pose::from_position_rpy(Vector3::zeros(), Vector3::new(FRAC_PI_2, 0.0, 0.0));
        assert_eq!(twist_charger_to_base(&twist_c, &moved), b);
    }

    #[test]
    fn rtde_poses_read_as_position_and_rotation_vector() {
        let pose = tcp_pose_from_rtde(&[0.7, 0.1, 0.6, 0.0, FRAC_PI_2, 0.0]).unwrap();
        // A quarter turn about y_b: z_c points along x_b.
        let z_c = pose.transform_vector(&Vector3::z());
        assert!(close(&z_c, &Vector3::x()), "{z_c:?}");
        assert!(close(
            &pose.isometry().translation.vector,
            &Vector3::new(0.7, 0.1, 0.6)
        ));
        assert!(tcp_pose_from_rtde(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]).is_none());
    }

    #[test]
    fn the_facade_refuses_layouts_that_disagree() {
        let endpoints = UrEndpoints::standard(IpAddr::from([127, 0, 0, 1]));
        assert_eq!(endpoints.secondary.port(), 30002);
        let mut config = UrConfig::new(endpoints, 500.0).unwrap();
        assert!(Ur::new(config.clone()).is_ok());
        config.rtde.registers = rtde::RegisterLayout::new(30).unwrap();
        assert_eq!(
            Ur::new(config).unwrap_err(),
            LayoutMismatch {
                rtde_base: 30,
                script_base: 24
            }
        );
    }
}
