//! The checkpoint file: what every agent's detectors had learnt, so a restart (an upgrade, a
//! crash, a reboot) does not leave detection blind until every window refills.
//!
//! The byte layout, like the model file's (`docs/checkpoint-format.md`):
//!
//! ```text
//! offset  size  field
//! 0       8     magic  b"EDRFTCKP"
//! 8       4     format version, u32 little-endian (this build writes and reads 1)
//! 12      8     payload length in bytes, u64 little-endian
//! 20      32    SHA-256 of the payload
//! 52      ...   payload: the Checkpoint, bincode 2 (standard config) via serde
//! ```
//!
//! The checksum is verified before the payload is decoded, so a file torn by a crash or
//! damaged on disk is reported as such; [`decode`] never panics on any input. A file is
//! written whole to a temporary file in the same directory, synced, renamed over the old one
//! and the directory synced, so a crash at any moment leaves either the old checkpoint or the
//! new one, never a mix.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::pattern_matches;
use crate::metrics::{CheckpointWrite, Metrics};
pub use crate::record::RestoreOutcome;
use envdrift_core::detect::DetectorSpec;
use envdrift_core::monitor::{PipelineOptions, PipelineState};
use envdrift_core::wire::is_name;

pub const MAGIC: &[u8; 8] = b"EDRFTCKP";
pub const FORMAT_VERSION: u32 = 1;
const HEADER_LEN: usize = 8 + 4 + 8 + 32;

/// Every agent's pipelines as the processing thread saw them at one moment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// When it was taken, Unix milliseconds.
    pub taken_unix_ms: u64,
    /// The build that wrote it (`envdrift 0.1.0`), for the operator reading a report.
    pub written_by: String,
    pub agents: Vec<AgentCheckpoint>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentCheckpoint {
    pub name: String,
    pub slots: Vec<SlotCheckpoint>,
}

/// One agent x monitor: which monitor, on which model, with which detector and options, and
/// the pipeline's state. The monitor, model id, detector and options are what a restart
/// compares with the running configuration before it takes the state up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotCheckpoint {
    pub monitor: String,
    pub model_id: String,
    /// The detector as configured, as JSON: `DetectorSpec` is an internally tagged enum,
    /// which bincode cannot read back.
    pub detector: String,
    /// The options as configured (the pipeline's own, in `state`, carry the agent's seed).
    pub options: PipelineOptions,
    pub state: PipelineState,
}

impl SlotCheckpoint {
    /// The configured detector, or `None` when the text is not one this build reads.
    pub fn detector_spec(&self) -> Option<DetectorSpec> {
        serde_json::from_str(&self.detector).ok()
    }
}

/// The configured detector in the form a checkpoint keeps.
pub fn detector_text(spec: &DetectorSpec) -> String {
    // A spec is plain data (numbers, enums, options); serialising it to JSON cannot fail, and
    // an empty text would only make the restore call the detector changed.
    serde_json::to_string(spec).unwrap_or_default()
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("not an envdrift checkpoint (bad magic bytes)")]
    BadMagic,
    #[error(
        "checkpoint format version {found} is not supported (this build reads version {FORMAT_VERSION})"
    )]
    UnsupportedVersion { found: u32 },
    #[error("checkpoint is truncated: expected {expected} bytes, found {found}")]
    Truncated { expected: u64, found: u64 },
    #[error("checkpoint has {extra} unexpected trailing bytes")]
    TrailingBytes { extra: u64 },
    #[error("checkpoint is corrupted: checksum mismatch")]
    Checksum,
    #[error("checkpoint payload cannot be decoded: {0}")]
    Decode(String),
    #[error("checkpoint cannot be encoded: {0}")]
    Encode(String),
    #[error("checkpoint is invalid: {0}")]
    Invalid(String),
}

