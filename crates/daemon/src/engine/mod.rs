//! The processing engine: one entry per agent (joiner plus one pipeline per matching
//! monitor), fed decoded messages by the processing thread. Every metric handle an agent needs
//! is resolved when it appears, so a step only bumps atomics. Alarms, and the incidents they
//! open and that resolve (`crate::outlet::incidents`), leave through a channel to the alarm writer.
//!
//! What bounds it (`[limits]`, docs/operations.md): at most `max_agents` agents; a name gets
//! a slot only with its first valid message, so junk under many names takes none; an agent
//! silent for `agent_idle_timeout` is evicted with its metric series; vectors are checked
//! against the models' sizes (or `max_dimension`) before anything is buffered, so an agent
//! holds a few model-sized vectors however large its messages were.
//!
//! Checkpoints: [`Engine::checkpoint`] exports every slot's pipeline state, and
//! [`Engine::restore`] takes a checkpoint back at start (`daemon/checkpoint.rs`).

pub mod checkpoint;
pub mod incidents;
mod limits;
pub mod monitor_def;
mod restore;
mod scoring;

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::time::{Duration, Instant};

use crate::engine::monitor_def::MonitorDef;
use crate::ingest::fleet::Fleet;
use crate::ingest::join::Joiner;
use crate::metrics::{AgentMonitor, AgentMonitorDetector, Metrics};
use crate::ratelog::RateLog;
use crate::record::{Carried, How, Incident, Record};
use crate::view::{AgentsView, NONE, SlotView};
use envdrift_core::data::TransitionRef;
use envdrift_core::detect::DetectorError;
use envdrift_core::monitor::Pipeline;
use envdrift_core::wire::{self, Reason, Sink, StepMeta, Topic};
use incidents::SlotIncidents;
use limits::Dims;
pub use limits::EngineLimits;
use restore::carry_over;
use scoring::{AgentSink, RunScratch};

/// A request from the HTTP side or a reload, answered on a oneshot channel.
#[derive(Debug)]
pub enum Command {
    /// Fresh detectors and monitors for one agent; answers whether the agent exists.
    Reset {
        agent: String,
        reply: tokio::sync::oneshot::Sender<bool>,
    },
    /// A new set of monitors (after reload). Agents keep the pipelines of monitors that did
    /// not change (same `Arc`); a monitor that changed gets new pipelines, which carry the
    /// old ones' state over when the model, detector and options are the same.
    Swap {
        monitors: Vec<Arc<MonitorDef>>,
        reply: tokio::sync::oneshot::Sender<()>,
    },
    /// Ends incident `id` of `agent` and `monitor` (the operator's resolve); answers with the
    /// resolved record, or `None` when that incident is not open.
    ResolveIncident {
        agent: String,
        monitor: String,
        id: u64,
        reply: tokio::sync::oneshot::Sender<Option<Incident>>,
    },
}

struct Slot {
    monitor: Arc<MonitorDef>,
    pipeline: Pipeline,
    view: Arc<SlotView>,
    incidents: SlotIncidents,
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
    dims: Dims,
    last_seen: Instant,
    slots: Vec<Slot>,
}

pub struct Engine {
    prefix: String,
    monitors: Vec<Arc<MonitorDef>>,
    agents: HashMap<Box<str>, Agent>,
    limits: EngineLimits,
    metrics: Metrics,
    view: Arc<AgentsView>,
    alarms: crate::record::outbox::Tx,
    log: RateLog,
    /// The binary decoder's floats.
    scratch: Vec<f64>,
    /// Scoring runs of steps together: one set of buffers for every agent's pipelines.
    runs: RunScratch,
    /// In a fleet: who owns which agent, and the membership epoch the agents were last
    /// checked against.
    fleet: Option<Arc<Fleet>>,
    fleet_epoch: u64,
    /// The id the next incident gets.
    next_incident: u64,
    /// Open incidents whose agent has no slot now (after a restart, until it sends again),
    /// by agent and monitor, with the time they began to wait.
    waiting: HashMap<(Box<str>, Box<str>), (Carried, Instant)>,
}

/// Judges a new name's first message without giving it a slot: it earns one only if some
/// transition, state or action in it is usable. Rejections are kept to be counted if it is
/// refused (and dropped if it is admitted, since the message is then processed for real).
#[derive(Default)]
struct Probe {
    dims: Option<Dims>,
    usable: bool,
    rejected: Vec<Reason>,
    first: Option<String>,
}

