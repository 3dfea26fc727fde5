"""Load a trained policy from bench/agents/policies/ as a plain function obs -> action.

    act = load_policy("reacher")        # PPO + its VecNormalize statistics
    action = act(obs)                   # deterministic, clipped to the action space, float32

The action returned is exactly what the scripts send to the environment (and record).
"""

import os
import pickle
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
# ENVDRIFT_POLICY_DIR points the scripts at another folder of policies (e.g. a trial run).
POLICY_DIR = Path(os.environ.get("ENVDRIFT_POLICY_DIR", HERE / "policies"))
REPO = HERE.parent.parent

# Which algorithm trained each env's policy (the paper's Table I).
ALGOS = {"pendulum": "sac", "mountain-car": "sac", "lunar-lander": "ppo", "reacher": "ppo"}
# Envs whose policy was trained behind VecNormalize (observation statistics saved as .pkl).
NORMALIZED = {"reacher"}


def policy_path(name, policy_dir=POLICY_DIR):
    return Path(policy_dir) / f"{name}.zip"


def vecnormalize_path(name, policy_dir=POLICY_DIR):
    return Path(policy_dir) / f"{name}-vecnormalize.pkl"


def one_thread():
    """One torch thread (and one OpenMP/BLAS thread) in this process."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)


def load_policy(name, action_space, policy_dir=POLICY_DIR):
    """Return act(obs) -> np.ndarray float32, deterministic, clipped to `action_space`."""
    one_thread()
    from stable_baselines3 import PPO, SAC

    cls = {"sac": SAC, "ppo": PPO}[ALGOS[name]]
    model = cls.load(str(policy_path(name, policy_dir)), device="cpu")
    vecnorm = None
    if name in NORMALIZED:
        # VecNormalize pickles itself without its venv; normalize_obs needs only obs_rms.
        with open(vecnormalize_path(name, policy_dir), "rb") as f:
            vecnorm = pickle.load(f)
        vecnorm.training = False
        vecnorm.norm_reward = False
    low = action_space.low.astype(np.float32)
    high = action_space.high.astype(np.float32)

    import torch

    policy = model.policy
    policy.set_training_mode(False)
    squash = bool(policy.squash_output)  # SAC: tanh-squashed, rescaled to the bounds

    def act(obs):
        """Bit for bit what model.predict(obs, deterministic=True) returns, clipped to the
        action space, without predict's per-call overhead (no distribution object)."""
        x = np.asarray(obs, dtype=np.float32)
        if vecnorm is not None:
            x = vecnorm.normalize_obs(x).astype(np.float32)
        with torch.no_grad():
            x = torch.as_tensor(x).reshape(1, -1)
            if squash:
                # SAC: the mode of the squashed Gaussian (also with gSDE) is tanh(mean).
                mean, _, _ = policy.actor.get_action_dist_params(x)
                a = policy.unscale_action(torch.tanh(mean).numpy().reshape(-1))
            else:
                # PPO: the mode of the diagonal Gaussian is its mean.
                latent = policy.mlp_extractor.forward_actor(
                    policy.extract_features(x, policy.pi_features_extractor))
                a = policy.action_net(latent).numpy().reshape(-1)
        return np.clip(np.asarray(a, dtype=np.float32), low, high)

    act.model = model
    act.vecnorm = vecnorm

    return act
