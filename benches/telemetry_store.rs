//! Telemetry rows per second into SQLite: the batching writer (one transaction per
//! batch) against one transaction per row, on a temporary file in WAL mode with
//! `synchronous = NORMAL` (the store's settings). A measurement, not a test: nothing
//! fails on the figures.
//!
//! Run: `cargo bench --bench telemetry_store` (`TELEMETRY_BENCH_ROWS=N`, default 20000;
//! the per-row case writes a tenth of that).

use std::time::{Duration, Instant};

use serde_json::json;
use teslacharge::store::{
    NewSession, SessionSample, SessionState, Store, TelemetrySample, TelemetryWriter, WriterConfig,
};

fn sample(session_id: teslacharge::store::SessionId, i: u32) -> SessionSample {
    let t_s = f64::from(i) * 0.002;
    SessionSample {
        session_id,
        sample: TelemetrySample {
            t_s,
            phase: SessionState::PluggingIn,
            force_n: [0.1, -0.2, -30.0 + t_s],
            torque_nm: [0.01, 0.02, 0.0],
            theta_x_rad: 0.01,
            theta_y_rad: -0.01,
            yaw_rad: 0.0,
            true_theta_x_rad: 0.002,
            true_theta_y_rad: -0.001,
            true_yaw_rad: 0.0,
            depth_m: 0.001 * t_s,
            twist_linear_m_s: [0.0, 0.0, 0.005],
            twist_angular_rad_s: [0.0, 0.0, 0.0],
        },
    }
}

#[allow(clippy::cast_precision_loss)]
fn rate(rows: u32, elapsed: Duration) -> f64 {
    f64::from(rows) / elapsed.as_secs_f64()
}

async fn bench(rows: u32) -> Result<(), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;
    let store = Store::open(dir.path().join("bench.db")).await?;
    store.ensure_station("bench").await?;
    let session = store
        .create_session(&NewSession {
            station_id: "bench".to_owned(),
            vehicle_id: "car".to_owned(),
            owner_key_id: None,
            socket_pose: json!({}),
            scenario: None,
            target: None,
            id_tag: None,
        })
        .await?;

    // The writer, fed as fast as the producer can: capacity for every row so none drop.
    let capacity = usize::try_from(rows)?;
    let (tx, handle) = TelemetryWriter::spawn_with(
        store.clone(),
        WriterConfig {
            batch_interval: Duration::from_millis(100),
            capacity,
            max_batch_rows: 1000,
        },
    );
    let start = Instant::now();
    for i in 0..rows {
        let _ = tx.try_send(sample(session.id, i));
    }
    drop(tx);
    let stats = handle.await?;
    let batched = start.elapsed();
    println!(
        "batched writer: {} rows in {} transactions, {batched:.2?}: {:.0} rows/s ({} dropped)",
        stats.written,
        stats.batches,
        rate(rows, batched),
        stats.dropped
    );

    let single_rows = (rows / 10).max(1);
    let start = Instant::now();
    for i in 0..single_rows {
        store
            .insert_telemetry(&[sample(session.id, rows + i)])
            .await?;
    }
    let single = start.elapsed();
    println!(
        "one transaction per row: {single_rows} rows, {single:.2?}: {:.0} rows/s",
        rate(single_rows, single)
    );
    store.close().await;
    Ok(())
}

fn main() {
    let rows = std::env::var("TELEMETRY_BENCH_ROWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000_u32);
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("runtime: {e}");
            std::process::exit(1);
        }
    };
    if let Err(e) = runtime.block_on(bench(rows)) {
        eprintln!("telemetry_store bench: {e}");
        std::process::exit(1);
    }
}
