//! Charging, for real: the plug is seated, the EVSE must see the car on its control
//! pilot, then it is enabled, the car asks (C), energy flows, and the charge ends — at the
//! session's target, when the car stops asking, on a stop, at the station's maximum, or
//! on a fault. Whatever ends it, the plug comes out only after [`StationTask::no_load`]
//! has seen the contactor open and no current flowing.
//!
//! Decisions where the issue is silent:
//! * The EVSE must see the car (CP B, C or D) within [`CP_SEEN_WITHIN`] of the plug
//!   seating; a plug seated but not seen fails the session (`plug_not_detected`) after
//!   the plug is taken out (nothing was ever enabled).
//! * A car that is seen but never asks within [`CAR_ASKS_WITHIN`] ends the charge as a
//!   fault (`car_never_asked`); real cars take a second or a few to wake their charger.
//! * A charge that ends on the EVSE's side (CP E or F, the meter lost, the pilot lost,
//!   the EVSE's link) is a fault of the charge, not of the session: the plug comes out
//!   and the session completes, its result saying `"ended": "fault"` with the reason.
//!   The robot losing its hold (its link, a stop) fails the session and locks the
//!   station, as before, after charging is disabled.
//! * The current asked for is [`CHARGE_CURRENT_A`]; the EVSE offers the least of that,
//!   its supply and its cable.

use std::time::Duration;

use serde::Serialize;
use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::super::station::{ChargeTarget, Control, LiveCharging};
use super::*;
use crate::devices::CpState;
use crate::drivers::evse::{EvseError, EvsePoll};
use crate::store::{ChargingSample, SessionId};
use crate::supervisor::network::{Authorization, ChargeEnd, MeterSnapshot};

/// The EVSE must see the seated plug's car within this.
pub(super) const CP_SEEN_WITHIN: Duration = Duration::from_secs(3);
/// A car seen must ask for power within this of being offered it.
pub(super) const CAR_ASKS_WITHIN: Duration = Duration::from_secs(10);
/// The charging network must answer whether a car may charge within this.
pub(super) const AUTHORIZED_WITHIN: Duration = Duration::from_secs(60);
/// The current asked of the EVSE (A per phase).
pub(super) const CHARGE_CURRENT_A: f64 = 32.0;
/// Below this current on every phase (A), nothing flows: the plug may leave.
pub(super) const NO_LOAD_A: f64 = 0.5;
/// The contactor must be seen open and the current gone within this of disabling.
pub(super) const NO_LOAD_WITHIN: Duration = Duration::from_secs(5);
/// With the meter lost, the EVSE's state must show no offer for this long before the
/// plug may leave: IEC 61851-1 gives a car 3 s to stop drawing once the PWM is off.
pub(super) const METERLESS_HOLD: Duration = Duration::from_secs(3);

/// How a charge ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub(super) enum ChargeEnded {
    /// The session's target was reached.
    TargetReached,
    /// The car stopped asking (it is full, or at its own limit).
    CarFull,
    /// A stop (REST, the dashboard).
    Stopped,
    /// The station's maximum duration.
    MaxDuration,
    /// A fault on the EVSE's side.
    Fault,
}

/// A fault that ended a charge.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct ChargeFault {
    /// Machine-readable: `cp_short`, `evse_fault`, `meter_lost`, `plug_lost`,
    /// `car_never_asked`, `evse_link_lost`, `evse_refused`.
    pub(super) reason: &'static str,
    /// A sentence.
    pub(super) detail: String,
}

/// What a charge did, for the session's result.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct ChargeReport {
    /// Delivered: the meter's register at the end less at the start (Wh).
    pub(super) energy_wh: u32,
    /// The meter's register when charging began (Wh), if the meter answered.
    pub(super) start_wh: Option<u32>,
    pub(super) duration_s: f64,
    pub(super) soc_start_pct: Option<f64>,
    pub(super) soc_end_pct: Option<f64>,
    pub(super) ended: ChargeEnded,
    pub(super) fault: Option<ChargeFault>,
    pub(super) target: Option<ChargeTarget>,
    /// The network was told the charge started (so it must be told it ended).
    pub(super) told_network: bool,
}

