//! WebSocket fan-out: `BENCH_CLIENTS` (500) clients on one station's live stream at
//! `?hz=50`, during real sessions. The whole service runs in this process as in the
//! `control_loop` bench (temporary SQLite file, telemetry writer, supervisor with one
//! simulated e-Series station through the real drivers, the API on 127.0.0.1 port 0, a
//! two-worker tokio runtime), with sessions posted over HTTP back to back (`charge_wh`
//! `BENCH_CHARGE_WH`, 0.5 Wh into the simulated `demo` car).
//!
//! Why real sessions at 500 Hz: samples exist only while a control loop runs (the motion
//! phases), and `?hz=50` is applied by the server, by the samples' controller time — once
//! per requested rate, by the station's fan-out hub (`server/api/fanout.rs`), which
//! serialises each message once and hands each rate's clients the same bytes. Driving real
//! sessions is what makes that cost real; the 50 Hz is then the rate during motion
//! (reported as samples per client per second of motion), and there are no samples while
//! a session prepares or charges.
//!
//! **Delivery latency** is from a sample's publication to its receipt by a client, both
//! on this process's monotonic clock: the station task stamps every sample right after
//! its `broadcast` send returns (the bench-only
//! [`CycleRecorder`](teslacharge::supervisor::CycleRecorder), keyed by session id and
//! `t_s`), and each client stamps each sample frame as it reads it (`session_id` and `t_s`
//! are scanned from the frame's start; `t_s` parses back to the exact `f64` the server
//! wrote, which is shortest round-trip). No clock offset is estimated: the controller's
//! `t_s` is never compared with the wall clock. The clients run in the same process and
//! on the same two workers as the service, so their own reading is part of what is
//! measured (as it would be on a loaded host), and it competes with the service for CPU.
//!
//! **CPU** is the process's user + system time (`/proc/self/stat`) over the window divided
//! by its wall time, in cores; the same figure is taken first over `BENCH_BASELINE_SECONDS`
//! (10) of sessions with no client, so the difference is what 500 clients cost (their
//! server tasks and the clients themselves).
//!
//! 500 clients hold 1000 sockets (client and server end) in this process: the bench
//! checks the open-files limit first and says `ulimit -n` if it is too low.
//!
//! A measurement, not a test: nothing fails on the figures.
//!
//! **The heartbeat**: `BENCH_DEAD_CLIENTS` (10) more clients connect and never read
//! again; the bench reports how long after connecting the service had dropped them all
//! (its count of connected clients back to `BENCH_CLIENTS`).
//!
//! The clients read with a 16 KiB read buffer, as a browser would need: tungstenite's
//! default of 128 KiB is zero-filled before every read, which in 500 clients in this
//! process cost more than the server being measured.
//!
//! Run: `cargo bench --bench ws_fanout` (30 s; `BENCH_SECONDS`, `BENCH_CLIENTS`,
//! `BENCH_HZ`, `BENCH_BASELINE_SECONDS`, `BENCH_DEAD_CLIENTS` to change). 2,000 clients
//! need `ulimit -n 8192`.

mod common;

use std::collections::HashMap;
use std::time::Duration;

use common::{Bench, env_f64, env_u64, lagged, next_text, process_cpu_s, row_us, ws_connect};
use teslacharge::store::SessionId;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

/// One sample as a client received it.
type Receipt = (SessionId, u64, Instant);

#[derive(Debug, Default)]
struct ClientLog {
    receipts: Vec<Receipt>,
    messages: u64,
    lagged_messages: u64,
    missed: u64,
    unreadable: u64,
}

fn main() {
    let secs = env_u64("BENCH_SECONDS", 30);
    let baseline_secs = env_u64("BENCH_BASELINE_SECONDS", 10);
    let clients = env_u64("BENCH_CLIENTS", 500);
    let hz = u32::try_from(env_u64("BENCH_HZ", 50)).unwrap_or(50);
    let charge_wh = env_f64("BENCH_CHARGE_WH", 0.5);
    if let Err(e) = common::runtime().block_on(bench(secs, baseline_secs, clients, hz, charge_wh)) {
        eprintln!("ws_fanout bench: {e}");
        std::process::exit(1);
    }
}

