//! The paper's experiment on any [`DataSource`]: train GPAction and GPState on each model's
//! training run, then score its production runs, which drift part-way, with every detector and
//! every method (GPAction, GPState, AveStepRew-100, AveStepRew-200) through the same
//! [`Pipeline`] the daemon uses, under each scoring and detection [`Variant`].
//!
//! Unlike the authors' code, everything is seeded and each run's detectors all see the same
//! production run, so methods and variants are compared on identical data. Each GP is fitted
//! once and re-scored per variant (only the reference statistics change).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use super::attribution::{attributions_at, summarize};
use super::results::{
    BlockReport, EvalReport, GP_METHODS, METHODS, MethodReport, ModelFit, RealizedRate, TraceSums,
    VariantReport, mean, sd,
};
use super::source::{DataSource, ModelData};
use super::variant::Variant;
use super::{RunOutcome, auc, friedman, normalised_scores, run_outcome};
use crate::sim::SimError;
use crate::train::{FitOptions, Scoring, TrainConfig, TrainError, train, with_scoring};
use envdrift_core::data::Transition;
use envdrift_core::detect::DetectorSpec;
use envdrift_core::model::{LabelTransform, ModelSnapshot, MonitorKind};
use envdrift_core::monitor::{
    Attribution, LoadedModel, Pipeline, PipelineOptions, ScoreScratch, avg_reward_reference,
    output_name,
};

/// The delay counted for a run with no alarm after the drift (the paper's 4000).
pub const MISSED_DELAY: u64 = 4000;

/// Which label cleaning the GPs are fitted with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LabelChoice {
    /// As the source prescribes, else recognised from the training data.
    Auto,
    Fixed(Option<LabelTransform>),
}

