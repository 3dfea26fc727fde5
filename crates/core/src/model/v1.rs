//! Format version 1, read for compatibility: it had no score settings, no reference spread
//! floor, and a standardiser over every input column. Loading converts it to the current
//! snapshot with the paper's scoring (MSE of every step), which is what a v1 model served.

use serde::Deserialize;

use super::{
    LabelTransform, ModelSnapshot, MonitorKind, ReferenceStats, ScoreSettings, TrainingMeta,
};
use crate::gp::{GpError, GpModel, SparseGp, Standardizer};

#[derive(Deserialize)]
pub(super) struct SnapshotV1 {
    kind: MonitorKind,
    obs_dim: usize,
    action_dim: usize,
    gp: Option<GpModelV1>,
    label_transform: Option<LabelTransform>,
    reference: ReferenceV1,
    meta: TrainingMeta,
}

#[derive(Deserialize)]
struct GpModelV1 {
    standardizer: StandardizerV1,
    outputs: Vec<SparseGp>,
}

#[derive(Deserialize)]
struct StandardizerV1 {
    mean: Vec<f64>,
    std: Vec<f64>,
}

#[derive(Deserialize)]
struct ReferenceV1 {
    mu: f64,
    sigma: f64,
    n: u64,
    sample: Vec<f64>,
}

impl SnapshotV1 {
    pub(super) fn upgrade(self) -> Result<ModelSnapshot, GpError> {
        let gp = match self.gp {
            Some(g) => Some(GpModel {
                standardizer: Standardizer::all_columns(g.standardizer.mean, g.standardizer.std)?,
                outputs: g.outputs,
            }),
            None => None,
        };
        Ok(ModelSnapshot {
            calibration: None,
            kind: self.kind,
            obs_dim: self.obs_dim,
            action_dim: self.action_dim,
            gp,
            label_transform: self.label_transform,
            score: ScoreSettings::PAPER,
            reference: ReferenceStats {
                mu: self.reference.mu,
                sigma: self.reference.sigma,
                sigma_floor: 0.0,
                n: self.reference.n,
                sample: self.reference.sample,
            },
            meta: self.meta,
        })
    }
}

/// The v1 payload of a snapshot, as a v1 writer produced it: for the compatibility tests.
#[cfg(test)]
pub(super) fn encode_v1_payload(s: &ModelSnapshot) -> Vec<u8> {
    #[derive(serde::Serialize)]
    struct W<'a> {
        kind: MonitorKind,
        obs_dim: usize,
        action_dim: usize,
        gp: Option<(G<'a>, &'a Vec<SparseGp>)>,
        label_transform: Option<LabelTransform>,
        reference: (f64, f64, u64, &'a Vec<f64>),
        meta: &'a TrainingMeta,
    }
    #[derive(serde::Serialize)]
    struct G<'a> {
        mean: &'a Vec<f64>,
        std: &'a Vec<f64>,
    }
    let w = W {
        kind: s.kind,
        obs_dim: s.obs_dim,
        action_dim: s.action_dim,
        gp: s.gp.as_ref().map(|g| {
            (
                G {
                    mean: &g.standardizer.mean,
                    std: &g.standardizer.std,
                },
                &g.outputs,
            )
        }),
        label_transform: s.label_transform,
        reference: (
            s.reference.mu,
            s.reference.sigma,
            s.reference.n,
            &s.reference.sample,
        ),
        meta: &s.meta,
    };
    bincode::serde::encode_to_vec(&w, bincode::config::standard()).unwrap_or_default()
}
