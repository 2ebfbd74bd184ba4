//! Telemetry: every control cycle of plug-in and plug-out, written in batches.
//!
//! The control loop must never wait for the disk. It owns a [`TelemetryTx`] and calls
//! [`TelemetryTx::try_send`], which never blocks: when the bounded channel is full (the
//! disk is slower than the loop for longer than the channel holds) the sample is
//! dropped and counted ([`TelemetryTx::dropped`]), the loop goes on. The writer task
//! ([`TelemetryWriter::spawn`]) collects samples and writes each batch in one
//! transaction, every `batch_interval` or as soon as `max_batch_rows` are waiting,
//! whichever comes first; one transaction per batch is what makes SQLite keep up (a
//! transaction per row pays a WAL append and sync each).
//!
//! On disk a session's samples are chunks of up to 500 ([`super::chunk`] has the
//! encoding and why): each commit appends to the session's last chunk, re-encoding it,
//! until it is full, so a sample costs about 30 bytes instead of a row's 270, and a
//! batch costs a statement or two instead of one per row (see
//! `benches/telemetry_store.rs`). Values are kept to a fixed resolution, finer than the
//! sensor's and the arm's: forces to 0.01 N, torques to 0.001 N·m, angles to 1 µrad,
//! lengths to 1 µm, times to 1 µs.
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
//! the units its header names (degrees, mm). A NaN (a value the sensor did not give) is
//! kept and read back as NaN.

use std::fmt::Write as _;
use std::num::NonZeroU32;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use serde::Serialize;
use sqlx::Row;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use utoipa::ToSchema;

use super::chunk::{self, MAX_CHUNK_SAMPLES};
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

/// Which of a session's samples to read: a time range (inclusive, in the samples' own
/// `t_s`) and one sample in `every` of those in it. Only valid windows exist: the bounds
/// are finite and in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryWindow {
    from_s: Option<f64>,
    to_s: Option<f64>,
    every: NonZeroU32,
}

/// Why a window was refused: which bound, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WindowError {
    /// A bound is NaN or infinite.
    #[error("{0} must be a finite number of seconds")]
    NotFinite(&'static str),
    /// `from_s` is after `to_s`.
    #[error("from_s ({from_s}) is after to_s ({to_s})")]
    Reversed {
        /// The start asked for.
        from_s: String,
        /// The end asked for.
        to_s: String,
    },
}

impl TelemetryWindow {
    /// Every sample.
    pub const ALL: Self = Self {
        from_s: None,
        to_s: None,
        every: NonZeroU32::MIN,
    };

    /// The samples with `from_s <= t_s <= to_s` (an absent bound does not limit), and of
    /// those the first and then one in `every`.
    ///
    /// # Errors
    /// A bound is not finite, or `from_s > to_s`.
    pub fn new(
        from_s: Option<f64>,
        to_s: Option<f64>,
        every: NonZeroU32,
    ) -> Result<Self, WindowError> {
        if from_s.is_some_and(|t| !t.is_finite()) {
            return Err(WindowError::NotFinite("from_s"));
        }
        if to_s.is_some_and(|t| !t.is_finite()) {
            return Err(WindowError::NotFinite("to_s"));
        }
        if let (Some(from), Some(to)) = (from_s, to_s)
            && from > to
        {
            return Err(WindowError::Reversed {
                from_s: from.to_string(),
                to_s: to.to_string(),
            });
        }
        Ok(Self {
            from_s,
            to_s,
            every,
        })
    }

    fn contains(&self, t_s: f64) -> bool {
        self.from_s.is_none_or(|from| t_s >= from) && self.to_s.is_none_or(|to| t_s <= to)
    }
}

/// The chunk rows of a session in `seq` order, as `(seq, samples, data)`.
type ChunkRow = (i64, i64, Vec<u8>);

/// Appends `samples` to the telemetry of the session whose id is `session_id` (its text,
/// as stored), inside `tx`: into its last chunk while it has room (re-encoding it), then
/// into new chunks of [`MAX_CHUNK_SAMPLES`].
async fn append_chunks(
    tx: &mut sqlx::SqliteConnection,
    session_id: &str,
    samples: &[TelemetrySample],
) -> Result<(), StoreError> {
    if samples.is_empty() {
        return Ok(());
    }
    let last: Option<ChunkRow> = sqlx::query_as(
        "SELECT seq, samples, data FROM telemetry_chunks WHERE session_id = ? \
         ORDER BY seq DESC LIMIT 1",
    )
    .bind(session_id)
    .fetch_optional(&mut *tx)
    .await?;
    let (mut seq, mut open) = match last {
        None => (0, Vec::new()),
        Some((seq, n, data)) if usize::try_from(n).is_ok_and(|n| n < MAX_CHUNK_SAMPLES) => {
            match chunk::decode(&data) {
                Ok(open) => (seq, open),
                Err(error) => {
                    // Keep what is there for an operator to look at; write after it.
                    tracing::warn!(session_id, seq, %error, "telemetry chunk unreadable; starting a new one");
                    (seq + 1, Vec::new())
                }
            }
        }
        Some((seq, _, _)) => (seq + 1, Vec::new()),
    };
    let mut rest = samples;
    loop {
        let take = (MAX_CHUNK_SAMPLES - open.len()).min(rest.len());
        open.extend_from_slice(&rest[..take]);
        rest = &rest[take..];
        let (min_t_s, max_t_s) = chunk::time_span(&open).unwrap_or((f64::MIN, f64::MAX));
        sqlx::query(
            "INSERT INTO telemetry_chunks (session_id, seq, min_t_s, max_t_s, samples, data) \
             VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT (session_id, seq) DO UPDATE SET \
             min_t_s = excluded.min_t_s, max_t_s = excluded.max_t_s, \
             samples = excluded.samples, data = excluded.data",
        )
        .bind(session_id)
        .bind(seq)
        .bind(min_t_s)
        .bind(max_t_s)
        .bind(i64::try_from(open.len()).unwrap_or(i64::MAX))
        .bind(chunk::encode(&open))
        .execute(&mut *tx)
        .await?;
        if rest.is_empty() {
            return Ok(());
        }
        seq += 1;
        open.clear();
    }
}

