//! Zenoh: the session (multicast scouting always off, explicit endpoints), the subscribers
//! that hand samples to the processing thread's bounded queue without ever blocking Zenoh's
//! own threads, and the router configuration. Alarms and incidents are published by the
//! outlets (`crate::outlet`) on the same session.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use zenoh::bytes::Encoding;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::config::ZenohConfig;
use crate::ingest::fleet::Fleet;
use crate::ingest::queue::{IngestTx, Shed};
use crate::metrics::Metrics;
use crate::ratelog::RateLog;
use envdrift_core::wire::{self, Reason, Topic};

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh.config_file {path}: {message}")]
    ConfigFile { path: String, message: String },
    #[error("zenoh configuration `{key}`: {message}")]
    Config { key: &'static str, message: String },
    #[error("cannot open the Zenoh session: {0}")]
    Open(String),
    /// A `zenoh.listen` endpoint could not be listened on (most often: the port is taken).
    #[error(
        "zenoh.listen {endpoints:?}: {message}; free the port or choose another (`envdrift serve --check` tests every port before a start)"
    )]
    Listen {
        endpoints: Vec<String>,
        message: String,
    },
    #[error("cannot subscribe to `{key}`: {message}")]
    Subscribe { key: String, message: String },
}

/// What the ingest queue carries.
pub type Inbound = crate::ingest::queue::Inbound<Sample>;

/// How much larger than `limits.max_message_bytes` a message Zenoh still reassembles, so that
/// one somewhat too large is counted (`too_large`) rather than lost inside the transport.
/// Beyond it Zenoh's defragmentation drops the message itself, which bounds what one message
/// can make any part of the process allocate.
pub const REASSEMBLY_FACTOR: usize = 16;

/// The Zenoh configuration the daemon runs with. Multicast scouting is forced off whatever a
/// passed-through file says, and our mode and endpoints override the file's; messages are
/// reassembled up to [`REASSEMBLY_FACTOR`] times `max_message_bytes` (Zenoh's default is 1 GiB).
pub fn zenoh_config(
    cfg: &ZenohConfig,
    max_message_bytes: usize,
) -> Result<zenoh::Config, BusError> {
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
    set(
        &mut c,
        "transport/link/rx/max_message_size",
        max_message_bytes
            .saturating_mul(REASSEMBLY_FACTOR)
            .to_string(),
    )?;
    Ok(c)
}

/// A Zenoh router's configuration for a fleet (`envdrift router`, and the tests' topology):
/// router mode on explicit TCP endpoints, multicast scouting off, connecting nowhere.
pub fn router_config(listen: &[String]) -> Result<zenoh::Config, BusError> {
    if listen.is_empty() {
        return Err(BusError::Config {
            key: "listen",
            message: "a router needs at least one endpoint to listen on".into(),
        });
    }
    for ep in listen {
        crate::config::check_endpoint(ep).map_err(|message| BusError::Config {
            key: "listen",
            message,
        })?;
    }
    zenoh_config(
        &ZenohConfig {
            mode: crate::config::ZenohMode::Router,
            listen: listen.to_vec(),
            connect: Vec::new(),
            config_file: None,
        },
        crate::config::LimitsConfig::default().max_message_bytes,
    )
}

pub async fn open(cfg: &ZenohConfig, max_message_bytes: usize) -> Result<zenoh::Session, BusError> {
    let c = zenoh_config(cfg, max_message_bytes)?;
    zenoh::open(c).await.map_err(|e| {
        let message = without_source_locations(&e.to_string());
        if message.contains("listener") || message.contains("in use") {
            BusError::Listen {
                endpoints: cfg.listen.clone(),
                message,
            }
        } else {
            BusError::Open(message)
        }
    })
}

/// Zenoh's error text without the `at /path/to/zenoh-*/src/file.rs:123.` locations it
/// appends: paths of the machine envdrift was built on, which mean nothing to an operator.
fn without_source_locations(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(i) = rest.find(" at /") {
        let tail = &rest[i + 4..];
        let end = tail.find(".rs:").map(|j| {
            let after = &tail[j + 4..];
            let digits = after.bytes().take_while(u8::is_ascii_digit).count();
            j + 4 + digits + usize::from(after[digits..].starts_with('.'))
        });
        match end {
            Some(e) if !tail[..e].contains(' ') => {
                out.push_str(&rest[..i]);
                rest = &tail[e..];
            }
            _ => {
                out.push_str(&rest[..i + 4]);
                rest = tail;
            }
        }
    }
    out.push_str(rest);
    out.trim_end().to_string()
}

/// What the subscriber callbacks need besides the queue.
pub struct Intake {
    pub prefix: String,
    /// The key expressions to subscribe to (`shard::subscriptions`).
    pub keys: Vec<String>,
    pub max_message_bytes: usize,
    pub fleet: Option<Arc<Fleet>>,
}

