//! Where a record goes once the alarm log has it on disk: Zenoh (`<prefix>/<agent>/alarm` for
//! an alarm, `<prefix>/<agent>/incident` for an incident), the in-memory stores behind
//! `GET /alarms` and `GET /incidents`, the SSE stream and the incident metrics. Runs on the
//! alarm writer's thread, in log order.

pub mod alarms;
pub mod incidents;
pub mod log_marks;
pub mod writer;

use std::sync::Arc;

use tokio::sync::broadcast;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

use crate::metrics::Metrics;
use crate::outlet::alarms::AlarmStore;
use crate::outlet::incidents::IncidentStore;
use crate::record::{Alarm, Incident, IncidentState, Record};
use envdrift_core::wire::{self, Topic};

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
                publish_alarm(&self.session, &self.prefix, a);
                self.alarms.push(a.clone());
                self.incidents.alarm(a);
                let _ = self.live.send(Arc::new(Live::Alarm(a.clone())));
            }
            Record::Incident(i) => {
                publish_incident(&self.session, &self.prefix, i);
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

/// Publishes an alarm on `<prefix>/<agent>/alarm`, blocking under congestion rather than
/// dropping it. Runs on the alarm writer's thread.
pub fn publish_alarm(session: &zenoh::Session, prefix: &str, alarm: &Alarm) {
    put_json(
        session,
        wire::key(prefix, &alarm.agent, Topic::Alarm),
        alarm,
    );
}

/// Publishes an incident (firing or resolved) on `<prefix>/<agent>/incident`, as alarms are.
pub fn publish_incident(session: &zenoh::Session, prefix: &str, incident: &Incident) {
    put_json(
        session,
        wire::key(prefix, &incident.agent, Topic::Incident),
        incident,
    );
}

fn put_json(session: &zenoh::Session, key: String, value: &impl serde::Serialize) {
    let payload = match serde_json::to_vec(value) {
        Ok(p) => p,
        Err(e) => return tracing::error!(key = %key, error = %e, "cannot encode a record"),
    };
    if let Err(e) = session
        .put(&key, payload)
        .encoding(Encoding::APPLICATION_JSON)
        // Not express: a lone record leaves at once anyway (Zenoh batches only what queues up
        // while its sender is busy), and express would give each record of a burst its own
        // batch of the link's two, so publishing a burst would wait on Zenoh's sender for
        // every record.
        .congestion_control(CongestionControl::Block)
        .wait()
    {
        tracing::error!(key = %key, error = %e, "cannot publish a record");
    }
}
