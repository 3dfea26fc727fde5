#!/usr/bin/env python3
"""Delay against the false-alarm budget behind the learned policies (issue 21, "Done when":
for at least one detector per environment the delay at 10^5 is at most twice the delay at 10^3).

For each recorded environment and model: fit GPAction with `envdrift train` (defaults, on the
model's training recording and its reference run, as realized.py does), calibrate it with
`envdrift calibrate` on the model's calibration recording (undrifted, seed s+2) at each budget,
then replay each detector over every production run of the model (undrifted until the
manifest's drift_at, the paper's drift after it; no fit or calibration saw them) with
`replay --drift-at`, and read its `drift` object: the false alarms before the drift and the
delay after it, penalised to 4000 when missed, as `eval` counts them. The uncalibrated model
("default", envdrift's fixed defaults) is replayed beside them.

    python3 bench/calibration/delay_budget.py --sets /work/recordings/holdout \
        --envs pendulum --out bench/results/DATE-MACHINE/delay-budget
    python3 bench/calibration/delay_budget.py --summarize bench/results/DATE-MACHINE/delay-budget

Needs the release binary (`cargo build --release --bin envdrift`, or --binary) and a recorded
set with calibration runs (bench/agents/record.py --calibration-steps 100000). Standard library
only. Writes OUT/<env>.jsonl (OUT/<env>-TAG.jsonl with --tag; one line per calibration, one
per model x config x detector x production run), OUT/summary.md (the table over every env file in OUT), and prints the table.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PENALTY = 4000  # the delay eval counts for a missed drift (replay's penalised_delay)


def run(cmd):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.stderr.write(f"failed: {' '.join(map(str, cmd))}\n{r.stderr}\n")
        raise SystemExit(1)
    return r


def one_model(binary, work, env, m, entry, d, drift_at, budgets, detectors, threads, log):
    work.mkdir(parents=True, exist_ok=True)
    model = work / "m.envdrift"
    t0 = time.time()
    if not model.exists():
        run([binary, "train", "--data", d / entry["train"], "--reference", d / entry["reference"],
             "--monitor", "action", "--quiet", "--out", model])
    print(f"  {env} model {m}: fit in {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    configs = [("default", None, model)]
    for b in budgets:
        out = work / f"m-{b:g}.envdrift"
        cmd = [binary, "calibrate", "--model", model, "--reference", d / entry["calibration"],
               "--false-alarm-every", f"{b:g}", "--threads", str(threads), "--out", out,
               "--json", "--quiet"]
        for det in detectors:
            cmd += ["--detector", det]
        t0 = time.time()
        r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
        secs = time.time() - t0
        warnings = [w for w in r.stderr.splitlines() if w.startswith("warning:")]
        for w in warnings:
            print(f"  {env} model {m} {b:g}: {w}", file=sys.stderr)
        if r.returncode != 0:
            # no detector asked for could be calibrated (e.g. even its quietest parameter alarms
            # more often than the budget): calibrate writes nothing; the detector then runs at
            # envdrift's defaults, as calibrate leaves such a detector among others (origin
            # "default" in the replay rows)
            error = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "failed"
            print(f"  {env} model {m} {b:g}: {error}", file=sys.stderr)
            log.write(json.dumps({"env": env, "model": m, "calibrate_budget": b,
                                  "detectors": detectors, "seconds": round(secs, 1),
                                  "warnings": warnings, "error": error,
                                  "calibration": None}) + "\n")
            configs.append((f"{b:g}", b, model))
            continue
        log.write(json.dumps({"env": env, "model": m, "calibrate_budget": b,
                              "detectors": detectors, "seconds": round(secs, 1),
                              "warnings": warnings,
                              "calibration": json.loads(r.stdout).get("calibration")}) + "\n")
        log.flush()
        print(f"  {env} model {m}: calibrated at {b:g} in {secs:.0f} s", file=sys.stderr,
              flush=True)
        configs.append((f"{b:g}", b, out))
    rows = []
    for label, budget, path in configs:
        for det in detectors:
            for k, prod in enumerate(entry["production"]):
                r = run([binary, "replay", "--model", path, "--data", d / prod, "--detector", det,
                         "--drift-at", drift_at, "--json"])
                rep = json.loads(r.stdout)
                (agent,) = rep["drift"]["agents"]
                row = {"env": env, "model": m, "config": label, "budget": budget,
                       "detector": det, "run": k, "file": prod, "drift_at": drift_at,
                       "steps": agent["steps"], "false_alarms": agent["false_alarms"],
                       "delay": agent["delay"], "penalised_delay": agent["penalised_delay"],
                       "origin": rep["detector_origin"], "spec": rep["detector_spec"]}
                rows.append(row)
                log.write(json.dumps(row) + "\n")
    log.flush()
    return rows


def config_key(c):
    return (c != "default", float(c) if c != "default" else 0.0)


def summarize(rows):
    """Per env x detector x config: mean penalised delay, detected runs, mean false alarms per
    run (in the drift_at undrifted steps); the ratio of the mean penalised delay at the largest
    budget to the smallest's, and whether the criterion (<= 2) holds for some detector."""
    cells = {}
    for r in rows:
        cells.setdefault((r["env"], r["detector"], r["config"]), []).append(r)
    envs = sorted({k[0] for k in cells}, key=lambda e: ORDER.index(e) if e in ORDER else 99)
    configs = sorted({k[2] for k in cells}, key=config_key)
    budgets = [c for c in configs if c != "default"]
    lines = ["per cell: mean penalised delay (steps, 4000 when missed) / detected runs / mean "
             "false alarms per run before the drift; moved: models whose calibrated parameter "
             "differs between the smallest and largest budget",
             "",
             "| env | detector | " + " | ".join(configs)
             + (f" | ratio {budgets[-1]}/{budgets[0]} | moved |" if len(budgets) > 1 else " |"),
             "|---|---|" + "---|" * (len(configs) + 2 * (len(budgets) > 1))]
    verdicts = []
    for env in envs:
        dets = [d for d in DETECTORS if any(k[0] == env and k[1] == d for k in cells)]
        dets += sorted({k[1] for k in cells if k[0] == env} - set(dets))
        best = strict = None
        for det in dets:
            out, mean = [], {}
            for c in configs:
                rs = cells.get((env, det, c), [])
                if not rs:
                    out.append("")
                    continue
                mean[c] = sum(r["penalised_delay"] for r in rs) / len(rs)
                hit = sum(r["delay"] is not None for r in rs)
                fa = sum(r["false_alarms"] for r in rs) / len(rs)
                dl = f"{mean[c]:.1f}" if mean[c] < 10 else f"{mean[c]:.0f}"
                out.append(f"{dl} / {hit}/{len(rs)} / {fa:.2f}")
            ratio = ""
            if len(budgets) > 1 and budgets[0] in mean and budgets[-1] in mean:
                lo, hi = mean[budgets[0]], mean[budgets[-1]]
                # the criterion is hi <= 2 lo; with lo = 0 the ratio is undefined (0/0 holds)
                q = hi / lo if lo else (0.0 if hi == 0 else float("inf"))
                ratio = f"{hi / lo:.2f}" if lo else ("0/0" if hi == 0 else "inf")
                if best is None or q < best[1]:
                    best = (det, q, hi <= 2 * lo)
                # the same, only among detectors the budget really moved on every model
                if moved_models(cells, env, det, budgets[0], budgets[-1]).startswith("all") and (
                        strict is None or q < strict[1]):
                    strict = (det, q, hi <= 2 * lo)
            if len(budgets) > 1:
                moved = moved_models(cells, env, det, budgets[0], budgets[-1])
                out.append(ratio)
                out.append(moved)
            lines.append(f"| {env} | {det} | " + " | ".join(out) + " |")
        if best is not None:
            v = (f"- {env}: {'met' if best[2] else 'not met'} (smallest ratio "
                 f"{best[1]:.2f}, {best[0]}); among detectors the budget moved on every model: ")
            v += (f"{'met' if strict[2] else 'not met'} (smallest ratio {strict[1]:.2f}, "
                  f"{strict[0]})" if strict else "none")
            verdicts.append(v)
    if verdicts:
        lines += ["", f"criterion: delay at {budgets[-1]} <= 2x delay at {budgets[0]} for at "
                  "least one detector"] + verdicts
    return "\n".join(lines)


