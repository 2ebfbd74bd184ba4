//! One station's live stream, prepared once for all its WebSocket clients.
//!
//! The station publishes every control cycle on a `broadcast` channel. Were each client's
//! task to take every message from it, thin it to the client's `?hz=` and serialise it,
//! 500 clients at 50 Hz would each wake 500 times a second and serialise the same sample
//! 500 times over: that took 1.8 cores and made the control loop miss periods
//! (`benches/ws_fanout.rs`). Instead one hub task per station takes each message once,
//! serialises it once into a [`Frame`] (shared bytes: cloning one is a reference count)
//! and, for each rate some client asked for, thins by the samples' controller time and
//! passes the frame to that rate's own `broadcast`. A client's task then wakes only for
//! the frames of its rate, decides whether its key may see the frame's session, and
//! writes the bytes as they are.
//!
//! The hub runs while some client listens: the first subscriber of a rate creates its
//! tap, the first subscriber of all starts the hub, and the hub ends when the last tap
//! has lost its last receiver. Subscribing takes the station's receiver synchronously, so
//! nothing the station publishes after [`Fanout::subscribe`] returns is missed (a client
//! reads its snapshot after subscribing, as before).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use axum::extract::ws::Utf8Bytes;
use serde::Serialize;
use tokio::sync::broadcast;
use tokio::sync::broadcast::error::RecvError;

use crate::store::SessionId;
use crate::supervisor::station::LIVE_CAPACITY;
use crate::supervisor::{LiveMessage, StationHandle};

/// A rate a client asked for: `Some(hz)` or `None` for every sample.
pub type Rate = Option<u32>;

/// One message of the live stream, serialised.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The session it belongs to, if any (`None`: a `lagged` notice), for the client's
    /// visibility check.
    pub session_id: Option<SessionId>,
    /// The JSON text as it goes on the wire.
    pub text: Utf8Bytes,
}

/// `{"type":"lagged","missed":N}`.
#[derive(Debug, Serialize)]
pub struct Lagged {
    #[serde(rename = "type")]
    kind: &'static str,
    missed: u64,
}

impl Lagged {
    /// `missed` messages were skipped.
    #[must_use]
    pub const fn new(missed: u64) -> Self {
        Self {
            kind: "lagged",
            missed,
        }
    }
}

/// Thins samples to a rate by their controller time.
#[derive(Debug, Clone, Copy)]
pub struct Decimator {
    period_s: f64,
    next_due_s: Option<f64>,
}

impl Decimator {
    /// Every sample for `None`, about `hz` a second otherwise.
    #[must_use]
    pub fn new(hz: Rate) -> Self {
        Self {
            period_s: hz.map_or(0.0, |hz| 1.0 / f64::from(hz)),
            next_due_s: None,
        }
    }

    /// Whether a sample at `t_s` goes out. Due times advance by whole periods, so
    /// that samples not aligned to the period still average the rate asked for; a
    /// jump (a new session, a gap) restarts the schedule.
    pub fn admit(&mut self, t_s: f64) -> bool {
        if self.period_s <= 0.0 {
            return true;
        }
        match self.next_due_s {
            Some(due) if t_s < due && due - t_s <= self.period_s => false,
            Some(due) if t_s >= due && t_s - due < self.period_s => {
                self.next_due_s = Some(due + self.period_s);
                true
            }
            _ => {
                self.next_due_s = Some(t_s + self.period_s);
                true
            }
        }
    }
}

/// One rate's channel and its thinning.
#[derive(Debug)]
struct Tap {
    frames: broadcast::Sender<Frame>,
    decimator: Decimator,
}

#[derive(Debug, Default)]
struct Taps {
    by_rate: HashMap<Rate, Tap>,
    /// Whether the hub task runs; changed only under the lock, with `by_rate`.
    hub_running: bool,
}

/// The fan-out of one station. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Fanout {
    station: StationHandle,
    taps: Arc<Mutex<Taps>>,
}

impl Fanout {
    /// The fan-out of `station` (no task runs until the first subscriber).
    #[must_use]
    pub fn new(station: StationHandle) -> Self {
        Self {
            station,
            taps: Arc::new(Mutex::new(Taps::default())),
        }
    }

