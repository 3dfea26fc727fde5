//! Scoring one message's steps for one agent: each transition checked against the agent's
//! sizes and step order, scored on every monitor of the agent (a run of steps at a time,
//! [`envdrift_core::monitor::Pipeline::step_many`]), and each outcome turned into metrics, an alarm and incident
//! records sent to the outbox.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use super::{Slot, StepOrder};
use crate::engine::limits::Dims;
use crate::metrics::Metrics;
use crate::ratelog::RateLog;
use crate::record::{Alarm, Record};
use crate::view::{AgentsView, SlotView};
use envdrift_core::data::TransitionRef;
use envdrift_core::monitor::{Attribution, PipelineError, StepOutcome, StepScratch};
use envdrift_core::wire::{Reason, SINK_RUN, Sink, StepMeta};

/// Buffers for scoring a run of one agent's steps on its monitors together
/// ([`envdrift_core::monitor::Pipeline::step_many`]): one set serves every agent, so warm scoring allocates nothing.
#[derive(Default)]
pub(super) struct RunScratch {
    step: StepScratch,
    outcomes: Vec<Result<StepOutcome, PipelineError>>,
}

/// Scores transitions of one agent on all its monitors.
pub(super) struct AgentSink<'a> {
    pub(super) agent: &'a Arc<str>,
    pub(super) slots: &'a mut Vec<Slot>,
    pub(super) dims: Dims,
    /// Set on the `step` topic, where `t` must increase.
    pub(super) order: Option<&'a mut StepOrder>,
    pub(super) metrics: &'a Metrics,
    pub(super) alarms: &'a crate::record::outbox::Tx,
    pub(super) next_incident: &'a mut u64,
    pub(super) log: &'a mut RateLog,
    pub(super) runs: &'a mut RunScratch,
    /// Where the agent's last rejection is shown (`/agents`).
    pub(super) view: &'a AgentsView,
}

