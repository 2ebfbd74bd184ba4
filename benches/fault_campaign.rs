//! The fault campaign (issue 18): every fault the simulated station can inject, at a
//! random moment of every phase it matters in, `FAULT_SEEDS` (20) times, on whole
//! services in this process (`FAULT_STATIONS` of them sharing the runs, each as the other
//! service benches: temporary SQLite file, the telemetry writer, one simulated e-Series
//! station at 500 Hz through the real drivers, the API on 127.0.0.1 port 0). For each
//! run it judges, from the simulated station's
//! own record of what the arm did (`fault truth` on its control port) and of what is
//! electrically true (`evse truth`):
//!
//! * **stop**: the arm is no longer driven within 2 control cycles plus 20 ms of the
//!   fault being *observable* — for a silent or corrupt sensor, when the last good
//!   frame's age passes the FT driver's staleness bound (30 ms); for a dropped RTDE link
//!   or a protective stop, at once. A jam, a missing latch and the EVSE's faults are
//!   seen only through the loop's own checks (force, progress, time, the pilot), so
//!   their stop is the loop's decision itself: `n/a`, and the column counts runs where
//!   the arm was never left driven after the session ended.
//! * **reason**: the session ends with a machine-readable reason (its `failure_reason`,
//!   or the charge's `ended`/`fault.reason`).
//! * **lock**: when the plug is in the car at the end (any contact of the connector
//!   made), the station is locked.
//! * **next**: the fault cleared and the lock (if any) acknowledged as an operator
//!   would, the next session completes.
//!
//! Over each next session it also reads the simulated station's `timing truth` (its
//! physics thread's latest tick, its sensor line's longest gap between frames): a next
//! session that fails is printed with it and the machine's steal time over it, and the
//! totals end with the longest of each over every next session.
//!
//! It prints one row per fault and phase, then the totals; the exit code is 1 when any
//! judgement failed, so a script can tell. A measurement on a shared machine, not a
//! test.
//!
//! Run: `cargo bench --bench fault_campaign` (30 cells × 20 seeds, each a faulted and a
//! clean session of about 8 s: about 3 h on one station, so by default the runs are
//! shared by `FAULT_STATIONS=2` whole services at once; `FAULT_SEEDS=5` for a quarter of
//! it, `FAULT_ONLY=ft` for the rows whose fault name contains `ft`).

mod common;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::net::SocketAddr;
use std::time::Duration;

use common::{Bench, STATION, env_u64, http};
use serde_json::Value;
use teslacharge::devices::ControllerKind;
use teslacharge::drivers::ft::DEFAULT_STALE_AFTER;
use teslacharge::store::{SessionId, SessionState};
use teslacharge::supervisor::station::LiveMessage;
use tokio::io::{AsyncBufReadExt as _, AsyncWriteExt as _, BufReader};
use tokio::time::{Instant, timeout};

/// Every wait for a session (to reach a phase, to end) is bounded by this.
const SESSION_BOUND: Duration = Duration::from_secs(90);

/// The phases the arm moves or holds the plug in.
const ARM_PHASES: &[SessionState] = &[
    SessionState::Approaching,
    SessionState::PluggingIn,
    SessionState::Charging,
    SessionState::PluggingOut,
    SessionState::Retracting,
];

/// When a fault becomes observable to a correct station.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Observable {
    /// When the sensor's last good frame is older than the FT driver's bound.
    FtStale,
    /// When it takes effect (the link is gone; the controller stopped the arm).
    AtOnce,
    /// Only through the loop's own checks: the stop is the loop's decision.
    LoopDecides,
}

/// One fault of the campaign.
struct FaultKind {
    name: &'static str,
    /// The control port's command that starts it.
    on: &'static str,
    /// The one that ends it, if it lasts.
    off: Option<&'static str>,
    /// The phases it is injected in (where it can matter).
    phases: &'static [SessionState],
    observable: Observable,
}