/// One evaluation: sizes, fit, detectors and the variants compared.
#[derive(Debug, Clone)]
pub struct ProtocolConfig {
    /// How to fit the GPs; the seed is replaced by each model's own.
    pub fit: FitOptions,
    pub detectors: Vec<DetectorSpec>,
    pub variants: Vec<Variant>,
    pub label: LabelChoice,
    /// Models evaluated at once (each in its own thread; fits then use one thread each).
    pub jobs: usize,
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
pub trait ProtocolProgress: Sync {
    fn stage(&self, _message: &str) {}
}

impl ProtocolProgress for () {}

/// What one model contributes: per variant, per detector, per method, its runs' outcomes;
/// per variant and GP method, AUCs and trace sums.
struct ModelResult {
    fit: ModelFit,
    outcomes: Vec<Vec<Vec<Vec<RunOutcome>>>>,
    aucs: Vec<Vec<Vec<f64>>>,
    traces: Vec<Vec<TraceSums>>,
    label: Option<LabelTransform>,
    /// What the calibrations of budgeted variants warned of.
    calibration_notes: Vec<String>,
    /// Per variant, detector and method: (alarms, steps) over the undrifted runs.
    realized: Vec<Vec<Vec<(u64, u64)>>>,
    /// Per variant, detector and GP method: the attribution of each detected run's first
    /// alarm after the drift.
    attributions: Vec<Vec<Vec<Vec<Attribution>>>>,
}

/// A production run's raw scores under one model (one monitor, in order) and where its
/// episodes end: computed once and fed to every detector and detection variant.
struct ScoredRun {
    raw: Vec<Option<f64>>,
    ends: Vec<bool>,
}

fn score_run(model: &Arc<LoadedModel>, run: &[Transition]) -> Result<ScoredRun, ProtocolError> {
    let mut monitor = model.monitor();
    // The whole run at once: the GP predicts it in batches.
    let trs: Vec<_> = run.iter().map(Transition::as_ref).collect();
    let mut scored = Vec::with_capacity(run.len());
    monitor.score_many(&trs, &mut scored, &mut ScoreScratch::new());
    let mut raw = Vec::with_capacity(run.len());
    for (i, r) in scored.into_iter().enumerate() {
        raw.push(r.map_err(|e| ProtocolError::Other(format!("production step {i}: {e}")))?);
    }
    Ok(ScoredRun {
        raw,
        ends: run.iter().map(|t| t.terminated || t.truncated).collect(),
    })
}

/// One scoring's models (GPAction, GPState re-scored; the AveStepRew ones) and their scored
/// production runs, per model then run.
type Scored = (Scoring, Vec<Arc<LoadedModel>>, Vec<Vec<ScoredRun>>);

/// Runs a detector over a scored run through a fresh pipeline; returns the alarm steps and
/// every step's normalised score.
fn detect_run(
    model: &Arc<LoadedModel>,
    spec: &DetectorSpec,
    options: PipelineOptions,
    run: &ScoredRun,
) -> Result<(Vec<u64>, Vec<Option<f64>>), ProtocolError> {
    let mut p = Pipeline::new(Arc::clone(model), spec, options)
        .map_err(|e| ProtocolError::Other(e.to_string()))?;
    let mut alarms = Vec::new();
    let mut scores = Vec::with_capacity(run.raw.len());
    for (i, (&raw, &end)) in run.raw.iter().zip(&run.ends).enumerate() {
        let o = p
            .step_scored(raw, end)
            .map_err(|e| ProtocolError::Other(format!("production step {i}: {e}")))?;
        if o.alarm {
            alarms.push(o.step);
        }
        scores.push(o.score);
    }
    Ok((alarms, scores))
}

fn loaded(s: ModelSnapshot) -> Result<Arc<LoadedModel>, ProtocolError> {
    LoadedModel::new(s).map_err(|e| ProtocolError::Other(e.to_string()))
}

fn evaluate_model(
    cfg: &ProtocolConfig,
    source: &dyn DataSource,
    m: usize,
    threads: usize,
    progress: &dyn ProtocolProgress,
) -> Result<ModelResult, ProtocolError> {
    let n_models = source.models();
    progress.stage(&format!("model {}/{n_models}: loading", m + 1));
    let data: ModelData = source.load(m)?;
    let label = match cfg.label {
        LabelChoice::Fixed(l) => l,
        LabelChoice::Auto => source.label_transform().unwrap_or_else(|| {
            LabelTransform::recognise(data.training.iter().map(Transition::as_ref))
        }),
    };
    let drift_at = source.drift_at();
    if let Some(k) = source.drifted_action()
        && let Some(first) = data.training.first()
        && k >= first.action.len()
    {
        return Err(ProtocolError::Other(format!(
            "the source's drifted action {k} is not one of the {} action dimensions",
            first.action.len()
        )));
    }
    let mut gp_snapshots = Vec::with_capacity(GP_METHODS);
    let mut heldout_mse: [Vec<f64>; GP_METHODS] = Default::default();
    let mut dropped: [Vec<String>; GP_METHODS] = Default::default();
    for (i, kind) in [MonitorKind::GpAction, MonitorKind::GpState]
        .into_iter()
        .enumerate()
    {
        progress.stage(&format!(
            "model {}/{n_models}: training {} on {} rows",
            m + 1,
            kind.name(),
            data.training.len()
        ));
        let tc = TrainConfig {
            kind,
            fit: FitOptions {
                seed: data.seed,
                threads,
                ..cfg.fit.clone()
            },
            label_transform: label,
            scoring: Scoring::PAPER,
        };
        let out = train(
            &data.training,
            "evaluation",
            Some(&data.reference),
            &tc,
            &(),
        )?;
        heldout_mse[i] = out.report.heldout_mse.clone();
        dropped[i] = out
            .report
            .dropped_inputs
            .iter()
            .map(|(_, n)| n.clone())
            .collect();
        gp_snapshots.push(out.snapshot);
    }
    let mut reward_models = Vec::with_capacity(2);
    for window in [100, 200] {
        let r = avg_reward_reference(window, &data.reference).map_err(ProtocolError::Other)?;
        reward_models.push(
            LoadedModel::avg_reward(window, r).map_err(|e| ProtocolError::Other(e.to_string()))?,
        );
    }
    let (nv, nd) = (cfg.variants.len(), cfg.detectors.len());
    let mut calibration_notes = Vec::new();
    let mut realized = vec![vec![vec![(0u64, 0u64); METHODS.len()]; nd]; nv];
    let mut outcomes = vec![vec![vec![Vec::new(); METHODS.len()]; nd]; nv];
    let mut aucs = vec![vec![Vec::new(); GP_METHODS]; nv];
    let mut attributions = vec![vec![vec![Vec::new(); GP_METHODS]; nd]; nv];
    let mut traces = vec![vec![TraceSums::default(); GP_METHODS]; nv];
    // Variants that score alike share one scoring pass over the runs.
    let mut scored: Vec<Scored> = Vec::new();
    for (vi, variant) in cfg.variants.iter().enumerate() {
        let si = match scored.iter().position(|(sc, ..)| *sc == variant.scoring) {
            Some(i) => i,
            None => {
                let mut models = Vec::with_capacity(METHODS.len());
                for s in &gp_snapshots {
                    models.push(loaded(with_scoring(s, variant.scoring, &data.reference)?)?);
                }
                models.extend(reward_models.iter().cloned());
                progress.stage(&format!(
                    "model {}/{n_models}: scoring {} production runs ({})",
                    m + 1,
                    data.production.len(),
                    variant.scoring.describe()
                ));
                let runs = models
                    .iter()
                    .map(|model| {
                        data.production
                            .iter()
                            .map(|run| score_run(model, run))
                            .collect::<Result<Vec<_>, _>>()
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                scored.push((variant.scoring, models, runs));
                scored.len() - 1
            }
        };
        let (_, models, runs) = &scored[si];
        let specs = cfg
            .detectors
            .iter()
            .map(|d| variant.detector(d))
            .collect::<Result<Vec<_>, _>>()
            .map_err(ProtocolError::Other)?;
        // Per method, the detectors as run: calibrated to the variant's budget, if it has one.
        let mut method_specs = vec![specs.clone(); models.len()];
        if let Some(budget) = variant.budget {
            let calibration_run = data.calibration.as_ref().unwrap_or(&data.reference);
            for (mi, model) in models.iter().enumerate() {
                progress.stage(&format!(
                    "model {}/{n_models}: calibrating {} to one false alarm per {budget} steps",
                    m + 1,
                    METHODS[mi]
                ));
                let (calibrated, notes) =
                    calibrate_specs(model, &specs, calibration_run, budget, variant, data.seed)?;
                // The realized rate, on undrifted runs nothing was fitted or calibrated on.
                for (ui, run) in data.undrifted.iter().enumerate() {
                    let scored = score_run(model, run)?;
                    let options = PipelineOptions {
                        seed: data.seed + 50 + ui as u64,
                        ..variant.options
                    };
                    for (di, spec) in calibrated.iter().enumerate() {
                        let (alarms, _) = detect_run(model, spec, options, &scored)?;
                        let cell = &mut realized[vi][di][mi];
                        cell.0 += alarms.len() as u64;
                        cell.1 += run.len() as u64;
                    }
                }
                method_specs[mi] = calibrated;
                calibration_notes.extend(
                    notes
                        .into_iter()
                        .map(|n| format!("{} {} model {}: {n}", variant.name, METHODS[mi], m)),
                );
            }
        }
        for r in 0..data.production.len() {
            let options = PipelineOptions {
                seed: data.seed + 10 + r as u64,
                ..variant.options
            };
            for (mi, (model, model_runs)) in models.iter().zip(runs).enumerate() {
                // (detector, step) of each detector's first alarm after the drift.
                let mut firsts: Vec<(usize, u64)> = Vec::new();
                for (di, spec) in method_specs[mi].iter().enumerate() {
                    let (alarms, scores) = detect_run(model, spec, options, &model_runs[r])?;
                    let outcome = run_outcome(&alarms, drift_at, MISSED_DELAY);
                    if outcome.detected && mi < GP_METHODS {
                        firsts.push((di, drift_at + outcome.delay));
                    }
                    outcomes[vi][di][mi].push(outcome);
                    if di == 0 && mi < GP_METHODS {
                        let split = (drift_at as usize).min(scores.len());
                        let before: Vec<f64> = scores[..split].iter().flatten().copied().collect();
                        let after: Vec<f64> = scores[split..].iter().flatten().copied().collect();
                        if let Some(a) = auc(&before, &after) {
                            aucs[vi][mi].push(a);
                        }
                        traces[vi][mi].add(&scores);
                    }
                }
                // One more pass of the GP's monitor up to the last of those alarms gives
                // each its attribution, as the daemon's monitor would have had it.
                if !firsts.is_empty() {
                    let steps: Vec<u64> = firsts.iter().map(|&(_, s)| s).collect();
                    let found = attributions_at(model, &data.production[r], &steps)?;
                    for ((di, _), a) in firsts.into_iter().zip(found) {
                        if let Some(a) = a {
                            attributions[vi][di][mi].push(a);
                        }
                    }
                }
            }
        }
    }
    Ok(ModelResult {
        fit: ModelFit {
            seed: data.seed,
            training_rows: data.training.len(),
            reference_rows: data.reference.len(),
            production_runs: data.production.len(),
            heldout_mse,
            dropped_inputs: dropped,
        },
        outcomes,
        aucs,
        traces,
        label,
        calibration_notes,
        realized,
        attributions,
    })
}

/// `specs` calibrated to `budget` on `run` for one method's model, under the variant's rules;
/// a detector that cannot be calibrated keeps its parameters, and the warning says so.
fn calibrate_specs(
    model: &Arc<LoadedModel>,
    specs: &[DetectorSpec],
    run: &[Transition],
    budget: f64,
    variant: &Variant,
    seed: u64,
) -> Result<(Vec<DetectorSpec>, Vec<String>), ProtocolError> {
    use envdrift_core::calibrate::{Budget, CalibrationRequest, ReferenceEpisodes, SearchSettings};
    let other = |e: String| ProtocolError::Other(format!("variant `{}`: {e}", variant.name));
    let episodes = ReferenceEpisodes::from_runs(model, &[run]).map_err(|e| other(e.to_string()))?;
    let request = CalibrationRequest {
        budget: Budget::new(budget).map_err(|e| other(e.to_string()))?,
        detectors: specs.to_vec(),
        rules: variant.options,
        settings: SearchSettings {
            seed,
            ..Default::default()
        },
        threads: 1,
        sources: Vec::new(),
        created_unix: 0,
        progress: &(),
    };
    let out = envdrift_core::calibrate::calibrate(model, &episodes, &request)
        .map_err(|e| other(e.to_string()))?;
    let calibrated = specs
        .iter()
        .map(|s| {
            out.outcomes
                .iter()
                .find(|o| o.spec.name() == s.name())
                .map_or_else(|| s.clone(), |o| o.spec.clone())
        })
        .collect();
    Ok((
        calibrated,
        out.warnings.iter().map(|w| w.to_string()).collect(),
    ))
}

/// Runs the protocol on every model of `source`, `cfg.jobs` models at a time. The report does
/// not depend on `jobs`: results are gathered in model order.
pub fn run_protocol(
    source: &dyn DataSource,
    cfg: &ProtocolConfig,
    progress: &dyn ProtocolProgress,
) -> Result<EvalReport, ProtocolError> {
    if cfg.variants.is_empty() || cfg.detectors.is_empty() {
        return Err(ProtocolError::Other(
            "an evaluation needs at least one variant and one detector".into(),
        ));
    }
    // Every detector as each variant sets it is built once before any fit, so a value out
    // of range fails now rather than after the training.
    let probe = envdrift_core::detect::DetectorContext {
        direction: None,
        reference: Some(Arc::from(vec![0.0; 1024])),
        seed: 0,
    };
    for v in &cfg.variants {
        v.options
            .validate()
            .map_err(|e| ProtocolError::Other(format!("variant {}: {e}", v.name)))?;
        for d in &cfg.detectors {
            v.detector(d)
                .and_then(|d| {
                    d.build(&probe)
                        .map_err(|e| format!("variant `{}`: {e}", v.name))
                })
                .map_err(ProtocolError::Other)?;
        }
    }
    let n_models = source.models();
    if n_models == 0 {
        return Err(ProtocolError::Other("the source has no models".into()));
    }
    let jobs = cfg.jobs.clamp(1, n_models);
    // Fits use the cores the model-level jobs leave.
    let threads = (cfg.fit.threads / jobs).max(1);
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<ModelResult, ProtocolError>>>> =
        Mutex::new((0..n_models).map(|_| None).collect());
    let work = || {
        loop {
            let m = next.fetch_add(1, Ordering::Relaxed);
            if m >= n_models {
                break;
            }
            let r = evaluate_model(cfg, source, m, threads, progress);
            let failed = r.is_err();
            if let Ok(mut all) = results.lock()
                && let Some(slot) = all.get_mut(m)
            {
                *slot = Some(r);
            }
            if failed {
                // Stop handing out work; the first error is reported.
                next.store(n_models, Ordering::Relaxed);
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 1..jobs {
            s.spawn(work);
        }
        work();
    });
    let results = results
        .into_inner()
        .map_err(|_| ProtocolError::Other("an evaluation thread panicked".into()))?;
    let mut per_model = Vec::with_capacity(n_models);
    for r in results {
        match r {
            Some(Ok(r)) => per_model.push(r),
            Some(Err(e)) => return Err(e),
            None => {}
        }
    }
    if per_model.len() != n_models {
        return Err(ProtocolError::Other(format!(
            "{} of {n_models} models were evaluated",
            per_model.len()
        )));
    }
    let runs: usize = per_model.iter().map(|r| r.fit.production_runs).sum();
    let mut variants = Vec::with_capacity(cfg.variants.len());
    for (vi, variant) in cfg.variants.iter().enumerate() {
        let mut blocks = Vec::with_capacity(cfg.detectors.len());
        let mut rank_rows: Vec<Vec<f64>> = Vec::new();
        for (di, spec) in cfg.detectors.iter().enumerate() {
            let per_method: Vec<Vec<RunOutcome>> = (0..METHODS.len())
                .map(|mi| {
                    per_model
                        .iter()
                        .flat_map(|r| r.outcomes[vi][di][mi].iter().copied())
                        .collect()
                })
                .collect();
            let flat: Vec<RunOutcome> = per_method.iter().flatten().copied().collect();
            let s = normalised_scores(&flat);
            for r in 0..runs {
                rank_rows.push((0..METHODS.len()).map(|mi| s[mi * runs + r]).collect());
            }
            let methods = METHODS
                .iter()
                .enumerate()
                .map(|(mi, name)| {
                    let o = &per_method[mi];
                    MethodReport {
                        method: name.to_string(),
                        false_alarms_mean: mean(o.iter().map(|x| x.false_alarms as f64)),
                        delay_mean: mean(o.iter().map(|x| x.delay as f64)),
                        score_mean: mean(s[mi * runs..(mi + 1) * runs].iter().copied()),
                        detected_runs: o.iter().filter(|x| x.detected).count(),
                        outcomes: o.clone(),
                        attribution: (mi < GP_METHODS).then(|| {
                            let all: Vec<Attribution> = per_model
                                .iter()
                                .flat_map(|r| r.attributions[vi][di][mi].iter().cloned())
                                .collect();
                            // The drift changes one action: GPAction's output of that name.
                            let drifted = source
                                .drifted_action()
                                .filter(|_| mi == 0)
                                .map(|k| output_name(MonitorKind::GpAction, k));
                            summarize(&all, drifted)
                        }),
                    }
                })
                .collect();
            blocks.push(BlockReport {
                detector: spec.name().to_string(),
                methods,
            });
        }
        let f = friedman(&rank_rows);
        let mut auc_out = Vec::with_capacity(GP_METHODS);
        let mut traces = Vec::with_capacity(GP_METHODS);
        for (mi, name) in METHODS.iter().take(GP_METHODS).enumerate() {
            let v: Vec<f64> = per_model
                .iter()
                .flat_map(|r| r.aucs[vi][mi].iter().copied())
                .collect();
            auc_out.push((name.to_string(), mean(v.iter().copied()), sd(&v)));
            let mut sums = TraceSums::default();
            for r in &per_model {
                sums.merge(&r.traces[vi][mi]);
            }
            traces.push(sums.finish(name));
        }
        variants.push(VariantReport {
            variant: variant.clone(),
            description: variant.describe(),
            blocks,
            average_ranks: METHODS
                .iter()
                .map(|m| m.to_string())
                .zip(f.average_ranks)
                .collect(),
            friedman_chi_square: f.chi_square,
            rank_rows: f.rows,
            score_rows: rank_rows,
            auc: auc_out,
            traces,
            realized: if variant.budget.is_some()
                && per_model
                    .iter()
                    .any(|r| r.realized[vi].iter().flatten().any(|&(_, steps)| steps > 0))
            {
                cfg.detectors
                    .iter()
                    .enumerate()
                    .flat_map(|(di, spec)| {
                        let per_model = &per_model;
                        METHODS.iter().enumerate().map(move |(mi, method)| {
                            let (alarms, steps) = per_model
                                .iter()
                                .map(|r| r.realized[vi][di][mi])
                                .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
                            RealizedRate {
                                detector: spec.name().to_string(),
                                method: method.to_string(),
                                alarms,
                                steps,
                            }
                        })
                    })
                    .collect()
            } else {
                Vec::new()
            },
        });
    }
    let label_transform = per_model
        .first()
        .and_then(|r| r.label)
        .map(|l| l.name().to_string());
    let calibration_notes = per_model
        .iter()
        .flat_map(|r| r.calibration_notes.iter().cloned())
        .collect();
    Ok(EvalReport {
        env: source.env().to_string(),
        source: source.describe(),
        drift_at: source.drift_at(),
        runs,
        detectors: cfg.detectors.iter().map(|d| d.name().to_string()).collect(),
        label_transform,
        models: per_model.into_iter().map(|r| r.fit).collect(),
        variants,
        calibration_notes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::SimSource;
    use crate::sim::{EnvKind, EnvParams};
    use envdrift_core::model::ScoreKind;
    use envdrift_core::monitor::SignRule;

    fn small() -> (SimSource, ProtocolConfig) {
        let source = SimSource {
            train_env: EnvParams::defaults(EnvKind::Pendulum),
            drifted_env: EnvParams::paper_drift(EnvKind::Pendulum),
            models: 2,
            runs_per_model: 2,
            train_steps: 150,
            reference_steps: 300,
            production_steps: 500,
            drift_at: 250,
            seed: 3,
        };
        let mut robust = Variant::paper();
        robust.name = "robust".into();
        robust.scoring.settings.kind = ScoreKind::Ssr;
        robust.scoring.settings.skip_after_reset = 3;
        robust.scoring.floor = 0.1;
        robust.options.sign_rule = SignRule::WindowMean;
        robust.options.reset_on_suppressed = false;
        let cfg = ProtocolConfig {
            fit: FitOptions {
                inducing: 5,
                threads: 1,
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
            variants: vec![Variant::paper(), robust],
            label: LabelChoice::Auto,
            jobs: 1,
        };
        (source, cfg)
    }

    /// The simulator, as a source whose drift changes action `k` only.
    struct OneAction(SimSource, usize);

    impl DataSource for OneAction {
        fn env(&self) -> &str {
            self.0.env()
        }
        fn models(&self) -> usize {
            self.0.models()
        }
        fn drift_at(&self) -> u64 {
            self.0.drift_at()
        }
        fn drifted_action(&self) -> Option<usize> {
            Some(self.1)
        }
        fn load(&self, m: usize) -> Result<ModelData, ProtocolError> {
            self.0.load(m)
        }
        fn describe(&self) -> String {
            self.0.describe()
        }
    }

    #[test]
    fn a_single_dimension_drift_counts_the_runs_that_name_it() {
        let (source, mut cfg) = small();
        cfg.variants.truncate(1);
        cfg.detectors.truncate(1);
        let r = run_protocol(&OneAction(source.clone(), 0), &cfg, &()).unwrap();
        let gp_action = &r.variants[0].blocks[0].methods[0];
        let at = gp_action.attribution.as_ref().unwrap();
        assert!(at.runs > 0, "no run detected: {gp_action:?}");
        // One action: the top output is always the drifted one.
        assert_eq!(at.drifted_output.as_deref(), Some("action[0]"));
        assert_eq!(at.top_is_drifted, Some(at.runs));
        assert_eq!(at.accuracy(), Some(1.0));
        // GPState's outputs are state changes: no drifted output to count.
        let gp_state = r.variants[0].blocks[0].methods[1].attribution.as_ref();
        assert_eq!(gp_state.unwrap().top_is_drifted, None);
        // An action the runs do not have is an error, not a count of nothing.
        let e = run_protocol(&OneAction(source, 1), &cfg, &()).unwrap_err();
        assert!(e.to_string().contains("drifted action 1"), "{e}");
    }

    #[test]
    fn a_small_protocol_runs_and_is_deterministic_whatever_the_jobs() {
        let (source, cfg) = small();
        let a = run_protocol(&source, &cfg, &()).unwrap();
        assert_eq!((a.runs, a.variants.len(), a.models.len()), (4, 2, 2));
        for v in &a.variants {
            assert_eq!(v.blocks.len(), 2);
            assert_eq!(v.rank_rows, 8);
            for b in &v.blocks {
                assert_eq!(b.methods.len(), 4);
                for (mi, m) in b.methods.iter().enumerate() {
                    assert_eq!(m.outcomes.len(), 4);
                    assert!(m.outcomes.iter().all(|o| o.delay <= MISSED_DELAY));
                    // Every detected run's first alarm is attributed (GP methods only); the
                    // simulator's Pendulum has one action, so it carries every score.
                    match (&m.attribution, mi < GP_METHODS) {
                        (Some(at), true) => {
                            assert_eq!(at.runs, m.detected_runs, "{}", m.method);
                            let tops: usize = at.top_outputs.iter().map(|(_, c)| c).sum();
                            assert_eq!(tops, at.runs);
                            assert_eq!(at.top_is_drifted, None);
                            if mi == 0 && at.runs > 0 {
                                assert_eq!(
                                    at.top_outputs,
                                    vec![("action[0]".to_string(), at.runs)]
                                );
                                assert!((at.mean_shares[0].1 - 1.0).abs() < 1e-12);
                            }
                        }
                        (None, false) => {}
                        (at, _) => panic!("{}: attribution {at:?}", m.method),
                    }
                }
            }
            let ranks: f64 = v.average_ranks.iter().map(|r| r.1).sum();
            assert!((ranks - 10.0).abs() < 1e-9, "ranks sum to 10, got {ranks}");
            assert_eq!(v.traces.len(), 2);
            assert_eq!(v.traces[0].mean.len(), 500);
        }
        // The robust variant skips 3 steps after each reset: step 0 has no score in any run.
        assert!(a.variants[1].traces[0].mean[0].is_nan());
        assert!(a.variants[0].traces[0].mean[0].is_finite());
        let b = run_protocol(
            &source,
            &ProtocolConfig {
                jobs: 2,
                ..cfg.clone()
            },
            &(),
        )
        .unwrap();
        assert_eq!(
            serde_json::to_string(&a).unwrap(),
            serde_json::to_string(&b).unwrap()
        );
    }

    /// A variant with a budget calibrates every method's detectors on the reference run
    /// (the simulator has no calibration run): the calibrated Page-Hinkley thresholds differ
    /// by method and from the default, and a stricter budget raises no more false alarms.
    #[test]
    fn a_budgeted_variant_calibrates_each_methods_detectors() {
        let (mut source, mut cfg) = small();
        source.reference_steps = 2_000;
        cfg.detectors = vec![DetectorSpec::default_for("page-hinkley").unwrap()];
        cfg.variants = vec![
            Variant::parse("loose:base=envdrift,budget=1000").unwrap(),
            Variant::parse("strict:base=envdrift,budget=20000").unwrap(),
        ];
        assert_eq!(cfg.variants[0].budget, Some(1000.0));
        assert!(cfg.variants[0].description_mentions_budget());
        let r = run_protocol(&source, &cfg, &()).unwrap();
        let fa = |v: usize| -> f64 {
            r.variants[v].blocks[0]
                .methods
                .iter()
                .map(|m| m.false_alarms_mean)
                .sum()
        };
        assert!(fa(1) <= fa(0), "strict {} vs loose {}", fa(1), fa(0));
        // The strict budget is 10x the 2,000-step reference: warned of, per method and model.
        assert!(
            r.calibration_notes
                .iter()
                .any(|n| n.starts_with("strict GPAction model 0:")
                    && n.contains("10.0x the reference")),
            "{:?}",
            r.calibration_notes
        );
        assert!(Variant::parse("x:budget=0").is_err());
        assert!(
            Variant::parse("x:budget=often")
                .unwrap_err()
                .contains("often")
        );
    }

    #[test]
    fn variants_parse_from_their_specs() {
        assert_eq!(Variant::parse("paper").unwrap(), Variant::paper());
        assert_eq!(Variant::parse("envdrift").unwrap(), Variant::envdrift());
        let v =
            Variant::parse("x:score=nlpd,floor=0.5,skip=4,sign=window-mean,window=10,reset=false")
                .unwrap();
        assert_eq!(v.name, "x");
        assert_eq!(v.scoring.settings.kind, ScoreKind::Nlpd);
        assert_eq!(
            (v.scoring.floor, v.scoring.settings.skip_after_reset),
            (0.5, 4)
        );
        assert_eq!(v.options.sign_rule, SignRule::WindowMean);
        assert_eq!(
            (v.options.sign_window, v.options.reset_on_suppressed),
            (10, false)
        );
        assert!(!Variant::parse("y:sign=off").unwrap().options.sign_filter);
        // nlpd over envdrift's defaults drops their compression rather than failing.
        let n = Variant::parse("n:base=envdrift,score=nlpd").unwrap();
        assert_eq!(n.scoring.settings.compress, 0.0);
        let c = Variant::parse("c:compress=0.1,hold=100").unwrap();
        assert_eq!(
            (c.scoring.settings.compress, c.options.alarm_holdoff),
            (0.1, 100)
        );
        for bad in [
            "x:compress=-1",
            "x:score=nlpd,compress=0.1",
            "x:hold=-3",
            "nope",
            "x:score=rmse",
            "x:floor=-1",
            "x:window=0",
            "x:colour=red",
            "a b:skip=1",
            "x:skip",
            "x:kswin.colour=red",
            "x:nodetector.alpha=0.1",
        ] {
            assert!(Variant::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_variant_sets_detector_parameters_over_the_runs_own() {
        let v =
            Variant::parse("k:base=envdrift,kswin.alpha=0.0001,ph.threshold=20,kswin.alpha=0.001")
                .unwrap();
        // The last setting of a parameter wins; aliases take the canonical name.
        assert_eq!(
            v.detector_params,
            vec![
                (
                    "page-hinkley".to_string(),
                    "threshold".to_string(),
                    "20".to_string()
                ),
                (
                    "kswin".to_string(),
                    "alpha".to_string(),
                    "0.001".to_string()
                ),
            ]
        );
        assert!(
            v.describe().contains("kswin alpha = 0.001"),
            "{}",
            v.describe()
        );
        let kswin = DetectorSpec::parse("kswin", &[("window_size".into(), "200".into())]).unwrap();
        match v.detector(&kswin).unwrap() {
            DetectorSpec::Kswin(p) => assert_eq!((p.alpha, p.window_size), (0.001, 200)),
            other => panic!("{other:?}"),
        }
        // Other detectors are untouched.
        let adwin = DetectorSpec::default_for("adwin").unwrap();
        assert_eq!(v.detector(&adwin).unwrap(), adwin);
        // The paper's variant, and any on its base, run river's detectors under its settings.
        let river = DetectorSpec::river_for("adwin").unwrap();
        assert_eq!(Variant::paper().detector(&adwin).unwrap(), river);
        let p = Variant::parse("p:kswin.alpha=0.001").unwrap();
        assert_eq!(p.detector(&adwin).unwrap(), river);
        match p.detector(&kswin).unwrap() {
            DetectorSpec::Kswin(k) => assert_eq!(
                (k.alpha, k.window_size),
                (0.001, envdrift_core::detect::KswinParams::RIVER.window_size)
            ),
            other => panic!("{other:?}"),
        }
        let e = Variant::parse("e:base=paper,base=envdrift").unwrap();
        assert_eq!(e.detector(&adwin).unwrap(), adwin);
        let r = Variant::parse("r:base=envdrift,detectors=river").unwrap();
        assert_eq!(r.detector(&adwin).unwrap(), river);
        assert_eq!(r.scoring, Variant::envdrift().scoring);
        assert!(Variant::parse("r:detectors=mine").is_err());
    }

    #[test]
    fn bad_configurations_are_refused() {
        let (source, mut cfg) = small();
        cfg.variants[0].options.sign_window = 0;
        assert!(run_protocol(&source, &cfg, &()).is_err());
        cfg.variants[0] = Variant::parse("k:ph.threshold=-1").unwrap();
        let e = run_protocol(&source, &cfg, &())
            .err()
            .map(|e| e.to_string());
        assert!(
            e.as_deref().is_some_and(|e| e.contains("threshold")),
            "{e:?}"
        );
        cfg.variants.clear();
        assert!(run_protocol(&source, &cfg, &()).is_err());
    }
}
