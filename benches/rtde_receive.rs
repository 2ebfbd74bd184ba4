//! RTDE receive at 500 Hz over loopback, side by side with a third-party client: our
//! driver and SDU's `ur_rtde` (pinned in `tests/interop/requirements.txt`, run by
//! `tests/interop/ur_rtde_jitter.py`) receive from the same simulated e-Series station —
//! `SimStation`, what `teslacharge sim serve --controller e-series` runs, with the
//! physics in the loop — at the same time, for the same seconds. The station and our
//! driver are in this process (our driver on a two-worker tokio runtime); `ur_rtde` is
//! a Python process. `ur_rtde` only knows port 30004, so the station serves the
//! standard ports on a 127.x.y.z address of its own.
//!
//! For each client it prints the packages seen, the packages the controller's
//! timestamps say the client never saw, and the inter-arrival jitter (p50 / p99 / max of
//! the time between consecutive packages as the client saw them), then the ratio of the
//! p99s (issue 17's goal: ours ≤ 1.0× `ur_rtde`'s). Our driver stamps each package as it
//! reads it; `ur_rtde` keeps only its latest package, which the script looks for every
//! few µs — the resolution it reports. It is a measurement, not a test: nothing fails on
//! the figures. Without the Python clients (no PyPI) it says so and measures ours alone.
//!
//! Run: `cargo bench --bench rtde_receive` (10 s; `RTDE_BENCH_SECS=N` to change).

#[path = "../tests/interop/standard_ports.rs"]
mod standard_ports;
#[path = "../tests/interop/venv.rs"]
mod venv;

use std::path::Path;
use std::time::Duration;

use serde_json::Value;
use teslacharge::devices::ControllerKind;
use teslacharge::drivers::ur::rtde::{RtdeConfig, connect};

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    // Nearest rank; the index is within 0..len by construction.
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let rank = ((p / 100.0) * (sorted.len() as f64)).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// p50, p99 and max of the gaps, printed in µs.
fn jitter_line(who: &str, gaps: &mut [Duration]) -> Duration {
    gaps.sort_unstable();
    let p99 = percentile(gaps, 99.0);
    println!(
        "  {who:<8} inter-arrival: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs ({} gaps)",
        percentile(gaps, 50.0).as_secs_f64() * 1e6,
        p99.as_secs_f64() * 1e6,
        gaps.last().copied().unwrap_or_default().as_secs_f64() * 1e6,
        gaps.len()
    );
    p99
}

fn main() {
    let secs: u64 = std::env::var("RTDE_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let python = venv::find_or_install(
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        Path::new(env!("CARGO_MANIFEST_DIR")),
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a tokio runtime");
    rt.block_on(async move {
        let (host, station) = standard_ports::station_on_standard_ports(ControllerKind::ESeries, 17)
            .await
            .expect("a 127.x.y.z address with the standard ports free");
        let addr = station.addresses().rtde;

        let h = connect(addr, &RtdeConfig::default()).await.expect("connect");
        let mut states = h.state();
        // The baseline starts first and waits for its own stream to run; ours is timed
        // over the same seconds, from when the script says it has begun.
        let baseline = match &python {
            Ok(python) => {
                let script =
                    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/ur_rtde_jitter.py");
                let mut child = tokio::process::Command::new(python)
                    .arg(script)
                    .arg(host.to_string())
                    .arg(secs.to_string())
                    .stdout(std::process::Stdio::piped())
                    .spawn()
                    .expect("python runs");
                // ur_rtde connects and negotiates in well under a second.
                tokio::time::sleep(Duration::from_secs(1)).await;
                let out = child.stdout.take().expect("piped");
                Some((child, out))
            }
            Err(e) => {
                println!("rtde_receive: no ur_rtde baseline ({e}); our driver alone");
                None
            }
        };
        let start_stats = h.stats();
        let mut arrivals = Vec::with_capacity(600 * usize::try_from(secs).unwrap_or(10));
        let t0 = tokio::time::Instant::now();
        let end = t0 + Duration::from_secs(secs);
        while let Ok(Ok(())) = tokio::time::timeout_at(end, states.changed()).await {
            arrivals.push(states.borrow_and_update().received_at);
        }
        let elapsed = t0.elapsed().as_secs_f64();
        let stats = h.stats();
        let theirs: Option<Result<Value, String>> = match baseline {
            Some((mut child, mut out)) => {
                use tokio::io::AsyncReadExt as _;
                let mut text = String::new();
                let read = out.read_to_string(&mut text).await;
                let status = child.wait().await;
                Some(match (read, status) {
                    (Ok(_), Ok(s)) if s.success() => {
                        serde_json::from_str(&text).map_err(|e| format!("its output: {e}"))
                    }
                    (_, s) => Err(format!("ur_rtde_jitter.py failed: {s:?}")),
                })
            }
            None => None,
        };
        station.shutdown().await;

        let packages = stats.packages - start_stats.packages;
        #[allow(clippy::cast_precision_loss)]
        let rate = packages as f64 / elapsed;
        println!(
            "rtde_receive: {secs} s at {} Hz over loopback, both clients at once",
            h.info().frequency_hz
        );
        println!(
            "  ours:    {packages} packages ({rate:.1}/s), seen by the reader {}; missed per controller timestamps: {} in {} gaps",
            arrivals.len(),
            stats.missed - start_stats.missed,
            stats.gaps - start_stats.gaps,
        );
        let mut ours: Vec<Duration> = arrivals.windows(2).map(|w| w[1] - w[0]).collect();
        let ours_p99 = jitter_line("ours", &mut ours);
        match theirs {
            Some(Ok(v)) => {
                println!(
                    "  ur_rtde: {} packages seen; never shown per controller timestamps: {}; looked every {:.1} µs (timer slack 1 ns: {})",
                    v["packages_seen"],
                    v["skipped_per_controller_time"],
                    v["look_interval_us"].as_f64().unwrap_or(f64::NAN),
                    v["timer_slack_1ns"],
                );
                let mut gaps: Vec<Duration> = v["gaps_us"]
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .filter_map(Value::as_f64)
                            .map(|us| Duration::from_secs_f64(us.max(0.0) / 1e6))
                            .collect()
                    })
                    .unwrap_or_default();
                let theirs_p99 = jitter_line("ur_rtde", &mut gaps);
                println!(
                    "  p99 ratio ours / ur_rtde: {:.2}× (goal ≤ 1.0×)",
                    ours_p99.as_secs_f64() / theirs_p99.as_secs_f64()
                );
            }
            Some(Err(e)) => println!("  ur_rtde: {e}"),
            None => {}
        }
    });
}
