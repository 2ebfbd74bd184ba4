//! What the control loops measure, for `/metrics` (Prometheus text via
//! `prometheus-client`). Every update is an atomic add: the loop never waits on a reader.

use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

/// The label of every per-station metric.
pub type StationLabel = Vec<(String, String)>;

/// The control loops' metrics, shared by every station (labelled by station id).
#[derive(Debug, Clone)]
pub struct LoopMetrics {
    /// Time from a robot state's arrival to its command being written (s).
    pub cycle_seconds: Family<StationLabel, Histogram, fn() -> Histogram>,
    /// Robot packages the loop did not act on in time: gaps in the controller's clock of
    /// more than 1.5 periods, counted in periods.
    pub missed_cycles: Family<StationLabel, Counter>,
    /// Control cycles run.
    pub cycles: Family<StationLabel, Counter>,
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
    }

    /// The label set of a station.
    #[must_use]
    pub fn label(station: &str) -> StationLabel {
        vec![("station".to_owned(), station.to_owned())]
    }
}
