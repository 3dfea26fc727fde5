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

Single-dimension drifts (issue 21's attribution benchmark, apart from the paper's): each changes
the effect of one action dimension only, so that an alarm's attribution can be checked against
the dimension that drifted. `make_env(name, drifted=DRIFT_NAME)` builds one (`drifted=True` is
the paper's drift, exactly as before); SINGLE_DRIFTS lists them with the action dimension each
changes:
- reacher "joint0-gear": motor gear of joint 0 (action[0]) 200 -> REACHER_GEAR_ONE_JOINT,
  joint 1 left at 200 (model.actuator_gear[0, 0]).
- reacher "joint1-gear": the same for joint 1 (action[1]), joint 0 left at 200.
- lunar-lander "main-engine": the main engine's power (action[0]) scaled by
  LANDER_ENGINE_SCALE, 13.0 -> 10.4; the side engines and everything else as in the
  undrifted env.
- lunar-lander "side-engine": the side engines' power (action[1]) scaled by
  LANDER_ENGINE_SCALE, 0.6 -> 0.48.
The LunarLander ones are `EnginePowerLunarLander`, a subclass whose step() is gymnasium's own
LunarLander.step run with the module constants MAIN_ENGINE_POWER and SIDE_ENGINE_POWER bound to
the instance's values (the module's globals are never changed, so undrifted envs in the same
process are intact), registered as `envdrift/EnginePowerLunarLander-v3` with LunarLander-v3's
1000-step limit.

Only gymnasium and numpy are needed here (no torch).
"""

import math
import types

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d import lunar_lander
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

# Single-dimension drifts (attribution benchmark). REACHER_GEAR_ONE_JOINT: why this size, in
# bench/agents/README.md ("Single-dimension drifts").
REACHER_GEAR_ONE_JOINT = 150.0
LANDER_MAIN_ENGINE_POWER = 13.0  # gymnasium's lunar_lander.MAIN_ENGINE_POWER
LANDER_SIDE_ENGINE_POWER = 0.6  # gymnasium's lunar_lander.SIDE_ENGINE_POWER
LANDER_ENGINE_SCALE = 0.8
ENGINE_POWER_LANDER_ID = "envdrift/EnginePowerLunarLander-v3"

# env -> drift name -> (the action dimension it changes, description).
SINGLE_DRIFTS = {
    "reacher": {
        "joint0-gear": (0, f"motor gear of joint 0 only 200 -> {REACHER_GEAR_ONE_JOINT:g} (action[0])"),
        "joint1-gear": (1, f"motor gear of joint 1 only 200 -> {REACHER_GEAR_ONE_JOINT:g} (action[1])"),
    },
    "lunar-lander": {
        "main-engine": (0, f"main engine power x{LANDER_ENGINE_SCALE:g}, "
                           f"{LANDER_MAIN_ENGINE_POWER:g} -> "
                           f"{LANDER_MAIN_ENGINE_POWER * LANDER_ENGINE_SCALE:g} (action[0])"),
        "side-engine": (1, f"side engine power x{LANDER_ENGINE_SCALE:g}, "
                           f"{LANDER_SIDE_ENGINE_POWER:g} -> "
                           f"{LANDER_SIDE_ENGINE_POWER * LANDER_ENGINE_SCALE:g} (action[1])"),
    },
}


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


class EnginePowerLunarLander(lunar_lander.LunarLander):
    """LunarLander with its engines' power set per instance.

    step() is gymnasium's LunarLander.step itself (its code object), run with a copy of the
    lunar_lander module's globals in which MAIN_ENGINE_POWER and SIDE_ENGINE_POWER are this
    instance's `main_engine_power` and `side_engine_power`. Nothing else differs; the module's
    own globals are left as they are.
    """

    def __init__(self, main_engine_power=LANDER_MAIN_ENGINE_POWER,
                 side_engine_power=LANDER_SIDE_ENGINE_POWER, **kwargs):
        self.main_engine_power = float(main_engine_power)
        self.side_engine_power = float(side_engine_power)
        base = lunar_lander.LunarLander.step
        scope = dict(vars(lunar_lander))
        scope["MAIN_ENGINE_POWER"] = self.main_engine_power
        scope["SIDE_ENGINE_POWER"] = self.side_engine_power
        self._base_step = types.FunctionType(base.__code__, scope, base.__name__,
                                             base.__defaults__, base.__closure__)
        super().__init__(**kwargs)

    def step(self, action):
        return self._base_step(self, action)


if ENGINE_POWER_LANDER_ID not in gym.registry:
    gym.register(
        id=ENGINE_POWER_LANDER_ID,
        entry_point=EnginePowerLunarLander,
        max_episode_steps=1000,
        reward_threshold=200,
    )


def set_reacher_gear(env, gear, joint=None):
    """Set the Reacher motors' gear (MuJoCo actuator_gear[:, 0]): both, or only `joint` (0 or
    1, the actuator action[joint] drives); reset() keeps it."""
    model = env.unwrapped.model
    if joint is None:
        model.actuator_gear[:, 0] = gear
    else:
        model.actuator_gear[joint, 0] = gear


def drifted_action(name, drift):
    """The action dimension single-dimension drift `drift` of env `name` changes."""
    return _single_drift(name, drift)[0]


def _single_drift(name, drift):
    try:
        return SINGLE_DRIFTS[name][drift]
    except KeyError:
        known = ", ".join(f"{e}: {', '.join(d)}" for e, d in SINGLE_DRIFTS.items())
        raise ValueError(f"unknown drift {drift!r} for env {name!r}; single-dimension drifts: "
                         f"{known}") from None


def make_single_drift_env(name, drift, **kwargs):
    """Env `name` with single-dimension drift `drift` (see SINGLE_DRIFTS)."""
    _single_drift(name, drift)
    if name == "reacher":
        env = gym.make("Reacher-v5", **kwargs)
        set_reacher_gear(env, REACHER_GEAR_ONE_JOINT, joint=drifted_action(name, drift))
        return env
    main, side = LANDER_MAIN_ENGINE_POWER, LANDER_SIDE_ENGINE_POWER
    if drift == "main-engine":
        main *= LANDER_ENGINE_SCALE
    else:
        side *= LANDER_ENGINE_SCALE
    return gym.make(ENGINE_POWER_LANDER_ID, continuous=True, main_engine_power=main,
                    side_engine_power=side, **kwargs)


def make_env(name, drifted=False, **kwargs):
    """Build env `name` (see ENVS), with gymnasium's default wrappers: undrifted
    (drifted=False), with the paper's drift (drifted=True), or with a single-dimension drift
    (drifted="joint0-gear" etc., see SINGLE_DRIFTS)."""
    if isinstance(drifted, str):
        return make_single_drift_env(name, drifted, **kwargs)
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
