//! Prometheus metrics (prometheus-client; the encoder appends `_total` to counters). Per-agent
//! series are resolved once when an agent appears, so the hot path only bumps atomics.
//!
//! One file over 700 lines on purpose: it is the one list of the daemon's families, their
//! names, help texts and labels, registered in one place so the whole instrumentation reads as
//! one reference (docs/operations.md mirrors it); split by stage it would hide a family's
//! name from whoever looks for it.

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::{EncodeLabelSet, EncodeMetric};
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
pub struct MonitorLabel {
    pub monitor: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct MonitorHow {
    pub monitor: String,
    pub how: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReloadResult {
    pub result: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct CheckpointResult {
    pub result: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Outcome {
    pub outcome: String,
}

/// What became of a checkpoint handed to the writer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CheckpointWrite {
    Ok,
    Failed,
    /// The previous one was still being written.
    Skipped,
}

impl CheckpointWrite {
    pub const ALL: [CheckpointWrite; 3] = [Self::Ok, Self::Failed, Self::Skipped];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Failed => "failed",
            Self::Skipped => "skipped",
        }
    }
}

/// Family names and help texts.
const HELP: &[(&str, &str)] = &[
    (
        "envdrift_steps",
        "Transitions scored, per agent and monitor",
    ),
    (
        "envdrift_alarms",
        "Alarms raised, per agent, monitor and detector",
    ),
    (
        "envdrift_suppressed_detections",
        "Detections dropped by the sign filter, per agent and monitor",
    ),
    (
        "envdrift_held_detections",
        "Detections held back by the alarm holdoff (within alarm_holdoff steps of an alarm), per agent and monitor",
    ),
    (
        "envdrift_score",
        "Last normalised score the detector saw, per agent and monitor",
    ),
    (
        "envdrift_rejected_messages",
        "Messages or transitions rejected, by reason",
    ),
    (
        "envdrift_dropped_messages",
        "Messages dropped because a bounded queue was full, by queue",
    ),
    (
        "envdrift_step_duration_seconds",
        "Processing time of one transition across the agent's monitors (a run of steps scored together is observed once, at its mean)",
    ),
    ("envdrift_active_agents", "Agents being watched"),
    (
        "envdrift_model_info",
        "The model each monitor serves (value 1)",
    ),
    (
        "envdrift_up",
        "1 while the daemon is ready (models loaded, Zenoh open), 0 while starting or stopping",
    ),
    (
        "envdrift_reloads",
        "Configuration reloads, by result (ok, partial, failed)",
    ),
    (
        "envdrift_alarm_log_errors",
        "Failed writes or syncs of the alarm log (a full disk, say); each is cut back to the last whole commit and retried, its records waiting in memory (envdrift_alarm_log_pending)",
    ),
    (
        "envdrift_alarm_log_pending",
        "Records published but not yet written to the alarm log, waiting for a failed log to be writable again",
    ),
    (
        "envdrift_alarm_log_lost",
        "Records published that never reached the alarm log: beyond the 64 MiB held while it could not be written, or still held when the daemon stopped",
    ),
    (
        "envdrift_alarm_log_commits",
        "Group commits of the alarm log: one write and one sync for all the records queued when the writer woke",
    ),
    (
        "envdrift_alarm_queue_full",
        "Records the processing thread had to wait to hand to the alarm writer, its queue being full (the writer's syncs holding processing back)",
    ),
    (
        "envdrift_alarm_log_commit_seconds",
        "Time one group commit of the alarm log took to write and sync",
    ),
    (
        "envdrift_alarm_publish_seconds",
        "Time the alarm writer took to publish one committed group (Zenoh, the /alarms and /incidents stores, the live stream)",
    ),
    (
        "envdrift_alarm_delay_seconds",
        "Time from an alarm or incident record being raised to its publication, after the alarm log's sync: the daemon's share of publish-to-alarm latency after scoring",
    ),
    (
        "envdrift_ingest_wait_seconds",
        "Time a message waited in the ingest queue, from Zenoh's callback to the processing thread",
    ),
    (
        "envdrift_evicted_agents",
        "Agents evicted after sending nothing for limits.agent_idle_timeout",
    ),
    (
        "envdrift_publisher_restarts",
        "Steps whose t went back with episode_start: a publisher's new run",
    ),
    (
        "envdrift_fleet_members",
        "Live members of this daemon's fleet, itself included (1 without a fleet)",
    ),
    (
        "envdrift_fleet_skipped_messages",
        "Messages for agents another fleet member owns, dropped before they were queued",
    ),
    (
        "envdrift_fleet_released_agents",
        "Agents handed to another fleet member after a membership change",
    ),
    (
        "envdrift_ingest_queue_bytes",
        "Payload bytes waiting in the ingest queue (bounded by limits.ingest_queue_bytes)",
    ),
    (
        "envdrift_http_connections",
        "HTTP connections open now (live streams included), at most http.max_connections",
    ),
    (
        "envdrift_http_connections_rejected",
        "HTTP connections closed at once because http.max_connections were open",
    ),
    (
        "envdrift_http_connections_timed_out",
        "HTTP connections closed because no complete request head came within http.header_read_timeout (half-sent requests and idle keep-alive connections)",
    ),
    (
        "envdrift_http_probe_connections",
        "Connections open now on the probe listener (http.probe_listen; /livez and /readyz only)",
    ),
    (
        "envdrift_http_probe_connections_rejected",
        "Probe-listener connections closed at once because all of its 16 slots were held",
    ),
    (
        "envdrift_http_probe_connections_timed_out",
        "Probe-listener connections closed because no complete request head came within 2 s",
    ),
    (
        "envdrift_checkpoint_writes",
        "Checkpoints of the detectors' state, by result (ok, failed, skipped: the previous one was still being written)",
    ),
    (
        "envdrift_checkpoint_last_bytes",
        "Size of the last checkpoint written",
    ),
    (
        "envdrift_checkpoint_last_write_seconds",
        "Time the last checkpoint took to write and sync",
    ),
    (
        "envdrift_checkpoint_last_success_timestamp_seconds",
        "Unix time of the last checkpoint written (0: none yet)",
    ),
    (
        "envdrift_checkpoint_loads",
        "Checkpoints read at start, by result (restored, none, unreadable, off)",
    ),
    (
        "envdrift_checkpoint_pipelines",
        "Pipelines of the checkpoint read at start, by outcome (restored, or why they started fresh or were dropped)",
    ),
    (
        "envdrift_open_incidents",
        "Incidents firing (opened by an alarm, not resolved yet), per monitor",
    ),
    ("envdrift_incidents_opened", "Incidents opened, per monitor"),
    (
        "envdrift_incidents_resolved",
        "Incidents resolved, per monitor and how (score, api, gone)",
    ),
];

fn help(name: &str) -> &'static str {
    HELP.iter().find(|(n, _)| *n == name).map_or("", |(_, h)| h)
}