fn io_error(path: &Path) -> impl Fn(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The file's bytes: header, checksum, payload.
pub fn encode(checkpoint: &Checkpoint) -> Result<Vec<u8>, CheckpointError> {
    let body = bincode::serde::encode_to_vec(checkpoint, bincode::config::standard())
        .map_err(|e| CheckpointError::Encode(e.to_string()))?;
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&Sha256::digest(&body));
    out.extend_from_slice(&body);
    Ok(out)
}

/// Reads a checkpoint file's bytes. Any input gives a checkpoint or an error, never a panic
/// (the fuzz target's contract). The pipeline states inside are checked again, against the
/// running pipelines, when they are restored.
pub fn decode(bytes: &[u8]) -> Result<Checkpoint, CheckpointError> {
    let magic = bytes.get(..MAGIC.len()).ok_or(CheckpointError::BadMagic)?;
    if magic != MAGIC {
        return Err(CheckpointError::BadMagic);
    }
    let (Some(version), Some(len), Some(sum), Some(body)) = (
        bytes.get(8..12),
        bytes.get(12..20),
        bytes.get(20..HEADER_LEN),
        bytes.get(HEADER_LEN..),
    ) else {
        return Err(CheckpointError::Truncated {
            expected: HEADER_LEN as u64,
            found: bytes.len() as u64,
        });
    };
    let version = u32::from_le_bytes(version.try_into().unwrap_or_default());
    if version != FORMAT_VERSION {
        return Err(CheckpointError::UnsupportedVersion { found: version });
    }
    let len = u64::from_le_bytes(len.try_into().unwrap_or_default());
    let found = body.len() as u64;
    if found < len {
        return Err(CheckpointError::Truncated {
            expected: (HEADER_LEN as u64).saturating_add(len),
            found: bytes.len() as u64,
        });
    }
    if found > len {
        return Err(CheckpointError::TrailingBytes { extra: found - len });
    }
    if Sha256::digest(body).as_slice() != sum {
        return Err(CheckpointError::Checksum);
    }
    let (checkpoint, used) = decode_payload(body)?;
    if used != body.len() {
        return Err(CheckpointError::Decode(format!(
            "payload has {} bytes after the checkpoint",
            body.len() - used
        )));
    }
    validate(&checkpoint)?;
    Ok(checkpoint)
}

/// The payload with bincode's allocation limit set from its length. Without a limit bincode
/// allocates whatever length a string claims before reading it, so one damaged length field
/// (with a matching checksum: a fuzzer's or an attacker's file) asked for exabytes. A valid
/// payload's strings hold at most its own length in bytes, so the next power of two at or
/// above it (at least 64 KiB) refuses none, and bounds what a bad one can claim.
fn decode_payload(body: &[u8]) -> Result<(Checkpoint, usize), CheckpointError> {
    fn limited<const L: usize>(body: &[u8]) -> Result<(Checkpoint, usize), CheckpointError> {
        let config = bincode::config::standard().with_limit::<L>();
        bincode::serde::decode_from_slice(body, config)
            .map_err(|e| CheckpointError::Decode(e.to_string()))
    }
    match body.len() {
        0..=0xFFFF => limited::<{ 1 << 16 }>(body),
        0x1_0000..=0xF_FFFF => limited::<{ 1 << 20 }>(body),
        0x10_0000..=0xFF_FFFF => limited::<{ 1 << 24 }>(body),
        0x100_0000..=0xFFF_FFFF => limited::<{ 1 << 28 }>(body),
        0x1000_0000..=0xFFFF_FFFF => limited::<{ 1 << 32 }>(body),
        _ => limited::<{ usize::MAX }>(body),
    }
}

/// Names must be ones the daemon would have accepted: they become metric labels.
fn validate(c: &Checkpoint) -> Result<(), CheckpointError> {
    for a in &c.agents {
        if !is_name(&a.name) {
            return Err(CheckpointError::Invalid(format!(
                "agent name `{}` is not a valid name",
                a.name.escape_debug()
            )));
        }
        for s in &a.slots {
            if !is_name(&s.monitor) {
                return Err(CheckpointError::Invalid(format!(
                    "agent `{}`: monitor name `{}` is not a valid name",
                    a.name,
                    s.monitor.escape_debug()
                )));
            }
        }
    }
    Ok(())
}

