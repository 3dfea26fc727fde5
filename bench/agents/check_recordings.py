#!/usr/bin/env python3
"""Check recorded sets: line counts, dimensions, fields, finiteness, episode boundaries.

    python bench/agents/check_recordings.py /work/recordings/tune/pendulum [...]
    python bench/agents/check_recordings.py /work/recordings/*/*

For each folder: manifest.json keys; every file named in it exists with the expected number of
lines (from the manifest's drift_at and the standard sizes, or --train-steps etc.); obs/next_obs
and action lengths match the env (Pendulum 3/1, MountainCar 2/1, LunarLander 8/2, Reacher 10/2);
only the six fields; all numbers finite; obs of a line equals next_obs of the line before unless
that one ended an episode; in production files the line DRIFT_AT-1 ends an episode. Needs only
the standard library. Prints one summary line per folder; exits 1 on any error.
"""

import argparse
import json
import math
import sys
from pathlib import Path

DIMS = {"pendulum": (3, 1), "mountain-car": (2, 1), "lunar-lander": (8, 2), "reacher": (10, 2)}
KEYS = {"format", "env", "gym_id", "policy", "policy_file", "drift", "drift_at", "seed_base",
        "label_transform", "models", "returns"}
FIELDS = {"obs", "action", "reward", "next_obs", "terminated", "truncated"}


def check_file(path, n_expected, dims, drift_at=None):
    errors = []
    n = 0
    prev = None
    episodes = 0
    do, da = dims
    with open(path) as f:
        for i, line in enumerate(f):
            n += 1
            rec = json.loads(line)
            if set(rec) != FIELDS:
                errors.append(f"{path}:{i + 1}: fields {sorted(rec)}")
                break
            if len(rec["obs"]) != do or len(rec["next_obs"]) != do or len(rec["action"]) != da:
                errors.append(f"{path}:{i + 1}: dims {len(rec['obs'])}/{len(rec['action'])}/{len(rec['next_obs'])}")
                break
            nums = rec["obs"] + rec["next_obs"] + rec["action"] + [rec["reward"]]
            if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in nums):
                errors.append(f"{path}:{i + 1}: non-finite number")
                break
            if not isinstance(rec["terminated"], bool) or not isinstance(rec["truncated"], bool):
                errors.append(f"{path}:{i + 1}: flags not bool")
                break
            if prev is not None and not (prev["terminated"] or prev["truncated"]) and prev["next_obs"] != rec["obs"]:
                errors.append(f"{path}:{i + 1}: obs is not the previous next_obs")
                break
            if drift_at is not None and i == drift_at - 1 and not (rec["terminated"] or rec["truncated"]):
                errors.append(f"{path}:{i + 1}: the last undrifted step does not end an episode")
                break
            if rec["terminated"] or rec["truncated"]:
                episodes += 1
            prev = rec
    if n != n_expected:
        errors.append(f"{path}: {n} lines, expected {n_expected}")
    return n, episodes, errors


def check_dir(d, args):
    d = Path(d)
    man = json.loads((d / "manifest.json").read_text())
    errors = []
    if set(man) != KEYS:
        errors.append(f"{d}/manifest.json: keys {sorted(man)}")
    if man.get("format") != "envdrift-recording/1":
        errors.append(f"{d}/manifest.json: format {man.get('format')!r}")
    dims = DIMS[man["env"]]
    drift_at = man["drift_at"]
    total = 0
    files = 0
    for m in man["models"]:
        jobs = [(m["train"], args.train_steps, None), (m["reference"], args.reference_steps, None)]
        jobs += [(p, args.production_steps, drift_at) for p in m["production"]]
        for rel, n_exp, da in jobs:
            n, _, errs = check_file(d / rel, n_exp, dims, da)
            total += n
            files += 1
            errors += errs
    r = man["returns"]
    status = "ok" if not errors else f"{len(errors)} error(s)"
    print(f"{d}: {status}; env {man['env']} obs {dims[0]} action {dims[1]}; {len(man['models'])} models, "
          f"{files} files, {total} lines; episodes train {len(r['train'])}, reference {len(r['reference'])}, "
          f"production {len(r['production_undrifted'])} undrifted / {len(r['production_drifted'])} drifted")
    for e in errors[:20]:
        print("  " + e)
    return not errors


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--train-steps", type=int, default=20000)
    ap.add_argument("--reference-steps", type=int, default=4000)
    ap.add_argument("--production-steps", type=int, default=6000)
    args = ap.parse_args()
    ok = all([check_dir(d, args) for d in args.dirs])
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