pub type FloatGauge = Gauge<f64, AtomicU64>;

/// Every metric the daemon exports. Cloning shares the underlying series.
#[derive(Clone, Debug, Default)]
pub struct Metrics {
    pub steps: Family<AgentMonitor, Counter>,
    pub alarms: Family<AgentMonitorDetector, Counter>,
    pub suppressed: Family<AgentMonitor, Counter>,
    pub held: Family<AgentMonitor, Counter>,
    pub score: Family<AgentMonitor, FloatGauge>,
    pub rejected: Family<Reason, Counter>,
    pub dropped: Family<Queue, Counter>,
    pub step_duration: StepDuration,
    pub active_agents: Gauge,
    pub model_info: Family<ModelInfo, Gauge>,
    pub up: Gauge,
    pub reloads: Family<ReloadResult, Counter>,
    pub alarm_log_errors: Counter,
    pub alarm_log_pending: Gauge,
    pub alarm_log_lost: Counter,
    pub alarm_log_commits: Counter,
    pub alarm_queue_full: Counter,
    pub alarm_log_commit_seconds: Seconds,
    pub alarm_publish_seconds: Seconds,
    pub alarm_delay_seconds: Seconds,
    pub ingest_wait_seconds: Seconds,
    pub evicted_agents: Counter,
    pub publisher_restarts: Counter,
    pub ingest_queue_bytes: Gauge,
    pub fleet_members: Gauge,
    pub fleet_skipped: Counter,
    pub fleet_released: Counter,
    pub http: HttpConnections,
    /// The same for the probe listener (`http.probe_listen`).
    pub probe: HttpConnections,
    pub checkpoint_writes: Family<CheckpointResult, Counter>,
    pub checkpoint_last_bytes: Gauge,
    pub checkpoint_last_write_seconds: FloatGauge,
    pub checkpoint_last_success: Gauge,
    pub checkpoint_loads: Family<CheckpointResult, Counter>,
    pub checkpoint_pipelines: Family<Outcome, Counter>,
    pub open_incidents: Family<MonitorLabel, Gauge>,
    pub incidents_opened: Family<MonitorLabel, Counter>,
    pub incidents_resolved: Family<MonitorHow, Counter>,
}

