//! Probabilistic CUSUM as the paper's authors ran it (`shared/paper/protocol.md`), in O(1)
//! memory.
//!
//! The authors keep a buffer seeded with `seed_size` values drawn without replacement from
//! the reference run, append every new value `x`, and test
//! `z = sum(x_i - mu) / (sigma sqrt(n))` over all `n` values held: `p = 1 - Phi(z)`
//! (greater), `Phi(z)` (less) or `2 (1 - Phi(|z|))` (two-sided); an alarm when
//! `p < p_limit`, after which the buffer is re-seeded with fresh reference values. Only the
//! sum and the count matter, so that is all we keep; the seed is drawn by selection sampling
//! (Knuth's algorithm S), one pass over the shared reference slice with no allocation.
//!
//! As for the river detectors, a detection takes effect at the next update: the sum restarts
//! from a fresh seed drawn with the same (continuing) generator. `reset()` restarts the
//! generator from its seed, as if just built. With `seed_size = 0` no reference is needed
//! and the sum starts empty; with `seed_size > 0` a reference sample of at least that many
//! values is required, and building without one is an error.

use std::sync::Arc;

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use serde::{Deserialize, Serialize};

use super::state::{finite, probability, same_params};
use super::{Detector, DetectorError, DetectorState, StateError};

/// The tail Prob CUSUM tests (`greater`: the score rises under drift).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Alternative {
    Greater,
    Less,
    #[serde(alias = "two_sided")]
    TwoSided,
}

/// Prob CUSUM's parameters (the authors' defaults); checked by [`ProbCusum::new`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProbCusumParams {
    pub p_limit: f64,
    /// Reference mean of the values fed in (0 for normalised scores).
    pub mu: f64,
    /// Reference standard deviation of the values fed in (1 for normalised scores).
    pub sigma: f64,
    /// How many reference values seed the running sum, drawn without replacement, at start
    /// and after every alarm (the authors used 200).
    pub seed_size: usize,
    /// `None`: follow the monitor's drift direction, or `greater` when there is none.
    pub alternative: Option<Alternative>,
    /// `None`: the context's seed.
    pub seed: Option<u64>,
}

impl ProbCusumParams {
    /// The authors' settings, which the paper ran with.
    pub const PAPER: Self = Self {
        p_limit: 0.05,
        mu: 0.0,
        sigma: 1.0,
        seed_size: 200,
        alternative: None,
        seed: None,
    };
}

/// envdrift's defaults: the authors' with `p_limit` 0.001. At 0.05 the test alarms once in
/// twenty quiet looks at a sum that is re-tested every step; 0.001 cuts the learned policies'
/// false alarms by a third to a half (docs/evaluation-history.md, "Detector parameters").
impl Default for ProbCusumParams {
    fn default() -> Self {
        Self {
            p_limit: 0.001,
            ..Self::PAPER
        }
    }
}

/// The CLI spelling of a Prob CUSUM alternative.
fn alternative_name(alt: Alternative) -> &'static str {
    match alt {
        Alternative::Greater => "greater",
        Alternative::Less => "less",
        Alternative::TwoSided => "two-sided",
    }
}

const NAME: &str = "prob-cusum";

/// What a running Prob CUSUM detector holds, for checkpoints: the running sum and count, the
/// last p-value and the generator that draws the next seed (the reference sample itself is
/// the model's, named by the model's id).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbCusumState {
    /// The parameters it ran with, `alternative` and `seed` resolved.
    pub params: ProbCusumParams,
    pub rng: Pcg64,
    pub sum: f64,
    pub n: u64,
    pub p_value: f64,
    /// A detection is pending: the next update re-seeds.
    pub drift: bool,
}

/// A running Prob CUSUM detector.
#[derive(Debug, Clone)]
pub struct ProbCusum {
    p_limit: f64,
    mu: f64,
    sigma: f64,
    seed_size: usize,
    alternative: Alternative,
    reference: Option<Arc<[f64]>>,
    seed: u64,
    rng: Pcg64,
    /// `sum(x_i - mu)` over the seed values and every value since.
    sum: f64,
    n: u64,
    p_value: f64,
    drift: bool,
}

