//! gymnasium's Pendulum-v1 (`gymnasium/envs/classic_control/pendulum.py`), operation for
//! operation, with its `TimeLimit` of 200 steps and its constants as parameters.
//!
//! gymnasium keeps the state `(theta, theta_dot)` in float64 and returns the observation
//! `(cos theta, sin theta, theta_dot)` cast to float32; this port does the same (the
//! observation holds float32 values widened to f64), so it matches gymnasium's observations
//! and rewards, and its float64 state, to 1e-9 (see `tests/sim.rs`).

use std::f64::consts::PI;

use rand::RngExt;

use super::env::{Env, SimError, SimRng, Step, episode_limit, scalar_action};

/// Pendulum-v1's constants; `g` is the one the paper drifts (10.0 -> 10.5).
#[derive(Debug, Clone, PartialEq)]
pub struct PendulumParams {
    /// Gravity (m/s^2).
    pub g: f64,
    /// Mass (kg).
    pub m: f64,
    /// Length (m).
    pub l: f64,
    /// Time step (s).
    pub dt: f64,
    /// Angular velocity limit (rad/s); the velocity is clipped to it.
    pub max_speed: f64,
    /// Torque limit; actions are clipped to `[-max_torque, max_torque]`.
    pub max_torque: f64,
    /// Steps after which an episode is truncated; `None` for no limit.
    pub max_episode_steps: Option<u64>,
}

impl Default for PendulumParams {
    fn default() -> Self {
        Self {
            g: 10.0,
            m: 1.0,
            l: 1.0,
            dt: 0.05,
            max_speed: 8.0,
            max_torque: 2.0,
            max_episode_steps: Some(200),
        }
    }
}

impl PendulumParams {
    pub const NAMES: &'static [&'static str] = &[
        "g",
        "m",
        "l",
        "dt",
        "max_speed",
        "max_torque",
        "max_episode_steps",
    ];

    pub(crate) fn set(&mut self, name: &str, v: f64) -> Result<(), SimError> {
        let positive = |v: f64| {
            if v > 0.0 {
                Ok(v)
            } else {
                Err(SimError::bad(name, v, "must be positive"))
            }
        };
        match name {
            "g" => self.g = v,
            "m" => self.m = positive(v)?,
            "l" => self.l = positive(v)?,
            "dt" => self.dt = positive(v)?,
            "max_speed" => self.max_speed = positive(v)?,
            "max_torque" => self.max_torque = positive(v)?,
            "max_episode_steps" => self.max_episode_steps = episode_limit(name, v)?,
            _ => {
                return Err(SimError::UnknownParam {
                    env: "pendulum",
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
            "g" => self.g,
            "m" => self.m,
            "l" => self.l,
            "dt" => self.dt,
            "max_speed" => self.max_speed,
            "max_torque" => self.max_torque,
            "max_episode_steps" => self.max_episode_steps.unwrap_or(0) as f64,
            _ => return None,
        })
    }

    pub(crate) fn validate(&self) -> Result<(), SimError> {
        if !self.g.is_finite() {
            return Err(SimError::bad("g", self.g, "not a finite number"));
        }
        for (name, v) in [
            ("m", self.m),
            ("l", self.l),
            ("dt", self.dt),
            ("max_speed", self.max_speed),
            ("max_torque", self.max_torque),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(SimError::bad(name, v, "must be positive and finite"));
            }
        }
        Ok(())
    }
}

/// gymnasium's `angle_normalize`: `((x + pi) % (2 pi)) - pi`, with Python's `%` (the result
/// takes the divisor's sign).
pub fn angle_normalize(x: f64) -> f64 {
    let tau = 2.0 * PI;
    let r = (x + PI) % tau;
    let r = if r < 0.0 { r + tau } else { r };
    r - PI
}

#[derive(Debug, Clone)]
pub struct Pendulum {
    params: PendulumParams,
    th: f64,
    thdot: f64,
    elapsed: u64,
    obs: [f64; 3],
}

impl Pendulum {
    /// A pendulum hanging at rest; call [`Env::reset`] (or [`Pendulum::reset_to`]) first.
    pub fn new(params: PendulumParams) -> Result<Self, SimError> {
        params.validate()?;
        let mut env = Self {
            params,
            th: PI,
            thdot: 0.0,
            elapsed: 0,
            obs: [0.0; 3],
        };
        env.update_obs();
        Ok(env)
    }

    pub fn params(&self) -> &PendulumParams {
        &self.params
    }

    /// Starts an episode from a given state, as `env.unwrapped.state = ...` after `reset()`.
    pub fn reset_to(&mut self, theta: f64, theta_dot: f64) {
        self.th = theta;
        self.thdot = theta_dot;
        self.elapsed = 0;
        self.update_obs();
    }