def moved_models(cells, env, det, lo, hi):
    """How many models run the detector calibrated at both budgets with different parameters
    (the budget moved it): 'all 3/3', or e.g. '1/3' when the calibration pinned it at its most
    sensitive value or left it at its defaults (not calibratable at that budget)."""
    spec = {}
    for c in (lo, hi):
        for r in cells.get((env, det, c), []):
            spec.setdefault(r["model"], {})[c] = (r["origin"], json.dumps(r["spec"], sort_keys=True))
    n = len(spec)
    k = sum(1 for v in spec.values() if lo in v and hi in v and v[lo][0] == v[hi][0] == "calibrated"
            and v[lo][1] != v[hi][1])
    return f"all {k}/{n}" if k == n else f"{k}/{n}"


ORDER = ["pendulum", "mountain-car", "lunar-lander", "reacher"]
DETECTORS = ["page-hinkley", "prob-cusum", "adwin", "kswin"]


def read_dir(out):
    rows = []
    for f in sorted(out.glob("*.jsonl")):
        rows += [json.loads(l) for l in open(f) if '"config"' in l]
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sets", type=Path, help="a recorded set folder (holds <env>/manifest.json)")
    ap.add_argument("--envs", default="pendulum,reacher,mountain-car,lunar-lander")
    ap.add_argument("--models", type=int, default=3)
    ap.add_argument("--budgets", default="1e3,1e4,1e5")
    ap.add_argument("--detectors", default="page-hinkley,prob-cusum")
    ap.add_argument("--threads", type=int, default=1, help="calibrate's --threads")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--binary", default=str(ROOT / "target/release/envdrift"))
    ap.add_argument("--tag", default="",
                    help="write OUT/<env>-TAG.jsonl (e.g. a second pass with other detectors)")
    ap.add_argument("--summarize", type=Path, metavar="OUT",
                    help="only print the summary of an earlier run's OUT folder")
    args = ap.parse_args()
    if args.summarize:
        print(summarize(read_dir(args.summarize)))
        return
    if args.out is None or args.sets is None:
        ap.error("--sets and --out are required")
    budgets = [float(b) for b in args.budgets.split(",")]
    detectors = args.detectors.split(",")
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(os.environ.get("WORK", "/tmp/envdrift-delay-budget"))
    for env in args.envs.split(","):
        d = args.sets / env
        manifest = json.loads((d / "manifest.json").read_text())
        drift_at = manifest["drift_at"]
        t0 = time.time()
        with open(args.out / f"{env}{'-' + args.tag if args.tag else ''}.jsonl", "w") as log:
            for m, entry in enumerate(manifest["models"][: args.models]):
                if "calibration" not in entry:
                    print(f"{env} model {m}: no calibration file", file=sys.stderr)
                    continue
                one_model(args.binary, work / env / f"model-{m}", env, m, entry, d, drift_at,
                          budgets, detectors, args.threads, log)
        print(f"{env}: {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
        table = summarize(read_dir(args.out))
        (args.out / "summary.md").write_text(table + "\n")
        print(table, flush=True)


if __name__ == "__main__":
    main()
