//! Identifying the simulator's physical model against the paper's robot run: which
//! models within the plausible ranges of [`crate::sim::model`] reproduce what the paper's
//! UR10 did with the paper's controller.
//!
//! The target ([`ROBOT_RUN`]) is data, each part with the sentence of the paper it comes
//! from. A [`design`] is a Latin hypercube over every parameter's range (each range cut
//! into `n` strata, one sample per stratum, in a seeded random order), so `n` models
//! cover every parameter's whole range whatever the others do; [`judge`] runs the
//! target's scenarios on one model (from 4° on three sensor seeds, and aligned);
//! [`refine`] searches around the best models found; [`report`] says which models met
//! every part, the feasible region per parameter, the model to choose (the feasible one
//! nearest the middle of the ranges), and — where none is feasible — which part failed
//! how often and how each parameter's range relates to the failures, so a conflict
//! between a target and a range shows with the runs that prove it. Pure: the CLI runs
//! the judging on all cores.

use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::bay::Scenario;
use crate::control::Mode;
use crate::control::params::NonNegative;
use crate::sim::model::{ModelError, PARAMETERS, SocketModel};
use crate::sim::robot::UrModel;
use crate::sim::world::{PhysicsStep, WorldError};

use super::run::{FT_FRAME_TIME_S, FailureReason, RunConfig, RunResult, run};

/// One part of a target, and the paper's words for it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TargetPart {
    /// A short name (the report's column).
    pub name: &'static str,
    /// What is checked.
    pub check: &'static str,
    /// The paper's sentence it comes from.
    pub sentence: &'static str,
}

/// The paper's robot run (section "Robotic evaluation"), as the simulator checks it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RobotRunTarget {
    /// The initial orientation error on both axes (deg).
    pub start_deg: f64,
    /// The largest final angle error on either axis (deg).
    pub max_final_deg: f64,
    /// The reference force (N).
    pub f_ref_n: f64,
    /// How far a plateau may lie from ∓F_ref, as a fraction of it.
    pub plateau_tolerance: f64,
    /// The sensor seeds the run is repeated with: every one must pass (a single lucky
    /// noise sequence is not a reproduction).
    pub seeds: [u64; 3],
    /// The sensor seed of one more run, started aligned (0°, 0°), that must meet the same
    /// parts: a controller that seats the plug from 4° must from no error at all, and a
    /// model on which it cannot is not the paper's socket.
    pub aligned_seed: u64,
    /// The parts, in the report's order.
    pub parts: [TargetPart; 4],
}

/// The target: the paper's controller on a CB3 (125 Hz) with the FT-150's real serial
/// link (one 8.3 ms frame of latency), started 4° off on both axes.
pub const ROBOT_RUN: RobotRunTarget = RobotRunTarget {
    start_deg: 4.0,
    max_final_deg: 2.0,
    f_ref_n: 75.6,
    plateau_tolerance: 0.10,
    seeds: [1, 2, 3],
    aligned_seed: 1,
    parts: [
        TargetPart {
            name: "seated",
            check: "plug-in ends with the plug truly seated (full depth, every pin in)",
            sentence: "The results show that the designed controllers worked successfully \
                       and the movement of the robot and the values read by the FT sensor \
                       were recorded while plugging in and out.",
        },
        TargetPart {
            name: "aligned",
            check: "|θx| and |θy| below 2° at the end of plug-in (from 4° on both, and aligned)",
            sentence: "Fig. 9 shows the changes in angles around x and y axes where the \
                       robot started from an initial orientation error of 4 deg for the two \
                       angles θx and θy. The result of the plug-in phase shows an error \
                       smaller that 2 deg for both angles.",
        },
        TargetPart {
            name: "plateaus",
            check: "F_z plateau within ±10 % of −75.6 N plugging in and +75.6 N plugging out",
            sentence: "As seen from this figure the robot regulates the force around \
                       F_z_ref for each phase, around −75.6 N and 75.6 N for the plug-in \
                       and plug-out, respectively.",
        },
        TargetPart {
            name: "plugged_out",
            check: "plug-out completes: the plug truly out of the socket",
            sentence: "We applied the designed controllers on the robot to plug in and plug \
                       out the electric charger.",
        },
    ],
};

