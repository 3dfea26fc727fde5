//! The fit of one output's sparse GP, and of a whole model (one independent GP per output).
//!
//! Per output: start from k-means++ inducing inputs and data-scaled hyperparameters, maximise
//! the collapsed bound with L-BFGS over lengthscales, outputscale, noise, mean and `Z`, then set
//! `q(u)` to its closed-form optimum. Outputs share nothing but the inputs and the initial `Z`,
//! so they are fitted on worker threads; each fit is sequential, so the result does not depend
//! on the number of threads.
//!
//! Optionally ([`ValidationOptions`]) the last rows of the training part are kept out of the
//! bound and used for early stopping: with free inducing inputs a GP has about `m * d` more
//! parameters than its kernel, and on data whose later episodes visit states the earlier ones
//! did not (the in-order split), the bound's optimum can fit the training episodes closer than
//! the noise it learns, and predict later ones worse than a less converged fit.

use std::ops::ControlFlow;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use faer::Mat;

use super::TrainError;
use super::blocks::Workspace;
use super::bound::optimal_q;
use super::kernel_grad::{kmm, kmn};
use super::kmeans::kmeans;
use super::objective::{OutputProblem, Params};
#[cfg(test)]
use super::optimize::LbfgsOptionsError;
use super::optimize::{LbfgsOptions, OptimError, Stop, minimize};
use envdrift_core::gp::{GpError, GpModel, SeArd, SparseGp, Standardizer};

/// How to fit.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Inducing points per output (the paper: 100).
    pub inducing: usize,
    /// Seeds k-means++; the fit itself is deterministic.
    pub seed: u64,
    pub lbfgs: LbfgsOptions,
    /// Worker threads over outputs (at least 1).
    pub threads: usize,
    /// Early stopping on the last rows of the training part; `None` fits all rows to the
    /// optimiser's own convergence rule.
    pub validation: Option<ValidationOptions>,
    /// Learn the inducing inputs (the paper's way). `false` keeps them at the k-means++
    /// centres and fits only the `d + 3` kernel, noise and mean parameters per output: far
    /// fewer free parameters (no fitting of single training episodes) and far fewer
    /// iterations, for a coarser sparse approximation.
    pub learn_inducing: bool,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            inducing: 100,
            seed: 0,
            lbfgs: LbfgsOptions::default(),
            threads: 1,
            validation: None,
            learn_inducing: true,
        }
    }
}

/// Early stopping: the last `fraction` of the fitted rows, in order, are held out of the bound;
/// every `every` L-BFGS iterations the model at the current iterate (with `q(u)` at its optimum
/// for the other rows) predicts them, and the fit ends once `patience` checks in a row have not
/// lowered their mean squared error. The parameters of the best check are kept, and `q(u)` is
/// then set to its optimum for all the rows, validation rows included.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationOptions {
    /// Share of the rows held out for validation, in (0, 0.5].
    pub fraction: f64,
    /// L-BFGS iterations between checks (at least 1). A check costs about one evaluation of
    /// the bound.
    pub every: usize,
    /// Checks without improvement before the fit stops (at least 1).
    pub patience: usize,
}

impl Default for ValidationOptions {
    fn default() -> Self {
        Self {
            fraction: 0.1,
            every: 10,
            patience: 10,
        }
    }
}

impl ValidationOptions {
    /// Validation rows out of `rows`; an error for options out of range.
    pub fn rows(&self, rows: usize) -> Result<usize, TrainError> {
        if !(self.fraction > 0.0 && self.fraction <= 0.5) {
            return Err(TrainError::Invalid(format!(
                "the validation fraction must be in (0, 0.5], got {}",
                self.fraction
            )));
        }
        if self.every == 0 || self.patience == 0 {
            return Err(TrainError::Invalid(
                "validation checks need an interval and a patience of at least 1".into(),
            ));
        }
        let held = (rows as f64 * self.fraction).floor() as usize;
        if held == 0 {
            return Err(TrainError::TooFewRows {
                rows,
                needed: (1.0 / self.fraction).ceil() as usize,
                what: "training rows for a validation slice of one row at least",
            });
        }
        Ok(held)
    }
}

