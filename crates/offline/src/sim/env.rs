//! What every simulated environment offers, the environments by name, and their parameters.

use std::str::FromStr;

use rand::SeedableRng;

use super::mountain_car::{MountainCar, MountainCarParams};
use super::pendulum::{Pendulum, PendulumParams};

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

/// The simulated environments, by the names the command line uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvKind {
    /// gymnasium's Pendulum-v1.
    Pendulum,
    /// gymnasium's MountainCarContinuous-v0.
    MountainCar,
}

impl EnvKind {
    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Pendulum => "pendulum",
            EnvKind::MountainCar => "mountain-car",
        }
    }

    pub fn obs_dim(self) -> usize {
        match self {
            EnvKind::Pendulum => 3,
            EnvKind::MountainCar => 2,
        }
    }

    pub fn action_dim(self) -> usize {
        1
    }
}

impl std::fmt::Display for EnvKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EnvKind {
    type Err = SimError;

    /// Accepts our names and gymnasium's ids.
    fn from_str(s: &str) -> Result<Self, SimError> {
        match s {
            "pendulum" | "Pendulum-v1" => Ok(EnvKind::Pendulum),
            "mountain-car" | "MountainCarContinuous-v0" => Ok(EnvKind::MountainCar),
            _ => Err(SimError::UnknownEnv(s.to_string())),
        }
    }
}

/// The parameters of one environment, settable by name (`--param g=10.5`).
#[derive(Debug, Clone, PartialEq)]
pub enum EnvParams {
    Pendulum(PendulumParams),
    MountainCar(MountainCarParams),
}

impl EnvParams {
    /// gymnasium's defaults, time limits included.
    pub fn defaults(kind: EnvKind) -> Self {
        match kind {
            EnvKind::Pendulum => EnvParams::Pendulum(PendulumParams::default()),
            EnvKind::MountainCar => EnvParams::MountainCar(MountainCarParams::default()),
        }
    }

    /// The paper's drifted environment: Pendulum with gravity 10.5; MountainCar with a leftward
    /// wind of `max(N(0.35, 0.015), 0)` per step.
    pub fn paper_drift(kind: EnvKind) -> Self {
        match kind {
            EnvKind::Pendulum => EnvParams::Pendulum(PendulumParams {
                g: 10.5,
                ..PendulumParams::default()
            }),
            EnvKind::MountainCar => EnvParams::MountainCar(MountainCarParams {
                wind: 0.35,
                ..MountainCarParams::default()
            }),
        }
    }

    pub fn kind(&self) -> EnvKind {
        match self {
            EnvParams::Pendulum(_) => EnvKind::Pendulum,
            EnvParams::MountainCar(_) => EnvKind::MountainCar,
        }
    }

    /// The parameter names this environment knows.
    pub fn names(&self) -> &'static [&'static str] {
        match self {
            EnvParams::Pendulum(_) => PendulumParams::NAMES,
            EnvParams::MountainCar(_) => MountainCarParams::NAMES,
        }
    }

    /// A parameter's value by name (`max_episode_steps`: 0 for no limit).
    pub fn get(&self, name: &str) -> Option<f64> {
        match self {
            EnvParams::Pendulum(p) => p.get(name),
            EnvParams::MountainCar(p) => p.get(name),
        }
    }

    /// The parameters that differ from gymnasium's defaults, as `name=value` (for reports).
    pub fn describe_changes(&self) -> String {
        let defaults = EnvParams::defaults(self.kind());
        let changed: Vec<String> = self
            .names()
            .iter()
            .filter_map(|&n| match (self.get(n), defaults.get(n)) {
                (Some(v), Some(d)) if v != d => Some(format!("{n}={v}")),
                _ => None,
            })
            .collect();
        if changed.is_empty() {
            "defaults".to_string()
        } else {
            changed.join(" ")
        }
    }

    /// Sets one parameter from its textual value; checks the value alone (ranges that involve
    /// two parameters are checked by [`EnvParams::build`]).
    pub fn set(&mut self, name: &str, value: &str) -> Result<(), SimError> {
        let known = self.names();
        if !known.contains(&name) {
            return Err(SimError::UnknownParam {
                env: self.kind().name(),
                name: name.to_string(),
                known: known.join(", "),
            });
        }
        let v: f64 = value.trim().parse().map_err(|_| SimError::BadParam {
            name: name.to_string(),
            value: value.to_string(),
            reason: "not a number",
        })?;
        if !v.is_finite() {
            return Err(SimError::bad(name, v, "not a finite number"));
        }
        match self {
            EnvParams::Pendulum(p) => p.set(name, v),
            EnvParams::MountainCar(p) => p.set(name, v),
        }
    }

    /// These parameters with `overrides` (name, value) applied in order.
    pub fn with<K: AsRef<str>, V: AsRef<str>>(
        mut self,
        overrides: &[(K, V)],
    ) -> Result<Self, SimError> {
        for (k, v) in overrides {
            self.set(k.as_ref(), v.as_ref())?;
        }
        self.validate()?;
        Ok(self)
    }

    pub fn validate(&self) -> Result<(), SimError> {
        match self {
            EnvParams::Pendulum(p) => p.validate(),
            EnvParams::MountainCar(p) => p.validate(),
        }
    }

    /// An environment with these parameters, not yet reset.
    pub fn build(&self) -> Result<SimEnv, SimError> {
        Ok(match self {
            EnvParams::Pendulum(p) => SimEnv::Pendulum(Pendulum::new(p.clone())?),
            EnvParams::MountainCar(p) => SimEnv::MountainCar(MountainCar::new(p.clone())?),
        })
    }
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

/// Any of the simulated environments, without dynamic dispatch.
#[derive(Debug, Clone)]
pub enum SimEnv {
    Pendulum(Pendulum),
    MountainCar(MountainCar),
}

impl SimEnv {
    pub fn kind(&self) -> EnvKind {
        match self {
            SimEnv::Pendulum(_) => EnvKind::Pendulum,
            SimEnv::MountainCar(_) => EnvKind::MountainCar,
        }
    }
}

impl Env for SimEnv {
    fn obs(&self) -> &[f64] {
        match self {
            SimEnv::Pendulum(e) => e.obs(),
            SimEnv::MountainCar(e) => e.obs(),
        }
    }

    fn reset(&mut self, rng: &mut SimRng) {
        match self {
            SimEnv::Pendulum(e) => e.reset(rng),
            SimEnv::MountainCar(e) => e.reset(rng),
        }
    }

    fn step(&mut self, action: &[f64], rng: &mut SimRng) -> Result<Step, SimError> {
        match self {
            SimEnv::Pendulum(e) => e.step(action, rng),
            SimEnv::MountainCar(e) => e.step(action, rng),
        }
    }

    fn elapsed(&self) -> u64 {
        match self {
            SimEnv::Pendulum(e) => e.elapsed(),
            SimEnv::MountainCar(e) => e.elapsed(),
        }
    }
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
