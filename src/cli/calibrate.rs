use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use envdrift::calibrate::Budget;
use envdrift::data::read_transitions;
use envdrift::model::ModelSnapshot;
use envdrift::monitor::LoadedModel;
use envdrift::train::dataset::sha256_hex;
use serde::Serialize;

use super::rules::RulesArgs;

/// Set a model's detectors to a false-alarm budget, from undrifted recordings: each
/// detector's threshold is chosen so that, on resampled reference episodes run through the
/// real pipeline, it raises one alarm per `--false-alarm-every` steps. The calibration is
/// stored in the model, which `replay`, `eval` and `serve` then use.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model snapshot to calibrate.
    #[arg(long)]
    pub model: PathBuf,
    /// Undrifted transitions of the environment the model watches (JSON Lines, episode ends
    /// marked); repeat for several files. More than the training run had is better: the
    /// budget can only be verified up to about the reference's length.
    #[arg(long = "reference", required = true)]
    pub references: Vec<PathBuf>,
    /// Undrifted steps between false alarms (ARL0), e.g. 100000 or 1e5.
    #[arg(long, default_value_t = Budget::default(), allow_negative_numbers = true)]
    pub false_alarm_every: Budget,
    /// Where to write the calibrated model (may be the same file as --model).
    #[arg(long)]
    pub out: PathBuf,
    /// A detector to calibrate (page-hinkley, adwin, kswin, prob-cusum); repeat for several.
    /// Default: all four.
    #[arg(long = "detector")]
    pub detectors: Vec<String>,
    /// A detector parameter other than the calibrated one, as DETECTOR.NAME=VALUE (e.g.
    /// kswin.window_size=200): the calibration is for the detector as it will run.
    #[arg(long = "param", value_parser = super::parse_key_value)]
    pub params: Vec<(String, String)>,
    #[command(flatten)]
    pub rules: RulesArgs,
    /// Seed of the bootstrap's draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Detectors calibrated at once; default: the available cores.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print a JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// No progress line.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Serialize)]
struct Summary<'a> {
    model: String,
    model_id: &'a str,
    calibration: &'a envdrift::model::Calibration,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut snapshot = ModelSnapshot::load(&args.model)
        .with_context(|| format!("loading model {}", args.model.display()))?;
    let rules = args.rules.options(false, args.seed)?;
    let detectors = super::calibration::detectors(&args.detectors, &args.params)?;
    let mut runs = Vec::new();
    let mut sources = Vec::new();
    for path in &args.references {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let rows = read_transitions(&bytes[..]).with_context(|| path.display().to_string())?;
        if rows.is_empty() {
            anyhow::bail!("{}: the file holds no transitions", path.display());
        }
        sources.push((path.display().to_string(), sha256_hex(&bytes)));
        runs.push(rows);
    }
    // Without the old calibration, so the model loads whatever it held.
    snapshot.calibration = None;
    let model = LoadedModel::new(snapshot.clone())?;
    let slices: Vec<&[_]> = runs.iter().map(|r| r.as_slice()).collect();
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let out = super::calibration::run(
        &model,
        &slices,
        sources,
        args.false_alarm_every,
        detectors,
        rules,
        args.seed,
        threads,
        args.quiet || args.json,
    )
    .with_context(|| format!("calibrating {}", args.model.display()))?;
    snapshot.calibration = Some(out.calibration.clone());
    snapshot
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if args.json {
        for w in &out.warnings {
            eprintln!("warning: {w}");
        }
        let s = Summary {
            model: args.out.display().to_string(),
            model_id: &model.id,
            calibration: &out.calibration,
        };
        let mut v = serde_json::to_value(&s)?;
        // The reference's values are for the daemon's recalibration, not for reading.
        if let Some(m) = v
            .pointer_mut("/calibration/reference")
            .and_then(|r| r.as_object_mut())
        {
            m.remove("values");
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        super::calibration::print(&out);
        println!("wrote {} (model {})", args.out.display(), model.id);
    }
    Ok(ExitCode::SUCCESS)
}
