//! `teslacharge sim …`: the simulator from the command line.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use teslacharge::bay::Scenario;
use teslacharge::control::{DEFAULT_PIVOT_M, Mode, NonNegative};
use teslacharge::evaluation::batch::{
    BatchSummary, Envelope, ModelDraw, Spread, Throughput, TrialModels, draw_model, draw_scenarios,
    summarize,
};
use teslacharge::evaluation::identify::Refinement;
use teslacharge::evaluation::{FT_FRAME_TIME_S, PhaseReport, RunConfig, RunResult, TraceRow, run};
use teslacharge::sim::model::SocketModel;
use teslacharge::sim::robot::UrModel;
use teslacharge::sim::world::{Integrator, PhysicsStep, steps_fit};

/// `teslacharge sim` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// One simulated charge: plug-in, a charging dwell, plug-out, with the control core
    /// in the loop.
    Run(RunArgs),
    /// Many simulated charges with errors drawn in an envelope, on all cores.
    Batch(BatchArgs),
    /// The simulated station alone, paced to the wall clock, on the devices' own
    /// protocols (RTDE, primary/secondary, dashboard, the FT-150 serial line and URCap
    /// streams), for the real drivers to connect to.
    Serve(super::serve::ServeArgs),
    /// Print the simulator's model file: every uncertain physical parameter with its
    /// value, unit, plausible range and source (the default, identified model, or
    /// --model's).
    Model(ModelCommandArgs),
    /// Search the models' plausible ranges for those that reproduce the paper's robot
    /// run (the paper's controller from 4° on both axes and from aligned: seated, below
    /// 2°, both F_z plateaus within ±10 % of 75.6 N, plugged out) and Table I, on all
    /// cores, refining around the best.
    Identify(IdentifyArgs),
}

/// `sim identify` arguments.
#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    /// Models to try, on a Latin hypercube over every parameter's range.
    #[arg(long, default_value_t = 64)]
    pub samples: usize,
    /// Seed of the design.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the chosen model here (the feasible one nearest the ranges' middle; none
    /// feasible: the closest one, and the exit code says so).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Print the report as JSON (every model tried, with its runs).
    #[arg(long)]
    pub json: bool,
    /// Rounds of local refinement around the design's best models (0: none).
    #[arg(long, default_value_t = Refinement::default().rounds)]
    pub refine_rounds: usize,
    /// How many of the design's best models the refinement starts from.
    #[arg(long, default_value_t = Refinement::default().starts)]
    pub refine_starts: usize,
    #[command(flatten)]
    pub pivot: PivotArg,
    #[command(flatten)]
    pub physics: PhysicsArg,
}

/// Where the paper's rotations are centred.
#[derive(Debug, clap::Args)]
pub struct PivotArg {
    /// Paper and literal modes: how far behind the plug face the rotations are centred
    /// (mm). 0 is the face — where a UR user puts the TCP of a tool that plugs in; 160 the
    /// FT sensor's origin. The paper's commands are "relative to the coordinate system
    /// of the end effector" and it does not say where that was.
    #[arg(long, value_name = "MM", default_value_t = DEFAULT_PIVOT_M * 1e3)]
    pub pivot_mm: f64,
}

impl PivotArg {
    /// The pivot, validated: 0 to 300 mm (the flange is 198 mm behind the face).
    pub fn pivot(&self) -> Result<NonNegative, String> {
        if !(self.pivot_mm.is_finite() && (0.0..=300.0).contains(&self.pivot_mm)) {
            return Err(format!(
                "--pivot-mm must be in [0, 300], got {}",
                self.pivot_mm
            ));
        }
        NonNegative::new("--pivot-mm", self.pivot_mm * 1e-3).map_err(|e| e.to_string())
    }
}

/// The physical model a simulation runs on.
#[derive(Debug, clap::Args)]
pub struct ModelArg {
    /// A model file (`teslacharge sim model` prints one to start from): the socket's,
    /// sleeves', arm's and the car's uncertain parameters. Without it, the identified
    /// model (`server/sim/identified.toml`).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
}

impl ModelArg {
    /// The model: the file's, or the nominal one.
    pub fn load(&self) -> Result<SocketModel, String> {
        let Some(path) = &self.model else {
            return Ok(SocketModel::default());
        };
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        SocketModel::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))
    }
}

/// `sim model` arguments.
#[derive(Debug, clap::Args)]
pub struct ModelCommandArgs {
    #[command(flatten)]
    pub model: ModelArg,
    /// The parameters as the documentation's Markdown table instead.
    #[arg(long)]
    pub markdown: bool,
}

