//! Sessions, their state history and the stations' locks.
//!
//! [`SessionState::allowed_next`] is the session state machine's table
//! (`docs/architecture.md`, "Session states"): the nominal path `queued -> preparing ->
//! approaching -> plugging_in -> charging -> plugging_out -> retracting -> completed`;
//! from any active state (every state but the four terminal ones) a session may end
//! `failed`, `aborted` or `interrupted`. Nothing leaves a terminal state, and no state
//! goes to itself. The table is the whole of it: there are no shortcuts (a stop during
//! charging goes through `plugging_out` and `retracting` and ends `aborted`, by the
//! supervisor's choice).
//!
//! A transition is one `BEGIN IMMEDIATE` transaction that reads the current state,
//! refuses what the table does not allow with [`StoreError::TransitionRefused`] naming
//! both states, and writes the new state together with its event row, so the history
//! and the state can never disagree. The supervisor writes a transition before it
//! announces it.
//!
//! Restart: [`Store::mark_active_sessions_interrupted`] ends every active session as
//! `interrupted` and locks the station of each that had got past `queued` (the arm may
//! have been at the car, the plug may still be in it). A session still `queued` never
//! moved the arm: it is interrupted too (the queue lived in memory) but locks nothing.
//! The lock stays until [`Store::acknowledge_station`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use sqlx::Row;
use sqlx::sqlite::SqliteRow;

use super::keys::KeyId;
use super::{Store, StoreError, now_ms, os_random};

/// The states of a charge session (`docs/architecture.md`, "Session states"), as the
/// store keeps them and the API shows them (its OpenAPI schema is derived from this).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum SessionState {
    /// Accepted, waiting for the station.
    Queued,
    /// Robot powered, brakes released, sensor streaming and zeroed in free air.
    Preparing,
    /// Moving to the pre-insertion pose in front of the socket.
    Approaching,
    /// The impedance plug-in.
    PluggingIn,
    /// Plugged; the car charges.
    Charging,
    /// The impedance plug-out.
    PluggingOut,
    /// Moving back, 100 mm in front of the estimated socket.
    Retracting,
    /// Done as asked (terminal).
    Completed,
    /// A fault ended it, with a reason (terminal).
    Failed,
    /// A stop or e-stop ended it (terminal).
    Aborted,
    /// It was active when the service stopped (terminal).
    Interrupted,
}

impl SessionState {
    /// Every state, in the nominal order, then the terminal ones.
    pub const ALL: [Self; 11] = [
        Self::Queued,
        Self::Preparing,
        Self::Approaching,
        Self::PluggingIn,
        Self::Charging,
        Self::PluggingOut,
        Self::Retracting,
        Self::Completed,
        Self::Failed,
        Self::Aborted,
        Self::Interrupted,
    ];

    /// The name used in the database, the API and the CSV.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Preparing => "preparing",
            Self::Approaching => "approaching",
            Self::PluggingIn => "plugging_in",
            Self::Charging => "charging",
            Self::PluggingOut => "plugging_out",
            Self::Retracting => "retracting",
            Self::Completed => "completed",
            Self::Failed => "failed",
            Self::Aborted => "aborted",
            Self::Interrupted => "interrupted",
        }
    }

    /// Whether nothing can follow this state.
    #[must_use]
    pub const fn is_terminal(self) -> bool {
        matches!(
            self,
            Self::Completed | Self::Failed | Self::Aborted | Self::Interrupted
        )
    }

    /// The next state on the nominal path, if any.
    #[must_use]
    pub const fn nominal_next(self) -> Option<Self> {
        match self {
            Self::Queued => Some(Self::Preparing),
            Self::Preparing => Some(Self::Approaching),
            Self::Approaching => Some(Self::PluggingIn),
            Self::PluggingIn => Some(Self::Charging),
            Self::Charging => Some(Self::PluggingOut),
            Self::PluggingOut => Some(Self::Retracting),
            Self::Retracting => Some(Self::Completed),
            Self::Completed | Self::Failed | Self::Aborted | Self::Interrupted => None,
        }
    }

    /// The session state machine's table: whether `self -> to` is allowed.
    #[must_use]
    pub fn allows(self, to: Self) -> bool {
        if self.is_terminal() {
            return false;
        }
        self.nominal_next() == Some(to)
            || matches!(to, Self::Failed | Self::Aborted | Self::Interrupted)
    }

    /// The states `self` may go to.
    #[must_use]
    pub fn allowed_next(self) -> Vec<Self> {
        Self::ALL
            .into_iter()
            .filter(|&to| self.allows(to))
            .collect()
    }
}

