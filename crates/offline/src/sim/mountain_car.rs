//! gymnasium's MountainCarContinuous-v0
//! (`gymnasium/envs/classic_control/continuous_mountain_car.py`), operation for operation,
//! with its `TimeLimit` of 999 steps, its constants as parameters and the paper's leftward
//! wind.
//!
//! gymnasium stores the state as float32 after every step (but as float64 right after
//! `reset()`), and its step mixes Python floats with numpy float32/float64 scalars, whose
//! precision under numpy 2's promotion rules depends on the operand types. The port mirrors
//! that with [`Np`], which is what makes it match gymnasium to 1e-9 rather than to float32
//! resolution (see `tests/sim.rs`).

use rand::RngExt;
use rand_distr::StandardNormal;

use super::env::{Env, SimError, SimRng, Step, episode_limit, scalar_action};
use super::numpy_scalar::Np;

/// MountainCarContinuous-v0's constants, plus the wind the paper's drift adds.
#[derive(Debug, Clone, PartialEq)]
pub struct MountainCarParams {
    /// Engine power: the clipped action (minus the wind) is multiplied by it.
    pub power: f64,
    /// Speed limit; the velocity is clipped to `[-max_speed, max_speed]`.
    pub max_speed: f64,
    /// The left wall: the car stops there (inelastic collision).
    pub min_position: f64,
    pub max_position: f64,
    /// The episode terminates once the position reaches it (with velocity >= goal_velocity).
    pub goal_position: f64,
    pub goal_velocity: f64,
    /// Mean of the leftward wind force; 0 for none (the default). When non-zero, each step
    /// `max(N(wind, wind_sd), 0)` is subtracted from the clipped action before the power.
    pub wind: f64,
    /// Standard deviation of the wind force.
    pub wind_sd: f64,
    /// Steps after which an episode is truncated; `None` for no limit.
    pub max_episode_steps: Option<u64>,
}

impl Default for MountainCarParams {
    fn default() -> Self {
        Self {
            power: 0.0015,
            max_speed: 0.07,
            min_position: -1.2,
            max_position: 0.6,
            goal_position: 0.45,
            goal_velocity: 0.0,
            wind: 0.0,
            wind_sd: 0.015,
            max_episode_steps: Some(999),
        }
    }
}

