use std::sync::Arc;

use super::{AvgRewardMonitor, GpActionMonitor, GpStateMonitor, Monitor};
use crate::model::{ModelSnapshot, MonitorKind, SnapshotError};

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
            MonitorKind::GpAction => Box::new(GpActionMonitor::new(Arc::clone(self))),
            MonitorKind::GpState => Box::new(GpStateMonitor::new(Arc::clone(self))),
            MonitorKind::AvgReward { window } => Box::new(AvgRewardMonitor::new(window)),
        }
    }
}
