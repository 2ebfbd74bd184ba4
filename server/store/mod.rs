//! The station's memory: sessions and their state history, telemetry, API keys and
//! controller parameter sets, in one SQLite file (sqlx).
//!
//! # Why it looks like this
//!
//! - **One file, WAL mode.** A station is one machine; SQLite needs no server and the
//!   write-ahead log lets the API read sessions and telemetry while the telemetry writer
//!   appends. `synchronous = NORMAL` (the usual WAL pairing): a committed transaction
//!   survives a crash of the process; a power cut may lose the last few transactions but
//!   never corrupts the file. Foreign keys are on; a 5 s busy timeout absorbs the
//!   short write locks of concurrent writers.
//! - **Migrations are embedded** (`include_str!` of each file of `migrations/`, listed in
//!   [`MIGRATIONS`]) and run by [`Store::open`], so a new binary upgrades the file it is
//!   pointed at. They are sqlx's `Migration`s with the checksum sqlx computes, so a file
//!   migrated by `sqlx::migrate!()` is recognised. Not the macro itself: it would build
//!   sqlx's compile-time query machinery, SQLite included, a second time for the host,
//!   a minute of every clean build, for a list of one file.
//! - **Queries are checked at run time** (`sqlx::query`, not `query!`): building needs no
//!   `DATABASE_URL`; every query is exercised by the tests instead.
//! - **Typed rows, parsed at the edge.** Enums ([`SessionState`], [`Role`],
//!   [`Provenance`]) are parsed when read, and a stored value that does not parse is a
//!   [`StoreError::Corrupt`], not a panic. Times are Unix milliseconds (`*_at_ms`).
//! - **Writes that must agree happen in one transaction**: a session's state and its
//!   event row; the interrupted sessions and their stations' locks; the active flag of
//!   parameter sets. Such transactions start with `BEGIN IMMEDIATE`, which takes the
//!   write lock first, so two writers queue on the busy timeout instead of failing on a
//!   lock upgrade.
//! - **The control loop never waits on the store**: it hands samples to
//!   [`TelemetryWriter`] with a non-blocking `try_send`; see [`telemetry`] for what a
//!   crash can lose.
//!
//! The submodules: [`session`] (the session state machine's table and the sessions,
//! events and stations), [`keys`] (API keys), [`params`] (parameter sets),
//! [`telemetry`] (the batching writer and the read-back, CSV included) over [`chunk`]
//! (how samples lie on disk), [`charging`]
//! (a charge's EVSE polls) and [`ocpp`] (the OCPP charge point's outbox of transaction
//! messages and its transactions).

pub mod charging;
pub mod chunk;
pub mod keys;
pub mod ocpp;
pub mod params;
pub mod session;
pub mod telemetry;

pub use session::Ending;

use std::path::Path;
use std::str::FromStr;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use sqlx::SqlitePool;
use sqlx::migrate::{Migration, MigrationSource, MigrationType, Migrator};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use thiserror::Error;

pub use charging::{ChargingJson, ChargingSample};
pub use keys::{ApiKeyRow, CreatedKey, KeyId, KeyName, Principal, Role};
pub use params::{ParameterSet, ParameterSetId, Provenance};
pub use session::{
    NewSession, SessionEvent, SessionFilter, SessionId, SessionRow, SessionState, StationLock,
};
pub use telemetry::{
    SessionSample, TelemetryCounters, TelemetryJson, TelemetrySample, TelemetryTx, TelemetryWindow,
    TelemetryWriter, WindowError, WriterConfig, WriterStats,
};

/// The store's one error type.
#[derive(Debug, Error)]
pub enum StoreError {
    /// SQLite or the connection pool failed.
    #[error("database: {0}")]
    Database(#[from] sqlx::Error),
    /// The embedded migrations could not be applied.
    #[error("database migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// No session with this id.
    #[error("session {0} not found")]
    SessionNotFound(SessionId),
    /// No station with this id.
    #[error("station {0:?} not found")]
    StationNotFound(String),
    /// The session state machine does not allow this transition.
    #[error("session {id}: transition {from} -> {to} is not allowed")]
    TransitionRefused {
        /// The session.
        id: SessionId,
        /// Its current state.
        from: SessionState,
        /// The state asked for.
        to: SessionState,
    },
    /// This target state carries an outcome: use `complete` or `end` instead.
    #[error("state {0} needs an outcome: use Store::complete_session or Store::end_session")]
    OutcomeRequired(SessionState),
    /// No API key with this id.
    #[error("API key {0} not found")]
    KeyNotFound(KeyId),
    /// No parameter set with this id.
    #[error("parameter set {0} not found")]
    ParameterSetNotFound(ParameterSetId),
    /// A value from outside did not parse (a name, a role, a provenance).
    #[error("invalid {what}: {detail}")]
    Invalid {
        /// What was being parsed.
        what: &'static str,
        /// Why it was refused.
        detail: String,
    },
    /// A stored value does not parse: the file was edited by hand or by a newer binary.
    #[error("stored {what} is corrupt: {detail}")]
    Corrupt {
        /// Which column.
        what: &'static str,
        /// What was found.
        detail: String,
    },
    /// A JSON value could not be written.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The operating system's random source failed (API keys, session ids).
    #[error("operating system random source: {0}")]
    Random(String),
}

/// A handle on the database: cheap to clone (a connection pool).
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
}