/// How one run met each part of the target.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RunJudgement {
    /// The initial error on both axes (deg).
    pub start_deg: f64,
    /// The sensor seed.
    pub seed: u64,
    /// Each part, in [`RobotRunTarget::parts`] order.
    pub met: [bool; 4],
    /// How far the run was from meeting the target, 0 when it met it: the missing depth
    /// over the socket's, plus the angle beyond the bound over the bound, plus each
    /// plateau's error beyond the tolerance over the reference (dimensionless).
    pub shortfall: f64,
    /// The run's end: plug-in's true depth (mm), final angles (deg), plateaus (N).
    pub depth_mm: Option<f64>,
    /// Final θx, θy (deg).
    pub final_deg: Option<[f64; 2]>,
    /// F_z plateau plugging in (N).
    pub plateau_in_n: Option<f64>,
    /// F_z plateau plugging out (N).
    pub plateau_out_n: Option<f64>,
    /// Why the run failed, if it did.
    pub failure: Option<FailureReason>,
}

/// How one model met the target, over the target's seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelJudgement {
    /// The model (serialized as `{key: value}`).
    pub model: SocketModel,
    /// Every run.
    pub runs: Vec<RunJudgement>,
    /// Table I: the peak force to pull the seated plug straight out (N).
    pub pull_peak_n: f64,
    /// Table I: the peak force to push the aligned plug straight in (N).
    pub push_peak_n: f64,
    /// The pull within [`HUMAN_STUDY`]'s band, the push below its bound.
    pub human_met: [bool; 2],
    /// Every part of both targets met, in every run.
    pub feasible: bool,
    /// The worst run's shortfall.
    pub shortfall: f64,
}

/// The socket depth the simulator's geometry has (m): the paper's 34.8 mm.
const SOCKET_DEPTH_MM: f64 = 34.8;

/// Judges one run's result against [`ROBOT_RUN`].
#[must_use]
pub fn judge_run(start_deg: f64, seed: u64, r: &RunResult) -> RunJudgement {
    let t = &ROBOT_RUN;
    let seated = r.plug_in.success;
    let final_deg = r.plug_in.final_angle_error_deg.map(|a| [a.x, a.y]);
    let worst_angle = final_deg.map_or(f64::INFINITY, |[x, y]| x.abs().max(y.abs()));
    let aligned = worst_angle < t.max_final_deg;
    let plateau_error = |measured: Option<f64>, sign: f64| {
        measured.map_or(f64::INFINITY, |f| (f - sign * t.f_ref_n).abs() / t.f_ref_n)
    };
    let plateau_out_n = r.plug_out.as_ref().and_then(|p| p.fz_plateau_n);
    let e_in = plateau_error(r.plug_in.fz_plateau_n, -1.0);
    let e_out = plateau_error(plateau_out_n, 1.0);
    let plateaus = e_in <= t.plateau_tolerance && e_out <= t.plateau_tolerance;
    let plugged_out = r.plug_out.as_ref().is_some_and(|p| p.success);
    let depth_mm = r.plug_in.depth_mm;
    // Each term is 0 when its part is met, and grows with how far it missed; a missing
    // measurement counts as one whole unit.
    let capped = |x: f64| if x.is_finite() { x } else { 1.0 };
    let shortfall = depth_mm.map_or(1.0, |d| ((SOCKET_DEPTH_MM - d) / SOCKET_DEPTH_MM).max(0.0))
        * f64::from(u8::from(!seated))
        + capped(((worst_angle - t.max_final_deg) / t.max_final_deg).max(0.0))
        + capped((e_in - t.plateau_tolerance).max(0.0))
        + capped((e_out - t.plateau_tolerance).max(0.0))
        + f64::from(u8::from(!plugged_out));
    RunJudgement {
        start_deg,
        seed,
        met: [seated, aligned, plateaus, plugged_out],
        shortfall,
        depth_mm,
        final_deg,
        plateau_in_n: r.plug_in.fz_plateau_n,
        plateau_out_n,
        failure: r.failure,
    }
}