/// `sim batch` arguments.
#[derive(Debug, clap::Args)]
pub struct BatchArgs {
    /// Number of trials.
    #[arg(long, default_value_t = 100)]
    pub trials: usize,
    /// θx and θy are each drawn uniformly in ±this (deg).
    #[arg(long, default_value_t = 10.0)]
    pub max_angle_deg: f64,
    /// Instead of --max-angle-deg: every trial is tilted by exactly this (deg), in a
    /// direction drawn uniformly.
    #[arg(long, conflicts_with = "max_angle_deg")]
    pub tilt_deg: Option<f64>,
    /// Yaw is drawn uniformly in ±this (deg).
    #[arg(long, default_value_t = 0.0)]
    pub max_yaw_deg: f64,
    /// The lateral offset's x and y are each drawn uniformly in ±this (mm).
    #[arg(long, default_value_t = 0.0)]
    pub max_offset_mm: f64,
    /// Controller law(s); several, comma-separated, run the same trials with each.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "paper")]
    pub mode: Vec<ModeArg>,
    /// Robot controller (sets the control rate).
    #[arg(long, value_enum, default_value = "cb3")]
    pub controller: ControllerArg,
    /// Seed of the scenarios (and of each trial's sensor noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Charging time between plug-in and plug-out (s).
    #[arg(long, default_value_t = 0.5)]
    pub dwell_s: f64,
    #[command(flatten)]
    pub ft_latency: FtLatencyArg,
    #[command(flatten)]
    pub physics: PhysicsArg,
    /// Print the summary as JSON (an object per mode, keyed by mode when several).
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: ModelArg,
    /// Run each trial on its own physical model, drawn uniformly in every parameter's
    /// plausible range (seeded; trial i's model is the same whatever the count). The JSON
    /// lists each failed trial's model and how its socket pushes and pulls straight.
    /// `plausible` (the default) keeps only sockets that Table I's people could have
    /// plugged and unplugged (pulled straight 49.8-90.1 N, pushed at most 103.7 N);
    /// `independent` keeps every draw.
    #[arg(
        long,
        value_enum,
        num_args = 0..=1,
        require_equals = false,
        default_missing_value = "plausible",
        conflicts_with = "model"
    )]
    pub model_spread: Option<ModelDrawArg>,
    /// Draw an SVG report: success over the (angle, offset) plane, and F_z traces.
    #[arg(long)]
    pub report: Option<PathBuf>,
    #[command(flatten)]
    pub pivot: PivotArg,
}

/// How `--model-spread` draws the trials' models.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModelDrawArg {
    /// Only sockets Table I's people could have plugged and unplugged.
    Plausible,
    /// Every parameter in its range, independently of the others.
    Independent,
}

impl ModelDrawArg {
    fn rule(self) -> ModelDraw {
        match self {
            Self::Plausible => ModelDraw::Plausible,
            Self::Independent => ModelDraw::Independent,
        }
    }
}

/// The controller law on the insertion axis.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ModeArg {
    /// The paper's laws, its z spring anchored at the measured depth (force tracking: the
    /// plateau its plots show).
    Paper,
    /// The paper's equations read literally (spring anchored at the phase start).
    Literal,
    /// Paper's z law plus a remote-centre compliance at the plug face (sideways, tilt, yaw).
    Improved,
}

/// The robot controller generation.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ControllerArg {
    /// CB3 (125 Hz).
    Cb3,
    /// e-Series (500 Hz).
    ESeries,
}

/// The scenario: how wrong the camera is, and the seed.
#[derive(Debug, clap::Args)]
pub struct ScenarioArgs {
    /// Initial θx of the charger relative to the true socket (deg).
    #[arg(long, default_value_t = 4.0, allow_negative_numbers = true)]
    pub angle_x_deg: f64,
    /// Initial θy (deg).
    #[arg(long, default_value_t = 4.0, allow_negative_numbers = true)]
    pub angle_y_deg: f64,
    /// Initial yaw about the socket axis (deg).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub yaw_deg: f64,
    /// Lateral error of the socket estimate, X,Y (mm).
    #[arg(long, default_value = "0,0", value_parser = parse_pair, allow_negative_numbers = true)]
    pub offset_mm: [f64; 2],
    /// Seed of the sensor's noise, bias and drift.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `sim run` arguments.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Controller law.
    #[arg(long, value_enum, default_value = "paper")]
    pub mode: ModeArg,
    /// Robot controller (sets the control rate).
    #[arg(long, value_enum, default_value = "cb3")]
    pub controller: ControllerArg,
    /// Charging time between plug-in and plug-out (s).
    #[arg(long, default_value_t = 0.5)]
    pub dwell_s: f64,
    #[command(flatten)]
    pub ft_latency: FtLatencyArg,
    #[command(flatten)]
    pub physics: PhysicsArg,
    /// Write the trace (one row per control cycle) to this CSV file.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: ModelArg,
    #[command(flatten)]
    pub pivot: PivotArg,
}

