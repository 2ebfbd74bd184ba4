//! How punctual the simulated station's own threads were: the evidence that tells, when a
//! session fails on a stale sensor stream, whether the service was slow or its simulated
//! station (or the machine under both) stopped producing frames.
//!
//! Two places are watched, each from the inside:
//!
//! * **The physics thread** — how late each tick woke after its due time, how long its
//!   cycles took, and how many it ran to catch up. A late tick there is a sensor that did
//!   not sample: no driver could have seen a frame.
//! * **The sensor line** — the task that hands each sample to the FT-150's servers one
//!   frame's time after it was taken ([`super::station`]), on the thread that started the
//!   station (in the service, the station's own thread, which also runs its drivers and its
//!   control loop). The longest wall time between two hand-overs, and over that gap how
//!   long that thread ran and how long it waited runnable for a core (the kernel's
//!   `schedstat`): a gap the thread spent runnable is a thread that was not given a core; a
//!   gap it spent running is a thread kept busy by work of its own; a gap it spent neither
//!   is a thread with nothing to hand over (see the physics).
//!
//! The record covers the time since it was last read ([`TimingRecord::take`]): the fault
//! campaign reads it before a session and after, and so gets the session's own figures.

use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::threads::SchedStat;

/// What the physics thread did since the record was last read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PhysicsTiming {
    /// Ticks (wake-ups) counted.
    pub ticks: u64,
    /// The latest a tick woke after it was due (ms).
    pub longest_late_ms: f64,
    /// The controller time that tick began at (s).
    pub longest_late_at_s: f64,
    /// The longest one tick's cycles took to run (ms).
    pub longest_tick_ms: f64,
    /// Cycles run beyond one per tick, to catch up with the wall clock.
    pub caught_up_cycles: u64,
}

/// What the sensor line did since the record was last read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LineTiming {
    /// Samples handed to the sensor's servers.
    pub frames: u64,
    /// The longest wall time between two hand-overs (ms).
    pub longest_gap_ms: f64,
    /// The sample time of the hand-over that ended it (controller time, s).
    pub longest_gap_at_s: f64,
    /// Over that gap, how long the line's thread ran (ms; `None` where the kernel does not
    /// say). The kernel counts a running slice at its next scheduler tick, so this lags
    /// by up to a tick (4 ms at 250 Hz).
    pub gap_running_ms: Option<f64>,
    /// Over that gap, how long the line's thread waited runnable for a core (ms).
    pub gap_runnable_ms: Option<f64>,
    /// The latest a sample was handed over after it was due (ms).
    pub longest_late_ms: f64,
}

/// The station's timing since it was last read: the answer to `timing truth` on the
/// control port.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TimingTruth {
    /// The physics thread.
    pub physics: PhysicsTiming,
    /// The sensor line (all zero when the station has no line latency: the servers then
    /// read the physics directly).
    pub line: LineTiming,
}

/// The record both threads write and the control port reads; each write is one short
/// lock of an uncontended mutex, at 500 Hz and 100 Hz.
#[derive(Debug, Default)]
pub struct TimingRecord(Mutex<TimingTruth>);

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl TimingRecord {
    fn lock(&self) -> MutexGuard<'_, TimingTruth> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The record since the last read, cleared.
    pub fn take(&self) -> TimingTruth {
        std::mem::take(&mut *self.lock())
    }

    /// One physics tick that began at controller time `t_s`, woke `late` after it was
    /// due, ran `cycles` cycles and took `took`.
    pub fn physics_tick(&self, t_s: f64, late: Duration, cycles: u64, took: Duration) {
        let p = &mut self.lock().physics;
        p.ticks += 1;
        p.caught_up_cycles += cycles.saturating_sub(1);
        if ms(late) > p.longest_late_ms {
            p.longest_late_ms = ms(late);
            p.longest_late_at_s = t_s;
        }
        p.longest_tick_ms = p.longest_tick_ms.max(ms(took));
    }
}

/// The sensor line's side: it keeps the previous hand-over, and writes the record.
#[derive(Debug)]
pub struct LineWatch {
    previous: Option<(Instant, Option<SchedStat>)>,
}

impl LineWatch {
    /// Before the first hand-over.
    #[must_use]
    pub const fn new() -> Self {
        Self { previous: None }
    }

