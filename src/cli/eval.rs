use std::process::ExitCode;

use std::path::PathBuf;

use anyhow::Context;
use envdrift::detect::DetectorSpec;
use envdrift::eval::{
    DataSource, EvalReport, LabelChoice, ProtocolConfig, ProtocolProgress, RecordingSource,
    SimSource, Variant, run_protocol,
};
use envdrift::sim::{EnvKind, EnvParams};
use envdrift::train::{FitOptions, LbfgsOptions};

use super::choices::LabelTransformArg;

/// The paper's published results (Table III), for side-by-side comparison.
const PUBLISHED: &str = include_str!("../../tests/data/published/published-summary.csv");
/// The paper's raw results, 30 runs per cell, for its ranks and critical differences.
const PUBLISHED_RUNS: &str = include_str!("../../tests/data/published/published-runs.csv");

/// Run the paper's experiment: train GPAction and GPState, then score drifting production
/// runs with every detector and method, and compare with the published results. Runs come
/// from a recorded set (`--data DIR`, any of the paper's four environments, recorded with
/// learned policies by `bench/agents/record.py`) or from the built-in simulator (`--env`).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A recorded set: a folder with `manifest.json` (see docs/evaluation.md). Repeatable:
    /// each set (one environment) is evaluated in turn and the report gathers them all.
    /// Overrides --env and the simulator's sizes.
    #[arg(long)]
    pub data: Vec<PathBuf>,
    /// Simulated environment when no --data: pendulum (gravity 10 -> 10.5) or mountain-car
    /// (leftward wind).
    #[arg(long, default_value = "pendulum")]
    pub env: String,
    /// GP models trained per method, each on its own training run (the paper: 3). With
    /// --data: at most this many of the recorded models.
    #[arg(long, default_value_t = 3)]
    pub models: usize,
    /// Production runs per model (the paper: 10). With --data: at most this many.
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    /// Training rows per model (the first ones of the run; the paper: 20000).
    #[arg(long, default_value_t = 20000)]
    pub train_steps: u64,
    /// Reference rows per model (the paper: 4000).
    #[arg(long, default_value_t = 4000)]
    pub reference_steps: u64,
    /// Steps of each simulated production run (the paper: 6000).
    #[arg(long, default_value_t = 6000)]
    pub steps: u64,
    /// The step at which simulated production runs drift (the paper: 3000).
    #[arg(long, default_value_t = 3000)]
    pub drift_at: u64,
    #[arg(long, default_value_t = 100)]
    pub inducing: usize,
    /// L-BFGS iteration cap per GP output.
    #[arg(long, default_value_t = 1000)]
    pub max_iters: usize,
    /// Detectors to run, comma-separated, river's defaults.
    #[arg(
        long,
        default_value = "prob-cusum,page-hinkley,adwin,kswin",
        value_delimiter = ','
    )]
    pub detectors: Vec<String>,
    /// Scoring and detection variants compared on the same fits: `paper`, `envdrift` (the
    /// defaults), or `NAME:key=value,...` (keys: base, detectors, budget (a false-alarm
    /// budget the detectors are calibrated to, e.g. budget=1e4), score, floor, compress, skip,
    /// sign, window, reset, hold, and DETECTOR.PARAMETER such as kswin.alpha; see
    /// docs/evaluation.md). Repeatable.
    #[arg(long = "variant", default_values_t = ["paper".to_string(), "envdrift".to_string()])]
    pub variants: Vec<String>,
    /// Label cleaning: auto (as the recording says, else recognised from the data), none, or
    /// lunar-lander.
    #[arg(long, value_enum, default_value_t = LabelTransformArg::Auto)]
    pub label_transform: LabelTransformArg,
    /// Models evaluated in parallel (default: the available cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write the report (tables as CSV and Markdown, ranks, figures, index.html) to this
    /// folder.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print the whole report as JSON.
    #[arg(long)]
    pub json: bool,
}

struct Stderr;

