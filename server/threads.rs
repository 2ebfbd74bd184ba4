//! Thread priorities: the control loop before everything else.
//!
//! A station's control loop does about 50 µs of work in each 2 ms period, yet on a 2-core
//! machine with 500 WebSocket clients it missed about 5 % of its periods
//! (`benches/ws_fanout.rs`): its thread, woken by the robot's state, waited for a core
//! behind the API's busy workers. Who waits is the scheduler's choice, so it is told:
//!
//! - **A station's thread** — its control loop, its drivers' actors and, for a simulated
//!   station, the simulator's servers and physics, which it starts and which inherit its
//!   scheduling — asks for the real-time policy `SCHED_FIFO` at priority
//!   [`CONTROL_FIFO_PRIORITY`]: a woken station thread then runs at once, ahead of every
//!   ordinary thread. That takes `CAP_SYS_NICE` (root, `docker run --cap-add SYS_NICE`,
//!   or an `rtprio` limit); without it the thread keeps its ordinary priority and the log
//!   says so once. None of these threads spins: each sleeps until its next event, so a
//!   real-time thread cannot starve the machine.
//! - **The API's runtime threads** (HTTP, the WebSocket fan-out, the telemetry writer,
//!   OCPP) run at nice [`BACKGROUND_NICE`], which needs no privilege, so that even
//!   without the real-time policy the fair scheduler prefers a woken station thread.
//!
//! Neither changes what any thread does, only who waits for a core.

use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id,
};

/// A station thread's `SCHED_FIFO` priority (1–99): above ordinary threads, below the
/// kernel's interrupt threads (50), which must keep serving the network card.
pub const CONTROL_FIFO_PRIORITY: u8 = 40;

/// The niceness of the API's runtime threads (0 is ordinary, 19 the lowest).
pub const BACKGROUND_NICE: i8 = 10;

/// What a thread is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// A station's control loop and what it must not wait for.
    Control,
    /// Everything that may wait a few milliseconds.
    Background,
}

/// Sets the calling thread's scheduling for `role`.
///
/// # Errors
/// A sentence saying what was refused (typically: no privilege for `SCHED_FIFO`); the
/// thread then keeps its scheduling.
pub fn set_current(role: Role) -> Result<(), String> {
    match role {
        Role::Control => {
            let priority = ThreadPriorityValue::try_from(CONTROL_FIFO_PRIORITY)?;
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(priority),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
            )
            .map_err(|e| {
                format!(
                    "SCHED_FIFO priority {CONTROL_FIFO_PRIORITY} refused ({e:?}): the control \
                     loop runs at the ordinary priority (grant CAP_SYS_NICE to change that)"
                )
            })
        }
        Role::Background => {
            let priority = ThreadPriorityValue::try_from(crossplatform_for_nice(BACKGROUND_NICE))?;
            set_thread_priority_and_policy(
                thread_native_id(),
                ThreadPriority::Crossplatform(priority),
                ThreadSchedulePolicy::Normal(thread_priority::NormalThreadSchedulePolicy::Other),
            )
            .map_err(|e| format!("nice {BACKGROUND_NICE} refused ({e:?})"))
        }
    }
}

/// The crate's cross-platform value (0–99) that it maps to `nice` on Linux: it maps
/// `p` to `trunc(39 · (1 − p/99)) − 20`; this is the `p` that gives `nice`.
fn crossplatform_for_nice(nice: i8) -> u8 {
    (0..=99_u8)
        .find(|&p| {
            let ratio = 1.0 - f32::from(p) / 99.0;
            #[allow(clippy::cast_possible_truncation)] // 0 ≤ 39·ratio ≤ 39
            let mapped = (39.0 * ratio) as i8 - 20;
            mapped == nice
        })
        .unwrap_or(0)
}

/// What the kernel counts of one thread's scheduling (`/proc/thread-self/schedstat`):
/// how long it has run, and how long it has waited runnable for a core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SchedStat {
    /// Time on a core.
    pub running: std::time::Duration,
    /// Time runnable but waiting for a core (the run queue's delay).
    pub runnable: std::time::Duration,
}

impl SchedStat {
    /// The calling thread's counts; `None` where the kernel does not keep them.
    #[must_use]
    pub fn current_thread() -> Option<Self> {
        let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        let mut fields = text.split_whitespace().map(str::parse::<u64>);
        let running = fields.next()?.ok()?;
        let runnable = fields.next()?.ok()?;
        Some(Self {
            running: std::time::Duration::from_nanos(running),
            runnable: std::time::Duration::from_nanos(runnable),
        })
    }

    /// What was counted from `earlier` to `self`.
    #[must_use]
    pub fn since(self, earlier: Self) -> Self {
        Self {
            running: self.running.saturating_sub(earlier.running),
            runnable: self.runnable.saturating_sub(earlier.runnable),
        }
    }
}

/// A multi-threaded tokio runtime whose threads run as [`Role::Background`] (the thread
/// that calls `block_on` keeps its own scheduling, so station threads started from it do
/// not inherit the lower priority).
///
/// # Errors
/// The runtime cannot be built.
pub fn background_runtime(
    worker_threads: Option<usize>,
) -> std::io::Result<tokio::runtime::Runtime> {
    let mut builder = tokio::runtime::Builder::new_multi_thread();
    if let Some(n) = worker_threads {
        builder.worker_threads(n);
    }
    builder
        .enable_all()
        .on_thread_start(|| {
            // Best effort: an ordinary priority is what these threads had before.
            let _ = set_current(Role::Background);
        })
        .build()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crossplatform_value_maps_back_to_the_niceness_asked() {
        for nice in [-20_i8, -5, 0, 10, 19] {
            let p = crossplatform_for_nice(nice);
            let ratio = 1.0 - f32::from(p) / 99.0;
            #[allow(clippy::cast_possible_truncation)]
            let mapped = (39.0 * ratio) as i8 - 20;
            assert_eq!(mapped, nice, "p = {p}");
        }
    }

    /// The calling thread's niceness, as the kernel reports it (field 19 of its stat).
    fn niceness() -> i64 {
        let stat = std::fs::read_to_string("/proc/thread-self/stat").expect("procfs");
        let after_name = &stat[stat.rfind(')').expect("a name") + 2..];
        after_name
            .split_whitespace()
            .nth(16)
            .and_then(|n| n.parse().ok())
            .expect("a niceness")
    }

    #[test]
    fn a_background_thread_runs_at_its_niceness_and_its_siblings_do_not() {
        let nice = std::thread::spawn(|| {
            let before = niceness();
            set_current(Role::Background).expect("raising niceness needs no privilege");
            (before, niceness())
        })
        .join()
        .expect("thread");
        assert_eq!(nice, (0, i64::from(BACKGROUND_NICE)));
        assert_eq!(niceness(), 0, "only the calling thread");
    }
}
