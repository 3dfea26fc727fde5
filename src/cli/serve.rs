use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use envdrift::daemon::control::preflight::preflight;
use envdrift::daemon::engine::monitor_def;
use envdrift::daemon::{self, Config, Signal};
use tokio::signal::unix::{SignalKind, signal};

/// Runs until SIGTERM or SIGINT (graceful: readiness fails, queues drain, the alarm log is
/// synced, exit 0). SIGHUP re-reads the configuration and the model files.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file (see config/envdrift.toml).
    #[arg(long, env = "ENVDRIFT_CONFIG")]
    pub config: PathBuf,
    /// Check the configuration, load every model, and check what a start needs of this
    /// machine and of the monitors together (ports free, the alarm log and checkpoint paths
    /// writable, no two monitors of other model sizes on one agent, every monitor reachable
    /// through bus.agents), then exit: 0 when all is well, 1 listing every problem.
    #[arg(long)]
    pub check: bool,
    /// With --check: skip this machine's ports and paths (for a configuration checked on
    /// another machine, or beside the running daemon it will be reloaded into, which holds
    /// the ports).
    #[arg(long, requires = "check")]
    pub no_host_checks: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    init_logging();
    let config = Config::load(&args.config)?;
    if args.check {
        let loaded = monitor_def::load_all(&config.monitors)?;
        config.token()?;
        for m in &loaded {
            println!(
                "monitor {}: {} model {} from {}, detector {}",
                m.name,
                m.kind_name(),
                m.model.id,
                m.source,
                m.detector.name()
            );
        }
        // What a start would trip on beyond the file itself: ports, writable paths, monitors
        // against each other and against the subscriptions.
        let problems = preflight(&config, &loaded, !args.no_host_checks);
        if !problems.is_empty() {
            for p in &problems {
                eprintln!("error: {}: {p}", args.config.display());
            }
            eprintln!(
                "{}: {} problem(s); `serve` would fail or lose steps",
                args.config.display(),
                problems.len()
            );
            return Ok(ExitCode::FAILURE);
        }
        println!("{}: ok", args.config.display());
        return Ok(ExitCode::SUCCESS);
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("envdrift-io")
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(serve(config))?;
    Ok(ExitCode::SUCCESS)
}

async fn serve(config: Config) -> anyhow::Result<()> {
    // Install the handlers before anything can take a while, so an early SIGTERM is graceful.
    let mut term = signal(SignalKind::terminate()).context("SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("SIGINT handler")?;
    let mut hup = signal(SignalKind::hangup()).context("SIGHUP handler")?;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tokio::spawn(async move {
        loop {
            let signal = tokio::select! {
                _ = term.recv() => { tracing::info!("SIGTERM"); Signal::Stop }
                _ = int.recv() => { tracing::info!("SIGINT"); Signal::Stop }
                _ = hup.recv() => { tracing::info!("SIGHUP"); Signal::Reload }
            };
            if tx.send(signal).await.is_err() || signal == Signal::Stop {
                break;
            }
        }
    });
    daemon::run(config, rx).await?;
    Ok(())
}

pub(crate) fn init_logging() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("ENVDRIFT_LOG")
        .or_else(|_| EnvFilter::try_from_default_env())
        .unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(colour(std::io::stderr().is_terminal(), |k| {
            std::env::var_os(k)
        }))
        .try_init();
}

/// Colour codes only on a terminal: a file, a pipe or journald would store them as
/// `^[[32m` noise. `NO_COLOR` (any value, the common convention) turns them off on a terminal
/// too.
fn colour(terminal: bool, var: impl Fn(&str) -> Option<std::ffi::OsString>) -> bool {
    terminal && var("NO_COLOR").is_none_or(|v| v.is_empty())
}

#[cfg(test)]
mod tests {
    use super::colour;

    #[test]
    fn colour_only_on_a_terminal_and_never_with_no_color() {
        let none = |_: &str| None;
        assert!(!colour(false, none), "a file, pipe or journald");
        assert!(colour(true, none));
        assert!(!colour(true, |k: &str| (k == "NO_COLOR").then(|| "1".into())));
        // An empty NO_COLOR is unset, by the convention.
        assert!(colour(true, |_: &str| Some("".into())));
    }
}
