use serde::{Deserialize, Serialize};

/// Statistics of the raw monitoring score on a reference run of the training environment.
///
/// Scores are normalised as `(score - mu) / sigma` before they reach a detector; `sample`
/// holds raw reference scores from which Prob CUSUM draws its seed values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReferenceStats {
    pub mu: f64,
    /// Sample standard deviation (ddof=1).
    pub sigma: f64,
    /// How many reference scores the statistics came from.
    pub n: u64,
    pub sample: Vec<f64>,
}

impl ReferenceStats {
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
        if self.sample.iter().any(|s| !s.is_finite()) {
            return Err("reference sample contains a non-finite value".into());
        }
        Ok(())
    }

    /// `(score - mu) / sigma`.
    #[inline]
    pub fn normalise(&self, score: f64) -> f64 {
        (score - self.mu) / self.sigma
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
}
