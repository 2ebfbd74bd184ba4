//! The session's walk through its states, from `preparing` to `retracting`: what each
//! stage does on the robot, in order, and the result to store. Faults at each stage end
//! the session as `End` says; recovery from a failed plug-in is in `recovery`.

use super::failure::RobotStepError;
use super::*;
use crate::drivers::ur::dashboard::{DashboardError, RefusalKind};

impl StationTask {
    /// The session's stages, from `preparing` to `retracting`; the result to store.
    pub(super) async fn session(
        &mut self,
        order: &Order,
        ctx: &mut Ctx,
        controls: &mut mpsc::Receiver<Control>,
    ) -> Result<serde_json::Value, End> {
        self.enter(ctx, SessionState::Preparing).await?;
        if self.rig.as_ref().is_none_or(Rig::is_dead) {
            if let Some(rig) = self.rig.take() {
                rig.close().await;
            }
            self.connect()
                .await
                .map_err(|e| End::failed(Failure::StationUnavailable(Some(e))))?;
        }
        let config = self.controller_config().await?;
        let previous = self.last_estimate;
        let sim = order.sim.unwrap_or_default();
        let this = &*self;
        let Some(rig) = this.rig.as_ref() else {
            return Err(End::failed(Failure::StationUnavailable(None)));
        };
        let estimate = order.socket_estimate;
        let t0_s = rig.rtde.latest().controller_time_s;
        let phases = this.phases(rig, estimate, t0_s, ctx.id);
        let id = ctx.id;
        let publish = |sample: &TelemetrySample| this.publish(id, sample);

        // Preparing: power, brakes, the control script, the car, the zero.
        let prepared = this
            .race(ctx, controls, true, async |seq: &mut i32| {
                this.prepare(rig, id, &estimate, &sim, previous.as_ref(), config, seq)
                    .await
            })
            .await?;
        if prepared.is_none() || ctx.stop_requested {
            return Err(End::StoppedEarly);
        }

        // Approaching: in front of the estimated mouth.
        self.enter(ctx, SessionState::Approaching).await?;
        let pre_insertion = start_pose(&estimate, PRE_INSERTION_STANDOFF_M);
        let approached = this
            .free_air_move(
                ctx,
                controls,
                rig,
                phases.at(SessionState::Approaching),
                &pre_insertion,
                true,
            )
            .await?;
        if approached.is_none() || ctx.stop_requested {
            ctx.sequence = ctx.sequence.wrapping_add(1);
            let _ = rig
                .rtde
                .send_stop(ctx.sequence, LoopOptions::default().stop_decel_m_s2)
                .await;
            return Err(End::StoppedEarly);
        }

        // Plugging in: the impedance phase, and in the improved mode a bounded retry.
        self.enter(ctx, SessionState::PluggingIn).await?;
        let retries = if config.mode == Mode::Improved {
            this.config.limits.plug_in_retries
        } else {
            0
        };
        let mut attempts = 1;
        let plug_in = loop {
            let plugging_in = phases.at(SessionState::PluggingIn);
            let outcome = this
                .race(ctx, controls, false, async |seq: &mut i32| {
                    this.script_running(rig, false).await?;
                    Ok(plugging_in.run(config, Phase::PlugIn, seq, publish).await)
                })
                .await?;
            match outcome {
                Some(Ok(summary)) => break summary,
                Some(Err(e)) if attempts <= retries && retryable(&e) && !ctx.stop_requested => {
                    tracing::info!(
                        session = %id,
                        attempt = attempts,
                        "plug-in failed ({e}); backing off to try again"
                    );
                    let failed = FailedAttempt {
                        error: &e,
                        turn: RetryTurn::for_retry(attempts),
                    };
                    self.retry_plug_in(rig, &plugging_in, ctx, controls, &failed)
                        .await?;
                    if ctx.stop_requested {
                        return Err(End::StoppedEarly);
                    }
                    attempts += 1;
                }
                Some(Err(e)) => {
                    return Err(self
                        .after_plug_fault(rig, &plugging_in, &pre_insertion, ctx, e)
                        .await);
                }
                None => return Err(never_stopped()),
            }
        };
        let plug_in_truth = this.sim.as_ref().map(|sim| sim.socket_from_tcp());

        // Charging: the EVSE charges the car until the target, the car, a stop, the
        // station's maximum or a fault ends it (`charging`); a stop during plug-in ends it
        // before it begins.
        self.enter(ctx, SessionState::Charging).await?;
        let charged = if ctx.stop_requested {
            None
        } else {
            Some(
                this.charge(
                    ctx,
                    controls,
                    rig,
                    order.target,
                    order.session.id_tag.clone(),
                )
                .await?,
            )
        };
        // Nothing leaves under load: the contactor open and no current, or no plug-out.
        let id = ctx.id;
        let last_poll = this
            .race(ctx, controls, false, async |_seq: &mut i32| {
                this.no_load(rig, Some(id)).await
            })
            .await?
            .ok_or_else(never_stopped)?;
        let final_wh = last_poll.meter.map(|m| m.energy_wh);
        if let (Some(network), Some(charging::Charged::Report(report))) = (&this.network, &charged)
            && report.told_network
        {
            network.tell(NetworkEvent::ChargeEnded {
                session: id,
                meter_stop_wh: final_wh,
                at_ms: now_ms(),
                end: report.network_end(),
            });
        }

        // Plugging out.
        self.enter(ctx, SessionState::PluggingOut).await?;
        let plug_out = this
            .race(ctx, controls, false, async |seq: &mut i32| {
                this.script_running(rig, true).await?;
                phases
                    .at(SessionState::PluggingOut)
                    .run(config, Phase::PlugOut, seq, publish)
                    .await
                    .map_err(|e| fault(e, true))
            })
            .await?
            .ok_or_else(never_stopped)?;

        // Retracting: back to where the arm waits between cars.
        self.enter(ctx, SessionState::Retracting).await?;
        let retract = start_pose(&estimate, RETRACT_STANDOFF_M);
        this.free_air_move(
            ctx,
            controls,
            rig,
            phases.at(SessionState::Retracting),
            &retract,
            false,
        )
        .await?;

        let charging = match charged {
            Some(charging::Charged::NotDetected(cp)) => {
                return Err(End::failed(Failure::PlugNotDetected(cp)));
            }
            Some(charging::Charged::NotAuthorized(status)) => {
                return Err(End::failed(Failure::NotAuthorized(status)));
            }
            Some(charging::Charged::Report(mut report)) => {
                // The register and the car as the contactor opened (nothing flowed since).
                if let (Some(wh), Some(start)) = (final_wh, report.start_wh) {
                    report.energy_wh = wh.saturating_sub(start);
                }
                report.soc_end_pct = this.sim.as_ref().and_then(|s| s.charging_truth().soc_pct);
                Some(report)
            }
            None => None,
        };
        Ok(result_json(
            &plug_in,
            attempts,
            plug_in_truth.as_ref(),
            &plug_out,
            charging.as_ref(),
        ))
    }

