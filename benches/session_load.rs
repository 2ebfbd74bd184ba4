//! Sessions on a busy machine (issue 18 #3): `BENCH_SESSIONS` (20) sessions, back to
//! back, on the whole service in this process (as the `control_loop` bench: temporary
//! SQLite file, telemetry writer, one simulated e-Series station through the real
//! drivers, the API on 127.0.0.1 port 0), while `BENCH_DEAD_CLIENTS` (50) WebSocket
//! clients follow the live stream and never read (a fresh 50 every 3 s, as the service
//! drops those that stop reading), and `BENCH_HOGS` (2) threads spin on
//! the CPU at the default priority — the load under which, before, 4 of 19 sessions
//! failed with `ft_fault` ("Zeroing the sensor failed: FT stream stale").
//!
//! It prints how every session ended (`state[:reason] × count`) and how many failed. A
//! session that fails for the service's own scheduling (`ft_fault`, `move_timeout`) is a
//! finding; one the station locks for is acknowledged, as an operator would, so the next
//! can run. A measurement, not a test: nothing fails on the figures (the machine is
//! shared), but the exit code is 1 when a session failed, so a script can tell.
//!
//! Run: `cargo bench --bench session_load` (about 20 × 2.5 s of sessions; bounded by
//! `BENCH_MAX_SECONDS`, 600).

mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use common::{Bench, env_u64, ws_connect};
use teslacharge::store::{SessionFilter, SessionState};
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

fn main() {
    let sessions = env_u64("BENCH_SESSIONS", 20);
    let dead_clients = env_u64("BENCH_DEAD_CLIENTS", 50);
    let hogs = env_u64("BENCH_HOGS", 2);
    let max_s = env_u64("BENCH_MAX_SECONDS", 600);
    match common::runtime().block_on(bench(sessions, dead_clients, hogs, max_s)) {
        Ok(0) => {}
        Ok(_) => std::process::exit(1),
        Err(e) => {
            eprintln!("session_load bench: {e}");
            std::process::exit(2);
        }
    }
}

/// Spins on the CPU until `stop`: a busy neighbour at the default priority.
fn hog(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut x = 0_u64;
        while !stop.load(Ordering::Relaxed) {
            for i in 0..10_000_u64 {
                x = x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(i);
            }
            std::hint::black_box(x);
        }
        x
    })
}

async fn bench(
    sessions: u64,
    dead_clients: u64,
    hogs: u64,
    max_s: u64,
) -> Result<u64, Box<dyn std::error::Error>> {
    let svc = Bench::start().await?;
    // The service drops a client that stops reading within seconds (its heartbeat), so
    // a fresh set replaces the last every few seconds: the load stays.
    let stop_clients = CancellationToken::new();
    let clients = {
        let (url, key, stop) = (svc.live_url(None), svc.key.clone(), stop_clients.clone());
        tokio::spawn(async move {
            let mut connected = 0_u64;
            while !stop.is_cancelled() {
                let mut dead = Vec::new();
                for _ in 0..dead_clients {
                    if let Ok(ws) = ws_connect(&url, &key).await {
                        dead.push(ws);
                    }
                }
                connected += dead.len() as u64;
                tokio::select! {
                    () = stop.cancelled() => {}
                    () = tokio::time::sleep(Duration::from_secs(3)) => {}
                }
            }
            connected
        })
    };
    let stop_hogs = Arc::new(AtomicBool::new(false));
    let hog_threads: Vec<_> = (0..hogs).map(|_| hog(Arc::clone(&stop_hogs))).collect();
    let started = Instant::now();
    let deadline = started + Duration::from_secs(max_s);

    // Post back to back until `sessions` exist, then let the last ones end.
    let stop = CancellationToken::new();
    let counting = {
        let (store, stop) = (svc.store.clone(), stop.clone());
        tokio::spawn(async move {
            let all = SessionFilter {
                limit: SessionFilter::MAX_LIMIT,
                ..SessionFilter::default()
            };
            loop {
                let n = store.list_sessions(&all).await.map_or(0, |s| s.len());
                if n as u64 >= sessions || Instant::now() > deadline {
                    stop.cancel();
                    return;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        })
    };
    let drive = svc.drive_sessions(0.5, stop).await;
    counting.abort();
    loop {
        let mut open = 0;
        for id in &drive.ids {
            if let Ok(Some(s)) = svc.store.get_session(id).await
                && !s.state.is_terminal()
            {
                open += 1;
            }
        }
        if open == 0 || Instant::now() > deadline {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let wall_s = started.elapsed().as_secs_f64();
    stop_hogs.store(true, Ordering::Relaxed);
    for h in hog_threads {
        let _ = h.join();
    }

    let mut failed = 0;
    for id in &drive.ids {
        if let Ok(Some(s)) = svc.store.get_session(id).await
            && s.state != SessionState::Completed
        {
            failed += 1;
        }
    }
    println!(
        "session_load: {} sessions beside {dead_clients} never-reading live clients and {hogs} \
         spinning threads, {wall_s:.1} s",
        drive.ids.len()
    );
    println!("  ended: {}", svc.session_states(&drive.ids).await);
    println!(
        "  not completed: {failed} of {}; locks acknowledged: {}; simulated station stuck: {}",
        drive.ids.len(),
        drive.acks,
        drive.stuck
    );
    stop_clients.cancel();
    let connected = clients.await.unwrap_or(0);
    println!("  never-reading clients connected over the run: {connected}");
    svc.shutdown().await;
    Ok(failed)
}