/// The run configuration of the target on `model`, the paper's rotations centred
/// `pivot` behind the plug face (the paper does not say where its TCP was), integrated
/// at `step`.
#[must_use]
pub fn target_config(model: &SocketModel, pivot: NonNegative, step: PhysicsStep) -> RunConfig {
    let mut cfg = RunConfig::new(Mode::Paper);
    cfg.world.robot = UrModel::Cb3Ur10;
    cfg.ft_latency_s = FT_FRAME_TIME_S;
    cfg.controller.pivot_behind_face_m = pivot;
    model.apply(&mut cfg.world);
    step.apply(&mut cfg.world);
    cfg
}

/// The target's scenario started `start_deg` off on both axes, sensor seed `seed`.
#[must_use]
pub const fn target_scenario(start_deg: f64, seed: u64) -> Scenario {
    Scenario {
        angle_x_deg: start_deg,
        angle_y_deg: start_deg,
        yaw_deg: 0.0,
        offset_mm: [0.0, 0.0],
        seed,
    }
}

/// Runs [`ROBOT_RUN`] on `model` (rotations centred `pivot` behind the face), every
/// seed, and [`HUMAN_STUDY`]'s two strokes, all integrated at `step`.
///
/// # Errors
/// The world cannot be built for this model.
pub fn judge(
    model: &SocketModel,
    pivot: NonNegative,
    step: PhysicsStep,
) -> Result<ModelJudgement, WorldError> {
    let cfg = target_config(model, pivot, step);
    let t = &ROBOT_RUN;
    let runs = t
        .seeds
        .iter()
        .map(|&seed| (t.start_deg, seed))
        .chain([(0.0, t.aligned_seed)])
        .map(|(start, seed)| {
            run(&target_scenario(start, seed), &cfg, None).map(|r| judge_run(start, seed, &r))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let h = &HUMAN_STUDY.bounds;
    let Strokes {
        pull_n: pull_peak_n,
        push_n: push_peak_n,
    } = Strokes::of(model, h.speed_m_s, step)?;
    let [lo, hi] = h.pull_band_n;
    let human_met = [
        (lo..=hi).contains(&pull_peak_n),
        push_peak_n <= h.push_max_n,
    ];
    let human_shortfall = ((lo - pull_peak_n).max(0.0)
        + (pull_peak_n - hi).max(0.0)
        + (push_peak_n - h.push_max_n).max(0.0))
        / ROBOT_RUN.f_ref_n;
    let feasible = runs.iter().all(|r| r.met.iter().all(|&m| m)) && human_met.iter().all(|&m| m);
    let shortfall = runs.iter().map(|r| r.shortfall).fold(0.0, f64::max) + human_shortfall;
    Ok(ModelJudgement {
        model: *model,
        runs,
        pull_peak_n,
        push_peak_n,
        human_met,
        feasible,
        shortfall,
    })
}

/// The human study (Table I) as a target on the socket alone: pushed straight in and
/// pulled straight out at a human's pace by a stiff arm, the socket must not resist
/// more than people pushed and pulled with, and pulling it out must take about what
/// they pulled with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HumanStudyTarget {
    /// The straight strokes' pace and bounds.
    #[serde(flatten)]
    pub bounds: SocketBounds,
    /// The paper's sentence.
    pub sentence: &'static str,
}

/// Table I: plug-out 75.6 N mean, σ 8.6, max 90.1; plug-in 81.6 N mean, max 103.7. The
/// pull's peak is asked to lie between one σ below the people's mean pull (67.0 N) and
/// the mean itself (75.6 N): people pull until the plug comes, so what they pulled with
/// is at least what the socket needs, and the paper's robot pulled the plug out with a
/// reference of exactly 75.6 N — a socket that needs more comes out of the robot only by
/// chance (a first identification with the band up to 84.2 N chose a socket needing
/// 84 N, whose plug-out then failed at half the physics step). The push's peak no higher
/// than the strongest push. The pace, 30 mm/s, is an assumption: the 34.8 mm in about a
/// second. The resistance is mostly Coulomb friction and the latch, which do not depend
/// on the speed.
pub const HUMAN_STUDY: HumanStudyTarget = HumanStudyTarget {
    bounds: SocketBounds {
        speed_m_s: 0.03,
        pull_band_n: [75.6 - 8.6, 75.6],
        push_max_n: 103.7,
    },
    sentence: "We can see that the absolute value of the force to plug in the charger is \
               higher than the force required to plug it out.",
};

/// What Table I allows of *any* car's socket, not only the paper's: the bounds a model
/// drawn for `sim batch --model-spread` must meet, pushed and pulled straight as in
/// [`HUMAN_STUDY`]. The grip's range already comes from this sentence of its source
/// (`grip_power_n`: "five such sleeves, two signal sleeves and the latch hold between
/// about 50 N and 90.1 N"), but each parameter drawn in its own range independently of
/// the others makes sockets that hold far more: about 60 % of such draws need more than
/// the 90.1 N that the strongest of the 23 people pulled with, a third more than 120 N.
/// No one in the study could have unplugged those, so they are not plausible sockets.
/// The band is that source's: from the people's mean pull less 3σ (49.8 N) to their
/// strongest pull (90.1 N); the push no higher than their strongest push (103.7 N).
pub const PLAUSIBLE_SOCKET: SocketBounds = SocketBounds {
    speed_m_s: 0.03,
    pull_band_n: [75.6 - 3.0 * 8.6, 90.1],
    push_max_n: 103.7,
};

/// The straight strokes' bounds on a socket (N), at a human's pace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SocketBounds {
    /// The straight motion's speed (m/s).
    pub speed_m_s: f64,
    /// Pulling out: the peak force must lie in this band (N).
    pub pull_band_n: [f64; 2],
    /// Pushing in: the peak force must not exceed this (N).
    pub push_max_n: f64,
}