/// Subscribes to `intake.keys`: the agents this daemon watches, all of `<prefix>/**` when a
/// pattern is `*`, so a message on a key that is not ours is counted (`unknown_key`) rather
/// than unseen. Alarms and incidents (ours, or another daemon's) are skipped here, and in a fleet so is what
/// another member owns (`envdrift_fleet_skipped_messages_total`). The callback never blocks:
/// a payload over `max_message_bytes` is refused and counted (`too_large`), and one that does
/// not fit the ingest queue is shed and counted
/// (`envdrift_dropped_messages_total{queue="ingest"}`).
pub async fn subscribe(
    session: &zenoh::Session,
    intake: Intake,
    queue: IngestTx<Sample>,
    metrics: &Metrics,
) -> Result<Vec<Subscriber<()>>, BusError> {
    let mut subs = Vec::new();
    for key in &intake.keys {
        subs.push(subscribe_one(session, key, &intake, queue.clone(), metrics).await?);
    }
    Ok(subs)
}

async fn subscribe_one(
    session: &zenoh::Session,
    key: &str,
    intake: &Intake,
    queue: IngestTx<Sample>,
    metrics: &Metrics,
) -> Result<Subscriber<()>, BusError> {
    let max_message_bytes = intake.max_message_bytes;
    let prefix = intake.prefix.clone();
    let fleet = intake.fleet.clone();
    let skipped = metrics.fleet_skipped.clone();
    let dropped = metrics.dropped.get_or_create_owned(&crate::metrics::Queue {
        queue: "ingest".into(),
    });
    let too_large = metrics
        .rejected
        .get_or_create_owned(&crate::metrics::Reason {
            reason: Reason::TooLarge.as_str().into(),
        });
    let log = Arc::new(Mutex::new(RateLog::new(Duration::from_secs(1))));
    let alarm_suffix = format!("/{}", Topic::Alarm.as_str());
    let incident_suffix = format!("/{}", Topic::Incident.as_str());
    session
        .declare_subscriber(key)
        .callback(move |sample| {
            let k = sample.key_expr().as_str();
            if k.ends_with(&alarm_suffix) || k.ends_with(&incident_suffix) {
                return;
            }
            if let Some(f) = &fleet {
                // The owner of a malformed key is the owner of the key itself, so one member
                // counts it, as one member counts each agent's steps.
                let who = wire::parse_key(k, &prefix).map_or(k, |(agent, _)| agent);
                if !f.owns(who) {
                    skipped.inc();
                    return;
                }
            }
            let len = sample.payload().len();
            if len > max_message_bytes {
                too_large.inc();
                if let Ok(mut log) = log.lock() {
                    log.warn(
                        Reason::TooLarge,
                        sample.key_expr().as_str(),
                        &format_args!(
                            "{len} bytes, more than limits.max_message_bytes = {max_message_bytes}"
                        ),
                    );
                }
                return;
            }
            match queue.offer(sample, len) {
                Ok(()) | Err(Shed::Closed) => {}
                Err(Shed::Full | Shed::Bytes) => {
                    dropped.inc();
                }
            }
        })
        .await
        .map_err(|e| BusError::Subscribe {
            key: key.to_string(),
            message: e.to_string(),
        })
}

/// Whether a sample carries the binary step batch.
pub fn is_binary(sample: &Sample, binary: &Encoding) -> bool {
    sample.encoding() == binary
}

pub fn binary_encoding() -> Encoding {
    Encoding::from(wire::BINARY_STEPS_ENCODING)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn build_paths_are_cut_from_zenoh_errors() {
        let raw = "Can not create a new TCP listener bound to 127.0.0.1:7447: Address already in use (os error 98) at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/zenoh-link-tcp-1.10.2/src/unicast.rs:395.";
        assert_eq!(
            without_source_locations(raw),
            "Can not create a new TCP listener bound to 127.0.0.1:7447: Address already in use (os error 98)"
        );
        let two = "a at /x/y.rs:1. b at /z.rs:22 c";
        assert_eq!(without_source_locations(two), "a b c");
        assert_eq!(without_source_locations("meet at /noon"), "meet at /noon");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_taken_listen_port_names_the_key_and_no_build_path() {
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        let cfg = ZenohConfig {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohConfig::default()
        };
        let e = match open(&cfg, 1 << 20).await {
            Ok(_) => panic!("opened a session on a taken port"),
            Err(e) => e.to_string(),
        };
        assert!(e.starts_with("zenoh.listen"), "{e}");
        assert!(e.contains(&port.to_string()), "{e}");
        assert!(!e.contains(".rs:") && !e.contains("/.cargo/"), "{e}");
        drop(taken);
    }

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
        let c = zenoh_config(&cfg, 1 << 20).unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        let listen = c.get_json("listen/endpoints").unwrap();
        assert!(listen.contains("tcp/127.0.0.1:7447"), "{listen}");
        assert!(!listen.contains("[::]"), "{listen}");
        assert_eq!(
            c.get_json("transport/link/rx/max_message_size").unwrap(),
            (16u64 << 20).to_string()
        );
        let bad = ZenohConfig {
            config_file: Some(dir.path().join("missing.json5")),
            ..ZenohConfig::default()
        };
        assert!(matches!(
            zenoh_config(&bad, 1 << 20),
            Err(BusError::ConfigFile { .. })
        ));
    }
}