/// Reads the checkpoint at `path`; `Ok(None)` when there is none yet (a first start).
pub fn load(path: &Path) -> Result<Option<Checkpoint>, CheckpointError> {
    match std::fs::read(path) {
        Ok(bytes) => decode(&bytes).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io_error(path)(e)),
    }
}

/// Moves an unreadable checkpoint out of the way (`<path>.bad`, replacing an older one), so
/// the next checkpoint does not overwrite what an operator may want to look at, and the
/// daemon starting fresh is not silent about what it dropped.
pub fn set_aside(path: &Path) -> Result<PathBuf, CheckpointError> {
    let mut bad = path.as_os_str().to_owned();
    bad.push(".bad");
    let bad = PathBuf::from(bad);
    std::fs::rename(path, &bad).map_err(io_error(path))?;
    Ok(bad)
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, synced,
/// renamed into place, then the directory synced so the rename itself survives a power loss.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{file_name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_error(&tmp)(e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_error(path)(e)
    })?;
    std::fs::File::open(&dir)
        .and_then(|d| d.sync_all())
        .map_err(io_error(&dir))
}

/// Unix milliseconds now (0 if the clock is before 1970).
pub fn now_unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The thread that writes checkpoints, so the processing thread never waits on the disk: it
/// hands over the encoded bytes and carries on.
pub struct Writer {
    tx: SyncSender<Vec<u8>>,
    thread: JoinHandle<()>,
    metrics: Metrics,
}

impl Writer {
    pub fn spawn(path: PathBuf, metrics: Metrics) -> std::io::Result<Self> {
        // One checkpoint in hand and one waiting: a newer one never queues behind several
        // older ones.
        let (tx, rx) = mpsc::sync_channel::<Vec<u8>>(1);
        let m = metrics.clone();
        let thread = std::thread::Builder::new()
            .name("envdrift-checkpoint".into())
            .spawn(move || {
                for bytes in rx {
                    write_one(&path, &bytes, &m);
                }
            })?;
        Ok(Self {
            tx,
            thread,
            metrics,
        })
    }

    /// Hands a periodic checkpoint over without waiting. When the previous one is still being
    /// written (a slow disk), this one is skipped and counted: the next interval brings a
    /// newer one.
    pub fn offer(&self, bytes: Vec<u8>) {
        match self.tx.try_send(bytes) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                self.metrics.checkpoint_write(CheckpointWrite::Skipped);
                tracing::warn!("checkpoint skipped: the previous one is still being written");
            }
            Err(TrySendError::Disconnected(_)) => {
                self.metrics.checkpoint_write(CheckpointWrite::Failed);
                tracing::error!("the checkpoint writer has stopped; checkpoint not written");
            }
        }
    }

    /// The final checkpoint: waits until it is written (the daemon is stopping; this is the
    /// one that must not be lost).
    pub fn finish(self, last: Option<Vec<u8>>) {
        if let Some(bytes) = last
            && self.tx.send(bytes).is_err()
        {
            self.metrics.checkpoint_write(CheckpointWrite::Failed);
            tracing::error!("the checkpoint writer has stopped; final checkpoint not written");
        }
        drop(self.tx);
        if self.thread.join().is_err() {
            tracing::error!("the checkpoint writer panicked");
        }
    }
}

fn write_one(path: &Path, bytes: &[u8], metrics: &Metrics) {
    let start = Instant::now();
    match write_atomic(path, bytes) {
        Ok(()) => {
            let took = start.elapsed();
            metrics.checkpoint_written(bytes.len(), took, now_unix_ms());
            tracing::debug!(path = %path.display(), bytes = bytes.len(), seconds = took.as_secs_f64(), "checkpoint written");
        }
        Err(e) => {
            metrics.checkpoint_write(CheckpointWrite::Failed);
            tracing::error!(error = %e, "checkpoint write failed; the previous checkpoint stays");
        }
    }
}