    /// A free-space move (approaching, retracting) to `target`, its cycles published,
    /// raced against the controls (`ends_on_stop`: a stop ends it, `Ok(None)`). A fault
    /// fails the session without a lock: the plug is not in the car.
    async fn free_air_move(
        &self,
        ctx: &mut Ctx,
        controls: &mut mpsc::Receiver<Control>,
        rig: &Rig,
        phases: PhaseLoop<'_>,
        target: &Pose<Base, Charger>,
        ends_on_stop: bool,
    ) -> Result<Option<()>, End> {
        let id = ctx.id;
        let move_timeout_s = self.config.limits.move_timeout_s;
        self.race(ctx, controls, ends_on_stop, async |seq: &mut i32| {
            self.script_running(rig, false).await?;
            phases
                .move_to(
                    target,
                    &MoveLimits::default(),
                    move_timeout_s,
                    MOVE_FORCE_LIMIT_N,
                    seq,
                    |sample| self.publish(id, sample),
                )
                .await
                .map_err(|e| fault(e, false))
        })
        .await
    }

    /// Preparing: the robot powered with brakes released and the control script
    /// running, the arm clear of the last car, the simulated car parked, the sensor
    /// zeroed in free air.
    #[allow(clippy::too_many_arguments)] // the session's parts, each named
    async fn prepare(
        &self,
        rig: &Rig,
        id: SessionId,
        estimate: &Pose<Base, Socket>,
        sim: &SimScenario,
        previous: Option<&Pose<Base, Socket>>,
        config: ControllerConfig,
        sequence: &mut i32,
    ) -> Result<(), End> {
        let robot = |step, error| End::failed(Failure::Robot { step, error });
        let unavailable = |step| move |e| robot(step, RobotStepError::Dashboard(e));
        let mut dashboard = timeout(DEVICE_BOUND, rig.ur.dashboard())
            .await
            .map_err(|_| robot("The dashboard server", RobotStepError::DashboardTimeout))?
            .map_err(unavailable("The dashboard server"))?;
        let state = rig.rtde.latest();
        if state.is_protective_stopped() {
            // The stop was reported by the session it ended; a new car starts afresh. The
            // controller refuses this for 5 s after the stop: waited out, bounded.
            let deadline = Instant::now() + PROTECTIVE_UNLOCK_WAIT;
            let mut waiting = false;
            loop {
                match dashboard.unlock_protective_stop().await {
                    Err(DashboardError::Refused {
                        kind: RefusalKind::UnlockTooEarly,
                        ..
                    }) if Instant::now() + PROTECTIVE_UNLOCK_RETRY < deadline => {
                        if !waiting {
                            tracing::info!(station = %self.config.id, session = %id,
                                "the protective stop cannot be unlocked for 5 s after it; waiting");
                            waiting = true;
                        }
                        tokio::time::sleep(PROTECTIVE_UNLOCK_RETRY).await;
                    }
                    result => {
                        result.map_err(unavailable("Clearing the protective stop"))?;
                        break;
                    }
                }
            }
        }
        let mode = dashboard
            .robot_mode()
            .await
            .map_err(unavailable("Reading the robot mode"))?;
        if mode != RobotMode::Running {
            dashboard
                .power_on()
                .await
                .map_err(unavailable("Powering on"))?;
            dashboard
                .brake_release()
                .await
                .map_err(unavailable("Releasing the brakes"))?;
            dashboard
                .wait_for_robot_mode(RobotMode::Running, DEVICE_BOUND, Duration::from_millis(50))
                .await
                .map_err(unavailable("Waiting for the robot to run"))?;
        }
        rig.ur
            .ensure_control_script(&rig.rtde, DEVICE_BOUND)
            .await
            .map_err(|e| robot("Starting the control script", RobotStepError::Script(e)))?;
        if let Some(previous) = previous {
            self.clear_of(rig, id, previous, config, sequence).await?;
        }
        // Nothing charges until the plug is seated and the EVSE sees the car.
        rig.evse
            .disable()
            .await
            .map_err(|e| End::failed(Failure::Evse(e)))?;
        if let Some(station) = &self.sim {
            station
                .park(estimate, &sim.scenario, &sim.car)
                .await
                .map_err(|e| End::failed(Failure::BayNotClear(e)))?;
        }
        self.zero_in_free_air(rig, id).await
    }

    /// Zeroes the sensor, trying again after a stale spell: zeroing in free air moves
    /// nothing, so a stream that stalled for a moment (a busy machine) costs a retry, not
    /// the session — and, a moment later, every queued session behind it, which met the
    /// same stall. Any other fault, or the last attempt's, fails the session.
    async fn zero_in_free_air(&self, rig: &Rig, id: SessionId) -> Result<(), End> {
        let mut attempt = 1;
        loop {
            match rig.ft.zero().await {
                Ok(offset) => {
                    *self
                        .last_zero
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(offset);
                    return Ok(());
                }
                Err(FtError::Device(fault @ DeviceFault::Stale { .. }))
                    if attempt < ZERO_ATTEMPTS =>
                {
                    tracing::warn!(
                        station = %self.config.id, session = %id, attempt,
                        "zeroing the sensor: {fault}; trying again"
                    );
                    tokio::time::sleep(ZERO_RETRY_AFTER).await;
                    attempt += 1;
                }
                Err(e) => return Err(End::failed(Failure::Zeroing(e))),
            }
        }
    }
}
