//! The paper's experiment on the simulator: train GPAction and GPState on the training
//! environment, then score production runs that drift half-way with every detector and every
//! method (GPAction, GPState, AveStepRew-100, AveStepRew-200) through the same [`Pipeline`]
//! the daemon uses.
//!
//! Unlike the authors' code, everything is seeded and each run's detectors all see the same
//! production run, so methods are compared on identical data.

use std::sync::Arc;

use serde::Serialize;

use super::{RunOutcome, auc, friedman, normalised_scores, run_outcome};
use crate::detect::DetectorSpec;
use crate::model::MonitorKind;
use crate::monitor::{LoadedModel, Pipeline, PipelineOptions, avg_reward_reference};
use crate::sim::{EnvParams, Rollout, SimError};
use crate::train::{FitOptions, TrainConfig, TrainError, train};

/// The methods compared, in the paper's order.
pub const METHODS: [&str; 4] = ["GPAction", "GPState", "AveStepRew100", "AveStepRew200"];

/// One evaluation: an environment, its drift and the protocol's sizes.
#[derive(Debug, Clone)]
pub struct ProtocolConfig {
    pub train_env: EnvParams,
    pub drifted_env: EnvParams,
    /// GP models trained per method (the paper: 3), each on its own training run.
    pub models: usize,
    /// Production runs per model (the paper: 10).
    pub runs_per_model: usize,
    pub train_steps: u64,
    pub reference_steps: u64,
    pub production_steps: u64,
    pub drift_at: u64,
    /// How to fit the GPs; the seed is replaced by each model's own.
    pub fit: FitOptions,
    pub detectors: Vec<DetectorSpec>,
    pub seed: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("training: {0}")]
    Train(#[from] TrainError),
    #[error("{0}")]
    Other(String),
}

/// Observes a long evaluation.
pub trait ProtocolProgress {
    fn stage(&self, _message: &str) {}
}

impl ProtocolProgress for () {}

