//! Monitors as configured: the model each serves (a snapshot file, or AveStepRew built from the
//! config), the detector and the agents it watches. Loaded at start and again on reload.

use std::sync::Arc;

use super::config::{MonitorConfig, pattern_matches, source_key};
use crate::detect::{DetectorError, DetectorSpec};
use crate::monitor::{LoadedModel, OptionsError, Pipeline, PipelineOptions, SourceError};

/// A monitor ready to make pipelines for new agents. Shared (`Arc`) by every agent's slot.
#[derive(Debug)]
pub struct MonitorDef {
    pub name: String,
    pub patterns: Vec<String>,
    pub model: Arc<LoadedModel>,
    pub detector: DetectorSpec,
    pub options: PipelineOptions,
    /// Where the model came from, for `/agents` and logs.
    pub source: String,
    /// The configuration it was built from, to tell on reload whether anything changed.
    pub config: MonitorConfig,
}

/// Why a configured monitor could not be loaded; shown as `monitor[i] (name).key: why`.
#[derive(Debug, thiserror::Error)]
#[error("monitor[{index}] ({name}).{key}: {cause}")]
pub struct LoadError {
    pub index: usize,
    pub name: String,
    /// The key at fault: `model`, `avg_reward.<key>`, `options` or `detector`.
    pub key: String,
    /// Boxed: the snapshot error inside can be large, and loading returns this often.
    #[source]
    pub cause: Box<LoadCause>,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadCause {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Options(#[from] OptionsError),
    #[error(transparent)]
    Detector(#[from] DetectorError),
    /// On reload: the new model's sizes are not those of the agents the running one serves.
    #[error(
        "the new model takes observations of {} and actions of {}, the agents this monitor serves send {} and {}; the running model is kept (a restart, or a monitor under a new name, changes the dimensions)",
        new.0, new.1, running.0, running.1
    )]
    Dimensions {
        running: (usize, usize),
        new: (usize, usize),
    },
}

impl MonitorDef {
    pub fn matches(&self, agent: &str) -> bool {
        self.patterns.iter().any(|p| pattern_matches(p, agent))
    }

    pub fn kind_name(&self) -> String {
        self.model.kind().name()
    }

    /// The observation and action sizes its model takes; `None` for a monitor that reads only
    /// rewards (AveStepRew), which has no sizes to check.
    pub fn dims(&self) -> Option<(usize, usize)> {
        let s = &self.model.snapshot;
        s.gp.is_some().then_some((s.obs_dim, s.action_dim))
    }

    /// A fresh pipeline for one agent. Randomised detectors (KSWIN's sampling, Prob CUSUM's
    /// seed draws) get the configured seed mixed with the agent's name, so agents do not all
    /// draw the same positions, yet a restart draws them again exactly.
    pub fn pipeline(&self, agent: &str) -> Result<Pipeline, DetectorError> {
        let mut options = self.options;
        options.seed ^= fnv1a(agent.as_bytes());
        Pipeline::new(Arc::clone(&self.model), &self.detector, options)
    }
}

/// Loads one monitor; the error says which key of `monitor[index]` and why.
pub fn load(index: usize, cfg: &MonitorConfig) -> Result<MonitorDef, LoadError> {
    let err = |key: &str, cause| LoadError {
        index,
        name: cfg.name.clone(),
        key: key.to_string(),
        cause: Box::new(cause),
    };
    let model = cfg
        .source
        .load()
        .map_err(|e| err(&source_key(&cfg.source, &e), LoadCause::Source(e)))?;
    cfg.options
        .validate()
        .map_err(|e| err("options", LoadCause::Options(e)))?;
    let def = MonitorDef {
        name: cfg.name.clone(),
        patterns: cfg.agents.clone(),
        model,
        detector: cfg.detector.clone(),
        options: cfg.options,
        source: cfg.source.describe(),
        config: cfg.clone(),
    };
    // Build one pipeline now so a bad detector parameter fails at start, not at the first step.
    def.pipeline("")
        .map_err(|e| err("detector", LoadCause::Detector(e)))?;
    Ok(def)
}

/// Loads every configured monitor; stops at the first error.
pub fn load_all(cfgs: &[MonitorConfig]) -> Result<Vec<Arc<MonitorDef>>, LoadError> {
    cfgs.iter()
        .enumerate()
        .map(|(i, c)| load(i, c).map(Arc::new))
        .collect()
}

/// FNV-1a, 64 bit: a hash that is the same on every platform and Rust version, unlike std's.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod seed_tests {
    use super::fnv1a;

    #[test]
    fn fnv1a_matches_the_reference_vectors() {
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
    }
}