/// The HTTP server's connection accounting (`http_server.rs`).
#[derive(Clone, Debug, Default)]
pub struct HttpConnections {
    pub open: Gauge,
    pub rejected: Counter,
    pub timed_out: Counter,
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

/// A duration in seconds, from 1 µs to about 8 s in factors of two: waits and syncs that
/// are microseconds when all is well and seconds under a backlog.
#[derive(Clone, Debug)]
pub struct Seconds(pub Histogram);

impl Default for Seconds {
    fn default() -> Self {
        Self(Histogram::new(exponential_buckets(1e-6, 2.0, 24)))
    }
}

impl Metrics {
    /// The metrics and a registry that encodes them.
    pub fn new() -> (Self, Registry) {
        let m = Self::default();
        let mut r = Registry::default();
        r.register("envdrift_steps", help("envdrift_steps"), m.steps.clone());
        r.register("envdrift_alarms", help("envdrift_alarms"), m.alarms.clone());
        r.register(
            "envdrift_suppressed_detections",
            help("envdrift_suppressed_detections"),
            m.suppressed.clone(),
        );
        r.register(
            "envdrift_held_detections",
            help("envdrift_held_detections"),
            m.held.clone(),
        );
        r.register("envdrift_score", help("envdrift_score"), m.score.clone());
        r.register(
            "envdrift_rejected_messages",
            help("envdrift_rejected_messages"),
            m.rejected.clone(),
        );
        r.register(
            "envdrift_dropped_messages",
            help("envdrift_dropped_messages"),
            m.dropped.clone(),
        );
        r.register(
            "envdrift_step_duration_seconds",
            help("envdrift_step_duration_seconds"),
            m.step_duration.0.clone(),
        );
        r.register(
            "envdrift_active_agents",
            help("envdrift_active_agents"),
            m.active_agents.clone(),
        );
        r.register(
            "envdrift_model_info",
            help("envdrift_model_info"),
            m.model_info.clone(),
        );
        r.register("envdrift_up", help("envdrift_up"), m.up.clone());
        r.register(
            "envdrift_reloads",
            help("envdrift_reloads"),
            m.reloads.clone(),
        );
        r.register(
            "envdrift_alarm_log_errors",
            help("envdrift_alarm_log_errors"),
            m.alarm_log_errors.clone(),
        );
        r.register(
            "envdrift_alarm_log_pending",
            help("envdrift_alarm_log_pending"),
            m.alarm_log_pending.clone(),
        );
        r.register(
            "envdrift_alarm_log_lost",
            help("envdrift_alarm_log_lost"),
            m.alarm_log_lost.clone(),
        );
        for (name, h) in [
            (
                "envdrift_alarm_log_commit_seconds",
                &m.alarm_log_commit_seconds,
            ),
            ("envdrift_alarm_publish_seconds", &m.alarm_publish_seconds),
            ("envdrift_alarm_delay_seconds", &m.alarm_delay_seconds),
            ("envdrift_ingest_wait_seconds", &m.ingest_wait_seconds),
        ] {
            r.register(name, help(name), h.0.clone());
        }
        r.register(
            "envdrift_alarm_log_commits",
            help("envdrift_alarm_log_commits"),
            m.alarm_log_commits.clone(),
        );
        r.register(
            "envdrift_alarm_queue_full",
            help("envdrift_alarm_queue_full"),
            m.alarm_queue_full.clone(),
        );
        r.register(
            "envdrift_evicted_agents",
            help("envdrift_evicted_agents"),
            m.evicted_agents.clone(),
        );
        r.register(
            "envdrift_publisher_restarts",
            help("envdrift_publisher_restarts"),
            m.publisher_restarts.clone(),
        );
        r.register(
            "envdrift_fleet_members",
            help("envdrift_fleet_members"),
            m.fleet_members.clone(),
        );
        r.register(
            "envdrift_fleet_skipped_messages",
            help("envdrift_fleet_skipped_messages"),
            m.fleet_skipped.clone(),
        );
        r.register(
            "envdrift_fleet_released_agents",
            help("envdrift_fleet_released_agents"),
            m.fleet_released.clone(),
        );
        r.register(
            "envdrift_ingest_queue_bytes",
            help("envdrift_ingest_queue_bytes"),
            m.ingest_queue_bytes.clone(),
        );
        r.register(
            "envdrift_http_connections",
            help("envdrift_http_connections"),
            m.http.open.clone(),
        );
        r.register(
            "envdrift_http_connections_rejected",
            help("envdrift_http_connections_rejected"),
            m.http.rejected.clone(),
        );
        r.register(
            "envdrift_http_connections_timed_out",
            help("envdrift_http_connections_timed_out"),
            m.http.timed_out.clone(),
        );
        r.register(
            "envdrift_http_probe_connections",
            help("envdrift_http_probe_connections"),
            m.probe.open.clone(),
        );
        r.register(
            "envdrift_http_probe_connections_rejected",
            help("envdrift_http_probe_connections_rejected"),
            m.probe.rejected.clone(),
        );
        r.register(
            "envdrift_http_probe_connections_timed_out",
            help("envdrift_http_probe_connections_timed_out"),
            m.probe.timed_out.clone(),
        );
        r.register(
            "envdrift_checkpoint_writes",
            help("envdrift_checkpoint_writes"),
            m.checkpoint_writes.clone(),
        );
        r.register(
            "envdrift_checkpoint_last_bytes",
            help("envdrift_checkpoint_last_bytes"),
            m.checkpoint_last_bytes.clone(),
        );
        r.register(
            "envdrift_checkpoint_last_write_seconds",
            help("envdrift_checkpoint_last_write_seconds"),
            m.checkpoint_last_write_seconds.clone(),
        );
        r.register(
            "envdrift_checkpoint_last_success_timestamp_seconds",
            help("envdrift_checkpoint_last_success_timestamp_seconds"),
            m.checkpoint_last_success.clone(),
        );
        r.register(
            "envdrift_checkpoint_loads",
            help("envdrift_checkpoint_loads"),
            m.checkpoint_loads.clone(),
        );
        r.register(
            "envdrift_checkpoint_pipelines",
            help("envdrift_checkpoint_pipelines"),
            m.checkpoint_pipelines.clone(),
        );
        r.register(
            "envdrift_open_incidents",
            help("envdrift_open_incidents"),
            m.open_incidents.clone(),
        );
        r.register(
            "envdrift_incidents_opened",
            help("envdrift_incidents_opened"),
            m.incidents_opened.clone(),
        );
        r.register(
            "envdrift_incidents_resolved",
            help("envdrift_incidents_resolved"),
            m.incidents_resolved.clone(),
        );
        m.zero_series();
        (m, r)
    }