fn parse_pair(s: &str) -> Result<[f64; 2], String> {
    let mut it = s.split(',').map(str::trim);
    let (Some(a), Some(b), None) = (it.next(), it.next(), it.next()) else {
        return Err(format!(
            "expected X,Y (two numbers separated by a comma), got {s:?}"
        ));
    };
    let num = |v: &str| {
        v.parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{v:?} is not a finite number"))
    };
    Ok([num(a)?, num(b)?])
}

impl ScenarioArgs {
    /// The scenario, validated: angles within ±30°, offsets within ±20 mm (beyond that
    /// the plug does not even reach the socket's chamfer; the model is not meant for it).
    pub fn scenario(&self) -> Result<Scenario, String> {
        for (name, v, max) in [
            ("--angle-x-deg", self.angle_x_deg, 30.0),
            ("--angle-y-deg", self.angle_y_deg, 30.0),
            ("--yaw-deg", self.yaw_deg, 30.0),
            ("--offset-mm X", self.offset_mm[0], 20.0),
            ("--offset-mm Y", self.offset_mm[1], 20.0),
        ] {
            if !(v.is_finite() && v.abs() <= max) {
                return Err(format!("{name} must be within ±{max}, got {v}"));
            }
        }
        Ok(Scenario {
            angle_x_deg: self.angle_x_deg,
            angle_y_deg: self.angle_y_deg,
            yaw_deg: self.yaw_deg,
            offset_mm: self.offset_mm,
            seed: self.seed,
        })
    }
}

/// Runs one `sim` subcommand. Exit codes: 0 the charge succeeded, 1 it failed (the
/// result is still printed), 2 bad arguments or an output file that cannot be written.
pub fn run_command(cmd: SimCommand) -> ExitCode {
    match cmd {
        SimCommand::Run(args) => sim_run(&args),
        SimCommand::Batch(args) => sim_batch(&args),
        SimCommand::Serve(args) => super::serve::run(&args),
        SimCommand::Model(args) => sim_model(&args),
        SimCommand::Identify(args) => sim_identify(&args),
    }
}

impl ModeArg {
    /// The controller mode.
    pub const fn mode(self) -> Mode {
        match self {
            Self::Paper => Mode::Paper,
            Self::Literal => Mode::Literal,
            Self::Improved => Mode::Improved,
        }
    }
}

/// `--ft-latency-ms`, of `sim run`, `sim batch` and `sim serve`.
#[derive(Debug, clap::Args)]
pub struct FtLatencyArg {
    /// How long an FT sample takes to reach the host (ms): by default a real FT-150
    /// frame's time on its 19200-baud serial line; 0 is an ideal link.
    #[arg(long = "ft-latency-ms", default_value_t = FT_FRAME_TIME_S * 1e3)]
    pub ms: f64,
}

impl FtLatencyArg {
    /// The latency (s).
    ///
    /// # Errors
    /// Outside [0, 25] ms: the 30 ms staleness bound would trip on every sample.
    pub fn seconds(&self) -> Result<f64, String> {
        if self.ms.is_finite() && (0.0..=25.0).contains(&self.ms) {
            Ok(self.ms * 1e-3)
        } else {
            Err(format!(
                "--ft-latency-ms must be in [0, 25] (below the 30 ms staleness bound), got {}",
                self.ms
            ))
        }
    }
}

/// `--physics-step-ms` and `--explicit`, of `sim run`, `sim batch` and `sim identify`: to
/// check that a result does not depend on the integration step.
#[derive(Debug, clap::Args)]
pub struct PhysicsArg {
    /// The physics step (ms): 1 by default; halve it to see whether a result holds.
    #[arg(long = "physics-step-ms", default_value_t = 1.0)]
    pub step_ms: f64,
    /// Integrate with explicit (symplectic) Euler, the reference the default linearly
    /// implicit step is checked against; it needs a step of 0.2 ms or less to be stable, and
    /// 0.1 ms to be converged where a seated plug's sideways contact chatters at 0.2 ms.
    #[arg(long)]
    pub explicit: bool,
}