/// What early stopping saw, for one output.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationReport {
    pub rows: usize,
    /// The L-BFGS iteration whose parameters were kept (0 = the starting point).
    pub best_iteration: usize,
    /// Validation MSE at that iteration.
    pub best_mse: f64,
    pub checks: usize,
}

/// Relative `Kmm` jitters tried at the starting point, smallest first. The one that works is
/// kept for the whole fit (a jitter that changed between steps would make the objective jump).
const REL_JITTERS: [f64; 5] = [1e-6, 1e-5, 1e-4, 1e-3, 1e-2];
/// The noise floor, relative to the target's variance.
const NOISE_FLOOR: f64 = 1e-6;

/// Observes a long fit (a progress bar). Called from worker threads.
pub trait Progress: Sync {
    /// After L-BFGS iteration `iteration` of output `output`; `objective` is `-bound / rows`.
    fn iteration(&self, _output: usize, _iteration: usize, _objective: f64) {}
    /// Output `output` finished after `iterations` iterations.
    fn output_done(&self, _output: usize, _iterations: usize) {}
}

impl Progress for () {}

/// How one output's fit went.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputReport {
    pub iterations: usize,
    pub evaluations: usize,
    /// Why L-BFGS stopped.
    pub stop: Stop,
    /// The objective (`-bound / rows`) at L-BFGS's last iterate; with early stopping the kept
    /// parameters may be an earlier iterate's (`bound_per_row` is theirs).
    pub objective: f64,
    /// The largest gradient component of the objective at the last iterate.
    pub grad_norm: f64,
    /// The objective's relative decrease over the last `window` iterations (what the
    /// relative-decrease rule compares with its tolerance); `None` if no step was taken.
    pub objective_change: Option<f64>,
    /// The collapsed bound per training row at the optimum.
    pub bound_per_row: f64,
    pub noise: f64,
    pub outputscale: f64,
    pub lengthscales: Vec<f64>,
    /// Relative jitter on `Kmm` that the fit used.
    pub rel_jitter: f64,
    pub validation: Option<ValidationReport>,
}

/// One output's training rows.
#[derive(Debug, Clone, Copy)]
pub struct OutputData<'a> {
    /// Standardised inputs of all rows, `n x d` row-major.
    pub x_rows: &'a [f64],
    /// `x_rows[..n_fit]` column-major, for the gradient's matrix product.
    pub x_fit_mat: &'a Mat<f64>,
    pub y: &'a [f64],
    /// Rows `0..n_fit` enter the bound; `n_fit..n` are validation rows (none if `n_fit == n`).
    pub n_fit: usize,
    pub d: usize,
    /// Threads for this output's row blocks (`super::blocks`): the fit's threads left over
    /// when there are fewer outputs than threads. The result does not depend on it.
    pub threads: usize,
}

/// The best validation check so far.
struct EarlyStopping {
    opts: ValidationOptions,
    best_mse: f64,
    best_theta: Vec<f64>,
    best_iteration: usize,
    since_best: usize,
    checks: usize,
    last_checked: usize,
}

impl EarlyStopping {
    fn new(opts: ValidationOptions, theta0: &[f64], mse0: f64) -> Self {
        Self {
            opts,
            best_mse: mse0,
            best_theta: theta0.to_vec(),
            best_iteration: 0,
            since_best: 0,
            checks: 1,
            last_checked: 0,
        }
    }

