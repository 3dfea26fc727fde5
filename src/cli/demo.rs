//! `envdrift demo`: the first minute with envdrift. Simulate an agent's training environment,
//! fit a GPAction model on it, start the daemon embedded, drive a simulated agent over Zenoh
//! whose environment drifts, and show the daemon catching it: the alarms (raw detections) and
//! the incident they make, one per drift.
//!
//! One file over 700 lines on purpose: the demo is one script a new user's first minute runs
//! top to bottom (simulate, train, serve, drive, show), and it reads best in that order.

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
    /// Restart the daemon gracefully before this step (default: half way between the drift
    /// and the end), to show that its detectors and its open incident carry over: the drift
    /// stays one incident, and no alarm is lost or published twice.
    #[arg(long, conflicts_with = "no_restart")]
    pub restart_at: Option<u64>,
    /// Run the daemon straight through, without the restart.
    #[arg(long)]
    pub no_restart: bool,
    /// Keep serving after the run, until Ctrl-C, so the endpoints can be explored.
    #[arg(long)]
    pub serve_after: bool,
}

impl Args {
    /// The step before which the daemon restarts, if it does.
    fn restart(&self) -> Option<u64> {
        if self.no_restart {
            return None;
        }
        Some(
            self.restart_at
                .unwrap_or(self.drift_at + (self.steps - self.drift_at) / 2),
        )
    }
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
    if let Some(r) = args.restart_at
        && !(1..args.steps).contains(&r)
    {
        bail!(
            "--restart-at {r} must be between 1 and --steps {} (exclusive)",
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
    let log_path = dir.join("alarms.jsonl");
    let result = runtime.block_on(async {
        let daemon = Daemon::start(config.clone()).await?;
        say(&format!(
            "3/4 daemon ready: Zenoh tcp/127.0.0.1:{zenoh_port}, HTTP http://{} (/metrics, /agents, /alarms, /incidents)",
            daemon.http_addr()
        ));
        let (run, daemon) =
            match drive_agent(&args, &train_env, &drifted, zenoh_port, daemon, &config).await {
                Ok(r) => r,
                Err((e, daemon)) => {
                    if let Some(d) = daemon {
                        let _ = d.shutdown().await;
                    }
                    return Err(e);
                }
            };
        let http = daemon.http_addr();
        let audit = audit(&run.seen, &log_path);
        summarise(&args, &run, &audit, http, dir, started);
        if args.serve_after {
            say(&format!("serving on http://{http} until Ctrl-C"));
            let _ = tokio::signal::ctrl_c().await;
        }
        daemon.shutdown().await?;
        anyhow::Ok((run, audit))
    })?;
    let (result, audit) = result;
    if audit.lost + audit.duplicated > 0 {
        return Ok(ExitCode::from(1));
    }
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
    /// The restart's step, and the incidents open just before it (by id).
    restart: Option<(u64, Vec<u64>)>,
}

/// What the demo's subscriber saw on the agent's alarm and incident keys.
#[derive(Debug, Default, Clone)]
struct Seen {
    /// Each alarm by its log position: its step and the incident it was counted into.
    alarms: BTreeMap<u64, (u64, Option<u64>)>,
    /// Alarms that arrived a second time (the same log position).
    repeated: usize,
    /// Each incident as last published (firing, then resolved), by id.
    incidents: BTreeMap<u64, serde_json::Value>,
}

impl Seen {
    fn count(&self, id: u64) -> usize {
        self.alarms.values().filter(|(_, i)| *i == Some(id)).count()
    }

    fn firing_ids(&self) -> Vec<u64> {
        self.incidents
            .iter()
            .filter(|(_, i)| i["state"] == "firing")
            .map(|(id, _)| *id)
            .collect()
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

/// The alarms the subscriber saw against the daemon's durable log: every logged alarm must
/// have been published once, none twice, none that the log does not hold.
#[derive(Debug, Default)]
struct Audit {
    logged: usize,
    lost: usize,
    duplicated: usize,
    /// Set when the log could not be read (the audit then counts nothing as lost).
    error: Option<String>,
}

fn audit(seen: &Seen, log: &Path) -> Audit {
    match envdrift::daemon::outlet::alarms::read_log(log) {
        Ok(logged) => {
            let logged: Vec<u64> = logged
                .iter()
                .filter(|a| a.agent == AGENT)
                .map(|a| a.seq)
                .collect();
            let lost = logged
                .iter()
                .filter(|s| !seen.alarms.contains_key(s))
                .count();
            // Published twice, or published without being in the log.
            let strays = seen.alarms.keys().filter(|s| !logged.contains(s)).count();
            Audit {
                logged: logged.len(),
                lost,
                duplicated: seen.repeated + strays,
                error: None,
            }
        }
        Err(e) => Audit {
            error: Some(format!("{}: {e}", log.display())),
            ..Audit::default()
        },
    }
}

/// The agent's side: its Zenoh session, the subscriber that follows its alarms and incidents,
/// and its publisher. Rebuilt after the daemon's restart, as a real agent's client would
/// reconnect.
struct AgentSide {
    session: zenoh::Session,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    publisher: AgentPublisher,
}

impl AgentSide {
    async fn connect(zenoh_port: u16, seen: &Arc<Mutex<Seen>>) -> anyhow::Result<Self> {
        let endpoint = format!("tcp/127.0.0.1:{zenoh_port}");
        let session = zenoh::open(zenoh_client_config(std::slice::from_ref(&endpoint))?)
            .await
            .map_err(|e| anyhow::anyhow!("opening the agent's Zenoh session: {e}"))?;
        let mut subscribers = Vec::new();
        for topic in [Topic::Alarm, Topic::Incident] {
            let seen = Arc::clone(seen);
            let sub = session
                .declare_subscriber(wire::key("envdrift", AGENT, topic))
                .callback(move |sample| {
                    let bytes = sample.payload().to_bytes();
                    let Ok(v) = serde_json::from_slice::<serde_json::Value>(&bytes) else {
                        return;
                    };
                    let mut seen = seen.lock().unwrap_or_else(|p| p.into_inner());
                    match (
                        topic,
                        v["step"].as_u64(),
                        v["seq"].as_u64(),
                        v["id"].as_u64(),
                    ) {
                        (Topic::Alarm, Some(step), Some(seq), _) => {
                            let entry = (step, v["incident"].as_u64());
                            if seen.alarms.insert(seq, entry).is_some() {
                                seen.repeated += 1;
                            }
                        }
                        (Topic::Incident, _, _, Some(id)) => {
                            seen.incidents.insert(id, v);
                        }
                        _ => {}
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {}: {e}", topic.as_str()))?;
            subscribers.push(sub);
        }
        let publisher =
            AgentPublisher::new(&session, "envdrift", AGENT, PublishMode::StateAction).await?;
        publisher.wait_matched(Duration::from_secs(10)).await?;
        Ok(Self {
            session,
            subscribers,
            publisher,
        })
    }

    async fn close(mut self) -> anyhow::Result<()> {
        self.publisher.flush().await?;
        for s in self.subscribers {
            let _ = s.undeclare().await;
        }
        let _ = self.session.close().await;
        Ok(())
    }
}

/// Waits until the daemon has scored `steps` of the agent's steps and every alarm it logged
/// has reached the subscriber (alarms are published after they are on disk). Never a silent
/// wait: the daemon normally gets there in milliseconds, so running out of the deadline is an
/// error that says what was missing, not a pause the user sits through.
async fn settle(
    daemon: &Daemon,
    steps: u64,
    seen: &Mutex<Seen>,
    log: &Path,
    bar: &ProgressBar,
    drift_at: u64,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let got = processed(daemon);
        if got >= steps {
            break;
        }
        if Instant::now() >= deadline {
            anyhow::bail!("the daemon scored {got} of the {steps} steps sent within 30 s");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
        update_bar(bar, daemon, seen, drift_at);
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let logged = envdrift::daemon::outlet::alarms::read_log(log)
            .map_or(0, |l| l.iter().filter(|a| a.agent == AGENT).count());
        let got = seen.lock().unwrap_or_else(|p| p.into_inner()).alarms.len();
        if got >= logged {
            break;
        }
        if Instant::now() >= deadline {
            anyhow::bail!(
                "{logged} alarm(s) are in the log but {got} reached the Zenoh subscriber within 5 s"
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    update_bar(bar, daemon, seen, drift_at);
    Ok(())
}

/// Publishes the agent's run over Zenoh, exactly as a Python agent with the client would
/// (state, action, next state), and follows the daemon's view of it. Restarts the daemon
/// once on the way (unless `--no-restart`): gracefully, as systemd would on an upgrade, so
/// its final checkpoint carries the detectors and its log the open incident. On error the
/// daemon that was running (if any) is handed back to be shut down.
async fn drive_agent(
    args: &Args,
    train_env: &EnvParams,
    drifted: &EnvParams,
    zenoh_port: u16,
    daemon: Daemon,
    config: &Config,
) -> Result<(RunResult, Daemon), (anyhow::Error, Option<Daemon>)> {
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let log = config.alarms.log.clone();
    let mut daemon = daemon;
    let mut agent = match AgentSide::connect(zenoh_port, &seen).await {
        Ok(a) => a,
        Err(e) => return Err((e, Some(daemon))),
    };
    say(&format!(
        "4/4 agent `{AGENT}` publishing {} steps at {}; its environment drifts at step {}{}",
        args.steps,
        if args.rate > 0.0 {
            format!("{} steps/s", args.rate)
        } else {
            "full speed".into()
        },
        args.drift_at,
        match args.restart() {
            Some(r) => format!("; the daemon restarts before step {r}"),
            None => String::new(),
        }
    ));
    let bar = progress_bar(args.steps);
    let mut rollout = match Rollout::new(train_env, args.seed + 2)
        .and_then(|r| r.with_drift(args.drift_at, drifted))
    {
        Ok(r) => r,
        Err(e) => return Err((e.into(), Some(daemon))),
    };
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
    let mut restart = None;
    for i in 0..args.steps {
        if Some(i) == args.restart() {
            // Everything sent so far is scored and its alarms are in; then the daemon stops
            // (final checkpoint), and a new one starts from the same config.
            if let Err(e) = agent.publisher.flush().await {
                return Err((e.into(), Some(daemon)));
            }
            if let Err(e) = settle(&daemon, i, &seen, &log, &bar, args.drift_at).await {
                return Err((e, Some(daemon)));
            }
            let open = seen.lock().unwrap_or_else(|p| p.into_inner()).firing_ids();
            if let Err(e) = agent.close().await {
                return Err((e, Some(daemon)));
            }
            if let Err(e) = daemon.shutdown().await {
                return Err((e.into(), None));
            }
            daemon = match Daemon::start(config.clone()).await {
                Ok(d) => d,
                Err(e) => return Err((e.into(), None)),
            };
            bar.suspend(|| {
                say(&format!(
                    "    daemon restarted before step {i}: HTTP now http://{}, {} incident(s) open before it",
                    daemon.http_addr(),
                    open.len()
                ))
            });
            agent = match AgentSide::connect(zenoh_port, &seen).await {
                Ok(a) => a,
                Err(e) => return Err((e, Some(daemon))),
            };
            restart = Some((i, open));
        }
        let sent = match rollout.step() {
            Ok(s) => {
                s.fill(&mut tr);
                agent.publisher.send(&tr).await.map_err(anyhow::Error::from)
            }
            Err(e) => Err(e.into()),
        };
        if let Err(e) = sent {
            return Err((e, Some(daemon)));
        }
        if args.rate > 0.0 {
            let due = start + Duration::from_secs_f64((i + 1) as f64 / args.rate);
            tokio::time::sleep_until(due.into()).await;
        }
        if last_view.elapsed() > Duration::from_millis(100) {
            last_view = Instant::now();
            update_bar(&bar, &daemon, &seen, args.drift_at);
        }
    }
    if let Err(e) = agent.publisher.flush().await {
        return Err((e.into(), Some(daemon)));
    }
    if let Err(e) = settle(&daemon, args.steps, &seen, &log, &bar, args.drift_at).await {
        return Err((e, Some(daemon)));
    }
    bar.finish();
    if let Err(e) = agent.close().await {
        return Err((e, Some(daemon)));
    }
    let seen = seen.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let mut alarm_steps: Vec<u64> = seen.alarms.values().map(|(s, _)| *s).collect();
    alarm_steps.sort_unstable();
    Ok((
        RunResult {
            sent: args.steps,
            alarm_steps,
            seen,
            elapsed: start.elapsed(),
            restart,
        },
        daemon,
    ))
}

/// The agent's steps scored, across the restart: `pipeline_steps` carries on from the
/// checkpoint, where this process's `steps` start again at 0.
fn processed(daemon: &Daemon) -> u64 {
    daemon
        .agents()
        .iter()
        .filter(|a| a.agent == AGENT)
        .flat_map(|a| a.monitors.iter().map(|m| m.pipeline_steps))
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
    let (alarms, incidents, firing) = (
        seen.alarms.len(),
        seen.incidents.len(),
        seen.firing_ids().len(),
    );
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
    audit: &Audit,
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
    if let Some((step, open)) = &run.restart {
        // After the restart: alarms counted into the incidents it left open, and incidents
        // opened anew (a duplicate, if the drift's incident had been forgotten).
        let carried = run
            .seen
            .alarms
            .values()
            .filter(|(s, i)| *s >= *step && i.is_some_and(|i| open.contains(&i)))
            .count();
        let opened_after = run
            .seen
            .incidents
            .values()
            .filter(|i| i["first_step"].as_u64().is_some_and(|f| f >= *step))
            .count();
        println!(
            "  daemon restart         before step {step}: {} incident(s) open, then {carried} alarms counted into them, {opened_after} incident(s) opened after it",
            open.len()
        );
    }
    match &audit.error {
        None => println!(
            "  alarms against the log {} logged, {} lost, {} duplicated",
            audit.logged, audit.lost, audit.duplicated
        ),
        Some(e) => println!("  alarms against the log not checked: {e}"),
    }
    println!("  detector               {}", args.detector);
    // Only what still exists when the demo returns.
    if args.serve_after {
        println!("  metrics                http://{http}/metrics");
        println!("  alarms                 http://{http}/alarms");
        println!("  incidents              http://{http}/incidents");
    } else {
        println!(
            "  daemon                 stopped with the demo (--serve-after keeps it serving /metrics, /alarms, /incidents)"
        );
    }
    match &args.dir {
        Some(_) => println!(
            "  files                  {} (serve them again: envdrift serve --config {})",
            dir.display(),
            dir.join("envdrift.toml").display()
        ),
        None => println!(
            "  files                  removed with the demo (--dir DIR keeps the model, the recordings, the config and the alarm log)"
        ),
    }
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