/// The peak forces (N, magnitudes) of a socket pushed straight in and pulled straight
/// out ([`straight_stroke`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Strokes {
    /// Pulling a seated plug straight out.
    pub pull_n: f64,
    /// Pushing an aligned plug straight in.
    pub push_n: f64,
}

impl Strokes {
    /// Both strokes of `model` at `speed_m_s`, integrated at `step`.
    ///
    /// # Errors
    /// The world cannot be built for this model.
    pub fn of(model: &SocketModel, speed_m_s: f64, step: PhysicsStep) -> Result<Self, WorldError> {
        Ok(Self {
            pull_n: straight_stroke(model, true, speed_m_s, step)?,
            push_n: straight_stroke(model, false, speed_m_s, step)?,
        })
    }

    /// Whether both lie within `bounds`.
    #[must_use]
    pub fn within(&self, bounds: &SocketBounds) -> bool {
        (bounds.pull_band_n[0]..=bounds.pull_band_n[1]).contains(&self.pull_n)
            && self.push_n <= bounds.push_max_n
    }
}

/// The peak axial force (N, a magnitude) a stiff arm needs to push an aligned plug from
/// the mouth to full depth (`pull == false`) or to pull a seated one out (`pull ==
/// true`), at `speed_m_s`, measured through the arm's compliance (the physical truth,
/// not the noisy sensor).
///
/// # Errors
/// The world cannot be built for this model.
pub fn straight_stroke(
    model: &SocketModel,
    pull: bool,
    speed_m_s: f64,
    step: PhysicsStep,
) -> Result<f64, WorldError> {
    use crate::bay::{estimated_socket, start_pose};
    use crate::frames::{Base, Twist};
    use crate::sim::world::World;
    use nalgebra::Vector3;

    let mut world_cfg = crate::sim::world::WorldConfig {
        robot: UrModel::Cb3Ur10,
        ..Default::default()
    };
    model.apply(&mut world_cfg);
    step.apply(&mut world_cfg);
    // A hand, not the robot: the stroke measures the socket's resistance, however large,
    // instead of stopping at the arm's force limit.
    world_cfg.protective_stop_force_n = f64::INFINITY;
    let depth_m = world_cfg.geometry.depth_m;
    let socket = estimated_socket();
    // Seated, or 1 mm in front of the mouth; straight along the socket's axis.
    let start = start_pose(&socket, if pull { -depth_m } else { 0.001 });
    let mut world = World::new(world_cfg, socket, &start, 1)?;
    let axis_b = socket.isometry().rotation * Vector3::z();
    let sign = if pull { -1.0 } else { 1.0 };
    let twist = Twist::<Base>::new(axis_b * (sign * speed_m_s), Vector3::zeros());
    let dt_s = 1.0 / UrModel::Cb3Ur10.control_rate_hz();
    let stroke_m = depth_m + 0.002;
    let mut peak_n: f64 = 0.0;
    let mut samples = Vec::new();
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // a few hundred
    let cycles = (stroke_m / speed_m_s / dt_s).ceil() as usize;
    for _ in 0..cycles {
        world.robot_mut().speedl(twist, 4.0, 3.0 * dt_s)?;
        world.advance(dt_s, &mut samples);
        samples.clear();
        let truth = world.truth();
        // The arm's force on the charger along the axis; the socket's resistance is its
        // opposite (pulling out, the arm pulls: negative along +z).
        peak_n = peak_n.max((truth.arm_force_b_n.dot(&axis_b) * sign).abs());
        let depth = truth.socket_from_plug.isometry().translation.vector.z;
        if (pull && depth < -0.001) || (!pull && depth >= depth_m - 0.0005) {
            break;
        }
    }
    Ok(peak_n)
}

