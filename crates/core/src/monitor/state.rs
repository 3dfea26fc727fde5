//! A monitor's per-agent state as data, for checkpoints: what it carries from one step to the
//! next beyond the shared model (AveStepRew's reward window, a GP monitor's place in the
//! episode). Scratch buffers are not state: each step overwrites them.

use serde::{Deserialize, Serialize};

/// The state of one per-agent monitor, by kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum MonitorState {
    /// GPAction or GPState: transitions seen since the episode began (for the steps skipped
    /// after a reset).
    Gp { episode_step: u32 },
    /// AveStepRew: the reward ring buffer as laid out in memory, where the next reward goes,
    /// whether it has filled once, the running sum and the steps since it was last re-added.
    AvgReward {
        window: Vec<f64>,
        next: usize,
        filled: bool,
        sum: f64,
        since_resum: usize,
    },
}

impl MonitorState {
    pub fn name(&self) -> &'static str {
        match self {
            MonitorState::Gp { .. } => "gp",
            MonitorState::AvgReward { .. } => "avg-reward",
        }
    }
}
