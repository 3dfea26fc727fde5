//! Zenoh: the session (multicast scouting always off, explicit endpoints), the subscribers
//! that hand samples to the processing thread's bounded queue without ever blocking Zenoh's
//! own threads, and alarm publication.

use std::sync::mpsc::{SyncSender, TrySendError};

use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Subscriber;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use super::alarms::Alarm;
use super::config::ZenohConfig;
use super::metrics::Metrics;
use crate::wire::{self, Topic};

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh.config_file {path}: {message}")]
    ConfigFile { path: String, message: String },
    #[error("zenoh configuration `{key}`: {message}")]
    Config { key: &'static str, message: String },
    #[error("cannot open the Zenoh session: {0}")]
    Open(String),
    #[error("cannot subscribe to `{key}`: {message}")]
    Subscribe { key: String, message: String },
}

/// What travels from the Zenoh callbacks to the processing thread.
pub enum Inbound {
    Sample(Sample),
    /// Everything before this has been processed: stop.
    Stop,
}

/// The Zenoh configuration the daemon runs with. Multicast scouting is forced off whatever a
/// passed-through file says, and our mode and endpoints override the file's.
pub fn zenoh_config(cfg: &ZenohConfig) -> Result<zenoh::Config, BusError> {
    let mut c = match &cfg.config_file {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| BusError::ConfigFile {
            path: path.display().to_string(),
            message: e.to_string(),
        })?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, key: &'static str, value: String| {
        c.insert_json5(key, &value).map_err(|e| BusError::Config {
            key,
            message: e.to_string(),
        })
    };
    // Serialising strings cannot fail.
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_default();
    set(&mut c, "mode", format!("\"{}\"", cfg.mode.as_str()))?;
    set(&mut c, "listen/endpoints", list(&cfg.listen))?;
    set(&mut c, "connect/endpoints", list(&cfg.connect))?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    Ok(c)
}

pub async fn open(cfg: &ZenohConfig) -> Result<zenoh::Session, BusError> {
    let c = zenoh_config(cfg)?;
    zenoh::open(c)
        .await
        .map_err(|e| BusError::Open(e.to_string()))
}

/// Subscribes to `<prefix>/*/state`, `action` and `step`. The callbacks only try to enqueue:
/// a full queue drops the sample and counts it (`envdrift_dropped_messages_total{queue="ingest"}`).
pub async fn subscribe(
    session: &zenoh::Session,
    prefix: &str,
    queue: SyncSender<Inbound>,
    metrics: &Metrics,
) -> Result<Vec<Subscriber<()>>, BusError> {
    let mut subs = Vec::new();
    let dropped = metrics.dropped.get_or_create_owned(&super::metrics::Queue {
        queue: "ingest".into(),
    });
    for topic in [Topic::State, Topic::Action, Topic::Step] {
        let key = wire::key(prefix, "*", topic);
        let q = queue.clone();
        let dropped = dropped.clone();
        let sub = session
            .declare_subscriber(&key)
            .callback(move |sample| match q.try_send(Inbound::Sample(sample)) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    dropped.inc();
                }
                Err(TrySendError::Disconnected(_)) => {}
            })
            .await
            .map_err(|e| BusError::Subscribe {
                key: key.clone(),
                message: e.to_string(),
            })?;
        subs.push(sub);
    }
    Ok(subs)
}

/// Whether a sample carries the binary step batch.
pub fn is_binary(sample: &Sample, binary: &Encoding) -> bool {
    sample.encoding() == binary
}

pub fn binary_encoding() -> Encoding {
    Encoding::from(wire::BINARY_STEPS_ENCODING)
}

/// Publishes an alarm on `<prefix>/<agent>/alarm`, blocking under congestion rather than
/// dropping it. Runs on the alarm writer's thread.
pub fn publish_alarm(session: &zenoh::Session, prefix: &str, alarm: &Alarm) {
    let key = wire::key(prefix, &alarm.agent, Topic::Alarm);
    let payload = match serde_json::to_vec(alarm) {
        Ok(p) => p,
        Err(e) => return tracing::error!(error = %e, "cannot encode an alarm"),
    };
    if let Err(e) = session
        .put(&key, payload)
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .wait()
    {
        tracing::error!(key = %key, error = %e, "cannot publish an alarm");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn multicast_scouting_is_forced_off_and_endpoints_are_ours() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(
            &file,
            r#"{ scouting: { multicast: { enabled: true } }, listen: { endpoints: ["tcp/[::]:0"] } }"#,
        )
        .unwrap();
        let cfg = ZenohConfig {
            config_file: Some(file),
            ..ZenohConfig::default()
        };
        let c = zenoh_config(&cfg).unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        let listen = c.get_json("listen/endpoints").unwrap();
        assert!(listen.contains("tcp/127.0.0.1:7447"), "{listen}");
        assert!(!listen.contains("[::]"), "{listen}");
        let bad = ZenohConfig {
            config_file: Some(dir.path().join("missing.json5")),
            ..ZenohConfig::default()
        };
        assert!(matches!(
            zenoh_config(&bad),
            Err(BusError::ConfigFile { .. })
        ));
    }
}
