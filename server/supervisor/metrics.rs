//! What the control loops measure, for `/metrics` (Prometheus text via
//! `prometheus-client`). Every update is an atomic add: the loop never waits on a reader.
//!
//! The histogram has buckets, not values: benches that need exact per-cycle timings (a
//! true maximum, the period between commands) enable a [`CycleRecorder`], which the
//! service never does.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

/// The label of every per-station metric.
pub type StationLabel = Vec<(String, String)>;

/// The control loops' metrics, shared by every station (labelled by station id).
#[derive(Debug, Clone)]
pub struct LoopMetrics {
    /// Time from a robot state's arrival to its command being written (s): from the
    /// loop's task taking the new state to the command's write returning.
    pub cycle_seconds: Family<StationLabel, Histogram, fn() -> Histogram>,
    /// Robot packages the loop did not act on in time: gaps in the controller's clock of
    /// more than 1.5 periods, counted in periods.
    pub missed_cycles: Family<StationLabel, Counter>,
    /// Control cycles run.
    pub cycles: Family<StationLabel, Counter>,
    /// Moments a control loop stopped the arm and went on (a robot state that came late,
    /// a sensor stream gone stale for a moment: `supervisor::plug::RIDE_THROUGH`).
    pub ridden_through: Family<StationLabel, Counter>,
    /// Exact timings of every cycle and live sample, for benches; `None` (the default,
    /// and always in the service) costs the loop one branch per cycle.
    pub recorder: Option<CycleRecorder>,
}

fn cycle_histogram() -> Histogram {
    // 20 µs … ~10 ms: a cycle's own work is microseconds; the tail is the scheduler.
    Histogram::new([
        20e-6, 50e-6, 100e-6, 200e-6, 500e-6, 1e-3, 2e-3, 4e-3, 8e-3, 16e-3,
    ])
}

impl Default for LoopMetrics {
    fn default() -> Self {
        Self {
            cycle_seconds: Family::new_with_constructor(cycle_histogram),
            missed_cycles: Family::default(),
            cycles: Family::default(),
            ridden_through: Family::default(),
            recorder: None,
        }
    }
}

impl LoopMetrics {
    /// Registers every metric in `registry` (names prefixed `teslacharge_`).
    pub fn register(&self, registry: &mut Registry) {
        registry.register(
            "teslacharge_control_cycle_seconds",
            "Time from a robot state's arrival to its command being written",
            self.cycle_seconds.clone(),
        );
        registry.register(
            "teslacharge_missed_cycles",
            "Controller periods the control loop did not act on",
            self.missed_cycles.clone(),
        );
        registry.register(
            "teslacharge_control_cycles",
            "Control cycles run",
            self.cycles.clone(),
        );
        registry.register(
            "teslacharge_control_ridden_through",
            "Moments a control loop stopped the arm for a late robot state or a stale sensor and went on",
            self.ridden_through.clone(),
        );
    }

    /// These metrics, with `recorder` filled by every control loop that uses them.
    #[must_use]
    pub fn with_recorder(mut self, recorder: CycleRecorder) -> Self {
        self.recorder = Some(recorder);
        self
    }

    /// The label set of a station.
    #[must_use]
    pub fn label(station: &str) -> StationLabel {
        vec![("station".to_owned(), station.to_owned())]
    }
}

/// One control cycle's timings, as the loop saw them (tokio's clock).
///
/// The cycle time the histogram observes is `written_at - woke_at`;
/// `written_at - received_at` adds the time the state waited for the loop's task to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    /// The loop run (one motion phase: approach, plug-in, plug-out or retract) the cycle
    /// belongs to, from [`CycleRecorder::begin_run`]: consecutive cycles of one phase
    /// share it.
    pub run: u64,
    /// When the RTDE driver received the robot state ([`RobotState::received_at`]).
    ///
    /// [`RobotState::received_at`]: crate::drivers::ur::rtde::state::RobotState::received_at
    pub received_at: tokio::time::Instant,
    /// When the loop took the state (its task woke on the new package).
    pub woke_at: tokio::time::Instant,
    /// When the command's write returned (the driver wrote it to the socket).
    pub written_at: tokio::time::Instant,
    /// The step on the controller's clock since the previous package acted on (s).
    pub controller_dt_s: f64,
    /// Controller periods skipped before this package (what `missed_cycles` adds).
    pub missed: u64,
    /// The RTDE driver's count of packages the link never delivered, so far
    /// ([`RtdeStats::missed`]): between two cycles its increase is the share of
    /// [`Self::missed`] that the controller (or the network) never sent, the rest the
    /// loop's own — packages that arrived while the loop was still busy or asleep.
    ///
    /// [`RtdeStats::missed`]: crate::drivers::ur::rtde::RtdeStats::missed
    pub link_missed_total: u64,
}

/// One live sample, stamped as it is published on the station's broadcast.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PublishRecord {
    /// The sample's session.
    pub session_id: crate::store::SessionId,
    /// The sample's `t_s` (session time on the controller's clock), which clients see.
    pub t_s: f64,
    /// Right after the broadcast send returned.
    pub published_at: tokio::time::Instant,
}

