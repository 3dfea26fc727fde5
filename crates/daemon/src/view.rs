//! What `/agents` serves: per agent and monitor, the counts and the last score; each agent's
//! last rejected message; and the agents whose messages got no slot (no monitor matches them,
//! their first messages were unusable, or the agent limit was reached), so nothing an agent
//! sends is dropped without a trace an operator can find. The engine writes it (when an agent
//! appears, is reset or a reload changes its monitors, or a message is rejected) and bumps its
//! counters; the HTTP side only reads.

use std::collections::BTreeMap;
use std::fmt::Display;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{SystemTime, UNIX_EPOCH};

use envdrift_core::wire::Reason;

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

/// Agents without a slot that `/agents` lists by name; beyond it, the least recently heard
/// are dropped from the list (their messages are still counted, in `messages_not_listed` and
/// in `envdrift_rejected_messages_total`), so junk under many names cannot grow it.
pub const REFUSED_LISTED: usize = 100;

/// The detail of a repeated rejection is rewritten at most this often (ms): a misbehaving
/// agent at full rate costs a counter and a clock read per message, not a string.
const DETAIL_EVERY_MS: u64 = 1000;

/// The last rejection of an agent's messages, and how many were rejected.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rejection {
    /// The reason, as `envdrift_rejected_messages_total` labels it (`wrong_dimension`, ...).
    pub reason: &'static str,
    /// What was wrong, as the daemon's log says it.
    pub detail: String,
    /// Messages (or steps) rejected for this agent since it was first rejected.
    pub rejected: u64,
    pub last_unix_ms: u64,
}

impl Rejection {
    fn new(reason: Reason, detail: &dyn Display) -> Self {
        Self {
            reason: reason.as_str(),
            detail: detail.to_string(),
            rejected: 1,
            last_unix_ms: now_ms(),
        }
    }

    /// One more rejection: counted; its detail kept unless the reason changed or a second
    /// has passed.
    fn again(&mut self, reason: Reason, detail: &dyn Display) {
        let now = now_ms();
        self.rejected += 1;
        if self.reason != reason.as_str() || now >= self.last_unix_ms + DETAIL_EVERY_MS {
            self.reason = reason.as_str();
            self.detail = detail.to_string();
            self.last_unix_ms = now;
        }
    }
}

fn now_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

#[derive(Debug, Default)]
struct Refused {
    listed: BTreeMap<String, Rejection>,
    not_listed: u64,
}

/// The agents and their monitors, as the HTTP side sees them. Written only when an agent
/// appears or a reload changes its monitors, and on rejected messages.
#[derive(Debug, Default)]
pub struct AgentsView {
    map: RwLock<BTreeMap<String, Vec<Arc<SlotView>>>>,
    /// The last rejection of each agent that has a slot.
    rejections: Mutex<BTreeMap<String, Rejection>>,
    refused: Mutex<Refused>,
}

#[derive(Debug, Serialize)]
pub struct AgentJson {
    pub agent: String,
    pub monitors: Vec<SlotJson>,
    /// Its last rejected message, if any was (`null` when none).
    pub last_rejection: Option<Rejection>,
}

/// One agent whose messages got no slot.
#[derive(Debug, Serialize)]
pub struct RefusedJson {
    pub agent: String,
    #[serde(flatten)]
    pub rejection: Rejection,
}

/// `/agents`' `unmonitored` section.
#[derive(Debug, Serialize)]
pub struct UnmonitoredJson {
    /// By name, at most [`REFUSED_LISTED`], the most recently heard kept.
    pub agents: Vec<RefusedJson>,
    /// Messages of agents dropped from the list.
    pub messages_not_listed: u64,
    pub listed_at_most: usize,
}

impl AgentsView {
    pub fn json(&self) -> Vec<AgentJson> {
        let map = self.map.read().unwrap_or_else(|p| p.into_inner());
        let rejections = self.rejections.lock().unwrap_or_else(|p| p.into_inner());
        map.iter()
            .map(|(agent, slots)| AgentJson {
                agent: agent.clone(),
                monitors: slots.iter().map(|s| s.json()).collect(),
                last_rejection: rejections.get(agent).cloned(),
            })
            .collect()
    }

