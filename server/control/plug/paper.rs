//! The paper's rotation (module docs of [`super`], "Rotation"): one second-order
//! admittance per tilt axis, driven by the lateral force and turning the charger about
//! the pivot behind its face. `PlugController::step` uses it in [`super::Mode::Paper`]
//! and [`super::Mode::Literal`].

use nalgebra::Vector3;

use super::PlugController;

impl PlugController {
    /// One step of `M θ̈ + D θ̇ + K θ = σ·F` on each axis, from the signed inputs
    /// `σ_x F_y`, `σ_y F_x` (N). Returns θx, θy (rad, from the phase start) and ω.
    pub(super) fn rotate_about_pivot(
        &mut self,
        input_rot_x_n: f64,
        input_rot_y_n: f64,
        dt_s: f64,
    ) -> (f64, f64, Vector3<f64>) {
        let (theta_x, omega_x) = self.rot_x.step(input_rot_x_n, dt_s);
        let (theta_y, omega_y) = self.rot_y.step(input_rot_y_n, dt_s);
        (theta_x, theta_y, Vector3::new(omega_x, omega_y, 0.0))
    }

    /// After the limits cut the angular command: the models move as the robot will,
    /// ramping from the last command to this one over the step, instead of running
    /// ahead (anti-windup). `before`: θx, θy at the start of the step. Returns the
    /// angles now (rad).
    pub(super) fn follow_limited_about_pivot(
        &mut self,
        before: [f64; 2],
        omega_c: Vector3<f64>,
        dt_s: f64,
    ) -> (f64, f64) {
        let w0 = self.last_omega_rad_s;
        let theta_x = before[0] + 0.5 * (w0.x + omega_c.x) * dt_s;
        let theta_y = before[1] + 0.5 * (w0.y + omega_c.y) * dt_s;
        self.rot_x.set_state(theta_x, omega_c.x);
        self.rot_y.set_state(theta_y, omega_c.y);
        (theta_x, theta_y)
    }
}