impl fmt::Display for SessionState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A name that is not a session state.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown session state {0:?}")]
pub struct UnknownState(pub String);

impl FromStr for SessionState {
    type Err = UnknownState;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|state| state.as_str() == s)
            .ok_or_else(|| UnknownState(s.to_owned()))
    }
}

/// A session's id: 128 random bits, written as 32 lowercase hex digits, so ids reveal
/// neither how many sessions exist nor which ids other apps hold. `Copy`, so the
/// control loop can stamp every telemetry sample without allocating.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SessionId([u8; 16]);

/// The id as its text, the way it appears in the API and the logs: a `?session` in a log
/// line or a `{:?}` of a struct that holds one shows the hex, not 16 bytes.
impl fmt::Debug for SessionId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl SessionId {
    pub(super) fn random() -> Result<Self, StoreError> {
        let mut bytes = [0_u8; 16];
        os_random(&mut bytes)?;
        Ok(Self(bytes))
    }

    /// Parses an id from outside (a URL path): 32 lowercase hex digits.
    ///
    /// # Errors
    /// Anything else.
    pub fn parse(s: &str) -> Result<Self, StoreError> {
        let invalid = || StoreError::Invalid {
            what: "session id",
            detail: "expected 32 lowercase hex digits".to_owned(),
        };
        if s.bytes().any(|b| b.is_ascii_uppercase()) {
            return Err(invalid());
        }
        let mut bytes = [0_u8; 16];
        hex::decode_to_slice(s, &mut bytes).map_err(|_| invalid())?;
        Ok(Self(bytes))
    }

    pub(super) fn from_db(s: &str) -> Result<Self, StoreError> {
        Self::parse(s).map_err(|_| corrupt("session id", format!("{s:?}")))
    }
}

impl fmt::Display for SessionId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut buf = [0_u8; 32];
        // Encoding 16 bytes into 32 always succeeds, and hex digits are ASCII.
        if hex::encode_to_slice(self.0, &mut buf).is_err() {
            return Err(fmt::Error);
        }
        f.write_str(std::str::from_utf8(&buf).map_err(|_| fmt::Error)?)
    }
}

impl Serialize for SessionId {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(self)
    }
}

/// What a new session is created with (the API has validated the JSON's shape).
#[derive(Debug, Clone, PartialEq)]
pub struct NewSession {
    /// The station that will run it (must exist: [`Store::ensure_station`]).
    pub station_id: String,
    /// The car, as the parking app names it.
    pub vehicle_id: String,
    /// The key that asked for it; `None` when the service itself did.
    pub owner_key_id: Option<KeyId>,
    /// The camera's socket pose, as the API received it.
    pub socket_pose: serde_json::Value,
    /// The simulated socket's true errors (simulated stations only).
    pub scenario: Option<serde_json::Value>,
    /// What to charge to (`{"energy_wh": N}` or `{"soc_pct": N}`); `None`: until the car
    /// is full or the station's maximum.
    pub target: Option<serde_json::Value>,
    /// Who charges (an OCPP id tag, 1–20 characters); `None`: the station's default.
    pub id_tag: Option<String>,
}

/// A session as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SessionRow {
    /// Its id.
    pub id: SessionId,
    /// The station that runs it.
    pub station_id: String,
    /// The car.
    pub vehicle_id: String,
    /// The key that created it.
    pub owner_key_id: Option<KeyId>,
    /// Where it is now.
    pub state: SessionState,
    /// The simulated scenario.
    pub scenario: Option<serde_json::Value>,
    /// What to charge to.
    pub target: Option<serde_json::Value>,
    /// Who charges (an OCPP id tag); `None`: the station's default.
    pub id_tag: Option<String>,
    /// The socket pose.
    pub socket_pose: serde_json::Value,
    /// The measures, once completed.
    pub result: Option<serde_json::Value>,
    /// Machine-readable reason, once failed, aborted or interrupted.
    pub failure_reason: Option<String>,
    /// A sentence for people.
    pub failure_detail: Option<String>,
    /// Created (Unix ms).
    pub created_at_ms: i64,
    /// Last changed (Unix ms).
    pub updated_at_ms: i64,
}

