//! The agent side of the wire protocol (`docs/wire-protocol.md`) in Rust: what `envdrift
//! loadgen` and `envdrift demo` publish with, and a reference for publishers in other
//! languages.
//!
//! - [`zenoh_client_config`]: a session that only connects (multicast scouting off, no listen
//!   endpoint, explicit loopback endpoints).
//! - [`AgentPublisher`]: one agent's transitions, as state + action messages, one JSON step
//!   message per transition, or binary batches. Every put uses `CongestionControl::Block`:
//!   under load the sender slows down instead of losing steps silently.
//! - [`loadgen`]: many simulated agents against one daemon, paced, with alarm latency.

pub mod loadgen;

use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

use crate::daemon::wire::BINARY_STEPS_ENCODING;
use crate::data::{Transition, TransitionRef};

#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("zenoh configuration `{key}`: {message}")]
    Config { key: &'static str, message: String },
    #[error("connect endpoint `{0}`: only tcp/127.0.0.1:PORT endpoints are allowed")]
    Endpoint(String),
    #[error("invalid agent name `{0}` (expected [A-Za-z0-9_.-]{{1,128}})")]
    AgentName(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("no subscriber matched `{key}` within {timeout:?} (is the daemon running?)")]
    NotMatched { key: String, timeout: Duration },
    #[error("step t={t:?}: {what}")]
    Step { t: Option<u64>, what: String },
    #[error("binary batch size must be between 1 and {max}, got {got}")]
    Batch { got: usize, max: usize },
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
}

fn zerr(e: impl std::fmt::Display) -> AgentError {
    AgentError::Zenoh(e.to_string())
}

/// A peer session that connects to the given endpoints and listens nowhere, with multicast
/// scouting off: a publisher must never open sockets beyond the daemon it names. Endpoints
/// other than `tcp/127.0.0.1:PORT` are refused (loopback only, by project rule).
pub fn zenoh_client_config(connect: &[String]) -> Result<zenoh::Config, AgentError> {
    for e in connect {
        let port = e.strip_prefix("tcp/127.0.0.1:");
        if !port.is_some_and(|p| p.parse::<u16>().is_ok_and(|p| p > 0)) {
            return Err(AgentError::Endpoint(e.clone()));
        }
    }
    if connect.is_empty() {
        return Err(AgentError::Endpoint(String::new()));
    }
    let mut c = zenoh::Config::default();
    let mut set = |key: &'static str, value: String| {
        c.insert_json5(key, &value).map_err(|e| AgentError::Config {
            key,
            message: e.to_string(),
        })
    };
    set("mode", "\"peer\"".into())?;
    set("listen/endpoints", "[]".into())?;
    set(
        "connect/endpoints",
        serde_json::to_string(connect).unwrap_or_default(),
    )?;
    set("scouting/multicast/enabled", "false".into())?;
    // Peers the daemon gossips about would be dialled too; we talk to the daemon only.
    set("scouting/gossip/enabled", "false".into())?;
    Ok(c)
}

/// How an agent's transitions go on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PublishMode {
    /// `state` and `action` messages, as a gymnasium loop produces them (the daemon joins them).
    StateAction,
    /// One JSON `step` message per transition.
    StepJson,
    /// Binary `envdrift-steps-v1` batches of `batch` transitions on `step`.
    Binary { batch: usize },
}

impl PublishMode {
    /// The largest binary batch: a Zenoh message stays well under a megabyte.
    pub const MAX_BATCH: usize = 4096;
}

/// What a publisher has put so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SendStats {
    /// Transitions handed to the wire (buffered ones count once their batch is put).
    pub steps: u64,
    /// Zenoh puts.
    pub messages: u64,
    /// Payload bytes put.
    pub bytes: u64,
}

impl std::ops::AddAssign for SendStats {
    fn add_assign(&mut self, o: Self) {
        self.steps += o.steps;
        self.messages += o.messages;
        self.bytes += o.bytes;
    }
}

#[derive(Serialize)]
struct StateJson<'a> {
    t: u64,
    obs: &'a [f64],
    #[serde(skip_serializing_if = "Option::is_none")]
    reward: Option<f64>,
    terminated: bool,
    truncated: bool,
    episode_start: bool,
}

#[derive(Serialize)]
struct ActionJson<'a> {
    t: u64,
    action: &'a [f64],
}

