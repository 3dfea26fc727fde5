//! Simulated environments (ports of gymnasium's Pendulum-v1 and MountainCarContinuous-v0, with
//! the paper's drifts as parameters) and fixed controllers, for demos, tests and load.
//!
//! - [`Env`], [`EnvKind`], [`EnvParams`]: the environments, by name, with parameters settable
//!   by name (`g=10.5`).
//! - [`Pendulum`], [`MountainCar`]: the ports, matched against gymnasium to 1e-9 in
//!   `tests/sim.rs`.
//! - [`controllers`]: fixed deterministic policies that stand in for a trained agent.
//! - [`Rollout`]: a run of an environment under its controller, switching to a drifted
//!   environment at a given step, one transition at a time without allocating.
//!
//! See `docs/simulation.md`.

pub mod controllers;
mod env;
mod kinds;
mod mountain_car;
mod numpy_scalar;
mod pendulum;
mod rollout;

pub use controllers::{Controller, MountainCarVelocity, PendulumSwingUp, Policy};
pub use env::{Env, SimError, SimRng, Step, rng_from_seed};
pub use kinds::{EnvKind, EnvParams, SimEnv};
pub use mountain_car::{MountainCar, MountainCarParams};
pub use pendulum::{Pendulum, PendulumParams, angle_normalize};
pub use rollout::{Rollout, SimStep};
