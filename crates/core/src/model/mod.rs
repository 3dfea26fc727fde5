//! The model snapshot: everything a monitor needs at run time, in one versioned file.
//!
//! A snapshot says which monitor it serves (GPAction, GPState or AveStepRew), the agent's
//! observation and action dimensions, the fitted GP (standardiser, per-output hyperparameters,
//! inducing inputs, `q(u)`, prediction cache), the reference statistics of the monitoring score
//! and how the model was made. See `docs/model-format.md` for the byte layout.

mod calibration;
mod reference;
mod score;
mod snapshot;
mod synthetic;
mod v1;
mod v2;
mod v4;

pub use calibration::{
    BootstrapCount, CALIBRATION_METHOD, CalibratedDetector, Calibration, CalibrationReference,
    CalibrationValues,
};
pub use reference::{GivenStatsError, ReferenceStats};
pub use score::{ScoreKind, ScoreSettings};
pub use snapshot::{FORMAT_VERSION, MAGIC, SnapshotError};
pub use synthetic::synthetic_snapshot;

use serde::{Deserialize, Serialize};

use crate::gp::{GpError, GpModel};

/// Which score a model produces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum MonitorKind {
    /// Predict `A_t` from `(S_t, S_{t+1} - S_t)`; score the action MSE. The paper's method.
    GpAction,
    /// Predict `S_{t+1} - S_t` from `(S_t, A_t)`; score the state-change MSE. A baseline.
    GpState,
    /// Mean of the last `window` step rewards. A baseline; needs no GP.
    AvgReward { window: usize },
}

impl MonitorKind {
    /// Short name used in the CLI, metrics labels and docs.
    pub fn name(&self) -> String {
        match self {
            MonitorKind::GpAction => "gp-action".into(),
            MonitorKind::GpState => "gp-state".into(),
            MonitorKind::AvgReward { window } => format!("avg-reward-{window}"),
        }
    }

    /// GP input and output dimensions for an agent with these observation and action sizes.
    pub fn gp_dims(&self, obs_dim: usize, action_dim: usize) -> Option<(usize, usize)> {
        match self {
            MonitorKind::GpAction => Some((2 * obs_dim, action_dim)),
            MonitorKind::GpState => Some((obs_dim + action_dim, obs_dim)),
            MonitorKind::AvgReward { .. } => None,
        }
    }
}

/// A label cleaning applied to recorded actions before they are used as GP targets or
/// compared with predictions (the environment itself always got the raw action).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LabelTransform {
    /// The paper's LunarLander (continuous) cleaning: main engine `a0 < 0 -> -1e-5`, side
    /// engine `-0.5 < a1 < 0.5 -> 0`. Both are the ranges where the engine is off.
    LunarLander,
}

impl LabelTransform {
    /// Applies the cleaning in place (no allocation).
    pub fn apply(&self, action: &mut [f64]) {
        match self {
            LabelTransform::LunarLander => {
                if let Some(a0) = action.first_mut()
                    && *a0 < 0.0
                {
                    *a0 = -1e-5;
                }
                if let Some(a1) = action.get_mut(1)
                    && *a1 > -0.5
                    && *a1 < 0.5
                {
                    *a1 = 0.0;
                }
            }
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            LabelTransform::LunarLander => "lunar-lander",
        }
    }

    /// The cleaning an agent's recorded data calls for, recognised from the data itself, so
    /// that a user need not know that LunarLander's engines have dead zones (its GPAction AUC
    /// was 0.62 without the cleaning, 0.76 with it). LunarLander (continuous) is recognised by
    /// its shape: 8 observations whose last two (the legs' ground contacts) are only ever 0 or
    /// 1, some contact seen, and 2 actions. `None` for anything else.
    pub fn recognise<'a>(
        rows: impl IntoIterator<Item = crate::data::TransitionRef<'a>>,
    ) -> Option<Self> {
        let mut contact = false;
        let mut any = false;
        for tr in rows {
            any = true;
            if tr.obs.len() != 8 || tr.action.len() != 2 {
                return None;
            }
            for obs in [tr.obs, tr.next_obs] {
                for &leg in &obs[6..8] {
                    if leg != 0.0 && leg != 1.0 {
                        return None;
                    }
                    contact |= leg == 1.0;
                }
            }
        }
        (any && contact).then_some(LabelTransform::LunarLander)
    }
}