/// `n` models on a Latin hypercube over every parameter's range, from `seed`; the pins'
/// engagement depths are put in the standard's make order (sorting keeps each within its
/// range, since the ranges' ends are in that order too).
///
/// # Errors
/// Never for the ranges of [`PARAMETERS`]; a [`ModelError`] would mean a range or the
/// make order changed so that a design point is invalid.
pub fn design(n: usize, seed: u64) -> Result<Vec<SocketModel>, ModelError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let count = n.max(1);
    // One random permutation of the strata per parameter.
    let strata: Vec<Vec<usize>> = PARAMETERS
        .iter()
        .map(|_| {
            let mut order: Vec<usize> = (0..count).collect();
            order.shuffle(&mut rng);
            order
        })
        .collect();
    let engage: Vec<usize> = [
        "engage_pe_mm",
        "engage_power_mm",
        "engage_pp_mm",
        "engage_cp_mm",
    ]
    .iter()
    .filter_map(|k| PARAMETERS.iter().position(|p| p.key == *k))
    .collect();
    #[allow(clippy::cast_precision_loss)] // counts far below 2^52
    let width = 1.0 / count as f64;
    (0..count)
        .map(|i| {
            let mut values = *SocketModel::default().values();
            for (j, p) in PARAMETERS.iter().enumerate() {
                #[allow(clippy::cast_precision_loss)]
                let u = (strata[j][i] as f64 + rng.random::<f64>()) * width;
                values[j] = p.min + u * (p.max - p.min);
            }
            let mut depths: Vec<f64> = engage.iter().map(|&j| values[j]).collect();
            depths.sort_by(f64::total_cmp);
            for (&j, d) in engage.iter().zip(depths) {
                values[j] = d;
            }
            SocketModel::new(values)
        })
        .collect()
}

/// A local search around a design's best models: `rounds` rounds; in each, every one of
/// the `starts` best models so far gets `per_start` neighbours ([`SocketModel::nudged`]
/// by `step` of each range, halved every round), and is replaced by its best neighbour
/// if that one falls shorter. Seeded, so a reader can rerun it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Refinement {
    /// The models refined: the design's with the smallest shortfall.
    pub starts: usize,
    /// Rounds.
    pub rounds: usize,
    /// Neighbours per model and round.
    pub per_start: usize,
    /// The first round's step, as a fraction of each range.
    pub step: f64,
    /// Seed of the neighbours.
    pub seed: u64,
}

impl Default for Refinement {
    /// The 16 best models, 8 rounds of 8 neighbours each (1 024 models), from ±10 % of
    /// every range down to ±0.08 %.
    fn default() -> Self {
        Self {
            starts: 16,
            rounds: 8,
            per_start: 8,
            step: 0.1,
            seed: 1,
        }
    }
}

