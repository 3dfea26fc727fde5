//! The daemon's HTTP limits on loopback, against the in-process daemon and raw TCP clients:
//! half-sent requests and idle keep-alive connections are closed after
//! `http.header_read_timeout`, a request head over 64 KiB is refused,
//! connections beyond `http.max_connections` are closed at once and counted, `/livez` answers
//! again once the junk has timed out, and a live alarm stream outlives the timeout. Waits are
//! bounded and generous; nothing asserts a duration.

#![cfg(feature = "daemon")]

mod common;

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use common::{WAIT, free_port, metrics, parse, wait_until};
use envdrift::daemon::Daemon;
use serde_json::{Value, json};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

/// A daemon with `[http]` limits set, watching `walker-*` with an AveStepRew monitor.
struct Running {
    _dir: tempfile::TempDir,
    daemon: Daemon,
    addr: SocketAddr,
    zport: u16,
}

async fn start(header_read_timeout: &str, max_connections: usize) -> Running {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let monitors = r#"
[[monitor]]
name = "reward"
agents = ["walker-*"]
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley" }
"#;
    let text = common::config_text(zport, dir.path(), 4, None, monitors).replace(
        "listen = \"127.0.0.1:0\"",
        &format!(
            "listen = \"127.0.0.1:0\"\nheader_read_timeout = \"{header_read_timeout}\"\nmax_connections = {max_connections}"
        ),
    );
    let config = parse(&text, None);
    assert_eq!(config.http.max_connections, max_connections);
    let daemon = Daemon::start(config).await.unwrap();
    let addr = daemon.http_addr();
    Running {
        _dir: dir,
        daemon,
        addr,
        zport,
    }
}

fn connect(addr: SocketAddr) -> TcpStream {
    let s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(WAIT)).unwrap();
    s
}

/// A connection that sent half a request head and nothing more.
fn half_sent(addr: SocketAddr) -> TcpStream {
    let mut s = connect(addr);
    s.write_all(b"GET /livez HTTP/1.1\r\nHost: envdrift\r\nUser-Agent: sl")
        .unwrap();
    s
}

/// Reads until the server closes the connection (end of stream or reset) and returns what
/// came; fails the test if nothing closes it within [`WAIT`].
fn closed_by_server(s: &mut TcpStream, what: &str) -> String {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == ErrorKind::ConnectionReset => break,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                panic!("{what}: the server never closed the connection")
            }
            Err(e) => panic!("{what}: {e}"),
        }
    }
    String::from_utf8_lossy(&got).into_owned()
}

/// `GET path` on a new connection; `None` when the server closed it without an answer.
fn try_get(addr: SocketAddr, path: &str) -> Option<(u16, String)> {
    let mut s = connect(addr);
    let request = format!("GET {path} HTTP/1.1\r\nHost: envdrift\r\nConnection: close\r\n\r\n");
    s.write_all(request.as_bytes()).ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    let status = head.split(' ').nth(1)?.parse().ok()?;
    Some((status, body.to_string()))
}

/// A kept-alive connection that has had one complete answer (`/livez`) and then stays idle.
fn idle_after_one_request(addr: SocketAddr) -> TcpStream {
    let mut s = connect(addr);
    s.write_all(b"GET /livez HTTP/1.1\r\nHost: envdrift\r\n\r\n")
        .unwrap();
    let mut raw = Vec::new();
    let mut buf = [0u8; 1024];
    while !String::from_utf8_lossy(&raw).ends_with("\r\n\r\nok\n") {
        let n = s.read(&mut buf).unwrap();
        assert!(
            n > 0,
            "closed before the answer: {:?}",
            String::from_utf8_lossy(&raw)
        );
        raw.extend_from_slice(&buf[..n]);
    }
    let head = String::from_utf8_lossy(&raw).to_ascii_lowercase();
    assert!(head.starts_with("http/1.1 200"), "{head}");
    assert!(!head.contains("connection: close"), "{head}");
    s
}

