#!/usr/bin/env python3
"""Train the paper's policies (seed 0) with rl-zoo3 2.9.2's hyperparameters, written out here.

    OMP_NUM_THREADS=1 python bench/agents/train_policies.py --env pendulum
    python bench/agents/train_policies.py            # all four, one after the other

Saves bench/agents/policies/<env>.zip (+ <env>-vecnormalize.pkl for Reacher) and
<env>-train.json (hyperparameters, steps, wall and CPU seconds, versions). One torch thread.

The hyperparameters are copied from rl_zoo3/hyperparams/{sac,ppo}.yml of rl-zoo3 2.9.2, so
that this script does not need rl-zoo3 at run time:
- sac.yml Pendulum-v1, sac.yml MountainCarContinuous-v0 (gSDE), ppo.yml LunarLanderContinuous-v3
  (here LunarLander-v3 with continuous=True, the same env), ppo.yml Reacher-v2 (rl-zoo3 has no
  PPO entry for Reacher-v4/v5; its Reacher-v2 settings are used on Reacher-v5).
As rl-zoo3 does: make_vec_env(n_envs, seed=0) (DummyVecEnv, Monitor), the algorithm's seed=0,
and for `normalize: true` VecNormalize with the algorithm's gamma.
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from envs import ENVS, GYM_IDS, make_env  # noqa: E402
from policy import POLICY_DIR, policy_path, vecnormalize_path  # noqa: E402

SEED = 0

# rl-zoo3 2.9.2, hyperparams/sac.yml and ppo.yml (the entries named in the docstring).
HYPERPARAMS = {
    "pendulum": {
        "algo": "sac",
        "zoo_entry": "sac.yml Pendulum-v1",
        "n_envs": 1,
        "n_timesteps": 20_000,
        "normalize": False,
        "kwargs": {"policy": "MlpPolicy", "learning_rate": 1e-3},
    },
    "mountain-car": {
        "algo": "sac",
        "zoo_entry": "sac.yml MountainCarContinuous-v0",
        "n_envs": 1,
        "n_timesteps": 50_000,
        "normalize": False,
        "kwargs": {
            "policy": "MlpPolicy",
            "learning_rate": 3e-4,
            "buffer_size": 50_000,
            "batch_size": 512,
            "ent_coef": 0.1,
            "train_freq": 32,
            "gradient_steps": 32,
            "gamma": 0.9999,
            "tau": 0.01,
            "learning_starts": 0,
            "use_sde": True,
            "policy_kwargs": {"log_std_init": -3.67, "net_arch": [64, 64], "use_expln": True},
        },
    },
    "lunar-lander": {
        "algo": "ppo",
        "zoo_entry": "ppo.yml LunarLanderContinuous-v3",
        "n_envs": 16,
        "n_timesteps": 1_000_000,
        "normalize": False,
        "kwargs": {
            "policy": "MlpPolicy",
            "n_steps": 1024,
            "batch_size": 64,
            "gae_lambda": 0.98,
            "gamma": 0.999,
            "n_epochs": 4,
            "ent_coef": 0.01,
        },
    },
    "reacher": {
        "algo": "ppo",
        "zoo_entry": "ppo.yml Reacher-v2",
        "n_envs": 1,
        "n_timesteps": 1_000_000,
        "normalize": True,  # VecNormalize(gamma=0.9), obs and reward
        "kwargs": {
            "policy": "MlpPolicy",
            "batch_size": 32,
            "n_steps": 512,
            "gamma": 0.9,
            "learning_rate": 0.000104019,
            "ent_coef": 7.52585e-08,
            "clip_range": 0.3,
            "n_epochs": 5,
            "gae_lambda": 1.0,
            "max_grad_norm": 0.9,
            "vf_coef": 0.950368,
        },
    },
}


def train(name, out_dir, steps=None, verbose=1):
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    hp = HYPERPARAMS[name]
    n_timesteps = steps or hp["n_timesteps"]
    set_random_seed(SEED)
    venv = make_vec_env(lambda: make_env(name), n_envs=hp["n_envs"], seed=SEED)
    if hp["normalize"]:
        venv = VecNormalize(venv, gamma=hp["kwargs"]["gamma"])
    cls = {"sac": SAC, "ppo": PPO}[hp["algo"]]
    model = cls(env=venv, seed=SEED, device="cpu", verbose=verbose, **hp["kwargs"])
    wall0, cpu0 = time.time(), time.process_time()
    model.learn(total_timesteps=n_timesteps)
    wall, cpu = time.time() - wall0, time.process_time() - cpu0

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model.save(str(policy_path(name, out_dir)))
    if hp["normalize"]:
        venv.save(str(vecnormalize_path(name, out_dir)))
    import gymnasium
    import stable_baselines3

    info = {
        "env": name,
        "gym_id": GYM_IDS[name],
        "env_kwargs": {"continuous": True} if name == "lunar-lander" else {},
        "algo": hp["algo"],
        "rl_zoo3_entry": hp["zoo_entry"] + " (rl-zoo3 2.9.2)",
        "n_envs": hp["n_envs"],
        "n_timesteps": n_timesteps,
        "vecnormalize": {"gamma": hp["kwargs"]["gamma"]} if hp["normalize"] else None,
        "hyperparameters": hp["kwargs"],
        "seed": SEED,
        "torch_threads": torch.get_num_threads(),
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "command": f"python bench/agents/train_policies.py --env {name}"
        + (f" --steps {steps}" if steps else ""),
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gymnasium.__version__,
            "numpy": np.__version__,
        },
    }
    (out_dir / f"{name}-train.json").write_text(json.dumps(info, indent=1) + "\n")
    print(f"{name}: {n_timesteps} steps in {wall:.0f} s wall, {cpu:.0f} s CPU -> "
          f"{policy_path(name, out_dir)}", flush=True)
    venv.close()
    return info


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", choices=ENVS, action="append", help="train only this env (repeatable)")
    ap.add_argument("--out", default=str(POLICY_DIR), help="output folder (default bench/agents/policies)")
    ap.add_argument("--steps", type=int, help="override the number of timesteps (for a quick try)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args()
    for name in args.env or ENVS:
        train(name, args.out, args.steps, verbose=0 if args.quiet else 1)


if __name__ == "__main__":
    sys.exit(main())
