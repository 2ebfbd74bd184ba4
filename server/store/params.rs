//! Controller parameter sets, with where each came from.
//!
//! A set is a whole [`ControllerConfig`] (impedance parameters, mode, signs, limits,
//! termination), stored as its JSON. Reading one back deserialises it through the
//! control layer's validating types, so a stored set with a negative stiffness is a
//! [`StoreError::Corrupt`], never a controller. At most one set is active (a partial
//! unique index enforces it); [`Store::activate_parameter_set`] swaps the flag in one
//! transaction. Which set a session uses is the supervisor's choice when the session
//! starts: activating a set never changes a phase under way.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;
use sqlx::Row;
use sqlx::sqlite::SqliteRow;

use super::{Store, StoreError, now_ms};
use crate::control::ControllerConfig;

/// A parameter set's id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(transparent)]
pub struct ParameterSetId(pub i64);

impl fmt::Display for ParameterSetId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

/// Where a parameter set came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Provenance {
    /// The paper's published values.
    Paper,
    /// Derived from an uploaded Table I or recordings (`calibrate`).
    Calibration,
    /// Edited by an operator.
    Operator,
}

impl Provenance {
    /// The name used in the database and the API.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Calibration => "calibration",
            Self::Operator => "operator",
        }
    }
}

impl FromStr for Provenance {
    type Err = StoreError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Self::Paper),
            "calibration" => Ok(Self::Calibration),
            "operator" => Ok(Self::Operator),
            other => Err(StoreError::Invalid {
                what: "provenance",
                detail: format!("{other:?} is not paper, calibration or operator"),
            }),
        }
    }
}

/// A stored parameter set.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParameterSet {
    /// Its id.
    pub id: ParameterSetId,
    /// Its name.
    pub name: String,
    /// Where it came from.
    pub provenance: Provenance,
    /// The controller configuration.
    pub config: ControllerConfig,
    /// Created (Unix ms).
    pub created_at_ms: i64,
    /// Whether the next session uses it.
    pub active: bool,
}

fn set_from_row(row: &SqliteRow) -> Result<ParameterSet, StoreError> {
    let provenance: String = row.try_get("provenance")?;
    let config: String = row.try_get("config")?;
    Ok(ParameterSet {
        id: ParameterSetId(row.try_get("id")?),
        name: row.try_get("name")?,
        provenance: provenance.parse().map_err(|_| StoreError::Corrupt {
            what: "parameter_sets.provenance",
            detail: format!("{provenance:?}"),
        })?,
        config: serde_json::from_str(&config).map_err(|e| StoreError::Corrupt {
            what: "parameter_sets.config",
            detail: e.to_string(),
        })?,
        created_at_ms: row.try_get("created_at_ms")?,
        active: row.try_get("active")?,
    })
}

impl Store {
    /// Stores a parameter set (not active: see [`Store::activate_parameter_set`]).
    ///
    /// # Errors
    /// The name is blank or longer than 100 characters; the database fails.
    pub async fn insert_parameter_set(
        &self,
        name: &str,
        provenance: Provenance,
        config: &ControllerConfig,
    ) -> Result<ParameterSet, StoreError> {
        if name.trim().is_empty() || name.chars().count() > 100 {
            return Err(StoreError::Invalid {
                what: "parameter set name",
                detail: "expected 1 to 100 characters, not blank".to_owned(),
            });
        }
        let now = now_ms();
        let row = sqlx::query(
            "INSERT INTO parameter_sets (name, provenance, config, created_at_ms, active) \
             VALUES (?, ?, ?, ?, 0) RETURNING id",
        )
        .bind(name)
        .bind(provenance.as_str())
        .bind(serde_json::to_string(config)?)
        .bind(now)
        .fetch_one(self.pool())
        .await?;
        Ok(ParameterSet {
            id: ParameterSetId(row.try_get("id")?),
            name: name.to_owned(),
            provenance,
            config: *config,
            created_at_ms: now,
            active: false,
        })
    }

    /// One parameter set.
    ///
    /// # Errors
    /// The database fails or the stored set is corrupt.
    pub async fn get_parameter_set(
        &self,
        id: ParameterSetId,
    ) -> Result<Option<ParameterSet>, StoreError> {
        sqlx::query("SELECT * FROM parameter_sets WHERE id = ?")
            .bind(id.0)
            .fetch_optional(self.pool())
            .await?
            .as_ref()
            .map(set_from_row)
            .transpose()
    }

    /// Every parameter set, oldest first.
    ///
    /// # Errors
    /// The database fails or a stored set is corrupt.
    pub async fn list_parameter_sets(&self) -> Result<Vec<ParameterSet>, StoreError> {
        let rows = sqlx::query("SELECT * FROM parameter_sets ORDER BY id")
            .fetch_all(self.pool())
            .await?;
        rows.iter().map(set_from_row).collect()
    }

    /// The set the next session uses, if one is active.
    ///
    /// # Errors
    /// The database fails or the stored set is corrupt.
    pub async fn active_parameter_set(&self) -> Result<Option<ParameterSet>, StoreError> {
        sqlx::query("SELECT * FROM parameter_sets WHERE active = 1")
            .fetch_optional(self.pool())
            .await?
            .as_ref()
            .map(set_from_row)
            .transpose()
    }

    /// Makes `id` the active set (and no other), in one transaction.
    ///
    /// # Errors
    /// [`StoreError::ParameterSetNotFound`]; the database fails.
    pub async fn activate_parameter_set(&self, id: ParameterSetId) -> Result<(), StoreError> {
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let exists = sqlx::query("SELECT 1 FROM parameter_sets WHERE id = ?")
            .bind(id.0)
            .fetch_optional(&mut *tx)
            .await?;
        if exists.is_none() {
            return Err(StoreError::ParameterSetNotFound(id));
        }
        sqlx::query("UPDATE parameter_sets SET active = 0 WHERE active = 1")
            .execute(&mut *tx)
            .await?;
        sqlx::query("UPDATE parameter_sets SET active = 1 WHERE id = ?")
            .bind(id.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }
}
