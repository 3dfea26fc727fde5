//! KSWIN (Raab, Heusinger and Schleif 2020), as river 0.26.1 runs it
//! (`river/drift/kswin.py`): a sliding window of `window_size` values; once full, every
//! update draws `stat_size` values uniformly without replacement from the older
//! `window_size - stat_size` and tests them against the `stat_size` most recent with a
//! two-sample KS test. Drift when `p <= alpha` and the statistic exceeds 0.1.
//!
//! Differences from river, on purpose: the draw uses a seeded PCG generator (river uses
//! Python's `random.Random`, so individual draws, and hence detection indices, differ; the
//! distribution of the test is the same), and nothing is allocated per update (a ring buffer,
//! a partial Fisher-Yates shuffle on a persistent permutation, preallocated sort buffers).
//! As in river, a detection empties the window at the next update and re-seeds the
//! generator.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use super::ks::{KsWorkspace, ks_2samp_sorted};
use serde::{Deserialize, Serialize};

use super::state::{finite, invalid, probability, same_params};
use super::{Detector, DetectorError, DetectorState, StateError};

/// KSWIN's parameters, by river's names; checked by [`Kswin::new`]. The defaults are
/// envdrift's: river's ([`KswinParams::RIVER`]) with a window of 500 and a test sample of 100.
/// river's window of 100 is shorter than an episode of most environments, so the test compares
/// phases of one episode and fires on the undrifted runs 1.8-3.3 times per 3,000 steps; 500
/// covers several (docs/evaluation-history.md, "Detector parameters").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KswinParams {
    pub alpha: f64,
    pub window_size: usize,
    pub stat_size: usize,
    /// `None`: the context's seed.
    pub seed: Option<u64>,
}

impl KswinParams {
    /// river's defaults, which the paper ran with.
    pub const RIVER: Self = Self {
        alpha: 0.005,
        window_size: 100,
        stat_size: 30,
        seed: None,
    };
}

impl Default for KswinParams {
    fn default() -> Self {
        Self {
            window_size: 500,
            stat_size: 100,
            ..Self::RIVER
        }
    }
}

const NAME: &str = "kswin";

/// river's second condition: a detection needs a KS statistic above this.
const MIN_STATISTIC: f64 = 0.1;

/// What a running KSWIN detector holds, for checkpoints: the window (oldest first), the
/// generator and the permutation its draws shuffle (it persists across draws, so the next
/// draw depends on it), and the last test's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KswinState {
    /// The parameters it ran with, `seed` resolved.
    pub params: KswinParams,
    pub rng: Pcg64,
    pub window: Vec<f64>,
    pub perm: Vec<usize>,
    pub statistic: f64,
    pub p_value: f64,
    /// A detection is pending: the next update empties the window.
    pub drift: bool,
}

/// A running KSWIN detector.
#[derive(Debug, Clone)]
pub struct Kswin {
    alpha: f64,
    window_size: usize,
    stat_size: usize,
    seed: u64,
    rng: Pcg64,
    /// Ring buffer of the last `window_size` values; `head` is the oldest once full.
    window: Vec<f64>,
    head: usize,
    len: usize,
    /// A permutation of `0..window_size - stat_size`; its first `stat_size` entries are the
    /// draw after each partial shuffle.
    perm: Vec<usize>,
    sampled: Vec<f64>,
    recent: Vec<f64>,
    ws: KsWorkspace,
    statistic: f64,
    p_value: f64,
    drift: bool,
}

