//! API keys: random, shown once, stored as their SHA-256.
//!
//! A key is `tck_` followed by 64 hex digits: 256 bits from the operating system's
//! random source. The database keeps only SHA-256 of the whole key, and verifying a
//! presented key is one indexed lookup of its hash among the unrevoked keys.
//!
//! Why a plain SHA-256 and not a password hash (argon2, bcrypt): those are slow on
//! purpose, to make guessing a low-entropy human password from a stolen hash expensive.
//! A 256-bit random key cannot be guessed however fast the hash is, so slowness would
//! buy nothing and would cost every API request (and would need a salt per key, which
//! rules out the indexed lookup). For the same reason the lookup need not be
//! constant-time: its timing depends on the hash, which tells nothing about a key that
//! has not been presented.

use std::fmt;
use std::str::FromStr;

use serde::Serialize;
use sha2::{Digest, Sha256};
use sqlx::Row;

use super::{Store, StoreError, now_ms, os_random};

/// The prefix that marks a TeslaCharge key (and lets secret scanners find leaked ones).
pub const KEY_PREFIX: &str = "tck_";
const KEY_RANDOM_BYTES: usize = 32;

/// An API key's id (not secret).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(transparent)]
pub struct KeyId(pub i64);

impl fmt::Display for KeyId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

/// What a key may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Everything.
    Operator,
    /// Create, read and stop its own sessions; read stations.
    App,
}

impl Role {
    /// The name used in the database, the CLI and the API.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Operator => "operator",
            Self::App => "app",
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = StoreError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "operator" => Ok(Self::Operator),
            "app" => Ok(Self::App),
            other => Err(StoreError::Invalid {
                what: "role",
                detail: format!("{other:?} is not operator or app"),
            }),
        }
    }
}

/// A key's name: 1 to 100 characters, no control characters, not blank.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(transparent)]
pub struct KeyName(String);

impl KeyName {
    /// The longest name (characters).
    pub const MAX_CHARS: usize = 100;

    /// Parses a name from outside.
    ///
    /// # Errors
    /// Blank, too long, or with control characters.
    pub fn parse(s: &str) -> Result<Self, StoreError> {
        let invalid = |detail: &str| StoreError::Invalid {
            what: "key name",
            detail: detail.to_owned(),
        };
        if s.trim().is_empty() {
            return Err(invalid("must not be blank"));
        }
        if s.chars().count() > Self::MAX_CHARS {
            return Err(invalid("must be at most 100 characters"));
        }
        if s.chars().any(char::is_control) {
            return Err(invalid("must not contain control characters"));
        }
        Ok(Self(s.to_owned()))
    }

    /// The name as text.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Who presented a valid key.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Principal {
    /// The key's id (sessions record it as their owner).
    pub key_id: KeyId,
    /// What it may do.
    pub role: Role,
    /// Its name.
    pub name: String,
}

/// A key just created: the only time its plaintext exists.
#[derive(Clone, PartialEq, Eq)]
pub struct CreatedKey {
    /// Its id.
    pub id: KeyId,
    /// Its role.
    pub role: Role,
    /// Its name.
    pub name: KeyName,
    /// The key itself, to show once.
    pub plaintext: String,
}

impl fmt::Debug for CreatedKey {
    /// Leaves the key out, so a log line cannot leak it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CreatedKey")
            .field("id", &self.id)
            .field("role", &self.role)
            .field("name", &self.name)
            .field("plaintext", &"<redacted>")
            .finish()
    }
}

/// A key as listed (never its hash).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ApiKeyRow {
    /// Its id.
    pub id: KeyId,
    /// Its name.
    pub name: String,
    /// Its role.
    pub role: Role,
    /// Created (Unix ms).
    pub created_at_ms: i64,
    /// Revoked (Unix ms), if it was.
    pub revoked_at_ms: Option<i64>,
}

/// Whether `s` has the shape of a key (so that garbage never reaches the database).
fn well_formed(s: &str) -> bool {
    s.strip_prefix(KEY_PREFIX).is_some_and(|rest| {
        rest.len() == 2 * KEY_RANDOM_BYTES && rest.bytes().all(|b| b.is_ascii_hexdigit())
    })
}

