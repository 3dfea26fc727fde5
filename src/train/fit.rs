//! The fit of one output's sparse GP, and of a whole model (one independent GP per output).
//!
//! Per output: start from k-means++ inducing inputs and data-scaled hyperparameters, maximise
//! the collapsed bound with L-BFGS over lengthscales, outputscale, noise, mean and `Z`, then set
//! `q(u)` to its closed-form optimum. Outputs share nothing but the inputs and the initial `Z`,
//! so they are fitted on worker threads; each fit is sequential, so the result does not depend
//! on the number of threads.

use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use faer::Mat;

use super::TrainError;
use super::bound::optimal_q;
use super::kernel_grad::{kmm, kmn};
use super::kmeans::kmeans;
use super::objective::{OutputProblem, Params};
use super::optimize::{LbfgsOptions, OptimError, Stop, minimize};
use crate::gp::{GpError, GpModel, SeArd, SparseGp, Standardizer};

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
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            inducing: 100,
            seed: 0,
            lbfgs: LbfgsOptions::default(),
            threads: 1,
        }
    }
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
    pub stop: Stop,
    /// The collapsed bound per training row at the optimum.
    pub bound_per_row: f64,
    pub noise: f64,
    pub outputscale: f64,
    pub lengthscales: Vec<f64>,
    /// Relative jitter on `Kmm` that the fit used.
    pub rel_jitter: f64,
}

type OutputResult = Result<(SparseGp, OutputReport), GpError>;

/// Fits one output on standardised inputs (`x_rows`, `n x d` row-major) from inducing inputs
/// `z0`.
pub fn fit_output(
    x_rows: &[f64],
    x_mat: &Mat<f64>,
    y: &[f64],
    z0: &[f64],
    d: usize,
    lbfgs: &LbfgsOptions,
    mut on_iter: impl FnMut(usize, f64),
) -> Result<(SparseGp, OutputReport), GpError> {
    let n = y.len();
    let m = z0.len() / d.max(1);
    let mean = y.iter().sum::<f64>() / n as f64;
    let var = y.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n.max(2) - 1) as f64;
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
            x_rows,
            x_mat,
            y,
            d,
            m,
            noise_floor,
            rel_jitter,
        };
        let theta0 = prob.pack(&start);
        let result = match minimize(|t, g| prob.eval(t, g), theta0, lbfgs, &mut on_iter) {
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
        let p = prob.unpack(&result.x)?;
        let kmm_m = kmm(&p.kernel, &p.inducing, rel_jitter);
        let kmn_m = kmn(&p.kernel, &p.inducing, x_rows);
        let (q_mean, q_cov) = optimal_q(kmm_m.as_ref(), kmn_m.as_ref(), y, p.mean, p.noise)?;
        let jitter = rel_jitter * p.kernel.outputscale;
        let report = OutputReport {
            iterations: result.iterations,
            evaluations: result.evaluations,
            stop: result.stop,
            bound_per_row: -result.f,
            noise: p.noise,
            outputscale: p.kernel.outputscale,
            lengthscales: p.kernel.lengthscales.clone(),
            rel_jitter,
        };
        let gp = SparseGp::new(
            p.kernel,
            p.mean,
            p.noise,
            Some(jitter),
            p.inducing,
            q_mean,
            q_cov,
        )?;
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
    let mut x_rows = vec![0.0; inputs.len()];
    for (o, x) in x_rows.chunks_exact_mut(d).zip(inputs.chunks_exact(d)) {
        standardizer.apply_into(x, o);
    }
    let x_mat = Mat::from_fn(n, d, |i, k| x_rows[i * d + k]);
    let z0 = kmeans(&x_rows, d, opts.inducing, opts.seed)?;
    let columns: Vec<Vec<f64>> = (0..p)
        .map(|j| targets.chunks_exact(p).map(|row| row[j]).collect())
        .collect();

    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<OutputResult>>> = Mutex::new(vec![None; p]);
    let work = || {
        loop {
            let j = next.fetch_add(1, Ordering::Relaxed);
            let Some(y) = columns.get(j) else { break };
            let r = fit_output(&x_rows, &x_mat, y, &z0, d, &opts.lbfgs, |it, f| {
                progress.iteration(j, it, f)
            });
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
        let threaded = FitOptions { threads: 2, ..opts };
        let (model2, _) = fit_gp(&x, &targets, 2, 2, &names, &threaded, &()).unwrap();
        assert_eq!(model, model2);
    }

    #[test]
    fn names_a_constant_column_and_too_few_rows() {
        let x: Vec<f64> = (0..40).flat_map(|i| [i as f64, 1.0]).collect();
        let y: Vec<f64> = (0..40).map(|i| i as f64).collect();
        let names = vec!["obs[0]".into(), "obs[1]".into()];
        let opts = FitOptions {
            inducing: 5,
            ..Default::default()
        };
        let err = fit_gp(&x, &y, 2, 1, &names, &opts, &()).unwrap_err();
        assert!(err.to_string().contains("obs[1]"), "{err}");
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
