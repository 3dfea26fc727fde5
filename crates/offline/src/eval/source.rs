//! Where an evaluation's runs come from. One code path serves both: the Rust simulator under
//! a fixed controller (quick, no Python) and recordings of gymnasium runs under learned
//! policies (`bench/agents/record.py`), all four of the paper's environments.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::ProtocolError;
use crate::sim::{EnvParams, Rollout};
use envdrift_core::data::{Transition, read_transitions};
use envdrift_core::model::LabelTransform;

/// One model's data: its training run, a separate reference run of the training environment,
/// and the production runs that drift at the source's `drift_at`.
#[derive(Debug, Clone)]
pub struct ModelData {
    pub training: Vec<Transition>,
    pub reference: Vec<Transition>,
    /// A longer undrifted run for false-alarm calibration (variants with a `budget`), when
    /// the source has one; otherwise those calibrate on `reference`.
    pub calibration: Option<Vec<Transition>>,
    /// Long undrifted runs that no fit or calibration sees, on which variants with a budget
    /// measure their realized false-alarm rate (empty when the source has none).
    pub undrifted: Vec<Vec<Transition>>,
    pub production: Vec<Vec<Transition>>,
    /// The base seed of this model's runs; production run `r` seeds its detectors with
    /// `seed + 10 + r`.
    pub seed: u64,
}

/// A set of models' runs for one environment.
pub trait DataSource: Sync {
    /// The environment's short name (`pendulum`, `mountain-car`, `lunar-lander`, `reacher`).
    fn env(&self) -> &str;
    fn models(&self) -> usize;
    fn drift_at(&self) -> u64;
    /// The label cleaning the source prescribes, if it says; otherwise it is recognised from
    /// the training data.
    fn label_transform(&self) -> Option<Option<LabelTransform>> {
        None
    }
    /// The action dimension the source's drift changes, when it changes one only (a
    /// single-dimension drift, `record.py --drift NAME`): the evaluation then counts how often
    /// an alarm's attribution names it. `None` for drifts of the whole dynamics (the paper's).
    fn drifted_action(&self) -> Option<usize> {
        None
    }
    /// Model `m`'s runs. Called once per model, possibly from several threads.
    fn load(&self, m: usize) -> Result<ModelData, ProtocolError>;
    /// A line for the record: where the runs came from.
    fn describe(&self) -> String;
}

/// The simulator: model `m` trains on simulator seed `seed + 100 m`, its reference run is
/// `+ 1`, its production runs `+ 10 + r`.
#[derive(Debug, Clone)]
pub struct SimSource {
    pub train_env: EnvParams,
    pub drifted_env: EnvParams,
    pub models: usize,
    pub runs_per_model: usize,
    pub train_steps: u64,
    pub reference_steps: u64,
    pub production_steps: u64,
    pub drift_at: u64,
    pub seed: u64,
}

impl DataSource for SimSource {
    fn env(&self) -> &str {
        self.train_env.kind().name()
    }

    fn models(&self) -> usize {
        self.models
    }

    fn drift_at(&self) -> u64 {
        self.drift_at
    }

    fn label_transform(&self) -> Option<Option<LabelTransform>> {
        Some(None)
    }

