//! The daemon end to end on loopback: in process (`Daemon::start`) and as the binary
//! (`envdrift serve`), with Zenoh on explicit `tcp/127.0.0.1` endpoints and multicast scouting
//! off, HTTP on 127.0.0.1. Waits are bounded and generous; nothing asserts a duration.

#![cfg(feature = "daemon")]

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{
    Child, WAIT, client, free_port, get_json, gp_action_model, http, metric, parse, signal,
    wait_until,
};
use envdrift::daemon::{self, Config, Daemon, Signal};
use envdrift::data::Transition;
use envdrift::model::{ModelSnapshot, MonitorKind, ReferenceStats, TrainingMeta};
use envdrift::wire::encode_binary_steps;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

/// Opens a server-sent-event stream, returns once the response head is in, and reads in a
/// thread until the first event is complete.
fn sse_client(addr: SocketAddr, path: &str) -> std::thread::JoinHandle<String> {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(WAIT)).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    let mut buf = [0u8; 4096];
    while !String::from_utf8_lossy(&raw).contains("\r\n\r\n") {
        let n = s.read(&mut buf).unwrap();
        assert!(n > 0, "stream closed before its head");
        raw.extend_from_slice(&buf[..n]);
    }
    assert!(String::from_utf8_lossy(&raw).starts_with("HTTP/1.1 200"));
    std::thread::spawn(move || {
        loop {
            let text = String::from_utf8_lossy(&raw).into_owned();
            if let Some(i) = text.find("event: alarm")
                && text[i..].contains("\n\n")
            {
                return text[i..].to_string();
            }
            let n = s.read(&mut buf).unwrap();
            assert!(n > 0, "stream closed before an alarm");
            raw.extend_from_slice(&buf[..n]);
        }
    })
}

/// The daemon configuration most tests use: at most 4 agents, an AveStepRew monitor `reward`
/// for `walker-*`, then `extra_monitor`.
fn config_text(zport: u16, dir: &Path, extra_monitor: &str, token: Option<&str>) -> String {
    let monitors = format!(
        r#"
[[monitor]]
name = "reward"
agents = ["walker-*"]
avg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "page-hinkley" }}
{extra_monitor}"#
    );
    common::config_text(zport, dir, 4, token, &monitors)
}

struct Agent {
    state: zenoh::pubsub::Publisher<'static>,
    action: zenoh::pubsub::Publisher<'static>,
    step: zenoh::pubsub::Publisher<'static>,
    t: u64,
}

