//! Telemetry rows per second into SQLite: the batching writer (one transaction per
//! batch) against one transaction per row, each on a fresh temporary file in WAL mode
//! with `synchronous = NORMAL` (the store's settings), and the bytes each sample adds
//! to the file. In the same run, the baseline: a plain Python `sqlite3` script
//! (`benches/telemetry_baseline.py`) writing the same rows into the same table and
//! index with the same pragmas; the bench prints our rate over its. A measurement, not a
//! test: nothing fails on the figures.
//!
//! Run: `cargo bench --bench telemetry_store` (`TELEMETRY_BENCH_ROWS=N`, default 20000;
//! the per-row cases write a tenth of that). Needs `python3`.

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::json;
use teslacharge::store::{
    NewSession, SessionId, SessionSample, SessionState, Store, TelemetrySample, TelemetryWriter,
    WriterConfig,
};

fn sample(session_id: SessionId, i: u32) -> SessionSample {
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

/// A new database file with the store's schema, a station and a session; its size with
/// nothing else in it (the store closed, so the WAL is checkpointed into the file).
async fn fresh(path: &Path) -> Result<(SessionId, u64), Box<dyn std::error::Error>> {
    let store = Store::open(path).await?;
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
    store.close().await;
    Ok((session.id, std::fs::metadata(path)?.len()))
}

/// The Python baseline (`benches/telemetry_baseline.py`) on `path`: rows per second.
fn python(
    path: &Path,
    session: SessionId,
    rows: u32,
    per_transaction: u32,
) -> Result<f64, Box<dyn std::error::Error>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/telemetry_baseline.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(path)
        .arg(session.to_string())
        .args([rows, per_transaction, 0].map(|n| n.to_string()))
        .output()?;
    if !out.status.success() {
        return Err(format!(
            "the Python baseline failed: {}",
            String::from_utf8_lossy(&out.stderr)
        )
        .into());
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    v["rows_per_s"]
        .as_f64()
        .ok_or_else(|| "the Python baseline printed no rows_per_s".into())
}

#[allow(clippy::cast_precision_loss)]
async fn bench(rows: u32) -> Result<(), Box<dyn std::error::Error>> {
    let dir = tempfile::tempdir()?;

    // The batching writer, fed as fast as the producer can: capacity for every row so
    // none drop. Then the file's growth per sample.
    let path = dir.path().join("batched.db");
    let (session, empty_bytes) = fresh(&path).await?;
    let store = Store::open(&path).await?;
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
        let _ = tx.try_send(sample(session, i));
    }
    drop(tx);
    let stats = handle.await?;
    let batched = start.elapsed();
    store.close().await;
    let bytes = std::fs::metadata(&path)?.len().saturating_sub(empty_bytes);
    let ours_batched = rate(rows, batched);
    println!(
        "batched writer: {} rows in {} transactions, {batched:.2?}: {ours_batched:.0} rows/s ({} dropped); {:.0} bytes per sample on disk (table and index)",
        stats.written,
        stats.batches,
        stats.dropped,
        bytes as f64 / f64::from(rows)
    );

    let single_rows = (rows / 10).max(1);
    let path = dir.path().join("single.db");
    let (session, _) = fresh(&path).await?;
    let store = Store::open(&path).await?;
    let start = Instant::now();
    for i in 0..single_rows {
        store.insert_telemetry(&[sample(session, i)]).await?;
    }
    let single = start.elapsed();
    store.close().await;
    let ours_single = rate(single_rows, single);
    println!("one transaction per row: {single_rows} rows, {single:.2?}: {ours_single:.0} rows/s");

    // The baseline, in the same run on the same machine: the same rows, table, index and
    // pragmas from Python's sqlite3 with executemany.
    let path = dir.path().join("python-batched.db");
    let (session, _) = fresh(&path).await?;
    let python_batched = python(&path, session, rows, 1000)?;
    let path = dir.path().join("python-single.db");
    let (session, _) = fresh(&path).await?;
    let python_single = python(&path, session, single_rows, 1)?;
    println!(
        "Python sqlite3 baseline: {python_batched:.0} rows/s in 1000-row transactions, {python_single:.0} rows/s one per transaction"
    );
    println!(
        "ratio (ours / baseline): batched {:.2}x, one per transaction {:.2}x",
        ours_batched / python_batched,
        ours_single / python_single
    );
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