/// Reads the checkpoint at start. A missing file is a first start; an unreadable one is
/// reported loudly, set aside (`.bad`) and the daemon starts fresh: a damaged checkpoint must
/// never keep the daemon from watching its agents.
pub fn read_at_start(path: &Path, metrics: &Metrics) -> Option<Checkpoint> {
    match load(path) {
        Ok(Some(c)) => {
            let pipelines: usize = c.agents.iter().map(|a| a.slots.len()).sum();
            tracing::info!(path = %path.display(), agents = c.agents.len(), pipelines, taken_unix_ms = c.taken_unix_ms, written_by = %c.written_by, "checkpoint read");
            metrics.checkpoint_load("restored");
            Some(c)
        }
        Ok(None) => {
            tracing::info!(path = %path.display(), "no checkpoint yet: every detector starts fresh");
            metrics.checkpoint_load("none");
            None
        }
        Err(e) => {
            metrics.checkpoint_load("unreadable");
            match set_aside(path) {
                Ok(bad) => {
                    tracing::error!(path = %path.display(), kept_as = %bad.display(), error = %e, "CHECKPOINT UNREADABLE: every detector starts fresh; the file is kept aside")
                }
                Err(e2) => {
                    tracing::error!(path = %path.display(), error = %e, set_aside_error = %e2, "CHECKPOINT UNREADABLE: every detector starts fresh; the file could not be set aside")
                }
            }
            None
        }
    }
}

/// Keeps the agents this daemon subscribes to (`bus.agents`, or the monitors' patterns): one
/// outside them would hold a slot it never gets a message for. The others are logged and
/// counted as not taken back.
pub fn retain_subscribed(checkpoint: &mut Checkpoint, patterns: &[String], metrics: &Metrics) {
    checkpoint.agents.retain(|a| {
        let keep = patterns.iter().any(|p| pattern_matches(p, &a.name));
        if !keep {
            tracing::warn!(agent = %a.name, pipelines = a.slots.len(), "checkpoint: agent not restored: this daemon no longer subscribes to it");
            for _ in &a.slots {
                metrics.checkpoint_pipeline(RestoreOutcome::DroppedAgent.as_str());
            }
        }
        keep
    });
}

/// The processing thread's side of checkpoints: it takes one when due (between messages, so
/// the state is consistent), encodes it and hands the bytes to the writer; at the end it takes
/// the final one and waits until it is on disk.
pub struct Checkpointer {
    writer: Writer,
    schedule: Schedule,
    metrics: Metrics,
}

impl Checkpointer {
    pub fn start(path: PathBuf, every: Duration, metrics: Metrics) -> std::io::Result<Self> {
        Ok(Self {
            writer: Writer::spawn(path, metrics.clone())?,
            schedule: Schedule::new(every),
            metrics,
        })
    }

    /// How long the processing loop may wait for input before a checkpoint is due.
    pub fn until_due(&self) -> Duration {
        self.schedule.until_due()
    }

    /// Takes and hands over a checkpoint if one is due. `state` is the engine's state as data
    /// (`Engine::checkpoint`), built only when one is due.
    pub fn maybe_take(&mut self, state: impl FnOnce() -> Checkpoint) {
        if self.schedule.due()
            && let Some(bytes) = self.take(&state())
        {
            self.writer.offer(bytes);
        }
    }

    /// The final checkpoint, once every queued message is processed; returns once it is
    /// written.
    /// `state` is the engine's final state, of `agents` agents.
    pub fn finish(self, state: &Checkpoint, agents: usize) {
        let last = self.take(state);
        self.writer.finish(last);
        tracing::info!(agents, "final checkpoint done");
    }

