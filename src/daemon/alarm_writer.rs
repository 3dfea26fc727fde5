//! The alarm writer thread: group commit of the alarm log. It sleeps until a record arrives,
//! takes every record already queued behind it, writes them all and syncs once, then hands
//! them on in log order. An alarm is therefore on disk before it is published, and it never
//! waits for a batch to fill or for a timer: a lone alarm is committed as soon as the writer
//! wakes, and alarms raised while a sync is running share the next one. Under a burst that
//! bounds the syncs per second by the disk's sync time rather than by the alarm rate.

use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::time::Instant;

use prometheus_client::metrics::counter::Counter;

use super::alarms::{AlarmLog, Record};
use super::metrics::Metrics;

/// Records the processing thread may queue for the writer before it blocks (alarms are never
/// dropped). It also bounds one commit: the writer takes at most this many per sync, so a
/// commit holds at most twice the queue in memory however fast records keep coming.
pub const QUEUE: usize = 1024;

/// A record on its way to the writer, with when it was raised: its wait until publication is
/// `envdrift_alarm_delay_seconds`.
pub struct Queued {
    pub record: Record,
    pub raised: Instant,
}

/// The processing thread's end of the writer's queue.
pub type Tx = SyncSender<Queued>;

/// The writer thread has ended (the daemon is stopping, or it panicked): the record is lost.
#[derive(Debug, thiserror::Error)]
#[error("the alarm writer has stopped")]
pub struct WriterGone;

/// Hands a record to the writer, waiting while its queue is full (records are never dropped).
/// Each wait is counted in `waits` (`envdrift_alarm_queue_full_total`): the writer, that is
/// the disk's sync, holding the processing thread and every message behind it back.
pub fn send(tx: &Tx, record: Record, waits: &Counter) -> Result<(), WriterGone> {
    let r = Queued {
        record,
        raised: Instant::now(),
    };
    match tx.try_send(r) {
        Ok(()) => Ok(()),
        Err(TrySendError::Full(r)) => {
            waits.inc();
            tx.send(r).map_err(|_| WriterGone)
        }
        Err(TrySendError::Disconnected(_)) => Err(WriterGone),
    }
}

/// Runs until every sender is gone and the queue is drained; `deliver` publishes a record.
pub fn run(
    rx: Receiver<Queued>,
    mut log: AlarmLog,
    mut deliver: impl FnMut(&Record),
    metrics: &Metrics,
) {
    let mut group = Vec::new();
    let mut raised = Vec::new();
    while let Ok(first) = rx.recv() {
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
        commit(&mut log, &mut group, metrics);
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
    tracing::info!(next_seq = log.next_seq(), "alarm log closed");
}

/// One write and one sync for the whole group; a failure is counted and the records are
/// published anyway (an alarm that cannot be logged is better seen than lost).
fn commit(log: &mut AlarmLog, group: &mut [Record], metrics: &Metrics) {
    let start = Instant::now();
    match log.append(group) {
        Ok(()) => {
            metrics.alarm_log_commits.inc();
            metrics
                .alarm_log_commit_seconds
                .0
                .observe(start.elapsed().as_secs_f64());
        }
        Err(e) => {
            metrics.alarm_log_errors.inc_by(group.len() as u64);
            tracing::error!(error = %e, records = group.len(), "alarm log write failed; publishing anyway");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::alarms::{Alarm, read_log};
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
