//! What an evaluation measured: per model, per variant, per detector and method, the false
//! alarms, delays, scores, realized rates, traces and attributions, as the report and the JSON
//! read them.

use serde::Serialize;

use super::RunOutcome;
use super::attribution::AttributionSummary;
use super::variant::Variant;

/// The methods compared, in the paper's order.
pub const METHODS: [&str; 4] = ["GPAction", "GPState", "AveStepRew100", "AveStepRew200"];

/// The GP methods (the first two of [`METHODS`]), whose scores have AUCs and traces.
pub const GP_METHODS: usize = 2;

/// Everything measured.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub env: String,
    pub source: String,
    pub drift_at: u64,
    /// Production runs per (detector, method): models x runs per model.
    pub runs: usize,
    pub detectors: Vec<String>,
    pub label_transform: Option<String>,
    pub models: Vec<ModelFit>,
    pub variants: Vec<VariantReport>,
    /// What the calibrations of variants with a `budget` warned of, by variant, method and
    /// model.
    pub calibration_notes: Vec<String>,
}

/// How one model's GPs fitted.
#[derive(Debug, Clone, Serialize)]
pub struct ModelFit {
    pub seed: u64,
    pub training_rows: usize,
    pub reference_rows: usize,
    pub production_runs: usize,
    /// Held-out MSE per output, GPAction then GPState.
    pub heldout_mse: [Vec<f64>; GP_METHODS],
    /// Input columns left out as constant, GPAction then GPState.
    pub dropped_inputs: [Vec<String>; GP_METHODS],
}

/// The paper's tables for one variant.
#[derive(Debug, Clone, Serialize)]
pub struct VariantReport {
    pub variant: Variant,
    pub description: String,
    pub blocks: Vec<BlockReport>,
    /// Average rank of each method on the normalised score over all (detector, run) rows.
    pub average_ranks: Vec<(String, f64)>,
    pub friedman_chi_square: f64,
    /// (detector, run) rows ranked.
    pub rank_rows: usize,
    /// Per (detector, run) row, the normalised score of each method (for post-hoc tests).
    #[serde(skip)]
    pub score_rows: Vec<Vec<f64>>,
    /// AUC of the normalised score, undrifted vs drifted steps, per GP method: mean and sd
    /// over runs.
    pub auc: Vec<(String, f64, f64)>,
    /// Mean and sd over runs of each step's normalised score, per GP method (the paper's
    /// Fig. 2). Steps without a score in a run do not count for that run.
    #[serde(skip)]
    pub traces: Vec<Trace>,
    /// Variants with a budget, on sources with undrifted runs: alarms over those runs, per
    /// detector and method (the realized false-alarm rate, on data the calibration never saw).
    pub realized: Vec<RealizedRate>,
}

/// Alarms raised over undrifted steps: the realized false-alarm rate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RealizedRate {
    pub detector: String,
    pub method: String,
    pub alarms: u64,
    pub steps: u64,
}

impl RealizedRate {
    /// Undrifted steps per false alarm (`None` with none).
    pub fn steps_per_alarm(&self) -> Option<f64> {
        (self.alarms > 0).then(|| self.steps as f64 / self.alarms as f64)
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Trace {
    pub method: String,
    pub mean: Vec<f64>,
    pub sd: Vec<f64>,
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
    /// Which dimension drifted, by the attribution of each detected run's first alarm after
    /// the drift (GP methods; `None` for AveStepRew, which has no outputs to attribute).
    pub attribution: Option<AttributionSummary>,
}

pub(super) fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 { f64::NAN } else { s / n as f64 }
}

pub(super) fn sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let m = mean(v.iter().copied());
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
}

/// Sums over runs for one trace: per step, count, sum and sum of squares.
#[derive(Debug, Clone, Default)]
pub(super) struct TraceSums {
    n: Vec<f64>,
    s: Vec<f64>,
    s2: Vec<f64>,
}

impl TraceSums {
    pub(super) fn add(&mut self, scores: &[Option<f64>]) {
        if self.n.len() < scores.len() {
            self.n.resize(scores.len(), 0.0);
            self.s.resize(scores.len(), 0.0);
            self.s2.resize(scores.len(), 0.0);
        }
        for (i, z) in scores.iter().enumerate() {
            if let Some(z) = z {
                self.n[i] += 1.0;
                self.s[i] += z;
                self.s2[i] += z * z;
            }
        }
    }

    pub(super) fn merge(&mut self, other: &TraceSums) {
        let len = other.n.len().max(self.n.len());
        for v in [&mut self.n, &mut self.s, &mut self.s2] {
            v.resize(len, 0.0);
        }
        for i in 0..other.n.len() {
            self.n[i] += other.n[i];
            self.s[i] += other.s[i];
            self.s2[i] += other.s2[i];
        }
    }

    pub(super) fn finish(&self, method: &str) -> Trace {
        let (mean, sd) = self
            .n
            .iter()
            .zip(&self.s)
            .zip(&self.s2)
            .map(|((&n, &s), &s2)| {
                if n == 0.0 {
                    (f64::NAN, f64::NAN)
                } else {
                    let m = s / n;
                    let var = if n > 1.0 {
                        ((s2 - n * m * m) / (n - 1.0)).max(0.0)
                    } else {
                        0.0
                    };
                    (m, var.sqrt())
                }
            })
            .unzip();
        Trace {
            method: method.into(),
            mean,
            sd,
        }
    }
}