impl ChargeReport {
    /// How it ended, for the network.
    pub(super) fn network_end(&self) -> ChargeEnd {
        match (self.ended, &self.fault) {
            (ChargeEnded::TargetReached, _) => ChargeEnd::TargetReached,
            (ChargeEnded::CarFull, _) => ChargeEnd::CarFull,
            (ChargeEnded::Stopped, _) => ChargeEnd::Stopped,
            (ChargeEnded::MaxDuration, _) => ChargeEnd::MaxDuration,
            (ChargeEnded::Fault, Some(f)) if f.reason == "plug_lost" => ChargeEnd::PlugLost,
            (ChargeEnded::Fault, _) => ChargeEnd::Fault,
        }
    }

    /// The result's `charging` object.
    pub(super) fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "energy_wh": self.energy_wh,
            "duration_s": self.duration_s,
            "soc_start_pct": self.soc_start_pct,
            "soc_end_pct": self.soc_end_pct,
            "ended": self.ended,
            "fault": self.fault.as_ref().map(|f| serde_json::json!({
                "reason": f.reason,
                "detail": f.detail,
            })),
            "target": self.target,
        })
    }
}

/// What the charging stage hands on.
pub(super) enum Charged {
    /// The charge ran (and may have ended on a fault); the plug may come out once
    /// [`StationTask::no_load`] says so.
    Report(ChargeReport),
    /// The EVSE never saw the car: the CP state it read instead.
    NotDetected(CpState),
    /// The charging network refused the car (its status), or did not answer.
    NotAuthorized(String),
}

fn fault(reason: &'static str, detail: impl Into<String>) -> ChargeFault {
    ChargeFault {
        reason,
        detail: detail.into(),
    }
}

/// Whether a poll's state ends the charge on the EVSE's side.
fn evse_fault(poll: &EvsePoll) -> Option<ChargeFault> {
    let bits = poll.status.error_bits;
    match poll.status.state.cp {
        CpState::E => Some(fault(
            "cp_short",
            format!(
                "The control pilot reads no car (state E: shorted or out of band; error bits {bits:#x})."
            ),
        )),
        CpState::F => Some(fault(
            "evse_fault",
            format!("The EVSE reports itself faulted (state F; error bits {bits:#x})."),
        )),
        CpState::A => Some(fault(
            "plug_lost",
            "The control pilot lost the car (state A) while the plug was held in.",
        )),
        CpState::B | CpState::C | CpState::D if poll.meter.is_none() => Some(fault(
            "meter_lost",
            "The EVSE's meter stopped answering: energy can no longer be counted.",
        )),
        CpState::B | CpState::C | CpState::D => None,
    }
}

fn link_fault(e: &EvseError) -> ChargeFault {
    fault(
        "evse_link_lost",
        format!("The EVSE could not be read: {e}."),
    )
}

fn cp_sentence(cp: CpState, pwm: bool) -> &'static str {
    match (cp, pwm) {
        (CpState::A, _) => "CP A: no car on the pilot.",
        (CpState::B, false) => "CP B: the EVSE sees the car; nothing offered yet.",
        (CpState::B, true) => "CP B: the car is connected and not asking for power.",
        (CpState::C | CpState::D, false) => "CP C: the car asks; the EVSE does not offer.",
        (CpState::C, true) => "CP C: the car asks for power and draws it.",
        (CpState::D, true) => "CP D: the car asks for power, with ventilation.",
        (CpState::E, _) => "CP E: no pilot (shorted).",
        (CpState::F, _) => "CP F: the EVSE is unavailable.",
    }
}

impl StationTask {
    /// A control pilot change, in the session's history and on the live stream.
    async fn record_cp(&self, id: SessionId, poll: &EvsePoll) {
        let (cp, pwm) = (poll.status.state.cp, poll.status.state.pwm);
        if let Err(e) = self
            .store
            .record_cp_change(&id, cp.letter(), cp_sentence(cp, pwm))
            .await
        {
            tracing::warn!(session = %id, "cannot store a CP change: {e}");
        }
    }

