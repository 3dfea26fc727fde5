//! The daemon's intake under hostile and unlucky input (issue 11, items 1, 2, 4, 5 and 6): an
//! in-process daemon on loopback, real Zenoh sessions, the real HTTP server. Every test checks
//! counts and states, never a duration; waits are bounded and generous.

#![cfg(feature = "daemon")]

mod common;

use std::net::SocketAddr;
use std::path::Path;

use common::{
    client, config_with_limits, free_port, get_json, gp_action_model, metric, metrics, parse, sum,
    wait_until,
};
use envdrift::daemon::Daemon;
use envdrift::data::Transition;
use envdrift::wire::encode_binary_steps;
use serde_json::json;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

const REWARD: &str = r#"
[[monitor]]
name = "reward"
agents = ["walker-*"]
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley" }
"#;

struct Running {
    _dir: tempfile::TempDir,
    zport: u16,
    daemon: Daemon,
    addr: SocketAddr,
    session: zenoh::Session,
}

/// A daemon with the given `[limits]` body and monitors (`{dir}` in them is the temp dir).
async fn start(limits: &str, monitors: &str, prepare: impl FnOnce(&Path)) -> Running {
    let dir = tempfile::tempdir().unwrap();
    prepare(dir.path());
    let zport = free_port();
    let monitors = monitors.replace("{dir}", &dir.path().display().to_string());
    let config = parse(
        &config_with_limits(zport, dir.path(), limits, None, &monitors),
        None,
    );
    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    Running {
        _dir: dir,
        zport,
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

    /// A publisher on `<prefix>/<agent>/<topic>` that blocks rather than drops, once the
    /// daemon's subscriber matches it.
    async fn publisher(&self, key: &str) -> zenoh::pubsub::Publisher<'static> {
        let p = self
            .session
            .declare_publisher(key.to_string())
            .congestion_control(CongestionControl::Block)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .unwrap();
        wait_until("the daemon subscribes", || {
            p.matching_status().wait().unwrap().matching()
        });
        p
    }

    fn rejected(&self, reason: &str) -> f64 {
        sum(
            &metrics(self.addr),
            "envdrift_rejected_messages_total",
            &format!("reason=\"{reason}\""),
        )
    }

    fn steps(&self, agent: &str) -> f64 {
        sum(
            &metrics(self.addr),
            "envdrift_steps_total",
            &format!("agent=\"{agent}\""),
        )
    }

    fn agents(&self) -> Vec<String> {
        get_json(self.addr, "/agents")["agents"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["agent"].as_str().unwrap().to_string())
            .collect()
    }
}

fn step(t: u64, episode_start: bool) -> serde_json::Value {
    let x = (t as f64 * 0.3).sin();
    let mut s = json!({"obs": [x, 0.5], "action": [0.1], "reward": x * 0.1,
        "next_obs": [x + 0.01, 0.5], "t": t});
    if episode_start {
        s["episode_start"] = json!(true);
    }
    s
}

/// Item 1: a message over `max_message_bytes` is refused before it is queued, and a vector
/// that does not fit the model is refused before it is buffered; neither takes a slot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_messages_and_wrong_sizes_are_refused_before_anything_is_kept() {
    let monitors = r#"
