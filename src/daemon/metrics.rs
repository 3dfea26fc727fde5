//! Prometheus metrics (prometheus-client; the encoder appends `_total` to counters). Per-agent
//! series are resolved once when an agent appears, so the hot path only bumps atomics.

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct AgentMonitor {
    pub agent: String,
    pub monitor: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct AgentMonitorDetector {
    pub agent: String,
    pub monitor: String,
    pub detector: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Reason {
    pub reason: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Queue {
    pub queue: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ModelInfo {
    pub monitor: String,
    pub model_id: String,
    pub kind: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReloadResult {
    pub result: String,
}

pub type FloatGauge = Gauge<f64, AtomicU64>;

/// Every metric the daemon exports. Cloning shares the underlying series.
#[derive(Clone, Debug, Default)]
pub struct Metrics {
    pub steps: Family<AgentMonitor, Counter>,
    pub alarms: Family<AgentMonitorDetector, Counter>,
    pub suppressed: Family<AgentMonitor, Counter>,
    pub score: Family<AgentMonitor, FloatGauge>,
    pub rejected: Family<Reason, Counter>,
    pub dropped: Family<Queue, Counter>,
    pub step_duration: StepDuration,
    pub active_agents: Gauge,
    pub model_info: Family<ModelInfo, Gauge>,
    pub up: Gauge,
    pub reloads: Family<ReloadResult, Counter>,
    pub alarm_log_errors: Counter,
}

/// Per-transition processing time (all monitors of the agent), in seconds.
#[derive(Clone, Debug)]
pub struct StepDuration(pub Histogram);

impl Default for StepDuration {
    fn default() -> Self {
        // 0.5 µs .. ~0.5 s in factors of two.
        Self(Histogram::new(exponential_buckets(5e-7, 2.0, 21)))
    }
}

impl Metrics {
    /// The metrics and a registry that encodes them.
    pub fn new() -> (Self, Registry) {
        let m = Self::default();
        let mut r = Registry::default();
        r.register(
            "envdrift_steps",
            "Transitions scored, per agent and monitor",
            m.steps.clone(),
        );
        r.register(
            "envdrift_alarms",
            "Alarms raised, per agent, monitor and detector",
            m.alarms.clone(),
        );
        r.register(
            "envdrift_suppressed_detections",
            "Detections dropped by the sign filter, per agent and monitor",
            m.suppressed.clone(),
        );
        r.register(
            "envdrift_score",
            "Last normalised score the detector saw, per agent and monitor",
            m.score.clone(),
        );
        r.register(
            "envdrift_rejected_messages",
            "Messages or transitions rejected, by reason",
            m.rejected.clone(),
        );
        r.register(
            "envdrift_dropped_messages",
            "Messages dropped because a bounded queue was full, by queue",
            m.dropped.clone(),
        );
        r.register(
            "envdrift_step_duration_seconds",
            "Processing time of one transition across the agent's monitors",
            m.step_duration.0.clone(),
        );
        r.register(
            "envdrift_active_agents",
            "Agents being watched",
            m.active_agents.clone(),
        );
        r.register(
            "envdrift_model_info",
            "The model each monitor serves (value 1)",
            m.model_info.clone(),
        );
        r.register(
            "envdrift_up",
            "1 while the daemon is ready (models loaded, Zenoh open), 0 while starting or stopping",
            m.up.clone(),
        );
        r.register(
            "envdrift_reloads",
            "Configuration reloads, by result (ok, partial, failed)",
            m.reloads.clone(),
        );
        r.register(
            "envdrift_alarm_log_errors",
            "Alarms that could not be written or synced to the alarm log",
            m.alarm_log_errors.clone(),
        );
        (m, r)
    }

    pub fn reject(&self, reason: &str) {
        self.rejected
            .get_or_create(&Reason {
                reason: reason.to_string(),
            })
            .inc();
    }

    pub fn drop_message(&self, queue: &str) {
        self.dropped
            .get_or_create(&Queue {
                queue: queue.to_string(),
            })
            .inc();
    }
}

/// Prometheus text exposition (OpenMetrics) of a registry.
pub fn encode(registry: &Registry) -> String {
    let mut out = String::new();
    // Writing into a String cannot fail.
    let _ = prometheus_client::encoding::text::encode(&mut out, registry);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_contract() {
        let (m, r) = Metrics::new();
        let l = AgentMonitor {
            agent: "a".into(),
            monitor: "m".into(),
        };
        m.steps.get_or_create(&l).inc();
        m.score.get_or_create(&l).set(1.5);
        m.reject("malformed_json");
        m.step_duration.0.observe(1e-6);
        let text = encode(&r);
        for name in [
            "envdrift_steps_total{agent=\"a\",monitor=\"m\"} 1",
            "envdrift_score{agent=\"a\",monitor=\"m\"} 1.5",
            "envdrift_rejected_messages_total{reason=\"malformed_json\"} 1",
            "envdrift_step_duration_seconds_count 1",
            "envdrift_up 0",
        ] {
            assert!(text.contains(name), "{name} missing in\n{text}");
        }
    }
}
