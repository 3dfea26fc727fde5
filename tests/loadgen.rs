//! `envdrift loadgen` against an in-process daemon on loopback (Zenoh on an explicit
//! `tcp/127.0.0.1` port, multicast scouting off; HTTP on 127.0.0.1:0): every step sent is
//! processed, in each publishing mode, and a drifting run raises alarms that come back with a
//! measured latency. Nothing asserts a duration.
#![cfg(feature = "daemon")]

mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use common::{WAIT, config_text, free_port, metrics, parse, sum};

use envdrift::daemon::{Config, Daemon};
use envdrift::publisher::loadgen::{self, LoadgenConfig};
use envdrift::publisher::{PublishMode, zenoh_client_config};
use envdrift::sim::{EnvKind, EnvParams, Rollout};

/// Mean and standard deviation of windowed mean rewards of undrifted pendulum runs: the
/// reference an AvgReward monitor is configured with (computed, not guessed).
fn reward_reference(window: usize) -> (f64, f64) {
    let mut means = Vec::new();
    for seed in 100..104 {
        let mut r = Rollout::new(&EnvParams::defaults(EnvKind::Pendulum), seed).unwrap();
        let rewards: Vec<f64> = (0..2000)
            .map(|_| r.step().unwrap().transition.reward)
            .collect();
        for w in rewards.chunks(window) {
            means.push(w.iter().sum::<f64>() / w.len() as f64);
        }
    }
    let n = means.len() as f64;
    let mu = means.iter().sum::<f64>() / n;
    let var = means.iter().map(|m| (m - mu).powi(2)).sum::<f64>() / (n - 1.0);
    (mu, var.sqrt())
}

fn config(zport: u16, dir: &Path) -> Config {
    let (mu, sigma) = reward_reference(10);
    let monitor = format!(
        r#"
[[monitor]]
name = "reward"
agents = ["pendulum-*"]
avg_reward = {{ window = 10, mu = {mu}, sigma = {sigma} }}
detector = {{ kind = "page-hinkley" }}
"#
    );
    parse(&config_text(zport, dir, 16, None, &monitor), None)
}

fn load(mode: PublishMode, name: &str, drift_at: Option<u64>) -> LoadgenConfig {
    let mut drifted = EnvParams::defaults(EnvKind::Pendulum);
    // Too little torque to swing up: the reward collapses.
    drifted.set("max_torque", "0.3").unwrap();
    LoadgenConfig {
        agents: 3,
        rate: 3000.0,
        duration: Duration::from_millis(1500),
        train: EnvParams::defaults(EnvKind::Pendulum),
        drift_at,
        drifted,
        mode,
        prefix: "envdrift".into(),
        name_prefix: format!("pendulum-{name}"),
        seed: 7,
        watch_alarms: true,
        linger: Duration::from_secs(2),
        match_timeout: WAIT,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_step_arrives_in_every_mode_and_a_drift_raises_alarms() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let daemon = Daemon::start(config(zport, dir.path())).await.unwrap();
    let addr = daemon.http_addr();
    let session = zenoh::open(zenoh_client_config(&[format!("tcp/127.0.0.1:{zport}")]).unwrap())
        .await
        .unwrap();

    let modes = [
        // Batch sizes that do not divide the agents' first batches evenly.
        ("bin", PublishMode::Binary { batch: 7 }),
        ("step", PublishMode::StepJson),
        ("arr", PublishMode::StepJsonArray { batch: 9 }),
        ("sa", PublishMode::StateAction),
    ];
    for (name, mode) in modes {
        let report = loadgen::run(&session, &session, &load(mode, name, None))
            .await
            .unwrap();
        assert!(report.steps > 100, "{report:?}");
        assert_eq!(report.agents, 3);
        let filter = format!("agent=\"pendulum-{name}-");
        let deadline = Instant::now() + WAIT;
        loop {
            let m = metrics(addr);
            let got = sum(&m, "envdrift_steps_total", &filter);
            if got == report.steps as f64 {
                break;
            }
            assert!(
                Instant::now() < deadline,
                "{name}: daemon processed {got} of {} steps\n{m}",
                report.steps
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let m = metrics(addr);
        assert_eq!(sum(&m, "envdrift_dropped_messages_total", ""), 0.0, "{m}");
        assert_eq!(sum(&m, "envdrift_rejected_messages_total", ""), 0.0, "{m}");
        match mode {
            PublishMode::StepJson => assert_eq!(report.messages, report.steps),
            // Every message is a full batch but the short first ones that spread the agents
            // (3 agents: batch, batch - batch/3, batch - 2*batch/3 steps): the run's tail fills
            // the part-full batches at the same pace instead of flushing them all at once.
            PublishMode::Binary { batch } | PublishMode::StepJsonArray { batch } => {
                let b = batch as u64;
                let short = (b / 3) + (2 * b / 3);
                assert_eq!(report.steps, report.messages * b - short, "{report:?}");
            }
            // Two per step and one more per episode start.
            PublishMode::StateAction => assert!(report.messages > 2 * report.steps),
        }
    }

    // Drift: every agent switches to a pendulum it cannot swing up.
    let report = loadgen::run(
        &session,
        &session,
        &load(PublishMode::Binary { batch: 10 }, "drift", Some(500)),
    )
    .await
    .unwrap();
    assert_eq!(report.drifted_agents, 3, "{report:?}");
    assert!(report.alarms > 0, "{report:?}");
    assert!(report.agents_detected >= 1, "{report:?}");
    assert!(report.latency.count > 0, "{report:?}");
    assert!(report.latency.p50_ms.unwrap() >= 0.0);
    let m = metrics(addr);
    assert!(sum(&m, "envdrift_alarms_total", "pendulum-drift-") >= report.alarms as f64);

    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
}
