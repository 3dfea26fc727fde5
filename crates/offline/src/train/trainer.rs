//! From a transition file to a model snapshot that serves `replay` and the daemon directly: GP
//! data, the in-order 80/20 split, the fit, held-out MSE and NLPD, and reference statistics from
//! the scores of a reference run (or of the held-out rows).

use std::sync::Arc;

use super::TrainError;
use super::dataset::{GpData, gp_data, input_names, train_rows};
use super::fit::{FitOptions, OutputReport, Progress, fit_gp};
use envdrift_core::data::Transition;
use envdrift_core::gp::GpModel;
use envdrift_core::model::{
    LabelTransform, ModelSnapshot, MonitorKind, ReferenceStats, ScoreSettings, TrainingMeta,
};
use envdrift_core::monitor::{LoadedModel, score_all};

/// What to train.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    /// GPAction or GPState.
    pub kind: MonitorKind,
    pub fit: FitOptions,
    pub label_transform: Option<LabelTransform>,
    /// How the model will score transitions; its reference statistics are of this score.
    pub scoring: Scoring,
}

/// How a GP model scores, and the floor under its reference spread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scoring {
    pub settings: ScoreSettings,
    /// The reference spread's floor as a fraction of the score's natural scale
    /// ([`envdrift_core::model::ScoreKind::natural_scale`]); 0 for none (the paper). With compression, the floor is
    /// the compressed score of an error of that size.
    pub floor: f64,
}

impl Scoring {
    /// The paper's: MSE of every step, no floor.
    pub const PAPER: Scoring = Scoring {
        settings: ScoreSettings::PAPER,
        floor: 0.0,
    };

    /// envdrift's default: the MSE of every step, compressed above the targets' variance
    /// (`ln(1 + mse / scale)`), with the reference spread floored at 1e-3 of that variance.
    /// On the tune recordings of all four environments, with the alarm holdoff, it had fewer
    /// false alarms than the paper's scoring and shorter delays (SAC Pendulum: 0.65 against
    /// 0.73 per run, 110 steps against 410); `docs/evaluation.md`, "Choosing the defaults".
    pub const DEFAULT: Scoring = Scoring {
        settings: ScoreSettings {
            compress: 1.0,
            ..ScoreSettings::PAPER
        },
        floor: 1e-3,
    };

    pub fn describe(&self) -> String {
        format!(
            "{}, sigma floor {:e} of scale",
            self.settings.describe(),
            self.floor
        )
    }
}

/// The snapshot scoring as `scoring` says, with reference statistics recomputed from `rows`
/// (a reference run of the training environment). Lets one fitted GP be compared under every
/// score without refitting.
pub fn with_scoring(
    snapshot: &ModelSnapshot,
    scoring: Scoring,
    rows: &[Transition],
) -> Result<ModelSnapshot, TrainError> {
    if !(scoring.floor.is_finite() && scoring.floor >= 0.0) {
        return Err(TrainError::Invalid(format!(
            "the reference floor must be a finite fraction >= 0, got {}",
            scoring.floor
        )));
    }
    let Some(gp) = snapshot.gp.as_ref() else {
        return Err(TrainError::NotAGpMonitor(snapshot.kind.name()));
    };
    scoring.settings.validate().map_err(TrainError::Invalid)?;
    // The floor is an error of `floor * scale`; with compression, that error's score.
    let scale = scoring.settings.kind.natural_scale(gp);
    let floor =
        ScoreSettings::compressed(scoring.floor * scale, scoring.settings.compress_at(scale));
    let mut s = snapshot.clone();
    s.score = scoring.settings;
    let loaded = LoadedModel::new(s.clone()).map_err(TrainError::Snapshot)?;
    s.reference = reference_stats(&loaded, rows)?;
    s.reference.sigma_floor = floor;
    s.meta.notes.retain(|(k, _)| k != "score");
    s.meta.notes.push(("score".into(), scoring.describe()));
    Ok(s)
}

/// Where the reference statistics came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReferenceSource {
    /// A separate run of the training environment (the paper's way).
    File,
    /// The held-out last 20% of the training file.
    Heldout,
}

impl ReferenceSource {
    pub fn name(&self) -> &'static str {
        match self {
            ReferenceSource::File => "reference-file",
            ReferenceSource::Heldout => "heldout",
        }
    }
}

/// What happened, for the CLI's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    pub rows: usize,
    pub train_rows: usize,
    pub heldout_rows: usize,
    pub outputs: Vec<OutputReport>,
    pub heldout_mse: Vec<f64>,
    pub heldout_nlpd: Vec<f64>,
    pub reference_source: ReferenceSource,
    /// Input columns left out of the GP because they were constant in the training rows
    /// (index into the monitor's input, and its name).
    pub dropped_inputs: Vec<(usize, String)>,
}

#[derive(Debug, Clone)]
pub struct TrainOutcome {
    pub snapshot: ModelSnapshot,
    pub report: TrainReport,
}

/// Held-out mean squared error and mean negative log predictive density (latent variance plus
/// noise) per output.
pub fn heldout_metrics(model: &GpModel, data: &GpData) -> (Vec<f64>, Vec<f64>) {
    let (d, p) = (data.input_dim, data.output_dim);
    let n = data.rows().max(1) as f64;
    let mut scratch = vec![0.0; model.feature_dim()];
    let mut mse = vec![0.0; p];
    let mut nlpd = vec![0.0; p];
    for (x, y) in data
        .inputs
        .chunks_exact(d)
        .zip(data.targets.chunks_exact(p))
    {
        model.standardizer.apply_into(x, &mut scratch);
        for (j, gp) in model.outputs.iter().enumerate() {
            let e = y[j] - gp.predict_mean(&scratch);
            let v = gp.predict_var(&scratch) + gp.noise;
            mse[j] += e * e / n;
            nlpd[j] += (0.5 * (2.0 * std::f64::consts::PI * v).ln() + 0.5 * e * e / v) / n;
        }
    }
    (mse, nlpd)
}

