//! Format version 4, read for compatibility: the snapshot before calibrations were stored.
//! Loading converts it to the current snapshot with no calibration, which is what a v4 model
//! served (its detectors ran at their defaults or as configured).
//!
//! The same layout is what a model's id hashes ([`IdContent`]): the id names what the model
//! computes, and the calibration is not part of that, so a v4 file, the same model upgraded,
//! and the same model calibrated have one id.

use serde::{Deserialize, Serialize};

use super::{
    LabelTransform, ModelSnapshot, MonitorKind, ReferenceStats, ScoreSettings, TrainingMeta,
};
use crate::gp::GpModel;

#[derive(Deserialize)]
pub(super) struct SnapshotV4 {
    kind: MonitorKind,
    obs_dim: usize,
    action_dim: usize,
    gp: Option<GpModel>,
    label_transform: Option<LabelTransform>,
    score: ScoreSettings,
    reference: ReferenceStats,
    meta: TrainingMeta,
}

impl SnapshotV4 {
    pub(super) fn upgrade(self) -> ModelSnapshot {
        ModelSnapshot {
            kind: self.kind,
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            gp: self.gp,
            label_transform: self.label_transform,
            score: self.score,
            reference: self.reference,
            meta: self.meta,
            calibration: None,
        }
    }
}

/// A snapshot's fields in format 4's order, borrowed: bincode writes a struct as its fields in
/// order, so this encodes exactly as a v4 payload of the same model.
#[derive(Serialize)]
pub(super) struct IdContent<'a> {
    kind: MonitorKind,
    obs_dim: usize,
    action_dim: usize,
    gp: &'a Option<GpModel>,
    label_transform: Option<LabelTransform>,
    score: &'a ScoreSettings,
    reference: &'a ReferenceStats,
    meta: &'a TrainingMeta,
}

impl<'a> IdContent<'a> {
    pub(super) fn of(s: &'a ModelSnapshot, meta: &'a TrainingMeta) -> Self {
        Self {
            kind: s.kind,
            obs_dim: s.obs_dim,
            action_dim: s.action_dim,
            gp: &s.gp,
            label_transform: s.label_transform,
            score: &s.score,
            reference: &s.reference,
            meta,
        }
    }
}

/// A v4 payload of `s` (its calibration left out), for the compatibility tests.
#[cfg(test)]
pub(super) fn encode_v4_payload(s: &ModelSnapshot) -> Vec<u8> {
    bincode::serde::encode_to_vec(IdContent::of(s, &s.meta), bincode::config::standard())
        .unwrap_or_default()
}
