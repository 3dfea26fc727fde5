use serde::{Deserialize, Serialize};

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

    /// The per-output term for error `e` and predictive variance `v` (latent plus noise).
    #[inline]
    pub fn term(&self, e: f64, v: f64) -> f64 {
        match self {
            ScoreKind::Mse => e * e,
            ScoreKind::Ssr => e * e / v,
            ScoreKind::Nlpd => 0.5 * (2.0 * std::f64::consts::PI * v).ln() + 0.5 * e * e / v,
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ScoreSettings {
    pub kind: ScoreKind,
    /// The first this-many transitions of each episode give no score. An episode starts in a
    /// state drawn by `reset()`, often far from where the policy keeps the system, so the
    /// first steps are poorly predicted in any environment (on Pendulum the first five steps
    /// scored ten times the rest); skipping them keeps that out of the detector. An episode
    /// starts at the first transition and after every transition marked terminated or
    /// truncated. 0 scores every step, as the paper does.
    pub skip_after_reset: u32,
}

impl ScoreSettings {
    /// The paper's scoring: the MSE of every step.
    pub const PAPER: ScoreSettings = ScoreSettings {
        kind: ScoreKind::Mse,
        skip_after_reset: 0,
    };

    pub fn describe(&self) -> String {
        format!(
            "{} (skip {} after reset)",
            self.kind.name(),
            self.skip_after_reset
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terms_and_names() {
        assert_eq!(ScoreKind::Mse.term(0.5, 4.0), 0.25);
        assert_eq!(ScoreKind::Ssr.term(0.5, 4.0), 0.0625);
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
}
