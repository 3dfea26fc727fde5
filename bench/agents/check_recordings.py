#!/usr/bin/env python3
"""Check recorded sets: line counts, dimensions, fields, finiteness, episode boundaries.

    python bench/agents/check_recordings.py /work/recordings/tune/pendulum [...]
    python bench/agents/check_recordings.py /work/recordings/*/*
    python bench/agents/check_recordings.py --calibration-steps 100000 --undrifted-steps 100000 DIR

For each folder: manifest.json keys; every file named in it exists with the expected number of
lines (from the manifest's drift_at and the standard sizes, or --train-steps etc.; calibration
and undrifted files, where a model has them, --calibration-steps and --undrifted-steps, default
100000); obs/next_obs and action lengths match the env (Pendulum 3/1, MountainCar 2/1,
LunarLander 8/2, Reacher 10/2); only the six fields; all numbers finite; obs of a line equals
next_obs of the line before unless that one ended an episode; in production files the line
DRIFT_AT-1 ends an episode. The optional kinds: a model's "calibration" is one path, its
"undrifted" a list named model-M/undrifted-K.jsonl, and "returns" has an entry for a kind
exactly when some model has it. In train, reference, calibration and undrifted files the number
of lines that end an episode equals the number of returns the manifest lists for the kind. No
two files of a folder start from the same obs (two runs with one seed would). A set of a
single-dimension drift (record.py --drift NAME) has "drift_name" and "drifted_action" (an action
index) besides the standard keys; the paper's sets have neither. Needs only the
standard library. Prints one summary line per folder; exits 1 on any error.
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
DRIFT_KEYS = {"drift_name", "drifted_action"}
# (env, drift_name) -> the action dimension that drift changes: envs.SINGLE_DRIFTS, written out
# here to need no gymnasium (test_record.py checks that the two agree).
DRIFTED_ACTIONS = {("reacher", "joint0-gear"): 0, ("reacher", "joint1-gear"): 1,
                   ("lunar-lander", "main-engine"): 0, ("lunar-lander", "side-engine"): 1}
MODEL_KEYS = {"seed", "train", "reference", "production"}
EXTRA_KINDS = ("calibration", "undrifted")
RETURN_KEYS = {"train", "reference", "production_undrifted", "production_drifted"}


def check_file(path, n_expected, dims, drift_at=None):
    errors = []
    n = 0
    prev = None
    first = None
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
            if first is None:
                first = tuple(rec["obs"])
            prev = rec
    if n != n_expected:
        errors.append(f"{path}: {n} lines, expected {n_expected}")
    return n, episodes, errors, first


def check_dir(d, args):
    d = Path(d)
    man = json.loads((d / "manifest.json").read_text())
    errors = []
    # A single-dimension drift's set (record.py --set attribution --drift NAME) also names its
    # drift and the action dimension it changes; the paper's sets have neither key.
    drift_keys = set(man) & DRIFT_KEYS
    if set(man) - drift_keys != KEYS or drift_keys not in (set(), DRIFT_KEYS):
        errors.append(f"{d}/manifest.json: keys {sorted(man)}")
    if drift_keys == DRIFT_KEYS and (
            (man.get("env"), man["drift_name"]) not in DRIFTED_ACTIONS
            or type(man["drifted_action"]) is not int
            or DRIFTED_ACTIONS[(man.get("env"), man["drift_name"])] != man["drifted_action"]):
        errors.append(f"{d}/manifest.json: drift_name {man['drift_name']!r}, drifted_action "
                      f"{man['drifted_action']!r}")
    if man.get("format") != "envdrift-recording/1":
        errors.append(f"{d}/manifest.json: format {man.get('format')!r}")
    dims = DIMS[man["env"]]
    drift_at = man["drift_at"]
    total = 0
    files = 0
    ended = {}  # kind -> lines that end an episode
    firsts = {}  # first obs -> file
    has = {k: 0 for k in EXTRA_KINDS}
    for mi, m in enumerate(man["models"]):
        extra = set(m) - MODEL_KEYS - set(EXTRA_KINDS)
        if not MODEL_KEYS <= set(m) or extra:
            errors.append(f"{d}/manifest.json: model {mi} keys {sorted(m)}")
            continue
        jobs = [("train", m["train"], args.train_steps, None),
                ("reference", m["reference"], args.reference_steps, None)]
        jobs += [("production", p, args.production_steps, drift_at) for p in m["production"]]
        if "calibration" in m:
            has["calibration"] += 1
            if m["calibration"] != f"model-{mi}/calibration.jsonl":
                errors.append(f"{d}/manifest.json: model {mi} calibration {m['calibration']!r}")
            jobs.append(("calibration", m["calibration"], args.calibration_steps, None))
        if "undrifted" in m:
            has["undrifted"] += 1
            want = [f"model-{mi}/undrifted-{k}.jsonl" for k in range(len(m["undrifted"]))]
            if m["undrifted"] != want or not want:
                errors.append(f"{d}/manifest.json: model {mi} undrifted {m['undrifted']!r}")
            jobs += [("undrifted", p, args.undrifted_steps, None) for p in m["undrifted"]]
        for kind, rel, n_exp, da in jobs:
            n, eps, errs, first = check_file(d / rel, n_exp, dims, da)
            total += n
            files += 1
            errors += errs
            ended[kind] = ended.get(kind, 0) + eps
            if first is not None and first in firsts:
                errors.append(f"{d}: {rel} starts from the same obs as {firsts[first]} (one seed twice?)")
            firsts.setdefault(first, rel)
    r = man["returns"]
    want = RETURN_KEYS | {k for k in EXTRA_KINDS if has[k]}
    if set(r) != want:
        errors.append(f"{d}/manifest.json: returns keys {sorted(r)}, expected {sorted(want)}")
    for kind in ("train", "reference") + EXTRA_KINDS:
        if kind in r and kind in ended and len(r[kind]) != ended[kind]:
            errors.append(f"{d}: {kind} files end {ended[kind]} episodes, the manifest lists "
                          f"{len(r[kind])} returns")
    status = "ok" if not errors else f"{len(errors)} error(s)"
    line = (f"{d}: {status}; env {man['env']} obs {dims[0]} action {dims[1]}; {len(man['models'])} models, "
            f"{files} files, {total} lines; episodes train {len(r.get('train', []))}, "
            f"reference {len(r.get('reference', []))}, production {len(r.get('production_undrifted', []))} "
            f"undrifted / {len(r.get('production_drifted', []))} drifted")
    for k in EXTRA_KINDS:
        if k in r:
            line += f", {k} {len(r[k])} ({has[k]} models)"
    print(line)
    for e in errors[:20]:
        print("  " + e)
    return not errors


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--train-steps", type=int, default=20000)
    ap.add_argument("--reference-steps", type=int, default=4000)
    ap.add_argument("--production-steps", type=int, default=6000)
    ap.add_argument("--calibration-steps", type=int, default=100000)
    ap.add_argument("--undrifted-steps", type=int, default=100000)
    args = ap.parse_args()
    ok = all([check_dir(d, args) for d in args.dirs])
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
