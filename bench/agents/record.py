#!/usr/bin/env python3
"""Record the paper's protocol with the trained policies, in envdrift's transition format.

    python bench/agents/record.py --env pendulum --set tune [--jobs 2]
    python bench/agents/record.py --env all --set holdout
    python bench/agents/record.py --env all --set holdout --calibration-steps 100000 \
        --undrifted-runs 3 --undrifted-steps 100000
    python bench/agents/record.py --env pendulum --set holdout --only calibration,undrifted \
        --undrifted-runs 3
    python bench/agents/record.py --env reacher --set attribution --drift joint0-gear --jobs 1

Layout of one recorded set (a contract with the Rust side):

    OUT/manifest.json
    OUT/model-M/train.jsonl           TRAIN_STEPS steps of the training (undrifted) env
    OUT/model-M/reference.jsonl       REFERENCE_STEPS steps of the training env, a separate run
    OUT/model-M/production-R.jsonl    PRODUCTION_STEPS steps: 0..DRIFT_AT-1 undrifted, then a
                                      reset into the drifted env at step DRIFT_AT
    OUT/model-M/calibration.jsonl     CALIBRATION_STEPS steps of the training env (only with
                                      --calibration-steps N > 0), for calibrating thresholds
    OUT/model-M/undrifted-K.jsonl     UNDRIFTED_STEPS steps of the training env, K = 0..UNDRIFTED_RUNS-1
                                      (only with --undrifted-runs K > 0), for measuring false alarms

The two optional kinds add "calibration" (a path) and "undrifted" (a list of paths) to each
model's manifest entry, and "calibration" / "undrifted" to "returns", only when recorded: with
their flags at 0 (the default) the files and manifest.json are what they were before these
flags existed. `--only calibration,undrifted` records just those files for a set that is
already recorded and merges them into its manifest.json (the other files are not touched).

OUT defaults to /work/recordings/<set>/<env>/ (outside the repository). Each line is
{"obs", "action", "reward", "next_obs", "terminated", "truncated"}, floats printed by json.dumps
(Python's repr of float64: shortest round trip). obs are what the env returned (float32 envs
widened to float64 exactly); action is what was sent to the env: the deterministic policy
action clipped to the action space. The env is reset on terminated or truncated; the next line
starts from the state after reset(). In a production file the step DRIFT_AT-1 is the last of the
undrifted env: if its episode had not ended there it is written with "truncated": true.

Seeds: --set tune has seed_base 0, --set holdout 1000. Model M's training run is seeded
s = seed_base + 100*M, its reference run s + 1, its production run R s + 10 + R, its calibration
run s + 2, its undrifted run K s + 50 + K (K < 50, so no two files share a seed). A run seeded s
calls env.reset(seed=s) and env.action_space.seed(s) once at its start (later resets continue the
env's own generator); the drifted part of a production run does the same on the drifted env with
the same s, and the MountainCar wind generator is seeded from it (SeedSequence([s, 1])).

Returns in the manifest are those of episodes that the env ended (terminated or its time limit);
an episode cut by the drift switch or by the end of a file is left out.

Single-dimension drifts (the attribution benchmark, issue 21): `--set attribution --drift NAME`
records a set whose production files switch into envs.SINGLE_DRIFTS[env][NAME] instead of the
paper's drift (NAME: joint0-gear, joint1-gear for reacher; main-engine, side-engine for
lunar-lander). Each such drift has its own seed_base (ATTRIBUTION_SEEDS, 2000 to 5000; at most
10 models, so its seeds are used by no other set), its own folder (default
/work/recordings/attribution/<env>-<NAME>/), and its manifest names it: "drift" is its
description, and two keys only such a manifest has, "drift_name" (NAME) and "drifted_action"
(the action dimension it changes). The layout is otherwise the standard one. `--drift paper`
(the default) is the paper's drift, and the only one --set tune and holdout take: their files
and manifests are what they were before --drift existed.
"""

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

from envs import DIMS, DRIFTS, ENVS, GYM_IDS, SINGLE_DRIFTS, make_env