impl PhysicsArg {
    /// The flags as given, for a command line that reproduces a result; empty for the
    /// default step.
    fn flags(&self) -> String {
        let mut flags = String::new();
        if self.explicit {
            flags.push_str(" --explicit");
        }
        if self.explicit || (self.step_ms - 1.0).abs() > f64::EPSILON {
            flags.push_str(&format!(" --physics-step-ms {}", self.step_ms));
        }
        flags
    }

    /// The integrator and step asked for.
    ///
    /// # Errors
    /// A step outside (0, 2] ms implicit or (0, 1] ms explicit, or one that does not
    /// divide the controller's cycle.
    pub fn step(&self) -> Result<PhysicsStep, String> {
        let (integrator, max_ms) = if self.explicit {
            (Integrator::SemiImplicitEuler, 1.0)
        } else {
            (Integrator::LinearlyImplicitEuler, 2.0)
        };
        if !(self.step_ms.is_finite() && self.step_ms > 0.0 && self.step_ms <= max_ms) {
            return Err(format!(
                "--physics-step-ms must be in (0, {max_ms}]{}, got {}",
                if self.explicit {
                    " with --explicit"
                } else {
                    ""
                },
                self.step_ms
            ));
        }
        // Whole steps per controller cycle: the e-Series' 2 ms, and so the CB3's 8 ms.
        if !steps_fit(2.0, self.step_ms) {
            return Err(format!(
                "--physics-step-ms must divide the robot's 2 ms cycle (2, 1, 0.5, 0.4, …), got {}",
                self.step_ms
            ));
        }
        Ok(PhysicsStep {
            integrator,
            dt_s: self.step_ms * 1e-3,
        })
    }
}

fn run_config(
    mode: ModeArg,
    controller: ControllerArg,
    model: &SocketModel,
    pivot: NonNegative,
) -> RunConfig {
    let mut cfg = RunConfig::new(mode.mode());
    cfg.controller.pivot_behind_face_m = pivot;
    cfg.world.robot = match controller {
        ControllerArg::Cb3 => UrModel::Cb3Ur10,
        ControllerArg::ESeries => UrModel::ESeriesUr10e,
    };
    model.apply(&mut cfg.world);
    cfg
}

