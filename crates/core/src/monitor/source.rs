//! Where a monitor's model comes from, said once for `replay`, the daemon's configuration and
//! evaluation, so the same AveStepRew monitor is built the same way (and has the same model id)
//! whichever of them asks.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::{LoadedModel, avg_reward_reference};
use crate::data::read_transitions;
use crate::model::{GivenStatsError, ReferenceStats, SnapshotError};

/// The largest AveStepRew window: each agent keeps that many rewards.
pub const MAX_WINDOW: usize = crate::model::MAX_AVG_REWARD_WINDOW;

/// A monitor's model: a trained file, or AveStepRew, which needs only reference statistics.
#[derive(Debug, Clone, PartialEq)]
pub enum ModelSource {
    /// A model file written by `envdrift train` (GPAction or GPState).
    File(PathBuf),
    /// AveStepRew-`window`.
    AvgReward {
        window: usize,
        reference: RewardReference,
    },
}

/// The reference statistics of AveStepRew's windowed mean reward.
#[derive(Debug, Clone, PartialEq)]
pub enum RewardReference {
    /// Stated: `mu` and `sigma` (checked by [`ReferenceStats::given`]).
    Given { mu: f64, sigma: f64 },
    /// Measured on a reference run of the training environment (a transition file).
    Run(PathBuf),
}

/// Why a source gives no model. [`SourceError::field`] names the setting at fault.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("must be in 1..={MAX_WINDOW}, got {0}")]
    Window(usize),
    #[error(transparent)]
    Given(#[from] GivenStatsError),
    #[error(transparent)]
    Model(#[from] SnapshotError),
    #[error("{path}: {message}")]
    Reference { path: String, message: String },
}

impl SourceError {
    /// The setting's name under the source: `model`, `window`, `mu`, `sigma`, `reference`.
    pub fn field(&self) -> &'static str {
        match self {
            SourceError::Window(_) => "window",
            SourceError::Given(e) => e.field(),
            SourceError::Model(_) => "model",
            SourceError::Reference { .. } => "reference",
        }
    }
}

impl ModelSource {
    /// Checks what can be checked without reading a file.
    pub fn validate(&self) -> Result<(), SourceError> {
        match self {
            ModelSource::File(_) => Ok(()),
            ModelSource::AvgReward { window, reference } => {
                if *window == 0 || *window > MAX_WINDOW {
                    return Err(SourceError::Window(*window));
                }
                if let RewardReference::Given { mu, sigma } = reference {
                    ReferenceStats::given(*mu, *sigma)?;
                }
                Ok(())
            }
        }
    }

    /// Loads (or builds) the model. Blocking: reads the model or reference file.
    pub fn load(&self) -> Result<Arc<LoadedModel>, SourceError> {
        self.validate()?;
        match self {
            ModelSource::File(path) => Ok(LoadedModel::load(path)?),
            ModelSource::AvgReward { window, reference } => {
                let stats = match reference {
                    RewardReference::Given { mu, sigma } => ReferenceStats::given(*mu, *sigma)?,
                    RewardReference::Run(path) => reward_reference(*window, path)?,
                };
                Ok(LoadedModel::avg_reward(*window, stats)?)
            }
        }
    }

    /// Whether [`ModelSource::reference_run`] has a run to read (without reading it).
    pub fn has_reference_run(&self) -> bool {
        matches!(
            self,
            ModelSource::AvgReward {
                reference: RewardReference::Run(_),
                ..
            }
        )
    }

    /// The reference run an AveStepRew source reads its statistics from, read again: the
    /// undrifted episodes a calibration can resample. `None` for a model file (its snapshot
    /// holds its calibration reference, if any) and for given statistics.
    pub fn reference_run(&self) -> Result<Option<Vec<crate::data::Transition>>, SourceError> {
        let ModelSource::AvgReward {
            reference: RewardReference::Run(path),
            ..
        } = self
        else {
            return Ok(None);
        };
        let bad = |message: String| SourceError::Reference {
            path: path.display().to_string(),
            message,
        };
        let f = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
        read_transitions(std::io::BufReader::new(f))
            .map(Some)
            .map_err(|e| bad(e.to_string()))
    }

    /// Where the model came from, for `/agents`, logs and `serve --check`.
    pub fn describe(&self) -> String {
        match self {
            ModelSource::File(path) => path.display().to_string(),
            ModelSource::AvgReward { window, .. } => format!("avg_reward window {window}"),
        }
    }

    /// The file this source reads, if any (configurations resolve it against their folder).
    pub fn path_mut(&mut self) -> Option<&mut PathBuf> {
        match self {
            ModelSource::File(path)
            | ModelSource::AvgReward {
                reference: RewardReference::Run(path),
                ..
            } => Some(path),
            ModelSource::AvgReward {
                reference: RewardReference::Given { .. },
                ..
            } => None,
        }
    }
}

fn reward_reference(window: usize, path: &Path) -> Result<ReferenceStats, SourceError> {
    let bad = |message: String| SourceError::Reference {
        path: path.display().to_string(),
        message,
    };
    let f = std::fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let rows = read_transitions(std::io::BufReader::new(f)).map_err(|e| bad(e.to_string()))?;
    avg_reward_reference(window, &rows).map_err(bad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_avg_reward_source_gives_the_same_model_id() {
        let src = ModelSource::AvgReward {
            window: 10,
            reference: RewardReference::Given {
                mu: -0.5,
                sigma: 0.25,
            },
        };
        let (a, b) = (src.load().unwrap(), src.load().unwrap());
        assert_eq!(a.id, b.id);
        let direct = LoadedModel::avg_reward(10, ReferenceStats::given(-0.5, 0.25).unwrap());
        assert_eq!(direct.unwrap().id, a.id);
    }

    #[test]
    fn errors_name_the_setting() {
        let avg = |window, mu, sigma| ModelSource::AvgReward {
            window,
            reference: RewardReference::Given { mu, sigma },
        };
        assert_eq!(avg(0, 0.0, 1.0).validate().unwrap_err().field(), "window");
        assert_eq!(
            avg(MAX_WINDOW + 1, 0.0, 1.0)
                .validate()
                .unwrap_err()
                .field(),
            "window"
        );
        assert_eq!(avg(5, f64::NAN, 1.0).load().unwrap_err().field(), "mu");
        assert_eq!(avg(5, 0.0, 0.0).load().unwrap_err().field(), "sigma");
        let missing = ModelSource::AvgReward {
            window: 5,
            reference: RewardReference::Run("/nonexistent/ref.jsonl".into()),
        };
        assert_eq!(missing.load().unwrap_err().field(), "reference");
        let e = ModelSource::File("/nonexistent/m.envdrift".into())
            .load()
            .unwrap_err();
        assert_eq!(e.field(), "model");
    }
}
