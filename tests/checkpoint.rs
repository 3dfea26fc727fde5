//! Detector state across restarts (issue 11, item 7), end to end on loopback: an in-process
//! daemon fed over real Zenoh sessions, stopped gracefully (what SIGTERM does) and started
//! again on the same configuration; the binary under a real SIGTERM. Waits are bounded and
//! generous; nothing asserts a duration.
//!
//! The observable that tells a restored detector from a fresh one: the `reward` monitor
//! (AveStepRew-10, Page-Hinkley with river's `min_instances = 30`) cannot detect anything in
//! its first 39 steps when fresh (9 steps to fill the window, 30 scores before Page-Hinkley
//! tests). Restored after 300 healthy steps, it catches a drift within 30 steps of the
//! restart; and its alarm's `step` counts on from before the restart.

#![cfg(feature = "daemon")]

mod common;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{WAIT, free_port, get_json, http, metric, parse, wait_until};
use envdrift::daemon::engine::checkpoint;
use envdrift::daemon::{Config, Daemon};
use envdrift::model::{ModelSnapshot, MonitorKind, ReferenceStats, TrainingMeta};
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

const REWARD: &str = r#"
[[monitor]]
name = "reward"
agents = ["walker-*"]
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 50.0 }
"#;

/// Healthy steps before a restart, and drifted steps after it: fewer than a fresh detector
/// needs before it can detect anything (39).
const BEFORE: u64 = 300;
const AFTER: u64 = 30;

fn config(zport: u16, dir: &Path, monitors: &str, extra: &str) -> Config {
    parse(
        &format!(
            "{}{extra}",
            common::config_text(zport, dir, 4, None, monitors)
        ),
        None,
    )
}

async fn client(zport: u16) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{zport}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(c).await.unwrap()
}

