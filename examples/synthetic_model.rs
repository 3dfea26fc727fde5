//! Writes a synthetic GP model snapshot (random inducing points and weights of the given
//! dimensions) for benchmarks that need a model of a realistic size but no training:
//!
//! ```text
//! cargo run --release --example synthetic_model -- gp-action 3 1 100 0 /tmp/pendulum-100.envdrift
//! ```

use anyhow::{Context, bail};
use envdrift::model::{MonitorKind, synthetic_snapshot};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [kind, obs_dim, action_dim, inducing, seed, out] = args.as_slice() else {
        bail!("usage: synthetic_model gp-action|gp-state OBS_DIM ACTION_DIM INDUCING SEED OUT");
    };
    let kind = match kind.as_str() {
        "gp-action" => MonitorKind::GpAction,
        "gp-state" => MonitorKind::GpState,
        k => bail!("kind {k}: expected gp-action or gp-state"),
    };
    let snapshot = synthetic_snapshot(
        kind,
        obs_dim.parse().context("OBS_DIM")?,
        action_dim.parse().context("ACTION_DIM")?,
        inducing.parse().context("INDUCING")?,
        seed.parse().context("SEED")?,
    )?;
    snapshot
        .save(std::path::Path::new(out))
        .with_context(|| format!("writing {out}"))?;
    println!("{out}: {} ({} inducing points)", kind.name(), inducing);
    Ok(())
}
