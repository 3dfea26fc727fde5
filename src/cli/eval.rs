use std::process::ExitCode;

use envdrift::detect::DetectorSpec;
use envdrift::eval::{ProtocolConfig, ProtocolProgress, ProtocolReport, run_protocol};
use envdrift::sim::{EnvKind, EnvParams};
use envdrift::train::FitOptions;

/// The paper's published results (Table III), for side-by-side comparison.
const PUBLISHED: &str = include_str!("../../tests/data/published/published-summary.csv");

/// Run the paper's experiment on a simulated environment: train GPAction and GPState, then
/// score drifting production runs with every detector and method, and compare with the
/// published results.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// pendulum (gravity 10 -> 10.5) or mountain-car (leftward wind).
    #[arg(long, default_value = "pendulum")]
    pub env: String,
    /// GP models trained per method, each on its own training run (the paper: 3).
    #[arg(long, default_value_t = 3)]
    pub models: usize,
    /// Production runs per model (the paper: 10).
    #[arg(long, default_value_t = 10)]
    pub runs: usize,
    #[arg(long, default_value_t = 20000)]
    pub train_steps: u64,
    #[arg(long, default_value_t = 4000)]
    pub reference_steps: u64,
    /// Steps of each production run (the paper: 6000).
    #[arg(long, default_value_t = 6000)]
    pub steps: u64,
    /// The step at which production runs drift (the paper: 3000).
    #[arg(long, default_value_t = 3000)]
    pub drift_at: u64,
    #[arg(long, default_value_t = 100)]
    pub inducing: usize,
    /// Detectors to run, comma-separated, river's defaults.
    #[arg(
        long,
        default_value = "prob-cusum,page-hinkley,adwin,kswin",
        value_delimiter = ','
    )]
    pub detectors: Vec<String>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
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
    let kind: EnvKind = args.env.parse().map_err(anyhow::Error::msg)?;
    let detectors = args
        .detectors
        .iter()
        .map(|d| DetectorSpec::default_for(d.trim()))
        .collect::<Result<Vec<_>, _>>()?;
    if args.models == 0 || args.runs == 0 {
        anyhow::bail!("--models and --runs must be at least 1");
    }
    let cfg = ProtocolConfig {
        train_env: EnvParams::defaults(kind),
        drifted_env: EnvParams::paper_drift(kind),
        models: args.models,
        runs_per_model: args.runs,
        train_steps: args.train_steps,
        reference_steps: args.reference_steps,
        production_steps: args.steps,
        drift_at: args.drift_at,
        fit: FitOptions {
            inducing: args.inducing,
            ..FitOptions::default()
        },
        detectors,
        seed: args.seed,
    };
    let report = run_protocol(&cfg, &Stderr)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_tables(&report, paper_env(kind));
    }
    Ok(ExitCode::SUCCESS)
}

fn paper_env(kind: EnvKind) -> &'static str {
    match kind {
        EnvKind::Pendulum => "Pendulum",
        EnvKind::MountainCar => "MountainCar",
    }
}

fn paper_detector(name: &str) -> &'static str {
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

fn print_tables(r: &ProtocolReport, env: &str) {
    let fmt = |v: Option<f64>| v.map_or_else(|| "-".to_string(), |v| format!("{v:.2}"));
    println!(
        "{} runs per detector and method; F false alarms, D delay, S normalised score (lower is better); paper's values in brackets",
        r.runs
    );
    for b in &r.blocks {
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
    }
    println!();
    let ranks: Vec<String> = r
        .average_ranks
        .iter()
        .map(|(m, v)| format!("{m} {v:.2}"))
        .collect();
    println!(
        "average rank on S: {} (Friedman chi2 {:.1})",
        ranks.join(", "),
        r.friedman_chi_square
    );
    for (m, mean, sd) in &r.auc {
        println!("AUC undrifted vs drifted, {m}: {mean:.3} +- {sd:.3}");
    }
}
