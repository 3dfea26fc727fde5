//! The false-alarm budget: how many undrifted steps the operator accepts between false alarms.

/// The budget envdrift calibrates to when none is given: 100,000 undrifted steps between false
/// alarms (docs/detectors.md, "False-alarm budget", says why: it is the largest budget that a
/// reference of a few hours' recording can show, and about 33 minutes at 50 Hz, so it is a
/// floor to raise with a longer reference, not a paging rate).
pub const DEFAULT_BUDGET: f64 = 100_000.0;

/// The smallest budget accepted: a detector that alarms more often than once per ten steps
/// is no detector.
pub const MIN_BUDGET: f64 = 10.0;

/// The largest budget accepted at all (about 6.3 years at 50 Hz); beyond it even a long
/// reference is resampled past meaning, and the search's runs would take days.
pub const MAX_BUDGET: f64 = 1e10;

/// Undrifted steps between false alarms (ARL0), checked: finite, at least [`MIN_BUDGET`], at
/// most [`MAX_BUDGET`].
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Budget(f64);

/// Why a budget was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BudgetError {
    #[error(
        "false-alarm budget `{0}` is not a number of steps (expected e.g. 100000, 1e5 or 100_000)"
    )]
    NotANumber(String),
    #[error(
        "false-alarm budget must be a finite number of steps between {MIN_BUDGET} and {MAX_BUDGET:e}, got {0}"
    )]
    OutOfRange(f64),
}

impl Budget {
    pub fn new(steps: f64) -> Result<Self, BudgetError> {
        if steps.is_finite() && (MIN_BUDGET..=MAX_BUDGET).contains(&steps) {
            Ok(Self(steps))
        } else {
            Err(BudgetError::OutOfRange(steps))
        }
    }

    /// A budget written in the code, for constants: unchecked (a const fn cannot return the
    /// error), so every constant made with it has a test that [`Budget::new`] accepts it.
    pub const fn const_steps(steps: f64) -> Self {
        Self(steps)
    }

    /// Steps between false alarms.
    pub fn steps(&self) -> f64 {
        self.0
    }

    /// False alarms per step: the rate the calibration aims at.
    pub fn rate(&self) -> f64 {
        1.0 / self.0
    }
}

impl Default for Budget {
    fn default() -> Self {
        Self(DEFAULT_BUDGET)
    }
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl std::str::FromStr for Budget {
    type Err = BudgetError;

    /// `100000`, `1e5` and `100_000` all read as 100,000 steps.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim().replace('_', "");
        let v: f64 = t
            .parse()
            .map_err(|_| BudgetError::NotANumber(s.to_string()))?;
        Self::new(v)
    }
}

/// `false_alarm_every = 100000`, `= 1e5` or `= "100_000"` in a configuration.
impl<'de> serde::Deserialize<'de> for Budget {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(serde::Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Number(f64),
            Text(String),
        }
        match Raw::deserialize(d)? {
            Raw::Number(v) => Budget::new(v),
            Raw::Text(t) => t.parse(),
        }
        .map_err(serde::de::Error::custom)
    }
}

impl serde::Serialize for Budget {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_usual_spellings() {
        for s in ["100000", "1e5", "100_000", " 100000.0 "] {
            assert_eq!(s.parse::<Budget>().unwrap().steps(), 100_000.0, "{s}");
        }
        assert_eq!(Budget::default().steps(), DEFAULT_BUDGET);
        assert_eq!(Budget::new(1e4).unwrap().rate(), 1e-4);
    }

    #[test]
    fn refuses_nonsense_naming_the_value() {
        for s in ["0", "-5", "NaN", "inf", "9", "1e11"] {
            let err = s.parse::<Budget>().unwrap_err();
            assert!(matches!(err, BudgetError::OutOfRange(_)), "{s}: {err}");
            assert!(err.to_string().contains("between 10"), "{err}");
        }
        let err = "often".parse::<Budget>().unwrap_err();
        assert!(err.to_string().contains("`often`"), "{err}");
    }

    #[test]
    fn reads_a_configuration_value() {
        for text in ["100000", "1e5", "\"100_000\""] {
            let b: Budget = serde_json::from_str(text).unwrap();
            assert_eq!(b.steps(), 1e5, "{text}");
        }
        let err = serde_json::from_str::<Budget>("-1").unwrap_err();
        assert!(err.to_string().contains("got -1"), "{err}");
    }
}