impl Sink for Probe {
    fn transition(&mut self, tr: &TransitionRef<'_>, _meta: StepMeta) {
        match self.dims.map_or(Ok(()), |d| d.transition(tr)) {
            Ok(()) => self.usable = true,
            Err(m) => self.reject(Reason::WrongDimension, &m),
        }
    }

    fn reject(&mut self, reason: Reason, detail: &dyn std::fmt::Display) {
        if self.first.is_none() {
            self.first = Some(format!("{reason}: {detail}"));
        }
        self.rejected.push(reason);
    }
}

impl Engine {
    pub fn new(
        prefix: String,
        monitors: Vec<Arc<MonitorDef>>,
        limits: EngineLimits,
        metrics: Metrics,
        view: Arc<AgentsView>,
        alarms: crate::record::outbox::Tx,
    ) -> Self {
        Self {
            prefix,
            monitors,
            agents: HashMap::new(),
            limits,
            metrics,
            view,
            alarms,
            log: RateLog::new(Duration::from_secs(1)),
            scratch: Vec::new(),
            runs: RunScratch::default(),
            fleet: None,
            fleet_epoch: 0,
            next_incident: 0,
            waiting: HashMap::new(),
        }
    }

    /// Watches only the agents `fleet` gives this daemon.
    pub fn with_fleet(mut self, fleet: Option<Arc<Fleet>>) -> Self {
        self.fleet_epoch = fleet.as_ref().map_or(0, |f| f.epoch());
        self.fleet = fleet;
        self
    }

    /// After a membership change, hands over the agents another member now owns: their
    /// slots and series go here, and the new owner starts them fresh (and says so).
    pub fn check_fleet(&mut self) {
        let Some(fleet) = self.fleet.clone() else {
            return;
        };
        let epoch = fleet.epoch();
        if epoch == self.fleet_epoch {
            return;
        }
        self.fleet_epoch = epoch;
        let moved: Vec<Box<str>> = self
            .agents
            .keys()
            .filter(|a| !fleet.owns(a))
            .cloned()
            .collect();
        for name in &moved {
            // Its new owner opens an incident of its own if the drift goes on.
            if !self.remove_agent(name) {
                continue;
            }
            self.metrics.fleet_released.inc();
            let to = fleet.owner(name).unwrap_or_default();
            tracing::info!(agent = %name, to = %to, "agent handed to another fleet member");
        }
        if !moved.is_empty() {
            self.metrics.active_agents.set(self.agents.len() as i64);
        }
    }

    /// Takes over the incidents the alarm log left open: each waits for its agent's next
    /// message (then goes on in its slot), at most `agent_idle_timeout` from `now`; one whose
    /// monitor is no longer configured is resolved (`gone`) at once. New incidents are
    /// numbered from `next_id`.
    pub fn restore_incidents(&mut self, open: Vec<Incident>, next_id: u64, now: Instant) {
        self.next_incident = self.next_incident.max(next_id);
        for i in open {
            let c = Carried::from_record(&i);
            if self.monitors.iter().any(|m| m.name == i.monitor) {
                let key = (Box::from(i.agent.as_str()), Box::from(i.monitor.as_str()));
                self.waiting.insert(key, (c, now));
            } else {
                tracing::info!(incident = i.id, monitor = %i.monitor, "incident of a monitor no longer configured: resolved");
                self.emit(Record::Incident(c.resolve(How::Gone)));
            }
        }
    }

    /// Hands a record to the alarm writer; blocks when it is behind (never dropped).
    fn emit(&self, r: Record) {
        if crate::record::outbox::send(&self.alarms, r, &self.metrics.alarm_queue_full).is_err() {
            tracing::error!("the alarm writer has stopped; record not logged");
        }
    }

    fn reject(&mut self, reason: Reason, agent: &str, detail: &dyn std::fmt::Display) {
        self.metrics.reject(reason);
        self.log.warn(reason, agent, detail);
    }

    /// Processes one message: `key` is its key expression, `binary` whether its encoding is
    /// the binary step batch.
    pub fn handle(&mut self, key: &str, binary: bool, payload: &[u8]) {
        self.handle_at(key, binary, payload, Instant::now());
    }

