//! The alarm record: what the engine raises when a detector fires, the alarm log writes, Zenoh
//! publishes on `<prefix>/<agent>/alarm` and `GET /alarms` serves. One type from the pipeline
//! to the wire, below every stage that handles it.

use serde::{Deserialize, Serialize};

use envdrift_core::monitor::Attribution;

/// One alarm, as published on `<prefix>/<agent>/alarm`, logged and served over HTTP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alarm {
    /// Position in the alarm log, assigned when the alarm is written.
    pub seq: u64,
    pub agent: String,
    pub monitor: String,
    pub kind: String,
    pub detector: String,
    pub model_id: String,
    pub step: u64,
    pub t: Option<u64>,
    pub score: f64,
    pub raw_score: f64,
    pub time: String,
    pub time_unix_ms: u64,
    /// The incident it opened or was counted into (absent in logs of older versions).
    #[serde(default)]
    pub incident: Option<u64>,
    /// Which dimension drifted (`monitor::attribution`): the GP monitor's outputs' shares of
    /// the recent score and the inputs the prediction is most sensitive to at this step.
    /// Null for AveStepRew, which has no dimensions; absent in logs of older versions.
    #[serde(default)]
    pub attribution: Option<Attribution>,
}
