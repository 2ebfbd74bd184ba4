//! A session's charge over time: one [`ChargingSample`] per EVSE poll while it charges
//! (ten a second), written as it comes — the station task is not in a control loop
//! while charging, and a poll is a small row — and read back for the session page and
//! `GET /api/v1/sessions/{id}/charging`.

use serde::Serialize;
use sqlx::Row as _;
use utoipa::ToSchema;

use super::{SessionId, Store, StoreError};
use crate::devices::CpState;

/// One EVSE poll while charging.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct ChargingSample {
    /// Since charging began (s).
    pub t_s: f64,
    /// The control pilot's state, `A` … `F` (IEC 61851-1).
    #[schema(value_type = String, example = "C")]
    pub cp_state: CpState,
    /// Whether the EVSE offers a current (its PWM on).
    pub pwm: bool,
    /// Active power (W); `null` while the meter does not answer.
    pub power_w: Option<f64>,
    /// Energy delivered in the session so far (Wh: the meter's register difference).
    pub energy_wh: Option<u32>,
    /// Current per phase, L1–L3 (A).
    pub current_a: Option<[f64; 3]>,
    /// The car's state of charge (%), where the station knows it (a simulated car).
    pub soc_pct: Option<f64>,
}

/// `GET /api/v1/sessions/{id}/charging`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ChargingJson {
    /// The session.
    pub session_id: String,
    /// Oldest first.
    pub samples: Vec<ChargingSample>,
}

impl Store {
    /// Stores one poll of a charging session.
    ///
    /// # Errors
    /// The database fails (the session does not exist: a foreign key error).
    pub async fn record_charging_sample(
        &self,
        id: &SessionId,
        s: &ChargingSample,
    ) -> Result<(), StoreError> {
        let current = |i: usize| s.current_a.map(|c| c[i]);
        sqlx::query(
            "INSERT INTO charging_samples (session_id, t_s, cp_state, pwm, power_w, energy_wh, \
             current_l1_a, current_l2_a, current_l3_a, soc_pct) \
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        )
        .bind(id.to_string())
        .bind(s.t_s)
        .bind(s.cp_state.letter())
        .bind(s.pwm)
        .bind(s.power_w)
        .bind(s.energy_wh.map(i64::from))
        .bind(current(0))
        .bind(current(1))
        .bind(current(2))
        .bind(s.soc_pct)
        .execute(self.pool())
        .await?;
        Ok(())
    }

    /// A session's charging samples, oldest first.
    ///
    /// # Errors
    /// The database fails or a stored value is corrupt.
    pub async fn charging_samples(
        &self,
        id: &SessionId,
    ) -> Result<Vec<ChargingSample>, StoreError> {
        let rows =
            sqlx::query("SELECT * FROM charging_samples WHERE session_id = ? ORDER BY t_s, rowid")
                .bind(id.to_string())
                .fetch_all(self.pool())
                .await?;
        rows.iter()
            .map(|row| {
                let letter: String = row.try_get("cp_state")?;
                let cp_state =
                    CpState::from_letter(&letter).ok_or_else(|| StoreError::Corrupt {
                        what: "charging_samples.cp_state",
                        detail: format!("{letter:?} is no pilot state"),
                    })?;
                let currents: [Option<f64>; 3] = [
                    row.try_get("current_l1_a")?,
                    row.try_get("current_l2_a")?,
                    row.try_get("current_l3_a")?,
                ];
                let energy: Option<i64> = row.try_get("energy_wh")?;
                Ok(ChargingSample {
                    t_s: row.try_get("t_s")?,
                    cp_state,
                    pwm: row.try_get("pwm")?,
                    power_w: row.try_get("power_w")?,
                    energy_wh: energy.and_then(|e| u32::try_from(e).ok()),
                    current_a: match currents {
                        [Some(a), Some(b), Some(c)] => Some([a, b, c]),
                        _ => None,
                    },
                    soc_pct: row.try_get("soc_pct")?,
                })
            })
            .collect()
    }
}
