//! What `/agents` serves: per agent and monitor, the counts and the last score. The engine
//! writes it (when an agent appears, is reset or a reload changes its monitors) and bumps its
//! counters; the HTTP side only reads.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, RwLock};

use prometheus_client::metrics::counter::Counter;
use serde::Serialize;

use crate::metrics::FloatGauge;

/// The stored value of "none yet" in the atomics below.
pub(super) const NONE: u64 = u64::MAX;

/// What `/agents` shows of one agent x monitor; the counters are the Prometheus series.
#[derive(Debug)]
pub struct SlotView {
    pub monitor: String,
    pub kind: String,
    pub detector: String,
    /// The detector's sensitivity and where it came from (`DetectorChoice::describe`).
    pub detector_params: String,
    /// `calibrated`, `explicit` or `default`.
    pub detector_origin: &'static str,
    /// The false-alarm budget the detector is calibrated to, when it is.
    pub false_alarm_every: Option<f64>,
    pub model_id: String,
    pub steps: Counter,
    pub alarms: Counter,
    pub suppressed: Counter,
    pub held: Counter,
    pub score: FloatGauge,
    /// f64 bits of the last normalised score, `NONE` before the first.
    pub(super) last_score: AtomicU64,
    pub(super) last_t: AtomicU64,
    /// The pipeline carries on from a checkpoint, or from the pipeline before a reload.
    pub(super) restored: AtomicBool,
    /// Steps the pipeline has scored, across restarts: what its detector's history covers.
    pub(super) pipeline_steps: AtomicU64,
}

#[derive(Debug, Serialize)]
pub struct SlotJson {
    pub monitor: String,
    pub kind: String,
    pub detector: String,
    pub detector_params: String,
    pub detector_origin: &'static str,
    pub false_alarm_every: Option<f64>,
    pub model_id: String,
    pub steps: u64,
    pub alarms: u64,
    pub suppressed: u64,
    pub held: u64,
    pub last_score: Option<f64>,
    pub last_t: Option<u64>,
    pub restored: bool,
    pub pipeline_steps: u64,
}

impl SlotView {
    pub fn json(&self) -> SlotJson {
        let bits = self.last_score.load(Ordering::Relaxed);
        let t = self.last_t.load(Ordering::Relaxed);
        SlotJson {
            monitor: self.monitor.clone(),
            kind: self.kind.clone(),
            detector: self.detector.clone(),
            detector_params: self.detector_params.clone(),
            detector_origin: self.detector_origin,
            false_alarm_every: self.false_alarm_every,
            model_id: self.model_id.clone(),
            steps: self.steps.get(),
            alarms: self.alarms.get(),
            suppressed: self.suppressed.get(),
            held: self.held.get(),
            last_score: (bits != NONE).then(|| f64::from_bits(bits)),
            last_t: (t != NONE).then_some(t),
            restored: self.restored.load(Ordering::Relaxed),
            pipeline_steps: self.pipeline_steps.load(Ordering::Relaxed),
        }
    }
}

/// The agents and their monitors, as the HTTP side sees them. Written only when an agent
/// appears or a reload changes its monitors.
#[derive(Debug, Default)]
pub struct AgentsView {
    map: RwLock<BTreeMap<String, Vec<Arc<SlotView>>>>,
}

#[derive(Debug, Serialize)]
pub struct AgentJson {
    pub agent: String,
    pub monitors: Vec<SlotJson>,
}

impl AgentsView {
    pub fn json(&self) -> Vec<AgentJson> {
        let map = self.map.read().unwrap_or_else(|p| p.into_inner());
        map.iter()
            .map(|(agent, slots)| AgentJson {
                agent: agent.clone(),
                monitors: slots.iter().map(|s| s.json()).collect(),
            })
            .collect()
    }

    /// Every slot's scored steps: (agent, monitor, steps), for the daily budget's step rates.
    pub fn slot_steps(&self) -> Vec<(String, String, u64)> {
        let map = self.map.read().unwrap_or_else(|p| p.into_inner());
        map.iter()
            .flat_map(|(agent, slots)| {
                slots
                    .iter()
                    .map(|s| (agent.clone(), s.monitor.clone(), s.steps.get()))
            })
            .collect()
    }

    pub fn len(&self) -> usize {
        self.map.read().map(|m| m.len()).unwrap_or(0)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub(super) fn set(&self, agent: &str, slots: Vec<Arc<SlotView>>) {
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        map.insert(agent.to_string(), slots);
    }

    pub(super) fn remove(&self, agent: &str) {
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        map.remove(agent);
    }
}
