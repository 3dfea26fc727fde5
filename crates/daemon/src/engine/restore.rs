//! The engine's state as data and back: [`Engine::checkpoint`] exports every slot's pipeline
//! state for the checkpoint writer, [`Engine::restore`] takes a checkpoint back at start, and a
//! slot rebuilt by a reload carries its incident over.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use super::{Dims, Engine, Slot};
use crate::engine::checkpoint::{
    self, AgentCheckpoint, Checkpoint, RestoreOutcome, SlotCheckpoint,
};
use crate::engine::monitor_def::MonitorDef;
use crate::metrics::Metrics;

impl Engine {
    /// Every agent's pipelines as data, for the checkpoint writer; agents in name order, so
    /// the same state gives the same bytes.
    pub fn checkpoint(&self) -> Checkpoint {
        let mut agents: Vec<AgentCheckpoint> = self
            .agents
            .values()
            .map(|a| AgentCheckpoint {
                name: a.name.to_string(),
                slots: a
                    .slots
                    .iter()
                    .map(|s| SlotCheckpoint {
                        monitor: s.monitor.name.clone(),
                        model_id: s.monitor.model.id.clone(),
                        detector: checkpoint::detector_text(&s.monitor.detector),
                        options: s.monitor.options,
                        state: s.pipeline.checkpoint(),
                    })
                    .collect(),
            })
            .collect();
        agents.sort_unstable_by(|a, b| a.name.cmp(&b.name));
        Checkpoint {
            taken_unix_ms: checkpoint::now_unix_ms(),
            written_by: concat!("envdrift ", env!("CARGO_PKG_VERSION")).into(),
            agents,
        }
    }

    /// Takes back the agents of a checkpoint read at start, before any message: each comes
    /// back with a slot per monitor that watches it now, and a slot carries on from its saved
    /// state when the monitor's model, detector and options are those it was saved under.
    /// Every saved pipeline is counted by what became of it, and each one not restored is
    /// logged with the agent, the monitor and why.
    pub fn restore(&mut self, saved: Checkpoint) {
        let mut restored = 0usize;
        let mut other = 0usize;
        let mut count = |outcome: RestoreOutcome, metrics: &Metrics| {
            metrics.checkpoint_pipeline(outcome.as_str());
            if outcome == RestoreOutcome::Restored {
                restored += 1;
            } else {
                other += 1;
            }
        };
        for agent in saved.agents {
            let name = agent.name;
            let monitors: Vec<Arc<MonitorDef>> = self
                .monitors
                .iter()
                .filter(|m| m.matches(&name))
                .cloned()
                .collect();
            let why = if self.agents.contains_key(name.as_str()) {
                Some("it appears twice in the checkpoint")
            } else if monitors.is_empty() {
                Some("no monitor's `agents` pattern matches it now")
            } else if self.fleet.as_ref().is_some_and(|f| !f.owns(&name)) {
                Some("another fleet member owns it now")
            } else if self.agents.len() >= self.limits.max_agents {
                Some("limits.max_agents agents are already watched")
            } else {
                None
            };
            if let Some(why) = why {
                tracing::warn!(agent = %name, pipelines = agent.slots.len(), "checkpoint: agent not restored: {why}");
                for _ in &agent.slots {
                    count(RestoreOutcome::DroppedAgent, &self.metrics);
                }
                continue;
            }
            let dims = Dims::of(&monitors, self.limits.max_dimension);
            self.add_agent(&name, monitors, dims, Instant::now());
            let Some(a) = self.agents.get_mut(name.as_str()) else {
                continue;
            };
            let mut left = agent.slots;
            for slot in &mut a.slots {
                let Some(i) = left.iter().position(|s| s.monitor == slot.monitor.name) else {
                    continue;
                };
                let outcome = restore_slot(&name, slot, left.swap_remove(i));
                count(outcome, &self.metrics);
            }
            for s in left {
                tracing::warn!(agent = %name, monitor = %s.monitor, "checkpoint: pipeline dropped: no monitor of that name watches this agent now");
                count(RestoreOutcome::DroppedMonitorGone, &self.metrics);
            }
        }
        tracing::info!(
            agents = self.agents.len(),
            restored,
            not_restored = other,
            "checkpoint taken up"
        );
    }
}

/// One saved pipeline into a slot made fresh for it, when the slot's monitor serves the same
/// model with the same detector and options; the state is checked once more by the pipeline.
fn restore_slot(agent: &str, slot: &mut Slot, saved: SlotCheckpoint) -> RestoreOutcome {
    let m = &slot.monitor;
    let (outcome, why) = if saved.model_id != m.model.id {
        (
            RestoreOutcome::FreshModelChanged,
            format!("the model changed ({} -> {})", saved.model_id, m.model.id),
        )
    } else if saved.detector_spec().as_ref() != Some(&m.detector) {
        (
            RestoreOutcome::FreshDetectorChanged,
            format!("the detector changed ({})", saved.detector),
        )
    } else if saved.options != m.options {
        (
            RestoreOutcome::FreshOptionsChanged,
            "the options changed".to_string(),
        )
    } else {
        match slot.pipeline.restore(saved.state) {
            Ok(()) => {
                mark_restored(slot);
                return RestoreOutcome::Restored;
            }
            Err(e) => (RestoreOutcome::FreshRefused, e.to_string()),
        }
    };
    tracing::warn!(agent, monitor = %m.name, outcome = outcome.as_str(), "checkpoint: pipeline starts fresh: {why}");
    outcome
}

/// A slot's view after its pipeline took up earlier state.
fn mark_restored(slot: &Slot) {
    let v = &slot.view;
    v.restored.store(true, Ordering::Relaxed);
    v.pipeline_steps
        .store(slot.pipeline.steps(), Ordering::Relaxed);
    if let Some(z) = slot.pipeline.last_score() {
        v.score.set(z);
        v.last_score.store(z.to_bits(), Ordering::Relaxed);
    }
}

/// On reload, a monitor that changed in ways its pipelines do not depend on (its agent
/// patterns, the path its model is read from) keeps each agent's detector state: the new
/// slot takes the old one's state when the model, detector and options are the same.
pub(super) fn carry_over(agent: &str, old: &Slot, new: &mut Slot) {
    let (a, b) = (&old.monitor, &new.monitor);
    if a.model.id != b.model.id || a.detector != b.detector || a.options != b.options {
        return;
    }
    match new.pipeline.restore(old.pipeline.checkpoint()) {
        Ok(()) => mark_restored(new),
        Err(e) => {
            tracing::warn!(agent, monitor = %b.name, error = %e, "reload: detector state not carried over")
        }
    }
}
