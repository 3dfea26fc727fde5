//! Drift incidents end to end (issue 12): an in-process daemon on loopback, real Zenoh
//! sessions, the real HTTP server. One drift raises many alarms but one incident: firing once
//! on Zenoh, HTTP and SSE, its count the alarms', resolved once when the score is back to the
//! reference's behaviour, by the token-protected API, or when its agent is gone; an open
//! incident survives a restart. Checks counts and states, never a duration; waits are bounded.

#![cfg(feature = "daemon")]

mod common;

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::{Arc, Mutex};

use common::{
    WAIT, client, config_with_limits, free_port, get_json, http, metrics, parse, sum, wait_until,
};
use envdrift::daemon::{Config, Daemon};
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

const TOKEN: &str = "incident-secret";

/// AveStepRew over 10 rewards with mu 0, sigma 1, Page-Hinkley at river's threshold, no alarm
/// holdoff (so a drift raises an alarm each time the detector refills) and a short span of
/// 100 steps.
const MONITOR: &str = r#"
[[monitor]]
name = "reward"
agents = ["walker-*"]
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 50.0 }
options = { alarm_holdoff = 0 }
incidents = { resolve_after = 100, resolve_band = 0.5 }
"#;

/// Deterministic rewards around 0 with spread about 1.
fn noise(i: u64) -> f64 {
    ((i.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 3.4
}

/// A drift from step `start` that keeps growing (rewards 1 lower at once, 0.02 more each
/// step), so the detector, reset by each alarm, fires again and again while it lasts.
fn drift(start: u64) -> impl Fn(u64) -> f64 {
    move |t| noise(t) - 1.0 - 0.02 * t.saturating_sub(start) as f64
}

/// Payloads received on a key expression, in order.
type Received = Arc<Mutex<Vec<Value>>>;

struct Running {
    config: Config,
    daemon: Daemon,
    addr: SocketAddr,
    session: zenoh::Session,
    /// Payloads received on `envdrift/*/alarm` and `envdrift/*/incident`, in order.
    alarms: Received,
    incidents: Received,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
}

fn config(dir: &Path, zport: u16, limits: &str) -> Config {
    parse(
        &config_with_limits(zport, dir, limits, Some(TOKEN), MONITOR),
        None,
    )
}

async fn start(config: Config, zport: u16) -> Running {
    let daemon = Daemon::start(config.clone()).await.unwrap();
    let addr = daemon.http_addr();
    let session = client(zport).await;
    let alarms: Received = Arc::default();
    let incidents: Received = Arc::default();
    let mut subs = Vec::new();
    for (key, into) in [
        ("envdrift/*/alarm", Arc::clone(&alarms)),
        ("envdrift/*/incident", Arc::clone(&incidents)),
    ] {
        let sub = session
            .declare_subscriber(key)
            .callback(move |s| {
                let v = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
                into.lock().unwrap().push(v);
            })
            .await
            .unwrap();
        subs.push(sub);
    }
    Running {
        config,
        daemon,
        addr,
        session,
        alarms,
        incidents,
        _subs: subs,
    }
}

impl Running {
    async fn stop(self) -> Config {
        self.session.close().await.unwrap();
        self.daemon.shutdown().await.unwrap();
        self.config
    }

    async fn publisher(&self, agent: &str) -> zenoh::pubsub::Publisher<'static> {
        let p = self
            .session
            .declare_publisher(format!("envdrift/{agent}/step"))
            .congestion_control(CongestionControl::Block)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .unwrap();
        wait_until("the daemon subscribes", || {
            p.matching_status().wait().unwrap().matching()
        });
        p
    }

    fn metric(&self, family: &str, labels: &str) -> f64 {
        sum(&metrics(self.addr), family, labels)
    }

    fn steps(&self, agent: &str) -> f64 {
        self.metric("envdrift_steps_total", &format!("agent=\"{agent}\""))
    }

    fn alarms_total(&self, agent: &str) -> f64 {
        self.metric("envdrift_alarms_total", &format!("agent=\"{agent}\""))
    }

    fn zenoh_alarms(&self) -> Vec<Value> {
        self.alarms.lock().unwrap().clone()
    }

    fn zenoh_incidents(&self) -> Vec<Value> {
        self.incidents.lock().unwrap().clone()
    }

    fn incidents(&self, query: &str) -> Vec<Value> {
        get_json(self.addr, &format!("/incidents{query}"))["incidents"]
            .as_array()
            .unwrap()
            .clone()
    }

    /// Every step sent scored and every alarm raised through the writer (logged, published).
    fn settle(&self, agent: &str, steps: u64) {
        wait_until("every step scored", || self.steps(agent) == steps as f64);
        wait_until("every alarm published", || {
            self.zenoh_alarms().len() as f64 == self.alarms_total(agent)
        });
    }
}

/// Publishes steps `from..to` of `agent`, the reward given by `reward(t)`.
fn send(p: &zenoh::pubsub::Publisher<'_>, from: u64, to: u64, reward: impl Fn(u64) -> f64) {
    for t in from..to {
        let x = (t as f64 * 0.01).sin();
        let s = json!({"obs": [x, 0.5], "action": [0.1], "reward": reward(t),
            "next_obs": [x + 0.01, 0.5], "t": t});
        p.put(s.to_string()).wait().unwrap();
    }
}

/// A server-sent-event stream, read in a thread until it holds `n` complete events named
/// `name`; returns everything read.
fn sse(
    addr: SocketAddr,
    path: &str,
    name: &'static str,
    n: usize,
) -> std::thread::JoinHandle<String> {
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
        let k = s.read(&mut buf).unwrap();
        assert!(k > 0, "stream closed before its head");
        raw.extend_from_slice(&buf[..k]);
    }
    assert!(String::from_utf8_lossy(&raw).starts_with("HTTP/1.1 200"));
    std::thread::spawn(move || {
        loop {
            let text = String::from_utf8_lossy(&raw).into_owned();
            let complete = text
                .split("\n\n")
                .filter(|block| block.contains(&format!("event: {name}\n")))
                .count();
            // The last block is complete only when followed by a blank line.
            let complete = if text.ends_with("\n\n") {
                complete
            } else {
                complete.saturating_sub(usize::from(
                    text.rsplit("\n\n").next().is_some_and(|b| b.contains(name)),
                ))
            };
            if complete >= n {
                return text;
            }
            let k = s.read(&mut buf).unwrap();
            assert!(k > 0, "stream closed before {n} {name} events");
            raw.extend_from_slice(&buf[..k]);
        }
    })
}

