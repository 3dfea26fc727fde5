//! The incident record (published on `<prefix>/<agent>/incident`, written to the alarm log
//! beside the alarms, served by `GET /incidents`) and what the daemon carries of an open one
//! between owners. Below every stage that handles it; the engine's per-slot tracking and the
//! ledger that serves them live in `crate::outlet::incidents`.

use serde::{Deserialize, Serialize};

use super::now;
use envdrift_core::monitor::{Attribution, OpenIncident};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IncidentState {
    Firing,
    Resolved,
}

impl IncidentState {
    pub fn as_str(self) -> &'static str {
        match self {
            IncidentState::Firing => "firing",
            IncidentState::Resolved => "resolved",
        }
    }
}

/// How an incident ended: the `how` field and metric label.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum How {
    /// The score behaved like the reference for a span.
    Score,
    /// `POST /incidents/<id>/resolve`.
    Api,
    /// Its agent was evicted after `limits.agent_idle_timeout` (or did not come back within
    /// it after a restart), or its monitor was removed.
    Gone,
}

impl How {
    pub const ALL: [How; 3] = [How::Score, How::Api, How::Gone];

    pub fn as_str(self) -> &'static str {
        match self {
            How::Score => "score",
            How::Api => "api",
            How::Gone => "gone",
        }
    }
}

/// One incident, as published on `<prefix>/<agent>/incident` when it opens and when it
/// resolves, logged at both, and served by `GET /incidents` as it stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Incident {
    /// Position in the alarm log of the record that last changed it (alarms and incident
    /// records share the numbering); the SSE event id.
    pub seq: u64,
    /// The incident's number, unique in this alarm log.
    pub id: u64,
    pub state: IncidentState,
    pub agent: String,
    pub monitor: String,
    pub kind: String,
    pub detector: String,
    pub model_id: String,
    /// The first alarm's step, `t`, normalised score and time.
    pub first_step: u64,
    pub first_t: Option<u64>,
    pub first_score: f64,
    pub opened: String,
    pub opened_unix_ms: u64,
    /// Alarms (raw detections) counted into it, the first included.
    pub count: u64,
    pub last_step: u64,
    pub last_score: f64,
    /// The alarm score farthest from the reference mean.
    pub peak_score: f64,
    pub resolved: Option<String>,
    pub resolved_unix_ms: Option<u64>,
    pub how: Option<How>,
    /// Steps scored from the first alarm to the resolution, both included (after a restart,
    /// the steps between the last alarm before it and the stop are not known and not counted).
    pub duration_steps: Option<u64>,
    pub duration_ms: Option<u64>,
    /// Which dimension drifted, as its first alarm said (`Alarm::attribution`): the drift as
    /// it began, which later alarms do not overwrite. Null for AveStepRew; absent in logs of
    /// older versions.
    #[serde(default)]
    pub attribution: Option<Attribution>,
    /// The attribution of its latest alarm so far (its first one's until a second comes):
    /// whether the drift moved to other dimensions as it went on.
    #[serde(default)]
    pub last_attribution: Option<Attribution>,
}

/// What the daemon knows of an open incident beyond the tracker's counts.
#[derive(Debug, Clone, PartialEq)]
pub struct Meta {
    pub id: u64,
    pub agent: String,
    pub monitor: String,
    pub kind: String,
    pub detector: String,
    pub model_id: String,
    pub first_t: Option<u64>,
    pub opened: String,
    pub opened_unix_ms: u64,
    /// The first alarm's attribution and the latest alarm's.
    pub attribution: Option<Attribution>,
    pub last_attribution: Option<Attribution>,
}

impl Meta {
    /// The record of the incident as `o` counts it, firing, or resolved now by `how`.
    pub fn record(&self, o: &OpenIncident, end: Option<How>) -> Incident {
        let (resolved, resolved_unix_ms, duration_steps, duration_ms) = match end {
            Some(_) => {
                let (time, ms) = now();
                (
                    Some(time),
                    Some(ms),
                    Some(o.steps),
                    Some(ms.saturating_sub(self.opened_unix_ms)),
                )
            }
            None => (None, None, None, None),
        };
        Incident {
            seq: 0,
            id: self.id,
            state: if end.is_some() {
                IncidentState::Resolved
            } else {
                IncidentState::Firing
            },
            agent: self.agent.clone(),
            monitor: self.monitor.clone(),
            kind: self.kind.clone(),
            detector: self.detector.clone(),
            model_id: self.model_id.clone(),
            first_step: o.first_step,
            first_t: self.first_t,
            first_score: o.first_score,
            opened: self.opened.clone(),
            opened_unix_ms: self.opened_unix_ms,
            count: o.count,
            last_step: o.last_step,
            last_score: o.last_score,
            peak_score: o.peak_score,
            resolved,
            resolved_unix_ms,
            how: end,
            duration_steps,
            duration_ms,
            attribution: self.attribution.clone(),
            last_attribution: self.last_attribution.clone(),
        }
    }
}

/// An open incident between owners: from the log at start, or from an evicted or rebuilt slot.
#[derive(Debug, Clone, PartialEq)]
pub struct Carried {
    pub open: OpenIncident,
    pub meta: Meta,
}

impl Carried {
    /// An open incident as the log left it. Its duration so far is counted to its last alarm.
    pub fn from_record(i: &Incident) -> Self {
        Self {
            open: OpenIncident {
                first_step: i.first_step,
                first_score: i.first_score,
                count: i.count,
                last_step: i.last_step,
                last_score: i.last_score,
                peak_score: i.peak_score,
                steps: i.last_step.saturating_sub(i.first_step) + 1,
            },
            meta: Meta {
                id: i.id,
                agent: i.agent.clone(),
                monitor: i.monitor.clone(),
                kind: i.kind.clone(),
                detector: i.detector.clone(),
                model_id: i.model_id.clone(),
                first_t: i.first_t,
                opened: i.opened.clone(),
                opened_unix_ms: i.opened_unix_ms,
                attribution: i.attribution.clone(),
                last_attribution: i.last_attribution.clone(),
            },
        }
    }

    pub fn resolve(&self, how: How) -> Incident {
        self.meta.record(&self.open, Some(how))
    }
}