/// Runs `plan` from the judged design `design`; `judge_all` judges a batch of models
/// (the CLI on every core). Returns every neighbour judged, in the order tried.
///
/// # Errors
/// Whatever `judge_all` returns.
pub fn refine<E>(
    design: &[ModelJudgement],
    plan: &Refinement,
    judge_all: impl Fn(&[SocketModel]) -> Result<Vec<ModelJudgement>, E>,
) -> Result<Vec<ModelJudgement>, E> {
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
    let mut best: Vec<ModelJudgement> = design.to_vec();
    best.sort_by(|a, b| a.shortfall.total_cmp(&b.shortfall));
    best.truncate(plan.starts);
    let mut tried = Vec::new();
    let mut step = plan.step;
    for _ in 0..plan.rounds {
        let candidates: Vec<SocketModel> = best
            .iter()
            .flat_map(|b| {
                (0..plan.per_start)
                    .map(|_| b.model.nudged(&mut rng, step))
                    .collect::<Vec<_>>()
            })
            .collect();
        let judged = judge_all(&candidates)?;
        for (b, neighbours) in best.iter_mut().zip(judged.chunks(plan.per_start.max(1))) {
            if let Some(n) = neighbours
                .iter()
                .min_by(|x, y| x.shortfall.total_cmp(&y.shortfall))
                .filter(|n| n.shortfall < b.shortfall)
            {
                *b = n.clone();
            }
        }
        tried.extend(judged);
        step *= 0.5;
    }
    Ok(tried)
}

/// Where a parameter's feasible values lie, and how the failures fall over its range.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParameterSpread {
    /// The parameter's key.
    pub key: &'static str,
    /// Its plausible range.
    pub range: [f64; 2],
    /// The smallest and largest feasible value (none feasible: `None`).
    pub feasible: Option<[f64; 2]>,
    /// The mean shortfall of the models in the lower and the upper half of the range: a
    /// large difference says this parameter matters, and which way.
    pub shortfall_lower_upper: [f64; 2],
    /// The same for the worst final angle of plug-in (deg; the robot run asks < 2°), over
    /// the models whose runs report one (a run that faulted before the end has none).
    pub final_deg_lower_upper: [f64; 2],
}

/// What an identification found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentifyReport {
    /// The robot run's parts, with the paper's sentences.
    pub target: RobotRunTarget,
    /// The human study's target.
    pub human: HumanStudyTarget,
    /// Models whose pull-out / push-in met the human study.
    pub human_met: [usize; 2],
    /// The smallest and largest pull-out and push-in peak over every model (N).
    pub pull_push_span_n: [[f64; 2]; 2],
    /// Models tried.
    pub tried: usize,
    /// Models that met every part on every seed.
    pub feasible: usize,
    /// Per part, the runs (over every model and seed) that met it.
    pub met_per_part: Vec<(&'static str, usize)>,
    /// Runs in all.
    pub runs: usize,
    /// Per parameter.
    pub parameters: Vec<ParameterSpread>,
    /// The model to choose: the feasible one nearest the middle of the ranges, or, none
    /// being feasible, the one with the smallest shortfall.
    pub chosen: ModelJudgement,
}

/// The largest final angle error of a model's runs that report one (deg; NaN if none
/// does).
fn worst_final_deg(m: &ModelJudgement) -> f64 {
    m.runs
        .iter()
        .filter_map(|r| r.final_deg.map(|[x, y]| x.abs().max(y.abs())))
        .fold(f64::NAN, f64::max)
}

