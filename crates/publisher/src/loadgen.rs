//! Load for a daemon: N simulated agents (each a [`Rollout`] with its own seed, optionally
//! drifting at step K), paced to an aggregate rate or as fast as the sender goes, for a fixed
//! time (then, in the batching modes, until each agent's last batch is full). Reports what it
//! put, and, when asked, the alarms that came back and the time from the publication of the
//! step an alarm names to the alarm's arrival.
//!
//! One task publishes for all agents, round-robin, so the offered load is what one sender
//! process produces; the daemon's own counters (`envdrift_steps_total`) say what it processed.

use std::collections::{HashMap, VecDeque};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::Serialize;

use super::{AgentError, AgentPublisher, PublishMode, SendStats, zerr};
use envdrift_core::wire::{self, Topic};
use envdrift_offline::sim::{EnvParams, Rollout};

/// Put times kept per agent to match alarms against; an alarm for an older step counts as
/// unmatched (alarms normally arrive within milliseconds).
const PUT_HISTORY: usize = 1024;

#[derive(Debug, Clone)]
pub struct LoadgenConfig {
    pub agents: usize,
    /// Aggregate steps per second over all agents; 0 = as fast as possible.
    pub rate: f64,
    pub duration: Duration,
    /// Each agent's environment; agents are named `<name_prefix>-<i>`.
    pub train: EnvParams,
    /// Switch every agent to `drifted` at this step.
    pub drift_at: Option<u64>,
    pub drifted: EnvParams,
    pub mode: PublishMode,
    /// The daemon's `[bus] prefix`.
    pub prefix: String,
    pub name_prefix: String,
    /// Agent `i` runs with seed `seed + i`.
    pub seed: u64,
    /// Subscribe to `<prefix>/*/alarm` and measure latency.
    pub watch_alarms: bool,
    /// After the last put, how long to wait for late alarms.
    pub linger: Duration,
    /// How long to wait for the daemon's subscribers to match.
    pub match_timeout: Duration,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Latency {
    pub count: usize,
    pub p50_ms: Option<f64>,
    pub p90_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub max_ms: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct LoadgenReport {
    pub agents: usize,
    pub mode: String,
    pub target_rate: f64,
    pub steps: u64,
    pub messages: u64,
    pub bytes: u64,
    /// From the first put to the last flush.
    pub seconds: f64,
    pub steps_per_second: f64,
    pub messages_per_second: f64,
    /// Agents whose run reached the drift step.
    pub drifted_agents: usize,
    /// Alarms for our agents (only when watching).
    pub alarms: u64,
    /// Alarms for a step before the drift (or any alarm when there is no drift).
    pub false_alarms: u64,
    /// Agents with at least one alarm at or after the drift step.
    pub agents_detected: usize,
    /// Alarms whose step was matched to its publication: publish-to-alarm latency.
    pub latency: Latency,
    /// The same alarms' latency split at the moment the daemon raised them (its
    /// `time_unix_ms`, whole milliseconds, on this machine's clock): from the put to the
    /// alarm being raised (transport to the daemon, its queue and scoring) ...
    pub to_raise: Latency,
    /// ... and from being raised to its arrival here (the alarm log's sync, publishing, the
    /// transport back). Both are rounded to the millisecond of the daemon's stamp.
    pub after_raise: Latency,
}

struct Sim {
    rollout: Rollout,
    publisher: AgentPublisher,
    /// In the batching modes, the size of the agent's first batch when it is cut short (see
    /// [`first_batch`]).
    first_batch: Option<usize>,
    /// (last t in the message, when it was put), oldest first.
    puts: VecDeque<(u64, Instant)>,
    detected: bool,
}

struct Received {
    agent: String,
    t: Option<u64>,
    at: Instant,
    /// The daemon's `time_unix_ms`: when it raised the alarm.
    raised_unix_ms: Option<u64>,
}

/// Converts this process's [`Instant`]s to Unix milliseconds through one pair of readings, so
/// that a put and an arrival can be set against the daemon's wall-clock stamp.
#[derive(Clone, Copy)]
struct WallClock {
    instant: Instant,
    unix_ms: f64,
}

impl WallClock {
    fn now() -> Self {
        let unix_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64() * 1e3);
        Self {
            instant: Instant::now(),
            unix_ms,
        }
    }

    fn unix_ms(&self, at: Instant) -> f64 {
        match at.checked_duration_since(self.instant) {
            Some(d) => self.unix_ms + d.as_secs_f64() * 1e3,
            None => self.unix_ms - self.instant.duration_since(at).as_secs_f64() * 1e3,
        }
    }
}

/// The first batch of agent `i` of `agents`: from `batch` steps down to 1 as `i` goes up, so
/// that the agents' batches are spread evenly over time from then on. Without it every agent
/// filled its batch in the same round of the publishing loop, the daemon got all of them
/// (`agents * batch` steps) at once every `batch` rounds, and the steps at the end of that
/// burst waited for the whole burst to be scored: a latency the loadgen made, not the daemon.
fn first_batch(i: usize, agents: usize, batch: usize) -> usize {
    let offset = (i as u128 * batch as u128 / agents.max(1) as u128) as usize % batch.max(1);
    batch - offset
}

fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    // Nearest rank.
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted.get(rank - 1).copied()
}