    fn load(&self, m: usize) -> Result<ModelData, ProtocolError> {
        let base = self.seed + 100 * m as u64;
        let run = |seed, steps| {
            Rollout::new(&self.train_env, seed)?
                .take(steps as usize)
                .collect::<Result<Vec<_>, _>>()
        };
        let training = run(base, self.train_steps)?;
        let reference = run(base + 1, self.reference_steps)?;
        let production = (0..self.runs_per_model)
            .map(|r| {
                Rollout::new(&self.train_env, base + 10 + r as u64)?
                    .with_drift(self.drift_at, &self.drifted_env)?
                    .take(self.production_steps as usize)
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ModelData {
            training,
            reference,
            calibration: None,
            undrifted: Vec::new(),
            production,
            seed: base,
        })
    }

    fn describe(&self) -> String {
        format!(
            "simulated {} under the fixed controller, drift {} at step {}",
            self.env(),
            self.drifted_env.describe_changes(),
            self.drift_at
        )
    }
}

/// The recording format's name in `manifest.json`.
pub const RECORDING_FORMAT: &str = "envdrift-recording/1";

/// `manifest.json` of a recorded set (written by `bench/agents/record.py`; see
/// `docs/evaluation.md`).
#[derive(Debug, Clone, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub env: String,
    #[serde(default)]
    pub gym_id: String,
    #[serde(default)]
    pub policy: String,
    #[serde(default)]
    pub policy_file: String,
    #[serde(default)]
    pub drift: String,
    pub drift_at: u64,
    #[serde(default)]
    pub seed_base: u64,
    pub label_transform: Option<String>,
    pub models: Vec<ManifestModel>,
    /// Episode returns per run kind, for the record (not used by the evaluation).
    #[serde(default)]
    pub returns: serde_json::Value,
    /// A single-dimension drift's name (`record.py --drift NAME`), with the action dimension
    /// it changes; the paper's sets have neither.
    #[serde(default)]
    pub drift_name: Option<String>,
    #[serde(default)]
    pub drifted_action: Option<usize>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct ManifestModel {
    pub seed: u64,
    pub train: String,
    pub reference: String,
    pub production: Vec<String>,
    /// A long undrifted run for calibration (`record.py --calibration-steps`).
    #[serde(default)]
    pub calibration: Option<String>,
    /// Long undrifted runs no calibration sees (`record.py --undrifted-runs`).
    #[serde(default)]
    pub undrifted: Vec<String>,
}

/// A recorded set on disk: `DIR/manifest.json` and the transition files it names.
#[derive(Debug, Clone)]
pub struct RecordingSource {
    pub dir: PathBuf,
    pub manifest: Manifest,
    label: Option<LabelTransform>,
    /// Use at most this many models, runs per model, training and reference rows.
    pub max_models: usize,
    pub max_runs: usize,
    pub max_train_rows: usize,
    pub max_reference_rows: usize,
}

impl RecordingSource {
    /// Reads and checks `DIR/manifest.json`; the transition files are read by [`load`].
    ///
    /// [`load`]: DataSource::load
    pub fn open(dir: &Path) -> Result<Self, ProtocolError> {
        let path = dir.join("manifest.json");
        let bytes = std::fs::read(&path)
            .map_err(|e| ProtocolError::Other(format!("{}: {e}", path.display())))?;
        let manifest: Manifest = serde_json::from_slice(&bytes)
            .map_err(|e| ProtocolError::Other(format!("{}: {e}", path.display())))?;
        if manifest.format != RECORDING_FORMAT {
            return Err(ProtocolError::Other(format!(
                "{}: format `{}` is not {RECORDING_FORMAT}",
                path.display(),
                manifest.format
            )));
        }
        if manifest.models.is_empty() || manifest.models.iter().any(|m| m.production.is_empty()) {
            return Err(ProtocolError::Other(format!(
                "{}: every model needs at least one production run",
                path.display()
            )));
        }
        let label = match manifest.label_transform.as_deref() {
            None => None,
            Some(name) => Some(
                name.parse::<LabelTransform>()
                    .map_err(|e| ProtocolError::Other(format!("{}: {e}", path.display())))?,
            ),
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            label,
            max_models: usize::MAX,
            max_runs: usize::MAX,
            max_train_rows: usize::MAX,
            max_reference_rows: usize::MAX,
        })
    }

    fn read(&self, name: &str) -> Result<Vec<Transition>, ProtocolError> {
        let path = self.dir.join(name);
        let file = std::fs::File::open(&path)
            .map_err(|e| ProtocolError::Other(format!("{}: {e}", path.display())))?;
        read_transitions(std::io::BufReader::new(file))
            .map_err(|e| ProtocolError::Other(format!("{}: {e}", path.display())))
    }
}

impl DataSource for RecordingSource {
    fn env(&self) -> &str {
        &self.manifest.env
    }

    fn models(&self) -> usize {
        self.manifest.models.len().min(self.max_models)
    }

    fn drift_at(&self) -> u64 {
        self.manifest.drift_at
    }

    fn label_transform(&self) -> Option<Option<LabelTransform>> {
        Some(self.label)
    }

    fn drifted_action(&self) -> Option<usize> {
        self.manifest.drifted_action
    }

    fn load(&self, m: usize) -> Result<ModelData, ProtocolError> {
        let spec = self
            .manifest
            .models
            .get(m)
            .ok_or_else(|| ProtocolError::Other(format!("no model {m} in the manifest")))?;
        let mut training = self.read(&spec.train)?;
        training.truncate(self.max_train_rows);
        let mut reference = self.read(&spec.reference)?;
        reference.truncate(self.max_reference_rows);
        let production = spec
            .production
            .iter()
            .take(self.max_runs)
            .map(|p| self.read(p))
            .collect::<Result<Vec<_>, _>>()?;
        for (p, run) in spec.production.iter().zip(&production) {
            if (run.len() as u64) <= self.manifest.drift_at {
                return Err(ProtocolError::Other(format!(
                    "{}: {} steps, but the drift is at step {}",
                    self.dir.join(p).display(),
                    run.len(),
                    self.manifest.drift_at
                )));
            }
        }
        let calibration = match &spec.calibration {
            Some(c) => Some(self.read(c)?),
            None => None,
        };
        let undrifted = spec
            .undrifted
            .iter()
            .map(|u| self.read(u))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(ModelData {
            training,
            reference,
            calibration,
            undrifted,
            production,
            seed: spec.seed,
        })
    }

    fn describe(&self) -> String {
        format!(
            "recorded {} ({}) under {} ({}), drift {} at step {}, from {}",
            self.manifest.env,
            self.manifest.gym_id,
            self.manifest.policy,
            self.manifest.policy_file,
            self.manifest.drift,
            self.manifest.drift_at,
            self.dir.display()
        )
    }
}
