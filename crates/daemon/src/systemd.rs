//! systemd integration (sd-notify): READY=1 once models are loaded and Zenoh is open,
//! STOPPING=1 when shutdown begins, and watchdog pings from the processing loop, so a stuck
//! loop (not merely a live process) gets the unit restarted. Without `NOTIFY_SOCKET` all of
//! this does nothing.

use std::time::{Duration, Instant};

use sd_notify::NotifyState;

pub fn ready() {
    notify(&[NotifyState::Ready, NotifyState::Status("watching agents")]);
}

pub fn stopping() {
    notify(&[
        NotifyState::Stopping,
        NotifyState::Status("draining queues"),
    ]);
}

pub fn reloading() {
    // systemd (>= 253) wants MONOTONIC_USEC with RELOADING=1.
    match NotifyState::monotonic_usec_now() {
        Ok(now) => notify(&[NotifyState::Reloading, now]),
        Err(_) => notify(&[NotifyState::Reloading]),
    }
}

pub fn reloaded(status: &str) {
    notify(&[NotifyState::Ready, NotifyState::Status(status)]);
}

fn notify(states: &[NotifyState<'_>]) {
    if std::env::var_os("NOTIFY_SOCKET").is_none() {
        return;
    }
    if let Err(e) = sd_notify::notify(states) {
        tracing::warn!(error = %e, "sd_notify failed");
    }
}

/// Pings the watchdog at half the interval systemd asked for (`WATCHDOG_USEC`).
#[derive(Debug)]
pub struct Watchdog {
    every: Option<Duration>,
    last: Instant,
}

impl Watchdog {
    pub fn from_env() -> Self {
        Self {
            every: sd_notify::watchdog_enabled().map(|d| d / 2),
            last: Instant::now(),
        }
    }

    /// How long the processing loop may wait for input before it must come back here.
    pub fn tick(&self) -> Duration {
        self.every.map_or(Duration::from_millis(200), |d| {
            d.min(Duration::from_millis(200))
        })
    }

    /// Call from the processing loop; cheap when no ping is due.
    pub fn maybe_ping(&mut self) {
        if let Some(every) = self.every
            && self.last.elapsed() >= every
        {
            notify(&[NotifyState::Watchdog]);
            self.last = Instant::now();
        }
    }
}