/// The `data:` of every event named `name` in an SSE text, with its id.
fn events(text: &str, name: &str) -> Vec<(u64, Value)> {
    text.split("\n\n")
        .filter(|b| b.contains(&format!("event: {name}\n")))
        .filter_map(|b| {
            let id = b
                .lines()
                .find_map(|l| l.strip_prefix("id: "))?
                .parse()
                .ok()?;
            let data = b.lines().find_map(|l| l.strip_prefix("data: "))?;
            Some((id, serde_json::from_str(data).ok()?))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_drift_is_one_incident_counted_then_resolved_by_the_score() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let r = start(config(dir.path(), zport, "max_agents = 4"), zport).await;
    let p = r.publisher("walker-1").await;
    let incident_sse = sse(r.addr, "/alarms/stream?agent=walker-1", "incident", 2);
    let detections_sse = sse(r.addr, "/alarms/stream?detections=true", "incident", 1);

    // 300 healthy steps, 300 drifting.
    send(&p, 0, 300, noise);
    send(&p, 300, 600, drift(300));
    r.settle("walker-1", 600);
    let alarms = r.zenoh_alarms();
    assert!(
        alarms.len() >= 3,
        "the drift should raise several alarms: {alarms:?}"
    );
    let firing = r.incidents("?state=firing");
    assert_eq!(firing.len(), 1, "{firing:?}");
    let id = firing[0]["id"].as_u64().unwrap();
    assert_eq!(firing[0]["count"], json!(alarms.len()));
    assert!(
        alarms.iter().all(|a| a["incident"] == json!(id)),
        "{alarms:?}"
    );
    wait_until("the firing incident on Zenoh", || {
        !r.zenoh_incidents().is_empty()
    });
    assert_eq!(r.zenoh_incidents().len(), 1);
    let z = &r.zenoh_incidents()[0];
    assert_eq!(
        (z["state"].as_str(), z["id"].as_u64()),
        (Some("firing"), Some(id))
    );
    assert_eq!(
        (z["agent"].as_str(), z["monitor"].as_str()),
        (Some("walker-1"), Some("reward"))
    );
    assert_eq!(
        (z["kind"].as_str(), z["detector"].as_str()),
        (Some("avg-reward-10"), Some("page-hinkley"))
    );
    assert_eq!(z["count"], 1);
    assert_eq!(z["first_step"], alarms[0]["step"]);
    assert_eq!(z["first_score"], alarms[0]["score"]);
    assert_eq!(z["model_id"], alarms[0]["model_id"]);
    assert!(z["resolved"].is_null() && z["how"].is_null(), "{z}");
    assert_eq!(
        r.metric("envdrift_open_incidents", "monitor=\"reward\""),
        1.0
    );
    assert_eq!(
        r.metric("envdrift_incidents_opened_total", "monitor=\"reward\""),
        1.0
    );

    // Back to the reference: resolved once, after at least a span.
    send(&p, 600, 1000, noise);
    r.settle("walker-1", 1000);
    wait_until("the incident resolved", || r.zenoh_incidents().len() == 2);
    let all = r.zenoh_alarms();
    let resolved = &r.zenoh_incidents()[1];
    assert_eq!(
        (resolved["state"].as_str(), resolved["how"].as_str()),
        (Some("resolved"), Some("score"))
    );
    assert_eq!(resolved["id"], json!(id));
    assert_eq!(
        resolved["count"],
        json!(all.len()),
        "its count is the alarms'"
    );
    assert_eq!(all.len() as f64, r.alarms_total("walker-1"));
    assert!(all.iter().all(|a| a["incident"] == json!(id)));
    assert_eq!(resolved["last_step"], all.last().unwrap()["step"]);
    let (first, last) = (
        resolved["first_step"].as_u64().unwrap(),
        resolved["last_step"].as_u64().unwrap(),
    );
    let steps = resolved["duration_steps"].as_u64().unwrap();
    assert!(steps >= last - first + 100, "{resolved}");
    assert!(first + steps <= 1000, "{resolved}");
    assert!(resolved["duration_ms"].as_u64().is_some() && resolved["resolved"].is_string());
    assert!(r.incidents("?state=firing").is_empty());
    let served = r.incidents("?agent=walker-1");
    assert_eq!(served.len(), 1);
    assert_eq!(&served[0], resolved);
    assert_eq!(&get_json(r.addr, &format!("/incidents/{id}")), resolved);
    assert!(r.incidents("?agent=nobody").is_empty());
    assert_eq!(http("GET", r.addr, "/incidents?state=open", None).0, 400);
    assert_eq!(http("GET", r.addr, "/incidents/999", None).0, 404);
    assert_eq!(
        r.metric("envdrift_open_incidents", "monitor=\"reward\""),
        0.0
    );
    assert_eq!(
        r.metric("envdrift_incidents_opened_total", "monitor=\"reward\""),
        1.0
    );
    assert_eq!(
        r.metric("envdrift_incidents_resolved_total", "how=\"score\""),
        1.0
    );
    assert_eq!(
        r.metric("envdrift_incidents_resolved_total", "how=\"api\""),
        0.0
    );

    // SSE: by default the two incident events and no alarm; ids are log positions.
    let text = incident_sse.join().unwrap();
    assert!(!text.contains("event: alarm"), "{text}");
    let seen = events(&text, "incident");
    assert_eq!(seen.len(), 2, "{text}");
    assert_eq!(seen[0].1, r.zenoh_incidents()[0]);
    assert_eq!(&seen[1].1, resolved);
    assert_eq!(seen[1].0, resolved["seq"].as_u64().unwrap());
    // With detections=true the alarms come too, before the incident the first one opened.
    let text = detections_sse.join().unwrap();
    let (a, i) = (events(&text, "alarm"), events(&text, "incident"));
    assert_eq!(a[0].1, all[0]);
    assert_eq!(a[0].0 + 1, i[0].0, "{text}");
    // The log holds every alarm and both incident records.
    let log = std::fs::read_to_string(dir.path().join("alarms.jsonl")).unwrap();
    assert_eq!(log.lines().count(), all.len() + 2);
    assert_eq!(
        envdrift::daemon::outlet::alarms::read_log(&dir.path().join("alarms.jsonl"))
            .unwrap()
            .len(),
        all.len()
    );
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_open_incident_survives_a_restart_and_the_api_resolves_it_with_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let r = start(config(dir.path(), zport, "max_agents = 4"), zport).await;
    let p = r.publisher("walker-2").await;
    send(&p, 0, 300, noise);
    send(&p, 300, 500, drift(300));
    r.settle("walker-2", 500);
    let before = r.incidents("?state=firing");
    assert_eq!(before.len(), 1);
    let id = before[0]["id"].as_u64().unwrap();
    let count = before[0]["count"].as_u64().unwrap();
    assert_eq!(count as usize, r.zenoh_alarms().len());
    drop(p);
    let config = r.stop().await;

    // Rebuilt from the log: still firing, same id and count, counted in the gauge.
    let r = start(config, zport).await;
    let after = r.incidents("");
    assert_eq!(after, before);
    assert_eq!(
        r.metric("envdrift_open_incidents", "monitor=\"reward\""),
        1.0
    );
    // The drift goes on: its alarms are counted into the same incident, none is opened.
    let p = r.publisher("walker-2").await;
    send(&p, 500, 800, drift(300));
    r.settle("walker-2", 300);
    let more = r.zenoh_alarms();
    assert!(!more.is_empty());
    assert!(more.iter().all(|a| a["incident"] == json!(id)), "{more:?}");
    let now = r.incidents("");
    assert_eq!(now.len(), 1);
    assert_eq!(now[0]["count"], json!(count + more.len() as u64));
    assert_eq!(
        r.metric("envdrift_incidents_opened_total", "monitor=\"reward\""),
        0.0
    );

    // The API: refused without the token or with a wrong one, then resolves it once.
    let path = format!("/incidents/{id}/resolve");
    assert_eq!(http("POST", r.addr, &path, None).0, 401);
    assert_eq!(http("POST", r.addr, &path, Some("wrong-token")).0, 401);
    assert_eq!(r.incidents("?state=firing").len(), 1);
    let (status, body) = http("POST", r.addr, &path, Some(TOKEN));
    assert_eq!(status, 200, "{body}");
    let resolved: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(
        (resolved["state"].as_str(), resolved["how"].as_str()),
        (Some("resolved"), Some("api"))
    );
    assert_eq!(resolved["count"], now[0]["count"]);
    wait_until("the resolution published", || {
        r.zenoh_incidents().len() == 1
    });
    let z = &r.zenoh_incidents()[0];
    assert_eq!(
        (z["id"].as_u64(), z["how"].as_str()),
        (Some(id), Some("api"))
    );
    wait_until("the resolution served", || {
        r.incidents("?state=firing").is_empty()
    });
    assert_eq!(http("POST", r.addr, &path, Some(TOKEN)).0, 409);
    assert_eq!(
        http("POST", r.addr, "/incidents/12345/resolve", Some(TOKEN)).0,
        404
    );
    assert_eq!(
        r.metric("envdrift_open_incidents", "monitor=\"reward\""),
        0.0
    );
    assert_eq!(
        r.metric("envdrift_incidents_resolved_total", "how=\"api\""),
        1.0
    );
    // A new drift after it is a new incident, numbered after it.
    send(&p, 800, 1000, noise);
    send(&p, 1000, 1200, drift(1000));
    r.settle("walker-2", 700);
    let firing = r.incidents("?state=firing");
    assert_eq!(firing.len(), 1);
    assert!(firing[0]["id"].as_u64().unwrap() > id);
    r.stop().await;
}

/// An open incident whose agent does not come back after a restart is resolved as `gone`
/// once `agent_idle_timeout` has passed, rather than left firing for ever (the engine's tests
/// cover an agent evicted while running).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_incident_of_an_agent_that_does_not_come_back_is_resolved_as_gone() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let r = start(config(dir.path(), zport, "max_agents = 4"), zport).await;
    let p = r.publisher("walker-3").await;
    send(&p, 0, 300, noise);
    send(&p, 300, 500, drift(300));
    r.settle("walker-3", 500);
    let open = r.incidents("?state=firing");
    assert_eq!(open.len(), 1);
    drop(p);
    r.stop().await;

    let short = config(
        dir.path(),
        zport,
        "max_agents = 4\nagent_idle_timeout = \"1s\"",
    );
    let r = start(short, zport).await;
    wait_until("the incident resolved as gone", || {
        r.incidents("?state=resolved").len() == 1
    });
    let gone = &r.incidents("")[0];
    assert_eq!(
        (gone["id"].as_u64(), gone["how"].as_str()),
        (open[0]["id"].as_u64(), Some("gone"))
    );
    assert_eq!(gone["count"], open[0]["count"]);
    assert_eq!(
        r.metric("envdrift_incidents_resolved_total", "how=\"gone\""),
        1.0
    );
    assert_eq!(
        r.metric("envdrift_open_incidents", "monitor=\"reward\""),
        0.0
    );
    r.stop().await;
}