SETS = {"tune": 0, "holdout": 1000}
PAPER_DRIFT = "paper"
# The attribution set's seed_base per single-dimension drift (models < 10 keep each drift's
# seeds, seed_base .. seed_base + 999, apart from every other set's).
ATTRIBUTION_SEEDS = {("reacher", "joint0-gear"): 2000, ("reacher", "joint1-gear"): 3000,
                     ("lunar-lander", "main-engine"): 4000, ("lunar-lander", "side-engine"): 5000}
MAX_ATTRIBUTION_MODELS = 10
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
    """Write one file; return (relative path, episode returns (undrifted, drifted), steps,
    seconds spent in the stepping loop)."""
    name, out_dir, rel, seed, steps, drift_at, *drift = task
    # drift: True (the paper's) or a single-dimension drift's name (envs.SINGLE_DRIFTS).
    drift = drift[0] if drift else True
    envs = [make_env(name, drifted=False)]
    if drift_at is not None:
        envs.append(make_env(name, drifted=drift))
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
    t_start = time.perf_counter()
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
    seconds = time.perf_counter() - t_start
    os.replace(tmp, path)
    for e in envs:
        e.close()
    return rel, returns, steps, seconds


def _init_worker():
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


STANDARD_KINDS = ("train", "reference", "production")
# The optional kinds, which --only can record alone into an existing set.
EXTRA_KINDS = ("calibration", "undrifted")
DEFAULT_CALIBRATION_STEPS = 100000
DEFAULT_UNDRIFTED_STEPS = 100000
# Seed offsets from the model's seed s (train s, reference s + 1, production R s + 10 + R).
CALIBRATION_SEED = 2
UNDRIFTED_SEED = 50
MAX_UNDRIFTED_RUNS = 50  # s + 50 + K stays below the next model's s + 100
# Canonical key orders (a merged manifest reads the same as one recorded in one go).
ENTRY_ORDER = ("seed", "train", "reference", "production", "calibration", "undrifted")
RETURNS_ORDER = ("train", "reference", "production_undrifted", "production_drifted",
                 "calibration", "undrifted")


def _ordered(d, order):
    keys = [k for k in order if k in d] + [k for k in d if k not in order]
    return {k: d[k] for k in keys}


def plan(seed_base, models, runs, train_steps, reference_steps, production_steps, drift_at,
         calibration_steps=0, undrifted_runs=0, undrifted_steps=DEFAULT_UNDRIFTED_STEPS,
         kinds=STANDARD_KINDS + EXTRA_KINDS):
    """The files to record: (kinds, model entries, tasks), a task being
    (kind, model, rel, seed, steps, drift_at). Only kinds in `kinds` with a nonzero size are
    planned; each model entry has the keys of the kinds planned."""
    tasks = []
    entries = []
    for m in range(models):
        s = seed_base + 100 * m
        d = f"model-{m}"
        entry = {"seed": s}
        if "train" in kinds:
            entry["train"] = f"{d}/train.jsonl"
            tasks.append(("train", m, entry["train"], s, train_steps, None))
        if "reference" in kinds:
            entry["reference"] = f"{d}/reference.jsonl"
            tasks.append(("reference", m, entry["reference"], s + 1, reference_steps, None))
        if "production" in kinds:
            entry["production"] = []
            for r in range(runs):
                rel = f"{d}/production-{r}.jsonl"
                tasks.append(("production", m, rel, s + 10 + r, production_steps, drift_at))
                entry["production"].append(rel)
        if "calibration" in kinds and calibration_steps > 0:
            entry["calibration"] = f"{d}/calibration.jsonl"
            tasks.append(("calibration", m, entry["calibration"], s + CALIBRATION_SEED,
                          calibration_steps, None))
        if "undrifted" in kinds and undrifted_runs > 0:
            entry["undrifted"] = []
            for k in range(undrifted_runs):
                rel = f"{d}/undrifted-{k}.jsonl"
                tasks.append(("undrifted", m, rel, s + UNDRIFTED_SEED + k, undrifted_steps, None))
                entry["undrifted"].append(rel)
        entries.append(entry)
    planned = [k for k in STANDARD_KINDS + EXTRA_KINDS
               if k in kinds and (k in STANDARD_KINDS or any(t[0] == k for t in tasks))]
    return planned, entries, tasks