/// One entry of a session's state history.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SessionEvent {
    /// 0 for the creation, then one per transition.
    pub seq: i64,
    /// When (Unix ms).
    pub at_ms: i64,
    /// The state left (`None` for the creation).
    pub from_state: Option<SessionState>,
    /// The state entered.
    pub to_state: SessionState,
    /// Why, when there is more to say.
    pub detail: Option<String>,
    /// While charging: the control pilot's new state (`A` … `F`); `None` on a transition.
    pub cp_state: Option<String>,
}

/// Which sessions to list, newest first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionFilter {
    /// Only this state.
    pub state: Option<SessionState>,
    /// Only this station.
    pub station_id: Option<String>,
    /// Only this key's sessions (an app's view).
    pub owner_key_id: Option<KeyId>,
    /// At most this many (clamped to 1..=[`SessionFilter::MAX_LIMIT`]).
    pub limit: u32,
    /// Skip this many.
    pub offset: u32,
}

impl SessionFilter {
    /// The largest page.
    pub const MAX_LIMIT: u32 = 500;
}

impl Default for SessionFilter {
    /// Everything, 50 at a time.
    fn default() -> Self {
        Self {
            state: None,
            station_id: None,
            owner_key_id: None,
            limit: 50,
            offset: 0,
        }
    }
}

/// A station locked by an interrupted session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct StationLock {
    /// The station.
    pub station_id: String,
    /// The session that was active on it.
    pub session_id: SessionId,
    /// The state that session was in.
    pub was: SessionState,
}

/// How a session ends when it does not complete.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// A fault.
    Failed,
    /// A stop or an e-stop.
    Aborted,
}

fn corrupt(what: &'static str, detail: impl fmt::Display) -> StoreError {
    StoreError::Corrupt {
        what,
        detail: detail.to_string(),
    }
}

fn parse_state(what: &'static str, s: &str) -> Result<SessionState, StoreError> {
    s.parse().map_err(|e| corrupt(what, e))
}

fn parse_json(
    what: &'static str,
    s: Option<String>,
) -> Result<Option<serde_json::Value>, StoreError> {
    s.map(|text| serde_json::from_str(&text).map_err(|e| corrupt(what, e)))
        .transpose()
}

/// A session's state and the seq its next event takes, inside `tx`.
async fn state_and_next_seq(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    id: &SessionId,
) -> Result<(SessionState, i64), StoreError> {
    let row = sqlx::query(
        "SELECT state, (SELECT COALESCE(MAX(seq), -1) + 1 FROM session_events \
         WHERE session_id = ?1) AS next_seq FROM sessions WHERE id = ?1",
    )
    .bind(id.to_string())
    .fetch_optional(&mut **tx)
    .await?
    .ok_or_else(|| StoreError::SessionNotFound(*id))?;
    let state = parse_state("sessions.state", &row.try_get::<String, _>("state")?)?;
    Ok((state, row.try_get("next_seq")?))
}

fn session_from_row(row: &SqliteRow) -> Result<SessionRow, StoreError> {
    let state: String = row.try_get("state")?;
    Ok(SessionRow {
        id: SessionId::from_db(&row.try_get::<String, _>("id")?)?,
        station_id: row.try_get("station_id")?,
        vehicle_id: row.try_get("vehicle_id")?,
        owner_key_id: row.try_get::<Option<i64>, _>("owner_key_id")?.map(KeyId),
        state: parse_state("sessions.state", &state)?,
        scenario: parse_json("sessions.scenario", row.try_get("scenario")?)?,
        target: parse_json("sessions.target", row.try_get("target")?)?,
        id_tag: row.try_get("id_tag")?,
        socket_pose: parse_json("sessions.socket_pose", row.try_get("socket_pose")?)?
            .unwrap_or(serde_json::Value::Null),
        result: parse_json("sessions.result", row.try_get("result")?)?,
        failure_reason: row.try_get("failure_reason")?,
        failure_detail: row.try_get("failure_detail")?,
        created_at_ms: row.try_get("created_at_ms")?,
        updated_at_ms: row.try_get("updated_at_ms")?,
    })
}

