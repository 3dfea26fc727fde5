//! The daemon's processing thread without Zenoh: decode, join and score on 1000 agents, each
//! watched by GPAction (100 inducing points, Pendulum-sized: obs 3, action 1, ADWIN) and
//! AveStepRew-100 (Page-Hinkley), for the three ways a publisher can send steps: JSON state +
//! action messages, JSON step messages, binary batches of 100 steps. Throughput is in
//! transitions (steps) per second on one thread.
//!
//! `cargo bench --bench daemon_engine`

use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use envdrift::daemon::Config;
use envdrift::daemon::engine::monitor_def;
use envdrift::daemon::engine::{Engine, EngineLimits};
use envdrift::daemon::metrics::Metrics;
use envdrift::daemon::view::AgentsView;
use envdrift::data::Transition;
use envdrift::model::{MonitorKind, synthetic_snapshot};
use envdrift::wire;

const AGENTS: usize = 1000;
const EPISODE: u64 = 100;

struct Setup {
    engine: Engine,
    metrics: Metrics,
    registry: prometheus_client::registry::Registry,
    _drain: std::thread::JoinHandle<usize>,
}

impl Setup {
    /// The benchmark measures the accepting path: nothing may have been rejected.
    fn assert_clean(&self) {
        let text = self.metrics.encode(&self.registry);
        for line in text.lines() {
            if line.starts_with("envdrift_rejected_messages_total") {
                assert!(line.ends_with(" 0"), "{line}");
            }
        }
        assert!(text.contains("envdrift_steps_total"), "nothing scored");
    }
}

fn engine(dir: &std::path::Path) -> Setup {
    synthetic_snapshot(MonitorKind::GpAction, 3, 1, 100, 1)
        .expect("model")
        .save(&dir.join("gp.envdrift"))
        .expect("save");
    let text = r#"
[[monitor]]
name = "gp-action"
model = "gp.envdrift"
detector = { kind = "adwin" }
[[monitor]]
name = "avg-reward-100"
avg_reward = { window = 100, mu = -1.0, sigma = 1.0 }
detector = { kind = "page-hinkley" }
"#;
    let config = Config::from_toml(
        text,
        Some(&dir.join("envdrift.toml")),
        Vec::<(String, String)>::new(),
    )
    .expect("config");
    let defs = monitor_def::load_all(&config.monitors).expect("monitors");
    let (tx, rx) = std::sync::mpsc::sync_channel(1024);
    let drain = std::thread::spawn(move || rx.iter().count());
    let (metrics, registry) = Metrics::new();
    let engine = Engine::new(
        "envdrift".into(),
        defs,
        EngineLimits {
            max_agents: AGENTS,
            ..EngineLimits::from_config(&Default::default())
        },
        metrics.clone(),
        Arc::new(AgentsView::default()),
        tx,
    );
    Setup {
        engine,
        metrics,
        registry,
        _drain: drain,
    }
}

fn obs(t: u64) -> [f64; 3] {
    let a = t as f64 * 0.05;
    [a.cos(), a.sin(), 0.1 * (3.0 * a).sin()]
}

fn transition(t: u64) -> Transition {
    Transition {
        obs: obs(t).to_vec(),
        action: vec![(t as f64 * 0.3).sin()],
        reward: -1.0 + 0.1 * (t as f64).cos(),
        next_obs: obs(t + 1).to_vec(),
        terminated: false,
        truncated: t + 1 == EPISODE,
        agent: None,
        t: Some(t),
        episode_start: false,
    }
}

/// One episode as (topic, payload) messages; `t` restarts at 0 with `episode_start`.
fn state_action_episode() -> Vec<(&'static str, Vec<u8>)> {
    let o = |t| serde_json::to_string(&obs(t)).expect("json");
    let mut msgs = vec![(
        "state",
        format!(r#"{{"t":0,"obs":{},"episode_start":true}}"#, o(0)).into_bytes(),
    )];
    for t in 0..EPISODE {
        let tr = transition(t);
        msgs.push((
            "action",
            format!(r#"{{"t":{t},"action":[{}]}}"#, tr.action[0]).into_bytes(),
        ));
        msgs.push((
            "state",
            format!(
                r#"{{"t":{},"obs":{},"reward":{},"truncated":{}}}"#,
                t + 1,
                o(t + 1),
                tr.reward,
                tr.truncated
            )
            .into_bytes(),
        ));
    }
    msgs
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("tempdir");
    let keys: Vec<[String; 3]> = (0..AGENTS)
        .map(|a| {
            [
                format!("envdrift/agent-{a}/state"),
                format!("envdrift/agent-{a}/action"),
                format!("envdrift/agent-{a}/step"),
            ]
        })
        .collect();
    let mut g = c.benchmark_group("daemon_engine");
    g.sample_size(10);
    g.throughput(Throughput::Elements(AGENTS as u64 * EPISODE));

    // Checked only when the benchmark ran: `--list` and a name filter skip some.
    let mut ran = false;
    let mut s = engine(dir.path());
    let episode = state_action_episode();
    g.bench_function("json_state_action/1000_agents", |b| {
        ran = true;
        b.iter(|| {
            for (topic, payload) in &episode {
                for k in &keys {
                    let key = if *topic == "state" { &k[0] } else { &k[1] };
                    s.engine.handle(key, false, payload);
                }
            }
        })
    });
    if ran {
        s.assert_clean();
    }

    // Checked only when the benchmark ran: `--list` and a name filter skip some.
    let mut ran = false;
    let mut s = engine(dir.path());
    let steps: Vec<Vec<u8>> = (0..EPISODE)
        .map(|t| serde_json::to_vec(&transition(t)).expect("json"))
        .collect();
    g.bench_function("json_step/1000_agents", |b| {
        ran = true;
        b.iter(|| {
            for step in &steps {
                for k in &keys {
                    s.engine.handle(&k[2], false, step);
                }
            }
        })
    });
    if ran {
        s.assert_clean();
    }

    // Checked only when the benchmark ran: `--list` and a name filter skip some.
    let mut ran = false;
    let mut s = engine(dir.path());
    let batch = wire::encode_binary_steps(&(0..EPISODE).map(transition).collect::<Vec<_>>())
        .expect("batch");
    g.bench_function("binary_batch_100/1000_agents", |b| {
        ran = true;
        b.iter(|| {
            for k in &keys {
                s.engine.handle(&k[2], true, &batch);
            }
        })
    });
    if ran {
        s.assert_clean();
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