    /// One poll to the store and on the live stream.
    async fn publish_charging(
        &self,
        id: SessionId,
        t_s: f64,
        poll: &EvsePoll,
        start_wh: Option<u32>,
    ) {
        let sample = ChargingSample {
            t_s,
            cp_state: poll.status.state.cp,
            pwm: poll.status.state.pwm,
            power_w: poll.meter.map(|m| m.power_w),
            energy_wh: poll
                .meter
                .zip(start_wh)
                .map(|(m, s)| m.energy_wh.saturating_sub(s)),
            current_a: poll.meter.map(|m| m.current_a),
            soc_pct: self.sim.as_ref().and_then(|s| s.charging_truth().soc_pct),
        };
        if let Some(network) = &self.network {
            network.tell(NetworkEvent::Meter {
                session: id,
                snapshot: MeterSnapshot {
                    at_ms: now_ms(),
                    register_wh: poll.meter.map(|m| m.energy_wh),
                    power_w: sample.power_w,
                    current_a: sample.current_a,
                    soc_pct: sample.soc_pct,
                    cp: sample.cp_state,
                    pwm: sample.pwm,
                },
            });
        }
        if let Err(e) = self.store.record_charging_sample(&id, &sample).await {
            tracing::warn!(session = %id, "cannot store a charging sample: {e}");
        }
        let _ = self.live.send(LiveMessage::Charging(LiveCharging {
            session_id: id,
            sample,
        }));
    }

    /// The charging stage: waits for the EVSE to see the car, enables it, and watches
    /// the charge to its end; the robot's hold is checked throughout (its loss disables
    /// charging and fails the session, locked). Returns before the plug may leave: the
    /// caller runs [`StationTask::no_load`] next.
    pub(super) async fn charge(
        &self,
        ctx: &mut Ctx,
        controls: &mut mpsc::Receiver<Control>,
        rig: &Rig,
        target: Option<ChargeTarget>,
        id_tag: Option<String>,
    ) -> Result<Charged, End> {
        let started = Instant::now();
        let soc_start_pct = self.sim.as_ref().and_then(|s| s.charging_truth().soc_pct);
        let mut report = ChargeReport {
            energy_wh: 0,
            start_wh: None,
            duration_s: 0.0,
            soc_start_pct,
            soc_end_pct: soc_start_pct,
            ended: ChargeEnded::Stopped,
            fault: None,
            target,
            told_network: false,
        };
        let id = ctx.id;
        // Every step raced against the controls: an e-stop is served at once, a stop
        // ends the charge (`stopped`).
        let ran = self
            .race(ctx, controls, true, async |_seq: &mut i32| {
                self.run_charge(id, rig, target, id_tag, &mut report).await
            })
            .await?;
        if let Some(Some(not_charged)) = ran {
            return Ok(not_charged);
        }
        if ran.is_none() {
            report.ended = ChargeEnded::Stopped;
        }
        // The meter as last seen; the caller replaces it with the register after the
        // contactor opened.
        if let Some(start) = report.start_wh {
            report.energy_wh = rig
                .evse
                .subscribe()
                .borrow()
                .and_then(|p| p.meter)
                .map_or(0, |m| m.energy_wh.saturating_sub(start));
        }
        report.duration_s = started.elapsed().as_secs_f64();
        Ok(Charged::Report(report))
    }

