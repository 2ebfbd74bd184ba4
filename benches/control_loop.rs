//! The control loop at 500 Hz under the service's full load: the whole service in this
//! process (store on a temporary SQLite file, the batching telemetry writer with the
//! service's defaults, the supervisor with one simulated e-Series station — physics paced
//! to the wall clock, served on loopback over RTDE and the FT-150's serial protocol, and
//! reached through the real drivers — and the API on 127.0.0.1 port 0), on a two-worker
//! tokio runtime; `BENCH_CLIENTS` (50) WebSocket clients follow the station's live stream
//! at full rate, each reading and discarding every message; sessions are posted over HTTP
//! back to back (one always waiting in the queue, `charge_wh` = `BENCH_CHARGE_WH`, 0.5 Wh into the `demo` car)
//! for `BENCH_SECONDS` (60).
//!
//! Control cycles run only in the motion phases (approach, plug-in, plug-out, retract);
//! preparing and charging have none, so the bench reports how many cycles it measured.
//! Every cycle's timings come from the loop itself through the bench-only
//! [`CycleRecorder`](teslacharge::supervisor::CycleRecorder) (the Prometheus histogram
//! has buckets, no maximum):
//!
//! - **cycle time**: from the loop's task taking a new robot state to the command's write
//!   returning — what `teslacharge_control_cycle_seconds` observes; and, beside it, from
//!   the RTDE driver's receipt of the package (adds the wait for the loop's task to run);
//! - **period**: the interval between consecutive cycles' command writes within one
//!   phase, on the wall clock, against the nominal 2 ms (and its deviation from 2 ms);
//! - beside it, the interval between the RTDE driver's receipts of the packages the loop
//!   acted on: the simulated controller's own send jitter as it reaches the driver (its
//!   physics thread and RTDE server, plus the loopback socket), to tell the simulator's
//!   share from the loop's own;
//! - **missed cycles**: controller periods the loop never acted on (gaps of more than 1.5
//!   periods in the controller's timestamps), as `teslacharge_missed_cycles` counts them.
//!   The simulated station's physics keeps an absolute 2 ms grid and skips the ticks it
//!   is late for, so a gap may be the simulator falling behind as well as the loop
//!   (against a real controller only the loop's share would remain); both run on the
//!   station's thread and its blocking pool, at `SCHED_FIFO` where the process may
//!   (`server/threads.rs`), which also gives the simulator's sleeps no timer slack. So
//!   the bench splits them: the periods the RTDE driver never received (its own count of
//!   controller-timestamp gaps, `common::link_missed`) are the simulator's; the rest, the
//!   packages that arrived while the loop was not ready, the loop's own.
//!
//! It also reports the telemetry samples published, written and dropped (the writer's
//! counters), the clients' `lagged` messages and the samples they were told they missed,
//! and the CPU the process used. A measurement, not a test: nothing fails on the figures.
//!
//! Run: `cargo bench --bench control_loop` (`BENCH_SECONDS=10` for a short run,
//! `BENCH_SECONDS=600` for the ten minutes the loop's goal is stated over).

mod common;

use std::time::Duration;

use common::{
    Bench, env_f64, env_u64, lagged, machine_steal_s, next_text, process_cpu_s, row_us, ws_connect,
};
use teslacharge::supervisor::LoopMetrics;
use teslacharge::supervisor::metrics::CycleRecord;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// The e-Series controller's period.
const NOMINAL: Duration = Duration::from_millis(2);

#[derive(Debug, Default, Clone, Copy)]
struct ClientStats {
    messages: u64,
    samples: u64,
    lagged_messages: u64,
    missed: u64,
}

fn main() {
    let secs = env_u64("BENCH_SECONDS", 60);
    let clients = env_u64("BENCH_CLIENTS", 50);
    let charge_wh = env_f64("BENCH_CHARGE_WH", 0.5);
    if let Err(e) = common::runtime().block_on(bench(secs, clients, charge_wh)) {
        eprintln!("control_loop bench: {e}");
        std::process::exit(1);
    }
}