impl AgentSink<'_> {
    /// The checks a step passes before any monitor scores it: its sizes against the agent's
    /// models, and on the `step` topic that `t` increases (a `t` that goes back with
    /// `episode_start` is a restarted publisher's new run). Counts and logs a refusal.
    fn admit(&mut self, tr: &TransitionRef<'_>, meta: StepMeta) -> bool {
        if let Err(m) = self.dims.transition(tr) {
            self.reject(Reason::WrongDimension, &m);
            return false;
        }
        let t = meta.t;
        if let Some(order) = self.order.as_deref_mut() {
            if let (Some(t), Some(last)) = (t, order.last)
                && !order.ended
                && t <= last
            {
                if meta.episode_start {
                    // The publisher restarted: its new run counts from here.
                    self.metrics.publisher_restarts.inc();
                    tracing::info!(agent = %self.agent, t, last, "a new run: t went back with episode_start");
                } else {
                    let r = if t == last {
                        Reason::DuplicateT
                    } else {
                        Reason::OutOfOrderT
                    };
                    self.reject(r, &format_args!("step t={t} after t={last}"));
                    return false;
                }
            }
            if t.is_some() {
                order.last = t;
            }
            order.ended = tr.terminated || tr.truncated;
        }
        true
    }

    /// What one step's outcome on slot `i` does: the slot's series, and the alarm and the
    /// incident change it raises, sent to the writer.
    fn outcome(&mut self, i: usize, o: Result<StepOutcome, PipelineError>, t: Option<u64>) {
        let o = match o {
            Ok(o) => o,
            Err(e) => {
                let r = e.reason();
                return self.reject(r, &e);
            }
        };
        let Some(slot) = self.slots.get_mut(i) else {
            return;
        };
        let v = &slot.view;
        v.steps.inc();
        v.pipeline_steps.store(o.step + 1, Ordering::Relaxed);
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
        let mut alarm = o.alarm.then(|| {
            v.alarms.inc();
            let attribution = slot.pipeline.take_attribution(o.step);
            raised(self.agent, v, &o, t, attribution)
        });
        let incident = slot.incidents.step(&o, alarm.as_mut(), self.next_incident);
        // Blocks when the writer is behind: alarms are never dropped. The alarm goes first,
        // so it is logged before the incident it opens.
        let waits = &self.metrics.alarm_queue_full;
        if let Some(alarm) = alarm {
            let a = alarm.attribution.as_ref();
            tracing::info!(
                agent = %alarm.agent,
                monitor = %alarm.monitor,
                step = alarm.step,
                score = alarm.score,
                incident = alarm.incident,
                top_output = a.map(|a| a.top_output.as_str()),
                top_input = a.and_then(|a| a.top_input.as_deref()),
                attribution = a.map(|a| a.summary()).as_deref(),
                "alarm"
            );
            if crate::record::outbox::send(self.alarms, Record::Alarm(alarm), waits).is_err() {
                tracing::error!("the alarm writer has stopped; alarm not recorded");
            }
        }
        if let Some(i) = incident
            && crate::record::outbox::send(self.alarms, Record::Incident(i), waits).is_err()
        {
            tracing::error!("the alarm writer has stopped; incident not recorded");
        }
    }

    /// Scores one admitted step on every monitor.
    fn score_one(&mut self, tr: &TransitionRef<'_>, t: Option<u64>) {
        let start = Instant::now();
        for i in 0..self.slots.len() {
            let Some(slot) = self.slots.get_mut(i) else {
                break;
            };
            let o = slot.pipeline.step(tr);
            self.outcome(i, o, t);
        }
        self.metrics
            .step_duration
            .0
            .observe(start.elapsed().as_secs_f64());
    }

    /// Scores admitted consecutive steps on every monitor, a monitor at a time, so each GP
    /// predicts the run in one batch. Each monitor sees the steps in order, as one at a time.
    fn score_run(&mut self, trs: &[TransitionRef<'_>], metas: &[StepMeta]) {
        let start = Instant::now();
        let mut outcomes = std::mem::take(&mut self.runs.outcomes);
        for i in 0..self.slots.len() {
            let Some(slot) = self.slots.get_mut(i) else {
                break;
            };
            slot.pipeline
                .step_many(trs, &mut self.runs.step, &mut outcomes);
            for (o, meta) in outcomes.drain(..).zip(metas) {
                self.outcome(i, o, meta.t);
            }
        }
        self.runs.outcomes = outcomes;
        // One observation per run: the mean time of its steps.
        self.metrics
            .step_duration
            .0
            .observe(start.elapsed().as_secs_f64() / trs.len().max(1) as f64);
    }

    /// At most [`SINK_RUN`] steps: admission first, in order (it tracks `t`), then the
    /// admitted steps in maximal consecutive runs, usually the whole of them.
    fn run_of(&mut self, trs: &[TransitionRef<'_>], metas: &[StepMeta]) {
        let mut admitted = [false; SINK_RUN];
        for ((ok, tr), meta) in admitted.iter_mut().zip(trs).zip(metas) {
            *ok = self.admit(tr, *meta);
        }
        let n = trs.len().min(metas.len()).min(SINK_RUN);
        let mut at = 0;
        while at < n {
            if !admitted[at] {
                at += 1;
                continue;
            }
            let end = (at..n).find(|&k| !admitted[k]).unwrap_or(n);
            match (trs.get(at..end), metas.get(at..end)) {
                (Some([tr]), Some([meta])) => self.score_one(tr, meta.t),
                (Some(run), Some(m)) => self.score_run(run, m),
                _ => {}
            }
            at = end;
        }
    }
}

impl Sink for AgentSink<'_> {
    fn reject(&mut self, reason: Reason, detail: &dyn std::fmt::Display) {
        self.metrics.reject(reason);
        self.view.rejected(self.agent, reason, detail);
        self.log.warn(reason, self.agent, detail);
    }

    fn transition(&mut self, tr: &TransitionRef<'_>, meta: StepMeta) {
        if self.admit(tr, meta) {
            self.score_one(tr, meta.t);
        }
    }

    fn transitions(&mut self, trs: &[TransitionRef<'_>], metas: &[StepMeta]) {
        // The decoders hand over at most SINK_RUN at once; a longer slice goes in pieces.
        for (trs, metas) in trs.chunks(SINK_RUN).zip(metas.chunks(SINK_RUN)) {
            self.run_of(trs, metas);
        }
    }
}

/// The alarm `outcome` raises for `agent` on the monitor `slot` shows, stamped now, with the
/// pipeline's `attribution` of it; `seq` is assigned by the log.
fn raised(
    agent: &str,
    slot: &SlotView,
    outcome: &StepOutcome,
    t: Option<u64>,
    attribution: Option<Attribution>,
) -> Alarm {
    let (time, time_unix_ms) = crate::record::now();
    Alarm {
        seq: 0,
        agent: agent.to_string(),
        monitor: slot.monitor.clone(),
        kind: slot.kind.clone(),
        detector: slot.detector.clone(),
        model_id: slot.model_id.clone(),
        step: outcome.step,
        t,
        score: outcome.score.unwrap_or(f64::NAN),
        raw_score: outcome.raw.unwrap_or(f64::NAN),
        time,
        time_unix_ms,
        incident: None,
        attribution,
    }
}
