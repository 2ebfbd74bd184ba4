//! Many simulated charges: scenarios drawn uniformly in an error envelope from one seed,
//! and the statistics over their results (`teslacharge sim batch`). Running them (on
//! all cores) is the caller's business; this module only draws (a spread's models are
//! judged by pushing and pulling their sockets straight, [`draw_model`]) and summarises,
//! so the same seed always means the same trials.

use std::collections::BTreeMap;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::identify::{PLAUSIBLE_SOCKET, Strokes};
use super::run::RunResult;
use crate::bay::Scenario;
use crate::control::Mode;
use crate::frames::angles_for_tilt_deg;
use crate::sim::model::SocketModel;
use crate::sim::world::{PhysicsStep, WorldError};
use crate::stats::percentile;

/// The camera's error envelope: every error is drawn uniformly in `±max`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Envelope {
    /// θx and θy, each (deg).
    pub max_angle_deg: f64,
    /// When set, every trial is tilted by exactly this (deg) — the angle between `z_c`
    /// and `z_s` — in a direction drawn uniformly, instead of θx, θy each in
    /// `±max_angle_deg`: the way to measure "at 10°" in every direction at once.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tilt_deg: Option<f64>,
    /// Yaw (deg).
    pub max_yaw_deg: f64,
    /// Lateral offset, x and y each (mm).
    pub max_offset_mm: f64,
}

/// `n` scenarios drawn from `seed`: trial `i` is the same whatever `n` is.
#[must_use]
pub fn draw_scenarios(n: usize, envelope: &Envelope, seed: u64) -> Vec<Scenario> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = |max: f64| {
        if max > 0.0 {
            rng.random_range(-max..=max)
        } else {
            0.0
        }
    };
    (0..n)
        .map(|i| {
            // Drawn in this order, per trial, so that a trial is the same whatever `n` is.
            let (angle_x_deg, angle_y_deg) = match envelope.tilt_deg {
                Some(tilt_deg) => angles_for_tilt_deg(tilt_deg, uniform(180.0).to_radians()),
                None => (
                    uniform(envelope.max_angle_deg),
                    uniform(envelope.max_angle_deg),
                ),
            };
            Scenario {
                angle_x_deg,
                angle_y_deg,
                yaw_deg: uniform(envelope.max_yaw_deg),
                offset_mm: [
                    uniform(envelope.max_offset_mm),
                    uniform(envelope.max_offset_mm),
                ],
                // Each trial's sensor noise has its own seed, derived from the batch's.
                seed: seed
                    .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                    .wrapping_add(i as u64),
            }
        })
        .collect()
}

/// How `sim batch --model-spread` draws each trial's physical model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelDraw {
    /// Every parameter uniformly in its range, and the socket this makes kept only when
    /// pushed and pulled straight it is one that Table I's people could have plugged
    /// and unplugged ([`PLAUSIBLE_SOCKET`]); otherwise the trial draws again.
    Plausible,
    /// Every parameter uniformly in its range, each independently of the others,
    /// whatever the socket then takes to plug and unplug (up to about 250 N to pull out).
    Independent,
}

/// One trial's drawn model, its straight strokes, and how many models were drawn to
/// find it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DrawnModel {
    /// The model (a model file is its `key = value` lines).
    pub model: SocketModel,
    /// Its socket pushed and pulled straight at a human's pace.
    pub strokes: Strokes,
    /// Models drawn for this trial, this one included (1 for [`ModelDraw::Independent`]).
    pub candidates: usize,
}

/// How many models a trial may draw before [`ModelDraw::Plausible`] gives up. About a
/// third of the draws are plausible, so this is never reached by chance; it bounds the
/// loop should a range change make plausible sockets impossible.
pub const MAX_CANDIDATES: usize = 10_000;

/// Why a trial's model could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum DrawError {
    /// A drawn model's world could not be built.
    #[error("trial {trial}: {source}")]
    World {
        /// The trial.
        trial: usize,
        /// Why.
        source: WorldError,
    },
    /// No plausible socket in [`MAX_CANDIDATES`] draws.
    #[error(
        "trial {trial}: none of {MAX_CANDIDATES} models drawn in the ranges is a plausible \
         socket (pulled straight {:.1}..{:.1} N, pushed at most {:.1} N)",
        PLAUSIBLE_SOCKET.pull_band_n[0],
        PLAUSIBLE_SOCKET.pull_band_n[1],
        PLAUSIBLE_SOCKET.push_max_n
    )]
    NonePlausible {
        /// The trial.
        trial: usize,
    },
}

