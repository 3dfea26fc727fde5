//! Drift detectors: each takes one value at a time and says whether the stream has drifted.
//!
//! All four follow river's semantics, parameter names and defaults, so results can be checked
//! against river (`tests/conformance.rs`): a detector that reports drift resets itself at the
//! next update. [`DetectorSpec`] is the serialisable description (CLI `--param NAME=VALUE`, the
//! daemon's TOML); [`DetectorSpec::build`] makes the running detector.

mod adwin;
pub mod ks;
mod kswin;
mod page_hinkley;
mod prob_cusum;
mod sensitivity;
mod spec;
mod state;

pub use adwin::{Adwin, AdwinParams, AdwinRow, AdwinState};
pub use kswin::{Kswin, KswinParams, KswinState};
pub use page_hinkley::{PageHinkley, PageHinkleyMode, PageHinkleyParams, PageHinkleyState};
pub use prob_cusum::{Alternative, ProbCusum, ProbCusumParams, ProbCusumState};
pub use sensitivity::{Quieter, Sensitivity};
pub use spec::{DetectorSpec, param_value};
pub(crate) use state::finite as finite_values;
pub use state::{DetectorState, StateError};

use std::sync::Arc;

/// A streaming drift detector.
pub trait Detector: Send + Sync + std::fmt::Debug {
    /// Feeds one value. `Ok(true)` means drift was detected at this value; the detector then
    /// resets itself at the next update, as river's do. A non-finite value is an error and
    /// leaves the detector's state untouched.
    fn update(&mut self, x: f64) -> Result<bool, DetectorError>;
    /// Forgets everything seen, as if just built (a seeded detector re-seeds).
    fn reset(&mut self);
    /// Cancels the reset that the last detection scheduled, so the detector keeps what it has
    /// seen (a detection the pipeline's sign filter dropped need not cost the evidence).
    fn cancel_reset(&mut self);
    /// The CLI name: `page-hinkley`, `adwin`, `kswin`, `prob-cusum`.
    fn name(&self) -> &'static str;
    /// The parameters in force, by river's names, for display and the model of record.
    fn params(&self) -> Vec<(&'static str, String)>;
    /// Everything the next outcome depends on, as data (for checkpoints).
    fn state(&self) -> DetectorState;
    /// This detector carrying on from `state`, as the detector that saved it would have: the
    /// state must be of the same kind and parameters, and its numbers must be ones the
    /// detector could hold. `self` is left as it was either way.
    fn with_state(&self, state: DetectorState) -> Result<Box<dyn Detector>, StateError>;
}

/// The guard every detector's `update` starts with: a non-finite value is an error and never
/// reaches the detector's state.
#[inline]
pub(crate) fn check_finite(detector: &'static str, value: f64) -> Result<(), DetectorError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(DetectorError::NonFinite { detector, value })
    }
}

/// Which way a monitor's score moves when the environment drifts. Prediction errors grow
/// (`Up`); average rewards fall (`Down`). Detectors whose direction is not set explicitly
/// (Page-Hinkley's `mode`, Prob CUSUM's `alternative`) follow it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DriftDirection {
    Up,
    Down,
}

/// What a detector may need beyond its parameters.
#[derive(Debug, Clone, Default)]
pub struct DetectorContext {
    /// The monitor's drift direction; `None` means river's own default (two-sided).
    pub direction: Option<DriftDirection>,
    /// Reference values on the detector's scale (normalised reference scores), used to seed
    /// Prob CUSUM. Shared, so a thousand agents hold one copy.
    pub reference: Option<Arc<[f64]>>,
    /// Seed for randomised detectors when their own `seed` parameter is not given.
    pub seed: u64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectorError {
    #[error("{detector}: input value {value} is not finite")]
    NonFinite { detector: &'static str, value: f64 },
    #[error("unknown detector `{0}` (expected page-hinkley, adwin, kswin or prob-cusum)")]
    UnknownDetector(String),
    #[error("{detector}: unknown parameter `{name}` (known: {known})")]
    UnknownParam {
        detector: &'static str,
        name: String,
        known: String,
    },
    #[error("{detector}: parameter `{name}`: cannot parse `{value}`: {reason}")]
    BadValue {
        detector: &'static str,
        name: String,
        value: String,
        reason: String,
    },
    #[error("{detector}: parameter `{name}`: {reason}")]
    Invalid {
        detector: &'static str,
        name: &'static str,
        reason: String,
    },
    #[error("{detector}: {reason}")]
    MissingReference {
        detector: &'static str,
        reason: String,
    },
}