    pub fn checkpoint_write(&self, result: CheckpointWrite) {
        self.checkpoint_writes
            .get_or_create(&CheckpointResult {
                result: result.as_str().into(),
            })
            .inc();
    }

    /// A checkpoint written: counted, with its size, how long it took and when.
    pub fn checkpoint_written(&self, bytes: usize, took: std::time::Duration, unix_ms: u64) {
        self.checkpoint_write(CheckpointWrite::Ok);
        self.checkpoint_last_bytes
            .set(i64::try_from(bytes).unwrap_or(i64::MAX));
        self.checkpoint_last_write_seconds.set(took.as_secs_f64());
        self.checkpoint_last_success
            .set(i64::try_from(unix_ms / 1000).unwrap_or(i64::MAX));
    }

    pub fn checkpoint_writes(&self, result: CheckpointWrite) -> u64 {
        self.checkpoint_writes
            .get_or_create(&CheckpointResult {
                result: result.as_str().into(),
            })
            .get()
    }

    /// The checkpoint read at start: `restored`, `none`, `unreadable` or `off`.
    pub fn checkpoint_load(&self, result: &str) {
        self.checkpoint_loads
            .get_or_create(&CheckpointResult {
                result: result.into(),
            })
            .inc();
    }

    /// One pipeline of the checkpoint read at start, by what became of it.
    pub fn checkpoint_pipeline(&self, outcome: &str) {
        self.checkpoint_pipelines
            .get_or_create(&Outcome {
                outcome: outcome.into(),
            })
            .inc();
    }

