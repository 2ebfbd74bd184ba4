//! Who is asking: `Authorization: Bearer KEY` → [`Principal`] through
//! [`Store::verify_key`](crate::store::Store::verify_key).
//!
//! # Roles
//!
//! * `operator`: everything.
//! * `app` (a parking app): create sessions, and read, stop and fetch the telemetry of
//!   **its own** (`owner_key_id` is its key); read the stations, follow their live
//!   stream, and e-stop them (below). Another app's session answers 404 exactly like an
//!   id that does not exist, so ids reveal nothing.
//!
//! **E-stop** is a safety function: any valid key, app or operator, may e-stop any
//! station it can see (every key sees every station). Whoever is watching the car when
//! something goes wrong must be able to stop the arm without first finding an operator.
//! Acknowledging an interrupted session (`ack`), the controller parameters and the
//! calibrations are for operators only.
//!
//! No key, a malformed one, an unknown or revoked one: 401 with
//! `WWW-Authenticate: Bearer realm="teslacharge"` (plus `error="invalid_token"` when a
//! key was presented). A valid key whose role may not do it: 403.
//!
//! # WebSocket
//!
//! Programs send the `Authorization` header on the upgrade request like on any other.
//! Browsers cannot set headers on a WebSocket, and a key in the URL would end up in
//! access logs and browser history, so a browser offers two subprotocols:
//!
//! ```text
//! new WebSocket(url, ["teslacharge.v1", "bearer." + key])
//! ```
//!
//! i.e. `Sec-WebSocket-Protocol: teslacharge.v1, bearer.tck_…`. The server takes the key
//! from the `bearer.` entry and answers with `teslacharge.v1` (a browser fails a
//! handshake whose answer names a protocol it did not offer, so `teslacharge.v1` must be
//! offered too; without it the upgrade is refused with 400). The key is checked before
//! the upgrade: a bad one gets an ordinary 401 problem and no WebSocket. Both headers
//! are marked sensitive, so the trace layer never prints them.

use axum::extract::{FromRef, FromRequestParts};
use axum::http::HeaderMap;
use axum::http::header::{AUTHORIZATION, SEC_WEBSOCKET_PROTOCOL};
use axum::http::request::Parts;

use std::collections::HashMap;

use super::AppState;
use super::dto::StationStatusDto;
use super::error::ApiError;
use crate::store::{KeyId, Principal, Role, SessionId, SessionRow, Store};
use crate::supervisor::StationStatus;

/// The subprotocol the live stream speaks (and answers with).
pub const WS_PROTOCOL: &str = "teslacharge.v1";
/// The prefix of the subprotocol entry that carries a browser's key.
pub const WS_BEARER_PREFIX: &str = "bearer.";

/// An authenticated caller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Auth(pub Principal);

impl Auth {
    /// Whether the caller is an operator.
    #[must_use]
    pub fn is_operator(&self) -> bool {
        self.0.role == Role::Operator
    }

    /// Refuses anyone but an operator with 403.
    ///
    /// # Errors
    /// [`ApiError::Forbidden`].
    pub fn require_operator(&self) -> Result<(), ApiError> {
        if self.is_operator() {
            Ok(())
        } else {
            Err(ApiError::Forbidden("operator keys may do this"))
        }
    }

    /// The owner to record on a session this caller creates: an app's own key; `None`
    /// for an operator's (an operator's sessions belong to no app).
    #[must_use]
    pub fn owner(&self) -> Option<KeyId> {
        (!self.is_operator()).then_some(self.0.key_id)
    }

    /// Only this app's sessions (`None`: every session, for an operator).
    #[must_use]
    pub fn session_filter(&self) -> Option<KeyId> {
        self.owner()
    }

    /// Whether the caller may see `session`: operators see all, an app its own.
    #[must_use]
    pub fn may_see(&self, session: &SessionRow) -> bool {
        self.is_operator() || session.owner_key_id == Some(self.0.key_id)
    }
}

/// What one caller may see of sessions it meets by id (on a station's status, in its
/// live stream), with the answers it has looked up so far: an operator sees all; an app
/// its own, and of another's only that the station is busy or locked.
#[derive(Debug)]
pub struct Viewer {
    auth: Auth,
    store: Store,
    seen: HashMap<SessionId, bool>,
}

impl Viewer {
    /// The sessions answered at most; then the cache starts again (a long-lived stream
    /// meets a new session every few minutes).
    const CACHE: usize = 256;

    /// `auth`'s view, looking sessions up in `store`.
    #[must_use]
    pub fn new(auth: Auth, store: Store) -> Self {
        Self {
            auth,
            store,
            seen: HashMap::new(),
        }
    }

    /// Whether the caller may see the session `id`. One the store cannot find or read
    /// is not shown (and not remembered, so a passing fault does not stick).
    pub async fn may_see(&mut self, id: &SessionId) -> bool {
        if self.auth.is_operator() {
            return true;
        }
        if let Some(&visible) = self.seen.get(id) {
            return visible;
        }
        match self.store.get_session(id).await {
            Ok(Some(row)) => {
                let visible = self.auth.may_see(&row);
                if self.seen.len() >= Self::CACHE {
                    self.seen.clear();
                }
                self.seen.insert(*id, visible);
                visible
            }
            Ok(None) => false,
            Err(error) => {
                tracing::warn!(%error, session_id = %id, "session visibility not readable");
                false
            }
        }
    }

