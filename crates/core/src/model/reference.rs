use serde::{Deserialize, Serialize};

/// Statistics of the raw monitoring score on a reference run of the training environment.
///
/// Scores are normalised as `(score - mu) / max(sigma, sigma_floor)` before they reach a
/// detector; `sample` holds raw reference scores from which Prob CUSUM draws its seed values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceStats {
    pub mu: f64,
    /// Sample standard deviation (ddof=1).
    pub sigma: f64,
    /// The least spread the normalisation divides by (0: none, as in the paper). A fit that
    /// predicts its reference run almost exactly has a tiny `sigma`, and then an error that is
    /// small in absolute terms (2e-5 on Reacher's actions) becomes a 100-sigma alarm; the
    /// floor states how small an error may be and still not matter.
    pub sigma_floor: f64,
    /// How many reference scores the statistics came from.
    pub n: u64,
    pub sample: Vec<f64>,
}

/// Why given reference statistics (`mu`, `sigma` from a configuration or the command line)
/// cannot normalise scores. [`GivenStatsError::field`] names the value at fault, so each edge
/// can point at its own key or flag.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum GivenStatsError {
    #[error("must be finite, got {0}")]
    Mu(f64),
    #[error("must be finite and positive, got {0}")]
    Sigma(f64),
}

impl GivenStatsError {
    /// `mu` or `sigma`.
    pub fn field(&self) -> &'static str {
        match self {
            GivenStatsError::Mu(_) => "mu",
            GivenStatsError::Sigma(_) => "sigma",
        }
    }
}

impl ReferenceStats {
    /// Statistics stated rather than measured: no floor, no sample (so Prob CUSUM has no
    /// reference values to seed from). `mu` must be finite, `sigma` finite and positive: the
    /// rules every edge that accepts them applies through this one constructor.
    pub fn given(mu: f64, sigma: f64) -> Result<Self, GivenStatsError> {
        if !mu.is_finite() {
            return Err(GivenStatsError::Mu(mu));
        }
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(GivenStatsError::Sigma(sigma));
        }
        Ok(Self {
            mu,
            sigma,
            sigma_floor: 0.0,
            n: 0,
            sample: Vec::new(),
        })
    }

    /// Mean, sample standard deviation and the scores themselves as the sample. At least two
    /// finite scores with some spread are needed.
    pub fn from_scores(scores: &[f64]) -> Result<Self, String> {
        let n = scores.len();
        if n < 2 {
            return Err(format!("need at least 2 reference scores, got {n}"));
        }
        if scores.iter().any(|s| !s.is_finite()) {
            return Err("reference scores contain a non-finite value".into());
        }
        let mu = scores.iter().sum::<f64>() / n as f64;
        let var = scores.iter().map(|s| (s - mu) * (s - mu)).sum::<f64>() / (n - 1) as f64;
        let r = Self {
            mu,
            sigma: var.sqrt(),
            sigma_floor: 0.0,
            n: n as u64,
            sample: scores.to_vec(),
        };
        r.validate()?;
        Ok(r)
    }

    pub fn validate(&self) -> Result<(), String> {
        if !self.mu.is_finite() {
            return Err(format!("reference mu must be finite, got {}", self.mu));
        }
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(format!(
                "reference sigma must be finite and positive, got {} (constant reference scores?)",
                self.sigma
            ));
        }
        if !(self.sigma_floor.is_finite() && self.sigma_floor >= 0.0) {
            return Err(format!(
                "reference sigma floor must be finite and not negative, got {}",
                self.sigma_floor
            ));
        }
        if self.sample.iter().any(|s| !s.is_finite()) {
            return Err("reference sample contains a non-finite value".into());
        }
        Ok(())
    }

    /// The spread scores are divided by: `max(sigma, sigma_floor)`.
    #[inline]
    pub fn spread(&self) -> f64 {
        self.sigma.max(self.sigma_floor)
    }

    /// `(score - mu) / spread`.
    #[inline]
    pub fn normalise(&self, score: f64) -> f64 {
        (score - self.mu) / self.spread()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uses_sample_standard_deviation() {
        let r = ReferenceStats::from_scores(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(r.mu, 2.5);
        assert!((r.sigma - (5.0f64 / 3.0).sqrt()).abs() < 1e-15);
        assert_eq!(r.normalise(2.5), 0.0);
        assert!(ReferenceStats::from_scores(&[1.0, 1.0]).is_err());
        assert!(ReferenceStats::from_scores(&[1.0]).is_err());
        assert!(ReferenceStats::from_scores(&[1.0, f64::INFINITY]).is_err());
    }

    #[test]
    fn given_statistics_follow_one_rule() {
        let r = ReferenceStats::given(0.5, 2.0).unwrap();
        assert_eq!((r.mu, r.sigma, r.n, r.sample.len()), (0.5, 2.0, 0, 0));
        assert!(r.validate().is_ok());
        assert_eq!(
            ReferenceStats::given(f64::NAN, 1.0).unwrap_err().field(),
            "mu"
        );
        for sigma in [0.0, -1.0, f64::INFINITY] {
            assert_eq!(
                ReferenceStats::given(0.0, sigma).unwrap_err(),
                GivenStatsError::Sigma(sigma)
            );
        }
    }

    #[test]
    fn the_floor_bounds_the_spread_from_below() {
        let mut r = ReferenceStats::from_scores(&[1.0, 1.0 + 1e-6]).unwrap();
        assert!(r.normalise(2.0) > 1e5);
        r.sigma_floor = 0.5;
        assert_eq!(r.spread(), 0.5);
        assert!((r.normalise(2.0) - 2.0 * (1.0 - 0.5e-6)).abs() < 1e-12);
        r.sigma_floor = -1.0;
        assert!(r.validate().is_err());
    }
}