def _run_tasks(name, out, tasks, jobs, drift=PAPER_DRIFT):
    """Record every task (longest first, so the pool ends together); results by task index."""
    order = sorted(range(len(tasks)), key=lambda i: -tasks[i][4])
    results = {}
    t0 = time.time()

    def note(i):
        rel, _, steps, secs = results[i]
        print(f"  {name} {rel}: {steps} steps in {secs:.0f} s ({steps / max(secs, 1e-9):.0f} steps/s; "
              f"{time.time() - t0:.0f} s since start)", flush=True)

    args = [(name, str(out), t[2], t[3], t[4], t[5]) for t in tasks]
    if drift != PAPER_DRIFT:
        args = [a + (drift,) for a in args]
    if jobs <= 1:
        _init_worker()
        for i in order:
            results[i] = record_run(args[i])
            note(i)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(jobs, initializer=_init_worker) as pool:
            futs = {i: pool.apply_async(record_run, (args[i],)) for i in order}
            for i in order:
                results[i] = futs[i].get()
                note(i)
    return results, time.time() - t0


def _returns(tasks, results, kinds):
    rets = {}
    for k in kinds:
        if k == "production":
            rets["production_undrifted"] = []
            rets["production_drifted"] = []
        else:
            rets[k] = []
    for i, (kind, *_rest) in enumerate(tasks):
        _, (und, dri), _, _ = results[i]
        if kind == "production":
            rets["production_undrifted"] += und
            rets["production_drifted"] += dri
        else:
            rets[kind] += und
    return rets


def _write_manifest(out, manifest):
    path = Path(out) / "manifest.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    os.replace(tmp, path)


def _summary(name, set_name, out, tasks, results, wall):
    steps = sum(r[2] for r in results.values())
    cpu = sum(r[3] for r in results.values())
    print(f"{name} ({set_name}): {len(tasks)} files, {steps} steps in {wall:.0f} s wall "
          f"({steps / max(wall, 1e-9):.0f} steps/s over the pool, "
          f"{steps / max(cpu, 1e-9):.0f} steps/s per worker) -> {out}", flush=True)


def seed_base_of(name, set_name, drift=PAPER_DRIFT):
    """The set's seed_base: SETS for the paper's drift (tune, holdout), ATTRIBUTION_SEEDS for a
    single-dimension drift (set attribution); any other pairing is refused."""
    if drift == PAPER_DRIFT:
        if set_name not in SETS:
            sys.exit(f"--set {set_name} records single-dimension drifts: give --drift NAME")
        return SETS[set_name]
    if set_name != "attribution":
        sys.exit(f"--drift {drift} records into --set attribution (its own seeds), not {set_name}")
    if (name, drift) not in ATTRIBUTION_SEEDS:
        known = ", ".join(f"{e} {d}" for e, d in ATTRIBUTION_SEEDS)
        sys.exit(f"no single-dimension drift {drift!r} for {name} (known: {known})")
    return ATTRIBUTION_SEEDS[(name, drift)]


