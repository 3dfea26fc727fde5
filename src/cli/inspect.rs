use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use envdrift::calibrate::describe_count;
use envdrift::model::{FORMAT_VERSION, ModelSnapshot};
use serde::Serialize;

/// Summarise a model snapshot: what it monitors, its dimensions, hyperparameters, reference
/// statistics and how it was made.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file.
    pub model: PathBuf,
    /// Print a JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Summary<'a> {
    file: String,
    bytes: u64,
    format_version: u32,
    model_id: String,
    monitor: String,
    obs_dim: usize,
    action_dim: usize,
    gp_input_dim: Option<usize>,
    /// Input columns left out of the GP (constant in training).
    gp_dropped_inputs: Vec<usize>,
    gp_outputs: Vec<OutputSummary<'a>>,
    label_transform: Option<&'static str>,
    score: &'static str,
    skip_after_reset: u32,
    /// 0, or the fraction of the score's scale above which it counts logarithmically.
    score_compress: f64,
    reference: ReferenceSummary,
    meta: &'a envdrift::model::TrainingMeta,
    /// The detectors' false-alarm calibration (null: none; they run at their defaults).
    calibration: Option<CalibrationSummary<'a>>,
}

#[derive(Serialize)]
struct CalibrationSummary<'a> {
    /// Undrifted steps between false alarms.
    false_alarm_every: f64,
    method: &'a str,
    seed: u64,
    /// The detection rules alarms were counted under.
    rules: serde_json::Value,
    reference_sources: &'a [(String, String)],
    reference_episodes: u64,
    reference_steps: u64,
    reference_scored: u64,
    detectors: &'a [envdrift::model::CalibratedDetector],
    warnings: &'a [String],
    created_unix: u64,
}

#[derive(Serialize)]
struct OutputSummary<'a> {
    inducing: usize,
    outputscale: f64,
    lengthscales: &'a [f64],
    mean: f64,
    noise: f64,
    jitter: f64,
}

