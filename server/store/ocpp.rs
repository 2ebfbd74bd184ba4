//! The OCPP charge point's durable state: its outbox of transaction messages, stored
//! before they are sent and deleted once answered, and one row per transaction (the
//! central system's id for it, the meter as last seen, whether it was stopped). What a
//! lost link or a restart must not lose is here; the rest of the charge point's state is
//! rebuilt on connect.

use sqlx::Row as _;

use super::{SessionId, Store, StoreError, now_ms};

/// A transaction message of the outbox.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OutboxAction {
    /// `StartTransaction`.
    StartTransaction,
    /// `MeterValues` of a transaction.
    MeterValues,
    /// `StopTransaction`.
    StopTransaction,
}

impl OutboxAction {
    /// OCPP's name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::StartTransaction => "StartTransaction",
            Self::MeterValues => "MeterValues",
            Self::StopTransaction => "StopTransaction",
        }
    }

    fn parse(s: &str) -> Result<Self, StoreError> {
        match s {
            "StartTransaction" => Ok(Self::StartTransaction),
            "MeterValues" => Ok(Self::MeterValues),
            "StopTransaction" => Ok(Self::StopTransaction),
            other => Err(StoreError::Corrupt {
                what: "ocpp_outbox.action",
                detail: format!("unknown action {other:?}"),
            }),
        }
    }
}

/// One stored message, oldest first.
#[derive(Debug, Clone, PartialEq)]
pub struct OutboxMessage {
    /// Its place in the order of sending.
    pub seq: i64,
    /// The session it belongs to.
    pub session_id: SessionId,
    /// What it is.
    pub action: OutboxAction,
    /// Its payload (without `transactionId` where the central system gives it).
    pub payload: serde_json::Value,
    /// Sends not answered with a CALLRESULT so far.
    pub attempts: i64,
}

/// A session's OCPP transaction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OcppTransaction {
    /// The session.
    pub session_id: SessionId,
    /// Who charges.
    pub id_tag: String,
    /// The central system's id; `None` until its StartTransaction is answered.
    pub transaction_id: Option<i64>,
    /// The meter's register at the start (Wh).
    pub meter_start_wh: i64,
    /// The meter's register as last seen (Wh).
    pub last_register_wh: i64,
    /// When it started (Unix ms).
    pub started_at_ms: i64,
    /// Its StopTransaction is in the outbox (or sent).
    pub stopped: bool,
}

fn transaction_from_row(row: &sqlx::sqlite::SqliteRow) -> Result<OcppTransaction, StoreError> {
    Ok(OcppTransaction {
        session_id: SessionId::from_db(&row.try_get::<String, _>("session_id")?)?,
        id_tag: row.try_get("id_tag")?,
        transaction_id: row.try_get("transaction_id")?,
        meter_start_wh: row.try_get("meter_start_wh")?,
        last_register_wh: row.try_get("last_register_wh")?,
        started_at_ms: row.try_get("started_at_ms")?,
        stopped: row.try_get::<i64, _>("stopped")? != 0,
    })
}

