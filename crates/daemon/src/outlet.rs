//! Where a record goes once the alarm log has it on disk: Zenoh (`<prefix>/<agent>/alarm` for
//! an alarm, `<prefix>/<agent>/incident` for an incident), the in-memory stores behind
//! `GET /alarms` and `GET /incidents`, the SSE stream and the incident metrics. Runs on the
//! alarm writer's thread, in log order.

use std::sync::Arc;

use tokio::sync::broadcast;

use super::alarms::{Alarm, AlarmStore, Record};
use super::bus;
use super::incidents::{Incident, IncidentState, IncidentStore};
use super::metrics::Metrics;

/// One event of the SSE stream: `event: alarm` or `event: incident`, `id: <seq>`.
// The incident variant is the larger (two attributions); events are a few per alarm, held in
// an `Arc` by the broadcast channel, so boxing would buy nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Live {
    Alarm(Alarm),
    Incident(Incident),
}

impl Live {
    pub fn seq(&self) -> u64 {
        match self {
            Live::Alarm(a) => a.seq,
            Live::Incident(i) => i.seq,
        }
    }

    pub fn agent(&self) -> &str {
        match self {
            Live::Alarm(a) => &a.agent,
            Live::Incident(i) => &i.agent,
        }
    }
}

pub struct Outlets {
    pub session: zenoh::Session,
    pub prefix: String,
    pub alarms: Arc<AlarmStore>,
    pub incidents: Arc<IncidentStore>,
    pub live: broadcast::Sender<Arc<Live>>,
    pub metrics: Metrics,
}

impl Outlets {
    pub fn deliver(&self, r: &Record) {
        match r {
            Record::Alarm(a) => {
                bus::publish_alarm(&self.session, &self.prefix, a);
                self.alarms.push(a.clone());
                self.incidents.alarm(a);
                let _ = self.live.send(Arc::new(Live::Alarm(a.clone())));
            }
            Record::Incident(i) => {
                bus::publish_incident(&self.session, &self.prefix, i);
                self.incidents.record(i);
                self.metrics.incident(i);
                match i.state {
                    IncidentState::Firing => {
                        tracing::warn!(incident = i.id, agent = %i.agent, monitor = %i.monitor, step = i.first_step, score = i.first_score, "incident firing");
                    }
                    IncidentState::Resolved => {
                        tracing::info!(incident = i.id, agent = %i.agent, monitor = %i.monitor, how = i.how.map_or("", |h| h.as_str()), alarms = i.count, steps = i.duration_steps, "incident resolved");
                    }
                }
                let _ = self.live.send(Arc::new(Live::Incident(i.clone())));
            }
        }
    }
}
