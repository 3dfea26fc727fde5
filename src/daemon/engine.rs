//! The processing engine: one entry per agent (joiner plus one pipeline per matching
//! monitor), fed decoded messages by the processing thread. Bounded by `limits.max_agents`;
//! every metric handle an agent needs is resolved when it appears, so a step only bumps
//! atomics. Alarms leave through a channel to the alarm writer.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use super::alarms::Alarm;
use super::join::Joiner;
use super::metrics::{AgentMonitor, AgentMonitorDetector, Metrics};
use super::monitor_def::MonitorDef;
use super::ratelog::RateLog;
use super::view::{AgentsView, NONE, SlotView};
use crate::data::TransitionRef;
use crate::detect::DetectorError;
use crate::monitor::Pipeline;
use crate::wire::{self, Reason, Sink, Topic};

/// A request from the HTTP side or a reload, answered on a oneshot channel.
#[derive(Debug)]
pub enum Command {
    /// Fresh detectors and monitors for one agent; answers whether the agent exists.
    Reset {
        agent: String,
        reply: tokio::sync::oneshot::Sender<bool>,
    },
    /// A new set of monitors (after reload). Agents keep the pipelines of monitors that did
    /// not change (same `Arc`) and get fresh ones for the others.
    Swap {
        monitors: Vec<Arc<MonitorDef>>,
        reply: tokio::sync::oneshot::Sender<()>,
    },
}

struct Slot {
    monitor: Arc<MonitorDef>,
    pipeline: Pipeline,
    view: Arc<SlotView>,
}

/// Order of `t` on the `step` topic.
#[derive(Debug, Default)]
struct StepOrder {
    last: Option<u64>,
    ended: bool,
}

struct Agent {
    name: Arc<str>,
    joiner: Joiner,
    order: StepOrder,
    slots: Vec<Slot>,
}

pub struct Engine {
    prefix: String,
    monitors: Vec<Arc<MonitorDef>>,
    agents: HashMap<Box<str>, Agent>,
    max_agents: usize,
    metrics: Metrics,
    view: Arc<AgentsView>,
    alarms: SyncSender<Alarm>,
    log: RateLog,
    scratch: Vec<f64>,
}

impl Engine {
    pub fn new(
        prefix: String,
        monitors: Vec<Arc<MonitorDef>>,
        max_agents: usize,
        metrics: Metrics,
        view: Arc<AgentsView>,
        alarms: SyncSender<Alarm>,
    ) -> Self {
        Self {
            prefix,
            monitors,
            agents: HashMap::new(),
            max_agents,
            metrics,
            view,
            alarms,
            log: RateLog::new(Duration::from_secs(1)),
            scratch: Vec::new(),
        }
    }

    fn reject(&mut self, reason: Reason, agent: &str, detail: &dyn std::fmt::Display) {
        self.metrics.reject(reason);
        self.log.warn(reason, agent, detail);
    }

    /// Processes one message: `key` is its key expression, `binary` whether its encoding is
    /// the binary step batch.
    pub fn handle(&mut self, key: &str, binary: bool, payload: &[u8]) {
        let (agent, topic) = match wire::parse_key(key, &self.prefix) {
            Ok(x) => x,
            Err(r) => return self.reject(r, "", &format_args!("key `{key}`")),
        };
        if topic == Topic::Alarm {
            return;
        }
        if !self.agents.contains_key(agent) && !self.add_agent(agent) {
            return;
        }
        let Some(a) = self.agents.get_mut(agent) else {
            return;
        };
        let mut sink = AgentSink {
            agent: &a.name,
            slots: &mut a.slots,
            order: None,
            metrics: &self.metrics,
            alarms: &self.alarms,
            log: &mut self.log,
        };
        match topic {
            Topic::State => match wire::decode_state(payload) {
                Ok(msg) => a.joiner.on_state(&msg, &mut sink),
                Err((r, m)) => sink.reject(r, &m),
            },
            Topic::Action => match wire::decode_action(payload) {
                Ok(msg) => a.joiner.on_action(&msg, &mut sink),
                Err((r, m)) => sink.reject(r, &m),
            },
            Topic::Step => {
                sink.order = Some(&mut a.order);
                if binary {
                    wire::decode_binary_steps(payload, &mut self.scratch, &mut sink);
                } else {
                    wire::decode_json_steps(payload, &mut sink);
                }
            }
            Topic::Alarm => {}
        }
    }

