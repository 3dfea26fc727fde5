//! What every simulated environment offers: the `Env` trait, its step, its errors and its
//! random generator. The environments by name and their parameters are `kinds.rs`.

use rand::SeedableRng;

/// The random generator of every simulation: PCG 128/64 (`rand_pcg::Pcg64`), seeded with
/// `seed_from_u64`. Runs are reproducible from a seed on any platform; they do not reproduce
/// numpy's generator, so a seeded gymnasium run and a seeded envdrift run start from different
/// states (the faithfulness test sets the initial state explicitly instead).
pub type SimRng = rand_pcg::Pcg64;

/// A generator for `seed`.
pub fn rng_from_seed(seed: u64) -> SimRng {
    SimRng::seed_from_u64(seed)
}

/// Why a simulation could not be built or stepped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("unknown environment `{0}` (known: pendulum, mountain-car)")]
    UnknownEnv(String),
    #[error("{env} has no parameter `{name}` (known: {known})")]
    UnknownParam {
        env: &'static str,
        name: String,
        known: String,
    },
    #[error("parameter {name} = {value}: {reason}")]
    BadParam {
        name: String,
        value: String,
        reason: &'static str,
    },
    #[error("the drifted environment is {drifted}, the training environment {train}")]
    KindMismatch {
        train: &'static str,
        drifted: &'static str,
    },
    #[error("action has {got} values, expected {expected}")]
    ActionDim { got: usize, expected: usize },
    #[error("action[{index}] is not a finite number")]
    NonFiniteAction { index: usize },
}

impl SimError {
    pub(crate) fn bad(name: &str, value: f64, reason: &'static str) -> Self {
        SimError::BadParam {
            name: name.to_string(),
            value: value.to_string(),
            reason,
        }
    }
}

/// What one step returned besides the new observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub reward: f64,
    /// The episode reached a terminal state of the MDP (MountainCar: the goal).
    pub terminated: bool,
    /// The episode was cut short (the time limit, as gymnasium's `TimeLimit` wrapper does).
    pub truncated: bool,
}

/// A gymnasium-style environment that owns its observation, so stepping allocates nothing.
///
/// Randomness (initial states, MountainCar's wind) comes from a generator the caller passes
/// in, so one seeded generator makes a whole run reproducible, drift switch included.
pub trait Env {
    /// The current observation: after `reset`, the initial one; after `step`, the next one.
    fn obs(&self) -> &[f64];
    fn action_dim(&self) -> usize {
        1
    }
    /// Starts a new episode from a random initial state.
    fn reset(&mut self, rng: &mut SimRng);
    /// Applies `action` (clipped to the action space, as gymnasium does).
    fn step(&mut self, action: &[f64], rng: &mut SimRng) -> Result<Step, SimError>;
    /// Steps taken since the last reset.
    fn elapsed(&self) -> u64;
}

/// Reads a `max_episode_steps` value: a whole number of steps, 0 for no limit.
pub(crate) fn episode_limit(name: &str, v: f64) -> Result<Option<u64>, SimError> {
    if v < 0.0 || v.fract() != 0.0 || v > 9.007_199_254_740_992e15 {
        return Err(SimError::bad(
            name,
            v,
            "expected a whole number of steps (0 for no limit)",
        ));
    }
    Ok(if v == 0.0 { None } else { Some(v as u64) })
}

/// The single action value of a one-dimensional action, checked.
pub(crate) fn scalar_action(action: &[f64]) -> Result<f64, SimError> {
    match action {
        [a] if a.is_finite() => Ok(*a),
        [_] => Err(SimError::NonFiniteAction { index: 0 }),
        _ => Err(SimError::ActionDim {
            got: action.len(),
            expected: 1,
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::kinds::{EnvKind, EnvParams};

    #[test]
    fn parses_names_and_rejects_unknown_ones() {
        assert_eq!("pendulum".parse::<EnvKind>(), Ok(EnvKind::Pendulum));
        assert_eq!(
            "MountainCarContinuous-v0".parse::<EnvKind>(),
            Ok(EnvKind::MountainCar)
        );
        assert!(matches!(
            "cartpole".parse::<EnvKind>(),
            Err(SimError::UnknownEnv(_))
        ));
    }

    #[test]
    fn params_by_name_with_clear_errors() {
        let p = EnvParams::defaults(EnvKind::Pendulum)
            .with(&[("g", "10.5")])
            .unwrap();
        assert_eq!(p, EnvParams::paper_drift(EnvKind::Pendulum));
        assert_eq!(p.describe_changes(), "g=10.5");
        assert_eq!(
            EnvParams::paper_drift(EnvKind::MountainCar).describe_changes(),
            "wind=0.35"
        );
        let q = EnvParams::defaults(EnvKind::MountainCar)
            .with(&[("max_episode_steps", "0")])
            .unwrap();
        assert_eq!(q.get("max_episode_steps"), Some(0.0));
        assert_eq!(q.describe_changes(), "max_episode_steps=0");
        let err = EnvParams::defaults(EnvKind::Pendulum)
            .with(&[("wind", "0.3")])
            .unwrap_err();
        assert!(err.to_string().contains("no parameter `wind`"), "{err}");
        assert!(err.to_string().contains("max_torque"), "{err}");
        for (name, value) in [
            ("g", "ten"),
            ("g", "inf"),
            ("m", "0"),
            ("l", "-1"),
            ("max_episode_steps", "2.5"),
            ("max_episode_steps", "-1"),
        ] {
            let err = EnvParams::defaults(EnvKind::Pendulum)
                .with(&[(name, value)])
                .unwrap_err();
            assert!(
                matches!(err, SimError::BadParam { .. }),
                "{name}={value}: {err}"
            );
            assert!(err.to_string().contains(name), "{err}");
        }
        let err = EnvParams::defaults(EnvKind::MountainCar)
            .with(&[("min_position", "0.7")])
            .unwrap_err();
        assert!(err.to_string().contains("min_position"), "{err}");
        assert!(
            EnvParams::defaults(EnvKind::MountainCar)
                .with(&[("wind_sd", "-0.1")])
                .is_err()
        );
    }

    #[test]
    fn actions_are_checked() {
        assert_eq!(scalar_action(&[0.5]), Ok(0.5));
        assert_eq!(
            scalar_action(&[f64::NAN]),
            Err(SimError::NonFiniteAction { index: 0 })
        );
        assert_eq!(
            scalar_action(&[0.0, 1.0]),
            Err(SimError::ActionDim {
                got: 2,
                expected: 1
            })
        );
    }
}