#[derive(Serialize)]
struct StepJson<'a> {
    obs: &'a [f64],
    action: &'a [f64],
    reward: f64,
    next_obs: &'a [f64],
    terminated: bool,
    truncated: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    t: Option<u64>,
}

enum Wire {
    StateAction {
        state: Publisher<'static>,
        action: Publisher<'static>,
        /// The `t` and observation of the last state put when its episode goes on.
        last: Option<(u64, Vec<f64>)>,
    },
    Step {
        step: Publisher<'static>,
    },
    Binary {
        step: Publisher<'static>,
        batch: usize,
        buf: Vec<u8>,
        count: usize,
        dims: Option<(usize, usize)>,
    },
}

/// One agent publishing to the daemon. Holds its Zenoh publishers and, in binary mode, the
/// batch being filled (call [`AgentPublisher::flush`] before dropping it).
pub struct AgentPublisher {
    agent: String,
    key_prefix: String,
    wire: Wire,
    stats: SendStats,
    last_put: Option<Instant>,
}

const BINARY_HEADER: usize = 16;
const NO_T: u64 = u64::MAX;

async fn publisher(
    session: &zenoh::Session,
    key: String,
    encoding: Encoding,
) -> Result<Publisher<'static>, AgentError> {
    session
        .declare_publisher(key)
        .encoding(encoding)
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr)
}

fn valid_name(name: &str) -> bool {
    (1..=128).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-'))
}

