"""Summarise `envdrift eval --json` output per variant: false alarms, delay, detections and AUC
of GPAction (and GPState), averaged over detectors, to compare scoring and detection variants.

    python3 bench/eval/summarize.py results.json [more.json ...]
    python3 bench/eval/summarize.py --per-detector results.json [more.json ...]
    python3 bench/eval/summarize.py --published results.json [more.json ...]

Prints one Markdown table per environment: per variant, per method (GPAction, GPState), the
mean false alarms F (alarms before the drift), mean delay D, runs detected, the AUC, and the
average rank on the normalised score S (among the 4 methods, within that variant). Also
`F/kstep`: false alarms per 1,000 undrifted steps, the worst over the detectors.
"""
import gzip
import json
import sys


def load(path):
    """The reports of one `envdrift eval --json` file (a list; an older single object too),
    gzipped if its name ends in .gz."""
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        reports = json.load(f)
    return [reports] if isinstance(reports, dict) else reports


def main(paths):
    for path in paths:
        for r in load(path):
            print(f"\n### {r['env']} ({r['runs']} runs; {r['source']})\n")
            print("| variant | method | F mean | F max det | D mean | detected | AUC | rank S |")
            print("|---|---|---:|---:|---:|---:|---:|---:|")
            for v in r["variants"]:
                name = v["variant"]["name"]
                ranks = dict(v["average_ranks"])
                aucs = {m: (a, s) for m, a, s in v["auc"]}
                for method in ["GPAction", "GPState"]:
                    fs, ds, det, runs, fmax = [], [], 0, 0, 0.0
                    per_det = []
                    for b in v["blocks"]:
                        for m in b["methods"]:
                            if m["method"] != method:
                                continue
                            fs.append(m["false_alarms_mean"])
                            ds.append(m["delay_mean"])
                            det += m["detected_runs"]
                            runs += len(m["outcomes"])
                            per_det.append(f"{b['detector']}={m['false_alarms_mean']:.2f}")
                            fmax = max(fmax, m["false_alarms_mean"])
                    a, s = aucs.get(method, (float("nan"), float("nan")))
                    print(f"| {name} | {method} | {sum(fs)/len(fs):.2f} | {fmax:.2f} | "
                          f"{sum(ds)/len(ds):.0f} | {det}/{runs} | {a:.3f} ± {s:.3f} | "
                          f"{ranks.get(method, float('nan')):.2f} |")
            print()
            for v in r["variants"]:
                print(f"- {v['variant']['name']}: {v['description']}")


def per_detector(paths, method="GPAction"):
    """Per variant and detector: "F / D" of one method, their mean over the detectors, the AUC
    and the method's average rank on S (the tables of docs/evaluation.md)."""
    for path in paths:
        for r in load(path):
            dets = r["detectors"]
            print(f"\n{r['env']} ({method})\n")
            print("| variant | " + " | ".join(dets) + " | mean | AUC | rank S |")
            print("|---|" + "---:|" * (len(dets) + 3))
            for v in r["variants"]:
                cells, fs, ds = [], [], []
                for b in v["blocks"]:
                    for m in b["methods"]:
                        if m["method"] == method:
                            cells.append(f"{m['false_alarms_mean']:.2f} / {m['delay_mean']:.0f}")
                            fs.append(m["false_alarms_mean"])
                            ds.append(m["delay_mean"])
                auc = {m: a for m, a, _ in v["auc"]}[method]
                rank = dict(v["average_ranks"])[method]
                print(f"| {v['variant']['name']} | " + " | ".join(cells)
                      + f" | {sum(fs) / len(fs):.2f} / {sum(ds) / len(ds):.0f} | {auc:.3f}"
                      f" | {rank:.2f} |")


ENV_NAMES = {"pendulum": "Pendulum", "mountain-car": "MountainCar", "lunar-lander": "LunarLander",
             "reacher": "Reacher"}
DETECTOR_NAMES = {"prob-cusum": "ProbCUSUM", "page-hinkley": "PageHinkley", "adwin": "ADWIN",
                  "kswin": "KSWIN"}


def beside_published(paths, published="tests/data/published/published-summary.csv"):
    """Per environment: F and D of GPAction and GPState per detector for every variant, beside
    the authors' published means (the held-out tables of docs/evaluation.md)."""
    import csv
    pub = {}
    with open(published) as f:
        for row in csv.DictReader(f):
            pub[(row["metric"], row["env"], row["detector"], row["method"])] = float(row["mean"])
    for path in paths:
        for r in load(path):
            names = [v["variant"]["name"] for v in r["variants"]]
            env = ENV_NAMES.get(r["env"], r["env"])
            print(f"\n### {r['env']} (held-out set, {r['runs']} runs per detector and method)\n")
            head = ["detector", "method"]
            head += [f"F {n}" for n in names] + ["F published"]
            head += [f"D {n}" for n in names] + ["D published"]
            head += [f"detected ({n})" for n in names]
            print("| " + " | ".join(head) + " |")
            print("|---|---|" + "---:|" * (len(head) - 2))
            for i, det in enumerate(r["detectors"]):
                for method in ["GPAction", "GPState"]:
                    cells = {}
                    for v in r["variants"]:
                        m = next(m for m in v["blocks"][i]["methods"] if m["method"] == method)
                        cells[v["variant"]["name"]] = m
                    key = (env, DETECTOR_NAMES.get(det, det), method)
                    fp = pub.get(("false_alarms",) + key)
                    dp = pub.get(("delay",) + key)
                    row = [det, method]
                    row += [f"{cells[n]['false_alarms_mean']:.2f}" for n in names]
                    row += ["" if fp is None else f"{fp:.2f}"]
                    row += [f"{cells[n]['delay_mean']:.1f}" for n in names]
                    row += ["" if dp is None else f"{dp:.1f}"]
                    row += [f"{cells[n]['detected_runs']}/{r['runs']}" for n in names]
                    print("| " + " | ".join(row) + " |")
            print()
            for v in r["variants"]:
                ranks = ", ".join(f"{m} {x:.2f}" for m, x in v["average_ranks"])
                aucs = ", ".join(f"{m} {a:.3f} ± {sd:.3f}" for m, a, sd in v["auc"])
                print(f"- {v['variant']['name']}: average rank on S {ranks}; AUC {aucs}.")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--per-detector"]:
        per_detector(sys.argv[2:])
    elif sys.argv[1:2] == ["--published"]:
        beside_published(sys.argv[2:])
    else:
        main(sys.argv[1:])
