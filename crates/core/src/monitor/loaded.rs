use std::sync::Arc;

use super::{AvgRewardMonitor, GpMonitor, Monitor};
use crate::data::Transition;
use crate::model::{ModelSnapshot, MonitorKind, ReferenceStats, SnapshotError, TrainingMeta};

/// A model ready to serve: the snapshot, its id, and what every pipeline on it shares (the
/// normalised reference sample that seeds Prob CUSUM), computed once at load.
#[derive(Debug)]
pub struct LoadedModel {
    pub snapshot: ModelSnapshot,
    pub id: String,
    normalised_reference: Arc<[f64]>,
}

impl LoadedModel {
    pub fn new(snapshot: ModelSnapshot) -> Result<Arc<Self>, SnapshotError> {
        snapshot.validate()?;
        let id = snapshot.id()?;
        let r = &snapshot.reference;
        let normalised_reference = r.sample.iter().map(|&s| r.normalise(s)).collect();
        Ok(Arc::new(Self {
            snapshot,
            id,
            normalised_reference,
        }))
    }

    /// An AveStepRew-`window` monitor, which needs no trained model: only the reference
    /// statistics of the windowed mean reward (see [`avg_reward_reference`]). The one
    /// constructor `replay`, the daemon and evaluation share (through
    /// [`super::ModelSource`]), so one configuration has one model id everywhere.
    pub fn avg_reward(
        window: usize,
        reference: ReferenceStats,
    ) -> Result<Arc<Self>, SnapshotError> {
        Self::new(ModelSnapshot {
            calibration: None,
            kind: MonitorKind::AvgReward { window },
            obs_dim: 0,
            action_dim: 0,
            gp: None,
            label_transform: None,
            score: crate::model::ScoreSettings::PAPER,
            reference,
            meta: TrainingMeta {
                created_by: concat!("envdrift ", env!("CARGO_PKG_VERSION")).into(),
                ..Default::default()
            },
        })
    }

    pub fn load(path: &std::path::Path) -> Result<Arc<Self>, SnapshotError> {
        Self::new(ModelSnapshot::load(path)?)
    }

    pub fn kind(&self) -> MonitorKind {
        self.snapshot.kind
    }

    /// Reference scores on the detector's (normalised) scale.
    pub fn normalised_reference(&self) -> Arc<[f64]> {
        Arc::clone(&self.normalised_reference)
    }

    /// A fresh per-agent monitor on this model.
    pub fn monitor(self: &Arc<Self>) -> Box<dyn Monitor> {
        match self.snapshot.kind {
            MonitorKind::GpAction | MonitorKind::GpState => {
                Box::new(GpMonitor::new(Arc::clone(self)))
            }
            MonitorKind::AvgReward { window } => Box::new(AvgRewardMonitor::new(window)),
        }
    }
}

/// Reference statistics of AveStepRew-`window` from a reference run of the training
/// environment: the windowed mean reward at every step once the window is full.
pub fn avg_reward_reference(
    window: usize,
    reference: &[Transition],
) -> Result<ReferenceStats, String> {
    if window == 0 {
        return Err("avg-reward window must be at least 1".into());
    }
    let mut m = AvgRewardMonitor::new(window);
    let mut scores = Vec::with_capacity(reference.len());
    for (i, tr) in reference.iter().enumerate() {
        match m.score(&tr.as_ref()) {
            Ok(Some(s)) => scores.push(s),
            Ok(None) => {}
            Err(e) => return Err(format!("reference transition {}: {e}", i + 1)),
        }
    }
    if scores.len() < 2 {
        return Err(format!(
            "a reference run of {} steps gives {} windowed means with window {window}; need at least 2",
            reference.len(),
            scores.len()
        ));
    }
    ReferenceStats::from_scores(&scores)
}