    /// A sample of time `t_s` handed over at `now` (the caller's clock, so that a test
    /// on a paused clock sees its own gaps), `late` after it was due.
    pub fn handed_over(&mut self, record: &TimingRecord, t_s: f64, now: Instant, late: Duration) {
        let stat = SchedStat::current_thread();
        let mut truth = record.lock();
        let line = &mut truth.line;
        line.frames += 1;
        line.longest_late_ms = line.longest_late_ms.max(ms(late));
        if let Some((before, stat_before)) = self.previous {
            let gap = ms(now - before);
            if gap > line.longest_gap_ms {
                line.longest_gap_ms = gap;
                line.longest_gap_at_s = t_s;
                let delta = stat_before.zip(stat).map(|(a, b)| b.since(a));
                line.gap_running_ms = delta.map(|d| ms(d.running));
                line.gap_runnable_ms = delta.map(|d| ms(d.runnable));
            }
        }
        self.previous = Some((now, stat));
    }
}

impl Default for LineWatch {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_read_returns_what_was_recorded_since_the_last_one_and_clears_it() {
        let record = TimingRecord::default();
        record.physics_tick(1.0, Duration::from_millis(3), 1, Duration::from_micros(50));
        record.physics_tick(
            1.002,
            Duration::from_millis(12),
            6,
            Duration::from_micros(300),
        );
        record.physics_tick(
            1.016,
            Duration::from_millis(1),
            1,
            Duration::from_micros(40),
        );
        let first = record.take();
        assert_eq!(first.physics.ticks, 3);
        assert_eq!(first.physics.caught_up_cycles, 5);
        assert!((first.physics.longest_late_ms - 12.0).abs() < 1e-9);
        assert!((first.physics.longest_late_at_s - 1.002).abs() < 1e-12);
        assert!((first.physics.longest_tick_ms - 0.3).abs() < 1e-9);
        assert_eq!(record.take(), TimingTruth::default());
    }

    #[test]
    fn the_line_records_its_longest_gap_and_the_threads_share_of_it() {
        let record = TimingRecord::default();
        let mut watch = LineWatch::new();
        watch.handed_over(&record, 0.01, Instant::now(), Duration::ZERO);
        std::thread::sleep(Duration::from_millis(5));
        watch.handed_over(&record, 0.02, Instant::now(), Duration::from_millis(2));
        // A gap the thread spends busy: its running time covers most of it.
        let steal_before_ms = machine_steal_ms();
        let busy_until = Instant::now() + Duration::from_millis(30);
        while Instant::now() < busy_until {
            std::hint::spin_loop();
        }
        watch.handed_over(&record, 0.03, Instant::now(), Duration::ZERO);
        let stolen_ms = machine_steal_ms() - steal_before_ms;
        let line = record.take().line;
        assert_eq!(line.frames, 3);
        assert!(line.longest_gap_ms >= 30.0, "{line:?}");
        assert!((line.longest_gap_at_s - 0.03).abs() < 1e-12);
        assert!((line.longest_late_ms - 2.0).abs() < 1e-9);
        if let (Some(running), Some(runnable)) = (line.gap_running_ms, line.gap_runnable_ms) {
            // Spinning, the thread ran or waited for a core the whole gap, never slept;
            // the kernel adds a running slice to its count at its next scheduler tick
            // (4 ms at 250 Hz), so the count may lag by up to two of them. Time the
            // hypervisor held the virtual CPU (steal) is neither: the guest's clock for
            // its tasks stops then. On a busy shared host that was 17 ms of a 31 ms gap
            // (13 ms running, 0 runnable); steal is counted in 10 ms ticks, so one more.
            let steal_ms = if stolen_ms > 0.0 {
                stolen_ms + 10.0
            } else {
                0.0
            };
            assert!(
                running + runnable + steal_ms >= line.longest_gap_ms - 8.0,
                "{line:?}, {stolen_ms} ms stolen"
            );
        }
    }

    /// The machine's steal time so far, over all its CPUs (ms): `/proc/stat`'s `cpu`
    /// line, eighth value, in `USER_HZ` (100 Hz) ticks; 0 where it cannot be read.
    fn machine_steal_ms() -> f64 {
        let ticks = std::fs::read_to_string("/proc/stat")
            .ok()
            .and_then(|stat| {
                let line = stat.lines().find(|l| l.starts_with("cpu "))?;
                line.split_whitespace().nth(8)?.parse::<u64>().ok()
            })
            .unwrap_or(0);
        #[allow(clippy::cast_precision_loss)] // exact below 2^53 ticks
        let ticks = ticks as f64;
        ticks * 10.0
    }
}