/// How long a writer waits for another's write lock before giving up.
const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// The schema's migrations, in order: `(version, description, file contents)`, as
/// `sqlx migrate` names them (`migrations/{version:04}_{description}.sql`, the
/// description with `_` for spaces). A test checks this list against the folder.
pub const MIGRATIONS: &[(i64, &str, &str)] = &[
    (
        1,
        "initial",
        include_str!("../../migrations/0001_initial.sql"),
    ),
    (
        2,
        "true angles",
        include_str!("../../migrations/0002_true_angles.sql"),
    ),
    (
        3,
        "charging",
        include_str!("../../migrations/0003_charging.sql"),
    ),
    (4, "ocpp", include_str!("../../migrations/0004_ocpp.sql")),
    (
        5,
        "telemetry chunks",
        include_str!("../../migrations/0005_telemetry_chunks.sql"),
    ),
];

/// Migrations (all of [`MIGRATIONS`]; its first few in a test of an older schema) as
/// sqlx's migration source.
#[derive(Debug)]
struct Embedded(&'static [(i64, &'static str, &'static str)]);

impl MigrationSource<'static> for Embedded {
    fn resolve(
        self,
    ) -> std::pin::Pin<
        Box<
            dyn std::future::Future<Output = Result<Vec<Migration>, sqlx::error::BoxDynError>>
                + Send,
        >,
    > {
        let migrations = self
            .0
            .iter()
            .map(|&(version, description, sql)| {
                Migration::new(
                    version,
                    description.into(),
                    MigrationType::Simple,
                    sql.into(),
                    sql.starts_with("-- no-transaction"),
                )
            })
            .collect();
        Box::pin(async move { Ok(migrations) })
    }
}

impl Store {
    /// Opens (creating if missing) the database file at `path`, in WAL mode with foreign
    /// keys on, and applies the migrations.
    ///
    /// # Errors
    /// The file cannot be opened or created, or a migration fails.
    pub async fn open(path: impl AsRef<Path>) -> Result<Self, StoreError> {
        let options = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(BUSY_TIMEOUT);
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await?;
        Self::migrate(pool).await
    }

    /// An empty database in memory (one connection, gone when the store is dropped).
    ///
    /// # Errors
    /// A migration fails.
    pub async fn open_in_memory() -> Result<Self, StoreError> {
        let options = SqliteConnectOptions::from_str("sqlite::memory:")?.foreign_keys(true);
        // Every connection to `:memory:` is its own database: keep exactly one, forever.
        let pool = SqlitePoolOptions::new()
            .max_connections(1)
            .min_connections(1)
            .idle_timeout(None)
            .max_lifetime(None)
            .connect_with(options)
            .await?;
        Self::migrate(pool).await
    }

    async fn migrate(pool: SqlitePool) -> Result<Self, StoreError> {
        Migrator::new(Embedded(MIGRATIONS))
            .await?
            .run(&pool)
            .await?;
        let store = Self { pool };
        store.convert_telemetry_rows_v1().await?;
        Ok(store)
    }

    /// Closes the pool, waiting for connections in use to be returned (checkpoints the
    /// WAL when the last connection closes).
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Whether the database answers (`SELECT 1`), for a readiness probe.
    ///
    /// # Errors
    /// The database fails.
    pub async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// The pool, for the submodules.
    pub(crate) fn pool(&self) -> &SqlitePool {
        &self.pool
    }
}

/// Now as Unix milliseconds (0 before 1970: a clock that wrong is not worth a panic):
/// the store's times, and the wall-clock times OCPP carries.
#[must_use]
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

/// Unix milliseconds as RFC 3339 (UTC, millisecond precision when not whole seconds):
/// how the API and OCPP write the store's times.
#[must_use]
pub fn rfc3339(ms: i64) -> String {
    let nanos = i128::from(ms) * 1_000_000;
    time::OffsetDateTime::from_unix_timestamp_nanos(nanos)
        .ok()
        .and_then(|t| {
            t.format(&time::format_description::well_known::Rfc3339)
                .ok()
        })
        // Out of the calendar's range: a stored time that wrong is shown as the epoch
        // rather than failing the whole response.
        .unwrap_or_else(|| "1970-01-01T00:00:00Z".to_owned())
}

/// Fills `buf` from the operating system's random source.
pub(crate) fn os_random(buf: &mut [u8]) -> Result<(), StoreError> {
    use rand::TryRng;
    rand::rngs::SysRng
        .try_fill_bytes(buf)
        .map_err(|e| StoreError::Random(e.to_string()))
}

#[cfg(test)]
pub(crate) mod test_support {
    use super::Store;

    /// A store on a fresh file in a temporary directory (kept alive by the returned guard).
    pub(crate) async fn temp_store() -> (Store, tempfile::TempDir) {
        let dir = tempfile::tempdir().expect("temp dir");
        let store = Store::open(dir.path().join("test.db"))
            .await
            .expect("open store");
        (store, dir)
    }
}

#[cfg(test)]
mod tests;