fn key_hash(key: &str) -> Vec<u8> {
    Sha256::digest(key.as_bytes()).to_vec()
}

impl Store {
    /// Creates a key; the returned plaintext is not stored anywhere.
    ///
    /// # Errors
    /// The random source or the database fails.
    pub async fn create_key(&self, name: &KeyName, role: Role) -> Result<CreatedKey, StoreError> {
        let mut random = [0_u8; KEY_RANDOM_BYTES];
        os_random(&mut random)?;
        let plaintext = format!("{KEY_PREFIX}{}", hex::encode(random));
        let row = sqlx::query(
            "INSERT INTO api_keys (name, role, sha256, created_at_ms) VALUES (?, ?, ?, ?) \
             RETURNING id",
        )
        .bind(name.as_str())
        .bind(role.as_str())
        .bind(key_hash(&plaintext))
        .bind(now_ms())
        .fetch_one(self.pool())
        .await?;
        Ok(CreatedKey {
            id: KeyId(row.try_get("id")?),
            role,
            name: name.clone(),
            plaintext,
        })
    }

    /// Who holds `presented`: `None` for a malformed, unknown or revoked key.
    ///
    /// # Errors
    /// The database fails or a stored role is corrupt.
    pub async fn verify_key(&self, presented: &str) -> Result<Option<Principal>, StoreError> {
        if !well_formed(presented) {
            return Ok(None);
        }
        let Some(row) = sqlx::query(
            "SELECT id, name, role FROM api_keys WHERE sha256 = ? AND revoked_at_ms IS NULL",
        )
        .bind(key_hash(presented))
        .fetch_optional(self.pool())
        .await?
        else {
            return Ok(None);
        };
        Ok(Some(Principal {
            key_id: KeyId(row.try_get("id")?),
            role: parse_role(&row.try_get::<String, _>("role")?)?,
            name: row.try_get("name")?,
        }))
    }

    /// Every key, oldest first, revoked ones included.
    ///
    /// # Errors
    /// The database fails or a stored role is corrupt.
    pub async fn list_keys(&self) -> Result<Vec<ApiKeyRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT id, name, role, created_at_ms, revoked_at_ms FROM api_keys ORDER BY id",
        )
        .fetch_all(self.pool())
        .await?;
        rows.iter()
            .map(|row| {
                Ok(ApiKeyRow {
                    id: KeyId(row.try_get("id")?),
                    name: row.try_get("name")?,
                    role: parse_role(&row.try_get::<String, _>("role")?)?,
                    created_at_ms: row.try_get("created_at_ms")?,
                    revoked_at_ms: row.try_get("revoked_at_ms")?,
                })
            })
            .collect()
    }

    /// Whether any unrevoked operator key exists (`serve` creates one on an empty
    /// database).
    ///
    /// # Errors
    /// The database fails.
    pub async fn has_operator_key(&self) -> Result<bool, StoreError> {
        let row = sqlx::query(
            "SELECT EXISTS (SELECT 1 FROM api_keys WHERE role = 'operator' \
             AND revoked_at_ms IS NULL) AS present",
        )
        .fetch_one(self.pool())
        .await?;
        Ok(row.try_get("present")?)
    }

    /// Revokes a key at once. Returns `false` when it was already revoked.
    ///
    /// # Errors
    /// [`StoreError::KeyNotFound`]; the database fails.
    pub async fn revoke_key(&self, id: KeyId) -> Result<bool, StoreError> {
        let mut tx = self.pool().begin_with("BEGIN IMMEDIATE").await?;
        let row = sqlx::query("SELECT revoked_at_ms FROM api_keys WHERE id = ?")
            .bind(id.0)
            .fetch_optional(&mut *tx)
            .await?
            .ok_or(StoreError::KeyNotFound(id))?;
        if row.try_get::<Option<i64>, _>("revoked_at_ms")?.is_some() {
            return Ok(false);
        }
        sqlx::query("UPDATE api_keys SET revoked_at_ms = ? WHERE id = ?")
            .bind(now_ms())
            .bind(id.0)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(true)
    }
}

fn parse_role(s: &str) -> Result<Role, StoreError> {
    s.parse().map_err(|_| StoreError::Corrupt {
        what: "api_keys.role",
        detail: format!("{s:?}"),
    })
}