    fn take(&self, state: &Checkpoint) -> Option<Vec<u8>> {
        match encode(state) {
            Ok(bytes) => Some(bytes),
            Err(e) => {
                self.metrics.checkpoint_write(CheckpointWrite::Failed);
                tracing::error!(error = %e, "checkpoint cannot be encoded");
                None
            }
        }
    }
}

/// When the processing thread takes the next periodic checkpoint.
#[derive(Debug)]
pub struct Schedule {
    every: Duration,
    next: Instant,
}

impl Schedule {
    pub fn new(every: Duration) -> Self {
        Self {
            every,
            next: Instant::now() + every,
        }
    }

    /// How long the processing loop may wait for input before a checkpoint is due.
    pub fn until_due(&self) -> Duration {
        self.next.saturating_duration_since(Instant::now())
    }

    /// Whether one is due now; if so, the next is one interval later.
    pub fn due(&mut self) -> bool {
        let now = Instant::now();
        if now < self.next {
            return false;
        }
        self.next = now + self.every;
        true
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::engine::Engine;
    use crate::view::AgentsView;
    use envdrift_core::detect::DetectorSpec;
    use envdrift_core::model::ReferenceStats;
    use envdrift_core::monitor::{LoadedModel, Pipeline};

    fn sample() -> Checkpoint {
        let model = LoadedModel::avg_reward(
            3,
            ReferenceStats::from_scores(&[0.0, 1.0, -1.0, 0.5]).unwrap(),
        )
        .unwrap();
        let spec = DetectorSpec::default_for("kswin").unwrap();
        let mut p = Pipeline::new(Arc::clone(&model), &spec, PipelineOptions::default()).unwrap();
        for i in 0..150 {
            let tr = envdrift_core::data::TransitionRef {
                obs: &[],
                action: &[],
                reward: (i % 7) as f64,
                next_obs: &[],
                terminated: false,
                truncated: false,
            };
            p.step(&tr).unwrap();
        }
        Checkpoint {
            taken_unix_ms: 1,
            written_by: "test".into(),
            agents: vec![AgentCheckpoint {
                name: "walker-1".into(),
                slots: vec![SlotCheckpoint {
                    monitor: "reward".into(),
                    model_id: model.id.clone(),
                    detector: detector_text(&spec),
                    options: PipelineOptions::default(),
                    state: p.checkpoint(),
                }],
            }],
        }
    }

    #[test]
    fn round_trips() {
        let c = sample();
        let bytes = encode(&c).unwrap();
        assert_eq!(&bytes[..8], MAGIC);
        assert_eq!(decode(&bytes).unwrap(), c);
        assert_eq!(
            c.agents[0].slots[0].detector_spec(),
            Some(DetectorSpec::default_for("kswin").unwrap())
        );
    }

    #[test]
    fn every_truncation_and_bit_flip_is_an_error_not_a_panic() {
        let bytes = encode(&sample()).unwrap();
        for cut in 0..bytes.len() {
            assert!(decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        for i in 0..bytes.len() {
            let mut b = bytes.clone();
            b[i] ^= 0x04;
            assert!(decode(&b).is_err(), "flip at {i}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            decode(&longer),
            Err(CheckpointError::TrailingBytes { extra: 1 })
        ));
        let mut future = bytes;
        future[8] = 2;
        assert!(matches!(
            decode(&future),
            Err(CheckpointError::UnsupportedVersion { found: 2 })
        ));
        assert!(matches!(decode(b"EDRF"), Err(CheckpointError::BadMagic)));
        assert!(matches!(
            decode(b"EDRFTCKP\x01\0\0\0"),
            Err(CheckpointError::Truncated { .. })
        ));
    }

    #[test]
    fn a_name_the_daemon_would_refuse_is_invalid() {
        let mut c = sample();
        c.agents[0].name = "a b".into();
        assert!(matches!(
            decode(&encode(&c).unwrap()),
            Err(CheckpointError::Invalid(_))
        ));
    }

    #[test]
    fn writes_atomically_loads_and_sets_a_bad_file_aside() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state/envdrift.checkpoint");
        assert!(load(&path).unwrap().is_none(), "no checkpoint yet");
        let c = sample();
        write_atomic(&path, &encode(&c).unwrap()).unwrap();
        assert_eq!(load(&path).unwrap(), Some(c));
        // Only the checkpoint is left: the temporary file was renamed.
        let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("envdrift.checkpoint")]);
        std::fs::write(&path, b"EDRFTCKP garbage").unwrap();
        assert!(load(&path).is_err());
        let bad = set_aside(&path).unwrap();
        assert!(bad.to_string_lossy().ends_with("envdrift.checkpoint.bad"));
        assert!(!path.exists() && bad.exists());
    }