const FAULTS: &[FaultKind] = &[
    FaultKind {
        name: "ft silent",
        on: "ft silent on",
        off: Some("ft silent off"),
        phases: ARM_PHASES,
        observable: Observable::FtStale,
    },
    FaultKind {
        // 10 frames at 100 Hz: 100 ms of bad CRCs, over three times the bound.
        name: "ft corrupt",
        on: "ft corrupt 10",
        off: None,
        phases: ARM_PHASES,
        observable: Observable::FtStale,
    },
    FaultKind {
        name: "rtde drop",
        on: "rtde drop",
        off: None,
        phases: ARM_PHASES,
        observable: Observable::AtOnce,
    },
    FaultKind {
        name: "protective stop",
        on: "protective stop",
        off: None,
        phases: ARM_PHASES,
        observable: Observable::AtOnce,
    },
    FaultKind {
        // Every friction ×4: a jammed or dirty socket.
        name: "socket jam",
        on: "friction 4",
        off: Some("friction 1"),
        phases: &[SessionState::PluggingIn, SessionState::PluggingOut],
        observable: Observable::LoopDecides,
    },
    FaultKind {
        name: "latch missing",
        on: "latch off",
        off: Some("latch on"),
        phases: &[SessionState::PluggingIn, SessionState::PluggingOut],
        observable: Observable::LoopDecides,
    },
    FaultKind {
        name: "cp short",
        on: "cp short on",
        off: Some("cp short off"),
        phases: &[SessionState::PluggingIn, SessionState::Charging],
        observable: Observable::LoopDecides,
    },
    FaultKind {
        name: "evse fault",
        on: "evse fault on",
        off: Some("evse fault off"),
        phases: &[SessionState::PluggingIn, SessionState::Charging],
        observable: Observable::LoopDecides,
    },
    FaultKind {
        name: "meter lost",
        on: "meter lost on",
        off: Some("meter lost off"),
        phases: &[SessionState::PluggingIn, SessionState::Charging],
        observable: Observable::LoopDecides,
    },
];

fn main() {
    let seeds = env_u64("FAULT_SEEDS", 20);
    let stations = env_u64("FAULT_STATIONS", 2).max(1);
    let only = std::env::var("FAULT_ONLY").ok();
    match campaign(seeds, stations, only.as_deref()) {
        Ok(true) => {}
        Ok(false) => std::process::exit(1),
        Err(e) => {
            eprintln!("fault_campaign: {e}");
            std::process::exit(2);
        }
    }
}

type Error = Box<dyn std::error::Error>;

/// A small deterministic generator (SplitMix64): each run's moment from its seed.
fn unit(seed: u64) -> f64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    #[allow(clippy::cast_precision_loss)]
    let u = (z >> 11) as f64 / (1_u64 << 53) as f64;
    u
}

/// One line to the simulated station's control port; its one-line answer.
async fn control(addr: SocketAddr, line: &str) -> Result<String, Error> {
    let exchange = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await?;
        stream.write_all(format!("{line}\n").as_bytes()).await?;
        let mut reply = String::new();
        BufReader::new(stream).read_line(&mut reply).await?;
        Ok::<_, std::io::Error>(reply)
    };
    let reply = timeout(common::WAIT, exchange).await??;
    if reply.starts_with("error") {
        return Err(format!("control port, {line:?}: {reply}").into());
    }
    Ok(reply)
}

async fn truth(addr: SocketAddr, which: &str) -> Result<Value, Error> {
    Ok(serde_json::from_str(
        &control(addr, &format!("{which} truth")).await?,
    )?)
}

