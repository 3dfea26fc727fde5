//! The alarm log on a full disk, through the real daemon (Zenoh and HTTP on loopback): the
//! disk "fills" (a file-size limit on this process, RLIMIT_FSIZE, a little above the log's
//! size, so the next write is cut short as on a full filesystem) during drifting load, then
//! "frees" (the limit lifted). Nothing is lost: every alarm published is whole in the log, no
//! line is torn, no sequence number repeats, across a restart either; `/readyz` is not ready
//! while the log cannot be written and ready after; and the daemon starts on a full disk.
//!
//! One test in this file, on purpose: the limit applies to every file this process writes.

#![cfg(feature = "daemon")]

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use common::{WAIT, client, free_port, http, metric, parse, wait_until};
use envdrift::daemon::Daemon;
use envdrift::daemon::outlet::alarms::read_log;
use serde_json::Value;
use zenoh::qos::CongestionControl;

const MONITOR: &str = r#"
[[monitor]]
name = "reward"
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 5.0 }
options = { alarm_holdoff = 0 }
"#;

/// Limits the size of any file this process writes to `bytes` (the soft limit; `None`
/// restores it to the hard limit).
fn limit_file_size(bytes: Option<u64>) {
    common::set_soft_limit(libc::RLIMIT_FSIZE, bytes);
}

fn readyz(addr: std::net::SocketAddr) -> (u16, Value) {
    let (status, body) = http("GET", addr, "/readyz", None);
    (status, serde_json::from_str(&body).unwrap_or(Value::Null))
}

fn log_len(path: &Path) -> u64 {
    std::fs::metadata(path).map_or(0, |m| m.len())
}

