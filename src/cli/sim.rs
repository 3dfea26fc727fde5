use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use envdrift::data::{Transition, TransitionWriter};
use envdrift::sim::{EnvKind, EnvParams, Rollout};

/// Steps after which `--episodes` gives up, in case episodes never end (no time limit).
const EPISODES_STEP_CAP: u64 = 100_000_000;

/// Simulate an environment under its fixed controller and write the transitions.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The environment: pendulum or mountain-car.
    #[arg(long)]
    pub env: String,
    /// Number of steps to simulate.
    #[arg(
        long,
        required_unless_present = "episodes",
        conflicts_with = "episodes"
    )]
    pub steps: Option<u64>,
    /// Simulate until this many episodes have ended (instead of --steps).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Seed of the run (initial states, wind).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Reset into the drifted environment at this step (a production run). Without --param,
    /// the drift is the paper's: pendulum g=10.5, mountain-car wind=0.35.
    #[arg(long)]
    pub drift_at: Option<u64>,
    /// An environment parameter, NAME=VALUE (repeatable): of the drifted part with
    /// --drift-at, else of the whole run.
    #[arg(long = "param", value_name = "NAME=VALUE", value_parser = super::parse_key_value)]
    pub params: Vec<(String, String)>,
    /// Where to write the transitions (JSON Lines); `-` for stdout. Without it only the
    /// summary is printed.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let kind: EnvKind = args.env.parse()?;
    let defaults = EnvParams::defaults(kind);
    let (train, drift) = match args.drift_at {
        Some(at) => {
            let drifted = if args.params.is_empty() {
                EnvParams::paper_drift(kind)
            } else {
                defaults.clone().with(&args.params)?
            };
            (defaults, Some((at, drifted)))
        }
        None => (defaults.with(&args.params)?, None),
    };
    let mut rollout = Rollout::new(&train, args.seed)?;
    if let Some((at, drifted)) = &drift {
        rollout = rollout.with_drift(*at, drifted)?;
    }

    let to_stdout = args.out.as_deref().is_some_and(|p| p.as_os_str() == "-");
    let mut writer = match &args.out {
        None => None,
        Some(_) if to_stdout => Some(TransitionWriter::new(Box::new(std::io::BufWriter::new(
            std::io::stdout().lock(),
        )) as Box<dyn Write>)),
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            Some(TransitionWriter::new(
                Box::new(std::io::BufWriter::new(file)) as Box<dyn Write>,
            ))
        }
    };

    let mut row = Transition {
        obs: Vec::new(),
        action: Vec::new(),
        reward: 0.0,
        next_obs: Vec::new(),
        terminated: false,
        truncated: false,
        agent: None,
        t: None,
        episode_start: false,
    };
    let mut before = Vec::new();
    let mut after = Vec::new();
    let mut ended = 0u64;
    let mut steps = 0u64;
    loop {
        match (args.steps, args.episodes) {
            (Some(n), _) if steps >= n => break,
            (None, Some(e)) if ended >= e => break,
            (None, Some(e)) if steps >= EPISODES_STEP_CAP => {
                bail!(
                    "{ended} of {e} episodes ended within {EPISODES_STEP_CAP} steps; is there no time limit?"
                )
            }
            (None, None) => bail!("give --steps or --episodes"),
            _ => {}
        }
        let step = rollout.step()?;
        steps += 1;
        if let Some(w) = writer.as_mut() {
            step.fill(&mut row);
            w.write(&row)
                .with_context(|| format!("writing step {}", step.t))?;
        }
        if let Some(ret) = step.episode_return {
            ended += 1;
            let cut = drift.as_ref().is_some_and(|(at, _)| step.t + 1 == *at);
            if !cut {
                if step.drifted {
                    &mut after
                } else {
                    &mut before
                }
                .push(ret);
            }
        }
    }
    if let Some(w) = writer {
        w.finish().context("writing transitions")?;
    }

    let mut report = String::new();
    report.push_str(&format!(
        "{kind}, seed {}: {steps} steps, {ended} episodes ended",
        args.seed
    ));
    if let Some(path) = args.out.as_ref().filter(|_| !to_stdout) {
        report.push_str(&format!(", written to {}", path.display()));
    }
    report.push('\n');
    match &drift {
        Some((at, drifted)) => {
            report.push_str(&returns_line("before the drift", &before));
            report.push_str(&returns_line(
                &format!(
                    "after the drift at step {at} ({})",
                    drifted.describe_changes()
                ),
                &after,
            ));
        }
        None => report.push_str(&returns_line("episode returns", &before)),
    }
    if to_stdout {
        eprint!("{report}");
    } else {
        print!("{report}");
    }
    Ok(ExitCode::SUCCESS)
}

fn returns_line(label: &str, returns: &[f64]) -> String {
    let n = returns.len();
    if n == 0 {
        return format!("{label}: no complete episodes\n");
    }
    let mean = returns.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    let min = returns.iter().copied().fold(f64::INFINITY, f64::min);
    let max = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    format!(
        "{label}: {n} episodes, mean return {mean:.2} (sd {sd:.2}, min {min:.2}, max {max:.2})\n"
    )
}
