//! The engine's side of incidents for one agent and monitor: the core's [`IncidentTracker`]
//! with the id, names and times the daemon stamps on it, turning each step's outcome into
//! the incident records the outlets write and serve.
//!
//! The lifecycle is the core's (`envdrift_core::monitor::incident`): an agent and monitor's first
//! alarm opens an incident (published `firing`), further alarms are counted into it, it
//! resolves when the score has behaved like the reference for a span, when an operator
//! resolves it (`POST /incidents/<id>/resolve`) or when its agent or monitor is gone (evicted
//! after `limits.agent_idle_timeout`, removed by a reload); then it is published `resolved`.

use crate::record::{Alarm, Carried, How, Incident, Meta};
use envdrift_core::monitor::{IncidentChange, IncidentPolicy, IncidentTracker, StepOutcome};

/// One agent and monitor's incident state in the engine.
#[derive(Debug, Clone)]
pub struct SlotIncidents {
    tracker: IncidentTracker,
    meta: Option<Meta>,
}

impl SlotIncidents {
    pub fn new(policy: IncidentPolicy) -> Self {
        Self {
            tracker: IncidentTracker::new(policy),
            meta: None,
        }
    }

    /// The open incident's id.
    pub fn id(&self) -> Option<u64> {
        self.meta.as_ref().map(|m| m.id)
    }

    /// Feeds one step. `alarm` is this step's alarm (when `o.alarm`): it is stamped with the
    /// incident it opens or is counted into. Returns the record to log and publish, if the
    /// step opened or resolved one; `next_id` numbers new incidents.
    pub fn step(
        &mut self,
        o: &StepOutcome,
        alarm: Option<&mut Alarm>,
        next_id: &mut u64,
    ) -> Option<Incident> {
        if !o.alarm && self.meta.is_none() {
            return None;
        }
        match self.tracker.observe(o)? {
            IncidentChange::Opened(open) => {
                let alarm = alarm?;
                let meta = Meta {
                    id: *next_id,
                    agent: alarm.agent.clone(),
                    monitor: alarm.monitor.clone(),
                    kind: alarm.kind.clone(),
                    detector: alarm.detector.clone(),
                    model_id: alarm.model_id.clone(),
                    first_t: alarm.t,
                    opened: alarm.time.clone(),
                    opened_unix_ms: alarm.time_unix_ms,
                    attribution: alarm.attribution.clone(),
                    last_attribution: alarm.attribution.clone(),
                };
                *next_id += 1;
                alarm.incident = Some(meta.id);
                let record = meta.record(&open, None);
                self.meta = Some(meta);
                Some(record)
            }
            IncidentChange::Counted(_) => {
                if let Some(alarm) = alarm {
                    alarm.incident = self.id();
                    if let Some(meta) = self.meta.as_mut()
                        && alarm.attribution.is_some()
                    {
                        meta.last_attribution = alarm.attribution.clone();
                    }
                }
                None
            }
            IncidentChange::Resolved(open) => {
                let meta = self.meta.take()?;
                Some(meta.record(&open, Some(How::Score)))
            }
        }
    }

    /// Ends the open incident (`how`: api or gone); the record to log and publish.
    pub fn resolve(&mut self, how: How) -> Option<Incident> {
        let open = self.tracker.resolve()?;
        let meta = self.meta.take()?;
        Some(meta.record(&open, Some(how)))
    }

    /// Hands the open incident over (to a monitor's new pipelines, or to wait for its agent).
    pub fn take(&mut self) -> Option<Carried> {
        let open = self.tracker.resolve()?;
        let meta = self.meta.take()?;
        Some(Carried { open, meta })
    }

    pub fn restore(&mut self, c: Carried) {
        self.tracker.restore(c.open);
        self.meta = Some(c.meta);
    }
}