/// Everything measured, per detector and method.
#[derive(Debug, Clone, Serialize)]
pub struct ProtocolReport {
    pub env: String,
    pub runs: usize,
    pub blocks: Vec<BlockReport>,
    /// Average rank of each method on the normalised score over all (detector, run) rows.
    pub average_ranks: Vec<(String, f64)>,
    pub friedman_chi_square: f64,
    /// AUC of the normalised score, undrifted vs drifted steps, per GP method: mean and sd
    /// over runs.
    pub auc: Vec<(String, f64, f64)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct BlockReport {
    pub detector: String,
    pub methods: Vec<MethodReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct MethodReport {
    pub method: String,
    pub false_alarms_mean: f64,
    pub delay_mean: f64,
    pub score_mean: f64,
    pub detected_runs: usize,
    pub outcomes: Vec<RunOutcome>,
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

/// Runs the protocol. Seeds: model `m` trains on run `seed + 100 m` with reference run
/// `seed + 100 m + 1`; its production run `r` is `seed + 100 m + 10 + r`.
pub fn run_protocol(
    cfg: &ProtocolConfig,
    progress: &dyn ProtocolProgress,
) -> Result<ProtocolReport, ProtocolError> {
    if cfg.drift_at >= cfg.production_steps {
        return Err(ProtocolError::Other(format!(
            "drift_at {} must be below production_steps {}",
            cfg.drift_at, cfg.production_steps
        )));
    }
    let nd = cfg.detectors.len();
    // outcomes[detector][method] over all runs, in run order.
    let mut outcomes: Vec<Vec<Vec<RunOutcome>>> = vec![vec![Vec::new(); METHODS.len()]; nd];
    let mut aucs: Vec<Vec<f64>> = vec![Vec::new(); 2];
    for m in 0..cfg.models {
        let base = cfg.seed + 100 * m as u64;
        progress.stage(&format!(
            "model {}/{}: simulating and training",
            m + 1,
            cfg.models
        ));
        let training = Rollout::new(&cfg.train_env, base)?
            .take(cfg.train_steps as usize)
            .collect::<Result<Vec<_>, _>>()?;
        let reference = Rollout::new(&cfg.train_env, base + 1)?
            .take(cfg.reference_steps as usize)
            .collect::<Result<Vec<_>, _>>()?;
        let mut models: Vec<Arc<LoadedModel>> = Vec::with_capacity(METHODS.len());
        for kind in [MonitorKind::GpAction, MonitorKind::GpState] {
            let tc = TrainConfig {
                kind,
                fit: FitOptions {
                    seed: base,
                    ..cfg.fit.clone()
                },
                label_transform: None,
            };
            let out = train(&training, "simulated", Some(&reference), &tc, &())?;
            models.push(
                LoadedModel::new(out.snapshot).map_err(|e| ProtocolError::Other(e.to_string()))?,
            );
        }
        for window in [100, 200] {
            let r = avg_reward_reference(window, &reference).map_err(ProtocolError::Other)?;
            models.push(
                LoadedModel::avg_reward(window, r)
                    .map_err(|e| ProtocolError::Other(e.to_string()))?,
            );
        }
        for r in 0..cfg.runs_per_model {
            let run_seed = base + 10 + r as u64;
            progress.stage(&format!(
                "model {}/{}: production run {}/{}",
                m + 1,
                cfg.models,
                r + 1,
                cfg.runs_per_model
            ));
            let production = Rollout::new(&cfg.train_env, run_seed)?
                .with_drift(cfg.drift_at, &cfg.drifted_env)?
                .take(cfg.production_steps as usize)
                .collect::<Result<Vec<_>, _>>()?;
            for (mi, model) in models.iter().enumerate() {
                for (di, spec) in cfg.detectors.iter().enumerate() {
                    let options = PipelineOptions {
                        sign_filter: true,
                        seed: run_seed,
                    };
                    let mut p = Pipeline::new(Arc::clone(model), spec, options)
                        .map_err(|e| ProtocolError::Other(e.to_string()))?;
                    let mut alarms = Vec::new();
                    let mut scores = Vec::with_capacity(production.len());
                    for tr in &production {
                        let o = p
                            .step(&tr.as_ref())
                            .map_err(|e| ProtocolError::Other(e.to_string()))?;
                        if o.alarm {
                            alarms.push(o.step);
                        }
                        scores.push(o.score);
                    }
                    outcomes[di][mi].push(run_outcome(&alarms, cfg.drift_at, 4000));
                    if di == 0 && mi < 2 {
                        let split = cfg.drift_at as usize;
                        let before: Vec<f64> = scores[..split].iter().flatten().copied().collect();
                        let after: Vec<f64> = scores[split..].iter().flatten().copied().collect();
                        if let Some(a) = auc(&before, &after) {
                            aucs[mi].push(a);
                        }
                    }
                }
            }
        }
    }
    let runs = cfg.models * cfg.runs_per_model;
    let mut blocks = Vec::with_capacity(nd);
    let mut rank_rows: Vec<Vec<f64>> = Vec::new();
    for (di, spec) in cfg.detectors.iter().enumerate() {
        let flat: Vec<RunOutcome> = outcomes[di].iter().flatten().copied().collect();
        let s = normalised_scores(&flat);
        for r in 0..runs {
            rank_rows.push((0..METHODS.len()).map(|mi| s[mi * runs + r]).collect());
        }
        let methods = METHODS
            .iter()
            .enumerate()
            .map(|(mi, name)| {
                let o = &outcomes[di][mi];
                MethodReport {
                    method: name.to_string(),
                    false_alarms_mean: mean(o.iter().map(|x| x.false_alarms as f64)),
                    delay_mean: mean(o.iter().map(|x| x.delay as f64)),
                    score_mean: mean(s[mi * runs..(mi + 1) * runs].iter().copied()),
                    detected_runs: o.iter().filter(|x| x.detected).count(),
                    outcomes: o.clone(),
                }
            })
            .collect();
        blocks.push(BlockReport {
            detector: spec.name().to_string(),
            methods,
        });
    }
    let f = friedman(&rank_rows);
    let sd = |v: &[f64]| {
        let m = mean(v.iter().copied());
        if v.len() < 2 {
            return 0.0;
        }
        (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    };
    Ok(ProtocolReport {
        env: cfg.train_env.kind().name().to_string(),
        runs,
        blocks,
        average_ranks: METHODS
            .iter()
            .map(|m| m.to_string())
            .zip(f.average_ranks)
            .collect(),
        friedman_chi_square: f.chi_square,
        auc: ["GPAction", "GPState"]
            .iter()
            .zip(&aucs)
            .map(|(m, v)| (m.to_string(), mean(v.iter().copied()), sd(v)))
            .collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::EnvKind;

    #[test]
    fn a_small_protocol_runs_and_is_deterministic() {
        let cfg = ProtocolConfig {
            train_env: EnvParams::defaults(EnvKind::Pendulum),
            drifted_env: EnvParams::paper_drift(EnvKind::Pendulum),
            models: 1,
            runs_per_model: 2,
            train_steps: 150,
            reference_steps: 300,
            production_steps: 500,
            drift_at: 250,
            fit: FitOptions {
                inducing: 5,
                lbfgs: crate::train::LbfgsOptions {
                    max_iters: 15,
                    ..Default::default()
                },
                ..FitOptions::default()
            },
            detectors: vec![
                DetectorSpec::default_for("page-hinkley").unwrap(),
                DetectorSpec::default_for("adwin").unwrap(),
            ],
            seed: 3,
        };
        let a = run_protocol(&cfg, &()).unwrap();
        assert_eq!(a.runs, 2);
        assert_eq!(a.blocks.len(), 2);
        for b in &a.blocks {
            assert_eq!(b.methods.len(), 4);
            for m in &b.methods {
                assert_eq!(m.outcomes.len(), 2);
                assert!(m.outcomes.iter().all(|o| o.delay <= 4000));
            }
        }
        let ranks: f64 = a.average_ranks.iter().map(|r| r.1).sum();
        assert!(
            (ranks - 10.0).abs() < 1e-9,
            "ranks of 4 methods sum to 10, got {ranks}"
        );
        let b = run_protocol(&cfg, &()).unwrap();
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
    }
}
