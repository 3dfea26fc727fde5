//! What bounds the engine: its share of `[limits]`, and the vector sizes an agent's messages
//! must have.

use std::sync::Arc;
use std::time::Duration;

use crate::config::LimitsConfig;
use crate::engine::monitor_def::MonitorDef;
use envdrift_core::data::TransitionRef;

/// The engine's share of `[limits]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EngineLimits {
    pub max_agents: usize,
    pub max_dimension: usize,
    pub idle_timeout: Duration,
}

impl EngineLimits {
    pub fn from_config(l: &LimitsConfig) -> Self {
        Self {
            max_agents: l.max_agents,
            max_dimension: l.max_dimension,
            idle_timeout: l.agent_idle_timeout,
        }
    }
}

/// The vector sizes an agent's messages must have: its GP monitors' model sizes when it has
/// one, else at most `max`. Checked before a vector is buffered or scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Dims {
    model: Option<(usize, usize)>,
    max: usize,
}

impl Dims {
    pub(super) fn of(monitors: &[Arc<MonitorDef>], max: usize) -> Self {
        Self {
            model: monitors.iter().find_map(|m| m.dims()),
            max,
        }
    }

    pub(super) fn check(&self, what: &str, len: usize, model: Option<usize>) -> Result<(), String> {
        match model {
            Some(d) if len != d => Err(format!("{what} has {len} values, the model takes {d}")),
            None if len > self.max => Err(format!(
                "{what} has {len} values, more than limits.max_dimension = {}",
                self.max
            )),
            _ => Ok(()),
        }
    }

    pub(super) fn obs(&self, len: usize) -> Result<(), String> {
        self.check("obs", len, self.model.map(|m| m.0))
    }

    pub(super) fn action(&self, len: usize) -> Result<(), String> {
        self.check("action", len, self.model.map(|m| m.1))
    }

    pub(super) fn transition(&self, tr: &TransitionRef<'_>) -> Result<(), String> {
        self.obs(tr.obs.len())?;
        self.action(tr.action.len())
    }
}