impl Store {
    /// Opens a session's transaction and stores its StartTransaction, in one
    /// transaction.
    ///
    /// # Errors
    /// The database fails (the session already has one: a constraint error).
    pub async fn ocpp_start_transaction(
        &self,
        station_id: &str,
        session: &SessionId,
        id_tag: &str,
        meter_start_wh: i64,
        payload: &serde_json::Value,
    ) -> Result<(), StoreError> {
        let now = now_ms();
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        sqlx::query(
            "INSERT INTO ocpp_transactions (session_id, station_id, id_tag, meter_start_wh, \
             last_register_wh, started_at_ms) VALUES (?, ?, ?, ?, ?, ?)",
        )
        .bind(session.to_string())
        .bind(station_id)
        .bind(id_tag)
        .bind(meter_start_wh)
        .bind(meter_start_wh)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        insert_message(
            &mut tx,
            station_id,
            session,
            OutboxAction::StartTransaction,
            payload,
            now,
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Stores a MeterValues of a session's transaction, and the register it carries as
    /// the last seen.
    ///
    /// # Errors
    /// The database fails.
    pub async fn ocpp_meter_values(
        &self,
        station_id: &str,
        session: &SessionId,
        register_wh: i64,
        payload: &serde_json::Value,
    ) -> Result<(), StoreError> {
        let now = now_ms();
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        sqlx::query("UPDATE ocpp_transactions SET last_register_wh = ? WHERE session_id = ?")
            .bind(register_wh)
            .bind(session.to_string())
            .execute(&mut *tx)
            .await?;
        insert_message(
            &mut tx,
            station_id,
            session,
            OutboxAction::MeterValues,
            payload,
            now,
        )
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// The meter's register as last seen during a transaction (between its MeterValues).
    ///
    /// # Errors
    /// The database fails.
    pub async fn ocpp_last_register(
        &self,
        session: &SessionId,
        register_wh: i64,
    ) -> Result<(), StoreError> {
        sqlx::query("UPDATE ocpp_transactions SET last_register_wh = ? WHERE session_id = ?")
            .bind(register_wh)
            .bind(session.to_string())
            .execute(self.pool())
            .await?;
        Ok(())
    }

    /// Stores a transaction's StopTransaction and marks it stopped, in one transaction.
    /// Returns `false` (storing nothing) when it was already stopped.
    ///
    /// # Errors
    /// The database fails.
    pub async fn ocpp_stop_transaction(
        &self,
        station_id: &str,
        session: &SessionId,
        payload: &serde_json::Value,
    ) -> Result<bool, StoreError> {
        let now = now_ms();
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let marked = sqlx::query(
            "UPDATE ocpp_transactions SET stopped = 1 WHERE session_id = ? AND stopped = 0",
        )
        .bind(session.to_string())
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if marked == 0 {
            return Ok(false);
        }
        insert_message(
            &mut tx,
            station_id,
            session,
            OutboxAction::StopTransaction,
            payload,
            now,
        )
        .await?;
        tx.commit().await?;
        Ok(true)
    }

    /// A session's transaction, if it started one.
    ///
    /// # Errors
    /// The database fails; a stored row does not parse.
    pub async fn ocpp_transaction(
        &self,
        session: &SessionId,
    ) -> Result<Option<OcppTransaction>, StoreError> {
        sqlx::query("SELECT * FROM ocpp_transactions WHERE session_id = ?")
            .bind(session.to_string())
            .fetch_optional(self.pool())
            .await?
            .as_ref()
            .map(transaction_from_row)
            .transpose()
    }

    /// A station's transactions not yet stopped (after a restart: the ones the service
    /// stopped in the middle of).
    ///
    /// # Errors
    /// The database fails; a stored row does not parse.
    pub async fn ocpp_open_transactions(
        &self,
        station_id: &str,
    ) -> Result<Vec<OcppTransaction>, StoreError> {
        sqlx::query(
            "SELECT * FROM ocpp_transactions WHERE station_id = ? AND stopped = 0 \
             ORDER BY started_at_ms",
        )
        .bind(station_id)
        .fetch_all(self.pool())
        .await?
        .iter()
        .map(transaction_from_row)
        .collect()
    }

    /// The central system's id for a session's transaction.
    ///
    /// # Errors
    /// The database fails.
    pub async fn ocpp_set_transaction_id(
        &self,
        session: &SessionId,
        transaction_id: i64,
    ) -> Result<(), StoreError> {
        sqlx::query("UPDATE ocpp_transactions SET transaction_id = ? WHERE session_id = ?")
            .bind(transaction_id)
            .bind(session.to_string())
            .execute(self.pool())
            .await?;
        Ok(())
    }

    /// The session whose transaction the central system knows by this id.
    ///
    /// # Errors
    /// The database fails; a stored id does not parse.
    pub async fn ocpp_session_of(
        &self,
        station_id: &str,
        transaction_id: i64,
    ) -> Result<Option<SessionId>, StoreError> {
        let row = sqlx::query(
            "SELECT session_id FROM ocpp_transactions WHERE station_id = ? AND transaction_id = ?",
        )
        .bind(station_id)
        .bind(transaction_id)
        .fetch_optional(self.pool())
        .await?;
        row.map(|r| SessionId::from_db(&r.try_get::<String, _>("session_id")?))
            .transpose()
    }

    /// The station's outbox, oldest first.
    ///
    /// # Errors
    /// The database fails; a stored row does not parse.
    pub async fn ocpp_outbox(&self, station_id: &str) -> Result<Vec<OutboxMessage>, StoreError> {
        let rows = sqlx::query(
            "SELECT seq, session_id, action, payload, attempts FROM ocpp_outbox \
             WHERE station_id = ? ORDER BY seq",
        )
        .bind(station_id)
        .fetch_all(self.pool())
        .await?;
        rows.iter()
            .map(|r| {
                let payload: String = r.try_get("payload")?;
                Ok(OutboxMessage {
                    seq: r.try_get("seq")?,
                    session_id: SessionId::from_db(&r.try_get::<String, _>("session_id")?)?,
                    action: OutboxAction::parse(&r.try_get::<String, _>("action")?)?,
                    payload: serde_json::from_str(&payload).map_err(|e| StoreError::Corrupt {
                        what: "ocpp_outbox.payload",
                        detail: e.to_string(),
                    })?,
                    attempts: r.try_get("attempts")?,
                })
            })
            .collect()
    }

    /// A message answered (or given up): out of the outbox.
    ///
    /// # Errors
    /// The database fails.
    pub async fn ocpp_sent(&self, seq: i64) -> Result<(), StoreError> {
        sqlx::query("DELETE FROM ocpp_outbox WHERE seq = ?")
            .bind(seq)
            .execute(self.pool())
            .await?;
        Ok(())
    }

    /// A send of a message that was not answered with a CALLRESULT; returns the attempts
    /// so far.
    ///
    /// # Errors
    /// The database fails.
    pub async fn ocpp_attempt_failed(&self, seq: i64) -> Result<i64, StoreError> {
        let row = sqlx::query(
            "UPDATE ocpp_outbox SET attempts = attempts + 1 WHERE seq = ? RETURNING attempts",
        )
        .bind(seq)
        .fetch_optional(self.pool())
        .await?;
        Ok(row.map(|r| r.try_get("attempts")).transpose()?.unwrap_or(0))
    }
}

async fn insert_message(
    tx: &mut sqlx::SqliteConnection,
    station_id: &str,
    session: &SessionId,
    action: OutboxAction,
    payload: &serde_json::Value,
    now: i64,
) -> Result<(), StoreError> {
    sqlx::query(
        "INSERT INTO ocpp_outbox (station_id, session_id, action, payload, created_at_ms) \
         VALUES (?, ?, ?, ?, ?)",
    )
    .bind(station_id)
    .bind(session.to_string())
    .bind(action.as_str())
    .bind(serde_json::to_string(payload)?)
    .bind(now)
    .execute(tx)
    .await?;
    Ok(())
}
