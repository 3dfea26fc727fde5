#!/usr/bin/env python3
"""Which dimension drifted: alarm attribution on single-dimension drifts (issue 21, item 6).

For every recorded set of a single-dimension drift (bench/agents/record.py --set attribution
--drift NAME; its manifest names the drift and the action dimension it changes,
"drifted_action"), and every model of the set: fit GPAction with `envdrift train` (its
defaults, on the model's training recording and its reference run), replay every production
run through every detector with `envdrift replay --json` (envdrift's default detector
parameters and rules: the models are not calibrated), and read the `attribution` of the alarms.
A run counts as attributed right when its first alarm at or after drift_at has
`top_output == "action[drifted_action]"`; alarms before drift_at are false alarms (counted
apart), and a run with no alarm at or after drift_at is missed.

A diagnostic beside it (--no-probe leaves it out): a hair-trigger Page-Hinkley
(threshold 1e-9, no sign filter) whose alarms, on average one every 130-250 steps (the alarm
holdoff is 100 steps, the attribution window's length), sample the attribution window along each run
whatever the score does, so that each output's share of the score can be read before and after
the drift whether or not a real detector fired; and the same on the model's reference run
(undrifted), each output's baseline share. From those, an
offline re-ranking of each first alarm's shares by the output's baseline share (share_j /
baseline_j, i.e. each output's windowed error over its own undrifted error): what a
reference-normalised attribution would have said. envdrift does not compute that; it is here to
tell a failure of the shares apart from a failure of the detector.

    python3 bench/attribution/attribution.py --sets /work/recordings/attribution \
        --out bench/results/DATE-MACHINE/attribution

Needs the release binary (`cargo build --release --bin envdrift`) and the recorded sets; only
the Python standard library. Writes runs.csv (one row per set x model x run x detector),
probe.csv (the diagnostic, one row per set x model x run, and per model's reference run),
summary.csv and summary.json (per drift x detector), and prints the tables in Markdown.
"""

import argparse
import csv
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DETECTORS = ["page-hinkley", "adwin", "kswin", "prob-cusum"]
PROBE = ["--detector", "page-hinkley", "--param", "threshold=1e-9", "--no-sign-filter"]
WINDOW = 100  # envdrift's attribution window (crates/core/src/monitor/attribution.rs, ATTRIBUTION_WINDOW)


def run(cmd):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True)
    if r.returncode != 0:
        sys.stderr.write(f"failed: {' '.join(map(str, cmd))}\n{r.stderr}\n")
        raise SystemExit(1)
    return r


def replay(binary, model, data, args):
    r = run([binary, "replay", "--model", model, "--data", data, "--json", *args])
    return json.loads(r.stdout)


def shares(attribution):
    """{output name: share} of an alarm's attribution."""
    return {s["name"]: s["share"] for s in attribution["outputs"]}


def sets_in(root, only):
    out = []
    for man_path in sorted(Path(root).glob("*/manifest.json")):
        man = json.loads(man_path.read_text())
        if "drift_name" not in man:
            continue
        if only and man["drift_name"] not in only:
            continue
        out.append((man_path.parent, man))
    return out


def train(binary, work, d, entry, retrain):
    """The model's GPAction fit (cached in work; `envdrift train` defaults)."""
    work.mkdir(parents=True, exist_ok=True)
    model = work / f"{Path(entry['train']).parent.name}.envdrift"
    seconds = None
    if retrain or not model.exists():
        t0 = time.time()
        tmp = model.with_suffix(".tmp")
        run([binary, "train", "--data", d / entry["train"], "--reference", d / entry["reference"],
             "--monitor", "action", "--quiet", "--out", tmp])
        tmp.replace(model)
        seconds = round(time.time() - t0, 1)
    return model, seconds