impl ProtocolProgress for Stderr {
    fn stage(&self, message: &str) {
        eprintln!("{message}");
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let detectors = args
        .detectors
        .iter()
        .map(|d| DetectorSpec::default_for(d.trim()))
        .collect::<Result<Vec<_>, _>>()?;
    if args.models == 0 || args.runs == 0 {
        anyhow::bail!("--models and --runs must be at least 1");
    }
    let variants = args
        .variants
        .iter()
        .map(|v| Variant::parse(v))
        .collect::<Result<Vec<_>, _>>()
        .map_err(anyhow::Error::msg)?;
    let mut names: Vec<&str> = variants.iter().map(|v| v.name.as_str()).collect();
    names.sort_unstable();
    if names.windows(2).any(|w| w[0] == w[1]) {
        anyhow::bail!("two --variant options share a name");
    }
    let label = match args.label_transform.fixed() {
        Some(fixed) => LabelChoice::Fixed(fixed),
        None => LabelChoice::Auto,
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cfg = ProtocolConfig {
        fit: FitOptions {
            inducing: args.inducing,
            threads: cores,
            lbfgs: LbfgsOptions {
                max_iters: args.max_iters,
                ..Default::default()
            },
            ..FitOptions::default()
        },
        detectors,
        variants,
        label,
        jobs: args.jobs.unwrap_or(cores).max(1),
    };
    let mut sources: Vec<Box<dyn DataSource>> = Vec::new();
    for dir in &args.data {
        // Every set is opened (and its manifest checked) before the first is evaluated.
        let mut s = RecordingSource::open(dir)?;
        s.max_models = args.models;
        s.max_runs = args.runs;
        s.max_train_rows = usize::try_from(args.train_steps).unwrap_or(usize::MAX);
        s.max_reference_rows = usize::try_from(args.reference_steps).unwrap_or(usize::MAX);
        sources.push(Box::new(s));
    }
    if sources.is_empty() {
        let kind: EnvKind = args.env.parse().map_err(anyhow::Error::msg)?;
        sources.push(Box::new(SimSource {
            train_env: EnvParams::defaults(kind),
            drifted_env: EnvParams::paper_drift(kind),
            models: args.models,
            runs_per_model: args.runs,
            train_steps: args.train_steps,
            reference_steps: args.reference_steps,
            production_steps: args.steps,
            drift_at: args.drift_at,
            seed: args.seed,
        }));
    }
    if let Some(dir) = &args.report {
        // Fail now, not after an hour of evaluation, if the report cannot be written there.
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the report folder {}", dir.display()))?;
    }
    let mut reports = Vec::with_capacity(sources.len());
    for source in &sources {
        eprintln!("== {}", source.describe());
        let report = run_protocol(source.as_ref(), &cfg, &Stderr)?;
        if !args.json {
            print_tables(&report);
        }
        reports.push(report);
    }
    if let Some(dir) = &args.report {
        let written = envdrift::report::write_report(&reports, PUBLISHED, PUBLISHED_RUNS, dir)
            .with_context(|| format!("writing the report to {}", dir.display()))?;
        eprintln!(
            "report: {} ({written} files)",
            dir.join("index.html").display()
        );
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    }
    Ok(ExitCode::SUCCESS)
}

/// The environment's name in the published results.
pub fn paper_env(env: &str) -> &'static str {
    match env {
        "pendulum" => "Pendulum",
        "mountain-car" => "MountainCar",
        "lunar-lander" => "LunarLander",
        "reacher" => "Reacher",
        _ => "",
    }
}

pub fn paper_detector(name: &str) -> &'static str {
    match name {
        "prob-cusum" => "ProbCUSUM",
        "page-hinkley" => "PageHinkley",
        "adwin" => "ADWIN",
        _ => "KSWIN",
    }
}

/// The published mean of `metric` for (env, detector, method), if the paper has it.
fn published(env: &str, detector: &str, method: &str, metric: &str) -> Option<f64> {
    PUBLISHED.lines().skip(1).find_map(|l| {
        let f: Vec<&str> = l.split(',').collect();
        (f.len() >= 5 && f[0] == metric && f[1] == env && f[2] == detector && f[3] == method)
            .then(|| f[4].parse().ok())
            .flatten()
    })
}

fn print_tables(r: &EvalReport) {
    let env = paper_env(&r.env);
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2}"));
    println!("{}", r.source);
    if let Some(l) = &r.label_transform {
        println!("label transform: {l}");
    }
    for v in &r.variants {
        println!();
        println!("== variant {}: {}", v.variant.name, v.description);
        println!(
            "{} runs per detector and method; F false alarms, D delay, S normalised score (lower is better); paper's values in brackets",
            r.runs
        );
        for b in &v.blocks {
            println!();
            println!("{}", b.detector);
            println!(
                "  {:<14} {:>18} {:>20} {:>16} {:>9}",
                "method", "F (paper)", "D (paper)", "S (paper)", "detected"
            );
            let det = paper_detector(&b.detector);
            for m in &b.methods {
                println!(
                    "  {:<14} {:>8.2} ({:>7}) {:>9.1} ({:>8}) {:>6.2} ({:>7}) {:>6}/{}",
                    m.method,
                    m.false_alarms_mean,
                    fmt(published(env, det, &m.method, "false_alarms")),
                    m.delay_mean,
                    fmt(published(env, det, &m.method, "delay")),
                    m.score_mean,
                    fmt(published(env, det, &m.method, "norm_score")),
                    m.detected_runs,
                    m.outcomes.len()
                );
            }
            // Which dimension drifted: where the first alarms after the drift put the score.
            for m in &b.methods {
                let Some(a) = m.attribution.as_ref().filter(|a| a.runs > 0) else {
                    continue;
                };
                let tops: Vec<String> = a
                    .top_outputs
                    .iter()
                    .map(|(n, c)| format!("{n} {c}"))
                    .collect();
                let mut drifted = match (&a.drifted_output, a.top_is_drifted) {
                    (Some(d), Some(hits)) => format!("; drifted {d}: {hits} of {}", a.runs),
                    _ => String::new(),
                };
                if let (Some(d), Some(hits)) = (&a.drifted_output, a.rise_is_drifted) {
                    drifted.push_str(&format!(", by rise {hits} of {} name {d}", a.runs));
                }
                println!(
                    "  {:<14} top output of {} detected runs: {}{drifted}",
                    m.method,
                    a.runs,
                    tops.join(", ")
                );
            }
        }
        println!();
        let ranks: Vec<String> = v
            .average_ranks
            .iter()
            .map(|(m, x)| format!("{m} {x:.2}"))
            .collect();
        println!(
            "average rank on S: {} (Friedman chi2 {:.1})",
            ranks.join(", "),
            v.friedman_chi_square
        );
        for (m, mean, sd) in &v.auc {
            println!("AUC undrifted vs drifted, {m}: {mean:.3} +- {sd:.3}");
        }
    }
}