    /// [`Engine::handle`] with the time it counts as the agent's last message.
    pub fn handle_at(&mut self, key: &str, binary: bool, payload: &[u8], now: Instant) {
        let (agent, topic) = match wire::parse_key(key, &self.prefix) {
            Ok(x) => x,
            Err(r) => return self.reject(r, "", &format_args!("key `{key}`")),
        };
        if matches!(topic, Topic::Alarm | Topic::Incident) {
            return;
        }
        self.check_fleet();
        let known = self.agents.contains_key(agent);
        if !known && !self.admit_owned(agent) {
            return;
        }
        if !known && !self.admit(agent, topic, binary, payload, now) {
            return;
        }
        let Some(a) = self.agents.get_mut(agent) else {
            return;
        };
        a.last_seen = now;
        let dims = a.dims;
        let mut sink = AgentSink {
            agent: &a.name,
            slots: &mut a.slots,
            dims,
            order: None,
            metrics: &self.metrics,
            alarms: &self.alarms,
            next_incident: &mut self.next_incident,
            log: &mut self.log,
            runs: &mut self.runs,
            view: &self.view,
        };
        match topic {
            Topic::State => match wire::decode_state(payload) {
                Ok(msg) => match dims.obs(msg.obs.len()) {
                    Ok(()) => a.joiner.on_state(&msg, &mut sink),
                    Err(m) => sink.reject(Reason::WrongDimension, &format_args!("state: {m}")),
                },
                Err((r, m)) => sink.reject(r, &m),
            },
            Topic::Action => match wire::decode_action(payload) {
                Ok(msg) => match dims.action(msg.action.len()) {
                    Ok(()) => a.joiner.on_action(&msg, &mut sink),
                    Err(m) => sink.reject(Reason::WrongDimension, &m),
                },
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
            Topic::Alarm | Topic::Incident => {}
        }
    }

    /// Gives a new name a slot if a monitor watches it, its message is usable and the limit
    /// allows; otherwise counts why not and keeps nothing of it.
    fn admit_owned(&mut self, name: &str) -> bool {
        match &self.fleet {
            Some(f) if !f.owns(name) => {
                // Queued before a membership change gave the agent to another member.
                self.metrics.fleet_skipped.inc();
                false
            }
            _ => true,
        }
    }

    fn admit(
        &mut self,
        name: &str,
        topic: Topic,
        binary: bool,
        payload: &[u8],
        now: Instant,
    ) -> bool {
        let monitors: Vec<Arc<MonitorDef>> = self
            .monitors
            .iter()
            .filter(|m| m.matches(name))
            .cloned()
            .collect();
        if monitors.is_empty() {
            let detail = "no monitor's `agents` pattern matches";
            self.view.refused(name, Reason::NoMonitor, &detail);
            self.reject(Reason::NoMonitor, name, &detail);
            return false;
        }
        let dims = Dims::of(&monitors, self.limits.max_dimension);
        let mut probe = Probe {
            dims: Some(dims),
            ..Probe::default()
        };
        match topic {
            Topic::State => match wire::decode_state(payload) {
                Ok(msg) => match dims.obs(msg.obs.len()) {
                    Ok(()) => probe.usable = true,
                    Err(m) => probe.reject(Reason::WrongDimension, &format_args!("state: {m}")),
                },
                Err((r, m)) => probe.reject(r, &m),
            },
            Topic::Action => match wire::decode_action(payload) {
                Ok(msg) => match dims.action(msg.action.len()) {
                    Ok(()) => probe.usable = true,
                    Err(m) => probe.reject(Reason::WrongDimension, &m),
                },
                Err((r, m)) => probe.reject(r, &m),
            },
            Topic::Step if binary => {
                wire::decode_binary_steps(payload, &mut self.scratch, &mut probe);
            }
            Topic::Step => wire::decode_json_steps(payload, &mut probe),
            Topic::Alarm | Topic::Incident => return false,
        }
        if !probe.usable {
            for r in &probe.rejected {
                self.metrics.reject(*r);
            }
            if let (Some(r), Some(first)) = (probe.rejected.first(), &probe.first) {
                self.view.refused(name, *r, first);
                self.log.warn(
                    *r,
                    name,
                    &format_args!(
                        "{first} (no slot: an agent gets one with its first usable message)"
                    ),
                );
            }
            return false;
        }
        if self.agents.len() >= self.limits.max_agents {
            let max = self.limits.max_agents;
            let detail = format!("already watching limits.max_agents = {max} agents");
            self.view.refused(name, Reason::UnknownAgentLimit, &detail);
            self.reject(Reason::UnknownAgentLimit, name, &detail);
            return false;
        }
        self.add_agent(name, monitors, dims, now);
        true
    }

    /// Registers a new agent with its monitors' pipelines.
    fn add_agent(&mut self, name: &str, monitors: Vec<Arc<MonitorDef>>, dims: Dims, now: Instant) {
        let name: Arc<str> = Arc::from(name);
        let mut slots = Vec::with_capacity(monitors.len());
        for m in monitors {
            match self.make_slot(&name, m) {
                Ok(mut s) => {
                    let key = (Box::from(&*name), Box::from(s.monitor.name.as_str()));
                    if let Some((c, _)) = self.waiting.remove(&key) {
                        s.incidents.restore(c);
                    }
                    slots.push(s)
                }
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
                dims,
                last_seen: now,
                slots,
            },
        );
        self.metrics.active_agents.set(self.agents.len() as i64);
        match &self.fleet {
            Some(f) => {
                tracing::info!(agent = %name, fleet = %f.name(), "watching an agent, with fresh detectors (detector state does not move between fleet members)")
            }
            None => tracing::info!(agent = %name, "watching a new agent"),
        }
    }

    /// Evicts every agent that has sent nothing for `agent_idle_timeout`: its slot, its
    /// `/agents` entry and its metric series go. Returns how many went.
    pub fn evict_idle(&mut self, now: Instant) -> usize {
        let timeout = self.limits.idle_timeout;
        let idle: Vec<Box<str>> = self
            .agents
            .iter()
            .filter(|(_, a)| now.saturating_duration_since(a.last_seen) >= timeout)
            .map(|(k, _)| k.clone())
            .collect();
        for name in &idle {
            if !self.remove_agent(name) {
                continue;
            }
            self.metrics.evicted_agents.inc();
            tracing::info!(agent = %name, idle = %humantime::format_duration(timeout), "agent evicted after its idle timeout");
        }
        if !idle.is_empty() {
            self.metrics.active_agents.set(self.agents.len() as i64);
        }
        let expired: Vec<_> = self
            .waiting
            .iter()
            .filter(|(_, (_, since))| now.saturating_duration_since(*since) >= timeout)
            .map(|(k, _)| k.clone())
            .collect();
        for k in expired {
            if let Some((c, _)) = self.waiting.remove(&k) {
                tracing::info!(incident = c.meta.id, agent = %c.meta.agent, "the agent of an open incident did not come back: resolved");
                self.emit(Record::Incident(c.resolve(How::Gone)));
            }
        }
        idle.len()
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
            detector_params: monitor.choice.describe(),
            detector_origin: monitor.choice.origin.name(),
            false_alarm_every: match monitor.choice.origin {
                envdrift_core::calibrate::ParamOrigin::Calibrated { budget } => Some(budget),
                _ => None,
            },
            model_id: monitor.model.id.clone(),
            steps: self.metrics.steps.get_or_create_owned(&am),
            alarms: self.metrics.alarms.get_or_create_owned(&amd),
            suppressed: self.metrics.suppressed.get_or_create_owned(&am),
            held: self.metrics.held.get_or_create_owned(&am),
            score: self.metrics.score.get_or_create_owned(&am),
            last_score: AtomicU64::new(NONE),
            last_t: AtomicU64::new(NONE),
            restored: AtomicBool::new(false),
            pipeline_steps: AtomicU64::new(0),
        });
        Ok(Slot {
            incidents: SlotIncidents::new(monitor.config.incidents),
            monitor,
            pipeline,
            view,
        })
    }

    /// Stops watching an agent (evicted, or handed to another fleet member): its open
    /// incidents resolve as gone, and its metric series and `/agents` entry go. Returns
    /// whether it was watched.
    fn remove_agent(&mut self, name: &str) -> bool {
        let Some(mut agent) = self.agents.remove(name) else {
            return false;
        };
        for s in &mut agent.slots {
            if let Some(r) = s.incidents.resolve(How::Gone) {
                self.emit(Record::Incident(r));
            }
        }
        for s in &agent.slots {
            self.forget_series(name, &s.view);
        }
        self.view.remove(name);
        true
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
            Command::ResolveIncident {
                agent,
                monitor,
                id,
                reply,
            } => {
                let _ = reply.send(self.resolve_incident(&agent, &monitor, id));
            }
        }
    }

    fn resolve_incident(&mut self, agent: &str, monitor: &str, id: u64) -> Option<Incident> {
        let in_slot = self
            .agents
            .get_mut(agent)
            .and_then(|a| a.slots.iter_mut().find(|s| s.monitor.name == monitor))
            .filter(|s| s.incidents.id() == Some(id));
        let record = match in_slot {
            Some(s) => s.incidents.resolve(How::Api),
            None => {
                let key = (Box::from(agent), Box::from(monitor));
                match self.waiting.get(&key) {
                    Some((c, _)) if c.meta.id == id => {
                        self.waiting.remove(&key).map(|(c, _)| c.resolve(How::Api))
                    }
                    _ => None,
                }
            }
        }?;
        self.emit(Record::Incident(record.clone()));
        Some(record)
    }

    fn swap(&mut self, monitors: Vec<Arc<MonitorDef>>) {
        self.monitors = monitors;
        let removed: Vec<_> = self
            .waiting
            .keys()
            .filter(|(_, m)| !self.monitors.iter().any(|d| *d.name == **m))
            .cloned()
            .collect();
        for k in removed {
            if let Some((c, _)) = self.waiting.remove(&k) {
                self.emit(Record::Incident(c.resolve(How::Gone)));
            }
        }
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
                let mut before = None;
                let mut carried = None;
                if let Some(i) = old.iter().position(|s| s.monitor.name == m.name) {
                    let mut gone = old.swap_remove(i);
                    if gone.view.detector != m.detector.name() {
                        self.forget_series(&name, &gone.view);
                    }
                    // The monitor's new pipelines go on with its open incident.
                    carried = gone.incidents.take();
                    before = Some(gone);
                }
                match self.make_slot(&name, Arc::clone(m)) {
                    Ok(mut s) => {
                        if let Some(gone) = before {
                            carry_over(&name, &gone, &mut s);
                        }
                        if let Some(c) = carried {
                            s.incidents.restore(c);
                        }
                        slots.push(s);
                    }
                    Err(e) => tracing::error!(agent = %name, error = %e, "cannot build a pipeline"),
                }
            }
            for gone in &mut old {
                if let Some(r) = gone.incidents.resolve(How::Gone) {
                    self.emit(Record::Incident(r));
                }
                self.forget_series(&name, &gone.view);
            }
            if slots.is_empty() {
                self.view.remove(&name);
                tracing::info!(agent = %name, "no monitor watches this agent any more");
                continue;
            }
            self.view
                .set(&name, slots.iter().map(|s| Arc::clone(&s.view)).collect());
            let monitors: Vec<Arc<MonitorDef>> =
                slots.iter().map(|s| Arc::clone(&s.monitor)).collect();
            agent.dims = Dims::of(&monitors, self.limits.max_dimension);
            agent.slots = slots;
            self.agents.insert(name, agent);
        }
        self.metrics.active_agents.set(self.agents.len() as i64);
    }

    pub fn agents(&self) -> usize {
        self.agents.len()
    }

    /// Reports the ingest queue's bytes (sampled by the processing loop).
    pub fn set_queued_bytes(&self, bytes: usize) {
        self.metrics
            .ingest_queue_bytes
            .set(i64::try_from(bytes).unwrap_or(i64::MAX));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::engine::monitor_def;
    use crate::record::Alarm;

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

    fn limits(max_agents: usize) -> EngineLimits {
        EngineLimits {
            max_agents,
            max_dimension: 8,
            idle_timeout: Duration::from_secs(60),
        }
    }

    fn engine(max_agents: usize) -> (Engine, Metrics, Arc<AgentsView>) {
        let (metrics, _) = Metrics::new();
        let view = Arc::new(AgentsView::default());
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        std::thread::spawn(move || rx.iter().count());
        let e = Engine::new(
            "envdrift".into(),
            defs(TWO),
            limits(max_agents),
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
            .get_or_create(&crate::metrics::Reason {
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

    /// The alarms (monitor, step, score) and rejections of an engine with a GPAction and an
    /// AveStepRew monitor fed `input` in binary batches of `batch`.
    fn run_batched(
        model: &std::path::Path,
        input: &[envdrift_core::data::Transition],
        batch: usize,
    ) -> (Vec<(String, u64, f64)>, u64, [u64; 2]) {
        let text = format!(
            r#"
[[monitor]]
name = "gp"
model = "{}"
detector = {{ kind = "page-hinkley", threshold = 5.0 }}
[[monitor]]
name = "reward"
avg_reward = {{ window = 3, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "page-hinkley", threshold = 5.0 }}
"#,
            model.display()
        );
        let (metrics, _) = Metrics::new();
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        let collect = std::thread::spawn(move || {
            rx.iter()
                .filter_map(|r: crate::record::outbox::Queued| match r.record {
                    Record::Alarm(a) => Some((a.monitor, a.step, a.score)),
                    Record::Incident(_) => None,
                })
                .collect::<Vec<_>>()
        });
        let mut e = Engine::new(
            "envdrift".into(),
            defs(&text),
            limits(4),
            metrics.clone(),
            Arc::new(AgentsView::default()),
            tx,
        );
        for chunk in input.chunks(batch) {
            let bytes = wire::encode_binary_steps(chunk).unwrap();
            e.handle("envdrift/x-1/step", true, &bytes);
        }
        drop(e);
        let mut alarms = collect.join().unwrap();
        alarms.sort_by(|a, b| (&a.0, a.1).cmp(&(&b.0, b.1)));
        let rejected =
            rejected(&metrics, Reason::NonFinite) + rejected(&metrics, Reason::DuplicateT);
        let counts = [
            steps(&metrics, "x-1", "gp"),
            steps(&metrics, "x-1", "reward"),
        ];
        (alarms, rejected, counts)
    }

    #[test]
    fn a_batch_is_scored_as_its_steps_one_message_each() {
        use envdrift_core::data::Transition;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gp.envdrift");
        // Ten observations: twenty GP features, so the runs take the batched prediction.
        envdrift_core::model::synthetic_snapshot(
            envdrift_core::model::MonitorKind::GpAction,
            10,
            1,
            20,
            3,
        )
        .unwrap()
        .save(&path)
        .unwrap();
        // 400 steps in episodes of 50; from step 200 the action no longer follows the
        // dynamics and the reward drops (alarms on both monitors); a NaN and a repeated `t`
        // inside batches are rejected as they are one at a time.
        let mut x = 0.37f64;
        let mut next = || {
            x = (x * 3.9 * (1.0 - x)).clamp(1e-6, 1.0 - 1e-6);
            x - 0.5
        };
        let mut steps = Vec::new();
        for i in 0..400u64 {
            let obs: Vec<f64> = (0..10).map(|_| next()).collect();
            let next_obs: Vec<f64> = obs.iter().map(|o| o + 0.1 * next()).collect();
            let drift = if i >= 200 { 2.0 } else { 0.0 };
            let mut action = vec![next() + drift];
            if i == 77 {
                action[0] = f64::NAN;
            }
            let t = if i == 130 { i - 1 } else { i };
            steps.push(Transition {
                obs,
                action,
                reward: -drift + 0.1 * next(),
                next_obs,
                terminated: false,
                truncated: i % 50 == 49,
                t: Some(t),
                episode_start: i % 50 == 0,
                agent: None,
            });
        }
        let (one, one_rejected, one_steps) = run_batched(&path, &steps, 1);
        let (many, many_rejected, many_steps) = run_batched(&path, &steps, 100);
        assert_eq!((many_rejected, many_steps), (one_rejected, one_steps));
        assert_eq!(one_rejected, 2);
        assert_eq!(one_steps, [398, 398]);
        for monitor in ["gp", "reward"] {
            assert!(
                one.iter().any(|a| a.0 == monitor),
                "no {monitor} alarm: {one:?}"
            );
        }
        assert_eq!(many.len(), one.len(), "{many:?} vs {one:?}");
        for (m, o) in many.iter().zip(&one) {
            assert_eq!((&m.0, m.1), (&o.0, o.1));
            assert!(
                (m.2 - o.2).abs() <= 1e-9 * o.2.abs().max(1.0),
                "{m:?} vs {o:?}"
            );
        }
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

    #[test]
    fn junk_under_many_names_takes_no_slot() {
        let (mut e, m, view) = engine(2);
        for i in 0..60 {
            let key = format!("envdrift/x-junk{i}/step");
            e.handle(&key, false, b"{not json");
            e.handle(&key, true, b"EDS1 short");
            // Valid JSON, but vectors longer than limits.max_dimension (8 here).
            let long = format!(
                r#"{{"t":0,"obs":[{}],"episode_start":true}}"#,
                ["0"; 9].join(",")
            );
            e.handle(&format!("envdrift/x-junk{i}/state"), false, long.as_bytes());
            e.handle(
                &format!("envdrift/x-junk{i}/action"),
                false,
                br#"{"t":0,"action":[]}"#,
            );
        }
        assert_eq!(e.agents(), 0);
        assert!(view.is_empty());
        assert_eq!(rejected(&m, Reason::MalformedJson), 120);
        assert_eq!(rejected(&m, Reason::MalformedBinary), 60);
        assert_eq!(rejected(&m, Reason::WrongDimension), 60);
        assert_eq!(rejected(&m, Reason::UnknownAgentLimit), 0);
        // Real agents still get in, and their steps are scored.
        for t in 0..5 {
            step(&mut e, "x-real", t);
            step(&mut e, "y-real", t);
        }
        assert_eq!(e.agents(), 2);
        assert_eq!(steps(&m, "x-real", "a"), 5);
        assert_eq!(steps(&m, "y-real", "b"), 5);
        // A batch with one usable step among bad ones admits, and each bad one counts once.
        let (mut e, m, _) = engine(2);
        let batch = r#"[{"obs":[0.0,1.0],"action":[0.0],"reward":1.0,"next_obs":[0.0]},
            {"obs":[0.0],"action":[0.0],"reward":1.0,"next_obs":[0.0],"t":0}]"#;
        e.handle("envdrift/x-1/step", false, batch.as_bytes());
        assert_eq!(e.agents(), 1);
        assert_eq!(rejected(&m, Reason::WrongDimension), 1);
        assert_eq!(steps(&m, "x-1", "a"), 1);
    }

    #[test]
    fn idle_agents_are_evicted_with_their_series() {
        let (mut e, m, view) = engine(1);
        let t0 = Instant::now();
        let s = r#"{"obs":[0.0],"action":[0.0],"reward":0.5,"next_obs":[0.0],"t":0}"#;
        e.handle_at("envdrift/y-1/step", false, s.as_bytes(), t0);
        assert_eq!(e.agents(), 1);
        // The slot is taken: another agent is refused until y-1 goes.
        e.handle_at("envdrift/y-2/step", false, s.as_bytes(), t0);
        assert_eq!(rejected(&m, Reason::UnknownAgentLimit), 1);
        assert_eq!(e.evict_idle(t0 + Duration::from_secs(59)), 0);
        assert_eq!(e.evict_idle(t0 + Duration::from_secs(60)), 1);
        assert_eq!(e.agents(), 0);
        assert!(view.is_empty());
        assert_eq!(m.evicted_agents.get(), 1);
        let am = AgentMonitor {
            agent: "y-1".into(),
            monitor: "b".into(),
        };
        assert!(m.steps.get(&am).is_none(), "its series went with it");
        e.handle_at("envdrift/y-2/step", false, s.as_bytes(), t0);
        assert_eq!(e.agents(), 1);
        assert_eq!(steps(&m, "y-2", "b"), 1);
    }

    /// One drift of a running agent: its alarms carry one incident id, one firing record;
    /// an operator's resolve needs the right id; eviction resolves what is open as gone.
    #[test]
    fn an_agents_incidents_open_once_and_go_with_it() {
        let one = r#"
[[monitor]]
name = "r"
avg_reward = { window = 2, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 5.0 }
options = { alarm_holdoff = 0 }
"#;
        let (metrics, _) = Metrics::new();
        let (tx, rx) = std::sync::mpsc::sync_channel(1024);
        let mut e = Engine::new(
            "envdrift".into(),
            defs(one),
            limits(4),
            metrics,
            Arc::new(AgentsView::default()),
            tx,
        );
        let t0 = Instant::now();
        e.restore_incidents(Vec::new(), 5, t0);
        for t in 0..200u64 {
            let reward = if t < 100 {
                0.0
            } else {
                (100.0 - t as f64) * 0.5
            };
            let s = format!(
                r#"{{"obs":[0.0],"action":[0.0],"reward":{reward},"next_obs":[0.0],"t":{t}}}"#
            );
            e.handle_at("envdrift/y-1/step", false, s.as_bytes(), t0);
        }
        let records: Vec<Record> = rx.try_iter().map(|q| q.record).collect();
        let alarms: Vec<&Alarm> = records
            .iter()
            .filter_map(|r| match r {
                Record::Alarm(a) => Some(a),
                Record::Incident(_) => None,
            })
            .collect();
        let incidents: Vec<&Incident> = records
            .iter()
            .filter_map(|r| match r {
                Record::Incident(i) => Some(i),
                Record::Alarm(_) => None,
            })
            .collect();
        assert!(alarms.len() > 2, "{records:?}");
        assert!(alarms.iter().all(|a| a.incident == Some(5)));
        assert_eq!(incidents.len(), 1);
        assert!(
            matches!(records[1], Record::Incident(_)),
            "the alarm goes first"
        );
        let resolve = |e: &mut Engine, id| {
            let (reply, rx) = tokio::sync::oneshot::channel();
            e.command(Command::ResolveIncident {
                agent: "y-1".into(),
                monitor: "r".into(),
                id,
                reply,
            });
            rx.blocking_recv().unwrap()
        };
        assert_eq!(resolve(&mut e, 4), None);
        assert!(rx.try_recv().is_err());
        assert_eq!(e.evict_idle(t0 + Duration::from_secs(60)), 1);
        let Ok(Record::Incident(gone)) = rx.try_recv().map(|q| q.record) else {
            panic!("no record on eviction");
        };
        assert_eq!(
            (gone.id, gone.how, gone.count),
            (5, Some(How::Gone), alarms.len() as u64)
        );
        assert_eq!(resolve(&mut e, 5), None, "resolved once");
    }

    /// Incidents the log left open: one of a monitor no longer configured ends at once, one
    /// whose monitor a reload removes ends then, one whose agent comes back goes on with it.
    #[test]
    fn incidents_left_open_by_the_log_go_on_or_end_as_gone() {
        let (metrics, _) = Metrics::new();
        let (tx, rx) = std::sync::mpsc::sync_channel(1024);
        let mut e = Engine::new(
            "envdrift".into(),
            defs(TWO),
            limits(4),
            metrics,
            Arc::new(AgentsView::default()),
            tx,
        );
        let mut ledger = crate::outlet::incidents::Ledger::new(10);
        let open = [
            (3, "x-1", "a"),
            (4, "x-1", "b"),
            (5, "x-2", "old"),
            (6, "x-3", "a"),
        ];
        for (id, agent, monitor) in open {
            let (time, ms) = crate::record::now();
            ledger.alarm(&Alarm {
                seq: id,
                agent: agent.into(),
                monitor: monitor.into(),
                kind: "avg-reward-2".into(),
                detector: "adwin".into(),
                model_id: "m".into(),
                step: 10,
                t: Some(10),
                score: -4.0,
                raw_score: -4.0,
                time,
                time_unix_ms: ms,
                incident: Some(id),
                attribution: None,
            });
        }
        e.restore_incidents(ledger.open(), ledger.next_id(), Instant::now());
        let gone = |rx: &std::sync::mpsc::Receiver<crate::record::outbox::Queued>| -> Vec<u64> {
            rx.try_iter()
                .filter_map(|r| match r.record {
                    Record::Incident(i) if i.how == Some(How::Gone) => Some(i.id),
                    _ => None,
                })
                .collect()
        };
        assert_eq!(gone(&rx), vec![5], "monitor `old` is not configured");
        // x-1 comes back: both its incidents go on in its slots, and its next alarm on `a`
        // would be counted into 3 (no new incident is numbered below 7).
        step(&mut e, "x-1", 0);
        let a = &e.agents["x-1"].slots;
        let ids: Vec<Option<u64>> = a.iter().map(|s| s.incidents.id()).collect();
        assert_eq!(ids, vec![Some(3), Some(4)]);
        assert_eq!(e.next_incident, 7);
        // A reload without `a`: x-1's incident on it ends as gone, and so does x-3's, which
        // still waits for its agent; x-1's on `b` goes on.
        let b = e.monitors.iter().find(|d| d.name == "b").cloned().unwrap();
        let (reply, _rx) = tokio::sync::oneshot::channel();
        e.command(Command::Swap {
            monitors: vec![b],
            reply,
        });
        let mut ended = gone(&rx);
        ended.sort_unstable();
        assert_eq!(ended, vec![3, 6]);
        assert_eq!(e.agents["x-1"].slots[0].incidents.id(), Some(4));
        assert!(e.waiting.is_empty());
    }

    #[test]
    fn a_t_that_goes_back_with_episode_start_is_a_new_run() {
        let (mut e, m, _) = engine(2);
        for t in 0..4 {
            step(&mut e, "y-1", t);
        }
        // A restarted publisher without the flag: out of order, as before.
        step(&mut e, "y-1", 0);
        assert_eq!(rejected(&m, Reason::OutOfOrderT), 1);
        let first = r#"{"obs":[0.0],"action":[0.0],"reward":0.5,"next_obs":[0.0],"t":0,"episode_start":true}"#;
        e.handle("envdrift/y-1/step", false, first.as_bytes());
        for t in 1..4 {
            step(&mut e, "y-1", t);
        }
        assert_eq!(m.publisher_restarts.get(), 1);
        assert_eq!(rejected(&m, Reason::OutOfOrderT), 1);
        assert_eq!(rejected(&m, Reason::DuplicateT), 0);
        assert_eq!(steps(&m, "y-1", "b"), 8);
        // The binary batch carries the flag as bit 2.
        let mut tr = envdrift_core::data::Transition {
            obs: vec![0.0],
            action: vec![0.0],
            reward: 0.5,
            next_obs: vec![0.0],
            terminated: false,
            truncated: false,
            agent: None,
            t: Some(0),
            episode_start: true,
        };
        let bytes = wire::encode_binary_steps(std::slice::from_ref(&tr)).unwrap();
        e.handle("envdrift/y-1/step", true, &bytes);
        assert_eq!(m.publisher_restarts.get(), 2);
        tr.episode_start = false;
        let bytes = wire::encode_binary_steps(std::slice::from_ref(&tr)).unwrap();
        e.handle("envdrift/y-1/step", true, &bytes);
        assert_eq!(rejected(&m, Reason::DuplicateT), 1);
        assert_eq!(steps(&m, "y-1", "b"), 9);
    }
}
