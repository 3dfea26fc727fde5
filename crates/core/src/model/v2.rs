//! Format version 2, read for compatibility: its score settings had no compression. Loading
//! converts it to the current snapshot with compression off, which is what a v2 model served.

use serde::Deserialize;

use super::{
    LabelTransform, ModelSnapshot, MonitorKind, ReferenceStats, ScoreKind, ScoreSettings,
    TrainingMeta,
};
use crate::gp::GpModel;

#[derive(Deserialize)]
pub(super) struct SnapshotV2 {
    kind: MonitorKind,
    obs_dim: usize,
    action_dim: usize,
    gp: Option<GpModel>,
    label_transform: Option<LabelTransform>,
    score: ScoreSettingsV2,
    reference: ReferenceStats,
    meta: TrainingMeta,
}

#[derive(Deserialize)]
struct ScoreSettingsV2 {
    kind: ScoreKind,
    skip_after_reset: u32,
}

impl SnapshotV2 {
    pub(super) fn upgrade(self) -> ModelSnapshot {
        ModelSnapshot {
            calibration: None,
            kind: self.kind,
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            gp: self.gp,
            label_transform: self.label_transform,
            score: ScoreSettings {
                kind: self.score.kind,
                skip_after_reset: self.score.skip_after_reset,
                compress: 0.0,
            },
            reference: self.reference,
            meta: self.meta,
        }
    }
}

/// A v2 payload of `s` (whose score must not be compressed), for the compatibility tests.
#[cfg(test)]
pub(super) fn encode_v2_payload(s: &ModelSnapshot) -> Vec<u8> {
    #[derive(serde::Serialize)]
    struct W<'a> {
        kind: MonitorKind,
        obs_dim: usize,
        action_dim: usize,
        gp: &'a Option<GpModel>,
        label_transform: Option<LabelTransform>,
        score: (ScoreKind, u32),
        reference: &'a ReferenceStats,
        meta: &'a TrainingMeta,
    }
    let w = W {
        kind: s.kind,
        obs_dim: s.obs_dim,
        action_dim: s.action_dim,
        gp: &s.gp,
        label_transform: s.label_transform,
        score: (s.score.kind, s.score.skip_after_reset),
        reference: &s.reference,
        meta: &s.meta,
    };
    bincode::serde::encode_to_vec(&w, bincode::config::standard()).unwrap_or_default()
}
