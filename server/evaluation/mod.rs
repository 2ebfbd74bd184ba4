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
//! [--ft-latency-ms 8.3]`):
//!
//! | envelope | FT link | paper | literal | improved | improved: peak \|F\| max | final angle max | contact→seated p95 |
//! |---|---|---|---|---|---|---|---|
//! | θx, θy each ±10° | ideal | 3.2 % | 0 % | 100 % | 96.6 N | 0.23° | 3.38 s |
//! | ±10° × ±5 mm × ±3° yaw | ideal | 1.4 % | 0 % | 94.7 % | 99.8 N | 0.23° | 5.36 s |
//! | θx, θy each ±10° | 8.3 ms | 2.2 % | – | 99.2 % | 103.3 N | 0.19° | 4.24 s |
//! | ±10° × ±5 mm × ±3° yaw | 8.3 ms | – | – | 87.4 % | 109.7 N | 0.19° | 6.10 s |
//!
//! The FT link's latency (`RunConfig::ft_latency_s`) is 0 by default, an ideal link; a
//! real FT-150 frame takes 8.3 ms on its 19200-baud line, and both modes are sensitive
//! to it: the paper's z law rings against the seated plug (seating takes 1.5× as long),
//! and the improved mode's failures and peaks grow. Making the improved mode robust to
//! the real link (and then making that the default) is the next step.
//!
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
//!   off and tries again, twice; after a search it ramps back to the reference force;
//!   it arrives slowly at the latch and ends only once the tilt torque has settled.
//!   Its failures (all phase timeouts) are tilts above about 6° combined with offsets
//!   beyond the chamfer's 3.5 mm: the rim rests on the chamfer on the plug's trailing
//!   side, the torque about the face then turns the face to lie on the chamfer — tilt
//!   grows to 12–15° — and the plug wedges about 7 mm in with too little torque left to
//!   turn it back. Settling costs time: at 10° contact-to-seated is about 2–3 s, against
//!   1.0–1.3 s when the phase ended about 1° from aligned.

pub mod batch;
pub mod run;

pub use run::{FailureReason, PhaseReport, RunConfig, RunResult, Scenario, TraceRow, run};
