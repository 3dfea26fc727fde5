use std::process::ExitCode;

use anyhow::Context;
use envdrift::daemon::ingest::bus;
use tokio::signal::unix::{SignalKind, signal};

/// A Zenoh router for a fleet of daemons and agents on other machines: router mode on the
/// given TCP endpoints, multicast scouting off. Runs until SIGTERM or SIGINT.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An endpoint to listen on, `tcp/HOST:PORT` (repeatable).
    #[arg(long, required = true)]
    pub listen: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    super::serve::init_logging();
    let config = bus::router_config(&args.listen)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("envdrift-router")
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async move {
        let mut term = signal(SignalKind::terminate()).context("SIGTERM handler")?;
        let mut int = signal(SignalKind::interrupt()).context("SIGINT handler")?;
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("cannot start the Zenoh router: {e}"))?;
        tracing::info!(listen = ?args.listen, zid = %session.zid(), "router running");
        systemd_ready();
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM"),
            _ = int.recv() => tracing::info!("SIGINT"),
        }
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
        tracing::info!("router stopped");
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

fn systemd_ready() {
    envdrift::daemon::systemd::ready();
}
