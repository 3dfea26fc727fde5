//! The one parameter of each detector that sets how often it fires on an undrifted stream:
//! what a false-alarm calibration (`crate::calibrate`) searches over.
//!
//! Each detector has a threshold-like parameter whose effect on the false-alarm rate is
//! monotone: Page-Hinkley's `threshold` (higher: quieter), ADWIN's `delta`, KSWIN's `alpha` and
//! Prob CUSUM's `p_limit` (lower: quieter). The search runs on a logarithmic scale oriented so
//! that a larger position is always quieter, which lets one search serve every detector.

use super::{DetectorError, DetectorSpec};

/// Which way a detector's sensitivity parameter makes it quieter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quieter {
    /// A larger value fires less often (Page-Hinkley's threshold).
    Higher,
    /// A smaller value fires less often (a significance level: ADWIN's delta, KSWIN's alpha,
    /// Prob CUSUM's p_limit).
    Lower,
}

/// A detector's sensitivity parameter: its name, value, direction and the range the search
/// may try.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensitivity {
    /// river's name of the parameter.
    pub name: &'static str,
    pub value: f64,
    pub quieter: Quieter,
    /// The least and largest values the detector accepts that still mean something (open
    /// bounds of the detector's own checks pulled in a little).
    pub min: f64,
    pub max: f64,
}

impl Sensitivity {
    /// The position on the search's scale: `ln(value)` for `Higher`, `-ln(value)` for `Lower`,
    /// so a larger position is quieter either way.
    pub fn position_of(&self, value: f64) -> f64 {
        match self.quieter {
            Quieter::Higher => value.ln(),
            Quieter::Lower => -value.ln(),
        }
    }

    /// The value at a position of the search's scale (the inverse of [`position_of`]), kept
    /// within `min..=max`.
    ///
    /// [`position_of`]: Sensitivity::position_of
    pub fn value_at(&self, position: f64) -> f64 {
        let v = match self.quieter {
            Quieter::Higher => position.exp(),
            Quieter::Lower => (-position).exp(),
        };
        v.clamp(self.min, self.max)
    }

    /// The search range as positions, loud end first.
    pub fn positions(&self) -> (f64, f64) {
        let (a, b) = (self.position_of(self.min), self.position_of(self.max));
        (a.min(b), a.max(b))
    }
}

impl DetectorSpec {
    /// The parameter that sets this detector's false-alarm rate, with its current value.
    pub fn sensitivity(&self) -> Sensitivity {
        match self {
            DetectorSpec::PageHinkley(p) => Sensitivity {
                name: "threshold",
                value: p.threshold,
                quieter: Quieter::Higher,
                min: 1e-6,
                max: 1e12,
            },
            DetectorSpec::Adwin(p) => Sensitivity {
                name: "delta",
                value: p.delta,
                quieter: Quieter::Lower,
                min: 1e-300,
                max: 0.5,
            },
            DetectorSpec::Kswin(p) => Sensitivity {
                name: "alpha",
                value: p.alpha,
                quieter: Quieter::Lower,
                min: 1e-300,
                max: 0.5,
            },
            DetectorSpec::ProbCusum(p) => Sensitivity {
                name: "p_limit",
                value: p.p_limit,
                quieter: Quieter::Lower,
                min: 1e-300,
                max: 0.5,
            },
        }
    }

    /// This detector with its sensitivity parameter set to `value`; the other parameters keep
    /// theirs. A value the detector refuses is an error, as from the configuration.
    pub fn with_sensitivity(&self, value: f64) -> Result<Self, DetectorError> {
        let name = self.sensitivity().name;
        if !value.is_finite() || value <= 0.0 {
            return Err(DetectorError::Invalid {
                detector: self.name(),
                name,
                reason: format!("must be finite and > 0, got {value}"),
            });
        }
        let mut spec = self.clone();
        match &mut spec {
            DetectorSpec::PageHinkley(p) => p.threshold = value,
            DetectorSpec::Adwin(p) => p.delta = value,
            DetectorSpec::Kswin(p) => p.alpha = value,
            DetectorSpec::ProbCusum(p) => p.p_limit = value,
        }
        Ok(spec)
    }

    /// Whether `self` and `other` are the same detector in everything but the sensitivity
    /// parameter: then a calibration of one applies to the other.
    pub fn same_but_sensitivity(&self, other: &DetectorSpec) -> bool {
        let v = self.sensitivity().value;
        match other.with_sensitivity(v) {
            Ok(o) => o == *self,
            Err(_) => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detect::DetectorContext;

    #[test]
    fn every_detector_names_a_parameter_it_accepts_across_the_range() {
        for name in ["page-hinkley", "adwin", "kswin", "prob-cusum"] {
            let spec = DetectorSpec::default_for(name).unwrap();
            let s = spec.sensitivity();
            let ctx = DetectorContext {
                reference: Some(vec![0.0; 500].into()),
                ..Default::default()
            };
            for v in [s.min, s.value, s.max] {
                let tuned = spec.with_sensitivity(v).unwrap();
                assert_eq!(tuned.sensitivity().value, v, "{name}");
                tuned
                    .build(&ctx)
                    .unwrap_or_else(|e| panic!("{name} at {v}: {e}"));
            }
            // Named as the configuration names it.
            let by_name = spec
                .with_params(&[(s.name.to_string(), s.value.to_string())])
                .unwrap();
            assert_eq!(by_name, spec);
        }
    }

    #[test]
    fn positions_grow_towards_quieter_values_and_invert() {
        for name in ["page-hinkley", "adwin", "kswin", "prob-cusum"] {
            let s = DetectorSpec::default_for(name).unwrap().sensitivity();
            let (loud, quiet) = s.positions();
            assert!(loud < quiet);
            let p = s.position_of(s.value);
            assert!((s.value_at(p) - s.value).abs() <= 1e-12 * s.value, "{name}");
            let louder = s.value_at(p - 1.0);
            match s.quieter {
                Quieter::Higher => assert!(louder < s.value),
                Quieter::Lower => assert!(louder > s.value),
            }
        }
    }

    #[test]
    fn same_but_sensitivity_ignores_only_that_parameter() {
        let a = DetectorSpec::default_for("kswin").unwrap();
        let b = a.with_sensitivity(1e-7).unwrap();
        assert!(a.same_but_sensitivity(&b));
        let c = b
            .with_params(&[("window_size".into(), "200".into())])
            .unwrap();
        assert!(!a.same_but_sensitivity(&c));
        assert!(!a.same_but_sensitivity(&DetectorSpec::default_for("adwin").unwrap()));
        assert!(a.with_sensitivity(f64::NAN).is_err());
        assert!(a.with_sensitivity(0.0).is_err());
    }
}
