#!/usr/bin/env python3
"""Record gymnasium reference trajectories for envdrift's faithfulness test (`tests/sim.rs`).

Each case is a JSON file in `tests/data/gym/`: one or more episodes, each started from a fixed
initial state (set on `env.unwrapped.state` right after `reset()`, so the Rust side can start
from the same state) and driven by a recorded action sequence. The actions come from simple
feedback rules with a seeded noise source, rounded to 6 decimals so that every JSON parser
reads back the very same float64. The Rust test replays the actions and compares observations
(what gymnasium returns, float32 widened to float64), rewards, the flags and, for Pendulum, the
float64 internal state.

CI does not run this script: the committed files are the truth. To regenerate (by hand):

    python3 -m venv bench/.venv
    bench/.venv/bin/pip install gymnasium
    bench/.venv/bin/python bench/gym_reference/gym_reference.py

and run `cargo test --test sim`. The files record the gymnasium and numpy versions they came
from; numpy 2's scalar promotion rules (NEP 50) decide MountainCar's float32 arithmetic, and
the Rust port mirrors those.
"""

import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

OUT = Path(__file__).resolve().parents[2] / "tests" / "data" / "gym"


def r6(x):
    return float(round(float(x), 6))


def obs_list(obs):
    return [float(v) for v in np.asarray(obs, dtype=np.float32)]


def make(env, params):
    """Build the env the way `gym.make` does (TimeLimit included) and apply our params."""
    if env == "pendulum":
        e = gym.make("Pendulum-v1", g=params.get("g", 10.0))
        for k in ("m", "l", "dt", "max_speed", "max_torque"):
            if k in params:
                setattr(e.unwrapped, k, params[k])
    else:
        e = gym.make("MountainCarContinuous-v0", goal_velocity=params.get("goal_velocity", 0))
        for k in ("power", "max_speed", "min_position", "max_position", "goal_position"):
            if k in params:
                setattr(e.unwrapped, k, params[k])
    return e


def record(name, env, params, episodes, note):
    e = make(env, params)
    rng = np.random.default_rng(12345)
    out_eps = []
    stats = {"clipped_actions": 0, "terminated": 0, "truncated": 0, "speed_clips": 0, "wall_hits": 0}
    for ep in episodes:
        e.reset(seed=0)
        e.unwrapped.state = np.array(ep["state"], dtype=np.float64)
        if env == "pendulum":
            obs = e.unwrapped._get_obs()
            bound = e.unwrapped.max_torque
            vmax = e.unwrapped.max_speed
        else:
            obs = np.array(e.unwrapped.state, dtype=np.float32)
            bound = 1.0
            vmax = e.unwrapped.max_speed
        rec = {
            "state": [float(v) for v in ep["state"]],
            "reset_obs": obs_list(obs),
            "actions": [],
            "obs": [],
            "rewards": [],
            "terminated": False,
            "truncated": False,
        }
        if env == "pendulum":
            rec["states"] = []
        for t in range(ep["steps"]):
            a = r6(ep["policy"](np.asarray(obs, dtype=np.float64), t, rng))
            if abs(a) > bound:
                stats["clipped_actions"] += 1
            obs, reward, terminated, truncated, _ = e.step(np.array([a], dtype=np.float64))
            rec["actions"].append(a)
            rec["obs"].append(obs_list(obs))
            rec["rewards"].append(float(reward))
            if env == "pendulum":
                rec["states"].append([float(v) for v in e.unwrapped.state])
                if abs(float(e.unwrapped.state[1])) == vmax:
                    stats["speed_clips"] += 1
            else:
                if abs(float(obs[1])) == np.float32(vmax):
                    stats["speed_clips"] += 1
                if float(obs[0]) == np.float32(e.unwrapped.min_position):
                    stats["wall_hits"] += 1
            stats["terminated"] += int(terminated)
            stats["truncated"] += int(truncated)
            if terminated or truncated:
                # Every earlier step had both flags false; the file records the last step's.
                rec["terminated"] = bool(terminated)
                rec["truncated"] = bool(truncated)
                break
        out_eps.append(rec)
    e.close()
    doc = {
        "name": name,
        "env": env,
        "note": note,
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "params": params,
        "covers": stats,
        "episodes": out_eps,
    }
    path = OUT / f"{name}.json"
    with open(path, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
        f.write("\n")
    print(f"{path.name}: {sum(len(x['actions']) for x in out_eps)} steps, {stats}")


def pend_noise(obs, t, rng):
    return rng.normal(0.0, 1.6)


def pend_pump(obs, t, rng):
    # Pump energy in the direction of motion: spins the pendulum up to the speed limit.
    return 2.6 * math.copysign(1.0, obs[2]) + rng.normal(0.0, 0.2)


def pend_smooth(obs, t, rng):
    return 2.2 * math.sin(t / 9.0) + rng.normal(0.0, 0.1)


def mc_pump(obs, t, rng):
    return 1.15 * math.copysign(1.0, obs[1]) + rng.normal(0.0, 0.15)


def mc_small(obs, t, rng):
    return 0.25 * math.sin(t / 23.0) + rng.normal(0.0, 0.1)


def mc_left_then_pump(obs, t, rng):
    # A hard push to the left first, to hit the wall at min_position, then pump.
    if t < 40:
        return -1.3 + rng.normal(0.0, 0.05)
    return 1.0 * math.copysign(1.0, obs[1]) + rng.normal(0.0, 0.3)


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    record(
        "pendulum_default",
        "pendulum",
        {},
        [
            {"state": [2.5, -0.7], "steps": 200, "policy": pend_noise},
            {"state": [-3.0, 0.9], "steps": 150, "policy": pend_pump},
        ],
        "Pendulum-v1 defaults: noisy torques to the 200-step truncation; energy pumping "
        "to the speed limit, with clipped torques and angles far outside [-pi, pi]",
    )
    record(
        "pendulum_g10_5",
        "pendulum",
        {"g": 10.5},
        [{"state": [0.3, 0.0], "steps": 200, "policy": pend_smooth}],
        "the paper's drift: gravity 10.5",
    )
    record(
        "pendulum_knobs",
        "pendulum",
        {"g": 9.81, "m": 1.3, "l": 0.8, "dt": 0.04, "max_speed": 6.0, "max_torque": 1.5},
        [{"state": [-1.0, 2.0], "steps": 150, "policy": pend_pump}],
        "mass, length, time step, speed and torque limits changed",
    )
    record(
        "mountain_car_default",
        "mountain-car",
        {},
        [
            {"state": [-0.5, 0.0], "steps": 999, "policy": mc_pump},
            {"state": [-0.45, 0.0], "steps": 999, "policy": mc_left_then_pump},
        ],
        "MountainCarContinuous-v0 defaults: pumping to the goal (terminated), with clipped "
        "actions; a push into the left wall, then pumping to the goal",
    )
    record(
        "mountain_car_truncated",
        "mountain-car",
        {},
        [{"state": [-0.55, 0.0], "steps": 999, "policy": mc_small}],
        "small actions that never reach the goal: truncated at step 999",
    )
    record(
        "mountain_car_knobs",
        "mountain-car",
        {"power": 0.003, "max_speed": 0.05, "goal_position": 0.5},
        [{"state": [-0.6, 0.0], "steps": 999, "policy": mc_pump}],
        "double power, speed limit 0.05 (velocity clipping), goal at 0.5",
    )


if __name__ == "__main__":
    main()
