//! Helpers the daemon's integration tests share (`tests/daemon.rs`, `tests/loadgen.rs`):
//! loopback ports, a minimal HTTP client, metric lookups, bounded waits and the daemon
//! configuration they start from. Each test binary uses its own subset.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};

use envdrift::daemon::Config;
use envdrift::gp::{GpModel, SeArd, SparseGp, Standardizer};
use envdrift::model::{ModelSnapshot, MonitorKind, ReferenceStats, TrainingMeta};
use serde_json::Value;

/// Sets this process's soft limit of `resource` (`libc::RLIMIT_*`) to `value`, at most the
/// hard limit (`None`: the hard limit itself). Tests that fill a disk or hold many sockets.
pub fn set_soft_limit(resource: libc::__rlimit_resource_t, value: Option<u64>) {
    let mut l = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit read and write the rlimit struct given, nothing else.
    unsafe {
        assert_eq!(libc::getrlimit(resource, &mut l), 0);
        l.rlim_cur = value.map_or(l.rlim_max, |v| (v as libc::rlim_t).min(l.rlim_max));
        assert_eq!(libc::setrlimit(resource, &l), 0);
    }
}

/// How long any wait may take: generous, since nothing asserts a duration.
pub const WAIT: Duration = Duration::from_secs(60);

/// A loopback port nobody listens on now.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A minimal HTTP/1.1 client (one request per connection), enough for loopback tests.
pub fn http(method: &str, addr: SocketAddr, path: &str, token: Option<&str>) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(WAIT)).unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Length: 0\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let status: u16 = head.split(' ').nth(1).unwrap().parse().unwrap();
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        dechunk(body)
    } else {
        body.to_string()
    };
    (status, body)
}

fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = body.split_once("\r\n") {
        let n = usize::from_str_radix(size.trim(), 16).unwrap_or(0);
        if n == 0 {
            break;
        }
        out.push_str(&rest[..n]);
        body = &rest[n + 2..];
    }
    out
}

pub fn get_json(addr: SocketAddr, path: &str) -> Value {
    let (status, body) = http("GET", addr, path, None);
    assert_eq!(status, 200, "{path}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// The text of `/metrics`.
pub fn metrics(addr: SocketAddr) -> String {
    http("GET", addr, "/metrics", None).1
}

/// The value of the first sample line of `/metrics` starting with `series`.
pub fn metric(addr: SocketAddr, series: &str) -> Option<f64> {
    metrics(addr)
        .lines()
        .find(|l| l.starts_with(series))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
}

/// The sum of every sample of `family` whose labels contain `filter`.
pub fn sum(text: &str, family: &str, filter: &str) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(&format!("{family}{{")) && l.contains(filter))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

/// Polls `f` until it holds; fails the test after [`WAIT`].
pub fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !f() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A daemon configuration on loopback: Zenoh listening on `zport`, HTTP on a free port, the
/// alarm log in `dir`, at most `max_agents` agents, then the `[[monitor]]` tables given.
pub fn config_text(
    zport: u16,
    dir: &Path,
    max_agents: usize,
    token: Option<&str>,
    monitors: &str,
) -> String {
    config_with_limits(
        zport,
        dir,
        &format!("max_agents = {max_agents}"),
        token,
        monitors,
    )
}

/// [`config_text`] with the whole `[limits]` table's body given.
pub fn config_with_limits(
    zport: u16,
    dir: &Path,
    limits: &str,
    token: Option<&str>,
    monitors: &str,
) -> String {
    let token = token.map_or(String::new(), |t| format!("token = \"{t}\"\n"));
    format!(
        r#"
[zenoh]
mode = "peer"
listen = ["tcp/127.0.0.1:{zport}"]

[http]
listen = "127.0.0.1:0"
{token}
[alarms]
log = "{}"

[limits]
{limits}
{monitors}
"#,
        dir.join("alarms.jsonl").display()
    )
}

/// A client session to a daemon listening on `zport` (peer mode, no scouting, loopback).
pub async fn client(zport: u16) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{zport}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(c).await.unwrap()
}

/// A GPAction model of observations of 2 and actions of 1 (three inducing points).
pub fn gp_action_model() -> ModelSnapshot {
    let gp = SparseGp::new(
        SeArd::new(1.0, vec![1.0, 1.0, 0.5, 0.5]).unwrap(),
        0.1,
        0.01,
        None,
        vec![
            0.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.01, -0.01, 2.0, -2.0, 0.01, -0.01,
        ],
        vec![0.1, 0.0, -0.1],
        vec![0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1],
    )
    .unwrap();
    ModelSnapshot {
        calibration: None,
        kind: MonitorKind::GpAction,
        obs_dim: 2,
        action_dim: 1,
        gp: Some(
            GpModel::new(
                Standardizer::all_columns(vec![0.0; 4], vec![1.0; 4]).unwrap(),
                vec![gp],
            )
            .unwrap(),
        ),
        label_transform: None,
        score: envdrift::model::ScoreSettings::PAPER,
        reference: ReferenceStats::from_scores(&[0.01, 0.02, 0.04, 0.03]).unwrap(),
        meta: TrainingMeta::default(),
    }
}

pub fn parse(text: &str, path: Option<&Path>) -> Config {
    Config::from_toml(text, path, Vec::<(String, String)>::new()).unwrap()
}

/// A child process (the daemon binary) killed (SIGKILL) when dropped, if still running.
pub struct Child {
    pub child: std::process::Child,
}

impl Drop for Child {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Sends signal `name` (`TERM`, `HUP`, `KILL`) to our child `pid`.
pub fn signal(name: &str, pid: u32) {
    let ok = std::process::Command::new("kill")
        .args([&format!("-{name}"), &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
}
