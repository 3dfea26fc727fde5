use std::io::{BufRead, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{Context, bail};
use envdrift::detect::{DetectorContext, DetectorSpec, DriftDirection};

use super::choices::Direction;

/// Run a drift detector over one number per line on stdin.
///
/// Prints the 0-based index of each value at which the detector fired, one per line, and
/// nothing else. Blank lines are skipped and not counted.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// page-hinkley, adwin, kswin or prob-cusum.
    #[arg(long)]
    pub detector: String,
    /// A detector parameter by river's name, for example `--param delta=0.05`.
    #[arg(long = "param", value_parser = super::parse_key_value)]
    pub params: Vec<(String, String)>,
    /// Start from river's defaults (the paper's detectors) instead of envdrift's, so that
    /// the output matches river's for the same parameters.
    #[arg(long)]
    pub river: bool,
    /// Reference values (one number per line) on the detector's scale, to seed Prob CUSUM.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// The drift direction that Page-Hinkley's `mode` and Prob CUSUM's `alternative`
    /// follow when not given: `up` or `down`. Without it, river's defaults (`both`,
    /// `greater`).
    #[arg(long, value_enum)]
    pub direction: Option<Direction>,
    /// Seed for KSWIN's draws and Prob CUSUM's reference draws, unless a `seed` parameter
    /// is given.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let spec = if args.river {
        DetectorSpec::river_for(&args.detector)?.with_params(&args.params)?
    } else {
        DetectorSpec::parse(&args.detector, &args.params)?
    };
    let reference = match &args.reference {
        Some(path) => Some(read_reference(path)?),
        None => None,
    };
    let ctx = DetectorContext {
        direction: args.direction.map(DriftDirection::from),
        reference,
        seed: args.seed,
    };
    let mut detector = spec.build(&ctx)?;
    let stdin = std::io::stdin().lock();
    let mut out = BufWriter::new(std::io::stdout().lock());
    let mut index: u64 = 0;
    for_each_number(stdin, "stdin", |x| {
        if detector.update(x)? {
            writeln!(out, "{index}")?;
        }
        index += 1;
        Ok(())
    })?;
    out.flush()?;
    Ok(ExitCode::SUCCESS)
}

fn read_reference(path: &Path) -> anyhow::Result<Arc<[f64]>> {
    let file = std::fs::File::open(path)
        .with_context(|| format!("cannot open reference file {}", path.display()))?;
    let mut values = Vec::new();
    for_each_number(
        std::io::BufReader::new(file),
        &path.display().to_string(),
        |x| {
            values.push(x);
            Ok(())
        },
    )?;
    Ok(values.into())
}

/// Calls `f` with each number, one per non-blank line; a line that is not a finite number
/// is an error naming the source and line number.
fn for_each_number(
    input: impl BufRead,
    source: &str,
    mut f: impl FnMut(f64) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    for (i, line) in input.lines().enumerate() {
        let lineno = i + 1;
        let line = line.with_context(|| format!("{source}: cannot read line {lineno}"))?;
        let text = line.trim();
        if text.is_empty() {
            continue;
        }
        let x: f64 = match text.parse() {
            Ok(x) => x,
            Err(_) => bail!("{source} line {lineno}: `{text}` is not a number"),
        };
        if !x.is_finite() {
            bail!("{source} line {lineno}: `{text}` is not a finite number");
        }
        f(x).with_context(|| format!("{source} line {lineno}"))?;
    }
    Ok(())
}