impl Agent {
    async fn new(session: &zenoh::Session, name: &str) -> Self {
        let p = |topic: &str| {
            session
                .declare_publisher(format!("envdrift/{name}/{topic}"))
                .congestion_control(CongestionControl::Block)
                .encoding(Encoding::APPLICATION_JSON)
        };
        let a = Agent {
            state: p("state").await.unwrap(),
            action: p("action").await.unwrap(),
            step: p("step").await.unwrap(),
            t: 0,
        };
        for p in [&a.state, &a.action, &a.step] {
            let deadline = Instant::now() + WAIT;
            while !p.matching_status().await.unwrap().matching() {
                assert!(Instant::now() < deadline, "the daemon never subscribed");
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
        a
    }

    fn put_state(&self, v: Value) {
        self.state.put(v.to_string()).wait().unwrap();
    }

    fn put_action(&self, v: Value) {
        self.action.put(v.to_string()).wait().unwrap();
    }

    fn start(&mut self) {
        self.t = 0;
        self.put_state(json!({"t": 0, "obs": [0.0, 0.0], "episode_start": true}));
    }

    /// One gymnasium step: the action in state t, then state t+1 with its reward.
    fn step(&mut self, reward: f64) {
        self.put_action(json!({"t": self.t, "action": [0.1]}));
        self.t += 1;
        let x = self.t as f64 * 0.01;
        self.put_state(json!({"t": self.t, "obs": [x, -x], "reward": reward}));
    }
}

/// Deterministic rewards around 0 with spread about 1.
fn noise(i: u64) -> f64 {
    ((i.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 3.4
}

/// A daemon started in process on fresh loopback ports (the `reward` monitor of
/// [`config_text`]) and a client session connected to it.
struct Running {
    dir: tempfile::TempDir,
    config: Config,
    daemon: Daemon,
    addr: SocketAddr,
    session: zenoh::Session,
}

async fn running() -> Running {
    running_with("").await
}

/// [`running`] with more configuration appended (TOML tables).
async fn running_with(extra: &str) -> Running {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let text = config_text(zport, dir.path(), "", None) + extra;
    let config = parse(&text, None);
    let daemon = Daemon::start(config.clone()).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    Running {
        dir,
        config,
        daemon,
        addr,
        session,
    }
}

impl Running {
    async fn stop(self) {
        self.session.close().await.unwrap();
        self.daemon.shutdown().await.unwrap();
    }
}

/// 300 healthy steps, then 200 whose rewards are 3 standard deviations lower: enough for the
/// `reward` monitor's Page-Hinkley to fire.
fn healthy_then_drift(agent: &mut Agent, before_drift: impl FnOnce()) {
    agent.start();
    for i in 0..300 {
        agent.step(noise(i));
    }
    before_drift();
    for i in 300..500 {
        agent.step(noise(i) - 3.0);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_started_daemon_is_live_and_ready() {
    let r = running().await;
    assert_eq!(http("GET", r.addr, "/livez", None).0, 200);
    assert_eq!(http("GET", r.addr, "/readyz", None).0, 200);
    assert_eq!(metric(r.addr, "envdrift_up"), Some(1.0));
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drift_raises_one_alarm_seen_on_zenoh_sse_http_and_metrics() {
    let r = running().await;
    let addr = r.addr;
    let alarms = r
        .session
        .declare_subscriber("envdrift/*/alarm")
        .await
        .unwrap();
    let mut agent = Agent::new(&r.session, "walker-1").await;
    let mut sse = None;
    healthy_then_drift(&mut agent, || {
        sse = Some(sse_client(
            addr,
            "/alarms/stream?agent=walker-1&detections=true",
        ));
    });

    let sample = tokio::time::timeout(WAIT, alarms.recv_async())
        .await
        .expect("no alarm on Zenoh")
        .unwrap();
    assert_eq!(sample.key_expr().as_str(), "envdrift/walker-1/alarm");
    let alarm: Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
    assert_eq!(alarm["agent"], "walker-1");
    assert_eq!(alarm["monitor"], "reward");
    assert_eq!(alarm["detector"], "page-hinkley");
    assert_eq!(alarm["kind"], "avg-reward-10");
    assert_eq!(alarm["seq"], 0);
    assert!(alarm["t"].as_u64().unwrap() >= 300, "{alarm}");
    assert!(alarm["score"].as_f64().unwrap() < 0.0, "{alarm}");
    assert!(alarm["time"].as_str().unwrap().ends_with('Z'), "{alarm}");

    let streamed = sse.unwrap().join().unwrap();
    let data = streamed
        .lines()
        .find_map(|l| l.strip_prefix("data: "))
        .expect("no data line in the stream");
    assert!(streamed.contains("event: alarm\nid: 0\n"), "{streamed}");
    assert_eq!(serde_json::from_str::<Value>(data).unwrap(), alarm);

    let page = get_json(addr, "/alarms?agent=walker-1");
    assert_eq!(page["alarms"][0], alarm, "{page}");
    assert_eq!(get_json(addr, "/alarms?agent=nobody")["alarms"], json!([]));
    assert_eq!(http("GET", addr, "/alarms?since=yesterday", None).0, 400);
    let series =
        r#"envdrift_alarms_total{agent="walker-1",monitor="reward",detector="page-hinkley"}"#;
    wait_until("the alarm metric", || {
        metric(addr, series).is_some_and(|v| v >= 1.0)
    });
    let steps = r#"envdrift_steps_total{agent="walker-1",monitor="reward"}"#;
    wait_until("all steps scored", || metric(addr, steps) == Some(500.0));
    let agents = get_json(addr, "/agents");
    let m = &agents["agents"][0]["monitors"][0];
    assert_eq!(agents["agents"][0]["agent"], "walker-1");
    assert_eq!(m["steps"], 500);
    assert!(m["alarms"].as_u64().unwrap() >= 1);
    assert_eq!(metric(addr, "envdrift_active_agents"), Some(1.0));
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_counted_by_reason_and_the_healthy_steps_around_it_are_scored() {
    // Every agent's keys, not only the monitors' (`walker-*`): so a bad name and a name no
    // monitor watches arrive, to be counted.
    let r = running_with("\n[bus]\nagents = [\"*\"]\n").await;
    let addr = r.addr;
    let mut agent = Agent::new(&r.session, "walker-1").await;
    // Bad input of every kind, interleaved with a healthy stream.
    agent.start();
    for i in 0..100 {
        agent.step(noise(i));
    }
    agent.state.put("{not json").wait().unwrap();
    agent
        .state
        .put(r#"{"t": 101, "obs": [NaN, 0], "reward": 0}"#)
        .wait()
        .unwrap();
    agent.put_state(json!({"t": 101, "obs": [1.0, 2.0, 3.0], "reward": 0.0}));
    agent.put_state(json!({"t": 100, "obs": [1.0, 2.0], "reward": 0.0}));
    agent.put_state(json!({"t": 50, "obs": [1.0, 2.0], "reward": 0.0}));
    agent.put_action(json!({"t": 3, "action": [0.0]}));
    agent.put_action(json!({"t": "x", "action": [0.0]}));
    r.session
        .put("envdrift/bad name/state", "{}")
        .wait()
        .unwrap();
    r.session
        .put(
            "envdrift/stranger/state",
            r#"{"t":0,"obs":[1],"episode_start":true}"#,
        )
        .wait()
        .unwrap();
    for i in 100..300 {
        agent.step(noise(i));
    }
    let steps = r#"envdrift_steps_total{agent="walker-1",monitor="reward"}"#;
    wait_until("all steps scored", || metric(addr, steps) == Some(300.0));
    for (reason, n) in [
        ("malformed_json", 2.0),
        ("non_finite", 1.0),
        ("wrong_dimension", 1.0),
        ("duplicate_t", 1.0),
        ("out_of_order_t", 2.0),
        ("invalid_agent", 1.0),
        ("no_monitor", 1.0),
        ("malformed_binary", 0.0),
    ] {
        let s = format!("envdrift_rejected_messages_total{{reason=\"{reason}\"}}");
        assert_eq!(metric(addr, &s), Some(n), "{s}");
    }
    // Nothing is silent: /agents shows the agent's last rejection, and the agent no monitor
    // watches, with why.
    let agents = get_json(addr, "/agents");
    let walker = &agents["agents"][0];
    assert_eq!(walker["agent"], "walker-1");
    let last = &walker["last_rejection"];
    assert_eq!(last["reason"], "malformed_json", "{agents}");
    // Its seven: two malformed, one non-finite, one wrong size, one duplicate, two out of order.
    assert_eq!(last["rejected"], 7, "{agents}");
    assert!(
        last["detail"].as_str().is_some_and(|d| !d.is_empty()),
        "{agents}"
    );
    let unmonitored = &agents["unmonitored"];
    assert_eq!(unmonitored["agents"][0]["agent"], "stranger", "{agents}");
    assert_eq!(unmonitored["agents"][0]["reason"], "no_monitor");
    assert_eq!(unmonitored["agents"][0]["rejected"], 1);
    assert_eq!(unmonitored["messages_not_listed"], 0);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn binary_batches_are_scored_and_a_malformed_one_is_counted() {
    let r = running().await;
    let addr = r.addr;
    let fast = r
        .session
        .declare_publisher("envdrift/walker-2/step")
        .congestion_control(CongestionControl::Block)
        .encoding(Encoding::from(envdrift::wire::BINARY_STEPS_ENCODING))
        .await
        .unwrap();
    let deadline = Instant::now() + WAIT;
    while !fast.matching_status().await.unwrap().matching() {
        assert!(Instant::now() < deadline, "the daemon never subscribed");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let batch: Vec<Transition> = (0..64)
        .map(|i| Transition {
            obs: vec![0.0, 1.0],
            action: vec![0.5],
            reward: noise(i),
            next_obs: vec![0.1, 1.0],
            terminated: false,
            truncated: false,
            agent: None,
            t: Some(i),
            episode_start: false,
        })
        .collect();
    fast.put(encode_binary_steps(&batch).unwrap())
        .wait()
        .unwrap();
    fast.put(vec![1u8, 2, 3]).wait().unwrap();
    let steps = r#"envdrift_steps_total{agent="walker-2",monitor="reward"}"#;
    wait_until("binary steps scored", || metric(addr, steps) == Some(64.0));
    wait_until("malformed binary counted", || {
        metric(
            addr,
            r#"envdrift_rejected_messages_total{reason="malformed_binary"}"#,
        ) == Some(1.0)
    });
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restart_serves_the_logged_alarms() {
    let r = running().await;
    let mut agent = Agent::new(&r.session, "walker-1").await;
    healthy_then_drift(&mut agent, || {});
    // Every step processed, so no alarm is still on its way when the snapshot is taken.
    let steps = r#"envdrift_steps_total{agent="walker-1",monitor="reward"}"#;
    wait_until("all steps scored", || metric(r.addr, steps) == Some(500.0));
    let series =
        r#"envdrift_alarms_total{agent="walker-1",monitor="reward",detector="page-hinkley"}"#;
    wait_until("an alarm", || {
        metric(r.addr, series).is_some_and(|v| v >= 1.0)
    });
    // ... and every alarm raised through the writer (logged, then served).
    let raised = metric(r.addr, series).unwrap_or(0.0) as usize;
    wait_until("the alarms logged", || {
        get_json(r.addr, "/alarms")["alarms"]
            .as_array()
            .is_some_and(|a| a.len() == raised)
    });
    let alarms_before: Value = get_json(r.addr, "/alarms");
    let (dir, config) = (r.dir, r.config);
    r.session.close().await.unwrap();
    r.daemon.shutdown().await.unwrap();

    // The same alarms from the log, and the log holds exactly them and the one incident
    // record (firing) of the drift.
    let daemon = Daemon::start(config).await.unwrap();
    let alarms_after = get_json(daemon.http_addr(), "/alarms");
    assert_eq!(alarms_after["alarms"], alarms_before["alarms"]);
    assert!(!alarms_after["alarms"].as_array().unwrap().is_empty());
    let path = dir.path().join("alarms.jsonl");
    let logged = daemon::outlet::alarms::read_log(&path).unwrap();
    assert_eq!(
        logged.len(),
        alarms_before["alarms"].as_array().unwrap().len()
    );
    let log = std::fs::read_to_string(&path).unwrap();
    assert_eq!(log.lines().count(), logged.len() + 1);
    daemon.shutdown().await.unwrap();
}

/// `daemon::run`, the loop `envdrift serve` runs: it starts the daemon, applies a reload
/// (which, without a configuration file, fails and changes nothing) and stops on `Stop`, with
/// the alarm log created and the daemon's port released.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_applies_signals_and_stops_on_stop() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let config = parse(&config_text(zport, dir.path(), "", None), None);
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(Signal::Reload).await.unwrap();
    tx.send(Signal::Stop).await.unwrap();
    tokio::time::timeout(WAIT, daemon::run(config, rx))
        .await
        .expect("run did not stop")
        .unwrap();
    assert!(dir.path().join("alarms.jsonl").exists());
    // The Zenoh port is free again: a second daemon can take it.
    let config = parse(&config_text(zport, dir.path(), "", None), None);
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    drop(tx);
    tokio::time::timeout(WAIT, daemon::run(config, rx))
        .await
        .expect("run did not stop when its senders were gone")
        .unwrap();
}

/// A small GPAction model for agents with 2-D observations and 1-D actions: input
/// `(S_t, S_{t+1} - S_t)` (4-D), 3 inducing points.
fn reward_model(mu: f64) -> ModelSnapshot {
    ModelSnapshot {
        calibration: None,
        kind: MonitorKind::AvgReward { window: 5 },
        obs_dim: 2,
        action_dim: 1,
        gp: None,
        label_transform: None,
        score: envdrift::model::ScoreSettings::PAPER,
        reference: ReferenceStats {
            mu,
            sigma: 1.0,
            sigma_floor: 0.0,
            n: 0,
            sample: Vec::new(),
        },
        meta: TrainingMeta::default(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_swaps_a_model_and_keeps_the_old_one_when_the_new_one_is_bad() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("m.envdrift");
    reward_model(0.0).save(&model).unwrap();
    let token = "s3cret-token";
    gp_action_model()
        .save(&dir.path().join("gp.envdrift"))
        .unwrap();
    let extra = format!(
        "[[monitor]]\nname = \"file\"\nagents = [\"*\"]\nmodel = \"{}\"\ndetector = {{ kind = \"adwin\" }}\n\
         [[monitor]]\nname = \"gp\"\nagents = [\"walker-*\"]\nmodel = \"gp.envdrift\"\ndetector = {{ kind = \"page-hinkley\" }}\n",
        model.display()
    );
    let path = dir.path().join("envdrift.toml");
    let zport = free_port();
    std::fs::write(&path, config_text(zport, dir.path(), &extra, Some(token))).unwrap();
    let config = Config::load(&path).unwrap();
    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    let first_id = envdrift::monitor::LoadedModel::load(&model)
        .unwrap()
        .id
        .clone();
    let model_info = |id: &str| {
        format!("envdrift_model_info{{monitor=\"file\",model_id=\"{id}\",kind=\"avg-reward-5\"}}")
    };
    assert_eq!(metric(addr, &model_info(&first_id)), Some(1.0));

    // State-changing endpoints want the token.
    assert_eq!(http("POST", addr, "/reload", None).0, 401);
    assert_eq!(http("POST", addr, "/reload", Some("wrong-token")).0, 401);
    assert_eq!(
        http("POST", addr, "/agents/nobody/reset", Some(token)).0,
        404
    );

    // A retrained model replaces the old one.
    reward_model(1.0).save(&model).unwrap();
    let (status, body) = http("POST", addr, "/reload", Some(token));
    assert_eq!(status, 200, "{body}");
    let report: Value = serde_json::from_str(&body).unwrap();
    let file = report["monitors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["monitor"] == "file")
        .unwrap()
        .clone();
    assert_eq!(file["result"], "reloaded", "{report}");
    let second_id = file["model_id"].as_str().unwrap().to_string();
    assert_ne!(second_id, first_id);
    assert_eq!(file["previous_model_id"], first_id.as_str());
    let reward = report["monitors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["monitor"] == "reward")
        .unwrap()
        .clone();
    assert_eq!(reward["result"], "unchanged");
    assert_eq!(metric(addr, &model_info(&second_id)), Some(1.0));
    assert_eq!(metric(addr, &model_info(&first_id)), None);

    // A damaged model file is refused; the monitor keeps serving the model it has.
    std::fs::write(&model, b"ENVDRIFT but not really").unwrap();
    let report = daemon.control().reload().await;
    assert!(!report.ok);
    let file = report
        .monitors
        .iter()
        .find(|m| m.monitor == "file")
        .unwrap();
    assert_eq!(file.result, "failed");
    assert!(file.error.as_deref().unwrap().contains("model"), "{file:?}");
    assert_eq!(file.model_id.as_deref(), Some(second_id.as_str()));
    assert_eq!(metric(addr, &model_info(&second_id)), Some(1.0));
    assert_eq!(
        metric(addr, r#"envdrift_reloads_total{result="partial"}"#),
        Some(1.0)
    );
    // A broken configuration changes nothing.
    std::fs::write(&path, "[[monitor]]\nname = 3\n").unwrap();
    let (status, body) = http("POST", addr, "/reload", Some(token));
    assert_eq!(status, 422, "{body}");
    assert!(body.contains("name"), "{body}");

    // Agents on the swapped monitor keep being scored.
    let session = client(zport).await;
    let mut agent = Agent::new(&session, "walker-9").await;
    agent.start();
    for i in 0..20 {
        agent.step(noise(i));
    }
    let s = r#"envdrift_steps_total{agent="walker-9",monitor="file"}"#;
    wait_until("steps on the reloaded model", || {
        metric(addr, s) == Some(20.0)
    });
    let agents = get_json(addr, "/agents");
    let file = agents["agents"][0]["monitors"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["monitor"] == "file")
        .unwrap()
        .clone();
    assert_eq!(file["model_id"], second_id.as_str());
    let (status, _) = http("POST", addr, "/agents/walker-9/reset", Some(token));
    assert_eq!(status, 200);
    session.close().await.unwrap();
    daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_refuses_a_model_of_other_dimensions_and_keeps_the_running_one() {
    let dir = tempfile::tempdir().unwrap();
    let gp = dir.path().join("gp.envdrift");
    gp_action_model().save(&gp).unwrap();
    let extra = "[[monitor]]\nname = \"gp\"\nagents = [\"walker-*\"]\nmodel = \"gp.envdrift\"\n\
                 detector = { kind = \"page-hinkley\" }\n";
    let path = dir.path().join("envdrift.toml");
    std::fs::write(&path, config_text(free_port(), dir.path(), extra, None)).unwrap();
    let daemon = Daemon::start(Config::load(&path).unwrap()).await.unwrap();
    let running = envdrift::monitor::LoadedModel::load(&gp)
        .unwrap()
        .id
        .clone();
    let gp_report = |r: &daemon::ReloadReport| {
        r.monitors
            .iter()
            .find(|m| m.monitor == "gp")
            .cloned()
            .unwrap()
    };

    // Observations of 3 where the agents send 2: every step would be rejected. Refused.
    envdrift::model::synthetic_snapshot(MonitorKind::GpAction, 3, 1, 4, 1)
        .unwrap()
        .save(&gp)
        .unwrap();
    let report = daemon.control().reload().await;
    assert!(!report.ok, "{report:?}");
    let m = gp_report(&report);
    assert_eq!(m.result, "failed");
    let error = m.error.unwrap();
    assert!(
        error.contains("observations of 3") && error.contains("send 2 and 1"),
        "{error}"
    );
    assert_eq!(m.model_id.as_deref(), Some(running.as_str()));
    let info =
        format!("envdrift_model_info{{monitor=\"gp\",model_id=\"{running}\",kind=\"gp-action\"}}");
    assert_eq!(metric(daemon.http_addr(), &info), Some(1.0));

    // A model of the same dimensions is swapped in as before.
    envdrift::model::synthetic_snapshot(MonitorKind::GpAction, 2, 1, 4, 7)
        .unwrap()
        .save(&gp)
        .unwrap();
    let report = daemon.control().reload().await;
    assert!(report.ok, "{report:?}");
    assert_eq!(gp_report(&report).result, "reloaded");
    daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_notifies_systemd_alarms_and_stops_gracefully_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let hport = free_port();
    let text = config_text(zport, dir.path(), "", None).replace(
        "listen = \"127.0.0.1:0\"",
        &format!("listen = \"127.0.0.1:{hport}\""),
    );
    let path: PathBuf = dir.path().join("envdrift.toml");
    std::fs::write(&path, text).unwrap();
    let notify_path = dir.path().join("notify.sock");
    let notify = std::os::unix::net::UnixDatagram::bind(&notify_path).unwrap();
    notify.set_read_timeout(Some(WAIT)).unwrap();

    let check = std::process::Command::new(env!("CARGO_BIN_EXE_envdrift"))
        .args(["serve", "--check", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(check.status.success(), "{check:?}");

    let mut child = Child {
        child: std::process::Command::new(env!("CARGO_BIN_EXE_envdrift"))
            .args(["serve", "--config"])
            .arg(&path)
            .env("NOTIFY_SOCKET", &notify_path)
            .env("ENVDRIFT_LOG", "info")
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(dir.path().join("daemon.log")).unwrap())
            .spawn()
            .unwrap(),
    };
    let mut buf = [0u8; 4096];
    let n = notify.recv(&mut buf).expect("no READY=1 from the daemon");
    let msg = String::from_utf8_lossy(&buf[..n]).into_owned();
    assert!(msg.contains("READY=1"), "{msg}");
    let addr: SocketAddr = format!("127.0.0.1:{hport}").parse().unwrap();
    assert_eq!(http("GET", addr, "/readyz", None).0, 200);

    let session = client(zport).await;
    let alarms = session
        .declare_subscriber("envdrift/*/alarm")
        .await
        .unwrap();
    let mut agent = Agent::new(&session, "walker-1").await;
    agent.start();
    for i in 0..200 {
        agent.step(noise(i));
    }
    for i in 200..400 {
        agent.step(noise(i) - 3.0);
    }
    let sample = tokio::time::timeout(WAIT, alarms.recv_async())
        .await
        .expect("no alarm on Zenoh from the binary")
        .unwrap();
    let alarm: Value = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
    assert_eq!(alarm["agent"], "walker-1");
    session.close().await.unwrap();

    // SIGHUP re-reads the (unchanged) configuration and models.
    signal("HUP", child.child.id());
    wait_until("the SIGHUP reload", || {
        metric(addr, r#"envdrift_reloads_total{result="ok"}"#) == Some(1.0)
    });

    signal("TERM", child.child.id());
    let deadline = Instant::now() + WAIT;
    let status = loop {
        if let Some(s) = child.child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "the daemon ignored SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    let log = std::fs::read_to_string(dir.path().join("daemon.log")).unwrap();
    assert!(status.success(), "exit {status:?}\n{log}");
    let mut said = Vec::new();
    while let Ok(n) = notify.recv(&mut buf) {
        said.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        if said.last().is_some_and(|m| m.contains("STOPPING=1")) {
            break;
        }
    }
    assert!(said.iter().any(|m| m.contains("RELOADING=1")), "{said:?}");
    assert!(
        said.last().is_some_and(|m| m.contains("STOPPING=1")),
        "{said:?}"
    );
    let logged = std::fs::read_to_string(dir.path().join("alarms.jsonl")).unwrap();
    let first: Value = serde_json::from_str(logged.lines().next().unwrap()).unwrap();
    assert_eq!(first, alarm);
}

/// Counts heap bytes allocated minus freed, per thread, so one test can weigh what it builds.
struct Counting;

thread_local! {
    static NET_HEAP: std::cell::Cell<isize> = const { std::cell::Cell::new(0) };
    static ALLOCS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

// SAFETY: defers to the system allocator; only adds bookkeeping in a const thread-local.
unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { std::alloc::System.alloc(layout) };
        if !p.is_null() {
            let _ = NET_HEAP.try_with(|n| n.set(n.get() + layout.size() as isize));
            let _ = ALLOCS.try_with(|n| n.set(n.get() + 1));
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.dealloc(p, layout) };
        let _ = NET_HEAP.try_with(|n| n.set(n.get() - layout.size() as isize));
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn net_heap() -> isize {
    NET_HEAP.with(|n| n.get())
}

/// Issue 5's budget: under 16 KiB per agent beyond the shared models, with a GPAction and an
/// AveStepRew-100 monitor per agent, after every buffer has reached its working size.
#[test]
fn an_agent_costs_less_than_16_kib_beyond_the_shared_models() {
    use envdrift::daemon::engine::monitor_def;
    use envdrift::daemon::engine::{Engine, EngineLimits};
    use envdrift::daemon::metrics::Metrics;
    use envdrift::daemon::view::AgentsView;
    use std::sync::Arc;

    let dir = tempfile::tempdir().unwrap();
    gp_action_model()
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
    let defs = monitor_def::load_all(&config.monitors).unwrap();
    let (alarm_tx, alarm_rx) = std::sync::mpsc::sync_channel(1024);
    let drain = std::thread::spawn(move || alarm_rx.iter().count());
    let (metrics, _registry) = Metrics::new();
    let view = Arc::new(AgentsView::default());
    let agents = 1000;
    let mut engine = Engine::new(
        "envdrift".into(),
        defs,
        EngineLimits {
            max_agents: agents,
            ..EngineLimits::from_config(&config.limits)
        },
        metrics,
        Arc::clone(&view),
        alarm_tx,
    );
    let feed = |engine: &mut Engine, a: usize, t: u64| {
        let x = (t as f64 * 0.37 + a as f64).sin();
        let state = if t == 0 {
            format!(r#"{{"t":0,"obs":[{x},0.5],"episode_start":true}}"#)
        } else {
            format!(r#"{{"t":{t},"obs":[{x},0.5],"reward":{}}}"#, x * 0.1)
        };
        engine.handle(
            &format!("envdrift/agent-{a}/state"),
            false,
            state.as_bytes(),
        );
        let action = format!(r#"{{"t":{t},"action":[{}]}}"#, x * 0.2);
        engine.handle(
            &format!("envdrift/agent-{a}/action"),
            false,
            action.as_bytes(),
        );
    };
    // Warm up one agent so lazily built shared state (hash tables, log filters) is not
    // charged to the agents measured.
    for t in 0..150 {
        feed(&mut engine, 0, t);
    }
    let before = net_heap();
    for a in 1..agents {
        for t in 0..150 {
            feed(&mut engine, a, t);
        }
    }
    let per_agent = (net_heap() - before) as f64 / (agents - 1) as f64;
    println!("heap per agent (GPAction + AveStepRew-100): {per_agent:.0} bytes");
    assert_eq!(engine.agents(), agents);
    assert_eq!(view.len(), agents);
    assert!(per_agent < 16.0 * 1024.0, "{per_agent} bytes per agent");

    // Vectors of the wrong size are refused before anything is buffered: 100 warm agents each
    // sent a 50,000-value state and action keep none of it (issue 11: one such message used to
    // pin its size in the agent's buffers for good).
    let huge = vec!["0.5"; 50_000].join(",");
    let state = format!(r#"{{"t":150,"obs":[{huge}],"reward":0.0}}"#);
    let action = format!(r#"{{"t":150,"action":[{huge}]}}"#);
    let before = net_heap();
    for a in 1..101 {
        engine.handle(
            &format!("envdrift/agent-{a}/state"),
            false,
            state.as_bytes(),
        );
        engine.handle(
            &format!("envdrift/agent-{a}/action"),
            false,
            action.as_bytes(),
        );
    }
    let kept = (net_heap() - before) as f64 / 100.0;
    println!("heap kept per agent after a 50,000-value state and action: {kept:.0} bytes");
    assert!(kept < 1024.0, "{kept} bytes kept per agent");

    // The binary path allocates nothing per step once an agent is warm (decoding reuses a
    // scratch buffer; joining, scoring and metrics only touch what exists).
    let batch: Vec<Transition> = (0..100)
        .map(|t| Transition {
            obs: vec![(t as f64 * 0.1).sin(), 0.5],
            action: vec![0.1],
            reward: 0.0,
            next_obs: vec![(t as f64 * 0.1 + 0.1).sin(), 0.5],
            terminated: false,
            truncated: t == 99,
            agent: None,
            t: Some(t),
            episode_start: false,
        })
        .collect();
    let bytes = encode_binary_steps(&batch).unwrap();
    for _ in 0..20 {
        engine.handle("envdrift/agent-7/step", true, &bytes);
    }
    let before = ALLOCS.with(|n| n.get());
    for _ in 0..50 {
        engine.handle("envdrift/agent-7/step", true, &bytes);
    }
    let allocs = ALLOCS.with(|n| n.get()) - before;
    println!("allocations in 5000 binary steps on a warm agent: {allocs}");
    assert!(allocs <= 50, "{allocs} allocations in 5000 steps");
    drop(engine);
    drain.join().unwrap();
}