impl std::str::FromStr for LabelTransform {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lunar-lander" => Ok(LabelTransform::LunarLander),
            _ => Err(format!(
                "unknown label transform `{s}` (expected lunar-lander)"
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::TransitionRef;

    fn tr<'a>(obs: &'a [f64], action: &'a [f64]) -> TransitionRef<'a> {
        TransitionRef {
            obs,
            action,
            reward: 0.0,
            next_obs: obs,
            terminated: false,
            truncated: false,
        }
    }

    #[test]
    fn recognises_lunar_lander_by_its_leg_contacts() {
        let flying = [0.1, 1.2, 0.0, -0.3, 0.01, 0.0, 0.0, 0.0];
        let landed = [0.1, 0.0, 0.0, 0.0, 0.01, 0.0, 1.0, 1.0];
        let a = [0.2, -0.7];
        assert_eq!(
            LabelTransform::recognise([tr(&flying, &a), tr(&landed, &a)]),
            Some(LabelTransform::LunarLander)
        );
        // Never touching down: nothing shows it is LunarLander.
        assert_eq!(LabelTransform::recognise([tr(&flying, &a)]), None);
        // A contact column with another value is not a contact flag.
        let other = [0.1, 0.0, 0.0, 0.0, 0.01, 0.0, 0.5, 1.0];
        assert_eq!(
            LabelTransform::recognise([tr(&landed, &a), tr(&other, &a)]),
            None
        );
        assert_eq!(LabelTransform::recognise([tr(&landed, &[0.1])]), None);
        assert_eq!(LabelTransform::recognise(std::iter::empty()), None);
        assert_eq!("lunar-lander".parse(), Ok(LabelTransform::LunarLander));
    }
}

/// How and from what a model was made. Not used for prediction; for the record and `inspect`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainingMeta {
    /// SHA-256 (hex) of the training file's bytes.
    pub data_sha256: String,
    /// Rows in the training file, and how many of them were fitted on (the rest held out).
    pub rows: u64,
    pub train_rows: u64,
    pub seed: u64,
    /// Seconds since the Unix epoch when the model was written.
    pub created_unix: u64,
    /// The envdrift version that wrote it.
    pub created_by: String,
    /// Held-out mean squared error per output (empty when not measured).
    pub heldout_mse: Vec<f64>,
    /// Held-out mean negative log predictive density per output (empty when not measured).
    pub heldout_nlpd: Vec<f64>,
    /// Free-form facts about the fit (optimiser iterations, final bound, ...).
    pub notes: Vec<(String, String)>,
}

/// The largest observation or action dimension a model may declare (what the binary step
/// batch's header can carry).
pub const MAX_DIM: usize = u16::MAX as usize;

/// The longest AveStepRew window a model may declare (the configuration's bound too).
pub const MAX_AVG_REWARD_WINDOW: usize = 1_000_000;

/// A trained monitor, as stored on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSnapshot {
    pub kind: MonitorKind,
    /// The agent's observation and action sizes; 0 for AveStepRew, which reads only rewards.
    pub obs_dim: usize,
    pub action_dim: usize,
    /// Present for GPAction and GPState, absent for AveStepRew.
    pub gp: Option<GpModel>,
    pub label_transform: Option<LabelTransform>,
    /// How a transition becomes a score (the reference statistics are of this score).
    pub score: ScoreSettings,
    pub reference: ReferenceStats,
    pub meta: TrainingMeta,
    /// The detectors' false-alarm calibration, when one was made (`train
    /// --false-alarm-every`, `calibrate`). Not part of the model's id: it sets how the
    /// detectors read the score, not the score, so a recalibrated model keeps its id (and its
    /// agents' checkpoints, whose detectors restart if their parameters changed).
    pub calibration: Option<Calibration>,
}

