#!/usr/bin/env python3
"""Record the paper's protocol with the trained policies, in envdrift's transition format.

    python bench/agents/record.py --env pendulum --set tune [--jobs 2]
    python bench/agents/record.py --env all --set holdout

Layout of one recorded set (a contract with the Rust side):

    OUT/manifest.json
    OUT/model-M/train.jsonl           TRAIN_STEPS steps of the training (undrifted) env
    OUT/model-M/reference.jsonl       REFERENCE_STEPS steps of the training env, a separate run
    OUT/model-M/production-R.jsonl    PRODUCTION_STEPS steps: 0..DRIFT_AT-1 undrifted, then a
                                      reset into the drifted env at step DRIFT_AT

OUT defaults to /work/recordings/<set>/<env>/ (outside the repository). Each line is
{"obs", "action", "reward", "next_obs", "terminated", "truncated"}, floats printed by json.dumps
(Python's repr of float64: shortest round trip). obs are what the env returned (float32 envs
widened to float64 exactly); action is what was sent to the env: the deterministic policy
action clipped to the action space. The env is reset on terminated or truncated; the next line
starts from the state after reset(). In a production file the step DRIFT_AT-1 is the last of the
undrifted env: if its episode had not ended there it is written with "truncated": true.

Seeds: --set tune has seed_base 0, --set holdout 1000. Model M's training run is seeded
s = seed_base + 100*M, its reference run s + 1, its production run R s + 10 + R. A run seeded s
calls env.reset(seed=s) and env.action_space.seed(s) once at its start (later resets continue the
env's own generator); the drifted part of a production run does the same on the drifted env with
the same s, and the MountainCar wind generator is seeded from it (SeedSequence([s, 1])).

Returns in the manifest are those of episodes that the env ended (terminated or its time limit);
an episode cut by the drift switch or by the end of a file is left out.
"""

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

from envs import DIMS, DRIFTS, ENVS, GYM_IDS, make_env

SETS = {"tune": 0, "holdout": 1000}
LABEL_TRANSFORM = {"lunar-lander": "lunar-lander"}
ALGOS = {"pendulum": "sac", "mountain-car": "sac", "lunar-lander": "ppo", "reacher": "ppo"}

_ACT = {}


def _policy(name, action_space):
    if name not in _ACT:
        from policy import load_policy

        _ACT[name] = load_policy(name, action_space)
    return _ACT[name]


def _floats(x):
    return [float(v) for v in x]


def record_run(task):
    """Write one file; return (relative path, episode returns (undrifted, drifted), steps)."""
    name, out_dir, rel, seed, steps, drift_at = task
    envs = [make_env(name, drifted=False)]
    if drift_at is not None:
        envs.append(make_env(name, drifted=True))
    act = _policy(name, envs[0].action_space)
    returns = ([], [])
    path = Path(out_dir) / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".jsonl.tmp")
    part = 0
    env = envs[0]
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    total = 0.0
    with open(tmp, "w") as f:
        for t in range(steps):
            if drift_at is not None and t == drift_at:
                part = 1
                env = envs[1]
                obs, _ = env.reset(seed=seed)
                env.action_space.seed(seed)
                total = 0.0
            action = act(obs)
            next_obs, reward, term, trunc, _ = env.step(action)
            term, trunc = bool(term), bool(trunc)
            total += float(reward)
            cut = drift_at is not None and t == drift_at - 1 and not (term or trunc)
            f.write(json.dumps({
                "obs": _floats(obs),
                "action": _floats(action),
                "reward": float(reward),
                "next_obs": _floats(next_obs),
                "terminated": term,
                "truncated": trunc or cut,
            }) + "\n")
            if term or trunc:
                returns[part].append(total)
                total = 0.0
                obs, _ = env.reset()
            else:
                obs = next_obs
    os.replace(tmp, path)
    for e in envs:
        e.close()
    return rel, returns, steps


def _init_worker():
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def record_env(name, set_name, out, models, runs, train_steps, reference_steps, production_steps,
               drift_at, jobs):
    seed_base = SETS[set_name]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = []
    entries = []
    for m in range(models):
        s = seed_base + 100 * m
        d = f"model-{m}"
        tasks.append((name, str(out), f"{d}/train.jsonl", s, train_steps, None))
        tasks.append((name, str(out), f"{d}/reference.jsonl", s + 1, reference_steps, None))
        prods = []
        for r in range(runs):
            rel = f"{d}/production-{r}.jsonl"
            tasks.append((name, str(out), rel, s + 10 + r, production_steps, drift_at))
            prods.append(rel)
        entries.append({"seed": s, "train": f"{d}/train.jsonl", "reference": f"{d}/reference.jsonl",
                        "production": prods})
    # Longest files first, so the pool ends together.
    order = sorted(range(len(tasks)), key=lambda i: -tasks[i][4])
    results = {}
    t0 = time.time()
    if jobs <= 1:
        _init_worker()
        for i in order:
            results[i] = record_run(tasks[i])
            print(f"  {name} {results[i][0]} ({time.time() - t0:.0f} s)", flush=True)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(jobs, initializer=_init_worker) as pool:
            futs = {i: pool.apply_async(record_run, (tasks[i],)) for i in order}
            for i in order:
                results[i] = futs[i].get()
                print(f"  {name} {results[i][0]} ({time.time() - t0:.0f} s)", flush=True)
    rets = {"train": [], "reference": [], "production_undrifted": [], "production_drifted": []}
    for i, task in enumerate(tasks):
        rel, (und, dri), _ = results[i]
        if rel.endswith("train.jsonl"):
            rets["train"] += und
        elif rel.endswith("reference.jsonl"):
            rets["reference"] += und
        else:
            rets["production_undrifted"] += und
            rets["production_drifted"] += dri
    manifest = {
        "format": "envdrift-recording/1",
        "env": name,
        "gym_id": GYM_IDS[name],
        "policy": ALGOS[name],
        "policy_file": f"bench/agents/policies/{name}.zip",
        "drift": DRIFTS[name],
        "drift_at": drift_at,
        "seed_base": seed_base,
        "label_transform": LABEL_TRANSFORM.get(name),
        "models": entries,
        "returns": rets,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    print(f"{name} ({set_name}): {len(tasks)} files in {time.time() - t0:.0f} s -> {out}", flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, choices=list(ENVS) + ["all"])
    ap.add_argument("--set", required=True, choices=list(SETS))
    ap.add_argument("--out", help="output folder (default /work/recordings/<set>/<env>); only with one env")
    ap.add_argument("--models", type=int, default=3)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--train-steps", type=int, default=20000)
    ap.add_argument("--reference-steps", type=int, default=4000)
    ap.add_argument("--production-steps", type=int, default=6000)
    ap.add_argument("--drift-at", type=int, default=3000)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    names = list(ENVS) if args.env == "all" else [args.env]
    if args.out and len(names) > 1:
        sys.exit("--out needs a single --env")
    if not 0 < args.drift_at < args.production_steps:
        sys.exit("--drift-at must lie inside the production run")
    for name in names:
        out = args.out or f"/work/recordings/{args.set}/{name}"
        record_env(name, args.set, out, args.models, args.runs, args.train_steps,
                   args.reference_steps, args.production_steps, args.drift_at, args.jobs)


if __name__ == "__main__":
    main()
