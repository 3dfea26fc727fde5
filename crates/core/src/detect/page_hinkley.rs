//! Page-Hinkley test, as river 0.26.1 runs it (`river/drift/page_hinkley.py`).
//!
//! Two cumulative sums of the deviation from the running mean, one biased down by `delta`
//! (watching for an increase) and one biased up (watching for a decrease), each compared with
//! its running extreme. Every arithmetic step is written in river's order, so detection
//! indices reproduce river's bit for bit (`tests/conformance.rs`).

use serde::{Deserialize, Serialize};

use super::state::{finite, invalid, same_params};
use super::{Detector, DetectorError, DetectorState, StateError};

const NAME: &str = "page-hinkley";

/// Which way Page-Hinkley watches the mean move (river's `mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PageHinkleyMode {
    Up,
    Down,
    Both,
}

/// Page-Hinkley's parameters, by river's names; checked by [`PageHinkley::new`]. The defaults
/// are envdrift's: river's ([`PageHinkleyParams::RIVER`]) with a threshold of 100, which on
/// the learned policies' runs halves the false alarms for a longer delay (docs/evaluation-history.md,
/// "Detector parameters").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PageHinkleyParams {
    pub min_instances: u64,
    pub delta: f64,
    pub threshold: f64,
    pub alpha: f64,
    /// `None`: follow the monitor's drift direction, or river's `both` when there is none.
    pub mode: Option<PageHinkleyMode>,
}

impl PageHinkleyParams {
    /// river's defaults, which the paper ran with.
    pub const RIVER: Self = Self {
        min_instances: 30,
        delta: 0.005,
        threshold: 50.0,
        alpha: 1.0 - 1e-4,
        mode: None,
    };
}

impl Default for PageHinkleyParams {
    fn default() -> Self {
        Self {
            threshold: 100.0,
            ..Self::RIVER
        }
    }
}

/// river's spelling of a Page-Hinkley mode.
fn mode_name(mode: PageHinkleyMode) -> &'static str {
    match mode {
        PageHinkleyMode::Up => "up",
        PageHinkleyMode::Down => "down",
        PageHinkleyMode::Both => "both",
    }
}

/// What a running Page-Hinkley test has seen, for checkpoints: its running mean, the two
/// cumulative sums and their extremes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PageHinkleyState {
    /// The parameters it ran with, `mode` resolved.
    pub params: PageHinkleyParams,
    pub count: f64,
    pub mean: f64,
    pub sum_increase: f64,
    pub sum_decrease: f64,
    /// `+inf` until the first value, as in river.
    pub min_increase: f64,
    pub max_decrease: f64,
    /// A detection is pending: the next update starts from scratch.
    pub drift: bool,
}

/// A running Page-Hinkley test.
#[derive(Debug, Clone)]
pub struct PageHinkley {
    min_instances: u64,
    delta: f64,
    threshold: f64,
    alpha: f64,
    mode: PageHinkleyMode,
    /// river's `stats.Mean`: a float count and an incremental mean.
    count: f64,
    mean: f64,
    sum_increase: f64,
    sum_decrease: f64,
    min_increase: f64,
    max_decrease: f64,
    drift: bool,
}

impl PageHinkley {
    /// Checks the parameters; `mode` is already resolved against the monitor's direction.
    pub fn new(params: &PageHinkleyParams, mode: PageHinkleyMode) -> Result<Self, DetectorError> {
        let invalid = |name: &'static str, reason: String| DetectorError::Invalid {
            detector: NAME,
            name,
            reason,
        };
        if !params.delta.is_finite() || params.delta < 0.0 {
            return Err(invalid(
                "delta",
                format!("must be finite and >= 0, got {}", params.delta),
            ));
        }
        if !params.threshold.is_finite() || params.threshold <= 0.0 {
            return Err(invalid(
                "threshold",
                format!("must be finite and > 0, got {}", params.threshold),
            ));
        }
        if !(params.alpha > 0.0 && params.alpha <= 1.0) {
            return Err(invalid(
                "alpha",
                format!("must be in (0, 1], got {}", params.alpha),
            ));
        }
        let mut ph = Self {
            min_instances: params.min_instances,
            delta: params.delta,
            threshold: params.threshold,
            alpha: params.alpha,
            mode,
            count: 0.0,
            mean: 0.0,
            sum_increase: 0.0,
            sum_decrease: 0.0,
            min_increase: f64::INFINITY,
            max_decrease: -1.0,
            drift: false,
        };
        ph.reset();
        Ok(ph)
    }

    /// The mode in force (after resolving `None` against the drift direction).
    pub fn mode(&self) -> PageHinkleyMode {
        self.mode
    }

    fn resolved_params(&self) -> PageHinkleyParams {
        PageHinkleyParams {
            min_instances: self.min_instances,
            delta: self.delta,
            threshold: self.threshold,
            alpha: self.alpha,
            mode: Some(self.mode),
        }
    }

    /// A copy of this detector carrying on from `s`, once `s` is checked.
    fn restored(&self, s: PageHinkleyState) -> Result<Self, StateError> {
        same_params(NAME, &s.params, &self.resolved_params())?;
        if !(s.count >= 0.0 && s.count.fract() == 0.0 && s.count < 2f64.powi(53)) {
            return Err(invalid(
                NAME,
                "count",
                format!("must be a whole number >= 0, got {}", s.count),
            ));
        }
        finite(
            NAME,
            "mean, sums and max_decrease",
            &[s.mean, s.sum_increase, s.sum_decrease, s.max_decrease],
        )?;
        // Infinite only before the first value.
        if !(s.min_increase.is_finite() || (s.min_increase == f64::INFINITY && s.count == 0.0)) {
            return Err(invalid(
                NAME,
                "min_increase",
                format!("{} with {} values seen", s.min_increase, s.count),
            ));
        }
        Ok(Self {
            count: s.count,
            mean: s.mean,
            sum_increase: s.sum_increase,
            sum_decrease: s.sum_decrease,
            min_increase: s.min_increase,
            max_decrease: s.max_decrease,
            drift: s.drift,
            ..self.clone()
        })
    }
}