    /// Counts an incident record as the alarm writer delivers it.
    pub fn incident(&self, i: &crate::record::Incident) {
        let monitor = MonitorLabel {
            monitor: i.monitor.clone(),
        };
        match i.how {
            None => {
                self.incidents_opened.get_or_create(&monitor).inc();
                self.open_incidents.get_or_create(&monitor).inc();
            }
            Some(how) => {
                self.incidents_resolved
                    .get_or_create(&MonitorHow {
                        monitor: i.monitor.clone(),
                        how: how.as_str().into(),
                    })
                    .inc();
                self.open_incidents.get_or_create(&monitor).dec();
            }
        }
    }

    /// Every monitor's incident series from 0, so `increase()` in alert rules sees the first
    /// incident. Called at start and for the monitors a reload adds.
    pub fn zero_incidents<'a>(&self, monitors: impl IntoIterator<Item = &'a str>) {
        for m in monitors {
            let monitor = MonitorLabel {
                monitor: m.to_string(),
            };
            let _ = self.incidents_opened.get_or_create(&monitor);
            let _ = self.open_incidents.get_or_create(&monitor);
            for how in crate::record::How::ALL {
                let _ = self.incidents_resolved.get_or_create(&MonitorHow {
                    monitor: m.to_string(),
                    how: how.as_str().into(),
                });
            }
        }
    }

    /// The open incidents the alarm log held at start.
    pub fn count_open(&self, open: &[crate::record::Incident]) {
        for i in open {
            self.open_incidents
                .get_or_create(&MonitorLabel {
                    monitor: i.monitor.clone(),
                })
                .inc();
        }
    }

    pub fn reject(&self, reason: envdrift_core::wire::Reason) {
        self.rejected
            .get_or_create(&Reason {
                reason: reason.as_str().to_string(),
            })
            .inc();
    }
}

