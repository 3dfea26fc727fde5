//! Monitors turn a transition into a score; the [`Pipeline`] normalises the score with the
//! model's reference statistics and feeds the drift detector.
//!
//! - [`GpMonitor`] for GPAction: MSE over action dimensions between the true `A_t` and the
//!   GP's prediction from `(S_t, S_{t+1} - S_t)`. The paper's method.
//! - [`GpMonitor`] for GPState: MSE over state dimensions between the true `S_{t+1} - S_t` and
//!   the GP's prediction from `(S_t, A_t)`. A baseline. ([`gp_example`] defines both.)
//! - [`AvgRewardMonitor`]: mean of the last `W` step rewards (AveStepRew-W). A baseline.
//!
//! [`IncidentTracker`] groups a pipeline's alarms into incidents (one per drift).

mod attribution;
mod avg_reward;
mod gp;
pub mod incident;
mod loaded;
mod pipeline;
mod scratch;
mod source;
mod state;

pub use attribution::{ATTRIBUTION_WINDOW, Attribution, Share, input_name, output_name};
pub use avg_reward::AvgRewardMonitor;
pub use gp::{GpMonitor, gp_example};
pub use incident::{IncidentChange, IncidentPolicy, IncidentTracker, OpenIncident};
pub use loaded::{LoadedModel, avg_reward_reference};
pub use pipeline::{
    MAX_SIGN_WINDOW, OptionsError, Pipeline, PipelineError, PipelineOptions, PipelineState,
    RestoreError, SignRule, StepOutcome, StepScratch,
};
pub use scratch::ScoreScratch;
pub use source::{MAX_WINDOW, ModelSource, RewardReference, SourceError};
pub use state::MonitorState;

use crate::data::TransitionRef;
use crate::detect::{DriftDirection, StateError};
use crate::model::MonitorKind;
use crate::wire::Reason;

/// A per-agent scorer of transitions. Implementations hold only small per-agent state (scratch
/// buffers, a reward window); the model itself is shared.
pub trait Monitor: Send + Sync + std::fmt::Debug {
    fn kind(&self) -> MonitorKind;
    /// Which way the score moves under drift.
    fn direction(&self) -> DriftDirection;
    /// The raw score of one transition, or `None` while the monitor is still warming up
    /// (AveStepRew before its window is full). Allocates nothing.
    fn score(&mut self, tr: &TransitionRef<'_>) -> Result<Option<f64>, MonitorError>;
    /// Scores consecutive transitions of one agent, appending one result per transition to
    /// `out` (cleared first): exactly what [`Monitor::score`] on each in turn gives. The GP
    /// monitors predict the run in batches where that is faster (`gp/batch.rs`); callers with
    /// many steps in hand (the daemon's batches, replay, evaluation) use this, with a
    /// `scratch` they keep for all their monitors (`scratch.rs` says why).
    fn score_many(
        &mut self,
        trs: &[TransitionRef<'_>],
        out: &mut Vec<Result<Option<f64>, MonitorError>>,
        _scratch: &mut ScoreScratch,
    ) {
        out.clear();
        for tr in trs {
            out.push(self.score(tr));
        }
    }
    /// Forgets per-agent history (the reward window, the attribution window).
    fn reset(&mut self);
    /// Which dimension drifted, for an alarm at `tr` (`attribution.rs`): the outputs' shares
    /// of the score over the recent scored steps and the inputs the prediction is most
    /// sensitive to at `tr`. `ahead` is how many steps this monitor scored after `tr` (a run
    /// is scored before the detector sees it: [`Monitor::score_many`]). `None` for a monitor
    /// without outputs (AveStepRew) or before any step was scored. Called at alarms only, so
    /// it may allocate.
    fn attribution(&self, _tr: &TransitionRef<'_>, _ahead: usize) -> Option<Attribution> {
        None
    }
    /// The per-agent history as data (for checkpoints).
    fn state(&self) -> MonitorState;
    /// A monitor on the same model carrying on from `state`, once the state is checked to be
    /// one this monitor could hold. `self` is left as it was either way.
    fn with_state(&self, state: MonitorState) -> Result<Box<dyn Monitor>, StateError>;
}

/// Why a transition could not be scored. The transition is rejected; the monitor's state is
/// unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MonitorError {
    #[error("{field} has {got} values, the model expects {expected}")]
    Dimension {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{field}[{index}] is not a finite number")]
    NonFinite { field: &'static str, index: usize },
    #[error("the score is not finite (input far outside the model's range?)")]
    NonFiniteScore,
}

impl MonitorError {
    /// A short stable reason, for metrics labels and counters.
    pub fn reason(&self) -> Reason {
        match self {
            MonitorError::Dimension { .. } => Reason::WrongDimension,
            MonitorError::NonFinite { .. } => Reason::NonFinite,
            MonitorError::NonFiniteScore => Reason::NonFiniteScore,
        }
    }
}

/// Checks a transition against the model's dimensions and for non-finite values.
fn check_transition(
    tr: &TransitionRef<'_>,
    obs_dim: usize,
    action_dim: usize,
) -> Result<(), MonitorError> {
    for (field, got, expected) in [
        ("obs", tr.obs.len(), obs_dim),
        ("next_obs", tr.next_obs.len(), obs_dim),
        ("action", tr.action.len(), action_dim),
    ] {
        if got != expected {
            return Err(MonitorError::Dimension {
                field,
                expected,
                got,
            });
        }
    }
    match tr.first_non_finite() {
        Some((field, index)) => Err(MonitorError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// Mean squared difference of two equal-length slices.
#[inline]
fn mse(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() / a.len() as f64
}

/// Scores every transition in order with a fresh monitor of the model; warm-up steps give no
/// score. Used to compute reference statistics from a reference run.
pub fn score_all<'a>(
    model: &std::sync::Arc<LoadedModel>,
    transitions: impl IntoIterator<Item = TransitionRef<'a>>,
) -> Result<Vec<f64>, (usize, MonitorError)> {
    let mut monitor = model.monitor();
    let mut scores = Vec::new();
    for (i, tr) in transitions.into_iter().enumerate() {
        if let Some(s) = monitor.score(&tr).map_err(|e| (i, e))? {
            scores.push(s);
        }
    }
    Ok(scores)
}
