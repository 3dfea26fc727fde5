//! `envdrift demo`: the first minute with envdrift. Simulate an agent's training environment,
//! fit a GPAction model on it, start the daemon embedded, drive a simulated agent over Zenoh
//! whose environment drifts, and show the daemon catching it: the alarms (raw detections) and
//! the incident they make, one per drift.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use envdrift::daemon::{Config, Daemon};
use envdrift::data::Transition;
use envdrift::detect::DetectorSpec;
use envdrift::eval::run_outcome;
use envdrift::model::MonitorKind;
use envdrift::publisher::{AgentPublisher, PublishMode, zenoh_client_config};
use envdrift::sim::{EnvKind, EnvParams, Rollout};
use envdrift::train::{FitOptions, TrainConfig, train};
use envdrift::wire::{self, Topic};
use indicatif::{ProgressBar, ProgressStyle};

/// Simulate, train, serve and catch a drift, all in one go, with nothing to configure.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The simulated environment: pendulum (gravity 10 -> 10.5) or mountain-car (leftward wind).
    #[arg(long, default_value = "pendulum")]
    pub env: String,
    /// The daemon's detector: page-hinkley, adwin, kswin or prob-cusum.
    #[arg(long, default_value = "prob-cusum")]
    pub detector: String,
    /// A detector parameter by river's name, for example `--param delta=0.05`.
    #[arg(long = "param", value_parser = super::parse_key_value)]
    pub params: Vec<(String, String)>,
    /// Steps the monitored agent takes.
    #[arg(long, default_value_t = 6000)]
    pub steps: u64,
    /// The step at which its environment drifts.
    #[arg(long, default_value_t = 3000)]
    pub drift_at: u64,
    /// A drift other than the paper's, as NAME=VALUE environment parameters (`g=11`).
    #[arg(long = "drift", value_parser = super::parse_key_value)]
    pub drift: Vec<(String, String)>,
    /// Training transitions to simulate (the paper used 20000; fewer keep the demo quick).
    #[arg(long, default_value_t = 3000)]
    pub train_steps: u64,
    /// Reference-run transitions for the score's statistics (the paper used 4000).
    #[arg(long, default_value_t = 4000)]
    pub reference_steps: u64,
    /// Inducing points per output (the paper used 100; fewer keep the demo quick).
    #[arg(long, default_value_t = 50)]
    pub inducing: usize,
    /// Seed for everything random (simulation, k-means, detectors).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Steps per second the agent publishes (0: as fast as possible).
    #[arg(long, default_value_t = 2000.0)]
    pub rate: f64,
    /// Keep the model, data, config and alarm log in this directory (default: a temporary one).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// Keep serving after the run, until Ctrl-C, so the endpoints can be explored.
    #[arg(long)]
    pub serve_after: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let kind: EnvKind = args.env.parse().map_err(anyhow::Error::msg)?;
    let spec = DetectorSpec::parse(&args.detector, &args.params)?;
    if args.drift_at >= args.steps {
        bail!(
            "--drift-at {} must be below --steps {}",
            args.drift_at,
            args.steps
        );
    }
    if !(args.rate.is_finite() && args.rate >= 0.0) {
        bail!("--rate must be a non-negative number of steps per second");
    }
    let train_env = EnvParams::defaults(kind);
    let drifted = if args.drift.is_empty() {
        EnvParams::paper_drift(kind)
    } else {
        let mut p = EnvParams::defaults(kind);
        for (k, v) in &args.drift {
            p.set(k, v)?;
        }
        p
    };
    let temp;
    let dir: &Path = match &args.dir {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            d
        }
        None => {
            temp = tempfile::tempdir().context("creating a temporary directory")?;
            temp.path()
        }
    };
    let started = Instant::now();

    // 1. The offline stage: record the training environment, fit GPAction.
    say(&format!(
        "1/4 simulating {} under its fixed controller: {} training steps, {} reference steps",
        kind.name(),
        args.train_steps,
        args.reference_steps
    ));
    let training = Rollout::new(&train_env, args.seed)?
        .take(args.train_steps as usize)
        .collect::<Result<Vec<_>, _>>()?;
    let reference = Rollout::new(&train_env, args.seed + 1)?
        .take(args.reference_steps as usize)
        .collect::<Result<Vec<_>, _>>()?;
    say(&format!(
        "2/4 training GPAction ({} inducing points)",
        args.inducing
    ));
    let t0 = Instant::now();
    let cfg = TrainConfig {
        kind: MonitorKind::GpAction,
        fit: FitOptions {
            inducing: args.inducing,
            seed: args.seed,
            ..FitOptions::default()
        },
        label_transform: None,
        scoring: envdrift::train::Scoring::DEFAULT,
    };
    let outcome = train(&training, "simulated", Some(&reference), &cfg, &())?;
    let model_path = dir.join("gp-action.envdrift");
    outcome.snapshot.save(&model_path)?;
    say(&format!(
        "    fitted in {:.1} s: held-out action MSE {:.3e}; reference score mu {:.3e}, sigma {:.3e}",
        t0.elapsed().as_secs_f64(),
        outcome
            .report
            .heldout_mse
            .first()
            .copied()
            .unwrap_or(f64::NAN),
        outcome.snapshot.reference.mu,
        outcome.snapshot.reference.sigma
    ));

    // 2. The daemon, embedded, on loopback only.
    let zenoh_port = free_port()?;
    let config_text = daemon_config(dir, zenoh_port, &model_path, &spec, args.seed)?;
    let config_path = dir.join("envdrift.toml");
    std::fs::write(&config_path, &config_text)
        .with_context(|| format!("writing {}", config_path.display()))?;
    let config = Config::from_toml(&config_text, Some(&config_path), std::iter::empty())?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let result = runtime.block_on(async {
        let daemon = Daemon::start(config).await?;
        let http = daemon.http_addr();
        say(&format!(
            "3/4 daemon ready: Zenoh tcp/127.0.0.1:{zenoh_port}, HTTP http://{http} (/metrics, /agents, /alarms, /incidents)"
        ));
        let run = drive_agent(&args, &train_env, &drifted, zenoh_port, &daemon).await;
        let run = match run {
            Ok(r) => r,
            Err(e) => {
                let _ = daemon.shutdown().await;
                return Err(e);
            }
        };
        summarise(&args, &run, http, dir, started);
        if args.serve_after {
            say(&format!("serving on http://{http} until Ctrl-C"));
            let _ = tokio::signal::ctrl_c().await;
        }
        daemon.shutdown().await?;
        anyhow::Ok(run)
    })?;
    Ok(if result.alarm_steps.iter().any(|&s| s >= args.drift_at) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

const AGENT: &str = "demo-agent";

struct RunResult {
    sent: u64,
    alarm_steps: Vec<u64>,
    seen: Seen,
    elapsed: Duration,
}

/// What the demo's subscriber saw on the agent's alarm and incident keys.
#[derive(Debug, Default, Clone)]
struct Seen {
    /// Each alarm's step and the incident it was counted into.
    alarms: Vec<(u64, Option<u64>)>,
    /// Each incident as last published (firing, then resolved), by id.
    incidents: BTreeMap<u64, serde_json::Value>,
}

impl Seen {
    fn count(&self, id: u64) -> usize {
        self.alarms.iter().filter(|(_, i)| *i == Some(id)).count()
    }

    fn firing(&self) -> usize {
        self.incidents
            .values()
            .filter(|i| i["state"] == "firing")
            .count()
    }

    /// One incident in a line: its state, steps and the alarms counted into it.
    fn describe(&self, id: u64, i: &serde_json::Value) -> String {
        let first = i["first_step"].as_u64().unwrap_or(0);
        let alarms = self.count(id);
        match i["how"].as_str() {
            None => format!("#{id} firing since step {first}, {alarms} alarms"),
            Some(how) => format!(
                "#{id} resolved ({how}) after {} steps from step {first}, {alarms} alarms",
                i["duration_steps"].as_u64().unwrap_or(0)
            ),
        }
    }
}

/// Publishes the agent's run over Zenoh, exactly as a Python agent with the client would
/// (state, action, next state), and follows the daemon's view of it.
async fn drive_agent(
    args: &Args,
    train_env: &EnvParams,
    drifted: &EnvParams,
    zenoh_port: u16,
    daemon: &Daemon,
) -> anyhow::Result<RunResult> {
    let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
    let session = zenoh::open(zenoh_client_config(std::slice::from_ref(&endpoint))?)
        .await
        .map_err(|e| anyhow::anyhow!("opening the agent's Zenoh session: {e}"))?;
    let alarms: Arc<Mutex<Seen>> = Arc::default();
    let mut subscribers = Vec::new();
    for topic in [Topic::Alarm, Topic::Incident] {
        let seen = Arc::clone(&alarms);
        let sub = session
            .declare_subscriber(wire::key("envdrift", AGENT, topic))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let Ok(v) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
                    return;
                };
                let mut seen = seen.lock().unwrap_or_else(|p| p.into_inner());
                match (topic, v["step"].as_u64(), v["id"].as_u64()) {
                    (Topic::Alarm, Some(step), _) => {
                        seen.alarms.push((step, v["incident"].as_u64()));
                    }
                    (Topic::Incident, _, Some(id)) => {
                        seen.incidents.insert(id, v);
                    }
                    _ => {}
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", topic.as_str()))?;
        subscribers.push(sub);
    }
    let mut publisher =
        AgentPublisher::new(&session, "envdrift", AGENT, PublishMode::StateAction).await?;
    publisher.wait_matched(Duration::from_secs(10)).await?;

    say(&format!(
        "4/4 agent `{AGENT}` publishing {} steps at {}; its environment drifts at step {}",
        args.steps,
        if args.rate > 0.0 {
            format!("{} steps/s", args.rate)
        } else {
            "full speed".into()
        },
        args.drift_at
    ));
    let bar = progress_bar(args.steps);
    let mut rollout = Rollout::new(train_env, args.seed + 2)?.with_drift(args.drift_at, drifted)?;
    let mut tr = Transition {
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
    let start = Instant::now();
    let mut last_view = Instant::now();
    for i in 0..args.steps {
        rollout.step()?.fill(&mut tr);
        publisher.send(&tr).await?;
        if args.rate > 0.0 {
            let due = start + Duration::from_secs_f64((i + 1) as f64 / args.rate);
            tokio::time::sleep_until(due.into()).await;
        }
        if last_view.elapsed() > Duration::from_millis(100) {
            last_view = Instant::now();
            update_bar(&bar, daemon, &alarms, args.drift_at);
        }
    }
    publisher.flush().await?;
    // Wait until the daemon has scored everything it was sent.
    let deadline = Instant::now() + Duration::from_secs(30);
    while processed(daemon) < args.steps && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
        update_bar(&bar, daemon, &alarms, args.drift_at);
    }
    // Alarms are published after they are on disk; give the last one a moment to arrive.
    tokio::time::sleep(Duration::from_millis(300)).await;
    update_bar(&bar, daemon, &alarms, args.drift_at);
    bar.finish();
    for s in subscribers {
        let _ = s.undeclare().await;
    }
    let _ = session.close().await;
    let seen = alarms.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let mut alarm_steps: Vec<u64> = seen.alarms.iter().map(|(s, _)| *s).collect();
    alarm_steps.sort_unstable();
    Ok(RunResult {
        sent: args.steps,
        alarm_steps,
        seen,
        elapsed: start.elapsed(),
    })
}

fn processed(daemon: &Daemon) -> u64 {
    daemon
        .agents()
        .iter()
        .filter(|a| a.agent == AGENT)
        .flat_map(|a| a.monitors.iter().map(|m| m.steps))
        .max()
        .unwrap_or(0)
}

fn progress_bar(steps: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template("    [{bar:30}] {pos}/{len} steps  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
}

fn update_bar(bar: &ProgressBar, daemon: &Daemon, seen: &Mutex<Seen>, drift_at: u64) {
    let agents = daemon.agents();
    let Some(slot) = agents
        .iter()
        .find(|a| a.agent == AGENT)
        .and_then(|a| a.monitors.first())
    else {
        return;
    };
    let seen = seen.lock().unwrap_or_else(|p| p.into_inner());
    let (alarms, incidents, firing) = (seen.alarms.len(), seen.incidents.len(), seen.firing());
    let phase = if slot.steps >= drift_at {
        "drifted"
    } else {
        "training env"
    };
    bar.set_position(slot.steps);
    bar.set_message(format!(
        "{phase}  score {:+6.2}  alarms {alarms}  incidents {incidents} ({firing} firing)",
        slot.last_score.unwrap_or(0.0),
    ));
    if bar.is_hidden() && slot.steps > 0 && slot.steps % 1000 < 100 {
        // Not a terminal: a line now and then instead of a bar.
        eprintln!(
            "    {} steps scored ({phase}), score {:+.2}, alarms {alarms}, incidents {incidents} ({firing} firing)",
            slot.steps,
            slot.last_score.unwrap_or(0.0),
        );
    }
}

fn summarise(
    args: &Args,
    run: &RunResult,
    http: std::net::SocketAddr,
    dir: &Path,
    started: Instant,
) {
    let outcome = run_outcome(&run.alarm_steps, args.drift_at, args.steps - args.drift_at);
    println!();
    println!("summary");
    println!(
        "  steps published        {} in {:.1} s",
        run.sent,
        run.elapsed.as_secs_f64()
    );
    println!("  drift at step          {}", args.drift_at);
    match run.alarm_steps.iter().find(|&&s| s >= args.drift_at) {
        Some(first) => {
            println!("  first alarm after it   step {first}");
            println!("  delay                  {} steps", outcome.delay);
        }
        None => println!("  first alarm after it   none (drift not detected)"),
    }
    println!("  false alarms before it {}", outcome.false_alarms);
    println!("  alarms in all          {}", run.alarm_steps.len());
    let incidents: Vec<String> = run
        .seen
        .incidents
        .iter()
        .map(|(id, i)| run.seen.describe(*id, i))
        .collect();
    println!(
        "  incidents in all       {}{}{}",
        incidents.len(),
        if incidents.is_empty() { "" } else { ": " },
        incidents.join("; ")
    );
    println!("  detector               {}", args.detector);
    println!("  metrics                http://{http}/metrics");
    println!("  alarms                 http://{http}/alarms");
    println!("  incidents              http://{http}/incidents");
    println!("  files                  {}", dir.display());
    println!(
        "  total time             {:.1} s",
        started.elapsed().as_secs_f64()
    );
}

fn say(line: &str) {
    eprintln!("{line}");
}

/// A port on 127.0.0.1 that was free a moment ago, for the daemon's Zenoh listener.
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free local port")?;
    Ok(l.local_addr()?.port())
}

fn daemon_config(
    dir: &Path,
    zenoh_port: u16,
    model: &Path,
    spec: &DetectorSpec,
    seed: u64,
) -> anyhow::Result<String> {
    let detector = toml::to_string(spec).context("encoding the detector")?;
    Ok(format!(
        r#"# Written by `envdrift demo`.
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{zenoh_port}"]
connect = []

[http]
listen = "127.0.0.1:0"

[alarms]
log = {log:?}

[[monitor]]
name = "gp-action"
agents = ["demo-*"]
model = {model:?}
options = {{ sign_filter = true, seed = {seed} }}

[monitor.detector]
{detector}
"#,
        log = dir.join("alarms.jsonl").display().to_string(),
        model = model.display().to_string(),
        detector = detector.trim_end(),
    ))
}