/// A publisher of `step` messages for one agent, once the daemon has subscribed.
async fn publisher(session: &zenoh::Session, agent: &str) -> zenoh::pubsub::Publisher<'static> {
    let p = session
        .declare_publisher(format!("envdrift/{agent}/step"))
        .congestion_control(CongestionControl::Block)
        .await
        .unwrap();
    let deadline = Instant::now() + WAIT;
    while !p.matching_status().await.unwrap().matching() {
        assert!(Instant::now() < deadline, "the daemon never subscribed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    p
}

/// Deterministic rewards around 0 with spread about 1.
fn noise(i: u64) -> f64 {
    ((i.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 3.4
}

/// Steps `from..to`, rewards lowered by `drop`.
fn steps(p: &zenoh::pubsub::Publisher<'_>, from: u64, to: u64, drop: f64) {
    for t in from..to {
        let m = json!({"obs": [0.0, 0.0], "action": [0.1], "reward": noise(t) - drop,
                       "next_obs": [0.0, 0.0], "t": t});
        p.put(m.to_string()).wait().unwrap();
    }
}

/// The `/agents` entry of one agent x monitor.
fn slot(addr: SocketAddr, agent: &str, monitor: &str) -> Option<Value> {
    get_json(addr, "/agents")["agents"]
        .as_array()?
        .iter()
        .find(|a| a["agent"] == agent)?["monitors"]
        .as_array()?
        .iter()
        .find(|m| m["monitor"] == monitor)
        .cloned()
}

fn scored(addr: SocketAddr, agent: &str, monitor: &str) -> f64 {
    metric(
        addr,
        &format!(r#"envdrift_steps_total{{agent="{agent}",monitor="{monitor}"}}"#),
    )
    .unwrap_or(0.0)
}

fn outcome(addr: SocketAddr, outcome: &str) -> Option<f64> {
    metric(
        addr,
        &format!(r#"envdrift_checkpoint_pipelines_total{{outcome="{outcome}"}}"#),
    )
}

/// Starts a daemon on `config`, feeds `walker-1` the healthy steps and stops it gracefully.
async fn feed_and_stop(config: Config, zport: u16) {
    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    let p = publisher(&session, "walker-1").await;
    steps(&p, 0, BEFORE, 0.0);
    wait_until("the healthy steps scored", || {
        scored(addr, "walker-1", "reward") == BEFORE as f64
    });
    let s = slot(addr, "walker-1", "reward").unwrap();
    assert_eq!(
        (s["pipeline_steps"].as_u64(), s["alarms"].as_u64()),
        (Some(BEFORE), Some(0)),
        "{s}"
    );
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
}

fn checkpoint_file(dir: &Path) -> PathBuf {
    dir.join("envdrift.checkpoint")
}

fn saved_steps(c: &checkpoint::Checkpoint, agent: &str, monitor: &str) -> Option<u64> {
    c.agents
        .iter()
        .find(|a| a.name == agent)?
        .slots
        .iter()
        .find(|s| s.monitor == monitor)
        .map(|s| s.state.steps)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detector_state_survives_a_graceful_restart() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let config = config(zport, dir.path(), REWARD, "");
    feed_and_stop(config.clone(), zport).await;

    // The final checkpoint holds the 300 steps.
    let bytes = std::fs::read(checkpoint_file(dir.path())).unwrap();
    let saved = checkpoint::decode(&bytes).unwrap();
    assert_eq!(saved_steps(&saved, "walker-1", "reward"), Some(BEFORE));

    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    // Back before it sends anything, carrying on from its 300 steps.
    let s = slot(addr, "walker-1", "reward").expect("the agent is back");
    assert_eq!(s["restored"], true, "{s}");
    assert_eq!(s["pipeline_steps"].as_u64(), Some(BEFORE), "{s}");
    assert_eq!(outcome(addr, "restored"), Some(1.0));
    assert_eq!(
        metric(
            addr,
            r#"envdrift_checkpoint_loads_total{result="restored"}"#
        ),
        Some(1.0)
    );

    // A drift right after the restart is caught within 30 steps: a fresh detector could not.
    let session = client(zport).await;
    let p = publisher(&session, "walker-1").await;
    steps(&p, BEFORE, BEFORE + AFTER, 3.0);
    wait_until("the drifted steps scored", || {
        scored(addr, "walker-1", "reward") == AFTER as f64
    });
    let series =
        r#"envdrift_alarms_total{agent="walker-1",monitor="reward",detector="page-hinkley"}"#;
    wait_until("an alarm within 30 steps of the restart", || {
        metric(addr, series).is_some_and(|v| v >= 1.0)
    });
    wait_until("the alarm served", || {
        get_json(addr, "/alarms")["alarms"]
            .as_array()
            .is_some_and(|a| !a.is_empty())
    });
    let alarm = &get_json(addr, "/alarms")["alarms"][0];
    let step = alarm["step"].as_u64().unwrap();
    assert!(
        (BEFORE..BEFORE + AFTER).contains(&step),
        "the alarm's step counts on from before the restart: {alarm}"
    );
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pipeline_whose_model_changed_starts_fresh_and_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    feed_and_stop(config(zport, dir.path(), REWARD, ""), zport).await;

    let changed = REWARD.replace("mu = 0.0", "mu = 0.5");
    let daemon = Daemon::start(config(zport, dir.path(), &changed, ""))
        .await
        .unwrap();
    let addr = daemon.http_addr();
    let s = slot(addr, "walker-1", "reward").expect("the agent is back");
    assert_eq!(s["restored"], false, "{s}");
    assert_eq!(s["pipeline_steps"].as_u64(), Some(0), "{s}");
    assert_eq!(outcome(addr, "fresh_model_changed"), Some(1.0));
    assert_eq!(outcome(addr, "restored"), Some(0.0));
    daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_damaged_checkpoint_is_set_aside_and_the_daemon_serves_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let config = config(zport, dir.path(), REWARD, "");
    feed_and_stop(config.clone(), zport).await;
    let path = checkpoint_file(dir.path());
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();

    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    assert_eq!(http("GET", addr, "/readyz", None).0, 200);
    assert_eq!(
        metric(
            addr,
            r#"envdrift_checkpoint_loads_total{result="unreadable"}"#
        ),
        Some(1.0)
    );
    assert!(
        get_json(addr, "/agents")["agents"]
            .as_array()
            .unwrap()
            .is_empty()
    );
    let bad = dir.path().join("envdrift.checkpoint.bad");
    assert_eq!(
        std::fs::read(&bad).unwrap(),
        bytes,
        "the bad file kept as it was"
    );
    // It serves: steps are scored, and the stop writes a good checkpoint again.
    let session = client(zport).await;
    let p = publisher(&session, "walker-1").await;
    steps(&p, 0, 20, 0.0);
    wait_until("steps scored", || {
        scored(addr, "walker-1", "reward") == 20.0
    });
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
    let saved = checkpoint::decode(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(saved_steps(&saved, "walker-1", "reward"), Some(20));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_periodic_checkpoint_is_written_while_the_daemon_runs() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let config = config(
        zport,
        dir.path(),
        REWARD,
        "\n[checkpoint]\ninterval = \"1s\"\n",
    );
    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    let p = publisher(&session, "walker-1").await;
    steps(&p, 0, 40, 0.0);
    wait_until("steps scored", || {
        scored(addr, "walker-1", "reward") == 40.0
    });
    // A checkpoint taken after the 40th step, written without any stop.
    let path = checkpoint_file(dir.path());
    wait_until("a periodic checkpoint with the 40 steps", || {
        std::fs::read(&path)
            .ok()
            .and_then(|b| checkpoint::decode(&b).ok())
            .is_some_and(|c| saved_steps(&c, "walker-1", "reward") == Some(40))
    });
    assert!(
        metric(addr, r#"envdrift_checkpoint_writes_total{result="ok"}"#).is_some_and(|v| v >= 1.0)
    );
    assert!(metric(addr, "envdrift_checkpoint_last_bytes").is_some_and(|v| v > 52.0));
    assert_eq!(
        metric(addr, r#"envdrift_checkpoint_writes_total{result="failed"}"#),
        Some(0.0)
    );
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
}

fn reward_model() -> ModelSnapshot {
    ModelSnapshot {
        calibration: None,
        kind: MonitorKind::AvgReward { window: 10 },
        obs_dim: 2,
        action_dim: 1,
        gp: None,
        label_transform: None,
        score: envdrift::model::ScoreSettings::PAPER,
        reference: ReferenceStats {
            mu: 0.0,
            sigma: 1.0,
            sigma_floor: 0.0,
            n: 0,
            sample: Vec::new(),
        },
        meta: TrainingMeta::default(),
    }
}

/// A reload that reads the same model contents again keeps every agent's detector state:
/// the same file rewritten (unchanged monitor), and the same contents under another path (a
/// changed monitor whose model, detector and options are the same).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reload_of_the_same_model_contents_keeps_the_detector_state() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let model = dir.path().join("m.envdrift");
    reward_model().save(&model).unwrap();
    let monitors = |file: &Path| {
        format!(
            "[[monitor]]\nname = \"reward\"\nagents = [\"walker-*\"]\nmodel = \"{}\"\ndetector = {{ kind = \"page-hinkley\", threshold = 50.0 }}\n",
            file.display()
        )
    };
    let path = dir.path().join("envdrift.toml");
    let write = |file: &Path| {
        std::fs::write(
            &path,
            common::config_text(zport, dir.path(), 4, None, &monitors(file)),
        )
        .unwrap()
    };
    write(&model);
    let daemon = Daemon::start(Config::load(&path).unwrap()).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    let p = publisher(&session, "walker-1").await;
    steps(&p, 0, BEFORE, 0.0);
    wait_until("steps scored", || {
        scored(addr, "walker-1", "reward") == BEFORE as f64
    });

    // The same file written again: an unchanged monitor keeps its pipelines.
    reward_model().save(&model).unwrap();
    let report = daemon.control().reload().await;
    assert_eq!(report.monitors[0].result, "unchanged", "{report:?}");
    // The same contents elsewhere: the monitor changed, its pipelines' state carries over.
    let copy = dir.path().join("copy.envdrift");
    std::fs::copy(&model, &copy).unwrap();
    write(&copy);
    let report = daemon.control().reload().await;
    assert_eq!(report.monitors[0].result, "reloaded", "{report:?}");
    let s = slot(addr, "walker-1", "reward").unwrap();
    assert_eq!(s["restored"], true, "{s}");
    assert_eq!(s["pipeline_steps"].as_u64(), Some(BEFORE), "{s}");
    // ... and detects a drift within 30 steps, which a fresh pipeline could not.
    steps(&p, BEFORE, BEFORE + AFTER, 3.0);
    let series =
        r#"envdrift_alarms_total{agent="walker-1",monitor="reward",detector="page-hinkley"}"#;
    wait_until("all steps scored", || {
        scored(addr, "walker-1", "reward") == (BEFORE + AFTER) as f64
    });
    wait_until("an alarm", || {
        metric(addr, series).is_some_and(|v| v >= 1.0)
    });
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
}

struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// The binary under a real SIGTERM writes the final checkpoint before it exits, and the next
/// start takes it up.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_writes_its_final_checkpoint_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let hport = free_port();
    let text = common::config_text(zport, dir.path(), 4, None, REWARD).replace(
        "listen = \"127.0.0.1:0\"",
        &format!("listen = \"127.0.0.1:{hport}\""),
    );
    let path = dir.path().join("envdrift.toml");
    std::fs::write(&path, text).unwrap();
    let addr: SocketAddr = format!("127.0.0.1:{hport}").parse().unwrap();
    let serve = || {
        Child(
            std::process::Command::new(env!("CARGO_BIN_EXE_envdrift"))
                .args(["serve", "--config"])
                .arg(&path)
                .stdout(std::process::Stdio::null())
                .stderr(std::fs::File::create(dir.path().join("daemon.log")).unwrap())
                .spawn()
                .unwrap(),
        )
    };
    let mut child = serve();
    wait_until("the daemon ready", || {
        std::net::TcpStream::connect(addr).is_ok() && http("GET", addr, "/readyz", None).0 == 200
    });
    let session = client(zport).await;
    let p = publisher(&session, "walker-1").await;
    steps(&p, 0, 120, 0.0);
    wait_until("steps scored", || {
        scored(addr, "walker-1", "reward") == 120.0
    });
    session.close().await.unwrap();

    let ok = std::process::Command::new("kill")
        .args(["-TERM", &child.0.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let deadline = Instant::now() + WAIT;
    let status = loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "the daemon ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    let log = std::fs::read_to_string(dir.path().join("daemon.log")).unwrap();
    assert!(status.success(), "exit {status:?}\n{log}");
    let saved = checkpoint::decode(&std::fs::read(checkpoint_file(dir.path())).unwrap()).unwrap();
    assert_eq!(
        saved_steps(&saved, "walker-1", "reward"),
        Some(120),
        "{log}"
    );

    let _again = serve();
    wait_until("the daemon ready again", || {
        std::net::TcpStream::connect(addr).is_ok() && http("GET", addr, "/readyz", None).0 == 200
    });
    let s = slot(addr, "walker-1", "reward").expect("the agent is back");
    assert_eq!(
        (s["restored"].as_bool(), s["pipeline_steps"].as_u64()),
        (Some(true), Some(120)),
        "{s}"
    );
}

/// What a checkpoint of 1000 agents costs, each watched by GPAction (100 inducing points, obs
/// 3, action 1, ADWIN) and AveStepRew-100 (Page-Hinkley) after 150 steps: its size, the time
/// the processing thread spends taking and encoding it, the writer's time, and reading it
/// back. Prints the figures (docs/operations.md, "Checkpoints"); checks that every pipeline
/// comes back identical and bounds the size.
#[test]
fn a_checkpoint_of_1000_agents_restores_every_pipeline() {
    use envdrift::daemon::engine::monitor_def;
    use envdrift::daemon::engine::{Engine, EngineLimits};
    use envdrift::daemon::metrics::Metrics;
    use envdrift::daemon::view::AgentsView;
    use std::sync::Arc;

    let dir = tempfile::tempdir().unwrap();
    envdrift::model::synthetic_snapshot(MonitorKind::GpAction, 3, 1, 100, 7)
        .unwrap()
        .save(&dir.path().join("gp.envdrift"))
        .unwrap();
    let text = r#"
[[monitor]]
name = "gp-action"
model = "gp.envdrift"
detector = { kind = "adwin" }
[[monitor]]
name = "avg-reward-100"
avg_reward = { window = 100, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley" }
"#;
    let config = parse(text, Some(&dir.path().join("envdrift.toml")));
    let agents = 1000;
    let engine = || {
        let defs = monitor_def::load_all(&config.monitors).unwrap();
        let (alarm_tx, alarm_rx) = std::sync::mpsc::sync_channel(1024);
        std::thread::spawn(move || alarm_rx.iter().count());
        let (metrics, _registry) = Metrics::new();
        let e = Engine::new(
            "envdrift".into(),
            defs,
            EngineLimits {
                max_agents: agents,
                ..EngineLimits::from_config(&config.limits)
            },
            metrics.clone(),
            Arc::new(AgentsView::default()),
            alarm_tx,
        );
        (e, metrics)
    };
    let (mut first, _) = engine();
    for a in 0..agents {
        for t in 0..150u64 {
            let x = (t as f64 * 0.37 + a as f64).sin();
            let s = format!(
                r#"{{"obs":[{x},0.5,-0.5],"action":[{}],"reward":{},"next_obs":[{},0.5,-0.5],"t":{t}}}"#,
                x * 0.2,
                x * 0.1,
                x * 0.9
            );
            first.handle(&format!("envdrift/agent-{a}/step"), false, s.as_bytes());
        }
    }
    assert_eq!(first.agents(), agents);

    let start = Instant::now();
    let taken = first.checkpoint();
    let bytes = checkpoint::encode(&taken).unwrap();
    let take = start.elapsed();
    let path = dir.path().join("envdrift.checkpoint");
    let start = Instant::now();
    checkpoint::write_atomic(&path, &bytes).unwrap();
    let write = start.elapsed();
    let start = Instant::now();
    let read = checkpoint::decode(&std::fs::read(&path).unwrap()).unwrap();
    let (mut second, metrics) = engine();
    second.restore(read);
    let restore = start.elapsed();
    println!(
        "checkpoint of {agents} agents x 2 pipelines: {} bytes ({:.0} per agent); take + encode {:.1} ms, write + fsync {:.1} ms, read + restore {:.1} ms",
        bytes.len(),
        bytes.len() as f64 / agents as f64,
        take.as_secs_f64() * 1e3,
        write.as_secs_f64() * 1e3,
        restore.as_secs_f64() * 1e3,
    );
    let restored = metrics
        .checkpoint_pipelines
        .get_or_create(&envdrift::daemon::metrics::Outcome {
            outcome: "restored".into(),
        })
        .get();
    assert_eq!(restored, 2 * agents as u64);
    assert_eq!(second.checkpoint().agents, taken.agents);
    assert!(bytes.len() < agents * 4096, "{} bytes", bytes.len());
}
