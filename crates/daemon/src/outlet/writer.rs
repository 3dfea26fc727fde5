//! The alarm writer thread: group commit of the alarm log. It sleeps until a record arrives,
//! takes every record already queued behind it, writes them all and syncs once, then hands
//! them on in log order. An alarm is therefore on disk before it is published, and it never
//! waits for a batch to fill or for a timer: a lone alarm is committed as soon as the writer
//! wakes, and alarms raised while a sync is running share the next one. Under a burst that
//! bounds the syncs per second by the disk's sync time rather than by the alarm rate.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

use crate::metrics::Metrics;
use crate::outlet::alarms::{AlarmLog, Record};
pub use crate::record::outbox::{QUEUE, Queued, Tx, WriterGone, send};

/// How often the writer retries a log it could not write (a full disk) while no new record
/// comes.
pub const RETRY: Duration = Duration::from_secs(1);

/// Whether the alarm log is being written: `/readyz` is not ready, with the reason, while it
/// is not (records are still scored and published, and wait in memory to be written).
#[derive(Debug)]
pub struct LogHealth {
    ok: AtomicBool,
    reason: Mutex<Option<String>>,
}

impl Default for LogHealth {
    fn default() -> Self {
        Self {
            ok: AtomicBool::new(true),
            reason: Mutex::new(None),
        }
    }
}

impl LogHealth {
    /// `None` while the log is written; otherwise why not.
    pub fn problem(&self) -> Option<String> {
        if self.ok.load(Ordering::SeqCst) {
            return None;
        }
        self.reason
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
            .or_else(|| Some("the alarm log cannot be written".into()))
    }

    fn set(&self, problem: Option<String>) {
        let ok = problem.is_none();
        *self.reason.lock().unwrap_or_else(|p| p.into_inner()) = problem;
        self.ok.store(ok, Ordering::SeqCst);
    }
}