    fn check(&mut self, iteration: usize, theta: &[f64], mse: f64) -> ControlFlow<()> {
        self.checks += 1;
        self.last_checked = iteration;
        if mse < self.best_mse {
            self.best_mse = mse;
            self.best_theta.clear();
            self.best_theta.extend_from_slice(theta);
            self.best_iteration = iteration;
            self.since_best = 0;
        } else {
            self.since_best += 1;
        }
        if self.since_best >= self.opts.patience {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }
}

/// The sparse GP with parameters `p` and `q(u)` at its closed-form optimum for the rows
/// `x_rows` (standardised, row-major) and targets `y`.
fn gp_with_optimal_q(
    p: Params,
    rel_jitter: f64,
    x_rows: &[f64],
    y: &[f64],
) -> Result<SparseGp, GpError> {
    let kmm_m = kmm(&p.kernel, &p.inducing, rel_jitter);
    let kmn_m = kmn(&p.kernel, &p.inducing, x_rows);
    let (q_mean, q_cov) = optimal_q(kmm_m.as_ref(), kmn_m.as_ref(), y, p.mean, p.noise)?;
    let jitter = rel_jitter * p.kernel.outputscale;
    SparseGp::new(
        p.kernel,
        p.mean,
        p.noise,
        Some(jitter),
        p.inducing,
        q_mean,
        q_cov,
    )
}

/// Validation MSE of the model at `theta` with `q(u)` at its optimum for the problem's rows;
/// infinite where that model cannot be formed (a trial point the bound itself would reject).
fn validation_mse(prob: &OutputProblem<'_>, theta: &[f64], x_val: &[f64], y_val: &[f64]) -> f64 {
    let Ok(gp) = prob
        .unpack(theta)
        .and_then(|p| gp_with_optimal_q(p, prob.rel_jitter, prob.x_rows, prob.y))
    else {
        return f64::INFINITY;
    };
    let n = y_val.len().max(1) as f64;
    let mse = x_val
        .chunks_exact(prob.d.max(1))
        .zip(y_val)
        .map(|(x, y)| {
            let e = y - gp.predict_mean(x);
            e * e / n
        })
        .sum::<f64>();
    if mse.is_nan() { f64::INFINITY } else { mse }
}

type OutputResult = Result<(SparseGp, OutputReport), GpError>;

/// Fits one output from inducing inputs `z0`, with early stopping when `validation` is given
/// and `data` has validation rows.
pub fn fit_output(
    data: OutputData<'_>,
    z0: &[f64],
    lbfgs: &LbfgsOptions,
    validation: Option<ValidationOptions>,
    learn_inducing: bool,
    mut on_iter: impl FnMut(usize, f64),
) -> Result<(SparseGp, OutputReport), GpError> {
    let d = data.d;
    let (x_fit, y_fit) = (&data.x_rows[..data.n_fit * d], &data.y[..data.n_fit]);
    let (x_val, y_val) = (&data.x_rows[data.n_fit * d..], &data.y[data.n_fit..]);
    let validation = validation.filter(|_| !y_val.is_empty());
    let n = y_fit.len();
    let m = z0.len() / d.max(1);
    let mean = y_fit.iter().sum::<f64>() / n as f64;
    let var = y_fit.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n.max(2) - 1) as f64;
    let scale = if var.is_finite() && var > 0.0 {
        var
    } else {
        1.0
    };
    let noise_floor = NOISE_FLOOR * scale;
    let start = Params {
        // Long lengthscales (a smooth function) are a safe start in any input dimension.
        kernel: SeArd::new(scale, vec![(d as f64).sqrt(); d])?,
        mean,
        noise: noise_floor + 0.1 * scale,
        inducing: z0.to_vec(),
    };
    let mut last_err = GpError::NotPositiveDefinite { jitter: 0.0 };
    for rel_jitter in REL_JITTERS {
        let prob = OutputProblem {
            x_rows: x_fit,
            x_mat: data.x_fit_mat,
            y: y_fit,
            d,
            m,
            noise_floor,
            rel_jitter,
            fixed_inducing: (!learn_inducing).then_some(z0),
            threads: data.threads.max(1),
        };
        let theta0 = prob.pack(&start);
        let mut ws = Workspace::new(m, n);
        let mut early = validation
            .map(|v| EarlyStopping::new(v, &theta0, validation_mse(&prob, &theta0, x_val, y_val)));
        let minimized = minimize(
            |t, g| prob.eval_with(&mut ws, t, g),
            theta0,
            lbfgs,
            |it, f, theta| {
                on_iter(it, f);
                match early.as_mut() {
                    Some(e) if it % e.opts.every == 0 => {
                        e.check(it, theta, validation_mse(&prob, theta, x_val, y_val))
                    }
                    _ => ControlFlow::Continue(()),
                }
            },
        );
        let result = match minimized {
            Ok(r) => r,
            Err(OptimError::Objective(e @ GpError::NotPositiveDefinite { .. })) => {
                last_err = e;
                continue;
            }
            Err(OptimError::Objective(e)) => return Err(e),
            Err(OptimError::NonFiniteStart) => {
                return Err(GpError::NonFinite {
                    what: "collapsed bound at the starting point",
                });
            }
        };
        let (theta, bound_per_row, validation_report) = match early {
            Some(mut e) => {
                if e.last_checked != result.iterations {
                    let mse = validation_mse(&prob, &result.x, x_val, y_val);
                    let _ = e.check(result.iterations, &result.x, mse);
                }
                let mut grad = vec![0.0; e.best_theta.len()];
                let f = prob.eval(&e.best_theta, &mut grad)?;
                let report = ValidationReport {
                    rows: y_val.len(),
                    best_iteration: e.best_iteration,
                    best_mse: e.best_mse,
                    checks: e.checks,
                };
                (e.best_theta, -f, Some(report))
            }
            None => (result.x, -result.f, None),
        };
        let p = prob.unpack(&theta)?;
        let report = OutputReport {
            iterations: result.iterations,
            evaluations: result.evaluations,
            stop: result.stop,
            objective: result.f,
            grad_norm: result.grad_norm,
            objective_change: result.rel_change,
            bound_per_row,
            noise: p.noise,
            outputscale: p.kernel.outputscale,
            lengthscales: p.kernel.lengthscales.clone(),
            rel_jitter,
            validation: validation_report,
        };
        // q(u) from every row: the validation rows chose when to stop, and are data too.
        let gp = gp_with_optimal_q(p, rel_jitter, data.x_rows, data.y)?;
        return Ok((gp, report));
    }
    Err(last_err)
}