/// What a transition writes besides the state.
struct Outcome<'a> {
    detail: Option<&'a str>,
    result: Option<&'a serde_json::Value>,
    failure: Option<(&'a str, &'a str)>,
}

impl Store {
    /// Registers a station (idempotent): sessions refer to it.
    ///
    /// # Errors
    /// The database fails, or the id is empty or longer than 64 bytes.
    pub async fn ensure_station(&self, station_id: &str) -> Result<(), StoreError> {
        if station_id.is_empty() || station_id.len() > 64 {
            return Err(StoreError::Invalid {
                what: "station id",
                detail: "expected 1 to 64 bytes".to_owned(),
            });
        }
        sqlx::query(
            "INSERT INTO stations (id, created_at_ms) VALUES (?, ?) ON CONFLICT (id) DO NOTHING",
        )
        .bind(station_id)
        .bind(now_ms())
        .execute(self.pool())
        .await?;
        Ok(())
    }

    /// The interrupted session that locks `station_id`, if any.
    ///
    /// # Errors
    /// The database fails, or there is no such station.
    pub async fn station_lock(&self, station_id: &str) -> Result<Option<SessionId>, StoreError> {
        let row = sqlx::query("SELECT locked_by_session_id FROM stations WHERE id = ?")
            .bind(station_id)
            .fetch_optional(self.pool())
            .await?
            .ok_or_else(|| StoreError::StationNotFound(station_id.to_owned()))?;
        row.try_get::<Option<String>, _>("locked_by_session_id")?
            .map(|s| SessionId::from_db(&s))
            .transpose()
    }

    /// Locks `station_id` for `session_id` until an operator acknowledges it: the
    /// supervisor's choice when a session ends with the plug possibly in the car (an
    /// e-stop or a lost link mid-insertion).
    ///
    /// # Errors
    /// The database fails, or there is no such station or session.
    pub async fn lock_station(
        &self,
        station_id: &str,
        session_id: &SessionId,
    ) -> Result<(), StoreError> {
        let done = sqlx::query("UPDATE stations SET locked_by_session_id = ? WHERE id = ?")
            .bind(session_id.to_string())
            .bind(station_id)
            .execute(self.pool())
            .await?;
        if done.rows_affected() == 0 {
            return Err(StoreError::StationNotFound(station_id.to_owned()));
        }
        Ok(())
    }

    /// An operator's acknowledgement: unlocks the station. Returns the session that had
    /// locked it (`None`: it was not locked).
    ///
    /// # Errors
    /// The database fails, or there is no such station.
    pub async fn acknowledge_station(
        &self,
        station_id: &str,
    ) -> Result<Option<SessionId>, StoreError> {
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let row = sqlx::query("SELECT locked_by_session_id FROM stations WHERE id = ?")
            .bind(station_id)
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| StoreError::StationNotFound(station_id.to_owned()))?;
        let was: Option<String> = row.try_get("locked_by_session_id")?;
        sqlx::query("UPDATE stations SET locked_by_session_id = NULL WHERE id = ?")
            .bind(station_id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        was.map(|s| SessionId::from_db(&s)).transpose()
    }

