use std::sync::Arc;

use super::{LoadedModel, Monitor, MonitorError, check_transition, mse};
use crate::data::TransitionRef;
use crate::detect::DriftDirection;
use crate::model::MonitorKind;

/// GPAction: how well the training environment's dynamics explain the action the agent took.
/// If the world changes, `(S_t, S_{t+1} - S_t)` no longer implies `A_t` and the error grows.
#[derive(Debug)]
pub struct GpActionMonitor {
    model: Arc<LoadedModel>,
    input: Vec<f64>,
    scratch: Vec<f64>,
    predicted: Vec<f64>,
    target: Vec<f64>,
}

impl GpActionMonitor {
    /// The model must be a GPAction snapshot (as [`LoadedModel::monitor`] guarantees).
    pub(super) fn new(model: Arc<LoadedModel>) -> Self {
        let (o, a) = (model.snapshot.obs_dim, model.snapshot.action_dim);
        Self {
            model,
            input: vec![0.0; 2 * o],
            scratch: vec![0.0; 2 * o],
            predicted: vec![0.0; a],
            target: vec![0.0; a],
        }
    }
}

impl Monitor for GpActionMonitor {
    fn kind(&self) -> MonitorKind {
        MonitorKind::GpAction
    }

    fn direction(&self) -> DriftDirection {
        DriftDirection::Up
    }

    fn score(&mut self, tr: &TransitionRef<'_>) -> Result<Option<f64>, MonitorError> {
        let s = &self.model.snapshot;
        check_transition(tr, s.obs_dim, s.action_dim)?;
        let Some(gp) = s.gp.as_ref() else {
            return Err(MonitorError::NonFiniteScore);
        };
        let o = s.obs_dim;
        self.input[..o].copy_from_slice(tr.obs);
        for ((d, n), x) in self.input[o..].iter_mut().zip(tr.next_obs).zip(tr.obs) {
            *d = n - x;
        }
        gp.predict_mean_into(&self.input, &mut self.scratch, &mut self.predicted);
        self.target.copy_from_slice(tr.action);
        if let Some(t) = s.label_transform {
            t.apply(&mut self.target);
        }
        let score = mse(&self.target, &self.predicted);
        if score.is_finite() {
            Ok(Some(score))
        } else {
            Err(MonitorError::NonFiniteScore)
        }
    }

    fn reset(&mut self) {}
}