    /// Registers a new agent if the limit and the monitors' patterns allow it.
    fn add_agent(&mut self, name: &str) -> bool {
        if self.agents.len() >= self.max_agents {
            let max = self.max_agents;
            self.reject(
                Reason::UnknownAgentLimit,
                name,
                &format_args!("already watching limits.max_agents = {max} agents"),
            );
            return false;
        }
        let monitors: Vec<Arc<MonitorDef>> = self
            .monitors
            .iter()
            .filter(|m| m.matches(name))
            .cloned()
            .collect();
        if monitors.is_empty() {
            self.reject(
                Reason::NoMonitor,
                name,
                &"no monitor's `agents` pattern matches",
            );
            return false;
        }
        let name: Arc<str> = Arc::from(name);
        let mut slots = Vec::with_capacity(monitors.len());
        for m in monitors {
            match self.make_slot(&name, m) {
                Ok(s) => slots.push(s),
                Err(e) => {
                    tracing::error!(agent = %name, error = %e, "cannot build a pipeline");
                }
            }
        }
        self.view
            .set(&name, slots.iter().map(|s| Arc::clone(&s.view)).collect());
        self.agents.insert(
            Box::from(&*name),
            Agent {
                name: Arc::clone(&name),
                joiner: Joiner::new(),
                order: StepOrder::default(),
                slots,
            },
        );
        self.metrics.active_agents.set(self.agents.len() as i64);
        tracing::info!(agent = %name, "watching a new agent");
        true
    }

    fn make_slot(&self, agent: &str, monitor: Arc<MonitorDef>) -> Result<Slot, DetectorError> {
        let pipeline = monitor.pipeline(agent)?;
        let am = AgentMonitor {
            agent: agent.to_string(),
            monitor: monitor.name.clone(),
        };
        let detector = pipeline.detector().name().to_string();
        let amd = AgentMonitorDetector {
            agent: agent.to_string(),
            monitor: monitor.name.clone(),
            detector: detector.clone(),
        };
        let view = Arc::new(SlotView {
            monitor: monitor.name.clone(),
            kind: monitor.kind_name(),
            detector,
            model_id: monitor.model.id.clone(),
            steps: self.metrics.steps.get_or_create_owned(&am),
            alarms: self.metrics.alarms.get_or_create_owned(&amd),
            suppressed: self.metrics.suppressed.get_or_create_owned(&am),
            held: self.metrics.held.get_or_create_owned(&am),
            score: self.metrics.score.get_or_create_owned(&am),
            last_score: AtomicU64::new(NONE),
            last_t: AtomicU64::new(NONE),
        });
        Ok(Slot {
            monitor,
            pipeline,
            view,
        })
    }

    fn forget_series(&self, agent: &str, view: &SlotView) {
        let am = AgentMonitor {
            agent: agent.to_string(),
            monitor: view.monitor.clone(),
        };
        self.metrics.steps.remove(&am);
        self.metrics.suppressed.remove(&am);
        self.metrics.held.remove(&am);
        self.metrics.score.remove(&am);
        self.metrics.alarms.remove(&AgentMonitorDetector {
            agent: agent.to_string(),
            monitor: view.monitor.clone(),
            detector: view.detector.clone(),
        });
    }

    pub fn command(&mut self, cmd: Command) {
        match cmd {
            Command::Reset { agent, reply } => {
                let found = match self.agents.get_mut(agent.as_str()) {
                    Some(a) => {
                        a.joiner.clear();
                        a.order = StepOrder::default();
                        for s in &mut a.slots {
                            s.pipeline.reset_detector();
                        }
                        tracing::info!(agent = %agent, "agent reset");
                        true
                    }
                    None => false,
                };
                let _ = reply.send(found);
            }
            Command::Swap { monitors, reply } => {
                self.swap(monitors);
                let _ = reply.send(());
            }
        }
    }