    /// A station's status as the caller may see it: the ids of sessions it may not see
    /// are `null`.
    pub async fn status(&mut self, status: &StationStatus) -> StationStatusDto {
        let mut dto = StationStatusDto::from(status);
        if let (Some(current), Some(shown)) = (&status.current, dto.current.as_mut())
            && !self.may_see(&current.session_id).await
        {
            shown.session_id = None;
        }
        if let Some(id) = status.locked_by
            && !self.may_see(&id).await
        {
            dto.locked_by = None;
        }
        dto
    }
}

/// The key of an `Authorization: Bearer KEY` header. `Ok(None)`: no header.
fn bearer(headers: &HeaderMap) -> Result<Option<&str>, ApiError> {
    let Some(value) = headers.get(AUTHORIZATION) else {
        return Ok(None);
    };
    let refused = ApiError::Unauthorized { presented: true };
    let text = value.to_str().map_err(|_| refused)?;
    let (scheme, key) = text
        .trim()
        .split_once(' ')
        .ok_or(ApiError::Unauthorized { presented: true })?;
    if !scheme.eq_ignore_ascii_case("bearer") {
        return Err(ApiError::Unauthorized { presented: true });
    }
    Ok(Some(key.trim()))
}

/// The key of a `Sec-WebSocket-Protocol: teslacharge.v1, bearer.KEY` offer.
/// `Ok(None)`: no `bearer.` entry.
///
/// # Errors
/// A `bearer.` entry without `teslacharge.v1` beside it: 400.
pub fn ws_protocol_key(headers: &HeaderMap) -> Result<Option<String>, ApiError> {
    let mut key = None;
    let mut versioned = false;
    for value in headers.get_all(SEC_WEBSOCKET_PROTOCOL) {
        let Ok(text) = value.to_str() else {
            return Err(ApiError::BadRequest(
                "Sec-WebSocket-Protocol is not ASCII".to_owned(),
            ));
        };
        for entry in text.split(',').map(str::trim) {
            if entry == WS_PROTOCOL {
                versioned = true;
            } else if let Some(k) = entry.strip_prefix(WS_BEARER_PREFIX) {
                key = Some(k.to_owned());
            }
        }
    }
    if key.is_some() && !versioned {
        return Err(ApiError::BadRequest(format!(
            "a {WS_BEARER_PREFIX}KEY subprotocol must be offered together with {WS_PROTOCOL}"
        )));
    }
    Ok(key)
}

/// Checks `key` against the store.
///
/// # Errors
/// 401 for a refused key; the store's failure.
pub async fn verify(state: &AppState, key: &str) -> Result<Auth, ApiError> {
    state
        .store()
        .verify_key(key)
        .await?
        .map(Auth)
        .ok_or(ApiError::Unauthorized { presented: true })
}

impl<S> FromRequestParts<S> for Auth
where
    S: Send + Sync,
    AppState: FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let state = AppState::from_ref(state);
        let key = bearer(&parts.headers)?.ok_or(ApiError::Unauthorized { presented: false })?;
        verify(&state, key).await
    }
}

/// The caller of a WebSocket upgrade: the `Authorization` header, or a browser's
/// subprotocol offer (module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WsAuth(pub Auth);

impl<S> FromRequestParts<S> for WsAuth
where
    S: Send + Sync,
    AppState: FromRef<S>,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let state = AppState::from_ref(state);
        let header_key = bearer(&parts.headers)?.map(str::to_owned);
        let key = match header_key {
            Some(key) => key,
            None => ws_protocol_key(&parts.headers)?
                .ok_or(ApiError::Unauthorized { presented: false })?,
        };
        verify(&state, &key).await.map(WsAuth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    #[test]
    fn reads_the_browser_offer() {
        let mut h = HeaderMap::new();
        h.insert(
            SEC_WEBSOCKET_PROTOCOL,
            HeaderValue::from_static("teslacharge.v1, bearer.tck_abc"),
        );
        assert_eq!(ws_protocol_key(&h).unwrap().as_deref(), Some("tck_abc"));
    }

    #[test]
    fn the_bearer_entry_needs_the_version() {
        let mut h = HeaderMap::new();
        h.insert(
            SEC_WEBSOCKET_PROTOCOL,
            HeaderValue::from_static("bearer.tck_abc"),
        );
        assert!(ws_protocol_key(&h).is_err());
    }

    #[test]
    fn bearer_scheme_is_case_insensitive_and_others_refused() {
        let mut h = HeaderMap::new();
        h.insert(AUTHORIZATION, HeaderValue::from_static("bearer  tck_x "));
        assert_eq!(bearer(&h).unwrap(), Some("tck_x"));
        h.insert(AUTHORIZATION, HeaderValue::from_static("Basic abc"));
        assert!(bearer(&h).is_err());
    }
}