impl ModelSnapshot {
    /// Checks that the parts fit together: GP dimensions match the monitor kind and agent
    /// dimensions, reference statistics are usable.
    pub fn validate(&self) -> Result<(), SnapshotError> {
        // The binary wire format's bound too. Past it a file of a few hundred bytes (the
        // standardiser's raw width is a number, not a list) declared a GP input that every
        // agent's pipeline then allocated: an out-of-memory abort at load (found by fuzzing).
        if self.obs_dim > MAX_DIM || self.action_dim > MAX_DIM {
            return Err(SnapshotError::Invalid(format!(
                "observation and action dimensions must be at most {MAX_DIM}, got {} and {}",
                self.obs_dim, self.action_dim
            )));
        }
        let needs_dims = !matches!(self.kind, MonitorKind::AvgReward { .. });
        if needs_dims && (self.obs_dim == 0 || self.action_dim == 0) {
            return Err(SnapshotError::Invalid(format!(
                "observation and action dimensions must be positive, got {} and {}",
                self.obs_dim, self.action_dim
            )));
        }
        match (self.kind.gp_dims(self.obs_dim, self.action_dim), &self.gp) {
            (Some((din, dout)), Some(gp)) => {
                gp.validate().map_err(SnapshotError::Gp)?;
                if gp.input_dim() != din || gp.output_dim() != dout {
                    return Err(SnapshotError::Invalid(format!(
                        "{} with obs_dim {} and action_dim {} needs a GP {din} -> {dout}, the file has {} -> {}",
                        self.kind.name(),
                        self.obs_dim,
                        self.action_dim,
                        gp.input_dim(),
                        gp.output_dim()
                    )));
                }
            }
            (Some(_), None) => {
                return Err(SnapshotError::Invalid(format!(
                    "{} needs a GP, the file has none",
                    self.kind.name()
                )));
            }
            (None, Some(_)) => {
                return Err(SnapshotError::Invalid(format!(
                    "{} takes no GP, the file has one",
                    self.kind.name()
                )));
            }
            (None, None) => {}
        }
        if let MonitorKind::AvgReward { window: 0 } = self.kind {
            return Err(SnapshotError::Invalid(
                "avg-reward window must be at least 1".into(),
            ));
        }
        // Each agent's monitor allocates its window: a file claiming a window of 2^60 was an
        // out-of-memory abort at load (found by fuzzing).
        if let MonitorKind::AvgReward { window } = self.kind
            && window > MAX_AVG_REWARD_WINDOW
        {
            return Err(SnapshotError::Invalid(format!(
                "avg-reward window must be at most {MAX_AVG_REWARD_WINDOW}, got {window}"
            )));
        }
        self.score.validate().map_err(SnapshotError::Invalid)?;
        if let Some(c) = &self.calibration {
            c.validate().map_err(SnapshotError::Invalid)?;
        }
        self.reference.validate().map_err(SnapshotError::Invalid)
    }

    /// Writes the snapshot in the versioned file format.
    pub fn to_bytes(&self) -> Result<Vec<u8>, SnapshotError> {
        snapshot::encode(self)
    }

    /// Reads and validates a snapshot; any damage gives an error, never a panic.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, SnapshotError> {
        snapshot::decode(bytes)
    }

    pub fn save(&self, path: &std::path::Path) -> Result<(), SnapshotError> {
        snapshot::save(self, path)
    }

    pub fn load(path: &std::path::Path) -> Result<Self, SnapshotError> {
        snapshot::load(path)
    }

    /// A short stable identifier of the model's content: the first 12 hex digits of the SHA-256
    /// of the payload with the creation time and writer blanked, as shown in alarms and
    /// metrics, so an alarm names the exact model that raised it, and the same model written
    /// twice has one id.
    pub fn id(&self) -> Result<String, SnapshotError> {
        snapshot::model_id(self)
    }
}

impl From<GpError> for SnapshotError {
    fn from(e: GpError) -> Self {
        SnapshotError::Gp(e)
    }
}