impl Kswin {
    pub fn new(params: &KswinParams, seed: u64) -> Result<Self, DetectorError> {
        let invalid = |name: &'static str, reason: String| DetectorError::Invalid {
            detector: NAME,
            name,
            reason,
        };
        if !(params.alpha > 0.0 && params.alpha < 1.0) {
            return Err(invalid(
                "alpha",
                format!("must be in (0, 1), got {}", params.alpha),
            ));
        }
        if params.stat_size == 0 {
            return Err(invalid("stat_size", "must be at least 1".into()));
        }
        if params.window_size > 1 << 24 {
            return Err(invalid(
                "window_size",
                format!("must be at most 16777216, got {}", params.window_size),
            ));
        }
        // river draws stat_size values without replacement from the older
        // window_size - stat_size, so those must be at least stat_size.
        if params.window_size < 2 * params.stat_size {
            return Err(invalid(
                "window_size",
                format!(
                    "must be at least 2 * stat_size = {} (got window_size {}, stat_size {})",
                    2 * params.stat_size,
                    params.window_size,
                    params.stat_size
                ),
            ));
        }
        let older = params.window_size - params.stat_size;
        Ok(Self {
            alpha: params.alpha,
            window_size: params.window_size,
            stat_size: params.stat_size,
            seed,
            rng: Pcg64::seed_from_u64(seed),
            window: vec![0.0; params.window_size],
            head: 0,
            len: 0,
            perm: (0..older).collect(),
            sampled: vec![0.0; params.stat_size],
            recent: vec![0.0; params.stat_size],
            ws: KsWorkspace::with_capacity(params.stat_size),
            statistic: 0.0,
            p_value: 0.0,
            drift: false,
        })
    }

    /// The last test's p-value (0 before the window first fills, as in river).
    pub fn p_value(&self) -> f64 {
        self.p_value
    }

    /// The last test's KS statistic.
    pub fn statistic(&self) -> f64 {
        self.statistic
    }

    fn resolved_params(&self) -> KswinParams {
        KswinParams {
            alpha: self.alpha,
            window_size: self.window_size,
            stat_size: self.stat_size,
            seed: Some(self.seed),
        }
    }

    /// A copy of this detector carrying on from `s`, once `s` is checked.
    fn restored(&self, s: KswinState) -> Result<Self, StateError> {
        same_params(NAME, &s.params, &self.resolved_params())?;
        if s.window.len() > self.window_size {
            return Err(invalid(
                NAME,
                "window",
                format!(
                    "holds {} values, more than window_size = {}",
                    s.window.len(),
                    self.window_size
                ),
            ));
        }
        finite(NAME, "window", &s.window)?;
        probability(NAME, "p_value", s.p_value)?;
        probability(NAME, "statistic", s.statistic)?;
        // A permutation of the older part's positions, or a draw would pick a value twice.
        let older = self.window_size - self.stat_size;
        let mut seen = vec![false; older];
        let is_permutation = s.perm.len() == older
            && s.perm.iter().all(|&i| match seen.get_mut(i) {
                Some(slot) if !*slot => {
                    *slot = true;
                    true
                }
                _ => false,
            });
        if !is_permutation {
            return Err(invalid(
                NAME,
                "perm",
                format!("is not a permutation of 0..{older}"),
            ));
        }
        let mut d = self.clone();
        d.rng = s.rng;
        d.head = 0;
        d.len = s.window.len();
        for (slot, v) in d.window.iter_mut().zip(&s.window) {
            *slot = *v;
        }
        d.perm = s.perm;
        d.statistic = s.statistic;
        d.p_value = s.p_value;
        d.drift = s.drift;
        Ok(d)
    }

    /// The value `i` places after the oldest in the window.
    fn at(&self, i: usize) -> f64 {
        let idx = (self.head + i) % self.window_size;
        self.window.get(idx).copied().unwrap_or(0.0)
    }

    fn test(&mut self) -> Result<bool, DetectorError> {
        let older = self.window_size - self.stat_size;
        for t in 0..self.stat_size {
            let r = self.rng.random_range(t..older);
            self.perm.swap(t, r);
        }
        for t in 0..self.stat_size {
            let pos = self.perm.get(t).copied().unwrap_or(0);
            let v = self.at(pos);
            if let Some(s) = self.sampled.get_mut(t) {
                *s = v;
            }
            let v = self.at(older + t);
            if let Some(s) = self.recent.get_mut(t) {
                *s = v;
            }
        }
        self.sampled.sort_unstable_by(f64::total_cmp);
        self.recent.sort_unstable_by(f64::total_cmp);
        let r = ks_2samp_sorted(&self.sampled, &self.recent, &mut self.ws).map_err(|e| {
            DetectorError::Invalid {
                detector: NAME,
                name: "stat_size",
                reason: e.to_string(),
            }
        })?;
        self.statistic = r.statistic;
        self.p_value = r.pvalue;
        Ok(r.pvalue <= self.alpha && r.statistic > MIN_STATISTIC)
    }
}

