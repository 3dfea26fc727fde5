use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail};
use envdrift::publisher::loadgen::{self, LoadgenConfig, LoadgenReport};
use envdrift::publisher::{PublishMode, zenoh_client_config};
use envdrift::sim::{EnvKind, EnvParams};

/// Publish simulated agents to a running daemon and report what was sent (a load test).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of simulated agents, named `<env>-0`, `<env>-1`, ... (see --name).
    #[arg(long, default_value_t = 1)]
    pub agents: usize,
    /// Aggregate steps per second over all agents; 0 = as fast as possible.
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Seconds to publish for.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Every agent switches to the drifted environment at this step.
    #[arg(long)]
    pub drift_at: Option<u64>,
    /// A parameter of the drifted environment, NAME=VALUE (repeatable); without it the drift
    /// is the paper's (pendulum g=10.5, mountain-car wind=0.35).
    #[arg(long = "drift-param", value_name = "NAME=VALUE", value_parser = super::parse_key_value)]
    pub drift_params: Vec<(String, String)>,
    /// The daemon's Zenoh endpoint (repeatable); only tcp/127.0.0.1:PORT.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: Vec<String>,
    /// The environment: pendulum or mountain-car.
    #[arg(long, default_value = "pendulum")]
    pub env: String,
    /// How steps go on the wire: binary (batches), step (one JSON message per step),
    /// step-array (JSON messages of `--batch` steps each) or state-action (separate state and
    /// action messages, as a gymnasium loop publishes).
    #[arg(long, default_value = "binary")]
    pub mode: String,
    /// Steps per binary batch or JSON array.
    #[arg(long, default_value_t = 100)]
    pub batch: usize,
    /// The daemon's key prefix (`[bus] prefix`).
    #[arg(long, default_value = "envdrift")]
    pub prefix: String,
    /// Agent names start with this (default: the environment's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Agent i runs with seed SEED + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Do not subscribe to alarms (no alarm counts or latency).
    #[arg(long)]
    pub no_alarms: bool,
    /// Seconds to wait for late alarms after the last step.
    #[arg(long, default_value_t = 2.0)]
    pub linger: f64,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

fn seconds(name: &str, s: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s).with_context(|| format!("--{name} {s}: not a duration"))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let kind: EnvKind = args.env.parse()?;
    let mode = match args.mode.as_str() {
        "binary" => PublishMode::Binary { batch: args.batch },
        "step" => PublishMode::StepJson,
        "step-array" => PublishMode::StepJsonArray { batch: args.batch },
        "state-action" => PublishMode::StateAction,
        m => bail!("--mode {m}: expected binary, step, step-array or state-action"),
    };
    if !args.rate.is_finite() || args.rate < 0.0 {
        bail!("--rate {}: expected a number >= 0", args.rate);
    }
    let drifted = if args.drift_params.is_empty() {
        EnvParams::paper_drift(kind)
    } else {
        EnvParams::defaults(kind).with(&args.drift_params)?
    };
    let cfg = LoadgenConfig {
        agents: args.agents,
        rate: args.rate,
        duration: seconds("duration", args.duration)?,
        train: EnvParams::defaults(kind),
        drift_at: args.drift_at,
        drifted,
        mode,
        prefix: args.prefix,
        name_prefix: args.name.unwrap_or_else(|| kind.name().to_string()),
        seed: args.seed,
        watch_alarms: !args.no_alarms,
        linger: seconds("linger", args.linger)?,
        match_timeout: Duration::from_secs(30),
    };
    let zcfg = zenoh_client_config(&args.connect)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("envdrift-loadgen")
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let report = runtime.block_on(async {
        let session = zenoh::open(zcfg.clone())
            .await
            .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))?;
        // Alarms come in on a session of their own (see `loadgen::run`).
        let watch = zenoh::open(zcfg)
            .await
            .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))?;
        let report = loadgen::run(&session, &watch, &cfg).await;
        let _ = watch.close().await;
        let _ = session.close().await;
        anyhow::Ok(report?)
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2} ms"))
}

fn print_report(r: &LoadgenReport) {
    println!(
        "{} agents, {}, {:.1} s: {} steps in {} messages ({} bytes)",
        r.agents, r.mode, r.seconds, r.steps, r.messages, r.bytes
    );
    println!(
        "sent {:.0} steps/s, {:.0} messages/s (target {})",
        r.steps_per_second,
        r.messages_per_second,
        if r.target_rate > 0.0 {
            format!("{:.0} steps/s", r.target_rate)
        } else {
            "unpaced".into()
        }
    );
    println!(
        "alarms: {} ({} before the drift), {} of {} drifted agents detected",
        r.alarms, r.false_alarms, r.agents_detected, r.drifted_agents
    );
    let l = &r.latency;
    println!(
        "publish-to-alarm latency over {} alarms: p50 {}, p90 {}, p99 {}, max {}",
        l.count,
        ms(l.p50_ms),
        ms(l.p90_ms),
        ms(l.p99_ms),
        ms(l.max_ms)
    );
    let (a, b) = (&r.to_raise, &r.after_raise);
    println!(
        "  put to raised p50 {}, p99 {}; raised to received p50 {}, p99 {} (the daemon's stamp, whole ms)",
        ms(a.p50_ms),
        ms(a.p99_ms),
        ms(b.p50_ms),
        ms(b.p99_ms)
    );
}