/// Trial `trial`'s physical model for a batch of `seed` (`sim batch --model-spread`):
/// the same whatever the batch's count, and independent of its scenario's draw. The
/// plausible draw tries the same sequence of models as the independent one and keeps
/// the first plausible one, so where the independent draw's model is plausible, both
/// draws give the trial that model. Pure; the CLI draws the trials on all cores.
///
/// # Errors
/// [`DrawError`] when a drawn model's world cannot be built, or no plausible one is
/// found.
pub fn draw_model(trial: usize, seed: u64, rule: ModelDraw) -> Result<DrawnModel, DrawError> {
    // One generator per trial, so that trial i does not depend on n.
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed.wrapping_mul(0xD1B5_4A32_D192_ED03)
            .wrapping_add(trial as u64)
            .rotate_left(17),
    );
    let limit = match rule {
        ModelDraw::Plausible => MAX_CANDIDATES,
        ModelDraw::Independent => 1,
    };
    for candidates in 1..=limit {
        let model = SocketModel::drawn(&mut rng);
        // At the simulator's default step, whatever step the batch runs at, so that a
        // batch at half the step runs on the same sockets.
        let strokes = Strokes::of(&model, PLAUSIBLE_SOCKET.speed_m_s, PhysicsStep::default())
            .map_err(|source| DrawError::World { trial, source })?;
        if rule == ModelDraw::Independent || strokes.within(&PLAUSIBLE_SOCKET) {
            return Ok(DrawnModel {
                model,
                strokes,
                candidates,
            });
        }
    }
    Err(DrawError::NonePlausible { trial })
}

/// The models of trials `0..n`, one after the other ([`draw_model`]).
///
/// # Errors
/// As [`draw_model`].
pub fn draw_models(n: usize, seed: u64, rule: ModelDraw) -> Result<Vec<DrawnModel>, DrawError> {
    (0..n).map(|i| draw_model(i, seed, rule)).collect()
}

/// Median, 95th percentile and maximum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median.
    pub p50: f64,
    /// 95th percentile (linear interpolation).
    pub p95: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    fn of(values: &[f64]) -> Option<Self> {
        Some(Self {
            p50: percentile(values, 50.0)?,
            p95: percentile(values, 95.0)?,
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }
}

/// What a batch of trials came to (`teslacharge sim batch --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BatchSummary {
    /// The controller mode.
    pub mode: Mode,
    /// The envelope the scenarios were drawn in.
    pub envelope: Envelope,
    /// Number of trials.
    pub trials: usize,
    /// Trials that plugged in and out.
    pub successes: usize,
    /// `successes / trials`.
    pub success_rate: f64,
    /// Failure reasons with their counts.
    pub failures: BTreeMap<&'static str, usize>,
    /// Largest measured |F| of each trial, over its whole run (N).
    pub peak_force_n: Option<Spread>,
    /// Plug-in durations of the successful trials (s).
    pub plug_in_duration_s: Option<Spread>,
    /// First contact to truly seated (full depth, every pin in), successful trials (s).
    pub contact_to_seated_s: Option<Spread>,
    /// First contact to the end of plug-in (seated and the tilt settled), successful
    /// trials (s).
    pub contact_to_end_s: Option<Spread>,
    /// Plug-out durations of the successful trials (s).
    pub plug_out_duration_s: Option<Spread>,
    /// Largest of |θx|, |θy| at the end of plug-in, successful trials (deg).
    pub final_angle_error_deg: Option<Spread>,
    /// Simulated time over all trials (s).
    pub sim_time_s: f64,
    /// Each trial ran on its own physical model, drawn in the plausible ranges.
    pub model_spread: bool,
    /// How the models were drawn, when they were spread.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_draw: Option<ModelDraw>,
    /// Models drawn to find the trials' ones (the trials' count for the independent
    /// draw; for the plausible one, how many it drew and judged).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub models_drawn: Option<usize>,
    /// Every failed trial, in the trials' order, to rerun one with `sim run` (with
    /// `--model` too when the batch spread the models).
    pub failed_trials: Vec<FailedTrial>,
    /// How fast the batch ran, when it was timed (the command times it; this module has
    /// no clock).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub throughput: Option<Throughput>,
}

/// How fast a batch simulated: its simulated time over the wall time it took on its
/// threads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Throughput {
    /// Wall time of the mode's trials (s).
    pub wall_s: f64,
    /// Threads the trials ran on.
    pub threads: usize,
    /// `sim_time_s / (wall_s · threads)`: simulated seconds per second of one core.
    pub real_time_per_core: f64,
}