/// Trains a GPAction or GPState model. `data_sha256` is recorded in the snapshot (the hash of
/// the file `data` was read from). The snapshot's `created_unix` is left 0 for the caller to
/// set, so everything else is a pure function of the data and the configuration.
pub fn train(
    data: &[Transition],
    data_sha256: &str,
    reference: Option<&[Transition]>,
    cfg: &TrainConfig,
    progress: &dyn Progress,
) -> Result<TrainOutcome, TrainError> {
    let all = gp_data(cfg.kind, data, cfg.label_transform, None)?;
    let rows = all.rows();
    let n_train = train_rows(rows);
    let heldout_rows = rows - n_train;
    if heldout_rows < 2 {
        return Err(TrainError::TooFewRows {
            rows,
            needed: 10,
            what: "rows in the training file (the last 20% are held out and need at least 2)",
        });
    }
    let train_part = all.slice(0..n_train);
    let heldout = all.slice(n_train..rows);
    let names = input_names(cfg.kind, all.obs_dim, all.action_dim);
    let (model, outputs) = fit_gp(
        &train_part.inputs,
        &train_part.targets,
        all.input_dim,
        all.output_dim,
        &names,
        &cfg.fit,
        progress,
    )?;
    let (heldout_mse, heldout_nlpd) = heldout_metrics(&model, &heldout);
    let dropped_inputs: Vec<(usize, String)> = model
        .standardizer
        .dropped()
        .into_iter()
        .map(|c| (c, names.get(c).cloned().unwrap_or_default()))
        .collect();

    let mut notes = vec![
        ("optimizer".to_string(), "lbfgs".to_string()),
        ("objective".into(), "collapsed-vfe".into()),
        ("inducing".into(), cfg.fit.inducing.to_string()),
        (
            "inducing_inputs".into(),
            if cfg.fit.learn_inducing {
                "learned"
            } else {
                "fixed-kmeans"
            }
            .into(),
        ),
        ("max_iters".into(), cfg.fit.lbfgs.max_iters.to_string()),
        ("ftol".into(), format!("{:e}", cfg.fit.lbfgs.ftol)),
        ("ftol_window".into(), cfg.fit.lbfgs.window.to_string()),
        ("gtol".into(), format!("{:e}", cfg.fit.lbfgs.gtol)),
    ];
    if let Some(v) = &cfg.fit.validation {
        notes.push((
            "validation".into(),
            format!(
                "fraction={} every={} patience={}",
                v.fraction, v.every, v.patience
            ),
        ));
    }
    for (j, r) in outputs.iter().enumerate() {
        notes.push((
            format!("output{j}"),
            format!(
                "iterations={} evaluations={} stop={} bound_per_row={:.6} rel_jitter={:e}",
                r.iterations,
                r.evaluations,
                r.stop.name(),
                r.bound_per_row,
                r.rel_jitter
            ) + &r.validation.as_ref().map_or(String::new(), |v| {
                format!(
                    " validation_best_iteration={} validation_mse={:e}",
                    v.best_iteration, v.best_mse
                )
            }),
        ));
    }
    if !dropped_inputs.is_empty() {
        notes.push((
            "dropped_inputs".into(),
            dropped_inputs
                .iter()
                .map(|(c, n)| format!("{c} ({n})"))
                .collect::<Vec<_>>()
                .join(", "),
        ));
    }
    let reference_source = match reference {
        Some(_) => ReferenceSource::File,
        None => ReferenceSource::Heldout,
    };
    notes.push(("reference".into(), reference_source.name().into()));
    let snapshot = ModelSnapshot {
        calibration: None,
        kind: cfg.kind,
        obs_dim: all.obs_dim,
        action_dim: all.action_dim,
        gp: Some(model),
        label_transform: cfg.label_transform,
        score: envdrift_core::model::ScoreSettings::PAPER,
        // Provisional: replaced below by the statistics of the model's own reference scores.
        reference: ReferenceStats {
            mu: 0.0,
            sigma: 1.0,
            sigma_floor: 0.0,
            n: 0,
            sample: Vec::new(),
        },
        meta: TrainingMeta {
            data_sha256: data_sha256.to_string(),
            rows: rows as u64,
            train_rows: n_train as u64,
            seed: cfg.fit.seed,
            created_unix: 0,
            created_by: format!("envdrift {}", env!("CARGO_PKG_VERSION")),
            heldout_mse: heldout_mse.clone(),
            heldout_nlpd: heldout_nlpd.clone(),
            notes,
        },
    };
    let ref_rows = reference.unwrap_or(&data[n_train..]);
    let snapshot = with_scoring(&snapshot, cfg.scoring, ref_rows)?;
    Ok(TrainOutcome {
        snapshot,
        report: TrainReport {
            rows,
            train_rows: n_train,
            heldout_rows,
            outputs,
            heldout_mse,
            heldout_nlpd,
            reference_source,
            dropped_inputs,
        },
    })
}

/// Reference statistics of a model's scores on `rows`, scored by the same monitor code that
/// serves production.
pub fn reference_stats(
    model: &Arc<LoadedModel>,
    rows: &[Transition],
) -> Result<ReferenceStats, TrainError> {
    let scores = score_all(model, rows.iter().map(|t| t.as_ref()))
        .map_err(|(row, e)| TrainError::Reference(format!("row {row}: {e}")))?;
    ReferenceStats::from_scores(&scores).map_err(TrainError::Reference)
}
