//! Telemetry samples per second into SQLite and the bytes each takes on disk. The
//! service's batching writer (one transaction per batch, samples in chunks) on a fresh
//! temporary file in WAL mode with `synchronous = NORMAL` (the store's settings); in
//! the same run, the baseline: a plain Python `sqlite3` script
//! (`benches/telemetry_baseline.py`) writing the same samples a row each, into the
//! row-per-sample table and index the store used before chunks, with the same pragmas.
//! The bench prints both rates, their ratio and both sizes. The samples are a simulated
//! session's (the improved mode on the e-Series at 500 Hz, the paper's 4°/4° start):
//! sensor noise and all, as a station stores them. A measurement, not a test: nothing
//! fails on the figures.
//!
//! The service has no one-transaction-per-sample mode (its writer always batches; what a
//! crash can lose is one batch interval), so none is measured.
//!
//! Run: `cargo bench --bench telemetry_store` (`TELEMETRY_BENCH_ROWS=N`, default 20000).
//! Needs `python3`.

use std::io::Write as _;
use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::json;
use teslacharge::bay::Scenario;
use teslacharge::control::Mode;
use teslacharge::evaluation::run::{RunConfig, TracePhase, run};
use teslacharge::sim::robot::UrModel;
use teslacharge::store::{
    NewSession, SessionId, SessionSample, SessionState, Store, TelemetrySample, TelemetryWriter,
    WriterConfig,
};

/// `rows` samples of simulated sessions, one after another (each starting where the last
/// ended): what the station's control loop hands the writer during plug-in and plug-out.
fn simulated_samples(rows: usize) -> Result<Vec<TelemetrySample>, Box<dyn std::error::Error>> {
    let mut cfg = RunConfig::new(Mode::Improved);
    cfg.world.robot = UrModel::ESeriesUr10e;
    let mut trace = Vec::new();
    let result = run(&Scenario::default(), &cfg, Some(&mut trace))?;
    if !result.success {
        return Err(format!("the simulated session failed: {:?}", result.failure).into());
    }
    let one: Vec<TelemetrySample> = trace
        .iter()
        .filter_map(|r| {
            let phase = match r.phase {
                TracePhase::PlugIn => SessionState::PluggingIn,
                TracePhase::PlugOut => SessionState::PluggingOut,
                // The station stores no samples while it charges.
                TracePhase::Dwell => return None,
            };
            let [fx, fy, fz, tx, ty, tz] = r.wrench_c;
            let [vx, vy, vz, wx, wy, wz] = r.twist_c;
            let (ax, ay, yaw) = (
                r.theta_x_deg.to_radians(),
                r.theta_y_deg.to_radians(),
                r.yaw_deg.to_radians(),
            );
            Some(TelemetrySample {
                t_s: r.t_s,
                phase,
                force_n: [fx, fy, fz],
                torque_nm: [tx, ty, tz],
                // No estimate error in this scenario's angles: the two agree.
                theta_x_rad: ax,
                theta_y_rad: ay,
                yaw_rad: yaw,
                true_theta_x_rad: ax,
                true_theta_y_rad: ay,
                true_yaw_rad: yaw,
                depth_m: r.depth_measured_mm / 1000.0,
                twist_linear_m_s: [vx, vy, vz],
                twist_angular_rad_s: [wx, wy, wz],
            })
        })
        .collect();
    let span = one.last().map_or(0.0, |s| s.t_s) + 0.002;
    let mut out = Vec::with_capacity(rows);
    for k in 0_u32.. {
        for s in &one {
            if out.len() == rows {
                return Ok(out);
            }
            out.push(TelemetrySample {
                t_s: s.t_s + f64::from(k) * span,
                ..*s
            });
        }
    }
    Ok(out)
}

/// The samples as the baseline reads them: one CSV line each, SI, in the columns of the
/// row-per-sample table (NaN as an empty field, SQLite's NULL).
fn write_rows_csv(path: &Path, samples: &[TelemetrySample]) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    for s in samples {
        write!(out, "{},{}", s.t_s, s.phase.as_str())?;
        let angles = [s.theta_x_rad, s.theta_y_rad, s.yaw_rad, s.depth_m];
        let truth = [s.true_theta_x_rad, s.true_theta_y_rad, s.true_yaw_rad];
        let values = s
            .force_n
            .iter()
            .chain(&s.torque_nm)
            .chain(&angles)
            .chain(&s.twist_linear_m_s)
            .chain(&s.twist_angular_rad_s)
            .chain(&truth);
        for x in values {
            if x.is_nan() {
                write!(out, ",")?;
            } else {
                write!(out, ",{x}")?;
            }
        }
        writeln!(out)?;
    }
    out.flush()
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

/// The Python baseline (`benches/telemetry_baseline.py`) on `path`: the rows of
/// `rows_csv` in transactions of `per_transaction`; its rows per second.
fn python(
    path: &Path,
    session: SessionId,
    rows_csv: &Path,
    per_transaction: u32,
) -> Result<f64, Box<dyn std::error::Error>> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/telemetry_baseline.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(path)
        .arg(session.to_string())
        .arg(rows_csv)
        .arg(per_transaction.to_string())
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
    let samples = simulated_samples(usize::try_from(rows)?)?;
    let rows_csv = dir.path().join("rows.csv");
    write_rows_csv(&rows_csv, &samples)?;

    // The batching writer, fed as fast as the producer can: capacity for every row so
    // none drop. Then the file's growth per sample.
    let path = dir.path().join("batched.db");
    let (session, empty_bytes) = fresh(&path).await?;
    let store = Store::open(&path).await?;
    let (tx, handle) = TelemetryWriter::spawn_with(
        store.clone(),
        WriterConfig {
            batch_interval: Duration::from_millis(100),
            capacity: samples.len(),
            max_batch_rows: 1000,
        },
    );
    let start = Instant::now();
    for sample in &samples {
        let _ = tx.try_send(SessionSample {
            session_id: session,
            sample: *sample,
        });
    }
    drop(tx);
    let stats = handle.await?;
    let batched = start.elapsed();
    let back = store.telemetry(&session).await?;
    store.close().await;
    if back.len() != samples.len() {
        return Err(format!("stored {} of {} samples", back.len(), samples.len()).into());
    }
    let bytes = std::fs::metadata(&path)?.len().saturating_sub(empty_bytes);
    let ours = rate(rows, batched);
    let ours_bytes = bytes as f64 / f64::from(rows);
    println!(
        "batched writer: {} samples in {} transactions, {batched:.2?}: {ours:.0} samples/s ({} dropped); {ours_bytes:.1} bytes per sample on disk",
        stats.written, stats.batches, stats.dropped,
    );

    // The baseline, in the same run on the same machine: the same samples, a row each,
    // in the row-per-sample table, from Python's sqlite3 with executemany.
    let path = dir.path().join("python.db");
    let (session, empty_bytes) = fresh(&path).await?;
    let python_rate = python(&path, session, &rows_csv, 1000)?;
    let python_bytes =
        std::fs::metadata(&path)?.len().saturating_sub(empty_bytes) as f64 / f64::from(rows);
    println!(
        "Python sqlite3 baseline (a row per sample, 1000-row transactions): {python_rate:.0} samples/s; {python_bytes:.1} bytes per sample on disk"
    );
    println!(
        "ratio (ours / baseline): {:.2}x the rate, {:.3}x the bytes",
        ours / python_rate,
        ours_bytes / python_bytes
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
