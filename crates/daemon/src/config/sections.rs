//! The configuration's sections other than the monitors (`[zenoh]`, `[bus]`, `[fleet]`,
//! `[http]`, `[alarms]`, `[checkpoint]`, `[limits]`): each a struct with its defaults, read by
//! serde with unknown keys refused; the checks across keys are `Config::validate`'s.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use serde::Deserialize;

use envdrift_core::calibrate::Budget;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

impl ZenohMode {
    pub fn as_str(&self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    pub mode: ZenohMode,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub config_file: Option<PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            config_file: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusConfig {
    pub prefix: String,
    /// The agents this daemon receives, as agent patterns (a static shard). Unset: the union
    /// of the monitors' `agents` patterns. Either way they become the Zenoh subscriptions
    /// (`shard::subscriptions`), so traffic for other agents never reaches this daemon.
    pub agents: Option<Vec<String>>,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            prefix: "envdrift".into(),
            agents: None,
        }
    }
}

/// `[fleet]`: daemons with the same `name` (and prefix) divide their agents among the live
/// members (`fleet.rs`). Off when `name` is unset.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetConfig {
    pub name: Option<String>,
    /// This daemon's member name, unique in the fleet; default its Zenoh session id.
    pub member: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpConfig {
    pub listen: SocketAddr,
    pub token: Option<String>,
    pub token_file: Option<PathBuf>,
    /// How long a connection may take to send a complete request head, counted from its
    /// accept and, on a kept-alive connection, from the end of the previous response: hyper
    /// has one timer for both, so this is also the idle timeout.
    #[serde(deserialize_with = "duration")]
    pub header_read_timeout: Duration,
    /// Connections served at once (live streams included); beyond it new ones are closed.
    pub max_connections: usize,
    /// Serve HTTP on an address other than loopback without a token. Off by default: such a
    /// bind lets anyone on the network read every alarm and agent, and it is refused at start
    /// unless this says it is meant.
    pub allow_public: bool,
    /// A second listener for `/livez` and `/readyz` only, with connection slots of its own
    /// (`http_server::PROBE_CONNECTIONS`), so a liveness probe is answered however many
    /// clients hold the main listener's `max_connections`.
    pub probe_listen: Option<SocketAddr>,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 9464)),
            token: None,
            token_file: None,
            header_read_timeout: Duration::from_secs(10),
            max_connections: 256,
            allow_public: false,
            probe_listen: None,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlarmsConfig {
    pub log: PathBuf,
    pub memory: usize,
    /// A daily false-alarm budget shared by every monitor that states none of its own
    /// (neither `false_alarm_every` nor `false_alarms_per_day`): the daemon derives one ARL0
    /// for them all from their agents' measured step rates (`budget.rs`).
    pub false_alarms_per_day: Option<f64>,
    /// Over how long the agents' step rates are measured for a daily budget; the first
    /// derivation waits this long, and the rate is re-read every tenth of it.
    #[serde(deserialize_with = "duration")]
    pub step_rate_window: Duration,
    /// The longest ARL0 a daily budget calibrates to. Calibration costs grow with the budget
    /// (a search plays about 40 budgets of resampled steps per evaluation), and a budget far
    /// beyond the reference cannot be verified from it; a derived ARL0 above this is capped,
    /// and `/agents` says so with the alarms per day to expect instead.
    pub max_false_alarm_every: Budget,
}

impl Default for AlarmsConfig {
    fn default() -> Self {
        Self {
            log: PathBuf::from("alarms.jsonl"),
            memory: 100_000,
            false_alarms_per_day: None,
            step_rate_window: Duration::from_secs(600),
            max_false_alarm_every: DEFAULT_MAX_DAILY_EVERY,
        }
    }
}

/// The detectors' state, saved so a restart carries on where it stopped (docs/operations.md,
/// "Checkpoints"). On by default: an operator restarting for an upgrade expects detection to
/// go on, not to be blind until every window refills; the file lives beside the alarm log,
/// in the state directory the service can already write.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    pub enabled: bool,
    /// `None`: [`DEFAULT_CHECKPOINT_FILE`] in the alarm log's directory.
    pub path: Option<PathBuf>,
    /// Between periodic checkpoints: at most this much of every detector's history is lost
    /// on a crash (none on a graceful stop, which writes a final one).
    #[serde(deserialize_with = "duration")]
    pub interval: Duration,
}

/// `alarms.max_false_alarm_every` when unset: one million steps, about 5.6 hours at 50 Hz,
/// ten times the default budget (docs/detectors.md, "A fleet budget", measures what
/// calibrating to it costs).
pub const DEFAULT_MAX_DAILY_EVERY: Budget = Budget::const_steps(1e6);

/// The checkpoint's file name when `checkpoint.path` is not set.
pub const DEFAULT_CHECKPOINT_FILE: &str = "envdrift.checkpoint";

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            path: None,
            interval: Duration::from_secs(60),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    pub max_agents: usize,
    pub ingest_queue: usize,
    /// Payload bytes waiting between Zenoh and the processing thread: the queue's memory bound
    /// (`ingest_queue` alone bounds messages, whatever their size).
    pub ingest_queue_bytes: usize,
    /// The largest message payload accepted; larger ones are refused before they are queued.
    pub max_message_bytes: usize,
    /// The longest observation or action vector of an agent whose monitors have no model
    /// dimensions to check against (AveStepRew); GP monitors check the model's own sizes.
    pub max_dimension: usize,
    /// An agent that sends nothing for this long loses its slot and its metric series.
    #[serde(deserialize_with = "duration")]
    pub agent_idle_timeout: Duration,
    pub sse_buffer: usize,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            max_agents: 1000,
            ingest_queue: 65536,
            ingest_queue_bytes: 64 << 20,
            max_message_bytes: 1 << 20,
            max_dimension: 4096,
            agent_idle_timeout: Duration::from_secs(3600),
            sse_buffer: 1024,
        }
    }
}

/// A duration written as humantime text (`"90s"`, `"15m"`, `"1h 30m"`).
pub(super) fn duration<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Duration, D::Error> {
    let text = String::deserialize(d)?;
    humantime::parse_duration(&text)
        .map_err(|e| serde::de::Error::custom(format!("`{text}` is not a duration ({e})")))
}