    #[test]
    fn the_writer_writes_what_it_is_offered_and_the_final_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c");
        let (metrics, _) = Metrics::new();
        let w = Writer::spawn(path.clone(), metrics.clone()).unwrap();
        let c = sample();
        w.finish(Some(encode(&c).unwrap()));
        assert_eq!(load(&path).unwrap(), Some(c));
        assert_eq!(metrics.checkpoint_writes(CheckpointWrite::Ok), 1);
        assert!(metrics.checkpoint_last_bytes.get() > 0);
    }

    /// An engine on the given `[[monitor]]` tables, its metrics and view.
    fn engine(monitors: &str) -> (Engine, Metrics, Arc<AgentsView>) {
        let c = crate::Config::from_toml(monitors, None, Vec::new()).unwrap();
        let defs = crate::engine::monitor_def::load_all(&c.monitors).unwrap();
        let (metrics, _) = Metrics::new();
        let view = Arc::new(AgentsView::default());
        let (tx, rx) = std::sync::mpsc::sync_channel(64);
        std::thread::spawn(move || rx.iter().count());
        let e = Engine::new(
            "envdrift".into(),
            defs,
            crate::engine::EngineLimits::from_config(&c.limits),
            metrics.clone(),
            Arc::clone(&view),
            tx,
        );
        (e, metrics, view)
    }

    const MONITORS: &str = r#"
