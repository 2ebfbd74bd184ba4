//! Telemetry: every control cycle of plug-in and plug-out, written in batches.
//!
//! The control loop must never wait for the disk. It owns a [`TelemetryTx`] and calls
//! [`TelemetryTx::try_send`], which never blocks: when the bounded channel is full (the
//! disk is slower than the loop for longer than the channel holds) the sample is
//! dropped and counted ([`TelemetryTx::dropped`]), the loop goes on. The writer task
//! ([`TelemetryWriter::spawn`]) collects samples and writes each batch in one
//! transaction, every `batch_interval` or as soon as `max_batch_rows` are waiting,
//! whichever comes first; one transaction per batch is what makes SQLite keep up (a
//! transaction per row pays a WAL append and sync each), and several rows per INSERT
//! statement what keeps sqlx's round trips off the critical path (see
//! `benches/telemetry_store.rs`).
//!
//! # What a crash can lose
//!
//! A sample is durable once its batch commits. A crash of the process loses the samples
//! still in the channel or the writer's buffer and the batch being written: at most
//! about one batch interval of telemetry (100 ms by default, 50 samples at 500 Hz), plus
//! whatever was queued behind a slow disk. Committed batches survive a process crash;
//! with `synchronous = NORMAL` a power cut may also lose the last few committed batches
//! (never corrupting the file). Session states are not written through this path: they
//! are committed before they are announced ([`super::session`]).
//!
//! A batch that fails to commit is logged once and counted ([`TelemetryTx::failed`]),
//! and the writer carries on: losing telemetry must not stop a charge.
//!
//! Values are SI as everywhere inside (`depth_m`, angles in rad); the CSV converts to
//! the units its header names (degrees, mm). A NaN is stored as NULL (SQLite has no NaN)
//! and read back as NaN.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use serde::Serialize;
use sqlx::Row;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use utoipa::ToSchema;

use super::session::{SessionId, SessionState};
use super::{Store, StoreError};

/// One control cycle, in the one shape it has everywhere: the station's control loop
/// makes it, the writer stores it, the live stream sends it (beside its session's id),
/// the JSON export lists it, the CSV flattens it (angles in degrees, depth in mm, as its
/// header names) and the OpenAPI schema is derived from it.
///
/// `t_s` is the controller's time since the session's first motion; the wrench is the
/// zeroed wrench in the charger frame, the twist the commanded charger-frame twist; the
/// angles are the charger's tilt and yaw against the *estimated* socket (what the
/// station can measure). A value the sensor did not give is NaN inside and `null` in
/// JSON (SQLite stores it as NULL).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct TelemetrySample {
    /// Controller time since the session's first motion (s).
    pub t_s: f64,
    /// The session state the sample was taken in.
    pub phase: SessionState,
    /// Force in the charger frame, x, y, z (N).
    #[schema(value_type = [Option<f64>; 3])]
    pub force_n: [f64; 3],
    /// Torque in the charger frame, x, y, z (N·m).
    #[schema(value_type = [Option<f64>; 3])]
    pub torque_nm: [f64; 3],
    /// Tilt about x against the estimated socket (rad).
    #[schema(value_type = Option<f64>)]
    pub theta_x_rad: f64,
    /// Tilt about y against the estimated socket (rad).
    #[schema(value_type = Option<f64>)]
    pub theta_y_rad: f64,
    /// Yaw about z against the estimated socket (rad).
    #[schema(value_type = Option<f64>)]
    pub yaw_rad: f64,
    /// Tilt about x of the charger (the robot's TCP) against the *true* socket where the
    /// car holds it unloaded (rad), where the station knows it: a simulated station's
    /// physics; `null` on a real station.
    #[schema(value_type = Option<f64>)]
    pub true_theta_x_rad: f64,
    /// Tilt about y of the plug against the true socket (rad), or `null`.
    #[schema(value_type = Option<f64>)]
    pub true_theta_y_rad: f64,
    /// Yaw about z of the plug against the true socket (rad), or `null`.
    #[schema(value_type = Option<f64>)]
    pub true_yaw_rad: f64,
    /// Insertion depth (m; positive inside).
    #[schema(value_type = Option<f64>)]
    pub depth_m: f64,
    /// Commanded linear velocity in the charger frame (m/s).
    #[schema(value_type = [Option<f64>; 3])]
    pub twist_linear_m_s: [f64; 3],
    /// Commanded angular velocity in the charger frame (rad/s).
    #[schema(value_type = [Option<f64>; 3])]
    pub twist_angular_rad_s: [f64; 3],
}

