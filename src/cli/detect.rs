use std::process::ExitCode;

/// Run a drift detector over one number per line on stdin.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// page-hinkley, adwin, kswin or prob-cusum.
    #[arg(long)]
    pub detector: String,
    /// A detector parameter by river's name, for example `--param delta=0.05`.
    #[arg(long = "param", value_parser = super::parse_key_value)]
    pub params: Vec<(String, String)>,
}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("not built yet")
}