/// The sequence numbers of every line of the log, alarms and incident records alike; panics
/// on a line that does not parse (a torn or fused record).
fn log_seqs(path: &Path) -> Vec<u64> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l:?}"));
            v["seq"]
                .as_u64()
                .or_else(|| v["incident"]["seq"].as_u64())
                .unwrap_or_else(|| panic!("no seq: {l}"))
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_loses_no_alarm_and_repeats_no_number() {
    let dir = tempfile::tempdir().unwrap();
    let zport = free_port();
    let text = format!(
        "{}\n[checkpoint]\nenabled = false\n",
        common::config_text(zport, dir.path(), 16, None, MONITOR)
    );
    let log = dir.path().join("alarms.jsonl");
    let daemon = Daemon::start(parse(&text, None)).await.unwrap();
    let addr = daemon.http_addr();

    // Every alarm published, by seq.
    let session = client(zport).await;
    let alarms = session
        .declare_subscriber("envdrift/*/alarm")
        .await
        .unwrap();
    let publisher = session
        .declare_publisher("envdrift/walker-1/step")
        .congestion_control(CongestionControl::Block)
        .await
        .unwrap();
    wait_until("the daemon subscribes", || subscribed(&publisher));
    let mut t = 0u64;
    let mut published = BTreeSet::new();
    // Drifting load: rewards that drop far below the reference mean every other 60 steps, so
    // Page-Hinkley fires again and again (no holdoff).
    let mut drive = async |n: u64, published: &mut BTreeSet<u64>| {
        send_steps(&publisher, &mut t, n).await;
        while let Ok(Some(s)) = alarms.try_recv() {
            let a: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
            published.insert(a["seq"].as_u64().unwrap());
        }
    };
    // Some alarms on a healthy disk.
    for _ in 0..200 {
        drive(20, &mut published).await;
        if log_seqs(&log).len() >= 5 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(log_seqs(&log).len() >= 5, "no alarms: {:?}", readyz(addr));
    assert_eq!(readyz(addr).0, 200);

    // The disk fills: the next record's write is cut short 100 bytes in.
    limit_file_size(Some(log_len(&log) + 100));
    let mut not_ready = None;
    for _ in 0..500 {
        drive(20, &mut published).await;
        let (status, body) = readyz(addr);
        if status == 503 && metric(addr, "envdrift_alarm_log_pending").unwrap_or(0.0) >= 3.0 {
            not_ready = Some(body);
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let body = not_ready.expect("never not ready while the log could not be written");
    let reason = body["reason"].as_str().unwrap();
    assert!(reason.starts_with("alarm log"), "{body}");
    assert!(reason.contains("wait in memory"), "{body}");
    assert!(metric(addr, "envdrift_alarm_log_errors_total").unwrap() >= 1.0);
    assert_eq!(metric(addr, "envdrift_up"), Some(0.0));
    // The cut-short write was cut back: every line on disk is whole.
    let on_disk = log_seqs(&log);

    // The disk frees: the held records are written, the daemon is ready again.
    limit_file_size(None);
    wait_until("ready again", || readyz(addr).0 == 200);
    wait_until("nothing pending", || {
        metric(addr, "envdrift_alarm_log_pending") == Some(0.0)
    });
    assert_eq!(metric(addr, "envdrift_up"), Some(1.0));
    drive(40, &mut published).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    drive(0, &mut published).await;
    assert_eq!(metric(addr, "envdrift_alarm_log_lost_total"), Some(0.0));
    daemon.shutdown().await.unwrap();
    drive(0, &mut published).await;

    let seqs = log_seqs(&log);
    assert!(
        seqs.len() > on_disk.len(),
        "nothing written after the disk freed"
    );
    let unique: BTreeSet<u64> = seqs.iter().copied().collect();
    assert_eq!(
        unique.len(),
        seqs.len(),
        "a sequence number repeats: {seqs:?}"
    );
    // Every alarm a subscriber received is whole in the log.
    let logged: BTreeSet<u64> = read_log(&log).unwrap().iter().map(|a| a.seq).collect();
    let missing: Vec<u64> = published.difference(&logged).copied().collect();
    assert!(missing.is_empty(), "published, not logged: {missing:?}");
    assert!(!published.is_empty());

    // The daemon starts on a full disk (nothing can be appended) and numbers on after every
    // number handed out, then catches up when space returns.
    let before_max = *seqs.iter().max().unwrap();
    limit_file_size(Some(log_len(&log)));
    let daemon = Daemon::start(parse(&text, None)).await.unwrap();
    let addr = daemon.http_addr();
    assert_eq!(readyz(addr).0, 200, "{:?}", readyz(addr));
    let mut fill = async |n: u64| send_steps(&publisher, &mut t, n).await;
    let deadline = tokio::time::Instant::now() + WAIT;
    while readyz(addr).0 == 200 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "never failed on a full disk"
        );
        fill(20).await;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    limit_file_size(None);
    wait_until("ready after the restart's full disk", || {
        readyz(addr).0 == 200 && metric(addr, "envdrift_alarm_log_pending") == Some(0.0)
    });
    daemon.shutdown().await.unwrap();
    let after = log_seqs(&log);
    let unique: BTreeSet<u64> = after.iter().copied().collect();
    assert_eq!(
        unique.len(),
        after.len(),
        "a sequence number repeats: {after:?}"
    );
    assert!(
        after[seqs.len()..].iter().all(|&s| s > before_max),
        "numbers after the restart must follow every earlier one"
    );
}

/// Publishes `n` steps of the drifting load from step `t` on, advancing `t`.
async fn send_steps(publisher: &zenoh::pubsub::Publisher<'_>, t: &mut u64, n: u64) {
    for _ in 0..n {
        let step = serde_json::json!({
            "obs": [0.0], "action": [0.0], "reward": reward(*t), "next_obs": [0.0],
            "terminated": false, "truncated": false, "t": *t,
        });
        publisher.put(step.to_string()).await.unwrap();
        *t += 1;
    }
}

/// Rewards around 0, then 8 lower, alternating every 60 steps.
fn reward(t: u64) -> f64 {
    let noise = ((t.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 - 0.5) * 2.0;
    if (t / 60) % 2 == 1 {
        noise - 8.0
    } else {
        noise
    }
}

/// Whether the daemon has subscribed to `p`'s key.
fn subscribed(p: &zenoh::pubsub::Publisher<'_>) -> bool {
    use zenoh::Wait;
    p.matching_status()
        .wait()
        .map(|m| m.matching())
        .unwrap_or(false)
}
