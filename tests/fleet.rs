//! A fleet behind a real Zenoh router on loopback (issue 12): the router in process (the zenoh
//! crate in router mode, as `envdrift router` runs it), three `envdrift serve` processes in
//! client mode joined in one fleet, 30 agents and one alarm subscriber attached to the router.
//! Counts and states only; every wait is bounded and generous.

#![cfg(feature = "daemon")]

mod common;

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::path::Path;

use common::{Child, free_port, get_json, metrics, wait_until};
use envdrift::daemon::ingest::bus;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

const AGENTS: usize = 30;

struct Member {
    name: String,
    http: SocketAddr,
    child: Option<Child>,
}

fn spawn(dir: &Path, rport: u16, name: &str, hport: u16) -> Child {
    let config = format!(
        r#"
[zenoh]
mode = "client"
listen = []
connect = ["tcp/127.0.0.1:{rport}"]

[http]
listen = "127.0.0.1:{hport}"

[alarms]
log = "{dir}/alarms-{name}.jsonl"

[fleet]
name = "test"
member = "{name}"

[[monitor]]
name = "reward"
agents = ["walker-*"]
avg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "page-hinkley" }}
"#,
        dir = dir.display()
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, config).unwrap();
    Child {
        child: std::process::Command::new(env!("CARGO_BIN_EXE_envdrift"))
            .args(["serve", "--config"])
            .arg(&path)
            .env("ENVDRIFT_LOG", "info,zenoh=warn")
            .stdout(std::process::Stdio::null())
            .stderr(
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(dir.join(format!("{name}.log")))
                    .unwrap(),
            )
            .spawn()
            .unwrap(),
    }
}

/// A client session attached only to the router on `rport` (no scouting).
async fn router_client(rport: u16) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{rport}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(c).await.unwrap()
}

fn ready(addr: SocketAddr) -> bool {
    std::net::TcpStream::connect(addr).is_ok()
        && common::http("GET", addr, "/readyz", None).0 == 200
}