def one_run(binary, model, path, detector, drift_at, want):
    rep = replay(binary, model, path, ["--detector", detector])
    before = [a for a in rep["alarms"] if a["step"] < drift_at]
    after = [a for a in rep["alarms"] if a["step"] >= drift_at]
    row = {
        "detector": detector,
        "detector_origin": rep["detector_origin"],
        "model_id": rep["model_id"],
        "false_alarms": len(before),
        "false_alarm_tops": " ".join(a["attribution"]["top_output"] for a in before
                                     if a.get("attribution")),
        "alarms_after": len(after),
        "first_step": None, "delay": None, "top_output": None, "top_share": None,
        "drifted_share": None, "top_input": None, "correct": None, "shares": None,
        "after_correct": sum(1 for a in after if a.get("attribution")
                             and a["attribution"]["top_output"] == want),
    }
    if after:
        first = after[0]
        att = first.get("attribution")
        row.update(first_step=first["step"], delay=first["step"] - drift_at)
        if att:
            sh = shares(att)
            row.update(top_output=att["top_output"], top_share=round(sh[att["top_output"]], 4),
                       drifted_share=round(sh.get(want, 0.0), 4), top_input=att["top_input"],
                       correct=att["top_output"] == want,
                       shares=json.dumps({k: round(v, 4) for k, v in sh.items()}))
    return row


def probe(binary, model, path):
    """The hair-trigger detector's alarms along the run: (step, {output: share},
    {output: mean term per step}). A window's terms sum to the outputs' count times the sum of
    its steps' raw scores (attribution.rs), so an output's mean term over the window is its
    share x outputs x the window's mean raw score (from `replay --scores`)."""
    with tempfile.NamedTemporaryFile(suffix=".csv") as tmp:
        rep = replay(binary, model, path, PROBE + ["--scores", tmp.name])
        with open(tmp.name) as f:
            raw = [float(r["raw"]) if r["raw"] else None for r in csv.DictReader(f)]
    out = []
    for a in rep["alarms"]:
        att = a.get("attribution")
        if not att or att["window_steps"] != WINDOW:
            continue
        win = [x for x in raw[a["step"] - WINDOW + 1:a["step"] + 1] if x is not None]
        if len(win) != WINDOW:  # a step left unscored: the window reaches further back
            continue
        sh = shares(att)
        mean_raw = sum(win) / WINDOW
        out.append((a["step"], sh, {k: v * len(sh) * mean_raw for k, v in sh.items()}))
    return out


def mean_of(samples, i=1):
    """The mean of each output's value in samples' element i (1: shares, 2: terms)."""
    if not samples:
        return {}
    names = sorted({k for x in samples for k in x[i]})
    return {k: sum(x[i].get(k, 0.0) for x in samples) / len(samples) for k in names}


def mean_shares(samples):
    return mean_of(samples, 1)


def rounded(d, digits=6):
    return json.dumps({k: float(f"{v:.{digits}g}") for k, v in d.items()})


def normalised_top(sh, base):
    """The output whose share is largest relative to its baseline share."""
    return max(sh, key=lambda k: sh[k] / max(base.get(k, 0.0), 1e-12))


def pct(k, n):
    return f"{k}/{n} ({100.0 * k / n:.0f}%)" if n else "0/0"


