use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use envdrift::calibrate::Budget;
use envdrift::data::{Transition, read_transitions};
use envdrift::model::{LabelTransform, MonitorKind, ScoreKind};
use envdrift::monitor::{LoadedModel, PipelineOptions};
use envdrift::train::dataset::sha256_hex;
use envdrift::train::optimize;
use envdrift::train::{
    FitOptions, LbfgsOptions, Progress, Scoring, TrainConfig, ValidationOptions, train,
};
use indicatif::{ProgressBar, ProgressStyle};

use super::choices::{GpMonitor, LabelTransformArg};
use super::train_report::{Run, TrainSummary};

/// Fit a GPAction or GPState model from a transition file (the paper's offline stage).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Transitions of the training environment (JSON Lines); the last 20% are held out.
    #[arg(long)]
    pub data: PathBuf,
    /// `action` (GPAction, the paper's method) or `state` (GPState, the baseline).
    #[arg(long, value_enum)]
    pub monitor: GpMonitor,
    /// Where to write the model snapshot.
    #[arg(long)]
    pub out: PathBuf,
    /// A separate run of the training environment for the reference statistics (default: the
    /// held-out 20%).
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Inducing points per output.
    #[arg(long, default_value_t = 100)]
    pub inducing: usize,
    /// Seed of the k-means++ initialisation; the rest of the fit is deterministic.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// L-BFGS iteration cap per output (a backstop: fits normally stop on --tol or --gtol).
    #[arg(long, default_value_t = 1000)]
    pub max_iters: usize,
    /// L-BFGS stops when the objective (-bound per training row) fell by at most this,
    /// relative to max(|objective|, 1), over the last --tol-window iterations.
    #[arg(long, visible_alias = "ftol", default_value_t = optimize::DEFAULT_FTOL)]
    pub tol: f64,
    /// Iterations the --tol decrease is measured over (1: scipy's single-step rule).
    #[arg(long, default_value_t = optimize::DEFAULT_WINDOW)]
    pub tol_window: usize,
    /// L-BFGS stops when the largest gradient component of the per-row objective is at most
    /// this.
    #[arg(long, default_value_t = optimize::DEFAULT_GTOL)]
    pub gtol: f64,
    /// Early stopping: hold out this share of the fitted rows (the last ones, in order) and keep
    /// the parameters that predict them best; 0 fits every row to L-BFGS's own convergence.
    #[arg(long, default_value_t = 0.0)]
    pub validation: f64,
    /// With --validation: L-BFGS iterations between validation checks.
    #[arg(long, default_value_t = 10)]
    pub validate_every: usize,
    /// With --validation: checks without improvement before the fit of an output stops.
    #[arg(long, default_value_t = 10)]
    pub patience: usize,
    /// Keep the inducing inputs at their k-means++ centres and fit only the kernel, noise and
    /// mean (d + 3 parameters per output instead of d + 3 + inducing x d).
    #[arg(long)]
    pub fixed_inducing: bool,
    /// Worker threads (outputs are fitted in parallel); default: the available cores.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Clean recorded actions before use: `auto` recognises the environments that need it
    /// from the data (LunarLander's dead-zone engines: the paper's transform) and says so;
    /// `none`; or `lunar-lander`. The choice is stored in the model, which then applies it.
    #[arg(long, value_enum, default_value_t = LabelTransformArg::Auto)]
    pub label_transform: LabelTransformArg,
    /// The score: `mse` (the paper's squared error), `ssr` (the squared error over the GP's
    /// predictive variance) or `nlpd` (negative log predictive density). Default: envdrift's
    /// (docs/evaluation.md, "Choosing the defaults").
    #[arg(long)]
    pub score: Option<String>,
    /// Steps after each reset that give no score. Default: envdrift's.
    #[arg(long)]
    pub skip_after_reset: Option<u32>,
    /// The floor under the reference spread, as a fraction of the score's natural scale (the
    /// targets' variance for mse, 1 for ssr and nlpd); 0 for none. Default: envdrift's.
    #[arg(long)]
    pub reference_floor: Option<f64>,
    /// Scores above this fraction of the score's natural scale count logarithmically
    /// (`ln(1 + s / (c * scale))`), so the few steps a model cannot explain do not set the
    /// reference spread; 0 for none (the paper). Not with `--score nlpd`, which turns the default
    /// compression off. Default: envdrift's (1).
    #[arg(long)]
    pub score_compress: Option<f64>,
    /// The paper's scoring exactly (mse, every step, no floor, no compression); other score
    /// flags then refine it.
    #[arg(long)]
    pub paper_score: bool,
    /// Calibrate the detectors to a false-alarm budget: undrifted steps between false alarms
    /// (ARL0), e.g. 100000 or 1e5; the flag alone takes envdrift's default (100000). The
    /// calibration resamples the --reference run's episodes (or the held-out 20%'s) and is
    /// stored in the model; `envdrift calibrate` can redo it later on longer recordings.
    #[arg(long, num_args = 0..=1, default_missing_value = "100000", allow_negative_numbers = true)]
    pub false_alarm_every: Option<Budget>,
    /// Print a JSON summary instead of text.
    #[arg(long)]
    pub json: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn read_file(path: &Path) -> anyhow::Result<(Vec<Transition>, Vec<u8>)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let rows = read_transitions(&bytes[..]).with_context(|| format!("{}", path.display()))?;
    Ok((rows, bytes))
}