def record_env(name, set_name, out, models, runs, train_steps, reference_steps, production_steps,
               drift_at, jobs, calibration_steps=0, undrifted_runs=0,
               undrifted_steps=DEFAULT_UNDRIFTED_STEPS, drift=PAPER_DRIFT):
    """Record a whole set (the standard files, and the optional kinds whose size is nonzero);
    `drift` is the production files' drift: the paper's, or a single-dimension one's name."""
    seed_base = seed_base_of(name, set_name, drift)
    if drift != PAPER_DRIFT and models > MAX_ATTRIBUTION_MODELS:
        sys.exit(f"--models is at most {MAX_ATTRIBUTION_MODELS} with --drift (seeds "
                 f"seed_base + 100*M must stay below the next drift's)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    kinds, entries, tasks = plan(seed_base, models, runs, train_steps, reference_steps,
                                 production_steps, drift_at, calibration_steps, undrifted_runs,
                                 undrifted_steps)
    results, wall = _run_tasks(name, out, tasks, jobs, drift)
    manifest = {
        "format": "envdrift-recording/1",
        "env": name,
        "gym_id": GYM_IDS[name],
        "policy": ALGOS[name],
        "policy_file": f"bench/agents/policies/{name}.zip",
        "drift": DRIFTS[name] if drift == PAPER_DRIFT else SINGLE_DRIFTS[name][drift][1],
        "drift_at": drift_at,
        "seed_base": seed_base,
        "label_transform": LABEL_TRANSFORM.get(name),
        "models": entries,
        "returns": _returns(tasks, results, kinds),
    }
    if drift != PAPER_DRIFT:
        manifest["drift_name"] = drift
        manifest["drifted_action"] = SINGLE_DRIFTS[name][drift][0]
    _write_manifest(out, manifest)
    _summary(name, set_name, out, tasks, results, wall)