/// Exit codes: 0 a feasible model was found, 1 none was (the report says what failed), 2
/// bad arguments or an output file that cannot be written.
fn sim_identify(args: &IdentifyArgs) -> ExitCode {
    use rayon::prelude::*;
    use teslacharge::evaluation::identify::{self, ModelJudgement};

    if !(1..=100_000).contains(&args.samples) {
        return usage_error(&format!(
            "--samples must be in 1..=100000, got {}",
            args.samples
        ));
    }
    let pivot = match args.pivot.pivot() {
        Ok(p) => p,
        Err(e) => return usage_error(&e),
    };
    let step = match args.physics.step() {
        Ok(s) => s,
        Err(e) => return usage_error(&e),
    };
    let models = match identify::design(args.samples, args.seed) {
        Ok(m) => m,
        Err(e) => return usage_error(&format!("the design is invalid: {e}")),
    };
    let judge_all = |models: &[SocketModel]| -> Result<Vec<ModelJudgement>, _> {
        models
            .par_iter()
            .map(|m| identify::judge(m, pivot, step))
            .collect()
    };
    if !(1..=256).contains(&args.refine_starts) {
        return usage_error(&format!(
            "--refine-starts must be in 1..=256, got {}",
            args.refine_starts
        ));
    }
    if args.refine_rounds > 20 {
        return usage_error(&format!(
            "--refine-rounds must be at most 20, got {}",
            args.refine_rounds
        ));
    }
    let plan = Refinement {
        rounds: args.refine_rounds,
        starts: args.refine_starts,
        seed: args.seed,
        ..Refinement::default()
    };
    let judged = judge_all(&models).and_then(|design| {
        let refined = identify::refine(&design, &plan, judge_all)?;
        Ok([design, refined].concat())
    });
    let judged = match judged {
        Ok(j) => j,
        Err(e) => return usage_error(&format!("cannot set up the simulation: {e}")),
    };
    let Some(report) = identify::report(&judged) else {
        return usage_error("no model was judged");
    };
    let chosen = report.chosen.model;
    if let Some(path) = &args.out {
        let header = format!(
            "# Chosen by `teslacharge sim identify --samples {} --seed {} --refine-rounds {} \
             --refine-starts {} --pivot-mm {}{}`: {} of {} models met every target (the robot \
             run and Table I){}.\n",
            args.samples,
            args.seed,
            args.refine_rounds,
            args.refine_starts,
            args.pivot.pivot_mm,
            args.physics.flags(),
            report.feasible,
            report.tried,
            if report.feasible == 0 {
                "; none did, so this is the closest (smallest shortfall), not a reproduction of \
                 them all: see the report for the part it misses"
            } else {
                "; this is the feasible one nearest the ranges' middle"
            }
        );
        if let Err(e) = std::fs::write(path, header + &chosen.to_toml()) {
            return usage_error(&format!("{}: {e}", path.display()));
        }
    }
    let out = if args.json {
        serde_json::json!({"report": report, "models": judged}).to_string()
    } else {
        identify_table(&report)
    };
    let _ = writeln!(std::io::stdout().lock(), "{out}");
    if report.feasible > 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn identify_table(report: &teslacharge::evaluation::identify::IdentifyReport) -> String {
    let mut out = String::new();
    let t = &report.target;
    let _ = writeln!(
        out,
        "The paper's robot run: mode paper, CB3 125 Hz, FT link 8.3 ms, start {}°/{}°, seeds {:?}, and aligned, seed {}",
        t.start_deg, t.start_deg, t.seeds, t.aligned_seed
    );
    let _ = writeln!(
        out,
        "{} models tried, {} met every part on every seed.\n",
        report.tried, report.feasible
    );
    let _ = writeln!(out, "{:<12} {:>12}  check", "part", "runs met");
    for ((name, met), part) in report.met_per_part.iter().zip(&t.parts) {
        let _ = writeln!(
            out,
            "{name:<12} {:>12}  {}",
            format!("{met}/{}", report.runs),
            part.check
        );
    }
    let h = &report.human;
    let [[pull_lo, pull_hi], [push_lo, push_hi]] = report.pull_push_span_n;
    let _ = writeln!(
        out,
        "{:<12} {:>12}  pulled straight out at {:.0} mm/s: peak within {:.1}..{:.1} N (Table I); over the models {pull_lo:.1}..{pull_hi:.1} N",
        "pull_out",
        format!("{}/{}", report.human_met[0], report.tried),
        h.bounds.speed_m_s * 1e3,
        h.bounds.pull_band_n[0],
        h.bounds.pull_band_n[1]
    );
    let _ = writeln!(
        out,
        "{:<12} {:>12}  pushed straight in: peak at most {:.1} N (Table I); over the models {push_lo:.1}..{push_hi:.1} N",
        "push_in",
        format!("{}/{}", report.human_met[1], report.tried),
        h.bounds.push_max_n
    );
    let _ = writeln!(
        out,
        "\n{:<26} {:>19} {:>19}  {:>13}  {:>13}",
        "parameter", "range", "feasible", "shortfall", "final angle"
    );
    for p in &report.parameters {
        let feasible = p
            .feasible
            .map_or_else(|| "-".to_owned(), |[a, b]| format!("{a:.3}..{b:.3}"));
        let _ = writeln!(
            out,
            "{:<26} {:>19} {:>19}  {:>13}  {:>13}",
            p.key,
            format!("{}..{}", p.range[0], p.range[1]),
            feasible,
            format!(
                "{:.2} / {:.2}",
                p.shortfall_lower_upper[0], p.shortfall_lower_upper[1]
            ),
            format!(
                "{:.2} / {:.2}°",
                p.final_deg_lower_upper[0], p.final_deg_lower_upper[1]
            )
        );
    }
    let _ = writeln!(
        out,
        "(each: the mean over the models in the lower / upper half of the parameter's range)"
    );
    let c = &report.chosen;
    let _ = writeln!(
        out,
        "\n{} model (shortfall {:.3}): pull-out {:.1} N, push-in {:.1} N",
        if c.feasible { "Chosen" } else { "Closest" },
        c.shortfall,
        c.pull_peak_n,
        c.push_peak_n
    );
    for r in &c.runs {
        let _ = writeln!(
            out,
            "  from {}°, seed {}: met {:?}, depth {} mm, final {} deg, plateaus {} / {} N{}",
            r.start_deg,
            r.seed,
            r.met,
            r.depth_mm
                .map_or_else(|| "-".to_owned(), |d| format!("{d:.1}")),
            r.final_deg
                .map_or_else(|| "-".to_owned(), |[x, y]| format!("{x:.2}, {y:.2}")),
            r.plateau_in_n
                .map_or_else(|| "-".to_owned(), |f| format!("{f:.1}")),
            r.plateau_out_n
                .map_or_else(|| "-".to_owned(), |f| format!("{f:.1}")),
            r.failure
                .map_or_else(String::new, |f| format!(", failed: {f:?}"))
        );
    }
    out
}

fn sim_model(args: &ModelCommandArgs) -> ExitCode {
    let model = match args.model.load() {
        Ok(m) => m,
        Err(e) => return usage_error(&e),
    };
    let text = if args.markdown {
        model.markdown_table()
    } else {
        model.to_toml()
    };
    let _ = write!(std::io::stdout().lock(), "{text}");
    ExitCode::SUCCESS
}

fn sim_run(args: &RunArgs) -> ExitCode {
    let scenario = match args.scenario.scenario() {
        Ok(s) => s,
        Err(e) => return usage_error(&e),
    };
    if !(args.dwell_s.is_finite() && (0.0..=3600.0).contains(&args.dwell_s)) {
        return usage_error(&format!(
            "--dwell-s must be in [0, 3600], got {}",
            args.dwell_s
        ));
    }
    let ft_latency_s = match args.ft_latency.seconds() {
        Ok(s) => s,
        Err(e) => return usage_error(&e),
    };
    let step = match args.physics.step() {
        Ok(s) => s,
        Err(e) => return usage_error(&e),
    };
    let model = match args.model.load() {
        Ok(m) => m,
        Err(e) => return usage_error(&e),
    };
    let pivot = match args.pivot.pivot() {
        Ok(p) => p,
        Err(e) => return usage_error(&e),
    };
    let mut cfg = run_config(args.mode, args.controller, &model, pivot);
    cfg.dwell_s = args.dwell_s;
    cfg.ft_latency_s = ft_latency_s;
    step.apply(&mut cfg.world);
    let mut trace = Vec::new();
    let result = match run(&scenario, &cfg, args.csv.is_some().then_some(&mut trace)) {
        Ok(r) => r,
        Err(e) => return usage_error(&format!("cannot set up the simulation: {e}")),
    };
    if let Some(path) = &args.csv {
        if let Err(e) = write_csv(path, &trace) {
            return usage_error(&format!("{}: {e}", path.display()));
        }
    }
    let out = if args.json {
        serde_json::to_string(&result).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    } else {
        summary(&result)
    };
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{out}");
    if result.success {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

fn sim_batch(args: &BatchArgs) -> ExitCode {
    use indicatif::{ParallelProgressIterator, ProgressBar, ProgressStyle};
    use rayon::prelude::*;

    if !(1..=1_000_000).contains(&args.trials) {
        return usage_error(&format!(
            "--trials must be in 1..=1000000, got {}",
            args.trials
        ));
    }
    for (name, v, max) in [
        ("--max-angle-deg", args.max_angle_deg, 30.0),
        ("--tilt-deg", args.tilt_deg.unwrap_or(0.0), 30.0),
        ("--max-yaw-deg", args.max_yaw_deg, 30.0),
        ("--max-offset-mm", args.max_offset_mm, 20.0),
    ] {
        if !(v.is_finite() && (0.0..=max).contains(&v)) {
            return usage_error(&format!("{name} must be in [0, {max}], got {v}"));
        }
    }
    if !(args.dwell_s.is_finite() && (0.0..=3600.0).contains(&args.dwell_s)) {
        return usage_error(&format!(
            "--dwell-s must be in [0, 3600], got {}",
            args.dwell_s
        ));
    }
    let ft_latency_s = match args.ft_latency.seconds() {
        Ok(s) => s,
        Err(e) => return usage_error(&e),
    };
    let step = match args.physics.step() {
        Ok(s) => s,
        Err(e) => return usage_error(&e),
    };
    // Each mode once, in the order given.
    let mut modes: Vec<ModeArg> = Vec::new();
    for m in &args.mode {
        if !modes.iter().any(|seen| seen.mode() == m.mode()) {
            modes.push(*m);
        }
    }
    let envelope = Envelope {
        // An exact tilt replaces the θx, θy ranges.
        max_angle_deg: if args.tilt_deg.is_some() {
            0.0
        } else {
            args.max_angle_deg
        },
        tilt_deg: args.tilt_deg,
        max_yaw_deg: args.max_yaw_deg,
        max_offset_mm: args.max_offset_mm,
    };
    let model = match args.model.load() {
        Ok(m) => m,
        Err(e) => return usage_error(&e),
    };
    let pivot = match args.pivot.pivot() {
        Ok(p) => p,
        Err(e) => return usage_error(&e),
    };
    let scenarios = draw_scenarios(args.trials, &envelope, args.seed);
    // With --model-spread, trial i runs on its own model (the same whatever the count).
    let rule = args.model_spread.map(ModelDrawArg::rule);
    let models = match rule
        .map(|rule| {
            (0..args.trials)
                .into_par_iter()
                .map(|i| draw_model(i, args.seed, rule))
                .collect::<Result<Vec<_>, _>>()
        })
        .transpose()
    {
        Ok(m) => m,
        Err(e) => return usage_error(&format!("cannot draw the models: {e}")),
    };
    let trial_models = rule
        .zip(models.as_deref())
        .map(|(rule, drawn)| TrialModels { rule, drawn });
    let mut summaries = Vec::new();
    let mut all_results = Vec::new();
    for mode in &modes {
        let mut cfg = run_config(*mode, args.controller, &model, pivot);
        cfg.dwell_s = args.dwell_s;
        cfg.ft_latency_s = ft_latency_s;
        step.apply(&mut cfg.world);
        let bar = ProgressBar::new(scenarios.len() as u64).with_style(
            ProgressStyle::with_template("{prefix:>9} [{bar:40}] {pos}/{len} trials, {eta} left")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix(format!("{:?}", mode.mode()).to_lowercase());
        let started = std::time::Instant::now();
        let results: Result<Vec<RunResult>, _> = scenarios
            .par_iter()
            .enumerate()
            .progress_with(bar.clone())
            .map(|(i, s)| match models.as_ref().and_then(|m| m.get(i)) {
                Some(drawn) => {
                    let mut trial_cfg = cfg.clone();
                    drawn.model.apply(&mut trial_cfg.world);
                    run(s, &trial_cfg, None)
                }
                None => run(s, &cfg, None),
            })
            .collect();
        let wall_s = started.elapsed().as_secs_f64();
        bar.finish_and_clear();
        let results = match results {
            Ok(r) => r,
            Err(e) => return usage_error(&format!("cannot set up the simulation: {e}")),
        };
        let mut summary = summarize(mode.mode(), envelope, &results, trial_models);
        summary.throughput = Some(Throughput::new(
            summary.sim_time_s,
            wall_s,
            rayon::current_num_threads(),
        ));
        summaries.push(summary);
        all_results.push((*mode, cfg, results));
    }
    if let Some(path) = &args.report {
        let runs: Vec<super::report::ModeRuns<'_>> = all_results
            .iter()
            .map(|(mode, cfg, results)| super::report::ModeRuns {
                mode: mode.mode(),
                config: cfg,
                scenarios: &scenarios,
                results,
                models: models.as_deref(),
            })
            .collect();
        if let Err(e) = super::report::write_svg(path, &envelope, &runs) {
            return usage_error(&format!("{}: {e}", path.display()));
        }
    }
    let out = if args.json {
        let value = if summaries.len() == 1 {
            serde_json::to_value(&summaries[0])
        } else {
            serde_json::to_value(
                summaries
                    .iter()
                    .map(|s| (format!("{:?}", s.mode).to_lowercase(), s))
                    .collect::<std::collections::BTreeMap<_, _>>(),
            )
        };
        value.map_or_else(|e| format!("{{\"error\":\"{e}\"}}"), |v| v.to_string())
    } else {
        batch_table(&summaries)
    };
    let _ = writeln!(std::io::stdout().lock(), "{out}");
    ExitCode::SUCCESS
}

fn batch_table(summaries: &[BatchSummary]) -> String {
    let mut s = String::new();
    let Some(first) = summaries.first() else {
        return s;
    };
    let e = first.envelope;
    let tilt = e.tilt_deg.map_or_else(
        || format!("θx, θy within ±{}°", e.max_angle_deg),
        |t| format!("tilted {t}° in any direction"),
    );
    let models = match (first.model_draw, first.models_drawn) {
        (Some(ModelDraw::Plausible), Some(drawn)) => format!(
            "; each on a plausible socket drawn in the ranges ({drawn} drawn for {} kept)",
            first.trials
        ),
        (Some(ModelDraw::Independent), _) => {
            "; each on a model drawn in the ranges, every parameter independently".to_owned()
        }
        _ => String::new(),
    };
    let _ = writeln!(
        s,
        "{} trials, {tilt}, yaw ±{}°, offset ±{} mm (each uniform){models}\n",
        first.trials, e.max_yaw_deg, e.max_offset_mm
    );
    let _ = writeln!(
        s,
        "{:<9} {:>9} {:>14} {:>14} {:>16} {:>16} {:>14}  failures",
        "mode",
        "success",
        "peak |F| p50/max",
        "plug-in p50/p95",
        "contact→seated",
        "contact→end",
        "angle err max"
    );
    let fmt = |sp: Option<Spread>, a: fn(&Spread) -> f64, b: fn(&Spread) -> f64, unit: &str| {
        sp.map_or_else(
            || "-".to_owned(),
            |sp| format!("{:.1}/{:.1} {unit}", a(&sp), b(&sp)),
        )
    };
    for m in summaries {
        let failures: Vec<String> = m
            .failures
            .iter()
            .map(|(k, v)| format!("{k}: {v}"))
            .collect();
        let _ = writeln!(
            s,
            "{:<9} {:>8.1}% {:>16} {:>15} {:>16} {:>16} {:>14}  {}",
            format!("{:?}", m.mode).to_lowercase(),
            100.0 * m.success_rate,
            fmt(m.peak_force_n, |x| x.p50, |x| x.max, "N"),
            fmt(m.plug_in_duration_s, |x| x.p50, |x| x.p95, "s"),
            fmt(m.contact_to_seated_s, |x| x.p50, |x| x.p95, "s"),
            fmt(m.contact_to_end_s, |x| x.p50, |x| x.p95, "s"),
            m.final_angle_error_deg
                .map_or("-".to_owned(), |x| format!("{:.2}°", x.max)),
            if failures.is_empty() {
                "-".to_owned()
            } else {
                failures.join(", ")
            }
        );
    }
    for m in summaries {
        if let Some(t) = m.throughput {
            let _ = writeln!(
                s,
                "{}: {:.0} s simulated in {:.2} s on {} threads, {:.0}× real time per core",
                format!("{:?}", m.mode).to_lowercase(),
                m.sim_time_s,
                t.wall_s,
                t.threads,
                t.real_time_per_core
            );
        }
    }
    s
}

fn write_csv(path: &std::path::Path, trace: &[TraceRow]) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{}", TraceRow::CSV_HEADER)?;
    for row in trace {
        writeln!(w, "{}", row.csv_line())?;
    }
    w.flush()
}

fn summary(r: &RunResult) -> String {
    let mut s = String::new();
    let opt = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.1}"));
    let _ = writeln!(
        s,
        "scenario: θx {}°, θy {}°, yaw {}°, offset {},{} mm, seed {} — mode {:?}",
        r.scenario.angle_x_deg,
        r.scenario.angle_y_deg,
        r.scenario.yaw_deg,
        r.scenario.offset_mm[0],
        r.scenario.offset_mm[1],
        r.scenario.seed,
        r.mode
    );
    // One line per phase: the same measures, plug-in adding its final angles and depth.
    let phase = |s: &mut String, name: &str, p: &PhaseReport| {
        let _ = write!(
            s,
            "{name} {} in {:.2} s, F_z plateau {} N, peak |F| {:.1} N",
            if p.success { "ok" } else { "FAILED" },
            p.duration_s,
            opt(p.fz_plateau_n),
            p.peak_force_n
        );
        if let (Some(a), Some(d)) = (p.final_angle_error_deg, p.depth_mm) {
            let _ = write!(s, ", final θx {:.2}° θy {:.2}°, depth {d:.1} mm", a.x, a.y);
        }
        let _ = writeln!(s);
    };
    phase(&mut s, "plug-in: ", &r.plug_in);
    if let Some(p) = &r.plug_out {
        phase(&mut s, "plug-out:", p);
    }
    match (&r.failure, &r.failure_detail) {
        (Some(reason), detail) => {
            let _ = write!(
                s,
                "result: FAILED ({}): {}",
                reason.as_str(),
                detail.as_deref().unwrap_or("")
            );
        }
        (None, _) => {
            let _ = write!(s, "result: success ({:.2} s simulated)", r.sim_time_s);
        }
    }
    s
}

fn usage_error(msg: &str) -> ExitCode {
    let _ = writeln!(std::io::stderr(), "teslacharge sim: {msg}");
    ExitCode::from(2)
}
