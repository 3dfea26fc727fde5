//! The ingest queue between Zenoh's callbacks and the processing thread, bounded twice: by
//! messages (`limits.ingest_queue`) and by payload bytes (`limits.ingest_queue_bytes`). The
//! count alone let a flood of large binary batches hold 1.28 GiB and seconds of latency; the
//! byte bound is what makes the queue's memory a number in docs/operations.md.
//!
//! Offering never blocks (Zenoh's threads must not wait on us): a message that does not fit is
//! shed whole and the caller counts it. The processing thread releases a message's bytes once
//! it has handled it.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, Instant};

/// What travels from the Zenoh callbacks to the processing thread.
pub enum Inbound<T> {
    /// A message, the payload bytes it holds against the byte bound, and when it was queued
    /// (what it waited is `envdrift_ingest_wait_seconds`, the backlog's share of an alarm's
    /// latency).
    Message(T, usize, Instant),
    /// Everything before this has been processed: stop.
    Stop,
}

/// Why a message was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shed {
    /// `limits.ingest_queue` messages are waiting.
    Full,
    /// Its bytes would take the queue past `limits.ingest_queue_bytes`.
    Bytes,
    /// The processing thread is gone (shutting down).
    Closed,
}

/// The sending side; cloned into every subscriber callback.
pub struct IngestTx<T> {
    tx: SyncSender<Inbound<T>>,
    bytes: Arc<AtomicUsize>,
    max_bytes: usize,
}

impl<T> Clone for IngestTx<T> {
    fn clone(&self) -> Self {
        Self {
            tx: self.tx.clone(),
            bytes: Arc::clone(&self.bytes),
            max_bytes: self.max_bytes,
        }
    }
}

/// The processing thread's side.
pub struct IngestRx<T> {
    rx: Receiver<Inbound<T>>,
    bytes: Arc<AtomicUsize>,
}

/// A queue of at most `max_messages` messages holding at most `max_bytes` payload bytes.
pub fn queue<T>(max_messages: usize, max_bytes: usize) -> (IngestTx<T>, IngestRx<T>) {
    let (tx, rx) = mpsc::sync_channel(max_messages);
    let bytes = Arc::new(AtomicUsize::new(0));
    (
        IngestTx {
            tx,
            bytes: Arc::clone(&bytes),
            max_bytes,
        },
        IngestRx { rx, bytes },
    )
}

impl<T> IngestTx<T> {
    /// Queues `item` holding `len` bytes, or sheds it whole; never blocks.
    pub fn offer(&self, item: T, len: usize) -> Result<(), Shed> {
        let max = self.max_bytes;
        self.bytes
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |queued| {
                queued.checked_add(len).filter(|&n| n <= max)
            })
            .map_err(|_| Shed::Bytes)?;
        match self
            .tx
            .try_send(Inbound::Message(item, len, Instant::now()))
        {
            Ok(()) => Ok(()),
            Err(e) => {
                self.bytes.fetch_sub(len, Ordering::AcqRel);
                Err(match e {
                    TrySendError::Full(_) => Shed::Full,
                    TrySendError::Disconnected(_) => Shed::Closed,
                })
            }
        }
    }

    /// Queues the stop marker behind everything already queued, waiting for room if need be.
    pub fn stop(&self) {
        let _ = self.tx.send(Inbound::Stop);
    }
}

impl<T> IngestRx<T> {
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Inbound<T>, RecvTimeoutError> {
        self.rx.recv_timeout(timeout)
    }

    /// Hands a handled message's bytes back to the bound.
    pub fn release(&self, len: usize) {
        self.bytes.fetch_sub(len, Ordering::AcqRel);
    }

    /// Payload bytes queued now.
    pub fn queued_bytes(&self) -> usize {
        self.bytes.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sheds_by_bytes_and_by_count_and_releases() {
        let (tx, rx) = queue::<u32>(3, 100);
        assert_eq!(tx.offer(1, 60), Ok(()));
        // 60 + 50 > 100: shed whole, nothing reserved.
        assert_eq!(tx.offer(2, 50), Err(Shed::Bytes));
        assert_eq!(rx.queued_bytes(), 60);
        assert_eq!(tx.offer(3, 40), Ok(()));
        assert_eq!(tx.offer(4, 0), Ok(()));
        // Three messages queued: the count bound sheds, and gives its bytes back.
        assert_eq!(tx.offer(5, 0), Err(Shed::Full));
        assert_eq!(rx.queued_bytes(), 100);
        let Ok(Inbound::Message(1, n, _)) = rx.recv_timeout(Duration::ZERO) else {
            panic!("the first message comes first");
        };
        rx.release(n);
        assert_eq!(rx.queued_bytes(), 40);
        assert_eq!(tx.offer(6, 60), Ok(()));
        // A message larger than the whole bound never fits.
        assert_eq!(tx.offer(7, 101), Err(Shed::Bytes));
        // usize overflow is a shed, not a wrap.
        assert_eq!(tx.offer(8, usize::MAX), Err(Shed::Bytes));
        let mut order = Vec::new();
        while let Ok(Inbound::Message(m, n, _)) = rx.recv_timeout(Duration::ZERO) {
            order.push(m);
            rx.release(n);
        }
        assert_eq!(order, [3, 4, 6]);
        assert_eq!(rx.queued_bytes(), 0);
        drop(rx);
        assert_eq!(tx.offer(9, 0), Err(Shed::Closed));
    }
}