[[monitor]]
name = "a"
agents = ["x-*"]
avg_reward = { window = 2, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 5.0 }
[[monitor]]
name = "b"
avg_reward = { window = 3, mu = 0.0, sigma = 1.0 }
detector = { kind = "kswin", window_size = 40, stat_size = 10 }
options = { alarm_holdoff = 5 }
"#;

    /// Step `t` of an agent whose rewards fall by 2 every other 60 steps.
    fn step(e: &mut Engine, agent: &str, t: u64) {
        let x = ((t.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 2.0;
        let r = x - if (t / 60) % 2 == 1 { 2.0 } else { 0.0 };
        let s = format!(r#"{{"obs":[0.0],"action":[0.0],"reward":{r},"next_obs":[0.0],"t":{t}}}"#);
        e.handle(&format!("envdrift/{agent}/step"), false, s.as_bytes());
    }

    fn outcomes(m: &Metrics) -> Vec<(&'static str, u64)> {
        RestoreOutcome::ALL
            .iter()
            .map(|o| {
                let n = m
                    .checkpoint_pipelines
                    .get_or_create(&crate::metrics::Outcome {
                        outcome: o.as_str().into(),
                    })
                    .get();
                (o.as_str(), n)
            })
            .filter(|(_, n)| *n > 0)
            .collect()
    }

    fn alarms(m: &Metrics, agent: &str, monitor: &str, detector: &str) -> u64 {
        m.alarms
            .get_or_create(&crate::metrics::AgentMonitorDetector {
                agent: agent.into(),
                monitor: monitor.into(),
                detector: detector.into(),
            })
            .get()
    }

    #[test]
    fn an_engine_restored_from_a_checkpoint_carries_on_where_the_first_stopped() {
        let (mut first, m1, _) = engine(MONITORS);
        for t in 0..130 {
            step(&mut first, "x-1", t);
            step(&mut first, "y-1", t);
        }
        let saved = decode(&encode(&first.checkpoint()).unwrap()).unwrap();
        assert_eq!(saved.agents.len(), 2);
        let (mut second, m2, view) = engine(MONITORS);
        second.restore(saved);
        assert_eq!(outcomes(&m2), vec![("restored", 3)]);
        let j = view.json();
        assert!(
            j.iter()
                .flat_map(|a| &a.monitors)
                .all(|s| s.restored && s.pipeline_steps == 130)
        );
        assert_eq!(second.checkpoint().agents, first.checkpoint().agents);
        // Both go on alike: the same alarms, the same state at the end.
        let series = [
            ("x-1", "a", "page-hinkley"),
            ("x-1", "b", "kswin"),
            ("y-1", "b", "kswin"),
        ];
        let before: Vec<u64> = series
            .iter()
            .map(|(a, m, d)| alarms(&m1, a, m, d))
            .collect();
        for t in 130..400 {
            for e in [&mut first, &mut second] {
                step(e, "x-1", t);
                step(e, "y-1", t);
            }
        }
        assert_eq!(second.checkpoint().agents, first.checkpoint().agents);
        for ((a, m, d), b) in series.iter().zip(before) {
            let after = alarms(&m1, a, m, d) - b;
            assert!(after > 0, "{a} {m}: the stream must make the detector fire");
            assert_eq!(alarms(&m2, a, m, d), after, "{a} {m}");
        }
    }

    #[test]
    fn a_pipeline_whose_model_detector_or_options_changed_starts_fresh_and_is_counted() {
        let (mut first, _, _) = engine(MONITORS);
        for t in 0..50 {
            step(&mut first, "x-1", t);
            step(&mut first, "y-1", t);
        }
        let saved = first.checkpoint();
        let restore = |text: &str| {
            let (mut e, m, view) = engine(text);
            e.restore(saved.clone());
            (outcomes(&m), view.json())
        };
        // "a" on another model (mu), "b" with another detector parameter.
        let (o, j) = restore(
            &MONITORS
                .replace("window = 2, mu = 0.0", "window = 2, mu = 0.5")
                .replace("stat_size = 10", "stat_size = 12"),
        );
        assert_eq!(
            o,
            vec![("fresh_model_changed", 1), ("fresh_detector_changed", 2)]
        );
        assert_eq!(j.len(), 2, "the agents come back all the same");
        assert!(
            j.iter()
                .flat_map(|a| &a.monitors)
                .all(|s| !s.restored && s.pipeline_steps == 0)
        );
        let (o, _) = restore(&MONITORS.replace("alarm_holdoff = 5", "alarm_holdoff = 6"));
        assert_eq!(o, vec![("restored", 1), ("fresh_options_changed", 2)]);
        // "a" gone, "b" no longer watching y-*: x-1 keeps b, loses a; y-1 is not taken back.
        let only_b = MONITORS
            .split("[[monitor]]")
            .nth(2)
            .map(|b| {
                format!(
                    "[[monitor]]{}",
                    b.replace("name = \"b\"", "name = \"b\"\nagents = [\"x-*\"]")
                )
            })
            .unwrap();
        let (o, j) = restore(&only_b);
        assert_eq!(
            o,
            vec![
                ("restored", 1),
                ("dropped_monitor_gone", 1),
                ("dropped_agent", 1)
            ]
        );
        assert_eq!(j.len(), 1);
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..400)) {
            let _ = decode(&bytes);
            let mut with_magic = MAGIC.to_vec();
            with_magic.extend_from_slice(&bytes);
            proptest::prop_assert!(decode(&with_magic).is_err());
            // A well-formed header around arbitrary payload bytes reaches the decoder.
            let mut framed = MAGIC.to_vec();
            framed.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
            framed.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
            framed.extend_from_slice(&Sha256::digest(&bytes));
            framed.extend_from_slice(&bytes);
            let _ = decode(&framed);
        }
    }
}