    /// The agents whose messages got no slot, for `/agents`.
    pub fn unmonitored_json(&self) -> UnmonitoredJson {
        let r = self.refused.lock().unwrap_or_else(|p| p.into_inner());
        UnmonitoredJson {
            agents: r
                .listed
                .iter()
                .map(|(agent, rejection)| RefusedJson {
                    agent: agent.clone(),
                    rejection: rejection.clone(),
                })
                .collect(),
            messages_not_listed: r.not_listed,
            listed_at_most: REFUSED_LISTED,
        }
    }

    /// A message of `agent`, which has a slot, was rejected.
    pub(crate) fn rejected(&self, agent: &str, reason: Reason, detail: &dyn Display) {
        let mut m = self.rejections.lock().unwrap_or_else(|p| p.into_inner());
        match m.get_mut(agent) {
            Some(r) => r.again(reason, detail),
            None => {
                m.insert(agent.to_string(), Rejection::new(reason, detail));
            }
        }
    }

    /// A message of `agent` got it no slot (no monitor matches, unusable, or the limit).
    pub(crate) fn refused(&self, agent: &str, reason: Reason, detail: &dyn Display) {
        let mut r = self.refused.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(known) = r.listed.get_mut(agent) {
            return known.again(reason, detail);
        }
        if r.listed.len() >= REFUSED_LISTED {
            let oldest = r
                .listed
                .iter()
                .min_by_key(|(_, v)| v.last_unix_ms)
                .map(|(k, v)| (k.clone(), v.rejected));
            if let Some((name, count)) = oldest {
                r.listed.remove(&name);
                r.not_listed += count;
            }
        }
        r.listed
            .insert(agent.to_string(), Rejection::new(reason, detail));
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
        // It has a slot now: no longer unmonitored.
        let mut r = self.refused.lock().unwrap_or_else(|p| p.into_inner());
        r.listed.remove(agent);
    }

    pub(super) fn remove(&self, agent: &str) {
        let mut map = self.map.write().unwrap_or_else(|p| p.into_inner());
        map.remove(agent);
        let mut r = self.rejections.lock().unwrap_or_else(|p| p.into_inner());
        r.remove(agent);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unmonitored_list_is_bounded_and_keeps_the_most_recently_heard() {
        let v = AgentsView::default();
        for i in 0..REFUSED_LISTED + 5 {
            v.refused(&format!("a{i:03}"), Reason::NoMonitor, &"no monitor");
            // Distinct times, so "least recently heard" is well defined.
            v.refused
                .lock()
                .unwrap()
                .listed
                .get_mut(&format!("a{i:03}"))
                .unwrap()
                .last_unix_ms = i as u64;
        }
        let u = v.unmonitored_json();
        assert_eq!(u.agents.len(), REFUSED_LISTED);
        assert_eq!(
            u.messages_not_listed, 5,
            "the five dropped agents' messages"
        );
        assert_eq!(u.agents[0].agent, "a005", "the oldest five went");
        // An agent that gets a slot leaves the list.
        v.set("a050", Vec::new());
        assert!(
            v.unmonitored_json()
                .agents
                .iter()
                .all(|a| a.agent != "a050")
        );
    }

    #[test]
    fn a_repeated_rejection_counts_and_a_new_reason_replaces_the_detail() {
        let v = AgentsView::default();
        v.set("w", Vec::new());
        for _ in 0..3 {
            v.rejected(
                "w",
                Reason::WrongDimension,
                &"obs has 3 values, the model takes 2",
            );
        }
        let last = |v: &AgentsView| v.json()[0].last_rejection.clone().unwrap();
        let r = last(&v);
        assert_eq!((r.reason, r.rejected), ("wrong_dimension", 3));
        assert_eq!(r.detail, "obs has 3 values, the model takes 2");
        v.rejected("w", Reason::NonFinite, &"obs[0] is NaN");
        let r = last(&v);
        assert_eq!(
            (r.reason, r.rejected, r.detail.as_str()),
            ("non_finite", 4, "obs[0] is NaN")
        );
        // Gone with the agent.
        v.remove("w");
        v.set("w", Vec::new());
        assert_eq!(v.json()[0].last_rejection, None);
    }
}