#[derive(Serialize)]
struct ReferenceSummary {
    mu: f64,
    sigma: f64,
    sigma_floor: f64,
    n: u64,
    sample: usize,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let bytes =
        std::fs::read(&args.model).with_context(|| format!("reading {}", args.model.display()))?;
    let snap =
        ModelSnapshot::from_bytes(&bytes).with_context(|| format!("{}", args.model.display()))?;
    let gp_outputs = snap
        .gp
        .iter()
        .flat_map(|gp| &gp.outputs)
        .map(|o| OutputSummary {
            inducing: o.num_inducing(),
            outputscale: o.kernel.outputscale,
            lengthscales: &o.kernel.lengthscales,
            mean: o.mean,
            noise: o.noise,
            jitter: o.jitter,
        })
        .collect();
    let s = Summary {
        file: args.model.display().to_string(),
        bytes: bytes.len() as u64,
        // The file's own version (a v1 file is shown converted, see docs/model-format.md).
        format_version: bytes
            .get(8..12)
            .and_then(|b| b.try_into().ok())
            .map_or(FORMAT_VERSION, u32::from_le_bytes),
        model_id: snap.id()?,
        monitor: snap.kind.name(),
        obs_dim: snap.obs_dim,
        action_dim: snap.action_dim,
        gp_input_dim: snap.gp.as_ref().map(|g| g.input_dim()),
        gp_dropped_inputs: snap
            .gp
            .as_ref()
            .map(|g| g.standardizer.dropped())
            .unwrap_or_default(),
        gp_outputs,
        label_transform: snap.label_transform.map(|t| t.name()),
        score: snap.score.kind.name(),
        skip_after_reset: snap.score.skip_after_reset,
        score_compress: snap.score.compress,
        reference: ReferenceSummary {
            mu: snap.reference.mu,
            sigma: snap.reference.sigma,
            sigma_floor: snap.reference.sigma_floor,
            n: snap.reference.n,
            sample: snap.reference.sample.len(),
        },
        meta: &snap.meta,
        calibration: snap.calibration.as_ref().map(|c| CalibrationSummary {
            false_alarm_every: c.budget,
            method: &c.method,
            seed: c.seed,
            rules: serde_json::from_str(&c.rules).unwrap_or(serde_json::Value::Null),
            reference_sources: &c.reference.sources,
            reference_episodes: c.reference.episodes,
            reference_steps: c.reference.steps,
            reference_scored: c.reference.scored,
            detectors: &c.detectors,
            warnings: &c.warnings,
            created_unix: c.created_unix,
        }),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&s)?);
    } else {
        print_text(&s);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_text(s: &Summary<'_>) {
    println!(
        "model      {} ({} bytes, format v{}, id {})",
        s.file, s.bytes, s.format_version, s.model_id
    );
    println!(
        "monitor    {} (obs_dim {}, action_dim {})",
        s.monitor, s.obs_dim, s.action_dim
    );
    if let Some(t) = s.label_transform {
        println!("labels     cleaned with {t}");
    }
    if let Some(d) = s.gp_input_dim {
        println!(
            "gp         {} -> {} (one SE-ARD sparse GP per output)",
            d,
            s.gp_outputs.len()
        );
        if !s.gp_dropped_inputs.is_empty() {
            let cols: Vec<String> = s.gp_dropped_inputs.iter().map(|c| c.to_string()).collect();
            println!(
                "            input columns {} left out (constant in training)",
                cols.join(", ")
            );
        }
        println!(
            "score      {} (first {} steps of each episode not scored){}",
            s.score,
            s.skip_after_reset,
            if s.score_compress > 0.0 {
                format!(", compressed above {:e} of scale", s.score_compress)
            } else {
                String::new()
            }
        );
    }
    for (i, o) in s.gp_outputs.iter().enumerate() {
        let ls: Vec<String> = o.lengthscales.iter().map(|l| format!("{l:.4}")).collect();
        println!(
            "  output {i}: inducing {}, outputscale {:.6}, mean {:.6}, noise {:.6e}, jitter {:.1e}",
            o.inducing, o.outputscale, o.mean, o.noise, o.jitter
        );
        println!("            lengthscales [{}]", ls.join(", "));
    }
    let r = &s.reference;
    println!(
        "reference  mu {:.6e}, sigma {:.6e}, floor {:.6e} (n {}, {} stored for Prob CUSUM)",
        r.mu, r.sigma, r.sigma_floor, r.n, r.sample
    );
    let m = s.meta;
    if !m.data_sha256.is_empty() {
        println!(
            "trained    on {} rows ({} fitted), seed {}, data sha256 {}",
            m.rows, m.train_rows, m.seed, m.data_sha256
        );
    }
    if !m.created_by.is_empty() {
        println!(
            "written    by {} at unix time {}",
            m.created_by, m.created_unix
        );
    }
    for (i, (mse, nlpd)) in m
        .heldout_mse
        .iter()
        .zip(
            m.heldout_nlpd
                .iter()
                .map(Some)
                .chain(std::iter::repeat(None)),
        )
        .enumerate()
    {
        match nlpd {
            Some(n) => println!("  held-out output {i}: mse {mse:.6e}, nlpd {n:.4}"),
            None => println!("  held-out output {i}: mse {mse:.6e}"),
        }
    }
    for (k, v) in &m.notes {
        println!("  {k}: {v}");
    }
    match &s.calibration {
        None => println!(
            "calibration none: detectors run at their defaults (`envdrift calibrate` sets them to a false-alarm budget)"
        ),
        Some(c) => {
            println!(
                "calibration one false alarm per {} undrifted steps ({}, seed {}); reference {} steps in {} episodes ({} scored)",
                c.false_alarm_every,
                c.method,
                c.seed,
                c.reference_steps,
                c.reference_episodes,
                c.reference_scored
            );
            for (name, sha) in c.reference_sources {
                println!("            from {name} (sha256 {sha})");
            }
            for d in c.detectors {
                println!(
                    "  {:<13}{} = {:<12e} search: {}; check: {}",
                    d.detector,
                    d.param,
                    d.value,
                    describe_count(&d.search),
                    describe_count(&d.check)
                );
            }
            for w in c.warnings {
                println!("  warning: {w}");
            }
        }
    }
}
