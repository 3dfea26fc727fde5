"""Summarise `envdrift eval --json` output per variant: false alarms, delay, detections and AUC
of GPAction (and GPState), averaged over detectors, to compare scoring and detection variants.

    python3 bench/eval/summarize.py results.json [more.json ...]
    python3 bench/eval/summarize.py --per-detector results.json [more.json ...]

Prints one Markdown table per environment: per variant, per method (GPAction, GPState), the
mean false alarms F (alarms before the drift), mean delay D, runs detected, the AUC, and the
average rank on the normalised score S (among the 4 methods, within that variant). Also
`F/kstep`: false alarms per 1,000 undrifted steps, the worst over the detectors.
"""
import json
import sys


def load(path):
    """The reports of one `envdrift eval --json` file (a list; an older single object too)."""
    with open(path) as f:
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


if __name__ == "__main__":
    if sys.argv[1:2] == ["--per-detector"]:
        per_detector(sys.argv[2:])
    else:
        main(sys.argv[1:])
