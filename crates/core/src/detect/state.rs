//! A detector's state as data, so a daemon can save what its detectors have learnt and take it
//! up again after a restart instead of refilling every window from nothing.
//!
//! Each detector defines its own state struct beside it (`PageHinkleyState`, ...): the
//! parameters it runs with (resolved: directions and seeds as built), the running sums, the
//! window or buckets, the random generator. [`DetectorState`] is the closed set of them, the
//! form a checkpoint stores. Restoring goes through [`super::Detector::with_state`], which
//! checks that the state is of the same detector with the same parameters and that its
//! numbers could have been produced by that detector (finite, window sizes in bounds), since a
//! state read from a file is input like any other.

use serde::{Deserialize, Serialize};

use super::{AdwinState, KswinState, PageHinkleyState, ProbCusumState};

/// The state of one running detector, by kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum DetectorState {
    PageHinkley(PageHinkleyState),
    Adwin(AdwinState),
    Kswin(KswinState),
    ProbCusum(ProbCusumState),
}

impl DetectorState {
    /// The CLI name of the detector the state belongs to.
    pub fn name(&self) -> &'static str {
        match self {
            DetectorState::PageHinkley(_) => "page-hinkley",
            DetectorState::Adwin(_) => "adwin",
            DetectorState::Kswin(_) => "kswin",
            DetectorState::ProbCusum(_) => "prob-cusum",
        }
    }
}

/// Why a saved state cannot be taken up. Nothing is changed when it is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    #[error("the state belongs to a {saved} detector, this one is {running}")]
    Kind {
        saved: &'static str,
        running: &'static str,
    },
    #[error(
        "{detector}: the state was saved with parameters {saved}, this detector runs {running}"
    )]
    Params {
        detector: &'static str,
        saved: String,
        running: String,
    },
    #[error("{owner}: {field} {reason}")]
    Invalid {
        owner: &'static str,
        field: &'static str,
        reason: String,
    },
}

/// The parameters a state was saved with must be those the detector runs with: the state
/// means nothing under other ones (a window of another length, another threshold).
pub(crate) fn same_params<P: PartialEq + std::fmt::Debug>(
    detector: &'static str,
    saved: &P,
    running: &P,
) -> Result<(), StateError> {
    if saved == running {
        Ok(())
    } else {
        Err(StateError::Params {
            detector,
            saved: format!("{saved:?}"),
            running: format!("{running:?}"),
        })
    }
}

/// Checks that every value of a field is finite.
pub(crate) fn finite(
    owner: &'static str,
    field: &'static str,
    values: &[f64],
) -> Result<(), StateError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(StateError::Invalid {
            owner,
            field,
            reason: format!("[{i}] is not finite ({})", values[i]),
        }),
    }
}

/// A probability as a detector reports it: in [0, 1].
pub(crate) fn probability(
    owner: &'static str,
    field: &'static str,
    p: f64,
) -> Result<(), StateError> {
    if (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(StateError::Invalid {
            owner,
            field,
            reason: format!("must be in [0, 1], got {p}"),
        })
    }
}

/// The error for any other broken rule of a state.
pub(crate) fn invalid(owner: &'static str, field: &'static str, reason: String) -> StateError {
    StateError::Invalid {
        owner,
        field,
        reason,
    }
}