/// Summarises the judged models (`judged` must not be empty).
#[must_use]
pub fn report(judged: &[ModelJudgement]) -> Option<IdentifyReport> {
    let runs: usize = judged.iter().map(|m| m.runs.len()).sum();
    let met_per_part = ROBOT_RUN
        .parts
        .iter()
        .enumerate()
        .map(|(k, part)| {
            let n = judged
                .iter()
                .flat_map(|m| &m.runs)
                .filter(|r| r.met[k])
                .count();
            (part.name, n)
        })
        .collect();
    let feasible: Vec<&ModelJudgement> = judged.iter().filter(|m| m.feasible).collect();
    let middle_distance = |m: &ModelJudgement| -> f64 {
        PARAMETERS
            .iter()
            .zip(m.model.values())
            .map(|(p, v)| {
                let x = (v - 0.5 * (p.min + p.max)) / (p.max - p.min);
                x * x
            })
            .sum()
    };
    let chosen = if feasible.is_empty() {
        judged
            .iter()
            .min_by(|a, b| a.shortfall.total_cmp(&b.shortfall))?
    } else {
        feasible
            .iter()
            .copied()
            .min_by(|a, b| middle_distance(a).total_cmp(&middle_distance(b)))?
    };
    let parameters = PARAMETERS
        .iter()
        .enumerate()
        .map(|(j, p)| {
            let mid = 0.5 * (p.min + p.max);
            let mean = |lower: bool, of: &dyn Fn(&ModelJudgement) -> f64| {
                // Models without the value (NaN) do not count.
                let (sum, n) = judged
                    .iter()
                    .filter(|m| (m.model.values()[j] < mid) == lower)
                    .map(of)
                    .filter(|x| !x.is_nan())
                    .fold((0.0, 0_u32), |(s, n), x| (s + x, n + 1));
                if n == 0 { f64::NAN } else { sum / f64::from(n) }
            };
            let shortfall = |m: &ModelJudgement| m.shortfall;
            let values = feasible.iter().map(|m| m.model.values()[j]);
            let lo = values.clone().fold(f64::INFINITY, f64::min);
            let hi = values.fold(f64::NEG_INFINITY, f64::max);
            ParameterSpread {
                key: p.key,
                range: [p.min, p.max],
                feasible: (!feasible.is_empty()).then_some([lo, hi]),
                shortfall_lower_upper: [mean(true, &shortfall), mean(false, &shortfall)],
                final_deg_lower_upper: [
                    mean(true, &worst_final_deg),
                    mean(false, &worst_final_deg),
                ],
            }
        })
        .collect();
    let span = |f: fn(&ModelJudgement) -> f64| {
        judged
            .iter()
            .map(f)
            .fold([f64::INFINITY, f64::NEG_INFINITY], |[a, b], x| {
                [a.min(x), b.max(x)]
            })
    };
    let human_met = [0, 1].map(|k| judged.iter().filter(|m| m.human_met[k]).count());
    Some(IdentifyReport {
        target: ROBOT_RUN,
        human: HUMAN_STUDY,
        human_met,
        pull_push_span_n: [span(|m| m.pull_peak_n), span(|m| m.push_peak_n)],
        tried: judged.len(),
        feasible: feasible.len(),
        met_per_part,
        runs,
        parameters,
        chosen: chosen.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::DEFAULT_PIVOT_M;

    #[test]
    fn the_design_covers_every_range_stratum_by_stratum_and_keeps_the_make_order() {
        let n = 16;
        let models = design(n, 7).unwrap();
        assert_eq!(models.len(), n);
        for (j, p) in PARAMETERS.iter().enumerate() {
            if p.key.starts_with("engage_") {
                continue; // sorted into the make order, so not one per stratum
            }
            let mut strata: Vec<usize> = models
                .iter()
                .map(|m| {
                    let u = (m.values()[j] - p.min) / (p.max - p.min);
                    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                    let k = (u * n as f64).floor() as usize;
                    k.min(n - 1)
                })
                .collect();
            strata.sort_unstable();
            assert_eq!(strata, (0..n).collect::<Vec<_>>(), "{}", p.key);
        }
        assert_eq!(design(n, 7).unwrap(), models, "seeded");
    }

    fn pivot(m: f64) -> NonNegative {
        NonNegative::new("pivot", m).unwrap()
    }

    #[test]
    fn the_assumed_model_misses_the_robot_run_and_the_report_says_where() {
        let judged = judge(
            &SocketModel::nominal(),
            pivot(DEFAULT_PIVOT_M),
            PhysicsStep::default(),
        )
        .unwrap();
        assert!(!judged.feasible);
        assert!(judged.shortfall > 0.0);
        // On the assumptions the paper's controller wedges: not seated.
        assert!(judged.runs.iter().all(|r| !r.met[0]), "{judged:?}");
        let report = report(std::slice::from_ref(&judged)).unwrap();
        assert_eq!((report.tried, report.feasible, report.runs), (1, 0, 4));
        assert_eq!(report.chosen, judged);
    }

    /// The paper's robot run, reproduced: on the default model the paper's controller,
    /// started 4° off on both axes (seeds 1–3) and aligned, seats the plug, ends below
    /// 2°, holds both plateaus within 10 % of ∓75.6 N and plugs out; the socket pulls out
    /// within one σ of Table I's mean and pushes in below its strongest push. What it
    /// misses is the stricter cap on the pull (at most the robot's own 75.6 N): by 4.4 N.
    /// From 4° the result does not depend on the step: at half of it the runs are the same
    /// (`docs/simulator-model.md`, "Converged in the step").
    #[test]
    fn the_default_model_reproduces_the_papers_robot_run() {
        let judged = judge(
            &SocketModel::default(),
            pivot(DEFAULT_PIVOT_M),
            PhysicsStep::default(),
        )
        .unwrap();
        assert_eq!(judged.runs.len(), 4);
        for r in &judged.runs {
            assert_eq!(r.met, [true; 4], "{r:?}");
            let [x, y] = r.final_deg.unwrap();
            assert!(x.abs() < 2.0 && y.abs() < 2.0, "{r:?}");
        }
        assert!((67.0..=84.2).contains(&judged.pull_peak_n), "{judged:?}");
        assert!(judged.human_met[1], "{judged:?}");
        let cap = HUMAN_STUDY.bounds.pull_band_n[1];
        assert!(
            (cap + 4.0..cap + 5.0).contains(&judged.pull_peak_n),
            "{judged:?}"
        );
        // At half the step the runs from 4° meet every part again, ending within 0.05° of
        // the 1 ms angles.
        let half = PhysicsStep {
            dt_s: PhysicsStep::default().dt_s / 2.0,
            ..PhysicsStep::default()
        };
        let fine = judge(&SocketModel::default(), pivot(DEFAULT_PIVOT_M), half).unwrap();
        for (r, f) in judged.runs.iter().zip(&fine.runs) {
            if r.start_deg == 0.0 {
                continue; // from aligned, see the docs
            }
            assert_eq!(f.met, [true; 4], "{f:?}");
            let ([x, y], [fx, fy]) = (r.final_deg.unwrap(), f.final_deg.unwrap());
            assert!(
                (x - fx).abs() < 0.05 && (y - fy).abs() < 0.05,
                "{r:?}\n{f:?}"
            );
        }
        // With the rotations centred on the sensor instead, the same model does not seat
        // the plug from 4° (from aligned it does: there is nothing to turn).
        let at_sensor =
            judge(&SocketModel::default(), pivot(0.16), PhysicsStep::default()).unwrap();
        assert!(
            at_sensor
                .runs
                .iter()
                .filter(|r| r.start_deg > 0.0)
                .all(|r| !r.met[0]),
            "{at_sensor:?}"
        );
    }

    #[test]
    fn refinement_is_seeded_reports_what_it_tried_and_stays_in_the_ranges() {
        let design: Vec<ModelJudgement> = design(4, 1)
            .unwrap()
            .iter()
            .map(|m| judge(m, pivot(DEFAULT_PIVOT_M), PhysicsStep::default()).unwrap())
            .collect();
        let plan = Refinement {
            starts: 2,
            rounds: 2,
            per_start: 2,
            ..Refinement::default()
        };
        let judge_all = |ms: &[SocketModel]| -> Result<Vec<ModelJudgement>, WorldError> {
            ms.iter()
                .map(|m| judge(m, pivot(DEFAULT_PIVOT_M), PhysicsStep::default()))
                .collect()
        };
        let tried = refine(&design, &plan, judge_all).unwrap();
        assert_eq!(tried.len(), 2 * 2 * 2);
        assert_eq!(refine(&design, &plan, judge_all).unwrap(), tried, "seeded");
        // Every neighbour stays in the ranges.
        for t in &tried {
            assert_eq!(SocketModel::new(*t.model.values()), Ok(t.model));
        }
    }
}
