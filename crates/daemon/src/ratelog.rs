//! Warnings about bad input, at most one line per reason per interval, so a publisher that
//! floods garbage cannot flood the log (the metrics still count every message).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use envdrift_core::wire::Reason;

#[derive(Debug)]
pub struct RateLog {
    interval: Duration,
    seen: HashMap<Reason, (Instant, u64)>,
}

impl RateLog {
    pub fn new(interval: Duration) -> Self {
        Self {
            interval,
            seen: HashMap::new(),
        }
    }

    /// Logs unless this reason was logged less than an interval ago; says how many were
    /// silenced since the last line. Returns whether it logged.
    pub fn warn(&mut self, reason: Reason, agent: &str, detail: &dyn std::fmt::Display) -> bool {
        let now = Instant::now();
        match self.seen.get_mut(&reason) {
            Some((last, silenced)) if now.duration_since(*last) < self.interval => {
                *silenced += 1;
                false
            }
            entry => {
                let silenced = entry.map_or(0, |(_, s)| *s);
                tracing::warn!(
                    reason = reason.as_str(),
                    agent,
                    silenced,
                    "rejected: {detail}"
                );
                self.seen.insert(reason, (now, 0));
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_reason_per_interval() {
        let mut log = RateLog::new(Duration::from_secs(3600));
        assert!(log.warn(Reason::Gap, "x", &"first"));
        assert!(!log.warn(Reason::Gap, "x", &"second"));
        assert!(log.warn(Reason::NoMonitor, "x", &"other reason"));
        let mut log = RateLog::new(Duration::ZERO);
        assert!(log.warn(Reason::Gap, "x", &"1"));
        assert!(log.warn(Reason::Gap, "x", &"2"));
    }
}
