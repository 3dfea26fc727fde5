use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod calibrate;
mod calibration;
mod choices;
mod detect;
mod eval;
mod inspect;
mod replay;
mod rules;
mod sim;
mod train;
mod train_report;

#[cfg(feature = "daemon")]
mod demo;
#[cfg(feature = "daemon")]
mod loadgen;
#[cfg(feature = "daemon")]
mod router;
#[cfg(feature = "daemon")]
mod serve;

/// Watches deployed reinforcement-learning agents and raises an alarm when their environment
/// drifts.
#[derive(Debug, Parser)]
#[command(name = "envdrift", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a drift detector over numbers on stdin (one per line); print detection indices.
    Detect(detect::Args),
    /// Summarise a model snapshot.
    Inspect(inspect::Args),
    /// Run a monitor and detector over a transition file and report the alarms.
    Replay(replay::Args),
    /// Set a model's detectors to a false-alarm budget from undrifted recordings.
    Calibrate(calibrate::Args),
    /// Run the paper's experiment on a simulated environment and compare with its results.
    Eval(eval::Args),
    /// Fit a GPAction or GPState model from a transition file.
    Train(train::Args),
    /// Write transitions of a simulated environment, optionally drifting at a step.
    Sim(sim::Args),
    /// Run the daemon: watch agents over Zenoh, serve HTTP and metrics.
    #[cfg(feature = "daemon")]
    Serve(serve::Args),
    /// Watch envdrift catch a drift: train, serve and drive a simulated agent, all in one go.
    #[cfg(feature = "daemon")]
    Demo(demo::Args),
    /// Publish simulated agents to a running daemon over Zenoh.
    #[cfg(feature = "daemon")]
    Loadgen(loadgen::Args),
    /// Run a Zenoh router for a fleet of daemons and agents across machines.
    #[cfg(feature = "daemon")]
    Router(router::Args),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Detect(args) => detect::run(args),
        Command::Inspect(args) => inspect::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Train(args) => train::run(args),
        Command::Sim(args) => sim::run(args),
        #[cfg(feature = "daemon")]
        Command::Serve(args) => serve::run(args),
        #[cfg(feature = "daemon")]
        Command::Demo(args) => demo::run(args),
        #[cfg(feature = "daemon")]
        Command::Loadgen(args) => loadgen::run(args),
        #[cfg(feature = "daemon")]
        Command::Router(args) => router::run(args),
    }
}

/// Parses `NAME=VALUE` for repeated `--param` flags.
pub fn parse_key_value(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_string(), v.trim().to_string())),
        _ => Err(format!("expected NAME=VALUE, got `{s}`")),
    }
}