fn check(t: Option<u64>, tr: &TransitionRef<'_>) -> Result<(), AgentError> {
    let bad = |what: String| Err(AgentError::Step { t, what });
    if tr.obs.is_empty() || tr.action.is_empty() {
        return bad("obs and action must not be empty".into());
    }
    if tr.next_obs.len() != tr.obs.len() {
        return bad(format!(
            "next_obs has {} values, obs {}",
            tr.next_obs.len(),
            tr.obs.len()
        ));
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if !(finite(tr.obs) && finite(tr.action) && finite(tr.next_obs) && tr.reward.is_finite()) {
        return bad("a value is NaN or infinite (not JSON, and the daemon rejects it)".into());
    }
    Ok(())
}

impl AgentPublisher {
    /// Declares the agent's publishers under `<prefix>/<agent>/`.
    pub async fn new(
        session: &zenoh::Session,
        prefix: &str,
        agent: &str,
        mode: PublishMode,
    ) -> Result<Self, AgentError> {
        if !valid_name(agent) {
            return Err(AgentError::AgentName(agent.to_string()));
        }
        let key_prefix = format!("{prefix}/{agent}");
        let json = Encoding::APPLICATION_JSON;
        let wire = match mode {
            PublishMode::StateAction => Wire::StateAction {
                state: publisher(session, format!("{key_prefix}/state"), json.clone()).await?,
                action: publisher(session, format!("{key_prefix}/action"), json).await?,
                last: None,
            },
            PublishMode::StepJson => Wire::Step {
                step: publisher(session, format!("{key_prefix}/step"), json).await?,
            },
            PublishMode::Binary { batch } => {
                if !(1..=PublishMode::MAX_BATCH).contains(&batch) {
                    return Err(AgentError::Batch {
                        got: batch,
                        max: PublishMode::MAX_BATCH,
                    });
                }
                let enc = Encoding::from(BINARY_STEPS_ENCODING);
                Wire::Binary {
                    step: publisher(session, format!("{key_prefix}/step"), enc).await?,
                    batch,
                    buf: Vec::new(),
                    count: 0,
                    dims: None,
                }
            }
        };
        Ok(Self {
            agent: agent.to_string(),
            key_prefix,
            wire,
            stats: SendStats::default(),
            last_put: None,
        })
    }

    pub fn agent(&self) -> &str {
        &self.agent
    }

    pub fn stats(&self) -> SendStats {
        self.stats
    }

    /// When the last message left (for publish-to-alarm latency).
    pub fn last_put(&self) -> Option<Instant> {
        self.last_put
    }

    /// Steps buffered in a binary batch and not yet put.
    pub fn buffered(&self) -> usize {
        match &self.wire {
            Wire::Binary { count, .. } => *count,
            _ => 0,
        }
    }

    /// Waits until the daemon subscribes to every key this agent publishes on: Zenoh drops
    /// what is put before a subscriber is matched.
    pub async fn wait_matched(&self, timeout: Duration) -> Result<(), AgentError> {
        let pubs: Vec<&Publisher<'static>> = match &self.wire {
            Wire::StateAction { state, action, .. } => vec![state, action],
            Wire::Step { step } | Wire::Binary { step, .. } => vec![step],
        };
        let deadline = Instant::now() + timeout;
        for p in pubs {
            while !p.matching_status().await.map_err(zerr)?.matching() {
                if Instant::now() >= deadline {
                    return Err(AgentError::NotMatched {
                        key: p.key_expr().to_string(),
                        timeout,
                    });
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
        Ok(())
    }

    /// Publishes one transition (its `t` is the step index of `obs`).
    pub async fn send(&mut self, tr: &Transition) -> Result<(), AgentError> {
        self.send_ref(tr.t, &tr.as_ref()).await
    }

    /// Publishes one transition without copying it first.
    ///
    /// - `StateAction`: state `t` (with `episode_start` when it does not continue the last
    ///   state put: first call, after an episode ended, or a jump in `t` or `obs`), then action
    ///   `t`, then state `t + 1` with the reward and end flags, exactly as a gymnasium loop
    ///   publishes. `t` is required here.
    /// - `StepJson`: one step message.
    /// - `Binary`: appended to the batch, which is put when `batch` steps are in it.
    pub async fn send_ref(
        &mut self,
        t: Option<u64>,
        tr: &TransitionRef<'_>,
    ) -> Result<(), AgentError> {
        check(t, tr)?;
        let mut out = SendStats {
            steps: 1,
            ..SendStats::default()
        };
        match &mut self.wire {
            Wire::StateAction {
                state,
                action,
                last,
            } => {
                let Some(t) = t else {
                    return Err(AgentError::Step {
                        t,
                        what: "state+action publishing needs the step's t".into(),
                    });
                };
                let next_t = t.checked_add(1).ok_or_else(|| AgentError::Step {
                    t: Some(t),
                    what: "t overflows".into(),
                })?;
                let continues = last
                    .as_ref()
                    .is_some_and(|(lt, lobs)| *lt == t && lobs.as_slice() == tr.obs);
                if !continues {
                    let msg = StateJson {
                        t,
                        obs: tr.obs,
                        reward: None,
                        terminated: false,
                        truncated: false,
                        episode_start: true,
                    };
                    out.bytes += put_json(state, &msg).await?;
                    out.messages += 1;
                }
                out.bytes += put_json(
                    action,
                    &ActionJson {
                        t,
                        action: tr.action,
                    },
                )
                .await?;
                let msg = StateJson {
                    t: next_t,
                    obs: tr.next_obs,
                    reward: Some(tr.reward),
                    terminated: tr.terminated,
                    truncated: tr.truncated,
                    episode_start: false,
                };
                out.bytes += put_json(state, &msg).await?;
                out.messages += 2;
                if tr.terminated || tr.truncated {
                    *last = None;
                } else {
                    let l = last.get_or_insert_with(|| (0, Vec::new()));
                    l.0 = next_t;
                    l.1.clear();
                    l.1.extend_from_slice(tr.next_obs);
                }
            }
            Wire::Step { step } => {
                let msg = StepJson {
                    obs: tr.obs,
                    action: tr.action,
                    reward: tr.reward,
                    next_obs: tr.next_obs,
                    terminated: tr.terminated,
                    truncated: tr.truncated,
                    t,
                };
                out.bytes += put_json(step, &msg).await?;
                out.messages += 1;
            }
            Wire::Binary {
                batch,
                buf,
                count,
                dims,
                ..
            } => {
                let d = (tr.obs.len(), tr.action.len());
                let (od, ad) = *dims.get_or_insert(d);
                if d != (od, ad) || u16::try_from(od).is_err() || u16::try_from(ad).is_err() {
                    return Err(AgentError::Step {
                        t,
                        what: format!(
                            "dimensions ({}, {}) differ from the first step's ({od}, {ad}) or exceed u16",
                            d.0, d.1
                        ),
                    });
                }
                if *count == 0 {
                    buf.clear();
                    buf.reserve(BINARY_HEADER + *batch * (24 + 8 * (2 * od + ad)));
                    buf.extend_from_slice(&[0u8; BINARY_HEADER]);
                }
                buf.extend_from_slice(&t.unwrap_or(NO_T).to_le_bytes());
                let flags = u64::from(tr.terminated) | (u64::from(tr.truncated) << 1);
                buf.extend_from_slice(&flags.to_le_bytes());
                buf.extend_from_slice(&tr.reward.to_le_bytes());
                for x in tr.obs.iter().chain(tr.action).chain(tr.next_obs) {
                    buf.extend_from_slice(&x.to_le_bytes());
                }
                *count += 1;
                if *count < *batch {
                    // Counted when the batch goes out.
                    return Ok(());
                }
                return self.flush().await;
            }
        }
        self.stats += out;
        self.last_put = Some(Instant::now());
        Ok(())
    }

    /// Puts a partly filled binary batch (a no-op in the other modes, which buffer nothing).
    pub async fn flush(&mut self) -> Result<(), AgentError> {
        let Wire::Binary {
            step,
            batch,
            buf,
            count,
            dims,
        } = &mut self.wire
        else {
            return Ok(());
        };
        if *count == 0 {
            return Ok(());
        }
        let (od, ad) = dims.unwrap_or((0, 0));
        // Checked against u16 when the first step was buffered; the batch is at most MAX_BATCH.
        let header = binary_header(*count as u32, od as u16, ad as u16);
        if let Some(h) = buf.get_mut(..BINARY_HEADER) {
            h.copy_from_slice(&header);
        }
        let cap = BINARY_HEADER + *batch * (24 + 8 * (2 * od + ad));
        let payload = std::mem::replace(buf, Vec::with_capacity(cap));
        let bytes = payload.len() as u64;
        step.put(payload).await.map_err(zerr)?;
        self.stats += SendStats {
            steps: *count as u64,
            messages: 1,
            bytes,
        };
        *count = 0;
        self.last_put = Some(Instant::now());
        Ok(())
    }

    /// The key prefix `<prefix>/<agent>` this agent publishes under.
    pub fn key_prefix(&self) -> &str {
        &self.key_prefix
    }
}

fn binary_header(count: u32, od: u16, ad: u16) -> [u8; BINARY_HEADER] {
    let mut h = [0u8; BINARY_HEADER];
    h[..4].copy_from_slice(b"EDS1");
    h[4..6].copy_from_slice(&1u16.to_le_bytes());
    h[8..12].copy_from_slice(&count.to_le_bytes());
    h[12..14].copy_from_slice(&od.to_le_bytes());
    h[14..16].copy_from_slice(&ad.to_le_bytes());
    h
}

async fn put_json(p: &Publisher<'static>, msg: &impl Serialize) -> Result<u64, AgentError> {
    let payload = serde_json::to_vec(msg).map_err(|e| AgentError::Step {
        t: None,
        what: e.to_string(),
    })?;
    let n = payload.len() as u64;
    p.put(payload).await.map_err(zerr)?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::wire::encode_binary_steps;

    #[test]
    fn config_is_loopback_only_without_scouting() {
        let c = zenoh_client_config(&["tcp/127.0.0.1:7447".into()]).unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(c.get_json("listen/endpoints").unwrap(), "[]");
        assert!(
            c.get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:7447")
        );
        for bad in [
            "tcp/[::]:0",
            "tcp/0.0.0.0:7447",
            "udp/127.0.0.1:1",
            "tcp/127.0.0.1:x",
        ] {
            assert!(zenoh_client_config(&[bad.into()]).is_err(), "{bad}");
        }
        assert!(zenoh_client_config(&[]).is_err());
    }

    #[test]
    fn header_matches_the_reference_encoder() {
        let tr = Transition {
            obs: vec![1.0, 2.0, 3.0],
            action: vec![0.5],
            reward: -1.0,
            next_obs: vec![1.5, 2.5, 3.5],
            terminated: false,
            truncated: true,
            agent: None,
            t: Some(7),
        };
        let reference = encode_binary_steps(&[tr.clone(), tr]).unwrap();
        assert_eq!(&reference[..BINARY_HEADER], &binary_header(2, 3, 1));
    }

    #[test]
    fn names_are_checked() {
        assert!(valid_name("pendulum-1.a_b"));
        assert!(!valid_name(""));
        assert!(!valid_name("a/b"));
        assert!(!valid_name(&"x".repeat(129)));
    }
}