fn fleet_members(addr: SocketAddr) -> Vec<String> {
    get_json(addr, "/fleet")["members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap().to_string())
        .collect()
}

/// Steps scored per agent on one daemon, from its /metrics.
fn steps_by_agent(addr: SocketAddr) -> HashMap<String, u64> {
    let mut out = HashMap::new();
    for l in metrics(addr).lines() {
        let Some(rest) = l.strip_prefix("envdrift_steps_total{") else {
            continue;
        };
        let agent = rest
            .split("agent=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap()
            .to_string();
        let n: f64 = l.rsplit(' ').next().unwrap().parse().unwrap();
        out.insert(agent, n as u64);
    }
    out
}

/// Per agent: the daemons that have a series for it and the fleet's total.
fn fleet_steps(members: &[&Member]) -> BTreeMap<String, (Vec<String>, u64)> {
    let mut out: BTreeMap<String, (Vec<String>, u64)> = BTreeMap::new();
    for m in members {
        for (agent, n) in steps_by_agent(m.http) {
            let e = out.entry(agent).or_default();
            e.0.push(m.name.clone());
            e.1 += n;
        }
    }
    out
}

fn noise(i: u64) -> f64 {
    ((i.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 3.4
}

struct Agents {
    pubs: Vec<zenoh::pubsub::Publisher<'static>>,
    t: Vec<u64>,
}

impl Agents {
    /// `n` steps for every agent, rewards shifted by `shift`.
    fn steps(&mut self, n: u64, shift: f64) {
        for _ in 0..n {
            for (i, p) in self.pubs.iter().enumerate() {
                let t = self.t[i];
                let r = noise(t + 7 * i as u64) + shift;
                let s = json!({"obs": [0.1, 0.2], "action": [0.3], "reward": r,
                    "next_obs": [0.1, 0.2], "t": t, "episode_start": t == 0});
                p.put(s.to_string()).wait().unwrap();
                self.t[i] += 1;
            }
        }
    }
}

fn name(i: usize) -> String {
    format!("walker-{i}")
}

/// Every agent scored by exactly one of `members`, and `want` steps each beyond `base`.
fn exactly_once(members: &[&Member], base: &BTreeMap<String, u64>, want: u64) -> bool {
    let now = fleet_steps(members);
    (0..AGENTS).all(|i| {
        let a = name(i);
        now.get(&a)
            .is_some_and(|(on, n)| on.len() == 1 && *n == base.get(&a).copied().unwrap_or(0) + want)
    })
}

fn totals(members: &[&Member]) -> BTreeMap<String, u64> {
    fleet_steps(members)
        .into_iter()
        .map(|(a, (_, n))| (a, n))
        .collect()
}

/// The totals once nothing sent earlier is still on its way (two reads 300 ms apart agree):
/// the base a phase counts from.
fn settled(members: &[&Member]) -> BTreeMap<String, u64> {
    let mut last = totals(members);
    let mut out = None;
    wait_until("the counts to settle", || {
        std::thread::sleep(std::time::Duration::from_millis(300));
        let now = totals(members);
        let same = now == last;
        last = now.clone();
        if same {
            out = Some(now);
        }
        same
    });
    out.unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fleet_behind_a_router_splits_agents_fails_over_and_moves_them_back() {
    let dir = tempfile::tempdir().unwrap();
    let rport = free_port();
    let router = zenoh::open(bus::router_config(&[format!("tcp/127.0.0.1:{rport}")]).unwrap())
        .await
        .unwrap();

    let mut members: Vec<Member> = ["d-1", "d-2", "d-3"]
        .iter()
        .map(|n| {
            let hport = free_port();
            Member {
                name: n.to_string(),
                http: format!("127.0.0.1:{hport}").parse().unwrap(),
                child: Some(spawn(dir.path(), rport, n, hport)),
            }
        })
        .collect();
    for m in &members {
        wait_until("a daemon ready", || ready(m.http));
    }
    for m in &members {
        wait_until("three members seen", || fleet_members(m.http).len() == 3);
    }

    // Agents and the alarm subscriber, both attached to the router only.
    let session = router_client(rport).await;
    let alarms = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Value>::new()));
    let sink = std::sync::Arc::clone(&alarms);
    let _sub = session
        .declare_subscriber("envdrift/*/alarm")
        .callback(move |s| {
            let v: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
            sink.lock().unwrap().push(v);
        })
        .await
        .unwrap();
    let mut pubs = Vec::new();
    for i in 0..AGENTS {
        pubs.push(
            session
                .declare_publisher(format!("envdrift/{}/step", name(i)))
                .congestion_control(CongestionControl::Block)
                .encoding(Encoding::APPLICATION_JSON)
                .await
                .unwrap(),
        );
    }
    let mut agents = Agents {
        pubs,
        t: vec![0; AGENTS],
    };
    let all: Vec<&Member> = members.iter().collect();
    // Warm up until every agent is seen: the daemons' subscriptions have reached the router.
    wait_until("every agent seen by the fleet", || {
        agents.steps(1, 0.0);
        fleet_steps(&all).len() == AGENTS
    });

    // 1. Each agent is scored by exactly one daemon, the fleet counts every step once, and
    //    every daemon has a share.
    let base = settled(&all);
    agents.steps(100, 0.0);
    wait_until("100 more steps, each agent on one daemon", || {
        exactly_once(&all, &base, 100)
    });
    let owners = fleet_steps(&all);
    for m in &members {
        let n = owners.values().filter(|(on, _)| on[0] == m.name).count();
        assert!(n > 0, "{} owns no agent: {owners:?}", m.name);
        let skipped = common::metric(m.http, "envdrift_fleet_skipped_messages_total").unwrap();
        assert!(
            skipped > 0.0,
            "{} never skipped another member's agent",
            m.name
        );
    }

    // 2. A drift: every agent alarms, and every daemon's alarms reach the router's subscriber.
    agents.steps(300, 0.0);
    agents.steps(200, -3.0);
    wait_until("an alarm for every agent", || {
        let a = alarms.lock().unwrap();
        (0..AGENTS).all(|i| a.iter().any(|v| v["agent"] == name(i)))
    });

    // 3. SIGKILL one daemon: its agents move to the live ones, fresh, and scoring and alarms
    //    go on.
    let killed = &mut members[1];
    let victims: Vec<String> = owners
        .iter()
        .filter(|(_, (on, _))| on[0] == killed.name)
        .map(|(a, _)| a.clone())
        .collect();
    drop(killed.child.take());
    let live: Vec<&Member> = vec![&members[0], &members[2]];
    for m in &live {
        wait_until("the dead member leaves", || {
            fleet_members(m.http).len() == 2
        });
    }
    let before = settled(&live);
    let alarms_before = alarms.lock().unwrap().len();
    agents.steps(100, 0.0);
    wait_until("every agent on one live daemon", || {
        exactly_once(&live, &before, 100)
    });
    // The moved agents started fresh on their new owner: only the new steps are there.
    let now = fleet_steps(&live);
    for v in &victims {
        assert_eq!(now[v].1, 100, "{v} moved with fresh detectors: {now:?}");
    }
    agents.steps(300, 0.0);
    agents.steps(200, -3.0);
    wait_until("the moved agents alarm again", || {
        let a = alarms.lock().unwrap();
        victims
            .iter()
            .all(|v| a[alarms_before..].iter().any(|x| x["agent"] == v.as_str()))
    });

    // 4. It comes back: its agents move back, and the others release them.
    let hport = members[1].http.port();
    members[1].child = Some(spawn(dir.path(), rport, "d-2", hport));
    wait_until("d-2 ready again", || ready(members[1].http));
    for m in &members {
        wait_until("three members again", || fleet_members(m.http).len() == 3);
    }
    let all: Vec<&Member> = members.iter().collect();
    let before = settled(&all);
    agents.steps(50, 0.0);
    wait_until("each agent once again", || exactly_once(&all, &before, 50));
    let back = fleet_steps(&all);
    for v in &victims {
        assert_eq!(back[v].0, ["d-2"], "{v} went back to d-2: {back:?}");
    }
    let released: f64 = [&members[0], &members[2]]
        .iter()
        .map(|m| common::metric(m.http, "envdrift_fleet_released_agents_total").unwrap())
        .sum();
    assert_eq!(released as usize, victims.len());

    session.close().await.unwrap();
    drop(members);
    router.close().await.unwrap();
}

/// Static sharding: two daemons whose monitors watch disjoint patterns subscribe only to
/// their own agents, so neither receives (let alone skips) the other's traffic.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn static_shards_receive_only_their_own_agents() {
    use envdrift::daemon::Daemon;
    let dir = tempfile::tempdir().unwrap();
    let rport = free_port();
    let router = zenoh::open(bus::router_config(&[format!("tcp/127.0.0.1:{rport}")]).unwrap())
        .await
        .unwrap();
    let shard = |pattern: &str, log: &str| {
        let text = format!(
            r#"
[zenoh]
mode = "client"
listen = []
connect = ["tcp/127.0.0.1:{rport}"]
[http]
listen = "127.0.0.1:0"
[alarms]
log = "{}"
[[monitor]]
name = "reward"
agents = ["{pattern}"]
avg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}
detector = {{ kind = "page-hinkley" }}
"#,
            dir.path().join(log).display()
        );
        common::parse(&text, None)
    };
    let a = Daemon::start(shard("arm-*", "a.jsonl")).await.unwrap();
    let b = Daemon::start(shard("leg-*", "b.jsonl")).await.unwrap();
    let session = router_client(rport).await;
    for agent in ["arm-1", "arm-2", "leg-1"] {
        let p = session
            .declare_publisher(format!("envdrift/{agent}/step"))
            .congestion_control(CongestionControl::Block)
            .await
            .unwrap();
        wait_until("matched", || p.matching_status().wait().unwrap().matching());
        let mut t = 0;
        wait_until("the agent seen", || {
            let s =
                json!({"obs": [0.1], "action": [0.3], "reward": 0.0, "next_obs": [0.1], "t": t});
            p.put(s.to_string()).wait().unwrap();
            t += 1;
            let addr = if agent.starts_with("arm") {
                a.http_addr()
            } else {
                b.http_addr()
            };
            steps_by_agent(addr).contains_key(agent)
        });
    }
    let on_a = steps_by_agent(a.http_addr());
    let on_b = steps_by_agent(b.http_addr());
    assert_eq!(on_a.keys().filter(|k| k.starts_with("leg")).count(), 0);
    assert_eq!(on_b.keys().filter(|k| k.starts_with("arm")).count(), 0);
    // Nothing of the other shard arrived at all: no rejection was counted for it.
    for d in [&a, &b] {
        let text = metrics(d.http_addr());
        let rejected = common::sum(&text, "envdrift_rejected_messages_total", "");
        assert_eq!(rejected, 0.0, "{text}");
    }
    session.close().await.unwrap();
    a.shutdown().await.unwrap();
    b.shutdown().await.unwrap();
    router.close().await.unwrap();
}
