//! What became of each saved pipeline when a checkpoint was read back: the engine decides it,
//! the checkpoint reports it, metrics count it.

/// What became of one saved pipeline at start; the `outcome` label of
/// `envdrift_checkpoint_pipelines_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestoreOutcome {
    /// Carries on from the checkpoint.
    Restored,
    /// The monitor's model is another (its content id changed): the state means nothing on it.
    FreshModelChanged,
    FreshDetectorChanged,
    FreshOptionsChanged,
    /// The state did not fit the pipeline (see the log line for why).
    FreshRefused,
    /// No configured monitor of that name watches the agent any more.
    DroppedMonitorGone,
    /// The agent was not taken back (no monitor matches it, this daemon does not subscribe
    /// to it, another fleet member owns it, or `limits.max_agents`).
    DroppedAgent,
}

impl RestoreOutcome {
    pub const ALL: [RestoreOutcome; 7] = [
        Self::Restored,
        Self::FreshModelChanged,
        Self::FreshDetectorChanged,
        Self::FreshOptionsChanged,
        Self::FreshRefused,
        Self::DroppedMonitorGone,
        Self::DroppedAgent,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::Restored => "restored",
            Self::FreshModelChanged => "fresh_model_changed",
            Self::FreshDetectorChanged => "fresh_detector_changed",
            Self::FreshOptionsChanged => "fresh_options_changed",
            Self::FreshRefused => "fresh_refused",
            Self::DroppedMonitorGone => "dropped_monitor_gone",
            Self::DroppedAgent => "dropped_agent",
        }
    }
}