/// `session_id` and `t_s` from the start of a sample frame:
/// `{"type":"sample","session_id":"<32 hex>","t_s":<number>,…`.
fn scan_sample(text: &str) -> Option<(SessionId, u64)> {
    let rest = text.strip_prefix(r#"{"type":"sample","session_id":""#)?;
    let id = SessionId::parse(rest.get(..32)?).ok()?;
    let rest = rest.get(32..)?.strip_prefix(r#"","t_s":"#)?;
    let t_s: f64 = rest.get(..rest.find(',')?)?.parse().ok()?;
    Some((id, t_s.to_bits()))
}

async fn follow(mut ws: common::Ws, stop: CancellationToken) -> ClientLog {
    let mut log = ClientLog::default();
    loop {
        tokio::select! {
            () = stop.cancelled() => break,
            text = next_text(&mut ws) => {
                let Some(text) = text else { break };
                let at = Instant::now();
                log.messages += 1;
                if text.starts_with(r#"{"type":"sample""#) {
                    match scan_sample(&text) {
                        Some((id, t)) => log.receipts.push((id, t, at)),
                        None => log.unreadable += 1,
                    }
                } else if let Some(missed) = lagged(&text) {
                    log.lagged_messages += 1;
                    log.missed += missed;
                }
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), ws.close(None)).await;
    log
}

/// Sessions until `deadline` (or until the simulated station is stuck), measuring the
/// process's CPU.
async fn drive_until(svc: &Bench, deadline: Instant, charge_wh: f64, t: &mut Span) -> bool {
    let cpu0 = process_cpu_s();
    let start = Instant::now();
    let over = CancellationToken::new();
    let timer = {
        let over = over.clone();
        tokio::spawn(async move {
            tokio::time::sleep_until(deadline).await;
            over.cancel();
        })
    };
    let drive = svc.drive_sessions(charge_wh, over).await;
    timer.abort();
    t.wall_s += start.elapsed().as_secs_f64();
    if let (Some(a), Some(b)) = (cpu0, process_cpu_s()) {
        t.cpu_s = Some(t.cpu_s.unwrap_or(0.0) + b - a);
    }
    t.sessions += drive.ids.len();
    t.states.push(svc.session_states(&drive.ids).await);
    t.acks += drive.acks;
    drive.stuck
}

/// Wall and CPU time, sessions, over one or more services' lives (a fresh service is
/// started when the simulated station gets stuck).
#[derive(Debug, Default)]
struct Span {
    wall_s: f64,
    cpu_s: Option<f64>,
    sessions: usize,
    states: Vec<String>,
    acks: u64,
    restarts: u64,
}

impl Span {
    fn cores(&self) -> Option<f64> {
        self.cpu_s
            .filter(|_| self.wall_s > 0.0)
            .map(|c| c / self.wall_s)
    }
}

/// What the clients saw, over every life.
#[derive(Debug, Default)]
struct Fanout {
    latency: Vec<Duration>,
    published: usize,
    delivered: usize,
    unmatched: u64,
    messages: u64,
    lagged_messages: u64,
    missed: u64,
    unreadable: u64,
    motion_s: f64,
    cycles: usize,
    missed_cycles: u64,
    /// Of `missed_cycles`, the periods the link never delivered (`common::link_missed`).
    link_missed: u64,
    connect_s: f64,
    overflowed: u64,
    /// How long after connecting each life's never-reading clients were dropped.
    dead_dropped_after_s: Vec<Option<f64>>,
    written: u64,
    dropped: u64,
}

/// One service with `clients` followers, until `deadline` or stuck.
async fn fanout_life(
    deadline: Instant,
    clients: u64,
    hz: u32,
    charge_wh: f64,
    span: &mut Span,
    f: &mut Fanout,
) -> Result<bool, Box<dyn std::error::Error>> {
    let svc = Bench::start().await?;
    let stop_clients = CancellationToken::new();
    let mut followers = Vec::new();
    let connecting = Instant::now();
    for _ in 0..clients {
        let ws = ws_connect(&svc.live_url(Some(hz)), &svc.key).await?;
        followers.push(tokio::spawn(follow(ws, stop_clients.clone())));
    }
    let connected_by = Instant::now() + common::WAIT;
    while u64::try_from(svc.state.ws_clients()).unwrap_or(0) < clients {
        if Instant::now() > connected_by {
            return Err("the WebSocket clients did not all connect".into());
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    f.connect_s = f.connect_s.max(connecting.elapsed().as_secs_f64());

    // Clients that never read after the handshake (a frozen tab, a dead link): the
    // heartbeat must drop them, and their server tasks, within a few seconds.
    let dead = env_u64("BENCH_DEAD_CLIENTS", 10);
    let mut dead_clients = Vec::new();
    for _ in 0..dead {
        dead_clients.push(ws_connect(&svc.live_url(Some(hz)), &svc.key).await?);
    }
    let dead_since = Instant::now();
    let watcher = {
        let state = svc.state.clone();
        let live = i64::try_from(clients).unwrap_or(i64::MAX);
        let total = live + i64::try_from(dead).unwrap_or(0);
        tokio::spawn(async move {
            // Until they have all connected, then until they are all gone (bounded).
            let give_up = dead_since + Duration::from_secs(60);
            while state.ws_clients() < total && Instant::now() < give_up {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            while state.ws_clients() > live {
                if Instant::now() > give_up {
                    return None;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            Some(dead_since.elapsed().as_secs_f64())
        })
    };

    // The window.
    let _ = svc.recorder.take_cycles();
    let _ = svc.recorder.take_published();
    let telemetry0 = svc.telemetry.snapshot();
    let window_start = Instant::now();
    let stuck = drive_until(&svc, deadline, charge_wh, span).await;
    f.dead_dropped_after_s.push(if dead > 0 {
        tokio::time::timeout(Duration::from_secs(1), watcher)
            .await
            .ok()
            .and_then(Result::ok)
            .flatten()
    } else {
        watcher.abort();
        Some(0.0)
    });
    drop(dead_clients);
    let window_end = Instant::now();
    let published = svc.recorder.take_published();
    let cycles = svc.recorder.take_cycles();
    let telemetry = svc.telemetry.snapshot();
    f.written += telemetry.written - telemetry0.written;
    f.dropped += telemetry.dropped - telemetry0.dropped;

    stop_clients.cancel();
    let mut logs = Vec::new();
    for follower in followers {
        logs.push(tokio::time::timeout(common::WAIT, follower).await??);
    }
    f.overflowed += svc.recorder.overflowed();
    svc.shutdown().await;

    // Match each receipt with its publication.
    let at: HashMap<(SessionId, u64), Instant> = published
        .iter()
        .map(|p| ((p.session_id, p.t_s.to_bits()), p.published_at))
        .collect();
    f.published += published.len();
    for log in &logs {
        f.messages += log.messages;
        f.lagged_messages += log.lagged_messages;
        f.missed += log.missed;
        f.unreadable += log.unreadable;
        for (id, t, received) in &log.receipts {
            // Only samples published inside the window (the recorder was emptied at its
            // start) and received before its end.
            match at.get(&(*id, *t)) {
                Some(p) if *received <= window_end && *p >= window_start => {
                    f.latency.push(*received - *p);
                    f.delivered += 1;
                }
                _ => f.unmatched += 1,
            }
        }
    }
    f.motion_s += common::motion(&cycles).1;
    f.cycles += cycles.len();
    f.missed_cycles += cycles.iter().map(|c| c.missed).sum::<u64>();
    f.link_missed += common::link_missed(&cycles);
    Ok(stuck)
}

#[allow(clippy::too_many_lines)] // one measurement, printed in one place
async fn bench(
    secs: u64,
    baseline_secs: u64,
    clients: u64,
    hz: u32,
    charge_wh: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    let needed = 2 * clients + 200;
    if let Some(limit) = common::open_files_limit() {
        if limit < needed {
            return Err(format!(
                "{clients} clients need about {needed} open files and the limit is {limit}: \
                 run `ulimit -n {needed}` first"
            )
            .into());
        }
    }

    // The baseline: the same sessions, nobody watching. Every loop is bounded: each life
    // ends at its deadline or when stuck, and there are at most 100.
    let mut baseline = Span::default();
    let deadline = Instant::now() + Duration::from_secs(baseline_secs);
    for _ in 0..100 {
        if Instant::now() >= deadline {
            break;
        }
        let svc = Bench::start().await?;
        let stuck = drive_until(&svc, deadline, charge_wh, &mut baseline).await;
        svc.shutdown().await;
        if !stuck {
            break;
        }
        baseline.restarts += 1;
    }

    let mut span = Span::default();
    let mut f = Fanout::default();
    let deadline = Instant::now() + Duration::from_secs(secs);
    for _ in 0..100 {
        let stuck = fanout_life(deadline, clients, hz, charge_wh, &mut span, &mut f).await?;
        if !stuck || Instant::now() >= deadline {
            break;
        }
        span.restarts += 1;
    }

    #[allow(clippy::cast_precision_loss)]
    let per_client_hz = if f.motion_s > 0.0 && clients > 0 {
        f.delivered as f64 / clients as f64 / f.motion_s
    } else {
        0.0
    };
    let defaults = [
        "BENCH_SECONDS",
        "BENCH_CLIENTS",
        "BENCH_HZ",
        "BENCH_BASELINE_SECONDS",
        "BENCH_CHARGE_WH",
    ]
    .iter()
    .all(|v| std::env::var_os(v).is_none());
    let cmd = if defaults {
        "cargo bench --bench ws_fanout".to_owned()
    } else {
        format!(
            "BENCH_SECONDS={secs} BENCH_CLIENTS={clients} BENCH_HZ={hz} \
             BENCH_BASELINE_SECONDS={baseline_secs} BENCH_CHARGE_WH={charge_wh} cargo bench --bench ws_fanout"
        )
    };
    println!();
    println!(
        "WebSocket fan-out: {clients} clients at ?hz={hz} on one e-Series (500 Hz) station, \
         sessions back to back (charge_wh {charge_wh}), {:.1} s measured; `{cmd}`",
        span.wall_s
    );
    println!();
    println!("{}", common::TABLE_HEADER);
    println!(
        "{}",
        row_us("delivery latency: publication → client", &mut f.latency)
    );
    println!();
    println!(
        "samples: {} published ({:.1} s of motion), {} delivered and matched ({per_client_hz:.1} \
         per client per second of motion), {} outside the window, {} unreadable",
        f.published, f.motion_s, f.delivered, f.unmatched, f.unreadable
    );
    println!(
        "messages: {} received, {} lagged messages, {} samples skipped (before thinning); \
         {clients} clients connected in {:.1} s",
        f.messages, f.lagged_messages, f.missed, f.connect_s
    );
    match (span.cores(), baseline.cores()) {
        (Some(c), Some(b)) => println!(
            "CPU: {c:.2} cores with {clients} clients, {b:.2} cores without ({:.0} s baseline of \
             the same sessions): {:.2} cores for the fan-out (the whole process: service, \
             simulated station, clients)",
            baseline.wall_s,
            c - b
        ),
        (Some(c), None) => println!("CPU: {c:.2} cores (the whole process)"),
        _ => println!("CPU: /proc/self/stat not readable"),
    }
    println!(
        "control loop meanwhile: {} cycles, {} missed periods ({} never delivered by the RTDE \
         link, {} the loop's own); telemetry: {} written, {} dropped",
        f.cycles,
        f.missed_cycles,
        f.link_missed,
        f.missed_cycles - f.link_missed.min(f.missed_cycles),
        f.written,
        f.dropped
    );
    for (name, s) in [("baseline", &baseline), ("with clients", &span)] {
        println!(
            "sessions, {name}: {} posted: {}; station locks acknowledged: {}; fresh services \
             after a stuck station: {}",
            s.sessions,
            s.states.join("; "),
            s.acks,
            s.restarts
        );
    }
    let dead = env_u64("BENCH_DEAD_CLIENTS", 10);
    let dropped: Vec<String> = f
        .dead_dropped_after_s
        .iter()
        .map(|d| d.map_or_else(|| "not dropped".to_owned(), |s| format!("{s:.1} s")))
        .collect();
    println!(
        "heartbeat: {dead} clients that never read, connected with the others, all dropped \
         after: {} (each life)",
        dropped.join(", ")
    );
    if f.overflowed > 0 {
        println!(
            "note: the recorder filled up ({} records dropped); later samples are unmatched",
            f.overflowed
        );
    }
    Ok(())
}