/// Runs until every sender is gone and the queue is drained; `deliver` publishes a record.
/// While records wait to be written (the log failed), it retries every [`RETRY`].
pub fn run(
    rx: Receiver<Queued>,
    mut log: AlarmLog,
    mut deliver: impl FnMut(&Record),
    metrics: &Metrics,
    health: &LogHealth,
) {
    let mut group = Vec::new();
    let mut raised = Vec::new();
    loop {
        let first = if log.pending_records() > 0 {
            match rx.recv_timeout(RETRY) {
                Ok(r) => r,
                Err(RecvTimeoutError::Timeout) => {
                    retry(&mut log, metrics, health);
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        } else {
            match rx.recv() {
                Ok(r) => r,
                Err(_) => break,
            }
        };
        group.push(first.record);
        raised.push(first.raised);
        while group.len() < QUEUE {
            match rx.try_recv() {
                Ok(r) => {
                    group.push(r.record);
                    raised.push(r.raised);
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => break,
            }
        }
        commit(&mut log, &mut group, metrics, health);
        let start = Instant::now();
        for (r, at) in group.iter().zip(&raised) {
            deliver(r);
            metrics
                .alarm_delay_seconds
                .0
                .observe(at.elapsed().as_secs_f64());
        }
        metrics
            .alarm_publish_seconds
            .0
            .observe(start.elapsed().as_secs_f64());
        group.clear();
        raised.clear();
    }
    // The last chance for records a full disk held back.
    if log.pending_records() > 0 {
        retry(&mut log, metrics, health);
    }
    if log.pending_records() > 0 {
        metrics.alarm_log_lost.inc_by(log.pending_records());
        tracing::error!(
            records = log.pending_records(),
            "alarm log closed with records it could not write: they were published but are not in the log"
        );
    }
    tracing::info!(next_seq = log.next_seq(), "alarm log closed");
}

/// One write and one sync for the whole group (and whatever an earlier failure left
/// pending); a failure is counted, the records are published anyway (an alarm that cannot be
/// logged is better seen than lost) and wait in memory to be written.
fn commit(log: &mut AlarmLog, group: &mut [Record], metrics: &Metrics, health: &LogHealth) {
    let start = Instant::now();
    let lost = log.lost();
    let result = log.append(group);
    metrics.alarm_log_lost.inc_by(log.lost() - lost);
    match result {
        Ok(()) => {
            metrics.alarm_log_commits.inc();
            metrics
                .alarm_log_commit_seconds
                .0
                .observe(start.elapsed().as_secs_f64());
            recovered(health, metrics);
        }
        Err(e) => failed(&e, log, health, metrics),
    }
    metrics.alarm_log_pending.set(log.pending_records() as i64);
}

/// Another attempt at the records a failure left pending.
fn retry(log: &mut AlarmLog, metrics: &Metrics, health: &LogHealth) {
    match log.flush() {
        Ok(()) => {
            metrics.alarm_log_commits.inc();
            tracing::info!(
                next_seq = log.next_seq(),
                "alarm log written again: the records held back are on disk"
            );
            recovered(health, metrics);
        }
        Err(e) => failed(&e, log, health, metrics),
    }
    metrics.alarm_log_pending.set(log.pending_records() as i64);
}

fn failed(
    e: &crate::outlet::alarms::AlarmLogError,
    log: &AlarmLog,
    health: &LogHealth,
    metrics: &Metrics,
) {
    metrics.alarm_log_errors.inc();
    let first = health.problem().is_none();
    health.set(Some(format!(
        "{e}; {} record(s) wait in memory to be written",
        log.pending_records()
    )));
    if first {
        metrics.up.set(0);
        tracing::error!(error = %e, pending = log.pending_records(), "alarm log write failed; publishing anyway, retrying every second; not ready until it is written");
    }
}

fn recovered(health: &LogHealth, metrics: &Metrics) {
    if health.problem().is_some() {
        health.set(None);
        metrics.up.set(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outlet::alarms::{Alarm, read_log};
    use prometheus_client::metrics::counter::Counter;
    use std::sync::mpsc;
    use std::time::Duration;

    fn alarm(agent: &str, step: u64) -> Record {
        Record::Alarm(Alarm {
            seq: 0,
            agent: agent.into(),
            monitor: "m".into(),
            kind: "gp-action".into(),
            detector: "adwin".into(),
            model_id: "abc".into(),
            step,
            t: Some(step),
            score: -3.0,
            raw_score: -1.0,
            time: "2026-01-01T00:00:00.000Z".into(),
            time_unix_ms: 1,
            incident: None,
            attribution: None,
        })
    }

    fn seq(r: &Record) -> u64 {
        match r {
            Record::Alarm(a) => a.seq,
            Record::Incident(i) => i.seq,
        }
    }

    /// A full queue makes the sender wait, and the wait is counted; nothing is dropped.
    #[test]
    fn a_full_queue_waits_and_is_counted() {
        let (tx, rx) = mpsc::sync_channel::<Queued>(1);
        let waits = Counter::default();
        send(&tx, alarm("a", 1), &waits).unwrap();
        assert_eq!(waits.get(), 0);
        let sender = {
            let (tx, waits) = (tx.clone(), waits.clone());
            std::thread::spawn(move || send(&tx, alarm("a", 2), &waits).is_ok())
        };
        let deadline = Instant::now() + Duration::from_secs(30);
        while waits.get() == 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(waits.get(), 1);
        let steps: Vec<u64> = (0..2)
            .map(
                |_| match rx.recv_timeout(Duration::from_secs(30)).unwrap().record {
                    Record::Alarm(a) => a.step,
                    Record::Incident(i) => i.seq,
                },
            )
            .collect();
        assert_eq!(steps, [1, 2]);
        assert!(sender.join().unwrap());
        drop(rx);
        assert!(send(&tx, alarm("a", 3), &waits).is_err());
        assert_eq!(waits.get(), 1);
    }

    /// Everything queued when the writer wakes goes to disk in one sync (the old writer took
    /// at most 256 per sync, so a full queue cost four), every record is on disk before it is
    /// delivered, and a lone record that comes later is committed and delivered on its own
    /// while the sender stays open: nothing waits for more records to come.
    #[test]
    fn commits_all_that_is_queued_in_one_sync_and_holds_nothing_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("alarms.jsonl");
        let (log, _) = AlarmLog::open(&path, 10).unwrap();
        let (metrics, registry) = Metrics::new();
        let (tx, rx) = mpsc::sync_channel::<Queued>(QUEUE);
        let queued = |record| Queued {
            record,
            raised: Instant::now(),
        };
        for i in 0..QUEUE as u64 {
            tx.send(queued(alarm("a", i))).unwrap();
        }
        // (seq delivered, the log file's length when it was delivered)
        let (seen_tx, seen_rx) = mpsc::channel::<(u64, u64)>();
        let writer = {
            let (path, metrics) = (path.clone(), metrics.clone());
            std::thread::spawn(move || {
                run(
                    rx,
                    log,
                    |r| {
                        let on_disk = std::fs::metadata(&path).map_or(0, |m| m.len());
                        let _ = seen_tx.send((seq(r), on_disk));
                    },
                    &metrics,
                    &LogHealth::default(),
                )
            })
        };
        let deadline = Duration::from_secs(30);
        let mut lengths = Vec::new();
        for i in 0..QUEUE as u64 {
            let (s, on_disk) = seen_rx.recv_timeout(deadline).unwrap();
            assert_eq!(s, i, "delivered in log order");
            lengths.push(on_disk);
        }
        // The writer now waits for more: the file is what the first commit left.
        let first = std::fs::metadata(&path).unwrap().len();
        assert!(
            lengths.iter().all(|&l| l == first),
            "all of the group is on disk before any of it is delivered"
        );
        assert_eq!(read_log(&path).unwrap().len(), QUEUE);
        assert_eq!(metrics.alarm_log_commits.get(), 1);
        // One more, the sender still open: committed and delivered without anything after it.
        tx.send(queued(alarm("b", 7))).unwrap();
        let (s, on_disk) = seen_rx.recv_timeout(deadline).unwrap();
        assert_eq!(s, QUEUE as u64);
        assert!(on_disk > first);
        assert_eq!(metrics.alarm_log_commits.get(), 2);
        assert_eq!(metrics.alarm_log_errors.get(), 0);
        drop(tx);
        writer.join().unwrap();
        assert!(seen_rx.try_recv().is_err());
        let all = read_log(&path).unwrap();
        assert_eq!(all.len(), QUEUE + 1);
        assert!(all.iter().enumerate().all(|(i, a)| a.seq == i as u64));
        // Every record's wait from raised to published is observed once.
        let text = metrics.encode(&registry);
        assert!(
            text.contains(&format!("envdrift_alarm_delay_seconds_count {}", QUEUE + 1)),
            "{text}"
        );
    }
}
