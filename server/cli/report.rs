//! The SVG report of `teslacharge sim batch --report FILE.svg`: for each mode, the
//! trials over the (angle, offset) plane, green where they succeeded and red where they
//! failed; then the F_z traces of a few trials of the first mode.

use std::path::Path;

use plotters::prelude::*;

use teslacharge::bay::Scenario;
use teslacharge::control::Mode;
use teslacharge::evaluation::batch::DrawnModel;
use teslacharge::evaluation::batch::Envelope;
use teslacharge::evaluation::run::TracePhase;
use teslacharge::evaluation::{RunConfig, RunResult, run};

/// One mode's trials, for the report.
#[derive(Debug)]
pub struct ModeRuns<'a> {
    /// The mode.
    pub mode: Mode,
    /// How the trials were run (to rerun a few with their traces).
    pub config: &'a RunConfig,
    /// The trials.
    pub scenarios: &'a [Scenario],
    /// Their results, in the same order.
    pub results: &'a [RunResult],
    /// Each trial's physical model, when the batch spread them (same order).
    pub models: Option<&'a [DrawnModel]>,
}

/// How many trials get their F_z trace drawn.
const TRACES: usize = 4;

/// Writes the report to `path`.
///
/// # Errors
/// A message when the file cannot be written or a trace cannot be rerun.
pub fn write_svg(path: &Path, envelope: &Envelope, runs: &[ModeRuns<'_>]) -> Result<(), String> {
    let panel = 420_u32;
    let width = panel * u32::try_from(runs.len() + 1).map_err(|e| e.to_string())?;
    let root = SVGBackend::new(path, (width, panel)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let panels = root.split_evenly((1, runs.len() + 1));
    let max_angle = envelope
        .tilt_deg
        .map_or(envelope.max_angle_deg * 2f64.sqrt(), |t| t * 1.1)
        .max(1.0);
    let max_offset = (envelope.max_offset_mm * 2f64.sqrt()).max(1.0);
    for (area, r) in panels.iter().zip(runs) {
        let ok = r.results.iter().filter(|x| x.success).count();
        let title = format!(
            "{}: {ok}/{} succeeded",
            format!("{:?}", r.mode).to_lowercase(),
            r.results.len()
        );
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..max_angle, 0.0..max_offset)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("tilt error √(θx²+θy²) (deg)")
            .y_desc("offset error (mm)")
            .draw()
            .map_err(|e| e.to_string())?;
        let point = |s: &Scenario| {
            (
                s.angle_x_deg.hypot(s.angle_y_deg),
                s.offset_mm[0].hypot(s.offset_mm[1]),
            )
        };
        let pairs = r.scenarios.iter().zip(r.results);
        chart
            .draw_series(
                pairs
                    .clone()
                    .filter(|(_, res)| res.success)
                    .map(|(s, _)| Circle::new(point(s), 3, GREEN.filled())),
            )
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(
                pairs
                    .filter(|(_, res)| !res.success)
                    .map(|(s, _)| Cross::new(point(s), 4, RED.stroke_width(2))),
            )
            .map_err(|e| e.to_string())?;
    }
    if let (Some(first), Some(area)) = (runs.first(), panels.last()) {
        draw_traces(area, first)?;
    }
    root.present().map_err(|e| e.to_string())
}

fn draw_traces<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    runs: &ModeRuns<'_>,
) -> Result<(), String> {
    let mut traces = Vec::new();
    for (i, s) in runs.scenarios.iter().enumerate().take(TRACES) {
        let mut trace = Vec::new();
        // The trial as it ran: on its own model when the batch spread them.
        let mut config = runs.config.clone();
        if let Some(drawn) = runs.models.and_then(|m| m.get(i)) {
            drawn.model.apply(&mut config.world);
        }
        run(s, &config, Some(&mut trace)).map_err(|e| e.to_string())?;
        traces.push(trace);
    }
    let t_max = traces
        .iter()
        .filter_map(|t| t.last().map(|r| r.t_s))
        .fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("F_z, first {TRACES} trials ({:?})", runs.mode).to_lowercase(),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..t_max, -130.0..130.0)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("t (s)")
        .y_desc("F_z (N)")
        .draw()
        .map_err(|e| e.to_string())?;
    let f_ref = runs.config.controller.params.f_ref_n.get();
    for level in [-f_ref, f_ref] {
        chart
            .draw_series(LineSeries::new(
                [(0.0, level), (t_max, level)],
                BLACK.mix(0.3),
            ))
            .map_err(|e| e.to_string())?;
    }
    for (i, trace) in traces.iter().enumerate() {
        let colour = Palette99::pick(i);
        let points = trace
            .iter()
            .filter(|r| r.phase != TracePhase::Dwell || i == 0)
            .map(|r| (r.t_s, r.wrench_c[2]));
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(1)))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}