impl Throughput {
    /// The figure of `sim_time_s` simulated in `wall_s` on `threads` threads.
    #[must_use]
    #[allow(clippy::cast_precision_loss)] // thread counts are tiny
    pub fn new(sim_time_s: f64, wall_s: f64, threads: usize) -> Self {
        Self {
            wall_s,
            threads,
            real_time_per_core: sim_time_s / (wall_s * threads.max(1) as f64),
        }
    }
}

/// A failed trial: which one, its scenario (the `sim run` flags), and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FailedTrial {
    /// Its index in the batch.
    pub trial: usize,
    /// Its scenario.
    pub scenario: Scenario,
    /// Why it failed.
    pub reason: &'static str,
    /// Its physical model, when the batch spread the models (`{key: value}`; a model file
    /// is its `key = value` lines).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<SocketModel>,
    /// That model's socket pushed and pulled straight (N).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub strokes: Option<Strokes>,
}

/// The models a spread batch ran its trials on, in the trials' order, and how they
/// were drawn.
#[derive(Debug, Clone, Copy)]
pub struct TrialModels<'a> {
    /// The draw's rule.
    pub rule: ModelDraw,
    /// Trial i's model.
    pub drawn: &'a [DrawnModel],
}

/// Summarises the results of one mode's trials; `models`, when the batch spread them, is
/// each trial's physical model.
#[must_use]
pub fn summarize(
    mode: Mode,
    envelope: Envelope,
    results: &[RunResult],
    models: Option<TrialModels<'_>>,
) -> BatchSummary {
    let ok: Vec<&RunResult> = results.iter().filter(|r| r.success).collect();
    let mut failures = BTreeMap::new();
    for r in results {
        if let Some(reason) = r.failure {
            *failures.entry(reason.as_str()).or_insert(0) += 1;
        }
    }
    let peak: Vec<f64> = results
        .iter()
        .map(|r| {
            let out = r.plug_out.map_or(0.0, |p| p.peak_force_n);
            r.plug_in.peak_force_n.max(out)
        })
        .collect();
    let collect = |f: &dyn Fn(&RunResult) -> Option<f64>| -> Vec<f64> {
        ok.iter().filter_map(|r| f(r)).collect()
    };
    #[allow(clippy::cast_precision_loss)] // trial counts are far below 2^52
    let success_rate = if results.is_empty() {
        0.0
    } else {
        ok.len() as f64 / results.len() as f64
    };
    BatchSummary {
        mode,
        envelope,
        trials: results.len(),
        successes: ok.len(),
        success_rate,
        failures,
        peak_force_n: Spread::of(&peak),
        plug_in_duration_s: Spread::of(&collect(&|r| Some(r.plug_in.duration_s))),
        contact_to_seated_s: Spread::of(&collect(&|r| r.plug_in.contact_to_seated_s)),
        contact_to_end_s: Spread::of(&collect(&|r| r.plug_in.contact_to_end_s)),
        plug_out_duration_s: Spread::of(&collect(&|r| r.plug_out.map(|p| p.duration_s))),
        final_angle_error_deg: Spread::of(&collect(&|r| {
            r.plug_in
                .final_angle_error_deg
                .map(|a| a.x.abs().max(a.y.abs()))
        })),
        sim_time_s: results.iter().map(|r| r.sim_time_s).sum(),
        model_spread: models.is_some(),
        model_draw: models.map(|m| m.rule),
        models_drawn: models.map(|m| m.drawn.iter().map(|d| d.candidates).sum()),
        failed_trials: results
            .iter()
            .enumerate()
            .filter_map(|(trial, r)| {
                let drawn = models.and_then(|m| m.drawn.get(trial));
                r.failure.map(|f| FailedTrial {
                    trial,
                    scenario: r.scenario,
                    reason: f.as_str(),
                    model: drawn.map(|d| d.model),
                    strokes: drawn.map(|d| d.strokes),
                })
            })
            .collect(),
        throughput: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trial_s_model_is_the_same_whatever_the_count_and_the_models_differ() {
        let draw = |n, seed| draw_models(n, seed, ModelDraw::Independent).expect("drawn");
        let few = draw(4, 9);
        let many = draw(50, 9);
        assert_eq!(few[..], many[..4]);
        assert_ne!(few[0].model, few[1].model);
        assert_ne!(draw(1, 10)[0], few[0], "the seed matters");
        // Every drawn model is a valid one (in range, the pins in their make order).
        for m in &many {
            assert_eq!(SocketModel::new(*m.model.values()), Ok(m.model));
            assert_eq!(m.candidates, 1);
        }
    }

    #[test]
    fn a_plausible_draw_keeps_only_sockets_table_i_s_people_could_plug_and_unplug() {
        let independent = draw_models(40, 9, ModelDraw::Independent).expect("drawn");
        let plausible = draw_models(40, 9, ModelDraw::Plausible).expect("drawn");
        // The independent draw makes sockets outside Table I (the reason for the rule)...
        assert!(
            independent
                .iter()
                .any(|d| d.strokes.pull_n > PLAUSIBLE_SOCKET.pull_band_n[1]),
            "{independent:?}"
        );
        for (i, (ind, pl)) in independent.iter().zip(&plausible).enumerate() {
            // ...the plausible draw none, and each of its strokes is the model's own.
            assert!(pl.strokes.within(&PLAUSIBLE_SOCKET), "trial {i}: {pl:?}");
            assert_eq!(
                Strokes::of(
                    &pl.model,
                    PLAUSIBLE_SOCKET.speed_m_s,
                    PhysicsStep::default()
                )
                .expect("strokes"),
                pl.strokes
            );
            // Both start from the same model: a plausible one is kept by both.
            if ind.strokes.within(&PLAUSIBLE_SOCKET) {
                assert_eq!(ind.model, pl.model, "trial {i}");
                assert_eq!(pl.candidates, 1);
            } else {
                assert!(pl.candidates > 1, "trial {i}");
            }
        }
        // A trial's plausible model does not depend on the count either.
        assert_eq!(
            draw_models(3, 9, ModelDraw::Plausible).expect("drawn")[..],
            plausible[..3]
        );
    }

    #[test]
    fn scenarios_are_reproducible_and_inside_the_envelope() {
        let env = Envelope {
            max_angle_deg: 10.0,
            tilt_deg: None,
            max_yaw_deg: 3.0,
            max_offset_mm: 5.0,
        };
        let a = draw_scenarios(200, &env, 7);
        assert_eq!(a, draw_scenarios(200, &env, 7));
        // A longer batch starts with the same trials.
        assert_eq!(a[..50], draw_scenarios(50, &env, 7)[..]);
        assert_ne!(a, draw_scenarios(200, &env, 8));
        for s in &a {
            assert!(s.angle_x_deg.abs() <= 10.0 && s.angle_y_deg.abs() <= 10.0);
            assert!(s.yaw_deg.abs() <= 3.0);
            assert!(s.offset_mm.iter().all(|o| o.abs() <= 5.0));
        }
        // Uniform: both signs, and values near the edges.
        assert!(a.iter().any(|s| s.angle_x_deg > 8.0) && a.iter().any(|s| s.angle_x_deg < -8.0));
        let zero = Envelope {
            max_angle_deg: 0.0,
            tilt_deg: None,
            max_yaw_deg: 0.0,
            max_offset_mm: 0.0,
        };
        assert!(
            draw_scenarios(5, &zero, 1)
                .iter()
                .all(|s| s.angle_x_deg == 0.0)
        );
    }

    #[test]
    fn an_exact_tilt_is_that_tilt_in_every_direction() {
        use crate::frames::orientation_from_angles;
        use nalgebra::Vector3;
        let env = Envelope {
            max_angle_deg: 0.0,
            tilt_deg: Some(10.0),
            max_yaw_deg: 3.0,
            max_offset_mm: 5.0,
        };
        let a = draw_scenarios(400, &env, 3);
        assert_eq!(a[..40], draw_scenarios(40, &env, 3)[..]);
        let mut quadrants = [0_usize; 4];
        for s in &a {
            let q = orientation_from_angles(
                s.angle_x_deg.to_radians(),
                s.angle_y_deg.to_radians(),
                0.0,
            );
            let tilt_deg = (q * Vector3::z()).angle(&Vector3::z()).to_degrees();
            assert!(
                (tilt_deg - 10.0).abs() < 1e-9,
                "{s:?} is tilted {tilt_deg}°"
            );
            quadrants[usize::from(s.angle_x_deg < 0.0) + 2 * usize::from(s.angle_y_deg < 0.0)] += 1;
            // The other errors are drawn as before.
            assert!(s.yaw_deg.abs() <= 3.0 && s.offset_mm.iter().all(|o| o.abs() <= 5.0));
        }
        // Uniform in direction: each quadrant holds about a quarter.
        assert!(
            quadrants.iter().all(|&n| (70..=130).contains(&n)),
            "{quadrants:?}"
        );
    }
}