[[monitor]]
name = "gp"
agents = ["robot-*"]
model = "{dir}/gp.envdrift"
detector = { kind = "adwin" }
"#;
    let r = start("max_agents = 4", monitors, |d| {
        gp_action_model().save(&d.join("gp.envdrift")).unwrap()
    })
    .await;
    // 2.5 million values (about 10 MB of JSON), as the tester sent: counted, never queued.
    let huge = vec!["0.5"; 2_500_000].join(",");
    let state = r.publisher("envdrift/robot-big/state").await;
    state
        .put(format!(r#"{{"t":0,"obs":[{huge}],"episode_start":true}}"#))
        .await
        .unwrap();
    // Just over the limit.
    let over = vec!["0.5"; 270_000].join(",");
    state
        .put(format!(r#"{{"t":0,"obs":[{over}],"episode_start":true}}"#))
        .await
        .unwrap();
    wait_until("two too_large", || r.rejected("too_large") == 2.0);
    // Under the limit but not the model's size (it takes 2 observations and 1 action).
    let wrong = r.publisher("envdrift/robot-wrong/state").await;
    wrong
        .put(r#"{"t":0,"obs":[1,2,3,4,5],"episode_start":true}"#)
        .await
        .unwrap();
    let action = r.publisher("envdrift/robot-wrong/action").await;
    action.put(r#"{"t":0,"action":[1,2]}"#).await.unwrap();
    wait_until("two wrong_dimension", || {
        r.rejected("wrong_dimension") == 2.0
    });
    assert!(r.agents().is_empty(), "{:?}", r.agents());
    // A real agent of the model's sizes is scored.
    let steps = r.publisher("envdrift/robot-ok/step").await;
    for t in 0..50 {
        steps.put(step(t, t == 0).to_string()).await.unwrap();
    }
    wait_until("50 steps scored", || r.steps("robot-ok") == 50.0);
    assert_eq!(r.agents(), ["robot-ok"]);
    r.stop().await;
}

/// Item 2: junk under many names takes no slot, so a real agent is never locked out; an idle
/// agent is evicted with its metric series and its slot goes to the next.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn junk_takes_no_slot_and_idle_agents_make_room() {
    let r = start(
        "max_agents = 2\nagent_idle_timeout = \"2s\"",
        REWARD,
        |_| {},
    )
    .await;
    for i in 0..60 {
        let p = r.publisher(&format!("envdrift/walker-junk{i}/step")).await;
        p.put("{\"obs\": [1, 2").await.unwrap();
    }
    wait_until("60 malformed", || r.rejected("malformed_json") == 60.0);
    assert!(r.agents().is_empty());
    let a = r.publisher("envdrift/walker-a/step").await;
    let b = r.publisher("envdrift/walker-b/step").await;
    for t in 0..100 {
        a.put(step(t, t == 0).to_string()).await.unwrap();
        b.put(step(t, t == 0).to_string()).await.unwrap();
    }
    wait_until("both scored", || {
        r.steps("walker-a") == 100.0 && r.steps("walker-b") == 100.0
    });
    assert_eq!(r.rejected("unknown_agent_limit"), 0.0);
    // Both slots are taken: a third agent waits...
    let c = r.publisher("envdrift/walker-c/step").await;
    c.put(step(0, true).to_string()).await.unwrap();
    wait_until("walker-c refused", || {
        r.rejected("unknown_agent_limit") == 1.0
    });
    // ...until b falls silent: a keeps sending, b is evicted with its series, c gets in.
    let mut t = 100;
    wait_until("walker-b evicted", || {
        a.put(step(t, false).to_string()).wait().unwrap();
        t += 1;
        !r.agents().contains(&"walker-b".to_string())
    });
    let text = metrics(r.addr);
    assert!(
        !text.contains("agent=\"walker-b\""),
        "b's series went with it"
    );
    assert!(text.contains("envdrift_evicted_agents_total 1"), "{text}");
    for t in 1..20 {
        c.put(step(t, false).to_string()).await.unwrap();
    }
    wait_until("walker-c scored", || r.steps("walker-c") == 19.0);
    assert!(r.agents().contains(&"walker-a".to_string()));
    r.stop().await;
}

/// Item 4: a step publisher that restarts under the same name and counts `t` from 0 again is
/// a new run when its first step says `episode_start`, in JSON and in the binary batch.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_publisher_is_scored_at_once() {
    let r = start("max_agents = 4", REWARD, |_| {}).await;
    for run in 0..2 {
        // A new session each run, as a restarted process has.
        let session = client(r.zport).await;
        let p = session
            .declare_publisher("envdrift/walker-1/step")
            .congestion_control(CongestionControl::Block)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .unwrap();
        wait_until("matched", || p.matching_status().wait().unwrap().matching());
        for t in 0..100 {
            p.put(step(t, t == 0).to_string()).await.unwrap();
        }
        wait_until("the run scored", || {
            r.steps("walker-1") == 100.0 * f64::from(run + 1)
        });
        session.close().await.unwrap();
    }
    // Binary: the flag is bit 2 of a record's flags.
    let steps: Vec<Transition> = (0..100)
        .map(|t| Transition {
            obs: vec![0.1 * t as f64, 0.5],
            action: vec![0.1],
            reward: 0.0,
            next_obs: vec![0.1 * t as f64 + 0.1, 0.5],
            terminated: false,
            truncated: false,
            agent: None,
            t: Some(t),
            episode_start: t == 0,
        })
        .collect();
    let bin = r
        .session
        .declare_publisher("envdrift/walker-1/step")
        .congestion_control(CongestionControl::Block)
        .encoding(Encoding::from(envdrift::wire::BINARY_STEPS_ENCODING))
        .await
        .unwrap();
    bin.put(encode_binary_steps(&steps).unwrap()).await.unwrap();
    wait_until("the binary run scored", || r.steps("walker-1") == 300.0);
    let text = metrics(r.addr);
    assert!(
        text.contains("envdrift_publisher_restarts_total 2"),
        "{text}"
    );
    assert_eq!(
        r.rejected("out_of_order_t") + r.rejected("duplicate_t"),
        0.0
    );
    r.stop().await;
}

/// Item 6: a key under the prefix that is not ours is counted; alarms are not.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_keys_are_counted_and_alarms_are_not() {
    let r = start("max_agents = 4", REWARD, |_| {}).await;
    for key in [
        "envdrift/walker-1/telemetry",
        "envdrift/walker-1/state/extra",
        "envdrift/walker-1",
    ] {
        let p = r.publisher(key).await;
        p.put("{}").await.unwrap();
    }
    let alarm = r.publisher("envdrift/walker-1/alarm").await;
    alarm.put("{}").await.unwrap();
    wait_until("three unknown keys", || r.rejected("unknown_key") == 3.0);
    // A step after them is processed, so the alarm went by uncounted.
    let p = r.publisher("envdrift/walker-1/step").await;
    p.put(step(0, true).to_string()).await.unwrap();
    wait_until("the step", || r.steps("walker-1") == 1.0);
    let text = metrics(r.addr);
    let total = sum(&text, "envdrift_rejected_messages_total", "");
    assert_eq!(total, 3.0, "{text}");
    r.stop().await;
}

/// Item 5: the ingest queue is bounded by bytes; under a flood of large batches it sheds
/// whole messages, counts each, and every step sent is either scored or in a shed message.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ingest_queue_sheds_whole_messages_by_bytes_and_counts_them() {
    // Three KSWIN monitors per agent make a batch far slower to score than to send.
    let monitors: String = (0..3)
        .map(|i| {
            format!(
                "[[monitor]]\nname = \"r{i}\"\nagents = [\"walker-*\"]\navg_reward = {{ window = 1, mu = 0.0, sigma = 1.0 }}\ndetector = {{ kind = \"kswin\" }}\n"
            )
        })
        .collect();
    let r = start(
        "max_agents = 4\nmax_message_bytes = 65536\ningest_queue_bytes = 131072",
        &monitors,
        |_| {},
    )
    .await;
    let per_batch = 1000u64;
    let batches = 400u64;
    let p = r
        .session
        .declare_publisher("envdrift/walker-1/step")
        .congestion_control(CongestionControl::Block)
        .encoding(Encoding::from(envdrift::wire::BINARY_STEPS_ENCODING))
        .await
        .unwrap();
    wait_until("matched", || p.matching_status().wait().unwrap().matching());
    for b in 0..batches {
        let steps: Vec<Transition> = (0..per_batch)
            .map(|i| {
                let t = b * per_batch + i;
                Transition {
                    obs: vec![0.5],
                    action: vec![0.1],
                    reward: (t as f64 * 0.7).sin(),
                    next_obs: vec![0.5],
                    terminated: false,
                    truncated: false,
                    agent: None,
                    t: Some(t),
                    episode_start: t == 0,
                }
            })
            .collect();
        let bytes = encode_binary_steps(&steps).unwrap();
        assert!(bytes.len() <= 65536);
        p.put(bytes).await.unwrap();
    }
    let dropped = || {
        sum(
            &metrics(r.addr),
            "envdrift_dropped_messages_total",
            "queue=\"ingest\"",
        )
    };
    // Every batch is either scored (3 monitors each) or shed whole.
    wait_until("every batch accounted for", || {
        let scored = r.steps("walker-1") / 3.0;
        scored + dropped() * per_batch as f64 == (batches * per_batch) as f64
    });
    assert!(dropped() > 0.0, "a flood 100x faster than scoring sheds");
    assert!(r.steps("walker-1") > 0.0);
    let queued = metric(r.addr, "envdrift_ingest_queue_bytes ").unwrap();
    assert!(queued <= 131072.0, "{queued}");
    r.stop().await;
}
