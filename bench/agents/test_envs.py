"""The drifted envs really differ from the undrifted ones (gymnasium and numpy only, no torch).

    /work/venvs/rl/bin/python -m pytest bench/agents/test_envs.py

Not run by CI (it needs gymnasium with box2d and mujoco).
"""

import numpy as np
import pytest

from envs import DIMS, ENVS, make_env


def test_dims():
    for name in ENVS:
        for drifted in (False, True):
            env = make_env(name, drifted=drifted)
            obs, _ = env.reset(seed=0)
            assert obs.shape == (DIMS[name][0],)
            assert env.action_space.shape == (DIMS[name][1],)
            env.close()


def test_pendulum_gravity():
    und, dri = make_env("pendulum"), make_env("pendulum", drifted=True)
    assert und.unwrapped.g == 10.0 and dri.unwrapped.g == 10.5
    outs = []
    for env in (und, dri):
        env.reset(seed=0)
        env.unwrapped.state = np.array([1.0, 0.5])
        obs, *_ = env.step(np.array([0.3], dtype=np.float32))
        outs.append(obs)
    assert not np.allclose(outs[0], outs[1])
    # Same g gives the same state: the difference is the gravity alone.
    again = make_env("pendulum")
    again.reset(seed=0)
    again.unwrapped.state = np.array([1.0, 0.5])
    obs, *_ = again.step(np.array([0.3], dtype=np.float32))
    assert np.array_equal(obs, outs[0])


def _mountain_car_run(drifted, steps=50, action=0.5):
    env = make_env("mountain-car", drifted=drifted)
    env.reset(seed=0)
    env.unwrapped.state = np.array([-0.5, 0.0], dtype=np.float32)
    rewards = []
    for _ in range(steps):
        obs, r, *_ = env.step(np.array([action], dtype=np.float32))
        rewards.append(r)
    return obs, rewards


def test_mountain_car_wind_pushes_left():
    (p0, v0), r0 = _mountain_car_run(False, steps=10)
    (p1, v1), r1 = _mountain_car_run(True, steps=10)
    assert p1 < p0 and v1 < v0
    # The reward uses the agent's action, not the force after the wind.
    assert r0 == r1


def test_mountain_car_wind_size_and_seed():
    env = make_env("mountain-car", drifted=True)
    env.reset(seed=3)
    env.unwrapped.state = np.array([-0.5, 0.0], dtype=np.float32)
    winds = []
    for _ in range(200):
        env.step(np.array([0.0], dtype=np.float32))
        winds.append(env.unwrapped.last_wind)
    winds = np.array(winds)
    assert abs(winds.mean() - 0.35) < 0.005 and 0.01 < winds.std() < 0.02
    env.reset(seed=3)
    env.unwrapped.state = np.array([-0.5, 0.0], dtype=np.float32)
    env.step(np.array([0.0], dtype=np.float32))
    assert env.unwrapped.last_wind == winds[0]


def test_mountain_car_wind_force():
    """One step from rest at the bottom: the velocity change is (a - wind) * 0.0015 - gravity."""
    und, dri = make_env("mountain-car"), make_env("mountain-car", drifted=True)
    a = np.array([0.8], dtype=np.float32)
    vs = []
    for env in (und, dri):
        env.reset(seed=1)
        env.unwrapped.state = np.array([-0.5, 0.0], dtype=np.float32)
        obs, *_ = env.step(a)
        vs.append(float(obs[1]))
    wind = dri.unwrapped.last_wind
    assert vs[0] - vs[1] == pytest.approx(wind * 0.0015, rel=1e-4)


def test_lunar_lander_wind():
    und, dri = make_env("lunar-lander"), make_env("lunar-lander", drifted=True)
    assert und.unwrapped.continuous and dri.unwrapped.continuous
    assert not und.unwrapped.enable_wind
    assert dri.unwrapped.enable_wind and dri.unwrapped.wind_power == 5.0
    assert dri.unwrapped.turbulence_power == 1.5
    trajs = []
    for env in (und, dri):
        env.reset(seed=0)
        for _ in range(30):
            obs, *_ = env.step(np.zeros(2, dtype=np.float32))
        trajs.append(obs)
    assert not np.allclose(trajs[0], trajs[1])


def test_reacher_gear():
    und, dri = make_env("reacher"), make_env("reacher", drifted=True)
    assert np.all(und.unwrapped.model.actuator_gear[:, 0] == 200)
    assert np.all(dri.unwrapped.model.actuator_gear[:, 0] == 185)
    qpos = []
    for env in (und, dri):
        env.reset(seed=0)
        # reset() keeps the gear.
        assert env.unwrapped.model.actuator_gear[0, 0] in (200, 185)
        env.step(np.array([0.7, -0.4], dtype=np.float32))
        qpos.append(env.unwrapped.data.qpos[:2].copy())
    assert dri.unwrapped.model.actuator_gear[0, 0] == 185
    # Same reset (seed 0), same action: the gear alone makes the difference.
    assert not np.allclose(qpos[0], qpos[1])
    again = make_env("reacher")
    again.reset(seed=0)
    again.step(np.array([0.7, -0.4], dtype=np.float32))
    assert np.array_equal(again.unwrapped.data.qpos[:2], qpos[0])