impl Detector for Kswin {
    fn update(&mut self, x: f64) -> Result<bool, DetectorError> {
        super::check_finite(NAME, x)?;
        if self.drift {
            self.reset();
        }
        if self.len < self.window_size {
            let idx = (self.head + self.len) % self.window_size;
            if let Some(slot) = self.window.get_mut(idx) {
                *slot = x;
            }
            self.len += 1;
        } else {
            if let Some(slot) = self.window.get_mut(self.head) {
                *slot = x;
            }
            self.head = (self.head + 1) % self.window_size;
        }
        self.drift = if self.len >= self.window_size {
            self.test()?
        } else {
            false
        };
        Ok(self.drift)
    }

    fn reset(&mut self) {
        self.head = 0;
        self.len = 0;
        self.rng = Pcg64::seed_from_u64(self.seed);
        self.statistic = 0.0;
        self.p_value = 0.0;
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
            ("alpha", self.alpha.to_string()),
            ("window_size", self.window_size.to_string()),
            ("stat_size", self.stat_size.to_string()),
            ("seed", self.seed.to_string()),
        ]
    }

    fn state(&self) -> DetectorState {
        DetectorState::Kswin(KswinState {
            params: self.resolved_params(),
            rng: self.rng.clone(),
            window: (0..self.len).map(|i| self.at(i)).collect(),
            perm: self.perm.clone(),
            statistic: self.statistic,
            p_value: self.p_value,
            drift: self.drift,
        })
    }

    fn with_state(&self, state: DetectorState) -> Result<Box<dyn Detector>, StateError> {
        match state {
            DetectorState::Kswin(s) => Ok(Box::new(self.restored(s)?)),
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
    use rand_distr::{Distribution, StandardNormal};

    fn kswin(seed: u64) -> Kswin {
        Kswin::new(&KswinParams::RIVER, seed).unwrap()
    }

    fn normals(seed: u64, n: usize) -> Vec<f64> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..n).map(|_| StandardNormal.sample(&mut rng)).collect()
    }

    #[test]
    fn silent_until_the_window_is_full() {
        let mut d = kswin(1);
        for i in 0..99 {
            assert!(!d.update(if i < 70 { 0.0 } else { 100.0 }).unwrap());
        }
        assert_eq!(d.p_value(), 0.0);
    }

    #[test]
    fn same_seed_same_detections() {
        let xs: Vec<f64> = normals(3, 3000)
            .into_iter()
            .enumerate()
            .map(|(i, x)| if i >= 1500 { x + 1.0 } else { x })
            .collect();
        let run = |seed| {
            let mut d = kswin(seed);
            xs.iter()
                .enumerate()
                .filter_map(|(i, &x)| d.update(x).unwrap().then_some(i))
                .collect::<Vec<_>>()
        };
        assert_eq!(run(11), run(11));
        assert!(!run(11).is_empty());
    }

    #[test]
    fn the_window_and_draw_are_river_shaped() {
        // Values 0..99: the 30 most recent are 70..99, the draw comes from 0..69.
        let mut d = kswin(5);
        for i in 0..100 {
            d.update(i as f64).unwrap();
        }
        assert_eq!(d.recent, (70..100).map(f64::from).collect::<Vec<_>>());
        assert!(d.sampled.iter().all(|&v| v < 70.0));
        let mut uniq = d.sampled.clone();
        uniq.dedup();
        assert_eq!(uniq.len(), 30, "drawn without replacement");
        // Disjoint samples: statistic 1, drift.
        assert_eq!(d.statistic(), 1.0);
        assert!(d.drift);
        // river empties the window at the next update.
        assert!(!d.update(0.0).unwrap());
        assert_eq!(d.len, 1);
    }

    #[test]
    fn non_finite_is_rejected_and_state_kept() {
        let mut d = kswin(1);
        d.update(1.0).unwrap();
        assert!(d.update(f64::INFINITY).is_err());
        assert_eq!(d.len, 1);
    }

    #[test]
    fn rejects_bad_parameters() {
        for p in [
            KswinParams {
                alpha: 0.0,
                ..Default::default()
            },
            KswinParams {
                stat_size: 0,
                ..Default::default()
            },
            KswinParams {
                window_size: 50,
                stat_size: 30,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                Kswin::new(&p, 0),
                Err(DetectorError::Invalid { .. })
            ));
        }
    }
}