    /// The float64 state `(theta, theta_dot)`; theta is not wrapped (as in gymnasium).
    pub fn state(&self) -> (f64, f64) {
        (self.th, self.thdot)
    }

    fn update_obs(&mut self) {
        // np.array([cos, sin, thetadot], dtype=np.float32)
        self.obs = [
            f64::from(self.th.cos() as f32),
            f64::from(self.th.sin() as f32),
            f64::from(self.thdot as f32),
        ];
    }
}

impl Env for Pendulum {
    fn obs(&self) -> &[f64] {
        &self.obs
    }

    /// theta uniform in [-pi, pi), theta_dot uniform in [-1, 1), drawn as numpy's
    /// `uniform(low, high)` draws them (`low + (high - low) * u`), from our generator.
    fn reset(&mut self, rng: &mut SimRng) {
        let th = -PI + (PI - -PI) * rng.random::<f64>();
        let thdot = -1.0 + (1.0 - -1.0) * rng.random::<f64>();
        self.reset_to(th, thdot);
    }

    fn step(&mut self, action: &[f64], _rng: &mut SimRng) -> Result<Step, SimError> {
        let p = &self.params;
        let (th, thdot) = (self.th, self.thdot);
        // np.clip(u, -max_torque, max_torque)[0]
        let u = scalar_action(action)?.max(-p.max_torque).min(p.max_torque);
        // `**` on numpy float64 scalars is C's pow(); powf calls the same.
        let costs = angle_normalize(th).powf(2.0) + 0.1 * thdot.powf(2.0) + 0.001 * u.powf(2.0);
        let newthdot =
            thdot + (3.0 * p.g / (2.0 * p.l) * th.sin() + 3.0 / (p.m * p.l.powf(2.0)) * u) * p.dt;
        let newthdot = newthdot.max(-p.max_speed).min(p.max_speed);
        let newth = th + newthdot * p.dt;
        self.th = newth;
        self.thdot = newthdot;
        let truncated = p.max_episode_steps.is_some_and(|n| self.elapsed + 1 >= n);
        self.elapsed += 1;
        self.update_obs();
        Ok(Step {
            reward: -costs,
            terminated: false,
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

    #[test]
    fn angle_normalize_matches_pythons_modulo() {
        assert_eq!(angle_normalize(0.0), 0.0);
        assert!((angle_normalize(3.0 * PI / 2.0) - (-PI / 2.0)).abs() < 1e-12);
        assert!((angle_normalize(-3.0 * PI / 2.0) - (PI / 2.0)).abs() < 1e-12);
        assert_eq!(angle_normalize(PI), -PI);
        assert!((angle_normalize(-7.0) - (-7.0 + 2.0 * PI)).abs() < 1e-12);
    }

    #[test]
    fn resets_are_seeded_and_in_range() {
        let mut a = Pendulum::new(PendulumParams::default()).unwrap();
        let mut b = a.clone();
        let (mut ra, mut rb) = (rng_from_seed(7), rng_from_seed(7));
        for _ in 0..100 {
            a.reset(&mut ra);
            b.reset(&mut rb);
            assert_eq!(a.state(), b.state());
            let (th, thdot) = a.state();
            assert!((-PI..PI).contains(&th) && (-1.0..1.0).contains(&thdot));
        }
        b.reset(&mut rng_from_seed(8));
        assert_ne!(a.state(), b.state());
    }

    #[test]
    fn truncates_at_the_time_limit_only() {
        let mut env = Pendulum::new(PendulumParams::default()).unwrap();
        let mut rng = rng_from_seed(1);
        env.reset(&mut rng);
        for t in 1..=200 {
            let s = env.step(&[0.3], &mut rng).unwrap();
            assert!(!s.terminated);
            assert_eq!(s.truncated, t == 200, "step {t}");
        }
        let mut env = Pendulum::new(PendulumParams {
            max_episode_steps: None,
            ..PendulumParams::default()
        })
        .unwrap();
        env.reset(&mut rng);
        for _ in 0..1000 {
            assert!(!env.step(&[0.3], &mut rng).unwrap().truncated);
        }
    }

    #[test]
    fn clips_torque_and_speed() {
        let mut env = Pendulum::new(PendulumParams::default()).unwrap();
        let mut rng = rng_from_seed(1);
        env.reset_to(0.0, 0.0);
        let big = env.step(&[50.0], &mut rng).unwrap();
        env.reset_to(0.0, 0.0);
        let max = env.step(&[2.0], &mut rng).unwrap();
        assert_eq!(big, max);
        env.reset_to(1.0, 7.9);
        env.step(&[2.0], &mut rng).unwrap();
        assert_eq!(env.state().1, 8.0);
        assert!(env.step(&[f64::NAN], &mut rng).is_err());
    }
}
