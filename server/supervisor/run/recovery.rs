//! Recovery after a plug-in or a session that went wrong: backing off and turning to
//! retry a failed plug-in, backing out after a controller fault, and taking the plug out
//! of the last car's socket before the next car. Each move watches the force, and a move
//! that fails locks the station (the plug may be in the car).

use tokio::sync::mpsc;

use super::super::plug::{PhaseError, PhaseLoop};
use super::super::station::Control;
use super::failure::BackOut;
use super::*;
use crate::control::motion::{MoveLimits, YieldLimits, back_off_pose, retry_pose};

/// How long the arm may take to give way to a load it was left holding before a
/// recovery's plug-out (s): at the 10 mm/s cap, 20 mm of travel, far more than the arm's
/// own give under the 120 N limit (about 11 mm).
const GIVE_WAY_TIMEOUT_S: f64 = 5.0;

impl StationTask {
    /// After a session that ended early (a fault, an e-stop, an acknowledged lock) the
    /// plug may still be in, or at, the last car's socket: if the charger is less than
    /// [`RECOVERY_CLEARANCE_M`] in front of that socket's estimated mouth, take it out with
    /// the impedance plug-out — the same force-controlled law as at the end of a charge —
    /// and retract, before a new car is served.
    pub(super) async fn clear_of(
        &self,
        rig: &Rig,
        session: SessionId,
        previous: &Pose<Base, Socket>,
        config: ControllerConfig,
        sequence: &mut i32,
    ) -> Result<(), End> {
        // Not the session's own motion (the last car's plug, before this one's): its cycles
        // are not published, so the clock is moot.
        let phases = self.phases(rig, *previous, 0.0, session);
        let tcp = crate::drivers::ur::tcp_pose_from_rtde(&rig.rtde.latest().tcp_pose_base)
            .ok_or_else(|| End::failed(Failure::BadRobotState))?;
        if phases.geometry.depth_m(&tcp) < -RECOVERY_CLEARANCE_M {
            return Ok(());
        }
        tracing::info!(station = %self.config.id, "the charger is at the last car's socket: plugging out before the next car");
        let failed = |e| End::failed_locked(Failure::Recovery(e));
        // No zeroing here: the plug may be touching the car. The last zero, taken in free
        // air before that car, still holds; the driver is given it again, since it may be
        // a new one (a lost link reconnects every driver, and a new one starts unzeroed:
        // its raw offsets then read as a side force on the plug). Nothing leaves under load.
        let last_zero = *self
            .last_zero
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(offset) = last_zero {
            rig.ft
                .restore_zero(offset)
                .await
                .map_err(|e| failed(PhaseError::Ft(e)))?;
        }
        self.no_load(rig, None).await?;
        self.script_running(rig, true).await?;
        // The arm is still: a stream stale for a moment (a driver that has just
        // connected, a busy machine) is waited for, as zeroing does, before it moves.
        self.fresh_reading(rig, "taking the plug out of the last car")
            .await
            .map_err(failed)?;
        // A session that stopped against a stuck plug (a back-off that met its force
        // limit) leaves the arm pulling on it with more than the limit: the plug-out's
        // first reading would fault. The arm gives way first; at once if it holds less.
        let limits = &config.limits;
        let relief = YieldLimits::half_of(limits.max_force_n.get(), limits.max_torque_nm.get());
        phases
            .give_way(
                &relief,
                limits.max_force_n.get(),
                GIVE_WAY_TIMEOUT_S,
                sequence,
                |_| {},
            )
            .await
            .map_err(failed)?;
        phases
            .run(config, Phase::PlugOut, sequence, |_| {})
            .await
            .map_err(failed)?;
        let retract = start_pose(previous, RETRACT_STANDOFF_M);
        phases
            .move_to(
                &retract,
                &MoveLimits::default(),
                self.config.limits.move_timeout_s,
                MOVE_FORCE_LIMIT_N,
                sequence,
                |_| {},
            )
            .await
            .map_err(failed)
    }

    /// Waits for a fresh FT reading, trying again after a stale spell as zeroing does
    /// (`ZERO_ATTEMPTS`, `ZERO_RETRY_AFTER`), before anything moves; `before` says what
    /// waits, for the log ("before …").
    async fn fresh_reading(&self, rig: &Rig, before: &str) -> Result<(), PhaseError> {
        let mut attempt = 1;
        loop {
            match rig.ft.latest_within(FT_GRACE).await {
                Ok(_) => return Ok(()),
                Err(FtError::Device(fault @ DeviceFault::Stale { .. }))
                    if attempt < ZERO_ATTEMPTS =>
                {
                    tracing::warn!(station = %self.config.id, attempt,
                        "before {before}: {fault}; waiting");
                    tokio::time::sleep(ZERO_RETRY_AFTER).await;
                    attempt += 1;
                }
                Err(e) => return Err(PhaseError::Ft(e)),
            }
        }
    }