/// The fault record once the arm is no longer driven, or as it is after 1 s: a session's
/// end is stored as soon as its last stop is sent, and the controller takes that stop
/// at its next cycle — read at once, a completed session's arm can still look driven.
async fn settled_record(ctl: SocketAddr) -> Result<Value, Error> {
    let deadline = Instant::now() + Duration::from_secs(1);
    loop {
        let record = truth(ctl, "fault").await?;
        let driven = record["motion_changes"]
            .as_array()
            .and_then(|c| c.last())
            .map_or(record["moving_at_fault"].as_bool(), |c| {
                c["moving"].as_bool()
            })
            .unwrap_or(false);
        if !driven || Instant::now() > deadline {
            return Ok(record);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Posts a session of the simulated bay with the scenario's `seed`, charging 2 Wh (the
/// demo car takes that in under a second: a charging phase to inject into).
async fn post(svc: &Bench, seed: u64) -> Result<SessionId, Error> {
    let body = serde_json::json!({
        "station_id": STATION,
        "vehicle_id": format!("campaign-{seed}"),
        "socket_pose": teslacharge::api::dto::simulated_bay_pose(),
        "scenario": {"seed": seed},
        "target": {"energy_wh": 2.0},
    })
    .to_string();
    let (status, reply) = http(svc.addr, "POST", "/api/v1/sessions", &svc.key, &body).await?;
    if status != 201 {
        return Err(format!("POST /api/v1/sessions: {status} {reply}").into());
    }
    let v: Value = serde_json::from_str(&reply)?;
    Ok(SessionId::parse(
        v["id"].as_str().ok_or("no id in the 201")?,
    )?)
}

/// Waits (bounded) for the session to end; its state.
async fn ended(svc: &Bench, id: &SessionId) -> Result<SessionState, Error> {
    let deadline = Instant::now() + SESSION_BOUND;
    loop {
        if let Some(s) = svc.store.get_session(id).await?
            && s.state.is_terminal()
        {
            return Ok(s.state);
        }
        if Instant::now() > deadline {
            return Err(format!("session {id} did not end within {SESSION_BOUND:?}").into());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The time each phase of a clean session took (s), to draw moments within.
async fn phase_durations(svc: &Bench) -> Result<BTreeMap<String, f64>, Error> {
    let id = post(svc, 1).await?;
    let state = ended(svc, &id).await?;
    if state != SessionState::Completed {
        return Err(format!("the clean session ended {state:?}").into());
    }
    let events = svc.store.session_events(&id).await?;
    let mut out = BTreeMap::new();
    for w in events.windows(2) {
        // A pilot change while charging is an event within the phase: it adds up.
        #[allow(clippy::cast_precision_loss)]
        let s = (w[1].at_ms - w[0].at_ms) as f64 / 1e3;
        *out.entry(w[0].to_state.as_str().to_owned()).or_insert(0.0) += s;
    }
    Ok(out)
}

/// How soon the arm stopped being driven after the fault became observable.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Stop {
    /// It was not being driven when the fault became observable (ms: 0).
    NotDriven,
    /// It stopped being driven this long (ms) after.
    After(f64),
    /// It was still driven when the session ended.
    Never,
    /// Observable only through the loop's own checks; the arm was not left driven.
    LoopDecided,
}

/// Judges the station's record of the arm against the fault's observability.
fn stop_of(kind: &FaultKind, record: &Value) -> Result<Stop, Error> {
    let applied_s = record["applied_s"]
        .as_f64()
        .ok_or("fault truth: no applied_s")?;
    let moving_at_fault = record["moving_at_fault"].as_bool().unwrap_or(false);
    let changes: Vec<(f64, bool)> = record["motion_changes"]
        .as_array()
        .ok_or("fault truth: no motion_changes")?
        .iter()
        .filter_map(|c| Some((c["t_s"].as_f64()?, c["moving"].as_bool()?)))
        .collect();
    let observable_s = match kind.observable {
        Observable::AtOnce => applied_s,
        Observable::FtStale => {
            record["ft_last_good_frame_s"]
                .as_f64()
                .ok_or("fault truth: no good frame before the fault")?
                + DEFAULT_STALE_AFTER.as_secs_f64()
        }
        Observable::LoopDecides => {
            let last = changes.last().map_or(moving_at_fault, |c| c.1);
            return Ok(if last { Stop::Never } else { Stop::LoopDecided });
        }
    };
    let driven_then = changes
        .iter()
        .rev()
        .find(|c| c.0 <= observable_s)
        .map_or(moving_at_fault, |c| c.1);
    if !driven_then {
        return Ok(Stop::NotDriven);
    }
    Ok(changes
        .iter()
        .find(|c| c.0 > observable_s && !c.1)
        .map_or(Stop::Never, |c| Stop::After((c.0 - observable_s) * 1e3)))
}

/// What one run found.
struct Run {
    /// The phase the fault was injected in (the session may have moved on by then).
    phase: SessionState,
    /// `state:reason` of the faulted session.
    ending: String,
    stop: Stop,
    /// The plug was in the car at the end and the station was not locked.
    unlocked_plug_in: bool,
    /// The station locked.
    locked: bool,
    next_completed: bool,
    /// No machine-readable reason for a session that did not simply complete.
    no_reason: bool,
    /// The simulated station's punctuality over the next session.
    next_timing: Timing,
}

/// The figures of a station's `timing truth` the summary keeps (ms).
#[derive(Clone, Copy, Default)]
struct Timing {
    /// The physics thread's latest tick.
    physics_late_ms: f64,
    /// The sensor line's longest gap between two frames.
    line_gap_ms: f64,
}

impl Timing {
    fn of(truth: &Value) -> Self {
        Self {
            physics_late_ms: truth["physics"]["longest_late_ms"].as_f64().unwrap_or(0.0),
            line_gap_ms: truth["line"]["longest_gap_ms"].as_f64().unwrap_or(0.0),
        }
    }

    fn max(self, other: Self) -> Self {
        Self {
            physics_late_ms: self.physics_late_ms.max(other.physics_late_ms),
            line_gap_ms: self.line_gap_ms.max(other.line_gap_ms),
        }
    }
}

/// How a session ended: `state:reason`, with the charge's ending when it charged.
async fn ending_of(svc: &Bench, id: &SessionId) -> Result<(String, bool), Error> {
    let row = svc
        .store
        .get_session(id)
        .await?
        .ok_or("the session vanished")?;
    let charge = row.result.as_ref().map(|r| &r["charging"]);
    let charge_end = charge.and_then(|c| {
        let ended = c["ended"].as_str()?;
        Some(match c["fault"]["reason"].as_str() {
            Some(reason) => format!("{ended}/{reason}"),
            None => ended.to_owned(),
        })
    });
    let mut s = row.state.as_str().to_owned();
    if let Some(reason) = &row.failure_reason {
        let _ = write!(s, ":{reason}");
    }
    if let Some(c) = &charge_end
        && c != "target_reached"
    {
        let _ = write!(s, " (charge {c})");
    }
    let plain =
        row.state == SessionState::Completed && charge_end.as_deref() == Some("target_reached");
    let no_reason = !plain && row.failure_reason.is_none() && charge_end.is_none();
    Ok((s, no_reason))
}

/// One faulted session and the clean one after it.
async fn run(
    svc: &Bench,
    ctl: SocketAddr,
    kind: &FaultKind,
    phase: SessionState,
    seed: u64,
    durations: &BTreeMap<String, f64>,
) -> Result<Option<Run>, Error> {
    let mut changes = svc.station().subscribe();
    let id = post(svc, seed).await?;
    // The moment: uniform over the first 80 % of the phase's length in a clean session.
    let length_s = durations.get(phase.as_str()).copied().unwrap_or(0.5);
    let delay = Duration::from_secs_f64(0.8 * length_s * unit(seed ^ ((phase as u64) << 32)));
    let reached = timeout(SESSION_BOUND, async {
        loop {
            match changes.recv().await {
                Ok(LiveMessage::State(c)) if c.session_id == id => {
                    if c.to == phase {
                        return true;
                    }
                    if c.to.is_terminal() {
                        return false;
                    }
                }
                Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(_) => return false,
            }
        }
    })
    .await?;
    if !reached {
        // The station is not as a clean one (an earlier run left it so): counted, and
        // set right before the next run.
        let (ending, _) = ending_of(svc, &id).await?;
        eprintln!(
            "  {} (seed {seed}): ended {ending} before {}",
            kind.name,
            phase.as_str()
        );
        settle(svc).await?;
        return Ok(None);
    }
    tokio::time::sleep(delay).await;
    let at = svc
        .station()
        .status()
        .current
        .filter(|c| c.session_id == id)
        .map_or(phase, |c| c.state);
    control(ctl, kind.on).await?;
    ended(svc, &id).await?;
    let record = settled_record(ctl).await?;
    let evse = truth(ctl, "evse").await?;
    let stop = stop_of(kind, &record)?;
    if stop == Stop::Never {
        eprintln!(
            "  {} in {} (seed {seed}): still driven at the end: {record}",
            kind.name,
            at.as_str()
        );
    }
    let (ending, no_reason) = ending_of(svc, &id).await?;
    let pins = &evse["pins"];
    let plug_in = ["pp", "cp", "pe", "power"]
        .iter()
        .any(|p| pins[*p].as_bool().unwrap_or(false));
    let locked = svc.station().status().locked_by.is_some();
    if let Some(off) = kind.off {
        control(ctl, off).await?;
    }
    if locked {
        // At once, even after a protective stop, which a controller refuses to unlock
        // for 5 s: the next session's preparing waits that out.
        let path = format!("/api/v1/stations/{STATION}/ack");
        let (status, body) = http(svc.addr, "POST", &path, &svc.key, "").await?;
        if !(200..300).contains(&status) {
            return Err(format!("acknowledging: {status} {body}").into());
        }
    }
    // Read (and so cleared) first: the station's timing then covers the next session alone.
    truth(ctl, "timing").await?;
    let steal_before = common::machine_steal_s();
    let next = post(svc, seed + 10_000).await?;
    let next_completed = ended(svc, &next).await? == SessionState::Completed;
    let next_timing = truth(ctl, "timing").await?;
    if !next_completed {
        let row = svc
            .store
            .get_session(&next)
            .await?
            .ok_or("the session vanished")?;
        let steal = common::machine_steal_s().zip(steal_before).map_or_else(
            || "unknown".to_owned(),
            |(after, before)| format!("{:.2} s", after - before),
        );
        eprintln!(
            "  {} in {} (seed {seed}): the next session ended {}: {}; the station's timing \
             over it: {next_timing}; the machine's steal time over it: {steal}",
            kind.name,
            at.as_str(),
            ending_of(svc, &next).await?.0,
            row.failure_detail.unwrap_or_default()
        );
        // Counted as a failure; the station set right, so that the campaign goes on.
        settle(svc).await?;
    }
    eprintln!(
        "  {} in {} (seed {seed}): {ending}, stop {stop:?}, plug in {plug_in}, locked {locked}, \
         next completed {next_completed}",
        kind.name,
        at.as_str()
    );
    Ok(Some(Run {
        phase: at,
        ending,
        stop,
        unlocked_plug_in: plug_in && !locked,
        locked,
        next_completed,
        no_reason,
        next_timing: Timing::of(&next_timing),
    }))
}

/// Acknowledges any lock and runs clean sessions until one completes (at most three):
/// after a run whose next session failed, so that the following runs start from a
/// working station.
async fn settle(svc: &Bench) -> Result<(), Error> {
    for attempt in 0..3_u64 {
        if svc.station().status().locked_by.is_some() {
            let path = format!("/api/v1/stations/{STATION}/ack");
            let _ = http(svc.addr, "POST", &path, &svc.key, "").await?;
        }
        let id = post(svc, 20_000 + attempt).await?;
        if ended(svc, &id).await? == SessionState::Completed {
            return Ok(());
        }
    }
    Err("the station does not complete a clean session any more".into())
}

/// One row of the table: a fault in a phase (as injected).
#[derive(Default)]
struct Row {
    runs: usize,
    endings: BTreeMap<String, usize>,
    stops_ms: Vec<f64>,
    not_driven: usize,
    never: usize,
    loop_decided: usize,
    late: usize,
    unlocked_plug_in: usize,
    locked: usize,
    next_failed: usize,
    no_reason: usize,
    /// Runs whose session ended before the phase (the station not as a clean one).
    not_reached: usize,
}

/// What one station ran: each job, and its run (`None`: the phase was not reached).
type Share = Vec<(Job, Option<Run>)>;

/// One station's share of the campaign: a service of its own, then jobs taken from the
/// shared list until none is left.
async fn worker(
    station: u64,
    jobs: &[Job],
    next_job: &std::sync::atomic::AtomicUsize,
) -> Result<Share, Error> {
    let svc = Bench::start().await?;
    let ctl = svc
        .service_addresses()
        .first()
        .map(|a| a.control)
        .ok_or("no simulated station")?;
    let durations = phase_durations(&svc).await?;
    let phases: Vec<String> = durations
        .iter()
        .map(|(p, s)| format!("{p} {s:.2} s"))
        .collect();
    println!(
        "  station {station}: a clean session's phases: {}",
        phases.join(", ")
    );
    let mut out = Vec::new();
    loop {
        let i = next_job.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let Some(&job) = jobs.get(i) else { break };
        let kind = &FAULTS[job.fault];
        out.push((
            job,
            run(&svc, ctl, kind, job.phase, job.seed, &durations).await?,
        ));
    }
    svc.shutdown().await;
    Ok(out)
}

/// One run to make: a fault (its index in [`FAULTS`]), the phase to inject it in, a seed.
#[derive(Clone, Copy)]
struct Job {
    fault: usize,
    phase: SessionState,
    seed: u64,
}

/// Runs `jobs` on `stations` services at once, each a whole service with its own
/// simulated station, its own SQLite file and its own runtime on a thread of its own —
/// as independent as separate processes, so that the campaign takes a fraction of the
/// time without one station's runs disturbing another's judgement.
fn campaign(seeds: u64, stations: u64, only: Option<&str>) -> Result<bool, Error> {
    let period_ms = ControllerKind::ESeries.period().as_secs_f64() * 1e3;
    let budget_ms = 2.0 * period_ms + 20.0;
    let mut jobs = Vec::new();
    for (fault, kind) in FAULTS.iter().enumerate() {
        if only.is_some_and(|o| !kind.name.contains(o)) {
            continue;
        }
        for &phase in kind.phases {
            for seed in 1..=seeds {
                jobs.push(Job { fault, phase, seed });
            }
        }
    }
    println!(
        "fault_campaign: e-Series at {:.0} Hz, {seeds} seeds per fault and phase ({} runs) on \
         {stations} stations at once; stop budget 2 cycles + 20 ms = {budget_ms:.0} ms after \
         the fault is observable",
        1e3 / period_ms,
        jobs.len()
    );
    let started = Instant::now();
    let next_job = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<Share, String>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..stations)
            .map(|station| {
                let (jobs, next_job) = (&jobs, &next_job);
                scope.spawn(move || {
                    common::runtime()
                        .block_on(worker(station, jobs, next_job))
                        .map_err(|e| format!("station {station}: {e}"))
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| {
                w.join()
                    .unwrap_or_else(|_| Err("a station's worker panicked".into()))
            })
            .collect()
    });
    let mut rows: BTreeMap<(usize, String), Row> = BTreeMap::new();
    let mut next_timing = Timing::default();
    for result in results {
        for (job, run) in result? {
            let Some(r) = run else {
                let row = rows
                    .entry((job.fault, job.phase.as_str().to_owned()))
                    .or_default();
                row.runs += 1;
                row.not_reached += 1;
                continue;
            };
            let row = rows
                .entry((job.fault, r.phase.as_str().to_owned()))
                .or_default();
            row.runs += 1;
            *row.endings.entry(r.ending).or_insert(0) += 1;
            match r.stop {
                Stop::After(ms) => {
                    row.stops_ms.push(ms);
                    if ms > budget_ms {
                        row.late += 1;
                    }
                }
                Stop::NotDriven => row.not_driven += 1,
                Stop::Never => row.never += 1,
                Stop::LoopDecided => row.loop_decided += 1,
            }
            row.unlocked_plug_in += usize::from(r.unlocked_plug_in);
            row.locked += usize::from(r.locked);
            row.next_failed += usize::from(!r.next_completed);
            row.no_reason += usize::from(r.no_reason);
            next_timing = next_timing.max(r.next_timing);
        }
    }

    println!();
    println!(
        "| fault | injected in | runs | ended (count) | arm stop after observable: max ms (runs) | \
         locked (plug in, unlocked) | next completed |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut all_good = true;
    let mut total = Row::default();
    for ((k, phase), row) in &rows {
        let endings: Vec<String> = row
            .endings
            .iter()
            .map(|(e, n)| format!("{e} ×{n}"))
            .collect();
        let mut stop = String::new();
        if !row.stops_ms.is_empty() {
            let max = row.stops_ms.iter().copied().fold(0.0, f64::max);
            let _ = write!(stop, "{max:.1} ({})", row.stops_ms.len());
        }
        for (n, what) in [
            (row.not_driven, "not driven"),
            (row.loop_decided, "loop's decision"),
            (row.never, "NEVER"),
            (row.late, "LATE"),
            (row.not_reached, "PHASE NOT REACHED"),
        ] {
            if n > 0 {
                if !stop.is_empty() {
                    stop.push_str("; ");
                }
                let _ = write!(stop, "{what} ×{n}");
            }
        }
        println!(
            "| {} | {phase} | {} | {} | {stop} | {} ({}) | {}/{} |",
            FAULTS[*k].name,
            row.runs,
            endings.join(", "),
            row.locked,
            row.unlocked_plug_in,
            row.runs - row.next_failed - row.not_reached,
            row.runs
        );
        all_good &= row.never == 0
            && row.not_reached == 0
            && row.late == 0
            && row.unlocked_plug_in == 0
            && row.next_failed == 0
            && row.no_reason == 0;
        total.runs += row.runs;
        total.late += row.late;
        total.never += row.never;
        total.unlocked_plug_in += row.unlocked_plug_in;
        total.next_failed += row.next_failed + row.not_reached;
        total.no_reason += row.no_reason;
        total.stops_ms.extend(&row.stops_ms);
    }
    let max = total.stops_ms.iter().copied().fold(0.0, f64::max);
    println!();
    println!(
        "  {} runs in {:.0} s: stops measured {} (max {max:.1} ms, budget {budget_ms:.0} ms), late {}, \
         never {}; plug in and unlocked {}; no reason {}; next session not completed {}",
        total.runs,
        started.elapsed().as_secs_f64(),
        total.stops_ms.len(),
        total.late,
        total.never,
        total.unlocked_plug_in,
        total.no_reason,
        total.next_failed
    );
    println!(
        "  over the next sessions, the simulated station's latest physics tick was {:.1} ms \
         late and its sensor line's longest gap between frames {:.1} ms (frames every 10 ms)",
        next_timing.physics_late_ms, next_timing.line_gap_ms
    );
    Ok(all_good)
}