    /// The charge's steps, filling `report`: the car seen (or `Some`: never seen, or not
    /// authorized), authorized, enabled, watched to its end.
    async fn run_charge(
        &self,
        id: SessionId,
        rig: &Rig,
        target: Option<ChargeTarget>,
        id_tag: Option<String>,
        report: &mut ChargeReport,
    ) -> Result<Option<Charged>, End> {
        let started = Instant::now();
        let end = |report: &mut ChargeReport, f: ChargeFault| {
            report.ended = ChargeEnded::Fault;
            report.fault = Some(f);
            Ok(None)
        };
        // 1. The EVSE sees the car.
        let first = loop {
            match rig.evse.next_poll(CP_SEEN_WITHIN).await {
                Ok(p) if p.status.state.cp != CpState::A => break p,
                Ok(p) if started.elapsed() >= CP_SEEN_WITHIN => {
                    return Ok(Some(Charged::NotDetected(p.status.state.cp)));
                }
                Ok(_) => {}
                Err(e) => return end(report, link_fault(&e)),
            }
        };
        self.record_cp(id, &first).await;
        let start_wh = first.meter.map(|m| m.energy_wh);
        report.start_wh = start_wh;
        self.publish_charging(id, 0.0, &first, start_wh).await;
        if let Some(f) = evse_fault(&first) {
            return end(report, f);
        }
        let start_wh = start_wh.unwrap_or(0);
        // 2. Authorized: energy only once the network (if there is one) accepts the car.
        if let Some(network) = &self.network {
            let (reply, answer) = oneshot::channel();
            network.tell(NetworkEvent::Authorize {
                session: id,
                id_tag,
                reply,
            });
            let refused = match tokio::time::timeout(AUTHORIZED_WITHIN, answer).await {
                Ok(Ok(Authorization::Accepted)) => None,
                Ok(Ok(Authorization::Refused(status))) => Some(status),
                Ok(Err(_)) => Some("no answer (the network's link ended)".to_owned()),
                Err(_) => Some(format!(
                    "no answer within {} s",
                    AUTHORIZED_WITHIN.as_secs()
                )),
            };
            if let Some(status) = refused {
                return Ok(Some(Charged::NotAuthorized(status)));
            }
            network.tell(NetworkEvent::ChargeStarted {
                session: id,
                meter_start_wh: start_wh,
                at_ms: now_ms(),
            });
            report.told_network = true;
        }
        // 3. Enabled: the EVSE offers, the car asks, energy flows, until something ends it.
        if let Err(e) = rig.evse.enable(CHARGE_CURRENT_A).await {
            return end(
                report,
                fault("evse_refused", format!("Enabling charging failed: {e}.")),
            );
        }
        let max = Duration::from_secs_f64(self.config.limits.max_charge_s);
        let (ended, fault) = self
            .watch_charge(id, rig, target, max, start_wh, first)
            .await?;
        report.ended = ended;
        report.fault = fault;
        Ok(None)
    }

    /// Polls the EVSE until the charge ends; the robot's hold is checked every 50 ms.
    async fn watch_charge(
        &self,
        id: SessionId,
        rig: &Rig,
        target: Option<ChargeTarget>,
        max: Duration,
        start_wh: u32,
        first: EvsePoll,
    ) -> Result<(ChargeEnded, Option<ChargeFault>), End> {
        let started = Instant::now();
        let mut polls = rig.evse.subscribe();
        polls.mark_unchanged();
        let mut check = tokio::time::interval(Duration::from_millis(50));
        let mut last = first;
        let mut asked = first.status.state.cp.asks_for_power();
        let stopped_robot = async |failure: Failure| {
            self.stop_charging().await;
            Err(End::failed_locked(failure))
        };
        loop {
            tokio::select! {
                changed = polls.changed() => {
                    if changed.is_err() {
                        let e = rig.evse.fault().unwrap_or(EvseError::Stopped);
                        return Ok((ChargeEnded::Fault, Some(link_fault(&e))));
                    }
                    let Some(poll) = *polls.borrow_and_update() else { continue };
                    let t_s = started.elapsed().as_secs_f64();
                    let state = poll.status.state;
                    if (state.cp, state.pwm) != (last.status.state.cp, last.status.state.pwm) {
                        self.record_cp(id, &poll).await;
                    }
                    self.publish_charging(id, t_s, &poll, Some(start_wh)).await;
                    if let Some(f) = evse_fault(&poll) {
                        return Ok((ChargeEnded::Fault, Some(f)));
                    }
                    asked |= state.cp.asks_for_power();
                    let delivered = poll.meter.map_or(0, |m| m.energy_wh.saturating_sub(start_wh));
                    let reached = match target {
                        Some(ChargeTarget::EnergyWh(wh)) => f64::from(delivered) >= wh,
                        Some(ChargeTarget::SocPct(pct)) => self
                            .sim
                            .as_ref()
                            .and_then(|s| s.charging_truth().soc_pct)
                            .is_some_and(|soc| soc >= pct),
                        None => false,
                    };
                    if reached {
                        return Ok((ChargeEnded::TargetReached, None));
                    }
                    // The car asked, was offered, and stopped asking: C → B with the PWM on.
                    if asked && state.pwm && state.cp == CpState::B {
                        return Ok((ChargeEnded::CarFull, None));
                    }
                    last = poll;
                }
                _ = check.tick() => {
                    if let Some(e) = rig.rtde.fault() {
                        return stopped_robot(Failure::ChargingLinkLost(e)).await;
                    }
                    let robot = rig.rtde.latest();
                    if robot.is_protective_stopped() || robot.is_emergency_stopped() {
                        return stopped_robot(Failure::ChargingRobotStopped).await;
                    }
                    if let Err(e) = rig.evse.latest() {
                        return Ok((ChargeEnded::Fault, Some(link_fault(&e))));
                    }
                    if started.elapsed() >= max {
                        return Ok((ChargeEnded::MaxDuration, None));
                    }
                    if !asked && started.elapsed() >= CAR_ASKS_WITHIN {
                        return Ok((ChargeEnded::Fault, Some(fault(
                            "car_never_asked",
                            format!("The car was offered power for {} s and never asked for it (CP stayed B).", CAR_ASKS_WITHIN.as_secs()),
                        ))));
                    }
                }
            }
        }
    }

