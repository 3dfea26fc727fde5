"""Record transitions of a gymnasium environment under a fixed controller, in envdrift's JSONL
format ({"obs","action","reward","next_obs","terminated","truncated"}), reset on terminated or
truncated, as the paper's data collection does.

    python record.py --env pendulum --steps 20000 --seed 0 --out pendulum-train.jsonl
    python record.py --env lunar-lander --steps 20000 --seed 1 --out lunar-train.jsonl

Controllers (deterministic): Pendulum energy swing-up plus PD balance near the top;
LunarLander gymnasium's own `heuristic` in continuous mode.
"""
import argparse
import json
import math

import gymnasium as gym
import numpy as np


def pendulum_controller(obs):
    cos_t, sin_t, w = obs
    theta = math.atan2(sin_t, cos_t)  # 0 at the top
    if cos_t > 0.85:
        u = -(12.0 * theta + 2.5 * w)
    else:
        # Energy relative to resting upright (m = l = 1, g = 10): E = w^2/6 + 5 (cos - 1).
        energy = w * w / 6.0 + 5.0 * (cos_t - 1.0)
        u = 2.0 * np.sign(w if abs(w) > 1e-3 else 1.0) * (0.0 - energy)
    return np.array([float(np.clip(u, -2.0, 2.0))])


def make(name, drifted=False):
    if name == "pendulum":
        return gym.make("Pendulum-v1", g=10.5 if drifted else 10.0), pendulum_controller
    if name == "lunar-lander":
        from gymnasium.envs.box2d.lunar_lander import heuristic

        extra = {"enable_wind": True, "wind_power": 5.0} if drifted else {}
        env = gym.make("LunarLander-v3", continuous=True, **extra)
        return env, lambda obs: np.asarray(heuristic(env.unwrapped, obs), dtype=np.float64)
    raise SystemExit(f"unknown env {name}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", required=True, choices=["pendulum", "lunar-lander"])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--drift-at", type=int, default=None,
                    help="from this step on, reset into the paper's drifted environment "
                         "(Pendulum g 10 -> 10.5; LunarLander wind_power 5)")
    args = ap.parse_args()
    env, policy = make(args.env)
    obs, _ = env.reset(seed=args.seed)
    returns, ret = [], 0.0
    with open(args.out, "w") as f:
        for step in range(args.steps):
            if args.drift_at is not None and step == args.drift_at:
                env, policy = make(args.env, drifted=True)
                obs, _ = env.reset(seed=args.seed + 1)
            action = policy(obs)
            nxt, reward, term, trunc, _ = env.step(action)
            f.write(json.dumps({
                "obs": [float(v) for v in obs],
                "action": [float(v) for v in action],
                "reward": float(reward),
                "next_obs": [float(v) for v in nxt],
                "terminated": bool(term),
                "truncated": bool(trunc),
            }) + "\n")
            ret += float(reward)
            if term or trunc:
                returns.append(ret)
                ret = 0.0
                obs, _ = env.reset()
            else:
                obs = nxt
    print(f"{args.out}: {args.steps} steps, {len(returns)} episodes, mean return "
          f"{np.mean(returns) if returns else float('nan'):.1f}")


if __name__ == "__main__":
    main()