    /// Stores a new session as `queued`, with its creation event (seq 0).
    ///
    /// # Errors
    /// The station does not exist, or the database fails.
    pub async fn create_session(&self, new: &NewSession) -> Result<SessionRow, StoreError> {
        let id = SessionId::random()?;
        let now = now_ms();
        let socket_pose = serde_json::to_string(&new.socket_pose)?;
        let scenario = new
            .scenario
            .as_ref()
            .map(serde_json::to_string)
            .transpose()?;
        let target = new.target.as_ref().map(serde_json::to_string).transpose()?;
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let station = sqlx::query("SELECT 1 FROM stations WHERE id = ?")
            .bind(&new.station_id)
            .fetch_optional(&mut *tx)
            .await?;
        if station.is_none() {
            return Err(StoreError::StationNotFound(new.station_id.clone()));
        }
        sqlx::query(
            "INSERT INTO sessions (id, station_id, vehicle_id, owner_key_id, state, scenario, \
             target, id_tag, socket_pose, created_at_ms, updated_at_ms) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(id.to_string())
        .bind(&new.station_id)
        .bind(&new.vehicle_id)
        .bind(new.owner_key_id.map(|k| k.0))
        .bind(SessionState::Queued.as_str())
        .bind(scenario)
        .bind(target)
        .bind(&new.id_tag)
        .bind(socket_pose)
        .bind(now)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        sqlx::query(
            "INSERT INTO session_events (session_id, seq, at_ms, from_state, to_state, detail) \
             VALUES (?, 0, ?, NULL, ?, NULL)",
        )
        .bind(id.to_string())
        .bind(now)
        .bind(SessionState::Queued.as_str())
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(SessionRow {
            id,
            station_id: new.station_id.clone(),
            vehicle_id: new.vehicle_id.clone(),
            owner_key_id: new.owner_key_id,
            state: SessionState::Queued,
            scenario: new.scenario.clone(),
            target: new.target.clone(),
            id_tag: new.id_tag.clone(),
            socket_pose: new.socket_pose.clone(),
            result: None,
            failure_reason: None,
            failure_detail: None,
            created_at_ms: now,
            updated_at_ms: now,
        })
    }

    /// One session.
    ///
    /// # Errors
    /// The database fails or a stored value is corrupt.
    pub async fn get_session(&self, id: &SessionId) -> Result<Option<SessionRow>, StoreError> {
        sqlx::query("SELECT * FROM sessions WHERE id = ?")
            .bind(id.to_string())
            .fetch_optional(self.pool())
            .await?
            .as_ref()
            .map(session_from_row)
            .transpose()
    }

    /// Sessions matching `filter`, newest first.
    ///
    /// # Errors
    /// The database fails or a stored value is corrupt.
    pub async fn list_sessions(
        &self,
        filter: &SessionFilter,
    ) -> Result<Vec<SessionRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT * FROM sessions \
             WHERE (?1 IS NULL OR state = ?1) AND (?2 IS NULL OR station_id = ?2) \
             AND (?3 IS NULL OR owner_key_id = ?3) \
             ORDER BY created_at_ms DESC, id LIMIT ?4 OFFSET ?5",
        )
        .bind(filter.state.map(SessionState::as_str))
        .bind(filter.station_id.as_deref())
        .bind(filter.owner_key_id.map(|k| k.0))
        .bind(filter.limit.clamp(1, SessionFilter::MAX_LIMIT))
        .bind(filter.offset)
        .fetch_all(self.pool())
        .await?;
        rows.iter().map(session_from_row).collect()
    }

    /// How many sessions are in each state (states with none are left out), for
    /// `/metrics`.
    ///
    /// # Errors
    /// The database fails or a stored state is corrupt.
    pub async fn count_sessions_by_state(&self) -> Result<Vec<(SessionState, i64)>, StoreError> {
        let rows = sqlx::query("SELECT state, COUNT(*) AS n FROM sessions GROUP BY state")
            .fetch_all(self.pool())
            .await?;
        rows.iter()
            .map(|row| {
                let state: String = row.try_get("state")?;
                Ok((parse_state("sessions.state", &state)?, row.try_get("n")?))
            })
            .collect()
    }

    /// A session's state history, oldest first.
    ///
    /// # Errors
    /// The database fails or a stored value is corrupt.
    pub async fn session_events(&self, id: &SessionId) -> Result<Vec<SessionEvent>, StoreError> {
        let rows = sqlx::query(
            "SELECT seq, at_ms, from_state, to_state, detail, cp_state FROM session_events \
             WHERE session_id = ? ORDER BY seq",
        )
        .bind(id.to_string())
        .fetch_all(self.pool())
        .await?;
        rows.iter()
            .map(|row| {
                let from: Option<String> = row.try_get("from_state")?;
                let to: String = row.try_get("to_state")?;
                Ok(SessionEvent {
                    seq: row.try_get("seq")?,
                    at_ms: row.try_get("at_ms")?,
                    from_state: from
                        .map(|s| parse_state("session_events.from_state", &s))
                        .transpose()?,
                    to_state: parse_state("session_events.to_state", &to)?,
                    detail: row.try_get("detail")?,
                    cp_state: row.try_get("cp_state")?,
                })
            })
            .collect()
    }

    /// Moves a session along the nominal path (`to` must not be terminal except through
    /// [`Store::complete_session`] and [`Store::end_session`]). Returns the state left.
    ///
    /// # Errors
    /// [`StoreError::OutcomeRequired`] for a terminal `to`;
    /// [`StoreError::TransitionRefused`] when the table does not allow it;
    /// [`StoreError::SessionNotFound`]; the database fails.
    pub async fn transition_session(
        &self,
        id: &SessionId,
        to: SessionState,
        detail: Option<&str>,
    ) -> Result<SessionState, StoreError> {
        if to.is_terminal() {
            return Err(StoreError::OutcomeRequired(to));
        }
        self.apply_transition(
            id,
            to,
            Outcome {
                detail,
                result: None,
                failure: None,
            },
        )
        .await
    }

    /// Records a change of the control pilot while the session charges: an event from
    /// `charging` to `charging` with the pilot's new state (`cp_state`, one of `A` … `F`)
    /// and a sentence.
    ///
    /// # Errors
    /// [`StoreError::TransitionRefused`] when the session is not charging; the database.
    pub async fn record_cp_change(
        &self,
        id: &SessionId,
        cp_state: &str,
        detail: &str,
    ) -> Result<(), StoreError> {
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let (state, seq) = state_and_next_seq(&mut tx, id).await?;
        if state != SessionState::Charging {
            return Err(StoreError::TransitionRefused {
                id: *id,
                from: state,
                to: SessionState::Charging,
            });
        }
        sqlx::query(
            "INSERT INTO session_events \
             (session_id, seq, at_ms, from_state, to_state, detail, cp_state) \
             VALUES (?, ?, ?, 'charging', 'charging', ?, ?)",
        )
        .bind(id.to_string())
        .bind(seq)
        .bind(now_ms())
        .bind(detail)
        .bind(cp_state)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Ends a session `completed` with its measures (the `sim run --json` shape).
    ///
    /// # Errors
    /// As [`Store::transition_session`].
    pub async fn complete_session(
        &self,
        id: &SessionId,
        result: &serde_json::Value,
    ) -> Result<SessionState, StoreError> {
        let outcome = Outcome {
            detail: None,
            result: Some(result),
            failure: None,
        };
        self.apply_transition(id, SessionState::Completed, outcome)
            .await
    }

    /// Ends a session `failed` or `aborted` with a machine-readable `reason` and a
    /// sentence for people.
    ///
    /// # Errors
    /// As [`Store::transition_session`].
    pub async fn end_session(
        &self,
        id: &SessionId,
        ending: Ending,
        reason: &str,
        detail: &str,
    ) -> Result<SessionState, StoreError> {
        self.end_session_with_result(id, ending, reason, detail, None)
            .await
    }

    /// As [`Store::end_session`], keeping what the session did before it ended (a stop
    /// while charging: the charge so far).
    ///
    /// # Errors
    /// As [`Store::transition_session`].
    pub async fn end_session_with_result(
        &self,
        id: &SessionId,
        ending: Ending,
        reason: &str,
        detail: &str,
        result: Option<&serde_json::Value>,
    ) -> Result<SessionState, StoreError> {
        let to = match ending {
            Ending::Failed => SessionState::Failed,
            Ending::Aborted => SessionState::Aborted,
        };
        let outcome = Outcome {
            detail: Some(detail),
            result,
            failure: Some((reason, detail)),
        };
        self.apply_transition(id, to, outcome).await
    }

    async fn apply_transition(
        &self,
        id: &SessionId,
        to: SessionState,
        outcome: Outcome<'_>,
    ) -> Result<SessionState, StoreError> {
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let (from, seq) = state_and_next_seq(&mut tx, id).await?;
        if !from.allows(to) {
            return Err(StoreError::TransitionRefused { id: *id, from, to });
        }
        let now = now_ms();
        let result = outcome.result.map(serde_json::to_string).transpose()?;
        sqlx::query(
            "UPDATE sessions SET state = ?, updated_at_ms = ?, \
             result = COALESCE(?, result), failure_reason = COALESCE(?, failure_reason), \
             failure_detail = COALESCE(?, failure_detail) WHERE id = ?",
        )
        .bind(to.as_str())
        .bind(now)
        .bind(result)
        .bind(outcome.failure.map(|f| f.0))
        .bind(outcome.failure.map(|f| f.1))
        .bind(id.to_string())
        .execute(&mut *tx)
        .await?;
        sqlx::query(
            "INSERT INTO session_events (session_id, seq, at_ms, from_state, to_state, detail) \
             VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(id.to_string())
        .bind(seq)
        .bind(now)
        .bind(from.as_str())
        .bind(to.as_str())
        .bind(outcome.detail)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(from)
    }

    /// At start: ends every active session `interrupted` (reason `service_restarted`:
    /// the service stopped without writing their ending, a crash or a kill) and locks the
    /// station of each that had left `queued`. Returns the new locks.
    ///
    /// # Errors
    /// The database fails or a stored value is corrupt.
    pub async fn mark_active_sessions_interrupted(&self) -> Result<Vec<StationLock>, StoreError> {
        self.interrupt_active_sessions(
            "service_restarted",
            "The service stopped while this session was active.",
        )
        .await
    }

    /// At a clean shutdown, once the arms have stopped: ends every active session
    /// `interrupted` (reason `service_stopped`) and locks the station of each that had
    /// left `queued`, so that the file says what happened before the process exits.
    ///
    /// # Errors
    /// The database fails or a stored value is corrupt.
    pub async fn mark_active_sessions_stopped(&self) -> Result<Vec<StationLock>, StoreError> {
        self.interrupt_active_sessions(
            "service_stopped",
            "The service was shut down while this session was active; the arm was stopped \
             where it was.",
        )
        .await
    }

    /// Every active session `interrupted` with `reason` and `detail`; the stations of
    /// those that had left `queued` locked.
    async fn interrupt_active_sessions(
        &self,
        reason: &str,
        detail: &str,
    ) -> Result<Vec<StationLock>, StoreError> {
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let rows = sqlx::query(
            "SELECT id, station_id, state, (SELECT COALESCE(MAX(seq), -1) + 1 \
             FROM session_events WHERE session_id = sessions.id) AS next_seq \
             FROM sessions WHERE state NOT IN ('completed', 'failed', 'aborted', 'interrupted') \
             ORDER BY created_at_ms, id",
        )
        .fetch_all(&mut *tx)
        .await?;
        let now = now_ms();
        let mut locks = Vec::new();
        for row in &rows {
            let id: String = row.try_get("id")?;
            let station_id: String = row.try_get("station_id")?;
            let was = parse_state("sessions.state", &row.try_get::<String, _>("state")?)?;
            let seq: i64 = row.try_get("next_seq")?;
            sqlx::query(
                "UPDATE sessions SET state = 'interrupted', updated_at_ms = ?, \
                 failure_reason = ?, failure_detail = ? WHERE id = ?",
            )
            .bind(now)
            .bind(reason)
            .bind(detail)
            .bind(&id)
            .execute(&mut *tx)
            .await?;
            sqlx::query(
                "INSERT INTO session_events (session_id, seq, at_ms, from_state, to_state, detail) \
                 VALUES (?, ?, ?, ?, 'interrupted', ?)",
            )
            .bind(&id)
            .bind(seq)
            .bind(now)
            .bind(was.as_str())
            .bind(detail)
            .execute(&mut *tx)
            .await?;
            if was != SessionState::Queued {
                sqlx::query("UPDATE stations SET locked_by_session_id = ? WHERE id = ?")
                    .bind(&id)
                    .bind(&station_id)
                    .execute(&mut *tx)
                    .await?;
                locks.push(StationLock {
                    station_id,
                    session_id: SessionId::from_db(&id)?,
                    was,
                });
            }
        }
        tx.commit().await?;
        Ok(locks)
    }
}
