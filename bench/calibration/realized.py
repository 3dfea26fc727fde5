#!/usr/bin/env python3
"""Realized false alarms against the false-alarm budget, on undrifted runs the calibration
never saw (issue 21).

For each recorded environment and model: fit GPAction with `envdrift train` (defaults, on the
model's training recording and its reference run), calibrate it with `envdrift calibrate` on the
model's calibration recording (undrifted, seed s+2) at each budget, then replay every detector
over the model's long undrifted runs (seeds s+50+K) and count the alarms. The same replays with
the uncalibrated model give today's defaults' rates beside them. With --sim, the built-in
simulator's environments too: a model fitted on `envdrift sim` data, calibrated on a separate
simulated run, replayed over --sim-steps fresh undrifted steps.

    python3 bench/calibration/realized.py --sets /work/recordings/holdout \
        --out bench/results/DATE-MACHINE/calibration [--budgets 1e4,1e5] [--sim]

Needs the release binary (`cargo build --release --bin envdrift`) and the recorded sets from
bench/agents/record.py with --calibration-steps and --undrifted-runs. Writes `results.jsonl`
(one line per env x model x budget x detector x run) and prints the summary table.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DETECTORS = ["page-hinkley", "adwin", "kswin", "prob-cusum"]


def run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.stderr.write(f"failed: {' '.join(map(str, cmd))}\n{r.stderr}\n")
        raise SystemExit(1)
    return r


RULES = []  # detection-rule flags given to both calibrate and replay (--rules)


def replay_alarms(binary, model, data, detector):
    r = run([binary, "replay", "--model", model, "--data", data, "--detector", detector, "--json",
             *RULES])
    rep = json.loads(r.stdout)
    return len(rep["alarms"]), rep["steps"], rep["detector_origin"], rep["detector_spec"]


def one_model(binary, work, name, train, reference, calibration, undrifted, budgets, log):
    """Train, calibrate at each budget, replay every detector over every undrifted run."""
    work.mkdir(parents=True, exist_ok=True)
    model = work / "m.envdrift"
    # Calibrated models depend on the rules: each set of rules' files apart, on one fit.
    cal_dir = work / ("rules-" + "_".join(r.strip("-") for r in RULES) if RULES else "default")
    cal_dir.mkdir(exist_ok=True)
    t0 = time.time()
    if not model.exists():
        run([binary, "train", "--data", train, "--reference", reference, "--monitor", "action",
             "--quiet", "--out", model])
    train_s = time.time() - t0
    rows = []
    configs = [("default", None, model)]
    for b in budgets:
        out = cal_dir / f"m-{b:g}.envdrift"
        t0 = time.time()
        r = run([binary, "calibrate", "--model", model, "--reference", calibration,
                 "--false-alarm-every", f"{b:g}", "--out", out, "--json", "--quiet", *RULES])
        secs = time.time() - t0
        cal = json.loads(r.stdout)["calibration"]
        log.write(json.dumps({"env": name, "model": str(work.name), "calibrate_budget": b,
                              "rules": RULES,
                              "seconds": round(secs, 1), "calibration": cal}) + "\n")
        warnings = [w for w in r.stderr.splitlines() if w.startswith("warning:")]
        for w in warnings:
            print(f"  {name} {work.name} {b:g}: {w}", file=sys.stderr)
        configs.append((f"{b:g}", b, out))
    for label, budget, m in configs:
        for det in DETECTORS:
            for k, data in enumerate(undrifted):
                alarms, steps, origin, spec = replay_alarms(binary, m, data, det)
                row = {"env": name, "model": work.name, "config": label, "budget": budget,
                       "rules": RULES,
                       "detector": det, "run": k, "alarms": alarms, "steps": steps,
                       "origin": origin, "spec": spec}
                rows.append(row)
                log.write(json.dumps(row) + "\n")
    log.flush()
    print(f"  {name} {work.name}: trained in {train_s:.0f} s, {len(rows)} replays",
          file=sys.stderr)
    return rows


def sim_inputs(binary, work, env, steps, seed):
    """Simulated training, reference, calibration and undrifted runs for one model."""
    work.mkdir(parents=True, exist_ok=True)
    files = {}
    for role, n, s in [("train", 20000, seed), ("reference", 4000, seed + 1),
                       ("calibration", 100000, seed + 2), ("undrifted", steps, seed + 50)]:
        f = work / f"{role}.jsonl"
        if not f.exists():
            run([binary, "sim", "--env", env, "--steps", str(n), "--seed", str(s), "--out", f])
        files[role] = str(f)
    return files


def poisson_interval(k, level=0.95):
    """Exact (Garwood) interval for a Poisson mean from k events, by bisection on the
    regularised incomplete gamma (no scipy needed)."""
    import math

    def cdf(k, mu):  # P(X <= k)
        term, total = math.exp(-mu), math.exp(-mu)
        for i in range(1, k + 1):
            term *= mu / i
            total += term
        return total

    a = (1 - level) / 2

    def solve(f, lo, hi):
        for _ in range(200):
            mid = (lo + hi) / 2
            if f(mid):
                lo = mid
            else:
                hi = mid
        return (lo + hi) / 2

    lower = 0.0 if k == 0 else solve(lambda mu: 1 - cdf(k - 1, mu) < a, 0.0, 10.0 * k + 10)
    upper = solve(lambda mu: cdf(k, mu) > a, 0.0, 10.0 * k + 10)
    return lower, upper


def summarize(rows):
    """Steps per alarm pooled over models and runs, per env x detector x config, with the
    realized rate's ratio to the budget and its exact 95% Poisson interval."""
    table = {}
    for r in rows:
        key = (r["env"], r["detector"], r["config"])
        a, s = table.get(key, (0, 0))
        table[key] = (a + r["alarms"], s + r["steps"])
    envs = sorted({k[0] for k in table})
    configs = sorted({k[2] for k in table}, key=lambda c: (c != "default", float(c) if c != "default" else 0))
    print("\nalarms over undrifted steps, pooled (steps per alarm; realized rate over the "
          "budget's, with its exact 95% Poisson interval)")
    print("| env | detector | " + " | ".join(configs) + " |")
    print("|---|---|" + "---|" * len(configs))
    for env in envs:
        for det in DETECTORS:
            cells = []
            for c in configs:
                a, s = table.get((env, det, c), (0, 0))
                per = s / a if a else float("inf")
                cell = f"{a} in {s} ({per:.0f})" if a else f"0 in {s}"
                if c != "default" and s:
                    # realized rate over the budgeted one: alarms / (steps / budget)
                    expected = s / float(c)
                    lo, hi = poisson_interval(a)
                    cell += f"; {a / expected:.2f}x [{lo / expected:.2f}, {hi / expected:.2f}]"
                cells.append(cell)
            print(f"| {env} | {det} | " + " | ".join(cells) + " |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", type=Path, help="a recorded set folder (holds <env>/manifest.json)")
    ap.add_argument("--envs", default="pendulum,mountain-car,lunar-lander,reacher")
    ap.add_argument("--models", type=int, default=3)
    ap.add_argument("--budgets", default="1e4,1e5")
    ap.add_argument("--sim", action="store_true", help="also the built-in simulator's envs")
    ap.add_argument("--sim-steps", type=int, default=1_000_000)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--binary", default=str(ROOT / "target/release/envdrift"))
    ap.add_argument("--summarize", type=Path, metavar="RESULTS_JSONL",
                    help="only print the summary of an earlier run's results.jsonl")
    ap.add_argument("--rules", default="",
                    help="detection-rule flags for calibrate and replay, e.g. "
                         "'--sign-rule window-mean --reset-on-suppressed false'")
    args = ap.parse_args()
    if args.summarize:
        summarize([json.loads(line) for line in open(args.summarize) if '"config"' in line])
        return
    if args.out is None:
        ap.error("--out is required")
    RULES.extend(args.rules.split())
    budgets = [float(b) for b in args.budgets.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(os.environ.get("WORK", "/tmp/envdrift-calibration"))
    rows = []
    with open(args.out / "results.jsonl", "a") as log:
        if args.sets:
            for env in args.envs.split(","):
                d = args.sets / env
                manifest = json.loads((d / "manifest.json").read_text())
                for m, entry in enumerate(manifest["models"][: args.models]):
                    if "calibration" not in entry or not entry.get("undrifted"):
                        print(f"{env} model {m}: no calibration/undrifted files", file=sys.stderr)
                        continue
                    rows += one_model(args.binary, work / env / f"model-{m}", env,
                                      str(d / entry["train"]), str(d / entry["reference"]),
                                      str(d / entry["calibration"]),
                                      [str(d / u) for u in entry["undrifted"]], budgets, log)
        if args.sim:
            for env in ["pendulum", "mountain-car"]:
                f = sim_inputs(args.binary, work / f"sim-{env}", env, args.sim_steps, 7000)
                rows += one_model(args.binary, work / f"sim-{env}", f"sim-{env}", f["train"],
                                  f["reference"], f["calibration"], [f["undrifted"]], budgets, log)
    summarize(rows)


if __name__ == "__main__":
    main()