    /// The frames at `rate` from now on; starts the hub if it is not running. Must be
    /// called inside a tokio runtime.
    #[must_use]
    pub fn subscribe(&self, rate: Rate) -> broadcast::Receiver<Frame> {
        let mut taps = lock(&self.taps);
        let receiver = taps
            .by_rate
            .entry(rate)
            .or_insert_with(|| Tap {
                frames: broadcast::channel(LIVE_CAPACITY).0,
                decimator: Decimator::new(rate),
            })
            .frames
            .subscribe();
        if !taps.hub_running {
            taps.hub_running = true;
            let live = self.station.subscribe();
            tokio::spawn(hub(live, Arc::clone(&self.taps)));
        }
        receiver
    }
}

/// The taps, whatever a panicking holder left (the map stays consistent: every change
/// to it is a single insert or retain).
fn lock(taps: &Mutex<Taps>) -> std::sync::MutexGuard<'_, Taps> {
    taps.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `value` as a frame's text; `None` if it does not serialise (never for these types).
fn text<T: Serialize>(value: &T) -> Option<Utf8Bytes> {
    serde_json::to_string(value).ok().map(Utf8Bytes::from)
}

async fn hub(mut live: broadcast::Receiver<LiveMessage>, taps: Arc<Mutex<Taps>>) {
    loop {
        let received = live.recv().await;
        let (frame, t_s) = match &received {
            Ok(message) => {
                let (session_id, t_s) = match message {
                    LiveMessage::Sample(s) => (s.session_id, Some(s.sample.t_s)),
                    LiveMessage::State(s) => (s.session_id, None),
                    LiveMessage::Charging(c) => (c.session_id, None),
                };
                let Some(text) = text(message) else { continue };
                (
                    Frame {
                        session_id: Some(session_id),
                        text,
                    },
                    t_s,
                )
            }
            Err(RecvError::Lagged(missed)) => {
                let Some(text) = text(&Lagged::new(*missed)) else {
                    continue;
                };
                (
                    Frame {
                        session_id: None,
                        text,
                    },
                    None,
                )
            }
            Err(RecvError::Closed) => {
                lock(&taps).hub_running = false;
                return;
            }
        };
        let mut taps = lock(&taps);
        taps.by_rate
            .retain(|_, tap| tap.frames.receiver_count() > 0);
        if taps.by_rate.is_empty() {
            // Nobody listens: stop taking the station's messages. The next subscriber
            // starts a new hub (under this same lock, so none is missed).
            taps.hub_running = false;
            return;
        }
        for tap in taps.by_rate.values_mut() {
            // Samples are thinned; state changes, charging polls and lag notices pass.
            if t_s.is_none_or(|t_s| tap.decimator.admit(t_s)) {
                // No receiver left between the retain and now: nothing to do.
                let _ = tap.frames.send(frame.clone());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Decimator;

    /// How many of `cycles` samples at `control_hz` pass a decimator at `hz`.
    fn count(hz: u32, control_hz: f64, cycles: u32) -> usize {
        let mut d = Decimator::new(Some(hz));
        (0..cycles)
            .filter(|&i| d.admit(f64::from(i) / control_hz))
            .count()
    }

    #[test]
    fn decimates_to_the_rate_asked() {
        // 125 Hz control thinned to 50 Hz: 8 ms samples against a 20 ms period.
        let n = count(50, 125.0, 1250);
        assert!((495..=505).contains(&n), "{n}");
        let n = count(10, 500.0, 5000);
        assert!((99..=101).contains(&n), "{n}");
        // Asking for more than the control rate passes everything.
        assert_eq!(count(500, 125.0, 125), 125);
    }

    #[test]
    fn without_hz_everything_passes_and_a_new_session_restarts() {
        let mut d = Decimator::new(None);
        assert!((0..100).all(|i| d.admit(f64::from(i))));
        let mut d = Decimator::new(Some(1));
        assert!(d.admit(10.0));
        assert!(!d.admit(10.5));
        // The clock starts again (a new session): the first sample passes.
        assert!(d.admit(0.0));
    }
}
