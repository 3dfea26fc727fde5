//! Helpers the daemon's integration tests share (`tests/daemon.rs`, `tests/loadgen.rs`):
//! loopback ports, a minimal HTTP client, metric lookups, bounded waits and the daemon
//! configuration they start from. Each test binary uses its own subset.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};

use envdrift::daemon::Config;
use serde_json::Value;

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
max_agents = {max_agents}
{monitors}
"#,
        dir.join("alarms.jsonl").display()
    )
}

pub fn parse(text: &str, path: Option<&Path>) -> Config {
    Config::from_toml(text, path, Vec::<(String, String)>::new()).unwrap()
}
