//! `envdrift train --json`: the summary of a fit, as one typed value. Fields are declared in
//! alphabetical order, the order the output has always had (serde_json's maps are sorted), so
//! scripts that compare the text see no change.

use envdrift::model::MonitorKind;
use envdrift::train::{FitOptions, OutputReport, TrainOutcome};
use serde::Serialize;

#[derive(Serialize)]
pub struct TrainSummary<'a> {
    convergence: ConvergenceSummary,
    dropped_inputs: Vec<DroppedInput<'a>>,
    heldout_rows: usize,
    inducing: usize,
    label_transform: Option<&'static str>,
    model: String,
    model_id: &'a str,
    monitor: String,
    outputs: Vec<OutputSummary<'a>>,
    reference: ReferenceSummary,
    rows: usize,
    score: &'static str,
    seconds: f64,
    seed: u64,
    skip_after_reset: u32,
    score_compress: f64,
    threads: usize,
    train_rows: usize,
}

/// The stopping rule the fit ran with.
#[derive(Serialize)]
struct ConvergenceSummary {
    ftol: f64,
    gtol: f64,
    max_iters: usize,
    window: usize,
}

#[derive(Serialize)]
struct DroppedInput<'a> {
    column: usize,
    name: &'a str,
}

#[derive(Serialize)]
struct OutputSummary<'a> {
    bound_per_row: f64,
    evaluations: usize,
    grad_norm: f64,
    heldout_mse: Option<f64>,
    heldout_nlpd: Option<f64>,
    iterations: usize,
    lengthscales: &'a [f64],
    noise: f64,
    objective: f64,
    objective_change: Option<f64>,
    output: usize,
    outputscale: f64,
    stop: &'static str,
    validation: Option<ValidationSummary>,
}

#[derive(Serialize)]
struct ValidationSummary {
    best_iteration: usize,
    best_mse: f64,
    checks: usize,
    rows: usize,
}

#[derive(Serialize)]
struct ReferenceSummary {
    mu: f64,
    n: u64,
    sigma: f64,
    sigma_floor: f64,
    source: &'static str,
}

/// What `train` did beyond the outcome itself.
pub struct Run<'a> {
    pub model: String,
    pub model_id: &'a str,
    pub kind: MonitorKind,
    pub fit: &'a FitOptions,
    pub seconds: f64,
}

impl<'a> TrainSummary<'a> {
    pub fn new(outcome: &'a TrainOutcome, run: Run<'a>) -> Self {
        let r = &outcome.report;
        let s = &outcome.snapshot;
        let output = |(j, o): (usize, &'a OutputReport)| OutputSummary {
            bound_per_row: o.bound_per_row,
            evaluations: o.evaluations,
            grad_norm: o.grad_norm,
            heldout_mse: r.heldout_mse.get(j).copied(),
            heldout_nlpd: r.heldout_nlpd.get(j).copied(),
            iterations: o.iterations,
            lengthscales: &o.lengthscales,
            noise: o.noise,
            objective: o.objective,
            objective_change: o.objective_change,
            output: j,
            outputscale: o.outputscale,
            stop: o.stop.name(),
            validation: o.validation.as_ref().map(|v| ValidationSummary {
                best_iteration: v.best_iteration,
                best_mse: v.best_mse,
                checks: v.checks,
                rows: v.rows,
            }),
        };
        let l = &run.fit.lbfgs;
        Self {
            convergence: ConvergenceSummary {
                ftol: l.ftol,
                gtol: l.gtol,
                max_iters: l.max_iters,
                window: l.window,
            },
            dropped_inputs: r
                .dropped_inputs
                .iter()
                .map(|(column, name)| DroppedInput {
                    column: *column,
                    name,
                })
                .collect(),
            heldout_rows: r.heldout_rows,
            inducing: run.fit.inducing,
            label_transform: s.label_transform.map(|t| t.name()),
            model: run.model,
            model_id: run.model_id,
            monitor: run.kind.name(),
            outputs: r.outputs.iter().enumerate().map(output).collect(),
            reference: ReferenceSummary {
                mu: s.reference.mu,
                n: s.reference.n,
                sigma: s.reference.sigma,
                sigma_floor: s.reference.sigma_floor,
                source: r.reference_source.name(),
            },
            rows: r.rows,
            score: s.score.kind.name(),
            seconds: run.seconds,
            seed: run.fit.seed,
            skip_after_reset: s.score.skip_after_reset,
            score_compress: s.score.compress,
            threads: run.fit.threads,
            train_rows: r.train_rows,
        }
    }
}
