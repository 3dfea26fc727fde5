//! The HTTP server around the axum router: hyper's HTTP/1 connections with a header read
//! timeout, at most `http.max_connections` of them at once, and a graceful stop.
//!
//! Not `axum::serve`: it gives hyper no timer, so hyper's header read timeout never runs, and
//! it accepts without bound. Half-sent requests and idle keep-alive connections each held a
//! task and a file descriptor for good, and enough of them left none for `/livez` or Zenoh.
//! See `docs/operations.md`, "HTTP limits".

use std::io;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use prometheus_client::metrics::gauge::Gauge;
use tokio::net::TcpListener;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};

use crate::config::HttpConfig;
use crate::metrics::HttpConnections;

/// The longest request head, and about what one connection buffers while it reads one
/// (hyper's defaults: no head limit, about 400 KiB of buffer). The API's requests are a line
/// and a few headers; this keeps what a full set of half-sent heads holds near
/// `max_connections` x 64 KiB. A longer head is answered 431 and the connection closed.
const MAX_BUF: usize = 64 * 1024;

/// Connection slots of the probe listener (`http.probe_listen`): a probe is one short request,
/// so a handful answers any number of probers that are not hostile.
pub const PROBE_CONNECTIONS: usize = 16;

/// The probe listener's header read timeout: a probe sends its request at once, and a slot
/// held by anything slower is freed within this.
pub const PROBE_HEADER_TIMEOUT: Duration = Duration::from_secs(2);

/// Serves `app` on `listener` until `stop` turns true (or its sender is gone); then accepts no
/// more, lets each connection finish its request in flight and closes the idle ones, and
/// returns once every connection has ended.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: &HttpConfig,
    metrics: HttpConnections,
    mut stop: watch::Receiver<bool>,
) {
    let mut builder = http1::Builder::new();
    // hyper 1.13 runs this one timer from the accept to the first complete request head, and
    // from the end of each response to the next complete head; not while a response (a live
    // stream) is being written.
    builder
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_read_timeout)
        .max_buf_size(MAX_BUF)
        .max_header_size(MAX_BUF);
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let graceful = GracefulShutdown::new();
    loop {
        let accepted = tokio::select! {
            accepted = listener.accept() => accepted,
            _ = stop.wait_for(|v| *v) => break,
        };
        let stream = match accepted {
            Ok((stream, _peer)) => stream,
            Err(e) if is_connection_error(&e) => continue,
            Err(e) => {
                // Out of descriptors (EMFILE) or kernel memory: retrying at once would spin.
                tracing::error!(error = %e, "http accept failed; retrying in 1 s");
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs(1)) => continue,
                    _ = stop.wait_for(|v| *v) => break,
                }
            }
        };
        // At the cap the connection is closed at once rather than left in the listen backlog:
        // the client learns it now, the backlog cannot fill with connections that would each
        // wait a timeout once accepted, and a slot freed by a timeout goes to whoever connects
        // next (a health check) instead of to the oldest junk.
        let Ok(permit) = Arc::clone(&slots).try_acquire_owned() else {
            metrics.rejected.inc();
            drop(stream);
            continue;
        };
        let slot = Slot::take(permit, &metrics.open);
        let conn = graceful.watch(
            builder.serve_connection(TokioIo::new(stream), TowerToHyperService::new(app.clone())),
        );
        let timed_out = metrics.timed_out.clone();
        tokio::spawn(async move {
            if let Err(e) = conn.await {
                if e.is_timeout() {
                    timed_out.inc();
                } else {
                    tracing::debug!(error = %e, "http connection ended with an error");
                }
            }
            drop(slot);
        });
    }
    drop(listener);
    graceful.shutdown().await;
}

/// Errors of one connection that failed before it was accepted: nothing to wait for.
fn is_connection_error(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
    )
}

/// One of the `max_connections` slots, counted in `envdrift_http_connections` while held;
/// given back however the connection's task ends.
struct Slot {
    _permit: OwnedSemaphorePermit,
    open: Gauge,
}

impl Slot {
    fn take(permit: OwnedSemaphorePermit, open: &Gauge) -> Self {
        open.inc();
        Self {
            _permit: permit,
            open: open.clone(),
        }
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.open.dec();
    }
}
