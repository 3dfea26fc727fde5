"""One Pendulum model at two fit scales, replayed on its 10 held-out production runs with the
paper's scoring and rules: F, D per detector and the AUC (docs/evaluation.md, "Pendulum at the
paper's scale"). Needs numpy and scipy (bench/agents/requirements.txt has both).

    python3 bench/eval/scale_check.py [RECORDINGS=/work/recordings] [OUT=/tmp/scale-check]

Trains GPAction on model-0 of the held-out Pendulum set twice with `envdrift train
--paper-score`: on the first 5,000 rows with 50 inducing points and at most 300 L-BFGS
iterations (the committed evaluation's scale), and on all 20,000 rows with the defaults of
`envdrift train` (100 inducing points, 1000 iterations: the paper's scale).
"""
import csv
import json
import os
import subprocess
import sys

import numpy as np
from scipy.stats import mannwhitneyu

BIN = os.environ.get("ENVDRIFT_BIN", "target/release/envdrift")
DETECTORS = ["prob-cusum", "page-hinkley", "adwin", "kswin"]


def main(rec, out):
    d = f"{rec}/holdout/pendulum/model-0"
    os.makedirs(out, exist_ok=True)
    small = f"{out}/train-5000.jsonl"
    with open(f"{d}/train.jsonl") as f, open(small, "w") as g:
        for i, line in zip(range(5000), f):
            g.write(line)
    fits = {
        "5000 rows, 50 inducing, 300 iterations": (small, ["--inducing", "50", "--max-iters", "300"]),
        "20000 rows, 100 inducing, 1000 iterations": (f"{d}/train.jsonl", []),
    }
    for name, (data, extra) in fits.items():
        model = f"{out}/{name.split()[0]}.envdrift"
        if not os.path.exists(model):
            subprocess.run([BIN, "train", "--data", data, "--reference", f"{d}/reference.jsonl",
                            "--monitor", "action", "--paper-score", "--quiet", "--out", model]
                           + extra, check=True)
        info = json.loads(subprocess.run([BIN, "inspect", model, "--json"], check=True,
                                         capture_output=True, text=True).stdout)
        ref_scores = f"{out}/reference-scores.csv"
        subprocess.run([BIN, "replay", "--model", model, "--data", f"{d}/reference.jsonl",
                        "--detector", "adwin", "--paper-rules", "--json", "--scores",
                        ref_scores], check=True, capture_output=True)
        raw = np.sort([float(x["raw"]) for x in csv.DictReader(open(ref_scores))])[::-1]
        top = raw[: max(1, len(raw) // 100)].sum() / raw.sum()
        print(f"\n{name}: reference mu {info['reference']['mu']:.3g}, "
              f"sigma {info['reference']['sigma']:.3g}; reference MSE median "
              f"{np.median(raw):.2g}, share of the summed MSE in the top 1% of steps {top:.2f}")
        rows, aucs = {k: [] for k in DETECTORS}, []
        for r in range(10):
            prod = f"{d}/production-{r}.jsonl"
            for det in DETECTORS:
                scores = f"{out}/scores.csv"
                rep = json.loads(subprocess.run(
                    [BIN, "replay", "--model", model, "--data", prod, "--detector", det,
                     "--paper-rules", "--seed", str(10 + r), "--json", "--scores", scores],
                    check=True, capture_output=True, text=True).stdout)
                steps = [a["step"] for a in rep["alarms"]]
                late = [s for s in steps if s >= 3000]
                rows[det].append((sum(s < 3000 for s in steps), late[0] - 3000 if late else 4000))
            z = np.array([float(x["score"]) for x in csv.DictReader(open(scores))])
            aucs.append(mannwhitneyu(z[3000:], z[:3000]).statistic / (3000 * (len(z) - 3000)))
        print("| detector | F | D | detected |\n|---|---:|---:|---:|")
        for det in DETECTORS:
            v = np.array(rows[det])
            print(f"| {det} | {v[:, 0].mean():.2f} | {v[:, 1].mean():.1f} | "
                  f"{(v[:, 1] < 4000).sum()}/10 |")
        print(f"AUC {np.mean(aucs):.3f} ± {np.std(aucs, ddof=1):.3f} (10 runs)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "/work/recordings",
         sys.argv[2] if len(sys.argv) > 2 else "/tmp/scale-check")