    fn swap(&mut self, monitors: Vec<Arc<MonitorDef>>) {
        self.monitors = monitors;
        let names: Vec<Box<str>> = self.agents.keys().cloned().collect();
        for name in names {
            let Some(mut agent) = self.agents.remove(&name) else {
                continue;
            };
            let mut old: Vec<Slot> = std::mem::take(&mut agent.slots);
            let mut slots = Vec::new();
            for m in self.monitors.iter().filter(|m| m.matches(&name)) {
                if let Some(i) = old.iter().position(|s| Arc::ptr_eq(&s.monitor, m)) {
                    slots.push(old.swap_remove(i));
                    continue;
                }
                if let Some(i) = old.iter().position(|s| s.monitor.name == m.name) {
                    let gone = old.swap_remove(i);
                    if gone.view.detector != m.detector.name() {
                        self.forget_series(&name, &gone.view);
                    }
                }
                match self.make_slot(&name, Arc::clone(m)) {
                    Ok(s) => slots.push(s),
                    Err(e) => tracing::error!(agent = %name, error = %e, "cannot build a pipeline"),
                }
            }
            for gone in &old {
                self.forget_series(&name, &gone.view);
            }
            if slots.is_empty() {
                self.view.remove(&name);
                tracing::info!(agent = %name, "no monitor watches this agent any more");
                continue;
            }
            self.view
                .set(&name, slots.iter().map(|s| Arc::clone(&s.view)).collect());
            agent.slots = slots;
            self.agents.insert(name, agent);
        }
        self.metrics.active_agents.set(self.agents.len() as i64);
    }

    pub fn agents(&self) -> usize {
        self.agents.len()
    }
}

/// Scores transitions of one agent on all its monitors.
struct AgentSink<'a> {
    agent: &'a Arc<str>,
    slots: &'a mut Vec<Slot>,
    /// Set on the `step` topic, where `t` must increase.
    order: Option<&'a mut StepOrder>,
    metrics: &'a Metrics,
    alarms: &'a SyncSender<Alarm>,
    log: &'a mut RateLog,
}