impl MountainCarParams {
    pub const NAMES: &'static [&'static str] = &[
        "power",
        "max_speed",
        "min_position",
        "max_position",
        "goal_position",
        "goal_velocity",
        "wind",
        "wind_sd",
        "max_episode_steps",
    ];

    pub(crate) fn set(&mut self, name: &str, v: f64) -> Result<(), SimError> {
        match name {
            "power" => self.power = v,
            "max_speed" if v > 0.0 => self.max_speed = v,
            "max_speed" => return Err(SimError::bad(name, v, "must be positive")),
            "min_position" => self.min_position = v,
            "max_position" => self.max_position = v,
            "goal_position" => self.goal_position = v,
            "goal_velocity" => self.goal_velocity = v,
            "wind" => self.wind = v,
            "wind_sd" if v >= 0.0 => self.wind_sd = v,
            "wind_sd" => return Err(SimError::bad(name, v, "must not be negative")),
            "max_episode_steps" => self.max_episode_steps = episode_limit(name, v)?,
            _ => {
                return Err(SimError::UnknownParam {
                    env: "mountain-car",
                    name: name.to_string(),
                    known: Self::NAMES.join(", "),
                });
            }
        }
        Ok(())
    }

    /// A parameter's value by name (`max_episode_steps`: 0 for no limit).
    pub fn get(&self, name: &str) -> Option<f64> {
        Some(match name {
            "power" => self.power,
            "max_speed" => self.max_speed,
            "min_position" => self.min_position,
            "max_position" => self.max_position,
            "goal_position" => self.goal_position,
            "goal_velocity" => self.goal_velocity,
            "wind" => self.wind,
            "wind_sd" => self.wind_sd,
            "max_episode_steps" => self.max_episode_steps.unwrap_or(0) as f64,
            _ => return None,
        })
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        for (name, v) in [
            ("power", self.power),
            ("max_speed", self.max_speed),
            ("min_position", self.min_position),
            ("max_position", self.max_position),
            ("goal_position", self.goal_position),
            ("goal_velocity", self.goal_velocity),
            ("wind", self.wind),
            ("wind_sd", self.wind_sd),
        ] {
            if !v.is_finite() {
                return Err(SimError::bad(name, v, "not a finite number"));
            }
        }
        if self.max_speed <= 0.0 {
            return Err(SimError::bad(
                "max_speed",
                self.max_speed,
                "must be positive",
            ));
        }
        if self.wind_sd < 0.0 {
            return Err(SimError::bad(
                "wind_sd",
                self.wind_sd,
                "must not be negative",
            ));
        }
        if self.min_position >= self.max_position {
            return Err(SimError::bad(
                "min_position",
                self.min_position,
                "must be below max_position",
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
pub struct MountainCar {
    params: MountainCarParams,
    position: Np,
    velocity: Np,
    elapsed: u64,
    obs: [f64; 2],
}

impl MountainCar {
    /// A car at rest at -0.5; call [`Env::reset`] (or [`MountainCar::reset_to`]) first.
    pub fn new(params: MountainCarParams) -> Result<Self, SimError> {
        params.validate()?;
        let mut env = Self {
            params,
            position: Np::F64(-0.5),
            velocity: Np::F64(0.0),
            elapsed: 0,
            obs: [0.0; 2],
        };
        env.update_obs();
        Ok(env)
    }

    pub fn params(&self) -> &MountainCarParams {
        &self.params
    }

    /// Starts an episode from a given float64 state, as `env.unwrapped.state = ...` after
    /// `reset()`.
    pub fn reset_to(&mut self, position: f64, velocity: f64) {
        self.position = Np::F64(position);
        self.velocity = Np::F64(velocity);
        self.elapsed = 0;
        self.update_obs();
    }

    /// The state `(position, velocity)`: float32 values after a step, float64 after a reset.
    pub fn state(&self) -> (f64, f64) {
        (self.position.value(), self.velocity.value())
    }

    fn update_obs(&mut self) {
        self.obs = [
            f64::from(self.position.to_f32()),
            f64::from(self.velocity.to_f32()),
        ];
    }
}

impl Env for MountainCar {
    fn obs(&self) -> &[f64] {
        &self.obs
    }

    /// Position uniform in [-0.6, -0.4) (numpy's `low + (high - low) * u`, from our generator),
    /// velocity 0.
    fn reset(&mut self, rng: &mut SimRng) {
        let position = -0.6 + (-0.4 - -0.6) * rng.random::<f64>();
        self.reset_to(position, 0.0);
    }

    fn step(&mut self, action: &[f64], rng: &mut SimRng) -> Result<Step, SimError> {
        let a = scalar_action(action)?;
        let p = &self.params;
        // force = min(max(action[0], min_action), max_action): Python's max/min return the
        // Python float bound when they clip, the numpy float64 action otherwise.
        let force = if -1.0 > a { Np::Py(-1.0) } else { Np::F64(a) };
        let mut force = if 1.0 < force.value() {
            Np::Py(1.0)
        } else {
            force
        };
        if p.wind != 0.0 {
            let z: f64 = rng.sample(StandardNormal);
            force = force.sub(Np::Py((p.wind + p.wind_sd * z).max(0.0)));
        }
        // velocity += force * power - 0.0025 * math.cos(3 * position)
        let gravity = 0.0025 * Np::Py(3.0).mul(self.position).value().cos();
        let mut velocity = self
            .velocity
            .add(force.mul(Np::Py(p.power)).sub(Np::Py(gravity)));
        if velocity.gt(Np::Py(p.max_speed)) {
            velocity = Np::Py(p.max_speed);
        }
        if velocity.lt(Np::Py(-p.max_speed)) {
            velocity = Np::Py(-p.max_speed);
        }
        let mut position = self.position.add(velocity);
        if position.gt(Np::Py(p.max_position)) {
            position = Np::Py(p.max_position);
        }
        if position.lt(Np::Py(p.min_position)) {
            position = Np::Py(p.min_position);
        }
        if position.eq(Np::Py(p.min_position)) && velocity.lt(Np::Py(0.0)) {
            velocity = Np::Py(0.0);
        }
        let terminated =
            position.ge(Np::Py(p.goal_position)) && velocity.ge(Np::Py(p.goal_velocity));
        let bonus = if terminated { 100.0 } else { 0.0 };
        // reward -= math.pow(action[0], 2) * 0.1, on the unclipped action
        let reward = bonus - a.powf(2.0) * 0.1;
        // self.state = np.array([position, velocity], dtype=np.float32)
        self.position = Np::F32(position.to_f32());
        self.velocity = Np::F32(velocity.to_f32());
        let truncated = p.max_episode_steps.is_some_and(|n| self.elapsed + 1 >= n);
        self.elapsed += 1;
        self.update_obs();
        Ok(Step {
            reward,
            terminated,
            truncated,
        })
    }

    fn elapsed(&self) -> u64 {
        self.elapsed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::env::rng_from_seed;

    fn car(params: MountainCarParams) -> MountainCar {
        MountainCar::new(params).unwrap()
    }

    #[test]
    fn resets_are_seeded_and_in_range() {
        let mut a = car(MountainCarParams::default());
        let mut b = a.clone();
        let (mut ra, mut rb) = (rng_from_seed(3), rng_from_seed(3));
        for _ in 0..100 {
            a.reset(&mut ra);
            b.reset(&mut rb);
            assert_eq!(a.state(), b.state());
            let (x, v) = a.state();
            assert!((-0.6..-0.4).contains(&x) && v == 0.0);
            // the first observation is float32, the state float64
            assert_eq!(a.obs()[0], f64::from(x as f32));
        }
    }

    #[test]
    fn terminates_at_the_goal_and_truncates_at_999() {
        let mut env = car(MountainCarParams::default());
        let mut rng = rng_from_seed(0);
        env.reset_to(-0.5, 0.0);
        let mut last = None;
        for t in 1..=999 {
            let v = env.obs()[1];
            let s = env
                .step(&[if v >= 0.0 { 1.0 } else { -1.0 }], &mut rng)
                .unwrap();
            if s.terminated {
                assert!(s.reward > 99.0);
                assert!(env.obs()[0] >= 0.45_f32 as f64);
                last = Some(t);
                break;
            }
            assert!(!s.truncated);
        }
        assert!(last.is_some_and(|t| t < 200), "{last:?}");
        env.reset_to(-0.5, 0.0);
        for t in 1..=999 {
            let s = env.step(&[0.0], &mut rng).unwrap();
            assert!(!s.terminated);
            assert_eq!(s.truncated, t == 999, "step {t}");
        }
    }

    #[test]
    fn wind_pushes_left_and_draws_only_when_on() {
        let calm = car(MountainCarParams::default());
        let windy = car(MountainCarParams {
            wind: 0.35,
            ..MountainCarParams::default()
        });
        let no_noise = car(MountainCarParams {
            wind: 0.35,
            wind_sd: 0.0,
            ..MountainCarParams::default()
        });
        let mut ends = Vec::new();
        for mut env in [calm, windy, no_noise] {
            let mut rng = rng_from_seed(5);
            env.reset_to(-0.5, 0.0);
            for _ in 0..50 {
                env.step(&[0.5], &mut rng).unwrap();
            }
            ends.push((env.state().0, rng.random::<u64>()));
        }
        assert!(ends[1].0 < ends[0].0 && ends[2].0 < ends[0].0);
        // the calm env leaves the generator untouched
        assert_eq!(ends[0].1, rng_from_seed(5).random::<u64>());
        // a constant wind of 0.35 is the same as an action 0.35 lower
        let mut env = car(MountainCarParams::default());
        let mut rng = rng_from_seed(5);
        env.reset_to(-0.5, 0.0);
        for _ in 0..50 {
            env.step(&[0.15], &mut rng).unwrap();
        }
        assert!((env.state().0 - ends[2].0).abs() < 1e-6);
    }

    #[test]
    fn stops_at_the_left_wall() {
        let mut env = car(MountainCarParams::default());
        let mut rng = rng_from_seed(0);
        env.reset_to(-1.15, -0.06);
        env.step(&[-1.0], &mut rng).unwrap();
        assert_eq!(env.state(), (f64::from(-1.2_f32), 0.0));
    }
}