fn latency(mut ms: Vec<f64>) -> Latency {
    ms.sort_by(f64::total_cmp);
    Latency {
        count: ms.len(),
        p50_ms: percentile(&ms, 0.50),
        p90_ms: percentile(&ms, 0.90),
        p99_ms: percentile(&ms, 0.99),
        max_ms: ms.last().copied(),
    }
}

fn mode_name(m: PublishMode) -> String {
    match m {
        PublishMode::StateAction => "state-action".into(),
        PublishMode::StepJson => "step".into(),
        PublishMode::StepJsonArray { batch } => format!("step arrays (batch {batch})"),
        PublishMode::Binary { batch } => format!("binary (batch {batch})"),
    }
}

struct Tally<'a> {
    index: &'a HashMap<String, usize>,
    drift_at: Option<u64>,
    alarms: u64,
    false_alarms: u64,
    latencies: Vec<f64>,
    clock: WallClock,
    to_raise: Vec<f64>,
    after_raise: Vec<f64>,
}

impl Tally<'_> {
    fn take(&mut self, rx: &mpsc::Receiver<Received>, sims: &mut [Sim]) {
        while let Ok(r) = rx.try_recv() {
            let Some(sim) = self.index.get(&r.agent).and_then(|&i| sims.get_mut(i)) else {
                continue;
            };
            self.alarms += 1;
            match (r.t, self.drift_at) {
                (Some(t), Some(k)) if t >= k => sim.detected = true,
                _ => self.false_alarms += 1,
            }
            let Some(t) = r.t else { continue };
            if let Some(&(_, put)) = sim.puts.iter().find(|(last, _)| *last >= t) {
                let d = r.at.saturating_duration_since(put);
                self.latencies.push(d.as_secs_f64() * 1e3);
                if let Some(raised) = r.raised_unix_ms {
                    let raised = raised as f64;
                    self.to_raise.push(raised - self.clock.unix_ms(put));
                    self.after_raise.push(self.clock.unix_ms(r.at) - raised);
                }
            }
        }
    }
}

/// The aggregate pace, and one agent's step under it.
struct Pace {
    start: Instant,
    /// Steps per second over all agents; 0 = as fast as the sender goes.
    rate: f64,
    generated: u64,
}