impl Sink for AgentSink<'_> {
    fn reject(&mut self, reason: Reason, detail: &dyn std::fmt::Display) {
        self.metrics.reject(reason);
        self.log.warn(reason, self.agent, detail);
    }

    fn transition(&mut self, tr: &TransitionRef<'_>, t: Option<u64>) {
        if let Some(order) = self.order.as_deref_mut() {
            if let (Some(t), Some(last)) = (t, order.last)
                && !order.ended
                && t <= last
            {
                let r = if t == last {
                    Reason::DuplicateT
                } else {
                    Reason::OutOfOrderT
                };
                return self.reject(r, &format_args!("step t={t} after t={last}"));
            }
            if t.is_some() {
                order.last = t;
            }
            order.ended = tr.terminated || tr.truncated;
        }
        let start = Instant::now();
        for i in 0..self.slots.len() {
            let Some(slot) = self.slots.get_mut(i) else {
                break;
            };
            match slot.pipeline.step(tr) {
                Ok(o) => {
                    let v = &slot.view;
                    v.steps.inc();
                    if let Some(t) = t {
                        v.last_t.store(t, Ordering::Relaxed);
                    }
                    if let Some(z) = o.score {
                        v.score.set(z);
                        v.last_score.store(z.to_bits(), Ordering::Relaxed);
                    }
                    if o.suppressed {
                        v.suppressed.inc();
                    }
                    if o.held {
                        v.held.inc();
                    }
                    if o.alarm {
                        v.alarms.inc();
                        let alarm = Alarm::raised(self.agent, v, &o, t);
                        tracing::info!(agent = %alarm.agent, monitor = %alarm.monitor, step = alarm.step, score = alarm.score, "alarm");
                        // Blocks when the writer is behind: alarms are never dropped.
                        if self.alarms.send(alarm).is_err() {
                            tracing::error!("the alarm writer has stopped; alarm not recorded");
                        }
                    }
                }
                Err(e) => {
                    let r = e.reason();
                    self.reject(r, &e);
                }
            }
        }
        self.metrics
            .step_duration
            .0
            .observe(start.elapsed().as_secs_f64());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::Config;
    use crate::daemon::monitor_def;

    fn defs(text: &str) -> Vec<Arc<MonitorDef>> {
        let c = Config::from_toml(text, None, Vec::new()).unwrap();
        monitor_def::load_all(&c.monitors).unwrap()
    }

    const TWO: &str = r#"
[[monitor]]
name = "a"
agents = ["x-*"]
avg_reward = { window = 2, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley" }
[[monitor]]
name = "b"
avg_reward = { window = 3, mu = 0.0, sigma = 1.0 }
detector = { kind = "adwin" }
"#;

    fn engine(max_agents: usize) -> (Engine, Metrics, Arc<AgentsView>) {
        let (metrics, _) = Metrics::new();
        let view = Arc::new(AgentsView::default());
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        std::thread::spawn(move || rx.iter().count());
        let e = Engine::new(
            "envdrift".into(),
            defs(TWO),
            max_agents,
            metrics.clone(),
            Arc::clone(&view),
            tx,
        );
        (e, metrics, view)
    }

    fn step(e: &mut Engine, agent: &str, t: u64) {
        let s = format!(r#"{{"obs":[0.0],"action":[0.0],"reward":0.5,"next_obs":[0.0],"t":{t}}}"#);
        e.handle(&format!("envdrift/{agent}/step"), false, s.as_bytes());
    }

    fn rejected(m: &Metrics, reason: Reason) -> u64 {
        m.rejected
            .get_or_create(&super::super::metrics::Reason {
                reason: reason.as_str().into(),
            })
            .get()
    }

    fn steps(m: &Metrics, agent: &str, monitor: &str) -> u64 {
        m.steps
            .get_or_create(&AgentMonitor {
                agent: agent.into(),
                monitor: monitor.into(),
            })
            .get()
    }

    #[test]
    fn agents_get_the_monitors_their_names_match_up_to_the_limit() {
        let (mut e, m, view) = engine(2);
        step(&mut e, "x-1", 0);
        step(&mut e, "y-1", 0);
        step(&mut e, "z-1", 0);
        assert_eq!(rejected(&m, Reason::UnknownAgentLimit), 1);
        assert_eq!(e.agents(), 2);
        let j = view.json();
        assert_eq!(j[0].agent, "x-1");
        assert_eq!(j[0].monitors.len(), 2);
        assert_eq!(j[1].monitors.len(), 1);
        assert_eq!(j[1].monitors[0].monitor, "b");
        step(&mut e, "x-1", 0);
        assert_eq!(rejected(&m, Reason::DuplicateT), 1);
        assert_eq!(steps(&m, "x-1", "a"), 1);
    }

    #[test]
    fn swap_keeps_unchanged_pipelines_and_drops_what_is_gone() {
        let (mut e, m, view) = engine(10);
        for t in 0..3 {
            step(&mut e, "x-1", t);
            step(&mut e, "y-1", t);
        }
        // Keep "b" as it is; drop "a".
        let b = e.monitors.iter().find(|d| d.name == "b").cloned().unwrap();
        let (reply, _rx) = tokio::sync::oneshot::channel();
        e.command(Command::Swap {
            monitors: vec![Arc::clone(&b)],
            reply,
        });
        let j = view.json();
        assert_eq!(j.len(), 2);
        assert!(j.iter().all(|a| a.monitors.len() == 1));
        // "b" kept its pipeline: its window (3) is already full, so the next step scores.
        assert!(j[0].monitors[0].last_score.is_some());
        step(&mut e, "x-1", 3);
        assert_eq!(steps(&m, "x-1", "b"), 4);
        // Nothing watches anyone: every agent goes.
        let only_z = defs(&TWO.replace("agents = [\"x-*\"]", "agents = [\"z-*\"]"))
            .into_iter()
            .filter(|d| d.name == "a")
            .collect();
        let (reply, _rx) = tokio::sync::oneshot::channel();
        e.command(Command::Swap {
            monitors: only_z,
            reply,
        });
        assert_eq!(e.agents(), 0);
        assert!(view.is_empty());
        let (reply, rx) = tokio::sync::oneshot::channel();
        e.command(Command::Reset {
            agent: "x-1".into(),
            reply,
        });
        assert_eq!(rx.blocking_recv(), Ok(false));
    }
}