def record_only(name, set_name, out, only, jobs, calibration_steps, undrifted_runs, undrifted_steps):
    """Record only the kinds in `only` (a subset of EXTRA_KINDS) for the set already in `out`,
    for every model of its manifest, and merge them into its manifest.json (their entries and
    returns replace any recorded before; nothing else in the manifest or the folder changes)."""
    seed_base = seed_base_of(name, set_name)
    out = Path(out)
    path = out / "manifest.json"
    if not path.exists():
        sys.exit(f"{path}: no recorded set to add to (record it without --only first)")
    man = json.loads(path.read_text())
    if man.get("format") != "envdrift-recording/1" or man.get("env") != name:
        sys.exit(f"{path}: format {man.get('format')!r}, env {man.get('env')!r}; expected "
                 f"envdrift-recording/1 for {name}")
    if man.get("seed_base") != seed_base:
        sys.exit(f"{path}: seed_base {man.get('seed_base')}, but --set {set_name} has {seed_base}")
    models = len(man["models"])
    for m, entry in enumerate(man["models"]):
        if entry.get("seed") != seed_base + 100 * m:
            sys.exit(f"{path}: model {m} has seed {entry.get('seed')}, expected {seed_base + 100 * m}")
    kinds, entries, tasks = plan(seed_base, models, 0, 0, 0, 0, None, calibration_steps,
                                 undrifted_runs, undrifted_steps, kinds=only)
    if not tasks:
        sys.exit("nothing to record")
    results, wall = _run_tasks(name, out, tasks, jobs)
    # Re-read: the manifest is replaced only now, after every file is written.
    man = json.loads(path.read_text())
    for entry, new in zip(man["models"], entries):
        for k in kinds:
            entry[k] = new[k]
    man["models"] = [_ordered(e, ENTRY_ORDER) for e in man["models"]]
    man["returns"] = _ordered({**man["returns"], **_returns(tasks, results, kinds)}, RETURNS_ORDER)
    _write_manifest(out, man)
    _summary(name, set_name, out, tasks, results, wall)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", required=True, choices=list(ENVS) + ["all"])
    ap.add_argument("--set", required=True, choices=list(SETS) + ["attribution"],
                    help="tune (seed_base 0), holdout (1000): the paper's drift; attribution: a "
                         "single-dimension --drift, its own seed_base (ATTRIBUTION_SEEDS)")
    ap.add_argument("--out", help="output folder (default /work/recordings/<set>/<env>); only with one env")
    ap.add_argument("--models", type=int, default=3)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--train-steps", type=int, default=20000)
    ap.add_argument("--reference-steps", type=int, default=4000)
    ap.add_argument("--production-steps", type=int, default=6000)
    ap.add_argument("--drift-at", type=int, default=3000)
    ap.add_argument("--calibration-steps", type=int, nargs="?", const=DEFAULT_CALIBRATION_STEPS,
                    default=None, metavar="N",
                    help="per model, a calibration run of N undrifted steps, seed s + 2 (default 0: "
                         f"none; the flag alone, or --only calibration without it: {DEFAULT_CALIBRATION_STEPS})")
    ap.add_argument("--undrifted-runs", type=int, default=0, metavar="K",
                    help=f"per model, K undrifted test runs, seeds s + {UNDRIFTED_SEED} + K (default 0: none)")
    ap.add_argument("--undrifted-steps", type=int, default=DEFAULT_UNDRIFTED_STEPS, metavar="N",
                    help=f"steps of each undrifted test run (default {DEFAULT_UNDRIFTED_STEPS})")
    ap.add_argument("--only", metavar="KINDS",
                    help="comma-separated subset of calibration,undrifted: record only these for the "
                         "set already in the output folder, merging them into its manifest.json "
                         "(--models, --runs and the standard sizes are then ignored)")
    ap.add_argument("--jobs", type=int, default=2)
    drifts = sorted({d for ds in SINGLE_DRIFTS.values() for d in ds})
    ap.add_argument("--drift", default=PAPER_DRIFT, choices=[PAPER_DRIFT] + drifts,
                    help="the production files' drift: the paper's (default; sets tune and holdout) "
                         "or a single-dimension one (set attribution, one env that has it; "
                         "envs.SINGLE_DRIFTS)")
    args = ap.parse_args()
    names = list(ENVS) if args.env == "all" else [args.env]
    if args.out and len(names) > 1:
        sys.exit("--out needs a single --env")
    if args.drift != PAPER_DRIFT or args.set == "attribution":
        if len(names) > 1:
            sys.exit("--drift needs a single --env")
        seed_base_of(names[0], args.set, args.drift)
        if args.only is not None:
            sys.exit("--only is for the paper's sets (tune, holdout)")
    only = None
    if args.only is not None:
        only = [k.strip() for k in args.only.split(",") if k.strip()]
        bad = [k for k in only if k not in EXTRA_KINDS]
        if bad or not only:
            sys.exit(f"--only takes a subset of {','.join(EXTRA_KINDS)}, not {args.only!r}")
    calibration_steps = args.calibration_steps
    if calibration_steps is None:
        calibration_steps = DEFAULT_CALIBRATION_STEPS if only and "calibration" in only else 0
    if calibration_steps < 0 or args.undrifted_runs < 0 or args.undrifted_steps <= 0:
        sys.exit("--calibration-steps and --undrifted-runs must be >= 0, --undrifted-steps > 0")
    if args.undrifted_runs > MAX_UNDRIFTED_RUNS:
        sys.exit(f"--undrifted-runs is at most {MAX_UNDRIFTED_RUNS} (seeds s + 50 .. s + 99)")
    if only is None and 10 + args.runs > 100:
        sys.exit("--runs is at most 90 (production seeds s + 10 + R would reach the next "
                 "model's s + 100)")
    if args.undrifted_runs > 0 and only is None and 10 + args.runs > UNDRIFTED_SEED:
        sys.exit(f"--runs is at most {UNDRIFTED_SEED - 10} with --undrifted-runs (production seeds "
                 f"s + 10 + R would reach the undrifted runs' s + {UNDRIFTED_SEED} + K)")
    if only is not None:
        if "calibration" in only and calibration_steps == 0:
            sys.exit("--only calibration needs --calibration-steps N > 0")
        if "undrifted" in only and args.undrifted_runs == 0:
            sys.exit("--only undrifted needs --undrifted-runs K > 0")
    elif not 0 < args.drift_at < args.production_steps:
        sys.exit("--drift-at must lie inside the production run")
    for name in names:
        out = args.out or f"/work/recordings/{args.set}/{name}"
        if args.drift != PAPER_DRIFT:
            out = args.out or f"/work/recordings/attribution/{name}-{args.drift}"
        if only is not None:
            record_only(name, args.set, out, only, args.jobs, calibration_steps,
                        args.undrifted_runs, args.undrifted_steps)
        else:
            record_env(name, args.set, out, args.models, args.runs, args.train_steps,
                       args.reference_steps, args.production_steps, args.drift_at, args.jobs,
                       calibration_steps, args.undrifted_runs, args.undrifted_steps, args.drift)


if __name__ == "__main__":
    main()
