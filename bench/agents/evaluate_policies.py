#!/usr/bin/env python3
"""Returns of each trained policy, undrifted and drifted, beside the paper's Table I.

    python bench/agents/evaluate_policies.py [--env NAME] [--episodes 30] [--seed 20000]

Deterministic actions (clipped to the action space). Episode i of each env (undrifted and
drifted alike) starts from reset(seed=SEED + i); the action space is seeded the same way. Writes
bench/agents/returns.json (every episode return, mean, sd with ddof=1 and ddof=0) and prints a
Markdown table. With --env, only that env is evaluated and its entry in returns.json replaced.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from envs import ENVS, GYM_IDS, make_env
from policy import ALGOS, load_policy, one_thread

HERE = Path(__file__).resolve().parent
RETURNS = HERE / "returns.json"

# The paper's Table I: (mean, sd) of episode returns, undrifted and drifted.
PAPER = {
    "pendulum": ((-143.44, 81.23), (-147.99, 85.73)),
    "mountain-car": ((94.65, 1.10), (93.76, 2.07)),
    "lunar-lander": ((271.82, 26.40), (251.82, 56.96)),
    "reacher": ((-4.41, 1.32), (-4.52, 1.48)),
}
LABELS = {
    "pendulum": "Pendulum (SAC)",
    "mountain-car": "MountainCarContinuous (SAC)",
    "lunar-lander": "LunarLander (PPO)",
    "reacher": "Reacher (PPO)",
}


def episode_returns(name, drifted, episodes, seed, act=None):
    env = make_env(name, drifted=drifted)
    if act is None:
        act = load_policy(name, env.action_space)
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        env.action_space.seed(seed + i)
        total = 0.0
        while True:
            obs, r, term, trunc, _ = env.step(act(obs))
            total += float(r)
            if term or trunc:
                break
        out.append(total)
    env.close()
    return out, act


def summary(xs):
    a = np.asarray(xs, dtype=np.float64)
    return {
        "returns": [float(x) for x in a],
        "mean": float(a.mean()),
        "sd": float(a.std(ddof=1)),
        "sd_ddof0": float(a.std(ddof=0)),
    }


def fmt(m, s, digits):
    return f"{m:.{digits}f} ± {s:.{digits}f}"


def table(results):
    lines = [
        "| Env (policy) | undrifted (here) | drifted (here) | undrifted (paper) | drifted (paper) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name in ENVS:
        if name not in results:
            continue
        r = results[name]
        (pu, psu), (pd, psd) = PAPER[name]
        lines.append(
            f"| {LABELS[name]} | {fmt(r['undrifted']['mean'], r['undrifted']['sd'], 2)} | "
            f"{fmt(r['drifted']['mean'], r['drifted']['sd'], 2)} | {fmt(pu, psu, 2)} | {fmt(pd, psd, 2)} |"
        )
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", choices=ENVS, action="append", help="evaluate only this env (repeatable)")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=20000)
    ap.add_argument("--out", default=str(RETURNS))
    args = ap.parse_args()
    one_thread()
    names = args.env or list(ENVS)

    out_path = Path(args.out)
    results = {}
    if out_path.exists():
        results = json.loads(out_path.read_text()).get("envs", {})
    for name in names:
        t0 = time.time()
        und, act = episode_returns(name, False, args.episodes, args.seed)
        dri, _ = episode_returns(name, True, args.episodes, args.seed, act=act)
        results[name] = {
            "gym_id": GYM_IDS[name],
            "policy": ALGOS[name],
            "policy_file": f"bench/agents/policies/{name}.zip",
            "episodes": args.episodes,
            "seeds": f"reset(seed={args.seed} + i), i = 0..{args.episodes - 1}",
            "undrifted": summary(und),
            "drifted": summary(dri),
            "paper": {"undrifted": list(PAPER[name][0]), "drifted": list(PAPER[name][1])},
        }
        print(f"{name}: {time.time() - t0:.1f} s", flush=True)

    import gymnasium
    import stable_baselines3
    import torch

    doc = {
        "command": "python bench/agents/evaluate_policies.py"
        + "".join(f" --env {n}" for n in (args.env or []))
        + (f" --episodes {args.episodes}" if args.episodes != 30 else "")
        + (f" --seed {args.seed}" if args.seed != 20000 else ""),
        "deterministic": True,
        "sd": "sample sd, ddof=1 (sd_ddof0: population sd)",
        "versions": {
            "python": platform.python_version(),
            "gymnasium": gymnasium.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
        "envs": {n: results[n] for n in ENVS if n in results},
    }
    out_path.write_text(json.dumps(doc, indent=1) + "\n")
    print()
    print(table(results))


if __name__ == "__main__":
    main()