/// One bar over all outputs' iteration budgets; an output that converges early fills its share.
struct Bar {
    bar: ProgressBar,
    max_iters: u64,
}

impl Progress for Bar {
    fn iteration(&self, output: usize, iteration: usize, objective: f64) {
        self.bar.inc(1);
        if iteration.is_multiple_of(10) {
            self.bar
                .set_message(format!("output {output}: -bound/row {objective:.5}"));
        }
    }

    fn output_done(&self, _output: usize, iterations: usize) {
        self.bar
            .inc(self.max_iters.saturating_sub(iterations as u64));
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let kind = MonitorKind::from(args.monitor);
    let lbfgs = LbfgsOptions {
        max_iters: args.max_iters,
        ftol: args.tol,
        window: args.tol_window,
        gtol: args.gtol,
        ..Default::default()
    };
    lbfgs
        .validate()
        .context("--max-iters, --tol, --tol-window or --gtol")?;
    let (rows, bytes) = read_file(&args.data)?;
    let label_transform = match args.label_transform.fixed() {
        Some(fixed) => fixed,
        None => {
            let t = LabelTransform::recognise(rows.iter().map(Transition::as_ref));
            if let Some(t) = t {
                eprintln!(
                    "note: the data looks like LunarLander (continuous); its actions are cleaned with the {} label transform (--label-transform none to keep them raw)",
                    t.name()
                );
            }
            t
        }
    };
    let mut scoring = if args.paper_score {
        Scoring::PAPER
    } else {
        Scoring::DEFAULT
    };
    if let Some(s) = &args.score {
        let kind = s.parse::<ScoreKind>().map_err(anyhow::Error::msg)?;
        scoring.settings = scoring.settings.with_kind(kind);
    }
    if let Some(k) = args.skip_after_reset {
        scoring.settings.skip_after_reset = k;
    }
    if let Some(c) = args.score_compress {
        scoring.settings.compress = c;
    }
    scoring
        .settings
        .validate()
        .map_err(|e| anyhow::anyhow!("--score-compress: {e}"))?;
    if let Some(f) = args.reference_floor {
        if !(f.is_finite() && f >= 0.0) {
            anyhow::bail!("--reference-floor must be a number >= 0, got {f}");
        }
        scoring.floor = f;
    }
    let reference = match &args.reference {
        Some(p) => Some(read_file(p)?),
        None => None,
    };
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let cfg = TrainConfig {
        kind,
        fit: FitOptions {
            inducing: args.inducing,
            seed: args.seed,
            lbfgs,
            threads: threads.max(1),
            validation: (args.validation != 0.0).then_some(ValidationOptions {
                fraction: args.validation,
                every: args.validate_every,
                patience: args.patience,
            }),
            learn_inducing: !args.fixed_inducing,
        },
        label_transform,
        scoring,
    };
    let outputs = kind
        .gp_dims(
            rows.first().map_or(0, |r| r.obs.len()),
            rows.first().map_or(0, |r| r.action.len()),
        )
        .map_or(1, |(_, p)| p);
    let show = !args.quiet && std::io::stderr().is_terminal();
    let bar = if show {
        let b = ProgressBar::new((outputs * args.max_iters) as u64);
        if let Ok(style) =
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {percent}% {msg}")
        {
            b.set_style(style.progress_chars("=> "));
        }
        b
    } else {
        ProgressBar::hidden()
    };
    let progress = Bar {
        bar,
        max_iters: args.max_iters as u64,
    };
    let started = Instant::now();
    let data_sha256 = sha256_hex(&bytes);
    let mut outcome = train(
        &rows,
        &data_sha256,
        reference.as_ref().map(|(r, _)| r.as_slice()),
        &cfg,
        &progress,
    )
    .with_context(|| format!("training on {}", args.data.display()))?;
    progress.bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    for (c, name) in &outcome.report.dropped_inputs {
        eprintln!(
            "warning: GP input column {c} ({name}) is constant in the training rows; it is left out of the model"
        );
    }
    outcome.snapshot.meta.created_unix = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let calibrated = match args.false_alarm_every {
        Some(budget) => {
            // The reference run the statistics came from: the file, or the held-out rows.
            let (runs, source) = match &reference {
                Some((r, b)) => (
                    r.as_slice(),
                    (
                        args.reference
                            .as_deref()
                            .unwrap_or(Path::new(""))
                            .display()
                            .to_string(),
                        sha256_hex(b),
                    ),
                ),
                None => (
                    &rows[envdrift::train::dataset::train_rows(rows.len())..],
                    (
                        format!("{} (held-out 20%)", args.data.display()),
                        data_sha256.clone(),
                    ),
                ),
            };
            let model = LoadedModel::new(outcome.snapshot.clone())?;
            let out = super::calibration::run(
                &model,
                &[runs],
                vec![source],
                budget,
                envdrift::calibrate::all_detectors(),
                PipelineOptions {
                    seed: args.seed,
                    ..PipelineOptions::DEFAULT
                },
                args.seed,
                threads.max(1),
                args.quiet || args.json,
            )
            .context("calibrating the detectors (--false-alarm-every)")?;
            outcome.snapshot.calibration = Some(out.calibration.clone());
            Some(out)
        }
        None => None,
    };
    outcome
        .snapshot
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let id = outcome.snapshot.id()?;
    let r = &outcome.report;
    let reference = &outcome.snapshot.reference;
    if args.json {
        let summary = TrainSummary::new(
            &outcome,
            Run {
                model: args.out.display().to_string(),
                model_id: &id,
                kind,
                fit: &cfg.fit,
                seconds,
            },
        );
        let mut v = serde_json::to_value(&summary)?;
        if let (Some(c), Some(m)) = (&calibrated, v.as_object_mut()) {
            for w in &c.warnings {
                eprintln!("warning: {w}");
            }
            let mut cal = serde_json::to_value(&c.calibration)?;
            if let Some(r) = cal
                .pointer_mut("/reference")
                .and_then(|r| r.as_object_mut())
            {
                r.remove("values");
            }
            m.insert("calibration".into(), cal);
        }
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "trained {} on {} rows ({} fitted, {} held out), {} inducing points, seed {}, in {:.1} s",
            kind.name(),
            r.rows,
            r.train_rows,
            r.heldout_rows,
            cfg.fit.inducing,
            cfg.fit.seed,
            seconds
        );
        for (j, o) in r.outputs.iter().enumerate() {
            println!(
                "  output {j}: held-out MSE {:.4e}, NLPD {:.4}; noise {:.3e}, {} iterations (stop: {}; objective {:.6}, gradient max {:.2e})",
                r.heldout_mse.get(j).copied().unwrap_or(f64::NAN),
                r.heldout_nlpd.get(j).copied().unwrap_or(f64::NAN),
                o.noise,
                o.iterations,
                o.stop.name(),
                o.objective,
                o.grad_norm
            );
            if let Some(v) = &o.validation {
                println!(
                    "    validation ({} rows): best MSE {:.4e} at iteration {} of {} checks",
                    v.rows, v.best_mse, v.best_iteration, v.checks
                );
            }
        }
        println!(
            "  score {}; reference ({}): n {}, mu {:.4e}, sigma {:.4e}, floor {:.4e}",
            outcome.snapshot.score.describe(),
            r.reference_source.name(),
            reference.n,
            reference.mu,
            reference.sigma,
            reference.sigma_floor
        );
        match &calibrated {
            Some(c) => super::calibration::print(c),
            None => println!(
                "  detectors not calibrated: they run at fixed defaults, whose false-alarm rate depends on the environment (--false-alarm-every, or `envdrift calibrate`, sets it)"
            ),
        }
        println!("wrote {} (model {id})", args.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
