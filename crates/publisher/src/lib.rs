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

use envdrift_core::data::{Transition, TransitionRef};
use envdrift_core::wire::binary::{self, HEADER_LEN};
use envdrift_core::wire::{
    self, ActionMsg, BINARY_STEPS_ENCODING, StateMsg, StepMeta, StepMsg, Topic,
};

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
    Sim(#[from] envdrift_offline::sim::SimError),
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
    /// JSON `step` messages holding an array of `batch` transitions: what a client in a
    /// language without the binary encoder does at high rates (the Python client's
    /// `steps(..., binary=False)`).
    StepJsonArray { batch: usize },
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
    StepArray {
        step: Publisher<'static>,
        batch: usize,
        /// `[` and the steps so far, comma-separated; `]` is added when it goes out.
        buf: Vec<u8>,
        count: usize,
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
    /// The next step begins an episode (first step, or the last one ended its episode): it is
    /// sent with `episode_start`, so the daemon accepts a `t` that starts again.
    episode_start: bool,
}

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

/// The wire's step check, as a publisher error: a step the daemon would reject is not sent.
fn check(t: Option<u64>, tr: &TransitionRef<'_>) -> Result<(), AgentError> {
    wire::check_step(tr).map_err(|(_, what)| AgentError::Step { t, what })
}

impl AgentPublisher {
    /// Declares the agent's publishers under `<prefix>/<agent>/`.
    pub async fn new(
        session: &zenoh::Session,
        prefix: &str,
        agent: &str,
        mode: PublishMode,
    ) -> Result<Self, AgentError> {
        if !wire::is_name(agent) {
            return Err(AgentError::AgentName(agent.to_string()));
        }
        let key_prefix = format!("{prefix}/{agent}");
        let key = |topic| wire::key(prefix, agent, topic);
        let json = Encoding::APPLICATION_JSON;
        let wire = match mode {
            PublishMode::StateAction => Wire::StateAction {
                state: publisher(session, key(Topic::State), json.clone()).await?,
                action: publisher(session, key(Topic::Action), json).await?,
                last: None,
            },
            PublishMode::StepJson => Wire::Step {
                step: publisher(session, key(Topic::Step), json).await?,
            },
            PublishMode::StepJsonArray { batch } => {
                if !(1..=PublishMode::MAX_BATCH).contains(&batch) {
                    return Err(AgentError::Batch {
                        got: batch,
                        max: PublishMode::MAX_BATCH,
                    });
                }
                Wire::StepArray {
                    step: publisher(session, key(Topic::Step), json).await?,
                    batch,
                    buf: Vec::new(),
                    count: 0,
                }
            }
            PublishMode::Binary { batch } => {
                if !(1..=PublishMode::MAX_BATCH).contains(&batch) {
                    return Err(AgentError::Batch {
                        got: batch,
                        max: PublishMode::MAX_BATCH,
                    });
                }
                let enc = Encoding::from(BINARY_STEPS_ENCODING);
                Wire::Binary {
                    step: publisher(session, key(Topic::Step), enc).await?,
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
            episode_start: true,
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

    /// Steps buffered in a batch (binary or JSON array) and not yet put.
    pub fn buffered(&self) -> usize {
        match &self.wire {
            Wire::Binary { count, .. } | Wire::StepArray { count, .. } => *count,
            _ => 0,
        }
    }

    /// Waits until the daemon subscribes to every key this agent publishes on: Zenoh drops
    /// what is put before a subscriber is matched.
    pub async fn wait_matched(&self, timeout: Duration) -> Result<(), AgentError> {
        let pubs: Vec<&Publisher<'static>> = match &self.wire {
            Wire::StateAction { state, action, .. } => vec![state, action],
            Wire::Step { step } | Wire::Binary { step, .. } | Wire::StepArray { step, .. } => {
                vec![step]
            }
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
        self.episode_start |= tr.episode_start;
        self.send_ref(tr.t, &tr.as_ref()).await
    }

    /// Publishes one transition without copying it first.
    ///
    /// - `StateAction`: state `t` (with `episode_start` when it does not continue the last
    ///   state put: first call, after an episode ended, or a jump in `t` or `obs`), then action
    ///   `t`, then state `t + 1` with the reward and end flags, exactly as a gymnasium loop
    ///   publishes. `t` is required here.
    /// - `StepJson`: one step message.
    /// - `StepJsonArray`: appended to the array, which is put when `batch` steps are in it.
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
                    out.bytes += put_json(state, &StateMsg::start(t, tr.obs)).await?;
                    out.messages += 1;
                }
                out.bytes += put_json(action, &ActionMsg::new(t, tr.action)).await?;
                out.bytes += put_json(state, &StateMsg::next(next_t, tr)).await?;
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
                let msg = StepMsg::new(t, tr).starting(self.episode_start);
                out.bytes += put_json(step, &msg).await?;
                out.messages += 1;
            }
            Wire::StepArray {
                batch, buf, count, ..
            } => {
                buf.push(if *count == 0 { b'[' } else { b',' });
                let msg = StepMsg::new(t, tr).starting(self.episode_start);
                if let Err(e) = serde_json::to_writer(&mut *buf, &msg) {
                    return Err(AgentError::Step {
                        t,
                        what: format!("cannot encode the step: {e}"),
                    });
                }
                self.episode_start = tr.terminated || tr.truncated;
                *count += 1;
                if *count < *batch {
                    return Ok(());
                }
                return self.flush().await;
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
                if d != (od, ad) || binary::header_dims(od, ad).is_err() {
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
                    buf.reserve(HEADER_LEN + *batch * binary::record_len(od, ad));
                    // Filled in when the batch goes out and its count is known.
                    buf.extend_from_slice(&[0u8; HEADER_LEN]);
                }
                let meta = StepMeta {
                    t,
                    episode_start: self.episode_start,
                };
                binary::push_record(buf, meta, tr);
                self.episode_start = tr.terminated || tr.truncated;
                *count += 1;
                if *count < *batch {
                    // Counted when the batch goes out.
                    return Ok(());
                }
                return self.flush().await;
            }
        }
        self.episode_start = tr.terminated || tr.truncated;
        self.stats += out;
        self.last_put = Some(Instant::now());
        Ok(())
    }

    /// Puts a partly filled batch, binary or JSON array (a no-op in the other modes, which
    /// buffer nothing).
    pub async fn flush(&mut self) -> Result<(), AgentError> {
        // The batch leaves the buffer whether or not the put succeeds: an error is reported
        // once and the next step starts a new batch.
        let (step, payload, steps) = match &mut self.wire {
            Wire::StepArray {
                step, buf, count, ..
            } if *count > 0 => {
                buf.push(b']');
                let payload = std::mem::replace(buf, Vec::with_capacity(buf.capacity()));
                (&*step, payload, std::mem::take(count))
            }
            Wire::Binary {
                step,
                batch,
                buf,
                count,
                dims,
            } if *count > 0 => {
                let (od, ad) = dims.unwrap_or((0, 0));
                // Checked against u16 when the first step was buffered; the batch is at most
                // MAX_BATCH.
                let header = binary::header(*count as u32, od as u16, ad as u16);
                if let Some(h) = buf.get_mut(..HEADER_LEN) {
                    h.copy_from_slice(&header);
                }
                let cap = HEADER_LEN + *batch * binary::record_len(od, ad);
                let payload = std::mem::replace(buf, Vec::with_capacity(cap));
                (&*step, payload, std::mem::take(count))
            }
            _ => return Ok(()),
        };
        let bytes = payload.len() as u64;
        step.put(payload).await.map_err(zerr)?;
        self.stats += SendStats {
            steps: steps as u64,
            messages: 1,
            bytes,
        };
        self.last_put = Some(Instant::now());
        Ok(())
    }

    /// The key prefix `<prefix>/<agent>` this agent publishes under.
    pub fn key_prefix(&self) -> &str {
        &self.key_prefix
    }
}

async fn put_json(p: &Publisher<'static>, msg: &impl Serialize) -> Result<u64, AgentError> {
    let payload = wire::encode_json(msg);
    let n = payload.len() as u64;
    p.put(payload).await.map_err(zerr)?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