/// The value of an unlabelled sample (`name value`) in `/metrics`.
fn sample(addr: SocketAddr, name: &str) -> f64 {
    let text = metrics(addr);
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{name} ")))
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{name} missing in\n{text}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_sent_request_and_a_silent_connection_are_closed_after_the_header_timeout() {
    let r = start("1s", 64).await;
    let mut half = half_sent(r.addr);
    let mut silent = connect(r.addr);
    let answer = closed_by_server(&mut half, "half-sent request");
    assert!(!answer.contains(" 200 "), "{answer}");
    closed_by_server(&mut silent, "silent connection");
    wait_until("both timeouts counted", || {
        sample(r.addr, "envdrift_http_connections_timed_out_total") >= 2.0
    });
    assert_eq!(
        sample(r.addr, "envdrift_http_connections_rejected_total"),
        0.0
    );
    assert_eq!(try_get(r.addr, "/livez"), Some((200, "ok\n".into())));
    r.daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_head_over_64_kib_is_refused() {
    let r = start("10s", 64).await;
    let mut s = connect(r.addr);
    let filler = "a".repeat(100 * 1024);
    // The server may close before the whole head is written: only what it answers counts.
    let _ = write!(
        s,
        "GET /livez HTTP/1.1\r\nHost: envdrift\r\nX-Filler: {filler}\r\nConnection: close\r\n\r\n"
    );
    let answer = closed_by_server(&mut s, "oversized head");
    assert!(!answer.contains(" 200 "), "{answer}");
    assert_eq!(try_get(r.addr, "/livez"), Some((200, "ok\n".into())));
    r.daemon.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_cap_are_refused_and_livez_answers_once_the_junk_times_out() {
    // Long enough that the held connections surely still hold their slots while the extra ones
    // are refused: connections are accepted in the order they connected.
    let r = start("10s", 4).await;
    let mut held: Vec<TcpStream> = (0..4).map(|_| half_sent(r.addr)).collect();
    let mut extra: Vec<TcpStream> = (0..3).map(|_| half_sent(r.addr)).collect();
    for (i, s) in extra.iter_mut().enumerate() {
        let answer = closed_by_server(s, &format!("connection {} beyond the cap", i + 5));
        assert!(answer.is_empty(), "{answer}");
    }
    assert_eq!(try_get(r.addr, "/livez"), None, "/livez while at the cap");
    wait_until("/livez answers again", || {
        try_get(r.addr, "/livez").is_some_and(|(status, _)| status == 200)
    });
    for (i, s) in held.iter_mut().enumerate() {
        closed_by_server(s, &format!("held connection {i}"));
    }
    let rejected = sample(r.addr, "envdrift_http_connections_rejected_total");
    assert!(
        rejected >= 4.0,
        "3 extra connections and one /livez: {rejected}"
    );
    assert!(sample(r.addr, "envdrift_http_connections_timed_out_total") >= 4.0);
    // Every slot given back: only the scrape itself is open.
    wait_until("the connection gauge back to the scrape alone", || {
        sample(r.addr, "envdrift_http_connections") == 1.0
    });
    r.daemon.shutdown().await.unwrap();
}

/// Slow-header clients that hold every slot of the main listener and reconnect as soon as
/// they are closed, while a prober asks the probe listener (`http.probe_listen`) for
/// `/livez` and `/readyz`: every probe is answered (counts only, no timing).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn probes_are_answered_on_their_own_listener_whatever_holds_the_main_one() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let monitors = r#"
[[monitor]]
name = "reward"
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley" }
"#;
    let text = common::config_text(zport, dir.path(), 4, None, monitors).replace(
        "listen = \"127.0.0.1:0\"",
        "listen = \"127.0.0.1:0\"\nheader_read_timeout = \"10s\"\nmax_connections = 8\nprobe_listen = \"127.0.0.1:0\"",
    );
    let daemon = Daemon::start(parse(&text, None)).await.unwrap();
    let (addr, probe) = (daemon.http_addr(), daemon.probe_addr().unwrap());
    assert_ne!(addr, probe);

    // 1,000 reconnecting slow-header clients against 8 slots (file descriptors for them: the
    // soft limit raised to the hard one, at most 8192).
    common::set_soft_limit(libc::RLIMIT_NOFILE, Some(8192));
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flooders: Vec<_> = (0..4)
        .map(|_| {
            let stop = std::sync::Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut held: Vec<TcpStream> = Vec::new();
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    // Keep the ones the server has not closed; reconnect the rest.
                    held.retain_mut(|s| {
                        let mut b = [0u8; 256];
                        matches!(s.read(&mut b), Err(e) if e.kind() == ErrorKind::WouldBlock)
                    });
                    while held.len() < 250 {
                        match TcpStream::connect(addr) {
                            Ok(mut s) => {
                                let _ = s.write_all(b"GET /livez HTTP/1.1\r\nHost: e\r\nX-Slow: ");
                                let _ = s.set_nonblocking(true);
                                held.push(s);
                            }
                            Err(_) => break,
                        }
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
        })
        .collect();
    // The main listener is full: its /livez goes unanswered at least once.
    wait_until("the main listener at its cap", || {
        try_get(addr, "/livez").is_none()
    });
    let mut answered = 0;
    for i in 0..200 {
        let path = if i % 2 == 0 { "/livez" } else { "/readyz" };
        if let Some((200, _)) = try_get(probe, path) {
            answered += 1;
        }
    }
    // The probe listener serves nothing else.
    assert_eq!(try_get(probe, "/agents").map(|(s, _)| s), Some(404));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for f in flooders {
        f.join().unwrap();
    }
    // At least 99% (the issue's bar); on loopback it is every one.
    assert!(answered >= 198, "{answered} of 200 probes answered");
    assert!(
        sample(
            main_listener_once_free(&daemon),
            "envdrift_http_connections_rejected_total"
        ) >= 1.0
    );
    daemon.shutdown().await.unwrap();
}

/// The main listener's address, once the flood is over and it answers again.
fn main_listener_once_free(daemon: &Daemon) -> SocketAddr {
    let addr = daemon.http_addr();
    wait_until("the main listener answers again", || {
        try_get(addr, "/livez").is_some()
    });
    addr
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_kept_alive_connection_is_closed_after_the_timeout() {
    let r = start("1s", 64).await;
    let mut idle = idle_after_one_request(r.addr);
    let rest = closed_by_server(&mut idle, "idle keep-alive connection");
    assert!(rest.is_empty(), "{rest}");
    assert!(sample(r.addr, "envdrift_http_connections_timed_out_total") >= 1.0);
    r.daemon.shutdown().await.unwrap();
}

/// Opens `/alarms/stream` and returns the connection once the response head is in.
fn alarm_stream(addr: SocketAddr) -> (TcpStream, String) {
    let mut s = connect(addr);
    s.write_all(
        b"GET /alarms/stream?agent=walker-1&detections=true HTTP/1.1\r\nHost: envdrift\r\nAccept: text/event-stream\r\n\r\n",
    )
    .unwrap();
    let mut raw = Vec::new();
    let mut buf = [0u8; 4096];
    while !String::from_utf8_lossy(&raw).contains("\r\n\r\n") {
        let n = s.read(&mut buf).unwrap();
        assert!(n > 0, "stream closed before its head");
        raw.extend_from_slice(&buf[..n]);
    }
    let text = String::from_utf8_lossy(&raw).into_owned();
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    (s, text)
}

/// Reads the stream until a complete `event: alarm`; fails if the stream ends first.
fn next_alarm(s: &mut TcpStream, mut seen: String) -> String {
    let mut buf = [0u8; 4096];
    loop {
        if let Some(i) = seen.find("event: alarm")
            && seen[i..].contains("\n\n")
        {
            return seen[i..].to_string();
        }
        let n = s.read(&mut buf).expect("no alarm on the stream");
        assert!(n > 0, "the live stream was closed before the alarm");
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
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

/// Publishes `walker-1`'s state and action messages: 300 healthy steps, then 200 whose rewards
/// are 3 standard deviations lower, enough for the Page-Hinkley monitor to fire.
async fn drift(session: &zenoh::Session) {
    let publisher = |topic: &str| {
        session
            .declare_publisher(format!("envdrift/walker-1/{topic}"))
            .congestion_control(CongestionControl::Block)
            .encoding(Encoding::APPLICATION_JSON)
    };
    let state = publisher("state").await.unwrap();
    let action = publisher("action").await.unwrap();
    for p in [&state, &action] {
        let deadline = Instant::now() + WAIT;
        while !p.matching_status().await.unwrap().matching() {
            assert!(Instant::now() < deadline, "the daemon never subscribed");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    let put = |p: &zenoh::pubsub::Publisher<'_>, v: Value| p.put(v.to_string()).wait().unwrap();
    put(
        &state,
        json!({"t": 0, "obs": [0.0, 0.0], "episode_start": true}),
    );
    for t in 0..500u64 {
        let noise = ((t.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 3.4;
        let reward = if t < 300 { noise } else { noise - 3.0 };
        put(&action, json!({"t": t, "action": [0.1]}));
        let x = (t + 1) as f64 * 0.01;
        put(
            &state,
            json!({"t": t + 1, "obs": [x, -x], "reward": reward}),
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_alarm_stream_outlives_the_idle_timeout_and_counts_as_a_connection() {
    let r = start("1s", 64).await;
    let (mut stream, head) = alarm_stream(r.addr);
    // An idle connection opened after the stream is closed by the timeout; the stream, quiet
    // all that time (its keep-alive comment comes every 15 s), is not.
    let mut idle = idle_after_one_request(r.addr);
    closed_by_server(&mut idle, "idle keep-alive connection");
    wait_until("the stream and the scrape open", || {
        sample(r.addr, "envdrift_http_connections") == 2.0
    });
    let session = client(r.zport).await;
    drift(&session).await;
    let alarm = next_alarm(&mut stream, head);
    assert!(alarm.contains("\"agent\":\"walker-1\""), "{alarm}");
    session.close().await.unwrap();
    // A graceful stop ends the stream.
    r.daemon.shutdown().await.unwrap();
    closed_by_server(&mut stream, "live stream at shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_graceful_stop_ends_streams_and_closes_idle_connections() {
    // As before the limits (this test passes on the server they replaced). The timeout is far
    // beyond the wait, so only the stop can close these.
    let r = start("1h", 64).await;
    let (mut stream, _) = alarm_stream(r.addr);
    let mut idle = idle_after_one_request(r.addr);
    r.daemon.shutdown().await.unwrap();
    closed_by_server(&mut stream, "live stream at shutdown");
    let rest = closed_by_server(&mut idle, "idle connection at shutdown");
    assert!(rest.is_empty(), "{rest}");
}
