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


# Single-dimension drifts (the attribution benchmark): each changes what one action dimension
# does and nothing else.

from gymnasium.envs.box2d import lunar_lander  # noqa: E402

from envs import (LANDER_ENGINE_SCALE, REACHER_GEAR_ONE_JOINT, SINGLE_DRIFTS,  # noqa: E402
                  drifted_action)


def _rollout(env, actions, seed=0):
    env.reset(seed=seed)
    obs = []
    for a in actions:
        o, _, term, trunc, _ = env.step(np.asarray(a, dtype=np.float32))
        obs.append(o)
        if term or trunc:
            break
    return np.array(obs)


def test_single_drifts_listed():
    assert {e: sorted(d) for e, d in SINGLE_DRIFTS.items()} == {
        "reacher": ["joint0-gear", "joint1-gear"],
        "lunar-lander": ["main-engine", "side-engine"]}
    assert [drifted_action("reacher", d) for d in ("joint0-gear", "joint1-gear")] == [0, 1]
    assert [drifted_action("lunar-lander", d) for d in ("main-engine", "side-engine")] == [0, 1]
    for name, drifts in SINGLE_DRIFTS.items():
        for drift in drifts:
            env = make_env(name, drifted=drift)
            obs, _ = env.reset(seed=0)
            assert obs.shape == (DIMS[name][0],) and env.action_space.shape == (DIMS[name][1],)
            assert env.spec.max_episode_steps == make_env(name).spec.max_episode_steps
    with pytest.raises(ValueError):
        make_env("pendulum", drifted="joint0-gear")
    with pytest.raises(ValueError):
        make_env("reacher", drifted="main-engine")


@pytest.mark.parametrize("joint", [0, 1])
def test_reacher_one_joint_gear(joint):
    env = make_env("reacher", drifted=f"joint{joint}-gear")
    gear = env.unwrapped.model.actuator_gear[:, 0]
    want = [200.0, 200.0]
    want[joint] = REACHER_GEAR_ONE_JOINT
    assert list(gear) == want
    env.reset(seed=5)
    assert list(env.unwrapped.model.actuator_gear[:, 0]) == want  # reset() keeps it
    other = 1 - joint
    rng = np.random.default_rng(0)
    # Actions that leave the drifted joint's motor at 0: the drift changes nothing.
    acts = rng.uniform(-1, 1, size=(50, 2))
    idle = acts.copy()
    idle[:, joint] = 0.0
    assert np.array_equal(_rollout(make_env("reacher"), idle), _rollout(env, idle))
    # Using it: the trajectory differs, and is the undrifted env's with that action scaled by
    # gear / 200 (MuJoCo's motor force is gear * ctrl).
    busy = acts.copy()
    busy[:, other] = 0.0
    und, dri = _rollout(make_env("reacher"), acts), _rollout(env, acts)
    assert not np.allclose(und, dri)
    scaled = acts.copy()
    scaled[:, joint] *= REACHER_GEAR_ONE_JOINT / 200.0
    assert np.allclose(_rollout(make_env("reacher"), scaled), dri, atol=1e-5)
    assert not np.allclose(_rollout(make_env("reacher"), busy), _rollout(env, busy))
    # The paper's drift is untouched: both joints at 185.
    assert list(make_env("reacher", drifted=True).unwrapped.model.actuator_gear[:, 0]) == [185, 185]


def _lander_actions(n=80, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, size=(n, 2))


def test_lander_engine_subclass_is_gymnasiums_step():
    """At the default powers the subclass steps exactly as LunarLander-v3 does."""
    import envs

    same = envs.EnginePowerLunarLander(continuous=True)
    env = gym_make_lander()
    acts = _lander_actions()
    a = _rollout(env, acts, seed=3)
    b = _rollout(gym_wrap(same), acts, seed=3)
    assert np.array_equal(a, b)


def gym_make_lander():
    return make_env("lunar-lander")


def gym_wrap(env):
    from gymnasium.wrappers import TimeLimit

    return TimeLimit(env, max_episode_steps=1000)