def wilson(k, n, z=1.96):
    """The 95% Wilson score interval of k successes in n."""
    if n == 0:
        return None
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * ((p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5) / (1 + z * z / n)
    return [round(max(0.0, c - h), 3), round(min(1.0, c + h), 3)]


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", default="/work/recordings/attribution",
                    help="folder of recorded sets (record.py --set attribution --drift NAME)")
    ap.add_argument("--binary", default=str(ROOT / "target/release/envdrift"))
    ap.add_argument("--work", default=os.environ.get("WORK", "/tmp/envdrift-attribution"),
                    help="where the fitted models go (reused when there; --retrain refits)")
    ap.add_argument("--out", default=None,
                    help="results folder (default bench/results/<UTC date>-<machine>/attribution)")
    ap.add_argument("--detectors", default=",".join(DETECTORS))
    ap.add_argument("--drift", action="append", help="only this drift (repeatable)")
    ap.add_argument("--jobs", type=int, default=1, help="replays run at once")
    ap.add_argument("--retrain", action="store_true")
    ap.add_argument("--no-probe", action="store_true")
    args = ap.parse_args()
    detectors = [d for d in args.detectors.split(",") if d]
    if args.out is None:
        machine = subprocess.run(["bash", str(ROOT / "bench/machine.sh")], check=True,
                                 capture_output=True, text=True).stdout.strip()
        day = time.strftime("%Y-%m-%d", time.gmtime())
        args.out = str(ROOT / "bench/results" / f"{day}-{machine}" / "attribution")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    git = lambda *a: subprocess.run(["git", "-C", str(ROOT), *a], capture_output=True,
                                    text=True).stdout.strip()
    commit, dirty = git("rev-parse", "HEAD"), git("status", "--porcelain", "--", "src") != ""
    binary_mtime = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(os.path.getmtime(args.binary)))
    runs, probes, fits = [], [], []
    pool = ThreadPoolExecutor(max(1, args.jobs))
    for d, man in sets_in(args.sets, args.drift):
        env, drift, dim, drift_at = man["env"], man["drift_name"], man["drifted_action"], \
            man["drift_at"]
        want = f"action[{dim}]"
        for m, entry in enumerate(man["models"]):
            model, secs = train(args.binary, Path(args.work) / d.name, d, entry, args.retrain)
            fits.append({"env": env, "drift": drift, "model": m, "train_seconds": secs})
            print(f"{env} {drift} model {m}: fitted" + (f" in {secs} s" if secs else " (cached)"),
                  file=sys.stderr, flush=True)
            base = {}
            if not args.no_probe:
                ref = probe(args.binary, model, d / entry["reference"])
                base = mean_shares(ref)
                probes.append({"env": env, "drift": drift, "model": m, "run": "reference",
                               "windows_before": len(ref), "windows_after": 0,
                               "drifted_share_before": round(base.get(want, 0.0), 4),
                               "drifted_share_after": None, "drifted_top_after": None,
                               "normalised_top_after": None,
                               "terms_before": rounded(mean_of(ref, 2)), "terms_after": None})
            jobs = []
            for r, rel in enumerate(entry["production"]):
                for det in detectors:
                    jobs.append(((r, det), pool.submit(one_run, args.binary, model, d / rel, det,
                                                       drift_at, want)))
                if not args.no_probe:
                    jobs.append(((r, "probe"), pool.submit(probe, args.binary, model, d / rel)))
            for (r, det), fut in jobs:
                res = fut.result()
                if det == "probe":
                    pre = [x for x in res if x[0] < drift_at]
                    post = [x for x in res if x[0] - WINDOW + 1 >= drift_at]
                    mpre, mpost = mean_shares(pre), mean_shares(post)
                    probes.append({
                        "env": env, "drift": drift, "model": m, "run": r,
                        "windows_before": len(pre), "windows_after": len(post),
                        "drifted_share_before": round(mpre.get(want, 0.0), 4) if pre else None,
                        "drifted_share_after": round(mpost.get(want, 0.0), 4) if post else None,
                        "drifted_top_after": sum(1 for _, sh, _ in post
                                                 if max(sh, key=sh.get) == want),
                        "normalised_top_after": sum(1 for _, sh, _ in post
                                                    if base and normalised_top(sh, base) == want),
                        "terms_before": rounded(mean_of(pre, 2)) if pre else None,
                        "terms_after": rounded(mean_of(post, 2)) if post else None,
                    })
                    continue
                row = {"env": env, "drift": drift, "drifted_action": dim, "model": m, "run": r,
                       **res}
                row["normalised_correct"] = (normalised_top(json.loads(row["shares"]), base) == want
                                             if base and row["shares"] else None)
                runs.append(row)
            print(f"{env} {drift} model {m}: {len(entry['production'])} runs replayed "
                  f"({time.time() - t_start:.0f} s since start)", file=sys.stderr, flush=True)
    pool.shutdown()

    # Per drift x detector.
    summary = []
    keys = sorted({(r["env"], r["drift"], r["drifted_action"]) for r in runs},
                  key=lambda k: (k[0] != "reacher", k[1]))
    for env, drift, dim in keys:
        for det in detectors:
            rs = [r for r in runs if (r["env"], r["drift"], r["detector"]) == (env, drift, det)]
            detected = [r for r in rs if r["first_step"] is not None]
            correct = [r for r in detected if r["correct"]]
            norm = [r for r in detected if r["normalised_correct"]]
            tops = {}
            for r in detected:
                tops[r["top_output"]] = tops.get(r["top_output"], 0) + 1
            inputs = {}
            for r in correct:
                inputs[r["top_input"]] = inputs.get(r["top_input"], 0) + 1
            delays = sorted(r["delay"] for r in detected)
            fa_tops = {}
            for r in rs:
                for t in r["false_alarm_tops"].split():
                    fa_tops[t] = fa_tops.get(t, 0) + 1
            summary.append({
                "env": env, "drift": drift, "drifted_action": dim, "detector": det,
                "runs": len(rs), "detected": len(detected), "missed": len(rs) - len(detected),
                "correct": len(correct),
                "correct_of_detected": round(len(correct) / len(detected), 4) if detected else None,
                "correct_of_detected_wilson95": wilson(len(correct), len(detected)),
                "correct_of_runs": round(len(correct) / len(rs), 4) if rs else None,
                "runs_with_false_alarms": sum(1 for r in rs if r["false_alarms"]),
                "false_alarms": sum(r["false_alarms"] for r in rs),
                "false_alarm_tops": dict(sorted(fa_tops.items())),
                "median_delay": delays[len(delays) // 2] if delays else None,
                "mean_drifted_share": round(sum(r["drifted_share"] for r in detected)
                                            / len(detected), 4) if detected else None,
                "first_alarm_tops": tops,
                "top_inputs_when_correct": dict(sorted(inputs.items(), key=lambda kv: -kv[1])),
                "normalised_correct": len(norm) if not args.no_probe else None,
            })
    diag = []
    if probes:
        for env, drift, dim in keys:
            ps = [p for p in probes if (p["env"], p["drift"]) == (env, drift)]
            ref = [p for p in ps if p["run"] == "reference"]
            prod = [p for p in ps if p["run"] != "reference"]
            wa = sum(p["windows_after"] for p in prod)
            pre = [p["drifted_share_before"] for p in prod if p["drifted_share_before"] is not None]
            post = [p["drifted_share_after"] for p in prod if p["drifted_share_after"] is not None]
            def avg_terms(key):
                ds = [json.loads(p[key]) for p in prod if p[key]]
                return {k: sum(x[k] for x in ds) / len(ds) for k in sorted(ds[0])} if ds else {}

            tb, ta = avg_terms("terms_before"), avg_terms("terms_after")
            diag.append({
                "env": env, "drift": drift, "drifted_action": dim,
                "terms_reference": [json.loads(p["terms_before"]) for p in ref],
                "terms_before": {k: float(f"{v:.4g}") for k, v in tb.items()},
                "terms_after": {k: float(f"{v:.4g}") for k, v in ta.items()},
                "terms_ratio": {k: round(ta[k] / tb[k], 2) for k in tb if tb[k] > 0 and k in ta},
                "reference_share": [p["drifted_share_before"] for p in ref],
                "share_before": round(sum(pre) / len(pre), 4) if pre else None,
                "share_after": round(sum(post) / len(post), 4) if post else None,
                "windows_after": wa,
                "top_after": sum(p["drifted_top_after"] for p in prod),
                "normalised_top_after": sum(p["normalised_top_after"] for p in prod),
            })

    fields = ["env", "drift", "drifted_action", "model", "run", "detector", "detector_origin",
              "model_id", "false_alarms", "false_alarm_tops", "alarms_after", "first_step",
              "delay", "top_output", "top_share", "drifted_share", "top_input", "correct",
              "shares", "after_correct", "normalised_correct"]
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(runs)
    if probes:
        with open(out / "probe.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(probes[0]))
            w.writeheader()
            w.writerows(probes)
    sfields = ["env", "drift", "drifted_action", "detector", "runs", "detected", "missed",
               "correct", "correct_of_detected", "correct_of_runs", "runs_with_false_alarms",
               "false_alarms", "false_alarm_tops", "median_delay", "mean_drifted_share", "normalised_correct"]
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=sfields, extrasaction="ignore")
        w.writeheader()
        w.writerows(summary)
    meta = {
        "command": " ".join(sys.argv),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "commit": commit,
        "src_has_uncommitted_edits": dirty,
        "binary": args.binary,
        "binary_built_utc": binary_mtime,
        "machine": platform.machine() + ", " + str(os.cpu_count()) + " cores",
        "seconds": round(time.time() - t_start, 1),
        "sets": [str(d) for d, _ in sets_in(args.sets, args.drift)],
        "probe": None if args.no_probe else " ".join(PROBE),
        "fits": fits,
        "summary": summary,
        "diagnostic": diag,
    }
    (out / "summary.json").write_text(json.dumps(meta, indent=1) + "\n")

    print("| env | drift (drifted action) | detector | detected | top output = drifted, of detected "
          "| of all runs | runs with false alarms (alarms) | median delay | mean share of the "
          "drifted action |")
    print("|---|---|---|---|---|---|---|---:|---:|")
    for s in summary:
        lo_hi = s["correct_of_detected_wilson95"]
        ci = f" [{lo_hi[0]:.2f}, {lo_hi[1]:.2f}]" if lo_hi else ""
        print(f"| {s['env']} | {s['drift']} (action[{s['drifted_action']}]) | {s['detector']} | "
              f"{s['detected']}/{s['runs']} | {pct(s['correct'], s['detected'])}{ci} | "
              f"{pct(s['correct'], s['runs'])} | {s['runs_with_false_alarms']} "
              f"({s['false_alarms']}) | {s['median_delay']} | {s['mean_drifted_share']} |")
    if diag:
        print()
        print("| env | drift | drifted action's share: reference run | before the drift | "
              "after | windows after the drift it tops | re-ranked by baseline share |")
        print("|---|---|---|---:|---:|---|---|")
        for g in diag:
            print(f"| {g['env']} | {g['drift']} | "
                  f"{', '.join(f'{x:.2f}' for x in g['reference_share'])} | "
                  f"{g['share_before']} | {g['share_after']} | "
                  f"{pct(g['top_after'], g['windows_after'])} | "
                  f"{pct(g['normalised_top_after'], g['windows_after'])} |")
        print()
        print("| env | drift | output | mean term per step: before the drift | after | after / "
              "before |")
        print("|---|---|---|---:|---:|---:|")
        for g in diag:
            for k in g["terms_before"]:
                print(f"| {g['env']} | {g['drift']} | {k} | {g['terms_before'][k]:.3g} | "
                      f"{g['terms_after'].get(k, float('nan')):.3g} | "
                      f"{g['terms_ratio'].get(k, float('nan'))} |")
        print()
        print("| env | drift | detector | first alarm re-ranked by baseline share: drifted on top |")
        print("|---|---|---|---|")
        for s in summary:
            print(f"| {s['env']} | {s['drift']} | {s['detector']} | "
                  f"{pct(s['normalised_correct'] or 0, s['detected'])} |")
    print(f"\n{time.time() - t_start:.0f} s; results in {out}", file=sys.stderr)


if __name__ == "__main__":
    main()