/// A row of the first schema's `telemetry` table (one row per sample) as a sample.
fn sample_from_row_v1(row: &sqlx::sqlite::SqliteRow) -> Result<TelemetrySample, StoreError> {
    let get = |column: &str| -> Result<f64, StoreError> {
        Ok(row.try_get::<Option<f64>, _>(column)?.unwrap_or(f64::NAN))
    };
    let state: String = row.try_get("state")?;
    Ok(TelemetrySample {
        t_s: row.try_get("t_s")?,
        phase: state
            .parse()
            .map_err(|e: super::session::UnknownState| StoreError::Corrupt {
                what: "telemetry.state",
                detail: e.to_string(),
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
}

impl Store {
    /// Writes `samples` in one transaction (the writer's batch), appending each session's
    /// to its chunks in the order given.
    ///
    /// # Errors
    /// The database fails (nothing of the batch is written).
    pub async fn insert_telemetry(&self, samples: &[SessionSample]) -> Result<(), StoreError> {
        // Each session's samples, in order; a batch holds one or two sessions.
        let mut sessions: Vec<(SessionId, Vec<TelemetrySample>)> = Vec::new();
        for s in samples {
            match sessions.iter_mut().find(|(id, _)| *id == s.session_id) {
                Some((_, own)) => own.push(s.sample),
                None => sessions.push((s.session_id, vec![s.sample])),
            }
        }
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        for (id, own) in &sessions {
            append_chunks(&mut tx, &id.to_string(), own).await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// A session's telemetry in time order.
    ///
    /// # Errors
    /// The database fails or a stored chunk is corrupt.
    pub async fn telemetry(
        &self,
        session_id: &SessionId,
    ) -> Result<Vec<TelemetrySample>, StoreError> {
        self.telemetry_window(session_id, &TelemetryWindow::ALL)
            .await
    }

    /// The samples of a session in `window`, in time order. Reads only the chunks that
    /// overlap the window.
    ///
    /// # Errors
    /// The database fails or a stored chunk is corrupt.
    pub async fn telemetry_window(
        &self,
        session_id: &SessionId,
        window: &TelemetryWindow,
    ) -> Result<Vec<TelemetrySample>, StoreError> {
        let chunks: Vec<(i64, Vec<u8>)> = sqlx::query_as(
            "SELECT seq, data FROM telemetry_chunks WHERE session_id = ? \
             AND (? IS NULL OR max_t_s >= ?) AND (? IS NULL OR min_t_s <= ?) ORDER BY seq",
        )
        .bind(session_id.to_string())
        .bind(window.from_s)
        .bind(window.from_s)
        .bind(window.to_s)
        .bind(window.to_s)
        .fetch_all(self.pool())
        .await?;
        let mut samples = Vec::new();
        for (seq, data) in &chunks {
            let decoded = chunk::decode(data).map_err(|e| StoreError::Corrupt {
                what: "telemetry_chunks.data",
                detail: format!("session {session_id}, chunk {seq}: {e}"),
            })?;
            samples.extend(decoded.into_iter().filter(|s| window.contains(s.t_s)));
        }
        let every = usize::try_from(window.every.get()).unwrap_or(usize::MAX);
        if every > 1 {
            samples = samples.into_iter().step_by(every).collect();
        }
        Ok(samples)
    }

    /// Converts the rows of the first telemetry schema (one row per sample, renamed
    /// `telemetry_rows_v1` by migration 5) into chunks, one session per transaction, and
    /// drops the old table; then vacuums, so the file gives the space back. A conversion
    /// cut short (a crash, a kill) resumes on the next open: a session's rows are deleted
    /// in the transaction that writes its chunks.
    pub(super) async fn convert_telemetry_rows_v1(&self) -> Result<(), StoreError> {
        let exists: Option<String> = sqlx::query_scalar(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name = 'telemetry_rows_v1'",
        )
        .fetch_optional(self.pool())
        .await?;
        if exists.is_none() {
            return Ok(());
        }
        let sessions: Vec<String> =
            sqlx::query_scalar("SELECT DISTINCT session_id FROM telemetry_rows_v1")
                .fetch_all(self.pool())
                .await?;
        let mut converted = 0_usize;
        for session_id in &sessions {
            let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
            let rows = sqlx::query(
                "SELECT * FROM telemetry_rows_v1 WHERE session_id = ? ORDER BY t_s, rowid",
            )
            .bind(session_id)
            .fetch_all(&mut *tx)
            .await?;
            let samples = rows
                .iter()
                .map(sample_from_row_v1)
                .collect::<Result<Vec<_>, _>>()?;
            append_chunks(&mut tx, session_id, &samples).await?;
            sqlx::query("DELETE FROM telemetry_rows_v1 WHERE session_id = ?")
                .bind(session_id)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            converted += samples.len();
        }
        sqlx::query("DROP TABLE telemetry_rows_v1")
            .execute(self.pool())
            .await?;
        if converted > 0 {
            tracing::info!(
                samples = converted,
                sessions = sessions.len(),
                "telemetry converted to chunks; vacuuming the file"
            );
            sqlx::query("VACUUM").execute(self.pool()).await?;
        }
        Ok(())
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
