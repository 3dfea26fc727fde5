//! Monitors as configured: the model each serves (a snapshot file, or AveStepRew built from the
//! config), the detector and the agents it watches. Loaded at start and again on reload.

use std::sync::Arc;

use super::config::{AvgRewardConfig, MonitorConfig, pattern_matches};
use crate::data::read_transitions;
use crate::detect::DetectorSpec;
use crate::model::{ModelSnapshot, MonitorKind, ReferenceStats, TrainingMeta};
use crate::monitor::{LoadedModel, Pipeline, PipelineOptions, score_all};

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

impl MonitorDef {
    pub fn matches(&self, agent: &str) -> bool {
        self.patterns.iter().any(|p| pattern_matches(p, agent))
    }

    pub fn kind_name(&self) -> String {
        self.model.kind().name()
    }

    /// A fresh pipeline for one agent. Randomised detectors (KSWIN's sampling, Prob CUSUM's
    /// seed draws) get the configured seed mixed with the agent's name, so agents do not all
    /// draw the same positions, yet a restart draws them again exactly.
    pub fn pipeline(&self, agent: &str) -> Result<Pipeline, String> {
        let mut options = self.options;
        options.seed ^= fnv1a(agent.as_bytes());
        Pipeline::new(Arc::clone(&self.model), &self.detector, options).map_err(|e| e.to_string())
    }
}

/// Loads one monitor; the error says which key of `monitor[index]` and why.
pub fn load(index: usize, cfg: &MonitorConfig) -> Result<MonitorDef, String> {
    let key = format!("monitor[{index}] ({})", cfg.name);
    let (model, source) = match (&cfg.model, &cfg.avg_reward) {
        (Some(path), _) => {
            let m = LoadedModel::load(path).map_err(|e| format!("{key}.model: {e}"))?;
            (m, path.display().to_string())
        }
        (None, Some(a)) => (
            avg_reward_model(a).map_err(|e| format!("{key}.avg_reward: {e}"))?,
            format!("avg_reward window {}", a.window),
        ),
        (None, None) => return Err(format!("{key}: needs `model` or `avg_reward`")),
    };
    cfg.options
        .validate()
        .map_err(|e| format!("{key}.options: {e}"))?;
    let def = MonitorDef {
        name: cfg.name.clone(),
        patterns: cfg.agents.clone(),
        model,
        detector: cfg.detector.clone(),
        options: cfg.options,
        source,
        config: cfg.clone(),
    };
    // Build one pipeline now so a bad detector parameter fails at start, not at the first step.
    def.pipeline("")
        .map_err(|e| format!("{key}.detector: {e}"))?;
    Ok(def)
}

/// AveStepRew-W needs no GP: a snapshot with the window and reference statistics, given or
/// scored from a reference transition file.
fn avg_reward_model(a: &AvgRewardConfig) -> Result<Arc<LoadedModel>, String> {
    let kind = MonitorKind::AvgReward { window: a.window };
    let snapshot = |reference| ModelSnapshot {
        kind,
        obs_dim: 1,
        action_dim: 1,
        gp: None,
        label_transform: None,
        score: crate::model::ScoreSettings::PAPER,
        reference,
        meta: TrainingMeta {
            created_by: format!("envdrift {} (config)", env!("CARGO_PKG_VERSION")),
            ..Default::default()
        },
    };
    let reference = match (a.mu, a.sigma, &a.reference) {
        (Some(mu), Some(sigma), None) => ReferenceStats {
            mu,
            sigma,
            sigma_floor: 0.0,
            n: 0,
            sample: Vec::new(),
        },
        (None, None, Some(path)) => {
            let f = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let trs = read_transitions(std::io::BufReader::new(f))
                .map_err(|e| format!("{}: {e}", path.display()))?;
            // Score with placeholder statistics; only the raw scores are used.
            let probe = LoadedModel::new(snapshot(ReferenceStats {
                mu: 0.0,
                sigma: 1.0,
                sigma_floor: 0.0,
                n: 0,
                sample: Vec::new(),
            }))
            .map_err(|e| e.to_string())?;
            let scores = score_all(&probe, trs.iter().map(|t| t.as_ref()))
                .map_err(|(i, e)| format!("{}: transition {i}: {e}", path.display()))?;
            ReferenceStats::from_scores(&scores).map_err(|e| format!("{}: {e}", path.display()))?
        }
        _ => return Err("give `mu` and `sigma`, or `reference`".into()),
    };
    LoadedModel::new(snapshot(reference)).map_err(|e| e.to_string())
}

/// Loads every configured monitor; stops at the first error.
pub fn load_all(cfgs: &[MonitorConfig]) -> Result<Vec<Arc<MonitorDef>>, String> {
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