/// A sample on its way to the store: the session it belongs to, and the sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionSample {
    /// The session it belongs to.
    pub session_id: SessionId,
    /// The sample.
    pub sample: TelemetrySample,
}

/// The writer's tuning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterConfig {
    /// The longest a sample waits before its batch is written (at least 1 ms).
    pub batch_interval: Duration,
    /// Samples the channel holds; more are dropped (at least 1).
    pub capacity: usize,
    /// Write as soon as this many samples wait (at least 1).
    pub max_batch_rows: usize,
}

impl Default for WriterConfig {
    /// 100 ms, 8192 samples (16 s at 500 Hz), batches of at most 1000 rows.
    fn default() -> Self {
        Self {
            batch_interval: Duration::from_millis(100),
            capacity: 8192,
            max_batch_rows: 1000,
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    written: AtomicU64,
    dropped: AtomicU64,
    failed: AtomicU64,
    batches: AtomicU64,
}

/// The control loop's end of the writer: cheap to clone, never blocks. The writer stops
/// when the last clone is dropped.
#[derive(Debug, Clone)]
pub struct TelemetryTx {
    tx: mpsc::Sender<SessionSample>,
    counters: Arc<Counters>,
}

impl TelemetryTx {
    /// Hands a sample to the writer without waiting. Returns `false` (and counts the
    /// sample as dropped) when the channel is full or the writer has stopped.
    pub fn try_send(&self, sample: SessionSample) -> bool {
        if self.tx.try_send(sample).is_ok() {
            true
        } else {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// A handle on the counters that does not keep the writer alive (for `/metrics`).
    #[must_use]
    pub fn counters(&self) -> TelemetryCounters {
        TelemetryCounters(Arc::clone(&self.counters))
    }

    /// Samples committed to the database so far.
    #[must_use]
    pub fn written(&self) -> u64 {
        self.counters.written.load(Ordering::Relaxed)
    }

    /// Samples dropped because the channel was full or closed.
    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }

    /// Samples lost because their batch failed to commit.
    #[must_use]
    pub fn failed(&self) -> u64 {
        self.counters.failed.load(Ordering::Relaxed)
    }

    /// Transactions committed so far.
    #[must_use]
    pub fn batches(&self) -> u64 {
        self.counters.batches.load(Ordering::Relaxed)
    }
}

/// The writer's counters, readable after every [`TelemetryTx`] is gone.
#[derive(Debug, Clone)]
pub struct TelemetryCounters(Arc<Counters>);

impl TelemetryCounters {
    /// What the writer has done so far.
    #[must_use]
    pub fn snapshot(&self) -> WriterStats {
        self.0.snapshot()
    }
}

impl Counters {
    fn snapshot(&self) -> WriterStats {
        WriterStats {
            written: self.written.load(Ordering::Relaxed),
            dropped: self.dropped.load(Ordering::Relaxed),
            failed: self.failed.load(Ordering::Relaxed),
            batches: self.batches.load(Ordering::Relaxed),
        }
    }
}

/// What the writer did, returned when it stops.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WriterStats {
    /// Samples committed.
    pub written: u64,
    /// Samples dropped at the channel.
    pub dropped: u64,
    /// Samples lost to failed batches.
    pub failed: u64,
    /// Transactions committed.
    pub batches: u64,
}

/// The batching writer task.
#[derive(Debug)]
pub struct TelemetryWriter;

impl TelemetryWriter {
    /// Starts the writer with `batch_interval`, a channel of `capacity` samples and the
    /// default batch size. It stops, after writing what it holds, when every
    /// [`TelemetryTx`] has been dropped.
    #[must_use]
    pub fn spawn(
        store: Store,
        batch_interval: Duration,
        capacity: usize,
    ) -> (TelemetryTx, JoinHandle<WriterStats>) {
        Self::spawn_with(
            store,
            WriterConfig {
                batch_interval,
                capacity,
                ..WriterConfig::default()
            },
        )
    }

    /// Starts the writer with every knob.
    #[must_use]
    pub fn spawn_with(
        store: Store,
        config: WriterConfig,
    ) -> (TelemetryTx, JoinHandle<WriterStats>) {
        let (tx, rx) = mpsc::channel(config.capacity.max(1));
        let counters = Arc::new(Counters::default());
        let handle = tokio::spawn(run(store, rx, config, Arc::clone(&counters)));
        (TelemetryTx { tx, counters }, handle)
    }
}

async fn run(
    store: Store,
    mut rx: mpsc::Receiver<SessionSample>,
    config: WriterConfig,
    counters: Arc<Counters>,
) -> WriterStats {
    let max_rows = config.max_batch_rows.max(1);
    let mut tick = tokio::time::interval(config.batch_interval.max(Duration::from_millis(1)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut batch: Vec<SessionSample> = Vec::with_capacity(max_rows);
    loop {
        // At least 1: `recv_many` with a limit of 0 returns 0, which means "closed".
        let room = max_rows.saturating_sub(batch.len()).max(1);
        tokio::select! {
            received = rx.recv_many(&mut batch, room) => {
                if received == 0 {
                    // Every sender is gone: write what is left and stop.
                    flush(&store, &mut batch, &counters).await;
                    break;
                }
                if batch.len() >= max_rows {
                    flush(&store, &mut batch, &counters).await;
                }
            }
            _ = tick.tick() => flush(&store, &mut batch, &counters).await,
        }
    }
    counters.snapshot()
}

async fn flush(store: &Store, batch: &mut Vec<SessionSample>, counters: &Counters) {
    if batch.is_empty() {
        return;
    }
    let rows = u64::try_from(batch.len()).unwrap_or(u64::MAX);
    match store.insert_telemetry(batch).await {
        Ok(()) => {
            counters.written.fetch_add(rows, Ordering::Relaxed);
            counters.batches.fetch_add(1, Ordering::Relaxed);
        }
        Err(error) => {
            counters.failed.fetch_add(rows, Ordering::Relaxed);
            tracing::warn!(%error, rows, "telemetry batch lost");
        }
    }
    batch.clear();
}

/// The columns of a telemetry row, in the order every insert binds them.
const COLUMNS: &str = "session_id, t_s, state, fx_n, fy_n, fz_n, \
    tx_nm, ty_nm, tz_nm, theta_x_rad, theta_y_rad, yaw_rad, depth_m, \
    vx_m_s, vy_m_s, vz_m_s, wx_rad_s, wy_rad_s, wz_rad_s, \
    true_theta_x_rad, true_theta_y_rad, true_yaw_rad";
/// Values per row.
const ROW_VALUES: usize = 22;
/// Rows per INSERT statement. Each statement is one round trip to sqlx's SQLite worker
/// thread, which is what a row-at-a-time insert spent its time on (0.28x a Python
/// `executemany`, `benches/telemetry_store.rs`); 45 rows keep a statement under SQLite's
/// historical limit of 999 parameters.
const ROWS_PER_STATEMENT: usize = 45;

/// `INSERT INTO telemetry (…) VALUES (?, …), …` for `rows` rows.
fn insert_sql(rows: usize) -> String {
    let one = format!("({})", vec!["?"; ROW_VALUES].join(", "));
    format!(
        "INSERT INTO telemetry ({COLUMNS}) VALUES {}",
        vec![one; rows].join(", ")
    )
}

/// SQLite has no NaN: it becomes NULL (and is read back as NaN).
fn real(x: f64) -> Option<f64> {
    (!x.is_nan()).then_some(x)
}

impl Store {
    /// Writes `samples` in one transaction (the writer's batch; also the slow path the
    /// bench compares against when called with one sample at a time).
    ///
    /// # Errors
    /// The database fails (nothing of the batch is written).
    pub async fn insert_telemetry(&self, samples: &[SessionSample]) -> Result<(), StoreError> {
        static FULL: std::sync::OnceLock<String> = std::sync::OnceLock::new();
        let full = FULL.get_or_init(|| insert_sql(ROWS_PER_STATEMENT));
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        for chunk in samples.chunks(ROWS_PER_STATEMENT) {
            // A short last chunk gets its own statement (sqlx caches it like the full one).
            let short;
            let sql = if chunk.len() == ROWS_PER_STATEMENT {
                full.as_str()
            } else {
                short = insert_sql(chunk.len());
                short.as_str()
            };
            let mut query = sqlx::query(sql);
            for sample in chunk {
                let r = &sample.sample;
                query = query
                    .bind(sample.session_id.to_string())
                    .bind(r.t_s)
                    .bind(r.phase.as_str());
                for x in r.force_n.iter().chain(&r.torque_nm) {
                    query = query.bind(real(*x));
                }
                for x in [r.theta_x_rad, r.theta_y_rad, r.yaw_rad, r.depth_m] {
                    query = query.bind(real(x));
                }
                for x in r.twist_linear_m_s.iter().chain(&r.twist_angular_rad_s) {
                    query = query.bind(real(*x));
                }
                for x in [r.true_theta_x_rad, r.true_theta_y_rad, r.true_yaw_rad] {
                    query = query.bind(real(x));
                }
            }
            query.execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// A session's telemetry in time order.
    ///
    /// # Errors
    /// The database fails or a stored state is corrupt.
    pub async fn telemetry(
        &self,
        session_id: &SessionId,
    ) -> Result<Vec<TelemetrySample>, StoreError> {
        let rows = sqlx::query("SELECT * FROM telemetry WHERE session_id = ? ORDER BY t_s, rowid")
            .bind(session_id.to_string())
            .fetch_all(self.pool())
            .await?;
        rows.iter()
            .map(|row| {
                let get = |column: &str| -> Result<f64, StoreError> {
                    Ok(row.try_get::<Option<f64>, _>(column)?.unwrap_or(f64::NAN))
                };
                let state: String = row.try_get("state")?;
                Ok(TelemetrySample {
                    t_s: row.try_get("t_s")?,
                    phase: state.parse().map_err(|e: super::session::UnknownState| {
                        StoreError::Corrupt {
                            what: "telemetry.state",
                            detail: e.to_string(),
                        }
                    })?,
                    force_n: [get("fx_n")?, get("fy_n")?, get("fz_n")?],
                    torque_nm: [get("tx_nm")?, get("ty_nm")?, get("tz_nm")?],
                    theta_x_rad: get("theta_x_rad")?,
                    theta_y_rad: get("theta_y_rad")?,
                    yaw_rad: get("yaw_rad")?,
                    true_theta_x_rad: get("true_theta_x_rad")?,
                    true_theta_y_rad: get("true_theta_y_rad")?,
                    true_yaw_rad: get("true_yaw_rad")?,
                    depth_m: get("depth_m")?,
                    twist_linear_m_s: [get("vx_m_s")?, get("vy_m_s")?, get("vz_m_s")?],
                    twist_angular_rad_s: [get("wx_rad_s")?, get("wy_rad_s")?, get("wz_rad_s")?],
                })
            })
            .collect()
    }
}

/// The CSV header: SI but for the angles (degrees) and the depth (mm), as named. The
/// angles against the true socket come last (`NaN` where the station does not know it).
pub const CSV_HEADER: &str = "t_s,phase,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,theta_x_deg,\
theta_y_deg,yaw_deg,depth_mm,vx_m_s,vy_m_s,vz_m_s,wx_rad_s,wy_rad_s,wz_rad_s,\
true_theta_x_deg,true_theta_y_deg,true_yaw_deg";

/// Renders rows as CSV under [`CSV_HEADER`], one line per row, `\n`-terminated.
#[must_use]
pub fn telemetry_csv(rows: &[TelemetrySample]) -> String {
    let mut out = String::with_capacity(64 + rows.len() * 160);
    out.push_str(CSV_HEADER);
    out.push('\n');
    for r in rows {
        let values = [
            r.force_n[0],
            r.force_n[1],
            r.force_n[2],
            r.torque_nm[0],
            r.torque_nm[1],
            r.torque_nm[2],
            r.theta_x_rad.to_degrees(),
            r.theta_y_rad.to_degrees(),
            r.yaw_rad.to_degrees(),
            r.depth_m * 1000.0,
        ];
        // Writing to a String cannot fail.
        let _ = write!(out, "{},{}", r.t_s, r.phase.as_str());
        let twist = r.twist_linear_m_s.iter().chain(&r.twist_angular_rad_s);
        let truth = [r.true_theta_x_rad, r.true_theta_y_rad, r.true_yaw_rad].map(f64::to_degrees);
        for x in values.iter().chain(twist).chain(&truth) {
            let _ = write!(out, ",{x}");
        }
        out.push('\n');
    }
    out
}

/// A session's telemetry as JSON (`GET /api/v1/sessions/{id}/telemetry?format=json` and
/// `teslacharge export --format json`): SI throughout, unit-suffixed names, the vectors
/// as arrays. A value the store holds as NaN (SQLite's NULL) is written `null`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TelemetryJson {
    /// The session.
    #[schema(value_type = String)]
    pub session_id: SessionId,
    /// Every sample, in time order.
    pub samples: Vec<TelemetrySample>,
}

/// Samples in the JSON shape (serde_json writes a NaN as `null`).
#[must_use]
pub fn telemetry_json(session_id: SessionId, samples: &[TelemetrySample]) -> TelemetryJson {
    TelemetryJson {
        session_id,
        samples: samples.to_vec(),
    }
}
