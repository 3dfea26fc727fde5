use super::{Monitor, MonitorError, MonitorState};
use crate::data::TransitionRef;
use crate::detect::{DriftDirection, StateError};
use crate::model::MonitorKind;

/// AveStepRew-W: the mean of the last `W` step rewards. Gives no score until `W` rewards have
/// been seen (the paper's code pre-filled the window with reference rewards, which carried the
/// reference run into production; we do not).
///
/// The window runs across episode boundaries: it is a moving mean over steps.
#[derive(Debug, Clone)]
pub struct AvgRewardMonitor {
    window: Vec<f64>,
    next: usize,
    filled: bool,
    sum: f64,
    since_resum: usize,
}

impl AvgRewardMonitor {
    pub fn new(window: usize) -> Self {
        Self {
            window: vec![0.0; window.max(1)],
            next: 0,
            filled: false,
            sum: 0.0,
            since_resum: 0,
        }
    }
}

impl Monitor for AvgRewardMonitor {
    fn kind(&self) -> MonitorKind {
        MonitorKind::AvgReward {
            window: self.window.len(),
        }
    }

    fn direction(&self) -> DriftDirection {
        DriftDirection::Down
    }

    fn score(&mut self, tr: &TransitionRef<'_>) -> Result<Option<f64>, MonitorError> {
        if !tr.reward.is_finite() {
            return Err(MonitorError::NonFinite {
                field: "reward",
                index: 0,
            });
        }
        let w = self.window.len();
        let old = std::mem::replace(&mut self.window[self.next], tr.reward);
        self.sum += tr.reward - old;
        self.next = (self.next + 1) % w;
        self.filled |= self.next == 0;
        // The running sum drifts by rounding; recompute it exactly once per window.
        self.since_resum += 1;
        if self.since_resum >= w {
            self.sum = self.window.iter().sum();
            self.since_resum = 0;
        }
        Ok(self.filled.then(|| self.sum / w as f64))
    }

    fn reset(&mut self) {
        *self = Self::new(self.window.len());
    }

    fn state(&self) -> MonitorState {
        MonitorState::AvgReward {
            window: self.window.clone(),
            next: self.next,
            filled: self.filled,
            sum: self.sum,
            since_resum: self.since_resum,
        }
    }

    fn with_state(&self, state: MonitorState) -> Result<Box<dyn Monitor>, StateError> {
        const OWNER: &str = "avg-reward monitor";
        let bad = |field, reason| StateError::Invalid {
            owner: OWNER,
            field,
            reason,
        };
        let MonitorState::AvgReward {
            window,
            next,
            filled,
            sum,
            since_resum,
        } = state
        else {
            return Err(bad("state", format!("is a {} monitor's", state.name())));
        };
        let w = self.window.len();
        if window.len() != w {
            return Err(bad(
                "window",
                format!("holds {} rewards, this monitor's {w}", window.len()),
            ));
        }
        if next >= w || since_resum >= w {
            return Err(bad(
                "next, since_resum",
                format!("{next} and {since_resum} must be below the window {w}"),
            ));
        }
        crate::detect::finite_values(OWNER, "window", &window)?;
        crate::detect::finite_values(OWNER, "sum", &[sum])?;
        Ok(Box::new(Self {
            window,
            next,
            filled,
            sum,
            since_resum,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(m: &mut AvgRewardMonitor, r: f64) -> Option<f64> {
        let tr = TransitionRef {
            obs: &[],
            action: &[],
            reward: r,
            next_obs: &[],
            terminated: false,
            truncated: false,
        };
        m.score(&tr).unwrap()
    }

    #[test]
    fn moving_mean_after_warm_up() {
        let mut m = AvgRewardMonitor::new(3);
        assert_eq!(step(&mut m, 1.0), None);
        assert_eq!(step(&mut m, 2.0), None);
        assert_eq!(step(&mut m, 3.0), Some(2.0));
        assert_eq!(step(&mut m, 6.0), Some(11.0 / 3.0));
        m.reset();
        assert_eq!(step(&mut m, 1.0), None);
    }

    #[test]
    fn stays_exact_over_long_runs() {
        let mut m = AvgRewardMonitor::new(7);
        let mut last = None;
        for i in 0..100_000 {
            last = step(&mut m, ((i * 7919) % 1000) as f64 * 1e-3 + 1e6);
        }
        let exact: f64 = (100_000 - 7..100_000)
            .map(|i| ((i * 7919) % 1000) as f64 * 1e-3 + 1e6)
            .sum::<f64>()
            / 7.0;
        assert!((last.unwrap() - exact).abs() < 1e-9);
    }

    proptest::proptest! {
        #[test]
        fn equals_the_naive_mean_of_the_last_window(
            rewards in proptest::collection::vec(-100.0f64..100.0, 1..300),
            window in 1usize..40,
        ) {
            let mut m = AvgRewardMonitor::new(window);
            for (i, &r) in rewards.iter().enumerate() {
                let got = step(&mut m, r);
                if i + 1 < window {
                    proptest::prop_assert_eq!(got, None);
                } else {
                    let naive = rewards[i + 1 - window..=i].iter().sum::<f64>() / window as f64;
                    let got = got.unwrap();
                    proptest::prop_assert!((got - naive).abs() < 1e-9, "{} vs {}", got, naive);
                }
            }
        }
    }
}