impl Detector for PageHinkley {
    fn update(&mut self, x: f64) -> Result<bool, DetectorError> {
        super::check_finite(NAME, x)?;
        if self.drift {
            self.reset();
        }
        // river: `n += w; mean += (w / n) * (x - mean)`.
        self.count += 1.0;
        self.mean += (1.0 / self.count) * (x - self.mean);
        let dev = x - self.mean;
        self.sum_increase = self.alpha * self.sum_increase + dev - self.delta;
        self.sum_decrease = self.alpha * self.sum_decrease + dev + self.delta;
        if self.sum_increase < self.min_increase {
            self.min_increase = self.sum_increase;
        }
        if self.sum_decrease > self.max_decrease {
            self.max_decrease = self.sum_decrease;
        }
        if self.count >= self.min_instances as f64 {
            let up = self.sum_increase - self.min_increase > self.threshold;
            let down = self.max_decrease - self.sum_decrease > self.threshold;
            self.drift = match self.mode {
                PageHinkleyMode::Up => up,
                PageHinkleyMode::Down => down,
                PageHinkleyMode::Both => up || down,
            };
        }
        Ok(self.drift)
    }

    fn reset(&mut self) {
        self.count = 0.0;
        self.mean = 0.0;
        self.sum_increase = 0.0;
        self.sum_decrease = 0.0;
        self.min_increase = f64::INFINITY;
        // river starts the running maximum of the decrease sum at -1, not -infinity.
        self.max_decrease = -1.0;
        self.drift = false;
    }

    fn cancel_reset(&mut self) {
        self.drift = false;
    }

    fn name(&self) -> &'static str {
        NAME
    }

    fn params(&self) -> Vec<(&'static str, String)> {
        vec![
            ("min_instances", self.min_instances.to_string()),
            ("delta", self.delta.to_string()),
            ("threshold", self.threshold.to_string()),
            ("alpha", self.alpha.to_string()),
            ("mode", mode_name(self.mode).to_string()),
        ]
    }

    fn state(&self) -> DetectorState {
        DetectorState::PageHinkley(PageHinkleyState {
            params: self.resolved_params(),
            count: self.count,
            mean: self.mean,
            sum_increase: self.sum_increase,
            sum_decrease: self.sum_decrease,
            min_increase: self.min_increase,
            max_decrease: self.max_decrease,
            drift: self.drift,
        })
    }

    fn with_state(&self, state: DetectorState) -> Result<Box<dyn Detector>, StateError> {
        match state {
            DetectorState::PageHinkley(s) => Ok(Box::new(self.restored(s)?)),
            other => Err(StateError::Kind {
                saved: other.name(),
                running: NAME,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ph(mode: PageHinkleyMode) -> PageHinkley {
        PageHinkley::new(&PageHinkleyParams::RIVER, mode).unwrap()
    }

    #[test]
    fn constant_stream_never_fires() {
        let mut d = ph(PageHinkleyMode::Both);
        for _ in 0..10_000 {
            assert!(!d.update(3.0).unwrap());
        }
    }

    #[test]
    fn step_up_fires_in_up_mode_not_in_down_mode() {
        let mut up = ph(PageHinkleyMode::Up);
        let mut down = ph(PageHinkleyMode::Down);
        let (mut fired_up, mut fired_down) = (false, false);
        for i in 0..2000 {
            let x = if i < 1000 { 0.0 } else { 5.0 };
            fired_up |= up.update(x).unwrap();
            fired_down |= down.update(x).unwrap();
        }
        assert!(fired_up);
        assert!(!fired_down);
    }

    #[test]
    fn resets_at_the_update_after_a_detection() {
        let mut d = ph(PageHinkleyMode::Up);
        let mut first = None;
        for i in 0..2000 {
            let x = if i < 100 { 0.0 } else { 10.0 };
            if d.update(x).unwrap() {
                first = Some(i);
                break;
            }
        }
        assert!(first.is_some());
        // The next update starts from scratch: fewer than min_instances values seen.
        assert!(!d.update(1000.0).unwrap());
        assert_eq!(d.count, 1.0);
        assert_eq!(d.mean, 1000.0);
    }

    #[test]
    fn non_finite_is_rejected_and_state_kept() {
        let mut d = ph(PageHinkleyMode::Both);
        d.update(1.0).unwrap();
        d.update(2.0).unwrap();
        let before = (d.count, d.mean, d.sum_increase, d.sum_decrease);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(matches!(
                d.update(bad),
                Err(DetectorError::NonFinite { .. })
            ));
        }
        assert_eq!(before, (d.count, d.mean, d.sum_increase, d.sum_decrease));
    }

    #[test]
    fn rejects_bad_parameters() {
        for p in [
            PageHinkleyParams {
                alpha: 0.0,
                ..Default::default()
            },
            PageHinkleyParams {
                alpha: 1.5,
                ..Default::default()
            },
            PageHinkleyParams {
                threshold: -1.0,
                ..Default::default()
            },
            PageHinkleyParams {
                delta: f64::NAN,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                PageHinkley::new(&p, PageHinkleyMode::Both),
                Err(DetectorError::Invalid { .. })
            ));
        }
    }
}