/// Fits a model on raw inputs (`n x d` row-major) and targets (`n x p` row-major): the
/// standardiser, k-means++ inducing inputs, then one GP per output. `input_names` name the
/// columns in errors.
pub fn fit_gp(
    inputs: &[f64],
    targets: &[f64],
    d: usize,
    p: usize,
    input_names: &[String],
    opts: &FitOptions,
    progress: &dyn Progress,
) -> Result<(GpModel, Vec<OutputReport>), TrainError> {
    let n = targets.len() / p.max(1);
    if d == 0 || p == 0 || inputs.len() != n * d || targets.len() != n * p {
        return Err(TrainError::Invalid(format!(
            "{} input values and {} target values do not form {n} rows of {d} inputs and {p} outputs",
            inputs.len(),
            targets.len()
        )));
    }
    opts.lbfgs.validate()?;
    if opts.inducing == 0 {
        return Err(TrainError::Invalid(
            "the number of inducing points must be at least 1".into(),
        ));
    }
    if n < opts.inducing {
        return Err(TrainError::TooFewRows {
            rows: n,
            needed: opts.inducing,
            what: "training rows (one per inducing point at least; lower --inducing or record more)",
        });
    }
    let standardizer = Standardizer::fit(inputs, d).map_err(|e| match e {
        GpError::ConstantColumn { column, .. } => TrainError::ConstantInput {
            column,
            name: input_names.get(column).cloned().unwrap_or_default(),
        },
        e => TrainError::Gp {
            output: None,
            source: e,
        },
    })?;
    // The GPs see only the columns that varied; constant ones are reported by the caller
    // (`Standardizer::dropped`) and recorded in the snapshot.
    let raw_d = d;
    let d = standardizer.feature_dim();
    let mut x_rows = vec![0.0; n * d];
    for (o, x) in x_rows.chunks_exact_mut(d).zip(inputs.chunks_exact(raw_d)) {
        standardizer.apply_into(x, o);
    }
    let n_fit = match &opts.validation {
        Some(v) => n - v.rows(n)?,
        None => n,
    };
    if n_fit < opts.inducing {
        return Err(TrainError::TooFewRows {
            rows: n_fit,
            needed: opts.inducing,
            what: "training rows outside the validation slice (one per inducing point at least)",
        });
    }
    let x_fit_mat = Mat::from_fn(n_fit, d, |i, k| x_rows[i * d + k]);
    // Validation rows stay unseen by the fit, k-means included, so their error is honest.
    let z0 = kmeans(&x_rows[..n_fit * d], d, opts.inducing, opts.seed)?;
    let columns: Vec<Vec<f64>> = (0..p)
        .map(|j| targets.chunks_exact(p).map(|row| row[j]).collect())
        .collect();

    // Threads go to outputs first; with fewer outputs than threads, each output's row blocks
    // take the rest.
    let inner_threads = (opts.threads / p.max(1)).max(1);
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<OutputResult>>> = Mutex::new(vec![None; p]);
    let work = || {
        loop {
            let j = next.fetch_add(1, Ordering::Relaxed);
            let Some(y) = columns.get(j) else { break };
            let data = OutputData {
                x_rows: &x_rows,
                x_fit_mat: &x_fit_mat,
                y,
                n_fit,
                d,
                threads: inner_threads,
            };
            let r = fit_output(
                data,
                &z0,
                &opts.lbfgs,
                opts.validation,
                opts.learn_inducing,
                |it, f| progress.iteration(j, it, f),
            );
            if let Ok((_, rep)) = &r {
                progress.output_done(j, rep.iterations);
            }
            if let Ok(mut all) = results.lock()
                && let Some(slot) = all.get_mut(j)
            {
                *slot = Some(r);
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 1..opts.threads.clamp(1, p) {
            s.spawn(work);
        }
        work();
    });
    let results = results
        .into_inner()
        .map_err(|_| TrainError::Invalid("a fitting thread panicked".into()))?;
    let mut outputs = Vec::with_capacity(p);
    let mut reports = Vec::with_capacity(p);
    for (j, r) in results.into_iter().enumerate() {
        match r {
            Some(Ok((gp, rep))) => {
                outputs.push(gp);
                reports.push(rep);
            }
            Some(Err(source)) => {
                return Err(TrainError::Gp {
                    output: Some(j),
                    source,
                });
            }
            None => return Err(TrainError::Invalid(format!("output {j} was not fitted"))),
        }
    }
    let model = GpModel::new(standardizer, outputs).map_err(|source| TrainError::Gp {
        output: None,
        source,
    })?;
    Ok((model, reports))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// y = sin(2 x0) + 0.5 x1 + noise(sd 0.1), with x in [-2, 2]^2 on a fixed pseudo-random grid.
    pub(crate) fn synthetic(n: usize) -> (Vec<f64>, Vec<f64>) {
        let mut s: u64 = 12345;
        let mut unif = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut x = Vec::new();
        let mut y = Vec::new();
        for _ in 0..n {
            let (a, b) = (4.0 * unif() - 2.0, 4.0 * unif() - 2.0);
            // Box-Muller for the noise.
            let (u1, u2) = (unif().max(1e-300), unif());
            let e = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
            x.extend([a, b]);
            y.push((2.0 * a).sin() + 0.5 * b + 0.1 * e);
        }
        (x, y)
    }

    #[test]
    fn recovers_the_noise_level_and_is_thread_count_independent() {
        let (x, y) = synthetic(300);
        let names = vec!["a".into(), "b".into()];
        let opts = FitOptions {
            inducing: 15,
            seed: 3,
            lbfgs: LbfgsOptions {
                max_iters: 300,
                ..Default::default()
            },
            threads: 1,
            validation: None,
            learn_inducing: true,
        };
        // Two outputs: the function, and its negative.
        let targets: Vec<f64> = y.iter().flat_map(|v| [*v, -*v]).collect();
        let (model, reports) = fit_gp(&x, &targets, 2, 2, &names, &opts, &()).unwrap();
        for r in &reports {
            assert!(
                (r.noise.sqrt() - 0.1).abs() < 0.03,
                "noise sd {} should be near 0.1 ({r:?})",
                r.noise.sqrt()
            );
        }
        let threaded = FitOptions {
            threads: 2,
            ..opts.clone()
        };
        let (model2, _) = fit_gp(&x, &targets, 2, 2, &names, &threaded, &()).unwrap();
        assert_eq!(model, model2);
        // With Z held at the k-means++ centres the noise is found too (the approximation is
        // coarser, so the tolerance is wider), and Z is exactly where k-means put it.
        let fixed = FitOptions {
            learn_inducing: false,
            ..opts
        };
        let (model3, reports) = fit_gp(&x, &targets, 2, 2, &names, &fixed, &()).unwrap();
        for r in &reports {
            assert!(
                (r.noise.sqrt() - 0.1).abs() < 0.05,
                "noise sd {} should be near 0.1 ({r:?})",
                r.noise.sqrt()
            );
        }
        let mut xs = vec![0.0; x.len()];
        for (o, r) in xs.chunks_exact_mut(2).zip(x.chunks_exact(2)) {
            model3.standardizer.apply_into(r, o);
        }
        let z0 = kmeans(&xs, 2, 15, 3).unwrap();
        assert_eq!(model3.outputs[0].inducing, z0);
        assert_eq!(model3.outputs[1].inducing, z0);
    }

    #[test]
    fn a_default_fit_stops_on_its_convergence_rule_and_says_why() {
        let (x, y) = synthetic(300);
        let names = vec!["a".into(), "b".into()];
        let opts = FitOptions {
            inducing: 15,
            seed: 3,
            ..Default::default()
        };
        let (_, reports) = fit_gp(&x, &y, 2, 1, &names, &opts, &()).unwrap();
        let r = &reports[0];
        assert!(
            matches!(r.stop, Stop::FunctionTolerance | Stop::GradientTolerance),
            "{r:?}"
        );
        // scipy's single-step rule at the former defaults ran this fit more than 1.5 times as
        // long (1.8 times since the vectorised kernel's rounding; twice before it) for a
        // bound that differs in the fifth digit.
        let old_rule = FitOptions {
            lbfgs: LbfgsOptions {
                ftol: 1e-9,
                window: 1,
                gtol: 1e-6,
                ..Default::default()
            },
            ..opts.clone()
        };
        let (_, old) = fit_gp(&x, &y, 2, 1, &names, &old_rule, &()).unwrap();
        assert!(
            3 * r.iterations < 2 * old[0].iterations,
            "{r:?} against {:?}",
            old[0]
        );
        assert!(
            (r.bound_per_row - old[0].bound_per_row).abs() < 1e-4 * old[0].bound_per_row.abs(),
            "{r:?} against {:?}",
            old[0]
        );
        assert_eq!(
            r.objective, -r.bound_per_row,
            "no early stopping: the last iterate is kept"
        );
        let change = r.objective_change.unwrap_or(f64::NAN);
        match r.stop {
            Stop::FunctionTolerance => assert!(change <= opts.lbfgs.ftol, "{r:?}"),
            _ => assert!(r.grad_norm <= opts.lbfgs.gtol, "{r:?}"),
        }
        // Capped before it converges: the cap is the reason, with the figures at that point.
        let capped = FitOptions {
            lbfgs: LbfgsOptions {
                max_iters: 5,
                ..Default::default()
            },
            ..opts.clone()
        };
        let (_, reports) = fit_gp(&x, &y, 2, 1, &names, &capped, &()).unwrap();
        let c = &reports[0];
        assert_eq!((c.stop, c.iterations), (Stop::MaxIterations, 5), "{c:?}");
        assert!(
            c.grad_norm > opts.lbfgs.gtol && c.objective > r.objective,
            "{c:?}"
        );
        assert!(
            c.objective_change.is_some_and(|v| v > opts.lbfgs.ftol),
            "{c:?}"
        );
        // Options no fit can run with are refused before any work.
        let bad = FitOptions {
            lbfgs: LbfgsOptions {
                window: 0,
                ..Default::default()
            },
            ..opts
        };
        let err = fit_gp(&x, &y, 2, 1, &names, &bad, &()).unwrap_err();
        assert!(
            matches!(err, TrainError::Optimiser(LbfgsOptionsError::EmptyWindow)),
            "{err}"
        );
    }

    #[test]
    fn early_stopping_keeps_the_iterate_that_predicts_the_validation_rows_best() {
        // The last 30% of rows carry the negated function: the better the fit of the first
        // 70%, the worse those rows are predicted, so the validation error rises from the first
        // checks on and the fit must stop long before its cap, keeping an early iterate.
        let (x, mut y) = synthetic(200);
        for v in &mut y[140..] {
            *v = -*v;
        }
        let names = vec!["a".into(), "b".into()];
        let validation = ValidationOptions {
            fraction: 0.3,
            every: 1,
            patience: 3,
        };
        let opts = FitOptions {
            inducing: 10,
            seed: 1,
            lbfgs: LbfgsOptions {
                max_iters: 200,
                ftol: 0.0,
                gtol: 0.0,
                ..Default::default()
            },
            threads: 1,
            validation: Some(validation),
            learn_inducing: true,
        };
        let (_, reports) = fit_gp(&x, &y, 2, 1, &names, &opts, &()).unwrap();
        let r = &reports[0];
        let v = r.validation.as_ref().unwrap();
        assert_eq!(r.stop, Stop::Requested, "{r:?}");
        assert_eq!(v.rows, 60);
        assert_eq!(
            r.iterations,
            v.best_iteration + validation.patience,
            "{r:?}"
        );
        assert_eq!(
            v.checks,
            r.iterations + 1,
            "one check at the start, one per iteration"
        );
        assert!(v.best_mse.is_finite() && v.best_mse > 0.0);

        // Without validation the same data runs on to the cap.
        let plain = FitOptions {
            validation: None,
            ..opts.clone()
        };
        let (_, reports) = fit_gp(&x, &y, 2, 1, &names, &plain, &()).unwrap();
        assert!(reports[0].validation.is_none());
        assert!(reports[0].iterations > r.iterations, "{:?}", reports[0]);
    }

    #[test]
    fn rejects_validation_options_out_of_range() {
        let (x, y) = synthetic(50);
        let names = vec!["a".into(), "b".into()];
        for (fraction, every, patience) in [
            (0.0, 1, 1),
            (0.7, 1, 1),
            (f64::NAN, 1, 1),
            (0.1, 0, 1),
            (0.1, 1, 0),
        ] {
            let opts = FitOptions {
                inducing: 5,
                validation: Some(ValidationOptions {
                    fraction,
                    every,
                    patience,
                }),
                ..Default::default()
            };
            let err = fit_gp(&x, &y, 2, 1, &names, &opts, &()).unwrap_err();
            assert!(matches!(err, TrainError::Invalid(_)), "{err}");
        }
        // 5% of 10 rows is no row at all.
        let opts = FitOptions {
            inducing: 5,
            validation: Some(ValidationOptions {
                fraction: 0.05,
                ..Default::default()
            }),
            ..Default::default()
        };
        let err = fit_gp(&x[..20], &y[..10], 2, 1, &names, &opts, &()).unwrap_err();
        assert!(matches!(err, TrainError::TooFewRows { .. }), "{err}");
    }

    #[test]
    fn leaves_a_constant_column_out_and_names_too_few_rows() {
        let x: Vec<f64> = (0..40)
            .flat_map(|i| [(i as f64 / 7.0).sin(), 1.0])
            .collect();
        let y: Vec<f64> = (0..40).map(|i| (i as f64 / 7.0).sin() * 2.0).collect();
        let names = vec!["obs[0]".into(), "obs[1]".into()];
        let opts = FitOptions {
            inducing: 5,
            lbfgs: LbfgsOptions {
                max_iters: 50,
                ..Default::default()
            },
            ..Default::default()
        };
        // Column 1 never changes: the GP reads column 0 only, and predicts as well as with it.
        let (model, _) = fit_gp(&x, &y, 2, 1, &names, &opts, &()).unwrap();
        assert_eq!(model.standardizer.dropped(), vec![1]);
        assert_eq!((model.input_dim(), model.feature_dim()), (2, 1));
        assert_eq!(model.outputs[0].input_dim(), 1);
        let mut scratch = [0.0; 2];
        let mut out = [0.0];
        for (row, y) in x.chunks_exact(2).zip(&y).step_by(5) {
            model.predict_mean_into(row, &mut scratch, &mut out);
            assert!((out[0] - y).abs() < 0.05, "{} vs {y}", out[0]);
        }
        // Every column constant: an error that names one.
        let flat: Vec<f64> = (0..40).flat_map(|_| [3.0, 1.0]).collect();
        let err = fit_gp(&flat, &y, 2, 1, &names, &opts, &()).unwrap_err();
        assert!(err.to_string().contains("obs[0]"), "{err}");
        assert!(err.to_string().contains("every GP input column"), "{err}");
        let opts = FitOptions {
            inducing: 50,
            ..Default::default()
        };
        let err = fit_gp(&x, &y, 2, 1, &names, &opts, &()).unwrap_err();
        assert!(
            matches!(
                err,
                TrainError::TooFewRows {
                    rows: 40,
                    needed: 50,
                    ..
                }
            ),
            "{err}"
        );
    }
}