    /// Between plug-in attempts: straight back out along the charger's axis to the
    /// pre-insertion standoff (the plug may still be in the mouth; the force limit is the
    /// controller's, since it was pressing), then in free air to the orientation the
    /// attempt's `turn` says (the estimate's on the first retry, against the failed turn
    /// after that), keeping the sideways position the compliance found
    /// (`control::motion`). The station's controls are watched throughout; a stop lets
    /// the moves finish, so the arm ends in free air. A move that fails ends the session
    /// like a failed plug-in.
    pub(super) async fn retry_plug_in(
        &self,
        rig: &Rig,
        phases: &PhaseLoop<'_>,
        ctx: &mut Ctx,
        controls: &mut mpsc::Receiver<Control>,
        &FailedAttempt { error, turn }: &FailedAttempt<'_>,
    ) -> Result<(), End> {
        let estimate = &phases.geometry.estimated_socket;
        let id = ctx.id;
        let limits = &self.config.limits;
        let failed = |step, then| {
            End::failed_locked(Failure::Retry {
                error: error.clone(),
                step,
                then,
            })
        };
        self.race(ctx, controls, false, async |seq: &mut i32| {
            // After a stale spell the sensor must speak again before the arm moves.
            self.fresh_reading(rig, "backing off to try the plug-in again")
                .await
                .map_err(|e| failed("Waiting for the sensor", e))?;
            self.script_running(rig, true).await?;
            let tcp = phases
                .tcp_now()
                .map_err(|e| failed("Reading the arm's pose", e))?;
            let back = back_off_pose(&tcp, estimate, PRE_INSERTION_STANDOFF_M);
            let publish = |sample: &TelemetrySample| self.publish(id, sample);
            phases
                .move_to(
                    &back,
                    &MoveLimits::default(),
                    limits.move_timeout_s,
                    limits.max_force_n,
                    seq,
                    publish,
                )
                .await
                .map_err(|e| failed("Backing off", e))?;
            let again = retry_pose(&back, estimate, PRE_INSERTION_STANDOFF_M, turn);
            phases
                .move_to(
                    &again,
                    &MoveLimits::default(),
                    limits.move_timeout_s,
                    MOVE_FORCE_LIMIT_N,
                    seq,
                    publish,
                )
                .await
                .map_err(|e| failed("Turning to the retry's orientation", e))
        })
        .await?
        .ok_or_else(never_stopped)
    }

    /// A plug-in phase failed. After a controller fault (force, torque, time budget) the
    /// arm still answers: back out to the pre-insertion pose, watching the force; the
    /// station is locked only if that fails too. After a link, sensor or robot fault the
    /// plug may be in the car and the arm cannot be trusted to move: lock. (In the
    /// improved mode, with attempts left, a stale spell is retried first, once the sensor
    /// speaks again: `retryable`.)
    pub(super) async fn after_plug_fault(
        &self,
        rig: &Rig,
        phases: &PhaseLoop<'_>,
        pre_insertion: &Pose<Base, Charger>,
        ctx: &mut Ctx,
        error: PhaseError,
    ) -> End {
        if !matches!(error, PhaseError::Control(_)) {
            return fault(error, true);
        }
        // The plug may be in the mouth: nothing leaves under load (nothing was enabled
        // yet; the gate says so before the arm moves).
        if let Err(end) = self.no_load(rig, None).await {
            return end;
        }
        let id = ctx.id;
        if let Err(e) = rig.ur.ensure_control_script(&rig.rtde, DEVICE_BOUND).await {
            tracing::warn!(session = %id, "cannot restart the control script to back out: {e}");
            return End::failed_locked(Failure::PlugIn {
                error,
                back_out: BackOut::NoScript(e),
            });
        }
        let backed_out = phases
            .move_to(
                pre_insertion,
                &MoveLimits::default(),
                self.config.limits.move_timeout_s,
                self.config.limits.max_force_n,
                &mut ctx.sequence,
                |sample| self.publish(id, sample),
            )
            .await;
        match backed_out {
            Ok(()) => End::failed(Failure::PlugIn {
                error,
                back_out: BackOut::Done,
            }),
            Err(e) => End::failed_locked(Failure::PlugIn {
                error,
                back_out: BackOut::Failed(e),
            }),
        }
    }
}
