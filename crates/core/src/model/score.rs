use serde::{Deserialize, Serialize};

use crate::gp::GpModel;

/// How a GP monitor turns the prediction for one transition into a score. Every kind is a
/// mean over the GP's outputs `j` of a per-output term in the error `e_j = y_j - mu_j(x)`.
///
/// The paper scores the plain squared error, which ignores how sure the model is: on a fit as
/// tight as Reacher's (reference sd 2.3e-7) one unusual episode is a 100-sigma event. The other
/// two weigh the error by the GP's predictive variance `v_j(x) = var_j(x) + noise_j`, so an
/// input far from the training data, where the GP itself is unsure, scores less.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum ScoreKind {
    /// `e^2`: the paper's MSE.
    #[default]
    Mse,
    /// `e^2 / v`: the standardised squared residual (about 1 on data like the training data,
    /// if the model is calibrated).
    Ssr,
    /// `ln(2 pi v) / 2 + e^2 / (2 v)`: the negative log predictive density.
    Nlpd,
}

impl ScoreKind {
    pub const ALL: [ScoreKind; 3] = [ScoreKind::Mse, ScoreKind::Ssr, ScoreKind::Nlpd];

    pub fn name(&self) -> &'static str {
        match self {
            ScoreKind::Mse => "mse",
            ScoreKind::Ssr => "ssr",
            ScoreKind::Nlpd => "nlpd",
        }
    }

    /// Whether the score needs the predictive variance (costs `m^2` flops per output more).
    pub fn needs_variance(&self) -> bool {
        !matches!(self, ScoreKind::Mse)
    }

    /// The natural scale of the score, against which the reference floor and the compression
    /// are set: for the MSE, the error of a model that knows nothing (the GP's prior variance
    /// `outputscale + noise`, the targets' variance, averaged over outputs); the
    /// variance-weighed scores are already in units of the model's own uncertainty, so 1.
    pub fn natural_scale(&self, model: &GpModel) -> f64 {
        match self {
            ScoreKind::Mse => {
                model
                    .outputs
                    .iter()
                    .map(|g| g.kernel.outputscale + g.noise)
                    .sum::<f64>()
                    / model.outputs.len().max(1) as f64
            }
            ScoreKind::Ssr | ScoreKind::Nlpd => 1.0,
        }
    }

    /// The per-output term for error `e` and predictive variance `v` (latent plus noise).
    #[inline]
    pub fn term(&self, e: f64, v: f64) -> f64 {
        match self {
            ScoreKind::Mse => e * e,
            ScoreKind::Ssr => e * e / v,
            ScoreKind::Nlpd => 0.5 * (2.0 * std::f64::consts::PI * v).ln() + 0.5 * e * e / v,
        }
    }

    /// The part of [`ScoreKind::term`] that grows with the error, never negative: all of it
    /// for `mse` and `ssr`, `e^2 / (2 v)` for `nlpd` (its `ln(2 pi v) / 2` says how unsure
    /// the model is, not how wrong, and can be negative). Attribution's per-output terms
    /// (`monitor::attribution`) are these, so shares are of error, and between 0 and 1.
    #[inline]
    pub fn error_term(&self, e: f64, v: f64) -> f64 {
        match self {
            ScoreKind::Mse => e * e,
            ScoreKind::Ssr => e * e / v,
            ScoreKind::Nlpd => 0.5 * e * e / v,
        }
    }
}

impl std::str::FromStr for ScoreKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ScoreKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown score `{s}` (expected mse, ssr or nlpd)"))
    }
}

/// What a GP monitor scores, stored in the model because the reference statistics are of
/// exactly this score: changing it means recomputing them (`envdrift train`, or `eval`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ScoreSettings {
    pub kind: ScoreKind,
    /// The first this-many transitions of each episode give no score. An episode starts in a
    /// state drawn by `reset()`, often far from where the policy keeps the system, so the
    /// first steps are poorly predicted in any environment (on Pendulum the first five steps
    /// scored ten times the rest); skipping them keeps that out of the detector. An episode
    /// starts at the first transition and after every transition marked terminated or
    /// truncated. 0 scores every step, as the paper does.
    pub skip_after_reset: u32,
    /// Scores above this fraction of the score's natural scale ([`ScoreKind::natural_scale`])
    /// count logarithmically: the score becomes `ln(1 + s / (compress * scale))`; 0 leaves it
    /// as it is (the paper). A fit that is near-perfect almost everywhere still fails on a
    /// few inputs it cannot explain (on Pendulum, the steps at the speed limit, where the
    /// action leaves no trace in the state: 1% of the reference steps carried 99% of its
    /// summed MSE), and those few set the reference spread. The spread then hides every drift
    /// smaller than them (Pendulum's gravity change took 400 steps to detect). Compressing the
    /// large values keeps the spread to the common errors, while a score stays monotone in
    /// the error. Not for `nlpd`, which can be negative.
    pub compress: f64,
}