@pytest.mark.parametrize("drift,dim", [("main-engine", 0), ("side-engine", 1)])
def test_lander_one_engine(drift, dim):
    env = make_env("lunar-lander", drifted=drift)
    u = env.unwrapped
    assert u.continuous and not u.enable_wind
    powers = [u.main_engine_power, u.side_engine_power]
    want = [13.0, 0.6]
    want[dim] *= LANDER_ENGINE_SCALE
    assert powers == pytest.approx(want) and powers[1 - dim] == [13.0, 0.6][1 - dim]
    acts = _lander_actions()
    # The drifted engine kept off (main a0 < 0; side |a1| < 0.5): exactly the undrifted run.
    idle = acts.copy()
    idle[:, dim] = -1.0 if dim == 0 else 0.0
    assert np.array_equal(_rollout(make_env("lunar-lander"), idle, seed=1),
                          _rollout(env, idle, seed=1))
    # The drifted engine firing, the other kept off: the runs differ.
    busy = acts.copy()
    busy[:, dim] = 1.0
    busy[:, 1 - dim] = -1.0 if dim == 1 else 0.0
    und, dri = _rollout(make_env("lunar-lander"), busy, seed=1), _rollout(env, busy, seed=1)
    n = min(len(und), len(dri))
    assert not np.allclose(und[:n], dri[:n])
    # The module's constants are untouched, and an undrifted env made now is the undrifted env.
    assert lunar_lander.MAIN_ENGINE_POWER == 13.0 and lunar_lander.SIDE_ENGINE_POWER == 0.6
    assert np.array_equal(_rollout(make_env("lunar-lander"), busy, seed=1), und)


def test_lander_engine_drift_size():
    """One main-engine step from the same state: the velocity change the engine adds scales by
    LANDER_ENGINE_SCALE (gravity's part is the same in both)."""
    dv = []
    for drifted in (False, "main-engine"):
        env = make_env("lunar-lander", drifted=drifted)
        env.reset(seed=2)
        env.step(np.array([-1.0, 0.0], dtype=np.float32))
        v1 = np.array(env.unwrapped.lander.linearVelocity)
        env.reset(seed=2)
        env.step(np.array([1.0, 0.0], dtype=np.float32))
        v2 = np.array(env.unwrapped.lander.linearVelocity)
        dv.append(v2 - v1)
    assert np.linalg.norm(dv[1]) / np.linalg.norm(dv[0]) == pytest.approx(LANDER_ENGINE_SCALE, rel=0.02)


def _one_step_velocity(drifted, action, seed=4):
    """(vx, vy, angular velocity) of the lander after one step from reset(seed) (in the air, no
    contact: the step adds the engines' impulses and gravity to the start's velocity)."""
    env = make_env("lunar-lander", drifted=drifted)
    env.reset(seed=seed)
    env.step(np.array(action, dtype=np.float32))
    u = env.unwrapped
    assert not (u.legs[0].ground_contact or u.legs[1].ground_contact)
    return np.array([*u.lander.linearVelocity, u.lander.angularVelocity])


@pytest.mark.parametrize("drift,dim", [("main-engine", 0), ("side-engine", 1)])
def test_lander_engine_drift_changes_its_engine_only(drift, dim):
    """From the same state, each engine's one-step effect on the velocities (linear and
    angular: the engine's impulse minus the engines-off step) is the undrifted one scaled by
    LANDER_ENGINE_SCALE for the drifted engine, at every throttle, and exactly the undrifted one
    for the other engine."""
    off = [-1.0, 0.0]
    fires = {0: [[0.01, 0.0], [0.5, 0.0], [1.0, 0.0]],   # main: m_power 0.5, 0.75, 1
             1: [[-1.0, 0.51], [-1.0, -0.75], [-1.0, 1.0]]}  # side: left/right, s_power .5-1
    base_und, base_dri = _one_step_velocity(False, off), _one_step_velocity(drift, off)
    assert np.array_equal(base_und, base_dri)
    for engine, actions in fires.items():
        for a in actions:
            eff_und = _one_step_velocity(False, a) - base_und
            eff_dri = _one_step_velocity(drift, a) - base_dri
            assert np.abs(eff_und).max() > 1e-3
            if engine == dim:
                np.testing.assert_allclose(eff_dri, LANDER_ENGINE_SCALE * eff_und, rtol=1e-3,
                                           atol=1e-6)
            else:
                assert np.array_equal(eff_dri, eff_und)


@pytest.mark.parametrize("joint", [0, 1])
def test_reacher_gear_drift_changes_its_joint_only(joint):
    """From the same state, one step driving only joint j: in the drifted env it is the
    undrifted step with action[j] scaled by REACHER_GEAR_ONE_JOINT / 200 (0.75); driving only
    the other joint, it is the undrifted step exactly."""
    def step(drifted, action):
        env = make_env("reacher", drifted=drifted)
        env.reset(seed=9)
        obs, *_ = env.step(np.array(action, dtype=np.float32))
        return obs

    drift = f"joint{joint}-gear"
    for u in (0.05, -0.3, 1.0):
        a = [0.0, 0.0]
        a[joint] = u
        scaled = list(a)
        scaled[joint] = u * REACHER_GEAR_ONE_JOINT / 200.0
        assert not np.allclose(step(False, a), step(drift, a))
        np.testing.assert_allclose(step(drift, a), step(False, scaled), atol=1e-6)
        other = [u, u]
        other[joint] = 0.0
        assert np.array_equal(step(drift, other), step(False, other))
