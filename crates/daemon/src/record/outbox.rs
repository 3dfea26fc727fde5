//! The one way out of the engine: the bounded queue of records (alarms, incident changes) that
//! the alarm writer drains. The engine only sends; what the writer does with a record (log,
//! sync, publish, serve) is the outlets' business.

use std::sync::mpsc::{SyncSender, TrySendError};
use std::time::Instant;

use prometheus_client::metrics::counter::Counter;

use super::Record;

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