impl Pace {
    /// Waits until the next step is due, then steps `sim` and hands the step to its
    /// publisher (which puts a message when its batch is full), noting the put time.
    async fn step(&mut self, sim: &mut Sim, watch: bool) -> Result<(), AgentError> {
        if self.rate > 0.0 {
            let due = self.start + Duration::from_secs_f64(self.generated as f64 / self.rate);
            if due > Instant::now() + Duration::from_millis(1) {
                tokio::time::sleep_until(due.into()).await;
            }
        }
        let step = sim.rollout.step()?;
        let (t, tr) = (step.t, step.transition);
        let before = sim.publisher.stats().messages;
        sim.publisher.send_ref(Some(t), &tr).await?;
        if sim.first_batch == Some(sim.publisher.buffered()) {
            sim.publisher.flush().await?;
            sim.first_batch = None;
        }
        self.generated += 1;
        if watch && sim.publisher.stats().messages != before {
            if sim.puts.len() >= PUT_HISTORY {
                sim.puts.pop_front();
            }
            sim.puts.push_back((t, Instant::now()));
        }
        Ok(())
    }
}

/// Runs the load against the daemon reachable through `session`, watching alarms (when
/// `cfg.watch_alarms`) through `watch`. Give the watcher a session of its own, as an operator's
/// consumer of alarms would have: on the publishing session the alarms arrived 90 ms (p50)
/// after the daemon raised them at 60,000 JSON messages/s from 1,000 agents, while a separate
/// subscriber process got the same alarms after 8.5 ms (docs/performance-history.md).
pub async fn run(
    session: &zenoh::Session,
    watch: &zenoh::Session,
    cfg: &LoadgenConfig,
) -> Result<LoadgenReport, AgentError> {
    if cfg.agents == 0 || !cfg.rate.is_finite() || cfg.rate < 0.0 {
        return Err(AgentError::Step {
            t: None,
            what: format!(
                "need at least one agent and a rate >= 0 (got {} agents, rate {})",
                cfg.agents, cfg.rate
            ),
        });
    }
    let (tx, rx) = mpsc::channel::<Received>();
    let _alarm_sub = if cfg.watch_alarms {
        let key = wire::key(&cfg.prefix, "*", Topic::Alarm);
        Some(
            watch
                .declare_subscriber(&key)
                .callback(move |sample| {
                    let at = Instant::now();
                    let v: serde_json::Value =
                        match serde_json::from_slice(&sample.payload().to_bytes()) {
                            Ok(v) => v,
                            Err(_) => return,
                        };
                    let Some(agent) = v.get("agent").and_then(|a| a.as_str()) else {
                        return;
                    };
                    let _ = tx.send(Received {
                        agent: agent.to_string(),
                        t: v.get("t").and_then(|t| t.as_u64()),
                        at,
                        raised_unix_ms: v.get("time_unix_ms").and_then(|t| t.as_u64()),
                    });
                })
                .await
                .map_err(zerr)?,
        )
    } else {
        None
    };

    let mut sims = Vec::with_capacity(cfg.agents);
    let mut index = HashMap::with_capacity(cfg.agents);
    for i in 0..cfg.agents {
        let name = format!("{}-{i}", cfg.name_prefix);
        let mut rollout = Rollout::new(&cfg.train, cfg.seed.wrapping_add(i as u64))?;
        if let Some(k) = cfg.drift_at {
            rollout = rollout.with_drift(k, &cfg.drifted)?;
        }
        let publisher = AgentPublisher::new(session, &cfg.prefix, &name, cfg.mode).await?;
        index.insert(name, i);
        let first_batch = match cfg.mode {
            PublishMode::Binary { batch } | PublishMode::StepJsonArray { batch } => {
                Some(first_batch(i, cfg.agents, batch)).filter(|&n| n < batch)
            }
            _ => None,
        };
        sims.push(Sim {
            rollout,
            publisher,
            first_batch,
            puts: VecDeque::new(),
            detected: false,
        });
    }
    for s in &sims {
        s.publisher.wait_matched(cfg.match_timeout).await?;
    }
    let mut tally = Tally {
        index: &index,
        drift_at: cfg.drift_at,
        alarms: 0,
        false_alarms: 0,
        latencies: Vec::new(),
        clock: WallClock::now(),
        to_raise: Vec::new(),
        after_raise: Vec::new(),
    };

    let start = Instant::now();
    let end = start + cfg.duration;
    let mut pace = Pace {
        start,
        rate: cfg.rate,
        generated: 0,
    };
    'run: loop {
        for sim in sims.iter_mut() {
            if Instant::now() >= end {
                break 'run;
            }
            pace.step(sim, cfg.watch_alarms).await?;
        }
        if cfg.watch_alarms {
            tally.take(&rx, &mut sims);
        }
    }
    // The tail: the agents whose batch is part full go on at the same pace until it fills and
    // leaves, rather than all flushing in the same instant. With 1,000 agents that instant
    // was a burst of up to 100,000 steps, about a tenth of a second of the daemon's scoring,
    // and every alarm behind it waited for it: loadgen's end, not the daemon's load, made the
    // 1% of alarms above 16 ms at 350,000 binary steps/s (docs/performance.md). At most one
    // batch per agent more, so the run ends within one batch period of `duration`.
    loop {
        let mut open = false;
        for sim in sims.iter_mut().filter(|s| s.publisher.buffered() > 0) {
            open = true;
            pace.step(sim, cfg.watch_alarms).await?;
        }
        if cfg.watch_alarms {
            tally.take(&rx, &mut sims);
        }
        if !open {
            break;
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    if cfg.watch_alarms {
        let linger_end = Instant::now() + cfg.linger;
        while Instant::now() < linger_end {
            tokio::time::sleep(Duration::from_millis(20)).await;
            tally.take(&rx, &mut sims);
        }
    }

    let mut total = SendStats::default();
    for s in &sims {
        total += s.publisher.stats();
    }
    let drifted_agents = match cfg.drift_at {
        Some(k) => sims.iter().filter(|s| s.rollout.t() > k).count(),
        None => 0,
    };
    let per_s = |n: u64| {
        if seconds > 0.0 {
            n as f64 / seconds
        } else {
            0.0
        }
    };
    Ok(LoadgenReport {
        agents: cfg.agents,
        mode: mode_name(cfg.mode),
        target_rate: cfg.rate,
        steps: total.steps,
        messages: total.messages,
        bytes: total.bytes,
        seconds,
        steps_per_second: per_s(total.steps),
        messages_per_second: per_s(total.messages),
        drifted_agents,
        alarms: tally.alarms,
        false_alarms: tally.false_alarms,
        agents_detected: sims.iter().filter(|s| s.detected).count(),
        latency: latency(tally.latencies),
        to_raise: latency(tally.to_raise),
        after_raise: latency(tally.after_raise),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_batches_spread_the_agents_evenly() {
        assert_eq!(first_batch(0, 1, 100), 100);
        let sizes: Vec<usize> = (0..1000).map(|i| first_batch(i, 1000, 100)).collect();
        // Every size from 100 down to 1, ten agents each.
        for n in 1..=100 {
            assert_eq!(sizes.iter().filter(|&&s| s == n).count(), 10, "{n}");
        }
        assert_eq!(sizes[0], 100);
        assert_eq!(sizes[999], 1);
        // Fewer agents than steps in a batch: as far apart as they can be.
        assert_eq!(
            (0..4).map(|i| first_batch(i, 4, 100)).collect::<Vec<_>>(),
            [100, 75, 50, 25]
        );
        assert_eq!(first_batch(3, 4, 1), 1);
    }

    #[test]
    fn nearest_rank_percentiles() {
        let l = latency((1..=100).map(f64::from).rev().collect());
        assert_eq!(l.count, 100);
        assert_eq!(l.p50_ms, Some(50.0));
        assert_eq!(l.p99_ms, Some(99.0));
        assert_eq!(l.max_ms, Some(100.0));
        assert_eq!(latency(vec![]).p50_ms, None);
        assert_eq!(latency(vec![3.0]).p99_ms, Some(3.0));
    }
}
