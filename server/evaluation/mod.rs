//! The paper's robotic evaluation, reproduced on the simulator: the real control core
//! closed around the pure physics of [`crate::sim`], one control cycle at a time.
//! Pure like both: no I/O, no clock.
//!
//! * [`mod@run`] — one charge (zeroing, plug-in, dwell, plug-out) for one scenario.
//! * [`batch`] — scenarios drawn in an error envelope, and statistics over their results.
//!
//! # What the simulator measured
//!
//! 1000 trials, seed 1, CB3 at 125 Hz (`teslacharge sim batch --trials 1000 --max-angle-deg
//! 10 [--max-yaw-deg 3 --max-offset-mm 5] --mode paper,literal,improved --seed 1
//! [--ft-latency-ms 8.3]`; "exactly 10°" is `--tilt-deg 10` instead of `--max-angle-deg 10`):
//!
//! | envelope | FT link | paper | literal | improved | improved: peak \|F\| max | final angle max | contact→seated p50 / p95 | contact→end p50 / p95 |
//! |---|---|---|---|---|---|---|---|---|
//! | θx, θy each ±10° | ideal | 3.2 % | 0 % | 100 % | 85.7 N | 0.21° | 1.2 / 2.1 s | 2.0 / 3.0 s |
//! | ±10° × ±5 mm × ±3° yaw | ideal | 1.4 % | 0 % | 99.9 % | 91.8 N | 0.21° | 1.7 / 10.7 s | 2.6 / 11.6 s |
//! | tilted exactly 10° | ideal | 0 % | 0 % | 100 % | 84.8 N | 0.21° | 1.32 / 1.45 s | 2.1 / 2.5 s |
//! | θx, θy each ±10° | 8.3 ms | 0.6 % | 0 % | 100 % | 90.3 N | 0.17° | 1.2 / 1.8 s | 2.2 / 3.6 s |
//! | ±10° × ±5 mm × ±3° yaw | 8.3 ms | 0.2 % | 0 % | 100 % | 93.2 N | 0.17° | 1.7 / 11.3 s | 2.7 / 12.6 s |
//! | tilted exactly 10° | 8.3 ms | 0 % | 0 % | 100 % | 87.9 N | 0.18° | 1.33 / 1.49 s | 2.3 / 3.3 s |
//!
//! Contact→seated ends when the plug is truly at full depth with every pin in; contact→end
//! when the phase ends, once the tilt has settled as well. Both start at the first
//! attempt's contact, so a retried plug-in counts its failed attempts and back-offs,
//! which is what the full envelope's p95 measures (15 % of its trials are retried, 20 %
//! with 8.3 ms).
//!
//! The FT link's latency (`RunConfig::ft_latency_s`) is 0 by default, an ideal link; a
//! real FT-150 frame takes 8.3 ms on its 19200-baud line. The paper's z law rings against
//! the seated plug with it. Over the full envelope the improved mode failed 1 of 1 000
//! trials with an ideal link and none with 8.3 ms; seeds 2 and 3 give 100 and 100 % with
//! an ideal link, 99.9 and 100 % with 8.3 ms (before an attempt gave up on no progress
//! and could retry four times: 14 failures in those 6 000).
//!
//! These are the figures of the linearly implicit 1 ms physics step (`sim::world`,
//! "Integration"). At one in a thousand the count of the rarest failures moves with any
//! change of the step — it is the same physics, and the runs that fail are the ones that
//! balance on the edge of a wedge: before the counter-turning retry, seed 1's full
//! envelope failed 1, 4, 7 times with explicit steps of 0.2, 0.1, 0.15 ms and 1, 2, 3, 5,
//! 4 times with implicit ones of 0.2, 0.5, 1, 0.25, 0.8 ms. So the success rate is a
//! range over seeds, links and steps rather than one figure (99.9–100 % over seeds 1–3
//! and both links at the 1 ms step).

//! * **literal** never seats: its z spring balances the sleeves' resistance part-way in
//!   (the control module derives why), so every trial times out.
//! * **paper** seats an aligned plug, but from a few degrees of tilt it wedges: the nose
//!   meets the cavity wall at its tip and the mouth edge along its side, the two lateral
//!   forces nearly cancel, and the rotations that the paper drives from `F_x`, `F_y` get no
//!   signal while the moment grows (Whitney's two-point contact). It then holds −75.6 N
//!   against the wedge until the phase's time budget runs out. Both rotation signs and a
//!   pivot at the face or at the sensor were tried (all fail from 2° on both axes), and a
//!   cavity clearance of 1 or 1.5 mm instead of 0.5 mm lifts the success rate only to 5 %.
//! * **improved** turns with the torque about the face and slides with the lateral force
//!   (a remote-centre compliance), slows insertion while wedged, slides away from an
//!   off-centre push and spirals when it has missed the chamfer; a failed plug-in backs
//!   off and tries again, up to four times, giving up an attempt that has stopped going
//!   deeper for 3 s; after a search it ramps back to the reference force;
//!   it arrives slowly at the latch and ends only once the tilt torque has settled.
//!   What it overcame last: a face beside the mouth by more than the chamfer takes
//!   up, tilted, rests its rim on the chamfer at one side; the push on the rim turns the
//!   tilt compliance the wrong way (7° → 12–15°) and the plug wedges. The retry therefore
//!   turns back to the estimate's orientation and keeps only the sideways slide (62
//!   failed first attempts of 1 000: 19 recovered when the retry kept the turn, 61 now).
//!   From the estimate again, a second retry repeats the first; it turns past the
//!   estimate instead, against the turn that failed, by at most 5°
//!   (`control::motion::MAX_COUNTER_TURN_RAD`: over seeds 1–3 with and without latency,
//!   30 failures in 6 000 became 16).
//!   With a real link's latency the yaw rang once the pins were in their sleeves; it
//!   now yields more slowly there (`control::plug`).
//!   At exactly 10° of tilt it seats 1.32 s after contact at the median, 1.45 s at the
//!   95th percentile: the time went to turning out of the first wedge, so once the nose is
//!   inside the cavity the tilt yields twice as fast (`control::plug`, `INSIDE_TILT`;
//!   everywhere, that turned the wrong way more often at the mouth: full envelope 0 → 7
//!   failures in 1 000). Not reached yet: within 1.5 s towards the inlet's flat (θx ≈
//!   +10°, 2.9 s), where the nose wedges between the flat and the opposite wall.
//!   A wedge the compliance cannot undo used to hold the reference force until the
//!   phase's 10 s budget ran out; an attempt now gives up once it has not gone 1 mm
//!   deeper for 3 s (`control::plug`, `NO_PROGRESS`), so four retries cost less than two
//!   did (full envelope, seeds 1–3, both links: failures 14 → 2 in 6 000,
//!   contact→seated p95 15.6 → 10.7 s).

pub mod batch;
pub mod run;

pub use run::{FailureReason, PhaseReport, RunConfig, RunResult, Scenario, TraceRow, run};