impl ProbCusum {
    /// `alternative` is already resolved against the monitor's direction.
    pub fn new(
        params: &ProbCusumParams,
        alternative: Alternative,
        reference: Option<Arc<[f64]>>,
        seed: u64,
    ) -> Result<Self, DetectorError> {
        let invalid = |name: &'static str, reason: String| DetectorError::Invalid {
            detector: NAME,
            name,
            reason,
        };
        if !(params.p_limit > 0.0 && params.p_limit < 1.0) {
            return Err(invalid(
                "p_limit",
                format!("must be in (0, 1), got {}", params.p_limit),
            ));
        }
        if !params.mu.is_finite() {
            return Err(invalid("mu", format!("must be finite, got {}", params.mu)));
        }
        if !(params.sigma.is_finite() && params.sigma > 0.0) {
            return Err(invalid(
                "sigma",
                format!("must be finite and > 0, got {}", params.sigma),
            ));
        }
        if params.seed_size > 0 {
            let Some(r) = reference.as_deref() else {
                return Err(DetectorError::MissingReference {
                    detector: NAME,
                    reason: format!(
                        "seed_size = {} needs reference values to seed from (give a \
                         reference sample, or set seed_size=0 to start unseeded)",
                        params.seed_size
                    ),
                });
            };
            if r.len() < params.seed_size {
                return Err(DetectorError::MissingReference {
                    detector: NAME,
                    reason: format!(
                        "seed_size = {} but the reference sample holds only {} values",
                        params.seed_size,
                        r.len()
                    ),
                });
            }
            if let Some(i) = r.iter().position(|v| !v.is_finite()) {
                return Err(DetectorError::MissingReference {
                    detector: NAME,
                    reason: format!("reference value {i} is not finite"),
                });
            }
        }
        let mut pc = Self {
            p_limit: params.p_limit,
            mu: params.mu,
            sigma: params.sigma,
            seed_size: params.seed_size,
            alternative,
            reference,
            seed,
            rng: Pcg64::seed_from_u64(seed),
            sum: 0.0,
            n: 0,
            p_value: 1.0,
            drift: false,
        };
        pc.reseed();
        Ok(pc)
    }

    /// The last p-value (1 before any value).
    pub fn p_value(&self) -> f64 {
        self.p_value
    }

    /// Values held: the seed values plus every value since the last (re-)seed.
    pub fn count(&self) -> u64 {
        self.n
    }

    fn resolved_params(&self) -> ProbCusumParams {
        ProbCusumParams {
            p_limit: self.p_limit,
            mu: self.mu,
            sigma: self.sigma,
            seed_size: self.seed_size,
            alternative: Some(self.alternative),
            seed: Some(self.seed),
        }
    }

    /// A copy of this detector carrying on from `s`, once `s` is checked.
    fn restored(&self, s: ProbCusumState) -> Result<Self, StateError> {
        same_params(NAME, &s.params, &self.resolved_params())?;
        finite(NAME, "sum", &[s.sum])?;
        probability(NAME, "p_value", s.p_value)?;
        Ok(Self {
            rng: s.rng,
            sum: s.sum,
            n: s.n,
            p_value: s.p_value,
            drift: s.drift,
            ..self.clone()
        })
    }

    /// Restarts the sum from `seed_size` reference values drawn without replacement
    /// (selection sampling: each value is taken with probability needed / remaining).
    fn reseed(&mut self) {
        self.sum = 0.0;
        self.n = 0;
        self.drift = false;
        let Some(reference) = self.reference.as_deref() else {
            return;
        };
        let total = reference.len();
        let mut needed = self.seed_size.min(total);
        for (t, &v) in reference.iter().enumerate() {
            if needed == 0 {
                break;
            }
            let remaining = (total - t) as f64;
            let u: f64 = self.rng.random();
            if remaining * u < needed as f64 {
                self.sum += v - self.mu;
                self.n += 1;
                needed -= 1;
            }
        }
    }
}

/// Standard normal upper tail `1 - Phi(z)`, precise far into the tails.
fn normal_sf(z: f64) -> f64 {
    0.5 * statrs::function::erf::erfc(z / std::f64::consts::SQRT_2)
}