    /// The gate before any plug-out: charging disabled, then the EVSE seen with its
    /// contactor open (not C2/D2) and less than [`NO_LOAD_A`] on every phase — or, with
    /// the meter lost, no offer for [`METERLESS_HOLD`]. Returns the last poll (for the
    /// meter's final register). If that cannot be seen within [`NO_LOAD_WITHIN`], the
    /// plug does not leave: the session fails and the station locks. `charging`: the
    /// session is in `charging`, and its history gets the pilot's state once the gate
    /// opens.
    pub(super) async fn no_load(
        &self,
        rig: &Rig,
        charging: Option<SessionId>,
    ) -> Result<EvsePoll, End> {
        let refuse = |why: String| End::failed_locked(Failure::LoadNotOff(why));
        rig.evse
            .disable()
            .await
            .map_err(|e| refuse(format!("disabling charging failed: {e}")))?;
        let asked = Instant::now();
        let mut meterless_since: Option<Instant> = None;
        loop {
            let left = NO_LOAD_WITHIN.saturating_sub(asked.elapsed());
            if left.is_zero() {
                return Err(refuse(format!(
                    "the EVSE did not show its contactor open and no current within {} s",
                    NO_LOAD_WITHIN.as_secs()
                )));
            }
            let poll = rig
                .evse
                .next_poll(left)
                .await
                .map_err(|e| refuse(format!("the EVSE could not be read: {e}")))?;
            let open = !poll.status.state.charging();
            let opened = async |poll: EvsePoll, how: &str| {
                if let Some(id) = charging {
                    let cp = poll.status.state.cp;
                    let detail = format!(
                        "CP {}: the contactor is open and {how}: the plug may leave.",
                        cp.letter()
                    );
                    if let Err(e) = self.store.record_cp_change(&id, cp.letter(), &detail).await {
                        tracing::warn!(session = %id, "cannot store a CP change: {e}");
                    }
                }
                poll
            };
            match poll.meter {
                Some(m) if open && m.current_a.iter().all(|a| *a < NO_LOAD_A) => {
                    return Ok(opened(poll, "no current flows").await);
                }
                Some(_) => meterless_since = None,
                None if open => {
                    let since = *meterless_since.get_or_insert_with(Instant::now);
                    if since.elapsed() >= METERLESS_HOLD {
                        tracing::warn!(station = %self.config.id,
                            "plug-out with the EVSE's meter lost: no offer for {} s, current not measured",
                            METERLESS_HOLD.as_secs());
                        return Ok(opened(poll, "the meter is lost (no offer for 3 s)").await);
                    }
                }
                None => meterless_since = None,
            }
        }
    }
}