impl ScoreSettings {
    /// The paper's scoring: the MSE of every step.
    pub const PAPER: ScoreSettings = ScoreSettings {
        kind: ScoreKind::Mse,
        skip_after_reset: 0,
        compress: 0.0,
    };

    pub fn validate(&self) -> Result<(), String> {
        if !(self.compress.is_finite() && self.compress >= 0.0) {
            return Err(format!(
                "score compression must be a finite fraction >= 0, got {}",
                self.compress
            ));
        }
        if self.compress > 0.0 && self.kind == ScoreKind::Nlpd {
            return Err(
                "score compression needs a score that is never negative (mse or ssr), \
                        not nlpd"
                    .into(),
            );
        }
        Ok(())
    }

    /// These settings with score `kind`; a kind that takes no compression (`nlpd`) turns it
    /// off, so that choosing `nlpd` over envdrift's defaults works without a second flag.
    pub fn with_kind(self, kind: ScoreKind) -> Self {
        let compress = if kind == ScoreKind::Nlpd {
            0.0
        } else {
            self.compress
        };
        Self {
            kind,
            compress,
            ..self
        }
    }

    /// The absolute value at which compression starts for a model of this scale: `compress *
    /// scale`, 0 when off. Computed once per model, so a step pays one `ln_1p`.
    pub fn compress_at(&self, scale: f64) -> f64 {
        self.compress * scale
    }

    /// `raw` as the detector's score for a model whose [`ScoreSettings::compress_at`] is `at`.
    #[inline]
    pub fn compressed(raw: f64, at: f64) -> f64 {
        if at > 0.0 { (raw / at).ln_1p() } else { raw }
    }

    pub fn describe(&self) -> String {
        let mut d = format!(
            "{} (skip {} after reset)",
            self.kind.name(),
            self.skip_after_reset
        );
        if self.compress > 0.0 {
            d.push_str(&format!(", compressed above {:e} of scale", self.compress));
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terms_and_names() {
        assert_eq!(ScoreKind::Mse.term(0.5, 4.0), 0.25);
        assert_eq!(ScoreKind::Ssr.term(0.5, 4.0), 0.0625);
        for k in [ScoreKind::Mse, ScoreKind::Ssr] {
            assert_eq!(k.error_term(0.5, 4.0), k.term(0.5, 4.0));
        }
        assert_eq!(ScoreKind::Nlpd.error_term(0.5, 4.0), 0.03125);
        let nlpd = ScoreKind::Nlpd.term(0.0, 1.0 / (2.0 * std::f64::consts::PI));
        assert!(nlpd.abs() < 1e-15);
        for k in ScoreKind::ALL {
            assert_eq!(k.name().parse::<ScoreKind>(), Ok(k));
        }
        assert!(
            "rmse"
                .parse::<ScoreKind>()
                .unwrap_err()
                .contains("mse, ssr or nlpd")
        );
        assert_eq!(ScoreSettings::default(), ScoreSettings::PAPER);
    }

    #[test]
    fn compression_is_monotone_linear_near_zero_and_validated() {
        let s = ScoreSettings {
            compress: 0.1,
            ..ScoreSettings::PAPER
        };
        let at = s.compress_at(2.0);
        assert!((at - 0.2).abs() < 1e-15);
        // Small errors keep their size in units of `at`; large ones grow as their logarithm.
        let small = ScoreSettings::compressed(1e-6, at);
        assert!((small - 5e-6).abs() < 1e-10);
        let big = ScoreSettings::compressed(20.0, at);
        assert!((big - 101f64.ln()).abs() < 1e-12);
        let mut last = -1.0;
        for i in 0..100 {
            let v = ScoreSettings::compressed(i as f64 * 0.05, at);
            assert!(v > last);
            last = v;
        }
        assert_eq!(ScoreSettings::compressed(0.7, 0.0), 0.7);
        assert!(s.validate().is_ok());
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            let e = ScoreSettings { compress: bad, ..s }.validate().unwrap_err();
            assert!(e.contains("finite fraction"), "{e}");
        }
        let nlpd = ScoreSettings {
            kind: ScoreKind::Nlpd,
            ..s
        };
        assert!(nlpd.validate().unwrap_err().contains("not nlpd"));
        assert_eq!(s.with_kind(ScoreKind::Nlpd).compress, 0.0);
        assert_eq!(s.with_kind(ScoreKind::Ssr).compress, 0.1);
        assert!(s.describe().contains("compressed above 1e-1"));
    }
}