impl Detector for ProbCusum {
    fn update(&mut self, x: f64) -> Result<bool, DetectorError> {
        super::check_finite(NAME, x)?;
        if self.drift {
            self.reseed();
        }
        self.sum += x - self.mu;
        self.n += 1;
        let z = self.sum / (self.sigma * (self.n as f64).sqrt());
        self.p_value = match self.alternative {
            Alternative::Greater => normal_sf(z),
            Alternative::Less => normal_sf(-z),
            Alternative::TwoSided => 2.0 * normal_sf(z.abs()),
        };
        self.drift = self.p_value < self.p_limit;
        Ok(self.drift)
    }

    fn reset(&mut self) {
        self.rng = Pcg64::seed_from_u64(self.seed);
        self.reseed();
        self.p_value = 1.0;
    }

    fn cancel_reset(&mut self) {
        self.drift = false;
    }

    fn name(&self) -> &'static str {
        NAME
    }

    fn params(&self) -> Vec<(&'static str, String)> {
        vec![
            ("p_limit", self.p_limit.to_string()),
            ("mu", self.mu.to_string()),
            ("sigma", self.sigma.to_string()),
            ("seed_size", self.seed_size.to_string()),
            (
                "alternative",
                alternative_name(self.alternative).to_string(),
            ),
            ("seed", self.seed.to_string()),
        ]
    }

    fn state(&self) -> DetectorState {
        DetectorState::ProbCusum(ProbCusumState {
            params: self.resolved_params(),
            rng: self.rng.clone(),
            sum: self.sum,
            n: self.n,
            p_value: self.p_value,
            drift: self.drift,
        })
    }

    fn with_state(&self, state: DetectorState) -> Result<Box<dyn Detector>, StateError> {
        match state {
            DetectorState::ProbCusum(s) => Ok(Box::new(self.restored(s)?)),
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

    fn params(seed_size: usize) -> ProbCusumParams {
        ProbCusumParams {
            seed_size,
            ..Default::default()
        }
    }

    fn normals(seed: u64, n: usize) -> Vec<f64> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..n).map(|_| StandardNormal.sample(&mut rng)).collect()
    }

    /// The authors' algorithm with an explicit, growing buffer, to check the O(1) form.
    fn buffered(seed: &[f64], xs: &[f64], mu: f64, sigma: f64, alt: Alternative) -> Vec<f64> {
        let mut buf: Vec<f64> = seed.to_vec();
        let mut ps = Vec::new();
        for &x in xs {
            buf.push(x);
            let n = buf.len() as f64;
            let z = buf.iter().map(|v| v - mu).sum::<f64>() / (sigma * n.sqrt());
            let phi = |z: f64| 0.5 * statrs::function::erf::erfc(-z / std::f64::consts::SQRT_2);
            ps.push(match alt {
                Alternative::Greater => 1.0 - phi(z),
                Alternative::Less => phi(z),
                Alternative::TwoSided => 2.0 * (1.0 - phi(z.abs())),
            });
        }
        ps
    }

    #[test]
    fn matches_the_growing_buffer_form() {
        let xs = normals(1, 300);
        for alt in [
            Alternative::Greater,
            Alternative::Less,
            Alternative::TwoSided,
        ] {
            let p = ProbCusumParams {
                mu: 0.1,
                sigma: 1.3,
                p_limit: 1e-300,
                ..params(0)
            };
            let mut d = ProbCusum::new(&p, alt, None, 0).unwrap();
            let want = buffered(&[], &xs, 0.1, 1.3, alt);
            for (x, w) in xs.iter().zip(want) {
                d.update(*x).unwrap();
                assert!(
                    (d.p_value() - w).abs() <= 1e-12 + 1e-9 * w,
                    "{alt:?}: {} vs {w}",
                    d.p_value()
                );
            }
        }
    }

    #[test]
    fn seed_is_drawn_without_replacement_from_the_reference() {
        // Distinct powers of two: the seeded sum identifies exactly which values were drawn.
        let reference: Arc<[f64]> = (0..40).map(|i| 2f64.powi(i)).collect();
        let mut d = ProbCusum::new(&params(10), Alternative::Greater, Some(reference), 9).unwrap();
        assert_eq!(d.count(), 10);
        let bits = d.sum as u64;
        assert_eq!(bits as f64, d.sum);
        assert_eq!(bits.count_ones(), 10);
        // Re-seeding after reset repeats the draw; the continuing generator gives another.
        let first = d.sum;
        d.reset();
        assert_eq!(d.sum, first);
        d.reseed();
        assert_ne!(d.sum, first);
        assert_eq!((d.sum as u64).count_ones(), 10);
    }

    #[test]
    fn every_reference_value_is_equally_likely() {
        // Powers of two again, so each draw's sum says which values it took.
        let reference: Arc<[f64]> = (0..20).map(|i| 2f64.powi(i)).collect();
        let mut counts = [0u32; 20];
        let mut d = ProbCusum::new(&params(5), Alternative::Greater, Some(reference), 3).unwrap();
        let trials = 20_000;
        for _ in 0..trials {
            d.reseed();
            let bits = d.sum as u64;
            assert_eq!(bits.count_ones(), 5);
            for (i, c) in counts.iter_mut().enumerate() {
                *c += ((bits >> i) & 1) as u32;
            }
        }
        // Each value is drawn with probability 5/20; the sd of a frequency is about 0.003.
        for (i, &c) in counts.iter().enumerate() {
            let f = c as f64 / trials as f64;
            assert!(
                (f - 0.25).abs() < 0.02,
                "value {i} drawn with frequency {f}"
            );
        }
    }

    #[test]
    fn fires_on_a_shift_and_reseeds_at_the_next_update() {
        let reference: Arc<[f64]> = normals(2, 4000).into();
        let mut d = ProbCusum::new(
            &params(200),
            Alternative::Greater,
            Some(reference.clone()),
            4,
        )
        .unwrap();
        let mut first = None;
        for (i, x) in normals(3, 2000).into_iter().enumerate() {
            if d.update(x + 1.0).unwrap() {
                first = Some(i);
                break;
            }
        }
        let first = first.expect("a one-sigma shift must be caught");
        assert!(first < 100, "{first}");
        d.update(0.0).unwrap();
        assert_eq!(d.count(), 201);
    }

    #[test]
    fn less_watches_decreases() {
        let mut up = ProbCusum::new(&params(0), Alternative::Greater, None, 0).unwrap();
        let mut down = ProbCusum::new(&params(0), Alternative::Less, None, 0).unwrap();
        let (mut fu, mut fd) = (false, false);
        for _ in 0..50 {
            fu |= up.update(-1.0).unwrap();
            fd |= down.update(-1.0).unwrap();
        }
        assert!(!fu && fd);
    }

    #[test]
    fn needs_a_reference_when_seeded() {
        let err = ProbCusum::new(&params(200), Alternative::Greater, None, 0).unwrap_err();
        assert!(matches!(err, DetectorError::MissingReference { .. }));
        assert!(err.to_string().contains("seed_size=0"), "{err}");
        let short: Arc<[f64]> = vec![0.0; 10].into();
        assert!(ProbCusum::new(&params(200), Alternative::Greater, Some(short), 0).is_err());
        let bad: Arc<[f64]> = vec![0.0, f64::NAN, 1.0].into();
        assert!(ProbCusum::new(&params(2), Alternative::Greater, Some(bad), 0).is_err());
    }

    #[test]
    fn non_finite_is_rejected_and_state_kept() {
        let mut d = ProbCusum::new(&params(0), Alternative::Greater, None, 0).unwrap();
        d.update(0.5).unwrap();
        assert!(d.update(f64::NAN).is_err());
        assert_eq!((d.count(), d.sum), (1, 0.5));
    }

    #[test]
    fn rejects_bad_parameters() {
        for p in [
            ProbCusumParams {
                p_limit: 0.0,
                ..params(0)
            },
            ProbCusumParams {
                sigma: 0.0,
                ..params(0)
            },
            ProbCusumParams {
                mu: f64::NAN,
                ..params(0)
            },
        ] {
            assert!(matches!(
                ProbCusum::new(&p, Alternative::Greater, None, 0),
                Err(DetectorError::Invalid { .. })
            ));
        }
    }
}
