//! The simulated environments by name (`EnvKind`), their parameters with the drift knobs
//! (`EnvParams`) and one type that is either (`SimEnv`).

use std::str::FromStr;

use super::env::{Env, SimError, SimRng, Step};
use super::mountain_car::{MountainCar, MountainCarParams};
use super::pendulum::{Pendulum, PendulumParams};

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
