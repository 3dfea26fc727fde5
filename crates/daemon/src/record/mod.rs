//! The data every stage of the daemon shares, below all of them: the alarm and the incident
//! (one type each from the engine to the wire), the record an outlet writes, and the wall
//! clock they are stamped with. Nothing here imports another file of the daemon.

pub mod alarm;
pub mod incident;
pub mod outbox;
pub mod restore;

use std::time::{SystemTime, UNIX_EPOCH};

pub use alarm::Alarm;
pub use incident::{Carried, How, Incident, IncidentState, Meta};
pub use restore::RestoreOutcome;

/// What the alarm writer logs, then publishes: an alarm, or an incident opening or resolving.
// An incident holds two attributions, so it is the larger variant; records are made a few per
// alarm, never per step, so boxing it would buy nothing but an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    Alarm(Alarm),
    Incident(Incident),
}

/// The time fields of an alarm raised (or an incident resolved) now.
pub(crate) fn now() -> (String, u64) {
    let now = SystemTime::now();
    let ms = now
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0);
    (humantime::format_rfc3339_millis(now).to_string(), ms)
}
