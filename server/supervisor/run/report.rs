//! A completed session's result: the measures of its plug-in and plug-out, in the shape
//! `sim run --json` prints, so a station's record and a simulated charge compare field
//! by field.

use serde_json::json;

use super::super::plug::PhaseSummary;
use super::charging::ChargeReport;
use crate::frames::{Charger, Pose, Socket, angles_rad};

/// The measures of a completed session, the `sim run --json` shape, with what the
/// charge did (`charging`: `null` when a stop during plug-in ended it first). The final angle
/// errors are the simulator's truth on a simulated station, `null` on a real one (the
/// station measures the charger against the camera's estimate, not against the socket).
pub(super) fn result_json(
    plug_in: &PhaseSummary,
    plug_in_attempts: u32,
    socket_from_tcp: Option<&Pose<Socket, Charger>>,
    plug_out: &PhaseSummary,
    charging: Option<&ChargeReport>,
) -> serde_json::Value {
    let angle_error = socket_from_tcp.map(|p| {
        let (x, y, _) = angles_rad(p);
        json!({"x": x.to_degrees(), "y": y.to_degrees()})
    });
    json!({
        "success": true,
        "plug_in": {
            "success": true,
            "duration_s": plug_in.duration_s,
            "final_angle_error_deg": angle_error,
            "fz_plateau_n": plug_in.fz_plateau_n,
            "peak_force_n": plug_in.peak_force_n,
            "depth_mm": plug_in.depth_m * 1e3,
            "cycles": plug_in.cycles,
            "attempts": plug_in_attempts,
        },
        "plug_out": {
            "success": true,
            "duration_s": plug_out.duration_s,
            "fz_plateau_n": plug_out.fz_plateau_n,
            "peak_force_n": plug_out.peak_force_n,
            "cycles": plug_out.cycles,
        },
        "charging": charging.map(ChargeReport::json),
        "failure": null,
    })
}