/// Exact per-cycle and per-sample timings, for benches: the control loop and the
/// station's publisher push one record each per cycle into a `Vec` behind a mutex that
/// nothing else holds during a run (a bench takes the records at the end), so the cost
/// is an uncontended lock and a push. Bounded: past `capacity` records of a kind, new
/// ones are counted in [`Self::overflowed`] and dropped. Shared by every station that
/// uses the same [`LoopMetrics`]; cheap to clone.
#[derive(Debug, Clone)]
pub struct CycleRecorder {
    inner: Arc<RecorderInner>,
}

#[derive(Debug)]
struct RecorderInner {
    capacity: usize,
    runs: AtomicU64,
    overflowed: AtomicU64,
    cycles: Mutex<Vec<CycleRecord>>,
    published: Mutex<Vec<PublishRecord>>,
}

impl CycleRecorder {
    /// A recorder keeping at most `capacity` records of each kind (memory is reserved
    /// as they come, not up front).
    #[must_use]
    pub fn new(capacity: usize) -> Self {
        Self {
            inner: Arc::new(RecorderInner {
                capacity,
                runs: AtomicU64::new(0),
                overflowed: AtomicU64::new(0),
                cycles: Mutex::new(Vec::new()),
                published: Mutex::new(Vec::new()),
            }),
        }
    }

    /// A new loop run's number (0, 1, 2, …).
    pub fn begin_run(&self) -> u64 {
        self.inner.runs.fetch_add(1, Ordering::Relaxed)
    }

    /// Keeps one cycle's record (or counts it as overflowed).
    pub fn record_cycle(&self, record: CycleRecord) {
        push_bounded(&self.inner, &self.inner.cycles, record);
    }

    /// Keeps one published sample's record (or counts it as overflowed).
    pub fn record_publish(&self, record: PublishRecord) {
        push_bounded(&self.inner, &self.inner.published, record);
    }

    /// Takes the cycle records so far (the recorder keeps recording into an empty list).
    #[must_use]
    pub fn take_cycles(&self) -> Vec<CycleRecord> {
        std::mem::take(
            &mut *self
                .inner
                .cycles
                .lock()
                .unwrap_or_else(PoisonError::into_inner),
        )
    }

    /// Takes the publish records so far.
    #[must_use]
    pub fn take_published(&self) -> Vec<PublishRecord> {
        std::mem::take(
            &mut *self
                .inner
                .published
                .lock()
                .unwrap_or_else(PoisonError::into_inner),
        )
    }

    /// Records dropped because a list was full.
    #[must_use]
    pub fn overflowed(&self) -> u64 {
        self.inner.overflowed.load(Ordering::Relaxed)
    }
}

fn push_bounded<T>(inner: &RecorderInner, list: &Mutex<Vec<T>>, record: T) {
    let mut list = list.lock().unwrap_or_else(PoisonError::into_inner);
    if list.len() < inner.capacity {
        list.push(record);
    } else {
        inner.overflowed.fetch_add(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::{CycleRecord, CycleRecorder, LoopMetrics, PublishRecord};
    use crate::store::SessionId;

    fn record(run: u64) -> CycleRecord {
        let now = tokio::time::Instant::now();
        CycleRecord {
            run,
            received_at: now,
            woke_at: now,
            written_at: now,
            controller_dt_s: 0.002,
            missed: 0,
            link_missed_total: 0,
        }
    }

    #[test]
    fn the_recorder_is_off_by_default_and_clones_share_it() {
        assert!(LoopMetrics::default().recorder.is_none());
        let recorder = CycleRecorder::new(10);
        let metrics = LoopMetrics::default().with_recorder(recorder.clone());
        let from_metrics = metrics.clone().recorder.expect("on");
        assert_eq!(from_metrics.begin_run(), 0);
        assert_eq!(recorder.begin_run(), 1);
        from_metrics.record_cycle(record(1));
        let taken = recorder.take_cycles();
        assert_eq!(taken.iter().map(|r| r.run).collect::<Vec<_>>(), [1]);
        assert!(recorder.take_cycles().is_empty(), "taking empties the list");
    }

    #[test]
    fn the_recorder_keeps_at_most_its_capacity_and_counts_the_rest() {
        let recorder = CycleRecorder::new(3);
        for run in 0..5 {
            recorder.record_cycle(record(run));
        }
        let id = SessionId::parse("00112233445566778899aabbccddeeff").expect("id");
        for i in 0..4_u32 {
            recorder.record_publish(PublishRecord {
                session_id: id,
                t_s: f64::from(i) * 0.002,
                published_at: tokio::time::Instant::now(),
            });
        }
        let runs: Vec<_> = recorder.take_cycles().iter().map(|r| r.run).collect();
        assert_eq!(runs, [0, 1, 2], "the first ones are kept");
        assert_eq!(recorder.take_published().len(), 3);
        assert_eq!(recorder.overflowed(), 2 + 1);
    }
}