impl Metrics {
    fn zero_series(&self) {
        // Every reason, so each series exists (at 0) from the start and `rate()` in alert
        // rules works before the first bad message.
        for r in envdrift_core::wire::Reason::ALL {
            let _ = self.rejected.get_or_create(&Reason {
                reason: r.as_str().to_string(),
            });
        }
        let _ = self.dropped.get_or_create(&Queue {
            queue: "ingest".to_string(),
        });
        for w in CheckpointWrite::ALL {
            let _ = self.checkpoint_writes.get_or_create(&CheckpointResult {
                result: w.as_str().into(),
            });
        }
        for result in ["restored", "none", "unreadable", "off"] {
            let _ = self.checkpoint_loads.get_or_create(&CheckpointResult {
                result: result.into(),
            });
        }
        for outcome in crate::record::RestoreOutcome::ALL {
            let _ = self.checkpoint_pipelines.get_or_create(&Outcome {
                outcome: outcome.as_str().into(),
            });
        }
    }

    /// Families without any series yet; the encoder leaves them out, we describe them anyway
    /// so dashboards and alert rules can tell "no agent yet" from "no such metric".
    fn empty_families(&self) -> Vec<(&'static str, &'static str)> {
        let mut out = Vec::new();
        for (name, kind, empty) in [
            ("envdrift_steps", "counter", self.steps.is_empty()),
            ("envdrift_alarms", "counter", self.alarms.is_empty()),
            (
                "envdrift_suppressed_detections",
                "counter",
                self.suppressed.is_empty(),
            ),
            ("envdrift_held_detections", "counter", self.held.is_empty()),
            ("envdrift_score", "gauge", self.score.is_empty()),
            ("envdrift_model_info", "gauge", self.model_info.is_empty()),
            ("envdrift_reloads", "counter", self.reloads.is_empty()),
            (
                "envdrift_open_incidents",
                "gauge",
                self.open_incidents.is_empty(),
            ),
            (
                "envdrift_incidents_opened",
                "counter",
                self.incidents_opened.is_empty(),
            ),
            (
                "envdrift_incidents_resolved",
                "counter",
                self.incidents_resolved.is_empty(),
            ),
        ] {
            if empty {
                out.push((name, kind));
            }
        }
        out
    }

    /// Prometheus text exposition (OpenMetrics) of the registry made with these metrics.
    pub fn encode(&self, registry: &Registry) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, registry);
        let empty = self.empty_families();
        if !empty.is_empty() {
            let at = out.rfind("# EOF").unwrap_or(out.len());
            let mut extra = String::new();
            for (name, kind) in empty {
                extra.push_str(&format!(
                    "# HELP {name} {}.\n# TYPE {name} {kind}\n",
                    help(name)
                ));
            }
            out.insert_str(at, &extra);
        }
        out
    }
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
        m.reject(envdrift_core::wire::Reason::MalformedJson);
        m.step_duration.0.observe(1e-6);
        assert!(m.encode(&r).contains("# TYPE envdrift_alarms counter\n"));
        let text = m.encode(&r);
        for name in [
            "envdrift_steps_total{agent=\"a\",monitor=\"m\"} 1",
            "envdrift_score{agent=\"a\",monitor=\"m\"} 1.5",
            "envdrift_rejected_messages_total{reason=\"malformed_json\"} 1",
            "envdrift_step_duration_seconds_count 1",
            "envdrift_up 0",
            "envdrift_rejected_messages_total{reason=\"gap\"} 0",
            "envdrift_http_connections 0",
            "envdrift_http_connections_rejected_total 0",
            "envdrift_http_connections_timed_out_total 0",
            "envdrift_alarm_log_commits_total 0",
            "envdrift_alarm_queue_full_total 0",
            "envdrift_alarm_log_commit_seconds_count 0",
            "envdrift_ingest_wait_seconds_count 0",
            "envdrift_alarm_publish_seconds_count 0",
            "envdrift_alarm_delay_seconds_count 0",
        ] {
            assert!(text.contains(name), "{name} missing in\n{text}");
        }
    }
}
