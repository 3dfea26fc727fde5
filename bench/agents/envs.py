"""The paper's four environments, undrifted and drifted, built in one place.

    make_env(name, drifted=False, **kwargs) -> gymnasium.Env

`name` is one of ENVS: "pendulum", "mountain-car", "lunar-lander", "reacher". Every env keeps
gymnasium's default wrapper stack (gym.make), including its default time limit (Pendulum 200
steps, MountainCarContinuous 999, LunarLander 1000, Reacher 50).

Drifts (the protocol's "Environments and drifts"):
- pendulum: Pendulum-v1, gravity g 10.0 -> 10.5.
- mountain-car: MountainCarContinuous-v0; drifted, a leftward wind: each step the force
  max(N(0.35, 0.015), 0) is subtracted from the action (clipped to [-1, 1]) before it is
  multiplied by the engine power 0.0015. The reward still uses the agent's action. The wind
  noise comes from its own numpy Generator, seeded from reset(seed=s) (SeedSequence([s, 1]), a
  stream apart from the env's own np_random).
- lunar-lander: LunarLander-v3 with continuous=True; drifted enable_wind=True, wind_power=5.0
  (turbulence_power stays at its default 1.5, and enable_wind turns it on).
- reacher: Reacher-v5 (the paper used v4); drifted, motor gear 200 -> 185 on both joints
  (model.actuator_gear[:, 0], which reset() leaves as it is).

Only gymnasium and numpy are needed here (no torch).
"""

import math

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.continuous_mountain_car import Continuous_MountainCarEnv

ENVS = ("pendulum", "mountain-car", "lunar-lander", "reacher")

GYM_IDS = {
    "pendulum": "Pendulum-v1",
    "mountain-car": "MountainCarContinuous-v0",
    "lunar-lander": "LunarLander-v3",
    "reacher": "Reacher-v5",
}

DRIFTS = {
    "pendulum": "gravity g 10.0 -> 10.5",
    "mountain-car": "leftward wind max(N(0.35, 0.015), 0) subtracted from the action (engine power 0.0015)",
    "lunar-lander": "enable_wind=True, wind_power=5.0 (turbulence_power 1.5)",
    "reacher": "motor gear 200 -> 185 on both joints",
}

# Observation and action sizes, for checks.
DIMS = {"pendulum": (3, 1), "mountain-car": (2, 1), "lunar-lander": (8, 2), "reacher": (10, 2)}

PENDULUM_G = 10.0
PENDULUM_G_DRIFTED = 10.5
WIND_MEAN = 0.35
WIND_SD = 0.015
LANDER_WIND_POWER = 5.0
REACHER_GEAR = 200.0
REACHER_GEAR_DRIFTED = 185.0

WINDY_MOUNTAIN_CAR_ID = "envdrift/WindyMountainCarContinuous-v0"


class WindyMountainCarEnv(Continuous_MountainCarEnv):
    """MountainCarContinuous with a leftward wind on the engine force.

    step() is gymnasium 1.4's Continuous_MountainCarEnv.step with one line added: the wind
    `max(N(wind_mean, wind_sd), 0)` is subtracted from the clipped force before it is multiplied
    by the power. The reward is computed from the agent's action, as in the original.
    """

    def __init__(self, render_mode=None, goal_velocity=0, wind_mean=WIND_MEAN, wind_sd=WIND_SD):
        super().__init__(render_mode=render_mode, goal_velocity=goal_velocity)
        self.wind_mean = wind_mean
        self.wind_sd = wind_sd
        self.wind_rng = None
        self.last_wind = 0.0

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.wind_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
        elif self.wind_rng is None:
            self.wind_rng = np.random.default_rng()
        return super().reset(seed=seed, options=options)

    def step(self, action):
        position = self.state[0]
        velocity = self.state[1]
        force = min(max(action[0], self.min_action), self.max_action)
        wind = max(self.wind_rng.normal(self.wind_mean, self.wind_sd), 0.0)
        self.last_wind = wind
        force = force - wind

        velocity += force * self.power - 0.0025 * math.cos(3 * position)
        if velocity > self.max_speed:
            velocity = self.max_speed
        if velocity < -self.max_speed:
            velocity = -self.max_speed
        position += velocity
        if position > self.max_position:
            position = self.max_position
        if position < self.min_position:
            position = self.min_position
        if position == self.min_position and velocity < 0:
            velocity = 0

        # Convert a possible numpy bool to a Python bool.
        terminated = bool(position >= self.goal_position and velocity >= self.goal_velocity)

        reward = 0
        if terminated:
            reward = 100.0
        reward -= math.pow(action[0], 2) * 0.1

        self.state = np.array([position, velocity], dtype=np.float32)

        if self.render_mode == "human":
            self.render()
        # truncation=False as the time limit is handled by the `TimeLimit` wrapper added during `make`
        return self.state, reward, terminated, False, {}


if WINDY_MOUNTAIN_CAR_ID not in gym.registry:
    gym.register(
        id=WINDY_MOUNTAIN_CAR_ID,
        entry_point=WindyMountainCarEnv,
        max_episode_steps=999,
        reward_threshold=90.0,
    )


def set_reacher_gear(env, gear):
    """Set both Reacher motors' gear (MuJoCo actuator_gear[:, 0]); reset() keeps it."""
    model = env.unwrapped.model
    model.actuator_gear[:, 0] = gear


def make_env(name, drifted=False, **kwargs):
    """Build env `name` (see ENVS), drifted or not, with gymnasium's default wrappers."""
    if name == "pendulum":
        return gym.make("Pendulum-v1", g=PENDULUM_G_DRIFTED if drifted else PENDULUM_G, **kwargs)
    if name == "mountain-car":
        if drifted:
            return gym.make(WINDY_MOUNTAIN_CAR_ID, **kwargs)
        return gym.make("MountainCarContinuous-v0", **kwargs)
    if name == "lunar-lander":
        if drifted:
            return gym.make("LunarLander-v3", continuous=True, enable_wind=True,
                            wind_power=LANDER_WIND_POWER, **kwargs)
        return gym.make("LunarLander-v3", continuous=True, **kwargs)
    if name == "reacher":
        env = gym.make("Reacher-v5", **kwargs)
        if drifted:
            set_reacher_gear(env, REACHER_GEAR_DRIFTED)
        return env
    raise ValueError(f"unknown env {name!r}; expected one of {', '.join(ENVS)}")