async fn follow(mut ws: common::Ws, stop: CancellationToken) -> ClientStats {
    let mut stats = ClientStats::default();
    loop {
        tokio::select! {
            () = stop.cancelled() => break,
            text = next_text(&mut ws) => {
                let Some(text) = text else { break };
                stats.messages += 1;
                if let Some(missed) = lagged(&text) {
                    stats.lagged_messages += 1;
                    stats.missed += missed;
                } else if text.starts_with(r#"{"type":"sample""#) {
                    stats.samples += 1;
                }
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), ws.close(None)).await;
    stats
}

/// What one service's life measured (the bench starts a fresh one when the simulated
/// station gets stuck).
#[derive(Debug, Default)]
struct Totals {
    wall: Duration,
    cpu_s: Option<f64>,
    /// The machine's steal time over the windows (`common::machine_steal_s`).
    steal_s: Option<f64>,
    cycle_time: Vec<Duration>,
    from_receipt: Vec<Duration>,
    period: Vec<Duration>,
    receipt_period: Vec<Duration>,
    cycles: usize,
    cycles_counter: u64,
    phases: usize,
    motion_s: f64,
    missed: u64,
    missed_events: usize,
    missed_counter: u64,
    /// Of `missed`, the periods the link never delivered (`common::link_missed`).
    link_missed: u64,
    published: usize,
    written: u64,
    dropped: u64,
    failed: u64,
    batches: u64,
    clients: ClientStats,
    sessions: usize,
    states: Vec<String>,
    acks: u64,
    restarts: u64,
    overflowed: u64,
}

/// One service, measured until `deadline` or until its simulated station is stuck.
async fn life(
    totals: &mut Totals,
    deadline: Instant,
    clients: u64,
    charge_wh: f64,
) -> Result<bool, Box<dyn std::error::Error>> {
    let svc = Bench::start().await?;
    let label = LoopMetrics::label(common::STATION);

    let stop_clients = CancellationToken::new();
    let mut followers = Vec::new();
    for _ in 0..clients {
        let ws = ws_connect(&svc.live_url(None), &svc.key).await?;
        followers.push(tokio::spawn(follow(ws, stop_clients.clone())));
    }
    let connected_by = Instant::now() + common::WAIT;
    while u64::try_from(svc.state.ws_clients()).unwrap_or(0) < clients {
        if Instant::now() > connected_by {
            return Err("the WebSocket clients did not all connect".into());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }

    // The window: everything is counted from here.
    let _ = svc.recorder.take_cycles();
    let _ = svc.recorder.take_published();
    let telemetry0 = svc.telemetry.snapshot();
    let missed0 = svc.metrics.missed_cycles.get_or_create(&label).get();
    let cycles0 = svc.metrics.cycles.get_or_create(&label).get();
    let cpu0 = process_cpu_s();
    let steal0 = machine_steal_s();
    let start = Instant::now();
    let window_over = CancellationToken::new();
    let timer = {
        let over = window_over.clone();
        tokio::spawn(async move {
            tokio::time::sleep_until(deadline).await;
            over.cancel();
        })
    };
    let drive = svc.drive_sessions(charge_wh, window_over.clone()).await;
    timer.abort();
    window_over.cancel();
    totals.wall += start.elapsed();
    if let Some(s) = steal0.zip(machine_steal_s()).map(|(a, b)| b - a) {
        *totals.steal_s.get_or_insert(0.0) += s;
    }
    let cpu = cpu0.zip(process_cpu_s()).map(|(a, b)| b - a);
    totals.cpu_s = match (totals.cpu_s, cpu) {
        (Some(t), Some(c)) => Some(t + c),
        (None, c) => c,
        (t, None) => t,
    };
    let cycles = svc.recorder.take_cycles();
    totals.published += svc.recorder.take_published().len();
    let telemetry = svc.telemetry.snapshot();
    totals.missed_counter += svc.metrics.missed_cycles.get_or_create(&label).get() - missed0;
    totals.cycles_counter += svc.metrics.cycles.get_or_create(&label).get() - cycles0;
    totals.written += telemetry.written - telemetry0.written;
    totals.dropped += telemetry.dropped - telemetry0.dropped;
    totals.failed += telemetry.failed - telemetry0.failed;
    totals.batches += telemetry.batches - telemetry0.batches;

    stop_clients.cancel();
    for f in followers {
        let s = tokio::time::timeout(common::WAIT, f).await??;
        totals.clients.messages += s.messages;
        totals.clients.samples += s.samples;
        totals.clients.lagged_messages += s.lagged_messages;
        totals.clients.missed += s.missed;
    }
    totals.sessions += drive.ids.len();
    totals.states.push(svc.session_states(&drive.ids).await);
    totals.acks += drive.acks;
    totals.overflowed += svc.recorder.overflowed();
    svc.shutdown().await;

    totals
        .cycle_time
        .extend(cycles.iter().map(|c| c.written_at - c.woke_at));
    totals
        .from_receipt
        .extend(cycles.iter().map(|c| c.written_at - c.received_at));
    let pairs: Vec<(&CycleRecord, &CycleRecord)> = cycles
        .windows(2)
        .filter(|w| w[0].run == w[1].run)
        .map(|w| (&w[0], &w[1]))
        .collect();
    totals
        .period
        .extend(pairs.iter().map(|(a, b)| b.written_at - a.written_at));
    totals
        .receipt_period
        .extend(pairs.iter().map(|(a, b)| b.received_at - a.received_at));
    totals.cycles += cycles.len();
    totals.missed += cycles.iter().map(|c| c.missed).sum::<u64>();
    totals.missed_events += cycles.iter().filter(|c| c.missed > 0).count();
    totals.link_missed += common::link_missed(&cycles);
    let (phases, motion_s) = common::motion(&cycles);
    totals.phases += phases;
    totals.motion_s += motion_s;
    Ok(drive.stuck)
}

async fn bench(secs: u64, clients: u64, charge_wh: f64) -> Result<(), Box<dyn std::error::Error>> {
    let deadline = Instant::now() + Duration::from_secs(secs);
    let mut t = Totals::default();
    // Bounded: each life ends at the deadline or when stuck, and at most this many.
    for _ in 0..100 {
        let stuck = life(&mut t, deadline, clients, charge_wh).await?;
        if !stuck || Instant::now() >= deadline {
            break;
        }
        t.restarts += 1;
    }

    let deviation = |p: &Duration| p.abs_diff(NOMINAL);
    let mut deviation: Vec<Duration> = t.period.iter().map(deviation).collect();
    let late_periods = t.period.iter().filter(|p| **p > NOMINAL * 3 / 2).count();
    let cmd = if std::env::var_os("BENCH_SECONDS").is_some()
        || std::env::var_os("BENCH_CLIENTS").is_some()
        || std::env::var_os("BENCH_CHARGE_WH").is_some()
    {
        format!(
            "BENCH_SECONDS={secs} BENCH_CLIENTS={clients} BENCH_CHARGE_WH={charge_wh} cargo bench --bench control_loop"
        )
    } else {
        "cargo bench --bench control_loop".to_owned()
    };
    println!();
    println!(
        "control loop, e-Series simulated station (500 Hz), {clients} WebSocket clients at full rate,"
    );
    println!(
        "sessions back to back (charge_wh {charge_wh}), {:.1} s measured; `{cmd}`",
        t.wall.as_secs_f64()
    );
    println!();
    println!("{}", common::TABLE_HEADER);
    println!(
        "{}",
        row_us(
            "cycle time: state taken → command written",
            &mut t.cycle_time
        )
    );
    println!(
        "{}",
        row_us(
            "cycle time: driver's receipt → command written",
            &mut t.from_receipt
        )
    );
    println!(
        "{}",
        row_us(
            "period between command writes (nominal 2 ms)",
            &mut t.period
        )
    );
    println!("{}", row_us("period's deviation from 2 ms", &mut deviation));
    println!(
        "{}",
        row_us(
            "simulator's sends (driver's receipt period)",
            &mut t.receipt_period
        )
    );
    println!();
    println!(
        "cycles measured: {} in {} motion phases ({:.1} s of motion; counter: {}); {} periods, \
         {late_periods} over 3 ms",
        t.cycles,
        t.phases,
        t.motion_s,
        t.cycles_counter,
        t.period.len(),
    );
    println!(
        "missed cycles: {} periods in {} gaps (counter: {}); {:.3} % of periods",
        t.missed,
        t.missed_events,
        t.missed_counter,
        percent(t.missed, t.cycles as u64 + t.missed)
    );
    println!(
        "  of them never delivered by the RTDE link (the simulated controller's late ticks): \
         {}; the loop's own (a package arrived, the loop was not ready): {}",
        t.link_missed,
        t.missed - t.link_missed.min(t.missed)
    );
    println!(
        "telemetry: {} samples published, {} written, {} dropped, {} failed, in {} \
         transactions (written lags published by up to one batch interval)",
        t.published, t.written, t.dropped, t.failed, t.batches,
    );
    println!(
        "WebSocket: {clients} clients, {} messages ({} samples) received, {} lagged messages, \
         {} samples skipped",
        t.clients.messages, t.clients.samples, t.clients.lagged_messages, t.clients.missed
    );
    println!(
        "sessions: {} posted: {}; station locks acknowledged: {}; fresh services after a stuck \
         station: {}",
        t.sessions,
        t.states.join("; "),
        t.acks,
        t.restarts
    );
    if let Some(cpu) = t.cpu_s {
        println!(
            "CPU: {cpu:.1} s in {:.1} s = {:.2} cores (the whole process: service, simulated \
             station, clients)",
            t.wall.as_secs_f64(),
            cpu / t.wall.as_secs_f64()
        );
    }
    if let Some(steal) = t.steal_s {
        #[allow(clippy::cast_precision_loss)]
        let cpu_seconds = std::thread::available_parallelism().map_or(1, usize::from) as f64
            * t.wall.as_secs_f64();
        println!(
            "the machine's steal time meanwhile: {steal:.2} s over its CPUs ({:.2} % of \
             {cpu_seconds:.0} CPU-seconds): the hypervisor's, during which the threads it \
             holds wait, real-time ones included",
            100.0 * steal / cpu_seconds,
        );
    }
    if t.overflowed > 0 {
        println!(
            "note: the recorder was full ({} records dropped); figures cover its first records",
            t.overflowed
        );
    }
    Ok(())
}

#[allow(clippy::cast_precision_loss)]
fn percent(part: u64, whole: u64) -> f64 {
    if whole == 0 {
        0.0
    } else {
        100.0 * part as f64 / whole as f64
    }
}
